//! The messages the pipeline's nodes exchange (bincode payloads; images are frames).

use crate::layout::Footprint;
use crate::pose::Transform;
use crate::project::Projector;
use crate::prompt::InpaintMask;
use crate::select::{Seen, Verdict};
use dallebot_shm::frame::{Encoding, Frame};
use dallebot_types::{Intrinsics, Mask, Plan, Truth, WorldPose};
use image::{ImageBuffer, Luma, RgbImage};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// The camera's geometry (and, for synthetic scenes, the ground truth).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub intrinsics: Intrinsics,
    /// Hand-eye calibration: the camera's pose in the robot's base frame.
    pub camera_to_base: Isometry3<f64>,
    /// Whether the geometry is the documented default rather than measured.
    pub assumed: bool,
    /// Table metres per image pixel (to draw generated objects at their size).
    pub metres_per_pixel: f64,
    /// Where the images came from (a seed, a file name).
    pub source: String,
    pub truth: Vec<Truth>,
    /// The synthetic scene, so that the simulated world can be drawn again after the arm
    /// moved its objects; none for a real camera.
    pub world: Option<World>,
    /// Where the arm put objects in earlier steps of an auto-regressive run (the goal
    /// pixels it was given); empty on a first view.
    pub placed: Vec<Placement>,
}

/// A synthetic scene as its recipe (seed and kind) and where its objects lie now: small
/// enough to travel with every view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct World {
    pub seed: u64,
    pub kind: Option<dallebot_scene::synth::Kind>,
    /// Each object's pose in the table frame, in the scene's order.
    pub poses: Vec<dallebot_types::Pose2>,
}

impl World {
    /// A scene as the synthesiser makes it, and its world.
    pub fn new(
        seed: u64,
        kind: Option<dallebot_scene::synth::Kind>,
    ) -> (World, dallebot_scene::Scene) {
        let mut w = World {
            seed,
            kind,
            poses: Vec::new(),
        };
        let scene = w.scene();
        w.poses = scene.objects.iter().map(|o| o.pose).collect();
        (w, scene)
    }

    /// The scene with its objects where they lie now.
    pub fn scene(&self) -> dallebot_scene::Scene {
        let options = dallebot_scene::synth::Options {
            kind: self.kind,
            ..Default::default()
        };
        let mut scene = dallebot_scene::synth::random_scene(self.seed, &options);
        for (o, p) in scene.objects.iter_mut().zip(&self.poses) {
            o.pose = *p;
        }
        scene
    }
}

/// An object the arm has placed: its noun and where it was put down, pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Placement {
    pub noun: String,
    pub x: f64,
    pub y: f64,
}

/// The table as the simulated world looks after a step of the arm: the next view of an
/// auto-regressive run (PNG images, 8-bit RGB and 16-bit depth in millimetres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct View {
    pub rgb: Vec<u8>,
    pub depth: Vec<u8>,
    pub info: CameraInfo,
}

/// What segmentation found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Objects {
    pub width: u32,
    pub height: u32,
    pub table: Mask,
    pub masks: Vec<Mask>,
    pub confidence: Vec<f32>,
    /// What the detector said of each object (none for the classical segmenter).
    pub hints: Vec<Option<crate::segment::Hint>>,
}

/// The object-level representation of the initial scene [III-B].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Described {
    pub width: u32,
    pub height: u32,
    pub table: Mask,
    pub objects: Vec<Seen>,
    pub captions: Vec<String>,
    /// The nouns taken for stationary objects (the same rule applies to generated ones).
    pub stationary: Vec<String>,
}

/// The request to the generator [III-C].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prompted {
    pub prompt: String,
    pub mask: InpaintMask,
}

/// A batch of generated goal images, or the part of one that has arrived: images
/// `first..first + images.len()` of `of`. A service's candidates come in parts, as its
/// requests are answered, so that selection can start on them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidates {
    /// 0 for the first batch, then one more per resampling.
    pub attempt: u32,
    pub first: u32,
    pub of: u32,
    /// PNG bytes of each image (kept small in recordings; decoded where needed).
    pub images: Vec<Vec<u8>>,
    pub arrangements: Vec<String>,
    pub injected_failures: Vec<Option<String>>,
    /// Which generator drew them (`procedural`, `files`, or a service and its model).
    pub generator: String,
    /// What a generator service has cost the run so far; none for the offline ones.
    pub cost: Option<Cost>,
}

/// Images a run asked of a generator service, up to and including this batch.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cost {
    pub requested: u32,
    /// Taken from the generations cache instead: free.
    pub cached: u32,
    /// Asked for by requests that failed (a service may bill them).
    pub failed: u32,
    /// `imagine.max_images`.
    pub limit: u32,
}

/// A request for another batch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Resample {
    pub attempt: u32,
    /// Why each candidate of the last batch was rejected: (candidate, reason).
    pub rejected: Vec<(usize, String)>,
}

/// Selection's decisions and the chosen goal [III-D].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Selected {
    pub attempt: u32,
    pub verdicts: Vec<Verdict>,
    pub chosen: usize,
    /// The candidates the verdicts are about: the whole batch, or (when the first passing
    /// one was taken before the batch was in) its leading candidates.
    pub candidates: Candidates,
    pub goal_objects: Vec<Seen>,
    /// For each real object, its generated match.
    pub matches: Vec<Option<usize>>,
}

impl Selected {
    /// PNG of the chosen goal image.
    pub fn goal(&self) -> &[u8] {
        &self.candidates.images[self.chosen]
    }
}

/// Pose estimation's result per real object [III-E].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transforms {
    pub transforms: Vec<Option<Transform>>,
}

/// Initial and goal footprints of every object, pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    pub mode: String,
    pub initial: Vec<Footprint>,
    pub goal: Vec<Footprint>,
    pub fixed: Vec<bool>,
    /// The auto-regressive variant's object of this step, and those left for later steps
    /// (none for the other methods).
    pub placing: Option<usize>,
    pub remaining: Vec<usize>,
}

/// Every object's initial and goal pose in the robot's base frame, its grasp point and the
/// height of its top there above the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Projected {
    pub projector: Projector,
    pub initial: Vec<WorldPose>,
    pub goal: Vec<WorldPose>,
    pub grasp_px: Vec<(f64, f64)>,
    pub grasp_height: Vec<f64>,
}

/// The plan, as the `plan` node sends it: encodes exactly as [`Plan`] (a wrapper because the
/// `Payload` trait and `Plan` live in other crates).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Planned(pub Plan);

/// What the arm did with the plan: the bridge's outcome, the commanded motion reduced for
/// plots, and where the objects ended (simulated arm). Loop timing is not in it: it differs
/// from run to run, and messages must replay bit for bit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Executed {
    /// `sim` for the simulated Panda.
    pub backend: String,
    pub outcome: dallebot_bridge::execute::Outcome,
    pub series: dallebot_bridge::plots::Series,
    /// The objects' suction points at the end (x, y, z, yaw in the base frame).
    pub objects: Vec<dallebot_bridge::sim::SimObject>,
    pub limit_fraction: f64,
}

/// One thing the arm did, as it happened: a motion event of the bridge (started, reached
/// a waypoint, picked, placed, braking, stopped, settled), a robot error or a recovery.
/// `label` names the object of `step` (none for the way home, the step after the last).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmEvent {
    pub step: usize,
    pub label: String,
    pub observed: dallebot_bridge::execute::Observed,
}

/// `step 2 (fork): Reached { phase: Lift }`.
impl std::fmt::Display for ArmEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        use dallebot_bridge::execute::Observed;
        write!(f, "step {}", self.step)?;
        if !self.label.is_empty() {
            write!(f, " ({})", self.label)?;
        }
        match &self.observed {
            Observed::Event(e) => write!(f, ": {:?}", e.kind),
            Observed::Fault { error, .. } => write!(f, ": robot error: {error}"),
            Observed::Recovered { .. } => write!(f, ": recovered; the step is retried slowly"),
            Observed::Sample(_) => Ok(()),
        }
    }
}

/// A stretch of the commanded trajectory at 100 Hz: [`Trajectory::CHUNK`] samples (fewer
/// in the last), in order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    pub samples: Vec<dallebot_bridge::motion::TrajectorySample>,
}

impl Trajectory {
    /// One second of motion per message.
    pub const CHUNK: usize = 100;
}

dallebot_shm::bincode_payload!(
    ArmEvent => "dallebot/arm-event";
    Trajectory => "dallebot/trajectory";
    CameraInfo => "dallebot/camera-info", 3;
    Objects => "dallebot/objects", 2;
    Described => "dallebot/described", 2;
    Prompted => "dallebot/prompted";
    Candidates => "dallebot/candidates", 2;
    Resample => "dallebot/resample";
    Selected => "dallebot/selected", 3;
    Transforms => "dallebot/transforms";
    Layout => "dallebot/layout", 2;
    Projected => "dallebot/projected";
    Planned => "dallebot/plan";
    Executed => "dallebot/executed", 2;
    View => "dallebot/view";
);

/// An RGB image as a frame.
pub fn rgb_frame(img: &RgbImage) -> Frame {
    let mut f = Frame::zeroed(Encoding::Rgb8, img.width(), img.height(), 1);
    f.data.copy_from_slice(img.as_raw());
    f
}

/// A frame as an RGB image, or why it is not one.
pub fn frame_rgb(f: &Frame) -> Result<RgbImage, String> {
    if f.header.encoding() != Some(Encoding::Rgb8) {
        return Err(format!(
            "expected an RGB8 frame, got {:?}",
            f.header.encoding()
        ));
    }
    let (w, h) = (f.header.width, f.header.height);
    let stride = f.header.stride as usize;
    let mut data = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h as usize {
        data.extend_from_slice(&f.data[y * stride..y * stride + w as usize * 3]);
    }
    RgbImage::from_raw(w, h, data).ok_or_else(|| "frame size mismatch".to_owned())
}

/// A depth image (millimetres) as a frame.
pub fn depth_frame(img: &ImageBuffer<Luma<u16>, Vec<u16>>) -> Frame {
    let mut f = Frame::zeroed(Encoding::Depth16, img.width(), img.height(), 1);
    for (chunk, v) in f.data.chunks_exact_mut(2).zip(img.as_raw()) {
        chunk.copy_from_slice(&v.to_le_bytes());
    }
    f
}

/// A frame as a depth image in millimetres.
pub fn frame_depth(f: &Frame) -> Result<ImageBuffer<Luma<u16>, Vec<u16>>, String> {
    if f.header.encoding() != Some(Encoding::Depth16) {
        return Err(format!(
            "expected a Depth16 frame, got {:?}",
            f.header.encoding()
        ));
    }
    let (w, h) = (f.header.width, f.header.height);
    let stride = f.header.stride as usize;
    let mut data = Vec::with_capacity((w * h) as usize);
    for y in 0..h as usize {
        let row = &f.data[y * stride..y * stride + w as usize * 2];
        data.extend(
            row.chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]])),
        );
    }
    ImageBuffer::from_raw(w, h, data).ok_or_else(|| "frame size mismatch".to_owned())
}

/// PNG bytes of an image (deterministic: same pixels, same bytes).
pub fn png(img: &RgbImage) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .expect("PNG encoding into memory");
    out.into_inner()
}

/// PNG bytes of a 16-bit depth image.
pub fn depth_png(img: &ImageBuffer<Luma<u16>, Vec<u16>>) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .expect("PNG encoding into memory");
    out.into_inner()
}

/// A 16-bit depth image from PNG bytes.
pub fn depth_from_png(bytes: &[u8]) -> Result<ImageBuffer<Luma<u16>, Vec<u16>>, String> {
    match image::load_from_memory_with_format(bytes, image::ImageFormat::Png) {
        Ok(image::DynamicImage::ImageLuma16(d)) => Ok(d),
        Ok(other) => Err(format!(
            "a depth image must be 16-bit grey, not {:?}",
            other.color()
        )),
        Err(e) => Err(e.to_string()),
    }
}

pub fn from_png(bytes: &[u8]) -> Result<RgbImage, String> {
    image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
        .map(|i| i.to_rgb8())
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_round_trip_through_frames_and_png() {
        let img = RgbImage::from_fn(5, 3, |u, v| image::Rgb([u as u8, v as u8, 7]));
        assert_eq!(frame_rgb(&rgb_frame(&img)).unwrap(), img);
        assert_eq!(from_png(&png(&img)).unwrap(), img);
        let d = ImageBuffer::from_fn(4, 2, |u, v| Luma([(u * 1000 + v) as u16]));
        assert_eq!(frame_depth(&depth_frame(&d)).unwrap(), d);
        assert!(frame_rgb(&depth_frame(&d)).is_err());
    }

    #[test]
    fn a_selection_with_rejected_candidates_round_trips_through_bincode() {
        use crate::select::Rejection;
        use dallebot_shm::Payload;
        let verdict = |rejected| Verdict {
            candidate: 0,
            found: 2,
            rejected,
            similarity: vec![vec![0.5, 0.25]],
            matches: vec![Some(1)],
            score: 0.25,
        };
        let s = Selected {
            attempt: 1,
            verdicts: vec![
                verdict(Some(Rejection::WrongCount {
                    expected: 3,
                    found: 2,
                })),
                verdict(Some(Rejection::Overlap { a: 0, b: 1 })),
                verdict(None),
            ],
            chosen: 2,
            candidates: Candidates {
                attempt: 1,
                first: 0,
                of: 3,
                images: vec![vec![1], vec![2], vec![1, 2, 3]],
                arrangements: vec![String::new(); 3],
                injected_failures: vec![None; 3],
                generator: "procedural (offline)".into(),
                cost: None,
            },
            goal_objects: Vec::new(),
            matches: vec![Some(0)],
        };
        let bytes = s.encode_bytes().unwrap();
        assert_eq!(Selected::decode_bytes(&bytes).unwrap(), s);
    }
}
