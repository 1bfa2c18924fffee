//! The inputs of a node: each resolved to the stream it reads, of the port's type, with its
//! trigger, queue and feedback checked; a reactive node needs them all connected.

use super::super::{
    DEFAULT_MAX_ITERATIONS, DEFAULT_QUEUE_DEPTH, Input, MAX_QUEUE_DEPTH, StreamRef,
};
use super::Validator;
use crate::descriptor::{InputSpec, Located, NodeSpec, Trigger};
use crate::diagnostic::{Diagnostic, nearest};
use dallebot_node::{OperatorSpec, PortSpec};

impl Validator<'_> {
    /// Every input resolved to the stream it reads, with its trigger, queue and feedback.
    pub(super) fn inputs(&mut self, n: &NodeSpec, id: &str, spec: &OperatorSpec) -> Vec<Input> {
        n.inputs
            .iter()
            .filter_map(|(name, input)| {
                let port = self.port(id, spec, name)?;
                let from = self.stream_of(id, name, input, port)?;
                Some(self.queue_and_feedback(id, name, input, from))
            })
            .collect()
    }

    /// The operator's input port of that name.
    fn port<'s>(
        &mut self,
        id: &str,
        spec: &'s OperatorSpec,
        name: &Located<String>,
    ) -> Option<&'s PortSpec> {
        let Some(port) = spec.input(&name.value) else {
            let known: Vec<&str> = spec.inputs.iter().map(|p| p.name).collect();
            let mut help = if known.is_empty() {
                format!("operator `{}` takes no inputs", spec.name)
            } else {
                format!("inputs of `{}`: {}", spec.name, known.join(", "))
            };
            if let Some(best) = nearest(&name.value, known.iter().copied()) {
                help = format!("did you mean `{best}`? {help}");
            }
            self.push(
                Diagnostic::new(
                    self.at(name),
                    format!("operator `{}` has no input `{}`", spec.name, name.value),
                )
                .node(id)
                .field("inputs")
                .help(help),
            );
            return None;
        };
        Some(port)
    }

    /// The stream an input reads (`node/output`), of the port's type.
    fn stream_of(
        &mut self,
        id: &str,
        name: &Located<String>,
        input: &InputSpec,
        port: &PortSpec,
    ) -> Option<StreamRef> {
        let field = format!("inputs.{}.from", name.value);
        let Some((up_id, up_out)) = input.from.value.split_once('/') else {
            self.push(
                Diagnostic::new(
                    self.at(&input.from),
                    format!("`{}` is not a stream name", input.from.value),
                )
                .node(id)
                .field(field)
                .help("write `node/output`, e.g. `tick/n`"),
            );
            return None;
        };
        let Some(&up) = self.ids.get(up_id) else {
            let mut help = format!(
                "nodes: {}",
                self.ids.keys().copied().collect::<Vec<_>>().join(", ")
            );
            if let Some(best) = nearest(up_id, self.ids.keys().copied()) {
                help = format!("did you mean `{best}`? {help}");
            }
            self.push(
                Diagnostic::new(self.at(&input.from), format!("no node `{up_id}`"))
                    .node(id)
                    .field(field)
                    .help(help),
            );
            return None;
        };
        let up_spec = self.specs[up]?;
        let Some(output) = up_spec.outputs.iter().position(|p| p.name == up_out) else {
            let known: Vec<String> = up_spec.outputs.iter().map(|p| p.signature()).collect();
            let mut help = format!(
                "outputs of `{up_id}` ({}): {}",
                up_spec.name,
                known.join(", ")
            );
            if let Some(best) = nearest(up_out, up_spec.outputs.iter().map(|p| p.name)) {
                help = format!("did you mean `{up_id}/{best}`? {help}");
            }
            self.push(
                Diagnostic::new(
                    self.at(&input.from),
                    format!("node `{up_id}` has no output `{up_out}`"),
                )
                .node(id)
                .field(field)
                .help(help),
            );
            return None;
        };
        let out_port = &up_spec.outputs[output];
        if out_port.type_name != port.type_name || out_port.type_version != port.type_version {
            self.push(
                Diagnostic::new(
                    self.at(&input.from),
                    format!(
                        "type mismatch: `{}` carries `{}` but input `{}` takes `{}`",
                        input.from.value, out_port.type_name, name.value, port.type_name
                    ),
                )
                .node(id)
                .field(field)
                .help(format!("connect a stream of type `{}`", port.type_name)),
            );
            return None;
        }
        Some(StreamRef { node: up, output })
    }

    /// The input's trigger, queue and feedback settings, checked.
    fn queue_and_feedback(
        &mut self,
        id: &str,
        name: &Located<String>,
        input: &InputSpec,
        from: StreamRef,
    ) -> Input {
        let trigger = input.trigger.as_ref().map(|t| t.value).unwrap_or_default();
        let feedback = input.feedback.as_ref().is_some_and(|f| f.value);
        if feedback && trigger != Trigger::Any {
            self.push(
                Diagnostic::new(
                    self.at(input.trigger.as_ref().expect("non-default trigger is set")),
                    format!("a feedback input must trigger `any`, not `{trigger}`"),
                )
                .node(id)
                .field(format!("inputs.{}.trigger", name.value))
                .help("remove `trigger` from the feedback input"),
            );
        }
        if let Some(mi) = &input.max_iterations {
            if !feedback {
                self.push(
                    Diagnostic::new(
                        self.at(mi),
                        "`max_iterations` only applies to a feedback input",
                    )
                    .node(id)
                    .field(format!("inputs.{}.max_iterations", name.value))
                    .help("add `feedback: true` or remove `max_iterations`"),
                );
            } else if mi.value == 0 {
                self.push(
                    Diagnostic::new(self.at(mi), "`max_iterations` must be at least 1")
                        .node(id)
                        .field(format!("inputs.{}.max_iterations", name.value)),
                );
            }
        }
        let depth = input
            .queue
            .as_ref()
            .and_then(|q| q.depth.as_ref())
            .map(|q| (q.value, Some(q)))
            .unwrap_or((DEFAULT_QUEUE_DEPTH, None));
        let bad_depth = match depth.0 {
            0 => Some("queue depth must be at least 1".to_owned()),
            d if d > MAX_QUEUE_DEPTH => Some(format!(
                "queue depth {d} is more than {MAX_QUEUE_DEPTH}: a queue's slots are allocated when the run starts"
            )),
            _ => None,
        };
        if let Some(message) = bad_depth {
            self.push(
                Diagnostic::new(self.at(depth.1.expect("a bad depth is set")), message)
                    .node(id)
                    .field(format!("inputs.{}.queue.depth", name.value)),
            );
        }
        let mode = input
            .queue
            .as_ref()
            .and_then(|q| q.mode.as_ref())
            .map(|m| m.value)
            .unwrap_or_default();
        Input {
            name: name.value.clone(),
            from,
            trigger,
            depth: depth.0,
            mode,
            feedback: feedback.then(|| {
                input
                    .max_iterations
                    .as_ref()
                    .map(|m| m.value)
                    .unwrap_or(DEFAULT_MAX_ITERATIONS)
            }),
        }
    }

    /// A reactive node needs every input connected and one that triggers.
    pub(super) fn connected(
        &mut self,
        n: &NodeSpec,
        id: &str,
        spec: &OperatorSpec,
        inputs: &[Input],
    ) {
        if n.source.is_none() {
            for port in &spec.inputs {
                if !n.inputs.keys().any(|k| k.value == port.name) {
                    self.push(
                        Diagnostic::new(
                            self.at(&n.id),
                            format!("input `{}` is not connected", port.signature()),
                        )
                        .node(id)
                        .field("inputs")
                        .help(format!(
                            "add `{}: {{ from: NODE/OUTPUT }}` under `inputs`",
                            port.name
                        )),
                    );
                }
            }
            if !inputs.is_empty() && inputs.iter().all(|i| i.trigger == Trigger::Latched) {
                self.push(
                    Diagnostic::new(
                        self.at(&n.id),
                        "every input is latched, so the node never reacts",
                    )
                    .node(id)
                    .field("inputs")
                    .help("let at least one input trigger (`any` or `all`)"),
                );
            }
        }
    }
}
