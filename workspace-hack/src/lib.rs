//! One feature set per dependency for the whole workspace (docs/tests.md,
//! "One build for every command"). The crate holds no code: its
//! `Cargo.toml`, written by `cargo hakari generate`, names each dependency
//! with the union of the features any package set of the workspace asks
//! for, so that every command builds it once.
#![forbid(unsafe_code)]
