//! What the ONNX tests share.

use dallebot_operators::onnx;

/// Whether the tests can run: the runtime is there, or it is not required here.
pub fn runtime() -> bool {
    let (path, how) = onnx::runtime_library();
    if path.is_file() {
        return true;
    }
    if std::env::var_os("DALLEBOT_REQUIRE_ONNX").is_some() {
        panic!(
            "DALLEBOT_REQUIRE_ONNX is set but there is no ONNX Runtime at {} ({how}); run tools/setup",
            path.display()
        );
    }
    eprintln!(
        "skipped: no ONNX Runtime at {} ({how}); tools/setup installs it",
        path.display()
    );
    false
}
