//! The search over (β, γ): after the grid, bisection in log β at the
//! best γ and in log γ at the best β, until the brackets are narrow.

use super::*;

/// A bracket narrower than this ratio (upper / lower weight) is not split again.
pub(super) const MIN_BRACKET_RATIO: f64 = 1.05;

/// Every evaluated β (`by_beta`) or γ, ascending, once each.
pub(super) fn axis_of(evals: &[Evaluation], by_beta: bool) -> Vec<f64> {
    let mut v: Vec<f64> = evals
        .iter()
        .map(|e| if by_beta { e.beta } else { e.gamma })
        .collect();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

/// The values of `axis` on either side of `v` (`v` itself at an end).
pub(super) fn neighbours(axis: &[f64], v: f64) -> (f64, f64) {
    let i = axis.iter().position(|&x| x == v).unwrap_or(0);
    (axis[i.saturating_sub(1)], axis[(i + 1).min(axis.len() - 1)])
}

/// The next weight pairs to evaluate: the midpoints between the best and
/// its neighbours among every evaluated β (at the best γ), then among every
/// evaluated γ (at the best β); pairs already evaluated are skipped.
pub(super) fn refinement(evals: &[Evaluation]) -> Vec<(f64, f64)> {
    let e = &evals[best_of(evals)];
    let mut next: Vec<(f64, f64)> = Vec::new();
    for by_beta in [true, false] {
        let axis = axis_of(evals, by_beta);
        let (fixed, v) = if by_beta {
            (e.gamma, e.beta)
        } else {
            (e.beta, e.gamma)
        };
        let i = axis.iter().position(|&x| x == v).unwrap_or(0);
        let mut mids = Vec::new();
        if i > 0 {
            mids.extend(midpoint(axis[i - 1], axis[i]));
        }
        if i + 1 < axis.len() {
            mids.extend(midpoint(axis[i], axis[i + 1]));
        }
        for m in mids {
            let w = if by_beta { (m, fixed) } else { (fixed, m) };
            let seen = evals.iter().any(|x| (x.beta, x.gamma) == w);
            if !seen && !next.contains(&w) {
                next.push(w);
            }
        }
    }
    next
}

/// The split point of `[lo, hi]` in log scale (arithmetic when `lo` is 0),
/// or none when the bracket is already narrow.
pub(super) fn midpoint(lo: f64, hi: f64) -> Option<f64> {
    if lo <= 0.0 {
        return Some(0.5 * hi).filter(|&m| m > 0.0 && m < hi);
    }
    (hi / lo > MIN_BRACKET_RATIO).then(|| (lo * hi).sqrt())
}

/// Index of the lowest fit score (the first on ties; NaN never wins).
pub(super) fn best_of(evals: &[Evaluation]) -> usize {
    let mut best = 0;
    for (i, e) in evals.iter().enumerate() {
        let b = evals[best].fit.crps_bw;
        if e.fit.crps_bw < b || (b.is_nan() && !e.fit.crps_bw.is_nan()) {
            best = i;
        }
    }
    best
}
