//! Time per call of the generic dynamics on one URDF's chain: forward
//! dynamics, the mass matrix (CRBA) and the bias (RNEA), at 1000 random
//! states within the joint limits; the median of 21 batches. Prints one
//! JSON object. `arm/examples/dynamics_speed.py` runs it beside
//! Pinocchio's `aba`, `crba` and `rnea` on the same URDF.
//!
//!   cargo run --release -p arm --example dynamics_speed -- URDF [TIP]

#![forbid(unsafe_code)]

use arm::chain::Chain;
use arm::dynamics::Dynamics;
use std::hint::black_box;
use std::time::Instant;

const STATES: usize = 1000;
const BATCHES: usize = 21;

/// A uniform number in [0, 1) from a xorshift generator.
fn uniform(s: &mut u64) -> f64 {
    *s ^= *s << 13;
    *s ^= *s >> 7;
    *s ^= *s << 17;
    (*s >> 11) as f64 / (1u64 << 53) as f64
}

/// The median over batches of the time per call (ns) of `f` on every state.
fn per_call(states: &[[Vec<f64>; 3]], mut f: impl FnMut(&[Vec<f64>; 3])) -> f64 {
    let mut batches: Vec<f64> = (0..BATCHES)
        .map(|_| {
            let t = Instant::now();
            for s in states {
                f(black_box(s));
            }
            t.elapsed().as_nanos() as f64 / states.len() as f64
        })
        .collect();
    batches.sort_by(f64::total_cmp);
    batches[BATCHES / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(urdf) = args.first() else {
        return Err("usage: dynamics_speed URDF [TIP]".into());
    };
    let chain = Chain::from_urdf(
        &std::fs::read_to_string(urdf)?,
        None,
        args.get(1).map(|s| s.as_str()),
    )?;
    let n = chain.len();
    let mut seed = 0x2545_f491_4f6c_dd1d_u64;
    let states: Vec<[Vec<f64>; 3]> = (0..STATES)
        .map(|_| {
            let q = chain
                .joints
                .iter()
                .map(|j| {
                    let (lo, hi) = (j.lower.max(-3.0), j.upper.min(3.0));
                    lo + (hi - lo) * uniform(&mut seed)
                })
                .collect();
            let mut v = || {
                (0..n)
                    .map(|_| 2.0 * uniform(&mut seed) - 1.0)
                    .collect::<Vec<f64>>()
            };
            [q, v(), v()]
        })
        .collect();
    let mut d = Dynamics::new(chain, &vec![0.0; n]);
    let mut out = vec![0.0; n];
    let forward = per_call(&states, |[q, qd, tau]| {
        d.forward(q, qd, tau, &mut out);
        black_box(&out);
    });
    let mass = per_call(&states, |[q, _, _]| {
        black_box(d.mass_matrix(q));
    });
    let bias = per_call(&states, |[q, qd, _]| {
        d.bias(q, qd, &mut out);
        black_box(&out);
    });
    println!(
        "{{\"joints\": {n}, \"forward_ns\": {forward:.1}, \"mass_matrix_ns\": {mass:.1}, \"bias_ns\": {bias:.1}}}"
    );
    Ok(())
}
