//! Completing a partial arrangement (paper IV-C, Table II): the poses a human accepts for the
//! missing object, and the error of a predicted pose against the closest of them.
//!
//! The error is measured as the paper does, by aligning two masks of the same object
//! instance: the object's mask in the initial image is aligned to its mask at each
//! acceptable pose (trimmed ICP, near-equal fits told apart photometrically, see [`pose`]),
//! which says how the object would have to move to get there. Comparing that move with the
//! predicted one gives the position error on the table (the two centroids projected onto the
//! table plane, metres) and the orientation error (radians); objects that look the same at
//! every turn (a plate) have no orientation error.

use crate::image_file::{self, ImageFileError};
use crate::pose;
use crate::project::Projector;
use dallebot_scene::setting::Task;
use dallebot_types::{Mask, wrap_angle};
use image::RgbImage;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The file of acceptable poses, `acceptable.json`: which object is missing, which stay, and
/// for each acceptable pose a photo of the table with the object there and its mask (a
/// PNG, the photo's size, the object's pixels non-zero). Paths are relative to the file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AcceptableFile {
    /// The missing object's noun.
    pub object: String,
    /// The nouns of the objects kept where they are.
    #[serde(default)]
    pub keep: Vec<String>,
    /// The missing object's mask in the initial image; without it, the one the pipeline's
    /// segmentation finds (which may miss a part, such as a dark handle on a dark table).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_mask: Option<PathBuf>,
    pub poses: Vec<PoseFiles>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseFiles {
    pub image: PathBuf,
    pub mask: PathBuf,
}

/// The most acceptable poses one file may list (a person gives a handful).
pub const MAX_POSES: usize = 64;
/// The largest acceptable-poses file read, bytes.
const MAX_FILE_BYTES: u64 = 1 << 20;

/// One acceptable pose, as photographed.
#[derive(Debug)]
pub struct Acceptable {
    pub image: RgbImage,
    pub mask: Mask,
}

/// Why the acceptable poses cannot be used or compared. Every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum CompleteError {
    #[error("cannot read `{path}`: {reason}")]
    Read { path: String, reason: String },
    #[error("`{path}`: {reason}")]
    Invalid { path: String, reason: String },
    #[error(transparent)]
    Image(#[from] ImageFileError),
    #[error(
        "acceptable pose {pose} (`{mask}`) does not show the missing object: aligned to its mask in the initial image, they overlap {fit:.2} (IoU) at {scale:.2} times its size; an acceptable pose must show the same object, photographed by the same camera"
    )]
    NotTheObject {
        pose: usize,
        mask: String,
        fit: f64,
        scale: f64,
    },
    #[error("projecting onto the table: {0}")]
    Project(String),
    #[error("no acceptable poses to compare with")]
    NoPoses,
}

/// Reads and checks `acceptable.json` and the photos and masks it lists.
pub fn read(path: &Path) -> Result<Acceptables, CompleteError> {
    let name = path.display().to_string();
    let invalid = |reason: String| CompleteError::Invalid {
        path: name.clone(),
        reason,
    };
    let read_err = |reason: String| CompleteError::Read {
        path: name.clone(),
        reason,
    };
    let size = std::fs::metadata(path)
        .map_err(|e| read_err(e.to_string()))?
        .len();
    if size > MAX_FILE_BYTES {
        return Err(invalid(format!(
            "{size} bytes, more than the {MAX_FILE_BYTES} an acceptable-poses file may have"
        )));
    }
    let text = std::fs::read_to_string(path).map_err(|e| read_err(e.to_string()))?;
    let file: AcceptableFile = serde_json::from_str(&text).map_err(|e| {
        invalid(format!(
            "{e}; expected {{\"object\": NOUN, \"keep\": [NOUN, ...], \"poses\": [{{\"image\": PHOTO, \"mask\": PNG}}, ...]}}"
        ))
    })?;
    if file.object.trim().is_empty() {
        return Err(invalid(
            "field `object` is empty: name the missing object".into(),
        ));
    }
    if file.poses.is_empty() || file.poses.len() > MAX_POSES {
        return Err(invalid(format!(
            "field `poses` lists {} poses; give 1 to {MAX_POSES}",
            file.poses.len()
        )));
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let poses: Vec<Acceptable> = file
        .poses
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let image = image_file::read_colour(&dir.join(&p.image))?;
            let what = format!("acceptable pose {k}");
            let mask = read_mask(&dir.join(&p.mask), &what, image.dimensions(), &p.image)?;
            Ok(Acceptable { image, mask })
        })
        .collect::<Result<_, CompleteError>>()?;
    let initial_mask = match &file.initial_mask {
        Some(m) => {
            let size = poses[0].image.dimensions();
            let photo = &file.poses[0].image;
            Some(read_mask(&dir.join(m), "initial_mask", size, photo)?)
        }
        None => None,
    };
    Ok(Acceptables {
        file,
        poses,
        initial_mask,
    })
}

/// What an acceptable-poses file holds, read and checked.
#[derive(Debug)]
pub struct Acceptables {
    pub file: AcceptableFile,
    pub poses: Vec<Acceptable>,
    pub initial_mask: Option<Mask>,
}

/// A mask PNG (non-zero pixels inside) of the size of the photo `beside`.
fn read_mask(
    path: &Path,
    what: &str,
    size: (u32, u32),
    beside: &Path,
) -> Result<Mask, CompleteError> {
    let grey = image_file::read_colour(path)?;
    let at = |reason: String| CompleteError::Invalid {
        path: path.display().to_string(),
        reason: format!("{what}: {reason}"),
    };
    if grey.dimensions() != size {
        return Err(at(format!(
            "the mask is {:?} pixels, the photo `{}` {size:?}; they must be the same size",
            grey.dimensions(),
            beside.display(),
        )));
    }
    let (w, h) = size;
    Mask::from_fn(w, h, |u, v| grey.get_pixel(u, v).0.iter().any(|&c| c > 127))
        .ok_or_else(|| at("the mask is empty: mark the object's pixels white".into()))
}

/// The predicted move of the missing object, in the image, as the plan has it: the point
/// it moves by (the centroid of the mask the pipeline found), where that point goes, and by
/// how much the object turns (radians, counter-clockwise as displayed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Predicted {
    pub from: (f64, f64),
    pub to: (f64, f64),
    pub rotation: f64,
}

impl Predicted {
    /// Where the move takes image point `p` of the object.
    pub fn apply(&self, p: (f64, f64)) -> (f64, f64) {
        let (s, c) = self.rotation.sin_cos();
        // y grows downwards: counter-clockwise as displayed is a negative turn in (u, v).
        let (dx, dy) = (p.0 - self.from.0, -(p.1 - self.from.1));
        (self.to.0 + c * dx - s * dy, self.to.1 - (s * dx + c * dy))
    }
}

/// The error of a prediction against the closest acceptable pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseError {
    /// Which acceptable pose was closest.
    pub pose: usize,
    /// Metres on the table between the predicted and the acceptable centroid.
    pub position: f64,
    /// Radians between the orientations, in [0, π]; `None` for an object that looks the same
    /// at every turn.
    pub orientation: Option<f64>,
}

/// Aligned to an acceptable pose's mask, the object must cover it this well (IoU) ...
const MIN_FIT: f64 = 0.6;
/// ... at about its own size (the same object under the same camera).
const MAX_SCALE_OFF: f64 = 0.15;

/// The error of `predicted` against the closest of `acceptable` (by position, then
/// orientation), the object being `mask` in `initial` (which `predicted` moves rigidly).
pub fn error(
    initial: &RgbImage,
    mask: &Mask,
    predicted: Predicted,
    acceptable: &[Acceptable],
    names: &[PoseFiles],
    projector: &Projector,
) -> Result<PoseError, CompleteError> {
    // What layout takes for round (a plate) looks the same at every turn.
    let round = crate::layout::Footprint::of(mask).round();
    let on_table = |(u, v): (f64, f64)| {
        projector
            .to_base(u, v)
            .map_err(|e| CompleteError::Project(e.to_string()))
    };
    let at = on_table(predicted.apply(mask.centroid()))?;
    let mut best: Option<PoseError> = None;
    for (k, a) in acceptable.iter().enumerate() {
        let t = pose::estimate(initial, mask, &a.image, &a.mask, &pose::Params::default());
        if t.fit < MIN_FIT || (t.scale - 1.0).abs() > MAX_SCALE_OFF {
            return Err(CompleteError::NotTheObject {
                pose: k,
                mask: names
                    .get(k)
                    .map_or(String::new(), |n| n.mask.display().to_string()),
                fit: t.fit,
                scale: t.scale,
            });
        }
        let there = on_table((t.goal_x, t.goal_y))?;
        let e = PoseError {
            pose: k,
            position: (there.x - at.x).hypot(there.y - at.y),
            orientation: (!round).then(|| wrap_angle(t.rotation - predicted.rotation).abs()),
        };
        let closer = best.is_none_or(|b| {
            (e.position, e.orientation.unwrap_or(0.0)) < (b.position, b.orientation.unwrap_or(0.0))
        });
        if closer {
            best = Some(e);
        }
    }
    best.ok_or(CompleteError::NoPoses)
}

/// The median of `xs` (the mean of the middle two for an even count); `None` when empty.
pub fn median(xs: &[f64]) -> Option<f64> {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    (n > 0).then(|| {
        if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    })
}

/// An object's figures in the paper: its noun, centimetres and degrees.
pub type PaperCell = (&'static str, f64, Option<f64>);

/// The paper's Table II: per method, per object (Fork, Plate, Spoon, Knife), the median
/// position error (cm) and orientation error (degrees; none for the plate) over ten users.
pub const PAPER_TABLE_II: [(&str, [PaperCell; 4]); 3] = [
    (
        "rand-no-coll",
        [
            ("fork", 25.85, Some(70.32)),
            ("plate", 10.78, None),
            ("spoon", 27.47, Some(42.56)),
            ("knife", 23.51, Some(99.32)),
        ],
    ),
    (
        "geometric",
        [
            ("fork", 15.59, Some(40.57)),
            ("plate", 2.29, None),
            ("spoon", 23.83, Some(86.11)),
            ("knife", 11.58, Some(1.47)),
        ],
    ),
    (
        "dall-e-bot",
        [
            ("fork", 4.95, Some(1.26)),
            ("plate", 1.28, None),
            ("spoon", 2.13, Some(2.72)),
            ("knife", 2.1, Some(3.27)),
        ],
    ),
];

/// One method's figures for one object over all users: medians of the errors of the runs
/// that gave a pose, and how many did not.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    pub method: String,
    pub object: String,
    /// Median position error, centimetres.
    pub position_cm: Option<f64>,
    /// Median orientation error, degrees (none for objects without orientation).
    pub orientation_deg: Option<f64>,
    pub runs: usize,
    pub failed: usize,
}

/// Table II's cells from every run's `(method, object, error)`, a failed run having no
/// error; in the order methods and objects first appear.
pub fn table(runs: &[(String, String, Option<PoseError>)]) -> Vec<Cell> {
    let mut cells: Vec<Cell> = Vec::new();
    for (method, object, _) in runs {
        if cells
            .iter()
            .any(|c| &c.method == method && &c.object == object)
        {
            continue;
        }
        let errors: Vec<Option<PoseError>> = runs
            .iter()
            .filter(|(m, o, _)| m == method && o == object)
            .map(|(_, _, e)| *e)
            .collect();
        let ok: Vec<PoseError> = errors.iter().flatten().copied().collect();
        let positions: Vec<f64> = ok.iter().map(|e| 100.0 * e.position).collect();
        let orientations: Vec<f64> = ok
            .iter()
            .filter_map(|e| e.orientation.map(f64::to_degrees))
            .collect();
        cells.push(Cell {
            method: method.clone(),
            object: object.clone(),
            position_cm: median(&positions),
            orientation_deg: median(&orientations),
            runs: errors.len(),
            failed: errors.len() - ok.len(),
        });
    }
    cells
}

/// Writes a synthetic completion task as a user would lay it out: `rgb.png`, `depth.png`,
/// `camera.json` and the rest of [`dallebot_scene::write`] for the initial scene, and
/// `acceptable.json` with a rendered photo and mask per acceptable pose.
pub fn write_task(dir: &Path, task: &Task) -> Result<AcceptableFile, dallebot_scene::WriteError> {
    let view = dallebot_scene::render(&task.initial);
    dallebot_scene::write(dir, &task.initial, &view)?;
    let fail = |p: &Path, e: &dyn std::fmt::Display| dallebot_scene::WriteError::Write {
        path: p.display().to_string(),
        detail: e.to_string(),
    };
    let noun = |k: usize| task.initial.objects[k].instance.class.to_string();
    let mut poses = Vec::new();
    for (n, &pose) in task.acceptable.iter().enumerate() {
        let view = dallebot_scene::render(&task.with_missing_at(pose));
        let files = PoseFiles {
            image: format!("acceptable-{n}.png").into(),
            mask: format!("acceptable-{n}-mask.png").into(),
        };
        let p = dir.join(&files.image);
        view.rgb.save(&p).map_err(|e| fail(&p, &e))?;
        let p = dir.join(&files.mask);
        view.mask(task.missing).save(&p).map_err(|e| fail(&p, &e))?;
        poses.push(files);
    }
    let file = AcceptableFile {
        object: noun(task.missing),
        keep: (0..task.initial.objects.len())
            .filter(|&k| k != task.missing)
            .map(noun)
            .collect(),
        // The object's mask as rendered: the figures measure placing, not segmentation.
        initial_mask: Some(format!("mask_{}.png", task.missing).into()),
        poses,
    };
    let p = dir.join("acceptable.json");
    let json = serde_json::to_string_pretty(&file).expect("an acceptable-poses file serialises");
    std::fs::write(&p, json).map_err(|e| fail(&p, &e))?;
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::project;
    use dallebot_scene::setting;

    /// The fork's task of the setting of `seed`, written to `dir` and read back, with the
    /// projector of its camera and the fork's mask in the initial view.
    struct Written {
        task: Task,
        initial: RgbImage,
        mask: Mask,
        file: AcceptableFile,
        poses: Vec<Acceptable>,
        projector: Projector,
    }

    fn written(seed: u64, missing: usize, dir: &Path) -> Written {
        let s = setting::setting(seed, 0.64, 700);
        let task = setting::task(&s, missing, seed).unwrap();
        write_task(dir, &task).unwrap();
        let Acceptables { file, poses, .. } = read(&dir.join("acceptable.json")).unwrap();
        let view = dallebot_scene::render(&task.initial);
        let cam = task.initial.camera;
        let projector = Projector {
            intrinsics: cam.intrinsics,
            plane: project::fit_table_plane(&view.depth, &cam.intrinsics, 0.004).unwrap(),
            camera_to_base: project::default_camera_to_base(&cam.camera_to_table),
            assumed: false,
        };
        let grey = view.mask(missing);
        let mask = Mask::from_fn(700, 700, |u, v| grey.get_pixel(u, v).0[0] > 0).unwrap();
        Written {
            task,
            initial: view.rgb,
            mask,
            file,
            poses,
            projector,
        }
    }

    /// The prediction that puts the object exactly at acceptable pose `k`, shifted by
    /// `shift` pixels and turned by `turn` more.
    fn predicting(w: &Written, k: usize, shift: (f64, f64), turn: f64) -> Predicted {
        let (cu, cv) = w.poses[k].mask.centroid();
        let from = w.task.initial.objects[w.task.missing].pose.theta;
        Predicted {
            from: w.mask.centroid(),
            to: (cu + shift.0, cv + shift.1),
            rotation: wrap_angle(w.task.acceptable[k].theta - from + turn),
        }
    }

    fn error_of(w: &Written, p: Predicted) -> PoseError {
        error(
            &w.initial,
            &w.mask,
            p,
            &w.poses,
            &w.file.poses,
            &w.projector,
        )
        .unwrap()
    }

    #[test]
    fn a_prediction_at_an_acceptable_pose_has_no_error_and_a_moved_one_its_move() {
        let dir = tempfile::tempdir().unwrap();
        let w = written(3, 1, dir.path());
        assert_eq!(w.file.object, "fork");
        assert_eq!(w.file.keep, ["plate", "knife", "spoon"]);
        let mpp = w.task.initial.camera.metres_per_pixel();
        for k in 0..w.poses.len() {
            let e = error_of(&w, predicting(&w, k, (0.0, 0.0), 0.0));
            assert_eq!(e.pose, k);
            assert!(e.position < 0.002, "pose {k}: {e:?}");
            assert!(
                e.orientation.unwrap() < 1f64.to_radians(),
                "pose {k}: {e:?}"
            );
        }
        // 30 pixels off and turned by 10 degrees: that far from the own pose, unless
        // another acceptable pose is nearer.
        let e = error_of(&w, predicting(&w, 0, (30.0, 0.0), 10f64.to_radians()));
        assert!(e.position <= 30.0 * mpp + 0.002, "{e:?}");
        if e.pose == 0 {
            assert!((e.position - 30.0 * mpp).abs() < 0.002, "{e:?}");
            assert!(
                (e.orientation.unwrap().to_degrees() - 10.0).abs() < 1.0,
                "{e:?}"
            );
        }
        // Turned right round, a fork is 180 degrees off.
        let e = error_of(&w, predicting(&w, 0, (0.0, 0.0), std::f64::consts::PI));
        assert!(e.orientation.unwrap().to_degrees() > 178.0, "{e:?}");
    }

    #[test]
    fn a_predicted_move_turns_about_its_point_counter_clockwise_as_displayed() {
        let p = Predicted {
            from: (10.0, 10.0),
            to: (100.0, 50.0),
            rotation: std::f64::consts::FRAC_PI_2,
        };
        let near = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1) < 1e-9;
        assert!(near(p.apply((10.0, 10.0)), (100.0, 50.0)));
        // A point to the right of `from` ends above `to` (smaller v).
        assert!(near(p.apply((15.0, 10.0)), (100.0, 45.0)));
    }

    #[test]
    fn the_written_task_names_the_objects_mask_in_the_initial_image() {
        let dir = tempfile::tempdir().unwrap();
        let w = written(3, 2, dir.path());
        let a = read(&dir.path().join("acceptable.json")).unwrap();
        assert_eq!(a.file.initial_mask, Some("mask_2.png".into()));
        assert_eq!(a.initial_mask.unwrap(), w.mask);
    }

    #[test]
    fn a_plate_has_no_orientation_error() {
        let dir = tempfile::tempdir().unwrap();
        let w = written(5, 0, dir.path());
        let e = error_of(&w, predicting(&w, 0, (0.0, -20.0), 0.5));
        assert_eq!(e.orientation, None);
        assert!((e.position - 20.0 * w.task.initial.camera.metres_per_pixel()).abs() < 0.002);
    }

    #[test]
    fn a_mask_of_another_object_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = written(3, 1, dir.path());
        // The plate's mask given as the fork's acceptable pose.
        let plate = written(3, 0, &dir.path().join("plate"));
        w.poses[0].mask = plate.mask;
        let e = error(
            &w.initial,
            &w.mask,
            predicting(&w, 0, (0.0, 0.0), 0.0),
            &w.poses,
            &w.file.poses,
            &w.projector,
        )
        .unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains(
                "acceptable pose 0 (`acceptable-0-mask.png`) does not show the missing object"
            ),
            "{text}"
        );
    }

    #[test]
    fn bad_files_are_refused_with_the_file_and_what_to_do() {
        let dir = tempfile::tempdir().unwrap();
        written(3, 1, dir.path());
        let path = dir.path().join("acceptable.json");
        let refused = |text: &str| {
            std::fs::write(&path, text).unwrap();
            match read(&path) {
                Err(e) => e.to_string(),
                Ok(_) => panic!("accepted {text}"),
            }
        };
        let e = refused(r#"{"object": "fork", "poses": [], "keep": []}"#);
        assert!(
            e.contains("acceptable.json") && e.contains("give 1 to 64"),
            "{e}"
        );
        let e = refused(r#"{"object": "fork", "poses": [{"image": "rgb.png"}]}"#);
        assert!(
            e.contains("missing field `mask`") && e.contains("line 1"),
            "{e}"
        );
        let e = refused(r#"{"object": "fork", "pose": []}"#);
        assert!(e.contains("unknown field `pose`"), "{e}");
        let e = refused(r#"{"object": "", "poses": [{"image": "rgb.png", "mask": "mask_0.png"}]}"#);
        assert!(e.contains("`object` is empty"), "{e}");
        let e = refused(
            r#"{"object": "fork", "poses": [{"image": "rgb.png", "mask": "nothing.png"}]}"#,
        );
        assert!(e.contains("nothing.png"), "{e}");
        let black = image::GrayImage::new(700, 700);
        black.save(dir.path().join("black.png")).unwrap();
        let e =
            refused(r#"{"object": "fork", "poses": [{"image": "rgb.png", "mask": "black.png"}]}"#);
        assert!(
            e.contains("black.png") && e.contains("acceptable pose 0: the mask is empty"),
            "{e}"
        );
        image::GrayImage::new(70, 70)
            .save(dir.path().join("small.png"))
            .unwrap();
        let e =
            refused(r#"{"object": "fork", "poses": [{"image": "rgb.png", "mask": "small.png"}]}"#);
        assert!(e.contains("must be the same size"), "{e}");
        std::fs::write(&path, vec![b' '; 2 << 20]).unwrap();
        assert!(
            read(&path)
                .unwrap_err()
                .to_string()
                .contains("more than the")
        );
    }

    #[test]
    fn the_table_takes_medians_per_method_and_object_and_counts_failures() {
        let e = |position: f64, deg: Option<f64>| {
            Some(PoseError {
                pose: 0,
                position,
                orientation: deg.map(f64::to_radians),
            })
        };
        let run = |m: &str, o: &str, e| (m.to_owned(), o.to_owned(), e);
        let cells = table(&[
            run("geometric", "fork", e(0.01, Some(10.0))),
            run("geometric", "plate", e(0.05, None)),
            run("geometric", "fork", e(0.03, Some(30.0))),
            run("geometric", "fork", None),
            run("dall-e-bot", "fork", e(0.02, Some(2.0))),
        ]);
        assert_eq!(cells.len(), 3);
        let fork = &cells[0];
        assert_eq!(
            (fork.method.as_str(), fork.object.as_str()),
            ("geometric", "fork")
        );
        assert!((fork.position_cm.unwrap() - 2.0).abs() < 1e-9);
        assert!((fork.orientation_deg.unwrap() - 20.0).abs() < 1e-9);
        assert_eq!((fork.runs, fork.failed), (3, 1));
        assert_eq!(cells[1].orientation_deg, None);
        assert_eq!(cells[2].method, "dall-e-bot");
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
    }
}
