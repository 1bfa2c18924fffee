//! The validated dataflow: every node resolved to its operator, every input to the stream it
//! reads, every parameter parsed; or every reason why not, with where to fix it.

mod validate;

use crate::descriptor::{self, QueueMode, Trigger};
use crate::diagnostic::{Diagnostic, Diagnostics, Location};
use dallebot_node::{OperatorSpec, Params, Registry};
use std::path::Path;
use validate::validate;

pub const DEFAULT_QUEUE_DEPTH: usize = 64;
/// The deepest queue an input may ask for.
pub const MAX_QUEUE_DEPTH: usize = 100_000;
pub const DEFAULT_MAX_ITERATIONS: u32 = 16;

/// A validated dataflow, ready to execute.
#[derive(Clone, Debug)]
pub struct Dataflow {
    pub name: String,
    pub seed: u64,
    pub nodes: Vec<Node>,
    pub machines: Vec<Machine>,
    /// The descriptor text it was built from (recordings store it).
    pub descriptor_text: String,
    /// `--set` overrides applied on top of the descriptor, in order.
    pub overrides: Vec<Override>,
    pub shm: ShmSettings,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShmSettings {
    pub frame_capacity: usize,
    pub loan_pool: usize,
}

impl Default for ShmSettings {
    fn default() -> Self {
        ShmSettings {
            frame_capacity: 4 << 20,
            loan_pool: 4,
        }
    }
}

/// `4MiB`, `1.5MB`, `64KiB`, `65536`: a size in bytes.
pub fn parse_size(text: &str) -> Result<usize, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let scale: f64 = match unit.trim() {
        "" | "B" => 1.0,
        "KB" | "kB" => 1e3,
        "MB" => 1e6,
        "GB" => 1e9,
        "KiB" => 1024.0,
        "MiB" => 1024.0 * 1024.0,
        "GiB" => 1024.0 * 1024.0 * 1024.0,
        other => {
            return Err(format!(
                "unknown unit `{other}`; use B, KB, MB, GB, KiB, MiB or GiB"
            ));
        }
    };
    let n: f64 = number
        .parse()
        .map_err(|_| format!("`{text}` is not a size"))?;
    let bytes = n * scale;
    if !(1.0..=(1u64 << 40) as f64).contains(&bytes) {
        return Err(format!("`{text}` is out of range"));
    }
    Ok(bytes as usize)
}

#[derive(Clone, Debug)]
pub struct Node {
    pub id: String,
    pub spec: OperatorSpec,
    pub params: Params,
    pub source: Option<Source>,
    /// In descriptor order: the order reactions see them.
    pub inputs: Vec<Input>,
    pub machine: Option<String>,
}

impl Node {
    pub fn stream(&self, output: usize) -> String {
        format!("{}/{}", self.id, self.spec.outputs[output].name)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    Once,
    Timer { period: u64, count: Option<u64> },
}

/// Where an input reads from: node index and output index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct StreamRef {
    pub node: usize,
    pub output: usize,
}

#[derive(Clone, Debug)]
pub struct Input {
    pub name: String,
    pub from: StreamRef,
    pub trigger: Trigger,
    pub depth: usize,
    pub mode: QueueMode,
    /// `Some(max_iterations)` for a feedback input.
    pub feedback: Option<u32>,
}

#[derive(Clone, Debug)]
pub struct Machine {
    pub name: String,
    pub endpoints: Vec<String>,
}

/// `node.param=value` from the command line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Override {
    pub node: String,
    pub param: String,
    pub value: String,
}

impl Override {
    pub fn parse(arg: &str) -> Result<Override, Box<Diagnostic>> {
        let bad = || {
            Box::new(
                Diagnostic::new(
                    Location::Argument(format!("--set {arg}")),
                    "expected `node.param=value`",
                )
                .help("for example `--set scale.offset=2`"),
            )
        };
        let (key, value) = arg.split_once('=').ok_or_else(bad)?;
        let (node, param) = key.split_once('.').ok_or_else(bad)?;
        if node.is_empty() || param.is_empty() {
            return Err(bad());
        }
        Ok(Override {
            node: node.into(),
            param: param.into(),
            value: value.into(),
        })
    }
}

impl std::fmt::Display for Override {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}={}", self.node, self.param, self.value)
    }
}

impl Dataflow {
    /// Loads, parses and validates a descriptor file.
    pub fn load(
        path: &Path,
        registry: &Registry,
        overrides: &[Override],
    ) -> Result<Dataflow, Diagnostics> {
        let (descriptor, text) = descriptor::load(path)?;
        let default_name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "dataflow".into());
        validate(
            &path.display().to_string(),
            &default_name,
            &descriptor,
            text,
            registry,
            overrides,
        )
    }

    /// Parses and validates descriptor text (e.g. one stored in a recording).
    pub fn from_text(
        file: &str,
        text: &str,
        registry: &Registry,
        overrides: &[Override],
    ) -> Result<Dataflow, Diagnostics> {
        let descriptor = descriptor::parse(file, text)?;
        validate(
            file,
            "dataflow",
            &descriptor,
            text.to_owned(),
            registry,
            overrides,
        )
    }

    pub fn node_index(&self, id: &str) -> Option<usize> {
        self.nodes.iter().position(|n| n.id == id)
    }

    pub fn stream_name(&self, s: StreamRef) -> String {
        self.nodes[s.node].stream(s.output)
    }

    /// Each node's rank in a topological order of the graph without its feedback edges
    /// (ties broken by descriptor order): upstream nodes rank lower.
    pub fn topological_ranks(&self) -> Vec<usize> {
        let n = self.nodes.len();
        let mut indegree = vec![0usize; n];
        let mut down: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (i, node) in self.nodes.iter().enumerate() {
            for input in node.inputs.iter().filter(|i| i.feedback.is_none()) {
                indegree[i] += 1;
                down[input.from.node].push(i);
            }
        }
        let mut ready: std::collections::BTreeSet<usize> =
            (0..n).filter(|&i| indegree[i] == 0).collect();
        let mut rank = vec![0; n];
        let mut next = 0;
        while let Some(i) = ready.pop_first() {
            rank[i] = next;
            next += 1;
            for &d in &down[i] {
                indegree[d] -= 1;
                if indegree[d] == 0 {
                    ready.insert(d);
                }
            }
        }
        rank
    }

    /// Every output stream in node then output order.
    pub fn streams(&self) -> Vec<StreamRef> {
        self.nodes
            .iter()
            .enumerate()
            .flat_map(|(node, n)| {
                (0..n.spec.outputs.len()).map(move |output| StreamRef { node, output })
            })
            .collect()
    }
}

/// Every node's resolved parameters as JSON (stored in recordings).
pub fn params_json(df: &Dataflow) -> serde_json::Value {
    df.nodes
        .iter()
        .map(|n| {
            let params = serde_json::to_value(&n.params).expect("parameters serialise");
            (n.id.clone(), params)
        })
        .collect::<serde_json::Map<_, _>>()
        .into()
}
