//! `dallebot daemon`: one per machine; runs this machine's nodes of any run a coordinator
//! deploys to it, and reports on each run.

use super::control::{
    Envelope, FromDaemon, ToDaemon, ToNode, daemon_commands_key, daemon_status_key, daemon_token,
    send,
};
use super::launcher::{Launcher, sweep_dead};
use super::placement::domain_id;
use super::{Launch, POLL, TlsPaths, VERSION, setup_err};
use crate::dataflow::Dataflow;
use crate::executor::RunError;
use crossbeam_channel::{Receiver, Sender};
use dallebot_shm::ipc::Domain;
use dallebot_shm::net::{Net, NetConfig};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The runs this daemon serves, each with the channel to its thread.
type Runs = Arc<Mutex<BTreeMap<String, Sender<ToDaemon>>>>;

/// Serves coordinators until `stop` is set.
pub fn daemon(
    machine: &str,
    listen: Vec<String>,
    connect: Vec<String>,
    tls: Option<TlsPaths>,
    exe: PathBuf,
    stop: Arc<AtomicBool>,
) -> Result<(), RunError> {
    // What runs killed outright left on this host.
    sweep_dead();
    let net = Net::open(&NetConfig {
        router: true,
        listen: listen.clone(),
        connect,
        tls: tls.as_ref().map(TlsPaths::to_tls),
        connect_timeout: Duration::from_secs(3),
    })
    .map_err(setup_err)?;
    let commands = net
        .listen(&daemon_commands_key(machine))
        .map_err(setup_err)?;
    // Announced after subscribing: a coordinator that sees the daemon can command it.
    let _token = net.announce(&daemon_token(machine)).map_err(setup_err)?;
    eprintln!(
        "dallebot daemon {VERSION}: machine `{machine}`, listening on {}",
        listen.join(", ")
    );
    let runs: Runs = Arc::default();
    while !stop.load(Ordering::Relaxed) {
        let Ok(Some((_, bytes))) = commands.recv_timeout(POLL) else {
            continue;
        };
        let command = match Envelope::<ToDaemon>::from_bytes(&bytes) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("daemon `{machine}`: ignoring a command: {e}");
                continue;
            }
        };
        let run = command.run;
        match command.body {
            ToDaemon::Deploy { launch, descriptor } => {
                if launch.run != run {
                    eprintln!(
                        "daemon `{machine}`: ignoring a deployment of run `{}` sent as run `{run}`",
                        launch.run
                    );
                    continue;
                }
                deploy(&net, machine, &exe, &runs, *launch, descriptor);
            }
            other => {
                // Commands for runs this daemon does not serve (ended, or never deployed
                // here) are ignored.
                if let Some(tx) = runs.lock().expect("runs").get(&run) {
                    let _ = tx.send(other);
                }
            }
        }
    }
    Ok(())
}

/// Serves one deployed run on a thread of its own and reports how it ended.
fn deploy(net: &Net, machine: &str, exe: &Path, runs: &Runs, launch: Launch, descriptor: String) {
    let (tx, rx) = crossbeam_channel::unbounded();
    runs.lock().expect("runs").insert(launch.run.clone(), tx);
    let net = net.clone();
    let machine = machine.to_owned();
    let exe = exe.to_owned();
    let runs = runs.clone();
    std::thread::spawn(move || {
        let run = launch.run.clone();
        let status = match serve_run(&net, &machine, &exe, launch, &descriptor, rx) {
            Ok(drops) => FromDaemon::Finished { drops },
            Err(e) => FromDaemon::Failed {
                error: e.to_string(),
            },
        };
        let report = Envelope::new(&run, &machine, status);
        let _ = send(&net, &daemon_status_key(&run, &machine), &report);
        runs.lock().expect("runs").remove(&run);
    });
}

fn serve_run(
    net: &Net,
    machine: &str,
    exe: &Path,
    launch: Launch,
    descriptor: &str,
    commands: Receiver<ToDaemon>,
) -> Result<Vec<(String, u64)>, RunError> {
    let result = launch
        .dataflow("the deployed descriptor", descriptor)
        .and_then(|df| run_here(net, machine, exe, &launch, &df, &commands));
    let _ = Domain::remove(&domain_id(&launch.run, Some(machine)));
    result
}

/// Launches this machine's nodes of the run, says when they are ready and runs them when
/// the coordinator says so.
fn run_here(
    net: &Net,
    machine: &str,
    exe: &Path,
    launch: &Launch,
    df: &Dataflow,
    commands: &Receiver<ToDaemon>,
) -> Result<Vec<(String, u64)>, RunError> {
    let run = &launch.run;
    let aborted = || setup_err("aborted by the coordinator");
    let mine: Vec<usize> = (0..df.nodes.len())
        .filter(|&n| launch.placement.machine(df, n) == Some(machine))
        .collect();
    let mut launcher = Launcher::spawn(df, exe, launch, &mine)?;
    launcher.wait_ready()?;
    let ready = Envelope::new(run, machine, FromDaemon::Ready);
    send(net, &daemon_status_key(run, machine), &ready)?;
    loop {
        match commands.recv_timeout(POLL) {
            Ok(ToDaemon::Start) => break,
            Ok(ToDaemon::Abort) => return Err(aborted()),
            _ => {}
        }
    }
    launcher.tell_all(ToNode::Start);
    while !launcher.finished() {
        match commands.try_recv() {
            Ok(ToDaemon::Stop) => launcher.tell_all(ToNode::Stop),
            Ok(ToDaemon::Abort) => return Err(aborted()),
            _ => {}
        }
        launcher.poll(POLL)?;
    }
    Ok(launcher.drops().to_vec())
}
