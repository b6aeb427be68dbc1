//! The deployment template: install into a temporary DESTDIR installs every
//! file (binaries, config, units, docs), uninstall removes them all, and the
//! units pass `systemd-analyze verify` when it is available.

use crate::support::{install_into, repo};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The folder with the release (or debug) binaries this test run built.
fn bin_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_BIN_EXE_bench"))
        .parent()?
        .to_path_buf();
    ["plant", "controller", "bench", "loop-bridge"]
        .iter()
        .all(|b| dir.join(b).exists())
        .then_some(dir)
}

fn files_under(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                out.push(e.path().strip_prefix(root).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

/// Every unit the deployment installs.
const UNITS: [&str; 7] = [
    "puma-ilc-plant.service",
    "puma-ilc-controller.service",
    "puma-ilc-bridge-plant-side.service",
    "puma-ilc-bridge-controller-side.service",
    "puma-ilc.target",
    "puma-ilc-plant-host.target",
    "puma-ilc-controller-host.target",
];

#[test]
fn install_into_destdir_then_uninstall() {
    let _serial = crate::support::shared();
    let Some(_bins) = bin_dir() else {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must build the plant and controller binaries (cargo test --workspace)"
        );
        eprintln!("SKIP: plant/controller binaries not built; run `cargo test --workspace`");
        return;
    };
    let dest = std::env::temp_dir().join(format!("puma-destdir-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dest);
    let out = install_into(&dest);
    crate::support::assert_succeeded(&out);
    let expect: Vec<PathBuf> = [
        "etc/default/puma-ilc",
        "etc/puma-ilc/cross-host/controller-host.toml",
        "etc/puma-ilc/cross-host/plant-host.toml",
        "etc/puma-ilc/iceoryx2.toml",
        "etc/puma-ilc/loop.toml",
        "etc/sysusers.d/puma-ilc.conf",
        "etc/udev/rules.d/60-puma-ilc.rules",
        "opt/puma/bin/bench",
        "opt/puma/bin/controller",
        "opt/puma/bin/loop-bridge",
        "opt/puma/bin/plant",
        "opt/puma/lib/systemd/system/puma-ilc-bridge-controller-side.service",
        "opt/puma/lib/systemd/system/puma-ilc-bridge-plant-side.service",
        "opt/puma/lib/systemd/system/puma-ilc-controller-host.target",
        "opt/puma/lib/systemd/system/puma-ilc-controller.service",
        "opt/puma/lib/systemd/system/puma-ilc-plant-host.target",
        "opt/puma/lib/systemd/system/puma-ilc-plant.service",
        "opt/puma/lib/systemd/system/puma-ilc.target",
        "opt/puma/share/doc/puma-ilc/CROSS-HOST.md",
        "opt/puma/share/doc/puma-ilc/DEPLOY.md",
        "opt/puma/share/doc/puma-ilc/README.md",
        "opt/puma/share/puma-ilc/install-manifest.txt",
    ]
    .iter()
    .map(PathBuf::from)
    .collect();
    assert_eq!(files_under(&dest), expect);
    // Placeholders are substituted; the installed config is valid.
    let unit =
        std::fs::read_to_string(dest.join("opt/puma/lib/systemd/system/puma-ilc-plant.service"))
            .unwrap();
    assert!(
        unit.contains("ExecStart=/opt/puma/bin/plant --config ${PUMA_ILC_CONFIG}")
            && unit.contains("Environment=PUMA_ILC_CONFIG=/etc/puma-ilc/loop.toml")
            && unit.contains("EnvironmentFile=-/etc/default/puma-ilc")
            && !unit.contains("@PREFIX@")
            && !unit.contains("@BINDIR@")
            && !unit.contains("@SYSCONFDIR@"),
        "{unit}"
    );
    for key in [
        "Type=notify",
        "WatchdogSec=",
        "User=puma-ilc",
        "AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK",
        "CPUAffinity=",
        "LimitRTPRIO=",
        "LimitMEMLOCK=infinity",
        "RuntimeDirectory=puma-ilc",
        "RuntimeDirectoryPreserve=yes",
        "RemoveIPC=no",
        "Restart=on-failure",
    ] {
        assert!(unit.contains(key), "{key}");
    }
    // The unit hands the process no real-time policy: only its real-time
    // thread takes one (tests/service.rs checks the threads).
    assert!(!unit.contains("CPUSchedulingPolicy"), "{unit}");
    let ctrl = std::fs::read_to_string(
        dest.join("opt/puma/lib/systemd/system/puma-ilc-controller.service"),
    )
    .unwrap();
    assert!(
        ctrl.contains("--resume-if-present")
            && ctrl.contains("--metrics-keep")
            && ctrl.contains("Restart=on-failure")
            && !ctrl.contains("Restart=always"),
        "{ctrl}"
    );
    // Every unit loads the configuration the host's default file names:
    // loop.toml, as installed.
    let default = std::fs::read_to_string(dest.join("etc/default/puma-ilc")).unwrap();
    let named: Vec<&str> = default
        .lines()
        .filter_map(|l| l.strip_prefix("PUMA_ILC_CONFIG="))
        .collect();
    assert_eq!(named, ["/etc/puma-ilc/loop.toml"], "{default}");
    let installed = loop_core::Config::load(Some(&dest.join("etc/puma-ilc/loop.toml")), &[])
        .expect("installed config is valid");
    // A deployment learns until stopped, which only the robust law survives.
    assert_eq!(installed.task.trials, 0);
    assert_eq!(
        installed.controller.learning,
        loop_core::config::LearningMode::Robust
    );
    assert!(installed
        .services
        .iceoryx2_config
        .ends_with("etc/puma-ilc/iceoryx2.toml"));
    let installed_plant = dest.join("opt/puma/bin/plant");
    // Installed stripped: no symbol table left.
    let syms = Command::new("nm").arg(&installed_plant).output();
    if let Ok(o) = syms {
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("no symbols"),
            "the installed plant is not stripped"
        );
    }
    assert!(Command::new(&installed_plant)
        .arg("--version")
        .output()
        .unwrap()
        .status
        .success());
    // A second install keeps the edited config.
    std::fs::write(dest.join("etc/puma-ilc/loop.toml"), "[task]\ntrials = 3\n").unwrap();
    std::fs::write(dest.join("etc/puma-ilc/iceoryx2.toml"), "[global]\n").unwrap();
    let out = install_into(&dest);
    assert!(out.status.success());
    assert_eq!(
        std::fs::read_to_string(dest.join("etc/puma-ilc/loop.toml")).unwrap(),
        "[task]\ntrials = 3\n"
    );
    assert!(dest.join("etc/puma-ilc/loop.toml.new").exists());
    assert!(dest.join("etc/puma-ilc/iceoryx2.toml.new").exists());

    // systemd-analyze verify, when available.
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
    {
        let units = dest.join("opt/puma/lib/systemd/system");
        // verify resolves ExecStart paths: point them at the staged binaries.
        let staged = std::env::temp_dir().join(format!("puma-units-{}", std::process::id()));
        std::fs::create_dir_all(&staged).unwrap();
        let all = UNITS;
        for u in all {
            let text = std::fs::read_to_string(units.join(u))
                .unwrap()
                .replace("/opt/puma/bin", dest.join("opt/puma/bin").to_str().unwrap());
            std::fs::write(staged.join(u), text).unwrap();
        }
        let out = Command::new("systemd-analyze")
            .arg("verify")
            .args(all.map(|u| staged.join(u)))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        let ours: Vec<&str> = err.lines().filter(|l| l.contains("puma-ilc")).collect();
        assert!(
            out.status.success() && ours.is_empty(),
            "systemd-analyze verify: {err}"
        );
    } else {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must verify the units: install systemd (systemd-analyze)"
        );
        eprintln!("SKIP: systemd-analyze is not installed; unit files not verified");
    }

    let out = Command::new("bash")
        .arg(repo().join("deploy/uninstall.sh"))
        .args(["--prefix", "/opt/puma"])
        .env("DESTDIR", &dest)
        .output()
        .unwrap();
    crate::support::assert_succeeded(&out);
    // Everything installed is gone; only the user's edited config stays.
    assert_eq!(
        files_under(&dest),
        vec![
            PathBuf::from("etc/puma-ilc/iceoryx2.toml"),
            PathBuf::from("etc/puma-ilc/loop.toml")
        ]
    );
}
