//! `dallebot-bridge`: runs pick-and-place plans on the arm.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use dallebot_bridge::config::Config;
use dallebot_bridge::execute::{Abort, execute};
use dallebot_bridge::plan;
use dallebot_bridge::sim::{Pacing, SimPanda};
use dallebot_bridge::robot::TraceSample;
use dallebot_bridge::trace;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "dallebot-bridge", version, about = "The realtime arm bridge of dallebot")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Executes a plan.json on the simulated Panda and prints a summary.
    Sim {
        /// The plan, in the pipeline's plan.json format.
        #[arg(long)]
        plan: PathBuf,
        /// Writes the commanded end-effector trajectory at 1 kHz as CSV.
        #[arg(long)]
        trace: Option<PathBuf>,
        /// Bridge settings (JSON; every field optional, see the README).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Pace the loop by the wall clock (1 cycle per ms) instead of as fast as possible,
        /// with realtime priority where permitted.
        #[arg(long)]
        live: bool,
        /// Pin the loop to this CPU (with --live).
        #[arg(long)]
        cpu: Option<usize>,
    },
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn load_config(path: Option<&PathBuf>) -> Result<Config> {
    let config = match path {
        None => Config::default(),
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text).with_context(|| format!("{}: not bridge settings", p.display()))?
        }
    };
    config.check()?;
    Ok(config)
}

fn run() -> Result<std::process::ExitCode> {
    let Command::Sim { plan: plan_path, trace: trace_path, config, live, cpu } = Cli::parse().command;
    let config = load_config(config.as_ref())?;
    let bytes = std::fs::read(&plan_path).with_context(|| format!("reading {}", plan_path.display()))?;
    let plan = match plan::parse(&bytes) {
        Ok(p) => p,
        Err(rejection) => {
            eprintln!("{}: {rejection}", plan_path.display());
            return Ok(std::process::ExitCode::from(1));
        }
    };
    let mut arm = SimPanda::new(config.home, SimPanda::objects_of(&plan));
    let stop = arm.stop.clone();
    ctrlc::set_handler(move || stop.store(true, std::sync::atomic::Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;
    if live {
        arm.pacing = Pacing::Live;
        for warning in dallebot_bridge::rt::prepare(80, cpu) {
            eprintln!("warning: {warning}");
        }
    }
    if trace_path.is_some() {
        arm.record_trace();
    }
    let outcome = execute(plan, &config, &mut arm);
    if let (Some(path), Some(samples)) = (&trace_path, &arm.trace) {
        write_trace(path, samples, config.tool_offset)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    println!(
        "duration {:.3} s; steps done {}/{}; violations {}",
        outcome.duration,
        outcome.steps_done,
        outcome.steps,
        arm.violations.len()
    );
    println!("loop: {}", outcome.stats);
    for (step, error) in &outcome.recovered {
        println!("recovered from a robot error in step {step}: {error}");
    }
    if let Some(abort) = &outcome.abort {
        match abort {
            Abort::Rejected(r) => eprintln!("{}: {r}", plan_path.display()),
            other => eprintln!("{other}"),
        }
    }
    if !arm.violations.is_empty() || outcome.abort.is_some() {
        return Ok(std::process::ExitCode::from(1));
    }
    Ok(std::process::ExitCode::SUCCESS)
}

fn write_trace(path: &PathBuf, samples: &[TraceSample], tool_offset: f64) -> std::io::Result<()> {
    let mut out = BufWriter::new(std::fs::File::create(path)?);
    writeln!(out, "{}", trace::HEADER)?;
    for s in samples {
        trace::write_row(&mut out, s, tool_offset)?;
    }
    out.into_inner().map_err(|e| e.into_error())?.sync_all()
}
