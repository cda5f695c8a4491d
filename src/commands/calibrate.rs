//! `musclespace calibrate`: one tilt β for a set of trials, chosen by the
//! CRPS of the sampled joint-force distribution against a measured force.
//!
//! Each trial (a run config and its measured force) is solved once; for
//! every β the same chains (same seed: common random numbers, so score
//! differences between β are not seed noise) sample the target exp(−β J),
//! the chosen joint's contact force of every draw is kept per frame, and the
//! frame's CRPS against the measured force is averaged over the frames. A
//! grid of β is refined around its best point by bisection in log β.

use crate::config::LoadedConfig;
use crate::inputs::measured::ForceUnit;
use crate::pipeline::sample::{DrawWriter, FrameRun, RunTargets};
use crate::pipeline::spec::{MeasuredSpec, ReduceSpec, RunSpec};
use crate::pipeline::SolveOutcome;
use crate::progress::ProgressMode;
use crate::reducers::{joint_force_kernel, FrameContext};
use crate::static_opt::FrameStatus;
use crate::stream::Precision;
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The β grid when `--betas` is not given.
pub const DEFAULT_BETAS: &[f64] = &[0.0, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0];
/// Bisection steps after the grid when `--refine` is not given.
pub const DEFAULT_REFINE: usize = 3;
/// A bracket narrower than this ratio (upper / lower β) is not split again.
const MIN_BRACKET_RATIO: f64 = 1.05;

/// One trial: a run config and the force measured on that trial.
#[derive(Debug, Clone)]
pub struct Trial {
    pub config: PathBuf,
    pub measured: PathBuf,
    /// Scored only, not fitted on.
    pub held_out: bool,
}

#[derive(Debug, Clone)]
pub struct CalibrateArgs {
    pub trials: Vec<Trial>,
    pub joint: String,
    pub unit: ForceUnit,
    /// The grid, ascending, every value ≥ 0.
    pub betas: Vec<f64>,
    pub refine: usize,
    /// Overrides every trial's `sampling.samples_per_frame`.
    pub samples_per_frame: Option<u64>,
}

/// The scores of one trial at one β.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrialScore {
    /// Mean over the scored frames of the CRPS, BW.
    pub crps_bw: f64,
    /// (frame index, time s, measured N, CRPS N, q05 N, median N, q95 N).
    pub frames: Vec<FrameScore>,
    pub frames_converged: usize,
    pub frames_sampled: usize,
    pub max_rhat: f64,
    pub min_ess_bulk: f64,
    /// Means over the sampled frames of the frame means of J and of the
    /// distance to J_act.
    pub mean_j: f64,
    pub mean_distance_j_act: f64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct FrameScore {
    pub frame_idx: usize,
    pub time_s: f64,
    pub measured_n: f64,
    pub crps_n: f64,
    pub q05_n: f64,
    pub median_n: f64,
    pub q95_n: f64,
}

/// Every trial's score at one β, and the pooled fit and held-out scores.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Evaluation {
    pub beta: f64,
    /// "grid" or "refine".
    pub stage: &'static str,
    pub trials: Vec<TrialScore>,
    /// Mean CRPS over every frame of the fitted trials, BW.
    pub crps_fit_bw: f64,
    /// The same over the held-out trials (NaN without any).
    pub crps_held_out_bw: f64,
}

impl Evaluation {
    /// Every sampled frame of every trial passed the convergence targets.
    pub fn converged(&self) -> bool {
        self.trials
            .iter()
            .all(|t| t.frames_converged == t.frames_sampled)
    }
}

/// The outcome: every evaluation (ascending β) and the chosen one.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub evaluations: Vec<Evaluation>,
    /// Index into `evaluations` of the lowest fit score.
    pub best: usize,
    /// The evaluated β on either side of the best (the minimum lies between
    /// them, up to the score's Monte Carlo noise).
    pub bracket: (f64, f64),
    /// The best β is the grid's first or last point: widen the grid.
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

/// A trial, solved once and reused for every β.
struct Prepared {
    lc: LoadedConfig,
    solved: Option<SolveOutcome>,
    contexts: BTreeMap<usize, FrameContext>,
    held_out: bool,
}

/// Runs the calibration; `log` gets one line per evaluation.
pub fn calibrate(args: &CalibrateArgs, log: &mut dyn FnMut(String)) -> Result<Calibration> {
    validate(args)?;
    let mut trials = args
        .trials
        .iter()
        .map(|t| prepare(t, args))
        .collect::<Result<Vec<_>>>()?;
    let mut evals: Vec<Evaluation> = Vec::new();
    for &b in &args.betas {
        let e = evaluate(&mut trials, b, "grid")?;
        log(eval_line(&e));
        evals.push(e);
    }
    for _ in 0..args.refine {
        let i = best_of(&evals);
        let mut next = Vec::new();
        if i > 0 {
            next.extend(midpoint(evals[i - 1].beta, evals[i].beta));
        }
        if i + 1 < evals.len() {
            next.extend(midpoint(evals[i].beta, evals[i + 1].beta));
        }
        if next.is_empty() {
            break;
        }
        for b in next {
            let e = evaluate(&mut trials, b, "refine")?;
            log(eval_line(&e));
            let at = evals.partition_point(|x| x.beta < b);
            evals.insert(at, e);
        }
    }
    let best = best_of(&evals);
    let lo = evals[best.saturating_sub(1)].beta;
    let hi = evals[(best + 1).min(evals.len() - 1)].beta;
    let grid = &args.betas;
    let b = evals[best].beta;
    Ok(Calibration {
        at_edge: grid.len() > 1 && (b <= grid[0] || b >= grid[grid.len() - 1]),
        evaluations: evals,
        best,
        bracket: (lo, hi),
    })
}

fn validate(args: &CalibrateArgs) -> Result<()> {
    if args.trials.is_empty() {
        bail!("calibrate needs at least one trial (CONFIG with --measured)");
    }
    if args.trials.iter().all(|t| t.held_out) {
        bail!("--hold-out leaves no trial to fit on");
    }
    let b = &args.betas;
    if b.is_empty() || b.iter().any(|x| !x.is_finite() || *x < 0.0) {
        bail!("--betas must be finite values >= 0, got {b:?}");
    }
    if !b.windows(2).all(|w| w[0] < w[1]) {
        bail!("--betas must be strictly ascending, got {b:?}");
    }
    if args.samples_per_frame == Some(0) {
        bail!("--samples-per-frame must be at least 1");
    }
    Ok(())
}

/// The split point of `[lo, hi]` in log β (arithmetic when `lo` is 0), or
/// none when the bracket is already narrow.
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
        let b = evals[best].crps_fit_bw;
        if e.crps_fit_bw < b || (b.is_nan() && !e.crps_fit_bw.is_nan()) {
            best = i;
        }
    }
    best
}

fn eval_line(e: &Evaluation) -> String {
    let held = if e.crps_held_out_bw.is_nan() {
        String::new()
    } else {
        format!(", held-out {:.4} BW", e.crps_held_out_bw)
    };
    let (nc, ns) = e.trials.iter().fold((0, 0), |(c, s), t| {
        (c + t.frames_converged, s + t.frames_sampled)
    });
    format!(
        "calibrate: beta={} ({}): CRPS fit {:.4} BW{held}; {nc}/{ns} frames converged",
        e.beta, e.stage, e.crps_fit_bw
    )
}

/// Loads a trial with the calibration's overrides (joint, measured force,
/// draw count), solves it and builds its frames' joint maps.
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
    let mut lc = LoadedConfig::load(config)?;
    let cfg = &mut lc.config;
    let Some(s) = cfg.sampling.as_mut() else {
        bail!(
            "{}: calibrate needs a [sampling] table (see `musclespace config template`)",
            config.display()
        );
    };
    if let Some(n) = args.samples_per_frame {
        s.samples_per_frame = n;
    }
    // The largest β must be a valid tilt for this config (its walk).
    s.tilt = args.betas.last().copied();
    lc.validate().with_context(|| {
        format!(
            "{}: cannot sample a tilted target (calibrate sets sampling.tilt)",
            config.display()
        )
    })?;
    let measured = measured
        .map(|m| std::path::absolute(m).with_context(|| format!("resolving {}", m.display())))
        .transpose()?;
    let mut rc = lc.config.reduce.clone();
    rc.joints = Some(vec![args.joint.clone()]);
    rc.met_joint = Some(args.joint.clone());
    let spec = RunSpec::new(&lc)?;
    let solved = crate::pipeline::solve(&spec.solve, ProgressMode::None)?;
    let sampled: Vec<usize> = (0..solved.solutions.len())
        .filter(|&k| solved.solutions[k].status == FrameStatus::Optimal)
        .collect();
    let rs = ReduceSpec {
        reduce: &rc,
        measured: measured.as_ref().map(|m| MeasuredSpec {
            file: m.clone(),
            unit: args.unit,
            joint: Some(args.joint.clone()),
        }),
    };
    let (ctx, _) = crate::commands::reduce::contexts(&solved, &rs, &sampled)
        .with_context(|| format!("{}", config.display()))?;
    let contexts: BTreeMap<usize, FrameContext> = ctx
        .into_iter()
        .filter(|c| measured.is_none() || c.measured_force_n.is_some())
        .map(|c| (c.frame_idx, c))
        .collect();
    if contexts.is_empty() {
        let m = measured
            .as_ref()
            .map_or("the measured file".into(), |m| m.display().to_string());
        bail!(
            "{}: no sampled frame lies in the time range of {m}",
            config.display()
        );
    }
    Ok(Prepared {
        lc,
        solved: Some(solved),
        contexts,
        held_out,
    })
}

/// Every trial sampled at `beta`, scored.
fn evaluate(trials: &mut [Prepared], beta: f64, stage: &'static str) -> Result<Evaluation> {
    let scores = trials
        .iter_mut()
        .map(|t| score_trial(t, beta))
        .collect::<Result<Vec<_>>>()?;
    let pooled = |held: bool| {
        let (mut sum, mut n) = (0.0, 0usize);
        for (t, s) in trials.iter().zip(&scores) {
            if t.held_out == held {
                for f in &s.frames {
                    let bw = t.contexts[&f.frame_idx].body_weight_n;
                    sum += f.crps_n / bw;
                    n += 1;
                }
            }
        }
        if n == 0 {
            f64::NAN
        } else {
            sum / n as f64
        }
    };
    Ok(Evaluation {
        beta,
        stage,
        crps_fit_bw: pooled(false),
        crps_held_out_bw: pooled(true),
        trials: scores,
    })
}

/// Samples one trial at `beta` and scores its frames.
fn score_trial(t: &mut Prepared, beta: f64) -> Result<TrialScore> {
    let (forces, mut score) = sample_forces(t, beta, None)?;
    let mut sum_bw = 0.0;
    for (f, mut x) in forces {
        let c = &t.contexts[&f];
        let y = c
            .measured_force_n
            .expect("only frames with a measured force");
        x.sort_by(f64::total_cmp);
        let q = |p: f64| x[((x.len() - 1) as f64 * p).round() as usize];
        let fs = FrameScore {
            frame_idx: f,
            time_s: c.time_s,
            measured_n: y,
            crps_n: crps(&x, y),
            q05_n: q(0.05),
            median_n: q(0.5),
            q95_n: q(0.95),
        };
        sum_bw += fs.crps_n / c.body_weight_n;
        score.frames.push(fs);
    }
    score.crps_bw = sum_bw / score.frames.len().max(1) as f64;
    Ok(score)
}

/// Samples a prepared trial at `beta` (with `seed` instead of the config's,
/// if given): the joint force of every draw per frame index, in stream
/// order, and the diagnostics part of the trial's score.
fn sample_forces(
    t: &mut Prepared,
    beta: f64,
    seed: Option<u64>,
) -> Result<(BTreeMap<usize, Vec<f64>>, TrialScore)> {
    let mut lc = t.lc.clone();
    if let Some(s) = lc.config.sampling.as_mut() {
        s.tilt = Some(beta);
        s.seed = seed.unwrap_or(s.seed);
    }
    let spec = RunSpec::new(&lc)?;
    let solved = t
        .solved
        .take()
        .expect("a trial's solve is returned after each β");
    let mut forces = ForceCollector {
        contexts: &t.contexts,
        forces: BTreeMap::new(),
    };
    let out = crate::pipeline::sample::sample(
        &spec,
        solved,
        ProgressMode::None,
        RunTargets {
            reduction: None,
            writer: Some(&mut forces),
            precision: Precision::F64,
        },
    )
    .with_context(|| format!("{} at beta = {beta}", t.lc.path.display()))?;
    let score = trial_score(&out.frames);
    t.solved = Some(out.solved);
    Ok((forces.forces, score))
}

/// A simulated reference: per sampled frame, the joint force of one draw
/// (the last of the frame's last chain) from the target exp(−β J) of
/// `config`, sampled with `seed`. Its rows are `(time s, force N)`.
pub fn simulate_reference(
    config: &Path,
    args: &CalibrateArgs,
    beta: f64,
    seed: u64,
) -> Result<Vec<(f64, f64)>> {
    let mut t = prepare_with(config, None, false, args)?;
    let (forces, _) = sample_forces(&mut t, beta, Some(seed))?;
    Ok(forces
        .iter()
        .filter_map(|(f, x)| Some((t.contexts[f].time_s, *x.last()?)))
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
        mean_distance_j_act: 0.0,
    };
    for fr in frames {
        if let FrameRun::Sampled {
            diagnostics,
            reports,
            mean_j,
            mean_distance,
            ..
        } = fr
        {
            let v = crate::commands::run::FrameVerdict::of(diagnostics, reports);
            s.frames_sampled += 1;
            s.frames_converged += usize::from(v.converged());
            s.max_rhat = s.max_rhat.max(v.max_rhat);
            s.min_ess_bulk = s.min_ess_bulk.min(v.min_ess_bulk);
            s.mean_j += mean_j;
            s.mean_distance_j_act += mean_distance;
        }
    }
    let n = s.frames_sampled.max(1) as f64;
    s.mean_j /= n;
    s.mean_distance_j_act /= n;
    s
}

/// Keeps the chosen joint's force magnitude of every draw, per frame.
struct ForceCollector<'a> {
    contexts: &'a BTreeMap<usize, FrameContext>,
    forces: BTreeMap<usize, Vec<f64>>,
}

impl DrawWriter for ForceCollector<'_> {
    fn write_batch(&mut self, frame_idx: usize, _: usize, _: u64, rows: &[f64]) -> Result<()> {
        let Some(c) = self.contexts.get(&frame_idx) else {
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

/// Writes `calibration.csv` (the score curve), `calibration_trials.csv`,
/// `calibration_frames.csv` (each frame at the chosen β),
/// `calibration.json` and `calibration.png` into `dir`.
pub fn write(c: &Calibration, args: &CalibrateArgs, dir: &Path) -> Result<Vec<PathBuf>> {
    use crate::output::write_atomic;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut written = Vec::new();
    let mut put = |name: &str, bytes: &[u8]| -> Result<()> {
        let p = dir.join(name);
        write_atomic(&p, bytes)?;
        written.push(p);
        Ok(())
    };
    put("calibration.csv", curve_csv(c).as_bytes())?;
    put("calibration_trials.csv", trials_csv(c, args).as_bytes())?;
    put("calibration_frames.csv", frames_csv(c, args).as_bytes())?;
    put(
        "calibration.json",
        serde_json::to_string_pretty(&summary_json(c, args))?.as_bytes(),
    )?;
    let png = dir.join("calibration.png");
    crate::plot::calibration_curve(
        &curve_points(c),
        c.evaluations[c.best].beta,
        &args.joint,
        &png,
    )?;
    written.push(png);
    crate::output::flush_written();
    Ok(written)
}

fn curve_points(c: &Calibration) -> crate::plot::CalibrationCurve {
    crate::plot::CalibrationCurve {
        beta: c.evaluations.iter().map(|e| e.beta).collect(),
        fit: c.evaluations.iter().map(|e| e.crps_fit_bw).collect(),
        held_out: c.evaluations.iter().map(|e| e.crps_held_out_bw).collect(),
    }
}

fn curve_csv(c: &Calibration) -> String {
    let mut s = String::from(
        "beta,stage,crps_fit_bw,crps_held_out_bw,mean_j,mean_distance_j_act,max_rhat,min_ess_bulk,frames_converged,frames_sampled,chosen\n",
    );
    for (i, e) in c.evaluations.iter().enumerate() {
        let n = e.trials.len() as f64;
        let mean = |f: fn(&TrialScore) -> f64| e.trials.iter().map(f).sum::<f64>() / n;
        let max_rhat = e.trials.iter().map(|t| t.max_rhat).fold(f64::NAN, f64::max);
        let min_ess = e
            .trials
            .iter()
            .map(|t| t.min_ess_bulk)
            .fold(f64::NAN, f64::min);
        let (nc, ns) = e.trials.iter().fold((0, 0), |(a, b), t| {
            (a + t.frames_converged, b + t.frames_sampled)
        });
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{nc},{ns},{}\n",
            e.beta,
            e.stage,
            e.crps_fit_bw,
            e.crps_held_out_bw,
            mean(|t| t.mean_j),
            mean(|t| t.mean_distance_j_act),
            max_rhat,
            min_ess,
            u8::from(i == c.best)
        ));
    }
    s
}

fn trials_csv(c: &Calibration, args: &CalibrateArgs) -> String {
    let mut s = String::from(
        "beta,trial,role,config,crps_bw,frames_scored,mean_distance_j_act,frames_converged,frames_sampled\n",
    );
    for e in &c.evaluations {
        for (k, (t, sc)) in args.trials.iter().zip(&e.trials).enumerate() {
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{}\n",
                e.beta,
                k + 1,
                role(t),
                csv_path(&t.config),
                sc.crps_bw,
                sc.frames.len(),
                sc.mean_distance_j_act,
                sc.frames_converged,
                sc.frames_sampled
            ));
        }
    }
    s
}

fn frames_csv(c: &Calibration, args: &CalibrateArgs) -> String {
    let e = &c.evaluations[c.best];
    let mut s =
        String::from("beta,trial,role,frame,time_s,measured_n,crps_n,q05_n,median_n,q95_n\n");
    for (k, (t, sc)) in args.trials.iter().zip(&e.trials).enumerate() {
        for f in &sc.frames {
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{}\n",
                e.beta,
                k + 1,
                role(t),
                f.frame_idx,
                f.time_s,
                f.measured_n,
                f.crps_n,
                f.q05_n,
                f.median_n,
                f.q95_n
            ));
        }
    }
    s
}

fn role(t: &Trial) -> &'static str {
    if t.held_out {
        "held_out"
    } else {
        "fit"
    }
}

fn csv_path(p: &Path) -> String {
    let s = p.display().to_string();
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s
    }
}

fn summary_json(c: &Calibration, args: &CalibrateArgs) -> serde_json::Value {
    let e = &c.evaluations[c.best];
    // The β each held-out trial would have chosen alone, among those evaluated.
    let held_best: Vec<serde_json::Value> = args
        .trials
        .iter()
        .enumerate()
        .filter(|(_, t)| t.held_out)
        .map(|(k, _)| {
            let i = (0..c.evaluations.len())
                .min_by(|&a, &b| {
                    c.evaluations[a].trials[k]
                        .crps_bw
                        .total_cmp(&c.evaluations[b].trials[k].crps_bw)
                })
                .expect("non-empty");
            serde_json::json!({"trial": k + 1, "best_beta": c.evaluations[i].beta})
        })
        .collect();
    serde_json::json!({
        "joint": args.joint,
        "score": "CRPS of the sampled joint-force distribution against the measured force, mean over frames, BW",
        "chosen_beta": e.beta,
        "bracket": [c.bracket.0, c.bracket.1],
        "at_edge_of_grid": c.at_edge,
        "crps_fit_bw": e.crps_fit_bw,
        "crps_held_out_bw": if e.crps_held_out_bw.is_nan() { serde_json::Value::Null } else { e.crps_held_out_bw.into() },
        "converged_at_chosen_beta": e.converged(),
        "converged_everywhere": c.evaluations.iter().all(Evaluation::converged),
        "grid": args.betas,
        "refine_steps": args.refine,
        "samples_per_frame": args.samples_per_frame,
        "trials": args.trials.iter().enumerate().map(|(k, t)| serde_json::json!({
            "trial": k + 1,
            "config": t.config.display().to_string(),
            "measured": t.measured.display().to_string(),
            "role": role(t),
        })).collect::<Vec<_>>(),
        "held_out_best_beta": held_best,
    })
}

/// Redraws `dir/calibration.png` from the `calibration.csv` and
/// `calibration.json` a calibration wrote there.
pub fn replot(dir: &Path) -> Result<PathBuf> {
    let (csv, json) = (dir.join("calibration.csv"), dir.join("calibration.json"));
    let read =
        |p: &Path| std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()));
    let j: serde_json::Value = serde_json::from_str(&read(&json)?)
        .with_context(|| format!("{}: not JSON", json.display()))?;
    let chosen = j["chosen_beta"]
        .as_f64()
        .with_context(|| format!("{}: no number 'chosen_beta'", json.display()))?;
    let joint = j["joint"].as_str().unwrap_or("").to_string();
    let text = read(&csv)?;
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |k: &str| {
        head.iter()
            .position(|h| *h == k)
            .with_context(|| format!("{}: no column '{k}'", csv.display()))
    };
    let (cb, cf, ch) = (col("beta")?, col("crps_fit_bw")?, col("crps_held_out_bw")?);
    let mut curve = crate::plot::CalibrationCurve {
        beta: Vec::new(),
        fit: Vec::new(),
        held_out: Vec::new(),
    };
    for (i, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        let num = |c: usize| -> Result<f64> {
            cells.get(c).and_then(|v| v.parse().ok()).with_context(|| {
                format!(
                    "{}: line {}: column {} is not a number",
                    csv.display(),
                    i + 2,
                    head[c]
                )
            })
        };
        curve.beta.push(num(cb)?);
        curve.fit.push(num(cf)?);
        curve.held_out.push(num(ch)?);
    }
    let png = dir.join("calibration.png");
    crate::plot::calibration_curve(&curve, chosen, &joint, &png)?;
    Ok(png)
}
