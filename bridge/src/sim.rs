//! The simulated Panda, the default backend: it runs the control loop at 1 kHz (paced by the
//! wall clock live, as fast as possible in tests, with the same results), integrates the
//! commanded pose, applies the checks the robot applies to every command and faults where
//! the robot would, and simulates the suction cup and the objects on the table.

use crate::limits::CYCLE;
use crate::limits::{self, Differentiator, PANDA, Violation};
use crate::motion::{CycleInput, MotionGenerator};
use crate::robot::{Arm, RobotError, TraceSample};
use crate::stats::LoopStats;
use dallebot_types::Plan;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// An object on the simulated table: its suction point (x, y, z of its top, yaw).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimObject {
    pub id: usize,
    pub pose: [f64; 4],
    /// Dropped (vacuum lost while carried): it lies where it fell.
    pub dropped: bool,
}

/// Faults to inject, for tests of the fault handling.
#[derive(Clone, Debug, Default)]
pub struct Faults {
    /// The heartbeat stops at this cycle of simulated time.
    pub heartbeat_stops_at: Option<u64>,
    /// Vacuum drops when this object has been carried this far (m) from its pick point.
    pub lose_part: Option<(usize, f64)>,
    /// No vacuum ever forms on this object.
    pub no_vacuum: Option<usize>,
    /// The robot reports an error (a reflex) at these cycles of simulated time.
    pub robot_errors: Vec<u64>,
    /// Every n-th period is lost (two periods pass), from a seeded pattern when nonzero.
    pub lose_every: u32,
}

/// The suction cup's behaviour.
#[derive(Clone, Copy, Debug)]
pub struct SuctionModel {
    /// Vacuum forms this long after suction on, over an object, seconds.
    pub vacuum_delay: f64,
    /// The cup grips an object whose suction point is this close (horizontal, m)...
    pub grip_radius: f64,
    /// ...and this close vertically (m).
    pub grip_height: f64,
}

impl Default for SuctionModel {
    fn default() -> SuctionModel {
        SuctionModel {
            vacuum_delay: 0.05,
            grip_radius: 0.004,
            grip_height: 0.003,
        }
    }
}

/// How the simulator keeps time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pacing {
    /// As fast as possible (tests, `dallebot-bridge sim`).
    Fast,
    /// One cycle per millisecond of wall-clock time.
    Live,
}

/// The simulated arm, cup and table.
pub struct SimPanda {
    /// The tip pose the arm is at (x, y, z, yaw): the last accepted command.
    pose: [f64; 4],
    pub objects: Vec<SimObject>,
    pub faults: Faults,
    pub suction_model: SuctionModel,
    pub pacing: Pacing,
    pub stop: Arc<AtomicBool>,
    /// The dataflow's heartbeat, when the simulator runs in a bridge process fed by one;
    /// without it the simulator beats by itself (see `faults.heartbeat_stops_at`).
    pub heartbeat: Option<Arc<AtomicU64>>,
    /// Commands beyond the robot's limits, in the order they came (the robot faults at the
    /// first; kept for reports).
    pub violations: Vec<(u64, Violation)>,
    /// Cycles of simulated time since the start.
    pub time: u64,
    /// The robot is in an error state until recovered.
    error: Option<RobotError>,
    suction: bool,
    vacuum_at: Option<u64>,
    held: Option<Held>,
    lost: bool,
    pub stats: LoopStats,
    robot_check: Differentiator,
    first: bool,
    /// Every accepted command, when recording (`record_trace`).
    pub trace: Option<Vec<TraceSample>>,
}

#[derive(Clone, Copy, Debug)]
struct Held {
    object: usize,
    /// The object's suction point in the tip frame (x, y, z, yaw).
    relative: [f64; 4],
    /// Where its suction point was when picked (x, y, z).
    picked_at: [f64; 3],
}

impl SimPanda {
    /// An arm at `home` with the objects of a plan where its first touches leave them.
    pub fn new(home: [f64; 4], objects: Vec<SimObject>) -> SimPanda {
        SimPanda {
            pose: home,
            objects,
            faults: Faults::default(),
            suction_model: SuctionModel::default(),
            pacing: Pacing::Fast,
            stop: Arc::new(AtomicBool::new(false)),
            heartbeat: None,
            violations: Vec::new(),
            time: 0,
            error: None,
            suction: false,
            vacuum_at: None,
            held: None,
            lost: false,
            stats: LoopStats::default(),
            robot_check: Differentiator::default(),
            first: false,
            trace: None,
        }
    }

    /// The objects a plan expects: each where the first step that moves it picks it.
    pub fn objects_of(plan: &Plan) -> Vec<SimObject> {
        let mut objects: Vec<SimObject> = Vec::new();
        for step in &plan.steps {
            if objects.iter().all(|o| o.id != step.object) {
                let p = step.pick;
                objects.push(SimObject {
                    id: step.object,
                    pose: [p.x, p.y, p.z, p.yaw],
                    dropped: false,
                });
            }
        }
        objects
    }

    /// Keeps every accepted command (1 kHz of simulated time) in `trace`.
    pub fn record_trace(&mut self) {
        self.trace = Some(Vec::new());
    }

    /// Starts a motion (Robot::control): refused while the robot is in an error state; the
    /// next command must be the current pose.
    pub fn begin(&mut self) -> Result<(), RobotError> {
        if let Some(e) = &self.error {
            return Err(e.clone());
        }
        self.robot_check.reset(self.pose);
        self.first = true;
        Ok(())
    }

    /// Control periods until the next command: 0 for a motion's first, 2 where a packet is
    /// lost (`faults.lose_every`), else 1.
    pub fn next_periods(&self) -> u32 {
        if self.first {
            0
        } else if self.faults.lose_every > 0
            && (self.time + 1).is_multiple_of(self.faults.lose_every as u64)
        {
            2
        } else {
            1
        }
    }

    /// One command, `periods` after the previous: the robot's checks (the first command of
    /// a motion must be the current pose; no command may exceed the Cartesian limits, by
    /// finite differences), then the arm, the cup and the objects move. An error leaves the
    /// robot in an error state until `recover`.
    pub fn accept(
        &mut self,
        command: [f64; 4],
        suction: bool,
        periods: u32,
    ) -> Result<(), RobotError> {
        self.time += periods as u64;
        if self.first {
            if command != self.pose {
                return Err(self.fault(RobotError::StartPoseDiscontinuity));
            }
            self.first = false;
        } else {
            let derivatives = self.robot_check.push(command, periods as f64 * CYCLE);
            if let Err(violation) = limits::check(&derivatives, &PANDA) {
                self.violations.push((self.time, violation));
                return Err(self.fault(RobotError::Reflex(violation.to_string())));
            }
        }
        self.pose = command;
        self.update_suction(suction);
        if let Some(trace) = &mut self.trace {
            trace.push(TraceSample {
                t: self.time as f64 * CYCLE,
                pose: self.pose,
                suction: self.suction,
            });
        }
        if let Some(k) = self
            .faults
            .robot_errors
            .iter()
            .position(|&c| c <= self.time)
        {
            self.faults.robot_errors.remove(k);
            let error = RobotError::Reflex("cartesian_reflex: external force (injected)".into());
            return Err(self.fault(error));
        }
        Ok(())
    }

    fn fault(&mut self, error: RobotError) -> RobotError {
        self.error = Some(error.clone());
        error
    }

    /// Whether the cup holds vacuum on a part.
    pub fn vacuum(&self) -> bool {
        self.held.is_some() && !self.lost
    }

    /// The simulated heartbeat: one beat per 10 ms of simulated time, until it is made to
    /// stop (`faults.heartbeat_stops_at`).
    fn heartbeat_now(&self) -> u64 {
        if let Some(beats) = &self.heartbeat {
            return beats.load(Ordering::Acquire);
        }
        let t = self
            .faults
            .heartbeat_stops_at
            .map_or(self.time, |s| self.time.min(s));
        t / 10
    }

    /// The cup and the objects after a command.
    /// The object the cup at `tip` would seal on: its suction point close enough in plane
    /// and in height.
    fn grippable(&self, tip: [f64; 4]) -> Option<usize> {
        let model = self.suction_model;
        self.objects.iter().position(|o| {
            !o.dropped
                && (o.pose[0] - tip[0]).hypot(o.pose[1] - tip[1]) <= model.grip_radius
                && (o.pose[2] - tip[2]).abs() <= model.grip_height
                && self.faults.no_vacuum != Some(o.id)
        })
    }

    fn update_suction(&mut self, on: bool) {
        let tip = self.pose;
        if on && !self.suction && self.grippable(tip).is_some() {
            let delay = (self.suction_model.vacuum_delay / CYCLE).round() as u64;
            self.vacuum_at = Some(self.time + delay);
        }
        if !on {
            self.vacuum_at = None;
            self.held = None;
            self.lost = false;
        }
        self.suction = on;
        if let Some(at) = self.vacuum_at
            && self.time >= at
            && self.held.is_none()
        {
            self.vacuum_at = None;
            // The seal forms only if the cup is still on the part.
            if let Some(i) = self.grippable(tip) {
                let o = self.objects[i].pose;
                let (s, c) = (-tip[3]).sin_cos();
                let (dx, dy) = (o[0] - tip[0], o[1] - tip[1]);
                let relative = [
                    c * dx - s * dy,
                    s * dx + c * dy,
                    o[2] - tip[2],
                    o[3] - tip[3],
                ];
                self.held = Some(Held {
                    object: i,
                    relative,
                    picked_at: [o[0], o[1], o[2]],
                });
            }
        }
        if let Some(held) = self.held
            && !self.lost
        {
            let r = held.relative;
            let (s, c) = tip[3].sin_cos();
            let object = &mut self.objects[held.object];
            object.pose = [
                tip[0] + c * r[0] - s * r[1],
                tip[1] + s * r[0] + c * r[1],
                tip[2] + r[2],
                tip[3] + r[3],
            ];
            let carried =
                (object.pose[0] - held.picked_at[0]).hypot(object.pose[1] - held.picked_at[1]);
            if let Some((id, distance)) = self.faults.lose_part
                && id == object.id
                && carried >= distance
            {
                // It falls onto the table: its top back at the height it was picked at.
                object.pose[2] = held.picked_at[2];
                object.dropped = true;
                self.lost = true;
            }
        }
    }
}

impl Arm for SimPanda {
    fn pose(&self) -> [f64; 4] {
        self.pose
    }

    fn control(&mut self, generator: &mut MotionGenerator) -> Result<(), RobotError> {
        self.begin()?;
        let mut deadline = Instant::now();
        loop {
            let periods = self.next_periods();
            let input = CycleInput {
                measured: self.pose,
                commanded: self.pose,
                periods,
                vacuum: self.vacuum(),
                heartbeat: self.heartbeat_now(),
                stop: self.stop.load(Ordering::Relaxed),
            };
            let paced = self.pacing == Pacing::Live;
            let output = self.stats.timed(periods, paced, || generator.cycle(&input));
            self.accept(output.command, output.suction, periods)?;
            if output.finished {
                return Ok(());
            }
            if self.pacing == Pacing::Live {
                deadline += Duration::from_millis(periods as u64);
                if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
        }
    }

    fn recover(&mut self) -> Result<(), RobotError> {
        self.error = None;
        Ok(())
    }

    fn take_stats(&mut self) -> LoopStats {
        std::mem::take(&mut self.stats)
    }
}
