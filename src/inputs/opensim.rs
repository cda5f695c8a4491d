//! Assembles [`Inputs`] from OpenSim's own files: the model `.osim`, the
//! inverse-dynamics `.sto` and the MuscleAnalysis `*_MomentArm_<coord>.sto`
//! files (one per coordinate).
//!
//! Constrained coordinates: a locked coordinate, or the dependent coordinate
//! of an enforced CoordinateCouplerConstraint, is no equilibrium row and needs
//! no moment-arm file. The dependent coordinate's inverse-dynamics force is
//! projected onto its independent coordinate by virtual work,
//! tau_ind += scale · f'(q_ind) · tau_dep, with q_ind from the kinematics file
//! when f is not linear. MuscleAnalysis moment arms about the independent
//! coordinate already include the coupled motion. A non-root coordinate
//! without a file is accepted only when no muscle path spans its joint.
//!
//! Time-grid rule: the frames are the rows of the moment-arm files, which must
//! all share one grid. Inverse dynamics is sampled at each frame time: the row
//! itself when one lies within 1 µs, else linear interpolation between the
//! bracketing rows; a frame outside the file's time range is an error.

use super::kinematics::Kinematics;
use super::osim::OsimModel;
use super::sto::{StoTable, TIME_MATCH_S};
use super::{Inputs, Muscle, Reserve};
use crate::error::InputError;
use std::path::{Path, PathBuf};

pub struct OpenSimPaths<'a> {
    pub model: &'a Path,
    pub inverse_dynamics: &'a Path,
    pub moment_arm_dir: &'a Path,
    /// IK coordinates (`.mot`/`.sto`); needed only by nonlinear coupler functions.
    pub kinematics: Option<&'a Path>,
    pub body_mass_kg: Option<f64>,
    /// Only moment-arm rows inside this window (s) become frames, so inverse
    /// dynamics need only cover the frames in use.
    pub window_s: (f64, f64),
}

/// The MomentArm file for `coord` in `dir`, if there is exactly one.
fn moment_arm_file(
    dir: &Path,
    files: &[PathBuf],
    coord: &str,
) -> Result<Option<PathBuf>, InputError> {
    let suffix = format!("_MomentArm_{coord}.sto");
    let hits: Vec<&PathBuf> = files
        .iter()
        .filter(|p| {
            p.file_name()
                .and_then(|f| f.to_str())
                .is_some_and(|f| f.ends_with(&suffix))
        })
        .collect();
    match hits.len() {
        0 => Ok(None),
        1 => Ok(Some(hits[0].clone())),
        _ => Err(InputError::format(
            dir,
            format!("several files end in '{suffix}': {hits:?}"),
        )),
    }
}

pub fn read(p: &OpenSimPaths) -> Result<Inputs, InputError> {
    let model = OsimModel::read(p.model)?;
    let dir = p.moment_arm_dir;
    let files = list_dir(dir)?;
    let coords: Vec<_> = model.coordinates.iter().collect();
    let mut notes = Vec::new();
    let constraint = constraint_labels(&model);
    let (per_coord, times) = moment_arm_tables(&model, dir, &files, &constraint, &mut notes)?;
    let (rows, times) = window_rows(&times, p.window_s, dir)?;
    let moment_arms_m = moment_arms(&model, &per_coord, &rows);
    let mut tau = inverse_dynamics(p, &coords, &constraint, &per_coord, &times, &mut notes)?;
    project_couplers(&model, &coords, p, &times, &mut tau, &mut notes)?;
    let coord_names: Vec<String> = coords.iter().map(|c| c.name.clone()).collect();
    let reserves = reserves(&model, &coord_names, &constraint, &mut notes);
    Ok(Inputs {
        source: format!(
            "model {}, inverse dynamics {}, moment arms {}",
            p.model.display(),
            p.inverse_dynamics.display(),
            dir.display()
        ),
        times_s: times,
        coord_is_root: coords.iter().map(|c| c.is_root).collect(),
        coord_constraint: constraint,
        coord_has_moment_arms: per_coord.iter().map(Option::is_some).collect(),
        coord_names,
        muscles: model
            .muscles
            .iter()
            .map(|mu| Muscle {
                name: mu.name.clone(),
                class: mu.class.clone(),
                max_force_n: mu.max_isometric_force_n,
                min_activation: mu.min_control,
                max_activation: mu.max_control,
            })
            .collect(),
        reserves,
        moment_arms_m,
        tau,
        body_mass_kg: p.body_mass_kg,
        coord_translational: Some(coords.iter().map(|c| !c.rotational).collect()),
        com_height_m: None,
        recorded_checks: Vec::new(),
        joints: None,
        reference_activation: None,
        notes: {
            notes.extend(model_notes(&model));
            notes
        },
    })
}

/// The model's CoordinateActuators as reserves; those on locked or
/// dependent coordinates are dropped, with a note.
fn reserves(
    model: &OsimModel,
    coord_names: &[String],
    constraint: &[Option<String>],
    notes: &mut Vec<String>,
) -> Vec<Reserve> {
    model
        .coordinate_actuators
        .iter()
        .filter_map(|a| {
            let idx = coord_names.iter().position(|c| *c == a.coordinate)?;
            if let Some(why) = &constraint[idx] {
                notes.push(format!(
                    "CoordinateActuator '{}' on coordinate '{}' ignored: the coordinate is {why}",
                    a.name, a.coordinate
                ));
                return None;
            }
            Some(idx).map(|idx| Reserve {
                name: a.name.clone(),
                coord_idx: idx,
                optimal_force: a.optimal_force,
                min_control: a.min_control,
                max_control: a.max_control,
            })
        })
        .collect()
}

/// Notes on forces and actuators of the model that are not modelled.
fn model_notes(model: &OsimModel) -> Vec<String> {
    let mut notes = Vec::new();
    if !model.unrecognised_forces.is_empty() {
        notes.push(format!(
            "force objects of unrecognised classes, not used as actuators (inverse dynamics must already include them): {}",
            model.unrecognised_forces.join(", ")
        ));
    }
    if !model.other_actuators.is_empty() {
        notes.push(format!(
            "actuators that are neither muscles nor CoordinateActuators, not modelled: {}",
            model.other_actuators.join(", ")
        ));
    }
    notes
}

fn list_dir(dir: &Path) -> Result<Vec<PathBuf>, InputError> {
    Ok(std::fs::read_dir(dir)
        .map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                InputError::MissingFile {
                    path: dir.to_path_buf(),
                    what: "MuscleAnalysis moment-arm directory".into(),
                }
            } else {
                InputError::io(dir, e)
            }
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect())
}

/// Per coordinate, why it is no equilibrium row: locked, or a coupler's dependent.
fn constraint_labels(model: &OsimModel) -> Vec<Option<String>> {
    model
        .coordinates
        .iter()
        .map(|c| {
            if c.locked {
                Some("locked".to_string())
            } else {
                model
                    .couplers
                    .iter()
                    .find(|k| k.dependent == c.name)
                    .map(|k| format!("dependent on '{}' (constraint '{}')", k.independent, k.name))
            }
        })
        .collect()
}

/// Each coordinate's moment-arm table (None: root, constrained, or spanned
/// by no muscle path, which is noted), all on one time grid with every
/// model muscle as a column; and that grid.
fn moment_arm_tables(
    model: &OsimModel,
    dir: &Path,
    files: &[PathBuf],
    constraint: &[Option<String>],
    notes: &mut Vec<String>,
) -> Result<(Vec<Option<StoTable>>, Vec<f64>), InputError> {
    let mut grid: Option<(PathBuf, Vec<f64>)> = None;
    let mut per_coord = Vec::with_capacity(model.coordinates.len());
    for (ci, c) in model.coordinates.iter().enumerate() {
        let file = moment_arm_file(dir, files, &c.name)?;
        let table = match file {
            Some(f) => Some(StoTable::read(&f)?),
            None if c.is_root || constraint[ci].is_some() => None,
            None => match model.muscles_spanning(&c.name) {
                Some(sp) if sp.is_empty() => {
                    notes.push(format!(
                        "coordinate '{}': no moment-arm file and no muscle path spans joint '{}': no equilibrium row",
                        c.name, c.joint
                    ));
                    None
                }
                sp => {
                    let why = match sp {
                        Some(sp) => format!(", which the paths of {} span", sp.join(", ")),
                        None => String::new(),
                    };
                    return Err(InputError::MissingFile {
                        path: dir.join(format!("*_MomentArm_{}.sto", c.name)),
                        what: format!(
                            "MuscleAnalysis moment arms for coordinate '{}' of joint '{}'{why}",
                            c.name, c.joint
                        ),
                    });
                }
            },
        };
        if let Some(t) = &table {
            check_moment_arm_table(model, t, &mut grid)?;
        }
        per_coord.push(table);
    }
    let (_, times) = grid.ok_or_else(|| InputError::MissingFile {
        path: dir.join("*_MomentArm_<coord>.sto"),
        what: "MuscleAnalysis moment arms (none found)".into(),
    })?;
    Ok((per_coord, times))
}

/// A moment-arm table shares the first table's time grid and has a column
/// for every model muscle.
fn check_moment_arm_table(
    model: &OsimModel,
    t: &StoTable,
    grid: &mut Option<(PathBuf, Vec<f64>)>,
) -> Result<(), InputError> {
    match &*grid {
        None => *grid = Some((t.path.clone(), t.time_s.clone())),
        Some((gp, g)) => {
            let same = g.len() == t.time_s.len()
                && g.iter()
                    .zip(&t.time_s)
                    .all(|(a, b)| (a - b).abs() <= TIME_MATCH_S);
            if !same {
                return Err(InputError::format(
                &t.path,
                format!(
                    "time grid differs from {} ({} rows vs {}); MuscleAnalysis files must share one grid",
                    gp.display(),
                    t.time_s.len(),
                    g.len()
                ),
            ));
            }
        }
    }
    for mu in &model.muscles {
        if t.column_index(&mu.name).is_none() {
            return Err(InputError::MissingColumn {
                path: t.path.clone(),
                column: mu.name.clone(),
                hint: format!(
                    ": muscle '{}' is in the model {} but not in the moment arms",
                    mu.name,
                    model.path.display()
                ),
            });
        }
    }
    Ok(())
}

/// The rows of `times` inside the config's time window, and their times.
fn window_rows(
    times: &[f64],
    (w0, w1): (f64, f64),
    dir: &Path,
) -> Result<(Vec<usize>, Vec<f64>), InputError> {
    let rows: Vec<usize> = (0..times.len())
        .filter(|&r| times[r] >= w0 - TIME_MATCH_S && times[r] <= w1 + TIME_MATCH_S)
        .collect();
    if rows.is_empty() {
        return Err(InputError::Selection(format!(
            "config keys 'frames.start_s'/'frames.end_s' select no row of the moment arms in {} ({}..{} s)",
            dir.display(),
            times[0],
            times[times.len() - 1]
        )));
    }
    let times: Vec<f64> = rows.iter().map(|&r| times[r]).collect();
    Ok((rows, times))
}

/// T × n × m moment arms (m) of the rows `rows`; zero for coordinates without a table.
fn moment_arms(model: &OsimModel, per_coord: &[Option<StoTable>], rows: &[usize]) -> Vec<f64> {
    let (t_n, n, m) = (rows.len(), per_coord.len(), model.muscles.len());
    let mut moment_arms_m = vec![0.0; t_n * n * m];
    for (ci, table) in per_coord.iter().enumerate() {
        if let Some(tab) = table {
            let cols: Vec<usize> = model
                .muscles
                .iter()
                .map(|mu| tab.column_index(&mu.name).expect("checked above"))
                .collect();
            for (f, &r) in rows.iter().enumerate() {
                for (mi, &col) in cols.iter().enumerate() {
                    moment_arms_m[(f * n + ci) * m + mi] = tab.get(r, col);
                }
            }
        }
    }
    moment_arms_m
}

/// T × n generalized forces from the inverse-dynamics file at the frame
/// times (half a row of linear extrapolation at the ends, noted).
fn inverse_dynamics(
    p: &OpenSimPaths,
    coords: &[&super::osim::OsimCoordinate],
    constraint: &[Option<String>],
    per_coord: &[Option<StoTable>],
    times: &[f64],
    notes: &mut Vec<String>,
) -> Result<Vec<f64>, InputError> {
    let (t_n, n) = (times.len(), coords.len());
    let id = StoTable::read(p.inverse_dynamics)?;
    let mut tau = vec![0.0; t_n * n];
    let mut extrapolated_times: Vec<f64> = Vec::new();
    for (ci, c) in coords.iter().enumerate() {
        let col = id
            .column_index(&format!("{}_moment", c.name))
            .or_else(|| id.column_index(&format!("{}_force", c.name)));
        // A locked coordinate's force is carried by its lock; a coordinate
        // without moment arms is no row: neither needs inverse dynamics.
        let needed =
            !c.locked && (c.is_root || constraint[ci].is_some() || per_coord[ci].is_some());
        if col.is_none() && !needed {
            continue;
        }
        let col = col.ok_or_else(|| InputError::MissingColumn {
            path: id.path.clone(),
            column: format!("{}_moment", c.name),
            hint: format!(
                " (nor '{}_force'): inverse dynamics for coordinate '{}'",
                c.name, c.name
            ),
        })?;
        for (f, &t) in times.iter().enumerate() {
            let (v, extrapolated) =
                id.sample_near(col, t)
                    .ok_or_else(|| InputError::TimeRange {
                        a: p.moment_arm_dir.to_path_buf(),
                        a_start: times[0],
                        a_end: times[t_n - 1],
                        b: id.path.clone(),
                        b_start: id.time_s[0],
                        b_end: *id.time_s.last().expect("non-empty"),
                        time_s: t,
                    })?;
            tau[f * n + ci] = v;
            if extrapolated && !extrapolated_times.contains(&t) {
                extrapolated_times.push(t);
            }
        }
    }
    if !extrapolated_times.is_empty() {
        notes.push(format!(
            "{}: frame times {:?} s lie less than half a row beyond the file's time range ({}..{} s); inverse dynamics extrapolated linearly from the two end rows",
            id.path.display(),
            extrapolated_times,
            id.time_s[0],
            id.time_s[id.time_s.len() - 1]
        ));
    }
    Ok(tau)
}

/// Adds each dependent coordinate's generalized force to its independent
/// coordinate, weighted by dq_dep/dq_ind = scale · f'(q_ind) (virtual work).
/// Chains (an independent that is itself dependent) are followed in order.
fn project_couplers(
    model: &OsimModel,
    coords: &[&super::osim::OsimCoordinate],
    p: &OpenSimPaths,
    times: &[f64],
    tau: &mut [f64],
    notes: &mut Vec<String>,
) -> Result<(), InputError> {
    let n = coords.len();
    let idx = |name: &str| {
        coords
            .iter()
            .position(|c| c.name == name)
            .expect("checked by the model reader")
    };
    let mut kin: Option<Kinematics> = None;
    let mut done = vec![false; model.couplers.len()];
    for _ in 0..model.couplers.len() {
        // Next: a coupler whose dependent receives nothing more from others.
        let Some(k) = (0..model.couplers.len()).find(|&k| {
            !done[k]
                && !model
                    .couplers
                    .iter()
                    .enumerate()
                    .any(|(j, o)| !done[j] && o.independent == model.couplers[k].dependent)
        }) else {
            return Err(InputError::format(
                p.model,
                "coupler constraints form a cycle (a dependent coordinate drives its own independent one)",
            ));
        };
        done[k] = true;
        let cp = &model.couplers[k];
        let (i, d) = (idx(&cp.independent), idx(&cp.dependent));
        if coords[i].locked {
            notes.push(format!(
                "constraint '{}': independent coordinate '{}' is locked; its lock carries the force of '{}'",
                cp.name, cp.independent, cp.dependent
            ));
            continue;
        }
        let slope: Vec<f64> = if cp.function.is_linear() {
            vec![cp.scale * cp.function.derivative(0.0); times.len()]
        } else {
            let needed_by = format!(
                "constraint '{}' ({} coupler function)",
                cp.name, "nonlinear"
            );
            if kin.is_none() {
                let path = p.kinematics.ok_or_else(|| {
                    InputError::format(
                        p.model,
                        format!(
                            "{needed_by} needs the value of '{}' at each frame: set inputs.kinematics to the IK coordinates file (.mot)",
                            cp.independent
                        ),
                    )
                })?;
                kin = Some(Kinematics::read(path)?);
            }
            let q = kin.as_ref().expect("just read").values(
                &cp.independent,
                coords[i].rotational,
                times,
                &needed_by,
            )?;
            q.iter()
                .map(|&q| cp.scale * cp.function.derivative(q))
                .collect()
        };
        for (f, s) in slope.iter().enumerate() {
            tau[f * n + i] += s * tau[f * n + d];
        }
    }
    Ok(())
}
