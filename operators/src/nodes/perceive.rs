//! Perception of the initial scene: segment, describe, and the prompt and inpainting mask [III-B, III-C].

use super::{describer, failed, list, param, param_err, param_from, segmenter};
use crate::autoregress;
use crate::describe::Describer;
use crate::messages::{CameraInfo, Described, Objects, Prompted, frame_rgb};
use crate::prompt::{self, MaskParams, Region};
use crate::segment;
use crate::segmenter::Segmenter;
use crate::select::Seen;
use dallebot_node::{
    Context, Operator, OperatorError, OperatorSpec, ParamKind, PortSpec, Registry,
};
use dallebot_shm::frame::Frame;
use std::sync::Arc;

struct SegmentNode(Arc<dyn Segmenter>);

impl Operator for SegmentNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let rgb = frame_rgb(&ctx.require::<Frame>("rgb")?).map_err(failed)?;
        let seg = self.0.segment(&rgb).map_err(failed)?;
        if seg.objects.is_empty() {
            return Err(failed(
                "no objects found on the table: is the image a top-down view of a table with objects on it?",
            ));
        }
        ctx.send(
            "objects",
            &Objects {
                width: seg.width,
                height: seg.height,
                table: seg.table,
                confidence: seg.objects.iter().map(|o| o.confidence).collect(),
                hints: seg.objects.iter().map(|o| o.hint.clone()).collect(),
                masks: seg.objects.into_iter().map(|o| o.mask).collect(),
            },
        )
    }
}

struct DescribeNode {
    describer: Arc<dyn Describer>,
    stationary: Vec<String>,
    keep: Vec<String>,
}

impl Operator for DescribeNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let rgb = frame_rgb(&ctx.require::<Frame>("rgb")?).map_err(failed)?;
        let objects: Objects = ctx.require("objects")?;
        let info: CameraInfo = ctx.require("info")?;
        let mut seen = Vec::new();
        let mut captions = Vec::new();
        for (k, m) in objects.masks.iter().enumerate() {
            let hint = objects.hints.get(k).and_then(Option::as_ref);
            let desc = self
                .describer
                .describe_hinted(&rgb, m, hint)
                .map_err(failed)?;
            seen.push(Seen {
                mask: m.clone(),
                movable: !self.stationary.contains(&desc.noun),
                placed: self.keep.contains(&desc.noun),
                noun: desc.noun,
                embedding: desc.embedding,
            });
            captions.push(desc.caption);
        }
        // An auto-regressive run's later views: what the arm put down stays (8 cm).
        autoregress::mark_placed(&mut seen, &info.placed, 0.08 / info.metres_per_pixel);
        ctx.send(
            "described",
            &Described {
                width: objects.width,
                height: objects.height,
                table: objects.table,
                objects: seen,
                captions,
                stationary: self.stationary.clone(),
            },
        )
    }
}

struct PromptNode {
    instruction: String,
    style: Vec<String>,
    mask: MaskParams,
}

impl Operator for PromptNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let d: Described = ctx.require("described")?;
        let nouns: Vec<String> = d
            .objects
            .iter()
            .filter(|o| o.movable)
            .map(|o| o.noun.clone())
            .collect();
        let text = prompt::prompt(
            &nouns,
            Some(&self.instruction)
                .filter(|i| !i.is_empty())
                .map(|s| s.as_str()),
            &self.style,
        );
        let regions: Vec<Region> = d
            .objects
            .iter()
            .map(|o| Region {
                mask: &o.mask,
                movable: !o.kept(),
            })
            .collect();
        let mask = prompt::inpaint_mask(d.width, d.height, &d.table, &regions, &self.mask);
        ctx.send("prompted", &Prompted { prompt: text, mask })
    }
}

pub(super) fn register(r: &mut Registry) {
    r.register(segment_spec())
        .register(describe_spec())
        .register(prompt_spec());
}

fn segment_spec() -> OperatorSpec {
    use ParamKind::*;
    OperatorSpec {
        name: "segment",
        summary: "instance masks of the objects on the table (`classical`, `onnx` or `fused` backend)",
        inputs: vec![PortSpec::of::<Frame>("rgb")],
        outputs: vec![PortSpec::of::<Objects>("objects")],
        params: vec![
            param(
                "backend",
                Text,
                Some("classical"),
                "`classical` (table model), `onnx` (NanoDet-m proposals, masks from their boxes) or `fused` (both; needs ONNX Runtime)",
            ),
            param(
                "models",
                Text,
                Some(""),
                "models folder for `onnx` and `fused` (empty: DALLEBOT_MODELS or the shipped one)",
            ),
            param(
                "model",
                Text,
                Some(""),
                "`onnx`: an instance-segmentation model of the manifest to use instead of the detector's proposals (its contract: README)",
            ),
            param_from(
                "seed_z",
                Float,
                segment::Params::default().seed_z,
                "departure from the table (noise units) that starts an object",
            )
            .within(0.1, 100.0),
            param_from(
                "grow_z",
                Float,
                segment::Params::default().grow_z,
                "departure that extends an object",
            )
            .within(0.1, 100.0),
            param_from(
                "min_area",
                Int,
                segment::Params::default().min_area,
                "smallest object, pixels",
            )
            .within(1.0, 1000000.0),
        ],
        build: |p| {
            let classical = segment::Params {
                seed_z: p.f64("seed_z")? as f32,
                grow_z: p.f64("grow_z")? as f32,
                min_area: p.i64("min_area")?.max(1) as u32,
                ..segment::Params::default()
            };
            Ok(Box::new(SegmentNode(segmenter(
                "backend",
                p.text("backend")?,
                p.text("models")?,
                p.text("model")?,
                classical,
            )?)))
        },
    }
}

fn describe_params() -> Vec<dallebot_node::ParamSpec> {
    use ParamKind::*;
    vec![
        param(
            "stationary",
            Text,
            Some("basket"),
            "nouns of objects the robot must not move, comma-separated",
        ),
        param(
            "keep",
            Text,
            Some(""),
            "nouns of movable objects to leave where they are this run (a partial arrangement to complete, paper IV-C), comma-separated: kept in the generated image, and obstacles for the rest",
        ),
        param(
            "backend",
            Text,
            Some("classical"),
            "`classical` (prototypes of the synthesiser's classes), `onnx` (MobileNetV2 embedding, plain nouns; needs ONNX Runtime) or `service` (a vision-language model's captions, nouns by the tagger)",
        ),
        param(
            "models",
            Text,
            Some(""),
            "models folder for `onnx` (empty: DALLEBOT_MODELS or the shipped one)",
        ),
        param(
            "encoder",
            Text,
            Some(""),
            "`onnx`: an image encoder of the manifest (a CLIP image tower) whose embedding replaces MobileNetV2's (its contract: README)",
        ),
        param(
            "url",
            Text,
            Some(""),
            "`service`: the OpenAI-compatible base URL of a vision-language model (e.g. http://localhost:11434/v1 for Ollama); OPENAI_API_KEY is sent when set",
        ),
        param(
            "model",
            Text,
            Some(""),
            "`service`: the model that captions",
        ),
        param(
            "embedder",
            Text,
            Some("classical"),
            "`service`: the describer whose embeddings go with the captions' nouns (`classical` or `onnx`)",
        ),
        param(
            "timeout",
            Float,
            Some("60"),
            "`service`: seconds a caption may take",
        )
        .within(1.0, 3600.0),
    ]
}

fn describe_spec() -> OperatorSpec {
    OperatorSpec {
        name: "describe",
        summary: "a noun, caption and visual embedding per object (`classical`, `onnx` or `service`: captions from a vision-language model)",
        inputs: vec![
            PortSpec::of::<Frame>("rgb"),
            PortSpec::of::<Objects>("objects"),
            PortSpec::of::<CameraInfo>("info"),
        ],
        outputs: vec![PortSpec::of::<Described>("described")],
        params: describe_params(),
        build: |p| {
            let backend = p.text("backend")?;
            let describer = if backend == "service" {
                caption_service(p)?
            } else {
                describer("backend", backend, p.text("models")?, p.text("encoder")?)?
            };
            Ok(Box::new(DescribeNode {
                describer,
                stationary: list(p.text("stationary")?),
                keep: list(p.text("keep")?),
            }))
        },
    }
}

/// `describe.backend=service`: captions from a vision-language model, nouns by the tagger.
fn caption_service(
    p: &dallebot_node::Params,
) -> Result<std::sync::Arc<dyn crate::describe::Describer>, OperatorError> {
    let timeout = p.f64("timeout")?;
    if !(timeout.is_finite() && timeout > 0.0 && timeout <= 3600.0) {
        return Err(param_err("timeout", "seconds between 0 and 3600"));
    }
    let key = std::env::var("OPENAI_API_KEY")
        .ok()
        .filter(|k| !k.is_empty());
    let captioner = dallebot_services::chat::Captioner::new(
        p.text("url")?,
        key,
        p.text("model")?,
        std::time::Duration::from_secs_f64(timeout),
        std::sync::Arc::new(|m: &str| eprintln!("describe: {m}")),
    )
    .map_err(|e| param_err("url", e.to_string()))?;
    let tagger =
        dallebot_tagger::Tagger::embedded().map_err(|e| param_err("backend", e.to_string()))?;
    Ok(std::sync::Arc::new(crate::caption::ServiceDescriber {
        captioner,
        tagger,
        embedder: describer(
            "embedder",
            p.text("embedder")?,
            p.text("models")?,
            p.text("encoder")?,
        )?,
    }))
}

fn prompt_spec() -> OperatorSpec {
    use ParamKind::*;
    OperatorSpec {
        name: "prompt",
        summary: "the text prompt and inpainting mask for the generator",
        inputs: vec![PortSpec::of::<Described>("described")],
        outputs: vec![PortSpec::of::<Prompted>("prompted")],
        params: vec![
            param(
                "instruction",
                Text,
                Some(""),
                "added after the objects, e.g. `neatly arranged`",
            ),
            param(
                "style",
                Text,
                Some(""),
                "style terms appended, comma-separated",
            ),
            param_from(
                "movable_margin",
                Int,
                MaskParams::default().movable_margin,
                "pixels by which movable objects are grown before erasing (their shadows)",
            )
            .within(0.0, 256.0),
        ],
        build: |p| {
            Ok(Box::new(PromptNode {
                instruction: p.text("instruction")?.to_owned(),
                style: list(p.text("style")?),
                mask: MaskParams {
                    movable_margin: p.i64("movable_margin")?.max(0) as u32,
                    ..MaskParams::default()
                },
            }))
        },
    }
}
