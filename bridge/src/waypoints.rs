//! Expansion of a validated plan into Cartesian waypoints of the suction tip: for each step
//! approach, descend, suction on (and wait for vacuum), lift, transfer with yaw, descend,
//! suction off, retreat; then home. The tip turns by half the object's rotation either side
//! of the neutral yaw, so no step needs more than half a turn of the wrist from it.

use crate::config::Config;
use crate::plan::ValidPlan;
use dallebot_types::{PlanStep, Pose3};
use serde::{Deserialize, Serialize};

/// What a waypoint is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Phase {
    Approach,
    Pick,
    Lift,
    Transfer,
    Place,
    Retreat,
    Home,
}

/// What happens once the tip is at rest on a waypoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Action {
    None,
    /// Suction on, then wait for vacuum.
    SuctionOn,
    /// Suction off, then wait for the release.
    SuctionOff,
}

/// One target of the motion generator (plain data: it crosses the wait-free queue).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Waypoint {
    /// Tip pose: x, y, z (m), yaw (rad).
    pub target: [f64; 4],
    /// Velocity at the waypoint: zero where the arm stops, vertical where it passes.
    pub velocity: [f64; 4],
    pub action: Action,
    pub step: u32,
    pub phase: Phase,
    /// The plan's last waypoint: hold it until settled, then the motion is finished.
    pub last: bool,
    /// Move toward it at the retry fraction of the limits (a step retried after an error).
    pub slow: bool,
}

/// The waypoints of a whole plan, ending at home.
pub fn expand(plan: &ValidPlan, config: &Config) -> Vec<Waypoint> {
    let mut out = Vec::with_capacity(plan.plan.steps.len() * 6 + 1);
    for (i, (step, rotation)) in plan.plan.steps.iter().zip(&plan.rotations).enumerate() {
        out.extend(step_waypoints(i as u32, step, *rotation, config));
    }
    out.push(home(config, plan.plan.steps.len() as u32));
    out
}

/// The waypoints of one step.
pub fn step_waypoints(
    index: u32,
    step: &PlanStep,
    rotation: f64,
    config: &Config,
) -> [Waypoint; 6] {
    let neutral = config.home[3];
    let pick_yaw = neutral - 0.5 * rotation;
    let place_yaw = neutral + 0.5 * rotation;
    let up = config.approach_height;
    let down = [0.0, 0.0, -config.pass_speed, 0.0];
    let rise = [0.0, 0.0, config.pass_speed, 0.0];
    // Down onto a point, act there, and back up: at the pick, then at the place.
    let visit = |point: &Pose3, yaw: f64, action, [above, on, away]: [Phase; 3]| {
        let at = |z, velocity, action, phase| Waypoint {
            target: [point.x, point.y, z, yaw],
            velocity,
            action,
            step: index,
            phase,
            last: false,
            slow: false,
        };
        [
            at(point.z + up, down, Action::None, above),
            at(point.z, [0.0; 4], action, on),
            at(point.z + up, rise, Action::None, away),
        ]
    };
    let [a, b, c] = visit(
        &step.pick,
        pick_yaw,
        Action::SuctionOn,
        [Phase::Approach, Phase::Pick, Phase::Lift],
    );
    let [d, e, f] = visit(
        &step.place,
        place_yaw,
        Action::SuctionOff,
        [Phase::Transfer, Phase::Place, Phase::Retreat],
    );
    [a, b, c, d, e, f]
}

/// Where a plan resumes after a robot error stopped it during step `from`: straight up from
/// `current` to a safe height, then the rest of that step, slowly, then the remaining steps.
/// `held` says a part is on the cup; `released` that this step's part is already placed.
pub fn resume(
    plan: &ValidPlan,
    config: &Config,
    from: usize,
    current: [f64; 4],
    held: bool,
    released: bool,
) -> Vec<Waypoint> {
    let steps = &plan.plan.steps;
    let mut out = Vec::with_capacity((steps.len() - from.min(steps.len())) * 6 + 2);
    let mut lift = current;
    if let Some(step) = steps.get(from) {
        lift[2] = lift[2].max(step.pick.z.max(step.place.z) + config.approach_height);
        out.push(Waypoint {
            target: lift,
            velocity: [0.0; 4],
            action: Action::None,
            step: from as u32,
            phase: Phase::Lift,
            last: false,
            slow: true,
        });
        let rest = step_waypoints(from as u32, step, plan.rotations[from], config);
        let skip = match (held, released) {
            (_, true) => rest.len(),
            (true, false) => 3,
            (false, false) => 0,
        };
        out.extend(rest[skip..].iter().map(|w| Waypoint { slow: true, ..*w }));
    }
    for (i, (step, rotation)) in steps.iter().zip(&plan.rotations).enumerate().skip(from + 1) {
        out.extend(step_waypoints(i as u32, step, *rotation, config));
    }
    out.push(home(config, steps.len() as u32));
    out
}

/// The final waypoint: home, at rest.
pub fn home(config: &Config, step: u32) -> Waypoint {
    Waypoint {
        target: config.home,
        velocity: [0.0; 4],
        action: Action::None,
        step,
        phase: Phase::Home,
        last: true,
        slow: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::validate;
    use dallebot_types::Plan;

    #[test]
    fn a_step_descends_grips_lifts_turns_and_releases() {
        let config = Config {
            approach_height: 0.08,
            ..Config::default()
        };
        let step = PlanStep {
            object: 3,
            pick: Pose3 {
                x: 0.4,
                y: 0.1,
                z: 0.02,
                yaw: 0.2,
            },
            place: Pose3 {
                x: 0.5,
                y: -0.1,
                z: 0.03,
                yaw: 1.2,
            },
            intermediate: false,
        };
        let plan = validate(
            Plan {
                steps: vec![step],
                ..Plan::default()
            },
            &config,
        )
        .unwrap();
        let w = expand(&plan, &config);
        assert_eq!(w.len(), 7);
        let phases: Vec<Phase> = w.iter().map(|w| w.phase).collect();
        use Phase::*;
        assert_eq!(
            phases,
            [Approach, Pick, Lift, Transfer, Place, Retreat, Home]
        );
        assert_eq!(w[1].target, [0.4, 0.1, 0.02, -0.5]);
        assert_eq!(w[1].action, Action::SuctionOn);
        assert!((w[0].target[2] - 0.10).abs() < 1e-12);
        // The tip turns by the object's rotation between grip and release.
        assert!((w[4].target[3] - w[1].target[3] - 1.0).abs() < 1e-12);
        assert_eq!(w[4].action, Action::SuctionOff);
        // The arm is at rest wherever suction switches, and passes the others vertically.
        assert_eq!(w[1].velocity, [0.0; 4]);
        assert_eq!(w[4].velocity, [0.0; 4]);
        assert!(w[0].velocity[2] < 0.0 && w[2].velocity[2] > 0.0);
        assert!(w[6].last && w[..6].iter().all(|w| !w.last));
    }
}
