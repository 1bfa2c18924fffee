//! The run report: one self-contained HTML file (images inlined) with the initial image and
//! its objects, the prompt and inpainting mask, every candidate with its verdict, the chosen
//! goal with the matches, each object's transform, the plan and the planned arrangement
//! rendered; and `plan.json` beside it.

use crate::layout::Footprint;
use crate::messages::*;
use base64::Engine;
use dallebot_types::Plan;
use image::RgbImage;
use std::fmt::Write as _;
use std::path::Path;

/// Everything the report shows.
pub struct Parts {
    pub initial: RgbImage,
    pub info: CameraInfo,
    pub described: Described,
    pub prompted: Prompted,
    pub selected: Selected,
    pub transforms: Transforms,
    pub layout: Layout,
    pub plan: Plan,
    pub projected: Projected,
    pub executed: Executed,
    /// An auto-regressive run's steps so far, this one last (empty for the other methods).
    pub steps: Vec<Step>,
}

/// One step of an auto-regressive run: the view it started from (PNG), its goal image (PNG)
/// and the object it placed.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub initial: Vec<u8>,
    pub goal: Vec<u8>,
    pub placed: String,
}

fn data_url(png: &[u8]) -> String {
    format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(png)
    )
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// An image with numbered markers at points (SVG over the picture).
fn figure(png: &[u8], w: u32, h: u32, marks: &[(f64, f64, String)], caption: &str) -> String {
    let mut svg = format!(
        "<figure><svg viewBox=\"0 0 {w} {h}\" width=\"{}\"><image href=\"{}\" width=\"{w}\" height=\"{h}\"/>",
        w.min(420),
        data_url(png)
    );
    for (x, y, label) in marks {
        let _ = write!(
            svg,
            "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"14\" fill=\"#fff\" fill-opacity=\"0.8\" stroke=\"#c00\" stroke-width=\"3\"/><text x=\"{x:.1}\" y=\"{:.1}\" font-size=\"16\" text-anchor=\"middle\" font-family=\"sans-serif\">{}</text>",
            y + 5.0,
            escape(label)
        );
    }
    let _ = write!(
        svg,
        "</svg><figcaption>{}</figcaption></figure>",
        escape(caption)
    );
    svg
}

/// The planned final arrangement: movable objects lifted out of the initial image (their
/// places filled with the table's median colour) and put down at their goal footprints.
pub fn render_arrangement(initial: &RgbImage, d: &Described, l: &Layout) -> RgbImage {
    let (w, h) = initial.dimensions();
    let mut out = initial.clone();
    let mut table: [Vec<u8>; 3] = Default::default();
    for (u, v, p) in initial.enumerate_pixels() {
        if u % 3 == 0
            && v % 3 == 0
            && d.table.get(u as i64, v as i64)
            && !d.objects.iter().any(|o| o.mask.get(u as i64, v as i64))
        {
            for k in 0..3 {
                table[k].push(p.0[k]);
            }
        }
    }
    let median = table.map(|mut c| {
        c.sort_unstable();
        c.get(c.len() / 2).copied().unwrap_or(128)
    });
    let moving: Vec<usize> = (0..d.objects.len()).filter(|&k| !l.fixed[k]).collect();
    for &k in &moving {
        for (u, v) in d.objects[k].mask.pixels() {
            out.put_pixel(u, v, image::Rgb(median));
        }
    }
    for &k in &moving {
        let (i, g): (Footprint, Footprint) = (l.initial[k], l.goal[k]);
        let (s, c) = (g.angle - i.angle).sin_cos();
        let r = i.half_length.hypot(i.half_width).ceil() as i64 + 2;
        for dv in -r..=r {
            for du in -r..=r {
                let (u, v) = (g.x.round() as i64 + du, g.y.round() as i64 + dv);
                if u < 0 || v < 0 || u >= w as i64 || v >= h as i64 {
                    continue;
                }
                // Back to the initial image: undo the rotation (y grows downwards).
                let (x, y) = (u as f64 + 0.5 - g.x, -(v as f64 + 0.5 - g.y));
                let (bx, by) = (c * x + s * y, -s * x + c * y);
                let (su, sv) = ((i.x + bx).floor() as i64, (i.y - by).floor() as i64);
                if d.objects[k].mask.get(su, sv) {
                    out.put_pixel(u as u32, v as u32, *initial.get_pixel(su as u32, sv as u32));
                }
            }
        }
    }
    out
}

/// The arrangement the arm left: each moved object's goal footprint displaced by how far
/// its suction point ended from the planned place (base frame to pixels through the local
/// Jacobian of the projection) and turned by the yaw error.
pub fn executed_layout(p: &Parts) -> Layout {
    let mut layout = p.layout.clone();
    for object in &p.executed.objects {
        let Some(planned) = p.plan.steps.iter().rev().find(|s| s.object == object.id) else {
            continue;
        };
        let Some(goal) = layout.goal.get_mut(object.id) else {
            continue;
        };
        let (u, v) = (goal.x, goal.y);
        let (Ok(o), Ok(du), Ok(dv)) = (
            p.projected.projector.to_base(u, v),
            p.projected.projector.to_base(u + 1.0, v),
            p.projected.projector.to_base(u, v + 1.0),
        ) else {
            continue;
        };
        // World displacement per pixel along u and v; solve for the pixel displacement.
        let (a, b, c, d) = (du.x - o.x, dv.x - o.x, du.y - o.y, dv.y - o.y);
        let det = a * d - b * c;
        if det.abs() < 1e-15 {
            continue;
        }
        let (ex, ey) = (
            object.pose[0] - planned.place.x,
            object.pose[1] - planned.place.y,
        );
        goal.x += (d * ex - b * ey) / det;
        goal.y += (-c * ex + a * ey) / det;
        goal.angle += object.pose[3] - planned.place.yaw;
    }
    layout
}

/// The execution section: outcome, trajectory plots against the limits, the arrangement
/// the arm left beside the planned one.
fn execution_html(p: &Parts, pictures: &Pictures, s: &mut String) {
    let e = &p.executed;
    let o = &e.outcome;
    let (w, h) = p.initial.dimensions();
    let _ = write!(
        s,
        "<h2>Execution on the arm ({})</h2><p>{} of {} steps in {:.2} s of motion; ",
        escape(&e.backend),
        o.steps_done,
        o.steps,
        o.duration
    );
    match &o.abort {
        None => s.push_str("<span class=\"pass\">completed</span>"),
        Some(a) => {
            let _ = write!(s, "<span class=\"fail\">{}</span>", escape(&a.to_string()));
        }
    }
    for (step, error) in &o.recovered {
        let _ = write!(s, "; recovered once in step {step} from: {}", escape(error));
    }
    s.push_str("</p>");
    s.push_str(&dallebot_bridge::plots::svg(&e.series, e.limit_fraction));
    s.push_str("<div>");
    s.push_str(&figure(&pictures.planned, w, h, &[], "planned arrangement"));
    s.push_str(&figure(
        &pictures.arranged,
        w,
        h,
        &[],
        "the arrangement the arm left: the real objects at the simulated objects' final poses",
    ));
    s.push_str("</div><table><tr><th>object</th><th>planned x, y m</th><th>ended x, y m</th><th>off mm</th><th>off deg</th></tr>");
    for object in &e.objects {
        if let Some(step) = p.plan.steps.iter().rev().find(|s| s.object == object.id) {
            let q = step.place;
            let off = (object.pose[0] - q.x).hypot(object.pose[1] - q.y) * 1e3;
            let turn = dallebot_types::wrap_angle(object.pose[3] - q.yaw).to_degrees();
            let _ = write!(
                s,
                "<tr><td>{} {}</td><td>{:.3}, {:.3}</td><td>{:.3}, {:.3}</td><td>{off:.2}</td><td>{turn:.2}</td></tr>",
                object.id,
                escape(
                    p.described
                        .objects
                        .get(object.id)
                        .map_or("", |o| o.noun.as_str())
                ),
                q.x,
                q.y,
                object.pose[0],
                object.pose[1]
            );
        }
    }
    s.push_str("</table>");
}

/// The report's own full-size pictures as PNG.
struct Pictures {
    initial: Vec<u8>,
    planned: Vec<u8>,
    /// The arrangement the arm left.
    arranged: Vec<u8>,
}

/// Draws and encodes the [`Pictures`] at once, on the cores: the report is the run's last
/// step, so its time is the user's wait.
fn pictures(p: &Parts) -> Pictures {
    std::thread::scope(|s| {
        let initial = s.spawn(|| png(&p.initial));
        let planned = s.spawn(|| png(&render_arrangement(&p.initial, &p.described, &p.layout)));
        let arranged = png(&render_arrangement(
            &p.initial,
            &p.described,
            &executed_layout(p),
        ));
        Pictures {
            initial: initial
                .join()
                .unwrap_or_else(|e| std::panic::resume_unwind(e)),
            planned: planned
                .join()
                .unwrap_or_else(|e| std::panic::resume_unwind(e)),
            arranged,
        }
    })
}

/// The report's HTML, and its pictures.
fn document(p: &Parts) -> (String, Pictures) {
    let pictures = pictures(p);
    let mut s = String::from(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>dallebot run</title><style>body{font-family:sans-serif;max-width:1400px;margin:auto;padding:1em}figure{display:inline-block;margin:.4em;vertical-align:top}figcaption{max-width:420px;font-size:90%}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:.2em .5em;text-align:right}.fail{color:#a00}.pass{color:#070}</style></head><body><h1>dallebot run</h1>",
    );
    let _ = write!(
        s,
        "<p>Source: {}. Camera: {}.</p>",
        escape(&p.info.source),
        if p.info.assumed {
            "the documented default (assumed)"
        } else {
            "measured"
        }
    );
    steps_html(p, &mut s);
    scene_html(p, &pictures, &mut s);
    prompt_html(p, &mut s);
    candidates_html(p, &mut s);
    goal_html(p, &mut s);
    arrangement_html(p, &pictures, &mut s);
    execution_html(p, &pictures, &mut s);
    s.push_str("</body></html>\n");
    (s, pictures)
}

/// The auto-regressive run's goal images, one per step, beside the view each started from;
/// the sections after it are about the last step.
fn steps_html(p: &Parts, s: &mut String) {
    if p.steps.is_empty() {
        return;
    }
    let (w, h) = p.initial.dimensions();
    let _ = write!(
        s,
        "<h2>Auto-regressive steps</h2><p>{} steps, one object each; every object placed is kept in the next generated image. The sections below are about the last step.</p>",
        p.steps.len()
    );
    for (k, step) in p.steps.iter().enumerate() {
        s.push_str("<div>");
        let caption = |what: &str| format!("step {}: {what} ({})", k + 1, step.placed);
        s.push_str(&figure(
            &step.initial,
            w,
            h,
            &[],
            &caption("the table as seen"),
        ));
        s.push_str(&figure(&step.goal, w, h, &[], &caption("goal image")));
        s.push_str("</div>");
    }
}

/// The initial image with the objects found, and their nouns and captions.
fn scene_html(p: &Parts, pictures: &Pictures, s: &mut String) {
    let (w, h) = p.initial.dimensions();
    let d = &p.described;
    let marks: Vec<(f64, f64, String)> = d
        .objects
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let (x, y) = o.mask.centroid();
            (x, y, k.to_string())
        })
        .collect();
    s.push_str("<h2>Initial scene</h2>");
    s.push_str(&figure(
        &pictures.initial,
        w,
        h,
        &marks,
        "the initial image and the objects found",
    ));
    s.push_str("<table><tr><th>object</th><th>noun</th><th>caption</th><th>movable</th><th>area px</th></tr>");
    for (k, o) in d.objects.iter().enumerate() {
        let _ = write!(
            s,
            "<tr><td>{k}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            escape(&o.noun),
            escape(&d.captions[k]),
            o.movable,
            o.mask.area()
        );
    }
    s.push_str("</table>");
}

/// The prompt and the inpainting mask.
fn prompt_html(p: &Parts, s: &mut String) {
    let (w, h) = p.initial.dimensions();
    s.push_str("<h2>Prompt and inpainting mask</h2>");
    let _ = write!(s, "<p><q>{}</q></p>", escape(&p.prompted.prompt));
    let white = p.prompted.mask.to_white();
    let mut mask_png = std::io::Cursor::new(Vec::new());
    let _ = white.write_to(&mut mask_png, image::ImageFormat::Png);
    s.push_str(&figure(
        mask_png.get_ref(),
        w,
        h,
        &[],
        "white: the generator may paint; black: kept",
    ));
}

/// Every candidate of the last batch with its verdict.
fn candidates_html(p: &Parts, s: &mut String) {
    let (w, h) = p.initial.dimensions();
    let c = &p.selected.candidates;
    let _ = write!(s, "<h2>Candidates (batch {})</h2>", c.attempt);
    let _ = write!(s, "<p>Generator: {}", escape(&c.generator));
    if let Some(cost) = c.cost {
        let _ = write!(
            s,
            "; this run asked it for {} images (of at most {}), took {} from the cache, {} failed",
            cost.requested, cost.limit, cost.cached, cost.failed
        );
    }
    s.push_str(".</p>");
    if c.images.len() < c.of as usize {
        let _ = write!(
            s,
            "<p>The first {} of the batch's {} candidates were in when the first one to pass was taken (<code>select.pick=first</code>, or <code>nf</code>); the rest were not waited for.</p>",
            c.images.len(),
            c.of
        );
    }
    for (k, img) in c.images.iter().enumerate() {
        let v = p.selected.verdicts.iter().find(|v| v.candidate == k);
        let verdict = match v.and_then(|v| v.rejected.as_ref()) {
            Some(r) => format!("rejected: {r}"),
            None => format!(
                "passed, similarity {:.3}{}",
                v.map_or(0.0, |v| v.score),
                if k == p.selected.chosen {
                    " — chosen"
                } else {
                    ""
                }
            ),
        };
        let injected = c.injected_failures[k]
            .as_ref()
            .map_or(String::new(), |f| format!(" (deliberate defect: {f})"));
        s.push_str(&figure(
            img,
            w,
            h,
            &[],
            &format!("{k}: {} — {verdict}{injected}", c.arrangements[k]),
        ));
    }
}

/// The chosen goal with the matches, and each object's transform.
fn goal_html(p: &Parts, s: &mut String) {
    let (w, h) = p.initial.dimensions();
    let d = &p.described;
    s.push_str("<h2>Chosen goal and matches</h2>");
    let goal_marks: Vec<(f64, f64, String)> = p
        .selected
        .matches
        .iter()
        .enumerate()
        .filter_map(|(i, m)| m.map(|j| (i, j)))
        .map(|(i, j)| {
            let (x, y) = p.selected.goal_objects[j].mask.centroid();
            (x, y, i.to_string())
        })
        .collect();
    s.push_str(&figure(
        p.selected.goal(),
        w,
        h,
        &goal_marks,
        "the chosen image; each number is the real object matched there",
    ));
    s.push_str("<table><tr><th>object</th><th>noun</th><th>goal x px</th><th>goal y px</th><th>rotation deg</th><th>scale</th><th>fit IoU</th></tr>");
    for (k, t) in p.transforms.transforms.iter().enumerate() {
        match t {
            Some(t) => {
                let _ = write!(
                    s,
                    "<tr><td>{k}</td><td>{}</td><td>{:.1}</td><td>{:.1}</td><td>{:.1}</td><td>{:.3}</td><td>{:.3}</td></tr>",
                    escape(&d.objects[k].noun),
                    t.goal_x,
                    t.goal_y,
                    t.rotation.to_degrees(),
                    t.scale,
                    t.fit
                );
            }
            None => {
                let _ = write!(
                    s,
                    "<tr><td>{k}</td><td>{}</td><td colspan=\"5\">not matched</td></tr>",
                    escape(&d.objects[k].noun)
                );
            }
        }
    }
    s.push_str("</table>");
}

/// The planned arrangement rendered, and the steps.
fn arrangement_html(p: &Parts, pictures: &Pictures, s: &mut String) {
    let (w, h) = p.initial.dimensions();
    let d = &p.described;
    let _ = write!(
        s,
        "<h2>Planned arrangement ({})</h2>",
        escape(&p.layout.mode)
    );
    let final_marks: Vec<(f64, f64, String)> = p
        .layout
        .goal
        .iter()
        .enumerate()
        .map(|(k, g)| (g.x, g.y, k.to_string()))
        .collect();
    s.push_str(&figure(
        &pictures.planned,
        w,
        h,
        &final_marks,
        "the real objects at their goal poses",
    ));
    s.push_str("<table><tr><th>step</th><th>object</th><th>pick x, y, z m</th><th>pick yaw deg</th><th>place x, y, z m</th><th>place yaw deg</th><th>intermediate</th></tr>");
    for (n, st) in p.plan.steps.iter().enumerate() {
        let _ = write!(
            s,
            "<tr><td>{n}</td><td>{} {}</td><td>{:.3}, {:.3}, {:.3}</td><td>{:.1}</td><td>{:.3}, {:.3}, {:.3}</td><td>{:.1}</td><td>{}</td></tr>",
            st.object,
            escape(&d.objects[st.object].noun),
            st.pick.x,
            st.pick.y,
            st.pick.z,
            st.pick.yaw.to_degrees(),
            st.place.x,
            st.place.y,
            st.place.z,
            st.place.yaw.to_degrees(),
            st.intermediate
        );
    }
    s.push_str("</table>");
}

/// The plan in a few lines for a terminal: each object's move, then the steps.
pub fn summary(p: &Parts) -> String {
    let mut s = format!("prompt: \"{}\"\n", p.prompted.prompt);
    let chosen = &p.selected.verdicts[p.selected.chosen];
    let _ = writeln!(
        s,
        "goal: candidate {} of batch {} (similarity {:.3}; {} of {} candidates passed)",
        p.selected.chosen,
        p.selected.attempt,
        chosen.score,
        p.selected
            .verdicts
            .iter()
            .filter(|v| v.rejected.is_none())
            .count(),
        match (p.selected.verdicts.len(), p.selected.candidates.of as usize) {
            (seen, of) if seen < of => format!("the first {seen} of {of}"),
            (seen, _) => seen.to_string(),
        }
    );
    for o in &p.plan.objects {
        let (i, g) = (o.initial_world, o.goal_world);
        let _ = writeln!(
            s,
            "  {:>2} {:<9} ({:.3}, {:.3}) m -> ({:.3}, {:.3}) m, turn {:+.0} deg{}",
            o.id,
            o.label,
            i.x,
            i.y,
            g.x,
            g.y,
            o.rotation.to_degrees(),
            if o.movable { "" } else { " (stationary)" }
        );
    }
    let _ = writeln!(
        s,
        "{} pick-and-place steps{}",
        p.plan.steps.len(),
        if p.plan.assumed_camera {
            "; world poses from the assumed default camera"
        } else {
            ""
        }
    );
    let o = &p.executed.outcome;
    let _ = writeln!(
        s,
        "arm ({}): {}/{} steps done in {:.1} s of motion{}",
        p.executed.backend,
        o.steps_done,
        o.steps,
        o.duration,
        match &o.abort {
            None => String::new(),
            Some(a) => format!("; {a}"),
        }
    );
    s
}

/// Writes `report.html`, `plan.json`, the chosen `goal.png` and `summary.txt` into `dir`.
/// A plan the arm would refuse (the bridge's own checks, default settings) is no result:
/// it is written as `plan.refused.json` for inspection, and the error names the step, its
/// object and the check.
pub fn write(dir: &Path, p: &Parts) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create `{}`: {e}", dir.display()))?;
    let checked = dallebot_bridge::plan::validate(
        p.plan.clone(),
        &dallebot_bridge::config::Config::default(),
    );
    let plan = serde_json::to_string_pretty(&p.plan).expect("a plan serialises");
    let (name, stale) = match checked {
        Ok(_) => ("plan.json", "plan.refused.json"),
        Err(_) => ("plan.refused.json", "plan.json"),
    };
    // A plan of an earlier run in the same folder must not pass for this run's.
    let stale = dir.join(stale);
    match std::fs::remove_file(&stale) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(format!("cannot remove `{}`: {e}", stale.display()));
        }
        _ => {}
    }
    let plan_path = dir.join(name);
    std::fs::write(&plan_path, plan)
        .map_err(|e| format!("cannot write `{}`: {e}", plan_path.display()))?;
    let (html, pictures) = document(p);
    let path = dir.join("report.html");
    std::fs::write(&path, html).map_err(|e| format!("cannot write `{}`: {e}", path.display()))?;
    let path = dir.join("goal.png");
    std::fs::write(&path, p.selected.goal())
        .map_err(|e| format!("cannot write `{}`: {e}", path.display()))?;
    // The arrangement the arm left, as a picture of its own (the rating study shows it).
    let path = dir.join("arranged.png");
    std::fs::write(&path, pictures.arranged)
        .map_err(|e| format!("cannot write `{}`: {e}", path.display()))?;
    let path = dir.join("summary.txt");
    std::fs::write(&path, summary(p))
        .map_err(|e| format!("cannot write `{}`: {e}", path.display()))?;
    checked.map(|_| ()).map_err(|r| {
        let object = r
            .step
            .and_then(|i| p.plan.steps.get(i))
            .map(|s| format!(" (object {} `{}`)", s.object, p.plan.label(s.object)))
            .unwrap_or_default();
        format!(
            "the arm would refuse this plan: {r}{object}; it is written to `{}` for inspection",
            plan_path.display()
        )
    })
}
