//! Input readers. Whatever the source (an npy bundle, OpenSim files, the
//! built-in example), they produce one [`Inputs`]: per-frame moment arms and
//! generalized forces on one time grid, the muscles and the reserves.

pub mod bundle;
pub mod check;
pub mod functions;
mod joint_maps;
pub mod kinematics;
pub mod measured;
pub mod npy;
pub mod opensim;
pub mod osim;
pub mod sto;

pub use joint_maps::{JointMap, JointMaps, SPAN_RTOL};

#[derive(Debug, Clone)]
pub struct Muscle {
    pub name: String,
    pub class: String,
    pub max_force_n: f64,
    pub min_activation: f64,
    pub max_activation: f64,
}

/// A CoordinateActuator: generalized force = control × optimal_force.
#[derive(Debug, Clone)]
pub struct Reserve {
    pub name: String,
    pub coord_idx: usize,
    pub optimal_force: f64,
    pub min_control: f64,
    pub max_control: f64,
}

#[derive(Debug, Clone)]
pub struct Inputs {
    /// Human-readable origin (paths), for summaries and messages.
    pub source: String,
    pub times_s: Vec<f64>,
    pub coord_names: Vec<String>,
    pub coord_is_root: Vec<bool>,
    /// Why a coordinate is no equilibrium row although not root (locked, or
    /// dependent through a coupler constraint); None for an ordinary coordinate.
    pub coord_constraint: Vec<Option<String>>,
    /// False where no moment-arm data exists for the coordinate (its row is 0).
    pub coord_has_moment_arms: Vec<bool>,
    pub muscles: Vec<Muscle>,
    pub reserves: Vec<Reserve>,
    /// T × n × m moment arms, m (N per N on translations).
    pub moment_arms_m: Vec<f64>,
    /// T × n generalized forces to balance, N·m or N.
    pub tau: Vec<f64>,
    pub body_mass_kg: Option<f64>,
    /// Per coordinate: a translation (N) rather than a rotation (N·m); None
    /// when the input does not say (an old bundle).
    pub coord_translational: Option<Vec<bool>>,
    /// Mean height of the whole-body centre of mass over the frames, m (the
    /// exporter's `com_height_m`), for the residual-moment check.
    pub com_height_m: Option<f64>,
    /// Input checks the exporter recorded (`meta.json` `input_checks`).
    pub recorded_checks: Vec<check::Check>,
    pub joints: Option<JointMaps>,
    /// OpenSim's own StaticOptimization activations (T × m) when the source has them.
    pub reference_activation: Option<Vec<f64>>,
    /// How the reader interpreted the inputs (ignored reserves, coordinates
    /// without muscles, unknown force classes): printed as warnings and kept
    /// in `solve_summary.json`.
    pub notes: Vec<String>,
}

impl Inputs {
    pub fn n_frames(&self) -> usize {
        self.times_s.len()
    }
    pub fn n_coords(&self) -> usize {
        self.coord_names.len()
    }
    pub fn n_muscles(&self) -> usize {
        self.muscles.len()
    }
    pub fn moment_arm(&self, frame: usize, coord: usize, muscle: usize) -> f64 {
        let (n, m) = (self.n_coords(), self.n_muscles());
        self.moment_arms_m[(frame * n + coord) * m + muscle]
    }
    /// Not root, not locked, not dependent, with moment arms: may be an equilibrium row.
    pub fn is_free(&self, coord: usize) -> bool {
        !self.coord_is_root[coord]
            && self.coord_constraint[coord].is_none()
            && self.coord_has_moment_arms[coord]
    }
    pub fn tau(&self, frame: usize, coord: usize) -> f64 {
        self.tau[frame * self.n_coords() + coord]
    }
}
