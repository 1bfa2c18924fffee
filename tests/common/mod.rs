//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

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

/// Runs the `dallebot` binary and also returns its peak resident memory in KiB, from the
/// kernel's accounting of this one child.
#[allow(clippy::zombie_processes)] // reaped by wait4, which std cannot be told of
pub fn dallebot_peak(args: &[&str]) -> (Output, u64) {
    use std::io::Read;
    use std::os::unix::process::ExitStatusExt;
    let mut child = Command::new(env!("CARGO_BIN_EXE_dallebot"))
        .args(args)
        .current_dir(root())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run dallebot");
    // Both pipes are read while it runs: a chatty child never blocks on a full pipe.
    let drain = |mut pipe: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            pipe.read_to_end(&mut bytes).expect("read a pipe");
            bytes
        })
    };
    let out = drain(Box::new(child.stdout.take().unwrap()));
    let err = drain(Box::new(child.stderr.take().unwrap()));
    let pid = child.id() as i32;
    let mut status = 0;
    // SAFETY: a zeroed rusage is valid; wait4 reaps our own child, which std never waits on.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::wait4(pid, &mut status, 0, &mut usage) }, pid);
    let output = Output {
        status: std::process::ExitStatus::from_raw(status),
        stdout: out.join().unwrap(),
        stderr: err.join().unwrap(),
    };
    (output, usage.ru_maxrss as u64)
}

/// A field in KiB of `/proc/<pid>/status` (`pid` may be `self`), e.g. `VmHWM:`.
pub fn status_kib(pid: &str, field: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    line.split_whitespace().nth(1)?.parse().ok()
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
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok()
            && std::net::UdpSocket::bind(("127.0.0.1", port)).is_ok()
        {
            ports.push(port);
        }
    }
    ports
}

/// A CA of its own: its PEM and what signs with it.
fn test_ca() -> (String, rcgen::Issuer<'static, rcgen::KeyPair>) {
    use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair};
    let mut ca = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca.distinguished_name
        .push(DnType::CommonName, "dallebot test CA");
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca_key = KeyPair::generate().unwrap();
    let ca_pem = ca.self_signed(&ca_key).unwrap().pem();
    (ca_pem, Issuer::new(ca, ca_key))
}

/// A certificate for 127.0.0.1 named `common_name`, signed by `issuer`, and its key (PEM).
fn test_leaf(
    issuer: &rcgen::Issuer<'static, rcgen::KeyPair>,
    common_name: &str,
) -> (String, String) {
    use rcgen::{CertificateParams, DnType, ExtendedKeyUsagePurpose, KeyPair};
    let mut leaf = CertificateParams::new(vec!["127.0.0.1".to_owned()]).unwrap();
    leaf.distinguished_name
        .push(DnType::CommonName, common_name);
    leaf.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    let key = KeyPair::generate().unwrap();
    let pem = leaf.signed_by(&key, issuer).unwrap().pem();
    (pem, key.serialize_pem())
}

/// A private file: keys are refused when others can read them.
fn write_private(path: &Path, text: &str) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::write(path, text).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).unwrap();
}

/// A CA and one certificate for 127.0.0.1 signed by it, in `dir`; `mutual` asks for the
/// other side's certificate too.
#[allow(dead_code)]
pub fn certificates(dir: &Path, mutual: bool) -> dallebot::shm::net::Tls {
    let (ca, issuer) = test_ca();
    let (cert, key) = test_leaf(&issuer, "a lab machine");
    let tls = dallebot::shm::net::Tls {
        root_ca: dir.join("ca.pem"),
        certificate: dir.join("machine.pem"),
        private_key: dir.join("machine.key"),
        mutual,
    };
    std::fs::write(&tls.root_ca, ca).unwrap();
    std::fs::write(&tls.certificate, cert).unwrap();
    write_private(&tls.private_key, &key);
    tls
}

/// A `--tls-dir` in `dir`: a CA, and a certificate per role named `dallebot-<role>`.
#[allow(dead_code)]
pub fn role_certificates(dir: &Path) {
    let (ca, issuer) = test_ca();
    std::fs::write(dir.join("ca.pem"), ca).unwrap();
    for role in ["coordinator", "daemon", "node"] {
        let (cert, key) = test_leaf(&issuer, &format!("dallebot-{role}"));
        std::fs::write(dir.join(format!("{role}.pem")), cert).unwrap();
        write_private(&dir.join(format!("{role}.key")), &key);
    }
}

/// Whether the tests run as root (network namespaces need it; CI runs as root).
pub fn is_root() -> bool {
    std::fs::read_to_string("/proc/self/status").is_ok_and(|s| {
        s.lines()
            .any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(1) == Some("0"))
    })
}

/// Network namespaces `dbt-<host>-<tag>` on veth links to a switch namespace's bridge,
/// host k at 10.231.<subnet>.k; removed when dropped.
pub struct Netns {
    names: Vec<String>,
}

impl Netns {
    pub fn ip(args: &[&str]) -> bool {
        Command::new("ip")
            .args(args)
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    }

    pub fn create(tag: &str, subnet: u8, hosts: &[&str]) -> Option<Netns> {
        let sw = format!("dbt-sw-{tag}");
        let mut ns = Netns {
            names: vec![sw.clone()],
        };
        if !Self::ip(&["netns", "add", &sw]) {
            return None;
        }
        let ok = Self::ip(&["-n", &sw, "link", "add", "br0", "type", "bridge"])
            && Self::ip(&["-n", &sw, "link", "set", "br0", "up"]);
        if !ok {
            return None;
        }
        for (k, h) in hosts.iter().enumerate() {
            let name = format!("dbt-{h}-{tag}");
            let (inner, outer) = (format!("v{h}{tag}"), format!("s{h}{tag}"));
            let addr = format!("10.231.{subnet}.{}/24", k + 1);
            let ok = Self::ip(&["netns", "add", &name])
                && {
                    ns.names.push(name.clone());
                    true
                }
                && Self::ip(&[
                    "link", "add", &inner, "type", "veth", "peer", "name", &outer,
                ])
                && Self::ip(&["link", "set", &inner, "netns", &name])
                && Self::ip(&["link", "set", &outer, "netns", &sw])
                && Self::ip(&["-n", &sw, "link", "set", &outer, "master", "br0", "up"])
                && Self::ip(&["-n", &name, "addr", "add", &addr, "dev", &inner])
                && Self::ip(&["-n", &name, "link", "set", &inner, "up"])
                && Self::ip(&["-n", &name, "link", "set", "lo", "up"]);
            if !ok {
                return None;
            }
        }
        Some(ns)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for n in &self.names {
            Self::ip(&["netns", "del", n]);
        }
    }
}

/// Processes that are killed when the test ends, however it ends.
pub struct Daemons(pub Vec<Child>);

impl Drop for Daemons {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}
