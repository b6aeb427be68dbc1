//! What the integration tests share: the `bench` binary, one serial
//! guard, and the deployment helpers.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};

/// Tests that start real-time processes run alone; the others run beside
/// each other, never beside a real-time one.
static SERIAL: RwLock<()> = RwLock::new(());

/// Held by a test that runs a real-time loop: no other test runs meanwhile.
pub fn exclusive() -> RwLockWriteGuard<'static, ()> {
    SERIAL.write().unwrap_or_else(|e| e.into_inner())
}

/// Held by a test that runs no real-time loop: others like it may run too.
pub fn shared() -> RwLockReadGuard<'static, ()> {
    SERIAL.read().unwrap_or_else(|e| e.into_inner())
}

/// A test that cannot run here says so loudly; under CI (`CI` set, as
/// `.ci/run` sets it) it fails instead, so that nothing skips in CI.
pub fn skip(what: &str) {
    assert!(
        std::env::var_os("CI").is_none(),
        "CI must run this, and cannot: {what}"
    );
    eprintln!("SKIPPED: {what}");
}

/// The `bench` binary this test run built.
pub fn bench() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bench"))
}

/// `bench run` of 2 trials of 0.5 s, without plots, into `dir`, on the
/// services of `prefix`: the short real run the tests add their flags to.
pub fn short_bench_run(dir: &Path, prefix: &str) -> Command {
    let mut c = bench();
    c.args([
        "run",
        "--trials",
        "2",
        "--trial-seconds",
        "0.5",
        "--no-plots",
    ])
    .arg("--out")
    .arg(dir)
    .args(["--set", &format!("services.prefix={prefix}")]);
    c
}

/// Runs `bench args`; its exit code (-1 for a signal) and standard error.
pub fn bench_status(args: &[&str]) -> (i32, String) {
    let out = bench().args(args).output().expect("bench starts");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Fails the test, with the process's standard error, unless it exited 0.
#[track_caller]
pub fn assert_succeeded(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// The folder of the binaries this test run built.
pub fn bins() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_bench"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// `deploy/install.sh --prefix /opt/puma --bin-dir <bins>` with DESTDIR=`dest`.
pub fn install_into(dest: &Path) -> Output {
    Command::new("bash")
        .arg(repo().join("deploy/install.sh"))
        .args([
            "--prefix",
            "/opt/puma",
            "--bin-dir",
            bins().to_str().unwrap(),
        ])
        .env("DESTDIR", dest)
        .output()
        .unwrap()
}

/// The loop's states as one more subscriber sees them: what a test waits
/// on instead of sleeping, so that a fault lands at a tick of the loop,
/// however slow the machine. Drop it before checking that no iceoryx2
/// node is left.
pub struct StateWatch {
    ports: loop_transport::ObserverPorts,
    _services: loop_transport::LoopServices,
    _node: iceoryx2::node::Node<loop_transport::Svc>,
}

impl StateWatch {
    /// Subscribes to the states of the loop on `prefix` (waits up to 20 s
    /// for its plant).
    pub fn open(prefix: &str) -> StateWatch {
        let cfg = loop_core::Config::load(None, &[format!("services.prefix={prefix}")]).unwrap();
        let (node, _) = loop_transport::create_node(&cfg.services, "test-watch").unwrap();
        let services = loop_transport::LoopServices::open(
            &node,
            &cfg,
            std::time::Duration::from_secs(20),
            false,
        )
        .unwrap();
        let ports = loop_transport::ObserverPorts::new(&services).unwrap();
        StateWatch {
            ports,
            _services: services,
            _node: node,
        }
    }

    /// Waits until a state that `done` takes arrives (at most `limit`).
    pub fn until(
        &self,
        what: &str,
        limit: std::time::Duration,
        mut done: impl FnMut(&loop_core::wire::JointState) -> bool,
    ) {
        let t = std::time::Instant::now();
        loop {
            while let Ok(Some(s)) = self.ports.state_sub.receive() {
                if done(&s) {
                    return;
                }
            }
            assert!(t.elapsed() < limit, "no state {what} within {limit:?}");
            std::thread::sleep(std::time::Duration::from_micros(500));
        }
    }

    /// Waits for the state of trial tick (`trial`, `index`) or a later one.
    pub fn until_tick(&self, trial: u32, index: u32) {
        let at = loop_core::TickId { trial, index };
        self.until(
            &format!("at or past trial {trial} tick {index}"),
            std::time::Duration::from_secs(60),
            |s| {
                loop_core::protocol::StateKind::of(s)
                    .tick()
                    .is_some_and(|t| t >= at)
            },
        );
    }

    /// Waits for `n` more states of any kind: `n` periods of the plant's
    /// clock, whatever the controller does meanwhile.
    pub fn periods(&self, n: u64) {
        let mut seen = 0;
        self.until(
            &format!("{n} periods on"),
            std::time::Duration::from_secs(60),
            |_| {
                seen += 1;
                seen >= n
            },
        );
    }
}
