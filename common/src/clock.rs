//! CLOCK_MONOTONIC time in nanoseconds, absolute sleeps, and the wait
//! primitive used on iceoryx2 listener file descriptors.
//!
//! The same clock in every process, so timestamps taken by the plant and by
//! the controller can be subtracted.

/// Nanoseconds on CLOCK_MONOTONIC.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

pub(crate) fn timespec(ns: u64) -> libc::timespec {
    libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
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
    // SAFETY: valid timespec; remaining time is not used with TIMER_ABSTIME.
    let rc = unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
    if rc == libc::EINTR {
        Wake::Interrupted
    } else {
        Wake::Ready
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
}
