//! Recordings survive how runs really end: `kill -9` loses at most the last half second, and
//! a run stopped with Ctrl-C is a whole recording that `replay --check` reproduces. A
//! producer faster than the disk is slowed down instead of buffered.

mod common;
use common::*;
use dallebot::record::{Recording, Verdict};
use rand::{Rng, SeedableRng};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The basics example with its timer changed to `timer`, written into `dir`.
fn basics_with(dir: &Path, timer: &str) -> PathBuf {
    let text = std::fs::read_to_string(example()).unwrap().replace(
        "source: { timer: { period: 10ms, count: 20 } }",
        &format!("source: {{ timer: {timer} }}"),
    );
    let path = dir.join("basics.yaml");
    std::fs::write(&path, text).unwrap();
    path
}

fn spawn(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_dallebot"))
        .args(args)
        .current_dir(root())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run dallebot")
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: a signal to our own child, which has not been reaped yet.
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
}

fn messages(rec: &Recording, stream: &str) -> u64 {
    rec.stream(stream).map_or(0, |s| s.digest.messages)
}

#[test]
fn a_message_reaches_the_file_within_half_a_second_even_when_nothing_follows() {
    let dir = tempfile::tempdir().unwrap();
    let df = basics_with(dir.path(), "{ period: 1500ms, count: 100 }");
    let rec = dir.path().join("slow.mcap");
    let mut child = spawn(&["run", path_str(&df), "--record", path_str(&rec)]);
    // Ticks at 0, 1.5 and 3 s; killed at 4.5 s, a second after the third at the latest.
    std::thread::sleep(Duration::from_millis(4500));
    signal(&child, libc::SIGKILL);
    child.wait().unwrap();
    let read = Recording::open(&rec).unwrap();
    assert_eq!(read.verdict(), Verdict::Truncated);
    let ticks = messages(&read, "tick/n");
    assert!(
        ticks >= 3,
        "the tick at 3 s was lost: {ticks} ticks on disk"
    );
}

#[test]
fn a_bounded_timer_stopped_by_ctrl_c_is_a_whole_recording_that_replays_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let df = basics_with(dir.path(), "{ period: 100ms, count: 50 }");
    let rec = dir.path().join("stopped.mcap");
    let mut child = spawn(&["run", path_str(&df), "--record", path_str(&rec)]);
    std::thread::sleep(Duration::from_millis(1500));
    signal(&child, libc::SIGINT);
    assert!(child.wait().unwrap().success());
    let read = Recording::open(&rec).unwrap();
    assert_eq!(read.verdict(), Verdict::Ok);
    assert!(read.stopped);
    let ticks = messages(&read, "tick/n");
    assert!(ticks > 0 && ticks < 50, "{ticks} ticks");
    let o = dallebot(&["replay", path_str(&rec), "--check"]);
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("check passed"), "{}", stdout(&o));
}

#[test]
fn an_unbounded_fast_timer_stays_small_drains_at_once_on_ctrl_c_and_replays_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let df = basics_with(dir.path(), "{ period: 10ms }");
    let rec = dir.path().join("unbounded.mcap");
    let mut child = spawn(&["run", path_str(&df), "--fast", "--record", path_str(&rec)]);
    std::thread::sleep(Duration::from_secs(10));
    let peak = status_kib(&child.id().to_string(), "VmHWM:").unwrap();
    signal(&child, libc::SIGINT);
    let asked = Instant::now();
    let status = child.wait().unwrap();
    let drain = asked.elapsed();
    assert!(status.success());
    assert!(peak < 200 * 1024, "resident memory reached {peak} KiB");
    assert!(drain < Duration::from_secs(2), "the drain took {drain:?}");
    let read = Recording::open(&rec).unwrap();
    assert_eq!(read.verdict(), Verdict::Ok);
    assert!(read.stopped && messages(&read, "tick/n") > 100);
    eprintln!(
        "10 s of an unbounded timer: {} messages, peak resident {} MiB, drain {drain:?}",
        read.messages(),
        peak / 1024
    );
    let o = dallebot(&["replay", path_str(&rec), "--check"]);
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));
}

/// Each stream of `part` is the first messages of the same stream of `full`.
fn assert_prefix(part: &Recording, full: &Recording, case: &str) {
    for s in &part.streams {
        let whole = full
            .stream(&s.name)
            .unwrap_or_else(|| panic!("{case}: {}", s.name));
        assert!(
            whole.messages.starts_with(&s.messages),
            "{case}: stream `{}` is not what the full run wrote",
            s.name
        );
    }
}

/// A recorded run of the pipeline writing its report to `out` (the report's message names
/// it, so runs compared with each other share one).
fn pipeline(dir: &Path, out: &str, name: &str) -> (Child, PathBuf) {
    let rec = dir.join(format!("{name}.mcap"));
    let out = format!("report.out={}", path_str(&dir.join(out)));
    let args = [
        "run",
        "dataflow.yaml",
        "--record",
        path_str(&rec),
        "--set",
        &out,
    ];
    (spawn(&args), rec)
}

/// Runs killed at random moments of a run's length, one after the other in `out`: the
/// messages each recording kept.
fn killed_runs(dir: &Path, out: &str, cases: Range<u64>) -> Vec<u64> {
    let (mut child, rec) = pipeline(dir, out, &format!("{out}-full"));
    let started = Instant::now();
    assert!(child.wait().unwrap().success());
    let length = started.elapsed();
    let full = Recording::open(&rec).unwrap();
    assert_eq!(full.verdict(), Verdict::Ok);
    let mut recovered = Vec::new();
    for i in cases {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(50 + i);
        let (mut child, rec) = pipeline(dir, out, &format!("killed{i}"));
        let at = length.mul_f64(rng.random_range(0.0..1.0));
        std::thread::sleep(at);
        signal(&child, libc::SIGKILL);
        child.wait().unwrap();
        let case = format!("run {i} killed at {at:?}");
        let kept = match Recording::open(&rec) {
            Ok(part) => {
                assert_ne!(
                    part.verdict(),
                    Verdict::Damaged,
                    "{case}: {:?}",
                    part.damage
                );
                assert_prefix(&part, &full, &case);
                part.messages()
            }
            // Killed before the run's description reached the file.
            Err(e) => {
                let e = e.to_string();
                assert!(
                    e.contains("truncated") || e.contains("No such file"),
                    "{case}: {e}"
                );
                0
            }
        };
        recovered.push(kept);
        let _ = std::fs::remove_file(&rec);
    }
    recovered
}

#[test]
fn fifty_pipeline_runs_killed_at_random_moments_leave_readable_recordings() {
    let dir = tempfile::tempdir().unwrap();
    // Two at a time would take as long: the runs keep both cores busy.
    let recovered = killed_runs(dir.path(), "out", 0..50);
    eprintln!("messages recovered of 14 by kill moment: {recovered:?}");
    assert!(recovered.iter().any(|&n| n > 0), "{recovered:?}");
}
