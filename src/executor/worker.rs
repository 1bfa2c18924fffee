//! A node's thread: builds its operator, then runs it as a source (ticks), a replay of
//! recorded outputs, or a reactive node fed in the deterministic order of DESIGN.md.

use super::outputs::{Chaos, Outputs};
use super::{Event, Message, NodeExit, Progress, RunError, UpstreamFailed};
use crate::dataflow::{Input, Node, Source};
use crate::descriptor::{QueueMode, Trigger};
use crate::digest::StreamDigest;
use crate::profile::{Clock, Span, Work};
use crossbeam_channel::{Receiver, Select, TryRecvError};
use dallebot_node::{Context, InputSlot, Operator, Pulse, Reaction};
use dallebot_shm::{Time, format_nanos};
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How long a node keeps a full lossless input unread while it waits on another input.
const HOLD_PATIENCE: Duration = Duration::from_millis(20);

struct InputState {
    spec: Input,
    /// Each message reacts as it arrives (a streamed port, the node's only trigger).
    streamed: bool,
    rx: Option<Receiver<Event>>,
    /// (delivery time, message); delivery time differs from the header for feedback.
    queue: VecDeque<(Time, Message)>,
    /// Nothing earlier than this will arrive.
    frontier: Time,
    latched: Option<Message>,
    drops: u64,
}

impl InputState {
    fn ended(&self) -> bool {
        self.frontier == Time::END
    }

    fn is_trigger(&self) -> bool {
        self.spec.trigger != Trigger::Latched
    }

    /// A lossless trigger input holding its queue depth of messages, the earliest of which it
    /// has already passed: it is not read again until the node has reacted to some of them,
    /// so the sender waits (the back-pressure `depth` promises) instead of this queue
    /// growing while the node waits on another input. It never holds back a reaction: its
    /// frontier is past its earliest message.
    fn holds_enough(&self) -> bool {
        self.is_trigger()
            && self.spec.feedback.is_none()
            && self.spec.mode == QueueMode::Lossless
            && self.queue.len() >= self.spec.depth
            && self.queue.front().is_some_and(|(t, _)| self.frontier > *t)
    }

    fn deliver_time(&self, t: Time) -> Time {
        if self.spec.feedback.is_some() {
            t.next_iteration()
        } else {
            t
        }
    }
}

/// What a node thread hands back when it ends.
pub(super) struct NodeDone {
    /// Per output: digest and (when collecting) the messages. The senders are gone by now,
    /// so downstream nodes and the tap see this node's streams closed.
    pub(super) streams: Vec<(StreamDigest, Vec<Message>)>,
    /// `(node.input, dropped)` for lossy inputs that dropped messages.
    pub(super) drops: Vec<(String, u64)>,
    /// Its build and each reaction, timed.
    pub(super) spans: Vec<Span>,
    pub(super) result: Result<(), NodeExit>,
}

impl NodeDone {
    fn new(outputs: Outputs, spans: Vec<Span>, result: Result<(), NodeExit>) -> NodeDone {
        NodeDone {
            streams: outputs.finish(),
            drops: Vec::new(),
            spans,
            result,
        }
    }
}

pub(super) struct Worker {
    node: Node,
    seed: u64,
    outputs: Outputs,
    chaos: Chaos,
    progress: Arc<Progress>,
    /// The time of the last reactions and how many there were.
    reacted: Option<(Time, u32)>,
    pulse: Pulse,
    confirmed: bool,
    clock: Clock,
    spans: Vec<Span>,
}

impl Worker {
    pub(super) fn new(
        node: &Node,
        seed: u64,
        outputs: Outputs,
        chaos: Chaos,
        progress: Arc<Progress>,
        (pulse, confirmed): (Pulse, bool),
        clock: Clock,
    ) -> Worker {
        Worker {
            node: node.clone(),
            seed,
            outputs,
            chaos,
            progress,
            reacted: None,
            pulse,
            confirmed,
            clock,
            spans: Vec::new(),
        }
    }

    fn build(&mut self) -> Result<Box<dyn Operator>, RunError> {
        let (built, span) = self.clock.time(&self.node.id, Work::Build, || {
            (self.node.spec.build)(&self.node.params)
        });
        crate::profile::keep(&mut self.spans, span);
        built.map_err(|error| RunError::Build {
            node: self.node.id.clone(),
            operator: self.node.spec.name.to_owned(),
            error,
        })
    }

    /// Runs one reaction and delivers what it sent.
    fn react(
        &mut self,
        op: &mut dyn Operator,
        time: Time,
        index: u32,
        inputs: &[InputSlot<'_>],
    ) -> Result<(), RunError> {
        self.chaos.perturb();
        let mut sent = Vec::new();
        // Both the schedule perturbation and a streamed output's delivery need the chaos.
        let chaos = std::cell::RefCell::new(&mut self.chaos);
        let outputs = &mut self.outputs;
        let mut streamed: (u64, Option<RunError>) = (0, None);
        let mut hook = || chaos.borrow_mut().perturb();
        let mut deliver = |output: usize, payload| {
            let r = outputs.emit(output, time, payload, &mut chaos.borrow_mut());
            streamed.0 += 1;
            r.map_err(|e| {
                streamed.1.get_or_insert(e);
            })
        };
        let work = Work::React { time, index };
        let (result, span) = self.clock.time(&self.node.id, work, || {
            op.react(&mut Context::new(Reaction {
                node_id: &self.node.id,
                time,
                seed: self.seed,
                index,
                params: &self.node.params,
                inputs,
                outputs: &self.node.spec.outputs,
                sent: &mut sent,
                deliver: Some(&mut deliver),
                hook: Some(&mut hook),
                pulse: Some(&self.pulse),
                confirmed: self.confirmed,
            }))
        });
        crate::profile::keep(&mut self.spans, span);
        // A delivery that failed is the cause of whatever the operator made of it.
        if let Some(e) = streamed.1 {
            return Err(e);
        }
        result.map_err(|error| RunError::Reaction {
            node: self.node.id.clone(),
            time,
            error,
        })?;
        let n = sent.len() as u64 + streamed.0;
        for (output, payload) in sent {
            self.outputs.emit(output, time, payload, &mut self.chaos)?;
        }
        self.progress.messages.fetch_add(n, Ordering::Relaxed);
        self.progress.latest_t.fetch_max(time.t, Ordering::Relaxed);
        Ok(())
    }

    pub(super) fn source(
        mut self,
        source: Source,
        pace: Option<Instant>,
        stop: &AtomicBool,
    ) -> NodeDone {
        let result = (|| -> Result<(), NodeExit> {
            let mut op = self.build()?;
            match source {
                Source::Once => self.react(op.as_mut(), Time::ZERO, 0, &[])?,
                Source::Timer { period, count } => {
                    let mut k: u64 = 0;
                    while count.is_none_or(|c| k < c) && !stop.load(Ordering::Relaxed) {
                        let Some(t) = k.checked_mul(period) else {
                            break;
                        };
                        if let Some(start) = pace {
                            let due = start + Duration::from_nanos(t);
                            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                                std::thread::sleep(wait);
                            }
                        }
                        self.react(op.as_mut(), Time::at(t), 0, &[])?;
                        k += 1;
                        if let Some(next) = k.checked_mul(period) {
                            self.outputs.advance(Time::at(next))?;
                        }
                    }
                }
            }
            Ok(())
        })();
        let end = self.outputs.advance(Time::END).map_err(NodeExit::Failed);
        NodeDone::new(self.outputs, self.spans, result.and(end))
    }

    /// Stands in for a node with its recorded outputs, in recorded order.
    pub(super) fn replay(mut self, recorded: Vec<Vec<Message>>) -> NodeDone {
        let mut merged: Vec<(Time, usize, u64, Message)> = recorded
            .into_iter()
            .enumerate()
            .flat_map(|(o, msgs)| {
                msgs.into_iter()
                    .map(move |m| (m.header.time, o, m.header.seq, m))
            })
            .collect();
        merged.sort_by_key(|(t, o, seq, _)| (*t, *o, *seq));
        let result = (|| -> Result<(), RunError> {
            for i in 0..merged.len() {
                let (time, output, _, msg) = merged[i].clone();
                self.outputs.forward(output, msg, &mut self.chaos)?;
                self.progress.messages.fetch_add(1, Ordering::Relaxed);
                if let Some((next, ..)) = merged.get(i + 1)
                    && *next > time
                {
                    self.outputs.advance(*next)?;
                }
            }
            self.outputs.advance(Time::END)
        })();
        NodeDone::new(self.outputs, Vec::new(), result.map_err(NodeExit::Failed))
    }

    pub(super) fn reactive(mut self, rxs: Vec<Option<Receiver<Event>>>) -> NodeDone {
        // A streamed input reacts as each message arrives only as the node's one trigger:
        // with two, which came first would decide the order of the reactions.
        let triggers = self
            .node
            .inputs
            .iter()
            .filter(|i| i.trigger != Trigger::Latched)
            .count();
        let ports = &self.node.spec.inputs;
        let streamed_port = |name: &str| ports.iter().any(|p| p.name == name && p.streamed);
        let mut inputs: Vec<InputState> = self
            .node
            .inputs
            .iter()
            .cloned()
            .zip(rxs)
            .map(|(spec, rx)| InputState {
                streamed: triggers == 1
                    && spec.trigger != Trigger::Latched
                    && spec.feedback.is_none()
                    && streamed_port(&spec.name),
                // A feedback edge never carries iteration 0: its frontier starts past it,
                // which is what lets a loop make its first round.
                frontier: if spec.feedback.is_some() {
                    Time::ZERO.next_iteration()
                } else {
                    Time::ZERO
                },
                spec,
                rx,
                queue: VecDeque::new(),
                latched: None,
                drops: 0,
            })
            .collect();
        let result = self.reactive_loop(&mut inputs);
        // Whatever happened, tell downstream this stream is over (or, on failure, drop the
        // senders so they notice).
        let result =
            result.and_then(|()| self.outputs.advance(Time::END).map_err(NodeExit::Failed));
        if result.is_err() {
            self.outputs.disconnect();
        }
        let drops = inputs
            .iter()
            .filter(|i| i.drops > 0)
            .map(|i| (format!("{}.{}", self.node.id, i.spec.name), i.drops))
            .collect();
        NodeDone {
            streams: self.outputs.finish(),
            drops,
            spans: self.spans,
            result,
        }
    }

    fn reactive_loop(&mut self, inputs: &mut [InputState]) -> Result<(), NodeExit> {
        let mut op = self.build()?;
        // The time of the last reaction: a feedback input may only answer for it.
        let mut last: Option<Time> = None;
        loop {
            while let Some(time) = self.next_ready(inputs, last) {
                self.react_at(op.as_mut(), inputs, time)?;
                last = Some(time);
            }
            let w = self.watermark(inputs, last);
            if w == Time::END {
                return Ok(());
            }
            self.outputs.advance(w)?;
            self.receive(inputs, last)?;
        }
    }

    /// Whether a feedback input has confirmed that nothing more comes back for `last`.
    fn settled(input: &InputState, last: Option<Time>) -> bool {
        match last {
            None => true,
            Some(l) => input.frontier > l.next_iteration(),
        }
    }

    fn next_ready(&self, inputs: &[InputState], last: Option<Time>) -> Option<Time> {
        let time = inputs
            .iter()
            .filter(|i| i.is_trigger())
            .filter_map(|i| i.queue.front().map(|(t, _)| *t))
            .min()?;
        let ready = inputs.iter().all(|i| match (i.spec.feedback, last) {
            // Nothing can come back before the node has reacted at all.
            (Some(_), None) => true,
            (Some(_), Some(l)) if l.t != time.t => Self::settled(i, last),
            // A streamed input's queued messages at `time` are ready as they are.
            _ => i.frontier > time || i.streamed,
        });
        ready.then_some(time)
    }

    /// Nothing this node sends from now on will be earlier than this.
    fn watermark(&self, inputs: &[InputState], last: Option<Time>) -> Time {
        inputs
            .iter()
            .filter(|i| i.is_trigger())
            .filter(|i| {
                !(i.spec.feedback.is_some() && i.queue.is_empty() && Self::settled(i, last))
            })
            .map(|i| {
                i.queue
                    .front()
                    .map_or(i.frontier, |(t, _)| (*t).min(i.frontier))
            })
            .min()
            .unwrap_or(Time::END)
    }

    fn react_at(
        &mut self,
        op: &mut dyn Operator,
        inputs: &mut [InputState],
        time: Time,
    ) -> Result<(), RunError> {
        for input in inputs.iter_mut().filter(|i| !i.is_trigger()) {
            while input.queue.front().is_some_and(|(t, _)| *t <= time) {
                input.latched = input.queue.pop_front().map(|(_, m)| m);
            }
        }
        let at_time: Vec<Vec<Message>> = inputs
            .iter_mut()
            .map(|i| {
                let mut msgs = Vec::new();
                if i.is_trigger() {
                    while i.queue.front().is_some_and(|(t, _)| *t == time) {
                        msgs.extend(i.queue.pop_front().map(|(_, m)| m));
                    }
                }
                msgs
            })
            .collect();
        let reactions = reactions_at(&self.node.id, inputs, at_time, time)?;
        // A streamed input reacts at one time more than once: the indices go on.
        let first = match self.reacted {
            Some((t, n)) if t == time => n,
            _ => 0,
        };
        self.reacted = Some((time, first + reactions.len() as u32));
        for (index, r) in (first..).zip(reactions) {
            let slots: Vec<InputSlot<'_>> = r
                .iter()
                .map(|(name, m)| InputSlot {
                    name,
                    message: m.as_deref(),
                })
                .collect();
            self.react(op, time, index, &slots)?;
        }
        Ok(())
    }

    /// Blocks until at least one input has news, then takes everything that is there.
    fn receive(&mut self, inputs: &mut [InputState], last: Option<Time>) -> Result<(), NodeExit> {
        let open = |hold: bool| -> Vec<usize> {
            (0..inputs.len())
                .filter(|&k| !inputs[k].ended() && inputs[k].rx.is_some())
                .filter(|&k| !(hold && inputs[k].holds_enough()))
                .collect()
        };
        // Held inputs wait while the others are awaited, but only for a moment: what the node
        // awaits may be stuck behind the held input's own sender (a producer blocked on the
        // full queue before it could send on its other outputs). Then they are read after
        // all, which costs memory, never a deadlock. Contents never depend on it.
        let (mut hold, mut readable) = (true, open(true));
        let first = loop {
            if readable.is_empty() && !hold {
                // Everything ended but the watermark is not END: cannot happen, all inputs at
                // END give END. Guard against a silent hang all the same.
                unreachable!("node `{}` waits on no open input", self.node.id);
            }
            let mut select = Select::new();
            for &k in &readable {
                select.recv(inputs[k].rx.as_ref().expect("open inputs have a receiver"));
            }
            let ready = match (hold, readable.is_empty()) {
                (true, true) => None,
                (true, false) => select.ready_timeout(HOLD_PATIENCE).ok(),
                (false, _) => Some(select.ready()),
            };
            match ready {
                Some(i) => break readable[i],
                None => (hold, readable) = (false, open(false)),
            }
        };
        let open = readable;
        self.chaos.perturb();
        for &k in std::iter::once(&first).chain(open.iter().filter(|&&k| k != first)) {
            loop {
                let event = match inputs[k].rx.as_ref().expect("open").try_recv() {
                    Ok(e) => e,
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => {
                        if inputs[k].ended() {
                            break;
                        }
                        return Err(NodeExit::Upstream(UpstreamFailed));
                    }
                };
                self.accept(&mut inputs[k], event, last)?;
                if inputs[k].ended() || (hold && inputs[k].holds_enough()) {
                    break;
                }
            }
        }
        Ok(())
    }

    fn accept(
        &self,
        input: &mut InputState,
        event: Event,
        last: Option<Time>,
    ) -> Result<(), RunError> {
        match event {
            Event::Message(m) => {
                let time = input.deliver_time(m.header.time);
                if let Some(max) = input.spec.feedback {
                    if time.iteration > max {
                        return Err(RunError::FeedbackLimit {
                            node: self.node.id.clone(),
                            input: input.spec.name.clone(),
                            max,
                            t: format_nanos(time.t),
                        });
                    }
                    if last.is_none_or(|l| l.t != time.t) {
                        return Err(RunError::FeedbackOutOfStep {
                            node: self.node.id.clone(),
                            input: input.spec.name.clone(),
                            time,
                            last: last.map_or("none yet".into(), |l| format!("at t={l}")),
                        });
                    }
                }
                input.frontier = input.frontier.max(time);
                input.queue.push_back((time, m));
                if input.spec.mode == QueueMode::Lossy && input.queue.len() > input.spec.depth {
                    input.queue.pop_front();
                    input.drops += 1;
                }
            }
            Event::Watermark(w) => input.frontier = input.frontier.max(input.deliver_time(w)),
            Event::End => input.frontier = Time::END,
        }
        Ok(())
    }
}

/// The reactions at `time`, in the order of DESIGN.md: the `all` joins first (one per
/// message of each joined input: they must have the same number), then every `any`
/// message by input order; each as the slots the operator sees (latched inputs show
/// their latest value).
#[allow(clippy::type_complexity)]
fn reactions_at(
    node: &str,
    inputs: &[InputState],
    mut at_time: Vec<Vec<Message>>,
    time: Time,
) -> Result<Vec<Vec<(String, Option<Message>)>>, RunError> {
    let joined: Vec<usize> = (0..inputs.len())
        .filter(|&k| inputs[k].spec.trigger == Trigger::All)
        .collect();
    let slots = |active: &dyn Fn(usize) -> Option<Message>| -> Vec<(String, Option<Message>)> {
        inputs
            .iter()
            .enumerate()
            .map(|(k, i)| {
                let m = if i.is_trigger() {
                    active(k)
                } else {
                    i.latched.clone()
                };
                (i.spec.name.clone(), m)
            })
            .collect()
    };
    let mut reactions: Vec<Vec<(String, Option<Message>)>> = Vec::new();
    if joined.iter().any(|&k| !at_time[k].is_empty()) {
        let counts: Vec<usize> = joined.iter().map(|&k| at_time[k].len()).collect();
        if counts.iter().any(|&c| c != counts[0]) {
            let described: Vec<String> = joined
                .iter()
                .zip(&counts)
                .map(|(&k, c)| format!("`{}` has {c}", inputs[k].spec.name))
                .collect();
            return Err(RunError::Join {
                node: node.to_owned(),
                input: inputs[joined[0]].spec.name.clone(),
                time,
                counts: described.join(", "),
            });
        }
        for round in 0..counts[0] {
            reactions.push(slots(&|k| {
                at_time[k]
                    .get(round)
                    .filter(|_| joined.contains(&k))
                    .cloned()
            }));
        }
    }
    for k in 0..inputs.len() {
        if inputs[k].spec.trigger != Trigger::Any {
            continue;
        }
        for m in std::mem::take(&mut at_time[k]) {
            reactions.push(slots(&|j| (j == k).then(|| m.clone())));
        }
    }
    Ok(reactions)
}
