//! The arm on a machine of its own (a network namespace, as the realtime PC beside the
//! Panda): its node hands the plan to a `dallebot-bridge` process there, which drives the
//! simulated Panda in real time with the run's pulse as its heartbeat. The run gives the
//! in-process digest and replays; with the coordinator killed, the link to the arm's
//! machine cut or the arm's node killed mid-transfer, the arm is at rest within the
//! heartbeat timeout and the braking time, within its limits, and the fault is reported.

mod common;
use common::*;
use dallebot::dataflow::Dataflow;
use dallebot::executor::{self, RunOptions};
use dallebot_bridge::config::Config;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_dallebot")
}

/// The heartbeat timeout of the arm node in these runs (its default), seconds.
const HEARTBEAT_TIMEOUT: f64 = 0.5;

/// What the bound allows beyond the heartbeat timeout and the braking time: the pulse's
/// period, the beat's hop to the bridge and the scheduling of a shared two-core machine.
const ALLOWANCE: f64 = 0.15;

/// `dataflow.yaml` with the arm on machine b and everything else on machine a.
fn descriptor(ips: &[String], dir: &Path, bridge: &str) -> String {
    let text = std::fs::read_to_string(root().join("dataflow.yaml")).unwrap();
    let journal = dir.join("journal.jsonl");
    let mut out = String::new();
    for line in text.lines() {
        if line.trim_start().starts_with("params: { out: out }") {
            out.push_str(&format!(
                "    params: {{ out: \"{}\" }}\n",
                dir.join("out").display()
            ));
            continue;
        }
        out.push_str(line);
        out.push('\n');
        if line == "seed: 1" {
            out.push_str("machines:\n");
            for (m, ip) in ["a", "b"].iter().zip(ips) {
                out.push_str(&format!("  - name: {m}\n    endpoints: [tcp/{ip}]\n"));
            }
        }
        if let Some(id) = line.strip_prefix("  - id: ") {
            let machine = if id == "arm" { "b" } else { "a" };
            out.push_str(&format!("    machine: {machine}\n"));
        }
        if line == "    operator: bridge" {
            out.push_str(&format!(
                "    params: {{ bridge: {bridge}, journal: \"{}\" }}\n",
                journal.display()
            ));
        }
    }
    out
}

fn in_ns(ns: &str, args: &[&str]) -> Command {
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns, exe()]).args(args);
    c
}

/// Namespaces a and b with a daemon each, b's log in `b_log`.
struct Lab {
    tag: String,
    ips: Vec<String>,
    dir: tempfile::TempDir,
    file: PathBuf,
    _netns: Netns,
}

/// One lab at a time: the bound is asserted on a two-core machine.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

impl Lab {
    /// Lab `k` of this test process (each test its own namespaces).
    fn new(k: u32) -> Option<Lab> {
        if !is_root() {
            assert!(
                std::env::var("CI").is_err(),
                "CI runs as root and must be able to create network namespaces"
            );
            eprintln!(
                "SKIPPED: the arm's machine is a network namespace, which needs root and iproute2; run the suite as root (CI does)"
            );
            return None;
        }
        let bridge = Path::new(exe()).with_file_name("dallebot-bridge");
        assert!(
            bridge.exists(),
            "{} is not built: run the suite as the README says (`./tools/test`), or `cargo build -p dallebot-bridge` first",
            bridge.display()
        );
        // Orphans of killed processes become this process's children, to be reaped.
        // SAFETY: prctl only changes this process's own attribute.
        unsafe { libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1) };
        let tag = format!("r{}{k}", std::process::id() % 10000);
        let subnet = (std::process::id() % 200) as u8 + 20;
        let netns = Netns::create(&tag, subnet, &["a", "b"]).expect("network namespaces");
        let ips = (1..=2)
            .map(|k| format!("10.231.{subnet}.{k}:7447"))
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("arm.yaml");
        Some(Lab {
            tag,
            ips,
            dir,
            file,
            _netns: netns,
        })
    }

    fn ns(&self, host: &str) -> String {
        format!("dbt-{host}-{}", self.tag)
    }

    fn journal(&self) -> PathBuf {
        self.dir.path().join("journal.jsonl")
    }

    /// Writes the descriptor and starts both daemons.
    fn daemons(&self, bridge: &str) -> Daemons {
        std::fs::write(&self.file, descriptor(&self.ips, self.dir.path(), bridge)).unwrap();
        let _ = std::fs::remove_file(self.journal());
        let b_log = std::fs::File::create(self.dir.path().join("b.log")).unwrap();
        let daemons = Daemons(
            ["a", "b"]
                .iter()
                .map(|m| {
                    let err = if *m == "b" {
                        Stdio::from(b_log.try_clone().unwrap())
                    } else {
                        Stdio::null()
                    };
                    in_ns(
                        &self.ns(m),
                        &[
                            "daemon",
                            "--machine",
                            m,
                            "--descriptor",
                            path_str(&self.file),
                            "--insecure",
                        ],
                    )
                    .stderr(err)
                    .spawn()
                    .unwrap()
                })
                .collect(),
        );
        std::thread::sleep(Duration::from_millis(500));
        daemons
    }

    fn link_b(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        let outer = format!("sb{}", self.tag);
        assert!(Netns::ip(&[
            "-n",
            &format!("dbt-sw-{}", self.tag),
            "link",
            "set",
            &outer,
            state
        ]));
    }

    /// Journal lines as JSON.
    fn journal_lines(&self) -> Vec<serde_json::Value> {
        std::fs::read_to_string(self.journal())
            .unwrap_or_default()
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    /// Waits until the journal has a line for which `found` holds.
    fn wait_journal(&self, within: Duration, found: impl Fn(&serde_json::Value) -> bool) {
        let deadline = Instant::now() + within;
        while !self.journal_lines().iter().any(&found) {
            assert!(
                Instant::now() < deadline,
                "the bridge's journal never said it: {:?}",
                self.journal_lines()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

fn recorded_digest(recording: &Path) -> String {
    let o = dallebot(&["inspect", path_str(recording), "--json"]);
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    j["digest"].as_str().unwrap().to_owned()
}

fn wall_ns(t: SystemTime) -> u64 {
    t.duration_since(SystemTime::UNIX_EPOCH).unwrap().as_nanos() as u64
}

/// The motion event's `kind` in a journal line, if it is one.
fn event_kind(line: &serde_json::Value) -> Option<&serde_json::Value> {
    if line["what"] != "observed" {
        return None;
    }
    line["detail"].get("Event").map(|e| &e["kind"])
}

#[test]
fn the_arm_on_its_own_machine_gives_the_in_process_digest_and_replays() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(lab) = Lab::new(0) else { return };
    let _daemons = lab.daemons("process");
    let rec = lab.dir.path().join("arm.mcap");
    let o = in_ns(
        &lab.ns("a"),
        &["run", path_str(&lab.file), "--record", path_str(&rec)],
    )
    .output()
    .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    // The bridge process ran on b, in real time, and said so in its journal.
    let lines = lab.journal_lines();
    let finished = lines.iter().find(|l| l["what"] == "finished").unwrap();
    assert_eq!(finished["detail"]["violations"], 0, "{finished}");
    assert_eq!(finished["detail"]["steps_done"], 5, "{finished}");
    let order = lines.iter().find(|l| l["what"] == "order").unwrap();
    assert_eq!(order["detail"]["backend"], "sim");
    // The same streams as the simulated Panda inside the node, in one process.
    let text = std::fs::read_to_string(&lab.file)
        .unwrap()
        .replace("bridge: process", "bridge: node");
    let df = Dataflow::from_text("arm.yaml", &text, &dallebot::registry(), &[]).unwrap();
    let in_process = executor::run(&df, RunOptions::default(), None).unwrap();
    assert_eq!(recorded_digest(&rec), in_process.digest);
    // A replay takes the arm from the recording (it never drives it) and checks the rest.
    let o = dallebot(&["replay", path_str(&rec), "--check"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("`arm` answers from the recording"));
    let o = dallebot(&["inspect", path_str(&rec), "--json"]);
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let count = |name: &str| {
        j["streams"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == name)
            .unwrap()["messages"]
            .as_u64()
            .unwrap()
    };
    // Five steps of nine events and the way home; 20 s of motion at 100 Hz, by the second.
    assert!(count("arm/events") > 45, "{}", count("arm/events"));
    assert_eq!(count("arm/trajectory"), 20);
}

/// How each fault is made.
#[derive(Clone, Copy, Debug)]
enum Fault {
    KillCoordinator,
    CutLink,
    KillNode,
    /// Not a fault: the operator's `dallebot arm stop`, from the coordinator's machine.
    ArmStop,
}

#[test]
fn a_dead_coordinator_link_or_node_brakes_the_arm_to_rest_within_the_bound() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(lab) = Lab::new(1) else { return };
    let bound = HEARTBEAT_TIMEOUT + Config::default().braking_time() + ALLOWANCE;
    let mut links = Vec::new();
    for fault in [
        Fault::KillCoordinator,
        Fault::CutLink,
        Fault::KillNode,
        Fault::ArmStop,
    ] {
        let daemons = lab.daemons("process");
        let mut run = in_ns(&lab.ns("a"), &["run", path_str(&lab.file)])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Mid-transfer: the part is lifted and on its way to its place.
        lab.wait_journal(Duration::from_secs(120), |l| {
            event_kind(l).is_some_and(|k| k["Reached"]["phase"] == "Lift")
        });
        std::thread::sleep(Duration::from_millis(150));
        let at = SystemTime::now();
        match fault {
            Fault::KillCoordinator => run.kill().unwrap(),
            Fault::CutLink => lab.link_b(false),
            Fault::KillNode => {
                let daemon_b = daemons.0[1].id();
                let node = find_process("--node\0arm", daemon_b).expect("the arm's node");
                // SAFETY: a plain kill of a process this test started.
                unsafe { libc::kill(node as i32, libc::SIGKILL) };
            }
            Fault::ArmStop => {
                let o = in_ns(
                    &lab.ns("a"),
                    &["arm", "stop", "--descriptor", path_str(&lab.file)],
                )
                .output()
                .unwrap();
                assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
                let said = String::from_utf8_lossy(&o.stdout);
                assert!(
                    said.contains("machine `b`: stopped 1 arm bridge(s)"),
                    "{said}"
                );
                assert!(said.contains("machine `a`: stopped 0"), "{said}");
            }
        }
        lab.wait_journal(Duration::from_secs(10), |l| l["what"] == "finished");
        let lines = lab.journal_lines();
        let order = lines.iter().find(|l| l["what"] == "order").unwrap();
        links.push(order["detail"]["link"].as_str().unwrap().to_owned());
        let stopped = lines
            .iter()
            .find(|l| event_kind(l).is_some_and(|k| k.get("Stopped").is_some()))
            .unwrap_or_else(|| panic!("{fault:?}: no stop in {lines:?}"));
        let (reason, cause, bound) = match fault {
            // The stop is at once: only the braking and the hop to the arm's machine.
            Fault::ArmStop => (
                "Requested",
                "stop requested by the operator",
                bound - HEARTBEAT_TIMEOUT,
            ),
            _ => ("HeartbeatLost", "heartbeat", bound),
        };
        assert_eq!(
            stopped["detail"]["Event"]["kind"]["Stopped"]["reason"], reason,
            "{fault:?}"
        );
        let took = (stopped["wall_ns"].as_u64().unwrap() as f64 - wall_ns(at) as f64) / 1e9;
        eprintln!("{fault:?}: the arm at rest {took:.3} s after it (bound {bound:.3} s)");
        assert!(
            took > 0.0 && took <= bound,
            "{fault:?}: at rest {took:.3} s after the fault, the bound is {bound:.3} s"
        );
        let finished = lines.iter().find(|l| l["what"] == "finished").unwrap();
        assert_eq!(finished["detail"]["violations"], 0, "{fault:?}: {finished}");
        let abort = finished["detail"]["abort"].as_str().unwrap();
        assert!(
            abort.contains("step 0") && abort.contains(cause),
            "{fault:?}: {abort}"
        );
        // The fault is reported where someone is left to read it.
        match fault {
            Fault::KillCoordinator => {
                let _ = run.wait();
                let log = std::fs::read_to_string(lab.dir.path().join("b.log")).unwrap();
                assert!(log.contains("dallebot-bridge: 0/5 steps"), "{log}");
                assert!(log.contains("heartbeat stopped"), "{log}");
            }
            // The run goes on to its report, which shows the stop.
            Fault::ArmStop => {
                let out = run.wait_with_output().unwrap();
                assert!(
                    out.status.success(),
                    "{}",
                    String::from_utf8_lossy(&out.stderr)
                );
                let report =
                    std::fs::read_to_string(lab.dir.path().join("out/summary.txt")).unwrap();
                assert!(
                    report.contains("stop requested by the operator"),
                    "{report}"
                );
            }
            Fault::CutLink | Fault::KillNode => {
                let out = run.wait_with_output().unwrap();
                let err = String::from_utf8_lossy(&out.stderr);
                assert!(!out.status.success(), "{fault:?}: {err}");
                let named = match fault {
                    Fault::CutLink => "machine `b` stopped answering",
                    _ => "node `arm`",
                };
                assert!(err.contains(named), "{fault:?}: {err}");
                assert!(err.contains("step 0 (mug)"), "{fault:?}: {err}");
            }
        }
        if let Fault::CutLink = fault {
            lab.link_b(true);
        }
        drop(daemons);
    }
    // Nothing is left: each bridge ended by itself and took its link's shared memory
    // with it, its node being gone.
    let bridges = || {
        std::fs::read_dir("/proc")
            .unwrap()
            .flatten()
            .filter_map(|e| std::fs::read(e.path().join("cmdline")).ok())
            .filter(|c| String::from_utf8_lossy(c).contains("dallebot-bridge\0serve"))
            .count()
    };
    let deadline = Instant::now() + Duration::from_secs(5);
    while bridges() > 0 {
        assert!(
            Instant::now() < deadline,
            "a bridge process is still running"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    while unsafe { libc::waitpid(-1, std::ptr::null_mut(), libc::WNOHANG) } > 0 {}
    for link in links {
        assert_eq!(
            dallebot::shm::ipc::Domain::leftovers(&link),
            Vec::<PathBuf>::new()
        );
    }
}

#[test]
fn a_real_robot_moves_only_when_confirmed_through_the_libfranka_path() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join("journal.jsonl");
    let out = dir.path().join("out");
    let set = |k: &str, v: &str| format!("arm.{k}={v}");
    let sets = [
        set("backend", "franka"),
        set("bridge", "process"),
        // The stand-in libfranka of this build, with the simulated Panda as its plant.
        set("address", "standin"),
        set("realtime", "false"),
        set("journal", path_str(&journal)),
        format!("report.out={}", path_str(&out)),
    ];
    let args = |confirm: bool, record: &Path| {
        let mut a = vec![
            "run".to_string(),
            path_str(&root().join("dataflow.yaml")).into(),
            "--executor".into(),
            "processes".into(),
            "--record".into(),
            path_str(record).into(),
        ];
        for s in &sets {
            a.extend(["--set".into(), s.clone()]);
        }
        if confirm {
            a.push("--confirm".into());
        }
        a
    };
    let run = |a: Vec<String>| {
        Command::new(exe())
            .args(a)
            .stdin(Stdio::null())
            .output()
            .unwrap()
    };
    // Not confirmed, no terminal to ask on: refused before anything starts.
    let o = run(args(false, &dir.path().join("refused.mcap")));
    assert_clear_failure(
        &o,
        &[
            "not executed on the Panda at standin",
            "--confirm",
            "nothing moved",
        ],
    );
    assert!(!journal.exists(), "a bridge was started");
    // Confirmed: the shim, its bindings and the suction thread over the vacuum gripper,
    // in a bridge process fed by the run's pulse.
    let rec = dir.path().join("confirmed.mcap");
    let o = run(args(true, &rec));
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&journal)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let finished = lines.iter().find(|l| l["what"] == "finished").unwrap();
    assert_eq!(finished["detail"]["steps_done"], 5, "{finished}");
    assert_eq!(finished["detail"]["violations"], 0, "{finished}");
    let summary = std::fs::read_to_string(out.join("summary.txt")).unwrap();
    assert!(summary.contains("franka"), "{summary}");
    let o = dallebot(&["replay", path_str(&rec), "--check"]);
    assert!(o.status.success(), "{}", stderr(&o));
}
