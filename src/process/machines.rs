//! A run across machines: the coordinator checks that every machine's daemon answers in
//! this version, deploys the run to each, waits until all are ready, starts them and
//! supervises them (a daemon that stops answering ends the run within two seconds).

use super::control::{
    Envelope, FromDaemon, ToDaemon, coordinator_token, daemon_commands_key, daemon_status_key, send,
};
use super::ends::Ends;
use super::launch::client_config;
use super::listen::{Listeners, connect_all, subscribe_all};
use super::placement::domain_id;
use super::{Coordination, POLL, ProcessOptions, READY_TIMEOUT, RunId, VERSION, setup_err};
use crate::dataflow::Dataflow;
use crate::executor::{RunError, RunReport, Tap};
use dallebot_shm::ipc::Domain;
use dallebot_shm::net::{Net, NetInbox, NetWatch};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

type Drops = Vec<(String, u64)>;

/// After a stop (Ctrl-C), machines that have not finished in this long are aborted.
const STOP_GRACE: Duration = Duration::from_secs(10);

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
    // Held for the whole run: the daemons stop the run's nodes once it is gone.
    let _token = net.announce(&coordinator_token(run)).map_err(setup_err)?;
    let machines = Machines::follow(df, run, here, &net)?;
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
    run: &'a RunId,
    /// The coordinator's own machine, whose daemon is its router.
    here: &'a str,
    net: &'a Net,
    liveness: NetWatch,
    statuses: NetInbox,
}

impl<'a> Machines<'a> {
    fn follow(
        df: &'a Dataflow,
        run: &'a RunId,
        here: &'a str,
        net: &'a Net,
    ) -> Result<Machines<'a>, RunError> {
        let liveness = net.watch("dallebot-daemon/**").map_err(setup_err)?;
        let statuses = net
            .listen(&daemon_status_key(run, "*"))
            .map_err(setup_err)?;
        Ok(Machines {
            df,
            run,
            here,
            net,
            liveness,
            statuses,
        })
    }

    fn tell(&self, machine: &str, what: ToDaemon) -> Result<(), RunError> {
        let message = Envelope::new(self.run, "coordinator", what);
        send(self.net, &daemon_commands_key(machine, self.run), &message)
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

    /// A machine of the run that went away is an error, and so is the loss of this
    /// machine's own daemon (the coordinator's router); otherwise the next status within
    /// one poll. A status that is not a daemon's of this run is refused and said.
    fn watch(&self, phase: &str) -> Result<Option<(String, FromDaemon)>, RunError> {
        while let Some(key) = self.liveness.gone() {
            let m = key.split('/').nth(1).unwrap_or("?");
            if self.df.machines.iter().any(|x| x.name == m) {
                return Err(setup_err(format!(
                    "machine `{m}` stopped answering ({phase})"
                )));
            }
        }
        if self.net.routers() == 0 {
            return Err(setup_err(format!(
                "lost the link to this machine's daemon (machine `{}`) ({phase})",
                self.here
            )));
        }
        let Ok(Some((key, bytes))) = self.statuses.recv_timeout(POLL) else {
            return Ok(None);
        };
        let machine = key.rsplit('/').next().unwrap_or("");
        let known = self.df.machines.iter().any(|m| m.name == machine);
        let status =
            Envelope::<FromDaemon>::from_bytes(&bytes).and_then(|s| s.expect(self.run, machine));
        match status {
            Ok(s) if known => Ok(Some((machine.to_owned(), s.body))),
            Ok(_) => {
                eprintln!("coordinator: refused a status on `{key}`: not a machine of this run");
                Ok(None)
            }
            Err(e) => {
                eprintln!("coordinator: refused a status on `{key}`: {e}");
                Ok(None)
            }
        }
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
        let mut stopping: Option<Instant> = None;
        while finished.len() < self.df.machines.len() {
            match stopping {
                None if options.stop_requested() => {
                    stopping = Some(Instant::now());
                    for m in &self.df.machines {
                        self.tell(&m.name, ToDaemon::Stop)?;
                    }
                }
                Some(at) if at.elapsed() > STOP_GRACE => {
                    let waiting: Vec<&str> = self
                        .df
                        .machines
                        .iter()
                        .map(|m| m.name.as_str())
                        .filter(|m| !finished.contains(*m))
                        .collect();
                    return Err(setup_err(format!(
                        "stopped: machines {} did not finish within {STOP_GRACE:?} of the stop",
                        waiting.join(", ")
                    )));
                }
                _ => {}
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
