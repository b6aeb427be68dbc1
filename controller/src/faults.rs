//! Faults injected into the controller for tests (a busy wait per cycle,
//! a bad torque every N answers, one hygiene regression per cycle). None
//! is active in a normal run; each one that is says so on standard error.

use crate::args::ControllerArgs;
use crate::hygiene_fault::Injector;
use controller_report::HygieneFault;
use loop_platform::clock;

/// Injected faults (all zero in normal runs).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Faults {
    /// Busy wait per cycle (ns).
    pub(crate) busy_ns: u64,
    /// A bad torque every this many answers (0: never).
    pub(crate) bad_torque_every: u64,
    /// One hygiene regression per cycle.
    pub(crate) hygiene: Option<HygieneFault>,
}

impl Faults {
    /// The faults `args` ask for, each announced.
    pub(crate) fn from_args(args: &ControllerArgs) -> Faults {
        if args.fault_busy_us > 0 {
            eprintln!(
                "controller: FAULT INJECTION: busy-waiting {} us in every cycle",
                args.fault_busy_us
            );
        }
        if args.fault_bad_torque_every > 0 {
            eprintln!(
                "controller: FAULT INJECTION: a bad torque every {} answers",
                args.fault_bad_torque_every
            );
        }
        if let Some(k) = args.fault_hygiene {
            eprintln!(
                "controller: FAULT INJECTION: one {} regression in every cycle",
                k.name()
            );
        }
        Faults {
            busy_ns: args.fault_busy_us * 1000,
            bad_torque_every: args.fault_bad_torque_every,
            hygiene: args.fault_hygiene,
        }
    }

    /// The hygiene injector, set up before the loop (None without one).
    pub(crate) fn injector(&self, holder_cpus: Vec<usize>) -> std::io::Result<Option<Injector>> {
        self.hygiene
            .map(|k| Injector::new(k, holder_cpus))
            .transpose()
    }

    /// The injected faults of one answer (`answered` torques sent before
    /// it): busy-wait to `t_receive + busy`, the hygiene regression, a bad
    /// torque every N answers.
    pub(crate) fn apply<const N: usize>(
        &self,
        mut tau: [f64; N],
        t_receive: u64,
        answered: u64,
        injector: Option<&mut Injector>,
    ) -> [f64; N] {
        if self.busy_ns > 0 {
            while clock::now_ns() < t_receive + self.busy_ns {
                std::hint::spin_loop();
            }
        }
        if let Some(inj) = injector {
            inj.cycle();
        }
        if self.bad_torque_every > 0 && (answered + 1).is_multiple_of(self.bad_torque_every) {
            let k = (answered + 1) / self.bad_torque_every;
            let joint = (k % N as u64) as usize;
            tau[joint] = [f64::NAN, f64::INFINITY, 1e9][(k % 3) as usize];
        }
        tau
    }
}
