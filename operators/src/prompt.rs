//! The text prompt and the inpainting mask of the goal image generation [III-C].
//!
//! The prompt names the objects by their nouns with counts ("A fork, a knife, a plate, and a
//! spoon, top-down"; "Two apples and an orange, top-down"), optionally with a user
//! instruction and style terms. The inpainting mask keeps what the generator must not change
//! (the contours of stationary objects, so that others can still go into a basket, and the
//! table's edges, which ground the image) and frees everything else, in particular every
//! movable object grown by a margin so that its shadow goes too.

use dallebot_types::Mask;
use image::{GrayImage, Luma, RgbImage, Rgba, RgbaImage};
use serde::{Deserialize, Serialize};

const NUMBERS: [&str; 11] = [
    "no", "a", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
];

fn article(noun: &str) -> &'static str {
    if noun.starts_with(['a', 'e', 'i', 'o', 'u']) {
        "an"
    } else {
        "a"
    }
}

/// English plurals of the nouns a captioner gives for tabletop objects: the open vocabulary's
/// rules and the irregular ones that occur on tables.
fn plural(noun: &str) -> String {
    const IRREGULAR: [(&str, &str); 6] = [
        ("knife", "knives"),
        ("mouse", "mice"),
        ("leaf", "leaves"),
        ("loaf", "loaves"),
        ("shelf", "shelves"),
        ("person", "people"),
    ];
    let lower = noun.trim().to_lowercase();
    let noun = lower.as_str();
    if let Some((_, p)) = IRREGULAR.iter().find(|(s, p)| *s == noun || *p == noun) {
        return (*p).to_owned();
    }
    if let Some(stem) = noun.strip_suffix('y')
        && stem.ends_with(|c: char| c.is_ascii_alphabetic() && !"aeiou".contains(c))
    {
        return format!("{stem}ies");
    }
    if noun.ends_with(['s', 'x', 'z']) || noun.ends_with("ch") || noun.ends_with("sh") {
        format!("{noun}es")
    } else {
        format!("{noun}s")
    }
}

/// The prompt for objects with these nouns (any order, repeats counted).
pub fn prompt(nouns: &[String], instruction: Option<&str>, style: &[String]) -> String {
    let mut counts: std::collections::BTreeMap<&str, usize> = Default::default();
    for n in nouns {
        *counts.entry(n.as_str()).or_default() += 1;
    }
    let parts: Vec<String> = counts
        .iter()
        .map(|(noun, &k)| match k {
            1 => format!("{} {noun}", article(noun)),
            k if k < NUMBERS.len() => format!("{} {}", NUMBERS[k], plural(noun)),
            k => format!("{k} {}", plural(noun)),
        })
        .collect();
    let mut text = match parts.len() {
        0 => "An empty table".to_owned(),
        1 => parts[0].clone(),
        2 => format!("{} and {}", parts[0], parts[1]),
        _ => format!(
            "{}, and {}",
            parts[..parts.len() - 1].join(", "),
            parts[parts.len() - 1]
        ),
    };
    if let Some(first) = text.get(..1) {
        text = first.to_uppercase() + &text[1..];
    }
    if let Some(i) = instruction.map(str::trim).filter(|i| !i.is_empty()) {
        text.push_str(", ");
        text.push_str(i);
    }
    text.push_str(", top-down");
    for s in style.iter().map(|s| s.trim()).filter(|s| !s.is_empty()) {
        text.push_str(", ");
        text.push_str(s);
    }
    text
}

/// Tunables of the inpainting mask.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaskParams {
    /// Growth of movable objects before they are erased (their shadows), pixels.
    pub movable_margin: u32,
    /// Width of the kept band along a stationary object's contour, pixels.
    pub contour_width: u32,
    /// Width of the kept band along the table edge (and the image border), pixels.
    pub edge_width: u32,
}

impl Default for MaskParams {
    fn default() -> MaskParams {
        MaskParams {
            movable_margin: 12,
            contour_width: 6,
            edge_width: 8,
        }
    }
}

/// Which pixels the generator may change.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InpaintMask {
    pub width: u32,
    pub height: u32,
    /// 1 where the generator may paint, 0 where the initial image is kept.
    pub edit: Vec<u8>,
}

/// An object for the inpainting mask: its mask and whether the robot may move it.
pub struct Region<'a> {
    pub mask: &'a Mask,
    pub movable: bool,
}

/// The inpainting mask of Section III-C. `table` is the table region as segmentation found
/// it (the image without any floor beyond a visible edge).
pub fn inpaint_mask(
    width: u32,
    height: u32,
    table: &Mask,
    objects: &[Region],
    p: &MaskParams,
) -> InpaintMask {
    let mut keep = vec![false; (width * height) as usize];
    let idx = |u: u32, v: u32| (v * width + u) as usize;
    // The table edges: everything off the table, a band of table next to it, and the frame.
    let e = p.edge_width as i64;
    for v in 0..height {
        for u in 0..width {
            let (ui, vi) = (u as i64, v as i64);
            let frame = ui < e || vi < e || ui >= width as i64 - e || vi >= height as i64 - e;
            keep[idx(u, v)] = frame || !table.get(ui, vi);
        }
    }
    let off_table = Mask::from_fn(width, height, |u, v| !table.get(u as i64, v as i64));
    if let Some(off) = off_table {
        for (u, v) in off.dilate(p.edge_width, width, height).pixels() {
            keep[idx(u, v)] = true;
        }
    }
    // Stationary objects: a band along their contour, inside and out.
    for o in objects.iter().filter(|o| !o.movable) {
        let m = o.mask;
        let contour = Mask::from_box(m.x, m.y, m.width, m.height, |u, v| {
            let (u, v) = (u as i64, v as i64);
            m.get(u, v)
                && (!m.get(u - 1, v) || !m.get(u + 1, v) || !m.get(u, v - 1) || !m.get(u, v + 1))
        });
        for (u, v) in contour.dilate(p.contour_width / 2, width, height).pixels() {
            keep[idx(u, v)] = true;
        }
    }
    // Movable objects and their shadows are always free to change.
    for o in objects.iter().filter(|o| o.movable) {
        for (u, v) in o.mask.dilate(p.movable_margin, width, height).pixels() {
            keep[idx(u, v)] = false;
        }
    }
    InpaintMask {
        width,
        height,
        edit: keep.iter().map(|&k| (!k) as u8).collect(),
    }
}

impl InpaintMask {
    /// OpenAI's convention: the initial image with alpha 0 where the model may edit.
    pub fn to_alpha(&self, initial: &RgbImage) -> RgbaImage {
        RgbaImage::from_fn(self.width, self.height, |u, v| {
            let p = initial.get_pixel(u, v).0;
            let edit = self.edit[(v * self.width + u) as usize] != 0;
            Rgba([p[0], p[1], p[2], if edit { 0 } else { 255 }])
        })
    }

    /// The black-and-white convention (ComfyUI, AUTOMATIC1111): white where the model edits.
    pub fn to_white(&self) -> GrayImage {
        GrayImage::from_fn(self.width, self.height, |u, v| {
            Luma([if self.edit[(v * self.width + u) as usize] != 0 {
                255
            } else {
                0
            }])
        })
    }

    pub fn editable(&self, u: u32, v: u32) -> bool {
        self.edit[(v * self.width + u) as usize] != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nouns(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn prompts_read_like_the_papers() {
        assert_eq!(
            prompt(&nouns(&["spoon", "fork", "plate", "knife"]), None, &[]),
            "A fork, a knife, a plate, and a spoon, top-down"
        );
        assert_eq!(
            prompt(&nouns(&["orange", "apple", "apple"]), None, &[]),
            "Two apples and an orange, top-down"
        );
        assert_eq!(
            prompt(
                &nouns(&["mug"]),
                Some("neatly arranged"),
                &nouns(&["photo", "high detail"])
            ),
            "A mug, neatly arranged, top-down, photo, high detail"
        );
        assert_eq!(
            prompt(&nouns(&["knife", "knife", "knife"]), None, &[]),
            "Three knives, top-down"
        );
    }

    #[test]
    fn nouns_outside_any_vocabulary_get_english_plurals() {
        for (one, many) in [
            ("cherry", "cherries"),
            ("tray", "trays"),
            ("glass", "glasses"),
            ("box", "boxes"),
            ("dish", "dishes"),
            ("mouse", "mice"),
            ("teapot", "teapots"),
            ("Knife", "knives"),
            ("knives", "knives"),
        ] {
            assert_eq!(plural(one), many);
        }
    }

    fn square(x: u32, y: u32, s: u32) -> Mask {
        Mask::from_box(x, y, s, s, |_, _| true)
    }

    #[test]
    fn the_mask_frees_movable_objects_and_keeps_stationary_contours_and_edges() {
        let table = Mask::from_box(0, 0, 200, 180, |_, _| true); // floor below v = 180
        let cup = square(40, 40, 20);
        let basket = square(100, 60, 60);
        let m = inpaint_mask(
            200,
            200,
            &table,
            &[
                Region {
                    mask: &cup,
                    movable: true,
                },
                Region {
                    mask: &basket,
                    movable: false,
                },
            ],
            &MaskParams::default(),
        );
        assert!(m.editable(50, 50), "the cup is erased");
        assert!(m.editable(50, 65), "and its shadow margin");
        assert!(!m.editable(100, 90), "the basket's contour is kept");
        assert!(m.editable(130, 90), "its inside may take objects");
        assert!(
            !m.editable(50, 190) && !m.editable(50, 175),
            "floor and table edge kept"
        );
        assert!(!m.editable(2, 100), "the image frame is kept");
        assert!(m.editable(80, 120), "open table is free");
    }

    #[test]
    fn both_mask_conventions_agree() {
        let table = Mask::from_box(0, 0, 64, 64, |_, _| true);
        let obj = square(20, 20, 10);
        let m = inpaint_mask(
            64,
            64,
            &table,
            &[Region {
                mask: &obj,
                movable: true,
            }],
            &MaskParams::default(),
        );
        let initial = RgbImage::from_pixel(64, 64, image::Rgb([10, 20, 30]));
        let alpha = m.to_alpha(&initial);
        let white = m.to_white();
        for v in 0..64 {
            for u in 0..64 {
                assert_eq!(
                    alpha.get_pixel(u, v).0[3] == 0,
                    white.get_pixel(u, v).0[0] == 255
                );
                assert_eq!(&alpha.get_pixel(u, v).0[..3], &[10, 20, 30]);
            }
        }
    }
}
