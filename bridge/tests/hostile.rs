//! 10,000 random and adversarial plan messages: none crashes the bridge, none moves the arm,
//! each gets a rejection that names the step (where there is one) and the reason.

use dallebot_bridge::config::Config;
use dallebot_bridge::execute::{Abort, execute};
use dallebot_bridge::plan::{self, Rejection};
use dallebot_bridge::robot::Arm;
use dallebot_bridge::sample::random_plan;
use dallebot_bridge::sim::SimPanda;
use dallebot_types::{Plan, PlanStep, Pose3};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A message that must be refused: either bytes or a decoded plan (as the dataflow's binary
/// messages can carry NaN and infinities, which JSON cannot).
enum Message {
    Bytes(Vec<u8>),
    Plan(Plan),
}

fn field(pose: &mut Pose3, k: usize) -> &mut f64 {
    match k % 4 {
        0 => &mut pose.x,
        1 => &mut pose.y,
        2 => &mut pose.z,
        _ => &mut pose.yaw,
    }
}

fn adversarial(i: u64, config: &Config) -> Message {
    let mut rng = ChaCha8Rng::seed_from_u64(i);
    let mut plan = random_plan(i, 5, config);
    let n = plan.steps.len();
    let k = rng.random_range(0..n);
    let json = serde_json::to_vec(&plan).unwrap();
    match i % 12 {
        0 => {
            let mut bytes = vec![0u8; rng.random_range(0..300)];
            rng.fill_bytes(&mut bytes);
            Message::Bytes(bytes)
        }
        1 => Message::Bytes(json[..rng.random_range(0..json.len() - 1)].to_vec()),
        2 => {
            // A number replaced by a token JSON does not have, or a number out of range.
            let text = String::from_utf8(json).unwrap();
            let tokens = [
                "NaN", "Infinity", "-inf", "1e999", "\"0.4\"", "null", "[]", "{}",
            ];
            let at = text
                .match_indices("\"x\":")
                .nth(rng.random_range(0..n))
                .unwrap()
                .0
                + 4;
            let end = at + text[at..].find([',', '}']).unwrap();
            let token = tokens[rng.random_range(0..tokens.len())];
            Message::Bytes(format!("{}{}{}", &text[..at], token, &text[end..]).into_bytes())
        }
        3 => {
            let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][rng.random_range(0..3)];
            let pose = if rng.random_bool(0.5) {
                &mut plan.steps[k].pick
            } else {
                &mut plan.steps[k].place
            };
            *field(pose, rng.random_range(0..4)) = bad;
            Message::Plan(plan)
        }
        4 => {
            // Huge values anywhere, yaw included (beyond two turns is no angle a plan means).
            let pose = &mut plan.steps[k].place;
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            *field(pose, rng.random_range(0..4)) = sign * rng.random_range(1e3..1e300);
            Message::Plan(plan)
        }
        5 => {
            // Just outside the workspace box on one side.
            let w = config.workspace;
            let axis = rng.random_range(0..2);
            let v = if rng.random_bool(0.5) {
                w.min[axis] - 0.001
            } else {
                w.max[axis] + 0.001
            };
            *field(&mut plan.steps[k].pick, axis) = v;
            Message::Plan(plan)
        }
        6 => {
            plan.steps[k].place.z = -rng.random_range(1e-4..1.0);
            Message::Plan(plan)
        }
        7 => {
            // Inside the box, beyond the reach: its far corners.
            let w = config.workspace;
            plan.steps[k].place.x = w.max[0] - 0.001;
            plan.steps[k].place.y = if rng.random_bool(0.5) {
                w.max[1]
            } else {
                w.min[1]
            } * 0.999;
            Message::Plan(plan)
        }
        8 => {
            let copy = plan.steps[k];
            plan.steps.insert(rng.random_range(k + 1..=n), copy);
            Message::Plan(plan)
        }
        9 => {
            plan.steps[k].place = plan.steps[k].pick;
            Message::Plan(plan)
        }
        10 => {
            // Contradictory: the object is picked again where it was before it moved.
            let again = plan.steps[k];
            plan.steps.push(PlanStep {
                place: Pose3 {
                    x: 0.45,
                    y: 0.0,
                    ..again.place
                },
                ..again
            });
            Message::Plan(plan)
        }
        _ => {
            let steps = vec![plan.steps[0]; plan::MAX_STEPS + 1 + rng.random_range(0..10)];
            Message::Plan(Plan {
                steps,
                ..Plan::default()
            })
        }
    }
}

#[test]
fn ten_thousand_hostile_plans_are_each_rejected_and_move_nothing() {
    let config = Config::default();
    let mut kinds = std::collections::BTreeMap::<String, usize>::new();
    for i in 0..10_000u64 {
        let rejection: Rejection = match adversarial(i, &config) {
            Message::Bytes(bytes) => match plan::parse(&bytes) {
                Err(r) => r,
                Ok(p) => run(i, p, &config),
            },
            Message::Plan(p) => run(i, p, &config),
        };
        assert!(!rejection.to_string().is_empty());
        let kind = format!("{:?}", rejection.reason);
        *kinds
            .entry(kind.split([' ', '(']).next().unwrap().to_string())
            .or_default() += 1;
    }
    // Every kind of refusal was exercised.
    for kind in [
        "Unreadable",
        "TooManySteps",
        "NotFinite",
        "OutsideWorkspace",
        "BelowTable",
        "BeyondReach",
        "EmptyStep",
        "DuplicateStep",
        "YawOutOfRange",
        "NotWhereLeft",
    ] {
        assert!(kinds.contains_key(kind), "{kind} never seen: {kinds:?}");
    }
    // The figure (shown with --nocapture).
    println!("10000 messages rejected, none moved the arm: {kinds:?}");
}

/// Executes a decoded plan that must be refused; returns the refusal.
fn run(i: u64, p: Plan, config: &Config) -> Rejection {
    let mut arm = SimPanda::new(config.home, vec![]);
    arm.record_trace();
    let outcome = execute(p, config, &mut arm);
    assert_eq!(arm.pose(), config.home, "message {i} moved the arm");
    assert!(
        arm.trace.as_ref().unwrap().is_empty(),
        "message {i} commanded the arm"
    );
    assert!(arm.violations.is_empty());
    match outcome.abort {
        Some(Abort::Rejected(r)) => r,
        other => panic!("message {i} was not rejected: {other:?}"),
    }
}
