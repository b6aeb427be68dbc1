//! The dense linear algebra run on a configuration, with every iterative
//! routine capped: nalgebra's `SVD::new` and `SymmetricEigen::new` iterate
//! until they converge, which a matrix holding a NaN or an infinity never
//! does. Here a non-finite input, or no convergence within the cap, is a
//! [`NumericError`] that names the routine, instead of a hang.

use nalgebra::{Complex, Matrix3, Vector3};

/// Sweeps an iterative routine may take before it gives up. Both converge
/// in a few dozen for the small matrices here when their input is finite.
pub const MAX_ITERATIONS: usize = 1_000;

/// A routine that could not give an answer for this configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NumericError {
    /// What was being computed.
    pub what: &'static str,
    /// Why it stopped.
    pub why: &'static str,
}

impl std::fmt::Display for NumericError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {} (a gain, limit or model parameter outside what this arm can take; docs/configuration.md)",
            self.what, self.why
        )
    }
}

impl std::error::Error for NumericError {}

const NOT_FINITE: &str = "its matrix holds a NaN or an infinity";

/// The largest singular value of `m`, within [`MAX_ITERATIONS`].
pub fn largest_singular_value(
    m: Matrix3<Complex<f64>>,
    what: &'static str,
) -> Result<f64, NumericError> {
    if !m.iter().all(|x| x.re.is_finite() && x.im.is_finite()) {
        return Err(NumericError {
            what,
            why: NOT_FINITE,
        });
    }
    nalgebra::SVD::try_new(m, false, false, f64::EPSILON * 5.0, MAX_ITERATIONS)
        .map(|s| s.singular_values.max())
        .ok_or(NumericError {
            what,
            why: "the singular value decomposition did not converge",
        })
}

/// The eigenvalues of the symmetric `m`, within [`MAX_ITERATIONS`].
pub fn symmetric_eigenvalues(
    m: Matrix3<f64>,
    what: &'static str,
) -> Result<Vector3<f64>, NumericError> {
    if !m.iter().all(|x| x.is_finite()) {
        return Err(NumericError {
            what,
            why: NOT_FINITE,
        });
    }
    nalgebra::SymmetricEigen::try_new(m, f64::EPSILON * 5.0, MAX_ITERATIONS)
        .map(|e| e.eigenvalues)
        .ok_or(NumericError {
            what,
            why: "the symmetric eigendecomposition did not converge",
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_finite_matrix_is_an_error_not_a_hang() {
        let mut m = Matrix3::<Complex<f64>>::identity();
        assert_eq!(largest_singular_value(m, "test").unwrap(), 1.0);
        m[(1, 2)] = Complex::new(f64::NAN, 0.0);
        let e = largest_singular_value(m, "the loop gain").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("the loop gain: its matrix holds a NaN"),
            "{e}"
        );
        let mut s = Matrix3::from_diagonal(&Vector3::new(2.0, 3.0, 4.0));
        let ev = symmetric_eigenvalues(s, "M(q)").unwrap();
        assert_eq!((ev.min(), ev.max()), (2.0, 4.0));
        s[(0, 0)] = f64::INFINITY;
        assert!(symmetric_eigenvalues(s, "M(q)").is_err());
    }
}
