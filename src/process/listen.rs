//! The coordinator's own subscriber on every stream: the digests, the recording's tap and
//! the collected messages of a run of node processes.

use super::ends::{Ends, Incoming, incoming};
use super::{POLL, READY_TIMEOUT, setup_err};
use crate::dataflow::Dataflow;
use crate::digest::StreamDigest;
use crate::executor::{Ended, Message, RunError, RunReport, Tap};
use dallebot_shm::wire::WireEvent;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the coordinator saw of one stream.
type StreamResult = Result<(StreamDigest, Vec<Message>), String>;

/// The coordinator's own subscriber on every stream: digests, recording, collection.
pub(super) struct Listeners {
    abort: Arc<AtomicBool>,
    handles: Vec<std::thread::JoinHandle<StreamResult>>,
}

/// Once every node has ended well, how long the coordinator waits for the ends of the
/// streams it has not seen end yet: they are on their way, or lost on the network.
const END_GRACE: Duration = Duration::from_secs(5);

impl Listeners {
    pub(super) fn start(
        df: &Dataflow,
        subs: Vec<Incoming>,
        tap: Option<Box<dyn Tap>>,
        collect: bool,
    ) -> Listeners {
        let abort = Arc::new(AtomicBool::new(false));
        let tap = Arc::new(Mutex::new(tap));
        let handles = subs
            .into_iter()
            .zip(df.streams())
            .enumerate()
            .map(|(index, (sub, s))| {
                let abort = abort.clone();
                let tap = tap.clone();
                let name = df.stream_name(s);
                std::thread::spawn(move || {
                    let mut digest = StreamDigest::default();
                    let mut messages = Vec::new();
                    let mut seen = 0u64;
                    loop {
                        match sub.recv_timeout(POLL).map_err(|e| e.to_string())? {
                            Some(WireEvent::Message(e)) => {
                                let m = Arc::new(e);
                                seen += 1;
                                digest.update(&m);
                                if let Some(t) = tap.lock().expect("tap").as_mut() {
                                    t.message(index, &m);
                                }
                                if collect {
                                    messages.push(m);
                                }
                            }
                            Some(WireEvent::End) => return Ok((digest, messages)),
                            Some(WireEvent::Watermark(_)) => {}
                            None if abort.load(Ordering::Relaxed) => {
                                return Err(format!(
                                    "stream `{name}`: its end never reached the coordinator \
                                     ({seen} messages did), though its node ended well"
                                ));
                            }
                            None => {}
                        }
                    }
                })
            })
            .collect();
        Listeners { abort, handles }
    }

    /// The run's report once every stream has ended, or the first stream whose end did not
    /// arrive within [`END_GRACE`].
    pub(super) fn finish(
        self,
        df: &Dataflow,
        started: Instant,
        ended: Ended,
    ) -> Result<RunReport, RunError> {
        let deadline = Instant::now() + END_GRACE;
        while Instant::now() < deadline && !self.handles.iter().all(|h| h.is_finished()) {
            std::thread::sleep(POLL);
        }
        self.abort.store(true, Ordering::Relaxed);
        let mut seen = Vec::new();
        for h in self.handles {
            seen.push(
                h.join()
                    .map_err(|_| setup_err("a stream listener panicked"))?
                    .map_err(setup_err)?,
            );
        }
        Ok(RunReport::new(df, seen, ended, started))
    }

    pub(super) fn abort(self) {
        self.abort.store(true, Ordering::Relaxed);
        for h in self.handles {
            let _ = h.join();
        }
    }
}

/// The coordinator's subscriber on every stream, from `here`.
pub(super) fn subscribe_all(
    ends: &Ends<'_>,
    here: Option<&str>,
) -> Result<Vec<Incoming>, RunError> {
    ends.df
        .streams()
        .into_iter()
        .map(|s| incoming(ends, s, here, "coordinator"))
        .collect()
}

/// Connects the shared-memory subscribers once every publisher exists (every node said
/// it is ready), so that nothing sent from `start` on is lost.
pub(super) fn connect_all(subs: &[Incoming]) -> Result<(), RunError> {
    for sub in subs {
        sub.connect(READY_TIMEOUT).map_err(setup_err)?;
    }
    Ok(())
}
