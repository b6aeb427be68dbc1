//! `bench`: the harness's command line. The logic lives in the library.
#![forbid(unsafe_code)]

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[global_allocator]
static ALLOC: loop_platform::alloc_count::CountingAllocator =
    loop_platform::alloc_count::CountingAllocator;

#[derive(Parser)]
#[command(
    name = "bench",
    version,
    about = "PUMA 560 DO-ILC loop: experiments, real-time runs and latency reports"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Plots as PNG, SVG or both (every command that draws).
    #[arg(long, global = true, value_enum, default_value = "png")]
    plot_format: bench_report::plots::PlotFormat,
}

#[derive(Subcommand)]
enum Command {
    /// Run the loop for real: plant and controller as two processes over iceoryx2 (the main job).
    Run(bench::product::run::RunArgs),
    /// Latency testing: the real loop beside the same-session floor, under load, by placement; --matrix sweeps.
    Jitter(bench::lab::jitter::JitterArgs),
    /// The loop across two hosts: two namespace hosts, mutual-TLS zenoh bridges, the network's floor (root).
    CrossHost(bench::lab::cross_host::CrossHostArgs),
    /// How the cost grows: sweep rate x wait x placement and concurrent loops; headroom per row, plots.
    Scale(bench::lab::scale::ScaleArgs),
    /// Compare two report.json files; non-zero exit past a tolerance.
    Compare(bench_gate::compare::CompareArgs),
    /// The CI jitter gate: a short run judged against a committed baseline and the same-run floor.
    Ci(bench::ci::CiArgs),
    /// Live view of a running loop (its own or a systemd unit's): latency, misses, trials; --once --json for scripts.
    Watch(bench::product::watch::WatchArgs),
    /// Check this machine's real-time readiness: pass / warn / fail with a fix for each.
    Doctor(bench::product::doctor::DoctorArgs),
    /// The dynamics of a URDF's serial chain at one state: M, bias, gravity, forward dynamics.
    Model(bench::product::model::ModelArgs),
    /// Run the paper's experiment offline: plant and controller in lockstep in one process.
    Offline(bench::product::offline::OfflineArgs),
    /// Learning laws side by side, offline: max|e| per trial, a plot, the trials to two targets.
    LearnCompare(bench::lab::learn_compare::LearnCompareArgs),
    /// The Q-filter cutoff sweep behind the robust learning law's defaults (long offline runs).
    Study(bench::lab::study::StudyArgs),
    /// The plant process (what `bench run` starts; same as the `plant` binary).
    Plant(plant::args::PlantArgs),
    /// The controller process (what `bench run` starts; same as the `controller` binary).
    Controller(controller::args::ControllerArgs),
    /// Micro-benchmark one controller step and one plant step.
    Steps(bench::lab::steps::StepsArgs),
    /// The distribution of every gate check over a set of `bench ci` runs (the evidence behind the limits).
    GateStats(bench_gate::stats::GateStatsArgs),
    /// Instructions per controller step (DO-ILC and noilc) and per plant step, under valgrind (deterministic).
    Icount(bench::lab::icount::IcountArgs),
    /// p50/p99 and the deterministic counters of a set of reports, per commit, as a table and a PNG.
    Trend(bench_gate::trend::TrendArgs),
    /// The platform's floor: a cyclictest-style absolute-sleep loop, like the plant's but with no IPC.
    Floor(bench::lab::floors::FloorArgs),
    /// The transport's floor: a bare iceoryx2 publish+notify ping-pong between two processes.
    Pingpong(bench::lab::floors::PingPongArgs),
    /// The ping-pong's peer process (started by `bench pingpong`).
    #[command(hide = true)]
    PingpongPeer(bench::lab::floors::PeerArgs),
    /// One side of an A/B gate round (started by `bench ci --against`).
    #[command(hide = true)]
    GateSide(bench::ab::side::GateSideArgs),
    /// A peer with bugs, against a real plant or controller (fault tests).
    #[command(hide = true)]
    FuzzPeer(bench::fuzz_peer::FuzzPeerArgs),
    /// The minimal ping-pong's peer process (started by `bench pingpong --minimal`).
    #[command(hide = true)]
    PingpongMinimalPeer(bench::lab::minimal::MinimalPeerArgs),
}

fn exit_for(result: anyhow::Result<u8>) -> ExitCode {
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            let bad_input = e.downcast_ref::<bench_report::input::BadInput>().is_some();
            if e.downcast_ref::<loop_core::ConfigError>().is_some() || bad_input {
                ExitCode::from(loop_transport::process::CONFIG)
            } else {
                ExitCode::from(loop_transport::process::FAILURE)
            }
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    bench_report::plots::set_format(cli.plot_format);
    match &cli.command {
        Command::Run(a) => exit_for(bench::product::run::run(a)),
        Command::Jitter(a) => exit_for(bench::lab::jitter::run(a)),
        Command::CrossHost(a) => exit_for(bench::lab::cross_host::run(a)),
        Command::Scale(a) => exit_for(bench::lab::scale::run(a)),
        Command::Compare(a) => exit_for(bench_gate::compare::run(a)),
        // 0 pass, 1 regression, 2 anything that kept the gate from judging.
        Command::Ci(a) => match bench::ci::run(a) {
            Ok(code) => ExitCode::from(code),
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(bench::ci::EXIT_TOOL_ERROR)
            }
        },
        Command::Doctor(a) => exit_for(bench::product::doctor::run(a)),
        Command::Watch(a) => exit_for(bench::product::watch::run(a)),
        Command::Model(a) => exit_for(bench::product::model::run(a)),
        Command::Offline(a) => exit_for(bench::product::offline::run(a).map(|_| 0)),
        Command::LearnCompare(a) => exit_for(bench::lab::learn_compare::run(a).map(|_| 0)),
        Command::Study(a) => exit_for(bench::lab::study::run(a).map(|_| 0)),
        Command::Plant(a) => plant::process::main_with(a),
        Command::Controller(a) => controller::process::main_with(a),
        Command::Steps(a) => exit_for(bench::lab::steps::run(a).map(|_| 0)),
        Command::Icount(a) => exit_for(bench::lab::icount::run(a)),
        Command::GateStats(a) => exit_for(bench_gate::stats::run(a)),
        Command::Trend(a) => exit_for(bench_gate::trend::run(a)),
        Command::Floor(a) => exit_for(bench::lab::floors::run_floor(a).map(|_| 0)),
        Command::Pingpong(a) => exit_for(bench::lab::floors::run_pingpong(a).map(|_| 0)),
        Command::GateSide(a) => exit_for(bench::ab::side::run(a)),
        Command::FuzzPeer(a) => exit_for(bench::fuzz_peer::run(a)),
        Command::PingpongPeer(a) => exit_for(bench::lab::floors::run_peer(a).map(|_| 0)),
        Command::PingpongMinimalPeer(a) => {
            exit_for(bench::lab::minimal::run_minimal_peer(a).map(|_| 0))
        }
    }
}
