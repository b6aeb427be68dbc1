//! CLOCK_MONOTONIC time in nanoseconds, absolute sleeps, and the wait
//! primitive used on iceoryx2 listener file descriptors.
//!
//! The same clock in every process, so timestamps taken by the plant and by
//! the controller can be subtracted.

/// Nanoseconds on CLOCK_MONOTONIC.
#[inline]
pub fn now_ns() -> u64 {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// `ns` on CLOCK_MONOTONIC as a timespec.
pub(crate) fn timespec(ns: u64) -> rustix::time::Timespec {
    rustix::time::Timespec {
        tv_sec: (ns / 1_000_000_000) as i64,
        tv_nsec: (ns % 1_000_000_000) as _,
    }
}

/// Outcome of a sleep or wait that a signal may interrupt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// The time was reached (or the descriptor became readable).
    Ready,
    /// The timeout passed (descriptor waits only).
    TimedOut,
    /// A signal interrupted the wait.
    Interrupted,
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns`
/// (`clock_nanosleep` with TIMER_ABSTIME: no drift, never a relative sleep).
#[inline]
pub fn sleep_until(deadline_ns: u64) -> Wake {
    let ts = timespec(deadline_ns);
    match rustix::thread::clock_nanosleep_absolute(rustix::thread::ClockId::Monotonic, &ts) {
        Err(rustix::io::Errno::INTR) => Wake::Interrupted,
        _ => Wake::Ready,
    }
}

/// Sleeps until the absolute tick `t_ns`, again after a signal unless a
/// stop was requested: `true` once the tick is reached, `false` when
/// stopping. The sleep of every periodic loop (plant, floor, ping-pongs).
#[inline]
pub fn sleep_to_tick(t_ns: u64) -> bool {
    while now_ns() < t_ns {
        if sleep_until(t_ns) == Wake::Interrupted && crate::signals::stop_requested() {
            return false;
        }
    }
    true
}

/// The absolute-time grid of a periodic loop: tick n is due at
/// t0 + n·period, t0 a period boundary five periods after the start (so
/// that set-up jitter is gone). The plant, the floor and both ping-pongs
/// run on it, so that a floor measures exactly the plant's sleep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ticker {
    t0: u64,
    period: u64,
}

impl Ticker {
    /// A grid of `period_ns` starting five periods from now.
    pub fn start(period_ns: u64) -> Ticker {
        let period = period_ns.max(1);
        Ticker {
            t0: (now_ns() / period + 5) * period,
            period,
        }
    }

    /// When tick `n` is due (CLOCK_MONOTONIC, ns).
    #[inline]
    pub fn at(&self, n: u64) -> u64 {
        self.t0 + n * self.period
    }

    /// Sleeps to tick `n`, `late_ns` past it (0 but for injected faults);
    /// `false` when a stop was requested (see [`sleep_to_tick`]).
    #[inline]
    pub fn sleep_to(&self, n: u64, late_ns: u64) -> bool {
        sleep_to_tick(self.at(n) + late_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_and_absolute_sleep() {
        let a = now_ns();
        assert_eq!(sleep_until(a + 2_000_000), Wake::Ready);
        let b = now_ns();
        assert!(b >= a + 2_000_000, "woke {} ns early", a + 2_000_000 - b);
        // A deadline in the past returns at once.
        assert_eq!(sleep_until(a), Wake::Ready);
    }

    #[test]
    fn a_ticker_starts_on_a_period_boundary_and_never_wakes_early() {
        let t = Ticker::start(1_000_000);
        assert_eq!(t.at(0) % 1_000_000, 0);
        assert!(t.at(0) > now_ns(), "the first tick lies ahead");
        assert_eq!(t.at(3) - t.at(1), 2_000_000);
        assert!(t.sleep_to(1, 0));
        assert!(now_ns() >= t.at(1));
    }
}
