//! Object pose estimation in image space [III-E]: the initial mask is rescaled to the size of
//! its match in the goal image, aligned to it by trimmed ICP from many starting angles, and
//! among solutions that fit about equally well (a knife's mask fits both ways round) the one
//! with the lowest loss between the goal crop and the transformed real crop wins: the
//! feature-map loss of a [`FlipJudge`] (MobileNetV2's features on crops aligned to the goal
//! object's axis) when one is given, else the photometric loss.
//!
//! Internally points use a y-up frame, `(u, -v)`, so that angles are counter-clockwise as
//! the image is displayed.

use dallebot_types::{Mask, wrap_angle};
use image::RgbImage;
use kiddo::{KdTree, SquaredEuclidean};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The estimated move of one object, in the image's pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Where the initial mask's centroid goes (pixels, x right, y down).
    pub goal_x: f64,
    pub goal_y: f64,
    /// Rotation from the initial to the goal pose, radians, counter-clockwise as displayed,
    /// in (-π, π].
    pub rotation: f64,
    /// Size of the goal object over the real one.
    pub scale: f64,
    /// Intersection over union of the transformed initial mask and the goal mask.
    pub fit: f64,
    /// The photometric loss of the chosen solution (lower is better).
    pub loss: f64,
}

impl Transform {
    /// Maps an initial-image pixel position to the goal image, given the initial centroid.
    pub fn apply(&self, centroid: (f64, f64), p: (f64, f64)) -> (f64, f64) {
        let (s, c) = self.rotation.sin_cos();
        let (dx, dy) = (
            (p.0 - centroid.0) * self.scale,
            -(p.1 - centroid.1) * self.scale,
        );
        (
            self.goal_x + c * dx - s * dy,
            self.goal_y - (s * dx + c * dy),
        )
    }
}

/// Tunables.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Params {
    /// Starting angles spread over the full turn (besides the principal-axis ones).
    pub starts: usize,
    pub iterations: usize,
    /// Fraction of correspondences kept (the rest are outliers).
    pub trim: f64,
    /// Boundary points used from the initial mask.
    pub points: usize,
    /// Solutions whose fit is within this of the best are compared photometrically.
    pub near_equal: f64,
}

impl Default for Params {
    fn default() -> Params {
        Params {
            starts: 8,
            iterations: 30,
            trim: 0.9,
            points: 300,
            near_equal: 0.04,
        }
    }
}

/// The coarse stage of [`estimate`]: points and iterations per start, and when two of its
/// outcomes count as the same minimum (radians, pixels).
const COARSE_POINTS: usize = 64;
const COARSE_ITERATIONS: usize = 12;
const SAME_ANGLE: f64 = 0.05;
const SAME_SHIFT: f64 = 3.0;
const MAX_REFINED: usize = 4;

fn y_up(points: impl Iterator<Item = (u32, u32)>) -> Vec<[f64; 2]> {
    points
        .map(|(u, v)| [u as f64 + 0.5, -(v as f64 + 0.5)])
        .collect()
}

/// Evenly thinned to at most `n` points (deterministic).
fn thin(points: Vec<[f64; 2]>, n: usize) -> Vec<[f64; 2]> {
    if points.len() <= n {
        return points;
    }
    let step = points.len() as f64 / n as f64;
    (0..n).map(|k| points[(k as f64 * step) as usize]).collect()
}

/// Best rigid 2-D transform (rotation angle, translation) taking `src` onto `dst` in the
/// least-squares sense.
fn procrustes(src: &[[f64; 2]], dst: &[[f64; 2]]) -> (f64, [f64; 2]) {
    let n = src.len() as f64;
    let (mut sx, mut sy, mut dx, mut dy) = (0.0, 0.0, 0.0, 0.0);
    for (s, d) in src.iter().zip(dst) {
        sx += s[0];
        sy += s[1];
        dx += d[0];
        dy += d[1];
    }
    let (sx, sy, dx, dy) = (sx / n, sy / n, dx / n, dy / n);
    let (mut a, mut b) = (0.0, 0.0);
    for (s, d) in src.iter().zip(dst) {
        let (px, py) = (s[0] - sx, s[1] - sy);
        let (qx, qy) = (d[0] - dx, d[1] - dy);
        a += px * qx + py * qy;
        b += px * qy - py * qx;
    }
    let theta = b.atan2(a);
    let (st, ct) = theta.sin_cos();
    (theta, [dx - (ct * sx - st * sy), dy - (st * sx + ct * sy)])
}

fn rotate(p: [f64; 2], theta: f64, t: [f64; 2]) -> [f64; 2] {
    let (s, c) = theta.sin_cos();
    [c * p[0] - s * p[1] + t[0], s * p[0] + c * p[1] + t[1]]
}

/// Trimmed ICP of centred, scaled source points onto the target tree, from a start angle
/// and the target centroid. Returns (angle, translation, trimmed RMS).
fn icp(
    src: &[[f64; 2]],
    tree: &KdTree<f64, 2>,
    target: &[[f64; 2]],
    theta0: f64,
    t0: [f64; 2],
    p: &Params,
) -> (f64, [f64; 2], f64) {
    let (mut theta, mut t) = (theta0, t0);
    let mut rms = f64::MAX;
    let keep = ((src.len() as f64 * p.trim) as usize).max(3);
    let mut pairs: Vec<(f64, usize, usize)> = Vec::with_capacity(src.len());
    for _ in 0..p.iterations {
        pairs.clear();
        for (i, s) in src.iter().enumerate() {
            let q = rotate(*s, theta, t);
            let nn = tree.nearest_one::<SquaredEuclidean>(&q);
            pairs.push((nn.distance, i, nn.item as usize));
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let kept = &pairs[..keep.min(pairs.len())];
        let a: Vec<[f64; 2]> = kept.iter().map(|&(_, i, _)| src[i]).collect();
        let b: Vec<[f64; 2]> = kept.iter().map(|&(_, _, j)| target[j]).collect();
        let new_rms = (kept.iter().map(|x| x.0).sum::<f64>() / kept.len() as f64).sqrt();
        let (nt, ntr) = procrustes(&a, &b);
        let moved = (wrap_angle(nt - theta)).abs() + (ntr[0] - t[0]).abs() + (ntr[1] - t[1]).abs();
        theta = nt;
        t = ntr;
        if (rms - new_rms).abs() < 1e-4 && moved < 1e-3 {
            rms = new_rms;
            break;
        }
        rms = new_rms;
    }
    (wrap_angle(theta), t, rms)
}

/// Luminance of a pixel, 0..1.
fn luma(img: &RgbImage, u: i64, v: i64) -> Option<f64> {
    if u < 0 || v < 0 || u >= img.width() as i64 || v >= img.height() as i64 {
        return None;
    }
    let p = img.get_pixel(u as u32, v as u32).0;
    Some((0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64) / 255.0)
}

/// A real object and its generated twin, and the real one's mask centroid.
#[derive(Clone, Copy)]
pub struct Pair<'a> {
    pub initial: &'a RgbImage,
    pub initial_mask: &'a Mask,
    pub goal: &'a RgbImage,
    pub goal_mask: &'a Mask,
    pub centroid: (f64, f64),
}

/// What tells apart solutions that fit the masks about equally well (a knife's mask fits
/// both ways round): how unlike two crops of one object are, seen in the same frame.
pub trait FlipJudge: Send + Sync {
    /// Lower is more alike; `None` when it cannot judge (the photometric loss decides).
    fn dissimilarity(&self, a: &RgbImage, b: &RgbImage) -> Option<f64>;
}

/// The grey that stands for "not the object" in aligned crops, so that neither the table
/// nor the neighbours take part in the comparison.
const OUTSIDE: image::Rgb<u8> = image::Rgb([128, 128, 128]);

/// Long side of an aligned crop, pixels.
const CROP_SIDE: f64 = 224.0;

/// Goal pixel -> initial pixel under `t`, the initial mask's centroid being `centroid`.
fn inverse(t: &Transform, centroid: (f64, f64)) -> impl Fn(f64, f64) -> (f64, f64) {
    let (s, c) = t.rotation.sin_cos();
    let t = *t;
    move |x, y| {
        let (dx, dy) = (x - t.goal_x, -(y - t.goal_y));
        let (rx, ry) = (c * dx + s * dy, -s * dx + c * dy);
        (centroid.0 + rx / t.scale, centroid.1 - ry / t.scale)
    }
}

/// Two crops in the goal object's own frame (long axis horizontal, tight around its mask):
/// the goal object's, and the initial object's as `t` would place it. Outside each mask
/// the crop is [`OUTSIDE`].
pub fn aligned_crops(pair: &Pair, t: &Transform) -> (RgbImage, RgbImage) {
    let Pair {
        initial,
        initial_mask,
        goal,
        goal_mask,
        centroid,
    } = *pair;
    let (cu, cv) = goal_mask.centroid();
    let (angle, _, _) = goal_mask.principal_axes();
    // Axes in image coordinates (y down): along the object and across it.
    let (along, across) = ((angle.cos(), -angle.sin()), (angle.sin(), angle.cos()));
    let project = |(u, v): (u32, u32), e: (f64, f64)| {
        (u as f64 + 0.5 - cu) * e.0 + (v as f64 + 0.5 - cv) * e.1
    };
    let span = |e| {
        goal_mask
            .pixels()
            .fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                let x = project(p, e);
                (lo.min(x), hi.max(x))
            })
    };
    let ((a0, a1), (b0, b1)) = (span(along), span(across));
    let step = ((a1 - a0).max(b1 - b0) + 2.0) / CROP_SIDE;
    let (w, h) = (
        (((a1 - a0) + 2.0) / step).ceil().max(8.0) as u32,
        (((b1 - b0) + 2.0) / step).ceil().max(8.0) as u32,
    );
    let at = |i: u32, j: u32| {
        let (x, y) = (
            a0 - 1.0 + (i as f64 + 0.5) * step,
            b0 - 1.0 + (j as f64 + 0.5) * step,
        );
        (
            cu + x * along.0 + y * across.0,
            cv + x * along.1 + y * across.1,
        )
    };
    let sample = |img: &RgbImage, mask: &Mask, (u, v): (f64, f64)| {
        let (iu, iv) = (u.floor() as i64, v.floor() as i64);
        if mask.get(iu, iv) {
            *img.get_pixel(iu as u32, iv as u32)
        } else {
            OUTSIDE
        }
    };
    let back = inverse(t, centroid);
    let goal_crop = RgbImage::from_fn(w, h, |i, j| sample(goal, goal_mask, at(i, j)));
    let initial_crop = RgbImage::from_fn(w, h, |i, j| {
        let (x, y) = at(i, j);
        sample(initial, initial_mask, back(x, y))
    });
    (initial_crop, goal_crop)
}

/// Photometric loss of a candidate transform, and the IoU of the transformed initial mask
/// with the goal mask. Both crops are normalised (zero mean, unit spread of luminance) so
/// that a generated instance of another colour still compares by its light and dark parts.
fn compare(pair: &Pair, t: &Transform) -> (f64, f64) {
    let Pair {
        initial,
        initial_mask,
        goal,
        goal_mask,
        centroid,
    } = *pair;
    let back = inverse(t, centroid);
    let mut pairs = Vec::new();
    let mut inter = 0u64;
    for (u, v) in goal_mask.pixels() {
        let (x, y) = back(u as f64 + 0.5, v as f64 + 0.5);
        let (iu, iv) = (x.floor() as i64, y.floor() as i64);
        if initial_mask.get(iu, iv) {
            inter += 1;
            if let (Some(a), Some(b)) = (luma(goal, u as i64, v as i64), luma(initial, iu, iv)) {
                pairs.push((a, b));
            }
        }
    }
    let union =
        goal_mask.area() as f64 + initial_mask.area() as f64 * t.scale * t.scale - inter as f64;
    let iou = if union > 0.0 {
        inter as f64 / union
    } else {
        0.0
    };
    if pairs.len() < 4 {
        return (f64::MAX, iou);
    }
    let norm = |xs: Vec<f64>| -> Vec<f64> {
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64)
            .sqrt()
            .max(0.02);
        xs.into_iter().map(|x| (x - m) / sd).collect()
    };
    let a = norm(pairs.iter().map(|p| p.0).collect());
    let b = norm(pairs.iter().map(|p| p.1).collect());
    let loss = a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len() as f64;
    (loss, iou)
}

/// Estimates how the object of `initial_mask` in `initial` must move to look like the one
/// of `goal_mask` in `goal`; near-equal fits are told apart photometrically.
pub fn estimate(
    initial: &RgbImage,
    initial_mask: &Mask,
    goal: &RgbImage,
    goal_mask: &Mask,
    p: &Params,
) -> Transform {
    estimate_judged(initial, initial_mask, goal, goal_mask, p, None)
}

/// [`estimate`], with near-equal fits told apart by `judge` when given.
pub fn estimate_judged(
    initial: &RgbImage,
    initial_mask: &Mask,
    goal: &RgbImage,
    goal_mask: &Mask,
    p: &Params,
    judge: Option<&dyn FlipJudge>,
) -> Transform {
    let ci = initial_mask.centroid();
    let cg = goal_mask.centroid();
    let (ai, maj_i, min_i) = initial_mask.principal_axes();
    let (ag, maj_g, min_g) = goal_mask.principal_axes();
    // Rescale to the goal's oriented box (its spread along both principal axes).
    let scale = ((maj_g * min_g.max(0.5)) / (maj_i * min_i.max(0.5))).sqrt();
    let centre = |c: (f64, f64)| [c.0, -c.1];
    let cgi = centre(cg);
    let cii = centre(ci);
    let src: Vec<[f64; 2]> = thin(y_up(initial_mask.boundary().into_iter()), p.points)
        .into_iter()
        .map(|q| [(q[0] - cii[0]) * scale, (q[1] - cii[1]) * scale])
        .collect();
    let target = y_up(goal_mask.boundary().into_iter());
    let mut tree: KdTree<f64, 2> = KdTree::new();
    for (i, q) in target.iter().enumerate() {
        tree.add(q, i as u64);
    }
    // Starts: the four principal-axis alignments, and angles around the full turn.
    let mut starts: Vec<f64> = (0..4)
        .map(|k| wrap_angle(ag - ai + k as f64 * PI / 2.0))
        .collect();
    starts.extend((0..p.starts).map(|k| wrap_angle(k as f64 * 2.0 * PI / p.starts as f64 + 0.1)));
    // Coarse to fine: every start on a few points, then the distinct outcomes refined on
    // all of them (most starts fall into the same one or two minima).
    let coarse_src = thin(src.clone(), COARSE_POINTS);
    let coarse = Params {
        iterations: COARSE_ITERATIONS,
        ..p.clone()
    };
    let mut outcomes: Vec<(f64, [f64; 2], f64)> = Vec::new();
    for theta0 in starts {
        let (theta, t, rms) = icp(&coarse_src, &tree, &target, theta0, cgi, &coarse);
        let same = |o: &(f64, [f64; 2], f64)| {
            wrap_angle(o.0 - theta).abs() < SAME_ANGLE
                && (o.1[0] - t[0]).hypot(o.1[1] - t[1]) < SAME_SHIFT
        };
        if !outcomes.iter().any(same) {
            outcomes.push((theta, t, rms));
        }
    }
    // Only the minima that fit about as well as the best go on (a symmetric shape has two or
    // four of them; a nearly round one many poor ones).
    outcomes.sort_by(|a, b| a.2.total_cmp(&b.2));
    let good = outcomes[0].2 * 1.5 + 0.5;
    let pair = Pair {
        initial,
        initial_mask,
        goal,
        goal_mask,
        centroid: ci,
    };
    let mut solutions: Vec<Transform> = Vec::new();
    for &(theta0, t0, _) in outcomes.iter().filter(|o| o.2 <= good).take(MAX_REFINED) {
        let (theta, t, _) = icp(&src, &tree, &target, theta0, t0, p);
        let cand = Transform {
            goal_x: t[0],
            goal_y: -t[1],
            rotation: theta,
            scale,
            fit: 0.0,
            loss: 0.0,
        };
        let (loss, fit) = compare(&pair, &cand);
        solutions.push(Transform { fit, loss, ..cand });
    }
    choose(solutions, p.near_equal, judge, &pair)
}

/// Among the solutions that fit within `near_equal` of the best, the one of lowest loss: the
/// judge's when it can judge every one of them, else the photometric one.
fn choose(
    solutions: Vec<Transform>,
    near_equal: f64,
    judge: Option<&dyn FlipJudge>,
    pair: &Pair,
) -> Transform {
    let best_fit = solutions.iter().map(|s| s.fit).fold(0.0, f64::max);
    let mut near: Vec<Transform> = solutions
        .into_iter()
        .filter(|s| s.fit >= best_fit - near_equal)
        .collect();
    if let Some(judge) = judge.filter(|_| near.len() > 1) {
        let losses: Option<Vec<f64>> = near
            .iter()
            .map(|t| {
                let (a, b) = aligned_crops(pair, t);
                judge.dissimilarity(&a, &b)
            })
            .collect();
        if let Some(losses) = losses {
            for (t, l) in near.iter_mut().zip(losses) {
                t.loss = l;
            }
        }
    }
    near.into_iter()
        .fold(None::<Transform>, |best, s| match best {
            Some(b) if b.loss <= s.loss => Some(b),
            _ => Some(s),
        })
        .expect("at least one start")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_known_moves_of_restyled_twins() {
        let r = crate::eval::evaluate_pose(42, 27, None);
        assert!(r.median_position_px <= 2.0, "{r:?}");
        assert!(r.median_rotation_deg <= 1.0, "{r:?}");
        assert_eq!(r.cutlery_flips, 0, "{r:?}");
    }

    #[test]
    fn procrustes_recovers_a_rigid_motion() {
        let src = vec![[0.0, 0.0], [10.0, 0.0], [0.0, 5.0], [3.0, 7.0]];
        let dst: Vec<[f64; 2]> = src.iter().map(|p| rotate(*p, 0.7, [4.0, -2.0])).collect();
        let (theta, t) = procrustes(&src, &dst);
        assert!((theta - 0.7).abs() < 1e-12);
        assert!((t[0] - 4.0).abs() < 1e-12 && (t[1] + 2.0).abs() < 1e-12);
    }
}
