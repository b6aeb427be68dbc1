//! The shell's side of the seam, as a pure state machine: every driver
//! call timed against the period, its result checked, and the first
//! failure kept. No clock of its own (the shell passes the times), no
//! allocation after construction.

use crate::{state_is_finite, Hardware, HardwareError};
use arm::ArmState;
use loop_core::DesiredSample;
use nalgebra::SVector;
use serde::{Deserialize, Serialize};

/// A driver call, as the report names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DriverCall {
    /// [`Hardware::activate`].
    Activate,
    /// [`Hardware::begin_trial`].
    BeginTrial,
    /// [`Hardware::read`].
    Read,
    /// [`Hardware::write`].
    Write,
}

impl DriverCall {
    /// The name the report gives it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Activate => "activate",
            Self::BeginTrial => "begin-trial",
            Self::Read => "read",
            Self::Write => "write",
        }
    }
}

/// Why the shell ended the run on the driver's account.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverFault {
    /// The call returned an error.
    Failed(HardwareError),
    /// `read` returned a NaN or infinite position or velocity.
    NonFiniteState,
    /// The call took this long (ns), past the driver's limit of this many
    /// periods ([`Hardware::call_limit_periods`]).
    Overran(u64, u64),
}

/// The first driver failure of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriverFailure {
    /// The tick's seq (0 for `activate`).
    pub seq: u64,
    /// The call.
    pub call: DriverCall,
    /// What went wrong.
    pub fault: DriverFault,
}

impl std::fmt::Display for DriverFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let call = self.call.name();
        match self.fault {
            DriverFault::Failed(e) => write!(f, "{call} at seq {}: {e}", self.seq),
            DriverFault::NonFiniteState => {
                write!(
                    f,
                    "read at seq {}: a NaN or infinite state, refused",
                    self.seq
                )
            }
            DriverFault::Overran(ns, periods) => write!(
                f,
                "{call} at seq {} took {:.3} ms, past the limit of {periods} periods",
                self.seq,
                ns as f64 / 1e6
            ),
        }
    }
}

/// What the driver did in a run, for the plant's report.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DriverReport {
    /// `plant.hardware`.
    pub name: String,
    /// `read` calls.
    pub reads: u64,
    /// `write` calls.
    pub writes: u64,
    /// The longest `read` (ns).
    pub worst_read_ns: u64,
    /// The longest `write` (ns).
    pub worst_write_ns: u64,
    /// Calls that took longer than one period (each also late for its tick).
    pub calls_over_a_period: u64,
    /// The failure that ended the run, in words.
    pub failure: Option<String>,
    /// The call that failed.
    pub failed_call: Option<DriverCall>,
}

/// The shell's watch over one driver.
#[derive(Debug, Clone)]
pub struct DriverWatch {
    period_ns: u64,
    reads: u64,
    writes: u64,
    worst_read_ns: u64,
    worst_write_ns: u64,
    over_a_period: u64,
    failure: Option<DriverFailure>,
}

impl DriverWatch {
    /// A watch for a loop of period `period_ns`.
    pub fn new(period_ns: u64) -> Self {
        DriverWatch {
            period_ns,
            reads: 0,
            writes: 0,
            worst_read_ns: 0,
            worst_write_ns: 0,
            over_a_period: 0,
            failure: None,
        }
    }

    /// The failure that ended the run, if one did.
    pub fn failure(&self) -> Option<DriverFailure> {
        self.failure
    }

    /// `activate`; false when it failed (the failure is kept and the
    /// driver told).
    pub fn activate<const N: usize, H: Hardware<N>>(
        &mut self,
        hw: &mut H,
        start: &DesiredSample<N>,
    ) -> bool {
        let r = hw.activate(start);
        self.settle(
            hw,
            0,
            DriverCall::Activate,
            r.err().map(DriverFault::Failed),
        )
    }

    /// `begin_trial` at `seq`; false when it failed.
    #[inline]
    pub fn begin_trial<const N: usize, H: Hardware<N>>(
        &mut self,
        hw: &mut H,
        seq: u64,
        start: &DesiredSample<N>,
    ) -> bool {
        let r = hw.begin_trial(start);
        self.settle(
            hw,
            seq,
            DriverCall::BeginTrial,
            r.err().map(DriverFault::Failed),
        )
    }

    /// `read` at `seq`, timed by `now`: the state, or None when the call
    /// failed, overran or returned a non-finite state.
    #[inline]
    pub fn read<const N: usize, H: Hardware<N>>(
        &mut self,
        hw: &mut H,
        seq: u64,
        now: impl Fn() -> u64,
    ) -> Option<ArmState<N>> {
        let t0 = now();
        let r = hw.read(t0);
        let ns = now().saturating_sub(t0);
        self.reads += 1;
        self.worst_read_ns = self.worst_read_ns.max(ns);
        let fault = match &r {
            Err(e) => Some(DriverFault::Failed(*e)),
            Ok(s) if !state_is_finite(s) => Some(DriverFault::NonFiniteState),
            Ok(_) => self.overran(ns, hw.call_limit_periods()),
        };
        match self.settle(hw, seq, DriverCall::Read, fault) {
            true => r.ok(),
            false => None,
        }
    }

    /// `write` of `tau` at `seq`, timed by `now`; false when the call
    /// failed or overran.
    #[inline]
    pub fn write<const N: usize, H: Hardware<N>>(
        &mut self,
        hw: &mut H,
        seq: u64,
        tau: &SVector<f64, N>,
        period_s: f64,
        now: impl Fn() -> u64,
    ) -> bool {
        let t0 = now();
        let r = hw.write(tau, period_s);
        let ns = now().saturating_sub(t0);
        self.writes += 1;
        self.worst_write_ns = self.worst_write_ns.max(ns);
        let fault = match r {
            Err(e) => Some(DriverFault::Failed(e)),
            Ok(()) => self.overran(ns, hw.call_limit_periods()),
        };
        self.settle(hw, seq, DriverCall::Write, fault)
    }

    /// Counts a call past one period; a fault past the driver's limit of
    /// `limit_periods`, when it has one.
    fn overran(&mut self, ns: u64, limit_periods: Option<u64>) -> Option<DriverFault> {
        self.over_a_period += u64::from(ns > self.period_ns);
        let limit_ns = limit_periods?.saturating_mul(self.period_ns);
        (ns > limit_ns).then_some(DriverFault::Overran(ns, limit_periods?))
    }

    /// Keeps the first fault and tells the driver; true when there was none.
    fn settle<const N: usize, H: Hardware<N>>(
        &mut self,
        hw: &mut H,
        seq: u64,
        call: DriverCall,
        fault: Option<DriverFault>,
    ) -> bool {
        let Some(fault) = fault else {
            return true;
        };
        let error = match fault {
            DriverFault::Failed(e) => e,
            DriverFault::NonFiniteState => HardwareError::Read("a NaN or infinite state"),
            DriverFault::Overran(..) => match call {
                DriverCall::Write => HardwareError::Write("overran the period limit"),
                _ => HardwareError::Read("overran the period limit"),
            },
        };
        hw.on_error(&error);
        self.failure
            .get_or_insert(DriverFailure { seq, call, fault });
        false
    }

    /// The report of the run, the driver named `name`.
    pub fn report(&self, name: &str) -> DriverReport {
        DriverReport {
            name: name.to_string(),
            reads: self.reads,
            writes: self.writes,
            worst_read_ns: self.worst_read_ns,
            worst_write_ns: self.worst_write_ns,
            calls_over_a_period: self.over_a_period,
            failure: self.failure.map(|f| f.to_string()),
            failed_call: self.failure.map(|f| f.call),
        }
    }
}
