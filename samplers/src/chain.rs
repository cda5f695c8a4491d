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
use crate::tilt::Tilt;
use crate::walk::{
    BilliardKernel, CoordinateKernel, Geometry, HitAndRunKernel, HmcKernel, Kernel,
    RandomWalkKernel, Walk,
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
    /// Target `∝ exp(−β J(x))` instead of uniform (coordinate hit-and-run
    /// only); `None` or `β = 0`: uniform.
    pub tilt: Option<Tilt>,
    /// Billiard walk: also take the initial diameter estimate along the
    /// basis through this point (length m, in the polytope). A warm start
    /// passes the frame's Chebyshev centre: its own start, a point of the
    /// frame before's distribution, sees shorter chords, and a short burn-in
    /// would freeze too short a trajectory. Ignored by other walks.
    pub chord_point: Option<std::sync::Arc<Vec<f64>>>,
    /// Coordinate hit-and-run with rounding: rotate only when the burn-in's
    /// held-out spread is at least this (0: always; the engine passes
    /// [`crate::ROUND_MIN_SPREAD`]). Ignored by other walks.
    pub round_min_spread: f64,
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
            tilt: None,
            chord_point: None,
            round_min_spread: 0.0,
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
        if let Some(t) = &self.tilt {
            if !(t.beta.is_finite() && t.beta >= 0.0) {
                return Err("tilt β must be finite and ≥ 0");
            }
            let tilted = matches!(self.walk, Walk::CoordinateHitAndRun { .. } | Walk::ExactHmc);
            if t.beta > 0.0 && !tilted {
                return Err(
                    "a tilted target is sampled by coordinate hit-and-run or exact HMC only",
                );
            }
        }
        if self.walk == Walk::ExactHmc && !self.tilt.as_ref().is_some_and(|t| t.beta > 0.0) {
            return Err("exact HMC samples a tilted target: set a tilt with β > 0");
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
    /// Exact HMC: the travel time per step, chosen in burn-in.
    pub travel_time: Option<f64>,
    /// Coordinate hit-and-run with the rounding rule
    /// ([`ChainConfig::round_min_spread`]): the burn-in's held-out spread
    /// it decided on.
    pub round_spread: Option<f64>,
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

/// Runs one chain from `start_x` with the given generator: burn-in, then
/// `cfg.samples` draws ([`Chain`] in one go).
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
    let mut chain = Chain::start(problem, basis, start_x, cfg, rng.clone())?;
    chain.emit(cfg.samples, frame_idx, chain_idx, sink)?;
    *rng = chain.rng().clone();
    Ok(chain.report())
}

/// A chain past its burn-in that emits draws on request, so that a stop
/// rule can run it in rounds. The draws do not depend on how they are
/// requested: `emit(a)` then `emit(b)` gives the draws of `emit(a + b)`
/// (only the batch boundaries differ).
pub struct Chain<'a> {
    driven: Driven<'a>,
}

enum Driven<'a> {
    RandomWalk(Driver<'a, RandomWalkKernel<'a>>),
    HitAndRun(Driver<'a, HitAndRunKernel<'a>>),
    Coordinate(Driver<'a, CoordinateKernel<'a>>),
    Billiard(Driver<'a, BilliardKernel<'a>>),
    Hmc(Driver<'a, HmcKernel<'a>>),
}

/// Dispatches once per call (not per step) to the kernel's driver.
macro_rules! on_driver {
    ($self:expr, $d:ident => $e:expr) => {
        match $self {
            Driven::RandomWalk($d) => $e,
            Driven::HitAndRun($d) => $e,
            Driven::Coordinate($d) => $e,
            Driven::Billiard($d) => $e,
            Driven::Hmc($d) => $e,
        }
    };
}

impl<'a> Chain<'a> {
    /// Checks the config and start point, builds the kernel and runs the
    /// burn-in.
    pub fn start<E>(
        problem: &'a FrameProblem,
        basis: &'a Basis,
        start_x: &[f64],
        cfg: &ChainConfig,
        rng: Xoshiro256PlusPlus,
    ) -> Result<Self, ChainError<E>> {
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
        if let Some(t) = &cfg.tilt {
            if t.p.len() != m * m || t.q.len() != m {
                return Err(ChainError::Config("tilt P must be m × m and q of length m"));
            }
        }
        if !problem.is_feasible(start_x) {
            return Err(ChainError::Start(
                "outside the bounds or ‖A x − b‖∞ above tolerance".into(),
            ));
        }
        let mut z0 = vec![0.0; basis.dim];
        basis.to_z(start_x, &mut z0);
        let geo = Geometry::new(problem, basis);
        // Builds the kernel and runs its burn-in.
        macro_rules! burn {
            ($variant:ident, $kernel:expr) => {
                Driven::$variant(Driver::burnt_in($kernel, problem, start_x, cfg, rng))
            };
        }
        let null = &basis.null;
        let driven = match cfg.walk {
            Walk::RandomWalk { step } => {
                let r0 = inscribed_radius(problem, basis, start_x);
                burn!(RandomWalk, RandomWalkKernel::new(geo, null, z0, step, r0))
            }
            Walk::HitAndRun { rounding } => {
                burn!(HitAndRun, HitAndRunKernel::new(geo, null, z0, rounding))
            }
            Walk::CoordinateHitAndRun { rounding } => {
                let tilt = cfg.tilt.as_ref().filter(|t| t.beta > 0.0);
                burn!(
                    Coordinate,
                    CoordinateKernel::new(geo, null, z0, rounding, tilt)
                        .rounding_above(cfg.round_min_spread)
                )
            }
            Walk::Billiard {
                accelerated,
                rounding,
            } => {
                let point = cfg.chord_point.as_deref().map(Vec::as_slice);
                if point.is_some_and(|p| p.len() != m || !problem.is_feasible(p)) {
                    return Err(ChainError::Start(
                        "chord_point must be a feasible point of length m".into(),
                    ));
                }
                let k = BilliardKernel::new(geo, null, start_x, accelerated, rounding, point);
                burn!(Billiard, k)
            }
            Walk::ExactHmc => {
                let tilt = cfg.tilt.as_ref().expect("validated: exact HMC has a tilt");
                let k = HmcKernel::new(geo, null, tilt).map_err(ChainError::Config)?;
                burn!(Hmc, k)
            }
        };
        Ok(Chain { driven })
    }

    /// Emits the next `n` draws to `sink` (fewer if the sink stops the
    /// chain; nothing once it has).
    pub fn emit<S: SampleSink>(
        &mut self,
        n: u64,
        frame_idx: usize,
        chain_idx: usize,
        sink: &mut S,
    ) -> Result<(), ChainError<S::Error>> {
        on_driver!(&mut self.driven, d => d.emit(n, frame_idx, chain_idx, sink))
    }

    /// Emits the first batch of the `left` draws still wanted (at most
    /// `batch` of them; returns how many it asked for): the same draws,
    /// batches and report as one `emit(left)` up to there.
    pub fn emit_batch<S: SampleSink>(
        &mut self,
        left: u64,
        frame_idx: usize,
        chain_idx: usize,
        sink: &mut S,
    ) -> Result<u64, ChainError<S::Error>> {
        on_driver!(&mut self.driven, d => {
            let n = left.min(d.batch as u64);
            d.emit(n, frame_idx, chain_idx, sink)?;
            // Stopped by the sink before all `left` draws: early, as in one emit.
            if d.stopped && n < left {
                d.rep.stopped_early = true;
            }
            Ok(n)
        })
    }

    /// Whether a sink asked the chain to stop (later emits do nothing).
    pub fn is_stopped(&self) -> bool {
        on_driver!(&self.driven, d => d.stopped)
    }

    /// Draws per batch handed to a sink.
    pub fn batch(&self) -> usize {
        on_driver!(&self.driven, d => d.batch)
    }

    /// The report so far.
    pub fn report(&self) -> ChainReport {
        on_driver!(&self.driven, d => d.report())
    }

    /// The chain's generator, in its current state.
    pub fn rng(&self) -> &Xoshiro256PlusPlus {
        on_driver!(&self.driven, d => &d.rng)
    }

    /// The chain's current point (after emitting: its last draw), length m;
    /// a warm start of the next frame begins from it.
    pub fn state(&self) -> &[f64] {
        on_driver!(&self.driven, d => &d.x)
    }
}

/// The chain driver of one kernel: owns `x`, the generator and the report.
struct Driver<'a, K> {
    kernel: K,
    problem: &'a FrameProblem,
    x: Vec<f64>,
    rng: Xoshiro256PlusPlus,
    rep: ChainReport,
    since_refresh: u64,
    thin: u64,
    batch: usize,
    refresh_every: u64,
    stopped: bool,
}

impl<'a, K: Kernel> Driver<'a, K> {
    fn burnt_in(
        mut kernel: K,
        problem: &'a FrameProblem,
        start_x: &[f64],
        cfg: &ChainConfig,
        rng: Xoshiro256PlusPlus,
    ) -> Self {
        let mut x = start_x.to_vec();
        kernel.refresh(&mut x);
        let rep = ChainReport {
            max_residual: problem.residual_inf(&x),
            ..Default::default()
        };
        let mut d = Driver {
            kernel,
            problem,
            x,
            rng,
            rep,
            since_refresh: 0,
            thin: cfg.thin,
            batch: cfg.batch,
            refresh_every: cfg.refresh_every,
            stopped: false,
        };
        for k in 0..cfg.burn_in {
            let moved = d.kernel.step(&mut d.x, &mut d.rng);
            d.rep.burn_in_accepted += u64::from(moved);
            d.kernel.adapt(k, cfg.burn_in, moved, &d.x);
            d.tick();
        }
        d.kernel.finish_burn_in();
        d
    }

    /// Counts a step and refreshes `x` every `refresh_every` steps.
    fn tick(&mut self) {
        self.since_refresh += 1;
        self.rep.steps += 1;
        if self.since_refresh == self.refresh_every {
            self.since_refresh = 0;
            self.rep.max_residual = self
                .rep
                .max_residual
                .max(self.problem.residual_inf(&self.x));
            self.kernel.refresh(&mut self.x);
            self.rep.refreshes += 1;
        }
    }

    fn emit<S: SampleSink>(
        &mut self,
        n: u64,
        frame_idx: usize,
        chain_idx: usize,
        sink: &mut S,
    ) -> Result<(), ChainError<S::Error>> {
        if self.stopped || n == 0 {
            return Ok(());
        }
        let (problem, m) = (self.problem, self.problem.n_cols);
        let mut buf = Vec::with_capacity(self.batch.min(n as usize).max(1) * m);
        let tol = problem.residual_tol();
        for s in 0..n {
            for _ in 0..self.thin {
                let moved = self.kernel.step(&mut self.x, &mut self.rng);
                self.rep.accepted += u64::from(moved);
                self.rep.proposed += 1;
                self.tick();
            }
            // Every emitted draw is checked against the documented limit.
            let rep = &mut self.rep;
            let mut r = problem.residual_inf(&self.x);
            if r > tol {
                self.kernel.refresh(&mut self.x);
                rep.reprojected += 1;
                r = problem.residual_inf(&self.x);
                if r > tol {
                    rep.residual_failures += 1;
                }
            }
            rep.max_emitted_residual = rep.max_emitted_residual.max(r);
            rep.max_bound_violation = rep
                .max_bound_violation
                .max(bound_violation(problem, &self.x));
            buf.extend_from_slice(&self.x);
            if buf.len() == self.batch * m || s + 1 == n {
                rep.max_residual = rep.max_residual.max(problem.residual_inf(&self.x));
                let k = (buf.len() / m) as u64;
                let go_on = sink
                    .batch(frame_idx, chain_idx, rep.emitted, &buf)
                    .map_err(ChainError::Sink)?;
                rep.emitted += k;
                buf.clear();
                if !go_on {
                    rep.stopped_early = s + 1 < n;
                    self.stopped = true;
                    break;
                }
            }
        }
        Ok(())
    }

    fn report(&self) -> ChainReport {
        ChainReport {
            step_size: self.kernel.step_size(),
            rounded: self.kernel.rounded(),
            trajectory_length: self.kernel.trajectory_length(),
            travel_time: self.kernel.travel_time(),
            round_spread: self.kernel.round_spread(),
            ..self.rep.clone()
        }
    }
}

/// [`run_chain`] for any kernel (the tests' drifting kernel).
#[cfg(test)]
#[allow(clippy::too_many_arguments)]
fn drive<K: Kernel, S: SampleSink>(
    kernel: K,
    problem: &FrameProblem,
    start_x: &[f64],
    cfg: &ChainConfig,
    rng: &mut Xoshiro256PlusPlus,
    frame_idx: usize,
    chain_idx: usize,
    sink: &mut S,
) -> Result<ChainReport, ChainError<S::Error>> {
    let mut d = Driver::burnt_in(kernel, problem, start_x, cfg, rng.clone());
    d.emit(cfg.samples, frame_idx, chain_idx, sink)?;
    *rng = d.rng.clone();
    Ok(d.report())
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
