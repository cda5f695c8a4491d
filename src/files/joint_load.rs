//! Joint-load part of `musclespace solve`: J_Fj per listed joint, J_Fmatch
//! against a measured force, contact forces of every solution, peak changes.

use crate::error::Result;
use crate::joint_force::LoadStatus;
use crate::output::{write_atomic, write_frame_table};
use crate::pipeline::SolveOutcome;

pub use crate::pipeline::joint_load::{JointLoadOutcome, ReportJoint, Solution};
use std::path::Path;

/// Peak ‖F_j‖ over frames for each solution and report joint, with the change
/// vs J_act in % (Eq 4.7): rows (solution, joint, peak_n, peak_bw, change_pct).
pub fn peaks(out: &SolveOutcome, jo: &JointLoadOutcome) -> Vec<(String, String, f64, f64, f64)> {
    let n = out.spec.frames.len();
    let peak = |s: &Solution, j: &ReportJoint| {
        (0..n)
            .map(|k| j.magnitude(s, k))
            .filter(|v| v.is_finite())
            .fold(f64::NAN, f64::max)
    };
    let mut rows = Vec::new();
    for j in &jo.report {
        let base = peak(&jo.solutions[0], j);
        for s in &jo.solutions {
            let p = peak(s, j);
            rows.push((
                s.label.clone(),
                j.name.clone(),
                p,
                p / jo.body_weight_n,
                (p - base) / base * 100.0,
            ));
        }
    }
    rows
}

pub fn write(out: &SolveOutcome, jo: &JointLoadOutcome, dir: &Path) -> Result<()> {
    let spec = &out.spec;
    let m = spec.n_muscles();
    let times: Vec<f64> = out.solutions.iter().map(|s| s.time_s).collect();
    for s in jo.solutions.iter().skip(1) {
        let rows: Vec<Vec<f64>> = s.x.iter().map(|x| x[..m].to_vec()).collect();
        write_frame_table(
            &dir.join(format!("{}.csv", s.label)),
            &times,
            &spec.muscle_names,
            &rows,
        )?;
    }
    let mut csv = String::from("time,solution,joint,fx,fy,fz,magnitude_n,magnitude_bw,status\n");
    for k in 0..spec.frames.len() {
        for s in &jo.solutions {
            for j in &jo.report {
                let f = j.force(s, k);
                let mag = crate::joint_force::norm3(f);
                csv.push_str(&format!(
                    "{:?},{},{},{:?},{:?},{:?},{mag:?},{:?},{}\n",
                    times[k],
                    s.label,
                    j.name,
                    f[0],
                    f[1],
                    f[2],
                    mag / jo.body_weight_n,
                    status_label(&s.status[k])
                ));
            }
        }
    }
    write_atomic(&dir.join("contact_forces.csv"), csv.as_bytes())?;
    let mut pk = String::from("solution,joint,peak_n,peak_bw,change_vs_j_act_pct\n");
    for (s, j, p, bw, ch) in peaks(out, jo) {
        pk.push_str(&format!("{s},{j},{p:?},{bw:?},{ch:?}\n"));
    }
    write_atomic(&dir.join("peak_contact_forces.csv"), pk.as_bytes())?;
    write_atomic(
        &dir.join("peak_contact_forces.md"),
        peaks_markdown(out, jo).as_bytes(),
    )?;
    let panels: Vec<(String, Vec<(String, Vec<f64>)>)> = jo
        .report
        .iter()
        .map(|j| {
            let series = jo
                .solutions
                .iter()
                .map(|s| {
                    let v = (0..spec.frames.len())
                        .map(|k| j.magnitude(s, k) / jo.body_weight_n)
                        .collect();
                    (s.label.clone(), v)
                })
                .collect();
            (j.name.clone(), series)
        })
        .collect();
    crate::plot::force_trajectories(&times, &panels, &dir.join("contact_forces.png"))
}

/// Table 4.3 layout: rows = solutions, columns = joints; peak ‖F_j‖ in BW
/// and its change vs J_act (Eq 4.7).
pub fn peaks_markdown(out: &SolveOutcome, jo: &JointLoadOutcome) -> String {
    let rows = peaks(out, jo);
    let mut s = String::from("| solution |");
    for j in jo.report.iter().map(|j| &j.name) {
        s.push_str(&format!(" {j} peak [BW] | {j} change |"));
    }
    s.push_str("\n|---|");
    s.push_str(&"---:|---:|".repeat(jo.report.len()));
    s.push('\n');
    for sol in &jo.solutions {
        s.push_str(&format!("| {} |", sol.label));
        for j in jo.report.iter().map(|j| &j.name) {
            let r = rows
                .iter()
                .find(|r| r.0 == sol.label && &r.1 == j)
                .expect("every pair");
            let bold = sol.label == format!("j_f_{j}");
            let ch = if sol.label == "j_act" {
                "–".to_string()
            } else {
                format!("{:+.1} %", r.4)
            };
            if bold {
                s.push_str(&format!(" **{:.2}** | **{ch}** |", r.3));
            } else {
                s.push_str(&format!(" {:.2} | {ch} |", r.3));
            }
        }
        s.push('\n');
    }
    s
}

pub fn status_label(s: &LoadStatus) -> String {
    match s {
        LoadStatus::Optimal => "optimal".into(),
        LoadStatus::SkippedZeroLoad => "skipped_zero_load".into(),
        LoadStatus::NoReference => "no_reference".into(),
        LoadStatus::TargetOutOfReach {
            achieved_n,
            min_n,
            max_bound_n,
        } => format!(
            "target_out_of_reach(achieved {achieved_n:.1} N; reachable {min_n:.1} N to at most {max_bound_n:.1} N)"
        ),
        LoadStatus::TargetNotReached { achieved_n } => {
            format!("target_not_reached(achieved {achieved_n:.1} N; local optimum)")
        }
        LoadStatus::Failed(e) => format!("failed({})", e.replace(',', ";")),
    }
}
