//! Goal generation and selection: imagine a batch, select the best candidate (or the first
//! that passes) or ask again [III-C, III-D].

use super::{describer, failed, list, param, param_err, param_from, read_rgb, segmenter};
use crate::describe::Describer;
use crate::imagine::{Candidate, ImagineError, Imaginer, Object, Procedural, Request};
use crate::messages::{
    CameraInfo, Candidates, Described, Prompted, Resample, Selected, frame_rgb, from_png, png,
};
use crate::segmenter::Segmenter;
use crate::select::{self, MatchWeights};
use crate::variant::{Filtering, Variant};
use dallebot_node::{
    Context, Operator, OperatorError, OperatorSpec, ParamKind, PortSpec, Registry,
};
use dallebot_scene::Class;
use dallebot_shm::frame::Frame;
use dallebot_types::Mask;
use std::sync::Arc;

struct ImagineNode {
    imaginer: Box<dyn Imaginer + Send>,
    /// The procedural generator refuses a scene with objects it cannot draw.
    procedural: bool,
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
        if let Some(r) = &resample {
            self.imaginer.again(&r.rejected).map_err(failed)?;
        }
        let rgb = frame_rgb(&ctx.require::<Frame>("rgb")?).map_err(failed)?;
        let d: Described = ctx.require("described")?;
        let info: CameraInfo = ctx.require("info")?;
        if self.procedural {
            drawable(&d)?;
        }
        let objects: Vec<Object> = d
            .objects
            .iter()
            .map(|o| Object {
                noun: &o.noun,
                mask: &o.mask,
                movable: !o.kept(),
            })
            .collect();
        let req = Request {
            prompt: &p.prompt,
            initial: &rgb,
            mask: &p.mask,
            objects: &objects,
            metres_per_pixel: info.metres_per_pixel,
            count: self.count,
        };
        // Each part goes out as it arrives (a streamed output), so that selection starts
        // on it; the randomness is this reaction's either way.
        let mut rng = ctx.rng().clone();
        let generator = self.imaginer.name();
        let mut sent = Ok(());
        self.imaginer
            .imagine_each(&req, &mut rng, &mut |part| {
                let c = &part.candidates;
                let message = Candidates {
                    attempt,
                    first: part.first as u32,
                    of: part.of as u32,
                    images: c.iter().map(|c| png(&c.image)).collect(),
                    arrangements: c.iter().map(|c| c.arrangement.clone()).collect(),
                    injected_failures: c.iter().map(|c| c.injected_failure.clone()).collect(),
                    generator: generator.clone(),
                    cost: part.cost,
                };
                if sent.is_ok() {
                    sent = ctx.send("candidates", &message);
                }
            })
            .map_err(failed)?;
        sent
    }
}

/// The given goal images, each of the initial image's size.
struct Files(Vec<String>);

impl Imaginer for Files {
    fn imagine(
        &mut self,
        req: &Request,
        _: &mut dyn rand::RngCore,
    ) -> Result<Vec<Candidate>, ImagineError> {
        let mut out = Vec::new();
        for path in &self.0 {
            let img = read_rgb(path).map_err(ImagineError::Files)?;
            if img.dimensions() != req.initial.dimensions() {
                return Err(ImagineError::Files(format!(
                    "goal image `{path}` is {} x {} px but the initial image is {} x {}: give goal images of the initial image's size",
                    img.width(),
                    img.height(),
                    req.initial.width(),
                    req.initial.height()
                )));
            }
            out.push(Candidate {
                arrangement: format!("given: {path}"),
                injected_failure: None,
                drawn: Vec::new(),
                image: img,
            });
        }
        Ok(out)
    }

    fn name(&self) -> String {
        "files (given goal images)".into()
    }

    /// Given goal images cannot be drawn again: why each one was rejected.
    fn again(&self, rejected: &[(usize, String)]) -> Result<(), ImagineError> {
        let why: Vec<String> = rejected
            .iter()
            .map(|(k, reason)| match self.0.get(*k) {
                Some(path) => format!("`{path}`: {reason}"),
                None => format!("candidate {k}: {reason}"),
            })
            .collect();
        Err(ImagineError::Files(format!(
            "none of the given goal images passed selection:\n  {}\ngive goal images that show the same objects, apart from each other",
            why.join("\n  ")
        )))
    }
}

/// The service backend a node's parameters name.
fn service(
    backend: &str,
    p: &dallebot_node::Params,
) -> Result<dallebot_services::Generations, OperatorError> {
    use dallebot_services::{Generations, cache};
    let timeout = p.f64("timeout")?;
    if !(timeout.is_finite() && timeout > 0.0 && timeout <= 3600.0) {
        return Err(param_err("timeout", "seconds between 0 and 3600"));
    }
    let timeout = std::time::Duration::from_secs_f64(timeout);
    let notify: dallebot_services::http::Notify =
        std::sync::Arc::new(|m: &str| eprintln!("imagine: {m}"));
    let generator = generator(backend, p, timeout, notify)?;
    let cache = match p.text("cache")? {
        "none" => None,
        "" => cache::default_dir().map(cache::Cache::new),
        dir => Some(cache::Cache::new(dir)),
    };
    let count = |name: &str, max: i64| -> Result<i64, OperatorError> {
        let v = p.i64(name)?;
        if !(1..=max).contains(&v) {
            return Err(param_err(name, format!("must be between 1 and {max}")));
        }
        Ok(v)
    };
    Ok(Generations {
        cache,
        per_request: count("batch", 10)? as u32,
        concurrency: count("concurrency", 16)? as usize,
        max_images: count("max_images", 1000)? as usize,
        ..Generations::new(generator)
    })
}

/// The client of the generator service `backend` names.
fn generator(
    backend: &str,
    p: &dallebot_node::Params,
    timeout: std::time::Duration,
    notify: dallebot_services::http::Notify,
) -> Result<Box<dyn dallebot_services::Generator>, OperatorError> {
    use dallebot_services::{comfyui, openai, sdapi};
    let setup = |e: dallebot_services::ServiceError| param_err("backend", e.to_string());
    Ok(match backend {
        "openai" => {
            let model = match p.text("model")? {
                "" => openai::DEFAULT_MODEL,
                m => m,
            };
            let options = openai::Options {
                model: model.to_owned(),
                size: p.text("size")?.to_owned(),
                quality: p.text("quality")?.to_owned(),
                input_fidelity: p.text("input_fidelity")?.to_owned(),
            };
            let key = openai::key_from_env().map_err(setup)?;
            let base = openai::base_url(p.text("url")?);
            Box::new(openai::OpenAi::new(&base, key, options, timeout, notify).map_err(setup)?)
        }
        "comfyui" => {
            let workflow = match p.text("workflow")? {
                "" => comfyui::TEMPLATE.to_owned(),
                path => std::fs::read_to_string(path)
                    .map_err(|e| param_err("workflow", format!("cannot read `{path}`: {e}")))?,
            };
            let workflow = serde_json::from_str(&workflow).map_err(|e| {
                param_err(
                    "workflow",
                    format!("not JSON (export it with \"Save (API Format)\"): {e}"),
                )
            })?;
            let options = comfyui::Options {
                checkpoint: p.text("model")?.to_owned(),
                steps: p.i64("steps")?.clamp(1, 500) as u32,
                cfg: 7.0,
                sampler: "euler".into(),
                scheduler: "normal".into(),
                denoise: p.f64("denoise")?,
                negative_prompt: String::new(),
                workflow,
                slots: comfyui::Slots::parse(p.text("slots")?)
                    .map_err(|e| param_err("slots", e))?,
            };
            Box::new(
                comfyui::ComfyUi::new(p.text("url")?, options, timeout, notify).map_err(setup)?,
            )
        }
        _ => {
            let options = sdapi::Options {
                checkpoint: p.text("model")?.to_owned(),
                size: p.text("size")?.to_owned(),
                steps: p.i64("steps")?.clamp(1, 500) as u32,
                denoise: p.f64("denoise")?,
                ..Default::default()
            };
            let auth = sdapi::auth_from_env();
            Box::new(
                sdapi::SdApi::new(p.text("url")?, auth.as_deref(), options, timeout, notify)
                    .map_err(setup)?,
            )
        }
    })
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

struct SelectNode {
    filtering: Filtering,
    /// `First` under `nf`, which takes the first candidate whatever it shows.
    pick: select::Pick,
    attempts: u32,
    history: Vec<String>,
    segmenter: Arc<dyn Segmenter>,
    describer: Arc<dyn Describer>,
    weights: select::MatchWeights,
    /// The batch arriving: its parts so far in the order they came, each with the analysis
    /// of its candidates, running while the rest arrive.
    batch: Vec<(Candidates, Analysis)>,
    /// A batch settled before all of it came: its parts still to come are let go.
    rest: Option<Rest>,
}

/// Objects seen in each candidate of a part of a batch.
type Seen = Vec<Vec<select::Seen>>;

/// A part's analysis: on a thread of its own until its objects are needed.
struct Analysis {
    running: Option<std::thread::JoinHandle<Result<Seen, OperatorError>>>,
    seen: Seen,
}

impl Analysis {
    fn finish(&mut self) -> Result<&Seen, OperatorError> {
        if let Some(h) = self.running.take() {
            self.seen = h
                .join()
                .map_err(|_| failed("a candidate's analysis panicked"))??;
        }
        Ok(&self.seen)
    }
}

/// A batch settled before all of it came, and the candidates of it that did.
struct Rest {
    attempt: u32,
    of: u32,
    came: Vec<std::ops::Range<usize>>,
}

/// Candidates in batch order from the batch's first, with each one's objects.
type Batch = (Candidates, Seen);

/// A part's candidates, as a range of the batch.
fn range(c: &Candidates) -> std::ops::Range<usize> {
    c.first as usize..c.first as usize + c.images.len()
}

impl SelectNode {
    /// Takes a part of the batch and starts the analysis of its candidates; whether the
    /// whole batch is in.
    fn arrive(
        &mut self,
        c: Candidates,
        d: &Described,
        initial: &image::RgbImage,
    ) -> Result<bool, OperatorError> {
        if let Some((b, _)) = self.batch.first()
            && (b.attempt != c.attempt || b.of != c.of)
        {
            return Err(failed(format!(
                "candidates {}.. of batch {} (of {}) arrived while batch {} (of {}) was incomplete",
                c.first, c.attempt, c.of, b.attempt, b.of
            )));
        }
        // Parts that leave a gap or overlap would assemble into the wrong batch.
        let (mine, of) = (range(&c), c.of as usize);
        if mine.is_empty()
            || mine.end > of
            || self
                .batch
                .iter()
                .any(|(b, _)| range(b).start < mine.end && mine.start < range(b).end)
        {
            return Err(failed(format!(
                "candidates {}..{} of batch {} (of {of}) are empty, past its end, or arrived before",
                mine.start, mine.end, c.attempt
            )));
        }
        let images: Vec<image::RgbImage> = c
            .images
            .iter()
            .map(|b| from_png(b))
            .collect::<Result<_, _>>()
            .map_err(failed)?;
        // Analysed on a thread of its own: parts that arrive together use every core,
        // and one that arrives early is done by the time the last comes.
        let kept: Vec<Mask> = d
            .objects
            .iter()
            .filter(|o| o.kept())
            .map(|o| o.mask.clone())
            .collect();
        let (segmenter, describer) = (self.segmenter.clone(), self.describer.clone());
        let (initial, stationary) = (initial.clone(), d.stationary.clone());
        let analysis = std::thread::spawn(move || {
            let perception = select::Perception {
                segmenter: segmenter.as_ref(),
                describer: describer.as_ref(),
            };
            let kept: Vec<&Mask> = kept.iter().collect();
            select::candidates_objects(perception, &images, &initial, &kept, &stationary)
                .map_err(failed)
        });
        let analysis = Analysis {
            running: Some(analysis),
            seen: Vec::new(),
        };
        self.batch.push((c, analysis));
        Ok(self
            .batch
            .iter()
            .map(|(c, _)| c.images.len())
            .sum::<usize>()
            == of)
    }

    /// The batch's candidates in so far without a gap from its first (all of them once the
    /// batch is in), their analyses finished, as one part.
    fn leading(&mut self) -> Result<Batch, OperatorError> {
        // The cost when the last part arrived.
        let cost = self.batch.last().and_then(|(c, _)| c.cost);
        let mut order: Vec<usize> = (0..self.batch.len()).collect();
        order.sort_by_key(|&k| self.batch[k].0.first);
        let mut all: Option<Candidates> = None;
        let mut seen = Vec::new();
        for k in order {
            let (c, analysis) = &mut self.batch[k];
            if c.first as usize != seen.len() {
                break;
            }
            seen.extend(analysis.finish()?.iter().cloned());
            match all.as_mut() {
                None => {
                    all = Some(Candidates {
                        cost,
                        images: c.images.clone(),
                        arrangements: c.arrangements.clone(),
                        injected_failures: c.injected_failures.clone(),
                        generator: c.generator.clone(),
                        ..*c
                    })
                }
                Some(a) => {
                    a.images.extend(c.images.iter().cloned());
                    a.arrangements.extend(c.arrangements.iter().cloned());
                    a.injected_failures
                        .extend(c.injected_failures.iter().cloned());
                }
            }
        }
        Ok((all.expect("the batch's first part is in"), seen))
    }

    /// Whether `c` is a part of a batch settled before it came (and is let go).
    fn let_go(&mut self, c: &Candidates) -> Result<bool, OperatorError> {
        let Some(rest) = self.rest.as_mut() else {
            return Ok(false);
        };
        let mine = range(c);
        if rest.attempt != c.attempt
            || rest.of != c.of
            || mine.is_empty()
            || mine.end > c.of as usize
            || rest
                .came
                .iter()
                .any(|r| r.start < mine.end && mine.start < r.end)
        {
            return Err(failed(format!(
                "candidates {}..{} of batch {} (of {}) arrived while the rest of batch {} (of {}) was still to come, or arrived before",
                mine.start, mine.end, c.attempt, c.of, rest.attempt, rest.of
            )));
        }
        rest.came.push(mine);
        if rest.came.iter().map(|r| r.len()).sum::<usize>() == rest.of as usize {
            self.rest = None;
        }
        Ok(true)
    }

    /// How many candidates from the batch's first are in without a gap.
    fn leading_end(&self) -> usize {
        without_gap(self.batch.iter().map(|(c, _)| range(c)).collect())
    }
}

/// The end of the run of `ranges` that starts at 0 and has no gap.
fn without_gap(mut ranges: Vec<std::ops::Range<usize>>) -> usize {
    ranges.sort_by_key(|r| r.start);
    let mut end = 0;
    for r in ranges {
        if r.start != end {
            break;
        }
        end = r.end;
    }
    end
}

impl Operator for SelectNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let c: Candidates = ctx.require("candidates")?;
        if self.let_go(&c)? {
            return Ok(());
        }
        let d: Described = ctx.require("described")?;
        let initial = frame_rgb(&ctx.require::<Frame>("rgb")?).map_err(failed)?;
        let leading = self.leading_end();
        let complete = self.arrive(c, &d, &initial)?;
        // The best needs the whole batch; the first may be among the leading candidates, if
        // this part added to them.
        if !complete && (self.pick == select::Pick::Best || self.leading_end() == leading) {
            return Ok(());
        }
        let (c, generated) = self.leading()?;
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
        let s = select::select(&d.objects, &generated, &self.weights, self.filtering);
        match s.picked(self.pick) {
            Some(k) => {
                if !complete {
                    self.rest = Some(Rest {
                        attempt: c.attempt,
                        of: c.of,
                        came: self.batch.iter().map(|(c, _)| range(c)).collect(),
                    });
                }
                self.batch.clear();
                ctx.send(
                    "selected",
                    &Selected {
                        attempt: c.attempt,
                        matches: s.verdicts[k].matches.clone(),
                        verdicts: s.verdicts,
                        chosen: k,
                        candidates: c,
                        goal_objects: generated[k].clone(),
                    },
                )
            }
            None if complete => {
                self.batch.clear();
                self.resample(ctx, &s.verdicts, c.attempt)
            }
            // None of the leading candidates passed: the next may.
            None => Ok(()),
        }
    }
}

impl SelectNode {
    /// No candidate passed: another batch, or the end with every reason so far.
    fn resample(
        &mut self,
        ctx: &mut Context<'_>,
        verdicts: &[select::Verdict],
        attempt: u32,
    ) -> Result<(), OperatorError> {
        if attempt == 0 {
            // A new goal (the auto-regressive variant asks for one per object).
            self.history.clear();
        }
        let rejected: Vec<(usize, String)> = verdicts
            .iter()
            .filter_map(|v| v.rejected.as_ref().map(|r| (v.candidate, r.to_string())))
            .collect();
        self.history.extend(
            rejected
                .iter()
                .map(|(k, r)| format!("batch {attempt}, candidate {k}: {r}")),
        );
        if attempt + 1 >= self.attempts {
            return Err(failed(format!(
                "no goal image passed selection in {} batches:\n  {}",
                attempt + 1,
                self.history.join("\n  ")
            )));
        }
        ctx.send(
            "resample",
            &Resample {
                attempt: attempt + 1,
                rejected,
            },
        )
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
    r.register(imagine_spec())
        // A service's answers are the world's: a replay takes them from the recording.
        .world_source("imagine", |p| {
            matches!(p.text("backend"), Ok("openai" | "comfyui" | "sdapi"))
        })
        .register(select_spec());
}

#[rustfmt::skip]
fn imagine_params() -> Vec<dallebot_node::ParamSpec> {
    use ParamKind::*;
    vec![
        param("backend", Text, Some("procedural"), "procedural, files, openai (image edits), comfyui (a workflow) or sdapi (AUTOMATIC1111/Forge img2img)"),
        param("count", Int, Some("4"), "images per batch").within(1.0, 64.0),
        param_from("failure_rate", Float, Procedural::default().failure_rate, "procedural: share of candidates with a deliberate defect").within(0.0, 1.0),
        param("goals", Text, Some(""), "files: goal images (JPEG, PNG or WebP), comma-separated"),
        param("url", Text, Some(""), "openai: the API's base URL (empty: OPENAI_BASE_URL or the public API); sdapi, comfyui: the server, e.g. http://gpu-box:7860"),
        param("model", Text, Some(""), "openai: the model (empty: gpt-image-1.5); sdapi, comfyui: the checkpoint (empty: the server's loaded one, or the workflow's)"),
        param("batch", Int, Some("1"), "services: images per request").within(1.0, 16.0),
        param("concurrency", Int, Some("4"), "services: requests in flight at once").within(1.0, 64.0),
        param("max_images", Int, Some("16"), "services: images a run may ask for in all (a service is paid per image)").within(1.0, 10000.0),
        param("timeout", Float, Some("300"), "services: seconds a request may take").within(1.0, 3600.0),
        param("cache", Text, Some(""), "services: the answers' cache folder (empty: ~/.cache/dallebot/generations; none: no cache)"),
        param("size", Text, Some(""), "services: the generator's canvas WxH (empty: openai the accepted size nearest the image's shape, sdapi the image's size)"),
        param("quality", Text, Some(""), "openai: low, medium, high or auto (empty: the model's default)"),
        param("input_fidelity", Text, Some(""), "openai: high or low (empty: the model's default)"),
        param("steps", Int, Some("30"), "sdapi, comfyui: sampling steps").within(1.0, 150.0),
        param("denoise", Float, Some("1"), "sdapi, comfyui: denoising strength, 0 to 1").within(0.0, 1.0),
        param("workflow", Text, Some(""), "comfyui: an API-format workflow file (empty: the shipped inpainting workflow)"),
        param("slots", Text, Some(""), "comfyui: the workflow's nodes to fill, e.g. `checkpoint=1,positive=2,negative=3,image=4,sampler=7,batch=6,save=9` (empty: the shipped workflow's)"),
    ]
}

fn imagine_spec() -> OperatorSpec {
    OperatorSpec {
        name: "imagine",
        summary: "a batch of goal images (an offline procedural stand-in for a diffusion model, given files, or a generator service)",
        inputs: vec![
            PortSpec::of::<Prompted>("prompted"),
            PortSpec::of::<Frame>("rgb"),
            PortSpec::of::<Described>("described"),
            PortSpec::of::<CameraInfo>("info"),
            PortSpec::of::<Resample>("resample"),
        ],
        outputs: vec![PortSpec::of::<Candidates>("candidates").streamed()],
        params: imagine_params(),
        build: |p| {
            let count = p.i64("count")?;
            if !(1..=32).contains(&count) {
                return Err(param_err("count", "must be between 1 and 32"));
            }
            let backend = p.text("backend")?;
            let imaginer: Box<dyn Imaginer + Send> = match backend {
                "procedural" => Box::new(Procedural {
                    failure_rate: p.f64("failure_rate")?,
                }),
                "files" => {
                    let goals = list(p.text("goals")?);
                    if goals.is_empty() {
                        return Err(param_err(
                            "goals",
                            "the files backend needs at least one goal image",
                        ));
                    }
                    Box::new(Files(goals))
                }
                b @ ("openai" | "comfyui" | "sdapi") => Box::new(service(b, p)?),
                other => {
                    return Err(param_err(
                        "backend",
                        format!(
                            "unknown backend `{other}`: use procedural, files, openai, comfyui or sdapi"
                        ),
                    ));
                }
            };
            Ok(Box::new(ImagineNode {
                imaginer,
                procedural: backend == "procedural",
                count: count as usize,
                request: None,
            }))
        },
    }
}

#[rustfmt::skip]
fn select_params() -> Vec<dallebot_node::ParamSpec> {
    use ParamKind::*;
    vec![
        param("variant", Text, Some("dall-e-bot"), "the method, as `layout.mode` (dataflow.yaml says `${layout.mode}`): `nf` takes the first image unfiltered, `ar` does not reject a wrong count"),
        param("attempts", Int, Some("3"), "batches to try before giving up").within(1.0, 100.0),
        param("pick", Text, Some("best"), "which passing candidate: `best` (highest similarity, once the batch is in) or `first` (the first in batch order, taken as soon as it and those before it are in; `nf` always takes the first)"),
        param("segmenter", Text, Some("classical"), "segmenter of the candidates, as `segment.backend`: `classical`, `onnx` or `fused`"),
        param("model", Text, Some(""), "as `segment.model`: the instance-segmentation model for `onnx`"),
        param_from("noun_weight", Float, MatchWeights::default().noun, "weight of noun agreement in the match score (the embedding's cosine weighs 1)").within(0.0, 100.0),
        param_from("size_weight", Float, MatchWeights::default().size, "weight of the size ratio in the match score").within(0.0, 100.0),
        param_from("shape_weight", Float, MatchWeights::default().shape, "weight of elongation agreement in the match score").within(0.0, 100.0),
        param("embedder", Text, Some("classical"), "describer of the candidates' objects, as `describe.backend`: `classical` or `onnx`"),
        param("encoder", Text, Some(""), "as `describe.encoder`: the image encoder whose embedding replaces MobileNetV2's"),
        param("models", Text, Some(""), "models folder for `onnx` and `fused` (empty: DALLEBOT_MODELS or the shipped one)"),
    ]
}

fn select_spec() -> OperatorSpec {
    OperatorSpec {
        name: "select",
        summary: "filters candidates, matches objects (cosine + Hungarian), keeps the best (or, with pick=first, the first that passes); asks for another batch if none passes",
        inputs: vec![
            PortSpec::of::<Candidates>("candidates").streamed(),
            PortSpec::of::<Described>("described"),
            PortSpec::of::<Frame>("rgb"),
        ],
        outputs: vec![
            PortSpec::of::<Selected>("selected"),
            PortSpec::of::<Resample>("resample"),
        ],
        params: select_params(),
        build: |p| {
            let models = p.text("models")?;
            let variant: Variant = p
                .text("variant")?
                .parse()
                .map_err(|e| param_err("variant", e))?;
            let filtering = variant.filtering();
            let pick: select::Pick = p.text("pick")?.parse().map_err(|e| param_err("pick", e))?;
            // `nf` takes the first candidate whatever it shows: it is known once that is in.
            let pick = match filtering {
                Filtering::FirstImage => select::Pick::First,
                _ => pick,
            };
            Ok(Box::new(SelectNode {
                filtering,
                pick,
                rest: None,
                attempts: p.i64("attempts")?.max(1) as u32,
                history: Vec::new(),
                batch: Vec::new(),
                segmenter: segmenter(
                    "segmenter",
                    p.text("segmenter")?,
                    models,
                    p.text("model")?,
                    Default::default(),
                )?,
                describer: describer("embedder", p.text("embedder")?, models, p.text("encoder")?)?,
                weights: MatchWeights {
                    embedding: 1.0,
                    noun: weight(p, "noun_weight")?,
                    size: weight(p, "size_weight")?,
                    shape: weight(p, "shape_weight")?,
                },
            }))
        },
    }
}

#[cfg(test)]
mod tests {
    use super::without_gap;

    #[test]
    fn the_leading_candidates_end_at_the_first_gap() {
        assert_eq!(without_gap(vec![]), 0);
        assert_eq!(without_gap(vec![1..2, 3..4]), 0);
        assert_eq!(without_gap(vec![0..1, 2..4]), 1);
        assert_eq!(without_gap(vec![2..4, 0..1, 1..2]), 4);
    }
}
