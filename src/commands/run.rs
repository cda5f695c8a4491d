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
use crate::pipeline::RunSpec;
use crate::progress::ProgressMode;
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
    crate::files::solve::write(&solved, lc, dir)?;
    let samples = dir.join("samples.mcap");
    let Sampled { out, reduction, .. } = sample_into(
        spec,
        solved,
        0..spec.sampling.chains_per_frame,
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
