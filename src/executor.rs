//! The in-process executor: every node on its own thread, streams as channels, and the
//! determinism contract of DESIGN.md enforced by watermarks.
//!
//! A channel carries messages, watermarks ("nothing earlier than W will follow") and an end
//! marker. A node reacts at logical time T only when every input has progressed past T, and
//! then in a fixed order: `all` joins first, then `any` messages by input order and sequence
//! number; latched inputs show their latest value at or before T. A feedback input delivers
//! what was sent at (t, i) at (t, i + 1) and may only carry messages for the time the node
//! last reacted at; before moving on to a later time the node waits until the loop has
//! confirmed that nothing more comes back. Nothing here depends on thread timing, which the
//! chaos option proves by injecting random sleeps and yields everywhere.

use crate::dataflow::{Dataflow, Input, Node, Source, StreamRef};
use crate::descriptor::{QueueMode, Trigger};
use crate::digest::{StreamDigest, run_digest};
use crossbeam_channel::{Receiver, Select, Sender, TryRecvError};
use dallebot_node::{Context, InputSlot, Operator, OperatorError, Reaction};
use dallebot_shm::ipc;
use dallebot_shm::net::NetPublisher;
use dallebot_shm::wire::{WireEvent, WireHeader};
use dallebot_shm::{EncodedPayload, Envelope, Time, format_nanos};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A message, as handed around inside the process (shared, never copied).
pub type Message = Arc<Envelope>;

pub(crate) enum Event {
    Message(Message),
    Watermark(Time),
    End,
}

/// What a recorder or observer is told about every message, in per-stream order.
pub trait Tap: Send {
    fn message(&mut self, stream: usize, message: &Message);
}

#[derive(Default)]
pub struct RunOptions {
    /// Pace timer sources by the wall clock (live); otherwise as fast as possible.
    pub pace: bool,
    /// Inject random sleeps and yields, seeded, between deliveries and inside reactions.
    pub chaos: Option<u64>,
    /// Nodes replaced by recorded outputs: node index -> messages per output, in order.
    pub replaced: BTreeMap<usize, Vec<Vec<Message>>>,
    /// Keep every message of every stream in the report (for comparisons).
    pub collect: bool,
    /// Print progress to stderr while running.
    pub progress: bool,
    /// Set to stop sources early (Ctrl-C); the graph then drains and ends cleanly.
    pub stop: Option<Arc<AtomicBool>>,
}

#[derive(Clone, Debug)]
pub struct StreamReport {
    pub name: String,
    pub type_name: String,
    pub digest: StreamDigest,
    /// Every message, when [`RunOptions::collect`] was set.
    pub messages: Vec<Message>,
}

#[derive(Clone, Debug)]
pub struct RunReport {
    /// In [`Dataflow::streams`] order.
    pub streams: Vec<StreamReport>,
    pub digest: String,
    /// `(node.input, dropped messages)` for lossy inputs that dropped any.
    pub drops: Vec<(String, u64)>,
    pub elapsed: Duration,
}

impl RunReport {
    /// The report of a run of `df` that started at `started`, from what was seen of each
    /// stream in [`Dataflow::streams`] order; every executor reports through this.
    pub fn new(
        df: &Dataflow,
        seen: impl IntoIterator<Item = (StreamDigest, Vec<Message>)>,
        drops: Vec<(String, u64)>,
        started: Instant,
    ) -> RunReport {
        let streams: Vec<StreamReport> = df
            .streams()
            .into_iter()
            .zip(seen)
            .map(|(s, (digest, messages))| StreamReport {
                name: df.stream_name(s),
                type_name: df.nodes[s.node].spec.outputs[s.output].type_name.to_owned(),
                digest,
                messages,
            })
            .collect();
        let digest = run_digest(streams.iter().map(|s| (s.name.as_str(), &s.digest)));
        RunReport {
            streams,
            digest,
            drops,
            elapsed: started.elapsed(),
        }
    }

    pub fn messages(&self) -> u64 {
        self.streams.iter().map(|s| s.digest.messages).sum()
    }

    /// False when a lossy input dropped messages: the content then depends on timing.
    pub fn replayable(&self) -> bool {
        self.drops.is_empty()
    }

    pub fn summary_line(&self) -> String {
        let mut line = format!(
            "{} messages on {} streams in {:.2?}, digest {}",
            self.messages(),
            self.streams.len(),
            self.elapsed,
            &self.digest[..16]
        );
        if !self.drops.is_empty() {
            let total: u64 = self.drops.iter().map(|(_, n)| n).sum();
            line.push_str(&format!(
                "; {total} messages dropped on lossy inputs: not replayable"
            ));
        }
        line
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("node `{node}` failed at t={time}: {error}")]
    Reaction {
        node: String,
        time: Time,
        error: OperatorError,
    },
    #[error("node `{node}`: cannot build operator `{operator}`: {error}")]
    Build {
        node: String,
        operator: String,
        error: OperatorError,
    },
    #[error(
        "node `{node}`, input `{input}`: `all` joins one message of each `all` input at the same time, but at t={time} {counts}"
    )]
    Join {
        node: String,
        input: String,
        time: Time,
        counts: String,
    },
    #[error(
        "node `{node}`, feedback input `{input}`: a message went round the loop more than {max} times at t={t}"
    )]
    FeedbackLimit {
        node: String,
        input: String,
        max: u32,
        t: String,
    },
    #[error(
        "node `{node}`, feedback input `{input}`: a message for t={time} arrived, but the node's last reaction was {last}; a loop may only feed back to the time it came from"
    )]
    FeedbackOutOfStep {
        node: String,
        input: String,
        time: Time,
        last: String,
    },
    #[error("node `{node}`: {error}")]
    Transport { node: String, error: String },
    #[error("node `{node}`: an upstream node went away without ending its stream")]
    UpstreamGone { node: String },
    #[error("node `{node}` crashed ({status}); last lines of its stderr:\n{stderr}")]
    Crashed {
        node: String,
        status: String,
        stderr: String,
    },
    #[error("{0}")]
    Processes(String),
    #[error("node `{node}` thread panicked: {message}")]
    Panic { node: String, message: String },
    #[error("{}", .0.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("\n"))]
    Many(Vec<RunError>),
}

/// Fails in a node that stopped because an upstream node failed; not reported on its own.
struct UpstreamFailed;

enum NodeExit {
    Failed(RunError),
    Upstream(UpstreamFailed),
}

impl From<RunError> for NodeExit {
    fn from(e: RunError) -> Self {
        NodeExit::Failed(e)
    }
}

/// Shared counters for the progress line.
#[derive(Default)]
struct Progress {
    messages: AtomicU64,
    latest_t: AtomicU64,
}

/// Where an output's messages go: a node thread of this process, or another process's
/// subscriber through shared memory.
pub(crate) enum Sink {
    Local(Sender<Event>),
    /// Subscribers on this host.
    Shm(Arc<ipc::Publisher>),
    /// Subscribers on other machines.
    Net(Arc<NetPublisher>),
}

impl Sink {
    fn send(&self, event: Event) -> Result<(), String> {
        let header = || match &event {
            Event::Message(m) => WireHeader::for_message(&m.header, m.payload.len()),
            Event::Watermark(w) => WireHeader::for_event(&WireEvent::Watermark(*w)),
            Event::End => WireHeader::for_event(&WireEvent::End),
        };
        let payload: &[u8] = match &event {
            Event::Message(m) => &m.payload,
            _ => &[],
        };
        match self {
            // A subscriber that has ended needs nothing more.
            Sink::Local(tx) => {
                let _ = tx.send(event);
                Ok(())
            }
            Sink::Shm(p) => p
                .send_parts(header(), payload)
                .map(|_| ())
                .map_err(|e| e.to_string()),
            Sink::Net(p) => p
                .send_parts(
                    header(),
                    match &event {
                        Event::Message(m) => m.payload.clone(),
                        _ => bytes::Bytes::new(),
                    },
                )
                .map_err(|e| e.to_string()),
        }
    }
}

pub(crate) struct Outputs {
    node: String,
    streams: Vec<String>,
    stream_ids: Vec<usize>,
    subscribers: Vec<Vec<Sink>>,
    seq: Vec<u64>,
    digests: Vec<StreamDigest>,
    collected: Vec<Vec<Message>>,
    collect: bool,
    tap: Option<Sender<(usize, Message)>>,
    watermark: Time,
}

impl Outputs {
    fn transport(&self, error: String) -> RunError {
        RunError::Transport {
            node: self.node.clone(),
            error,
        }
    }

    fn emit(
        &mut self,
        output: usize,
        time: Time,
        payload: EncodedPayload,
        chaos: &mut Chaos,
    ) -> Result<(), RunError> {
        let env = Envelope::new(&self.streams[output], self.seq[output], time, payload);
        self.seq[output] += 1;
        self.forward(output, Arc::new(env), chaos)
    }

    /// Delivers a message that already has its header (own or recorded).
    fn forward(&mut self, output: usize, msg: Message, chaos: &mut Chaos) -> Result<(), RunError> {
        self.digests[output].update(&msg);
        if self.collect {
            self.collected[output].push(msg.clone());
        }
        if let Some(tap) = &self.tap {
            // A recorder that went away has reported its own error.
            let _ = tap.send((self.stream_ids[output], msg.clone()));
        }
        for sub in &self.subscribers[output] {
            chaos.perturb();
            sub.send(Event::Message(msg.clone()))
                .map_err(|e| self.transport(e))?;
        }
        Ok(())
    }

    fn finish(self) -> Vec<(StreamDigest, Vec<Message>)> {
        self.digests.into_iter().zip(self.collected).collect()
    }

    fn advance(&mut self, w: Time) -> Result<(), RunError> {
        if w > self.watermark {
            self.watermark = w;
            for sub in self.subscribers.iter().flatten() {
                sub.send(if w == Time::END {
                    Event::End
                } else {
                    Event::Watermark(w)
                })
                .map_err(|e| self.transport(e))?;
            }
        }
        Ok(())
    }
}

/// Random sleeps and yields for schedule-perturbation tests; a no-op otherwise.
struct Chaos(Option<ChaCha8Rng>);

impl Chaos {
    fn new(seed: Option<u64>, node: usize) -> Chaos {
        Chaos(seed.map(|s| {
            ChaCha8Rng::seed_from_u64(s ^ (node as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
        }))
    }
    fn perturb(&mut self) {
        if let Some(rng) = &mut self.0 {
            match rng.random_range(0..8u8) {
                0..=3 => {}
                4 | 5 => std::thread::yield_now(),
                _ => std::thread::sleep(Duration::from_micros(rng.random_range(1..300))),
            }
        }
    }
}

struct InputState {
    spec: Input,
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

    fn deliver_time(&self, t: Time) -> Time {
        if self.spec.feedback.is_some() {
            t.next_iteration()
        } else {
            t
        }
    }
}

/// Runs a validated dataflow to the end on threads in this process.
pub fn run(
    df: &Dataflow,
    options: RunOptions,
    tap: Option<Box<dyn Tap>>,
) -> Result<RunReport, RunError> {
    let started = Instant::now();
    let all_streams = df.streams();
    let stream_index: BTreeMap<StreamRef, usize> = all_streams
        .iter()
        .enumerate()
        .map(|(i, s)| (*s, i))
        .collect();

    // One channel per edge. Edges into replaced nodes are not built: nothing reads them.
    let mut subscribers: Vec<Vec<Vec<Sink>>> = df
        .nodes
        .iter()
        .map(|n| (0..n.spec.outputs.len()).map(|_| Vec::new()).collect())
        .collect();
    let mut receivers: Vec<Vec<Option<Receiver<Event>>>> = Vec::new();
    for (i, node) in df.nodes.iter().enumerate() {
        let mut rxs = Vec::new();
        for input in &node.inputs {
            if options.replaced.contains_key(&i) {
                rxs.push(None);
                continue;
            }
            // Feedback edges never block: a full loop could otherwise deadlock on itself.
            let (tx, rx) = if input.feedback.is_some() || input.mode == QueueMode::Lossy {
                crossbeam_channel::unbounded()
            } else {
                crossbeam_channel::bounded(input.depth)
            };
            subscribers[input.from.node][input.from.output].push(Sink::Local(tx));
            rxs.push(Some(rx));
        }
        receivers.push(rxs);
    }

    let (tap_tx, tap_thread) = match tap {
        Some(mut tap) => {
            let (tx, rx) = crossbeam_channel::unbounded::<(usize, Message)>();
            let handle = std::thread::Builder::new()
                .name("dallebot-tap".into())
                .spawn(move || {
                    for (stream, msg) in rx {
                        tap.message(stream, &msg);
                    }
                })
                .expect("spawn the tap thread");
            (Some(tx), Some(handle))
        }
        None => (None, None),
    };

    let progress = Arc::new(Progress::default());
    let done = Arc::new(AtomicBool::new(false));
    let monitor = options.progress.then(|| {
        let progress = progress.clone();
        let done = done.clone();
        std::thread::spawn(move || {
            let mut shown = false;
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(250));
                eprint!(
                    "\r  running: {} messages, logical time {}   ",
                    progress.messages.load(Ordering::Relaxed),
                    format_nanos(progress.latest_t.load(Ordering::Relaxed))
                );
                shown = true;
            }
            if shown {
                eprint!("\r{:60}\r", "");
            }
        })
    });

    let stop = options.stop.clone().unwrap_or_default();
    let mut handles = Vec::new();
    for (i, node) in df.nodes.iter().enumerate() {
        let outputs = Outputs {
            node: node.id.clone(),
            streams: (0..node.spec.outputs.len())
                .map(|o| node.stream(o))
                .collect(),
            stream_ids: (0..node.spec.outputs.len())
                .map(|output| stream_index[&StreamRef { node: i, output }])
                .collect(),
            subscribers: std::mem::take(&mut subscribers[i]),
            seq: vec![0; node.spec.outputs.len()],
            digests: vec![StreamDigest::default(); node.spec.outputs.len()],
            collected: vec![Vec::new(); node.spec.outputs.len()],
            collect: options.collect,
            tap: tap_tx.clone(),
            watermark: Time::ZERO,
        };
        let worker = Worker {
            node: node.clone(),
            seed: df.seed,
            outputs,
            chaos: Chaos::new(options.chaos, i),
            progress: progress.clone(),
        };
        let job: Box<dyn FnOnce() -> NodeDone + Send> =
            if let Some(recorded) = options.replaced.get(&i) {
                let recorded = recorded.clone();
                Box::new(move || worker.replay(recorded))
            } else if let Some(source) = node.source {
                let stop = stop.clone();
                let pace = options.pace.then_some(started);
                Box::new(move || worker.source(source, pace, &stop))
            } else {
                let rxs = std::mem::take(&mut receivers[i]);
                Box::new(move || worker.reactive(rxs))
            };
        let handle = std::thread::Builder::new()
            .name(format!("node-{}", node.id))
            .spawn(job)
            .expect("spawn a node thread");
        handles.push((node.id.clone(), handle));
    }
    drop(tap_tx);

    let mut errors = Vec::new();
    let mut per_node: Vec<Vec<(StreamDigest, Vec<Message>)>> = Vec::new();
    let mut drops = Vec::new();
    for (id, handle) in handles {
        match handle.join() {
            Ok(done) => {
                if let Err(NodeExit::Failed(e)) = done.result {
                    errors.push(e);
                }
                drops.extend(done.drops);
                per_node.push(done.streams);
            }
            Err(panic) => {
                let message = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "unknown panic".into());
                errors.push(RunError::Panic { node: id, message });
            }
        }
    }
    if let Some(t) = tap_thread {
        let _ = t.join();
    }
    done.store(true, Ordering::Relaxed);
    if let Some(m) = monitor {
        let _ = m.join();
    }
    if !errors.is_empty() {
        return Err(if errors.len() == 1 {
            errors.remove(0)
        } else {
            RunError::Many(errors)
        });
    }
    Ok(RunReport::new(
        df,
        per_node.into_iter().flatten(),
        drops,
        started,
    ))
}

/// Runs node `index` of `df` on this thread, reading `inputs` and writing to `sinks`: the
/// body of a node process. Returns the lossy-input drops.
pub(crate) fn run_node(
    df: &Dataflow,
    index: usize,
    inputs: Vec<Option<Receiver<Event>>>,
    sinks: Vec<Vec<Sink>>,
    pace: Option<Instant>,
    stop: &AtomicBool,
) -> Result<Vec<(String, u64)>, RunError> {
    let node = &df.nodes[index];
    let n = node.spec.outputs.len();
    let worker = Worker {
        node: node.clone(),
        seed: df.seed,
        outputs: Outputs {
            node: node.id.clone(),
            streams: (0..n).map(|o| node.stream(o)).collect(),
            stream_ids: vec![0; n],
            subscribers: sinks,
            seq: vec![0; n],
            digests: vec![StreamDigest::default(); n],
            collected: vec![Vec::new(); n],
            collect: false,
            tap: None,
            watermark: Time::ZERO,
        },
        chaos: Chaos::new(None, index),
        progress: Arc::default(),
    };
    let done = match node.source {
        Some(source) => worker.source(source, pace, stop),
        None => worker.reactive(inputs),
    };
    match done.result {
        Ok(()) => Ok(done.drops),
        Err(NodeExit::Failed(e)) => Err(e),
        Err(NodeExit::Upstream(UpstreamFailed)) => Err(RunError::UpstreamGone {
            node: node.id.clone(),
        }),
    }
}

/// What a node thread hands back when it ends.
struct NodeDone {
    /// Per output: digest and (when collecting) the messages. The senders are gone by now,
    /// so downstream nodes and the tap see this node's streams closed.
    streams: Vec<(StreamDigest, Vec<Message>)>,
    /// `(node.input, dropped)` for lossy inputs that dropped messages.
    drops: Vec<(String, u64)>,
    result: Result<(), NodeExit>,
}

impl NodeDone {
    fn new(outputs: Outputs, result: Result<(), NodeExit>) -> NodeDone {
        NodeDone {
            streams: outputs.finish(),
            drops: Vec::new(),
            result,
        }
    }
}

struct Worker {
    node: Node,
    seed: u64,
    outputs: Outputs,
    chaos: Chaos,
    progress: Arc<Progress>,
}

impl Worker {
    fn build(&self) -> Result<Box<dyn Operator>, RunError> {
        (self.node.spec.build)(&self.node.params).map_err(|error| RunError::Build {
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
        let chaos = &mut self.chaos;
        let mut hook = || chaos.perturb();
        let result = op.react(&mut Context::new(Reaction {
            node_id: &self.node.id,
            time,
            seed: self.seed,
            index,
            params: &self.node.params,
            inputs,
            outputs: &self.node.spec.outputs,
            sent: &mut sent,
            hook: Some(&mut hook),
        }));
        result.map_err(|error| RunError::Reaction {
            node: self.node.id.clone(),
            time,
            error,
        })?;
        let n = sent.len() as u64;
        for (output, payload) in sent {
            self.outputs.emit(output, time, payload, &mut self.chaos)?;
        }
        self.progress.messages.fetch_add(n, Ordering::Relaxed);
        self.progress.latest_t.fetch_max(time.t, Ordering::Relaxed);
        Ok(())
    }

    fn source(mut self, source: Source, pace: Option<Instant>, stop: &AtomicBool) -> NodeDone {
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
        NodeDone::new(self.outputs, result.and(end))
    }

    /// Stands in for a node with its recorded outputs, in recorded order.
    fn replay(mut self, recorded: Vec<Vec<Message>>) -> NodeDone {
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
        NodeDone::new(self.outputs, result.map_err(NodeExit::Failed))
    }

    fn reactive(mut self, rxs: Vec<Option<Receiver<Event>>>) -> NodeDone {
        let mut inputs: Vec<InputState> = self
            .node
            .inputs
            .iter()
            .cloned()
            .zip(rxs)
            .map(|(spec, rx)| InputState {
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
            self.outputs.subscribers.clear();
        }
        let drops = inputs
            .iter()
            .filter(|i| i.drops > 0)
            .map(|i| (format!("{}.{}", self.node.id, i.spec.name), i.drops))
            .collect();
        NodeDone {
            streams: self.outputs.finish(),
            drops,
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
            _ => i.frontier > time,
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
        let mut at_time: Vec<Vec<Message>> = inputs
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
        let joined: Vec<usize> = (0..inputs.len())
            .filter(|&k| inputs[k].spec.trigger == Trigger::All)
            .collect();
        let mut index = 0u32;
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
                    node: self.node.id.clone(),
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
        for r in reactions {
            let slots: Vec<InputSlot<'_>> = r
                .iter()
                .map(|(name, m)| InputSlot {
                    name,
                    message: m.as_deref(),
                })
                .collect();
            self.react(op, time, index, &slots)?;
            index += 1;
        }
        Ok(())
    }

    /// Blocks until at least one input has news, then takes everything that is there.
    fn receive(&mut self, inputs: &mut [InputState], last: Option<Time>) -> Result<(), NodeExit> {
        let open: Vec<usize> = (0..inputs.len())
            .filter(|&k| !inputs[k].ended() && inputs[k].rx.is_some())
            .collect();
        if open.is_empty() {
            // Everything ended but the watermark is not END: cannot happen, all inputs at END
            // give END. Guard against a silent hang all the same.
            unreachable!("node `{}` waits on no open input", self.node.id);
        }
        let mut select = Select::new();
        for &k in &open {
            select.recv(inputs[k].rx.as_ref().expect("open inputs have a receiver"));
        }
        let ready = select.ready();
        let first = open[ready];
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
                if inputs[k].ended() {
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

#[cfg(test)]
mod tests {
    use super::*;
    use dallebot_node::{OperatorSpec, PortSpec, Registry};

    /// Sends its input twice per reaction, slowly: for join and queue tests.
    struct Twice;
    impl Operator for Twice {
        fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
            let n = ctx.require::<u64>("n")? as f64;
            // Slower than its producer, so that a lossy queue in front of it overflows.
            std::thread::sleep(Duration::from_millis(5));
            ctx.send("out", &n)?;
            ctx.send("out", &n)
        }
    }

    fn registry() -> Registry {
        let mut r = crate::registry();
        r.register(OperatorSpec {
            name: "twice",
            summary: "test",
            inputs: vec![PortSpec::of::<u64>("n")],
            outputs: vec![PortSpec::of::<f64>("out")],
            params: vec![],
            build: |_| Ok(Box::new(Twice)),
        });
        r
    }

    const TICKS: &str = "nodes:\n  - id: tick\n    operator: counter\n    source: { timer: { period: 1ms, count: 4 } }\n";

    fn run_text(text: &str) -> Result<RunReport, RunError> {
        let df = Dataflow::from_text("t.yaml", text, &registry(), &[]).unwrap();
        run(
            &df,
            RunOptions {
                collect: true,
                ..RunOptions::default()
            },
            None,
        )
    }

    fn values(report: &RunReport, stream: &str) -> Vec<(Time, f64)> {
        let s = report.streams.iter().find(|s| s.name == stream).unwrap();
        s.messages
            .iter()
            .map(|m| (m.header.time, m.decode::<f64>().unwrap()))
            .collect()
    }

    #[test]
    fn latched_input_shows_the_latest_value() {
        let text = format!(
            "{TICKS}  - id: g\n    operator: constant\n    source: once\n    params: {{ value: 2.5 }}\n  - id: s\n    operator: scale\n    inputs:\n      n: {{ from: tick/n }}\n      gain: {{ from: g/value, trigger: latched }}\n    params: {{ offset: 1 }}\n"
        );
        let r = run_text(&text).unwrap();
        let got = values(&r, "s/scaled");
        let want: Vec<(Time, f64)> = (0..4)
            .map(|k| (Time::at(k * 1_000_000), k as f64 * 2.5 + 1.0))
            .collect();
        assert_eq!(got, want);
    }

    #[test]
    fn all_joins_one_message_of_each_at_the_same_time() {
        let text = format!(
            "{TICKS}  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: tick/n }}\n  - id: sum\n    operator: sum\n    inputs:\n      a: {{ from: sq/squared, trigger: all }}\n      b: {{ from: sq/squared, trigger: all }}\n"
        );
        let r = run_text(&text).unwrap();
        let got: Vec<f64> = values(&r, "sum/total")
            .into_iter()
            .map(|(_, v)| v)
            .collect();
        assert_eq!(got, vec![0.0, 2.0, 8.0, 18.0]);

        let broken = format!(
            "{TICKS}  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: tick/n }}\n  - id: tw\n    operator: twice\n    inputs:\n      n: {{ from: tick/n }}\n  - id: sum\n    operator: sum\n    inputs:\n      a: {{ from: sq/squared, trigger: all }}\n      b: {{ from: tw/out, trigger: all }}\n"
        );
        match run_text(&broken) {
            Err(RunError::Join { node, counts, .. }) => {
                assert_eq!(node, "sum");
                assert_eq!(counts, "`a` has 1, `b` has 2");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn feedback_runs_in_iterations_of_one_time_and_is_bounded() {
        let lp = |max: u32| {
            format!(
                "nodes:\n  - id: v\n    operator: constant\n    source: once\n    params: {{ value: 2 }}\n  - id: nw\n    operator: newton\n    inputs:\n      value: {{ from: v/value }}\n      retry: {{ from: cv/retry, feedback: true, max_iterations: {max} }}\n  - id: cv\n    operator: converged\n    inputs:\n      estimate: {{ from: nw/estimate }}\n    params: {{ tolerance: 1e-12 }}\n"
            )
        };
        let r = run_text(&lp(16)).unwrap();
        let roots = values(&r, "cv/root");
        assert_eq!(roots.len(), 1);
        let (time, root) = roots[0];
        assert_eq!(time.t, 0);
        assert!(time.iteration > 2, "it took a few rounds: {time}");
        assert!((root - 2f64.sqrt()).abs() < 1e-12);
        match run_text(&lp(2)) {
            Err(RunError::FeedbackLimit {
                node, input, max, ..
            }) => {
                assert_eq!((node.as_str(), input.as_str(), max), ("nw", "retry", 2));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn failures_name_the_node_and_time() {
        let neg = "nodes:\n  - id: v\n    operator: constant\n    source: once\n    params: { value: -4 }\n  - id: nw\n    operator: newton\n    inputs:\n      value: { from: v/value }\n      retry: { from: cv/retry, feedback: true }\n  - id: cv\n    operator: converged\n    inputs:\n      estimate: { from: nw/estimate }\n";
        let err = run_text(neg).unwrap_err().to_string();
        assert_eq!(
            err,
            "node `nw` failed at t=0s: input `value`: -4 has no real square root"
        );
        let zero_tol = neg.replace(
            "estimate: { from: nw/estimate }\n",
            "estimate: { from: nw/estimate }\n    params: { tolerance: 0 }\n",
        );
        let err = run_text(&zero_tol).unwrap_err().to_string();
        assert!(
            err.contains("node `cv`: cannot build operator `converged`: parameter `tolerance`"),
            "{err}"
        );
    }

    #[test]
    fn a_lossy_input_counts_its_drops() {
        let text = "nodes:\n  - id: tick\n    operator: counter\n    source: { timer: { period: 1ms, count: 200 } }\n  - id: tw\n    operator: twice\n    inputs:\n      n: { from: tick/n, queue: { depth: 1, mode: lossy } }\n";
        let r = run_text(text).unwrap();
        let dropped: u64 = r.drops.iter().map(|(_, n)| n).sum();
        let handled = values(&r, "tw/out").len() as u64 / 2;
        assert_eq!(
            handled + dropped,
            200,
            "every message is either handled or counted"
        );
        assert!(dropped > 0, "a 1 ms consumer of a burst drops some");
        assert_eq!(r.drops[0].0, "tw.n");
        assert!(!r.replayable());
    }
}
