//! The robust learning law at the scale of use: thousands of trials, offline
//! (docs/learning.md). Trials of 0.2 s keep each run to about 2 s; the
//! paper's law diverges on them after the same number of trials as on the
//! full 3 s trial (its best trial is 577 in both).

use controller::checkpoint;
use ilc::{run_lockstep, run_lockstep_from, run_lockstep_with_faults, FaultPattern};
use ilc::{TrialMetrics, TrialVerdict};
use loop_core::{Config, TickId};

const TRIALS: u32 = 2000;

fn cfg(extra: &[&str]) -> Config {
    let mut o = vec![
        format!("task.trials={TRIALS}"),
        "task.trial-seconds=0.2".to_string(),
    ];
    o.extend(extra.iter().map(|s| s.to_string()));
    Config::load(None, &o).unwrap()
}

fn score(e: &[f64; 3]) -> f64 {
    e.iter().fold(0.0f64, |a, &b| a.max(b))
}

/// (best trial, per joint: the worst max |e| after the best trial over the
/// best trial's, as the study's `growth` column). A law that converges, or
/// settles, stays near 1; one that diverges does not.
fn growth(m: &[TrialMetrics]) -> (TrialMetrics, [f64; 3]) {
    let best = *m
        .iter()
        .min_by(|a, b| score(&a.max_abs_e).total_cmp(&score(&b.max_abs_e)))
        .unwrap();
    let mut g = [1.0f64; 3];
    for t in m.iter().filter(|t| t.trial > best.trial) {
        for j in 0..3 {
            g[j] = g[j].max(t.max_abs_e[j] / best.max_abs_e[j]);
        }
    }
    (best, g)
}

/// Asserts that no joint grew past `limit` times its best after the best trial.
fn assert_bounded(g: &[f64; 3], limit: f64, best: &TrialMetrics, what: &str) {
    for (j, x) in g.iter().enumerate() {
        assert!(
            *x <= limit,
            "{what}, joint {}: after its best trial ({}) max |e| reached {x:.2} x the best",
            j + 1,
            best.trial
        );
    }
}

fn restores(m: &[TrialMetrics]) -> usize {
    m.iter()
        .filter(|t| matches!(t.learning, Some(TrialVerdict::RestoredBest { .. })))
        .count()
}

#[test]
fn paper_law_diverges_where_the_robust_law_stays_bounded() {
    let paper = run_lockstep(&cfg(&[]), |_| {}).unwrap();
    let (best, g) = growth(&paper.metrics);
    eprintln!("paper: growth {g:?}");
    assert!(
        g.iter().any(|&x| x > 5.0),
        "the paper's law was expected to diverge: best trial {} {:?}, growth {g:?}",
        best.trial,
        best.max_abs_e
    );
    let robust = run_lockstep(&cfg(&["controller.learning=robust"]), |_| {}).unwrap();
    let (best, g) = growth(&robust.metrics);
    eprintln!("robust: growth {g:?}");
    assert_bounded(&g, 2.0, &best, "robust");
    assert_eq!(robust.saturated, 0);
    assert_eq!(restores(&robust.metrics), 0, "the filter alone holds it");
    // And it learns better than the paper's law ever did.
    let paper_best = growth(&paper.metrics).0;
    assert!(score(&best.max_abs_e) < score(&paper_best.max_abs_e));
}

#[test]
fn supervisor_restores_the_best_memory_and_bounds_a_filter_that_is_too_open() {
    // A 300 Hz cutoff lets the growing band through (the study: it diverges
    // alone); the supervisor must catch it.
    let open = [
        "controller.learning=robust",
        "controller.q-filter-cutoff-hz=300",
    ];
    let unsupervised = {
        let mut o = open.to_vec();
        o.push("controller.supervisor-factor=1e12");
        run_lockstep(&cfg(&o), |_| {}).unwrap()
    };
    let (_, g_alone) = growth(&unsupervised.metrics);
    eprintln!("300 Hz, no supervisor: growth {g_alone:?}");
    assert!(
        g_alone.iter().any(|&x| x > 3.0),
        "300 Hz alone grows: {g_alone:?}"
    );
    let supervised = run_lockstep(&cfg(&open), |_| {}).unwrap();
    let n = restores(&supervised.metrics);
    assert!(n >= 1, "the supervisor never acted");
    let (best, g) = growth(&supervised.metrics);
    eprintln!("300 Hz, supervised: {n} restores, growth {g:?}");
    assert_bounded(&g, 3.0, &best, &format!("300 Hz supervised, {n} restores"));
    // A restore puts the best trial's memory back: the trial after it is the
    // best trial again, to the last bit.
    let m = &supervised.metrics;
    let i = m
        .iter()
        .position(|t| matches!(t.learning, Some(TrialVerdict::RestoredBest { .. })))
        .unwrap();
    let Some(TrialVerdict::RestoredBest { best_trial }) = m[i].learning else {
        unreachable!()
    };
    let replayed = &m[i + 1];
    let original = &m[best_trial as usize - 1];
    assert_eq!(
        replayed.max_abs_e, original.max_abs_e,
        "trial {} reran trial {best_trial}",
        replayed.trial
    );
    assert_eq!(replayed.rms_e, original.rms_e);
}

#[test]
fn an_outage_is_not_learned_from() {
    // 80 misses in a row in the middle of trial 5 (more than learn-max-misses = 50).
    let c = Config::load(
        None,
        &["controller.learning=robust".into(), "task.trials=8".into()],
    )
    .unwrap();
    let outage = FaultPattern {
        missed: (1200..1280)
            .map(|index| TickId { trial: 5, index })
            .collect(),
        skipped: (1200..1280)
            .map(|index| TickId { trial: 5, index })
            .collect(),
    };
    let clean = run_lockstep(&c, |_| {}).unwrap().metrics;
    let hit = run_lockstep_with_faults(&c, &outage, |_| {})
        .unwrap()
        .metrics;
    assert_eq!(
        hit[4].learning,
        Some(TrialVerdict::Discarded { misses: 80 })
    );
    assert_ne!(hit[4].bits(), clean[4].bits(), "the outage changed trial 5");
    // Trial 6 starts from trial 5's memory, as trial 5 of the clean run did:
    // the same trial to the last bit. Trials 7-8 follow the clean 6-7.
    for (h, c) in hit[5..].iter().zip(&clean[4..]) {
        assert_eq!(
            h.bits()[1..],
            c.bits()[1..],
            "trial {} = clean trial {}",
            h.trial,
            c.trial
        );
    }
    // The paper's law learns from it (its trial 6 is not the clean trial 5).
    let mut p = c.clone();
    p.controller.learning = loop_core::config::LearningMode::Paper;
    let paper = run_lockstep_with_faults(&p, &outage, |_| {})
        .unwrap()
        .metrics;
    assert_ne!(
        paper[5].bits()[1..],
        run_lockstep(&p, |_| {}).unwrap().metrics[4].bits()[1..]
    );
}

#[test]
fn robust_is_within_ten_percent_of_paper_at_trial_40() {
    let paper = run_lockstep(&Config::default(), |_| {}).unwrap().metrics;
    let robust = run_lockstep(
        &Config::load(None, &["controller.learning=robust".into()]).unwrap(),
        |_| {},
    )
    .unwrap()
    .metrics;
    for j in 0..3 {
        let (p, r) = (paper[39].max_abs_e[j], robust[39].max_abs_e[j]);
        assert!(
            r <= 1.1 * p,
            "joint {}: robust {r:.3e} vs paper {p:.3e}",
            j + 1
        );
    }
}

#[test]
fn a_resumed_robust_run_equals_an_uninterrupted_one() {
    // The too-open filter again, so the supervisor has a best memory and
    // uses it after the resume point.
    let open = [
        "controller.learning=robust",
        "controller.q-filter-cutoff-hz=300",
    ];
    let full = run_lockstep(&cfg(&open), |_| {}).unwrap().metrics;
    let first_restore = full
        .iter()
        .find(|t| matches!(t.learning, Some(TrialVerdict::RestoredBest { .. })))
        .expect("a restore happens")
        .trial;
    // Stop a little before the first restore: the best trial lies behind.
    let k = first_restore - 2;
    let mut head_cfg = cfg(&open);
    head_cfg.task.trials = k;
    let head = run_lockstep(&head_cfg, |_| {}).unwrap();
    let state = head.next.clone();
    assert!(state.best_memory.is_some() && state.supervisor.best.is_some());
    // Through a real checkpoint file: the last memory and the best memory.
    let path = std::env::temp_dir().join(format!("robust-resume-{}.json", std::process::id()));
    let payload = checkpoint::payload(&head_cfg, k, state.memory.sums())
        .with_supervisor(state.supervisor, state.best_memory.as_deref());
    checkpoint::save(&path, &payload).unwrap();
    let back = checkpoint::load(&path, &cfg(&open)).unwrap();
    let _ = std::fs::remove_file(&path);
    assert_eq!(back.best_sums, state.best_memory);
    assert_eq!(back.supervisor, state.supervisor);
    let resume = ilc::Resume {
        first_trial: back.completed_trials + 1,
        memory: ilc::LearningMemory::from_sums(back.sums),
        supervisor: back.supervisor,
        best_memory: back.best_sums,
    };
    let mut tail_cfg = cfg(&open);
    tail_cfg.task.trials = first_restore + 20;
    let tail = run_lockstep_from(&tail_cfg, resume, &FaultPattern::default(), |_| {}).unwrap();
    assert_eq!(tail.metrics.len() as u32, first_restore + 20 - k);
    for t in &tail.metrics {
        let u = &full[t.trial as usize - 1];
        assert_eq!(t.bits(), u.bits(), "trial {}", t.trial);
        assert_eq!(t.learning, u.learning, "trial {}", t.trial);
    }
    // Without the best memory the restore would put back something else.
    let forgetful = ilc::Resume {
        best_memory: None,
        ..head.next
    };
    let wrong = run_lockstep_from(&tail_cfg, forgetful, &FaultPattern::default(), |_| {}).unwrap();
    let after = (first_restore + 1 - (k + 1)) as usize;
    assert_ne!(
        wrong.metrics[after].bits(),
        full[first_restore as usize].bits()
    );
}
