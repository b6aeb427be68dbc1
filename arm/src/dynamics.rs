//! Rigid-body dynamics of any serial [`Chain`]: inverse dynamics by the
//! recursive Newton-Euler algorithm (RNEA), the mass matrix, the bias
//! C(q, q̇)q̇ + G(q), gravity G(q) and forward dynamics (docs/model.md,
//! "Any serial arm").
//!
//! Each body's quantities are kept in its own joint frame, as 3-vectors
//! (Craig's formulation). The mass matrix comes from the composite-rigid-
//! body algorithm (CRBA): each body with everything beyond it as one
//! inertia, tip to base, then for each joint the wrench that a unit
//! acceleration of it needs, carried back to the base (O(n²)); forward
//! dynamics solves M q̈ = τ − bias by a Cholesky factorisation in place.
//! Every buffer is allocated in [`Dynamics::new`]: no call allocates.

use crate::chain::{Body, Chain, ChainJoint, JointKind};
use nalgebra::{DMatrix, Matrix3, Rotation3, Unit, Vector3};

/// Standard gravity (m/s²), along −z of the base frame.
pub const GRAVITY: f64 = 9.81;

/// The buffers of one RNEA pass, one entry per joint.
#[derive(Debug, Clone)]
struct Work {
    /// Joint i's frame orientation in body i−1's frame, at the pose.
    rot: Vec<Matrix3<f64>>,
    /// Joint i's origin in body i−1's frame, at the pose.
    pos: Vec<Vector3<f64>>,
    /// Angular velocity, angular and linear acceleration of each frame.
    w: Vec<Vector3<f64>>,
    wd: Vec<Vector3<f64>>,
    vd: Vec<Vector3<f64>>,
}

/// A body's inertia about its frame's origin, in that frame: mass, first
/// moment (mass times the centre of mass) and rotational inertia. What the
/// CRBA adds up.
#[derive(Debug, Clone, Copy)]
struct AboutOrigin {
    mass: f64,
    moment: Vector3<f64>,
    inertia: Matrix3<f64>,
}

impl AboutOrigin {
    fn of(b: &Body) -> Self {
        let c = b.com;
        AboutOrigin {
            mass: b.mass,
            moment: c * b.mass,
            inertia: b.inertia + (Matrix3::identity() * c.dot(&c) - c * c.transpose()) * b.mass,
        }
    }

    /// Adds `o`, whose frame sits at `pos` turned by `rot` in this one.
    fn add_moved(&mut self, o: &AboutOrigin, rot: &Matrix3<f64>, pos: &Vector3<f64>) {
        let (h, p) = (rot * o.moment, pos);
        // The inertia about this origin of a body whose first moment about
        // p is h (the parallel-axis theorem off the centre of mass).
        let shift = (Matrix3::identity() * p.dot(p) - p * p.transpose()) * o.mass
            + Matrix3::identity() * (2.0 * p.dot(&h))
            - p * h.transpose()
            - h * p.transpose();
        self.mass += o.mass;
        self.moment += h + p * o.mass;
        self.inertia += rot * o.inertia * rot.transpose() + shift;
    }
}

/// The dynamics of a chain, with its buffers.
#[derive(Debug, Clone)]
pub struct Dynamics {
    chain: Chain,
    armature: Vec<f64>,
    work: Work,
    zeros: Vec<f64>,
    /// Each body alone, and with every body beyond it (CRBA).
    own: Vec<AboutOrigin>,
    composite: Vec<AboutOrigin>,
    mass: DMatrix<f64>,
    factor: DMatrix<f64>,
    rhs: Vec<f64>,
}

impl Dynamics {
    /// The dynamics of `chain`, with `armature[i]` (reflected rotor
    /// inertia, kg m²) added to the mass matrix's diagonal.
    ///
    /// # Panics
    /// If `armature` does not have one entry per joint.
    pub fn new(chain: Chain, armature: &[f64]) -> Self {
        let n = chain.len();
        assert_eq!(armature.len(), n, "one armature per joint");
        let v = vec![Vector3::zeros(); n];
        let own: Vec<AboutOrigin> = chain
            .joints
            .iter()
            .map(|j| AboutOrigin::of(&j.body))
            .collect();
        Dynamics {
            armature: armature.to_vec(),
            work: Work {
                rot: vec![Matrix3::identity(); n],
                pos: v.clone(),
                w: v.clone(),
                wd: v.clone(),
                vd: v,
            },
            zeros: vec![0.0; n],
            composite: own.clone(),
            own,
            mass: DMatrix::zeros(n, n),
            factor: DMatrix::zeros(n, n),
            rhs: vec![0.0; n],
            chain,
        }
    }

    /// The chain.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// Degrees of freedom (moving joints).
    pub fn dof(&self) -> usize {
        self.chain.len()
    }

    /// Inverse dynamics: τ = M(q)q̈ + C(q, q̇)q̇ + G(q), into `tau`.
    pub fn inverse(&mut self, q: &[f64], qd: &[f64], qdd: &[f64], tau: &mut [f64]) {
        self.pass_at(q, Some(qd), Some(qdd), tau);
    }

    /// The bias C(q, q̇)q̇ + G(q), into `out`.
    pub fn bias(&mut self, q: &[f64], qd: &[f64], out: &mut [f64]) {
        self.pass_at(q, Some(qd), None, out);
    }

    /// Gravity G(q), into `out`.
    pub fn gravity(&mut self, q: &[f64], out: &mut [f64]) {
        self.pass_at(q, None, None, out);
    }

    /// The velocity product C(q, q̇)q̇ alone (no gravity), into `out`.
    pub fn velocity_product(&mut self, q: &[f64], qd: &[f64], out: &mut [f64]) {
        self.pose(q);
        let z = &self.zeros;
        pass(
            &self.chain,
            &self.armature,
            &mut self.work,
            qd,
            z,
            false,
            out,
        );
    }

    /// One RNEA pass with gravity at pose `q` (None: zero velocity or
    /// acceleration).
    fn pass_at(&mut self, q: &[f64], qd: Option<&[f64]>, qdd: Option<&[f64]>, out: &mut [f64]) {
        self.pose(q);
        let z = &self.zeros;
        let (qd, qdd) = (qd.unwrap_or(z), qdd.unwrap_or(z));
        pass(
            &self.chain,
            &self.armature,
            &mut self.work,
            qd,
            qdd,
            true,
            out,
        );
    }

    /// The mass matrix M(q), armature included; exactly symmetric.
    pub fn mass_matrix(&mut self, q: &[f64]) -> &DMatrix<f64> {
        self.pose(q);
        self.fill_mass();
        &self.mass
    }

    /// Forward dynamics: q̈ = M(q)⁻¹ (τ − C(q, q̇)q̇ − G(q)), into `qdd`.
    pub fn forward(&mut self, q: &[f64], qd: &[f64], tau: &[f64], qdd: &mut [f64]) {
        // The buffer is lent out and put back: no allocation.
        let mut rhs = std::mem::take(&mut self.rhs);
        self.bias(q, qd, &mut rhs);
        for (r, t) in rhs.iter_mut().zip(tau) {
            *r = t - *r;
        }
        self.fill_mass();
        self.factor.copy_from(&self.mass);
        cholesky_in_place(&mut self.factor);
        solve_in_place(&self.factor, &mut rhs);
        qdd.copy_from_slice(&rhs);
        self.rhs = rhs;
    }

    /// Each joint's transform at `q`.
    fn pose(&mut self, q: &[f64]) {
        assert_eq!(q.len(), self.dof(), "one position per joint");
        for (i, j) in self.chain.joints.iter().enumerate() {
            let axis = Unit::new_unchecked(j.axis);
            (self.work.rot[i], self.work.pos[i]) = match j.kind {
                JointKind::Revolute => (
                    j.rot * Rotation3::from_axis_angle(&axis, q[i]).into_inner(),
                    j.pos,
                ),
                JointKind::Prismatic => (j.rot, j.pos + j.rot * j.axis * q[i]),
            };
        }
    }

    /// M at the current pose by the CRBA; exactly symmetric (one triangle
    /// computed, mirrored).
    fn fill_mass(&mut self) {
        let n = self.dof();
        let (rot, pos) = (&self.work.rot, &self.work.pos);
        for i in (0..n).rev() {
            self.composite[i] = self.own[i];
            if i + 1 < n {
                let beyond = self.composite[i + 1];
                self.composite[i].add_moved(&beyond, &rot[i + 1], &pos[i + 1]);
            }
        }
        for j in 0..n {
            let joint = &self.chain.joints[j];
            let (c, a) = (&self.composite[j], joint.axis);
            // The force and the moment about frame j's origin that a unit
            // acceleration of joint j needs, at rest, without gravity.
            let (mut f, mut m) = match joint.kind {
                JointKind::Revolute => (a.cross(&c.moment), c.inertia * a),
                JointKind::Prismatic => (a * c.mass, c.moment.cross(&a)),
            };
            self.mass[(j, j)] = along(joint, &f, &m) + self.armature[j];
            for i in (0..j).rev() {
                f = rot[i + 1] * f;
                m = rot[i + 1] * m + pos[i + 1].cross(&f);
                let v = along(&self.chain.joints[i], &f, &m);
                (self.mass[(i, j)], self.mass[(j, i)]) = (v, v);
            }
        }
    }
}

/// The part of a wrench that a joint takes: the moment about its axis, or
/// the force along it.
fn along(joint: &ChainJoint, f: &Vector3<f64>, m: &Vector3<f64>) -> f64 {
    match joint.kind {
        JointKind::Revolute => m.dot(&joint.axis),
        JointKind::Prismatic => f.dot(&joint.axis),
    }
}

/// One RNEA pass at the pose in `w`: outward the frames' motion, inward the
/// forces; the joint torques (armature included) into `tau`.
fn pass(
    chain: &Chain,
    armature: &[f64],
    w: &mut Work,
    qd: &[f64],
    qdd: &[f64],
    gravity: bool,
    tau: &mut [f64],
) {
    let g = if gravity { GRAVITY } else { 0.0 };
    let (mut w0, mut wd0, mut vd0) = (
        Vector3::zeros(),
        Vector3::zeros(),
        Vector3::new(0.0, 0.0, g),
    );
    for (i, j) in chain.joints.iter().enumerate() {
        let rt = w.rot[i].transpose();
        let p = w.pos[i];
        let lin = vd0 + wd0.cross(&p) + w0.cross(&w0.cross(&p));
        let (wi, wdi, mut vdi) = (rt * w0, rt * wd0, rt * lin);
        let (wi, wdi) = match j.kind {
            JointKind::Revolute => (
                wi + j.axis * qd[i],
                wdi + j.axis * qdd[i] + wi.cross(&(j.axis * qd[i])),
            ),
            JointKind::Prismatic => {
                vdi += (wi * 2.0).cross(&(j.axis * qd[i])) + j.axis * qdd[i];
                (wi, wdi)
            }
        };
        (w.w[i], w.wd[i], w.vd[i]) = (wi, wdi, vdi);
        (w0, wd0, vd0) = (wi, wdi, vdi);
    }
    let (mut f1, mut n1) = (Vector3::zeros(), Vector3::zeros());
    for i in (0..chain.len()).rev() {
        let j = &chain.joints[i];
        let b = &j.body;
        let (wi, wdi) = (w.w[i], w.wd[i]);
        let ac = w.vd[i] + wdi.cross(&b.com) + wi.cross(&wi.cross(&b.com));
        let force = ac * b.mass;
        let moment = b.inertia * wdi + wi.cross(&(b.inertia * wi));
        // What the next body pushes back with, in this body's frame.
        let (fc, nc) = match i + 1 < chain.len() {
            true => (
                w.rot[i + 1] * f1,
                w.rot[i + 1] * n1 + w.pos[i + 1].cross(&(w.rot[i + 1] * f1)),
            ),
            false => (Vector3::zeros(), Vector3::zeros()),
        };
        let fi = force + fc;
        let ni = moment + nc + b.com.cross(&force);
        tau[i] = match j.kind {
            JointKind::Revolute => ni.dot(&j.axis),
            JointKind::Prismatic => fi.dot(&j.axis),
        } + armature[i] * qdd[i];
        (f1, n1) = (fi, ni);
    }
}

/// The lower Cholesky factor L of the symmetric positive definite `a`
/// (A = L Lᵀ), written over `a`'s lower triangle.
fn cholesky_in_place(a: &mut DMatrix<f64>) {
    let n = a.nrows();
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        let d = d.sqrt();
        a[(j, j)] = d;
        for i in j + 1..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = s / d;
        }
    }
}

/// Solves L Lᵀ x = b in place, L the lower triangle of `l`.
fn solve_in_place(l: &DMatrix<f64>, b: &mut [f64]) {
    let n = b.len();
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[(i, k)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[(k, i)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
}
