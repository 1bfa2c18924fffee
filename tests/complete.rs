//! Completing a partial arrangement (paper IV-C) end to end: `dallebot scene --completion`
//! writes a diner's task, `dallebot complete` places the missing object and measures it
//! against the acceptable poses, `dallebot eval paper` makes Table II and makes it again
//! bit for bit.

mod common;
use common::*;
use std::path::Path;

/// The task of diner `seed` with `noun` missing, written to `dir`.
fn task(noun: &str, seed: u64, dir: &Path) {
    let o = dallebot(&[
        "scene",
        "--completion",
        noun,
        "--seed",
        &seed.to_string(),
        "--out",
        path_str(dir),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

fn complete(dir: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let f = |n: &str| dir.join(n).to_str().unwrap().to_owned();
    let mut args = vec![
        "complete".to_owned(),
        "--initial".into(),
        f("rgb.png"),
        "--depth".into(),
        f("depth.png"),
        "--intrinsics".into(),
        f("camera.json"),
        "--perception".into(),
        "classical".into(),
        "--out".into(),
        path_str(out).into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    dallebot(&args)
}

#[test]
fn complete_places_the_missing_fork_and_measures_it_against_the_closest_acceptable_pose() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("task");
    task("fork", 1, &dir);
    let acceptable = dir.join("acceptable.json");
    let out = tmp.path().join("geometric");
    let o = complete(
        &dir,
        &out,
        &[
            "--acceptable",
            path_str(&acceptable),
            "--method",
            "geometric",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let line = stdout(&o);
    assert!(line.starts_with("geometric: fork to ("), "{line}");
    assert!(
        line.contains("cm /") && line.contains("from acceptable pose"),
        "{line}"
    );
    let c: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("completion.json")).unwrap()).unwrap();
    assert_eq!(c["object"], "fork");
    assert_eq!(c["moved"], true);
    let e = &c["error"];
    let position = e["position"].as_f64().unwrap();
    assert!(position > 0.0 && position < 0.6, "{c}");
    let degrees = e["orientation"].as_f64().unwrap().to_degrees();
    assert!((0.0..=180.0).contains(&degrees), "{c}");
    // Only the fork moves: kept objects stay in the plan.
    let plan: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("plan.json")).unwrap()).unwrap();
    let steps = plan["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 1, "{plan}");
    let k = steps[0]["object"].as_u64().unwrap() as usize;
    assert_eq!(plan["objects"][k]["label"], "fork");
}

#[test]
fn complete_says_what_is_wrong_with_its_input() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("task");
    task("spoon", 2, &dir);
    let out = tmp.path().join("out");
    // Nothing said to keep.
    let o = complete(&dir, &out, &[]);
    assert_clear_failure(&o, &["--keep: name the objects that stay"]);
    // A missing object that is not on the table.
    let o = complete(
        &dir,
        &out,
        &["--keep", "plate,fork,knife", "--missing", "mug"],
    );
    assert_clear_failure(&o, &["no mug on the table", "the objects seen are"]);
    // Nothing left to place.
    let o = complete(&dir, &out, &["--keep", "plate,fork,knife,spoon"]);
    assert_clear_failure(&o, &["nothing is missing"]);
    // An acceptable-poses file that is not there, and one that is broken.
    let o = complete(&dir, &out, &["--acceptable", "no-such.json"]);
    assert_clear_failure(&o, &["no-such.json"]);
    let broken = tmp.path().join("broken.json");
    std::fs::write(&broken, r#"{"object": "spoon", "poses": [{"image": 3}]}"#).unwrap();
    let o = complete(&dir, &out, &["--acceptable", path_str(&broken)]);
    assert_clear_failure(&o, &["broken.json", "line 1", "expected {\"object\""]);
    // An unknown method is refused by the pipeline, naming the choices.
    let o = complete(
        &dir,
        &out,
        &["--keep", "plate,fork,knife", "--method", "best"],
    );
    assert_clear_failure(&o, &["layout", "mode", "geometric"]);
}

#[test]
fn eval_paper_makes_table_ii_and_makes_it_again_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |name: &str| {
        let out = tmp.path().join(name);
        let o = dallebot(&[
            "eval",
            "paper",
            "--users",
            "1",
            "--methods",
            "geometric,dall-e-bot",
            "--initialisations",
            "1",
            "--rated",
            "geometric,dall-e-bot",
            "--out",
            path_str(&out),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        // Table I's arrangements, by scene and method.
        let mut arranged = std::collections::BTreeMap::new();
        for scene in std::fs::read_dir(out.join("study")).unwrap() {
            let scene = scene.unwrap().path();
            for image in std::fs::read_dir(&scene).unwrap() {
                let image = image.unwrap().path();
                let name = image.strip_prefix(out.join("study")).unwrap().to_owned();
                arranged.insert(name, std::fs::read(&image).unwrap());
            }
        }
        let text = stdout(&o).replace(path_str(&out), "OUT");
        let json = std::fs::read(out.join("table.json")).unwrap();
        (text, json, arranged)
    };
    let (text, json, arranged) = run("first");
    // Each scene and method has its image, or a failure saying why (a plan the table has
    // no room for, say).
    let report: serde_json::Value = serde_json::from_slice(&json).unwrap();
    let listed = report["arranged"].as_array().unwrap();
    assert_eq!(listed.len(), 6, "three scenes by two methods");
    for a in listed {
        let name = format!(
            "{}/{}.png",
            a["scene"].as_str().unwrap(),
            a["method"].as_str().unwrap()
        );
        let failed = !a["failure"].is_null();
        assert_eq!(arranged.contains_key(Path::new(&name)), !failed, "{a}");
    }
    assert!(arranged.len() >= 4, "{:?}", arranged.keys());
    assert!(text.contains("Table I needs people's ratings"), "{text}");
    assert!(text.starts_with("Table II"), "{text}");
    for row in ["geometric", "dall-e-bot", "  paper"] {
        assert!(text.lines().any(|l| l.starts_with(row)), "{row}: {text}");
    }
    // The paper's own figures beside this run's.
    assert!(
        text.contains("4.95 / 1.26") && text.contains("15.59 / 40.57"),
        "{text}"
    );
    let report: serde_json::Value = serde_json::from_slice(&json).unwrap();
    let cells = report["table"].as_array().unwrap();
    assert_eq!(cells.len(), 8, "two methods by four objects");
    for c in cells {
        assert_eq!(c["runs"], 1, "{c}");
        assert_eq!(c["failed"], 0, "every run gives a pose: {c}");
        assert!(c["position_cm"].as_f64().unwrap() >= 0.0);
        assert_eq!(
            c["orientation_deg"].is_null(),
            c["object"] == "plate",
            "{c}"
        );
    }
    assert_eq!(report["runs"].as_array().unwrap().len(), 8);
    let (again_text, again_json, again_arranged) = run("second");
    assert_eq!(again_text, text);
    assert!(again_json == json, "table.json differs between two runs");
    assert!(
        again_arranged == arranged,
        "an arrangement's image differs between two runs"
    );
}
