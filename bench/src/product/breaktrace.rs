//! `bench run --break-us N`: the harness's half of the trace of a late tick
//! (the plant's half is `loop_platform::ftrace::TraceBreak`). Before the run, a
//! private ftrace instance is created with the scheduler events on; after
//! it, when the plant marked a tick, the trace is saved in the run folder
//! as `trace.txt` with `trace-summary.txt` beside it.

use bench_report::trace::TraceOutcome;
use loop_platform::ftrace::{self, TraceSession};
use std::path::Path;

/// A break being prepared: the session and the plant's extra arguments.
pub struct PreparedBreak {
    limit_us: u64,
    session: Option<TraceSession>,
    note: Option<String>,
}

impl PreparedBreak {
    /// Creates the instance (`puma-ilc-<pid>`); when tracing is impossible,
    /// says why and the run goes on without it.
    pub fn start(limit_us: u64) -> Self {
        match TraceSession::start(&format!("puma-ilc-{}", std::process::id())) {
            Ok(s) => PreparedBreak {
                limit_us,
                session: Some(s),
                note: None,
            },
            Err(e) => {
                eprintln!("note: --break-us: {e}; the run goes on without a trace");
                PreparedBreak {
                    limit_us,
                    session: None,
                    note: Some(e),
                }
            }
        }
    }

    /// The plant's arguments.
    pub fn plant_args(&self) -> Vec<String> {
        match &self.session {
            Some(s) => vec![
                "--break-us".into(),
                self.limit_us.to_string(),
                "--trace-instance".into(),
                s.dir.display().to_string(),
            ],
            None => vec![],
        }
    }

    /// After the run: saves the trace when the plant marked a tick.
    pub fn finish(self, plant: Option<&plant_report::PlantReport>, dir: &Path) -> TraceOutcome {
        let mut out = TraceOutcome {
            limit_us: self.limit_us,
            file: None,
            summary: None,
            note: self.note,
        };
        let Some(session) = self.session else {
            return out;
        };
        let b = plant.and_then(|p| p.break_trace.as_ref());
        if let Some(problem) = b.and_then(|b| b.problem.clone()) {
            out.note = Some(problem);
            return out;
        }
        if b.and_then(|b| b.hit).is_none() {
            out.note = Some(format!(
                "no tick passed {} us: no trace kept",
                self.limit_us
            ));
            return out;
        }
        match session.finish() {
            Ok(text) => {
                let file = dir.join("trace.txt");
                if let Err(e) = loop_platform::fsutil::write_atomic(&file, text.as_bytes()) {
                    out.note = Some(format!("could not write trace.txt: {e}"));
                    return out;
                }
                out.file = Some(file.display().to_string());
                out.summary = ftrace::summarize(&text);
                if out.summary.is_none() {
                    out.note = Some("the trace holds no mark (its buffer overflowed?)".into());
                }
                let _ = loop_platform::fsutil::write_atomic(
                    &dir.join("trace-summary.txt"),
                    summary_text(&out).as_bytes(),
                );
            }
            Err(e) => out.note = Some(e),
        }
        out
    }
}

/// The summary as printed and saved.
pub fn summary_text(o: &TraceOutcome) -> String {
    match (&o.summary, &o.note) {
        (Some(s), _) => {
            let mut t = format!(
                "late tick traced (limit {} us): {}\non CPU {}: the task that had the core before the marking thread: {}\nlast scheduler switches on CPU {} before the mark:\n",
                o.limit_us,
                s.mark,
                s.cpu,
                s.ran_before.as_deref().unwrap_or("none in the buffer"),
                s.cpu
            );
            for l in &s.last_switches {
                t.push_str("  ");
                t.push_str(l);
                t.push('\n');
            }
            t
        }
        (None, Some(n)) => format!("--break-us {}: {n}\n", o.limit_us),
        (None, None) => format!("--break-us {}: no trace\n", o.limit_us),
    }
}
