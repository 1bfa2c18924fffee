//! Streams between processes on one host through iceoryx2 shared memory.
//!
//! One publish-subscribe service per stream (`[u8]` payload, [`WireHeader`] user header)
//! plus an event service of the same name that wakes subscribers: no busy-waiting. Queues
//! are lossless: safe overflow is off and a full subscriber makes the publisher wait.
//!
//! Every run gets its own [`Domain`] (root path and shared-memory prefix), removed with
//! [`Domain::remove`], also after a crash of any of its processes.

use crate::CodecError;
use crate::wire::{WireEvent, WireHeader};
use bytes::Bytes;
use iceoryx2::port::LoanError;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Thread-safe ports: a received sample may be handed to another thread.
pub type Svc = ipc_threadsafe::Service;

/// Where all runs keep their iceoryx2 state; one folder per run below it.
pub const ROOT: &str = "/tmp/dallebot-iox2";

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("shared memory: cannot {what}: {detail}")]
    Setup { what: String, detail: String },
    #[error(
        "stream `{stream}`: a {len}-byte payload exceeds the frame capacity of {capacity} bytes; raise `shm.frame_capacity` in the descriptor"
    )]
    TooLarge {
        stream: String,
        len: usize,
        capacity: usize,
    },
    #[error(
        "stream `{stream}`: all {pool} loaned samples are in use (the loan pool is exhausted); raise `shm.loan_pool` in the descriptor"
    )]
    LoanPoolExhausted { stream: String, pool: usize },
    #[error("stream `{stream}`: {detail}")]
    Stream { stream: String, detail: String },
    #[error(transparent)]
    Codec(#[from] CodecError),
}

fn setup(what: impl Into<String>) -> impl FnOnce(String) -> TransportError {
    let what = what.into();
    move |detail| TransportError::Setup { what, detail }
}

/// A run's private iceoryx2 namespace.
pub struct Domain {
    node: Node<Svc>,
    pub run: String,
}

/// Sizing of one stream's shared memory; every process must agree on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamShape {
    /// The largest payload, in bytes.
    pub frame_capacity: usize,
    /// Samples a subscriber's queue holds before the publisher waits.
    pub depth: usize,
    /// Subscribers the stream will have.
    pub subscribers: usize,
    /// Samples a publisher may have loaned at once.
    pub loan_pool: usize,
}

impl Domain {
    fn paths(run: &str) -> (PathBuf, String) {
        (PathBuf::from(ROOT).join(run), format!("dbt_{run}_"))
    }

    /// A namespace id names a folder under [`ROOT`] and a file prefix in `/dev/shm`: only
    /// ASCII letters and digits, so that no id can reach outside them.
    fn check_id(run: &str) -> std::io::Result<()> {
        if (1..=96).contains(&run.len()) && run.bytes().all(|b| b.is_ascii_alphanumeric()) {
            Ok(())
        } else {
            Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "`{}` is not a shared-memory namespace id",
                    run.escape_debug()
                ),
            ))
        }
    }

    fn config(run: &str) -> Result<Config, TransportError> {
        Self::check_id(run).map_err(|e| setup("open the namespace")(e.to_string()))?;
        let (root, prefix) = Self::paths(run);
        let mut cfg = Config::default();
        let root = format!("{}/", root.display());
        cfg.global.set_root_path(
            &Path::new(root.as_bytes())
                .map_err(|e| setup("use the root path")(format!("{e:?}")))?,
        );
        cfg.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|e| setup("use the prefix")(format!("{e:?}")))?;
        Ok(cfg)
    }

    /// Opens (or joins) run `run`'s namespace; `run` is short and alphanumeric.
    pub fn open(run: &str, process: &str) -> Result<Domain, TransportError> {
        let cfg = Self::config(run)?;
        let name = NodeName::new(process).map_err(|e| setup("name the node")(format!("{e:?}")))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&cfg)
            // dallebot handles Ctrl-C itself.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| setup("create an iceoryx2 node")(format!("{e:?}")))?;
        Ok(Domain {
            node,
            run: run.to_owned(),
        })
    }

    /// Removes everything run `run` left: its folder and its shared-memory segments. Safe
    /// to call when processes of the run crashed, and when nothing is left.
    pub fn remove(run: &str) -> std::io::Result<()> {
        Self::check_id(run)?;
        let (root, prefix) = Self::paths(run);
        if root.exists() {
            std::fs::remove_dir_all(&root)?;
        }
        // The common folder stays: removing it when it looks empty would race with another
        // run creating its namespace inside it.
        for entry in std::fs::read_dir("/dev/shm")?.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
        Ok(())
    }

    /// Removes every namespace on this host none of whose processes is alive: what runs
    /// left when their processes were killed outright. Returns the namespaces removed.
    pub fn sweep_dead() -> Vec<String> {
        let mut removed = Vec::new();
        let Ok(dir) = std::fs::read_dir(ROOT) else {
            return removed;
        };
        for entry in dir.flatten() {
            let run = entry.file_name().to_string_lossy().into_owned();
            let Ok(cfg) = Self::config(&run) else {
                continue;
            };
            let mut alive = 0;
            let listed = Node::<Svc>::list(&cfg, |state| {
                if matches!(state, NodeState::Alive(_)) {
                    alive += 1;
                }
                CallbackProgression::Continue
            });
            if listed.is_ok() && alive == 0 && Self::remove(&run).is_ok() {
                removed.push(run);
            }
        }
        removed
    }

    /// What run `run` has on disk and in /dev/shm now (for leak checks).
    pub fn leftovers(run: &str) -> Vec<PathBuf> {
        let (root, prefix) = Self::paths(run);
        let mut out: Vec<PathBuf> = Vec::new();
        if root.exists() {
            out.push(root);
        }
        if let Ok(dir) = std::fs::read_dir("/dev/shm") {
            out.extend(
                dir.flatten()
                    .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                    .map(|e| e.path()),
            );
        }
        out
    }

    fn service_name(stream_key: &str) -> Result<ServiceName, TransportError> {
        ServiceName::new(stream_key)
            .map_err(|e| setup(format!("name service `{stream_key}`"))(format!("{e:?}")))
    }

    fn pubsub(
        &self,
        key: &str,
        shape: StreamShape,
        overwrite: bool,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], WireHeader>,
        TransportError,
    > {
        self.node
            .service_builder(&Self::service_name(key)?)
            .publish_subscribe::<[u8]>()
            .user_header::<WireHeader>()
            .max_publishers(1)
            .max_subscribers(shape.subscribers.max(1))
            .subscriber_max_buffer_size(shape.depth)
            // Zero-copy reads hold samples; beyond `depth - 1` of them payloads are copied
            // out. The margin covers samples iceoryx2 has not taken back yet.
            .subscriber_max_borrowed_samples(shape.depth + 2)
            .history_size(0)
            .enable_safe_overflow(overwrite)
            .open_or_create()
            .map_err(|e| setup(format!("open stream `{key}`"))(format!("{e:?}")))
    }

    fn event(
        &self,
        key: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, TransportError> {
        self.node
            .service_builder(&Self::service_name(key)?)
            .event()
            .open_or_create()
            .map_err(|e| setup(format!("open the wake-up event of `{key}`"))(format!("{e:?}")))
    }

    /// The sending end of stream `key` (`dallebot/<dataflow>/<node>/<output>`).
    pub fn publisher(&self, key: &str, shape: StreamShape) -> Result<Publisher, TransportError> {
        self.publisher_with(key, shape, false)
    }

    /// A sending end that never waits: when a subscriber's queue is full, its oldest
    /// sample gives way (a heartbeat, where only the latest counts and a sender must not
    /// hang on a receiver that died). Both ends must be opened as overwriting.
    pub fn overwriting_publisher(
        &self,
        key: &str,
        shape: StreamShape,
    ) -> Result<Publisher, TransportError> {
        self.publisher_with(key, shape, true)
    }

    fn publisher_with(
        &self,
        key: &str,
        shape: StreamShape,
        overwrite: bool,
    ) -> Result<Publisher, TransportError> {
        let service = self.pubsub(key, shape, overwrite)?;
        let backpressure = if overwrite {
            BackpressureStrategy::DiscardData
        } else {
            BackpressureStrategy::RetryUntilDelivered
        };
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(shape.frame_capacity.max(1))
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(shape.loan_pool.max(1))
            .backpressure_strategy(backpressure)
            .create()
            .map_err(|e| setup(format!("create the publisher of `{key}`"))(format!("{e:?}")))?;
        let notifier = self
            .event(key)?
            .notifier_builder()
            .create()
            .map_err(|e| setup(format!("create the notifier of `{key}`"))(format!("{e:?}")))?;
        Ok(Publisher {
            stream: key.to_owned(),
            service,
            publisher,
            notifier,
            shape,
        })
    }

    /// The receiving end of stream `key`, for payloads of type `type_name`.
    pub fn subscriber(
        &self,
        key: &str,
        stream: &str,
        type_name: &str,
        shape: StreamShape,
    ) -> Result<Subscriber, TransportError> {
        self.subscriber_with(key, stream, type_name, shape, false)
    }

    /// The receiving end of an [`Domain::overwriting_publisher`]'s stream.
    pub fn overwriting_subscriber(
        &self,
        key: &str,
        stream: &str,
        type_name: &str,
        shape: StreamShape,
    ) -> Result<Subscriber, TransportError> {
        self.subscriber_with(key, stream, type_name, shape, true)
    }

    fn subscriber_with(
        &self,
        key: &str,
        stream: &str,
        type_name: &str,
        shape: StreamShape,
        overwrite: bool,
    ) -> Result<Subscriber, TransportError> {
        let service = self.pubsub(key, shape, overwrite)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(shape.depth)
            .create()
            .map_err(|e| setup(format!("create a subscriber of `{key}`"))(format!("{e:?}")))?;
        let listener = self
            .event(key)?
            .listener_builder()
            .create()
            .map_err(|e| setup(format!("create the listener of `{key}`"))(format!("{e:?}")))?;
        Ok(Subscriber {
            stream: stream.to_owned(),
            type_name: type_name.to_owned(),
            service,
            subscriber,
            listener,
            lent: Arc::new(AtomicUsize::new(0)),
            max_lent: shape.depth.saturating_sub(1),
        })
    }
}

/// The sending end of a stream.
pub struct Publisher {
    stream: String,
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], WireHeader>,
    publisher: IoxPublisher<Svc, [u8], WireHeader>,
    notifier: Notifier<Svc>,
    shape: StreamShape,
}

/// Shared memory loaned from a publisher: write the payload in place, then [`Loan::send`].
pub struct Loan<'a> {
    publisher: &'a Publisher,
    sample:
        iceoryx2::sample_mut_uninit::SampleMutUninit<Svc, [std::mem::MaybeUninit<u8>], WireHeader>,
}

impl Loan<'_> {
    /// The payload bytes, zeroed.
    pub fn bytes_mut(&mut self) -> &mut [std::mem::MaybeUninit<u8>] {
        self.sample.payload_mut()
    }

    /// Sends the loaned payload, which the caller has fully written, with `header`.
    ///
    /// # Safety
    /// Every byte of [`Loan::bytes_mut`] must have been written.
    pub unsafe fn send(mut self, header: WireHeader) -> Result<usize, TransportError> {
        *self.sample.user_header_mut() = header;
        // SAFETY: the caller wrote every byte.
        let sample = unsafe { self.sample.assume_init() };
        let n = sample
            .send()
            .map_err(|e| self.publisher.stream_err(format!("send: {e:?}")))?;
        self.publisher.wake();
        Ok(n)
    }
}

impl Publisher {
    fn stream_err(&self, detail: String) -> TransportError {
        TransportError::Stream {
            stream: self.stream.clone(),
            detail,
        }
    }

    fn wake(&self) {
        // A listener that is gone has nothing to wake.
        let _ = self.notifier.notify();
    }

    /// Loans `len` bytes of shared memory for a payload.
    pub fn loan(&self, len: usize) -> Result<Loan<'_>, TransportError> {
        if len > self.shape.frame_capacity {
            return Err(TransportError::TooLarge {
                stream: self.stream.clone(),
                len,
                capacity: self.shape.frame_capacity,
            });
        }
        let sample = self.publisher.loan_slice_uninit(len).map_err(|e| match e {
            LoanError::ExceedsMaxLoans => TransportError::LoanPoolExhausted {
                stream: self.stream.clone(),
                pool: self.shape.loan_pool,
            },
            LoanError::ExceedsMaxLoanSize => TransportError::TooLarge {
                stream: self.stream.clone(),
                len,
                capacity: self.shape.frame_capacity,
            },
            other => self.stream_err(format!("loan: {other:?}")),
        })?;
        Ok(Loan {
            publisher: self,
            sample,
        })
    }

    /// Sends an event, copying a message's payload into shared memory once.
    pub fn send(&self, event: &WireEvent) -> Result<usize, TransportError> {
        let payload: &[u8] = match event {
            WireEvent::Message(e) => &e.payload,
            _ => &[],
        };
        self.send_parts(WireHeader::for_event(event), payload)
    }

    /// Sends `header` with a copy of `payload`.
    pub fn send_parts(&self, header: WireHeader, payload: &[u8]) -> Result<usize, TransportError> {
        let mut loan = self.loan(payload.len())?;
        for (dst, src) in loan.bytes_mut().iter_mut().zip(payload) {
            dst.write(*src);
        }
        // SAFETY: every byte was written just above.
        unsafe { loan.send(header) }
    }

    /// Subscribers connected now.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Waits (start-up only) until `n` subscribers are connected.
    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> Result<(), TransportError> {
        let deadline = Instant::now() + timeout;
        while self.subscribers() < n {
            if Instant::now() > deadline {
                return Err(self.stream_err(format!(
                    "{} of {n} subscribers connected after {timeout:?}",
                    self.subscribers()
                )));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }
}

/// The receiving end of a stream.
pub struct Subscriber {
    stream: String,
    type_name: String,
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], WireHeader>,
    subscriber: IoxSubscriber<Svc, [u8], WireHeader>,
    listener: Listener<Svc>,
    /// Samples handed out without a copy and still alive.
    lent: Arc<AtomicUsize>,
    max_lent: usize,
}

/// A received sample kept alive as the bytes of an [`Envelope`]: read in place.
struct Lent {
    sample: Sample<Svc, [u8], WireHeader>,
    lent: Arc<AtomicUsize>,
}

impl AsRef<[u8]> for Lent {
    fn as_ref(&self) -> &[u8] {
        self.sample.payload()
    }
}

impl Drop for Lent {
    fn drop(&mut self) {
        self.lent.fetch_sub(1, Ordering::AcqRel);
    }
}

impl Subscriber {
    fn stream_err(&self, detail: String) -> TransportError {
        TransportError::Stream {
            stream: self.stream.clone(),
            detail,
        }
    }

    /// Waits (start-up only) until the stream's publisher exists, then receives once: only
    /// a subscriber that has received since the publisher appeared is waited for by it, so
    /// after this nothing the publisher sends is lost. Call before anything is sent.
    pub fn connect(&self, timeout: Duration) -> Result<(), TransportError> {
        let deadline = Instant::now() + timeout;
        while self.service.dynamic_config().number_of_publishers() == 0 {
            if Instant::now() > deadline {
                return Err(self.stream_err(format!("no publisher appeared within {timeout:?}")));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        match self.subscriber.receive() {
            Ok(None) => Ok(()),
            Ok(Some(_)) => Err(self.stream_err("a message arrived before the run started".into())),
            Err(e) => Err(self.stream_err(format!("first receive: {e:?}"))),
        }
    }

    /// The next event, if one is there now.
    pub fn try_recv(&self) -> Result<Option<WireEvent>, TransportError> {
        let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| self.stream_err(format!("receive: {e:?}")))?
        else {
            return Ok(None);
        };
        let header = *sample.user_header();
        // Zero-copy while few samples are held; beyond that copy, so that a node holding
        // messages (a join waiting for its partner) never starves the stream.
        let payload = if self.lent.load(Ordering::Acquire) < self.max_lent {
            self.lent.fetch_add(1, Ordering::AcqRel);
            Bytes::from_owner(Lent {
                sample,
                lent: self.lent.clone(),
            })
        } else {
            Bytes::copy_from_slice(sample.payload())
        };
        Ok(Some(header.into_event(
            &self.stream,
            &self.type_name,
            payload,
        )?))
    }

    /// The next event, waiting up to `timeout` for one (woken by the publisher's notifier).
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<WireEvent>, TransportError> {
        if let Some(e) = self.try_recv()? {
            return Ok(Some(e));
        }
        self.listener
            .timed_wait(|_| {}, timeout)
            .map_err(|e| self.stream_err(format!("wait: {e:?}")))?;
        self.try_recv()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Envelope, Time, encode};

    fn run_id(test: &str) -> String {
        format!("t{}{test}", std::process::id())
    }

    /// Removes a test's namespace and checks that nothing of it is left. iceoryx2 may still
    /// be releasing a node's management segment just after the node is dropped, so removal
    /// is repeated for a moment before anything left counts as a leak.
    fn clean(run: &str) {
        for _ in 0..50 {
            Domain::remove(run).unwrap();
            if Domain::leftovers(run).is_empty() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        panic!("run {run} left {:?}", Domain::leftovers(run));
    }

    const SHAPE: StreamShape = StreamShape {
        frame_capacity: 1 << 20,
        depth: 4,
        subscribers: 1,
        loan_pool: 2,
    };

    #[test]
    fn a_namespace_id_cannot_name_a_path() {
        let victim = std::env::temp_dir().join(format!("dbt-victim-{}", std::process::id()));
        std::fs::create_dir_all(&victim).unwrap();
        let id = format!("../../..{}", victim.display());
        let e = Domain::remove(&id).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidInput);
        assert!(
            victim.exists(),
            "nothing outside the runtime's folder is removed"
        );
        std::fs::remove_dir(&victim).unwrap();
        assert!(Domain::open("a/b", "n").is_err());
        assert!(Domain::open("", "n").is_err());
    }

    #[test]
    fn events_cross_in_place_and_the_domain_cleans_up() {
        let run = run_id("a");
        {
            let d = Domain::open(&run, "test").unwrap();
            let sub = d
                .subscriber("dallebot/x/n/out", "n/out", "f64", SHAPE)
                .unwrap();
            let publ = d.publisher("dallebot/x/n/out", SHAPE).unwrap();
            publ.wait_for_subscribers(1, Duration::from_secs(5))
                .unwrap();
            let env = Envelope::new("n/out", 0, Time::at(5), encode(&2.5f64).unwrap());
            for ev in [
                WireEvent::Message(env.clone()),
                WireEvent::Watermark(Time::at(10)),
                WireEvent::End,
            ] {
                assert_eq!(publ.send(&ev).unwrap(), 1);
            }
            let got = sub.recv_timeout(Duration::from_secs(5)).unwrap().unwrap();
            assert_eq!(got, WireEvent::Message(env));
            assert_eq!(
                sub.recv_timeout(Duration::from_secs(5)).unwrap(),
                Some(WireEvent::Watermark(Time::at(10)))
            );
            assert_eq!(
                sub.recv_timeout(Duration::from_secs(5)).unwrap(),
                Some(WireEvent::End)
            );
            assert_eq!(sub.recv_timeout(Duration::from_millis(10)).unwrap(), None);
        }
        assert!(
            !Domain::leftovers(&run).is_empty(),
            "a run leaves state until removed"
        );
        clean(&run);
    }

    #[test]
    fn capacity_and_loan_pool_errors_say_what_to_raise() {
        let run = run_id("b");
        {
            let d = Domain::open(&run, "test").unwrap();
            let shape = StreamShape {
                frame_capacity: 1024,
                ..SHAPE
            };
            let publ = d.publisher("dallebot/x/n/big", shape).unwrap();
            let e = publ.loan(4096).err().unwrap().to_string();
            assert!(
                e.contains("4096-byte payload exceeds the frame capacity of 1024"),
                "{e}"
            );
            assert!(e.contains("shm.frame_capacity"), "{e}");
            let _a = publ.loan(8).unwrap();
            let _b = publ.loan(8).unwrap();
            let e = publ.loan(8).err().unwrap().to_string();
            assert!(e.contains("loan pool is exhausted"), "{e}");
            assert!(e.contains("shm.loan_pool"), "{e}");
        }
        clean(&run);
    }

    #[test]
    fn held_samples_beyond_the_limit_are_copied_not_refused() {
        let run = run_id("c");
        {
            let d = Domain::open(&run, "test").unwrap();
            let sub = d
                .subscriber("dallebot/x/n/held", "n/held", "u64", SHAPE)
                .unwrap();
            let publ = d.publisher("dallebot/x/n/held", SHAPE).unwrap();
            let mut held = Vec::new();
            for round in 0..3u64 {
                for k in 0..SHAPE.depth as u64 {
                    let seq = round * 10 + k;
                    let env = Envelope::new("n/held", seq, Time::at(seq), encode(&seq).unwrap());
                    publ.send(&WireEvent::Message(env)).unwrap();
                }
                while let Some(ev) = sub.try_recv().unwrap() {
                    held.push(ev);
                }
            }
            assert_eq!(held.len(), 3 * SHAPE.depth);
        }
        clean(&run);
    }
}
