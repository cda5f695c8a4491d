//! The files of a calibration: `calibration.csv` (the score surface),
//! `calibration_trials.csv`, `calibration_frames.csv` (each frame at the
//! chosen weights), `calibration.json` and `calibration.png`.

use super::{CalibrateArgs, Calibration, Evaluation, SetScore, Trial, TrialScore};
use crate::error::{Context, Result};
use std::path::{Path, PathBuf};

/// Writes the calibration's files into `dir`.
pub fn write(c: &Calibration, args: &CalibrateArgs, dir: &Path) -> Result<Vec<PathBuf>> {
    use crate::output::write_atomic;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut written = Vec::new();
    let mut put = |name: &str, bytes: &[u8]| -> Result<()> {
        let p = dir.join(name);
        write_atomic(&p, bytes)?;
        written.push(p);
        Ok(())
    };
    put("calibration.csv", curve_csv(c).as_bytes())?;
    put("calibration_trials.csv", trials_csv(c, args).as_bytes())?;
    put("calibration_frames.csv", frames_csv(c, args).as_bytes())?;
    put(
        "calibration.json",
        serde_json::to_string_pretty(&summary_json(c, args))?.as_bytes(),
    )?;
    let png = dir.join("calibration.png");
    let e = &c.evaluations[c.best];
    crate::plot::calibration_curve(&curve_points(c), (e.beta, e.gamma), &args.joint, &png)?;
    written.push(png);
    crate::output::flush_written();
    Ok(written)
}

fn curve_points(c: &Calibration) -> crate::plot::CalibrationCurve {
    crate::plot::CalibrationCurve {
        beta: c.evaluations.iter().map(|e| e.beta).collect(),
        gamma: c.evaluations.iter().map(|e| e.gamma).collect(),
        fit: c.evaluations.iter().map(|e| e.fit.crps_bw).collect(),
        held_out: c.evaluations.iter().map(|e| e.held_out.crps_bw).collect(),
    }
}

fn curve_csv(c: &Calibration) -> String {
    let mut s = String::from(
        "beta,gamma,stage,crps_fit_bw,crps_held_out_bw,inside_q05_q95_fit,inside_q05_q95_held_out,\
         inside_min_max_fit,inside_min_max_held_out,frames_fit,frames_held_out,mean_j,\
         mean_load_sq_bw2,mean_distance_j_act,mean_q05_bw,mean_median_bw,mean_q95_bw,max_rhat,\
         min_ess_bulk,frames_converged,frames_sampled,chosen\n",
    );
    for (i, e) in c.evaluations.iter().enumerate() {
        let n = e.trials.len() as f64;
        let mean = |f: fn(&TrialScore) -> f64| e.trials.iter().map(f).sum::<f64>() / n;
        let max_rhat = e.trials.iter().map(|t| t.max_rhat).fold(f64::NAN, f64::max);
        let min_ess = e
            .trials
            .iter()
            .map(|t| t.min_ess_bulk)
            .fold(f64::NAN, f64::min);
        let (nc, ns) = e.trials.iter().fold((0, 0), |(a, b), t| {
            (a + t.frames_converged, b + t.frames_sampled)
        });
        let (f, h) = (&e.fit, &e.held_out);
        let [q05, med, q95] = band_means(e);
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{q05},{med},{q95},{},{},{nc},{ns},{}\n",
            e.beta,
            e.gamma,
            e.stage,
            f.crps_bw,
            h.crps_bw,
            f.inside_q05_q95,
            h.inside_q05_q95,
            f.inside_min_max,
            h.inside_min_max,
            f.frames,
            h.frames,
            mean(|t| t.mean_j),
            mean(|t| t.mean_load_sq_bw2),
            mean(|t| t.mean_distance_j_act),
            max_rhat,
            min_ess,
            u8::from(i == c.best)
        ));
    }
    s
}

/// The scored frames' mean q05, median and q95 of the sampled force, BW:
/// where the band sits at these weights.
fn band_means(e: &Evaluation) -> [f64; 3] {
    let (mut sum, mut n) = ([0.0; 3], 0usize);
    for t in &e.trials {
        for f in &t.frames {
            let bw = f.body_weight_n;
            for (s, v) in sum.iter_mut().zip([f.q05_n, f.median_n, f.q95_n]) {
                *s += v / bw;
            }
            n += 1;
        }
    }
    sum.map(|s| if n == 0 { f64::NAN } else { s / n as f64 })
}

fn trials_csv(c: &Calibration, args: &CalibrateArgs) -> String {
    let mut s = String::from(
        "beta,gamma,trial,role,config,crps_bw,frames_scored,mean_distance_j_act,frames_converged,frames_sampled\n",
    );
    for e in &c.evaluations {
        for (k, (t, sc)) in args.trials.iter().zip(&e.trials).enumerate() {
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{}\n",
                e.beta,
                e.gamma,
                k + 1,
                role(t),
                csv_path(&t.config),
                sc.crps_bw,
                sc.frames.len(),
                sc.mean_distance_j_act,
                sc.frames_converged,
                sc.frames_sampled
            ));
        }
    }
    s
}

fn frames_csv(c: &Calibration, args: &CalibrateArgs) -> String {
    let e = &c.evaluations[c.best];
    let mut s = String::from(
        "beta,gamma,trial,role,frame,time_s,measured_n,crps_n,min_n,q05_n,median_n,q95_n,max_n\n",
    );
    for (k, sc) in e.trials.iter().enumerate().take(args.trials.len()) {
        for f in &sc.frames {
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                e.beta,
                e.gamma,
                k + 1,
                f.role.name(),
                f.frame_idx,
                f.time_s,
                f.measured_n,
                f.crps_n,
                f.min_n,
                f.q05_n,
                f.median_n,
                f.q95_n,
                f.max_n
            ));
        }
    }
    s
}

/// A trial's role: held out (`--hold-out`), or fitted on (its frames in
/// `--test-window` still only scored).
fn role(t: &Trial) -> &'static str {
    if t.held_out {
        "held_out"
    } else {
        "fit"
    }
}

fn csv_path(p: &Path) -> String {
    let s = p.display().to_string();
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s
    }
}

fn num_or_null(v: f64) -> serde_json::Value {
    if v.is_finite() {
        v.into()
    } else {
        serde_json::Value::Null
    }
}

fn set_json(s: &SetScore) -> serde_json::Value {
    serde_json::json!({
        "frames": s.frames,
        "crps_bw": num_or_null(s.crps_bw),
        "inside_q05_q95": num_or_null(s.inside_q05_q95),
        "inside_min_max": num_or_null(s.inside_min_max),
    })
}

/// The weights each held-out trial would have chosen alone, among those
/// evaluated.
fn held_out_best(c: &Calibration, args: &CalibrateArgs) -> Vec<serde_json::Value> {
    args.trials
        .iter()
        .enumerate()
        .filter(|(_, t)| t.held_out)
        .map(|(k, _)| {
            let i = (0..c.evaluations.len())
                .min_by(|&a, &b| {
                    c.evaluations[a].trials[k]
                        .crps_bw
                        .total_cmp(&c.evaluations[b].trials[k].crps_bw)
                })
                .expect("non-empty");
            let e = &c.evaluations[i];
            serde_json::json!({"trial": k + 1, "best_beta": e.beta, "best_gamma": e.gamma})
        })
        .collect()
}

fn summary_json(c: &Calibration, args: &CalibrateArgs) -> serde_json::Value {
    let e = &c.evaluations[c.best];
    let window = |w: &Option<super::Window>| {
        w.map_or(serde_json::Value::Null, |w| serde_json::json!([w.t0, w.t1]))
    };
    serde_json::json!({
        "joint": args.joint,
        "target": "exp(-beta J(a) - gamma (|F_joint(a)| / BW)^2), J the static-optimization objective",
        "score": "CRPS of the sampled joint-force distribution against the measured force, mean over frames, BW",
        "chosen_beta": e.beta,
        "chosen_gamma": e.gamma,
        "bracket": [c.bracket.0, c.bracket.1],
        "bracket_gamma": [c.bracket_gamma.0, c.bracket_gamma.1],
        "at_edge_of_grid": c.at_edge,
        "crps_fit_bw": num_or_null(e.fit.crps_bw),
        "crps_held_out_bw": num_or_null(e.held_out.crps_bw),
        "fit": set_json(&e.fit),
        "held_out": set_json(&e.held_out),
        "converged_at_chosen_weights": e.converged(),
        "converged_everywhere": c.evaluations.iter().all(Evaluation::converged),
        "grid": args.betas,
        "grid_gamma": args.gammas,
        "fit_window_s": window(&args.fit_window),
        "test_window_s": window(&args.test_window),
        "refine_steps": args.refine,
        "samples_per_frame": args.samples_per_frame,
        "trials": args.trials.iter().enumerate().map(|(k, t)| serde_json::json!({
            "trial": k + 1,
            "config": t.config.display().to_string(),
            "measured": t.measured.display().to_string(),
            "role": role(t),
        })).collect::<Vec<_>>(),
        "held_out_best_beta": held_out_best(c, args),
    })
}

/// Redraws `dir/calibration.png` from the `calibration.csv` and
/// `calibration.json` a calibration wrote there (a table without a
/// `gamma` column is the effort-only calibration: γ = 0).
pub fn replot(dir: &Path) -> Result<PathBuf> {
    let (csv, json) = (dir.join("calibration.csv"), dir.join("calibration.json"));
    let read =
        |p: &Path| std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()));
    let j: serde_json::Value = serde_json::from_str(&read(&json)?)
        .with_context(|| format!("{}: not JSON", json.display()))?;
    let chosen = j["chosen_beta"]
        .as_f64()
        .with_context(|| format!("{}: no number 'chosen_beta'", json.display()))?;
    let chosen_gamma = j
        .get("chosen_gamma")
        .and_then(|v| v.as_f64())
        .unwrap_or(0.0);
    let joint = j["joint"].as_str().unwrap_or("").to_string();
    let text = read(&csv)?;
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |k: &str| {
        head.iter()
            .position(|h| *h == k)
            .with_context(|| format!("{}: no column '{k}'", csv.display()))
    };
    let (cb, cf, ch) = (col("beta")?, col("crps_fit_bw")?, col("crps_held_out_bw")?);
    let cg = col("gamma").ok();
    let mut curve = crate::plot::CalibrationCurve {
        beta: Vec::new(),
        gamma: Vec::new(),
        fit: Vec::new(),
        held_out: Vec::new(),
    };
    for (i, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        let num = |c: usize| -> Result<f64> {
            cells.get(c).and_then(|v| v.parse().ok()).with_context(|| {
                format!(
                    "{}: line {}: column {} is not a number",
                    csv.display(),
                    i + 2,
                    head[c]
                )
            })
        };
        curve.beta.push(num(cb)?);
        curve.gamma.push(cg.map(num).transpose()?.unwrap_or(0.0));
        curve.fit.push(num(cf)?);
        curve.held_out.push(num(ch)?);
    }
    let png = dir.join("calibration.png");
    crate::plot::calibration_curve(&curve, (chosen, chosen_gamma), &joint, &png)?;
    Ok(png)
}
