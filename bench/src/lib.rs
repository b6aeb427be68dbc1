//! The bench harness: the product's commands (`product`), the latency lab
//! (`lab`), the background loads both run beside the loop (`load`), and the
//! CI gate's measurements (`ci`, with the A/B rounds in `ab`). Reports are `bench_report`'s; the gate's judgement is
//! `bench_gate`'s.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod ab;
pub mod child;
pub mod ci;
pub mod cli;
pub mod fuzz_peer;
pub mod lab;
pub mod load;
pub mod product;
