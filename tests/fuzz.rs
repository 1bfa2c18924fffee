//! Seeded fuzz corpora that run with the suite. Descriptors: whatever `validate` accepts
//! runs without a panic (and an abort would end this test binary). Images: no damaged or
//! crafted file makes the loader panic or allocate without bound.
//!
//! The other inputs have theirs: recordings in `tests/recordings.rs`, plans in the bridge's
//! `tests/hostile.rs`.

mod common;
use common::*;
use dallebot::dataflow::Dataflow;
use dallebot::executor::{self, RunOptions};
use rand::{Rng, SeedableRng};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Values a hostile or careless hand puts where a number goes.
const NUMBERS: &[&str] = &[
    "0",
    "-1",
    "1",
    "18446744073709551615",
    "9223372036854775808",
    "1000000000000",
    "1e308",
    "-1e308",
    "1e-300",
    "NaN",
    ".inf",
    "0ms",
    "1ns",
    "10000000000s",
    "1h",
    "99999999999999999999999ms",
];

/// One to three mutations of a descriptor's text.
fn mutate(text: &str, rng: &mut impl Rng) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    for _ in 0..rng.random_range(1..=3) {
        let n = lines.len();
        let i = rng.random_range(0..n);
        match rng.random_range(0..7) {
            0 | 1 => {
                // A number (or duration) replaced.
                let line = &lines[i];
                let starts: Vec<usize> = line
                    .char_indices()
                    .filter(|&(k, c)| {
                        c.is_ascii_digit()
                            && !line[..k].ends_with(|p: char| p.is_alphanumeric() || p == '.')
                    })
                    .map(|(k, _)| k)
                    .collect();
                if let Some(&k) = starts.get(rng.random_range(0..starts.len().max(1))) {
                    let end = line[k..]
                        .find(|c: char| !(c.is_alphanumeric() || c == '.'))
                        .map_or(line.len(), |e| k + e);
                    let with = NUMBERS[rng.random_range(0..NUMBERS.len())];
                    lines[i] = format!("{}{with}{}", &line[..k], &line[end..]);
                }
            }
            2 => {
                lines.remove(i);
            }
            3 => {
                let copy = lines[i].clone();
                lines.insert(rng.random_range(0..n), copy);
            }
            4 => lines.swap(i, rng.random_range(0..n)),
            5 => {
                // A word replaced by another word of the file (ids, operators, ports).
                let words: Vec<String> = text
                    .split(|c: char| !(c.is_alphanumeric() || c == '_'))
                    .filter(|w| w.len() > 1)
                    .map(str::to_owned)
                    .collect();
                let from = &words[rng.random_range(0..words.len())];
                let to = &words[rng.random_range(0..words.len())];
                lines[i] = lines[i].replacen(from.as_str(), to, 1);
            }
            _ => {
                let mut cut = rng.random_range(0..=lines[i].len());
                while !lines[i].is_char_boundary(cut) {
                    cut -= 1;
                }
                lines[i].truncate(cut);
            }
        }
        if lines.is_empty() {
            break;
        }
    }
    let mut out = lines.join("\n");
    if rng.random_range(0..10) == 0 {
        out.insert(0, '\u{feff}');
    }
    out
}

/// Runs `df` as fast as it goes, stopped after a moment; `Err` if it panicked or hung.
fn run_briefly(df: Dataflow) -> Result<(), String> {
    let stop = Arc::new(AtomicBool::new(false));
    let (done, finished) = std::sync::mpsc::channel();
    let flag = stop.clone();
    std::thread::spawn(move || {
        let options = RunOptions {
            stop: Some(flag),
            ..RunOptions::default()
        };
        let outcome = std::panic::catch_unwind(|| executor::run(&df, options, None).map(|_| ()));
        let _ = done.send(outcome.is_ok());
    });
    let ended = |wait| finished.recv_timeout(wait);
    let ok = match ended(Duration::from_millis(200)) {
        Ok(ok) => ok,
        Err(_) => {
            stop.store(true, Ordering::Relaxed);
            ended(Duration::from_secs(30)).map_err(|_| "did not end 30 s after the stop")?
        }
    };
    ok.then_some(()).ok_or_else(|| "the run panicked".into())
}

#[test]
fn no_descriptor_that_validates_makes_the_run_panic_or_abort() {
    // The example, with the queue settings spelled out so that mutations reach them too.
    let text = std::fs::read_to_string(example()).unwrap().replacen(
        "n: { from: tick/n }",
        "n: { from: tick/n, queue: { depth: 64, mode: lossless } }",
        1,
    );
    let registry = dallebot::registry();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (mut refused, mut ran, mut failures) = (0, 0, Vec::new());
    for i in 0..300 {
        let mutated = mutate(&text, &mut rng);
        let parsed =
            std::panic::catch_unwind(|| Dataflow::from_text("fuzz.yaml", &mutated, &registry, &[]));
        match parsed {
            Err(_) => failures.push(format!("case {i}: validation panicked on:\n{mutated}")),
            Ok(Err(_)) => refused += 1,
            Ok(Ok(df)) => {
                ran += 1;
                if let Err(why) = run_briefly(df) {
                    failures.push(format!("case {i}: {why}:\n{mutated}"));
                }
            }
        }
    }
    eprintln!("300 mutated descriptors: {refused} refused by validation, {ran} ran");
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
    assert!(refused > 50 && ran > 50, "{refused} refused, {ran} ran");
}

#[test]
fn no_damaged_or_crafted_image_makes_the_loader_panic_or_balloon() {
    use dallebot_operators::image_file::decode_colour;
    let png = std::fs::read(root().join("tests/data/coffee.png")).unwrap();
    let jpeg = std::fs::read(root().join("tests/photos/opencv_fruits.jpg")).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let (mut decoded, mut refused) = (0, 0);
    for i in 0..400 {
        let (name, original) = if i % 2 == 0 {
            ("a.png", &png)
        } else {
            ("a.jpg", &jpeg)
        };
        let mut b = original.clone();
        match rng.random_range(0..4) {
            0 => b.truncate(rng.random_range(0..b.len())),
            1 => {
                for _ in 0..rng.random_range(1..=16) {
                    let k = rng.random_range(0..b.len());
                    b[k] = rng.random();
                }
            }
            // The dimensions in PNG's IHDR (bytes 16..24), ...
            // with the chunk's CRC made to match, so that the decoder believes them.
            2 if i % 2 == 0 => {
                let side: u32 = [0, 1, 6000, 65535, 1 << 20, u32::MAX][rng.random_range(0..6)];
                b[16 + 4 * rng.random_range(0..2)..][..4].copy_from_slice(&side.to_be_bytes());
                let crc = crc32fast::hash(&b[12..29]);
                b[29..33].copy_from_slice(&crc.to_be_bytes());
            }
            _ => {
                let k = rng.random_range(0..b.len().min(1024));
                let end = (k + 2).min(b.len());
                b[k..end].fill(0xFF);
            }
        }
        let result = std::panic::catch_unwind(|| decode_colour(&b, name));
        match result {
            Err(_) => panic!("case {i}: the loader panicked"),
            Ok(Ok(_)) => decoded += 1,
            Ok(Err(e)) => {
                assert!(e.to_string().contains(name), "case {i}: {e}");
                refused += 1;
            }
        }
    }
    let peak = status_kib("self", "VmHWM:").unwrap();
    eprintln!("400 damaged images: {decoded} decoded, {refused} refused; peak {peak} KiB");
    assert!(peak < 256 * 1024, "{peak} KiB");
    assert!(decoded > 0 && refused > 0);
}
