//! Waiting for a peer's notification until an exact deadline, without a
//! kernel timer on the wake-up path.
//!
//! A `ppoll` with a timeout arms a high-resolution timer when it goes to
//! sleep and cancels it when the notification wakes it. When that timer is
//! the CPU's next timer event (a deadline within the period is), the cancel
//! reprograms the CPU's timer on the wake-up path, and on a virtual machine
//! that is a trap to the hypervisor: on the 2-vCPU VM this project is
//! measured on, the waker's wake-up took 17.4 µs instead of 8.6 (`bench
//! pingpong --minimal --breakdown`, `--minimal-wait ppoll` against
//! `timed-wait`; `docs/latency.md`). iceoryx2's own `Listener::timed_wait`
//! avoids that cost but rounds its timeout to the scheduler tick (4 ms here),
//! which no deadline of a 1 ms loop survives.
//!
//! A [`DeadlineTimer`] is a `timerfd` armed at the absolute deadline
//! *before* the wait, off the latency path; the wait is a `ppoll` on the
//! listener's descriptor and the timer's, with no timeout of its own. A
//! notification returns at once and cancels nothing.
//!
//! - A loop on a fixed grid (the plant, the ping-pongs' pingers) arms the
//!   next tick's deadline at the end of each tick, after its answer came
//!   and before it sleeps. Moving a timer that is the CPU's next event is
//!   itself a trap on a VM (about 9 µs here), so it must happen where
//!   nothing waits: not between the wake-up and the publish (it would delay
//!   every state), not in the round trip.
//!   A periodic `timerfd` is no cheaper: the kernel re-arms it inside the
//!   `read` that clears its expiry, and that `read` must come before the
//!   next wait (tried: it put the trap between wake-up and publish).
//! - A wait with a moving deadline (the controller's watchdog) arms it
//!   before each wait ([`DeadlineTimer::arm_at`]); that deadline lies far
//!   ahead, so moving it reprograms nothing while the loop keeps up.

use crate::clock::Wake;
use std::os::fd::{BorrowedFd, OwnedFd};

/// The deadline timer could not be created (no descriptor, no timerfd).
#[derive(Debug, thiserror::Error)]
#[error("creating the deadline timer (timerfd): {0}")]
pub struct TimerCreateError(pub std::io::Error);

/// An absolute CLOCK_MONOTONIC deadline as a pollable descriptor.
#[derive(Debug)]
pub struct DeadlineTimer {
    fd: OwnedFd,
    armed_at: Option<u64>,
}

impl DeadlineTimer {
    /// [`DeadlineTimer::new`] for a process's real-time loop, with an error
    /// that says what could not be created.
    pub fn for_loop() -> Result<Self, TimerCreateError> {
        Self::new().map_err(TimerCreateError)
    }

    /// Creates the timer, disarmed. Call before the loop: it allocates a descriptor.
    pub fn new() -> std::io::Result<Self> {
        use rustix::time::{timerfd_create, TimerfdClockId, TimerfdFlags};
        let fd = timerfd_create(
            TimerfdClockId::Monotonic,
            TimerfdFlags::NONBLOCK | TimerfdFlags::CLOEXEC,
        )?;
        Ok(DeadlineTimer { fd, armed_at: None })
    }

    /// Arms the timer to expire at `deadline_ns` (CLOCK_MONOTONIC), unless it
    /// already is: the system call is made only when the deadline moves.
    /// A deadline in the past expires at once.
    #[inline]
    pub fn arm_at(&mut self, deadline_ns: u64) {
        use rustix::time::{timerfd_settime, Itimerspec, TimerfdTimerFlags, Timespec};
        if self.armed_at == Some(deadline_ns) {
            return;
        }
        let spec = Itimerspec {
            it_interval: Timespec {
                tv_sec: 0,
                tv_nsec: 0,
            },
            // A zero it_value would disarm: keep at least 1 ns.
            it_value: crate::clock::timespec(deadline_ns.max(1)),
        };
        let armed = timerfd_settime(&self.fd, TimerfdTimerFlags::ABSTIME, &spec).is_ok();
        // It cannot fail with a valid descriptor and timespec; if it did,
        // forget the deadline so the next call retries.
        self.armed_at = armed.then_some(deadline_ns);
    }

    /// Arms the timer at `deadline_ns` even if [`DeadlineTimer::arm_at`]
    /// believes it armed there (after an expiry it did not expect).
    pub fn rearm_at(&mut self, deadline_ns: u64) {
        self.armed_at = None;
        self.arm_at(deadline_ns);
    }

    /// The deadline the timer is armed at, if any.
    pub fn armed_at(&self) -> Option<u64> {
        self.armed_at
    }

    /// Waits until `fd` is readable ([`Wake::Ready`]), the armed deadline
    /// passes ([`Wake::TimedOut`]) or a signal arrives
    /// ([`Wake::Interrupted`]). Readiness of `fd` wins over an expiry seen
    /// at the same time.
    #[inline]
    pub fn wait_readable(&self, fd: BorrowedFd<'_>) -> Wake {
        use rustix::event::{poll, PollFd, PollFlags};
        let mut pfd = [
            PollFd::from_borrowed_fd(fd, PollFlags::IN),
            PollFd::new(&self.fd, PollFlags::IN),
        ];
        // No timeout: the timer is the timeout.
        match poll(&mut pfd, None) {
            Err(_) => Wake::Interrupted,
            Ok(_) if !pfd[0].revents().is_empty() => Wake::Ready,
            Ok(_) => Wake::TimedOut,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::now_ns;

    use std::os::fd::AsFd;

    fn pipe() -> (OwnedFd, OwnedFd) {
        rustix::pipe::pipe().expect("pipe")
    }

    #[test]
    fn times_out_at_the_deadline_never_before() {
        let (r, _w) = pipe();
        let mut t = DeadlineTimer::new().unwrap();
        let deadline = now_ns() + 3_000_000;
        t.arm_at(deadline);
        assert_eq!(t.wait_readable(r.as_fd()), Wake::TimedOut);
        assert!(now_ns() >= deadline);
        // Expired and not re-armed: stays expired.
        assert_eq!(t.wait_readable(r.as_fd()), Wake::TimedOut);
    }

    #[test]
    fn a_readable_descriptor_wins_and_rearming_clears_an_old_expiry() {
        let (r, w) = pipe();
        let mut t = DeadlineTimer::new().unwrap();
        t.arm_at(now_ns()); // already passed
        assert_eq!(rustix::io::write(&w, &[1u8]).unwrap(), 1);
        assert_eq!(t.wait_readable(r.as_fd()), Wake::Ready);
        // Re-armed in the future, the old expiry is gone: the pipe still wins,
        // and once drained the wait lasts until the new deadline.
        let later = now_ns() + 2_000_000;
        t.arm_at(later);
        assert_eq!(t.armed_at(), Some(later));
        assert_eq!(t.wait_readable(r.as_fd()), Wake::Ready);
        let mut b = [0u8; 1];
        assert_eq!(rustix::io::read(&r, &mut b).unwrap(), 1);
        assert_eq!(t.wait_readable(r.as_fd()), Wake::TimedOut);
        assert!(now_ns() >= later);
    }
}
