//! The bridge's settings: workspace, heights, speeds and timeouts. Every field has a default
//! for the Panda with a suction cup on a table at z = 0 of the base frame.

use crate::limits::{CartesianLimits, PANDA};
use serde::{Deserialize, Serialize};

/// An axis-aligned box in the base frame, metres (the suction tip must stay inside).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Workspace {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Plans run at this fraction of the Panda's Cartesian limits, (0, 1].
    pub limit_fraction: f64,
    /// The fraction used to retry a step slowly after a robot error.
    pub retry_fraction: f64,
    pub workspace: Workspace,
    /// The table's height in the base frame; nothing may go below it.
    pub table_z: f64,
    /// The Panda's reach from the base's vertical axis, and the margin kept from it.
    pub reach: f64,
    pub reach_margin: f64,
    /// The largest rotation of one object in one step, radians.
    pub max_rotation: f64,
    /// Height above the pick or place point where the descent starts and the lift ends.
    pub approach_height: f64,
    /// The commanded end-effector frame lies this far above the suction tip (along the
    /// tool axis, which points down).
    pub tool_offset: f64,
    /// Vertical speed through the approach and lift waypoints (so the arm does not stop
    /// there), m/s.
    pub pass_speed: f64,
    /// How long to wait for vacuum at a pick before giving up, seconds.
    pub vacuum_timeout: f64,
    /// How long vacuum may drop out while a part is held before it counts as lost, seconds.
    pub vacuum_debounce: f64,
    /// How long to wait at a place after suction off, seconds.
    pub release_time: f64,
    /// Motion stops when no heartbeat arrived for this long, seconds (0 turns it off).
    pub heartbeat_timeout: f64,
    /// The suction tip's pose (x, y, z, yaw) where the arm starts and rests.
    pub home: [f64; 4],
    /// The motion counts as settled when the measured pose is this close to the target, m.
    pub settle_tolerance: f64,
    /// How long to wait for the arm to settle on the final target before giving up, seconds.
    pub settle_timeout: f64,
}

impl Default for Config {
    fn default() -> Config {
        Config {
            limit_fraction: 0.5,
            retry_fraction: 0.25,
            workspace: Workspace {
                min: [0.15, -0.55, 0.0],
                max: [0.85, 0.55, 0.6],
            },
            table_z: 0.0,
            reach: 0.855,
            reach_margin: 0.05,
            max_rotation: std::f64::consts::PI,
            approach_height: 0.10,
            tool_offset: 0.0,
            pass_speed: 0.05,
            vacuum_timeout: 1.0,
            vacuum_debounce: 0.02,
            release_time: 0.2,
            heartbeat_timeout: 0.25,
            home: [0.35, 0.0, 0.35, 0.0],
            settle_tolerance: 1e-4,
            settle_timeout: 1.0,
        }
    }
}

/// A setting that cannot work, named by its field.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("bridge setting `{field}` = {value}: {expected}")]
pub struct ConfigError {
    pub field: &'static str,
    pub value: String,
    pub expected: &'static str,
}

impl Config {
    /// The limits plans run at.
    pub fn limits(&self) -> CartesianLimits {
        PANDA.scaled(self.limit_fraction)
    }

    /// The longest a stop from any motion the plans make can take, seconds: per axis, the
    /// acceleration ramped down and up again at the jerk limit, and the speed taken off at
    /// the acceleration limit (v/a + 2a/j).
    pub fn braking_time(&self) -> f64 {
        let limits = self.limits().per_axis();
        (0..4)
            .map(|i| {
                let (v, a, j) = (
                    limits.max_velocity[i],
                    limits.max_acceleration[i],
                    limits.max_jerk[i],
                );
                v / a + 2.0 * a / j
            })
            .fold(0.0, f64::max)
    }

    /// Checks that the settings make sense together.
    pub fn check(&self) -> Result<(), ConfigError> {
        self.check_numbers()?;
        self.check_geometry()
    }

    /// Fractions, positive durations and distances, timeouts a control cycle can keep.
    fn check_numbers(&self) -> Result<(), ConfigError> {
        let fraction = |v: f64| v.is_finite() && v > 0.0 && v <= 1.0;
        if !fraction(self.limit_fraction) {
            return invalid(
                "limit_fraction",
                self.limit_fraction,
                "a fraction in (0, 1]",
            );
        }
        if !fraction(self.retry_fraction) {
            return invalid(
                "retry_fraction",
                self.retry_fraction,
                "a fraction in (0, 1]",
            );
        }
        for (field, v) in [
            ("approach_height", self.approach_height),
            ("vacuum_timeout", self.vacuum_timeout),
            ("release_time", self.release_time),
            ("settle_tolerance", self.settle_tolerance),
            ("settle_timeout", self.settle_timeout),
            ("reach", self.reach),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return invalid(field, v, "a positive number");
            }
        }
        for (field, v) in [
            ("tool_offset", self.tool_offset),
            ("pass_speed", self.pass_speed),
            ("vacuum_debounce", self.vacuum_debounce),
            ("heartbeat_timeout", self.heartbeat_timeout),
            ("reach_margin", self.reach_margin),
            ("max_rotation", self.max_rotation),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return invalid(field, v, "zero or a positive number");
            }
        }
        // Timeouts shorter than a control cycle cannot be kept.
        for (field, v) in [
            ("vacuum_timeout", self.vacuum_timeout),
            ("release_time", self.release_time),
            ("settle_timeout", self.settle_timeout),
            ("vacuum_debounce", self.vacuum_debounce),
            ("heartbeat_timeout", self.heartbeat_timeout),
        ] {
            if v > 0.0 && v < 0.001 {
                return invalid(field, v, "0 or at least 0.001 s (one control cycle)");
            }
        }
        Ok(())
    }

    /// Motion the arm can stop, a workspace, the table and home as finite numbers.
    fn check_geometry(&self) -> Result<(), ConfigError> {
        // The arm must be able to stop from the pass speed within the approach height.
        let a = self.limits().per_axis().max_acceleration[2];
        if self.pass_speed * self.pass_speed / a > 0.5 * self.approach_height {
            return invalid(
                "pass_speed",
                self.pass_speed,
                "slow enough to stop within half the approach height",
            );
        }
        let w = &self.workspace;
        for i in 0..3 {
            if !(w.min[i].is_finite() && w.max[i].is_finite() && w.min[i] < w.max[i]) {
                return invalid("workspace", w.min[i], "min below max on every axis");
            }
        }
        if !self.table_z.is_finite() {
            return invalid("table_z", self.table_z, "a finite height");
        }
        if !self.home.iter().all(|v| v.is_finite()) {
            return invalid("home", f64::NAN, "a finite pose");
        }
        Ok(())
    }
}

fn invalid(field: &'static str, value: f64, expected: &'static str) -> Result<(), ConfigError> {
    Err(ConfigError {
        field,
        value: value.to_string(),
        expected,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_sound_and_bad_settings_are_named() {
        Config::default().check().unwrap();
        let bad = Config {
            limit_fraction: 1.5,
            ..Config::default()
        };
        assert_eq!(bad.check().unwrap_err().field, "limit_fraction");
        let bad = Config {
            pass_speed: 2.0,
            ..Config::default()
        };
        assert_eq!(bad.check().unwrap_err().field, "pass_speed");
        let bad = Config {
            heartbeat_timeout: 0.0004,
            ..Config::default()
        };
        assert_eq!(bad.check().unwrap_err().field, "heartbeat_timeout");
        let json = r#"{"approach_height": 0.05, "tool_ofset": 0.1}"#;
        let e = serde_json::from_str::<Config>(json)
            .unwrap_err()
            .to_string();
        assert!(e.contains("tool_ofset"), "{e}");
    }
}
