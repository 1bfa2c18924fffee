//! `dallebot plan` with a generator service: against local fakes of OpenAI's image edits and
//! AUTOMATIC1111's img2img that re-draw the scene's objects in a new arrangement, a warm
//! cache, the image budget, a refusal, and a replay that never asks the service again.

mod common;
#[path = "../services/tests/common/mod.rs"]
mod fake;

use common::{path_str, stderr};
use dallebot_operators::{eval, nodes, select};
use dallebot_scene::synth::{self, Options};
use image::RgbImage;
use rand::SeedableRng;
use std::path::Path;
use std::process::{Command, Output};
use std::sync::Arc;

const SEED: u64 = 1004;

/// A synthetic scene's photo, and a goal image the offline generator drew for it (one
/// without a deliberate defect that selection passes): what the fakes answer with.
fn scene_and_goal() -> (RgbImage, RgbImage) {
    let scene = synth::random_scene(SEED, &Options::default());
    let view = dallebot_scene::render(&scene);
    let seg = nodes::segmenter_for("classical", "").unwrap();
    let des = nodes::describer_for("classical", "").unwrap();
    let setup = eval::SelectionSetup {
        perception: select::Perception {
            segmenter: seg.as_ref(),
            describer: des.as_ref(),
        },
        weights: Default::default(),
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(SEED);
    let (_, _, candidates, selection) =
        eval::run_selection(&scene, &view, 8, &mut rng, &setup).unwrap();
    let k = (0..candidates.len())
        .find(|&k| {
            candidates[k].injected_failure.is_none() && selection.verdicts[k].rejected.is_none()
        })
        .expect("a good candidate among 8");
    (view.rgb, candidates[k].image.clone())
}

/// The goal on the canvas the service was sent: what a generator that understood the
/// prompt would paint.
fn paint_goal(goal: RgbImage) -> impl Fn(&RgbImage, &dyn Fn(u32, u32) -> bool) -> RgbImage + Sync {
    move |canvas, _| {
        let f = dallebot_services::canvas::fit(goal.dimensions(), canvas.dimensions());
        f.image_to_canvas(&goal)
    }
}

fn plan(
    dir: &Path,
    out: &str,
    env: &[(&str, &str)],
    set: &[String],
    record: Option<&Path>,
) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dallebot"));
    c.args([
        "plan",
        "--initial",
        path_str(&dir.join("rgb.png")),
        "--perception",
        "classical",
    ])
    .args(["--out", path_str(&dir.join(out))]);
    if let Some(r) = record {
        c.args(["--record", path_str(r)]);
    }
    for s in set {
        c.args(["--set", s]);
    }
    c.env_remove("OPENAI_API_KEY")
        .env_remove("OPENAI_BASE_URL")
        .env_remove("SDAPI_AUTH");
    c.envs(env.iter().copied()).output().expect("run dallebot")
}

/// Every file under `dir`, read whole.
fn all_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(all_files(&p));
        } else {
            out.push((p.display().to_string(), std::fs::read(&p).unwrap()));
        }
    }
    out
}

fn contains(hay: &[u8], needle: &str) -> bool {
    hay.windows(needle.len()).any(|w| w == needle.as_bytes())
}

/// A folder holding the scene's `rgb.png`, and an OpenAI fake that paints its goal.
fn openai_scene() -> (tempfile::TempDir, fake::Fake) {
    let dir = tempfile::tempdir().unwrap();
    let (rgb, goal) = scene_and_goal();
    rgb.save(dir.path().join("rgb.png")).unwrap();
    let paint = paint_goal(goal);
    let fake = fake::start(
        move |req, wrong| fake::openai_edits(req, wrong, &paint),
        |_| 1,
    );
    (dir, fake)
}

#[test]
fn openai_plans_caches_keeps_to_its_budget_and_replays_without_the_service() {
    let (dir, fake) = openai_scene();
    let cache = dir.path().join("cache");
    let set = |extra: &[&str]| -> Vec<String> {
        let mut s = vec![
            "imagine.backend=openai".to_owned(),
            format!("imagine.url={}/v1", fake.url),
            format!("imagine.cache={}", cache.display()),
        ];
        s.extend(extra.iter().map(|e| e.to_string()));
        s
    };
    let key = [("OPENAI_API_KEY", fake::KEY)];
    let rec = dir.path().join("run.mcap");
    let o = plan(dir.path(), "a", &key, &set(&[]), None);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(dir.path().join("a/plan.json").exists());
    let asked = fake.seen.lock().unwrap().requests;
    assert!(asked >= 4, "a batch of 4 asked as 4 requests; {asked}");
    assert!(fake.seen.lock().unwrap().rejections.is_empty());

    // The same run again, recorded: everything from the cache.
    let o = plan(dir.path(), "b", &key, &set(&[]), Some(&rec));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        fake.seen.lock().unwrap().requests,
        asked,
        "a warm cache asks nothing"
    );
    // The report names the service and model, what the run cost, and each candidate's
    // time or the cache.
    let first = std::fs::read_to_string(dir.path().join("a/report.html")).unwrap();
    let again = std::fs::read_to_string(dir.path().join("b/report.html")).unwrap();
    let cost = |requested: usize, cached: usize| {
        format!(
            "Generator: openai gpt-image-1.5; this run asked it for {requested} images (of at most 16), took {cached} from the cache, 0 failed."
        )
    };
    assert!(
        first.contains(&cost(asked, 0)),
        "the report of the first run"
    );
    assert!(
        first.contains(": arrived after "),
        "the report of the first run"
    );
    assert!(again.contains(&cost(0, 4)), "the report of the rerun");
    assert!(
        again.contains(": from the cache"),
        "the report of the rerun"
    );
    assert!(
        stderr(&o).contains("from the cache); this run asked for 0 of at most 16"),
        "{}",
        stderr(&o)
    );

    // The budget: 2 images in all, though a batch asks for 4.
    let before = fake.seen.lock().unwrap().images;
    let _ = plan(
        dir.path(),
        "d",
        &key,
        &set(&["imagine.max_images=2", "imagine.cache=none"]),
        None,
    );
    assert!(
        fake.seen.lock().unwrap().images - before <= 2,
        "the budget was exceeded"
    );

    // A refusal: exit 2, the service's words, nothing half-written.
    let refusal = r#"{"error":{"message":"Your request was rejected by the safety system.","type":"image_generation_user_error","param":null,"code":"moderation_blocked"}}"#;
    for _ in 0..4 {
        fake.faults
            .lock()
            .unwrap()
            .push_back(fake::Fault::Status(400, vec![], refusal.into()));
    }
    let o = plan(dir.path(), "e", &key, &set(&["imagine.cache=none"]), None);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("openai refused") && stderr(&o).contains("safety system"),
        "{}",
        stderr(&o)
    );
    assert!(!dir.path().join("e/plan.json").exists());

    // The key is in nothing the runs wrote or said.
    for (path, bytes) in all_files(dir.path()) {
        assert!(!contains(&bytes, fake::KEY), "the key is in {path}");
    }
    assert!(!stderr(&o).contains(fake::KEY));

    // With the fake gone, and no key, the recording replays: the service is not asked.
    drop(fake);
    let o = Command::new(env!("CARGO_BIN_EXE_dallebot"))
        .args(["replay", "--check", path_str(&rec)])
        .env_remove("OPENAI_API_KEY")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}{}", common::stdout(&o), stderr(&o));
    assert!(common::stdout(&o).contains("check passed"));
    assert!(
        stderr(&o).contains("`imagine` answers from the recording"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn sdapi_plans_against_a_server_with_basic_auth() {
    let dir = tempfile::tempdir().unwrap();
    let (rgb, goal) = scene_and_goal();
    rgb.save(dir.path().join("rgb.png")).unwrap();
    let paint = Arc::new(paint_goal(goal));
    let auth = "lab:sdapi-secret-77";
    let fake = fake::start(
        move |req, wrong| fake::sdapi_img2img(req, wrong, auth, &*paint),
        |_| 1,
    );
    let set = vec![
        "imagine.backend=sdapi".to_owned(),
        format!("imagine.url={}", fake.url),
        "imagine.cache=none".to_owned(),
    ];
    let o = plan(dir.path(), "a", &[("SDAPI_AUTH", auth)], &set, None);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(dir.path().join("a/plan.json").exists());
    assert!(fake.seen.lock().unwrap().rejections.is_empty());
    for (path, bytes) in all_files(dir.path()) {
        assert!(
            !contains(&bytes, "sdapi-secret-77"),
            "the password is in {path}"
        );
    }
}

#[test]
fn a_batch_of_four_from_a_slow_service_takes_little_longer_than_one() {
    let (dir, fake) = openai_scene();
    *fake.latency.lock().unwrap() = std::time::Duration::from_secs(2);
    let key = [("OPENAI_API_KEY", fake::KEY)];
    let timed = |name: &str, count: usize| {
        let set = vec![
            "imagine.backend=openai".to_owned(),
            format!("imagine.url={}/v1", fake.url),
            "imagine.cache=none".to_owned(),
            format!("imagine.count={count}"),
        ];
        let t = std::time::Instant::now();
        let o = plan(dir.path(), name, &key, &set, None);
        assert!(o.status.success(), "{}", stderr(&o));
        t.elapsed().as_secs_f64()
    };
    // The best of two each, taken in turns: the other tests share the cores.
    let (mut one, mut four) = (f64::MAX, f64::MAX);
    for round in 0..2 {
        one = one.min(timed(&format!("one{round}"), 1));
        four = four.min(timed(&format!("four{round}"), 4));
    }
    eprintln!(
        "one candidate {one:.2} s, four {four:.2} s ({:.2}x)",
        four / one
    );
    // Four requests in flight together, each candidate analysed as it arrives.
    assert!(
        four <= 1.3 * one,
        "4 candidates took {four:.2} s, one {one:.2} s"
    );
}

#[test]
fn comfyui_plans_with_the_shipped_workflow() {
    let dir = tempfile::tempdir().unwrap();
    let (rgb, goal) = scene_and_goal();
    rgb.save(dir.path().join("rgb.png")).unwrap();
    let paint = paint_goal(goal);
    let state = Arc::new(std::sync::Mutex::new(fake::Comfy::default()));
    let (s, e) = (state.clone(), state.clone());
    let fake = fake::start_with(
        move |req, wrong| fake::comfyui(req, wrong, &s, &paint),
        |_| 0,
        Some(Arc::new(move |req: &fake::Request, stream| {
            fake::comfyui_events(req, stream, &e)
        })),
    );
    let set = vec![
        "imagine.backend=comfyui".to_owned(),
        format!("imagine.url={}", fake.url),
        "imagine.model=sd15-inpainting.safetensors".to_owned(),
        "imagine.cache=none".to_owned(),
    ];
    let o = plan(dir.path(), "a", &[], &set, None);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(dir.path().join("a/plan.json").exists());
    assert!(fake.seen.lock().unwrap().rejections.is_empty());
    assert!(!state.lock().unwrap().prompts.is_empty());
    // Followed over `/ws`: the steps on the terminal, the history asked once a run.
    let last_step = stderr(&o).lines().any(|l| {
        l.rsplit_once(": step ")
            .and_then(|(_, s)| s.split_once(" of "))
            .is_some_and(|(v, m)| v == m)
    });
    assert!(last_step, "{}", stderr(&o));
    assert!(state.lock().unwrap().history_asked_each(|n| n == 1));
}

/// Each reaction of `node` in the recorded run: when it started and ended, in nanoseconds
/// since the epoch.
fn reactions(recording: &Path, node: &str) -> Vec<(u64, u64)> {
    let recording = dallebot::record::Recording::open(recording).unwrap();
    let timing = recording.timing.expect("the run's timing");
    timing
        .spans
        .iter()
        .filter(|s| s.node == node && matches!(s.work, dallebot::profile::Work::React { .. }))
        .map(|s| (s.start_ns, s.start_ns + s.wall_ns))
        .collect()
}

#[test]
fn the_first_pick_is_taken_before_the_rest_of_the_batch_is_in() {
    let (dir, fake) = openai_scene();
    // One request at a time: the candidates arrive a second apart.
    *fake.latency.lock().unwrap() = std::time::Duration::from_secs(1);
    let key = [("OPENAI_API_KEY", fake::KEY)];
    let set = |pick: &str| {
        vec![
            "imagine.backend=openai".to_owned(),
            format!("imagine.url={}/v1", fake.url),
            "imagine.cache=none".to_owned(),
            "imagine.count=3".to_owned(),
            "imagine.concurrency=1".to_owned(),
            format!("select.pick={pick}"),
        ]
    };
    let first = dir.path().join("first.mcap");
    let o = plan(dir.path(), "first", &key, &set("first"), Some(&first));
    assert!(o.status.success(), "{}", stderr(&o));
    // Selected on the first candidate (its analysis in that reaction) while the generator
    // still drew the other two; select lets them go as they come, a reaction each, without
    // analysing them.
    let generated = reactions(&first, "imagine")[0].1;
    let select = reactions(&first, "select");
    assert_eq!(select.len(), 3, "a reaction per candidate");
    let wall = |(start, end): (u64, u64)| end - start;
    assert!(
        select[0].1 + 500_000_000 < generated,
        "selected at {} ns, the generator done at {generated}",
        select[0].1
    );
    assert!(
        select[1..].iter().all(|&r| wall(r) < wall(select[0])),
        "a candidate let go took longer than the one analysed: {select:?}"
    );
    let report = std::fs::read_to_string(dir.path().join("first/report.html")).unwrap();
    assert!(
        report.contains(
            "The first 1 of the batch's 3 candidates were in when the first one to pass was taken"
        ),
        "the report says what was taken"
    );
    let summary = std::fs::read_to_string(dir.path().join("first/summary.txt")).unwrap();
    assert!(
        summary.contains("; 1 of the first 1 of 3 candidates passed)"),
        "{summary}"
    );
    // What was let go is in no decision: the recording replays bit for bit.
    let o = Command::new(env!("CARGO_BIN_EXE_dallebot"))
        .args(["replay", "--check", path_str(&first)])
        .env_remove("OPENAI_API_KEY")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}{}", common::stdout(&o), stderr(&o));

    // The best needs the whole batch: selected once the last candidate is analysed.
    let best = dir.path().join("best.mcap");
    let o = plan(dir.path(), "best", &key, &set("best"), Some(&best));
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = std::fs::read_to_string(dir.path().join("best/summary.txt")).unwrap();
    assert!(summary.contains(" of 3 candidates passed)"), "{summary}");
    assert!(!summary.contains("the first"), "{summary}");
}
