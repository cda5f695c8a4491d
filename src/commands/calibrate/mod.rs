//! `musclespace calibrate`: the tilt's weights for a set of trials, the
//! effort weight β and (with `--gammas`) the joint-load weight γ of the
//! measured joint, chosen by the CRPS of the sampled joint-force
//! distribution against a measured force.
//!
//! Each trial (a run config and its measured force) is solved once; for
//! every (β, γ) the same chains (same seed: common random numbers, so score
//! differences between weights are not seed noise) sample the target
//! exp(−β J − γ (‖F_j‖/BW)²), the chosen joint's contact force of every draw
//! is kept per frame, and the frame's CRPS against the measured force is
//! averaged over the frames. Frames are fitted on or held out by trial
//! (`--hold-out`) and by time window (`--fit-window`, `--test-window`): the
//! weights are chosen on the fit frames only and scored on the others. A
//! grid of (β, γ) is refined around its best point by bisection, in log β
//! at the best γ and in log γ at the best β.

mod search;
mod trial;
mod write;

use search::{axis_of, best_of, neighbours, refinement};
pub use trial::simulate_reference;
use trial::{evaluate, prepare, Prepared};

pub use write::{replot, write};

use crate::error::Result;
use crate::inputs::measured::ForceUnit;
use std::path::PathBuf;

/// The β grid when `--betas` is not given.
pub const DEFAULT_BETAS: &[f64] = &[0.0, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0];
/// The γ grid when `--gammas` is not given: the effort-only tilt.
pub const DEFAULT_GAMMAS: &[f64] = &[0.0];
/// Bisection steps after the grid when `--refine` is not given.
pub const DEFAULT_REFINE: usize = 3;
/// One trial: a run config and the force measured on that trial.
#[derive(Debug, Clone)]
pub struct Trial {
    pub config: PathBuf,
    pub measured: PathBuf,
    /// Scored only, not fitted on.
    pub held_out: bool,
}

/// A closed time window `[t0, t1]`, s.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Window {
    pub t0: f64,
    pub t1: f64,
}

impl Window {
    /// `T0:T1` (seconds, T0 < T1).
    pub fn parse(s: &str) -> Result<Window, String> {
        let (a, b) = s
            .split_once(':')
            .ok_or_else(|| format!("'{s}' is not a window T0:T1 (seconds)"))?;
        let num = |v: &str| {
            v.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("'{v}' in '{s}' is not a finite time in seconds"))
        };
        let (t0, t1) = (num(a)?, num(b)?);
        if t0 >= t1 {
            return Err(format!("'{s}': the window must end after it starts"));
        }
        Ok(Window { t0, t1 })
    }
    pub fn contains(&self, t: f64) -> bool {
        self.t0 <= t && t <= self.t1
    }
    fn overlaps(&self, o: &Window) -> bool {
        self.t0 <= o.t1 && o.t0 <= self.t1
    }
}

#[derive(Debug, Clone)]
pub struct CalibrateArgs {
    pub trials: Vec<Trial>,
    pub joint: String,
    pub unit: ForceUnit,
    /// The β grid, ascending, every value ≥ 0.
    pub betas: Vec<f64>,
    /// The γ grid of `joint`'s load term, ascending, every value ≥ 0.
    pub gammas: Vec<f64>,
    pub refine: usize,
    /// Overrides every trial's `sampling.samples_per_frame`.
    pub samples_per_frame: Option<u64>,
    /// Fit on the frames of the fitted trials in this window only.
    pub fit_window: Option<Window>,
    /// Score (not fit) the frames in this window.
    pub test_window: Option<Window>,
}

/// Whether a scored frame chose the weights or only tests them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Fit,
    HeldOut,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Fit => "fit",
            Role::HeldOut => "held_out",
        }
    }
}

/// The role of a frame at `t` of a trial (held out or not), or none for a
/// frame outside both windows.
pub fn role_of(args: &CalibrateArgs, held_out_trial: bool, t: f64) -> Option<Role> {
    let inside = |w: &Option<Window>| w.map(|w| w.contains(t));
    if held_out_trial {
        return (inside(&args.test_window) != Some(false)).then_some(Role::HeldOut);
    }
    match (inside(&args.fit_window), inside(&args.test_window)) {
        (None | Some(true), None) => Some(Role::Fit),
        (Some(true), Some(_)) => Some(Role::Fit),
        (Some(false), None) | (_, Some(true)) => Some(Role::HeldOut),
        (Some(false), Some(false)) => None,
        (None, Some(false)) => Some(Role::Fit),
    }
}

/// The scores of one trial at one weight pair.
#[derive(Debug, Clone)]
pub struct TrialScore {
    /// Mean over the trial's scored frames of the CRPS, BW.
    pub crps_bw: f64,
    pub frames: Vec<FrameScore>,
    pub frames_converged: usize,
    pub frames_sampled: usize,
    pub max_rhat: f64,
    pub min_ess_bulk: f64,
    /// Means over the sampled frames of the frame means of J, of the load
    /// term (‖F_j‖/BW)² (NaN at γ = 0: not a term then) and of the distance
    /// to J_act.
    pub mean_j: f64,
    pub mean_load_sq_bw2: f64,
    pub mean_distance_j_act: f64,
}

#[derive(Debug, Clone)]
pub struct FrameScore {
    pub frame_idx: usize,
    pub time_s: f64,
    pub role: Role,
    pub measured_n: f64,
    pub crps_n: f64,
    pub min_n: f64,
    pub q05_n: f64,
    pub median_n: f64,
    pub q95_n: f64,
    pub max_n: f64,
    pub body_weight_n: f64,
}

/// The pooled scores of one role's frames over the trials.
#[derive(Debug, Clone, Copy)]
pub struct SetScore {
    pub frames: usize,
    /// Mean CRPS per frame, BW (NaN without frames).
    pub crps_bw: f64,
    /// Share of the frames whose measured force lies in q05-q95.
    pub inside_q05_q95: f64,
    /// Share inside the sampled min-max.
    pub inside_min_max: f64,
}

/// Every trial's score at one (β, γ), and the pooled fit and held-out scores.
#[derive(Debug, Clone)]
pub struct Evaluation {
    pub beta: f64,
    pub gamma: f64,
    /// "grid" or "refine".
    pub stage: &'static str,
    pub trials: Vec<TrialScore>,
    pub fit: SetScore,
    pub held_out: SetScore,
}

impl Evaluation {
    /// Every sampled frame of every trial passed the convergence targets.
    pub fn converged(&self) -> bool {
        self.trials
            .iter()
            .all(|t| t.frames_converged == t.frames_sampled)
    }
}

/// The outcome: every evaluation (ascending γ, then β) and the chosen one.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub evaluations: Vec<Evaluation>,
    /// Index into `evaluations` of the lowest fit score.
    pub best: usize,
    /// The evaluated β on either side of the best (the minimum along β
    /// lies between them, up to the score's Monte Carlo noise).
    pub bracket: (f64, f64),
    /// The same for γ.
    pub bracket_gamma: (f64, f64),
    /// The best β or γ is its grid's first or last point (of a grid of
    /// more than one): widen that grid.
    pub at_edge: bool,
}

/// The CRPS of the empirical distribution of `sorted` (ascending) at the
/// observation `y`: E|X − y| − ½ E|X − X'| over the draws, in O(n).
pub fn crps(sorted: &[f64], y: f64) -> f64 {
    let n = sorted.len() as f64;
    let (mut abs, mut pair) = (0.0, 0.0);
    for (i, &x) in sorted.iter().enumerate() {
        abs += (x - y).abs();
        // Σ_i Σ_j |x_i − x_j| = 2 Σ_i (2i − n − 1) x_(i), i from 1.
        pair += (2.0 * (i + 1) as f64 - n - 1.0) * x;
    }
    abs / n - pair / (n * n)
}

/// Runs the calibration; `log` gets one line per evaluation.
pub fn calibrate(args: &CalibrateArgs, log: &mut dyn FnMut(String)) -> Result<Calibration> {
    validate(args)?;
    let mut trials = args
        .trials
        .iter()
        .map(|t| prepare(t, args))
        .collect::<Result<Vec<_>>>()?;
    require_roles(&trials, args)?;
    let mut evals: Vec<Evaluation> = Vec::new();
    for &g in &args.gammas {
        for &b in &args.betas {
            let e = evaluate(&mut trials, args, (b, g), "grid")?;
            log(eval_line(&e));
            evals.push(e);
        }
    }
    for _ in 0..args.refine {
        let next = refinement(&evals);
        if next.is_empty() {
            break;
        }
        for w in next {
            let e = evaluate(&mut trials, args, w, "refine")?;
            log(eval_line(&e));
            let at = evals.partition_point(|x| (x.gamma, x.beta) < (w.1, w.0));
            evals.insert(at, e);
        }
    }
    let best = best_of(&evals);
    let (b, g) = (evals[best].beta, evals[best].gamma);
    let edge = |grid: &[f64], v: f64| grid.len() > 1 && (v <= grid[0] || v >= grid[grid.len() - 1]);
    Ok(Calibration {
        bracket: neighbours(&axis_of(&evals, true), b),
        bracket_gamma: neighbours(&axis_of(&evals, false), g),
        at_edge: edge(&args.betas, b) || edge(&args.gammas, g),
        evaluations: evals,
        best,
    })
}

/// A bad command-line value: a config error (exit 2), as for a bad key.
pub fn arg_error(msg: String) -> crate::error::Error {
    crate::config::ConfigError::Invalid {
        path: "calibrate".into(),
        msg,
    }
    .into()
}

/// The largest weight `--simulate` takes: far past any useful tilt (the
/// target is then a point), and it keeps the file name short.
pub const MAX_SIMULATED_WEIGHT: f64 = 1e9;

fn validate(args: &CalibrateArgs) -> Result<()> {
    if args.trials.is_empty() {
        return Err(arg_error(
            "calibrate needs at least one trial (CONFIG with --measured)".into(),
        ));
    }
    if args.trials.iter().all(|t| t.held_out) {
        return Err(arg_error("--hold-out leaves no trial to fit on".into()));
    }
    for (flag, v) in [("--betas", &args.betas), ("--gammas", &args.gammas)] {
        if v.is_empty() || v.iter().any(|x| !x.is_finite() || *x < 0.0) {
            return Err(arg_error(format!(
                "{flag} must be finite values >= 0, got {v:?}"
            )));
        }
        if !v.windows(2).all(|w| w[0] < w[1]) {
            return Err(arg_error(format!(
                "{flag} must be strictly ascending, got {v:?}"
            )));
        }
    }
    if args.samples_per_frame == Some(0) {
        return Err(arg_error("--samples-per-frame must be at least 1".into()));
    }
    if let (Some(f), Some(t)) = (&args.fit_window, &args.test_window) {
        if f.overlaps(t) {
            return Err(arg_error(format!(
                "--fit-window {}:{} and --test-window {}:{} overlap: a frame cannot both choose the weights and test them",
                f.t0, f.t1, t.t0, t.t1
            )));
        }
    }
    Ok(())
}

/// Refuses a split that leaves no frame to fit on, or windows that leave
/// no frame to test on.
fn require_roles(trials: &[Prepared], args: &CalibrateArgs) -> Result<()> {
    let count = |r: Role| {
        trials
            .iter()
            .flat_map(|t| t.contexts.values())
            .filter(|(_, role)| *role == r)
            .count()
    };
    if count(Role::Fit) == 0 {
        return Err(arg_error(format!(
            "no sampled frame with a measured force is left to fit on{}",
            args.fit_window.map_or(String::new(), |w| format!(
                " in --fit-window {}:{}",
                w.t0, w.t1
            ))
        )));
    }
    if let Some(w) = args.test_window.or(args.fit_window) {
        if count(Role::HeldOut) == 0 {
            return Err(arg_error(format!(
                "the windows leave no frame with a measured force to test on (window {}:{})",
                w.t0, w.t1
            )));
        }
    }
    Ok(())
}

/// "beta=B" or "beta=B gamma=G" (γ shown when the grid has a load term).
pub fn weights_label(beta: f64, gamma: f64, with_gamma: bool) -> String {
    if with_gamma {
        format!("beta={beta} gamma={gamma}")
    } else {
        format!("beta={beta}")
    }
}

fn eval_line(e: &Evaluation) -> String {
    let held = if e.held_out.frames == 0 {
        String::new()
    } else {
        format!(
            ", held-out {:.4} BW (inside q05-q95 {:.2})",
            e.held_out.crps_bw, e.held_out.inside_q05_q95
        )
    };
    let (nc, ns) = e.trials.iter().fold((0, 0), |(c, s), t| {
        (c + t.frames_converged, s + t.frames_sampled)
    });
    format!(
        "calibrate: {} ({}): CRPS fit {:.4} BW{held}; {nc}/{ns} frames converged",
        weights_label(e.beta, e.gamma, e.gamma > 0.0),
        e.stage,
        e.fit.crps_bw
    )
}
