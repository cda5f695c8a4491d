//! The files of `solve` (and of every run, which solves first): J_act,
//! forces, LP ranges, `solve_summary.json`, and the joint-load tables.

use crate::config::LoadedConfig;
use crate::error::{Context, Result};
use crate::output::{write_frame_table, write_json};
use crate::pipeline::SolveOutcome;
use crate::static_opt::FrameStatus;
use serde_json::json;
use std::path::Path;

/// Every file of `solve` into `dir`.
pub fn write(out: &SolveOutcome, lc: &LoadedConfig, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    write_tables(out, dir)?;
    write_json(&dir.join("solve_summary.json"), &summary_json(out, lc))?;
    if let Some(jo) = &out.joint_load {
        super::joint_load::write(out, jo, dir)?;
    }
    Ok(())
}

/// `j_act.csv`, `j_act_force_n.csv`, `range_min.csv`, `range_max.csv`.
fn write_tables(out: &SolveOutcome, dir: &Path) -> Result<()> {
    let spec = &out.spec;
    let m = spec.n_muscles();
    let times: Vec<f64> = out.solutions.iter().map(|s| s.time_s).collect();
    let acts: Vec<Vec<f64>> = out
        .solutions
        .iter()
        .map(|s| s.activation[..m].to_vec())
        .collect();
    write_frame_table(&dir.join("j_act.csv"), &times, &spec.muscle_names, &acts)?;
    let forces: Vec<Vec<f64>> = out
        .solutions
        .iter()
        .map(|s| {
            (0..m)
                .map(|i| s.activation[i] * spec.max_force_n[i])
                .collect()
        })
        .collect();
    let force_names: Vec<String> = spec.muscle_names.iter().map(|n| format!("{n}_n")).collect();
    write_frame_table(
        &dir.join("j_act_force_n.csv"),
        &times,
        &force_names,
        &forces,
    )?;
    let mins: Vec<Vec<f64>> = out.solutions.iter().map(|s| s.range_min.clone()).collect();
    let maxs: Vec<Vec<f64>> = out.solutions.iter().map(|s| s.range_max.clone()).collect();
    write_frame_table(
        &dir.join("range_min.csv"),
        &times,
        &spec.muscle_names,
        &mins,
    )?;
    write_frame_table(
        &dir.join("range_max.csv"),
        &times,
        &spec.muscle_names,
        &maxs,
    )?;
    Ok(())
}

/// One `solve_summary.json` entry per frame: status, residual and reserve
/// forces, equilibrium errors, QP iterations.
fn frame_entries(out: &SolveOutcome) -> Vec<serde_json::Value> {
    let spec = &out.spec;
    let m = spec.n_muscles();
    out.solutions
        .iter()
        .map(|s| {
            let residuals: serde_json::Map<_, _> = spec
                .root_names
                .iter()
                .zip(&s.root_residuals)
                .map(|(n, v)| (n.clone(), json!(finite(*v))))
                .collect();
            let reserves: serde_json::Map<_, _> = spec
                .reserves
                .iter()
                .enumerate()
                .map(|(q, r)| {
                    (
                        r.name.clone(),
                        json!(finite(s.activation[m + q] * r.optimal_force)),
                    )
                })
                .collect();
            let mut f = serde_json::to_value(&s.status).expect("serialisable");
            let o = f.as_object_mut().expect("tagged enum is an object");
            o.insert("frame".into(), json!(s.frame_idx));
            o.insert("time_s".into(), json!(s.time_s));
            o.insert("residual_forces".into(), json!(residuals));
            o.insert("reserve_forces".into(), json!(reserves));
            o.insert(
                "equilibrium_error".into(),
                json!(finite(s.equilibrium_error)),
            );
            o.insert(
                "range_equilibrium_error".into(),
                json!(finite(s.range_equilibrium_error)),
            );
            o.insert("qp_iterations".into(), json!(s.qp_iterations));
            let warnings = crate::checks::frame_warnings(&out.checks, s.frame_idx);
            if !warnings.is_empty() {
                o.insert("check_warnings".into(), json!(warnings));
            }
            f
        })
        .collect()
}

/// `solve_summary.json`: the run's settings, names, units, counts and frames.
fn summary_json(out: &SolveOutcome, lc: &LoadedConfig) -> serde_json::Value {
    let spec = &out.spec;
    let frames = frame_entries(out);
    let count = |k: &str| {
        out.solutions
            .iter()
            .filter(|s| status_name(&s.status) == k)
            .count()
    };
    json!({
        "tool": "musclespace",
        "config_schema_version": lc.config.schema_version,
        "version": env!("CARGO_PKG_VERSION"),
        "config": lc.path.display().to_string(),
        "inputs": out.inputs.source,
        "input_notes": out.inputs.notes,
        "units": {
            "activation": "1 (force / max isometric force)",
            "residual_forces": "N·m (rotational) or N (translational)",
            "reserve_forces": "N·m (rotational) or N (translational)",
            "equilibrium_error": "max |A·x − tau| over the problem coordinates, N·m or N",
        },
        "muscles": spec.muscle_names,
        "coordinates": spec.coord_names,
        "root_coordinates": spec.root_names,
        "reserves": spec.reserves.iter().map(|r| json!({"name": r.name, "coordinate": spec.coord_names[r.row], "optimal_force": r.optimal_force})).collect::<Vec<_>>(),
        "activation_radius": crate::pipeline::SolveSpec::new(lc).options.radius,
        "counts": {"frames": out.solutions.len(), "optimal": count("optimal"), "infeasible": count("infeasible"), "numerical_trouble": count("numerical_trouble")},
        "input_checks": out.checks,
        "frames": frames,
    })
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

pub fn status_name(s: &FrameStatus) -> &'static str {
    s.name()
}
