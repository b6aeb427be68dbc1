//! cyclictest interop: run the real `cyclictest` (rt-tests) when it is
//! installed and parse its `-h` histogram; write our histograms in the same
//! text format so existing cyclictest/OSADL tooling can read them.

use loop_core::Config;
use loop_stats::{LatencyHistogram, StoredHistogram};
use std::process::Command;

/// Name of the histogram parsed from cyclictest.
pub const CYCLICTEST_WAKE: &str = "cyclictest_latency";

/// A parsed cyclictest histogram.
#[derive(Debug, Clone)]
pub struct Parsed {
    /// One histogram per cyclictest thread (ns, from 1 us buckets).
    pub threads: Vec<LatencyHistogram>,
    /// Samples beyond the histogram's range, per thread.
    pub overflows: Vec<u64>,
    /// `# Max Latencies` per thread (us), when present.
    pub max_us: Vec<u64>,
}

/// Parses cyclictest's `-h` output: lines `UUUUUU C0 C1 ...` (bucket in us,
/// one count column per thread) and the `# Total/Min/Avg/Max Latencies` and
/// `# Histogram Overflows` trailers. Overflowed samples are recorded at the
/// reported max (they are beyond the buckets, so their value is not known
/// better than that).
pub fn parse_histogram(text: &str) -> Result<Parsed, String> {
    let mut threads: Vec<LatencyHistogram> = Vec::new();
    let mut overflows = Vec::new();
    let mut max_us = Vec::new();
    let mut rows = 0usize;
    let nums = |rest: &str| -> Vec<u64> {
        rest.split_whitespace()
            .filter_map(|t| t.parse().ok())
            .collect()
    };
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = nums(rest);
        } else if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_us = nums(rest);
        } else if line.starts_with('#') || line.is_empty() {
            continue;
        } else if line.as_bytes()[0].is_ascii_digit() {
            let v = nums(line);
            let fields = line.split_whitespace().count();
            if v.len() != fields || v.len() < 2 {
                continue; // not a histogram row (e.g. a "T: 0 (...)" summary line)
            }
            if threads.is_empty() {
                threads = (1..v.len()).map(|_| LatencyHistogram::new()).collect();
            }
            if v.len() - 1 != threads.len() {
                return Err(format!(
                    "histogram row with {} columns, expected {}: {line}",
                    v.len() - 1,
                    threads.len()
                ));
            }
            for (h, &count) in threads.iter_mut().zip(&v[1..]) {
                if count > 0 {
                    h.record_n((v[0] * 1000).max(1), count);
                }
            }
            rows += 1;
        }
    }
    if rows == 0 {
        return Err("no histogram rows found (was cyclictest run with -h?)".into());
    }
    for (i, h) in threads.iter_mut().enumerate() {
        let n = overflows.get(i).copied().unwrap_or(0);
        let at = max_us.get(i).copied().unwrap_or(0).max(rows as u64) * 1000;
        if n > 0 {
            h.record_n(at, n);
        }
    }
    Ok(Parsed {
        threads,
        overflows,
        max_us,
    })
}

/// Writes histograms in cyclictest's `-h` text format: one column per
/// histogram, 1 us buckets up to `max_us`, then the usual trailers.
pub fn to_cyclictest_text(hists: &[StoredHistogram], max_us: u64) -> String {
    let decoded: Vec<LatencyHistogram> = hists
        .iter()
        .map(|h| h.decode().unwrap_or_default())
        .collect();
    let mut s = String::new();
    s.push_str("# cyclictest-compatible histogram written by puma-ilc-rt bench\n");
    for (i, h) in hists.iter().enumerate() {
        s.push_str(&format!("# column {}: {}\n", i + 1, h.name));
    }
    s.push_str("# Histogram\n");
    let mut counts: Vec<Vec<u64>> = vec![vec![0; max_us as usize + 1]; decoded.len()];
    let mut over = vec![0u64; decoded.len()];
    for (c, h) in decoded.iter().enumerate() {
        for v in h.inner().iter_recorded() {
            let us = v.value_iterated_to() / 1000;
            if us <= max_us {
                counts[c][us as usize] += v.count_at_value();
            } else {
                over[c] += v.count_at_value();
            }
        }
    }
    for b in 0..=max_us as usize {
        s.push_str(&format!("{b:06}"));
        for col in &counts {
            s.push_str(&format!(" {:06}", col[b]));
        }
        s.push('\n');
    }
    let row = |label: &str, f: &dyn Fn(&LatencyHistogram) -> u64| {
        let mut r = format!("# {label}:");
        for h in &decoded {
            r.push_str(&format!(" {:05}", f(h)));
        }
        r.push('\n');
        r
    };
    s.push_str(&row("Total", &|h| h.len()));
    s.push_str(&row("Min Latencies", &|h| {
        if h.is_empty() {
            0
        } else {
            h.inner().min() / 1000
        }
    }));
    s.push_str(&row("Avg Latencies", &|h| {
        if h.is_empty() {
            0
        } else {
            (h.inner().mean() / 1000.0) as u64
        }
    }));
    s.push_str(&row("Max Latencies", &|h| {
        if h.is_empty() {
            0
        } else {
            h.inner().max() / 1000
        }
    }));
    s.push_str("# Histogram Overflows:");
    for o in over {
        s.push_str(&format!(" {o:05}"));
    }
    s.push('\n');
    s
}

/// Runs the real cyclictest with the plant's period, core and priority, if
/// installed. Returns None (and why) when it is not.
pub fn run_cyclictest(cfg: &Config, duration_s: f64) -> Result<StoredHistogram, String> {
    let path = crate::load::which("cyclictest")
        .ok_or("cyclictest is not installed (Debian: apt-get install rt-tests)")?;
    let mut cmd = Command::new(path);
    crate::child::tie_to_this_process(&mut cmd);
    cmd.args(["-q", "-m", "-t", "1", "-h", "2000"])
        .arg(format!("-i{}", cfg.task.period_us))
        .arg(format!("-D{}", duration_s.ceil() as u64));
    if cfg.rt.plant_priority > 0 {
        cmd.arg(format!("-p{}", cfg.rt.plant_priority));
    }
    if cfg.rt.plant_cpu >= 0 {
        cmd.arg(format!("-a{}", cfg.rt.plant_cpu));
    }
    let out = cmd
        .output()
        .map_err(|e| format!("cyclictest failed to start: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "cyclictest failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let parsed = parse_histogram(&String::from_utf8_lossy(&out.stdout))?;
    let h = parsed
        .threads
        .into_iter()
        .next()
        .ok_or("cyclictest reported no thread")?;
    Ok(StoredHistogram::new(CYCLICTEST_WAKE, &h))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_through_the_text_format() {
        let mut h = LatencyHistogram::new();
        for us in [3u64, 3, 4, 10, 2500] {
            h.record(us * 1000 + 200);
        }
        let text = to_cyclictest_text(&[StoredHistogram::new("x", &h)], 2000);
        assert!(text.contains("# Histogram Overflows: 00001"), "{text}");
        assert!(text.contains("# Max Latencies: 02500"), "{text}");
        let p = parse_histogram(&text).unwrap();
        assert_eq!(p.threads.len(), 1);
        assert_eq!(p.threads[0].len(), 5);
        assert_eq!(p.overflows, vec![1]);
        let s = p.threads[0].summary();
        assert_eq!(s.min_ns, 3000);
        assert!(s.max_ns >= 2_499_000, "{}", s.max_ns);
    }
}

#[cfg(test)]
mod captured {
    use super::*;

    /// Real output of `cyclictest -q -m -t 1 -h 200 -i1000 -D3 -p80 -a1` on this project's VM.
    const SAMPLE: &str = include_str!("../../tests/data/cyclictest-h200-sample.txt");

    #[test]
    fn parses_a_captured_cyclictest_histogram() {
        let p = parse_histogram(SAMPLE).unwrap();
        assert_eq!(p.threads.len(), 1);
        // "# Total: 000002997" in buckets plus "# Histogram Overflows: 00003".
        assert_eq!(p.overflows, vec![3]);
        assert_eq!(p.max_us, vec![497]);
        let h = &p.threads[0];
        assert_eq!(h.len(), 2997 + 3);
        let s = h.summary();
        assert_eq!(s.min_ns, 7000, "# Min Latencies: 00007");
        assert!(
            (s.max_ns as f64 - 497_000.0).abs() < 500.0,
            "overflows recorded at the reported max: {}",
            s.max_ns
        );
        assert!(
            (s.mean_ns / 1000.0 - 17.0).abs() < 3.0,
            "# Avg Latencies: 00017 (overflows shift it a little): {}",
            s.mean_ns
        );
    }

    #[test]
    fn rejects_text_without_a_histogram() {
        assert!(parse_histogram(
            "# nothing here\nT: 0 ( 1) P:80 I:1000 C: 10 Min: 1 Act: 2 Avg: 3 Max: 4\n"
        )
        .is_err());
    }
}
