//! One frame of the muscle redundancy problem (science.md §1, eq. 4.2):
//! find activations `x ∈ R^m` with `A x = b` and `lo ≤ x ≤ hi`.
//!
//! `A = B·diag(Fmax)` is stored row-major (`n_rows × n_cols`). Bounds must be
//! finite: the feasible set is then a bounded polytope of dimension
//! `m − rank(A)`. [`FrameProblem::validate`] rejects malformed input; whether
//! the frame is feasible is decided later ([`crate::Basis`], [`crate::chebyshev_centre`]).

use thiserror::Error;

/// Linear equality + box constraints of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameProblem {
    /// `n`, number of equality rows (coordinates).
    pub n_rows: usize,
    /// `m`, number of actuators (muscles).
    pub n_cols: usize,
    /// `A`, row-major `n × m`.
    pub a: Vec<f64>,
    /// `b`, length `n`.
    pub b: Vec<f64>,
    /// Lower bounds, length `m`, finite.
    pub lo: Vec<f64>,
    /// Upper bounds, length `m`, finite.
    pub hi: Vec<f64>,
}

/// Why a [`FrameProblem`] is malformed.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum ProblemError {
    /// A vector has the wrong length.
    #[error("dimension mismatch: `{field}` has length {got}, expected {expected}")]
    Dimension {
        /// Field name (`a`, `b`, `lo`, `hi`).
        field: &'static str,
        /// Actual length.
        got: usize,
        /// Expected length.
        expected: usize,
    },
    /// The problem has no columns.
    #[error("problem has no actuators (n_cols = 0)")]
    Empty,
    /// NaN or ±inf in an input.
    #[error("non-finite value in `{field}` at index {index}")]
    NonFinite {
        /// Field name.
        field: &'static str,
        /// Flat index into that field.
        index: usize,
    },
    /// `lo[muscle] > hi[muscle]`.
    #[error("lower bound {lo} > upper bound {hi} for actuator {muscle_idx}")]
    EmptyBounds {
        /// Actuator index.
        muscle_idx: usize,
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
}

impl FrameProblem {
    /// Checks lengths, finiteness and `lo ≤ hi`.
    pub fn validate(&self) -> Result<(), ProblemError> {
        let (n, m) = (self.n_rows, self.n_cols);
        if m == 0 {
            return Err(ProblemError::Empty);
        }
        let fields: [(&'static str, &[f64], usize); 4] = [
            ("a", &self.a, n * m),
            ("b", &self.b, n),
            ("lo", &self.lo, m),
            ("hi", &self.hi, m),
        ];
        for (field, v, expected) in fields {
            if v.len() != expected {
                return Err(ProblemError::Dimension {
                    field,
                    got: v.len(),
                    expected,
                });
            }
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(ProblemError::NonFinite { field, index });
            }
        }
        for (muscle_idx, (&lo, &hi)) in self.lo.iter().zip(&self.hi).enumerate() {
            if lo > hi {
                return Err(ProblemError::EmptyBounds { muscle_idx, lo, hi });
            }
        }
        Ok(())
    }

    /// `‖A x − b‖∞`.
    #[track_caller]
    pub fn residual_inf(&self, x: &[f64]) -> f64 {
        assert_eq!(x.len(), self.n_cols);
        let m = self.n_cols;
        let mut worst = 0.0f64;
        for (row, &bi) in self.a.chunks_exact(m).zip(&self.b) {
            let ax: f64 = row.iter().zip(x).map(|(a, x)| a * x).sum();
            worst = worst.max((ax - bi).abs());
        }
        worst
    }

    /// Tolerance on `‖A x − b‖∞` every emitted sample satisfies:
    /// `1e-9 · max(1, ‖b‖∞)`.
    pub fn residual_tol(&self) -> f64 {
        1e-9 * self.b.iter().fold(1.0f64, |acc, v| acc.max(v.abs()))
    }

    /// `true` if `lo ≤ x ≤ hi` exactly and the residual is within [`Self::residual_tol`].
    pub fn is_feasible(&self, x: &[f64]) -> bool {
        x.len() == self.n_cols
            && x.iter()
                .zip(self.lo.iter().zip(&self.hi))
                .all(|(v, (l, h))| l <= v && v <= h)
            && self.residual_inf(x) <= self.residual_tol()
    }
}
