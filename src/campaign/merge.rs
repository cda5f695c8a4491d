//! `campaign merge`: exact merge of the shards' reducer states per run,
//! results and plots per run, the campaign summary and the side-by-side
//! convergence table.

use super::plan::Manifest;
use super::shard::{states, ShardState};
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

/// A run's radius in tables: `box` without one.
fn radius_label(e: &super::spec::RunEntry) -> String {
    e.radius.map_or("box".into(), |x| format!("{x:?}"))
}

/// A run's tilt β in tables: `0` (the uniform target) without one.
fn tilt_label(e: &super::spec::RunEntry) -> String {
    e.tilt.map_or("0".into(), |b| format!("{b:?}"))
}

/// The study's panels for [`crate::plot::study_convergence`]: one per
/// (input, walk, radius, seed) with at least two sample sizes.
fn study_panels(rows: &BTreeMap<StudyKey, (f64, f64)>) -> Vec<crate::plot::StudyPanel> {
    type PanelKey = (String, String, String, String, u64);
    let mut panels: BTreeMap<PanelKey, crate::plot::StudyPanel> = BTreeMap::new();
    for ((input, walk, radius, tilt, seed, muscle, n), &(p, ind)) in rows {
        let b = if tilt == "0" {
            String::new()
        } else {
            format!(" beta={tilt}")
        };
        let panel = panels
            .entry((
                input.clone(),
                walk.clone(),
                radius.clone(),
                tilt.clone(),
                *seed,
            ))
            .or_insert_with(|| crate::plot::StudyPanel {
                title: format!("{input} {walk} r={radius}{b} seed {seed}: r_i vs N"),
                y_desc: "mean r_i over frames".into(),
                unit_line: true,
                muscles: Vec::new(),
            });
        match panel.muscles.iter_mut().find(|(m, _)| m == muscle) {
            Some((_, pts)) => pts.push((*n, p, ind)),
            None => panel.muscles.push((muscle.clone(), vec![(*n, p, ind)])),
        }
    }
    panels
        .into_values()
        .filter(|p| p.muscles.iter().any(|(_, pts)| pts.len() >= 2))
        .collect()
}

/// (input, walk, radius, tilt, seed, joint, N) → the mean band widths over frames
/// in BW: (prefix q05-q95, prefix min-max, independent q05-q95, independent
/// min-max), NaN where the campaign has no such run.
type BandRows = BTreeMap<StudyKey, [f64; 4]>;

fn band_rows(m: &Manifest, runs: &[(String, Tables)]) -> BandRows {
    let mut rows = BandRows::new();
    for (pr, (_, t)) in m.runs.iter().zip(runs) {
        let e = &pr.entry;
        let (radius, tilt) = (radius_label(e), tilt_label(e));
        let mut put = |joint: &str, n: u64, w: (f64, f64), prefix: bool| {
            let key = (
                e.input.clone(),
                e.walk.clone(),
                radius.clone(),
                tilt.clone(),
                e.base_seed,
                joint.to_string(),
                n,
            );
            let v = rows.entry(key).or_insert([f64::NAN; 4]);
            let at = if prefix { 0 } else { 2 };
            v[at] = w.0;
            v[at + 1] = w.1;
        };
        for joint in t.joint_names() {
            match e.study.as_str() {
                "prefixes" => {
                    for (&n, &w) in t
                        .checkpoints
                        .iter()
                        .zip(&crate::plot::band_widths(t, &joint))
                    {
                        put(&joint, n, w, true);
                    }
                }
                "independent" => put(&joint, e.samples_per_frame, whole_band(t, &joint), false),
                _ => {}
            }
        }
    }
    rows
}

/// Mean over frames with draws of a joint's whole-run band widths, BW.
fn whole_band(t: &Tables, joint: &str) -> (f64, f64) {
    let (mut q, mut mm, mut k) = (0.0, 0.0, 0u32);
    for f in &t.frames {
        if let Some(j) = f.joints.iter().find(|j| j.name == joint && j.n > 0) {
            q += (j.quantiles_n[4] - j.quantiles_n[0]) / f.body_weight_n;
            mm += (j.max_n - j.min_n) / f.body_weight_n;
            k += 1;
        }
    }
    if k == 0 {
        (f64::NAN, f64::NAN)
    } else {
        (q / k as f64, mm / k as f64)
    }
}

/// `results/convergence_joint_force.csv`.
fn band_csv(rows: &BandRows) -> String {
    let mut s = String::from(
        "input,walk,radius,tilt,seed,joint,n,prefix_q05_q95_bw,prefix_min_max_bw,\
         independent_q05_q95_bw,independent_min_max_bw\n",
    );
    for ((input, walk, radius, tilt, seed, joint, n), v) in rows {
        s.push_str(&format!(
            "{},{walk},{radius},{tilt},{seed},{},{n},{:?},{:?},{:?},{:?}\n",
            csv_field(input),
            csv_field(joint),
            v[0],
            v[1],
            v[2],
            v[3]
        ));
    }
    s
}

/// The band study's panels: per (input, walk, radius, seed), each joint's
/// q05-q95 and min-max width as two series.
fn band_panels(rows: &BandRows) -> Vec<crate::plot::StudyPanel> {
    let mut as_rows: BTreeMap<StudyKey, (f64, f64)> = BTreeMap::new();
    for ((input, walk, radius, tilt, seed, joint, n), v) in rows {
        for (label, p, ind) in [("q05-q95", v[0], v[2]), ("min-max", v[1], v[3])] {
            let key = (
                input.clone(),
                walk.clone(),
                radius.clone(),
                tilt.clone(),
                *seed,
                format!("{joint} {label}"),
                *n,
            );
            as_rows.insert(key, (p, ind));
        }
    }
    let mut panels = study_panels(&as_rows);
    for p in &mut panels {
        p.y_desc = "mean band width over frames (BW)".into();
        p.unit_line = false;
        p.title = p.title.replace("r_i vs N", "joint-force band width vs N");
    }
    panels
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

/// Mean over frames (with draws) of each muscle's r_i, from `f`.
fn mean_ratio(
    t: &Tables,
    f: impl Fn(&crate::reducers::FrameSummary) -> Option<Vec<f64>>,
) -> Vec<f64> {
    let m = t.muscle_names.len();
    let (mut sum, mut n) = (vec![0.0; m], vec![0usize; m]);
    for fr in &t.frames {
        if let Some(r) = f(fr) {
            for i in 0..m {
                if r[i].is_finite() {
                    sum[i] += r[i];
                    n[i] += 1;
                }
            }
        }
    }
    (0..m)
        .map(|i| {
            if n[i] == 0 {
                f64::NAN
            } else {
                sum[i] / n[i] as f64
            }
        })
        .collect()
}

/// Sample-size study, side by side: one row per (input, walk, radius, seed,
/// muscle, N) with the mean r_LP over frames as a prefix of the longest run
/// (`prefix_r_lp`, complete checkpoints only) and of an independent run of
/// N draws (`independent_r_lp`); NaN where the campaign has no such run.
/// (input, walk, radius, tilt, seed, muscle, N) of a sample-size study row.
pub type StudyKey = (String, String, String, String, u64, String, u64);

/// The rows of [`convergence_csv`]: (prefix, independent) mean r_LP.
pub fn convergence_rows(m: &Manifest, runs: &[(String, Tables)]) -> BTreeMap<StudyKey, (f64, f64)> {
    let mut rows: BTreeMap<StudyKey, (f64, f64)> = BTreeMap::new();
    for (pr, (_, t)) in m.runs.iter().zip(runs) {
        let e = &pr.entry;
        let (radius, tilt) = (radius_label(e), tilt_label(e));
        let mut put = |n: u64, r: Vec<f64>, prefix: bool| {
            for (i, name) in t.muscle_names.iter().enumerate() {
                let key = (
                    e.input.clone(),
                    e.walk.clone(),
                    radius.clone(),
                    tilt.clone(),
                    e.base_seed,
                    name.clone(),
                    n,
                );
                let v = rows.entry(key).or_insert((f64::NAN, f64::NAN));
                if prefix {
                    v.0 = r[i];
                } else {
                    v.1 = r[i];
                }
            }
        };
        match e.study.as_str() {
            "prefixes" => {
                for (ci, &n) in t.checkpoints.iter().enumerate() {
                    let r = mean_ratio(t, |f| {
                        f.convergence
                            .get(ci)
                            .filter(|c| c.complete)
                            .map(|c| c.ratio_lp.clone())
                    });
                    put(n, r, true);
                }
            }
            "independent" => {
                let r = mean_ratio(t, |f| (f.n_draws > 0).then(|| f.ratio_lp.clone()));
                put(e.samples_per_frame, r, false);
            }
            _ => {}
        }
    }
    rows
}

/// [`convergence_rows`] as CSV.
pub fn convergence_csv(m: &Manifest, runs: &[(String, Tables)]) -> String {
    let rows = convergence_rows(m, runs);
    let mut s = String::from("input,walk,radius,tilt,seed,muscle,n,prefix_r_lp,independent_r_lp\n");
    for ((input, walk, radius, tilt, seed, muscle, n), (p, ind)) in rows {
        s.push_str(&format!(
            "{},{walk},{radius},{tilt},{seed},{},{n},{p:?},{ind:?}\n",
            csv_field(&input),
            csv_field(&muscle)
        ));
    }
    s
}
