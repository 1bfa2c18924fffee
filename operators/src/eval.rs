//! Evaluation on synthetic scenes with ground truth: how well segmentation finds objects,
//! how well selection matches real to generated instances and rejects broken candidates,
//! and how well pose estimation recovers known moves. `dallebot eval` prints these figures
//! and the integration tests hold them to the acceptance thresholds.

use crate::imagine::{Imaginer, Object, Procedural, Request};
use crate::pose;
use crate::prompt::{MaskParams, Region, inpaint_mask};
use crate::segment::Segmentation;
use crate::segmenter::{SegmentError, Segmenter};
use crate::select::{self, Seen};
use dallebot_scene::instance::{Instance, Style};
use dallebot_scene::synth::{self, Options};
use dallebot_scene::{Class, Rendered, Scene};
use dallebot_types::{Mask, Pose2, wrap_angle};
use image::RgbImage;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Segmentation figures over a set of scenes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SegmentationReport {
    pub scenes: usize,
    pub objects: usize,
    /// Objects found with mask IoU >= 0.9.
    pub found: usize,
    /// Scenes with at least one found object that matches nothing (IoU < 0.5 with all).
    pub scenes_with_false_objects: usize,
    pub mean_iou: f64,
    /// (seed, noun, IoU) of every object found with IoU < 0.9.
    pub misses: Vec<(u64, String, f64)>,
}

impl SegmentationReport {
    pub fn found_rate(&self) -> f64 {
        self.found as f64 / self.objects.max(1) as f64
    }
    pub fn false_scene_rate(&self) -> f64 {
        self.scenes_with_false_objects as f64 / self.scenes.max(1) as f64
    }
}

/// The ground-truth masks of a rendered view.
pub fn truth_masks(view: &Rendered) -> Vec<Option<Mask>> {
    let (w, h) = view.rgb.dimensions();
    (0..view.truth.len())
        .map(|k| {
            Mask::from_fn(w, h, |u, v| {
                view.labels[(v * w + u) as usize] as usize == k + 1
            })
        })
        .collect()
}

/// For each true object, the index of the found object with the best IoU and that IoU.
pub fn match_truth(truth: &[Option<Mask>], seg: &Segmentation) -> Vec<Option<(usize, f64)>> {
    truth
        .iter()
        .map(|t| {
            let t = t.as_ref()?;
            seg.objects
                .iter()
                .enumerate()
                .map(|(k, s)| (k, s.mask.iou(t)))
                .fold(None, |best: Option<(usize, f64)>, c| match best {
                    Some(b) if b.1 >= c.1 => Some(b),
                    _ => Some(c),
                })
        })
        .collect()
}

/// Segments the scenes of `seeds` and scores them against the truth.
pub fn evaluate_segmentation(
    seeds: impl IntoIterator<Item = u64>,
    segmenter: &dyn Segmenter,
    progress: &mut dyn FnMut(usize),
) -> Result<SegmentationReport, SegmentError> {
    let mut r = SegmentationReport::default();
    let mut iou_sum = 0.0;
    for seed in seeds {
        let scene = synth::random_scene(seed, &Options::default());
        let view = dallebot_scene::render(&scene);
        let seg = segmenter.segment(&view.rgb)?;
        let truth = truth_masks(&view);
        let matches = match_truth(&truth, &seg);
        for (k, m) in matches.iter().enumerate() {
            if truth[k].is_none() {
                continue;
            }
            r.objects += 1;
            let iou = m.map_or(0.0, |m| m.1);
            iou_sum += iou;
            if iou >= 0.9 {
                r.found += 1;
            } else {
                r.misses.push((seed, view.truth[k].noun.clone(), iou));
            }
        }
        let false_objects = seg
            .objects
            .iter()
            .any(|s| truth.iter().flatten().all(|t| s.mask.iou(t) < 0.5));
        r.scenes += 1;
        r.scenes_with_false_objects += false_objects as usize;
        progress(r.scenes);
    }
    r.mean_iou = iou_sum / r.objects.max(1) as f64;
    Ok(r)
}

/// Selection figures.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SelectionReport {
    pub scenes: usize,
    /// Real objects matched, and of those matched to a generated object of their class.
    pub matched: usize,
    pub correct: usize,
    /// Candidates with a deliberate failure, and of those rejected.
    pub broken: usize,
    pub broken_rejected: usize,
    /// Scenes where no candidate passed.
    pub none_passed: usize,
    /// Every wrong match: (seed, the real object's class, the noun the describer gave it,
    /// the class the generator drew where it was matched).
    pub wrong: Vec<(u64, Option<Class>, String, Option<Class>)>,
    /// Every deliberately broken candidate that passed: (seed, candidate, its defect).
    pub broken_passed: Vec<(u64, usize, String)>,
}

impl SelectionReport {
    pub fn accuracy(&self) -> f64 {
        self.correct as f64 / self.matched.max(1) as f64
    }
}

/// The nouns of the classes the synthesiser draws stationary (the describe node's default).
pub fn default_stationary() -> Vec<String> {
    Class::ALL
        .iter()
        .filter(|c| !c.movable())
        .map(|c| c.noun().to_owned())
        .collect()
}

/// What the front half of the pipeline is evaluated with.
#[derive(Clone, Copy)]
pub struct SelectionSetup<'a> {
    pub perception: select::Perception<'a>,
    pub weights: select::MatchWeights,
}

/// The real objects, the candidates' objects, the candidates and the selection of one scene.
pub type SelectionRun = (
    Vec<Seen>,
    Vec<Vec<Seen>>,
    Vec<crate::imagine::Candidate>,
    select::Selection,
);

/// The whole front half of the pipeline on one synthetic scene: segment and describe the
/// initial image, imagine `count` candidates, and select, with `setup`'s perception on both
/// sides. The generator draws the scene's true classes (it is the test's, and knows them),
/// so that a describer whose nouns are not the synthesiser's is evaluated too.
pub fn run_selection(
    scene: &Scene,
    view: &Rendered,
    count: usize,
    rng: &mut dyn rand::RngCore,
    setup: &SelectionSetup,
) -> Result<SelectionRun, select::PerceptionError> {
    let seg = setup.perception.segmenter.segment(&view.rgb)?;
    let objects: Vec<_> = seg
        .objects
        .iter()
        .map(|o| (o.mask.clone(), o.hint.clone()))
        .collect();
    let stays = default_stationary();
    let real = select::seen_objects(setup.perception.describer, &view.rgb, &objects, &stays)?;
    let truth = truth_masks(view);
    let classes: Vec<Option<Class>> = real.iter().map(|s| truth_class(scene, &truth, s)).collect();
    let (w, h) = view.rgb.dimensions();
    let regions: Vec<Region> = real
        .iter()
        .map(|s| Region {
            mask: &s.mask,
            movable: s.movable,
        })
        .collect();
    let mask = inpaint_mask(w, h, &seg.table, &regions, &MaskParams::default());
    // The truth's nouns: an object the truth does not know is erased and not drawn.
    let objects: Vec<Object> = real
        .iter()
        .zip(&classes)
        .map(|(s, c)| Object {
            noun: c.map_or("", |c| c.noun()),
            mask: &s.mask,
            movable: s.movable,
        })
        .collect();
    let nouns: Vec<String> = real.iter().map(|s| s.noun.clone()).collect();
    let prompt = crate::prompt::prompt(&nouns, None, &[]);
    let req = Request {
        prompt: &prompt,
        initial: &view.rgb,
        mask: &mask,
        objects: &objects,
        metres_per_pixel: scene.camera.metres_per_pixel(),
        count,
    };
    let candidates = Procedural::default()
        .imagine(&req, rng)
        .expect("the procedural generator does not fail");
    let kept: Vec<&Mask> = real
        .iter()
        .zip(&classes)
        .filter(|(s, c)| !s.movable && c.is_some())
        .map(|(s, _)| &s.mask)
        .collect();
    let images: Vec<RgbImage> = candidates.iter().map(|c| c.image.clone()).collect();
    let generated =
        select::candidates_objects(setup.perception, &images, &view.rgb, &kept, &stays)?;
    let selection = select::select(
        &real,
        &generated,
        &setup.weights,
        crate::variant::Filtering::Full,
    );
    Ok((real, generated, candidates, selection))
}

/// Runs selection on the scenes of `seeds` and scores the matches by class.
pub fn evaluate_selection(
    seeds: impl IntoIterator<Item = u64>,
    setup: &SelectionSetup,
    progress: &mut dyn FnMut(usize),
) -> Result<SelectionReport, select::PerceptionError> {
    let mut r = SelectionReport::default();
    for seed in seeds {
        let scene = synth::random_scene(seed, &Options::default());
        let view = dallebot_scene::render(&scene);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xC0FFEE);
        let (real, generated, candidates, selection) =
            run_selection(&scene, &view, 4, &mut rng, setup)?;
        for (k, (c, v)) in candidates.iter().zip(&selection.verdicts).enumerate() {
            if let Some(defect) = &c.injected_failure {
                r.broken += 1;
                match v.rejected {
                    Some(_) => r.broken_rejected += 1,
                    None => r.broken_passed.push((seed, k, defect.clone())),
                }
            }
        }
        // Ground truth on both sides: the real object's class from the scene, the generated
        // one's from what the generator drew nearest its centroid.
        let truth = truth_masks(&view);
        let real_class = |s: &Seen| truth_class(&scene, &truth, s);
        match selection.chosen {
            Some(k) => {
                for (i, m) in selection.verdicts[k].matches.iter().enumerate() {
                    if let Some(j) = m {
                        r.matched += 1;
                        let twin = &generated[k][*j];
                        if !real[i].movable {
                            // A stationary object is kept, not drawn: its right match is
                            // itself, where it stands.
                            if twin.mask.iou(&real[i].mask) >= 0.5 {
                                r.correct += 1;
                            } else {
                                r.wrong.push((
                                    seed,
                                    real_class(&real[i]),
                                    real[i].noun.clone(),
                                    None,
                                ));
                            }
                            continue;
                        }
                        let (cu, cv) = twin.mask.centroid();
                        let drawn = candidates[k]
                            .drawn
                            .iter()
                            .min_by(|a, b| {
                                (a.1 - cu)
                                    .hypot(a.2 - cv)
                                    .total_cmp(&(b.1 - cu).hypot(b.2 - cv))
                            })
                            .map(|d| d.0);
                        let class = real_class(&real[i]);
                        if class.is_some() && class == drawn {
                            r.correct += 1;
                        } else {
                            r.wrong.push((seed, class, real[i].noun.clone(), drawn));
                        }
                    }
                }
            }
            None => r.none_passed += 1,
        }
        r.scenes += 1;
        progress(r.scenes);
    }
    Ok(r)
}

/// The class of the scene's object that `s` overlaps most.
fn truth_class(scene: &Scene, truth: &[Option<Mask>], s: &Seen) -> Option<Class> {
    truth
        .iter()
        .enumerate()
        .filter_map(|(k, t)| t.as_ref().map(|t| (k, s.mask.iou(t))))
        .fold(None, |b: Option<(usize, f64)>, c| {
            if b.is_some_and(|b| b.1 >= c.1) {
                b
            } else {
                Some(c)
            }
        })
        .map(|(k, _)| scene.objects[k].instance.class)
}

/// Pose figures.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseReport {
    pub pairs: usize,
    pub median_position_px: f64,
    pub median_rotation_deg: f64,
    /// Half-turn flips among knives, forks and spoons, and how many of those there were.
    pub cutlery: usize,
    pub cutlery_flips: usize,
    /// The same pairs with the twin's colours inverted (light and dark parts swapped):
    /// half-turn flips of any class, and the median rotation error.
    pub inverted_flips: usize,
    pub inverted_median_rotation_deg: f64,
    /// The pairs whose inverted twin flipped: (pair, class).
    pub inverted_flipped: Vec<(usize, Class)>,
}

/// An instance drawn alone at `pose` on a plain table, 700 x 700 px of 0.54 m.
pub fn draw_alone(inst: &Instance, pose: Pose2) -> (RgbImage, Mask) {
    let m = dallebot_types::Camera::paper_default().metres_per_pixel();
    let surface = |u: u32, v: u32| {
        let x = (u as f64 + 0.5 - 350.0) * m;
        let y = -(v as f64 + 0.5 - 350.0) * m;
        let (lx, ly) = pose.inverse_apply(x, y);
        inst.surface(lx, ly)
    };
    let img = RgbImage::from_fn(700, 700, |u, v| match surface(u, v) {
        Some(s) => image::Rgb(s.albedo.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)),
        None => image::Rgb([140, 100, 60]),
    });
    let mask =
        Mask::from_fn(700, 700, |u, v| surface(u, v).is_some()).expect("the object is in view");
    (img, mask)
}

/// `img` with the colours inside `mask` inverted.
fn inverted_inside(img: &RgbImage, mask: &Mask) -> RgbImage {
    let mut out = img.clone();
    for (u, v) in mask.pixels() {
        let p = out.get_pixel_mut(u, v);
        p.0 = p.0.map(|c| 255 - c);
    }
    out
}

/// Pose estimation on `n` pairs of a real instance and its restyled, rescaled twin at
/// known poses, for the classes whose orientation is defined (up to a half turn for the
/// half-turn symmetric ones); each pair again with the
/// twin's colours inverted. Near-equal fits are told apart by `judge` when given.
pub fn evaluate_pose(seed: u64, n: usize, judge: Option<&dyn pose::FlipJudge>) -> PoseReport {
    let classes: Vec<Class> = Class::ALL.into_iter().filter(|c| !c.round()).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut pos = Vec::new();
    let mut rot = Vec::new();
    let mut rot_inverted = Vec::new();
    let mut r = PoseReport::default();
    let px = |p: Pose2| (350.0 + p.x * 700.0 / 0.54, 350.0 - p.y * 700.0 / 0.54);
    for k in 0..n {
        let class = classes[k % classes.len()];
        let real = Instance::random(class, Style::Real, &mut rng);
        let twin = real.twin(Style::Generated, rng.random_range(0.88..1.12), &mut rng);
        let pose_at = |rng: &mut rand_chacha::ChaCha8Rng| Pose2 {
            x: rng.random_range(-0.06..0.06),
            y: rng.random_range(-0.06..0.06),
            theta: rng.random_range(-PI..PI),
        };
        let (a, b) = (pose_at(&mut rng), pose_at(&mut rng));
        let (ia, ma) = draw_alone(&real, a);
        let (ib, mb) = draw_alone(&twin, b);
        let params = pose::Params::default();
        let t = pose::estimate_judged(&ia, &ma, &ib, &mb, &params, judge);
        let dark = inverted_inside(&ib, &mb);
        let ti = pose::estimate_judged(&ia, &ma, &dark, &mb, &params, judge);
        let scale = twin.scale / real.scale;
        let (cu, cv) = ma.centroid();
        let (oa, ob) = (px(a), px(b));
        let (dx, dy) = ((cu - oa.0) * scale, -(cv - oa.1) * scale);
        let d = wrap_angle(b.theta - a.theta);
        let (s, c) = d.sin_cos();
        let truth = (ob.0 + c * dx - s * dy, ob.1 - (s * dx + c * dy));
        pos.push((t.goal_x - truth.0).hypot(t.goal_y - truth.1));
        // A half-turn symmetric object is right either way round.
        let error = |rotation: f64| {
            let e = wrap_angle(rotation - d).abs();
            if class.half_turn_symmetric() {
                e.min(PI - e)
            } else {
                e
            }
        };
        let e = error(t.rotation);
        rot.push(e.to_degrees());
        if matches!(class, Class::Knife | Class::Fork | Class::Spoon) {
            r.cutlery += 1;
            r.cutlery_flips += (e > PI / 2.0) as usize;
        }
        let ei = error(ti.rotation);
        rot_inverted.push(ei.to_degrees());
        if ei > PI / 2.0 {
            r.inverted_flips += 1;
            r.inverted_flipped.push((k, class));
        }
    }
    pos.sort_by(f64::total_cmp);
    rot.sort_by(f64::total_cmp);
    rot_inverted.sort_by(f64::total_cmp);
    r.inverted_median_rotation_deg = rot_inverted.get(n / 2).copied().unwrap_or(0.0);
    r.pairs = n;
    r.median_position_px = pos.get(pos.len() / 2).copied().unwrap_or(0.0);
    r.median_rotation_deg = rot.get(rot.len() / 2).copied().unwrap_or(0.0);
    r
}
