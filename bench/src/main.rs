//! `bench`: the harness's command line. The logic lives in the library.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "bench",
    version,
    about = "PUMA 560 DO-ILC loop: experiments, real-time runs and latency reports"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the paper's experiment offline: plant and controller in lockstep in one process.
    Offline(bench::offline::OfflineArgs),
    /// Micro-benchmark one controller step and one plant step.
    Steps(bench::steps::StepsArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Offline(a) => bench::offline::run(a),
        Command::Steps(a) => bench::steps::run(a).map(|_| ()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<common::ConfigError>().is_some() {
                ExitCode::from(common::ConfigError::EXIT_CODE as u8)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
