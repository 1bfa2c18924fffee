//! Distance transforms of instance masks (the image crates' work, kept out of the domain
//! types so that `dallebot-types` needs no image library).

use dallebot_types::Mask;

/// Each pixel's distance to the nearest outside pixel, over the mask's box grown by a
/// one-pixel margin (row-major, `width + 2` wide).
pub fn inner_distance(mask: &Mask) -> Vec<f32> {
    let outside = image::GrayImage::from_fn(mask.width + 2, mask.height + 2, |i, j| {
        let inside = mask.get(mask.x as i64 + i as i64 - 1, mask.y as i64 + j as i64 - 1);
        image::Luma([if inside { 0 } else { 255 }])
    });
    imageproc::distance_transform::euclidean_squared_distance_transform(&outside)
        .pixels()
        .map(|q| (q.0[0] as f32).sqrt())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_centre_of_a_square_is_farthest_from_outside() {
        let m = Mask::from_fn(20, 20, |u, v| (5..14).contains(&u) && (5..14).contains(&v)).unwrap();
        let d = inner_distance(&m);
        let w = m.width as usize + 2;
        // Box 9 x 9 plus the margin: the centre pixel (5, 5) of the grown box is 5 from out.
        assert_eq!(d[5 * w + 5], 5.0);
        assert_eq!(d[w + 1], 1.0);
        assert_eq!(d[0], 0.0);
        assert_eq!(d.iter().cloned().fold(0.0, f32::max), 5.0);
    }
}
