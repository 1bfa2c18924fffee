//! Binary instance masks, stored as the pixels of their bounding box.

use serde::{Deserialize, Serialize};

/// A binary mask of one object: a bounding box in image pixels and one byte (0 or 1) per
/// pixel of that box, row-major.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Mask {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl Mask {
    /// The mask of the pixels of a `w` x `h` image for which `inside(u, v)` holds, cropped to
    /// their bounding box. `None` when no pixel is inside.
    pub fn from_fn(w: u32, h: u32, inside: impl Fn(u32, u32) -> bool) -> Option<Mask> {
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for v in 0..h {
            for u in 0..w {
                if inside(u, v) {
                    x0 = x0.min(u);
                    y0 = y0.min(v);
                    x1 = x1.max(u);
                    y1 = y1.max(v);
                }
            }
        }
        if x0 == u32::MAX {
            return None;
        }
        Some(Mask::from_box(x0, y0, x1 + 1 - x0, y1 + 1 - y0, |u, v| {
            inside(u, v)
        }))
    }

    /// The mask over the box at (x, y) of `width` x `height`, set where `inside(u, v)`
    /// (image coordinates).
    pub fn from_box(
        x: u32,
        y: u32,
        width: u32,
        height: u32,
        inside: impl Fn(u32, u32) -> bool,
    ) -> Mask {
        let mut data = vec![0u8; (width * height) as usize];
        for j in 0..height {
            for i in 0..width {
                data[(j * width + i) as usize] = inside(x + i, y + j) as u8;
            }
        }
        Mask {
            x,
            y,
            width,
            height,
            data,
        }
    }

    /// Whether image pixel (u, v) is inside.
    pub fn get(&self, u: i64, v: i64) -> bool {
        let (i, j) = (u - self.x as i64, v - self.y as i64);
        i >= 0
            && j >= 0
            && i < self.width as i64
            && j < self.height as i64
            && self.data[(j as u32 * self.width + i as u32) as usize] != 0
    }

    pub fn area(&self) -> u64 {
        self.data.iter().map(|&b| b as u64).sum()
    }

    /// Image pixels inside, row-major.
    pub fn pixels(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.data
            .iter()
            .enumerate()
            .filter(|(_, b)| **b != 0)
            .map(|(k, _)| {
                let k = k as u32;
                (self.x + k % self.width, self.y + k / self.width)
            })
    }

    /// Centroid of the pixel centres.
    pub fn centroid(&self) -> (f64, f64) {
        let (mut su, mut sv, mut n) = (0.0, 0.0, 0.0);
        for (u, v) in self.pixels() {
            su += u as f64 + 0.5;
            sv += v as f64 + 0.5;
            n += 1.0;
        }
        if n == 0.0 {
            return (self.x as f64, self.y as f64);
        }
        (su / n, sv / n)
    }

    /// The tight box of the set pixels: (x0, y0, x1, y1), exclusive end.
    pub fn bbox(&self) -> (u32, u32, u32, u32) {
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for (u, v) in self.pixels() {
            x0 = x0.min(u);
            y0 = y0.min(v);
            x1 = x1.max(u + 1);
            y1 = y1.max(v + 1);
        }
        (x0, y0, x1, y1)
    }

    /// Intersection over union with another mask of the same image.
    pub fn iou(&self, other: &Mask) -> f64 {
        let inter = self
            .pixels()
            .filter(|&(u, v)| other.get(u as i64, v as i64))
            .count() as f64;
        let union = self.area() as f64 + other.area() as f64 - inter;
        if union == 0.0 { 0.0 } else { inter / union }
    }

    /// Number of pixels inside both masks.
    pub fn overlap(&self, other: &Mask) -> u64 {
        self.pixels()
            .filter(|&(u, v)| other.get(u as i64, v as i64))
            .count() as u64
    }

    /// Pixels inside with at least one 4-neighbour outside: the contour.
    pub fn boundary(&self) -> Vec<(u32, u32)> {
        self.pixels()
            .filter(|&(u, v)| {
                let (u, v) = (u as i64, v as i64);
                !self.get(u - 1, v)
                    || !self.get(u + 1, v)
                    || !self.get(u, v - 1)
                    || !self.get(u, v + 1)
            })
            .collect()
    }

    /// The mask grown by `r` pixels (Euclidean disc), clipped to a `w` x `h` image.
    pub fn dilate(&self, r: u32, w: u32, h: u32) -> Mask {
        // Beyond the image's extent a larger disc adds nothing.
        let r = (r as i64).min(w as i64 + h as i64);
        let x0 = (self.x as i64 - r).max(0) as u32;
        let y0 = (self.y as i64 - r).max(0) as u32;
        let x1 = ((self.x + self.width) as i64 + r).min(w as i64) as u32;
        let y1 = ((self.y + self.height) as i64 + r).min(h as i64) as u32;
        // The disc as one run per row: (row offset, half width), memory O(r) not O(r²).
        let rows: Vec<(i64, i64)> = (-r..=r).map(|b| (b, (r * r - b * b).isqrt())).collect();
        let boundary = self.boundary();
        let mut out = Mask::from_box(x0, y0, x1 - x0, y1 - y0, |u, v| {
            self.get(u as i64, v as i64)
        });
        for (u, v) in boundary {
            for &(b, half) in &rows {
                let pv = v as i64 + b;
                if pv < y0 as i64 || pv >= y1 as i64 {
                    continue;
                }
                // A mask may run past the image: its run is clipped, and may be empty.
                let from = (u as i64 - half).max(x0 as i64);
                let to = (u as i64 + half).min(x1 as i64 - 1);
                if from > to {
                    continue;
                }
                let row = ((pv as u32 - y0) * out.width) as usize;
                let (from, to) = ((from as u32 - x0) as usize, (to as u32 - x0) as usize);
                out.data[row + from..=row + to].fill(1);
            }
        }
        out
    }

    /// Second moments: the orientation (radians, counter-clockwise as displayed) of the long
    /// axis and the standard deviations along and across it, pixels.
    pub fn principal_axes(&self) -> (f64, f64, f64) {
        let (cu, cv) = self.centroid();
        let (mut suu, mut svv, mut suv, mut n) = (0.0, 0.0, 0.0, 0.0);
        for (u, v) in self.pixels() {
            let (du, dv) = (u as f64 + 0.5 - cu, -(v as f64 + 0.5 - cv));
            suu += du * du;
            svv += dv * dv;
            suv += du * dv;
            n += 1.0;
        }
        if n == 0.0 {
            return (0.0, 0.0, 0.0);
        }
        let (a, b, c) = (suu / n, svv / n, suv / n);
        let angle = 0.5 * (2.0 * c).atan2(a - b);
        let tr = a + b;
        let det = (a * b - c * c).max(0.0);
        let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
        (
            (angle),
            (tr / 2.0 + disc).sqrt(),
            (tr / 2.0 - disc).max(0.0).sqrt(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(cx: f64, cy: f64, r: f64) -> Mask {
        Mask::from_fn(100, 100, |u, v| {
            (u as f64 + 0.5 - cx).hypot(v as f64 + 0.5 - cy) <= r
        })
        .unwrap()
    }

    #[test]
    fn area_centroid_and_iou_of_discs() {
        let a = disc(40.0, 50.0, 10.0);
        assert!((a.area() as f64 - std::f64::consts::PI * 100.0).abs() < 10.0);
        let (cu, cv) = a.centroid();
        assert!((cu - 40.0).abs() < 1e-9 && (cv - 50.0).abs() < 1e-9);
        assert_eq!(a.iou(&a), 1.0);
        let b = disc(80.0, 50.0, 10.0);
        assert_eq!(a.iou(&b), 0.0);
        assert_eq!(a.bbox(), (30, 40, 50, 60));
        assert!(Mask::from_fn(10, 10, |_, _| false).is_none());
    }

    #[test]
    fn dilation_grows_a_disc_by_its_radius() {
        let a = disc(50.0, 50.0, 10.0);
        let d = a.dilate(5, 100, 100);
        let expected = std::f64::consts::PI * 15.0 * 15.0;
        assert!(
            (d.area() as f64 - expected).abs() / expected < 0.03,
            "{}",
            d.area()
        );
        assert!(a.pixels().all(|(u, v)| d.get(u as i64, v as i64)));
    }

    #[test]
    fn dilation_is_every_pixel_within_the_radius_of_the_mask_clipped_to_the_image() {
        // An L near the image's corner, so that the clipping at the edges is exercised.
        let a = Mask::from_fn(40, 30, |u, v| (u < 12 && v < 25) || (v < 6 && u < 30)).unwrap();
        for r in [0, 1, 4, 9] {
            let d = a.dilate(r, 40, 30);
            for v in 0..30i64 {
                for u in 0..40i64 {
                    let near = a.pixels().any(|(x, y)| {
                        let (du, dv) = (u - x as i64, v - y as i64);
                        du * du + dv * dv <= (r * r) as i64
                    });
                    assert_eq!(d.get(u, v), near, "r {r} at ({u}, {v})");
                }
            }
        }
        // A radius far beyond the image covers it, at the cost of the image, not of r².
        assert_eq!(a.dilate(100_000, 40, 30).area(), 40 * 30);
        // A mask wider than the image it is dilated in (a crafted one, say) is clipped.
        let (narrow, wide) = (a.dilate(2, 20, 30), a.dilate(2, 40, 30));
        let within = wide.pixels().filter(|&(u, _)| u < 20).count();
        assert_eq!(narrow.pixels().count(), within);
        assert!(
            narrow
                .pixels()
                .all(|(u, v)| u < 20 && wide.get(u as i64, v as i64))
        );
    }

    #[test]
    fn principal_axes_of_a_tilted_bar() {
        // A bar 60 x 6 px at 30 degrees counter-clockwise as displayed (v grows downwards).
        let t = 30f64.to_radians();
        let m = Mask::from_fn(100, 100, |u, v| {
            let (x, y) = (u as f64 + 0.5 - 50.0, -(v as f64 + 0.5 - 50.0));
            let along = x * t.cos() + y * t.sin();
            let across = -x * t.sin() + y * t.cos();
            along.abs() <= 30.0 && across.abs() <= 3.0
        })
        .unwrap();
        let (angle, major, minor) = m.principal_axes();
        assert!((angle - t).abs() < 0.01, "{}", angle.to_degrees());
        assert!(major > 5.0 * minor);
    }
}
