//! Pose estimation per object on 700 x 700 px images [III-E]: a knife (symmetric, so the
//! photometric choice between half turns runs) and a mug, each against its restyled and
//! rescaled twin at another pose. The baseline, measured in the same run, is the moments
//! estimate that ICP starts from (centroid and principal axes of both masks); the ratio
//! says what the multi-start trimmed ICP and the photometric check cost on top of it.

use criterion::Criterion;
use dallebot_operators::eval::draw_alone;
use dallebot_operators::pose;
use dallebot_scene::{Class, Instance, Style};
use dallebot_types::Pose2;
use rand::SeedableRng;
use std::hint::black_box;
use std::time::{Duration, Instant};

fn pair(
    class: Class,
) -> (
    image::RgbImage,
    dallebot_types::Mask,
    image::RgbImage,
    dallebot_types::Mask,
) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let real = Instance::random(class, Style::Real, &mut rng);
    let twin = real.twin(Style::Generated, 1.06, &mut rng);
    let (ia, ma) = draw_alone(
        &real,
        Pose2 {
            x: -0.03,
            y: 0.02,
            theta: 0.4,
        },
    );
    let (ib, mb) = draw_alone(
        &twin,
        Pose2 {
            x: 0.05,
            y: -0.04,
            theta: 2.3,
        },
    );
    (ia, ma, ib, mb)
}

/// Mean time per call of `f` over `n` calls.
fn mean(n: u32, mut f: impl FnMut()) -> Duration {
    let start = Instant::now();
    for _ in 0..n {
        f();
    }
    start.elapsed() / n
}

fn main() {
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(20)
        .measurement_time(Duration::from_secs(4));
    let params = pose::Params::default();
    let mut table = Vec::new();
    for class in [Class::Knife, Class::Mug] {
        let (ia, ma, ib, mb) = pair(class);
        let mut g = c.benchmark_group(format!("pose/{class}"));
        g.bench_function("estimate", |b| {
            b.iter(|| pose::estimate(&ia, &ma, &ib, &mb, black_box(&params)))
        });
        g.bench_function("moments baseline", |b| {
            b.iter(|| {
                (
                    black_box(&ma).centroid(),
                    ma.principal_axes(),
                    mb.centroid(),
                    mb.principal_axes(),
                )
            })
        });
        g.finish();
        // The table's figures, measured back to back so that both see the same load.
        let est = mean(20, || {
            black_box(pose::estimate(&ia, &ma, &ib, &mb, &params));
        });
        let base = mean(200, || {
            black_box((
                ma.centroid(),
                ma.principal_axes(),
                mb.centroid(),
                mb.principal_axes(),
            ));
        });
        table.push(format!(
            "| {class} | {} px | {:.2} ms | {:.3} ms | {:.0}x |",
            ma.area(),
            est.as_secs_f64() * 1e3,
            base.as_secs_f64() * 1e3,
            est.as_secs_f64() / base.as_secs_f64()
        ));
    }
    c.final_summary();
    println!("\n| object | mask | estimate | moments baseline | ratio |\n|---|---|---|---|---|");
    for row in table {
        println!("{row}");
    }
}
