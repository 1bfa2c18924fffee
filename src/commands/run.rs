//! `dallebot run`: a dataflow to its end, in-process or as processes, maybe recorded.

use super::{TlsArgs, load, stop_on_ctrl_c};
use anyhow::{Context, Result};
use clap::ValueEnum;
use dallebot::RecordedRunError;
use dallebot::dataflow::Dataflow;
use dallebot::executor::{self, Message, RunOptions, Tap};
use dallebot::process::{self, ProcessOptions};
use dallebot::profile::Profile;
use dallebot_bridge::execute::Observed;
use dallebot_bridge::motion::Event;
use dallebot_operators::messages::ArmEvent;
use dallebot_shm::Payload;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

#[derive(clap::Args)]
pub struct RunArgs {
    file: PathBuf,
    /// Record every stream to this MCAP file.
    #[arg(long, value_name = "OUT.mcap")]
    record: Option<PathBuf>,
    /// Override the descriptor's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override a node parameter: `node.param=value` (repeatable).
    #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
    set: Vec<String>,
    /// Tick timers as fast as possible instead of by the wall clock (same results).
    #[arg(long)]
    fast: bool,
    /// Inject random sleeps and yields (seeded) to shake out timing dependence.
    #[arg(long, value_name = "SEED", hide = true)]
    chaos: Option<u64>,
    /// `in-process`: every node a thread of this process; `processes`: one process per
    /// node. Default: processes when the descriptor names several machines.
    #[arg(long, value_enum)]
    executor: Option<Executor>,
    /// With several machines: the one this command runs on (default: the first).
    #[arg(long)]
    machine: Option<String>,
    /// Let a real robot execute the plans of this run without asking. Without it, a
    /// Panda moves only after a yes at the prompt, which an in-process run on a terminal
    /// shows.
    #[arg(long)]
    confirm: bool,
    /// Print where the time went: per node its build, reactions and CPU time, against the
    /// run's wall time (the recording keeps the same, see `dallebot inspect --profile`).
    #[arg(long)]
    profile: bool,
    #[command(flatten)]
    tls: TlsArgs,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Executor {
    InProcess,
    Processes,
}

pub fn run(args: RunArgs) -> Result<()> {
    let mut df = load(&args.file, &args.set)?;
    if let Some(seed) = args.seed {
        df.seed = seed;
    }
    let stop = stop_on_ctrl_c();
    let executor = args.executor.unwrap_or(if df.machines.len() > 1 {
        Executor::Processes
    } else {
        Executor::InProcess
    });
    let record = args.record.as_deref();
    let watch = ArmWatch::default();
    let report = if executor == Executor::Processes {
        let options = ProcessOptions {
            exe: std::env::current_exe().context("locating the dallebot executable")?,
            pace: !args.fast,
            collect: false,
            stop: Some(stop),
            machine: args.machine,
            tls: args.tls.paths(process::Role::Coordinator)?,
            auth: args.tls.auth()?,
            confirmed: args.confirm,
        };
        dallebot::run_maybe_recorded(&df, record, |tap| {
            process::run(&df, options, Some(watch.tap(tap)))
        })
    } else {
        let options = RunOptions {
            pace: !args.fast,
            chaos: args.chaos,
            progress: std::io::stderr().is_terminal(),
            stop: Some(stop),
            confirmed: args.confirm,
            ..RunOptions::default()
        };
        dallebot::run_maybe_recorded(&df, record, |tap| {
            executor::run(&df, options, Some(watch.tap(tap)))
        })
    }
    .map_err(|e| watch.explain(e))
    .with_context(|| format!("running {}", args.file.display()))?;
    let mut line = format!("ran {}: {}", args.file.display(), report.summary_line());
    if let Some(path) = record {
        line.push_str(&format!("; recorded to {}", path.display()));
    }
    eprintln!("{line}");
    for (input, n) in &report.drops {
        eprintln!("  lossy input {input} dropped {n} messages");
    }
    if args.profile {
        println!("{}", report.profile.table());
    }
    add_timelines(&df, &report.profile, report.profile.started_ns);
    Ok(())
}

/// Puts `profile`'s timeline into the reports the `report` nodes wrote on this machine since
/// `since_ns` (nanoseconds since the Unix epoch): one written by an earlier run, or left by
/// a report node that ran on another machine, is not this run's.
pub(super) fn add_timelines(df: &Dataflow, profile: &Profile, since_ns: u64) {
    // Some filesystems keep coarse times: two seconds' grace.
    let since = std::time::UNIX_EPOCH
        + std::time::Duration::from_nanos(since_ns.saturating_sub(2_000_000_000));
    for node in df.nodes.iter().filter(|n| n.spec.name == "report") {
        let Ok(out) = node.params.text("out") else {
            continue;
        };
        let report = Path::new(out).join("report.html");
        let written = std::fs::metadata(&report).and_then(|m| m.modified());
        if written.is_ok_and(|w| w >= since)
            && let Err(e) = dallebot::profile::add_timeline(&report, profile)
        {
            eprintln!(
                "could not add the run's timeline to {}: {e}",
                report.display()
            );
        }
    }
}

/// Keeps the arm's last event while a run goes on, so that a run that fails while the arm
/// moves says where the arm was (which step, which object) and what the arm does about it.
#[derive(Clone, Default)]
struct ArmWatch(Arc<Mutex<Option<ArmEvent>>>);

impl ArmWatch {
    /// A tap that watches, then passes every message on to `inner` (the recorder's).
    fn tap(&self, inner: Option<Box<dyn Tap>>) -> Box<dyn Tap> {
        Box::new(Watching {
            last: self.0.clone(),
            inner,
        })
    }

    /// `error`, with the arm's last event when it had begun and not ended.
    fn explain(&self, error: RecordedRunError) -> anyhow::Error {
        let last = self.0.lock().expect("arm watch").take();
        let error = anyhow::Error::new(error);
        match last {
            Some(event) if !ended(&event) => error.context(format!(
                "the arm's last event: {event}; a bridge that stops hearing the run's pulse brakes the arm to rest by itself within its heartbeat timeout (see the bridge's log on the arm's machine)"
            )),
            _ => error,
        }
    }
}

struct Watching {
    last: Arc<Mutex<Option<ArmEvent>>>,
    inner: Option<Box<dyn Tap>>,
}

impl Tap for Watching {
    fn message(&mut self, stream: usize, message: &Message) {
        if message.header.type_name == ArmEvent::TYPE_NAME
            && let Ok(event) = message.decode::<ArmEvent>()
        {
            *self.last.lock().expect("arm watch") = Some(event);
        }
        if let Some(inner) = &mut self.inner {
            inner.message(stream, message);
        }
    }
}

/// Whether the arm was at rest for good after `event`.
fn ended(event: &ArmEvent) -> bool {
    use dallebot_bridge::motion::EventKind;
    matches!(
        event.observed,
        Observed::Event(Event {
            kind: EventKind::Settled | EventKind::Stopped { .. },
            ..
        })
    )
}
