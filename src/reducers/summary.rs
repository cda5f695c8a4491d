//! Finished tables ([`FrameSummary`] per frame, [`Tables`] per run).

use super::fit::{fit_metrics, FitMetrics};
use super::hist::Histogram;

/// Joint-force statistics of one joint at one frame (N).
#[derive(Clone, Debug, PartialEq)]
pub struct JointSummary {
    pub name: String,
    /// Draws.
    pub n: u64,
    pub min_n: f64,
    pub max_n: f64,
    /// From the fixed-point sums (resolution 2^-24 N).
    pub mean_n: f64,
    pub sd_n: f64,
    /// At [`super::QUANTILES`], from the histogram: within one bin width.
    pub quantiles_n: [f64; 5],
    /// Histogram of ‖F_j‖ in N (edges: `ForceBins` × body weight).
    pub hist: Histogram,
    /// ‖F_j(a_act)‖, N.
    pub j_act_n: f64,
}

/// The draw closest to the measured force.
#[derive(Clone, Debug, PartialEq)]
pub struct JMet {
    pub chain_idx: usize,
    pub step: u64,
    /// Its ‖F_j‖, N.
    pub force_n: f64,
    /// The full draw (`n_cols` values).
    pub sample: Vec<f64>,
}

/// Met_close and J_met of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct MetSummary {
    pub joint: String,
    pub measured_n: f64,
    /// Fraction of `measured_n`.
    pub tolerance: f64,
    /// Draws with `|‖F_j‖ − F_meas| ≤ tolerance · F_meas`; 0 = empty frame.
    pub count: u64,
    /// r_i of Met_close vs the box (Eq 5.7); NaN if empty.
    pub ratio_box: Vec<f64>,
    /// r_i of Met_close vs the LP range (Eq 3.4); NaN if empty.
    pub ratio_lp: Vec<f64>,
    /// `None` only without draws.
    pub j_met: Option<JMet>,
}

/// r_i (Eq 3.4) of one sample-size prefix.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointSummary {
    /// Checkpoint N (draws per frame).
    pub n: u64,
    /// Draws per chain in the prefix, `ceil(N / C)`.
    pub per_chain: u64,
    /// Draws actually in the prefix.
    pub n_draws: u64,
    /// Every one of the `C` chains reached `per_chain` draws.
    pub complete: bool,
    pub ratio_lp: Vec<f64>,
    /// ‖F‖ band of each reduced joint over the prefix (order of `joints`).
    pub joints: Vec<ForceBand>,
}

/// The sampled ‖F_j‖ band of a prefix, N (NaN without draws).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceBand {
    pub min_n: f64,
    pub q05_n: f64,
    pub q95_n: f64,
    pub max_n: f64,
}

/// Everything reported for one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameSummary {
    pub frame_idx: usize,
    pub time_s: f64,
    pub body_weight_n: f64,
    pub n_draws: u64,
    /// Sampled per-muscle min / max activation (NaN without draws).
    pub sampled_min: Vec<f64>,
    pub sampled_max: Vec<f64>,
    /// r_i vs the LP range (Eq 3.4) and vs the box (Eq 5.7).
    pub ratio_lp: Vec<f64>,
    pub ratio_box: Vec<f64>,
    /// Histogram of d_k = ‖a_k − a_act‖₂ (Eq 3.5).
    pub distance: Histogram,
    /// Mean distance to J_act over the draws (NaN without draws).
    pub mean_distance: f64,
    pub joints: Vec<JointSummary>,
    /// `None` without a measured force or without joints.
    pub met: Option<MetSummary>,
    pub convergence: Vec<CheckpointSummary>,
}

/// Whether a muscle's r_i still moved between the last two checkpoints.
#[derive(Clone, Debug, PartialEq)]
pub struct MuscleVerdict {
    pub muscle: String,
    /// max over frames (with both checkpoints complete) of |Δr_i|; NaN if none.
    pub max_change: f64,
    /// Frame index where it occurs.
    pub frame_idx: Option<usize>,
    /// `max_change > threshold`.
    pub still_changing: bool,
}

/// The finished tables of a run (or shard), frames sorted by index.
#[derive(Clone, Debug, PartialEq)]
pub struct Tables {
    pub muscle_names: Vec<String>,
    pub reserve_names: Vec<String>,
    pub frames: Vec<FrameSummary>,
    pub checkpoints: Vec<u64>,
    pub convergence_threshold: f64,
    /// Label of the reference force ("reference", or e.g. "measured").
    pub reference_label: String,
    /// Empty with fewer than two checkpoints.
    pub verdicts: Vec<MuscleVerdict>,
    /// Every frame of the run (index, time) in frame order, sampled or not
    /// (infeasible, no interior, cut off in a killed run); empty: only the
    /// sampled frames. The wide tables give each frame of it a row, NaN
    /// (counts 0) where there is no summary.
    pub run_frames: Vec<(usize, f64)>,
}

/// One row of a wide table: a run frame and its summary, if it has one.
pub struct Row<'a> {
    pub frame_idx: usize,
    pub time_s: f64,
    pub summary: Option<&'a FrameSummary>,
}

impl Tables {
    /// The rows of the wide tables: every run frame (or, without
    /// `run_frames`, every summarised frame).
    pub fn rows(&self) -> Vec<Row<'_>> {
        if self.run_frames.is_empty() {
            return self
                .frames
                .iter()
                .map(|f| Row {
                    frame_idx: f.frame_idx,
                    time_s: f.time_s,
                    summary: Some(f),
                })
                .collect();
        }
        self.run_frames
            .iter()
            .map(|&(frame_idx, time_s)| Row {
                frame_idx,
                time_s,
                summary: self.frames.iter().find(|f| f.frame_idx == frame_idx),
            })
            .collect()
    }

    /// Whether frames without a summary get NaN rows (a run's frame list is known).
    pub fn fills_missing(&self) -> bool {
        !self.run_frames.is_empty()
    }

    /// Times of the frames, s.
    pub fn times(&self) -> Vec<f64> {
        self.frames.iter().map(|f| f.time_s).collect()
    }

    /// Measured force per frame, N (NaN where absent).
    pub fn measured_n(&self) -> Vec<f64> {
        self.frames
            .iter()
            .map(|f| f.met.as_ref().map_or(f64::NAN, |m| m.measured_n))
            .collect()
    }

    /// Name of the joint Met_close uses (from the first frame with one).
    pub fn met_joint(&self) -> Option<&str> {
        self.frames
            .iter()
            .find_map(|f| f.met.as_ref().map(|m| m.joint.as_str()))
    }

    /// Names of all joints, in first-seen order.
    pub fn joint_names(&self) -> Vec<String> {
        let mut v: Vec<String> = Vec::new();
        for j in self.frames.iter().flat_map(|f| &f.joints) {
            if !v.contains(&j.name) {
                v.push(j.name.clone());
            }
        }
        v
    }

    /// ‖F_j(a_act)‖ per frame of joint `joint`, N (NaN where absent).
    pub fn j_act_n(&self, joint: &str) -> Vec<f64> {
        self.frames
            .iter()
            .map(|f| {
                f.joints
                    .iter()
                    .find(|j| j.name == joint)
                    .map_or(f64::NAN, |j| j.j_act_n)
            })
            .collect()
    }

    /// J_met's ‖F_j‖ per frame, N (NaN where absent).
    pub fn j_met_n(&self) -> Vec<f64> {
        self.frames
            .iter()
            .map(|f| {
                f.met
                    .as_ref()
                    .and_then(|m| m.j_met.as_ref())
                    .map_or(f64::NAN, |j| j.force_n)
            })
            .collect()
    }

    /// RMSE (BW) and R² vs the measured force (Eq 5.5–5.6) of J_act, J_met
    /// and each `supplied` (name, per-frame force in N) trajectory, over the
    /// frames where both are present. Each value is converted to BW with its
    /// frame's body weight.
    pub fn fit_metrics(&self, supplied: &[(String, Vec<f64>)]) -> Vec<(String, FitMetrics)> {
        let bw: Vec<f64> = self.frames.iter().map(|f| f.body_weight_n).collect();
        let to_bw = |v: &[f64]| -> Vec<f64> { v.iter().zip(&bw).map(|(x, b)| x / b).collect() };
        let meas = to_bw(&self.measured_n());
        let mut out = Vec::new();
        if let Some(j) = self.met_joint() {
            out.push(("J_act".to_string(), to_bw(&self.j_act_n(j))));
            out.push(("J_met".to_string(), to_bw(&self.j_met_n())));
        }
        for (name, v) in supplied {
            assert_eq!(v.len(), self.frames.len(), "trajectory '{name}' length");
            out.push((name.clone(), to_bw(v)));
        }
        out.into_iter()
            .map(|(n, p)| (n, fit_metrics(&p, &meas)))
            .collect()
    }
}
