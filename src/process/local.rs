//! A run whose nodes all run on this machine: the coordinator launches them itself.

use super::control::ToNode;
use super::ends::Ends;
use super::launcher::Launcher;
use super::listen::{Listeners, connect_all, subscribe_all};
use super::placement::domain_id;
use super::{Coordination, ProcessOptions, setup_err};
use crate::executor::{RunError, RunReport, Tap};
use dallebot_node::PULSE_PERIOD;
use dallebot_shm::ipc::Domain;
use std::time::Instant;

pub(super) fn coordinate_local(
    c: Coordination<'_>,
    tap: Option<Box<dyn Tap>>,
) -> Result<RunReport, RunError> {
    let started = Instant::now();
    let here = c.place.coordinator.as_deref();
    let domain = Domain::open(&domain_id(c.run, here), "coordinator").map_err(setup_err)?;
    let all: Vec<usize> = (0..c.df.nodes.len()).collect();
    let mut launcher = Launcher::spawn(c.df, &c.options.exe, &c.launch(), &all)?;
    let ends = Ends {
        df: c.df,
        place: c.place,
        run: c.run,
        domain: &domain,
        net: None,
    };
    let subs = subscribe_all(&ends, here)?;
    launcher.wait_ready()?;
    connect_all(&subs)?;
    let listeners = Listeners::start(c.df, subs, tap, c.options.collect);
    launcher.tell_all(ToNode::Start);
    match supervise(&mut launcher, c.options) {
        Ok(()) => listeners.finish(c.df, started, launcher.ended().clone()),
        Err(e) => {
            drop(launcher);
            listeners.abort();
            Err(e)
        }
    }
}

/// Until every node has ended, beating the run's pulse; a stop request is passed on once.
fn supervise(launcher: &mut Launcher, options: &ProcessOptions) -> Result<(), RunError> {
    let mut stopping = false;
    let mut beaten = Instant::now();
    launcher.tell_all(ToNode::Pulse);
    while !launcher.finished() {
        if !stopping && options.stop_requested() {
            stopping = true;
            launcher.tell_all(ToNode::Stop);
        }
        if beaten.elapsed() >= PULSE_PERIOD {
            beaten = Instant::now();
            launcher.tell_all(ToNode::Pulse);
        }
        launcher.poll(PULSE_PERIOD / 2)?;
    }
    Ok(())
}
