//! A run across machines: the coordinator checks that every machine's daemon answers in
//! this version, deploys the run to each, waits until all are ready, starts them and
//! supervises them (a daemon that stops answering ends the run within two seconds).

use super::auth::Role;
use super::control::{
    Envelope, FromDaemon, ToDaemon, coordinator_token, daemon_commands_key, daemon_status_key, send,
};
use super::daemon::COORDINATOR_GONE;
use super::ends::Ends;
use super::launch::client_config;
use super::listen::{Listeners, connect_all, subscribe_all};
use super::placement::domain_id;
use super::{Coordination, POLL, ProcessOptions, READY_TIMEOUT, RunId, VERSION, setup_err};
use crate::dataflow::Dataflow;
use crate::executor::{Ended, RunError, RunReport, Tap};
use dallebot_node::PULSE_PERIOD;
use dallebot_shm::ipc::Domain;
use dallebot_shm::net::{Net, NetInbox, NetWatch};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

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
    let machines = Machines::connect(df, run, here, options)?;
    let net = machines.own();
    // Held for the whole run: the daemons stop the run's nodes once it is gone.
    let _token = net.announce(&coordinator_token(run)).map_err(setup_err)?;
    let domain = Domain::open(&domain_id(run, Some(here)), "coordinator").map_err(setup_err)?;
    let ends = Ends {
        df,
        place,
        run,
        domain: &domain,
        net: Some(net),
    };
    let subs = subscribe_all(&ends, Some(here))?;
    machines.deploy(&launch)?;
    if let Err(e) = machines.await_ready().and_then(|()| connect_all(&subs)) {
        machines.tell_all(ToDaemon::Abort);
        return Err(e);
    }
    let listeners = Listeners::start(df, subs, tap, options.collect);
    match machines.supervise(options) {
        Ok(ended) => listeners.finish(df, started, ended),
        Err(e) => {
            machines.tell_all(ToDaemon::Abort);
            listeners.abort();
            Err(e)
        }
    }
}

/// The coordinator's own zenoh session with one machine's daemon. Commands and statuses
/// go only this way, never through another daemon, so that each daemon sees who commands
/// it; the session with the coordinator's own machine also carries the run's streams.
struct Link {
    machine: String,
    net: Net,
    liveness: NetWatch,
    statuses: NetInbox,
}

impl Link {
    fn open(
        m: &crate::dataflow::Machine,
        run: &RunId,
        options: &ProcessOptions,
    ) -> Result<Link, RunError> {
        let credentials = options
            .auth
            .as_ref()
            .map(|a| a.credentials(Role::Coordinator));
        let config = client_config(&m.endpoints, options.tls.as_ref(), credentials);
        let net = Net::open(&config).map_err(|e| {
            setup_err(format!(
                "{e}; is `dallebot daemon --machine {}` running and listening on {}?",
                m.name,
                m.endpoints.join(", ")
            ))
        })?;
        let liveness = net
            .watch(&format!("dallebot-daemon/{}/*", m.name))
            .map_err(setup_err)?;
        let statuses = net
            .listen(&daemon_status_key(run, &m.name))
            .map_err(setup_err)?;
        Ok(Link {
            machine: m.name.clone(),
            net,
            liveness,
            statuses,
        })
    }

    /// The daemon must answer, in this very version.
    fn check_daemon(&self, deadline: Instant) -> Result<(), RunError> {
        let m = &self.machine;
        loop {
            let alive = self
                .net
                .alive(
                    &format!("dallebot-daemon/{m}/*"),
                    Duration::from_millis(500),
                )
                .map_err(setup_err)?;
            if let Some(key) = alive.first() {
                let version = key.rsplit('/').next().unwrap_or("");
                if version != VERSION {
                    return Err(setup_err(format!(
                        "the daemon on machine `{m}` is dallebot {version}, this is {VERSION}: install the same version on every machine"
                    )));
                }
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(setup_err(format!(
                    "no daemon answers for machine `{m}`: start `dallebot daemon --machine {m} --descriptor FILE` there"
                )));
            }
        }
    }
}

/// The daemons of one run, as the coordinator follows them.
struct Machines<'a> {
    df: &'a Dataflow,
    run: &'a RunId,
    /// The coordinator's own machine, whose daemon is its router.
    here: &'a str,
    /// One per machine, in the descriptor's order.
    links: Vec<Link>,
}

impl<'a> Machines<'a> {
    /// Opens a session with every machine's daemon and checks that each answers.
    fn connect(
        df: &'a Dataflow,
        run: &'a RunId,
        here: &'a str,
        options: &ProcessOptions,
    ) -> Result<Machines<'a>, RunError> {
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut links = Vec::new();
        for m in &df.machines {
            let link = Link::open(m, run, options)?;
            link.check_daemon(deadline)?;
            links.push(link);
        }
        Ok(Machines {
            df,
            run,
            here,
            links,
        })
    }

    /// The session with the coordinator's own machine's daemon.
    fn own(&self) -> &Net {
        &self.link(self.here).net
    }

    fn link(&self, machine: &str) -> &Link {
        self.links
            .iter()
            .find(|l| l.machine == machine)
            .expect("a link per machine")
    }

    fn tell(&self, machine: &str, what: ToDaemon) -> Result<(), RunError> {
        let message = Envelope::new(self.run, "coordinator", what);
        let key = daemon_commands_key(machine, self.run);
        send(&self.link(machine).net, &key, &message)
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

    /// A machine whose daemon went away (its token, or the session with it) is an error;
    /// otherwise the next status within about one poll. A status that is not this run's
    /// daemon's is refused and said.
    fn watch(&self, phase: &str) -> Result<Option<(String, FromDaemon)>, RunError> {
        for link in &self.links {
            let m = &link.machine;
            if link.liveness.gone().is_some() || link.net.routers() == 0 {
                return Err(if *m == self.here {
                    self.own_lost(phase)
                } else {
                    setup_err(format!("machine `{m}` stopped answering ({phase})"))
                });
            }
        }
        let wait = POLL / self.links.len().max(1) as u32;
        for link in &self.links {
            let Ok(Some((key, bytes))) = link.statuses.recv_timeout(wait) else {
                continue;
            };
            let status = Envelope::<FromDaemon>::from_bytes(&bytes)
                .and_then(|s| s.expect(self.run, &link.machine));
            match status {
                Ok(s) => return Ok(Some((link.machine.clone(), s.body))),
                Err(e) => eprintln!("coordinator: refused a status on `{key}`: {e}"),
            }
        }
        Ok(None)
    }

    fn own_lost(&self, phase: &str) -> RunError {
        setup_err(format!(
            "lost the link to this machine's daemon (machine `{}`) ({phase})",
            self.here
        ))
    }

    /// Machine `m`'s failure. A daemon that lost sight of this coordinator most likely lost
    /// it with the coordinator's own daemon, which announces it: the session with that
    /// daemon tells within its lease, and then that is the cause to name.
    fn failed(&self, m: &str, error: &str, phase: &str) -> RunError {
        let deadline = Instant::now() + Duration::from_millis(1500);
        while error == COORDINATOR_GONE && Instant::now() < deadline {
            if self.own().routers() == 0 {
                return self.own_lost(phase);
            }
            std::thread::sleep(POLL);
        }
        setup_err(format!("machine `{m}`: {error}"))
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
                    return Err(self.failed(&m, &error, "while starting"));
                }
                _ => {}
            }
            if Instant::now() > deadline {
                return Err(setup_err("machines not ready in time"));
            }
        }
        Ok(())
    }

    /// Starts every machine and follows them until all have finished, beating the run's
    /// pulse from a thread per machine (a machine whose link is slow delays no other's);
    /// a stop request is passed on once. Returns the lossy inputs' drops of all machines.
    fn supervise(&self, options: &ProcessOptions) -> Result<Ended, RunError> {
        for m in &self.df.machines {
            self.tell(&m.name, ToDaemon::Start)?;
        }
        let over = std::sync::atomic::AtomicBool::new(false);
        std::thread::scope(|s| {
            for m in &self.df.machines {
                let over = &over;
                s.spawn(move || {
                    while !over.load(std::sync::atomic::Ordering::Relaxed) {
                        let _ = self.tell(&m.name, ToDaemon::Pulse);
                        std::thread::sleep(PULSE_PERIOD);
                    }
                });
            }
            let result =
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.follow(options)));
            over.store(true, std::sync::atomic::Ordering::Relaxed);
            result.unwrap_or_else(|panic| std::panic::resume_unwind(panic))
        })
    }

    fn follow(&self, options: &ProcessOptions) -> Result<Ended, RunError> {
        let mut finished = BTreeSet::new();
        let mut ended = Ended::default();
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
                Some((m, FromDaemon::Finished(mut e))) => {
                    let nodes: Vec<&str> = self
                        .df
                        .nodes
                        .iter()
                        .filter(|n| n.machine.as_deref().unwrap_or(self.here) == m)
                        .map(|n| n.id.as_str())
                        .collect();
                    // Timing is no content: a machine's that cannot be right is left out.
                    if let Err(why) = crate::profile::check_spans(&e.spans, &nodes) {
                        eprintln!("the timing machine `{m}` sent is left out: {why}");
                        e.spans.clear();
                    }
                    ended.extend(e);
                    finished.insert(m);
                }
                Some((m, FromDaemon::Failed { error })) => {
                    return Err(self.failed(&m, &error, "during the run"));
                }
                _ => {}
            }
        }
        Ok(ended)
    }
}
