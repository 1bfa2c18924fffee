//! `dallebot-bridge`: runs pick-and-place plans on the simulated Panda (`sim`) or a real one
//! through libfranka (`franka`).

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use dallebot_bridge::config::Config;
use dallebot_bridge::execute::{Abort, Outcome, execute, execute_valid};
use dallebot_bridge::franka::FrankaArm;
use dallebot_bridge::plan;
use dallebot_bridge::robot::TraceSample;
use dallebot_bridge::sim::{Pacing, SimPanda};
use dallebot_bridge::suction::{
    FrankaVacuum, SerialValve, SuctionDevice, SuctionThread, ValveProtocol,
};
use dallebot_bridge::trace;
use dallebot_types::Plan;
mod serve;

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "dallebot-bridge",
    version,
    about = "The realtime arm bridge of dallebot"
)]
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
    /// Executes a plan.json on a Panda through libfranka (a build with --features libfranka).
    Franka {
        /// The robot controller's address (the FCI address set in Desk).
        #[arg(long)]
        address: String,
        #[arg(long)]
        plan: PathBuf,
        #[arg(long)]
        config: Option<PathBuf>,
        #[command(flatten)]
        robot: RobotArgs,
    },
    /// Executes the order of a dataflow's arm node on this host, which starts it (the
    /// node's `bridge: process`): the plan comes over shared memory, and the arm brakes
    /// when the dataflow's heartbeat stops.
    Serve {
        /// The link's shared-memory namespace, made by the node.
        #[arg(long)]
        link: String,
        /// `sim` (the simulated Panda, paced by the wall clock) or `franka`.
        #[arg(long, default_value = "sim")]
        backend: String,
        /// franka: the robot controller's address (`standin` in a build without libfranka:
        /// the simulated Panda behind the stand-in).
        #[arg(long)]
        address: Option<String>,
        #[command(flatten)]
        robot: RobotArgs,
        /// Appends what happens (JSON lines with wall-clock times) to this file.
        #[arg(long)]
        journal: Option<PathBuf>,
    },
}

/// A Panda's suction device and how its control loop runs.
#[derive(clap::Args)]
struct RobotArgs {
    /// `franka` (the vacuum gripper on the robot) or `serial:<device>` (a valve
    /// controller speaking the line protocol of --valve-protocol).
    #[arg(long, default_value = "franka")]
    suction: String,
    /// The serial valve's line protocol (JSON; every field optional, see the README).
    #[arg(long)]
    valve_protocol: Option<PathBuf>,
    /// Pin the control loop to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Run without realtime scheduling (libfranka's RealtimeConfig::kIgnore): only for
    /// trying out, never next to people.
    #[arg(long)]
    no_realtime: bool,
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn read_json<T: serde::de::DeserializeOwned + Default>(
    path: Option<&PathBuf>,
    what: &str,
) -> Result<T> {
    match path {
        None => Ok(T::default()),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text).with_context(|| format!("{}: not {what}", p.display()))
        }
    }
}

fn load_config(path: Option<&PathBuf>) -> Result<Config> {
    let config: Config = read_json(path, "bridge settings")?;
    config.check()?;
    Ok(config)
}

/// Reads the settings and the plan; a plan that is not one is reported like any rejection
/// (None: exit code 1).
fn load(config: Option<&PathBuf>, plan_path: &Path) -> Result<Option<(Config, Plan)>> {
    let config = load_config(config)?;
    let bytes =
        std::fs::read(plan_path).with_context(|| format!("reading {}", plan_path.display()))?;
    match plan::parse(&bytes) {
        Ok(p) => Ok(Some((config, p))),
        Err(rejection) => {
            eprintln!("{}: {rejection}", plan_path.display());
            Ok(None)
        }
    }
}

/// Ctrl-C stops the arm: the generator brakes within the limits.
fn stop_on_ctrl_c(stop: Arc<AtomicBool>) -> Result<()> {
    ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")
}

fn report(plan_path: &Path, outcome: &Outcome, violations: usize) -> ExitCode {
    println!(
        "duration {:.3} s; steps done {}/{}; violations {violations}",
        outcome.duration, outcome.steps_done, outcome.steps
    );
    println!("loop: {}", outcome.stats);
    for (step, error) in &outcome.recovered {
        println!("recovered from a robot error in step {step}: {error}");
    }
    match &outcome.abort {
        Some(Abort::Rejected(r)) => eprintln!("{}: {r}", plan_path.display()),
        Some(other) => eprintln!("{other}"),
        None => {}
    }
    if violations > 0 || outcome.abort.is_some() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    }
}

fn run() -> Result<ExitCode> {
    match Cli::parse().command {
        Command::Sim {
            plan,
            trace,
            config,
            live,
            cpu,
        } => sim(&plan, trace.as_deref(), config.as_ref(), live, cpu),
        Command::Franka {
            address,
            plan,
            config,
            robot,
        } => franka(&address, &plan, config.as_ref(), &robot),
        Command::Serve {
            link,
            backend,
            address,
            robot,
            journal,
        } => serve::serve(
            &link,
            &serve::Backend {
                name: backend,
                address,
                suction: robot.suction,
                valve_protocol: robot.valve_protocol,
                cpu: robot.cpu,
                realtime: !robot.no_realtime,
            },
            journal.as_deref(),
        ),
    }
}

fn sim(
    plan_path: &Path,
    trace_path: Option<&Path>,
    config: Option<&PathBuf>,
    live: bool,
    cpu: Option<usize>,
) -> Result<ExitCode> {
    let Some((config, plan)) = load(config, plan_path)? else {
        return Ok(ExitCode::from(1));
    };
    let mut arm = SimPanda::new(config.home, SimPanda::objects_of(&plan));
    stop_on_ctrl_c(arm.stop.clone())?;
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
    if let (Some(path), Some(samples)) = (trace_path, &arm.trace) {
        write_trace(path, samples, config.tool_offset)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(report(plan_path, &outcome, arm.violations.len()))
}

fn franka(
    address: &str,
    plan_path: &Path,
    config: Option<&PathBuf>,
    robot: &RobotArgs,
) -> Result<ExitCode> {
    let Some((config, plan)) = load(config, plan_path)? else {
        return Ok(ExitCode::from(1));
    };
    // Refuse a bad plan before touching the robot.
    let valid = match plan::validate(plan, &config) {
        Ok(v) => v,
        Err(rejection) => {
            eprintln!("{}: {rejection}", plan_path.display());
            return Ok(ExitCode::from(1));
        }
    };
    let mut arm = franka_arm(
        address,
        &config,
        &robot.suction,
        robot.valve_protocol.as_ref(),
        !robot.no_realtime,
    )?;
    stop_on_ctrl_c(arm.stop.clone())?;
    // Standalone, this process is the dataflow: it beats while it is alive and scheduled.
    let counter = arm.heartbeat.clone();
    std::thread::spawn(move || {
        loop {
            counter.fetch_add(1, Ordering::Release);
            std::thread::sleep(Duration::from_millis(10));
        }
    });
    // Realtime set-up last, on this thread only (libfranka runs the loop on the caller's
    // thread): the suction and heartbeat threads keep normal priority.
    for warning in dallebot_bridge::rt::prepare(80, robot.cpu) {
        eprintln!("warning: {warning}");
    }
    let outcome = execute_valid(valid, &config, &mut arm, &mut |_| {});
    Ok(report(plan_path, &outcome, 0))
}

/// A Panda through libfranka with its suction device, connected.
fn franka_arm(
    address: &str,
    config: &Config,
    suction: &str,
    valve_protocol: Option<&PathBuf>,
    enforce_realtime: bool,
) -> Result<FrankaArm> {
    let device: Box<dyn SuctionDevice> = if suction == "franka" {
        let gripper = dallebot_franka::VacuumGripper::connect(address)
            .with_context(|| format!("connecting to the vacuum gripper at {address}"))?;
        Box::new(FrankaVacuum { gripper, level: 80 })
    } else if let Some(path) = suction.strip_prefix("serial:") {
        let protocol: ValveProtocol = read_json(valve_protocol, "a valve protocol")?;
        Box::new(SerialValve::open(path, protocol).map_err(anyhow::Error::msg)?)
    } else {
        bail!("--suction {suction}: use `franka` or `serial:<device>`");
    };
    let suction = SuctionThread::spawn(
        device,
        Duration::from_secs_f64(config.vacuum_timeout),
        Duration::from_millis(5),
    )
    .context("starting the suction thread")?;
    let robot = dallebot_franka::Robot::connect(address, enforce_realtime)
        .with_context(|| format!("connecting to the Panda at {address}"))?;
    FrankaArm::new(robot, config.tool_offset, suction).map_err(anyhow::Error::msg)
}

fn write_trace(path: &Path, samples: &[TraceSample], tool_offset: f64) -> std::io::Result<()> {
    let mut out = BufWriter::new(std::fs::File::create(path)?);
    writeln!(out, "{}", trace::HEADER)?;
    for s in samples {
        trace::write_row(&mut out, s, tool_offset)?;
    }
    out.into_inner().map_err(|e| e.into_error())?.sync_all()
}
