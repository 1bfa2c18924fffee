//! The local work after the generator answers: from the 4 candidates of `dataflow.yaml`'s
//! batch to the plan (select, pose, layout, project, plan), through the in-process executor,
//! against the same work by the segmenter's reference algorithms (imageproc's labelling and
//! a labelling per level of the split's sweep: the code before the fast ones) in the same
//! run.
//!
//! The pipeline runs once; then every node but those five is replaced by its recorded
//! outputs, and each timed run must give that run's digest. Criterion reports both; the
//! table printed at the end (and written to `target/selection-bench.md`) has the means of
//! interleaved runs and their ratio.

use criterion::Criterion;
use dallebot::dataflow::{Dataflow, Override};
use dallebot::executor::{self, Message, RunOptions};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

const LOCAL: [&str; 5] = ["select", "pose", "layout", "project", "plan"];
const ROUNDS: usize = 10;

fn pipeline(set: &[&str]) -> Dataflow {
    let overrides: Vec<Override> = set.iter().map(|s| Override::parse(s).unwrap()).collect();
    Dataflow::from_text(
        "dataflow.yaml",
        dallebot::PIPELINE,
        &dallebot::registry(),
        &overrides,
    )
    .unwrap()
}

/// Every node but the local work's, as recorded in one run of `df`, and that run's digest.
fn recorded(df: &Dataflow) -> (BTreeMap<usize, Vec<Vec<Message>>>, String) {
    let full = executor::run(
        df,
        RunOptions {
            collect: true,
            ..RunOptions::default()
        },
        None,
    )
    .unwrap();
    let mut streams = full.streams.iter();
    let mut replaced = BTreeMap::new();
    for (i, node) in df.nodes.iter().enumerate() {
        let outputs: Vec<Vec<Message>> = (0..node.spec.outputs.len())
            .map(|_| streams.next().unwrap().messages.clone())
            .collect();
        if !LOCAL.contains(&node.id.as_str()) {
            replaced.insert(i, outputs);
        }
    }
    (replaced, full.digest)
}

/// One run of the local work; it must give the whole run's digest.
fn local_work(df: &Dataflow, replaced: &BTreeMap<usize, Vec<Vec<Message>>>, digest: &str) {
    let report = executor::run(
        df,
        RunOptions {
            replaced: replaced.clone(),
            ..RunOptions::default()
        },
        None,
    )
    .unwrap();
    assert_eq!(report.digest, digest, "the local work gave another result");
}

fn main() {
    let out = std::env::temp_dir().join(format!("dallebot-selection-bench-{}", std::process::id()));
    let out_set = format!("report.out={}", out.display());
    let today = pipeline(&[&out_set]);
    let baseline = pipeline(&[&out_set, "select.segmenter=classical-reference"]);
    let (replaced, digest) = recorded(&today);
    let _ = std::fs::remove_dir_all(&out);

    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(8))
        .configure_from_args();
    let mut group = c.benchmark_group("candidates to plan (4 candidates)");
    group.bench_function("reference algorithms (baseline)", |b| {
        b.iter(|| local_work(&baseline, &replaced, &digest))
    });
    group.bench_function("dallebot", |b| {
        b.iter(|| local_work(&today, &replaced, &digest))
    });
    group.finish();

    // Interleaved, so that the machine's load falls on both alike.
    let (mut slow, mut fast) = (Duration::ZERO, Duration::ZERO);
    for _ in 0..ROUNDS {
        for (df, total) in [(&baseline, &mut slow), (&today, &mut fast)] {
            let start = Instant::now();
            local_work(df, &replaced, &digest);
            *total += start.elapsed();
        }
    }
    let ms = |d: Duration| d.as_secs_f64() * 1e3 / ROUNDS as f64;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let table = format!(
        "| local work, 4 candidates to the plan ({cores} cores) | mean of {ROUNDS} |\n|---|---|\n\
         | reference algorithms (baseline) | {:.0} ms |\n| dallebot | {:.0} ms |\n\
         | speed-up | {:.2}x |\n",
        ms(slow),
        ms(fast),
        slow.as_secs_f64() / fast.as_secs_f64()
    );
    println!("\n{table}");
    let _ = std::fs::write("target/selection-bench.md", &table);
    c.final_summary();
}
