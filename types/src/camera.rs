//! The pinhole camera above the table and the frames it relates.
//!
//! Frames: the **table** frame has its origin on the table plane below the optical centre,
//! x to the right of the image, y to the top of the image, z up; angles are counter-clockwise
//! as the image is displayed. The **camera** frame is OpenCV's (x right, y down, z along the
//! optical axis). Pixel (u, v) has its centre at (u + 0.5, v + 0.5).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// A camera: intrinsics and its pose in the table frame (camera-to-table).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub camera_to_table: Isometry3<f64>,
}

/// Camera height of the default camera, metres.
pub const DEFAULT_HEIGHT: f64 = 0.75;

impl Camera {
    /// A camera looking straight down from `height` so that `table_m` of table spans
    /// `px` pixels at the table plane (the paper's 54 cm at 700 px by default).
    pub fn top_down(table_m: f64, px: u32, height: f64) -> Camera {
        let f = px as f64 * height / table_m;
        Camera {
            intrinsics: Intrinsics {
                width: px,
                height: px,
                fx: f,
                fy: f,
                cx: px as f64 / 2.0,
                cy: px as f64 / 2.0,
            },
            camera_to_table: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, height),
                // Camera x = table x, camera y = -table y, camera z = -table z.
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            ),
        }
    }

    /// The default: 54 x 54 cm at 700 x 700 px, 0.75 m above the table.
    pub fn paper_default() -> Camera {
        Camera::top_down(0.54, 700, DEFAULT_HEIGHT)
    }

    /// Metres of table per pixel at the table plane (for a top-down camera).
    pub fn metres_per_pixel(&self) -> f64 {
        let z = self.camera_to_table.translation.z;
        z / self.intrinsics.fx
    }

    /// The pixel (continuous, centre convention) where a point of the table frame appears.
    pub fn project(&self, p: Point3<f64>) -> Option<(f64, f64)> {
        let c = self.camera_to_table.inverse_transform_point(&p);
        if c.z <= 1e-9 {
            return None;
        }
        let k = &self.intrinsics;
        Some((k.cx + k.fx * c.x / c.z, k.cy + k.fy * c.y / c.z))
    }

    /// The ray through pixel `(u, v)` (continuous), in the table frame.
    pub fn ray(&self, u: f64, v: f64) -> (Point3<f64>, Vector3<f64>) {
        let k = &self.intrinsics;
        let d = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
        let origin = Point3::from(self.camera_to_table.translation.vector);
        (origin, self.camera_to_table.rotation * d)
    }

    /// The point of the camera frame at pixel `(u, v)` and depth `z` (along the optical axis).
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        let k = &self.intrinsics;
        Point3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z)
    }

    /// Where the ray through `(u, v)` meets the plane z = `height` of the table frame.
    pub fn on_plane(&self, u: f64, v: f64, height: f64) -> Option<Point3<f64>> {
        let (o, d) = self.ray(u, v);
        if d.z.abs() < 1e-12 {
            return None;
        }
        let s = (height - o.z) / d.z;
        (s > 0.0).then(|| o + d * s)
    }

    /// Depth along the optical axis of a table-frame point.
    pub fn depth_of(&self, p: Point3<f64>) -> f64 {
        self.camera_to_table.inverse_transform_point(&p).z
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_camera_maps_the_table_onto_the_image() {
        let cam = Camera::paper_default();
        let (u, v) = cam.project(Point3::new(0.0, 0.0, 0.0)).unwrap();
        assert!((u - 350.0).abs() < 1e-9 && (v - 350.0).abs() < 1e-9);
        // A table corner (left, top) lands on the image corner.
        let (u, v) = cam.project(Point3::new(-0.27, 0.27, 0.0)).unwrap();
        assert!(u.abs() < 1e-9 && v.abs() < 1e-9, "{u} {v}");
        assert!((cam.metres_per_pixel() - 0.54 / 700.0).abs() < 1e-12);
    }

    #[test]
    fn pixels_round_trip_through_the_table_plane() {
        let cam = Camera::paper_default();
        for (u, v) in [(10.5, 600.25), (350.0, 350.0), (699.0, 0.5)] {
            let p = cam.on_plane(u, v, 0.0).unwrap();
            assert!(p.z.abs() < 1e-12);
            let (u2, v2) = cam.project(p).unwrap();
            assert!((u - u2).abs() < 1e-9 && (v - v2).abs() < 1e-9);
            let q = cam.on_plane(u, v, 0.05).unwrap();
            assert!((cam.depth_of(q) - (DEFAULT_HEIGHT - 0.05)).abs() < 1e-12);
        }
    }
}
