//! The realtime arm bridge: turns a pick-and-place plan into Cartesian motion of a Franka
//! Emika Panda with a suction gripper. It owns plan validation, waypoint expansion, the 1 kHz
//! motion generator (Ruckig through a fixed-size binding), suction I/O, the watchdog, and the
//! simulated Panda every test runs on.
//!
//! Of the dallebot crates it depends only on `dallebot-types` (the plan.json schema it
//! validates, `Plan`), `dallebot-franka` and `dallebot-shm` (the host's shared memory, for
//! its link with the dataflow's arm node, [`link`]), and must not depend on the dataflow
//! runtime or the operators: it runs as a process of its own beside the arm, and nothing
//! but a validated plan reaches it.

pub mod config;
pub mod execute;
pub mod franka;
pub mod limits;
pub mod link;
pub mod motion;
pub mod otg;
pub mod plan;
pub mod plots;
pub mod robot;
pub mod rt;
pub mod sample;
pub mod sim;
#[cfg(not(feature = "libfranka"))]
pub mod standin_plant;
pub mod stats;
pub mod suction;
pub mod trace;
pub mod waypoints;
