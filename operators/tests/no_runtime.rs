//! Without the ONNX Runtime library, loading a model is an error that says where the
//! library was looked for and how to install it (its own process: the runtime is loaded once
//! per process).

use dallebot_operators::models::Models;
use dallebot_operators::onnx::{Model, OnnxError, Threads};
use std::path::Path;

#[test]
fn a_missing_runtime_says_how_to_install_it() {
    let missing = tempfile::tempdir()
        .unwrap()
        .path()
        .join("libonnxruntime.so");
    // SAFETY: the only test of this process, before any thread reads the environment.
    unsafe { std::env::set_var("ORT_DYLIB_PATH", &missing) };
    let models = Models::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")).unwrap();
    let err = Model::load(&models, "nanodet-m-coco", Threads::default()).unwrap_err();
    assert!(matches!(err, OnnxError::NoRuntime { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains(&missing.display().to_string())
            && text.contains("ORT_DYLIB_PATH")
            && text.contains("tools/setup"),
        "{text}"
    );
    // Asking again gives the same answer (the first is kept).
    let again = Model::load(&models, "nanodet-m-coco", Threads::default()).unwrap_err();
    assert_eq!(again.to_string(), text);
}
