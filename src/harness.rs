//! Recorded-dataflow tests: run one node or a subgraph on the inputs a recording holds and
//! require that it produces exactly the outputs the recording holds.
//!
//! Fixtures are regenerated only when `DALLEBOT_UPDATE_FIXTURES=1` is set, never silently: a
//! missing fixture is an error that says how to make it.

use crate::dataflow::Dataflow;
use crate::record::{RecordError, RecordOptions, Recording};
use crate::replay::{self, Divergence, ReplayError, ReplayOptions};
use crate::{RecordedRunError, run_recorded};
use dallebot_node::Registry;
use std::path::Path;

pub const UPDATE_ENV: &str = "DALLEBOT_UPDATE_FIXTURES";

#[derive(Debug, thiserror::Error)]
pub enum HarnessError {
    #[error("fixture {0} is missing; create it with {UPDATE_ENV}=1 cargo test (and commit it)")]
    Missing(String),
    #[error("fixture {path}: {source}")]
    Record { path: String, source: RecordError },
    #[error("regenerating fixture {path}: {source}")]
    Regenerate {
        path: String,
        source: Box<RecordedRunError>,
    },
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error("no node `{0}` in the fixture's dataflow")]
    UnknownNode(String),
    #[error(
        "{nodes:?} no longer produce what the fixture recorded ({divergence}); if the change is intended, regenerate with {UPDATE_ENV}=1"
    )]
    Diverged {
        nodes: Vec<String>,
        divergence: Divergence,
    },
}

/// Whether fixtures are being regenerated in this run.
pub fn updating() -> bool {
    std::env::var(UPDATE_ENV).is_ok_and(|v| v == "1")
}

/// Opens the fixture at `path`, first recording `df` into it when regenerating.
pub fn fixture(path: &Path, df: &Dataflow) -> Result<Recording, HarnessError> {
    let shown = path.display().to_string();
    // Tests sharing a fixture run in parallel: the first regenerates it, the others wait.
    static REGENERATED: std::sync::Mutex<Vec<std::path::PathBuf>> =
        std::sync::Mutex::new(Vec::new());
    let mut regenerated = REGENERATED.lock().unwrap_or_else(|e| e.into_inner());
    if updating() && !regenerated.iter().any(|p| p == path) {
        regenerated.push(path.to_owned());
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|source| HarnessError::Record {
                path: shown.clone(),
                source: RecordError::Io {
                    path: dir.to_owned(),
                    what: "cannot create the fixture folder",
                    error: source,
                },
            })?;
        }
        // Written aside and renamed, so that no reader ever sees half a file.
        let fresh = path.with_extension(format!("mcap.{}.tmp", std::process::id()));
        run_recorded(df, &fresh, Default::default(), RecordOptions::default()).map_err(
            |source| {
                // A failed run leaves no half-written fixture behind.
                let _ = std::fs::remove_file(&fresh);
                HarnessError::Regenerate {
                    path: shown.clone(),
                    source: Box::new(source),
                }
            },
        )?;
        std::fs::rename(&fresh, path).map_err(|source| HarnessError::Record {
            path: shown.clone(),
            source: RecordError::Io {
                path: path.to_owned(),
                what: "cannot move the regenerated fixture in place",
                error: source,
            },
        })?;
    } else if !path.exists() {
        return Err(HarnessError::Missing(shown));
    }
    Recording::open(path).map_err(|source| HarnessError::Record {
        path: shown,
        source,
    })
}

/// Runs `nodes` of the recording's dataflow on their recorded inputs (every other node is
/// replaced by its recorded outputs) and compares the outputs of `nodes` with the recording.
pub fn check_nodes(
    rec: &Recording,
    registry: &Registry,
    nodes: &[&str],
) -> Result<(), HarnessError> {
    let df = replay::dataflow(rec, registry, &[])?;
    for n in nodes {
        if df.node_index(n).is_none() {
            return Err(HarnessError::UnknownNode((*n).to_owned()));
        }
    }
    let replace: Vec<String> = df
        .nodes
        .iter()
        .filter(|n| !nodes.contains(&n.id.as_str()))
        .map(|n| n.id.clone())
        .collect();
    let checked: Vec<String> = df
        .nodes
        .iter()
        .filter(|n| nodes.contains(&n.id.as_str()))
        .flat_map(|n| (0..n.spec.outputs.len()).map(|o| n.stream(o)))
        .collect();
    let (df, report) = replay::replay(
        rec,
        registry,
        &ReplayOptions {
            replace,
            for_check: true,
            ..ReplayOptions::default()
        },
    )?;
    match replay::compare(rec, &df, &report, registry, Some(&checked)) {
        None => Ok(()),
        Some(divergence) => Err(HarnessError::Diverged {
            nodes: nodes.iter().map(|s| s.to_string()).collect(),
            divergence,
        }),
    }
}
