//! The realtime side: the motion generator the 1 kHz callback calls once per period. Each
//! call does a Ruckig update toward the current waypoint, the watchdog and vacuum checks and
//! the continuity guard, and returns the command: no allocation, lock, syscall or log. The
//! non-realtime side hands waypoints over through a wait-free SPSC ring (rtrb) and reads the
//! events from another.

use crate::config::Config;
use crate::limits::{self, CYCLE, CartesianLimits, Differentiator, PANDA, Violation};
use crate::otg::{Kinematic, Otg, Progress};
use crate::waypoints::{Action, Phase, Waypoint};
use serde::{Deserialize, Serialize};

/// A period longer than this many cycles is treated as this many (the robot faults long
/// before; this bounds the work one call can do).
const MAX_CATCH_UP: u32 = 20;

/// The commanded trajectory is kept at one sample per this many cycles (100 Hz).
pub const TRAJECTORY_DECIMATION: u64 = 10;

/// Samples the trajectory ring holds: over ten minutes of motion at 100 Hz, so that a
/// reader that drains it only after the motion (the simulator run as fast as possible)
/// loses nothing.
const TRAJECTORY_RING: usize = 1 << 16;

/// What the robot (or simulator) tells the callback each period.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CycleInput {
    /// The measured tip pose (x, y, z, yaw).
    pub measured: [f64; 4],
    /// The last commanded tip pose as the robot knows it: a motion starts from it.
    pub commanded: [f64; 4],
    /// Control periods since the previous call: 0 on the first call of a motion, 1
    /// normally, more after lost packets.
    pub periods: u32,
    /// Whether the suction cup holds vacuum.
    pub vacuum: bool,
    /// The latest heartbeat count from the dataflow; motion stops when it stops changing.
    pub heartbeat: u64,
    /// An operator asked to stop (Ctrl-C).
    pub stop: bool,
}

/// What the callback commands.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CycleOutput {
    /// The commanded tip pose (x, y, z, yaw).
    pub command: [f64; 4],
    pub suction: bool,
    /// The motion is over (finished, or stopped: the events say which).
    pub finished: bool,
}

/// Why a motion stopped before its end.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StopReason {
    HeartbeatLost,
    /// Waypoints stopped arriving while the arm was moving through one.
    PlanStalled,
    /// Vacuum dropped while a part was held.
    PartLost,
    /// No vacuum at a pick within the timeout.
    NoVacuum,
    /// An operator stop (Ctrl-C).
    Requested,
    /// The generator refused a target (Ruckig's result code).
    Generator(i32),
    /// A command the robot would refuse was about to go out.
    Guard,
    /// The measured pose did not reach the final target within `settle_timeout`.
    NotSettled,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::HeartbeatLost => {
                write!(f, "the heartbeat stopped (its source went silent)")
            }
            StopReason::PlanStalled => {
                write!(f, "the plan stream stopped while the arm was moving")
            }
            StopReason::PartLost => write!(f, "vacuum was lost while carrying the part"),
            StopReason::NoVacuum => write!(f, "no vacuum at the pick within the timeout"),
            StopReason::Requested => write!(f, "stop requested by the operator"),
            StopReason::Generator(code) => {
                write!(f, "the trajectory generator failed (Ruckig {code})")
            }
            StopReason::Guard => {
                write!(f, "the continuity guard caught a command beyond the limits")
            }
            StopReason::NotSettled => write!(
                f,
                "the arm did not settle on the final target (setting `settle_timeout`)"
            ),
        }
    }
}

/// What happened, for the non-realtime side.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum EventKind {
    /// The arm set off toward the step's pick (the first waypoint of the step).
    Started,
    Reached {
        phase: Phase,
    },
    Gripped,
    Released,
    /// Braking began.
    Braking {
        reason: StopReason,
    },
    /// The arm is at rest after a stop.
    Stopped {
        reason: StopReason,
    },
    /// The guard refused a command.
    Guard {
        violation: Violation,
    },
    /// The final target is reached and the arm settled on it.
    Settled,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Control cycles since the generator started.
    pub cycle: u64,
    pub step: u32,
    pub kind: EventKind,
}

/// One sample of the commanded trajectory, every [`TRAJECTORY_DECIMATION`] cycles.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectorySample {
    /// Control cycles since the generator started.
    pub cycle: u64,
    /// The commanded tip pose (x, y, z, yaw).
    pub pose: [f64; 4],
    pub suction: bool,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Mode {
    /// Not yet started: the first call takes the measured pose as the current state.
    Start,
    Moving(Waypoint),
    /// At a pick with suction on, until vacuum or the deadline (cycle).
    Gripping {
        deadline: u64,
    },
    /// At a place with suction off, until the cycle.
    Releasing {
        until: u64,
    },
    /// At rest, waiting for waypoints.
    Idle,
    Braking(StopReason),
    /// Holding `target` until the measured pose is on it; then the motion ends, stopped
    /// for the reason (or finished, for none).
    Settling {
        target: [f64; 4],
        stopped: Option<StopReason>,
        deadline: u64,
    },
    Done,
}

/// Timeouts of the generator, in cycles.
#[derive(Clone, Copy, Debug)]
struct Timing {
    vacuum_timeout: u64,
    vacuum_debounce: u64,
    release: u64,
    heartbeat_timeout: u64,
    settle_timeout: u64,
    settle_tolerance: f64,
}

/// The motion generator. Built (and allocated) before the loop; `cycle` allocates nothing.
pub struct MotionGenerator {
    otg: Otg,
    normal: CartesianLimits,
    slow: CartesianLimits,
    slow_now: bool,
    timing: Timing,
    waypoints: rtrb::Consumer<Waypoint>,
    events: rtrb::Producer<Event>,
    /// Events that did not fit in the ring (never expected: it is sized to the plan).
    pub events_dropped: u64,
    trajectory: rtrb::Producer<TrajectorySample>,
    /// Trajectory samples that did not fit in the ring (its reader fell minutes behind).
    pub samples_dropped: u64,
    /// The cycle at or after which the next trajectory sample is taken.
    next_sample: u64,
    mode: Mode,
    state: Kinematic,
    guard: Differentiator,
    cycle: u64,
    step: u32,
    suction: bool,
    holding: bool,
    vacuum_missing_since: Option<u64>,
    heartbeat: (u64, u64),
}

/// The non-realtime ends of the generator's rings.
pub struct Handles {
    pub waypoints: rtrb::Producer<Waypoint>,
    pub events: rtrb::Consumer<Event>,
    pub trajectory: rtrb::Consumer<TrajectorySample>,
}

impl MotionGenerator {
    /// A generator whose rings hold `waypoints` waypoints and `events` events.
    pub fn new(config: &Config, waypoints: usize, events: usize) -> (MotionGenerator, Handles) {
        let (wp_tx, wp_rx) = rtrb::RingBuffer::new(waypoints.max(1));
        let (ev_tx, ev_rx) = rtrb::RingBuffer::new(events.max(1));
        let (tr_tx, tr_rx) = rtrb::RingBuffer::new(TRAJECTORY_RING);
        let normal = config.limits();
        // Rounded up: a timeout never shrinks to nothing.
        let cycles = |s: f64| (s / CYCLE).ceil() as u64;
        let generator = MotionGenerator {
            otg: Otg::new(CYCLE, &normal.per_axis()),
            normal,
            slow: PANDA.scaled(config.retry_fraction),
            slow_now: false,
            timing: Timing {
                vacuum_timeout: cycles(config.vacuum_timeout),
                vacuum_debounce: cycles(config.vacuum_debounce),
                release: cycles(config.release_time),
                heartbeat_timeout: cycles(config.heartbeat_timeout),
                settle_timeout: cycles(config.settle_timeout),
                settle_tolerance: config.settle_tolerance,
            },
            waypoints: wp_rx,
            events: ev_tx,
            events_dropped: 0,
            trajectory: tr_tx,
            samples_dropped: 0,
            next_sample: 0,
            mode: Mode::Start,
            state: Kinematic::default(),
            guard: Differentiator::default(),
            cycle: 0,
            step: 0,
            suction: false,
            holding: false,
            vacuum_missing_since: None,
            heartbeat: (0, 0),
        };
        (
            generator,
            Handles {
                waypoints: wp_tx,
                events: ev_rx,
                trajectory: tr_rx,
            },
        )
    }

    /// Makes the generator start a new motion from the commanded pose at the next call,
    /// and drops the waypoints still queued (after a robot error, before a retry). Suction
    /// and whether a part is held carry over, unless `released` says this step's part is
    /// already at its place (the error came as suction went off). Not for the realtime loop.
    pub fn restart(&mut self, released: bool) {
        while self.waypoints.pop().is_ok() {}
        if released {
            self.suction = false;
            self.holding = false;
        }
        self.mode = Mode::Start;
    }

    /// Control periods since the generator was built.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// Whether the motion is over.
    pub fn finished(&self) -> bool {
        self.mode == Mode::Done
    }

    /// Whether the generator holds a part (vacuum confirmed at a pick, not yet released).
    pub fn holding(&self) -> bool {
        self.holding
    }

    /// One control period: the realtime callback's whole work.
    pub fn cycle(&mut self, input: &CycleInput) -> CycleOutput {
        if self.mode == Mode::Start {
            // The first call of a motion (duration 0 in libfranka) must command exactly the
            // pose the robot is at.
            self.state = Kinematic {
                position: input.commanded,
                ..Kinematic::default()
            };
            self.guard.reset(input.commanded);
            self.heartbeat = (input.heartbeat, self.cycle);
            self.next_waypoint();
            self.sample(input.commanded);
            return CycleOutput {
                command: input.commanded,
                suction: self.suction,
                finished: false,
            };
        }
        let before = self.state;
        let periods = input.periods.clamp(1, MAX_CATCH_UP);
        for _ in 0..periods {
            self.cycle += 1;
            self.advance(input);
        }
        self.watch(input);
        let period = periods as f64 * CYCLE;
        let mut guard = self.guard;
        if let Err(violation) = limits::check(&guard.push(self.state.position, period), &PANDA) {
            // Never send it. Brake from the last command sent instead; if even that step is
            // beyond the limits (or the arm is already stopping), hold the last command.
            self.emit(EventKind::Guard { violation });
            self.state = before;
            if !self.stopping() {
                self.brake(StopReason::Guard);
                let _ = self.update();
            }
            guard = self.guard;
            if limits::check(&guard.push(self.state.position, period), &PANDA).is_err() {
                self.state = Kinematic {
                    position: before.position,
                    ..Kinematic::default()
                };
                let reason = match self.mode {
                    Mode::Braking(reason) => reason,
                    Mode::Settling {
                        stopped: Some(reason),
                        ..
                    } => reason,
                    _ => StopReason::Guard,
                };
                self.settle(before.position, Some(reason));
                guard = self.guard;
                guard.push(self.state.position, period);
            }
        }
        self.guard = guard;
        self.sample(self.state.position);
        CycleOutput {
            command: self.state.position,
            suction: self.suction,
            finished: self.mode == Mode::Done,
        }
    }

    fn advance(&mut self, input: &CycleInput) {
        match self.mode {
            Mode::Idle => self.next_waypoint(),
            Mode::Moving(waypoint) => match self.update() {
                Ok(Progress::Working) => {}
                Ok(Progress::Finished) => self.arrive(waypoint),
                Err(code) => self.brake(StopReason::Generator(code)),
            },
            Mode::Gripping { deadline } => {
                self.suction = true;
                if input.vacuum {
                    self.holding = true;
                    self.emit(EventKind::Gripped);
                    self.next_waypoint();
                } else if self.cycle >= deadline {
                    // At rest already: the stop is immediate.
                    self.suction = false;
                    self.emit(EventKind::Stopped {
                        reason: StopReason::NoVacuum,
                    });
                    self.mode = Mode::Done;
                }
            }
            Mode::Releasing { until } => {
                self.suction = false;
                self.holding = false;
                if self.cycle >= until {
                    self.emit(EventKind::Released);
                    self.next_waypoint();
                }
            }
            Mode::Braking(reason) => match self.update() {
                Ok(Progress::Working) => {}
                Ok(Progress::Finished) | Err(_) => {
                    self.state.velocity = [0.0; 4];
                    self.state.acceleration = [0.0; 4];
                    let target = self.state.position;
                    self.settle(target, Some(reason));
                }
            },
            Mode::Settling {
                target,
                stopped,
                deadline,
            } => {
                let error = (0..4)
                    .map(|i| (input.measured[i] - target[i]).abs())
                    .fold(0.0, f64::max);
                // The measured pose lags the command by at least a cycle: once it is on the
                // target, the arm has been commanded there for a cycle and ends at rest.
                if error <= self.timing.settle_tolerance {
                    self.emit(match stopped {
                        Some(reason) => EventKind::Stopped { reason },
                        None => EventKind::Settled,
                    });
                    self.mode = Mode::Done;
                } else if self.cycle >= deadline {
                    let reason = stopped.unwrap_or(StopReason::NotSettled);
                    self.emit(EventKind::Stopped { reason });
                    self.mode = Mode::Done;
                }
            }
            Mode::Start | Mode::Done => {}
        }
    }

    /// Braking, stopped or done: nothing more to watch.
    fn stopping(&self) -> bool {
        matches!(
            self.mode,
            Mode::Done
                | Mode::Braking(_)
                | Mode::Settling {
                    stopped: Some(_),
                    ..
                }
        )
    }

    /// Holds `target` until the arm is on it, or `settle_timeout` passed.
    fn settle(&mut self, target: [f64; 4], stopped: Option<StopReason>) {
        let deadline = self.cycle + self.timing.settle_timeout;
        self.mode = Mode::Settling {
            target,
            stopped,
            deadline,
        };
    }

    /// The watchdog, the operator stop and the vacuum check, once per call.
    fn watch(&mut self, input: &CycleInput) {
        if self.stopping() {
            return;
        }
        if input.stop {
            return self.brake(StopReason::Requested);
        }
        if input.heartbeat != self.heartbeat.0 {
            self.heartbeat = (input.heartbeat, self.cycle);
        } else if self.timing.heartbeat_timeout > 0
            && self.cycle - self.heartbeat.1 > self.timing.heartbeat_timeout
        {
            return self.brake(StopReason::HeartbeatLost);
        }
        if self.holding && !input.vacuum {
            let since = *self.vacuum_missing_since.get_or_insert(self.cycle);
            if self.cycle - since >= self.timing.vacuum_debounce {
                // The part is gone: nothing to hold any more.
                self.holding = false;
                self.suction = false;
                self.brake(StopReason::PartLost);
            }
        } else {
            self.vacuum_missing_since = None;
        }
    }

    fn update(&mut self) -> Result<Progress, i32> {
        let mut next = Kinematic::default();
        let progress = self.otg.update(&mut next).map_err(|e| e.0)?;
        self.state = next;
        Ok(progress)
    }

    fn arrive(&mut self, waypoint: Waypoint) {
        self.emit(EventKind::Reached {
            phase: waypoint.phase,
        });
        match waypoint.action {
            // Suction switches from the next cycle on, when the arm is at rest on the point.
            Action::SuctionOn => {
                self.mode = Mode::Gripping {
                    deadline: self.cycle + self.timing.vacuum_timeout,
                };
            }
            Action::SuctionOff => {
                self.mode = Mode::Releasing {
                    until: self.cycle + self.timing.release,
                };
            }
            Action::None if waypoint.last => {
                // Ruckig ends on the target up to rounding; hold exactly it.
                self.state.position = waypoint.target;
                self.settle(waypoint.target, None);
            }
            Action::None => self.next_waypoint(),
        }
    }

    fn next_waypoint(&mut self) {
        match self.waypoints.pop() {
            Ok(waypoint) => {
                self.step = waypoint.step;
                if waypoint.phase == Phase::Approach {
                    self.emit(EventKind::Started);
                }
                let slow = waypoint.slow;
                if slow != self.slow_now {
                    let limits = if slow { self.slow } else { self.normal };
                    self.otg.set_limits(&limits.per_axis());
                    self.slow_now = slow;
                }
                let target = Kinematic {
                    position: waypoint.target,
                    velocity: waypoint.velocity,
                    ..Kinematic::default()
                };
                self.otg.retarget(&self.state, &target);
                self.mode = Mode::Moving(waypoint);
            }
            Err(_) if self.state.velocity.iter().all(|v| v.abs() < 1e-12) => self.mode = Mode::Idle,
            Err(_) => self.brake(StopReason::PlanStalled),
        }
    }

    fn brake(&mut self, reason: StopReason) {
        self.emit(EventKind::Braking { reason });
        self.otg.brake(&self.state);
        self.mode = Mode::Braking(reason);
    }

    /// Keeps the command in the trajectory when a decimation boundary has been reached.
    fn sample(&mut self, command: [f64; 4]) {
        if self.cycle < self.next_sample {
            return;
        }
        self.next_sample = (self.cycle / TRAJECTORY_DECIMATION + 1) * TRAJECTORY_DECIMATION;
        let sample = TrajectorySample {
            cycle: self.cycle,
            pose: command,
            suction: self.suction,
        };
        if self.trajectory.push(sample).is_err() {
            self.samples_dropped += 1;
        }
    }

    fn emit(&mut self, kind: EventKind) {
        let event = Event {
            cycle: self.cycle,
            step: self.step,
            kind,
        };
        if self.events.push(event).is_err() {
            self.events_dropped += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::validate;
    use crate::waypoints::expand;
    use dallebot_types::{Plan, PlanStep, Pose3};

    fn waypoints(config: &Config) -> Vec<Waypoint> {
        let step = PlanStep {
            object: 0,
            pick: Pose3 {
                x: 0.4,
                y: 0.2,
                z: 0.02,
                yaw: 0.0,
            },
            place: Pose3 {
                x: 0.5,
                y: -0.2,
                z: 0.02,
                yaw: 1.0,
            },
            intermediate: false,
        };
        expand(
            &validate(
                Plan {
                    steps: vec![step],
                    ..Plan::default()
                },
                config,
            )
            .unwrap(),
            config,
        )
    }

    /// Runs against an ideal arm until finished; returns the events.
    fn run(
        generator: &mut MotionGenerator,
        handles: &mut Handles,
        stop_at: Option<u64>,
        home: [f64; 4],
    ) -> Vec<Event> {
        let mut input = CycleInput {
            measured: home,
            commanded: home,
            ..CycleInput::default()
        };
        for n in 0..200_000u64 {
            let out = generator.cycle(&input);
            input = CycleInput {
                measured: out.command,
                commanded: out.command,
                periods: 1,
                vacuum: out.suction,
                heartbeat: n / 10,
                stop: stop_at.is_some_and(|at| n >= at),
            };
            if out.finished {
                break;
            }
        }
        std::iter::from_fn(|| handles.events.pop().ok()).collect()
    }

    fn stopped(events: &[Event]) -> Option<StopReason> {
        events.iter().find_map(|e| match e.kind {
            EventKind::Stopped { reason } => Some(reason),
            _ => None,
        })
    }

    #[test]
    fn a_plan_stream_that_stops_mid_motion_brakes() {
        let config = Config::default();
        let all = waypoints(&config);
        let (mut generator, mut handles) = MotionGenerator::new(&config, all.len(), 64);
        // Only up to the lift, which the arm passes moving: then nothing more arrives.
        for w in &all[..3] {
            handles.waypoints.push(*w).unwrap();
        }
        let events = run(&mut generator, &mut handles, None, config.home);
        assert_eq!(stopped(&events), Some(StopReason::PlanStalled));
        assert!(events.iter().any(|e| e.kind == EventKind::Gripped));
    }

    #[test]
    fn an_operator_stop_brakes_and_a_whole_plan_settles() {
        let config = Config::default();
        let all = waypoints(&config);
        let (mut generator, mut handles) = MotionGenerator::new(&config, all.len(), 64);
        for w in &all {
            handles.waypoints.push(*w).unwrap();
        }
        let events = run(&mut generator, &mut handles, Some(300), config.home);
        assert_eq!(stopped(&events), Some(StopReason::Requested));

        let (mut generator, mut handles) = MotionGenerator::new(&config, all.len(), 64);
        for w in &all {
            handles.waypoints.push(*w).unwrap();
        }
        let events = run(&mut generator, &mut handles, None, config.home);
        assert_eq!(stopped(&events), None);
        assert_eq!(events.last().map(|e| e.kind), Some(EventKind::Settled));
        let released = events
            .iter()
            .filter(|e| e.kind == EventKind::Released)
            .count();
        assert_eq!(released, 1);
    }

    #[test]
    fn the_guard_refuses_a_command_beyond_the_robots_limits() {
        // Settings that bypass `Config::check`: plans at three times the Panda's limits.
        let config = Config {
            limit_fraction: 3.0,
            ..Config::default()
        };
        let all = waypoints(&Config::default());
        let (mut generator, mut handles) = MotionGenerator::new(&config, all.len(), 64);
        for w in &all {
            handles.waypoints.push(*w).unwrap();
        }
        let mut robot = Differentiator::default();
        robot.reset(config.home);
        let mut input = CycleInput {
            measured: config.home,
            commanded: config.home,
            ..CycleInput::default()
        };
        let mut first_violation = None;
        for n in 0..20_000u64 {
            let out = generator.cycle(&input);
            if n > 0 {
                let d = robot.push(out.command, CYCLE);
                if first_violation.is_none() && limits::check(&d, &PANDA).is_err() {
                    first_violation = Some(n);
                }
            }
            input.measured = out.command;
            input.commanded = out.command;
            input.periods = 1;
            input.heartbeat = n / 10;
            if out.finished {
                break;
            }
        }
        let events: Vec<Event> = std::iter::from_fn(|| handles.events.pop().ok()).collect();
        assert!(
            events
                .iter()
                .any(|e| matches!(e.kind, EventKind::Guard { .. }))
        );
        assert!(events.iter().any(|e| e.kind
            == EventKind::Braking {
                reason: StopReason::Guard
            }));
        // No command beyond the robot's limits went out.
        assert_eq!(first_violation, None);
        assert_eq!(stopped(&events), Some(StopReason::Guard));
    }
}
