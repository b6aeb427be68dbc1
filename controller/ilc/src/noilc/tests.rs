use super::*;

/// A reproducible generator of numbers in [-1, 1).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
    fn matrix(&mut self, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| scale * self.next())
    }
}

/// A random time-varying model of `ticks` steps, stable enough over the
/// trial (A near the identity).
fn model(g: &mut Lcg, ticks: usize, n: usize, m: usize, p: usize) -> Vec<ModelStep> {
    (0..ticks)
        .map(|_| ModelStep {
            a: DMatrix::identity(n, n) * 0.9 + g.matrix(n, n, 0.2),
            b: g.matrix(n, m, 1.0),
            c: g.matrix(p, n, 1.0),
        })
        .collect()
}

/// The lifted map from the inputs u(0..T) to the outputs y(1..=T), with
/// x(0) = 0: block (t, s) is C(t) A(t)..A(s+1) B(s) for s ≤ t.
fn lifted(steps: &[ModelStep]) -> DMatrix<f64> {
    let (t_len, n, m, p) = (
        steps.len(),
        steps[0].a.nrows(),
        steps[0].b.ncols(),
        steps[0].c.nrows(),
    );
    let mut g = DMatrix::zeros(p * t_len, m * t_len);
    for s in 0..t_len {
        // The state x(s+1) an input at s leaves, carried forward.
        let mut phi_b = steps[s].b.clone();
        for t in s..t_len {
            if t > s {
                phi_b = &steps[t].a * &phi_b;
            }
            let block = &steps[t].c * &phi_b;
            g.view_mut((p * t, m * s), (p, m)).copy_from(&block);
        }
        let _ = n;
    }
    g
}

/// δu(t) = −K(t) δx(t) + k(t) run along the model from δx(0) = 0.
fn causal(gains: &NoilcGains, steps: &[ModelStep], k: &[DVector<f64>]) -> Vec<DVector<f64>> {
    let n = steps[0].a.nrows();
    let mut dx = DVector::zeros(n);
    let mut du = Vec::new();
    for (t, s) in steps.iter().enumerate() {
        let u = -gains.feedback(t) * &dx + &k[t];
        dx = &s.a * &dx + &s.b * &u;
        du.push(u);
    }
    du
}

fn block_diag(w: &DMatrix<f64>, times: usize) -> DMatrix<f64> {
    let b = w.nrows();
    let mut out = DMatrix::zeros(b * times, b * times);
    for i in 0..times {
        out.view_mut((b * i, b * i), (b, b)).copy_from(w);
    }
    out
}

#[test]
fn the_causal_update_equals_the_lifted_optimum() {
    let mut g = Lcg(7);
    for (ticks, n, m, p) in [(6, 3, 2, 2), (9, 4, 2, 3), (5, 2, 1, 1)] {
        let steps = model(&mut g, ticks, n, m, p);
        let q = DMatrix::identity(p, p) * 3.0;
        let r = DMatrix::identity(m, m) * 0.1;
        let mut gains = NoilcGains::new(steps.clone(), q.clone(), r.clone()).unwrap();
        let e: Vec<DVector<f64>> = (0..ticks)
            .map(|_| DVector::from_fn(p, |_, _| g.next()))
            .collect();
        let mut k = vec![DVector::zeros(m); ticks];
        gains.feedforward(&e, &mut k);
        let du = causal(&gains, &steps, &k);
        // The lifted optimum: (GᵀQG + R) δu = GᵀQ e.
        let big_g = lifted(&steps);
        let (qq, rr) = (block_diag(&q, ticks), block_diag(&r, ticks));
        let e_all = DVector::from_iterator(p * ticks, e.iter().flat_map(|v| v.iter().copied()));
        let lhs = big_g.transpose() * &qq * &big_g + rr;
        let want = lhs
            .cholesky()
            .unwrap()
            .solve(&(big_g.transpose() * &qq * e_all));
        for t in 0..ticks {
            for j in 0..m {
                let (a, b) = (du[t][j], want[m * t + j]);
                assert!(
                    (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                    "T {ticks}, n {n}: du({t})[{j}] = {a}, lifted {b}"
                );
            }
        }
    }
}

#[test]
fn on_the_model_no_trial_raises_the_error_and_it_falls_by_orders() {
    let mut g = Lcg(11);
    let (ticks, n, m, p) = (40, 4, 2, 2);
    // An arm-like model: each input drives its own output at once (C B
    // near the identity), with a random coupling around it.
    let mut steps = model(&mut g, ticks, n, m, p);
    for s in &mut steps {
        s.b = DMatrix::identity(n, m) + g.matrix(n, m, 0.3);
        s.c = DMatrix::identity(p, n) + g.matrix(p, n, 0.3);
    }
    let q = DMatrix::identity(p, p);
    let r = DMatrix::identity(m, m) * 1e-3;
    let mut gains = NoilcGains::new(steps.clone(), q, r).unwrap();
    let reference: Vec<DVector<f64>> = (0..ticks)
        .map(|t| DVector::from_fn(p, |i, _| ((t + 1) as f64 * 0.2 + i as f64).sin()))
        .collect();
    // Trial 1 with u = 0; each trial then applies u + δu along the model.
    let mut u = vec![DVector::zeros(m); ticks];
    let mut k = vec![DVector::zeros(m); ticks];
    let run = |u: &[DVector<f64>]| -> (Vec<DVector<f64>>, Vec<DVector<f64>>) {
        let (mut x, mut xs, mut e) = (DVector::zeros(n), Vec::new(), Vec::new());
        for (t, s) in steps.iter().enumerate() {
            xs.push(x.clone());
            x = &s.a * &x + &s.b * &u[t];
            e.push(&reference[t] - &s.c * &x);
        }
        (xs, e)
    };
    let norm = |e: &[DVector<f64>]| e.iter().map(|v| v.norm_squared()).sum::<f64>().sqrt();
    let (mut xs, mut e) = run(&u);
    let first = norm(&e);
    let mut last = first;
    for trial in 2..=12 {
        gains.feedforward(&e, &mut k);
        // The causal law, as the real-time half would apply it.
        let mut x = DVector::zeros(n);
        let mut next_u = Vec::with_capacity(ticks);
        for (t, s) in steps.iter().enumerate() {
            let un = &u[t] - gains.feedback(t) * (&x - &xs[t]) + &k[t];
            x = &s.a * &x + &s.b * &un;
            next_u.push(un);
        }
        u = next_u;
        (xs, e) = run(&u);
        let now = norm(&e);
        // Never up, but for rounding once the error is at machine precision.
        assert!(
            now <= last * (1.0 + 1e-9) + 1e-12 * first,
            "trial {trial}: {now} after {last}"
        );
        last = now;
    }
    assert!(last < 1e-9 * first, "{first} -> {last}");
}

#[test]
fn a_model_or_weight_of_the_wrong_size_is_refused_naming_it() {
    let mut g = Lcg(3);
    let mut steps = model(&mut g, 4, 3, 2, 2);
    let (q, r) = (DMatrix::identity(2, 2), DMatrix::identity(2, 2));
    let err = NoilcGains::new(steps.clone(), q.clone(), DMatrix::identity(3, 3)).unwrap_err();
    assert!(err.to_string().contains("R (3, 3) must be 2 x 2"), "{err}");
    steps[2].b = g.matrix(3, 1, 1.0);
    let err = NoilcGains::new(steps, q.clone(), r.clone()).unwrap_err();
    assert!(
        err.to_string().contains("step 2: A (3, 3), B (3, 1)"),
        "{err}"
    );
    let err = NoilcGains::new(Vec::new(), q, r.clone()).unwrap_err();
    assert!(err.to_string().contains("0 ticks"), "{err}");
    let steps = model(&mut g, 3, 2, 1, 1);
    let err =
        NoilcGains::new(steps, DMatrix::identity(1, 1), -DMatrix::identity(1, 1)).unwrap_err();
    assert_eq!(err, NoilcError::NotPositiveDefinite(2));
}

#[test]
fn recomputing_after_the_model_changed_equals_gains_made_on_the_new_model() {
    let mut g = Lcg(5);
    let (ticks, n, m, p) = (7, 4, 2, 4);
    let steps = model(&mut g, ticks, n, m, p);
    let (q, r) = (DMatrix::identity(p, p), DMatrix::identity(m, m) * 0.01);
    let mut gains = NoilcGains::new(steps, q.clone(), r.clone()).unwrap();
    let changed = model(&mut g, ticks, n, m, p);
    for (t, s) in changed.iter().enumerate() {
        *gains.step_mut(t) = s.clone();
    }
    gains.recompute().unwrap();
    let fresh = NoilcGains::new(changed, q, r).unwrap();
    for t in 0..ticks {
        assert_eq!(gains.feedback(t), fresh.feedback(t), "K({t})");
    }
}
