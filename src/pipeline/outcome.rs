//! What sampling gives per frame ([`FrameRun`]) and per run ([`RunOutcome`]).

use super::prepare::SkipReason;
use super::rounds::StopOutcome;
use super::solve::SolveOutcome;
use super::warm::ChainStart;
use crate::config::WalkKind;
use musclespace_samplers::{ChainReport, FrameDiagnostics};

/// What happened to one frame's sampling.
#[derive(Debug, Clone)]
pub enum FrameRun {
    Sampled {
        diagnostics: FrameDiagnostics,
        reports: Vec<ChainReport>,
        /// The walk the chains ran (`auto` resolved for this frame's `dim`).
        walk: WalkKind,
        /// Why the frame stopped at its draw count.
        stop: StopOutcome,
        /// How each chain (of the run's chain range, in order) started.
        starts: Vec<ChainStart>,
        /// Mean over the draws of J (the static-optimization objective) and
        /// of the muscles' distance to J_act: where the draws sit.
        mean_j: f64,
        mean_distance: f64,
        /// Mean over the draws of each joint-load term's (‖F_j‖/BW)², per
        /// joint of `sampling.tilt.joint_load` (empty without one).
        mean_loads: Vec<(String, f64)>,
        dim: usize,
        rank: usize,
        condition: f64,
    },
    /// Not sampled, and why.
    Skipped(SkipReason),
}

pub struct RunOutcome {
    pub solved: SolveOutcome,
    pub frames: Vec<FrameRun>,
    /// The joints of the tilt's joint-load terms (`sampling.tilt.joint_load`),
    /// whose mean (‖F_j‖/BW)² each sampled frame reports.
    pub load_joints: Vec<String>,
}
