//! A run across machines: the coordinator checks that every machine's daemon answers in
//! this version, deploys the run to each, waits until all are ready, starts them and
//! supervises them (a daemon that stops answering ends the run within two seconds).

use super::control::{
    Envelope, FromDaemon, ToDaemon, daemon_commands_key, daemon_status_key, send,
};
use super::ends::Ends;
use super::launch::client_config;
use super::listen::{Listeners, connect_all, subscribe_all};
use super::placement::domain_id;
use super::{Coordination, POLL, ProcessOptions, READY_TIMEOUT, VERSION, setup_err};
use crate::dataflow::Dataflow;
use crate::executor::{RunError, RunReport, Tap};
use dallebot_shm::ipc::Domain;
use dallebot_shm::net::{Net, NetInbox, NetWatch};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

type Drops = Vec<(String, u64)>;

pub(super) fn coordinate_machines(
    c: Coordination<'_>,
    tap: Option<Box<dyn Tap>>,
) -> Result<RunReport, RunError> {
    let launch = c.launch();
    let Coordination {
        df,
        run,
        place,
        options,
    } = c;
    let started = Instant::now();
    let here = place.coordinator.as_deref().expect("machines are declared");
    let net = connect(df, here, options)?;
    check_daemons(df, &net)?;
    let machines = Machines::follow(df, run, &net)?;
    let domain = Domain::open(&domain_id(run, Some(here)), "coordinator").map_err(setup_err)?;
    let ends = Ends {
        df,
        place,
        run,
        domain: &domain,
        net: Some(&net),
    };
    let subs = subscribe_all(&ends, Some(here))?;
    machines.deploy(&launch)?;
    if let Err(e) = machines.await_ready().and_then(|()| connect_all(&subs)) {
        machines.tell_all(ToDaemon::Abort);
        return Err(e);
    }
    let listeners = Listeners::start(subs, tap, options.collect);
    match machines.supervise(options) {
        Ok(drops) => listeners.finish(df, started, drops),
        Err(e) => {
            machines.tell_all(ToDaemon::Abort);
            listeners.abort();
            Err(e)
        }
    }
}

/// A zenoh client of the coordinator's machine's daemon.
fn connect(df: &Dataflow, here: &str, options: &ProcessOptions) -> Result<Net, RunError> {
    let endpoints = &df
        .machines
        .iter()
        .find(|m| m.name == here)
        .expect("the placement checked the machine")
        .endpoints;
    Net::open(&client_config(endpoints, options.tls.as_ref())).map_err(|e| {
        setup_err(format!(
            "{e}; is `dallebot daemon --machine {here}` running and listening on {}?",
            endpoints.join(", ")
        ))
    })
}

/// Every machine must have a daemon, of this very version.
fn check_daemons(df: &Dataflow, net: &Net) -> Result<(), RunError> {
    let deadline = Instant::now() + Duration::from_secs(5);
    for m in &df.machines {
        loop {
            let alive = net
                .alive(
                    &format!("dallebot-daemon/{}/*", m.name),
                    Duration::from_millis(500),
                )
                .map_err(setup_err)?;
            if let Some(key) = alive.first() {
                let version = key.rsplit('/').next().unwrap_or("");
                if version != VERSION {
                    return Err(setup_err(format!(
                        "the daemon on machine `{}` is dallebot {version}, this is {VERSION}: install the same version on every machine",
                        m.name
                    )));
                }
                break;
            }
            if Instant::now() > deadline {
                return Err(setup_err(format!(
                    "no daemon answers for machine `{}` ({}): start `dallebot daemon --machine {} --descriptor FILE` there",
                    m.name,
                    m.endpoints.join(", "),
                    m.name
                )));
            }
        }
    }
    Ok(())
}

/// The daemons of one run, as the coordinator follows them.
struct Machines<'a> {
    df: &'a Dataflow,
    run: &'a str,
    net: &'a Net,
    liveness: NetWatch,
    statuses: NetInbox,
}

impl<'a> Machines<'a> {
    fn follow(df: &'a Dataflow, run: &'a str, net: &'a Net) -> Result<Machines<'a>, RunError> {
        let liveness = net.watch("dallebot-daemon/**").map_err(setup_err)?;
        let statuses = net
            .listen(&daemon_status_key(run, "*"))
            .map_err(setup_err)?;
        Ok(Machines {
            df,
            run,
            net,
            liveness,
            statuses,
        })
    }

    fn tell(&self, machine: &str, what: ToDaemon) -> Result<(), RunError> {
        let message = Envelope::new(self.run, "coordinator", what);
        send(self.net, &daemon_commands_key(machine), &message)
    }

    /// Tells every machine, as far as it can be reached (for aborts: nothing to do more).
    fn tell_all(&self, what: ToDaemon) {
        for m in &self.df.machines {
            let _ = self.tell(&m.name, what.clone());
        }
    }

    /// Deploys the run to each machine, with that machine's daemon as its nodes' router.
    fn deploy(&self, launch: &super::Launch) -> Result<(), RunError> {
        for m in &self.df.machines {
            let mut launch = launch.clone();
            launch.router = m.endpoints.clone();
            let deploy = ToDaemon::Deploy {
                launch: Box::new(launch),
                descriptor: self.df.descriptor_text.clone(),
            };
            self.tell(&m.name, deploy)?;
        }
        Ok(())
    }

    /// A machine that went away is an error; otherwise the next status within one poll.
    fn watch(&self, phase: &str) -> Result<Option<(String, FromDaemon)>, RunError> {
        if let Some(key) = self.liveness.gone() {
            let m = key.split('/').nth(1).unwrap_or("?");
            return Err(setup_err(format!(
                "machine `{m}` stopped answering ({phase})"
            )));
        }
        let Ok(Some((key, bytes))) = self.statuses.recv_timeout(POLL) else {
            return Ok(None);
        };
        let status = Envelope::<FromDaemon>::from_bytes(&bytes)
            .map_err(|e| setup_err(format!("a daemon's status: {e}")))?;
        let machine = key.rsplit('/').next().unwrap_or("");
        Ok(Some((machine.to_owned(), status.body)))
    }

    fn await_ready(&self) -> Result<(), RunError> {
        let mut ready = BTreeSet::new();
        let deadline = Instant::now() + READY_TIMEOUT;
        while ready.len() < self.df.machines.len() {
            match self.watch("while starting")? {
                Some((m, FromDaemon::Ready)) => {
                    ready.insert(m);
                }
                Some((m, FromDaemon::Failed { error })) => {
                    return Err(setup_err(format!("machine `{m}`: {error}")));
                }
                _ => {}
            }
            if Instant::now() > deadline {
                return Err(setup_err("machines not ready in time"));
            }
        }
        Ok(())
    }

    /// Starts every machine and follows them until all have finished; a stop request is
    /// passed on once. Returns the lossy inputs' drops of all machines.
    fn supervise(&self, options: &ProcessOptions) -> Result<Drops, RunError> {
        for m in &self.df.machines {
            self.tell(&m.name, ToDaemon::Start)?;
        }
        let mut finished = BTreeSet::new();
        let mut drops = Vec::new();
        let mut stopping = false;
        while finished.len() < self.df.machines.len() {
            if !stopping && options.stop_requested() {
                stopping = true;
                for m in &self.df.machines {
                    self.tell(&m.name, ToDaemon::Stop)?;
                }
            }
            match self.watch("during the run")? {
                Some((m, FromDaemon::Finished { drops: d })) => {
                    drops.extend(d);
                    finished.insert(m);
                }
                Some((m, FromDaemon::Failed { error })) => {
                    return Err(setup_err(format!("machine `{m}`: {error}")));
                }
                _ => {}
            }
        }
        Ok(drops)
    }
}
