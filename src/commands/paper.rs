//! `dallebot eval paper`: the paper's experiment of completing a partial arrangement
//! (Section IV-C, Table II) over a folder of tasks, each method on each, with the paper's
//! figures beside the medians. Without a folder, the tasks are synthetic diners' place
//! settings laid by rules written apart from the procedural generator's
//! (`dallebot_scene::setting`).

use super::complete::{self, CompleteArgs, Completion};
use super::plan::{Perception, PlanArgs};
use anyhow::{Context, Result, bail};
use dallebot_operators::complete::{Cell, PAPER_TABLE_II, table};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What `eval paper` is asked to do.
pub struct Paper {
    /// Folders of tasks (each with acceptable.json), or `None` for synthetic diners.
    pub scenes: Option<PathBuf>,
    /// Synthetic diners (from seed 1).
    pub users: u64,
    pub methods: Vec<String>,
    pub set: Vec<String>,
    /// Where tasks and runs are written.
    pub out: PathBuf,
    pub json: bool,
    /// Initialisations of each of the rating experiment's scenes, and its methods.
    pub initialisations: u64,
    pub rated: Vec<String>,
    /// The rating study's database, for Table I.
    pub ratings: Option<PathBuf>,
}

/// One method's run on one task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Run {
    pub task: String,
    pub method: String,
    pub object: String,
    pub completion: Option<Completion>,
    /// Why the run gave no pose.
    pub failure: Option<String>,
}

/// Everything `eval paper` measured; `table.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PaperReport {
    pub runs: Vec<Run>,
    pub table: Vec<Cell>,
    /// The rating experiment's arrangements (`study/SCENE/METHOD.png`).
    pub arranged: Vec<Arranged>,
    /// Table I, from the ratings when given.
    pub table_i: Option<dallebot_study::table::TableI>,
}

/// One method's arrangement of one scene of the rating experiment, as the arm left it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Arranged {
    pub scene: String,
    pub method: String,
    pub failure: Option<String>,
}

/// A task: its name, its folder, the initial image found there and the missing object.
struct Task {
    name: String,
    dir: PathBuf,
    initial: PathBuf,
    object: String,
}

pub fn eval_paper(p: Paper) -> Result<()> {
    if p.methods.is_empty() {
        bail!("--methods: name at least one, e.g. dall-e-bot,geometric,rand-no-coll");
    }
    if let Some(db) = p.ratings.as_deref().filter(|db| !db.is_file()) {
        bail!(
            "--ratings {}: no such ratings database; `dallebot study serve` writes one",
            db.display()
        );
    }
    std::fs::create_dir_all(&p.out).with_context(|| format!("--out {}", p.out.display()))?;
    let (tasks, runs) = completion_experiment(&p)?;
    let arranged = rating_material(&p)?;
    let table_i = match &p.ratings {
        Some(db) => {
            let ratings = dallebot_study::store::Store::open(db)?.ratings()?;
            Some(dallebot_study::table::table(&ratings))
        }
        None => None,
    };
    let triples: Vec<_> = runs
        .iter()
        .map(|r| {
            let error = r.completion.as_ref().and_then(|c| c.error);
            (r.method.clone(), r.object.clone(), error)
        })
        .collect();
    let report = PaperReport {
        table: table(&triples),
        runs,
        arranged,
        table_i,
    };
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(p.out.join("table.json"), &json)?;
    if p.json {
        println!("{json}");
    } else {
        print!("{}", table_text(&report.table, tasks));
        print!("{}", rating_text(&report, &p.out));
    }
    eprintln!("wrote {}/table.json", p.out.display());
    Ok(())
}

/// Table II's runs: every method on every task; how many tasks there were.
fn completion_experiment(p: &Paper) -> Result<(usize, Vec<Run>)> {
    let tasks = match &p.scenes {
        Some(dir) => tasks_in(dir)?,
        None => synthetic_tasks(p.users, &p.out.join("tasks"))?,
    };
    let total = tasks.len() * p.methods.len();
    let mut runs = Vec::new();
    for t in &tasks {
        for method in &p.methods {
            let run = run_one(t, method, p)?;
            eprintln!("[{}/{total}] {}", runs.len() + 1, describe_run(&run));
            runs.push(run);
        }
    }
    Ok((tasks.len(), runs))
}

/// The rating experiment's scenes (Table I): the paper's dining, office and fruit scenes on
/// the synthetic camera, each method run on the simulated arm, the arrangement it left
/// written to `study/KIND-I/METHOD.png` for `dallebot study serve`.
fn rating_material(p: &Paper) -> Result<Vec<Arranged>> {
    let mut out = Vec::new();
    let total = 3 * p.initialisations as usize * p.rated.len();
    for kind in ["dining", "desk", "fruit"] {
        for i in 1..=p.initialisations {
            let scene = format!("{kind}-{i}");
            for method in &p.rated {
                let a = arrange(p, kind, i, &scene, method)?;
                match &a.failure {
                    None => eprintln!("[{}/{total}] {scene}: {method} arranged", out.len() + 1),
                    Some(f) => {
                        eprintln!("[{}/{total}] {scene}: {method} failed: {f}", out.len() + 1)
                    }
                }
                out.push(a);
            }
        }
    }
    Ok(out)
}

/// One rating run; a failed run is a result, a file that cannot be written an error.
fn arrange(p: &Paper, kind: &str, seed: u64, scene: &str, method: &str) -> Result<Arranged> {
    let run_dir = p.out.join("runs").join("rating").join(scene).join(method);
    let text = |d: &Path| d.to_str().map(str::to_owned).context("--out: not UTF-8");
    let mut set = vec![
        format!("camera.kind={kind}"),
        format!("camera.seed={seed}"),
        format!("layout.mode={method}"),
        format!("report.out={}", text(&run_dir)?),
    ];
    set.extend(p.set.iter().cloned());
    let failure = super::plan::pipeline(&set, None, false)
        .err()
        .map(|e| format!("{e:#}"));
    let _ = std::fs::remove_file(run_dir.join("report.html"));
    if failure.is_none() {
        let to = p.out.join("study").join(scene);
        std::fs::create_dir_all(&to)?;
        std::fs::copy(
            run_dir.join("arranged.png"),
            to.join(format!("{method}.png")),
        )
        .with_context(|| format!("copying {scene}'s {method} arrangement"))?;
    }
    Ok(Arranged {
        scene: scene.to_owned(),
        method: method.to_owned(),
        failure,
    })
}

/// What the rating experiment produced, and Table I when there are ratings.
fn rating_text(r: &PaperReport, out: &Path) -> String {
    let failed: Vec<String> = r
        .arranged
        .iter()
        .filter(|a| a.failure.is_some())
        .map(|a| format!("{} {}", a.scene, a.method))
        .collect();
    let mut s = String::new();
    if !r.arranged.is_empty() {
        s.push_str(&format!(
            "\nTable I's arrangements: {} in {}/study/",
            r.arranged.len() - failed.len(),
            out.display()
        ));
        if !failed.is_empty() {
            s.push_str(&format!(
                " (failed, why in table.json: {})",
                failed.join(", ")
            ));
        }
        s.push('\n');
    }
    match &r.table_i {
        Some(t) => s.push_str(&dallebot_study::table::text(t)),
        None if !r.arranged.is_empty() => s.push_str(&format!(
            "Table I needs people's ratings: dallebot study serve --scenes {}/study, then eval paper --ratings study.sqlite (or dallebot study report)\n",
            out.display()
        )),
        None => {}
    }
    s
}

fn describe_run(r: &Run) -> String {
    match (&r.completion, &r.failure) {
        (Some(c), _) => format!("{}: {}", r.task, complete::line(c)),
        (None, Some(f)) => format!("{}: {}: {} failed: {f}", r.task, r.method, r.object),
        (None, None) => format!("{}: {}", r.task, r.method),
    }
}

/// Runs `method` on task `t`; a run that fails is a result (it counts in the table), a task
/// whose files are wrong is an error.
fn run_one(t: &Task, method: &str, p: &Paper) -> Result<Run> {
    let out = p.out.join("runs").join(&t.name).join(method);
    let exists = |name: &str| Some(t.dir.join(name)).filter(|f| f.exists());
    let args = CompleteArgs {
        plan: PlanArgs {
            initial: t.initial.clone(),
            depth: exists("depth.png"),
            intrinsics: exists("camera.json"),
            goal: Vec::new(),
            out: out.clone(),
            record: None,
            perception: Perception::Classical,
            set: p.set.clone(),
            no_cache: false,
        },
        keep: Vec::new(),
        missing: None,
        acceptable: Some(t.dir.join("acceptable.json")),
        method: method.to_owned(),
    };
    let (completion, failure) = match complete::run(&args) {
        Ok(c) => (Some(c), None),
        Err(e) => (None, Some(format!("{e:#}"))),
    };
    // Each run's goal image and plan stay; its HTML report would take megabytes per run.
    let _ = std::fs::remove_file(out.join("report.html"));
    Ok(Run {
        task: t.name.clone(),
        method: method.to_owned(),
        object: t.object.clone(),
        completion,
        failure,
    })
}

/// The task folders under `dir`: each holds acceptable.json and the initial image as
/// rgb.png or initial.{png,jpg,jpeg,webp}, optionally depth.png and camera.json.
fn tasks_in(dir: &Path) -> Result<Vec<Task>> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("--scenes {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("acceptable.json").is_file())
        .collect();
    dirs.sort();
    if dirs.is_empty() {
        bail!(
            "--scenes {}: no folder in it holds an acceptable.json (one folder per task; `dallebot scene --completion fork --out DIR` writes one)",
            dir.display()
        );
    }
    dirs.into_iter().map(|d| task_at(&d)).collect()
}

fn task_at(dir: &Path) -> Result<Task> {
    let initial = [
        "rgb.png",
        "initial.png",
        "initial.jpg",
        "initial.jpeg",
        "initial.webp",
    ]
    .iter()
    .map(|n| dir.join(n))
    .find(|p| p.is_file())
    .with_context(|| {
        format!(
            "{}: no initial image (rgb.png or initial.png, .jpg, .jpeg, .webp)",
            dir.display()
        )
    })?;
    let file = dallebot_operators::complete::read(&dir.join("acceptable.json"))?.file;
    Ok(Task {
        name: dir
            .file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into_owned()),
        dir: dir.to_owned(),
        initial,
        object: file.object,
    })
}

/// Writes the tasks of `users` synthetic diners, each object of the setting missing in
/// turn, under `dir`.
fn synthetic_tasks(users: u64, dir: &Path) -> Result<Vec<Task>> {
    if users == 0 {
        bail!("--users: at least 1");
    }
    let mut tasks = Vec::new();
    for user in 1..=users {
        for (k, class) in dallebot_scene::setting::CLASSES.iter().enumerate() {
            let d = dir.join(format!("diner-{user:02}-{class}"));
            let task = super::figures::completion_of(user, k);
            dallebot_operators::complete::write_task(&d, &task)?;
            tasks.push(task_at(&d)?);
        }
    }
    Ok(tasks)
}

/// Table II as text: per method a row of this run's medians and one of the paper's; a cell
/// with failed runs is starred, and the failures are counted below.
fn table_text(cells: &[Cell], tasks: usize) -> String {
    let objects = ["fork", "plate", "spoon", "knife"];
    let mut out = format!(
        "Table II: error from the closest acceptable pose, cm / degrees, median over {tasks} tasks' runs\n{:<14}",
        "method"
    );
    for o in objects {
        out.push_str(&format!("{o:>16}"));
    }
    out.push('\n');
    let mut methods: Vec<&str> = Vec::new();
    for c in cells {
        if !methods.contains(&c.method.as_str()) {
            methods.push(&c.method);
        }
    }
    let deg = |d: Option<f64>| d.map_or("-".to_owned(), |d| format!("{d:.2}"));
    let mut failures = Vec::new();
    for m in methods {
        out.push_str(&format!("{m:<14}"));
        for o in objects {
            let cell = cells.iter().find(|c| c.method == m && c.object == o);
            let text = match cell {
                Some(c) => {
                    if c.failed > 0 {
                        failures.push(format!("{m} {o} {} of {}", c.failed, c.runs));
                    }
                    let star = if c.failed > 0 { "*" } else { " " };
                    match c.position_cm {
                        Some(p) => format!("{p:.2} / {}{star}", deg(c.orientation_deg)),
                        None => format!("none{star}"),
                    }
                }
                None => "not run ".to_owned(),
            };
            out.push_str(&format!("{text:>16}"));
        }
        out.push('\n');
        if let Some((_, paper)) = PAPER_TABLE_II.iter().find(|(pm, _)| *pm == m) {
            out.push_str(&format!("{:<14}", "  paper"));
            for o in objects {
                let text = paper
                    .iter()
                    .find(|(po, ..)| *po == o)
                    .map_or(String::new(), |(_, cm, d)| {
                        format!("{cm:.2} / {} ", deg(*d))
                    });
                out.push_str(&format!("{text:>16}"));
            }
            out.push('\n');
        }
    }
    if !failures.is_empty() {
        out.push_str(&format!(
            "* runs that gave no pose, left out of the medians (why: table.json): {}\n",
            failures.join(", ")
        ));
    }
    out
}
