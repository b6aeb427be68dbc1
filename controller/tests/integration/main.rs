//! The controller crate's integration tests, one binary: the command line,
//! the allocation-free steps and the robust learning mode.
#![forbid(unsafe_code)]

/// The counting allocator, so that `no_alloc` sees every allocation.
#[global_allocator]
static ALLOC: loop_platform::alloc_count::CountingAllocator =
    loop_platform::alloc_count::CountingAllocator;

mod cli;
mod no_alloc;
mod robust;
