//! The port against the Python reference: every token, tag, span and
//! known-flag that `denckring-en-pos` 0.6.0 gave on the fixture's texts: 200
//! sentences from UD English-EWT (`en_ewt-ud-test.conllu`, listed in
//! fixtures/ewt_sentences.tsv, CC BY-SA 4.0) and the extra texts written for
//! this project (see fixtures/SOURCES.md and fixtures/make_reference.py).

use std::fmt::Write as _;
use std::path::Path;

use dallebot_tagger::{Tagger, word_spans};
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    sentences: Vec<Entry>,
    extra: Vec<Entry>,
}

#[derive(Deserialize)]
struct Entry {
    #[serde(default)]
    source: String,
    text: String,
    tokens: Vec<String>,
    spans: Vec<(usize, usize)>,
    tags: Vec<String>,
    known: Vec<bool>,
}

fn fixture() -> Fixture {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/reference_tags.json");
    let text = std::fs::read_to_string(&path).expect("the fixture is checked in");
    serde_json::from_str(&text).expect("the fixture is valid JSON")
}

/// Loaded from the workspace's file rather than [`Tagger::embedded`], so the
/// test also covers `load`; `embedded` is the same bytes.
fn tagger() -> Tagger {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/pos/tagger.json.gz");
    Tagger::load(path).expect("the vendored model loads")
}

/// Why `entry` does not match, or `None` if it does.
fn mismatch(tagger: &Tagger, entry: &Entry) -> Option<String> {
    let spans: Vec<(usize, usize)> = word_spans(&entry.text)
        .map(|(range, _)| (range.start, range.end))
        .collect();
    let tokens: Vec<&str> = word_spans(&entry.text).map(|(_, word)| word).collect();
    if tokens != entry.tokens || spans != entry.spans {
        return Some(format!(
            "tokenisation differs\n  python: {:?} {:?}\n  rust:   {tokens:?} {spans:?}",
            entry.tokens, entry.spans
        ));
    }
    let tagged = tagger.tag_text(&entry.text);
    let mut diff = String::new();
    for (i, token) in tagged.iter().enumerate() {
        let tag = token.tag.to_string();
        if tag != entry.tags[i] || token.known != entry.known[i] {
            let _ = writeln!(
                diff,
                "  token {i} {:?}: python {} (known {}), rust {tag} (known {})",
                token.text, entry.tags[i], entry.known[i], token.known
            );
        }
    }
    (!diff.is_empty()).then(|| format!("tags differ\n{diff}"))
}

/// Checks every entry, then reports how many matched and the first that did not.
fn check_all(entries: &[Entry], what: &str) {
    let tagger = tagger();
    let failures: Vec<(usize, &Entry, String)> = entries
        .iter()
        .enumerate()
        .filter_map(|(i, entry)| mismatch(&tagger, entry).map(|why| (i, entry, why)))
        .collect();
    if let Some((index, entry, why)) = failures.first() {
        panic!(
            "{} of {} {what} match the reference; the first that does not is #{index} ({}):\n  {:?}\n{why}",
            entries.len() - failures.len(),
            entries.len(),
            entry.source,
            entry.text,
        );
    }
}

#[test]
fn every_reference_sentence_is_tagged_identically() {
    let fixture = fixture();
    assert_eq!(
        fixture.sentences.len(),
        200,
        "the fixture has 200 UD English-EWT sentences"
    );
    check_all(&fixture.sentences, "sentences");
}

#[test]
fn captions_and_tokeniser_edge_cases_are_tagged_identically() {
    check_all(&fixture().extra, "extra texts");
}

#[test]
fn the_embedded_model_is_the_vendored_file() {
    let embedded = Tagger::embedded().expect("the embedded model loads");
    let caption = "a silver fork lying on a wooden table";
    assert_eq!(embedded.tag_text(caption), tagger().tag_text(caption));
    assert_eq!(embedded.classes().len(), 20);
}
