//! From image pixels to the robot's base frame [III-E]: the table plane fitted robustly to
//! the depth image, each pixel's ray met with that plane, and the camera-to-base transform
//! (hand-eye calibration) applied. Yaw is measured counter-clockwise seen from above
//! (about the base's z, which points up).

use dallebot_types::{Intrinsics, WorldPose};
use image::{ImageBuffer, Luma};
use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// A depth image in millimetres along the optical axis (0 = no reading).
pub type Depth = ImageBuffer<Luma<u16>, Vec<u16>>;

/// A plane in the camera frame: `normal · p = offset`, with the normal towards the camera.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset: f64,
}

impl Plane {
    /// Signed distance of a point from the plane (positive on the camera's side).
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ProjectError {
    #[error(
        "the depth image has {valid} valid pixels; at least {needed} are needed to find the table plane"
    )]
    TooFewDepthPixels { valid: usize, needed: usize },
    #[error(
        "no plane fits the depth image: is the table in view, and is the depth in millimetres?"
    )]
    NoPlane,
    #[error("pixel ({u:.1}, {v:.1}) looks away from the table plane")]
    RayMissesTable { u: f64, v: f64 },
}

fn unproject(k: &Intrinsics, u: f64, v: f64, z: f64) -> Point3<f64> {
    Point3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z)
}

fn plane_through(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> Option<Plane> {
    let n = (b - a).cross(&(c - a));
    let len = n.norm();
    if len < 1e-9 {
        return None;
    }
    let mut n = n / len;
    // Towards the camera (the origin): the camera side has normal · p < offset.
    if n.dot(&a.coords) > 0.0 {
        n = -n;
    }
    Some(Plane {
        normal: n,
        offset: n.dot(&a.coords),
    })
}

/// Least-squares plane through points (the smallest principal direction of their scatter).
fn refine(points: &[Point3<f64>]) -> Option<Plane> {
    let n = points.len() as f64;
    let c = points.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p.coords - c;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let mut normal: Vector3<f64> = eig.eigenvectors.column(k).into();
    if normal.dot(&c) > 0.0 {
        normal = -normal;
    }
    Some(Plane {
        normal,
        offset: normal.dot(&c),
    })
}

/// Fits the dominant plane of the depth image (the table), ignoring objects on it and the
/// floor beyond its edge: RANSAC on a grid of samples (seeded, so deterministic), then a
/// least-squares refit on the inliers within `tolerance` metres.
pub fn fit_table_plane(
    depth: &Depth,
    k: &Intrinsics,
    tolerance: f64,
) -> Result<Plane, ProjectError> {
    let (w, h) = depth.dimensions();
    let stride = (w.max(h) / 120).max(1) as usize;
    let points: Vec<Point3<f64>> = (0..h)
        .step_by(stride)
        .flat_map(|v| (0..w).step_by(stride).map(move |u| (u, v)))
        .filter_map(|(u, v)| {
            let z = depth.get_pixel(u, v).0[0];
            (z > 0).then(|| unproject(k, u as f64 + 0.5, v as f64 + 0.5, z as f64 / 1000.0))
        })
        .collect();
    let needed = 30;
    if points.len() < needed {
        return Err(ProjectError::TooFewDepthPixels {
            valid: points.len(),
            needed,
        });
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x7AB1E);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..300 {
        let pick = |rng: &mut rand_chacha::ChaCha8Rng| points[rng.random_range(0..points.len())];
        let (a, b, c) = (pick(&mut rng), pick(&mut rng), pick(&mut rng));
        let Some(plane) = plane_through(&a, &b, &c) else {
            continue;
        };
        let inliers = points
            .iter()
            .filter(|p| plane.distance(p).abs() < tolerance)
            .count();
        if best.is_none_or(|(n, _)| inliers > n) {
            best = Some((inliers, plane));
        }
    }
    let (_, plane) = best.ok_or(ProjectError::NoPlane)?;
    let inliers: Vec<Point3<f64>> = points
        .iter()
        .filter(|p| plane.distance(p).abs() < tolerance)
        .copied()
        .collect();
    if inliers.len() < needed {
        return Err(ProjectError::NoPlane);
    }
    refine(&inliers).ok_or(ProjectError::NoPlane)
}

/// Pixels to the robot base frame through the table plane.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Projector {
    pub intrinsics: Intrinsics,
    /// The table plane in the camera frame.
    pub plane: Plane,
    pub camera_to_base: Isometry3<f64>,
    /// Whether the geometry was assumed (no depth or intrinsics given) rather than measured.
    pub assumed: bool,
}

/// Where the default camera's table lies in front of the robot: the table frame's origin in
/// the base frame (metres) and the rotation about z from table to base axes. The robot
/// stands at the image's bottom edge facing up the image: image up is the base's +x.
pub const DEFAULT_TABLE_IN_BASE: (f64, f64, f64) = (0.45, 0.0, 0.0);

/// The default hand-eye transform for a camera whose frame relates to the table as
/// `camera_to_table` says.
pub fn default_camera_to_base(camera_to_table: &Isometry3<f64>) -> Isometry3<f64> {
    let (x, y, z) = DEFAULT_TABLE_IN_BASE;
    let table_to_base = Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_2),
    );
    table_to_base * camera_to_table
}

impl Projector {
    /// The point of the table plane (camera frame) seen at pixel (u, v), raised by `height`
    /// metres along the plane's normal.
    pub fn camera_point(&self, u: f64, v: f64, height: f64) -> Result<Point3<f64>, ProjectError> {
        let k = &self.intrinsics;
        let d = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
        let nd = self.plane.normal.dot(&d);
        if nd.abs() < 1e-9 {
            return Err(ProjectError::RayMissesTable { u, v });
        }
        let s = (self.plane.offset + height) / nd;
        if s <= 0.0 {
            return Err(ProjectError::RayMissesTable { u, v });
        }
        Ok(Point3::from(d * s))
    }

    /// Pixel (u, v) on the table plane, in the base frame.
    pub fn to_base(&self, u: f64, v: f64) -> Result<Point3<f64>, ProjectError> {
        Ok(self.camera_to_base * self.camera_point(u, v, 0.0)?)
    }

    /// A pose in the image (pixel position, angle counter-clockwise as displayed) as a pose
    /// on the table in the base frame.
    pub fn pose(&self, u: f64, v: f64, angle: f64) -> Result<WorldPose, ProjectError> {
        let p = self.to_base(u, v)?;
        // A short step along the angle's direction in the image (y grows downwards).
        let q = self.to_base(u + 10.0 * angle.cos(), v - 10.0 * angle.sin())?;
        Ok(WorldPose {
            x: p.x,
            y: p.y,
            yaw: (q.y - p.y).atan2(q.x - p.x),
        })
    }

    /// The height (metres) above the table plane of what depth reads at (u, v), if anything.
    pub fn height_at(&self, depth: &Depth, u: u32, v: u32) -> Option<f64> {
        let z = depth.get_pixel(u, v).0[0];
        (z > 0).then(|| {
            let p = unproject(
                &self.intrinsics,
                u as f64 + 0.5,
                v as f64 + 0.5,
                z as f64 / 1000.0,
            );
            self.plane.distance(&p).max(0.0)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dallebot_scene::synth::{self, Options};

    #[test]
    fn project_round_trips_the_renderers_geometry_within_2mm() {
        let mut worst: f64 = 0.0;
        for seed in [3u64, 4, 5, 6] {
            let scene = synth::random_scene(seed, &Options::default());
            let view = dallebot_scene::render(&scene);
            let cam = scene.camera;
            let plane = fit_table_plane(&view.depth, &cam.intrinsics, 0.003).unwrap();
            let proj = Projector {
                intrinsics: cam.intrinsics,
                plane,
                camera_to_base: default_camera_to_base(&cam.camera_to_table),
                assumed: false,
            };
            let table_to_base =
                default_camera_to_base(&cam.camera_to_table) * cam.camera_to_table.inverse();
            for t in &view.truth {
                // The renderer put the object frame's origin at this table point and pixel.
                let truth = table_to_base * Point3::new(t.pose.x, t.pose.y, 0.0);
                let got = proj.to_base(t.pixel.u, t.pixel.v).unwrap();
                worst = worst.max((got - truth).norm());
                let pose = proj.pose(t.pixel.u, t.pixel.v, t.pixel.theta).unwrap();
                let yaw_truth = t.pose.theta - std::f64::consts::FRAC_PI_2;
                let dy = (pose.yaw - yaw_truth).sin().abs();
                assert!(dy < 1e-3, "yaw {} vs {}", pose.yaw, yaw_truth);
            }
        }
        assert!(worst < 0.002, "worst error {worst} m");
    }

    #[test]
    fn the_plane_ignores_objects_and_floor() {
        let scene = synth::random_scene(12, &Options::default());
        let view = dallebot_scene::render(&scene);
        let plane = fit_table_plane(&view.depth, &scene.camera.intrinsics, 0.003).unwrap();
        // Camera 0.75 m above a level table: normal (0, 0, -1) in the camera frame.
        assert!(
            (plane.normal - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-3,
            "{:?}",
            plane.normal
        );
        assert!((plane.offset + 0.75).abs() < 0.002, "{}", plane.offset);
    }

    #[test]
    fn an_empty_depth_image_is_a_clear_error() {
        let d = Depth::new(50, 50);
        let k = dallebot_types::Camera::paper_default().intrinsics;
        assert!(matches!(
            fit_table_plane(&d, &k, 0.003),
            Err(ProjectError::TooFewDepthPixels { .. })
        ));
    }
}
