//! Empty: cargo reads a package's build-dependencies only when it has a
//! build script, and hakari unifies those too.
fn main() {}
