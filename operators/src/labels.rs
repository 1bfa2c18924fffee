//! Connected components of a binary mask, through imageproc's labelling.

use image::{GrayImage, Luma};
pub use imageproc::region_labelling::Connectivity;

/// The component of each pixel of `bits` (`w` × `h`, row by row): 0 for background, then
/// 1, 2, ... in imageproc's order.
///
/// imageproc 0.27 sizes its union-find by the pixel count while its labels start at 1, so
/// an image in which every pixel starts a component of its own (one foreground pixel)
/// asks for the label `w · h` and panics; that case is answered here.
pub fn label(bits: &[bool], w: u32, h: u32, conn: Connectivity) -> Vec<u32> {
    assert_eq!(bits.len(), w as usize * h as usize, "a mask of {w} x {h}");
    if bits.len() == 1 {
        return vec![u32::from(bits[0])];
    }
    let gray = GrayImage::from_fn(w, h, |u, v| {
        Luma([if bits[(v * w + u) as usize] { 255 } else { 0 }])
    });
    imageproc::region_labelling::connected_components(&gray, conn, Luma([0u8])).into_raw()
}

#[cfg(test)]
mod tests {
    use super::*;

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
