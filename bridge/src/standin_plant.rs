//! The simulated Panda as the plant behind the stand-in libfranka (builds without the
//! `libfranka` feature): the shim, its bindings, the safe wrapper and the suction thread
//! over the vacuum gripper all run for real, against the simulator at 1 kHz of wall time.
//! The bridge's tests use it, and `dallebot-bridge serve --backend franka --address
//! standin` drives it from a dataflow.

use crate::franka::{ee_matrix, tip_pose};
use crate::robot::Arm;
use crate::sim::SimPanda;
use dallebot_franka::standin::Plant;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The address that selects this plant in a stand-in build.
pub const ADDRESS: &str = "standin";

pub struct SimPlant {
    state: Mutex<PlantState>,
    tool_offset: f64,
}

struct PlantState {
    sim: SimPanda,
    suction: bool,
    in_motion: bool,
    next: u32,
    deadline: Instant,
}

impl SimPlant {
    /// `sim` behind a robot whose end-effector frame lies `tool_offset` above the tip.
    pub fn new(sim: SimPanda, tool_offset: f64) -> SimPlant {
        SimPlant {
            state: Mutex::new(PlantState {
                sim,
                suction: false,
                in_motion: false,
                next: 0,
                deadline: Instant::now(),
            }),
            tool_offset,
        }
    }

    /// The simulator, once nothing drives it any more.
    pub fn into_sim(self) -> SimPanda {
        self.state
            .into_inner()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .sim
    }
}

impl Plant for SimPlant {
    fn read_pose(&self) -> [f64; 16] {
        let s = self.state.lock().expect("plant");
        ee_matrix(s.sim.pose(), self.tool_offset)
    }

    fn command(&self, pose: &[f64; 16], finished: bool) -> Result<u64, String> {
        let mut s = self.state.lock().expect("plant");
        if !s.in_motion {
            s.sim.begin().map_err(|e| e.to_string())?;
            s.in_motion = true;
            s.next = 0;
            s.deadline = Instant::now();
        }
        let tip = tip_pose(pose, self.tool_offset, s.sim.pose()[3]);
        let (suction, periods) = (s.suction, s.next);
        let accepted = s.sim.accept(tip, suction, periods);
        if accepted.is_err() || finished {
            s.in_motion = false;
        }
        accepted.map_err(|e| e.to_string())?;
        s.next = s.sim.next_periods();
        // Paced at 1 kHz, as the robot is: the vacuum gripper's thread runs in wall time.
        s.deadline += Duration::from_millis(periods as u64);
        let wait = s.deadline.saturating_duration_since(Instant::now());
        drop(s);
        std::thread::sleep(wait);
        Ok(1)
    }

    fn recover(&self) -> bool {
        self.state.lock().expect("plant").sim.recover().is_ok()
    }

    fn suction(&self, on: bool) {
        self.state.lock().expect("plant").suction = on;
    }

    fn vacuum(&self) -> bool {
        self.state.lock().expect("plant").sim.vacuum()
    }
}
