//! Builds the C shim (shim/) against libfranka, and generates its bindings with bindgen.
//!
//! With the `libfranka` feature the shim is compiled against an installed libfranka: the
//! prefix in LIBFRANKA_DIR, or the first of /usr/local, /opt/libfranka, /usr that has
//! include/franka/robot.h. Its version must be >= 0.9.1 and < 0.10 (a Panda's; 0.10+ is
//! FR3 only), read from the CMake package files it installs. Without the feature the shim
//! is compiled against the stand-in (standin/), a small library of our own with the same
//! API subset, which tests drive with the simulator.

use std::path::{Path, PathBuf};

fn main() {
    println!("cargo:rerun-if-changed=shim");
    println!("cargo:rerun-if-changed=standin");
    println!("cargo:rerun-if-env-changed=LIBFRANKA_DIR");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));

    let include = if std::env::var_os("CARGO_FEATURE_LIBFRANKA").is_some() {
        let prefix = find_libfranka();
        check_version(&prefix);
        let lib = ["lib", "lib64", "lib/x86_64-linux-gnu"]
            .iter()
            .map(|l| prefix.join(l))
            .find(|l| l.join("libfranka.so").exists())
            .unwrap_or_else(|| fail(&format!("no libfranka.so under {}/lib", prefix.display())));
        println!("cargo:rustc-link-search=native={}", lib.display());
        // For the binaries of dependent packages to find it at run time (their build
        // scripts read DEP_DBT_FRANKA_LIBDIR and add an rpath).
        println!("cargo:libdir={}", lib.display());
        println!("cargo:rustc-link-lib=dylib=franka");
        prefix.join("include")
    } else {
        cc::Build::new()
            .cpp(true)
            .std("c++17")
            .include("standin/include")
            .file("standin/src/standin.cpp")
            .warnings(true)
            .compile("franka_standin");
        PathBuf::from("standin/include")
    };

    cc::Build::new()
        .cpp(true)
        .std("c++17")
        .include(&include)
        .include("shim")
        .file("shim/dbt_franka.cpp")
        .warnings(true)
        .compile("dbt_franka");
    println!("cargo:rustc-link-lib=stdc++");

    let mut bindings = bindgen::Builder::default()
        .header("shim/dbt_franka.h")
        .allowlist_function("dbt_.*")
        .allowlist_type("dbt_.*")
        .allowlist_var("DBT_.*")
        .derive_default(true);
    if std::env::var_os("CARGO_FEATURE_LIBFRANKA").is_none() {
        bindings = bindings.header("standin/include/dbt_standin.h");
    }
    bindings
        .generate()
        .unwrap_or_else(|e| {
            fail(&format!(
                "bindgen: {e} (is libclang installed? Debian: libclang-dev)"
            ))
        })
        .write_to_file(out.join("bindings.rs"))
        .expect("writing the bindings");
}

fn fail(message: &str) -> ! {
    panic!("dallebot-franka: {message}");
}

fn find_libfranka() -> PathBuf {
    let candidates: Vec<PathBuf> = match std::env::var_os("LIBFRANKA_DIR") {
        Some(dir) => vec![PathBuf::from(dir)],
        None => ["/usr/local", "/opt/libfranka", "/usr"]
            .iter()
            .map(PathBuf::from)
            .collect(),
    };
    candidates
        .into_iter()
        .find(|p| p.join("include/franka/robot.h").exists())
        .unwrap_or_else(|| {
            fail("no libfranka found: set LIBFRANKA_DIR to its install prefix (the folder with include/franka/robot.h and lib/libfranka.so)")
        })
}

/// Checks libfranka's version: LIBFRANKA_VERSION if set, else PACKAGE_VERSION from the CMake
/// version file libfranka installs.
fn check_version(prefix: &Path) {
    println!("cargo:rerun-if-env-changed=LIBFRANKA_VERSION");
    let files = [
        "lib/cmake/Franka/FrankaConfigVersion.cmake",
        "share/Franka/cmake/FrankaConfigVersion.cmake",
    ];
    let version = match std::env::var("LIBFRANKA_VERSION") {
        Ok(v) => v,
        Err(_) => {
            let found = files.iter().map(|f| prefix.join(f)).find(|p| p.exists());
            if let Some(p) = &found {
                println!("cargo:rerun-if-changed={}", p.display());
            }
            let Some(text) = found.and_then(|p| std::fs::read_to_string(p).ok()) else {
                fail(&format!(
                    "libfranka at {} has no FrankaConfigVersion.cmake to read its version from; set LIBFRANKA_VERSION (e.g. 0.9.2) if you know it is a 0.9.x",
                    prefix.display()
                ));
            };
            text.lines()
                .find_map(|l| l.trim().strip_prefix("set(PACKAGE_VERSION \""))
                .and_then(|v| v.split('"').next())
                .unwrap_or("")
                .to_owned()
        }
    };
    let parts: Vec<u32> = version.split('.').filter_map(|p| p.parse().ok()).collect();
    let ok = matches!(parts.as_slice(), [0, 9, patch, ..] if *patch >= 1);
    if !ok {
        fail(&format!(
            "libfranka {version} at {}: a Panda needs >= 0.9.1 and < 0.10 (0.10 and later are for FR3 only)",
            prefix.display()
        ));
    }
}
