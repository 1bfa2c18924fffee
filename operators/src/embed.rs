//! What a learned image model says about an object's crop: MobileNetV2 (ImageNet) through
//! ONNX Runtime gives a 1280-d embedding (the mean-pooled last feature map, for matching real
//! objects to generated twins), the ImageNet class logits (for nouns) and the feature map
//! itself (for the semantic loss that tells a symmetric object's two ends apart).

use crate::models::{Models, ModelsError};
use crate::onnx::{Model, OnnxError, Threads, planar_input};
use image::RgbImage;

/// The model's name in the manifest, and its class names'.
pub const MODEL: &str = "mobilenet-v2-imagenet";
pub const CLASS_NAMES: &str = "imagenet-classes";
/// Input side, pixels.
pub const SIDE: u32 = 224;
const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const STD: [f32; 3] = [0.229, 0.224, 0.225];
pub const CLASSES: usize = 1000;

/// One crop analysed.
#[derive(Clone, Debug, PartialEq)]
pub struct Analysis {
    /// Unit length.
    pub embedding: Vec<f32>,
    pub logits: Vec<f32>,
    /// 1280 channels x grid x grid, channel-major (7 x 7 for a 224 px input).
    pub features: Vec<f32>,
    pub grid: usize,
}

/// The crop as the model's input: resized to 224 x 224 (bilinear), RGB scaled to [0, 1] and
/// normalised by ImageNet's statistics, planar.
pub fn preprocess(crop: &RgbImage, out: &mut Vec<f32>) {
    planar_input(crop, (SIDE, SIDE), [0, 1, 2], 1.0 / 255.0, MEAN, STD, out);
}

/// MobileNetV2 loaded once, with its class names and a reused input buffer.
pub struct MobileNet {
    model: Model,
    pub class_names: Vec<String>,
    input: Vec<f32>,
}

impl MobileNet {
    pub fn load(models: &Models, threads: Threads) -> Result<MobileNet, OnnxError> {
        let names = models.entry(CLASS_NAMES)?;
        let path = models.verified(names)?;
        let text = std::fs::read_to_string(&path).map_err(|error| ModelsError::Unreadable {
            name: names.name.clone(),
            path: path.clone(),
            error,
        })?;
        let class_names: Vec<String> = text.lines().map(str::to_owned).collect();
        if class_names.len() != CLASSES {
            return Err(OnnxError::Contract {
                name: names.name.clone(),
                path,
                what: format!("{} class names, the model has {CLASSES}", class_names.len()),
            });
        }
        let model = Model::load(models, MODEL, threads)?;
        // `analyse` reads the outputs in this order.
        let outputs: Vec<&str> = model
            .entry
            .outputs
            .iter()
            .map(|p| p.name.as_str())
            .collect();
        if outputs != ["logits", "features", "embedding"] {
            return Err(model.breaks_contract(format!(
                    "the manifest's outputs are {outputs:?}; MobileNetV2's are logits, features, embedding"
                )));
        }
        Ok(MobileNet {
            model,
            class_names,
            input: Vec::new(),
        })
    }

    /// Embedding, logits and feature map of one crop.
    pub fn analyse(&mut self, crop: &RgbImage) -> Result<Analysis, OnnxError> {
        preprocess(crop, &mut self.input);
        let side = SIDE as usize;
        self.model.run(&self.input, &[1, 3, side, side], |out| {
            // The manifest's outputs: logits, features, embedding.
            let mut embedding = out[2].1.to_vec();
            crate::describe::normalise(&mut embedding);
            Analysis {
                embedding,
                logits: out[0].1.to_vec(),
                features: out[1].1.to_vec(),
                grid: out[1].0.get(2).copied().unwrap_or(0) as usize,
            }
        })
    }

    /// The feature map of `crop` seen at `size` (width, height; multiples of 32 keep the
    /// grid exact): channel-major, and its number of cells.
    pub fn features_at(
        &mut self,
        crop: &RgbImage,
        size: (u32, u32),
    ) -> Result<(Vec<f32>, usize), OnnxError> {
        planar_input(
            crop,
            size,
            [0, 1, 2],
            1.0 / 255.0,
            MEAN,
            STD,
            &mut self.input,
        );
        let shape = [1, 3, size.1 as usize, size.0 as usize];
        self.model.run(&self.input, &shape, |out| {
            let dims = &out[1].0;
            let cells = dims.iter().skip(2).product::<i64>().max(0) as usize;
            (out[1].1.to_vec(), cells)
        })
    }

    /// The `k` most likely ImageNet classes of an analysis, with their logits.
    pub fn top(&self, a: &Analysis, k: usize) -> Vec<(&str, f32)> {
        let mut order: Vec<usize> = (0..a.logits.len()).collect();
        order.sort_by(|&i, &j| a.logits[j].total_cmp(&a.logits[i]).then(i.cmp(&j)));
        order
            .into_iter()
            .take(k)
            .map(|i| (self.class_names[i].as_str(), a.logits[i]))
            .collect()
    }
}

/// CLIP's image statistics, which its image encoders are trained with.
const CLIP_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
const CLIP_STD: [f32; 3] = [0.268_629_54, 0.261_302_6, 0.275_777_1];

/// A user's image encoder (a CLIP ViT or ResNet image tower exported to ONNX), named by its
/// manifest entry, whose embedding replaces MobileNetV2's in matching. Its contract: one f32
/// input `[1, 3, S, S]` (S fixed in the manifest, or open for 224), RGB normalised by CLIP's
/// mean and deviation; one f32 output `[1, D]`, the image embedding.
#[derive(Debug)]
pub struct ImageEncoder {
    model: Model,
    side: u32,
    input: Vec<f32>,
}

impl ImageEncoder {
    pub fn load(models: &Models, name: &str, threads: Threads) -> Result<Self, OnnxError> {
        let model = Model::load(models, name, threads)?;
        let contract = |what: String| model.breaks_contract(what);
        let input = &model.entry.inputs[0].shape;
        if input.len() != 4 || input[1] != Some(3) || input[2] != input[3] {
            return Err(contract(format!(
                "its input has shape {input:?}; an image encoder takes [1, 3, S, S]"
            )));
        }
        let outputs: Vec<usize> = model.entry.outputs.iter().map(|o| o.shape.len()).collect();
        if outputs != [2] {
            return Err(contract(format!(
                "it gives outputs of ranks {outputs:?}; an image encoder gives one embedding [1, D]"
            )));
        }
        let side = input[2].filter(|s| *s > 0).map_or(SIDE, |s| s as u32);
        Ok(ImageEncoder {
            model,
            side,
            input: Vec::new(),
        })
    }

    /// The unit-length embedding of a crop.
    pub fn encode(&mut self, crop: &RgbImage) -> Result<Vec<f32>, OnnxError> {
        let s = self.side;
        planar_input(
            crop,
            (s, s),
            [0, 1, 2],
            1.0 / 255.0,
            CLIP_MEAN,
            CLIP_STD,
            &mut self.input,
        );
        let shape = [1, 3, s as usize, s as usize];
        self.model.run(&self.input, &shape, |out| {
            let mut e = out[0].1.to_vec();
            crate::describe::normalise(&mut e);
            e
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preprocessing_normalises_each_channel_planar() {
        let img = RgbImage::from_pixel(10, 6, image::Rgb([255, 0, 128]));
        let mut x = Vec::new();
        preprocess(&img, &mut x);
        let plane = (SIDE * SIDE) as usize;
        assert_eq!(x.len(), 3 * plane);
        assert!((x[0] - (1.0 - 0.485) / 0.229).abs() < 1e-5);
        assert!((x[plane + 7] - (0.0 - 0.456) / 0.224).abs() < 1e-5);
        assert!((x[2 * plane + 99] - (128.0 / 255.0 - 0.406) / 0.225).abs() < 1e-5);
    }
}
