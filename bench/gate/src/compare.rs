//! `bench compare A/report.json B/report.json`: the deltas between two runs'
//! histograms, and a non-zero exit past a tolerance.

use loop_stats::{us, Series, StoredHistogram};
use serde_json::Value;
use std::path::PathBuf;

/// Arguments of `bench compare`.
#[derive(Debug, Clone, clap::Args)]
pub struct CompareArgs {
    /// The reference report.json.
    pub a: PathBuf,
    /// The report.json to judge against it.
    pub b: PathBuf,
    /// Allowed relative growth of p50 and p99 (0.25 = 25 %).
    #[arg(long, default_value_t = 0.25)]
    pub tolerance: f64,
    /// Growth under this many microseconds never counts (sub-microsecond noise).
    #[arg(long, default_value_t = 5.0, value_name = "US")]
    pub slack_us: f64,
}

/// Every stored histogram anywhere in a report (run, jitter or ci), by name;
/// later ones with the same name replace earlier ones.
pub fn histograms_in(v: &Value) -> Vec<StoredHistogram> {
    let mut out: Vec<StoredHistogram> = Vec::new();
    fn walk(v: &Value, out: &mut Vec<StoredHistogram>) {
        match v {
            Value::Object(m) => {
                if (m.contains_key("hdr_v2_compressed_base64") || m.contains_key("hdr_v2_base64"))
                    && m.contains_key("name")
                {
                    if let Ok(h) = serde_json::from_value::<StoredHistogram>(v.clone()) {
                        out.retain(|x| x.name != h.name);
                        out.push(h);
                    }
                    return;
                }
                for x in m.values() {
                    walk(x, out);
                }
            }
            Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
            _ => {}
        }
    }
    walk(v, &mut out);
    out
}

/// One compared figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Delta {
    /// Histogram.
    pub name: String,
    /// Percentile label.
    pub what: &'static str,
    /// Reference (ns).
    pub a: u64,
    /// Judged (ns).
    pub b: u64,
    /// Past the tolerance.
    pub regression: bool,
}

/// Compares the histograms both reports have.
pub fn compare(
    a: &[StoredHistogram],
    b: &[StoredHistogram],
    tolerance: f64,
    slack_us: f64,
) -> Vec<Delta> {
    let mut out = Vec::new();
    for ha in a {
        let Some(hb) = b.iter().find(|h| h.name == ha.name) else {
            continue;
        };
        for (what, x, y, gated) in [
            ("p50", ha.summary.p50_ns, hb.summary.p50_ns, true),
            ("p99", ha.summary.p99_ns, hb.summary.p99_ns, true),
            ("p99.9", ha.summary.p999_ns, hb.summary.p999_ns, false),
            ("max", ha.summary.max_ns, hb.summary.max_ns, false),
        ] {
            let limit = x as f64 * (1.0 + tolerance) + slack_us * 1000.0;
            // Slack is not something that regresses by growing.
            let regression = gated && !ha.is(Series::Slack) && y as f64 > limit;
            out.push(Delta {
                name: ha.name.clone(),
                what,
                a: x,
                b: y,
                regression,
            });
        }
    }
    out
}

/// The provenance of a report (`bench run`, `bench offline`, or the run
/// inside `bench jitter`).
fn provenance_of(v: &Value) -> Option<bench_report::provenance::Provenance> {
    let p = v
        .get("provenance")
        .or_else(|| v.pointer("/run/provenance"))?;
    serde_json::from_value(p.clone()).ok()
}

/// Why two reports' timing figures may not be comparable: they come from
/// different machines or kernels, or one does not say where it came from.
pub fn provenance_warnings(a: &Value, b: &Value) -> Vec<String> {
    match (provenance_of(a), provenance_of(b)) {
        (Some(pa), Some(pb)) => {
            let d = pa.machine_differences(&pb);
            if d.is_empty() {
                vec![]
            } else {
                vec![format!(
                    "A and B were measured on different machines or kernels ({}): timing differences may be the machine's, not the code's",
                    d.join("; ")
                )]
            }
        }
        (None, None) => vec!["neither report says where it was measured (no provenance)".into()],
        (None, _) => vec!["report A does not say where it was measured (no provenance)".into()],
        (_, None) => vec!["report B does not say where it was measured (no provenance)".into()],
    }
}

/// Runs `bench compare`; exit code 0 (within tolerance) or 1 (regression);
/// a report it cannot use is a [`bench_report::input::BadInput`] (exit 2).
pub fn run(args: &CompareArgs) -> anyhow::Result<u8> {
    let read = |p: &PathBuf| bench_report::input::read_json::<Value>(p, "a JSON report");
    let (va, vb) = (read(&args.a)?, read(&args.b)?);
    let (ha, hb) = (histograms_in(&va), histograms_in(&vb));
    if ha.is_empty() || hb.is_empty() {
        let empty = if ha.is_empty() { &args.a } else { &args.b };
        let why = "it holds no histogram (not a run, jitter or ci report)";
        return Err(bench_report::input::BadInput::new(empty, why).into());
    }
    for w in provenance_warnings(&va, &vb) {
        eprintln!("warning: {w}");
    }
    let deltas = compare(&ha, &hb, args.tolerance, args.slack_us);
    println!(
        "{:<26} {:>6} {:>10} {:>10} {:>9}",
        "histogram", "", "A (us)", "B (us)", "change"
    );
    for d in &deltas {
        let pct = if d.a == 0 {
            0.0
        } else {
            (d.b as f64 / d.a as f64 - 1.0) * 100.0
        };
        println!(
            "{:<26} {:>6} {:>10} {:>10} {:>+8.1}%{}",
            d.name,
            d.what,
            us(d.a),
            us(d.b),
            pct,
            if d.regression { "  REGRESSION" } else { "" }
        );
    }
    let misses = |v: &Value| {
        v.pointer("/plant/missed")
            .or_else(|| v.pointer("/run/plant/missed"))
            .and_then(Value::as_u64)
    };
    if let (Some(a), Some(b)) = (misses(&va), misses(&vb)) {
        println!("misses: A {a}, B {b}");
    }
    let bad: Vec<&Delta> = deltas.iter().filter(|d| d.regression).collect();
    if bad.is_empty() {
        println!(
            "within tolerance ({:.0} % + {} us on p50 and p99)",
            args.tolerance * 100.0,
            args.slack_us
        );
        Ok(0)
    } else {
        for d in &bad {
            eprintln!(
                "regression: {} {} grew from {} us to {} us (limit {:.1} us)",
                d.name,
                d.what,
                us(d.a),
                us(d.b),
                (d.a as f64 * (1.0 + args.tolerance) + args.slack_us * 1000.0) / 1000.0
            );
        }
        Ok(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use loop_stats::LatencyHistogram;

    fn hist(name: &str, values_us: &[u64]) -> StoredHistogram {
        let mut h = LatencyHistogram::new();
        for v in values_us {
            h.record(v * 1000);
        }
        StoredHistogram::new(name, &h)
    }

    #[test]
    fn deltas_against_known_data() {
        let a = vec![hist("x", &[10; 100]), hist("only_a", &[1])];
        let b_ok = vec![hist("x", &[13; 100])]; // +30 % but within 25 % + 5 us
        let b_bad = vec![hist("x", &[20; 100])]; // 20 > 10 * 1.25 + 5
        let d = compare(&a, &b_ok, 0.25, 5.0);
        assert_eq!(d.len(), 4, "only histograms both have");
        assert!(d.iter().all(|d| !d.regression));
        let d = compare(&a, &b_bad, 0.25, 5.0);
        let p50 = d.iter().find(|d| d.what == "p50").unwrap();
        assert!(p50.regression);
        assert!((p50.a as f64 - 10_000.0).abs() < 20.0 && (p50.b as f64 - 20_000.0).abs() < 30.0);
    }

    #[test]
    fn reports_from_different_machines_are_flagged() {
        let p = bench_report::provenance::Provenance::of(std::path::Path::new("/"), 0, Vec::new());
        let a = serde_json::json!({ "provenance": p });
        let mut q = p.clone();
        q.kernel_release = "0.0-other".into();
        let b = serde_json::json!({ "run": { "provenance": q } });
        assert!(provenance_warnings(&a, &a).is_empty());
        let w = provenance_warnings(&a, &b);
        assert_eq!(w.len(), 1);
        assert!(
            w[0].contains("kernel release") && w[0].contains("0.0-other"),
            "{w:?}"
        );
        let w = provenance_warnings(&a, &serde_json::json!({}));
        assert_eq!(
            w,
            vec!["report B does not say where it was measured (no provenance)"]
        );
    }

    #[test]
    fn finds_histograms_anywhere_in_a_report() {
        let h = hist("deep", &[5]);
        let v = serde_json::json!({"run": {"plant": {"histograms": [h]}}, "floor": hist("floor", &[1])});
        let names: Vec<String> = histograms_in(&v).into_iter().map(|h| h.name).collect();
        assert_eq!(names.len(), 2);
        assert!(names.contains(&"deep".to_string()) && names.contains(&"floor".to_string()));
    }
}
