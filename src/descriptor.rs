//! `dataflow.yaml`: the typed form of the file, parsed with every value's location kept so
//! that validation can point at the very line and column a user must change.
//!
//! The JSON Schema committed as `dataflow.schema.json` is generated from these types
//! (`dallebot schema`); a test fails when it is stale.

use crate::diagnostic::{Diagnostic, Diagnostics, Location};
use indexmap::IndexMap;
use schemars::JsonSchema;
use serde::{Deserialize, Deserializer};
use std::borrow::Cow;
use std::fmt;
use std::hash::{Hash, Hasher};
use std::path::Path;

/// A value with where it stood in the file (line and column from 1; 0 when unknown).
#[derive(Clone, Debug)]
pub struct Located<T> {
    pub value: T,
    pub line: usize,
    pub column: usize,
}

impl<T> Located<T> {
    pub fn at(&self, file: &str) -> Location {
        Location::File {
            file: file.to_owned(),
            line: self.line,
            column: self.column,
        }
    }
}

// marked-yaml's `Spanned` only lends its value out, hence `Clone`.
impl<'de, T: Deserialize<'de> + Clone> Deserialize<'de> for Located<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let spanned = marked_yaml::Spanned::<T>::deserialize(d)?;
        let (line, column) = spanned
            .span()
            .start()
            .map(|m| (m.line(), m.column()))
            .unwrap_or((0, 0));
        Ok(Located {
            value: (*spanned).clone(),
            line,
            column,
        })
    }
}

impl<T: JsonSchema> JsonSchema for Located<T> {
    fn inline_schema() -> bool {
        T::inline_schema()
    }
    fn schema_name() -> Cow<'static, str> {
        T::schema_name()
    }
    fn schema_id() -> Cow<'static, str> {
        T::schema_id()
    }
    fn json_schema(generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        T::json_schema(generator)
    }
}

impl<T: PartialEq> PartialEq for Located<T> {
    fn eq(&self, other: &Self) -> bool {
        self.value == other.value
    }
}
impl<T: Eq> Eq for Located<T> {}
impl<T: Hash> Hash for Located<T> {
    fn hash<H: Hasher>(&self, state: &mut H) {
        self.value.hash(state)
    }
}

/// A dataflow: nodes wired output to input, the machines they run on, and the seed.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Descriptor {
    /// Names the dataflow's streams on the network and in shared memory. Default: the
    /// file's name without extension.
    #[serde(default)]
    pub name: Option<Located<String>>,
    /// Seeds every node's `ctx.rng()`, together with the node id and logical time.
    #[serde(default)]
    pub seed: Option<Located<u64>>,
    /// The machines nodes may be placed on (see `machine` on a node).
    #[serde(default)]
    pub machines: Vec<MachineSpec>,
    /// Shared-memory sizing for streams between processes on one host.
    #[serde(default)]
    pub shm: Option<ShmSpec>,
    pub nodes: Vec<NodeSpec>,
}

/// Shared-memory sizing; every stream between processes on a host gets these.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ShmSpec {
    /// The largest message payload, e.g. `4MiB` (default), `16MiB`, `65536`.
    #[serde(default)]
    pub frame_capacity: Option<Located<String>>,
    /// Messages a node may be writing at once per output (default 4).
    #[serde(default)]
    pub loan_pool: Option<Located<usize>>,
}

/// A machine of a multi-machine dataflow.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MachineSpec {
    pub name: Located<String>,
    /// Zenoh endpoints its daemon listens on, e.g. `tcp/192.168.1.20:7447`.
    #[serde(default)]
    pub endpoints: Vec<Located<String>>,
}

/// One node: an instance of an operator.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    /// Unique within the dataflow; streams are named `id/output`.
    pub id: Located<String>,
    /// A registered operator (`dallebot operators` lists them).
    pub operator: Located<String>,
    /// For a node without inputs: when it reacts.
    #[serde(default)]
    pub source: Option<Located<SourceSpec>>,
    /// Input name of the operator -> where it comes from, in the order reactions see them.
    #[serde(default)]
    pub inputs: IndexMap<Located<String>, InputSpec>,
    /// Parameter name -> value (as YAML scalars).
    #[serde(default)]
    pub params: IndexMap<Located<String>, Located<String>>,
    /// The machine the node runs on (one of `machines`). Default: the local machine.
    #[serde(default)]
    pub machine: Option<Located<String>>,
}

/// When a source node reacts.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum SourceSpec {
    /// A single reaction at t = 0.
    Once,
    /// Reactions at t = k * period for k = 0, 1, ..
    Timer(TimerSpec),
}

#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TimerSpec {
    /// A duration such as `10ms`, `1s`, `250us`.
    pub period: Located<String>,
    /// How many ticks; omitted: until the run is stopped.
    #[serde(default)]
    pub count: Option<Located<u64>>,
}

/// Where an input comes from and how it is delivered.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    /// The upstream stream, `node/output`.
    pub from: Located<String>,
    /// `any` (default): one reaction per message; `all`: one reaction per set of one message
    /// from each `all` input at the same time; `latched`: never triggers, the reaction sees
    /// the latest value at or before its time.
    #[serde(default)]
    pub trigger: Option<Located<Trigger>>,
    #[serde(default)]
    pub queue: Option<QueueSpec>,
    /// Closes a loop: messages arrive at the next iteration of the same logical time.
    #[serde(default)]
    pub feedback: Option<Located<bool>>,
    /// With `feedback`: how many times a message may go round the loop (default 16).
    #[serde(default)]
    pub max_iterations: Option<Located<u32>>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    #[default]
    Any,
    All,
    Latched,
}

impl fmt::Display for Trigger {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Trigger::Any => "any",
            Trigger::All => "all",
            Trigger::Latched => "latched",
        })
    }
}

#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct QueueSpec {
    /// How many messages may wait (default 64).
    #[serde(default)]
    pub depth: Option<Located<usize>>,
    /// `lossless` (default): the sender waits; `lossy`: the oldest waiting message is
    /// dropped, counted and reported, and the run is marked not replayable.
    #[serde(default)]
    pub mode: Option<Located<QueueMode>>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum QueueMode {
    #[default]
    Lossless,
    Lossy,
}

/// The JSON Schema of `dataflow.yaml`, as committed in `dataflow.schema.json`.
pub fn json_schema() -> String {
    let schema = schemars::schema_for!(Descriptor);
    let mut text = serde_json::to_string_pretty(&schema).expect("a schema serialises");
    text.push('\n');
    text
}

/// Parses descriptor text; `file` names it in diagnostics.
pub fn parse(file: &str, text: &str) -> Result<Descriptor, Diagnostics> {
    // Editors on Windows start UTF-8 files with a byte-order mark.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let options = marked_yaml::LoaderOptions::default().error_on_duplicate_keys(true);
    let node = marked_yaml::parse_yaml_with_options(0, text, options)
        .map_err(|e| Diagnostics::one(load_error(file, e)))?;
    marked_yaml::from_node::<Descriptor>(&node).map_err(|e| Diagnostics::one(node_error(file, &e)))
}

/// Reads and parses a descriptor file.
pub fn load(path: &Path) -> Result<(Descriptor, String), Diagnostics> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| {
        Diagnostics::one(Diagnostic::new(
            Location::Path(file.clone()),
            format!("cannot read the dataflow descriptor: {e}"),
        ))
    })?;
    Ok((parse(&file, &text)?, text))
}

fn load_error(file: &str, e: marked_yaml::LoadError) -> Diagnostic {
    use marked_yaml::LoadError as E;
    let (marker, message, help) = match &e {
        E::TopLevelMustBeMapping(m) => (
            Some(*m),
            "the top level must be a mapping".to_owned(),
            Some("start with `nodes:` (and optionally `name:`, `seed:`, `machines:`)"),
        ),
        E::TopLevelMustBeSequence(m) => (Some(*m), "the top level must be a list".into(), None),
        E::UnexpectedAnchor(m) => (
            Some(*m),
            "YAML anchors and aliases are not supported".into(),
            Some("write the value out where it is used"),
        ),
        E::MappingKeyMustBeScalar(m) => (Some(*m), "mapping keys must be plain text".into(), None),
        E::UnexpectedTag(m) => (Some(*m), "YAML tags are not supported".into(), None),
        E::ScanError(m, err) => (Some(*m), format!("malformed YAML: {err}"), None),
        E::DuplicateKey(_) => (None, e.to_string(), Some("each key may appear once")),
    };
    let location = marker
        .map(|m| Location::File {
            file: file.to_owned(),
            line: m.line(),
            column: m.column(),
        })
        .unwrap_or_else(|| Location::Path(file.to_owned()));
    let d = Diagnostic::new(location, message);
    match help {
        Some(h) => d.help(h),
        None => d,
    }
}

fn node_error(file: &str, e: &marked_yaml::FromNodeError) -> Diagnostic {
    let location = e
        .start_mark()
        .map(|m| Location::File {
            file: file.to_owned(),
            line: m.line(),
            column: m.column(),
        })
        .unwrap_or_else(|| Location::Path(file.to_owned()));
    let path = e.path().filter(|p| !p.is_empty() && *p != ".");
    match &**e {
        marked_yaml::Error::UnknownFieldError(field, expected, _) => {
            let mut d = Diagnostic::new(location, format!("unknown field `{field}`"));
            if let Some(p) = path {
                d = d.field(p);
            }
            let valid = expected.join("`, `");
            match crate::diagnostic::nearest(field, expected.iter().copied()) {
                Some(best) => d.help(format!("did you mean `{best}`? Valid fields: `{valid}`")),
                None => d.help(format!("valid fields here: `{valid}`")),
            }
        }
        other => {
            let mut d = Diagnostic::new(location, other.to_string());
            if let Some(p) = path {
                d = d.field(p);
            }
            d
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_with_locations() {
        let text = "seed: 3\nnodes:\n  - id: a\n    operator: counter\n    source: { timer: { period: 10ms, count: 2 } }\n  - id: b\n    operator: sink\n    inputs:\n      value: { from: a/n, trigger: latched }\n";
        let d = parse("x.yaml", text).unwrap();
        assert_eq!(d.seed.as_ref().unwrap().value, 3);
        assert_eq!(d.nodes.len(), 2);
        assert_eq!(d.nodes[1].operator.line, 7);
        assert_eq!(d.nodes[1].operator.column, 15);
        let (name, input) = d.nodes[1].inputs.first().unwrap();
        assert_eq!(name.value, "value");
        assert_eq!(input.trigger.as_ref().unwrap().value, Trigger::Latched);
        match &d.nodes[0].source.as_ref().unwrap().value {
            SourceSpec::Timer(t) => assert_eq!(t.period.value, "10ms"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_byte_order_mark_is_not_part_of_the_first_key() {
        let d = parse(
            "bom.yaml",
            "\u{feff}# yaml-language-server: $schema=x\nseed: 3\nnodes: []\n",
        )
        .unwrap();
        assert_eq!(d.seed.unwrap().value, 3);
    }

    #[test]
    fn once_source_is_a_plain_word() {
        let d = parse(
            "x.yaml",
            "nodes:\n  - id: a\n    operator: k\n    source: once\n",
        )
        .unwrap();
        assert!(matches!(
            d.nodes[0].source.as_ref().unwrap().value,
            SourceSpec::Once
        ));
    }

    #[test]
    fn unknown_field_is_located_and_suggested() {
        let err = parse(
            "x.yaml",
            "nodes:\n  - id: a\n    operator: k\n    inptus: {}\n",
        )
        .unwrap_err();
        let text = err.to_string();
        assert!(text.contains("x.yaml:4:5"), "{text}");
        assert!(text.contains("unknown field `inptus`"), "{text}");
        assert!(text.contains("did you mean `inputs`?"), "{text}");
    }

    #[test]
    fn malformed_yaml_is_located() {
        let err = parse("x.yaml", "nodes:\n  - id: [a\n").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("x.yaml:"), "{text}");
        assert!(text.contains("malformed YAML"), "{text}");
    }

    #[test]
    fn duplicate_keys_are_rejected() {
        let err = parse("x.yaml", "seed: 1\nseed: 2\nnodes: []\n").unwrap_err();
        assert!(err.to_string().contains("seed"), "{err}");
    }
}
