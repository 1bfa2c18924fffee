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
use std::time::{Duration, Instant, SystemTime};

/// What a node was doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Work {
    /// Building its operator (loading models, preparing what every reaction uses).
    Build,
    /// Reaction `index` at logical time `time`.
    React { time: Time, index: u32 },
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
        self.build_ns + self.react_ns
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

    /// Per node, in `order` (node ids; nodes without spans are left out).
    pub fn totals(&self, order: &[&str]) -> Vec<NodeTotals> {
        let mut by_node: BTreeMap<&str, NodeTotals> = BTreeMap::new();
        for s in &self.spans {
            let t = by_node.entry(&s.node).or_insert_with(|| NodeTotals {
                node: s.node.clone(),
                build_ns: 0,
                reactions: 0,
                react_ns: 0,
                longest_ns: 0,
                cpu_ns: Some(0),
            });
            match s.work {
                Work::Build => t.build_ns += s.wall_ns,
                Work::React { .. } => {
                    t.reactions += 1;
                    t.react_ns += s.wall_ns;
                    t.longest_ns = t.longest_ns.max(s.wall_ns);
                }
            }
            t.cpu_ns = t.cpu_ns.zip(s.cpu_ns).map(|(a, b)| a + b);
        }
        let mut totals: Vec<NodeTotals> =
            order.iter().filter_map(|id| by_node.remove(id)).collect();
        totals.extend(by_node.into_values());
        totals
    }

    /// The table `--profile` prints: per node its build, reactions, CPU and share of the
    /// run's wall time, then the sum against the wall time.
    pub fn table(&self, order: &[&str]) -> String {
        let ms = |ns: u64| format!("{:.1}", ns as f64 / 1e6);
        let wall = self.wall_ns.max(1) as f64;
        let totals = self.totals(order);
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
        let mut sum = 0;
        for t in &totals {
            sum += t.total_ns();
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
        self.spans.iter().map(|s| s.wall_ns).sum()
    }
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
        let t = p.totals(&["b", "a"]);
        assert_eq!(t[0].node, "b");
        assert_eq!((t[0].reactions, t[0].react_ns), (2, 60_000_000));
        assert_eq!((t[0].longest_ns, t[0].cpu_ns), (40_000_000, None));
        assert_eq!((t[1].build_ns, t[1].react_ns), (10_000_000, 15_000_000));
        assert_eq!(t[1].cpu_ns, Some(24_000_000));
        assert_eq!(p.busy_ns(), 85_000_000);
        let table = p.table(&["a", "b"]);
        assert!(table.lines().nth(1).unwrap().starts_with("a "), "{table}");
        assert!(
            table.ends_with("nodes' totals 85.0 ms of the run's 100.0 ms wall time (85.0%); CPU is the node's own thread"),
            "{table}"
        );
    }

    #[test]
    fn a_span_times_its_work_and_its_threads_cpu() {
        let clock = Clock::now();
        let (sum, s) = clock.time("n", Work::Build, || {
            // Busy for a few milliseconds: the CPU time must see it.
            let start = Instant::now();
            let mut x = 0u64;
            while start.elapsed() < Duration::from_millis(20) {
                x = x.wrapping_add(std::hint::black_box(1));
            }
            x
        });
        assert!(sum > 0);
        assert!(s.wall_ns >= 20_000_000, "{s:?}");
        let (_, slept) = clock.time("n", react(0), || {
            std::thread::sleep(Duration::from_millis(20))
        });
        assert!(
            slept.start_ns >= s.start_ns + s.wall_ns,
            "monotonic: {s:?} {slept:?}"
        );
        if cfg!(unix) {
            assert!(s.cpu_ns.unwrap() >= 10_000_000, "busy: {s:?}");
            assert!(slept.cpu_ns.unwrap() < 10_000_000, "asleep: {slept:?}");
        }
    }
}
