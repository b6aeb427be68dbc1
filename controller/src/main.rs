//! `controller`: the DO-ILC controller process on its own (same as `bench controller`).
#![forbid(unsafe_code)]

use clap::Parser;

#[global_allocator]
static ALLOC: loop_platform::alloc_count::CountingAllocator =
    loop_platform::alloc_count::CountingAllocator;

#[derive(Parser)]
#[command(
    name = "controller",
    version,
    about = "DO-ILC controller: answers each plant state with a torque over iceoryx2"
)]
struct Cli {
    #[command(flatten)]
    args: controller::args::ControllerArgs,
}

fn main() -> std::process::ExitCode {
    controller::process::main_with(&Cli::parse().args)
}
