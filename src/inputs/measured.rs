//! A measured joint-force trajectory (e.g. an instrumented implant): a CSV
//! with a header, `time` (s) in the first column and the force magnitude
//! (N or body weights) in the one other column or the one named `force`
//! (or `force_n`, `force_bw`, `magnitude`), or an OpenSim `.sto`/`.mot` with
//! one such column. A magnitude is ≥ 0, and its unit must be plausible for a
//! joint force (not above 20 BW, not below 0.1 BW when given in N). Resampled
//! to the frames by linear interpolation; frames outside its time range get
//! no target (None).

use super::sto::StoTable;
use crate::error::InputError;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
pub enum ForceUnit {
    #[serde(rename = "N")]
    Newton,
    #[serde(rename = "BW")]
    BodyWeight,
}

#[derive(Debug, Clone)]
pub struct Measured {
    pub time_s: Vec<f64>,
    pub force_n: Vec<f64>,
}

impl Measured {
    pub fn read(
        path: &Path,
        unit: ForceUnit,
        body_weight_n: Option<f64>,
    ) -> Result<Measured, InputError> {
        let scale = match (unit, body_weight_n) {
            (ForceUnit::Newton, _) => 1.0,
            (ForceUnit::BodyWeight, Some(bw)) => bw,
            (ForceUnit::BodyWeight, None) => {
                return Err(InputError::format(
                    path,
                    "force given in BW but the body mass is unknown (set inputs.body_mass_kg)",
                ))
            }
        };
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        let (time_s, force, column) = if ext == "sto" || ext == "mot" {
            let t = StoTable::read(path)?;
            let c = force_column(path, &t.labels)?;
            let f = (0..t.time_s.len()).map(|r| t.get(r, c)).collect();
            (t.time_s, f, t.labels[c].clone())
        } else {
            read_csv(path)?
        };
        check_values(path, &column, &time_s, &force, unit, body_weight_n)?;
        Ok(Measured {
            time_s,
            force_n: force.iter().map(|v| v * scale).collect(),
        })
    }

    /// Force at `t` (linear interpolation), None outside the time range.
    pub fn at(&self, t: f64) -> Option<f64> {
        let ts = &self.time_s;
        let eps = super::sto::TIME_MATCH_S;
        if t < ts[0] - eps || t > ts[ts.len() - 1] + eps {
            return None;
        }
        let i = ts.partition_point(|&x| x < t).clamp(1, ts.len() - 1);
        let w = ((t - ts[i - 1]) / (ts[i] - ts[i - 1])).clamp(0.0, 1.0);
        Some(self.force_n[i - 1] * (1.0 - w) + self.force_n[i] * w)
    }
}

/// Names a force magnitude column may have when there are several columns.
const FORCE_NAMES: [&str; 4] = ["force", "force_n", "force_bw", "magnitude"];

/// The joint forces a body can carry, in BW: walking knees reach 2-3.5,
/// running and stairs 5-8 (Bergmann et al.); above this the unit is wrong.
const MAX_PLAUSIBLE_BW: f64 = 20.0;
/// Below this peak, in BW, a force "in N" is almost surely in BW.
const MIN_PLAUSIBLE_PEAK_BW: f64 = 0.1;

/// The force column among `labels` (the data columns after time): the only
/// one, or the one with a force name.
fn force_column(path: &Path, labels: &[String]) -> Result<usize, InputError> {
    match labels.len() {
        0 => return Err(InputError::format(path, "no force column after time")),
        1 => return Ok(0),
        _ => {}
    }
    let named: Vec<usize> = (0..labels.len())
        .filter(|&i| FORCE_NAMES.contains(&labels[i].to_ascii_lowercase().as_str()))
        .collect();
    if let [c] = named[..] {
        return Ok(c);
    }
    let shown: Vec<&str> = labels.iter().take(8).map(String::as_str).collect();
    Err(InputError::format(
        path,
        format!(
            "{} columns after time ({}{}) and none named {}: which is the force magnitude? \
             Keep only time and the magnitude, or name its column `force`",
            labels.len(),
            shown.join(", "),
            if labels.len() > 8 { ", ..." } else { "" },
            FORCE_NAMES.join("/")
        ),
    ))
}

/// `time,force` CSV: a header first (time, then the column names), then rows.
fn read_csv(path: &Path) -> Result<(Vec<f64>, Vec<f64>, String), InputError> {
    let text = std::fs::read_to_string(path).map_err(|e| InputError::io(path, e))?;
    // Spreadsheets write a UTF-8 byte-order mark before the header.
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((_, head)) = lines.next() else {
        return Err(InputError::format(path, "empty file"));
    };
    let header: Vec<&str> = head.split(',').map(str::trim).collect();
    if header[0].parse::<f64>().is_ok() {
        return Err(InputError::format(
            path,
            format!("line 1 is data ({head}), not a header: the file needs a first line such as `time,force`"),
        ));
    }
    if !["time", "time_s", "t"].contains(&header[0].to_ascii_lowercase().as_str()) {
        return Err(InputError::format(
            path,
            format!(
                "the first column is '{}', not time (header `time,force`)",
                header[0]
            ),
        ));
    }
    let labels: Vec<String> = header[1..].iter().map(|s| s.to_string()).collect();
    let c = force_column(path, &labels)? + 1;
    let mut time_s = Vec::new();
    let mut f = Vec::new();
    for (i, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let num = |c: usize, name: &str| -> Result<f64, InputError> {
            let v: f64 = cells.get(c).and_then(|s| s.parse().ok()).ok_or_else(|| {
                InputError::format(
                    path,
                    format!(
                        "line {}: column {} ('{name}') is missing or not a number",
                        i + 1,
                        c + 1
                    ),
                )
            })?;
            if !v.is_finite() {
                return Err(InputError::NonFinite {
                    path: path.into(),
                    column: name.into(),
                    row: i,
                    time_s: cells[0].parse().unwrap_or(f64::NAN),
                    value: v,
                });
            }
            Ok(v)
        };
        let t = num(0, header[0])?;
        if time_s.last().is_some_and(|&p| t <= p) {
            return Err(InputError::format(
                path,
                format!("line {}: time {t} s is not increasing", i + 1),
            ));
        }
        time_s.push(t);
        f.push(num(c, header[c])?);
    }
    if time_s.len() < 2 {
        return Err(InputError::format(path, "needs at least two rows"));
    }
    Ok((time_s, f, header[c].to_string()))
}

/// Magnitudes are ≥ 0, and the unit is plausible for a joint force.
fn check_values(
    path: &Path,
    column: &str,
    time_s: &[f64],
    force: &[f64],
    unit: ForceUnit,
    body_weight_n: Option<f64>,
) -> Result<(), InputError> {
    if let Some(i) = force.iter().position(|&v| v < 0.0) {
        return Err(InputError::format(
            path,
            format!(
                "column '{column}' at t = {} s (data row {}): {} is negative; a force magnitude is >= 0 \
                 (a signed component, e.g. of a JointReaction file, is not the joint's force)",
                time_s[i],
                i + 1,
                force[i]
            ),
        ));
    }
    let peak = force.iter().copied().fold(0.0, f64::max);
    let lower = column.to_ascii_lowercase();
    let bad = match (unit, body_weight_n) {
        (ForceUnit::BodyWeight, _) if lower.ends_with("_n") => Some(format!(
            "column '{column}' is named in N but the unit given is BW"
        )),
        (ForceUnit::Newton, _) if lower.ends_with("_bw") => Some(format!(
            "column '{column}' is named in BW but the unit is N"
        )),
        (ForceUnit::BodyWeight, _) if peak > MAX_PLAUSIBLE_BW => Some(format!(
            "peak {peak} BW is above {MAX_PLAUSIBLE_BW} BW, which no joint carries: is it in N?"
        )),
        (ForceUnit::Newton, Some(bw)) if peak > MAX_PLAUSIBLE_BW * bw => Some(format!(
            "peak {peak} N is {:.0} BW, above {MAX_PLAUSIBLE_BW} BW: is the body mass right?",
            peak / bw
        )),
        (ForceUnit::Newton, Some(bw)) if peak < MIN_PLAUSIBLE_PEAK_BW * bw => Some(format!(
            "peak {peak} N is {:.3} BW, below {MIN_PLAUSIBLE_PEAK_BW} BW: is it in BW \
             (reduce.measured_unit = \"BW\")?",
            peak / bw
        )),
        _ => None,
    };
    match bad {
        Some(why) => Err(InputError::format(path, why)),
        None => Ok(()),
    }
}
