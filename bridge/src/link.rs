//! The link between the dataflow's arm node and a bridge process on the same host, through
//! iceoryx2 shared memory in a namespace of its own: the node sends the order (the plan and
//! the settings) and then a heartbeat, the bridge sends what happens and how it ended.
//!
//! The heartbeat is the dataflow's: the node passes on the count of pulses it received
//! from its coordinator, so that the count stops changing when the coordinator, the link to
//! it or the node itself is gone, and the arm then brakes (setting `heartbeat_timeout`).
//! The beat stream overwrites rather than waits, so that neither side can hang on the
//! other; the bridge sends its reports from a thread of its own for the same reason.

use crate::config::Config;
use crate::execute::{Observed, Outcome};
use crate::plots::Series;
use crate::sim::{SimObject, SimPanda};
use dallebot_shm::ipc::{Domain, Publisher, StreamShape, Subscriber, TransportError};
use dallebot_shm::wire::WireEvent;
use dallebot_shm::{Envelope, Payload, Time};
use dallebot_types::Plan;
use serde::{Deserialize, Serialize};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

/// What the bridge is to execute.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Order {
    pub plan: Plan,
    pub config: Config,
}

/// The dataflow's heartbeat count.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Beat {
    pub count: u64,
}

/// How an execution ended, as the bridge saw it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Finished {
    /// `sim` or `franka`.
    pub backend: String,
    pub outcome: Outcome,
    /// The commanded motion for the report's plots (the simulator's; empty for a robot,
    /// whose 1 kHz commands are not kept).
    pub series: Series,
    /// Where the simulated objects ended (empty for a robot).
    pub objects: Vec<SimObject>,
    /// Commands the simulator found beyond the Panda's limits (0 for a robot, which
    /// reports them as errors itself).
    pub violations: usize,
    /// Reports the bridge could not send while the arm moved (the node fell far behind):
    /// the events and the trajectory the node received have gaps.
    pub reports_lost: u64,
}

impl Finished {
    /// What the simulator that executed `outcome` can tell.
    pub fn simulated(backend: &str, outcome: Outcome, sim: &mut SimPanda) -> Finished {
        let trace = sim.trace.take().unwrap_or_default();
        Finished {
            backend: backend.into(),
            outcome,
            series: crate::plots::series(&trace, 20),
            objects: std::mem::take(&mut sim.objects),
            violations: sim.violations.len(),
            reports_lost: 0,
        }
    }
}

/// From the bridge to the node.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Report {
    Observed(Observed),
    Finished(Box<Finished>),
    /// The bridge could not execute the order (a robot that cannot be reached, settings
    /// that do not hold); nothing moved.
    Failed(String),
}

dallebot_shm::bincode_payload!(
    Order => "dallebot-bridge/order";
    Beat => "dallebot-bridge/beat";
    Report => "dallebot-bridge/report";
);

const ORDER: &str = "order";
const BEAT: &str = "beat";
const REPORT: &str = "report";
const FINISHED: &str = "finished";

fn shape(frame_capacity: usize, depth: usize) -> StreamShape {
    StreamShape {
        frame_capacity,
        depth,
        subscribers: 1,
        loan_pool: 4,
    }
}

/// The order (a plan) and the last report (an outcome with the report's plots) fit in
/// this; the reports while the arm moves are small. Shared memory is sized by capacity
/// times depth, and a bridge locks all of its memory: the large stream is shallow.
const LARGE: usize = 4 << 20;
const SMALL: usize = 4 << 10;
/// Reports may queue while the node is busy sending the last ones downstream.
const REPORT_DEPTH: usize = 1024;

/// A new link's namespace id: unique on the host, ASCII letters and digits only.
pub fn new_link_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let mut h = blake3::Hasher::new();
    h.update(&std::process::id().to_le_bytes());
    h.update(&nanos.to_le_bytes());
    format!("bl{}", &h.finalize().to_hex()[..16])
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("the bridge link: {0}")]
    Transport(#[from] TransportError),
    #[error("cannot start the bridge process `{program}`: {error}")]
    Spawn { program: String, error: String },
    #[error(
        "the bridge process ended ({status}) without saying how the execution ended; its own log says why"
    )]
    Exited { status: ExitStatus },
    #[error("the bridge process did not connect within {0:?}")]
    Connect(Duration),
    #[error("the bridge process sent what is not a report: {0}")]
    Protocol(String),
    #[error("the bridge refused the order: {0}; nothing moved")]
    Refused(String),
}

fn message<P: Payload>(stream: &str, seq: u64, payload: &P) -> Result<WireEvent, LinkError> {
    let encoded = dallebot_shm::encode(payload).map_err(|e| LinkError::Protocol(e.to_string()))?;
    Ok(WireEvent::Message(Envelope::new(
        stream,
        seq,
        Time::ZERO,
        encoded,
    )))
}

fn decode<P: Payload>(event: WireEvent) -> Result<Option<P>, LinkError> {
    match event {
        WireEvent::Message(envelope) => envelope
            .decode::<P>()
            .map(Some)
            .map_err(|e| LinkError::Protocol(e.to_string())),
        _ => Ok(None),
    }
}

/// The node's end: a bridge process started for one order.
pub struct BridgeProcess {
    child: Child,
    link: String,
    /// Taken (closed) before the namespace is removed.
    ports: Option<NodePorts>,
    /// How long, once the node stops beating, the bridge may take to brake and end.
    end_wait: Duration,
}

struct NodePorts {
    order: Publisher,
    beat: Publisher,
    report: Subscriber,
    finished: Subscriber,
    _domain: Domain,
}

impl NodePorts {
    fn open(link: &str) -> Result<NodePorts, LinkError> {
        let domain = Domain::open(link, "arm")?;
        Ok(NodePorts {
            order: domain.publisher(ORDER, shape(LARGE, 2))?,
            beat: domain.overwriting_publisher(BEAT, shape(64, 16))?,
            report: domain.subscriber(
                REPORT,
                REPORT,
                Report::TYPE_NAME,
                shape(SMALL, REPORT_DEPTH),
            )?,
            finished: domain.subscriber(FINISHED, FINISHED, Report::TYPE_NAME, shape(LARGE, 2))?,
            _domain: domain,
        })
    }
}

/// How long a bridge process has to connect (a realtime set-up may lock much memory).
const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);
/// How often the node passes the heartbeat on while the arm moves.
pub const BEAT_PERIOD: Duration = Duration::from_millis(5);

impl BridgeProcess {
    /// Starts `command` (a `dallebot-bridge serve` without `--link`) on a new link and
    /// waits until it is connected.
    pub fn spawn(mut command: Command) -> Result<BridgeProcess, LinkError> {
        let link = new_link_id();
        let ports = NodePorts::open(&link).inspect_err(|_| {
            let _ = Domain::remove(&link);
        })?;
        let program = command.get_program().to_string_lossy().into_owned();
        let child = command
            .arg("--link")
            .arg(&link)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .spawn();
        let child = match child {
            Ok(child) => child,
            Err(e) => {
                drop(ports);
                let _ = Domain::remove(&link);
                return Err(LinkError::Spawn {
                    program,
                    error: e.to_string(),
                });
            }
        };
        let mut bridge = BridgeProcess {
            child,
            link,
            ports: Some(ports),
            end_wait: Duration::from_secs(5),
        };
        // The bridge opens its report publishers once its own subscribers are connected.
        let deadline = Instant::now() + CONNECT_TIMEOUT;
        loop {
            if let Some(status) = bridge.child.try_wait().ok().flatten() {
                return Err(LinkError::Exited { status });
            }
            let ports = bridge.ports();
            let connected = ports
                .report
                .connect(Duration::from_millis(20))
                .and_then(|()| ports.finished.connect(Duration::from_millis(20)));
            match connected {
                Ok(()) => return Ok(bridge),
                Err(_) if Instant::now() < deadline => {}
                Err(_) => {
                    let _ = bridge.child.kill();
                    return Err(LinkError::Connect(CONNECT_TIMEOUT));
                }
            }
        }
    }

    fn ports(&self) -> &NodePorts {
        self.ports.as_ref().expect("the ports live until dropped")
    }

    /// Sends the order, then from a thread of its own the count of `pulse` every
    /// [`BEAT_PERIOD`] (so that a slow consumer of what `observe` sends never stops the
    /// heartbeat), and hands each report to `observe` until the bridge says how the
    /// execution ended.
    pub fn execute(
        &mut self,
        order: &Order,
        pulse: &(dyn Fn() -> u64 + Sync),
        observe: &mut dyn FnMut(Observed),
    ) -> Result<Finished, LinkError> {
        self.end_wait = Duration::from_secs_f64(
            order.config.heartbeat_timeout + order.config.braking_time() + 2.0,
        );
        let ports = self.ports.as_ref().expect("the ports live until dropped");
        ports.order.send(&message(ORDER, 0, order)?)?;
        let over = std::sync::atomic::AtomicBool::new(false);
        let child = &mut self.child;
        std::thread::scope(|s| {
            let beating = s.spawn(|| {
                let mut seq = 0;
                while !over.load(std::sync::atomic::Ordering::Relaxed) {
                    let beat = message(BEAT, seq, &Beat { count: pulse() })?;
                    ports.beat.send(&beat)?;
                    seq += 1;
                    std::thread::sleep(BEAT_PERIOD);
                }
                Ok::<(), LinkError>(())
            });
            let result = Self::follow(ports, child, observe, &beating);
            over.store(true, std::sync::atomic::Ordering::Relaxed);
            let beaten = beating.join().expect("the heartbeat's thread");
            result.and_then(|finished| beaten.map(|()| finished))
        })
    }

    /// Reports until the last; a heartbeat that broke ends it (the bridge brakes).
    fn follow(
        ports: &NodePorts,
        child: &mut Child,
        observe: &mut dyn FnMut(Observed),
        beating: &std::thread::ScopedJoinHandle<'_, Result<(), LinkError>>,
    ) -> Result<Finished, LinkError> {
        loop {
            // The last report comes after all the others: those still queued go first.
            let last = Self::last_report(ports)?;
            Self::take_reports(ports, observe)?;
            if let Some(result) = last {
                return result;
            }
            if let Some(status) = child.try_wait().ok().flatten() {
                // What it sent before it ended is still queued.
                let last = Self::last_report(ports)?;
                Self::take_reports(ports, observe)?;
                return last.unwrap_or(Err(LinkError::Exited { status }));
            }
            if beating.is_finished() {
                return Err(LinkError::Protocol(
                    "the heartbeat to the bridge broke off".into(),
                ));
            }
            std::thread::sleep(BEAT_PERIOD);
        }
    }

    /// How the execution ended, if the bridge has said so.
    fn last_report(ports: &NodePorts) -> Result<Option<Result<Finished, LinkError>>, LinkError> {
        match ports.finished.try_recv()? {
            Some(event) => Ok(decode::<Report>(event)?.map(|report| match report {
                Report::Finished(f) => Ok(*f),
                Report::Failed(why) => Err(LinkError::Refused(why)),
                Report::Observed(_) => Err(LinkError::Protocol(
                    "an event where the end was expected".into(),
                )),
            })),
            None => Ok(None),
        }
    }

    fn take_reports(ports: &NodePorts, observe: &mut dyn FnMut(Observed)) -> Result<(), LinkError> {
        while let Some(event) = ports.report.try_recv()? {
            match decode::<Report>(event)? {
                Some(Report::Observed(o)) => observe(o),
                Some(_) => {
                    return Err(LinkError::Protocol("the end among the events".into()));
                }
                None => {}
            }
        }
        Ok(())
    }
}

impl Drop for BridgeProcess {
    fn drop(&mut self) {
        // Never killed: without beats it brakes by itself, and a killed bridge could not.
        let deadline = Instant::now() + self.end_wait;
        while self.child.try_wait().ok().flatten().is_none() {
            if Instant::now() > deadline {
                // Still braking or stuck: its own end removes the link's memory.
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        drop(self.ports.take());
        let _ = Domain::remove(&self.link);
    }
}

/// The bridge's end of a link.
pub struct BridgeEnd {
    order: Subscriber,
    beat: Subscriber,
    report: Publisher,
    finished: Publisher,
    _domain: Domain,
}

impl BridgeEnd {
    /// Joins link `link` (its node created it and waits).
    pub fn open(link: &str) -> Result<BridgeEnd, LinkError> {
        let domain = Domain::open(link, "bridge")?;
        let order = domain.subscriber(ORDER, ORDER, Order::TYPE_NAME, shape(LARGE, 2))?;
        let beat = domain.overwriting_subscriber(BEAT, BEAT, Beat::TYPE_NAME, shape(64, 16))?;
        order.connect(CONNECT_TIMEOUT)?;
        beat.connect(CONNECT_TIMEOUT)?;
        // Created last: the node sends its order once it sees this publisher, and by then
        // the subscribers above take it.
        let finished = domain.publisher(FINISHED, shape(LARGE, 2))?;
        let report = domain.publisher(REPORT, shape(SMALL, REPORT_DEPTH))?;
        report.wait_for_subscribers(1, CONNECT_TIMEOUT)?;
        finished.wait_for_subscribers(1, CONNECT_TIMEOUT)?;
        Ok(BridgeEnd {
            order,
            beat,
            report,
            finished,
            _domain: domain,
        })
    }

    /// The order, within `timeout`.
    pub fn order(&self, timeout: Duration) -> Result<Order, LinkError> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(event) = self.order.recv_timeout(Duration::from_millis(50))?
                && let Some(order) = decode::<Order>(event)?
            {
                return Ok(order);
            }
        }
        Err(LinkError::Connect(timeout))
    }

    /// The latest beat, if one came since the last call.
    pub fn latest_beat(&self) -> Result<Option<Beat>, LinkError> {
        let mut latest = None;
        while let Some(event) = self.beat.try_recv()? {
            if let Some(beat) = decode::<Beat>(event)? {
                latest = Some(beat);
            }
        }
        Ok(latest)
    }

    /// Waits up to `timeout` for the next beat.
    pub fn next_beat(&self, timeout: Duration) -> Result<Option<Beat>, LinkError> {
        match self.beat.recv_timeout(timeout)? {
            Some(event) => {
                let first = decode::<Beat>(event)?;
                Ok(self.latest_beat()?.or(first))
            }
            None => Ok(None),
        }
    }

    /// Sends `report`: the end (finished or failed) on a stream of its own, sized for the
    /// outcome and its plots.
    pub fn send(&self, seq: u64, report: &Report) -> Result<(), LinkError> {
        match report {
            Report::Observed(_) => self.report.send(&message(REPORT, seq, report)?)?,
            _ => self.finished.send(&message(FINISHED, 0, report)?)?,
        };
        Ok(())
    }
}
