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

mod write;

pub use write::{replot, write};

use crate::config::{LoadedConfig, Overrides, TiltConfig, TiltTerms};
use crate::error::{Context, Result};
use crate::inputs::measured::ForceUnit;
use crate::pipeline::sample::{DrawWriter, FrameRun, RunTargets};
use crate::pipeline::spec::{MeasuredSpec, ReduceSpec, RunPlan};
use crate::pipeline::SolveOutcome;
use crate::progress::ProgressMode;
use crate::reducers::{joint_force_kernel, FrameContext};
use crate::static_opt::FrameStatus;
use crate::stream::Precision;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The β grid when `--betas` is not given.
pub const DEFAULT_BETAS: &[f64] = &[0.0, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0];
/// The γ grid when `--gammas` is not given: the effort-only tilt.
pub const DEFAULT_GAMMAS: &[f64] = &[0.0];
/// Bisection steps after the grid when `--refine` is not given.
pub const DEFAULT_REFINE: usize = 3;
/// A bracket narrower than this ratio (upper / lower weight) is not split again.
const MIN_BRACKET_RATIO: f64 = 1.05;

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

/// A trial, solved once and reused for every weight pair.
struct Prepared {
    lc: LoadedConfig,
    solved: Option<SolveOutcome>,
    /// Its frames' polytopes, bases and starts, prepared once for every
    /// weight pair (they do not depend on the tilt).
    frames: crate::pipeline::prepare::FrameCache,
    /// The scored frames' contexts and roles.
    contexts: BTreeMap<usize, (FrameContext, Role)>,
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

/// Every evaluated β (`by_beta`) or γ, ascending, once each.
fn axis_of(evals: &[Evaluation], by_beta: bool) -> Vec<f64> {
    let mut v: Vec<f64> = evals
        .iter()
        .map(|e| if by_beta { e.beta } else { e.gamma })
        .collect();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

/// The values of `axis` on either side of `v` (`v` itself at an end).
fn neighbours(axis: &[f64], v: f64) -> (f64, f64) {
    let i = axis.iter().position(|&x| x == v).unwrap_or(0);
    (axis[i.saturating_sub(1)], axis[(i + 1).min(axis.len() - 1)])
}

/// The next weight pairs to evaluate: the midpoints between the best and
/// its neighbours among every evaluated β (at the best γ), then among every
/// evaluated γ (at the best β); pairs already evaluated are skipped.
fn refinement(evals: &[Evaluation]) -> Vec<(f64, f64)> {
    let e = &evals[best_of(evals)];
    let mut next: Vec<(f64, f64)> = Vec::new();
    for by_beta in [true, false] {
        let axis = axis_of(evals, by_beta);
        let (fixed, v) = if by_beta {
            (e.gamma, e.beta)
        } else {
            (e.beta, e.gamma)
        };
        let i = axis.iter().position(|&x| x == v).unwrap_or(0);
        let mut mids = Vec::new();
        if i > 0 {
            mids.extend(midpoint(axis[i - 1], axis[i]));
        }
        if i + 1 < axis.len() {
            mids.extend(midpoint(axis[i], axis[i + 1]));
        }
        for m in mids {
            let w = if by_beta { (m, fixed) } else { (fixed, m) };
            let seen = evals.iter().any(|x| (x.beta, x.gamma) == w);
            if !seen && !next.contains(&w) {
                next.push(w);
            }
        }
    }
    next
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

/// The split point of `[lo, hi]` in log scale (arithmetic when `lo` is 0),
/// or none when the bracket is already narrow.
fn midpoint(lo: f64, hi: f64) -> Option<f64> {
    if lo <= 0.0 {
        return Some(0.5 * hi).filter(|&m| m > 0.0 && m < hi);
    }
    (hi / lo > MIN_BRACKET_RATIO).then(|| (lo * hi).sqrt())
}

/// Index of the lowest fit score (the first on ties; NaN never wins).
fn best_of(evals: &[Evaluation]) -> usize {
    let mut best = 0;
    for (i, e) in evals.iter().enumerate() {
        let b = evals[best].fit.crps_bw;
        if e.fit.crps_bw < b || (b.is_nan() && !e.fit.crps_bw.is_nan()) {
            best = i;
        }
    }
    best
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

/// `sampling.tilt` at (β, γ): the effort-only form at γ = 0 (the same
/// draws as `tilt = β`), else both terms with γ on `joint`.
fn tilt_at(joint: &str, beta: f64, gamma: f64) -> TiltConfig {
    if gamma > 0.0 {
        TiltConfig::Terms(TiltTerms {
            effort: beta,
            joint_load: [(joint.to_string(), gamma)].into_iter().collect(),
        })
    } else {
        TiltConfig::Effort(beta)
    }
}

/// Loads a trial with the calibration's overrides (joint, measured force,
/// draw count), solves it and builds its scored frames' joint maps.
fn prepare(t: &Trial, args: &CalibrateArgs) -> Result<Prepared> {
    prepare_with(&t.config, Some(&t.measured), t.held_out, args)
}

/// [`prepare`] with the measured force optional (without it, every sampled
/// frame is kept: a simulated reference).
fn prepare_with(
    config: &Path,
    measured: Option<&Path>,
    held_out: bool,
    args: &CalibrateArgs,
) -> Result<Prepared> {
    let lc = LoadedConfig::load(config)?;
    // A config without [sampling] is refused before the overrides add one.
    RunPlan::from_config(&lc, &Overrides::new())?;
    let mut o = Overrides::new();
    if let Some(n) = args.samples_per_frame {
        o = o.samples_per_frame(n)?;
    }
    let spec = RunPlan::from_config(&lc, &o)?;
    let lc = spec.config();
    validate_grid(lc, args, config)?;
    let measured = measured
        .map(|m| std::path::absolute(m).with_context(|| format!("resolving {}", m.display())))
        .transpose()?;
    let mut rc = lc.config.reduce.clone();
    rc.joints = Some(vec![args.joint.clone()]);
    rc.met_joint = Some(args.joint.clone());
    let solved = crate::pipeline::solve(&spec.solve(), ProgressMode::None)?;
    let sampled: Vec<usize> = (0..solved.solutions.len())
        .filter(|&k| solved.solutions[k].status == FrameStatus::Optimal)
        .collect();
    let rs = ReduceSpec {
        config: lc.path.clone(),
        reduce: &rc,
        measured: measured.as_ref().map(|m| MeasuredSpec {
            file: m.clone(),
            unit: args.unit,
            joint: Some(args.joint.clone()),
        }),
    };
    let (ctx, _) = crate::pipeline::reduce::contexts(&solved, &rs, &sampled)
        .with_context(|| format!("{}", config.display()))?;
    let contexts: BTreeMap<usize, (FrameContext, Role)> = ctx
        .into_iter()
        .filter(|c| measured.is_none() || c.measured_force_n.is_some())
        .filter_map(|c| {
            let role = if measured.is_none() {
                Role::Fit
            } else {
                role_of(args, held_out, c.time_s)?
            };
            Some((c.frame_idx, (c, role)))
        })
        .collect();
    if contexts.is_empty() && measured.is_some() {
        return Err(arg_error(format!(
            "{}: no sampled frame lies in the time range of {}{}",
            config.display(),
            measured
                .as_ref()
                .map_or(String::new(), |m| m.display().to_string()),
            if args.fit_window.is_some() || args.test_window.is_some() {
                " and in the windows"
            } else {
                ""
            }
        )));
    }
    Ok(Prepared {
        lc: lc.clone(),
        solved: Some(solved),
        frames: Default::default(),
        contexts,
    })
}

/// Every corner of the grid must be a valid tilt for this config (its walk).
fn validate_grid(lc: &LoadedConfig, args: &CalibrateArgs, config: &Path) -> Result<()> {
    for &g in [args.gammas.first(), args.gammas.last()].iter().flatten() {
        for &b in [args.betas.first(), args.betas.last()].iter().flatten() {
            let tilt = Overrides::new().tilt(&tilt_at(&args.joint, *b, *g));
            lc.with_overrides(&tilt).with_context(|| {
                format!(
                    "{}: cannot sample the tilted target at beta = {b}, gamma = {g} (calibrate sets sampling.tilt)",
                    config.display()
                )
            })?;
        }
    }
    Ok(())
}

/// Every trial sampled at `w` = (β, γ), scored.
fn evaluate(
    trials: &mut [Prepared],
    args: &CalibrateArgs,
    w: (f64, f64),
    stage: &'static str,
) -> Result<Evaluation> {
    let scores = trials
        .iter_mut()
        .map(|t| score_trial(t, args, w))
        .collect::<Result<Vec<_>>>()?;
    let pooled = |role: Role| pool(trials, &scores, role);
    Ok(Evaluation {
        beta: w.0,
        gamma: w.1,
        stage,
        fit: pooled(Role::Fit),
        held_out: pooled(Role::HeldOut),
        trials: scores,
    })
}

/// The scores of `role`'s frames over every trial.
fn pool(trials: &[Prepared], scores: &[TrialScore], role: Role) -> SetScore {
    let (mut sum, mut n, mut inside, mut within) = (0.0, 0usize, 0usize, 0usize);
    for (t, s) in trials.iter().zip(scores) {
        for f in s.frames.iter().filter(|f| f.role == role) {
            sum += f.crps_n / t.contexts[&f.frame_idx].0.body_weight_n;
            n += 1;
            inside += usize::from(f.q05_n <= f.measured_n && f.measured_n <= f.q95_n);
            within += usize::from(f.min_n <= f.measured_n && f.measured_n <= f.max_n);
        }
    }
    let share = |k: usize| {
        if n == 0 {
            f64::NAN
        } else {
            k as f64 / n as f64
        }
    };
    SetScore {
        frames: n,
        crps_bw: if n == 0 { f64::NAN } else { sum / n as f64 },
        inside_q05_q95: share(inside),
        inside_min_max: share(within),
    }
}

/// Samples one trial at `w` and scores its frames.
fn score_trial(t: &mut Prepared, args: &CalibrateArgs, w: (f64, f64)) -> Result<TrialScore> {
    let (forces, mut score) = sample_forces(t, &args.joint, w, None)?;
    let mut sum_bw = 0.0;
    for (f, mut x) in forces {
        let (c, role) = &t.contexts[&f];
        let y = c
            .measured_force_n
            .expect("only frames with a measured force");
        x.sort_by(f64::total_cmp);
        let q = |p: f64| x[((x.len() - 1) as f64 * p).round() as usize];
        let fs = FrameScore {
            frame_idx: f,
            time_s: c.time_s,
            role: *role,
            measured_n: y,
            crps_n: crps(&x, y),
            min_n: x[0],
            q05_n: q(0.05),
            median_n: q(0.5),
            q95_n: q(0.95),
            max_n: x[x.len() - 1],
            body_weight_n: c.body_weight_n,
        };
        sum_bw += fs.crps_n / c.body_weight_n;
        score.frames.push(fs);
    }
    score.crps_bw = sum_bw / score.frames.len().max(1) as f64;
    Ok(score)
}

/// Samples a prepared trial at `w` = (β, γ) (with `seed` instead of the
/// config's, if given): the joint force of every draw per scored frame
/// index, in stream order, and the diagnostics part of the trial's score.
fn sample_forces(
    t: &mut Prepared,
    joint: &str,
    w: (f64, f64),
    seed: Option<u64>,
) -> Result<(BTreeMap<usize, Vec<f64>>, TrialScore)> {
    let mut o = Overrides::new().tilt(&tilt_at(joint, w.0, w.1));
    if let Some(seed) = seed {
        o = o.seed(seed)?;
    }
    let spec = RunPlan::from_config(&t.lc, &o)?;
    let solved = t
        .solved
        .take()
        .expect("a trial's solve is returned after each weight pair");
    let mut forces = ForceCollector {
        contexts: &t.contexts,
        forces: BTreeMap::new(),
    };
    let out = crate::pipeline::sample::sample(
        &spec,
        solved,
        ProgressMode::None,
        RunTargets {
            frames: Some(&t.frames),
            reduction: None,
            writer: Some(&mut forces),
            precision: Precision::F64,
        },
    )
    .with_context(|| format!("{} at beta = {}, gamma = {}", t.lc.path.display(), w.0, w.1))?;
    let score = trial_score(&out.frames);
    t.solved = Some(out.solved);
    Ok((forces.forces, score))
}

/// A simulated reference: per sampled frame, the joint force of one draw
/// (the last of the frame's last chain) from the target at `w` = (β, γ)
/// of `config`, sampled with `seed`. Its rows are `(time s, force N)`.
pub fn simulate_reference(
    config: &Path,
    args: &CalibrateArgs,
    w: (f64, f64),
    seed: u64,
) -> Result<Vec<(f64, f64)>> {
    let mut t = prepare_with(config, None, false, args)?;
    let (forces, _) = sample_forces(&mut t, &args.joint, w, Some(seed))?;
    Ok(forces
        .iter()
        .filter_map(|(f, x)| Some((t.contexts[f].0.time_s, *x.last()?)))
        .collect())
}

/// The diagnostics part of a trial's score (frames filled in by the caller).
fn trial_score(frames: &[FrameRun]) -> TrialScore {
    let mut s = TrialScore {
        crps_bw: f64::NAN,
        frames: Vec::new(),
        frames_converged: 0,
        frames_sampled: 0,
        max_rhat: f64::NAN,
        min_ess_bulk: f64::NAN,
        mean_j: 0.0,
        mean_load_sq_bw2: 0.0,
        mean_distance_j_act: 0.0,
    };
    let mut load_terms = 0usize;
    for fr in frames {
        if let FrameRun::Sampled {
            diagnostics,
            reports,
            mean_j,
            mean_distance,
            mean_loads,
            ..
        } = fr
        {
            let v = crate::pipeline::verdict::FrameVerdict::of(diagnostics, reports);
            s.frames_sampled += 1;
            s.frames_converged += usize::from(v.converged());
            s.max_rhat = s.max_rhat.max(v.max_rhat);
            s.min_ess_bulk = s.min_ess_bulk.min(v.min_ess_bulk);
            s.mean_j += mean_j;
            s.mean_distance_j_act += mean_distance;
            if let Some((_, l)) = mean_loads.first() {
                s.mean_load_sq_bw2 += l;
                load_terms += 1;
            }
        }
    }
    let n = s.frames_sampled.max(1) as f64;
    s.mean_j /= n;
    s.mean_distance_j_act /= n;
    s.mean_load_sq_bw2 = if load_terms == 0 {
        f64::NAN
    } else {
        s.mean_load_sq_bw2 / load_terms as f64
    };
    s
}

/// Keeps the chosen joint's force magnitude of every draw, per scored frame.
struct ForceCollector<'a> {
    contexts: &'a BTreeMap<usize, (FrameContext, Role)>,
    forces: BTreeMap<usize, Vec<f64>>,
}

impl DrawWriter for ForceCollector<'_> {
    fn write_batch(&mut self, frame_idx: usize, _: usize, _: u64, rows: &[f64]) -> Result<()> {
        let Some((c, _)) = self.contexts.get(&frame_idx) else {
            return Ok(());
        };
        let (m, j) = (c.n_muscles, &c.joints[0]);
        let gs: Vec<f64> =
            j.g.chunks_exact(m)
                .flat_map(|row| row.iter().zip(&c.max_force_n).map(|(g, f)| g * f))
                .collect();
        let out = self.forces.entry(frame_idx).or_default();
        for row in rows.chunks_exact(c.n_cols) {
            let f = joint_force_kernel(&j.f0, &gs, &row[..m]);
            out.push((f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt());
        }
        Ok(())
    }
}
