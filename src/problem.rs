//! Turns [`Inputs`] and the config into the per-frame problem the solvers and
//! samplers see: the selected actuators (muscles, then reserves), their
//! bounds, and per frame the equilibrium rows A x = b on the problem
//! coordinates plus the eliminated root (pelvis) rows.
//!
//! x holds activations: muscle force = x·Fmax, reserve force = x·optimal_force.
//! A[j, i] = B[j, i]·Fmax_i for muscles and optimal_force for a reserve on j.

use crate::config::{Config, ProblemConfig, ReserveMode};
use crate::error::InputError;
use crate::inputs::Inputs;

#[derive(Debug, Clone)]
pub struct ProblemSpec {
    pub muscle_idx: Vec<usize>,
    pub muscle_names: Vec<String>,
    /// Problem coordinates (equilibrium rows), indices into the inputs.
    pub coord_idx: Vec<usize>,
    pub coord_names: Vec<String>,
    /// Root coordinates whose residuals are eliminated and reported.
    pub root_idx: Vec<usize>,
    pub root_names: Vec<String>,
    /// Optimal force weighting each root residual in J_act (None: not penalised).
    pub root_weight: Vec<Option<f64>>,
    pub reserves: Vec<ProblemReserve>,
    /// Bounds of every actuator (muscles then reserves).
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    pub max_force_n: Vec<f64>,
    /// Frame indices into the inputs, in time order.
    pub frames: Vec<usize>,
}

#[derive(Debug, Clone)]
pub struct ProblemReserve {
    pub name: String,
    /// Position in `coord_idx`.
    pub row: usize,
    pub optimal_force: f64,
}

impl ProblemSpec {
    pub fn n_muscles(&self) -> usize {
        self.muscle_idx.len()
    }
    pub fn n_actuators(&self) -> usize {
        self.muscle_idx.len() + self.reserves.len()
    }
    pub fn n_rows(&self) -> usize {
        self.coord_idx.len()
    }
    pub fn actuator_names(&self) -> Vec<String> {
        let mut v = self.muscle_names.clone();
        v.extend(self.reserves.iter().map(|r| r.name.clone()));
        v
    }

    pub fn build(inputs: &Inputs, config: &Config) -> Result<ProblemSpec, InputError> {
        let muscle_idx = select_muscles(inputs, &config.problem)?;
        let frames = select_frames(inputs, config)?;
        let n = inputs.n_coords();
        let coord_idx = select_coordinates(inputs, &config.problem, &muscle_idx, &frames)?;
        let root_idx: Vec<usize> = (0..n).filter(|&c| inputs.coord_is_root[c]).collect();
        let (lo, hi, max_force_n, reserves) = actuators(inputs, config, &muscle_idx, &coord_idx);
        let root_weight = root_idx
            .iter()
            .map(|&c| {
                config.residuals.optimal_force.or_else(|| {
                    inputs
                        .reserves
                        .iter()
                        .find(|r| r.coord_idx == c)
                        .map(|r| r.optimal_force)
                })
            })
            .collect();
        Ok(ProblemSpec {
            muscle_names: muscle_idx
                .iter()
                .map(|&i| inputs.muscles[i].name.clone())
                .collect(),
            muscle_idx,
            coord_names: coord_idx
                .iter()
                .map(|&c| inputs.coord_names[c].clone())
                .collect(),
            coord_idx,
            root_names: root_idx
                .iter()
                .map(|&c| inputs.coord_names[c].clone())
                .collect(),
            root_idx,
            root_weight,
            reserves,
            lo,
            hi,
            max_force_n,
            frames,
        })
    }

    /// Sampling needs a bounded polytope: every actuator bounded, unless an
    /// activation radius boxes it. Returns the config key to change and why.
    pub fn unbounded_for_sampling(&self, radius: Option<f64>) -> Option<(String, String)> {
        if radius.is_some() {
            return None;
        }
        let names = self.actuator_names();
        let m = self.n_muscles();
        let i =
            (0..self.lo.len()).find(|&i| !(self.lo[i].is_finite() && self.hi[i].is_finite()))?;
        let key = if i < m {
            "actuators.muscle_bounds"
        } else {
            "actuators.reserve_control_bounds"
        };
        Some((
            key.to_string(),
            format!(
                "actuator '{}' has bounds [{}, {}]: sampling needs a bounded polytope; set finite bounds \
                 (e.g. [-1, 1] for reserves) or an activation radius 'sampling.radius'",
                names[i], self.lo[i], self.hi[i]
            ),
        ))
    }

    /// Equilibrium data of one frame (index into `self.frames`).
    pub fn frame(&self, inputs: &Inputs, k: usize) -> FrameData {
        let f = self.frames[k];
        let na = self.n_actuators();
        let row_of = |c: usize| -> Vec<f64> {
            let mut r = vec![0.0; na];
            for (j, &mi) in self.muscle_idx.iter().enumerate() {
                r[j] = inputs.moment_arm(f, c, mi) * inputs.muscles[mi].max_force_n;
            }
            r
        };
        let mut a = Vec::with_capacity(self.n_rows() * na);
        let mut b = Vec::with_capacity(self.n_rows());
        for (row, &c) in self.coord_idx.iter().enumerate() {
            let mut r = row_of(c);
            for (q, res) in self.reserves.iter().enumerate() {
                if res.row == row {
                    r[self.n_muscles() + q] = res.optimal_force;
                }
            }
            a.extend(r);
            b.push(inputs.tau(f, c));
        }
        let mut a_root = Vec::new();
        let mut b_root = Vec::new();
        for &c in &self.root_idx {
            a_root.extend(row_of(c));
            b_root.push(inputs.tau(f, c));
        }
        FrameData {
            frame_idx: f,
            time_s: inputs.times_s[f],
            n_rows: self.n_rows(),
            n_cols: na,
            a,
            b,
            a_root,
            b_root,
        }
    }
}

/// One frame's equilibrium: `a` is row-major n_rows × n_cols.
#[derive(Debug, Clone)]
pub struct FrameData {
    pub frame_idx: usize,
    pub time_s: f64,
    pub n_rows: usize,
    pub n_cols: usize,
    pub a: Vec<f64>,
    pub b: Vec<f64>,
    pub a_root: Vec<f64>,
    pub b_root: Vec<f64>,
}

impl FrameData {
    /// A·x (problem rows).
    pub fn apply(&self, x: &[f64]) -> Vec<f64> {
        self.a.chunks(self.n_cols).map(|r| dot(r, x)).collect()
    }
    /// Residual generalized forces the root actuators must supply: b_root − A_root·x.
    pub fn root_residuals(&self, x: &[f64]) -> Vec<f64> {
        self.a_root
            .chunks(self.n_cols)
            .zip(&self.b_root)
            .map(|(r, b)| b - dot(r, x))
            .collect()
    }
    /// max_j |(A x − b)_j|.
    pub fn equilibrium_error(&self, x: &[f64]) -> f64 {
        self.apply(x)
            .iter()
            .zip(&self.b)
            .map(|(ax, b)| (ax - b).abs())
            .fold(0.0, f64::max)
    }
    pub fn tau_inf(&self) -> f64 {
        self.b.iter().fold(0.0, |m, v| m.max(v.abs()))
    }
}

pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn compile(pats: &[String], key: &str) -> Result<Vec<(glob::Pattern, String)>, InputError> {
    pats.iter()
        .enumerate()
        .map(|(i, p)| {
            glob::Pattern::new(p)
                .map(|g| (g, format!("{key}[{i}]")))
                .map_err(|e| {
                    // Echo at most 80 characters of a pattern.
                    let shown: String = p.chars().take(80).collect();
                    let more = if p.chars().count() > 80 { "…" } else { "" };
                    InputError::BadPattern(format!(
                        "config key '{key}[{i}]': bad pattern '{shown}{more}': {e}"
                    ))
                })
        })
        .collect()
}

fn select_frames(inputs: &Inputs, config: &Config) -> Result<Vec<usize>, InputError> {
    let fc = &config.frames;
    let t = &inputs.times_s;
    let lo = fc.start_s.unwrap_or(f64::NEG_INFINITY) - crate::inputs::sto::TIME_MATCH_S;
    let hi = fc.end_s.unwrap_or(f64::INFINITY) + crate::inputs::sto::TIME_MATCH_S;
    let frames: Vec<usize> = (0..t.len())
        .filter(|&i| t[i] >= lo && t[i] <= hi)
        .step_by(fc.stride)
        .collect();
    if frames.is_empty() {
        return Err(InputError::Selection(format!(
            "config keys 'frames.start_s'/'frames.end_s' select no frame: the inputs cover {}..{} s",
            t[0],
            t[t.len() - 1]
        )));
    }
    Ok(frames)
}

fn include_count(names: &[&str], include: &[(glob::Pattern, String)]) -> usize {
    names
        .iter()
        .filter(|n| include.iter().any(|(p, _)| p.matches(n)))
        .count()
}

/// The muscles the `problem.muscles`/`exclude` patterns select (each pattern
/// must match some muscle), as input indices.
fn select_muscles(inputs: &Inputs, pc: &ProblemConfig) -> Result<Vec<usize>, InputError> {
    let names: Vec<&str> = inputs.muscles.iter().map(|m| m.name.as_str()).collect();
    let include = compile(&pc.muscles, "problem.muscles")?;
    let exclude = compile(&pc.exclude, "problem.exclude")?;
    for (k, (pat, key)) in include.iter().chain(exclude.iter()).enumerate() {
        if !names.iter().any(|n| pat.matches(n)) {
            return Err(InputError::Selection(format!(
                "config key '{key}': pattern '{}' matches no muscle of {} (#{k})",
                pat.as_str(),
                inputs.source
            )));
        }
    }
    let muscle_idx: Vec<usize> = (0..names.len())
        .filter(|&i| include.iter().any(|(p, _)| p.matches(names[i])))
        .filter(|&i| !exclude.iter().any(|(p, _)| p.matches(names[i])))
        .collect();
    if muscle_idx.is_empty() {
        return Err(InputError::Selection(format!(
            "config keys 'problem.muscles'/'problem.exclude' leave no muscle: the patterns exclude \
             all {} muscles of {} that they include",
            include_count(&names, &include),
            inputs.source
        )));
    }
    Ok(muscle_idx)
}

/// The equilibrium rows: `problem.coordinates`, or every free coordinate a
/// selected muscle crosses (|moment arm| above `crossing_threshold_m` at some frame).
fn select_coordinates(
    inputs: &Inputs,
    pc: &ProblemConfig,
    muscle_idx: &[usize],
    frames: &[usize],
) -> Result<Vec<usize>, InputError> {
    let n = inputs.n_coords();
    let coord_idx: Vec<usize> = match &pc.coordinates {
    Some(list) => list
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let i = inputs.coord_names.iter().position(|x| x == c).ok_or_else(|| {
                InputError::Selection(format!(
                    "config key 'problem.coordinates[{k}]': unknown coordinate '{c}'"
                ))
            })?;
            if inputs.coord_is_root[i] {
                return Err(InputError::Selection(format!(
                    "config key 'problem.coordinates[{k}]': '{c}' belongs to the root joint; its residual is eliminated"
                )));
            }
            if let Some(why) = &inputs.coord_constraint[i] {
                return Err(InputError::Selection(format!(
                    "config key 'problem.coordinates[{k}]': '{c}' is {why}, so it is no equilibrium row (its force is carried by the constraint)"
                )));
            }
            if !inputs.coord_has_moment_arms[i] {
                return Err(InputError::Selection(format!(
                    "config key 'problem.coordinates[{k}]': '{c}' has no moment arms in {}",
                    inputs.source
                )));
            }
            Ok(i)
        })
        .collect::<Result<_, _>>()?,
    None => (0..n)
        .filter(|&c| inputs.is_free(c))
        .filter(|&c| {
            frames.iter().any(|&f| {
                muscle_idx
                    .iter()
                    .any(|&m| inputs.moment_arm(f, c, m).abs() > pc.crossing_threshold_m)
            })
        })
        .collect(),
};
    if coord_idx.is_empty() {
        return Err(InputError::Selection(
            "no coordinate is crossed by the selected muscles".into(),
        ));
    }
    Ok(coord_idx)
}

/// Bounds and force scales of the actuators (muscles, then one reserve per
/// row that has one), and the reserves.
fn actuators(
    inputs: &Inputs,
    config: &Config,
    muscle_idx: &[usize],
    coord_idx: &[usize],
) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<ProblemReserve>) {
    let ac = &config.actuators;
    let mut lo = Vec::new();
    let mut hi = Vec::new();
    let mut max_force_n = Vec::new();
    for &i in muscle_idx {
        let mu = &inputs.muscles[i];
        let [l, h] = ac
            .muscle_bounds
            .unwrap_or([mu.min_activation, mu.max_activation]);
        lo.push(l);
        hi.push(h);
        max_force_n.push(mu.max_force_n);
    }
    let mut reserves = Vec::new();
    let [rlo, rhi] = ac.reserve_control_bounds;
    for (row, &c) in coord_idx.iter().enumerate() {
        let model_res = inputs.reserves.iter().find(|r| r.coord_idx == c);
        let (name, of, l, h) = match (ac.reserves, model_res, ac.reserve_optimal_force) {
            (ReserveMode::Model, Some(r), _) => (
                r.name.clone(),
                r.optimal_force,
                r.min_control.max(rlo),
                r.max_control.min(rhi),
            ),
            (_, _, Some(of)) => (format!("reserve_{}", inputs.coord_names[c]), of, rlo, rhi),
            _ => continue,
        };
        reserves.push(ProblemReserve {
            name,
            row,
            optimal_force: of,
        });
        lo.push(l);
        hi.push(h);
        max_force_n.push(of);
    }
    (lo, hi, max_force_n, reserves)
}
