//! Goal layouts in the image plane: the size-mismatch correction of Section III-E (generated
//! objects are drawn larger or smaller than the real ones, so the arrangement is scaled
//! about its centre by the mean size ratio and any remaining collision is pushed apart), and
//! the paper's zero-shot baselines (Section IV-B): Rand-No-Coll and Geometric.
//!
//! Objects are oriented rectangles (the boxes of their masks along their principal axes),
//! which contain the masks: rectangles that do not overlap mean objects that do not.

use dallebot_types::Mask;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI};

/// An object's footprint at some pose: centre, angle (counter-clockwise as displayed) and
/// half sizes along and across its long axis, pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Footprint {
    pub x: f64,
    pub y: f64,
    pub angle: f64,
    pub half_length: f64,
    pub half_width: f64,
}

impl Footprint {
    fn axes(&self) -> [(f64, f64); 2] {
        let (s, c) = self.angle.sin_cos();
        // y grows downwards in pixels: counter-clockwise as displayed is -y.
        [(c, -s), (s, c)]
    }

    /// Half the extent of the rectangle projected on the unit direction `d`.
    fn radius(&self, d: (f64, f64)) -> f64 {
        let [a, b] = self.axes();
        self.half_length * (a.0 * d.0 + a.1 * d.1).abs()
            + self.half_width * (b.0 * d.0 + b.1 * d.1).abs()
    }

    /// The footprint of a mask: centroid, principal angle, half extents containing every
    /// pixel. A round mask's principal angle is noise, and its square turned by it sticks out
    /// sideways (by 40 % at 45 degrees) between upright neighbours: its square is upright.
    pub fn of(mask: &Mask) -> Footprint {
        let (angle, _, _) = mask.principal_axes();
        let f = Footprint::at_angle(mask, angle);
        if f.round() {
            Footprint::at_angle(mask, 0.0)
        } else {
            f
        }
    }

    /// The rectangle at `angle` about the mask's centroid that contains every pixel.
    fn at_angle(mask: &Mask, angle: f64) -> Footprint {
        let (cu, cv) = mask.centroid();
        let (s, c) = angle.sin_cos();
        let (mut l, mut w) = (0f64, 0f64);
        for (u, v) in mask.pixels() {
            let (x, y) = (u as f64 + 0.5 - cu, -(v as f64 + 0.5 - cv));
            l = l.max((x * c + y * s).abs());
            w = w.max((-x * s + y * c).abs());
        }
        // Half a pixel's diagonal, so the rectangle contains whole pixels.
        Footprint {
            x: cu,
            y: cv,
            angle,
            half_length: l + 0.71,
            half_width: w + 0.71,
        }
    }

    /// Whether the footprint is about as wide as it is long (a plate, a fruit): the square
    /// around a disc, which no turn changes.
    pub fn round(&self) -> bool {
        let (a, b) = (self.half_length, self.half_width);
        a.min(b) >= 0.9 * a.max(b)
    }

    /// The footprint moved as `t` says: its centroid to the goal, turned by the rotation.
    /// A round one keeps its angle: turned, its square would claim more of the table than
    /// the object does (half as much again at 45 degrees), for no change.
    pub fn moved(&self, t: &crate::pose::Transform) -> Footprint {
        Footprint {
            x: t.goal_x,
            y: t.goal_y,
            angle: if self.round() {
                self.angle
            } else {
                self.angle + t.rotation
            },
            ..*self
        }
    }

    /// Axis-aligned half extents.
    pub fn extent(&self) -> (f64, f64) {
        (self.radius((1.0, 0.0)), self.radius((0.0, 1.0)))
    }
}

/// How deep two rectangles interpenetrate, grown by `gap`, along the axis where it is least,
/// or `None` when they are apart.
pub fn penetration(a: &Footprint, b: &Footprint, gap: f64) -> Option<(f64, (f64, f64))> {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let mut best: Option<(f64, (f64, f64))> = None;
    for d in a.axes().into_iter().chain(b.axes()) {
        let dist = dx * d.0 + dy * d.1;
        let depth = a.radius(d) + b.radius(d) + gap - dist.abs();
        if depth <= 0.0 {
            return None;
        }
        let dir = if dist >= 0.0 { d } else { (-d.0, -d.1) };
        if best.is_none_or(|(b, _)| depth < b) {
            best = Some((depth, dir));
        }
    }
    best
}

/// Whether any two footprints overlap (closer than `gap`).
#[cfg(test)]
pub fn any_overlap(f: &[Footprint], gap: f64) -> Option<(usize, usize)> {
    for i in 0..f.len() {
        for j in i + 1..f.len() {
            if penetration(&f[i], &f[j], gap).is_some() {
                return Some((i, j));
            }
        }
    }
    None
}

/// Whether an object that moves overlaps another: two that stay may touch (they are the
/// real scene, where rectangles round objects lying close together often do).
fn moving_overlap(f: &[Footprint], fixed: &[bool], gap: f64) -> bool {
    (0..f.len()).any(|i| {
        (i + 1..f.len())
            .any(|j| !(fixed[i] && fixed[j]) && penetration(&f[i], &f[j], gap).is_some())
    })
}

/// The area objects must stay in: (x0, y0, x1, y1), pixels.
pub type Bounds = (f64, f64, f64, f64);

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LayoutError {
    #[error(
        "the arrangement is {need_w:.0} x {need_h:.0} px but the table has {have_w:.0} x {have_h:.0} px: the objects do not fit without touching"
    )]
    DoesNotFit {
        need_w: f64,
        need_h: f64,
        have_w: f64,
        have_h: f64,
    },
    #[error(
        "the table's free area ({width:.0} x {height:.0} px) has no place where every object lies without touching another: make room on the table, or lower layout.gap"
    )]
    TableFull { width: f64, height: f64 },
}

impl LayoutError {
    /// No room left anywhere on the table (`bounds`) for what must go there.
    fn table_full(bounds: Bounds) -> LayoutError {
        LayoutError::TableFull {
            width: bounds.2 - bounds.0,
            height: bounds.3 - bounds.1,
        }
    }
}

/// Pushes overlapping footprints apart; `fixed[i]` ones never move. Always ends without
/// overlaps (given at least one movable object of each overlapping pair).
pub fn separate(f: &mut [Footprint], fixed: &[bool], gap: f64) {
    for round in 0..10_000 {
        let mut moved = false;
        for i in 0..f.len() {
            for j in i + 1..f.len() {
                let Some((depth, dir)) = penetration(&f[i], &f[j], gap) else {
                    continue;
                };
                // A little more than needed, growing with the rounds, so that it settles.
                let push = depth + 0.5 + round as f64 * 0.01;
                let (wi, wj) = match (fixed[i], fixed[j]) {
                    (true, true) => continue,
                    (true, false) => (0.0, 1.0),
                    (false, true) => (1.0, 0.0),
                    (false, false) => (0.5, 0.5),
                };
                f[i].x -= dir.0 * push * wi;
                f[i].y -= dir.1 * push * wi;
                f[j].x += dir.0 * push * wj;
                f[j].y += dir.1 * push * wj;
                moved = true;
            }
        }
        if !moved {
            return;
        }
    }
}

/// Moves the movable footprints together so that they fit in `bounds`, if their extent
/// allows (a translation changes no distance between them).
fn fit_in(f: &mut [Footprint], fixed: &[bool], bounds: Bounds) -> Result<(), LayoutError> {
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for (k, p) in f.iter().enumerate() {
        if fixed[k] {
            continue;
        }
        let (ex, ey) = p.extent();
        x0 = x0.min(p.x - ex);
        x1 = x1.max(p.x + ex);
        y0 = y0.min(p.y - ey);
        y1 = y1.max(p.y + ey);
    }
    if x0 == f64::MAX {
        return Ok(());
    }
    let (bw, bh) = (bounds.2 - bounds.0, bounds.3 - bounds.1);
    if x1 - x0 > bw || y1 - y0 > bh {
        return Err(LayoutError::DoesNotFit {
            need_w: x1 - x0,
            need_h: y1 - y0,
            have_w: bw,
            have_h: bh,
        });
    }
    // The least shift that brings [lo, hi] inside [b0, b1] (it fits, checked above).
    let shift = |lo: f64, hi: f64, b0: f64, b1: f64| (b0 - lo).max(0.0) + (b1 - hi).min(0.0);
    let sx = shift(x0, x1, bounds.0, bounds.2);
    let sy = shift(y0, y1, bounds.1, bounds.3);
    for (k, p) in f.iter_mut().enumerate() {
        if !fixed[k] {
            p.x += sx;
            p.y += sy;
        }
    }
    Ok(())
}

/// Section III-E: goal footprints of the real objects (their real size at the generated
/// poses) with the arrangement scaled about its centre by `1 / mean(scale)` (the generated
/// objects' size over the real ones'), then collisions pushed apart and the result kept on
/// the table when it fits.
pub fn correct_size_mismatch(
    goals: &[Footprint],
    scales: &[f64],
    fixed: &[bool],
    gap: f64,
    bounds: Bounds,
) -> Result<Vec<Footprint>, LayoutError> {
    let movable: Vec<usize> = (0..goals.len()).filter(|&k| !fixed[k]).collect();
    let mut out = goals.to_vec();
    if !movable.is_empty() {
        let mean_scale = movable.iter().map(|&k| scales[k]).sum::<f64>() / movable.len() as f64;
        let k = 1.0 / mean_scale.max(1e-6);
        let cx = movable.iter().map(|&i| goals[i].x).sum::<f64>() / movable.len() as f64;
        let cy = movable.iter().map(|&i| goals[i].y).sum::<f64>() / movable.len() as f64;
        for &i in &movable {
            out[i].x = cx + (goals[i].x - cx) * k;
            out[i].y = cy + (goals[i].y - cy) * k;
        }
    }
    // Pushing apart may leave the table, moving back onto it may touch a fixed object:
    // alternate until both hold.
    for _ in 0..50 {
        separate(&mut out, fixed, gap);
        fit_in(&mut out, fixed, bounds)?;
        if !moving_overlap(&out, fixed, gap) {
            return Ok(out);
        }
    }
    Err(LayoutError::table_full(bounds))
}

/// DALL-E-Bot-NF: the matched objects as [`correct_size_mismatch`] lays them out, then the
/// real objects the first image had no twin for (`unmatched`) at random poses touching none.
/// `fixed` objects stay; unmatched ones are not obstacles where they lie now, as they move.
pub fn no_filtering(
    goals: &[Footprint],
    scales: &[f64],
    fixed: &[bool],
    unmatched: &[bool],
    gap: f64,
    bounds: Bounds,
    rng: &mut impl Rng,
) -> Result<Vec<Footprint>, LayoutError> {
    let matched: Vec<usize> = (0..goals.len()).filter(|&k| !unmatched[k]).collect();
    let at = |v: &[Footprint]| matched.iter().map(|&k| v[k]).collect::<Vec<_>>();
    let sized = correct_size_mismatch(
        &at(goals),
        &matched.iter().map(|&k| scales[k]).collect::<Vec<_>>(),
        &matched.iter().map(|&k| fixed[k]).collect::<Vec<_>>(),
        gap,
        bounds,
    )?;
    let mut out = goals.to_vec();
    for (f, &k) in sized.into_iter().zip(&matched) {
        out[k] = f;
    }
    let settled: Vec<bool> = unmatched.iter().map(|u| !u).collect();
    random_no_collision(&out, &settled, gap, bounds, rng)
}

/// Rand-No-Coll: each movable object at a random pose in `bounds`, not touching any other.
pub fn random_no_collision(
    objects: &[Footprint],
    fixed: &[bool],
    gap: f64,
    bounds: Bounds,
    rng: &mut impl Rng,
) -> Result<Vec<Footprint>, LayoutError> {
    let mut placed: Vec<usize> = (0..objects.len()).filter(|&k| fixed[k]).collect();
    let mut result = objects.to_vec();
    for (k, o) in objects.iter().enumerate() {
        if fixed[k] {
            continue;
        }
        let mut done = false;
        for _ in 0..2000 {
            let angle = rng.random_range(-PI..PI);
            let mut cand = Footprint { angle, ..*o };
            let (ex, ey) = cand.extent();
            if bounds.2 - bounds.0 < 2.0 * ex || bounds.3 - bounds.1 < 2.0 * ey {
                continue;
            }
            cand.x = rng.random_range(bounds.0 + ex..bounds.2 - ex);
            cand.y = rng.random_range(bounds.1 + ey..bounds.3 - ey);
            if placed
                .iter()
                .all(|&p| penetration(&result[p], &cand, gap).is_none())
            {
                result[k] = cand;
                placed.push(k);
                done = true;
                break;
            }
        }
        if !done {
            return Err(LayoutError::table_full(bounds));
        }
    }
    Ok(result)
}

/// Geometric: the movable objects evenly in a straight line across the table, parallel
/// (long axes upright), in rows when one line is too long.
pub fn geometric(
    objects: &[Footprint],
    fixed: &[bool],
    gap: f64,
    bounds: Bounds,
) -> Result<Vec<Footprint>, LayoutError> {
    let mut out = objects.to_vec();
    let movable: Vec<usize> = (0..objects.len()).filter(|&k| !fixed[k]).collect();
    if movable.is_empty() {
        return Ok(out);
    }
    let (bw, bh) = (bounds.2 - bounds.0, bounds.3 - bounds.1);
    // Upright: the long axis along the image's vertical.
    let widths: Vec<f64> = movable
        .iter()
        .map(|&k| 2.0 * objects[k].half_width)
        .collect();
    let heights: Vec<f64> = movable
        .iter()
        .map(|&k| 2.0 * objects[k].half_length)
        .collect();
    // Rows: fill greedily, then spread each row evenly over the width.
    let mut rows: Vec<Vec<usize>> = vec![Vec::new()];
    let mut used = 0.0;
    for (n, w) in widths.iter().enumerate() {
        if used + w + gap > bw && !rows.last().expect("a row").is_empty() {
            rows.push(Vec::new());
            used = 0.0;
        }
        rows.last_mut().expect("a row").push(n);
        used += w + gap;
    }
    let row_h: Vec<f64> = rows
        .iter()
        .map(|r| r.iter().map(|&n| heights[n]).fold(0.0, f64::max))
        .collect();
    let total_h = row_h.iter().sum::<f64>() + gap * (rows.len() as f64 - 1.0);
    if total_h > bh
        || rows
            .iter()
            .any(|r| r.iter().map(|&n| widths[n] + gap).sum::<f64>() - gap > bw)
    {
        return Err(LayoutError::DoesNotFit {
            need_w: bw,
            need_h: total_h,
            have_w: bw,
            have_h: bh,
        });
    }
    let mut y = bounds.1 + (bh - total_h) / 2.0;
    for (r, row) in rows.iter().enumerate() {
        let row_w: f64 = row.iter().map(|&n| widths[n]).sum();
        let spacing = (bw - row_w) / (row.len() as f64 + 1.0);
        let mut x = bounds.0 + spacing;
        for &n in row {
            let k = movable[n];
            out[k] = Footprint {
                x: x + widths[n] / 2.0,
                y: y + row_h[r] / 2.0,
                angle: FRAC_PI_2,
                ..objects[k]
            };
            x += widths[n] + spacing;
        }
        y += row_h[r] + gap;
    }
    Ok(out)
}

/// Geometric, completing a partial arrangement (paper Section IV-C): each movable object on
/// the line through the centroids of two fixed objects, as close to a fixed object as it can
/// lie without touching one, turned as the fixed object nearest to it. The pair nearest each
/// other gives the line; when the object fits nowhere on it (on the table, touching
/// nothing), the next pair's line is tried. Fewer than two fixed objects: [`geometric`].
pub fn geometric_completion(
    objects: &[Footprint],
    fixed: &[bool],
    gap: f64,
    bounds: Bounds,
) -> Result<Vec<Footprint>, LayoutError> {
    let anchors: Vec<usize> = (0..objects.len()).filter(|&k| fixed[k]).collect();
    if anchors.len() < 2 {
        return geometric(objects, fixed, gap, bounds);
    }
    let mut pairs: Vec<(usize, usize)> = anchors
        .iter()
        .flat_map(|&i| {
            anchors
                .iter()
                .filter(move |&&j| j > i)
                .map(move |&j| (i, j))
        })
        .collect();
    let d = |&(i, j): &(usize, usize)| centre_distance(&objects[i], &objects[j]);
    pairs.sort_by(|p, q| d(p).total_cmp(&d(q)));
    let mut out = objects.to_vec();
    let mut placed = anchors.clone();
    for k in (0..objects.len()).filter(|&k| !fixed[k]) {
        let on_some_line = pairs.iter().find_map(|&(a, b)| {
            let line = (objects[a], objects[b]);
            closest_on_line(&out, &placed, &anchors, k, line, gap, bounds)
        });
        out[k] = on_some_line.ok_or(LayoutError::table_full(bounds))?;
        placed.push(k);
    }
    Ok(out)
}

fn centre_distance(a: &Footprint, b: &Footprint) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

/// Object `k` of `out` on the line through `line`'s two centroids, turned as the anchor
/// nearest it, at the point nearest that anchor where it lies on the table touching none of
/// `placed`; `None` when there is no such point.
fn closest_on_line(
    out: &[Footprint],
    placed: &[usize],
    anchors: &[usize],
    k: usize,
    (oa, ob): (Footprint, Footprint),
    gap: f64,
    bounds: Bounds,
) -> Option<Footprint> {
    let length = centre_distance(&oa, &ob).max(1e-9);
    let dir = ((ob.x - oa.x) / length, (ob.y - oa.y) / length);
    let reach = (bounds.2 - bounds.0).hypot(bounds.3 - bounds.1);
    let mut best: Option<(f64, Footprint)> = None;
    // Every pixel of the line across the table.
    for step in 0..=(2.0 * reach) as usize {
        let t = step as f64 - reach;
        let (x, y) = (oa.x + dir.0 * t, oa.y + dir.1 * t);
        let nearest = anchors
            .iter()
            .map(|&i| out[i])
            .min_by(|p, q| {
                let d = |f: &Footprint| (f.x - x).hypot(f.y - y);
                d(p).total_cmp(&d(q))
            })
            .expect("two anchors at least");
        let cand = Footprint {
            x,
            y,
            angle: nearest.angle,
            ..out[k]
        };
        let (ex, ey) = cand.extent();
        let inside =
            x - ex >= bounds.0 && x + ex <= bounds.2 && y - ey >= bounds.1 && y + ey <= bounds.3;
        let free = placed
            .iter()
            .all(|&p| penetration(&out[p], &cand, gap).is_none());
        let d = centre_distance(&cand, &nearest);
        if inside && free && best.is_none_or(|(b, _)| d < b) {
            best = Some((d, cand));
        }
    }
    best.map(|(_, f)| f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn fp(x: f64, y: f64, angle: f64, l: f64, w: f64) -> Footprint {
        Footprint {
            x,
            y,
            angle,
            half_length: l,
            half_width: w,
        }
    }

    #[test]
    fn penetration_of_rectangles() {
        let a = fp(0.0, 0.0, 0.0, 10.0, 2.0);
        assert!(penetration(&a, &fp(19.0, 0.0, 0.0, 10.0, 2.0), 0.0).is_some());
        assert!(penetration(&a, &fp(21.0, 0.0, 0.0, 10.0, 2.0), 0.0).is_none());
        // Rotated a quarter turn: 10 + 2 apart along x.
        assert!(penetration(&a, &fp(11.5, 0.0, FRAC_PI_2, 10.0, 2.0), 0.0).is_some());
        assert!(penetration(&a, &fp(12.5, 0.0, FRAC_PI_2, 10.0, 2.0), 0.0).is_none());
    }

    /// Property: from any random layout, the corrected one has no overlaps, and fixed
    /// objects stay where they are.
    #[test]
    fn layout_never_creates_an_overlap() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..500 {
            let n = rng.random_range(1..7);
            let goals: Vec<Footprint> = (0..n)
                .map(|_| {
                    let l = rng.random_range(5.0..120.0);
                    fp(
                        rng.random_range(150.0..550.0),
                        rng.random_range(150.0..550.0),
                        rng.random_range(-PI..PI),
                        l,
                        rng.random_range(3.0..l),
                    )
                })
                .collect();
            let scales: Vec<f64> = (0..n).map(|_| rng.random_range(0.8..1.25)).collect();
            let mut fixed: Vec<bool> = (0..n).map(|_| rng.random_bool(0.15)).collect();
            // Fixed objects must not overlap each other (they are the real scene).
            for i in 0..n {
                for j in 0..i {
                    if fixed[i] && fixed[j] && penetration(&goals[i], &goals[j], 2.0).is_some() {
                        fixed[i] = false;
                    }
                }
            }
            match correct_size_mismatch(&goals, &scales, &fixed, 2.0, (0.0, 0.0, 700.0, 700.0)) {
                Ok(out) => {
                    assert_eq!(any_overlap(&out, 2.0 - 1e-9), None, "case {case}");
                    for k in 0..n {
                        if fixed[k] {
                            assert_eq!(out[k], goals[k]);
                        }
                    }
                }
                Err(LayoutError::DoesNotFit { .. } | LayoutError::TableFull { .. }) => {}
            }
        }
    }

    #[test]
    fn objects_that_stay_may_touch() {
        // Two fixed rectangles overlap (a knife against a plate's corner); the movable one
        // is pushed off them and the layout succeeds.
        let goals = vec![
            fp(300.0, 300.0, 0.0, 50.0, 50.0),
            fp(340.0, 300.0, 0.0, 40.0, 5.0),
            fp(310.0, 310.0, 0.0, 20.0, 10.0),
        ];
        let fixed = [true, true, false];
        let out = correct_size_mismatch(&goals, &[1.0; 3], &fixed, 2.0, (0.0, 0.0, 700.0, 700.0))
            .unwrap();
        assert_eq!(&out[..2], &goals[..2]);
        assert!(!moving_overlap(&out, &fixed, 2.0 - 1e-9));
        assert!(penetration(&out[0], &out[2], 2.0 - 1e-9).is_none());
    }

    #[test]
    fn larger_generated_objects_bring_the_real_ones_closer() {
        let goals = vec![
            fp(200.0, 350.0, 0.0, 20.0, 20.0),
            fp(500.0, 350.0, 0.0, 20.0, 20.0),
        ];
        let out = correct_size_mismatch(
            &goals,
            &[1.25, 1.25],
            &[false, false],
            2.0,
            (0.0, 0.0, 700.0, 700.0),
        )
        .unwrap();
        assert!(((out[1].x - out[0].x) - 300.0 / 1.25).abs() < 1e-9);
        assert!(((out[0].x + out[1].x) / 2.0 - 350.0).abs() < 1e-9);
    }

    #[test]
    fn without_filtering_unmatched_objects_go_anywhere_free() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let bounds = (0.0, 0.0, 700.0, 700.0);
        // Two matched objects (one fixed); the third had no twin and lies on the second's
        // goal: it must move, and not onto either.
        let goals = vec![
            fp(200.0, 350.0, 0.0, 20.0, 10.0),
            fp(500.0, 350.0, 0.0, 20.0, 10.0),
            fp(500.0, 350.0, 0.3, 30.0, 10.0),
        ];
        let (fixed, unmatched) = ([true, false, false], [false, false, true]);
        for _ in 0..50 {
            let out =
                no_filtering(&goals, &[1.0; 3], &fixed, &unmatched, 4.0, bounds, &mut rng).unwrap();
            assert_eq!(
                &out[..2],
                &goals[..2],
                "matched at scale 1 stay at their goals"
            );
            assert_eq!(any_overlap(&out, 4.0 - 1e-9), None);
            assert_eq!((out[2].half_length, out[2].half_width), (30.0, 10.0));
        }
    }

    /// A knife and a spoon side by side to the right of a plate, the fork missing: it goes
    /// on the knife-spoon line, touching neither, upright as they are.
    #[test]
    fn a_round_masks_footprint_is_an_upright_square() {
        let disc = Mask::from_box(0, 0, 300, 300, |u, v| {
            (u as f64 - 150.0).hypot(v as f64 - 140.0) <= 100.0
        });
        let f = Footprint::of(&disc);
        assert_eq!(f.angle, 0.0);
        let (ex, ey) = f.extent();
        assert!(
            (ex - 101.0).abs() < 1.5 && (ey - 101.0).abs() < 1.5,
            "{f:?}"
        );
        let bar = Mask::from_box(0, 0, 300, 300, |u, v| {
            (100..200).contains(&u) && (130..150).contains(&v)
        });
        let f = Footprint::of(&bar);
        assert!(!f.round());
        assert!(
            (f.half_length - 50.7).abs() < 1.0 && (f.half_width - 10.7).abs() < 1.0,
            "{f:?}"
        );
    }

    #[test]
    fn a_moved_footprint_turns_unless_it_is_round() {
        let t = crate::pose::Transform {
            goal_x: 100.0,
            goal_y: 50.0,
            rotation: 0.7,
            scale: 1.0,
            fit: 1.0,
            loss: 0.0,
        };
        let knife = fp(0.0, 0.0, 0.2, 100.0, 10.0).moved(&t);
        assert_eq!((knife.x, knife.y, knife.angle), (100.0, 50.0, 0.2 + 0.7));
        let plate = fp(0.0, 0.0, 0.2, 120.0, 118.0).moved(&t);
        assert_eq!((plate.x, plate.y, plate.angle), (100.0, 50.0, 0.2));
        assert_eq!((plate.half_length, plate.half_width), (120.0, 118.0));
    }

    #[test]
    fn geometric_completion_continues_the_row_of_the_nearest_pair() {
        let upright = FRAC_PI_2;
        let objects = vec![
            fp(300.0, 300.0, 0.0, 90.0, 90.0),
            fp(420.0, 300.0, upright, 80.0, 8.0),
            fp(450.0, 300.0, upright, 70.0, 12.0),
            fp(100.0, 600.0, 0.4, 75.0, 10.0),
        ];
        let fixed = [true, true, true, false];
        let out = geometric_completion(&objects, &fixed, 4.0, (0.0, 0.0, 700.0, 700.0)).unwrap();
        assert_eq!(&out[..3], &objects[..3]);
        let fork = out[3];
        assert!((fork.y - 300.0).abs() < 1e-9, "on the line: {fork:?}");
        assert_eq!(fork.angle, upright, "as the nearest fixed object");
        assert_eq!(any_overlap(&out, 4.0 - 1e-9), None);
        // As close as it can be: beyond the spoon, touching nothing, within a pixel.
        let closest = 450.0 + 12.0 + 4.0 + 10.0;
        assert!((fork.x - closest).abs() <= 1.0, "{fork:?}");
        // One fixed object only: the plain line-up.
        let one = [true, false, false, false];
        assert_eq!(
            geometric_completion(&objects, &one, 4.0, (0.0, 0.0, 700.0, 700.0)),
            geometric(&objects, &one, 4.0, (0.0, 0.0, 700.0, 700.0))
        );
    }

    /// The nearest pair's line runs along the table's edge, where the plate does not fit:
    /// the next pair's line takes it.
    #[test]
    fn geometric_completion_tries_the_next_pair_when_the_object_fits_nowhere_on_the_line() {
        let upright = FRAC_PI_2;
        let objects = vec![
            // Knife and spoon near the bottom edge, a fork far up the left.
            fp(420.0, 660.0, upright, 30.0, 8.0),
            fp(450.0, 660.0, upright, 30.0, 12.0),
            fp(100.0, 200.0, upright, 80.0, 10.0),
            // The plate, lying elsewhere.
            fp(300.0, 300.0, 0.0, 90.0, 90.0),
        ];
        let fixed = [true, true, true, false];
        let bounds = (0.0, 0.0, 700.0, 700.0);
        let out = geometric_completion(&objects, &fixed, 4.0, bounds).unwrap();
        let plate = out[3];
        // Not on the knife-spoon line (y = 660: it would leave the table) ...
        assert!(plate.y + 90.0 <= 700.0, "{plate:?}");
        // ... but on the knife-fork line, the next pair nearest each other.
        let (a, b) = (objects[0], objects[2]);
        let cross = (b.x - a.x) * (plate.y - a.y) - (b.y - a.y) * (plate.x - a.x);
        assert!(cross.abs() / centre_distance(&a, &b) < 1.0, "{plate:?}");
        assert_eq!(any_overlap(&out, 4.0 - 1e-9), None);
        // A table too small for it anywhere is an error that says what to do.
        let tiny = geometric_completion(&objects, &fixed, 4.0, (0.0, 0.0, 700.0, 170.0));
        let e = tiny.unwrap_err().to_string();
        assert!(
            e.contains("no place where every object lies without touching")
                && e.contains("layout.gap"),
            "{e}"
        );
    }

    #[test]
    fn baselines_place_without_collisions_inside_the_table() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let objs: Vec<Footprint> = (0..5)
            .map(|k| fp(100.0 + 50.0 * k as f64, 300.0, 0.3, 40.0, 10.0 + k as f64))
            .collect();
        let fixed = vec![false; 5];
        let bounds = (20.0, 20.0, 680.0, 680.0);
        for out in [
            random_no_collision(&objs, &fixed, 4.0, bounds, &mut rng).unwrap(),
            geometric(&objs, &fixed, 4.0, bounds).unwrap(),
        ] {
            assert_eq!(any_overlap(&out, 4.0 - 1e-9), None);
            for f in &out {
                let (ex, ey) = f.extent();
                assert!(f.x - ex >= bounds.0 - 1e-9 && f.x + ex <= bounds.2 + 1e-9);
                assert!(f.y - ey >= bounds.1 - 1e-9 && f.y + ey <= bounds.3 + 1e-9);
            }
        }
        let g = geometric(&objs, &fixed, 4.0, bounds).unwrap();
        assert!(
            g.iter().all(|f| (f.angle - FRAC_PI_2).abs() < 1e-12),
            "parallel"
        );
        assert!(
            g.windows(2).all(|w| (w[0].y - w[1].y).abs() < 1e-9),
            "in one line"
        );
        let gaps: Vec<f64> = g
            .windows(2)
            .map(|w| (w[1].x - w[1].half_width) - (w[0].x + w[0].half_width))
            .collect();
        assert!(
            gaps.windows(2).all(|p| (p[0] - p[1]).abs() < 1e-9),
            "evenly: {gaps:?}"
        );
    }
}
