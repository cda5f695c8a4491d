//! Deterministic references per frame, solved with clarabel (interior point,
//! QP/LP/SOCP in pure Rust):
//! - J_act (Eq 4.3): min Σ x_i² + Σ_root (r_j / F_o,j)² subject to A x = b and
//!   the bounds, as OpenSim's StaticOptimization (activation exponent 2;
//!   reserves enter through their controls, root residuals r = b_root − A_root x
//!   through their optimal force).
//! - J_min / J_max (Eq 3.2): 2m LPs per frame over the bounds in force
//!   (the activation-radius box around J_act when a radius is set).
//!
//! An infeasible frame is an outcome, not an error: a least-squares phase-1
//! problem finds which coordinates cannot be balanced and by how much.

use crate::problem::{FrameData, ProblemSpec};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use rayon::prelude::*;
use serde::Serialize;

#[derive(Debug, Clone, Serialize, PartialEq)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum FrameStatus {
    Optimal,
    Infeasible {
        unbalanced: Vec<Unbalanced>,
        /// Reserves at a bound in the closest (phase-1) solution: widening
        /// `actuators.reserve_control_bounds` may make the frame feasible.
        reserves_at_bound: Vec<ReserveAtBound>,
    },
    NumericalTrouble {
        detail: String,
    },
}

impl FrameStatus {
    /// The status as files name it (its serde tag).
    pub fn name(&self) -> &'static str {
        match self {
            FrameStatus::Optimal => "optimal",
            FrameStatus::Infeasible { .. } => "infeasible",
            FrameStatus::NumericalTrouble { .. } => "numerical_trouble",
        }
    }
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Unbalanced {
    pub coordinate: String,
    /// Generalized force (N·m or N) the actuators cannot supply within their bounds.
    pub shortfall: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReserveAtBound {
    pub reserve: String,
    pub coordinate: String,
    /// The bound (control) it sits at.
    pub control: f64,
}

#[derive(Debug, Clone)]
pub struct FrameSolution {
    pub frame_idx: usize,
    pub time_s: f64,
    pub status: FrameStatus,
    /// J_act activations of every actuator (muscles then reserves); NaN when infeasible.
    pub activation: Vec<f64>,
    pub root_residuals: Vec<f64>,
    pub equilibrium_error: f64,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    /// LP range of each muscle (J_min, J_max); NaN where not solved.
    pub range_min: Vec<f64>,
    pub range_max: Vec<f64>,
    pub range_equilibrium_error: f64,
    pub qp_iterations: u32,
}

#[derive(Debug, Clone, Copy)]
pub struct SolveOptions {
    pub tolerance: f64,
    pub max_iterations: u32,
    /// Activation radius r of Eq 5.4 for the LP ranges (None: actuator bounds).
    pub radius: Option<f64>,
    pub ranges: bool,
}

pub(crate) fn settings(opts: &SolveOptions) -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(opts.max_iterations)
        .tol_gap_abs(opts.tolerance)
        .tol_gap_rel(opts.tolerance)
        .tol_feas(opts.tolerance)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .max_threads(1)
        .build()
        .expect("valid clarabel settings")
}

/// Dense row-major blocks → one CSC matrix.
pub(crate) fn csc(rows: usize, cols: usize, at: impl Fn(usize, usize) -> f64) -> CscMatrix<f64> {
    let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
    for j in 0..cols {
        for i in 0..rows {
            let v = at(i, j);
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

/// Constraint block [A; -I on finite lo; I on finite hi] with its cones.
struct Constraints {
    a: CscMatrix<f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

fn constraints(fd: &FrameData, lo: &[f64], hi: &[f64], extra_cols: usize) -> Constraints {
    let (n, k) = (fd.n_rows, fd.n_cols);
    let lo_rows: Vec<usize> = (0..k).filter(|&i| lo[i].is_finite()).collect();
    let hi_rows: Vec<usize> = (0..k).filter(|&i| hi[i].is_finite()).collect();
    let rows = n + lo_rows.len() + hi_rows.len();
    let a = csc(rows, k + extra_cols, |i, j| {
        if i < n {
            if j < k {
                fd.a[i * k + j]
            } else if j - k == i {
                1.0 // phase-1 slack on row i
            } else {
                0.0
            }
        } else if i < n + lo_rows.len() {
            if lo_rows[i - n] == j {
                -1.0
            } else {
                0.0
            }
        } else if hi_rows[i - n - lo_rows.len()] == j {
            1.0
        } else {
            0.0
        }
    });
    let mut b = fd.b.clone();
    b.extend(lo_rows.iter().map(|&i| -lo[i]));
    b.extend(hi_rows.iter().map(|&i| hi[i]));
    let cones = vec![
        SupportedConeT::ZeroConeT(n),
        SupportedConeT::NonnegativeConeT(lo_rows.len() + hi_rows.len()),
    ];
    Constraints { a, b, cones }
}

fn solved(s: SolverStatus) -> bool {
    matches!(s, SolverStatus::Solved | SolverStatus::AlmostSolved)
}

/// Clamps round-off excursions back into the bounds.
fn clamp(x: &mut [f64], lo: &[f64], hi: &[f64]) {
    for i in 0..x.len() {
        x[i] = x[i].clamp(lo[i], hi[i]);
    }
}

/// J_act's objective `½xᵀPx + qᵀx = Σx² + Σ_root w_j (b_j − A_j x)²`
/// (`w_j = 1/F_o,j²`, up to a constant) as (`P` row-major `k × k`, `q`).
pub fn objective(spec: &ProblemSpec, fd: &FrameData) -> (Vec<f64>, Vec<f64>) {
    let k = fd.n_cols;
    let mut p = vec![0.0; k * k];
    let mut q = vec![0.0; k];
    for i in 0..k {
        p[i * k + i] = 2.0;
    }
    for (j, w) in spec.root_weight.iter().enumerate() {
        let Some(of) = w else { continue };
        let wj = 1.0 / (of * of);
        let row = &fd.a_root[j * k..(j + 1) * k];
        if row.iter().all(|v| *v == 0.0) {
            continue;
        }
        for a in 0..k {
            q[a] -= 2.0 * wj * row[a] * fd.b_root[j];
            for b in 0..k {
                p[a * k + b] += 2.0 * wj * row[a] * row[b];
            }
        }
    }
    (p, q)
}

/// J_act's objective as a value, `J(x) = Σx² + Σ_root w_j (b_j − A_j x)²`
/// over every weighted root row (with the constants [`objective`] drops),
/// in O(k · roots) per point; and the distance of a point's muscles to
/// J_act's (Eq 3.5).
#[derive(Debug, Clone)]
pub struct ObjectiveValue {
    /// (w_j, A_j, b_j) of each weighted root row.
    roots: Vec<(f64, Vec<f64>, f64)>,
    /// J_act's muscle activations.
    j_act: Vec<f64>,
}

impl ObjectiveValue {
    pub fn new(spec: &ProblemSpec, fd: &FrameData, j_act: &[f64]) -> Self {
        let k = fd.n_cols;
        let roots = spec
            .root_weight
            .iter()
            .enumerate()
            .filter_map(|(j, w)| {
                let of = (*w)?;
                let row = fd.a_root[j * k..(j + 1) * k].to_vec();
                Some((1.0 / (of * of), row, fd.b_root[j]))
            })
            .collect();
        ObjectiveValue {
            roots,
            j_act: j_act[..spec.muscle_idx.len()].to_vec(),
        }
    }

    /// J(x).
    pub fn value(&self, x: &[f64]) -> f64 {
        let mut j: f64 = x.iter().map(|v| v * v).sum();
        for (w, row, b) in &self.roots {
            let r = b - row.iter().zip(x).map(|(a, v)| a * v).sum::<f64>();
            j += w * r * r;
        }
        j
    }

    /// ‖x_muscles − J_act‖₂.
    pub fn distance(&self, x: &[f64]) -> f64 {
        self.j_act
            .iter()
            .zip(x)
            .map(|(a, v)| (v - a) * (v - a))
            .sum::<f64>()
            .sqrt()
    }
}

/// J_act for one frame. Returns (x, status, iterations).
pub fn j_act(
    spec: &ProblemSpec,
    fd: &FrameData,
    opts: &SolveOptions,
) -> (Vec<f64>, FrameStatus, u32) {
    let k = fd.n_cols;
    let (lo, hi) = (&spec.lo, &spec.hi);
    let (p, q) = objective(spec, fd);
    let pm = csc(k, k, |i, j| if i <= j { p[i * k + j] } else { 0.0 });
    let c = constraints(fd, lo, hi, 0);
    let mut solver = match DefaultSolver::new(&pm, &q, &c.a, &c.b, &c.cones, settings(opts)) {
        Ok(s) => s,
        Err(e) => {
            return (
                vec![f64::NAN; k],
                FrameStatus::NumericalTrouble {
                    detail: format!("solver setup: {e}"),
                },
                0,
            )
        }
    };
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        s if solved(s) => {
            let mut x = sol.x.clone();
            clamp(&mut x, lo, hi);
            (x, FrameStatus::Optimal, sol.iterations)
        }
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => (
            vec![f64::NAN; k],
            diagnose_infeasible(spec, fd, opts),
            sol.iterations,
        ),
        s => (
            vec![f64::NAN; k],
            FrameStatus::NumericalTrouble {
                detail: format!("J_act QP: {s:?}"),
            },
            sol.iterations,
        ),
    }
}

/// Phase 1: min ‖s‖² + ε‖x‖² s.t. A x + s = b within the bounds; rows with
/// s ≠ 0 cannot be balanced.
fn diagnose_infeasible(spec: &ProblemSpec, fd: &FrameData, opts: &SolveOptions) -> FrameStatus {
    let (n, k) = (fd.n_rows, fd.n_cols);
    let nv = k + n;
    let pm = csc(nv, nv, |i, j| {
        if i != j {
            0.0
        } else if i < k {
            2e-8
        } else {
            2.0
        }
    });
    let c = constraints(fd, &spec.lo, &spec.hi, n);
    let mut solver =
        match DefaultSolver::new(&pm, &vec![0.0; nv], &c.a, &c.b, &c.cones, settings(opts)) {
            Ok(s) => s,
            Err(e) => {
                return FrameStatus::NumericalTrouble {
                    detail: format!("phase-1 setup: {e}"),
                }
            }
        };
    solver.solve();
    if !solved(solver.solution.status) {
        return FrameStatus::NumericalTrouble {
            detail: format!(
                "infeasible, and the phase-1 problem failed: {:?}",
                solver.solution.status
            ),
        };
    }
    let x = &solver.solution.x[..k];
    let s = &solver.solution.x[k..];
    let m = spec.n_muscles();
    // At a bound: within 1e-6 of the bound interval's width (or of 1 when unbounded on one side).
    let reserves_at_bound = spec
        .reserves
        .iter()
        .enumerate()
        .filter_map(|(q, r)| {
            let (i, lo, hi) = (m + q, spec.lo[m + q], spec.hi[m + q]);
            let tol = 1e-6
                * if (hi - lo).is_finite() {
                    (hi - lo).max(1e-12)
                } else {
                    1.0
                };
            let at = if (x[i] - lo).abs() <= tol {
                lo
            } else if (hi - x[i]).abs() <= tol {
                hi
            } else {
                return None;
            };
            Some(ReserveAtBound {
                reserve: r.name.clone(),
                coordinate: spec.coord_names[r.row].clone(),
                control: at,
            })
        })
        .collect();
    let tol = 1e-6 * fd.tau_inf().max(1.0);
    let unbalanced = (0..n)
        .filter(|&j| s[j].abs() > tol)
        .map(|j| Unbalanced {
            coordinate: spec.coord_names[j].clone(),
            shortfall: s[j],
        })
        .collect();
    FrameStatus::Infeasible {
        unbalanced,
        reserves_at_bound,
    }
}

/// Bounds in force for the ranges and the sampler: the actuator bounds, or the
/// radius box max(c − r, lo) ≤ x ≤ min(c + r, hi) around the centre (Eq 5.4).
pub fn bounds_in_force(
    spec: &ProblemSpec,
    centre: &[f64],
    radius: Option<f64>,
) -> (Vec<f64>, Vec<f64>) {
    match radius {
        None => (spec.lo.clone(), spec.hi.clone()),
        Some(r) => (
            (0..spec.lo.len())
                .map(|i| (centre[i] - r).max(spec.lo[i]))
                .collect(),
            (0..spec.hi.len())
                .map(|i| (centre[i] + r).min(spec.hi[i]))
                .collect(),
        ),
    }
}

/// 2m LPs: min and max of each muscle's activation. Returns (min, max, max equilibrium error).
pub fn lp_ranges(
    spec: &ProblemSpec,
    fd: &FrameData,
    lo: &[f64],
    hi: &[f64],
    opts: &SolveOptions,
) -> Result<(Vec<f64>, Vec<f64>, f64), String> {
    let k = fd.n_cols;
    let m = spec.n_muscles();
    let pm = CscMatrix::zeros((k, k));
    let c = constraints(fd, lo, hi, 0);
    let mut q = vec![0.0; k];
    let mut solver = DefaultSolver::new(&pm, &q, &c.a, &c.b, &c.cones, settings(opts))
        .map_err(|e| format!("LP setup: {e}"))?;
    let mut mins = vec![f64::NAN; m];
    let mut maxs = vec![f64::NAN; m];
    let mut worst = 0.0f64;
    for i in 0..m {
        for sign in [1.0, -1.0] {
            q.iter_mut().for_each(|v| *v = 0.0);
            q[i] = sign;
            solver
                .update_q(&q)
                .map_err(|e| format!("LP update: {e:?}"))?;
            solver.solve();
            let sol = &solver.solution;
            if !solved(sol.status) {
                return Err(format!(
                    "LP for {} of '{}': {:?}",
                    if sign > 0.0 { "minimum" } else { "maximum" },
                    spec.muscle_names[i],
                    sol.status
                ));
            }
            let mut x = sol.x.clone();
            clamp(&mut x, lo, hi);
            worst = worst.max(fd.equilibrium_error(&x));
            if sign > 0.0 {
                mins[i] = x[i];
            } else {
                maxs[i] = x[i];
            }
        }
    }
    Ok((mins, maxs, worst))
}

/// Every frame's problem data (A, b, root rows), built once per run.
pub fn frame_data(spec: &ProblemSpec, inputs: &crate::inputs::Inputs) -> Vec<FrameData> {
    (0..spec.frames.len())
        .into_par_iter()
        .map(|k| spec.frame(inputs, k))
        .collect()
}

/// Solves every frame in parallel (rayon); output in frame order.
pub fn solve_all(
    spec: &ProblemSpec,
    frames: &[FrameData],
    opts: &SolveOptions,
    progress: &(dyn Fn() + Sync),
) -> Vec<FrameSolution> {
    frames
        .par_iter()
        .map(|fd| {
            let sol = solve_frame(spec, fd, opts);
            progress();
            sol
        })
        .collect()
}

pub fn solve_frame(spec: &ProblemSpec, fd: &FrameData, opts: &SolveOptions) -> FrameSolution {
    let m = spec.n_muscles();
    let (x, mut status, iters) = j_act(spec, fd, opts);
    let optimal = status == FrameStatus::Optimal;
    let (lo, hi) = if optimal {
        bounds_in_force(spec, &x, opts.radius)
    } else {
        (spec.lo.clone(), spec.hi.clone())
    };
    let (mut range_min, mut range_max, mut range_err) =
        (vec![f64::NAN; m], vec![f64::NAN; m], f64::NAN);
    if optimal && opts.ranges {
        match lp_ranges(spec, fd, &lo, &hi, opts) {
            Ok((a, b, e)) => (range_min, range_max, range_err) = (a, b, e),
            Err(detail) => status = FrameStatus::NumericalTrouble { detail },
        }
    }
    FrameSolution {
        frame_idx: fd.frame_idx,
        time_s: fd.time_s,
        equilibrium_error: if optimal {
            fd.equilibrium_error(&x)
        } else {
            f64::NAN
        },
        root_residuals: if optimal {
            fd.root_residuals(&x)
        } else {
            vec![f64::NAN; spec.root_idx.len()]
        },
        activation: x,
        status,
        lo,
        hi,
        range_min,
        range_max,
        range_equilibrium_error: range_err,
        qp_iterations: iters,
    }
}
