//! The subcommands of `dallebot`, one module each; `main` only parses and dispatches.

pub mod arm;
pub mod complete;
pub mod dataflow;
pub mod figures;
pub mod models;
pub mod paper;
pub mod plan;
pub mod processes;
pub mod recording;
pub mod run;
pub mod study;

use anyhow::Result;
use dallebot::dataflow::{Dataflow, Override};
use dallebot::diagnostic::Diagnostics;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

pub fn overrides(set: &[String]) -> Result<Vec<Override>, Diagnostics> {
    let mut out = Vec::new();
    let mut errors = Vec::new();
    for s in set {
        match Override::parse(s) {
            Ok(o) => out.push(o),
            Err(d) => errors.push(*d),
        }
    }
    if errors.is_empty() {
        Ok(out)
    } else {
        Err(Diagnostics(errors))
    }
}

pub fn load(file: &Path, set: &[String]) -> Result<Dataflow> {
    let registry = dallebot::registry();
    let overrides = overrides(set)?;
    Ok(Dataflow::load(file, &registry, &overrides)?)
}

pub fn stop_on_ctrl_c() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    // Without a handler Ctrl-C still ends the process; with one the graph drains first.
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            // At once: exit handlers (zenoh's) may wait for a peer that is gone.
            // SAFETY: _exit only ends the process.
            unsafe { libc::_exit(130) };
        }
        eprintln!("\nstopping: sources end now, the graph drains (Ctrl-C again to abort)");
    });
    stop
}

/// How the links between machines are secured: TLS (all three files, PEM), and zenoh's
/// user/password authentication.
#[derive(clap::Args)]
pub struct TlsArgs {
    /// The certificate authority that signed every machine's certificate.
    #[arg(long, requires_all = ["tls_cert", "tls_key"])]
    tls_ca: Option<PathBuf>,
    /// This machine's certificate.
    #[arg(long)]
    tls_cert: Option<PathBuf>,
    /// This machine's private key.
    #[arg(long)]
    tls_key: Option<PathBuf>,
    /// Require certificates from both ends (mutual TLS).
    #[arg(long, requires = "tls_ca")]
    mtls: bool,
    /// The lab's certificates with roles: `ca.pem`, and `<role>.pem` (common name
    /// `dallebot-<role>`) with `<role>.key` for each of coordinator, daemon and node;
    /// mutual TLS, each process proving its own role.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["tls_ca", "tls_cert", "tls_key", "mtls"])]
    tls_dir: Option<PathBuf>,
    /// The lab's password file: one `role:password` line for each of coordinator, daemon
    /// and node, readable by its owner only (mode 600); the same file on every machine.
    #[arg(long, value_name = "FILE")]
    auth: Option<PathBuf>,
}

impl TlsArgs {
    /// The certificates a process of `role` presents, if any.
    pub fn paths(
        &self,
        role: dallebot::process::Role,
    ) -> Result<Option<dallebot::process::TlsPaths>, dallebot::executor::RunError> {
        if let Some(dir) = &self.tls_dir {
            return dallebot::process::role_tls(dir, role).map(Some);
        }
        Ok(self.tls_ca.clone().and_then(|ca| {
            Some(dallebot::process::TlsPaths {
                ca,
                cert: self.tls_cert.clone()?,
                key: self.tls_key.clone()?,
                mutual: self.mtls,
            })
        }))
    }

    pub fn auth(
        &self,
    ) -> Result<Option<dallebot::process::AuthFile>, dallebot::executor::RunError> {
        self.auth
            .as_deref()
            .map(dallebot::process::AuthFile::load)
            .transpose()
    }
}
