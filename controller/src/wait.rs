//! The controller's wait for the next state, by `controller.wait` strategy:
//! `event` blocks on the state listener and a deadline timer together (the
//! timer armed while the plant computes, off the latency path); `spin`
//! polls; `hybrid` sleeps until shortly before the state is due, then polls.

use loop_core::config::WaitStrategy;
use loop_core::cycle::ControllerCycle;
use loop_core::wire::JointState;
use loop_platform::alloc_count;
use loop_platform::clock::{self, Wake};
use loop_platform::deadline::DeadlineTimer;
use loop_platform::rt::RtRequest;
use loop_transport::process::ProcessError;
use loop_transport::{self as ipc, ControllerPorts, ReceiveErrors};
use std::os::fd::BorrowedFd;

/// The real-time request for the controller's thread. `spin` runs at
/// SCHED_OTHER: a busy-polling SCHED_FIFO thread exhausts
/// sched_rt_runtime_us and gets the whole CPU's real-time class (the plant
/// too) throttled. Says so unless `quiet`.
pub(crate) fn rt_request(cfg: &loop_core::Config, quiet: bool) -> RtRequest {
    let mut request = RtRequest::from_config(&cfg.rt, false);
    if cfg.controller.wait == WaitStrategy::Spin && request.fifo_priority.take().is_some() && !quiet
    {
        eprintln!(
            "controller: rt: sched-fifo not requested for `spin`: a busy-polling FIFO thread is throttled by sched_rt_runtime_us ({}); spinning at SCHED_OTHER",
            loop_platform::rt::rt_throttling()
        );
    }
    request
}

/// Outcome of one wait.
pub(crate) enum Waited<const N: usize> {
    /// The newest state that arrived.
    State(JointState<N>),
    /// No state until the give-up time: the plant is lost.
    Lost,
    /// A stop was requested (SIGINT/SIGTERM).
    Stop,
}

/// Receives everything waiting and keeps the newest; records the others as skipped.
#[inline]
fn receive_latest<const N: usize>(
    ports: &ControllerPorts<N>,
    cycle: &mut ControllerCycle,
    errors: &mut ReceiveErrors,
) -> Option<JointState<N>> {
    let mut latest: Option<JointState<N>> = None;
    while let Some(sample) = errors.receive(&ports.state_sub) {
        cycle.offer(&mut latest, sample);
    }
    latest
}

/// The controller's state wait (see the module documentation).
pub(crate) struct Waiter<'p> {
    strategy: WaitStrategy,
    /// The state listener's descriptor, borrowed from the ports.
    fd: BorrowedFd<'p>,
    early_ns: u64,
    period_ns: u64,
    /// The event wait's deadline (loop_platform::deadline): no timer on the wake path.
    timer: DeadlineTimer,
    /// Receive errors on the state subscriber, by cause.
    receive_errors: ReceiveErrors,
}

impl<'p> Waiter<'p> {
    /// A wait by `strategy` on `ports`' state listener; `hybrid` wakes
    /// `early_ns` before a state is due, states come every `period_ns`.
    pub(crate) fn new<const N: usize>(
        strategy: WaitStrategy,
        ports: &'p ControllerPorts<N>,
        early_ns: u64,
        period_ns: u64,
    ) -> Result<Waiter<'p>, ProcessError> {
        let timer = DeadlineTimer::for_loop()?;
        Ok(Waiter {
            strategy,
            fd: loop_platform::sys::listener_fd(&ports.state_listener),
            early_ns,
            period_ns,
            timer,
            receive_errors: ReceiveErrors::default(),
        })
    }

    /// The state subscriber's receive errors so far, by cause.
    pub(crate) fn receive_errors(&self) -> ReceiveErrors {
        self.receive_errors
    }

    /// The event wait's deadline from `now`: `give_up_at`, capped so that a
    /// signal that raced the wait is seen within 10 periods.
    fn event_deadline(&self, now: u64, give_up_at: u64) -> u64 {
        give_up_at.min(now + 10 * self.period_ns.max(1_000_000))
    }

    /// Waits for the next state until `give_up_at` (CLOCK_MONOTONIC ns).
    #[inline]
    pub(crate) fn wait<const N: usize>(
        &mut self,
        ports: &ControllerPorts<N>,
        give_up_at: u64,
        expected_at: Option<u64>,
        cycle: &mut ControllerCycle,
    ) -> Waited<N> {
        if self.strategy == WaitStrategy::Hybrid {
            if let Some(t) = expected_at {
                let wake = t.saturating_sub(self.early_ns);
                if wake > clock::now_ns() && wake < give_up_at {
                    let _ = clock::sleep_until(wake);
                }
            }
        }
        if self.strategy == WaitStrategy::Event {
            // Armed now, while the peer computes: off the latency path.
            let until = self.event_deadline(clock::now_ns(), give_up_at);
            self.timer.arm_at(until);
        }
        let mut polls = 0u32;
        loop {
            if let Some(s) = receive_latest(ports, cycle, &mut self.receive_errors) {
                return Waited::State(s);
            }
            if loop_platform::signals::stop_requested() {
                return Waited::Stop;
            }
            match self.strategy {
                WaitStrategy::Event => {
                    let now = clock::now_ns();
                    if now >= give_up_at {
                        return Waited::Lost;
                    }
                    if self.timer.armed_at().is_none_or(|a| a <= now) {
                        let until = self.event_deadline(now, give_up_at);
                        self.timer.arm_at(until);
                    }
                    if self.timer.wait_readable(self.fd) == Wake::Ready {
                        alloc_count::in_ipc(|| ipc::drain_listener(&ports.state_listener));
                    }
                }
                WaitStrategy::Spin | WaitStrategy::Hybrid => {
                    polls = polls.wrapping_add(1);
                    if polls.is_multiple_of(256) {
                        if clock::now_ns() >= give_up_at {
                            return Waited::Lost;
                        }
                        // Keep the event queue from filling while we poll.
                        alloc_count::in_ipc(|| ipc::drain_listener(&ports.state_listener));
                    }
                    std::hint::spin_loop();
                }
            }
        }
    }
}
