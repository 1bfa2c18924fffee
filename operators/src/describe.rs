//! Object descriptions: a visual embedding and a class guess per segmented object [III-B].
//!
//! The paper uses OFA captions (→ nouns) and CLIP image features. The [`Describer`] trait
//! is that contract; the `classical` backend here computes colour and shape descriptors and
//! guesses the class by the nearest of a set of prototype instances drawn by the scene
//! synthesiser, in both its real and generated styles, so that the embedding is stable
//! across the change of appearance between a real object and its imagined twin.

use dallebot_scene::Class;
#[cfg(test)]
use dallebot_scene::instance::{Instance, Style};
use dallebot_types::Mask;
use image::RgbImage;
use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// What a describer says about one object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Description {
    /// The caption's noun (the object's class as the prompt will name it).
    pub noun: String,
    /// The caption as the backend wrote it.
    pub caption: String,
    /// How sure the backend is of the noun, in [0, 1].
    pub confidence: f32,
    /// Unit-length visual embedding; compared by cosine similarity.
    pub embedding: Vec<f32>,
}

/// A backend that names and embeds the object of a mask: the classical one here, the
/// learned one in [`crate::learned`]. Shared between the threads that analyse candidates.
pub trait Describer: Send + Sync {
    fn describe(&self, image: &RgbImage, mask: &Mask) -> Result<Description, DescribeError>;

    /// [`Describer::describe`] with what a detector said of the object, for describers
    /// that weigh it (the learned one names a fork, which ImageNet has no class for).
    fn describe_hinted(
        &self,
        image: &RgbImage,
        mask: &Mask,
        hint: Option<&crate::segment::Hint>,
    ) -> Result<Description, DescribeError> {
        let _ = hint;
        self.describe(image, mask)
    }
}

/// Why an object could not be described.
#[derive(Debug, thiserror::Error)]
pub enum DescribeError {
    #[error(transparent)]
    Onnx(#[from] crate::onnx::OnnxError),
    #[error(transparent)]
    Service(#[from] dallebot_services::ServiceError),
}

/// Shape descriptors, invariant to rotation and (mostly) to scale, plus log size.
fn shape_features(mask: &Mask) -> Vec<f32> {
    let (angle, major, minor) = mask.principal_axes();
    let area = mask.area() as f64;
    let (cu, cv) = mask.centroid();
    let (s, c) = angle.sin_cos();
    // Extent along and across the principal axis.
    let (mut lo, mut hi, mut wlo, mut whi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let pts: Vec<(f64, f64)> = mask
        .pixels()
        .map(|(u, v)| {
            let (x, y) = (u as f64 + 0.5 - cu, -(v as f64 + 0.5 - cv));
            (x * c + y * s, -x * s + y * c)
        })
        .collect();
    for &(a, b) in &pts {
        lo = lo.min(a);
        hi = hi.max(a);
        wlo = wlo.min(b);
        whi = whi.max(b);
    }
    let length = (hi - lo).max(1.0);
    let width = (whi - wlo).max(1.0);
    // Width profile along the axis in 8 bins, wider end first (a half turn changes nothing).
    let bins = 8;
    let mut prof = vec![(f64::MAX, f64::MIN); bins];
    let mut fill = vec![0f64; bins];
    for &(a, b) in &pts {
        let k = (((a - lo) / length * bins as f64) as usize).min(bins - 1);
        prof[k].0 = prof[k].0.min(b);
        prof[k].1 = prof[k].1.max(b);
        fill[k] += 1.0;
    }
    let bin_len = length / bins as f64;
    let mut widths: Vec<f64> = prof
        .iter()
        .map(|(a, b)| if b >= a { (b - a + 1.0) / width } else { 0.0 })
        .collect();
    // Solidity per bin: pixels over the hull of that slice (low across a fork's tines).
    let mut solid: Vec<f64> = (0..bins)
        .map(|k| {
            let span = if prof[k].1 >= prof[k].0 {
                prof[k].1 - prof[k].0 + 1.0
            } else {
                1.0
            };
            (fill[k] / (span * bin_len)).min(1.0)
        })
        .collect();
    let front: f64 = widths[..bins / 2].iter().sum();
    let back: f64 = widths[bins / 2..].iter().sum();
    if back > front {
        widths.reverse();
        solid.reverse();
    }
    let mut f = vec![
        (major / minor.max(0.5)).ln() as f32,
        (area / (length * width)) as f32,
        (width / length) as f32,
        (area.ln() / 10.0) as f32,
    ];
    f.extend(widths.iter().map(|&x| x as f32));
    f.extend(solid.iter().map(|&x| x as f32));
    f
}

/// Colour descriptors: mean chromaticity, brightness and the fractions of dark, mid and
/// light pixels.
fn colour_features(img: &RgbImage, mask: &Mask) -> Vec<f32> {
    let (mut sum, mut n) = ([0f64; 3], 0f64);
    let mut levels = [0f64; 3];
    for (u, v) in mask.pixels() {
        let p = img.get_pixel(u, v).0;
        let l = (p[0] as f64 + p[1] as f64 + p[2] as f64) / 765.0;
        for k in 0..3 {
            sum[k] += p[k] as f64 / 255.0;
        }
        levels[if l < 0.3 {
            0
        } else if l < 0.65 {
            1
        } else {
            2
        }] += 1.0;
        n += 1.0;
    }
    let n = n.max(1.0);
    let m = [sum[0] / n, sum[1] / n, sum[2] / n];
    let t = (m[0] + m[1] + m[2]).max(1e-3);
    vec![
        (m[0] / t) as f32,
        (m[1] / t) as f32,
        (m[2] / t) as f32,
        (t / 3.0) as f32,
        (levels[0] / n) as f32,
        (levels[1] / n) as f32,
        (levels[2] / n) as f32,
    ]
}

/// Relative weights of the parts of the raw descriptor.
const SHAPE_WEIGHT: f32 = 1.0;
const COLOUR_WEIGHT: f32 = 1.6;

fn raw_descriptor(img: &RgbImage, mask: &Mask) -> Vec<f32> {
    let mut d: Vec<f32> = shape_features(mask)
        .into_iter()
        .map(|x| x * SHAPE_WEIGHT)
        .collect();
    d.extend(
        colour_features(img, mask)
            .into_iter()
            .map(|x| x * COLOUR_WEIGHT),
    );
    d
}

/// A prototype instance drawn alone on a neutral canvas at the default camera's scale.
#[cfg(test)]
fn prototype(class: Class, style: Style, seed: u64) -> (RgbImage, Mask) {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let inst = Instance::random(class, style, &mut rng);
    let m_per_px = dallebot_types::Camera::paper_default().metres_per_pixel();
    let (hl, hw) = inst.half_extents();
    let theta = 0.37 + seed as f64 * 0.9;
    let r = ((hl.hypot(hw) / m_per_px).ceil() as u32) + 3;
    let side = 2 * r;
    let pose = dallebot_types::Pose2 {
        x: 0.0,
        y: 0.0,
        theta,
    };
    let surface = |u: u32, v: u32| {
        let x = (u as f64 + 0.5 - r as f64) * m_per_px;
        let y = -(v as f64 + 0.5 - r as f64) * m_per_px;
        let (lx, ly) = pose.inverse_apply(x, y);
        inst.surface(lx, ly)
    };
    let img = RgbImage::from_fn(side, side, |u, v| match surface(u, v) {
        Some(s) => image::Rgb(s.albedo.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)),
        None => image::Rgb([128, 128, 128]),
    });
    let mask =
        Mask::from_fn(side, side, |u, v| surface(u, v).is_some()).expect("a prototype has pixels");
    (img, mask)
}

struct Prototypes {
    entries: Vec<(Class, Vec<f32>)>,
    /// Per-dimension scale (spread over all prototypes), so no feature dominates.
    scale: Vec<f32>,
}

/// The prototypes' raw descriptors, drawn by [`draw_prototypes`] when the code changed
/// (`the_built_in_prototypes_are_what_the_scene_draws` fails until they are drawn again):
/// drawing them took over a second of every run's start-up.
const BUILT_IN: &[u8] = include_bytes!("prototypes.bin");
const MAGIC: &[u8; 8] = b"DBPROTO1";

/// Eight instances of each class in each style, drawn by the scene synthesiser and
/// described.
#[cfg(test)]
fn draw_prototypes() -> Vec<(Class, Vec<f32>)> {
    // One thread per class.
    std::thread::scope(|s| {
        let running: Vec<_> = Class::ALL
            .into_iter()
            .enumerate()
            .map(|(ci, class)| {
                s.spawn(move || {
                    let mut of_class = Vec::new();
                    for k in 0..8u64 {
                        for style in [Style::Real, Style::Generated] {
                            let (img, mask) = prototype(class, style, 1000 + ci as u64 * 16 + k);
                            of_class.push((class, raw_descriptor(&img, &mask)));
                        }
                    }
                    of_class
                })
            })
            .collect();
        running
            .into_iter()
            .flat_map(|h| h.join().expect("drawing a prototype panicked"))
            .collect()
    })
}

/// The table's bytes: the magic, the count and dimensions (u32, little-endian), then per
/// entry its class's index in [`Class::ALL`] (u8) and its descriptor (f32, little-endian).
#[cfg(test)]
fn encode_prototypes(entries: &[(Class, Vec<f32>)]) -> Vec<u8> {
    let dims = entries.first().map_or(0, |e| e.1.len());
    let mut out = MAGIC.to_vec();
    out.extend((entries.len() as u32).to_le_bytes());
    out.extend((dims as u32).to_le_bytes());
    for (class, d) in entries {
        let k = Class::ALL
            .iter()
            .position(|c| c == class)
            .expect("a known class");
        out.push(k as u8);
        out.extend(d.iter().flat_map(|x| x.to_le_bytes()));
    }
    out
}

fn decode_prototypes(bytes: &[u8]) -> Option<Vec<(Class, Vec<f32>)>> {
    let rest = bytes.strip_prefix(MAGIC)?;
    let word = |at: usize| -> Option<usize> {
        Some(u32::from_le_bytes(rest.get(at..at + 4)?.try_into().ok()?) as usize)
    };
    let (count, dims) = (word(0)?, word(4)?);
    let body = &rest[8..];
    let stride = 1 + 4 * dims;
    if body.len() != count.checked_mul(stride)? {
        return None;
    }
    body.chunks_exact(stride)
        .map(|e| {
            let class = *Class::ALL.get(e[0] as usize)?;
            let d = e[1..]
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().expect("four bytes")))
                .collect();
            Some((class, d))
        })
        .collect()
}

fn prototypes() -> &'static Prototypes {
    static P: OnceLock<Prototypes> = OnceLock::new();
    P.get_or_init(|| {
        let entries = decode_prototypes(BUILT_IN).expect("the built-in prototype table is whole");
        let dims = entries[0].1.len();
        let scale = (0..dims)
            .map(|d| {
                let mean = entries.iter().map(|e| e.1[d]).sum::<f32>() / entries.len() as f32;
                let var = entries.iter().map(|e| (e.1[d] - mean).powi(2)).sum::<f32>()
                    / entries.len() as f32;
                1.0 / var.sqrt().max(0.02)
            })
            .collect();
        Prototypes { entries, scale }
    })
}

/// The `classical` describer.
#[derive(Clone, Debug, Default)]
pub struct Classical;

impl Describer for Classical {
    fn describe(&self, image: &RgbImage, mask: &Mask) -> Result<Description, DescribeError> {
        let p = prototypes();
        let raw = raw_descriptor(image, mask);
        let z: Vec<f32> = raw.iter().zip(&p.scale).map(|(x, s)| x * s).collect();
        // Class evidence: a soft vote of the nearest prototypes of each class.
        let mut best = vec![f32::MAX; Class::ALL.len()];
        for (class, d) in &p.entries {
            let dist: f32 = d
                .iter()
                .zip(&p.scale)
                .zip(&z)
                .map(|((a, s), b)| (a * s - b).powi(2))
                .sum::<f32>()
                .sqrt();
            let k = Class::ALL
                .iter()
                .position(|c| c == class)
                .expect("a known class");
            best[k] = best[k].min(dist);
        }
        let weights: Vec<f32> = best.iter().map(|d| (-d * d / 8.0).exp()).collect();
        let total: f32 = weights.iter().sum::<f32>().max(1e-12);
        let (k, wk) =
            weights.iter().enumerate().fold(
                (0, 0.0f32),
                |acc, (i, &w)| if w > acc.1 { (i, w) } else { acc },
            );
        let class = Class::ALL[k];
        // Embedding: class evidence (what the object is) then appearance (which one it is).
        let mut embedding: Vec<f32> = weights.iter().map(|w| 5.0 * w / total).collect();
        embedding.extend(z.iter().map(|x| x * 0.15));
        normalise(&mut embedding);
        Ok(Description {
            noun: class.noun().to_owned(),
            caption: format!("a {} on a table", class.noun()),
            confidence: wk / total,
            embedding,
        })
    }
}

/// Scales `v` to unit length (a zero vector stays zero).
pub fn normalise(v: &mut [f32]) {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
    for x in v {
        *x /= norm;
    }
}

/// Cosine similarity of two embeddings.
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na = a.iter().map(|x| x * x).sum::<f32>().sqrt();
    let nb = b.iter().map(|x| x * x).sum::<f32>().sqrt();
    if na == 0.0 || nb == 0.0 {
        0.0
    } else {
        dot / (na * nb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_prototypes_are_what_the_scene_draws() {
        let drawn = encode_prototypes(&draw_prototypes());
        if std::env::var_os("DALLEBOT_UPDATE_FIXTURES").is_some() {
            let path = concat!(env!("CARGO_MANIFEST_DIR"), "/src/prototypes.bin");
            std::fs::write(path, &drawn).unwrap();
        } else {
            assert!(
                drawn == BUILT_IN,
                "the scene or the descriptor changed: draw the prototypes again with \
                 DALLEBOT_UPDATE_FIXTURES=1 cargo test -p dallebot-operators built_in_prototypes"
            );
        }
        assert_eq!(decode_prototypes(&drawn), Some(draw_prototypes()));
        let mut cut = drawn.clone();
        cut.pop();
        assert_eq!(decode_prototypes(&cut), None);
        assert_eq!(decode_prototypes(b"DBPROTO0"), None);
    }

    #[test]
    fn prototypes_of_other_seeds_get_their_class() {
        let d = Classical;
        let mut wrong = Vec::new();
        for class in Class::ALL {
            for style in [Style::Real, Style::Generated] {
                for seed in [7u64, 8] {
                    let (img, mask) = prototype(class, style, seed * 31 + class as u64);
                    let got = d.describe(&img, &mask).unwrap();
                    if got.noun != class.noun() {
                        wrong.push(format!("{class} ({style:?}) → {}", got.noun));
                    }
                    let n: f32 = got.embedding.iter().map(|x| x * x).sum();
                    assert!((n - 1.0).abs() < 1e-4);
                }
            }
        }
        assert!(wrong.is_empty(), "{wrong:?}");
    }

    #[test]
    fn a_real_object_is_closer_to_its_generated_twin_than_to_other_classes() {
        let d = Classical;
        let real: Vec<Description> = Class::ALL
            .iter()
            .map(|&c| {
                let (i, m) = prototype(c, Style::Real, 500 + c as u64);
                d.describe(&i, &m).unwrap()
            })
            .collect();
        let mut confused = Vec::new();
        for (k, &c) in Class::ALL.iter().enumerate() {
            let (i, m) = prototype(c, Style::Generated, 900 + c as u64);
            let g = d.describe(&i, &m).unwrap();
            let own = cosine(&real[k].embedding, &g.embedding);
            let rivals: Vec<String> = real
                .iter()
                .enumerate()
                .filter(|(j, r)| *j != k && own <= cosine(&r.embedding, &g.embedding))
                .map(|(j, _)| Class::ALL[j].to_string())
                .collect();
            if !rivals.is_empty() {
                confused.push(format!("{c} vs {rivals:?}"));
            }
        }
        // One confusion in thirteen classes is tolerated (the classical describer is a
        // stand-in for CLIP); selection's own accuracy is measured on whole scenes.
        assert!(confused.len() <= 1, "{confused:?}");
    }
}
