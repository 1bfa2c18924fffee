//! Faults on the simulated Panda: a lost heartbeat, a lost part and robot errors mid-transfer
//! stop (or resume) the motion within the limits and say why.

use dallebot_bridge::config::Config;
use dallebot_bridge::execute::{Abort, Outcome, execute};
use dallebot_bridge::motion::{EventKind, StopReason};
use dallebot_bridge::robot::Arm;
use dallebot_bridge::sim::SimPanda;
use dallebot_bridge::waypoints::Phase;
use dallebot_types::{Plan, PlanObject, PlanStep, Pose3, wrap_angle};

fn plan() -> Plan {
    let step = |object, from: [f64; 2], to: [f64; 2]| PlanStep {
        object,
        pick: Pose3 {
            x: from[0],
            y: from[1],
            z: 0.03,
            yaw: 0.3,
        },
        place: Pose3 {
            x: to[0],
            y: to[1],
            z: 0.03,
            yaw: -0.4,
        },
        intermediate: false,
    };
    Plan {
        objects: vec![
            PlanObject {
                id: 0,
                label: "mug".into(),
                ..PlanObject::default()
            },
            PlanObject {
                id: 1,
                label: "fork".into(),
                ..PlanObject::default()
            },
        ],
        steps: vec![
            step(0, [0.35, 0.25], [0.6, -0.25]),
            step(1, [0.5, 0.1], [0.4, -0.1]),
        ],
        ..Plan::default()
    }
}

fn arm(config: &Config, plan: &Plan) -> SimPanda {
    let mut arm = SimPanda::new(config.home, SimPanda::objects_of(plan));
    arm.record_trace();
    arm
}

/// The cycle halfway through step 0's transfer, from a clean run.
fn mid_transfer(config: &Config) -> u64 {
    let plan = plan();
    let outcome = execute(plan.clone(), config, &mut arm(config, &plan));
    assert!(outcome.ok());
    let at = |phase| {
        outcome
            .events
            .iter()
            .find(|e| e.step == 0 && e.kind == EventKind::Reached { phase })
            .unwrap()
            .cycle
    };
    (at(Phase::Lift) + at(Phase::Transfer)) / 2
}

/// The arm ends at rest, and moved as far as a stop from that speed allows.
fn assert_stopped_at_rest(arm: &SimPanda) {
    assert!(arm.violations.is_empty(), "{:?}", arm.violations);
    let trace = arm.trace.as_ref().unwrap();
    let last = trace.len() - 1;
    assert_eq!(
        trace[last].pose,
        trace[last - 1].pose,
        "still moving at the end"
    );
}

fn stop_reason(outcome: &Outcome) -> (usize, StopReason) {
    match &outcome.abort {
        Some(Abort::Stopped { step, reason, .. }) => (*step, *reason),
        other => panic!("not stopped: {other:?}"),
    }
}

#[test]
fn heartbeat_lost_mid_transfer_stops_within_the_limits() {
    let config = Config::default();
    let at = mid_transfer(&config);
    let plan = plan();
    let mut arm = arm(&config, &plan);
    arm.faults.heartbeat_stops_at = Some(at);
    let outcome = execute(plan, &config, &mut arm);
    assert_eq!(stop_reason(&outcome), (0, StopReason::HeartbeatLost));
    assert_eq!(outcome.steps_done, 0);
    assert_stopped_at_rest(&arm);
    let braking = outcome
        .events
        .iter()
        .find(|e| matches!(e.kind, EventKind::Braking { .. }))
        .unwrap();
    let stopped = outcome
        .events
        .iter()
        .find(|e| matches!(e.kind, EventKind::Stopped { .. }))
        .unwrap();
    // Detected within the timeout (and one beat), at rest within the braking bound.
    let timeout = (config.heartbeat_timeout * 1000.0) as u64;
    assert!(
        braking.cycle > at && braking.cycle <= at + timeout + 10,
        "{} vs {at}",
        braking.cycle
    );
    let bound = (config.braking_time() * 1000.0).ceil() as u64;
    assert!(
        stopped.cycle - braking.cycle <= bound,
        "{} cycles to rest, the bound is {bound}",
        stopped.cycle - braking.cycle
    );
    let message = outcome.abort.unwrap().to_string();
    assert!(
        message.contains("step 0") && message.contains("heartbeat"),
        "{message}"
    );
}

#[test]
fn vacuum_lost_mid_transfer_stops_and_names_the_part() {
    let config = Config::default();
    let plan = plan();
    let mut arm = arm(&config, &plan);
    arm.faults.lose_part = Some((0, 0.1));
    let outcome = execute(plan, &config, &mut arm);
    assert_eq!(stop_reason(&outcome), (0, StopReason::PartLost));
    assert_stopped_at_rest(&arm);
    let message = outcome.abort.unwrap().to_string();
    assert!(
        message.contains("object 0, mug") && message.contains("vacuum"),
        "{message}"
    );
    assert!(arm.objects[0].dropped);
    // The arm stopped soon after the drop: not far from where the part fell.
    let tip = arm.pose();
    let part = arm.objects[0].pose;
    assert!((tip[0] - part[0]).hypot(tip[1] - part[1]) < 0.1);
    assert!(
        !arm.trace.as_ref().unwrap().last().unwrap().suction,
        "suction left on"
    );
}

#[test]
fn a_robot_error_mid_transfer_is_recovered_once_and_the_plan_completes() {
    let config = Config::default();
    let at = mid_transfer(&config);
    let plan = plan();
    let mut arm = arm(&config, &plan);
    arm.faults.robot_errors = vec![at];
    let outcome = execute(plan.clone(), &config, &mut arm);
    assert!(outcome.ok(), "{:?}", outcome.abort);
    assert_eq!(outcome.recovered.len(), 1);
    assert_eq!(outcome.recovered[0].0, 0);
    assert_eq!(outcome.steps_done, 2);
    assert!(arm.violations.is_empty());
    for step in &plan.steps {
        let o = arm.objects.iter().find(|o| o.id == step.object).unwrap();
        let p = step.place;
        assert!((o.pose[0] - p.x).hypot(o.pose[1] - p.y) < 1e-3);
        assert!(wrap_angle(o.pose[3] - p.yaw).abs() < 0.5f64.to_radians());
    }
}

#[test]
fn a_second_robot_error_aborts_with_the_reason() {
    let config = Config::default();
    let at = mid_transfer(&config);
    let plan = plan();
    let mut arm = arm(&config, &plan);
    arm.faults.robot_errors = vec![at, at + 300];
    let outcome = execute(plan, &config, &mut arm);
    match &outcome.abort {
        Some(Abort::Robot { step: 0, error }) => assert!(error.contains("reflex"), "{error}"),
        other => panic!("{other:?}"),
    }
    assert_eq!(outcome.recovered.len(), 1);
    assert!(arm.violations.is_empty());
}

#[test]
fn no_vacuum_at_a_pick_stops_there() {
    let config = Config::default();
    let plan = plan();
    let mut arm = arm(&config, &plan);
    arm.faults.no_vacuum = Some(1);
    let outcome = execute(plan, &config, &mut arm);
    assert_eq!(stop_reason(&outcome), (1, StopReason::NoVacuum));
    assert_eq!(outcome.steps_done, 1);
    assert!(arm.violations.is_empty());
}

#[test]
fn a_robot_error_while_releasing_does_not_pick_the_part_again() {
    let config = Config::default();
    let plan = plan();
    let clean = execute(plan.clone(), &config, &mut arm(&config, &plan));
    let placed = clean
        .events
        .iter()
        .find(|e| {
            e.step == 0
                && e.kind
                    == EventKind::Reached {
                        phase: Phase::Place,
                    }
        })
        .unwrap()
        .cycle;
    for after in [0, 1, 50] {
        let mut arm = arm(&config, &plan);
        arm.faults.robot_errors = vec![placed + after];
        let outcome = execute(plan.clone(), &config, &mut arm);
        assert!(outcome.ok(), "{after}: {:?}", outcome.abort);
        assert_eq!(outcome.recovered.len(), 1);
        assert_eq!(outcome.steps_done, 2, "{after}");
        assert!(arm.violations.is_empty());
        for step in &plan.steps {
            let o = arm.objects.iter().find(|o| o.id == step.object).unwrap();
            let p = step.place;
            assert!(
                (o.pose[0] - p.x).hypot(o.pose[1] - p.y) < 1e-3,
                "{after}: {o:?}"
            );
        }
    }
}
