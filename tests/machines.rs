//! Several machines: daemons joined by zenoh, first on loopback, then as three network
//! namespaces joined by a bridge (root only, as in CI). Killing the middle daemon is
//! reported naming its machine within two seconds.

mod common;
use common::*;
use dallebot::dataflow::Dataflow;
use dallebot::executor::{self, RunOptions};
use std::os::unix::fs::PermissionsExt;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_dallebot")
}

/// The example graph spread over machines a (sources), b (arithmetic), c (the loop, sink).
fn three_machine_descriptor(endpoints: [&str; 3], ticks: u32, period: &str) -> String {
    let text = std::fs::read_to_string(example())
        .unwrap()
        .replace("count: 20", &format!("count: {ticks}"))
        .replace("period: 10ms", &format!("period: {period}"));
    let mut out = String::new();
    for line in text.lines() {
        out.push_str(line);
        out.push('\n');
        if line == "seed: 7" {
            out.push_str("machines:\n");
            for (m, ep) in ["a", "b", "c"].iter().zip(endpoints) {
                out.push_str(&format!("  - name: {m}\n    endpoints: [tcp/{ep}]\n"));
            }
        }
        if let Some(id) = line.strip_prefix("  - id: ") {
            let machine = match id {
                "tick" | "gain" => "a",
                "square" | "scale" | "sum" => "b",
                _ => "c",
            };
            out.push_str(&format!("    machine: {machine}\n"));
        }
    }
    out
}

/// A daemon on loopback for each of machines a, b and c of `file`.
fn loopback_daemons(file: &std::path::Path) -> Daemons {
    daemons(file, None, &[])
}

/// `text` as `three.yaml` in a temporary folder of its own.
fn descriptor_file(text: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("three.yaml");
    std::fs::write(&file, text).unwrap();
    (dir, file)
}

fn recorded_digest(recording: &str) -> String {
    let o = dallebot(&["inspect", recording, "--json"]);
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    j["digest"].as_str().unwrap().to_owned()
}

/// Runs `file` (whose text is `text`) on the daemons, recorded, and compares digests.
fn assert_run_gives_the_in_process_digest(file: &std::path::Path, text: &str) {
    let rec = file.with_extension("mcap");
    let o = dallebot(&["run", path_str(file), "--fast", "--record", path_str(&rec)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("is left out"), "{}", stderr(&o));
    assert_eq!(recorded_digest(path_str(&rec)), in_process_digest(text));
    // Every machine's nodes were timed, and their timing reached the recording.
    let df = Dataflow::from_text("three.yaml", text, &dallebot::registry(), &[]).unwrap();
    let timing = dallebot::record::Recording::open(&rec)
        .unwrap()
        .timing
        .unwrap();
    let timed: Vec<String> = timing.totals().into_iter().map(|t| t.node).collect();
    for node in &df.nodes {
        assert!(timed.contains(&node.id), "`{}` untimed: {timed:?}", node.id);
    }
}

fn in_process_digest(text: &str) -> String {
    let df = Dataflow::from_text("three.yaml", text, &dallebot::registry(), &[]).unwrap();
    executor::run(&df, RunOptions::default(), None)
        .unwrap()
        .digest
}

#[test]
fn three_machines_on_loopback_give_the_in_process_digest() {
    let eps = endpoints();
    let text = three_machine_descriptor([&eps[0], &eps[1], &eps[2]], 20, "10ms");
    let (_dir, file) = descriptor_file(&text);
    let _daemons = loopback_daemons(&file);
    assert_run_gives_the_in_process_digest(&file, &text);
}

#[test]
fn three_machines_over_quic_with_mutual_tls_give_the_in_process_digest() {
    let _one = one_at_a_time();
    let eps = endpoints();
    let text = quic_descriptor(&eps, 20, "10ms");
    let (dir, file) = descriptor_file(&text);
    let tls = certificates(dir.path(), true);
    let flags = [
        "--tls-ca",
        path_str(&tls.root_ca),
        "--tls-cert",
        path_str(&tls.certificate),
        "--tls-key",
        path_str(&tls.private_key),
        "--mtls",
    ];
    let _daemons = daemons(&file, None, &flags);
    let stranger_dir = dir.path().join("stranger");
    std::fs::create_dir(&stranger_dir).unwrap();
    let stranger = certificates(&stranger_dir, true);
    // Each daemon answers a client with the lab's certificate, and only such a client.
    for ep in &eps {
        let client = |tls| quic_client(ep, tls);
        let deadline = Instant::now() + Duration::from_secs(20);
        while client(Some(tls.clone())).is_err() {
            assert!(Instant::now() < deadline, "no daemon answers on quic/{ep}");
        }
        assert!(
            client(Some(stranger.clone())).is_err(),
            "a certificate of another CA got in"
        );
    }
    let rec = dir.path().join("quic.mcap");
    let mut args = vec!["run", path_str(&file), "--fast", "--record", path_str(&rec)];
    args.extend(flags);
    let o = dallebot(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(recorded_digest(path_str(&rec)), in_process_digest(&text));
}

#[test]
fn a_missing_daemon_is_named() {
    let eps = endpoints();
    let text = three_machine_descriptor([&eps[0], &eps[1], &eps[2]], 3, "10ms");
    let (_dir, file) = descriptor_file(&text);
    // Only machine a has a daemon.
    let _daemons = Daemons(vec![
        Command::new(exe())
            .args(["daemon", "--machine", "a", "--descriptor", path_str(&file)])
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    ]);
    let o = dallebot(&["run", path_str(&file), "--fast"]);
    assert_clear_failure(
        &o,
        &[
            "is `dallebot daemon --machine b` running and listening on",
            &format!("tcp/{}", eps[1]),
        ],
    );
    // And with no daemon at all, the coordinator cannot even connect.
    let lonely = three_machine_descriptor(["127.0.0.1:9", "127.0.0.1:9", "127.0.0.1:9"], 3, "10ms");
    std::fs::write(&file, lonely).unwrap();
    let o = dallebot(&["run", path_str(&file), "--fast"]);
    assert_clear_failure(
        &o,
        &["is `dallebot daemon --machine a` running and listening on tcp/127.0.0.1:9?"],
    );
}

#[test]
fn ctrl_c_stops_every_node_on_every_machine_and_cleans_shared_memory() {
    let eps = endpoints();
    // Paced: 200 ticks of 50 ms would run for ten seconds.
    let text = three_machine_descriptor([&eps[0], &eps[1], &eps[2]], 200, "50ms");
    let (_dir, file) = descriptor_file(&text);
    let daemons = loopback_daemons(&file);
    let run = Command::new(exe())
        .args(["run", path_str(&file)])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let nodes: Vec<u32> = loop {
        let found: Vec<u32> = daemons
            .0
            .iter()
            .filter_map(|d| find_process("node-process", d.id()))
            .collect();
        if found.len() == 3 {
            break found;
        }
        assert!(
            Instant::now() < deadline,
            "nodes did not start on all machines"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let run_id = run_of(nodes[0]);
    std::thread::sleep(Duration::from_secs(1));
    let interrupted = Instant::now();
    // SAFETY: sends a signal to our own child.
    assert_eq!(unsafe { libc::kill(run.id() as i32, libc::SIGINT) }, 0);
    let out = run.wait_with_output().unwrap();
    let took = interrupted.elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("stopping"), "{err}");
    assert!(
        took < Duration::from_secs(5),
        "stopped after {took:?}: {err}"
    );
    let deadline = Instant::now() + Duration::from_secs(3);
    while nodes
        .iter()
        .any(|p| std::path::Path::new(&format!("/proc/{p}/cmdline")).exists())
    {
        assert!(Instant::now() < deadline, "node processes outlived Ctrl-C");
        std::thread::sleep(Duration::from_millis(50));
    }
    for m in ["a", "b", "c"] {
        let left = dallebot::shm::ipc::Domain::leftovers(&format!("{run_id}{m}"));
        assert!(left.is_empty(), "machine {m} left {left:?}");
    }
}

/// Three network namespaces on a bridge (in a fourth), removed when dropped.
fn in_ns(ns: &str, args: &[&str]) -> Command {
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns, exe()]).args(args);
    c
}

#[test]
fn three_network_namespaces_and_a_killed_daemon() {
    let is_root = is_root();
    let tag = format!("{}", std::process::id() % 10000);
    let subnet = (std::process::id() % 200) as u8 + 20;
    // Orphans of the daemon killed below become this process's children, to be reaped.
    // SAFETY: prctl only changes this process's own attribute.
    unsafe { libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1) };
    let Some(netns) = (if is_root {
        Netns::create(&tag, subnet, &["a", "b", "c"])
    } else {
        None
    }) else {
        assert!(
            std::env::var("CI").is_err(),
            "CI runs as root and must be able to create network namespaces"
        );
        eprintln!(
            "SKIPPED: creating network namespaces needs root and iproute2; run the suite as root (CI does) to test three machines on veth links"
        );
        return;
    };
    let ips: Vec<String> = (1..=3)
        .map(|k| format!("10.231.{subnet}.{k}:7447"))
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("three.yaml");
    let ns = |h: &str| format!("dbt-{h}-{tag}");
    let daemons = |text: &str| {
        std::fs::write(&file, text).unwrap();
        Daemons(
            ["a", "b", "c"]
                .iter()
                .map(|m| {
                    in_ns(
                        &ns(m),
                        // The namespaces' addresses are not loopback: without
                        // certificates the daemon must be told that this is on purpose.
                        &[
                            "daemon",
                            "--machine",
                            m,
                            "--descriptor",
                            path_str(&file),
                            "--insecure",
                        ],
                    )
                    .stderr(Stdio::null())
                    .spawn()
                    .unwrap()
                })
                .collect(),
        )
    };

    // The same digest across three namespaces as in-process.
    let text = three_machine_descriptor([&ips[0], &ips[1], &ips[2]], 20, "10ms");
    let d = daemons(&text);
    let o = in_ns(
        &ns("a"),
        &[
            "run",
            path_str(&file),
            "--fast",
            "--record",
            path_str(&dir.path().join("n.mcap")),
        ],
    )
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        recorded_digest(path_str(&dir.path().join("n.mcap"))),
        in_process_digest(&text)
    );
    drop(d);

    // A long paced run; the middle machine's daemon dies.
    let text = three_machine_descriptor([&ips[0], &ips[1], &ips[2]], 200, "50ms");
    let mut d = daemons(&text);
    std::thread::sleep(Duration::from_millis(500));
    let run = in_ns(&ns("a"), &["run", path_str(&file)])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let killed = Instant::now();
    d.0[1].kill().unwrap();
    let out = run.wait_with_output().unwrap();
    let took = killed.elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("machine `b` stopped answering"), "{err}");
    assert!(took < Duration::from_secs(2), "reported after {took:?}");
    drop(d);
    drop(netns);

    // Nothing of this test is left: no namespace, no process, no shared memory.
    while unsafe { libc::waitpid(-1, std::ptr::null_mut(), libc::WNOHANG) } > 0 {}
    dallebot::process::sweep_dead();
    let ns = Command::new("ip").args(["netns", "list"]).output().unwrap();
    assert!(!String::from_utf8_lossy(&ns.stdout).contains(&format!("-{tag}")));
    let ours = std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| std::fs::read(e.path().join("cmdline")).ok())
        .filter(|c| String::from_utf8_lossy(c).contains(path_str(&file)))
        .count();
    assert_eq!(ours, 0, "processes of this test are still running");
}

// What a hostile peer on the LAN, a dead coordinator or a dead daemon can and cannot do.
// These tests start three daemons each and assert bounds of two seconds: one at a time.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// Three loopback endpoints for test `k` of this group.
fn endpoints() -> Vec<String> {
    free_ports(3)
        .into_iter()
        .map(|port| format!("127.0.0.1:{port}"))
        .collect()
}

/// Daemons for a, b and c of `file` with `extra` arguments, machine a's stderr kept in
/// `a_log`.
fn daemons_logging(file: &std::path::Path, a_log: &std::path::Path, extra: &[&str]) -> Daemons {
    daemons(file, Some(a_log), extra)
}

/// Daemons for a, b and c of `file`, once each listens: a coordinator started on a loaded
/// machine before a daemon listens would rightly give up on it after its connect timeout.
fn daemons(file: &std::path::Path, a_log: Option<&std::path::Path>, extra: &[&str]) -> Daemons {
    let daemons = Daemons(
        ["a", "b", "c"]
            .iter()
            .map(|m| {
                let err = match a_log {
                    Some(log) if *m == "a" => Stdio::from(std::fs::File::create(log).unwrap()),
                    _ => Stdio::null(),
                };
                Command::new(exe())
                    .args(["daemon", "--machine", m, "--descriptor", path_str(file)])
                    .args(extra)
                    .stderr(err)
                    .spawn()
                    .unwrap()
            })
            .collect(),
    );
    let text = std::fs::read_to_string(file).unwrap();
    for part in text.split("tcp/127.0.0.1:").skip(1) {
        let port: String = part.chars().take_while(char::is_ascii_digit).collect();
        let deadline = Instant::now() + Duration::from_secs(20);
        while std::net::TcpStream::connect(("127.0.0.1", port.parse::<u16>().unwrap())).is_err() {
            assert!(
                Instant::now() < deadline,
                "no daemon listens on port {port}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    daemons
}

/// A zenoh client of machine a's daemon without credentials, as any peer on the LAN.
fn peer(endpoint: &str) -> dallebot::shm::net::Net {
    peer_as(endpoint, None).unwrap()
}

/// A zenoh client of a daemon proving `user` and `password`, if given.
fn peer_as(
    endpoint: &str,
    user: Option<(&str, &str)>,
) -> Result<dallebot::shm::net::Net, dallebot::shm::net::NetError> {
    dallebot::shm::net::Net::open(&dallebot::shm::net::NetConfig {
        router: false,
        listen: vec![],
        connect: vec![format!("tcp/{endpoint}")],
        tls: None,
        connect_timeout: Duration::from_secs(3),
        auth: user.map(|(user, password)| dallebot::shm::net::Credentials {
            user: user.into(),
            password: password.into(),
            dictionary: None,
        }),
        ..Default::default()
    })
}

/// [`three_machine_descriptor`] with `quic/` endpoints.
fn quic_descriptor(eps: &[String], ticks: u32, period: &str) -> String {
    three_machine_descriptor([&eps[0], &eps[1], &eps[2]], ticks, period).replace("[tcp/", "[quic/")
}

/// A zenoh client of the daemon at `quic/{endpoint}` presenting `tls`.
fn quic_client(
    endpoint: &str,
    tls: Option<dallebot::shm::net::Tls>,
) -> Result<dallebot::shm::net::Net, dallebot::shm::net::NetError> {
    dallebot::shm::net::Net::open(&dallebot::shm::net::NetConfig {
        connect: vec![format!("quic/{endpoint}")],
        tls,
        connect_timeout: Duration::from_secs(3),
        ..Default::default()
    })
}

/// A paced run of `file` half a second into its run: the coordinator, a node process per
/// daemon and the run id.
fn started(file: &std::path::Path, daemons: &Daemons) -> (Child, Vec<u32>, String) {
    let run = Command::new(exe())
        .args(["run", path_str(file)])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let nodes = nodes_of(daemons);
    let run_id = run_of(nodes[0]);
    std::thread::sleep(Duration::from_millis(500));
    (run, nodes, run_id)
}

/// The node processes of a run, one per daemon, once every machine has one.
fn nodes_of(daemons: &Daemons) -> Vec<u32> {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let found: Vec<u32> = daemons
            .0
            .iter()
            .filter_map(|d| find_process("node-process", d.id()))
            .collect();
        if found.len() == daemons.0.len() {
            return found;
        }
        assert!(Instant::now() < deadline, "nodes did not start everywhere");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Whether process `pid` still runs (a zombie has ended: another test of this binary may
/// have made this process the subreaper that has not reaped it yet).
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit(')')
            .next()
            .and_then(|r| r.split_whitespace().next())
            != Some("Z")
    })
}

fn wait_gone(pids: &[u32], within: Duration, what: &str) {
    let deadline = Instant::now() + within;
    while pids.iter().any(|&p| running(p)) {
        assert!(Instant::now() < deadline, "{what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until no shared memory of `run` is left on `machines` (one host here).
fn wait_no_shared_memory(run: &str, machines: &[&str], within: Duration) {
    let deadline = Instant::now() + within;
    loop {
        let left: Vec<_> = machines
            .iter()
            .flat_map(|m| dallebot::shm::ipc::Domain::leftovers(&format!("{run}{m}")))
            .collect();
        if left.is_empty() {
            return;
        }
        assert!(Instant::now() < deadline, "left after {within:?}: {left:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A deployment of `text` to machine a (reached at `a_router`) as the coordinator would send it,
/// written by hand as a peer would.
fn deploy_message(run: &str, a_router: &str, text: &str) -> serde_json::Value {
    let launch = serde_json::json!({
        "run": run, "name": "three", "seed": 7, "overrides": [], "fast": true,
        "placement": {"coordinator": "a"}, "router": [a_router],
    });
    serde_json::json!({
        "protocol": dallebot::process::control::PROTOCOL, "run": run, "sender": "coordinator",
        "body": {"kind": "deploy", "launch": launch, "descriptor": text},
    })
}

fn wait_for_log(log: &std::path::Path, needle: &str) -> String {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if text.contains(needle) || Instant::now() > deadline {
            return text;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn commands_that_do_not_validate_are_refused_and_touch_nothing() {
    let _one = one_at_a_time();
    let eps = endpoints();
    let text = three_machine_descriptor([&eps[0], &eps[1], &eps[2]], 20, "10ms");
    let (dir, file) = descriptor_file(&text);
    let log = dir.path().join("a.log");
    let _daemons = daemons_logging(&file, &log, &[]);
    // What the old daemon removed: `<root>/<run id><machine>` with the run id unchecked.
    let victim = dir.path().join("victim_a");
    std::fs::create_dir(&victim).unwrap();
    std::fs::write(victim.join("keep.txt"), "mine").unwrap();
    let traversal = format!("../../..{}/victim_", dir.path().display());
    let peer = peer(&eps[0]);
    // The daemon has subscribed once its token is seen; then the peer's puts reach it.
    peer.wait_alive("dallebot-daemon/a/*", 1, Duration::from_secs(10))
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let deploy = |run: &str| {
        deploy_message(run, &format!("tcp/{}", eps[0]), &text)
            .to_string()
            .into_bytes()
    };
    let std_run = "r00000000000000aa";
    let without_coordinator = deploy_message(std_run, &format!("tcp/{}", eps[0]), &text);
    let mut as_a_daemon = without_coordinator.clone();
    as_a_daemon["sender"] = "b".into();
    for (key, bytes) in [
        ("dallebot-ctl/a/x".to_owned(), deploy(&traversal)),
        (
            format!("dallebot-ctl/a/{std_run}"),
            b"\x00\xffnot json".to_vec(),
        ),
        (
            "dallebot-ctl/a/r00000000000000bb".to_owned(),
            without_coordinator.to_string().into_bytes(),
        ),
        (
            format!("dallebot-ctl/a/{std_run}"),
            as_a_daemon.to_string().into_bytes(),
        ),
        (
            format!("dallebot-ctl/a/{std_run}"),
            without_coordinator.to_string().into_bytes(),
        ),
    ] {
        peer.put(&key, bytes).unwrap();
    }
    let said = wait_for_log(&log, "no coordinator of this run");
    for reason in [
        "is not a run id",
        "a malformed control message",
        "on another run's key",
        "says it is from `b`",
        "no coordinator of this run",
    ] {
        assert!(said.contains(reason), "`{reason}` in:\n{said}");
    }
    assert_eq!(
        std::fs::read_to_string(victim.join("keep.txt")).unwrap(),
        "mine"
    );
    // The daemons serve the next legitimate run as if nothing had happened.
    assert_run_gives_the_in_process_digest(&file, &text);
}

#[test]
fn injected_and_replayed_stream_data_fail_the_run_naming_the_stream() {
    let _one = one_at_a_time();
    let eps = endpoints();
    let text = three_machine_descriptor([&eps[0], &eps[1], &eps[2]], 200, "20ms");
    let (_dir, file) = descriptor_file(&text);
    let _daemons = loopback_daemons(&file);
    let peer = peer(&eps[0]);
    let sniffer = peer.listen("dallebot/*/tick/n").unwrap();
    for attack in ["garbage", "replay"] {
        let run = Command::new(exe())
            .args(["run", path_str(&file)])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // A message of this run on its way from machine a to b, seen by the peer.
        let (key, bytes) = loop {
            if let Some(sample) = sniffer.recv_timeout(Duration::from_secs(20)).unwrap() {
                break sample;
            }
        };
        let forged = match attack {
            "garbage" => b"not a frame of this stream".to_vec(),
            _ => bytes,
        };
        peer.put(&key, forged).unwrap();
        let out = run.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{attack}: {err}");
        let reason = match attack {
            "garbage" => "too few for a header",
            _ => "a duplicate, a replay or another sender's",
        };
        for part in ["stream `tick/n`", "refused from the network", reason] {
            assert!(err.contains(part), "{attack}: `{part}` in:\n{err}");
        }
        while sniffer.recv_timeout(Duration::ZERO).unwrap().is_some() {}
    }
}

#[test]
fn two_runs_of_one_descriptor_at_once_each_give_the_digest_of_one() {
    let _one = one_at_a_time();
    let eps = endpoints();
    let text = three_machine_descriptor([&eps[0], &eps[1], &eps[2]], 20, "10ms");
    let (dir, file) = descriptor_file(&text);
    let _daemons = loopback_daemons(&file);
    let runs: Vec<_> = ["one", "two"]
        .iter()
        .map(|name| {
            let rec = dir.path().join(format!("{name}.mcap"));
            let child = Command::new(exe())
                .args(["run", path_str(&file), "--fast", "--record", path_str(&rec)])
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            (rec, child)
        })
        .collect();
    let expected = in_process_digest(&text);
    for (rec, child) in runs {
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(recorded_digest(path_str(&rec)), expected);
    }
}

#[test]
fn a_killed_coordinator_leaves_no_node_and_no_shared_memory() {
    let _one = one_at_a_time();
    let eps = endpoints();
    let text = three_machine_descriptor([&eps[0], &eps[1], &eps[2]], 200, "50ms");
    let (_dir, file) = descriptor_file(&text);
    let daemons = loopback_daemons(&file);
    let (mut run, nodes, run_id) = started(&file, &daemons);
    run.kill().unwrap();
    run.wait().unwrap();
    wait_gone(
        &nodes,
        Duration::from_secs(2),
        "node processes outlived their coordinator by 2 s",
    );
    wait_no_shared_memory(&run_id, &["a", "b", "c"], Duration::from_millis(500));
}

#[test]
fn the_coordinators_own_daemon_killed_is_reported_and_the_next_run_is_right() {
    let _one = one_at_a_time();
    let eps = endpoints();
    let text = three_machine_descriptor([&eps[0], &eps[1], &eps[2]], 200, "50ms");
    let (_dir, file) = descriptor_file(&text);
    let mut daemons = loopback_daemons(&file);
    let (run, nodes, run_id) = started(&file, &daemons);
    let killed = Instant::now();
    daemons.0[0].kill().unwrap();
    daemons.0[0].wait().unwrap();
    let out = run.wait_with_output().unwrap();
    let took = killed.elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("machine `a`"), "{err}");
    assert!(
        took < Duration::from_secs(2),
        "reported after {took:?}: {err}"
    );
    wait_gone(
        &nodes,
        Duration::from_secs(2),
        "node processes outlived the run by 2 s",
    );
    wait_no_shared_memory(&run_id, &["b", "c"], Duration::from_millis(500));
    // Machine a back: the next run is whole, nothing of the dead one joins it.
    daemons.0[0] = Command::new(exe())
        .args(["daemon", "--machine", "a", "--descriptor", path_str(&file)])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Back once its router has joined the other two again.
    let back = peer(&eps[0]);
    if back
        .wait_alive("dallebot-daemon/*/*", 3, Duration::from_secs(20))
        .is_err()
    {
        let seen = back.alive("dallebot-daemon/**", Duration::from_secs(1));
        panic!("the restarted daemon does not see all three: {seen:?}");
    }
    let short = three_machine_descriptor([&eps[0], &eps[1], &eps[2]], 20, "10ms");
    std::fs::write(&file, &short).unwrap();
    assert_run_gives_the_in_process_digest(&file, &short);
}

#[test]
fn a_daemon_on_the_network_without_authentication_is_refused() {
    let o = dallebot(&["daemon", "--machine", "a", "--listen", "tcp/0.0.0.0:7"]);
    assert_clear_failure(
        &o,
        &[
            "refusing to listen on tcp/0.0.0.0:7 without authentication",
            "--mtls",
            "--insecure",
        ],
    );
}

#[test]
fn with_the_lab_password_file_strangers_cannot_connect_and_roles_keep_to_their_keys() {
    let _one = one_at_a_time();
    let eps = endpoints();
    let text = three_machine_descriptor([&eps[0], &eps[1], &eps[2]], 100, "20ms");
    let (dir, file) = descriptor_file(&text);
    let auth = dir.path().join("lab.auth");
    std::fs::write(&auth, "coordinator:c-7f3a\ndaemon:d-91bc\nnode:n-22e0\n").unwrap();
    std::fs::set_permissions(&auth, std::fs::Permissions::from_mode(0o600)).unwrap();
    let log = dir.path().join("a.log");
    let flags = ["--auth", path_str(&auth)];
    let _daemons = daemons_logging(&file, &log, &flags);
    wait_for_log(&log, "listening on");
    // No password, a wrong one, a user that is not a role: no session at all.
    for user in [
        None,
        Some(("coordinator", "guess")),
        Some(("root", "c-7f3a")),
    ] {
        assert!(peer_as(&eps[0], user).is_err(), "{user:?} connected");
    }
    let password = |role: &str| match role {
        "coordinator" => "c-7f3a",
        "daemon" => "d-91bc",
        _ => "n-22e0",
    };
    let as_role = |role: &str| peer_as(&eps[0], Some((role, password(role)))).unwrap();
    let router = format!("tcp/{}", eps[0]);
    roles_keep_to_their_keys(&text, &router, &file, &log, &flags, &as_role);
}

#[test]
fn with_role_certificates_strangers_cannot_connect_and_roles_keep_to_their_keys() {
    let _one = one_at_a_time();
    let eps = endpoints();
    let text = quic_descriptor(&eps, 100, "20ms");
    let (dir, file) = descriptor_file(&text);
    let lab = dir.path().join("lab");
    let stranger = dir.path().join("stranger");
    for d in [&lab, &stranger] {
        std::fs::create_dir(d).unwrap();
    }
    role_certificates(&lab);
    let log = dir.path().join("a.log");
    let flags = ["--tls-dir", path_str(&lab)];
    let _daemons = daemons_logging(&file, &log, &flags);
    wait_for_log(&log, "listening on");
    let client = |tls| quic_client(&eps[0], tls);
    // A certificate of another CA: no session.
    assert!(client(Some(certificates(&stranger, true))).is_err());
    let as_role = |role: &str| {
        let role = match role {
            "coordinator" => dallebot::process::Role::Coordinator,
            "daemon" => dallebot::process::Role::Daemon,
            _ => dallebot::process::Role::Node,
        };
        let tls = dallebot::process::role_tls(&lab, role).unwrap();
        client(Some(tls.to_tls())).unwrap()
    };
    let router = format!("quic/{}", eps[0]);
    roles_keep_to_their_keys(&text, &router, &file, &log, &flags, &as_role);
}

/// With the daemons of `file` proving roles by `flags` (machine a at `router`, logging
/// to `log`), and `as_role` a client of machine a with a role's credentials: a daemon's
/// and a node's cannot command a daemon, the coordinator's can (the deployment is then
/// refused by the daemon itself: it has no coordinator); during a legitimate run, a
/// holder of a daemon's forges a stop and an abort for every machine and a failed status,
/// and the run goes on to its end, whole.
fn roles_keep_to_their_keys(
    text: &str,
    router: &str,
    file: &std::path::Path,
    log: &std::path::Path,
    flags: &[&str],
    as_role: &dyn Fn(&str) -> dallebot::shm::net::Net,
) {
    let deploy = |run: &str| deploy_message(run, router, text).to_string().into_bytes();
    // Each peer stays until the daemon has spoken: a session closed right after a put
    // can drop it unsent (QUIC does).
    let mut peers = Vec::new();
    for (role, run) in [
        ("daemon", "r00000000000000d1"),
        ("node", "r00000000000000d2"),
        ("coordinator", "r00000000000000d3"),
    ] {
        let p = as_role(role);
        std::thread::sleep(Duration::from_millis(300));
        p.put(&format!("dallebot-ctl/a/{run}"), deploy(run))
            .unwrap();
        peers.push(p);
    }
    let said = wait_for_log(log, "r00000000000000d3");
    drop(peers);
    assert!(
        said.contains("run `r00000000000000d3`: no coordinator"),
        "{said}"
    );
    assert!(!said.contains("d1") && !said.contains("d2"), "{said}");

    let rec = file.with_extension("mcap");
    let run = Command::new(exe())
        .args(["run", path_str(file), "--record", path_str(&rec)])
        .args(flags)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let forger = as_role("daemon");
    let sniffer = forger.listen("dallebot/*/tick/n").unwrap();
    let (key, _) = loop {
        if let Some(sample) = sniffer.recv_timeout(Duration::from_secs(20)).unwrap() {
            break sample;
        }
    };
    let run_id = key.split('/').nth(1).unwrap().to_owned();
    let command = |kind: &str| {
        serde_json::json!({"protocol": dallebot::process::control::PROTOCOL, "run": run_id, "sender": "coordinator", "body": {"kind": kind}})
            .to_string()
            .into_bytes()
    };
    for m in ["a", "b", "c"] {
        for kind in ["stop", "abort"] {
            forger
                .put(&format!("dallebot-ctl/{m}/{run_id}"), command(kind))
                .unwrap();
        }
    }
    let failed = serde_json::json!({"protocol": dallebot::process::control::PROTOCOL, "run": run_id, "sender": "b",
        "body": {"kind": "failed", "error": "forged"}});
    forger
        .put(
            &format!("dallebot-status/{run_id}/b"),
            failed.to_string().into_bytes(),
        )
        .unwrap();
    let out = run.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert_eq!(recorded_digest(path_str(&rec)), in_process_digest(text));
}
