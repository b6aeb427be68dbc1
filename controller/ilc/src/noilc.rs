//! Norm-optimal ILC in its causal form (Amann, Owens and Rogers 1996), for
//! a linear time-varying model along the trial. Step t maps the state and
//! input of tick t to the next state, and that state to its output:
//!
//! ```text
//! x(t+1) = A(t) x(t) + B(t) u(t),   y(t+1) = C(t) x(t+1),   x(0) the same every trial
//! ```
//!
//! Trial k+1 minimises ‖e_{k+1}‖²_Q + ‖u_{k+1} − u_k‖²_R, the error summed
//! over the outputs y(1)..y(T) and the input change over t = 0..T−1. With
//! δx = x_{k+1} − x_k and δu = u_{k+1} − u_k, e_{k+1}(t+1) = e_k(t+1) −
//! C(t) δx(t+1) and δx(t+1) = A δx(t) + B δu(t), δx(0) = 0: an LQ tracking
//! problem, whose answer is causal,
//!
//! ```text
//! δu(t) = −K(t) δx(t) + k(t)
//! ```
//!
//! - the feedback gains K(t) come from a backward Riccati recursion that
//!   depends on the model and the weights alone ([`NoilcGains::new`], and
//!   [`NoilcGains::recompute`] after the model changed, O(T n³) with no
//!   allocation);
//! - the feedforward k(t) comes from a backward recursion over the last
//!   trial's error, once per trial ([`NoilcGains::feedforward`]), O(T n²)
//!   with no allocation;
//! - on the real-time path the next trial applies
//!   u_{k+1}(t) = u_k(t) − K(t) (x_{k+1}(t) − x_k(t)) + k(t).
//!
//! With the cost-to-go from δx(t+1) written zᵀ P z − 2 pᵀ z + const,
//! P = p = 0 after the last step, and for t = T−1 .. 0:
//!
//! ```text
//! P̃    = CᵀQC + P           p̃ = CᵀQ e_k(t+1) + p
//! S    = R + Bᵀ P̃ B
//! K(t) = S⁻¹ Bᵀ P̃ A         k(t) = S⁻¹ Bᵀ p̃
//! P    = Aᵀ P̃ (A − B K(t))   p    = (A − B K(t))ᵀ p̃
//! ```
//!
//! Each trial lowers the cost: ‖e_{k+1}‖²_Q + ‖δu‖²_R ≤ ‖e_k‖²_Q, since
//! δu = 0 is admissible, so on the model ‖e‖_Q never rises from one trial
//! to the next.

use nalgebra::{DMatrix, DVector};

/// One step of the model along the trial: x(t+1) = A x(t) + B u(t), y = C x.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelStep {
    /// State transition (n × n).
    pub a: DMatrix<f64>,
    /// Input matrix (n × m).
    pub b: DMatrix<f64>,
    /// Output matrix (p × n) of the state x(t).
    pub c: DMatrix<f64>,
}

/// Why the gains cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoilcError {
    /// The model's steps disagree in their sizes, or a weight has the wrong size.
    #[error("the model's matrices or the weights disagree in size: {0}")]
    Shape(String),
    /// R + BᵀPB lost its positive definiteness (R not positive definite, or
    /// a non-finite model).
    #[error(
        "R + B'PB is not positive definite at tick {0}: check controller R weights and the model"
    )]
    NotPositiveDefinite(usize),
}

/// Norm-optimal ILC on one model: the feedback gains K(t), the closed-loop
/// transitions A − B K, and the buffers of both recursions, all allocated
/// once.
#[derive(Debug, Clone)]
pub struct NoilcGains {
    steps: Vec<ModelStep>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
    /// S(t)⁻¹ Bᵀ, per step (m × n).
    s_inv_bt: Vec<DMatrix<f64>>,
    /// K(t), per step (m × n).
    k: Vec<DMatrix<f64>>,
    /// (A − B K(t))ᵀ, per step (n × n).
    closed_t: Vec<DMatrix<f64>>,
    /// Scratch of the per-trial recursion: p, p̃ (n) and Q e (p).
    p_next: DVector<f64>,
    p_now: DVector<f64>,
    qe: DVector<f64>,
    scratch: Scratch,
}

/// The buffers of the Riccati recursion.
#[derive(Debug, Clone)]
struct Scratch {
    big_p: DMatrix<f64>,
    p_tilde: DMatrix<f64>,
    qc: DMatrix<f64>,
    bt_p: DMatrix<f64>,
    s: DMatrix<f64>,
    sbp: DMatrix<f64>,
    closed: DMatrix<f64>,
    at_p: DMatrix<f64>,
    sym: DMatrix<f64>,
}

impl NoilcGains {
    /// The gains for a trial of `steps.len()` input ticks (T), with output
    /// weight `q` (p × p, positive semidefinite) and input-change weight `r`
    /// (m × m, positive definite). It allocates; nothing after it does.
    pub fn new(
        steps: Vec<ModelStep>,
        q: DMatrix<f64>,
        r: DMatrix<f64>,
    ) -> Result<Self, NoilcError> {
        let (n, m, p) = check_shapes(&steps, &q, &r)?;
        let ticks = steps.len();
        let mut gains = NoilcGains {
            steps,
            q,
            r,
            s_inv_bt: vec![DMatrix::zeros(m, n); ticks],
            k: vec![DMatrix::zeros(m, n); ticks],
            closed_t: vec![DMatrix::zeros(n, n); ticks],
            p_next: DVector::zeros(n),
            p_now: DVector::zeros(n),
            qe: DVector::zeros(p),
            scratch: Scratch {
                big_p: DMatrix::zeros(n, n),
                p_tilde: DMatrix::zeros(n, n),
                qc: DMatrix::zeros(p, n),
                bt_p: DMatrix::zeros(m, n),
                s: DMatrix::zeros(m, m),
                sbp: DMatrix::zeros(m, n),
                closed: DMatrix::zeros(n, n),
                at_p: DMatrix::zeros(n, n),
                sym: DMatrix::zeros(n, n),
            },
        };
        gains.recompute()?;
        Ok(gains)
    }

    /// Step t of the model, to change it in place; [`NoilcGains::recompute`]
    /// then brings the gains up to date.
    pub fn step_mut(&mut self, t: usize) -> &mut ModelStep {
        &mut self.steps[t]
    }

    /// Computes the gains K(t) anew from the model's steps, by the backward
    /// Riccati recursion: O(T n³), allocating nothing (the steps must keep
    /// their sizes). An error leaves the gains partly updated.
    pub fn recompute(&mut self) -> Result<(), NoilcError> {
        let w = &mut self.scratch;
        w.big_p.fill(0.0);
        for t in (0..self.steps.len()).rev() {
            let ModelStep { a, b, c } = &self.steps[t];
            // P̃ = CᵀQC + P.
            gemm_loops(&mut w.qc, 1.0, &self.q, false, c, 0.0);
            w.p_tilde.copy_from(&w.big_p);
            gemm_loops(&mut w.p_tilde, 1.0, c, true, &w.qc, 1.0);
            // S = R + Bᵀ P̃ B, factored in place; S⁻¹ Bᵀ.
            gemm_loops(&mut w.bt_p, 1.0, b, true, &w.p_tilde, 0.0);
            w.s.copy_from(&self.r);
            gemm_loops(&mut w.s, 1.0, &w.bt_p, false, b, 1.0);
            let s = std::mem::replace(&mut w.s, DMatrix::zeros(0, 0));
            let chol = s.cholesky().ok_or(NoilcError::NotPositiveDefinite(t))?;
            self.s_inv_bt[t].tr_copy_from(b);
            chol.solve_mut(&mut self.s_inv_bt[t]);
            w.s = chol.unpack();
            // K = S⁻¹ Bᵀ P̃ A; A − B K; P = Aᵀ P̃ (A − B K), kept symmetric.
            gemm_loops(&mut w.sbp, 1.0, &self.s_inv_bt[t], false, &w.p_tilde, 0.0);
            gemm_loops(&mut self.k[t], 1.0, &w.sbp, false, a, 0.0);
            w.closed.copy_from(a);
            gemm_loops(&mut w.closed, -1.0, b, false, &self.k[t], 1.0);
            gemm_loops(&mut w.at_p, 1.0, a, true, &w.p_tilde, 0.0);
            gemm_loops(&mut w.big_p, 1.0, &w.at_p, false, &w.closed, 0.0);
            w.sym.tr_copy_from(&w.big_p);
            w.big_p += &w.sym;
            w.big_p *= 0.5;
            self.closed_t[t].tr_copy_from(&w.closed);
        }
        Ok(())
    }

    /// Input ticks per trial (T).
    pub fn ticks(&self) -> usize {
        self.steps.len()
    }

    /// Step t of the model.
    pub fn step(&self, t: usize) -> &ModelStep {
        &self.steps[t]
    }

    /// The feedback gain K(t) (m × n).
    pub fn feedback(&self, t: usize) -> &DMatrix<f64> {
        &self.k[t]
    }

    /// The next trial's feedforward k(t), t = 0..T−1, from the last
    /// trial's error at the outputs: `e[t]` is e_k(t+1), the error step t
    /// leads to. Writes into `out` (T vectors of m); allocates nothing.
    pub fn feedforward(&mut self, e: &[DVector<f64>], out: &mut [DVector<f64>]) {
        let ticks = self.ticks();
        assert_eq!(e.len(), ticks, "one error per output y(1)..y(T)");
        assert_eq!(out.len(), ticks, "one feedforward per input u(0)..u(T-1)");
        self.p_next.fill(0.0);
        for t in (0..ticks).rev() {
            // p̃ = CᵀQ e(t+1) + p, into p_now.
            self.qe.gemv(1.0, &self.q, &e[t], 0.0);
            self.p_now.copy_from(&self.p_next);
            self.p_now.gemv_tr(1.0, &self.steps[t].c, &self.qe, 1.0);
            // k(t) = S⁻¹ Bᵀ p̃; p = (A − BK)ᵀ p̃.
            out[t].gemv(1.0, &self.s_inv_bt[t], &self.p_now, 0.0);
            self.p_next.gemv(1.0, &self.closed_t[t], &self.p_now, 0.0);
        }
    }
}

/// out = α op(a) b + β out, op(a) = aᵀ when `a_transposed`, by plain
/// loops: nalgebra's `gemm` packs large operands into heap buffers, and
/// these matrices (up to 2N = 14 square) are small enough for loops.
pub fn gemm_loops(
    out: &mut DMatrix<f64>,
    alpha: f64,
    a: &DMatrix<f64>,
    a_transposed: bool,
    b: &DMatrix<f64>,
    beta: f64,
) {
    let (rows, inner) = match a_transposed {
        true => (a.ncols(), a.nrows()),
        false => (a.nrows(), a.ncols()),
    };
    assert_eq!(
        (out.nrows(), out.ncols(), b.nrows()),
        (rows, b.ncols(), inner)
    );
    for j in 0..b.ncols() {
        for i in 0..rows {
            let mut sum = 0.0;
            for k in 0..inner {
                let x = match a_transposed {
                    true => a[(k, i)],
                    false => a[(i, k)],
                };
                sum += x * b[(k, j)];
            }
            let o = &mut out[(i, j)];
            *o = alpha * sum + if beta == 0.0 { 0.0 } else { beta * *o };
        }
    }
}

/// The sizes (n, m, p) every step and weight agree on.
fn check_shapes(
    steps: &[ModelStep],
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(usize, usize, usize), NoilcError> {
    let first = steps
        .first()
        .ok_or_else(|| NoilcError::Shape("a trial of 0 ticks".into()))?;
    let (n, m, p) = (first.a.nrows(), first.b.ncols(), first.c.nrows());
    for (t, s) in steps.iter().enumerate() {
        let ok = s.a.shape() == (n, n) && s.b.shape() == (n, m) && s.c.shape() == (p, n);
        if !ok {
            return Err(NoilcError::Shape(format!(
                "step {t}: A {:?}, B {:?}, C {:?} where the first step has n = {n}, m = {m}, p = {p}",
                s.a.shape(),
                s.b.shape(),
                s.c.shape()
            )));
        }
    }
    if q.shape() != (p, p) || r.shape() != (m, m) {
        return Err(NoilcError::Shape(format!(
            "Q {:?} must be {p} x {p} and R {:?} must be {m} x {m}",
            q.shape(),
            r.shape()
        )));
    }
    Ok((n, m, p))
}

#[cfg(test)]
mod tests;
