//! The command line end to end: run, record, inspect, replay --check, truncated recordings.

mod common;
use common::*;

fn inspect_json(rec: &std::path::Path) -> serde_json::Value {
    let o = dallebot(&["inspect", path_str(rec), "--json"]);
    // 3 and 4 say truncated and damaged; the JSON is printed either way.
    assert!(matches!(o.status.code(), Some(0 | 3 | 4)), "{}", stderr(&o));
    serde_json::from_str(&stdout(&o)).expect("inspect --json prints JSON")
}

#[test]
fn two_recorded_runs_have_the_same_digest_and_replay_checks() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    for rec in [&a, &b] {
        let o = dallebot(&[
            "run",
            path_str(&example()),
            "--fast",
            "--record",
            path_str(rec),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(
            stderr(&o).contains("messages on 8 streams"),
            "{}",
            stderr(&o)
        );
    }
    let (ja, jb) = (inspect_json(&a), inspect_json(&b));
    assert_eq!(ja["digest"], jb["digest"]);
    assert_eq!(ja["truncated"], false);
    let streams = ja["streams"].as_array().unwrap();
    let tick = streams.iter().find(|s| s["name"] == "tick/n").unwrap();
    assert_eq!(tick["messages"], 20);
    assert!(tick["digest"].as_str().unwrap().len() == 64);

    let o = dallebot(&["replay", path_str(&a), "--check"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stdout(&o).contains("check passed"));

    let o = dallebot(&["replay", path_str(&a), "--check", "--replace", "tick,gain"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));

    let o = dallebot(&["replay", path_str(&a), "--check", "--set", "scale.offset=2"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(
        out.contains(
            "first divergence: stream `scale/scaled`, seq 0, t=0s: recorded 1.0, replayed 2.0"
        ),
        "{out}"
    );
}

#[test]
fn seed_and_set_change_the_recorded_run() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.mcap");
    let o = dallebot(&[
        "run",
        path_str(&example()),
        "--fast",
        "--record",
        path_str(&a),
        "--seed",
        "11",
        "--set",
        "converged.tolerance=1e-3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j = inspect_json(&a);
    assert_eq!(j["seed"], 11);
    assert_eq!(j["overrides"][0], "converged.tolerance=1e-3");
    // The recording remembers its overrides, so a plain replay reproduces it.
    let o = dallebot(&["replay", path_str(&a), "--check"]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
}

#[test]
fn a_truncated_recording_is_read_up_to_its_last_complete_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    let registry = dallebot::registry();
    // Enough ticks and small chunks for the file to have many of them.
    let text = std::fs::read_to_string(example())
        .unwrap()
        .replace("count: 20", "count: 400");
    let df = dallebot::dataflow::Dataflow::from_text("long.yaml", &text, &registry, &[]).unwrap();
    let report = dallebot::run_recorded(
        &df,
        &full,
        Default::default(),
        dallebot::record::RecordOptions {
            chunk_size: 2048,
            ..Default::default()
        },
    )
    .unwrap();
    let bytes = std::fs::read(&full).unwrap();
    let cut = dir.path().join("cut.mcap");
    // Halfway through the messages: the run's timing follows them.
    let timing = bytes
        .windows(15)
        .position(|w| w == b"dallebot.timing")
        .expect("the run's timing");
    std::fs::write(&cut, &bytes[..timing / 2]).unwrap();

    let j = inspect_json(&cut);
    assert_eq!(j["truncated"], true);
    let recovered = j["messages"].as_u64().unwrap();
    assert!(
        recovered > 0 && recovered < report.messages(),
        "{recovered}"
    );

    assert_eq!(j["verdict"], "truncated");
    let o = dallebot(&["inspect", path_str(&cut)]);
    assert_eq!(o.status.code(), Some(3), "truncated");
    assert!(
        stdout(&o).contains(&format!("TRUNCATED  {recovered} messages recovered")),
        "{}",
        stdout(&o)
    );

    let o = dallebot(&["replay", path_str(&cut), "--check"]);
    assert_clear_failure(&o, &["truncated", "complete recording"]);
    assert_eq!(o.status.code(), Some(3), "truncated, not divergent");
}

#[test]
fn graph_prints_mermaid_and_dot() {
    let o = dallebot(&["graph", path_str(&example())]);
    assert!(o.status.success());
    let m = stdout(&o);
    assert!(m.starts_with("flowchart LR"), "{m}");
    assert!(m.contains("-.->"), "feedback edge is dashed: {m}");
    let o = dallebot(&["graph", path_str(&example()), "--format", "dot"]);
    let d = stdout(&o);
    assert!(d.starts_with("digraph \"basics\""), "{d}");
    assert!(d.contains("style=dashed"), "{d}");
}

#[test]
fn the_root_dataflow_validates() {
    let o = dallebot(&["validate", "dataflow.yaml"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn models_verifies_every_file_and_names_the_one_that_changed() {
    let o = dallebot(&["models"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("nanodet-m-coco"), "{}", stdout(&o));

    // A copy of the folder with the class names cut short.
    let dir = tempfile::tempdir().unwrap();
    let models = root().join("models");
    std::fs::copy(models.join("models.json"), dir.path().join("models.json")).unwrap();
    std::fs::create_dir_all(dir.path().join("embedder")).unwrap();
    let names = std::fs::read(models.join("embedder/imagenet_classes.txt")).unwrap();
    std::fs::write(
        dir.path().join("embedder/imagenet_classes.txt"),
        &names[..names.len() / 2],
    )
    .unwrap();
    let o = dallebot(&["models", "--models", path_str(dir.path())]);
    assert_eq!(o.status.code(), Some(2));
    assert_clear_failure(
        &o,
        &[
            "imagenet_classes.txt",
            "0b0f9fee7c952f257418d62aa701f023a9da13b443a14f5c4291e5724d92967c",
            "nanodet_m_416_coco.onnx` is missing",
        ],
    );
}

#[test]
fn eval_photos_scores_every_photograph_against_its_ground_truth() {
    let pictures = tempfile::tempdir().unwrap();
    let o = dallebot(&[
        "eval",
        "photos",
        "--json",
        "--pictures",
        path_str(pictures.path()),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // A picture of each photo's verdict, the photo's size.
    let coffee = image::open(pictures.path().join("coffee.png")).unwrap();
    assert_eq!((coffee.width(), coffee.height()), (600, 400));
    assert_eq!(std::fs::read_dir(pictures.path()).unwrap().count(), 8);
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(r["objects"], 46);
    assert_eq!(r["photos"].as_array().unwrap().len(), 8);
    let found = r["found"].as_u64().unwrap();
    assert!(found > 0 && found <= 46, "{r}");

    let o = dallebot(&["eval", "photos", "--truth", "no/such/truth.json"]);
    assert_clear_failure(&o, &["no/such/truth.json"]);
}

/// `dallebot` with extra environment variables.
fn dallebot_with(env: &[(&str, &std::path::Path)], args: &[&str]) -> std::process::Output {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_dallebot"));
    c.args(args).current_dir(root());
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run dallebot")
}

/// A copy of the shipped models folder whose manifest and files `change` may alter.
fn models_copy(change: impl FnOnce(&std::path::Path)) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let from = root().join("models");
    for rel in [
        "models.json",
        "detector/nanodet_m_416_coco.onnx",
        "embedder/mobilenet_v2_imagenet.onnx",
        "embedder/imagenet_classes.txt",
    ] {
        let to = dir.path().join(rel);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(from.join(rel), to).unwrap();
    }
    change(dir.path());
    dir
}

#[test]
fn learned_perception_without_its_runtime_or_with_a_broken_model_says_what_to_do() {
    let missing = std::path::Path::new("/nonexistent/libonnxruntime.so");
    let coffee = path_str(&root().join("tests/data/coffee.png")).to_owned();
    let out = tempfile::tempdir().unwrap();
    let plan = |perception: &str, env: &[(&str, &std::path::Path)]| {
        let args = [
            "plan",
            "--perception",
            perception,
            "--initial",
            &coffee,
            "--out",
        ];
        let mut args = args.to_vec();
        args.push(path_str(out.path()));
        dallebot_with(env, &args)
    };
    let o = plan("learned", &[("ORT_DYLIB_PATH", missing)]);
    assert_eq!(o.status.code(), Some(2));
    assert_clear_failure(&o, &["ONNX Runtime is not installed", "tools/setup"]);
    // `auto` says that it falls back, and why.
    let o = plan("auto", &[("ORT_DYLIB_PATH", missing)]);
    assert!(
        stderr(&o).contains("perception: classical, since the learned one cannot load"),
        "{}",
        stderr(&o)
    );

    let eval = |dir: &std::path::Path| {
        dallebot_with(
            &[("DALLEBOT_MODELS", dir)],
            &["eval", "photos", "--segment", "fused", "--describe", "onnx"],
        )
    };
    let detector = "detector/nanodet_m_416_coco.onnx";
    let truncated = models_copy(|d| {
        let bytes = std::fs::read(d.join(detector)).unwrap();
        std::fs::write(d.join(detector), &bytes[..bytes.len() / 3]).unwrap();
    });
    let o = eval(truncated.path());
    assert_eq!(o.status.code(), Some(2));
    assert_clear_failure(
        &o,
        &[
            "nanodet_m_416_coco.onnx",
            "562078b02b2bc0a0",
            "truncated or altered",
        ],
    );
    let gone = models_copy(|d| std::fs::remove_file(d.join(detector)).unwrap());
    let o = eval(gone.path());
    assert_eq!(o.status.code(), Some(2));
    assert_clear_failure(&o, &["nanodet_m_416_coco.onnx` is missing"]);
    // A manifest that promises another output than the network has.
    let contract = models_copy(|d| {
        let m = std::fs::read_to_string(d.join("models.json")).unwrap();
        std::fs::write(d.join("models.json"), m.replace("Identity_5:0", "boxes")).unwrap();
    });
    if std::env::var_os("DALLEBOT_REQUIRE_ONNX").is_some() {
        let o = eval(contract.path());
        assert_eq!(o.status.code(), Some(2));
        assert_clear_failure(&o, &["nanodet-m-coco", "contract", "no output `boxes`"]);
    }
}
