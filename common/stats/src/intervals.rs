//! Per-second interval histograms, built off the real-time thread, and the
//! HdrHistogram interval log (`.hlog`) they are written to.
//!
//! The real-time thread pushes one fixed-size record per cycle into a
//! wait-free ring ([`loop_platform::spsc`]); a housekeeping thread ([`DrainThread`])
//! pops them and feeds an [`IntervalSet`], which closes one window per
//! second of the loop's own clock. Each closed window becomes one line per
//! histogram in the log, tagged with the histogram's name, so that
//! HdrHistogram's log analyzers and Python's `hdrh` read it as they read a
//! Java-written log. Summed over the windows, every tag equals the report's
//! histogram of the same name.

use crate::LatencyHistogram;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// A value a cycle did not measure (a torque that never arrived, say).
pub const NONE: u64 = u64::MAX;

/// Length of one interval of the log: one second of the loop's clock.
pub const INTERVAL_NS: u64 = 1_000_000_000;

/// Records per ring between a real-time thread and its drain thread: about
/// 4 s at 1 kHz, while the drain thread wakes every 50 ms ([`DRAIN_POLL`]).
/// Small on purpose: the real-time thread streams through the ring, so its
/// size is cache the loop's own data loses.
pub const RING_RECORDS: usize = 4096;

/// How often a [`DrainThread`] wakes.
pub const DRAIN_POLL: Duration = Duration::from_millis(50);

/// `N` named histograms over one window of the loop's clock.
pub struct IntervalSet<const N: usize> {
    names: [&'static str; N],
    hists: Vec<LatencyHistogram>,
    window_start_ns: Option<u64>,
}

/// One closed window: its start (CLOCK_MONOTONIC, ns), its length and the
/// histograms, in the order of the names.
pub struct ClosedInterval<'a> {
    /// Start of the window (CLOCK_MONOTONIC, ns).
    pub start_ns: u64,
    /// Length of the window (ns); the last one of a run may be shorter.
    pub len_ns: u64,
    /// Names and histograms.
    pub series: Vec<(&'static str, &'a LatencyHistogram)>,
}

impl<const N: usize> IntervalSet<N> {
    /// Empty histograms for `names`.
    pub fn new(names: [&'static str; N]) -> Self {
        IntervalSet {
            names,
            hists: (0..N).map(|_| LatencyHistogram::new()).collect(),
            window_start_ns: None,
        }
    }

    /// Records one cycle at loop time `t_ns` ([`NONE`] = not measured).
    /// First closes, through `closed`, the window that `t_ns` lies past.
    pub fn record(
        &mut self,
        t_ns: u64,
        values: &[u64; N],
        closed: &mut impl FnMut(&ClosedInterval<'_>),
    ) {
        let start = *self.window_start_ns.get_or_insert(t_ns);
        if t_ns >= start + INTERVAL_NS {
            self.close(INTERVAL_NS, closed);
            // Windows stay aligned to the first one; an empty gap is skipped.
            self.window_start_ns = Some(start + (t_ns - start) / INTERVAL_NS * INTERVAL_NS);
        }
        for (h, &v) in self.hists.iter_mut().zip(values) {
            if v != NONE {
                h.record(v);
            }
        }
    }

    /// Closes the window in progress (at the end of a run), `until_ns` its end.
    pub fn finish(&mut self, until_ns: u64, closed: &mut impl FnMut(&ClosedInterval<'_>)) {
        if let Some(start) = self.window_start_ns {
            self.close(until_ns.saturating_sub(start).max(1), closed);
            self.window_start_ns = None;
        }
    }

    fn close(&mut self, len_ns: u64, closed: &mut impl FnMut(&ClosedInterval<'_>)) {
        let Some(start_ns) = self.window_start_ns else {
            return;
        };
        closed(&ClosedInterval {
            start_ns,
            len_ns,
            series: self.names.iter().copied().zip(self.hists.iter()).collect(),
        });
        for h in &mut self.hists {
            h.clear();
        }
    }
}

/// The offset from CLOCK_MONOTONIC to Unix time, read now (ns).
pub fn monotonic_to_unix_offset_ns() -> i128 {
    let unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i128);
    unix - loop_platform::clock::now_ns() as i128
}

/// One interval line of a `.hlog`.
#[derive(Debug, Clone, PartialEq)]
pub struct HlogLine {
    /// The histogram's name (`Tag=`).
    pub tag: String,
    /// Start (s; Unix time in a process's part log, since BaseTime in a run's log).
    pub start_s: f64,
    /// Length (s).
    pub len_s: f64,
    /// Largest value (us).
    pub max_us: f64,
    /// Compressed V2, base64.
    pub histogram: String,
}

impl HlogLine {
    /// The line of one histogram of a closed window (`offset_ns`: monotonic to Unix time).
    pub fn of(tag: &str, w: &ClosedInterval<'_>, h: &LatencyHistogram, offset_ns: i128) -> Self {
        HlogLine {
            tag: tag.into(),
            start_s: (w.start_ns as i128 + offset_ns) as f64 / 1e9,
            len_s: w.len_ns as f64 / 1e9,
            max_us: if h.is_empty() {
                0.0
            } else {
                h.inner().max() as f64 / 1e3
            },
            histogram: h.to_base64(),
        }
    }

    /// As written: `Tag=name,start,length,max,histogram`.
    pub fn to_text(&self) -> String {
        format!(
            "Tag={},{:.3},{:.3},{:.3},{}",
            self.tag, self.start_s, self.len_s, self.max_us, self.histogram
        )
    }

    /// Reads an interval line; None for a comment, the legend or a
    /// malformed line (a time or maximum that is not a finite, non-negative
    /// number, or a histogram that is not base64 text).
    pub fn parse(line: &str) -> Option<Self> {
        let rest = line.strip_prefix("Tag=")?;
        let mut f = rest.splitn(5, ',');
        let tag = f.next()?.to_string();
        let number = |s: Option<&str>| -> Option<f64> {
            s?.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
        };
        let start_s = number(f.next())?;
        let len_s = number(f.next())?;
        let max_us = number(f.next())?;
        let histogram = f.next()?.trim().to_string();
        let base64 = |c: char| c.is_ascii_alphanumeric() || "+/=".contains(c);
        if tag.is_empty() || histogram.is_empty() || !histogram.chars().all(base64) {
            return None;
        }
        Some(HlogLine {
            tag,
            start_s,
            len_s,
            max_us,
            histogram,
        })
    }
}

/// The legend line that follows the header of every `.hlog`.
pub const HLOG_LEGEND: &str =
    "\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\"";

/// The header of a `.hlog`: a comment, the format version, StartTime and,
/// when interval times are relative, BaseTime (both Unix seconds).
pub fn hlog_header(comment: &str, start_unix_s: f64, relative: bool) -> String {
    let mut s = format!(
        "#[{comment}]\n#[Histogram log format version 1.3]\n#[StartTime: {start_unix_s:.3} (seconds since epoch)]\n"
    );
    if relative {
        s.push_str(&format!(
            "#[BaseTime: {start_unix_s:.3} (seconds since epoch)]\n"
        ));
    }
    s.push_str("#[Interval_Max is in microseconds; values are nanoseconds]\n");
    s.push_str(HLOG_LEGEND);
    s.push('\n');
    s
}

/// Merges the part logs of a run's processes into one log whose interval
/// times are relative to the earliest start (BaseTime), ordered by start.
pub fn merge_hlogs(parts: &[&str], comment: &str) -> Option<String> {
    let mut lines: Vec<HlogLine> = parts
        .iter()
        .flat_map(|p| p.lines().filter_map(HlogLine::parse))
        .collect();
    let base = lines.iter().map(|l| l.start_s).reduce(f64::min)?;
    lines.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
    let mut out = hlog_header(comment, base, true);
    for mut l in lines {
        l.start_s -= base;
        out.push_str(&l.to_text());
        out.push('\n');
    }
    Some(out)
}

/// A process's part log: header at creation, one line per histogram per
/// closed window, flushed at every window (a crash loses at most one).
pub struct HlogFile {
    out: std::io::BufWriter<std::fs::File>,
    offset_ns: i128,
    /// Lines that could not be written (disk full, say): counted, not fatal.
    pub write_errors: u64,
    /// Interval lines written.
    pub lines: u64,
}

impl HlogFile {
    /// Creates the file and writes its header (absolute interval times).
    pub fn create(path: &std::path::Path, who: &str) -> std::io::Result<Self> {
        let offset_ns = monotonic_to_unix_offset_ns();
        let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
        let now = (loop_platform::clock::now_ns() as i128 + offset_ns) as f64 / 1e9;
        out.write_all(
            hlog_header(&format!("{who}: one interval per second"), now, false).as_bytes(),
        )?;
        out.flush()?;
        Ok(HlogFile {
            out,
            offset_ns,
            write_errors: 0,
            lines: 0,
        })
    }

    /// Writes one closed window.
    pub fn write(&mut self, w: &ClosedInterval<'_>) {
        let mut text = String::new();
        for (tag, h) in &w.series {
            text.push_str(&HlogLine::of(tag, w, h, self.offset_ns).to_text());
            text.push('\n');
        }
        match self
            .out
            .write_all(text.as_bytes())
            .and_then(|_| self.out.flush())
        {
            Ok(()) => self.lines += w.series.len() as u64,
            Err(_) => self.write_errors += 1,
        }
    }
}

/// A process's interval histograms and, when asked for, its part log.
pub struct HlogSink<const N: usize> {
    set: IntervalSet<N>,
    file: Option<HlogFile>,
    last_ns: u64,
}

/// What an [`HlogSink`] wrote, for the process's report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct HlogCounts {
    /// Interval lines written.
    pub lines: u64,
    /// Windows that could not be written.
    pub write_errors: u64,
}

impl<const N: usize> HlogSink<N> {
    /// Histograms named `names`; with a path, the part log is created now.
    pub fn new(
        names: [&'static str; N],
        path: Option<&std::path::Path>,
        who: &str,
    ) -> std::io::Result<Self> {
        Ok(HlogSink {
            set: IntervalSet::new(names),
            file: path.map(|p| HlogFile::create(p, who)).transpose()?,
            last_ns: 0,
        })
    }

    /// One cycle's values; `closed` also sees every window that closes.
    pub fn record(
        &mut self,
        t_ns: u64,
        values: &[u64; N],
        closed: &mut impl FnMut(&ClosedInterval<'_>),
    ) {
        self.last_ns = t_ns;
        let file = &mut self.file;
        self.set.record(t_ns, values, &mut |w| {
            if let Some(f) = file.as_mut() {
                f.write(w);
            }
            closed(w);
        });
    }

    /// Closes the last window (it ends one period after the last cycle).
    pub fn finish(
        &mut self,
        period_ns: u64,
        closed: &mut impl FnMut(&ClosedInterval<'_>),
    ) -> HlogCounts {
        let file = &mut self.file;
        self.set.finish(self.last_ns + period_ns, &mut |w| {
            if let Some(f) = file.as_mut() {
                f.write(w);
            }
            closed(w);
        });
        self.file
            .as_ref()
            .map_or(HlogCounts::default(), |f| HlogCounts {
                lines: f.lines,
                write_errors: f.write_errors,
            })
    }
}

/// What a drain thread does with the records of a real-time thread. It is
/// made on the drain thread itself, so it may hold what cannot move
/// between threads (iceoryx2 ports).
pub trait RecordSink: 'static {
    /// The record the real-time thread pushes once per cycle.
    type Record: Send + 'static;
    /// What the sink hands back at the end.
    type Report: Send + 'static;
    /// One record, in order.
    fn take(&mut self, r: Self::Record);
    /// Called every poll ([`DRAIN_POLL`]), after the records of that poll,
    /// with the records the real-time thread dropped so far (ring full).
    fn idle(&mut self, _dropped: u64) {}
    /// The thread is stopping and every record is taken: close what is open.
    fn finish(self) -> Self::Report;
}

/// A housekeeping thread that drains a ring of records into a [`RecordSink`].
pub struct DrainThread<R: Send + 'static> {
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<Option<R>>>,
}

impl<R: Send + 'static> DrainThread<R> {
    /// Starts the thread on `cpus` (the housekeeping cores); `make` builds
    /// the sink there (None from `make`: nothing to do, the ring is drained
    /// and dropped).
    pub fn spawn<S: RecordSink<Report = R>>(
        name: &str,
        cpus: Vec<usize>,
        mut rx: loop_platform::spsc::Consumer<S::Record>,
        make: impl FnOnce() -> S + Send + 'static,
    ) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = loop_platform::rt::spawn_housekeeping(name, cpus, move || {
            let mut sink = make();
            loop {
                // Acquire: the records pushed before `stop` are visible below.
                let stopping = flag.load(Ordering::Acquire);
                while let Some(r) = rx.pop() {
                    sink.take(r);
                }
                sink.idle(rx.dropped());
                if stopping {
                    break;
                }
                std::thread::sleep(DRAIN_POLL);
            }
            Some(sink.finish())
        })?;
        Ok(DrainThread {
            stop,
            handle: Some(handle),
        })
    }

    /// Drains what is left, finishes the sink and returns its report.
    pub fn stop(mut self) -> Option<R> {
        self.stop.store(true, Ordering::Release);
        self.handle.take().and_then(|h| h.join().ok().flatten())
    }
}

impl<R: Send + 'static> Drop for DrainThread<R> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_close_each_second_and_sum_to_the_whole() {
        let mut set = IntervalSet::new(["a", "b"]);
        let mut whole = LatencyHistogram::new();
        let mut closed = Vec::new();
        let mut keep = |w: &ClosedInterval<'_>| {
            closed.push((
                w.start_ns,
                w.len_ns,
                w.series[0].1.len(),
                w.series[1].1.len(),
            ))
        };
        // 3.5 s at 1 kHz, b measured on every other tick.
        for i in 0..3500u64 {
            let t = 10_000 + i * 1_000_000;
            let b = if i % 2 == 0 { 5_000 } else { NONE };
            set.record(t, &[i, b], &mut keep);
            whole.record(i);
        }
        set.finish(10_000 + 3500 * 1_000_000, &mut keep);
        assert_eq!(
            closed,
            vec![
                (10_000, INTERVAL_NS, 1000, 500),
                (10_000 + INTERVAL_NS, INTERVAL_NS, 1000, 500),
                (10_000 + 2 * INTERVAL_NS, INTERVAL_NS, 1000, 500),
                (10_000 + 3 * INTERVAL_NS, INTERVAL_NS / 2, 500, 250),
            ]
        );
    }

    #[test]
    fn a_gap_skips_the_empty_windows_and_stays_aligned() {
        let mut set = IntervalSet::new(["a"]);
        let mut starts = Vec::new();
        let mut keep = |w: &ClosedInterval<'_>| starts.push(w.start_ns);
        set.record(0, &[1], &mut keep);
        set.record(3 * INTERVAL_NS + 7, &[1], &mut keep);
        set.finish(3 * INTERVAL_NS + 8, &mut keep);
        assert_eq!(starts, vec![0, 3 * INTERVAL_NS]);
    }

    #[test]
    fn lines_round_trip_and_merge_in_time_order() {
        let mut h = LatencyHistogram::new();
        h.record(12_345);
        let w = ClosedInterval {
            start_ns: 2_000_000_000,
            len_ns: INTERVAL_NS,
            series: vec![("x", &h)],
        };
        let line = HlogLine::of("x", &w, &h, 1_700_000_000_000_000_000);
        assert_eq!(HlogLine::parse(&line.to_text()), Some(line.clone()));
        assert_eq!(line.start_s, 1_700_000_002.0);
        assert!((line.max_us - 12.351).abs() < 0.01, "{}", line.max_us);
        assert_eq!(HlogLine::parse(HLOG_LEGEND), None);
        assert_eq!(HlogLine::parse("#[BaseTime: 1]"), None);
        let later = HlogLine {
            start_s: 1_700_000_003.0,
            tag: "y".into(),
            ..line.clone()
        };
        let a = format!("{}{}\n", hlog_header("a", 1.0, false), later.to_text());
        let b = format!("{}{}\n", hlog_header("b", 1.0, false), line.to_text());
        let merged = merge_hlogs(&[&a, &b], "run").unwrap();
        let parsed: Vec<HlogLine> = merged.lines().filter_map(HlogLine::parse).collect();
        assert_eq!(parsed.len(), 2);
        assert_eq!((parsed[0].tag.as_str(), parsed[0].start_s), ("x", 0.0));
        assert_eq!((parsed[1].tag.as_str(), parsed[1].start_s), ("y", 1.0));
        assert!(merged.contains("#[BaseTime: 1700000002.000"));
        assert_eq!(merge_hlogs(&["#[nothing]\n"], "run"), None);
    }
}
