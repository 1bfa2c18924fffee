//! `dallebot`: validate, draw, run, record, replay and inspect dataflows.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use dallebot::dataflow::{Dataflow, Override};
use dallebot::diagnostic::Diagnostics;
use dallebot::executor::{self, RunOptions};
use dallebot::process::{self, ProcessOptions};
use dallebot::record::{RecordOptions, Recording};
use dallebot::replay::{self, ReplayOptions};
use dallebot::{graph, inspect};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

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
    Validate { file: PathBuf },
    /// Print the dataflow as a Mermaid flowchart (or Graphviz DOT).
    Graph {
        file: PathBuf,
        #[arg(long, value_enum, default_value_t = GraphFormat::Mermaid)]
        format: GraphFormat,
    },
    /// Run a dataflow to the end.
    Run {
        file: PathBuf,
        /// Record every stream to this MCAP file.
        #[arg(long, value_name = "OUT.mcap")]
        record: Option<PathBuf>,
        /// Override the descriptor's seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Override a node parameter: `node.param=value` (repeatable).
        #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
        set: Vec<String>,
        /// Tick timers as fast as possible instead of by the wall clock (same results).
        #[arg(long)]
        fast: bool,
        /// Inject random sleeps and yields (seeded) to shake out timing dependence.
        #[arg(long, value_name = "SEED", hide = true)]
        chaos: Option<u64>,
        /// `in-process`: every node a thread of this process; `processes`: one process per
        /// node. Default: processes when the descriptor names several machines.
        #[arg(long, value_enum)]
        executor: Option<Executor>,
        /// With several machines: the one this command runs on (default: the first).
        #[arg(long)]
        machine: Option<String>,
        #[command(flatten)]
        tls: TlsArgs,
    },
    /// Runs one node of a dataflow for its launcher (internal).
    #[command(hide = true)]
    NodeProcess {
        #[arg(long)]
        descriptor: PathBuf,
        #[arg(long)]
        launch: PathBuf,
        #[arg(long)]
        node: String,
    },
    /// Serve this machine's part of multi-machine dataflows.
    Daemon {
        /// This machine's name, as the descriptor's `machines` list says it.
        #[arg(long)]
        machine: String,
        /// Take this machine's endpoints (to listen on) and the others' (to connect to)
        /// from a descriptor's `machines`.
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
    },
    /// Run a recording's dataflow again, optionally replacing nodes by their recorded outputs.
    Replay {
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
    },
    /// Show a recording's streams, message counts, times and digests.
    Inspect {
        recording: PathBuf,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Plan a rearrangement for your own images: the pipeline of dataflow.yaml with the
    /// camera reading files and, with --goal, your goal images in place of imagine.
    Plan {
        /// The top-down image of the table (JPEG, PNG or WebP, read by content; EXIF
        /// orientation applied).
        #[arg(long, value_name = "IMAGE")]
        initial: PathBuf,
        /// Its depth image (16-bit PNG, millimetres); without it the table is taken to be
        /// flat and where the default camera sees it.
        #[arg(long, value_name = "DEPTH.png")]
        depth: Option<PathBuf>,
        /// The camera (intrinsics and camera-to-table pose, as `dallebot scene` writes
        /// camera.json); without it the documented default camera.
        #[arg(long, value_name = "CAMERA.json")]
        intrinsics: Option<PathBuf>,
        /// Goal images from any generator (JPEG, PNG or WebP, the initial image's size;
        /// repeatable); the best-matching one is used. Without them the offline generator
        /// imagines goals.
        #[arg(long, value_name = "IMAGE")]
        goal: Vec<PathBuf>,
        /// Folder for plan.json, report.html, goal.png and summary.txt.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Record every stream to this MCAP file.
        #[arg(long, value_name = "OUT.mcap")]
        record: Option<PathBuf>,
        /// Override a pipeline parameter: `node.param=value` (repeatable).
        #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
        set: Vec<String>,
    },
    /// Write a synthetic scene: rgb.png, depth.png (mm), camera.json, truth.json, masks.
    Scene {
        /// The scene's seed (same seed, same scene).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// dining, fruit, desk or mixed (default: chosen from the seed).
        #[arg(long)]
        kind: Option<String>,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Figures on synthetic scenes with ground truth (the README's figures).
    Eval {
        #[arg(value_enum)]
        what: EvalWhat,
        /// Scene seeds `A..B` (pose: B-A pairs drawn from seed A).
        #[arg(long, default_value = "1000..1100")]
        seeds: String,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Print the JSON Schema of dataflow.yaml.
    Schema,
    /// List the operators a descriptor can name, with their inputs, outputs and parameters.
    Operators,
}

/// TLS for zenoh between machines (all three files, PEM).
#[derive(clap::Args)]
struct TlsArgs {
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
}

impl TlsArgs {
    fn paths(&self) -> Option<process::TlsPaths> {
        Some(process::TlsPaths {
            ca: self.tls_ca.clone()?,
            cert: self.tls_cert.clone()?,
            key: self.tls_key.clone()?,
            mutual: self.mtls,
        })
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Executor {
    InProcess,
    Processes,
}

#[derive(Clone, Copy, ValueEnum)]
enum EvalWhat {
    Segmentation,
    Selection,
    Pose,
}

#[derive(Clone, Copy, ValueEnum)]
enum GraphFormat {
    Mermaid,
    Dot,
}

fn overrides(set: &[String]) -> Result<Vec<Override>, Diagnostics> {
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

fn load(file: &Path, set: &[String]) -> Result<Dataflow> {
    let registry = dallebot::registry();
    let overrides = overrides(set)?;
    Ok(Dataflow::load(file, &registry, &overrides)?)
}

/// An evaluation report as `key: value` lines, lists one entry per line.
fn eval_text(report: &serde_json::Value) -> String {
    let mut out = String::new();
    for (key, value) in report.as_object().into_iter().flatten() {
        match value.as_array() {
            Some(items) => {
                out.push_str(&format!("{key}: {}\n", items.len()));
                for item in items {
                    out.push_str(&format!("  {item}\n"));
                }
            }
            None => out.push_str(&format!("{key}: {value}\n")),
        }
    }
    out
}

/// The `--set` overrides that point the embedded pipeline at a user's files.
fn plan_overrides(
    initial: &Path,
    depth: Option<PathBuf>,
    intrinsics: Option<PathBuf>,
    goals: &[PathBuf],
    out: &Path,
) -> Result<Vec<String>> {
    // Parameters hold text; the goal list is comma-separated, so a comma in a path would
    // split it.
    let text = |flag: &str, p: &Path| -> Result<String> {
        let s = p
            .to_str()
            .with_context(|| format!("{flag} {}: not UTF-8", p.display()))?;
        if s.contains(',') {
            anyhow::bail!("{flag} {s}: paths with a comma are not supported; rename the file");
        }
        Ok(s.to_owned())
    };
    let mut set = vec![
        "camera.backend=files".to_owned(),
        format!("camera.rgb={}", text("--initial", initial)?),
        format!("report.out={}", text("--out", out)?),
    ];
    if let Some(d) = depth {
        set.push(format!("camera.depth={}", text("--depth", &d)?));
    }
    if let Some(c) = intrinsics {
        set.push(format!("camera.camera={}", text("--intrinsics", &c)?));
    }
    if !goals.is_empty() {
        let goals: Vec<String> = goals
            .iter()
            .map(|g| text("--goal", g))
            .collect::<Result<_>>()?;
        set.push("imagine.backend=files".to_owned());
        set.push(format!("imagine.goals={}", goals.join(",")));
    }
    Ok(set)
}

fn stop_on_ctrl_c() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    // Without a handler Ctrl-C still ends the process; with one the graph drains first.
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\nstopping: sources end now, the graph drains (Ctrl-C again to abort)");
    });
    stop
}

fn main() -> ExitCode {
    match real_main() {
        Ok(code) => code,
        Err(e) => {
            if let Some(d) = e.downcast_ref::<Diagnostics>() {
                eprintln!("{d}");
            } else {
                eprintln!("error: {e:#}");
            }
            ExitCode::from(2)
        }
    }
}

fn real_main() -> Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Validate { file } => {
            let df = load(&file, &[])?;
            let edges: usize = df.nodes.iter().map(|n| n.inputs.len()).sum();
            println!(
                "{}: valid: dataflow `{}`, {} nodes, {} connections",
                file.display(),
                df.name,
                df.nodes.len(),
                edges
            );
        }
        Command::Graph { file, format } => {
            let df = load(&file, &[])?;
            print!(
                "{}",
                match format {
                    GraphFormat::Mermaid => graph::mermaid(&df),
                    GraphFormat::Dot => graph::dot(&df),
                }
            );
        }
        Command::Run {
            file,
            record,
            seed,
            set,
            fast,
            chaos,
            executor,
            machine,
            tls,
        } => {
            let mut df = load(&file, &set)?;
            if let Some(seed) = seed {
                df.seed = seed;
            }
            let stop = stop_on_ctrl_c();
            let executor = executor.unwrap_or(if df.machines.len() > 1 {
                Executor::Processes
            } else {
                Executor::InProcess
            });
            let report = if executor == Executor::Processes {
                let options = ProcessOptions {
                    exe: std::env::current_exe().context("locating the dallebot executable")?,
                    pace: !fast,
                    collect: false,
                    stop: Some(stop),
                    machine,
                    tls: tls.paths(),
                };
                let run = |tap| process::run(&df, options, tap);
                match &record {
                    Some(path) => dallebot::record_with(&df, path, RecordOptions::default(), run)
                        .map_err(anyhow::Error::from),
                    None => run(None).map_err(anyhow::Error::from),
                }
            } else {
                let options = RunOptions {
                    pace: !fast,
                    chaos,
                    progress: std::io::stderr().is_terminal(),
                    stop: Some(stop),
                    ..RunOptions::default()
                };
                match &record {
                    Some(path) => {
                        dallebot::run_recorded(&df, path, options, RecordOptions::default())
                            .map_err(anyhow::Error::from)
                    }
                    None => executor::run(&df, options, None).map_err(anyhow::Error::from),
                }
            }
            .with_context(|| format!("running {}", file.display()))?;
            let mut line = format!("ran {}: {}", file.display(), report.summary_line());
            if let Some(path) = &record {
                line.push_str(&format!("; recorded to {}", path.display()));
            }
            eprintln!("{line}");
            for (input, n) in &report.drops {
                eprintln!("  lossy input {input} dropped {n} messages");
            }
        }
        Command::NodeProcess {
            descriptor,
            launch,
            node,
        } => {
            if !process::node_process(&descriptor, &launch, &node) {
                return Ok(ExitCode::from(1));
            }
        }
        Command::Daemon {
            machine,
            descriptor,
            mut listen,
            mut connect,
            tls,
        } => {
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
                for m in df.machines.iter().filter(|m| m.name != machine) {
                    connect.extend(m.endpoints.iter().cloned());
                }
            }
            if listen.is_empty() {
                anyhow::bail!(
                    "no endpoint to listen on: pass --listen tcp/ADDRESS:PORT or --descriptor FILE"
                );
            }
            let exe = std::env::current_exe().context("locating the dallebot executable")?;
            process::daemon(
                &machine,
                listen,
                connect,
                tls.paths(),
                exe,
                stop_on_ctrl_c(),
            )?;
        }
        Command::Replay {
            recording,
            replace,
            set,
            check,
        } => {
            let registry = dallebot::registry();
            let rec = Recording::open(&recording)?;
            let options = ReplayOptions {
                replace,
                overrides: overrides(&set)?,
                for_check: check,
                progress: std::io::stderr().is_terminal(),
                ..ReplayOptions::default()
            };
            let (df, report) = replay::replay(&rec, &registry, &options)
                .with_context(|| format!("replaying {}", recording.display()))?;
            eprintln!(
                "replayed {}: {}",
                recording.display(),
                report.summary_line()
            );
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
        }
        Command::Inspect { recording, json } => {
            let rec = Recording::open(&recording)?;
            let info = inspect::inspect(&rec);
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                print!("{info}");
            }
        }
        Command::Plan {
            initial,
            depth,
            intrinsics,
            goal,
            out,
            record,
            set,
        } => {
            let mut all = plan_overrides(&initial, depth, intrinsics, &goal, &out)?;
            all.extend(set);
            let mut df = Dataflow::from_text(
                "dataflow.yaml (embedded)",
                dallebot::PIPELINE,
                &dallebot::registry(),
                &overrides(&all)?,
            )?;
            df.name = "dallebot-plan".into();
            let options = RunOptions {
                pace: false,
                progress: std::io::stderr().is_terminal(),
                stop: Some(stop_on_ctrl_c()),
                ..RunOptions::default()
            };
            match &record {
                Some(path) => dallebot::run_recorded(&df, path, options, RecordOptions::default())
                    .map_err(anyhow::Error::from),
                None => executor::run(&df, options, None).map_err(anyhow::Error::from),
            }
            .with_context(|| format!("planning for {}", initial.display()))?;
            print!(
                "{}",
                std::fs::read_to_string(out.join("summary.txt")).unwrap_or_default()
            );
            eprintln!("wrote {0}/plan.json and {0}/report.html", out.display());
        }
        Command::Scene { seed, kind, out } => {
            use dallebot_scene::synth;
            let kind = kind
                .map(|k| k.parse::<synth::Kind>())
                .transpose()
                .map_err(|e| anyhow::anyhow!("--kind: {e}"))?;
            let options = synth::Options {
                kind,
                ..synth::Options::default()
            };
            let scene = synth::random_scene(seed, &options);
            let view = dallebot_scene::render(&scene);
            dallebot_scene::write(&out, &scene, &view)?;
            eprintln!(
                "wrote scene {seed} ({} objects) to {}",
                view.truth.len(),
                out.display()
            );
        }
        Command::Eval { what, seeds, json } => {
            use dallebot_operators::eval;
            let range = seeds
                .split_once("..")
                .and_then(|(a, b)| Some(a.parse::<u64>().ok()?..b.parse::<u64>().ok()?))
                .filter(|r| !r.is_empty())
                .with_context(|| format!("--seeds {seeds}: expected `A..B` with A < B"))?;
            let total = range.end - range.start;
            let show = std::io::stderr().is_terminal();
            let mut progress = |done: usize| {
                if show {
                    eprint!("\r{done}/{total} scenes");
                }
            };
            let report = match what {
                EvalWhat::Segmentation => {
                    serde_json::to_value(eval::evaluate_segmentation(range, &mut progress))?
                }
                EvalWhat::Selection => {
                    serde_json::to_value(eval::evaluate_selection(range, &mut progress))?
                }
                EvalWhat::Pose => {
                    serde_json::to_value(eval::evaluate_pose(range.start, total as usize))?
                }
            };
            if show {
                eprintln!();
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", eval_text(&report));
            }
        }
        Command::Schema => print!("{}", dallebot::descriptor::json_schema()),
        Command::Operators => {
            let registry = dallebot::registry();
            for spec in registry.specs() {
                println!("{}  — {}", spec.name, spec.summary);
                let ports = |p: &[dallebot::node::PortSpec]| {
                    p.iter()
                        .map(|p| p.signature())
                        .collect::<Vec<_>>()
                        .join(", ")
                };
                if !spec.inputs.is_empty() {
                    println!("    inputs:  {}", ports(&spec.inputs));
                }
                if !spec.outputs.is_empty() {
                    println!("    outputs: {}", ports(&spec.outputs));
                }
                for p in &spec.params {
                    let default = p
                        .default
                        .map(|d| format!(" (default {d})"))
                        .unwrap_or_default();
                    println!(
                        "    param {}: {}{default} — {}",
                        p.name,
                        p.kind.name(),
                        p.doc
                    );
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
