//! The controller's reporter: a normal-priority housekeeping thread that
//! turns the real-time thread's tick records into trial metrics, keeps a
//! shadow of the learning memory (the same additions in the same order, so
//! the same bits), runs the law's between-trials half and writes the
//! checkpoint, the metrics lines and the interval log. The real-time thread
//! and the reporter talk through wait-free rings only ([`TickRecord`]s one
//! way, learning memories both ways), so nothing on the real-time path
//! allocates, locks or does I/O.

use crate::args::TrialRows;
use crate::checkpoint;
use ilc::law::LearningMemory;
use ilc::laws::{BetweenTrials, BetweenTrialsTime, TrialEnd};
use ilc::lockstep::Resume;
use ilc::metrics::TrialVerdict;
use ilc::metrics::{ErrorTrace, MetricsAccumulator, TrialMetrics};
use loop_core::Config;
use loop_platform::spsc;
use loop_stats::intervals::{HlogCounts, HlogSink, NONE};
use loop_stats::Series;
use nalgebra::SVector;
use std::path::PathBuf;
use std::time::Duration;

/// What a [`TickRecord`] tells the reporter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum RecordKind {
    /// One answered tick's errors and z; `end` on the trial's last tick.
    Sample { end: bool },
    /// The trial in progress was abandoned: discard its partial sums.
    Abandon,
    /// Close the trial now. Carries no sample. Paper mode sends it when the
    /// trial ended without its last tick reaching the controller; robust
    /// mode sends it for every trial, once the plant has said how many
    /// misses the trial had, and waits for the next memory.
    Close { misses: u32 },
}

/// Memories travelling between the real-time thread and the reporter, in
/// rings that never allocate: a few buffers circulate, none is freed on the
/// real-time thread.
pub(crate) const MEMORY_RING: usize = 4;

/// What the real-time cycle of an arm of `N` joints hands the reporter, per tick.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TickRecord<const N: usize> {
    pub(crate) trial: u32,
    pub(crate) index: u32,
    pub(crate) kind: RecordKind,
    pub(crate) e: SVector<f64, N>,
    pub(crate) ed: SVector<f64, N>,
    pub(crate) z: SVector<f64, N>,
    /// The state's scheduled tick (the interval clock; 0 in a marker).
    pub(crate) t_ns: u64,
    /// Wake latency and compute time (ns), in [`SERIES`] order.
    pub(crate) timings: [u64; 2],
}

/// The histograms of the controller's interval log, in `TickRecord::timings` order.
pub(crate) const SERIES: [&str; 2] = [Series::CONTROLLER[0].name(), Series::CONTROLLER[1].name()];

impl<const N: usize> TickRecord<N> {
    /// A record that carries no sample (an abandon or a close).
    pub(crate) fn marker(trial: u32, kind: RecordKind) -> Self {
        TickRecord {
            trial,
            index: 0,
            kind,
            e: SVector::zeros(),
            ed: SVector::zeros(),
            z: SVector::zeros(),
            t_ns: 0,
            timings: [NONE; 2],
        }
    }
}

/// The real-time thread's halves of the memory rings.
pub(crate) struct RtMail<const N: usize> {
    pub(crate) from_reporter: spsc::Consumer<LearningMemory<N>>,
    pub(crate) back: spsc::Producer<LearningMemory<N>>,
    /// A memory is due from the reporter before the next trial may start.
    pub(crate) awaiting: bool,
    /// Memories received.
    pub(crate) received: u64,
}

impl<const N: usize> RtMail<N> {
    /// True when no memory is awaited; otherwise takes the awaited memory
    /// if it has arrived, swaps it into the law (O(1)) and hands the old
    /// buffer back, so nothing is freed on the real-time thread.
    #[inline]
    pub(crate) fn collect<L: ilc::laws::Law<N>>(&mut self, law: &mut L) -> bool {
        if !self.awaiting {
            return true;
        }
        let Some(mut m) = self.from_reporter.pop() else {
            return false;
        };
        law.swap_memory(&mut m);
        if let Err(m) = self.back.try_push(m) {
            // Cannot happen (fewer buffers circulate than the ring holds);
            // never free on the real-time thread.
            std::mem::forget(m);
        }
        self.awaiting = false;
        self.received += 1;
        true
    }
}

/// What the reporter produced.
pub(crate) struct ReporterResult<const N: usize> {
    pub(crate) trials: Vec<TrialMetrics<N>>,
    pub(crate) checkpoints: u32,
    pub(crate) metrics_lines_not_written: u64,
    pub(crate) metrics_rotations: u32,
    pub(crate) trials_elided: u64,
    pub(crate) interval_log: HlogCounts,
    pub(crate) between_trials: BetweenTrialsTime,
}

/// The reporter's two memory rings (its halves).
pub(crate) struct ReporterMail<const N: usize> {
    pub(crate) to_rt: spsc::Producer<LearningMemory<N>>,
    pub(crate) back: spsc::Consumer<LearningMemory<N>>,
}

/// Where the reporter writes: the checkpoint, the trial lines, the rows.
struct ReporterOutputs {
    cfg: Config,
    checkpoint: PathBuf,
    metrics: Option<loop_platform::fsutil::RotatingLines>,
    rows: TrialRows,
}

/// The reporter's state: it mirrors the real-time thread's learning memory
/// (the same additions in the same order, so the same bits), closes trials
/// (metrics, the between-trials half, checkpoint, output) and hands the real-time
/// thread the memories it waits for.
struct Reporter<const N: usize, B> {
    io: ReporterOutputs,
    /// The law's between-trials half.
    half: B,
    robust: bool,
    mail: ReporterMail<N>,
    /// Buffers for the next memory (returned by the real-time thread).
    spares: Vec<LearningMemory<N>>,
    /// The real-time thread's memory, as it learns during the trial.
    shadow: LearningMemory<N>,
    /// The memory the trial in progress started from.
    committed: LearningMemory<N>,
    acc: MetricsAccumulator<N>,
    /// The trial's errors, tick by tick, for the between-trials half.
    errors: ErrorTrace<N>,
    current: Option<u32>,
    out: ReporterResult<N>,
    /// Trials the report keeps (0: all; `--metrics-keep`).
    keep: usize,
}

impl<const N: usize, B: BetweenTrials<N>> Reporter<N, B> {
    fn robust(&self) -> bool {
        self.robust
    }

    /// One record from the real-time thread (`dropped`: records lost so far).
    fn handle(&mut self, r: TickRecord<N>, dropped: u64) -> Result<(), String> {
        let closing = matches!(r.kind, RecordKind::Close { .. });
        if r.kind == RecordKind::Abandon {
            // The trial is run again from its start: forget it, send its
            // starting memory back.
            self.shadow.copy_from(&self.committed);
            let _ = self.acc.finish(0);
            self.errors.clear();
            self.current = None;
            return self.send_committed();
        }
        if let (true, RecordKind::Close { misses }) = (self.robust(), r.kind) {
            // Robust: every trial is closed here, with its misses.
            return self.close(r.trial, u64::from(misses), dropped);
        }
        if let Some(c) = self.current.filter(|&c| c != r.trial || closing) {
            // Trial c ended without its last tick reaching us: close it now.
            self.close(c, 0, dropped)?;
        }
        if closing {
            return Ok(());
        }
        self.current = Some(r.trial);
        self.acc.push(&r.e, &r.ed);
        self.errors.record(r.index as usize, &r.e, &r.ed);
        self.shadow.add(r.index as usize, &r.z);
        if !self.robust() && r.kind == (RecordKind::Sample { end: true }) {
            self.close(r.trial, 0, dropped)?;
        }
        Ok(())
    }

    /// Hands the real-time thread a copy of `committed`, in a spare buffer.
    fn send_committed(&mut self) -> Result<(), String> {
        while let Some(b) = self.mail.back.pop() {
            self.spares.push(b);
        }
        let mut m = self.spares.pop().unwrap_or_else(|| self.committed.clone());
        m.copy_from(&self.committed);
        self.mail
            .to_rt
            .try_push(m)
            .map_err(|_| "the memory ring to the real-time thread is full".to_string())
    }

    /// Ends trial `trial`: metrics, the between-trials half's verdict (timed
    /// against its budget), the next memory (sent to the real-time thread in
    /// robust mode), the outputs.
    fn close(&mut self, trial: u32, misses: u64, dropped: u64) -> Result<(), String> {
        let mut m = self.acc.finish(trial);
        self.current = None;
        let robust = self.robust();
        let mut next = self.spares.pop().unwrap_or_else(|| self.committed.clone());
        let verdict = if dropped > 0 && robust {
            // The shadow misses records: learning from it would corrupt the memory.
            next.copy_from(&self.committed);
            TrialVerdict::Discarded { misses }
        } else {
            let end = TrialEnd {
                metrics: &m,
                misses,
                start: self.committed.sums(),
                learned: self.shadow.sums(),
                errors: &self.errors,
            };
            let time = &mut self.out.between_trials;
            let (verdict, past) = time.run(&mut self.half, &end, next.sums_mut());
            if let Some(ns) = past {
                eprintln!("controller: warning: {}", time.past_budget_line(trial, ns));
            }
            verdict
        };
        self.errors.clear();
        self.committed.copy_from(&next);
        self.shadow.copy_from(&next);
        self.spares.push(next);
        if robust {
            m.learning = Some(verdict);
            self.send_committed()?;
            say_verdict(&self.io.cfg, trial, verdict);
        }
        self.io
            .write(&m, &self.committed, &self.half, dropped, &mut self.out)?;
        self.out.trials.push(m);
        if self.keep > 0 && self.out.trials.len() > self.keep {
            // A run until stopped: the report keeps the last `keep` trials.
            let extra = self.out.trials.len() - self.keep;
            self.out.trials.drain(..extra);
            self.out.trials_elided += extra as u64;
        }
        self.out.metrics_rotations = self.io.metrics.as_ref().map_or(0, |f| f.rotations());
        Ok(())
    }
}

/// The robust law's log line for a trial not learned from as usual.
fn say_verdict(cfg: &Config, trial: u32, verdict: TrialVerdict) {
    let c = &cfg.controller;
    match verdict {
        TrialVerdict::Learned => {}
        TrialVerdict::Discarded { misses } => eprintln!(
            "controller: learning: trial {trial} had {misses} misses (more than controller.learn-max-misses = {}); its update is discarded, trial {} starts from trial {trial}'s memory",
            c.learn_max_misses,
            trial + 1
        ),
        TrialVerdict::RestoredBest { best_trial } => eprintln!(
            "controller: learning: max |e| stayed above {} x the best trial's for {} trials; restored the memory of trial {best_trial}",
            c.supervisor_factor, c.supervisor_trials
        ),
    }
}

impl ReporterOutputs {
    /// The checkpoint (unless records were lost), the trial line, the row.
    fn write<const N: usize, B: BetweenTrials<N>>(
        &mut self,
        m: &TrialMetrics<N>,
        memory: &LearningMemory<N>,
        half: &B,
        dropped: u64,
        out: &mut ReporterResult<N>,
    ) -> Result<(), String> {
        if dropped == 0 {
            let (state, best) = half.saved();
            let payload =
                checkpoint::payload(&self.cfg, m.trial, memory.sums()).with_supervisor(state, best);
            match checkpoint::save(&self.checkpoint, &payload) {
                Ok(()) => out.checkpoints += 1,
                Err(e) => eprintln!(
                    "controller: warning: cannot write the checkpoint {}: {e}",
                    self.checkpoint.display()
                ),
            }
        } else {
            eprintln!("controller: warning: the reporter fell behind; the checkpoint is not written (its memory would be incomplete)");
        }
        if let Some(f) = self.metrics.as_mut() {
            let line = serde_json::to_string(m).map_err(|e| e.to_string())?;
            // A metrics file that cannot be written (disk full) must not stop
            // the checkpoints: say it once, count the lines, go on.
            if let Err(e) = f.append(&line) {
                if out.metrics_lines_not_written == 0 {
                    eprintln!("controller: warning: cannot append to the metrics file: {e} (the trials stay in the report)");
                }
                out.metrics_lines_not_written += 1;
            }
        }
        if self.rows != TrialRows::Off {
            let joints = |v: &[f64; N]| v.map(|x| format!("{x:.3e}")).join(" ");
            let row = format!(
                "trial {:>3}: max|e| = {} rad, rms e = {} rad ({} samples)",
                m.trial,
                joints(&m.max_abs_e),
                joints(&m.rms_e),
                m.samples
            );
            if self.rows == TrialRows::Stderr {
                eprintln!("{row}");
            } else {
                println!("{row}");
            }
        }
        Ok(())
    }
}

/// The files the reporter writes.
pub(crate) struct ReporterFiles {
    /// `--metrics-out`, rotated at `--metrics-keep` lines.
    pub(crate) metrics_out: Option<PathBuf>,
    pub(crate) metrics_keep: u64,
    /// The checkpoint.
    pub(crate) checkpoint: PathBuf,
    /// `--hlog`.
    pub(crate) hlog: Option<PathBuf>,
}

/// The reporter thread: trial metrics, the law's between-trials half and
/// the checkpoint, outside the real-time path.
pub(crate) fn reporter<const N: usize, B: BetweenTrials<N>>(
    mut rx: spsc::Consumer<TickRecord<N>>,
    cfg: Config,
    mut half: B,
    start: Resume<N>,
    mail: ReporterMail<N>,
    files: ReporterFiles,
    rows: TrialRows,
) -> std::thread::JoinHandle<Result<ReporterResult<N>, String>> {
    let ReporterFiles {
        metrics_out,
        metrics_keep,
        checkpoint: checkpoint_path,
        hlog,
    } = files;
    // A housekeeping thread: SCHED_OTHER off the real-time core, whatever
    // policy the process was started with.
    let cpus = loop_platform::cpus::housekeeping(&cfg.rt);
    loop_platform::rt::spawn_housekeeping("ilc-reporter", cpus, move || {
        let metrics = match &metrics_out {
            Some(p) => Some(
                loop_platform::fsutil::RotatingLines::open(p, metrics_keep)
                    .map_err(|e| format!("cannot open {}: {e}", p.display()))?,
            ),
            None => None,
        };
        let period_ns = cfg.period_ns();
        // The interval log is a by-product: without it the run goes on.
        let mut intervals =
            HlogSink::new(SERIES, hlog.as_deref(), "controller").unwrap_or_else(|e| {
                eprintln!("controller: warning: cannot create the interval log: {e}");
                HlogSink::new(SERIES, None, "controller").expect("no file to create")
            });
        half.restore(start.supervisor, start.best_memory.as_deref());
        let between_trials = BetweenTrialsTime::of(&cfg);
        let robust = cfg.holds_between_trials();
        let ticks = cfg.ticks_per_trial();
        let mut rep = Reporter {
            io: ReporterOutputs {
                cfg,
                checkpoint: checkpoint_path,
                metrics,
                rows,
            },
            half,
            robust,
            mail,
            spares: vec![start.memory.clone(), start.memory.clone()],
            shadow: start.memory.clone(),
            committed: start.memory,
            acc: MetricsAccumulator::new(),
            errors: ErrorTrace::new(ticks),
            current: None,
            out: ReporterResult {
                trials: Vec::new(),
                checkpoints: 0,
                metrics_lines_not_written: 0,
                metrics_rotations: 0,
                trials_elided: 0,
                interval_log: HlogCounts::default(),
                between_trials,
            },
            keep: metrics_keep as usize,
        };
        loop {
            let r = match rx.pop() {
                Some(r) => r,
                None if !rx.producer_gone() => {
                    std::thread::sleep(Duration::from_millis(2));
                    continue;
                }
                // Gone: what it pushed between the pop above and leaving is
                // visible now, and must not be lost.
                None => match rx.pop() {
                    Some(r) => r,
                    None => {
                        // A trial cut short at shutdown is neither reported nor checkpointed.
                        rep.out.interval_log = intervals.finish(period_ns, &mut |_| {});
                        return Ok(rep.out);
                    }
                },
            };
            if r.t_ns != 0 {
                intervals.record(r.t_ns, &r.timings, &mut |_| {});
            }
            rep.handle(r, rx.dropped())?;
        }
    })
    .expect("spawn reporter thread")
}

/// The running reporter thread.
pub(crate) struct ReporterThread<const N: usize>(
    std::thread::JoinHandle<Result<ReporterResult<N>, String>>,
);

impl<const N: usize> ReporterThread<N> {
    /// Starts the reporter for a run of `args` from `start`, with the
    /// checkpoint at `checkpoint`; returns it with the real-time side of
    /// its ring and of the memory mailboxes. Start it before the real-time
    /// set-up, so that it keeps the normal policy.
    pub(crate) fn start<B: BetweenTrials<N>>(
        cfg: &Config,
        half: B,
        args: &crate::args::ControllerArgs,
        start: Resume<N>,
        checkpoint: PathBuf,
    ) -> (ReporterThread<N>, spsc::Producer<TickRecord<N>>, RtMail<N>) {
        let (tx, rx) = spsc::ring::<TickRecord<N>>(2 * cfg.ticks_per_trial() + 1024);
        let (to_rt, from_reporter) = spsc::ring::<LearningMemory<N>>(MEMORY_RING);
        let (back, returned) = spsc::ring::<LearningMemory<N>>(MEMORY_RING);
        let files = ReporterFiles {
            metrics_out: args.metrics_out.clone(),
            metrics_keep: args.metrics_keep,
            checkpoint,
            hlog: args.hlog.clone(),
        };
        let mail = ReporterMail {
            to_rt,
            back: returned,
        };
        let handle = reporter(rx, cfg.clone(), half, start, mail, files, args.trial_rows());
        let rt_mail = RtMail {
            from_reporter,
            back,
            awaiting: false,
            received: 0,
        };
        (ReporterThread(handle), tx, rt_mail)
    }

    /// Waits for the reporter to drain its ring and end; what it did.
    pub(crate) fn finish(self) -> Result<ReporterResult<N>, loop_transport::process::ProcessError> {
        use loop_transport::process::ProcessError;
        self.0
            .join()
            .map_err(|_| ProcessError::Other("reporter thread panicked".into()))?
            .map_err(ProcessError::Other)
    }
}
