//! CSV and JSON text of the [`Tables`], and writing them into a directory.
//! Numbers use Rust's shortest round-trip formatting (`NaN`, `inf` where
//! undefined); headers carry units (`_n` = N, `_bw` = body weights, `time`
//! in s, activations and ratios dimensionless).

use super::summary::{Row, Tables};
use crate::error::{Context, Result};
use std::fmt::Write as _;
use std::path::Path;

/// One line of `manifest.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct ManifestEntry {
    pub file: String,
    pub description: String,
    pub units: String,
}

/// A text file to write, with its manifest line.
#[derive(Clone, Debug, PartialEq)]
pub struct OutputFile {
    pub entry: ManifestEntry,
    pub contents: String,
}

fn entry(file: impl Into<String>, description: &str, units: &str) -> ManifestEntry {
    ManifestEntry {
        file: file.into(),
        description: description.into(),
        units: units.into(),
    }
}

/// `joint_force_<joint>.csv` with the joint name reduced to `[A-Za-z0-9_-]`.
pub fn joint_file_name(joint: &str) -> String {
    let s: String = joint
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    format!("joint_force_{s}.csv")
}

/// Which reference width a range ratio uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RatioRef {
    /// LP range (Eq 3.4).
    Lp,
    /// Allowed box (Eq 5.7).
    Box,
}

/// `time,<muscle>,...`, one row per frame: r_i vs the LP range or the box.
pub fn range_ratio_csv(t: &Tables, r: RatioRef) -> String {
    let mut s = String::from("time");
    for n in &t.muscle_names {
        let _ = write!(s, ",{n}");
    }
    s.push('\n');
    let nan = vec![f64::NAN; t.muscle_names.len()];
    for r0 in t.rows() {
        let v = match (r0.summary, r) {
            (Some(f), RatioRef::Lp) => &f.ratio_lp,
            (Some(f), RatioRef::Box) => &f.ratio_box,
            (None, _) => &nan,
        };
        row(&mut s, r0.time_s, v);
    }
    s
}

/// The row of a frame without data: `time,frame`, the given cells, then
/// `n_nan` NaN.
fn nan_row(s: &mut String, r: &Row, cells: &[&str], n_nan: usize) {
    let _ = write!(s, "{:?},{}", r.time_s, r.frame_idx);
    for c in cells {
        let _ = write!(s, ",{c}");
    }
    for _ in 0..n_nan {
        s.push_str(",NaN");
    }
    s.push('\n');
}

fn row(s: &mut String, first: f64, v: &[f64]) {
    let _ = write!(s, "{first:?}");
    for x in v {
        let _ = write!(s, ",{x:?}");
    }
    s.push('\n');
}

/// `frame,time,bin_lo,bin_hi,count`; the overflow bin has `bin_hi = inf`.
pub fn distance_hist_csv(t: &Tables) -> String {
    let mut s = String::from("frame,time,bin_lo,bin_hi,count\n");
    for f in &t.frames {
        let h = &f.distance;
        for (k, c) in h.counts().iter().enumerate() {
            let _ = writeln!(
                s,
                "{},{:?},{:?},{:?},{c}",
                f.frame_idx,
                f.time_s,
                h.edge(k),
                h.edge(k + 1)
            );
        }
        let _ = writeln!(
            s,
            "{},{:?},{:?},inf,{}",
            f.frame_idx,
            f.time_s,
            h.max(),
            h.overflow()
        );
    }
    s
}

/// Per frame statistics of ‖F_j‖ for `joint`, in N and BW.
pub fn joint_force_csv(t: &Tables, joint: &str) -> String {
    let stats = [
        "min", "max", "mean", "sd", "q05", "q25", "q50", "q75", "q95", "j_act",
    ];
    let mut s = String::from("time,frame,n,overflow");
    for unit in ["n", "bw"] {
        for st in stats {
            let _ = write!(s, ",{st}_{unit}");
        }
    }
    s.push('\n');
    for r in t.rows() {
        let found = r
            .summary
            .and_then(|f| f.joints.iter().find(|j| j.name == joint).map(|j| (f, j)));
        let Some((f, j)) = found else {
            if t.fills_missing() {
                nan_row(&mut s, &r, &["0", "0"], 2 * stats.len());
            }
            continue;
        };
        let mut v = vec![j.min_n, j.max_n, j.mean_n, j.sd_n];
        v.extend_from_slice(&j.quantiles_n);
        v.push(j.j_act_n);
        let bw: Vec<f64> = v.iter().map(|x| x / f.body_weight_n).collect();
        let _ = write!(
            s,
            "{:?},{},{},{}",
            f.time_s,
            f.frame_idx,
            j.n,
            j.hist.overflow()
        );
        for x in v.iter().chain(&bw) {
            let _ = write!(s, ",{x:?}");
        }
        s.push('\n');
    }
    s
}

/// `time,frame,reference_n,tolerance,count,empty,<muscle>...` with r_i of
/// Met_close vs the box (Eq 5.7); `empty = 1` marks a frame with no close
/// draw (its r_i are NaN). Only frames with a reference force.
pub fn met_close_csv(t: &Tables) -> String {
    let mut s = String::from("time,frame,reference_n,tolerance,count,empty");
    for n in &t.muscle_names {
        let _ = write!(s, ",{n}");
    }
    s.push('\n');
    for r in t.rows() {
        let Some((f, m)) = r.summary.and_then(|f| f.met.as_ref().map(|m| (f, m))) else {
            if t.fills_missing() {
                // reference_n, tolerance, count (0), empty; then the muscles.
                nan_row(
                    &mut s,
                    &r,
                    &["NaN", "NaN", "0", "NaN"],
                    t.muscle_names.len(),
                );
            }
            continue;
        };
        let _ = write!(
            s,
            "{:?},{},{:?},{:?},{},{}",
            f.time_s,
            f.frame_idx,
            m.measured_n,
            m.tolerance,
            m.count,
            u8::from(m.count == 0)
        );
        for x in &m.ratio_box {
            let _ = write!(s, ",{x:?}");
        }
        s.push('\n');
    }
    s
}

/// J_met per frame: its force, identity `(chain, step)` and full draw.
pub fn j_met_csv(t: &Tables) -> String {
    let mut s = String::from("time,frame,reference_n,force_n,error_n,force_bw,chain,step");
    for n in t.muscle_names.iter().chain(&t.reserve_names) {
        let _ = write!(s, ",{n}");
    }
    s.push('\n');
    for r in t.rows() {
        let found = r.summary.and_then(|f| {
            f.met
                .as_ref()
                .and_then(|m| m.j_met.as_ref().map(|j| (f, m, j)))
        });
        let Some((f, m, j)) = found else {
            if t.fills_missing() {
                let n = 6 + t.muscle_names.len() + t.reserve_names.len();
                nan_row(&mut s, &r, &[], n);
            }
            continue;
        };
        let _ = write!(
            s,
            "{:?},{},{:?},{:?},{:?},{:?},{},{}",
            f.time_s,
            f.frame_idx,
            m.measured_n,
            j.force_n,
            j.force_n - m.measured_n,
            j.force_n / f.body_weight_n,
            j.chain_idx,
            j.step
        );
        for x in &j.sample {
            let _ = write!(s, ",{x:?}");
        }
        s.push('\n');
    }
    s
}

/// `solution,n_frames,rmse_bw,r2` (Eq 5.5–5.6).
pub fn fit_metrics_csv(t: &Tables, supplied: &[(String, Vec<f64>)]) -> String {
    let mut s = String::from("solution,n_frames,rmse_bw,r2\n");
    for (name, m) in t.fit_metrics(supplied) {
        let _ = writeln!(s, "{name},{},{:?},{:?}", m.n_frames, m.rmse, m.r2);
    }
    s
}

/// Long table `frame,time,muscle,checkpoint_n,per_chain,n_draws,complete,r_lp`.
pub fn convergence_csv(t: &Tables) -> String {
    let mut s = String::from("frame,time,muscle,checkpoint_n,per_chain,n_draws,complete,r_lp\n");
    for f in &t.frames {
        for (i, name) in t.muscle_names.iter().enumerate() {
            for c in &f.convergence {
                let _ = writeln!(
                    s,
                    "{},{:?},{name},{},{},{},{},{:?}",
                    f.frame_idx,
                    f.time_s,
                    c.n,
                    c.per_chain,
                    c.n_draws,
                    u8::from(c.complete),
                    c.ratio_lp[i]
                );
            }
        }
    }
    s
}

/// Long table of the ‖F_j‖ band at each checkpoint:
/// `frame,time,joint,checkpoint_n,n_draws,complete,min_n,q05_n,q95_n,max_n,width_q05_q95_bw,width_min_max_bw`.
pub fn convergence_joint_force_csv(t: &Tables) -> String {
    let mut s = String::from(
        "frame,time,joint,checkpoint_n,n_draws,complete,min_n,q05_n,q95_n,max_n,\
         width_q05_q95_bw,width_min_max_bw\n",
    );
    for f in &t.frames {
        for (j, joint) in f.joints.iter().enumerate() {
            for c in &f.convergence {
                let b = c.joints[j];
                let bw = f.body_weight_n;
                let _ = writeln!(
                    s,
                    "{},{:?},{},{},{},{},{:?},{:?},{:?},{:?},{:?},{:?}",
                    f.frame_idx,
                    f.time_s,
                    joint.name,
                    c.n,
                    c.n_draws,
                    u8::from(c.complete),
                    b.min_n,
                    b.q05_n,
                    b.q95_n,
                    b.max_n,
                    (b.q95_n - b.q05_n) / bw,
                    (b.max_n - b.min_n) / bw
                );
            }
        }
    }
    s
}

/// `muscle,max_change,frame,still_changing,threshold`.
pub fn convergence_verdict_csv(t: &Tables) -> String {
    let mut s = String::from("muscle,max_change,frame,still_changing,threshold\n");
    for v in &t.verdicts {
        let frame = v.frame_idx.map_or(String::new(), |f| f.to_string());
        let _ = writeln!(
            s,
            "{},{:?},{frame},{},{:?}",
            v.muscle,
            v.max_change,
            u8::from(v.still_changing),
            t.convergence_threshold
        );
    }
    s
}

/// Every table, with its manifest line.
pub fn output_files(t: &Tables, supplied: &[(String, Vec<f64>)]) -> Vec<OutputFile> {
    let mut v = vec![
        OutputFile {
            entry: entry(
                "range_ratio_lp.csv",
                "per frame and muscle: sampled activation range / LP range (Eq 3.4); 1 where the LP range is zero",
                "time s; ratio dimensionless",
            ),
            contents: range_ratio_csv(t, RatioRef::Lp),
        },
        OutputFile {
            entry: entry(
                "range_ratio_box.csv",
                "per frame and muscle: sampled activation range / allowed box aH - aL (Eq 5.7)",
                "time s; ratio dimensionless",
            ),
            contents: range_ratio_csv(t, RatioRef::Box),
        },
        OutputFile {
            entry: entry(
                "distance_hist.csv",
                "per frame histogram of ||a_k - a_act||_2 over muscles (Eq 3.5), fixed edges, last row overflow",
                "time s; bin edges in activation units; count = draws",
            ),
            contents: distance_hist_csv(t),
        },
    ];
    for j in t.joint_names() {
        v.push(OutputFile {
            entry: entry(
                joint_file_name(&j),
                &format!("per frame ||F_{j}|| of the draws: count, min, max, mean, sd, quantiles from a histogram (within one bin, 0.02 BW by default), J_act"),
                "time s; _n in N, _bw in body weights",
            ),
            contents: joint_force_csv(t, &j),
        });
    }
    v.extend(met_files(t, supplied));
    v.extend(convergence_files(t));
    v
}

/// Met_close, J_met and the fit metrics, when the run has a reference force.
fn met_files(t: &Tables, supplied: &[(String, Vec<f64>)]) -> Vec<OutputFile> {
    let mut v = Vec::new();
    if t.met_joint().is_some() {
        let label = &t.reference_label;
        v.push(OutputFile {
            entry: entry(
                "met_close.csv",
                &format!("per frame with a {label} force (reference_n): draws within tolerance of it (Met_close), empty flag, their r_i vs the box (Eq 5.7)"),
                "time s; reference_n N; tolerance fraction; r_i dimensionless",
            ),
            contents: met_close_csv(t),
        });
        v.push(OutputFile {
            entry: entry(
                "j_met.csv",
                &format!("per frame: the draw whose joint force is closest to the {label} one (J_met), ties by (chain, step)"),
                "time s; _n N; _bw body weights; activations dimensionless",
            ),
            contents: j_met_csv(t),
        });
        v.push(OutputFile {
            entry: entry(
                "fit_metrics.csv",
                &format!("RMSE (Eq 5.5) and R^2 (Eq 5.6) of J_act, J_met and supplied force trajectories vs the {label} force"),
                "rmse in body weights; r2 dimensionless",
            ),
            contents: fit_metrics_csv(t, supplied),
        });
    }
    v
}

/// r_i at the sample-size checkpoints, and the verdict per muscle.
fn convergence_files(t: &Tables) -> Vec<OutputFile> {
    let mut v = Vec::new();
    v.push(OutputFile {
        entry: entry(
            "convergence.csv",
            "per frame, muscle and sample-size checkpoint N (each chain's first ceil(N/C) draws): r_i vs the LP range",
            "time s; checkpoint_n draws; r_lp dimensionless",
        ),
        contents: convergence_csv(t),
    });
    if t.frames
        .iter()
        .any(|f| !f.joints.is_empty() && !f.convergence.is_empty())
    {
        v.push(OutputFile {
            entry: entry(
                "convergence_joint_force.csv",
                "per frame, joint and sample-size checkpoint N (the same prefixes): the sampled ||F_j|| band (min, 5 % and 95 % quantiles, max) and its widths",
                "time s; checkpoint_n draws; forces N; widths in body weights",
            ),
            contents: convergence_joint_force_csv(t),
        });
    }
    if !t.verdicts.is_empty() {
        v.push(OutputFile {
            entry: entry(
                "convergence_verdict.csv",
                "per muscle: largest |change of r_i| from the second-to-last to the last checkpoint over frames; still_changing if above threshold",
                "dimensionless",
            ),
            contents: convergence_verdict_csv(t),
        });
    }
    v
}

/// `manifest.json`: `{"schema_version": 1, "files": [{file, description, units}]}`.
pub fn manifest_json(entries: &[ManifestEntry]) -> String {
    let files: Vec<serde_json::Value> = entries
        .iter()
        .map(|e| {
            serde_json::json!({
                "file": e.file,
                "description": e.description,
                "units": e.units,
            })
        })
        .collect();
    let mut s = serde_json::to_string_pretty(&serde_json::json!({
        "schema_version": 1,
        "files": files,
    }))
    .expect("serialisable");
    s.push('\n');
    s
}

/// Writes `files` into `dir` (created if missing), then `manifest.json`
/// listing them and `also` (files written by others, e.g. plots). Returns the
/// manifest entries.
pub fn write_dir(
    dir: &Path,
    files: &[OutputFile],
    also: &[ManifestEntry],
) -> Result<Vec<ManifestEntry>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut entries = Vec::new();
    for f in files {
        crate::output::write_atomic(&dir.join(&f.entry.file), f.contents.as_bytes())?;
        entries.push(f.entry.clone());
    }
    entries.extend_from_slice(also);
    crate::output::write_atomic(
        &dir.join("manifest.json"),
        manifest_json(&entries).as_bytes(),
    )?;
    Ok(entries)
}
