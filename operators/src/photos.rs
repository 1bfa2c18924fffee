//! Perception scored on real photographs with hand-made ground truth (`tests/photos/`): how
//! many of the objects a segmentation finds (box IoU >= 0.5, one to one), how many of its
//! objects are not there, and how many found objects it names right.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A box: (x0, y0, x1, y1) in pixels, x1 and y1 exclusive.
pub type Box4 = [f64; 4];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthObject {
    pub noun: String,
    #[serde(rename = "box")]
    pub bbox: Box4,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthPhoto {
    /// Relative to the truth file's folder.
    pub file: String,
    pub width: u32,
    pub height: u32,
    #[serde(default)]
    pub view: String,
    pub objects: Vec<TruthObject>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthFile {
    pub format: u32,
    #[serde(default)]
    pub note: String,
    pub photos: Vec<TruthPhoto>,
}

#[derive(Debug, thiserror::Error)]
pub enum TruthError {
    #[error("cannot read `{path}`: {error}")]
    Read {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("`{path}` is not a ground-truth file: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

/// Reads and checks a ground-truth file: format 1, boxes inside their photo and not empty.
pub fn read_truth(path: &Path) -> Result<TruthFile, TruthError> {
    let text = std::fs::read_to_string(path).map_err(|error| TruthError::Read {
        path: path.to_owned(),
        error,
    })?;
    let bad = |reason: String| TruthError::Invalid {
        path: path.to_owned(),
        reason,
    };
    let t: TruthFile = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    if t.format != 1 {
        return Err(bad(format!(
            "format {} (this dallebot reads format 1)",
            t.format
        )));
    }
    for p in &t.photos {
        for (k, o) in p.objects.iter().enumerate() {
            let [x0, y0, x1, y1] = o.bbox;
            let inside = 0.0 <= x0 && x0 < x1 && x1 <= p.width as f64;
            if !(inside && 0.0 <= y0 && y0 < y1 && y1 <= p.height as f64) {
                return Err(bad(format!(
                    "`{}`, object {k} ({}): box {:?} is empty or outside the {} x {} photo",
                    p.file, o.noun, o.bbox, p.width, p.height
                )));
            }
        }
    }
    Ok(t)
}

pub fn iou(a: &Box4, b: &Box4) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let area = |r: &Box4| (r[2] - r[0]) * (r[3] - r[1]);
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// One photo's figures.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PhotoScore {
    pub file: String,
    pub objects: usize,
    pub found: usize,
    pub false_objects: usize,
    /// Found objects whose noun is the truth's.
    pub nouns_right: usize,
    /// Every found object's (true noun, given noun).
    pub named: Vec<(String, String)>,
    /// The truth's objects not found, and the found objects that are false (indices).
    pub missed: Vec<usize>,
    pub false_found: Vec<usize>,
}

/// Matches found objects (box and noun) to the truth one to one, best IoU first, and counts.
pub fn score(file: &str, truth: &[TruthObject], found: &[(Box4, String)]) -> PhotoScore {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, t) in truth.iter().enumerate() {
        for (j, (b, _)) in found.iter().enumerate() {
            let v = iou(&t.bbox, b);
            if v >= 0.5 {
                pairs.push((v, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut truth_used, mut found_used) = (vec![false; truth.len()], vec![false; found.len()]);
    let mut s = PhotoScore {
        file: file.to_owned(),
        objects: truth.len(),
        ..PhotoScore::default()
    };
    for (_, i, j) in pairs {
        if truth_used[i] || found_used[j] {
            continue;
        }
        truth_used[i] = true;
        found_used[j] = true;
        s.found += 1;
        s.nouns_right += (found[j].1 == truth[i].noun) as usize;
        s.named.push((truth[i].noun.clone(), found[j].1.clone()));
    }
    s.missed = (0..truth.len()).filter(|&i| !truth_used[i]).collect();
    s.false_found = (0..found.len()).filter(|&j| !found_used[j]).collect();
    s.false_objects = s.false_found.len();
    s
}

/// The photo with its verdict drawn on it: the truth's boxes green when found and yellow
/// when missed, the found objects' outlines blue when right and red when false.
pub fn picture(
    img: &image::RgbImage,
    truth: &[TruthObject],
    masks: &[dallebot_types::Mask],
    s: &PhotoScore,
) -> image::RgbImage {
    use image::Rgb;
    use imageproc::drawing::draw_hollow_rect_mut;
    use imageproc::rect::Rect;
    let mut out = img.clone();
    for (j, m) in masks.iter().enumerate() {
        let colour = if s.false_found.contains(&j) {
            Rgb([230, 30, 30])
        } else {
            Rgb([40, 120, 255])
        };
        for (u, v) in m.boundary() {
            out.put_pixel(u, v, colour);
        }
    }
    for (i, t) in truth.iter().enumerate() {
        let colour = if s.missed.contains(&i) {
            Rgb([255, 220, 0])
        } else {
            Rgb([40, 210, 60])
        };
        let [x0, y0, x1, y1] = t.bbox;
        for grow in 0..2 {
            let g = grow as f64;
            let (w, h) = ((x1 - x0 + 2.0 * g).max(1.0), (y1 - y0 + 2.0 * g).max(1.0));
            let r = Rect::at((x0 - g) as i32, (y0 - g) as i32).of_size(w as u32, h as u32);
            draw_hollow_rect_mut(&mut out, r, colour);
        }
    }
    out
}

/// Every photo's figures and the totals.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PhotosReport {
    pub photos: Vec<PhotoScore>,
    pub objects: usize,
    pub found: usize,
    pub false_objects: usize,
    pub nouns_right: usize,
}

impl PhotosReport {
    pub fn found_rate(&self) -> f64 {
        self.found as f64 / self.objects.max(1) as f64
    }
    pub fn noun_rate(&self) -> f64 {
        self.nouns_right as f64 / self.found.max(1) as f64
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PhotosError {
    #[error(transparent)]
    Truth(#[from] TruthError),
    #[error(transparent)]
    Image(#[from] crate::image_file::ImageFileError),
    #[error("`{file}`: {reason}")]
    Perception { file: String, reason: String },
    #[error("cannot write the picture `{path}`: {reason}")]
    Picture { path: PathBuf, reason: String },
    #[error(
        "`{file}` reads as {} x {} (with its EXIF orientation applied), but its ground truth \
         was drawn on a {} x {} image: redraw the boxes on the photo as it is shown",
        image.0, image.1, truth.0, truth.1
    )]
    Size {
        file: String,
        truth: (u32, u32),
        image: (u32, u32),
    },
}

/// Scores a perception on every photo of the truth file at `truth_path`: `segmenter` finds
/// an image's objects, `describer` names each. With `pictures`, each photo's [`picture`] is
/// written there as a PNG of its name.
pub fn evaluate(
    truth_path: &Path,
    segmenter: &dyn crate::segmenter::Segmenter,
    describer: &dyn crate::describe::Describer,
    pictures: Option<&Path>,
    progress: &mut dyn FnMut(usize),
) -> Result<PhotosReport, PhotosError> {
    let truth = read_truth(truth_path)?;
    let dir = truth_path.parent().unwrap_or(Path::new("."));
    let mut r = PhotosReport::default();
    for (k, p) in truth.photos.iter().enumerate() {
        let img = crate::image_file::read_colour(&dir.join(&p.file))?;
        let fail = |reason: String| PhotosError::Perception {
            file: p.file.clone(),
            reason,
        };
        if img.dimensions() != (p.width, p.height) {
            return Err(PhotosError::Size {
                file: p.file.clone(),
                truth: (p.width, p.height),
                image: img.dimensions(),
            });
        }
        let seg = segmenter.segment(&img).map_err(|e| fail(e.to_string()))?;
        let mut found = Vec::with_capacity(seg.objects.len());
        for o in &seg.objects {
            let m = &o.mask;
            let noun = describer
                .describe_hinted(&img, m, o.hint.as_ref())
                .map_err(|e| fail(e.to_string()))?
                .noun;
            let (x0, y0, x1, y1) = m.bbox();
            found.push(([x0 as f64, y0 as f64, x1 as f64, y1 as f64], noun));
        }
        let s = score(&p.file, &p.objects, &found);
        if let Some(dir) = pictures {
            let name = Path::new(&p.file).with_extension("png");
            let path = dir.join(name.file_name().unwrap_or(name.as_os_str()));
            let masks: Vec<_> = seg.objects.iter().map(|o| o.mask.clone()).collect();
            picture(&img, &p.objects, &masks, &s)
                .save(&path)
                .map_err(|e| PhotosError::Picture {
                    path: path.clone(),
                    reason: e.to_string(),
                })?;
        }
        r.objects += s.objects;
        r.found += s.found;
        r.false_objects += s.false_objects;
        r.nouns_right += s.nouns_right;
        r.photos.push(s);
        progress(k + 1);
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(noun: &str, bbox: Box4) -> TruthObject {
        TruthObject {
            noun: noun.into(),
            bbox,
        }
    }

    #[test]
    fn found_objects_match_one_to_one_and_the_rest_are_false() {
        let truth = [
            t("cup", [0.0, 0.0, 10.0, 10.0]),
            t("spoon", [20.0, 0.0, 30.0, 10.0]),
        ];
        let found = vec![
            ([1.0, 0.0, 10.0, 10.0], "cup".to_owned()),
            // Also over the cup, but the cup is taken: a false object.
            ([0.0, 0.0, 10.0, 9.0], "cup".to_owned()),
            ([20.0, 0.0, 31.0, 10.0], "knife".to_owned()),
            ([50.0, 50.0, 60.0, 60.0], "object".to_owned()),
        ];
        let s = score("a.png", &truth, &found);
        assert_eq!(
            (s.objects, s.found, s.false_objects, s.nouns_right),
            (2, 2, 2, 1)
        );
        assert_eq!(
            (s.missed.clone(), s.false_found.clone()),
            (vec![], vec![1, 3])
        );
        // The picture: the false object's outline red, the found truth's box green.
        let img = image::RgbImage::new(70, 70);
        let masks: Vec<dallebot_types::Mask> = found
            .iter()
            .map(|(b, _)| {
                let [x0, y0, x1, y1] = b.map(|v| v as u32);
                dallebot_types::Mask::from_box(x0, y0, x1 - x0, y1 - y0, |_, _| true)
            })
            .collect();
        let p = picture(&img, &truth, &masks, &s);
        assert_eq!(p.get_pixel(55, 50).0, [230, 30, 30]);
        assert_eq!(p.get_pixel(20, 5).0, [40, 210, 60]);
        assert!((iou(&[0.0, 0.0, 2.0, 2.0], &[1.0, 0.0, 3.0, 2.0]) - 1.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn the_shipped_truth_reads_and_a_bad_box_is_named() {
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/photos/truth.json");
        let t = read_truth(&shipped).unwrap();
        assert_eq!(t.photos.iter().map(|p| p.objects.len()).sum::<usize>(), 46);
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("truth.json");
        std::fs::write(
            &bad,
            r#"{"format": 1, "photos": [{"file": "a.png", "width": 10, "height": 10,
                "objects": [{"noun": "cup", "box": [2, 2, 12, 5]}]}]}"#,
        )
        .unwrap();
        let err = read_truth(&bad).unwrap_err().to_string();
        assert!(
            err.contains("`a.png`, object 0 (cup)") && err.contains("truth.json"),
            "{err}"
        );
    }
}
