//! The Chebyshev LP of [`crate::interior`], solved by a dense primal-dual
//! interior-point method (Mehrotra predictor-corrector).
//!
//! Variables `y = (z, r)`; per free muscle `k` two rows,
//! `N_k z + ρ_k r ≤ u_k` and `−N_k z + ρ_k r ≤ l_k` (`ρ_k = ‖N_k‖`,
//! `u = hi − a_p`, `l = a_p − lo`), objective `min −r`. The normal matrix
//! `Gᵀ W G` is only `(d + 1)²` and is built from `N`'s columns in
//! `O(m d²)`; a general solver factorises the whole `(d + 1 + 2m)²` KKT
//! system instead, which made this LP most of a small run's fixed cost.
//!
//! The start is feasible: `r` below every row's limit, and the duals split
//! 1 evenly over the rows (so `Σ λ⁺ − λ⁻` weights of `N_k` cancel and the `r`
//! row sums to 1). Newton steps keep both feasibilities up to round-off, so
//! the gap is `sᵀλ`. Stops at a gap below [`GAP_TOL`] times the problem's
//! scale, or returns the last iterate within [`LOOSE_TOL`] when round-off
//! stops it short; `None` when neither (the caller then uses Clarabel).

use crate::basis::Basis;
use crate::problem::FrameProblem;

/// Relative duality gap (and feasibility residual) at which the LP counts as solved.
pub(crate) const GAP_TOL: f64 = 1e-10;
/// The tolerance of an answer when round-off stops the iterations short of
/// [`GAP_TOL`] (Clarabel's default tolerances).
pub(crate) const LOOSE_TOL: f64 = 1e-8;
/// Iterations before giving up (Mehrotra needs 10-30 on these LPs).
const MAX_ITER: usize = 100;
/// Fraction of the way to the boundary a step may go.
const STEP_FRACTION: f64 = 0.99;

/// The LP's data over the free muscles.
struct Lp {
    d: usize,
    nf: usize,
    /// `N` restricted to the free muscles, column-major `nf × d`.
    cols: Vec<f64>,
    rho: Vec<f64>,
    /// Upper rows' limits `u`, then lower rows' `l` (length `2 nf`).
    h: Vec<f64>,
}

/// A primal-dual iterate or direction: `(z, r)`, slacks and duals of the
/// upper rows then the lower rows.
#[derive(Clone)]
struct Point {
    z: Vec<f64>,
    r: f64,
    s: Vec<f64>,
    lam: Vec<f64>,
}

/// Solves the Chebyshev LP; returns `(z, r)` and whether only [`LOOSE_TOL`]
/// was reached, or `None` if it did not converge.
pub(crate) fn solve(problem: &FrameProblem, basis: &Basis) -> Option<(Vec<f64>, f64, bool)> {
    let lp = Lp::new(problem, basis);
    if lp.nf == 0 {
        return None;
    }
    let mut loose = None;
    match iterate(&lp, &mut loose) {
        Some((z, r)) => Some((z, r, false)),
        None => loose.map(|(z, r)| (z, r, true)),
    }
}

/// Mehrotra iterations until the gap and the residuals are below
/// [`GAP_TOL`]; `loose` keeps the last iterate within [`LOOSE_TOL`]. Near
/// the optimum the normal matrix is ill-conditioned and round-off can grow
/// the dual residual faster than the gap shrinks (one frame of the built-in
/// example: gap 1e-11, residual 1e-6); that iterate is then the answer.
fn iterate(lp: &Lp, loose: &mut Option<(Vec<f64>, f64)>) -> Option<(Vec<f64>, f64)> {
    let mut p = lp.start();
    let scale = lp.scale();
    for _ in 0..MAX_ITER {
        let (rp, rd) = lp.residuals(&p);
        let gap: f64 = p.s.iter().zip(&p.lam).map(|(s, l)| s * l).sum();
        let feas = rp.iter().chain(&rd).fold(0.0f64, |a, v| a.max(v.abs()));
        if !(gap.is_finite() && feas.is_finite()) {
            return None;
        }
        if gap <= GAP_TOL * scale && feas <= GAP_TOL * scale {
            return Some((p.z, p.r));
        }
        if gap <= LOOSE_TOL * scale && feas <= LOOSE_TOL * scale {
            *loose = Some((p.z.clone(), p.r));
        }
        let chol = lp.normal_matrix(&p).and_then(cholesky)?;
        let mu = gap / p.s.len() as f64;
        let rc: Vec<f64> = p.s.iter().zip(&p.lam).map(|(s, l)| -s * l).collect();
        let aff = lp.direction(&p, &rp, &rd, &rc, &chol);
        let ap = max_step(&p.s, &aff.s).min(1.0);
        let ad = max_step(&p.lam, &aff.lam).min(1.0);
        let mu_aff = (0..p.s.len())
            .map(|k| (p.s[k] + ap * aff.s[k]) * (p.lam[k] + ad * aff.lam[k]))
            .sum::<f64>()
            / p.s.len() as f64;
        let sigma = (mu_aff / mu).clamp(0.0, 1.0).powi(3);
        let rc: Vec<f64> = (0..p.s.len())
            .map(|k| rc[k] - aff.s[k] * aff.lam[k] + sigma * mu)
            .collect();
        let dir = lp.direction(&p, &rp, &rd, &rc, &chol);
        let ap = (STEP_FRACTION * max_step(&p.s, &dir.s)).min(1.0);
        let ad = (STEP_FRACTION * max_step(&p.lam, &dir.lam)).min(1.0);
        axpy(&mut p.z, ap, &dir.z);
        p.r += ap * dir.r;
        axpy(&mut p.s, ap, &dir.s);
        axpy(&mut p.lam, ad, &dir.lam);
    }
    None
}

impl Lp {
    fn new(problem: &FrameProblem, basis: &Basis) -> Self {
        let (m, d) = (problem.n_cols, basis.dim);
        let free: Vec<usize> = (0..m).filter(|&i| basis.is_free(i)).collect();
        let nf = free.len();
        let mut cols = Vec::with_capacity(nf * d);
        for j in 0..d {
            cols.extend(free.iter().map(|&i| basis.null[j * m + i]));
        }
        let rho = free.iter().map(|&i| basis.row_norms[i]).collect();
        let mut h: Vec<f64> = free.iter().map(|&i| problem.hi[i] - basis.a_p[i]).collect();
        h.extend(free.iter().map(|&i| basis.a_p[i] - problem.lo[i]));
        Lp {
            d,
            nf,
            cols,
            rho,
            h,
        }
    }

    /// The scale tolerances are relative to: the largest `|h_k| / ρ_k`
    /// (a distance in z-units), at least 1.
    fn scale(&self) -> f64 {
        (0..2 * self.nf)
            .map(|k| self.h[k].abs() / self.rho[k % self.nf])
            .fold(1.0, f64::max)
    }

    /// `z = 0`, `r` one scale below the tightest row, `λ` splitting 1.
    fn start(&self) -> Point {
        let nf = self.nf;
        let r = (0..2 * nf)
            .map(|k| self.h[k] / self.rho[k % nf])
            .fold(f64::INFINITY, f64::min)
            - self.scale();
        let s = (0..2 * nf)
            .map(|k| self.h[k] - self.rho[k % nf] * r)
            .collect();
        let total: f64 = self.rho.iter().sum();
        Point {
            z: vec![0.0; self.d],
            r,
            s,
            lam: vec![0.5 / total; 2 * nf],
        }
    }

    /// `N_k z` for every free muscle.
    fn apply(&self, z: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.nf];
        for (col, &zj) in self.cols.chunks_exact(self.nf).zip(z) {
            axpy(&mut out, zj, col);
        }
        out
    }

    /// `(Σ_k (a_k − b_k) N_k, Σ_k (a_k + b_k) ρ_k)` for the upper (`a`) and
    /// lower (`b`) halves of `v`: `Gᵀ v`.
    fn apply_t(&self, v: &[f64]) -> (Vec<f64>, f64) {
        let (a, b) = v.split_at(self.nf);
        let diff: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
        let z = self
            .cols
            .chunks_exact(self.nf)
            .map(|c| dot(c, &diff))
            .collect();
        let r = (0..self.nf).map(|k| (a[k] + b[k]) * self.rho[k]).sum();
        (z, r)
    }

    /// `G y` for `y = (z, r)`.
    fn rows(&self, z: &[f64], r: f64) -> Vec<f64> {
        let nz = self.apply(z);
        let up = nz.iter().zip(&self.rho).map(|(n, p)| n + p * r);
        let down = nz.iter().zip(&self.rho).map(|(n, p)| -n + p * r);
        up.chain(down).collect()
    }

    /// Primal `G y + s − h` and dual `Gᵀ λ + c` residuals (`c = −e_r`).
    fn residuals(&self, p: &Point) -> (Vec<f64>, Vec<f64>) {
        let gy = self.rows(&p.z, p.r);
        let rp = (0..2 * self.nf)
            .map(|k| gy[k] + p.s[k] - self.h[k])
            .collect();
        let (mut rd, rr) = self.apply_t(&p.lam);
        rd.push(rr - 1.0);
        (rp, rd)
    }

    /// `Gᵀ diag(λ / s) G`, row-major `(d + 1)²`.
    fn normal_matrix(&self, p: &Point) -> Option<Vec<f64>> {
        let (nf, d, n) = (self.nf, self.d, self.d + 1);
        let w: Vec<f64> = p.lam.iter().zip(&p.s).map(|(l, s)| l / s).collect();
        let sum: Vec<f64> = (0..nf).map(|k| w[k] + w[nf + k]).collect();
        let diff: Vec<f64> = (0..nf).map(|k| (w[k] - w[nf + k]) * self.rho[k]).collect();
        let mut mat = vec![0.0; n * n];
        let mut weighted = vec![0.0; nf];
        for j in 0..d {
            let cj = &self.cols[j * nf..(j + 1) * nf];
            for k in 0..nf {
                weighted[k] = sum[k] * cj[k];
            }
            for k in j..d {
                let v = dot(&weighted, &self.cols[k * nf..(k + 1) * nf]);
                mat[j * n + k] = v;
                mat[k * n + j] = v;
            }
            let v = dot(&diff, cj);
            mat[j * n + d] = v;
            mat[d * n + j] = v;
        }
        mat[d * n + d] = (0..nf).map(|k| sum[k] * self.rho[k] * self.rho[k]).sum();
        mat.iter().all(|v| v.is_finite()).then_some(mat)
    }

    /// The Newton direction for complementarity right-hand side `rc`
    /// (`λ∘Δs + s∘Δλ = rc`), with `chol` the factor of the normal matrix.
    fn direction(&self, p: &Point, rp: &[f64], rd: &[f64], rc: &[f64], chol: &Chol) -> Point {
        let t: Vec<f64> = (0..rc.len())
            .map(|k| (rc[k] + p.lam[k] * rp[k]) / p.s[k])
            .collect();
        let (gz, gr) = self.apply_t(&t);
        let mut rhs: Vec<f64> = gz.iter().zip(rd).map(|(g, r)| -r - g).collect();
        rhs.push(-rd[self.d] - gr);
        chol.solve(&mut rhs);
        let dr = rhs.pop().unwrap_or(0.0);
        let gdy = self.rows(&rhs, dr);
        let ds: Vec<f64> = (0..rc.len()).map(|k| -rp[k] - gdy[k]).collect();
        let dl = (0..rc.len())
            .map(|k| (rc[k] - p.lam[k] * ds[k]) / p.s[k])
            .collect();
        Point {
            z: rhs,
            r: dr,
            s: ds,
            lam: dl,
        }
    }
}

/// Lower Cholesky factor, row-major `n × n`.
struct Chol {
    n: usize,
    l: Vec<f64>,
}

/// Factorises a symmetric positive definite matrix; a pivot that round-off
/// drives to (or below) zero is lifted to `1e-14 ×` the largest diagonal.
fn cholesky(mut a: Vec<f64>) -> Option<Chol> {
    let n = (a.len() as f64).sqrt() as usize;
    let floor = 1e-14 * (0..n).map(|i| a[i * n + i]).fold(0.0, f64::max);
    if floor.is_nan() || floor <= 0.0 {
        return None;
    }
    for j in 0..n {
        let mut piv = a[j * n + j] - dot(&a[j * n..j * n + j], &a[j * n..j * n + j]);
        if piv.is_nan() || piv <= floor {
            piv = floor;
        }
        let piv = piv.sqrt();
        a[j * n + j] = piv;
        for i in j + 1..n {
            let v = a[i * n + j] - dot(&a[i * n..i * n + j], &a[j * n..j * n + j]);
            a[i * n + j] = v / piv;
        }
    }
    Some(Chol { n, l: a })
}

impl Chol {
    /// Solves `L Lᵀ x = b` in place.
    fn solve(&self, b: &mut [f64]) {
        let (n, l) = (self.n, &self.l);
        for i in 0..n {
            b[i] = (b[i] - dot(&l[i * n..i * n + i], &b[..i])) / l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut v = b[i];
            for k in i + 1..n {
                v -= l[k * n + i] * b[k];
            }
            b[i] = v / l[i * n + i];
        }
    }
}

/// Largest `α` keeping `v + α dv ≥ 0` (`+inf` if no entry decreases).
fn max_step(v: &[f64], dv: &[f64]) -> f64 {
    v.iter()
        .zip(dv)
        .filter(|(_, &d)| d < 0.0)
        .map(|(&x, &d)| -x / d)
        .fold(f64::INFINITY, f64::min)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}
