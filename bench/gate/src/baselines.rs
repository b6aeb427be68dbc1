//! The gate's stored baselines: one file per machine, read, checked and
//! chosen by the machine's fingerprint.

use crate::checks::{Baseline, Check, Limits};
use anyhow::Context;
use bench_report::input::BadInput;
use bench_report::provenance::Fingerprint;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One attempt's measurement and verdicts, as written to `gate.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// From 1.
    pub attempt: u32,
    /// Where its report is.
    pub dir: PathBuf,
    /// Its checks.
    pub checks: Vec<Check>,
}

/// Reads and parses the baseline; a missing or damaged file is an error (exit 2).
pub fn read_baseline(path: &Path) -> anyhow::Result<Baseline> {
    let bytes = std::fs::read(path).map_err(|e| {
        BadInput::new(path, format!(
            "cannot read the baseline: {e} (run from the repository root, pass --baseline, or write one with --write-baseline)"
        ))
    })?;
    bench_report::input::parse_json(path, &bytes, "a gate baseline").map_err(|e| {
        BadInput::new(
            path,
            format!("the baseline is damaged or from another version ({}); write it again with --write-baseline", e.reason),
        )
        .into()
    })
}

/// The baselines at `path`: the file itself, or every `*.json` of the
/// folder, in name order. A damaged file is an error that names it.
pub fn read_baselines(path: &Path) -> anyhow::Result<Vec<(PathBuf, Baseline)>> {
    if !path.is_dir() {
        return Ok(vec![(path.to_path_buf(), read_baseline(path)?)]);
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("cannot read the baseline folder {}", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|f| read_baseline(&f).map(|b| (f, b)))
        .collect()
}

/// The baselines committed with the project (`bench/baselines/`).
pub fn committed_baselines() -> Vec<(PathBuf, Baseline)> {
    read_baselines(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../baselines"))
        .expect("the committed baselines parse")
}

/// What the gate judges against.
#[derive(Debug, Clone)]
pub struct Reference {
    /// The baseline whose stored figures are judged against (None: no
    /// baseline of this machine; only absolute rules are judged).
    pub baseline: Option<(PathBuf, Baseline)>,
    /// The limits in force.
    pub limits: Limits,
    /// What the verdict should say about the choice.
    pub notes: Vec<String>,
}

/// Picks this machine's baseline from `path` by fingerprint. With none:
/// no stored figures, and a note that says how to get them judged; with
/// `any_machine`, the only baseline there, whatever its machine.
pub fn choose_reference(
    path: &Path,
    here: &Fingerprint,
    any_machine: bool,
) -> anyhow::Result<Reference> {
    let all = read_baselines(path)?;
    if let Some(own) = all.iter().find(|(_, b)| b.fingerprint == *here) {
        return Ok(Reference {
            limits: own.1.limits.clone(),
            baseline: Some(own.clone()),
            notes: Vec::new(),
        });
    }
    if any_machine {
        let [one] = &all[..] else {
            anyhow::bail!(
                "--any-machine needs exactly one baseline, {} holds {}: pass --baseline FILE",
                path.display(),
                all.len()
            );
        };
        let note = format!(
            "baseline {} is of another machine ({}): judged anyway (--any-machine)",
            one.0.display(),
            here.differences(&one.1.fingerprint).join("; ")
        );
        return Ok(Reference {
            limits: one.1.limits.clone(),
            baseline: Some(one.clone()),
            notes: vec![note],
        });
    }
    let nearest = all
        .iter()
        .map(|(p, b)| (p, here.differences(&b.fingerprint)))
        .min_by_key(|(_, d)| d.len())
        .map(|(p, d)| format!("; nearest: {} ({})", p.display(), d.join("; ")))
        .unwrap_or_default();
    Ok(Reference {
        baseline: None,
        limits: default_limits(),
        notes: vec![format!(
            "no baseline of this machine ({}) in {}{nearest}. Not judged: instructions per step, \
             iceoryx2 allocations and system calls per cycle, compute percentiles. Judged: \
             allocations by project code, page faults, switches, the same-run floor ratios, \
             compute misses, the outcome. To judge everything here: `bench ci --against REV` \
             (A/B against a base revision, no stored figures), or write this machine's \
             baseline with `bench ci --write-baseline`",
            here.file_name().trim_end_matches(".json"),
            path.display()
        )],
    })
}

/// The limits the committed baseline carries (docs/ci-gate.md: how they were set).
pub fn default_limits() -> Limits {
    Limits {
        compute_factor: 2.0,
        compute_slack_us: 3.0,
        instructions_tolerance_percent: 2.0,
        ipc_allocations_margin_per_cycle: 0.1,
        switches_margin_per_cycle: 0.1,
        syscalls_margin_per_cycle: 0.5,
        max_plant_wake_p50_over_floor: 1.5,
        max_plant_wake_window_p99_over_floor: 5.0,
        max_state_to_torque_p50_over_pingpong: 2.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn committed_baselines_parse_carry_every_family_and_are_named_by_their_machine() {
        let all = committed_baselines();
        assert!(!all.is_empty());
        for (path, b) in all {
            assert_eq!(b.compute.len(), 2);
            assert_eq!(b.instructions.len(), 2);
            assert_eq!(b.hygiene.len(), 2);
            assert_eq!(
                b.limits,
                default_limits(),
                "the committed limits are the documented ones"
            );
            let name = path.file_name().unwrap().to_str().unwrap();
            assert_eq!(name, b.fingerprint.file_name(), "one file per fingerprint");
        }
    }

    #[test]
    fn this_machines_baseline_is_chosen_by_fingerprint_and_none_means_no_stored_figures() {
        let d = std::env::temp_dir().join(format!("ci-choose-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let (_, mut b) = committed_baselines().remove(0);
        let mut here = b.fingerprint.clone();
        here.kernel = "9.9.9-here".into();
        b.fingerprint.kernel = "1.1.1-other".into();
        let write = |b: &Baseline| {
            let text = serde_json::to_string(b).unwrap();
            std::fs::write(d.join(b.fingerprint.file_name()), text).unwrap()
        };
        write(&b);
        let r = choose_reference(&d, &here, false).unwrap();
        assert!(r.baseline.is_none());
        let note = &r.notes[0];
        assert!(
            note.contains("--against") && note.contains("--write-baseline"),
            "{note}"
        );
        assert!(
            note.contains("kernel"),
            "names the nearest one's differences: {note}"
        );
        // --any-machine takes the only one there.
        assert!(choose_reference(&d, &here, true)
            .unwrap()
            .baseline
            .is_some());
        let mut own = b.clone();
        own.fingerprint = here.clone();
        own.compute[0].p50_ns = 4242;
        write(&own);
        let r = choose_reference(&d, &here, false).unwrap();
        assert_eq!(r.baseline.unwrap().1.compute[0].p50_ns, 4242);
        // Two foreign baselines and --any-machine: which one? An error (exit 2).
        std::fs::remove_file(d.join(own.fingerprint.file_name())).unwrap();
        b.fingerprint.cpus = 64;
        write(&b);
        let e = choose_reference(&d, &here, true).unwrap_err();
        assert!(format!("{e:#}").contains("exactly one baseline"), "{e:#}");
        // A damaged file is named.
        std::fs::write(d.join("zz.json"), "{").unwrap();
        let e = choose_reference(&d, &here, false).unwrap_err();
        assert!(format!("{e:#}").contains("zz.json"), "{e:#}");
    }

    #[test]
    fn missing_and_damaged_baselines_are_errors() {
        let d = std::env::temp_dir().join(format!("ci-baseline-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let e = read_baseline(&d.join("none.json")).unwrap_err();
        assert!(
            format!("{e:#}").contains("cannot read the baseline"),
            "{e:#}"
        );
        std::fs::write(d.join("bad.json"), "{\"note\": 1").unwrap();
        let e = read_baseline(&d.join("bad.json")).unwrap_err();
        assert!(format!("{e:#}").contains("damaged"), "{e:#}");
    }
}
