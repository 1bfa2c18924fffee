//! What `dallebot inspect` reports about a recording, for people and for scripts.

use crate::record::{Damage, Recording, Verdict};
use dallebot_shm::Time;
use serde::Serialize;

#[derive(Debug, Serialize)]
pub struct StreamInfo {
    pub name: String,
    #[serde(rename = "type")]
    pub type_name: String,
    pub messages: u64,
    /// Logical time of the first and last message, as `10ms` or `10ms#2` (iteration 2).
    pub first_t: Option<String>,
    pub last_t: Option<String>,
    pub digest: String,
}

#[derive(Debug, Serialize)]
pub struct Inspection {
    pub path: String,
    pub dataflow: String,
    pub seed: u64,
    pub overrides: Vec<String>,
    pub versions: std::collections::BTreeMap<String, String>,
    pub digest: String,
    pub messages: u64,
    /// `ok`, `truncated` or `damaged`.
    pub verdict: Verdict,
    pub truncated: bool,
    pub truncation: Option<String>,
    /// What could not be read, in file order.
    pub damage: Vec<Damage>,
    /// How many messages the file's summary says it holds, when it has one.
    pub messages_expected: Option<u64>,
    /// Messages the file should hold and does not give back, when known.
    pub messages_lost: Option<u64>,
    pub replayable: bool,
    /// The run was stopped (Ctrl-C) before its sources ended by themselves.
    pub stopped: bool,
    pub drops: std::collections::BTreeMap<String, u64>,
    pub streams: Vec<StreamInfo>,
}

pub fn inspect(rec: &Recording) -> Inspection {
    let show = |t: Option<Time>| t.map(|t| t.to_string());
    Inspection {
        path: rec.path.display().to_string(),
        dataflow: rec.name.clone(),
        seed: rec.seed,
        overrides: rec.overrides.clone(),
        versions: rec.versions.clone(),
        digest: rec.digest(),
        messages: rec.messages(),
        verdict: rec.verdict(),
        truncated: rec.truncation.is_some(),
        truncation: rec.truncation.clone(),
        damage: rec.damage.clone(),
        messages_expected: rec.expected_messages,
        messages_lost: rec.messages_lost(),
        replayable: rec.drops.is_empty() && rec.verdict() == Verdict::Ok,
        stopped: rec.stopped,
        drops: rec.drops.clone(),
        streams: rec
            .streams
            .iter()
            .map(|s| StreamInfo {
                name: s.name.clone(),
                type_name: s.type_name.clone(),
                messages: s.digest.messages,
                first_t: show(s.digest.first),
                last_t: show(s.digest.last),
                digest: s.digest.hex(),
            })
            .collect(),
    }
}

impl std::fmt::Display for Inspection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "recording  {}", self.path)?;
        writeln!(f, "dataflow   {} (seed {})", self.dataflow, self.seed)?;
        if !self.overrides.is_empty() {
            writeln!(f, "overrides  {}", self.overrides.join(" "))?;
        }
        if self.verdict == Verdict::Damaged {
            let lost = self
                .messages_lost
                .map_or("an unknown number of".to_owned(), |n| n.to_string());
            writeln!(
                f,
                "DAMAGED    {} messages recovered, {lost} lost; what could not be read:",
                self.messages
            )?;
            for d in &self.damage {
                writeln!(f, "           {}", d.what)?;
            }
        }
        if self.truncated {
            writeln!(
                f,
                "TRUNCATED  {} messages recovered up to the last complete chunk ({})",
                self.messages,
                self.truncation.as_deref().unwrap_or("cut short")
            )?;
        }
        if self.stopped {
            writeln!(
                f,
                "STOPPED    the run was stopped (Ctrl-C); a replay ticks its timers as far as it did"
            )?;
        }
        if !self.drops.is_empty() {
            let d: Vec<String> = self
                .drops
                .iter()
                .map(|(k, v)| format!("{k}: {v}"))
                .collect();
            writeln!(
                f,
                "NOT REPLAYABLE  lossy inputs dropped messages ({})",
                d.join(", ")
            )?;
        }
        writeln!(f, "digest     {}", self.digest)?;
        writeln!(f, "messages   {}", self.messages)?;
        let w = self
            .streams
            .iter()
            .map(|s| s.name.len())
            .max()
            .unwrap_or(6)
            .max(6);
        writeln!(f)?;
        writeln!(
            f,
            "{:w$}  {:>8}  {:>10}  {:>10}  {:16}  type",
            "stream", "messages", "first t", "last t", "digest"
        )?;
        for s in &self.streams {
            writeln!(
                f,
                "{:w$}  {:>8}  {:>10}  {:>10}  {:16}  {}",
                s.name,
                s.messages,
                s.first_t.as_deref().unwrap_or("-"),
                s.last_t.as_deref().unwrap_or("-"),
                &s.digest[..16],
                s.type_name
            )?;
        }
        Ok(())
    }
}
