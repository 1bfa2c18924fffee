//! The Panda's Cartesian limits (libfranka documentation) and the checks the robot applies to
//! every commanded sample, which the simulator and the realtime loop's guard share.

use crate::otg::Limits;
use serde::{Deserialize, Serialize};

/// The control period, seconds: the robot's, and the step of every finite difference here.
pub const CYCLE: f64 = 0.001;

/// Velocity, acceleration and jerk bounds of one kind of motion.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    pub velocity: f64,
    pub acceleration: f64,
    pub jerk: f64,
}

/// Cartesian limits of the end effector: translation (m/s, m/s², m/s³, on the norm of the
/// vector) and rotation (rad/s, rad/s², rad/s³).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CartesianLimits {
    pub translation: Bounds,
    pub rotation: Bounds,
}

/// The Panda's limits as libfranka documents them.
pub const PANDA: CartesianLimits = CartesianLimits {
    translation: Bounds {
        velocity: 1.7,
        acceleration: 13.0,
        jerk: 6500.0,
    },
    rotation: Bounds {
        velocity: 2.5,
        acceleration: 25.0,
        jerk: 12500.0,
    },
};

impl CartesianLimits {
    /// These limits scaled by `fraction` (0, 1].
    pub fn scaled(&self, fraction: f64) -> CartesianLimits {
        let s = |b: Bounds| Bounds {
            velocity: b.velocity * fraction,
            acceleration: b.acceleration * fraction,
            jerk: b.jerk * fraction,
        };
        CartesianLimits {
            translation: s(self.translation),
            rotation: s(self.rotation),
        }
    }

    /// Per-axis limits for the generator (x, y, z, yaw) that keep the norm of the
    /// translation within these limits: each axis gets the bound divided by sqrt(3).
    pub fn per_axis(&self) -> Limits {
        let t = self.translation;
        let r = self.rotation;
        let k = 3f64.sqrt();
        Limits {
            max_velocity: [t.velocity / k, t.velocity / k, t.velocity / k, r.velocity],
            max_acceleration: [
                t.acceleration / k,
                t.acceleration / k,
                t.acceleration / k,
                r.acceleration,
            ],
            max_jerk: [t.jerk / k, t.jerk / k, t.jerk / k, r.jerk],
        }
    }
}

/// Which limit a sample broke.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Quantity {
    Velocity,
    Acceleration,
    Jerk,
}

/// A commanded sample beyond a limit, as the robot's reflexes would see it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, thiserror::Error)]
#[error("commanded {kind} {quantity:?} {value:.4} exceeds the limit {limit:.4}")]
pub struct Violation {
    pub kind: Motion,
    pub quantity: Quantity,
    pub value: f64,
    pub limit: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Motion {
    Translation,
    Rotation,
}

impl std::fmt::Display for Motion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Motion::Translation => "translation",
            Motion::Rotation => "rotation",
        })
    }
}

/// The finite-difference derivatives of the commanded poses, from the last four samples and
/// the periods between them. Holds no heap memory: the realtime loop keeps one.
#[derive(Clone, Copy, Debug, Default)]
pub struct Differentiator {
    /// Last poses (x, y, z, yaw), newest first, and how many are valid.
    poses: [[f64; 4]; 4],
    periods: [f64; 3],
    valid: usize,
}

/// Velocity, acceleration and jerk of the last sample (per axis).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Derivatives {
    pub velocity: [f64; 4],
    pub acceleration: [f64; 4],
    pub jerk: [f64; 4],
}

impl Differentiator {
    /// Starts over from a pose at rest (the robot's current pose before a motion).
    pub fn reset(&mut self, pose: [f64; 4]) {
        // At rest: the history is the same pose repeated.
        self.poses = [pose; 4];
        self.periods = [CYCLE; 3];
        self.valid = 4;
    }

    /// Adds a commanded pose `period` seconds after the previous one; returns the derivatives.
    pub fn push(&mut self, pose: [f64; 4], period: f64) -> Derivatives {
        self.poses.copy_within(0..3, 1);
        self.poses[0] = pose;
        self.periods.copy_within(0..2, 1);
        self.periods[0] = period;
        self.valid = (self.valid + 1).min(4);
        let p = &self.poses;
        let h = &self.periods;
        let mut d = Derivatives::default();
        if self.valid < 4 {
            return d;
        }
        // Newton's divided differences: exact for a cubic on a non-uniform grid (a lost
        // packet doubles a period). Times are relative to the newest sample.
        let (t1, t2) = (h[0], h[0] + h[1]);
        let t3 = t2 + h[2];
        for (i, ((v, a), j)) in d
            .velocity
            .iter_mut()
            .zip(&mut d.acceleration)
            .zip(&mut d.jerk)
            .enumerate()
        {
            let v0 = (p[0][i] - p[1][i]) / h[0];
            let v1 = (p[1][i] - p[2][i]) / h[1];
            let v2 = (p[2][i] - p[3][i]) / h[2];
            let d20 = (v0 - v1) / t2;
            let d21 = (v1 - v2) / (t3 - t1);
            *v = v0;
            *a = 2.0 * d20;
            *j = 6.0 * (d20 - d21) / t3;
        }
        d
    }
}

/// Checks derivatives against limits (with a relative tolerance for rounding).
pub fn check(d: &Derivatives, limits: &CartesianLimits) -> Result<(), Violation> {
    let norm = |v: &[f64; 4]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let tol = 1.0 + 1e-6;
    let checks = [
        (
            Motion::Translation,
            Quantity::Velocity,
            norm(&d.velocity),
            limits.translation.velocity,
        ),
        (
            Motion::Translation,
            Quantity::Acceleration,
            norm(&d.acceleration),
            limits.translation.acceleration,
        ),
        (
            Motion::Translation,
            Quantity::Jerk,
            norm(&d.jerk),
            limits.translation.jerk,
        ),
        (
            Motion::Rotation,
            Quantity::Velocity,
            d.velocity[3].abs(),
            limits.rotation.velocity,
        ),
        (
            Motion::Rotation,
            Quantity::Acceleration,
            d.acceleration[3].abs(),
            limits.rotation.acceleration,
        ),
        (
            Motion::Rotation,
            Quantity::Jerk,
            d.jerk[3].abs(),
            limits.rotation.jerk,
        ),
    ];
    for (kind, quantity, value, limit) in checks {
        // A NaN is beyond every limit.
        if value.is_nan() || value > limit * tol {
            return Err(Violation {
                kind,
                quantity,
                value,
                limit,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differences_recover_a_cubic() {
        // x(t) = t^3: v = 3t^2, a = 6t, j = 6.
        let mut d = Differentiator::default();
        d.reset([0.0; 4]);
        let mut t = 0.0;
        let mut last = Derivatives::default();
        for _ in 0..10 {
            t += 0.001;
            last = d.push([t * t * t, 0.0, 0.0, 0.0], 0.001);
        }
        assert!((last.jerk[0] - 6.0).abs() < 1e-3, "{}", last.jerk[0]);
        // A doubled period (a lost packet) still gives the jerk of a cubic.
        t += 0.002;
        last = d.push([t * t * t, 0.0, 0.0, 0.0], 0.002);
        assert!((last.jerk[0] - 6.0).abs() < 0.1, "{}", last.jerk[0]);
    }

    #[test]
    fn a_jump_is_a_violation() {
        let mut d = Differentiator::default();
        d.reset([0.4, 0.0, 0.3, 0.0]);
        let sample = d.push([0.41, 0.0, 0.3, 0.0], 0.001);
        let v = check(&sample, &PANDA).unwrap_err();
        assert_eq!(v.kind, Motion::Translation);
        // 10 mm in 1 ms is 10 m/s; every derivative is over, velocity is reported first.
        assert_eq!(v.quantity, Quantity::Velocity);
        assert!(check(&Derivatives::default(), &PANDA).is_ok());
        let nan = Derivatives {
            velocity: [f64::NAN; 4],
            ..Default::default()
        };
        assert!(check(&nan, &PANDA).is_err());
    }

    #[test]
    fn per_axis_limits_bound_the_norm() {
        let l = PANDA.scaled(0.5).per_axis();
        let v = (3.0 * l.max_velocity[0] * l.max_velocity[0]).sqrt();
        assert!((v - 0.85).abs() < 1e-12);
        assert_eq!(l.max_jerk[3], 6250.0);
    }
}
