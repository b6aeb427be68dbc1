//! `bench cross-host`: the loop on two hosts. It makes two namespace hosts
//! on this machine (`lab::netns`), the certificates of a mutual-TLS link,
//! measures the network's floor (a zenoh ping-pong between the same hosts)
//! and the local iceoryx2 round trip, then runs plant and plant-side bridge
//! on one host, controller and controller-side bridge on the other, and
//! reports the state-to-torque latency against those floors
//! (docs/cross-host.md). Needs root, and `loop-bridge` beside `bench`.

use crate::cli::TrialsArgs;
use crate::lab::cross_loops;
use crate::lab::cross_router::Router;
use crate::lab::netns::{self, Host};
use anyhow::{bail, Context};
use bench_report::cross_host::{
    BridgeAllocations, CrossHostReport, HostInfo, LinkOutage, ReaderRun, Refusal, GOAL_P50_RATIO,
};
use loop_core::Config;
use loop_stats::bridge_report::{BridgeReport, BridgeSide, FloorReport};
use loop_stats::{Series, Summary};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The certificate script (deploy/cross-host/make-certs.sh), run from memory.
const MAKE_CERTS: &str = include_str!("../../../deploy/cross-host/make-certs.sh");
/// The bridges' port on the link; the floor's is the next one.
const PORT: u16 = 7447;

/// Arguments of `bench cross-host`.
#[derive(Debug, Clone, clap::Args)]
pub struct CrossHostArgs {
    #[command(flatten)]
    /// The configuration (both hosts get it, with their [bridge]), the
    /// trial shape, the output folder.
    pub trials: TrialsArgs,
    /// Round trips of the zenoh floor (one per period).
    #[arg(long, default_value_t = 3000, value_name = "N")]
    pub floor_count: u64,
    /// Plain TCP on the link (`bridge.insecure`) instead of QUIC with mutual TLS.
    #[arg(long)]
    pub insecure: bool,
    /// Take the link down this many seconds into the run...
    #[arg(long, value_name = "S")]
    pub link_down_at_s: Option<f64>,
    /// ...for this long (ms).
    #[arg(long, default_value_t = 200, value_name = "MS")]
    pub link_down_ms: u64,
    /// Delay (us) the plant-side bridge adds to each torque it receives.
    #[arg(long, default_value_t = 0, value_name = "US")]
    pub inject_delay_us: u64,
    /// Uniform jitter (± us) around that delay.
    #[arg(long, default_value_t = 0, value_name = "US")]
    pub inject_jitter_us: u64,
    /// Share of received torques the plant-side bridge drops.
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub inject_loss: f64,
    /// Seed of the injected fates.
    #[arg(long, default_value_t = 1)]
    pub inject_seed: u64,
    /// Override one key on the controller's host only (repeatable), e.g.
    /// its own `services.iceoryx2-config`.
    #[arg(long = "controller-set", value_name = "KEY=VALUE")]
    pub controller_set: Vec<String>,
    /// Through a zenoh router on a third host (`loop-bridge router`, mutual
    /// TLS on both legs): both bridges in client mode.
    #[arg(long)]
    pub router: bool,
    /// Kill the router (SIGKILL) this many seconds into the run...
    #[arg(long, value_name = "S", requires = "router")]
    pub router_down_at_s: Option<f64>,
    /// ...and start it again after this long (ms).
    #[arg(long, default_value_t = 300, value_name = "MS")]
    pub router_down_ms: u64,
    /// Loops to run at once through the router, each a plant and
    /// controller of its own services prefix with a bridge pair of its own
    /// key prefix (needs --router).
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub loops: usize,
    /// An outside zenoh client to run on the controller's host mid-run
    /// (a command line, e.g. `python3 bench/scripts/zenoh-telemetry-reader.py`).
    /// The lab appends `--doc`, `--connect`, `--ca`, `--cert`, `--key`
    /// (a certificate of its own), `--key-prefix`, `--services-prefix` and
    /// `--out`; `cross-host.json` reports its exit and output.
    #[arg(long, value_name = "COMMAND")]
    pub reader: Option<String>,
    /// FAULT INJECTION (tests): the controller's host shows a certificate
    /// of another authority; the run is replaced by the refusal check.
    #[arg(long, hide = true)]
    pub fault_rogue_certificate: bool,
}

/// The executable `loop-bridge`, beside this one.
fn bridge_exe() -> anyhow::Result<PathBuf> {
    let me = std::env::current_exe().context("locating bench")?;
    let exe = me.with_file_name("loop-bridge");
    if !exe.is_file() {
        bail!(
            "{} is missing: build it beside bench (cargo build --release -p bridge -p bench)",
            exe.display()
        );
    }
    Ok(exe)
}

/// Runs `bench cross-host`.
pub fn run(args: &CrossHostArgs) -> anyhow::Result<u8> {
    let cfg = args.trials.load(&[])?;
    cfg.validate()?;
    let dir = args.trials.out_dir("cross-host")?.canonicalize()?;
    let bridge = bridge_exe()?;
    if args.router && args.fault_rogue_certificate {
        bail!("--fault-rogue-certificate checks peer mode; leave out --router");
    }
    if args.loops == 0 || (args.loops > 1 && !args.router) {
        bail!(
            "--loops {}: one loop, or several through --router",
            args.loops
        );
    }
    let (mut plant, mut ctrl) = (Host::start("plant")?, Host::start("controller")?);
    let router_host = if args.router {
        Some(Router::join(&mut plant, &mut ctrl)?)
    } else {
        netns::join(&mut plant, &mut ctrl)?;
        None
    };
    eprintln!(
        "cross-host: hosts up: plant {} ({}), controller {} ({}){}",
        plant.address,
        plant.device,
        ctrl.address,
        ctrl.device,
        router_host.as_ref().map_or(String::new(), |(_, a)| format!(
            ", router {} and {}",
            a[0], a[1]
        ))
    );
    let router_addresses = router_host.as_ref().map(|(_, a)| a.clone());
    let certs = make_certs(
        &dir,
        (&plant, &ctrl, router_addresses.as_ref()),
        args.fault_rogue_certificate,
    )?;
    let prefix = format!("xhost-{}", std::process::id());
    let seat = Seat {
        services_prefix: &prefix,
        key_prefix: None,
        tag: "",
    };
    let hosts = (&plant, router_addresses.as_ref());
    let (pcfg, ccfg) = host_configs(&cfg, &dir, &seat, hosts, &certs, args)?;
    let mut more_loops = Vec::new();
    for k in 1..args.loops {
        let (sp, kp) = cross_loops::prefixes(k, &prefix, &cfg.bridge.key_prefix);
        let tag = format!("-{k}");
        let seat = Seat {
            services_prefix: &sp,
            key_prefix: Some(&kp),
            tag: &tag,
        };
        more_loops.push(host_configs(&cfg, &dir, &seat, hosts, &certs, args)?);
    }
    let mut router = match router_host {
        Some(h) => {
            let tls = (!args.insecure).then_some(certs.dir.as_path());
            let endpoint = |a: &str| format!("{}/{a}:{PORT}", scheme(args.insecure));
            let mut r = Router::new(h, &cfg, &dir, endpoint, tls, &bridge)?;
            r.start()?;
            Some(r)
        }
        None => None,
    };
    let mut hosts: Vec<&Host> = vec![&plant, &ctrl];
    hosts.extend(router.as_ref().map(|r| &r.host));
    let mut report = CrossHostReport {
        hosts: hosts
            .into_iter()
            .map(|h| HostInfo {
                name: h.name.clone(),
                address: h.address.clone(),
                device: h.device.clone(),
            })
            .collect(),
        mode: if args.router { "client" } else { "peer" }.into(),
        router: None,
        router_outage: None,
        tls: !args.insecure,
        floor: None,
        local_round_trip: None,
        state_to_torque: None,
        p50_over_floor: None,
        goal_p50_ratio: GOAL_P50_RATIO,
        run_exit: None,
        run_dir: dir.join("run").display().to_string(),
        link_outage: None,
        watch: None,
        bridges: Vec::new(),
        bridge_exits: Vec::new(),
        refusal: None,
        bridge_allocations_per_sample: Default::default(),
        reader: None,
        loops: Vec::new(),
    };
    let lab = Lab {
        bridge,
        plant,
        ctrl,
        pcfg,
        ccfg,
        dir,
        more_loops,
    };
    if args.fault_rogue_certificate {
        report.refusal = Some(refusal_check(&lab)?);
    } else {
        report.floor = Some(zenoh_floor(&lab, args.floor_count, args)?);
        let local =
            crate::lab::floors::measure_pingpong(&cfg, &args.trials.config.to_args(&[]), 3.0)?;
        report.local_round_trip = Some(local.summary);
        run_loop(&lab, args, &mut router, &mut report)?;
    }
    report.router = router.map(Router::finish);
    let dir = &lab.dir;
    let path = dir.join("cross-host.json");
    loop_platform::fsutil::write_atomic(&path, serde_json::to_string_pretty(&report)?.as_bytes())?;
    print_summary(&report);
    println!("report: {}", path.display());
    Ok(verdict(&report))
}

/// 0 when every loop's run completed (or the rogue bridge was refused), else 1.
fn verdict(r: &CrossHostReport) -> u8 {
    let every_loop = r.loops.iter().all(|l| l.run_exit == Some(0));
    match (&r.refusal, r.run_exit) {
        (Some(f), _) if f.exit_code != Some(0) && f.contract_queries == 0 => 0,
        (None, Some(0)) if every_loop => 0,
        _ => 1,
    }
}

/// The two hosts, their configuration files, the output folder and the
/// bridge executable: what every step of the lab works with.
struct Lab {
    bridge: PathBuf,
    plant: Host,
    ctrl: Host,
    pcfg: PathBuf,
    ccfg: PathBuf,
    dir: PathBuf,
    /// The configuration pairs of loops 1.. (`--loops`).
    more_loops: Vec<(PathBuf, PathBuf)>,
}

/// The authority, each host's certificate, and (for the refusal check) a
/// rogue one for the controller's host.
pub(crate) struct Certs {
    dir: PathBuf,
    controller_dir: PathBuf,
}

fn make_certs(
    dir: &Path,
    (plant, ctrl, router): (&Host, &Host, Option<&[String; 2]>),
    rogue: bool,
) -> anyhow::Result<Certs> {
    let certs = dir.join("certs");
    let script = |out: &Path, pairs: &[String]| -> anyhow::Result<()> {
        let o = Command::new("bash")
            .args(["-c", MAKE_CERTS, "make-certs.sh"])
            .arg(out)
            .args(pairs)
            .output()
            .context("running bash")?;
        if !o.status.success() {
            bail!(
                "making certificates: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            );
        }
        Ok(())
    };
    let pair = |h: &Host| format!("{}={}", h.name, h.address);
    // `reader`: an outside client on the controller's host (--reader).
    let mut pairs = vec![pair(plant), pair(ctrl), format!("reader={}", ctrl.address)];
    // The router's: valid for its address on each link.
    pairs.extend(router.map(|a| format!("router={},{}", a[0], a[1])));
    script(&certs, &pairs)?;
    let controller_dir = if rogue {
        let r = dir.join("certs-rogue");
        script(&r, &[pair(ctrl)])?;
        r
    } else {
        certs.clone()
    };
    Ok(Certs {
        dir: certs,
        controller_dir,
    })
}

/// Which loop a pair of host configurations is for: its iceoryx2 services
/// prefix, its zenoh key prefix (None: the configuration's) and the tag
/// of its files (`plant{tag}.toml`).
pub(crate) struct Seat<'a> {
    pub services_prefix: &'a str,
    pub key_prefix: Option<&'a str>,
    pub tag: &'a str,
}

/// Each host's configuration file: the loop's, with its [bridge].
pub(crate) fn host_configs(
    cfg: &Config,
    dir: &Path,
    seat: &Seat,
    (plant, router): (&Host, Option<&[String; 2]>),
    certs: &Certs,
    args: &CrossHostArgs,
) -> anyhow::Result<(PathBuf, PathBuf)> {
    let endpoint = |address: &str| format!("{}/{address}:{PORT}", scheme(args.insecure));
    // Peer mode: the plant's side listens, the controller's dials it.
    // Through a router: both dial its address on their own link, as clients.
    let endpoints = |listen: bool| match router {
        None if listen => (vec![endpoint(&plant.address)], vec![]),
        None => (vec![], vec![endpoint(&plant.address)]),
        Some(a) => (vec![], vec![endpoint(&a[if listen { 0 } else { 1 }])]),
    };
    let write = |name: &str, listen: bool, cert_dir: &Path| -> anyhow::Result<PathBuf> {
        let mut c = if listen {
            cfg.clone()
        } else {
            args.trials.load(&args.controller_set)?
        };
        c.services.prefix = seat.services_prefix.to_string();
        if let Some(k) = seat.key_prefix {
            c.bridge.key_prefix = k.to_string();
        }
        let b = &mut c.bridge;
        (b.listen, b.connect) = endpoints(listen);
        if router.is_some() {
            b.mode = loop_core::config::BridgeMode::Client;
        }
        b.insecure = args.insecure;
        if !args.insecure {
            b.tls_ca = certs.dir.join("ca.pem").display().to_string();
            b.tls_cert = cert_dir.join(format!("{name}.pem")).display().to_string();
            b.tls_key = cert_dir
                .join(format!("{name}-key.pem"))
                .display()
                .to_string();
        }
        c.validate()?;
        let path = dir.join(format!("{name}{}.toml", seat.tag));
        std::fs::write(&path, c.to_toml_string())?;
        Ok(path)
    };
    Ok((
        write("plant", true, &certs.dir)?,
        write("controller", false, &certs.controller_dir)?,
    ))
}

/// A `loop-bridge` process on `host`, its standard error in `DIR/NAME.log`.
pub(crate) fn start_bridge(
    bridge: &Path,
    host: &Host,
    sub: &str,
    config: &Path,
    dir: &Path,
    extra: &[String],
) -> anyhow::Result<Child> {
    let log = std::fs::File::create(dir.join(format!("bridge-{sub}.log")))?;
    let mut cmd = host.command(bridge);
    crate::child::tie_to_this_process(&mut cmd)
        .arg(sub)
        .arg("--config")
        .arg(config)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(log))
        .spawn()
        .with_context(|| format!("starting loop-bridge {sub} on the {} host", host.name))
}

/// How long a child may take to stop after SIGTERM. A bridge's last act is
/// the fsync of its report, which waits behind whatever else the machine is
/// writing back: on a machine writing a build's gigabytes it can take over
/// 10 s (docs/notes/2026-12-23-ci-schedule.md).
const STOP_LIMIT: Duration = Duration::from_secs(30);

/// Stops a child with SIGTERM and waits for it (killed after [`STOP_LIMIT`]).
pub(crate) fn stop(mut child: Child) -> Option<i32> {
    let _ = loop_platform::sys::send_signal(child.id(), libc::SIGTERM);
    let t = Instant::now();
    while t.elapsed() < STOP_LIMIT {
        if let Ok(Some(s)) = child.try_wait() {
            return s.code();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    eprintln!(
        "cross-host: process {} did not stop within {} s of SIGTERM; killed. Its threads \
         (name, state, kernel wait): {}",
        child.id(),
        STOP_LIMIT.as_secs(),
        threads_of(child.id())
    );
    let _ = child.kill();
    child.wait().ok().and_then(|s| s.code())
}

/// Each thread of `pid` as `name state wchan`, from /proc: where a process
/// that does not stop is waiting (`D fsync...`, `S futex_wait...`).
fn threads_of(pid: u32) -> String {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return "(gone)".into();
    };
    let read = |p: std::path::PathBuf| std::fs::read_to_string(p).unwrap_or_default();
    let mut out: Vec<String> = tasks
        .flatten()
        .map(|t| {
            let stat = read(t.path().join("stat"));
            // The state follows the parenthesised name, which may hold spaces.
            let state = stat
                .rsplit(") ")
                .next()
                .unwrap_or("?")
                .get(..1)
                .unwrap_or("?");
            let wchan = read(t.path().join("wchan"));
            format!("{} {state} {wchan}", read(t.path().join("comm")).trim())
        })
        .collect();
    out.sort();
    out.join("; ")
}

/// The zenoh ping-pong between the two hosts, before the loop starts.
fn zenoh_floor(lab: &Lab, count: u64, args: &CrossHostArgs) -> anyhow::Result<FloorReport> {
    let insecure = args.insecure;
    let Lab {
        bridge,
        plant,
        ctrl,
        pcfg,
        ccfg,
        ..
    } = lab;
    eprintln!("cross-host: the network's floor: {count} zenoh round trips between the hosts");
    // The floor's endpoint: the bridges' with the next port. Through a
    // router, the hosts' own configurations: both dial the router.
    let port = |h: &Host| format!("[\"{}/{}:{}\"]", scheme(insecure), h.address, PORT + 1);
    let (pong_set, ping_set) = if args.router {
        (vec![], vec![])
    } else {
        (
            vec![
                "--set".to_string(),
                format!("bridge.connect={}", port(plant)),
            ],
            vec![
                "--set".to_string(),
                format!("bridge.listen={}", port(plant)),
            ],
        )
    };
    let pong = crate::child::tie_to_this_process(&mut ctrl.command(bridge))
        .args(["floor-pong", "--config"])
        .arg(ccfg)
        .args(pong_set)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()?;
    let out = plant
        .command(bridge)
        .args(["floor-ping", "--count", &count.to_string(), "--config"])
        .arg(pcfg)
        .args(ping_set)
        .output()?;
    stop(pong);
    if !out.status.success() {
        bail!(
            "the zenoh floor failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(serde_json::from_slice(&out.stdout)?)
}

/// The link's scheme: QUIC with mutual TLS, or plain TCP when told.
fn scheme(insecure: bool) -> &'static str {
    if insecure {
        "tcp"
    } else {
        "quic"
    }
}

/// Both bridges, then `bench run` on the plant's host with the controller
/// on the other; the outage and the watch while it runs.
fn run_loop(
    lab: &Lab,
    args: &CrossHostArgs,
    router: &mut Option<Router>,
    report: &mut CrossHostReport,
) -> anyhow::Result<()> {
    let Lab {
        bridge,
        plant,
        ctrl,
        pcfg,
        ccfg,
        dir,
        more_loops,
    } = lab;
    let inject: Vec<String> = [
        ("--inject-delay-us", args.inject_delay_us.to_string()),
        ("--inject-jitter-us", args.inject_jitter_us.to_string()),
        ("--inject-loss", args.inject_loss.to_string()),
        ("--inject-seed", args.inject_seed.to_string()),
    ]
    .into_iter()
    .flat_map(|(k, v)| [k.to_string(), v])
    .collect();
    let [pb, cb] = cross_loops::start_bridges((bridge, plant, ctrl), (pcfg, ccfg), dir, &inject)?;
    let mut seats = Vec::new();
    for (k, (p, c)) in more_loops.iter().enumerate() {
        let at = dir.join(format!("loop-{}", k + 1));
        seats.push(cross_loops::start((bridge, plant, ctrl), (p, c), at)?);
    }
    let bench = std::env::current_exe()?;
    let run_dir = dir.join("run");
    let mut run = cross_loops::start_run(plant, ctrl, pcfg, dir)?;
    eprintln!(
        "cross-host: the loop runs (bench run on the plant's host; logs in {})",
        dir.display()
    );
    let started = Instant::now();
    let mut outage = args.link_down_at_s.map(|at| (at, false));
    let mut router_outage = args.router_down_at_s.map(|at| (at, false));
    let mut watched = false;
    let mut reader = None;
    let code = loop {
        if let Some(s) = run.try_wait()? {
            break s.code();
        }
        if let (Some((at, false)), Some(r)) = (router_outage, router.as_mut()) {
            if started.elapsed().as_secs_f64() >= at {
                report.router_outage = Some(restart_router(r, at, args.router_down_ms)?);
                router_outage = Some((at, true));
            }
        }
        if let Some((at, false)) = outage {
            if started.elapsed().as_secs_f64() >= at {
                report.link_outage = Some(take_link_down(plant, at, args.link_down_ms)?);
                outage = Some((at, true));
            }
        }
        // The reader starts before the watch, so that it sees the
        // snapshot the watch shows.
        if let (Some(command), None) = (&args.reader, &reader) {
            if started.elapsed() > Duration::from_secs(1) {
                reader = Some(start_reader(lab, command, args.insecure)?);
            }
        }
        if !watched && started.elapsed() > Duration::from_secs(3) {
            report.watch = watch_from(ctrl, &bench, ccfg);
            watched = true;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    report.run_exit = code;
    if let Some(r) = reader {
        report.reader = Some(finish_reader(r));
    }
    // The bridges outlive the run by a moment: the last samples cross.
    std::thread::sleep(Duration::from_millis(300));
    let bridge_cpu = [pb.id(), cb.id()].map(cross_loops::process_cpu_ns);
    let (pe, ce) = (stop(pb), stop(cb));
    report.bridge_exits = vec![pe, ce];
    for (side, exit) in [("plant-side", pe), ("controller-side", ce)] {
        match read_json::<BridgeReport>(&dir.join(format!("bridge-{side}.json"))) {
            Ok(r) => report.bridges.push(r),
            Err(e) => eprintln!(
                "cross-host: warning: the {side} bridge (exit {exit:?}) left no report: {e}"
            ),
        }
    }
    report.bridge_allocations_per_sample = BridgeAllocations::of(&report.bridges);
    let mine = [BridgeSide::PlantSide, BridgeSide::ControllerSide]
        .map(|side| report.bridges.iter().find(|b| b.side == side).cloned());
    let pcfg_now = Config::load(Some(pcfg), &[])?;
    report.loops.push(cross_loops::figures(
        (&pcfg_now.bridge.key_prefix, &pcfg_now.services.prefix),
        &run_dir,
        code,
        (&mine, vec![pe, ce], &bridge_cpu),
    ));
    report
        .loops
        .extend(seats.into_iter().map(|s| s.finish(STOP_LIMIT)));
    let run_report: Option<PlantPart> = read_json(&run_dir.join("report.json")).ok();
    let s2t = run_report
        .as_ref()
        .and_then(|r| r.plant.as_ref())
        .and_then(|p| loop_stats::find(&p.histograms, Series::StateToTorque))
        .map(|h| h.summary);
    report.state_to_torque = s2t;
    report.p50_over_floor = match (s2t, &report.floor, report.local_round_trip) {
        (Some(s), Some(f), Some(l)) if f.round_trip.p50_ns + l.p50_ns > 0 => {
            Some(s.p50_ns as f64 / (f.round_trip.p50_ns + l.p50_ns) as f64)
        }
        _ => None,
    };
    Ok(())
}

/// A running `--reader`: its child and what the report says of it.
struct Reader {
    child: Child,
    command: Vec<String>,
    output: PathBuf,
    stderr: PathBuf,
}

/// Starts the `--reader` command on the controller's host, pointed at the
/// plant-side bridge's endpoint with a certificate of its own.
fn start_reader(lab: &Lab, command: &str, insecure: bool) -> anyhow::Result<Reader> {
    let cfg = Config::load(Some(&lab.pcfg), &[])?;
    let certs = lab.dir.join("certs");
    let output = lab.dir.join("reader.jsonl");
    let stderr = lab.dir.join("reader.err");
    let path = |p: PathBuf| p.display().to_string();
    // The page the reader is written against: the source tree's, else the package's.
    let doc = [
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/cross-host.md"),
        PathBuf::from("/usr/share/doc/puma-ilc/CROSS-HOST.md"),
    ]
    .into_iter()
    .find(|p| p.is_file())
    .context("docs/cross-host.md is in neither the source tree nor /usr/share/doc/puma-ilc")?;
    let mut argv: Vec<String> = command.split_whitespace().map(String::from).collect();
    // The plant's side's listen endpoint, or (through a router) the
    // router's address on the controller's link.
    let ccfg = Config::load(Some(&lab.ccfg), &[])?;
    let endpoint = match cfg.bridge.listen.first() {
        Some(e) => e.clone(),
        None => ccfg.bridge.connect.first().cloned().unwrap_or_default(),
    };
    argv.extend(["--doc".into(), path(doc), "--connect".into(), endpoint]);
    if !insecure {
        for (flag, file) in [
            ("--ca", "ca.pem"),
            ("--cert", "reader.pem"),
            ("--key", "reader-key.pem"),
        ] {
            argv.extend([flag.into(), path(certs.join(file))]);
        }
    }
    argv.extend([
        "--key-prefix".into(),
        cfg.bridge.key_prefix.clone(),
        "--services-prefix".into(),
        cfg.services.prefix.clone(),
        "--out".into(),
        path(output.clone()),
    ]);
    let (program, rest) = argv.split_first().context("--reader is empty")?;
    let mut cmd = lab.ctrl.command(program);
    let child = crate::child::tie_to_this_process(&mut cmd)
        .args(rest)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(std::fs::File::create(&stderr)?))
        .spawn()
        .with_context(|| format!("starting the reader {program} on the controller's host"))?;
    eprintln!(
        "cross-host: the reader runs on the controller's host: {}",
        argv.join(" ")
    );
    Ok(Reader {
        child,
        command: argv,
        output,
        stderr,
    })
}

/// Waits for the reader (killed after [`STOP_LIMIT`]) and reports it.
fn finish_reader(mut r: Reader) -> ReaderRun {
    let t = Instant::now();
    let exit_code = loop {
        match r.child.try_wait() {
            Ok(Some(s)) => break s.code(),
            Ok(None) if t.elapsed() < STOP_LIMIT => std::thread::sleep(Duration::from_millis(50)),
            _ => {
                let _ = r.child.kill();
                break r.child.wait().ok().and_then(|s| s.code());
            }
        }
    };
    let stderr = std::fs::read_to_string(&r.stderr).unwrap_or_default();
    let tail: Vec<&str> = stderr.lines().rev().take(20).collect();
    ReaderRun {
        command: r.command,
        exit_code,
        output: r.output.display().to_string(),
        stderr: tail.into_iter().rev().collect::<Vec<_>>().join("\n"),
    }
}

/// The plant's part of a run's report, which is the same for any joint count.
#[derive(serde::Deserialize)]
struct PlantPart {
    plant: Option<plant_report::PlantReport>,
}

fn take_link_down(plant: &Host, at_s: f64, ms: u64) -> anyhow::Result<LinkOutage> {
    eprintln!("cross-host: link down for {ms} ms");
    let t = Instant::now();
    plant.link(false)?;
    std::thread::sleep(Duration::from_millis(ms));
    plant.link(true)?;
    Ok(LinkOutage {
        at_s,
        ms,
        measured_ms: t.elapsed().as_secs_f64() * 1e3,
    })
}

/// Kills the router with SIGKILL, waits `ms`, and starts it again.
fn restart_router(r: &mut Router, at_s: f64, ms: u64) -> anyhow::Result<LinkOutage> {
    eprintln!("cross-host: the router killed, started again after {ms} ms");
    let t = Instant::now();
    r.kill();
    std::thread::sleep(Duration::from_millis(ms));
    r.start()?;
    Ok(LinkOutage {
        at_s,
        ms,
        measured_ms: t.elapsed().as_secs_f64() * 1e3,
    })
}

/// `bench watch --once --json` on `host`: the telemetry that crossed the bridge.
fn watch_from(host: &Host, bench: &Path, config: &Path) -> Option<serde_json::Value> {
    let out = host
        .command(bench)
        .args(["watch", "--once", "--json", "--timeout", "10", "--config"])
        .arg(config)
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!(
            "cross-host: warning: bench watch on the {} host: {}",
            host.name,
            String::from_utf8_lossy(&out.stderr).trim()
        );
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

/// A plant alone on its host, its bridge, and a controller-side bridge with
/// a rogue certificate: the rogue one must be refused, with nothing through.
fn refusal_check(lab: &Lab) -> anyhow::Result<Refusal> {
    let Lab {
        bridge,
        plant,
        ctrl,
        pcfg,
        ccfg,
        dir,
        ..
    } = lab;
    let bench = std::env::current_exe()?;
    let plant_proc = crate::child::tie_to_this_process(&mut plant.command(&bench))
        .args(["plant", "--config"])
        .arg(pcfg)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(std::fs::File::create(dir.join("plant.log"))?))
        .spawn()?;
    let stats = vec![
        "--stats-out".to_string(),
        dir.join("bridge-plant-side.json").display().to_string(),
    ];
    let pb = start_bridge(bridge, plant, "plant-side", pcfg, dir, &stats)?;
    let quick = ["--connect-timeout-s", "5", "--wait-s", "8"].map(str::to_string);
    let mut cb = start_bridge(bridge, ctrl, "controller-side", ccfg, dir, &quick)?;
    let t = Instant::now();
    let exit = loop {
        if let Some(s) = cb.try_wait()? {
            break s.code();
        }
        if t.elapsed() > Duration::from_secs(40) {
            break stop(cb);
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    stop(pb);
    stop(plant_proc);
    let log = std::fs::read_to_string(dir.join("bridge-controller-side.log")).unwrap_or_default();
    let message = log
        .lines()
        .rfind(|l| l.contains("error"))
        .unwrap_or("")
        .to_string();
    let queries =
        read_json::<BridgeReport>(&dir.join("bridge-plant-side.json")).map(|r| r.contract_queries);
    Ok(Refusal {
        exit_code: exit,
        message,
        contract_queries: queries.unwrap_or(u64::MAX),
    })
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))
}

fn us(s: &Summary) -> String {
    format!(
        "p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us",
        s.p50_ns as f64 / 1e3,
        s.p99_ns as f64 / 1e3,
        s.p999_ns as f64 / 1e3
    )
}

fn print_summary(r: &CrossHostReport) {
    if let Some(f) = &r.refusal {
        println!(
            "rogue certificate: controller-side bridge exit {:?}, contract queries answered {}: {}",
            f.exit_code, f.contract_queries, f.message
        );
        return;
    }
    println!("mode: {}", r.mode);
    if let Some(x) = &r.router {
        println!(
            "router: {:?}, started {} times, exits {:?}",
            x.endpoints, x.starts, x.exits
        );
    }
    if let Some(o) = &r.router_outage {
        println!(
            "router killed at {:.1} s, back after {:.0} ms",
            o.at_s, o.measured_ms
        );
    }
    if let Some(f) = &r.floor {
        println!(
            "zenoh floor ({} B / {} B, {} sent, {} lost): {}",
            f.ping_bytes,
            f.pong_bytes,
            f.sent,
            f.lost,
            us(&f.round_trip)
        );
    }
    if let Some(l) = &r.local_round_trip {
        println!("local iceoryx2 round trip: {}", us(l));
    }
    if let Some(s) = &r.state_to_torque {
        println!("cross-host state-to-torque: {}", us(s));
    }
    if let Some(x) = r.p50_over_floor {
        println!(
            "p50 / (zenoh floor p50 + local round trip p50) = {x:.2} (goal <= {:.1})",
            r.goal_p50_ratio
        );
    }
    for b in &r.bridges {
        for s in &b.streams {
            println!(
                "bridge {:?} {} {}: {} forwarded, {:.2} allocations per sample ({} pool), {:.4} per steady sample reached the system allocator",
                b.side,
                s.stream,
                s.direction,
                s.forwarded,
                s.allocations_per_sample,
                if s.pool { "from its" } else { "NO" },
                s.steady_system_allocations_per_sample()
            );
        }
    }
    let a = r.bridge_allocations_per_sample;
    println!(
        "bridge allocations per sample reaching the system allocator: plant side {:?}, controller side {:?}",
        a.plant_side, a.controller_side
    );
    if let Some(x) = &r.reader {
        println!(
            "outside reader: exit {:?}, {} snapshots in {}",
            x.exit_code,
            std::fs::read_to_string(&x.output).map_or(0, |t| t.lines().count()),
            x.output
        );
    }
    if r.loops.len() > 1 {
        for l in &r.loops {
            let c = l.cpu_per_tick;
            println!(
                "loop {} ({}): exit {:?}, replay identical {:?}, {} of {} ticks answered, state-to-torque {}; CPU per tick: plant {:.0} ns, controller {:.0} ns, bridges {:.0} + {:.0} ns",
                l.key_prefix,
                l.services_prefix,
                l.run_exit,
                l.replay_identical,
                l.answered,
                l.trial_ticks,
                l.state_to_torque.as_ref().map_or("-".into(), us),
                c.plant_ns,
                c.controller_ns,
                c.plant_side_bridge_ns,
                c.controller_side_bridge_ns
            );
        }
    }
    println!("bench run exit: {:?}", r.run_exit);
}

#[cfg(test)]
mod tests {
    #[test]
    fn threads_of_names_each_thread_with_its_state() {
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let parked = std::thread::Builder::new()
            .name("parked-probe".into())
            .spawn(move || rx.recv())
            .unwrap();
        // A thread blocked in recv sleeps in the kernel on a futex; the
        // wait's symbol is the kernel's (futex_wait_queue, __futex_wait).
        let asleep_on_a_futex = |threads: &str| {
            threads
                .split("; ")
                .any(|t| t.starts_with("parked-probe S ") && t.contains("futex"))
        };
        let start = std::time::Instant::now();
        let threads = loop {
            let threads = super::threads_of(std::process::id());
            if asleep_on_a_futex(&threads) || start.elapsed().as_secs() >= 10 {
                break threads;
            }
            std::thread::yield_now();
        };
        assert!(asleep_on_a_futex(&threads), "{threads}");
        tx.send(()).unwrap();
        parked.join().unwrap().unwrap();
        assert_eq!(super::threads_of(u32::MAX), "(gone)");
    }
}
