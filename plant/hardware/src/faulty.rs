//! A driver that misbehaves on purpose (`plant --fault-driver`, tests
//! only): any driver, with one failure injected at a chosen call.

use crate::{Hardware, HardwareError};
use arm::ArmState;
use loop_core::DesiredSample;
use nalgebra::SVector;
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// The failure a [`FaultyDriver`] injects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InjectedDriverFault {
    /// `activate` fails.
    Activate,
    /// The `at`-th `read` (from 1) fails.
    ReadError {
        /// The call that fails.
        at: u64,
    },
    /// The `at`-th `read` returns NaN in the first position.
    NanState {
        /// The call that misbehaves.
        at: u64,
    },
    /// The `at`-th `write` blocks for `periods` periods, then succeeds.
    WriteBlocks {
        /// The call that blocks.
        at: u64,
        /// For how many periods.
        periods: u32,
    },
}

impl std::str::FromStr for InjectedDriverFault {
    type Err = String;

    /// `activate`, `read-error:N`, `nan-state:N` or `write-block:N:PERIODS`.
    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(':').collect();
        let num = |i: usize| -> Result<u64, String> {
            parts
                .get(i)
                .and_then(|p| p.parse().ok())
                .filter(|&n| n >= 1)
                .ok_or_else(|| {
                    format!(
                        "`{s}`: expected a count of at least 1 after `{}:`",
                        parts[0]
                    )
                })
        };
        match (parts[0], parts.len()) {
            ("activate", 1) => Ok(Self::Activate),
            ("read-error", 2) => Ok(Self::ReadError { at: num(1)? }),
            ("nan-state", 2) => Ok(Self::NanState { at: num(1)? }),
            ("write-block", 3) => Ok(Self::WriteBlocks {
                at: num(1)?,
                periods: u32::try_from(num(2)?).map_err(|e| e.to_string())?,
            }),
            _ => Err(format!(
                "`{s}`: expected activate, read-error:N, nan-state:N or write-block:N:PERIODS"
            )),
        }
    }
}

/// `inner` with `fault` injected. It stands for a driver on a bus, so the
/// shell's call limit is [`crate::CALL_LIMIT_PERIODS`] (the trait's
/// default), whatever `inner`'s.
#[derive(Debug, Clone)]
pub struct FaultyDriver<H> {
    inner: H,
    fault: InjectedDriverFault,
    period: Duration,
    reads: u64,
    writes: u64,
}

impl<H> FaultyDriver<H> {
    /// `inner`, misbehaving as `fault` says; a blocked write blocks for
    /// whole periods of `period`.
    pub fn new(inner: H, fault: InjectedDriverFault, period: Duration) -> Self {
        FaultyDriver {
            inner,
            fault,
            period,
            reads: 0,
            writes: 0,
        }
    }
}

impl<const N: usize, H: Hardware<N>> Hardware<N> for FaultyDriver<H> {
    fn activate(&mut self, start: &DesiredSample<N>) -> Result<(), HardwareError> {
        match self.fault {
            InjectedDriverFault::Activate => Err(HardwareError::Activate(
                "injected: the drive did not come up",
            )),
            _ => self.inner.activate(start),
        }
    }

    fn begin_trial(&mut self, start: &DesiredSample<N>) -> Result<(), HardwareError> {
        self.inner.begin_trial(start)
    }

    fn read(&mut self, t_ns: u64) -> Result<ArmState<N>, HardwareError> {
        self.reads += 1;
        let mut s = self.inner.read(t_ns)?;
        match self.fault {
            InjectedDriverFault::ReadError { at } if at == self.reads => {
                Err(HardwareError::Read("injected: no answer from the bus"))
            }
            InjectedDriverFault::NanState { at } if at == self.reads => {
                s.q[0] = f64::NAN;
                Ok(s)
            }
            _ => Ok(s),
        }
    }

    fn write(&mut self, tau: &SVector<f64, N>, period_s: f64) -> Result<(), HardwareError> {
        self.writes += 1;
        if let InjectedDriverFault::WriteBlocks { at, periods } = self.fault {
            if at == self.writes {
                std::thread::sleep(self.period * periods);
            }
        }
        self.inner.write(tau, period_s)
    }

    fn deactivate(&mut self) {
        self.inner.deactivate()
    }

    fn on_error(&mut self, error: &HardwareError) {
        self.inner.on_error(error)
    }
}
