//! Compiles the fixed-size Ruckig binding (cxx/otg.cc) against the headers the `ruckig`
//! crate ships; the library itself is built and linked by that crate.

use std::path::PathBuf;
use std::process::Command;

fn main() {
    let include = ruckig_include();
    cxx_build::bridge("src/otg.rs")
        .file("cxx/otg.cc")
        .include(&include)
        .std("c++20")
        .flag_if_supported("-O2")
        .compile("dallebot-otg");
    println!("cargo:rerun-if-changed=cxx/otg.cc");
    println!("cargo:rerun-if-changed=cxx/otg.h");
    println!("cargo:rerun-if-changed=src/otg.rs");
    println!("cargo:rerun-if-env-changed=RUCKIG_INCLUDE_DIR");
    // Built against an installed libfranka outside the loader's paths: find it at run time.
    if let Ok(dir) = std::env::var("DEP_DBT_FRANKA_LIBDIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}

/// The `include/` folder of the `ruckig` package this build resolved to. The crate exports
/// no include path (it has no `links` key), so ask cargo where its source is;
/// RUCKIG_INCLUDE_DIR overrides that (a vendored or patched tree).
fn ruckig_include() -> PathBuf {
    if let Some(dir) = std::env::var_os("RUCKIG_INCLUDE_DIR") {
        return PathBuf::from(dir);
    }
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let manifest = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    let out = Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--offline",
            "--manifest-path",
        ])
        .arg(PathBuf::from(&manifest).join("Cargo.toml"))
        .output()
        .expect("running `cargo metadata` to find the ruckig headers");
    assert!(
        out.status.success(),
        "`cargo metadata` failed: {}; set RUCKIG_INCLUDE_DIR to the ruckig crate's include/ folder",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("cargo metadata JSON");
    let manifest_path = meta["packages"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|p| p["name"] == "ruckig")
        .and_then(|p| p["manifest_path"].as_str())
        .expect("the ruckig package in cargo metadata; set RUCKIG_INCLUDE_DIR");
    let dir = PathBuf::from(manifest_path)
        .parent()
        .expect("a package folder")
        .join("include");
    println!("cargo:rerun-if-changed={}", dir.display());
    dir
}
