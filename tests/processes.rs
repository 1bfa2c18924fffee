//! The processes executor: one process per node on this host, streams in shared memory,
//! the same content as in-process, nothing lost, nothing left behind.

mod common;
use common::*;
use dallebot::dataflow::Dataflow;
use dallebot::executor::{self, RunOptions};
use dallebot::process::{self, ProcessOptions};
use std::path::PathBuf;

fn exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_dallebot"))
}

fn processes(df: &Dataflow) -> Result<dallebot::executor::RunReport, dallebot::executor::RunError> {
    process::run(
        df,
        ProcessOptions {
            exe: exe(),
            pace: false,
            collect: false,
            stop: None,
            machine: None,
            tls: None,
            auth: None,
            confirmed: false,
        },
        None,
    )
}

#[test]
fn the_example_has_one_digest_in_process_and_as_processes() {
    let registry = dallebot::registry();
    let df = Dataflow::load(&example(), &registry, &[]).unwrap();
    let threads = executor::run(&df, RunOptions::default(), None).unwrap();
    for _ in 0..3 {
        let procs = processes(&df).unwrap();
        assert_eq!(procs.digest, threads.digest);
        assert_eq!(procs.messages(), threads.messages());
    }
}

#[test]
fn a_recording_made_by_processes_replays_in_process() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("p.mcap");
    let o = dallebot(&[
        "run",
        path_str(&example()),
        "--fast",
        "--executor",
        "processes",
        "--record",
        path_str(&rec),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = dallebot(&["replay", path_str(&rec), "--check"]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
}

#[test]
fn a_slow_consumer_gets_ten_thousand_messages_in_order() {
    let text = "nodes:\n  - id: tick\n    operator: counter\n    source: { timer: { period: 1ms, count: 10000 } }\n  - id: slow\n    operator: in_order\n    inputs:\n      n: { from: tick/n, queue: { depth: 4 } }\n    params: { pause_us: 20 }\n";
    let registry = dallebot::registry();
    let df = Dataflow::from_text("slow.yaml", text, &registry, &[]).unwrap();
    let threads = executor::run(&df, RunOptions::default(), None).unwrap();
    let procs = processes(&df).unwrap();
    let count = procs
        .streams
        .iter()
        .find(|s| s.name == "slow/count")
        .unwrap();
    assert_eq!(count.digest.messages, 10_000);
    assert_eq!(procs.digest, threads.digest);
}

#[test]
fn a_failing_node_fails_the_run_with_its_reason() {
    let text = "nodes:\n  - id: v\n    operator: constant\n    source: once\n    params: { value: -4 }\n  - id: nw\n    operator: newton\n    inputs:\n      value: { from: v/value }\n      retry: { from: cv/retry, feedback: true }\n  - id: cv\n    operator: converged\n    inputs:\n      estimate: { from: nw/estimate }\n";
    let registry = dallebot::registry();
    let df = Dataflow::from_text("neg.yaml", text, &registry, &[]).unwrap();
    let err = processes(&df).unwrap_err().to_string();
    assert!(
        err.contains("node `nw` failed at t=0s: input `value`: -4 has no real square root"),
        "{err}"
    );
}

#[test]
fn a_killed_node_is_reported_with_its_status_and_nothing_is_left() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("long.yaml");
    // Paced: 100 ticks of 50 ms run for five seconds, time enough to kill one node.
    std::fs::write(
        &file,
        "name: longrun\nnodes:\n  - id: tick\n    operator: counter\n    source: { timer: { period: 50ms, count: 100 } }\n  - id: victim\n    operator: in_order\n    inputs:\n      n: { from: tick/n }\n",
    )
    .unwrap();
    let run = std::process::Command::new(exe())
        .args(["run", path_str(&file), "--executor", "processes"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let victim = loop {
        std::thread::sleep(std::time::Duration::from_millis(100));
        if let Some(pid) = find_process("--node\0victim\0", run.id()) {
            break pid;
        }
    };
    let run_id = run_of(victim);
    std::thread::sleep(std::time::Duration::from_millis(500));
    let killed = std::process::Command::new("kill")
        .args(["-9", &victim.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = run.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("node `victim` crashed (signal: 9"), "{err}");
    let left = dallebot::shm::ipc::Domain::leftovers(&run_id);
    assert!(left.is_empty(), "run {run_id} left {left:?}");
}
