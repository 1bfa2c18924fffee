//! The realtime arm bridge: turns a pick-and-place plan into Cartesian motion of a Franka
//! Emika Panda with a suction gripper. It owns plan validation, waypoint expansion, the 1 kHz
//! motion generator (Ruckig through a fixed-size binding), suction I/O, the watchdog, and the
//! simulated Panda every test runs on.

pub mod otg;
pub mod config;
pub mod limits;
pub mod plan;
pub mod waypoints;
pub mod motion;
pub mod stats;
pub mod robot;
pub mod sim;
pub mod execute;
pub mod sample;
pub mod trace;
pub mod rt;
pub mod plots;
pub mod suction;
pub mod franka;
