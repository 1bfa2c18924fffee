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
    /// Instead, a task of completing a partial arrangement (paper IV-C): a diner's place
    /// setting with this object (plate, fork, knife or spoon) moved elsewhere on the table,
    /// and acceptable.json with a photo and a mask of each pose the diner accepts for it.
    #[arg(long, value_name = "NOUN", conflicts_with = "kind")]
    completion: Option<String>,
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

pub fn scene(args: SceneArgs) -> Result<()> {
    let SceneArgs {
        seed,
        kind,
        completion,
        out,
    } = args;
    if let Some(noun) = completion {
        return completion_task(seed, &noun, &out);
    }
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

/// `dallebot scene --completion NOUN`: the diner `seed`'s setting, NOUN missing.
fn completion_task(seed: u64, noun: &str, out: &std::path::Path) -> Result<()> {
    use dallebot_scene::setting;
    let missing = setting::CLASSES
        .iter()
        .position(|c| c.noun() == noun)
        .with_context(|| {
            format!("--completion {noun}: a setting has a plate, fork, knife and spoon")
        })?;
    let task = completion_of(seed, missing);
    let file = dallebot_operators::complete::write_task(out, &task)?;
    eprintln!(
        "wrote the task of putting back the {noun} (diner {seed}, {} acceptable poses) to {}",
        file.poses.len(),
        out.display()
    );
    Ok(())
}

/// The completion task of diner `seed` with object `missing` of the setting moved away; a
/// diner whose table has no free place for it is followed by the next.
pub fn completion_of(seed: u64, missing: usize) -> dallebot_scene::setting::Task {
    use dallebot_scene::setting;
    (seed..)
        .find_map(|s| setting::task(&setting::setting(s, COMPLETION_TABLE_M, 700), missing, s))
        .expect("some diner leaves room")
}

/// Metres of table in view in completion tasks: room beside a place setting for the plate.
const COMPLETION_TABLE_M: f64 = 0.64;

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
    /// photos: the ground-truth file of the photographs.
    #[arg(long, default_value = "tests/photos/truth.json", value_name = "FILE")]
    truth: PathBuf,
    /// segmentation, selection, photos: what finds the objects: `classical`, `onnx` (the detector's
    /// boxes, masks from them) or `fused` (both).
    #[arg(long, default_value = "classical")]
    segment: String,
    /// selection, photos: what names them: `classical` or `onnx`.
    #[arg(long, default_value = "classical")]
    describe: String,
    /// photos: write each photo with its verdict drawn on it (truth boxes green when found,
    /// yellow when missed; found outlines blue, red when false) into this folder.
    #[arg(long, value_name = "DIR")]
    pictures: Option<PathBuf>,
    /// selection: the match score's weights of embedding, noun, size and shape.
    #[arg(long, default_value = "1,0.5,0.25,0.25", value_name = "E,N,S,SH")]
    weights: String,
    /// pose: what tells near-equal fits apart: `photometric` or `features` (MobileNetV2's
    /// feature maps; needs ONNX Runtime).
    #[arg(long, default_value = "photometric")]
    flips: String,
    /// paper: folders of completion tasks (each with acceptable.json and its initial image);
    /// without it, synthetic diners' place settings.
    #[arg(long, value_name = "DIR")]
    scenes: Option<PathBuf>,
    /// paper: how many synthetic diners (the paper asked ten users).
    #[arg(long, default_value_t = 10)]
    users: u64,
    /// paper: the methods compared (any `layout.mode`).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "rand-no-coll,geometric,dall-e-bot"
    )]
    methods: Vec<String>,
    /// paper: a pipeline parameter for every run, `node.param=value` (repeatable), e.g.
    /// another generator backend.
    #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
    set: Vec<String>,
    /// paper: the folder for the tasks, each run's goal image and plan, the rating
    /// experiment's arrangements (study/) and table.json.
    #[arg(long, value_name = "DIR", default_value = "paper")]
    out: PathBuf,
    /// paper: initialisations of each of the rating experiment's scenes (dining, office,
    /// fruit; 0 leaves the experiment out).
    #[arg(long, default_value_t = 2)]
    initialisations: u64,
    /// paper: the methods of the rating experiment.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "rand-no-coll,geometric,nf,ar,dall-e-bot"
    )]
    rated: Vec<String>,
    /// paper: the rating study's database (`dallebot study serve`), for Table I.
    #[arg(long, value_name = "FILE")]
    ratings: Option<PathBuf>,
}

#[derive(Clone, Copy, ValueEnum)]
enum EvalWhat {
    Segmentation,
    Selection,
    Pose,
    /// Perception on real photographs with hand-made ground truth (tests/photos/).
    Photos,
    /// The paper's experiment of completing a partial arrangement (Table II).
    Paper,
}

pub fn eval(args: EvalArgs) -> Result<()> {
    match args.what {
        EvalWhat::Photos => return eval_photos(&args),
        EvalWhat::Paper => {
            return super::paper::eval_paper(super::paper::Paper {
                scenes: args.scenes,
                users: args.users,
                methods: args.methods,
                set: args.set,
                out: args.out,
                json: args.json,
                initialisations: args.initialisations,
                rated: args.rated,
                ratings: args.ratings,
            });
        }
        _ => {}
    }
    let EvalArgs {
        what,
        seeds,
        json,
        segment,
        describe,
        flips,
        weights,
        ..
    } = args;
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
            let segmenter = dallebot_operators::nodes::segmenter_for(&segment, "")
                .map_err(|e| anyhow::anyhow!("--segment: {e}"))?;
            let r = eval::evaluate_segmentation(range, segmenter.as_ref(), &mut progress)?;
            serde_json::to_value(r)?
        }
        EvalWhat::Selection => {
            let segmenter = dallebot_operators::nodes::segmenter_for(&segment, "")
                .map_err(|e| anyhow::anyhow!("--segment: {e}"))?;
            let describer = dallebot_operators::nodes::describer_for(&describe, "")
                .map_err(|e| anyhow::anyhow!("--describe: {e}"))?;
            let setup = eval::SelectionSetup {
                perception: dallebot_operators::select::Perception {
                    segmenter: segmenter.as_ref(),
                    describer: describer.as_ref(),
                },
                weights: match_weights(&weights)?,
            };
            serde_json::to_value(eval::evaluate_selection(range, &setup, &mut progress)?)?
        }
        EvalWhat::Pose => {
            let judge = dallebot_operators::nodes::flip_judge_for(&flips, "")
                .map_err(|e| anyhow::anyhow!("--flips: {e}"))?;
            let r = eval::evaluate_pose(range.start, total as usize, judge.as_deref());
            serde_json::to_value(r)?
        }
        EvalWhat::Photos | EvalWhat::Paper => unreachable!("handled above"),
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

/// `--weights E,N,S,SH` as match weights.
fn match_weights(text: &str) -> Result<dallebot_operators::select::MatchWeights> {
    let w: Vec<f32> = text
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f32>()
                .ok()
                .filter(|w| w.is_finite() && *w >= 0.0)
        })
        .collect::<Option<_>>()
        .filter(|w: &Vec<f32>| w.len() == 4)
        .with_context(|| {
            format!("--weights {text}: expected four weights E,N,S,SH, each 0 or more")
        })?;
    Ok(dallebot_operators::select::MatchWeights {
        embedding: w[0],
        noun: w[1],
        size: w[2],
        shape: w[3],
    })
}

/// `dallebot eval photos`: found objects, false objects and nouns per photo and in all.
fn eval_photos(args: &EvalArgs) -> Result<()> {
    use dallebot_operators::photos;
    let describer = dallebot_operators::nodes::describer_for(&args.describe, "")
        .map_err(|e| anyhow::anyhow!("--describe: {e}"))?;
    let segmenter = dallebot_operators::nodes::segmenter_for(&args.segment, "")
        .map_err(|e| anyhow::anyhow!("--segment: {e}"))?;
    let show = std::io::stderr().is_terminal();
    let mut progress = |done: usize| {
        if show {
            eprint!("\r{done} photos");
        }
    };
    if let Some(dir) = &args.pictures {
        std::fs::create_dir_all(dir).with_context(|| format!("--pictures {}", dir.display()))?;
    }
    let r = photos::evaluate(
        &args.truth,
        segmenter.as_ref(),
        describer.as_ref(),
        args.pictures.as_deref(),
        &mut progress,
    )?;
    if show {
        eprintln!();
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "{:<34} {:>7} {:>5} {:>5} {:>11}",
        "photo", "objects", "found", "false", "nouns right"
    );
    for p in &r.photos {
        println!(
            "{:<34} {:>7} {:>5} {:>5} {:>11}",
            p.file, p.objects, p.found, p.false_objects, p.nouns_right
        );
    }
    println!(
        "{:<34} {:>7} {:>5} {:>5} {:>11}",
        "all", r.objects, r.found, r.false_objects, r.nouns_right
    );
    println!(
        "found {:.0} % of the objects, {} false objects, nouns right for {:.0} % of those found",
        100.0 * r.found_rate(),
        r.false_objects,
        100.0 * r.noun_rate()
    );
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
