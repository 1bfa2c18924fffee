//! The node processes of one machine: started as `dallebot node-process` children that
//! die with their launcher, told to start and stop, and heard until they end.

use super::control::{Envelope, FromNode, ToNode};
use super::{Launch, POLL, READY_TIMEOUT, RunId, setup_err};
use crate::dataflow::Dataflow;
use crate::executor::{Ended, RunError};
use crossbeam_channel::{Receiver, Sender};
use dallebot_shm::ipc::Domain;
use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStderr, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

struct NodeChild {
    id: String,
    child: Child,
    stdin: Option<ChildStdin>,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
    done: bool,
}

impl NodeChild {
    fn tell(&mut self, line: &str) {
        if let Some(stdin) = &mut self.stdin {
            // A node that has exited is reported through its exit status.
            let _ = writeln!(stdin, "{line}").and_then(|_| stdin.flush());
        }
    }

    fn crashed(&mut self) -> RunError {
        let status = self
            .child
            .wait()
            .map(|s| s.to_string())
            .unwrap_or_else(|e| e.to_string());
        let lines = self.stderr_tail.lock().expect("stderr tail");
        RunError::Crashed {
            node: self.id.clone(),
            status,
            stderr: if lines.is_empty() {
                "(nothing)".into()
            } else {
                lines.iter().cloned().collect::<Vec<_>>().join("\n")
            },
        }
    }
}

/// What the launcher heard from node process `k`.
enum Heard {
    /// The node's stdout closed: it has exited, or is about to.
    Closed(usize),
    Said(usize, FromNode),
}

/// The node processes of one machine.
pub struct Launcher {
    run: RunId,
    children: Vec<NodeChild>,
    heard: Receiver<Heard>,
    ended: Ended,
    /// The descriptor and launch files the node processes read, removed with the launcher.
    files: Vec<PathBuf>,
}

impl Launcher {
    /// Starts a node process for each of `nodes`.
    pub fn spawn(
        df: &Dataflow,
        exe: &std::path::Path,
        launch: &Launch,
        nodes: &[usize],
    ) -> Result<Launcher, RunError> {
        let (tx, heard) = crossbeam_channel::unbounded();
        // One launcher per process and run: several machines may share a host.
        let stem = format!("dallebot-{}-{}", launch.run, std::process::id());
        let descriptor = std::env::temp_dir().join(format!("{stem}.yaml"));
        let launch_file = std::env::temp_dir().join(format!("{stem}.json"));
        let mut launcher = Launcher {
            run: launch.run.clone(),
            children: Vec::new(),
            heard,
            ended: Ended::default(),
            files: vec![descriptor.clone(), launch_file.clone()],
        };
        std::fs::write(&descriptor, &df.descriptor_text).map_err(setup_err)?;
        std::fs::write(&launch_file, serde_json::to_string(launch).expect("json"))
            .map_err(setup_err)?;
        for (k, &n) in nodes.iter().enumerate() {
            launcher.children.push(spawn_node(
                df,
                exe,
                &descriptor,
                &launch_file,
                (k, n),
                &launch.run,
                tx.clone(),
            )?);
        }
        Ok(launcher)
    }

    /// Waits until every node is ready.
    pub fn wait_ready(&mut self) -> Result<(), RunError> {
        let mut ready = vec![false; self.children.len()];
        let deadline = Instant::now() + READY_TIMEOUT;
        while !ready.iter().all(|r| *r) {
            match self.heard.recv_timeout(POLL) {
                Ok(Heard::Said(k, FromNode::Ready)) => ready[k] = true,
                Ok(Heard::Said(k, FromNode::Failed { error })) => {
                    self.children[k].done = true;
                    return Err(setup_err(format!(
                        "node `{}`: {error}",
                        self.children[k].id
                    )));
                }
                Ok(Heard::Closed(k)) => return Err(self.children[k].crashed()),
                Ok(Heard::Said(_, FromNode::Done(_))) | Err(_) => {}
            }
            if Instant::now() > deadline {
                let waiting: Vec<&str> = self
                    .children
                    .iter()
                    .zip(&ready)
                    .filter(|(_, r)| !**r)
                    .map(|(c, _)| c.id.as_str())
                    .collect();
                return Err(setup_err(format!(
                    "nodes not ready after {READY_TIMEOUT:?}: {}",
                    waiting.join(", ")
                )));
            }
        }
        Ok(())
    }

    pub fn tell_all(&mut self, what: ToNode) {
        let line = Envelope::new(&self.run, "launcher", what).to_line();
        for c in &mut self.children {
            c.tell(&line);
        }
    }

    pub fn finished(&self) -> bool {
        self.children.iter().all(|c| c.done)
    }

    /// Handles what the nodes said within `timeout`; an error ends the run.
    pub fn poll(&mut self, timeout: Duration) -> Result<(), RunError> {
        match self.heard.recv_timeout(timeout) {
            Ok(Heard::Said(k, FromNode::Done(ended))) => {
                self.children[k].done = true;
                self.ended.extend(ended);
            }
            Ok(Heard::Said(k, FromNode::Failed { error })) => {
                self.children[k].done = true;
                return Err(RunError::Processes(error));
            }
            Ok(Heard::Closed(k)) if !self.children[k].done => {
                return Err(self.children[k].crashed());
            }
            Ok(_) | Err(_) => {}
        }
        Ok(())
    }

    /// What the node processes that ended said: drops and timed work.
    pub fn ended(&self) -> &Ended {
        &self.ended
    }
}

impl Drop for Launcher {
    fn drop(&mut self) {
        for c in &mut self.children {
            if !c.done {
                let _ = c.child.kill();
            }
            let _ = c.child.wait();
        }
        for f in &self.files {
            let _ = std::fs::remove_file(f);
        }
    }
}

fn spawn_node(
    df: &Dataflow,
    exe: &std::path::Path,
    descriptor: &std::path::Path,
    launch: &std::path::Path,
    (k, n): (usize, usize),
    run: &RunId,
    heard: Sender<Heard>,
) -> Result<NodeChild, RunError> {
    let node = &df.nodes[n];
    let mut cmd = Command::new(exe);
    // A node dies with its launcher: no node may outlive its run, even when the daemon is
    // killed outright.
    // SAFETY: prctl is async-signal-safe and touches nothing of the parent.
    unsafe {
        use std::os::unix::process::CommandExt;
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd
        .arg("node-process")
        .arg("--descriptor")
        .arg(descriptor)
        .arg("--launch")
        .arg(launch)
        .arg("--node")
        .arg(&node.id)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| {
            setup_err(format!(
                "cannot start node `{}` ({}): {e}",
                node.id,
                exe.display()
            ))
        })?;
    let stdout = child.stdout.take().expect("piped");
    let stderr = child.stderr.take().expect("piped");
    let stderr_tail = echo_stderr(stderr);
    hear_stdout(stdout, k, (run.clone(), node.id.clone()), heard);
    Ok(NodeChild {
        id: node.id.clone(),
        stdin: child.stdin.take(),
        child,
        stderr_tail,
        done: false,
    })
}

/// Echoes a node's stderr and keeps its last 20 lines, for the report of a crash.
fn echo_stderr(stderr: ChildStderr) -> Arc<Mutex<VecDeque<String>>> {
    let tail = Arc::new(Mutex::new(VecDeque::new()));
    let kept = tail.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{line}");
            let mut t = kept.lock().expect("stderr tail");
            if t.len() == 20 {
                t.pop_front();
            }
            t.push_back(line);
        }
    });
    tail
}

/// Hands what node `k` (node `id` of `run`) says on its stdout to the launcher; passes its
/// other output through.
fn hear_stdout(stdout: ChildStdout, k: usize, (run, id): (RunId, String), heard: Sender<Heard>) {
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let said = match Envelope::<FromNode>::from_line(&line)
                .map(|m| m.and_then(|m| m.expect(&run, &id)))
            {
                None => {
                    println!("{line}");
                    continue;
                }
                Some(Ok(message)) => message.body,
                // A node that cannot be understood has failed.
                Some(Err(e)) => FromNode::Failed {
                    error: format!("node `{id}`: {e}"),
                },
            };
            if heard.send(Heard::Said(k, said)).is_err() {
                return;
            }
        }
        let _ = heard.send(Heard::Closed(k));
    });
}

/// Removes what launchers killed outright left in the temporary folder (their descriptor
/// and launch files name the launcher's process id), and dead runs' shared memory.
pub fn sweep_dead() {
    Domain::sweep_dead();
    let Ok(dir) = std::fs::read_dir(std::env::temp_dir()) else {
        return;
    };
    for entry in dir.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = name.strip_prefix("dallebot-r") else {
            continue;
        };
        let pid = rest
            .rsplit_once('.')
            .and_then(|(stem, _)| stem.rsplit_once('-'))
            .and_then(|(_, pid)| pid.parse::<u32>().ok());
        if let Some(pid) = pid
            && !std::path::Path::new(&format!("/proc/{pid}")).exists()
        {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}
