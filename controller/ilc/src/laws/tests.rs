use super::*;
use crate::learning::Sums;
use crate::lockstep::{run_lockstep, run_lockstep_with_law, FaultPattern, Resume};
use crate::metrics::TrialMetrics;
use crate::metrics::TrialVerdict;
use arm::any_arm::ClosedFormPuma3;
use arm::{Arm, ArmError};

fn config(sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(None, &sets).unwrap()
}

/// A trial's figures, with its number left out.
fn figures(m: &TrialMetrics) -> ([f64; 3], [f64; 3], [f64; 3], u32) {
    (m.max_abs_e, m.rms_e, m.max_abs_ed, m.samples)
}

#[test]
fn pd_runs_every_trial_as_do_ilcs_first_to_the_last_bit() {
    let pd = run_lockstep(&config(&["controller.law=pd", "task.trials=4"]), |_| {}).unwrap();
    let doilc = run_lockstep(&config(&["task.trials=2"]), |_| {}).unwrap();
    assert_eq!(pd.metrics.len(), 4);
    for m in &pd.metrics {
        assert_eq!(figures(m), figures(&doilc.metrics[0]), "trial {}", m.trial);
    }
    // DO-ILC learns from its first trial; the baseline does not.
    assert!(doilc.metrics[1].max_abs_e[0] < pd.metrics[1].max_abs_e[0]);
    assert!(pd.next.memory.sums().iter().all(|s| *s == [0.0; 3]));
}

#[test]
fn pd_learns_nothing_in_robust_mode_either() {
    let cfg = config(&[
        "controller.law=pd",
        "controller.learning=robust",
        "task.trials=3",
    ]);
    let pd = run_lockstep(&cfg, |_| {}).unwrap();
    let first = figures(&pd.metrics[0]);
    assert!(pd.metrics.iter().all(|m| figures(m) == first));
}

#[test]
fn an_unknown_law_is_a_config_error_naming_the_key_the_value_and_the_known_laws() {
    let cfg = config(&["controller.law=nope"]);
    let err = check(&cfg).unwrap_err().to_string();
    assert_eq!(
        err,
        "config key `controller.law` = \"nope\": is not a law this build knows; the known laws: do-ilc, pd, noilc (docs/new-law.md adds one)"
    );
    let lockstep = run_lockstep(&cfg, |_| {}).unwrap_err().to_string();
    assert_eq!(lockstep, err);
    assert!(check(&config(&[])).is_ok());
    assert!(check(&config(&["controller.law=pd"])).is_ok());
}

/// Runs the law a registry's `with_law` built, offline, on the PUMA-3.
struct Offline<'a>(&'a Config);

impl OnLaw<3> for Offline<'_> {
    type Out = Result<Vec<TrialMetrics>, ArmError>;
    fn on<L: Law<3>>(self, law: L) -> Self::Out {
        let cfg = self.0;
        let arm = Arm::new(&cfg.model);
        let run = run_lockstep_with_law(
            cfg,
            arm,
            law,
            Resume::fresh(cfg),
            &FaultPattern::default(),
            |_| {},
        )?;
        Ok(run.metrics)
    }
}

/// docs/new-law.md's two Rust blocks, compiled as the page gives them
/// (`build.rs` extracts them): the file as a module, the registration
/// line in a registry of its own.
mod new_law_doc {
    use super::*;
    include!(concat!(env!("OUT_DIR"), "/new_law_doc.rs"));
}

#[test]
fn docs_new_law_md_adds_a_law_as_written() {
    assert_eq!(
        new_law_doc::KNOWN,
        ["offset"],
        "docs/new-law.md's registration line"
    );
    let cfg = config(&["controller.law=offset", "task.trials=10"]);
    let setup = |memory| LawSetup {
        model: ClosedFormPuma3,
        config: &cfg,
        memory,
    };
    let fresh = || crate::law::LearningMemory::new(cfg.ticks_per_trial());
    // The law is DO-ILC's torque plus the page's offset on every joint.
    struct FirstTorque;
    impl OnLaw<3> for FirstTorque {
        type Out = LawOutput<3>;
        fn on<L: Law<3>>(self, mut law: L) -> LawOutput<3> {
            law.update(0, &[3.0, 1.0, 3.0], &[12.0, 1.2, 4.9])
        }
    }
    let with_offset = new_law_doc::with_law(setup(fresh()), FirstTorque).unwrap();
    let plain = with_law(
        LawSetup {
            config: &config(&[]),
            ..setup(fresh())
        },
        FirstTorque,
    )
    .unwrap();
    for j in 0..3 {
        assert_eq!(
            with_offset.tau[j],
            plain.tau[j] + new_law_doc::offset::OFFSET_NM,
            "joint {j}"
        );
    }
    // It runs in the loop, and the learning takes the offset out.
    let runs = new_law_doc::with_law(setup(fresh()), Offline(&cfg))
        .unwrap()
        .unwrap();
    let paper = run_lockstep(&config(&["task.trials=10"]), |_| {}).unwrap();
    assert_ne!(
        figures(&runs[0]),
        figures(&paper.metrics[0]),
        "the offset shows in trial 1"
    );
    for j in 0..3 {
        assert!(
            runs[9].max_abs_e[j] < 0.5 * runs[0].max_abs_e[j],
            "joint {j}: {:?}",
            runs[9]
        );
    }
    // The page's law is refused by the shipped registry until it is registered.
    assert!(check(&cfg).is_err());
}

/// The baseline law, watched: each tick it computes goes into `ticks`,
/// with whether the shell reset it just before; its between-trials half
/// sleeps `delay` and keeps what was learned.
struct Watched {
    inner: ComputedTorquePd<3, ClosedFormPuma3>,
    reset_pending: bool,
    ticks: std::rc::Rc<std::cell::RefCell<Vec<(usize, bool)>>>,
    delay: std::time::Duration,
}

/// [`Watched`]'s between-trials half.
struct Sleeper(std::time::Duration);

impl BetweenTrials<3> for Sleeper {
    fn between_trials(&mut self, end: &TrialEnd<'_, 3>, next: &mut Sums<3>) -> TrialVerdict {
        std::thread::sleep(self.0);
        KeepLearned.between_trials(end, next)
    }
}

impl Law<3> for Watched {
    type BetweenTrials = Sleeper;
    fn between_trials_half(&self, _config: &Config) -> Sleeper {
        Sleeper(self.delay)
    }
    fn reset(&mut self) {
        self.reset_pending = true;
    }
    fn update(&mut self, n: usize, q: &[f64; 3], qd: &[f64; 3]) -> LawOutput<3> {
        let reset = std::mem::take(&mut self.reset_pending);
        self.ticks.borrow_mut().push((n, reset));
        self.inner.update(n, q, qd)
    }
    fn learn(&mut self, n: usize, z: &SVector<f64, 3>) {
        self.inner.learn(n, z)
    }
    fn memory(&self) -> &LearningMemory<3> {
        self.inner.memory()
    }
    fn swap_memory(&mut self, other: &mut LearningMemory<3>) {
        self.inner.swap_memory(other)
    }
}

/// Runs [`Watched`] offline over `cfg` with `faults`: the ticks it
/// computed, with their resets, and the run.
fn watched(
    cfg: &Config,
    faults: &FaultPattern,
    delay: std::time::Duration,
) -> (Vec<(usize, bool)>, crate::lockstep::LockstepResult) {
    let setup = LawSetup {
        model: ClosedFormPuma3,
        config: cfg,
        memory: LearningMemory::new(cfg.ticks_per_trial()),
    };
    let ticks = std::rc::Rc::default();
    let law = Watched {
        inner: ComputedTorquePd::configure(setup).unwrap(),
        reset_pending: false,
        ticks: std::rc::Rc::clone(&ticks),
        delay,
    };
    let arm = Arm::new(&cfg.model);
    let run = run_lockstep_with_law(cfg, arm, law, Resume::fresh(cfg), faults, |_| {}).unwrap();
    let ticks = ticks.borrow().clone();
    (ticks, run)
}

#[test]
fn the_shell_resets_the_law_before_the_first_tick_it_computes_in_each_attempt() {
    let cfg = config(&[
        "controller.law=pd",
        "task.trials=3",
        "task.trial-seconds=0.01",
    ]);
    // Trial 2's first two states never reach the controller.
    let mut faults = FaultPattern::default();
    for index in 0..2 {
        faults.skipped.insert(loop_core::TickId { trial: 2, index });
    }
    let (ticks, run) = watched(&cfg, &faults, std::time::Duration::ZERO);
    assert_eq!(run.metrics.len(), 3);
    let resets: Vec<usize> = ticks.iter().filter(|t| t.1).map(|t| t.0).collect();
    assert_eq!(resets, [0, 2, 0], "the first tick computed in each trial");
    assert_eq!(ticks.len(), 3 * 10 - 2);
}

#[test]
fn the_between_trials_half_is_timed_and_calls_past_the_budget_are_counted() {
    let faults = FaultPattern::default();
    let delay = std::time::Duration::from_millis(3);
    let budget = |ms: &str| {
        let key = format!("controller.between-trials-budget-ms={ms}");
        config(&["task.trials=4", "task.trial-seconds=0.01", &key])
    };
    let (_, tight) = watched(&budget("1"), &faults, delay);
    let t = tight.between_trials;
    assert_eq!(tight.metrics.len(), 4);
    assert_eq!(
        (t.calls, t.over_budget, t.budget_ns),
        (4, 4, 1_000_000),
        "{t:?}"
    );
    assert!(t.max_ns >= 3_000_000 && t.total_ns >= 12_000_000, "{t:?}");
    let (_, roomy) = watched(&budget("60000"), &faults, delay);
    let t = roomy.between_trials;
    assert_eq!((t.calls, t.over_budget), (4, 0), "{t:?}");
}

/// The paper's trial-40 max|e| (rad, docs/model.md): the target noilc must
/// reach by trial 4.
const PAPER_TRIAL_40: [f64; 3] = [7.85e-3, 2.38e-3, 2.07e-2];

/// An offline noilc run of `trials` on the PUMA-3, with `sets`.
fn noilc(trials: u32, sets: &[&str]) -> crate::lockstep::LockstepResult {
    let trials = format!("task.trials={trials}");
    let mut all = vec!["controller.law=noilc", trials.as_str()];
    all.extend_from_slice(sets);
    run_lockstep(&config(&all), |_| {}).unwrap()
}

/// The error norm of a trial: the RMS of e over the joints.
fn norm(m: &TrialMetrics) -> f64 {
    m.rms_e.iter().map(|r| r * r).sum::<f64>().sqrt()
}

#[test]
fn noilc_lowers_the_error_every_trial_and_reaches_the_paper_by_trial_4() {
    let run = noilc(10, &[]);
    for w in run.metrics.windows(2) {
        assert!(
            norm(&w[1]) < norm(&w[0]),
            "trial {}: {:?} after {:?}",
            w[1].trial,
            w[1].rms_e,
            w[0].rms_e
        );
    }
    let at = |k: usize| run.metrics[k - 1].max_abs_e;
    for j in 0..3 {
        assert!(
            at(4)[j] <= PAPER_TRIAL_40[j],
            "trial 4, joint {j}: {:?}",
            at(4)
        );
        assert!(at(10)[j] <= 1e-3, "trial 10, joint {j}: {:?}", at(10));
    }
    // Its memory changes between trials only, and the plant holds for it.
    assert!(run
        .metrics
        .iter()
        .all(|m| m.learning == Some(TrialVerdict::Learned)));
    assert_eq!(
        (run.between_trials.calls, run.between_trials_ns.len()),
        (10, 10)
    );
    assert_eq!(run.saturated, 0);
}

#[test]
fn noilc_learns_through_a_heavier_model_and_friction_off_by_half() {
    // The controller's inertia 1.2 times the plant's; its friction model
    // half and one and a half times the plant's.
    for scale in ["0.5", "1.5"] {
        let set = format!("controller.noilc-friction-scale={scale}");
        let run = noilc(8, &["model.body-scale=0.8333333333333334", &set]);
        for w in run.metrics.windows(2) {
            let (a, b) = (norm(&w[0]), norm(&w[1]));
            assert!(
                b <= 1.05 * a,
                "friction x{scale}: trial {} rose from {a} to {b}",
                w[1].trial
            );
        }
        let last = run.metrics[7].max_abs_e;
        for j in 0..3 {
            assert!(
                last[j] <= PAPER_TRIAL_40[j],
                "friction x{scale}: trial 8: {last:?}"
            );
        }
    }
}

#[test]
fn noilc_stays_within_a_fifth_of_its_best_trial_over_a_long_run() {
    let run = noilc(400, &[]);
    let last = run.metrics.last().unwrap().max_abs_e;
    for j in 0..3 {
        let best = run
            .metrics
            .iter()
            .map(|m| m.max_abs_e[j])
            .fold(f64::MAX, f64::min);
        assert!(
            last[j] <= 1.2 * best,
            "joint {j}: trial 400 {} against the best {best}",
            last[j]
        );
    }
    assert_eq!(run.saturated, 0);
}

#[test]
fn the_laws_that_make_the_plant_hold_are_the_ones_loop_core_names() {
    struct Holds;
    impl OnLaw<3> for Holds {
        type Out = bool;
        fn on<L: Law<3>>(self, _law: L) -> bool {
            L::HOLDS_BETWEEN_TRIALS
        }
    }
    for name in KNOWN {
        let cfg = config(&[&format!("controller.law={name}")]);
        let setup = LawSetup {
            model: ClosedFormPuma3,
            config: &cfg,
            memory: crate::law::LearningMemory::new(cfg.ticks_per_trial()),
        };
        let holds = with_law(setup, Holds).unwrap();
        assert_eq!(
            holds,
            loop_core::config::LAWS_THAT_HOLD.contains(name),
            "{name}"
        );
        assert_eq!(cfg.holds_between_trials(), holds, "{name}");
    }
}

#[test]
fn a_noilc_run_resumed_from_its_checkpoint_state_equals_the_uninterrupted_run() {
    let whole = noilc(6, &[]);
    let first = noilc(3, &[]);
    let cfg = config(&["controller.law=noilc", "task.trials=6"]);
    let rest =
        crate::lockstep::run_lockstep_from(&cfg, first.next, &FaultPattern::default(), |_| {})
            .unwrap();
    let resumed: Vec<_> = first
        .metrics
        .iter()
        .chain(&rest.metrics)
        .map(figures)
        .collect();
    let uninterrupted: Vec<_> = whole.metrics.iter().map(figures).collect();
    assert_eq!(resumed, uninterrupted);
}
