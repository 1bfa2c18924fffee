//! The paper's variants of DALL-E-Bot (Section IV-B) on the embedded default, end to end:
//! `layout.mode=nf` takes the first generated image unfiltered; `layout.mode=ar` places one
//! object per goal image, closed loop on the simulated arm; both replay bit for bit.

mod common;
use common::*;
use dallebot::record::Recording;
use dallebot_operators::messages::{CameraInfo, Layout, Planned, Selected};
use std::path::Path;

/// Runs the pipeline in `mode`, recording, and checks the recording replays.
fn run(mode: &str, dir: &Path) -> Recording {
    let rec = dir.join(format!("{mode}.mcap"));
    let out = dir.join(mode);
    let o = dallebot(&[
        "run",
        "dataflow.yaml",
        "--set",
        &format!("layout.mode={mode}"),
        "--set",
        &format!("report.out={}", path_str(&out)),
        "--record",
        path_str(&rec),
    ]);
    assert!(o.status.success(), "{mode}: {}", stderr(&o));
    let o = dallebot(&["replay", "--check", path_str(&rec)]);
    assert!(o.status.success(), "{mode}: {}", stderr(&o));
    assert!(stdout(&o).contains("check passed"), "{}", stdout(&o));
    Recording::open(&rec).unwrap()
}

fn decoded<P: dallebot::shm::Payload>(rec: &Recording, stream: &str) -> Vec<P> {
    rec.stream(stream)
        .unwrap_or_else(|| panic!("no stream `{stream}`"))
        .messages
        .iter()
        .map(|m| m.decode::<P>().unwrap())
        .collect()
}

#[test]
fn no_filtering_takes_the_first_image() {
    let dir = tempfile::tempdir().unwrap();
    let nf = run("nf", dir.path());
    let full = run("dall-e-bot", dir.path());
    let [nf, full] = [&nf, &full].map(|rec| decoded::<Selected>(rec, "select/selected"));
    assert_eq!((nf.len(), full.len()), (1, 1));
    let (nf, full) = (&nf[0], &full[0]);
    // The same batch of images (everything before selection is the same run) ...
    assert_eq!(nf.candidates.images, full.candidates.images);
    // ... of which the full filter rejects one that no filtering keeps.
    assert!(
        full.verdicts.iter().any(|v| v.rejected.is_some()),
        "{:?}",
        full.verdicts
    );
    assert!(
        nf.verdicts.iter().all(|v| v.rejected.is_none()),
        "nothing filtered"
    );
    assert_eq!(
        (nf.attempt, nf.chosen),
        (0, 0),
        "the first image of the first batch"
    );
}

#[test]
fn the_auto_regressive_variant_places_one_object_per_goal_image_closed_loop() {
    let dir = tempfile::tempdir().unwrap();
    let rec = run("ar", dir.path());
    let plans: Vec<Planned> = decoded(&rec, "plan/plan");
    let views: Vec<CameraInfo> = decoded(&rec, "observe/info");
    let layouts: Vec<Layout> = decoded(&rec, "layout/layout");
    let first = &plans[0].0;
    let movable = first.objects.iter().filter(|o| o.movable).count();
    assert!(movable >= 3, "{movable} movable objects");
    assert_eq!(plans.len(), movable, "one step per movable object");
    assert_eq!(
        views.len(),
        movable,
        "the camera's view, then one per step but the last"
    );
    let mut placed = Vec::new();
    for (k, (Planned(plan), layout)) in plans.iter().zip(&layouts).enumerate() {
        let moved: Vec<usize> = plan.steps.iter().map(|s| s.object).collect();
        assert!(
            !moved.is_empty() && moved.iter().all(|&o| o == moved[0]),
            "step {k}: {moved:?}"
        );
        assert_eq!(layout.remaining.len(), movable - k - 1, "step {k}");
        placed.push(plan.label(moved[0]).to_owned());
        // Each view knows what the arm put down before it.
        assert_eq!(views[k].placed.len(), k, "view {k}");
    }
    placed.sort();
    let mut nouns: Vec<String> = first
        .objects
        .iter()
        .filter(|o| o.movable)
        .map(|o| o.label.clone())
        .collect();
    nouns.sort();
    assert_eq!(placed, nouns, "every movable object placed once");
    // Closed loop: each later view is the simulated table drawn again, so it differs from
    // the one before it.
    let rgb = &rec.stream("observe/rgb").unwrap().messages;
    for w in rgb.windows(2) {
        assert_ne!(w[0].payload, w[1].payload, "a step changed the table");
    }
    let report = std::fs::read_to_string(dir.path().join("ar/report.html")).unwrap();
    assert!(
        report.contains("Auto-regressive steps"),
        "{}",
        &report[..200]
    );
    assert_eq!(
        report.matches("goal image (").count(),
        movable,
        "every step's goal image is in the report"
    );
}

#[test]
fn a_variant_name_is_checked() {
    let o = dallebot(&[
        "run",
        "dataflow.yaml",
        "--set",
        "layout.mode=autoregressive",
    ]);
    assert_clear_failure(&o, &["layout", "unknown mode `autoregressive`", "nf, ar"]);
}

/// A partial arrangement to complete (paper IV-C): the kept objects stay where they are,
/// only the missing one moves, by inpainting or by the Geometric baseline.
#[test]
fn kept_objects_stay_and_only_the_missing_one_moves() {
    let dir = tempfile::tempdir().unwrap();
    for mode in ["dall-e-bot", "geometric"] {
        let out = dir.path().join(mode);
        let o = dallebot(&[
            "run",
            "dataflow.yaml",
            "--set",
            "describe.keep=plate,knife,spoon,mug",
            "--set",
            &format!("layout.mode={mode}"),
            "--set",
            &format!("report.out={}", path_str(&out)),
        ]);
        assert!(o.status.success(), "{mode}: {}", stderr(&o));
        let plan: dallebot_types::Plan =
            serde_json::from_str(&std::fs::read_to_string(out.join("plan.json")).unwrap()).unwrap();
        let moved: Vec<&str> = plan.steps.iter().map(|s| plan.label(s.object)).collect();
        assert_eq!(moved, ["fork"], "{mode}");
        for o in plan.objects.iter().filter(|o| o.label != "fork") {
            assert_eq!(o.initial_px, o.goal_px, "{mode}: the {} stays", o.label);
        }
    }
}
