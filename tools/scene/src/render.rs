//! The renderer: a table with its finish and lighting, objects as footprints on it, soft
//! shadows, RGB and depth from the pinhole camera, and per-object ground truth.
//!
//! Objects are drawn as their footprint on the table plane (the parallax of their few
//! centimetres of height is neglected), so the geometry of every pixel is exactly the
//! camera's ray through it meeting the table plane.

use crate::instance::{Instance, Rgb};
use crate::noise;
use dallebot_types::{Camera, PixelPose, Pose2, Truth};
use image::{ImageBuffer, Luma, RgbImage};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};

/// The table's surface finish.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Finish {
    /// Wood grain running at `angle`, rings about `spacing` metres apart.
    Wood {
        angle: f64,
        spacing: f64,
    },
    /// A woven cloth with threads `period` metres apart.
    Cloth {
        period: f64,
    },
    Plain,
}

/// The table: its finish, colours, lighting and how much floor shows at each image edge.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Table {
    pub finish: Finish,
    pub colour: Rgb,
    /// The second colour of the grain or weave.
    pub colour2: Rgb,
    pub texture: u64,
    /// Direction (radians) and strength of a linear lighting gradient across the image.
    pub light_angle: f64,
    pub light_gradient: f64,
    /// Pixels of floor in view beyond the table edge: left, top, right, bottom.
    pub borders: [u32; 4],
}

/// An object placed on the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Placed {
    pub instance: Instance,
    pub pose: Pose2,
}

/// Everything needed to render a view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub camera: Camera,
    pub table: Table,
    /// In drawing order: later objects lie on top of earlier ones.
    pub objects: Vec<Placed>,
}

pub type DepthImage = ImageBuffer<Luma<u16>, Vec<u16>>;

/// A rendered view: images, and which object each pixel shows.
pub struct Rendered {
    pub rgb: RgbImage,
    /// Millimetres along the optical axis.
    pub depth: DepthImage,
    /// Per pixel: 0 for table or floor, k + 1 for object k (at the pixel centre).
    pub labels: Vec<u16>,
    pub truth: Vec<Truth>,
}

impl Rendered {
    /// Object `k`'s visible mask (255 inside).
    pub fn mask(&self, k: usize) -> image::GrayImage {
        let (w, h) = self.rgb.dimensions();
        image::GrayImage::from_fn(w, h, |u, v| {
            Luma([if self.labels[(v * w + u) as usize] as usize == k + 1 {
                255
            } else {
                0
            }])
        })
    }
}

/// Height of the floor below the table plane, metres (what shows beyond the table edge).
const FLOOR: f64 = -0.72;

/// Subsamples per pixel side for the colour (anti-aliased edges, like a real lens).
const SUB: u32 = 2;

/// What every sample of a rendering needs, computed once: the scene, each object's pixel
/// box and the sine and cosine of its angle, and the wood grain's direction.
struct View<'a> {
    scene: &'a Scene,
    boxes: Vec<(i64, i64, i64, i64)>,
    turns: Vec<(f64, f64)>,
    grain: (f64, f64),
}

impl View<'_> {
    fn of(scene: &Scene) -> View<'_> {
        View {
            scene,
            boxes: boxes(scene),
            turns: scene
                .objects
                .iter()
                .map(|o| o.pose.theta.sin_cos())
                .collect(),
            grain: grain(&scene.table),
        }
    }

    /// Table-frame point (x, y) in object `k`'s frame.
    fn to_object(&self, k: usize, x: f64, y: f64) -> (f64, f64) {
        self.scene.objects[k]
            .pose
            .inverse_apply_turned(self.turns[k], x, y)
    }
}

/// `t`'s grain direction.
fn grain(t: &Table) -> (f64, f64) {
    match t.finish {
        Finish::Wood { angle, .. } => angle.sin_cos(),
        _ => (0.0, 1.0),
    }
}

/// The table's and the floor's noise along one row of samples (see [`noise::Fractal`]).
#[derive(Default)]
struct RowNoise {
    table: noise::Fractal,
    warp: noise::Fractal,
    floor: noise::Fractal,
}

fn table_colour(t: &Table, (s, c): (f64, f64), noise: &mut RowNoise, x: f64, y: f64) -> Rgb {
    let n = noise.table.at(t.texture, x * 40.0, y * 40.0);
    let k = match t.finish {
        Finish::Wood { spacing, .. } => {
            let across = -s * x + c * y;
            let along = c * x + s * y;
            // Rings, bent by low-frequency noise, and fine streaks along the grain.
            let warp = noise.warp.at(t.texture ^ 1, along * 6.0, across * 30.0) * 3.0;
            let ring =
                (0.5 + 0.5 * (std::f64::consts::TAU * (across / spacing + warp)).sin()).powi(3);
            let streak = noise::value(t.texture ^ 2, along * 8.0, across * 900.0);
            (0.7 * ring + 0.3 * streak).clamp(0.0, 1.0)
        }
        Finish::Cloth { period } => {
            let a = (std::f64::consts::TAU * x / period).sin();
            let b = (std::f64::consts::TAU * y / period).sin();
            (0.5 + 0.25 * a * b + 0.25 * (n - 0.5) * 2.0).clamp(0.0, 1.0)
        }
        Finish::Plain => 0.5 + 0.1 * (n - 0.5),
    } as f32;
    let shade = 0.94 + 0.12 * n as f32;
    [
        (t.colour[0] + (t.colour2[0] - t.colour[0]) * k) * shade,
        (t.colour[1] + (t.colour2[1] - t.colour[1]) * k) * shade,
        (t.colour[2] + (t.colour2[2] - t.colour[2]) * k) * shade,
    ]
}

fn floor_colour(seed: u64, noise: &mut RowNoise, x: f64, y: f64) -> Rgb {
    let n = noise.floor.at(seed ^ 7, x * 25.0, y * 25.0) as f32;
    [0.16 + 0.06 * n, 0.15 + 0.05 * n, 0.14 + 0.05 * n]
}

/// Pixel bounding boxes of each object (u0, v0, u1, v1), inclusive-exclusive.
fn boxes(scene: &Scene) -> Vec<(i64, i64, i64, i64)> {
    let (w, h) = (
        scene.camera.intrinsics.width as i64,
        scene.camera.intrinsics.height as i64,
    );
    scene
        .objects
        .iter()
        .map(|o| {
            let (hl, hw) = o.instance.half_extents();
            let (hl, hw) = (hl + 0.003, hw + 0.003);
            let mut b = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
            for (a, c) in [(-hl, -hw), (hl, -hw), (-hl, hw), (hl, hw)] {
                let (x, y) = o.pose.apply(a, c);
                if let Some((u, v)) = scene.camera.project(Point3::new(x, y, 0.0)) {
                    b.0 = b.0.min(u.floor() as i64 - 1);
                    b.1 = b.1.min(v.floor() as i64 - 1);
                    b.2 = b.2.max(u.ceil() as i64 + 1);
                    b.3 = b.3.max(v.ceil() as i64 + 1);
                }
            }
            (b.0.max(0), b.1.max(0), b.2.min(w), b.3.min(h))
        })
        .collect()
}

/// Which object (topmost) is at table point (x, y), and what it shows there.
fn hit(view: &View, u: f64, v: f64, x: f64, y: f64) -> Option<(usize, crate::instance::Surface)> {
    for k in (0..view.scene.objects.len()).rev() {
        let b = view.boxes[k];
        if u < b.0 as f64 || v < b.1 as f64 || u >= b.2 as f64 || v >= b.3 as f64 {
            continue;
        }
        let (lx, ly) = view.to_object(k, x, y);
        if let Some(s) = view.scene.objects[k].instance.surface(lx, ly) {
            return Some((k, s));
        }
    }
    None
}

/// A soft shadow map in [0, 1]: each object's footprint, shifted away from the light and
/// blurred in proportion to its height.
fn shadows(scene: &Scene, labels_full: &[Vec<bool>], w: u32, h: u32) -> Vec<f32> {
    let px_per_m = 1.0 / scene.camera.metres_per_pixel();
    let shadow_of = |k: usize| {
        let height = scene.objects[k].instance.height();
        let shift = (height * px_per_m * 0.08).round() as i64 + 1;
        let radius = (height * px_per_m * 0.06).round() as usize + 2;
        let mut m: Vec<f32> = vec![0.0; (w * h) as usize];
        for v in 0..h as i64 {
            for u in 0..w as i64 {
                let (su, sv) = (u - shift, v - shift);
                if su >= 0 && sv >= 0 && labels_full[k][(sv * w as i64 + su) as usize] {
                    m[(v * w as i64 + u) as usize] = 1.0;
                }
            }
        }
        box_blur(&box_blur(&m, w, h, radius), w, h, radius)
    };
    // The objects' shadows over the cores; the darkest of them, in any order.
    let maps = crate::par::map(scene.objects.len() as u32, |k| shadow_of(k as usize));
    let mut out = vec![0f32; (w * h) as usize];
    for m in maps {
        for (a, b) in out.iter_mut().zip(m) {
            *a = a.max(b);
        }
    }
    out
}

/// A separable box blur of radius `r`.
fn box_blur(img: &[f32], w: u32, h: u32, r: usize) -> Vec<f32> {
    let (w, h) = (w as usize, h as usize);
    let mut tmp = vec![0f32; w * h];
    let norm = 1.0 / (2 * r + 1) as f32;
    for v in 0..h {
        let row = &img[v * w..(v + 1) * w];
        let mut acc: f32 = row[..=r.min(w - 1)].iter().sum();
        for u in 0..w {
            tmp[v * w + u] = acc * norm;
            if u + r + 1 < w {
                acc += row[u + r + 1];
            }
            if u >= r {
                acc -= row[u - r];
            }
        }
    }
    let mut out = vec![0f32; w * h];
    for u in 0..w {
        let mut acc = 0.0f32;
        for v in 0..=r.min(h - 1) {
            acc += tmp[v * w + u];
        }
        for v in 0..h {
            out[v * w + u] = acc * norm;
            if v + r + 1 < h {
                acc += tmp[(v + r + 1) * w + u];
            }
            if v >= r {
                acc -= tmp[(v - r) * w + u];
            }
        }
    }
    out
}

/// Whether table-frame point (x, y) lies on the table (not beyond its visible edge).
fn on_table(scene: &Scene, u: f64, v: f64) -> bool {
    let k = &scene.camera.intrinsics;
    let [l, t, r, b] = scene.table.borders;
    u >= l as f64
        && v >= t as f64
        && u < k.width as f64 - r as f64
        && v < k.height as f64 - b as f64
}

/// One row of a rendering, before shadows and shading.
struct Row {
    labels: Vec<u16>,
    /// Per object.
    footprint: Vec<Vec<bool>>,
    colour: Vec<[f32; 3]>,
    object_weight: Vec<f32>,
    depth: Vec<u16>,
}

impl Row {
    fn new(w: usize, objects: usize) -> Row {
        Row {
            labels: vec![0; w],
            footprint: vec![vec![false; w]; objects],
            colour: vec![[0.0; 3]; w],
            object_weight: vec![0.0; w],
            depth: vec![0; w],
        }
    }
}

/// Renders `scene`.
pub fn render(scene: &Scene) -> Rendered {
    let cam = &scene.camera;
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let view = View::of(scene);
    let n = scene.objects.len();
    let (s, c) = scene.table.light_angle.sin_cos();
    let centre_light = |x: f64, y: f64| -> f32 {
        (1.0 + scene.table.light_gradient * (c * x + s * y) / 0.27) as f32
    };
    // Rows are independent: they are drawn on every core and put together in order.
    let rows = crate::par::map(h, |v| {
        let mut row = Row::new(w as usize, n);
        let mut noise = RowNoise::default();
        for u in 0..w {
            let (uc, vc) = (u as f64 + 0.5, v as f64 + 0.5);
            let p = cam
                .on_plane(uc, vc, 0.0)
                .expect("a top-down camera sees the table plane");
            // The topmost object here is the last whose footprint has the pixel's centre
            // (what `hit` finds, without drawing the point again).
            let mut top = None;
            for k in 0..n {
                let b = view.boxes[k];
                if (u as i64) >= b.0 && (u as i64) < b.2 && (v as i64) >= b.1 && (v as i64) < b.3 {
                    let (lx, ly) = view.to_object(k, p.x, p.y);
                    let surface = scene.objects[k].instance.surface(lx, ly);
                    row.footprint[k][u as usize] = surface.is_some();
                    if let Some(s) = surface {
                        top = Some((k, s));
                    }
                }
            }
            let table_here = on_table(scene, uc, vc);
            let top = top.filter(|_| table_here);
            let z = if let Some((k, s)) = top {
                row.labels[u as usize] = k as u16 + 1;
                s.height
            } else if table_here {
                0.0
            } else {
                FLOOR
            };
            let q = cam.on_plane(uc, vc, z).unwrap_or(p);
            row.depth[u as usize] = (cam.depth_of(q) * 1000.0).round() as u16;
            let (acc, on_object) = supersample(&view, &mut noise, u, v, p);
            let norm = 1.0 / (SUB * SUB) as f32;
            let light = centre_light(p.x, p.y);
            row.colour[u as usize] = [
                acc[0] * norm * light,
                acc[1] * norm * light,
                acc[2] * norm * light,
            ];
            row.object_weight[u as usize] = on_object * norm;
        }
        row
    });
    let size = (w * h) as usize;
    let mut labels = Vec::with_capacity(size);
    // Full footprints (also where covered by another object), for shadows.
    let mut footprint = vec![Vec::with_capacity(size); n];
    let mut colour = Vec::with_capacity(size);
    let mut object_weight = Vec::with_capacity(size);
    let mut depth_mm = Vec::with_capacity(size);
    for row in rows {
        labels.extend(row.labels);
        for (all, of_row) in footprint.iter_mut().zip(row.footprint) {
            all.extend(of_row);
        }
        colour.extend(row.colour);
        object_weight.extend(row.object_weight);
        depth_mm.extend(row.depth);
    }
    let depth = DepthImage::from_raw(w, h, depth_mm).expect("a depth for every pixel");
    let shadow = shadows(scene, &footprint, w, h);
    Rendered {
        rgb: shade(scene, &colour, &object_weight, &shadow),
        depth,
        truth: truths(scene, &labels),
        labels,
    }
}

/// The colour of pixel (u, v) from SUB x SUB samples (floor, object or table), summed, and
/// how many of the samples fell on an object. `p` is the pixel centre on the table plane.
fn supersample(
    view: &View,
    noise: &mut RowNoise,
    u: u32,
    v: u32,
    p: Point3<f64>,
) -> ([f32; 3], f32) {
    let scene = view.scene;
    let cam = &scene.camera;
    let mut acc = [0f32; 3];
    let mut on_object = 0f32;
    for a in 0..SUB {
        for b in 0..SUB {
            let su = u as f64 + (a as f64 + 0.5) / SUB as f64;
            let sv = v as f64 + (b as f64 + 0.5) / SUB as f64;
            let sp = cam.on_plane(su, sv, 0.0).unwrap_or(p);
            let c = if !on_table(scene, su, sv) {
                floor_colour(scene.table.texture, noise, sp.x, sp.y)
            } else if let Some((_, s)) = hit(view, su, sv, sp.x, sp.y) {
                on_object += 1.0;
                s.albedo
            } else {
                table_colour(&scene.table, view.grain, noise, sp.x, sp.y)
            };
            for j in 0..3 {
                acc[j] += c[j];
            }
        }
    }
    (acc, on_object)
}

/// The image from each pixel's lit colour: shadows on the table, then sensor noise.
fn shade(scene: &Scene, colour: &[[f32; 3]], object_weight: &[f32], shadow: &[f32]) -> RgbImage {
    let (w, h) = (
        scene.camera.intrinsics.width,
        scene.camera.intrinsics.height,
    );
    let rows = crate::par::map(h, |v| {
        let mut row = Vec::with_capacity(3 * w as usize);
        for u in 0..w {
            let i = (v * w + u) as usize;
            // Shadows fall on the table, not on the objects casting them.
            let dark = 1.0 - 0.45 * shadow[i] * (1.0 - object_weight[i]);
            // Sensor noise: a deterministic hash of the pixel, ±1.5 levels.
            let grain = (noise::value(scene.table.texture ^ 99, u as f64 * 0.9, v as f64 * 0.9)
                as f32
                - 0.5)
                * 3.0
                / 255.0;
            let c = colour[i];
            row.extend([
                to_u8(c[0] * dark + grain),
                to_u8(c[1] * dark + grain),
                to_u8(c[2] * dark + grain),
            ]);
        }
        row
    });
    RgbImage::from_raw(w, h, rows.concat()).expect("three bytes a pixel")
}

/// Each object's ground truth: its pose, where its origin is in the image, and its visible
/// mask's centroid and area from the pixel `labels`.
fn truths(scene: &Scene, labels: &[u16]) -> Vec<Truth> {
    let cam = &scene.camera;
    let w = cam.intrinsics.width;
    scene
        .objects
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let (mut su, mut sv, mut area) = (0f64, 0f64, 0u64);
            for (i, l) in labels.iter().enumerate() {
                if *l as usize == k + 1 {
                    su += (i as u32 % w) as f64 + 0.5;
                    sv += (i as u32 / w) as f64 + 0.5;
                    area += 1;
                }
            }
            let (u, v) = cam
                .project(Point3::new(o.pose.x, o.pose.y, 0.0))
                .expect("objects lie below the camera");
            Truth {
                noun: o.instance.class.noun().to_owned(),
                movable: o.instance.movable,
                pose: o.pose,
                pixel: PixelPose {
                    u,
                    v,
                    theta: o.pose.theta,
                },
                centroid: if area > 0 {
                    (su / area as f64, sv / area as f64)
                } else {
                    (u, v)
                },
                area,
            }
        })
        .collect()
}

fn to_u8(x: f32) -> u8 {
    (x.clamp(0.0, 1.0) * 255.0).round() as u8
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Class;
    use crate::instance::Style;
    use rand::SeedableRng;

    fn scene_with(objects: Vec<Placed>) -> Scene {
        Scene {
            camera: Camera::paper_default(),
            table: Table {
                finish: Finish::Wood {
                    angle: 0.3,
                    spacing: 0.02,
                },
                colour: [0.55, 0.36, 0.2],
                colour2: [0.42, 0.26, 0.13],
                texture: 4,
                light_angle: 0.5,
                light_gradient: 0.1,
                borders: [0, 30, 0, 0],
            },
            objects,
        }
    }

    #[test]
    fn an_object_appears_where_its_pose_says_with_its_area() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let plate = Instance::random(Class::Plate, Style::Real, &mut rng);
        let r = 0.12 * plate.scale;
        let pose = Pose2 {
            x: 0.05,
            y: -0.03,
            theta: 0.4,
        };
        let out = render(&scene_with(vec![Placed {
            instance: plate,
            pose,
        }]));
        let t = &out.truth[0];
        // 0.05 m right and 0.03 m down of the centre at 700 px / 0.54 m.
        let k = 700.0 / 0.54;
        assert!((t.pixel.u - (350.0 + 0.05 * k)).abs() < 1e-9);
        assert!((t.pixel.v - (350.0 + 0.03 * k)).abs() < 1e-9);
        assert!((t.centroid.0 - t.pixel.u).abs() < 0.5 && (t.centroid.1 - t.pixel.v).abs() < 0.5);
        let expected = std::f64::consts::PI * (r * k).powi(2);
        assert!(
            (t.area as f64 - expected).abs() / expected < 0.01,
            "{} vs {expected}",
            t.area
        );
        // Depth: table at the camera height, the rim 22 mm x scale closer.
        let d = |u: f64, v: f64| out.depth.get_pixel(u as u32, v as u32).0[0];
        assert_eq!(d(20.0, 600.0), 750);
        assert!(d(t.pixel.u + 0.9 * r * k, t.pixel.v) < 740);
        // The floor beyond the top edge is far below.
        assert!(d(100.0, 10.0) > 1400);
    }

    #[test]
    fn rendering_is_deterministic() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let objs = vec![Placed {
            instance: Instance::random(Class::Fork, Style::Real, &mut rng),
            pose: Pose2 {
                x: 0.0,
                y: 0.0,
                theta: 1.0,
            },
        }];
        let a = render(&scene_with(objs.clone()));
        let b = render(&scene_with(objs));
        assert_eq!(a.rgb.as_raw(), b.rgb.as_raw());
        assert_eq!(a.depth.as_raw(), b.depth.as_raw());
    }

    #[test]
    fn shadows_darken_the_table_beside_an_object() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let mug = Instance::random(Class::Mug, Style::Real, &mut rng);
        let mut scene = scene_with(vec![]);
        scene.table.finish = Finish::Plain;
        scene.table.light_gradient = 0.0;
        let empty = render(&scene);
        scene.objects.push(Placed {
            instance: mug.clone(),
            pose: Pose2 {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
            },
        });
        let with = render(&scene);
        // Just beyond the mug towards +u, +v (away from the light), on the table.
        let r = (0.042 * mug.scale * 700.0 / 0.54) as u32;
        let (u, v) = (
            350 - (0.015 * mug.scale * 1296.0) as u32 + r * 7 / 10 + 4,
            350 + r * 7 / 10 + 4,
        );
        assert_eq!(with.labels[(v * 700 + u) as usize], 0);
        let lum = |img: &RgbImage| img.get_pixel(u, v).0.iter().map(|&c| c as u32).sum::<u32>();
        assert!(
            lum(&with.rgb) < lum(&empty.rgb) * 9 / 10,
            "{} vs {}",
            lum(&with.rgb),
            lum(&empty.rgb)
        );
    }
}
