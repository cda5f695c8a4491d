//! The TOML run configuration. Unknown keys are rejected and every error names
//! the key path (`problem.muscles[2]`). Relative paths resolve against the
//! config file's folder. `configs/default.toml` is the commented reference,
//! embedded and printed by `musclespace config template`.

use serde::Deserialize;
use std::path::{Path, PathBuf};

pub const TEMPLATE: &str = include_str!("../../configs/default.toml");
pub const SCHEMA_VERSION: u32 = 1;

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
#[serde(deny_unknown_fields)]
pub struct ReduceTomlConfig {
    /// Joints whose contact force is reduced (default: every joint of the
    /// inputs' reaction maps that a selected muscle crosses).
    pub joints: Option<Vec<String>>,
    /// Measured joint force for Met_close, J_met, RMSE/R².
    pub measured: Option<PathBuf>,
    #[serde(default = "newton")]
    pub measured_unit: crate::inputs::measured::ForceUnit,
    /// Joint the measured force belongs to (default: the first reduced joint).
    pub met_joint: Option<String>,
    #[serde(default = "met_tolerance")]
    pub met_tolerance: f64,
    /// Label of the reference force in tables and plots; "measured" only
    /// when it is measured data (default "reference").
    #[serde(default = "crate::reducers::default_reference_label")]
    pub reference_label: String,
    /// Sample sizes N for the convergence table (prefixes of the run).
    pub checkpoints: Option<Vec<u64>>,
    #[serde(default = "convergence_threshold")]
    pub convergence_threshold: f64,
    /// Joint-force histogram: upper edge (BW) and bins, fixed before sampling.
    #[serde(default = "force_max_bw")]
    pub force_max_bw: f64,
    #[serde(default = "force_bins")]
    pub force_bins: usize,
}

impl Default for ReduceTomlConfig {
    fn default() -> Self {
        ReduceTomlConfig {
            joints: None,
            measured: None,
            measured_unit: newton(),
            met_joint: None,
            met_tolerance: met_tolerance(),
            reference_label: crate::reducers::default_reference_label(),
            checkpoints: None,
            convergence_threshold: convergence_threshold(),
            force_max_bw: force_max_bw(),
            force_bins: force_bins(),
        }
    }
}

fn met_tolerance() -> f64 {
    0.05
}
fn convergence_threshold() -> f64 {
    0.01
}
fn force_max_bw() -> f64 {
    10.0
}
fn force_bins() -> usize {
    500
}

/// What `run` stores.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// Write `samples.mcap`; false: reductions only (online).
    #[serde(default = "yes")]
    pub store_samples: bool,
    #[serde(default)]
    pub precision: crate::stream::Precision,
    /// Memory a run may plan to use, MiB (default: what the machine has
    /// available); a run whose plan is larger is refused before it starts.
    pub max_memory_mib: Option<f64>,
    /// `run` renders the PNG plots of `reduced/` (false: tables only; the
    /// plots are most of a small run's fixed cost).
    #[serde(default = "yes")]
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
#[serde(deny_unknown_fields)]
pub struct FramesConfig {
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
    #[serde(default = "one")]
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

fn one() -> usize {
    1
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemConfig {
    #[serde(default = "all_glob")]
    pub muscles: Vec<String>,
    #[serde(default)]
    pub exclude: Vec<String>,
    pub coordinates: Option<Vec<String>>,
    #[serde(default = "crossing")]
    pub crossing_threshold_m: f64,
}

impl Default for ProblemConfig {
    fn default() -> Self {
        ProblemConfig {
            muscles: all_glob(),
            exclude: Vec::new(),
            coordinates: None,
            crossing_threshold_m: crossing(),
        }
    }
}

fn all_glob() -> Vec<String> {
    vec!["*".into()]
}
fn crossing() -> f64 {
    1e-5
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReserveMode {
    Model,
    None,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorsConfig {
    #[serde(default, deserialize_with = "optional_pair")]
    pub muscle_bounds: Option<[f64; 2]>,
    #[serde(default = "reserve_model")]
    pub reserves: ReserveMode,
    pub reserve_optimal_force: Option<f64>,
    #[serde(default = "reserve_bounds", deserialize_with = "pair")]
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
            reserves: reserve_model(),
            reserve_optimal_force: None,
            reserve_control_bounds: reserve_bounds(),
        }
    }
}

fn reserve_model() -> ReserveMode {
    ReserveMode::Model
}
fn reserve_bounds() -> [f64; 2] {
    [-1.0, 1.0]
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResidualsConfig {
    pub optimal_force: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolverConfig {
    #[serde(default = "tol")]
    pub tolerance: f64,
    #[serde(default = "max_iter")]
    pub max_iterations: u32,
}

impl Default for SolverConfig {
    fn default() -> Self {
        SolverConfig {
            tolerance: tol(),
            max_iterations: max_iter(),
        }
    }
}

fn tol() -> f64 {
    1e-10
}
fn max_iter() -> u32 {
    200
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

/// Deserialises TOML with unknown keys rejected; errors name the key path.
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    path: &Path,
) -> Result<T, ConfigError> {
    let de = toml::de::Deserializer::parse(text).map_err(|e| {
        // Line and column (1-based) of the error's span, when it has one.
        let at = e.span().map_or(String::new(), |s| {
            let before = &text[..s.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
            format!(" at line {line}, column {col}")
        });
        ConfigError::Invalid {
            path: path.to_path_buf(),
            msg: format!("TOML syntax{at}: {}", e.message()),
        }
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        ConfigError::Key {
            path: path.to_path_buf(),
            key: if key == "." {
                "(top level)".into()
            } else {
                key
            },
            msg: e.into_inner().message().to_string(),
        }
    })
}

pub use crate::error::ConfigError;

mod overrides;
pub use overrides::Overrides;

/// A parsed config plus the folder its relative paths resolve against.
#[derive(Debug, Clone)]
pub struct LoadedConfig {
    pub config: Config,
    /// The config text as read (stored with the samples).
    pub text: String,
    pub path: PathBuf,
    pub base_dir: PathBuf,
}

impl LoadedConfig {
    pub fn load(path: &Path) -> Result<LoadedConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|err| ConfigError::Io {
            path: path.to_path_buf(),
            err,
        })?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::from_str(&text, path, &base)
    }

    pub fn from_str(text: &str, path: &Path, base_dir: &Path) -> Result<LoadedConfig, ConfigError> {
        let config: Config = parse_toml(text, path)?;
        let lc = LoadedConfig {
            config,
            text: text.to_string(),
            path: path.to_path_buf(),
            base_dir: base_dir.to_path_buf(),
        };
        lc.validate()?;
        Ok(lc)
    }

    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }

    /// Every numeric key against its valid range (exit 2, key and range named).
    fn out_of_range(&self, k: &str, v: String, range: &str) -> ConfigError {
        self.key_error(k, format!("{v} is outside its valid range: {range}"))
    }

    fn check_positive(&self, k: &str, v: Option<f64>) -> Result<(), ConfigError> {
        match v {
            Some(x) if !(x.is_finite() && x > 0.0) => {
                Err(self.out_of_range(k, x.to_string(), "a finite number > 0"))
            }
            _ => Ok(()),
        }
    }

    fn check_non_negative(&self, k: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(self.out_of_range(k, v.to_string(), "a finite number >= 0"))
        }
    }

    /// Every numeric key's valid range (the key and the range in the message).
    fn validate_ranges(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let bad = |k: &str, v: String, range: &str| self.out_of_range(k, v, range);
        let positive = |k: &str, v: Option<f64>| self.check_positive(k, v);
        let non_negative = |k: &str, v: f64| self.check_non_negative(k, v);
        positive("inputs.body_mass_kg", c.inputs.body_mass_kg)?;
        if let Some(kg) = c.inputs.body_mass_kg.filter(|&kg| kg > MAX_BODY_MASS_KG) {
            return Err(bad(
                "inputs.body_mass_kg",
                kg.to_string(),
                &format!("a body mass in kg, at most {MAX_BODY_MASS_KG}"),
            ));
        }
        positive("output.max_memory_mib", c.output.max_memory_mib)?;
        if c.problem.muscles.is_empty() {
            return Err(self.key_error(
                "problem.muscles",
                "is empty: list name patterns, or leave it out for every muscle (\"*\")".into(),
            ));
        }
        if let Some(cs) = &c.problem.coordinates {
            if cs.is_empty() {
                return Err(self.key_error(
                    "problem.coordinates",
                    "is empty: list coordinates, or leave it out for every muscle-driven one"
                        .into(),
                ));
            }
            for (i, a) in cs.iter().enumerate() {
                if let Some(j) = cs[..i].iter().position(|b| b == a) {
                    return Err(self.key_error(
                        &format!("problem.coordinates[{i}]"),
                        format!("'{a}' is listed twice (entries {j} and {i})"),
                    ));
                }
            }
        }
        for (k, v) in [
            ("frames.start_s", c.frames.start_s),
            ("frames.end_s", c.frames.end_s),
        ] {
            if v.is_some_and(|x| !x.is_finite()) {
                return Err(bad(k, format!("{v:?}"), "a finite time in s"));
            }
        }
        non_negative(
            "problem.crossing_threshold_m",
            c.problem.crossing_threshold_m,
        )?;
        positive(
            "actuators.reserve_optimal_force",
            c.actuators.reserve_optimal_force,
        )?;
        positive("residuals.optimal_force", c.residuals.optimal_force)?;
        let tol = c.solver.tolerance;
        if !(tol.is_finite() && tol > 0.0 && tol < 1.0) {
            return Err(bad(
                "solver.tolerance",
                tol.to_string(),
                "0 < tolerance < 1",
            ));
        }
        if c.solver.max_iterations == 0 {
            return Err(bad("solver.max_iterations", "0".into(), "at least 1"));
        }
        self.validate_reduce_ranges()?;
        self.validate_sampling_ranges()
    }

    fn validate_reduce_ranges(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let bad = |k: &str, v: String, range: &str| self.out_of_range(k, v, range);
        let positive = |k: &str, v: Option<f64>| self.check_positive(k, v);
        let non_negative = |k: &str, v: f64| self.check_non_negative(k, v);
        let r = &c.reduce;
        non_negative("reduce.met_tolerance", r.met_tolerance)?;
        non_negative("reduce.convergence_threshold", r.convergence_threshold)?;
        positive("reduce.force_max_bw", Some(r.force_max_bw))?;
        if r.force_bins == 0 || r.force_bins > MAX_FORCE_BINS {
            return Err(bad(
                "reduce.force_bins",
                r.force_bins.to_string(),
                &format!("1..={MAX_FORCE_BINS}"),
            ));
        }
        if let Some(cp) = &r.checkpoints {
            if cp.is_empty() || cp.contains(&0) || !cp.windows(2).all(|w| w[0] < w[1]) {
                return Err(bad(
                    "reduce.checkpoints",
                    format!("{cp:?}"),
                    "a non-empty, strictly ascending list of sample sizes >= 1",
                ));
            }
        }
        if r.reference_label.trim().is_empty() || r.reference_label.contains([',', '"', '\n']) {
            return Err(bad(
                "reduce.reference_label",
                format!("{:?}", r.reference_label),
                "a non-empty name without commas, quotes or newlines",
            ));
        }
        Ok(())
    }

    fn validate_sampling_ranges(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let bad = |k: &str, v: String, range: &str| self.out_of_range(k, v, range);
        let positive = |k: &str, v: Option<f64>| self.check_positive(k, v);
        if let Some(s) = &c.sampling {
            positive("sampling.step_size", s.step_size)?;
            let ta = s.target_acceptance;
            if !(ta > 0.0 && ta < 1.0) {
                return Err(bad(
                    "sampling.target_acceptance",
                    ta.to_string(),
                    "0 < target_acceptance < 1",
                ));
            }
            positive("sampling.start_nudge", Some(s.start_nudge))?;
            if let Some(stop) = &s.stop {
                self.validate_stop(stop)?;
            }
            if let Some(w) = &s.warm_start {
                self.validate_warm(s, w)?;
            }
            if let Some(t) = &s.tilt {
                self.validate_tilt(s, t)?;
            }
            if s.walk == WalkKind::ExactHmc && !s.tilted() {
                return Err(self.key_error(
                    "sampling.walk",
                    "\"exact-hmc\" samples a tilted target only: set sampling.tilt > 0, or another walk".into(),
                ));
            }
            if s.chains_per_frame > MAX_CHAINS_PER_FRAME {
                return Err(bad(
                    "sampling.chains_per_frame",
                    s.chains_per_frame.to_string(),
                    &format!("1..={MAX_CHAINS_PER_FRAME}"),
                ));
            }
            if let Some([lo, hi]) = c.actuators.muscle_bounds {
                if lo == hi {
                    return Err(bad(
                        "actuators.muscle_bounds",
                        format!("[{lo}, {hi}]"),
                        "lo < hi when sampling (equal bounds leave no interior)",
                    ));
                }
            }
        }
        Ok(())
    }

    /// Every weight finite and ≥ 0, a walk with an exact tilted kernel,
    /// exact HMC only with an effort term (its P must be definite).
    fn validate_tilt(&self, s: &SamplingConfig, t: &TiltConfig) -> Result<(), ConfigError> {
        let bad = |k: &str, v: f64| self.out_of_range(k, v.to_string(), "a finite number >= 0");
        let effort_key = match t {
            TiltConfig::Effort(_) => "sampling.tilt",
            TiltConfig::Terms(_) => "sampling.tilt.effort",
        };
        let b = t.effort();
        if !(b.is_finite() && b >= 0.0) {
            return Err(bad(effort_key, b));
        }
        for (j, g) in t.joint_load() {
            if !(g.is_finite() && g >= 0.0) {
                return Err(bad(&format!("sampling.tilt.joint_load.{j}"), g));
            }
        }
        let exact = matches!(
            s.walk,
            WalkKind::Auto | WalkKind::CoordinateHitAndRun | WalkKind::ExactHmc
        );
        if s.tilted() && !exact {
            return Err(self.key_error(
                "sampling.tilt",
                format!(
                    "is sampled by exact HMC or coordinate hit-and-run only (the walks with an exact tilted kernel), not walk = \"{}\"; set walk = \"auto\", \"exact-hmc\" or \"coordinate-hit-and-run\"",
                    s.walk.name()
                ),
            ));
        }
        if s.walk == WalkKind::ExactHmc && s.beta().is_none() && s.tilted() {
            return Err(self.key_error(
                effort_key,
                "\"exact-hmc\" needs an effort weight > 0: a joint-load term alone is only semidefinite in the activations (set walk = \"coordinate-hit-and-run\" or \"auto\")".into(),
            ));
        }
        Ok(())
    }

    fn validate_warm(&self, s: &SamplingConfig, w: &WarmStartConfig) -> Result<(), ConfigError> {
        let bad = |k: &str, v: String, range: &str| {
            Err(self.out_of_range(&format!("sampling.warm_start.{k}"), v, range))
        };
        if w.segment_frames == Some(0) {
            return bad("segment_frames", "0".into(), "at least 1");
        }
        if let Some(m) = w.margin.filter(|m| !(*m > 0.0 && *m < 1.0)) {
            return bad("margin", m.to_string(), "0 < margin < 1");
        }
        if let (Some(wb), Some(b)) = (w.burn_in, s.burn_in) {
            if wb > b {
                return bad(
                    "burn_in",
                    wb.to_string(),
                    &format!("at most sampling.burn_in ({b})"),
                );
            }
        }
        if s.start == StartKind::Metabolica {
            return Err(self.key_error(
                "sampling.warm_start",
                "is not read with start = \"metabolica\": that mode starts every frame next to J_act by design; use another start or remove warm_start".into(),
            ));
        }
        Ok(())
    }

    fn validate_stop(&self, stop: &StopRule) -> Result<(), ConfigError> {
        let bad = |k: &str, v: f64, range: &str| {
            Err(self.out_of_range(&format!("sampling.stop.{k}"), v.to_string(), range))
        };
        if stop.ess_bulk.is_none()
            && stop.ess_tail.is_none()
            && stop.rhat.is_none()
            && stop.r_change.is_none()
        {
            return Err(self.key_error(
                "sampling.stop",
                "sets no target: give at least one of ess_bulk, ess_tail, rhat, r_change".into(),
            ));
        }
        for (k, v) in [("ess_bulk", stop.ess_bulk), ("ess_tail", stop.ess_tail)] {
            if let Some(v) = v.filter(|v| !(v.is_finite() && *v > 0.0)) {
                return bad(k, v, "a finite number > 0");
            }
        }
        if let Some(v) = stop.rhat.filter(|v| !(v.is_finite() && *v > 1.0)) {
            return bad("rhat", v, "a finite number > 1");
        }
        if let Some(v) = stop.r_change.filter(|v| !(*v > 0.0 && *v < 1.0)) {
            return bad("r_change", v, "0 < r_change < 1");
        }
        if stop.first_round == Some(0) {
            return bad("first_round", 0.0, "at least 1 draw");
        }
        Ok(())
    }

    fn key_error(&self, k: &str, msg: String) -> ConfigError {
        ConfigError::Key {
            path: self.path.clone(),
            key: k.into(),
            msg,
        }
    }

    /// Every check of a loaded config (run again after changing it in code).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let key = |k: &str, msg: String| self.key_error(k, msg);
        if c.schema_version != SCHEMA_VERSION {
            return Err(key(
                "schema_version",
                format!("is {}, this build reads {SCHEMA_VERSION}", c.schema_version),
            ));
        }
        self.validate_inputs()?;
        self.validate_frames_and_actuators()?;
        self.validate_ranges()?;
        if let Some(j) = &c.joint_load {
            if j.measured.is_some() != j.match_joint.is_some() {
                return Err(key(
                    "joint_load.match_joint",
                    "set both 'measured' and 'match_joint', or neither".into(),
                ));
            }
        }
        self.validate_sampling()
    }

    /// Exactly one kind of input, with the files it needs.
    fn validate_inputs(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let key = |k: &str, msg: String| self.key_error(k, msg);
        let i = &c.inputs;
        let kinds = [i.builtin.is_some(), i.bundle.is_some(), i.model.is_some()];
        if kinds.iter().filter(|&&k| k).count() != 1 {
            return Err(key(
                "inputs",
                "set exactly one of 'builtin', 'bundle' or 'model'".into(),
            ));
        }
        if i.model.is_some() {
            for (k, v) in [
                ("inverse_dynamics", &i.inverse_dynamics),
                ("moment_arms", &i.moment_arms),
            ] {
                if v.is_none() {
                    return Err(key(
                        &format!("inputs.{k}"),
                        "required when 'inputs.model' is set".into(),
                    ));
                }
            }
        }
        if i.model.is_some() {
            // OpenSim's own files carry no joint-reaction maps: refuse what
            // needs them up front rather than after the solve.
            let why = "needs joint-reaction maps, which the OpenSim-files input ('inputs.model') \
                       does not have: export a bundle (python -m musclespace.opensim, or \
                       python -m musclespace.prepare on a subject folder) and set 'inputs.bundle'";
            if c.joint_load.is_some() {
                return Err(key("joint_load", why.into()));
            }
            if c.reduce.joints.as_ref().is_some_and(|j| !j.is_empty()) {
                return Err(key("reduce.joints", why.into()));
            }
            if c.reduce.measured.is_some() {
                return Err(key("reduce.measured", why.into()));
            }
            if let Some(s) = &c.sampling {
                if !s.load_weights().is_empty() {
                    return Err(key("sampling.tilt.joint_load", why.into()));
                }
            }
        }
        if i.kinematics.is_some() && i.model.is_none() {
            return Err(key(
                "inputs.kinematics",
                "is read only with 'inputs.model' (OpenSim files); a bundle's tau is already projected".into(),
            ));
        }
        Ok(())
    }

    /// The frame window and stride; muscle and reserve bounds.
    fn validate_frames_and_actuators(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let key = |k: &str, msg: String| self.key_error(k, msg);
        if c.frames.stride == 0 {
            return Err(key("frames.stride", "must be at least 1".into()));
        }
        if let (Some(a), Some(b)) = (c.frames.start_s, c.frames.end_s) {
            if a > b {
                return Err(key(
                    "frames.end_s",
                    format!("{b} s is before frames.start_s {a} s"),
                ));
            }
        }
        if let Some([lo, hi]) = c.actuators.muscle_bounds {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(key(
                    "actuators.muscle_bounds",
                    format!("[{lo}, {hi}] is not a finite interval"),
                ));
            }
            if lo < 0.0 || hi > 1.0 {
                return Err(key(
                    "actuators.muscle_bounds",
                    format!("[{lo}, {hi}] leaves [0, 1]: an activation is between 0 and 1"),
                ));
            }
        }
        let [rlo, rhi] = c.actuators.reserve_control_bounds;
        if !(rlo <= 0.0 && rhi >= 0.0) {
            return Err(key(
                "actuators.reserve_control_bounds",
                "must contain 0".into(),
            ));
        }
        if rlo == rhi {
            return Err(key(
                "actuators.reserve_control_bounds",
                format!("[{rlo}, {rhi}] fixes every reserve at 0; to drop reserves set actuators.reserves = \"none\""),
            ));
        }
        Ok(())
    }

    /// Counts, thinning, radius and start fraction of `[sampling]`.
    fn validate_sampling(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let key = |k: &str, msg: String| self.key_error(k, msg);
        if let Some(s) = &c.sampling {
            if s.samples_per_frame == 0 {
                return Err(key(
                    "sampling.samples_per_frame",
                    "must be at least 1".into(),
                ));
            }
            if s.chains_per_frame == 0 {
                return Err(key(
                    "sampling.chains_per_frame",
                    "must be at least 1".into(),
                ));
            }
            if s.samples_per_frame < u64::from(s.chains_per_frame) {
                return Err(key(
                    "sampling.samples_per_frame",
                    format!(
                        "{} draws cannot be split over sampling.chains_per_frame = {} chains \
                         (at least one draw per chain; R-hat and ESS need at least {} per chain)",
                        s.samples_per_frame, s.chains_per_frame, MIN_CHAIN_DRAWS
                    ),
                ));
            }
            if s.thin == Some(0) {
                return Err(key("sampling.thin", "must be at least 1".into()));
            }
            let steps = s
                .samples_per_frame
                .checked_mul(s.thin.unwrap_or(1))
                .and_then(|n| n.checked_add(s.burn_in.unwrap_or(0)));
            if steps.is_none_or(|n| n > MAX_CHAIN_STEPS) {
                let k = if s.burn_in.unwrap_or(0) > MAX_CHAIN_STEPS {
                    "sampling.burn_in"
                } else {
                    "sampling.thin"
                };
                return Err(key(
                    k,
                    format!(
                        "samples_per_frame x thin + burn_in is above {MAX_CHAIN_STEPS:e} steps, \
                         more than a run can take (days per frame)"
                    ),
                ));
            }
            if let Some(n) = s.threads.filter(|&n| n == 0 || n > MAX_THREADS) {
                return Err(key(
                    "sampling.threads",
                    format!("{n} is outside 1..={MAX_THREADS}"),
                ));
            }
            if let Some(r) = s.radius {
                if !(r.is_finite() && r > 0.0) {
                    return Err(key(
                        "sampling.radius",
                        format!("{r} must be a positive activation"),
                    ));
                }
            }
            if !(0.0..1.0).contains(&s.start_fraction) || s.start_fraction <= 0.0 {
                return Err(key("sampling.start_fraction", "must be in (0, 1)".into()));
            }
        }
        Ok(())
    }
}
