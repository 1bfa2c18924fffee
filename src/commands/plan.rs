//! `dallebot plan`: the embedded pipeline on a user's own images.

use super::{overrides, stop_on_ctrl_c};
use anyhow::{Context, Result};
use dallebot::dataflow::Dataflow;
use dallebot::executor::{self, RunOptions, RunReport};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct PlanArgs {
    /// The top-down image of the table (JPEG, PNG or WebP, read by content; EXIF
    /// orientation applied).
    #[arg(long, value_name = "IMAGE")]
    pub(super) initial: PathBuf,
    /// Its depth image (16-bit PNG, millimetres); without it the table is taken to be
    /// flat and where the default camera sees it.
    #[arg(long, value_name = "DEPTH.png")]
    pub(super) depth: Option<PathBuf>,
    /// The camera (intrinsics and camera-to-table pose, as `dallebot scene` writes
    /// camera.json); without it the documented default camera.
    #[arg(long, value_name = "CAMERA.json")]
    pub(super) intrinsics: Option<PathBuf>,
    /// Goal images from any generator (JPEG, PNG or WebP, the initial image's size;
    /// repeatable); the best-matching one is used. Without them the offline generator
    /// imagines goals.
    #[arg(long, value_name = "IMAGE")]
    pub(super) goal: Vec<PathBuf>,
    /// Folder for plan.json, report.html, goal.png and summary.txt.
    #[arg(long, value_name = "DIR")]
    pub(super) out: PathBuf,
    /// Record every stream to this MCAP file.
    #[arg(long, value_name = "OUT.mcap")]
    pub(super) record: Option<PathBuf>,
    /// Which perception: `learned` (the detector fused with the table model, MobileNetV2's
    /// nouns and embeddings; needs ONNX Runtime and the models), `classical`, or `auto`:
    /// learned when the runtime and the models are there, classical otherwise.
    #[arg(long, value_enum, default_value = "auto")]
    pub(super) perception: Perception,
    /// Override a pipeline parameter: `node.param=value` (repeatable; wins over --perception).
    #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
    pub(super) set: Vec<String>,
    /// Ask a generator service anew instead of taking its answers from the cache.
    #[arg(long)]
    pub(super) no_cache: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(super) enum Perception {
    Auto,
    Learned,
    Classical,
}

/// The parameters of the learned perception, on the real image and on every candidate.
const LEARNED: [&str; 5] = [
    "segment.backend=fused",
    "describe.backend=onnx",
    "select.segmenter=fused",
    "select.embedder=onnx",
    "pose.flips=features",
];

/// The learned backends [`perception`] loaded to see that they can. They are kept until the
/// run is over, so that its nodes share their sessions instead of loading the models again.
type Probed = Option<(
    std::sync::Arc<dyn dallebot_operators::segmenter::Segmenter>,
    std::sync::Arc<dyn dallebot_operators::describe::Describer>,
)>;

/// The overrides of the chosen perception, saying on stderr which it is and why.
fn perception(choice: Perception) -> Result<(Vec<String>, Probed)> {
    use dallebot_operators::nodes::{describer_for, segmenter_for};
    if choice == Perception::Classical {
        eprintln!("perception: classical (as asked)");
        return Ok((Vec::new(), None));
    }
    let ready = segmenter_for("fused", "").and_then(|s| describer_for("onnx", "").map(|d| (s, d)));
    match (ready, choice) {
        (Ok(loaded), _) => {
            eprintln!("perception: learned (NanoDet-m fused with the table model, MobileNetV2)");
            Ok((
                LEARNED.iter().map(|s| s.to_string()).collect(),
                Some(loaded),
            ))
        }
        (Err(e), Perception::Learned) => anyhow::bail!("--perception learned: {e}"),
        (Err(e), _) => {
            eprintln!("perception: classical, since the learned one cannot load: {e}");
            Ok((Vec::new(), None))
        }
    }
}

pub fn plan(args: PlanArgs) -> Result<()> {
    embedded(&args, &[], false)?;
    print!(
        "{}",
        std::fs::read_to_string(args.out.join("summary.txt")).unwrap_or_default()
    );
    eprintln!(
        "wrote {0}/plan.json and {0}/report.html",
        args.out.display()
    );
    Ok(())
}

/// Runs the embedded pipeline on the user's files with `extra` overrides before the user's
/// own `--set`s; `collect` keeps every message in the report.
pub(super) fn embedded(args: &PlanArgs, extra: &[String], collect: bool) -> Result<RunReport> {
    let mut all = plan_overrides(args)?;
    let (learned, _probed) = perception(args.perception)?;
    all.extend(learned);
    if args.no_cache {
        all.push("imagine.cache=none".to_owned());
    }
    all.extend(extra.iter().cloned());
    all.extend(args.set.iter().cloned());
    pipeline(&all, args.record.as_deref(), collect)
        .with_context(|| format!("planning for {}", args.initial.display()))
}

/// Runs the embedded pipeline with `set` overrides, recording to `record` when given;
/// `collect` keeps every message in the report.
pub(super) fn pipeline(set: &[String], record: Option<&Path>, collect: bool) -> Result<RunReport> {
    let mut df = Dataflow::from_text(
        "dataflow.yaml (embedded)",
        dallebot::PIPELINE,
        &dallebot::registry(),
        &overrides(set)?,
    )?;
    df.name = "dallebot-plan".into();
    let options = RunOptions {
        pace: false,
        progress: std::io::stderr().is_terminal(),
        stop: Some(stop_on_ctrl_c()),
        collect,
        ..RunOptions::default()
    };
    let report = dallebot::run_maybe_recorded(&df, record, |tap| executor::run(&df, options, tap))?;
    super::run::add_timelines(&df, &report.profile, report.profile.started_ns);
    Ok(report)
}

/// The `--set` overrides that point the embedded pipeline at a user's files.
fn plan_overrides(args: &PlanArgs) -> Result<Vec<String>> {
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
        format!("camera.rgb={}", text("--initial", &args.initial)?),
        format!("report.out={}", text("--out", &args.out)?),
    ];
    if let Some(d) = &args.depth {
        set.push(format!("camera.depth={}", text("--depth", d)?));
    }
    if let Some(c) = &args.intrinsics {
        set.push(format!("camera.camera={}", text("--intrinsics", c)?));
    }
    if !args.goal.is_empty() {
        let goals: Vec<String> = args
            .goal
            .iter()
            .map(|g| text("--goal", g))
            .collect::<Result<_>>()?;
        set.push("imagine.backend=files".to_owned());
        set.push(format!("imagine.goals={}", goals.join(",")));
    }
    Ok(set)
}
