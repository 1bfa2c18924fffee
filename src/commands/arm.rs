//! `dallebot arm stop`: the operator's stop for the arms of a run.

use super::{TlsArgs, load};
use anyhow::{Result, bail};
use dallebot::process::{self, Role};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ArmArgs {
    #[command(subcommand)]
    command: ArmCommand,
}

#[derive(clap::Subcommand)]
enum ArmCommand {
    /// Brake every arm to rest: this host's bridges, and with --descriptor those of each
    /// machine of the run (through its daemon, with the coordinator's credentials).
    Stop(StopArgs),
}

#[derive(clap::Args)]
struct StopArgs {
    /// The run's descriptor: stop the arms of its machines (all, or those of --machine).
    #[arg(long)]
    descriptor: Option<PathBuf>,
    /// With --descriptor: only this machine (repeatable).
    #[arg(long)]
    machine: Vec<String>,
    #[command(flatten)]
    tls: TlsArgs,
}

pub fn arm(args: ArmArgs) -> Result<()> {
    let ArmCommand::Stop(args) = args.command;
    let local = process::stop_local_arms();
    let mut failed: Vec<String> = said("this host", &local).into_iter().collect();
    let Some(descriptor) = &args.descriptor else {
        if !failed.is_empty() {
            bail!("an arm of this host may still move");
        }
        if local.stopped.is_empty() {
            bail!(
                "no arm bridge (a `dallebot-bridge` process) runs on this host; to stop the arms of a run on other machines, give its descriptor (--descriptor)"
            );
        }
        return Ok(());
    };
    let df = load(descriptor, &[])?;
    if df.machines.is_empty() {
        bail!(
            "{} names no machines: its arms run on this host, and none was running here",
            descriptor.display()
        );
    }
    let machines = if args.machine.is_empty() {
        df.machines.iter().map(|m| m.name.clone()).collect()
    } else {
        args.machine.clone()
    };
    let tls = args.tls.paths(Role::Coordinator)?;
    let auth = args.tls.auth()?;
    for (machine, answer) in process::stop_remote_arms(&df, &machines, tls.as_ref(), auth.as_ref())
    {
        let who = format!("machine `{machine}`");
        match answer {
            Ok(done) => {
                println!("{who}: stopped {} arm bridge(s)", done.stopped.len());
                failed.extend(said(&who, &done));
            }
            Err(e) => {
                eprintln!("{who}: {e}");
                failed.push(who);
            }
        }
    }
    if !failed.is_empty() {
        bail!("the arms of {} may still move", failed.join(", "));
    }
    Ok(())
}

/// Prints what stopping `who`'s arms did; returns `who` if a bridge could not be told.
fn said(who: &str, done: &process::Stopped) -> Option<String> {
    if who == "this host" {
        for pid in &done.stopped {
            println!("this host: stopped the arm of dallebot-bridge (process {pid})");
        }
    }
    for (pid, why) in &done.refused {
        eprintln!("{who}: could not stop dallebot-bridge (process {pid}): {why}");
    }
    (!done.refused.is_empty()).then(|| who.to_string())
}
