//! Reading the image files users have: colour photographs as JPEG, PNG (8 or 16 bit, grey,
//! RGB or RGBA) or WebP, and depth images as 16-bit greyscale PNG in millimetres.
//!
//! The format is read from the content, never from the file name (phones and tools name
//! files loosely). EXIF orientation is applied, so a photo taken with the phone turned shows
//! the table the way its viewer does. Alpha is dropped from colour images. A file that is
//! damaged or cut short is an error, not a partly grey picture.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageDecoder, ImageFormat, ImageReader, RgbImage};

use crate::project::Depth;

/// Why an image file could not be used. Every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum ImageFileError {
    #[error("cannot read `{path}`: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("`{path}` is empty (0 bytes)")]
    Empty { path: String },
    #[error(
        "`{path}` is not a JPEG, PNG or WebP image (its content starts with {start}); the format is read from the content, not the file name"
    )]
    UnknownFormat { path: String, start: String },
    #[error("`{path}` is a {} image; convert it to JPEG, PNG or WebP", name_of(*.format))]
    UnsupportedFormat { path: String, format: ImageFormat },
    #[error("`{path}` is a damaged or incomplete {} file: {detail}", name_of(*.format))]
    Damaged {
        path: String,
        format: ImageFormat,
        detail: String,
    },
    #[error(
        "depth image `{path}` is {found}; a depth image must be a 16-bit greyscale PNG in millimetres"
    )]
    NotDepth { path: String, found: String },
    #[error(
        "`{path}` is {width} x {height} pixels, more than the {} megapixels read; scale it down (a table's photo needs far fewer)",
        MAX_PIXELS / 1_000_000
    )]
    TooLarge {
        path: String,
        width: u32,
        height: u32,
    },
}

/// The most pixels an image may have, checked from its header before anything is
/// decoded: a camera's photo has a few megapixels, a small file can claim billions.
pub const MAX_PIXELS: u64 = 40_000_000;

/// Reads a colour image (JPEG, PNG, WebP) as 8-bit RGB, upright.
pub fn read_colour(path: &Path) -> Result<RgbImage, ImageFileError> {
    let bytes = read(path)?;
    decode_colour(&bytes, &path.display().to_string())
}

/// Reads a depth image: a 16-bit greyscale PNG, millimetres.
pub fn read_depth(path: &Path) -> Result<Depth, ImageFileError> {
    let bytes = read(path)?;
    decode_depth(&bytes, &path.display().to_string())
}

fn read(path: &Path) -> Result<Vec<u8>, ImageFileError> {
    std::fs::read(path).map_err(|source| ImageFileError::Read {
        path: path.display().to_string(),
        source,
    })
}

/// Decodes a colour image from its bytes; `name` says where they came from in errors.
pub fn decode_colour(bytes: &[u8], name: &str) -> Result<RgbImage, ImageFileError> {
    let img = decode(bytes, name, format_of(bytes, name)?)?;
    // to_rgb8 replicates grey, scales 16-bit samples to 8 and drops alpha.
    Ok(img.to_rgb8())
}

/// Decodes a depth image from its bytes; `name` says where they came from in errors.
pub fn decode_depth(bytes: &[u8], name: &str) -> Result<Depth, ImageFileError> {
    let not_depth = |found: String| ImageFileError::NotDepth {
        path: name.to_owned(),
        found,
    };
    let format = format_of(bytes, name)?;
    if format != ImageFormat::Png {
        // JPEG and lossy WebP change values, and neither holds 16 bits: refused before
        // anything is decoded.
        return Err(not_depth(format!("a {} image", name_of(format))));
    }
    match decode(bytes, name, format)? {
        DynamicImage::ImageLuma16(d) => Ok(d),
        DynamicImage::ImageLuma8(_) => Err(not_depth("an 8-bit greyscale PNG".into())),
        other => Err(not_depth(format!("a colour PNG ({:?})", other.color()))),
    }
}

/// The format of an image file by its content: JPEG, PNG or WebP, or why not.
fn format_of(bytes: &[u8], name: &str) -> Result<ImageFormat, ImageFileError> {
    if bytes.is_empty() {
        return Err(ImageFileError::Empty { path: name.into() });
    }
    let format = image::guess_format(bytes).map_err(|_| ImageFileError::UnknownFormat {
        path: name.into(),
        start: describe_start(bytes),
    })?;
    match format {
        ImageFormat::Jpeg | ImageFormat::Png | ImageFormat::WebP => Ok(format),
        _ => Err(ImageFileError::UnsupportedFormat {
            path: name.into(),
            format,
        }),
    }
}

/// Decodes an image of a known format and turns it upright.
fn decode(bytes: &[u8], name: &str, format: ImageFormat) -> Result<DynamicImage, ImageFileError> {
    let damaged = |detail: String| ImageFileError::Damaged {
        path: name.into(),
        format,
        detail,
    };
    if format == ImageFormat::Jpeg {
        // The JPEG decoder fills what is missing with grey rather than failing.
        jpeg_complete(bytes).map_err(damaged)?;
    }
    let mut decoder = ImageReader::with_format(Cursor::new(bytes), format)
        .into_decoder()
        .map_err(|e| damaged(e.to_string()))?;
    let (width, height) = decoder.dimensions();
    if u64::from(width) * u64::from(height) > MAX_PIXELS {
        return Err(ImageFileError::TooLarge {
            path: name.into(),
            width,
            height,
        });
    }
    let orientation = decoder
        .orientation()
        .map_err(|e| damaged(format!("its orientation (EXIF): {e}")))?;
    let mut img = DynamicImage::from_decoder(decoder).map_err(|e| damaged(e.to_string()))?;
    img.apply_orientation(orientation);
    Ok(img)
}

/// A format's name as people write it.
fn name_of(format: ImageFormat) -> String {
    match format {
        ImageFormat::Jpeg => "JPEG".into(),
        ImageFormat::Png => "PNG".into(),
        ImageFormat::WebP => "WebP".into(),
        other => format!("{other:?}").to_uppercase(),
    }
}

/// The first bytes of a file that is no image, as a person can read them.
fn describe_start(bytes: &[u8]) -> String {
    let head = &bytes[..bytes.len().min(16)];
    let text = head
        .iter()
        .all(|b| b.is_ascii_graphic() || b.is_ascii_whitespace());
    if text {
        format!("the text {:?}", String::from_utf8_lossy(head))
    } else {
        let hex: Vec<String> = head.iter().map(|b| format!("{b:02x}")).collect();
        format!("the bytes {}", hex.join(" "))
    }
}

/// Checks that a JPEG stream reaches its end-of-image marker: walks the marker segments
/// and the entropy-coded data after each start-of-scan.
fn jpeg_complete(bytes: &[u8]) -> Result<(), String> {
    const SOI: u8 = 0xD8;
    const EOI: u8 = 0xD9;
    const SOS: u8 = 0xDA;
    let cut = |what: &str| {
        format!(
            "the file ends {what} (at byte {}); it was cut short",
            bytes.len()
        )
    };
    if bytes.get(..2) != Some(&[0xFF, SOI]) {
        return Err("it does not start with a JPEG start-of-image marker".into());
    }
    let mut i = 2;
    loop {
        // A marker: 0xFF (possibly repeated as fill), then its code.
        if bytes.get(i) != Some(&0xFF) {
            return match bytes.get(i) {
                None => Err(cut("before its end-of-image marker")),
                Some(b) => Err(format!("byte {i} is {b:#04x} where a marker must start")),
            };
        }
        while bytes.get(i) == Some(&0xFF) {
            i += 1;
        }
        let Some(&code) = bytes.get(i) else {
            return Err(cut("inside a marker"));
        };
        i += 1;
        match code {
            EOI => return Ok(()),
            0x01 | 0xD0..=0xD7 => continue,
            _ => {}
        }
        let Some(len) = bytes.get(i..i + 2) else {
            return Err(cut("inside a segment's length"));
        };
        let len = u16::from_be_bytes([len[0], len[1]]) as usize;
        if len < 2 {
            return Err(format!("segment {code:#04x} at byte {i} has length {len}"));
        }
        i += len;
        if i > bytes.len() {
            return Err(cut(&format!("inside segment {code:#04x}")));
        }
        if code == SOS {
            // Entropy-coded data: 0xFF is followed by 0x00 (a stuffed byte), a restart
            // marker, or the next marker.
            loop {
                match bytes.get(i..i + 2) {
                    None => return Err(cut("inside the image data")),
                    Some([0xFF, next]) if *next != 0 && !(0xD0..=0xD7).contains(next) => break,
                    _ => i += 1,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::codecs::jpeg::JpegEncoder;
    use image::{Luma, Rgb, Rgba};

    #[test]
    fn an_image_beyond_the_pixel_limit_is_refused_from_its_header() {
        // A 7000 x 6000 PNG of one colour: 42 megapixels in a few kilobytes.
        let big = DynamicImage::ImageLuma8(image::GrayImage::new(7000, 6000));
        let png = encoded(&big, ImageFormat::Png);
        assert!(png.len() < 1_000_000, "{} bytes", png.len());
        let err = decode_colour(&png, "huge.png").unwrap_err().to_string();
        assert!(
            err.contains("`huge.png` is 7000 x 6000 pixels") && err.contains("40 megapixels"),
            "{err}"
        );
    }

    /// A picture whose corners differ, so a turn or a mirror shows.
    fn corners(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |u, v| {
            let r = if u < w / 2 { 230 } else { 20 };
            let g = if v < h / 2 { 230 } else { 20 };
            Rgb([r, g, 120])
        })
    }

    fn encoded(img: &DynamicImage, format: ImageFormat) -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        img.write_to(&mut out, format).unwrap();
        out.into_inner()
    }

    fn jpeg(img: &RgbImage, quality: u8) -> Vec<u8> {
        let mut out = Vec::new();
        JpegEncoder::new_with_quality(&mut out, quality)
            .encode_image(img)
            .unwrap();
        out
    }

    /// The largest difference of any sample.
    fn max_diff(a: &RgbImage, b: &RgbImage) -> u8 {
        assert_eq!(a.dimensions(), b.dimensions());
        a.as_raw()
            .iter()
            .zip(b.as_raw())
            .map(|(x, y)| x.abs_diff(*y))
            .max()
            .unwrap()
    }

    #[test]
    fn png_of_every_layout_decodes_to_the_same_rgb() {
        let rgb = corners(16, 12);
        let rgba = DynamicImage::ImageRgba8(image::RgbaImage::from_fn(16, 12, |u, v| {
            let p = rgb.get_pixel(u, v).0;
            Rgba([p[0], p[1], p[2], (u * 10) as u8])
        }));
        let rgb16 = DynamicImage::ImageRgb16(image::ImageBuffer::from_fn(16, 12, |u, v| {
            let p = rgb.get_pixel(u, v).0;
            Rgb(p.map(|c| c as u16 * 257))
        }));
        for (what, img) in [
            ("RGB", DynamicImage::ImageRgb8(rgb.clone())),
            ("RGBA", rgba),
            ("16-bit RGB", rgb16),
        ] {
            let got = decode_colour(&encoded(&img, ImageFormat::Png), what).unwrap();
            assert_eq!(got, rgb, "{what}");
        }
        let grey = image::GrayImage::from_fn(4, 3, |u, v| Luma([(u * 40 + v) as u8]));
        let got = decode_colour(
            &encoded(&DynamicImage::ImageLuma8(grey.clone()), ImageFormat::Png),
            "grey",
        )
        .unwrap();
        assert_eq!(got.get_pixel(3, 2).0, [122, 122, 122]);
        let grey16 = image::ImageBuffer::from_fn(4, 3, |u, _| Luma([u as u16 * 257 * 60]));
        let got = decode_colour(
            &encoded(&DynamicImage::ImageLuma16(grey16), ImageFormat::Png),
            "grey16",
        )
        .unwrap();
        assert_eq!(got.get_pixel(2, 0).0, [120, 120, 120]);
    }

    #[test]
    fn jpeg_and_webp_decode_by_content_whatever_the_name() {
        let rgb = corners(32, 24);
        let from_jpeg = decode_colour(&jpeg(&rgb, 90), "photo.png").unwrap();
        assert!(
            max_diff(&from_jpeg, &rgb) < 40,
            "lossy, but the same picture"
        );
        let webp = encoded(&DynamicImage::ImageRgb8(rgb.clone()), ImageFormat::WebP);
        assert_eq!(
            decode_colour(&webp, "photo.jpg").unwrap(),
            rgb,
            "the encoder writes lossless WebP"
        );
    }

    /// A JPEG with an EXIF APP1 segment holding only the orientation tag.
    fn with_orientation(jpeg: &[u8], orientation: u16) -> Vec<u8> {
        let mut tiff = Vec::new();
        tiff.extend_from_slice(b"II*\0");
        tiff.extend_from_slice(&8u32.to_le_bytes()); // first IFD
        tiff.extend_from_slice(&1u16.to_le_bytes()); // one entry
        tiff.extend_from_slice(&0x0112u16.to_le_bytes()); // Orientation
        tiff.extend_from_slice(&3u16.to_le_bytes()); // SHORT
        tiff.extend_from_slice(&1u32.to_le_bytes()); // one value
        tiff.extend_from_slice(&orientation.to_le_bytes());
        tiff.extend_from_slice(&[0, 0]);
        tiff.extend_from_slice(&0u32.to_le_bytes()); // no next IFD
        let mut app1 = b"Exif\0\0".to_vec();
        app1.extend_from_slice(&tiff);
        let mut out = jpeg[..2].to_vec();
        out.extend_from_slice(&[0xFF, 0xE1]);
        out.extend_from_slice(&((app1.len() + 2) as u16).to_be_bytes());
        out.extend_from_slice(&app1);
        out.extend_from_slice(&jpeg[2..]);
        out
    }

    #[test]
    fn exif_orientation_turns_a_jpeg_upright() {
        let upright = corners(32, 24);
        // Stored turned a quarter to the left; orientation 6 says: turn it 90 degrees
        // clockwise to view.
        let stored = image::imageops::rotate270(&upright);
        let file = with_orientation(&jpeg(&stored, 95), 6);
        let got = decode_colour(&file, "turned.jpg").unwrap();
        assert_eq!(got.dimensions(), (32, 24));
        assert!(max_diff(&got, &upright) < 40);
        // Without the tag the same pixels stay as stored.
        let plain = decode_colour(&jpeg(&stored, 95), "plain.jpg").unwrap();
        assert_eq!(plain.dimensions(), (24, 32));
    }

    #[test]
    fn depth_is_a_16_bit_grey_png_only() {
        let d = Depth::from_fn(5, 4, |u, v| Luma([(700 + u * 10 + v) as u16]));
        let png16 = encoded(&DynamicImage::ImageLuma16(d.clone()), ImageFormat::Png);
        assert_eq!(decode_depth(&png16, "d.png").unwrap(), d);
        let grey8 = DynamicImage::ImageLuma8(image::GrayImage::new(5, 4));
        let err = decode_depth(&encoded(&grey8, ImageFormat::Png), "d8.png").unwrap_err();
        assert!(err.to_string().contains("an 8-bit greyscale PNG"), "{err}");
        let colour = DynamicImage::ImageRgb8(corners(5, 4));
        let err = decode_depth(&encoded(&colour, ImageFormat::Png), "c.png").unwrap_err();
        assert!(err.to_string().contains("a colour PNG"), "{err}");
        let err = decode_depth(&jpeg(&corners(8, 8), 90), "d.jpg").unwrap_err();
        assert!(err.to_string().contains("a JPEG image"), "{err}");
    }

    #[test]
    fn broken_files_are_errors_that_name_the_file() {
        let file = jpeg(&corners(64, 48), 90);
        let cut = &file[..file.len() * 2 / 3];
        let err = decode_colour(cut, "cut.jpg").unwrap_err();
        assert!(matches!(err, ImageFileError::Damaged { .. }), "{err}");
        assert!(err.to_string().contains("`cut.jpg`") && err.to_string().contains("cut short"));

        let png = encoded(&DynamicImage::ImageRgb8(corners(64, 48)), ImageFormat::Png);
        let err = decode_colour(&png[..png.len() / 2], "cut.png").unwrap_err();
        assert!(matches!(err, ImageFileError::Damaged { .. }), "{err}");

        let webp = encoded(&DynamicImage::ImageRgb8(corners(64, 48)), ImageFormat::WebP);
        let err = decode_colour(&webp[..webp.len() / 2], "cut.webp").unwrap_err();
        assert!(matches!(err, ImageFileError::Damaged { .. }), "{err}");

        let err = decode_colour(b"hello, this is not a picture\n", "notes.png").unwrap_err();
        assert!(matches!(err, ImageFileError::UnknownFormat { .. }), "{err}");
        assert!(err.to_string().contains("\"hello, this is n"), "{err}");

        let err = decode_colour(b"", "empty.png").unwrap_err();
        assert_eq!(err.to_string(), "`empty.png` is empty (0 bytes)");

        let gif = b"GIF89a\x01\x00\x01\x00\x00\x00\x00;";
        let err = decode_colour(gif, "anim.gif").unwrap_err();
        assert!(
            matches!(err, ImageFileError::UnsupportedFormat { .. }),
            "{err}"
        );
    }

    #[test]
    fn the_jpeg_walk_finds_the_end_or_says_where_it_stops() {
        let file = jpeg(&corners(40, 30), 80);
        assert_eq!(jpeg_complete(&file), Ok(()));
        // Data after the end (camera trailers) is fine.
        let mut trailer = file.clone();
        trailer.extend_from_slice(b"trailer");
        assert_eq!(jpeg_complete(&trailer), Ok(()));
        // Cut anywhere before the end-of-image marker: always reported.
        for n in (2..file.len() - 1).step_by(7) {
            assert!(jpeg_complete(&file[..n]).is_err(), "cut at {n}");
        }
        assert!(jpeg_complete(b"\xFF\xD8\xFF\xE0\x00\x01").is_err());
    }

    #[test]
    fn files_are_read_from_disk_with_their_name_in_errors() {
        let dir = std::env::temp_dir().join(format!("dbt-image-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("table.jpeg");
        std::fs::write(&path, jpeg(&corners(8, 8), 90)).unwrap();
        assert_eq!(read_colour(&path).unwrap().dimensions(), (8, 8));
        let missing = dir.join("missing.png");
        let err = read_colour(&missing).unwrap_err();
        assert!(err.to_string().contains("missing.png"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
