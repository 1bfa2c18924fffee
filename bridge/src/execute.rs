//! The non-realtime side of a motion: validates the plan, expands it, hands the waypoints to
//! the realtime generator, runs the arm, reads the events, and applies the recovery policy
//! (after a robot error: recover, retry the interrupted step slowly once; a second error
//! aborts with the reason).

use crate::config::Config;
use crate::limits::CYCLE;
use crate::motion::{Event, EventKind, Handles, MotionGenerator, StopReason, TrajectorySample};
use crate::plan::{self, Rejection, ValidPlan};
use crate::robot::Arm;
use crate::stats::LoopSummary;
use crate::waypoints::{self, Phase, Waypoint};
use dallebot_types::Plan;
use serde::{Deserialize, Serialize};

/// Why a plan did not run to its end.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Abort {
    /// The plan was refused: nothing moved.
    Rejected(Rejection),
    /// The motion stopped (braked to rest) during a step, which moves `object` (none on
    /// the way home after the last step).
    Stopped {
        step: usize,
        object: Option<usize>,
        label: String,
        reason: StopReason,
    },
    /// The robot reported an error again after a recovery, or recovery failed.
    Robot { step: usize, error: String },
}

impl std::fmt::Display for Abort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Abort::Rejected(r) => write!(f, "{r}"),
            Abort::Stopped {
                object: None,
                reason,
                ..
            } => write!(f, "stopped on the way home after the last step: {reason}"),
            Abort::Stopped {
                step,
                object: Some(object),
                label,
                reason,
            } => {
                write!(f, "stopped during step {step} (object {object}")?;
                if !label.is_empty() {
                    write!(f, ", {label}")?;
                }
                write!(f, "): {reason}")
            }
            Abort::Robot { step, error } => {
                write!(f, "aborted during step {step} after a recovery: {error}")
            }
        }
    }
}

/// What executing a plan did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    pub steps: usize,
    /// Steps whose part reached its place.
    pub steps_done: usize,
    pub abort: Option<Abort>,
    /// Robot errors recovered from, with the step each interrupted.
    pub recovered: Vec<(usize, String)>,
    pub events: Vec<Event>,
    /// Motion time, seconds (control cycles).
    pub duration: f64,
    pub stats: LoopSummary,
    /// Trajectory samples the observer's thread did not take in time (it fell minutes
    /// behind): the recorded trajectory has gaps.
    pub samples_dropped: u64,
}

impl Outcome {
    fn empty(steps: usize) -> Outcome {
        Outcome {
            steps,
            steps_done: 0,
            abort: None,
            recovered: Vec::new(),
            events: Vec::new(),
            duration: 0.0,
            stats: LoopSummary::default(),
            samples_dropped: 0,
        }
    }

    pub fn ok(&self) -> bool {
        self.abort.is_none()
    }
}

/// What the execution tells an observer while the arm moves, in the order it happened.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Observed {
    Event(Event),
    Sample(TrajectorySample),
    /// The robot reported an error during `step`; recovery follows.
    Fault {
        step: usize,
        error: String,
    },
    /// The robot recovered; the interrupted step is retried slowly.
    Recovered {
        step: usize,
    },
}

/// Validates and executes a plan on an arm.
pub fn execute(plan: Plan, config: &Config, arm: &mut dyn Arm) -> Outcome {
    execute_observed(plan, config, arm, &mut |_| {})
}

/// [`execute`], telling `observer` what happens while it happens (from a thread beside
/// the control loop, never from the loop itself).
pub fn execute_observed(
    plan: Plan,
    config: &Config,
    arm: &mut dyn Arm,
    observer: &mut (dyn FnMut(Observed) + Send),
) -> Outcome {
    let steps = plan.steps.len();
    match plan::validate(plan, config) {
        Ok(valid) => execute_valid(valid, config, arm, observer),
        Err(rejection) => Outcome {
            abort: Some(Abort::Rejected(rejection)),
            ..Outcome::empty(steps)
        },
    }
}

/// How often the observer's thread empties the generator's rings during a motion.
const DRAIN_PERIOD: std::time::Duration = std::time::Duration::from_millis(2);

/// Runs one motion of `arm` while a thread beside it hands the generator's events and
/// trajectory samples to `observer`; returns the motion's result and its events.
fn control_observed(
    arm: &mut dyn Arm,
    generator: &mut MotionGenerator,
    handles: &mut Handles,
    observer: &mut (dyn FnMut(Observed) + Send),
) -> (Result<(), crate::robot::RobotError>, Vec<Event>) {
    let over = std::sync::atomic::AtomicBool::new(false);
    let (events, trajectory) = (&mut handles.events, &mut handles.trajectory);
    std::thread::scope(|s| {
        let drain = s.spawn(|| {
            // Not at the loop's priority nor on its CPU, which it would inherit.
            crate::rt::relax();
            let mut seen = Vec::new();
            loop {
                // Read the flag first: what the motion pushed before it ended is drained
                // by the pass after.
                let last = over.load(std::sync::atomic::Ordering::Acquire);
                while let Ok(sample) = trajectory.pop() {
                    observer(Observed::Sample(sample));
                }
                while let Ok(event) = events.pop() {
                    observer(Observed::Event(event));
                    seen.push(event);
                }
                if last {
                    return seen;
                }
                std::thread::sleep(DRAIN_PERIOD);
            }
        });
        let result = {
            // Set however the motion ends, a panic included: the drain must end too.
            let _over = Over(&over);
            arm.control(generator)
        };
        (result, drain.join().expect("the observer's thread"))
    })
}

/// Sets its flag when dropped.
struct Over<'a>(&'a std::sync::atomic::AtomicBool);

impl Drop for Over<'_> {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Release);
    }
}

/// Executes a plan that passed validation (with the same settings).
pub fn execute_valid(
    valid: ValidPlan,
    config: &Config,
    arm: &mut dyn Arm,
    observer: &mut (dyn FnMut(Observed) + Send),
) -> Outcome {
    let mut outcome = Outcome::empty(valid.plan.steps.len());
    let all = waypoints::expand(&valid, config);
    let (mut generator, mut handles) =
        MotionGenerator::new(config, all.len() + 8, 4 * all.len() + 64);
    push_all(&mut handles.waypoints, &all);
    let mut progress = Progress::default();
    let mut stats = crate::stats::LoopStats::default();
    loop {
        let (result, events) = control_observed(arm, &mut generator, &mut handles, observer);
        for event in events {
            progress.apply(&event);
            outcome.events.push(event);
        }
        merge(&mut stats, &arm.take_stats());
        match result {
            Ok(()) => {
                if let Some(reason) = progress.stopped {
                    let step = progress.step;
                    let object = valid.plan.steps.get(step).map(|s| s.object);
                    let label = object.map_or("", |o| valid.plan.label(o)).to_string();
                    outcome.abort = Some(Abort::Stopped {
                        step,
                        object,
                        label,
                        reason,
                    });
                }
                break;
            }
            Err(error) => {
                let step = progress.step;
                observer(Observed::Fault {
                    step,
                    error: error.to_string(),
                });
                if !outcome.recovered.is_empty() {
                    outcome.abort = Some(Abort::Robot {
                        step,
                        error: error.to_string(),
                    });
                    break;
                }
                if let Err(e) = arm.recover() {
                    outcome.abort = Some(Abort::Robot {
                        step,
                        error: e.to_string(),
                    });
                    break;
                }
                outcome.recovered.push((step, error.to_string()));
                observer(Observed::Recovered { step });
                let released = progress.placed_step == Some(step);
                generator.restart(released);
                let held = generator.holding();
                let rest = waypoints::resume(&valid, config, step, arm.pose(), held, released);
                push_all(&mut handles.waypoints, &rest);
            }
        }
    }
    if generator.events_dropped > 0 && outcome.abort.is_none() {
        // The ring is sized to the plan; if it overflowed, what happened is not known.
        outcome.abort = Some(Abort::Robot {
            step: progress.step,
            error: format!("{} motion events were lost", generator.events_dropped),
        });
    }
    outcome.samples_dropped = generator.samples_dropped;
    outcome.steps_done = progress.done;
    outcome.duration = generator.cycles() as f64 * CYCLE;
    outcome.stats = stats.summary();
    outcome
}

fn push_all(queue: &mut rtrb::Producer<Waypoint>, all: &[Waypoint]) {
    for w in all {
        // The ring is sized to the plan, and a restart empties it first.
        queue
            .push(*w)
            .expect("the waypoint ring holds the whole plan");
    }
}

fn merge(into: &mut crate::stats::LoopStats, from: &crate::stats::LoopStats) {
    into.compute.merge(&from.compute);
    into.jitter.merge(&from.jitter);
    into.extrapolated += from.extrapolated;
}

/// The executor's view of where the motion is.
#[derive(Default)]
struct Progress {
    step: usize,
    done: usize,
    /// The last step whose part reached its place (suction goes off there): a retry must
    /// not pick it again.
    placed_step: Option<usize>,
    stopped: Option<StopReason>,
}

impl Progress {
    fn apply(&mut self, event: &Event) {
        self.step = event.step as usize;
        match event.kind {
            EventKind::Reached {
                phase: Phase::Place,
            } => {
                self.done += 1;
                self.placed_step = Some(self.step);
            }
            EventKind::Stopped { reason } => self.stopped = Some(reason),
            _ => {}
        }
    }
}
