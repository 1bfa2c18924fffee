//! The learned describer: MobileNetV2's embedding of the object's crop and a plain noun from
//! its classes (and the mask's shape), through the same [`Describer`] seam as the classical
//! one, so that real and generated objects are described alike.

use crate::describe::{DescribeError, Describer, Description};
use crate::detect::COCO;
use crate::embed::{ImageEncoder, MobileNet};
use crate::models::Models;
use crate::onnx::{OnnxError, Threads};
use crate::segment::Hint;
use crate::vocabulary::{self, Evidence, NounParams};
use dallebot_types::Mask;
use image::RgbImage;
use std::sync::Mutex;

/// The share of the mask's box added on every side of a crop: a little context helps the
/// classifier, much more brings in the neighbours.
pub const MARGIN: f64 = 0.1;

pub struct LearnedDescriber {
    // One network with its input buffer, shared by the threads that analyse candidates.
    net: Mutex<MobileNet>,
    /// A user's image encoder, whose embedding replaces MobileNetV2's.
    encoder: Option<Mutex<ImageEncoder>>,
    nouns: NounParams,
}

impl LearnedDescriber {
    pub fn load(models: &Models, threads: Threads, nouns: NounParams) -> Result<Self, OnnxError> {
        Ok(LearnedDescriber {
            net: Mutex::new(MobileNet::load(models, threads)?),
            encoder: None,
            nouns,
        })
    }

    /// With the image encoder `name` of `models` giving the embeddings.
    pub fn with_encoder(
        mut self,
        models: &Models,
        name: &str,
        threads: Threads,
    ) -> Result<Self, OnnxError> {
        self.encoder = Some(Mutex::new(ImageEncoder::load(models, name, threads)?));
        Ok(self)
    }
}

impl Describer for LearnedDescriber {
    fn describe(&self, image: &RgbImage, mask: &Mask) -> Result<Description, DescribeError> {
        self.describe_hinted(image, mask, None)
    }

    fn describe_hinted(
        &self,
        image: &RgbImage,
        mask: &Mask,
        hint: Option<&Hint>,
    ) -> Result<Description, DescribeError> {
        let crop = crop_around(image, mask, MARGIN);
        let mut net = self.net.lock().unwrap_or_else(|p| p.into_inner());
        let a = net.analyse(&crop)?;
        let coco = hint.and_then(|h| Some((COCO.iter().position(|c| *c == h.class)?, h.score)));
        let evidence = Evidence {
            logits: &a.logits,
            imagenet: &net.class_names,
            coco,
            mask: Some(mask),
        };
        let (noun, confidence) = vocabulary::noun(&evidence, &self.nouns);
        drop(net);
        let embedding = match &self.encoder {
            Some(e) => e.lock().unwrap_or_else(|p| p.into_inner()).encode(&crop)?,
            None => a.embedding,
        };
        Ok(Description {
            caption: format!("{noun} on a table"),
            noun,
            confidence,
            embedding,
        })
    }
}

/// Tells near-equal pose fits apart by MobileNetV2's feature maps (the paper's feature-map
/// loss): the mean cosine distance of the two crops' feature vectors, cell by cell. A
/// generated twin may be drawn in other colours, even with its light and dark parts swapped
/// (a dark keyboard imagined white), so the goal crop is also compared inverted and the
/// closer of the two counts: what is left to tell a half turn apart is shape and structure.
pub struct FeatureJudge {
    net: Mutex<MobileNet>,
}

impl FeatureJudge {
    pub fn load(models: &Models, threads: Threads) -> Result<Self, OnnxError> {
        Ok(FeatureJudge {
            net: Mutex::new(MobileNet::load(models, threads)?),
        })
    }
}

/// Mean over grid cells of 1 - cosine between two channel-major feature maps.
pub fn feature_distance(a: &[f32], b: &[f32], cells: usize) -> Option<f64> {
    if cells == 0 || a.len() != b.len() || !a.len().is_multiple_of(cells) {
        return None;
    }
    let channels = a.len() / cells;
    let mut total = 0.0;
    for k in 0..cells {
        let (mut ab, mut aa, mut bb) = (0.0f64, 0.0f64, 0.0f64);
        for c in 0..channels {
            let (x, y) = (a[c * cells + k] as f64, b[c * cells + k] as f64);
            ab += x * y;
            aa += x * x;
            bb += y * y;
        }
        let norm = (aa * bb).sqrt();
        total += if norm > 0.0 { 1.0 - ab / norm } else { 1.0 };
    }
    Some(total / cells as f64)
}

/// Long side at which the judge looks at a crop: twice the network's training size, so that
/// a tablet's home button or a spoon's bowl spans more than a cell of the feature grid.
const JUDGE_SIDE: u32 = 448;

impl crate::pose::FlipJudge for FeatureJudge {
    fn dissimilarity(&self, a: &RgbImage, b: &RgbImage) -> Option<f64> {
        let (w, h) = a.dimensions();
        let round32 = |x: f64| ((x / 32.0).round().max(1.0) * 32.0) as u32;
        let long = w.max(h).max(1) as f64;
        let size = (
            round32(w as f64 * JUDGE_SIDE as f64 / long),
            round32(h as f64 * JUDGE_SIDE as f64 / long),
        );
        let mut net = self.net.lock().unwrap_or_else(|p| p.into_inner());
        let (fa, cells) = net.features_at(&edges(a), size).ok()?;
        let (fb, _) = net.features_at(&edges(b), size).ok()?;
        feature_distance(&fa, &fb, cells)
    }
}

/// The crop as a drawing of its edges: the gradient magnitude of its luminance, scaled to its
/// own strongest edge, grey on all three channels. Light and dark parts swapped, or other
/// colours, leave the edges where they were.
pub fn edges(img: &RgbImage) -> RgbImage {
    let grey = image::imageops::grayscale(img);
    let gx = imageproc::gradients::horizontal_sobel(&grey);
    let gy = imageproc::gradients::vertical_sobel(&grey);
    let magnitude: Vec<f32> = gx
        .pixels()
        .zip(gy.pixels())
        .map(|(x, y)| (x.0[0] as f32).hypot(y.0[0] as f32))
        .collect();
    let top = magnitude.iter().copied().fold(0.0f32, f32::max).max(1.0);
    let (w, h) = img.dimensions();
    RgbImage::from_fn(w, h, |u, v| {
        let m = magnitude[(v * w + u) as usize] / top;
        let g = (m * 255.0).round() as u8;
        image::Rgb([g, g, g])
    })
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
    fn feature_distance_is_per_cell_cosine() {
        // Two channels, two cells: cell 0 alike, cell 1 opposite.
        let a = [1.0, 1.0, 0.0, 0.0];
        let b = [2.0, -1.0, 0.0, 0.0];
        assert_eq!(feature_distance(&a, &b, 2), Some(1.0));
        assert_eq!(feature_distance(&a, &b[..3], 2), None);
    }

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
