//! Connected components of a binary mask, labelled run by run.
//!
//! The segmenter labels masks several times per image; imageproc's pixel-by-pixel
//! union-find was most of its time. This labels runs of foreground pixels instead (a row's
//! run joins the runs of the row above that it touches), with the same labels: components
//! numbered from 1 in the raster order of their first pixel.

use image::{GrayImage, Luma};
pub use imageproc::region_labelling::Connectivity;

/// The component of each pixel of `bits` (`w` × `h`, row by row): 0 for background, then
/// 1, 2, ... in the raster order of each component's first pixel.
pub fn label(bits: &[bool], w: u32, h: u32, conn: Connectivity) -> Vec<u32> {
    let (w, h) = (w as usize, h as usize);
    assert_eq!(bits.len(), w * h, "a mask of {w} x {h}");
    // A run touches a run of the row above that overlaps it, or (eight-connected) that
    // ends or starts one pixel beyond it.
    let reach = usize::from(conn == Connectivity::Eight);
    // Runs as (row, start, end), end exclusive, in raster order.
    let mut runs: Vec<(usize, usize, usize)> = Vec::new();
    let mut parent: Vec<usize> = Vec::new();
    let mut above = 0..0;
    for y in 0..h {
        let row = &bits[y * w..(y + 1) * w];
        let first = runs.len();
        let mut p = above.start;
        let mut x = 0;
        while x < w {
            if !row[x] {
                x += 1;
                continue;
            }
            let start = x;
            while x < w && row[x] {
                x += 1;
            }
            let id = runs.len();
            runs.push((y, start, x));
            parent.push(id);
            while p < above.end && runs[p].2 + reach <= start {
                p += 1;
            }
            // The last run touched may touch the next run of this row too: `p` stays.
            let mut q = p;
            while q < above.end && runs[q].1 < x + reach {
                union(&mut parent, id, q);
                q += 1;
            }
        }
        above = first..runs.len();
    }
    let mut out = vec![0u32; w * h];
    let mut numbered = vec![0u32; runs.len()];
    let mut count = 0;
    for (i, &(y, start, end)) in runs.iter().enumerate() {
        let root = find(&mut parent, i);
        if numbered[root] == 0 {
            count += 1;
            numbered[root] = count;
        }
        out[y * w + start..y * w + end].fill(numbered[root]);
    }
    out
}

/// imageproc's pixel-by-pixel labelling, which [`label`] replaced and must agree with: for
/// tests and the benchmarks' baseline.
pub fn label_reference(bits: &[bool], w: u32, h: u32, conn: Connectivity) -> Vec<u32> {
    assert_eq!(bits.len(), w as usize * h as usize, "a mask of {w} x {h}");
    // imageproc 0.27 sizes its union-find by the pixel count while its labels start at 1:
    // a one-pixel image that is foreground would ask for label 1 of 1 and panic.
    if bits.len() == 1 {
        return vec![u32::from(bits[0])];
    }
    let gray = GrayImage::from_fn(w, h, |u, v| {
        Luma([if bits[(v * w + u) as usize] { 255 } else { 0 }])
    });
    imageproc::region_labelling::connected_components(&gray, conn, Luma([0u8])).into_raw()
}

/// The root of `i` in the union-find `parent`, halving the path on the way.
pub(crate) fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

fn union(parent: &mut [usize], a: usize, b: usize) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    // The earlier run is the root: a component's root is its first run.
    let (lo, hi) = (ra.min(rb), ra.max(rb));
    parent[hi] = lo;
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn labels_are_imageprocs_on_random_masks() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for case in 0..400 {
            let (w, h) = (rng.random_range(1..40u32), rng.random_range(1..40u32));
            // From sparse specks to nearly full, so that runs merge in every way.
            let density = rng.random_range(0.05..0.95);
            let bits: Vec<bool> = (0..w * h).map(|_| rng.random_bool(density)).collect();
            for conn in [Connectivity::Four, Connectivity::Eight] {
                assert_eq!(
                    label(&bits, w, h, conn),
                    label_reference(&bits, w, h, conn),
                    "case {case}: {w} x {h}, {conn:?}"
                );
            }
        }
    }

    #[test]
    fn a_u_joins_where_its_arms_meet_below_and_an_empty_mask_has_none() {
        // Two arms that are two components until the bottom row joins them.
        let bits = [
            true, false, true, //
            true, false, true, //
            true, true, true,
        ];
        assert_eq!(
            label(&bits, 3, 3, Connectivity::Four),
            vec![1, 0, 1, 1, 0, 1, 1, 1, 1]
        );
        assert_eq!(label(&[false; 6], 3, 2, Connectivity::Eight), vec![0; 6]);
        assert_eq!(label(&[], 0, 0, Connectivity::Eight), Vec::<u32>::new());
    }

    #[test]
    fn a_single_pixel_is_one_component_or_none() {
        for conn in [Connectivity::Four, Connectivity::Eight] {
            assert_eq!(label(&[true], 1, 1, conn), vec![1]);
            assert_eq!(label(&[false], 1, 1, conn), vec![0]);
        }
    }

    #[test]
    fn diagonal_neighbours_join_only_with_eight_connectivity() {
        let bits = [true, false, false, true];
        assert_eq!(label(&bits, 2, 2, Connectivity::Four), vec![1, 0, 0, 2]);
        assert_eq!(label(&bits, 2, 2, Connectivity::Eight), vec![1, 0, 0, 1]);
    }
}
