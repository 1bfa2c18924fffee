//! Where things run: each node's machine and the coordinator's, and what follows from it
//! for every stream (its shared-memory shape, its local and remote consumers, its names).

use super::{RunId, setup_err};
use crate::dataflow::{Dataflow, StreamRef};
use crate::executor::RunError;
use dallebot_shm::ipc::StreamShape;
use serde::{Deserialize, Serialize};

/// Queue length in shared memory per subscriber; deeper descriptor queues continue in the
/// receiving process's memory.
pub(super) const SHM_DEPTH: usize = 8;

/// Where things run: each node's machine, and the coordinator's. `None` everywhere when
/// the descriptor declares no machines.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Placement {
    pub coordinator: Option<String>,
}

impl Placement {
    /// For a descriptor without machines, or one that names `machine` as where the run
    /// is started (default: the first machine).
    pub fn new(df: &Dataflow, machine: Option<&str>) -> Result<Placement, RunError> {
        if df.machines.is_empty() {
            return Ok(Placement { coordinator: None });
        }
        let m = machine.unwrap_or(&df.machines[0].name);
        if !df.machines.iter().any(|x| x.name == m) {
            let names: Vec<&str> = df.machines.iter().map(|x| x.name.as_str()).collect();
            return Err(setup_err(format!(
                "--machine `{m}` is not one of the descriptor's machines ({})",
                names.join(", ")
            )));
        }
        Ok(Placement {
            coordinator: Some(m.to_owned()),
        })
    }

    /// The machine node `n` runs on (nodes without `machine` run where the run started).
    pub fn machine<'a>(&'a self, df: &'a Dataflow, n: usize) -> Option<&'a str> {
        df.nodes[n]
            .machine
            .as_deref()
            .or(self.coordinator.as_deref())
    }

    /// Machines of every consumer of `s`: each input reading it, then the coordinator.
    fn consumers<'a>(&'a self, df: &'a Dataflow, s: StreamRef) -> Vec<(Option<&'a str>, usize)> {
        let mut out: Vec<(Option<&str>, usize)> = Vec::new();
        for (n, node) in df.nodes.iter().enumerate() {
            for input in node.inputs.iter().filter(|i| i.from == s) {
                out.push((self.machine(df, n), input.depth));
            }
        }
        out.push((self.coordinator.as_deref(), SHM_DEPTH));
        out
    }

    /// Shared-memory shape of `s` on its producer's machine; the same in every process.
    pub fn shape(&self, df: &Dataflow, s: StreamRef) -> StreamShape {
        let here = self.machine(df, s.node);
        let local: Vec<usize> = self
            .consumers(df, s)
            .into_iter()
            .filter(|(m, _)| *m == here)
            .map(|(_, d)| d)
            .collect();
        StreamShape {
            frame_capacity: df.shm.frame_capacity,
            depth: local
                .iter()
                .copied()
                .max()
                .unwrap_or(SHM_DEPTH)
                .clamp(2, SHM_DEPTH),
            subscribers: local.len().max(1),
            loan_pool: df.shm.loan_pool,
        }
    }

    /// Consumers of `s` on other machines than its producer's.
    pub fn remote_consumers(&self, df: &Dataflow, s: StreamRef) -> usize {
        let here = self.machine(df, s.node);
        self.consumers(df, s)
            .iter()
            .filter(|(m, _)| *m != here)
            .count()
    }

    pub fn local_consumers(&self, df: &Dataflow, s: StreamRef) -> usize {
        self.consumers(df, s).len() - self.remote_consumers(df, s)
    }
}

/// `dallebot/<run>/<node>/<output>`: the stream's name on every transport. The run id
/// keeps runs apart: two runs of one descriptor on the same machines share no key.
pub fn stream_key(run: &RunId, df: &Dataflow, s: StreamRef) -> String {
    let node = &df.nodes[s.node];
    format!(
        "dallebot/{run}/{}/{}",
        node.id, node.spec.outputs[s.output].name
    )
}

/// Liveliness tokens of a stream's zenoh subscribers.
pub(super) fn presence_pattern(run: &RunId, df: &Dataflow, s: StreamRef) -> String {
    let node = &df.nodes[s.node];
    format!(
        "dallebot-sub/{run}/{}_{}/*",
        node.id, node.spec.outputs[s.output].name
    )
}

pub(super) fn presence_key(run: &RunId, df: &Dataflow, s: StreamRef, who: &str) -> String {
    presence_pattern(run, df, s).replace('*', who)
}

/// The shared-memory namespace of `run` on `machine`.
pub(super) fn domain_id(run: &RunId, machine: Option<&str>) -> String {
    match machine {
        None => run.to_string(),
        Some(m) => {
            let m: String = m.chars().filter(|c| c.is_ascii_alphanumeric()).collect();
            format!("{run}{m}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataflow::Dataflow;

    const TWO_MACHINES: &str = r#"
name: placed
machines:
  - name: gpu
    endpoints: ["tcp/127.0.0.1:7501"]
  - name: arm
    endpoints: ["tcp/127.0.0.1:7502"]
nodes:
  - id: tick
    operator: counter
    source: { timer: { period: 10ms, count: 3 } }
  - id: here
    operator: square
    inputs:
      n: { from: tick/n }
  - id: there
    operator: square
    machine: arm
    inputs:
      n: { from: tick/n }
"#;

    fn dataflow(text: &str) -> Dataflow {
        Dataflow::from_text("test", text, &crate::registry(), &[]).unwrap()
    }

    #[test]
    fn nodes_without_a_machine_run_where_the_run_starts() {
        let df = dataflow(TWO_MACHINES);
        let place = Placement::new(&df, None).unwrap();
        assert_eq!(
            place.coordinator.as_deref(),
            Some("gpu"),
            "the first machine"
        );
        assert_eq!(place.machine(&df, 0), Some("gpu"));
        assert_eq!(place.machine(&df, 2), Some("arm"));
        let on_arm = Placement::new(&df, Some("arm")).unwrap();
        assert_eq!(on_arm.machine(&df, 1), Some("arm"));
        let err = Placement::new(&df, Some("laptop")).unwrap_err().to_string();
        assert!(err.contains("laptop") && err.contains("gpu, arm"), "{err}");
    }

    #[test]
    fn consumers_split_into_local_and_remote_by_machine() {
        let df = dataflow(TWO_MACHINES);
        let place = Placement::new(&df, None).unwrap();
        let tick = StreamRef { node: 0, output: 0 };
        // `here` and the coordinator on gpu, `there` on arm.
        assert_eq!(place.local_consumers(&df, tick), 2);
        assert_eq!(place.remote_consumers(&df, tick), 1);
        assert_eq!(place.shape(&df, tick).subscribers, 2);
        let run = RunId::parse("r0123456789abcdef").unwrap();
        assert_eq!(
            stream_key(&run, &df, tick),
            "dallebot/r0123456789abcdef/tick/n"
        );
        assert_eq!(
            presence_key(&run, &df, tick, "there-n"),
            "dallebot-sub/r0123456789abcdef/tick_n/there-n"
        );
    }

    #[test]
    fn without_machines_everything_is_local() {
        let df = dataflow(
            "name: one\nnodes:\n  - id: tick\n    operator: counter\n    source: { timer: { period: 10ms, count: 3 } }\n",
        );
        let place = Placement::new(&df, None).unwrap();
        assert_eq!(place.coordinator, None);
        let tick = StreamRef { node: 0, output: 0 };
        assert_eq!(place.remote_consumers(&df, tick), 0);
        let run = RunId::parse("r0123456789abcdef").unwrap();
        assert_eq!(domain_id(&run, None), "r0123456789abcdef");
        assert_eq!(
            domain_id(&run, Some("arm-pc.lab")),
            "r0123456789abcdefarmpclab"
        );
    }
}
