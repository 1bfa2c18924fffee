//! The learned describer: MobileNetV2's embedding of the object's crop and a plain noun from
//! its classes (and the mask's shape), through the same [`Describer`] seam as the classical
//! one, so that real and generated objects are described alike.

use crate::describe::{DescribeError, Describer, Description};
use crate::embed::MobileNet;
use crate::models::Models;
use crate::onnx::{OnnxError, Threads};
use crate::vocabulary::{self, Evidence, NounParams};
use dallebot_types::Mask;
use image::RgbImage;
use std::sync::Mutex;

/// The share of the mask's box added on every side of a crop: a little context helps the
/// classifier, much more brings in the neighbours.
pub const MARGIN: f64 = 0.1;

pub struct LearnedDescriber {
    // One session, shared by the threads that analyse candidates.
    net: Mutex<MobileNet>,
    nouns: NounParams,
}

impl LearnedDescriber {
    pub fn load(models: &Models, threads: Threads, nouns: NounParams) -> Result<Self, OnnxError> {
        Ok(LearnedDescriber {
            net: Mutex::new(MobileNet::load(models, threads)?),
            nouns,
        })
    }
}

impl Describer for LearnedDescriber {
    fn describe(&self, image: &RgbImage, mask: &Mask) -> Result<Description, DescribeError> {
        let crop = crop_around(image, mask, MARGIN);
        let mut net = self.net.lock().unwrap_or_else(|p| p.into_inner());
        let a = net.analyse(&crop)?;
        let evidence = Evidence {
            logits: &a.logits,
            imagenet: &net.class_names,
            coco: None,
            mask: Some(mask),
        };
        let (noun, confidence) = vocabulary::noun(&evidence, &self.nouns);
        Ok(Description {
            caption: format!("{noun} on a table"),
            noun,
            confidence,
            embedding: a.embedding,
        })
    }
}

/// The part of `image` around `mask`'s box, grown by `margin` of its size on each side and
/// clipped to the image.
pub fn crop_around(image: &RgbImage, mask: &Mask, margin: f64) -> RgbImage {
    let (w, h) = image.dimensions();
    let grow_x = (mask.width as f64 * margin).round() as u32;
    let grow_y = (mask.height as f64 * margin).round() as u32;
    let x0 = mask.x.saturating_sub(grow_x).min(w.saturating_sub(1));
    let y0 = mask.y.saturating_sub(grow_y).min(h.saturating_sub(1));
    let x1 = (mask.x + mask.width + grow_x).min(w).max(x0 + 1);
    let y1 = (mask.y + mask.height + grow_y).min(h).max(y0 + 1);
    image::imageops::crop_imm(image, x0, y0, x1 - x0, y1 - y0).to_image()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_crop_grows_by_its_margin_and_stays_in_the_image() {
        let img = RgbImage::new(100, 80);
        let m = Mask::from_box(40, 30, 20, 10, |_, _| true);
        let c = crop_around(&img, &m, 0.1);
        assert_eq!(c.dimensions(), (24, 12));
        let edge = Mask::from_box(90, 0, 10, 80, |_, _| true);
        assert_eq!(crop_around(&img, &edge, 0.5).dimensions(), (15, 80));
    }
}
