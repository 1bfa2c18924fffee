//! The models folder: a manifest (`models.json`) naming each model and data file with its
//! sha256, licence, source and, for a model, its input and output contract; and the
//! verification that every file is there and unaltered before anything loads it.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::Read;
use std::path::{Path, PathBuf};

/// The manifest's file name inside a models folder.
pub const MANIFEST: &str = "models.json";

/// What the manifest format is at.
pub const FORMAT: u32 = 1;

/// The element type of a tensor in a contract (only what the backends use).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dtype {
    F32,
    I64,
    U8,
}

/// One input or output of a model: its name, element type and shape (`null` for a
/// dimension the model leaves open).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Port {
    pub name: String,
    pub dtype: Dtype,
    pub shape: Vec<Option<i64>>,
}

/// A file of the folder: what it is, where it came from, under which licence.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Entry {
    pub name: String,
    /// Relative to the models folder.
    pub file: String,
    pub sha256: String,
    pub licence: String,
    pub source: String,
    /// A model's contract (empty for data files).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub inputs: Vec<Port>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub outputs: Vec<Port>,
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: u32,
    pub models: Vec<Entry>,
    #[serde(default)]
    pub data: Vec<Entry>,
}

/// A models folder with its manifest read.
#[derive(Clone, Debug)]
pub struct Models {
    pub dir: PathBuf,
    pub manifest: Manifest,
}

#[derive(Debug, thiserror::Error)]
pub enum ModelsError {
    #[error("cannot read the models manifest `{path}`: {error}")]
    Read {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("the models manifest `{path}` is not valid: {reason}")]
    Manifest { path: PathBuf, reason: String },
    #[error("no model or data file `{name}` in `{manifest}` (it has: {known})")]
    Unknown {
        name: String,
        manifest: PathBuf,
        known: String,
    },
    #[error(
        "`{name}`: the file `{path}` is missing (expected sha256 {expected}); restore it from the repository, or fix `file` in the manifest"
    )]
    Missing {
        name: String,
        path: PathBuf,
        expected: String,
    },
    #[error(
        "`{name}`: `{path}` is not the file the manifest names: sha256 {found}, expected {expected} ({size} bytes; a truncated or altered copy?); restore it from the repository"
    )]
    Altered {
        name: String,
        path: PathBuf,
        expected: String,
        found: String,
        size: u64,
    },
    #[error("`{name}`: cannot read `{path}`: {error}")]
    Unreadable {
        name: String,
        path: PathBuf,
        error: std::io::Error,
    },
}

impl Models {
    /// Reads the manifest of `dir`.
    pub fn open(dir: &Path) -> Result<Models, ModelsError> {
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path).map_err(|error| ModelsError::Read {
            path: path.clone(),
            error,
        })?;
        let bad = |reason: String| ModelsError::Manifest {
            path: path.clone(),
            reason,
        };
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if manifest.format != FORMAT {
            return Err(bad(format!(
                "format {} (this dallebot reads format {FORMAT})",
                manifest.format
            )));
        }
        let mut names = std::collections::BTreeSet::new();
        for e in manifest.models.iter().chain(&manifest.data) {
            if !names.insert(e.name.as_str()) {
                return Err(bad(format!("`{}` is named twice", e.name)));
            }
            let relative = Path::new(&e.file);
            if relative.is_absolute()
                || relative
                    .components()
                    .any(|c| !matches!(c, std::path::Component::Normal(_)))
            {
                return Err(bad(format!(
                    "`{}`: file `{}` must be a path inside the models folder",
                    e.name, e.file
                )));
            }
            if e.sha256.len() != 64 || !e.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(bad(format!(
                    "`{}`: sha256 `{}` is not 64 hexadecimal digits",
                    e.name, e.sha256
                )));
            }
        }
        Ok(Models {
            dir: dir.to_owned(),
            manifest,
        })
    }

    /// The entry named `name` (a model or a data file).
    pub fn entry(&self, name: &str) -> Result<&Entry, ModelsError> {
        let all = || self.manifest.models.iter().chain(&self.manifest.data);
        all()
            .find(|e| e.name == name)
            .ok_or_else(|| ModelsError::Unknown {
                name: name.to_owned(),
                manifest: self.dir.join(MANIFEST),
                known: all()
                    .map(|e| e.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// The path of `entry`'s file after checking that it is there and has its sha256.
    pub fn verified(&self, entry: &Entry) -> Result<PathBuf, ModelsError> {
        let path = self.dir.join(&entry.file);
        let file = match std::fs::File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(ModelsError::Missing {
                    name: entry.name.clone(),
                    path,
                    expected: entry.sha256.clone(),
                });
            }
            Err(error) => {
                return Err(ModelsError::Unreadable {
                    name: entry.name.clone(),
                    path,
                    error,
                });
            }
        };
        let (found, size) = sha256(file).map_err(|error| ModelsError::Unreadable {
            name: entry.name.clone(),
            path: path.clone(),
            error,
        })?;
        if !found.eq_ignore_ascii_case(&entry.sha256) {
            return Err(ModelsError::Altered {
                name: entry.name.clone(),
                path,
                expected: entry.sha256.clone(),
                found,
                size,
            });
        }
        Ok(path)
    }
}

/// The sha256 (lowercase hex) and length of everything `r` reads.
fn sha256(mut r: impl Read) -> std::io::Result<(String, u64)> {
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut size = 0u64;
    loop {
        let n = r.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        size += n as u64;
    }
    let digest = hasher.finalize();
    Ok((digest.iter().map(|b| format!("{b:02x}")).collect(), size))
}

/// Where the models are: `DALLEBOT_MODELS`, else `models/` in the working folder when it has
/// a manifest, else the `models/` folder of the source tree this binary was built from.
pub fn default_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("DALLEBOT_MODELS") {
        return PathBuf::from(dir);
    }
    let here = PathBuf::from("models");
    if here.join(MANIFEST).is_file() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn folder(files: &[(&str, &[u8])], manifest: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for (name, bytes) in files {
            let p = dir.path().join(name);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, bytes).unwrap();
        }
        std::fs::write(dir.path().join(MANIFEST), manifest).unwrap();
        dir
    }

    fn manifest_for(file: &str, sha: &str) -> String {
        format!(
            r#"{{"format": 1, "models": [], "data": [{{"name": "words", "file": "{file}",
            "sha256": "{sha}", "licence": "CC0-1.0", "source": "a test"}}]}}"#
        )
    }

    // sha256 of the three bytes "abc" (FIPS 180-2's example).
    const ABC: &str = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";

    #[test]
    fn a_file_with_its_hash_verifies_and_any_other_is_named_with_both_hashes() {
        let dir = folder(
            &[("d/words.txt", b"abc")],
            &manifest_for("d/words.txt", ABC),
        );
        let m = Models::open(dir.path()).unwrap();
        let e = m.entry("words").unwrap();
        assert_eq!(m.verified(e).unwrap(), dir.path().join("d/words.txt"));

        std::fs::write(dir.path().join("d/words.txt"), b"ab").unwrap();
        let err = m.verified(e).unwrap_err();
        assert!(matches!(err, ModelsError::Altered { size: 2, .. }), "{err}");
        let text = err.to_string();
        assert!(text.contains("words.txt") && text.contains(ABC), "{text}");

        std::fs::remove_file(dir.path().join("d/words.txt")).unwrap();
        let err = m.verified(e).unwrap_err();
        assert!(matches!(err, ModelsError::Missing { .. }), "{err}");
        assert!(
            m.entry("nanodet")
                .unwrap_err()
                .to_string()
                .contains("it has: words")
        );
    }

    #[test]
    fn a_bad_manifest_says_what_is_wrong() {
        let cases = [
            ("{\"format\": 1,", "EOF"),
            (r#"{"format": 2, "models": []}"#, "format 2"),
            (
                &manifest_for("../etc/passwd", ABC),
                "inside the models folder",
            ),
            (
                &manifest_for("/etc/passwd", ABC),
                "inside the models folder",
            ),
            (&manifest_for("w.txt", "abc"), "64 hexadecimal digits"),
            (
                r#"{"format": 1, "models": [], "extra": 1}"#,
                "unknown field `extra`",
            ),
        ];
        for (text, says) in cases {
            let dir = folder(&[], text);
            let err = Models::open(dir.path()).unwrap_err().to_string();
            assert!(
                err.contains(says) && err.contains(MANIFEST),
                "{text}: {err}"
            );
        }
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            Models::open(dir.path()).unwrap_err(),
            ModelsError::Read { .. }
        ));
    }

    #[test]
    fn the_shipped_manifest_matches_the_shipped_files() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
        let m = Models::open(&dir).unwrap();
        assert!(m.manifest.models.len() >= 2);
        for e in m.manifest.models.iter().chain(&m.manifest.data) {
            m.verified(e).unwrap_or_else(|err| panic!("{err}"));
            assert!(!e.licence.is_empty() && !e.source.is_empty());
        }
    }
}
