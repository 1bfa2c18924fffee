//! The id of a run: made by its coordinator from the OS's random source, in a fixed
//! alphabet and length, and checked by every receiver before any use. It names the run's
//! keys on the network, its shared memory and its temporary files, so an id that could
//! hold a `/` or `..` would let a peer name paths on a daemon's host: none can be built.

use serde::{Deserialize, Serialize};
use std::fmt;

/// `r` and this many lowercase hexadecimal digits (64 random bits).
const DIGITS: usize = 16;

/// A run id that has been checked: `r` and 16 lowercase hexadecimal digits.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct RunId(String);

/// Why a string is not a run id.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("`{shown}` is not a run id (`r` and {DIGITS} lowercase hexadecimal digits)")]
pub struct BadRunId {
    /// The refused text, shortened and escaped so that it cannot mislead a terminal.
    shown: String,
}

impl RunId {
    /// A new id from the OS's random source: two runs started at once never share one.
    pub fn generate() -> RunId {
        let mut bytes = [0u8; DIGITS / 2];
        getrandom::fill(&mut bytes).expect("the OS's random source is readable");
        let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        RunId(format!("r{hex}"))
    }

    pub fn parse(text: &str) -> Result<RunId, BadRunId> {
        let ok = text.len() == DIGITS + 1
            && text.starts_with('r')
            && text[1..]
                .bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
        if ok {
            Ok(RunId(text.to_owned()))
        } else {
            let shown: String = text.chars().take(40).collect();
            Err(BadRunId {
                shown: shown.escape_debug().to_string(),
            })
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl TryFrom<String> for RunId {
    type Error = BadRunId;
    fn try_from(text: String) -> Result<RunId, BadRunId> {
        RunId::parse(&text)
    }
}

impl From<RunId> for String {
    fn from(id: RunId) -> String {
        id.0
    }
}

impl fmt::Display for RunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_ids_parse_and_differ() {
        let a = RunId::generate();
        let b = RunId::generate();
        assert_ne!(a, b);
        assert_eq!(RunId::parse(a.as_str()), Ok(a.clone()));
        assert_eq!(a.as_str().len(), 17);
    }

    #[test]
    fn paths_separators_and_other_shapes_are_refused() {
        for bad in [
            "",
            "r",
            "../../some/dir/victim_",
            "r0123456789abcde/",
            "r0123456789ABCDEF",
            "r0123456789abcdef0",
            "x0123456789abcdef",
            "r0123456789abcd\u{e9}",
            "r012345678\n9abcde",
        ] {
            assert!(RunId::parse(bad).is_err(), "{bad:?}");
        }
        let e = RunId::parse("../../x\n").unwrap_err().to_string();
        assert!(e.contains(r"../../x\n") && !e.contains('\n'), "{e}");
    }

    #[test]
    fn a_message_with_a_bad_id_does_not_decode() {
        let e = serde_json::from_str::<RunId>(r#""../etc""#).unwrap_err();
        assert!(e.to_string().contains("is not a run id"), "{e}");
        let id = RunId::generate();
        let json = serde_json::to_string(&id).unwrap();
        assert_eq!(serde_json::from_str::<RunId>(&json).unwrap(), id);
    }
}
