//! Recordings: MCAP files with one channel per stream, bincode envelopes as messages, zstd
//! chunks, and the descriptor, parameters, seed and versions as metadata at the start (so
//! that a recording cut off by a crash still says what it is).
//!
//! A reader recovers everything up to the last complete chunk of a truncated file.

use crate::dataflow::{Dataflow, params_json};
use crate::digest::{StreamDigest, run_digest};
use crate::executor::{Message, RunReport, Tap};
use dallebot_shm::Envelope;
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
const FORMAT_VERSION: &str = "1";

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
    #[error("{path}: writing the recording failed: {error}")]
    Mcap {
        path: PathBuf,
        error: mcap::McapError,
    },
}

pub struct RecordOptions {
    /// Target size of a compressed chunk; a crash loses at most the chunk being written.
    pub chunk_size: u64,
    /// A chunk is also closed when it is this old, so a slow stream is not held in memory.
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
    last_flush: Instant,
    flush_every: std::time::Duration,
    error: Option<mcap::McapError>,
}

/// Writes a run to an MCAP file. Use [`Recorder::tap`] as the executor's tap, then
/// [`Recorder::finish`] with the run's report.
pub struct Recorder {
    path: PathBuf,
    state: Arc<Mutex<WriterState>>,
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
        let mut result = s
            .writer
            .write_to_known_channel(&header, &message.to_bytes());
        if result.is_ok() && s.last_flush.elapsed() >= s.flush_every {
            result = s.writer.flush();
            s.last_flush = Instant::now();
        }
        if let Err(e) = result {
            s.error = Some(e);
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
        Ok(Recorder {
            path: path.to_owned(),
            state: Arc::new(Mutex::new(WriterState {
                writer,
                channels,
                last_flush: Instant::now(),
                flush_every: options.flush_every,
                error: None,
            })),
        })
    }

    pub fn tap(&self) -> Box<dyn Tap> {
        Box::new(RecorderTap(self.state.clone()))
    }

    /// Writes the run's summary and closes the file.
    pub fn finish(self, report: Option<&RunReport>) -> Result<(), RecordError> {
        let mcap_err = |source| RecordError::Mcap {
            path: self.path.clone(),
            error: source,
        };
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
                        (
                            "drops".to_owned(),
                            serde_json::to_string(&drops).expect("json"),
                        ),
                    ]),
                })
                .map_err(mcap_err)?;
        }
        s.writer.finish().map_err(mcap_err)?;
        Ok(())
    }
}

/// The length of the prefix of an MCAP file made of whole top-level records, and why the
/// rest was cut off. The reader is only ever given whole records: a cut-off length field
/// would otherwise reach its arithmetic unchecked.
fn whole_records(bytes: &[u8]) -> (usize, Option<String>) {
    const DATA_END: u8 = 0x0F;
    let mut at = mcap::MAGIC.len();
    while at < bytes.len() {
        let Some(head) = bytes.get(at..at + 9) else {
            return (at, Some(format!("a record header is cut off at byte {at}")));
        };
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        let available = (bytes.len() - at - 9) as u64;
        if len > available {
            return (
                at,
                Some(format!(
                    "the record at byte {at} claims {len} bytes, only {available} remain"
                )),
            );
        }
        if head[0] == DATA_END {
            // The summary after the data section is not needed for a linear read.
            return (bytes.len(), None);
        }
        at += 9 + len as usize;
    }
    (at, None)
}

/// One stream of a recording.
#[derive(Clone, Debug)]
pub struct RecordedStream {
    pub name: String,
    pub type_name: String,
    pub messages: Vec<Message>,
    pub digest: StreamDigest,
}

/// A recording read back.
#[derive(Clone, Debug)]
pub struct Recording {
    pub path: PathBuf,
    pub name: String,
    pub seed: u64,
    pub descriptor: String,
    pub overrides: Vec<String>,
    pub params: serde_json::Value,
    pub versions: BTreeMap<String, String>,
    /// In channel order (the dataflow's stream order).
    pub streams: Vec<RecordedStream>,
    /// The file ended before its data end record: a crash or a copy cut short.
    pub truncated: bool,
    /// Why reading stopped early, when truncated.
    pub truncation: Option<String>,
    /// Lossy-input drops the run reported, by `node.input`.
    pub drops: BTreeMap<String, u64>,
    /// The digest the run itself reported (absent when truncated).
    pub reported_digest: Option<String>,
}

/// What a pass over a recording's records found so far.
#[derive(Default)]
struct Scanned {
    run: Option<BTreeMap<String, String>>,
    summary: Option<BTreeMap<String, String>>,
    profile_ok: bool,
    /// Channel id to index in `streams`.
    channels: BTreeMap<u16, usize>,
    streams: Vec<RecordedStream>,
    complete: bool,
    truncation: Option<String>,
}

impl Scanned {
    /// Takes one record in: true at the data end; an error says why the file is not a
    /// recording.
    fn take(&mut self, record: mcap::records::Record) -> Result<bool, String> {
        use mcap::records::Record;
        match record {
            Record::Header(h) => self.profile_ok = h.profile == PROFILE,
            Record::Metadata(m) if m.name == RUN_METADATA => self.run = Some(m.metadata),
            Record::Metadata(m) if m.name == SUMMARY_METADATA => self.summary = Some(m.metadata),
            Record::Channel(c) => {
                if c.message_encoding != MESSAGE_ENCODING {
                    return Err(format!(
                        "channel `{}` has message encoding `{}`",
                        c.topic, c.message_encoding
                    ));
                }
                if let std::collections::btree_map::Entry::Vacant(slot) = self.channels.entry(c.id)
                {
                    slot.insert(self.streams.len());
                    self.streams.push(RecordedStream {
                        name: c.topic.clone(),
                        type_name: c.metadata.get("type").cloned().unwrap_or_default(),
                        messages: Vec::new(),
                        digest: StreamDigest::default(),
                    });
                }
            }
            Record::Message { header, data } => {
                let Some(&k) = self.channels.get(&header.channel_id) else {
                    return Err(format!(
                        "a message on unknown channel {}",
                        header.channel_id
                    ));
                };
                let stream = &mut self.streams[k];
                let env = Envelope::from_bytes(&data).map_err(|e| {
                    format!("message {} of `{}`: {e}", header.sequence, stream.name)
                })?;
                stream.digest.update(&env);
                stream.messages.push(Arc::new(env));
            }
            Record::DataEnd(_) => {
                self.complete = true;
                return Ok(true);
            }
            _ => {}
        }
        Ok(false)
    }
}

impl Recording {
    pub fn open(path: &Path) -> Result<Recording, RecordError> {
        let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
            path: path.to_owned(),
            what: "cannot read the recording",
            error: source,
        })?;
        Recording::parse(path, &bytes)
    }

    pub fn parse(path: &Path, bytes: &[u8]) -> Result<Recording, RecordError> {
        let not = |reason: String| RecordError::NotARecording {
            path: path.to_owned(),
            reason,
        };
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(not("it does not start with the MCAP magic bytes".into()));
        }
        let (whole, cut) = whole_records(bytes);
        let reader = mcap::read::ChunkFlattener::new_with_options(
            &bytes[..whole],
            enumset::enum_set!(mcap::read::Options::IgnoreEndMagic),
        )
        .map_err(|e| not(e.to_string()))?;
        let mut found = Scanned {
            truncation: cut,
            ..Scanned::default()
        };
        for record in reader {
            match record {
                Ok(r) => {
                    if found.take(r).map_err(not)? {
                        break;
                    }
                }
                Err(e) => {
                    found.truncation = Some(e.to_string());
                    break;
                }
            }
        }
        let Scanned {
            run,
            summary,
            profile_ok,
            streams,
            complete,
            truncation,
            ..
        } = found;
        if !profile_ok {
            return Err(not(format!("its MCAP profile is not `{PROFILE}`")));
        }
        let run = run.ok_or_else(|| not("it has no `dallebot.run` metadata".into()))?;
        let get = |k: &str| run.get(k).cloned().unwrap_or_default();
        let summary = summary.unwrap_or_default();
        Ok(Recording {
            path: path.to_owned(),
            name: get("name"),
            seed: get("seed")
                .parse()
                .map_err(|_| not("its seed is not a number".into()))?,
            descriptor: get("descriptor"),
            overrides: serde_json::from_str(&get("overrides")).unwrap_or_default(),
            params: serde_json::from_str(&get("params")).unwrap_or_default(),
            versions: serde_json::from_str(&get("versions")).unwrap_or_default(),
            streams,
            truncated: !complete,
            truncation: if complete {
                None
            } else {
                Some(
                    truncation.unwrap_or_else(|| "the file ends before its data end record".into()),
                )
            },
            drops: summary
                .get("drops")
                .and_then(|d| serde_json::from_str(d).ok())
                .unwrap_or_default(),
            reported_digest: summary.get("digest").cloned(),
        })
    }

    pub fn messages(&self) -> u64 {
        self.streams.iter().map(|s| s.digest.messages).sum()
    }

    pub fn digest(&self) -> String {
        run_digest(self.streams.iter().map(|s| (s.name.as_str(), &s.digest)))
    }

    pub fn stream(&self, name: &str) -> Option<&RecordedStream> {
        self.streams.iter().find(|s| s.name == name)
    }
}
