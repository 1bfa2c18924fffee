//! Synthetic top-down tabletop scenes with ground truth.
//!
//! This crate owns the synthesiser's vocabulary ([`Class`]: thirteen classes it can draw,
//! named by the nouns the pipeline's open vocabulary uses), procedurally drawn instances of
//! each class in a real and a "generated" style ([`instance`]), the renderer of RGB, depth
//! and per-object masks from `dallebot_types`' pinhole camera ([`render`](mod@render)) and
//! random scenes from a seed ([`synth`]). Everything is a pure function of its inputs and
//! seed, so tests compare against known poses and the dataflow can use it as a camera.
//!
//! It depends only on `dallebot-types` and must not depend on the runtime or the operators:
//! it is a test tool, not the world.

// Pixel and channel loops index several parallel buffers at once; indices read clearer.
#![allow(clippy::needless_range_loop)]

pub mod class;
pub mod instance;
pub mod noise;
pub mod par;
pub mod render;
pub mod setting;
pub mod synth;

pub use class::Class;
pub use instance::{Instance, Style};
pub use render::{Placed, Rendered, Scene, render};

use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("cannot write `{path}`: {detail}")]
    Write { path: String, detail: String },
}

/// Writes a rendered view to `dir`: `rgb.png`, `depth.png` (16-bit, millimetres),
/// `camera.json` (intrinsics, camera-to-table pose), `truth.json` (per-object noun, pose in
/// metres and pixels, centroid, area) and `mask_<k>.png` per object.
pub fn write(dir: &Path, scene: &Scene, view: &Rendered) -> Result<(), WriteError> {
    let fail = |p: &Path, e: &dyn std::fmt::Display| WriteError::Write {
        path: p.display().to_string(),
        detail: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(|e| fail(dir, &e))?;
    let p = dir.join("rgb.png");
    view.rgb.save(&p).map_err(|e| fail(&p, &e))?;
    let p = dir.join("depth.png");
    view.depth.save(&p).map_err(|e| fail(&p, &e))?;
    let p = dir.join("camera.json");
    let json = serde_json::to_string_pretty(&scene.camera).expect("a camera serialises");
    std::fs::write(&p, json).map_err(|e| fail(&p, &e))?;
    let p = dir.join("truth.json");
    let json = serde_json::to_string_pretty(&view.truth).expect("truth serialises");
    std::fs::write(&p, json).map_err(|e| fail(&p, &e))?;
    for k in 0..view.truth.len() {
        let p = dir.join(format!("mask_{k}.png"));
        view.mask(k).save(&p).map_err(|e| fail(&p, &e))?;
    }
    Ok(())
}
