//! The stand-in's plant: a simulator (the tests use dallebot's simulated Panda) installed
//! behind the stand-in libfranka, so that the shim, bindings and wrapper run for real.
//! One plant at a time: `install` holds a process-wide lock until the guard drops, and
//! dropping the guard waits until no stand-in call is using the plant.

use super::sys;
use std::ffi::{c_char, c_int, c_void};
use std::sync::{Arc, Mutex, MutexGuard};

/// What the robot and its vacuum gripper do.
pub trait Plant: Send + Sync {
    /// The end-effector pose now (column-major).
    fn read_pose(&self) -> [f64; 16];
    /// One control cycle: Ok(milliseconds to the next cycle), or the robot's refusal.
    fn command(&self, pose: &[f64; 16], finished: bool) -> Result<u64, String>;
    /// automaticErrorRecovery; false when it fails.
    fn recover(&self) -> bool;
    fn suction(&self, on: bool);
    fn vacuum(&self) -> bool;
}

static SLOT: Mutex<()> = Mutex::new(());

/// The plant stays installed while this lives.
pub struct Installed {
    _context: Box<Arc<dyn Plant>>,
    _slot: MutexGuard<'static, ()>,
}

impl Drop for Installed {
    fn drop(&mut self) {
        // SAFETY: NULL uninstalls; the context outlives the call.
        unsafe { sys::dbt_standin_install(std::ptr::null()) }
    }
}

/// Installs `plant` behind the stand-in libfranka.
pub fn install(plant: Arc<dyn Plant>) -> Installed {
    let slot = SLOT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let context = Box::new(plant);
    let table = sys::dbt_standin_plant {
        context: &*context as *const Arc<dyn Plant> as *mut c_void,
        read_pose: Some(read_pose),
        command: Some(command),
        recover: Some(recover),
        suction: Some(suction),
        vacuum: Some(vacuum),
    };
    // SAFETY: the table is copied; the context lives in the guard until uninstalled.
    unsafe { sys::dbt_standin_install(&table) };
    Installed {
        _context: context,
        _slot: slot,
    }
}

fn plant<'a>(context: *mut c_void) -> &'a dyn Plant {
    // SAFETY: the context is the Arc installed above, alive while installed.
    unsafe { &**(context as *const Arc<dyn Plant>) }
}

unsafe extern "C" fn read_pose(context: *mut c_void, pose: *mut f64) {
    let p = plant(context).read_pose();
    // SAFETY: the stand-in passes a 16-element buffer.
    unsafe { std::ptr::copy_nonoverlapping(p.as_ptr(), pose, 16) };
}

unsafe extern "C" fn command(
    context: *mut c_void,
    pose: *const f64,
    finished: c_int,
    next_period_ms: *mut u64,
    message: *mut c_char,
    message_len: usize,
) -> c_int {
    // SAFETY: the stand-in passes a 16-element pose and valid out-pointers.
    let pose = unsafe { &*(pose as *const [f64; 16]) };
    match plant(context).command(pose, finished != 0) {
        Ok(next) => {
            unsafe { *next_period_ms = next };
            0
        }
        Err(_) if message_len == 0 => 1,
        Err(text) => {
            let n = text.len().min(message_len - 1);
            unsafe {
                std::ptr::copy_nonoverlapping(text.as_ptr() as *const c_char, message, n);
                *message.add(n) = 0;
            }
            1
        }
    }
}

unsafe extern "C" fn recover(context: *mut c_void) -> c_int {
    if plant(context).recover() { 0 } else { 1 }
}

unsafe extern "C" fn suction(context: *mut c_void, on: c_int) {
    plant(context).suction(on != 0);
}

unsafe extern "C" fn vacuum(context: *mut c_void) -> c_int {
    plant(context).vacuum().into()
}
