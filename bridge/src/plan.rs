//! Plan intake and validation, on the non-realtime side: a plan reaches the arm only as a
//! `ValidPlan`, and a plan that fails any check moves nothing and says which step and why.
//! The schema is `dallebot_types::plan`, the one the pipeline writes.

use crate::config::Config;
use dallebot_types::{Plan, PlanStep, Pose3, wrap_angle};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::fmt;

/// Why a plan was refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Reason {
    /// The bytes are not a plan (with the parser's message, which names line and column).
    Unreadable(String),
    TooManySteps {
        steps: usize,
        limit: usize,
    },
    NotFinite {
        field: String,
    },
    OutsideWorkspace {
        field: String,
        value: f64,
        min: f64,
        max: f64,
    },
    BelowTable {
        field: String,
        z: f64,
        table_z: f64,
    },
    BeyondReach {
        field: String,
        distance: f64,
        limit: f64,
    },
    RotationTooLarge {
        rotation: f64,
        limit: f64,
    },
    YawOutOfRange {
        field: String,
        yaw: f64,
    },
    /// Pick and place are the same pose: the step would move nothing.
    EmptyStep,
    DuplicateStep {
        of: usize,
    },
    /// The step picks its object where no earlier step left it.
    NotWhereLeft {
        object: usize,
        distance: f64,
    },
    /// Another object is already at the pick or place point.
    Occupied {
        field: String,
        by: usize,
    },
}

/// A refused plan: which step (none for the whole message) and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, thiserror::Error)]
pub struct Rejection {
    pub step: Option<usize>,
    pub reason: Reason,
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.step {
            Some(s) => write!(f, "plan rejected at step {s}: ")?,
            None => write!(f, "plan rejected: ")?,
        }
        match &self.reason {
            Reason::Unreadable(e) => write!(f, "not a plan ({e})"),
            Reason::TooManySteps { steps, limit } => {
                write!(f, "{steps} steps, more than the {limit} a plan may have")
            }
            Reason::NotFinite { field } => write!(f, "{field} is not a finite number"),
            Reason::OutsideWorkspace {
                field,
                value,
                min,
                max,
            } => write!(
                f,
                "{field} = {value:.4} m is outside the workspace [{min:.3}, {max:.3}] (setting `workspace`)"
            ),
            Reason::BelowTable { field, z, table_z } => {
                write!(f, "{field} = {z:.4} m is below the table at {table_z:.3} m")
            }
            Reason::BeyondReach {
                field,
                distance,
                limit,
            } => write!(
                f,
                "{field} is {distance:.3} m from the base axis, beyond the reach of {limit:.3} m (reach minus margin)"
            ),
            Reason::RotationTooLarge { rotation, limit } => write!(
                f,
                "turns the object by {:.1} degrees, more than the {:.1} allowed (setting `max_rotation`)",
                rotation.to_degrees(),
                limit.to_degrees()
            ),
            Reason::YawOutOfRange { field, yaw } => {
                write!(f, "{field} = {yaw} rad is more than two turns from 0")
            }
            Reason::EmptyStep => write!(f, "pick and place are the same pose: nothing to move"),
            Reason::DuplicateStep { of } => write!(f, "the same step as step {of}"),
            Reason::NotWhereLeft { object, distance } => write!(
                f,
                "picks object {object} {:.1} mm from where it is at that point of the plan",
                distance * 1e3
            ),
            Reason::Occupied { field, by } => {
                write!(
                    f,
                    "{field} is where object {by} lies at that point of the plan"
                )
            }
        }
    }
}

/// The largest |yaw| a pose may have, radians (two turns either way).
pub const MAX_YAW: f64 = 4.0 * PI;

/// The most steps one plan may have (a table holds a few dozen objects).
pub const MAX_STEPS: usize = 1000;

/// Two poses closer than this are the same place (metres; radians for yaw).
const SAME_PLACE: f64 = 1e-4;
/// How close a pick must be to where its object was left.
const PICK_TOLERANCE: f64 = 0.005;
/// Two objects closer than this at their suction points cannot both be there.
const OCCUPIED: f64 = 0.01;

/// A plan that passed every check, with the rotation of each step in (-pi, pi].
#[derive(Clone, Debug, PartialEq)]
pub struct ValidPlan {
    pub plan: Plan,
    pub rotations: Vec<f64>,
}

/// Reads plan.json bytes.
pub fn parse(bytes: &[u8]) -> Result<Plan, Rejection> {
    serde_json::from_slice(bytes).map_err(|e| Rejection {
        step: None,
        reason: Reason::Unreadable(e.to_string()),
    })
}

/// Checks every step of a plan against the settings, in order.
pub fn validate(plan: Plan, config: &Config) -> Result<ValidPlan, Rejection> {
    if plan.steps.len() > MAX_STEPS {
        let reason = Reason::TooManySteps {
            steps: plan.steps.len(),
            limit: MAX_STEPS,
        };
        return Err(Rejection { step: None, reason });
    }
    // Where each object's suction point is at this point of the plan (known once touched).
    let mut at: Vec<(usize, [f64; 3])> = Vec::new();
    let mut rotations = Vec::with_capacity(plan.steps.len());
    for (i, step) in plan.steps.iter().enumerate() {
        let reject = |reason| Rejection {
            step: Some(i),
            reason,
        };
        for (name, pose) in [("pick", &step.pick), ("place", &step.place)] {
            check_pose(name, pose, config).map_err(reject)?;
        }
        let rotation = wrap_angle(step.place.yaw - step.pick.yaw);
        // A NaN (not expected after the checks above) is refused too.
        if rotation.is_nan() || rotation.abs() > config.max_rotation {
            return Err(reject(Reason::RotationTooLarge {
                rotation,
                limit: config.max_rotation,
            }));
        }
        let pick = [step.pick.x, step.pick.y, step.pick.z];
        let place = [step.place.x, step.place.y, step.place.z];
        if distance(pick, place) < SAME_PLACE && rotation.abs() < SAME_PLACE {
            return Err(reject(Reason::EmptyStep));
        }
        let same =
            |s: &&PlanStep| s.object == step.object && s.pick == step.pick && s.place == step.place;
        if let Some(of) = plan.steps[..i].iter().position(|s| same(&s)) {
            return Err(reject(Reason::DuplicateStep { of }));
        }
        match at.iter().position(|(o, _)| *o == step.object) {
            Some(k) => {
                let d = distance(at[k].1, pick);
                if d > PICK_TOLERANCE {
                    return Err(reject(Reason::NotWhereLeft {
                        object: step.object,
                        distance: d,
                    }));
                }
                at[k].1 = place;
            }
            None => {
                if let Some((by, _)) = at.iter().find(|(_, p)| planar(*p, pick) < OCCUPIED) {
                    return Err(reject(Reason::Occupied {
                        field: "pick".into(),
                        by: *by,
                    }));
                }
                at.push((step.object, place));
            }
        }
        if let Some((by, _)) = at
            .iter()
            .find(|(o, p)| *o != step.object && planar(*p, place) < OCCUPIED)
        {
            return Err(reject(Reason::Occupied {
                field: "place".into(),
                by: *by,
            }));
        }
        rotations.push(rotation);
    }
    Ok(ValidPlan { plan, rotations })
}

fn check_pose(name: &str, pose: &Pose3, config: &Config) -> Result<(), Reason> {
    let fields = [
        ("x", pose.x),
        ("y", pose.y),
        ("z", pose.z),
        ("yaw", pose.yaw),
    ];
    for (axis, v) in fields {
        if !v.is_finite() {
            return Err(Reason::NotFinite {
                field: format!("{name}.{axis}"),
            });
        }
    }
    // A yaw of many turns is no angle a plan means (and its differences overflow).
    if pose.yaw.abs() > MAX_YAW {
        return Err(Reason::YawOutOfRange {
            field: format!("{name}.yaw"),
            yaw: pose.yaw,
        });
    }
    if pose.z < config.table_z {
        return Err(Reason::BelowTable {
            field: format!("{name}.z"),
            z: pose.z,
            table_z: config.table_z,
        });
    }
    let w = &config.workspace;
    // The approach point above it must be inside too.
    let coords = [
        ("x", pose.x),
        ("y", pose.y),
        ("z", pose.z + config.approach_height),
    ];
    for (k, (axis, v)) in coords.into_iter().enumerate() {
        if v < w.min[k] || v > w.max[k] {
            let field = if axis == "z" {
                format!("{name}.z + approach_height")
            } else {
                format!("{name}.{axis}")
            };
            return Err(Reason::OutsideWorkspace {
                field,
                value: v,
                min: w.min[k],
                max: w.max[k],
            });
        }
    }
    let radial = pose.x.hypot(pose.y);
    let limit = config.reach - config.reach_margin;
    if radial > limit {
        return Err(Reason::BeyondReach {
            field: name.into(),
            distance: radial,
            limit,
        });
    }
    Ok(())
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn planar(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, y: f64, yaw: f64) -> Pose3 {
        Pose3 { x, y, z: 0.02, yaw }
    }

    fn step(object: usize, pick: Pose3, place: Pose3) -> PlanStep {
        PlanStep {
            object,
            pick,
            place,
            intermediate: false,
        }
    }

    fn plan(steps: Vec<PlanStep>) -> Plan {
        Plan {
            steps,
            ..Plan::default()
        }
    }

    fn rejected(p: Plan) -> Rejection {
        validate(p, &Config::default()).unwrap_err()
    }

    #[test]
    fn a_good_plan_passes_with_wrapped_rotations() {
        let p = plan(vec![
            step(0, pose(0.4, 0.1, 3.0), pose(0.5, -0.1, -3.0)),
            step(1, pose(0.3, 0.2, 0.0), pose(0.6, 0.2, 1.0)),
            step(0, pose(0.5, -0.1, -3.0), pose(0.45, 0.0, -3.0)),
        ]);
        let v = validate(p, &Config::default()).unwrap();
        assert!((v.rotations[0] - (2.0 * PI - 6.0)).abs() < 1e-12);
        assert_eq!(v.rotations[2], 0.0);
    }

    #[test]
    fn each_check_names_its_step_and_field() {
        let good = step(0, pose(0.4, 0.1, 0.0), pose(0.5, 0.0, 0.5));
        let mut bad = good;
        bad.place.y = f64::NAN;
        let r = rejected(plan(vec![good, bad]));
        assert_eq!(r.step, Some(1));
        assert_eq!(
            r.reason,
            Reason::NotFinite {
                field: "place.y".into()
            }
        );

        let mut bad = good;
        bad.pick.x = 2.0;
        assert!(
            matches!(rejected(plan(vec![bad])).reason, Reason::OutsideWorkspace { ref field, .. } if field == "pick.x")
        );
        let mut bad = good;
        bad.place.z = -0.01;
        assert!(matches!(
            rejected(plan(vec![bad])).reason,
            Reason::BelowTable { .. }
        ));
        let mut bad = good;
        bad.place = pose(0.8, 0.5, 0.0);
        assert!(matches!(
            rejected(plan(vec![bad])).reason,
            Reason::BeyondReach { .. }
        ));
        let mut bad = good;
        bad.place.z = 0.55;
        let r = rejected(plan(vec![bad]));
        assert!(r.to_string().contains("place.z + approach_height"), "{r}");

        let config = Config {
            max_rotation: 1.0,
            ..Config::default()
        };
        let mut bad = good;
        bad.place.yaw = 1.5;
        let r = validate(plan(vec![bad]), &config).unwrap_err();
        assert!(matches!(r.reason, Reason::RotationTooLarge { .. }));

        let mut bad = good;
        bad.place = bad.pick;
        assert_eq!(rejected(plan(vec![bad])).reason, Reason::EmptyStep);
        let back = step(0, good.place, good.pick);
        assert_eq!(
            rejected(plan(vec![good, back, good])).reason,
            Reason::DuplicateStep { of: 0 }
        );
    }

    #[test]
    fn contradictory_steps_are_refused() {
        let a = step(0, pose(0.4, 0.1, 0.0), pose(0.5, 0.0, 0.0));
        // Object 0 is at (0.5, 0) now, not at (0.4, 0.1).
        let again = step(0, pose(0.4, 0.1, 0.0), pose(0.6, 0.0, 0.0));
        let r = rejected(plan(vec![a, again]));
        assert!(
            matches!(r.reason, Reason::NotWhereLeft { object: 0, .. }),
            "{r}"
        );
        // Object 1 placed where object 0 now lies.
        let onto = step(1, pose(0.3, -0.2, 0.0), pose(0.5, 0.0, 0.0));
        let r = rejected(plan(vec![a, onto]));
        assert_eq!(
            r.reason,
            Reason::Occupied {
                field: "place".into(),
                by: 0
            }
        );
        // Picking a new object where another was put.
        let from = step(1, pose(0.5, 0.0, 0.0), pose(0.3, -0.2, 0.0));
        assert!(matches!(
            rejected(plan(vec![a, from])).reason,
            Reason::Occupied { .. }
        ));
    }

    #[test]
    fn unreadable_bytes_say_where() {
        let r = parse(b"{\"steps\": [ {\"object\": 1, ").unwrap_err();
        assert_eq!(r.step, None);
        assert!(r.to_string().contains("line 1"), "{r}");
        let r = parse(b"\xff\xfe").unwrap_err();
        assert!(matches!(r.reason, Reason::Unreadable(_)));
    }
}
