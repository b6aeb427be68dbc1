//! What a joint count known only at run time would cost the 3-joint loop
//! (docs/design.md, "The joint count: a capacity and a count").
//!
//! A robot read from a URDF has its joint count at run time. Two ways to
//! carry it through fixed-size, heap-free samples and a heap-free law:
//!
//! - **a const generic**: every type takes `N`, and the binary holds one
//!   copy of the loop per joint count it supports, picked at start-up;
//! - **a capacity and a count**: arrays of `MAX_JOINTS` and a count `n`,
//!   every loop bounded by `n`, one copy of the code.
//!
//! This example runs the paper's law along the paper's trajectory, one
//! trial's memory learned, in three forms with the same arithmetic:
//! `doilc` (`ilc::DoIlc` with the closed-form model, as the loop runs it),
//! `generic` (the same arithmetic written out over `SVector<f64, N>` at
//! `N = 3`), and `capacity` (arrays of 7 and a count of 3). It also times the plant's solve M q̈ = b (the
//! closed-form 3×3 solve, and a Cholesky solve over a capacity of 7). It
//! checks that every form gives the same numbers, then prints ns per call.
//!
//!     cargo run --release -p ilc --example joint_count_cost
//!     cargo run --release -p ilc --example joint_count_cost -- --icount
//!
//! With `--icount` it runs itself under valgrind's callgrind once per form
//! and prints instructions per call, which, unlike time, are the same in
//! every run on a machine.
#![forbid(unsafe_code)]

use arm::model::{coriolis, mass_matrix, solve_spd3, Trig};
use ilc::DoIlc;
use loop_core::{Config, Trajectory};
use nalgebra::{SMatrix, SVector, Vector3};
use std::hint::black_box;
use std::process::Command;
use std::time::Instant;

/// The capacity of the capacity-and-count form: 7 joints, the most a
/// serial arm of this class has (the Panda).
const MAX_JOINTS: usize = 7;

/// Ticks timed or counted per form (after one trial that fills the memory).
const CALLS: usize = 20_000;

/// The law's inputs at one tick, in every form's own layout.
struct Tick {
    q: [f64; 3],
    qd: [f64; 3],
}

/// What each form returns: τ and z.
type Out = ([f64; 3], [f64; 3]);

/// The loop's law (`DoIlc::compute`, then `learn`).
#[inline(never)]
fn jc_doilc(law: &mut DoIlc, n: usize, t: &Tick) -> Out {
    let o = law.compute(n, &t.q, &t.qd);
    law.learn(n, &o.z);
    (o.tau.into(), o.z.into())
}

/// The law's parameters and memory for a form over `N` joints.
struct GenericLaw<const N: usize> {
    eta: SVector<f64, N>,
    kv: SVector<f64, N>,
    kp: SVector<f64, N>,
    alpha: f64,
    limit: SVector<f64, N>,
    memory: Vec<SVector<f64, N>>,
}

/// The same arithmetic over `SVector<f64, N>`; the model is the closed
/// form, so `N` is 3 here.
#[inline(never)]
fn jc_generic(law: &mut GenericLaw<3>, traj: &Trajectory, period: f64, n: usize, t: &Tick) -> Out {
    let q = SVector::<f64, 3>::from(t.q);
    let qd = SVector::<f64, 3>::from(t.qd);
    let d = traj.at_tick(n, period);
    let e = SVector::<f64, 3>::from(d.q) - q;
    let ed = SVector::<f64, 3>::from(d.qd) - qd;
    let trig = Trig::new(&q);
    let m: SMatrix<f64, 3, 3> = mass_matrix(&trig);
    let feedback =
        SVector::<f64, 3>::from(d.qdd) + law.kv.component_mul(&ed) + law.kp.component_mul(&e);
    let dhat = m * law.eta.component_mul(&law.memory[n]);
    let demand = m * feedback + coriolis(&trig, &qd) * qd + dhat;
    let tau = demand.zip_map(&law.limit, |t, l| t.clamp(-l, l));
    let z = ed + e * law.alpha;
    law.memory[n] += z;
    (tau.into(), z.into())
}

/// A joint vector of the capacity-and-count form.
type Cap = [f64; MAX_JOINTS];
/// A joint matrix of the capacity-and-count form (row major).
type CapMatrix = [[f64; MAX_JOINTS]; MAX_JOINTS];

/// The law's parameters and memory in the capacity-and-count form.
struct CapacityLaw {
    n: usize,
    eta: Cap,
    kv: Cap,
    kp: Cap,
    alpha: f64,
    limit: Cap,
    memory: Vec<Cap>,
    /// M(q) and C(q, q̇), written in place by the model each tick.
    m: CapMatrix,
    c: CapMatrix,
}

/// y = M v over the first `n` rows and columns.
#[inline]
fn mul(m: &CapMatrix, v: &Cap, n: usize) -> Cap {
    let mut y = [0.0; MAX_JOINTS];
    for (yi, row) in y.iter_mut().zip(m).take(n) {
        let mut acc = row[0] * v[0];
        for j in 1..n {
            acc += row[j] * v[j];
        }
        *yi = acc;
    }
    y
}

/// Writes the closed form's 3×3 matrix into the top left of `w`.
#[inline]
fn write_into(w: &mut CapMatrix, m: &SMatrix<f64, 3, 3>) {
    for (i, row) in w.iter_mut().enumerate().take(3) {
        for (j, x) in row.iter_mut().enumerate().take(3) {
            *x = m[(i, j)];
        }
    }
}

/// The closed form's 3×3 matrix in a capacity-sized one.
fn widen(m: &SMatrix<f64, 3, 3>) -> CapMatrix {
    let mut w = [[0.0; MAX_JOINTS]; MAX_JOINTS];
    write_into(&mut w, m);
    w
}

/// The same arithmetic over arrays of 7 and a count; the model is the
/// closed form, written into the law's preallocated matrices (as a model of
/// any robot would write its n × n entries).
#[inline(never)]
fn jc_capacity(law: &mut CapacityLaw, traj: &Trajectory, period: f64, k: usize, t: &Tick) -> Out {
    let n = law.n;
    let (mut q, mut qd) = ([0.0; MAX_JOINTS], [0.0; MAX_JOINTS]);
    q[..3].copy_from_slice(&t.q);
    qd[..3].copy_from_slice(&t.qd);
    let d = traj.at_tick(k, period);
    let (mut e, mut ed, mut feedback, mut eta_s) = (
        [0.0; MAX_JOINTS],
        [0.0; MAX_JOINTS],
        [0.0; MAX_JOINTS],
        [0.0; MAX_JOINTS],
    );
    for i in 0..n {
        e[i] = d.q[i] - q[i];
        ed[i] = d.qd[i] - qd[i];
        feedback[i] = d.qdd[i] + law.kv[i] * ed[i] + law.kp[i] * e[i];
        eta_s[i] = law.eta[i] * law.memory[k][i];
    }
    let trig = Trig::new(&Vector3::new(q[0], q[1], q[2]));
    write_into(&mut law.m, &mass_matrix(&trig));
    write_into(
        &mut law.c,
        &coriolis(&trig, &Vector3::new(qd[0], qd[1], qd[2])),
    );
    let (m, c) = (&law.m, &law.c);
    let (mf, cq, dhat) = (mul(m, &feedback, n), mul(c, &qd, n), mul(m, &eta_s, n));
    let (mut tau, mut z) = ([0.0; 3], [0.0; 3]);
    for i in 0..n {
        let demand = mf[i] + cq[i] + dhat[i];
        tau[i] = demand.clamp(-law.limit[i], law.limit[i]);
        z[i] = ed[i] + e[i] * law.alpha;
        law.memory[k][i] += z[i];
    }
    (tau, z)
}

/// The plant's solve as it is: the closed form's 3×3 inverse.
#[inline(never)]
fn jc_solve_fixed3(m: &SMatrix<f64, 3, 3>, b: &Vector3<f64>) -> Vector3<f64> {
    solve_spd3(m, b).expect("M is positive definite")
}

/// The solve over a capacity of 7 and a count: Cholesky in place.
#[inline(never)]
fn jc_solve_capacity(m: &CapMatrix, b: &Cap, n: usize) -> Cap {
    let mut l = *m;
    for j in 0..n {
        let mut d = l[j][j];
        for k in 0..j {
            d -= l[j][k] * l[j][k];
        }
        let d = d.sqrt();
        l[j][j] = d;
        for i in j + 1..n {
            let mut s = l[i][j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            l[i][j] = s / d;
        }
    }
    let mut y = *b;
    for i in 0..n {
        for k in 0..i {
            y[i] -= l[i][k] * y[k];
        }
        y[i] /= l[i][i];
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            y[i] -= l[k][i] * y[k];
        }
        y[i] /= l[i][i];
    }
    y
}

/// The states the law sees: the desired trajectory, a little off it.
fn ticks(traj: &Trajectory, period: f64, count: usize) -> Vec<Tick> {
    (0..count)
        .map(|n| {
            let d = traj.at_tick(n, period);
            let wobble = (n as f64 * 0.01).sin() * 0.01;
            Tick {
                q: [d.q[0] + wobble, d.q[1] - wobble, d.q[2] + 0.5 * wobble],
                qd: [d.qd[0] - wobble, d.qd[1] + wobble, d.qd[2]],
            }
        })
        .collect()
}

/// Every form, set up from the default configuration.
struct Forms {
    doilc: DoIlc,
    generic: GenericLaw<3>,
    capacity: CapacityLaw,
    traj: Trajectory,
    period: f64,
    ticks_per_trial: usize,
}

impl Forms {
    fn new() -> Forms {
        let cfg = Config::default();
        let c = &cfg.controller;
        let wide = |v: [f64; 3]| {
            let mut w = [0.0; MAX_JOINTS];
            w[..3].copy_from_slice(&v);
            w
        };
        let ticks = cfg.ticks_per_trial();
        Forms {
            doilc: DoIlc::new(&cfg),
            generic: GenericLaw {
                eta: c.eta.array().into(),
                kv: c.kv.array().into(),
                kp: c.kp.array().into(),
                alpha: c.alpha,
                limit: cfg.plant.torque_limit.array().into(),
                memory: vec![SVector::zeros(); ticks],
            },
            capacity: CapacityLaw {
                n: 3,
                eta: wide(c.eta.array()),
                kv: wide(c.kv.array()),
                kp: wide(c.kp.array()),
                alpha: c.alpha,
                limit: wide(cfg.plant.torque_limit.array()),
                memory: vec![[0.0; MAX_JOINTS]; ticks],
                m: [[0.0; MAX_JOINTS]; MAX_JOINTS],
                c: [[0.0; MAX_JOINTS]; MAX_JOINTS],
            },
            traj: Trajectory::new(&cfg.trajectory),
            period: cfg.period_s(),
            ticks_per_trial: ticks,
        }
    }

    /// One tick of the form named `form`.
    fn run(&mut self, form: &str, k: usize, t: &Tick) -> Out {
        let n = k % self.ticks_per_trial;
        match form {
            "doilc" => jc_doilc(&mut self.doilc, n, t),
            "generic" => jc_generic(&mut self.generic, &self.traj, self.period, n, t),
            "capacity" => jc_capacity(&mut self.capacity, &self.traj, self.period, n, t),
            other => panic!("unknown form {other}"),
        }
    }
}

/// The laws' forms and the solves' forms, with their symbols for callgrind.
const LAWS: [&str; 3] = ["doilc", "generic", "capacity"];
const SOLVES: [&str; 2] = ["solve_fixed3", "solve_capacity"];

/// The plant's M and right-hand side at each tick (the closed form).
fn systems(ts: &[Tick]) -> Vec<(SMatrix<f64, 3, 3>, Vector3<f64>)> {
    ts.iter()
        .map(|t| {
            let m = mass_matrix(&Trig::new(&Vector3::from(t.q)));
            (m, Vector3::from(t.qd) * 10.0)
        })
        .collect()
}

/// Runs `form` over `ts` (after one warm-up trial for the laws), returns
/// ns per call.
fn drive(form: &str, ts: &[Tick]) -> f64 {
    if let Some(solve) = form.strip_prefix("solve_") {
        let sys = systems(ts);
        let wide: Vec<(CapMatrix, Cap)> = sys
            .iter()
            .map(|(m, b)| {
                let mut w = [0.0; MAX_JOINTS];
                w[..3].copy_from_slice(b.as_slice());
                (widen(m), w)
            })
            .collect();
        let start = Instant::now();
        for i in 0..CALLS {
            let k = i % ts.len();
            match solve {
                "fixed3" => {
                    black_box(jc_solve_fixed3(black_box(&sys[k].0), black_box(&sys[k].1)));
                }
                _ => {
                    black_box(jc_solve_capacity(
                        black_box(&wide[k].0),
                        black_box(&wide[k].1),
                        3,
                    ));
                }
            }
        }
        return start.elapsed().as_nanos() as f64 / CALLS as f64;
    }
    let mut f = Forms::new();
    for (k, t) in ts.iter().enumerate().take(f.ticks_per_trial) {
        f.run(form, k, t);
    }
    let start = Instant::now();
    for i in 0..CALLS {
        let k = i % ts.len();
        black_box(f.run(form, k, black_box(&ts[k])));
    }
    start.elapsed().as_nanos() as f64 / CALLS as f64
}

/// Every form gives the same numbers at every tick of two trials.
fn check_same(ts: &[Tick]) {
    let mut f = Forms::new();
    for (k, t) in ts.iter().enumerate().take(2 * f.ticks_per_trial) {
        let a = f.run("doilc", k, t);
        for form in ["generic", "capacity"] {
            assert_eq!(
                f.run(form, k, t),
                a,
                "{form} differs from doilc at tick {k}"
            );
        }
    }
    for (k, (m, b)) in systems(ts).iter().enumerate() {
        let x = jc_solve_fixed3(m, b);
        let mut w = [0.0; MAX_JOINTS];
        w[..3].copy_from_slice(b.as_slice());
        let y = jc_solve_capacity(&widen(m), &w, 3);
        for i in 0..3 {
            let rel = (x[i] - y[i]).abs() / x.amax().max(f64::MIN_POSITIVE);
            assert!(rel < 1e-12, "the solves differ at tick {k}: {x:?} vs {y:?}");
        }
    }
}

/// Instructions per call of `form`, counted by callgrind inside its function.
fn icount(form: &str) -> Result<f64, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let out_file = std::env::temp_dir().join(format!("jc-{}-{form}.callgrind", std::process::id()));
    let out = Command::new("valgrind")
        .arg("--tool=callgrind")
        .arg(format!("--callgrind-out-file={}", out_file.display()))
        .arg("--collect-atstart=no")
        .arg(format!("--toggle-collect=*jc_{form}*"))
        .arg(&exe)
        .args(["--probe", form])
        .output()
        .map_err(|e| format!("valgrind: {e} (apt-get install valgrind)"))?;
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    let text = std::fs::read_to_string(&out_file).map_err(|e| e.to_string())?;
    let _ = std::fs::remove_file(&out_file);
    let total: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("totals:"))
        .and_then(|t| t.split_whitespace().next())
        .and_then(|t| t.parse().ok())
        .ok_or("no totals: line in callgrind's output")?;
    Ok(total / CALLS as f64)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let cfg = Config::default();
    let ts = ticks(
        &Trajectory::new(&cfg.trajectory),
        cfg.period_s(),
        cfg.ticks_per_trial(),
    );
    if let [probe, form] = args.as_slice() {
        if probe == "--probe" {
            drive(form, &ts);
            return;
        }
    }
    let counting = args.iter().any(|a| a == "--icount");
    check_same(&ts);
    println!("every form gives the law's numbers at every tick of two trials, and the solves agree to 1e-12");
    let unit = if counting { "instructions" } else { "ns" };
    let figure = |form: &str| -> f64 {
        if counting {
            icount(form).unwrap_or_else(|e| panic!("counting {form}: {e}"))
        } else {
            drive(form, &ts)
        }
    };
    for (group, forms) in [
        ("law (compute + learn)", &LAWS[..]),
        ("plant solve M qdd = b", &SOLVES[..]),
    ] {
        let base = figure(forms[0]);
        println!("{group}, {unit} per call:");
        println!("  {:<15} {base:>9.1}", forms[0]);
        for form in &forms[1..] {
            let x = figure(form);
            println!(
                "  {form:<15} {x:>9.1}  ({:+.1} %)",
                (x / base - 1.0) * 100.0
            );
        }
    }
}
