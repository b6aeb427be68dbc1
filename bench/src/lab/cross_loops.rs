//! The loops of `bench cross-host --router --loops N`: beside the first
//! loop (which `cross_host::run_loop` runs with its faults, reader and
//! watch), loops 1..N, each a plant and controller of its own iceoryx2
//! services prefix on the two hosts, with a bridge pair of its own zenoh
//! key prefix, all through the one router. What each loop did and cost
//! is the same [`LoopFigures`] for every loop.

use super::cross_host::{read_json, start_bridge, stop};
use crate::lab::netns::Host;
use bench_report::cross_host::{LoopCpu, LoopFigures};
use loop_core::Config;
use loop_stats::bridge_report::{BridgeReport, BridgeSide};
use loop_stats::Series;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// The services and key prefixes of loop `k` (the first keeps the run's).
pub fn prefixes(k: usize, services: &str, key: &str) -> (String, String) {
    if k == 0 {
        (services.into(), key.into())
    } else {
        (format!("{services}-{k}"), format!("{key}-loop{k}"))
    }
}

/// One loop's processes: its two bridges and its `bench run`.
pub struct LoopSeat {
    /// Its folder (`DIR/loop-K`, or `DIR` for the first).
    pub dir: PathBuf,
    /// Its zenoh key prefix.
    pub key_prefix: String,
    /// Its iceoryx2 services prefix.
    pub services_prefix: String,
    bridges: Vec<Child>,
    run: Option<Child>,
}

/// Starts loop `k` (k >= 1) from its two configuration files, in `dir`.
pub fn start(
    (bridge, plant, ctrl): (&Path, &Host, &Host),
    (pcfg, ccfg): (&Path, &Path),
    dir: PathBuf,
) -> anyhow::Result<LoopSeat> {
    std::fs::create_dir_all(&dir)?;
    let cfg = Config::load(Some(pcfg), &[])?;
    let [pb, cb] = start_bridges((bridge, plant, ctrl), (pcfg, ccfg), &dir, &[])?;
    let run = start_run(plant, ctrl, pcfg, &dir)?;
    Ok(LoopSeat {
        dir,
        key_prefix: cfg.bridge.key_prefix.clone(),
        services_prefix: cfg.services.prefix.clone(),
        bridges: vec![pb, cb],
        run: Some(run),
    })
}

/// A loop's two bridges, the plant side on its host first, each writing
/// its report to `dir/bridge-SIDE.json`; `plant_extra` goes to the plant
/// side alone (the injected faults).
pub fn start_bridges(
    (bridge, plant, ctrl): (&Path, &Host, &Host),
    (pcfg, ccfg): (&Path, &Path),
    dir: &Path,
    plant_extra: &[String],
) -> anyhow::Result<[Child; 2]> {
    let stats = |side: &str| {
        let out = dir.join(format!("bridge-{side}.json"));
        vec!["--stats-out".to_string(), out.display().to_string()]
    };
    let plant_args = [stats("plant-side"), plant_extra.to_vec()].concat();
    let pb = start_bridge(bridge, plant, "plant-side", pcfg, dir, &plant_args)?;
    let cb = start_bridge(
        bridge,
        ctrl,
        "controller-side",
        ccfg,
        dir,
        &stats("controller-side"),
    )?;
    Ok([pb, cb])
}

/// `bench run` on the plant's host with the controller started on the
/// other (through `nsenter`), into `dir/run`, its output in `dir/run.log`
/// and `dir/run.err`.
pub fn start_run(plant: &Host, ctrl: &Host, pcfg: &Path, dir: &Path) -> anyhow::Result<Child> {
    let bench = std::env::current_exe()?;
    let run = plant
        .command(&bench)
        .args(["run", "--no-plots", "--record", "none", "--config"])
        .arg(pcfg)
        .arg("--out")
        .arg(dir.join("run"))
        .arg("--controller-via")
        .arg(ctrl.enter().join(" "))
        .stdin(Stdio::null())
        .stdout(Stdio::from(std::fs::File::create(dir.join("run.log"))?))
        .stderr(Stdio::from(std::fs::File::create(dir.join("run.err"))?))
        .spawn()?;
    Ok(run)
}

impl LoopSeat {
    /// Waits up to `limit` for its run, stops its bridges, and reads what
    /// they and the run reported.
    pub fn finish(mut self, limit: Duration) -> LoopFigures {
        let t = Instant::now();
        let mut run = self.run.take().expect("started");
        let run_exit = loop {
            match run.try_wait() {
                Ok(Some(s)) => break s.code(),
                Ok(None) if t.elapsed() < limit => std::thread::sleep(Duration::from_millis(20)),
                _ => {
                    let _ = run.kill();
                    break run.wait().ok().and_then(|s| s.code());
                }
            }
        };
        std::thread::sleep(Duration::from_millis(300));
        let cpu: Vec<f64> = self
            .bridges
            .iter()
            .map(|c| process_cpu_ns(c.id()))
            .collect();
        let exits = self.bridges.drain(..).map(stop).collect();
        let reports = ["plant-side", "controller-side"].map(|side| {
            read_json::<BridgeReport>(&self.dir.join(format!("bridge-{side}.json"))).ok()
        });
        figures(
            (&self.key_prefix, &self.services_prefix),
            &self.dir.join("run"),
            run_exit,
            (&reports, exits, &cpu),
        )
    }
}

/// The figures of one loop from its run's folder and its bridges'
/// reports, exit codes and CPU time (ns, plant side first).
pub fn figures(
    (key_prefix, services_prefix): (&str, &str),
    run_dir: &Path,
    run_exit: Option<i32>,
    (bridges, bridge_exits, bridge_cpu): (&[Option<BridgeReport>; 2], Vec<Option<i32>>, &[f64]),
) -> LoopFigures {
    #[derive(serde::Deserialize)]
    struct Parts {
        plant: Option<plant_report::PlantReport>,
        controller: Option<Hygiene>,
        replay: Option<bench_report::run::ReplayCheck>,
    }
    #[derive(serde::Deserialize)]
    struct Hygiene {
        hygiene: loop_platform::thread_counters::ThreadCounterReport,
    }
    let parts: Option<Parts> = read_json(&run_dir.join("report.json")).ok();
    let per_tick = |h: &loop_platform::thread_counters::ThreadCounterReport| {
        (h.counts.user_cpu_ns + h.counts.system_cpu_ns) as f64 / h.cycles.max(1) as f64
    };
    let p = parts.as_ref().and_then(|r| r.plant.as_ref());
    let ticks = p.map_or(0, |p| p.trial_ticks);
    let stream = |side: usize, name: &str| {
        bridges[side]
            .as_ref()
            .and_then(|b| b.streams.iter().find(|s| s.stream == name))
            .map_or(0, |s| s.forwarded)
    };
    let bridge_ns = |i: usize| bridge_cpu.get(i).copied().unwrap_or(0.0) / ticks.max(1) as f64;
    LoopFigures {
        key_prefix: key_prefix.into(),
        services_prefix: services_prefix.into(),
        run_dir: run_dir.display().to_string(),
        run_exit,
        replay_identical: parts
            .as_ref()
            .and_then(|r| r.replay.as_ref())
            .map(|r| r.identical),
        trial_ticks: ticks,
        answered: p.map_or(0, |p| p.answered),
        missed: p.map_or(0, |p| p.missed),
        rejected_torques: p.map_or(0, |p| p.rejected_torques),
        state_to_torque: p
            .and_then(|p| loop_stats::find(&p.histograms, Series::StateToTorque))
            .map(|h| h.summary),
        bridge_exits,
        state_keys: bridges
            .iter()
            .map(|b| b.as_ref().map_or(String::new(), |b| b.state_key.clone()))
            .collect(),
        states_forwarded: vec![stream(0, "state"), stream(1, "state")],
        contract_queries: bridges[0].as_ref().map_or(0, |b| {
            debug_assert_eq!(b.side, BridgeSide::PlantSide);
            b.contract_queries
        }),
        cpu_per_tick: LoopCpu {
            plant_ns: p.map_or(0.0, |p| per_tick(&p.hygiene)),
            controller_ns: parts
                .as_ref()
                .and_then(|r| r.controller.as_ref())
                .map_or(0.0, |c| per_tick(&c.hygiene)),
            plant_side_bridge_ns: bridge_ns(0),
            controller_side_bridge_ns: bridge_ns(1),
        },
    }
}

/// A process's user and system CPU time so far (ns), all its threads, from
/// /proc/PID/stat (in clock ticks of 1/100 s, Linux's USER_HZ); 0 when it
/// is gone.
pub fn process_cpu_ns(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // The fields after the command's closing parenthesis: state is the
    // first, utime the 12th and stime the 13th.
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .map_or(Vec::new(), |(_, r)| r.split_whitespace().collect());
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(0)
    };
    (ticks(11) + ticks(12)) as f64 * 1e7
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_busy_process_has_cpu_time_and_a_gone_one_none() {
        // A child, not this process: under qemu's user-mode emulation
        // /proc/self/stat is qemu's own, with no CPU time in it.
        let mut busy = std::process::Command::new("sh")
            .args(["-c", "while :; do :; done"])
            .spawn()
            .unwrap();
        let t = std::time::Instant::now();
        let mut cpu = 0.0;
        while cpu == 0.0 && t.elapsed().as_secs() < 30 {
            std::thread::sleep(std::time::Duration::from_millis(20));
            cpu = super::process_cpu_ns(busy.id());
        }
        busy.kill().unwrap();
        busy.wait().unwrap();
        assert!(
            cpu >= 1e7,
            "a busy child shows at least one clock tick: {cpu} ns"
        );
        assert_eq!(super::process_cpu_ns(u32::MAX), 0.0);
    }

    #[test]
    fn the_first_loop_keeps_the_runs_prefixes_and_the_others_get_their_own() {
        assert_eq!(
            super::prefixes(0, "xh", "puma-ilc"),
            ("xh".into(), "puma-ilc".into())
        );
        assert_eq!(
            super::prefixes(3, "xh", "puma-ilc"),
            ("xh-3".into(), "puma-ilc-loop3".into())
        );
    }
}
