use super::*;
use crate::lockstep::{run_lockstep, run_lockstep_with_law, FaultPattern, Resume};
use crate::metrics::TrialMetrics;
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
    let cfg = config(&["controller.law=noilc"]);
    let err = check(&cfg).unwrap_err().to_string();
    assert_eq!(
        err,
        "config key `controller.law` = \"noilc\": is not a law this build knows; the known laws: do-ilc, pd (docs/new-law.md adds one)"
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
