//! A user's own instance-segmentation network (a Mask R-CNN export, or any network keeping
//! the same contract) as a [`Segmenter`], named by its manifest entry.
//!
//! The contract, checked when the model loads:
//!
//! - one input: f32 `[1, 3, H, W]`, RGB scaled to [0, 1] (no mean or deviation: the network
//!   normalises inside, as torchvision's exports do); `H` and `W` fixed in the manifest, or
//!   open (`null`), when the camera image is given at its own size;
//! - three outputs, in the manifest in this order: `boxes` f32 `[N, 4]` (x0, y0, x1, y1 in
//!   input pixels), `scores` f32 `[N]`, `masks` f32 `[N, 1, H, W]` (each instance's
//!   probability per input pixel, pasted into the whole input as Mask R-CNN's exports do).
//!
//! Instances from `min_score` are kept, strongest first; a pixel is an instance's from
//! probability 0.5; pixels a stronger instance has are taken out of a weaker one, which goes
//! when it loses more than half.

use crate::models::Models;
use crate::onnx::{Model, OnnxError, Threads, planar_input};
use crate::segment::{Segment, Segmentation};
use crate::segmenter::{SegmentError, Segmenter};
use dallebot_types::Mask;
use image::RgbImage;

#[derive(Debug)]
pub struct InstanceNet {
    model: Model,
    /// The input's fixed (width, height), when the manifest fixes it.
    size: Option<(u32, u32)>,
    pub min_score: f32,
}

impl InstanceNet {
    pub fn load(models: &Models, name: &str, threads: Threads) -> Result<Self, OnnxError> {
        let model = Model::load(models, name, threads)?;
        let contract = |what: String| model.breaks_contract(what);
        let input = &model.entry.inputs[0].shape;
        if input.len() != 4 || input[1] != Some(3) {
            return Err(contract(format!(
                "its input has shape {input:?}; an instance-segmentation model takes [1, 3, H, W]"
            )));
        }
        let ranks: Vec<usize> = model.entry.outputs.iter().map(|o| o.shape.len()).collect();
        if ranks != [2, 1, 4] {
            return Err(contract(format!(
                "its outputs have ranks {ranks:?}; an instance-segmentation model gives boxes [N, 4], scores [N] and masks [N, 1, H, W], in this order"
            )));
        }
        let size = match (input[3], input[2]) {
            (Some(w), Some(h)) if w > 0 && h > 0 => Some((w as u32, h as u32)),
            _ => None,
        };
        Ok(InstanceNet {
            model,
            size,
            min_score: 0.5,
        })
    }
}

/// One instance as the network gave it, in input pixels.
#[derive(Debug)]
struct Raw {
    score: f32,
    mask: Vec<bool>,
}

/// The instances of the network's outputs: (shape, data) of boxes, scores and masks.
fn instances(outputs: &[(Vec<i64>, &[f32])], min_score: f32) -> Result<Vec<Raw>, String> {
    let [(_, _), (s_shape, scores), (m_shape, masks)] = outputs else {
        return Err(format!("{} outputs, expected 3", outputs.len()));
    };
    let n = scores.len();
    let [mn, 1, mh, mw] = m_shape[..] else {
        return Err(format!("masks of shape {m_shape:?}, expected [N, 1, H, W]"));
    };
    let plane = (mh.max(0) * mw.max(0)) as usize;
    if s_shape[..] != [n as i64] || mn as usize != n || masks.len() != n * plane {
        return Err(format!(
            "{n} scores ({s_shape:?}) but masks of shape {m_shape:?} ({} values)",
            masks.len()
        ));
    }
    let mut out: Vec<Raw> = (0..n)
        .filter(|&k| scores[k] >= min_score)
        .map(|k| Raw {
            score: scores[k],
            mask: masks[k * plane..(k + 1) * plane]
                .iter()
                .map(|&p| p >= 0.5)
                .collect(),
        })
        .collect();
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    Ok(out)
}

impl Segmenter for InstanceNet {
    fn backend(&self) -> &'static str {
        "onnx"
    }

    fn segment(&self, img: &RgbImage) -> Result<Segmentation, SegmentError> {
        let (w, h) = img.dimensions();
        let (iw, ih) = self.size.unwrap_or((w, h));
        let mut input = Vec::new();
        planar_input(
            img,
            (iw, ih),
            [0, 1, 2],
            1.0 / 255.0,
            [0.0; 3],
            [1.0; 3],
            &mut input,
        );
        let shape = [1, 3, ih as usize, iw as usize];
        let raw = self
            .model
            .run(&input, &shape, |outputs| {
                // The masks must be at the input's size: a network that says otherwise is
                // refused, not indexed past its data.
                match outputs.get(2).map(|m| &m.0[..]) {
                    Some([_, _, mh, mw]) if (*mw, *mh) == (iw as i64, ih as i64) => {
                        instances(outputs, self.min_score)
                    }
                    other => Err(format!(
                        "masks of shape {other:?} for an input of {iw} x {ih}; expected [N, 1, {ih}, {iw}]"
                    )),
                }
            })?
            .map_err(|reason| OnnxError::Run {
                name: self.model.entry.name.clone(),
                reason,
            })?;
        let mut taken = vec![false; (w * h) as usize];
        let mut objects = Vec::new();
        for r in raw {
            // Nearest input pixel of each image pixel.
            let at = |u: u32, v: u32| {
                let x = ((u as u64 * iw as u64) / w as u64) as usize;
                let y = ((v as u64 * ih as u64) / h as u64) as usize;
                r.mask[y * iw as usize + x]
            };
            let mine = |u: u32, v: u32| at(u, v) && !taken[(v * w + u) as usize];
            let (Some(all), own) = (Mask::from_fn(w, h, at), Mask::from_fn(w, h, mine)) else {
                continue;
            };
            let Some(own) = own.filter(|o| o.area() * 2 > all.area()) else {
                continue;
            };
            for (u, v) in own.pixels() {
                taken[(v * w + u) as usize] = true;
            }
            objects.push(Segment {
                area: own.area(),
                mask: own,
                confidence: r.score,
                hint: None,
            });
        }
        objects.sort_by(|a, b| b.area.cmp(&a.area).then(a.mask.y.cmp(&b.mask.y)));
        // The network says nothing of the table: all of the image may be painted.
        Ok(Segmentation {
            width: w,
            height: h,
            objects,
            table: Mask::from_box(0, 0, w, h, |_, _| true),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_that_disagree_are_refused_and_weak_instances_dropped() {
        let boxes = [0.0f32; 8];
        let scores = [0.9f32, 0.2];
        let masks = [1.0f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.6, 0.7];
        let good = [
            (vec![2, 4], &boxes[..]),
            (vec![2], &scores[..]),
            (vec![2, 1, 2, 2], &masks[..]),
        ];
        let r = instances(&good, 0.5).unwrap();
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].mask, vec![true, false, false, false]);
        let short = [
            (vec![2, 4], &boxes[..]),
            (vec![2], &scores[..]),
            (vec![2, 1, 2, 2], &masks[..6]),
        ];
        assert!(instances(&short, 0.5).unwrap_err().contains("6 values"));
        assert!(
            instances(&good[..2], 0.5)
                .unwrap_err()
                .contains("2 outputs")
        );
    }
}
