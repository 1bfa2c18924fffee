//! ONNX Runtime, loaded at run time: where its library is, one environment per process, and
//! one session per model file (digest and threads) shared by the process's nodes while one
//! of them holds it, whose inputs and outputs are checked against each node's manifest
//! contract before it runs anything.

use crate::models::{Dtype, Entry, Models, ModelsError, Port};
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard, OnceLock, Weak};

/// The ONNX Runtime version tools/setup installs (the `ort` crate needs at least 1.31).
pub const RUNTIME_VERSION: &str = "1.32.0";

#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    #[error(
        "ONNX Runtime is not installed: no library at `{path}` ({how}); run tools/setup, which installs it, or set ORT_DYLIB_PATH to a libonnxruntime {RUNTIME_VERSION}"
    )]
    NoRuntime { path: PathBuf, how: &'static str },
    #[error(
        "cannot load ONNX Runtime from `{path}`: {reason}; run tools/setup or set ORT_DYLIB_PATH to a libonnxruntime {RUNTIME_VERSION}"
    )]
    BadRuntime { path: PathBuf, reason: String },
    #[error(transparent)]
    Models(#[from] ModelsError),
    #[error("`{name}`: ONNX Runtime cannot load `{path}`: {reason}")]
    Load {
        name: String,
        path: PathBuf,
        reason: String,
    },
    #[error("`{name}` (`{path}`) does not keep the manifest's contract: {what}")]
    Contract {
        name: String,
        path: PathBuf,
        what: String,
    },
    #[error("`{name}`: {reason}")]
    Run { name: String, reason: String },
}

/// Where the runtime library is: `ORT_DYLIB_PATH`, else where tools/setup puts it.
pub fn runtime_library() -> (PathBuf, &'static str) {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return (PathBuf::from(p), "from ORT_DYLIB_PATH");
    }
    let cache = std::env::var_os("DALLEBOT_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("XDG_CACHE_HOME").map(|c| PathBuf::from(c).join("dallebot")))
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/dallebot")))
        .unwrap_or_else(|| PathBuf::from(".cache/dallebot"));
    let path = cache
        .join(format!("onnxruntime-{RUNTIME_VERSION}"))
        .join(format!("libonnxruntime.so.{RUNTIME_VERSION}"));
    (path, "where tools/setup installs it")
}

/// Why the runtime could not be loaded, kept for every later caller of [`environment`].
#[derive(Clone, Debug)]
enum NoEnvironment {
    Missing { path: PathBuf, how: &'static str },
    Bad { path: PathBuf, reason: String },
}

/// The process's ONNX Runtime environment, made on first use.
fn environment() -> Result<&'static ort::environment::Environment, OnnxError> {
    static ENV: OnceLock<Result<ort::environment::Environment, NoEnvironment>> = OnceLock::new();
    let made = ENV.get_or_init(|| {
        let (path, how) = runtime_library();
        if !path.is_file() {
            return Err(NoEnvironment::Missing { path, how });
        }
        let bad = |reason: String| NoEnvironment::Bad {
            path: path.clone(),
            reason,
        };
        ort::init_from(&path)
            .map_err(|e| bad(e.to_string()))?
            .with_name("dallebot")
            .with_telemetry(false)
            .build()
            .map_err(|e| bad(e.to_string()))
    });
    made.as_ref().map_err(|e| match e.clone() {
        NoEnvironment::Missing { path, how } => OnnxError::NoRuntime { path, how },
        NoEnvironment::Bad { path, reason } => OnnxError::BadRuntime { path, reason },
    })
}

/// How a session uses the CPU (by default: a thread per core, no spinning).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Threads {
    /// Threads inside one operator (0: ONNX Runtime's default, one per core).
    pub intra: usize,
    /// Whether idle pool threads spin; off by default: on a shared machine spinning doubled
    /// the time of a run.
    pub spinning: bool,
}

/// A verified model file loaded into a session whose contract holds.
pub struct Model {
    pub entry: Entry,
    pub path: PathBuf,
    shared: Arc<Shared>,
}

/// A session with the ports it was built with, read once so that checking another node's
/// contract against it does not wait for its inference.
struct Shared {
    session: Mutex<Session>,
    inputs: Vec<(String, ValueType)>,
    outputs: Vec<(String, ValueType)>,
}

impl Shared {
    /// The session of `entry`'s file, verified by sha256 first.
    fn build(models: &Models, entry: &Entry, threads: Threads) -> Result<Shared, OnnxError> {
        let path = models.verified(entry)?;
        let load = |reason: String| OnnxError::Load {
            name: entry.name.clone(),
            path: path.clone(),
            reason,
        };
        let session = Session::builder(environment()?)
            .map_err(|e| load(e.to_string()))?
            .with_intra_threads(threads.intra)
            .map_err(|e| load(e.to_string()))?
            .with_intra_op_spinning(threads.spinning)
            .map_err(|e| load(e.to_string()))?
            .with_inter_op_spinning(threads.spinning)
            .map_err(|e| load(e.to_string()))?
            .commit_from_file(&path)
            .map_err(|e| load(e.to_string()))?;
        let ports = |found: &[ort::value::Outlet]| {
            found
                .iter()
                .map(|o| (o.name().to_owned(), o.dtype().clone()))
                .collect()
        };
        Ok(Shared {
            inputs: ports(session.inputs()),
            outputs: ports(session.outputs()),
            session: Mutex::new(session),
        })
    }
}

/// What a session was made from: the model file, the digest it was verified against, and
/// how it uses the CPU.
type SessionKey = (PathBuf, String, Threads);

/// Where the session of a key lives while some node holds it.
type Slot = Arc<Mutex<Weak<Shared>>>;

/// The slot of `key` in the process's sessions. A model loaded again while its session lives
/// (the same network behind `describe`, `select` and `pose`) shares it rather than hashing
/// the file and building a session again. Each key has a lock of its own: two nodes loading
/// one model build it once, while other models build beside them.
fn slot(key: SessionKey) -> Slot {
    static LIVE: OnceLock<Mutex<HashMap<SessionKey, Slot>>> = OnceLock::new();
    let mut live = lock(LIVE.get_or_init(Default::default));
    // Forgets the slots that no load is using and whose session is gone.
    live.retain(|_, slot| {
        Arc::strong_count(slot) > 1 || slot.try_lock().is_ok_and(|s| s.strong_count() > 0)
    });
    live.entry(key).or_default().clone()
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("name", &self.entry.name)
            .finish()
    }
}

impl Model {
    /// Loads model `name` of `models`: its file verified by sha256, then its session (or the
    /// live one of the same file, digest and threads), then its inputs and outputs compared
    /// with the manifest.
    pub fn load(models: &Models, name: &str, threads: Threads) -> Result<Model, OnnxError> {
        let entry = models.entry(name)?.clone();
        let path = models.dir.join(&entry.file);
        let shared = match std::fs::canonicalize(&path) {
            Ok(file) => {
                let slot = slot((file, entry.sha256.to_ascii_lowercase(), threads));
                let mut live = lock(&slot);
                match live.upgrade() {
                    // Its file was verified against this digest when the session was built.
                    Some(shared) => shared,
                    None => {
                        let shared = Arc::new(Shared::build(models, &entry, threads)?);
                        *live = Arc::downgrade(&shared);
                        shared
                    }
                }
            }
            // Not there: verifying it says so.
            Err(_) => Arc::new(Shared::build(models, &entry, threads)?),
        };
        let contract = |what: String| OnnxError::Contract {
            name: entry.name.clone(),
            path: path.clone(),
            what,
        };
        // `run` feeds one input tensor.
        if entry.inputs.len() != 1 {
            return Err(contract(format!(
                "the manifest gives {} inputs; dallebot's models take exactly one",
                entry.inputs.len()
            )));
        }
        check_ports("input", &entry.inputs, &shared.inputs).map_err(contract)?;
        check_ports("output", &entry.outputs, &shared.outputs).map_err(contract)?;
        Ok(Model {
            entry,
            path,
            shared,
        })
    }

    /// Whether `other` runs on this model's session (both loaded while it lived).
    pub fn shares_session_with(&self, other: &Model) -> bool {
        Arc::ptr_eq(&self.shared, &other.shared)
    }

    /// The error of a model that does not keep what its loader needs of it.
    pub fn breaks_contract(&self, what: String) -> OnnxError {
        OnnxError::Contract {
            name: self.entry.name.clone(),
            path: self.path.clone(),
            what,
        }
    }

    /// Runs the model on one f32 input of `shape`, and hands every output the contract names
    /// (in its order) to `take` as (shape, data). `take` runs while the session is locked
    /// (the outputs borrow it), so other nodes sharing it wait: keep it to reading the
    /// outputs, and run no model inside it.
    pub fn run<R>(
        &self,
        input: &[f32],
        shape: &[usize],
        take: impl FnOnce(&[(Vec<i64>, &[f32])]) -> R,
    ) -> Result<R, OnnxError> {
        let name = &self.entry.name;
        let fail = |reason: String| OnnxError::Run {
            name: name.clone(),
            reason,
        };
        let expected: usize = shape.iter().product();
        if input.len() != expected {
            return Err(fail(format!(
                "input of {} values for a shape {shape:?} of {expected}",
                input.len()
            )));
        }
        let tensor =
            TensorRef::from_array_view((shape.to_vec(), input)).map_err(|e| fail(e.to_string()))?;
        let input_name = self.entry.inputs[0].name.clone();
        let mut session = lock(&self.shared.session);
        let outputs = session
            .run(ort::inputs![input_name.as_str() => tensor])
            .map_err(|e| fail(e.to_string()))?;
        let mut taken = Vec::with_capacity(self.entry.outputs.len());
        for port in &self.entry.outputs {
            let value = outputs
                .get(&port.name)
                .ok_or_else(|| fail(format!("no output `{}`", port.name)))?;
            let (s, data) = value
                .try_extract_tensor::<f32>()
                .map_err(|e| fail(format!("output `{}`: {e}", port.name)))?;
            taken.push((s.to_vec(), data));
        }
        Ok(take(&taken))
    }
}

/// An image as a model's planar input: resized to `size` (width, height; bilinear), channel
/// `c` of the input taken from RGB channel `order[c]` as `(value * scale - mean[c]) / std[c]`.
pub fn planar_input(
    img: &image::RgbImage,
    size: (u32, u32),
    order: [usize; 3],
    scale: f32,
    mean: [f32; 3],
    std: [f32; 3],
    out: &mut Vec<f32>,
) {
    let (w, h) = size;
    let small = image::imageops::resize(img, w, h, image::imageops::FilterType::Triangle);
    let plane = (w * h) as usize;
    out.clear();
    out.resize(3 * plane, 0.0);
    for (i, p) in small.pixels().enumerate() {
        for c in 0..3 {
            out[c * plane + i] = (p.0[order[c]] as f32 * scale - mean[c]) / std[c];
        }
    }
}

/// Checks a session's inputs or outputs against the manifest's ports: every port there by
/// name, with its element type, rank and fixed dimensions.
fn check_ports(kind: &str, ports: &[Port], found: &[(String, ValueType)]) -> Result<(), String> {
    let names = || {
        found
            .iter()
            .map(|(n, _)| format!("`{n}`"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    for port in ports {
        let Some((_, ty)) = found.iter().find(|(n, _)| *n == port.name) else {
            return Err(format!(
                "it has no {kind} `{}` (its {kind}s: {})",
                port.name,
                names()
            ));
        };
        let ValueType::Tensor { ty, shape, .. } = ty else {
            return Err(format!("its {kind} `{}` is not a tensor", port.name));
        };
        let want = match port.dtype {
            Dtype::F32 => TensorElementType::Float32,
            Dtype::I64 => TensorElementType::Int64,
            Dtype::U8 => TensorElementType::Uint8,
        };
        if *ty != want {
            return Err(format!(
                "its {kind} `{}` holds {ty:?}, the manifest says {:?}",
                port.name, port.dtype
            ));
        }
        let dims: &[i64] = shape;
        let fits = dims.len() == port.shape.len()
            && dims
                .iter()
                .zip(&port.shape)
                .all(|(d, p)| p.is_none_or(|p| p == *d));
        if !fits {
            return Err(format!(
                "its {kind} `{}` has shape {dims:?} (-1: open), the manifest says {:?}",
                port.name, port.shape
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tensor(ty: TensorElementType, dims: &[i64]) -> ValueType {
        ValueType::Tensor {
            ty,
            shape: ort::value::Shape::new(dims.iter().copied()),
            dimension_symbols: ort::value::SymbolicDimensions::empty(dims.len()),
        }
    }

    fn port(name: &str, shape: &[Option<i64>]) -> Port {
        Port {
            name: name.into(),
            dtype: Dtype::F32,
            shape: shape.to_vec(),
        }
    }

    #[test]
    fn a_contract_names_what_does_not_fit() {
        let found = vec![(
            "input".to_owned(),
            tensor(TensorElementType::Float32, &[-1, 3, -1, -1]),
        )];
        let ok = [port("input", &[None, Some(3), None, None])];
        assert_eq!(check_ports("input", &ok, &found), Ok(()));
        let cases = [
            (
                port("image", &[None, Some(3), None, None]),
                "no input `image` (its inputs: `input`)",
            ),
            (
                port("input", &[None, Some(3), None]),
                "has shape [-1, 3, -1, -1]",
            ),
            (
                port("input", &[None, Some(1), None, None]),
                "the manifest says [None, Some(1)",
            ),
        ];
        for (p, says) in cases {
            let err = check_ports("input", &[p], &found).unwrap_err();
            assert!(err.contains(says), "{err}");
        }
        let bytes = vec![(
            "input".to_owned(),
            tensor(TensorElementType::Uint8, &[1, 3]),
        )];
        let err = check_ports("input", &[port("input", &[Some(1), Some(3)])], &bytes).unwrap_err();
        assert!(err.contains("Uint8") && err.contains("F32"), "{err}");
    }
}
