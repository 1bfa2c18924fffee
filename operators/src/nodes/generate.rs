//! Goal generation and selection: imagine a batch, select the best candidate or ask again [III-C, III-D].

use super::{describer, failed, list, param, param_err, param_from, read_rgb, segmenter};
use crate::describe::Describer;
use crate::imagine::{Candidate, Imaginer, Procedural, Request};
use crate::messages::{
    CameraInfo, Candidates, Described, Prompted, Resample, Selected, frame_rgb, from_png, png,
};
use crate::segmenter::Segmenter;
use crate::select::{self, MatchWeights};
use dallebot_node::{
    Context, Operator, OperatorError, OperatorSpec, ParamKind, PortSpec, Registry,
};
use dallebot_scene::Class;
use dallebot_shm::frame::Frame;
use dallebot_types::Mask;
use image::RgbImage;
use std::sync::Arc;

enum ImagineBackend {
    Procedural(Procedural),
    Files(Vec<String>),
}

struct ImagineNode {
    backend: ImagineBackend,
    count: usize,
    request: Option<Prompted>,
}

impl Operator for ImagineNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        // A new request starts at batch 0; a resampling repeats the last request.
        if let Some(p) = ctx.input::<Prompted>("prompted")? {
            self.request = Some(p);
        }
        let resample = ctx.input::<Resample>("resample")?;
        let attempt = resample.as_ref().map_or(0, |r| r.attempt);
        let Some(p) = self.request.clone() else {
            return Err(failed("asked to resample before any prompt arrived"));
        };
        let rgb = frame_rgb(&ctx.require::<Frame>("rgb")?).map_err(failed)?;
        let d: Described = ctx.require("described")?;
        let info: CameraInfo = ctx.require("info")?;
        let batch = match &self.backend {
            ImagineBackend::Files(paths) => given(paths, resample.as_ref(), &rgb, attempt)?,
            ImagineBackend::Procedural(generated) => {
                drawable(&d)?;
                let mpp = info.metres_per_pixel;
                let drawn = procedural(generated, self.count, &p, &rgb, &d, mpp, ctx.rng());
                Candidates {
                    attempt,
                    images: drawn.iter().map(|c| png(&c.image)).collect(),
                    arrangements: drawn.iter().map(|c| c.arrangement.clone()).collect(),
                    injected_failures: drawn.iter().map(|c| c.injected_failure.clone()).collect(),
                }
            }
        };
        ctx.send("candidates", &batch)
    }
}

/// The given goal images as a batch; a resampling cannot draw them again, so it fails
/// saying why each one was rejected.
fn given(
    paths: &[String],
    resample: Option<&Resample>,
    rgb: &RgbImage,
    attempt: u32,
) -> Result<Candidates, OperatorError> {
    if let Some(r) = resample {
        let why: Vec<String> = r
            .rejected
            .iter()
            .map(|(k, reason)| format!("`{}`: {reason}", paths[*k]))
            .collect();
        return Err(failed(format!(
            "none of the given goal images passed selection:\n  {}\ngive goal images that show the same objects, apart from each other",
            why.join("\n  ")
        )));
    }
    let mut out = Candidates {
        attempt,
        images: Vec::new(),
        arrangements: Vec::new(),
        injected_failures: Vec::new(),
    };
    for path in paths {
        let img = read_rgb(path).map_err(failed)?;
        if img.dimensions() != rgb.dimensions() {
            return Err(failed(format!(
                "goal image `{path}` is {} x {} px but the initial image is {} x {}: give goal images of the initial image's size",
                img.width(),
                img.height(),
                rgb.width(),
                rgb.height()
            )));
        }
        out.images.push(png(&img));
        out.arrangements.push(format!("given: {path}"));
        out.injected_failures.push(None);
    }
    Ok(out)
}

/// Refuses a scene the procedural generator cannot draw: it knows only the synthesiser's
/// objects, and a goal without some of the scene's objects can never pass selection.
fn drawable(d: &Described) -> Result<(), OperatorError> {
    let unknown: Vec<&str> = d
        .objects
        .iter()
        .filter(|o| o.movable && Class::from_noun(&o.noun).is_none())
        .map(|o| o.noun.as_str())
        .collect();
    if unknown.is_empty() {
        return Ok(());
    }
    let known: Vec<&str> = Class::ALL.iter().map(|c| c.noun()).collect();
    Err(failed(format!(
        "the offline generator draws only the scene synthesiser's objects ({}); it cannot draw {}: give goal images from a generator (`--goal`, or imagine.backend=files)",
        known.join(", "),
        unknown.join(", ")
    )))
}

/// `count` candidates from the procedural generator, of the described objects it can draw.
fn procedural(
    generated: &Procedural,
    count: usize,
    p: &Prompted,
    rgb: &RgbImage,
    d: &Described,
    mpp: f64,
    rng: &mut dyn rand::RngCore,
) -> Vec<Candidate> {
    let movable: Vec<Class> = d
        .objects
        .iter()
        .filter(|o| o.movable)
        .filter_map(|o| Class::from_noun(&o.noun))
        .collect();
    let movable_masks: Vec<&Mask> = d
        .objects
        .iter()
        .filter(|o| o.movable)
        .map(|o| &o.mask)
        .collect();
    let stationary: Vec<(Class, &Mask)> = d
        .objects
        .iter()
        .filter(|o| !o.movable)
        .filter_map(|o| Class::from_noun(&o.noun).map(|c| (c, &o.mask)))
        .collect();
    let req = Request {
        prompt: &p.prompt,
        initial: rgb,
        mask: &p.mask,
        movable: &movable,
        movable_masks: &movable_masks,
        stationary: &stationary,
        metres_per_pixel: mpp,
        count,
    };
    generated.imagine(&req, rng)
}

struct SelectNode {
    attempts: u32,
    history: Vec<String>,
    segmenter: Arc<dyn Segmenter>,
    describer: Arc<dyn Describer>,
    weights: select::MatchWeights,
}

impl Operator for SelectNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let c: Candidates = ctx.require("candidates")?;
        let d: Described = ctx.require("described")?;
        let initial = frame_rgb(&ctx.require::<Frame>("rgb")?).map_err(failed)?;
        let images: Vec<image::RgbImage> = c
            .images
            .iter()
            .map(|b| from_png(b))
            .collect::<Result<_, _>>()
            .map_err(failed)?;
        let kept: Vec<&Mask> = d
            .objects
            .iter()
            .filter(|o| !o.movable)
            .map(|o| &o.mask)
            .collect();
        let perception = select::Perception {
            segmenter: self.segmenter.as_ref(),
            describer: self.describer.as_ref(),
        };
        let generated =
            select::candidates_objects(perception, &images, &initial, &kept, &d.stationary)
                .map_err(failed)?;
        // Compared by cosine, the two sides' embeddings must come from one describer.
        let lengths = |objects: &[select::Seen]| objects.first().map(|o| o.embedding.len());
        if let Some(real) = lengths(&d.objects)
            && let Some(generated) = generated
                .iter()
                .find_map(|g| lengths(g))
                .filter(|&n| n != real)
        {
            return Err(failed(format!(
                "the real objects' embeddings have {real} values and the candidates' {generated}: give `describe.backend` and `select.embedder` the same backend"
            )));
        }
        let s = select::select(&d.objects, &generated, &self.weights);
        match s.chosen {
            Some(k) => ctx.send(
                "selected",
                &Selected {
                    attempt: c.attempt,
                    matches: s.verdicts[k].matches.clone(),
                    verdicts: s.verdicts,
                    chosen: k,
                    goal: c.images[k].clone(),
                    goal_objects: generated[k].clone(),
                },
            ),
            None => {
                let rejected: Vec<(usize, String)> = s
                    .verdicts
                    .iter()
                    .filter_map(|v| v.rejected.as_ref().map(|r| (v.candidate, r.to_string())))
                    .collect();
                self.history.extend(
                    rejected
                        .iter()
                        .map(|(k, r)| format!("batch {}, candidate {k}: {r}", c.attempt)),
                );
                if c.attempt + 1 >= self.attempts {
                    return Err(failed(format!(
                        "no goal image passed selection in {} batches:\n  {}",
                        c.attempt + 1,
                        self.history.join("\n  ")
                    )));
                }
                ctx.send(
                    "resample",
                    &Resample {
                        attempt: c.attempt + 1,
                        rejected,
                    },
                )
            }
        }
    }
}

/// A match-score weight: finite and not negative.
fn weight(p: &dallebot_node::Params, name: &str) -> Result<f32, OperatorError> {
    let w = p.f64(name)?;
    if !(w.is_finite() && (0.0..=100.0).contains(&w)) {
        return Err(param_err(
            name,
            format!("{w} is not a weight between 0 and 100"),
        ));
    }
    Ok(w as f32)
}

pub(super) fn register(r: &mut Registry) {
    use ParamKind::*;
    r
    .register(OperatorSpec {
        name: "imagine",
        summary: "a batch of goal images (procedural offline stand-in for a diffusion model, or given files)",
        inputs: vec![
            PortSpec::of::<Prompted>("prompted"),
            PortSpec::of::<Frame>("rgb"),
            PortSpec::of::<Described>("described"),
            PortSpec::of::<CameraInfo>("info"),
            PortSpec::of::<Resample>("resample"),
        ],
        outputs: vec![PortSpec::of::<Candidates>("candidates")],
        params: vec![
            param("backend", Text, Some("procedural"), "procedural or files"),
            param("count", Int, Some("4"), "images per batch"),
            param_from("failure_rate", Float, Procedural::default().failure_rate, "procedural: share of candidates with a deliberate defect"),
            param("goals", Text, Some(""), "files: goal images (JPEG, PNG or WebP), comma-separated"),
        ],
        build: |p| {
            let count = p.i64("count")?;
            if !(1..=32).contains(&count) {
                return Err(param_err("count", "must be between 1 and 32"));
            }
            let backend = match p.text("backend")? {
                "procedural" => ImagineBackend::Procedural(Procedural { failure_rate: p.f64("failure_rate")? }),
                "files" => {
                    let goals = list(p.text("goals")?);
                    if goals.is_empty() {
                        return Err(param_err("goals", "the files backend needs at least one goal image"));
                    }
                    ImagineBackend::Files(goals)
                }
                other => return Err(param_err("backend", format!("unknown backend `{other}`: use procedural or files"))),
            };
            Ok(Box::new(ImagineNode {
                backend,
                count: count as usize,
                request: None,
            }))
        },
    })
    .register(OperatorSpec {
        name: "select",
        summary: "filters candidates, matches objects (cosine + Hungarian), keeps the best; asks for another batch if none passes",
        inputs: vec![PortSpec::of::<Candidates>("candidates"), PortSpec::of::<Described>("described"), PortSpec::of::<Frame>("rgb")],
        outputs: vec![PortSpec::of::<Selected>("selected"), PortSpec::of::<Resample>("resample")],
        params: vec![
            param("attempts", Int, Some("3"), "batches to try before giving up"),
            param("segmenter", Text, Some("classical"), "segmenter of the candidates, as `segment.backend`: `classical`, `onnx` or `fused`"),
            param("model", Text, Some(""), "as `segment.model`: the instance-segmentation model for `onnx`"),
            param_from("noun_weight", Float, MatchWeights::default().noun, "weight of noun agreement in the match score (the embedding's cosine weighs 1)"),
            param_from("size_weight", Float, MatchWeights::default().size, "weight of the size ratio in the match score"),
            param_from("shape_weight", Float, MatchWeights::default().shape, "weight of elongation agreement in the match score"),
            param("embedder", Text, Some("classical"), "describer of the candidates' objects, as `describe.backend`: `classical` or `onnx`"),
            param("encoder", Text, Some(""), "as `describe.encoder`: the image encoder whose embedding replaces MobileNetV2's"),
            param("models", Text, Some(""), "models folder for `onnx` and `fused` (empty: DALLEBOT_MODELS or the shipped one)"),
        ],
        build: |p| {
            let models = p.text("models")?;
            Ok(Box::new(SelectNode {
                attempts: p.i64("attempts")?.max(1) as u32,
                history: Vec::new(),
                segmenter: segmenter("segmenter", p.text("segmenter")?, models, p.text("model")?, Default::default())?,
                describer: describer("embedder", p.text("embedder")?, models, p.text("encoder")?)?,
                weights: MatchWeights {
                    embedding: 1.0,
                    noun: weight(p, "noun_weight")?,
                    size: weight(p, "size_weight")?,
                    shape: weight(p, "shape_weight")?,
                },
            }))
        },
    });
}
