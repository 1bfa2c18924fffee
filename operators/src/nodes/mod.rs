//! The pipeline's dataflow nodes: thin glue that decodes inputs, calls the algorithm of its
//! module and sends the result. Every node is registered by name for dataflow.yaml.

mod arm;
mod camera;
mod generate;
mod perceive;
mod place;
mod report;

pub use camera::{default_camera, read_rgb};

use dallebot_node::{OperatorError, ParamKind, ParamSpec, Registry};
use std::borrow::Cow;

fn failed(e: impl std::fmt::Display) -> OperatorError {
    OperatorError::Failed(e.to_string())
}

fn param_err(param: &str, reason: impl Into<String>) -> OperatorError {
    OperatorError::Param {
        param: param.to_owned(),
        reason: reason.into(),
    }
}

fn param(
    name: &'static str,
    kind: ParamKind,
    default: Option<&'static str>,
    doc: &'static str,
) -> ParamSpec {
    ParamSpec {
        name,
        kind,
        default: default.map(Cow::Borrowed),
        doc,
        bounds: None,
    }
}

/// A parameter whose default is the algorithm's own (a field of its `Params::default()`).
fn param_from(
    name: &'static str,
    kind: ParamKind,
    default: impl std::fmt::Display,
    doc: &'static str,
) -> ParamSpec {
    ParamSpec {
        name,
        kind,
        default: Some(Cow::Owned(default.to_string())),
        doc,
        bounds: None,
    }
}

/// A comma-separated parameter as its items.
fn list(text: &str) -> Vec<String> {
    text.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::to_owned)
        .collect()
}

/// Registers the pipeline's operators.
pub fn register(r: &mut Registry) {
    camera::register(r);
    perceive::register(r);
    generate::register(r);
    place::register(r);
    arm::register(r);
    report::register(r);
}

/// The describer a node's `param` names (see [`describer_for`]).
fn describer(
    param: &str,
    backend: &str,
    models: &str,
    encoder: &str,
) -> Result<std::sync::Arc<dyn crate::describe::Describer>, OperatorError> {
    describer_with(backend, models, encoder).map_err(|e| param_err(param, e))
}

/// The segmenter a node's `param` names (see [`segmenter_with`]).
fn segmenter(
    param: &str,
    backend: &str,
    models: &str,
    model: &str,
    classical: crate::segment::Params,
) -> Result<std::sync::Arc<dyn crate::segmenter::Segmenter>, OperatorError> {
    segmenter_with(backend, models, model, classical).map_err(|e| param_err(param, e))
}

/// The describer `backend` names: `classical`, or `onnx` (MobileNetV2 and the plain nouns,
/// loaded once from the models folder `models`, empty for the default one); or why not.
pub fn describer_for(
    backend: &str,
    models: &str,
) -> Result<std::sync::Arc<dyn crate::describe::Describer>, String> {
    describer_with(backend, models, "")
}

/// [`describer_for`], with the image encoder `encoder` of the manifest (a CLIP image tower)
/// giving the embeddings of `onnx` when not empty.
pub fn describer_with(
    backend: &str,
    models: &str,
    encoder: &str,
) -> Result<std::sync::Arc<dyn crate::describe::Describer>, String> {
    use crate::learned::LearnedDescriber;
    match backend {
        "classical" if !encoder.is_empty() => Err(format!(
            "an image encoder (`{encoder}`) needs the `onnx` describer"
        )),
        "classical" => Ok(std::sync::Arc::new(crate::describe::Classical)),
        "onnx" => {
            let models = open_models(models)?;
            let mut d = LearnedDescriber::load(&models, Default::default(), Default::default())
                .map_err(|e| e.to_string())?;
            if !encoder.is_empty() {
                d = d
                    .with_encoder(&models, encoder, Default::default())
                    .map_err(|e| e.to_string())?;
            }
            Ok(std::sync::Arc::new(d))
        }
        other => Err(format!(
            "`{other}` is not a describer; use `classical` or `onnx`"
        )),
    }
}

/// The models folder `dir`, or the default one when empty.
fn open_models(dir: &str) -> Result<crate::models::Models, String> {
    use crate::models::{Models, default_dir};
    let dir = if dir.is_empty() {
        default_dir()
    } else {
        dir.into()
    };
    Models::open(&dir).map_err(|e| e.to_string())
}

/// The segmenter a node parameter names, loaded once: `classical`, `onnx` (the detector's
/// proposals with masks from their boxes) or `fused`.
pub fn segmenter_for(
    backend: &str,
    models: &str,
) -> Result<std::sync::Arc<dyn crate::segmenter::Segmenter>, String> {
    segmenter_with(backend, models, "", Default::default())
}

/// [`segmenter_for`] with an instance-segmentation `model` of the manifest for `onnx` (empty:
/// the detector's proposals) and the classical segmenter's tunables (`fused` uses them too).
pub fn segmenter_with(
    backend: &str,
    models: &str,
    model: &str,
    classical: crate::segment::Params,
) -> Result<std::sync::Arc<dyn crate::segmenter::Segmenter>, String> {
    use crate::segmenter::{Classical, Proposals};
    match backend {
        "classical" => Ok(std::sync::Arc::new(Classical(classical))),
        // The same segmentations by the straightforward algorithms: the benchmarks' baseline.
        "classical-reference" => Ok(std::sync::Arc::new(Classical(crate::segment::Params {
            reference: true,
            ..classical
        }))),
        "onnx" if !model.is_empty() => {
            let models = open_models(models)?;
            let net = crate::instance::InstanceNet::load(&models, model, Default::default())
                .map_err(|e| e.to_string())?;
            Ok(std::sync::Arc::new(net))
        }
        "onnx" | "fused" => {
            let models = open_models(models)?;
            let mut s = Proposals::load(&models, Default::default(), backend == "fused")
                .map_err(|e| e.to_string())?;
            s.classical = classical;
            Ok(std::sync::Arc::new(s))
        }
        other => Err(format!(
            "`{other}` is not a segmenter; use `classical`, `onnx` or `fused` (or `classical-reference`, the classical one by its slower reference algorithms)"
        )),
    }
}

/// What tells near-equal pose fits apart: `photometric` (none: the pose estimate's own
/// photometric loss) or `features` (MobileNetV2's feature maps, loaded once).
pub fn flip_judge_for(
    name: &str,
    models: &str,
) -> Result<Option<std::sync::Arc<dyn crate::pose::FlipJudge>>, String> {
    match name {
        "photometric" => Ok(None),
        "features" => {
            let models = open_models(models)?;
            let j = crate::learned::FeatureJudge::load(&models, Default::default())
                .map_err(|e| e.to_string())?;
            Ok(Some(std::sync::Arc::new(j)))
        }
        other => Err(format!(
            "`{other}` is not a way to tell flips apart; use `photometric` or `features`"
        )),
    }
}
