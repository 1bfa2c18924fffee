//! The libfranka backend: the same motion generator, run from libfranka's 1 kHz
//! CartesianPose callback, with suction on its own thread. The commanded end-effector frame
//! points down (roll pi) and turns by the tip's yaw; it lies `tool_offset` above the tip.

use crate::motion::{CycleInput, MotionGenerator};
use crate::robot::{Arm, RobotError};
use crate::stats::LoopStats;
use crate::suction::SuctionThread;
use dallebot_franka::{Control, ErrorKind, Robot};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// The end-effector pose (column-major 4x4) of a tip pose: rotation Rz(yaw)·Rx(pi).
pub fn ee_matrix(tip: [f64; 4], tool_offset: f64) -> [f64; 16] {
    let (s, c) = tip[3].sin_cos();
    [
        c,
        s,
        0.0,
        0.0, //
        s,
        -c,
        0.0,
        0.0, //
        0.0,
        0.0,
        -1.0,
        0.0, //
        tip[0],
        tip[1],
        tip[2] + tool_offset,
        1.0,
    ]
}

/// The tip pose of an end-effector pose, its yaw unwrapped to the turn nearest `near`.
pub fn tip_pose(m: &[f64; 16], tool_offset: f64, near: f64) -> [f64; 4] {
    let yaw = m[1].atan2(m[0]);
    let turns = ((near - yaw) / std::f64::consts::TAU).round();
    [
        m[12],
        m[13],
        m[14] - tool_offset,
        yaw + turns * std::f64::consts::TAU,
    ]
}

fn robot_error(e: dallebot_franka::Error) -> RobotError {
    match e.kind {
        ErrorKind::Control => RobotError::Reflex(e.message),
        ErrorKind::Network => RobotError::Network(e.message),
        _ => RobotError::Control(e.message),
    }
}

/// A Panda through libfranka.
pub struct FrankaArm {
    robot: Robot,
    tool_offset: f64,
    suction: SuctionThread,
    /// Incremented by the dataflow side; motion stops when it stops changing.
    pub heartbeat: Arc<AtomicU64>,
    pub stop: Arc<AtomicBool>,
    pose: [f64; 4],
    stats: LoopStats,
}

impl FrankaArm {
    pub fn new(
        mut robot: Robot,
        tool_offset: f64,
        suction: SuctionThread,
    ) -> Result<FrankaArm, RobotError> {
        let state = robot.read_once().map_err(robot_error)?;
        Ok(FrankaArm {
            pose: tip_pose(&state.o_t_ee, tool_offset, 0.0),
            robot,
            tool_offset,
            suction,
            heartbeat: Arc::new(AtomicU64::new(0)),
            stop: Arc::new(AtomicBool::new(false)),
            stats: LoopStats::default(),
        })
    }
}

impl Arm for FrankaArm {
    fn pose(&self) -> [f64; 4] {
        self.pose
    }

    fn control(&mut self, generator: &mut MotionGenerator) -> Result<(), RobotError> {
        let offset = self.tool_offset;
        let link = self.suction.link.clone();
        let (heartbeat, stop) = (self.heartbeat.clone(), self.stop.clone());
        let stats = &mut self.stats;
        let pose = &mut self.pose;
        // The callback: the generator's cycle and fixed-size conversions, nothing else.
        let result = self.robot.control_cartesian(|state, period_s, command| {
            let commanded = tip_pose(&state.o_t_ee_c, offset, pose[3]);
            let input = CycleInput {
                measured: tip_pose(&state.o_t_ee, offset, commanded[3]),
                commanded,
                periods: (period_s * 1000.0).round() as u32,
                vacuum: link.vacuum(),
                heartbeat: heartbeat.load(Ordering::Acquire),
                stop: stop.load(Ordering::Relaxed),
            };
            let out = stats.timed(input.periods, true, || generator.cycle(&input));
            link.set_suction(out.suction);
            *command = ee_matrix(out.command, offset);
            *pose = out.command;
            if out.finished {
                Control::Finished
            } else {
                Control::Continue
            }
        });
        result.map_err(robot_error)
    }

    fn recover(&mut self) -> Result<(), RobotError> {
        self.robot
            .automatic_error_recovery()
            .map_err(|e| RobotError::Recovery(e.message))?;
        let state = self.robot.read_once().map_err(robot_error)?;
        self.pose = tip_pose(&state.o_t_ee, self.tool_offset, self.pose[3]);
        Ok(())
    }

    fn take_stats(&mut self) -> LoopStats {
        std::mem::take(&mut self.stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrices_round_trip_and_point_down() {
        let tip = [0.4, -0.1, 0.05, 2.9];
        let m = ee_matrix(tip, 0.1);
        assert_eq!(m[10], -1.0);
        assert!((m[14] - 0.15).abs() < 1e-15);
        let back = tip_pose(&m, 0.1, 2.9);
        for i in 0..4 {
            assert!((back[i] - tip[i]).abs() < 1e-12);
        }
        // Past pi the yaw stays continuous with the previous one.
        let m = ee_matrix([0.4, 0.0, 0.0, 3.3], 0.0);
        assert!((tip_pose(&m, 0.0, 3.2)[3] - 3.3).abs() < 1e-12);
    }
}
