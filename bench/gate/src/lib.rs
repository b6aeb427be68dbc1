//! The CI gate and its analysis, as a library that reads reports and starts
//! no process: the checks against a stored baseline ([`checks`],
//! [`baselines`]) or an A/B base ([`shift`], [`judge`]), their JUnit and
//! Markdown ([`output`]), the distribution of every check over many runs
//! ([`stats`]), and the `trend` and `compare` of reports. `bench ci` runs
//! the measurements and hands them here.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod ab_report;
pub mod baselines;
pub mod checks;
pub mod compare;
pub mod judge;
pub mod output;
pub mod shift;
pub mod stats;
pub mod trend;
