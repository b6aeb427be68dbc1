//! The plant's wait for a tick's answer: poll for `plant.poll-us` after the
//! state went out (when plant and controller have cores of their own), then
//! block on the torque listener and the deadline timer together.
//!
//! The deadline timer (`loop_platform::deadline`) is armed for each tick at the end
//! of the tick before, where moving it delays nothing (docs/latency.md), so
//! the wait itself makes no timer system call.

use loop_core::cycle::PlantCycle;
use loop_platform::alloc_count;
use loop_platform::clock::{self, Wake};
use loop_platform::deadline::DeadlineTimer;
use loop_transport::process::ProcessError;
use loop_transport::{self as ipc, PlantPorts, ReceiveErrors};
use std::os::fd::BorrowedFd;

/// The plant's answer wait (see the module documentation).
pub struct AnswerWait<'p> {
    timer: DeadlineTimer,
    /// The torque listener's descriptor, borrowed from the ports.
    fd: BorrowedFd<'p>,
    poll_ns: u64,
    /// Receive errors on the torque subscriber, by cause.
    receive_errors: ReceiveErrors,
}

impl<'p> AnswerWait<'p> {
    /// A wait on `ports`' torque listener that polls for `poll_ns` first.
    pub fn new<const N: usize>(
        ports: &'p PlantPorts<N>,
        poll_ns: u64,
    ) -> Result<AnswerWait<'p>, ProcessError> {
        let timer = DeadlineTimer::for_loop()?;
        Ok(AnswerWait {
            timer,
            fd: loop_platform::sys::listener_fd(&ports.torque_listener),
            poll_ns,
            receive_errors: ReceiveErrors::default(),
        })
    }

    /// The torque subscriber's receive errors so far, by cause.
    pub fn receive_errors(&self) -> ReceiveErrors {
        self.receive_errors
    }

    /// Arms the deadline of the next tick (outside the round trip).
    pub fn arm_next(&mut self, deadline_ns: u64) {
        self.timer.arm_at(deadline_ns);
    }

    /// Feeds every answer to `cycle` until it accepts this tick's answer in
    /// time (returned with its arrival), the deadline passes, or the cycle
    /// has no reason to wait longer.
    pub fn answer<const N: usize>(
        &mut self,
        cycle: &mut PlantCycle<N>,
        ports: &PlantPorts<N>,
        t_published: u64,
        deadline: u64,
    ) -> Option<([f64; N], u64)> {
        let poll_until = t_published + self.poll_ns;
        loop {
            while let Some(cmd) = self.receive_errors.receive(&ports.torque_sub) {
                let arrival = clock::now_ns();
                if let Some(tau) = cycle.on_reply(&cmd, arrival) {
                    return Some((tau, arrival));
                }
            }
            let now = clock::now_ns();
            if now >= deadline || cycle.stop_waiting() {
                return None;
            }
            if now < poll_until {
                // plant.poll-us: the answer may come before a wake-up would.
                std::hint::spin_loop();
                continue;
            }
            self.timer.arm_at(deadline); // armed last tick: no system call
            match self.timer.wait_readable(self.fd) {
                Wake::Ready => alloc_count::in_ipc(|| ipc::drain_listener(&ports.torque_listener)),
                // Expired before the deadline it was armed for cannot be;
                // re-arm rather than spin if it ever is.
                Wake::TimedOut if clock::now_ns() < deadline => self.timer.rearm_at(deadline),
                Wake::TimedOut | Wake::Interrupted => {}
            }
        }
    }
}
