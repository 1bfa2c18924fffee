//! The camera source: a synthetic scene, or a user's image files with the documented default camera.

use super::{failed, param, param_err};
use crate::image_file;
use crate::messages::{CameraInfo, View, World, depth_frame, depth_from_png, from_png, rgb_frame};
use crate::project;
use dallebot_node::{
    Context, Operator, OperatorError, OperatorSpec, ParamKind, Params, PortSpec, Registry,
};
use dallebot_scene::synth;
use dallebot_shm::frame::Frame;
use dallebot_types::Camera;
use std::path::Path;

/// Where the camera's images come from.
enum CameraSource {
    Synthetic {
        seed: u64,
        kind: Option<synth::Kind>,
    },
    Files {
        rgb: String,
        depth: String,
        camera: String,
    },
}

struct CameraNode(CameraSource);

/// The smallest side of a table's photo the pipeline takes: below it no object covers
/// enough pixels to segment and describe.
pub const MIN_SIDE: u32 = 64;

/// Reads a colour image (JPEG, PNG or WebP, by content) of a table, saying which file and
/// what is wrong.
pub fn read_rgb(path: &str) -> Result<image::RgbImage, String> {
    let img = image_file::read_colour(Path::new(path)).map_err(|e| e.to_string())?;
    let (w, h) = img.dimensions();
    if w.min(h) < MIN_SIDE {
        return Err(format!(
            "`{path}` is {w} x {h} pixels: too small for a photo of a table, which needs at least {MIN_SIDE} on each side"
        ));
    }
    Ok(img)
}

fn read_depth(path: &str) -> Result<project::Depth, String> {
    image_file::read_depth(Path::new(path)).map_err(|e| e.to_string())
}

/// The documented default camera for an image of `w` x `h` pixels: looking straight down
/// from 0.75 m, the image's width spanning 0.54 m of table.
pub fn default_camera(w: u32, h: u32) -> Camera {
    let mut c = Camera::top_down(0.54, w, dallebot_types::camera::DEFAULT_HEIGHT);
    c.intrinsics.height = h;
    c.intrinsics.cy = h as f64 / 2.0;
    c
}

/// A depth image of the bare table plane as the default camera would see it.
pub fn flat_depth(cam: &Camera) -> Result<project::Depth, String> {
    let k = cam.intrinsics;
    let mut d = project::Depth::new(k.width, k.height);
    for (u, v, px) in d.enumerate_pixels_mut() {
        // A camera file may put the camera anywhere: a pixel whose ray misses the table
        // cannot be given a depth from the table alone.
        let p = cam.on_plane(u as f64 + 0.5, v as f64 + 0.5, 0.0).ok_or_else(|| {
            format!(
                "pixel ({u}, {v}) does not see the table plane from the given camera pose; give a depth image with --depth"
            )
        })?;
        *px = image::Luma([(cam.depth_of(p) * 1000.0).round() as u16]);
    }
    Ok(d)
}

impl Operator for CameraNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let (rgb, depth, info) = match &self.0 {
            CameraSource::Synthetic { seed, kind } => {
                let (world, scene) = World::new(*seed, *kind);
                let view = dallebot_scene::render(&scene);
                let info = CameraInfo {
                    intrinsics: scene.camera.intrinsics,
                    camera_to_base: project::default_camera_to_base(&scene.camera.camera_to_table),
                    assumed: false,
                    metres_per_pixel: scene.camera.metres_per_pixel(),
                    source: format!("synthetic scene, seed {seed}"),
                    truth: view.truth.clone(),
                    world: Some(world),
                    placed: Vec::new(),
                };
                (view.rgb, view.depth, info)
            }
            CameraSource::Files { rgb, depth, camera } => {
                let img = read_rgb(rgb).map_err(failed)?;
                let (w, h) = img.dimensions();
                let (cam, assumed) = if camera.is_empty() {
                    (default_camera(w, h), true)
                } else {
                    let text = std::fs::read_to_string(camera)
                        .map_err(|e| failed(format!("cannot read `{camera}`: {e}")))?;
                    let cam: Camera = serde_json::from_str(&text)
                        .map_err(|e| failed(format!("`{camera}` is not a camera file (intrinsics and camera_to_table, as `dallebot scene` writes): {e}")))?;
                    (cam, false)
                };
                if (cam.intrinsics.width, cam.intrinsics.height) != (w, h) {
                    return Err(failed(format!(
                        "`{rgb}` is {w} x {h} px but the camera says {} x {}",
                        cam.intrinsics.width, cam.intrinsics.height
                    )));
                }
                let d = if depth.is_empty() {
                    flat_depth(&cam).map_err(failed)?
                } else {
                    read_depth(depth).map_err(failed)?
                };
                if d.dimensions() != (w, h) {
                    return Err(failed(format!(
                        "`{depth}` is {} x {} px but `{rgb}` is {w} x {h}",
                        d.width(),
                        d.height()
                    )));
                }
                let info = CameraInfo {
                    intrinsics: cam.intrinsics,
                    camera_to_base: project::default_camera_to_base(&cam.camera_to_table),
                    assumed: assumed || depth.is_empty(),
                    metres_per_pixel: cam.metres_per_pixel(),
                    source: rgb.clone(),
                    truth: Vec::new(),
                    world: None,
                    placed: Vec::new(),
                };
                (img, d, info)
            }
        };
        ctx.send("rgb", &rgb_frame(&rgb))?;
        ctx.send("depth", &depth_frame(&depth))?;
        ctx.send("info", &info)
    }
}

/// The table as last seen: the camera's view, then each view the arm's steps leave (the
/// auto-regressive loop), as one stream of images for the nodes that look at the table.
struct ObserveNode;

impl Operator for ObserveNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        if let Some(view) = ctx.input::<View>("after")? {
            let rgb = from_png(&view.rgb).map_err(failed)?;
            let depth = depth_from_png(&view.depth).map_err(failed)?;
            ctx.send("rgb", &rgb_frame(&rgb))?;
            ctx.send("depth", &depth_frame(&depth))?;
            return ctx.send("info", &view.info);
        }
        let rgb: Frame = ctx.require("rgb")?;
        let depth: Frame = ctx.require("depth")?;
        let info: CameraInfo = ctx.require("info")?;
        ctx.send("rgb", &rgb)?;
        ctx.send("depth", &depth)?;
        ctx.send("info", &info)
    }
}

fn build_camera(p: &Params) -> Result<Box<dyn Operator>, OperatorError> {
    let source = match p.text("backend")? {
        "synthetic" => CameraSource::Synthetic {
            seed: p.i64("seed")? as u64,
            kind: match p.text("kind")? {
                "any" => None,
                k => Some(k.parse().map_err(|e: String| param_err("kind", e))?),
            },
        },
        "files" => {
            let rgb = p.text("rgb")?.to_owned();
            if rgb.is_empty() {
                return Err(param_err(
                    "rgb",
                    "the files backend needs the path of an RGB image",
                ));
            }
            CameraSource::Files {
                rgb,
                depth: p.text("depth")?.to_owned(),
                camera: p.text("camera")?.to_owned(),
            }
        }
        other => {
            return Err(param_err(
                "backend",
                format!("unknown backend `{other}`: use synthetic or files"),
            ));
        }
    };
    Ok(Box::new(CameraNode(source)))
}

pub(super) fn register(r: &mut Registry) {
    use ParamKind::*;
    r.register(OperatorSpec {
        name: "camera",
        summary: "source: an RGB-D view of the table (synthetic scene, or image files)",
        inputs: vec![],
        outputs: vec![
            PortSpec::of::<Frame>("rgb"),
            PortSpec::of::<Frame>("depth"),
            PortSpec::of::<CameraInfo>("info"),
        ],
        params: vec![
            param("backend", Text, Some("synthetic"), "synthetic or files"),
            param("seed", Int, Some("1"), "synthetic: the scene's seed")
                .within(0.0, 9007199254740992.0),
            param(
                "kind",
                Text,
                Some("any"),
                "synthetic: dining, fruit, desk, mixed or any",
            ),
            param(
                "rgb",
                Text,
                Some(""),
                "files: the colour image (JPEG, PNG or WebP, read by content)",
            ),
            param(
                "depth",
                Text,
                Some(""),
                "files: the depth image (16-bit PNG, mm); empty: the default camera's flat table",
            ),
            param(
                "camera",
                Text,
                Some(""),
                "files: camera JSON (intrinsics, camera_to_table); empty: the default camera",
            ),
        ],
        build: build_camera,
    })
    .register(OperatorSpec {
        name: "observe",
        summary: "the table as last seen: the camera's view, then the view each step of the arm leaves (auto-regressive loop)",
        inputs: vec![
            PortSpec::of::<Frame>("rgb"),
            PortSpec::of::<Frame>("depth"),
            PortSpec::of::<CameraInfo>("info"),
            PortSpec::of::<View>("after"),
        ],
        outputs: vec![
            PortSpec::of::<Frame>("rgb"),
            PortSpec::of::<Frame>("depth"),
            PortSpec::of::<CameraInfo>("info"),
        ],
        params: vec![],
        build: |_| Ok(Box::new(ObserveNode)),
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flat_table_needs_a_camera_that_sees_it() {
        let mut cam = default_camera(64, 48);
        let d = flat_depth(&cam).unwrap();
        assert_eq!(d.get_pixel(32, 24).0[0], 750);
        // Looking up, away from the table: an error that says what to give, not a panic.
        cam.camera_to_table.rotation = nalgebra::UnitQuaternion::identity();
        let e = flat_depth(&cam).unwrap_err();
        assert!(e.contains("--depth"), "{e}");
    }
}
