//! Perception per 640 x 480 photograph (`tests/photos/opencv_stuff.jpg`, five objects on a
//! desk): the learned backends (NanoDet-m proposals fused with the table model, a mask per
//! proposal, then MobileNetV2's noun and embedding per object) against the classical
//! segmenter and describer, measured in the same run. The ratio says what the learned
//! perception costs on top of the classical one; the target is under 150 ms a photo.

use criterion::Criterion;
use dallebot_operators::describe::{Classical as ClassicalDescriber, Describer};
use dallebot_operators::nodes::{describer_for, segmenter_for};
use dallebot_operators::segmenter::{Classical, Segmenter};
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Segments and describes every object: what the `segment` and `describe` nodes do.
fn perceive(s: &dyn Segmenter, d: &dyn Describer, img: &image::RgbImage) -> usize {
    let seg = s.segment(img).expect("segmentation");
    for o in &seg.objects {
        black_box(
            d.describe_hinted(img, &o.mask, o.hint.as_ref())
                .expect("description"),
        );
    }
    seg.objects.len()
}

fn mean(n: u32, mut f: impl FnMut()) -> Duration {
    let start = Instant::now();
    for _ in 0..n {
        f();
    }
    start.elapsed() / n
}

fn main() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/photos/opencv_stuff.jpg");
    let img = dallebot_operators::image_file::read_colour(&path).expect("the photo");
    assert_eq!(img.dimensions(), (640, 480));
    let classical: (Box<dyn Segmenter>, Box<dyn Describer>) = (
        Box::new(Classical(Default::default())),
        Box::new(ClassicalDescriber),
    );
    let learned = match (segmenter_for("fused", ""), describer_for("onnx", "")) {
        (Ok(s), Ok(d)) => (s, d),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("no learned perception to measure: {e}");
            return;
        }
    };
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    let mut g = c.benchmark_group("perception/640x480");
    g.bench_function("learned (fused + onnx)", |b| {
        b.iter(|| perceive(learned.0.as_ref(), learned.1.as_ref(), black_box(&img)))
    });
    g.bench_function("classical baseline", |b| {
        b.iter(|| perceive(classical.0.as_ref(), classical.1.as_ref(), black_box(&img)))
    });
    g.finish();
    c.final_summary();
    let objects = perceive(learned.0.as_ref(), learned.1.as_ref(), &img);
    let l = mean(5, || {
        perceive(learned.0.as_ref(), learned.1.as_ref(), &img);
    });
    let k = mean(5, || {
        perceive(classical.0.as_ref(), classical.1.as_ref(), &img);
    });
    println!(
        "\n| perception | per photo | objects |\n|---|---|---|\n| learned | {:.1} ms | {objects} |\n| classical | {:.1} ms | {} |\nratio learned / classical: {:.2}x",
        l.as_secs_f64() * 1e3,
        k.as_secs_f64() * 1e3,
        perceive(classical.0.as_ref(), classical.1.as_ref(), &img),
        l.as_secs_f64() / k.as_secs_f64()
    );
}
