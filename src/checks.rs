//! Checks of the inputs for physical sense, run before any sampling: a
//! wrong loads file or a foot without its plate gives confident but wrong
//! muscle and joint forces, so each check says ok, warn or fail with its
//! value and limit (`solve_summary.json`'s `input_checks`, the terminal, and
//! `prepare_report.json`). Checks that need the model's geometry (which body
//! a plate acts on, where the foot is) are made by the exporter and read from
//! a bundle's `meta.json`; those below need only the bundle and the solve.
//!
//! Limits (see the README, "Input checks"):
//! - Root residuals, from the OpenSim guidance on dynamic consistency (Hicks
//!   et al. 2015, J Biomech Eng 137:020905: peak residual forces below 5 % of
//!   the peak external force, RMS residual moments below 1 % of COM height ×
//!   external force, for data after RRA; OpenSim's RRA documentation calls a
//!   peak residual moment above 75 N·m bad). Inverse dynamics on IK without
//!   RRA sits above those targets, so ok is up to twice them and fail is a
//!   residual a quarter of body weight (or BW·COM height) deep, which only
//!   missing or misplaced ground forces make in walking.
//! - Reserves: a reserve that carries more than 5 % of its coordinate's peak
//!   inverse-dynamics moment is doing the muscles' work.

pub use crate::inputs::check::{read_recorded, Check, CheckStatus};
use crate::inputs::Inputs;
use crate::joint_force::G_BW;
use crate::problem::ProblemSpec;
use crate::static_opt::{FrameSolution, FrameStatus};

/// Peak translational root residual (norm), BW: ok up to, fail above.
pub const RESIDUAL_FORCE_BW: (f64, f64) = (0.10, 0.25);
/// Peak rotational root residual (norm), BW · COM height: ok up to, fail above.
pub const RESIDUAL_MOMENT_BWH: (f64, f64) = (0.10, 0.25);
/// COM height assumed when the bundle does not give `com_height_m`, m.
pub const NOMINAL_COM_HEIGHT_M: f64 = 1.0;
/// A reserve beyond this share of its coordinate's peak |ID| is a warning ...
pub const RESERVE_SHARE: f64 = 0.05;
/// ... unless it stays within this (the model's weak reserves), N·m or N.
pub const RESERVE_FLOOR: f64 = 1.0;

/// Every check of a solved problem: the bundle's recorded ones, then the
/// root residuals, the muscles' capacity and the reserves.
pub fn input_checks(
    inputs: &Inputs,
    spec: &ProblemSpec,
    solutions: &[FrameSolution],
) -> Vec<Check> {
    let mut out = inputs.recorded_checks.clone();
    out.extend(residual_checks(inputs, spec, solutions));
    out.push(capacity_check(inputs, solutions));
    out.push(reserve_check(inputs, spec, solutions));
    out
}

/// Root residual per frame: the solve's where finite, else the ID force of
/// the root row (muscles do not span the root: its moment arms are 0).
fn root_residual(inputs: &Inputs, spec: &ProblemSpec, s: &FrameSolution, r: usize) -> f64 {
    let v = s.root_residuals.get(r).copied().unwrap_or(f64::NAN);
    if v.is_finite() {
        v
    } else {
        inputs.tau(s.frame_idx, spec.root_idx[r])
    }
}

fn residual_checks(inputs: &Inputs, spec: &ProblemSpec, solutions: &[FrameSolution]) -> Vec<Check> {
    let names = ["root_residual_force", "root_residual_moment"];
    let Some(mass) = inputs.body_mass_kg else {
        return names
            .iter()
            .map(|n| Check::not_checked(n, "no body mass (set inputs.body_mass_kg)".into()))
            .collect();
    };
    let Some(translational) = &inputs.coord_translational else {
        return names
            .iter()
            .map(|n| Check::not_checked(n, "the input does not say which root coordinates are translations (meta.json 'coord_motion_type')".into()))
            .collect();
    };
    if spec.root_idx.is_empty() {
        return names
            .iter()
            .map(|n| Check::not_checked(n, "the model has no root coordinates".into()))
            .collect();
    }
    let bw = mass * G_BW;
    let (height, height_note) = match inputs.com_height_m {
        Some(h) => (h, format!("COM height {h:.3} m from the bundle")),
        None => (
            NOMINAL_COM_HEIGHT_M,
            format!(
                "COM height taken as {NOMINAL_COM_HEIGHT_M} m (the bundle has no 'com_height_m')"
            ),
        ),
    };
    [
        (
            names[0],
            true,
            bw,
            "BW",
            RESIDUAL_FORCE_BW,
            format!("BW = {bw:.1} N"),
        ),
        (
            names[1],
            false,
            bw * height,
            "BW·COM height",
            RESIDUAL_MOMENT_BWH,
            height_note,
        ),
    ]
    .into_iter()
    .map(|(name, trans, scale, unit, limits, note)| {
        let rows: Vec<usize> = (0..spec.root_idx.len())
            .filter(|&r| translational[spec.root_idx[r]] == trans)
            .collect();
        if rows.is_empty() {
            return Check::not_checked(name, "no such root coordinate".into());
        }
        residual_check(
            inputs,
            spec,
            solutions,
            (name, unit, &note),
            &rows,
            scale,
            limits,
        )
    })
    .collect()
}

/// One residual check over root rows `rows`, norms in units of `scale`.
fn residual_check(
    inputs: &Inputs,
    spec: &ProblemSpec,
    solutions: &[FrameSolution],
    (name, unit, note): (&str, &str, &str),
    rows: &[usize],
    scale: f64,
    limits: (f64, f64),
) -> Check {
    let per_frame: Vec<f64> = solutions
        .iter()
        .map(|s| {
            let sq: f64 = rows
                .iter()
                .map(|&r| root_residual(inputs, spec, s, r).powi(2))
                .sum();
            sq.sqrt() / scale
        })
        .collect();
    let (k, peak) = per_frame
        .iter()
        .copied()
        .enumerate()
        .fold(
            (0, 0.0_f64),
            |a, (k, v)| if v > a.1 || v.is_nan() { (k, v) } else { a },
        );
    let status = CheckStatus::grade(peak, limits);
    let mut c = Check::engine(name, status, peak, limits.1, unit);
    let coords: Vec<&str> = rows.iter().map(|&r| spec.root_names[r].as_str()).collect();
    c.frames = solutions
        .iter()
        .zip(&per_frame)
        .filter(|(_, &v)| CheckStatus::grade(v, limits) == CheckStatus::Fail)
        .map(|(s, _)| s.frame_idx)
        .collect();
    c.message = format!(
        "peak |residual| of {} over the frames at t = {:.4} s; ok up to {}, fail above {} ({note}){}",
        coords.join(", "),
        solutions[k].time_s,
        limits.0,
        limits.1,
        if status == CheckStatus::Fail {
            format!(
                "; {} of {} frames fail: ground forces are missing or wrong (a foot without its plate, a plate on the wrong foot), or the kinematics do not match them",
                c.frames.len(),
                solutions.len()
            )
        } else {
            String::new()
        }
    );
    c
}

/// Frames the muscles and reserves cannot balance within their bounds.
fn capacity_check(inputs: &Inputs, solutions: &[FrameSolution]) -> Check {
    let mut worst: Option<(f64, String, f64, usize)> = None;
    let mut frames = Vec::new();
    for s in solutions {
        if let FrameStatus::Infeasible { unbalanced, .. } = &s.status {
            frames.push(s.frame_idx);
            for u in unbalanced {
                if worst.as_ref().is_none_or(|w| u.shortfall.abs() > w.0) {
                    let c = inputs.coord_names.iter().position(|n| *n == u.coordinate);
                    let tau = c.map_or(f64::NAN, |c| inputs.tau(s.frame_idx, c));
                    worst = Some((u.shortfall.abs(), u.coordinate.clone(), tau, s.frame_idx));
                }
            }
        }
    }
    let mut c = Check::engine(
        "muscle_capacity",
        if frames.is_empty() {
            CheckStatus::Ok
        } else {
            CheckStatus::Fail
        },
        worst.as_ref().map_or(0.0, |w| w.0),
        0.0,
        "N·m or N short",
    );
    c.message = match &worst {
        None => "every frame's inverse-dynamics moments are within what the muscles and reserves can make at their bounds".into(),
        Some((short, coord, tau, f)) => format!(
            "{} of {} frames ask more than the muscles and reserves can make at their bounds; worst: {coord} at frame {f} (t = {:.4} s), short by {short:.2} of its ID moment {tau:.2} ({:.0} %): an inverse-dynamics moment this large points at wrong ground forces or kinematics",
            frames.len(),
            solutions.len(),
            inputs.times_s[*f],
            100.0 * short / tau.abs().max(f64::MIN_POSITIVE)
        ),
    };
    c.frames = frames;
    c
}

/// Reserves doing the muscles' work (what `[-inf, inf]` reserve bounds allow).
fn reserve_check(inputs: &Inputs, spec: &ProblemSpec, solutions: &[FrameSolution]) -> Check {
    let m = spec.n_muscles();
    let mut worst: Option<(f64, f64, usize)> = None; // share, peak force, reserve
    let mut frames = std::collections::BTreeSet::new();
    for (q, r) in spec.reserves.iter().enumerate() {
        let coord = spec.coord_idx[r.row];
        let peak_tau = solutions
            .iter()
            .map(|s| inputs.tau(s.frame_idx, coord).abs())
            .fold(0.0, f64::max);
        let limit = (RESERVE_SHARE * peak_tau).max(RESERVE_FLOOR);
        let mut peak = 0.0_f64;
        for s in solutions {
            let f = (s.activation[m + q] * r.optimal_force).abs();
            if f.is_finite() {
                peak = peak.max(f);
                if f > limit {
                    frames.insert(s.frame_idx);
                }
            }
        }
        let share = if peak > RESERVE_FLOOR {
            peak / peak_tau.max(f64::MIN_POSITIVE)
        } else {
            0.0
        };
        if worst.is_none_or(|w| share > w.0) {
            worst = Some((share, peak, q));
        }
    }
    let (share, peak, q) = worst.unwrap_or((0.0, 0.0, usize::MAX));
    let status = if frames.is_empty() {
        CheckStatus::Ok
    } else {
        CheckStatus::Warn
    };
    let mut c = Check::engine(
        "reserve_share",
        status,
        share,
        RESERVE_SHARE,
        "of peak |ID moment|",
    );
    c.message = if q == usize::MAX {
        "no reserves on the problem coordinates".into()
    } else {
        format!(
            "largest reserve {} peaks at {peak:.2} N·m or N; a reserve above {} of its coordinate's peak ID moment (and above {RESERVE_FLOOR}) does the muscles' work{}",
            spec.reserves[q].name,
            RESERVE_SHARE,
            if frames.is_empty() {
                String::new()
            } else {
                format!(
                    " on {} of {} frames: the muscles cannot make these moments; check the inputs before trusting the forces",
                    frames.len(),
                    solutions.len()
                )
            }
        )
    };
    c.frames = frames.into_iter().collect();
    c
}

/// Per frame, the warnings of the checks that flag it (for the frame's
/// entry in `solve_summary.json`).
pub fn frame_warnings(checks: &[Check], frame_idx: usize) -> Vec<String> {
    checks
        .iter()
        .filter(|c| c.status != CheckStatus::Ok && c.frames.contains(&frame_idx))
        .map(|c| format!("{} {}", c.status.name(), c.name))
        .collect()
}

/// The names of the failed checks.
pub fn failed(checks: &[Check]) -> Vec<&str> {
    checks
        .iter()
        .filter(|c| c.status == CheckStatus::Fail)
        .map(|c| c.name.as_str())
        .collect()
}
