//! The realtime loop allocates nothing: a counting global allocator watches every call of
//! the motion generator over more than 10,000 cycles (moving, gripping, releasing, a lost
//! period, braking after a lost heartbeat). The Ruckig binding is C++, whose `new` the
//! global allocator does not see: this test binary also interposes C's malloc, calloc and
//! realloc (forwarding to glibc's), which libstdc++'s `operator new` calls.

use dallebot_bridge::config::Config;
use dallebot_bridge::motion::{CycleInput, MotionGenerator};
use dallebot_bridge::otg::{Limits, Otg};
use dallebot_bridge::plan::validate;
use dallebot_bridge::sample::random_plan;
use dallebot_bridge::waypoints::expand;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    // Only this thread's watched calls count (the test harness and the other test allocate
    // too, on their threads).
    static WATCHING: Cell<bool> = const { Cell::new(false) };
    static RUST_ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
    static C_ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// Counts one allocation in `counter` if this thread is watching.
fn count(counter: &'static std::thread::LocalKey<Cell<u64>>) {
    // try_with: an allocation may come while a thread's locals are being torn down.
    if WATCHING.try_with(|w| w.get()).unwrap_or(false) {
        let _ = counter.try_with(|c| c.set(c.get() + 1));
    }
}

fn counted() -> (u64, u64) {
    (
        RUST_ALLOCATIONS.with(|c| c.get()),
        C_ALLOCATIONS.with(|c| c.get()),
    )
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(&RUST_ALLOCATIONS);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        count(&RUST_ALLOCATIONS);
        unsafe { System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

unsafe extern "C" {
    fn __libc_malloc(size: usize) -> *mut std::ffi::c_void;
    fn __libc_calloc(n: usize, size: usize) -> *mut std::ffi::c_void;
    fn __libc_realloc(p: *mut std::ffi::c_void, size: usize) -> *mut std::ffi::c_void;
}

/// # Safety
/// C's `malloc` contract; forwarded to glibc's.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn malloc(size: usize) -> *mut std::ffi::c_void {
    count(&C_ALLOCATIONS);
    unsafe { __libc_malloc(size) }
}

/// # Safety
/// C's `calloc` contract; forwarded to glibc's.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calloc(n: usize, size: usize) -> *mut std::ffi::c_void {
    count(&C_ALLOCATIONS);
    unsafe { __libc_calloc(n, size) }
}

/// # Safety
/// C's `realloc` contract; forwarded to glibc's.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn realloc(p: *mut std::ffi::c_void, size: usize) -> *mut std::ffi::c_void {
    count(&C_ALLOCATIONS);
    unsafe { __libc_realloc(p, size) }
}

/// Runs a generator against an ideal arm (measured = commanded, vacuum when suction is on),
/// counting allocations inside `cycle` only. Returns (cycles, Rust and C allocations).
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
    let before = counted();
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
    let after = counted();
    (
        generator.cycles(),
        (after.0 - before.0) + (after.1 - before.1),
    )
}

#[test]
fn the_generator_allocates_nothing_in_ten_thousand_cycles() {
    let (cycles, allocations) = run(3, None);
    assert!(cycles > 10_000, "{cycles}");
    assert_eq!(allocations, 0);
    let (braking, allocations) = run(4, Some(6_000));
    assert!(braking > 6_000, "{braking}");
    assert_eq!(allocations, 0);
    // The figure (shown with --nocapture).
    println!("{cycles} + {braking} cycles in the realtime loop: 0 Rust, 0 C/C++ allocations");
}

#[test]
fn the_counters_see_rust_and_cpp_allocations() {
    // The check above would pass trivially if the counters did not count.
    let before = counted();
    WATCHING.with(|w| w.set(true));
    let v = std::hint::black_box(vec![1u8; 64]);
    WATCHING.with(|w| w.set(false));
    drop(v);
    let after = counted();
    assert_eq!(after.0 - before.0, 1);
    // A Rust allocation reaches malloc too; building a Ruckig instance adds C++ `new`s.
    let rust_via_malloc = after.1 - before.1;
    WATCHING.with(|w| w.set(true));
    let otg = std::hint::black_box(Otg::new(0.001, &Limits::default()));
    WATCHING.with(|w| w.set(false));
    drop(otg);
    let c_only = counted().1 - after.1;
    assert!(
        c_only >= 1 && rust_via_malloc >= 1,
        "{c_only} {rust_via_malloc}"
    );
    assert_eq!(
        counted().0,
        after.0,
        "the Ruckig instance is C++'s, not Rust's"
    );
}
