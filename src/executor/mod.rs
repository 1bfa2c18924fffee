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

mod outputs;
mod worker;

pub(crate) use outputs::Sink;
use outputs::{Chaos, Outputs};
use worker::{NodeDone, Worker};

use crate::dataflow::Dataflow;
use crate::descriptor::QueueMode;
use crate::digest::{StreamDigest, run_digest};
use crate::profile::{Clock, Profile, Span};
use crossbeam_channel::{Receiver, Sender};
use dallebot_node::{OperatorError, PULSE_PERIOD, Pulse};
use dallebot_shm::{Envelope, Time, format_nanos};
use std::collections::BTreeMap;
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
    /// Real hardware may move (`dallebot run --confirm`; see `Context::confirmed`).
    pub confirmed: bool,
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
    /// The run was asked to stop (Ctrl-C) and its sources ended early.
    pub stopped: bool,
    /// Every node's work, timed: no digest depends on it.
    pub profile: Profile,
}

/// What the nodes of a run said when they ended, besides their streams.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Ended {
    /// `(node.input, dropped messages)` for lossy inputs that dropped any.
    pub drops: Vec<(String, u64)>,
    /// Each node's build and reactions, timed.
    pub spans: Vec<Span>,
}

impl Ended {
    pub fn extend(&mut self, other: Ended) {
        self.drops.extend(other.drops);
        self.spans.extend(other.spans);
    }
}

impl RunReport {
    /// The report of a run of `df` that started at `started`, from what was seen of each
    /// stream in [`Dataflow::streams`] order; every executor reports through this.
    pub fn new(
        df: &Dataflow,
        seen: impl IntoIterator<Item = (StreamDigest, Vec<Message>)>,
        ended: Ended,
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
        let elapsed = started.elapsed();
        RunReport {
            streams,
            digest,
            drops: ended.drops,
            elapsed,
            stopped: false,
            profile: Profile::new(started, elapsed, ended.spans),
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

/// Runs a validated dataflow to the end on threads in this process.
pub fn run(
    df: &Dataflow,
    options: RunOptions,
    tap: Option<Box<dyn Tap>>,
) -> Result<RunReport, RunError> {
    let started = Instant::now();
    let clock = Clock::now();
    let (mut subscribers, mut receivers) = channels(df, &options);
    let (tap_tx, tap_thread) = match tap {
        Some(tap) => {
            let (tx, handle) = spawn_tap(tap);
            (Some(tx), Some(handle))
        }
        None => (None, None),
    };
    let progress = Arc::new(Progress::default());
    let done = Arc::new(AtomicBool::new(false));
    let monitor = options
        .progress
        .then(|| spawn_progress_line(progress.clone(), done.clone()));

    let stop = options.stop.clone().unwrap_or_default();
    // In one process the coordinator is this process: the pulse beats while it runs.
    let pulse = Pulse::default();
    let beating = spawn_pulse(pulse.clone(), done.clone());
    let mut handles = Vec::new();
    // Streams are numbered in `Dataflow::streams` order: node by node, output by output.
    let mut first_stream = 0;
    for (i, node) in df.nodes.iter().enumerate() {
        let n = node.spec.outputs.len();
        let stream_ids = (first_stream..first_stream + n).collect();
        first_stream += n;
        let outputs = Outputs::new(
            node,
            stream_ids,
            std::mem::take(&mut subscribers[i]),
            options.collect,
            tap_tx.clone(),
        );
        let worker = Worker::new(
            node,
            df.seed,
            outputs,
            Chaos::new(options.chaos, i),
            progress.clone(),
            (pulse.clone(), options.confirmed),
            clock,
        );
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

    let joined = join_nodes(handles);
    if let Some(t) = tap_thread {
        let _ = t.join();
    }
    done.store(true, Ordering::Relaxed);
    if let Some(m) = monitor {
        let _ = m.join();
    }
    let _ = beating.join();
    let (per_node, ended) = joined?;
    let mut report = RunReport::new(df, per_node.into_iter().flatten(), ended, started);
    report.stopped = stop.load(Ordering::Relaxed);
    Ok(report)
}

/// Beats `pulse` every [`PULSE_PERIOD`] until `done`.
fn spawn_pulse(pulse: Pulse, done: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    std::thread::Builder::new()
        .name("dallebot-pulse".into())
        .spawn(move || {
            while !done.load(Ordering::Relaxed) {
                pulse.beat();
                std::thread::sleep(PULSE_PERIOD);
            }
        })
        .expect("spawn the pulse thread")
}

/// Each output's subscribers and each input's receiver: one channel per edge. Edges into
/// replaced nodes are not built: nothing reads them.
#[allow(clippy::type_complexity)]
fn channels(
    df: &Dataflow,
    options: &RunOptions,
) -> (Vec<Vec<Vec<Sink>>>, Vec<Vec<Option<Receiver<Event>>>>) {
    let mut subscribers: Vec<Vec<Vec<Sink>>> = df
        .nodes
        .iter()
        .map(|n| (0..n.spec.outputs.len()).map(|_| Vec::new()).collect())
        .collect();
    let mut receivers = Vec::new();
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
    (subscribers, receivers)
}

/// Messages that may wait for the tap. Beyond this the nodes wait for the recorder: a
/// producer faster than the disk is slowed down, never buffered without bound.
const TAP_DEPTH: usize = 1024;

/// The tap on a thread of its own: node threads wait for a recorder's disk only when it falls
/// [`TAP_DEPTH`] messages behind.
fn spawn_tap(mut tap: Box<dyn Tap>) -> (Sender<(usize, Message)>, std::thread::JoinHandle<()>) {
    let (tx, rx) = crossbeam_channel::bounded::<(usize, Message)>(TAP_DEPTH);
    let handle = std::thread::Builder::new()
        .name("dallebot-tap".into())
        .spawn(move || {
            for (stream, msg) in rx {
                tap.message(stream, &msg);
            }
        })
        .expect("spawn the tap thread");
    (tx, handle)
}

/// A progress line on stderr, four times a second, until `done`.
fn spawn_progress_line(
    progress: Arc<Progress>,
    done: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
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
}

/// Per node its streams, and what the nodes said when they ended; or every node's error.
type Joined = (Vec<Vec<(StreamDigest, Vec<Message>)>>, Ended);

fn join_nodes(
    handles: Vec<(String, std::thread::JoinHandle<NodeDone>)>,
) -> Result<Joined, RunError> {
    let mut errors = Vec::new();
    let mut per_node = Vec::new();
    let mut ended = Ended::default();
    for (id, handle) in handles {
        match handle.join() {
            Ok(done) => {
                if let Err(NodeExit::Failed(e)) = done.result {
                    errors.push(e);
                }
                ended.extend(Ended {
                    drops: done.drops,
                    spans: done.spans,
                });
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
    match errors.len() {
        0 => Ok((per_node, ended)),
        1 => Err(errors.remove(0)),
        _ => Err(RunError::Many(errors)),
    }
}

/// Runs node `index` of `df` on this thread, reading `inputs` and writing to `sinks`: the
/// body of a node process. Returns its lossy inputs' drops and its spans.
pub(crate) fn run_node(
    df: &Dataflow,
    index: usize,
    inputs: Vec<Option<Receiver<Event>>>,
    sinks: Vec<Vec<Sink>>,
    pace: Option<Instant>,
    stop: &AtomicBool,
    (pulse, confirmed): (Pulse, bool),
) -> Result<Ended, RunError> {
    let node = &df.nodes[index];
    let outputs = Outputs::new(node, vec![0; node.spec.outputs.len()], sinks, false, None);
    let worker = Worker::new(
        node,
        df.seed,
        outputs,
        Chaos::new(None, index),
        Arc::default(),
        (pulse, confirmed),
        Clock::now(),
    );
    let done = match node.source {
        Some(source) => worker.source(source, pace, stop),
        None => worker.reactive(inputs),
    };
    match done.result {
        Ok(()) => Ok(Ended {
            drops: done.drops,
            spans: done.spans,
        }),
        Err(NodeExit::Failed(e)) => Err(e),
        Err(NodeExit::Upstream(UpstreamFailed)) => Err(RunError::UpstreamGone {
            node: node.id.clone(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dallebot_node::{Context, Operator};
    use dallebot_node::{OperatorSpec, PortSpec, Registry};

    /// Sends its input twice per reaction, slowly: for join and queue tests.
    /// Every `n` on `every`, and a gain on `first` at the first tick only.
    struct Fork;
    impl Operator for Fork {
        fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
            let n = ctx.require::<u64>("n")?;
            if n == 0 {
                ctx.send("first", &2.0)?;
            }
            ctx.send("every", &n)
        }
    }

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

    /// Consumer reactions so far, and whether the producer waits for the first.
    static SEEN: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    static GATED: AtomicBool = AtomicBool::new(false);

    /// Sends three parts per tick on a streamed output; gated, it waits after the first
    /// until the consumer has reacted to it (which only a streamed input can do).
    struct Parts;
    impl Operator for Parts {
        fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
            let n = ctx.require::<u64>("n")?;
            for part in 0..3 {
                let before = SEEN.load(Ordering::SeqCst);
                ctx.send("part", &(n * 10 + part))?;
                if part == 0 && GATED.load(Ordering::SeqCst) {
                    let start = Instant::now();
                    while SEEN.load(Ordering::SeqCst) == before {
                        if start.elapsed() > Duration::from_secs(10) {
                            return Err(OperatorError::Failed(
                                "the consumer did not react to the first part".into(),
                            ));
                        }
                        std::thread::sleep(Duration::from_millis(1));
                    }
                }
            }
            Ok(())
        }
    }

    /// Forwards each part with a number of its reaction's randomness (which depends on
    /// the reaction's index).
    struct Seen;
    impl Operator for Seen {
        fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
            use rand::Rng;
            let part = ctx.require::<u64>("part")?;
            let _: u64 = ctx.require("n")?;
            let r: u32 = ctx.rng().random_range(0..1000);
            SEEN.fetch_add(1, Ordering::SeqCst);
            ctx.send("out", &(part as f64 + r as f64 / 1000.0))
        }
    }

    fn registry() -> Registry {
        let mut r = crate::registry();
        let seen = |streamed: bool| {
            let part = PortSpec::of::<u64>("part");
            vec![
                if streamed { part.streamed() } else { part },
                PortSpec::of::<u64>("n"),
            ]
        };
        r.register(OperatorSpec {
            name: "parts",
            summary: "test",
            inputs: vec![PortSpec::of::<u64>("n")],
            outputs: vec![PortSpec::of::<u64>("part").streamed()],
            params: vec![],
            build: |_| Ok(Box::new(Parts)),
        })
        .register(OperatorSpec {
            name: "seen_streamed",
            summary: "test",
            inputs: seen(true),
            outputs: vec![PortSpec::of::<f64>("out")],
            params: vec![],
            build: |_| Ok(Box::new(Seen)),
        })
        .register(OperatorSpec {
            name: "seen_plain",
            summary: "test",
            inputs: seen(false),
            outputs: vec![PortSpec::of::<f64>("out")],
            params: vec![],
            build: |_| Ok(Box::new(Seen)),
        });
        r.register(OperatorSpec {
            name: "fork",
            summary: "test",
            inputs: vec![PortSpec::of::<u64>("n")],
            outputs: vec![PortSpec::of::<u64>("every"), PortSpec::of::<f64>("first")],
            params: vec![],
            build: |_| Ok(Box::new(Fork)),
        });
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
    fn a_streamed_input_reacts_to_each_part_as_it_arrives_and_sees_the_same() {
        let text = |seen: &str| {
            format!(
                "{TICKS}  - id: p\n    operator: parts\n    inputs:\n      n: {{ from: tick/n }}\n  - id: s\n    operator: {seen}\n    inputs:\n      part: {{ from: p/part }}\n      n: {{ from: tick/n, trigger: latched }}\n"
            )
        };
        // Gated: the producer's reaction cannot end before the consumer reacted.
        GATED.store(true, Ordering::SeqCst);
        let streamed = run_text(&text("seen_streamed"));
        GATED.store(false, Ordering::SeqCst);
        let streamed = values(&streamed.unwrap(), "s/out");
        let plain = values(&run_text(&text("seen_plain")).unwrap(), "s/out");
        assert_eq!(streamed.len(), 12);
        // The same reactions, the same indices (the randomness), the same order.
        assert_eq!(streamed, plain);
        let parts: Vec<u64> = streamed.iter().map(|(_, v)| *v as u64).collect();
        assert_eq!(parts, [0, 1, 2, 10, 11, 12, 20, 21, 22, 30, 31, 32]);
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
        let err = Dataflow::from_text("t.yaml", &zero_tol, &crate::registry(), &[])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("node `cv`, field `params.tolerance`: `0.0` is out of range"),
            "{err}"
        );
    }

    #[test]
    fn a_full_input_held_back_never_deadlocks_on_its_own_producer() {
        // `scale` holds `n` (depth 1) while it waits for `gain`'s frontier, which `fork`
        // advances only after the batch it is blocked in: the hold must give way.
        let text = "nodes:\n  - id: tick\n    operator: counter\n    source: { timer: { period: 1ms, count: 200 } }\n  - id: fork\n    operator: fork\n    inputs:\n      n: { from: tick/n }\n  - id: scale\n    operator: scale\n    inputs:\n      n: { from: fork/every, queue: { depth: 1 } }\n      gain: { from: fork/first, trigger: latched }\n";
        let (done, result) = std::sync::mpsc::channel();
        std::thread::spawn(move || done.send(run_text(text).map(|r| values(&r, "scale/scaled"))));
        let scaled = result
            .recv_timeout(Duration::from_secs(60))
            .expect("the run deadlocked")
            .unwrap();
        assert_eq!(scaled.len(), 200);
        assert_eq!(scaled[199].1, 398.0);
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
