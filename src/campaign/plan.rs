//! `campaign plan`: the deterministic manifest of shards and the core-hours
//! estimate from a short calibration.

use super::spec::{CampaignFile, RunEntry, ShardSize};
use super::Layout;
use crate::config::LoadedConfig;
use crate::pipeline::sample::{
    chain_samples, sample_chains, solve_positions, FrameRun, RunTargets,
};
use crate::pipeline::RunSpec;
use crate::pipeline::SolveOutcome;
use crate::progress::ProgressMode;
use crate::stream::Precision;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

pub const MANIFEST_SCHEMA_VERSION: u32 = 1;

/// One task: a run, a range of its frame positions, a range of chains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardSpec {
    pub index: usize,
    /// Index into [`Manifest::runs`].
    pub run: usize,
    /// Frame positions `[start, end)` (indices into the run's frame list).
    pub frames: [usize; 2],
    /// Chains `[start, end)` of every frame.
    pub chains: [u32; 2],
}

/// A run as planned: its entry plus the problem size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedRun {
    pub entry: RunEntry,
    pub n_frames: usize,
    pub chains_per_frame: u32,
    pub store_samples: bool,
    /// Shards may split a frame's chains (not under a stop rule).
    #[serde(default = "split_default")]
    pub split_chains: bool,
}

fn split_default() -> bool {
    true
}

/// `manifest.json`: everything a shard needs; byte-identical for the same
/// campaign file and inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub schema_version: u32,
    pub name: String,
    /// The campaign file's folder: relative paths of the run configs resolve here.
    pub base_dir: PathBuf,
    pub shard_size: ShardSize,
    pub runs: Vec<PlannedRun>,
    pub shards: Vec<ShardSpec>,
}

impl Manifest {
    pub fn load(dir: &Path) -> Result<Manifest> {
        let p = Layout::new(dir).manifest();
        let text = std::fs::read_to_string(&p).with_context(|| {
            format!(
                "{}: not a campaign folder (run `campaign plan`)",
                p.display()
            )
        })?;
        let m: Manifest =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
        if m.schema_version != MANIFEST_SCHEMA_VERSION {
            bail!(
                "{}: manifest schema {} (this build reads {MANIFEST_SCHEMA_VERSION})",
                p.display(),
                m.schema_version
            );
        }
        Ok(m)
    }

    /// The run config of run `i`.
    pub fn run_config(&self, dir: &Path, i: usize) -> Result<LoadedConfig> {
        let r = &self.runs[i];
        let path = Layout::new(dir).run_config(&r.entry.id);
        Ok(LoadedConfig::from_str(
            &r.entry.config_toml,
            &path,
            &self.base_dir,
        )?)
    }
}

/// Splits every run (`n_frames`, `chains_per_frame`, chains may be split)
/// into shards of at most `size.frames` frames × `size.chains` chains, in
/// (run, frames, chains) order. Every (run, frame, chain) is in exactly one
/// shard. A run under a stop rule keeps every chain of a frame in one shard
/// (the rule reads R̂ and ESS over all of them).
pub fn plan_shards(runs: &[(usize, u32, bool)], size: ShardSize) -> Vec<ShardSpec> {
    assert!(
        size.frames > 0 && size.chains > 0,
        "shard size must be positive"
    );
    let mut v = Vec::new();
    for (run, &(n_frames, n_chains, split)) in runs.iter().enumerate() {
        let per = if split { size.chains } else { n_chains.max(1) };
        for f0 in (0..n_frames).step_by(size.frames) {
            for c0 in (0..n_chains).step_by(per as usize) {
                v.push(ShardSpec {
                    index: v.len(),
                    run,
                    frames: [f0, (f0 + size.frames).min(n_frames)],
                    chains: [c0, (c0 + per).min(n_chains)],
                });
            }
        }
    }
    v
}

/// Cost model of one run from the calibration.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunEstimate {
    pub run: String,
    /// Reading the inputs and building the problem, once per shard.
    pub load_s_per_shard: f64,
    pub shards: usize,
    pub solve_s_per_frame: f64,
    pub step_s: f64,
    pub steps: u64,
    pub core_s: f64,
}

/// `estimate.json` (timings: not part of the deterministic manifest).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Estimate {
    pub core_hours: f64,
    pub calibration_steps: u64,
    pub runs: Vec<RunEstimate>,
}

/// Result of `plan`.
pub struct PlanOutcome {
    pub manifest: Manifest,
    pub estimate: Option<Estimate>,
}

/// Expands `campaign` into `dir` (manifest, run configs, estimate). An
/// existing folder must hold the same manifest (planning is idempotent).
pub fn plan(campaign: &Path, dir: &Path, calibrate: bool) -> Result<PlanOutcome> {
    let file = CampaignFile::load(campaign)?;
    let folder = campaign.parent().unwrap_or(Path::new("."));
    let folder = if folder.as_os_str().is_empty() {
        Path::new(".")
    } else {
        folder
    };
    let base_dir =
        std::fs::canonicalize(folder).with_context(|| format!("resolving {}", folder.display()))?;
    let entries = file.expand(campaign, &base_dir)?;
    let name = file.name.clone().unwrap_or_else(|| {
        campaign
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("campaign")
            .to_string()
    });
    let mut runs = Vec::new();
    for e in entries {
        let lc = LoadedConfig::from_str(&e.config_toml, campaign, &base_dir)?;
        let (_, spec) = crate::load::problem(&lc).map_err(anyhow::Error::from)?;
        let s = RunSpec::new(&lc)?.sampling;
        runs.push(PlannedRun {
            n_frames: spec.frames.len(),
            chains_per_frame: s.chains_per_frame,
            store_samples: lc.config.output.store_samples,
            split_chains: s.stop.is_none(),
            entry: e,
        });
    }
    let shape: Vec<(usize, u32, bool)> = runs
        .iter()
        .map(|r| (r.n_frames, r.chains_per_frame, r.split_chains))
        .collect();
    let manifest = Manifest {
        schema_version: MANIFEST_SCHEMA_VERSION,
        name,
        base_dir,
        shard_size: file.shards,
        shards: plan_shards(&shape, file.shards),
        runs,
    };
    let l = Layout::new(dir);
    let mut json = serde_json::to_string_pretty(&manifest)?;
    json.push('\n');
    if let Ok(have) = std::fs::read_to_string(l.manifest()) {
        if have != json {
            bail!(
                "{} already holds a different campaign plan; plan into a new folder (or delete it)",
                dir.display()
            );
        }
    }
    std::fs::create_dir_all(l.shards_dir())
        .with_context(|| format!("creating {}", l.shards_dir().display()))?;
    for r in &manifest.runs {
        let p = l.run_config(&r.entry.id);
        std::fs::create_dir_all(p.parent().expect("has parent"))?;
        crate::output::write_atomic(&p, r.entry.config_toml.as_bytes())?;
    }
    crate::output::write_atomic(
        &dir.join("campaign.toml"),
        std::fs::read_to_string(campaign)?.as_bytes(),
    )?;
    crate::output::write_atomic(&l.manifest(), json.as_bytes())?;
    let estimate = if calibrate {
        let e = estimate(&manifest, dir)?;
        let mut j = serde_json::to_string_pretty(&e)?;
        j.push('\n');
        crate::output::write_atomic(&l.estimate(), j.as_bytes())?;
        Some(e)
    } else {
        None
    };
    Ok(PlanOutcome { manifest, estimate })
}

/// Steps timed per calibration (burn-in + draws at thin 1).
const CALIBRATION_STEPS: u64 = 4000;

/// Times the solve of one middle frame and a short chain on it, once per
/// distinct (input, walk, radius), and extrapolates every run.
pub fn estimate(m: &Manifest, dir: &Path) -> Result<Estimate> {
    let mut cache: Vec<(String, [f64; 4])> = Vec::new();
    let mut runs = Vec::new();
    for (i, r) in m.runs.iter().enumerate() {
        let key = format!("{}|{}|{:?}", r.entry.input, r.entry.walk, r.entry.radius);
        let lc = m.run_config(dir, i)?;
        let s = RunSpec::new(&lc)?.sampling.clone();
        let [load_s, solve_s, step_s, dim] = match cache.iter().find(|c| c.0 == key) {
            Some(c) => c.1,
            None => {
                let c = calibrate(&lc, r.n_frames)?;
                cache.push((key, c));
                c
            }
        };
        let shards = m.shards.iter().filter(|s| s.run == i).count();
        let per_frame: u64 = (0..s.chains_per_frame)
            .map(|c| {
                let d = dim as usize;
                s.burn_in_for(d)
                    + chain_samples(s.samples_per_frame, s.chains_per_frame, c) * s.thin_for(d)
            })
            .sum();
        let steps = per_frame * r.n_frames as u64;
        // Frames of a chain-split shard are solved by every shard holding them.
        let chain_groups = r.chains_per_frame.div_ceil(m.shard_size.chains) as f64;
        runs.push(RunEstimate {
            run: r.entry.id.clone(),
            load_s_per_shard: load_s,
            shards,
            solve_s_per_frame: solve_s,
            step_s,
            steps,
            core_s: load_s * shards as f64
                + solve_s * r.n_frames as f64 * chain_groups
                + step_s * steps as f64,
        });
    }
    Ok(Estimate {
        core_hours: runs.iter().map(|r| r.core_s).sum::<f64>() / 3600.0,
        calibration_steps: CALIBRATION_STEPS,
        runs,
    })
}

/// [load seconds, solve seconds per frame, seconds per chain step, null-space
/// dimension] on the middle frame (the dimension sets default thin and burn-in).
fn calibrate(lc: &LoadedConfig, n_frames: usize) -> Result<[f64; 4]> {
    let spec = RunSpec::new(lc)?;
    let t = Instant::now();
    crate::load::problem(lc).map_err(anyhow::Error::from)?;
    let load_s = t.elapsed().as_secs_f64();
    // The middle frame, or the next one that can be sampled.
    let mut solve_s = f64::NAN;
    for k in (0..n_frames).map(|i| (n_frames / 2 + i) % n_frames).take(8) {
        let t = Instant::now();
        let solved = solve_positions(&spec.solve, k..k + 1)?;
        if solve_s.is_nan() {
            solve_s = (t.elapsed().as_secs_f64() - load_s).max(0.0);
        }
        // Two short runs of one chain through the run's own sampling path:
        // their difference is the cost per step; the rest, the frame's
        // preparation (basis, start), counts as solving.
        let (short, long) = (CALIBRATION_STEPS / 4, CALIBRATION_STEPS);
        let Some((t_short, dim)) = timed_chain(&spec, solved, short)? else {
            continue;
        };
        let again = solve_positions(&spec.solve, k..k + 1)?;
        let (t_long, _) = timed_chain(&spec, again, long)?.unwrap_or((t_short, dim));
        let step_s = ((t_long - t_short) / (long - short) as f64).max(0.0);
        let prepare_s = (t_short - step_s * short as f64).max(0.0);
        return Ok([load_s, solve_s + prepare_s, step_s, dim as f64]);
    }
    Ok([load_s, solve_s, 0.0, 1.0])
}

/// Seconds to sample `steps` steps of one chain of `solved`'s frame (half
/// burn-in, thin 1) with the run's walk, and the frame's null-space
/// dimension; None when the frame cannot be sampled.
fn timed_chain(spec: &RunSpec, solved: SolveOutcome, steps: u64) -> Result<Option<(f64, usize)>> {
    let mut s = spec.sampling.clone();
    s.chains_per_frame = 1;
    s.samples_per_frame = steps / 2;
    s.thin = Some(1);
    s.burn_in = Some(steps - steps / 2);
    let short = RunSpec {
        sampling: &s,
        ..spec.clone()
    };
    let targets = RunTargets {
        reduction: None,
        writer: None,
        precision: Precision::F64,
    };
    let t = Instant::now();
    let out = sample_chains(&short, solved, ProgressMode::None, targets, 0..1)?;
    let secs = t.elapsed().as_secs_f64();
    Ok(match &out.frames[0] {
        FrameRun::Sampled { dim, .. } => Some((secs, *dim)),
        FrameRun::Skipped(_) => None,
    })
}
