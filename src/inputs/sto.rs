//! Reader for OpenSim storage files (`.sto` / `.mot`): a header ending in
//! `endheader`, a tab-separated label line starting with `time`, then rows.
//! Truncated files (fewer rows or columns than the header says) and non-finite
//! values are errors that name the file, row, time and column.

use crate::error::InputError;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct StoTable {
    pub path: PathBuf,
    /// Column labels without `time`.
    pub labels: Vec<String>,
    pub time_s: Vec<f64>,
    /// Row-major values, `time_s.len() × labels.len()`.
    pub values: Vec<f64>,
    pub in_degrees: bool,
}

impl StoTable {
    pub fn read(path: &Path) -> Result<StoTable, InputError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                InputError::MissingFile {
                    path: path.to_path_buf(),
                    what: "OpenSim storage file".into(),
                }
            } else {
                InputError::io(path, e)
            }
        })?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<StoTable, InputError> {
        let err = |m: String| InputError::format(path, m);
        let mut lines = text.lines().enumerate();
        let (n_rows_decl, in_degrees) = header(&mut lines, path)?;
        let labels = column_labels(&mut lines, path)?;
        let mut time_s = Vec::new();
        let mut values = Vec::new();
        for (line_no, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            let t = data_row(line, line_no, &labels, time_s.len(), path, &mut values)?;
            if !t.is_finite() || time_s.last().is_some_and(|&p| t <= p) {
                let what = if time_s.last() == Some(&t) {
                    "repeats the previous row's time"
                } else {
                    "is not increasing"
                };
                return Err(err(format!("line {}: time {t} s {what}", line_no + 1)));
            }
            time_s.push(t);
        }
        if let Some(n) = n_rows_decl {
            if n != time_s.len() {
                return Err(err(format!(
                    "truncated: header says nRows={n} but the file has {} data rows",
                    time_s.len()
                )));
            }
        }
        if time_s.is_empty() {
            return Err(err("no data rows".into()));
        }
        Ok(StoTable {
            path: path.to_path_buf(),
            labels,
            time_s,
            values,
            in_degrees,
        })
    }

    pub fn n_cols(&self) -> usize {
        self.labels.len()
    }

    pub fn column_index(&self, label: &str) -> Option<usize> {
        self.labels.iter().position(|l| l == label)
    }

    pub fn get(&self, row: usize, col: usize) -> f64 {
        self.values[row * self.n_cols() + col]
    }

    /// Samples column `col` at `t`: the row itself when a row lies within
    /// `TIME_MATCH_S`, else linear interpolation between the bracketing rows.
    /// `None` when `t` is outside the file's time range.
    pub fn sample(&self, col: usize, t: f64) -> Option<f64> {
        let ts = &self.time_s;
        let first = ts[0];
        let last = *ts.last().expect("non-empty");
        if t < first - TIME_MATCH_S || t > last + TIME_MATCH_S {
            return None;
        }
        let i = ts.partition_point(|&x| x < t);
        if i < ts.len() && (ts[i] - t).abs() <= TIME_MATCH_S {
            return Some(self.get(i, col));
        }
        if i > 0 && (t - ts[i - 1]).abs() <= TIME_MATCH_S {
            return Some(self.get(i - 1, col));
        }
        let (i0, i1) = (i - 1, i);
        let w = (t - ts[i0]) / (ts[i1] - ts[i0]);
        Some(self.get(i0, col) * (1.0 - w) + self.get(i1, col) * w)
    }
}

impl StoTable {
    /// As [`sample`](Self::sample), but a time beyond either end by at most
    /// half the end rows' spacing is extrapolated linearly from the two end
    /// rows (OpenSim tools often stop a fraction of a row short of the last
    /// frame). The flag says it was extrapolated.
    pub fn sample_near(&self, col: usize, t: f64) -> Option<(f64, bool)> {
        if let Some(v) = self.sample(col, t) {
            return Some((v, false));
        }
        let ts = &self.time_s;
        let k = ts.len();
        if k < 2 {
            return None;
        }
        let (i0, i1) = if t < ts[0] { (0, 1) } else { (k - 2, k - 1) };
        let h = ts[i1] - ts[i0];
        let out = if t < ts[0] { ts[0] - t } else { t - ts[k - 1] };
        if !(h > 0.0 && out <= 0.5 * h) {
            return None;
        }
        let w = (t - ts[i0]) / h;
        Some((self.get(i0, col) * (1.0 - w) + self.get(i1, col) * w, true))
    }
}

/// Rows closer than this in time are the same instant (OpenSim writes times
/// with 8-10 decimals).
pub const TIME_MATCH_S: f64 = 1e-6;

fn parse_value(s: &str) -> Option<f64> {
    match s.to_ascii_lowercase().as_str() {
        "nan" | "-nan" => Some(f64::NAN),
        "inf" | "+inf" | "infinity" => Some(f64::INFINITY),
        "-inf" | "-infinity" => Some(f64::NEG_INFINITY),
        _ => s.parse().ok(),
    }
}

type Lines<'a> = std::iter::Enumerate<std::str::Lines<'a>>;

/// The header up to `endheader`: the declared row count and `inDegrees`.
fn header(lines: &mut Lines, path: &Path) -> Result<(Option<usize>, bool), InputError> {
    let mut n_rows_decl: Option<usize> = None;
    let mut in_degrees = false;
    for (_, line) in lines.by_ref() {
        let l = line.trim();
        if l.eq_ignore_ascii_case("endheader") {
            return Ok((n_rows_decl, in_degrees));
        }
        if let Some((k, v)) = l.split_once('=') {
            match k.trim() {
                "nRows" | "datarows" => n_rows_decl = v.trim().parse().ok(),
                "inDegrees" => in_degrees = v.trim().eq_ignore_ascii_case("yes"),
                _ => {}
            }
        }
    }
    Err(InputError::format(
        path,
        "no 'endheader' line: not an OpenSim storage file",
    ))
}

/// The column labels after the header (tab- or space-separated), without `time`.
fn column_labels(lines: &mut Lines, path: &Path) -> Result<Vec<String>, InputError> {
    let err = |m: String| InputError::format(path, m);
    let (_, label_line) = lines
        .by_ref()
        .find(|(_, l)| !l.trim().is_empty())
        .ok_or_else(|| err("no column labels after 'endheader'".into()))?;
    let mut labels: Vec<String> = label_line
        .split('\t')
        .map(|s| s.trim().to_string())
        .collect();
    if labels.len() == 1 {
        labels = label_line.split_whitespace().map(str::to_string).collect();
    }
    labels.retain(|s| !s.is_empty());
    if labels.first().map(|s| s.as_str()) != Some("time") {
        return Err(err(format!(
            "first column label is '{}', expected 'time'",
            labels.first().map(String::as_str).unwrap_or("")
        )));
    }
    labels.remove(0);
    Ok(labels)
}

/// One data row (`row`, from line `line_no`): appends its values to
/// `values` and returns its time. Every value is a finite number and the
/// row has exactly one per label.
fn data_row(
    line: &str,
    line_no: usize,
    labels: &[String],
    row: usize,
    path: &Path,
    values: &mut Vec<f64>,
) -> Result<f64, InputError> {
    let err = |m: String| InputError::format(path, m);
    let n_cols = labels.len();
    let mut fields = line.split_whitespace();
    let t_txt = fields.next().unwrap_or("");
    let t: f64 = t_txt.parse().map_err(|_| {
        err(format!(
            "line {}: time '{t_txt}' is not a number",
            line_no + 1
        ))
    })?;
    let mut count = 0;
    for (col, f) in fields.enumerate() {
        if col >= n_cols {
            return Err(err(format!(
                "line {} (time {t} s) has more values than the {n_cols} labels",
                line_no + 1
            )));
        }
        let v: f64 = parse_value(f).ok_or_else(|| {
            err(format!(
                "line {} (time {t} s), column '{}': '{f}' is not a number",
                line_no + 1,
                labels[col]
            ))
        })?;
        if !v.is_finite() {
            return Err(InputError::NonFinite {
                path: path.to_path_buf(),
                column: labels[col].clone(),
                row,
                time_s: t,
                value: v,
            });
        }
        values.push(v);
        count += 1;
    }
    if count != n_cols {
        return Err(err(format!(
            "truncated: line {} (time {t} s) has {count} of {n_cols} values (first missing column '{}')",
            line_no + 1,
            labels[count]
        )));
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = "MomentArm\nversion=1\nnRows=3\nnColumns=3\ninDegrees=no\nendheader\ntime\ta\tb\n0.0\t1.0\t2.0\n0.5\t3.0\t4.0\n1.0\t5.0\t6.0\n";

    #[test]
    fn parses_and_interpolates() {
        let t = StoTable::parse(SAMPLE, Path::new("m.sto")).unwrap();
        assert_eq!(t.labels, vec!["a", "b"]);
        assert_eq!(t.sample(1, 0.5), Some(4.0));
        assert!((t.sample(0, 0.25).unwrap() - 2.0).abs() < 1e-12);
        assert_eq!(t.sample(0, 1.5), None);
    }

    #[test]
    fn truncated_and_nan_are_named() {
        let cut = &SAMPLE[..SAMPLE.len() - 5];
        let e = StoTable::parse(cut, Path::new("m.sto"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.sto") && e.contains("truncated"), "{e}");
        let nan = SAMPLE.replace("4.0", "nan");
        let e = StoTable::parse(&nan, Path::new("m.sto"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("column 'b'") && e.contains("0.5"), "{e}");
    }
}
