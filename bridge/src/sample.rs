//! Synthetic plans with known outcomes, for tests, benchmarks and trying the bridge out:
//! objects at random free places of the workspace, each moved to a random free goal
//! (some set aside first), so that where every object must end is known.

use crate::config::Config;
use dallebot_types::{Plan, PlanStep, Pose3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A random valid plan for `config` from `seed`, with up to `max_objects` objects.
pub fn random_plan(seed: u64, max_objects: usize, config: &Config) -> Plan {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = rng.random_range(1..=max_objects.max(1));
    let mut taken: Vec<[f64; 2]> = Vec::new();
    let mut free = |rng: &mut ChaCha8Rng| loop {
        let p = reachable_point(rng, config);
        if taken
            .iter()
            .all(|q| (q[0] - p[0]).hypot(q[1] - p[1]) > 0.03)
        {
            taken.push(p);
            return p;
        }
    };
    let mut steps = Vec::new();
    for object in 0..n {
        let z = rng.random_range(0.0..0.12);
        let start = free(&mut rng);
        let mut at = Pose3 {
            x: start[0],
            y: start[1],
            z,
            yaw: rng.random_range(-3.1..3.1),
        };
        // One object in three is set aside first, then brought to its goal.
        let moves = if rng.random_bool(1.0 / 3.0) { 2 } else { 1 };
        for _ in 0..moves {
            let goal = free(&mut rng);
            let place = Pose3 {
                x: goal[0],
                y: goal[1],
                z,
                yaw: rng.random_range(-3.1..3.1),
            };
            steps.push(PlanStep {
                object,
                pick: at,
                place,
                intermediate: moves == 2,
            });
            at = place;
        }
    }
    Plan {
        steps,
        ..Plan::default()
    }
}

fn reachable_point(rng: &mut ChaCha8Rng, config: &Config) -> [f64; 2] {
    let w = &config.workspace;
    loop {
        let p = [
            rng.random_range(w.min[0]..w.max[0]),
            rng.random_range(w.min[1]..w.max[1]),
        ];
        if p[0].hypot(p[1]) < config.reach - config.reach_margin - 0.01 {
            return p;
        }
    }
}
