//! The recordings' commands: `dallebot replay` and `dallebot inspect`.

use super::overrides;
use anyhow::{Context, Result};
use dallebot::inspect;
use dallebot::record::{Recording, Verdict};
use dallebot::replay::{self, ReplayOptions};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct ReplayArgs {
    recording: PathBuf,
    /// Nodes whose outputs come from the recording (comma-separated).
    #[arg(long, value_delimiter = ',', value_name = "NODE,...")]
    replace: Vec<String>,
    /// Override a node parameter: `node.param=value` (repeatable).
    #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
    set: Vec<String>,
    /// Compare every stream with the recording; exit 1 at the first divergence.
    #[arg(long)]
    check: bool,
}

pub fn replay(args: ReplayArgs) -> Result<ExitCode> {
    let ReplayArgs {
        recording,
        replace,
        set,
        check,
    } = args;
    let registry = dallebot::registry();
    let rec = Recording::open(&recording)?;
    let options = ReplayOptions {
        replace,
        overrides: overrides(&set)?,
        for_check: check,
        progress: std::io::stderr().is_terminal(),
        ..ReplayOptions::default()
    };
    if !check && rec.verdict() != Verdict::Ok {
        eprintln!(
            "warning: {} is {}: the replay feeds what could be read ({} messages)",
            recording.display(),
            rec.verdict(),
            rec.messages()
        );
    }
    let (df, report) = replay::replay(&rec, &registry, &options)
        .with_context(|| format!("replaying {}", recording.display()))?;
    for id in replay::world_nodes(&df, &registry) {
        eprintln!(
            "`{id}` answers from the recording: it is a source of the world (a service, the arm), which a replay never asks or drives again"
        );
    }
    eprintln!(
        "replayed {}: {}",
        recording.display(),
        report.summary_line()
    );
    // The replay wrote the report again: it shows the recorded run's time, not its own.
    let timeline = rec.timing.as_ref().unwrap_or(&report.profile);
    super::run::add_timelines(&df, timeline, report.profile.started_ns);
    if check {
        match replay::compare(&rec, &df, &report, &registry, None) {
            None => println!(
                "check passed: all {} streams equal the recording ({} messages)",
                report.streams.len(),
                report.messages()
            ),
            Some(d) => {
                println!("check FAILED: {d}");
                return Ok(ExitCode::from(1));
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct InspectArgs {
    recording: PathBuf,
    /// Machine-readable output.
    #[arg(long)]
    json: bool,
    /// Where the recorded run's time went: per node its build, reactions and CPU time
    /// (with `--json`, every timed span).
    #[arg(long)]
    profile: bool,
}

/// Exit 0 for a whole recording, 3 for a truncated one, 4 for a damaged one (what could be
/// read is shown either way).
pub fn inspect(args: InspectArgs) -> Result<ExitCode> {
    let rec = Recording::open(&args.recording)?;
    let info = inspect::inspect(&rec);
    if args.profile {
        let Some(timing) = &rec.timing else {
            anyhow::bail!(
                "{} has no timing: the run failed, or an older dallebot recorded it",
                args.recording.display()
            );
        };
        if args.json {
            println!("{}", serde_json::to_string_pretty(timing)?);
        } else {
            println!("{}", timing.table());
        }
    } else if args.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print!("{info}");
    }
    Ok(ExitCode::from(rec.verdict().exit_code()))
}
