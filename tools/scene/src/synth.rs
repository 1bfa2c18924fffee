//! Random scenes from a seed: which objects (the paper's dining, fruit and desk scenes, or a
//! mix), their instances, a table, and poses without overlaps.

use crate::Class;
use crate::instance::{Instance, Style};
use crate::render::{Finish, Placed, Scene, Table};
use dallebot_types::{Camera, Pose2};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The kinds of scene of the paper (Section IV) and a mixed one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Dining,
    Fruit,
    Desk,
    Mixed,
}

impl std::str::FromStr for Kind {
    type Err = String;
    fn from_str(s: &str) -> Result<Kind, String> {
        match s {
            "dining" => Ok(Kind::Dining),
            "fruit" => Ok(Kind::Fruit),
            "desk" => Ok(Kind::Desk),
            "mixed" => Ok(Kind::Mixed),
            other => Err(format!(
                "unknown scene kind `{other}`: use dining, fruit, desk or mixed"
            )),
        }
    }
}

/// What to synthesise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Options {
    /// Table side in view, metres, and image side, pixels.
    pub table_m: f64,
    pub px: u32,
    /// `None`: chosen from the seed.
    pub kind: Option<Kind>,
}

impl Default for Options {
    fn default() -> Options {
        Options {
            table_m: 0.54,
            px: 700,
            kind: None,
        }
    }
}

fn classes(kind: Kind, rng: &mut impl Rng) -> Vec<Class> {
    let mut c = match kind {
        Kind::Dining => {
            let mut c = vec![Class::Fork, Class::Knife, Class::Spoon, Class::Plate];
            if rng.random_bool(0.3) {
                c.push(Class::Mug);
            }
            c
        }
        Kind::Fruit => {
            let mut c = Vec::new();
            for _ in 0..rng.random_range(1..=2) {
                c.push(Class::Apple);
            }
            c.push(Class::Orange);
            if rng.random_bool(0.5) {
                c.push(Class::Banana);
            }
            if rng.random_bool(0.5) {
                c.push(Class::Basket);
            }
            c
        }
        Kind::Desk => {
            let mut c = vec![Class::Keyboard, Class::Mouse, Class::Mug];
            if rng.random_bool(0.4) {
                c.push(Class::Tablet);
            }
            c
        }
        Kind::Mixed => {
            let pool = [
                Class::Fork,
                Class::Knife,
                Class::Spoon,
                Class::Bowl,
                Class::Mug,
                Class::Mouse,
                Class::Apple,
                Class::Orange,
                Class::Banana,
            ];
            let n = rng.random_range(2..=4);
            (0..n)
                .map(|_| pool[rng.random_range(0..pool.len())])
                .collect()
        }
    };
    // Stationary objects first: they are drawn underneath.
    c.sort_by_key(|c| c.movable());
    c
}

/// A random table: wood or cloth, in a range of colours, with a lighting gradient and,
/// on some images, the table edge and floor in view.
pub fn random_table(rng: &mut impl Rng) -> Table {
    let woods: [([f32; 3], [f32; 3]); 3] = [
        ([0.60, 0.40, 0.22], [0.47, 0.29, 0.14]),
        ([0.72, 0.55, 0.36], [0.60, 0.43, 0.26]),
        ([0.45, 0.28, 0.16], [0.36, 0.21, 0.11]),
    ];
    let cloths: [([f32; 3], [f32; 3]); 3] = [
        ([0.25, 0.45, 0.30], [0.20, 0.38, 0.25]),
        ([0.30, 0.38, 0.58], [0.25, 0.32, 0.50]),
        ([0.62, 0.22, 0.20], [0.52, 0.18, 0.16]),
    ];
    let (finish, (colour, colour2)) = if rng.random_bool(0.6) {
        (
            Finish::Wood {
                angle: rng.random_range(-0.3..0.3) + if rng.random_bool(0.5) { 1.57 } else { 0.0 },
                spacing: rng.random_range(0.012..0.03),
            },
            woods[rng.random_range(0..woods.len())],
        )
    } else {
        (
            Finish::Cloth {
                period: rng.random_range(0.002..0.004),
            },
            cloths[rng.random_range(0..cloths.len())],
        )
    };
    let mut borders = [0u32; 4];
    if rng.random_bool(0.5) {
        borders[rng.random_range(0..4)] = rng.random_range(15..45);
    }
    Table {
        finish,
        colour,
        colour2,
        texture: rng.random(),
        light_angle: rng.random_range(0.0..std::f64::consts::TAU),
        light_gradient: rng.random_range(0.03..0.15),
        borders,
    }
}

/// Whether two placed objects' footprints, as oriented rectangles grown by `margin`, overlap.
pub fn overlaps(a: &Placed, b: &Placed, margin: f64) -> bool {
    let rect = |p: &Placed| {
        let (hl, hw) = p.instance.half_extents();
        (p.pose, hl + margin / 2.0, hw + margin / 2.0)
    };
    let (pa, la, wa) = rect(a);
    let (pb, lb, wb) = rect(b);
    // Separating axis test over the four edge normals.
    let axes = [
        pa.theta,
        pa.theta + std::f64::consts::FRAC_PI_2,
        pb.theta,
        pb.theta + std::f64::consts::FRAC_PI_2,
    ];
    let (dx, dy) = (pb.x - pa.x, pb.y - pa.y);
    for ax in axes {
        let (s, c) = ax.sin_cos();
        let radius = |p: Pose2, l: f64, w: f64| {
            let (ps, pc) = p.theta.sin_cos();
            l * (pc * c + ps * s).abs() + w * (-ps * c + pc * s).abs()
        };
        let dist = (dx * c + dy * s).abs();
        if dist > radius(pa, la, wa) + radius(pb, lb, wb) {
            return false;
        }
    }
    true
}

/// The table region (metres, table frame) where an object's centre may go, leaving
/// `inset` to the visible table edges.
pub fn free_area(camera: &Camera, table: &Table, inset: f64) -> (f64, f64, f64, f64) {
    let m = camera.metres_per_pixel();
    let half = camera.intrinsics.width as f64 * m / 2.0;
    let [l, t, r, b] = table.borders.map(|p| p as f64 * m);
    (
        -half + l + inset,
        half - r - inset,
        -half + b + inset,
        half - t - inset,
    )
}

/// Places `instances` at random poses without overlaps (a clearance of `margin` metres).
/// Returns `None` when they do not fit after many tries.
pub fn place(
    instances: &[Instance],
    camera: &Camera,
    table: &Table,
    margin: f64,
    rng: &mut impl Rng,
) -> Option<Vec<Placed>> {
    let mut placed: Vec<Placed> = Vec::new();
    for inst in instances {
        let (hl, hw) = inst.half_extents();
        let mut ok = false;
        for _ in 0..400 {
            let theta = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            // Keep the whole footprint on the table.
            let (s, c) = theta.sin_cos();
            let ex = hl * c.abs() + hw * s.abs();
            let ey = hl * s.abs() + hw * c.abs();
            let (x0, x1, y0, y1) = free_area(camera, table, 0.01);
            if x1 - x0 < 2.0 * ex || y1 - y0 < 2.0 * ey {
                continue;
            }
            let pose = Pose2 {
                x: rng.random_range(x0 + ex..x1 - ex),
                y: rng.random_range(y0 + ey..y1 - ey),
                theta,
            };
            let cand = Placed {
                instance: inst.clone(),
                pose,
            };
            if placed.iter().all(|p| !overlaps(p, &cand, margin)) {
                placed.push(cand);
                ok = true;
                break;
            }
        }
        if !ok {
            return None;
        }
    }
    Some(placed)
}

/// A random initial (disorganised) scene from `seed`.
pub fn random_scene(seed: u64, options: &Options) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let camera = Camera::top_down(
        options.table_m,
        options.px,
        dallebot_types::camera::DEFAULT_HEIGHT,
    );
    loop {
        let kind = options.kind.unwrap_or_else(|| {
            [Kind::Dining, Kind::Fruit, Kind::Desk, Kind::Mixed][rng.random_range(0..4)]
        });
        let table = random_table(&mut rng);
        let instances: Vec<Instance> = classes(kind, &mut rng)
            .into_iter()
            .map(|c| Instance::random(c, Style::Real, &mut rng))
            .collect();
        if let Some(objects) = place(&instances, &camera, &table, 0.012, &mut rng) {
            return Scene {
                camera,
                table,
                objects,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_deterministic_and_have_no_overlaps() {
        for seed in 0..40 {
            let a = random_scene(seed, &Options::default());
            assert_eq!(a, random_scene(seed, &Options::default()));
            assert!(!a.objects.is_empty());
            for i in 0..a.objects.len() {
                for j in 0..i {
                    assert!(!overlaps(&a.objects[i], &a.objects[j], 0.0), "seed {seed}");
                }
            }
        }
    }

    #[test]
    fn overlap_test_agrees_with_geometry() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let k = Instance::random(Class::Keyboard, Style::Real, &mut rng);
        let (hl, hw) = k.half_extents();
        let at = |x, y, theta| Placed {
            instance: k.clone(),
            pose: Pose2 { x, y, theta },
        };
        assert!(overlaps(
            &at(0.0, 0.0, 0.0),
            &at(2.0 * hl - 0.001, 0.0, 0.0),
            0.0
        ));
        assert!(!overlaps(
            &at(0.0, 0.0, 0.0),
            &at(2.0 * hl + 0.001, 0.0, 0.0),
            0.0
        ));
        assert!(overlaps(
            &at(0.0, 0.0, 0.0),
            &at(2.0 * hl + 0.001, 0.0, 0.0),
            0.01
        ));
        // Rotated a quarter turn beside it: the gap is hl + hw.
        assert!(!overlaps(
            &at(0.0, 0.0, 0.0),
            &at(hl + hw + 0.001, 0.0, std::f64::consts::FRAC_PI_2),
            0.0
        ));
        assert!(overlaps(
            &at(0.0, 0.0, 0.0),
            &at(hl + hw - 0.002, 0.0, std::f64::consts::FRAC_PI_2),
            0.0
        ));
    }
}
