//! `campaign merge`: exact merge of the shards' reducer states per run,
//! results and plots per run, and the campaign summary; the studies over
//! the merged runs are `study.rs`.

use super::plan::Manifest;
use super::shard::{states, ShardState};
use super::study::{
    band_csv, band_panels, band_rows, convergence_csv, convergence_rows, radius_label,
    study_panels, tilt_label,
};
use super::{csv_field, Layout};
use crate::bail;
use crate::error::{Context, Result};
use crate::files::run::{ShardFrames, SHARD_FRAMES};
use crate::files::tables::RunFrames;
use crate::output::write_atomic;
use crate::reducers::{FrameContext, ReduceConfig, Reduction, Tables};
use std::collections::BTreeMap;
use std::path::Path;

/// Result of a merge.
pub struct MergeOutcome {
    pub runs: Vec<(String, Tables)>,
    pub summary_csv: String,
}

fn read(p: &Path) -> Result<String> {
    std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))
}

/// Every frame of run `i` its shards cover (sampled or not) and its muscle
/// names, from the shards' `frames.json`; None for shards written before
/// they kept one (their tables then have rows for sampled frames only).
fn run_frames(m: &Manifest, dir: &Path, i: usize) -> Result<Option<ShardFrames>> {
    let l = Layout::new(dir);
    let mut frames = BTreeMap::new();
    let mut names = Vec::new();
    for s in m.shards.iter().filter(|s| s.run == i) {
        let p = l.shard(s.index).join(SHARD_FRAMES);
        if !p.exists() {
            return Ok(None);
        }
        let sf: ShardFrames =
            serde_json::from_str(&read(&p)?).with_context(|| format!("reading {}", p.display()))?;
        frames.extend(sf.frames);
        names = sf.muscle_names;
    }
    Ok(Some(ShardFrames {
        frames: frames.into_iter().collect(),
        muscle_names: names,
    }))
}

/// The merged reduction of run `i` from its shards' states.
pub fn merge_run(m: &Manifest, dir: &Path, i: usize) -> Result<Reduction> {
    let l = Layout::new(dir);
    let shards: Vec<usize> = m
        .shards
        .iter()
        .filter(|s| s.run == i)
        .map(|s| s.index)
        .collect();
    let mut parts = crate::reducers::Parts::default();
    for &k in &shards {
        let d = l.shard(k);
        let c: ReduceConfig = serde_json::from_str(&read(&d.join("reduce_config.json"))?)?;
        let cs: Vec<FrameContext> = serde_json::from_str(&read(&d.join("contexts.json"))?)?;
        parts
            .add(&format!("shard {k}"), c, cs)
            .map_err(crate::error::Error::msg)?;
    }
    let Some((cfg, ctx)) = parts.finish() else {
        bail!("run {}: no shards", m.runs[i].entry.id)
    };
    let contexts: Vec<FrameContext> = ctx.into_values().collect();
    let mut total = Reduction::new(cfg.clone(), contexts.clone())?;
    for &k in &shards {
        let json = read(&l.shard(k).join("state.json"))?;
        let r = Reduction::from_state_json(cfg.clone(), contexts.clone(), &json)
            .with_context(|| format!("shard {k}: loading reducer state"))?;
        total.merge(&r);
    }
    Ok(total)
}

/// Merges every run; fails (writing nothing) unless every shard is done.
pub fn merge(dir: &Path) -> Result<MergeOutcome> {
    let _lock = super::CampaignLock::wait(dir, "campaign merge")?;
    merge_unlocked(dir)
}

/// [`merge`] for a caller that holds the campaign lock.
pub(crate) fn merge_unlocked(dir: &Path) -> Result<MergeOutcome> {
    let m = Manifest::load(dir)?;
    let st = states(&m, dir);
    let not_done: Vec<String> = st
        .iter()
        .enumerate()
        .filter(|(_, s)| !s.is_done())
        .map(|(k, s)| format!("{k} ({})", s.name()))
        .collect();
    if !not_done.is_empty() {
        bail!(
            "{} of {} shards are not done: {}; run them (`campaign run`, `campaign submit` or `shard run`) first",
            not_done.len(),
            st.len(),
            not_done.join(", ")
        );
    }
    // Written into a staging folder and swapped in whole: a merge stopped
    // part-way (a full disk) leaves the previous results, never a mix.
    let res = Layout::new(dir).results();
    let stage = res.with_file_name(format!(".results.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&stage);
    let written = write_results(&m, dir, &st, &stage);
    let (runs, summary_csv) = match written {
        Ok(v) => v,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&stage);
            return Err(e);
        }
    };
    let old = res.with_file_name(format!(".results.old-{}", std::process::id()));
    if res.exists() {
        std::fs::rename(&res, &old)
            .with_context(|| format!("moving the previous {} aside", res.display()))?;
    }
    std::fs::rename(&stage, &res)
        .with_context(|| format!("renaming {} to {}", stage.display(), res.display()))?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(MergeOutcome { runs, summary_csv })
}

type MergedRuns = (Vec<(String, Tables)>, String);

/// Every run's tables and the campaign summaries, into `res`.
fn write_results(m: &Manifest, dir: &Path, st: &[ShardState], res: &Path) -> Result<MergedRuns> {
    let mut runs = Vec::new();
    for (i, r) in m.runs.iter().enumerate() {
        let tables = merge_run(m, dir, i)?.finish();
        let out = res.join(&r.entry.id);
        // The same writer, frames and plot setting as the run itself.
        let frames = run_frames(m, dir, i)?;
        let all = frames.as_ref().map(|f| RunFrames {
            frames: &f.frames,
            muscle_names: &f.muscle_names,
        });
        let plots = m.run_config(dir, i)?.config.output.plots;
        crate::files::tables::write_tables_with(&tables, &out, all, &[], plots)?;
        write_atomic(&out.join("config.toml"), r.entry.config_toml.as_bytes())?;
        runs.push((r.entry.id.clone(), tables));
    }
    let summary_csv = summary_csv(m, st);
    write_atomic(&res.join("summary.csv"), summary_csv.as_bytes())?;
    crate::output::write_json(&res.join("summary.json"), &summary_json(m, st, dir))?;
    write_atomic(&res.join("runs.csv"), runs_csv(m).as_bytes())?;
    write_atomic(
        &res.join("convergence.csv"),
        convergence_csv(m, &runs).as_bytes(),
    )?;
    let studies = study_panels(&convergence_rows(m, &runs));
    if !studies.is_empty() {
        crate::plot::study_convergence(&studies, &res.join("convergence.png"))?;
    }
    let bands = band_rows(m, &runs);
    write_atomic(
        &res.join("convergence_joint_force.csv"),
        band_csv(&bands).as_bytes(),
    )?;
    let band_studies = band_panels(&bands);
    if !band_studies.is_empty() {
        crate::plot::study_convergence(&band_studies, &res.join("convergence_joint_force.png"))?;
    }
    let grid = super::grid::grid_rows(m, &runs);
    write_atomic(
        &res.join("grid.csv"),
        super::grid::grid_csv(&grid).as_bytes(),
    )?;
    let sweeps = super::grid::tilt_sweeps(&grid);
    if !sweeps.is_empty() {
        crate::plot::tilt_sweep(&sweeps, &res.join("tilt.png"))?;
    }
    crate::output::flush_written();
    Ok((runs, summary_csv))
}

/// One row per shard: `shard,run,label,frames,chains,status,host,threads,wall_s,core_s`.
pub fn summary_csv(m: &Manifest, st: &[ShardState]) -> String {
    let mut s = String::from("shard,run,label,frame_start,frame_end,chain_start,chain_end,status,host,threads,wall_s,core_s\n");
    for (sh, state) in m.shards.iter().zip(st) {
        let r = &m.runs[sh.run].entry;
        let (host, threads, wall, core) = match state {
            ShardState::Done(rec) => (
                rec.host.clone(),
                rec.threads.to_string(),
                format!("{:.3}", rec.wall_s),
                format!("{:.3}", rec.core_s),
            ),
            _ => (String::new(), String::new(), "NaN".into(), "NaN".into()),
        };
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}\n",
            sh.index,
            r.id,
            csv_field(&r.label),
            sh.frames[0],
            sh.frames[1],
            sh.chains[0],
            sh.chains[1],
            state.name(),
            csv_field(&host),
            threads,
            wall,
            core
        ));
    }
    s
}

fn summary_json(m: &Manifest, st: &[ShardState], dir: &Path) -> serde_json::Value {
    let recs: Vec<_> = st
        .iter()
        .filter_map(|s| match s {
            ShardState::Done(r) => Some(r),
            _ => None,
        })
        .collect();
    let wall: f64 = recs.iter().map(|r| r.wall_s).sum();
    let core: f64 = recs.iter().map(|r| r.core_s).sum();
    let first = recs
        .iter()
        .map(|r| r.started_unix_s)
        .fold(f64::INFINITY, f64::min);
    let last = recs
        .iter()
        .map(|r| r.started_unix_s + r.wall_s)
        .fold(f64::NEG_INFINITY, f64::max);
    let estimate = std::fs::read_to_string(Layout::new(dir).estimate())
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    let est = |k: &str| estimate.as_ref().and_then(|v| v[k].as_f64());
    let max_shard = recs.iter().map(|r| r.core_s).fold(0.0, f64::max);
    let ratio = |actual: f64, e: Option<f64>| e.filter(|&e| e > 0.0).map(|e| actual / e);
    serde_json::json!({
        "campaign": m.name,
        "runs": m.runs.len(),
        "shards": m.shards.len(),
        "shards_done": recs.len(),
        "shard_wall_s_total": wall,
        "core_s_total": core,
        "core_hours": core / 3600.0,
        "estimated_core_hours": est("core_hours"),
        "estimated_core_hours_low": est("core_hours_low"),
        "estimated_core_hours_high": est("core_hours_high"),
        "actual_over_estimate": ratio(core / 3600.0, est("core_hours")),
        "max_shard_core_s": max_shard,
        "estimated_max_shard_core_s_high": est("max_shard_core_s_high"),
        "elapsed_s": if recs.is_empty() { 0.0 } else { last - first },
    })
}

/// `run,label,input,walk,radius,tilt,samples_per_frame,base_seed,seed,study,n_frames,chains_per_frame`.
pub fn runs_csv(m: &Manifest) -> String {
    let mut s = String::from(
        "run,label,input,walk,radius,tilt,samples_per_frame,base_seed,seed,study,n_frames,chains_per_frame\n",
    );
    for r in &m.runs {
        let e = &r.entry;
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}\n",
            e.id,
            csv_field(&e.label),
            csv_field(&e.input),
            e.walk,
            radius_label(e),
            tilt_label(e),
            e.samples_per_frame,
            e.base_seed,
            e.seed,
            e.study,
            r.n_frames,
            r.chains_per_frame
        ));
    }
    s
}
