//! Interior start points.
//!
//! Chebyshev centre of the polytope in null-space coordinates: with
//! `x = a_p + N z` and `N_i` the i-th row of `N`,
//!
//! ```text
//!   max r   s.t.   lo_i + r‖N_i‖ ≤ (a_p + N z)_i ≤ hi_i − r‖N_i‖   (free muscles i)
//! ```
//!
//! an LP in `(z, r)`, solved by the dense interior-point method of
//! `centre_lp` (Clarabel when that does not converge). `r` is left free, so `r* < 0`
//! certifies an empty polytope ([`InteriorError::Infeasible`]) and `r* ≈ 0`
//! a flat one ([`InteriorError::NoInterior`]). Muscles fixed by the
//! equalities (`‖N_i‖ ≈ 0`) only need `lo_i ≤ a_p,i ≤ hi_i`.
//! The radius returned is recomputed from the (clamped) point, in z-units.

use crate::basis::Basis;
use crate::problem::FrameProblem;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use thiserror::Error;

/// A radius at or below `NO_INTERIOR_RTOL · max(1, max_i (hi_i − lo_i))`
/// counts as "no interior".
pub const NO_INTERIOR_RTOL: f64 = 1e-9;

/// Why no interior start point exists.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum InteriorError {
    /// `d = 0`: the feasible set is at most the single point `a_p`.
    #[error("the polytope is zero-dimensional (rank A = m)")]
    ZeroDimensional,
    /// The polytope is empty (model too weak for this frame).
    #[error(
        "frame is infeasible (Chebyshev radius {radius:e} < 0, or a fixed muscle out of bounds)"
    )]
    Infeasible {
        /// Optimal radius (negative), or `-inf` for a fixed muscle violating its bounds.
        radius: f64,
    },
    /// Feasible but (numerically) without interior.
    #[error("polytope has no interior (Chebyshev radius {radius:e})")]
    NoInterior {
        /// Radius in z-space.
        radius: f64,
    },
    /// Clarabel did not solve the LP.
    #[error("Chebyshev LP failed: {status}")]
    Solver {
        /// Solver status, formatted.
        status: String,
    },
    /// A user-supplied point has the wrong length or is infeasible.
    #[error("start point rejected: {reason}")]
    BadPoint {
        /// Explanation.
        reason: String,
    },
}

/// Inscribed radius at `x` in z-space: `min_i min(x_i − lo_i, hi_i − x_i) / ‖N_i‖`
/// over free muscles (`+inf` if none).
pub fn inscribed_radius(problem: &FrameProblem, basis: &Basis, x: &[f64]) -> f64 {
    (0..problem.n_cols)
        .filter(|&i| basis.is_free(i))
        .map(|i| (x[i] - problem.lo[i]).min(problem.hi[i] - x[i]) / basis.row_norms[i])
        .fold(f64::INFINITY, f64::min)
}

/// Chebyshev centre `x` (length m) and its radius in z-space.
pub fn chebyshev_centre(
    problem: &FrameProblem,
    basis: &Basis,
) -> Result<(Vec<f64>, f64), InteriorError> {
    let (m, d) = (problem.n_cols, basis.dim);
    if d == 0 {
        return Err(InteriorError::ZeroDimensional);
    }
    let width = (0..m)
        .map(|i| problem.hi[i] - problem.lo[i])
        .fold(1.0f64, f64::max);
    for i in (0..m).filter(|&i| !basis.is_free(i)) {
        let ap = basis.a_p[i];
        let slack = 1e-9 * width;
        if ap < problem.lo[i] - slack || ap > problem.hi[i] + slack {
            return Err(InteriorError::Infeasible {
                radius: f64::NEG_INFINITY,
            });
        }
    }
    let (z, r_lp) = match crate::centre_lp::solve(problem, basis) {
        Some((z, r, _)) => (z, r),
        None => clarabel_centre(problem, basis)?,
    };
    if r_lp < -NO_INTERIOR_RTOL * width {
        return Err(InteriorError::Infeasible { radius: r_lp });
    }
    let mut x = vec![0.0; m];
    basis.to_x(&z, &mut x);
    clamp_into(problem, &mut x);
    let radius = inscribed_radius(problem, basis, &x);
    if radius <= NO_INTERIOR_RTOL * width {
        return Err(InteriorError::NoInterior { radius });
    }
    Ok((x, radius))
}

/// Which solver gives a frame's Chebyshev centre (for tests and benches:
/// the fallback should stay rare).
#[doc(hidden)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CentreSolver {
    /// The dense interior-point method to its full tolerance.
    InteriorPoint,
    /// The dense interior-point method, stopped by round-off within 1e-8.
    InteriorPointLoose,
    /// Clarabel (the interior-point method did not converge).
    Clarabel,
}

/// The solver [`chebyshev_centre`] uses for this frame.
#[doc(hidden)]
pub fn centre_solver(problem: &FrameProblem, basis: &Basis) -> CentreSolver {
    match crate::centre_lp::solve(problem, basis) {
        Some((_, _, false)) => CentreSolver::InteriorPoint,
        Some((_, _, true)) => CentreSolver::InteriorPointLoose,
        None => CentreSolver::Clarabel,
    }
}

/// The Chebyshev LP solved by Clarabel: the fallback when the dense
/// interior-point method of `centre_lp` does not converge. Returns `(z, r)`.
fn clarabel_centre(
    problem: &FrameProblem,
    basis: &Basis,
) -> Result<(Vec<f64>, f64), InteriorError> {
    let d = basis.dim;
    let (g, h, row) = chebyshev_rows(problem, basis);
    let p = CscMatrix::<f64>::zeros((d + 1, d + 1));
    let mut q = vec![0.0; d + 1];
    q[d] = -1.0;
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .map_err(|e| InteriorError::Solver {
            status: format!("{e:?}"),
        })?;
    let cones = [SupportedConeT::NonnegativeConeT(row)];
    let mut solver = DefaultSolver::new(&p, &q, &g, &h, &cones, settings).map_err(|e| {
        InteriorError::Solver {
            status: format!("{e:?}"),
        }
    })?;
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {}
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            return Err(InteriorError::Infeasible {
                radius: f64::NEG_INFINITY,
            })
        }
        s => {
            return Err(InteriorError::Solver {
                status: format!("{s:?}"),
            })
        }
    }
    Ok((sol.x[..d].to_vec(), sol.x[d]))
}

/// The Chebyshev LP's constraints G [z; r] ≤ h: two rows per free muscle
/// (its upper and lower bound, each with the row's norm as the radius
/// coefficient). Returns G, h and the row count.
fn chebyshev_rows(problem: &FrameProblem, basis: &Basis) -> (CscMatrix<f64>, Vec<f64>, usize) {
    let (m, d) = (problem.n_cols, basis.dim);
    // G [z; r] ≤ h, two rows per free muscle.
    let (mut ri, mut ci, mut vals, mut h) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut row = 0;
    for i in (0..m).filter(|&i| basis.is_free(i)) {
        for sign in [1.0, -1.0] {
            for j in 0..d {
                let nij = basis.null[j * m + i];
                // Sparsity only: an exact zero adds nothing to the row, and any
                // nonzero (round-off included) is kept, so no value is judged here.
                if nij != 0.0 {
                    ri.push(row);
                    ci.push(j);
                    vals.push(sign * nij);
                }
            }
            ri.push(row);
            ci.push(d);
            vals.push(basis.row_norms[i]);
            // sign=+1: N_i z + r‖N_i‖ ≤ hi − a_p ; sign=−1: −N_i z + r‖N_i‖ ≤ a_p − lo
            h.push(if sign > 0.0 {
                problem.hi[i] - basis.a_p[i]
            } else {
                basis.a_p[i] - problem.lo[i]
            });
            row += 1;
        }
    }
    let g = CscMatrix::new_from_triplets(row, d + 1, ri, ci, vals);
    (g, h, row)
}

pub(crate) fn clamp_into(problem: &FrameProblem, x: &mut [f64]) {
    for ((xi, &l), &h) in x.iter_mut().zip(&problem.lo).zip(&problem.hi) {
        *xi = xi.clamp(l, h);
    }
}

/// How to pick a chain's start point.
#[derive(Clone, Debug, PartialEq)]
pub enum Start {
    /// The Chebyshev centre.
    Chebyshev,
    /// `point + fraction · (cheb − point)`; `point` (e.g. the J_act
    /// optimum, eq. 4.3) is first projected onto `{A x = b}`. `fraction ∈ (0, 1]`.
    Toward {
        /// Reference point, length m.
        point: Vec<f64>,
        /// Fraction of the way to the Chebyshev centre.
        fraction: f64,
    },
    /// Thesis comparison mode (Metabolica): start next to the optimum,
    /// `point + nudge · (cheb − point) / ‖cheb − point‖₂`, i.e. moved inward by
    /// `nudge` **absolute activation units** (Euclidean, in x-space) toward the
    /// Chebyshev centre (no further than the centre itself).
    MetabolicaNudge {
        /// Reference point, length m.
        point: Vec<f64>,
        /// Distance to move, activation units.
        nudge: f64,
    },
}

/// Resolves a [`Start`] to a strictly feasible `x`, given the Chebyshev centre.
pub fn resolve_start(
    problem: &FrameProblem,
    basis: &Basis,
    cheb: &[f64],
    start: &Start,
) -> Result<Vec<f64>, InteriorError> {
    let (point, step) = match start {
        Start::Chebyshev => return Ok(cheb.to_vec()),
        Start::Toward { point, fraction } => {
            if fraction.is_nan() || *fraction <= 0.0 || *fraction > 1.0 {
                return Err(InteriorError::BadPoint {
                    reason: format!("fraction {fraction} not in (0, 1]"),
                });
            }
            (point, StepKind::Fraction(*fraction))
        }
        Start::MetabolicaNudge { point, nudge } => {
            if nudge.is_nan() || *nudge <= 0.0 || !nudge.is_finite() {
                return Err(InteriorError::BadPoint {
                    reason: format!("nudge {nudge} must be > 0"),
                });
            }
            (point, StepKind::Absolute(*nudge))
        }
    };
    if point.len() != problem.n_cols || point.iter().any(|v| !v.is_finite()) {
        return Err(InteriorError::BadPoint {
            reason: "wrong length or non-finite".into(),
        });
    }
    let mut z = vec![0.0; basis.dim];
    basis.to_z(point, &mut z);
    let mut p = vec![0.0; problem.n_cols];
    basis.to_x(&z, &mut p);
    let dist = p
        .iter()
        .zip(cheb)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt();
    let f = match step {
        StepKind::Fraction(f) => f,
        StepKind::Absolute(nudge) if dist > 0.0 => (nudge / dist).min(1.0),
        StepKind::Absolute(_) => 1.0,
    };
    let mut x: Vec<f64> = p.iter().zip(cheb).map(|(p, c)| p + f * (c - p)).collect();
    if inscribed_radius(problem, basis, &x) <= 0.0 {
        return Err(InteriorError::BadPoint {
            reason: "moved point is not strictly inside the bounds".into(),
        });
    }
    clamp_into(problem, &mut x);
    Ok(x)
}

/// An over-dispersed start for one chain: along a random chord through
/// `centre` (a uniform direction in z-space), on a random side, at a
/// uniform 50-90 % of the way to the boundary. Chains of one frame thus start
/// far apart, which gives split-R̂ its power to detect a short run.
pub fn dispersed_start(
    problem: &FrameProblem,
    basis: &Basis,
    centre: &[f64],
    rng: &mut crate::rng::Xoshiro256PlusPlus,
) -> Result<Vec<f64>, InteriorError> {
    use rand::RngExt;
    use rand_distr::StandardNormal;
    let (m, d) = (problem.n_cols, basis.dim);
    if d == 0 {
        return Err(InteriorError::ZeroDimensional);
    }
    let mut u: Vec<f64> = (0..d).map(|_| rng.sample(StandardNormal)).collect();
    let norm = u
        .iter()
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt()
        .max(f64::MIN_POSITIVE);
    u.iter_mut().for_each(|v| *v /= norm);
    // v = N u: the direction in activation space (N has orthonormal columns).
    let mut v = vec![0.0; m];
    for (col, uj) in basis.null.chunks_exact(m).zip(&u) {
        for (vi, ni) in v.iter_mut().zip(col) {
            *vi += ni * uj;
        }
    }
    // Largest t with lo ≤ centre ± t v ≤ hi, for either sign. Components at
    // round-off level (relative to the largest) do not limit the chord.
    let v_scale = v.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let reach = |sign: f64| -> f64 {
        (0..m)
            .filter(|&i| basis.is_free(i) && v[i].abs() > 1e-12 * v_scale)
            .map(|i| {
                let s = sign * v[i];
                if s > 0.0 {
                    (problem.hi[i] - centre[i]) / s
                } else {
                    (problem.lo[i] - centre[i]) / s
                }
            })
            .fold(f64::INFINITY, f64::min)
    };
    let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
    let t_max = reach(sign);
    let frac: f64 = rng.random_range(0.5..0.9);
    if !t_max.is_finite() {
        return Err(InteriorError::BadPoint {
            reason: "the polytope is unbounded along a direction".into(),
        });
    }
    let mut x: Vec<f64> = centre
        .iter()
        .zip(&v)
        .map(|(c, vi)| c + sign * frac * t_max * vi)
        .collect();
    if inscribed_radius(problem, basis, &x) <= 0.0 {
        return Err(InteriorError::BadPoint {
            reason: "dispersed point is not strictly inside the bounds".into(),
        });
    }
    clamp_into(problem, &mut x);
    Ok(x)
}

/// A chain's start in a frame from its last point `prev` in the frame
/// before (a warm start): `prev` moved onto this frame's `{A x = b}` by
/// alternating projections onto it and clamps into the box (a few, until
/// the projection is inside), then toward the Chebyshev centre `centre` onto
/// the segment `centre + λ (proj − centre)`, `λ = (1 − margin) · λ_max` with
/// `λ_max = min(1, largest λ inside the bounds)`. Deterministic (no random
/// numbers). The point is inside by at least `margin` times the Chebyshev
/// radius (every slack is affine along the segment).
#[derive(Clone, Debug, PartialEq)]
pub struct WarmStart {
    /// The start point, length m.
    pub x: Vec<f64>,
    /// `λ` used.
    pub lambda: f64,
    /// `λ_max`: 1 when the projection is inside the bounds; small when this
    /// frame's polytope moved away from the previous point.
    pub lambda_max: f64,
}

/// Most alternating projections of [`onto_polytope`].
const WARM_PROJECTIONS: usize = 50;

/// `x` moved onto `{A x = b}` near the box: orthogonal projections onto the
/// affine set alternating with clamps into the box (von Neumann), until the
/// projection is inside the box to round-off or [`WARM_PROJECTIONS`]. Only
/// the coordinates that leave their bounds move much, so a point of a
/// neighbouring frame keeps its place where it can (one projection and
/// then a pull toward the centre would move every coordinate).
fn onto_polytope(problem: &FrameProblem, basis: &Basis, x: &[f64]) -> Vec<f64> {
    let m = problem.n_cols;
    let mut z = vec![0.0; basis.dim];
    let mut proj = vec![0.0; m];
    let mut y = x.to_vec();
    let width = (0..m)
        .map(|i| problem.hi[i] - problem.lo[i])
        .fold(0.0f64, f64::max)
        .max(f64::MIN_POSITIVE);
    for _ in 0..WARM_PROJECTIONS {
        basis.to_z(&y, &mut z);
        basis.to_x(&z, &mut proj);
        let outside = (0..m)
            .filter(|&i| basis.is_free(i))
            .map(|i| (problem.lo[i] - proj[i]).max(proj[i] - problem.hi[i]))
            .fold(0.0f64, f64::max);
        if outside <= 1e-12 * width {
            break;
        }
        y.copy_from_slice(&proj);
        clamp_into(problem, &mut y);
    }
    proj
}

/// See [`WarmStart`]; `margin ∈ (0, 1)`.
pub fn warm_start(
    problem: &FrameProblem,
    basis: &Basis,
    centre: &[f64],
    prev: &[f64],
    margin: f64,
) -> Result<WarmStart, InteriorError> {
    let m = problem.n_cols;
    let bad = |reason: &str| InteriorError::BadPoint {
        reason: reason.into(),
    };
    if !(margin > 0.0 && margin < 1.0) {
        return Err(bad("warm-start margin not in (0, 1)"));
    }
    if prev.len() != m || prev.iter().any(|v| !v.is_finite()) {
        return Err(bad("previous point has the wrong length or is not finite"));
    }
    if basis.dim == 0 {
        return Err(InteriorError::ZeroDimensional);
    }
    let proj = onto_polytope(problem, basis, prev);
    let delta: Vec<f64> = proj.iter().zip(centre).map(|(p, c)| p - c).collect();
    // Components at round-off level (relative to the largest) do not limit
    // λ, as in `dispersed_start`.
    let scale = delta.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let lambda_max = (0..m)
        .filter(|&i| basis.is_free(i) && delta[i].abs() > 1e-12 * scale)
        .map(|i| {
            let room = if delta[i] > 0.0 {
                problem.hi[i] - centre[i]
            } else {
                problem.lo[i] - centre[i]
            };
            room / delta[i]
        })
        .fold(1.0f64, f64::min)
        .max(0.0);
    let lambda = (1.0 - margin) * lambda_max;
    let mut x: Vec<f64> = centre
        .iter()
        .zip(&delta)
        .map(|(c, d)| c + lambda * d)
        .collect();
    if inscribed_radius(problem, basis, &x) <= 0.0 {
        return Err(bad("warm start is not strictly inside the bounds"));
    }
    clamp_into(problem, &mut x);
    if !problem.is_feasible(&x) {
        return Err(bad("warm start violates A x = b beyond the tolerance"));
    }
    Ok(WarmStart {
        x,
        lambda,
        lambda_max,
    })
}

enum StepKind {
    Fraction(f64),
    Absolute(f64),
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Clarabel fallback and the dense IPM agree on a polytope with a
    /// unique centre (the simplex {x ≥ 0, Σx = 1} in 12 dimensions: x = 1/12).
    #[test]
    fn the_fallback_solver_finds_the_same_centre() {
        let m = 12;
        let p = FrameProblem {
            n_rows: 1,
            n_cols: m,
            a: vec![1.0; m],
            b: vec![1.0],
            lo: vec![0.0; m],
            hi: vec![1.0; m],
        };
        let basis = Basis::new(&p).unwrap();
        let (z_ipm, r_ipm, _) = crate::centre_lp::solve(&p, &basis).unwrap();
        let (z_ref, r_ref) = clarabel_centre(&p, &basis).unwrap();
        assert!((r_ipm - r_ref).abs() <= 1e-7 * r_ref, "{r_ipm} vs {r_ref}");
        for (a, b) in z_ipm.iter().zip(&z_ref) {
            assert!((a - b).abs() <= 1e-6, "{a} vs {b}");
        }
    }
}
