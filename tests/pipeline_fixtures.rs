//! Recorded-dataflow tests of select and pose over the committed fixture
//! `tests/fixtures/pipeline.mcap`: a run of the root pipeline on a small fruit-and-dining
//! scene. Regenerate with DALLEBOT_UPDATE_FIXTURES=1 when their behaviour changes on purpose.

mod common;
use dallebot::dataflow::{Dataflow, Override};
use dallebot::harness;

fn fixture() -> dallebot::record::Recording {
    // A relative folder (tests run in the package root), so that the recorded overrides
    // and the report node's message are the same on every machine and every regeneration.
    let set: Vec<Override> = [
        "camera.seed=12",
        "imagine.count=3",
        "report.out=target/pipeline-fixture-report",
    ]
    .iter()
    .map(|s| Override::parse(s).unwrap())
    .collect();
    let df = Dataflow::from_text(
        "dataflow.yaml",
        dallebot::PIPELINE,
        &dallebot::registry(),
        &set,
    )
    .unwrap();
    harness::fixture(&common::root().join("tests/fixtures/pipeline.mcap"), &df).unwrap()
}

#[test]
fn select_and_pose_reproduce_their_recorded_outputs() {
    let rec = fixture();
    let registry = dallebot::registry();
    for nodes in [&["select"][..], &["pose"], &["select", "pose"]] {
        harness::check_nodes(&rec, &registry, nodes).unwrap_or_else(|e| panic!("{nodes:?}: {e}"));
    }
}

#[test]
fn a_changed_pose_parameter_fails_the_recorded_test() {
    // The recording keeps its overrides; a replay with pose's trimming changed must differ.
    let rec = fixture();
    let registry = dallebot::registry();
    let df = dallebot::replay::dataflow(&rec, &registry, &[]).unwrap();
    assert!(df.node_index("pose").is_some());
    let options = dallebot::replay::ReplayOptions {
        replace: df
            .nodes
            .iter()
            .filter(|n| n.id != "pose")
            .map(|n| n.id.clone())
            .collect(),
        overrides: vec![Override::parse("pose.trim=0.5").unwrap()],
        for_check: true,
        ..Default::default()
    };
    let (df, report) = dallebot::replay::replay(&rec, &registry, &options).unwrap();
    let d = dallebot::replay::compare(
        &rec,
        &df,
        &report,
        &registry,
        Some(&["pose/transforms".to_owned()]),
    )
    .expect("a different trim gives different transforms");
    assert_eq!(d.stream, "pose/transforms");
}
