//! `dallebot`: validate, draw, run, record, replay and inspect dataflows; plan on your own
//! images. Parsing and dispatch only: each subcommand lives in `commands/`.

mod commands;

use anyhow::Result;
use clap::{Parser, Subcommand};
use commands::{arm, complete, dataflow, figures, models, plan, processes, recording, run, study};
use dallebot::diagnostic::Diagnostics;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "dallebot",
    version,
    about = "Zero-shot tabletop rearrangement as a deterministic dataflow"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check a dataflow descriptor and report every problem with its line and column.
    Validate(dataflow::ValidateArgs),
    /// Print the dataflow as a Mermaid flowchart (or Graphviz DOT).
    Graph(dataflow::GraphArgs),
    /// Run a dataflow to the end.
    Run(run::RunArgs),
    /// Runs one node of a dataflow for its launcher (internal).
    #[command(hide = true)]
    NodeProcess(processes::NodeProcessArgs),
    /// Serve this machine's part of multi-machine dataflows.
    Daemon(processes::DaemonArgs),
    /// The operator's controls of the arm: `dallebot arm stop`.
    Arm(arm::ArmArgs),
    /// Run a recording's dataflow again, optionally replacing nodes by their recorded outputs.
    Replay(recording::ReplayArgs),
    /// Show a recording's streams, message counts, times and digests.
    Inspect(recording::InspectArgs),
    /// Plan a rearrangement for your own images: the pipeline of dataflow.yaml with the
    /// camera reading files and, with --goal, your goal images in place of imagine.
    Plan(plan::PlanArgs),
    /// Complete a partial arrangement (paper IV-C): the objects named by --keep stay, the
    /// missing one is placed; with --acceptable, its error against the closest acceptable pose.
    Complete(complete::CompleteArgs),
    /// Write a synthetic scene: rgb.png, depth.png (mm), camera.json, truth.json, masks.
    Scene(figures::SceneArgs),
    /// Figures on synthetic scenes with ground truth (the README's figures).
    Eval(figures::EvalArgs),
    /// The rating study (paper IV-B): serve the rating page, report Table I.
    Study(study::StudyArgs),
    /// List the models and data files of the learned backends, each verified by sha256.
    Models(models::ModelsArgs),
    /// Print the JSON Schema of dataflow.yaml.
    Schema,
    /// List the operators a descriptor can name, with their inputs, outputs and parameters.
    Operators,
}

fn main() -> ExitCode {
    match dispatch(Cli::parse().command) {
        Ok(code) => code,
        Err(e) => {
            if let Some(d) = e.downcast_ref::<Diagnostics>() {
                eprintln!("{d}");
            } else {
                eprintln!("error: {e:#}");
            }
            ExitCode::from(exit_code(&e))
        }
    }
}

/// 2 for bad input or a failed run; a recording that is truncated (3) or damaged (4) says so,
/// so that a script tells a broken file from a divergent run (1).
fn exit_code(e: &anyhow::Error) -> u8 {
    use dallebot::record::{RecordError, Verdict};
    use dallebot::replay::ReplayError;
    match (e.downcast_ref(), e.downcast_ref()) {
        (Some(RecordError::Damaged { .. }), _) | (_, Some(ReplayError::Damaged(_))) => {
            Verdict::Damaged.exit_code()
        }
        (Some(RecordError::Truncated { .. }), _) | (_, Some(ReplayError::Truncated(_))) => {
            Verdict::Truncated.exit_code()
        }
        _ => 2,
    }
}

fn dispatch(command: Command) -> Result<ExitCode> {
    let done = |r: Result<()>| r.map(|()| ExitCode::SUCCESS);
    match command {
        Command::Validate(args) => done(dataflow::validate(args)),
        Command::Graph(args) => done(dataflow::graph(args)),
        Command::Run(args) => done(run::run(args)),
        Command::NodeProcess(args) => Ok(if processes::node_process(args) {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        }),
        Command::Daemon(args) => done(processes::daemon(args)),
        Command::Arm(args) => done(arm::arm(args)),
        Command::Replay(args) => recording::replay(args),
        Command::Inspect(args) => recording::inspect(args),
        Command::Plan(args) => done(plan::plan(args)),
        Command::Complete(args) => done(complete::complete(args)),
        Command::Scene(args) => done(figures::scene(args)),
        Command::Eval(args) => done(figures::eval(args)),
        Command::Models(args) => done(models::models(args)),
        Command::Study(args) => done(study::study(args)),
        Command::Schema => {
            print!("{}", dallebot::descriptor::json_schema());
            Ok(ExitCode::SUCCESS)
        }
        Command::Operators => {
            dataflow::operators();
            Ok(ExitCode::SUCCESS)
        }
    }
}
