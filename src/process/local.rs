//! A run whose nodes all run on this machine: the coordinator launches them itself.

use super::control::ToNode;
use super::ends::Ends;
use super::launcher::Launcher;
use super::listen::{Listeners, connect_all, subscribe_all};
use super::placement::{Placement, domain_id};
use super::{POLL, ProcessOptions, launch_for, setup_err};
use crate::dataflow::Dataflow;
use crate::executor::{RunError, RunReport, Tap};
use dallebot_shm::ipc::Domain;
use std::time::Instant;

pub(super) fn coordinate_local(
    df: &Dataflow,
    run: &str,
    place: &Placement,
    options: &ProcessOptions,
    tap: Option<Box<dyn Tap>>,
) -> Result<RunReport, RunError> {
    let started = Instant::now();
    let here = place.coordinator.as_deref();
    let domain = Domain::open(&domain_id(run, here), "coordinator").map_err(setup_err)?;
    let all: Vec<usize> = (0..df.nodes.len()).collect();
    let mut launcher =
        Launcher::spawn(df, &options.exe, &launch_for(df, run, place, options), &all)?;
    let ends = Ends {
        df,
        place,
        run,
        domain: &domain,
        net: None,
    };
    let subs = subscribe_all(&ends, here)?;
    launcher.wait_ready()?;
    connect_all(&subs)?;
    let listeners = Listeners::start(subs, tap, options.collect);
    launcher.tell_all(ToNode::Start);
    match supervise(&mut launcher, options) {
        Ok(()) => listeners.finish(df, started, launcher.drops().to_vec()),
        Err(e) => {
            drop(launcher);
            listeners.abort();
            Err(e)
        }
    }
}

/// Until every node has ended; a stop request is passed on once.
fn supervise(launcher: &mut Launcher, options: &ProcessOptions) -> Result<(), RunError> {
    let mut stopping = false;
    while !launcher.finished() {
        if !stopping && options.stop_requested() {
            stopping = true;
            launcher.tell_all(ToNode::Stop);
        }
        launcher.poll(POLL)?;
    }
    Ok(())
}
