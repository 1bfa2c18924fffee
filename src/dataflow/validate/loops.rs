//! The loop rules: cycles only through a feedback input, and a feedback input must close
//! one. Reported edge by edge, at the input that closes the cycle.

use super::super::Node;
use super::Validator;
use crate::diagnostic::{Diagnostic, Location};

/// Non-feedback edges: upstream node -> (downstream node, input index).
type Edges = Vec<Vec<(usize, usize)>>;

impl Validator<'_> {
    /// Cycles are allowed only through a feedback input; a feedback input must close one.
    pub(super) fn loops(&mut self, nodes: &[Node]) {
        let n = nodes.len();
        let mut edges: Edges = vec![Vec::new(); n];
        for (down, node) in nodes.iter().enumerate() {
            for (k, input) in node.inputs.iter().enumerate() {
                if input.feedback.is_none() {
                    edges[input.from.node].push((down, k));
                }
            }
        }
        if !self.undeclared_cycle(nodes, &edges) {
            self.unclosed_feedback(nodes, &edges);
        }
    }

    /// Reports the first cycle without a feedback input; whether there was one.
    fn undeclared_cycle(&mut self, nodes: &[Node], edges: &Edges) -> bool {
        let n = nodes.len();
        // Depth-first search with an explicit path, so a cycle can be reported edge by edge.
        #[derive(Clone, Copy, PartialEq)]
        enum Mark {
            New,
            OnPath,
            Done,
        }
        let mut mark = vec![Mark::New; n];
        for start in 0..n {
            if mark[start] != Mark::New {
                continue;
            }
            let mut stack: Vec<(usize, usize)> = vec![(start, 0)];
            mark[start] = Mark::OnPath;
            while let Some(&mut (at, ref mut next)) = stack.last_mut() {
                if *next < edges[at].len() {
                    let (down, k) = edges[at][*next];
                    *next += 1;
                    match mark[down] {
                        Mark::New => {
                            mark[down] = Mark::OnPath;
                            stack.push((down, 0));
                        }
                        Mark::OnPath => {
                            let from = stack
                                .iter()
                                .position(|(x, _)| *x == down)
                                .expect("on the path");
                            let mut hops: Vec<String> = stack[from..]
                                .windows(2)
                                .map(|w| {
                                    let (a, ea) = w[0];
                                    let (b, kb) = edges[a][ea - 1];
                                    debug_assert_eq!(b, w[1].0);
                                    hop(nodes, b, kb)
                                })
                                .collect();
                            hops.push(hop(nodes, down, k));
                            let input = &nodes[down].inputs[k];
                            let loc = self.input_location(down, &input.name);
                            self.push(
                                Diagnostic::new(loc, format!("undeclared cycle: {}", hops.join(" -> ")))
                                    .node(&nodes[down].id)
                                    .field(format!("inputs.{}", input.name))
                                    .help("mark one input on the loop `feedback: true`: its messages then arrive at the next iteration"),
                            );
                            return true;
                        }
                        Mark::Done => {}
                    }
                } else {
                    mark[at] = Mark::Done;
                    stack.pop();
                }
            }
        }
        false
    }

    /// Each feedback input must be reachable from its own node.
    fn unclosed_feedback(&mut self, nodes: &[Node], edges: &Edges) {
        let n = nodes.len();
        for (down, node) in nodes.iter().enumerate() {
            for input in node.inputs.iter().filter(|i| i.feedback.is_some()) {
                let mut seen = vec![false; n];
                let mut todo = vec![down];
                while let Some(x) = todo.pop() {
                    if std::mem::replace(&mut seen[x], true) {
                        continue;
                    }
                    todo.extend(edges[x].iter().map(|(y, _)| *y));
                }
                if !seen[input.from.node] {
                    let loc = self.input_location(down, &input.name);
                    self.push(
                        Diagnostic::new(
                            loc,
                            format!(
                                "input `{}` is declared feedback, but `{}` does not depend on `{}`",
                                input.name, nodes[input.from.node].id, node.id
                            ),
                        )
                        .node(&node.id)
                        .field(format!("inputs.{}.feedback", input.name))
                        .help("feedback closes a loop; for a plain connection remove `feedback`"),
                    );
                }
            }
        }
    }
}

impl Validator<'_> {
    /// Where node `down`'s input `name` reads from in the descriptor (else the node).
    fn input_location(&self, down: usize, name: &str) -> Location {
        let spec = &self.d.nodes[down];
        spec.inputs
            .iter()
            .find(|(n, _)| n.value == name)
            .map(|(_, i)| self.at(&i.from))
            .unwrap_or_else(|| self.at(&spec.id))
    }
}

fn hop(nodes: &[Node], down: usize, k: usize) -> String {
    let input = &nodes[down].inputs[k];
    format!(
        "{} -> {}.{}",
        nodes[input.from.node].stream(input.from.output),
        nodes[down].id,
        input.name
    )
}
