//! Per-cycle compute of the realtime loop (Ruckig update, watchdog and continuity checks),
//! against the `ruckig` crate's own Rust API following the same waypoints (the baseline,
//! measured in the same run). Also prints p50/p99/max of single cycles over a whole plan.

use criterion::{Criterion, criterion_group, criterion_main};
use dallebot_bridge::config::Config;
use dallebot_bridge::limits::CYCLE;
use dallebot_bridge::motion::{CycleInput, MotionGenerator};
use dallebot_bridge::plan::validate;
use dallebot_bridge::sample::random_plan;
use dallebot_bridge::stats::Histogram;
use dallebot_bridge::waypoints::{Waypoint, expand};
use std::time::{Duration, Instant};

fn waypoints(config: &Config) -> Vec<Waypoint> {
    let plan = (0..)
        .map(|s| random_plan(s, 6, config))
        .find(|p| p.steps.len() >= 5)
        .unwrap();
    expand(&validate(plan, config).unwrap(), config)
}

/// The bridge's generator over the plan against an ideal arm; calls `each` with the time of
/// every cycle, until `budget` cycles were timed.
fn ours(config: &Config, plan: &[Waypoint], budget: u64, mut each: impl FnMut(Duration)) {
    let mut timed = 0;
    while timed < budget {
        let (mut generator, mut handles) = MotionGenerator::new(config, plan.len(), 8 * plan.len());
        for w in plan {
            handles.waypoints.push(*w).unwrap();
        }
        let mut input = CycleInput {
            measured: config.home,
            commanded: config.home,
            ..CycleInput::default()
        };
        let mut calls = 0u64;
        while timed < budget {
            let t0 = Instant::now();
            let out = std::hint::black_box(generator.cycle(&input));
            each(t0.elapsed());
            timed += 1;
            calls += 1;
            input = CycleInput {
                measured: out.command,
                commanded: out.command,
                periods: 1,
                vacuum: out.suction,
                heartbeat: calls / 10,
                stop: false,
            };
            while handles.events.pop().is_ok() {}
            if out.finished {
                break;
            }
        }
    }
}

/// The `ruckig` crate's API through the same waypoints (no suction waits, no checks).
fn baseline(config: &Config, plan: &[Waypoint], budget: u64, mut each: impl FnMut(Duration)) {
    let limits = config.limits().per_axis();
    let mut timed = 0;
    while timed < budget {
        let mut otg = ruckig::Ruckig::new_direct(4, CYCLE);
        let mut input = ruckig::InputParameter::new(4);
        let mut output = ruckig::OutputParameter::new_direct(4);
        input.current_position = config.home.to_vec();
        input.max_velocity = limits.max_velocity.to_vec();
        input.max_acceleration = limits.max_acceleration.to_vec();
        input.max_jerk = limits.max_jerk.to_vec();
        for w in plan {
            input.target_position = w.target.to_vec();
            input.target_velocity = w.velocity.to_vec();
            loop {
                let t0 = Instant::now();
                let result = std::hint::black_box(otg.update(&mut input, &mut output));
                output.pass_to_input(&mut input);
                each(t0.elapsed());
                timed += 1;
                if result != ruckig::Result::Working || timed >= budget {
                    break;
                }
            }
            if timed >= budget {
                break;
            }
        }
    }
}

fn cycle(c: &mut Criterion) {
    // Releases take one cycle, and the ideal arm has vacuum at once, so that nearly every
    // cycle of both loops is a cycle of motion.
    let config = Config {
        release_time: 0.001,
        ..Config::default()
    };
    let plan = waypoints(&config);

    // Single cycles over whole plans: the figure the 1 ms budget is about.
    let figure = |name: &str, h: &Histogram| {
        let s = h.summary();
        println!(
            "{name}: per cycle p50 {:.0} us, p99 {:.0} us, max {:.1} us over {} cycles",
            s.p50_us, s.p99_us, s.max_us, s.count
        );
    };
    let mut h = Histogram::default();
    ours(&config, &plan, 200_000, |d| h.record(d.as_nanos() as u64));
    figure("bridge", &h);
    let mut h = Histogram::default();
    baseline(&config, &plan, 200_000, |d| h.record(d.as_nanos() as u64));
    figure("ruckig crate", &h);

    let mut group = c.benchmark_group("cycle");
    group.bench_function("bridge", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            ours(&config, &plan, iters, |d| total += d);
            total
        })
    });
    group.bench_function("ruckig crate (baseline)", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            baseline(&config, &plan, iters, |d| total += d);
            total
        })
    });
    group.finish();
}

criterion_group!(benches, cycle);
criterion_main!(benches);
