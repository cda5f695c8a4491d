//! `musclespace run`: samples every frame's solution polytope with parallel,
//! reproducible chains and writes per-frame, per-actuator diagnostics.
//!
//! Frames are processed in groups (all chains of a group in parallel on the
//! rayon pool); results are consumed in (frame, chain) order, so every output
//! is identical for any thread count.

use crate::commands::solve;
use crate::config::LoadedConfig;
use crate::output::write_atomic;
use crate::pipeline::sample::{
    inputs_hash, sample_chains, ChainStart, FrameRun, RunOutcome, RunTargets, StartUsed, StopKind,
};
use crate::pipeline::RunSpec;
use crate::pipeline::SolveOutcome;
use crate::progress::ProgressMode;
use crate::reducers::Reduction;
use crate::static_opt::FrameStatus;
use crate::stream::{FrameReference, RunMetadata, SampleWriter, WriterOptions};
use anyhow::{Context, Result};
use musclespace_samplers::{ChainReport, FrameDiagnostics};
use std::path::Path;

/// Convergence targets a frame must meet to count as converged.
pub const RHAT_MAX: f64 = 1.01;
pub const ESS_MIN: f64 = 400.0;
pub use crate::config::MIN_CHAIN_DRAWS;

/// Per-frame summary of the diagnostics (worst actuator).
#[derive(Debug, Clone, Copy)]
pub struct FrameVerdict {
    pub max_rhat: f64,
    pub min_ess_bulk: f64,
    pub min_ess_tail: f64,
    pub max_residual: f64,
    pub max_bound_violation: f64,
    pub residual_failures: u64,
    /// Chains that proposed moves after burn-in but never moved (e.g. a
    /// random-walk step far too large): their draws are one point, so their
    /// ESS and R̂ mean nothing.
    pub stuck_chains: usize,
    /// Fewest draws any chain gave.
    pub min_chain_draws: u64,
}

/// The largest value, NaN if any is NaN (`f64::max` would hide it).
pub fn nan_max(v: impl IntoIterator<Item = f64>, empty: f64) -> f64 {
    v.into_iter().fold(empty, |a, b| {
        if a.is_nan() || b.is_nan() {
            f64::NAN
        } else {
            a.max(b)
        }
    })
}

/// The smallest value, NaN if any is NaN.
pub fn nan_min(v: impl IntoIterator<Item = f64>, empty: f64) -> f64 {
    v.into_iter().fold(empty, |a, b| {
        if a.is_nan() || b.is_nan() {
            f64::NAN
        } else {
            a.min(b)
        }
    })
}

impl FrameVerdict {
    pub fn of(d: &FrameDiagnostics, reports: &[ChainReport]) -> Self {
        FrameVerdict {
            max_rhat: nan_max(d.rhat.iter().copied(), 0.0),
            min_ess_bulk: nan_min(d.ess_bulk.iter().copied(), f64::INFINITY),
            min_ess_tail: nan_min(d.ess_tail.iter().copied(), f64::INFINITY),
            min_chain_draws: reports.iter().map(|r| r.emitted).min().unwrap_or(0),
            max_residual: reports
                .iter()
                .map(|r| r.max_emitted_residual)
                .fold(0.0, f64::max),
            max_bound_violation: reports
                .iter()
                .map(|r| r.max_bound_violation)
                .fold(0.0, f64::max),
            residual_failures: reports.iter().map(|r| r.residual_failures).sum(),
            stuck_chains: reports
                .iter()
                .filter(|r| r.proposed > 0 && r.accepted == 0)
                .count(),
        }
    }
    /// R̂ ≤ [`RHAT_MAX`] and bulk and tail ESS ≥ [`ESS_MIN`] for every
    /// actuator, from at least [`MIN_CHAIN_DRAWS`] draws per chain. Any NaN
    /// diagnostic is not converged.
    pub fn converged(&self) -> bool {
        self.stuck_chains == 0
            && self.min_chain_draws >= MIN_CHAIN_DRAWS
            && self.max_rhat <= RHAT_MAX
            && self.min_ess_bulk >= ESS_MIN
            && self.min_ess_tail >= ESS_MIN
    }
    /// `sampled`, `not_converged`, or `residual_exceeded` (draws beyond the
    /// equality tolerance even after re-projection).
    pub fn status(&self) -> &'static str {
        if self.residual_failures > 0 {
            "residual_exceeded"
        } else if self.stuck_chains > 0 {
            "stuck"
        } else if self.converged() {
            "sampled"
        } else {
            "not_converged"
        }
    }
}

/// `diagnostics.csv`: one row per frame and actuator. ESS, R̂ and MCSE come
/// from an evenly thinned copy of each chain (every `diag_stride`-th kept
/// draw, at most 2000 per chain), so ESS is conservative.
pub fn diagnostics_csv(out: &RunOutcome) -> String {
    let mut s = String::from(
        "frame,time,muscle,mean,mcse_mean,min,max,ess_bulk,ess_tail,rhat,acceptance,diag_stride,\
         frame_max_residual,frame_max_bound_violation,status,walk,stop,frame_draws,stop_rounds,\
         stop_criteria,stop_last_muscles,frame_mean_j,frame_mean_distance_j_act",
    );
    // The tilt's joint-load terms, only when it has some (other tables unchanged).
    for j in &out.load_joints {
        s.push_str(&format!(",frame_mean_load_sq_bw2_{j}"));
    }
    s.push('\n');
    let nan_loads = ",NaN".repeat(out.load_joints.len());
    let names = out.solved.spec.actuator_names();
    for (k, fr) in out.frames.iter().enumerate() {
        let f = out.solved.spec.frames[k];
        let t = out.solved.solutions[k].time_s;
        match fr {
            FrameRun::Sampled {
                diagnostics: d,
                reports,
                walk,
                stop,
                mean_j,
                mean_distance,
                mean_loads,
                ..
            } => {
                let loads: String = mean_loads.iter().map(|(_, v)| format!(",{v:?}")).collect();
                let acc = reports.iter().map(|r| r.acceptance_rate()).sum::<f64>()
                    / reports.len().max(1) as f64;
                let v = FrameVerdict::of(d, reports);
                let last: Vec<&str> = stop.actuators.iter().map(|&i| names[i].as_str()).collect();
                let stop_cols = format!(
                    "{},{},{},{},{},{mean_j:?},{mean_distance:?}{loads}",
                    stop.kind.name(),
                    d.n_draws,
                    stop.rounds,
                    stop.criteria.join(";"),
                    last.join(";")
                );
                // A chain that never moved has no effective draws to count.
                let stat = |x: f64| if v.stuck_chains > 0 { f64::NAN } else { x };
                for (i, n) in names.iter().enumerate() {
                    s.push_str(&format!(
                        "{f},{t:?},{n},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{acc:?},{},{:?},{:?},{},{},{stop_cols}\n",
                        d.mean[i],
                        stat(d.mcse_mean[i]),
                        d.min[i],
                        d.max[i],
                        stat(d.ess_bulk[i]),
                        stat(d.ess_tail[i]),
                        stat(d.rhat[i]),
                        d.thin_stride,
                        v.max_residual,
                        v.max_bound_violation,
                        v.status(),
                        walk.name()
                    ));
                }
            }
            FrameRun::Skipped(why) => {
                for n in &names {
                    s.push_str(&format!(
                        "{f},{t:?},{n},NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN,\"{}\",,,0,0,,,NaN,NaN{nan_loads}\n",
                        why.to_string().replace('"', "'")
                    ));
                }
            }
        }
    }
    s
}

/// `starts.csv` (only with `sampling.warm_start`): how every chain of every
/// sampled frame started, and the burn-in it ran.
pub fn starts_csv(out: &RunOutcome, warm: bool) -> Option<String> {
    if !warm {
        return None;
    }
    let mut s = String::from("frame,time_s,chain,start,lambda,burn_in_steps\n");
    for (k, fr) in out.frames.iter().enumerate() {
        let FrameRun::Sampled { starts, .. } = fr else {
            continue;
        };
        let (f, t) = (out.solved.spec.frames[k], out.solved.solutions[k].time_s);
        for st in starts {
            let lambda = match st.used {
                StartUsed::Warm { lambda } => lambda,
                _ => f64::NAN,
            };
            s.push_str(&format!(
                "{f},{t},{},{},{lambda},{}\n",
                st.chain,
                crate::output::csv_field(&st.used.name()),
                st.burn_in
            ));
        }
    }
    Some(s)
}

/// "  start warm 3/4 burn-in 4300" for a frame with a warm-started chain or
/// a fallback (nothing for a frame that started cold by the rule).
fn start_note(starts: &[ChainStart]) -> String {
    let warm: Vec<&ChainStart> = starts
        .iter()
        .filter(|s| matches!(s.used, StartUsed::Warm { .. }))
        .collect();
    let fallback = starts
        .iter()
        .filter(|s| matches!(s.used, StartUsed::Fallback(_)))
        .count();
    let mut note = String::new();
    if let Some(w) = warm.first() {
        note += &format!(
            "  start warm {}/{} burn-in {}",
            warm.len(),
            starts.len(),
            w.burn_in
        );
    }
    if fallback > 0 {
        note += &format!("  start cold-fallback {fallback}/{}", starts.len());
    }
    note
}

/// One line per frame for the terminal.
pub fn frame_lines(out: &RunOutcome) -> Vec<String> {
    out.frames
        .iter()
        .enumerate()
        .map(|(k, fr)| {
            let f = out.solved.spec.frames[k];
            let t = out.solved.solutions[k].time_s;
            match fr {
                FrameRun::Sampled { diagnostics: d, reports, walk, dim, rank, condition, stop, mean_distance, starts, mean_j, mean_loads, .. } => {
                    let v = FrameVerdict::of(d, reports);
                    let stopped = match stop.kind {
                        StopKind::Fixed => String::new(),
                        k => format!("  stop={} after {} rounds", k.name(), stop.rounds),
                    };
                    let acc = reports.iter().map(|r| r.acceptance_rate()).sum::<f64>() / reports.len().max(1) as f64;
                    let mut stopped = stopped + &start_note(starts);
                    if !mean_loads.is_empty() {
                        // The tilt's terms where the draws sit: J and each (|F_j|/BW)².
                        stopped += &format!("  mean J={mean_j:.3}");
                        for (j, v) in mean_loads {
                            stopped += &format!(" mean (|F_{j}|/BW)^2={v:.3}");
                        }
                    }
                    format!(
                        "frame {f:4} t={t:.4} s  {} d={dim:3} rank={rank:2} cond={condition:.1e}  draws={}  min ESS bulk={:.0} tail={:.0}  max R-hat={:.3}  acceptance={acc:.3}  max |Ax-b|={:.1e}  mean distance to J_act={mean_distance:.3}  {}{stopped}",
                        walk.name(), d.n_draws, v.min_ess_bulk, v.min_ess_tail, v.max_rhat, v.max_residual, v.status()
                    )
                }
                FrameRun::Skipped(why) => format!("frame {f:4} t={t:.4} s  skipped: {why}"),
            }
        })
        .collect()
}

/// The run's last line: converged or not, against the stated targets.
pub fn convergence_line(out: &RunOutcome) -> String {
    let verdicts: Vec<FrameVerdict> = out
        .frames
        .iter()
        .filter_map(|fr| match fr {
            FrameRun::Sampled {
                diagnostics,
                reports,
                ..
            } => Some(FrameVerdict::of(diagnostics, reports)),
            FrameRun::Skipped(_) => None,
        })
        .collect();
    if verdicts.is_empty() {
        return "not converged: no frame was sampled".into();
    }
    let worst_rhat = nan_max(verdicts.iter().map(|v| v.max_rhat), 0.0);
    let min_bulk = nan_min(verdicts.iter().map(|v| v.min_ess_bulk), f64::INFINITY);
    let min_tail = nan_min(verdicts.iter().map(|v| v.min_ess_tail), f64::INFINITY);
    let bad = verdicts.iter().filter(|v| !v.converged()).count();
    let short = verdicts
        .iter()
        .filter(|v| v.min_chain_draws < MIN_CHAIN_DRAWS)
        .count();
    let short_note = if short == 0 {
        String::new()
    } else {
        format!(
            " ({short} frames with fewer than {MIN_CHAIN_DRAWS} draws per chain: no R-hat or ESS)"
        )
    };
    let figures = format!(
        "max split-R-hat {worst_rhat:.4} (target <= {RHAT_MAX}), min ESS bulk {min_bulk:.0} / tail {min_tail:.0} (target >= {ESS_MIN:.0}){short_note}"
    );
    let skipped = out.frames.len() - verdicts.len();
    let skipped_note = if skipped == 0 {
        String::new()
    } else {
        format!(
            "; {skipped} of {} frames NOT sampled (infeasible or no interior: see solve_summary.json)",
            out.frames.len()
        )
    };
    if bad == 0 {
        format!(
            "converged on all {} sampled frames: {figures}{skipped_note}",
            verdicts.len()
        )
    } else {
        format!(
            "NOT converged on {bad} of {} sampled frames: {figures}; raise sampling.samples_per_frame or sampling.thin{skipped_note}",
            verdicts.len()
        )
    }
}

/// `run` with everything a run directory holds: solve outputs, diagnostics,
/// `samples.mcap` (unless `output.store_samples = false`) and the online
/// reductions in `reduced/` (tables, plots, manifest).
pub fn run_to_dir(lc: &LoadedConfig, dir: &Path, progress: ProgressMode) -> Result<RunOutcome> {
    run_spec_to_dir(&RunSpec::new(lc)?, dir, progress)
}

/// [`run_to_dir`] for a spec already built.
pub fn run_spec_to_dir(spec: &RunSpec, dir: &Path, progress: ProgressMode) -> Result<RunOutcome> {
    let loaded = crate::load::problem(spec.lc)?;
    run_loaded_to_dir(spec, loaded, dir, progress)
}

/// [`run_spec_to_dir`] on the config's inputs already loaded.
pub fn run_loaded_to_dir(
    spec: &RunSpec,
    loaded: (crate::inputs::Inputs, crate::problem::ProblemSpec),
    dir: &Path,
    progress: ProgressMode,
) -> Result<RunOutcome> {
    let lc = spec.lc;
    let solved = crate::pipeline::solve_loaded(&spec.solve, loaded, ProgressMode::None)?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // The deterministic results go to disk before sampling starts, so a
    // killed run keeps them.
    solve::write(&solved, lc, dir)?;
    let samples = dir.join("samples.mcap");
    let Sampled { out, reduction, .. } = sample_into(
        spec,
        solved,
        0..spec.sampling.chains_per_frame,
        lc.config.output.store_samples.then_some(samples.as_path()),
        progress,
    )?;
    write_atomic(
        &dir.join("diagnostics.csv"),
        diagnostics_csv(&out).as_bytes(),
    )?;
    if let Some(st) = starts_csv(&out, spec.sampling.warm_start.is_some()) {
        write_atomic(&dir.join("starts.csv"), st.as_bytes())?;
    }
    let all: Vec<(usize, f64)> = out
        .solved
        .spec
        .frames
        .iter()
        .zip(&out.solved.solutions)
        .map(|(&f, s)| (f, s.time_s))
        .collect();
    let all = crate::commands::reduce::RunFrames {
        frames: &all,
        muscle_names: &out.solved.spec.muscle_names,
    };
    crate::commands::reduce::write_tables_with(
        &reduction.finish(),
        &dir.join("reduced"),
        Some(all),
        &[],
        lc.config.output.plots,
    )?;
    Ok(out)
}

/// What sampling gives: the frames' outcome, the reducers, and the contexts
/// and settings they were built with (a shard saves them beside its state).
pub struct Sampled {
    pub out: RunOutcome,
    pub reduction: Reduction,
    pub contexts: Vec<crate::reducers::FrameContext>,
    pub rcfg: crate::reducers::ReduceConfig,
}

/// Samples the chains `chains` of every frame of `solved` into the online
/// reducers and, with `samples`, a sample file at that path (its
/// `.partial` removed when sampling fails: a full disk gets its space
/// back). The one sampling path of `run` and of campaign shards.
pub fn sample_into(
    spec: &RunSpec,
    solved: SolveOutcome,
    chains: std::ops::Range<u32>,
    samples: Option<&Path>,
    progress: ProgressMode,
) -> Result<Sampled> {
    let lc = spec.lc;
    let sampled: Vec<usize> = (0..solved.solutions.len())
        .filter(|&k| solved.solutions[k].status == FrameStatus::Optimal)
        .collect();
    let (contexts, met_joint) = crate::commands::reduce::contexts(&solved, &spec.reduce, &sampled)?;
    // n_chains is the run's chains per frame, not a shard's: checkpoint
    // prefixes (ceil(N / C) draws per chain) stay those of the whole run.
    let rcfg = crate::commands::reduce::reduce_config(
        spec.reduce.reduce,
        met_joint,
        spec.sampling.chains_per_frame as usize,
        spec.sampling.samples_per_frame,
    );
    let mut reduction = Reduction::new(rcfg.clone(), contexts.clone())?;
    let mut writer = samples
        .map(|p| create_writer(spec, &solved, &contexts, &rcfg, p))
        .transpose()?;
    let targets = RunTargets {
        reduction: Some(&mut reduction),
        writer: writer
            .as_mut()
            .map(|w| w as &mut dyn crate::pipeline::sample::DrawWriter),
        precision: lc.config.output.precision,
    };
    let result = sample_chains(spec, solved, progress, targets, chains).and_then(|out| {
        writer.map_or(Ok(()), |w| w.finish())?;
        Ok(out)
    });
    // A killed run keeps its .partial, for `reduce` to recover.
    let out = result.map_err(|e| {
        let partial = samples.map(crate::stream::partial_path);
        match partial.map(|p| (std::fs::remove_file(&p), p)) {
            Some((Ok(()), p)) => e.context(format!("removed the incomplete {}", p.display())),
            _ => e,
        }
    })?;
    Ok(Sampled {
        out,
        reduction,
        contexts,
        rcfg,
    })
}

/// Creates `path` (a sample file) with the run's metadata and the frame
/// references of `solved`'s frames.
pub fn create_writer(
    spec: &RunSpec,
    solved: &SolveOutcome,
    contexts: &[crate::reducers::FrameContext],
    rcfg: &crate::reducers::ReduceConfig,
    path: &Path,
) -> Result<SampleWriter> {
    let (lc, s) = (spec.lc, spec.sampling);
    let precision = lc.config.output.precision;
    let spec = &solved.spec;
    let meta = RunMetadata {
        schema_version: crate::stream::SCHEMA_VERSION,
        config_toml: lc.text.clone(),
        seed: s.seed,
        crate_versions: [
            (
                "musclespace".to_string(),
                env!("CARGO_PKG_VERSION").to_string(),
            ),
            (
                "musclespace-samplers".to_string(),
                musclespace_samplers::VERSION.to_string(),
            ),
        ]
        .into(),
        inputs_hash: inputs_hash(solved),
        actuator_names: spec.actuator_names(),
        n_muscles: spec.n_muscles(),
        coordinate_names: spec.coord_names.clone(),
        frame_indices: spec.frames.clone(),
        frame_times_s: solved.solutions.iter().map(|x| x.time_s).collect(),
        units: [
            (
                "activation".to_string(),
                "1 (force / max isometric force; reserves: control)".to_string(),
            ),
            ("time".to_string(), "s".to_string()),
        ]
        .into(),
        precision,
        extra: [
            (
                "reduce_contexts".to_string(),
                serde_json::to_string(contexts)?,
            ),
            ("reduce_config".to_string(), serde_json::to_string(rcfg)?),
            (
                "config_schema_version".to_string(),
                lc.config.schema_version.to_string(),
            ),
        ]
        .into(),
    };
    let opts = WriterOptions {
        precision,
        ..Default::default()
    };
    let mut w = SampleWriter::create(path, &meta, &opts)?;
    for (k, sol) in solved.solutions.iter().enumerate() {
        w.write_reference(&FrameReference {
            frame_idx: spec.frames[k],
            time_s: sol.time_s,
            status: solve::status_name(&sol.status).to_string(),
            status_json: serde_json::to_string(&sol.status)?,
            j_act: sol.activation.clone(),
            range_min: sol.range_min.clone(),
            range_max: sol.range_max.clone(),
            lo: sol.lo.clone(),
            hi: sol.hi.clone(),
        })?;
    }
    Ok(w)
}

/// Everything a shard computes and writes, for frame positions `frames`
/// and `chains` of `spec`, into `tmp` (also the cost calibration's run).
pub fn compute_into(
    spec: &RunSpec,
    frames: std::ops::Range<usize>,
    chains: std::ops::Range<u32>,
    store_samples: bool,
    tmp: &Path,
    progress: ProgressMode,
) -> Result<crate::pipeline::sample::RunOutcome> {
    std::fs::create_dir_all(tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let solved = crate::pipeline::sample::solve_positions(&spec.solve, frames)?;
    let samples = tmp.join("samples.mcap");
    let Sampled {
        out,
        reduction,
        contexts: ctx,
        rcfg,
    } = sample_into(
        spec,
        solved,
        chains,
        store_samples.then_some(samples.as_path()),
        progress,
    )?;
    write_atomic(&tmp.join("state.json"), reduction.state_json().as_bytes())?;
    write_atomic(
        &tmp.join("contexts.json"),
        serde_json::to_string(&ctx)?.as_bytes(),
    )?;
    write_atomic(
        &tmp.join("reduce_config.json"),
        serde_json::to_string(&rcfg)?.as_bytes(),
    )?;
    write_atomic(
        &tmp.join("diagnostics.csv"),
        diagnostics_csv(&out).as_bytes(),
    )?;
    if let Some(st) = starts_csv(&out, spec.sampling.warm_start.is_some()) {
        write_atomic(&tmp.join("starts.csv"), st.as_bytes())?;
    }
    Ok(out)
}
