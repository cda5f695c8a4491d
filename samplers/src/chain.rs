//! Chain driver: burn-in, then every `thin`-th state is emitted, in batches,
//! to a [`SampleSink`]. Total steps = `burn_in + samples · thin`.
//!
//! Drift control: every `refresh_every` steps the kernel recomputes
//! `x = a_p + N z` (then clamps into the box); the residual `‖A x − b‖∞` is
//! measured just before each refresh and on the last draw of every batch, and
//! its maximum is reported. Bounds hold exactly for every draw (each update
//! is clamped). In f64 the drift between refreshes is ~1e-14 relative
//! (perf-notes), far below [`FrameProblem::residual_tol`].

use crate::interior::inscribed_radius;
use crate::rng::Xoshiro256PlusPlus;
use crate::sink::SampleSink;
use crate::walk::{
    BilliardKernel, CoordinateKernel, Geometry, HitAndRunKernel, Kernel, RandomWalkKernel, Walk,
};
use crate::{Basis, FrameProblem};
use thiserror::Error;

/// What one chain does.
#[derive(Clone, Debug, PartialEq)]
pub struct ChainConfig {
    /// Kernel.
    pub walk: Walk,
    /// Draws emitted per chain.
    pub samples: u64,
    /// Steps per emitted draw (≥ 1).
    pub thin: u64,
    /// Steps discarded before the first draw (adaptation happens only here).
    pub burn_in: u64,
    /// Draws per sink call (default 256).
    pub batch: usize,
    /// Steps between recomputations of `x` from `z` (default 1000).
    pub refresh_every: u64,
}

impl ChainConfig {
    /// Config with `batch = 256`, `refresh_every = 1000`.
    pub fn new(walk: Walk, samples: u64, thin: u64, burn_in: u64) -> Self {
        ChainConfig {
            walk,
            samples,
            thin,
            burn_in,
            batch: 256,
            refresh_every: 1000,
        }
    }

    /// Why the config cannot run a chain, if it cannot (`run_chain` checks).
    pub fn validate(&self) -> Result<(), &'static str> {
        if self.thin == 0 || self.batch == 0 || self.refresh_every == 0 {
            return Err("thin, batch and refresh_every must be ≥ 1");
        }
        if let Walk::RandomWalk { step } = &self.walk {
            step.validate()?;
        }
        Ok(())
    }
}

/// Summary of one chain run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChainReport {
    /// Post-burn-in steps that moved (accepted proposals; hit-and-run: all
    /// but degenerate chords).
    pub accepted: u64,
    /// Post-burn-in steps.
    pub proposed: u64,
    /// All steps including burn-in.
    pub steps: u64,
    /// Burn-in steps that moved.
    pub burn_in_accepted: u64,
    /// Draws handed to the sink.
    pub emitted: u64,
    /// The sink asked to stop.
    pub stopped_early: bool,
    /// Largest `‖A x − b‖∞` seen at the checks (see module docs).
    pub max_residual: f64,
    /// Number of refreshes `x = a_p + N z`.
    pub refreshes: u64,
    /// Final (frozen) step size of the random walk.
    pub step_size: Option<f64>,
    /// Rounding was applied (coordinate hit-and-run, hit-and-run, billiard).
    pub rounded: bool,
    /// Billiard walk: the mean trajectory length τ (activation units),
    /// frozen at the end of burn-in.
    pub trajectory_length: Option<f64>,
    /// Largest `‖A x − b‖∞` over the emitted draws (each one is checked).
    pub max_emitted_residual: f64,
    /// Largest bound violation `max(lo − x, x − hi, 0)` over the emitted draws.
    pub max_bound_violation: f64,
    /// Draws that exceeded [`FrameProblem::residual_tol`] and were
    /// re-projected (`x = a_p + N z`, clamped) before being emitted.
    pub reprojected: u64,
    /// Draws still beyond the tolerance after re-projection (emitted; the
    /// frame must then report a status).
    pub residual_failures: u64,
}

impl ChainReport {
    /// `accepted / proposed` (post burn-in; NaN-free: 0 when nothing proposed).
    pub fn acceptance_rate(&self) -> f64 {
        if self.proposed == 0 {
            0.0
        } else {
            self.accepted as f64 / self.proposed as f64
        }
    }
}

/// Why a chain could not run.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum ChainError<E> {
    /// The sink failed.
    #[error("sink error")]
    Sink(E),
    /// `d = 0`: nothing to sample.
    #[error("polytope is zero-dimensional")]
    ZeroDimensional,
    /// Start point has the wrong length, is outside the bounds or off `A x = b`.
    #[error("invalid start point: {0}")]
    Start(String),
    /// `thin = 0`, `batch = 0` or `refresh_every = 0`.
    #[error("invalid chain config: {0}")]
    Config(&'static str),
}

/// Runs one chain from `start_x` with the given generator.
#[allow(clippy::too_many_arguments)]
pub fn run_chain<S: SampleSink>(
    problem: &FrameProblem,
    basis: &Basis,
    start_x: &[f64],
    cfg: &ChainConfig,
    rng: &mut Xoshiro256PlusPlus,
    frame_idx: usize,
    chain_idx: usize,
    sink: &mut S,
) -> Result<ChainReport, ChainError<S::Error>> {
    cfg.validate().map_err(ChainError::Config)?;
    if basis.dim == 0 {
        return Err(ChainError::ZeroDimensional);
    }
    let m = problem.n_cols;
    assert_eq!(basis.n_cols, m, "basis and problem disagree on m");
    if start_x.len() != m {
        return Err(ChainError::Start(format!(
            "length {} != {m}",
            start_x.len()
        )));
    }
    if !problem.is_feasible(start_x) {
        return Err(ChainError::Start(
            "outside the bounds or ‖A x − b‖∞ above tolerance".into(),
        ));
    }
    let mut z0 = vec![0.0; basis.dim];
    basis.to_z(start_x, &mut z0);
    let geo = Geometry::new(problem, basis);
    match cfg.walk {
        Walk::RandomWalk { step } => {
            let r0 = inscribed_radius(problem, basis, start_x);
            let k = RandomWalkKernel::new(geo, &basis.null, z0, step, r0);
            drive(k, problem, start_x, cfg, rng, frame_idx, chain_idx, sink)
        }
        Walk::HitAndRun { rounding } => {
            let k = HitAndRunKernel::new(geo, &basis.null, z0, rounding);
            drive(k, problem, start_x, cfg, rng, frame_idx, chain_idx, sink)
        }
        Walk::CoordinateHitAndRun { rounding } => {
            let k = CoordinateKernel::new(geo, &basis.null, z0, rounding);
            drive(k, problem, start_x, cfg, rng, frame_idx, chain_idx, sink)
        }
        Walk::Billiard {
            accelerated,
            rounding,
        } => {
            let k = BilliardKernel::new(geo, &basis.null, start_x, accelerated, rounding);
            drive(k, problem, start_x, cfg, rng, frame_idx, chain_idx, sink)
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn drive<K: Kernel, S: SampleSink>(
    mut kernel: K,
    problem: &FrameProblem,
    start_x: &[f64],
    cfg: &ChainConfig,
    rng: &mut Xoshiro256PlusPlus,
    frame_idx: usize,
    chain_idx: usize,
    sink: &mut S,
) -> Result<ChainReport, ChainError<S::Error>> {
    let m = problem.n_cols;
    let mut x = start_x.to_vec();
    kernel.refresh(&mut x);
    let mut rep = ChainReport {
        max_residual: problem.residual_inf(&x),
        ..Default::default()
    };
    let mut since_refresh = 0u64;
    let mut tick = |kernel: &mut K, x: &mut [f64], rep: &mut ChainReport| {
        since_refresh += 1;
        rep.steps += 1;
        if since_refresh == cfg.refresh_every {
            since_refresh = 0;
            rep.max_residual = rep.max_residual.max(problem.residual_inf(x));
            kernel.refresh(x);
            rep.refreshes += 1;
        }
    };
    for k in 0..cfg.burn_in {
        let moved = kernel.step(&mut x, rng);
        rep.burn_in_accepted += u64::from(moved);
        kernel.adapt(k, cfg.burn_in, moved, &x);
        tick(&mut kernel, &mut x, &mut rep);
    }
    kernel.finish_burn_in();
    let mut buf = Vec::with_capacity(cfg.batch.min(cfg.samples as usize).max(1) * m);
    let tol = problem.residual_tol();
    let mut first = 0u64;
    for s in 0..cfg.samples {
        for _ in 0..cfg.thin {
            let moved = kernel.step(&mut x, rng);
            rep.accepted += u64::from(moved);
            rep.proposed += 1;
            tick(&mut kernel, &mut x, &mut rep);
        }
        // Every emitted draw is checked against the documented limit.
        let mut r = problem.residual_inf(&x);
        if r > tol {
            kernel.refresh(&mut x);
            rep.reprojected += 1;
            r = problem.residual_inf(&x);
            if r > tol {
                rep.residual_failures += 1;
            }
        }
        rep.max_emitted_residual = rep.max_emitted_residual.max(r);
        rep.max_bound_violation = rep.max_bound_violation.max(bound_violation(problem, &x));
        buf.extend_from_slice(&x);
        if buf.len() == cfg.batch * m || s + 1 == cfg.samples {
            rep.max_residual = rep.max_residual.max(problem.residual_inf(&x));
            let k = (buf.len() / m) as u64;
            let go_on = sink
                .batch(frame_idx, chain_idx, first, &buf)
                .map_err(ChainError::Sink)?;
            rep.emitted += k;
            first += k;
            buf.clear();
            if !go_on {
                rep.stopped_early = s + 1 < cfg.samples;
                break;
            }
        }
    }
    rep.step_size = kernel.step_size();
    rep.rounded = kernel.rounded();
    rep.trajectory_length = kernel.trajectory_length();
    Ok(rep)
}

fn bound_violation(problem: &FrameProblem, x: &[f64]) -> f64 {
    x.iter()
        .zip(problem.lo.iter().zip(&problem.hi))
        .map(|(&xi, (&l, &h))| (l - xi).max(xi - h).max(0.0))
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sink::CollectSink;
    use rand::SeedableRng;

    /// x on the simplex x0 + x1 + x2 = 1 in [0, 1]^3; each step pushes x off
    /// A x = b by `drift`; refresh restores it only when `fixes`.
    struct Drifting {
        drift: f64,
        fixes: bool,
    }
    impl Kernel for Drifting {
        fn step(&mut self, x: &mut [f64], _rng: &mut Xoshiro256PlusPlus) -> bool {
            x[0] = (x[0] + self.drift).min(1.0);
            true
        }
        fn refresh(&mut self, x: &mut [f64]) {
            if self.fixes {
                x.copy_from_slice(&[1.0 / 3.0; 3]);
            }
        }
    }

    fn simplex() -> FrameProblem {
        FrameProblem {
            n_rows: 1,
            n_cols: 3,
            a: vec![1.0; 3],
            b: vec![1.0],
            lo: vec![0.0; 3],
            hi: vec![1.0; 3],
        }
    }

    fn run(fixes: bool) -> ChainReport {
        let p = simplex();
        let cfg = ChainConfig::new(Walk::HitAndRun { rounding: false }, 50, 1, 0);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let mut sink = CollectSink::default();
        let rep = drive(
            Drifting { drift: 1e-6, fixes },
            &p,
            &[1.0 / 3.0; 3],
            &cfg,
            &mut rng,
            0,
            0,
            &mut sink,
        )
        .unwrap();
        for x in sink.samples.chunks_exact(3) {
            let r = p.residual_inf(x);
            if fixes {
                assert!(r <= p.residual_tol(), "an emitted draw has residual {r:e}");
            }
        }
        rep
    }

    #[test]
    fn a_drifted_draw_is_reprojected_before_it_is_emitted() {
        let rep = run(true);
        assert_eq!(rep.reprojected, 50, "every drifted draw is re-projected");
        assert_eq!(rep.residual_failures, 0);
        assert!(rep.max_emitted_residual <= simplex().residual_tol());
        assert_eq!(rep.max_bound_violation, 0.0);
    }

    #[test]
    fn a_draw_that_cannot_be_reprojected_is_counted_not_hidden() {
        let rep = run(false);
        assert!(rep.residual_failures > 0, "{rep:?}");
        assert!(rep.max_emitted_residual > simplex().residual_tol());
    }
}
