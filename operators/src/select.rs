//! Image selection and object matching [III-D]: drop generated candidates with the wrong
//! number of objects or with movable objects overlapping, match real to generated objects
//! by a match score (the cosine similarity of their embeddings, with the nouns, sizes and
//! shapes as [`MatchWeights`] says) with the Hungarian algorithm, and keep the candidate
//! with the best total score. Every decision is part of the result.

use crate::describe::{DescribeError, Describer, cosine};
use crate::segment::{self, Hint};
use crate::segmenter::{SegmentError, Segmenter};
use crate::variant::Filtering;
use dallebot_types::Mask;
use image::RgbImage;
use pathfinding::prelude::{Matrix, kuhn_munkres};
use serde::{Deserialize, Serialize};

/// An object as selection sees it: where it is, whether it may move, what it looks like.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Seen {
    pub mask: Mask,
    pub noun: String,
    pub movable: bool,
    /// Put at its goal in an earlier step of the auto-regressive variant: kept where it is,
    /// and an obstacle for what is placed next.
    pub placed: bool,
    pub embedding: Vec<f32>,
}

impl Seen {
    /// Whether the generator must keep it where it is: a stationary object, or one placed.
    pub fn kept(&self) -> bool {
        !self.movable || self.placed
    }
}

/// Why a candidate was not used.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rejection {
    WrongCount { expected: usize, found: usize },
    Overlap { a: usize, b: usize },
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rejection::WrongCount { expected, found } => {
                let s = if *found == 1 { "" } else { "s" };
                write!(f, "{found} object{s} found where the scene has {expected}")
            }
            Rejection::Overlap { a, b } => write!(f, "objects {a} and {b} overlap"),
        }
    }
}

/// The verdict on one candidate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    pub candidate: usize,
    pub found: usize,
    pub rejected: Option<Rejection>,
    /// Match scores ([`MatchWeights`]), real object i (row) against generated object j
    /// (column).
    pub similarity: Vec<Vec<f32>>,
    /// For each real object, its generated match (when matched).
    pub matches: Vec<Option<usize>>,
    /// Mean similarity of the matches.
    pub score: f32,
}

/// All verdicts and the chosen candidate, if any passed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    pub verdicts: Vec<Verdict>,
    /// The passing candidate of highest similarity (under `FirstImage`, the first).
    pub chosen: Option<usize>,
}

/// Which passing candidate of a batch is taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pick {
    /// The one of highest similarity, once the whole batch is in (the paper's).
    Best,
    /// The first in batch order: known as soon as it and the candidates before it are.
    First,
}

impl std::str::FromStr for Pick {
    type Err = String;

    fn from_str(s: &str) -> Result<Pick, String> {
        match s {
            "best" => Ok(Pick::Best),
            "first" => Ok(Pick::First),
            other => Err(format!("unknown pick `{other}`: use best or first")),
        }
    }
}

impl Selection {
    /// The candidate `pick` takes, if any passed.
    pub fn picked(&self, pick: Pick) -> Option<usize> {
        match pick {
            Pick::Best => self.chosen,
            Pick::First => self
                .verdicts
                .iter()
                .find(|v| v.rejected.is_none())
                .map(|v| v.candidate),
        }
    }
}

/// Similarities scaled to integers for the assignment solver (it needs a total order).
const SCALE: f32 = 1_000_000.0;

/// The assignment maximising total similarity; `rows[i]` is the column of row i, if any.
/// Rectangular matrices are handled: the shorter side is matched completely.
pub fn hungarian(similarity: &[Vec<f32>]) -> Vec<Option<usize>> {
    let rows = similarity.len();
    let cols = similarity.first().map_or(0, |r| r.len());
    if rows == 0 || cols == 0 {
        return vec![None; rows];
    }
    let weight = |i: usize, j: usize| (similarity[i][j] * SCALE).round() as i64;
    if rows <= cols {
        let m = Matrix::from_fn(rows, cols, |(i, j)| weight(i, j));
        let (_, assign) = kuhn_munkres(&m);
        assign.into_iter().map(Some).collect()
    } else {
        let m = Matrix::from_fn(cols, rows, |(j, i)| weight(i, j));
        let (_, assign) = kuhn_munkres(&m);
        let mut out = vec![None; rows];
        for (j, i) in assign.into_iter().enumerate() {
            out[i] = Some(j);
        }
        out
    }
}

/// Share of the smaller object that may lie inside the other's convex hull before the two
/// count as overlapping. Convex objects in contact (fruit heaped together, a knife against a
/// plate's rim) have none; a spoon laid across a mug and cut by the segmenter into a bowl and
/// a mug-with-a-handle had 1.1 %. An object nestled in another's curve (an apple in a
/// banana's) counts as overlapping: that is the price of catching the first case.
pub const OCCLUSION: f64 = 0.005;

/// Whether two instances overlap: they share pixels, or one lies in a bite out of the other's
/// outline (what an occluding object leaves), measured against the convex hulls. Objects that
/// only touch (fruit heaped together, a knife against a plate) do not overlap.
pub fn overlapping(a: &Mask, b: &Mask) -> bool {
    let (ax0, ay0, ax1, ay1) = a.bbox();
    let (bx0, by0, bx1, by1) = b.bbox();
    if ax1 <= bx0 || bx1 <= ax0 || ay1 <= by0 || by1 <= ay0 {
        return false;
    }
    a.overlap(b) > 0 || occlusion(a, b) > OCCLUSION
}

/// How much of two instances lies inside the other's convex hull, as a share of the smaller.
pub fn occlusion(a: &Mask, b: &Mask) -> f64 {
    let inside = |m: &Mask, hull: &[(f64, f64)]| m.pixels().filter(|&p| in_hull(hull, p)).count();
    let intruding = inside(a, &hull(b)) + inside(b, &hull(a));
    intruding as f64 / a.area().min(b.area()).max(1) as f64
}

/// The convex hull of a mask's pixel corners, counter-clockwise in image coordinates.
fn hull(m: &Mask) -> Vec<(f64, f64)> {
    use imageproc::point::Point;
    let corners: Vec<Point<i64>> = m
        .boundary()
        .into_iter()
        .flat_map(|(u, v)| {
            let (u, v) = (u as i64, v as i64);
            [(u, v), (u + 1, v), (u, v + 1), (u + 1, v + 1)].map(|(x, y)| Point::new(x, y))
        })
        .collect();
    imageproc::geometry::convex_hull(corners)
        .into_iter()
        .map(|p| (p.x as f64, p.y as f64))
        .collect()
}

/// Whether the centre of pixel `p` lies strictly inside the convex polygon `hull`.
fn in_hull(hull: &[(f64, f64)], p: (u32, u32)) -> bool {
    let (x, y) = (p.0 as f64 + 0.5, p.1 as f64 + 0.5);
    let n = hull.len();
    if n < 3 {
        return false;
    }
    let side = |k: usize| {
        let (a, b) = (hull[k], hull[(k + 1) % n]);
        (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0)
    };
    let first = side(0);
    (0..n).all(|k| side(k) * first > 0.0)
}

/// How the match score weighs its terms. Each term is in [0, 1] except the cosine, in
/// [-1, 1]; the score is their weighted mean. The defaults were measured with `dallebot eval
/// selection` (README): with MobileNetV2's embeddings on 40 synthetic scenes the cosine alone
/// matched 118 of 126 objects to their twin's class, with the nouns 122, with the nouns,
/// sizes and shapes 124; the classical describer stays at 334 of 334 on 100 scenes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MatchWeights {
    /// Cosine similarity of the embeddings.
    pub embedding: f32,
    /// Agreement of the nouns: 1 alike, 0 different, 0.5 when either is unknown.
    pub noun: f32,
    /// Ratio of the smaller to the larger linear size (square root of the area), the
    /// candidate's overall scale taken out (a generator draws the whole scene larger or
    /// smaller; the layout corrects that, and it says nothing of which object is which).
    pub size: f32,
    /// Agreement of elongation (minor over major spread): 1 - the difference.
    pub shape: f32,
}

impl Default for MatchWeights {
    fn default() -> Self {
        MatchWeights {
            embedding: 1.0,
            noun: 0.5,
            size: 0.25,
            shape: 0.25,
        }
    }
}

/// What the score compares of one object, computed once.
struct Traits<'a> {
    seen: &'a Seen,
    size: f32,
    elongation: f32,
}

impl<'a> Traits<'a> {
    fn of(seen: &'a Seen) -> Self {
        let (_, major, minor) = seen.mask.principal_axes();
        Traits {
            seen,
            size: (seen.mask.area() as f32).sqrt(),
            elongation: if major > 0.0 {
                (minor / major) as f32
            } else {
                1.0
            },
        }
    }
}

/// The linear scale of a candidate's objects against the real ones, from their total areas.
fn overall_scale(real: &[Traits], generated: &[Traits]) -> f32 {
    let total = |t: &[Traits]| t.iter().map(|o| o.size * o.size).sum::<f32>();
    let (r, g) = (total(real), total(generated));
    if r > 0.0 && g > 0.0 {
        (g / r).sqrt()
    } else {
        1.0
    }
}

/// The match score of a real and a generated object under `w`, the candidate being drawn at
/// `scale` of the real scene.
fn match_score(r: &Traits, g: &Traits, scale: f32, w: &MatchWeights) -> f32 {
    let mut total = w.embedding * cosine(&r.seen.embedding, &g.seen.embedding);
    let unknown = crate::vocabulary::UNKNOWN;
    if w.noun != 0.0 {
        let (a, b) = (&r.seen.noun, &g.seen.noun);
        let agree = if a == unknown || b == unknown {
            0.5
        } else {
            (a == b) as u8 as f32
        };
        total += w.noun * agree;
    }
    if w.size != 0.0 {
        let (a, b) = ((r.size * scale).max(1.0), g.size.max(1.0));
        total += w.size * a.min(b) / a.max(b);
    }
    total += w.shape * (1.0 - (r.elongation - g.elongation).abs());
    let sum = w.embedding + w.noun + w.size + w.shape;
    if sum > 0.0 { total / sum } else { 0.0 }
}

/// Judges every candidate against the real objects and chooses the best.
pub fn select(
    real: &[Seen],
    candidates: &[Vec<Seen>],
    weights: &MatchWeights,
    filtering: Filtering,
) -> Selection {
    let mut verdicts = Vec::new();
    let real_traits: Vec<Traits> = real.iter().map(Traits::of).collect();
    for (c, generated) in candidates.iter().enumerate() {
        let traits: Vec<Traits> = generated.iter().map(Traits::of).collect();
        let scale = overall_scale(&real_traits, &traits);
        let similarity: Vec<Vec<f32>> = real_traits
            .iter()
            .map(|r| {
                traits
                    .iter()
                    .map(|g| match_score(r, g, scale, weights))
                    .collect()
            })
            .collect();
        let mut rejected = None;
        if generated.len() != real.len() && filtering == Filtering::Full {
            rejected = Some(Rejection::WrongCount {
                expected: real.len(),
                found: generated.len(),
            });
        } else if filtering != Filtering::FirstImage {
            'pairs: for a in 0..generated.len() {
                for b in a + 1..generated.len() {
                    if generated[a].movable
                        && generated[b].movable
                        && overlapping(&generated[a].mask, &generated[b].mask)
                    {
                        rejected = Some(Rejection::Overlap { a, b });
                        break 'pairs;
                    }
                }
            }
        }
        let matches = if rejected.is_none() {
            hungarian(&similarity)
        } else {
            vec![None; real.len()]
        };
        let matched: Vec<f32> = matches
            .iter()
            .enumerate()
            .filter_map(|(i, m)| m.map(|j| similarity[i][j]))
            .collect();
        let score = if matched.is_empty() {
            0.0
        } else {
            matched.iter().sum::<f32>() / matched.len() as f32
        };
        verdicts.push(Verdict {
            candidate: c,
            found: generated.len(),
            rejected,
            similarity,
            matches,
            score,
        });
    }
    if filtering == Filtering::FirstImage {
        let chosen = (!verdicts.is_empty()).then_some(0);
        return Selection { verdicts, chosen };
    }
    // Best total similarity; the earliest candidate wins a tie.
    let chosen = verdicts
        .iter()
        .filter(|v| v.rejected.is_none())
        .fold(None::<&Verdict>, |best, v| match best {
            Some(b) if b.score >= v.score => Some(b),
            _ => Some(v),
        })
        .map(|v| v.candidate);
    Selection { verdicts, chosen }
}

/// Seen objects of an image: described by `describer`, and movable unless their noun is one
/// of `stationary`.
pub fn seen_objects(
    describer: &dyn Describer,
    img: &RgbImage,
    objects: &[(Mask, Option<Hint>)],
    stationary: &[String],
) -> Result<Vec<Seen>, DescribeError> {
    objects
        .iter()
        .map(|(m, hint)| {
            let desc = describer.describe_hinted(img, m, hint.as_ref())?;
            let movable = !stationary.contains(&desc.noun);
            Ok(Seen {
                mask: m.clone(),
                noun: desc.noun,
                movable,
                placed: false,
                embedding: desc.embedding,
            })
        })
        .collect()
}

/// Why a candidate's objects could not be seen.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    #[error(transparent)]
    Segment(#[from] SegmentError),
    #[error(transparent)]
    Describe(#[from] DescribeError),
}

/// The perception of the real scene, applied alike to every generated candidate.
#[derive(Clone, Copy)]
pub struct Perception<'a> {
    pub segmenter: &'a dyn Segmenter,
    pub describer: &'a dyn Describer,
}

/// The objects of a generated candidate: segmented, the kept stationary objects taken apart
/// from what was placed on them, and described, as the real objects were.
pub fn candidate_objects(
    perception: Perception,
    image: &RgbImage,
    initial: &RgbImage,
    kept: &[&Mask],
    stationary: &[String],
) -> Result<Vec<Seen>, PerceptionError> {
    let seg = perception.segmenter.segment(image)?;
    let min_area = segment::Params::default().min_area;
    let objects = segment::split_kept(&seg, image, initial, kept, min_area);
    Ok(seen_objects(
        perception.describer,
        image,
        &objects,
        stationary,
    )?)
}

/// [`candidate_objects`] of every candidate, in candidate order, each on a thread of its
/// own (the results do not depend on it).
pub fn candidates_objects(
    perception: Perception,
    images: &[RgbImage],
    initial: &RgbImage,
    kept: &[&Mask],
    stationary: &[String],
) -> Result<Vec<Vec<Seen>>, PerceptionError> {
    std::thread::scope(|s| {
        let running: Vec<_> = images
            .iter()
            .map(|img| {
                s.spawn(move || candidate_objects(perception, img, initial, kept, stationary))
            })
            .collect();
        running
            .into_iter()
            .map(|h| h.join().expect("a candidate's analysis panicked"))
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hungarian_beats_greedy_and_handles_rectangles() {
        // Greedy takes (0,0)=0.9 then (1,1)=0.1: total 1.0; optimal is 0.8 + 0.7 = 1.5.
        let s = vec![vec![0.9, 0.8], vec![0.7, 0.1]];
        assert_eq!(hungarian(&s), vec![Some(1), Some(0)]);
        let wide = vec![vec![0.1, 0.2, 0.9]];
        assert_eq!(hungarian(&wide), vec![Some(2)]);
        let tall = vec![vec![0.1], vec![0.9], vec![0.3]];
        assert_eq!(hungarian(&tall), vec![None, Some(0), None]);
        assert_eq!(hungarian(&[]), Vec::<Option<usize>>::new());
    }

    fn seen(x: u32, emb: [f32; 2]) -> Seen {
        Seen {
            mask: Mask::from_box(x, 10, 10, 10, |_, _| true),
            noun: "thing".into(),
            movable: true,
            placed: false,
            embedding: emb.to_vec(),
        }
    }

    #[test]
    fn wrong_counts_and_overlaps_are_rejected_with_reasons() {
        let real = vec![seen(0, [1.0, 0.0]), seen(40, [0.0, 1.0])];
        let good = vec![seen(60, [0.1, 1.0]), seen(20, [1.0, 0.1])];
        let missing = vec![seen(60, [0.0, 1.0])];
        let overlapping = vec![seen(60, [0.0, 1.0]), seen(65, [1.0, 0.0])];
        let worse = vec![seen(60, [1.0, 1.0]), seen(20, [1.0, 0.9])];
        let s = select(
            &real,
            &[missing, overlapping, worse, good],
            &MatchWeights::default(),
            Filtering::Full,
        );
        assert_eq!(
            s.verdicts[0].rejected,
            Some(Rejection::WrongCount {
                expected: 2,
                found: 1
            })
        );
        assert_eq!(
            s.verdicts[1].rejected,
            Some(Rejection::Overlap { a: 0, b: 1 })
        );
        assert_eq!(s.chosen, Some(3));
        assert_eq!(s.verdicts[3].matches, vec![Some(1), Some(0)]);
        assert!(s.verdicts[3].score > s.verdicts[2].score);
    }

    fn disc(cx: f64, cy: f64, r: f64, except: Option<(f64, f64, f64)>) -> Mask {
        Mask::from_fn(200, 120, |u, v| {
            let (x, y) = (u as f64 + 0.5, v as f64 + 0.5);
            let bitten = except.is_some_and(|(ex, ey, er)| (x - ex).hypot(y - ey) < er);
            (x - cx).hypot(y - cy) < r && !bitten
        })
        .unwrap()
    }

    #[test]
    fn nouns_sizes_and_shapes_weigh_in_when_asked() {
        let mut fork = seen(0, [1.0, 0.0]);
        fork.noun = "fork".into();
        fork.mask = Mask::from_box(0, 0, 60, 8, |_, _| true);
        let mut plate = seen(0, [0.9, 0.1]);
        plate.noun = "plate".into();
        plate.mask = Mask::from_box(0, 0, 50, 50, |_, _| true);
        let mut twin = seen(0, [0.95, 0.05]);
        twin.noun = "fork".into();
        twin.mask = Mask::from_box(0, 0, 58, 8, |_, _| true);
        let (f, p, t) = (Traits::of(&fork), Traits::of(&plate), Traits::of(&twin));
        let cosine_only = MatchWeights {
            embedding: 1.0,
            noun: 0.0,
            size: 0.0,
            shape: 0.0,
        };
        assert_eq!(
            match_score(&f, &t, 1.0, &cosine_only),
            cosine(&fork.embedding, &twin.embedding)
        );
        let all = MatchWeights {
            embedding: 1.0,
            noun: 1.0,
            size: 1.0,
            shape: 1.0,
        };
        // The cosine alone barely prefers the fork; nouns, size and shape decide.
        let margin = |w: &MatchWeights| match_score(&f, &t, 1.0, w) - match_score(&p, &t, 1.0, w);
        assert!(
            margin(&all) > 3.0 * margin(&cosine_only),
            "{} {}",
            margin(&all),
            margin(&cosine_only)
        );
        let mut unknown = plate.clone();
        unknown.noun = crate::vocabulary::UNKNOWN.into();
        let noun_only = MatchWeights {
            embedding: 0.0,
            noun: 1.0,
            size: 0.0,
            shape: 0.0,
        };
        assert_eq!(match_score(&Traits::of(&unknown), &t, 1.0, &noun_only), 0.5);
        assert_eq!(match_score(&p, &t, 1.0, &noun_only), 0.0);
    }

    #[test]
    fn a_candidate_drawn_smaller_scores_as_one_drawn_at_the_real_size() {
        let at = |x: u32, side: u32, emb: [f32; 2]| {
            let mut s = seen(x, emb);
            s.mask = Mask::from_box(x, 10, side, side / 2, |_, _| true);
            s
        };
        let real = vec![at(0, 40, [1.0, 0.0]), at(60, 20, [0.0, 1.0])];
        let same = vec![at(100, 40, [1.0, 0.0]), at(160, 20, [0.0, 1.0])];
        let smaller = vec![at(100, 30, [1.0, 0.0]), at(160, 15, [0.0, 1.0])];
        let s = select(
            &real,
            &[same, smaller],
            &MatchWeights::default(),
            Filtering::Full,
        );
        let (a, b) = (s.verdicts[0].score, s.verdicts[1].score);
        assert!((a - b).abs() < 0.01, "{a} {b}");
        assert_eq!(s.verdicts[1].matches, vec![Some(0), Some(1)]);
    }

    #[test]
    fn touching_is_not_overlapping_but_occluding_is() {
        // Two apples heaped together: their masks touch along a column of pixels.
        let a = disc(50.0, 60.0, 30.0, None);
        let b = disc(110.0, 60.0, 30.5, Some((50.0, 60.0, 30.0)));
        assert!(a.dilate(1, 200, 120).overlap(&b) > 0, "they touch");
        assert!(!overlapping(&a, &b));
        // A knife lying against a plate's rim.
        let plate = disc(60.0, 60.0, 40.0, None);
        let knife = Mask::from_box(100, 30, 8, 60, |_, _| true);
        assert!(!overlapping(&plate, &knife));
        // A mug standing on the plate hides a bite of it.
        let mug = disc(90.0, 60.0, 20.0, None);
        let under = disc(60.0, 60.0, 40.0, Some((90.0, 60.0, 20.0)));
        assert!(overlapping(&under, &mug) && overlapping(&mug, &under));
        // Shared pixels always overlap.
        assert!(overlapping(&a, &disc(70.0, 60.0, 20.0, None)));
    }

    #[test]
    fn touching_twins_pass_selection() {
        let real = vec![seen(0, [1.0, 0.0]), seen(40, [0.0, 1.0])];
        let mut left = seen(20, [1.0, 0.1]);
        let mut right = seen(30, [0.1, 1.0]);
        left.mask = disc(50.0, 60.0, 30.0, None);
        right.mask = disc(110.0, 60.0, 30.5, Some((50.0, 60.0, 30.0)));
        let s = select(
            &real,
            &[vec![left, right]],
            &MatchWeights::default(),
            Filtering::Full,
        );
        assert_eq!(s.verdicts[0].rejected, None);
        assert_eq!(s.chosen, Some(0));
    }

    #[test]
    fn nothing_is_chosen_when_every_candidate_fails() {
        let real = vec![seen(0, [1.0, 0.0])];
        let s = select(
            &real,
            &[vec![], vec![seen(0, [1.0, 0.0]), seen(50, [1.0, 0.0])]],
            &MatchWeights::default(),
            Filtering::Full,
        );
        assert_eq!(s.chosen, None);
        assert!(s.verdicts.iter().all(|v| v.rejected.is_some()));
    }

    #[test]
    fn the_variants_filter_less() {
        let real = vec![seen(0, [1.0, 0.0]), seen(40, [0.0, 1.0])];
        let missing = vec![seen(60, [0.0, 1.0])];
        let overlapping = vec![seen(60, [0.0, 1.0]), seen(65, [1.0, 0.0])];
        let good = vec![seen(60, [0.1, 1.0]), seen(20, [1.0, 0.1])];
        let batch = [missing, overlapping, good];
        let w = MatchWeights::default();
        assert_eq!(select(&real, &batch, &w, Filtering::Full).chosen, Some(2));
        // The auto-regressive variant takes the image that lacks an object (its one object
        // matched) but still refuses overlaps.
        let ar = select(&real, &batch, &w, Filtering::NoCount);
        assert_eq!(ar.verdicts[0].rejected, None);
        assert_eq!(ar.verdicts[0].matches, vec![None, Some(0)]);
        assert!(ar.verdicts[1].rejected.is_some());
        assert_eq!(ar.chosen, Some(2), "the best score still wins");
        // No filtering: the first image, whatever it shows.
        let nf = select(&real, &batch, &w, Filtering::FirstImage);
        assert_eq!(nf.chosen, Some(0));
        assert!(nf.verdicts.iter().all(|v| v.rejected.is_none()));
        assert_eq!(nf.verdicts[1].matches.iter().flatten().count(), 2);
    }

    #[test]
    fn the_first_pick_takes_the_earliest_passing_candidate() {
        let real = vec![seen(0, [1.0, 0.0]), seen(40, [0.0, 1.0])];
        let missing = vec![seen(60, [0.0, 1.0])];
        let fair = vec![seen(60, [0.6, 1.0]), seen(20, [1.0, 0.6])];
        let good = vec![seen(60, [0.1, 1.0]), seen(20, [1.0, 0.1])];
        let w = MatchWeights::default();
        let s = select(&real, &[missing, fair, good], &w, Filtering::Full);
        assert!(s.verdicts[1].score < s.verdicts[2].score);
        assert_eq!(s.picked(Pick::Best), Some(2));
        assert_eq!(s.picked(Pick::First), Some(1));
        let none = select(&real, &[vec![]], &w, Filtering::Full);
        assert_eq!(none.picked(Pick::First), None);
        assert_eq!("first".parse(), Ok(Pick::First));
        assert!(
            "soonest"
                .parse::<Pick>()
                .unwrap_err()
                .contains("best or first")
        );
    }
}
