//! A measured joint-force trajectory (e.g. an instrumented implant): a CSV
//! with a header, `time` (s) in the first column and the force magnitude in
//! the second (N or body weights), or an OpenSim `.sto`/`.mot` whose first
//! data column is the magnitude. Resampled to the frames by linear
//! interpolation; frames outside its time range get no target (None).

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
        let (time_s, force) = if ext == "sto" || ext == "mot" {
            let t = StoTable::read(path)?;
            if t.n_cols() == 0 {
                return Err(InputError::format(path, "no force column"));
            }
            let f = (0..t.time_s.len()).map(|r| t.get(r, 0)).collect();
            (t.time_s, f)
        } else {
            let text = std::fs::read_to_string(path).map_err(|e| InputError::io(path, e))?;
            let mut time_s = Vec::new();
            let mut f = Vec::new();
            for (i, line) in text.lines().enumerate().skip(1) {
                if line.trim().is_empty() {
                    continue;
                }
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
                let t = num(0, "time")?;
                if time_s.last().is_some_and(|&p| t <= p) {
                    return Err(InputError::format(
                        path,
                        format!("line {}: time {t} s is not increasing", i + 1),
                    ));
                }
                time_s.push(t);
                f.push(num(1, "force")?);
            }
            if time_s.len() < 2 {
                return Err(InputError::format(path, "needs at least two rows"));
            }
            (time_s, f)
        };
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
