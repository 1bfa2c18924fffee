//! `dallebot complete`: completing a human's partial arrangement (paper IV-C). The objects
//! named by `--keep` stay where they are, kept in the generated image; the missing object,
//! lying elsewhere on the table, is placed by the chosen method; with `--acceptable`, the
//! error against the closest pose the human accepts is printed.

use super::plan::{PlanArgs, embedded};
use anyhow::{Context, Result, bail};
use dallebot::executor::RunReport;
use dallebot::shm::frame::Frame;
use dallebot_operators::complete::{self, Acceptables, PoseError, Predicted};
use dallebot_operators::messages::{Described, Planned, Projected, frame_rgb};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CompleteArgs {
    #[command(flatten)]
    pub(super) plan: PlanArgs,
    /// The objects that stay where they are, by noun (comma-separated); default: the
    /// acceptable-poses file's `keep`.
    #[arg(long, value_delimiter = ',', value_name = "NOUN,...")]
    pub(super) keep: Vec<String>,
    /// The missing object's noun; default: the acceptable-poses file's `object`, or the one
    /// movable object not kept.
    #[arg(long, value_name = "NOUN")]
    pub(super) missing: Option<String>,
    /// The poses the human accepts for the missing object (acceptable.json: a photo and a
    /// mask per pose, as `dallebot scene --completion` writes); prints the error against the
    /// closest.
    #[arg(long, value_name = "acceptable.json")]
    pub(super) acceptable: Option<PathBuf>,
    /// How the missing object is placed: `dall-e-bot` (inpainting), or the paper's baselines
    /// `geometric` and `rand-no-coll` (any `layout.mode`).
    #[arg(long, default_value = "dall-e-bot", value_name = "METHOD")]
    pub(super) method: String,
}

/// What `complete` found: where the method puts the missing object, and how far that is
/// from the closest acceptable pose. Written to `completion.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Completion {
    pub method: String,
    pub object: String,
    /// Whether the plan moves the object at all (no twin in the goal image: it stays).
    pub moved: bool,
    /// Its goal in the image (pixels) and its turn (degrees, counter-clockwise as shown).
    pub goal_px: (f64, f64),
    pub rotation_deg: f64,
    pub error: Option<PoseError>,
}

pub fn complete(args: CompleteArgs) -> Result<()> {
    let c = run(&args)?;
    std::fs::write(
        args.plan.out.join("completion.json"),
        serde_json::to_string_pretty(&c)?,
    )
    .with_context(|| format!("writing {}", args.plan.out.display()))?;
    println!("{}", line(&c));
    eprintln!(
        "wrote {0}/completion.json, {0}/plan.json and {0}/report.html",
        args.plan.out.display()
    );
    Ok(())
}

/// One line: the method, where it put the object, and its error.
pub fn line(c: &Completion) -> String {
    let placed = if c.moved {
        format!(
            "to ({:.0}, {:.0}) px turned {:.1}°",
            c.goal_px.0, c.goal_px.1, c.rotation_deg
        )
    } else {
        "left where it lies (no twin in the goal image)".to_owned()
    };
    let error = match &c.error {
        Some(e) => format!(
            "; {:.2} cm / {} from acceptable pose {}",
            100.0 * e.position,
            e.orientation
                .map_or("-".to_owned(), |o| format!("{:.2}°", o.to_degrees())),
            e.pose
        ),
        None => String::new(),
    };
    format!("{}: {} {placed}{error}", c.method, c.object)
}

/// Runs the completion and measures it.
pub fn run(args: &CompleteArgs) -> Result<Completion> {
    let acceptable = args.acceptable.as_deref().map(complete::read).transpose()?;
    let file = acceptable.as_ref().map(|a| &a.file);
    let keep = match (&args.keep, file) {
        (k, _) if !k.is_empty() => k.clone(),
        (_, Some(f)) if !f.keep.is_empty() => f.keep.clone(),
        _ => bail!(
            "--keep: name the objects that stay where they are, e.g. --keep plate,knife,spoon"
        ),
    };
    if let Some(bad) = keep.iter().find(|k| k.trim().is_empty() || k.contains(',')) {
        bail!("--keep: `{bad}` is not a noun");
    }
    let missing = args.missing.clone().or(file.map(|f| f.object.clone()));
    let extra = [
        format!("describe.keep={}", keep.join(",")),
        format!("layout.mode={}", args.method),
    ];
    let report = embedded(&args.plan, &extra, true)?;
    let ran = Ran::of(&report)?;
    let k = ran.missing(&keep, missing.as_deref())?;
    let o = &ran.plan.0.objects[k];
    let predicted = Predicted {
        from: (o.initial_px.x, o.initial_px.y),
        to: (o.goal_px.x, o.goal_px.y),
        rotation: o.rotation,
    };
    let moved = ran.plan.0.steps.iter().any(|s| s.object == k);
    let error = match &acceptable {
        Some(a) => Some(ran.error(k, predicted, a)?),
        None => None,
    };
    Ok(Completion {
        method: args.method.clone(),
        object: o.label.clone(),
        moved,
        goal_px: predicted.to,
        rotation_deg: o.rotation.to_degrees(),
        error,
    })
}

/// What the run said, as far as completion needs it.
struct Ran {
    plan: Planned,
    described: Described,
    projected: Projected,
    rgb: Frame,
}

impl Ran {
    fn of(report: &RunReport) -> Result<Ran> {
        fn last<P: dallebot::shm::Payload>(report: &RunReport, stream: &str) -> Result<P> {
            let m = report
                .streams
                .iter()
                .find(|s| s.name == stream)
                .and_then(|s| s.messages.last())
                .with_context(|| format!("the run sent nothing on `{stream}`"))?;
            Ok(m.decode::<P>()?)
        }
        Ok(Ran {
            plan: last(report, "plan/plan")?,
            described: last(report, "describe/described")?,
            projected: last(report, "project/projected")?,
            rgb: last(report, "observe/rgb")?,
        })
    }

    /// The missing object: the one of noun `missing`, or the one movable object, not kept.
    fn missing(&self, keep: &[String], missing: Option<&str>) -> Result<usize> {
        let seen = &self.described.objects;
        let nouns: Vec<&str> = seen.iter().map(|o| o.noun.as_str()).collect();
        let free: Vec<usize> = (0..seen.len())
            .filter(|&k| seen[k].movable && !seen[k].kept())
            .filter(|&k| missing.is_none_or(|m| seen[k].noun == m))
            .collect();
        match (free.as_slice(), missing) {
            ([k], _) => Ok(*k),
            ([], Some(m)) => bail!(
                "no {m} on the table besides the kept {}: the objects seen are {}; put the {m} on the table, or name what it is seen as with --missing",
                keep.join(", "),
                nouns.join(", ")
            ),
            ([], None) => bail!(
                "every movable object is kept ({}): nothing is missing",
                nouns.join(", ")
            ),
            (_, _) => bail!(
                "{} objects could be the missing one (the objects seen are {}); name it with --missing, or keep the others with --keep",
                free.len(),
                nouns.join(", ")
            ),
        }
    }

    /// The error of moving object `k` as `predicted` says; the object is the acceptable
    /// file's initial mask when it gives one, else the mask the pipeline found.
    fn error(&self, k: usize, predicted: Predicted, a: &Acceptables) -> Result<PoseError> {
        let rgb = frame_rgb(&self.rgb).map_err(anyhow::Error::msg)?;
        if a.poses
            .iter()
            .any(|p| p.image.dimensions() != rgb.dimensions())
        {
            bail!(
                "the acceptable poses' photos must be the initial image's size, {:?} pixels",
                rgb.dimensions()
            );
        }
        let mask = a
            .initial_mask
            .as_ref()
            .unwrap_or(&self.described.objects[k].mask);
        Ok(complete::error(
            &rgb,
            mask,
            predicted,
            &a.poses,
            &a.file.poses,
            &self.projected.projector,
        )?)
    }
}
