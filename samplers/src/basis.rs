//! Null-space parametrisation of the equality constraints (science.md §4):
//! every solution of `A x = b` is `x = a_p + N z`, with `a_p` the least-norm
//! solution and `N` (m × d, orthonormal columns) spanning `ker A`,
//! `d = m − rank A`.
//!
//! Computed from a full SVD `A = U Σ Vᵀ` (faer, sequential: chains are
//! parallelised at a higher level). Rank tolerance (as NumPy `matrix_rank`):
//! a singular value counts iff `σ_i > rtol · σ_max` with default
//! `rtol = max(n, m) · ε_f64`. Then `a_p = V_r Σ_r⁻¹ U_rᵀ b`, `N = V[:, r..m]`,
//! `condition = σ_max / σ_r` (1 when `rank = 0`).
//! An SVD costs ~2× a pivoted QR (perf-notes: 95 µs vs 48 µs at 13 × 92), negligible
//! against the sampling, and reveals rank more reliably.

use crate::problem::{FrameProblem, ProblemError};
use faer::diag::Diag;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::svd::{self, ComputeSvdVectors};
use faer::{Mat, MatRef, Par};
use thiserror::Error;

/// Why no basis could be built.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum BasisError {
    /// Input is malformed.
    #[error(transparent)]
    Problem(#[from] ProblemError),
    /// The SVD did not converge.
    #[error("SVD did not converge")]
    Svd,
    /// `b` is not in the range of `A` (rank-deficient `A`): no `x` solves `A x = b`.
    #[error("equality constraints are inconsistent: ‖A a_p − b‖∞ = {residual:e} > {tol:e}")]
    Inconsistent {
        /// Least-squares residual.
        residual: f64,
        /// Tolerance ([`FrameProblem::residual_tol`]).
        tol: f64,
    },
}

/// `x = a_p + N z` (see module docs).
#[derive(Clone, Debug)]
pub struct Basis {
    /// `m`.
    pub n_cols: usize,
    /// `d = m − rank`.
    pub dim: usize,
    /// Numerical rank of `A`.
    pub rank: usize,
    /// `σ_max / σ_rank` over the retained singular values.
    pub condition: f64,
    /// Relative rank tolerance used.
    pub rtol: f64,
    /// Least-norm particular solution, length `m`.
    pub a_p: Vec<f64>,
    /// `N`, column-major `m × d` (column `j` is `null[j*m..(j+1)*m]`).
    pub null: Vec<f64>,
    /// Euclidean norm of each row of `N` (length `m`); 0 for muscles the
    /// equalities fix completely.
    pub row_norms: Vec<f64>,
}

/// Full SVD of `a`, sequential. Returns (`U` if requested, `σ`, `V`).
type SvdParts = (Option<Mat<f64>>, Vec<f64>, Mat<f64>);

pub(crate) fn svd_seq(a: MatRef<'_, f64>, want_u: bool) -> Option<SvdParts> {
    let (r, c) = a.shape();
    let mut u = want_u.then(|| Mat::<f64>::zeros(r, r));
    let mut v = Mat::<f64>::zeros(c, c);
    let mut s = Diag::<f64>::zeros(r.min(c));
    let cu = if want_u {
        ComputeSvdVectors::Full
    } else {
        ComputeSvdVectors::No
    };
    let par = Par::Seq;
    let req = svd::svd_scratch::<f64>(r, c, cu, ComputeSvdVectors::Full, par, Default::default());
    let mut buf = MemBuffer::new(req);
    svd::svd(
        a,
        s.as_mut(),
        u.as_mut().map(|u| u.as_mut()),
        Some(v.as_mut()),
        par,
        MemStack::new(&mut buf),
        Default::default(),
    )
    .ok()?;
    let s: Vec<f64> = (0..r.min(c)).map(|i| s[i]).collect();
    Some((u, s, v))
}

impl Basis {
    /// Basis with the default rank tolerance `max(n, m) · ε`.
    pub fn new(problem: &FrameProblem) -> Result<Self, BasisError> {
        let rtol = problem.n_rows.max(problem.n_cols) as f64 * f64::EPSILON;
        Self::with_rtol(problem, rtol)
    }

    /// Basis with relative rank tolerance `rtol` (`σ_i > rtol · σ_max` counts).
    pub fn with_rtol(problem: &FrameProblem, rtol: f64) -> Result<Self, BasisError> {
        problem.validate()?;
        let (n, m) = (problem.n_rows, problem.n_cols);
        let mut a_p = vec![0.0; m];
        let (rank, condition, v) = if n == 0 {
            (0, 1.0, Mat::<f64>::identity(m, m))
        } else {
            let a = MatRef::from_row_major_slice(&problem.a, n, m);
            let (u, s, v) = svd_seq(a, true).ok_or(BasisError::Svd)?;
            let u = u.expect("requested U");
            // faer returns σ in non-increasing order.
            debug_assert!(s.windows(2).all(|w| w[0] >= w[1]));
            let smax = s.first().copied().unwrap_or(0.0);
            let rank = s
                .iter()
                .take_while(|&&si| si > rtol * smax && si > 0.0)
                .count();
            for (k, &sk) in s.iter().enumerate().take(rank) {
                let utb: f64 = (0..n).map(|i| u[(i, k)] * problem.b[i]).sum::<f64>() / sk;
                for (i, ap) in a_p.iter_mut().enumerate() {
                    *ap += v[(i, k)] * utb;
                }
            }
            let condition = if rank == 0 { 1.0 } else { smax / s[rank - 1] };
            (rank, condition, v)
        };
        let residual = problem.residual_inf(&a_p);
        let tol = problem.residual_tol();
        if residual > tol {
            return Err(BasisError::Inconsistent { residual, tol });
        }
        let dim = m - rank;
        let mut null = Vec::with_capacity(m * dim);
        for j in rank..m {
            null.extend((0..m).map(|i| v[(i, j)]));
        }
        let mut row_norms = vec![0.0; m];
        for col in null.chunks_exact(m) {
            for (rn, &nij) in row_norms.iter_mut().zip(col) {
                *rn += nij * nij;
            }
        }
        row_norms.iter_mut().for_each(|r| *r = r.sqrt());
        Ok(Basis {
            n_cols: m,
            dim,
            rank,
            condition,
            rtol,
            a_p,
            null,
            row_norms,
        })
    }

    /// Column `j` of `N`.
    pub fn column(&self, j: usize) -> &[f64] {
        &self.null[j * self.n_cols..(j + 1) * self.n_cols]
    }

    /// `x = a_p + N z`.
    #[track_caller]
    pub fn to_x(&self, z: &[f64], x: &mut [f64]) {
        assert_eq!(z.len(), self.dim);
        assert_eq!(x.len(), self.n_cols);
        x.copy_from_slice(&self.a_p);
        for (col, &zj) in self.null.chunks_exact(self.n_cols).zip(z) {
            for (xi, &nij) in x.iter_mut().zip(col) {
                *xi += nij * zj;
            }
        }
    }

    /// `z = Nᵀ (x − a_p)` (exact inverse of [`Self::to_x`] on the affine set).
    #[track_caller]
    pub fn to_z(&self, x: &[f64], z: &mut [f64]) {
        assert_eq!(z.len(), self.dim);
        assert_eq!(x.len(), self.n_cols);
        for (col, zj) in self.null.chunks_exact(self.n_cols).zip(z.iter_mut()) {
            *zj = col
                .iter()
                .zip(x.iter().zip(&self.a_p))
                .map(|(n, (x, a))| n * (x - a))
                .sum();
        }
    }

    /// Muscles that can move (`‖N_i‖ > 1e-12`); the others are fixed by the
    /// equalities and impose no constraint on `z`.
    pub fn is_free(&self, muscle_idx: usize) -> bool {
        self.row_norms[muscle_idx] > FIXED_ROW_TOL
    }
}

/// Rows of `N` with norm at most this are "fixed" muscles.
pub const FIXED_ROW_TOL: f64 = 1e-12;
