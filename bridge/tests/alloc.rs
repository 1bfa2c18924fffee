//! The realtime loop allocates nothing: a counting global allocator watches every call of
//! the motion generator over more than 10,000 cycles (moving, gripping, releasing, a lost
//! period, braking after a lost heartbeat).

use dallebot_bridge::config::Config;
use dallebot_bridge::motion::{CycleInput, MotionGenerator};
use dallebot_bridge::plan::validate;
use dallebot_bridge::sample::random_plan;
use dallebot_bridge::waypoints::expand;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    // Only this thread's calls into the generator count (the test harness allocates too).
    static WATCHING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if WATCHING.with(|w| w.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        if WATCHING.with(|w| w.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs a generator against an ideal arm (measured = commanded, vacuum when suction is on),
/// counting allocations inside `cycle` only. Returns (cycles, allocations).
fn run(seed: u64, heartbeat_stops_at: Option<u64>) -> (u64, u64) {
    let config = Config::default();
    // A plan of at least five steps: well over 10,000 cycles.
    let plan = (seed..)
        .map(|s| random_plan(s, 6, &config))
        .find(|p| p.steps.len() >= 5)
        .unwrap();
    let plan = validate(plan, &config).unwrap();
    let waypoints = expand(&plan, &config);
    let (mut generator, mut handles) =
        MotionGenerator::new(&config, waypoints.len(), 4 * waypoints.len());
    for w in &waypoints {
        handles.waypoints.push(*w).unwrap();
    }
    let mut input = CycleInput {
        measured: config.home,
        commanded: config.home,
        ..CycleInput::default()
    };
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let mut calls = 0u64;
    loop {
        WATCHING.with(|w| w.set(true));
        let out = generator.cycle(&input);
        WATCHING.with(|w| w.set(false));
        calls += 1;
        input.measured = out.command;
        input.commanded = out.command;
        input.vacuum = out.suction;
        // Every 997th period is lost: the generator extrapolates over two.
        input.periods = if calls.is_multiple_of(997) { 2 } else { 1 };
        if heartbeat_stops_at.is_none_or(|at| calls < at) {
            input.heartbeat = calls / 10;
        }
        if out.finished {
            break;
        }
        assert!(calls < 1_000_000);
    }
    while handles.events.pop().is_ok() {}
    (
        generator.cycles(),
        ALLOCATIONS.load(Ordering::Relaxed) - before,
    )
}

#[test]
fn the_generator_allocates_nothing_in_ten_thousand_cycles() {
    let (cycles, allocations) = run(3, None);
    assert!(cycles > 10_000, "{cycles}");
    assert_eq!(allocations, 0);
    let (cycles, allocations) = run(4, Some(6_000));
    assert!(cycles > 6_000, "{cycles}");
    assert_eq!(allocations, 0);
}

#[test]
fn the_counter_sees_an_allocation() {
    // The check above would pass trivially if the allocator did not count.
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    WATCHING.with(|w| w.set(true));
    let v = std::hint::black_box(vec![1u8; 64]);
    WATCHING.with(|w| w.set(false));
    drop(v);
    assert_eq!(ALLOCATIONS.load(Ordering::Relaxed) - before, 1);
}
