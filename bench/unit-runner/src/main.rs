//! `unit-run`: runs installed systemd units the way systemd would, without
//! systemd (the deployment tests; see the library's documentation).
#![forbid(unsafe_code)]

use clap::Parser;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "unit-run",
    version,
    about = "Run installed systemd units the way systemd would, without systemd (deployment tests)"
)]
struct Cli {
    #[command(flatten)]
    args: unit_runner::UnitsArgs,
}

fn main() -> ExitCode {
    match unit_runner::run(&Cli::parse().args) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("unit-run: error: {e:#}");
            ExitCode::from(loop_transport::process::FAILURE)
        }
    }
}
