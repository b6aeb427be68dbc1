use super::*;
use std::cell::Cell;

fn config(sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(None, &sets).unwrap()
}

fn start() -> DesiredSample<3> {
    DesiredSample {
        q: [0.1, 0.2, 0.3],
        qd: [1.0, 0.0, -1.0],
        qdd: [0.0; 3],
    }
}

/// A driver that counts what the shell called, around `inner`.
struct Counted<H> {
    inner: H,
    errors: Vec<HardwareError>,
    deactivated: bool,
}

impl<const N: usize, H: Hardware<N>> Hardware<N> for Counted<H> {
    fn activate(&mut self, s: &DesiredSample<N>) -> Result<(), HardwareError> {
        self.inner.activate(s)
    }
    fn begin_trial(&mut self, s: &DesiredSample<N>) -> Result<(), HardwareError> {
        self.inner.begin_trial(s)
    }
    fn read(&mut self, t: u64) -> Result<ArmState<N>, HardwareError> {
        self.inner.read(t)
    }
    fn write(&mut self, tau: &SVector<f64, N>, dt: f64) -> Result<(), HardwareError> {
        self.inner.write(tau, dt)
    }
    fn deactivate(&mut self) {
        self.deactivated = true;
    }
    fn on_error(&mut self, e: &HardwareError) {
        self.errors.push(*e);
    }
}

fn mock(sets: &[&str]) -> MockArm<3> {
    MockArm::new(&config(sets).plant)
}

#[test]
fn the_double_integrator_mock_integrates_unit_inertia_per_joint() {
    let mut m = mock(&[]);
    m.reset([0.0; 3], [0.0; 3]);
    let tau = SVector::from([1.0, -2.0, 0.0]);
    m.step(&tau, 0.5).unwrap();
    m.step(&tau, 0.5).unwrap();
    // q' = tau t = (1, -2, 0); q = 0.25 tau + 0.5 tau (semi-implicit Euler).
    assert_eq!(m.state().qd, SVector::from([1.0, -2.0, 0.0]));
    assert_eq!(m.state().q, SVector::from([0.75, -1.5, 0.0]));
    assert!(m.step(&SVector::from([f64::NAN, 0.0, 0.0]), 0.5).is_err());
    assert_eq!(
        m.state().q,
        SVector::from([0.75, -1.5, 0.0]),
        "a refused step changes nothing"
    );
}

#[test]
fn the_command_mock_takes_the_command_as_the_position_read_with_its_offset() {
    let mut m = mock(&["plant.mock-follow=\"command\"", "plant.mock-offset=0.25"]);
    m.reset([1.0; 3], [2.0; 3]);
    assert_eq!(m.state().q, SVector::from([1.25; 3]));
    m.step(&SVector::from([3.0, 4.0, 5.0]), 0.001).unwrap();
    assert_eq!(m.state().q, SVector::from([3.25, 4.25, 5.25]));
    assert_eq!(m.state().qd, SVector::from([0.0; 3]));
}

#[test]
fn a_run_of_the_mock_driver_is_replayed_by_its_arm_to_the_last_bit() {
    let cfg = config(&["plant.hardware=\"mock\""]);
    struct Take;
    impl OnHardware<3> for Take {
        type Out = Vec<ArmState<3>>;
        fn on<H: Hardware<3>>(self, mut hw: H) -> Vec<ArmState<3>> {
            hw.activate(&start()).unwrap();
            (0..50)
                .map(|k| {
                    let s = hw.read(k).unwrap();
                    hw.write(&SVector::from([k as f64, 1.0, -2.0]), 0.001)
                        .unwrap();
                    s
                })
                .collect()
        }
    }
    struct Replayed;
    impl OnSimulated<3> for Replayed {
        type Out = Vec<ArmState<3>>;
        fn on<S: SimulatedArm<3>>(self, mut arm: S) -> Vec<ArmState<3>> {
            arm.reset(start().q, start().qd);
            (0..50)
                .map(|k| {
                    let s = *arm.state();
                    arm.step(&SVector::from([k as f64, 1.0, -2.0]), 0.001)
                        .unwrap();
                    s
                })
                .collect()
        }
    }
    let sim = arm::Arm::new(&cfg.model);
    let setup = |c| HardwareSetup {
        simulator: sim.clone(),
        config: c,
    };
    let run = with_hardware(setup(&cfg), Take).unwrap();
    let replay = with_replay_arm(setup(&cfg), Replayed).unwrap().unwrap();
    assert_eq!(run, replay);
    // The simulator is not the mock: the same commands move it otherwise.
    let on_sim = with_hardware(setup(&config(&[])), Take).unwrap();
    assert_ne!(on_sim, run);
}

#[test]
fn an_unknown_driver_is_a_config_error_naming_the_key_the_value_and_the_known_ones() {
    let cfg = config(&["plant.hardware=\"ethercat\""]);
    assert_eq!(
        check(&cfg).unwrap_err().to_string(),
        "config key `plant.hardware` = \"ethercat\": is not a driver this build knows; the known drivers: sim, mock (docs/new-hardware.md adds one)"
    );
    let bad = Config::load(None, &["plant.hardware=\"Mock\"".into()]).unwrap_err();
    assert!(bad.to_string().contains("plant.hardware"), "{bad}");
}

/// A clock that moves `step_ns` each time it is read.
fn ticking(step_ns: u64) -> impl Fn() -> u64 {
    let t = Cell::new(0u64);
    move || {
        t.set(t.get() + step_ns);
        t.get()
    }
}

fn counted(fault: InjectedDriverFault) -> Counted<FaultyDriver<Simulated<3, MockArm<3>>>> {
    let inner = Simulated::new(mock(&[]));
    Counted {
        inner: FaultyDriver::new(inner, fault, std::time::Duration::from_micros(1)),
        errors: Vec::new(),
        deactivated: false,
    }
}

#[test]
fn the_watch_keeps_the_first_read_error_and_tells_the_driver() {
    let mut hw = counted(InjectedDriverFault::ReadError { at: 3 });
    let mut w = DriverWatch::new(1_000_000);
    assert!(w.activate(&mut hw, &start()));
    assert!(w.read(&mut hw, 0, ticking(10)).is_some());
    assert!(w.read(&mut hw, 1, ticking(10)).is_some());
    assert!(w.read(&mut hw, 2, ticking(10)).is_none());
    let f = w.failure().unwrap();
    assert_eq!((f.seq, f.call), (2, DriverCall::Read));
    assert_eq!(
        f.fault,
        DriverFault::Failed(HardwareError::Read("injected: no answer from the bus"))
    );
    assert_eq!(hw.errors.len(), 1);
    let r = w.report("mock");
    assert_eq!((r.reads, r.failed_call), (3, Some(DriverCall::Read)));
    assert_eq!(
        r.failure.as_deref(),
        Some("read at seq 2: read failed: injected: no answer from the bus")
    );
}

#[test]
fn the_watch_refuses_a_nan_state() {
    let mut hw = counted(InjectedDriverFault::NanState { at: 1 });
    let mut w = DriverWatch::new(1_000_000);
    assert!(w.read(&mut hw, 7, ticking(10)).is_none());
    assert_eq!(w.failure().unwrap().fault, DriverFault::NonFiniteState);
    assert_eq!(hw.errors, [HardwareError::Read("a NaN or infinite state")]);
}

#[test]
fn the_watch_counts_a_call_over_a_period_and_fails_one_past_the_limit() {
    let mut hw = counted(InjectedDriverFault::Activate);
    let period = 1_000_000;
    let mut w = DriverWatch::new(period);
    assert!(!w.activate(&mut hw, &start()), "activate was refused");
    assert_eq!(w.failure().unwrap().call, DriverCall::Activate);
    let mut w = DriverWatch::new(period);
    let tau = SVector::from([0.0; 3]);
    assert!(
        w.write(&mut hw, 0, &tau, 0.001, ticking(period)),
        "one period: on time"
    );
    assert!(
        w.write(&mut hw, 1, &tau, 0.001, ticking(period * 3 / 2)),
        "1.5 periods: late, counted"
    );
    assert_eq!(w.report("mock").calls_over_a_period, 1);
    assert!(w.failure().is_none());
    let limit = CALL_LIMIT_PERIODS * period;
    assert!(
        w.write(&mut hw, 2, &tau, 0.001, ticking(limit)),
        "at the limit: still on"
    );
    assert!(
        !w.write(&mut hw, 3, &tau, 0.001, ticking(limit + 1)),
        "past the limit: the end"
    );
    let f = w.failure().unwrap();
    assert_eq!(
        (f.seq, f.call, f.fault),
        (
            3,
            DriverCall::Write,
            DriverFault::Overran(limit + 1, CALL_LIMIT_PERIODS)
        )
    );
    assert_eq!(w.report("mock").worst_write_ns, limit + 1);
}

#[test]
fn a_simulated_drivers_late_calls_are_counted_and_end_nothing() {
    let sim = Simulated::<3, _>::new(mock(&[]));
    let drivers: [(&str, Option<u64>); 3] = [
        ("sim", sim.call_limit_periods()),
        ("mock", Hardware::<3>::call_limit_periods(&mock_driver())),
        (
            "a bus driver",
            counted(InjectedDriverFault::Activate).call_limit_periods(),
        ),
    ];
    assert_eq!(
        drivers,
        [
            ("sim", None),
            ("mock", None),
            ("a bus driver", Some(CALL_LIMIT_PERIODS))
        ]
    );
    let period = 1_000_000;
    let mut hw = Simulated::<3, _>::new(mock(&[]));
    let mut w = DriverWatch::new(period);
    assert!(w.activate(&mut hw, &start()));
    let tau = SVector::from([0.0; 3]);
    let stall = 10 * CALL_LIMIT_PERIODS * period;
    assert!(
        w.read(&mut hw, 0, ticking(stall)).is_some(),
        "a stalled read"
    );
    assert!(
        w.write(&mut hw, 0, &tau, 0.001, ticking(stall)),
        "a stalled write"
    );
    assert!(w.failure().is_none());
    let r = w.report("sim");
    assert_eq!((r.calls_over_a_period, r.worst_write_ns), (2, stall));
}

fn mock_driver() -> MockDriver<3, ()> {
    let c = config(&[]);
    MockDriver::configure(HardwareSetup {
        simulator: (),
        config: &c,
    })
    .unwrap()
}

#[test]
fn injected_faults_parse_and_a_bad_one_says_what_is_expected() {
    assert_eq!("activate".parse(), Ok(InjectedDriverFault::Activate));
    assert_eq!(
        "read-error:5".parse(),
        Ok(InjectedDriverFault::ReadError { at: 5 })
    );
    assert_eq!(
        "nan-state:1".parse(),
        Ok(InjectedDriverFault::NanState { at: 1 })
    );
    assert_eq!(
        "write-block:900:3".parse(),
        Ok(InjectedDriverFault::WriteBlocks {
            at: 900,
            periods: 3
        })
    );
    let e = "read-error:0".parse::<InjectedDriverFault>().unwrap_err();
    assert!(e.contains("at least 1"), "{e}");
    let e = "reboot".parse::<InjectedDriverFault>().unwrap_err();
    assert!(e.contains("write-block:N:PERIODS"), "{e}");
}

/// docs/new-hardware.md's two Rust blocks, compiled as the page gives them
/// (`build.rs` extracts them): the file as a module, the registration
/// line in a registry of its own.
mod new_hardware_doc {
    use super::*;
    include!(concat!(env!("OUT_DIR"), "/new_hardware_doc.rs"));
}

#[test]
fn docs_new_hardware_md_adds_a_driver_as_written() {
    assert_eq!(
        new_hardware_doc::KNOWN,
        ["encoder-mock"],
        "the page's registration line"
    );
    let cfg = config(&["plant.hardware=\"encoder-mock\"", "plant.mock-offset=0.1"]);
    let setup = || HardwareSetup {
        simulator: arm::Arm::new(&cfg.model),
        config: &cfg,
    };
    struct Drive;
    impl OnHardware<3> for Drive {
        type Out = Vec<ArmState<3>>;
        fn on<H: Hardware<3>>(self, mut hw: H) -> Vec<ArmState<3>> {
            hw.activate(&start()).unwrap();
            (0..20)
                .map(|_| {
                    let s = hw.read(0).unwrap();
                    hw.write(&SVector::from([0.3, -0.7, 1.1]), 0.001).unwrap();
                    s
                })
                .collect()
        }
    }
    let read = new_hardware_doc::with_hardware(setup(), Drive).unwrap();
    let counts = new_hardware_doc::encoder_mock::COUNTS_PER_RAD;
    let mut mock = MockArm::<3>::new(&cfg.plant);
    mock.reset(start().q, start().qd);
    for s in &read {
        for j in 0..3 {
            let c = s.q[j] * counts;
            assert_eq!(c, c.round(), "whole counts: {}", s.q[j]);
            assert!(
                (s.q[j] - mock.state().q[j]).abs() <= 0.5 / counts,
                "the mock, quantised"
            );
        }
        assert_eq!(s.qd, mock.state().qd);
        mock.step(&SVector::from([0.3, -0.7, 1.1]), 0.001).unwrap();
    }
    // Like a real arm, it has no simulated twin to replay it.
    struct Never;
    impl OnSimulated<3> for Never {
        type Out = ();
        fn on<S: SimulatedArm<3>>(self, _: S) {}
    }
    assert_eq!(
        new_hardware_doc::with_replay_arm(setup(), Never).unwrap(),
        None
    );
    // The shipped registry refuses it until the line is added there.
    assert!(check(&cfg).is_err());
}
