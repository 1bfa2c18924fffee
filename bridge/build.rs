//! Compiles the fixed-size Ruckig binding (cxx/otg.cc) against the headers the `ruckig`
//! crate ships; the library itself is built and linked by that crate.

use std::path::{Path, PathBuf};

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
    // Built against an installed libfranka outside the loader's paths: find it at run time.
    if let Ok(dir) = std::env::var("DEP_DBT_FRANKA_LIBDIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}

/// The `include/` folder of the `ruckig` package this build links. The crate exports no
/// include path (it has no `links` key), and asking cargo (`cargo metadata`) resolves the
/// whole workspace, which fails offline until every crate happens to be downloaded. So the
/// path is derived from what cargo hands this script: the `cxx` package (a direct
/// dependency, `links = "cxxbridge1"`) exports the path of its header as
/// DEP_CXXBRIDGE1_HEADER, and cargo unpacks every package of a source side by side (a
/// registry's `name-version/`, `cargo vendor`'s `name/`). RUCKIG_INCLUDE_DIR overrides that
/// (a patched or differently laid-out tree).
fn ruckig_include() -> PathBuf {
    println!("cargo:rerun-if-env-changed=RUCKIG_INCLUDE_DIR");
    if let Some(dir) = std::env::var_os("RUCKIG_INCLUDE_DIR") {
        let dir = PathBuf::from(dir);
        if !dir.join(HEADER).is_file() {
            fail(&format!(
                "RUCKIG_INCLUDE_DIR={} has no {HEADER}",
                dir.display()
            ));
        }
        return dir;
    }
    let version = pinned_ruckig_version();
    let cxx_header = std::env::var_os("DEP_CXXBRIDGE1_HEADER")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            fail("cargo did not set DEP_CXXBRIDGE1_HEADER (the cxx crate's header)")
        });
    // <source>/cxx-1.x.y/include/cxx.h -> <source>
    let source = cxx_header.ancestors().nth(3).unwrap_or_else(|| {
        fail(&format!(
            "unexpected cxx header path {}",
            cxx_header.display()
        ))
    });
    let candidates = [format!("ruckig-{version}"), "ruckig".to_owned()];
    let found = candidates
        .iter()
        .map(|name| source.join(name))
        .find(|dir| is_ruckig(dir, &version));
    let Some(package) = found else {
        fail(&format!(
            "the ruckig {version} sources are not beside cxx's in {}; set RUCKIG_INCLUDE_DIR to the ruckig crate's include/ folder",
            source.display()
        ));
    };
    let dir = package.join("include");
    println!("cargo:rerun-if-changed={}", dir.display());
    dir
}

const HEADER: &str = "ruckig/ruckig.hpp";

/// The version this package pins in its manifest (`ruckig = "=X.Y.Z"`): the one cargo built.
fn pinned_ruckig_version() -> String {
    let manifest =
        PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"))
            .join("Cargo.toml");
    println!("cargo:rerun-if-changed={}", manifest.display());
    let text = std::fs::read_to_string(&manifest)
        .unwrap_or_else(|e| fail(&format!("reading {}: {e}", manifest.display())));
    text.lines()
        .find_map(|l| l.trim().strip_prefix("ruckig = \"="))
        .and_then(|v| v.split('"').next())
        .map(str::to_owned)
        .unwrap_or_else(|| {
            fail("Cargo.toml must pin the ruckig crate exactly (ruckig = \"=X.Y.Z\")")
        })
}

/// A ruckig package folder of that version, with its headers.
fn is_ruckig(dir: &Path, version: &str) -> bool {
    let Ok(manifest) = std::fs::read_to_string(dir.join("Cargo.toml")) else {
        return false;
    };
    let declares = |key: &str, value: &str| {
        manifest
            .lines()
            .any(|l| l.trim() == format!("{key} = \"{value}\""))
    };
    declares("name", "ruckig")
        && declares("version", version)
        && dir.join("include").join(HEADER).is_file()
}

fn fail(message: &str) -> ! {
    panic!("dallebot-bridge: {message}");
}
