//! `campaign plan`: the deterministic manifest of shards and the core-hours
//! estimate from a short calibration.

use super::spec::{CampaignFile, RunEntry, ShardSize};
use super::Layout;
use crate::bail;
use crate::config::{LoadedConfig, Overrides};
use crate::error::{Context, Result};
use crate::pipeline::sample::chain_samples;
use crate::pipeline::RunPlan;
use crate::progress::ProgressMode;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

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
/// (the rule reads R̂ and ESS over all of them). With warm starts a shard
/// holds whole segments: its frame count is `size.frames` rounded up to a
/// multiple of the run's `segment_frames`.
pub fn plan_shards(runs: &[RunShape], size: ShardSize) -> Vec<ShardSpec> {
    assert!(
        size.frames > 0 && size.chains > 0,
        "shard size must be positive"
    );
    let mut v = Vec::new();
    for (run, r) in runs.iter().enumerate() {
        let (n_frames, n_chains) = (r.n_frames, r.chains);
        let per = if r.split_chains {
            size.chains
        } else {
            n_chains.max(1)
        };
        let l = r.segment_frames.max(1);
        let step = size.frames.div_ceil(l) * l;
        for f0 in (0..n_frames).step_by(step) {
            for c0 in (0..n_chains).step_by(per as usize) {
                v.push(ShardSpec {
                    index: v.len(),
                    run,
                    frames: [f0, (f0 + step).min(n_frames)],
                    chains: [c0, (c0 + per).min(n_chains)],
                });
            }
        }
    }
    v
}

/// What [`plan_shards`] needs of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunShape {
    pub n_frames: usize,
    pub chains: u32,
    /// Chains may go to different shards (not under a stop rule).
    pub split_chains: bool,
    /// `sampling.warm_start` segment length (1 without warm starts).
    pub segment_frames: usize,
}

/// The cost model of one (input, walk, radius, tilt) from its calibration runs:
/// a shard of `F` frames with `N` draws per frame costs
/// `fixed_s + F · (per_frame_s + per_draw_s · N)` core-seconds.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct CostModel {
    /// Per shard: reading the inputs, building the problem, writing files.
    pub fixed_s: f64,
    /// Per frame: solve, basis, starts, burn-in of the calibration's chains,
    /// the frame's reductions.
    pub per_frame_s: f64,
    /// Per draw (at the run's thinning): steps, diagnostics, reducers, writer.
    pub per_draw_s: f64,
}

impl CostModel {
    fn shard_s(&self, frames: usize, draws_per_frame: u64) -> f64 {
        self.fixed_s + frames as f64 * (self.per_frame_s + self.per_draw_s * draws_per_frame as f64)
    }
}

/// One calibration: the runs it timed and the models fitted to them.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Calibration {
    pub input: String,
    pub walk: String,
    pub radius: Option<f64>,
    /// A tilted target runs another walk (coordinate hit-and-run under
    /// `auto`) at another cost per step.
    #[serde(default)]
    pub tilt: Option<f64>,
    /// Chains of the calibration runs (those of the run's first shard).
    pub chains: u32,
    /// (frames, draws per frame, [core-s of each repeat]) of every timed run.
    pub timed: Vec<(usize, u64, Vec<f64>)>,
    /// Fitted to the mean of the repeats, to their minimum and their maximum.
    pub model: CostModel,
    pub model_low: CostModel,
    pub model_high: CostModel,
}

/// Cost of one run: the sum over its shards.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunEstimate {
    pub run: String,
    pub shards: usize,
    pub core_s: f64,
    pub core_s_low: f64,
    pub core_s_high: f64,
    /// The costliest shard of the run, core-s (high model).
    pub max_shard_core_s_high: f64,
}

/// `estimate.json` (timings: not part of the deterministic manifest).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Estimate {
    pub core_hours: f64,
    /// From the models fitted to the fastest and slowest repeats.
    pub core_hours_low: f64,
    pub core_hours_high: f64,
    /// The stated uncertainty: the repeats' range widened by
    /// [`MODEL_ERROR`] for the cost model's own error.
    pub core_hours_range: [f64; 2],
    /// The costliest shard, core-s (high model): its wall time on one thread.
    pub max_shard_core_s_high: f64,
    /// `sbatch --time` that `campaign submit` uses unless given one.
    pub slurm_time: String,
    pub calibrations: Vec<Calibration>,
    pub runs: Vec<RunEstimate>,
}

/// Factor by which the cost model may miss a campaign's core-hours beyond
/// the timing spread: actual / estimate was 0.85 on the fixtures campaign
/// and see `docs/campaigns.md` for the 1e5-draw gait2392 one.
pub const MODEL_ERROR: f64 = 1.5;

/// `campaign submit`'s default `--time`: [`TIME_MARGIN`] × the costliest
/// shard's high estimate on one thread, at least [`TIME_MIN_S`].
pub const TIME_MARGIN: f64 = 3.0;
pub const TIME_MIN_S: f64 = 600.0;

/// `H:MM:SS` of `secs`, rounded up to the minute.
pub fn slurm_time(secs: f64) -> String {
    let m = (secs / 60.0).ceil().max(1.0) as u64;
    format!("{}:{:02}:00", m / 60, m % 60)
}

/// Result of `plan`.
pub struct PlanOutcome {
    pub manifest: Manifest,
    pub estimate: Option<Estimate>,
}

/// Each expanded run with its shape for [`plan_shards`].
fn planned_runs(
    entries: Vec<RunEntry>,
    campaign: &Path,
    base_dir: &Path,
) -> Result<(Vec<PlannedRun>, Vec<RunShape>)> {
    let mut runs = Vec::new();
    let mut shape = Vec::new();
    for e in entries {
        let lc = LoadedConfig::from_str(&e.config_toml, campaign, base_dir)?;
        let (_, spec) = crate::load::problem(&lc).map_err(crate::error::Error::from)?;
        let s = RunPlan::from_config(&lc, &Default::default())?;
        let s = s.sampling();
        shape.push(RunShape {
            n_frames: spec.frames.len(),
            chains: s.chains(),
            split_chains: s.stop().is_none(),
            segment_frames: s.segment_frames(),
        });
        runs.push(PlannedRun {
            n_frames: spec.frames.len(),
            chains_per_frame: s.chains(),
            store_samples: lc.config.output.store_samples,
            split_chains: s.stop().is_none(),
            entry: e,
        });
    }
    Ok((runs, shape))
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
    let (runs, shape) = planned_runs(entries, campaign, &base_dir)?;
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

/// Timings per calibration point (their spread gives the low and high models).
pub const CALIBRATION_REPEATS: usize = 2;

/// Times real shard computations ([`crate::files::run::compute_into`]: solve,
/// sampling, reducers, files) of one and two middle frames at two draw
/// counts, once per distinct (input, walk, radius, tilt), fits [`CostModel`]s and
/// sums them over every run's shards. A run under a stop rule is costed at
/// its cap, `samples_per_frame`.
pub fn estimate(m: &Manifest, dir: &Path) -> Result<Estimate> {
    let mut cals: Vec<Calibration> = Vec::new();
    let mut runs = Vec::new();
    for (i, r) in m.runs.iter().enumerate() {
        let lc = m.run_config(dir, i)?;
        let spec = RunPlan::from_config(&lc, &Default::default())?;
        let s = spec.sampling();
        let same = |c: &Calibration| {
            (&c.input, &c.walk, c.radius, c.tilt)
                == (&r.entry.input, &r.entry.walk, r.entry.radius, r.entry.tilt)
        };
        if !cals.iter().any(same) {
            let first = m
                .shards
                .iter()
                .find(|sh| sh.run == i)
                .expect("every run has shards");
            let chains = first.chains[1] - first.chains[0];
            cals.push(calibrate(&spec, r, chains, dir)?);
        }
        let cal = cals.iter().find(|c| same(c)).expect("calibrated above");
        let shards: Vec<&ShardSpec> = m.shards.iter().filter(|sh| sh.run == i).collect();
        let cost = |model: &CostModel| -> Vec<f64> {
            shards
                .iter()
                .map(|sh| {
                    let draws: u64 = (sh.chains[0]..sh.chains[1])
                        .map(|c| chain_samples(s.samples_per_frame(), s.chains(), c))
                        .sum();
                    model.shard_s(sh.frames[1] - sh.frames[0], draws)
                })
                .collect()
        };
        let (mid, lo, hi) = (
            cost(&cal.model),
            cost(&cal.model_low),
            cost(&cal.model_high),
        );
        runs.push(RunEstimate {
            run: r.entry.id.clone(),
            shards: shards.len(),
            core_s: mid.iter().sum(),
            core_s_low: lo.iter().sum(),
            core_s_high: hi.iter().sum(),
            max_shard_core_s_high: hi.iter().copied().fold(0.0, f64::max),
        });
    }
    let total = |f: fn(&RunEstimate) -> f64| runs.iter().map(f).sum::<f64>() / 3600.0;
    let max_shard = runs
        .iter()
        .map(|r| r.max_shard_core_s_high)
        .fold(0.0, f64::max);
    Ok(Estimate {
        core_hours: total(|r| r.core_s),
        core_hours_low: total(|r| r.core_s_low),
        core_hours_high: total(|r| r.core_s_high),
        core_hours_range: [
            total(|r| r.core_s_low) / MODEL_ERROR,
            total(|r| r.core_s_high) * MODEL_ERROR,
        ],
        max_shard_core_s_high: max_shard,
        slurm_time: slurm_time((TIME_MARGIN * max_shard).max(TIME_MIN_S)),
        calibrations: cals,
        runs,
    })
}

/// Times [`crate::files::run::compute_into`] on frames around the middle of run
/// `r` with `chains` chains: (1 frame, N1 draws), (1, 16·N1), (2, N1), each
/// [`CALIBRATION_REPEATS`] times, N1 = max(10 per chain, samples_per_frame / 20).
fn calibrate(spec: &RunPlan, r: &PlannedRun, chains: u32, dir: &Path) -> Result<Calibration> {
    let chains = chains.max(1);
    // Timed frames may sit inside a warm-start segment; cold burn-in makes
    // the estimate an upper bound for a warm run.
    let timing = Overrides::new()
        .chains_per_frame(chains)
        .remove("sampling", "stop")
        .remove("sampling", "warm_start");
    let n1 = (10 * chains as u64).max(spec.sampling().samples_per_frame() / 20);
    let k = r.n_frames / 2;
    let two = if k + 2 <= r.n_frames {
        k..k + 2
    } else {
        k.saturating_sub(1)..k + 1
    };
    let points = [(k..k + 1, n1), (k..k + 1, 16 * n1), (two, n1)];
    let tmp = dir.join(format!(".calibration-{}", std::process::id()));
    let mut timed = Vec::new();
    for (frames, n) in points {
        let short = RunPlan::from_config(spec.config(), &timing.clone().samples_per_frame(n)?)?;
        let mut secs = Vec::new();
        for _ in 0..CALIBRATION_REPEATS {
            let cpu0 = crate::resources::process_cpu_s();
            let out = crate::files::run::compute_into(
                &short,
                frames.clone(),
                0..chains,
                r.store_samples,
                &tmp,
                ProgressMode::None,
            );
            let _ = std::fs::remove_dir_all(&tmp);
            out?;
            secs.push(crate::resources::process_cpu_s() - cpu0);
        }
        timed.push((frames.len(), n, secs));
    }
    let fit = |pick: &dyn Fn(&[f64]) -> f64| -> CostModel {
        let t: Vec<f64> = timed.iter().map(|p| pick(&p.2)).collect();
        let per_draw_s = ((t[1] - t[0]) / (15 * n1) as f64).max(0.0);
        // One frame only: its cost goes to the shard's fixed part.
        let per_frame_s = if timed[2].0 == 2 {
            (t[2] - t[0] - per_draw_s * n1 as f64).max(0.0)
        } else {
            0.0
        };
        CostModel {
            fixed_s: (t[0] - per_frame_s - per_draw_s * n1 as f64).max(0.0),
            per_frame_s,
            per_draw_s,
        }
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    Ok(Calibration {
        input: r.entry.input.clone(),
        walk: r.entry.walk.clone(),
        radius: r.entry.radius,
        tilt: r.entry.tilt,
        chains,
        model: fit(&mean),
        model_low: fit(&min),
        model_high: fit(&max),
        timed,
    })
}
