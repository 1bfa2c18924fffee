//! Streams between machines through zenoh: key `dallebot/<dataflow>/<node>/<output>`, the
//! same wire bytes as on the host ([`crate::wire`]), reliable with blocking congestion
//! control so that nothing is dropped.
//!
//! Topology: each machine's daemon is a zenoh router listening on that machine's endpoints
//! and connected to the other machines'; node processes and the coordinator are clients of
//! their machine's router. Multicast and gossip scouting are off: only the endpoints the
//! descriptor lists are ever contacted. Optional TLS, mutual when configured.

use crate::CodecError;
use crate::wire::{self, StreamOrder, WireEvent, WireHeader};
use bytes::Bytes;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("zenoh: cannot {what}: {detail}")]
    Zenoh { what: String, detail: String },
    #[error("stream `{stream}`: {detail}")]
    Stream { stream: String, detail: String },
    #[error(transparent)]
    Codec(#[from] CodecError),
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> NetError {
    let what = what.into();
    move |e| NetError::Zenoh {
        what,
        detail: e.to_string(),
    }
}

/// TLS material, as files of PEM text.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Tls {
    pub root_ca: PathBuf,
    pub certificate: PathBuf,
    pub private_key: PathBuf,
    /// Both ends prove who they are (mutual TLS).
    pub mutual: bool,
}

/// zenoh's user/password link authentication: the user and password this process proves
/// when it connects, and for a listener the file of `user:password` lines it accepts.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Credentials {
    pub user: String,
    pub password: String,
    pub dictionary: Option<PathBuf>,
}

impl std::fmt::Debug for Credentials {
    // Never the password, not even in a debug print.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Credentials")
            .field("user", &self.user)
            .field("password", &"(hidden)")
            .field("dictionary", &self.dictionary)
            .finish()
    }
}

/// How a process joins the network.
#[derive(Clone, Debug, Default)]
pub struct NetConfig {
    /// `router` for a daemon, `client` for node processes and the coordinator.
    pub router: bool,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub tls: Option<Tls>,
    /// Give up connecting after this long (clients): an unreachable endpoint is an error.
    pub connect_timeout: Duration,
    pub auth: Option<Credentials>,
    /// zenoh `access_control` rules (JSON5) this session enforces on what its links carry.
    pub access_control: Option<String>,
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|i| format!("\"{i}\"")).collect();
    format!("[{}]", quoted.join(","))
}

fn json_str(path: &std::path::Path) -> String {
    json_string(&path.display().to_string())
}

fn json_string(text: &str) -> String {
    serde_json::to_string(text).expect("a string serialises")
}

impl NetConfig {
    fn to_zenoh(&self) -> Result<zenoh::Config, NetError> {
        let mut c = zenoh::Config::default();
        let mut set = |key: &str, value: String| {
            c.insert_json5(key, &value).map_err(|e| NetError::Zenoh {
                what: format!("set `{key}` to {value}"),
                detail: e.to_string(),
            })
        };
        set(
            "mode",
            if self.router {
                "\"router\"".into()
            } else {
                "\"client\"".into()
            },
        )?;
        set("listen/endpoints", json_list(&self.listen))?;
        set("connect/endpoints", json_list(&self.connect))?;
        set("scouting/multicast/enabled", "false".into())?;
        set("scouting/gossip/enabled", "false".into())?;
        // A machine that stops answering is noticed within about a second.
        set("transport/link/tx/lease", "1000".into())?;
        set("transport/link/tx/keep_alive", "4".into())?;
        // Machines that start late, or restart, are found again quickly.
        set(
            "connect/retry",
            "{period_init_ms: 250, period_max_ms: 500, period_increase_factor: 2}".into(),
        )?;
        if !self.router {
            let ms = self.connect_timeout.as_millis().max(1);
            set("connect/timeout_ms", ms.to_string())?;
            set("connect/exit_on_failure", "true".into())?;
            set("transport/unicast/open_timeout", ms.to_string())?;
        }
        if let Some(tls) = &self.tls {
            set(
                "transport/link/tls/root_ca_certificate",
                json_str(&tls.root_ca),
            )?;
            set(
                "transport/link/tls/listen_certificate",
                json_str(&tls.certificate),
            )?;
            set(
                "transport/link/tls/listen_private_key",
                json_str(&tls.private_key),
            )?;
            set(
                "transport/link/tls/connect_certificate",
                json_str(&tls.certificate),
            )?;
            set(
                "transport/link/tls/connect_private_key",
                json_str(&tls.private_key),
            )?;
            set("transport/link/tls/enable_mtls", tls.mutual.to_string())?;
            // Only encrypted links: QUIC (which holds under load) or TLS.
            set("transport/link/protocols", "[\"quic\",\"tls\"]".into())?;
        }
        if let Some(auth) = &self.auth {
            set("transport/auth/usrpwd/user", json_string(&auth.user))?;
            set(
                "transport/auth/usrpwd/password",
                json_string(&auth.password),
            )
            // The password is not said in the error either.
            .map_err(|_| NetError::Zenoh {
                what: "use the password".into(),
                detail: "it is not a valid JSON string".into(),
            })?;
            if let Some(file) = &auth.dictionary {
                set("transport/auth/usrpwd/dictionary_file", json_str(file))?;
            }
        }
        if let Some(rules) = &self.access_control {
            set("access_control", rules.clone())?;
        }
        Ok(c)
    }
}

/// A zenoh session.
#[derive(Clone)]
pub struct Net {
    session: zenoh::Session,
}

impl Net {
    pub fn open(config: &NetConfig) -> Result<Net, NetError> {
        let session = zenoh::open(config.to_zenoh()?)
            .wait()
            .map_err(|e| NetError::Zenoh {
                what: format!(
                    "connect to {} (listening on {})",
                    if config.connect.is_empty() {
                        "nothing".into()
                    } else {
                        config.connect.join(", ")
                    },
                    if config.listen.is_empty() {
                        "nothing".into()
                    } else {
                        config.listen.join(", ")
                    }
                ),
                detail: e.to_string(),
            })?;
        Ok(Net { session })
    }

    /// The session itself, for the transport benchmark's raw-zenoh baseline only: the
    /// runtime goes through the methods of this type.
    #[doc(hidden)]
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// How many routers this session is connected to now: a client whose router (its
    /// machine's daemon) has gone has none.
    pub fn routers(&self) -> usize {
        self.session.info().routers_zid().wait().count()
    }

    /// Puts `bytes` on `key`, reliably, waiting for room rather than dropping them.
    pub fn put(&self, key: &str, bytes: Vec<u8>) -> Result<(), NetError> {
        self.session
            .put(key.to_owned(), bytes)
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zerr(format!("send to `{key}`")))
    }

    /// Receives what is put on the keys matching `pattern`.
    pub fn listen(&self, pattern: &str) -> Result<NetInbox, NetError> {
        let subscriber = self
            .session
            .declare_subscriber(pattern.to_owned())
            .wait()
            .map_err(zerr(format!("listen to `{pattern}`")))?;
        Ok(NetInbox {
            pattern: pattern.to_owned(),
            subscriber,
        })
    }

    /// Announces `token` to everyone who looks (liveliness) until the result is dropped.
    pub fn announce(&self, token: &str) -> Result<Announcement, NetError> {
        let token = self
            .session
            .liveliness()
            .declare_token(token.to_owned())
            .wait()
            .map_err(zerr(format!("announce `{token}`")))?;
        Ok(Announcement(token))
    }

    /// Follows the tokens under `pattern` as they appear and disappear.
    pub fn watch(&self, pattern: &str) -> Result<NetWatch, NetError> {
        let subscriber = self
            .session
            .liveliness()
            .declare_subscriber(pattern.to_owned())
            .wait()
            .map_err(zerr(format!("watch `{pattern}`")))?;
        Ok(NetWatch(subscriber))
    }

    pub fn publisher(&self, key: &str) -> Result<NetPublisher, NetError> {
        let publisher = self
            .session
            .declare_publisher(key.to_owned())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(zerr(format!("publish `{key}`")))?;
        Ok(NetPublisher {
            key: key.to_owned(),
            publisher,
        })
    }

    /// Subscribes to `key`; `presence` names a liveliness token that tells publishers this
    /// subscriber exists (declared after the subscription, so seeing it means the
    /// subscription has arrived too). The token goes once the stream's end has arrived, so
    /// that the publisher knows when it may close its session.
    pub fn subscriber(
        &self,
        key: &str,
        stream: &str,
        type_name: &str,
        presence: &str,
    ) -> Result<NetSubscriber, NetError> {
        let subscriber = self
            .session
            .declare_subscriber(key.to_owned())
            .wait()
            .map_err(zerr(format!("subscribe to `{key}`")))?;
        let token = self
            .session
            .liveliness()
            .declare_token(presence.to_owned())
            .wait()
            .map_err(zerr(format!("announce the subscriber of `{key}`")))?;
        Ok(NetSubscriber {
            stream: stream.to_owned(),
            type_name: type_name.to_owned(),
            subscriber,
            presence: std::sync::Mutex::new(Some(token)),
            order: Default::default(),
        })
    }

    /// Liveliness tokens alive now under `pattern` (e.g. `dallebot-sub/<run>/<stream>/*`).
    pub fn alive(&self, pattern: &str, timeout: Duration) -> Result<Vec<String>, NetError> {
        let replies = self
            .session
            .liveliness()
            .get(pattern.to_owned())
            .timeout(timeout)
            .wait()
            .map_err(zerr(format!("look up `{pattern}`")))?;
        let mut keys = Vec::new();
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                keys.push(s.key_expr().as_str().to_owned());
            }
        }
        keys.sort();
        keys.dedup();
        Ok(keys)
    }

    /// Waits (start-up only) until `n` tokens are alive under `pattern`.
    pub fn wait_alive(&self, pattern: &str, n: usize, timeout: Duration) -> Result<(), NetError> {
        let deadline = Instant::now() + timeout;
        loop {
            let now = self.alive(pattern, Duration::from_millis(500))?;
            if now.len() >= n {
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(NetError::Zenoh {
                    what: format!("find {n} subscribers under `{pattern}`"),
                    detail: format!("{} after {timeout:?}", now.len()),
                });
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until no token matches `pattern`, for at most `timeout`; how many are left.
    pub fn wait_gone(&self, pattern: &str, timeout: Duration) -> Result<usize, NetError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = self.alive(pattern, Duration::from_millis(200))?.len();
            if left == 0 || Instant::now() >= deadline {
                return Ok(left);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

type SampleQueue =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// What is put on the keys of one pattern ([`Net::listen`]).
pub struct NetInbox {
    pattern: String,
    subscriber: SampleQueue,
}

impl NetInbox {
    /// The next `(key, bytes)` within `timeout`, if any.
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<(String, Vec<u8>)>, NetError> {
        let sample = self
            .subscriber
            .recv_timeout(timeout)
            .map_err(zerr(format!("receive on `{}`", self.pattern)))?;
        Ok(sample.map(|s| {
            (
                s.key_expr().as_str().to_owned(),
                s.payload().to_bytes().into_owned(),
            )
        }))
    }
}

/// A token announced while this lives ([`Net::announce`]).
pub struct Announcement(#[allow(dead_code)] zenoh::liveliness::LivelinessToken);

/// Tokens of one pattern appearing and disappearing ([`Net::watch`]).
pub struct NetWatch(SampleQueue);

impl NetWatch {
    /// The key of a token that has disappeared since the last call, if any; never waits.
    pub fn gone(&self) -> Option<String> {
        while let Ok(Some(s)) = self.0.recv_timeout(Duration::ZERO) {
            if s.kind() == zenoh::sample::SampleKind::Delete {
                return Some(s.key_expr().as_str().to_owned());
            }
        }
        None
    }
}

pub struct NetPublisher {
    key: String,
    publisher: zenoh::pubsub::Publisher<'static>,
}

impl NetPublisher {
    pub fn send(&self, event: &WireEvent) -> Result<(), NetError> {
        self.send_frame(wire::to_frame(event))
    }

    /// Sends bytes already in wire form ([`wire::to_frame`]).
    pub fn send_frame(&self, frame: Vec<u8>) -> Result<(), NetError> {
        self.put(zenoh::bytes::ZBytes::from(frame))
    }

    /// Sends `header ++ payload` without copying the payload: zenoh takes both slices.
    pub fn send_parts(&self, header: WireHeader, payload: Bytes) -> Result<(), NetError> {
        let mut w = zenoh::bytes::ZBytes::writer();
        w.append(zenoh::bytes::ZBytes::from(
            bytemuck::bytes_of(&header).to_vec(),
        ));
        if !payload.is_empty() {
            w.append(zenoh::bytes::ZBytes::from(payload));
        }
        self.put(w.finish())
    }

    fn put(&self, bytes: zenoh::bytes::ZBytes) -> Result<(), NetError> {
        self.publisher
            .put(bytes)
            .wait()
            .map_err(|e| NetError::Stream {
                stream: self.key.clone(),
                detail: e.to_string(),
            })
    }
}

/// A received sample whose payload is one contiguous slice, kept alive as bytes.
struct Received(zenoh::sample::Sample);

impl AsRef<[u8]> for Received {
    fn as_ref(&self) -> &[u8] {
        match self.0.payload().to_bytes() {
            std::borrow::Cow::Borrowed(b) => b,
            // Only samples that were contiguous are wrapped (checked on receipt).
            std::borrow::Cow::Owned(_) => unreachable!("a contiguous payload stays contiguous"),
        }
    }
}

pub struct NetSubscriber {
    stream: String,
    type_name: String,
    subscriber: SampleQueue,
    /// Held until the stream's end has arrived.
    presence: std::sync::Mutex<Option<zenoh::liveliness::LivelinessToken>>,
    order: std::sync::Mutex<StreamOrder>,
}

impl NetSubscriber {
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<WireEvent>, NetError> {
        let sample = self
            .subscriber
            .recv_timeout(timeout)
            .map_err(|e| NetError::Stream {
                stream: self.stream.clone(),
                detail: e.to_string(),
            })?;
        match sample {
            None => Ok(None),
            Some(s) => {
                // Read in place when zenoh received the message in one piece.
                let bytes = match s.payload().to_bytes() {
                    std::borrow::Cow::Borrowed(_) => Bytes::from_owner(Received(s)),
                    std::borrow::Cow::Owned(v) => Bytes::from(v),
                };
                // Whatever arrives on the key is refused unless it is the producer's next
                // event: bytes that do not decode, and anything out of order, fail the
                // stream naming it rather than ending it.
                let refused = |detail: String| NetError::Stream {
                    stream: self.stream.clone(),
                    detail: format!("refused from the network: {detail}"),
                };
                let event = wire::from_frame(&self.stream, &self.type_name, bytes)
                    .map_err(|e| refused(e.to_string()))?;
                self.order
                    .lock()
                    .expect("stream order")
                    .check(&event)
                    .map_err(refused)?;
                if matches!(event, WireEvent::End) {
                    // Tells the producer that its end arrived.
                    drop(self.presence.lock().expect("presence").take());
                }
                Ok(Some(event))
            }
        }
    }
}
