//! `dallebot arm stop`: every arm bridge of this host brakes to rest (SIGINT, which each
//! bridge takes as an operator's stop), and from any machine of a run, every machine's
//! daemon is asked to do the same on its host, over the control plane with the
//! coordinator's credentials.

use super::auth::{AuthFile, Role};
use super::launch::client_config;
use super::{TlsPaths, setup_err};
use crate::dataflow::Dataflow;
use crate::executor::RunError;
use dallebot_shm::net::Net;
use std::time::{Duration, Instant};

/// Where a daemon takes arm stops for its machine.
pub fn arm_stop_key(machine: &str) -> String {
    format!("dallebot-ctl/{machine}/arm-stop")
}

/// Where a daemon says how many arms it stopped.
pub fn arm_stopped_key(machine: &str) -> String {
    format!("dallebot-status/arm-stop/{machine}")
}

/// What stopping this host's arms did.
#[derive(Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Stopped {
    /// The bridges told to stop (process ids).
    pub stopped: Vec<u32>,
    /// Bridges found that could not be told, and why (another user's, say).
    pub refused: Vec<(u32, String)>,
}

/// Stops every arm bridge of this host (processes of the program `dallebot-bridge`: a
/// dataflow's, or one started by hand) in this network namespace (machines that share a
/// kernel, containers, are told apart by it).
pub fn stop_local_arms() -> Stopped {
    let mut out = Stopped::default();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    let here = std::fs::read_link("/proc/self/ns/net").ok();
    for entry in dir.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if std::fs::read_link(entry.path().join("ns/net")).ok() != here {
            continue;
        }
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let program = cmdline.split(|b| *b == 0).next().unwrap_or_default();
        let name = std::path::Path::new(std::ffi::OsStr::new(
            std::str::from_utf8(program).unwrap_or_default(),
        ))
        .file_name()
        .map(|n| n.to_string_lossy().into_owned());
        if name.as_deref() != Some("dallebot-bridge") {
            continue;
        }
        // SAFETY: a plain kill(2); the bridge brakes on SIGINT.
        if unsafe { libc::kill(pid as i32, libc::SIGINT) } == 0 {
            out.stopped.push(pid);
        } else {
            let why = std::io::Error::last_os_error().to_string();
            out.refused.push((pid, why));
        }
    }
    out
}

/// How long the command waits for each daemon's answer.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(3);

/// Asks the daemon of each of `machines` (of `df`) to stop its host's arms; returns, per
/// machine, what it did or why it could not be asked.
pub fn stop_remote_arms(
    df: &Dataflow,
    machines: &[String],
    tls: Option<&TlsPaths>,
    auth: Option<&AuthFile>,
) -> Vec<(String, Result<Stopped, RunError>)> {
    machines
        .iter()
        .map(|name| {
            let asked = df
                .machines
                .iter()
                .find(|m| &m.name == name)
                .ok_or_else(|| setup_err(format!("the descriptor has no machine `{name}`")))
                .and_then(|m| {
                    let credentials = auth.map(|a| a.credentials(Role::Coordinator));
                    let net =
                        Net::open(&client_config(&m.endpoints, tls, credentials)).map_err(|e| {
                            setup_err(format!(
                                "{e}; is `dallebot daemon --machine {name}` running on {}?",
                                m.endpoints.join(", ")
                            ))
                        })?;
                    ask(&net, name)
                });
            (name.clone(), asked)
        })
        .collect()
}

fn ask(net: &Net, machine: &str) -> Result<Stopped, RunError> {
    let answers = net.listen(&arm_stopped_key(machine)).map_err(setup_err)?;
    net.put(&arm_stop_key(machine), b"stop".to_vec())
        .map_err(setup_err)?;
    let deadline = Instant::now() + ANSWER_TIMEOUT;
    while Instant::now() < deadline {
        if let Ok(Some((_, bytes))) = answers.recv_timeout(Duration::from_millis(50)) {
            return serde_json::from_slice(&bytes)
                .map_err(|e| setup_err(format!("the daemon's answer does not read: {e}")));
        }
    }
    Err(setup_err(format!(
        "machine `{machine}`'s daemon did not answer within {ANSWER_TIMEOUT:?} (its arms may not have been stopped: stop them there with `dallebot arm stop`)"
    )))
}
