//! [`SamplingPlan`]: what a validated `[sampling]` table resolves to, read
//! by the whole sampling path. Every default and every per-frame rule (the
//! walk at a frame's dimension, its burn-in and thinning, the warm-start
//! settings, the tilt's weights) is decided here, once.

use super::*;

/// The warm-start settings, their defaults applied.
#[derive(Debug, Clone, PartialEq)]
struct WarmPlan {
    segment_frames: usize,
    burn_in: Option<u64>,
    margin: f64,
}

/// A run's sampling settings, resolved from its `[sampling]` table: owned,
/// read-only, built by [`SamplingPlan::new`] after validation.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplingPlan {
    walk: WalkKind,
    samples_per_frame: u64,
    chains: u32,
    thin: Option<u64>,
    burn_in: Option<u64>,
    seed: u64,
    radius: Option<f64>,
    threads: Option<usize>,
    step_size: Option<f64>,
    target_acceptance: f64,
    start: StartKind,
    start_fraction: f64,
    start_nudge: f64,
    rounding: bool,
    stop: Option<StopRule>,
    beta: Option<f64>,
    loads: Vec<(String, f64)>,
    warm: Option<WarmPlan>,
}

impl SamplingPlan {
    pub fn new(s: &SamplingConfig) -> Self {
        let tilt = s.tilt.as_ref();
        SamplingPlan {
            walk: s.walk,
            samples_per_frame: s.samples_per_frame,
            chains: s.chains_per_frame,
            thin: s.thin,
            burn_in: s.burn_in,
            seed: s.seed,
            radius: s.radius,
            threads: s.threads,
            step_size: s.step_size,
            target_acceptance: s.target_acceptance,
            start: s.start,
            start_fraction: s.start_fraction,
            start_nudge: s.start_nudge,
            rounding: s.rounding,
            stop: s.stop.clone(),
            beta: tilt.map(TiltConfig::effort).filter(|&b| b > 0.0),
            loads: tilt.map_or(Vec::new(), |t| {
                t.joint_load()
                    .into_iter()
                    .map(|(j, g)| (j.to_string(), g))
                    .collect()
            }),
            warm: s.warm_start.as_ref().map(|w| WarmPlan {
                segment_frames: w.segment_frames.unwrap_or(DEFAULT_WARM_SEGMENT_FRAMES),
                burn_in: w.burn_in,
                margin: w.margin.unwrap_or(DEFAULT_WARM_MARGIN),
            }),
        }
    }

    /// The plan with `threads` worker threads in place of the config's.
    pub fn with_threads(mut self, threads: Option<usize>) -> Self {
        self.threads = threads.or(self.threads);
        self
    }

    /// `sampling.walk` as written (`auto` unresolved; see [`Self::walk_at`]).
    pub fn walk(&self) -> WalkKind {
        self.walk
    }
    /// Draws per frame (all chains); the cap under a stop rule.
    pub fn samples_per_frame(&self) -> u64 {
        self.samples_per_frame
    }
    pub fn chains(&self) -> u32 {
        self.chains
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// The activation radius around the static-optimization solution.
    pub fn radius(&self) -> Option<f64> {
        self.radius
    }
    /// `sampling.threads` (None: the caller's pool).
    pub fn threads(&self) -> Option<usize> {
        self.threads
    }
    /// Random walk's fixed step (None: adapted to `target_acceptance`).
    pub fn step_size(&self) -> Option<f64> {
        self.step_size
    }
    pub fn target_acceptance(&self) -> f64 {
        self.target_acceptance
    }
    pub fn start(&self) -> StartKind {
        self.start
    }
    pub fn start_fraction(&self) -> f64 {
        self.start_fraction
    }
    pub fn start_nudge(&self) -> f64 {
        self.start_nudge
    }
    /// Coordinate hit-and-run on the burn-in covariance's axes.
    pub fn rounding(&self) -> bool {
        self.rounding
    }
    pub fn stop(&self) -> Option<&StopRule> {
        self.stop.as_ref()
    }
    /// Frames start from the frame before's last draws.
    pub fn warm_started(&self) -> bool {
        self.warm.is_some()
    }

    /// β > 0 of the tilt's effort term, if it has one.
    pub fn beta(&self) -> Option<f64> {
        self.beta
    }

    /// The tilt's joint-load terms (joint, γ), every listed one, in name
    /// order.
    pub fn load_weights(&self) -> &[(String, f64)] {
        &self.loads
    }

    /// Some weight of the tilt is positive: the target is not uniform.
    pub fn tilted(&self) -> bool {
        self.beta.is_some() || self.loads.iter().any(|(_, g)| *g > 0.0)
    }

    /// The walk of a frame of null-space dimension `d`: `auto` resolved
    /// (exact HMC for a target tilted by effort, see [`TILTED_AUTO`];
    /// coordinate hit-and-run for a joint-load term alone, whose P is
    /// only semidefinite, which exact HMC cannot take).
    pub fn walk_at(&self, d: usize) -> WalkKind {
        match (self.walk, self.beta, self.tilted()) {
            (WalkKind::Auto, Some(_), _) => TILTED_AUTO,
            (WalkKind::Auto, None, true) => WalkKind::CoordinateHitAndRun,
            (w, _, _) => w.resolve(d),
        }
    }

    /// Thinning for a frame of null-space dimension `d`: one sweep of d
    /// steps, or one trajectory for the billiard walk.
    pub fn thin_for(&self, d: usize) -> u64 {
        let sweep = match self.walk_at(d) {
            WalkKind::Billiard | WalkKind::ExactHmc => 1,
            _ => (d as u64).max(1),
        };
        self.thin.unwrap_or(sweep)
    }

    /// Frames per warm-start segment: 1 (every frame cold) without
    /// `warm_start`.
    pub fn segment_frames(&self) -> usize {
        self.warm.as_ref().map_or(1, |w| w.segment_frames)
    }

    /// Burn-in steps of a warm-started frame of null-space dimension `d`.
    /// Coordinate hit-and-run with rounding keeps the cold burn-in: its
    /// rounding is estimated again in every frame (see
    /// [`WARM_BURN_IN_SWEEPS`]).
    pub fn warm_burn_in_for(&self, d: usize) -> u64 {
        let per_dim = match self.walk_at(d) {
            WalkKind::Billiard | WalkKind::ExactHmc => BILLIARD_WARM_BURN_IN_PER_DIM,
            WalkKind::CoordinateHitAndRun if self.rounding => BURN_IN_SWEEPS,
            _ => WARM_BURN_IN_SWEEPS,
        };
        let w = self.warm.as_ref().and_then(|w| w.burn_in);
        w.unwrap_or(per_dim * (d as u64).max(1))
    }

    /// `warm_start.margin` (its default when absent).
    pub fn warm_margin(&self) -> f64 {
        self.warm.as_ref().map_or(DEFAULT_WARM_MARGIN, |w| w.margin)
    }

    /// Burn-in steps for a frame of null-space dimension `d`.
    pub fn burn_in_for(&self, d: usize) -> u64 {
        let per_dim = match self.walk_at(d) {
            WalkKind::Billiard | WalkKind::ExactHmc => BILLIARD_BURN_IN_PER_DIM,
            _ => BURN_IN_SWEEPS,
        };
        self.burn_in.unwrap_or(per_dim * (d as u64).max(1))
    }
}
