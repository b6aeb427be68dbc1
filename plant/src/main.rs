//! `plant`: the plant process on its own (same as `bench plant`).
#![forbid(unsafe_code)]

use clap::Parser;

#[global_allocator]
static ALLOC: loop_platform::alloc_count::CountingAllocator =
    loop_platform::alloc_count::CountingAllocator;

#[derive(Parser)]
#[command(
    name = "plant",
    version,
    about = "PUMA 560 plant: owns the 1 ms clock and closes the loop over iceoryx2"
)]
struct Cli {
    #[command(flatten)]
    args: plant::args::PlantArgs,
}

fn main() -> std::process::ExitCode {
    plant::process::main_with(&Cli::parse().args)
}
