//! Child processes that die with the harness. Every process `bench` starts
//! (plant, controller, ping-pong peer, cyclictest, load generators) is
//! spawned through [`tie_to_this_process`]: the kernel sends it SIGTERM when
//! `bench` dies, even by `kill -9`, so a killed harness never leaves a loop
//! holding its service prefix.

use std::process::Command;

/// Makes the child started by `cmd` receive SIGTERM (a clean stop for the
/// plant and controller) when this process dies. Between `fork` and `exec`
/// the child also checks that its parent is still this process: if `bench`
/// died before the request took effect, the child exits at once (status 1)
/// instead of running on as an orphan.
///
/// The death signal is tied to the spawning *thread*: spawn from a thread
/// that outlives the child (the main thread, or the one that waits on it).
pub fn tie_to_this_process(cmd: &mut Command) -> &mut Command {
    loop_platform::sys::die_with_parent(cmd)
}
