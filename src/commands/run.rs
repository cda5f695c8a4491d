//! `musclespace run`: samples every frame's solution polytope with parallel,
//! reproducible chains and writes per-frame, per-actuator diagnostics.
//!
//! Frames are processed in groups (all chains of a group in parallel on the
//! rayon pool); results are consumed in (frame, chain) order, so every output
//! is identical for any thread count.

use crate::config::LoadedConfig;
use crate::error::{Context, Result};
use crate::files::run::{sample_into, Sampled};
use crate::pipeline::sample::{ChainStart, FrameRun, RunOutcome, StartUsed, StopKind};
use crate::pipeline::verdict::{
    nan_max, nan_min, FrameVerdict, ESS_MIN, MIN_CHAIN_DRAWS, RHAT_MAX,
};
use crate::pipeline::RunPlan;
use crate::progress::ProgressMode;
use musclespace_samplers::ChainReport;
use std::path::Path;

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

/// Coordinate hit-and-run's rounding rule: how many chains rotated, and
/// the held-out spreads they read (`sampling.rounding`).
fn rounding_note(reports: &[ChainReport]) -> String {
    let spreads: Vec<f64> = reports.iter().filter_map(|r| r.round_spread).collect();
    if spreads.is_empty() {
        return String::new();
    }
    let lo = spreads.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = spreads.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let n = reports.iter().filter(|r| r.rounded).count();
    format!(
        "  rounded {n}/{} (held-out spread {lo:.2}-{hi:.2})",
        reports.len()
    )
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
                    let mut stopped = stopped + &start_note(starts) + &rounding_note(reports);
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

/// A run into a folder it owns ([`run_folder`]), and its verdict.
pub struct FolderRun {
    pub outcome: RunOutcome,
    /// The memory and disk the run planned.
    pub plan: crate::resources::Plan,
    /// Frames not sampled (infeasible, unbounded, past the memory plan).
    pub skipped: usize,
    /// Some draw left the equality constraints beyond their tolerance.
    pub drifted: bool,
    /// 0, or 4 (partial) for skipped frames, drift or failed input checks.
    pub exit: crate::exit::Exit,
}

/// `musclespace run` without the terminal: every check before the folder
/// is touched (config, inputs, the resource plan), the folder locked and
/// claimed, the run on `threads` workers (None: `sampling.threads`, else
/// the current pool), and the folder marked finished.
pub fn run_folder(
    lc: &LoadedConfig,
    out: &Path,
    progress: ProgressMode,
    threads: Option<usize>,
    force: bool,
) -> Result<FolderRun> {
    let o = match threads {
        Some(n) => crate::config::Overrides::new().threads(n)?,
        None => crate::config::Overrides::new(),
    };
    let spec = RunPlan::from_config(lc, &o)?;
    // Bad inputs are input errors (exit 3), and a plan that cannot fit a
    // config error (exit 2), before the folder is created or touched.
    let loaded = crate::load::problem(lc)?;
    crate::pipeline::preflight::check(lc, &loaded.0)?;
    let threads = spec.sampling().threads();
    let plan = crate::resources::plan_of(&lc.config, &loaded.0, &loaded.1, threads);
    crate::resources::check(&plan, lc.config.output.max_memory_mib, &lc.path, out)?;
    let _lock = crate::output::OutputLock::acquire(out)?;
    let seed = Some(spec.sampling().seed());
    crate::output::claim_output(out, "run", &lc.text, seed, force)?;
    if progress != ProgressMode::None {
        eprintln!("writing into {} (locked)", out.display());
        for line in plan.lines() {
            eprintln!("{line}");
        }
    }
    let outcome = match threads {
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| crate::err!("cannot start {n} threads: {e}"))?
            .install(|| run_loaded_to_dir(&spec, loaded, out, progress))?,
        None => run_loaded_to_dir(&spec, loaded, out, progress)?,
    };
    let skipped = outcome
        .frames
        .iter()
        .filter(|f| matches!(f, FrameRun::Skipped(_)))
        .count();
    let drifted = outcome.frames.iter().any(|f| match f {
        FrameRun::Sampled {
            diagnostics,
            reports,
            ..
        } => FrameVerdict::of(diagnostics, reports).residual_failures > 0,
        _ => false,
    });
    let complete = skipped == 0 && !drifted;
    crate::output::finish_output(out, "run", &lc.text, seed, complete)?;
    let exit =
        crate::exit::Exit::partial_unless(complete && outcome.solved.failed_checks().is_empty());
    Ok(FolderRun {
        outcome,
        plan,
        skipped,
        drifted,
        exit,
    })
}

/// `run` with everything a run directory holds: solve outputs, diagnostics,
/// `samples.mcap` (unless `output.store_samples = false`) and the online
/// reductions in `reduced/` (tables, plots, manifest).
pub fn run_to_dir(lc: &LoadedConfig, dir: &Path, progress: ProgressMode) -> Result<RunOutcome> {
    run_spec_to_dir(
        &RunPlan::from_config(lc, &Default::default())?,
        dir,
        progress,
    )
}

/// [`run_to_dir`] for a spec already built.
pub fn run_spec_to_dir(spec: &RunPlan, dir: &Path, progress: ProgressMode) -> Result<RunOutcome> {
    let loaded = crate::load::problem(spec.config())?;
    run_loaded_to_dir(spec, loaded, dir, progress)
}

/// [`run_spec_to_dir`] on the config's inputs already loaded.
pub fn run_loaded_to_dir(
    spec: &RunPlan,
    loaded: (crate::inputs::Inputs, crate::problem::ProblemSpec),
    dir: &Path,
    progress: ProgressMode,
) -> Result<RunOutcome> {
    let lc = spec.config();
    let solved = crate::pipeline::solve_loaded(&spec.solve(), loaded, ProgressMode::None)?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // The deterministic results go to disk before sampling starts, so a
    // killed run keeps them.
    crate::files::solve::write(&solved, lc, dir)?;
    let samples = dir.join("samples.mcap");
    let Sampled { out, reduction, .. } = sample_into(
        spec,
        solved,
        0..spec.sampling().chains(),
        lc.config.output.store_samples.then_some(samples.as_path()),
        progress,
    )?;
    crate::files::run::write_diagnostics(&out, spec, dir)?;
    let all = crate::files::run::frame_times(&out.solved);
    let all = crate::files::tables::RunFrames {
        frames: &all,
        muscle_names: &out.solved.spec.muscle_names,
    };
    crate::files::tables::write_tables_with(
        &reduction.finish(),
        &dir.join("reduced"),
        Some(all),
        &[],
        lc.config.output.plots,
    )?;
    Ok(out)
}
