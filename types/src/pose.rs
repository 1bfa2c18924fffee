//! Poses: on the table plane (table frame), in the image, and in the robot's base frame;
//! and the one way angles are wrapped.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// `angle` wrapped into (-pi, pi].
///
/// The remainder `%` is exact in floating point, so an angle already in range comes back
/// bit for bit and a wrapped one is off by at most one rounding of the single correction.
pub fn wrap_angle(angle: f64) -> f64 {
    let mut a = angle % (2.0 * PI);
    if a <= -PI {
        a += 2.0 * PI;
    }
    if a > PI {
        a -= 2.0 * PI;
    }
    a
}

/// A pose on the table plane: metres and radians in the table frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl Pose2 {
    /// A point of the object's frame in the table frame.
    pub fn apply(&self, lx: f64, ly: f64) -> (f64, f64) {
        let (s, c) = self.theta.sin_cos();
        (self.x + c * lx - s * ly, self.y + s * lx + c * ly)
    }

    /// A point of the table frame in the object's frame.
    pub fn inverse_apply(&self, x: f64, y: f64) -> (f64, f64) {
        self.inverse_apply_turned(self.theta.sin_cos(), x, y)
    }

    /// [`Pose2::inverse_apply`] with the angle's sine and cosine given, as `theta.sin_cos()`
    /// (for many points of one pose, they are computed once).
    pub fn inverse_apply_turned(&self, (s, c): (f64, f64), x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.x, y - self.y);
        (c * dx + s * dy, -s * dx + c * dy)
    }
}

/// An object frame's origin in pixels and its angle (counter-clockwise as displayed).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PixelPose {
    pub u: f64,
    pub v: f64,
    pub theta: f64,
}

/// A pose on the table in the robot's base frame: metres and radians.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WorldPose {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// A suction point in the robot's base frame: metres, yaw in radians (counter-clockwise
/// from above).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_wrap_into_the_half_open_turn() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert_eq!(wrap_angle(0.25), 0.25);
        assert_eq!(wrap_angle(-0.25), -0.25);
        for k in -6..=6 {
            let a = 0.3 + k as f64 * 2.0 * PI;
            assert!((wrap_angle(a) - 0.3).abs() < 1e-12, "{k}");
            let w = wrap_angle(a * 1.7);
            assert!(w > -PI && w <= PI);
        }
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-15);
        assert!(wrap_angle(f64::NAN).is_nan());
    }

    #[test]
    fn a_pose_maps_points_both_ways() {
        let p = Pose2 {
            x: 0.1,
            y: -0.2,
            theta: 0.7,
        };
        let (x, y) = p.apply(0.03, 0.04);
        let (lx, ly) = p.inverse_apply(x, y);
        assert!((lx - 0.03).abs() < 1e-15 && (ly - 0.04).abs() < 1e-15);
        let q = Pose2 {
            theta: PI / 2.0,
            ..p
        };
        let (x, y) = q.apply(1.0, 0.0);
        assert!((x - 0.1).abs() < 1e-15 && (y - 0.8).abs() < 1e-15);
    }
}
