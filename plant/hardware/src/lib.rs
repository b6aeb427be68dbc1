//! What sits behind the plant's cycle (docs/new-hardware.md): the
//! [`Hardware`] trait and its lifecycle, modelled on ros2_control's
//! `SystemInterface`, and the registry `plant.hardware` picks from.
//!
//! The shell (the plant process) owns the clock and the safety contract:
//! it rejects a torque past `plant.torque-limit` before [`Hardware::write`]
//! sees it, applies the miss fallback, stops safely when the controller is
//! lost, refuses a non-finite state from [`Hardware::read`] and ends the
//! run when a driver call overruns the driver's
//! [`Hardware::call_limit_periods`]. A driver only reads and writes.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

// Lets a driver's file name this crate `plant_hardware` from inside it as
// from outside (docs/new-hardware.md).
extern crate self as plant_hardware;

mod faulty;
mod watch;

pub use faulty::{FaultyDriver, InjectedDriverFault};
pub use mock::{MockArm, MockDriver};
pub use sim::Simulated;
pub use watch::{DriverCall, DriverFailure, DriverFault, DriverReport, DriverWatch};

use arm::{ArmState, SimulatedArm};
use loop_core::config::ConfigError;
use loop_core::{Config, DesiredSample};
use nalgebra::SVector;

/// A driver call that takes longer than this many periods ends the run
/// (the shell's watchdog on `read` and `write`): the arm has been without
/// a fresh command for that long. The default of
/// [`Hardware::call_limit_periods`].
pub const CALL_LIMIT_PERIODS: u64 = 2;

/// Why a driver call failed. Built without allocating (a static text), so
/// that a failing `read` or `write` costs the real-time thread nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum HardwareError {
    /// `activate` refused: the run does not start.
    #[error("activate failed: {0}")]
    Activate(&'static str),
    /// `begin_trial` could not put the arm at the trial's start.
    #[error("begin_trial failed: {0}")]
    BeginTrial(&'static str),
    /// `read` could not measure the state.
    #[error("read failed: {0}")]
    Read(&'static str),
    /// `write` could not apply the command.
    #[error("write failed: {0}")]
    Write(&'static str),
}

/// What sits behind the plant's cycle, for `N` joints: a simulator, a mock,
/// or a real arm's driver. The shell calls, in order: [`Hardware::activate`]
/// once; then per trial [`Hardware::begin_trial`], and per tick
/// [`Hardware::read`] and [`Hardware::write`]; then
/// [`Hardware::deactivate`] once, whatever happened. After a failed call it
/// calls [`Hardware::on_error`], then `deactivate`.
///
/// `read` and `write` run on the real-time thread: no allocation, no lock,
/// no blocking I/O beyond the bus transfer itself, no logging. The
/// plant's allocation counter covers them in every run.
pub trait Hardware<const N: usize> {
    /// Brings the hardware up, the arm at `start` (off the real-time path,
    /// before the first tick). An error ends the run before it starts.
    fn activate(&mut self, start: &DesiredSample<N>) -> Result<(), HardwareError>;

    /// Puts the arm at the start of a trial (a simulator teleports; a real
    /// arm must already be there, driven by the hold between trials).
    fn begin_trial(&mut self, start: &DesiredSample<N>) -> Result<(), HardwareError>;

    /// The measured state at the tick woken at `t_ns` (real-time).
    fn read(&mut self, t_ns: u64) -> Result<ArmState<N>, HardwareError>;

    /// Applies `tau`, held over the period of `period_s` that follows
    /// (real-time). The shell has checked it against the limits.
    fn write(&mut self, tau: &SVector<f64, N>, period_s: f64) -> Result<(), HardwareError>;

    /// Leaves the hardware safe: brakes on, drives off (after the last tick,
    /// or after a failure).
    fn deactivate(&mut self);

    /// Told of `error` (by a call of its own, or the shell's refusal of
    /// what it returned) before `deactivate`.
    fn on_error(&mut self, error: &HardwareError) {
        let _ = error;
    }

    /// How many periods a `read` or `write` may take before the shell ends
    /// the run: [`CALL_LIMIT_PERIODS`] for a driver that waits on a bus.
    /// None for one whose calls are computation only (a simulator, the
    /// mock): a late call of theirs is the machine stalling the thread,
    /// which the shell counts and books as the plant's overrun, and ends
    /// nothing.
    fn call_limit_periods(&self) -> Option<u64> {
        Some(CALL_LIMIT_PERIODS)
    }
}

/// What a driver is configured from, off the real-time path.
#[derive(Debug)]
pub struct HardwareSetup<'a, A> {
    /// The simulator of the robot the configuration names (what `sim`
    /// runs; other drivers may ignore it).
    pub simulator: A,
    /// The validated configuration.
    pub config: &'a Config,
}

/// A driver that can be built from a [`HardwareSetup`]: every registered one.
pub trait ConfigureHardware<const N: usize, A>: Hardware<N> + Sized {
    /// The driver for `setup`; an error is a configuration error.
    fn configure(setup: HardwareSetup<'_, A>) -> Result<Self, ConfigError>;

    /// Runs `visit` with the simulated arm that replays a run of this
    /// driver offline, bit for bit; None (the default) when nothing can,
    /// as for a real arm.
    fn replay<V: OnSimulated<N>>(setup: HardwareSetup<'_, A>, visit: V) -> Option<V::Out> {
        let _ = (setup, visit);
        None
    }
}

/// What to do with the driver the configuration names, whatever its type.
pub trait OnHardware<const N: usize> {
    /// What the visit returns.
    type Out;
    /// Runs with `hardware`.
    fn on<H: Hardware<N>>(self, hardware: H) -> Self::Out;
}

/// What to do with the simulated arm that replays a run offline.
pub trait OnSimulated<const N: usize> {
    /// What the visit returns.
    type Out;
    /// Runs with `arm`.
    fn on<S: SimulatedArm<N>>(self, arm: S) -> Self::Out;
}

/// The registry: each line maps a `plant.hardware` name to a driver type
/// generic over the joint count and the robot's simulator (`Type<N, A>`),
/// in a module of this crate: `"name" => module::Type,`. It defines
/// [`KNOWN`], [`with_hardware`] and [`with_replay_arm`].
macro_rules! registry {
    ($($name:literal => $module:ident :: $driver:ident,)*) => {
        $(mod $module;)*
        registry!(@table $($name => $module::$driver,)*);
    };
    (@table $($name:literal => $module:ident :: $driver:ident,)*) => {
        /// The names `plant.hardware` may take, in the registry's order.
        pub const KNOWN: &[&str] = &[$($name),*];

        /// Configures the driver `setup.config` names and runs `visit` with it.
        pub fn with_hardware<const N: usize, A: SimulatedArm<N>, V: OnHardware<N>>(
            setup: HardwareSetup<'_, A>,
            visit: V,
        ) -> Result<V::Out, ConfigError> {
            match setup.config.plant.hardware.as_str() {
                $($name => Ok(visit.on(
                    <$module::$driver<N, A> as ConfigureHardware<N, A>>::configure(setup)?,
                )),)*
                other => Err(unknown_hardware(other, KNOWN)),
            }
        }

        /// Runs `visit` with the simulated arm that replays a run of the
        /// configured driver; Ok(None) when none can (real hardware).
        pub fn with_replay_arm<const N: usize, A: SimulatedArm<N>, V: OnSimulated<N>>(
            setup: HardwareSetup<'_, A>,
            visit: V,
        ) -> Result<Option<V::Out>, ConfigError> {
            match setup.config.plant.hardware.as_str() {
                $($name => Ok(<$module::$driver<N, A> as ConfigureHardware<N, A>>::replay(setup, visit)),)*
                other => Err(unknown_hardware(other, KNOWN)),
            }
        }
    };
}

registry! {
    "sim" => sim::Simulated,
    "mock" => mock::MockDriver,
}

/// Refuses a configuration whose `plant.hardware` is not registered.
pub fn check(config: &Config) -> Result<(), ConfigError> {
    let name = config.plant.hardware.as_str();
    match KNOWN.contains(&name) {
        true => Ok(()),
        false => Err(unknown_hardware(name, KNOWN)),
    }
}

fn unknown_hardware(name: &str, known: &[&str]) -> ConfigError {
    ConfigError::Invalid {
        key: "plant.hardware".into(),
        value: format!("{name:?}"),
        rule: format!(
            "is not a driver this build knows; the known drivers: {} (docs/new-hardware.md adds one)",
            known.join(", ")
        ),
    }
}

/// True when a state may go out: every position and velocity finite.
#[inline]
pub fn state_is_finite<const N: usize>(s: &ArmState<N>) -> bool {
    s.q.iter().chain(s.qd.iter()).all(|v| v.is_finite())
}

#[cfg(test)]
mod tests;
