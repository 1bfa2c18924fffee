//! The control protocol of a run: what a launcher and its node processes say to each
//! other (over the node's stdin and stdout), and what the coordinator and the daemons say
//! (over zenoh). One message type per direction, every message in an [`Envelope`] that
//! carries the protocol version, the run and the sender, encoded and checked here only.

use super::{Launch, RunId, setup_err};
use crate::executor::{Ended, RunError};
use dallebot_shm::net::Net;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Bumped whenever a message changes; both ends must speak the same.
pub const PROTOCOL: u32 = 4;

/// Lines on a node process's stdout that start with this are for its launcher; any other
/// line is the node's own output.
const LINE_PREFIX: &str = "@@dallebot ";

/// From a launcher to a node process.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ToNode {
    /// Every node of the run is ready: begin.
    Start,
    /// End the sources now; the graph drains.
    Stop,
    /// The coordinator is there and heard: the run's pulse beats once (see
    /// `dallebot_node::Pulse`).
    Pulse,
}

/// From a node process to its launcher.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FromNode {
    /// Its ports exist and its subscribers are connected: nothing sent from now on is lost.
    Ready,
    /// It ended: its lossy inputs' drops and its timed work.
    Done(Ended),
    /// It failed, and why.
    Failed { error: String },
}

/// From the coordinator to a machine's daemon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ToDaemon {
    /// Launch this machine's nodes of the run and report when they are ready.
    Deploy {
        launch: Box<Launch>,
        descriptor: String,
    },
    Start,
    Stop,
    Abort,
    /// The coordinator is there: pass a pulse on to this machine's nodes.
    Pulse,
}

/// From a daemon to the coordinator, about one run.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FromDaemon {
    Ready,
    /// Its nodes ended: their lossy inputs' drops and their timed work.
    Finished(Ended),
    Failed {
        error: String,
    },
}

/// A message with who sent it, for which run, in which protocol version.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Envelope<T> {
    pub protocol: u32,
    pub run: RunId,
    pub sender: String,
    pub body: T,
}

/// A control message that cannot be taken.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ProtocolError {
    #[error("a malformed control message: {0}")]
    Malformed(String),
    #[error(
        "control protocol {got} from `{sender}`, this is {PROTOCOL}: run the same dallebot version everywhere"
    )]
    Version { got: u32, sender: String },
    #[error("a control message of run `{got}` where run `{expected}` was expected")]
    OtherRun { got: RunId, expected: RunId },
    #[error("a control message that says it is from `{got}` on the key of `{expected}`")]
    Sender { got: String, expected: String },
}

impl<T: Serialize + DeserializeOwned> Envelope<T> {
    pub fn new(run: &RunId, sender: &str, body: T) -> Envelope<T> {
        Envelope {
            protocol: PROTOCOL,
            run: run.clone(),
            sender: sender.to_owned(),
            body,
        }
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        serde_json::to_vec(self).expect("control messages serialise")
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Envelope<T>, ProtocolError> {
        // The version first: a newer peer's messages may not parse as ours at all.
        #[derive(Deserialize)]
        struct Version {
            protocol: u32,
            #[serde(default)]
            sender: String,
        }
        let v: Version =
            serde_json::from_slice(bytes).map_err(|e| ProtocolError::Malformed(e.to_string()))?;
        if v.protocol != PROTOCOL {
            return Err(ProtocolError::Version {
                got: v.protocol,
                sender: v.sender,
            });
        }
        serde_json::from_slice(bytes).map_err(|e| ProtocolError::Malformed(e.to_string()))
    }

    /// One line of a process's stdin or stdout (no newline).
    pub fn to_line(&self) -> String {
        format!(
            "{LINE_PREFIX}{}",
            serde_json::to_string(self).expect("control messages serialise")
        )
    }

    /// `None` for a line that is not a control line (a node's own output).
    pub fn from_line(line: &str) -> Option<Result<Envelope<T>, ProtocolError>> {
        line.strip_prefix(LINE_PREFIX)
            .map(|json| Envelope::from_bytes(json.as_bytes()))
    }

    /// Checks that the message is about `run` and from `sender`, as the key it came on
    /// says: a message of another run, or one that claims another sender, is refused.
    pub fn expect(self, run: &RunId, sender: &str) -> Result<Envelope<T>, ProtocolError> {
        if &self.run != run {
            return Err(ProtocolError::OtherRun {
                got: self.run,
                expected: run.clone(),
            });
        }
        if self.sender != sender {
            return Err(ProtocolError::Sender {
                got: self.sender,
                expected: sender.to_owned(),
            });
        }
        Ok(self)
    }
}

/// Sends `message` on zenoh key `key`, waiting for room rather than dropping it.
pub(super) fn send<T: Serialize + DeserializeOwned>(
    net: &Net,
    key: &str,
    message: &Envelope<T>,
) -> Result<(), RunError> {
    net.put(key, message.to_bytes()).map_err(setup_err)
}

/// Where the coordinator of `run` commands a machine's daemon; the daemon follows
/// `dallebot-ctl/<machine>/*` and checks that the key's run is the message's.
pub fn daemon_commands_key(machine: &str, run: &RunId) -> String {
    format!("dallebot-ctl/{machine}/{run}")
}

/// Where a daemon reports on `run`; the coordinator follows `dallebot-status/<run>/*`.
pub fn daemon_status_key(run: &RunId, machine: &str) -> String {
    format!("dallebot-status/{run}/{machine}")
}

/// The liveliness token the coordinator of `run` holds while it runs: daemons stop the
/// run's nodes once it is gone.
pub fn coordinator_token(run: &RunId) -> String {
    format!("dallebot-coordinator/{run}")
}

/// The liveliness token a daemon holds while it runs; it names the dallebot version.
pub fn daemon_token(machine: &str) -> String {
    format!("dallebot-daemon/{machine}/{}", super::VERSION)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::process::Placement;

    use crate::profile::{Span, Work};

    fn run() -> RunId {
        RunId::parse("r0123456789abcdef").unwrap()
    }

    #[test]
    fn every_message_round_trips_through_its_encoding() {
        for body in [
            FromNode::Ready,
            FromNode::Done(Ended {
                drops: vec![("a.in".into(), 3)],
                spans: vec![Span {
                    node: "camera".into(),
                    work: Work::React {
                        time: dallebot_shm::Time::at(5),
                        index: 1,
                    },
                    start_ns: 1,
                    wall_ns: 2,
                    cpu_ns: Some(3),
                }],
            }),
            FromNode::Failed {
                error: "line one\nline two".into(),
            },
        ] {
            let e = Envelope::new(&run(), "camera", body);
            let line = e.to_line();
            assert!(!line.contains('\n'), "one line: {line}");
            assert_eq!(Envelope::from_line(&line), Some(Ok(e)));
        }
        for body in [ToNode::Start, ToNode::Stop] {
            let e = Envelope::new(&run(), "launcher", body);
            assert_eq!(Envelope::from_line(&e.to_line()), Some(Ok(e)));
        }
        let deploy = ToDaemon::Deploy {
            launch: Box::new(Launch {
                run: run(),
                name: "d".into(),
                seed: 7,
                overrides: vec![],
                fast: true,
                placement: Placement::default(),
                router: vec![],
                tls: None,
                auth: None,
                confirmed: false,
            }),
            descriptor: "nodes: []".into(),
        };
        for body in [
            deploy,
            ToDaemon::Start,
            ToDaemon::Stop,
            ToDaemon::Abort,
            ToDaemon::Pulse,
        ] {
            let e = Envelope::new(&run(), "coordinator", body);
            assert_eq!(Envelope::from_bytes(&e.to_bytes()), Ok(e));
        }
        let e = Envelope::new(&run(), "arm-pc", FromDaemon::Finished(Ended::default()));
        assert_eq!(Envelope::from_bytes(&e.to_bytes()), Ok(e));
    }

    #[test]
    fn a_nodes_own_output_is_not_a_control_line() {
        assert_eq!(Envelope::<FromNode>::from_line("plan: 6 steps"), None);
        assert_eq!(Envelope::<FromNode>::from_line(""), None);
    }

    #[test]
    fn other_versions_and_garbage_are_refused_with_a_reason() {
        let other = format!(
            r#"{LINE_PREFIX}{{"protocol":{},"run":"r0123456789abcdef","sender":"old","body":{{"kind":"ready"}}}}"#,
            PROTOCOL + 1
        );
        assert_eq!(
            Envelope::<FromNode>::from_line(&other),
            Some(Err(ProtocolError::Version {
                got: PROTOCOL + 1,
                sender: "old".into()
            }))
        );
        for bad in [
            "{".to_string(),
            format!(r#"{{"protocol":{PROTOCOL}}}"#),
            format!(
                r#"{{"protocol":{PROTOCOL},"run":"r0123456789abcdef","sender":"s","body":{{"kind":"launch_missiles"}}}}"#
            ),
            // A run id that would be a path on the receiver's host.
            format!(
                r#"{{"protocol":{PROTOCOL},"run":"../../some/dir/victim_","sender":"s","body":{{"kind":"ready"}}}}"#
            ),
        ] {
            assert!(
                matches!(
                    Envelope::<FromNode>::from_bytes(bad.as_bytes()),
                    Err(ProtocolError::Malformed(_))
                ),
                "{bad}"
            );
        }
        // A message of another run, or one that claims another sender, is refused.
        let other = RunId::generate();
        let e = Envelope::new(&other, "m2", FromDaemon::Ready);
        assert!(matches!(
            e.clone().expect(&run(), "m2"),
            Err(ProtocolError::OtherRun { .. })
        ));
        assert!(matches!(
            e.clone().expect(&other, "m1"),
            Err(ProtocolError::Sender { .. })
        ));
        assert_eq!(e.clone().expect(&other, "m2"), Ok(e));
        // A node's message is not a daemon's command.
        let node = Envelope::new(&run(), "n", FromNode::Ready).to_bytes();
        assert!(Envelope::<ToDaemon>::from_bytes(&node).is_err());
    }
}
