//! `dallebot-bridge sim` end to end: the trace it writes is checked independently of the
//! simulator's own checks (finite differences of the CSV, suction only at rest).

use dallebot_bridge::config::Config;
use dallebot_bridge::limits::PANDA;
use dallebot_bridge::sample::random_plan;
use dallebot_bridge::trace;
use dallebot_types::Plan;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bridge() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dallebot-bridge"))
}

/// `dallebot-bridge sim` on a plan, writing a trace (`extra` arguments first).
fn sim(extra: &[&str], plan: &Path, trace: &Path) -> Command {
    let mut c = bridge();
    c.arg("sim")
        .args(extra)
        .arg("--plan")
        .arg(plan)
        .arg("--trace")
        .arg(trace);
    c
}

/// Writes a random plan into `dir` as plan.json.
fn plan_file(dir: &Path, seed: u64, objects: usize) -> (Plan, PathBuf) {
    let plan = random_plan(seed, objects, &Config::default());
    let path = dir.join("plan.json");
    std::fs::write(&path, serde_json::to_vec(&plan).unwrap()).unwrap();
    (plan, path)
}

#[test]
fn sim_writes_a_trace_within_the_limits() {
    let dir = tempfile::tempdir().unwrap();
    let (plan, plan_path) = plan_file(dir.path(), 7, 4);
    let trace_path = dir.path().join("trace.csv");
    let out = sim(&[], &plan_path, &trace_path).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains(&format!(
            "steps done {n}/{n}; violations 0",
            n = plan.steps.len()
        )),
        "{stdout}"
    );

    let text = std::fs::read_to_string(&trace_path).unwrap();
    // Full precision: at least 9 decimals on every coordinate.
    let row = text.lines().nth(1).unwrap();
    assert!(
        row.split(',')
            .skip(1)
            .take(6)
            .all(|v| v.split('.').nth(1).unwrap().len() >= 9),
        "{row}"
    );
    let samples = trace::parse(&text).unwrap();
    let dt = 0.001;
    for w in samples.windows(2) {
        assert!(
            (w[1].t - w[0].t - dt).abs() < 1e-9,
            "not 1 kHz at t = {}",
            w[0].t
        );
    }
    let tol = 1.0 + 1e-3; // the CSV rounds to 1e-12 m: a third difference carries ~1e-2 m/s³
    let mut max_jerk: f64 = 0.0;
    for w in samples.windows(4) {
        let d = |k: usize, i: usize| w[k].pose[i];
        let mut v = [0.0; 4];
        let mut a = [0.0; 4];
        let mut j = [0.0; 4];
        for i in 0..4 {
            v[i] = (d(3, i) - d(2, i)) / dt;
            a[i] = (d(3, i) - 2.0 * d(2, i) + d(1, i)) / (dt * dt);
            j[i] = (d(3, i) - 3.0 * d(2, i) + 3.0 * d(1, i) - d(0, i)) / (dt * dt * dt);
        }
        let norm = |x: [f64; 4]| (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
        let t = PANDA.translation;
        let r = PANDA.rotation;
        assert!(
            norm(v) <= t.velocity * tol && v[3].abs() <= r.velocity * tol,
            "velocity at {}",
            w[3].t
        );
        assert!(
            norm(a) <= t.acceleration * tol && a[3].abs() <= r.acceleration * tol,
            "acceleration at {}",
            w[3].t
        );
        assert!(
            norm(j) <= t.jerk * tol && j[3].abs() <= r.jerk * tol,
            "jerk {:?} at {}",
            j,
            w[3].t
        );
        max_jerk = max_jerk.max(norm(j));
    }
    // The plan runs at half the limits: the jerk gets there, not beyond.
    assert!(max_jerk > 0.25 * PANDA.translation.jerk, "{max_jerk}");

    // Suction switches only at rest, at a pick or place point of the plan.
    let mut switches = 0;
    for k in 1..samples.len() - 1 {
        if samples[k].suction != samples[k - 1].suction {
            switches += 1;
            let (before, at) = (samples[k - 1].pose, samples[k].pose);
            assert!(
                before.iter().zip(at).all(|(a, b)| (a - b).abs() < 1e-12),
                "moving at {}",
                samples[k].t
            );
            let near = plan.steps.iter().any(|s| {
                let p = if samples[k].suction { s.pick } else { s.place };
                (p.x - at[0]).abs() < 1e-9
                    && (p.y - at[1]).abs() < 1e-9
                    && (p.z - at[2]).abs() < 1e-9
            });
            assert!(
                near,
                "suction switched away from a pick or place at {}",
                samples[k].t
            );
        }
    }
    assert_eq!(switches, 2 * plan.steps.len());
}

#[test]
fn a_rejected_plan_exits_non_zero_and_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plan.json");
    std::fs::write(
        &path,
        r#"{"steps": [{"object": 0, "pick": {"x": 0.4, "y": 0.0, "z": 0.02, "yaw": 0},
                       "place": {"x": 1.4, "y": 0.0, "z": 0.02, "yaw": 0}}]}"#,
    )
    .unwrap();
    // Exit status and standard error of `sim` on the plan file.
    let refused = || {
        let out = bridge()
            .args(["sim", "--plan"])
            .arg(&path)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, stderr) = refused();
    assert_eq!(code, Some(1));
    assert!(
        stderr.contains("step 0") && stderr.contains("place.x"),
        "{stderr}"
    );

    std::fs::write(&path, "{\"steps\": [").unwrap();
    let (code, stderr) = refused();
    assert_eq!(code, Some(1));
    assert!(stderr.contains("line 1"), "{stderr}");
}

#[test]
fn ctrl_c_brakes_the_arm_to_rest_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let (_, plan_path) = plan_file(dir.path(), 11, 3);
    let trace_path = dir.path().join("trace.csv");
    let child = sim(&["--live"], &plan_path, &trace_path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("stop requested by the operator"),
        "{stderr}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("violations 0"), "{stdout}");
    let samples = trace::parse(&std::fs::read_to_string(&trace_path).unwrap()).unwrap();
    let n = samples.len();
    assert!(n > 1000 && n < 10_000, "{n} samples");
    assert_eq!(
        samples[n - 1].pose,
        samples[n - 2].pose,
        "still moving at the end"
    );
}

#[test]
fn franka_without_libfranka_says_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let (_, plan_path) = plan_file(dir.path(), 1, 2);
    let out = bridge()
        .args(["franka", "--address", "172.16.0.2", "--plan"])
        .arg(&plan_path)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--features libfranka"), "{stderr}");
}
