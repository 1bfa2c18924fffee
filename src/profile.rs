//! Where a run's time goes: every node's work, timed by the executor that ran it, as data.
//!
//! Each [`Span`] is one piece of a node's work: building its operator, or one reaction. The
//! executors keep them (in-process, node processes, and each machine's daemon, which hands
//! them to the coordinator), `dallebot run --profile` and `dallebot inspect --profile` print
//! them as a table, the report shows them as a timeline, and a recording keeps them as
//! metadata. No digest depends on them: timing is not content.

use dallebot_shm::Time;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant, SystemTime};

/// What a node was doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Work {
    /// Building its operator (loading models, preparing what every reaction uses).
    Build,
    /// Reaction `index` at logical time `time`.
    React { time: Time, index: u32 },
    /// The reactions beyond the first [`MAX_SPANS`] of a node, added up: a long run's
    /// timing stays bounded. The span starts where the first of them did.
    Rest { reactions: u32, longest_ns: u64 },
}

/// Spans kept one by one per node; the rest are added up in one [`Work::Rest`].
pub const MAX_SPANS: usize = 1000;

/// Adds `span` to a node's `spans`: one by one up to [`MAX_SPANS`], then into their rest.
pub fn keep(spans: &mut Vec<Span>, span: Span) {
    if spans.len() < MAX_SPANS {
        spans.push(span);
        return;
    }
    if spans.len() == MAX_SPANS {
        spans.push(Span {
            work: Work::Rest {
                reactions: 0,
                longest_ns: 0,
            },
            wall_ns: 0,
            cpu_ns: Some(0),
            ..span.clone()
        });
    }
    let rest = spans.last_mut().expect("the rest");
    if let Work::Rest {
        reactions,
        longest_ns,
    } = &mut rest.work
    {
        *reactions += 1;
        *longest_ns = (*longest_ns).max(span.wall_ns);
    }
    rest.wall_ns += span.wall_ns;
    rest.cpu_ns = rest.cpu_ns.zip(span.cpu_ns).map(|(a, b)| a + b);
}

/// One piece of a node's work.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Span {
    pub node: String,
    pub work: Work,
    /// Its start in nanoseconds since the Unix epoch, on the clock of the node's machine
    /// (monotonic within a process: see [`Clock`]).
    pub start_ns: u64,
    pub wall_ns: u64,
    /// CPU time of the node's own thread, where the platform gives it. Work the node hands
    /// to threads of its own is not in it: wall time beyond CPU time is waiting, for a
    /// service, for the node's helper threads, or for a core.
    pub cpu_ns: Option<u64>,
}

/// A process's clock for spans: the wall clock read once, advanced by the monotonic clock,
/// so that spans of one process never go back in time.
#[derive(Clone, Copy, Debug)]
pub struct Clock {
    epoch_ns: u64,
    base: Instant,
}

impl Default for Clock {
    fn default() -> Self {
        Clock::now()
    }
}

impl Clock {
    pub fn now() -> Clock {
        let epoch_ns = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        Clock {
            epoch_ns,
            base: Instant::now(),
        }
    }

    /// `at` (not before the clock was made) in nanoseconds since the Unix epoch.
    pub fn ns(&self, at: Instant) -> u64 {
        self.epoch_ns + at.saturating_duration_since(self.base).as_nanos() as u64
    }

    /// Times `f` as `work` of `node`.
    pub fn time<T>(&self, node: &str, work: Work, f: impl FnOnce() -> T) -> (T, Span) {
        let (start, cpu) = (Instant::now(), thread_cpu_ns());
        let out = f();
        let span = Span {
            node: node.to_owned(),
            work,
            start_ns: self.ns(start),
            wall_ns: start.elapsed().as_nanos() as u64,
            cpu_ns: cpu.zip(thread_cpu_ns()).map(|(a, b)| b.saturating_sub(a)),
        };
        (out, span)
    }
}

/// The CPU time this thread has used so far.
#[cfg(unix)]
fn thread_cpu_ns() -> Option<u64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec for the call to fill.
    let ok = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0;
    ok.then(|| ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
}

#[cfg(not(unix))]
fn thread_cpu_ns() -> Option<u64> {
    None
}

/// Whether `spans` can be the timing of `nodes`: only their names, and per node no more
/// than [`keep`] keeps (a build, [`MAX_SPANS`] reactions and their rest). A machine's
/// timing is checked so before the coordinator keeps it.
pub fn check_spans(spans: &[Span], nodes: &[&str]) -> Result<(), String> {
    // Builds, reactions and rests per node.
    let mut per_node: BTreeMap<&str, [usize; 3]> = BTreeMap::new();
    for s in spans {
        if !nodes.contains(&s.node.as_str()) {
            return Err(format!(
                "it times node `{}`, which does not run there",
                s.node
            ));
        }
        let (k, most, what) = match s.work {
            Work::Build => (0, 1, "build"),
            Work::React { .. } => (1, MAX_SPANS, "reactions"),
            Work::Rest { .. } => (2, 1, "rest"),
        };
        let n = &mut per_node.entry(&s.node).or_default()[k];
        *n += 1;
        if *n > most {
            return Err(format!(
                "it has more than {most} {what} of node `{}`",
                s.node
            ));
        }
    }
    Ok(())
}

/// A run's spans and when, on the coordinator's clock, the run started.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Profile {
    pub started_ns: u64,
    pub wall_ns: u64,
    /// In the order of their start.
    pub spans: Vec<Span>,
}

/// One node's totals.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeTotals {
    pub node: String,
    pub build_ns: u64,
    pub reactions: u32,
    pub react_ns: u64,
    pub longest_ns: u64,
    /// `None` when any of its spans had no CPU time.
    pub cpu_ns: Option<u64>,
}

impl NodeTotals {
    pub fn total_ns(&self) -> u64 {
        self.build_ns.saturating_add(self.react_ns)
    }
}

impl Profile {
    /// The profile of a run that started at `started` (on this process's clock) and ran for
    /// `wall`.
    pub fn new(started: Instant, wall: Duration, mut spans: Vec<Span>) -> Profile {
        spans.sort_by_key(|s| s.start_ns);
        let clock = Clock::now();
        Profile {
            started_ns: clock
                .epoch_ns
                .saturating_sub(clock.base.duration_since(started).as_nanos() as u64),
            wall_ns: wall.as_nanos() as u64,
            spans,
        }
    }

    /// Per node, in the order of their first reaction (nodes that never reacted last).
    pub fn totals(&self) -> Vec<NodeTotals> {
        let mut by_node: BTreeMap<&str, NodeTotals> = BTreeMap::new();
        let mut first_reaction: BTreeMap<&str, u64> = BTreeMap::new();
        for s in &self.spans {
            if let Work::React { .. } | Work::Rest { .. } = s.work {
                first_reaction.entry(&s.node).or_insert(s.start_ns);
            }
            let t = by_node.entry(&s.node).or_insert_with(|| NodeTotals {
                node: s.node.clone(),
                build_ns: 0,
                reactions: 0,
                react_ns: 0,
                longest_ns: 0,
                cpu_ns: Some(0),
            });
            // Saturating: a recording's timing is read from a file that may hold anything.
            match s.work {
                Work::Build => t.build_ns = t.build_ns.saturating_add(s.wall_ns),
                Work::React { .. } => {
                    t.reactions = t.reactions.saturating_add(1);
                    t.react_ns = t.react_ns.saturating_add(s.wall_ns);
                    t.longest_ns = t.longest_ns.max(s.wall_ns);
                }
                Work::Rest {
                    reactions,
                    longest_ns,
                } => {
                    t.reactions = t.reactions.saturating_add(reactions);
                    t.react_ns = t.react_ns.saturating_add(s.wall_ns);
                    t.longest_ns = t.longest_ns.max(longest_ns);
                }
            }
            t.cpu_ns = t.cpu_ns.zip(s.cpu_ns).map(|(a, b)| a.saturating_add(b));
        }
        let mut totals: Vec<NodeTotals> = by_node.into_values().collect();
        totals.sort_by_key(|t| {
            first_reaction
                .get(t.node.as_str())
                .copied()
                .unwrap_or(u64::MAX)
        });
        totals
    }

    /// The table `--profile` prints: per node its build, reactions, CPU and share of the
    /// run's wall time, then the sum against the wall time.
    pub fn table(&self) -> String {
        let ms = |ns: u64| format!("{:.1}", ns as f64 / 1e6);
        let wall = self.wall_ns.max(1) as f64;
        let totals = self.totals();
        let width = totals
            .iter()
            .map(|t| t.node.len())
            .max()
            .unwrap_or(4)
            .max(4);
        let mut out = format!(
            "{:width$}  {:>9}  {:>9}  {:>9}  {:>10}  {:>9}  {:>6}\n",
            "node", "build ms", "reactions", "react ms", "longest ms", "CPU ms", "share"
        );
        let mut sum: u64 = 0;
        for t in &totals {
            sum = sum.saturating_add(t.total_ns());
            out.push_str(&format!(
                "{:width$}  {:>9}  {:>9}  {:>9}  {:>10}  {:>9}  {:>5.1}%\n",
                t.node,
                ms(t.build_ns),
                t.reactions,
                ms(t.react_ns),
                ms(t.longest_ns),
                t.cpu_ns.map_or("-".into(), ms),
                100.0 * t.total_ns() as f64 / wall
            ));
        }
        out.push_str(&format!(
            "nodes' totals {} ms of the run's {} ms wall time ({:.1}%); CPU is the node's own thread",
            ms(sum),
            ms(self.wall_ns),
            100.0 * sum as f64 / wall
        ));
        out
    }

    /// The sum of every node's build and reaction time.
    pub fn busy_ns(&self) -> u64 {
        self.spans
            .iter()
            .fold(0, |sum, s| sum.saturating_add(s.wall_ns))
    }

    /// The run as a timeline: a row per node, a bar per span, coloured by node. The solid
    /// part of a bar is the node's CPU time, the pale rest is waiting (for a service, for
    /// the node's own threads, for a core); a build is outlined.
    pub fn timeline_svg(&self) -> String {
        use std::fmt::Write;
        let totals = self.totals();
        let (label_w, row_h, plot_w) = (110.0, 22.0, 760.0);
        let height = row_h * totals.len() as f64 + 34.0;
        let wall = self.wall_ns.max(1) as f64;
        let x = |ns: u64| label_w + plot_w * ns.saturating_sub(self.started_ns) as f64 / wall;
        let mut svg = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{}\" height=\"{height}\" font-family=\"sans-serif\" font-size=\"12\">",
            label_w + plot_w + 10.0
        );
        // Ticks at a round step, about eight over the run (and never more than about eight:
        // a recording's timing may claim any length).
        let step_ms = [
            1u64, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10_000, 60_000,
        ]
        .into_iter()
        .find(|s| wall / 1e6 / *s as f64 <= 8.0)
        .unwrap_or((wall / 1e6 / 8.0).ceil() as u64);
        let axis_y = row_h * totals.len() as f64 + 4.0;
        let mut t: u64 = 0;
        while t as f64 * 1e6 <= wall {
            let tx = label_w + plot_w * (t * 1_000_000) as f64 / wall;
            let _ = write!(
                svg,
                "<line x1=\"{tx:.1}\" y1=\"0\" x2=\"{tx:.1}\" y2=\"{axis_y}\" stroke=\"#ddd\"/><text x=\"{tx:.1}\" y=\"{}\" text-anchor=\"middle\">{t} ms</text>",
                axis_y + 14.0
            );
            t = t.saturating_add(step_ms);
        }
        for (row, node) in totals.iter().enumerate() {
            let y = row_h * row as f64;
            // Hues spread round the wheel by the golden angle: neighbours never look alike.
            let hue = (row as f64 * 137.508) % 360.0;
            let _ = write!(
                svg,
                "<text x=\"4\" y=\"{:.1}\">{}</text>",
                y + row_h * 0.68,
                escape(&node.node)
            );
            // The added-up rest of a long run has no place on a time axis.
            let drawn = |s: &&Span| s.node == node.node && !matches!(s.work, Work::Rest { .. });
            for s in self.spans.iter().filter(drawn) {
                let (x0, x1) = (x(s.start_ns), x(s.start_ns.saturating_add(s.wall_ns)));
                let width = (x1 - x0).max(1.0);
                let cpu = s.cpu_ns.map_or(width, |c| {
                    width * (c as f64 / s.wall_ns.max(1) as f64).min(1.0)
                });
                let what = match s.work {
                    Work::Build => "build".to_owned(),
                    Work::React { time, index } => format!("reaction {index} at t={time}"),
                    Work::Rest { .. } => unreachable!("not drawn"),
                };
                let outline = if s.work == Work::Build {
                    " stroke=\"#333\" stroke-dasharray=\"2 2\""
                } else {
                    ""
                };
                let _ = write!(
                    svg,
                    "<g><title>{}: {what}, {:.1} ms wall, CPU {}</title><rect x=\"{x0:.1}\" y=\"{:.1}\" width=\"{width:.1}\" height=\"{:.1}\" fill=\"hsl({hue:.0},60%,80%)\"{outline}/><rect x=\"{x0:.1}\" y=\"{:.1}\" width=\"{cpu:.1}\" height=\"{:.1}\" fill=\"hsl({hue:.0},60%,45%)\"/></g>",
                    escape(&node.node),
                    s.wall_ns as f64 / 1e6,
                    s.cpu_ns
                        .map_or("unknown".into(), |c| format!("{:.1} ms", c as f64 / 1e6)),
                    y + 3.0,
                    row_h - 6.0,
                    y + 3.0,
                    row_h - 6.0,
                );
            }
        }
        svg.push_str("</svg>");
        svg
    }
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Marks the timeline's section in a report, so that a report gets one however often it
/// is added.
const TIMELINE_START: &str = "<!-- dallebot timeline -->";
const TIMELINE_END: &str = "<!-- end of the dallebot timeline -->";

/// Puts `profile`'s timeline into the HTML report at `report` (written by the run's
/// `report` node, which cannot time the run it is part of), before `</body>` or in place of
/// the timeline put there before.
pub fn add_timeline(report: &Path, profile: &Profile) -> std::io::Result<()> {
    let html = std::fs::read_to_string(report)?;
    let section = format!(
        "{TIMELINE_START}<h2>Where the time went</h2><p>{:.0} ms in all. One row per node, one bar per reaction (a dashed outline: building the node); the solid part is the node's own CPU time, the pale rest waiting (for a generator service, for the node's threads, for a core). Hover a bar for its numbers; <code>dallebot inspect --profile</code> prints them.</p>{}{TIMELINE_END}",
        profile.wall_ns as f64 / 1e6,
        profile.timeline_svg()
    );
    let html = match (html.find(TIMELINE_START), html.find(TIMELINE_END)) {
        (Some(a), Some(b)) if a < b => {
            format!("{}{section}{}", &html[..a], &html[b + TIMELINE_END.len()..])
        }
        _ => match html.rfind("</body>") {
            Some(at) => format!("{}{section}{}", &html[..at], &html[at..]),
            None => format!("{html}{section}"),
        },
    };
    std::fs::write(report, html)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn span(node: &str, work: Work, start_ms: u64, wall_ms: u64, cpu_ms: Option<u64>) -> Span {
        Span {
            node: node.into(),
            work,
            start_ns: start_ms * 1_000_000,
            wall_ns: wall_ms * 1_000_000,
            cpu_ns: cpu_ms.map(|c| c * 1_000_000),
        }
    }

    fn react(index: u32) -> Work {
        Work::React {
            time: Time::ZERO,
            index,
        }
    }

    #[test]
    fn totals_add_each_nodes_build_and_reactions_in_the_order_asked() {
        let p = Profile::new(
            Instant::now(),
            Duration::from_millis(100),
            vec![
                span("b", react(0), 30, 20, Some(15)),
                span("a", Work::Build, 0, 10, Some(10)),
                span("a", react(0), 10, 5, Some(5)),
                span("b", react(1), 50, 40, None),
                span("a", react(1), 90, 10, Some(9)),
            ],
        );
        assert_eq!(p.spans[0].work, Work::Build, "sorted by start");
        let t = p.totals();
        assert_eq!(t[0].node, "a", "a reacted first");
        let t = [t[1].clone(), t[0].clone()];
        assert_eq!((t[0].reactions, t[0].react_ns), (2, 60_000_000));
        assert_eq!((t[0].longest_ns, t[0].cpu_ns), (40_000_000, None));
        assert_eq!((t[1].build_ns, t[1].react_ns), (10_000_000, 15_000_000));
        assert_eq!(t[1].cpu_ns, Some(24_000_000));
        assert_eq!(p.busy_ns(), 85_000_000);
        let table = p.table();
        assert!(table.lines().nth(1).unwrap().starts_with("a "), "{table}");
        assert!(
            table.ends_with("nodes' totals 85.0 ms of the run's 100.0 ms wall time (85.0%); CPU is the node's own thread"),
            "{table}"
        );
    }

    #[test]
    fn the_timeline_has_a_row_per_node_and_a_bar_per_span_and_is_put_in_the_report_once() {
        let started = Instant::now();
        let mut p = Profile::new(
            started,
            Duration::from_millis(100),
            vec![
                span("camera", Work::Build, 0, 2, Some(2)),
                span("camera", react(0), 2, 40, Some(40)),
                span("imagine <svc>", react(0), 42, 50, Some(5)),
            ],
        );
        p.started_ns = 0;
        let svg = p.timeline_svg();
        assert_eq!(svg.matches("<g>").count(), 3, "{svg}");
        assert!(svg.contains(">imagine &lt;svc&gt;</text>"), "{svg}");
        // The service's wait: a pale bar of 50 ms with a solid tenth.
        assert!(svg.contains("width=\"380.0\""), "{svg}");
        assert!(svg.contains("width=\"38.0\""), "{svg}");
        let dir = std::env::temp_dir().join(format!("dallebot-timeline-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let report = dir.join("report.html");
        std::fs::write(&report, "<html><body><h1>r</h1></body></html>").unwrap();
        add_timeline(&report, &p).unwrap();
        add_timeline(&report, &p).unwrap();
        let html = std::fs::read_to_string(&report).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(html.matches("<svg").count(), 1, "{html}");
        assert!(
            html.ends_with(&format!("{TIMELINE_END}</body></html>")),
            "{html}"
        );
    }

    #[test]
    fn a_long_runs_spans_are_bounded_and_still_add_up() {
        let mut spans = Vec::new();
        for k in 0..MAX_SPANS as u64 + 500 {
            keep(
                &mut spans,
                span("tick", react(k as u32), k, 1 + k % 3, Some(1)),
            );
        }
        assert_eq!(spans.len(), MAX_SPANS + 1);
        let p = Profile::new(Instant::now(), Duration::from_secs(2), spans);
        let t = &p.totals()[0];
        assert_eq!(t.reactions, MAX_SPANS as u32 + 500);
        let wall: u64 = (0..MAX_SPANS as u64 + 500)
            .map(|k| (1 + k % 3) * 1_000_000)
            .sum();
        assert_eq!((t.react_ns, t.longest_ns), (wall, 3_000_000));
        assert_eq!(t.cpu_ns, Some((MAX_SPANS as u64 + 500) * 1_000_000));
        assert_eq!(p.timeline_svg().matches("<g>").count(), MAX_SPANS);
    }

    #[test]
    fn a_machines_timing_names_only_its_nodes_and_is_bounded() {
        let spans = vec![
            span("camera", Work::Build, 0, 1, None),
            span("camera", react(0), 1, 1, None),
        ];
        assert_eq!(check_spans(&spans, &["camera", "arm"]), Ok(()));
        assert_eq!(
            check_spans(&spans, &["arm"]),
            Err("it times node `camera`, which does not run there".into())
        );
        let flood: Vec<Span> = (0..MAX_SPANS as u64 + 3)
            .map(|k| span("arm", react(k as u32), k, 1, None))
            .collect();
        assert!(
            check_spans(&flood, &["arm"])
                .unwrap_err()
                .contains("more than 1000 reactions")
        );
    }

    #[test]
    fn timing_read_from_a_file_claiming_anything_is_drawn_and_added_up_within_bounds() {
        let huge = Span {
            node: "n".into(),
            work: Work::Rest {
                reactions: u32::MAX,
                longest_ns: u64::MAX,
            },
            start_ns: u64::MAX,
            wall_ns: u64::MAX,
            cpu_ns: Some(u64::MAX),
        };
        let p = Profile {
            started_ns: 0,
            wall_ns: u64::MAX,
            spans: vec![huge.clone(), huge, span("n", react(0), 0, 1, Some(1))],
        };
        let t = &p.totals()[0];
        assert_eq!(
            (t.reactions, t.react_ns, t.cpu_ns),
            (u32::MAX, u64::MAX, Some(u64::MAX))
        );
        assert!(p.table().contains("nodes' totals"));
        let ticks = p.timeline_svg().matches("<line").count();
        assert!((1..=10).contains(&ticks), "{ticks} ticks");
    }

    #[test]
    fn a_span_times_its_work_and_its_threads_cpu() {
        let clock = Clock::now();
        // Busy until the thread has used 15 ms of CPU (however busy the machine is).
        let (spun, s) = clock.time("n", Work::Build, || {
            let start = Instant::now();
            let first = thread_cpu_ns();
            let mut x = 0u64;
            while start.elapsed() < Duration::from_secs(10) {
                x = x.wrapping_add(std::hint::black_box(1));
                match (first, thread_cpu_ns()) {
                    (Some(a), Some(b)) if b - a >= 15_000_000 => break,
                    (None, _) if start.elapsed() >= Duration::from_millis(20) => break,
                    _ => {}
                }
            }
            x
        });
        assert!(spun > 0);
        let (_, slept) = clock.time("n", react(0), || {
            std::thread::sleep(Duration::from_millis(20))
        });
        assert!(slept.wall_ns >= 20_000_000, "{slept:?}");
        assert!(
            slept.start_ns >= s.start_ns + s.wall_ns,
            "monotonic: {s:?} {slept:?}"
        );
        if cfg!(unix) {
            let cpu = s.cpu_ns.unwrap();
            assert!(cpu >= 15_000_000 && s.wall_ns >= cpu, "busy: {s:?}");
            assert!(slept.cpu_ns.unwrap() < 10_000_000, "asleep: {slept:?}");
        }
    }
}
