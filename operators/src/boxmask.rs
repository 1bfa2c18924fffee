//! A mask for an object from the box a detector drew around it: a colour model of the object
//! against the surroundings, iterated a few times inside the box (the idea of GrabCut
//! without its graph cut), with the table model outside deciding where the table is visible.
//!
//! Running the classical segmenter on a crop does not work (the table model is fitted to the
//! whole image and a crop is mostly object); this keeps the table model of the whole image
//! and asks, inside the box only, which pixels look more like the object than like what
//! surrounds it.

use crate::labels::{Connectivity, label};
use dallebot_types::Mask;
use image::{GrayImage, Luma, RgbImage};

/// A box in image pixels: (x0, y0) inclusive, (x1, y1) exclusive.
pub type PixelBox = [f32; 4];

/// Tunables of [`box_mask`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxMaskParams {
    /// The ring around the box that samples the surroundings, as a share of the box's size.
    pub ring: f32,
    /// Departure from the table (noise units) below which a pixel is table, when the table
    /// is visible around the box.
    pub table_z: f32,
    /// Share of the ring that must look like table for the table model to be trusted here.
    pub table_visible: f32,
    /// Whether the table model may be used at all (not in a close-up, where what it took
    /// for the table is mostly objects).
    pub table_model: bool,
    /// Least share of the box the object must fill; less is no object.
    pub min_fill: f32,
    /// Rounds of refitting the colour models.
    pub rounds: usize,
}

impl Default for BoxMaskParams {
    fn default() -> Self {
        BoxMaskParams {
            ring: 0.15,
            table_z: 3.0,
            table_visible: 0.5,
            table_model: true,
            min_fill: 0.12,
            rounds: 3,
        }
    }
}

/// Colour histogram with 8 levels per channel (512 bins), Laplace-smoothed.
struct Histogram {
    bins: Vec<f32>,
    total: f32,
}

impl Histogram {
    fn new() -> Self {
        Histogram {
            bins: vec![0.0; 512],
            total: 0.0,
        }
    }
    fn bin(p: [u8; 3]) -> usize {
        ((p[0] as usize >> 5) << 6) | ((p[1] as usize >> 5) << 3) | (p[2] as usize >> 5)
    }
    fn add(&mut self, p: [u8; 3]) {
        self.bins[Self::bin(p)] += 1.0;
        self.total += 1.0;
    }
    fn p(&self, p: [u8; 3]) -> f32 {
        (self.bins[Self::bin(p)] + 1.0) / (self.total + 512.0)
    }
}

/// Clips `b` to a `w` x `h` image as integer bounds; `None` when nothing is left.
fn clip(b: PixelBox, w: u32, h: u32) -> Option<(u32, u32, u32, u32)> {
    let x0 = b[0].floor().clamp(0.0, w as f32) as u32;
    let y0 = b[1].floor().clamp(0.0, h as f32) as u32;
    let x1 = b[2].ceil().clamp(0.0, w as f32) as u32;
    let y1 = b[3].ceil().clamp(0.0, h as f32) as u32;
    (x1 > x0 && y1 > y0).then_some((x0, y0, x1, y1))
}

/// The object inside `bbox`: `z` is the per-pixel departure from the table model of the
/// whole image (row-major, as [`crate::segment::departures`] gives). `None` when the box
/// holds nothing that stands apart from its surroundings.
pub fn box_mask(img: &RgbImage, z: &[f32], bbox: PixelBox, p: &BoxMaskParams) -> Option<Mask> {
    let (w, h) = img.dimensions();
    let (x0, y0, x1, y1) = clip(bbox, w, h)?;
    let (bw, bh) = (x1 - x0, y1 - y0);
    let grow_x = ((bw as f32 * p.ring).ceil() as u32).max(2);
    let grow_y = ((bh as f32 * p.ring).ceil() as u32).max(2);
    let (rx0, ry0) = (x0.saturating_sub(grow_x), y0.saturating_sub(grow_y));
    let (rx1, ry1) = ((x1 + grow_x).min(w), (y1 + grow_y).min(h));
    let px = |u: u32, v: u32| img.get_pixel(u, v).0;
    let zi = |u: u32, v: u32| z[(v * w + u) as usize];

    let mut ring = Histogram::new();
    let mut ring_table = 0usize;
    for v in ry0..ry1 {
        for u in rx0..rx1 {
            if !(x0..x1).contains(&u) || !(y0..y1).contains(&v) {
                ring.add(px(u, v));
                ring_table += (zi(u, v) < p.table_z) as usize;
            }
        }
    }
    // The central ellipse, where the detector's object is.
    let (cu, cv) = ((x0 + x1) as f32 / 2.0, (y0 + y1) as f32 / 2.0);
    let (au, av) = (bw as f32 * 0.35, bh as f32 * 0.35);
    let central = |u: u32, v: u32| {
        let (du, dv) = ((u as f32 + 0.5 - cu) / au, (v as f32 + 0.5 - cv) / av);
        du * du + dv * dv <= 1.0
    };
    // The table model is trusted where the table shows around the box.
    let table_seen =
        p.table_model && ring.total > 0.0 && ring_table as f32 >= p.table_visible * ring.total;
    let is_table = |u: u32, v: u32| table_seen && zi(u, v) < p.table_z;

    // First guess: the central ellipse is object, the ring is not.
    let mut fg: Vec<bool> = (0..bw * bh)
        .map(|k| {
            let (u, v) = (x0 + k % bw, y0 + k / bw);
            central(u, v) && !is_table(u, v)
        })
        .collect();
    for _ in 0..p.rounds {
        let (mut object, mut around) = (Histogram::new(), Histogram::new());
        around.bins.clone_from(&ring.bins);
        around.total = ring.total;
        for (k, &f) in fg.iter().enumerate() {
            let c = px(x0 + k as u32 % bw, y0 + k as u32 / bw);
            if f { object.add(c) } else { around.add(c) }
        }
        if object.total == 0.0 {
            return None;
        }
        for (k, f) in fg.iter_mut().enumerate() {
            let (u, v) = (x0 + k as u32 % bw, y0 + k as u32 / bw);
            let c = px(u, v);
            *f = !is_table(u, v) && object.p(c) > around.p(c);
        }
    }
    let fg = smooth(&fg, bw, bh);
    let part = central_part(&fg, bw, bh)?;
    let filled = fill_holes(&part, bw, bh);
    let area = filled.iter().filter(|&&f| f).count();
    if (area as f32) < p.min_fill * (bw * bh) as f32 {
        return None;
    }
    Mask::from_fn(w, h, |u, v| {
        (x0..x1).contains(&u) && (y0..y1).contains(&v) && filled[((v - y0) * bw + u - x0) as usize]
    })
}

fn gray(bits: &[bool], w: u32, h: u32) -> GrayImage {
    GrayImage::from_fn(w, h, |u, v| Luma([bits[(v * w + u) as usize] as u8 * 255]))
}

/// Closing then opening by a 3 x 3 square: pepper inside goes, then specks outside.
fn smooth(bits: &[bool], w: u32, h: u32) -> Vec<bool> {
    use imageproc::distance_transform::Norm;
    use imageproc::morphology::{close, open};
    let g = open(&close(&gray(bits, w, h), Norm::LInf, 1), Norm::LInf, 1);
    g.pixels().map(|p| p.0[0] > 0).collect()
}

/// The connected part with most pixels in the box's central half (the detector centres its
/// boxes on the object).
fn central_part(bits: &[bool], w: u32, h: u32) -> Option<Vec<bool>> {
    let labels = label(bits, w, h, Connectivity::Eight);
    let n = labels.iter().copied().max().unwrap_or(0) as usize;
    let mut central = vec![0u64; n + 1];
    for (i, &l) in labels.iter().enumerate() {
        let (u, v) = (i as u32 % w, i as u32 / w);
        let inner = (w / 4..w - w / 4).contains(&u) && (h / 4..h - h / 4).contains(&v);
        if l > 0 && inner {
            central[l as usize] += 1;
        }
    }
    let (best, &count) = central
        .iter()
        .enumerate()
        .skip(1)
        .max_by_key(|(_, c)| **c)?;
    (count > 0).then(|| labels.iter().map(|&l| l as usize == best).collect())
}

/// Fills the holes of `bits`: background not connected to the border.
fn fill_holes(bits: &[bool], w: u32, h: u32) -> Vec<bool> {
    let inverse: Vec<bool> = bits.iter().map(|b| !b).collect();
    let labels = label(&inverse, w, h, Connectivity::Four);
    let mut outside = std::collections::BTreeSet::new();
    for (i, &l) in labels.iter().enumerate() {
        let (u, v) = (i as u32 % w, i as u32 / w);
        if l > 0 && (u == 0 || v == 0 || u == w - 1 || v == h - 1) {
            outside.insert(l);
        }
    }
    labels
        .iter()
        .zip(bits)
        .map(|(&l, &b)| b || (l > 0 && !outside.contains(&l)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::departures;
    use dallebot_scene::synth::{self, Options};

    /// Every object of a few synthetic scenes, from its true box (grown as a detector's
    /// would be loose by a few pixels): the mask found against the true one.
    #[test]
    fn masks_from_true_boxes_match_the_synthetic_truth() {
        let mut ious = Vec::new();
        for seed in 0..6 {
            let scene = synth::random_scene(seed, &Options::default());
            let view = dallebot_scene::render(&scene);
            let z = departures(&view.rgb);
            let (w, h) = view.rgb.dimensions();
            for k in 0..view.truth.len() {
                let label = |u: u32, v: u32| view.labels[(v * w + u) as usize] as usize == k + 1;
                let Some(t) = Mask::from_fn(w, h, label) else {
                    continue;
                };
                let (x0, y0, x1, y1) = t.bbox();
                let b = [
                    x0 as f32 - 4.0,
                    y0 as f32 - 4.0,
                    x1 as f32 + 4.0,
                    y1 as f32 + 4.0,
                ];
                let m = box_mask(&view.rgb, &z, b, &BoxMaskParams::default());
                ious.push(m.map_or(0.0, |m| m.iou(&t)));
            }
        }
        ious.sort_by(f64::total_cmp);
        let median = ious[ious.len() / 2];
        let good = ious.iter().filter(|&&i| i >= 0.8).count() as f64 / ious.len() as f64;
        assert!(
            median >= 0.9 && good >= 0.85,
            "median {median}, {good} at IoU >= 0.8: {ious:?}"
        );
    }

    #[test]
    fn a_box_on_bare_table_or_outside_the_image_holds_nothing() {
        let scene = synth::random_scene(3, &Options::default());
        let view = dallebot_scene::render(&scene);
        let z = departures(&view.rgb);
        let (w, h) = view.rgb.dimensions();
        // The emptiest 40 x 40 box of the table.
        let empty = (0..(w - 40) / 20)
            .flat_map(|i| (0..(h - 40) / 20).map(move |j| (i * 20, j * 20)))
            .find(|&(x, y)| {
                (x..x + 40)
                    .flat_map(|u| (y..y + 40).map(move |v| (u, v)))
                    .all(|(u, v)| view.labels[(v * w + u) as usize] == 0)
            })
            .expect("a bare patch of table");
        let b = [
            empty.0 as f32,
            empty.1 as f32,
            empty.0 as f32 + 40.0,
            empty.1 as f32 + 40.0,
        ];
        assert_eq!(box_mask(&view.rgb, &z, b, &BoxMaskParams::default()), None);
        let outside = [w as f32 + 5.0, 0.0, w as f32 + 50.0, 30.0];
        assert_eq!(
            box_mask(&view.rgb, &z, outside, &BoxMaskParams::default()),
            None
        );
    }

    #[test]
    fn in_a_close_up_the_colour_model_alone_finds_the_object() {
        // An orange filling most of the frame, as in a close-up where the table model would
        // be fitted mostly to objects (on the real fruit photo it took the fruit for table).
        let (w, h) = (200, 160);
        let inside = |u: u32, v: u32| {
            let (x, y) = (
                (u as f32 + 0.5 - 100.0) / 96.0,
                (v as f32 + 0.5 - 80.0) / 77.0,
            );
            x * x + y * y < 1.0
        };
        let img = RgbImage::from_fn(w, h, |u, v| {
            if inside(u, v) {
                image::Rgb([235, 140, 30])
            } else {
                image::Rgb([40, 60, 150])
            }
        });
        let truth = Mask::from_fn(w, h, inside).unwrap();
        let z = departures(&img);
        let b = [3.0, 2.0, 197.0, 158.0];
        let close_up = BoxMaskParams {
            table_model: false,
            ..BoxMaskParams::default()
        };
        let alone = box_mask(&img, &z, b, &close_up).expect("the orange");
        assert!(alone.iou(&truth) > 0.95, "{}", alone.iou(&truth));
    }

    #[test]
    fn holes_fill_and_the_central_part_wins() {
        // A ring with a hole, and a speck in a corner.
        let (w, h) = (20, 20);
        let bits: Vec<bool> = (0..w * h)
            .map(|k| {
                let (u, v) = ((k % w) as i32, (k / w) as i32);
                let r = ((u - 10).pow(2) + (v - 10).pow(2)) as f32;
                (9.0..49.0).contains(&r) || (u < 2 && v < 2)
            })
            .collect();
        let part = central_part(&bits, w, h).unwrap();
        assert!(!part[0] && part[(10 * w + 13) as usize]);
        let filled = fill_holes(&part, w, h);
        assert!(filled[(10 * w + 10) as usize] && !filled[0]);
    }
}
