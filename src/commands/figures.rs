//! Synthetic scenes and the figures measured on them: `dallebot scene`, `dallebot eval`.

use anyhow::{Context, Result};
use clap::ValueEnum;
use std::io::IsTerminal;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct SceneArgs {
    /// The scene's seed (same seed, same scene).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// dining, fruit, desk or mixed (default: chosen from the seed).
    #[arg(long)]
    kind: Option<String>,
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

pub fn scene(args: SceneArgs) -> Result<()> {
    let SceneArgs { seed, kind, out } = args;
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
    Ok(())
}

#[derive(clap::Args)]
pub struct EvalArgs {
    #[arg(value_enum)]
    what: EvalWhat,
    /// Scene seeds `A..B` (pose: B-A pairs drawn from seed A).
    #[arg(long, default_value = "1000..1100")]
    seeds: String,
    /// Machine-readable output.
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum EvalWhat {
    Segmentation,
    Selection,
    Pose,
}

pub fn eval(args: EvalArgs) -> Result<()> {
    let EvalArgs { what, seeds, json } = args;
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
        EvalWhat::Pose => serde_json::to_value(eval::evaluate_pose(range.start, total as usize))?,
    };
    if show {
        eprintln!();
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", eval_text(&report));
    }
    Ok(())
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
