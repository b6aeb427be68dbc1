//! Latency statistics: hdrhistogram with nanosecond resolution and bounds
//! fixed up front (recording never allocates), percentile summaries, and
//! the base64 V2 encoding used in reports so that runs can be merged later;
//! the interval logs (`intervals`) and the bridge's report (`bridge_report`).

#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod bridge_report;
pub mod intervals;

use base64::Engine;
use hdrhistogram::serialization::{Deserializer, Serializer, V2DeflateSerializer};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Highest value a histogram records exactly (10 s); larger values saturate.
pub const MAX_TRACKABLE_NS: u64 = 10_000_000_000;

/// A nanosecond histogram with fixed bounds (1 ns .. 10 s, 3 significant digits).
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    hist: Histogram<u64>,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// Allocates the whole counts array now; [`LatencyHistogram::record`] never allocates.
    pub fn new() -> Self {
        let mut hist = Histogram::new_with_bounds(1, MAX_TRACKABLE_NS, 3).expect("valid bounds");
        hist.auto(false);
        LatencyHistogram { hist }
    }

    /// Records one value in ns (0 is recorded as 1 ns's bucket floor; values above 10 s saturate).
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.hist.saturating_record(ns);
    }

    /// Records `count` samples of one value (values above 10 s saturate).
    pub fn record_n(&mut self, ns: u64, count: u64) {
        self.hist.saturating_record_n(ns, count);
    }

    /// Records a signed difference; negative values (clock skew between cores
    /// should never give any) count as 0.
    #[inline]
    pub fn record_diff(&mut self, later: u64, earlier: u64) {
        self.record(later.saturating_sub(earlier));
    }

    /// The underlying histogram.
    pub fn inner(&self) -> &Histogram<u64> {
        &self.hist
    }

    /// Number of values recorded.
    pub fn len(&self) -> u64 {
        self.hist.len()
    }

    /// True when nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.hist.is_empty()
    }

    /// Empties it, keeping its counts array (no allocation).
    pub fn clear(&mut self) {
        self.hist.reset();
    }

    /// Adds another histogram's counts.
    pub fn merge(&mut self, other: &LatencyHistogram) {
        self.hist.add(&other.hist).expect("same bounds");
    }

    /// Encodes as compressed hdrhistogram V2 (deflate), base64: the
    /// encoding HdrHistogram's own tools (Java, Python `hdrh`, the log
    /// analyzers) read.
    pub fn to_base64(&self) -> String {
        let mut buf = Vec::new();
        V2DeflateSerializer::new()
            .serialize(&self.hist, &mut buf)
            .expect("serialize to memory");
        base64::engine::general_purpose::STANDARD.encode(buf)
    }

    /// Decodes hdrhistogram V2, compressed or not, from base64.
    pub fn from_base64(text: &str) -> Result<Self, String> {
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(text.trim())
            .map_err(|e| e.to_string())?;
        let h: Histogram<u64> = Deserializer::new()
            .deserialize(&mut bytes.as_slice())
            .map_err(|e| format!("{e:?}"))?;
        let mut out = Self::new();
        out.hist.add(&h).map_err(|e| format!("{e:?}"))?;
        Ok(out)
    }

    /// The percentile distribution as HdrHistogram's
    /// `outputPercentileDistribution` prints it (a `.hgrm` file, which the
    /// HdrHistogram plotter reads), values in microseconds, 5 steps per
    /// halving of the remaining tail.
    pub fn percentile_distribution(&self) -> String {
        let h = &self.hist;
        let mut s = format!(
            "{:>12} {:>14} {:>10} {:>14}\n\n",
            "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
        );
        let mut total = 0u64;
        if !h.is_empty() {
            for v in h.iter_quantiles(5) {
                total += v.count_since_last_iteration();
                let value = h.highest_equivalent(v.value_iterated_to()) as f64 / 1e3;
                let q = v.quantile_iterated_to();
                if q < 1.0 {
                    let inv = 1.0 / (1.0 - q);
                    s.push_str(&format!("{value:12.3} {q:2.12} {total:10} {inv:14.2}\n"));
                } else {
                    s.push_str(&format!("{value:12.3} {q:2.12} {total:10}\n"));
                }
            }
        }
        let (mean, sd, max) = if h.is_empty() {
            (0.0, 0.0, 0.0)
        } else {
            (h.mean() / 1e3, h.stdev() / 1e3, h.max() as f64 / 1e3)
        };
        s.push_str(&format!(
            "#[Mean    = {mean:12.3}, StdDeviation   = {sd:12.3}]\n#[Max     = {max:12.3}, Total count    = {:12}]\n#[Buckets = {:12}, SubBuckets     = {:12}]\n",
            h.len(),
            h.buckets(),
            sub_buckets(h.sigfig())
        ));
        s
    }

    /// The percentile summary.
    pub fn summary(&self) -> Summary {
        let h = &self.hist;
        let q = |x: f64| {
            if h.is_empty() {
                0
            } else {
                h.value_at_quantile(x)
            }
        };
        let over = |t: u64| self.count_over(t);
        Summary {
            count: h.len(),
            min_ns: if h.is_empty() { 0 } else { h.min() },
            mean_ns: if h.is_empty() { 0.0 } else { h.mean() },
            p50_ns: q(0.5),
            p90_ns: q(0.9),
            p99_ns: q(0.99),
            p999_ns: q(0.999),
            p9999_ns: q(0.9999),
            max_ns: if h.is_empty() { 0 } else { h.max() },
            over_100us: over(100_000),
            over_500us: over(500_000),
        }
    }

    /// Values above `threshold_ns`, at the histogram's resolution (0.1 %):
    /// values in the bucket that holds the threshold count as not above it.
    pub fn count_over(&self, threshold_ns: u64) -> u64 {
        let low = self.hist.next_non_equivalent(threshold_ns);
        if self.hist.is_empty() || self.hist.max() < low {
            0
        } else {
            self.hist.count_between(low, u64::MAX)
        }
    }
}

/// Sub-buckets per bucket of a histogram with `sigfig` significant digits
/// (the smallest power of two at or above 2 × 10^sigfig).
fn sub_buckets(sigfig: u8) -> u64 {
    (2 * 10u64.pow(u32::from(sigfig))).next_power_of_two()
}

/// Percentiles of one histogram (ns).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Samples.
    pub count: u64,
    /// Minimum.
    pub min_ns: u64,
    /// Mean.
    pub mean_ns: f64,
    /// Median.
    pub p50_ns: u64,
    /// 90th percentile.
    pub p90_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// 99.99th percentile.
    pub p9999_ns: u64,
    /// Maximum.
    pub max_ns: u64,
    /// Samples over 100 us.
    pub over_100us: u64,
    /// Samples over 500 us.
    pub over_500us: u64,
}

/// A histogram as stored in a report: its name, summary and encoding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredHistogram {
    /// What it measures.
    pub name: String,
    /// Percentiles.
    pub summary: Summary,
    /// Compressed hdrhistogram V2, base64 (reports before it was compressed
    /// called it `hdr_v2_base64` and held plain V2; both decode).
    #[serde(alias = "hdr_v2_base64")]
    pub hdr_v2_compressed_base64: String,
}

/// The loop's histograms, by what they measure. Reports store a histogram
/// under its [`name`](Series::name), so files stay readable by other tools;
/// code finds one by variant ([`find`]), never by a spelled-out name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Series {
    /// Plant: t_wake − t_sched.
    PlantWakeLatency,
    /// Plant: time computing in a cycle (publish part + integration), waits excluded.
    PlantCycleExec,
    /// Plant: torque arrival − t_publish.
    StateToTorque,
    /// Plant: deadline − torque arrival (answered ticks only).
    Slack,
    /// Controller: t_receive − t_publish.
    ControllerWakeLatency,
    /// Controller: t_send − t_receive.
    ControllerCompute,
}

impl Series {
    /// The plant's histograms, in its report's and interval log's order.
    pub const PLANT: [Series; 4] = [
        Series::PlantWakeLatency,
        Series::PlantCycleExec,
        Series::StateToTorque,
        Series::Slack,
    ];
    /// The controller's histograms, in its report's and interval log's order.
    pub const CONTROLLER: [Series; 2] = [Series::ControllerWakeLatency, Series::ControllerCompute];

    /// The name reports and interval logs carry.
    pub const fn name(self) -> &'static str {
        match self {
            Series::PlantWakeLatency => "plant_wake_latency",
            Series::PlantCycleExec => "plant_cycle_exec",
            Series::StateToTorque => "state_to_torque_latency",
            Series::Slack => "slack",
            Series::ControllerWakeLatency => "controller_wake_latency",
            Series::ControllerCompute => "controller_compute",
        }
    }
}

impl std::fmt::Display for Series {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The histogram of `series` among `hists`, if present.
pub fn find(hists: &[StoredHistogram], series: Series) -> Option<&StoredHistogram> {
    hists.iter().find(|h| h.is(series))
}

impl StoredHistogram {
    /// From a live histogram of one of the loop's series.
    pub fn of(series: Series, h: &LatencyHistogram) -> Self {
        Self::new(series.name(), h)
    }

    /// True when this is the histogram of `series`.
    pub fn is(&self, series: Series) -> bool {
        self.name == series.name()
    }

    /// From a live histogram.
    pub fn new(name: &str, h: &LatencyHistogram) -> Self {
        StoredHistogram {
            name: name.into(),
            summary: h.summary(),
            hdr_v2_compressed_base64: h.to_base64(),
        }
    }

    /// Decodes the histogram.
    pub fn decode(&self) -> Result<LatencyHistogram, String> {
        LatencyHistogram::from_base64(&self.hdr_v2_compressed_base64)
    }
}

/// Samples per window of a [`WindowedTail`] (1 s at the default 1 kHz).
pub const TAIL_WINDOW_SAMPLES: u32 = 1000;
/// Windows a [`WindowedTail`] keeps (about 4.5 h at 1 kHz); later windows are counted, not kept.
pub const TAIL_MAX_WINDOWS: usize = 16_384;
/// Largest top-k a [`WindowedTail`] tracks (windows up to 6400 samples at 1 %).
const TAIL_MAX_TOP: usize = 64;

/// The tail of a latency, window by window: for every window of
/// [`TAIL_WINDOW_SAMPLES`] consecutive samples, the value that the top 1 %
/// of the window reach or exceed (the k-th largest, k = window / 100).
///
/// One VM stall moves a whole run's p99 but only the windows it falls in, so
/// the median window's tail is a p99 that a few bad seconds cannot move,
/// while a regression that shows in every second still moves it. Recording
/// never allocates (a fixed top-k array and a preallocated list of windows)
/// and costs at most k compares per sample.
#[derive(Debug, Clone)]
pub struct WindowedTail {
    window: u32,
    k: usize,
    /// The k largest values of the current window, in descending order.
    top: [u64; TAIL_MAX_TOP],
    filled: usize,
    seen: u32,
    windows: Vec<u64>,
    dropped: u64,
}

impl Default for WindowedTail {
    fn default() -> Self {
        Self::new()
    }
}

impl WindowedTail {
    /// Windows of [`TAIL_WINDOW_SAMPLES`], at most [`TAIL_MAX_WINDOWS`] kept
    /// (the list is allocated now).
    pub fn new() -> Self {
        Self::with_window(TAIL_WINDOW_SAMPLES, TAIL_MAX_WINDOWS)
    }

    /// Windows of `window` samples (100 ..= 6400), at most `max_windows` kept.
    pub fn with_window(window: u32, max_windows: usize) -> Self {
        assert!(
            (100..=100 * TAIL_MAX_TOP as u32).contains(&window),
            "window of {window} samples is outside 100..=6400"
        );
        WindowedTail {
            window,
            k: (window / 100) as usize,
            top: [0; TAIL_MAX_TOP],
            filled: 0,
            seen: 0,
            windows: Vec::with_capacity(max_windows),
            dropped: 0,
        }
    }

    /// Records one sample (ns).
    #[inline]
    pub fn record(&mut self, ns: u64) {
        let k = self.k;
        if self.filled < k || ns > self.top[k - 1] {
            // insertion into the descending top-k
            let mut i = self.filled.min(k - 1);
            while i > 0 && self.top[i - 1] < ns {
                self.top[i] = self.top[i - 1];
                i -= 1;
            }
            self.top[i] = ns;
            self.filled = (self.filled + 1).min(k);
        }
        self.seen += 1;
        if self.seen == self.window {
            let tail = self.top[k - 1];
            // Preallocated: push never reallocates below capacity.
            if self.windows.len() < self.windows.capacity() {
                self.windows.push(tail);
            } else {
                self.dropped += 1;
            }
            self.seen = 0;
            self.filled = 0;
        }
    }

    /// Records a signed difference (negative counts as 0).
    #[inline]
    pub fn record_diff(&mut self, later: u64, earlier: u64) {
        self.record(later.saturating_sub(earlier));
    }

    /// The completed windows, for a report (a partial last window is left out).
    pub fn report(&self) -> WindowTails {
        WindowTails {
            window_samples: self.window,
            tails_ns: self.windows.clone(),
            windows_not_kept: self.dropped,
        }
    }
}

/// The per-window tails of one latency, as stored in a report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WindowTails {
    /// Samples per window.
    pub window_samples: u32,
    /// Each complete window's 1 % tail (ns), in time order.
    pub tails_ns: Vec<u64>,
    /// Windows completed after the list was full (not in `tails_ns`).
    pub windows_not_kept: u64,
}

impl WindowTails {
    /// Appends another run's windows (e.g. the floor before and after the loop).
    pub fn extend(&mut self, other: &WindowTails) {
        if self.window_samples == 0 {
            self.window_samples = other.window_samples;
        }
        self.tails_ns.extend_from_slice(&other.tails_ns);
        self.windows_not_kept += other.windows_not_kept;
    }

    /// The median window's tail (ns; the mean of the two middle windows for
    /// an even count), or None without a complete window.
    pub fn median_ns(&self) -> Option<f64> {
        let mut v = self.tails_ns.clone();
        if v.is_empty() {
            return None;
        }
        v.sort_unstable();
        let n = v.len();
        Some(if n % 2 == 1 {
            v[n / 2] as f64
        } else {
            (v[n / 2 - 1] as f64 + v[n / 2] as f64) / 2.0
        })
    }
}

/// Formats nanoseconds as microseconds with one decimal.
pub fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_keep_the_names_stored_reports_and_baselines_carry() {
        let names = Series::PLANT.map(Series::name);
        let want = [
            "plant_wake_latency",
            "plant_cycle_exec",
            "state_to_torque_latency",
            "slack",
        ];
        assert_eq!(names, want);
        let names = Series::CONTROLLER.map(Series::name);
        assert_eq!(names, ["controller_wake_latency", "controller_compute"]);
        let mut h = LatencyHistogram::new();
        h.record(1000);
        let hists = [StoredHistogram::of(Series::Slack, &h)];
        assert!(find(&hists, Series::Slack).is_some_and(|x| x.is(Series::Slack)));
        assert!(find(&hists, Series::StateToTorque).is_none());
    }

    #[test]
    fn percentiles_of_known_data() {
        let mut h = LatencyHistogram::new();
        for v in 1..=10_000u64 {
            h.record(v * 1000); // 1 us .. 10 ms
        }
        let s = h.summary();
        assert_eq!(s.count, 10_000);
        let close = |a: u64, b: u64| (a as f64 - b as f64).abs() <= b as f64 * 0.001 + 1.0;
        assert!(close(s.p50_ns, 5_000_000), "{}", s.p50_ns);
        assert!(close(s.p99_ns, 9_900_000), "{}", s.p99_ns);
        assert!(close(s.max_ns, 10_000_000), "{}", s.max_ns);
        assert_eq!(s.over_100us, 10_000 - 100);
        assert_eq!(s.over_500us, 10_000 - 500);
    }

    #[test]
    fn merge_equals_one_histogram_of_all_samples() {
        let (mut a, mut b, mut all) = (
            LatencyHistogram::new(),
            LatencyHistogram::new(),
            LatencyHistogram::new(),
        );
        for v in 0..5000u64 {
            let x = (v * 7919) % 100_000 + 1;
            if v % 3 == 0 {
                a.record(x)
            } else {
                b.record(x)
            }
            all.record(x);
        }
        // As across processes: each side travels as base64 V2, then they are merged.
        let mut merged = LatencyHistogram::from_base64(&a.to_base64()).unwrap();
        merged.merge(&LatencyHistogram::from_base64(&b.to_base64()).unwrap());
        assert_eq!(merged.inner(), all.inner());
        a.merge(&b);
        assert_eq!(a.inner(), all.inner());
    }

    #[test]
    fn base64_roundtrip_and_saturation() {
        let mut h = LatencyHistogram::new();
        h.record(20_000);
        h.record(MAX_TRACKABLE_NS * 5);
        let back = LatencyHistogram::from_base64(&h.to_base64()).unwrap();
        assert_eq!(back.inner(), h.inner());
        assert!(back.summary().max_ns >= MAX_TRACKABLE_NS - MAX_TRACKABLE_NS / 1000);
        assert!(LatencyHistogram::from_base64("not base64!").is_err());
    }

    #[test]
    fn reports_carry_the_compressed_encoding_and_still_read_the_plain_one() {
        use base64::Engine;
        let mut h = LatencyHistogram::new();
        for v in [1_000, 20_000, 20_000, 3_000_000] {
            h.record(v);
        }
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(h.to_base64())
            .unwrap();
        // The V2 compressed cookie, which Python's hdrh and the Java tools expect.
        assert_eq!(bytes[..4], [0x1c, 0x84, 0x93, 0x14]);
        let mut plain = Vec::new();
        hdrhistogram::serialization::V2Serializer::new()
            .serialize(h.inner(), &mut plain)
            .unwrap();
        let old = base64::engine::general_purpose::STANDARD.encode(plain);
        assert_eq!(
            LatencyHistogram::from_base64(&old).unwrap().inner(),
            h.inner()
        );
        // A report written before the rename still loads.
        let stored: StoredHistogram = serde_json::from_str(&format!(
            r#"{{"name":"x","summary":{},"hdr_v2_base64":"{old}"}}"#,
            serde_json::to_string(&h.summary()).unwrap()
        ))
        .unwrap();
        assert_eq!(stored.decode().unwrap().inner(), h.inner());
    }

    #[test]
    fn the_percentile_distribution_has_hdrhistograms_layout() {
        let mut h = LatencyHistogram::new();
        for v in 1..=1000u64 {
            h.record(v * 1_000);
        }
        let text = h.percentile_distribution();
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines[0].trim_start().starts_with("Value"));
        assert_eq!(lines[1], "");
        let first: Vec<&str> = lines[2].split_whitespace().collect();
        assert_eq!(first[0], "1.000");
        assert_eq!(first[2], "1");
        let rows: Vec<&&str> = lines.iter().filter(|l| !l.starts_with('#')).collect();
        let last: Vec<&str> = rows.last().unwrap().split_whitespace().collect();
        assert_eq!(last[1], "1.000000000000");
        assert_eq!(last[2], "1000");
        assert!(text.contains("Total count    =         1000]"), "{text}");
        assert!(text.contains("SubBuckets     =         2048]"), "{text}");
        assert_eq!(sub_buckets(2), 256);
    }

    #[test]
    fn windowed_tail_is_the_kth_largest_of_each_window() {
        let mut t = WindowedTail::with_window(100, 10);
        // window 1: 1..=100 shuffled -> k = 1: the largest, 100
        for v in (0..100u64).map(|i| (i * 37) % 100 + 1) {
            t.record(v);
        }
        // window 2: constant 5 with one spike of 1000 -> 1000
        for i in 0..100u64 {
            t.record(if i == 50 { 1000 } else { 5 });
        }
        // partial window: left out
        t.record(7);
        let r = t.report();
        assert_eq!(r.tails_ns, vec![100, 1000]);
        assert_eq!(r.window_samples, 100);

        let mut t = WindowedTail::with_window(1000, 10);
        for i in 0..1000u64 {
            t.record((i * 7919) % 1000 + 1); // a permutation of 1..=1000
        }
        // k = 10: the 10th largest of 1..=1000
        assert_eq!(t.report().tails_ns, vec![991]);
    }

    #[test]
    fn windowed_tail_median_ignores_a_minority_of_bad_windows() {
        let mut t = WindowedTail::with_window(100, 100);
        for w in 0..9u64 {
            for i in 0..100u64 {
                // windows 2, 5 and 6 have a 5 ms stall in 3 % of their samples
                let stall = (w == 2 || w == 5 || w == 6) && i % 33 == 0;
                t.record(if stall { 5_000_000 } else { 20_000 + i });
            }
        }
        let r = t.report();
        assert_eq!(r.tails_ns.len(), 9);
        assert_eq!(r.median_ns(), Some(20_099.0));
        let mut all = LatencyHistogram::new();
        for w in 0..9u64 {
            for i in 0..100u64 {
                let stall = (w == 2 || w == 5 || w == 6) && i % 33 == 0;
                all.record(if stall { 5_000_000 } else { 20_000 + i });
            }
        }
        // ... which the whole run's p99 does not
        assert!(all.summary().p99_ns > 4_000_000);
    }

    #[test]
    fn windowed_tail_keeps_its_capacity_and_counts_the_rest() {
        let mut t = WindowedTail::with_window(100, 2);
        for v in 0..500u64 {
            t.record(v);
        }
        let r = t.report();
        assert_eq!(r.tails_ns, vec![99, 199]);
        assert_eq!(r.windows_not_kept, 3);
        let mut both = r.clone();
        both.extend(&r);
        assert_eq!(both.tails_ns, vec![99, 199, 99, 199]);
        assert_eq!(both.median_ns(), Some(149.0));
        assert_eq!(WindowTails::default().median_ns(), None);
    }
}
