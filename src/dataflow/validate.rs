//! Validation of a parsed descriptor into a [`Dataflow`]: machines, nodes and operators,
//! sources, inputs, parameters, shared memory and loops, each a method of the validator.

use super::{Dataflow, Machine, Node, Override, ShmSettings, Source, parse_size};
use crate::descriptor::{Descriptor, Located, NodeSpec, SourceSpec};
use crate::diagnostic::{Diagnostic, Diagnostics, Location, nearest};
use dallebot_node::{OperatorSpec, Params, Registry};
use std::collections::BTreeMap;

mod inputs;
mod loops;

/// Resolves and checks a parsed descriptor; every problem is reported, not just the first.
pub(super) fn validate(
    file: &str,
    default_name: &str,
    d: &Descriptor,
    descriptor_text: String,
    registry: &Registry,
    overrides: &[Override],
) -> Result<Dataflow, Diagnostics> {
    let mut v = Validator {
        file,
        d,
        registry,
        overrides,
        errors: Vec::new(),
        ids: BTreeMap::new(),
        specs: Vec::new(),
    };
    if let Some(n) = d.nodes.get(MAX_NODES) {
        // Checked first: validating tens of thousands of nodes only to refuse them is slow.
        return Err(Diagnostics::one(Diagnostic::new(
            v.at(&n.id),
            format!(
                "{} nodes, more than the {MAX_NODES} a dataflow may have: each node runs as a thread, or a process of its own",
                d.nodes.len()
            ),
        )));
    }
    let machines = v.machines();
    v.ids_and_operators(&machines);
    let mut nodes = Vec::new();
    for (i, n) in d.nodes.iter().enumerate() {
        let Some(spec) = v.specs[i] else { continue };
        let id = n.id.value.as_str();
        let source = v.source(n, id, spec);
        let inputs = v.inputs(n, id, spec);
        if n.source.is_none() {
            v.connected(n, id, spec, &inputs);
        }
        let params = v.params(i, n, id, spec);
        nodes.push(Node {
            id: id.to_owned(),
            spec: spec.clone(),
            params,
            source,
            inputs,
            machine: n.machine.as_ref().map(|m| m.value.clone()),
        });
    }
    v.override_nodes();
    let shm = v.shm();
    if v.errors.is_empty() {
        v.loops(&nodes);
    }
    if !v.errors.is_empty() {
        return Err(Diagnostics(v.errors));
    }
    let name = d
        .name
        .as_ref()
        .map(|n| n.value.clone())
        .unwrap_or_else(|| default_name.to_owned());
    Ok(Dataflow {
        name,
        seed: d.seed.as_ref().map(|s| s.value).unwrap_or(0),
        nodes,
        machines,
        descriptor_text,
        overrides: overrides.to_vec(),
        shm,
    })
}

/// Collects what is wrong with a descriptor, section by section.
struct Validator<'a> {
    file: &'a str,
    d: &'a Descriptor,
    registry: &'a Registry,
    overrides: &'a [Override],
    errors: Vec<Diagnostic>,
    /// Node id -> index, for the first node of each id.
    ids: BTreeMap<&'a str, usize>,
    /// Each node's operator, `None` where it is unknown.
    specs: Vec<Option<&'a OperatorSpec>>,
}

impl<'a> Validator<'a> {
    fn at<T>(&self, v: &Located<T>) -> Location {
        v.at(self.file)
    }

    fn push(&mut self, d: Diagnostic) {
        self.errors.push(d);
    }

    /// The machines, each name once, every endpoint well-formed.
    fn machines(&mut self) -> Vec<Machine> {
        let d = self.d;
        let mut machines: Vec<Machine> = Vec::new();
        for m in &d.machines {
            if !is_name(&m.name.value) {
                self.push(
                    Diagnostic::new(
                        self.at(&m.name),
                        format!("`{}` is not a valid machine name", m.name.value),
                    )
                    .field("machines.name")
                    .help("use letters, digits, `-` and `_`, at most 64 (it names keys on the network)"),
                );
            }
            if machines.iter().any(|x| x.name == m.name.value) {
                self.push(
                    Diagnostic::new(
                        self.at(&m.name),
                        format!("machine `{}` is declared twice", m.name.value),
                    )
                    .field("machines.name")
                    .help("give each machine a unique name"),
                );
                continue;
            }
            for e in &m.endpoints {
                if let Err(why) = check_endpoint(&e.value) {
                    self.push(
                        Diagnostic::new(self.at(e), format!("bad endpoint `{}`: {why}", e.value))
                            .field(format!("machines.{}.endpoints", m.name.value)),
                    );
                }
            }
            machines.push(Machine {
                name: m.name.value.clone(),
                endpoints: m.endpoints.iter().map(|e| e.value.clone()).collect(),
            });
        }
        machines
    }

    /// Node ids and operators first: inputs refer to other nodes' outputs.
    fn ids_and_operators(&mut self, machines: &[Machine]) {
        let d = self.d;
        for (i, n) in d.nodes.iter().enumerate() {
            let id = &n.id.value;
            if !is_name(id) {
                self.push(
                    Diagnostic::new(self.at(&n.id), format!("`{id}` is not a valid node id"))
                        .field("id")
                        .help("use letters, digits, `-` and `_`, at most 64 (no `/`, `.`, `*` or spaces)"),
                );
            }
            if let Some(first) = self.ids.get(id.as_str()) {
                let first_line = d.nodes[*first].id.line;
                self.push(
                    Diagnostic::new(self.at(&n.id), format!("duplicate node id `{id}`"))
                        .node(id)
                        .field("id")
                        .help(format!(
                            "it is first used on line {first_line}; node ids must be unique"
                        )),
                );
            } else {
                self.ids.insert(id, i);
            }
            let spec = self.registry.get(&n.operator.value);
            if spec.is_none() {
                let known: Vec<&str> = self.registry.names().collect();
                let mut help = format!("known operators: {}", known.join(", "));
                if let Some(best) = nearest(&n.operator.value, known.iter().copied()) {
                    help = format!("did you mean `{best}`? {help}");
                }
                self.push(
                    Diagnostic::new(
                        self.at(&n.operator),
                        format!("unknown operator `{}`", n.operator.value),
                    )
                    .node(id)
                    .field("operator")
                    .help(help),
                );
            }
            self.specs.push(spec);
            if let Some(m) = &n.machine
                && !machines.iter().any(|x| x.name == m.value)
            {
                let names: Vec<&str> = machines.iter().map(|x| x.name.as_str()).collect();
                let help = if names.is_empty() {
                    "declare it under `machines:` (with its endpoints), or remove `machine`"
                        .to_owned()
                } else {
                    format!("declared machines: {}", names.join(", "))
                };
                self.push(
                    Diagnostic::new(self.at(m), format!("machine `{}` is not declared", m.value))
                        .node(id)
                        .field("machine")
                        .help(help),
                );
            }
        }
    }

    /// Source or reactive: a source has no inputs, a reactive node has some.
    fn source(&mut self, n: &NodeSpec, id: &str, spec: &OperatorSpec) -> Option<Source> {
        let source = match &n.source {
            None => None,
            Some(s) => {
                match &s.value {
                    SourceSpec::Once => Some(Source::Once),
                    SourceSpec::Timer(t) => match parse_duration(&t.period.value) {
                        Ok(period) => {
                            let count = t.count.as_ref().map(|c| c.value);
                            if let Err(why) = timer_in_range(period, count) {
                                self.push(
                                    Diagnostic::new(self.at(&t.period), why)
                                        .node(id)
                                        .field("source.timer"),
                                );
                            }
                            if count == Some(0) {
                                self.push(
                            Diagnostic::new(self.at(t.count.as_ref().expect("count is set")), "a timer needs at least one tick")
                                .node(id)
                                .field("source.timer.count")
                                .help("set `count` to 1 or more, or omit it to tick until stopped"),
                        );
                            }
                            Some(Source::Timer { period, count })
                        }
                        Err(why) => {
                            self.push(
                                Diagnostic::new(
                                    self.at(&t.period),
                                    format!("bad period `{}`: {why}", t.period.value),
                                )
                                .node(id)
                                .field("source.timer.period")
                                .help("write a duration such as `10ms`, `1s` or `250us`"),
                            );
                            None
                        }
                    },
                }
            }
        };
        if let Some(s) = n.source.as_ref().filter(|_| !n.inputs.is_empty()) {
            self.push(
                Diagnostic::new(self.at(s), "a node with inputs cannot also be a source")
                    .node(id)
                    .field("source")
                    .help("remove `source` (the node reacts to its inputs) or remove its inputs"),
            );
        }
        if n.source.is_none() && n.inputs.is_empty() {
            let help = if spec.inputs.is_empty() {
                "add `source: once` or `source: { timer: { period: 10ms, count: 10 } }`".to_owned()
            } else {
                let names: Vec<String> = spec.inputs.iter().map(|p| p.signature()).collect();
                format!("connect its inputs ({})", names.join(", "))
            };
            self.push(
                Diagnostic::new(
                    self.at(&n.id),
                    "the node has no inputs and no source, so it never reacts",
                )
                .node(id)
                .help(help),
            );
        }
        source
    }

    /// Parameters: descriptor values, then overrides, then defaults.
    fn params(&mut self, i: usize, n: &NodeSpec, id: &str, spec: &OperatorSpec) -> Params {
        for (name, _) in n
            .params
            .iter()
            .filter(|(k, _)| spec.param(&k.value).is_none())
        {
            self.push(unknown_param(spec, id, &name.value, self.at(name)));
        }
        for o in self.overrides.iter().filter(|o| o.node == id) {
            if spec.param(&o.param).is_none() {
                let at = Location::Argument(format!("--set {o}"));
                self.push(unknown_param(spec, id, &o.param, at));
            }
        }
        let mut params = BTreeMap::new();
        for p in &spec.params {
            let (text, at) = match (self.given(i, spec, p.name), &p.default) {
                (Some((text, at)), _) => match self.dereference(text) {
                    Ok(text) => (text, at),
                    Err(why) => {
                        self.push(
                            Diagnostic::new(at, why)
                                .node(id)
                                .field(format!("params.{}", p.name))
                                .help("a value `${node.param}` takes another node's parameter (after `--set`): name a node of the descriptor and one of its parameters that has a value of its own"),
                        );
                        continue;
                    }
                },
                (None, Some(default)) => {
                    (default.to_string(), Location::Path(self.file.to_owned()))
                }
                (None, None) => {
                    self.push(
                        Diagnostic::new(
                            self.at(&n.id),
                            format!("parameter `{}` is required", p.name),
                        )
                        .node(id)
                        .field("params")
                        .help(format!(
                            "add `{}: ...` under `params` ({}: {})",
                            p.name,
                            p.kind.name(),
                            p.doc
                        )),
                    );
                    continue;
                }
            };
            match p.kind.parse(&text) {
                Ok(value) => match p.out_of_bounds(&value) {
                    None => {
                        params.insert(p.name.to_owned(), value);
                    }
                    Some(why) => self.push(
                        Diagnostic::new(at, why)
                            .node(id)
                            .field(format!("params.{}", p.name))
                            .help(p.doc),
                    ),
                },
                Err(why) => self.push(
                    Diagnostic::new(at, why)
                        .node(id)
                        .field(format!("params.{}", p.name))
                        .help(p.doc),
                ),
            }
        }
        Params(params)
    }

    /// A parameter's text as given to node `i`: its last `--set`, else the descriptor's.
    fn given(&self, i: usize, spec: &OperatorSpec, name: &str) -> Option<(String, Location)> {
        let node = &self.d.nodes[i];
        let is = |given: &str| spec.param(given).is_some_and(|p| p.name == name);
        if let Some(o) = self
            .overrides
            .iter()
            .rev()
            .find(|o| o.node == node.id.value && is(&o.param))
        {
            return Some((o.value.clone(), Location::Argument(format!("--set {o}"))));
        }
        node.params
            .iter()
            .find(|(k, _)| is(&k.value))
            .map(|(_, v)| (v.value.clone(), self.at(v)))
    }

    /// `text`, or for a `${node.param}` the value of the parameter it names (as given, or
    /// the operator's default), which must be a value, not another reference.
    fn dereference(&self, text: String) -> Result<String, String> {
        let Some((node, param)) = reference(&text) else {
            return Ok(text);
        };
        let Some(&i) = self.ids.get(node) else {
            return Err(format!("`${{{node}.{param}}}`: no node `{node}`"));
        };
        let Some((spec, p)) = self.specs[i].and_then(|spec| Some((spec, spec.param(param)?)))
        else {
            return Err(format!(
                "`${{{node}.{param}}}`: node `{node}` has no parameter `{param}`"
            ));
        };
        let value = self
            .given(i, spec, p.name)
            .map(|(text, _)| text)
            .or_else(|| p.default.as_ref().map(|d| d.to_string()))
            .ok_or_else(|| format!("`${{{node}.{param}}}` has no value"))?;
        if reference(&value).is_some() {
            return Err(format!(
                "`${{{node}.{param}}}` is itself a reference (`{value}`): refer to the parameter it names"
            ));
        }
        Ok(value)
    }

    /// Every `--set` names a node of the descriptor.
    fn override_nodes(&mut self) {
        for o in self.overrides {
            if !self.ids.contains_key(o.node.as_str()) {
                let mut d = Diagnostic::new(
                    Location::Argument(format!("--set {o}")),
                    format!("no node `{}`", o.node),
                );
                if let Some(best) = nearest(&o.node, self.ids.keys().copied()) {
                    d = d.help(format!("did you mean `{best}`?"));
                }
                self.push(d);
            }
        }
    }

    /// Shared-memory settings.
    fn shm(&mut self) -> ShmSettings {
        let mut shm = ShmSettings::default();
        if let Some(s) = &self.d.shm {
            if let Some(fc) = &s.frame_capacity {
                match parse_size(&fc.value) {
                    Ok(n) => shm.frame_capacity = n,
                    Err(why) => self.push(
                        Diagnostic::new(self.at(fc), why)
                            .field("shm.frame_capacity")
                            .help("write a size such as `4MiB`"),
                    ),
                }
            }
            if let Some(lp) = &s.loan_pool {
                if lp.value == 0 {
                    self.push(
                        Diagnostic::new(self.at(lp), "the loan pool needs at least 1 sample")
                            .field("shm.loan_pool"),
                    );
                }
                shm.loan_pool = lp.value.max(1);
            }
        }
        shm
    }
}

/// A node id or machine name: it is part of keys on the network and of shared-memory
/// names, so only letters, digits, `-` and `_` (no key-expression or path characters).
fn is_name(text: &str) -> bool {
    (1..=64).contains(&text.len())
        && text
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// The most nodes a dataflow may have.
const MAX_NODES: usize = 1024;

/// The longest timer period: a day.
const MAX_PERIOD_NS: u64 = 86_400 * 1_000_000_000;
/// How far a bounded timer may run in logical time: a hundred years, well inside the
/// logical clock's nanoseconds (which end after about 584 years).
const MAX_TIMER_NS: u64 = 100 * 365 * 86_400 * 1_000_000_000;

/// A timer's ticks must stay inside the logical clock, or it stops early without a word.
fn timer_in_range(period: u64, count: Option<u64>) -> Result<(), String> {
    if period > MAX_PERIOD_NS {
        return Err(format!(
            "a timer period of {} is longer than a day",
            humantime::format_duration(std::time::Duration::from_nanos(period))
        ));
    }
    match count.map(|c| period.checked_mul(c)) {
        Some(None) | Some(Some(MAX_TIMER_NS..)) => Err(format!(
            "{} ticks of {} run past a hundred years of logical time",
            count.unwrap_or_default(),
            humantime::format_duration(std::time::Duration::from_nanos(period))
        )),
        _ => Ok(()),
    }
}

fn parse_duration(text: &str) -> Result<u64, String> {
    let d = humantime::parse_duration(text.trim()).map_err(|e| e.to_string())?;
    let ns = u64::try_from(d.as_nanos()).map_err(|_| "too long".to_owned())?;
    if ns == 0 {
        return Err("must be longer than zero".into());
    }
    Ok(ns)
}

fn check_endpoint(text: &str) -> Result<(), String> {
    let (proto, addr) = text
        .split_once('/')
        .ok_or("expected `PROTOCOL/HOST:PORT`, e.g. `tcp/192.168.1.20:7447`")?;
    if !matches!(proto, "tcp" | "tls" | "udp" | "quic") {
        return Err(format!(
            "unknown protocol `{proto}`; use tcp, tls, udp or quic"
        ));
    }
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or("missing `:PORT`, e.g. `tcp/192.168.1.20:7447`")?;
    if host.is_empty() {
        return Err("missing host".into());
    }
    port.parse::<u16>()
        .map_err(|_| format!("`{port}` is not a port number"))?;
    Ok(())
}

/// `(node, param)` when `text` is a whole `${node.param}`.
fn reference(text: &str) -> Option<(&str, &str)> {
    text.trim()
        .strip_prefix("${")?
        .strip_suffix('}')?
        .split_once('.')
}

fn unknown_param(spec: &OperatorSpec, id: &str, name: &str, at: Location) -> Diagnostic {
    let known: Vec<&str> = spec.params.iter().map(|p| p.name).collect();
    let mut help = if known.is_empty() {
        format!("operator `{}` takes no parameters", spec.name)
    } else {
        format!("parameters of `{}`: {}", spec.name, known.join(", "))
    };
    if let Some(best) = nearest(name, known.iter().copied()) {
        help = format!("did you mean `{best}`? {help}");
    }
    Diagnostic::new(
        at,
        format!("operator `{}` has no parameter `{name}`", spec.name),
    )
    .node(id)
    .field("params")
    .help(help)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataflow::DEFAULT_QUEUE_DEPTH;
    use crate::descriptor::Trigger;

    fn errors(text: &str) -> String {
        Dataflow::from_text("d.yaml", text, &crate::registry(), &[])
            .expect_err("invalid")
            .to_string()
    }

    #[test]
    fn machines_and_endpoints_are_checked() {
        let e = errors(
            "machines:\n  - name: gpu\n    endpoints: [tcp/10.0.0.2]\n  - name: gpu\nnodes:\n  - id: k\n    operator: counter\n    source: once\n    machine: arm\n",
        );
        assert!(e.contains("d.yaml:3:17"), "{e}");
        assert!(e.contains("missing `:PORT`"), "{e}");
        assert!(e.contains("machine `gpu` is declared twice"), "{e}");
        assert!(e.contains("machine `arm` is not declared"), "{e}");
        assert!(e.contains("declared machines: gpu"), "{e}");
        // Names become parts of network keys: wildcards and separators are refused.
        let e = errors(
            "machines:\n  - name: \"arm/*\"\n    endpoints: [tcp/10.0.0.2:7447]\nnodes:\n  - id: \"k*\"\n    operator: counter\n    source: once\n",
        );
        assert!(e.contains("`arm/*` is not a valid machine name"), "{e}");
        assert!(e.contains("`k*` is not a valid node id"), "{e}");
    }

    #[test]
    fn sources_are_checked() {
        let e = errors(
            "nodes:\n  - id: a\n    operator: counter\n    source: { timer: { period: soon } }\n  - id: b\n    operator: counter\n    source: { timer: { period: 1ms, count: 0 } }\n  - id: c\n    operator: counter\n",
        );
        assert!(e.contains("bad period `soon`"), "{e}");
        assert!(e.contains("a timer needs at least one tick"), "{e}");
        assert!(
            e.contains("node `c`: the node has no inputs and no source"),
            "{e}"
        );
        // Once two ticks and a silent exit 0.
        let e = errors(
            "nodes:\n  - id: a\n    operator: counter\n    source: { timer: { period: 10000000000s, count: 20 } }\n  - id: b\n    operator: counter\n    source: { timer: { period: 1h, count: 10000000 } }\n",
        );
        assert!(e.contains("is longer than a day"), "{e}");
        assert!(
            e.contains("10000000 ticks of 1h run past a hundred years"),
            "{e}"
        );
        // 33,000 nodes once panicked spawning their threads.
        let many: String = (0..1100)
            .map(|i| format!("  - id: n{i}\n    operator: counter\n    source: once\n"))
            .collect();
        let e = errors(&format!("nodes:\n{many}"));
        assert!(e.contains("1100 nodes, more than the 1024"), "{e}");
        let e = errors(
            "nodes:\n  - id: a\n    operator: counter\n    source: once\n  - id: b\n    operator: square\n    source: once\n    inputs:\n      n: { from: a/n }\n",
        );
        assert!(
            e.contains("a node with inputs cannot also be a source"),
            "{e}"
        );
    }

    #[test]
    fn numbers_out_of_bounds_are_refused_with_the_range_and_what_the_number_means() {
        // A margin of 10000 px once took 5 GB and a minute before anything said so.
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/dataflow.yaml")).unwrap();
        let o = [
            Override::parse("prompt.movable_margin=10000").unwrap(),
            Override::parse("imagine.count=0").unwrap(),
        ];
        let e = Dataflow::from_text("dataflow.yaml", &text, &crate::registry(), &o)
            .expect_err("out of bounds")
            .to_string();
        assert!(
            e.contains("`--set prompt.movable_margin=10000`: node `prompt`, field `params.movable_margin`: `10000` is out of range: `movable_margin` is from 0 to 256"),
            "{e}"
        );
        assert!(
            e.contains("pixels by which movable objects are grown"),
            "{e}"
        );
        assert!(e.contains("`count` is from 1 to 64"), "{e}");
    }

    #[test]
    fn every_default_is_within_its_bounds() {
        for spec in crate::registry().specs() {
            for p in &spec.params {
                let Some(default) = &p.default else { continue };
                let value = p.kind.parse(default).unwrap();
                assert_eq!(p.out_of_bounds(&value), None, "{}.{}", spec.name, p.name);
            }
        }
    }

    #[test]
    fn a_valid_dataflow_resolves_everything() {
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/basics.yaml"))
                .unwrap();
        let o = vec![Override::parse("scale.offset=3").unwrap()];
        let df = Dataflow::from_text("basics.yaml", &text, &crate::registry(), &o).unwrap();
        assert_eq!(df.seed, 7);
        let scale = &df.nodes[df.node_index("scale").unwrap()];
        assert_eq!(scale.params.f64("offset").unwrap(), 3.0);
        assert_eq!(scale.inputs[1].trigger, Trigger::Latched);
        let newton = &df.nodes[df.node_index("newton").unwrap()];
        assert_eq!(newton.inputs[1].feedback, Some(32));
        assert_eq!(newton.inputs[0].depth, DEFAULT_QUEUE_DEPTH);
        let ranks = df.topological_ranks();
        assert!(ranks[df.node_index("tick").unwrap()] < ranks[df.node_index("sum").unwrap()]);
        assert!(
            ranks[df.node_index("newton").unwrap()] < ranks[df.node_index("converged").unwrap()]
        );
    }

    const TICK: &str = "nodes:\n  - id: tick\n    operator: counter\n    source: once\n";

    #[test]
    fn inputs_are_resolved_and_checked() {
        let e = errors(&format!(
            "{TICK}  - id: sq\n    operator: square\n    inputs:\n      m: {{ from: tick/n }}\n"
        ));
        assert!(e.contains("operator `square` has no input `m`"), "{e}");
        let e = errors(&format!(
            "{TICK}  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: tick }}\n"
        ));
        assert!(e.contains("`tick` is not a stream name"), "{e}");
        let e = errors(&format!(
            "{TICK}  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: tock/n }}\n"
        ));
        assert!(
            e.contains("no node `tock`") && e.contains("did you mean `tick`?"),
            "{e}"
        );
        let e = errors(&format!(
            "{TICK}  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: tick/m }}\n"
        ));
        assert!(e.contains("node `tick` has no output `m`"), "{e}");
        let e = errors(&format!(
            "{TICK}  - id: k\n    operator: constant\n    source: once\n    params: {{ value: 1 }}\n  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: k/value }}\n"
        ));
        assert!(e.contains("type mismatch"), "{e}");
        let e = errors(&format!(
            "{TICK}  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: tick/n, max_iterations: 3, queue: {{ depth: 0 }} }}\n"
        ));
        assert!(
            e.contains("`max_iterations` only applies to a feedback input"),
            "{e}"
        );
        assert!(e.contains("queue depth must be at least 1"), "{e}");
        // Once an abort allocating 32 TB, and a panic on the channel's capacity.
        for depth in ["1000000000000", "18446744073709551615"] {
            let e = errors(&format!(
                "{TICK}  - id: sq\n    operator: square\n    inputs:\n      n: {{ from: tick/n, queue: {{ depth: {depth} }} }}\n"
            ));
            assert!(
                e.contains(&format!("queue depth {depth} is more than 100000")),
                "{e}"
            );
        }
    }

    #[test]
    fn a_reactive_node_needs_every_input_and_a_trigger() {
        let e = errors(&format!(
            "{TICK}  - id: s\n    operator: scale\n    inputs:\n      n: {{ from: tick/n, trigger: latched }}\n"
        ));
        assert!(e.contains("input `gain: f64` is not connected"), "{e}");
        assert!(e.contains("every input is latched"), "{e}");
    }

    #[test]
    fn parameters_come_from_the_descriptor_then_overrides_then_defaults() {
        let e = errors(&format!(
            "{TICK}  - id: k\n    operator: constant\n    source: once\n"
        ));
        assert!(e.contains("parameter `value` is required"), "{e}");
        let e = errors(&format!(
            "{TICK}  - id: k\n    operator: constant\n    source: once\n    params: {{ value: lots, colour: red }}\n"
        ));
        assert!(
            e.contains("operator `constant` has no parameter `colour`"),
            "{e}"
        );
        assert!(e.contains("params.value"), "{e}");
        let text = format!(
            "{TICK}  - id: k\n    operator: constant\n    source: once\n    params: {{ value: 1 }}\n"
        );
        let set = |o: &str| vec![Override::parse(o).unwrap()];
        let df =
            Dataflow::from_text("d.yaml", &text, &crate::registry(), &set("k.value=2.5")).unwrap();
        assert_eq!(df.nodes[1].params.f64("value").unwrap(), 2.5);
        let e = Dataflow::from_text("d.yaml", &text, &crate::registry(), &set("kk.value=2"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no node `kk`") && e.contains("did you mean `k`?"),
            "{e}"
        );
    }

    #[test]
    fn a_parameter_may_take_another_nodes_value_after_overrides() {
        let text = |j: &str| {
            format!(
                "{TICK}  - id: k\n    operator: constant\n    source: once\n    params: {{ value: 1 }}\n  - id: j\n    operator: constant\n    source: once\n    params: {{ value: \"{j}\" }}\n"
            )
        };
        let load = |text: &str, set: &[&str]| {
            let set: Vec<Override> = set.iter().map(|o| Override::parse(o).unwrap()).collect();
            Dataflow::from_text("d.yaml", text, &crate::registry(), &set)
        };
        let value = |df: &Dataflow| df.nodes[2].params.f64("value").unwrap();
        assert_eq!(value(&load(&text("${k.value}"), &[]).unwrap()), 1.0);
        let df = load(&text("${k.value}"), &["k.value=2", "k.value=2.5"]).unwrap();
        assert_eq!(value(&df), 2.5, "the last override, as for the node itself");
        // A `--set` of the referring node itself wins over its reference.
        let df = load(&text("${k.value}"), &["j.value=7"]).unwrap();
        assert_eq!(value(&df), 7.0);
        for (j, says) in [
            ("${kk.value}", "no node `kk`"),
            ("${k.colour}", "node `k` has no parameter `colour`"),
            ("${j.value}", "is itself a reference"),
        ] {
            let e = load(&text(j), &[]).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("params.value"), "{j}: {e}");
        }
    }

    #[test]
    fn shared_memory_settings_are_checked() {
        let e = errors(&format!(
            "shm: {{ frame_capacity: huge, loan_pool: 0 }}\n{TICK}"
        ));
        assert!(e.contains("shm.frame_capacity"), "{e}");
        assert!(e.contains("the loan pool needs at least 1 sample"), "{e}");
        let df = Dataflow::from_text(
            "d.yaml",
            &format!("shm: {{ frame_capacity: 2MiB }}\n{TICK}"),
            &crate::registry(),
            &[],
        )
        .unwrap();
        assert_eq!(df.shm.frame_capacity, 2 * 1024 * 1024);
    }
}
