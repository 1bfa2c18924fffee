//! Goal image generation [III-C] behind the [`Imaginer`] trait. The `procedural` backend is
//! an offline stand-in for a diffusion model, not one: it draws human-like arrangements of
//! the prompted objects as different-looking instances (the scene synthesiser's generated
//! style) — a place setting (fork left of the plate, knife and spoon right, parallel, or the
//! left-handed mirror), a desk (keyboard centred, mouse right, mug near), fruit in the
//! basket, a neat line or grid for anything else — into the inpainting mask's editable
//! pixels, leaving every kept pixel as it was. At a configurable rate it also makes the
//! mistakes diffusion models make (a missing or an extra object, two objects overlapping),
//! so that selection's filters are exercised.

use crate::layout::Footprint;
use crate::prompt::InpaintMask;
use dallebot_scene::Class;
use dallebot_scene::instance::{Instance, Style};
use dallebot_types::{Mask, Pose2};
use image::RgbImage;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

/// What the procedural generator draws: the request in the synthesiser's classes.
pub struct Drawing<'a> {
    pub prompt: &'a str,
    /// The initial image and which of its pixels may change.
    pub initial: &'a RgbImage,
    pub mask: &'a InpaintMask,
    /// The movable objects to draw (by class), and the stationary ones where they are.
    pub movable: &'a [Class],
    /// Where the movable objects are now (erased from the table before drawing).
    pub movable_masks: &'a [&'a Mask],
    pub stationary: &'a [(Class, &'a Mask)],
    /// Metres per pixel at the table (to draw objects at their size).
    pub metres_per_pixel: f64,
    pub count: usize,
}

/// A generated goal image, with what the generator knows it did (for reports and
/// evaluation; selection never reads it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub arrangement: String,
    pub injected_failure: Option<String>,
    /// What was drawn where: class and centre (pixels).
    pub drawn: Vec<(Class, f64, f64)>,
    #[serde(skip)]
    pub image: RgbImage,
}

/// An object of the scene, as the generator is told of it.
pub struct Object<'a> {
    pub noun: &'a str,
    pub mask: &'a Mask,
    /// False for the stationary ones, which stay where they are.
    pub movable: bool,
}

/// What a generator is asked for: the prompt, the initial image and which of its pixels
/// may change, and the objects (by noun: a generator knows no synthesiser's classes).
pub struct Request<'a> {
    pub prompt: &'a str,
    pub initial: &'a RgbImage,
    pub mask: &'a InpaintMask,
    pub objects: &'a [Object<'a>],
    /// Metres per pixel at the table (to draw objects at their size).
    pub metres_per_pixel: f64,
    pub count: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum ImagineError {
    #[error(transparent)]
    Service(#[from] dallebot_services::ServiceError),
    #[error("{0}")]
    Files(String),
}

/// Candidates `first..first + candidates.len()` of a batch of `of`.
pub struct Part {
    pub first: usize,
    pub of: usize,
    pub candidates: Vec<Candidate>,
    /// What the run had cost when they arrived.
    pub cost: Option<crate::messages::Cost>,
}

/// A source of goal images.
pub trait Imaginer {
    fn imagine(
        &mut self,
        request: &Request,
        rng: &mut dyn rand::RngCore,
    ) -> Result<Vec<Candidate>, ImagineError>;

    /// Whether it may be asked again after its last batch failed selection (`rejected`:
    /// each candidate and why); a source that cannot draw again says so.
    fn again(&self, rejected: &[(usize, String)]) -> Result<(), ImagineError> {
        let _ = rejected;
        Ok(())
    }

    /// The batch as it arrives, each [`Part`] in the order the parts come. One part of
    /// everything unless the source draws in parts.
    fn imagine_each(
        &mut self,
        request: &Request,
        rng: &mut dyn rand::RngCore,
        arrived: &mut dyn FnMut(Part),
    ) -> Result<(), ImagineError> {
        let candidates = self.imagine(request, rng)?;
        arrived(Part {
            first: 0,
            of: candidates.len(),
            candidates,
            cost: self.cost(),
        });
        Ok(())
    }

    /// The generator's name in the report.
    fn name(&self) -> String;

    /// What a paid service has cost the run so far.
    fn cost(&self) -> Option<crate::messages::Cost> {
        None
    }
}

/// Draws the objects it knows (the synthesiser's) and erases every movable one; refusing a
/// scene with objects it cannot draw is its caller's choice.
impl Imaginer for Procedural {
    fn imagine(
        &mut self,
        req: &Request,
        rng: &mut dyn rand::RngCore,
    ) -> Result<Vec<Candidate>, ImagineError> {
        let class = |o: &Object| Class::from_noun(o.noun);
        let movable: Vec<Class> = req
            .objects
            .iter()
            .filter(|o| o.movable)
            .filter_map(class)
            .collect();
        let movable_masks: Vec<&Mask> = req
            .objects
            .iter()
            .filter(|o| o.movable)
            .map(|o| o.mask)
            .collect();
        let stationary: Vec<(Class, &Mask)> = req
            .objects
            .iter()
            .filter(|o| !o.movable)
            .filter_map(|o| class(o).map(|c| (c, o.mask)))
            .collect();
        let drawing = Drawing {
            prompt: req.prompt,
            initial: req.initial,
            mask: req.mask,
            movable: &movable,
            movable_masks: &movable_masks,
            stationary: &stationary,
            metres_per_pixel: req.metres_per_pixel,
            count: req.count,
        };
        Ok(self.draw_batch(&drawing, rng))
    }

    fn name(&self) -> String {
        "procedural (offline)".into()
    }
}

/// A generator service's batch: the request's seed from the run's generator, so that a
/// rerun asks the same and finds it in the cache.
impl Imaginer for dallebot_services::Generations {
    fn imagine(
        &mut self,
        req: &Request,
        rng: &mut dyn rand::RngCore,
    ) -> Result<Vec<Candidate>, ImagineError> {
        let mut parts = Vec::new();
        self.imagine_each(req, rng, &mut |part| parts.push(part))?;
        parts.sort_by_key(|p| p.first);
        Ok(parts.into_iter().flat_map(|p| p.candidates).collect())
    }

    /// Each request's candidates as the service answers it.
    fn imagine_each(
        &mut self,
        req: &Request,
        rng: &mut dyn rand::RngCore,
        arrived: &mut dyn FnMut(Part),
    ) -> Result<(), ImagineError> {
        let m = req.mask;
        let editable = image::GrayImage::from_fn(m.width, m.height, |u, v| {
            image::Luma([if m.editable(u, v) { 255 } else { 0 }])
        });
        let seed = rng.next_u64();
        let start = std::time::Instant::now();
        let (mut images, mut cached) = (0, 0);
        let max_images = self.max_images;
        let out = self.batch_each(
            req.prompt,
            req.initial,
            &editable,
            req.count,
            seed,
            &mut |first, of, part, counters| {
                images += part.len();
                cached += part.iter().filter(|g| g.cached).count();
                arrived(Part {
                    first,
                    of,
                    candidates: part.into_iter().map(service_candidate).collect(),
                    cost: Some(cost(counters, max_images)),
                });
            },
        );
        // What the run costs so far, also when the batch failed.
        let c = self.counters;
        eprintln!(
            "imagine: {}: {images} images in {:.1} s ({cached} from the cache); this run asked for {} of at most {}, {} failed",
            self.name(),
            start.elapsed().as_secs_f64(),
            c.requested,
            self.max_images,
            c.failed
        );
        Ok(out?)
    }

    fn name(&self) -> String {
        format!("{} {}", self.generator.service(), self.generator.model())
    }

    fn cost(&self) -> Option<crate::messages::Cost> {
        Some(cost(&self.counters, self.max_images))
    }
}

fn cost(c: &dallebot_services::Counters, limit: usize) -> crate::messages::Cost {
    let n = |x: usize| u32::try_from(x).unwrap_or(u32::MAX);
    crate::messages::Cost {
        requested: n(c.requested),
        cached: n(c.cached),
        failed: n(c.failed),
        limit: n(limit),
    }
}

/// A service's image as a candidate: its time (or the cache) is shown in the report. A
/// service is a source of the world, so a replay takes these from the recording and
/// stays exact.
fn service_candidate(g: dallebot_services::Generated) -> Candidate {
    let mut arrangement = if g.cached {
        "from the cache".to_owned()
    } else {
        format!("arrived after {:.1} s", g.seconds)
    };
    if g.kept_changed > REPAINT_TOLERANCE {
        arrangement.push_str(&format!(
            ", kept region repainted ({:.0} grey levels on average; pasted back)",
            g.kept_changed
        ));
    }
    Candidate {
        arrangement,
        injected_failure: None,
        drawn: Vec::new(),
        image: g.image,
    }
}

/// How much a service may change the pixels it was to keep (mean grey levels) before the
/// candidate says so: resampling and compression alone stay well under it.
pub const REPAINT_TOLERANCE: f64 = 6.0;

/// The offline, procedural stand-in for a diffusion model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Procedural {
    /// Probability that a candidate carries one deliberate failure.
    pub failure_rate: f64,
}

impl Default for Procedural {
    fn default() -> Procedural {
        Procedural { failure_rate: 0.25 }
    }
}

/// A placement in the image plane: centre (pixels), angle counter-clockwise as displayed.
#[derive(Clone, Copy, Debug)]
struct Spot {
    class: Class,
    u: f64,
    v: f64,
    theta: f64,
}

/// Lengths in pixels of a nominal instance of `class` (long, short).
fn size_px(class: Class, mpp: f64) -> (f64, f64) {
    let (l, w) = dallebot_scene::instance::nominal_size(class);
    (l / mpp, w / mpp)
}

/// The area of the table that is free to draw on: (u0, v0, u1, v1).
fn editable_box(mask: &InpaintMask) -> (f64, f64, f64, f64) {
    let (mut u0, mut v0, mut u1, mut v1) = (u32::MAX, u32::MAX, 0, 0);
    for v in 0..mask.height {
        for u in 0..mask.width {
            if mask.editable(u, v) {
                u0 = u0.min(u);
                v0 = v0.min(v);
                u1 = u1.max(u + 1);
                v1 = v1.max(v + 1);
            }
        }
    }
    if u0 == u32::MAX {
        return (0.0, 0.0, mask.width as f64, mask.height as f64);
    }
    (u0 as f64, v0 as f64, u1 as f64, v1 as f64)
}

fn take(left: &mut Vec<Class>, c: Class) -> bool {
    match left.iter().position(|&x| x == c) {
        Some(i) => {
            left.remove(i);
            true
        }
        None => false,
    }
}

/// An arrangement being made: the parts of its name, the spots so far, the classes still
/// to place, and what every part needs (sizes in pixels, the centre, the gap between
/// objects).
struct Draft<'a> {
    size: &'a dyn Fn(Class) -> (f64, f64),
    cu: f64,
    cv: f64,
    gap: f64,
    left: Vec<Class>,
    spots: Vec<Spot>,
    name: Vec<&'static str>,
}

impl Draft<'_> {
    fn take(&mut self, c: Class) -> bool {
        take(&mut self.left, c)
    }

    fn put(&mut self, class: Class, u: f64, v: f64, theta: f64) {
        self.spots.push(Spot { class, u, v, theta });
    }
}

/// The arrangement a person would make of these objects: its name and the spots.
fn arrange(
    req: &Drawing,
    size: &dyn Fn(Class) -> (f64, f64),
    rng: &mut dyn rand::RngCore,
) -> (String, Vec<Spot>) {
    let mpp = req.metres_per_pixel;
    let (u0, v0, u1, v1) = editable_box(req.mask);
    let (cu, cv) = (
        (u0 + u1) / 2.0 + rng.random_range(-15.0..15.0),
        (v0 + v1) / 2.0 + rng.random_range(-15.0..15.0),
    );
    let mut d = Draft {
        size,
        cu,
        cv,
        gap: 0.025 / mpp,
        left: req.movable.to_vec(),
        spots: Vec::new(),
        name: Vec::new(),
    };
    let has = |c: Class| req.movable.contains(&c);
    let kept = |c: Class| req.stationary.iter().any(|(k, _)| *k == c);
    let cutlery = [Class::Fork, Class::Knife, Class::Spoon];
    let setting = (has(Class::Plate) || kept(Class::Plate))
        && cutlery.iter().any(|&c| has(c) || kept(c))
        && [Class::Plate].into_iter().chain(cutlery).any(has);
    if setting {
        let random_hand = rng.random_bool(0.25);
        place_setting(&mut d, random_hand, req.stationary);
    } else if has(Class::Keyboard) {
        desk(&mut d);
    }
    fruit_in_basket(&mut d, req.stationary, mpp);
    line_up(&mut d, mpp);
    let basket = d.name.contains(&"fruit in the basket");
    let in_basket =
        |s: &Spot| basket && matches!(s.class, Class::Apple | Class::Orange | Class::Banana);
    // A person never lays things out exactly: a small tilt of the whole arrangement.
    let tilt: f64 = rng.random_range(-0.08..0.08);
    let mut spots = d.spots;
    tilt_all(&mut spots, tilt, &in_basket);
    // Moving back onto the table may move onto a kept object, and off it off the table:
    // a few rounds of both settle it (selection refuses what still overlaps).
    for _ in 0..3 {
        keep_on_table(&mut spots, (u0, v0, u1, v1), d.gap * 0.5, size, &in_basket);
        clear_of_kept(&mut spots, req.stationary, d.gap * 0.5, size, &in_basket);
    }
    (d.name.join(" + "), spots)
}

/// A place setting: the plate in the middle, knife and spoon on one side and forks on the
/// other, all upright and parallel, a mug or bowl above the plate on the knife's side.
///
/// What is kept where it lies conditions the rest, as an inpainting model paints around
/// it: a kept plate is the setting's centre; without one, the plate goes between (or
/// beside) the kept cutlery, at their height; kept cutlery says which hand the setting is
/// for (else `random_hand` does) and takes its slot, the rest laid beyond it.
fn place_setting(d: &mut Draft, random_hand: bool, kept: &[(Class, &Mask)]) {
    let (pl, _) = (d.size)(Class::Plate);
    let gap = d.gap;
    let kept_of = |c: Class| kept.iter().find(|(k, _)| *k == c).map(|(_, m)| *m);
    let plate = kept_of(Class::Plate).map(Mask::centroid);
    let left_handed = handedness(kept, plate).unwrap_or(random_hand);
    d.name.push(if left_handed {
        "place setting (left-handed)"
    } else {
        "place setting"
    });
    let side = if left_handed { -1.0 } else { 1.0 };
    let (cu, cv) = match plate {
        Some(at) => at,
        None => {
            let at = plate_between(kept, side, pl / 2.0 + gap).unwrap_or((d.cu, d.cv));
            d.take(Class::Plate);
            d.put(Class::Plate, at.0, at.1, 0.0);
            at
        }
    };
    // How far from the plate's centre a side's next piece of cutlery may begin: past the
    // rim, or past a kept piece in that slot.
    let past = |m: &Mask, side: f64| {
        let (u0, _, u1, _) = m.bbox();
        side * (if side > 0.0 { u1 as f64 } else { u0 as f64 } - cu) + gap
    };
    // Cutlery upright (head towards the top of the image), parallel.
    let mut x_right = pl / 2.0 + gap;
    for c in [Class::Knife, Class::Spoon] {
        if let Some(m) = kept_of(c) {
            x_right = x_right.max(past(m, side));
        } else if d.take(c) {
            let (_, w) = (d.size)(c);
            d.put(c, cu + side * (x_right + w / 2.0), cv, FRAC_PI_2);
            x_right += w + gap;
        }
    }
    let mut x_left = kept_of(Class::Fork).map_or(pl / 2.0 + gap, |m| past(m, -side));
    while d.take(Class::Fork) {
        let (_, w) = (d.size)(Class::Fork);
        d.put(Class::Fork, cu - side * (x_left + w / 2.0), cv, FRAC_PI_2);
        x_left += w + gap;
    }
    for c in [Class::Mug, Class::Bowl] {
        if d.take(c) {
            let (l, _) = (d.size)(c);
            let (u, v) = (
                cu + side * (pl / 2.0 + l / 2.0),
                cv - pl / 2.0 - l / 2.0 - gap,
            );
            d.put(c, u, v, 0.0);
        }
    }
}

/// Which hand kept cutlery says the setting is for: a fork right of the plate, or a knife or
/// spoon left of it, is a left-handed setting (without a plate, a fork right of a knife or
/// spoon); `None` when nothing kept says.
fn handedness(kept: &[(Class, &Mask)], plate: Option<(f64, f64)>) -> Option<bool> {
    let u = |c: Class| {
        kept.iter()
            .find(|(k, _)| *k == c)
            .map(|(_, m)| m.centroid().0)
    };
    let knife_side = u(Class::Knife).or(u(Class::Spoon));
    match (plate, u(Class::Fork), knife_side) {
        (Some((pu, _)), Some(f), _) => Some(f > pu),
        (Some((pu, _)), None, Some(k)) => Some(k < pu),
        (None, Some(f), Some(k)) => Some(f > k),
        _ => None,
    }
}

/// Where a plate goes among kept cutlery (`side`: +1 when knives are right of the plate):
/// midway between the innermost pieces of both sides, or `reach` inwards of one side's, at
/// the height of their centres; `None` without kept cutlery.
fn plate_between(kept: &[(Class, &Mask)], side: f64, reach: f64) -> Option<(f64, f64)> {
    let cutlery: Vec<&Mask> = kept
        .iter()
        .filter(|(c, _)| matches!(c, Class::Fork | Class::Knife | Class::Spoon))
        .map(|(_, m)| *m)
        .collect();
    // The inner edge of each side: forks are on -side, knife and spoon on +side.
    let inner = |on_knife_side: bool| {
        kept.iter()
            .filter(|(c, _)| matches!(c, Class::Knife | Class::Spoon) == on_knife_side)
            .filter(|(c, _)| matches!(c, Class::Fork | Class::Knife | Class::Spoon))
            .map(|(_, m)| {
                let (u0, _, u1, _) = m.bbox();
                // The edge towards the plate.
                if (side > 0.0) == on_knife_side {
                    u0 as f64
                } else {
                    u1 as f64
                }
            })
            .reduce(|a, b| {
                if (side > 0.0) == on_knife_side {
                    a.min(b)
                } else {
                    a.max(b)
                }
            })
    };
    let u = match (inner(false), inner(true)) {
        (Some(f), Some(k)) => (f + k) / 2.0,
        (Some(f), None) => f + side * reach,
        (None, Some(k)) => k - side * reach,
        (None, None) => return None,
    };
    let v = cutlery.iter().map(|m| m.centroid().1).sum::<f64>() / cutlery.len() as f64;
    Some((u, v))
}

/// A desk: the keyboard below the centre, the mouse to its right, a mug above its right
/// end and a tablet above its left end.
fn desk(d: &mut Draft) {
    let (cu, cv, gap) = (d.cu, d.cv, d.gap);
    d.name.push("desk");
    d.take(Class::Keyboard);
    let (kl, kw) = (d.size)(Class::Keyboard);
    let kv = cv + kw * 0.6;
    d.put(Class::Keyboard, cu, kv, 0.0);
    if d.take(Class::Mouse) {
        let (_, mw) = (d.size)(Class::Mouse);
        d.put(Class::Mouse, cu + kl / 2.0 + gap + mw / 2.0, kv, FRAC_PI_2);
    }
    if d.take(Class::Mug) {
        let (ml, _) = (d.size)(Class::Mug);
        d.put(
            Class::Mug,
            cu + kl / 2.0 + ml / 2.0,
            kv - kw / 2.0 - ml - gap,
            0.0,
        );
    }
    if d.take(Class::Tablet) {
        let (tl, tw) = (d.size)(Class::Tablet);
        let (u, v) = (cu - kl / 2.0 + tl / 2.0, kv - kw / 2.0 - gap - tw / 2.0);
        d.put(Class::Tablet, u, v, 0.0);
    }
}

/// Fruit into a basket that stays where it is, in a row along the basket's long axis.
fn fruit_in_basket(d: &mut Draft, stationary: &[(Class, &Mask)], mpp: f64) {
    let fruit: Vec<Class> = d
        .left
        .iter()
        .copied()
        .filter(|c| matches!(c, Class::Apple | Class::Orange | Class::Banana))
        .collect();
    let Some((_, basket)) = stationary
        .iter()
        .find(|(c, _)| *c == Class::Basket)
        .filter(|_| !fruit.is_empty())
    else {
        return;
    };
    d.name.push("fruit in the basket");
    let (bu, bv) = basket.centroid();
    let (angle, _, _) = basket.principal_axes();
    let (s, c) = angle.sin_cos();
    let mut along = -((fruit.len() as f64 - 1.0) / 2.0);
    for f in fruit {
        d.take(f);
        let (fl, fw) = (d.size)(f);
        let pitch = if f == Class::Banana { fw } else { fl } + d.gap * 0.3;
        let off = along * pitch.max(0.08 / mpp);
        let theta = angle + if f == Class::Banana { FRAC_PI_2 } else { 0.0 };
        d.put(f, bu + c * off, bv - s * off, theta);
        along += 1.0;
    }
}

/// Anything else in a neat line (or grid) below the rest, long axes upright.
fn line_up(d: &mut Draft, mpp: f64) {
    if d.left.is_empty() {
        return;
    }
    let (size, gap) = (d.size, d.gap);
    d.name.push(if d.left.len() > 4 { "grid" } else { "line" });
    let per_row = 4usize;
    let lowest = d
        .spots
        .iter()
        .map(|s| s.v + size(s.class).0 / 2.0)
        .fold(f64::MIN, f64::max);
    let top = if d.spots.is_empty() {
        d.cv - 0.05 / mpp
    } else {
        lowest + gap
    };
    let left = std::mem::take(&mut d.left);
    for (r, row) in left.chunks(per_row).enumerate() {
        let total: f64 =
            row.iter().map(|&c| size(c).1).sum::<f64>() + gap * (row.len() as f64 - 1.0);
        let mut u = d.cu - total / 2.0;
        let row_h = row.iter().map(|&c| size(c).0).fold(0.0, f64::max);
        for &c in row {
            let (_, w) = size(c);
            d.put(
                c,
                u + w / 2.0,
                top + r as f64 * (row_h + gap) + row_h / 2.0,
                FRAC_PI_2,
            );
            u += w + gap;
        }
    }
}

/// Turns every spot but the fruit in the basket by `tilt` about their mean.
fn tilt_all(spots: &mut [Spot], tilt: f64, in_basket: &dyn Fn(&Spot) -> bool) {
    let (st, ct) = tilt.sin_cos();
    let (mu, mv) = spots.iter().fold((0.0, 0.0), |a, s| (a.0 + s.u, a.1 + s.v));
    let k = spots.len().max(1) as f64;
    let (mu, mv) = (mu / k, mv / k);
    for s in spots.iter_mut() {
        if in_basket(s) {
            continue;
        }
        let (du, dv) = (s.u - mu, s.v - mv);
        s.u = mu + ct * du + st * dv;
        s.v = mv - st * du + ct * dv;
        s.theta += tilt;
    }
}

/// Moves drawn objects off the ones kept where they are (a plate an earlier step placed,
/// a tablet), as an inpainting model paints around what it keeps; a basket is the fruit's
/// support, not an obstacle.
fn clear_of_kept(
    spots: &mut [Spot],
    kept: &[(Class, &Mask)],
    gap: f64,
    size: &dyn Fn(Class) -> (f64, f64),
    in_basket: &dyn Fn(&Spot) -> bool,
) {
    let obstacles: Vec<Footprint> = kept
        .iter()
        .filter(|(c, _)| *c != Class::Basket)
        .map(|(_, m)| Footprint::of(m))
        .collect();
    if obstacles.is_empty() {
        return;
    }
    let drawn: Vec<usize> = (0..spots.len())
        .filter(|&k| !in_basket(&spots[k]))
        .collect();
    let kept = obstacles.len();
    let mut all = obstacles;
    all.extend(drawn.iter().map(|&k| {
        let (l, w) = size(spots[k].class);
        Footprint {
            x: spots[k].u,
            y: spots[k].v,
            // A spot's angle turns the other way round from a footprint's.
            angle: -spots[k].theta,
            half_length: l / 2.0,
            half_width: w / 2.0,
        }
    }));
    let fixed: Vec<bool> = (0..all.len()).map(|k| k < kept).collect();
    crate::layout::separate(&mut all, &fixed, gap);
    for (f, &k) in all[kept..].iter().zip(&drawn) {
        spots[k].u = f.x;
        spots[k].v = f.y;
    }
}

/// Keeps it on the table: shifts everything but the fruit in the basket into the editable
/// box less `margin` (centred where it is too big, and then it may well fail selection).
fn keep_on_table(
    spots: &mut [Spot],
    (u0, v0, u1, v1): (f64, f64, f64, f64),
    margin: f64,
    size: &dyn Fn(Class) -> (f64, f64),
    in_basket: &dyn Fn(&Spot) -> bool,
) {
    let (mut lo_u, mut lo_v, mut hi_u, mut hi_v) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for s in spots.iter().filter(|s| !in_basket(s)) {
        let (l, w) = size(s.class);
        let (sn, cs) = s.theta.sin_cos();
        let (eu, ev) = (
            (cs.abs() * l + sn.abs() * w) / 2.0,
            (sn.abs() * l + cs.abs() * w) / 2.0,
        );
        lo_u = lo_u.min(s.u - eu);
        hi_u = hi_u.max(s.u + eu);
        lo_v = lo_v.min(s.v - ev);
        hi_v = hi_v.max(s.v + ev);
    }
    let into = |lo: f64, hi: f64, b0: f64, b1: f64| {
        if hi - lo > b1 - b0 {
            (b0 + b1 - lo - hi) / 2.0
        } else {
            (b0 - lo).max(0.0) + (b1 - hi).min(0.0)
        }
    };
    if lo_u <= hi_u {
        let (du, dv) = (
            into(lo_u, hi_u, u0 + margin, u1 - margin),
            into(lo_v, hi_v, v0 + margin, v1 - margin),
        );
        for s in spots.iter_mut().filter(|s| !in_basket(s)) {
            s.u += du;
            s.v += dv;
        }
    }
}

impl Procedural {
    /// `req.count` candidates.
    pub fn draw_batch(&self, req: &Drawing, rng: &mut dyn rand::RngCore) -> Vec<Candidate> {
        // The randomness is drawn candidate by candidate; the pixels are painted after, over
        // the cores, on the initial image erased once for all.
        let planned: Vec<Planned> = (0..req.count)
            .map(|_| {
                // The instances to draw, first: the arrangement makes room for their sizes.
                let pool: Vec<Instance> = req
                    .movable
                    .iter()
                    .map(|&c| Instance::random(c, Style::Generated, rng))
                    .collect();
                let mpp = req.metres_per_pixel;
                let size = |c: Class| {
                    pool.iter()
                        .filter(|i| i.class == c)
                        .map(|i| {
                            let (hl, hw) = i.half_extents();
                            (2.0 * hl / mpp, 2.0 * hw / mpp)
                        })
                        .reduce(|a, b| (a.0.max(b.0), a.1.max(b.1)))
                        .unwrap_or_else(|| size_px(c, mpp))
                };
                let (arrangement, mut spots) = arrange(req, &size, rng);
                let mut injected = None;
                if rng.random_bool(self.failure_rate.clamp(0.0, 1.0)) && !spots.is_empty() {
                    match rng.random_range(0..3) {
                        0 if spots.len() > 1 => {
                            let k = rng.random_range(0..spots.len());
                            injected = Some(format!("missing {}", spots[k].class));
                            spots.remove(k);
                        }
                        1 => {
                            let extra =
                                [Class::Apple, Class::Mug, Class::Spoon][rng.random_range(0..3)];
                            let (u0, v0, u1, v1) = editable_box(req.mask);
                            injected = Some(format!("extra {extra}"));
                            spots.push(Spot {
                                class: extra,
                                u: u0 + (u1 - u0) * 0.15,
                                v: v0 + (v1 - v0) * 0.15,
                                theta: 0.3,
                            });
                        }
                        _ if spots.len() > 1 => {
                            let (a, b) = (0, 1);
                            injected =
                                Some(format!("{} overlapping {}", spots[b].class, spots[a].class));
                            spots[b].u = spots[a].u + 6.0;
                            spots[b].v = spots[a].v + 4.0;
                        }
                        _ => {
                            injected = Some(format!("missing {}", spots[0].class));
                            spots.clear();
                        }
                    }
                }
                let instances = instances_for(&spots, pool, rng);
                Planned {
                    arrangement,
                    injected,
                    spots,
                    instances,
                }
            })
            .collect();
        let mut erased = req.initial.clone();
        erase_movable(req, &mut erased);
        dallebot_scene::par::map(planned.len() as u32, |k| {
            let p = &planned[k as usize];
            let mut image = erased.clone();
            for (s, inst) in p.spots.iter().zip(&p.instances) {
                draw(req, inst, s, &mut image);
            }
            Candidate {
                arrangement: p.arrangement.clone(),
                injected_failure: p.injected.clone(),
                drawn: p.spots.iter().map(|s| (s.class, s.u, s.v)).collect(),
                image,
            }
        })
    }
}

/// A candidate drawn but not yet painted.
struct Planned {
    arrangement: String,
    injected: Option<String>,
    spots: Vec<Spot>,
    instances: Vec<Instance>,
}

/// The instance to draw at each spot: the one the arrangement was made for, or a new one
/// for a deliberate extra.
fn instances_for(
    spots: &[Spot],
    mut pool: Vec<Instance>,
    rng: &mut dyn rand::RngCore,
) -> Vec<Instance> {
    spots
        .iter()
        .map(|s| match pool.iter().position(|i| i.class == s.class) {
            Some(k) => pool.remove(k),
            None => Instance::random(s.class, Style::Generated, rng),
        })
        .collect()
}

/// Paints bare table over the movable objects of the initial image, grown by a margin for
/// their shadows; kept objects and pixels outside the editable area stay.
fn erase_movable(req: &Drawing, img: &mut RgbImage) {
    let (w, h) = (req.mask.width, req.mask.height);
    let erased: Vec<Mask> = req
        .movable_masks
        .iter()
        .map(|m| m.dilate(12, w, h))
        .collect();
    let stationary = |u: i64, v: i64| req.stationary.iter().any(|(_, m)| m.get(u, v));
    let fallback = table_colour(req);
    // Whether a pixel has the table's colour: the editable area can reach beyond the table
    // (a dark floor the segmenter took for deep shadow), and that must not be copied in.
    let table_like = |u: i64, v: i64| {
        let p = req.initial.get_pixel(u as u32, v as u32).0;
        let d: f32 = (0..3).map(|k| (p[k] as f32 - fallback[k]).abs()).sum();
        d < 100.0
    };
    // A clean source of bare table: editable, not where an object was, not a kept object.
    let clean = |u: i64, v: i64| {
        u >= 0
            && v >= 0
            && u < w as i64
            && v < h as i64
            && req.mask.editable(u as u32, v as u32)
            && !stationary(u, v)
            && !erased.iter().any(|e| e.get(u, v))
            && table_like(u, v)
    };
    for e in &erased {
        let d = e.width.max(e.height) as f64 + 4.0;
        // Each pixel copies the table from the first clean place at one of these offsets,
        // so that the patch keeps the table's grain and lighting.
        let offsets: Vec<(i64, i64)> = [1.0, 1.5, 2.0, 3.0]
            .iter()
            .flat_map(|k| {
                (0..16).map(move |a| {
                    let t = a as f64 * std::f64::consts::TAU / 16.0;
                    (
                        (k * d * t.cos()).round() as i64,
                        (k * d * t.sin()).round() as i64,
                    )
                })
            })
            .collect();
        for (u, v) in e.pixels() {
            if !req.mask.editable(u, v) || stationary(u as i64, v as i64) {
                continue;
            }
            let (ui, vi) = (u as i64, v as i64);
            let px = match offsets.iter().find(|(du, dv)| clean(ui + du, vi + dv)) {
                Some((du, dv)) => *req.initial.get_pixel((ui + du) as u32, (vi + dv) as u32),
                None => image::Rgb(fallback.map(|c| c.clamp(0.0, 255.0) as u8)),
            };
            img.put_pixel(u, v, px);
        }
    }
}

/// Draws `inst` at spot `s` into the editable pixels of `img`.
fn draw(req: &Drawing, inst: &Instance, s: &Spot, img: &mut RgbImage) {
    let (w, h) = (req.mask.width, req.mask.height);
    let mpp = req.metres_per_pixel;
    let pose = Pose2 {
        x: 0.0,
        y: 0.0,
        theta: s.theta,
    };
    let (hl, hw) = inst.half_extents();
    let r = (hl.hypot(hw) / mpp).ceil() as i64 + 2;
    for dv in -r..=r {
        for du in -r..=r {
            let (u, v) = (s.u.round() as i64 + du, s.v.round() as i64 + dv);
            if u < 0 || v < 0 || u >= w as i64 || v >= h as i64 {
                continue;
            }
            // Only editable pixels change (a kept contour stays as it was).
            if !req.mask.editable(u as u32, v as u32) {
                continue;
            }
            let x = (u as f64 + 0.5 - s.u) * mpp;
            let y = -(v as f64 + 0.5 - s.v) * mpp;
            let (lx, ly) = pose.inverse_apply(x, y);
            if let Some(surf) = inst.surface(lx, ly) {
                let rgb = surf
                    .albedo
                    .map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8);
                img.put_pixel(u as u32, v as u32, image::Rgb(rgb));
            }
        }
    }
}

/// The median colour of the initial image's editable pixels (mostly bare table).
fn table_colour(req: &Drawing) -> [f32; 3] {
    let mut ch: [Vec<u8>; 3] = Default::default();
    for v in (0..req.mask.height).step_by(3) {
        for u in (0..req.mask.width).step_by(3) {
            if req.mask.editable(u, v) {
                let p = req.initial.get_pixel(u, v).0;
                for k in 0..3 {
                    ch[k].push(p[k]);
                }
            }
        }
    }
    ch.map(|mut c| {
        if c.is_empty() {
            return 128.0;
        }
        c.sort_unstable();
        c[c.len() / 2] as f32
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prompt::{MaskParams, Region, inpaint_mask};
    use rand::SeedableRng;

    fn request<'a>(
        initial: &'a RgbImage,
        mask: &'a InpaintMask,
        movable: &'a [Class],
        stationary: &'a [(Class, &'a Mask)],
    ) -> Drawing<'a> {
        Drawing {
            prompt: "test",
            initial,
            mask,
            movable,
            movable_masks: &[],
            stationary,
            metres_per_pixel: 0.54 / 700.0,
            count: 6,
        }
    }

    #[test]
    fn kept_pixels_are_unchanged_and_candidates_are_deterministic() {
        let initial = RgbImage::from_fn(700, 700, |u, v| {
            image::Rgb([(u % 200) as u8, (v % 200) as u8, 90])
        });
        let table = Mask::from_box(0, 0, 700, 700, |_, _| true);
        let basket = Mask::from_box(400, 400, 200, 150, |_, _| true);
        let mask = inpaint_mask(
            700,
            700,
            &table,
            &[Region {
                mask: &basket,
                movable: false,
            }],
            &MaskParams::default(),
        );
        let movable = [
            Class::Fork,
            Class::Knife,
            Class::Plate,
            Class::Spoon,
            Class::Apple,
        ];
        let stationary = [(Class::Basket, &basket)];
        let req = request(&initial, &mask, &movable, &stationary);
        let generator = Procedural { failure_rate: 0.5 };
        let a = generator.draw_batch(&req, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        let b = generator.draw_batch(&req, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        assert_eq!(a.len(), 6);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.image.as_raw(), y.image.as_raw());
            for v in 0..700 {
                for u in 0..700 {
                    if !mask.editable(u, v) {
                        assert_eq!(x.image.get_pixel(u, v), initial.get_pixel(u, v));
                    }
                }
            }
        }
        assert!(a.iter().any(|c| c.arrangement.contains("place setting")));
        assert!(
            a.iter()
                .any(|c| c.arrangement.contains("fruit in the basket"))
        );
        assert!(a.iter().any(|c| c.injected_failure.is_some()));
    }

    /// The auto-regressive variant's later steps: a plate placed earlier is kept, the
    /// cutlery is laid around it, and nothing is drawn over it or over a kept mug.
    #[test]
    fn a_kept_plate_anchors_the_setting_and_kept_objects_are_not_drawn_over() {
        let initial = RgbImage::from_pixel(700, 700, image::Rgb([150, 110, 70]));
        let table = Mask::from_box(0, 0, 700, 700, |_, _| true);
        let disc = |cu: f64, cv: f64, r: f64| {
            Mask::from_box(0, 0, 700, 700, |u, v| {
                (u as f64 + 0.5 - cu).hypot(v as f64 + 0.5 - cv) <= r
            })
        };
        let (plate, mug) = (disc(250.0, 300.0, 130.0), disc(420.0, 300.0, 45.0));
        let mask = inpaint_mask(700, 700, &table, &[], &MaskParams::default());
        let movable = [Class::Fork, Class::Knife, Class::Spoon];
        let kept = [(Class::Plate, &plate), (Class::Mug, &mug)];
        let req = request(&initial, &mask, &movable, &kept);
        let size = |c: Class| size_px(c, req.metres_per_pixel);
        let obstacles = [Footprint::of(&plate), Footprint::of(&mug)];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for _ in 0..20 {
            let (name, spots) = arrange(&req, &size, &mut rng);
            assert!(name.contains("place setting"), "{name}");
            assert_eq!(spots.len(), 3, "the plate is not drawn again: {spots:?}");
            for s in &spots {
                let (l, w) = size(s.class);
                let f = Footprint {
                    x: s.u,
                    y: s.v,
                    angle: -s.theta,
                    half_length: l / 2.0,
                    half_width: w / 2.0,
                };
                for o in &obstacles {
                    assert!(
                        crate::layout::penetration(o, &f, 0.0).is_none(),
                        "{s:?} on {o:?}"
                    );
                }
                // Laid beside the kept plate, not anywhere on the table.
                assert!(
                    (s.v - 300.0).abs() < 200.0 && (s.u - 250.0).abs() < 400.0,
                    "{s:?}"
                );
            }
        }
    }

    /// Kept cutlery conditions the setting: a fork kept right of the plate makes it a
    /// left-handed one (the knife goes left); with the plate missing, it goes between the
    /// kept fork and knife; a knife goes between the plate and a kept spoon.
    #[test]
    fn kept_cutlery_says_the_hand_and_the_plates_place() {
        let initial = RgbImage::from_pixel(700, 700, image::Rgb([150, 110, 70]));
        let table = Mask::from_box(0, 0, 700, 700, |_, _| true);
        let mask = inpaint_mask(700, 700, &table, &[], &MaskParams::default());
        let bar = |u: u32, v: u32| Mask::from_box(u, v, 24, 220, |_, _| true);
        let disc = |cu: f64, cv: f64, r: f64| {
            Mask::from_box(0, 0, 700, 700, |u, v| {
                (u as f64 + 0.5 - cu).hypot(v as f64 + 0.5 - cv) <= r
            })
        };
        let spot = |spots: &[Spot], c: Class| *spots.iter().find(|s| s.class == c).unwrap();
        let plate = disc(300.0, 400.0, 150.0);
        let (fork_right, knife_left) = (bar(500, 290), bar(80, 290));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        for _ in 0..10 {
            // A kept fork right of a kept plate: the knife goes left of it.
            let kept = [(Class::Plate, &plate), (Class::Fork, &fork_right)];
            let req = request(&initial, &mask, &[Class::Knife], &kept);
            let size = |c: Class| size_px(c, req.metres_per_pixel);
            let (name, spots) = arrange(&req, &size, &mut rng);
            assert!(name.contains("left-handed"), "{name}");
            assert!(spot(&spots, Class::Knife).u < 300.0 - 150.0, "{spots:?}");
            // Fork and knife kept, the plate missing: between them, at their height.
            let kept = [(Class::Fork, &fork_right), (Class::Knife, &knife_left)];
            let req = request(&initial, &mask, &[Class::Plate], &kept);
            let (_, spots) = arrange(&req, &size, &mut rng);
            let p = spot(&spots, Class::Plate);
            let middle = (80.0 + 24.0 + 500.0) / 2.0;
            assert!((p.u - middle).abs() < 30.0, "{spots:?}");
            assert!((p.v - 400.0).abs() < 30.0, "{spots:?}");
        }
        // A right-handed plate with the spoon kept outside: the knife between them.
        let spoon = bar(545, 290);
        let kept = [(Class::Plate, &plate), (Class::Spoon, &spoon)];
        let req = request(&initial, &mask, &[Class::Knife], &kept);
        let size = |c: Class| size_px(c, req.metres_per_pixel);
        let (_, spots) = arrange(&req, &size, &mut rng);
        let k = spot(&spots, Class::Knife);
        assert!(k.u > 450.0 && k.u < 545.0, "{spots:?}");
    }

    #[test]
    fn a_desk_of_big_instances_stays_on_the_table_with_room_between() {
        let initial = RgbImage::from_pixel(700, 700, image::Rgb([150, 110, 70]));
        let table = Mask::from_box(0, 0, 700, 700, |_, _| true);
        let mask = inpaint_mask(700, 700, &table, &[], &MaskParams::default());
        let movable = [Class::Keyboard, Class::Mouse, Class::Mug, Class::Tablet];
        let req = request(&initial, &mask, &movable, &[]);
        // As large as generated instances come out.
        let big = |c: Class| {
            let (l, w) = size_px(c, req.metres_per_pixel);
            (l * 1.12, w * 1.12 * 1.08)
        };
        let (u0, v0, u1, v1) = editable_box(&mask);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..10 {
            let (_, spots) = arrange(&req, &big, &mut rng);
            let boxes: Vec<Footprint> = spots
                .iter()
                .map(|s| {
                    let (l, w) = big(s.class);
                    Footprint {
                        x: s.u,
                        y: s.v,
                        angle: -s.theta,
                        half_length: l / 2.0,
                        half_width: w / 2.0,
                    }
                })
                .collect();
            for b in &boxes {
                let (ex, ey) = b.extent();
                assert!(b.x - ex >= u0 - 1.0 && b.x + ex <= u1 + 1.0, "{b:?}");
                assert!(b.y - ey >= v0 - 1.0 && b.y + ey <= v1 + 1.0, "{b:?}");
            }
            assert_eq!(crate::layout::any_overlap(&boxes, 0.0), None, "{boxes:?}");
        }
    }

    #[test]
    fn a_place_setting_puts_the_fork_left_and_the_knife_right() {
        let initial = RgbImage::from_pixel(700, 700, image::Rgb([150, 110, 70]));
        let table = Mask::from_box(0, 0, 700, 700, |_, _| true);
        let mask = inpaint_mask(700, 700, &table, &[], &MaskParams::default());
        let movable = [Class::Fork, Class::Knife, Class::Plate, Class::Spoon];
        let req = request(&initial, &mask, &movable, &[]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let nominal = |c: Class| size_px(c, req.metres_per_pixel);
            let (name, spots) = arrange(&req, &nominal, &mut rng);
            let at = |c: Class| spots.iter().find(|s| s.class == c).unwrap().u;
            let (plate, fork, knife, spoon) = (
                at(Class::Plate),
                at(Class::Fork),
                at(Class::Knife),
                at(Class::Spoon),
            );
            if name.contains("left-handed") {
                assert!(fork > plate && knife < plate && spoon < knife);
            } else {
                assert!(fork < plate && knife > plate && spoon > knife);
            }
            let angles: Vec<f64> = spots
                .iter()
                .filter(|s| s.class != Class::Plate)
                .map(|s| s.theta)
                .collect();
            assert!(
                angles.windows(2).all(|w| (w[0] - w[1]).abs() < 1e-9),
                "parallel"
            );
        }
    }
}
