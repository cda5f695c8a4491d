//! Streaming per-muscle summaries plus a bounded, evenly thinned copy of
//! each chain for R̂/ESS ([`crate::diagnostics`]).
//!
//! One [`DiagnosticsSink`] per (frame, chain) keeps the exact running mean,
//! min and max over *all* draws, and the draws with index `0, s, 2s, …`
//! where the stride `s` starts at 1 and doubles (dropping every other kept
//! draw) whenever `cap` draws are held, so at most `cap` (default [`DIAG_CAP`], 4000) and,
//! once the stride is above 1, at least `cap/2` evenly spaced draws remain.
//!
//! [`FrameDiagnostics::from_chains`] computes R̂ and bulk ESS on the thinned
//! copies. That ESS counts effective draws of the thinned copy and is *not*
//! scaled up: the full-chain ESS lies between it and `stride ×` it (equal
//! when draws `s` apart are still correlated, the case diagnostics matter
//! for), so it is a conservative estimate; `thin_stride` is reported
//! alongside so a caller may apply the upper bound.

use crate::diagnostics::{mcse_mean, rhat_ess_bulk_tail};
use crate::sink::SampleSink;

/// Draws per chain kept for R̂/ESS by [`DiagnosticsSink::new`].
pub const DIAG_CAP: usize = 4000;

/// Per-chain accumulator; a [`SampleSink`] that never stops the chain.
#[derive(Clone, Debug)]
pub struct DiagnosticsSink {
    n_muscles: usize,
    cap: usize,
    count: u64,
    mean: Vec<f64>,
    min: Vec<f64>,
    max: Vec<f64>,
    stride: u64,
    kept: Vec<f64>,
}

impl DiagnosticsSink {
    /// Keeps at most [`DIAG_CAP`] draws.
    pub fn new(n_muscles: usize) -> Self {
        Self::with_cap(n_muscles, DIAG_CAP)
    }

    /// Keeps at most `cap` (≥ 2) draws.
    pub fn with_cap(n_muscles: usize, cap: usize) -> Self {
        assert!(cap >= 2, "cap must be at least 2");
        DiagnosticsSink {
            n_muscles,
            cap,
            count: 0,
            mean: vec![0.0; n_muscles],
            min: vec![f64::INFINITY; n_muscles],
            max: vec![f64::NEG_INFINITY; n_muscles],
            stride: 1,
            kept: Vec::new(),
        }
    }

    /// Adds one draw with emission index `idx`.
    pub fn push(&mut self, idx: u64, x: &[f64]) {
        assert_eq!(x.len(), self.n_muscles);
        self.count += 1;
        let inv = 1.0 / self.count as f64;
        for (i, &xi) in x.iter().enumerate() {
            self.mean[i] += (xi - self.mean[i]) * inv;
            self.min[i] = self.min[i].min(xi);
            self.max[i] = self.max[i].max(xi);
        }
        if idx.is_multiple_of(self.stride) {
            if self.kept.len() == self.cap * self.n_muscles {
                let m = self.n_muscles;
                let halved: Vec<f64> = self
                    .kept
                    .chunks_exact(m)
                    .step_by(2)
                    .flatten()
                    .copied()
                    .collect();
                self.kept = halved;
                self.stride *= 2;
                if !idx.is_multiple_of(self.stride) {
                    return;
                }
            }
            self.kept.extend_from_slice(x);
        }
    }

    /// Draws seen.
    pub fn count(&self) -> u64 {
        self.count
    }
    /// Running mean per muscle.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }
    /// Minimum per muscle.
    pub fn min(&self) -> &[f64] {
        &self.min
    }
    /// Maximum per muscle.
    pub fn max(&self) -> &[f64] {
        &self.max
    }
    /// Current thinning stride of the kept copy.
    pub fn stride(&self) -> u64 {
        self.stride
    }
    /// Kept draws, row-major.
    pub fn kept(&self) -> &[f64] {
        &self.kept
    }
}

impl SampleSink for DiagnosticsSink {
    type Error = std::convert::Infallible;
    fn batch(
        &mut self,
        _f: usize,
        _c: usize,
        first_step: u64,
        samples: &[f64],
    ) -> Result<bool, Self::Error> {
        for (k, x) in samples.chunks_exact(self.n_muscles).enumerate() {
            self.push(first_step + k as u64, x);
        }
        Ok(true)
    }
}

/// Per-muscle summary of all chains of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameDiagnostics {
    /// Total draws over all chains.
    pub n_draws: u64,
    /// Mean over all draws.
    pub mean: Vec<f64>,
    /// Min over all draws.
    pub min: Vec<f64>,
    /// Max over all draws.
    pub max: Vec<f64>,
    /// Rank-normalised split-R̂ on the thinned copies.
    pub rhat: Vec<f64>,
    /// Bulk ESS of the thinned copies (conservative; see module docs).
    pub ess_bulk: Vec<f64>,
    /// Tail ESS (5 % and 95 % quantiles) of the thinned copies.
    pub ess_tail: Vec<f64>,
    /// Monte Carlo standard error of the mean, from the thinned copies.
    pub mcse_mean: Vec<f64>,
    /// Largest thinning stride among the chains.
    pub thin_stride: u64,
    /// Draws per chain used for R̂/ESS (shortest kept copy).
    pub draws_per_chain: usize,
}

impl FrameDiagnostics {
    /// Combines the chains of one frame (all with the same `n_muscles`).
    pub fn from_chains(chains: &[&DiagnosticsSink]) -> Self {
        let m = chains.first().map_or(0, |c| c.n_muscles);
        assert!(
            chains.iter().all(|c| c.n_muscles == m),
            "chains disagree on n_muscles"
        );
        let n_draws: u64 = chains.iter().map(|c| c.count).sum();
        let mut mean = vec![0.0; m];
        let (mut min, mut max) = (vec![f64::INFINITY; m], vec![f64::NEG_INFINITY; m]);
        for c in chains {
            let w = c.count as f64 / n_draws.max(1) as f64;
            for i in 0..m {
                mean[i] += w * c.mean[i];
                min[i] = min[i].min(c.min[i]);
                max[i] = max[i].max(c.max[i]);
            }
        }
        let per_chain = chains
            .iter()
            .map(|c| c.kept.len() / m.max(1))
            .min()
            .unwrap_or(0);
        // Muscles in parallel: a frame's diagnostics are a serial step between
        // waves otherwise. Each muscle's figures depend on its column only.
        use rayon::prelude::*;
        let per_muscle: Vec<[f64; 4]> = (0..m)
            .into_par_iter()
            .map(|i| {
                let cols: Vec<Vec<f64>> = chains
                    .iter()
                    .map(|c| {
                        c.kept
                            .chunks_exact(m)
                            .take(per_chain)
                            .map(|x| x[i])
                            .collect()
                    })
                    .collect();
                let refs: Vec<&[f64]> = cols.iter().map(|c| c.as_slice()).collect();
                let (r, e, t) = rhat_ess_bulk_tail(&refs);
                [r, e, t, mcse_mean(&refs)]
            })
            .collect();
        let col = |k: usize| per_muscle.iter().map(|v| v[k]).collect::<Vec<f64>>();
        let (rh, ess, tail, mcse) = (col(0), col(1), col(2), col(3));
        FrameDiagnostics {
            n_draws,
            mean,
            min,
            max,
            rhat: rh,
            ess_bulk: ess,
            ess_tail: tail,
            mcse_mean: mcse,
            thin_stride: chains.iter().map(|c| c.stride).max().unwrap_or(1),
            draws_per_chain: per_chain,
        }
    }
}
