//! Deterministic value noise: textures that depend only on a seed and a position.

/// A hash of a lattice point to [0, 1).
fn lattice(seed: u64, i: i64, j: i64) -> f64 {
    let mut h = seed
        ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    // splitmix64 finaliser: good avalanche, no state.
    h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^= h >> 31;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// `x.floor()` for |x| < 2^63, inline: without SSE4.1 the standard one is a call into libm,
/// and the renderer floors twice per noise sample. (It gives +0 for -0; where it is used,
/// `x - floor(x)` is a zero either way.)
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// The hashes of a lattice cell's four corners.
#[derive(Clone, Copy)]
struct Cell {
    seed: u64,
    i: i64,
    j: i64,
    corners: [f64; 4],
}

impl Cell {
    fn new(seed: u64, i: i64, j: i64) -> Cell {
        Cell {
            seed,
            i,
            j,
            corners: [
                lattice(seed, i, j),
                lattice(seed, i + 1, j),
                lattice(seed, i, j + 1),
                lattice(seed, i + 1, j + 1),
            ],
        }
    }
}

/// [`value`] with the cell of the last call remembered.
#[inline]
fn value_in(cell: &mut Option<Cell>, seed: u64, x: f64, y: f64) -> f64 {
    let (fx, fy) = (floor(x), floor(y));
    let (i, j) = (fx as i64, fy as i64);
    let c = match cell {
        Some(c) if c.seed == seed && c.i == i && c.j == j => c,
        _ => cell.insert(Cell::new(seed, i, j)),
    };
    let [a, b, c, d] = c.corners;
    let (tx, ty) = (smooth(x - fx), smooth(y - fy));
    let top = a + (b - a) * tx;
    let bottom = c + (d - c) * tx;
    top + (bottom - top) * ty
}

/// Smooth value noise in [0, 1) at `(x, y)` in lattice units.
pub fn value(seed: u64, x: f64, y: f64) -> f64 {
    value_in(&mut None, seed, x, y)
}

/// Fractal noise: four octaves of [`value`], in [0, 1).
pub fn fractal(seed: u64, x: f64, y: f64) -> f64 {
    Fractal::default().at(seed, x, y)
}

/// [`fractal`] noise for a run of nearby samples, as a renderer's row draws them: each
/// octave's last lattice cell is remembered, and a sample in the same cell as the one
/// before (the usual case: a cell spans many pixels) skips its corners' hashes. The values
/// are [`fractal`]'s, bit for bit.
#[derive(Clone, Copy, Default)]
pub struct Fractal([Option<Cell>; 4]);

impl Fractal {
    pub fn at(&mut self, seed: u64, x: f64, y: f64) -> f64 {
        let mut sum = 0.0;
        let mut amp = 0.5;
        let mut f = 1.0;
        let mut norm = 0.0;
        for (o, cell) in self.0.iter_mut().enumerate() {
            sum += amp * value_in(cell, seed.wrapping_add(o as u64), x * f, y * f);
            norm += amp;
            amp *= 0.5;
            f *= 2.0;
        }
        sum / norm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_bounded_and_seeded() {
        let mut differs = false;
        for k in 0..200 {
            let (x, y) = (k as f64 * 0.37, k as f64 * 0.11);
            let v = fractal(5, x, y);
            assert!((0.0..1.0).contains(&v));
            assert_eq!(v, fractal(5, x, y));
            differs |= v != fractal(6, x, y);
        }
        assert!(differs);
    }

    #[test]
    fn the_inline_floor_is_the_standard_one() {
        for x in [
            -3.5,
            -3.0,
            -0.5,
            -1e-300,
            0.0,
            0.25,
            1.0,
            2.999_999,
            1e15 + 0.5,
            -1e15 - 0.5,
        ] {
            assert_eq!(floor(x), x.floor(), "{x}");
        }
    }

    #[test]
    fn remembered_cells_give_the_same_noise() {
        let mut f = Fractal::default();
        for k in 0..2000 {
            // Steps much smaller than a cell, and a seed change now and then.
            let (x, y) = (k as f64 * 0.013 - 7.0, k as f64 * 0.007 + 3.0);
            let seed = 11 + (k / 500) as u64;
            assert_eq!(f.at(seed, x, y).to_bits(), fractal(seed, x, y).to_bits());
        }
    }

    #[test]
    fn value_noise_is_continuous() {
        let a = value(1, 3.999_999, 2.5);
        let b = value(1, 4.000_001, 2.5);
        assert!((a - b).abs() < 1e-4);
    }
}
