//! Replay: run a recording's graph again, with chosen nodes replaced by their recorded
//! outputs, and find the first message where the new run and the recording differ.

use crate::dataflow::{Dataflow, Override, Source};
use crate::diagnostic::Diagnostics;
use crate::executor::{self, RunError, RunOptions, RunReport};
use crate::record::Recording;
use dallebot_node::Registry;
use dallebot_shm::{Envelope, Time};
use std::collections::BTreeMap;
use std::fmt;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("the recording's descriptor no longer validates:\n{0}")]
    Descriptor(Diagnostics),
    #[error("--replace: no node `{0}` in the recording's dataflow (nodes: {1})")]
    UnknownNode(String, String),
    #[error("the recording has no stream `{0}`, so node `{1}` cannot be replaced by it")]
    MissingStream(String, String),
    #[error(
        "the recorded run dropped messages on lossy inputs ({0}); its content depends on timing and cannot be checked"
    )]
    NotReplayable(String),
    #[error(
        "the recording is truncated ({0}); --check needs a complete recording (inspect shows what was recovered)"
    )]
    Truncated(String),
    #[error(
        "the recording is damaged ({0}); --check needs a whole recording (inspect shows what was recovered)"
    )]
    Damaged(String),
    #[error(transparent)]
    Run(#[from] RunError),
}

#[derive(Default)]
pub struct ReplayOptions {
    /// Node ids whose outputs come from the recording instead of running.
    pub replace: Vec<String>,
    /// Applied after the recording's own overrides.
    pub overrides: Vec<Override>,
    /// Refuse recordings that cannot be compared (damaged, truncated, lossy drops).
    pub for_check: bool,
    pub chaos: Option<u64>,
    pub progress: bool,
}

/// Rebuilds the recorded dataflow (same descriptor, seed and overrides, then `extra`).
pub fn dataflow(
    rec: &Recording,
    registry: &Registry,
    extra: &[Override],
) -> Result<Dataflow, ReplayError> {
    let mut overrides: Vec<Override> = rec
        .overrides
        .iter()
        .filter_map(|o| Override::parse(o).ok())
        .collect();
    overrides.extend_from_slice(extra);
    let file = format!("{} (stored descriptor)", rec.path.display());
    let mut df = Dataflow::from_text(&file, &rec.descriptor, registry, &overrides)
        .map_err(ReplayError::Descriptor)?;
    df.seed = rec.seed;
    df.name = rec.name.clone();
    if rec.stopped || rec.reported_digest.is_none() {
        end_timers_where_recorded(&mut df, rec);
    }
    Ok(df)
}

/// A run that was stopped, failed or was cut short ended its timers early: each timer of the
/// replay ticks up to its last recorded tick and no further. Ticks after it gave no message, so the
/// replay's streams are the recording's (and an unbounded timer does not run forever).
fn end_timers_where_recorded(df: &mut Dataflow, rec: &Recording) {
    for node in &mut df.nodes {
        let Some(Source::Timer { period, count }) = node.source else {
            continue;
        };
        let ticks = (0..node.spec.outputs.len())
            .filter_map(|o| rec.stream(&node.stream(o))?.messages.last())
            .map(|m| m.header.time.t / period + 1)
            .max()
            .unwrap_or(0);
        let count = Some(count.map_or(ticks, |c| c.min(ticks)));
        node.source = Some(Source::Timer { period, count });
    }
}

/// The nodes a replay takes from the recording by itself: sources of the world, such as a
/// generator service (see [`Registry::world_source`]).
pub fn world_nodes(df: &Dataflow, registry: &Registry) -> Vec<String> {
    df.nodes
        .iter()
        .filter(|n| registry.is_world_source(n.spec.name, &n.params))
        .map(|n| n.id.clone())
        .collect()
}

/// Runs the recording's graph again; sources of the world ([`world_nodes`]) and the nodes
/// of `options.replace` give their recorded outputs.
pub fn replay(
    rec: &Recording,
    registry: &Registry,
    options: &ReplayOptions,
) -> Result<(Dataflow, RunReport), ReplayError> {
    if options.for_check {
        if let Some(first) = rec.damage.first() {
            let more = match rec.damage.len() {
                1 => String::new(),
                n => format!(", and {} more", n - 1),
            };
            return Err(ReplayError::Damaged(format!("{}{more}", first.what)));
        }
        if let Some(why) = &rec.truncation {
            return Err(ReplayError::Truncated(why.clone()));
        }
        if !rec.drops.is_empty() {
            let list: Vec<String> = rec.drops.iter().map(|(k, v)| format!("{k}: {v}")).collect();
            return Err(ReplayError::NotReplayable(list.join(", ")));
        }
    }
    let df = dataflow(rec, registry, &options.overrides)?;
    let mut replace = options.replace.clone();
    for id in world_nodes(&df, registry) {
        if !replace.contains(&id) {
            replace.push(id);
        }
    }
    let mut replaced = BTreeMap::new();
    for id in &replace {
        let Some(i) = df.node_index(id) else {
            let ids: Vec<&str> = df.nodes.iter().map(|n| n.id.as_str()).collect();
            return Err(ReplayError::UnknownNode(id.clone(), ids.join(", ")));
        };
        let mut outputs = Vec::new();
        for o in 0..df.nodes[i].spec.outputs.len() {
            let name = df.nodes[i].stream(o);
            let stream = rec
                .stream(&name)
                .ok_or_else(|| ReplayError::MissingStream(name.clone(), id.clone()))?;
            outputs.push(stream.messages.clone());
        }
        replaced.insert(i, outputs);
    }
    let report = executor::run(
        &df,
        RunOptions {
            replaced,
            collect: true,
            chaos: options.chaos,
            progress: options.progress,
            ..RunOptions::default()
        },
        None,
    )?;
    Ok((df, report))
}

/// The first message at which a replay and its recording part ways.
#[derive(Clone, Debug, PartialEq)]
pub struct Divergence {
    pub stream: String,
    pub seq: u64,
    pub time: Option<Time>,
    pub what: String,
}

impl fmt::Display for Divergence {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "first divergence: stream `{}`, seq {}",
            self.stream, self.seq
        )?;
        if let Some(t) = self.time {
            write!(f, ", t={t}")?;
        }
        write!(f, ": {}", self.what)
    }
}

/// Compares the streams `report` produced (or only those `only` names) with the recording.
/// "First" is by logical time, then upstream before downstream.
pub fn compare(
    rec: &Recording,
    df: &Dataflow,
    report: &RunReport,
    registry: &Registry,
    only: Option<&[String]>,
) -> Option<Divergence> {
    let ranks = df.topological_ranks();
    let mut first: Option<(Time, usize, Divergence)> = None;
    for (s, stream) in report.streams.iter().zip(df.streams()) {
        if only.is_some_and(|o| !o.contains(&s.name)) {
            continue;
        }
        let recorded: &[std::sync::Arc<Envelope>] =
            rec.stream(&s.name).map_or(&[], |r| &r.messages);
        let d = compare_stream(&s.name, recorded, &s.messages, registry);
        if let Some(d) = d {
            let key = (d.time.unwrap_or(Time::END), ranks[stream.node]);
            if first.as_ref().is_none_or(|(t, r, _)| key < (*t, *r)) {
                first = Some((key.0, key.1, d));
            }
        }
    }
    first.map(|(_, _, d)| d)
}

fn compare_stream(
    stream: &str,
    recorded: &[std::sync::Arc<Envelope>],
    replayed: &[std::sync::Arc<Envelope>],
    registry: &Registry,
) -> Option<Divergence> {
    let show = |e: &Envelope| registry.describe(&e.header.type_name, &e.payload);
    for (k, (a, b)) in recorded.iter().zip(replayed).enumerate() {
        if a == b {
            continue;
        }
        let (ha, hb) = (&a.header, &b.header);
        let what = if ha.time != hb.time {
            format!("recorded at t={}, replayed at t={}", ha.time, hb.time)
        } else if ha.type_name != hb.type_name || ha.type_version != hb.type_version {
            format!(
                "recorded type `{}` v{}, replayed `{}` v{}",
                ha.type_name, ha.type_version, hb.type_name, hb.type_version
            )
        } else {
            format!("recorded {}, replayed {}", show(a), show(b))
        };
        return Some(Divergence {
            stream: stream.to_owned(),
            seq: k as u64,
            time: Some(ha.time.min(hb.time)),
            what,
        });
    }
    let n = recorded.len().min(replayed.len());
    match (recorded.get(n), replayed.get(n)) {
        (Some(a), None) => Some(Divergence {
            stream: stream.to_owned(),
            seq: n as u64,
            time: Some(a.header.time),
            what: format!(
                "the replay ended after {n} messages; the recording has {}, the next being {}",
                recorded.len(),
                show(a)
            ),
        }),
        (None, Some(b)) => Some(Divergence {
            stream: stream.to_owned(),
            seq: n as u64,
            time: Some(b.header.time),
            what: format!(
                "the recording ends after {n} messages; the replay goes on with {}",
                show(b)
            ),
        }),
        _ => None,
    }
}
