//! The rearrangement pipeline end to end: the root dataflow.yaml on the embedded default,
//! recorded and replayed; `dallebot plan` on the synthesiser's files and on a user's own
//! pair of images; and the errors a user gets for bad input.

mod common;
use common::*;
use image::{Rgb, RgbImage};
use std::path::Path;

fn plan_json(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("plan.json")).expect("plan.json written");
    serde_json::from_str(&text).expect("plan.json is JSON")
}

/// The objects of a plan without the fields that name where the images came from.
fn objects(plan: &serde_json::Value) -> Vec<serde_json::Value> {
    plan["objects"].as_array().unwrap().clone()
}

#[test]
fn the_pipeline_runs_is_recorded_and_replays_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let rec = dir.path().join("run.mcap");
    let o = dallebot(&[
        "run",
        "dataflow.yaml",
        "--record",
        path_str(&rec),
        "--set",
        &format!("report.out={}", path_str(&out)),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["plan.json", "report.html", "goal.png", "summary.txt"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let plan = plan_json(&out);
    let objects = objects(&plan);
    assert!(objects.len() >= 3, "{plan}");
    let steps = plan["steps"].as_array().unwrap();
    let movable = objects.iter().filter(|o| o["movable"] == true).count();
    assert!(
        steps.len() >= movable,
        "every movable object has a step: {plan}"
    );
    for o in &objects {
        for key in [
            "id",
            "label",
            "initial_px",
            "goal_px",
            "rotation",
            "similarity",
        ] {
            assert!(!o[key].is_null(), "{key} missing in {o}");
        }
        for key in ["initial_world", "goal_world"] {
            for c in ["x", "y", "yaw"] {
                assert!(o[key][c].is_f64(), "{key}.{c} in {o}");
            }
        }
    }
    for s in steps {
        for p in ["pick", "place"] {
            for c in ["x", "y", "z", "yaw"] {
                assert!(s[p][c].is_f64(), "{p}.{c} in {s}");
            }
        }
    }
    // The synthetic camera is measured, not assumed.
    assert_eq!(plan["assumed_camera"], false);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    for part in [
        "Initial scene",
        "Prompt and inpainting mask",
        "Candidates",
        "Chosen goal",
        "Execution on the arm",
        "the arrangement the arm left",
    ] {
        assert!(html.contains(part), "report lacks {part}");
    }
    // The trajectory plots: position, then velocity, acceleration and jerk against the limits.
    assert!(html.contains("<svg") && html.contains("jerk / Panda limit"));
    assert!(!html.contains("src=\"http"), "the report is self-contained");
    // The plan ran to its end on the simulated arm.
    let summary = std::fs::read_to_string(out.join("summary.txt")).unwrap();
    let done = format!("arm (sim): {n}/{n} steps done", n = steps.len());
    assert!(summary.contains(&done), "{summary}");

    let o = dallebot(&["replay", path_str(&rec), "--check"]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("check passed"), "{}", stdout(&o));
    // The arm's outputs are recorded like a source's: replaced by its recording, the rest
    // of the graph replays the same.
    let o = dallebot(&["replay", path_str(&rec), "--check", "--replace", "arm"]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("check passed"), "{}", stdout(&o));
}

#[test]
fn plan_on_the_synthesisers_files_equals_the_run_on_its_scene() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    let run = dir.path().join("run");
    let planned = dir.path().join("planned");
    let o = dallebot(&[
        "scene",
        "--seed",
        "5",
        "--kind",
        "dining",
        "--out",
        path_str(&scene),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = dallebot(&[
        "run",
        "dataflow.yaml",
        "--set",
        "camera.seed=5",
        "--set",
        &format!("report.out={}", path_str(&run)),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // The run's chosen goal, given back as the user's goal image: the same plan.
    let o = dallebot(&[
        "plan",
        "--perception",
        "classical",
        "--initial",
        path_str(&scene.join("rgb.png")),
        "--depth",
        path_str(&scene.join("depth.png")),
        "--intrinsics",
        path_str(&scene.join("camera.json")),
        "--goal",
        path_str(&run.join("goal.png")),
        "--out",
        path_str(&planned),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("pick-and-place steps"),
        "{}",
        stdout(&o)
    );
    let (a, b) = (plan_json(&run), plan_json(&planned));
    assert_eq!(objects(&a), objects(&b));
    assert_eq!(a["steps"], b["steps"]);
    assert_eq!(b["assumed_camera"], false);
}

/// A user's own pair, not from the synthesiser: a 640 x 480 photo-like table (a gradient and
/// grain) with three flat-coloured objects, and a goal image where they stand in a row.
fn user_pair(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let table = |u: u32, v: u32| {
        let grain = ((u as f32 * 0.37).sin() * 6.0 + (v as f32 * 0.05).sin() * 4.0) as i32;
        let shade = 180 - (v as i32) / 12 + grain;
        Rgb([shade as u8, (shade - 30) as u8, (shade - 70) as u8])
    };
    // (colour, half width, half height) and centres in the two images.
    let things = [
        (Rgb([30, 60, 200]), 40, 25),
        (Rgb([200, 40, 40]), 30, 30),
        (Rgb([40, 160, 60]), 60, 18),
    ];
    let initial_at = [(150, 120), (470, 140), (300, 360)];
    let goal_at = [(180, 240), (320, 240), (480, 240)];
    let draw = |at: &[(i32, i32)]| {
        RgbImage::from_fn(640, 480, |u, v| {
            for (k, &(c, hw, hh)) in things.iter().enumerate() {
                let (cx, cy) = at[k];
                if (u as i32 - cx).abs() <= hw && (v as i32 - cy).abs() <= hh {
                    return c;
                }
            }
            table(u, v)
        })
    };
    let (i, g) = (dir.join("mine.png"), dir.join("mine-goal.png"));
    draw(&initial_at).save(&i).unwrap();
    draw(&goal_at).save(&g).unwrap();
    (i, g)
}

#[test]
fn plan_on_a_users_own_pair_uses_the_default_camera() {
    let dir = tempfile::tempdir().unwrap();
    let (initial, goal) = user_pair(dir.path());
    let out = dir.path().join("out");
    // Flat-coloured boxes look most like baskets to the classical describer, and baskets
    // stay by default: say that nothing stays.
    let o = dallebot(&[
        "plan",
        "--perception",
        "classical",
        "--initial",
        path_str(&initial),
        "--goal",
        path_str(&goal),
        "--out",
        path_str(&out),
        "--set",
        "describe.stationary=",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let plan = plan_json(&out);
    assert_eq!(plan["assumed_camera"], true, "no intrinsics given: assumed");
    assert!(
        objects(&plan).iter().all(|o| o["movable"] == true),
        "{plan}"
    );
    let objects = objects(&plan);
    assert_eq!(objects.len(), 3, "{plan}");
    // Each object's goal centroid is where its twin stands in the goal image.
    let mut goals: Vec<(f64, f64)> = objects
        .iter()
        .map(|o| {
            (
                o["goal_px"]["x"].as_f64().unwrap(),
                o["goal_px"]["y"].as_f64().unwrap(),
            )
        })
        .collect();
    goals.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (got, want) in goals
        .iter()
        .zip([(180.0, 240.0), (320.0, 240.0), (480.0, 240.0)])
    {
        assert!(
            (got.0 - want.0).abs() < 4.0 && (got.1 - want.1).abs() < 4.0,
            "goal {got:?}, want {want:?}: {plan}"
        );
    }
}

#[test]
fn plan_says_what_is_wrong_with_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let (initial, goal) = user_pair(dir.path());
    let out = dir.path().join("out");
    let plan = |initial: &Path, goal: &Path| {
        dallebot(&[
            "plan",
            "--perception",
            "classical",
            "--initial",
            path_str(initial),
            "--goal",
            path_str(goal),
            "--out",
            path_str(&out),
        ])
    };

    let not_png = dir.path().join("notes.png");
    std::fs::write(&not_png, "not an image").unwrap();
    assert_clear_failure(
        &plan(&not_png, &goal),
        &["notes.png", "not a JPEG, PNG or WebP image"],
    );
    assert_clear_failure(
        &plan(&dir.path().join("missing.png"), &goal),
        &["cannot read", "missing.png"],
    );

    let small = dir.path().join("small.png");
    RgbImage::new(320, 240).save(&small).unwrap();
    assert_clear_failure(
        &plan(&initial, &small),
        &["small.png", "320 x 240", "640 x 480"],
    );

    let bare = dir.path().join("bare.png");
    RgbImage::from_pixel(640, 480, Rgb([170, 140, 100]))
        .save(&bare)
        .unwrap();
    assert_clear_failure(&plan(&bare, &goal), &["no objects found"]);

    // A goal with other objects than the initial scene (one of the three is missing).
    let other = dir.path().join("other.png");
    let mut img = image::open(&goal).unwrap().to_rgb8();
    for v in 210..270 {
        for u in 130..230 {
            img.put_pixel(u, v, *img.get_pixel(u - 130, v));
        }
    }
    img.save(&other).unwrap();
    assert_clear_failure(
        &plan(&initial, &other),
        &[
            "none of the given goal images passed selection",
            "other.png",
        ],
    );
    assert!(!out.join("plan.json").exists(), "no plan from a failed run");
}

#[test]
fn the_pipeline_has_one_digest_in_process_and_as_processes() {
    let dir = tempfile::tempdir().unwrap();
    let mut digests = Vec::new();
    for executor in ["in-process", "processes"] {
        let rec = dir.path().join(format!("{executor}.mcap"));
        let o = dallebot(&[
            "run",
            "dataflow.yaml",
            "--executor",
            executor,
            "--record",
            path_str(&rec),
            "--set",
            &format!("report.out={}", path_str(&dir.path().join("out"))),
        ]);
        assert!(o.status.success(), "{executor}: {}", stderr(&o));
        let o = dallebot(&["inspect", path_str(&rec), "--json"]);
        let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        digests.push(j["digest"].as_str().unwrap().to_owned());
    }
    assert_eq!(digests[0], digests[1]);
}
