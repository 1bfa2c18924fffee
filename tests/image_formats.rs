//! `dallebot plan` on the image files users have: JPEG, WebP and PNG of every layout, read
//! by content; a real photograph; and broken files, which are errors that name the file.

mod common;

use common::*;
use image::codecs::jpeg::JpegEncoder;
use image::{DynamicImage, ImageFormat, Rgb, Rgba};
use std::path::{Path, PathBuf};
use std::process::Output;

fn plan(initial: &Path, out: &Path, more: &[&str]) -> Output {
    plan_peak(initial, out, more).0
}

/// `dallebot plan` and its peak resident memory, KiB.
fn plan_peak(initial: &Path, out: &Path, more: &[&str]) -> (Output, u64) {
    // The classical perception: these tests are about reading files, not about the models.
    let mut args = vec![
        "plan",
        "--perception",
        "classical",
        "--initial",
        path_str(initial),
        "--out",
        path_str(out),
    ];
    args.extend_from_slice(more);
    dallebot_peak(&args)
}

fn write_jpeg(img: &image::RgbImage, quality: u8, path: &Path) {
    let mut bytes = Vec::new();
    JpegEncoder::new_with_quality(&mut bytes, quality)
        .encode_image(img)
        .unwrap();
    std::fs::write(path, bytes).unwrap();
}

fn write_as(img: DynamicImage, format: ImageFormat, path: &Path) {
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, format).unwrap();
    std::fs::write(path, bytes.into_inner()).unwrap();
}

/// The objects a plan found: label and centroid in the initial image.
fn found(out: &Path) -> Vec<(String, f64, f64)> {
    let text = std::fs::read_to_string(out.join("plan.json")).expect("plan.json written");
    let plan: serde_json::Value = serde_json::from_str(&text).unwrap();
    plan["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            (
                o["label"].as_str().unwrap().to_owned(),
                o["initial_px"]["x"].as_f64().unwrap(),
                o["initial_px"]["y"].as_f64().unwrap(),
            )
        })
        .collect()
}

/// A desk whose objects the classical perception finds the same in a JPEG of quality 90:
/// on many scenes JPEG's artefacts change what it finds (a dark knife handle on dark wood,
/// a fork's tines), which the README lists among its known limits.
fn scene(dir: &Path) -> PathBuf {
    let scene = dir.join("scene");
    let o = dallebot(&[
        "scene",
        "--seed",
        "2",
        "--kind",
        "desk",
        "--out",
        path_str(&scene),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    scene.join("rgb.png")
}

#[test]
fn plan_reads_jpeg_webp_and_every_png_layout_like_the_png() {
    let dir = tempfile::tempdir().unwrap();
    let png = scene(dir.path());
    let rgb = image::open(&png).unwrap().to_rgb8();
    let (w, h) = rgb.dimensions();

    let jpeg = dir.path().join("scene.jpg");
    write_jpeg(&rgb, 90, &jpeg);
    // Named .png: the format is read from the content.
    let webp = dir.path().join("scene-webp.png");
    write_as(
        DynamicImage::ImageRgb8(rgb.clone()),
        ImageFormat::WebP,
        &webp,
    );
    let rgba = dir.path().join("scene-rgba.png");
    let with_alpha = image::RgbaImage::from_fn(w, h, |u, v| {
        let [r, g, b] = rgb.get_pixel(u, v).0;
        Rgba([r, g, b, 128 + (u % 128) as u8])
    });
    write_as(
        DynamicImage::ImageRgba8(with_alpha),
        ImageFormat::Png,
        &rgba,
    );
    let rgb16 = dir.path().join("scene-16bit.png");
    let deep = image::ImageBuffer::from_fn(w, h, |u, v| {
        Rgb(rgb.get_pixel(u, v).0.map(|c| c as u16 * 257))
    });
    write_as(DynamicImage::ImageRgb16(deep), ImageFormat::Png, &rgb16);

    let reference = dir.path().join("from-png");
    let o = plan(&png, &reference, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let want = found(&reference);
    assert!(want.len() >= 3, "{want:?}");

    for (file, tolerance_px) in [(&jpeg, 1.5), (&webp, 0.0), (&rgba, 0.0), (&rgb16, 0.0)] {
        let out = dir.path().join(format!(
            "from-{}",
            file.file_name().unwrap().to_string_lossy()
        ));
        let o = plan(file, &out, &[]);
        assert!(o.status.success(), "{}: {}", file.display(), stderr(&o));
        let got = found(&out);
        assert_eq!(
            got.len(),
            want.len(),
            "{}: {got:?} vs {want:?}",
            file.display()
        );
        // Segmentation order may differ: each object is matched to the nearest of its label.
        for w in &want {
            let off = got
                .iter()
                .filter(|g| g.0 == w.0)
                .map(|g| (g.1 - w.1).abs().max((g.2 - w.2).abs()))
                .fold(f64::INFINITY, f64::min);
            assert!(
                off <= tolerance_px,
                "{}: {w:?} off by {off} px in {got:?}",
                file.display()
            );
        }
    }
}

#[test]
fn a_real_photo_decodes_as_jpeg_and_as_grey_png() {
    let dir = tempfile::tempdir().unwrap();
    let photo = image::open(root().join("tests/data/coffee.png")).unwrap();
    let jpeg = dir.path().join("coffee.jpg");
    write_jpeg(&photo.to_rgb8(), 90, &jpeg);
    let grey = dir.path().join("coffee-grey.png");
    write_as(
        DynamicImage::ImageLuma8(photo.to_luma8()),
        ImageFormat::Png,
        &grey,
    );
    for file in [&jpeg, &grey] {
        let o = plan(file, &dir.path().join("out"), &[]);
        // The classical perception is made for top-down tables, not this photo: whatever
        // it concludes, the file itself was read.
        let err = stderr(&o);
        assert!(!err.contains("panicked"), "{err}");
        for about_the_file in [
            "cannot read",
            "not a JPEG, PNG or WebP",
            "damaged",
            "is empty",
        ] {
            assert!(!err.contains(about_the_file), "{}: {err}", file.display());
        }
    }
}

#[test]
fn broken_image_files_are_errors_that_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let png = scene(dir.path());
    let out = dir.path().join("out");
    let rgb = image::open(&png).unwrap().to_rgb8();

    let jpeg = dir.path().join("whole.jpg");
    write_jpeg(&rgb, 90, &jpeg);
    let bytes = std::fs::read(&jpeg).unwrap();
    let cut = dir.path().join("cut.jpg");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let text = dir.path().join("notes.png");
    std::fs::write(&text, "shopping: milk, coffee\n").unwrap();
    let empty = dir.path().join("empty.png");
    std::fs::write(&empty, "").unwrap();

    let exits_2 = |o: &Output, parts: &[&str]| {
        assert_clear_failure(o, parts);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(o));
        // Nothing was recorded, so the error speaks of no recording.
        assert!(!stderr(o).contains("recording"), "{}", stderr(o));
    };
    exits_2(&plan(&cut, &out, &[]), &["cut.jpg", "cut short"]);
    exits_2(
        &plan(&text, &out, &[]),
        &["notes.png", "not a JPEG, PNG or WebP image", "shopping"],
    );
    exits_2(&plan(&empty, &out, &[]), &["empty.png", "is empty"]);
    // The same for a goal image.
    exits_2(
        &plan(&png, &out, &["--goal", path_str(&cut)]),
        &["cut.jpg", "cut short"],
    );
    // Depth stays a 16-bit greyscale PNG in millimetres.
    for (depth, found) in [(&png, "a colour PNG"), (&jpeg, "a JPEG image")] {
        exits_2(
            &plan(&png, &out, &["--depth", path_str(depth)]),
            &[
                path_str(depth),
                found,
                "16-bit greyscale PNG in millimetres",
            ],
        );
    }
    assert!(!out.join("plan.json").exists(), "no plan from a failed run");
}

#[test]
fn images_out_of_bounds_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    // One pixel once panicked inside imageproc's labelling.
    let dot = dir.path().join("dot.png");
    write_as(
        DynamicImage::ImageRgb8(image::RgbImage::from_pixel(1, 1, Rgb([200, 30, 30]))),
        ImageFormat::Png,
        &dot,
    );
    // Every refusal stays small: under 200 MB at its peak.
    let small = |(o, peak): (Output, u64)| {
        assert!(peak < 200 * 1024, "{peak} KiB: {}", stderr(&o));
        eprintln!("refused at a peak of {} MiB", peak / 1024);
        o
    };
    let o = small(plan_peak(&dot, &out, &[]));
    assert_clear_failure(&o, &["dot.png", "1 x 1 pixels", "too small", "at least 64"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    // 41 megapixels of one colour in a few kilobytes: refused from the header, before any
    // pixel is decoded (it took 42 s and 7.9 GB at 13000 x 13000).
    let huge = dir.path().join("huge.png");
    write_as(
        DynamicImage::ImageLuma8(image::GrayImage::new(6400, 6400)),
        ImageFormat::Png,
        &huge,
    );
    let o = small(plan_peak(&huge, &out, &[]));
    assert_clear_failure(&o, &["huge.png", "6400 x 6400 pixels", "40 megapixels"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        !out.join("plan.json").exists(),
        "no plan from a refused image"
    );

    // A depth image of 65.535 m everywhere puts every object metres away: a plan the arm
    // refuses is no success, and it is kept under a name that says so.
    let png = scene(dir.path());
    let far = dir.path().join("far.png");
    let (w, h) = image::image_dimensions(&png).unwrap();
    write_as(
        DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(
            w,
            h,
            image::Luma([65535u16]),
        )),
        ImageFormat::Png,
        &far,
    );
    // A plan.json of an earlier, good run in the same folder goes.
    let o = plan(&png, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("plan.json").exists());
    let o = small(plan_peak(&png, &out, &["--depth", path_str(&far)]));
    assert_clear_failure(
        &o,
        &[
            "the arm would refuse this plan",
            "step 0",
            "plan.refused.json",
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(out.join("plan.refused.json").exists() && !out.join("plan.json").exists());
}
