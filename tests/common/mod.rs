//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn example() -> PathBuf {
    root().join("examples/basics.yaml")
}

/// Runs the `dallebot` binary; never through a shell.
pub fn dallebot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dallebot"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("run dallebot")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn path_str(p: &Path) -> &str {
    p.to_str().expect("test paths are UTF-8")
}

/// Asserts a failure that a user can act on: non-zero exit, no panic, and the message parts.
pub fn assert_clear_failure(o: &Output, parts: &[&str]) {
    let err = stderr(o);
    assert!(!o.status.success(), "expected failure, got success: {err}");
    assert!(!err.contains("panicked"), "panicked: {err}");
    for p in parts {
        assert!(err.contains(p), "missing `{p}` in:\n{err}");
    }
}

/// A child of `parent` whose command line contains `needle` (NUL-separated arguments).
pub fn find_process(needle: &str, parent: u32) -> Option<u32> {
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        let ppid = stat
            .rsplit(')')
            .next()?
            .split_whitespace()
            .nth(1)?
            .parse::<u32>()
            .ok()?;
        if ppid == parent && String::from_utf8_lossy(&cmdline).contains(needle) {
            return Some(pid);
        }
    }
    None
}

/// The run id of a node process, from its launch file `dallebot-<run>-<pid>.json`.
pub fn run_of(node_pid: u32) -> String {
    let cmdline =
        String::from_utf8(std::fs::read(format!("/proc/{node_pid}/cmdline")).unwrap()).unwrap();
    let launch = cmdline
        .split('\0')
        .skip_while(|a| *a != "--launch")
        .nth(1)
        .unwrap()
        .to_owned();
    let file_name = Path::new(&launch)
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned();
    file_name
        .strip_prefix("dallebot-")
        .unwrap()
        .rsplit_once('-')
        .unwrap()
        .0
        .to_owned()
}

/// `n` loopback ports nobody listens on, each handed out once per test process. They lie
/// below the kernel's ephemeral range (32768 on), where an outgoing connection could take
/// a port between choosing it and a daemon binding it; each process starts at a block of
/// its own so that test binaries running at once rarely meet.
#[allow(dead_code)]
pub fn free_ports(n: usize) -> Vec<u16> {
    use std::sync::atomic::{AtomicU16, Ordering};
    static NEXT: AtomicU16 = AtomicU16::new(0);
    let base = 20000 + (std::process::id() % 300) as u16 * 40;
    let mut ports = Vec::new();
    while ports.len() < n {
        let port = base + NEXT.fetch_add(1, Ordering::Relaxed) % 12000;
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            ports.push(port);
        }
    }
    ports
}
