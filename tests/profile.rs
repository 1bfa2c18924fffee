//! Where a run's time goes: `dallebot run --profile`'s table adds up to the run's wall time,
//! every node is timed in-process and as processes, the recording keeps the timing for
//! `inspect --profile`, the report shows the timeline, and nothing of it reaches a digest.

mod common;
use common::*;

/// The digest of the run's summary line on stderr.
fn digest(o: &std::process::Output) -> String {
    let err = stderr(o);
    let at = err.find("digest ").expect("a digest") + "digest ".len();
    err[at..at + 16].to_owned()
}

/// The share of the wall time the table's totals line says the nodes' totals make.
fn share(table: &str) -> f64 {
    let last = table
        .lines()
        .rev()
        .find(|l| l.starts_with("nodes' totals"))
        .expect("totals");
    let open = last.find('(').unwrap();
    let close = last.find("%)").unwrap();
    last[open + 1..close].parse().unwrap()
}

/// The nodes the table has a row for, with their reactions.
fn rows(table: &str) -> Vec<(String, u32)> {
    table
        .lines()
        .skip(1)
        .filter(|l| !l.starts_with("nodes' totals"))
        .map(|l| {
            let cols: Vec<&str> = l.split_whitespace().collect();
            (cols[0].to_owned(), cols[2].parse().unwrap())
        })
        .collect()
}

const NODES: [&str; 13] = [
    "camera", "observe", "segment", "describe", "prompt", "imagine", "select", "pose", "layout",
    "project", "plan", "arm", "report",
];

#[test]
fn the_profile_adds_up_to_the_wall_time_is_recorded_and_changes_no_digest() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let rec = dir.path().join("run.mcap");
    let out_set = format!("report.out={}", path_str(&out));
    let plain = dallebot(&["run", "dataflow.yaml", "--fast", "--set", &out_set]);
    assert!(plain.status.success(), "{}", stderr(&plain));
    assert!(
        stdout(&plain).is_empty(),
        "no table unasked: {}",
        stdout(&plain)
    );

    let profiled = dallebot(&[
        "run",
        "dataflow.yaml",
        "--fast",
        "--profile",
        "--record",
        path_str(&rec),
        "--set",
        &out_set,
    ]);
    assert!(profiled.status.success(), "{}", stderr(&profiled));
    assert_eq!(
        digest(&profiled),
        digest(&plain),
        "profiling changed the run"
    );
    let table = stdout(&profiled);
    let got = rows(&table);
    let names: Vec<&str> = got.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names.len(), NODES.len(), "{table}");
    for node in NODES {
        assert!(names.contains(&node), "{node} missing:\n{table}");
    }
    assert!(
        got.iter().all(|(_, r)| *r >= 1),
        "every node reacted:\n{table}"
    );
    let share = share(&table);
    assert!(
        (95.0..=105.0).contains(&share),
        "the nodes' totals are {share}% of the wall time:\n{table}"
    );

    let timeline = |report: &str| report.matches("<h2>Where the time went</h2>").count();
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert_eq!(timeline(&report), 1);
    let svg = &report[report.find(TIMELINE).unwrap()..];
    for node in NODES {
        assert!(
            svg.contains(&format!(">{node}</text>")),
            "{node} has no row in the timeline"
        );
    }

    // The recording keeps the same timing, and its check does not depend on it.
    let inspected = dallebot(&["inspect", "--profile", path_str(&rec)]);
    assert!(inspected.status.success(), "{}", stderr(&inspected));
    assert_eq!(stdout(&inspected).trim_end(), table.trim_end());
    let replayed = dallebot(&["replay", path_str(&rec), "--check"]);
    assert!(replayed.status.success(), "{}", stderr(&replayed));

    // The replay writes the report again, with the recorded run's timeline.
    let again = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert_eq!(timeline(&again), 1);
    assert_eq!(
        &again[again.find(TIMELINE).unwrap()..],
        svg,
        "the recorded run's timeline"
    );
}

const TIMELINE: &str = "<h2>Where the time went</h2>";

#[test]
fn node_processes_time_their_work_for_the_coordinator() {
    let dir = tempfile::tempdir().unwrap();
    let o = dallebot(&[
        "run",
        "dataflow.yaml",
        "--fast",
        "--executor",
        "processes",
        "--profile",
        "--set",
        &format!("report.out={}", path_str(&dir.path().join("out"))),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = stdout(&o);
    let got = rows(&table);
    assert_eq!(got.len(), NODES.len(), "{table}");
    assert!(got.iter().all(|(_, r)| *r >= 1), "{table}");
    // Starting thirteen processes is not the nodes' work: the totals fall short of the wall
    // time, but not by half.
    let share = share(&table);
    assert!((50.0..=105.0).contains(&share), "{share}%:\n{table}");
}

#[test]
fn a_failed_run_has_no_timing_and_inspect_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = dir.path().join("fails.yaml");
    std::fs::write(
        &yaml,
        "nodes:\n  - id: v\n    operator: constant\n    source: once\n    params: { value: -4 }\n  - id: nw\n    operator: newton\n    inputs:\n      value: { from: v/value }\n      retry: { from: cv/retry, feedback: true }\n  - id: cv\n    operator: converged\n    inputs:\n      estimate: { from: nw/estimate }\n",
    )
    .unwrap();
    let rec = dir.path().join("fails.mcap");
    let o = dallebot(&["run", path_str(&yaml), "--fast", "--record", path_str(&rec)]);
    assert!(!o.status.success());
    let o = dallebot(&["inspect", "--profile", path_str(&rec)]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("has no timing: the run failed"),
        "{}",
        stderr(&o)
    );
}
