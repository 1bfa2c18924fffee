//! The processes of a run on several machines: `dallebot daemon` and the hidden
//! `dallebot node-process` that launchers start.

use super::{TlsArgs, load, stop_on_ctrl_c};
use anyhow::{Context, Result};
use dallebot::process;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DaemonArgs {
    /// This machine's name, as the descriptor's `machines` list says it.
    #[arg(long)]
    machine: String,
    /// Take from a descriptor's `machines` this machine's endpoints (to listen on) and
    /// those of the machines listed before it (to connect to; later ones connect here).
    #[arg(long)]
    descriptor: Option<PathBuf>,
    /// Endpoints to listen on, e.g. `tcp/192.168.1.20:7447` (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Other machines' endpoints (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    #[command(flatten)]
    tls: TlsArgs,
    /// Serve on a network other than loopback without authentication: anyone who can
    /// reach this machine's endpoints can then run code here. For a network you trust.
    #[arg(long)]
    insecure: bool,
}

pub fn daemon(args: DaemonArgs) -> Result<()> {
    let DaemonArgs {
        machine,
        descriptor,
        mut listen,
        mut connect,
        tls,
        insecure,
    } = args;
    let mut mesh = 0;
    if let Some(file) = descriptor {
        let df = load(&file, &[])?;
        let Some(me) = df.machines.iter().find(|m| m.name == machine) else {
            let names: Vec<&str> = df.machines.iter().map(|m| m.name.as_str()).collect();
            anyhow::bail!(
                "{}: no machine `{machine}` (machines: {})",
                file.display(),
                names.join(", ")
            );
        };
        listen.extend(me.endpoints.iter().cloned());
        // Each pair of machines is joined once: a daemon dials the machines listed before
        // its own and waits for the later ones to dial it. Two routers that dial each
        // other at once (a daemon restarted while the others retry) can end up with no
        // link at all.
        for m in df.machines.iter().take_while(|m| m.name != machine) {
            connect.extend(m.endpoints.iter().cloned());
        }
        mesh = df.machines.len() - 1;
    }
    if listen.is_empty() {
        anyhow::bail!(
            "no endpoint to listen on: pass --listen tcp/ADDRESS:PORT or --descriptor FILE"
        );
    }
    let exe = std::env::current_exe().context("locating the dallebot executable")?;
    let options = process::DaemonOptions {
        machine,
        listen,
        connect,
        mesh,
        tls: tls.paths(process::Role::Daemon)?,
        node_tls: tls.paths(process::Role::Node)?,
        auth: tls.auth()?,
        insecure,
        exe,
    };
    process::daemon(options, stop_on_ctrl_c())?;
    Ok(())
}

#[derive(clap::Args)]
pub struct NodeProcessArgs {
    #[arg(long)]
    descriptor: PathBuf,
    #[arg(long)]
    launch: PathBuf,
    #[arg(long)]
    node: String,
}

/// Whether the node ran to its end (it has told its launcher either way).
pub fn node_process(args: NodeProcessArgs) -> bool {
    process::node_process(&args.descriptor, &args.launch, &args.node)
}
