//! `dallebot-bridge serve`: one order of a dataflow's arm node, executed in this process
//! (realtime set-up, memory locked) with the node's heartbeat as the watchdog's.

use anyhow::{Context, Result};
use dallebot_bridge::execute::{Observed, Outcome, execute_observed};
use dallebot_bridge::link::{Beat, BridgeEnd, Finished, Order, Report};
use dallebot_bridge::robot::Arm;
use dallebot_bridge::sim::{Pacing, SimPanda};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The arm the order runs on, as the node's parameters say.
pub struct Backend {
    pub name: String,
    pub address: Option<String>,
    pub suction: String,
    pub valve_protocol: Option<PathBuf>,
    pub cpu: Option<usize>,
    pub realtime: bool,
}

/// How long the node has to send its order and its first beat.
const ORDER_TIMEOUT: Duration = Duration::from_secs(30);
/// How long the reports still queued may take to leave once the execution ended.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(3);
/// Reports that may wait for the reporter thread; beyond, they are counted and dropped
/// (the node is gone or stuck; the journal keeps the events).
const REPORT_QUEUE: usize = 16384;

/// Log lines to stderr, which may be a pipe whose reader died with the node: a line that
/// cannot be written is lost, never a panic.
fn log(line: &str) {
    let _ = writeln!(std::io::stderr(), "dallebot-bridge: {line}");
}

/// JSON lines with wall-clock times, flushed line by line: what happened survives whatever
/// happens to the node, the coordinator or this process.
struct Journal(Option<std::fs::File>);

impl Journal {
    fn open(path: Option<&Path>) -> Result<Journal> {
        let file = path
            .map(|p| {
                std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(p)
                    .with_context(|| format!("opening the journal {}", p.display()))
            })
            .transpose()?;
        Ok(Journal(file))
    }

    fn write(&mut self, what: &str, detail: serde_json::Value) {
        let Some(file) = &mut self.0 else { return };
        let wall_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let line = json!({ "wall_ns": wall_ns, "what": what, "detail": detail });
        let _ = writeln!(file, "{line}").and_then(|_| file.flush());
    }
}

pub fn serve(link: &str, backend: &Backend, journal: Option<&Path>) -> Result<ExitCode> {
    let journal = Arc::new(Mutex::new(Journal::open(journal)?));
    let end = Arc::new(BridgeEnd::open(link).context("joining the arm node's link")?);
    let Order { plan, config } = end.order(ORDER_TIMEOUT)?;
    let note = |what: &str, detail: serde_json::Value| {
        journal.lock().expect("journal").write(what, detail);
    };
    note(
        "order",
        json!({ "link": link, "backend": backend.name, "steps": plan.steps.len() }),
    );
    let (reports, reporter) = spawn_reporter(end.clone());
    let refuse = |why: String| -> Result<ExitCode> {
        log(&why);
        note("failed", json!(why));
        let _ = reports.try_send(Report::Failed(why));
        wait_for(&reporter, FLUSH_TIMEOUT);
        Ok(ExitCode::from(1))
    };
    if let Err(e) = config.check() {
        return refuse(e.to_string());
    }
    // Fed by a dataflow, the watchdog is never off.
    if config.heartbeat_timeout == 0.0 {
        return refuse("`heartbeat_timeout` is 0 (off): an arm driven from a dataflow must stop when the run does".into());
    }
    // Nothing moves before the run's pulse is seen to advance.
    let Some(count) = advancing_beat(&end, config.heartbeat_timeout)? else {
        return refuse(
            "the run's pulse did not advance after the order: the run is gone, or the link to it"
                .into(),
        );
    };
    let heartbeat = Arc::new(AtomicU64::new(count));
    let stop = Arc::new(AtomicBool::new(false));
    let over = Arc::new(AtomicBool::new(false));
    follow_beats(end.clone(), heartbeat.clone(), over.clone());
    let mut arm: Box<dyn ArmOfOrder> = match backend.name.as_str() {
        "sim" => {
            let mut sim = SimPanda::new(config.home, SimPanda::objects_of(&plan));
            sim.pacing = Pacing::Live;
            sim.heartbeat = Some(heartbeat.clone());
            sim.stop = stop.clone();
            sim.record_trace();
            Box::new(sim)
        }
        "franka" => {
            let Some(address) = &backend.address else {
                return refuse("the franka backend needs the robot's address".into());
            };
            // A build against the stand-in drives the simulated Panda through it.
            #[cfg(not(feature = "libfranka"))]
            let plant = (address == dallebot_bridge::standin_plant::ADDRESS).then(|| {
                let sim = SimPanda::new(config.home, SimPanda::objects_of(&plan));
                standin::Plant::install(sim, config.tool_offset)
            });
            match super::franka_arm(
                address,
                &config,
                &backend.suction,
                backend.valve_protocol.as_ref(),
                backend.realtime,
            ) {
                Ok(mut arm) => {
                    arm.heartbeat = heartbeat.clone();
                    arm.stop = stop.clone();
                    #[cfg(not(feature = "libfranka"))]
                    let arm: Box<dyn ArmOfOrder> = match plant {
                        Some(plant) => Box::new(standin::Through { arm, plant }),
                        None => Box::new(arm),
                    };
                    #[cfg(feature = "libfranka")]
                    let arm: Box<dyn ArmOfOrder> = Box::new(arm);
                    arm
                }
                Err(e) => return refuse(format!("{e:#}")),
            }
        }
        other => return refuse(format!("`{other}` is not a backend; use sim or franka")),
    };
    super::stop_on_ctrl_c(stop.clone())?;
    // Realtime set-up last, on this thread only: the loop runs here.
    for warning in dallebot_bridge::rt::prepare(80, backend.cpu) {
        log(&format!("warning: {warning}"));
        note("warning", json!(warning));
    }
    let lost = AtomicU64::new(0);
    let mut observer = |o: Observed| {
        if !matches!(o, Observed::Sample(_)) {
            journal
                .lock()
                .expect("journal")
                .write("observed", serde_json::to_value(&o).unwrap_or_default());
        }
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) =
            reports.try_send(Report::Observed(o))
        {
            lost.fetch_add(1, Ordering::Relaxed);
        }
    };
    let outcome = execute_observed(plan, &config, arm.as_arm(), &mut observer);
    over.store(true, Ordering::Relaxed);
    let mut finished = arm.finish(&backend.name, outcome);
    finished.reports_lost = lost.load(Ordering::Relaxed);
    let summary = summary(&finished.outcome, finished.violations);
    log(&summary);
    note(
        "finished",
        json!({
            "summary": summary,
            "steps_done": finished.outcome.steps_done,
            "steps": finished.outcome.steps,
            "abort": finished.outcome.abort.as_ref().map(|a| a.to_string()),
            "violations": finished.violations,
            "reports_lost": finished.reports_lost,
        }),
    );
    let ok = finished.outcome.ok() && finished.violations == 0;
    let _ = reports.try_send(Report::Finished(Box::new(finished)));
    wait_for(&reporter, FLUSH_TIMEOUT);
    drop(reports);
    leave(end);
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn summary(outcome: &Outcome, violations: usize) -> String {
    let mut s = format!(
        "{}/{} steps in {:.1} s of motion; {} limit violations",
        outcome.steps_done, outcome.steps, outcome.duration, violations
    );
    if let Some(abort) = &outcome.abort {
        s.push_str(&format!("; {abort}"));
    }
    s
}

/// The first beat whose count differs from the one before it, within twice the
/// heartbeat timeout of the first (which may take [`ORDER_TIMEOUT`]): the run is alive now.
fn advancing_beat(end: &BridgeEnd, heartbeat_timeout: f64) -> Result<Option<u64>> {
    let Some(first) = end.next_beat(ORDER_TIMEOUT)? else {
        return Ok(None);
    };
    let deadline = Instant::now() + Duration::from_secs_f64(2.0 * heartbeat_timeout);
    while Instant::now() < deadline {
        if let Some(beat) = end.next_beat(Duration::from_millis(20))?
            && beat.count != first.count
        {
            return Ok(Some(beat.count));
        }
    }
    Ok(None)
}

/// The arm an order runs on, with what it can tell of the execution afterwards.
trait ArmOfOrder {
    fn as_arm(&mut self) -> &mut dyn Arm;
    fn finish(self: Box<Self>, backend: &str, outcome: Outcome) -> Finished;
}

impl ArmOfOrder for SimPanda {
    fn as_arm(&mut self) -> &mut dyn Arm {
        self
    }

    fn finish(mut self: Box<Self>, backend: &str, outcome: Outcome) -> Finished {
        Finished::simulated(backend, outcome, &mut self)
    }
}

impl ArmOfOrder for dallebot_bridge::franka::FrankaArm {
    fn as_arm(&mut self) -> &mut dyn Arm {
        self
    }

    fn finish(self: Box<Self>, backend: &str, outcome: Outcome) -> Finished {
        Finished {
            backend: backend.into(),
            outcome,
            series: Default::default(),
            objects: Vec::new(),
            violations: 0,
            reports_lost: 0,
        }
    }
}

/// The stand-in's simulated plant, installed for one order.
#[cfg(not(feature = "libfranka"))]
mod standin {
    use super::{ArmOfOrder, Finished, Outcome};
    use dallebot_bridge::franka::FrankaArm;
    use dallebot_bridge::robot::Arm;
    use dallebot_bridge::sim::SimPanda;
    use dallebot_bridge::standin_plant::SimPlant;
    use std::sync::Arc;

    pub struct Plant {
        plant: Arc<SimPlant>,
        installed: dallebot_franka::standin::Installed,
    }

    impl Plant {
        pub fn install(mut sim: SimPanda, tool_offset: f64) -> Plant {
            sim.record_trace();
            let plant = Arc::new(SimPlant::new(sim, tool_offset));
            let installed = dallebot_franka::standin::install(plant.clone());
            Plant { plant, installed }
        }
    }

    /// The libfranka backend driving the simulated plant.
    pub struct Through {
        pub arm: FrankaArm,
        pub plant: Plant,
    }

    impl ArmOfOrder for Through {
        fn as_arm(&mut self) -> &mut dyn Arm {
            &mut self.arm
        }

        fn finish(self: Box<Self>, backend: &str, outcome: Outcome) -> Finished {
            let Through { arm, plant } = *self;
            drop(arm);
            drop(plant.installed);
            let mut sim = Arc::try_unwrap(plant.plant)
                .ok()
                .expect("the stand-in let go of its plant")
                .into_sim();
            Finished::simulated(backend, outcome, &mut sim)
        }
    }
}

/// Keeps the heartbeat as the node's latest beat says, until `over`.
fn follow_beats(end: Arc<BridgeEnd>, heartbeat: Arc<AtomicU64>, over: Arc<AtomicBool>) {
    std::thread::spawn(move || {
        while !over.load(Ordering::Relaxed) {
            match end.next_beat(Duration::from_millis(20)) {
                Ok(Some(Beat { count })) => heartbeat.store(count, Ordering::Release),
                Ok(None) => {}
                // The link is broken: the heartbeat stops here, and the arm brakes.
                Err(e) => {
                    log(&format!("the heartbeat's link broke: {e}"));
                    return;
                }
            }
        }
    });
}

/// The thread that sends reports, so that neither the control loop's observer nor the end
/// of the execution waits on a node that is stuck or gone.
fn spawn_reporter(end: Arc<BridgeEnd>) -> (SyncSender<Report>, Receiver<()>) {
    let (tx, rx) = std::sync::mpsc::sync_channel::<Report>(REPORT_QUEUE);
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for (seq, report) in rx.into_iter().enumerate() {
            if let Err(e) = end.send(seq as u64, &report) {
                log(&format!("cannot report to the arm node: {e}"));
                break;
            }
            if matches!(report, Report::Finished(_) | Report::Failed(_)) {
                let _ = done_tx.send(());
            }
        }
    });
    (tx, done_rx)
}

/// Closes this end of the link once the threads have let go of it, and removes the link's
/// shared memory if its node is gone too (killed: it could not).
fn leave(mut end: Arc<BridgeEnd>) {
    let deadline = Instant::now() + FLUSH_TIMEOUT;
    loop {
        match Arc::try_unwrap(end) {
            Ok(end) => break drop(end),
            Err(_) if Instant::now() > deadline => return,
            Err(shared) => end = shared,
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    dallebot_shm::ipc::Domain::sweep_dead();
}

/// Waits until the reporter has sent the last report, or `timeout`.
fn wait_for(reporter: &Receiver<()>, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    let _ = reporter.recv_timeout(deadline.saturating_duration_since(Instant::now()));
}
