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

/// The `bench` binary this test run built.
pub fn bench() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bench"))
}

/// Runs `bench args`; its exit code (-1 for a signal) and standard error.
pub fn bench_status(args: &[&str]) -> (i32, String) {
    let out = bench().args(args).output().expect("bench starts");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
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
