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

/// Smooth value noise in [0, 1) at `(x, y)` in lattice units.
pub fn value(seed: u64, x: f64, y: f64) -> f64 {
    let (fx, fy) = (floor(x), floor(y));
    let (i, j) = (fx as i64, fy as i64);
    let (tx, ty) = (smooth(x - fx), smooth(y - fy));
    let a = lattice(seed, i, j);
    let b = lattice(seed, i + 1, j);
    let c = lattice(seed, i, j + 1);
    let d = lattice(seed, i + 1, j + 1);
    let top = a + (b - a) * tx;
    let bottom = c + (d - c) * tx;
    top + (bottom - top) * ty
}

/// Fractal noise: four octaves of [`value`], in [0, 1).
pub fn fractal(seed: u64, x: f64, y: f64) -> f64 {
    let mut sum = 0.0;
    let mut amp = 0.5;
    let mut f = 1.0;
    let mut norm = 0.0;
    for o in 0..4 {
        sum += amp * value(seed.wrapping_add(o), x * f, y * f);
        norm += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / norm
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
    fn value_noise_is_continuous() {
        let a = value(1, 3.999_999, 2.5);
        let b = value(1, 4.000_001, 2.5);
        assert!((a - b).abs() < 1e-4);
    }
}
