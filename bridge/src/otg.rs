//! The online trajectory generator of the realtime loop: Ruckig over four degrees of freedom
//! (x, y, z in metres, yaw in radians), through a binding whose buffers are all fixed-size.

// The C++ library is built and linked by the `ruckig` crate; only its headers are used here.
use ruckig as _;

pub use ffi::{Kinematic, Limits};

/// The degrees of freedom: x, y, z, yaw.
pub const DOFS: usize = 4;

#[cxx::bridge(namespace = "dallebot")]
mod ffi {
    /// A kinematic state (or target) of the four degrees of freedom.
    #[derive(Clone, Copy, Debug, Default, PartialEq)]
    struct Kinematic {
        position: [f64; 4],
        velocity: [f64; 4],
        acceleration: [f64; 4],
        jerk: [f64; 4],
    }

    /// Per-degree-of-freedom limits.
    #[derive(Clone, Copy, Debug, Default, PartialEq)]
    struct Limits {
        max_velocity: [f64; 4],
        max_acceleration: [f64; 4],
        max_jerk: [f64; 4],
    }

    unsafe extern "C++" {
        include!("dallebot-bridge/cxx/otg.h");

        type Otg;

        fn new_otg(cycle_s: f64) -> UniquePtr<Otg>;
        fn set_limits(self: Pin<&mut Otg>, limits: &Limits);
        fn set_current(self: Pin<&mut Otg>, state: &Kinematic);
        fn set_target(self: Pin<&mut Otg>, state: &Kinematic);
        fn set_velocity_control(self: Pin<&mut Otg>, on: bool);
        fn update(self: Pin<&mut Otg>, next: &mut Kinematic) -> i32;
        fn duration(self: &Otg) -> f64;
    }
}

/// What one update did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// On the way to the target.
    Working,
    /// The target is reached (with its velocity and acceleration).
    Finished,
}

/// Ruckig refused the input; the code is Ruckig's `Result`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("the trajectory generator refused its input (Ruckig result {0})")]
pub struct OtgError(pub i32);

/// A Ruckig instance with its input and output, allocated once.
pub struct Otg {
    inner: cxx::UniquePtr<ffi::Otg>,
}

// The C++ object is owned exclusively and has no thread affinity.
unsafe impl Send for Otg {}

impl Otg {
    /// A generator stepping `cycle_s` seconds per update. Allocates: call it before the loop.
    pub fn new(cycle_s: f64, limits: &Limits) -> Otg {
        let mut inner = ffi::new_otg(cycle_s);
        inner.pin_mut().set_limits(limits);
        Otg { inner }
    }

    pub fn set_limits(&mut self, limits: &Limits) {
        self.inner.pin_mut().set_limits(limits);
    }

    /// Starts a new trajectory from `current` toward `target` (position control).
    pub fn retarget(&mut self, current: &Kinematic, target: &Kinematic) {
        let mut inner = self.inner.pin_mut();
        inner.as_mut().set_velocity_control(false);
        inner.as_mut().set_current(current);
        inner.as_mut().set_target(target);
    }

    /// Brakes from `current` to rest as fast as the limits allow (velocity control, target 0).
    pub fn brake(&mut self, current: &Kinematic) {
        let mut inner = self.inner.pin_mut();
        inner.as_mut().set_velocity_control(true);
        inner.as_mut().set_current(current);
        inner.as_mut().set_target(&Kinematic::default());
    }

    /// One cycle: writes the next state into `next`.
    pub fn update(&mut self, next: &mut Kinematic) -> Result<Progress, OtgError> {
        match self.inner.pin_mut().update(next) {
            0 => Ok(Progress::Working),
            1 => Ok(Progress::Finished),
            code => Err(OtgError(code)),
        }
    }

    /// The duration of the current trajectory, seconds.
    pub fn duration(&self) -> f64 {
        self.inner.duration()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            max_velocity: [1.0; 4],
            max_acceleration: [2.0; 4],
            max_jerk: [10.0; 4],
        }
    }

    #[test]
    fn reaches_the_target_at_rest_within_the_limits() {
        let mut otg = Otg::new(0.001, &limits());
        let mut state = Kinematic::default();
        let target = Kinematic {
            position: [0.3, -0.2, 0.1, 1.0],
            ..Default::default()
        };
        otg.retarget(&state, &target);
        let mut cycles = 0;
        loop {
            let mut next = Kinematic::default();
            let progress = otg.update(&mut next).unwrap();
            for i in 0..DOFS {
                assert!(next.velocity[i].abs() <= 1.0 + 1e-9);
                assert!(next.acceleration[i].abs() <= 2.0 + 1e-9);
                assert!(next.jerk[i].abs() <= 10.0 + 1e-9);
            }
            state = next;
            cycles += 1;
            if progress == Progress::Finished {
                break;
            }
            assert!(cycles < 10_000);
        }
        for i in 0..DOFS {
            assert!((state.position[i] - target.position[i]).abs() < 1e-9);
            assert!(state.velocity[i].abs() < 1e-9);
        }
        // Time-synchronised: the duration is the cycles taken.
        assert!((otg.duration() - cycles as f64 * 0.001).abs() < 0.0011);
    }

    #[test]
    fn brakes_to_rest() {
        let mut otg = Otg::new(0.001, &limits());
        let moving = Kinematic {
            velocity: [0.5, 0.0, -0.5, 0.2],
            ..Default::default()
        };
        otg.brake(&moving);
        let mut next = Kinematic::default();
        let mut n = 0;
        while otg.update(&mut next).unwrap() == Progress::Working {
            n += 1;
            assert!(n < 5_000);
        }
        assert!(next.velocity.iter().all(|v| v.abs() < 1e-9));
        assert!(next.position[0] > 0.0 && next.position[2] < 0.0);
    }

    #[test]
    fn refuses_a_non_finite_target() {
        let mut otg = Otg::new(0.001, &limits());
        let target = Kinematic {
            position: [f64::NAN, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        otg.retarget(&Kinematic::default(), &target);
        assert!(otg.update(&mut Kinematic::default()).is_err());
    }
}
