//! `results/grid.csv` (and `results/tilt.png`): one row per run and joint
//! with the grid point and what the band and the draws look like there:
//! mean over frames of the q05-q95 and min-max joint-force band widths, the
//! median and J_act's force (all BW), and the mean distance to J_act. A
//! sweep over `grid.tilt` is then one table and one plot.

use super::plan::Manifest;
use crate::reducers::Tables;
use std::collections::BTreeMap;

/// One run × joint of the grid.
pub struct GridRow {
    pub run: String,
    pub label: String,
    pub input: String,
    pub walk: String,
    pub radius: String,
    pub tilt: f64,
    pub samples_per_frame: u64,
    pub seed: u64,
    pub study: String,
    pub joint: String,
    pub frames: usize,
    pub q05_q95_bw: f64,
    pub min_max_bw: f64,
    pub median_bw: f64,
    pub j_act_bw: f64,
    pub mean_distance_j_act: f64,
}

/// The rows, in run order.
pub fn grid_rows(m: &Manifest, runs: &[(String, Tables)]) -> Vec<GridRow> {
    let mut rows = Vec::new();
    for (pr, (_, t)) in m.runs.iter().zip(runs) {
        let e = &pr.entry;
        let with_draws: Vec<_> = t.frames.iter().filter(|f| f.n_draws > 0).collect();
        let mean = |v: Vec<f64>| {
            let v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let distance = mean(with_draws.iter().map(|f| f.mean_distance).collect());
        for joint in t.joint_names() {
            let js: Vec<(f64, &crate::reducers::JointSummary)> = with_draws
                .iter()
                .filter_map(|f| {
                    let j = f.joints.iter().find(|j| j.name == joint)?;
                    Some((f.body_weight_n, j))
                })
                .collect();
            let per = |g: fn(&crate::reducers::JointSummary) -> f64| {
                mean(js.iter().map(|(bw, j)| g(j) / bw).collect())
            };
            rows.push(GridRow {
                run: e.id.clone(),
                label: e.label.clone(),
                input: e.input.clone(),
                walk: e.walk.clone(),
                radius: e.radius.map_or("box".into(), |x| format!("{x:?}")),
                tilt: e.tilt.unwrap_or(0.0),
                samples_per_frame: e.samples_per_frame,
                seed: e.base_seed,
                study: e.study.clone(),
                joint: joint.clone(),
                frames: js.len(),
                q05_q95_bw: per(|j| j.quantiles_n[4] - j.quantiles_n[0]),
                min_max_bw: per(|j| j.max_n - j.min_n),
                median_bw: per(|j| j.quantiles_n[2]),
                j_act_bw: per(|j| j.j_act_n),
                mean_distance_j_act: distance,
            });
        }
    }
    rows
}

/// `results/grid.csv`.
pub fn grid_csv(rows: &[GridRow]) -> String {
    let mut s = String::from(
        "run,label,input,walk,radius,tilt,samples_per_frame,seed,study,joint,frames,\
         mean_q05_q95_width_bw,mean_min_max_width_bw,mean_median_bw,mean_j_act_bw,\
         mean_distance_j_act\n",
    );
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{},{:?},{},{},{},{},{},{:?},{:?},{:?},{:?},{:?}\n",
            r.run,
            super::csv_field(&r.label),
            super::csv_field(&r.input),
            r.walk,
            r.radius,
            r.tilt,
            r.samples_per_frame,
            r.seed,
            r.study,
            super::csv_field(&r.joint),
            r.frames,
            r.q05_q95_bw,
            r.min_max_bw,
            r.median_bw,
            r.j_act_bw,
            r.mean_distance_j_act
        ));
    }
    s
}

/// The tilt sweeps among `rows`: per (input, walk, radius, N, seed, study)
/// with at least two tilts, each joint's band widths and the mean distance
/// against β.
pub fn tilt_sweeps(rows: &[GridRow]) -> Vec<crate::plot::TiltSweep> {
    type Key = (String, String, String, u64, u64, String);
    let mut groups: BTreeMap<Key, Vec<&GridRow>> = BTreeMap::new();
    for r in rows {
        let key = (
            r.input.clone(),
            r.walk.clone(),
            r.radius.clone(),
            r.samples_per_frame,
            r.seed,
            r.study.clone(),
        );
        groups.entry(key).or_default().push(r);
    }
    let mut out = Vec::new();
    for ((input, walk, radius, n, seed, _), mut g) in groups {
        g.sort_by(|a, b| a.tilt.total_cmp(&b.tilt).then(a.joint.cmp(&b.joint)));
        let mut beta: Vec<f64> = g.iter().map(|r| r.tilt).collect();
        beta.dedup_by(|a, b| a.to_bits() == b.to_bits());
        if beta.len() < 2 {
            continue;
        }
        let mut joints: Vec<(String, Vec<f64>)> = Vec::new();
        let mut distance = vec![f64::NAN; beta.len()];
        for r in &g {
            let k = beta
                .iter()
                .position(|b| b.to_bits() == r.tilt.to_bits())
                .expect("listed");
            distance[k] = r.mean_distance_j_act;
            let at = match joints.iter().position(|(j, _)| *j == r.joint) {
                Some(i) => i,
                None => {
                    joints.push((r.joint.clone(), vec![f64::NAN; beta.len()]));
                    joints.len() - 1
                }
            };
            joints[at].1[k] = r.q05_q95_bw;
        }
        out.push(crate::plot::TiltSweep {
            title: format!("{input} {walk} r={radius} N={n} seed {seed}"),
            beta,
            joints,
            distance,
        });
    }
    out
}
