//! The config's schema: one serde struct per table (unknown keys refused),
//! its defaults, and the limits the validation holds keys to.

use super::*;
use serde::Deserialize;
use std::path::PathBuf;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Config format version; absent means the current one.
    #[serde(default = "schema_version")]
    pub schema_version: u32,
    pub inputs: InputsConfig,
    #[serde(default)]
    pub frames: FramesConfig,
    #[serde(default)]
    pub problem: ProblemConfig,
    #[serde(default)]
    pub actuators: ActuatorsConfig,
    #[serde(default)]
    pub residuals: ResidualsConfig,
    #[serde(default)]
    pub solver: SolverConfig,
    pub sampling: Option<SamplingConfig>,
    pub joint_load: Option<JointLoadConfig>,
    #[serde(default)]
    pub reduce: ReduceTomlConfig,
    #[serde(default)]
    pub output: OutputConfig,
}

fn schema_version() -> u32 {
    SCHEMA_VERSION
}

/// Reductions of the samples (online during `run`, or `musclespace reduce`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReduceTomlConfig {
    /// Joints whose contact force is reduced (default: every joint of the
    /// inputs' reaction maps that a selected muscle crosses).
    pub joints: Option<Vec<String>>,
    /// Measured joint force for Met_close, J_met, RMSE/R².
    pub measured: Option<PathBuf>,
    pub measured_unit: crate::inputs::measured::ForceUnit,
    /// Joint the measured force belongs to (default: the first reduced joint).
    pub met_joint: Option<String>,
    pub met_tolerance: f64,
    /// Label of the reference force in tables and plots; "measured" only
    /// when it is measured data (default "reference").
    pub reference_label: String,
    /// Sample sizes N for the convergence table (prefixes of the run).
    pub checkpoints: Option<Vec<u64>>,
    pub convergence_threshold: f64,
    /// Joint-force histogram: upper edge (BW) and bins, fixed before sampling.
    pub force_max_bw: f64,
    pub force_bins: usize,
}

impl Default for ReduceTomlConfig {
    fn default() -> Self {
        ReduceTomlConfig {
            joints: None,
            measured: None,
            measured_unit: newton(),
            met_joint: None,
            met_tolerance: 0.05,
            reference_label: crate::reducers::default_reference_label(),
            checkpoints: None,
            convergence_threshold: 0.01,
            force_max_bw: 10.0,
            force_bins: 500,
        }
    }
}

/// What `run` stores.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// Write `samples.mcap`; false: reductions only (online).
    pub store_samples: bool,
    pub precision: crate::stream::Precision,
    /// Memory a run may plan to use, MiB (default: what the machine has
    /// available); a run whose plan is larger is refused before it starts.
    pub max_memory_mib: Option<f64>,
    /// `run` renders the PNG plots of `reduced/` (false: tables only; the
    /// plots are most of a small run's fixed cost).
    pub plots: bool,
}

impl Default for OutputConfig {
    fn default() -> Self {
        OutputConfig {
            store_samples: true,
            precision: Default::default(),
            max_memory_mib: None,
            plots: true,
        }
    }
}

fn yes() -> bool {
    true
}

/// Where the inputs come from: exactly one of `[inputs]`'s kinds.
#[derive(Debug, Clone, Copy)]
pub enum InputSource<'a> {
    Builtin(&'a str),
    Bundle(&'a Path),
    OpenSim {
        model: &'a Path,
        inverse_dynamics: &'a Path,
        moment_arms: &'a Path,
        kinematics: Option<&'a Path>,
    },
}

impl InputsConfig {
    /// The one source the table names (None when it names none or several,
    /// or an OpenSim model without its result files; `validate` says which).
    pub fn source(&self) -> Option<InputSource<'_>> {
        match (&self.builtin, &self.bundle, &self.model) {
            (Some(b), None, None) => Some(InputSource::Builtin(b)),
            (None, Some(d), None) => Some(InputSource::Bundle(d)),
            (None, None, Some(m)) => Some(InputSource::OpenSim {
                model: m,
                inverse_dynamics: self.inverse_dynamics.as_deref()?,
                moment_arms: self.moment_arms.as_deref()?,
                kinematics: self.kinematics.as_deref(),
            }),
            _ => None,
        }
    }
}

/// Joint-load solutions (J_Fj, J_Fmatch) and contact forces.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLoadConfig {
    /// Joints whose load J_Fj minimises (names of the input's reaction maps).
    pub joints: Vec<String>,
    /// Joints whose contact force is reported (default: `joints`).
    pub report: Option<Vec<String>>,
    /// Measured joint force (CSV `time,force` or .sto) for J_Fmatch.
    pub measured: Option<PathBuf>,
    #[serde(default = "newton")]
    pub measured_unit: crate::inputs::measured::ForceUnit,
    /// The joint the measured force belongs to.
    pub match_joint: Option<String>,
}

fn newton() -> crate::inputs::measured::ForceUnit {
    crate::inputs::measured::ForceUnit::Newton
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputsConfig {
    /// Name of a built-in example (`gait10dof18musc_walk`).
    pub builtin: Option<String>,
    /// A bundle directory (meta.json + .npy).
    pub bundle: Option<PathBuf>,
    /// OpenSim files: model, inverse dynamics, MuscleAnalysis folder.
    pub model: Option<PathBuf>,
    pub inverse_dynamics: Option<PathBuf>,
    pub moment_arms: Option<PathBuf>,
    /// IK coordinates (.mot), for coupler constraints with nonlinear functions.
    pub kinematics: Option<PathBuf>,
    /// Overrides the body mass from the bundle (kg).
    pub body_mass_kg: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FramesConfig {
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
    pub stride: usize,
}

impl Default for FramesConfig {
    fn default() -> Self {
        FramesConfig {
            start_s: None,
            end_s: None,
            stride: 1,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProblemConfig {
    pub muscles: Vec<String>,
    pub exclude: Vec<String>,
    pub coordinates: Option<Vec<String>>,
    pub crossing_threshold_m: f64,
}

impl Default for ProblemConfig {
    fn default() -> Self {
        ProblemConfig {
            muscles: vec!["*".into()],
            exclude: Vec::new(),
            coordinates: None,
            crossing_threshold_m: 1e-5,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReserveMode {
    Model,
    None,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorsConfig {
    #[serde(deserialize_with = "optional_pair")]
    pub muscle_bounds: Option<[f64; 2]>,
    pub reserves: ReserveMode,
    pub reserve_optimal_force: Option<f64>,
    #[serde(deserialize_with = "pair")]
    pub reserve_control_bounds: [f64; 2],
}

/// `[lo, hi]`: exactly two numbers (serde's fixed arrays ignore extra ones).
fn pair<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    let v = Vec::<f64>::deserialize(d)?;
    <[f64; 2]>::try_from(v.as_slice()).map_err(|_| {
        serde::de::Error::custom(format!(
            "expected [lo, hi], two numbers; got {} of them",
            v.len()
        ))
    })
}

fn optional_pair<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<[f64; 2]>, D::Error> {
    pair(d).map(Some)
}

impl Default for ActuatorsConfig {
    fn default() -> Self {
        ActuatorsConfig {
            muscle_bounds: None,
            reserves: ReserveMode::Model,
            reserve_optimal_force: None,
            reserve_control_bounds: [-1.0, 1.0],
        }
    }
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResidualsConfig {
    pub optimal_force: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverConfig {
    pub tolerance: f64,
    pub max_iterations: u32,
}

impl Default for SolverConfig {
    fn default() -> Self {
        SolverConfig {
            tolerance: 1e-10,
            max_iterations: 200,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum WalkKind {
    RandomWalk,
    HitAndRun,
    CoordinateHitAndRun,
    /// Billiard walk, accelerated form (reflections with columns of N Nᵀ).
    Billiard,
    /// Exact HMC of the tilted target (`sampling.tilt` > 0 only).
    ExactHmc,
    /// The default: per frame, the walk this engine measures fastest for
    /// its dimension ([`WalkKind::resolve`]).
    #[default]
    Auto,
}

impl WalkKind {
    /// The walk `auto` runs at null-space dimension `d`. From `cargo bench
    /// -p musclespace-samplers --bench ess` (min-ESS per CPU-second): the
    /// billiard walk leads coordinate hit-and-run 5× at d = 38, 10-12× at
    /// d = 79 and 45× at d = 270, in the full box and with a radius; at
    /// d = 1 coordinate hit-and-run draws the segment exactly (independent
    /// uniform draws, one per step), which no walk beats.
    /// The config spelling (`walk = "..."`), also written per frame to
    /// `diagnostics.csv`.
    pub fn name(self) -> &'static str {
        match self {
            WalkKind::RandomWalk => "random-walk",
            WalkKind::HitAndRun => "hit-and-run",
            WalkKind::CoordinateHitAndRun => "coordinate-hit-and-run",
            WalkKind::Billiard => "billiard",
            WalkKind::ExactHmc => "exact-hmc",
            WalkKind::Auto => "auto",
        }
    }

    pub fn resolve(self, d: usize) -> WalkKind {
        match self {
            WalkKind::Auto if d <= 1 => WalkKind::CoordinateHitAndRun,
            WalkKind::Auto => WalkKind::Billiard,
            w => w,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartKind {
    /// Each chain its own over-dispersed point along a random chord through
    /// the Chebyshev centre (the default: split-R̂ can then see a short run).
    Dispersed,
    /// The Chebyshev centre of the polytope (deepest interior point); all chains.
    Chebyshev,
    /// J_act pulled `start_fraction` of the way toward the Chebyshev centre.
    TowardChebyshev,
    /// Thesis comparison mode: J_act nudged inward by `start_nudge`.
    Metabolica,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplingConfig {
    #[serde(default)]
    pub walk: WalkKind,
    #[serde(default = "samples_per_frame")]
    pub samples_per_frame: u64,
    #[serde(default = "chains")]
    pub chains_per_frame: u32,
    /// Steps per kept draw; absent: one sweep, d steps (d = the frame's
    /// null-space dimension).
    pub thin: Option<u64>,
    /// Steps discarded first; absent: [`BURN_IN_SWEEPS`] sweeps, d steps
    /// each (billiard: [`BILLIARD_BURN_IN_PER_DIM`]·d trajectories).
    pub burn_in: Option<u64>,
    pub seed: u64,
    pub radius: Option<f64>,
    pub threads: Option<usize>,
    pub step_size: Option<f64>,
    #[serde(default = "target_acceptance")]
    pub target_acceptance: f64,
    #[serde(default = "start_kind")]
    pub start: StartKind,
    #[serde(default = "start_fraction")]
    pub start_fraction: f64,
    #[serde(default = "start_nudge")]
    pub start_nudge: f64,
    /// Coordinate hit-and-run: directions on the burn-in covariance's
    /// principal axes (default on: strongly coupled muscles, e.g. the
    /// adductors, mix several times faster; the target stays uniform).
    #[serde(default = "yes")]
    pub rounding: bool,
    /// Sample each frame in rounds until these targets are met
    /// (`samples_per_frame` is then the cap); absent: a fixed draw count.
    pub stop: Option<StopRule>,
    /// The tilted target: `tilt = β` is `∝ exp(−β J)` (J the
    /// static-optimization objective); `tilt = { effort = β, joint_load =
    /// { knee_r = γ } }` adds `γ (‖F_knee_r‖/BW)²` to the exponent's −β J
    /// ([`TiltConfig`]). Absent or all weights 0: uniform.
    pub tilt: Option<TiltConfig>,
    /// Start each chain in a frame from its last draw in the frame before,
    /// within segments of frames ([`WarmStartConfig`]); absent: every frame
    /// starts cold.
    pub warm_start: Option<WarmStartConfig>,
}

/// `sampling.tilt`: the weights of the target `∝ exp(−β J(a) − Σ_j γ_j
/// (‖F_j(a)‖/BW)²)`, F_j the reaction force of joint j (all three
/// components, from the inputs' reaction maps) and BW the body weight.
/// Both terms are quadratic in a, so exact HMC and coordinate hit-and-run
/// sample it exactly.
#[derive(Debug, Clone, PartialEq)]
pub enum TiltConfig {
    /// `tilt = β`: the effort term alone.
    Effort(f64),
    /// `tilt = { effort = β, joint_load = { joint = γ, ... } }`.
    Terms(TiltTerms),
}

#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TiltTerms {
    /// β of the effort term; default 0.
    #[serde(default)]
    pub effort: f64,
    /// γ per joint (names of the inputs' reaction maps).
    #[serde(default)]
    pub joint_load: std::collections::BTreeMap<String, f64>,
}

impl TiltConfig {
    /// β of the effort term.
    pub fn effort(&self) -> f64 {
        match self {
            TiltConfig::Effort(b) => *b,
            TiltConfig::Terms(t) => t.effort,
        }
    }
    /// (joint, γ) of the joint-load terms, in name order.
    pub fn joint_load(&self) -> Vec<(&str, f64)> {
        match self {
            TiltConfig::Effort(_) => Vec::new(),
            TiltConfig::Terms(t) => t.joint_load.iter().map(|(k, v)| (k.as_str(), *v)).collect(),
        }
    }
    /// The same terms with β replaced.
    pub fn with_effort(&self, beta: f64) -> TiltConfig {
        match self {
            TiltConfig::Effort(_) => TiltConfig::Effort(beta),
            TiltConfig::Terms(t) => TiltConfig::Terms(TiltTerms {
                effort: beta,
                ..t.clone()
            }),
        }
    }
}

impl<'de> Deserialize<'de> for TiltConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = TiltConfig;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number (the effort weight β) or a table { effort = β, joint_load = { joint = γ } }")
            }
            fn visit_f64<E>(self, v: f64) -> Result<TiltConfig, E> {
                Ok(TiltConfig::Effort(v))
            }
            fn visit_i64<E>(self, v: i64) -> Result<TiltConfig, E> {
                Ok(TiltConfig::Effort(v as f64))
            }
            fn visit_u64<E>(self, v: u64) -> Result<TiltConfig, E> {
                Ok(TiltConfig::Effort(v as f64))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                map: A,
            ) -> Result<TiltConfig, A::Error> {
                TiltTerms::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                    .map(TiltConfig::Terms)
            }
        }
        d.deserialize_any(V)
    }
}

/// `[sampling] warm_start`: the run's frames (positions in the config's
/// frame list) are cut into segments of `segment_frames`; a segment's first
/// frame starts cold, every later frame starts chain c from chain c's last
/// draw in the frame before, carried to the new bounds (its relative place
/// in each muscle's box), moved onto the new polytope (alternating
/// projections) and pulled toward its Chebyshev centre by `margin`, with
/// the shorter `burn_in`. A frame after a skipped one starts cold, and so
/// does a chain whose point the projections leave more than twice as far
/// from the centre as the new boundary ([`WARM_FALLBACK_LAMBDA`]).
/// Segments depend on the config only, so draws do not depend on threads
/// or shards (campaign shards hold whole segments).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WarmStartConfig {
    /// Frames per segment; default [`DEFAULT_WARM_SEGMENT_FRAMES`].
    pub segment_frames: Option<usize>,
    /// Burn-in steps of a warm frame; default [`WARM_BURN_IN_SWEEPS`] sweeps
    /// of d steps (billiard, exact HMC: [`BILLIARD_WARM_BURN_IN_PER_DIM`]·d
    /// trajectories; coordinate hit-and-run with rounding: the cold
    /// burn-in).
    pub burn_in: Option<u64>,
    /// Fraction of the way to the Chebyshev centre a warm start is pulled;
    /// default [`DEFAULT_WARM_MARGIN`].
    pub margin: Option<f64>,
}

/// Default `sampling.warm_start.segment_frames`.
pub const DEFAULT_WARM_SEGMENT_FRAMES: usize = 10;
/// Default warm burn-in, sweeps of d steps (results/warm_start), of the
/// walks without a rounding to estimate. Coordinate hit-and-run with
/// rounding keeps [`BURN_IN_SWEEPS`]: its rounding needs them (from a short
/// burn-in it costs more ESS than it gains, and axes carried from the frame
/// before go stale: measured on gait2392 and Rajagopal's leg).
pub const WARM_BURN_IN_SWEEPS: u64 = 100;
/// Default warm billiard / exact-HMC burn-in, trajectories per dimension.
pub const BILLIARD_WARM_BURN_IN_PER_DIM: u64 = 2;
/// Default `sampling.warm_start.margin`.
pub const DEFAULT_WARM_MARGIN: f64 = 0.01;
/// A warm start whose `λ_max` (how far toward the projected previous point
/// the new polytope reaches, 1 = all the way) is below this starts cold:
/// the polytope jumped further than the projections could follow.
pub const WARM_FALLBACK_LAMBDA: f64 = 0.5;

/// `[sampling] stop`: convergence targets of a frame, over every actuator.
/// The frame runs in rounds of fixed totals (`first_round` draws, then
/// doubling, capped at `samples_per_frame`); after each round its chains'
/// diagnostics are checked, and it stops at the first round where every set
/// target holds. The rounds depend only on the config, so the draws and
/// the stopping points are the same for any thread count or shard split.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StopRule {
    /// Minimum bulk ESS (thinned copies, as in `diagnostics.csv`).
    pub ess_bulk: Option<f64>,
    /// Minimum tail ESS.
    pub ess_tail: Option<f64>,
    /// Maximum rank-normalised split-R̂.
    pub rhat: Option<f64>,
    /// Largest change of any muscle's range ratio r_i (sampled width over
    /// the LP width) since the previous round.
    pub r_change: Option<f64>,
    /// Draws per frame (all chains) of the first round; default
    /// [`STOP_FIRST_ROUND`], at least one per chain.
    pub first_round: Option<u64>,
}

/// Default `sampling.stop.first_round`: draws per frame of the first round.
pub const STOP_FIRST_ROUND: u64 = 1000;

impl StopRule {
    /// Cumulative draws per frame after each round: `first_round`, doubling,
    /// the last one `cap`.
    pub fn schedule(&self, cap: u64, chains: u32) -> Vec<u64> {
        let first = self
            .first_round
            .unwrap_or(STOP_FIRST_ROUND)
            .max(chains as u64)
            .min(cap);
        let mut v = vec![first];
        while *v.last().expect("non-empty") < cap {
            let next = v.last().expect("non-empty").saturating_mul(2).min(cap);
            v.push(next);
        }
        v
    }
}

/// Largest `sampling.chains_per_frame` accepted (each chain keeps its own
/// state and diagnostics copy in memory).
pub const MAX_CHAINS_PER_FRAME: u32 = 4096;

/// Default burn-in, in sweeps of d steps.
pub const BURN_IN_SWEEPS: u64 = 1000;

/// Default billiard burn-in, in trajectories per null-space dimension. One
/// trajectory (mean length: twice the diameter estimate) decorrelates about as
/// much as d to 4·d coordinate sweeps (`cargo bench -p
/// musclespace-samplers --bench ess`: 0.17-0.25 ESS per draw at d = 38-270,
/// against 0.01-0.06 per coordinate sweep), so 20·d trajectories
/// outlast the 1000 sweeps of the other walks.
pub const BILLIARD_BURN_IN_PER_DIM: u64 = 20;

/// The walk `auto` runs for a tilted target: exact HMC (measured on the
/// built-in example, see the README's `sampling.tilt`).
pub const TILTED_AUTO: WalkKind = WalkKind::ExactHmc;

/// Joint-force histogram bins at most: 1e-4 BW wide over the default
/// 10 BW, far finer than any force is known; each frame and joint holds
/// its bins per chain, so 1e8 would fill a node's memory.
pub const MAX_FORCE_BINS: usize = 100_000;

/// Steps a frame's chains may take at most (`samples_per_frame · thin +
/// burn_in`): at a microsecond per step, days per frame; a larger value is
/// a typo, and would run forever after writing the solve outputs.
pub const MAX_CHAIN_STEPS: u64 = 1_000_000_000_000;

/// Worker threads at most (`--threads`, `sampling.threads`, the Python
/// package's `threads=`): far above any node's cores, and it keeps a typo
/// such as 10**6 from spawning a million OS threads.
pub const MAX_THREADS: usize = 1024;

/// No human weighs more (the heaviest recorded, 635 kg); above it the
/// value is in the wrong unit or a typo, and BW-scaled outputs would be 0.
pub const MAX_BODY_MASS_KG: f64 = 700.0;

/// Draws per chain below which split-R̂ and ESS are not defined (two halves
/// of at least two draws each): such a frame is never converged.
pub const MIN_CHAIN_DRAWS: u64 = 4;

/// Draws per frame when `sampling.samples_per_frame` is absent.
pub const DEFAULT_SAMPLES_PER_FRAME: u64 = 20_000;
/// `sampling.walk` when absent (campaign files name walks as text).
pub const DEFAULT_WALK: &str = "auto";

fn samples_per_frame() -> u64 {
    DEFAULT_SAMPLES_PER_FRAME
}
fn chains() -> u32 {
    4
}
fn target_acceptance() -> f64 {
    0.25
}
fn start_kind() -> StartKind {
    StartKind::Dispersed
}
fn start_fraction() -> f64 {
    0.5
}
fn start_nudge() -> f64 {
    1e-3
}
