//! Plans on the simulated Panda: motion within the limits, objects where the plan puts them.

use dallebot_bridge::config::Config;
use dallebot_bridge::execute::execute;
use dallebot_bridge::sample::random_plan;
use dallebot_bridge::sim::SimPanda;
use dallebot_types::{Plan, wrap_angle};

/// Where each object of a plan must end: the place of its last step.
fn expected(plan: &Plan) -> Vec<(usize, [f64; 4])> {
    let mut ends: Vec<(usize, [f64; 4])> = Vec::new();
    for s in &plan.steps {
        let p = [s.place.x, s.place.y, s.place.z, s.place.yaw];
        match ends.iter_mut().find(|(o, _)| *o == s.object) {
            Some(e) => e.1 = p,
            None => ends.push((s.object, p)),
        }
    }
    ends
}

/// What one plan showed: steps, the worst object's position and yaw error, motion time.
struct Seen {
    steps: usize,
    off: f64,
    turn: f64,
    duration: f64,
}

fn run(seed: u64, config: &Config) -> Seen {
    let plan = random_plan(seed, 5, config);
    let mut arm = SimPanda::new(config.home, SimPanda::objects_of(&plan));
    let outcome = execute(plan.clone(), config, &mut arm);
    assert!(outcome.ok(), "seed {seed}: {:?}", outcome.abort);
    assert!(
        arm.violations.is_empty(),
        "seed {seed}: {:?}",
        arm.violations
    );
    assert_eq!(outcome.steps_done, plan.steps.len(), "seed {seed}");
    let mut seen = Seen {
        steps: plan.steps.len(),
        off: 0.0,
        turn: 0.0,
        duration: outcome.duration,
    };
    for (id, goal) in expected(&plan) {
        let o = arm.objects.iter().find(|o| o.id == id).unwrap();
        let d = (o.pose[0] - goal[0])
            .hypot(o.pose[1] - goal[1])
            .hypot(o.pose[2] - goal[2]);
        let turn = wrap_angle(o.pose[3] - goal[3]).abs();
        assert!(
            d <= 1e-3 && turn <= 0.5f64.to_radians(),
            "seed {seed}: object {id} off by {d} m, {turn} rad"
        );
        seen.off = seen.off.max(d);
        seen.turn = seen.turn.max(turn);
    }
    seen
}

#[test]
fn thousand_random_plans_end_where_planned_without_violations() {
    let config = Config::default();
    let seen: Vec<Seen> = (0..1000).map(|seed| run(seed, &config)).collect();
    // The figure (shown with --nocapture).
    let max = |f: fn(&Seen) -> f64| seen.iter().map(f).fold(0.0, f64::max);
    println!(
        "1000 plans, {} steps, {:.0} s of motion, no violation; worst object off by {:.2e} m and {:.2e} degrees",
        seen.iter().map(|s| s.steps).sum::<usize>(),
        seen.iter().map(|s| s.duration).sum::<f64>(),
        max(|s| s.off),
        max(|s| s.turn).to_degrees()
    );
}
