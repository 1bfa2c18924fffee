//! Reading a recording back without trusting it.
//!
//! A recording may come from a crash, a full disk, a bad copy or a hostile hand. Every length
//! is checked against what remains of the file before anything is allocated, every chunk
//! against its size and CRC, and the whole against the counts and digest in the file's own
//! summary. What cannot be read is reported as damage (where, and how many messages it lost)
//! and reading resumes at the next record that can be verified, so everything readable around
//! a damaged chunk is recovered. A file that simply stops is truncated, not damaged.

use super::{
    MESSAGE_ENCODING, PROFILE, RUN_METADATA, RecordError, SUMMARY_METADATA, TIMING_METADATA,
};
use crate::digest::{StreamDigest, run_digest};
use crate::profile::Profile;
use dallebot_shm::Envelope;
use mcap::records::{Record, op};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Read;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The most a chunk may decompress to. The writer closes chunks at 256 KiB, so only a single
/// message larger than this (a frame of over a gigabyte) could exceed it.
pub const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// One stream of a recording.
#[derive(Clone, Debug)]
pub struct RecordedStream {
    pub name: String,
    pub type_name: String,
    pub messages: Vec<crate::executor::Message>,
    pub digest: StreamDigest,
}

impl RecordedStream {
    fn empty(name: String, type_name: String) -> RecordedStream {
        RecordedStream {
            name,
            type_name,
            messages: Vec::new(),
            digest: StreamDigest::default(),
        }
    }
}

/// A part of the file that could not be read.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Damage {
    /// Byte offset of the damaged record.
    pub at: u64,
    /// The damaged chunk, counting the file's chunks from 0, when the damage is in one.
    pub chunk: Option<usize>,
    pub what: String,
    /// Messages known to be lost there (from the chunk's message indexes), when known.
    pub messages_lost: Option<u64>,
}

/// What reading a recording found, from best to worst.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Whole, and equal to its own summary.
    Ok,
    /// Whole up to where the file stops (a crash, a copy cut short).
    Truncated,
    /// Something in the file is not what was written.
    Damaged,
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Verdict::Ok => "ok",
            Verdict::Truncated => "truncated",
            Verdict::Damaged => "damaged",
        })
    }
}

impl Verdict {
    /// The exit code of `inspect` for it, and of anything refusing a file for it.
    pub fn exit_code(self) -> u8 {
        match self {
            Verdict::Ok => 0,
            Verdict::Truncated => 3,
            Verdict::Damaged => 4,
        }
    }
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
    /// Why reading stopped early, when the file ends before its data end record (a crash, a
    /// copy cut short).
    pub truncation: Option<String>,
    /// What could not be read, in file order.
    pub damage: Vec<Damage>,
    /// The number of messages the file's summary says it holds, when it has one.
    pub expected_messages: Option<u64>,
    /// Lossy-input drops the run reported, by `node.input`.
    pub drops: BTreeMap<String, u64>,
    /// The digest the run itself reported (absent when truncated or when the run failed).
    pub reported_digest: Option<String>,
    /// The run was stopped (Ctrl-C): its timers ended where the recording ends.
    pub stopped: bool,
    /// Where the run's time went, when it ended and its timing could be read.
    pub timing: Option<Profile>,
}

/// A top-level record: its opcode, where it starts, and where its body lies.
struct Frame {
    op: u8,
    at: usize,
    body: Range<usize>,
}

enum Framed {
    Record(Frame),
    End,
    Cut(String),
}

/// The record at `at`, if its header and body lie within `bytes`.
fn frame(bytes: &[u8], at: usize) -> Framed {
    if at >= bytes.len() {
        return Framed::End;
    }
    let Some(head) = bytes.get(at..at + 9) else {
        return Framed::Cut(format!("a record header is cut off at byte {at}"));
    };
    let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
    let available = (bytes.len() - at - 9) as u64;
    if len > available {
        return Framed::Cut(format!(
            "the record at byte {at} claims {len} bytes, only {available} remain"
        ));
    }
    let start = at + 9;
    Framed::Record(Frame {
        op: head[0],
        at,
        body: start..start + len as usize,
    })
}

/// Little-endian fields read off the front of a record body.
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        if n > self.0.len() {
            return Err(format!("a field of {n} bytes runs past the record's end"));
        }
        let (head, rest) = self.0.split_at(n);
        self.0 = rest;
        Ok(head)
    }

    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4")))
    }

    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8")))
    }

    fn string(&mut self) -> Result<&'a [u8], String> {
        let len = self.u32()? as usize;
        self.take(len)
    }
}

/// A chunk's records, decompressed and checked against its header's size and CRC. The
/// claimed size only bounds the output; memory grows with what the data really holds.
fn open_chunk(body: &[u8]) -> Result<Vec<u8>, String> {
    let mut f = Fields(body);
    let _times = f.take(16)?;
    let size = f.u64()?;
    let crc = f.u32()?;
    let compression = f.string()?;
    let compressed = f.u64()?;
    let data = f.0;
    if compressed != data.len() as u64 {
        return Err(format!(
            "its header says {compressed} compressed bytes, the record holds {}",
            data.len()
        ));
    }
    if size > MAX_CHUNK_BYTES {
        return Err(format!(
            "it claims {size} bytes uncompressed, more than the {MAX_CHUNK_BYTES} a chunk may hold"
        ));
    }
    let out = match compression {
        b"" => data.to_vec(),
        b"zstd" => {
            let mut out = Vec::new();
            zstd::stream::read::Decoder::with_buffer(data)
                .and_then(|d| d.take(size + 1).read_to_end(&mut out))
                .map_err(|e| format!("it does not decompress: {e}"))?;
            out
        }
        other => {
            return Err(format!(
                "its compression `{}` is not one dallebot writes",
                String::from_utf8_lossy(other)
            ));
        }
    };
    if out.len() as u64 != size {
        return Err(format!(
            "it decompresses to {} bytes, its header says {size}",
            out.len()
        ));
    }
    if crc != 0 && crc32fast::hash(&out) != crc {
        return Err("its content does not match its CRC".into());
    }
    Ok(out)
}

/// The number of entries of a message index record, if its lengths agree with each other.
fn message_index_entries(body: &[u8]) -> Option<u64> {
    let mut f = Fields(body);
    f.take(2).ok()?;
    let len = f.u32().ok()? as usize;
    (len == f.0.len() && len.is_multiple_of(16)).then_some((len / 16) as u64)
}

/// Whether a record that can be verified starts at `at`: a chunk whose CRC holds, a message
/// index whose lengths agree, dallebot metadata, or the data end. Reading resumes at one
/// after damage; a chance match of all that in damaged bytes is vanishingly unlikely.
fn verifiable(bytes: &[u8], at: usize) -> bool {
    if !matches!(
        bytes.get(at),
        Some(&(op::CHUNK | op::MESSAGE_INDEX | op::METADATA | op::DATA_END))
    ) {
        return false;
    }
    let Framed::Record(f) = frame(bytes, at) else {
        return false;
    };
    let body = &bytes[f.body];
    match f.op {
        op::CHUNK => {
            // Cheap tests first: a CRC to verify and a compressed size that fits exactly.
            let mut h = Fields(body);
            let plausible = h.take(24).is_ok()
                && h.u32().is_ok_and(|crc| crc != 0)
                && h.string().is_ok_and(|c| c == b"zstd")
                && h.u64().is_ok_and(|n| n == h.0.len() as u64);
            plausible && open_chunk(body).is_ok()
        }
        op::MESSAGE_INDEX => message_index_entries(body).is_some(),
        op::METADATA => {
            let mut h = Fields(body);
            h.string().is_ok_and(|name| name.starts_with(b"dallebot."))
                && matches!(mcap::parse_record(f.op, body), Ok(Record::Metadata(_)))
        }
        _ => body.len() == 4,
    }
}

/// The first offset after `from` where a verifiable record starts.
fn resync(bytes: &[u8], from: usize) -> Option<usize> {
    (from..bytes.len()).find(|&at| verifiable(bytes, at))
}

/// Whether a header naming the dallebot profile follows where the magic should end: then a
/// damaged magic is damage, not a file of another kind.
fn dallebot_header_at_8(bytes: &[u8]) -> bool {
    let Framed::Record(f) = frame(bytes, mcap::MAGIC.len()) else {
        return false;
    };
    matches!(
        mcap::parse_record(f.op, &bytes[f.body]),
        Ok(Record::Header(h)) if h.profile == PROFILE
    )
}

/// A pass over a recording's records.
#[derive(Default)]
struct Walk {
    run: Option<BTreeMap<String, String>>,
    summary: Option<BTreeMap<String, String>>,
    timing: Option<Profile>,
    statistics: Option<u64>,
    profile_ok: bool,
    /// Channel id to its stream; stream order is channel order.
    streams: BTreeMap<u16, RecordedStream>,
    chunks: usize,
    damage: Vec<Damage>,
    /// The damage entry of the unreadable chunk the next message indexes count for.
    lost_chunk: Option<usize>,
    /// The damage entry of unreadable messages in the chunk being read.
    bad_messages: Option<usize>,
    complete: bool,
    truncation: Option<String>,
}

impl Walk {
    fn damaged(&mut self, at: usize, chunk: Option<usize>, what: String, lost: Option<u64>) {
        self.damage.push(Damage {
            at: at as u64,
            chunk,
            what,
            messages_lost: lost,
        });
    }

    /// Walks the data section from after the magic to its end record, then the summary.
    fn data_section(&mut self, bytes: &[u8]) {
        let mut at = mcap::MAGIC.len();
        loop {
            let f = match frame(bytes, at) {
                Framed::Record(f) => f,
                Framed::End => {
                    let why = "the file ends before its data end record".to_owned();
                    return self.stop(bytes, why);
                }
                Framed::Cut(why) => match resync(bytes, at + 1) {
                    // A whole record further on: this length was damaged, not cut off.
                    Some(next) => {
                        let what = format!("{why}; reading resumed at byte {next}");
                        self.damaged(at, None, what, None);
                        at = next;
                        continue;
                    }
                    None => return self.stop(bytes, why),
                },
            };
            if f.op == op::DATA_END && f.body.len() == 4 {
                self.complete = true;
                self.check_data_crc(bytes, &f);
                self.summary_section(bytes, f.body.end);
                return;
            }
            let next = if f.op != op::DATA_END && self.record(bytes, &f) {
                Some(f.body.end)
            } else {
                if f.op == op::DATA_END {
                    let what = format!("the data end record at byte {} is damaged", f.at);
                    self.damaged(f.at, None, what, None);
                }
                // Where the damaged record says it ends, else the next verifiable record.
                Some(f.body.end)
                    .filter(|&end| verifiable(bytes, end))
                    .or_else(|| resync(bytes, f.at + 1))
            };
            let Some(next) = next else {
                self.stop(bytes, format!("nothing readable follows byte {}", f.at));
                return;
            };
            at = next;
        }
    }

    /// Takes one top-level record of the data section in; false when it is unreadable.
    fn record(&mut self, bytes: &[u8], f: &Frame) -> bool {
        let body = &bytes[f.body.clone()];
        match f.op {
            op::CHUNK => self.chunk(bytes, f),
            op::MESSAGE_INDEX => {
                let Some(n) = message_index_entries(body) else {
                    let what = format!("the message index at byte {} is damaged", f.at);
                    self.damaged(f.at, None, what, None);
                    return false;
                };
                if let Some(k) = self.lost_chunk {
                    *self.damage[k].messages_lost.get_or_insert(0) += n;
                }
                true
            }
            op::HEADER | op::SCHEMA..=op::MESSAGE | op::METADATA => {
                self.lost_chunk = None;
                match mcap::parse_record(f.op, body) {
                    Ok(r) => {
                        self.take(r, f.at, None);
                        true
                    }
                    Err(e) => {
                        let what = format!("the record at byte {} is unreadable: {e}", f.at);
                        self.damaged(f.at, None, what, None);
                        false
                    }
                }
            }
            op::ATTACHMENT => true,
            // The footer and the summary's indexes never come before the data end.
            other => {
                let what = match other {
                    op::FOOTER | op::CHUNK_INDEX..=op::SUMMARY_OFFSET => format!(
                        "byte {} holds a summary record (type 0x{other:02x}) inside the data",
                        f.at
                    ),
                    _ => format!("byte {} holds no MCAP record (type 0x{other:02x})", f.at),
                };
                self.damaged(f.at, None, what, None);
                false
            }
        }
    }

    /// Reading ends before the data end, for `why`: a truncation, unless the file ends as a
    /// whole one does (footer and magic), in which case its data end was damaged.
    fn stop(&mut self, bytes: &[u8], why: String) {
        const FOOTER_AND_MAGIC: usize = 9 + 20 + 8;
        let footer = bytes.len().checked_sub(FOOTER_AND_MAGIC);
        let whole = bytes.ends_with(mcap::MAGIC)
            && footer.is_some_and(|at| {
                bytes[at] == op::FOOTER && bytes[at + 1..at + 9] == 20u64.to_le_bytes()
            });
        if whole {
            let what = format!("{why}, yet the file ends with its footer: its data end is damaged");
            self.damaged(footer.expect("whole"), None, what, None);
        } else {
            self.truncation = Some(why);
        }
    }

    /// Reads a chunk's records; false when the chunk is unreadable.
    fn chunk(&mut self, bytes: &[u8], f: &Frame) -> bool {
        let k = self.chunks;
        self.chunks += 1;
        self.bad_messages = None;
        let records = match open_chunk(&bytes[f.body.clone()]) {
            Ok(r) => r,
            Err(why) => {
                self.damaged(
                    f.at,
                    Some(k),
                    format!("chunk {k} at byte {} is damaged: {why}", f.at),
                    None,
                );
                self.lost_chunk = Some(self.damage.len() - 1);
                return false;
            }
        };
        self.lost_chunk = None;
        let mut at = 0;
        loop {
            let inner = match frame(&records, at) {
                Framed::Record(inner) => inner,
                Framed::End => break,
                Framed::Cut(why) => {
                    self.damaged(
                        f.at,
                        Some(k),
                        format!("chunk {k} at byte {}: {why}", f.at),
                        None,
                    );
                    break;
                }
            };
            match mcap::parse_record(inner.op, &records[inner.body.clone()]) {
                Ok(r) => self.take(r, f.at, Some(k)),
                Err(e) => self.damaged(
                    f.at,
                    Some(k),
                    format!("chunk {k} at byte {}: a record is unreadable: {e}", f.at),
                    None,
                ),
            }
            at = inner.body.end;
        }
        true
    }

    /// Takes one record in; `at` and `chunk` locate it for damage reports.
    fn take(&mut self, record: Record, at: usize, chunk: Option<usize>) {
        match record {
            Record::Header(h) => self.profile_ok = h.profile == PROFILE,
            Record::Metadata(m) if m.name == RUN_METADATA => self.run = Some(m.metadata),
            Record::Metadata(m) if m.name == SUMMARY_METADATA => self.summary = Some(m.metadata),
            Record::Metadata(m) if m.name == TIMING_METADATA => {
                self.timing = m
                    .metadata
                    .get("profile")
                    .and_then(|p| serde_json::from_str(p).ok())
            }
            Record::Channel(c) => {
                if c.message_encoding != MESSAGE_ENCODING {
                    // Its messages still name their stream; only this record is lost.
                    let what = format!(
                        "channel `{}` at byte {at} has message encoding `{}`, not `{MESSAGE_ENCODING}`",
                        c.topic, c.message_encoding
                    );
                    return self.damaged(at, chunk, what, None);
                }
                let type_name = c.metadata.get("type").cloned().unwrap_or_default();
                self.streams
                    .entry(c.id)
                    .or_insert_with(|| RecordedStream::empty(c.topic.clone(), type_name));
            }
            Record::Message { header, data } => match Envelope::from_bytes(&data) {
                // A message whose channel record was lost still names its stream.
                Ok(env) => {
                    let stream = self.streams.entry(header.channel_id).or_insert_with(|| {
                        let h = &env.header;
                        RecordedStream::empty(h.stream.clone(), h.type_name.clone())
                    });
                    if stream.name == env.header.stream {
                        stream.digest.update(&env);
                        stream.messages.push(Arc::new(env));
                    } else {
                        let what = format!(
                            "message {} of channel {} names stream `{}`, the channel is `{}`",
                            header.sequence, header.channel_id, env.header.stream, stream.name
                        );
                        self.bad_message(at, chunk, what);
                    }
                }
                Err(e) => {
                    let what = format!(
                        "message {} of channel {} is unreadable: {e}",
                        header.sequence, header.channel_id
                    );
                    self.bad_message(at, chunk, what);
                }
            },
            _ => {}
        }
    }

    /// Counts an unreadable message, one damage entry per chunk (the first one described).
    fn bad_message(&mut self, at: usize, chunk: Option<usize>, what: String) {
        match self.bad_messages {
            Some(k) if self.damage[k].at == at as u64 => {
                *self.damage[k].messages_lost.get_or_insert(0) += 1;
            }
            _ => {
                let place =
                    chunk.map_or(format!("byte {at}"), |k| format!("chunk {k} at byte {at}"));
                self.damaged(at, chunk, format!("{place}: {what}"), Some(1));
                self.bad_messages = Some(self.damage.len() - 1);
            }
        }
    }

    /// The data end's CRC covers every byte before it: it catches what the chunks' CRCs do
    /// not (metadata, indexes).
    fn check_data_crc(&mut self, bytes: &[u8], end: &Frame) {
        let Ok(saved) = Fields(&bytes[end.body.clone()]).u32() else {
            let what = format!("the data end record at byte {} is cut short", end.at);
            return self.damaged(end.at, None, what, None);
        };
        if saved != 0 && self.damage.is_empty() && crc32fast::hash(&bytes[..end.at]) != saved {
            self.damaged(
                end.at,
                None,
                "the data section does not match its CRC: a record outside the chunks is altered"
                    .into(),
                None,
            );
        }
    }

    /// The summary after the data end repeats the channels and counts the messages.
    fn summary_section(&mut self, bytes: &[u8], mut at: usize) {
        while let Framed::Record(f) = frame(bytes, at) {
            match mcap::parse_record(f.op, &bytes[f.body.clone()]) {
                Ok(Record::Statistics(s)) => self.statistics = Some(s.message_count),
                // A copy: a damaged one is no loss.
                Ok(Record::Channel(c)) if c.message_encoding == MESSAGE_ENCODING => {
                    self.take(Record::Channel(c), f.at, None)
                }
                Ok(Record::Footer(_)) | Err(_) => return,
                Ok(_) => {}
            }
            at = f.body.end;
        }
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
        let mut walk = Walk::default();
        if bytes.is_empty() {
            return Err(not("it is empty".into()));
        }
        if !bytes.starts_with(mcap::MAGIC) {
            if mcap::MAGIC.starts_with(bytes) {
                return Err(RecordError::Truncated {
                    path: path.to_owned(),
                    reason: format!("it ends after {} bytes, within the MCAP magic", bytes.len()),
                });
            }
            if !dallebot_header_at_8(bytes) {
                return Err(not("it does not start with the MCAP magic bytes".into()));
            }
            walk.damaged(
                0,
                None,
                "its first 8 bytes are not the MCAP magic".into(),
                None,
            );
        }
        walk.data_section(bytes);
        let Some(run) = walk.run.take() else {
            let nothing = "so nothing in it can be replayed";
            return Err(match (walk.damage.first(), walk.truncation) {
                (Some(first), _) => RecordError::Damaged {
                    path: path.to_owned(),
                    reason: format!("its run metadata is unreadable ({}), {nothing}", first.what),
                },
                // Cut inside or after the header: a recording that stops, not a foreign file.
                (None, Some(why))
                    if walk.profile_ok || matches!(bytes.get(8), None | Some(&op::HEADER)) =>
                {
                    RecordError::Truncated {
                        path: path.to_owned(),
                        reason: format!("it ends before its run metadata ({why}), {nothing}"),
                    }
                }
                (None, _) if walk.profile_ok => not("it has no `dallebot.run` metadata".into()),
                (None, _) => not(format!("its MCAP profile is not `{PROFILE}`")),
            });
        };
        if !walk.profile_ok {
            let what = format!("its header is unreadable or does not name the `{PROFILE}` profile");
            walk.damaged(mcap::MAGIC.len(), None, what, None);
        }
        let get = |k: &str| run.get(k).cloned().unwrap_or_default();
        let seed = get("seed")
            .parse()
            .map_err(|_| not("its seed is not a number".into()))?;
        let summary = walk.summary.clone().unwrap_or_default();
        let expected = summary
            .get("messages")
            .and_then(|n| n.parse().ok())
            .or(walk.statistics);
        let mut rec = Recording {
            path: path.to_owned(),
            name: get("name"),
            seed,
            descriptor: get("descriptor"),
            overrides: serde_json::from_str(&get("overrides")).unwrap_or_default(),
            params: serde_json::from_str(&get("params")).unwrap_or_default(),
            versions: serde_json::from_str(&get("versions")).unwrap_or_default(),
            streams: walk.streams.into_values().collect(),
            truncation: walk.truncation,
            damage: walk.damage,
            expected_messages: expected,
            drops: summary
                .get("drops")
                .and_then(|d| serde_json::from_str(d).ok())
                .unwrap_or_default(),
            reported_digest: summary.get("digest").cloned(),
            stopped: summary.get("stopped").is_some_and(|s| s == "true"),
            timing: walk.timing.take(),
        };
        if walk.complete && rec.damage.is_empty() {
            rec.check_summary();
        }
        Ok(rec)
    }

    /// A whole file must hold what its summary counts and the digest its run reported.
    fn check_summary(&mut self) {
        let (messages, digest) = (self.messages(), self.digest());
        let what = match (self.expected_messages, &self.reported_digest) {
            (Some(n), _) if n != messages => {
                format!("the file's summary counts {n} messages, {messages} were read")
            }
            (_, Some(d)) if *d != digest => {
                format!("the run's digest in the summary is {d}, the messages read give {digest}")
            }
            _ => return,
        };
        let lost = self.expected_messages.and_then(|n| n.checked_sub(messages));
        self.damage.push(Damage {
            at: 0,
            chunk: None,
            what,
            messages_lost: lost.filter(|&n| n > 0),
        });
    }

    pub fn verdict(&self) -> Verdict {
        if !self.damage.is_empty() {
            Verdict::Damaged
        } else if self.truncation.is_some() {
            Verdict::Truncated
        } else {
            Verdict::Ok
        }
    }

    /// Messages the file should hold and does not give back, when that is known: from the
    /// summary's count, else from the damaged chunks' message indexes.
    pub fn messages_lost(&self) -> Option<u64> {
        if self.verdict() == Verdict::Ok {
            return Some(0);
        }
        if let Some(n) = self.expected_messages {
            return Some(n.saturating_sub(self.messages()));
        }
        let known: Option<Vec<u64>> = self.damage.iter().map(|d| d.messages_lost).collect();
        known.map(|k| k.iter().sum())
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
