//! Instance segmentation of top-down table scenes, classical (the `table` backend) [III-B].
//!
//! 1. A model of the table's appearance: a smooth (quadratic) colour surface fitted robustly
//!    to the image, which absorbs lighting gradients, and the spread of the table's
//!    brightness and chromaticity around it, which absorbs wood grain or cloth texture.
//! 2. Each pixel's departure from the table in a shadow-tolerant way: brightness may drop
//!    (soft shadows) but chromaticity must stay; objects differ in chromaticity, or in
//!    brightness beyond what grain and shadow explain.
//! 3. Hysteresis (strong seeds grow into weak support), small holes filled, the floor beyond
//!    a visible table edge removed, boundary pixels assigned to whichever side's colour they
//!    are closer to (anti-aliased edges, thin tines).
//! 4. Connected components; a component whose distance transform has two or more prominent
//!    peaks (two touching apples) is split by growing those peaks back inside it.

use crate::labels::{Connectivity, find, label, label_reference};
use dallebot_types::Mask;
use image::{GrayImage, Luma, RgbImage};
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// Tunables of the `table` backend.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Params {
    /// Departure from the table (in noise units) that starts an object.
    pub seed_z: f32,
    /// Departure that extends an object around its seeds.
    pub grow_z: f32,
    /// Smallest object, pixels.
    pub min_area: u32,
    /// How far (pixels) a distance-transform peak must rise above the saddle joining it
    /// to another for the component to be split there.
    pub split_prominence: f32,
    /// Holes smaller than this fraction of their object are filled.
    pub hole_fraction: f32,
    /// Larger holes are filled when their mean departure from the table reaches this.
    pub hole_z: f32,
    /// Use the straightforward algorithms the fast ones are tested against: imageproc's
    /// pixel-by-pixel labelling, and a labelling per level of the split's sweep. The same
    /// segmentation, several times slower: for tests and the benchmarks' baseline. (Taking
    /// apart what was put on a kept object, `split_kept`, labels the fast way either way.)
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reference: bool,
}

impl Default for Params {
    fn default() -> Params {
        Params {
            seed_z: 7.0,
            grow_z: 3.0,
            min_area: 300,
            split_prominence: 10.0,
            hole_fraction: 0.3,
            hole_z: 1.2,
            reference: false,
        }
    }
}

/// One object found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub mask: Mask,
    pub area: u64,
    /// In [0, 1]: how clearly the object stands out from the table (or the detector's
    /// score).
    pub confidence: f32,
    /// What the detector said of it, when a detector proposed it.
    #[serde(default)]
    pub hint: Option<Hint>,
}

/// What a detector said of an object: its class (COCO's name) and that class's score. Only
/// a hint: the detector's classes are often wrong on a table (plates as "toilet").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Hint {
    pub class: String,
    pub score: f32,
}

/// The objects of an image, largest first, and the table region (the image without any
/// floor beyond a visible table edge).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Segmentation {
    pub width: u32,
    pub height: u32,
    pub objects: Vec<Segment>,
    pub table: Mask,
}

fn rgbf(img: &RgbImage, u: u32, v: u32) -> [f32; 3] {
    let p = img.get_pixel(u, v).0;
    [
        p[0] as f32 / 255.0,
        p[1] as f32 / 255.0,
        p[2] as f32 / 255.0,
    ]
}

fn basis(u: f32, v: f32, w: u32, h: u32) -> SVector<f64, 6> {
    let x = (u / w as f32 - 0.5) as f64;
    let y = (v / h as f32 - 0.5) as f64;
    SVector::<f64, 6>::from([1.0, x, y, x * x, x * y, y * y])
}

/// The table's colour as a quadratic surface per channel.
struct TableModel {
    coef: [SVector<f64, 6>; 3],
    w: u32,
    h: u32,
    /// Brightness ratio window that is still table (grain, shadows) and its noise.
    alpha_lo: f32,
    alpha_hi: f32,
    alpha_sigma: f32,
    /// Chromatic residual noise.
    chroma_sigma: f32,
}

impl TableModel {
    fn at(&self, u: u32, v: u32) -> [f32; 3] {
        let b = basis(u as f32 + 0.5, v as f32 + 0.5, self.w, self.h);
        [
            self.coef[0].dot(&b) as f32,
            self.coef[1].dot(&b) as f32,
            self.coef[2].dot(&b) as f32,
        ]
    }
}

/// Brightness ratio and chromatic residual of `p` against the table colour `b`.
fn departure(p: [f32; 3], b: [f32; 3]) -> (f32, f32) {
    let bb = b[0] * b[0] + b[1] * b[1] + b[2] * b[2];
    let alpha = (p[0] * b[0] + p[1] * b[1] + p[2] * b[2]) / bb.max(1e-6);
    let r = [
        p[0] - alpha * b[0],
        p[1] - alpha * b[1],
        p[2] - alpha * b[2],
    ];
    let chroma = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt() / bb.sqrt().max(1e-3);
    (alpha, chroma)
}

fn percentile(v: &mut [f32], q: f32) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f32::total_cmp);
    let k = ((v.len() - 1) as f32 * q).round() as usize;
    v[k]
}

/// Fits the table model on a grid of samples, trimming what does not look like table.
fn fit_table(img: &RgbImage) -> TableModel {
    let (w, h) = img.dimensions();
    let stride = ((w.max(h) / 140).max(1)) as usize;
    let samples: Vec<(u32, u32, [f32; 3])> = (0..h)
        .step_by(stride)
        .flat_map(|v| (0..w).step_by(stride).map(move |u| (u, v)))
        .map(|(u, v)| (u, v, rgbf(img, u, v)))
        .collect();
    // Start from the per-channel median: the table is most of the image.
    let mut coef = [SVector::<f64, 6>::zeros(); 3];
    for (c, k) in coef.iter_mut().enumerate() {
        let mut ch: Vec<f32> = samples.iter().map(|s| s.2[c]).collect();
        k[0] = percentile(&mut ch, 0.5) as f64;
    }
    let mut model = TableModel {
        coef,
        w,
        h,
        alpha_lo: 0.0,
        alpha_hi: 0.0,
        alpha_sigma: 0.0,
        chroma_sigma: 0.0,
    };
    let mut inlier = vec![true; samples.len()];
    for _ in 0..6 {
        // Residuals under the current model; keep the better-fitting 60 %, then within 3 sigma.
        let res: Vec<f32> = samples
            .iter()
            .map(|&(u, v, p)| {
                let b = model.at(u, v);
                let (a, c) = departure(p, b);
                (a - 1.0).abs() + 2.0 * c
            })
            .collect();
        let mut sorted = res.clone();
        let cut = percentile(&mut sorted, 0.6);
        for (i, r) in res.iter().enumerate() {
            inlier[i] = *r <= cut;
        }
        let mut ata = SMatrix::<f64, 6, 6>::zeros();
        let mut atb = [SVector::<f64, 6>::zeros(); 3];
        for (i, &(u, v, p)) in samples.iter().enumerate() {
            if !inlier[i] {
                continue;
            }
            let b = basis(u as f32 + 0.5, v as f32 + 0.5, w, h);
            ata += b * b.transpose();
            for c in 0..3 {
                atb[c] += b * p[c] as f64;
            }
        }
        if let Some(inv) = (ata + SMatrix::<f64, 6, 6>::identity() * 1e-9).try_inverse() {
            for c in 0..3 {
                model.coef[c] = inv * atb[c];
            }
        }
    }
    // The table's own spread: over inliers of brightness-tolerant residuals.
    let mut alphas = Vec::new();
    let mut chromas = Vec::new();
    for &(u, v, p) in &samples {
        let (a, c) = departure(p, model.at(u, v));
        if (a - 1.0).abs() < 0.35 && c < 0.12 {
            alphas.push(a);
            chromas.push(c);
        }
    }
    let lo = percentile(&mut alphas, 0.01);
    let hi = percentile(&mut alphas, 0.99);
    let med = percentile(&mut alphas, 0.5);
    let mut dev: Vec<f32> = alphas.iter().map(|a| (a - med).abs()).collect();
    model.alpha_sigma = (1.4826 * percentile(&mut dev, 0.5)).max(0.01);
    // Shadows darken the table to about half; grain spreads it both ways.
    model.alpha_lo = lo * 0.5;
    model.alpha_hi = hi * 1.04;
    model.chroma_sigma = percentile(&mut chromas, 0.9).max(0.004) / 1.6;
    model
}

/// Per-pixel departure from the table in noise units.
fn scores(img: &RgbImage, m: &TableModel) -> Vec<f32> {
    let (w, h) = img.dimensions();
    let mut z = vec![0f32; (w * h) as usize];
    for v in 0..h {
        for u in 0..w {
            let (a, c) = departure(rgbf(img, u, v), m.at(u, v));
            let za = if a < m.alpha_lo {
                (m.alpha_lo - a) / m.alpha_sigma
            } else if a > m.alpha_hi {
                (a - m.alpha_hi) / m.alpha_sigma
            } else {
                0.0
            };
            let zc = c / m.chroma_sigma;
            z[(v * w + u) as usize] = (za * za + zc * zc).sqrt();
        }
    }
    z
}

fn to_gray(bits: &[bool], w: u32, h: u32) -> GrayImage {
    GrayImage::from_fn(w, h, |u, v| {
        Luma([if bits[(v * w + u) as usize] { 255 } else { 0 }])
    })
}

/// Labels of 8-connected components of `bits`, with each label's pixel count.
fn components(
    bits: &[bool],
    w: u32,
    h: u32,
    conn: Connectivity,
    reference: bool,
) -> (Vec<u32>, Vec<u64>) {
    let raw = if reference {
        label_reference(bits, w, h, conn)
    } else {
        label(bits, w, h, conn)
    };
    let n = raw.iter().copied().max().unwrap_or(0) as usize;
    let mut sizes = vec![0u64; n + 1];
    for &l in &raw {
        sizes[l as usize] += 1;
    }
    (raw, sizes)
}

/// Each pixel's departure from the table model fitted to the whole image, in noise units,
/// row-major.
pub fn departures(img: &RgbImage) -> Vec<f32> {
    scores(img, &fit_table(img))
}

/// Segments a top-down table image.
pub fn segment(img: &RgbImage, p: &Params) -> Segmentation {
    segment_departures(img, &departures(img), p)
}

/// [`segment`] with the departures already computed.
pub fn segment_departures(img: &RgbImage, z: &[f32], p: &Params) -> Segmentation {
    let (w, h) = img.dimensions();
    let mut fg = hysteresis(z, w, h, p);
    let table = remove_floor(&mut fg, w, h, p);
    fill_holes(&mut fg, &table, z, w, h, p);
    refine_boundary(img, &mut fg, &table, w, h);
    let objects = objects(&fg, z, w, h, p);
    let table = Mask::from_fn(w, h, |u, v| table[(v * w + u) as usize]).unwrap_or(Mask {
        x: 0,
        y: 0,
        width: 0,
        height: 0,
        data: Vec::new(),
    });
    Segmentation {
        width: w,
        height: h,
        objects,
        table,
    }
}

/// Hysteresis: the pixels of weak support (`grow_z`) connected to a strong seed (`seed_z`).
fn hysteresis(z: &[f32], w: u32, h: u32, p: &Params) -> Vec<bool> {
    let weak: Vec<bool> = z.iter().map(|&s| s > p.grow_z).collect();
    let (labels, sizes) = components(&weak, w, h, Connectivity::Eight, p.reference);
    let mut seeded = vec![false; sizes.len()];
    for (i, &l) in labels.iter().enumerate() {
        if l != 0 && z[i] > p.seed_z {
            seeded[l as usize] = true;
        }
    }
    labels
        .iter()
        .map(|&l| l != 0 && seeded[l as usize])
        .collect()
}

/// Takes the floor beyond a visible table edge (a foreground region along much of an image
/// side, grown a little) out of the foreground; returns which pixels are table.
fn remove_floor(fg: &mut [bool], w: u32, h: u32, p: &Params) -> Vec<bool> {
    let n = (w * h) as usize;
    let mut table = vec![true; n];
    let (labels, sizes) = components(fg, w, h, Connectivity::Eight, p.reference);
    let mut span = vec![[0u32; 4]; sizes.len()];
    for v in 0..h {
        for (side, u) in [(0usize, 0u32), (2, w - 1)] {
            let l = labels[(v * w + u) as usize] as usize;
            if l != 0 {
                span[l][side] += 1;
            }
        }
    }
    for u in 0..w {
        for (side, v) in [(1usize, 0u32), (3, h - 1)] {
            let l = labels[(v * w + u) as usize] as usize;
            if l != 0 {
                span[l][side] += 1;
            }
        }
    }
    let floor: Vec<bool> = span
        .iter()
        .map(|s| s[0].max(s[2]) > h / 2 || s[1].max(s[3]) > w / 2)
        .collect();
    if floor.iter().skip(1).any(|&f| f) {
        let floor_px: Vec<bool> = labels
            .iter()
            .map(|&l| l != 0 && floor[l as usize])
            .collect();
        // Grow the floor by a few pixels to swallow the anti-aliased table edge.
        let grown = imageproc::morphology::dilate(
            &to_gray(&floor_px, w, h),
            imageproc::distance_transform::Norm::LInf,
            3,
        );
        for (i, px) in grown.pixels().enumerate() {
            if px.0[0] != 0 {
                table[i] = false;
                fg[i] = false;
            }
        }
    }
    table
}

/// Fills holes smaller than a fraction of their object (a mug's handle ring stays open only
/// if large; weave and reflections inside an object are filled).
fn fill_holes(fg: &mut [bool], table: &[bool], z: &[f32], w: u32, h: u32, p: &Params) {
    let n = (w * h) as usize;
    let (bg_labels, bg_sizes) = components(
        &fg.iter().map(|b| !b).collect::<Vec<_>>(),
        w,
        h,
        Connectivity::Four,
        p.reference,
    );
    let (obj_labels, obj_sizes) = components(fg, w, h, Connectivity::Eight, p.reference);
    let mut touches_edge = vec![false; bg_sizes.len()];
    let mut neighbour = vec![0u32; bg_sizes.len()];
    let mut single = vec![true; bg_sizes.len()];
    for v in 0..h {
        for u in 0..w {
            let i = (v * w + u) as usize;
            let l = bg_labels[i] as usize;
            if l == 0 {
                continue;
            }
            if u == 0 || v == 0 || u == w - 1 || v == h - 1 || !table[i] {
                touches_edge[l] = true;
            }
            for (du, dv) in [(1i64, 0i64), (0, 1), (-1, 0), (0, -1)] {
                let (a, b) = (u as i64 + du, v as i64 + dv);
                if a < 0 || b < 0 || a >= w as i64 || b >= h as i64 {
                    continue;
                }
                let o = obj_labels[(b as u32 * w + a as u32) as usize];
                if o != 0 {
                    if neighbour[l] == 0 {
                        neighbour[l] = o;
                    } else if neighbour[l] != o {
                        single[l] = false;
                    }
                }
            }
        }
    }
    // A hole is filled when small, or when on average it does not look like bare table
    // (a mug's coffee), but not when it shows the table (the ring of a mug's handle).
    let mut hole_z = vec![0f32; bg_sizes.len()];
    for i in 0..n {
        hole_z[bg_labels[i] as usize] += z[i];
    }
    for i in 0..n {
        let l = bg_labels[i] as usize;
        if l != 0 && !touches_edge[l] && single[l] && neighbour[l] != 0 {
            let object = obj_sizes[neighbour[l] as usize] as f32;
            let mean_z = hole_z[l] / bg_sizes[l] as f32;
            if (bg_sizes[l] as f32) < p.hole_fraction * object || mean_z >= p.hole_z {
                fg[i] = true;
            }
        }
    }
}

/// The objects: components of the foreground, split where two prominent peaks are joined
/// by a neck, largest first.
fn objects(fg: &[bool], z: &[f32], w: u32, h: u32, p: &Params) -> Vec<Segment> {
    let (labels, sizes) = components(fg, w, h, Connectivity::Eight, p.reference);
    let mut objects = Vec::new();
    for (l, &size) in sizes.iter().enumerate().skip(1) {
        if size < p.min_area as u64 {
            continue;
        }
        let Some(mask) = Mask::from_fn(w, h, |u, v| labels[(v * w + u) as usize] as usize == l)
        else {
            continue;
        };
        for part in split(&mask, p) {
            let area = part.area();
            if area < p.min_area as u64 {
                continue;
            }
            let mean_z = part
                .pixels()
                .map(|(u, v)| z[(v * w + u) as usize])
                .sum::<f32>()
                / area as f32;
            objects.push(Segment {
                hint: None,
                confidence: mean_z / (mean_z + p.seed_z),
                area,
                mask: part,
            });
        }
    }
    objects.sort_by(|a, b| {
        b.area
            .cmp(&a.area)
            .then(a.mask.y.cmp(&b.mask.y))
            .then(a.mask.x.cmp(&b.mask.x))
    });
    objects
}

/// Assigns each pixel on the object/table border to the side whose nearby colour it is
/// closer to along the line between the two (a half-covered pixel goes to the majority).
fn refine_boundary(img: &RgbImage, fg: &mut [bool], table: &[bool], w: u32, h: u32) {
    let at = |u: i64, v: i64| (v as u32 * w + u as u32) as usize;
    let inside = |u: i64, v: i64| u >= 0 && v >= 0 && u < w as i64 && v < h as i64;
    let mut band = vec![false; fg.len()];
    for v in 0..h as i64 {
        for u in 0..w as i64 {
            let me = fg[at(u, v)];
            for (du, dv) in [
                (1, 0),
                (-1, 0),
                (0, 1),
                (0, -1),
                (1, 1),
                (-1, -1),
                (1, -1),
                (-1, 1),
            ] {
                if inside(u + du, v + dv) && fg[at(u + du, v + dv)] != me {
                    band[at(u, v)] = true;
                    break;
                }
            }
        }
    }
    let old = fg.to_vec();
    for v in 0..h as i64 {
        for u in 0..w as i64 {
            let i = at(u, v);
            if !band[i] || !table[i] {
                continue;
            }
            let (mut o, mut no, mut b, mut nb) = ([0f32; 3], 0f32, [0f32; 3], 0f32);
            for dv in -3..=3 {
                for du in -3..=3 {
                    let (a, c) = (u + du, v + dv);
                    if !inside(a, c) || band[at(a, c)] || !table[at(a, c)] {
                        continue;
                    }
                    let px = rgbf(img, a as u32, c as u32);
                    if old[at(a, c)] {
                        for k in 0..3 {
                            o[k] += px[k];
                        }
                        no += 1.0;
                    } else {
                        for k in 0..3 {
                            b[k] += px[k];
                        }
                        nb += 1.0;
                    }
                }
            }
            if no == 0.0 || nb == 0.0 {
                continue;
            }
            let p = rgbf(img, u as u32, v as u32);
            let (mut num, mut den) = (0f32, 0f32);
            for k in 0..3 {
                let (ok, bk) = (o[k] / no, b[k] / nb);
                num += (p[k] - bk) * (ok - bk);
                den += (ok - bk) * (ok - bk);
            }
            if den > 1e-5 {
                fg[i] = num / den >= 0.5;
            }
        }
    }
}

/// Splits a mask at necks between prominent distance-transform peaks; otherwise returns it.
///
/// A level sweeps down from the top in steps of a pixel: at each level, the regions above
/// it; the first level at which two regions' peaks both rise `split_prominence` above it
/// splits the mask there. The regions are followed in a union-find as the level falls
/// (pixels join in order of falling distance), so that only the level that splits is
/// labelled.
fn split(mask: &Mask, p: &Params) -> Vec<Mask> {
    let (w, h) = (mask.width + 2, mask.height + 2);
    let dist = crate::distance::inner_distance(mask);
    let max = dist.iter().copied().fold(0.0, f32::max);
    let first = max - p.split_prominence;
    if p.reference {
        return split_by_sweep(mask, p, &dist, first);
    }
    // Levels stay above 1: only pixels above it ever join.
    let mut order: Vec<usize> = (0..dist.len()).filter(|&i| dist[i] > 1.0).collect();
    order.sort_by(|&a, &b| dist[b].total_cmp(&dist[a]));
    // A region's root is its highest pixel, so its peak is the root's distance.
    let mut parent = vec![usize::MAX; dist.len()];
    let mut roots = Vec::new();
    let mut next = 0;
    let mut level = first;
    while level > 1.0 {
        while let Some(&i) = order.get(next).filter(|&&i| dist[i] > level) {
            next += 1;
            parent[i] = i;
            roots.push(i);
            let (x, y) = ((i % w as usize) as i64, (i / w as usize) as i64);
            for (dx, dy) in [
                (-1, -1),
                (0, -1),
                (1, -1),
                (-1, 0),
                (1, 0),
                (-1, 1),
                (0, 1),
                (1, 1),
            ] {
                let (a, b) = (x + dx, y + dy);
                if a < 0 || b < 0 || a >= w as i64 || b >= h as i64 {
                    continue;
                }
                let j = (b * w as i64 + a) as usize;
                if parent[j] != usize::MAX {
                    let (ri, rj) = (find(&mut parent, i), find(&mut parent, j));
                    if ri != rj {
                        let (high, low) = if dist[rj] >= dist[ri] {
                            (rj, ri)
                        } else {
                            (ri, rj)
                        };
                        parent[low] = high;
                    }
                }
            }
        }
        roots.retain(|&r| parent[r] == r);
        let prominent = roots
            .iter()
            .filter(|&&r| dist[r] >= level + p.split_prominence)
            .count();
        if prominent >= 2 {
            return split_at(mask, p, &dist, level).expect("two prominent regions at this level");
        }
        level -= 1.0;
    }
    vec![mask.clone()]
}

/// [`split`] labelling the regions at every level of the sweep.
fn split_by_sweep(mask: &Mask, p: &Params, dist: &[f32], first: f32) -> Vec<Mask> {
    let mut level = first;
    while level > 1.0 {
        if let Some(parts) = split_at(mask, p, dist, level) {
            return parts;
        }
        level -= 1.0;
    }
    vec![mask.clone()]
}

/// The mask split between the regions above `level` whose peaks rise `split_prominence`
/// above it, when there are two or more.
fn split_at(mask: &Mask, p: &Params, dist: &[f32], level: f32) -> Option<Vec<Mask>> {
    let w = mask.width + 2;
    let above: Vec<bool> = dist.iter().map(|&d| d > level).collect();
    let (labels, sizes) = components(&above, w, mask.height + 2, Connectivity::Eight, p.reference);
    let mut peak = vec![0f32; sizes.len()];
    for (i, &l) in labels.iter().enumerate() {
        peak[l as usize] = peak[l as usize].max(dist[i]);
    }
    let prominent: Vec<usize> = (1..sizes.len())
        .filter(|&l| peak[l] >= level + p.split_prominence)
        .collect();
    (prominent.len() >= 2).then(|| grow_seeds(mask, &labels, &prominent, w))
}

/// Grows seed regions (labels on the margin box) over the mask, breadth first, so that
/// every pixel goes to the seed it is connected to most directly.
fn grow_seeds(mask: &Mask, labels: &[u32], seeds: &[usize], w: u32) -> Vec<Mask> {
    let idx = |i: u32, j: u32| (j * w + i) as usize;
    let mut owner = vec![usize::MAX; labels.len()];
    let mut queue = std::collections::VecDeque::new();
    for (k, &s) in seeds.iter().enumerate() {
        for (i, &l) in labels.iter().enumerate() {
            if l as usize == s {
                owner[i] = k;
                queue.push_back(i);
            }
        }
    }
    let h = labels.len() as u32 / w;
    while let Some(i) = queue.pop_front() {
        let (x, y) = (i as u32 % w, i as u32 / w);
        for (dx, dy) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
            let (a, b) = (x as i64 + dx, y as i64 + dy);
            if a < 0 || b < 0 || a >= w as i64 || b >= h as i64 {
                continue;
            }
            let j = idx(a as u32, b as u32);
            let (u, v) = (mask.x as i64 + a - 1, mask.y as i64 + b - 1);
            if owner[j] == usize::MAX && mask.get(u, v) {
                owner[j] = owner[i];
                queue.push_back(j);
            }
        }
    }
    (0..seeds.len())
        .filter_map(|k| {
            Mask::from_fn(mask.x + mask.width, mask.y + mask.height, |u, v| {
                if u < mask.x || v < mask.y {
                    return false;
                }
                owner[idx(u - mask.x + 1, v - mask.y + 1)] == k
            })
        })
        .collect()
}

/// The objects of a generated image whose stationary objects were kept from the initial
/// image (inpainting): a segment that covers a kept object is that object, and the pixels
/// in it that differ from the initial image are new objects placed on or in it (fruit in
/// the basket), each connected part its own.
pub fn split_kept(
    seg: &Segmentation,
    image: &RgbImage,
    initial: &RgbImage,
    kept: &[&Mask],
    min_area: u32,
) -> Vec<(Mask, Option<Hint>)> {
    let (w, h) = (seg.width, seg.height);
    let mut out = Vec::new();
    let mut taken = vec![false; kept.len()];
    for s in &seg.objects {
        let covered: Vec<usize> = (0..kept.len())
            .filter(|&k| s.mask.overlap(kept[k]) * 2 > kept[k].area())
            .collect();
        if covered.is_empty() {
            out.push((s.mask.clone(), s.hint.clone()));
            continue;
        }
        let changed: Vec<bool> = (0..w * h)
            .map(|i| {
                let (u, v) = (i % w, i / w);
                s.mask.get(u as i64, v as i64) && {
                    let (a, b) = (image.get_pixel(u, v).0, initial.get_pixel(u, v).0);
                    a.iter()
                        .zip(b)
                        .map(|(x, y)| (*x as i32 - y as i32).abs())
                        .sum::<i32>()
                        > 40
                }
            })
            .collect();
        let (labels, sizes) = components(&changed, w, h, Connectivity::Eight, false);
        for (l, &size) in sizes.iter().enumerate().skip(1) {
            if size >= min_area as u64
                && let Some(m) =
                    Mask::from_fn(w, h, |u, v| labels[(v * w + u) as usize] as usize == l)
            {
                out.push((m, None));
            }
        }
        for k in covered {
            if !taken[k] {
                taken[k] = true;
                out.push((kept[k].clone(), None));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use dallebot_scene::synth::{self, Options};

    /// Matches found objects to the truth by IoU: (found with IoU >= 0.9, false objects).
    fn score(seed: u64) -> (usize, usize, usize, Vec<f64>) {
        let scene = synth::random_scene(seed, &Options::default());
        let view = dallebot_scene::render(&scene);
        let seg = segment(&view.rgb, &Params::default());
        let (w, h) = view.rgb.dimensions();
        let truth: Vec<Mask> = (0..view.truth.len())
            .filter_map(|k| {
                Mask::from_fn(w, h, |u, v| {
                    view.labels[(v * w + u) as usize] as usize == k + 1
                })
            })
            .collect();
        let mut good = 0;
        let mut ious = Vec::new();
        for t in &truth {
            let best = seg
                .objects
                .iter()
                .map(|s| s.mask.iou(t))
                .fold(0.0, f64::max);
            ious.push(best);
            if best >= 0.9 {
                good += 1;
            }
        }
        let false_objects = seg
            .objects
            .iter()
            .filter(|s| truth.iter().all(|t| s.mask.iou(t) < 0.5))
            .count();
        (good, truth.len(), false_objects, ious)
    }

    #[test]
    fn finds_the_objects_of_synthetic_scenes() {
        for seed in [1, 2, 3] {
            let (good, total, false_objects, ious) = score(seed);
            assert_eq!(good, total, "seed {seed}: IoUs {ious:?}");
            assert_eq!(false_objects, 0, "seed {seed}");
        }
    }

    #[test]
    fn the_fast_algorithms_segment_as_the_reference_ones() {
        let reference = |p: Params| Params {
            reference: true,
            ..p
        };
        // A low prominence splits often: every level of the sweep is exercised.
        let eager = Params {
            split_prominence: 3.0,
            ..Params::default()
        };
        for seed in 1..=6 {
            let scene = synth::random_scene(seed, &Options::default());
            let img = dallebot_scene::render(&scene).rgb;
            let z = departures(&img);
            for p in [Params::default(), eager.clone()] {
                let fast = segment_departures(&img, &z, &p);
                let slow = segment_departures(&img, &z, &reference(p.clone()));
                assert_eq!(fast, slow, "seed {seed}, {p:?}");
            }
        }
    }

    #[test]
    fn two_touching_discs_are_split() {
        let img = RgbImage::from_fn(200, 120, |u, v| {
            let (x, y) = (u as f32 + 0.5, v as f32 + 0.5);
            let a = (x - 60.0).hypot(y - 60.0) < 35.0;
            let b = (x - 128.0).hypot(y - 60.0) < 35.0;
            if a || b {
                image::Rgb([220, 60, 40])
            } else {
                image::Rgb([150, 110, 70])
            }
        });
        let seg = segment(&img, &Params::default());
        assert_eq!(
            seg.objects.len(),
            2,
            "{:?}",
            seg.objects.iter().map(|s| s.area).collect::<Vec<_>>()
        );
        let (c0, c1) = (
            seg.objects[0].mask.centroid(),
            seg.objects[1].mask.centroid(),
        );
        let mut xs = [c0.0, c1.0];
        xs.sort_by(f64::total_cmp);
        assert!(
            (xs[0] - 60.0).abs() < 3.0 && (xs[1] - 128.0).abs() < 3.0,
            "{xs:?}"
        );
    }

    #[test]
    fn a_bar_with_a_narrow_part_is_not_split() {
        // A spoon-like shape: a thin handle into a wider bowl; one object.
        let img = RgbImage::from_fn(200, 100, |u, v| {
            let (x, y) = (u as f32 + 0.5, v as f32 + 0.5);
            let handle = (30.0..140.0).contains(&x) && (y - 50.0).abs() < 5.0;
            let bowl = ((x - 155.0) / 25.0).powi(2) + ((y - 50.0) / 16.0).powi(2) < 1.0;
            if handle || bowl {
                image::Rgb([200, 200, 205])
            } else {
                image::Rgb([150, 110, 70])
            }
        });
        let seg = segment(&img, &Params::default());
        assert_eq!(seg.objects.len(), 1);
    }

    #[test]
    fn an_empty_table_has_no_objects() {
        let mut scene = synth::random_scene(11, &Options::default());
        scene.objects.clear();
        let view = dallebot_scene::render(&scene);
        assert!(segment(&view.rgb, &Params::default()).objects.is_empty());
    }
}
