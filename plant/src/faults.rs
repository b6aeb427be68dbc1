//! Faults injected into the plant for tests (a late wake on every tick,
//! one stall), and the trace break of `--break-us`. None is active in a
//! normal run; each one that is says so on standard error.

use crate::args::PlantArgs;
use loop_platform::ftrace::TraceBreak;
use plant_report::{BreakReport, Stall};

/// Injected faults (none in normal runs), as given on the command line,
/// and the trace break of `--break-us`.
pub(crate) struct Faults {
    /// `--fault-wake-late-us`.
    pub(crate) wake_late_us: u64,
    /// `--fault-stall`.
    pub(crate) stall: Option<Stall>,
    /// `--break-us`, when the trace could be opened.
    pub(crate) trace_break: Option<TraceBreak>,
}

impl Faults {
    /// The faults `args` ask for, each announced, and the trace break with
    /// its report (which says why, when the trace could not be opened).
    pub(crate) fn from_args(args: &PlantArgs) -> (Faults, Option<BreakReport>) {
        if args.fault_wake_late_us > 0 {
            eprintln!(
                "plant: FAULT INJECTION: waking {} us after every tick",
                args.fault_wake_late_us
            );
        }
        if let Some(st) = args.fault_stall {
            eprintln!(
                "plant: FAULT INJECTION: stalling {} ms before tick {} of trial {}",
                st.ms, st.at.index, st.at.trial
            );
        }
        let (trace_break, break_report) = open_break(args);
        let faults = Faults {
            wake_late_us: args.fault_wake_late_us,
            stall: args.fault_stall,
            trace_break,
        };
        (faults, break_report)
    }

    /// What the trace break did: the open break's record, else the report
    /// of why none could be opened (None without `--break-us`).
    pub(crate) fn break_outcome(&self, opened: Option<BreakReport>) -> Option<BreakReport> {
        match &self.trace_break {
            Some(b) => Some(BreakReport {
                limit_us: b.limit_us(),
                hit: b.hit,
                problem: None,
            }),
            None => opened,
        }
    }
}

/// Opens the trace break of `--break-us`; a failure is reported, not fatal.
fn open_break(args: &PlantArgs) -> (Option<TraceBreak>, Option<BreakReport>) {
    let Some(limit_us) = args.break_us else {
        return (None, None);
    };
    let dir = match &args.trace_instance {
        Some(d) => Ok(d.clone()),
        None => loop_platform::ftrace::tracefs_root(),
    };
    let opened = dir.and_then(|d| {
        TraceBreak::open(&d, limit_us)
            .map_err(|e| format!("cannot open {}/trace_marker: {e}", d.display()))
    });
    let report = |problem| BreakReport {
        limit_us,
        hit: None,
        problem,
    };
    match opened {
        Ok(b) => (Some(b), Some(report(None))),
        Err(e) => {
            if !args.quiet {
                eprintln!("plant: --break-us: {e}; going on without a trace");
            }
            (None, Some(report(Some(e))))
        }
    }
}
