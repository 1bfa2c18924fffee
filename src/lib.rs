//! dallebot's runtime: the `dataflow.yaml` descriptor and its validation, the deterministic
//! in-process executor, MCAP recording and replay, and the recorded-dataflow test harness.
//! The `dallebot` binary (src/main.rs) is a thin command line over this library.
//!
//! It sits on top: it depends on the message plane, the node API, the operators and the
//! scene synthesiser, and none of them depends on it. It must not hold an algorithm of the
//! pipeline (those belong in `dallebot-operators`) nor drive the arm (`dallebot-bridge`).

pub mod dataflow;
pub mod descriptor;
pub mod diagnostic;
pub mod digest;
pub mod example_ops;
pub mod executor;
pub mod graph;
pub mod harness;
pub mod inspect;
pub mod process;
pub mod profile;
pub mod record;
pub mod replay;

pub use dallebot_node as node;
pub use dallebot_shm as shm;

use dataflow::Dataflow;
use executor::{RunError, RunOptions, RunReport};
use record::{RecordError, RecordOptions, Recorder};
use std::path::Path;

/// The pipeline of the root dataflow.yaml, built in so that `dallebot plan` runs anywhere.
pub const PIPELINE: &str = include_str!("../dataflow.yaml");

/// Every operator this build knows by name.
pub fn registry() -> node::Registry {
    let mut r = node::Registry::new();
    example_ops::register(&mut r);
    dallebot_operators::nodes::register(&mut r);
    r
}

#[derive(Debug, thiserror::Error)]
pub enum RecordedRunError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("the run failed; the recording keeps what it produced until then")]
    Run(
        #[from]
        #[source]
        RunError,
    ),
    /// A run without a recording failed (from [`run_maybe_recorded`]).
    #[error(transparent)]
    Unrecorded(RunError),
}

/// Runs `df` in-process and records every stream to `path`. A failed run still leaves a
/// readable recording of what happened up to the failure.
pub fn run_recorded(
    df: &Dataflow,
    path: &Path,
    options: RunOptions,
    record: RecordOptions,
) -> Result<RunReport, RecordedRunError> {
    record_with(df, path, record, |tap| executor::run(df, options, tap))
}

/// Runs `df` with `run` (any executor, given a tap), recording every stream to `record`
/// when a path is given.
pub fn run_maybe_recorded(
    df: &Dataflow,
    record: Option<&Path>,
    run: impl FnOnce(Option<Box<dyn executor::Tap>>) -> Result<RunReport, RunError>,
) -> Result<RunReport, RecordedRunError> {
    match record {
        Some(path) => record_with(df, path, RecordOptions::default(), run),
        None => run(None).map_err(RecordedRunError::Unrecorded),
    }
}

/// Records to `path` whatever `run` (any executor, given the recorder's tap) produces.
pub fn record_with(
    df: &Dataflow,
    path: &Path,
    record: RecordOptions,
    run: impl FnOnce(Option<Box<dyn executor::Tap>>) -> Result<RunReport, RunError>,
) -> Result<RunReport, RecordedRunError> {
    let recorder = Recorder::create(path, df, record)?;
    let result = run(Some(recorder.tap()));
    recorder.finish(result.as_ref().ok())?;
    Ok(result?)
}
