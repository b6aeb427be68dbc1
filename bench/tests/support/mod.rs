//! Helpers shared by the deployment tests (`deploy.rs`, `service.rs`).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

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
