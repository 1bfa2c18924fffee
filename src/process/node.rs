//! `dallebot node-process`: one node of a run in a process of its own, its ports in shared
//! memory or on zenoh, told by its launcher when to start and stop.

use super::auth::{AuthFile, Role};
use super::control::{Envelope, FromNode, ToNode};
use super::ends::{Ends, RemoteSubscribers, incoming, outgoing, to_event};
use super::launch::client_config;
use super::placement::domain_id;
use super::{Launch, POLL, READY_TIMEOUT, setup_err};
use crate::dataflow::{Dataflow, Input, StreamRef};
use crate::descriptor::QueueMode;
use crate::executor::{self, Ended, Event, RunError, Sink};
use crossbeam_channel::Receiver;
use dallebot_node::Pulse;
use dallebot_shm::ipc::Domain;
use dallebot_shm::net::Net;
use dallebot_shm::wire::WireEvent;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The whole node process: reads the descriptor and launch files, runs the node and tells
/// the launcher how it ended. Returns whether it succeeded.
pub fn node_process(descriptor: &Path, launch: &Path, node_id: &str) -> bool {
    let launch = match read_launch(launch) {
        Ok(l) => l,
        // Without a run id there is nothing to say on stdout; the launcher reports the
        // exit status with this line of stderr.
        Err(e) => {
            eprintln!("node `{node_id}`: {e}");
            return false;
        }
    };
    let run = launch.run.clone();
    let ran = read(descriptor).and_then(|text| {
        let df = launch.dataflow(&descriptor.display().to_string(), &text)?;
        node_main(&df, &launch, node_id)
    });
    let said = match ran {
        Ok(ended) => FromNode::Done(ended),
        Err(e) => FromNode::Failed {
            error: e.to_string(),
        },
    };
    let ok = matches!(said, FromNode::Done(_));
    println!("{}", Envelope::new(&run, node_id, said).to_line());
    ok
}

fn read(path: &Path) -> Result<String, RunError> {
    std::fs::read_to_string(path).map_err(|e| setup_err(format!("reading {}: {e}", path.display())))
}

fn read_launch(path: &Path) -> Result<Launch, RunError> {
    serde_json::from_str(&read(path)?).map_err(|e| setup_err(format!("{}: {e}", path.display())))
}

/// Runs one node: opens its ports, says it is ready, waits for the start and runs it to
/// its end. Returns its lossy inputs' drops and its timed work.
pub fn node_main(df: &Dataflow, launch: &Launch, node_id: &str) -> Result<Ended, RunError> {
    let index = df
        .node_index(node_id)
        .ok_or_else(|| setup_err(format!("no node `{node_id}` in the descriptor")))?;
    let here = launch.placement.machine(df, index);
    let domain = Domain::open(&domain_id(&launch.run, here), node_id).map_err(setup_err)?;
    let net = if needs_net(df, launch, index) {
        let credentials = match &launch.auth {
            Some(path) => Some(AuthFile::load(path)?.credentials(Role::Node)),
            None => None,
        };
        let config = client_config(&launch.router, launch.tls.as_ref(), credentials);
        Some(Net::open(&config).map_err(setup_err)?)
    } else {
        None
    };
    let ends = Ends {
        df,
        place: &launch.placement,
        run: &launch.run,
        domain: &domain,
        net: net.as_ref(),
    };
    let (sinks, remote) = open_outputs(&ends, index)?;
    let broken = Broken::default();
    let inputs = df.nodes[index]
        .inputs
        .iter()
        .map(|input| open_input(&ends, node_id, here, input, &broken).map(Some))
        .collect::<Result<Vec<_>, _>>()?;
    // Remote subscribers announce themselves once subscribed: wait for all of them.
    if let Some(net) = &net {
        for (pattern, n) in &remote {
            net.wait_alive(pattern, *n, READY_TIMEOUT)
                .map_err(setup_err)?;
        }
    }
    println!(
        "{}",
        Envelope::new(&launch.run, node_id, FromNode::Ready).to_line()
    );
    wait_for_start()?;
    let started = Instant::now();
    let pulse = Pulse::default();
    let stop = follow_launcher(node_id, pulse.clone());
    let result = executor::run_node(
        df,
        index,
        inputs,
        sinks,
        (!launch.fast).then_some(started),
        &stop,
        (pulse, launch.confirmed),
    );
    // Closing the session can lose what it has not sent yet (QUIC drops it): wait until
    // every remote subscriber has seen each stream's end, as it says by withdrawing its
    // presence token.
    if let (Ok(_), Some(net)) = (&result, &net) {
        for (pattern, _) in &remote {
            match net.wait_gone(pattern, END_ACK_TIMEOUT) {
                Ok(0) => {}
                Ok(left) => eprintln!(
                    "node `{node_id}`: {left} subscribers of `{pattern}` had not seen its end after {END_ACK_TIMEOUT:?}"
                ),
                Err(e) => eprintln!("node `{node_id}`: {e}"),
            }
        }
    }
    drop(net);
    // An input that ended because its stream broke says why, not just that it ended.
    match (result, broken.lock().expect("broken").take()) {
        (Err(RunError::UpstreamGone { node }), Some(error)) => {
            Err(RunError::Transport { node, error })
        }
        (result, _) => result,
    }
}

/// How long a node that ended well waits for its remote subscribers to see its ends (a
/// busy consumer may still be working through what came before).
const END_ACK_TIMEOUT: Duration = Duration::from_secs(60);

/// The first reason an input's stream broke (undecodable bytes, a message out of order).
type Broken = Arc<Mutex<Option<String>>>;

/// Whether node `index` has a stream to or from another machine.
fn needs_net(df: &Dataflow, launch: &Launch, index: usize) -> bool {
    let place = &launch.placement;
    let here = place.machine(df, index);
    let node = &df.nodes[index];
    (0..node.spec.outputs.len()).any(|output| {
        place.remote_consumers(
            df,
            StreamRef {
                node: index,
                output,
            },
        ) > 0
    }) || node
        .inputs
        .iter()
        .any(|i| place.machine(df, i.from.node) != here)
}

/// The node's publishers: shared memory for consumers on this machine, zenoh for those on
/// others. Also returns, per remote stream, the presence pattern and how many remote
/// subscribers to wait for.
fn open_outputs(
    ends: &Ends<'_>,
    index: usize,
) -> Result<(Vec<Vec<Sink>>, Vec<RemoteSubscribers>), RunError> {
    let mut sinks = Vec::new();
    let mut remote = Vec::new();
    for output in 0..ends.df.nodes[index].spec.outputs.len() {
        let (out, waiting) = outgoing(
            ends,
            StreamRef {
                node: index,
                output,
            },
        )?;
        sinks.push(out);
        remote.extend(waiting);
    }
    Ok((sinks, remote))
}

/// Subscribes `input` and forwards its events to the node through a queue of the input's
/// depth (unbounded for feedback and lossy inputs) from a thread of its own.
fn open_input(
    ends: &Ends<'_>,
    node_id: &str,
    here: Option<&str>,
    input: &Input,
    broken: &Broken,
) -> Result<Receiver<Event>, RunError> {
    let who = format!("{node_id}-{}", input.name);
    let sub = incoming(ends, input.from, here, &who)?;
    sub.connect(READY_TIMEOUT).map_err(setup_err)?;
    let (tx, rx) = if input.feedback.is_some() || input.mode == QueueMode::Lossy {
        crossbeam_channel::unbounded()
    } else {
        crossbeam_channel::bounded(input.depth)
    };
    let what = format!("input `{}`", input.name);
    let broken = broken.clone();
    std::thread::spawn(move || {
        loop {
            match sub.recv_timeout(POLL) {
                Ok(Some(ev)) => {
                    let end = ev == WireEvent::End;
                    // The node has ended (or failed) when nobody receives any more.
                    if tx.send(to_event(ev)).is_err() || end {
                        return;
                    }
                }
                Ok(None) => {}
                // Dropping `tx` without an end ends the node, with this reason.
                Err(e) => {
                    broken
                        .lock()
                        .expect("broken")
                        .get_or_insert(format!("{what}: {e}"));
                    return;
                }
            }
        }
    });
    Ok(rx)
}

/// The next line from the launcher must be the start.
fn wait_for_start() -> Result<(), RunError> {
    let mut line = String::new();
    std::io::stdin().read_line(&mut line).map_err(setup_err)?;
    match Envelope::<ToNode>::from_line(line.trim_end()) {
        Some(Ok(Envelope {
            body: ToNode::Start,
            ..
        })) => Ok(()),
        Some(Err(e)) => Err(setup_err(e)),
        _ => Err(setup_err(format!(
            "expected the start from the launcher, got `{}`",
            line.trim()
        ))),
    }
}

/// A flag set when the launcher says stop, and `pulse` beaten at each of the launcher's
/// pulses; the process exits when the launcher goes away.
fn follow_launcher(node_id: &str, pulse: Pulse) -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let stopper = stop.clone();
    let id = node_id.to_owned();
    std::thread::spawn(move || {
        let mut line = String::new();
        while std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
            match Envelope::from_line(line.trim_end()) {
                Some(Ok(Envelope {
                    body: ToNode::Stop, ..
                })) => stopper.store(true, Ordering::Relaxed),
                Some(Ok(Envelope {
                    body: ToNode::Pulse,
                    ..
                })) => pulse.beat(),
                _ => {}
            }
            line.clear();
        }
        // The launcher is gone (its daemon died or was killed): nobody is left to report
        // to, and no node may outlive its run.
        eprintln!("node `{id}`: its launcher went away; exiting");
        // Exit now: zenoh's exit handlers would wait for a router that is gone.
        // SAFETY: _exit only ends the process.
        unsafe { libc::_exit(3) };
    });
    stop
}
