//! The deployment, run the way systemd runs it (without booting systemd):
//! the installed units started by `unit_runner` as the service user with
//! its capabilities, affinity and limits; thread placement under an
//! inherited FIFO policy; a second user after a root run; a killed harness;
//! validation under `taskset`; and the units' security score.
//!
//! Most of these need root (a service user, SCHED_FIFO, setpriv). Run as
//! another user they say SKIP loudly; under CI (`CI` set) they fail instead.

use crate::support::{bins, install_into, repo};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use unit_runner::{EventKind, UnitRunner};

const PLANT: &str = "puma-ilc-plant.service";
const CONTROLLER: &str = "puma-ilc-controller.service";

/// True as root; otherwise SKIP (or, in CI, a failure).
fn root_or_skip(what: &str) -> bool {
    if rustix::process::geteuid().is_root() {
        return true;
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "{what} needs root, and CI must run it"
    );
    eprintln!("SKIP (needs root): {what}");
    false
}

fn tool_or_skip(tool: &str, what: &str) -> bool {
    if Command::new(tool)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
    {
        return true;
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "{what} needs {tool}, and CI must run it"
    );
    eprintln!("SKIP ({tool} is not installed): {what}");
    false
}

fn temp(tag: &str) -> PathBuf {
    // Short: iceoryx2's socket paths under it must fit in 108 bytes.
    let d = std::env::temp_dir().join(format!("pz-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Stages the deployment under a fresh DESTDIR with install.sh.
fn stage(tag: &str) -> PathBuf {
    let dest = temp(tag);
    let out = install_into(&dest);
    crate::support::assert_succeeded(&out);
    // Readable by the service user, as a real /opt and /etc would be.
    let _ = Command::new("chmod")
        .args(["-R", "a+rX"])
        .arg(&dest)
        .status();
    dest
}

/// The service user (from the shipped sysusers.d file) and the shipped udev
/// rule's effect on /dev/cpu_dma_latency, as install.sh applies them.
fn provision(dest: &Path) {
    let sysusers = dest.join("etc/sysusers.d/puma-ilc.conf");
    let ok = Command::new("systemd-sysusers")
        .arg(&sysusers)
        .status()
        .is_ok_and(|s| s.success())
        || Command::new("id")
            .arg("puma-ilc")
            .status()
            .is_ok_and(|s| s.success())
        || Command::new("useradd")
            .args([
                "--system",
                "--user-group",
                "--home-dir",
                "/var/lib/puma-ilc",
                "--shell",
                "/usr/sbin/nologin",
                "puma-ilc",
            ])
            .status()
            .is_ok_and(|s| s.success());
    assert!(ok, "cannot create the service user");
    let rule = std::fs::read_to_string(dest.join("etc/udev/rules.d/60-puma-ilc.rules")).unwrap();
    let field = |k: &str| {
        let at = rule.find(&format!("{k}=\"")).unwrap() + k.len() + 2;
        rule[at..].split('"').next().unwrap().to_string()
    };
    if Path::new("/dev/cpu_dma_latency").exists() {
        assert!(Command::new("chgrp")
            .arg(field("GROUP"))
            .arg("/dev/cpu_dma_latency")
            .status()
            .unwrap()
            .success());
        assert!(Command::new("chmod")
            .arg(field("MODE"))
            .arg("/dev/cpu_dma_latency")
            .status()
            .unwrap()
            .success());
    }
}

/// Edits the staged loop.toml as an operator would.
fn edit_config(dest: &Path, edits: &[(&str, &str)]) {
    let p = dest.join("etc/puma-ilc/loop.toml");
    let mut text = std::fs::read_to_string(&p).unwrap();
    for (from, to) in edits {
        assert!(text.contains(from), "loop.toml has no `{from}`");
        text = text.replace(from, to);
    }
    std::fs::write(&p, text).unwrap();
}

fn runner(dest: &Path, journal: &Path) -> UnitRunner {
    // A fresh /run, as after boot; under the root, so that a loop deployed on
    // this machine is never touched: the staged iceoryx2 configuration is
    // pointed there, as an operator would point it at another /run.
    let run = dest.join("run/puma-ilc");
    let _ = std::fs::remove_dir_all(&run);
    let ice = dest.join("etc/puma-ilc/iceoryx2.toml");
    let text = std::fs::read_to_string(repo().join("deploy/config/iceoryx2.toml")).unwrap();
    let staged = format!("{}/iceoryx2/", run.display());
    std::fs::write(&ice, text.replace("/run/puma-ilc/iceoryx2/", &staged)).unwrap();
    UnitRunner::new(
        dest,
        &dest.join("opt/puma/lib/systemd/system"),
        &[PLANT, CONTROLLER],
        journal,
    )
    .unwrap()
}

fn exited(r: &UnitRunner, unit: &str, code: i32) -> usize {
    r.events
        .iter()
        .filter(|e| {
            e.unit == unit
                && e.kind
                    == EventKind::Exited {
                        code: Some(code),
                        signal: None,
                    }
        })
        .count()
}

fn statuses(r: &UnitRunner) -> Vec<String> {
    r.events
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::Status(s) if e.unit == PLANT => Some(s.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn installed_units_run_as_the_service_user_restart_resume_and_stop() {
    let _serial = crate::support::exclusive();
    if !root_or_skip("the installed units under the unit runner") {
        return;
    }
    let dest = stage("units");
    provision(&dest);
    edit_config(
        &dest,
        &[
            ("\ntrials = 0", "\ntrials = 3"),
            ("trial-seconds = 3.0", "trial-seconds = 1.5"),
            ("prefix = \"puma-ilc\"", "prefix = \"svc-units\""),
            // This test counts restarts. The unit's 50 ms plant watchdog
            // ends the controller (exit 3, restarted) whenever the VM
            // stalls the plant that long, as a CI runner did for 105 ms:
            // one restart more than the test's kill. The watchdog's own
            // restart has its test below; here it only has to outlast a
            // stall.
            ("watchdog-ms = 50", "watchdog-ms = 2000"),
        ],
    );
    let journal = dest.join("journal");
    let mut r = runner(&dest, &journal);
    r.start().expect("both units become READY");
    for n in &r.notes {
        eprintln!("note: {n}");
    }
    // Trial 1 completes: its status line arrives; then the controller crashes.
    assert!(
        r.run_until(Duration::from_secs(30), |r| !statuses(r).is_empty())
            .unwrap(),
        "no status line"
    );
    // As root, `bench watch` would attach and receive nothing: it says so.
    let as_root = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(["watch", "--once", "--json", "--timeout", "3", "--config"])
        .arg(dest.join("etc/puma-ilc/loop.toml"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&as_root.stderr);
    assert_eq!(as_root.status.code(), Some(1), "{err}");
    assert!(
        err.contains("belong to puma-ilc") && err.contains("sudo -u puma-ilc bench watch"),
        "{err}"
    );
    // `bench watch` attaches to the units' loop from outside, as the
    // service user (iceoryx2's publisher must reach the watcher's buffers)
    // and with the units' configuration.
    let watch = Command::new("setpriv")
        .args([
            "--reuid=puma-ilc",
            "--regid=puma-ilc",
            "--clear-groups",
            "--",
        ])
        .arg(dest.join("opt/puma/bin/bench"))
        .args(["watch", "--once", "--json", "--timeout", "10", "--config"])
        .arg(dest.join("etc/puma-ilc/loop.toml"))
        .output()
        .unwrap();
    crate::support::assert_succeeded(&watch);
    let view: serde_json::Value = serde_json::from_slice(&watch.stdout).unwrap();
    assert!(view["ticks"].as_u64().unwrap() > 0, "{view}");
    assert!(view["trial"].as_u64().unwrap() >= 1, "{view}");
    r.kill(CONTROLLER, libc::SIGKILL);
    // Restarted (Restart=on-failure), it resumes; the run completes (exit 0
    // for both) and nothing is restarted after that.
    let done = |r: &UnitRunner| exited(r, PLANT, 0) == 1 && exited(r, CONTROLLER, 0) == 1;
    assert!(
        r.run_until(Duration::from_secs(60), done).unwrap(),
        "{:#?}",
        r.events
    );
    std::thread::sleep(Duration::from_secs(2)); // past RestartSec
    r.pump().unwrap();
    assert_eq!(
        (r.starts(PLANT), r.starts(CONTROLLER)),
        (1, 2),
        "{:#?}",
        r.events
    );
    assert!(r.has(CONTROLLER, |k| *k
        == EventKind::Exited {
            code: None,
            signal: Some(libc::SIGKILL)
        }));
    assert!(!r.is_running(PLANT) && !r.is_running(CONTROLLER));
    let log = std::fs::read_to_string(journal.join(format!("{CONTROLLER}.log"))).unwrap();
    assert!(
        log.contains("resuming from") && log.contains("next trial"),
        "{log}"
    );
    // One status line per completed trial, in the journal and over notify.
    let st = statuses(&r);
    for k in 1..=3 {
        assert!(
            st.iter()
                .any(|s| s.contains(&format!("trial {k} done: max|e|"))),
            "{st:?}"
        );
    }
    let plant_log = std::fs::read_to_string(journal.join(format!("{PLANT}.log"))).unwrap();
    assert!(
        plant_log.contains("plant: status: trial 3 done"),
        "{plant_log}"
    );
    for u in [PLANT, CONTROLLER] {
        assert!(
            r.has(u, |k| *k == EventKind::Watchdog),
            "{u}: no watchdog ping: {:?}",
            r.counts(u)
        );
    }
    // Every item of the real-time setup was granted to the unprivileged user.
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dest.join("var/lib/puma-ilc/plant.json")).unwrap(),
    )
    .unwrap();
    for item in report["rt"]["items"].as_array().unwrap() {
        assert_eq!(item["granted"], true, "refused as the service user: {item}");
    }
    let owner = std::fs::metadata(dest.join("var/lib/puma-ilc/checkpoint.json"))
        .map(|m| std::os::unix::fs::MetadataExt::uid(&m))
        .unwrap();
    assert_ne!(owner, 0, "the checkpoint was written as root");
    assert!(
        dest.join("run/puma-ilc/iceoryx2/nodes").exists(),
        "iceoryx2's files are not in the RuntimeDirectory"
    );

    // Until stopped: SIGTERM stops both cleanly, and neither is restarted.
    edit_config(&dest, &[("\ntrials = 3", "\ntrials = 0")]);
    let mut r = runner(&dest, &journal);
    r.start().unwrap();
    assert!(r
        .run_until(Duration::from_secs(30), |r| !statuses(r).is_empty())
        .unwrap());
    r.stop().unwrap();
    // Nothing may start again: a restart would come within RestartSec (1 s).
    std::thread::sleep(Duration::from_secs(2));
    r.pump().unwrap();
    assert_eq!(
        (exited(&r, PLANT, 0), exited(&r, CONTROLLER, 0)),
        (1, 1),
        "{:#?}",
        r.events
    );
    assert_eq!((r.starts(PLANT), r.starts(CONTROLLER)), (1, 1));
    let _ = std::fs::remove_dir_all(&dest);
}

#[test]
fn a_stalled_real_time_thread_starves_the_watchdog_and_is_restarted() {
    let _serial = crate::support::exclusive();
    if !root_or_skip("the watchdog under the unit runner") {
        return;
    }
    let dest = stage("watchdog");
    provision(&dest);
    edit_config(
        &dest,
        &[
            ("\ntrials = 0", "\ntrials = 2"),
            ("trial-seconds = 3.0", "trial-seconds = 1.0"),
            ("prefix = \"puma-ilc\"", "prefix = \"svc-wd\""),
        ],
    );
    // The plant's real-time thread stalls 8 s (longer than WatchdogSec=5s)
    // in trial 1; its health thread is fine, and must stop pinging.
    let unit = dest.join("opt/puma/lib/systemd/system").join(PLANT);
    let text = std::fs::read_to_string(&unit).unwrap().replace(
        "--wait-for-controller",
        "--wait-for-controller --fault-stall 1:300:8000",
    );
    std::fs::write(&unit, text).unwrap();
    let journal = dest.join("journal");
    let mut r = runner(&dest, &journal);
    r.start().unwrap();
    let expired = |r: &UnitRunner| r.has(PLANT, |k| *k == EventKind::WatchdogExpired);
    assert!(
        r.run_until(Duration::from_secs(30), expired).unwrap(),
        "{:#?}",
        r.events
    );
    assert!(
        r.run_until(Duration::from_secs(10), |r| r.starts(PLANT) == 2)
            .unwrap(),
        "{:#?}",
        r.events
    );
    assert!(r.has(PLANT, |k| *k
        == EventKind::Exited {
            code: None,
            signal: Some(libc::SIGABRT)
        }));
    r.stop().unwrap();
    let _ = std::fs::remove_dir_all(&dest);
}

#[test]
fn every_service_scores_at_most_2_in_systemd_analyze_security() {
    let _serial = crate::support::exclusive();
    if !tool_or_skip("systemd-analyze", "the units' security score") {
        return;
    }
    let dest = stage("security");
    let bridges = [
        "puma-ilc-bridge-plant-side.service",
        "puma-ilc-bridge-controller-side.service",
    ];
    for u in [PLANT, CONTROLLER].into_iter().chain(bridges) {
        let out = Command::new("systemd-analyze")
            .args(["security", "--offline=true"])
            .arg(dest.join("opt/puma/lib/systemd/system").join(u))
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        let score: f64 = text
            .lines()
            .find_map(|l| {
                l.split_once("Overall exposure level for ")
                    .map(|(_, r)| r.to_string())
            })
            .and_then(|r| {
                r.split(": ")
                    .nth(1)?
                    .split_whitespace()
                    .next()?
                    .parse()
                    .ok()
            })
            .unwrap_or_else(|| panic!("no score in: {text}"));
        eprintln!("{u}: exposure {score}");
        assert!(score <= 2.0, "{u}: exposure {score} > 2.0\n{text}");
    }
    let _ = std::fs::remove_dir_all(&dest);
}

fn run_pair(
    prefix: &str,
    wrap: &[&str],
    extra: &[&str],
) -> (std::process::Child, std::process::Child) {
    let set = |v: &mut Vec<String>| {
        for s in [
            format!("services.prefix={prefix}"),
            "task.trials=2".into(),
            "task.trial-seconds=2".into(),
        ] {
            v.push("--set".into());
            v.push(s);
        }
        v.extend(extra.iter().map(|s| s.to_string()));
    };
    let spawn = |role: &str, args: Vec<String>| {
        let mut cmd = Command::new(wrap[0]);
        cmd.args(&wrap[1..])
            .arg(bins().join(role))
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        cmd.spawn().unwrap()
    };
    let mut pa = vec!["--quiet".to_string()];
    set(&mut pa);
    let plant = spawn("plant", pa);
    let ck = std::env::temp_dir().join(format!("{prefix}-ck-{}.json", std::process::id()));
    let mut ca = vec![
        "--quiet".to_string(),
        "--checkpoint".into(),
        ck.display().to_string(),
    ];
    set(&mut ca);
    (plant, spawn("controller", ca))
}

/// `ps -L` of one process: (class, cpu, thread name) per thread.
fn threads(pid: u32) -> Vec<(String, usize, String)> {
    let out = Command::new("ps")
        .args(["-L", "-o", "cls=,psr=,comm=", "-p", &pid.to_string()])
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            Some((
                w.next()?.to_string(),
                w.next()?.parse().ok()?,
                w.next()?.to_string(),
            ))
        })
        .collect()
}

#[test]
fn under_an_inherited_fifo_policy_only_the_real_time_thread_is_fifo() {
    let _serial = crate::support::exclusive();
    if !root_or_skip("ps -L under chrt -f") || !tool_or_skip("ps", "ps -L") {
        return;
    }
    let two = loop_platform::cpus::online().len() >= 2;
    let (mut plant, mut controller) = run_pair("svc-psl", &["chrt", "-f", "50"], &[]);
    // Every thread is up once the loop runs trials.
    let watch = crate::support::StateWatch::open("svc-psl");
    watch.until_tick(1, 500);
    drop(watch);
    let seen = [
        ("plant", threads(plant.id())),
        ("controller", threads(controller.id())),
    ];
    assert!(plant.wait().unwrap().success() && controller.wait().unwrap().success());
    for (who, ts) in seen {
        eprintln!("{who}: {ts:?}");
        assert!(ts.len() >= 2, "{who}: {ts:?}");
        let fifo: Vec<_> = ts.iter().filter(|t| t.0 == "FF").collect();
        assert_eq!(fifo.len(), 1, "{who}: exactly one FIFO thread: {ts:?}");
        assert_eq!(
            fifo[0].2, who,
            "{who}: the FIFO thread is the real-time one: {ts:?}"
        );
        for t in ts.iter().filter(|t| t.0 != "FF") {
            assert_eq!(t.0, "TS", "{who}: {ts:?}");
            if two {
                // Default config: real-time core 1, housekeeping on the rest.
                assert_ne!(
                    t.1, 1,
                    "{who}: a housekeeping thread on the real-time core: {ts:?}"
                );
            }
        }
    }
}

#[test]
fn validation_under_taskset_checks_online_cores_and_warns_about_the_mask() {
    let _serial = crate::support::exclusive();
    if !tool_or_skip("taskset", "validation under taskset")
        || loop_platform::cpus::online().len() < 2
    {
        crate::support::skip("validation under taskset: needs taskset and 2 online cores");
        return;
    }
    let cfg = repo().join("deploy/config/two-core-box.toml");
    let plant = |cpus: &str, prefix: &str| {
        Command::new("taskset")
            .args(["-c", cpus])
            .arg(bins().join("plant"))
            .arg("--config")
            .arg(&cfg)
            .args([
                "--set",
                "services.iceoryx2-config=\"\"",
                "--set",
                &format!("services.prefix={prefix}"),
                "--set",
                "rt.lock-memory=false",
                "--connect-timeout",
                "0.3",
            ])
            .output()
            .unwrap()
    };
    // The unit's own mask: accepted (exit 3, no controller came), no warning about the plant.
    let out = plant("1", "svc-ts1");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{err}");
    assert!(
        !err.contains("does not exist") && !err.contains("rt.plant-cpu = 1 is outside"),
        "{err}"
    );
    // Started on core 0 only: still valid, with a warning naming both.
    let out = plant("0", "svc-ts0");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{err}");
    assert!(
        err.contains("rt.plant-cpu = 1 is outside the CPUs this process was started on (0)"),
        "{err}"
    );
    // A core that is not online is still an error that names it.
    let out = Command::new(bins().join("plant"))
        .args(["--set", "rt.plant-cpu=4000"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("`rt.plant-cpu` = 4000") && err.contains("online cores:"),
        "{err}"
    );
    // bench run under the unit's mask completes.
    let dir = temp("taskset-run");
    let out = Command::new("taskset")
        .args(["-c", "1"])
        .arg(bins().join("bench"))
        .args(["run", "--config"])
        .arg(&cfg)
        .args([
            "--set",
            "services.iceoryx2-config=\"\"",
            "--set",
            "services.prefix=svc-tsrun",
            "--set",
            "task.trials=1",
            "--set",
            "task.trial-seconds=0.5",
            "--no-plots",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// An iceoryx2 configuration at `path` that puts its root at `root`,
/// readable by every user (the other users' processes load it too).
fn write_iceoryx2_config(path: &Path, root: &Path) {
    let text = format!("[global]\nroot-path = \"{}/\"\n", root.display());
    std::fs::write(path, text).unwrap();
    let _ = Command::new("chmod").args(["a+r"]).arg(path).status();
}

fn copy_bins(dir: &Path) {
    for b in ["plant", "controller"] {
        std::fs::copy(bins().join(b), dir.join(b)).unwrap();
    }
    let _ = Command::new("chmod").args(["-R", "a+rX"]).arg(dir).status();
}

#[test]
fn a_second_user_after_a_root_run_gets_the_fix_or_its_own_root() {
    let _serial = crate::support::exclusive();
    if !root_or_skip("a second user after a root run") || !tool_or_skip("setpriv", "a second user")
    {
        return;
    }
    let dir = temp("second-user");
    copy_bins(&dir);
    // A root run with a private iceoryx2 root leaves it root-owned, 0750.
    let shared = dir.join("shared-root");
    let cfg = dir.join("iceoryx2.toml");
    write_iceoryx2_config(&cfg, &shared);
    let root_run = |role: &str| {
        Command::new(dir.join(role))
            .args([
                "--quiet",
                "--set",
                &format!("services.iceoryx2-config={:?}", cfg.display().to_string()),
                "--set",
                "services.prefix=svc-root",
                "--set",
                "task.trials=1",
                "--set",
                "task.trial-seconds=0.3",
            ])
            .args(if role == "controller" {
                vec![
                    "--checkpoint".to_string(),
                    dir.join("ck.json").display().to_string(),
                ]
            } else {
                vec![]
            })
            .stdout(Stdio::null())
            .spawn()
            .unwrap()
    };
    let mut p = root_run("plant");
    let mut c = root_run("controller");
    assert!(p.wait().unwrap().success() && c.wait().unwrap().success());
    std::fs::set_permissions(&shared, std::os::unix::fs::PermissionsExt::from_mode(0o750)).unwrap();
    let as_nobody = |root_cfg: &Path, prefix: &str, role: &str| {
        Command::new("setpriv")
            .args(["--reuid=nobody", "--regid=nogroup", "--clear-groups", "--"])
            .arg(dir.join(role))
            .args([
                "--set",
                &format!(
                    "services.iceoryx2-config={:?}",
                    root_cfg.display().to_string()
                ),
                "--set",
                &format!("services.prefix={prefix}"),
                "--set",
                "task.trials=1",
                "--set",
                "task.trial-seconds=0.3",
                "--set",
                "rt.lock-memory=false",
                "--set",
                "rt.dma-latency=false",
                "--set",
                "rt.plant-priority=0",
                "--set",
                "rt.controller-priority=0",
                "--connect-timeout",
                "5",
            ])
            .args(if role == "controller" {
                vec![
                    "--checkpoint".to_string(),
                    format!("/tmp/svc-nobody-ck-{}.json", std::process::id()),
                ]
            } else {
                vec![]
            })
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let out = as_nobody(&cfg, "svc-second", "plant")
        .wait_with_output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    for part in [
        shared.display().to_string(),
        "belongs to root (uid 0)".into(),
        "mode 0750".into(),
        "Fix:".into(),
    ] {
        assert!(err.contains(&part), "missing `{part}` in: {err}");
    }
    // With a root of its own (as /run/puma-ilc is for the service user), it works.
    let own = dir.join("own-root");
    std::fs::create_dir_all(&own).unwrap();
    assert!(Command::new("chown")
        .arg("nobody")
        .arg(&own)
        .status()
        .unwrap()
        .success());
    let own_cfg = dir.join("own.toml");
    write_iceoryx2_config(&own_cfg, &own.join("iceoryx2"));
    let p = as_nobody(&own_cfg, "svc-own", "plant");
    let c = as_nobody(&own_cfg, "svc-own", "controller");
    let (po, co) = (p.wait_with_output().unwrap(), c.wait_with_output().unwrap());
    assert!(
        po.status.success() && co.status.success(),
        "{}{}",
        String::from_utf8_lossy(&po.stderr),
        String::from_utf8_lossy(&co.stderr)
    );
    let _ = std::fs::remove_file(format!("/tmp/svc-nobody-ck-{}.json", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Children of `pid`, from /proc.
fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) {
            let rest = stat.rsplit_once(')').map(|x| x.1).unwrap_or("");
            if rest
                .split_whitespace()
                .nth(1)
                .and_then(|s| s.parse::<u32>().ok())
                == Some(pid)
            {
                out.push(p);
            }
        }
    }
    out
}

/// Alive: exists and is not a zombie.
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit_once(')')
            .and_then(|x| x.1.split_whitespace().next())
            != Some("Z")
    })
}

#[test]
fn a_killed_bench_leaves_no_loop_behind() {
    let _serial = crate::support::exclusive();
    let dir = temp("kill9");
    let bench = |trials: &str, out: &str| {
        Command::new(bins().join("bench"))
            .args([
                "run",
                "--set",
                "services.prefix=svc-kill9",
                "--set",
                &format!("task.trials={trials}"),
                "--set",
                "task.trial-seconds=1",
                "--no-plots",
                "--out",
            ])
            .arg(dir.join(out))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    let mut b = bench("30", "first");
    let t = Instant::now();
    let mut kids = Vec::new();
    while kids.len() < 2 && t.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(100));
        kids = children_of(b.id());
    }
    assert_eq!(kids.len(), 2, "plant and controller did not start");
    let watch = crate::support::StateWatch::open("svc-kill9");
    watch.until_tick(1, 500); // in a trial
    drop(watch);
    b.kill().unwrap(); // SIGKILL
    b.wait().unwrap();
    // Tied to bench's life, they end on their own: wait for it, within a bound.
    let t = Instant::now();
    let mut left: Vec<u32> = kids.clone();
    while !left.is_empty() && t.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
        left.retain(|&p| alive(p));
    }
    assert!(
        left.is_empty(),
        "children alive 5 s after kill -9 of bench: {left:?}"
    );
    // The prefix is free: the next run starts and completes.
    let st = bench("1", "second").wait().unwrap();
    assert!(st.success(), "the next run on the prefix failed: {st}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn metrics_keep_bounds_the_trial_log_and_the_report() {
    let _serial = crate::support::exclusive();
    let dir = temp("keep");
    let set = [
        "--set",
        "services.prefix=svc-keep",
        "--set",
        "task.trials=5",
        "--set",
        "task.trial-seconds=0.3",
        "--quiet",
    ];
    let mut plant = Command::new(bins().join("plant"))
        .args(set)
        .spawn()
        .unwrap();
    let (log, report) = (dir.join("trials.jsonl"), dir.join("controller.json"));
    let st = Command::new(bins().join("controller"))
        .args(set)
        .arg("--checkpoint")
        .arg(dir.join("ck.json"))
        .arg("--metrics-out")
        .arg(&log)
        .args(["--metrics-keep", "2", "--stats-out"])
        .arg(&report)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success() && plant.wait().unwrap().success());
    let lines = |p: &Path| std::fs::read_to_string(p).map_or(0, |t| t.lines().count());
    // 5 trials, rotated every 2: trials 5 | 3, 4 (trials 1, 2 rotated away).
    assert_eq!((lines(&log), lines(&dir.join("trials.jsonl.1"))), (1, 2));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let kept: Vec<u64> = r["trials"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["trial"].as_u64().unwrap())
        .collect();
    assert_eq!(kept, [4, 5]);
    assert_eq!(
        (r["trials_elided"].as_u64(), r["metrics_rotations"].as_u64()),
        (Some(3), Some(2))
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn unit_run_runs_a_staged_deployment_to_its_end() {
    let _serial = crate::support::exclusive();
    if !root_or_skip("unit-run") {
        return;
    }
    let dest = stage("cli");
    provision(&dest);
    edit_config(
        &dest,
        &[
            ("\ntrials = 0", "\ntrials = 2"),
            ("trial-seconds = 3.0", "trial-seconds = 1.0"),
            ("prefix = \"puma-ilc\"", "prefix = \"svc-cli\""),
        ],
    );
    drop(runner(&dest, &dest.join("journal"))); // stages /run and iceoryx2.toml
                                                // The emulator's binary, built beside the others by the workspace's
                                                // tests (its own test in bench/unit-runner needs it).
    let unit_run = bins().join("unit-run");
    assert!(
        unit_run.exists(),
        "{} is not built: run the workspace's tests, or `cargo build --release -p unit-runner` first",
        unit_run.display()
    );
    let out = Command::new(unit_run)
        .arg("--root")
        .arg(&dest)
        .arg("--unit-dir")
        .arg(dest.join("opt/puma/lib/systemd/system"))
        .arg("--journal")
        .arg(dest.join("journal"))
        .args(["--duration", "60"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for u in [PLANT, CONTROLLER] {
        let says = |what: &str| text.lines().any(|l| l.contains(u) && l.contains(what));
        assert!(
            says("READY") && says("exited with 0") && !says("restarting"),
            "{u}: {text}"
        );
    }
    assert!(text.contains("status: trial 2 done"), "{text}");
    let _ = std::fs::remove_dir_all(&dest);
}

/// `setpriv` as `user` (its own group, no supplementary groups), with the
/// units' umask 0027, running `argv`.
fn as_user(user: &str, argv: &[String]) -> Command {
    let mut c = Command::new("setpriv");
    let group = if user == "nobody" { "nogroup" } else { user };
    c.args([
        &format!("--reuid={user}"),
        &format!("--regid={group}"),
        "--clear-groups",
        "--",
    ])
    .args(["sh", "-c", "umask 0027; exec \"$@\"", "sh"])
    .args(argv);
    c
}

#[test]
fn another_user_cannot_join_read_or_disturb_the_service_users_loop() {
    let _serial = crate::support::exclusive();
    let what = "another user beside the service user's loop";
    if !root_or_skip(what) || !tool_or_skip("setpriv", what) {
        return;
    }
    // The loop runs as `daemon` (the service user here), its state
    // directory 0755 as systemd's StateDirectory= makes it, its files
    // created under the units' UMask=0027; `nobody` tries everything.
    let dir = temp("other");
    copy_bins(&dir);
    std::fs::copy(bins().join("bench"), dir.join("bench")).unwrap();
    let state = dir.join("state");
    std::fs::create_dir_all(&state).unwrap();
    let chown = |p: &Path| {
        assert!(Command::new("chown")
            .args(["daemon:daemon"])
            .arg(p)
            .status()
            .unwrap()
            .success())
    };
    chown(&state);
    // As RuntimeDirectory= makes /run/puma-ilc: the service user's, 0755.
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    chown(&run);
    let ice_root = run.join("iceoryx2");
    let ice_cfg = dir.join("iceoryx2.toml");
    write_iceoryx2_config(&ice_cfg, &ice_root);
    let _ = Command::new("chmod")
        .args(["a+rX"])
        .arg(&dir)
        .arg(&ice_cfg)
        .status();
    let prefix = format!("svc-other-{}", std::process::id());
    let sets: Vec<String> = [
        format!(
            "services.iceoryx2-config={:?}",
            ice_cfg.display().to_string()
        ),
        format!("services.prefix={prefix}"),
        "task.trials=3".into(),
        "task.trial-seconds=1.0".into(),
        "rt.lock-memory=false".into(),
        "rt.dma-latency=false".into(),
        "rt.plant-priority=0".into(),
        "rt.controller-priority=0".into(),
    ]
    .iter()
    .flat_map(|s| ["--set".to_string(), s.clone()])
    .collect();
    let bin = |b: &str| dir.join(b).display().to_string();
    let s = |p: &Path| p.display().to_string();
    let ck = state.join("checkpoint.json");
    let mut argv = vec![
        bin("plant"),
        "--quiet".into(),
        "--stats-out".into(),
        s(&state.join("plant.json")),
    ];
    argv.extend(sets.clone());
    let plant = as_user("daemon", &argv)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut argv = vec![
        bin("controller"),
        "--quiet".into(),
        "--checkpoint".into(),
        s(&ck),
    ];
    argv.extend(["--stats-out".into(), s(&state.join("controller.json"))]);
    argv.extend(sets.clone());
    let ctrl = as_user("daemon", &argv)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !ck.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "no checkpoint after the first trial"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let nobody = |args: &[String]| {
        let o = as_user("nobody", args).output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let names = |err: &str, path: &Path, what: &str| {
        for part in [s(path), "belongs to daemon (uid 1)".into()] {
            assert!(
                err.contains(&part),
                "{what}: the message lacks `{part}`: {err}"
            );
        }
    };
    // Join: as a second plant or controller, on the same prefix and root.
    for role in ["plant", "controller"] {
        let mut argv = vec![bin(role), "--connect-timeout".into(), "2".into()];
        if role == "controller" {
            argv.extend(["--checkpoint".into(), "/tmp/other-user-ck.json".into()]);
        }
        argv.extend(sets.clone());
        let (code, err) = nobody(&argv);
        assert_eq!(code, Some(1), "{role} as nobody: {err}");
        names(&err, &ice_root, role);
    }
    // Read: the live status (telemetry) and the shared-memory segments.
    let mut argv = vec![
        bin("bench"),
        "watch".into(),
        "--once".into(),
        "--json".into(),
    ];
    argv.extend(sets.clone());
    let (code, err) = nobody(&argv);
    assert_eq!(code, Some(1), "watch as nobody: {err}");
    assert!(
        err.contains(&s(&ice_root)) && err.contains("belong to daemon (uid 1)"),
        "watch: {err}"
    );
    let segments: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| std::os::unix::fs::MetadataExt::uid(&e.metadata().unwrap()) == 1)
        .map(|e| e.path())
        .collect();
    assert!(
        !segments.is_empty(),
        "the loop's shared-memory segments belong to its user"
    );
    for seg in &segments {
        let (code, err) = nobody(&["cat".into(), s(seg)]);
        assert!(
            code != Some(0) && err.contains("Permission denied"),
            "{}: {err}",
            seg.display()
        );
    }
    // The learned data: read it, or start fresh over it (which moves it aside).
    let (code, err) = nobody(&[
        bin("controller"),
        "--resume".into(),
        "--checkpoint".into(),
        s(&ck),
    ]);
    assert_eq!(code, Some(6), "resume as nobody: {err}");
    names(&err, &ck, "the checkpoint");
    let mut argv = vec![
        bin("controller"),
        "--checkpoint".into(),
        s(&ck),
        "--connect-timeout".into(),
        "2".into(),
    ];
    argv.extend(["--set".into(), format!("services.prefix={prefix}-x")]);
    let (code, err) = nobody(&argv);
    assert_ne!(
        code,
        Some(0),
        "a fresh start over the checkpoint as nobody: {err}"
    );
    names(&err, &state, "the state directory");
    // Disturb: a signal to the loop's processes.
    for pid in [plant.id(), ctrl.id()] {
        let (code, err) = nobody(&["kill".into(), "-TERM".into(), pid.to_string()]);
        assert!(code != Some(0), "kill as nobody: {err}");
    }
    // The loop never noticed.
    let (p, c) = (
        plant.wait_with_output().unwrap(),
        ctrl.wait_with_output().unwrap(),
    );
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(state.join("plant.json")).unwrap()).unwrap();
    assert_eq!(
        (
            report["restarts"].as_u64(),
            report["controller_losses"].as_u64()
        ),
        (Some(0), Some(0))
    );
    assert!(ck.exists(), "the checkpoint is where it was");
}
