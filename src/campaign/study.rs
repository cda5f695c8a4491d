//! The campaign's studies over its merged runs: the convergence of the
//! range ratios and of the joint-force bands on sample size, as tables
//! and panels for the plots.

use super::csv_field;
use super::plan::Manifest;
use crate::reducers::Tables;
use std::collections::BTreeMap;

/// A run's radius in tables: `box` without one.
pub(super) fn radius_label(e: &super::spec::RunEntry) -> String {
    e.radius.map_or("box".into(), |x| format!("{x:?}"))
}

/// A run's tilt β in tables: `0` (the uniform target) without one.
pub(super) fn tilt_label(e: &super::spec::RunEntry) -> String {
    e.tilt.map_or("0".into(), |b| format!("{b:?}"))
}

/// The study's panels for [`crate::plot::study_convergence`]: one per
/// (input, walk, radius, seed) with at least two sample sizes.
pub(super) fn study_panels(rows: &BTreeMap<StudyKey, (f64, f64)>) -> Vec<crate::plot::StudyPanel> {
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
pub(super) type BandRows = BTreeMap<StudyKey, [f64; 4]>;

pub(super) fn band_rows(m: &Manifest, runs: &[(String, Tables)]) -> BandRows {
    let mut rows = BandRows::new();
    for (pr, (_, t)) in m.runs.iter().zip(runs) {
        let e = &pr.entry;
        let mut put = |joint: &str, n: u64, w: (f64, f64), prefix: bool| {
            let v = rows.entry(study_key(e, joint, n)).or_insert([f64::NAN; 4]);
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
pub(super) fn band_csv(rows: &BandRows) -> String {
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
pub(super) fn band_panels(rows: &BandRows) -> Vec<crate::plot::StudyPanel> {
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

/// The key of run `e`'s row for `what` (a muscle or a joint) at `n` draws.
fn study_key(e: &super::spec::RunEntry, what: &str, n: u64) -> StudyKey {
    (
        e.input.clone(),
        e.walk.clone(),
        radius_label(e),
        tilt_label(e),
        e.base_seed,
        what.to_string(),
        n,
    )
}

/// The rows of [`convergence_csv`]: (prefix, independent) mean r_LP.
pub fn convergence_rows(m: &Manifest, runs: &[(String, Tables)]) -> BTreeMap<StudyKey, (f64, f64)> {
    let mut rows: BTreeMap<StudyKey, (f64, f64)> = BTreeMap::new();
    for (pr, (_, t)) in m.runs.iter().zip(runs) {
        let e = &pr.entry;
        let mut put = |n: u64, r: Vec<f64>, prefix: bool| {
            for (i, name) in t.muscle_names.iter().enumerate() {
                let v = rows
                    .entry(study_key(e, name, n))
                    .or_insert((f64::NAN, f64::NAN));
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
