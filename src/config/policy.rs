//! What the sampling settings resolve to per frame: the walk at a frame's
//! dimension, its burn-in and thinning, the tilt's weights.

use super::*;

impl SamplingConfig {
    /// β > 0 of the tilt's effort term, if it has one.
    pub fn beta(&self) -> Option<f64> {
        self.tilt
            .as_ref()
            .map(TiltConfig::effort)
            .filter(|&b| b > 0.0)
    }

    /// The tilt's joint-load terms (joint, γ), every listed one.
    pub fn load_weights(&self) -> Vec<(&str, f64)> {
        self.tilt
            .as_ref()
            .map_or(Vec::new(), TiltConfig::joint_load)
    }

    /// Some weight of the tilt is positive: the target is not uniform.
    pub fn tilted(&self) -> bool {
        self.beta().is_some() || self.load_weights().iter().any(|(_, g)| *g > 0.0)
    }

    /// The walk of a frame of null-space dimension `d`: `auto` resolved
    /// (exact HMC for a target tilted by effort, see [`TILTED_AUTO`];
    /// coordinate hit-and-run for a joint-load term alone, whose P is
    /// only semidefinite, which exact HMC cannot take).
    pub fn walk_at(&self, d: usize) -> WalkKind {
        match (self.walk, self.beta(), self.tilted()) {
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
        self.warm_start.as_ref().map_or(1, |w| {
            w.segment_frames.unwrap_or(DEFAULT_WARM_SEGMENT_FRAMES)
        })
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
        let w = self.warm_start.as_ref().and_then(|w| w.burn_in);
        w.unwrap_or(per_dim * (d as u64).max(1))
    }

    /// `warm_start.margin` (its default when absent).
    pub fn warm_margin(&self) -> f64 {
        let w = self.warm_start.as_ref().and_then(|w| w.margin);
        w.unwrap_or(DEFAULT_WARM_MARGIN)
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
