//! The files of a run and of a campaign shard: `diagnostics.csv`,
//! `starts.csv`, the sample file, and the sampling into them and the online
//! reducers ([`sample_into`], the one sampling path of both).

use crate::error::{Context, Result};
use crate::output::write_atomic;
use crate::pipeline::sample::{
    inputs_hash, sample_chains, FrameRun, RunOutcome, RunTargets, StartUsed,
};
use crate::pipeline::verdict::FrameVerdict;
use crate::pipeline::{RunPlan, SolveOutcome};
use crate::progress::ProgressMode;
use crate::reducers::Reduction;
use crate::static_opt::FrameStatus;
use crate::stream::{FrameReference, RunMetadata, SampleWriter, WriterOptions};
use std::path::Path;

/// `diagnostics.csv`: one row per frame and actuator. ESS, R̂ and MCSE come
/// from an evenly thinned copy of each chain (every `diag_stride`-th kept
/// draw, at most `DIAG_CAP` per chain), so ESS is conservative.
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
    spec: &RunPlan,
    solved: SolveOutcome,
    chains: std::ops::Range<u32>,
    samples: Option<&Path>,
    progress: ProgressMode,
) -> Result<Sampled> {
    let lc = spec.config();
    let sampled: Vec<usize> = (0..solved.solutions.len())
        .filter(|&k| solved.solutions[k].status == FrameStatus::Optimal)
        .collect();
    let (contexts, met_joint) =
        crate::pipeline::reduce::contexts(&solved, &spec.reduce(), &sampled)?;
    // n_chains is the run's chains per frame, not a shard's: checkpoint
    // prefixes (ceil(N / C) draws per chain) stay those of the whole run.
    let rcfg = crate::pipeline::reduce::reduce_config(
        spec.reduce().reduce,
        met_joint,
        spec.sampling().chains() as usize,
        spec.sampling().samples_per_frame(),
    );
    let mut reduction = Reduction::new(rcfg.clone(), contexts.clone())?;
    let mut writer = samples
        .map(|p| create_writer(spec, &solved, &contexts, &rcfg, p))
        .transpose()?;
    let targets = RunTargets {
        frames: None,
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
    spec: &RunPlan,
    solved: &SolveOutcome,
    contexts: &[crate::reducers::FrameContext],
    rcfg: &crate::reducers::ReduceConfig,
    path: &Path,
) -> Result<SampleWriter> {
    let (lc, s) = (spec.config(), spec.sampling());
    let precision = lc.config.output.precision;
    let spec = &solved.spec;
    let meta = RunMetadata {
        schema_version: crate::stream::SCHEMA_VERSION,
        config_toml: lc.text.clone(),
        seed: s.seed(),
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
            status: sol.status.name().to_string(),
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

/// A shard's file of its frames.
pub const SHARD_FRAMES: &str = "frames.json";

/// Every frame (index, time) a shard covers and the run's muscle names.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ShardFrames {
    pub frames: Vec<(usize, f64)>,
    pub muscle_names: Vec<String>,
}

/// Everything a shard computes and writes, for frame positions `frames`
/// and `chains` of `spec`, into `tmp` (also the cost calibration's run).
pub fn compute_into(
    spec: &RunPlan,
    frames: std::ops::Range<usize>,
    chains: std::ops::Range<u32>,
    store_samples: bool,
    tmp: &Path,
    progress: ProgressMode,
) -> Result<crate::pipeline::sample::RunOutcome> {
    std::fs::create_dir_all(tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let solved = crate::pipeline::sample::solve_positions(&spec.solve(), frames)?;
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
    // Every frame the shard covers, sampled or not: the merge writes a
    // row for each, as a run does.
    let frames = ShardFrames {
        frames: frame_times(&out.solved),
        muscle_names: out.solved.spec.muscle_names.clone(),
    };
    write_atomic(
        &tmp.join(SHARD_FRAMES),
        serde_json::to_string(&frames)?.as_bytes(),
    )?;
    write_atomic(
        &tmp.join("contexts.json"),
        serde_json::to_string(&ctx)?.as_bytes(),
    )?;
    write_atomic(
        &tmp.join("reduce_config.json"),
        serde_json::to_string(&rcfg)?.as_bytes(),
    )?;
    write_diagnostics(&out, spec, tmp)?;
    Ok(out)
}

/// `diagnostics.csv`, and `starts.csv` with warm starts, into `dir`.
pub fn write_diagnostics(out: &RunOutcome, spec: &RunPlan, dir: &Path) -> Result<()> {
    write_atomic(
        &dir.join("diagnostics.csv"),
        diagnostics_csv(out).as_bytes(),
    )?;
    if let Some(st) = starts_csv(out, spec.sampling().warm_started()) {
        write_atomic(&dir.join("starts.csv"), st.as_bytes())?;
    }
    Ok(())
}

/// Every frame of a solve (index, time), sampled or not.
pub fn frame_times(solved: &SolveOutcome) -> Vec<(usize, f64)> {
    solved
        .spec
        .frames
        .iter()
        .zip(&solved.solutions)
        .map(|(&f, s)| (f, s.time_s))
        .collect()
}
