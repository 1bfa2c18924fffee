//! One process per node: on one host with streams through iceoryx2 shared memory, across
//! machines with zenoh between them and a daemon per machine.
//!
//! The roles, a module each: [`placement`] (where each node runs, and what follows for
//! every stream), [`control`] (the typed messages between the roles), `launcher` (the node
//! processes of one machine), `local` (the coordinator of a run on one machine),
//! `machines` (the coordinator of a run across machines), `daemon` (a machine's server
//! of deployed runs) and `node` (the node process itself).
//!
//! A node process says it is ready once its ports exist and its subscribers are connected
//! (so nothing sent later is lost), then waits for the start; a stop ends its sources early;
//! it ends saying done or failed. A node that dies without a word fails the run with its
//! exit status and the last lines of its stderr; the others are stopped and shared memory
//! is removed. The coordinator (`dallebot run --executor processes`) subscribes to every
//! stream itself (digests, recording). With one machine it launches the nodes directly;
//! with several it deploys to each machine's `dallebot daemon` over zenoh and watches their
//! liveliness: a machine that stops answering is reported within two seconds.

mod arm_stop;
mod auth;
pub mod control;
mod daemon;
mod ends;
mod launch;
mod launcher;
mod listen;
mod local;
mod machines;
mod node;
pub mod placement;
mod run_id;

pub use arm_stop::{Stopped, stop_local_arms, stop_remote_arms};
pub use auth::{AuthFile, Role, role_tls};
pub use daemon::{DaemonOptions, daemon};
pub use launch::{Launch, TlsPaths};
pub use launcher::{Launcher, sweep_dead};
pub use node::{node_main, node_process};
pub use placement::{Placement, stream_key};
pub use run_id::{BadRunId, RunId};

use crate::dataflow::Dataflow;
use crate::executor::{RunError, RunReport, Tap};
use dallebot_shm::ipc::Domain;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

pub const VERSION: &str = env!("CARGO_PKG_VERSION");
const READY_TIMEOUT: Duration = Duration::from_secs(60);
const POLL: Duration = Duration::from_millis(50);
/// A daemon whose liveliness token disappears is reported after at most this.
pub const MACHINE_TIMEOUT: Duration = Duration::from_secs(2);

fn setup_err(e: impl std::fmt::Display) -> RunError {
    RunError::Processes(e.to_string())
}

pub struct ProcessOptions {
    /// The `dallebot` executable to run nodes with.
    pub exe: PathBuf,
    pub pace: bool,
    pub collect: bool,
    pub stop: Option<Arc<AtomicBool>>,
    /// The machine this run is started on (multi-machine descriptors).
    pub machine: Option<String>,
    pub tls: Option<TlsPaths>,
    /// zenoh user/password authentication (`--auth FILE`).
    pub auth: Option<AuthFile>,
    /// Real hardware may move (`dallebot run --confirm`).
    pub confirmed: bool,
}

impl ProcessOptions {
    /// Whoever started the run asked it to stop (Ctrl-C).
    fn stop_requested(&self) -> bool {
        self.stop
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
    }
}

/// Runs `df` with one process per node: launched here when the descriptor has at most one
/// machine, deployed to each machine's daemon otherwise.
pub fn run(
    df: &Dataflow,
    options: ProcessOptions,
    tap: Option<Box<dyn Tap>>,
) -> Result<RunReport, RunError> {
    let run = RunId::generate();
    let place = Placement::new(df, options.machine.as_deref())?;
    sweep_dead();
    let c = Coordination {
        df,
        run: &run,
        place: &place,
        options: &options,
    };
    let result = if df.machines.len() > 1 {
        machines::coordinate_machines(c, tap)
    } else {
        local::coordinate_local(c, tap)
    };
    let _ = Domain::remove(&placement::domain_id(&run, place.coordinator.as_deref()));
    result.map(|mut report| {
        report.stopped = options.stop_requested();
        report
    })
}

/// One run being coordinated: what runs, under which id, where each node runs, and how.
struct Coordination<'a> {
    df: &'a Dataflow,
    run: &'a RunId,
    place: &'a Placement,
    options: &'a ProcessOptions,
}

impl Coordination<'_> {
    /// What every node process of the run is told.
    fn launch(&self) -> Launch {
        Launch {
            run: self.run.clone(),
            name: self.df.name.clone(),
            seed: self.df.seed,
            overrides: self.df.overrides.iter().map(|o| o.to_string()).collect(),
            fast: !self.options.pace,
            placement: self.place.clone(),
            router: vec![],
            tls: self.options.tls.clone(),
            auth: None,
            confirmed: self.options.confirmed,
        }
    }
}
