//! Recordings: MCAP files with one channel per stream, bincode envelopes as messages, zstd
//! chunks, and the descriptor, parameters, seed and versions as metadata at the start (so
//! that a recording cut off by a crash still says what it is).
//!
//! The reader ([`read`]) trusts nothing in the file: it recovers what a truncated or damaged
//! recording still holds and says which it is.

use crate::dataflow::{Dataflow, params_json};
use crate::executor::{Message, RunReport, Tap};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// Message encoding of every channel: a bincode [`Envelope`].
pub const MESSAGE_ENCODING: &str = "dallebot-envelope-bincode";
pub const PROFILE: &str = "dallebot";
const RUN_METADATA: &str = "dallebot.run";
const SUMMARY_METADATA: &str = "dallebot.summary";
/// The run's timing ([`crate::profile::Profile`] as JSON under `profile`): no digest or
/// check depends on it.
const TIMING_METADATA: &str = "dallebot.timing";
const FORMAT_VERSION: &str = "1";

mod read;
pub use read::{Damage, MAX_CHUNK_BYTES, RecordedStream, Recording, Verdict};

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    // The cause is in the message, not also a `source()`: printed as a chain it would
    // appear twice.
    #[error("{path}: {what}: {error}")]
    Io {
        path: PathBuf,
        what: &'static str,
        error: std::io::Error,
    },
    #[error("{path}: not a dallebot recording: {reason}")]
    NotARecording { path: PathBuf, reason: String },
    #[error("{path}: the recording is damaged: {reason}")]
    Damaged { path: PathBuf, reason: String },
    #[error("{path}: the recording is truncated: {reason}")]
    Truncated { path: PathBuf, reason: String },
    #[error("{path}: writing the recording failed: {error}")]
    Mcap {
        path: PathBuf,
        error: mcap::McapError,
    },
}

pub struct RecordOptions {
    /// Target size of a compressed chunk; a crash loses at most the chunk being written.
    pub chunk_size: u64,
    /// No message waits longer than this to reach the file, even when nothing else is being
    /// written: a crash or `kill -9` loses at most this much of the run.
    pub flush_every: std::time::Duration,
}

impl Default for RecordOptions {
    fn default() -> Self {
        RecordOptions {
            chunk_size: 256 * 1024,
            flush_every: std::time::Duration::from_millis(500),
        }
    }
}

struct WriterState {
    writer: mcap::Writer<BufWriter<File>>,
    channels: Vec<u16>,
    /// When the oldest message not yet handed to the file was written.
    pending_since: Option<Instant>,
    error: Option<mcap::McapError>,
}

impl WriterState {
    /// Closes the chunk being written and hands it to the file.
    fn flush(&mut self) {
        if self.error.is_none()
            && let Err(e) = self.writer.flush()
        {
            self.error = Some(e);
        }
        self.pending_since = None;
    }
}

/// Writes a run to an MCAP file. Use [`Recorder::tap`] as the executor's tap, then
/// [`Recorder::finish`] with the run's report.
pub struct Recorder {
    path: PathBuf,
    state: Arc<Mutex<WriterState>>,
    /// Dropping the sender stops the flusher.
    flusher: Option<(crossbeam_channel::Sender<()>, std::thread::JoinHandle<()>)>,
}

/// Closes the chunk being written once its oldest message is nearly `every` old; it looks
/// five times per `every`, so no message waits longer than `every`.
fn spawn_flusher(
    state: Arc<Mutex<WriterState>>,
    every: std::time::Duration,
) -> (crossbeam_channel::Sender<()>, std::thread::JoinHandle<()>) {
    let (stop, stopped) = crossbeam_channel::bounded::<()>(0);
    let look = every / 5;
    let handle = std::thread::Builder::new()
        .name("dallebot-flush".into())
        .spawn(move || {
            while let Err(crossbeam_channel::RecvTimeoutError::Timeout) = stopped.recv_timeout(look)
            {
                let mut s = state.lock().expect("recorder lock");
                if s.pending_since.is_some_and(|t| t.elapsed() + look >= every) {
                    s.flush();
                }
            }
        })
        .expect("spawn the recorder's flusher");
    (stop, handle)
}

struct RecorderTap(Arc<Mutex<WriterState>>);

impl Tap for RecorderTap {
    fn message(&mut self, stream: usize, message: &Message) {
        let mut s = self.0.lock().expect("recorder lock");
        if s.error.is_some() {
            return;
        }
        let header = mcap::records::MessageHeader {
            channel_id: s.channels[stream],
            // MCAP's sequence is 32-bit; the envelope keeps the full one.
            sequence: message.header.seq as u32,
            log_time: wall_nanos(),
            publish_time: message.header.time.t,
        };
        match s
            .writer
            .write_to_known_channel(&header, &message.to_bytes())
        {
            Ok(()) => {
                s.pending_since.get_or_insert_with(Instant::now);
            }
            Err(e) => s.error = Some(e),
        }
    }
}

fn wall_nanos() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Versions of what produced a recording.
pub fn versions() -> BTreeMap<String, String> {
    BTreeMap::from([
        ("dallebot".to_owned(), env!("CARGO_PKG_VERSION").to_owned()),
        (
            "dallebot-node".to_owned(),
            dallebot_node::VERSION.to_owned(),
        ),
        ("dallebot-shm".to_owned(), dallebot_shm::VERSION.to_owned()),
        ("recording-format".to_owned(), FORMAT_VERSION.to_owned()),
    ])
}

/// The run's metadata: what replays it (descriptor, seed, overrides, parameters) and what
/// made it (format and versions).
fn run_metadata(df: &Dataflow) -> BTreeMap<String, String> {
    let overrides: Vec<String> = df.overrides.iter().map(|o| o.to_string()).collect();
    BTreeMap::from([
        ("format".to_owned(), FORMAT_VERSION.to_owned()),
        ("name".to_owned(), df.name.clone()),
        ("seed".to_owned(), df.seed.to_string()),
        ("descriptor".to_owned(), df.descriptor_text.clone()),
        (
            "overrides".to_owned(),
            serde_json::to_string(&overrides).expect("json"),
        ),
        ("params".to_owned(), params_json(df).to_string()),
        (
            "versions".to_owned(),
            serde_json::to_string(&versions()).expect("json"),
        ),
    ])
}

/// One schema per payload type and one channel per stream, in stream order.
fn add_channels(
    writer: &mut mcap::Writer<BufWriter<File>>,
    df: &Dataflow,
) -> Result<Vec<u16>, mcap::McapError> {
    let mut schemas: BTreeMap<String, u16> = BTreeMap::new();
    let mut channels = Vec::new();
    for s in df.streams() {
        let node = &df.nodes[s.node];
        let port = &node.spec.outputs[s.output];
        let schema = match schemas.get(port.type_name) {
            Some(id) => *id,
            None => {
                let id = writer.add_schema(
                    port.type_name,
                    "dallebot-payload",
                    port.type_version.to_string().as_bytes(),
                )?;
                schemas.insert(port.type_name.to_owned(), id);
                id
            }
        };
        let metadata = BTreeMap::from([
            ("node".to_owned(), node.id.clone()),
            ("output".to_owned(), port.name.to_owned()),
            ("type".to_owned(), port.type_name.to_owned()),
            ("type_version".to_owned(), port.type_version.to_string()),
        ]);
        channels.push(writer.add_channel(
            schema,
            &node.stream(s.output),
            MESSAGE_ENCODING,
            &metadata,
        )?);
    }
    Ok(channels)
}

impl Recorder {
    pub fn create(
        path: &Path,
        df: &Dataflow,
        options: RecordOptions,
    ) -> Result<Recorder, RecordError> {
        let mcap_err = |source| RecordError::Mcap {
            path: path.to_owned(),
            error: source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| RecordError::Io {
                path: dir.to_owned(),
                what: "cannot create the recording's folder",
                error: source,
            })?;
        }
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.to_owned(),
            what: "cannot create the recording",
            error: source,
        })?;
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!("dallebot {}", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(options.chunk_size))
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: RUN_METADATA.into(),
                metadata: run_metadata(df),
            })
            .map_err(mcap_err)?;
        let channels = add_channels(&mut writer, df).map_err(mcap_err)?;
        // Channels and metadata reach the disk before any message.
        writer.flush().map_err(mcap_err)?;
        let state = Arc::new(Mutex::new(WriterState {
            writer,
            channels,
            pending_since: None,
            error: None,
        }));
        Ok(Recorder {
            path: path.to_owned(),
            flusher: Some(spawn_flusher(state.clone(), options.flush_every)),
            state,
        })
    }

    pub fn tap(&self) -> Box<dyn Tap> {
        Box::new(RecorderTap(self.state.clone()))
    }

    /// Writes the run's summary and closes the file.
    pub fn finish(mut self, report: Option<&RunReport>) -> Result<(), RecordError> {
        let mcap_err = |source| RecordError::Mcap {
            path: self.path.clone(),
            error: source,
        };
        if let Some((stop, flusher)) = self.flusher.take() {
            drop(stop);
            let _ = flusher.join();
        }
        let mut s = self.state.lock().expect("recorder lock");
        if let Some(e) = s.error.take() {
            return Err(mcap_err(e));
        }
        if let Some(r) = report {
            let drops: BTreeMap<&str, u64> =
                r.drops.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            s.writer
                .write_metadata(&mcap::records::Metadata {
                    name: SUMMARY_METADATA.into(),
                    metadata: BTreeMap::from([
                        ("digest".to_owned(), r.digest.clone()),
                        ("messages".to_owned(), r.messages().to_string()),
                        ("stopped".to_owned(), r.stopped.to_string()),
                        (
                            "drops".to_owned(),
                            serde_json::to_string(&drops).expect("json"),
                        ),
                    ]),
                })
                .map_err(mcap_err)?;
            s.writer
                .write_metadata(&mcap::records::Metadata {
                    name: TIMING_METADATA.into(),
                    metadata: BTreeMap::from([(
                        "profile".to_owned(),
                        serde_json::to_string(&r.profile).expect("json"),
                    )]),
                })
                .map_err(mcap_err)?;
        }
        s.writer.finish().map_err(mcap_err)?;
        Ok(())
    }
}
