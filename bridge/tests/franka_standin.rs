//! The libfranka backend end to end against the stand-in: the shim, its bindgen bindings,
//! the safe wrapper, the suction thread over the vacuum gripper, and the executor's
//! recovery, all driven by the simulated Panda as the stand-in's plant at 1 kHz.

use dallebot_bridge::config::Config;
use dallebot_bridge::execute::execute;
use dallebot_bridge::franka::FrankaArm;
use dallebot_bridge::sim::SimPanda;
use dallebot_bridge::standin_plant::SimPlant;
use dallebot_bridge::suction::{FrankaVacuum, SuctionThread};
use dallebot_franka::standin;
use dallebot_franka::{ErrorKind, Robot, VacuumGripper};
use dallebot_types::{Plan, PlanStep, Pose3};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

const OFFSET: f64 = 0.02;

fn plan() -> Plan {
    Plan {
        steps: vec![PlanStep {
            object: 0,
            pick: Pose3 {
                x: 0.40,
                y: 0.05,
                z: 0.02,
                yaw: 0.2,
            },
            place: Pose3 {
                x: 0.45,
                y: -0.05,
                z: 0.02,
                yaw: 0.9,
            },
            intermediate: false,
        }],
        ..Plan::default()
    }
}

fn config() -> Config {
    Config {
        approach_height: 0.04,
        release_time: 0.05,
        home: [0.42, 0.0, 0.1, 0.0],
        tool_offset: OFFSET,
        ..Config::default()
    }
}

/// Runs the plan through the stand-in; returns the outcome and the simulator.
fn run(robot_error_at: Option<u64>) -> (dallebot_bridge::execute::Outcome, SimPanda) {
    let config = config();
    let plan = plan();
    let mut sim = SimPanda::new(config.home, SimPanda::objects_of(&plan));
    if let Some(at) = robot_error_at {
        sim.faults.robot_errors = vec![at];
    }
    let plant = Arc::new(SimPlant::new(sim, OFFSET));
    let installed = standin::install(plant.clone());
    let robot = Robot::connect("standin", false).expect("the stand-in connects with a plant");
    let gripper = VacuumGripper::connect("standin").unwrap();
    let suction = SuctionThread::spawn(
        Box::new(FrankaVacuum { gripper, level: 80 }),
        Duration::from_secs(1),
        Duration::from_millis(2),
    )
    .unwrap();
    let mut arm = FrankaArm::new(robot, OFFSET, suction).unwrap();
    // The dataflow's heartbeat.
    let beating = Arc::new(AtomicBool::new(true));
    let (beat, counter) = (beating.clone(), arm.heartbeat.clone());
    let heart = std::thread::spawn(move || {
        while beat.load(Ordering::Relaxed) {
            counter.fetch_add(1, Ordering::Release);
            std::thread::sleep(Duration::from_millis(10));
        }
    });
    let outcome = execute(plan, &config, &mut arm);
    beating.store(false, Ordering::Relaxed);
    heart.join().unwrap();
    drop(arm);
    drop(installed);
    let plant = Arc::try_unwrap(plant)
        .ok()
        .expect("the plant is no longer shared");
    (outcome, plant.into_sim())
}

fn assert_placed(sim: &SimPanda) {
    assert!(sim.violations.is_empty(), "{:?}", sim.violations);
    let place = plan().steps[0].place;
    let o = sim.objects[0].pose;
    assert!((o[0] - place.x).hypot(o[1] - place.y) < 1e-3, "{o:?}");
    assert!((o[3] - place.yaw).abs() < 0.5f64.to_radians(), "{o:?}");
}

#[test]
fn the_shim_drives_the_simulated_panda_through_the_standin() {
    // Without a plant the stand-in says this build cannot reach a robot.
    let e = Robot::connect("172.16.0.2", true)
        .err()
        .expect("no plant, no robot");
    assert_eq!(e.kind, ErrorKind::Network);
    assert!(e.message.contains("stand-in"), "{}", e.message);

    let (outcome, sim) = run(None);
    assert!(outcome.ok(), "{:?}", outcome.abort);
    assert_eq!(outcome.steps_done, 1);
    assert_placed(&sim);
    // The loop ran through the callback (its statistics were kept there).
    assert!(outcome.stats.compute.count > 1000);

    // A reflex mid-motion: ControlException through the shim, automaticErrorRecovery, the
    // step retried slowly, the plan completed.
    let (outcome, sim) = run(Some(900));
    assert!(outcome.ok(), "{:?}", outcome.abort);
    assert_eq!(outcome.recovered.len(), 1, "{:?}", outcome.recovered);
    assert!(
        outcome.recovered[0].1.contains("reflex"),
        "{:?}",
        outcome.recovered
    );
    assert_placed(&sim);
}
