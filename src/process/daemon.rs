//! `dallebot daemon`: one per machine; runs this machine's nodes of any run a coordinator
//! deploys to it, and reports on each run. Every command is checked before it is used: its
//! run id (typed, so never a path), that it comes on its run's key and from the
//! coordinator, and a deployment as a whole like a descriptor. A run whose coordinator
//! goes away (its liveliness token is gone) is stopped here, nodes and shared memory.

use super::arm_stop::{arm_stop_key, arm_stopped_key, stop_local_arms};
use super::auth::{AuthFile, Role, access_control};
use super::control::{
    Envelope, FromDaemon, ToDaemon, ToNode, coordinator_token, daemon_commands_key,
    daemon_status_key, daemon_token, send,
};
use super::launcher::{Launcher, sweep_dead};
use super::placement::domain_id;
use super::{Launch, POLL, RunId, TlsPaths, VERSION, setup_err};
use crate::dataflow::Dataflow;
use crate::executor::{Ended, RunError};
use crossbeam_channel::{Receiver, Sender};
use dallebot_node::PULSE_PERIOD;
use dallebot_shm::ipc::Domain;
use dallebot_shm::net::{Net, NetConfig, NetWatch};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The runs this daemon serves, each with the channel to its thread.
type Runs = Arc<Mutex<BTreeMap<RunId, Sender<ToDaemon>>>>;

/// How a daemon serves: its machine, network and executable.
pub struct DaemonOptions {
    pub machine: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// How many other daemons this one links with directly once they all run (the
    /// descriptor's other machines); 0 when the daemon cannot know (`--connect` by hand).
    pub mesh: usize,
    pub tls: Option<TlsPaths>,
    /// What this machine's node processes present: with a `--tls-dir`, the node role's.
    pub node_tls: Option<TlsPaths>,
    pub auth: Option<AuthFile>,
    /// Serve without authentication on a network that is not loopback.
    pub insecure: bool,
    pub exe: PathBuf,
}

/// Serves coordinators until `stop` is set.
pub fn daemon(options: DaemonOptions, stop: Arc<AtomicBool>) -> Result<(), RunError> {
    let machine = options.machine.as_str();
    let warning = security_warning(&options)?;
    // What runs killed outright left on this host.
    sweep_dead();
    let net = Net::open(&NetConfig {
        router: true,
        listen: options.listen.clone(),
        connect: options.connect.clone(),
        tls: options.tls.as_ref().map(TlsPaths::to_tls),
        connect_timeout: Duration::from_secs(3),
        auth: options.auth.as_ref().map(|a| a.credentials(Role::Daemon)),
        // With roles to tell apart (passwords, or certificates that name them), each may
        // put only on its own keys.
        access_control: (options.auth.is_some() || options.tls.as_ref().is_some_and(|t| t.mutual))
            .then(access_control),
    })
    .map_err(setup_err)?;
    let commands = net
        .listen(&format!("dallebot-ctl/{machine}/*"))
        .map_err(setup_err)?;
    // Announced after subscribing: a coordinator that sees the daemon can command it.
    let _token = net.announce(&daemon_token(machine)).map_err(setup_err)?;
    eprintln!(
        "dallebot daemon {VERSION}: machine `{machine}`, listening on {}",
        options.listen.join(", ")
    );
    if let Some(w) = &warning {
        eprintln!("{w}");
    }
    if let Some(w) = tls_link_warning(&options) {
        eprintln!("{w}");
    }
    let daemon = Daemon {
        net,
        options: &options,
        warning,
        runs: Arc::default(),
    };
    while !stop.load(Ordering::Relaxed) {
        let Ok(Some((key, bytes))) = commands.recv_timeout(POLL) else {
            continue;
        };
        if key == arm_stop_key(machine) {
            let done = stop_local_arms();
            eprintln!(
                "daemon `{machine}`: an arm stop came over the network; stopped {} arm bridge(s) of this host{}",
                done.stopped.len(),
                if done.refused.is_empty() {
                    String::new()
                } else {
                    format!(", could not stop {:?}", done.refused)
                }
            );
            let answer = serde_json::to_vec(&done).expect("json");
            let _ = daemon.net.put(&arm_stopped_key(machine), answer);
            continue;
        }
        if let Err(e) = daemon.take(&key, &bytes) {
            eprintln!("daemon `{machine}`: refused a command on `{key}`: {e}");
        }
    }
    Ok(())
}

/// On loopback nobody else can reach the daemon; anywhere else it runs what a coordinator
/// deploys, so it must know who deploys: with mutual TLS, or only when told `--insecure`.
/// Returns the warning to repeat on every run of an insecure daemon.
fn security_warning(o: &DaemonOptions) -> Result<Option<String>, RunError> {
    let exposed: Vec<&String> = o.listen.iter().filter(|e| !is_loopback(e)).collect();
    let authenticated = o.tls.as_ref().is_some_and(|t| t.mutual) || o.auth.is_some();
    if exposed.is_empty() || authenticated {
        return Ok(None);
    }
    let listed: Vec<&str> = exposed.iter().map(|e| e.as_str()).collect();
    if !o.insecure {
        return Err(setup_err(format!(
            "refusing to listen on {} without authentication: anyone who reaches it could run code on this machine; give every machine the lab's password file (--auth FILE) or its certificates (--tls-dir DIR, or --tls-ca, --tls-cert, --tls-key, --mtls), or pass --insecure on a network you trust",
            listed.join(", ")
        )));
    }
    Ok(Some(format!(
        "WARNING (--insecure): anyone who can reach {} can run code on this machine as this user",
        listed.join(", ")
    )))
}

/// zenoh 1.10's `tls/` link does not hold under two-way load (upstream issue #2557): in
/// tests/soak.rs it delivered a damaged frame in one run and stalled in another, where
/// `quic/` with the same certificates held.
fn tls_link_warning(o: &DaemonOptions) -> Option<String> {
    let tls: Vec<&str> = o
        .listen
        .iter()
        .chain(&o.connect)
        .filter(|e| e.starts_with("tls/"))
        .map(String::as_str)
        .collect();
    (!tls.is_empty()).then(|| {
        format!(
            "WARNING: {} use zenoh's TLS link, which fails under heavy traffic both ways (zenoh issue #2557); use quic/ endpoints with the same certificates",
            tls.join(", ")
        )
    })
}

/// Whether a zenoh endpoint (`tcp/127.0.0.1:7447`, `tls/[::1]:7447`) is on loopback.
fn is_loopback(endpoint: &str) -> bool {
    let address = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    let address = address.split('#').next().unwrap_or(address);
    let host = match address.rsplit_once(':') {
        Some((host, _port)) => host.trim_start_matches('[').trim_end_matches(']'),
        None => address,
    };
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

struct Daemon<'a> {
    net: Net,
    options: &'a DaemonOptions,
    warning: Option<String>,
    runs: Runs,
}

impl Daemon<'_> {
    /// Takes one command from `key`, or says why not.
    fn take(&self, key: &str, bytes: &[u8]) -> Result<(), String> {
        let machine = &self.options.machine;
        let command = Envelope::<ToDaemon>::from_bytes(bytes).map_err(|e| e.to_string())?;
        let run = command.run.clone();
        if key != daemon_commands_key(machine, &run) {
            return Err(format!("a command of run `{run}` on another run's key"));
        }
        let command = command
            .expect(&run, "coordinator")
            .map_err(|e| e.to_string())?;
        match command.body {
            ToDaemon::Deploy { launch, .. } if launch.run != run => Err(format!(
                "a deployment of run `{}` sent as run `{run}`",
                launch.run
            )),
            ToDaemon::Deploy { launch, descriptor } => self.deploy(*launch, descriptor),
            other => {
                // Commands for runs this daemon does not serve (ended, or never deployed
                // here) are dropped.
                if let Some(tx) = self.runs.lock().expect("runs").get(&run) {
                    let _ = tx.send(other);
                }
                Ok(())
            }
        }
    }

    /// Checks a deployment like a descriptor, then serves it on a thread of its own and
    /// reports how it ended.
    fn deploy(&self, mut launch: Launch, descriptor: String) -> Result<(), String> {
        let run = launch.run.clone();
        let machine = self.options.machine.clone();
        let df = launch
            .dataflow("the deployed descriptor", &descriptor)
            .map_err(|e| e.to_string())?;
        check_placement(&df, &launch, &machine)?;
        // This machine's own network settings, never the sender's, reach its nodes.
        launch.tls = self.options.node_tls.clone();
        launch.auth = self.options.auth.as_ref().map(|a| a.path().to_owned());
        let (tx, rx) = crossbeam_channel::unbounded();
        {
            let mut runs = self.runs.lock().expect("runs");
            if runs.contains_key(&run) {
                return Err(format!("run `{run}` is already deployed here"));
            }
            runs.insert(run.clone(), tx);
        }
        if let Some(w) = &self.warning {
            eprintln!("run `{run}`: {w}");
        }
        let net = self.net.clone();
        let exe = self.options.exe.clone();
        let mesh = self.options.mesh;
        let runs = self.runs.clone();
        std::thread::spawn(move || {
            let result = run_here(&net, &machine, mesh, &exe, &launch, &df, &rx);
            let _ = Domain::remove(&domain_id(&run, Some(&machine)));
            let status = match result {
                Ok(ended) => FromDaemon::Finished(ended),
                Err(e) => {
                    eprintln!("daemon `{machine}`: run `{run}`: {e}");
                    FromDaemon::Failed {
                        error: e.to_string(),
                    }
                }
            };
            let report = Envelope::new(&run, &machine, status);
            let _ = send(&net, &daemon_status_key(&run, &machine), &report);
            runs.lock().expect("runs").remove(&run);
        });
        Ok(())
    }
}

/// A deployment must name this machine and a coordinator among the descriptor's machines,
/// and route its nodes through this machine's own endpoints.
fn check_placement(df: &Dataflow, launch: &Launch, machine: &str) -> Result<(), String> {
    let Some(me) = df.machines.iter().find(|m| m.name == machine) else {
        return Err(format!("the descriptor has no machine `{machine}`"));
    };
    let coordinator = launch.placement.coordinator.as_deref().unwrap_or("");
    if !df.machines.iter().any(|m| m.name == coordinator) {
        return Err(format!(
            "the coordinator's machine `{coordinator}` is not one of the descriptor's"
        ));
    }
    if launch.router != me.endpoints {
        return Err(format!(
            "its nodes would connect to {:?}, not this machine's endpoints {:?}",
            launch.router, me.endpoints
        ));
    }
    Ok(())
}

/// Launches this machine's nodes of the run, says when they are ready and runs them when
/// the coordinator says so; stops them when the coordinator goes away.
fn run_here(
    net: &Net,
    machine: &str,
    mesh: usize,
    exe: &std::path::Path,
    launch: &Launch,
    df: &Dataflow,
    commands: &Receiver<ToDaemon>,
) -> Result<Ended, RunError> {
    let run = &launch.run;
    let coordinator = follow_coordinator(net, run)?;
    await_mesh(net, df, mesh)?;
    let aborted = || setup_err("aborted by the coordinator");
    let mine: Vec<usize> = (0..df.nodes.len())
        .filter(|&n| launch.placement.machine(df, n) == Some(machine))
        .collect();
    let mut launcher = Launcher::spawn(df, exe, launch, &mine)?;
    launcher.wait_ready()?;
    let ready = Envelope::new(run, machine, FromDaemon::Ready);
    send(net, &daemon_status_key(run, machine), &ready)?;
    loop {
        coordinator_there(&coordinator)?;
        match commands.recv_timeout(POLL) {
            Ok(ToDaemon::Start) => break,
            Ok(ToDaemon::Abort) => return Err(aborted()),
            _ => {}
        }
    }
    launcher.tell_all(ToNode::Start);
    while !launcher.finished() {
        coordinator_there(&coordinator)?;
        let mut pulsed = false;
        while let Ok(command) = commands.try_recv() {
            match command {
                ToDaemon::Stop => launcher.tell_all(ToNode::Stop),
                ToDaemon::Abort => return Err(aborted()),
                ToDaemon::Pulse => pulsed = true,
                _ => {}
            }
        }
        // Pulses that came together are passed on as one.
        if pulsed {
            launcher.tell_all(ToNode::Pulse);
        }
        launcher.poll(PULSE_PERIOD / 2)?;
    }
    Ok(launcher.ended().clone())
}

/// Follows the coordinator's liveliness token; it must be there when the run is deployed.
fn follow_coordinator(net: &Net, run: &RunId) -> Result<NetWatch, RunError> {
    let token = coordinator_token(run);
    let watch = net.watch(&token).map_err(setup_err)?;
    let alive = net
        .alive(&token, Duration::from_secs(1))
        .map_err(setup_err)?;
    if alive.is_empty() {
        return Err(setup_err(
            "no coordinator of this run is there (it has gone, or never was)",
        ));
    }
    Ok(watch)
}

/// What a daemon reports when the run's coordinator token is gone.
pub(super) const COORDINATOR_GONE: &str = "the coordinator went away (its process, machine or the link to it): this run's nodes are stopped";

/// How long a deployed run waits for this daemon's links with the run's other machines.
const MESH_TIMEOUT: Duration = Duration::from_secs(10);

/// Waits until this daemon sees every machine of the run and has its `mesh` direct links:
/// a link that forms while a run's data flows changes the routes under it, and a stream
/// can lose messages then (daemons started together, or one restarted, link up over a
/// second or so).
fn await_mesh(net: &Net, df: &Dataflow, mesh: usize) -> Result<(), RunError> {
    let deadline = Instant::now() + MESH_TIMEOUT;
    loop {
        let seen = net.alive("dallebot-daemon/**", POLL).map_err(setup_err)?;
        let missing: Vec<&str> = df
            .machines
            .iter()
            .map(|m| m.name.as_str())
            .filter(|m| !seen.iter().any(|k| k.split('/').nth(1) == Some(m)))
            .collect();
        let links = net.routers();
        if missing.is_empty() && links >= mesh {
            return Ok(());
        }
        if Instant::now() > deadline {
            let unseen = if missing.is_empty() {
                String::new()
            } else {
                format!(" and does not see machines {}", missing.join(", "))
            };
            return Err(setup_err(format!(
                "after {MESH_TIMEOUT:?} this daemon links with {links} of the {mesh} other daemons{unseen}: are they all running and reachable from here?"
            )));
        }
        std::thread::sleep(POLL);
    }
}

fn coordinator_there(watch: &NetWatch) -> Result<(), RunError> {
    match watch.gone() {
        Some(_) => Err(setup_err(COORDINATOR_GONE)),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(listen: &[&str], tls: Option<bool>, insecure: bool) -> DaemonOptions {
        DaemonOptions {
            mesh: 0,
            machine: "m1".into(),
            listen: listen.iter().map(|s| s.to_string()).collect(),
            connect: vec![],
            tls: tls.map(|mutual| TlsPaths {
                mutual,
                ..TlsPaths::default()
            }),
            node_tls: None,
            auth: None,
            insecure,
            exe: PathBuf::new(),
        }
    }

    #[test]
    fn loopback_endpoints_are_told_apart() {
        for e in [
            "tcp/127.0.0.1:7447",
            "tls/127.9.0.1:1",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
        ] {
            assert!(is_loopback(e), "{e}");
        }
        for e in ["tcp/0.0.0.0:7447", "tcp/192.168.1.20:7447", "tcp/[::]:7447"] {
            assert!(!is_loopback(e), "{e}");
        }
    }

    #[test]
    fn a_daemon_on_the_network_needs_mutual_tls_or_insecure() {
        assert_eq!(
            security_warning(&options(&["tcp/127.0.0.1:7447"], None, false)).unwrap(),
            None
        );
        let e = security_warning(&options(&["tcp/10.0.0.2:7447"], None, false))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("tcp/10.0.0.2:7447") && e.contains("--mtls"),
            "{e}"
        );
        // TLS alone encrypts but does not say who connects.
        assert!(security_warning(&options(&["tls/10.0.0.2:7447"], Some(false), false)).is_err());
        assert_eq!(
            security_warning(&options(&["tls/10.0.0.2:7447"], Some(true), false)).unwrap(),
            None
        );
        let w = security_warning(&options(&["tcp/10.0.0.2:7447"], None, true))
            .unwrap()
            .unwrap();
        assert!(w.contains("--insecure") && w.contains("run code"), "{w}");
    }

    #[test]
    fn a_tls_link_is_warned_of_and_quic_is_not() {
        let mut o = options(&["quic/10.0.0.2:7447"], Some(true), false);
        assert_eq!(tls_link_warning(&o), None);
        o.connect = vec!["tls/10.0.0.3:7447".into()];
        let w = tls_link_warning(&o).unwrap();
        assert!(
            w.contains("tls/10.0.0.3:7447") && w.contains("quic/"),
            "{w}"
        );
    }
}
