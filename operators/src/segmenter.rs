//! The segmentation seam: what finds the objects of an image, for the real scene and for
//! every generated candidate alike.
//!
//! - `classical`: the table model and its departures ([`crate::segment`]).
//! - `onnx`: the detector's proposals (NanoDet-m, class-blind), each given a mask from its
//!   box ([`crate::boxmask`]).
//! - `fused`: the classical segments, confirmed by the proposals that cover them, split where
//!   two proposals lie in one segment (touching objects), and the proposals that cover no
//!   segment added with a mask from their box; a segment no proposal confirms stays only
//!   when it stands out clearly.

use crate::boxmask::{BoxMaskParams, box_mask};
use crate::detect::{COCO, DetectParams, Detection, NanoDet};
use crate::models::Models;
use crate::onnx::{OnnxError, Threads};
use crate::segment::{self, Hint, Segment, Segmentation};
use dallebot_types::Mask;
use image::RgbImage;
use std::sync::Mutex;

#[derive(Debug, thiserror::Error)]
pub enum SegmentError {
    #[error(transparent)]
    Onnx(#[from] OnnxError),
}

/// Finds the objects of an image. Built once per node; shared by the threads that analyse
/// candidates.
pub trait Segmenter: Send + Sync {
    /// The backend's name, as the node parameter spells it.
    fn backend(&self) -> &'static str;
    fn segment(&self, img: &RgbImage) -> Result<Segmentation, SegmentError>;
}

/// The table model alone.
pub struct Classical(pub segment::Params);

impl Segmenter for Classical {
    fn backend(&self) -> &'static str {
        "classical"
    }
    fn segment(&self, img: &RgbImage) -> Result<Segmentation, SegmentError> {
        Ok(segment::segment(img, &self.0))
    }
}

/// COCO's classes of what objects lie on: a proposal of one of them is the table (or a
/// stretch of it), not an object on it.
pub const SURFACES: [&str; 4] = ["dining table", "bed", "couch", "bench"];

/// Tunables of the fusion of segments and proposals.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FuseParams {
    /// Box IoU from which a proposal confirms a segment.
    pub confirm_iou: f32,
    /// A proposal is part of a segment when this share of its box lies in the segment's box
    /// and the segment's mask covers `part_cover` of the box (a large segment curling
    /// round the image's edge does not swallow what lies in its box but not on it).
    pub part_inside: f32,
    pub part_cover: f32,
    /// The parts must cover this share of the segment for it to be split by them.
    pub split_cover: f32,
    /// A segment no proposal confirms stays from this confidence ([`Segment::confidence`]).
    pub keep_unconfirmed: f32,
    /// A proposal's mask that shares more than this with objects already found is dropped
    /// (otherwise the shared pixels are taken out of it).
    pub max_shared: f32,
    /// When the proposals' boxes cover more than this share of the image, it is a close-up
    /// (fruit filling the frame): the table model, fitted mostly to objects, is not used
    /// for the boxes' masks.
    pub close_up: f32,
}

impl Default for FuseParams {
    fn default() -> Self {
        FuseParams {
            confirm_iou: 0.5,
            part_inside: 0.7,
            part_cover: 0.5,
            split_cover: 0.6,
            keep_unconfirmed: 0.75,
            max_shared: 0.5,
            close_up: 0.6,
        }
    }
}

/// Proposals of the detector, with masks from their boxes (`onnx`) or fused with the
/// classical segments (`fused`).
pub struct Proposals {
    detector: Mutex<NanoDet>,
    pub fused: bool,
    pub detect: DetectParams,
    pub masks: BoxMaskParams,
    pub classical: segment::Params,
    pub fuse: FuseParams,
}

impl Proposals {
    pub fn load(models: &Models, threads: Threads, fused: bool) -> Result<Self, OnnxError> {
        Ok(Proposals {
            detector: Mutex::new(NanoDet::load(models, threads)?),
            fused,
            detect: DetectParams::default(),
            masks: BoxMaskParams::default(),
            classical: segment::Params::default(),
            fuse: FuseParams::default(),
        })
    }
}

impl Segmenter for Proposals {
    fn backend(&self) -> &'static str {
        if self.fused { "fused" } else { "onnx" }
    }

    fn segment(&self, img: &RgbImage) -> Result<Segmentation, SegmentError> {
        let dets: Vec<Detection> = {
            let mut d = self.detector.lock().unwrap_or_else(|p| p.into_inner());
            d.detect(img, &self.detect)?
        }
        .into_iter()
        .filter(|d| !COCO.get(d.class).is_some_and(|c| SURFACES.contains(c)))
        .collect();
        let z = segment::departures(img);
        let mut seg = segment::segment_departures(img, &z, &self.classical);
        let masks = BoxMaskParams {
            table_model: box_cover(&dets, img.width(), img.height()) <= self.fuse.close_up,
            ..self.masks
        };
        let kept = if self.fused {
            fuse(img, &z, &seg, &dets, &masks, &self.fuse)
        } else {
            from_boxes(img, &z, &dets, &[], &masks, &self.fuse)
        };
        seg.objects = kept;
        Ok(seg)
    }
}

/// The share of a `w` x `h` image inside at least one of the proposals' boxes.
fn box_cover(dets: &[Detection], w: u32, h: u32) -> f32 {
    let inside = |u: u32, v: u32| {
        let (x, y) = (u as f32 + 0.5, v as f32 + 0.5);
        dets.iter()
            .any(|d| (d.x0..d.x1).contains(&x) && (d.y0..d.y1).contains(&y))
    };
    // Every fourth pixel each way is plenty for a share.
    let (mut n, mut covered) = (0u32, 0u32);
    for v in (0..h).step_by(4) {
        for u in (0..w).step_by(4) {
            n += 1;
            covered += inside(u, v) as u32;
        }
    }
    covered as f32 / n.max(1) as f32
}

fn bbox_of(m: &Mask) -> [f32; 4] {
    let (x0, y0, x1, y1) = m.bbox();
    [x0 as f32, y0 as f32, x1 as f32, y1 as f32]
}

fn boxes_iou(a: [f32; 4], b: [f32; 4]) -> f32 {
    let (w, h) = (
        (a[2].min(b[2]) - a[0].max(b[0])).max(0.0),
        (a[3].min(b[3]) - a[1].max(b[1])).max(0.0),
    );
    let area = |r: [f32; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    let union = area(a) + area(b) - w * h;
    if union > 0.0 { w * h / union } else { 0.0 }
}

/// The share of `a`'s area inside `b`.
fn inside(a: [f32; 4], b: [f32; 4]) -> f32 {
    let (w, h) = (
        (a[2].min(b[2]) - a[0].max(b[0])).max(0.0),
        (a[3].min(b[3]) - a[1].max(b[1])).max(0.0),
    );
    let area = (a[2] - a[0]) * (a[3] - a[1]);
    if area > 0.0 { w * h / area } else { 0.0 }
}

/// The share of box `b`'s pixels that `m` covers.
fn covered(m: &Mask, b: [f32; 4]) -> f32 {
    let (x0, y0) = (b[0].max(0.0).floor() as i64, b[1].max(0.0).floor() as i64);
    let (x1, y1) = (b[2].ceil() as i64, b[3].ceil() as i64);
    let area = ((x1 - x0).max(0) * (y1 - y0).max(0)) as f32;
    if area == 0.0 {
        return 0.0;
    }
    let inside = (y0..y1)
        .flat_map(|v| (x0..x1).map(move |u| (u, v)))
        .filter(|&(u, v)| m.get(u, v))
        .count();
    inside as f32 / area
}

fn det_box(d: &Detection) -> [f32; 4] {
    [d.x0, d.y0, d.x1, d.y1]
}

fn hint(d: &Detection) -> Option<Hint> {
    COCO.get(d.class).map(|c| Hint {
        class: c.to_string(),
        score: d.score,
    })
}

fn segment_of(mask: Mask, confidence: f32, hint: Option<Hint>) -> Segment {
    Segment {
        area: mask.area(),
        mask,
        confidence,
        hint,
    }
}

/// The segment's pixels divided between the boxes of `parts`: each pixel to the box it lies
/// in, or, in several or none, to the box whose centre is nearest in units of its size.
fn split_by_boxes(mask: &Mask, parts: &[[f32; 4]], w: u32, h: u32) -> Vec<Mask> {
    let owner = |u: u32, v: u32| -> usize {
        let (x, y) = (u as f32 + 0.5, v as f32 + 0.5);
        let within: Vec<usize> = (0..parts.len())
            .filter(|&k| {
                let b = parts[k];
                (b[0]..b[2]).contains(&x) && (b[1]..b[3]).contains(&y)
            })
            .collect();
        let near = |k: &usize| {
            let b = parts[*k];
            let (cx, cy) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
            let (sx, sy) = ((b[2] - b[0]).max(1.0), (b[3] - b[1]).max(1.0));
            ((x - cx) / sx).hypot((y - cy) / sy)
        };
        let pool: Vec<usize> = if within.len() == 1 {
            return within[0];
        } else if within.is_empty() {
            (0..parts.len()).collect()
        } else {
            within
        };
        pool.into_iter()
            .min_by(|a, b| near(a).total_cmp(&near(b)).then(a.cmp(b)))
            .unwrap_or(0)
    };
    (0..parts.len())
        .filter_map(|k| {
            Mask::from_fn(w, h, |u, v| {
                mask.get(u as i64, v as i64) && owner(u, v) == k
            })
        })
        .collect()
}

/// Masks from the proposals' boxes, strongest first; pixels already taken by `taken` or by a
/// stronger proposal are taken out, and a mask that loses more than `max_shared` goes.
fn from_boxes(
    img: &RgbImage,
    z: &[f32],
    dets: &[Detection],
    taken: &[Segment],
    masks: &BoxMaskParams,
    p: &FuseParams,
) -> Vec<Segment> {
    let (w, h) = img.dimensions();
    let mut out: Vec<Segment> = taken.to_vec();
    for d in dets {
        let Some(m) = box_mask(img, z, det_box(d), masks) else {
            continue;
        };
        let shared: u64 = out.iter().map(|s| s.mask.overlap(&m)).sum();
        if shared as f32 > p.max_shared * m.area() as f32 {
            continue;
        }
        let own = if shared == 0 {
            Some(m)
        } else {
            Mask::from_fn(w, h, |u, v| {
                m.get(u as i64, v as i64) && out.iter().all(|s| !s.mask.get(u as i64, v as i64))
            })
        };
        if let Some(own) = own {
            out.push(segment_of(own, d.score, hint(d)));
        }
    }
    sort(&mut out);
    out
}

/// The classical segments and the proposals, fused (see the module's documentation).
pub fn fuse(
    img: &RgbImage,
    z: &[f32],
    seg: &Segmentation,
    dets: &[Detection],
    masks: &BoxMaskParams,
    p: &FuseParams,
) -> Vec<Segment> {
    let (w, h) = img.dimensions();
    let mut used = vec![false; dets.len()];
    let mut kept = Vec::new();
    for s in &seg.objects {
        let sb = bbox_of(&s.mask);
        let confirming = (0..dets.len())
            .filter(|&k| boxes_iou(det_box(&dets[k]), sb) >= p.confirm_iou)
            .max_by(|&a, &b| {
                let (ia, ib) = (
                    boxes_iou(det_box(&dets[a]), sb),
                    boxes_iou(det_box(&dets[b]), sb),
                );
                ia.total_cmp(&ib).then(b.cmp(&a))
            });
        let parts: Vec<usize> = (0..dets.len())
            .filter(|&k| {
                let b = det_box(&dets[k]);
                Some(k) != confirming
                    && inside(b, sb) >= p.part_inside
                    && covered(&s.mask, b) >= p.part_cover
            })
            .collect();
        let cover = |ks: &[usize]| {
            let boxes: Vec<[f32; 4]> = ks.iter().map(|&k| det_box(&dets[k])).collect();
            s.mask
                .pixels()
                .filter(|&(u, v)| {
                    let (x, y) = (u as f32 + 0.5, v as f32 + 0.5);
                    boxes
                        .iter()
                        .any(|b| (b[0]..b[2]).contains(&x) && (b[1]..b[3]).contains(&y))
                })
                .count() as f32
                / s.area.max(1) as f32
        };
        if parts.len() >= 2 && cover(&parts) >= p.split_cover {
            let boxes: Vec<[f32; 4]> = parts.iter().map(|&k| det_box(&dets[k])).collect();
            for (m, &k) in split_by_boxes(&s.mask, &boxes, w, h)
                .into_iter()
                .zip(&parts)
            {
                used[k] = true;
                kept.push(segment_of(
                    m,
                    dets[k].score.max(s.confidence),
                    hint(&dets[k]),
                ));
            }
        } else if let Some(k) = confirming {
            used[k] = true;
            let confidence = dets[k].score.max(s.confidence);
            kept.push(segment_of(s.mask.clone(), confidence, hint(&dets[k])));
        } else if s.confidence >= p.keep_unconfirmed {
            kept.push(s.clone());
        }
        // A proposal inside a kept segment but not splitting it is that segment's detail.
        for k in parts {
            used[k] = true;
        }
    }
    let rest: Vec<Detection> = (0..dets.len())
        .filter(|&k| !used[k])
        .map(|k| dets[k])
        .collect();
    from_boxes(img, z, &rest, &kept, masks, p)
}

/// Largest first, then top to bottom, left to right (as the classical segmenter orders).
fn sort(objects: &mut [Segment]) {
    objects.sort_by(|a, b| {
        b.area
            .cmp(&a.area)
            .then(a.mask.y.cmp(&b.mask.y))
            .then(a.mask.x.cmp(&b.mask.x))
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(b: [f32; 4], score: f32) -> Detection {
        Detection {
            x0: b[0],
            y0: b[1],
            x1: b[2],
            y1: b[3],
            score,
            class: 47, // apple
        }
    }

    /// Two red discs touching on brown, one white square alone.
    fn scene() -> RgbImage {
        RgbImage::from_fn(240, 160, |u, v| {
            let (x, y) = (u as f32 + 0.5, v as f32 + 0.5);
            if (x - 50.0).hypot(y - 60.0) < 30.0 || (x - 108.0).hypot(y - 60.0) < 30.0 {
                image::Rgb([210, 50, 40])
            } else if (170.0..210.0).contains(&x) && (100.0..140.0).contains(&y) {
                image::Rgb([235, 235, 230])
            } else {
                image::Rgb([140, 100, 60])
            }
        })
    }

    fn disc(cx: f32) -> Mask {
        Mask::from_fn(240, 160, |u, v| {
            (u as f32 + 0.5 - cx).hypot(v as f32 + 0.5 - 60.0) < 30.0
        })
        .unwrap()
    }

    #[test]
    fn two_boxes_in_one_segment_split_it_and_a_lone_box_gets_its_own_mask() {
        let img = scene();
        let z = segment::departures(&img);
        // Classical segmentation with splitting off: one region for both discs.
        let classical = segment::Params {
            split_prominence: 1e9,
            ..segment::Params::default()
        };
        let seg = segment::segment_departures(&img, &z, &classical);
        assert_eq!(seg.objects.len(), 2, "the discs merged, and the square");
        let dets = [
            det([18.0, 28.0, 82.0, 92.0], 0.6),
            det([76.0, 28.0, 140.0, 92.0], 0.5),
        ];
        let fused = fuse(
            &img,
            &z,
            &seg,
            &dets,
            &BoxMaskParams::default(),
            &FuseParams::default(),
        );
        assert_eq!(fused.len(), 3);
        for cx in [50.0, 108.0] {
            let truth = disc(cx);
            let best = fused.iter().map(|s| s.mask.iou(&truth)).fold(0.0, f64::max);
            assert!(best > 0.85, "disc at {cx}: IoU {best}");
        }
        assert_eq!(fused[0].mask.overlap(&fused[1].mask), 0);

        // Detector alone: the square has no box, the discs get masks from theirs.
        let alone = from_boxes(
            &img,
            &z,
            &dets,
            &[],
            &BoxMaskParams::default(),
            &FuseParams::default(),
        );
        assert_eq!(alone.len(), 2);
        let best = alone
            .iter()
            .map(|s| s.mask.iou(&disc(50.0)))
            .fold(0.0, f64::max);
        assert!(best > 0.9, "{best}");
    }

    #[test]
    fn coverage_of_boxes_and_of_a_box_by_a_mask() {
        let dets = [
            det([0.0, 0.0, 50.0, 100.0], 0.5),
            det([25.0, 0.0, 75.0, 100.0], 0.5),
        ];
        assert!((box_cover(&dets, 100, 100) - 0.75).abs() < 0.02);
        let left = Mask::from_box(0, 0, 10, 20, |_, _| true);
        assert!((covered(&left, [0.0, 0.0, 20.0, 20.0]) - 0.5).abs() < 1e-6);
        assert_eq!(covered(&left, [50.0, 50.0, 50.0, 60.0]), 0.0);
    }

    #[test]
    fn a_faint_segment_without_a_proposal_goes_and_a_confirmed_one_stays() {
        let img = scene();
        let z = segment::departures(&img);
        let seg = segment::segment_departures(&img, &z, &segment::Params::default());
        let square = det([168.0, 98.0, 212.0, 142.0], 0.4);
        let strict = FuseParams {
            keep_unconfirmed: 2.0,
            ..FuseParams::default()
        };
        let fused = fuse(
            &img,
            &z,
            &seg,
            &[square],
            &BoxMaskParams::default(),
            &strict,
        );
        assert_eq!(fused.len(), 1, "only the confirmed square stays");
        assert_eq!(
            fused[0].hint.as_ref().map(|h| h.class.as_str()),
            Some("apple")
        );
        assert_eq!(fused[0].area, 1600);
    }
}
