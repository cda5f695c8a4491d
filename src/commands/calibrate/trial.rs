//! One trial of a calibration: prepared once (solved, its frames'
//! polytopes and starts cached, its scored frames' contexts built), then
//! sampled and scored at each weight pair with the same chains.

use super::*;
use crate::config::{LoadedConfig, Overrides, TiltConfig, TiltTerms};
use crate::error::Context;
use crate::pipeline::sample::{DrawWriter, FrameRun, RunTargets};
use crate::pipeline::spec::{MeasuredSpec, ReduceSpec, RunPlan};
use crate::pipeline::SolveOutcome;
use crate::progress::ProgressMode;
use crate::reducers::{joint_force_kernel, FrameContext};
use crate::static_opt::FrameStatus;
use crate::stream::Precision;
use std::collections::BTreeMap;
use std::path::Path;

/// A trial, solved once and reused for every weight pair.
pub(super) struct Prepared {
    lc: LoadedConfig,
    solved: Option<SolveOutcome>,
    /// Its frames' polytopes, bases and starts, prepared once for every
    /// weight pair (they do not depend on the tilt).
    frames: crate::pipeline::prepare::FrameCache,
    /// The scored frames' contexts and roles.
    pub(super) contexts: BTreeMap<usize, (FrameContext, Role)>,
}

/// `sampling.tilt` at (β, γ): the effort-only form at γ = 0 (the same
/// draws as `tilt = β`), else both terms with γ on `joint`.
pub(super) fn tilt_at(joint: &str, beta: f64, gamma: f64) -> TiltConfig {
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
pub(super) fn prepare(t: &Trial, args: &CalibrateArgs) -> Result<Prepared> {
    prepare_with(&t.config, Some(&t.measured), t.held_out, args)
}

/// [`prepare`] with the measured force optional (without it, every sampled
/// frame is kept: a simulated reference).
pub(super) fn prepare_with(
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
pub(super) fn validate_grid(lc: &LoadedConfig, args: &CalibrateArgs, config: &Path) -> Result<()> {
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
pub(super) fn evaluate(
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
pub(super) fn pool(trials: &[Prepared], scores: &[TrialScore], role: Role) -> SetScore {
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
pub(super) fn score_trial(
    t: &mut Prepared,
    args: &CalibrateArgs,
    w: (f64, f64),
) -> Result<TrialScore> {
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
pub(super) fn sample_forces(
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
pub(super) fn trial_score(frames: &[FrameRun]) -> TrialScore {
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
pub(super) struct ForceCollector<'a> {
    contexts: &'a BTreeMap<usize, (FrameContext, Role)>,
    forces: BTreeMap<usize, Vec<f64>>,
}

impl DrawWriter for ForceCollector<'_> {
    fn write_batch(&mut self, frame_idx: usize, _: usize, _: u64, rows: &[f64]) -> Result<()> {
        let Some((c, _)) = self.contexts.get(&frame_idx) else {
            return Ok(());
        };
        let (m, j, gs) = (c.n_muscles, &c.joints[0], c.scaled_g(0));
        let out = self.forces.entry(frame_idx).or_default();
        for row in rows.chunks_exact(c.n_cols) {
            let f = joint_force_kernel(&j.f0, &gs, &row[..m]);
            out.push((f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt());
        }
        Ok(())
    }
}
