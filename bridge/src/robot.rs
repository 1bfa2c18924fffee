//! What the executor needs from an arm, whichever backend it is (the simulator or libfranka).

use crate::motion::MotionGenerator;
use crate::stats::LoopStats;
use serde::{Deserialize, Serialize};

/// An error the robot reported; the motion stopped (the robot brakes by itself).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
pub enum RobotError {
    #[error("the first command was not the robot's current pose (start pose discontinuity)")]
    StartPoseDiscontinuity,
    #[error("reflex: {0}")]
    Reflex(String),
    #[error("communication with the controller failed: {0}")]
    Network(String),
    #[error("the robot refused the motion: {0}")]
    Control(String),
    #[error("error recovery failed: {0}")]
    Recovery(String),
}

/// One commanded sample: time (s), tip pose (x, y, z, yaw) and suction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceSample {
    pub t: f64,
    pub pose: [f64; 4],
    pub suction: bool,
}

/// A robot arm the bridge drives.
pub trait Arm {
    /// The tip pose now (x, y, z, yaw).
    fn pose(&self) -> [f64; 4];
    /// Runs the 1 kHz loop with `generator` until it reports the motion finished, or the
    /// robot stops it with an error.
    fn control(&mut self, generator: &mut MotionGenerator) -> Result<(), RobotError>;
    /// Clears an error state so that motion can start again.
    fn recover(&mut self) -> Result<(), RobotError>;
    /// The loop statistics since the last call.
    fn take_stats(&mut self) -> LoopStats;
}
