//! Object proposals from a learned detector: NanoDet-m (COCO) through ONNX Runtime, used
//! class-blind (its boxes say where objects are; its class names are often wrong on a
//! table, so they are only a hint for the describer).
//!
//! NanoDet's head gives, per cell of three grids (strides 8, 16, 32 on a 416 x 416 input),
//! 80 class scores (sigmoid already applied) and for each side of the box a distribution
//! over 11 distances (generalised focal loss): the distance is the distribution's mean in
//! strides, from the cell centre at (i + 0.5) * stride.

use crate::models::Models;
use crate::onnx::{Model, OnnxError, Threads, planar_input};
use image::RgbImage;

/// The model's name in the manifest.
pub const MODEL: &str = "nanodet-m-coco";
/// Input side, pixels.
pub const SIDE: u32 = 416;
const STRIDES: [u32; 3] = [8, 16, 32];
const BINS: usize = 11;
/// The training set's per-channel statistics, in the model's BGR order.
const MEAN_BGR: [f32; 3] = [103.53, 116.28, 123.675];
const STD_BGR: [f32; 3] = [57.375, 57.12, 58.395];

/// The 80 COCO classes in the model's order.
pub const COCO: [&str; 80] = [
    "person",
    "bicycle",
    "car",
    "motorcycle",
    "airplane",
    "bus",
    "train",
    "truck",
    "boat",
    "traffic light",
    "fire hydrant",
    "stop sign",
    "parking meter",
    "bench",
    "bird",
    "cat",
    "dog",
    "horse",
    "sheep",
    "cow",
    "elephant",
    "bear",
    "zebra",
    "giraffe",
    "backpack",
    "umbrella",
    "handbag",
    "tie",
    "suitcase",
    "frisbee",
    "skis",
    "snowboard",
    "sports ball",
    "kite",
    "baseball bat",
    "baseball glove",
    "skateboard",
    "surfboard",
    "tennis racket",
    "bottle",
    "wine glass",
    "cup",
    "fork",
    "knife",
    "spoon",
    "bowl",
    "banana",
    "apple",
    "sandwich",
    "orange",
    "broccoli",
    "carrot",
    "hot dog",
    "pizza",
    "donut",
    "cake",
    "chair",
    "couch",
    "potted plant",
    "bed",
    "dining table",
    "toilet",
    "tv",
    "laptop",
    "mouse",
    "remote",
    "keyboard",
    "cell phone",
    "microwave",
    "oven",
    "toaster",
    "sink",
    "refrigerator",
    "book",
    "clock",
    "vase",
    "scissors",
    "teddy bear",
    "hair drier",
    "toothbrush",
];

/// A proposal: a box in image pixels (x0, y0 inclusive corner; x1, y1 exclusive), its best
/// class score and that class.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    pub x0: f32,
    pub y0: f32,
    pub x1: f32,
    pub y1: f32,
    pub score: f32,
    pub class: usize,
}

impl Detection {
    pub fn area(&self) -> f32 {
        (self.x1 - self.x0).max(0.0) * (self.y1 - self.y0).max(0.0)
    }

    pub fn iou(&self, o: &Detection) -> f32 {
        let w = (self.x1.min(o.x1) - self.x0.max(o.x0)).max(0.0);
        let h = (self.y1.min(o.y1) - self.y0.max(o.y0)).max(0.0);
        let inter = w * h;
        let union = self.area() + o.area() - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }
}

/// Which proposals are kept.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectParams {
    /// Lowest best-class score.
    pub min_score: f32,
    /// Boxes covering more of the image than this are the table or the scene, not objects.
    pub max_area_fraction: f32,
    /// Of two boxes overlapping more than this (IoU), whatever their classes, the weaker goes.
    pub nms_iou: f32,
}

impl Default for DetectParams {
    fn default() -> Self {
        DetectParams {
            min_score: 0.15,
            max_area_fraction: 0.5,
            nms_iou: 0.5,
        }
    }
}

/// One grid of the head's output: its stride, its cells' class scores (cells x 80) and
/// side distributions (cells x 4 x 11).
pub struct Level<'a> {
    pub stride: u32,
    pub scores: &'a [f32],
    pub distributions: &'a [f32],
}

/// Every cell whose best class scores at least `min_score`, as a box on the model's input;
/// or why the head's outputs do not have a grid's sizes.
pub fn decode(levels: &[Level], min_score: f32) -> Result<Vec<Detection>, String> {
    let classes = COCO.len();
    let mut out = Vec::new();
    for level in levels {
        let grid = (SIDE / level.stride) as usize;
        let cells = grid * grid;
        if level.scores.len() != cells * classes || level.distributions.len() != cells * 4 * BINS {
            return Err(format!(
                "stride {}: {} scores and {} distribution values, expected {} and {}",
                level.stride,
                level.scores.len(),
                level.distributions.len(),
                cells * classes,
                cells * 4 * BINS
            ));
        }
        let s = level.stride as f32;
        for (cell, scores) in level.scores.chunks_exact(classes).enumerate() {
            let (class, &score) = scores
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .expect("80 classes");
            if score < min_score {
                continue;
            }
            let d = &level.distributions[cell * 4 * BINS..(cell + 1) * 4 * BINS];
            let side = |k: usize| expected_bin(&d[k * BINS..(k + 1) * BINS]) * s;
            let (cx, cy) = (
                ((cell % grid) as f32 + 0.5) * s,
                ((cell / grid) as f32 + 0.5) * s,
            );
            out.push(Detection {
                x0: cx - side(0),
                y0: cy - side(1),
                x1: cx + side(2),
                y1: cy + side(3),
                score,
                class,
            });
        }
    }
    Ok(out)
}

/// The mean bin of a softmax over `logits`.
fn expected_bin(logits: &[f32]) -> f32 {
    let max = logits.iter().copied().fold(f32::MIN, f32::max);
    let (mut sum, mut mean) = (0.0, 0.0);
    for (k, &l) in logits.iter().enumerate() {
        let e = (l - max).exp();
        sum += e;
        mean += e * k as f32;
    }
    mean / sum
}

/// Non-maximum suppression across classes: strongest first, each dropping the boxes it
/// overlaps by more than `iou`. Ties keep the earlier box, so the result is deterministic.
pub fn nms(mut dets: Vec<Detection>, iou: f32) -> Vec<Detection> {
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Detection> = Vec::new();
    for d in dets {
        if kept.iter().all(|k| k.iou(&d) <= iou) {
            kept.push(d);
        }
    }
    kept
}

/// The image as the model's input: resized to 416 x 416 (bilinear), BGR, normalised, planar.
pub fn preprocess(img: &RgbImage, out: &mut Vec<f32>) {
    planar_input(img, (SIDE, SIDE), [2, 1, 0], 1.0, MEAN_BGR, STD_BGR, out);
}

/// NanoDet-m loaded once, with its input buffer reused between images.
pub struct NanoDet {
    model: Model,
    input: Vec<f32>,
}

impl NanoDet {
    pub fn load(models: &Models, threads: Threads) -> Result<NanoDet, OnnxError> {
        let model = Model::load(models, MODEL, threads)?;
        // `detect` reads three score grids, then three distribution grids.
        let outputs = model.entry.outputs.len();
        if outputs != 2 * STRIDES.len() {
            return Err(model.breaks_contract(format!(
                "the manifest gives {outputs} outputs; NanoDet's head has 6"
            )));
        }
        Ok(NanoDet {
            model,
            input: Vec::new(),
        })
    }

    /// The proposals in `img`, in image pixels, strongest first.
    pub fn detect(
        &mut self,
        img: &RgbImage,
        p: &DetectParams,
    ) -> Result<Vec<Detection>, OnnxError> {
        preprocess(img, &mut self.input);
        let side = SIDE as usize;
        let raw = self
            .model
            .run(&self.input, &[1, 3, side, side], |outputs| {
                // The manifest lists the three score grids, then the three distribution grids.
                let levels: Vec<Level> = STRIDES
                    .iter()
                    .enumerate()
                    .map(|(k, &stride)| Level {
                        stride,
                        scores: outputs[k].1,
                        distributions: outputs[k + 3].1,
                    })
                    .collect();
                decode(&levels, p.min_score)
            })?
            .map_err(|reason| OnnxError::Run {
                name: MODEL.to_owned(),
                reason,
            })?;
        let (sx, sy) = (
            img.width() as f32 / SIDE as f32,
            img.height() as f32 / SIDE as f32,
        );
        let image_area = (img.width() * img.height()) as f32;
        let in_image: Vec<Detection> = raw
            .into_iter()
            .map(|d| Detection {
                x0: (d.x0 * sx).max(0.0),
                y0: (d.y0 * sy).max(0.0),
                x1: (d.x1 * sx).min(img.width() as f32),
                y1: (d.y1 * sy).min(img.height() as f32),
                ..d
            })
            .filter(|d| d.area() > 0.0 && d.area() <= p.max_area_fraction * image_area)
            .collect();
        Ok(nms(in_image, p.nms_iou))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Logits whose softmax puts (almost) all weight on bin `k`.
    fn peaked(k: usize) -> [f32; BINS] {
        let mut l = [-30.0; BINS];
        l[k] = 30.0;
        l
    }

    #[test]
    fn a_cell_decodes_to_its_box_around_the_cell_centre() {
        // Stride 32: a 13 x 13 grid; a cell at column 2, row 1 (centre 80, 48).
        let cells = 13 * 13;
        let mut scores = vec![0.0f32; cells * 80];
        let mut dists = vec![0.0f32; cells * 44];
        let cell = 13 + 2;
        scores[cell * 80 + 41] = 0.9; // cup
        scores[cell * 80 + 45] = 0.3;
        for (side, k) in [1usize, 2, 3, 0].into_iter().enumerate() {
            dists[cell * 44 + side * 11..cell * 44 + side * 11 + 11].copy_from_slice(&peaked(k));
        }
        let level = Level {
            stride: 32,
            scores: &scores,
            distributions: &dists,
        };
        let d = decode(&[level], 0.15).unwrap();
        assert_eq!(d.len(), 1);
        let d = d[0];
        assert_eq!((d.class, d.score), (41, 0.9));
        // left 1, top 2, right 3, bottom 0 strides from (80, 48).
        for (got, want) in [(d.x0, 48.0), (d.y0, -16.0), (d.x1, 176.0), (d.y1, 48.0)] {
            assert!((got - want).abs() < 1e-3, "{got} vs {want}");
        }
        // Outputs of the wrong size are an error, not a panic.
        let short = Level {
            stride: 32,
            scores: &scores[..80],
            distributions: &dists,
        };
        assert!(
            decode(&[short], 0.15)
                .unwrap_err()
                .contains("stride 32: 80 scores")
        );
        // A uniform distribution's mean is the middle bin.
        assert!((expected_bin(&[0.0; BINS]) - 5.0).abs() < 1e-6);
    }

    #[test]
    fn suppression_keeps_the_strongest_of_overlapping_boxes_whatever_their_class() {
        let b = |x0: f32, score: f32, class: usize| Detection {
            x0,
            y0: 0.0,
            x1: x0 + 10.0,
            y1: 10.0,
            score,
            class,
        };
        let kept = nms(vec![b(0.0, 0.5, 1), b(1.0, 0.9, 2), b(30.0, 0.2, 3)], 0.5);
        assert_eq!(kept, vec![b(1.0, 0.9, 2), b(30.0, 0.2, 3)]);
    }
}
