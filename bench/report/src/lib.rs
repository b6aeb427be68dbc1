//! The harness's report schemas, one home for all of them: what `bench
//! run`, `offline`, `watch`, the latency lab and the gate's sides write,
//! what the gate and its analysis read. With them, the files they are written to (atomic writes,
//! `metrics.csv`), the reader of any of them (`input`), where they were
//! measured (`provenance`) and their plots.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod cross_host;
pub mod files;
pub mod icount;
pub mod input;
pub mod jitter;
pub mod load;
pub mod observer;
pub mod plots;
pub mod provenance;
pub mod run;
pub mod scale;
pub mod side;
pub mod steps;
pub mod trace;
pub mod utc;
pub mod verdict;
pub mod watch;

/// A figure from JSON: `null`, which is how serde_json writes NaN (a ratio
/// or a rate over nothing), reads back as NaN.
pub(crate) fn nan_when_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::NAN))
}
