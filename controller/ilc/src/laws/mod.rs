//! The seam between the controller's shell and its control law
//! (docs/new-law.md): the [`Law`] a shell runs tick by tick, how a law is
//! configured, and the registry that maps `controller.law` to a law.
//!
//! The shell (the controller process, the offline lockstep and its replay)
//! is generic over [`Law`] and picks the law once, at start-up, through
//! [`with_law`]: each law is compiled into its own copy of the loop, so a
//! tick calls the law directly, with no dynamic dispatch.

pub use pd::ComputedTorquePd;

use crate::law::{LawOutput, LearningMemory};
use arm::any_arm::LawModel;
use loop_core::config::ConfigError;
use loop_core::Config;
use nalgebra::SVector;

/// A control law of `N` joints, as the controller's shell runs it.
///
/// [`Law::update`] and [`Law::learn`] run on the real-time thread, once per
/// answered tick: they allocate nothing, take no lock and do no I/O (the
/// controller's allocation, lock and copy counters prove it for every law
/// the registry holds). What a law keeps from trial to trial is its
/// [`LearningMemory`]: the shell owns the copy that crosses threads, shadows
/// it on its reporter thread, filters it between trials (robust learning)
/// and checkpoints it, and swaps it into the law with [`Law::swap_memory`].
/// A law that does not learn returns z = 0, so that memory stays zero.
pub trait Law<const N: usize> {
    /// The command for tick `n` of the trial from the measured state, with
    /// the errors and the z the learning adds (real-time).
    fn update(&mut self, n: usize, q: &[f64; N], qd: &[f64; N]) -> LawOutput<N>;

    /// Takes tick `n`'s z into the learning, after the command is out
    /// (real-time).
    fn learn(&mut self, n: usize, z: &SVector<f64, N>);

    /// The learning memory the law reads.
    fn memory(&self) -> &LearningMemory<N>;

    /// Exchanges the law's memory with `other`, of the same length: O(1),
    /// no copy, no allocation.
    fn swap_memory(&mut self, other: &mut LearningMemory<N>);
}

/// What a law is configured from, off the real-time path.
#[derive(Debug)]
pub struct LawSetup<'a, const N: usize, M> {
    /// The law's model of the arm (the robot the configuration names).
    pub model: M,
    /// The validated configuration.
    pub config: &'a Config,
    /// The learning memory to start from: zero, or a checkpoint's.
    pub memory: LearningMemory<N>,
}

/// A law that can be built from a [`LawSetup`]: every registered law.
pub trait ConfigureLaw<const N: usize, M>: Law<N> + Sized {
    /// The law for `setup`. It may allocate; an error is a configuration
    /// error that names the key, the value and the rule.
    fn configure(setup: LawSetup<'_, N, M>) -> Result<Self, ConfigError>;
}

/// What to do with the law the configuration names, whatever its type:
/// [`with_law`] builds the law and hands it to [`OnLaw::on`].
pub trait OnLaw<const N: usize> {
    /// What the visit returns.
    type Out;
    /// Runs with `law`.
    fn on<L: Law<N>>(self, law: L) -> Self::Out;
}

/// The registry: each line maps a `controller.law` name to a law type,
/// generic over the joint count and the arm model (`Type<N, M>`), in a
/// module of this folder: `"name" => module::Type,`. It declares the
/// modules and defines [`KNOWN`] and [`with_law`].
macro_rules! registry {
    ($($name:literal => $module:ident :: $law:ident,)*) => {
        $(mod $module;)*
        registry!(@table $($name => $module::$law,)*);
    };
    (@table $($name:literal => $module:ident :: $law:ident,)*) => {
        /// The names `controller.law` may take, in the registry's order.
        pub const KNOWN: &[&str] = &[$($name),*];

        /// Configures the law `setup.config` names and runs `visit` with it.
        /// An unknown name is a configuration error listing [`KNOWN`].
        pub fn with_law<const N: usize, M: LawModel<N>, V: OnLaw<N>>(
            setup: LawSetup<'_, N, M>,
            visit: V,
        ) -> Result<V::Out, ConfigError> {
            match setup.config.controller.law.as_str() {
                $($name => Ok(visit.on(
                    <$module::$law<N, M> as ConfigureLaw<N, M>>::configure(setup)?,
                )),)*
                other => Err(unknown_law(other, KNOWN)),
            }
        }
    };
}

registry! {
    "do-ilc" => do_ilc::DoIlc,
    "pd" => pd::ComputedTorquePd,
}

/// Refuses a configuration whose `controller.law` is not registered:
/// the error names the key, the value and the laws there are.
pub fn check(config: &Config) -> Result<(), ConfigError> {
    let name = config.controller.law.as_str();
    match KNOWN.contains(&name) {
        true => Ok(()),
        false => Err(unknown_law(name, KNOWN)),
    }
}

fn unknown_law(name: &str, known: &[&str]) -> ConfigError {
    ConfigError::Invalid {
        key: "controller.law".into(),
        value: format!("{name:?}"),
        rule: format!(
            "is not a law this build knows; the known laws: {} (docs/new-law.md adds one)",
            known.join(", ")
        ),
    }
}

#[cfg(test)]
mod tests;
