//! libfranka for the arm bridge: bindgen bindings of a C shim (shim/) over libfranka's C++
//! API, and a safe wrapper: `Robot` (Robot::control with a CartesianPose callback,
//! readOnce, automaticErrorRecovery) and `VacuumGripper`. Every libfranka exception arrives
//! as an `Error` with its kind and message. Built against an installed libfranka with the
//! `libfranka` feature, otherwise against a stand-in whose plant tests install (`standin`).
//!
//! It depends on no other dallebot crate and must not: it is the robot's API, nothing more.

use std::ffi::{CStr, CString, c_int, c_void};
use std::ptr::NonNull;

#[allow(
    non_camel_case_types,
    non_upper_case_globals,
    non_snake_case,
    dead_code
)]
mod sys {
    include!(concat!(env!("OUT_DIR"), "/bindings.rs"));
}

/// Which libfranka exception ended a call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorKind {
    /// ControlException: a reflex, or a command the robot refused.
    Control,
    Network,
    Command,
    /// RealtimeException: realtime scheduling was enforced but is not available.
    Realtime,
    InvalidOperation,
    Other,
    /// The motion callback asked to abort (or panicked).
    Callback,
}

#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("libfranka {kind:?} error: {message}")]
pub struct Error {
    pub kind: ErrorKind,
    pub message: String,
}

fn check(code: c_int, error: &sys::dbt_franka_error) -> Result<(), Error> {
    let kind = match code as u32 {
        sys::dbt_franka_code_DBT_FRANKA_OK => return Ok(()),
        sys::dbt_franka_code_DBT_FRANKA_CONTROL => ErrorKind::Control,
        sys::dbt_franka_code_DBT_FRANKA_NETWORK => ErrorKind::Network,
        sys::dbt_franka_code_DBT_FRANKA_COMMAND => ErrorKind::Command,
        sys::dbt_franka_code_DBT_FRANKA_REALTIME => ErrorKind::Realtime,
        sys::dbt_franka_code_DBT_FRANKA_INVALID_OPERATION => ErrorKind::InvalidOperation,
        sys::dbt_franka_code_DBT_FRANKA_CALLBACK => ErrorKind::Callback,
        _ => ErrorKind::Other,
    };
    let bytes: Vec<u8> = error.message.iter().map(|&c| c as u8).collect();
    let message = CStr::from_bytes_until_nul(&bytes)
        .map(|m| m.to_string_lossy().into_owned())
        .unwrap_or_else(|_| String::from_utf8_lossy(&bytes).into_owned());
    Err(Error { kind, message })
}

fn address(address: &str) -> Result<CString, Error> {
    CString::new(address).map_err(|_| Error {
        kind: ErrorKind::Other,
        message: format!("the address {address:?} contains a NUL byte"),
    })
}

/// The RobotState fields the bridge uses: poses are column-major 4x4 in the base frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State {
    /// Measured end-effector pose.
    pub o_t_ee: [f64; 16],
    /// Last commanded end-effector pose.
    pub o_t_ee_c: [f64; 16],
    /// Time since the robot started, seconds.
    pub time: f64,
}

impl From<&sys::dbt_franka_state> for State {
    fn from(s: &sys::dbt_franka_state) -> State {
        State {
            o_t_ee: s.O_T_EE,
            o_t_ee_c: s.O_T_EE_c,
            time: s.time_s,
        }
    }
}

/// What the motion callback wants after this cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Control {
    Continue,
    /// The command is the last one (franka::MotionFinished).
    Finished,
    /// Stop the motion now with an error (libfranka stops the robot).
    Abort,
}

/// A connection to a Panda's controller.
pub struct Robot(NonNull<sys::dbt_franka_robot>);

// The connection is used from one thread at a time; libfranka's Robot has no thread affinity.
unsafe impl Send for Robot {}

impl Robot {
    /// Connects; with `enforce_realtime`, libfranka refuses to run without realtime
    /// scheduling (RealtimeConfig::kEnforce).
    pub fn connect(franka_address: &str, enforce_realtime: bool) -> Result<Robot, Error> {
        let address = address(franka_address)?;
        let mut error = sys::dbt_franka_error::default();
        // SAFETY: valid C string and error out-pointer for the call's duration.
        let robot = unsafe {
            sys::dbt_franka_robot_connect(address.as_ptr(), enforce_realtime.into(), &mut error)
        };
        match NonNull::new(robot) {
            Some(r) => Ok(Robot(r)),
            None => Err(check(error.code, &error).err().unwrap_or(Error {
                kind: ErrorKind::Other,
                message: "connecting failed".into(),
            })),
        }
    }

    pub fn read_once(&mut self) -> Result<State, Error> {
        let mut state = sys::dbt_franka_state::default();
        let mut error = sys::dbt_franka_error::default();
        // SAFETY: self.0 is a live robot; out-pointers are valid.
        let code =
            unsafe { sys::dbt_franka_robot_read_once(self.0.as_ptr(), &mut state, &mut error) };
        check(code, &error)?;
        Ok(State::from(&state))
    }

    /// Robot::control with a CartesianPose motion generator: `callback(state, period_s,
    /// command)` runs once per control period (period 0 on the first call) and writes the
    /// command, preset to the last commanded pose. Returns when the motion finished or an
    /// exception ended it.
    pub fn control_cartesian<F>(&mut self, mut callback: F) -> Result<(), Error>
    where
        F: FnMut(&State, f64, &mut [f64; 16]) -> Control,
    {
        let mut error = sys::dbt_franka_error::default();
        let context = &mut callback as *mut F as *mut c_void;
        // SAFETY: the trampoline's context is `callback`, alive until control returns.
        let code = unsafe {
            sys::dbt_franka_robot_control_cartesian(
                self.0.as_ptr(),
                Some(trampoline::<F>),
                context,
                &mut error,
            )
        };
        check(code, &error)
    }

    pub fn automatic_error_recovery(&mut self) -> Result<(), Error> {
        let mut error = sys::dbt_franka_error::default();
        // SAFETY: self.0 is a live robot.
        let code =
            unsafe { sys::dbt_franka_robot_automatic_error_recovery(self.0.as_ptr(), &mut error) };
        check(code, &error)
    }
}

impl Drop for Robot {
    fn drop(&mut self) {
        // SAFETY: created by dbt_franka_robot_connect, freed once.
        unsafe { sys::dbt_franka_robot_free(self.0.as_ptr()) }
    }
}

/// Calls the Rust callback from libfranka's loop; a panic becomes an abort, never an unwind
/// across the C++ frames.
unsafe extern "C" fn trampoline<F>(
    context: *mut c_void,
    state: *const sys::dbt_franka_state,
    period_s: f64,
    command: *mut f64,
) -> c_int
where
    F: FnMut(&State, f64, &mut [f64; 16]) -> Control,
{
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        // SAFETY: the shim passes the context given to control, a valid state and a
        // 16-element command buffer.
        let (callback, state, command) = unsafe {
            (
                &mut *(context as *mut F),
                &*state,
                &mut *(command as *mut [f64; 16]),
            )
        };
        callback(&State::from(state), period_s, command)
    }));
    match run {
        Ok(Control::Continue) => 0,
        Ok(Control::Finished) => 1,
        Ok(Control::Abort) | Err(_) => -1,
    }
}

/// The state of the vacuum gripper.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VacuumState {
    pub in_control_range: bool,
    pub part_present: bool,
    pub part_detached: bool,
    pub vacuum_mbar: u16,
}

/// Franka's vacuum gripper. Its calls block (TCP): use it from its own thread, never from
/// the realtime loop.
pub struct VacuumGripper(NonNull<sys::dbt_franka_vacuum>);

unsafe impl Send for VacuumGripper {}

impl VacuumGripper {
    pub fn connect(franka_address: &str) -> Result<VacuumGripper, Error> {
        let address = address(franka_address)?;
        let mut error = sys::dbt_franka_error::default();
        // SAFETY: valid C string and error out-pointer.
        let g = unsafe { sys::dbt_franka_vacuum_connect(address.as_ptr(), &mut error) };
        match NonNull::new(g) {
            Some(g) => Ok(VacuumGripper(g)),
            None => Err(check(error.code, &error).err().unwrap_or(Error {
                kind: ErrorKind::Other,
                message: "connecting to the vacuum gripper failed".into(),
            })),
        }
    }

    /// Sucks at `level` until vacuum or the timeout: true when a part is held.
    pub fn grip(&mut self, level: u8, timeout_ms: u32) -> Result<bool, Error> {
        let mut held: c_int = 0;
        let mut error = sys::dbt_franka_error::default();
        // SAFETY: live gripper, valid out-pointers.
        let code = unsafe {
            sys::dbt_franka_vacuum_grip(self.0.as_ptr(), level, timeout_ms, &mut held, &mut error)
        };
        check(code, &error)?;
        Ok(held != 0)
    }

    pub fn drop_off(&mut self, timeout_ms: u32) -> Result<(), Error> {
        let mut error = sys::dbt_franka_error::default();
        // SAFETY: live gripper.
        let code =
            unsafe { sys::dbt_franka_vacuum_drop_off(self.0.as_ptr(), timeout_ms, &mut error) };
        check(code, &error)
    }

    pub fn stop(&mut self) -> Result<(), Error> {
        let mut error = sys::dbt_franka_error::default();
        // SAFETY: live gripper.
        let code = unsafe { sys::dbt_franka_vacuum_stop(self.0.as_ptr(), &mut error) };
        check(code, &error)
    }

    pub fn read_once(&mut self) -> Result<VacuumState, Error> {
        let mut s = sys::dbt_franka_vacuum_state::default();
        let mut error = sys::dbt_franka_error::default();
        // SAFETY: live gripper, valid out-pointers.
        let code = unsafe { sys::dbt_franka_vacuum_read_once(self.0.as_ptr(), &mut s, &mut error) };
        check(code, &error)?;
        Ok(VacuumState {
            in_control_range: s.in_control_range != 0,
            part_present: s.part_present != 0,
            part_detached: s.part_detached != 0,
            vacuum_mbar: s.vacuum_mbar,
        })
    }
}

impl Drop for VacuumGripper {
    fn drop(&mut self) {
        // SAFETY: created by dbt_franka_vacuum_connect, freed once.
        unsafe { sys::dbt_franka_vacuum_free(self.0.as_ptr()) }
    }
}

#[cfg(not(feature = "libfranka"))]
pub mod standin;
