//! Object instances: a class with its size, colours and texture, and its shape as a function
//! from a point in the object's own frame (metres; x along the long axis, handle towards -x)
//! to what the camera sees there.

use crate::Class;
use crate::noise;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Linear RGB in [0, 1].
pub type Rgb = [f32; 3];

/// How an instance looks: as on the real table, or as a diffusion model would draw it
/// (different-looking instances of the same classes at a slightly different scale).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Style {
    Real,
    Generated,
}

/// One object of a scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    pub class: Class,
    /// Multiplies every nominal dimension.
    pub scale: f64,
    /// Multiplies the widths only (thin or stout instances).
    pub aspect: f64,
    /// Main, secondary and accent colours.
    pub colours: [Rgb; 3],
    /// Seed of the instance's texture.
    pub texture: u64,
    pub movable: bool,
}

/// What the camera sees at one point of an object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Surface {
    pub albedo: Rgb,
    /// Height above the table, metres.
    pub height: f64,
}

fn palette(class: Class, style: Style) -> &'static [[Rgb; 3]] {
    // Each entry: main, secondary, accent. Generated instances use other colours but keep
    // which part is lighter (a knife's blade stays lighter than its handle).
    match style {
        Style::Real => real_palette(class),
        Style::Generated => generated_palette(class),
    }
}

fn real_palette(class: Class) -> &'static [[Rgb; 3]] {
    match class {
        Class::Fork | Class::Spoon => &[
            [[0.78, 0.79, 0.82], [0.70, 0.71, 0.74], [0.9, 0.9, 0.92]],
            [[0.74, 0.74, 0.76], [0.20, 0.18, 0.17], [0.88, 0.88, 0.9]],
        ],
        Class::Knife => &[
            [[0.80, 0.81, 0.84], [0.10, 0.09, 0.09], [0.92, 0.92, 0.94]],
            [[0.76, 0.77, 0.79], [0.30, 0.17, 0.08], [0.9, 0.9, 0.9]],
        ],
        Class::Plate => &[
            [[0.93, 0.93, 0.91], [0.85, 0.85, 0.83], [0.2, 0.35, 0.6]],
            [[0.90, 0.88, 0.80], [0.80, 0.78, 0.70], [0.6, 0.2, 0.2]],
        ],
        Class::Bowl => &[
            [[0.85, 0.30, 0.20], [0.95, 0.92, 0.88], [0.5, 0.1, 0.1]],
            [[0.25, 0.45, 0.70], [0.92, 0.92, 0.94], [0.1, 0.2, 0.4]],
        ],
        Class::Mug => &[
            [[0.80, 0.15, 0.15], [0.22, 0.12, 0.06], [0.9, 0.9, 0.9]],
            [[0.95, 0.95, 0.93], [0.25, 0.14, 0.07], [0.2, 0.3, 0.6]],
        ],
        Class::Keyboard => &[
            [[0.12, 0.12, 0.13], [0.25, 0.25, 0.27], [0.6, 0.6, 0.6]],
            [[0.85, 0.85, 0.86], [0.95, 0.95, 0.96], [0.3, 0.3, 0.3]],
        ],
        Class::Mouse => &[
            [[0.15, 0.15, 0.16], [0.30, 0.30, 0.32], [0.6, 0.1, 0.1]],
            [[0.88, 0.88, 0.89], [0.70, 0.70, 0.72], [0.3, 0.3, 0.3]],
        ],
        Class::Tablet => &[
            [[0.15, 0.15, 0.17], [0.05, 0.06, 0.08], [0.4, 0.4, 0.45]],
            [[0.85, 0.85, 0.87], [0.06, 0.07, 0.09], [0.5, 0.5, 0.5]],
        ],
        Class::Apple => &[
            [[0.75, 0.08, 0.08], [0.50, 0.04, 0.05], [0.30, 0.20, 0.08]],
            [[0.45, 0.75, 0.15], [0.80, 0.85, 0.30], [0.30, 0.20, 0.08]],
        ],
        Class::Orange => &[[[0.95, 0.50, 0.05], [0.98, 0.62, 0.15], [0.5, 0.45, 0.1]]],
        Class::Banana => &[[[0.95, 0.82, 0.20], [0.85, 0.70, 0.15], [0.30, 0.22, 0.08]]],
        // Plastic baskets: a wicker one the colour of the table defeats the classical
        // segmenter (see the README's limits).
        Class::Basket => &[
            [[0.88, 0.88, 0.86], [0.70, 0.70, 0.68], [0.95, 0.95, 0.93]],
            [[0.22, 0.38, 0.65], [0.15, 0.28, 0.52], [0.30, 0.46, 0.72]],
        ],
    }
}

fn generated_palette(class: Class) -> &'static [[Rgb; 3]] {
    match class {
        Class::Fork | Class::Spoon => &[
            [[0.84, 0.76, 0.52], [0.78, 0.70, 0.47], [0.95, 0.88, 0.6]],
            [[0.86, 0.87, 0.9], [0.36, 0.22, 0.12], [0.96, 0.96, 0.97]],
        ],
        Class::Knife => &[
            [[0.88, 0.88, 0.9], [0.12, 0.14, 0.30], [0.96, 0.96, 0.97]],
            [[0.84, 0.78, 0.58], [0.42, 0.26, 0.12], [0.95, 0.9, 0.7]],
        ],
        Class::Plate => &[
            [[0.96, 0.96, 0.97], [0.75, 0.82, 0.9], [0.1, 0.2, 0.5]],
            [[0.92, 0.90, 0.86], [0.80, 0.84, 0.88], [0.3, 0.5, 0.3]],
        ],
        Class::Bowl => &[
            [[0.30, 0.60, 0.40], [0.94, 0.94, 0.9], [0.1, 0.3, 0.2]],
            [[0.90, 0.85, 0.70], [0.98, 0.97, 0.95], [0.5, 0.4, 0.2]],
        ],
        Class::Mug => &[
            [[0.20, 0.35, 0.75], [0.30, 0.18, 0.09], [0.9, 0.9, 0.9]],
            [[0.95, 0.80, 0.20], [0.28, 0.16, 0.08], [0.2, 0.2, 0.2]],
        ],
        Class::Keyboard => &[
            [[0.20, 0.20, 0.23], [0.38, 0.38, 0.42], [0.8, 0.8, 0.8]],
            [[0.75, 0.77, 0.80], [0.90, 0.91, 0.93], [0.2, 0.2, 0.2]],
        ],
        Class::Mouse => &[
            [[0.30, 0.32, 0.36], [0.45, 0.47, 0.50], [0.1, 0.4, 0.8]],
            [[0.95, 0.95, 0.96], [0.80, 0.80, 0.82], [0.5, 0.5, 0.5]],
        ],
        Class::Tablet => &[
            [[0.35, 0.36, 0.40], [0.08, 0.10, 0.16], [0.6, 0.6, 0.65]],
            [[0.95, 0.95, 0.96], [0.10, 0.12, 0.18], [0.7, 0.7, 0.7]],
        ],
        Class::Apple => &[
            [[0.85, 0.15, 0.12], [0.60, 0.06, 0.08], [0.35, 0.25, 0.1]],
            [[0.60, 0.85, 0.25], [0.90, 0.90, 0.40], [0.35, 0.25, 0.1]],
        ],
        Class::Orange => &[[[1.0, 0.58, 0.12], [1.0, 0.70, 0.25], [0.4, 0.5, 0.1]]],
        Class::Banana => &[[[1.0, 0.90, 0.35], [0.90, 0.80, 0.25], [0.40, 0.35, 0.1]]],
        Class::Basket => &[
            [[0.70, 0.55, 0.32], [0.50, 0.36, 0.18], [0.8, 0.7, 0.5]],
            [[0.40, 0.40, 0.42], [0.28, 0.28, 0.30], [0.6, 0.6, 0.6]],
        ],
    }
}

/// Nominal dimensions (length along x, width along y), metres.
pub fn nominal_size(class: Class) -> (f64, f64) {
    match class {
        Class::Fork => (0.19, 0.026),
        Class::Knife => (0.21, 0.02),
        Class::Spoon => (0.18, 0.042),
        Class::Plate => (0.24, 0.24),
        Class::Bowl => (0.15, 0.15),
        Class::Mug => (0.114, 0.084),
        Class::Keyboard => (0.30, 0.11),
        Class::Mouse => (0.11, 0.062),
        Class::Tablet => (0.24, 0.17),
        Class::Apple => (0.076, 0.076),
        Class::Orange => (0.074, 0.074),
        Class::Banana => (0.19, 0.07),
        Class::Basket => (0.30, 0.21),
    }
}

impl Instance {
    /// A random instance of `class` in `style`.
    pub fn random(class: Class, style: Style, rng: &mut (impl Rng + ?Sized)) -> Instance {
        let options = palette(class, style);
        let base = options[rng.random_range(0..options.len())];
        let mut colours = base;
        for c in &mut colours {
            let k = 0.93 + 0.14 * rng.random::<f32>();
            *c = c.map(|x| (x * k).min(1.0));
        }
        let scale = match style {
            Style::Real => 0.94 + 0.12 * rng.random::<f64>(),
            // Generated objects come out a little larger or smaller than the real ones.
            Style::Generated => 0.86 + 0.26 * rng.random::<f64>(),
        };
        Instance {
            class,
            scale,
            aspect: 0.92 + 0.16 * rng.random::<f64>(),
            colours,
            texture: rng.random(),
            movable: class.movable(),
        }
    }

    /// The same object drawn in another style: same class and proportions, other colours
    /// and texture, `scale_factor` times the size.
    pub fn twin(&self, style: Style, scale_factor: f64, rng: &mut (impl Rng + ?Sized)) -> Instance {
        let fresh = Instance::random(self.class, style, rng);
        Instance {
            scale: self.scale * scale_factor,
            aspect: self.aspect,
            ..fresh
        }
    }

    /// Half the extent of the object's footprint along its own x and y axes, metres.
    pub fn half_extents(&self) -> (f64, f64) {
        let (l, w) = nominal_size(self.class);
        let w = if self.class.round() {
            w
        } else {
            w * self.aspect
        };
        (l * self.scale / 2.0, w * self.scale / 2.0)
    }

    /// Tallest point above the table, metres.
    pub fn height(&self) -> f64 {
        self.scale
            * match self.class {
                Class::Fork | Class::Knife => 0.012,
                Class::Spoon => 0.018,
                Class::Plate => 0.022,
                Class::Bowl => 0.065,
                Class::Mug => 0.095,
                Class::Keyboard => 0.028,
                Class::Mouse => 0.036,
                Class::Tablet => 0.009,
                Class::Apple => 0.072,
                Class::Orange => 0.07,
                Class::Banana => 0.036,
                Class::Basket => 0.08,
            }
    }

    /// What the camera sees at `(x, y)` in the object's frame, or `None` off the object.
    pub fn surface(&self, x: f64, y: f64) -> Option<Surface> {
        let p = Paint {
            class: self.class,
            s: self.scale,
            a: self.aspect,
            colours: self.colours,
            h: self.height(),
            texture: self.texture,
            x,
            y,
        };
        match self.class {
            Class::Fork => fork(&p),
            Class::Knife => knife(&p),
            Class::Spoon => spoon(&p),
            Class::Plate => plate(&p),
            Class::Bowl => bowl(&p),
            Class::Mug => mug(&p),
            Class::Keyboard => keyboard(&p),
            Class::Mouse => mouse(&p),
            Class::Tablet => tablet(&p),
            Class::Apple | Class::Orange => fruit(&p),
            Class::Banana => banana(&p),
            Class::Basket => basket(&p),
        }
    }
}

/// What drawing one point of an instance needs: its class, scale `s`, aspect `a`,
/// colours, height `h`, texture seed and the point `(x, y)` in the object's frame.
struct Paint {
    class: Class,
    s: f64,
    a: f64,
    colours: [Rgb; 3],
    h: f64,
    texture: u64,
    x: f64,
    y: f64,
}

impl Paint {
    /// The instance's texture at the point, at spatial frequency `f`.
    fn tex(&self, f: f64) -> f32 {
        noise::fractal(self.texture, self.x * f, self.y * f) as f32
    }
}

fn shade(c: Rgb, k: f32) -> Rgb {
    [c[0] * k, c[1] * k, c[2] * k]
}

fn at(albedo: Rgb, height: f64) -> Option<Surface> {
    Some(Surface { albedo, height })
}

fn fork(p: &Paint) -> Option<Surface> {
    let (x, y, s, a, h) = (p.x, p.y, p.s, p.a, p.h);
    let [main, second, ..] = p.colours;
    let (l, w) = (0.19 * s, 0.026 * s * a);
    let head_start = l / 2.0 - 0.066 * s;
    let tines_start = l / 2.0 - 0.036 * s;
    if x < -l / 2.0 || x > l / 2.0 {
        return None;
    }
    if x < head_start {
        // Handle, widening a little towards its end, with a rounded end.
        let t = (head_start - x) / (head_start + l / 2.0);
        let hw = 0.0055 * s * a * (1.0 + 0.35 * t);
        if y.abs() > hw || capsule_out(x + l / 2.0, y, hw) {
            return None;
        }
        return at(shade(second, 0.9 + 0.15 * p.tex(300.0)), h);
    }
    // Neck widens into the head.
    let t = ((x - head_start) / (0.012 * s)).min(1.0);
    let hw = 0.0055 * s * a + t * (w / 2.0 - 0.0055 * s * a);
    if y.abs() > hw {
        return None;
    }
    if x > tines_start {
        // Four tines with three gaps of equal width.
        let k = ((y + w / 2.0) / (w / 7.0)).floor() as i64;
        if k % 2 == 1 {
            return None;
        }
    }
    at(shade(main, 0.95 + 0.1 * p.tex(400.0)), h)
}

fn knife(p: &Paint) -> Option<Surface> {
    let (x, y, s, a, h) = (p.x, p.y, p.s, p.a, p.h);
    let [main, second, ..] = p.colours;
    let l = 0.21 * s;
    let handle_end = -l / 2.0 + 0.09 * s;
    if x < -l / 2.0 || x > l / 2.0 {
        return None;
    }
    if x < handle_end {
        let hw = 0.0085 * s * a;
        if y.abs() > hw || capsule_out(x + l / 2.0, y, hw) {
            return None;
        }
        return at(shade(second, 0.9 + 0.15 * p.tex(300.0)), h);
    }
    // Blade: straight back (y > 0), the edge curving up to the tip.
    let hw = 0.01 * s * a;
    let to_tip = (l / 2.0 - x) / (0.05 * s);
    let lower = -hw * to_tip.min(1.0).sqrt();
    if y > hw || y < lower {
        return None;
    }
    at(shade(main, 0.95 + 0.1 * p.tex(500.0)), h)
}

fn spoon(p: &Paint) -> Option<Surface> {
    let (x, y, s, a, h) = (p.x, p.y, p.s, p.a, p.h);
    let [main, second, ..] = p.colours;
    let l = 0.18 * s;
    let bowl_c = l / 2.0 - 0.032 * s;
    let (rx, ry) = (0.032 * s, 0.021 * s * a);
    let in_bowl = ((x - bowl_c) / rx).powi(2) + (y / ry).powi(2) <= 1.0;
    if in_bowl {
        let inner = ((x - bowl_c) / (rx * 0.8)).powi(2) + (y / (ry * 0.75)).powi(2);
        let k = if inner < 1.0 {
            0.85 + 0.1 * inner as f32
        } else {
            1.0
        };
        return at(shade(main, k), h);
    }
    if x < -l / 2.0 || x > bowl_c {
        return None;
    }
    let t = (bowl_c - x) / (bowl_c + l / 2.0);
    let hw = 0.0045 * s * a * (1.0 + 0.5 * t);
    if y.abs() > hw || capsule_out(x + l / 2.0, y, hw) {
        return None;
    }
    at(shade(second, 0.95 + 0.1 * p.tex(300.0)), h * 0.6)
}

fn plate(p: &Paint) -> Option<Surface> {
    let (x, y, s, h) = (p.x, p.y, p.s, p.h);
    let [main, second, accent] = p.colours;
    let r = 0.12 * s;
    let d = x.hypot(y);
    if d > r {
        return None;
    }
    if d > 0.78 * r {
        // Rim with a decorated band.
        let band = (d - 0.9 * r).abs() < 0.012 * r;
        let c = if band { accent } else { second };
        return at(shade(c, 0.97 + 0.06 * p.tex(200.0)), h);
    }
    at(shade(main, 0.97 + 0.05 * p.tex(150.0)), h * 0.5)
}

fn bowl(p: &Paint) -> Option<Surface> {
    let (x, y, s, h) = (p.x, p.y, p.s, p.h);
    let [main, second, ..] = p.colours;
    let r = 0.075 * s;
    let d = x.hypot(y);
    if d > r {
        return None;
    }
    if d > 0.86 * r {
        return at(shade(main, 0.95 + 0.08 * p.tex(200.0)), h);
    }
    // The inside, darker towards the bottom as light falls off.
    let k = 0.75 + 0.25 * (d / (0.86 * r)) as f32;
    at(shade(second, k), h * (0.2 + 0.8 * d / r))
}

fn mug(p: &Paint) -> Option<Surface> {
    let (x, y, s, a, h) = (p.x, p.y, p.s, p.a, p.h);
    let [main, second, ..] = p.colours;
    // The body's centre sits at -x so that body and handle are centred together.
    let r = 0.042 * s;
    let x = x + 0.015 * s;
    let d = x.hypot(y);
    if d <= r {
        if d > 0.85 * r {
            return at(shade(main, 0.95 + 0.08 * p.tex(200.0)), h);
        }
        // Coffee.
        return at(shade(second, 0.9 + 0.1 * p.tex(120.0)), h * 0.8);
    }
    // Handle: a ring on the +x side.
    let (cx, ro, ri) = (r + 0.011 * s, 0.019 * s * a, 0.009 * s * a);
    let e = ((x - cx) / 1.0).hypot(y / 1.0);
    if x > r - 0.002 && e <= ro && e >= ri {
        return at(shade(main, 0.85), h * 0.7);
    }
    None
}

fn keyboard(p: &Paint) -> Option<Surface> {
    let (x, y, s, a, h) = (p.x, p.y, p.s, p.a, p.h);
    let [main, second, ..] = p.colours;
    let (hl, hw) = (0.15 * s, 0.055 * s * a);
    if x.abs() > hl || y.abs() > hw || corner_out(x, y, hl, hw, 0.006) {
        return None;
    }
    // Keys on a grid; the bottom (-y) row has a wide space bar.
    let margin = 0.008 * s;
    let (u, v) = (x + hl - margin, y + hw - margin);
    let pitch = 0.019 * s;
    if u > 0.0 && v > 0.0 && u < 2.0 * hl - 2.0 * margin && v < 2.0 * hw - 2.0 * margin {
        let row = (v / pitch).floor();
        let in_key = if row < 1.0 {
            (u - 0.25 * 2.0 * hl).abs() < 0.22 * 2.0 * hl && (v % pitch) < 0.8 * pitch
        } else {
            (u % pitch) < 0.8 * pitch && (v % pitch) < 0.8 * pitch
        };
        if in_key {
            return at(shade(second, 0.95 + 0.1 * p.tex(300.0)), h);
        }
    }
    at(shade(main, 0.95 + 0.05 * p.tex(300.0)), h * 0.7)
}

fn mouse(p: &Paint) -> Option<Surface> {
    let (x, y, s, a, h) = (p.x, p.y, p.s, p.a, p.h);
    let [main, second, accent] = p.colours;
    let (rx, ry) = (0.055 * s, 0.031 * s * a);
    let e = (x / rx).powi(2) + (y / ry).powi(2);
    if e > 1.0 {
        return None;
    }
    // Buttons at +x, split by a line; a wheel in the middle.
    if x > 0.35 * rx && y.abs() < 0.05 * ry {
        return at(shade(accent, 1.0), h);
    }
    let k = 1.05 - 0.2 * e as f32;
    let c = if x > 0.3 * rx { second } else { main };
    at(shade(c, k), h * (1.0 - 0.5 * e))
}

fn tablet(p: &Paint) -> Option<Surface> {
    let (x, y, s, a, h) = (p.x, p.y, p.s, p.a, p.h);
    let [main, second, accent] = p.colours;
    let (hl, hw) = (0.12 * s, 0.085 * s * a);
    if x.abs() > hl || y.abs() > hw || corner_out(x, y, hl, hw, 0.012 * s) {
        return None;
    }
    let bezel = 0.011 * s;
    if x.abs() < hl - bezel && y.abs() < hw - bezel {
        // Screen with a soft reflection.
        let k = 1.0 + 0.8 * (1.0 - ((x + y) / (hl + hw)).abs() as f32).max(0.0).powi(4);
        return at(shade(second, k), h);
    }
    // A home button on the +x bezel.
    if (x - (hl - bezel / 2.0)).hypot(y) < bezel * 0.3 {
        return at(accent, h);
    }
    at(shade(main, 0.97 + 0.05 * p.tex(200.0)), h)
}

fn fruit(p: &Paint) -> Option<Surface> {
    let (x, y, s, h) = (p.x, p.y, p.s, p.h);
    let [main, second, accent] = p.colours;
    let r = nominal_size(p.class).0 / 2.0 * s;
    // Apples are a little flattened along y.
    let ry = if p.class == Class::Apple { r * 0.94 } else { r };
    let e = (x / r).powi(2) + (y / ry).powi(2);
    if e > 1.0 {
        return None;
    }
    let centre = x.hypot(y);
    if centre < 0.08 * r {
        // Stem or navel.
        return at(accent, h);
    }
    let mottled = p.tex(if p.class == Class::Apple { 60.0 } else { 700.0 });
    let c = mix(main, second, (mottled * 1.4 - 0.3).clamp(0.0, 1.0));
    // A sphere lit from above: brighter in the middle.
    let k = 0.75 + 0.3 * (1.0 - e as f32).sqrt();
    at(shade(c, k), h * (1.0 - e).sqrt())
}

fn banana(p: &Paint) -> Option<Surface> {
    let (x, y, s, a, h) = (p.x, p.y, p.s, p.a, p.h);
    let [main, second, accent] = p.colours;
    // An arc of radius R about (0, -R), spanning ±0.62 rad.
    let big_r = 0.17 * s;
    let (dx, dy) = (x, y + big_r);
    let phi = dx.atan2(dy);
    let span = 0.6;
    if phi.abs() > span {
        return None;
    }
    let t = 1.0 - (phi / span).powi(2);
    let half = 0.018 * s * a * t.powf(0.4);
    let off = dx.hypot(dy) - big_r;
    if off.abs() > half {
        return None;
    }
    if phi.abs() > span * 0.93 {
        return at(accent, h * 0.5);
    }
    let k = 0.85 + 0.25 * (1.0 - (off / half).abs() as f32);
    at(shade(mix(main, second, p.tex(80.0)), k), h * t)
}

fn basket(p: &Paint) -> Option<Surface> {
    let (x, y, s, a, h) = (p.x, p.y, p.s, p.a, p.h);
    let [main, second, accent] = p.colours;
    let (hl, hw) = (0.15 * s, 0.105 * s * a);
    if x.abs() > hl || y.abs() > hw || corner_out(x, y, hl, hw, 0.03 * s) {
        return None;
    }
    let rim = 0.014 * s;
    if x.abs() > hl - rim || y.abs() > hw - rim {
        return at(shade(second, 0.9 + 0.15 * p.tex(250.0)), h);
    }
    // Woven bottom.
    let pitch = 0.01 * s;
    let weave = ((x / pitch).floor() + (y / pitch).floor()) as i64 % 2 == 0;
    let c = if weave { main } else { accent };
    at(shade(c, 0.85 + 0.1 * p.tex(300.0)), h * 0.12)
}

/// Outside a rounded end of radius `r` at the `u = 0` end of a bar along u.
fn capsule_out(u: f64, v: f64, r: f64) -> bool {
    u < r && (u - r).hypot(v) > r
}

/// Outside the rounded corners (radius `r`) of a rectangle of half sizes `hl` x `hw`.
fn corner_out(x: f64, y: f64, hl: f64, hw: f64, r: f64) -> bool {
    let (cx, cy) = (x.abs() - (hl - r), y.abs() - (hw - r));
    cx > 0.0 && cy > 0.0 && cx.hypot(cy) > r
}

fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn area(i: &Instance) -> (f64, f64, f64, f64, f64) {
        // Footprint area (m²) and its extent, sampled on a 0.5 mm grid.
        let step = 0.0005;
        let (mut n, mut minx, mut maxx, mut miny, mut maxy) =
            (0usize, 1.0f64, -1.0f64, 1.0f64, -1.0f64);
        for a in -400..400 {
            for b in -400..400 {
                let (x, y) = (a as f64 * step, b as f64 * step);
                if i.surface(x, y).is_some() {
                    n += 1;
                    minx = minx.min(x);
                    maxx = maxx.max(x);
                    miny = miny.min(y);
                    maxy = maxy.max(y);
                }
            }
        }
        (n as f64 * step * step, minx, maxx, miny, maxy)
    }

    #[test]
    fn every_class_fits_inside_its_half_extents() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for c in Class::ALL {
            for style in [Style::Real, Style::Generated] {
                let i = Instance::random(c, style, &mut rng);
                let (hl, hw) = i.half_extents();
                let (a, minx, maxx, miny, maxy) = area(&i);
                assert!(a > 0.0, "{c} has no area");
                let tol = 0.002;
                assert!(
                    minx >= -hl - tol && maxx <= hl + tol,
                    "{c}: x {minx}..{maxx} vs {hl}"
                );
                assert!(
                    miny >= -hw - tol && maxy <= hw + tol,
                    "{c}: y {miny}..{maxy} vs {hw}"
                );
                // And fills a fair part of it (the extents are not loose).
                assert!(maxx - minx > 1.6 * hl, "{c}: x extent loose");
                assert!(maxy - miny > 1.2 * hw, "{c}: y extent loose");
            }
        }
    }

    #[test]
    fn a_fork_has_gaps_between_its_tines_and_a_knife_has_none() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let fork = Instance::random(Class::Fork, Style::Real, &mut rng);
        let x = fork.half_extents().0 - 0.01 * fork.scale;
        let hits: Vec<bool> = (-100..100)
            .map(|k| fork.surface(x, k as f64 * 0.0002).is_some())
            .collect();
        let runs = hits.windows(2).filter(|w| w[0] && !w[1]).count();
        assert_eq!(runs, 4, "four tines");
        let knife = Instance::random(Class::Knife, Style::Real, &mut rng);
        let x = 0.0;
        let hits: Vec<bool> = (-100..100)
            .map(|k| knife.surface(x, k as f64 * 0.0002).is_some())
            .collect();
        assert_eq!(hits.windows(2).filter(|w| w[0] && !w[1]).count(), 1);
    }

    #[test]
    fn a_knife_handle_is_darker_than_its_blade_in_both_styles() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for style in [Style::Real, Style::Generated] {
            for _ in 0..10 {
                let k = Instance::random(Class::Knife, style, &mut rng);
                let hl = k.half_extents().0;
                let lum = |s: Surface| s.albedo.iter().sum::<f32>();
                let handle = lum(k.surface(-hl * 0.7, 0.0).unwrap());
                let blade = lum(k.surface(hl * 0.4, 0.0).unwrap());
                assert!(handle < blade, "{style:?}");
            }
        }
    }
}
