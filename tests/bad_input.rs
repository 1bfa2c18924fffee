//! Bad input gives a clear message, a non-zero exit and never a panic.

mod common;
use common::*;

/// Writes `text` as a descriptor and validates (and tries to run) it.
fn check_descriptor(text: &str, parts: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.yaml");
    std::fs::write(&file, text).unwrap();
    for cmd in ["validate", "run"] {
        let o = dallebot(&[cmd, path_str(&file)]);
        assert_clear_failure(&o, parts);
        assert_eq!(o.status.code(), Some(2));
    }
}

const HEAD: &str = "nodes:\n  - id: tick\n    operator: counter\n    source: { timer: { period: 10ms, count: 3 } }\n";

#[test]
fn malformed_yaml() {
    check_descriptor("nodes:\n  - id: [tick\n", &["bad.yaml:", "malformed YAML"]);
}

#[test]
fn unknown_field_suggests_the_nearest() {
    check_descriptor(
        &format!(
            "{HEAD}  - id: sq\n    operator: square\n    inptus:\n      n: {{ from: tick/n }}\n"
        ),
        &[
            "bad.yaml:7:5",
            "unknown field `inptus`",
            "did you mean `inputs`?",
        ],
    );
}

#[test]
fn unknown_operator_lists_the_known_ones() {
    check_descriptor(
        &format!(
            "{HEAD}  - id: sq\n    operator: sqare\n    inputs:\n      n: {{ from: tick/n }}\n"
        ),
        &[
            "bad.yaml:6:15",
            "node `sq`, field `operator`: unknown operator `sqare`",
            "did you mean `square`?",
            "known operators: bridge, camera, constant, converged, counter, describe",
        ],
    );
}

#[test]
fn missing_input() {
    check_descriptor(
        &format!(
            "{HEAD}  - id: sc\n    operator: scale\n    inputs:\n      gain: {{ from: tick/n, trigger: latched }}\n"
        ),
        &["node `sc`", "input `n: u64` is not connected"],
    );
}

#[test]
fn mistyped_input() {
    check_descriptor(
        &format!(
            "{HEAD}  - id: s\n    operator: sum\n    inputs:\n      a: {{ from: tick/n, trigger: all }}\n      b: {{ from: tick/n, trigger: all }}\n"
        ),
        &[
            "bad.yaml:8:18",
            "type mismatch: `tick/n` carries `u64` but input `a` takes `f64`",
        ],
    );
}

#[test]
fn input_from_a_missing_node_or_output() {
    check_descriptor(
        &format!(
            "{HEAD}  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: tik/n }}\n"
        ),
        &["no node `tik`", "did you mean `tick`?"],
    );
    check_descriptor(
        &format!(
            "{HEAD}  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: tick/m }}\n"
        ),
        &["node `tick` has no output `m`", "did you mean `tick/n`?"],
    );
}

#[test]
fn duplicate_node_id() {
    check_descriptor(
        &format!("{HEAD}  - id: tick\n    operator: counter\n    source: once\n"),
        &[
            "bad.yaml:5:9",
            "duplicate node id `tick`",
            "first used on line 2",
        ],
    );
}

#[test]
fn undeclared_cycle_names_its_path() {
    let text = "nodes:\n  - id: v\n    operator: constant\n    source: once\n    params: { value: 4 }\n  - id: nw\n    operator: newton\n    inputs:\n      value: { from: v/value }\n      retry: { from: cv/retry }\n  - id: cv\n    operator: converged\n    inputs:\n      estimate: { from: nw/estimate }\n";
    check_descriptor(
        text,
        &[
            "undeclared cycle: ",
            "nw/estimate -> cv.estimate",
            "cv/retry -> nw.retry",
            "feedback: true",
        ],
    );
}

#[test]
fn feedback_that_closes_no_loop() {
    check_descriptor(
        &format!(
            "{HEAD}  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: tick/n, feedback: true }}\n"
        ),
        &["declared feedback, but `tick` does not depend on `sq`"],
    );
}

#[test]
fn bad_parameters_and_overrides() {
    check_descriptor(
        "nodes:\n  - id: k\n    operator: constant\n    source: once\n    params: { valeu: 1 }\n",
        &["has no parameter `valeu`", "did you mean `value`?"],
    );
    check_descriptor(
        "nodes:\n  - id: k\n    operator: constant\n    source: once\n    params: { value: many }\n",
        &["bad.yaml:5:22", "`many` is not a number"],
    );
    let o = dallebot(&[
        "run",
        path_str(&example()),
        "--fast",
        "--set",
        "scale.ofset=2",
    ]);
    assert_clear_failure(&o, &["--set scale.ofset=2", "did you mean `offset`?"]);
    let o = dallebot(&["run", path_str(&example()), "--fast", "--set", "scale"]);
    assert_clear_failure(&o, &["expected `node.param=value`"]);
}

#[test]
fn missing_files() {
    let o = dallebot(&["validate", "no/such/dataflow.yaml"]);
    assert_clear_failure(
        &o,
        &[
            "no/such/dataflow.yaml",
            "cannot read the dataflow descriptor",
        ],
    );
    let o = dallebot(&["inspect", "no/such/run.mcap"]);
    assert_clear_failure(&o, &["no/such/run.mcap", "cannot read the recording"]);
    let o = dallebot(&["replay", "no/such/run.mcap", "--check"]);
    assert_clear_failure(&o, &["cannot read the recording"]);
}

#[test]
fn corrupt_or_foreign_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, Vec<u8>); 3] = [
        ("text.mcap", b"this is not a recording".to_vec()),
        ("empty.mcap", Vec::new()),
        (
            "magic-then-garbage.mcap",
            [b"\x89MCAP0\r\n".as_slice(), &[0xFFu8; 64]].concat(),
        ),
    ];
    for (name, bytes) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        for args in [
            vec!["inspect", path_str(&path)],
            vec!["replay", path_str(&path), "--check"],
        ] {
            let o = dallebot(&args);
            assert_clear_failure(&o, &[name, "not a dallebot recording"]);
        }
    }
}
