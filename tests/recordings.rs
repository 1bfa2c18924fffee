//! Recordings that are damaged, truncated or crafted. Every one gets a verdict (ok, truncated,
//! damaged) with what it still holds, and nothing in a file makes the reader panic, abort or
//! allocate without bound.

mod common;
use common::*;
use dallebot::record::{RecordOptions, Recording, Verdict};
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

const CHUNK: u8 = 0x06;
const MESSAGE: u8 = 0x05;

/// A recording of the basics example with 400 ticks in small chunks.
fn sample(dir: &Path) -> (PathBuf, Vec<u8>, Recording) {
    let path = dir.join("full.mcap");
    let text = std::fs::read_to_string(example())
        .unwrap()
        .replace("count: 20", "count: 150");
    let registry = dallebot::registry();
    let df = dallebot::dataflow::Dataflow::from_text("long.yaml", &text, &registry, &[]).unwrap();
    dallebot::run_recorded(
        &df,
        &path,
        Default::default(),
        RecordOptions {
            chunk_size: 2048,
            ..Default::default()
        },
    )
    .unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let rec = Recording::parse(&path, &bytes).unwrap();
    assert_eq!(rec.verdict(), Verdict::Ok);
    (path, bytes, rec)
}

/// The records of a well-formed MCAP byte string: opcode, offset, body.
fn records(bytes: &[u8], from: usize) -> Vec<(u8, usize, Range<usize>)> {
    let mut out = Vec::new();
    let mut at = from;
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        out.push((bytes[at], at, at + 9..at + 9 + len));
        at += 9 + len;
    }
    out
}

fn chunks(bytes: &[u8]) -> Vec<(usize, Range<usize>)> {
    records(bytes, 8)
        .into_iter()
        .take_while(|r| r.0 != 0x0F)
        .filter(|r| r.0 == CHUNK)
        .map(|r| (r.1, r.2))
        .collect()
}

/// Chunk body layout: start and end time, uncompressed size, CRC, compression, compressed
/// size, data (zstd).
fn decompressed(bytes: &[u8], body: &Range<usize>) -> Vec<u8> {
    zstd::decode_all(&bytes[body.start + 44..body.end]).unwrap()
}

fn messages_in_chunk(bytes: &[u8], body: &Range<usize>) -> u64 {
    let inner = decompressed(bytes, body);
    records(&inner, 0).iter().filter(|r| r.0 == MESSAGE).count() as u64
}

/// The file with chunk `k`'s records rewritten by `edit`, then compressed again with a size
/// and CRC that match: damage that only the records' own lengths and contents can reveal.
fn rewrite_chunk(bytes: &[u8], k: usize, edit: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let (at, body) = chunks(bytes)[k].clone();
    let mut inner = decompressed(bytes, &body);
    edit(&mut inner);
    let data = zstd::encode_all(&inner[..], 3).unwrap();
    let mut chunk = bytes[body.start..body.start + 16].to_vec();
    chunk.extend((inner.len() as u64).to_le_bytes());
    chunk.extend(crc32fast::hash(&inner).to_le_bytes());
    chunk.extend(4u32.to_le_bytes());
    chunk.extend(b"zstd");
    chunk.extend((data.len() as u64).to_le_bytes());
    chunk.extend(data);
    let mut out = bytes[..at].to_vec();
    out.push(CHUNK);
    out.extend((chunk.len() as u64).to_le_bytes());
    out.extend(chunk);
    out.extend(&bytes[body.end..]);
    out
}

/// Sets the length field of the first record of chunk `k` whose opcode is `op` (of its first
/// record if it has none).
fn inner_length(bytes: &[u8], k: usize, op: u8, len: u64) -> Vec<u8> {
    rewrite_chunk(bytes, k, |inner| {
        let all = records(inner, 0);
        let (_, at, _) = all.iter().find(|r| r.0 == op).unwrap_or(&all[0]).clone();
        inner[at + 1..at + 9].copy_from_slice(&len.to_le_bytes());
    })
}

/// One random damage of the kinds a crash, a disk or a hand does, and the first byte it
/// changed.
fn damage(bytes: &[u8], rng: &mut impl Rng, kind: usize) -> (Vec<u8>, usize) {
    let mut b = bytes.to_vec();
    let n = b.len();
    let first = match kind {
        0 => {
            b.truncate(rng.random_range(0..n));
            b.len()
        }
        1 => {
            let at: Vec<usize> = (0..rng.random_range(1..=8))
                .map(|_| rng.random_range(0..n))
                .collect();
            for &i in &at {
                b[i] ^= 1 << rng.random_range(0..8);
            }
            at.into_iter().min().unwrap()
        }
        2 => {
            let start = rng.random_range(0..n);
            let end = (start + rng.random_range(1..=4096)).min(n);
            b[start..end].fill(0);
            start
        }
        3 => {
            let all = records(bytes, 8);
            let (_, at, body) = &all[rng.random_range(0..all.len())];
            let len = body.len() as u64;
            let crafted = [1 << 60, u64::MAX, 0, len + 1, len - 1, rng.random()];
            let value = crafted[rng.random_range(0..crafted.len())];
            b[at + 1..at + 9].copy_from_slice(&value.to_le_bytes());
            if value == len { n } else { *at }
        }
        _ => {
            let k = rng.random_range(0..chunks(bytes).len());
            let crafted = [1 << 60, u64::MAX, 0, rng.random_range(0..1 << 20)];
            let value = crafted[rng.random_range(0..crafted.len())];
            b = inner_length(bytes, k, MESSAGE, value);
            chunks(bytes)[k].0
        }
    };
    (b, first)
}

#[test]
fn a_thousand_damaged_recordings_each_get_a_verdict_and_keep_what_is_readable() {
    let dir = tempfile::tempdir().unwrap();
    let (path, bytes, good) = sample(dir.path());
    let total = good.messages();
    let data_end = records(&bytes, 8).iter().find(|r| r.0 == 0x0F).unwrap().1;
    let genuine: BTreeMap<(String, u64), _> = good
        .streams
        .iter()
        .flat_map(|s| s.messages.iter())
        .map(|m| ((m.header.stream.clone(), m.header.seq), m.clone()))
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(15);
    let mut verdicts: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    let mut panics = Vec::new();
    for i in 0..1000 {
        let kind = i % 5;
        let (b, first) = damage(&bytes, &mut rng, kind);
        let changed = b.len() != bytes.len() || b != bytes;
        let read = std::panic::catch_unwind(|| Recording::parse(&path, &b));
        let verdict = match read {
            Err(_) => {
                panics.push(format!("case {i} (kind {kind})"));
                continue;
            }
            // Damaged where the run is described: nothing to replay, nothing recovered.
            // The same when the file stops before the run's description (a cut only).
            Ok(Err(e)) => {
                let e = e.to_string();
                let verdict = if e.contains("the recording is truncated") {
                    "truncated"
                } else {
                    assert!(e.contains("the recording is damaged"), "case {i}: {e}");
                    "damaged"
                };
                format!("{verdict} {kind}")
            }
            Ok(Ok(rec)) => {
                for m in rec.streams.iter().flat_map(|s| s.messages.iter()) {
                    let key = (m.header.stream.clone(), m.header.seq);
                    assert_eq!(
                        genuine.get(&key),
                        Some(m),
                        "case {i}: a message not written"
                    );
                }
                let recovered = rec.messages();
                match rec.verdict() {
                    Verdict::Ok => {
                        assert_eq!(rec.digest(), good.digest(), "case {i}: ok but not equal");
                        // The data section is covered by CRCs; only the summary's index
                        // after it may change unnoticed.
                        assert!(
                            !changed || first > data_end,
                            "case {i}: ok, changed at {first}"
                        );
                    }
                    Verdict::Truncated => assert!(recovered <= total, "case {i}"),
                    Verdict::Damaged => {}
                }
                if rec.expected_messages == Some(total) {
                    assert_eq!(rec.messages_lost(), Some(total - recovered), "case {i}");
                }
                let e = verdicts
                    .entry(format!("{} {kind}", rec.verdict()))
                    .or_default();
                e.1 += recovered;
                format!("{} {kind}", rec.verdict())
            }
        };
        verdicts.entry(verdict).or_default().0 += 1;
    }
    assert!(panics.is_empty(), "the reader panicked: {panics:?}");
    let high_water = status_kib("self", "VmHWM:").unwrap();
    eprintln!(
        "{total} messages in {} bytes; verdicts (cases, messages recovered): {verdicts:?}; peak resident {} MiB",
        bytes.len(),
        high_water / 1024
    );
    assert!(high_water < 256 * 1024, "{high_water} KiB");
    for v in ["ok", "truncated", "damaged"] {
        assert!(
            verdicts.keys().any(|k| k.starts_with(v)),
            "no case was {v}: {verdicts:?}"
        );
    }
    assert!(
        verdicts
            .keys()
            .all(|k| !k.starts_with("truncated") || k.ends_with('0')),
        "only a cut file is truncated: {verdicts:?}"
    );
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// `inspect --json` of a damaged file: exit 4, and the messages it should have kept.
fn assert_damaged(path: &Path, kept: u64, lost: u64) -> serde_json::Value {
    let o = dallebot(&["inspect", path_str(path), "--json"]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(j["verdict"], "damaged", "{j}");
    assert_eq!(j["messages"], kept, "{j}");
    assert_eq!(j["messages_lost"], lost, "{j}");
    assert_eq!(j["replayable"], false);
    let o = dallebot(&["replay", path_str(path), "--check"]);
    assert_clear_failure(&o, &["damaged", "inspect shows what was recovered"]);
    assert_eq!(o.status.code(), Some(4), "damaged, not divergent");
    j
}

#[test]
fn damage_inside_a_chunk_loses_that_chunk_or_message_only_and_is_never_a_divergence() {
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes, good) = sample(dir.path());
    let total = good.messages();
    let all = chunks(&bytes);
    let k = all.len() / 2;
    let (at, body) = all[k].clone();
    let in_chunk = messages_in_chunk(&bytes, &body);
    assert!(in_chunk > 1);

    // A record inside the chunk that claims 2^60 bytes (the reader once aborted allocating).
    let crafted = write(
        dir.path(),
        "len.mcap",
        &inner_length(&bytes, k, MESSAGE, 1 << 60),
    );
    let j = assert_damaged(&crafted, total - in_chunk, in_chunk);
    let what = j["damage"][0]["what"].as_str().unwrap();
    assert!(
        what.contains(&format!("chunk {k}")) && what.contains("claims"),
        "{what}"
    );

    // The chunk's uncompressed size set to 0 (it once read as 0 messages, "not truncated").
    let mut zero = bytes.clone();
    zero[body.start + 16..body.start + 24].fill(0);
    let zero = write(dir.path(), "size.mcap", &zero);
    let j = assert_damaged(&zero, total - in_chunk, in_chunk);
    assert_eq!(j["damage"][0]["chunk"], k);
    assert_eq!(j["damage"][0]["at"], at);
    assert_eq!(
        j["damage"][0]["messages_lost"], in_chunk,
        "from the message indexes"
    );

    // 4 KiB zeroed from the middle of the chunk on: the chunk and what the zeros cover.
    let mut zeroed = bytes.clone();
    let end = (body.start + 100 + 4096).min(zeroed.len());
    zeroed[body.start + 100..end].fill(0);
    let covered: u64 = all
        .iter()
        .filter(|(a, b)| b.end > body.start + 100 && *a < end)
        .map(|(_, b)| messages_in_chunk(&bytes, b))
        .sum();
    assert_damaged(
        &write(dir.path(), "zeroed.mcap", &zeroed),
        total - covered,
        covered,
    );

    // One message's payload altered, its chunk's CRC made to match: that message only.
    let one = rewrite_chunk(&bytes, k, |inner| {
        let (_, _, body) = records(inner, 0)
            .into_iter()
            .find(|r| r.0 == MESSAGE)
            .unwrap();
        inner[body.end - 1] ^= 0x55;
    });
    let j = assert_damaged(&write(dir.path(), "one.mcap", &one), total - 1, 1);
    assert!(
        j["damage"][0]["what"]
            .as_str()
            .unwrap()
            .contains("unreadable"),
        "{j}"
    );
}

#[test]
fn a_damaged_data_end_is_damage_and_a_file_cut_before_the_run_is_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes, _) = sample(dir.path());
    let end = records(&bytes, 8).iter().find(|r| r.0 == 0x0F).unwrap().1;
    // Its opcode flipped to a message index's, then its length one too long: the file still
    // ends with its footer, so it was not cut short.
    let mut opcode = bytes.clone();
    opcode[end] = 0x07;
    let mut length = bytes.clone();
    length[end + 1] += 1;
    for (name, b) in [("opcode.mcap", opcode), ("length.mcap", length)] {
        let o = dallebot(&["inspect", path_str(&write(dir.path(), name, &b)), "--json"]);
        assert_eq!(o.status.code(), Some(4), "{name}: {}", stdout(&o));
    }
    for cut in [5, 100] {
        let p = write(dir.path(), "cut.mcap", &bytes[..cut]);
        let o = dallebot(&["inspect", path_str(&p)]);
        assert_clear_failure(&o, &["the recording is truncated"]);
        assert_eq!(o.status.code(), Some(3), "cut at {cut}: {}", stderr(&o));
    }
}

#[test]
fn text_inspection_says_damaged_with_what_was_lost() {
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes, good) = sample(dir.path());
    let (_, body) = chunks(&bytes)[1].clone();
    let mut b = bytes.clone();
    b[body.end - 10] ^= 0xFF;
    let lost = messages_in_chunk(&bytes, &body);
    let o = dallebot(&["inspect", path_str(&write(dir.path(), "d.mcap", &b))]);
    assert_eq!(o.status.code(), Some(4));
    let expected = format!(
        "DAMAGED    {} messages recovered, {lost} lost",
        good.messages() - lost
    );
    assert!(stdout(&o).contains(&expected), "{}", stdout(&o));
    assert!(stdout(&o).contains("chunk 1 at byte"), "{}", stdout(&o));
}
