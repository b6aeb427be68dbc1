//! The progress of a run on standard error: an indicatif bar on a terminal
//! (a spinner for a run until stopped), one line per completed trial when
//! standard error is not a terminal (a log, CI).

use ilc::TrialMetrics;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

/// The progress display of one run.
pub struct RunProgress {
    bar: Option<ProgressBar>,
    total_trials: u32,
    shown: usize,
}

/// The figures of the last completed trial, for the bar's message.
fn last_text<const N: usize>(done: &[TrialMetrics<N>]) -> String {
    done.last().map_or("-".into(), |m| {
        let e: Vec<String> = m.max_abs_e.iter().map(|x| format!("{x:.2e}")).collect();
        e.join("/")
    })
}

impl RunProgress {
    /// For a run of `total_trials` (0: until stopped).
    pub fn new(total_trials: u32) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = if total_trials == 0 {
                ProgressBar::new_spinner().with_style(
                    ProgressStyle::with_template(
                        "{spinner} trial {pos} (until stopped: Ctrl-C)  {msg}  {elapsed}",
                    )
                    .expect("valid template"),
                )
            } else {
                ProgressBar::new(u64::from(total_trials)).with_style(
                    ProgressStyle::with_template("[{bar:30}] trial {pos}/{len}  {msg}  eta {eta}")
                        .expect("valid template")
                        .progress_chars("#>-"),
                )
            };
            b.set_draw_target(ProgressDrawTarget::stderr());
            b
        });
        RunProgress {
            bar,
            total_trials,
            shown: 0,
        }
    }

    /// The trials completed so far and the plant's miss counter.
    pub fn update<const N: usize>(&mut self, done: &[TrialMetrics<N>], misses: u32) {
        match &self.bar {
            Some(b) => {
                b.set_position(done.len() as u64);
                b.set_message(format!("last max|e| {}  misses {misses}", last_text(done)));
                b.tick();
            }
            None => {
                let of = match self.total_trials {
                    0 => String::new(),
                    n => format!("/{n}"),
                };
                for m in done.iter().skip(self.shown) {
                    let e: Vec<String> = m.max_abs_e.iter().map(|x| format!("{x:.3e}")).collect();
                    eprintln!(
                        "trial {}{of} done: max|e| {}, plant misses so far {misses}",
                        m.trial,
                        e.join(" ")
                    );
                }
            }
        }
        self.shown = done.len();
    }

    /// Leaves the bar's last state on the screen.
    pub fn finish(self) {
        if let Some(b) = self.bar {
            b.abandon();
        }
    }
}
