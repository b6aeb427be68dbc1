//! `loop-bridge`: one loop's iceoryx2 services over zenoh, between the
//! plant's host and the controller's (docs/cross-host.md).
#![forbid(unsafe_code)]

use bridge::netfaults::NetFaultSpec;
use bridge::BridgeOptions;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[global_allocator]
static ALLOC: loop_platform::alloc_count::CountingAllocator =
    loop_platform::alloc_count::CountingAllocator;

#[derive(Parser)]
#[command(
    name = "loop-bridge",
    version,
    about = "Forwards one loop's iceoryx2 services over zenoh (mutual TLS) between two hosts"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Beside the plant: stands for the controller, serves the contract.
    PlantSide(SideArgs),
    /// Beside the controller: stands for the plant, checks the contract.
    ControllerSide(SideArgs),
    /// A zenoh router on `[bridge]`'s listen endpoints, for bridges in
    /// client mode (several hosts, several loops): zenoh's routing, the
    /// same TLS and lease.
    Router(RouterArgs),
    /// The network's floor, answering side (zenoh API alone).
    FloorPong(FloorArgs),
    /// The network's floor, measuring side: writes a FloorReport.
    FloorPing(FloorArgs),
}

#[derive(clap::Args)]
struct SideArgs {
    #[command(flatten)]
    config: loop_platform::cli::ConfigArgs,
    /// Write the report (JSON) here when stopped (`-`: standard output).
    #[arg(long, value_name = "FILE")]
    stats_out: Option<PathBuf>,
    /// Seconds to wait for the local peer's services or the remote contract.
    #[arg(long, default_value_t = 60.0)]
    wait_s: f64,
    /// Seconds to try the connect endpoints before giving up.
    #[arg(long, default_value_t = 30.0)]
    connect_timeout_s: f64,
    /// FAULT INJECTION: delay added to every received loop sample (us).
    #[arg(long, default_value_t = 0)]
    inject_delay_us: u64,
    /// FAULT INJECTION: uniform jitter around that delay, ± (us).
    #[arg(long, default_value_t = 0)]
    inject_jitter_us: u64,
    /// FAULT INJECTION: share of received loop samples dropped, 0..1.
    #[arg(long, default_value_t = 0.0)]
    inject_loss: f64,
    /// FAULT INJECTION: seed of the fates.
    #[arg(long, default_value_t = 1)]
    inject_seed: u64,
}

#[derive(clap::Args)]
struct RouterArgs {
    #[command(flatten)]
    config: loop_platform::cli::ConfigArgs,
}

#[derive(clap::Args)]
struct FloorArgs {
    #[command(flatten)]
    config: loop_platform::cli::ConfigArgs,
    /// Pings to send (ping side).
    #[arg(long, default_value_t = 5000)]
    count: u64,
    /// Write the FloorReport here (ping side; `-`: standard output).
    #[arg(long, value_name = "FILE", default_value = "-")]
    out: PathBuf,
    /// Seconds to try the connect endpoints.
    #[arg(long, default_value_t = 30.0)]
    connect_timeout_s: f64,
}

fn main() -> ExitCode {
    loop_transport::init_logging();
    if let Err(e) = loop_platform::signals::install_stop_handlers() {
        eprintln!("loop-bridge: error: cannot install signal handlers: {e}");
        return ExitCode::from(loop_transport::process::FAILURE);
    }
    match Cli::parse().command {
        Command::PlantSide(a) => side(&a, true),
        Command::ControllerSide(a) => side(&a, false),
        Command::Router(a) => router(&a),
        Command::FloorPong(a) => floor(&a, false),
        Command::FloorPing(a) => floor(&a, true),
    }
}

fn load(config: &loop_platform::cli::ConfigArgs) -> Result<loop_core::Config, ExitCode> {
    let cfg = config
        .load(&[])
        .and_then(|c| c.bridge.check_reachable().map(|_| c))
        .and_then(|c| bridge::session::check_credentials(&c.bridge).map(|_| c));
    cfg.map_err(|e| {
        eprintln!("loop-bridge: error: {e}");
        ExitCode::from(loop_transport::process::CONFIG)
    })
    .inspect(|c| {
        if let Some(w) = bridge::session::insecure_warning(&c.bridge) {
            eprintln!("loop-bridge: WARNING: {w}");
        }
    })
}

fn router(a: &RouterArgs) -> ExitCode {
    let cfg = match a
        .config
        .load(&[])
        .and_then(|c| bridge::session::check_credentials(&c.bridge).map(|_| c))
    {
        Ok(c) => c,
        Err(e) => {
            eprintln!("loop-bridge: error: {e}");
            return ExitCode::from(loop_transport::process::CONFIG);
        }
    };
    match bridge::router::run(&cfg) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("loop-bridge: error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn side(a: &SideArgs, plant: bool) -> ExitCode {
    let cfg = match load(&a.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let faults = NetFaultSpec {
        delay_us: a.inject_delay_us,
        jitter_us: a.inject_jitter_us,
        loss: a.inject_loss,
        seed: a.inject_seed,
    };
    if let Err(rule) = faults.check() {
        eprintln!("loop-bridge: error: {rule}");
        return ExitCode::from(loop_transport::process::CONFIG);
    }
    let opts = BridgeOptions {
        wait: Duration::from_secs_f64(a.wait_s),
        connect_timeout: Duration::from_secs_f64(a.connect_timeout_s),
        faults,
    };
    let result = if plant {
        bridge::plant_side::run(&cfg, &opts)
    } else {
        bridge::controller_side::run(&cfg, &opts)
    };
    match result {
        Ok(report) => {
            if let Some(path) = &a.stats_out {
                if let Err(e) = loop_transport::process::write_stats(path, &report) {
                    eprintln!("loop-bridge: error: {e}");
                    return ExitCode::from(loop_transport::process::FAILURE);
                }
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("loop-bridge: error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn floor(a: &FloorArgs, ping: bool) -> ExitCode {
    let cfg = match load(&a.config) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let fail = |e: String| {
        eprintln!("loop-bridge: error: {e}");
        ExitCode::from(loop_transport::process::FAILURE)
    };
    let session =
        match bridge::session::open(&cfg.bridge, Duration::from_secs_f64(a.connect_timeout_s)) {
            Ok(s) => s,
            Err(e) => return fail(e.to_string()),
        };
    // The platform as the loop has it: the bridge's core and priority, and
    // /dev/cpu_dma_latency held (the plant holds it during a run).
    let _rt = loop_platform::rt::apply(&loop_platform::rt::RtRequest {
        cpu: usize::try_from(cfg.bridge.cpu).ok(),
        fifo_priority: (cfg.bridge.priority > 0).then_some(cfg.bridge.priority),
        lock_memory: cfg.rt.lock_memory,
        dma_latency: cfg.rt.dma_latency,
        strict: false,
    });
    let prefix = &cfg.bridge.key_prefix;
    let joints = match bridge::joints(&cfg) {
        Ok(n) => n,
        Err(e) => return fail(e.to_string()),
    };
    if !ping {
        return match bridge::floor::pong(&session, prefix, joints) {
            Ok(_) => ExitCode::SUCCESS,
            Err(e) => fail(e.to_string()),
        };
    }
    let period = Duration::from_nanos(cfg.period_ns());
    match bridge::floor::ping(
        &session,
        prefix,
        joints,
        a.count,
        period,
        Duration::from_millis(100),
    ) {
        Ok(r) => match loop_transport::process::write_stats(&a.out, &r) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => fail(e.to_string()),
        },
        Err(e) => fail(e.to_string()),
    }
}
