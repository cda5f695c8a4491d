//! Coordinate values from a kinematics file (the IK `.mot`, or any OpenSim
//! coordinates `.sto`), for the coupler functions that are not linear.
//! Columns are coordinate names or paths `/jointset/<joint>/<coord>/value`;
//! rotational values are converted from degrees when the header says
//! `inDegrees=yes`. Values at frame times are the row within 1 µs or linear
//! interpolation, as for inverse dynamics.

use super::sto::StoTable;
use crate::error::InputError;
use std::path::Path;

pub struct Kinematics {
    table: StoTable,
}

impl Kinematics {
    pub fn read(path: &Path) -> Result<Kinematics, InputError> {
        Ok(Kinematics {
            table: StoTable::read(path)?,
        })
    }

    fn column(&self, coord: &str) -> Option<usize> {
        self.table.column_index(coord).or_else(|| {
            self.table.labels.iter().position(|l| {
                let mut parts = l.trim_matches('/').rsplit('/');
                match (parts.next(), parts.next()) {
                    (Some("value"), Some(c)) => c == coord,
                    _ => false,
                }
            })
        })
    }

    /// q of `coord` (rad or m) at `times`; `needed_by` names the element
    /// (a constraint) that needs it, for the error messages.
    pub fn values(
        &self,
        coord: &str,
        rotational: bool,
        times: &[f64],
        needed_by: &str,
    ) -> Result<Vec<f64>, InputError> {
        let t = &self.table;
        let col = self
            .column(coord)
            .ok_or_else(|| InputError::MissingColumn {
                path: t.path.clone(),
                column: coord.to_string(),
                hint: format!(": coordinate '{coord}' is needed by {needed_by}"),
            })?;
        let scale = if rotational && t.in_degrees {
            std::f64::consts::PI / 180.0
        } else {
            1.0
        };
        times
            .iter()
            .map(|&time| {
                t.sample(col, time).map(|v| v * scale).ok_or_else(|| {
                    InputError::format(
                        &t.path,
                        format!(
                            "covers {}..{} s, but frame time {time} s is outside it \
                             (coordinate '{coord}', needed by {needed_by})",
                            t.time_s.first().copied().unwrap_or(f64::NAN),
                            t.time_s.last().copied().unwrap_or(f64::NAN),
                        ),
                    )
                })
            })
            .collect()
    }
}
