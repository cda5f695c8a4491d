//! The frame verdict: whether a sampled frame converged, from its
//! diagnostics and chain reports, and the status `diagnostics.csv` gives it.

use musclespace_samplers::{ChainReport, FrameDiagnostics};

/// Convergence targets a frame must meet to count as converged.
pub const RHAT_MAX: f64 = 1.01;
pub const ESS_MIN: f64 = 400.0;
pub use crate::config::MIN_CHAIN_DRAWS;

/// Per-frame summary of the diagnostics (worst actuator).
#[derive(Debug, Clone, Copy)]
pub struct FrameVerdict {
    pub max_rhat: f64,
    pub min_ess_bulk: f64,
    pub min_ess_tail: f64,
    pub max_residual: f64,
    pub max_bound_violation: f64,
    pub residual_failures: u64,
    /// Chains that proposed moves after burn-in but never moved (e.g. a
    /// random-walk step far too large): their draws are one point, so their
    /// ESS and R̂ mean nothing.
    pub stuck_chains: usize,
    /// Fewest draws any chain gave.
    pub min_chain_draws: u64,
}

/// The largest value, NaN if any is NaN (`f64::max` would hide it).
pub fn nan_max(v: impl IntoIterator<Item = f64>, empty: f64) -> f64 {
    v.into_iter().fold(empty, |a, b| {
        if a.is_nan() || b.is_nan() {
            f64::NAN
        } else {
            a.max(b)
        }
    })
}

/// The smallest value, NaN if any is NaN.
pub fn nan_min(v: impl IntoIterator<Item = f64>, empty: f64) -> f64 {
    v.into_iter().fold(empty, |a, b| {
        if a.is_nan() || b.is_nan() {
            f64::NAN
        } else {
            a.min(b)
        }
    })
}

impl FrameVerdict {
    pub fn of(d: &FrameDiagnostics, reports: &[ChainReport]) -> Self {
        FrameVerdict {
            max_rhat: nan_max(d.rhat.iter().copied(), 0.0),
            min_ess_bulk: nan_min(d.ess_bulk.iter().copied(), f64::INFINITY),
            min_ess_tail: nan_min(d.ess_tail.iter().copied(), f64::INFINITY),
            min_chain_draws: reports.iter().map(|r| r.emitted).min().unwrap_or(0),
            max_residual: reports
                .iter()
                .map(|r| r.max_emitted_residual)
                .fold(0.0, f64::max),
            max_bound_violation: reports
                .iter()
                .map(|r| r.max_bound_violation)
                .fold(0.0, f64::max),
            residual_failures: reports.iter().map(|r| r.residual_failures).sum(),
            stuck_chains: reports
                .iter()
                .filter(|r| r.proposed > 0 && r.accepted == 0)
                .count(),
        }
    }
    /// R̂ ≤ [`RHAT_MAX`] and bulk and tail ESS ≥ [`ESS_MIN`] for every
    /// actuator, from at least [`MIN_CHAIN_DRAWS`] draws per chain. Any NaN
    /// diagnostic is not converged.
    pub fn converged(&self) -> bool {
        self.stuck_chains == 0
            && self.min_chain_draws >= MIN_CHAIN_DRAWS
            && self.max_rhat <= RHAT_MAX
            && self.min_ess_bulk >= ESS_MIN
            && self.min_ess_tail >= ESS_MIN
    }
    /// `sampled`, `not_converged`, or `residual_exceeded` (draws beyond the
    /// equality tolerance even after re-projection).
    pub fn status(&self) -> &'static str {
        if self.residual_failures > 0 {
            "residual_exceeded"
        } else if self.stuck_chains > 0 {
            "stuck"
        } else if self.converged() {
            "sampled"
        } else {
            "not_converged"
        }
    }
}
