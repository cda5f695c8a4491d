//! What a reducer needs to know about a frame before its first draw
//! ([`FrameContext`]), and the run-wide settings ([`ReduceConfig`]).
//!
//! Everything that fixes a histogram edge or a prefix length lives here, so
//! reducers built from the same context and config on different shards or
//! processes merge exactly.

use crate::inputs::JointMap;

/// Per-frame inputs of the reducers.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameContext {
    /// Frame index (as passed to [`musclespace_samplers::SampleSink::batch`]).
    pub frame_idx: usize,
    /// Frame time, s.
    pub time_s: f64,
    /// Muscles are the first `n_muscles` columns of a draw.
    pub n_muscles: usize,
    /// Columns per draw (muscles then reserves), `≥ n_muscles`.
    pub n_cols: usize,
    /// `n_muscles` names.
    pub muscle_names: Vec<String>,
    /// `n_cols - n_muscles` reserve names (only used in `j_met.csv`).
    pub reserve_names: Vec<String>,
    /// Muscle activations of J_act (Eq 4.3), the centre of the distances.
    pub j_act: Vec<f64>,
    /// LP range `[J_min, J_max]` per muscle (Eq 3.2).
    pub range_min: Vec<f64>,
    /// See `range_min`.
    pub range_max: Vec<f64>,
    /// Allowed box `aL` per muscle (Eq 5.4; `[0, 1]` without a radius).
    pub box_lo: Vec<f64>,
    /// Allowed box `aH` per muscle.
    pub box_hi: Vec<f64>,
    /// Fmax per muscle at this frame, N.
    pub max_force_n: Vec<f64>,
    /// Joints to evaluate; may be empty.
    pub joints: Vec<JointMap>,
    /// Body weight (mass · 9.81), N; the BW unit.
    pub body_weight_n: f64,
    /// Measured contact force magnitude of [`ReduceConfig::met_joint`], N.
    pub measured_force_n: Option<f64>,
}

impl FrameContext {
    /// Checks lengths and finiteness; `cfg` names the Met joint.
    pub fn validate(&self, cfg: &ReduceConfig) -> Result<(), ReduceError> {
        let m = self.n_muscles;
        let bad = |what: String| ReduceError::Context {
            frame_idx: self.frame_idx,
            what,
        };
        if self.n_cols < m {
            return Err(bad(format!("n_cols {} < n_muscles {m}", self.n_cols)));
        }
        let lens = [
            ("muscle_names", self.muscle_names.len(), m),
            ("reserve_names", self.reserve_names.len(), self.n_cols - m),
            ("j_act", self.j_act.len(), m),
            ("range_min", self.range_min.len(), m),
            ("range_max", self.range_max.len(), m),
            ("box_lo", self.box_lo.len(), m),
            ("box_hi", self.box_hi.len(), m),
            ("max_force_n", self.max_force_n.len(), m),
        ];
        for (name, got, want) in lens {
            if got != want {
                return Err(bad(format!("{name} has length {got}, expected {want}")));
            }
        }
        for j in &self.joints {
            if j.g.len() != 3 * m {
                return Err(bad(format!(
                    "joint '{}': G has {} entries, expected 3 × {m}",
                    j.name,
                    j.g.len()
                )));
            }
            if !j.f0.iter().chain(&j.g).all(|v| v.is_finite()) {
                return Err(bad(format!("joint '{}': non-finite f0 or G", j.name)));
            }
        }
        let vecs = [
            &self.j_act,
            &self.range_min,
            &self.range_max,
            &self.box_lo,
            &self.box_hi,
            &self.max_force_n,
        ];
        if !vecs.iter().all(|v| v.iter().all(|x| x.is_finite())) || !self.time_s.is_finite() {
            return Err(bad("non-finite value in a per-muscle vector or time".into()));
        }
        if !(self.body_weight_n.is_finite() && self.body_weight_n > 0.0) {
            return Err(bad(format!("body weight {} N", self.body_weight_n)));
        }
        if let Some(f) = self.measured_force_n {
            if !f.is_finite() {
                return Err(bad(format!("measured force {f} N")));
            }
        }
        if let Some(name) = &cfg.met_joint {
            if !self.joints.is_empty() && !self.joints.iter().any(|j| &j.name == name) {
                return Err(bad(format!("met_joint '{name}' is not among the joints")));
            }
        }
        Ok(())
    }

    /// Index of the joint that Met_close and J_met use: `cfg.met_joint`, or
    /// the first joint; `None` without joints.
    pub fn met_joint_idx(&self, cfg: &ReduceConfig) -> Option<usize> {
        match &cfg.met_joint {
            Some(n) => self.joints.iter().position(|j| &j.name == n),
            None => (!self.joints.is_empty()).then_some(0),
        }
    }

    /// Joint force `f0 + G · (a ∘ Fmax)` of joint `j` for muscle activations
    /// `a` (length `n_muscles`), N. Same arithmetic as the reducers use.
    pub fn joint_force(&self, j: usize, a: &[f64]) -> [f64; 3] {
        joint_force_kernel(&self.joints[j].f0, &self.scaled_g(j), a)
    }

    /// `G ∘ Fmax` (each row scaled by the muscles' Fmax), `3 × n_muscles`.
    pub fn scaled_g(&self, j: usize) -> Vec<f64> {
        let m = self.n_muscles;
        self.joints[j]
            .g
            .iter()
            .enumerate()
            .map(|(k, g)| g * self.max_force_n[k % m])
            .collect()
    }
}

/// `Σ f(x_i, y_i)` in 4 interleaved partial sums (fixed order, so every
/// caller rounds identically), combined as `(s0 + s1) + (s2 + s3)`.
#[inline]
fn lanes4(x: &[f64], y: &[f64], f: impl Fn(f64, f64) -> f64) -> f64 {
    assert_eq!(x.len(), y.len());
    let mut s = [0.0; 4];
    let (xc, yc) = (x.chunks_exact(4), y.chunks_exact(4));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (a, b) in xc.zip(yc) {
        for l in 0..4 {
            s[l] += f(a[l], b[l]);
        }
    }
    for (l, (a, b)) in xr.iter().zip(yr).enumerate() {
        s[l] += f(*a, *b);
    }
    (s[0] + s[1]) + (s[2] + s[3])
}

/// `Σ x_i y_i`.
#[inline]
pub(crate) fn dot4(x: &[f64], y: &[f64]) -> f64 {
    lanes4(x, y, |a, b| a * b)
}

/// `Σ (x_i − y_i)²`, same lane order as [`dot4`].
#[inline]
pub(crate) fn sq_dist4(x: &[f64], y: &[f64]) -> f64 {
    lanes4(x, y, |a, b| (a - b) * (a - b))
}

/// `f0 + GS · a` with `gs = G ∘ Fmax` (`3 × m` row-major).
#[inline]
pub fn joint_force_kernel(f0: &[f64; 3], gs: &[f64], a: &[f64]) -> [f64; 3] {
    let m = a.len();
    assert_eq!(gs.len(), 3 * m);
    [
        f0[0] + dot4(&gs[..m], a),
        f0[1] + dot4(&gs[m..2 * m], a),
        f0[2] + dot4(&gs[2 * m..], a),
    ]
}

/// Fixed edges `0, max/n_bins, …, max` of the distance histogram (Eq 3.5);
/// values `≥ max` go to an overflow bin.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DistanceBins {
    /// Upper edge of the last regular bin (activation units).
    pub max: f64,
    /// Number of regular bins.
    pub n_bins: usize,
}

impl DistanceBins {
    /// Default: `0 .. sqrt(n_muscles) · max_i (aH_i − aL_i)`, 100 bins: no
    /// draw in the box can be farther from J_act than that (J_act is in the
    /// box), so the overflow bin stays empty.
    pub fn default_for(ctx: &FrameContext) -> Self {
        let w = ctx
            .box_lo
            .iter()
            .zip(&ctx.box_hi)
            .map(|(l, h)| h - l)
            .fold(0.0_f64, f64::max);
        let max = (ctx.n_muscles as f64).sqrt() * w;
        DistanceBins {
            max: if max > 0.0 { max } else { 1.0 },
            n_bins: 100,
        }
    }
}

/// Fixed edges of the joint-force histogram in BW: `0 .. max_bw`, `n_bins`
/// bins; values `≥ max_bw` go to an overflow bin.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ForceBins {
    /// Upper edge, BW.
    pub max_bw: f64,
    /// Number of regular bins.
    pub n_bins: usize,
}

impl Default for ForceBins {
    /// 0..10 BW in 0.02 BW bins.
    fn default() -> Self {
        ForceBins {
            max_bw: 10.0,
            n_bins: 500,
        }
    }
}

/// Run-wide reducer settings. Shards that are to be merged must use equal
/// configs (and equal contexts per frame).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReduceConfig {
    /// Distance histogram edges; `None`: [`DistanceBins::default_for`] per frame.
    pub distance_bins: Option<DistanceBins>,
    /// Joint-force histogram edges.
    pub force_bins: ForceBins,
    /// Joint for Met_close / J_met; `None`: the first joint.
    pub met_joint: Option<String>,
    /// Met_close tolerance as a fraction of the reference force (0.05 = 5 %).
    pub met_tolerance: f64,
    /// What the reference force is, for labels ("reference" unless the
    /// config says, e.g., "measured").
    #[serde(default = "default_reference_label")]
    pub reference_label: String,
    /// Chains per frame `C`; checkpoint `N` takes each chain's first
    /// `ceil(N / C)` draws.
    pub n_chains: usize,
    /// Sample-size checkpoints `N` (total draws per frame), ascending.
    pub checkpoints: Vec<u64>,
    /// A muscle is "still changing" if its r_i (Eq 3.4) moved by more than
    /// this from the second-to-last to the last checkpoint at any frame.
    pub convergence_threshold: f64,
}

pub fn default_reference_label() -> String {
    "reference".into()
}

impl ReduceConfig {
    /// Defaults for `n_chains` chains per frame: thesis checkpoints
    /// 1e5, 2e5, 3e5, 1e6; 5 % Met tolerance; threshold 0.01.
    pub fn new(n_chains: usize) -> Self {
        ReduceConfig {
            distance_bins: None,
            force_bins: ForceBins::default(),
            met_joint: None,
            met_tolerance: 0.05,
            reference_label: default_reference_label(),
            n_chains,
            checkpoints: vec![100_000, 200_000, 300_000, 1_000_000],
            convergence_threshold: 0.01,
        }
    }

    /// Checks the settings.
    pub fn validate(&self) -> Result<(), ReduceError> {
        let bad = |s: String| Err(ReduceError::Config(s));
        if self.n_chains == 0 {
            return bad("n_chains must be at least 1".into());
        }
        if self.checkpoints.is_empty() || self.checkpoints.contains(&0) {
            return bad("checkpoints must be non-empty and positive".into());
        }
        if !self.checkpoints.windows(2).all(|w| w[0] < w[1]) {
            return bad("checkpoints must be strictly ascending".into());
        }
        if !(self.met_tolerance.is_finite() && self.met_tolerance >= 0.0) {
            return bad(format!("met_tolerance {} must be ≥ 0", self.met_tolerance));
        }
        if self.reference_label.trim().is_empty() || self.reference_label.contains(['\n', ',', '"'])
        {
            return bad(format!(
                "reference_label '{}' must be a non-empty name without commas, quotes or newlines",
                self.reference_label
            ));
        }
        if !(self.convergence_threshold.is_finite() && self.convergence_threshold >= 0.0) {
            return bad("convergence_threshold must be ≥ 0".into());
        }
        let fb = self.force_bins;
        if !(fb.max_bw.is_finite() && fb.max_bw > 0.0 && fb.n_bins > 0) {
            return bad(format!(
                "force_bins {fb:?} must have max_bw > 0 and n_bins > 0"
            ));
        }
        if let Some(db) = self.distance_bins {
            if !(db.max.is_finite() && db.max > 0.0 && db.n_bins > 0) {
                return bad(format!(
                    "distance_bins {db:?} must have max > 0 and n_bins > 0"
                ));
            }
        }
        Ok(())
    }

    /// Per-chain prefix length of each checkpoint: `ceil(N / C)`.
    pub fn prefix_per_chain(&self) -> Vec<u64> {
        let c = self.n_chains as u64;
        self.checkpoints.iter().map(|n| n.div_ceil(c)).collect()
    }
}

/// Bad reducer input (config or per-frame context).
#[derive(Debug, thiserror::Error)]
pub enum ReduceError {
    #[error("reduce config: {0}")]
    Config(String),
    #[error("frame {frame_idx}: reducer context: {what}")]
    Context { frame_idx: usize, what: String },
}
