//! Result files. Every file is written to a temporary name and renamed, so a
//! killed run never leaves a half-written table under the final name.

use anyhow::{Context, Result};
use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically (temporary sibling, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!(
        "{}.partial",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    {
        let mut f =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(bytes)
            .with_context(|| format!("writing {}", tmp.display()))?;
        f.sync_all().ok();
    }
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

/// CSV with header `time,<names...>`, one row per frame. Values use Rust's
/// shortest round-trip formatting; NaN marks a value that was not solved.
pub fn frame_table(times: &[f64], names: &[String], rows: &[Vec<f64>]) -> String {
    let mut s = String::from("time");
    for n in names {
        s.push(',');
        s.push_str(n);
    }
    s.push('\n');
    for (t, r) in times.iter().zip(rows) {
        s.push_str(&format!("{t:?}"));
        for v in r {
            s.push(',');
            s.push_str(&format!("{v:?}"));
        }
        s.push('\n');
    }
    s
}

pub fn write_frame_table(
    path: &Path,
    times: &[f64],
    names: &[String],
    rows: &[Vec<f64>],
) -> Result<()> {
    write_atomic(path, frame_table(times, names, rows).as_bytes())
}

pub fn write_json(path: &Path, v: &serde_json::Value) -> Result<()> {
    let mut s = serde_json::to_string_pretty(v).expect("serialisable");
    s.push('\n');
    write_atomic(path, s.as_bytes())
}

/// Reads a table written by [`frame_table`] back: (names, times, rows).
pub fn read_frame_table(path: &Path) -> Result<(Vec<String>, Vec<f64>, Vec<Vec<f64>>)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header = lines
        .next()
        .with_context(|| format!("{}: empty", path.display()))?;
    let names: Vec<String> = header.split(',').skip(1).map(str::to_string).collect();
    let mut times = Vec::new();
    let mut rows = Vec::new();
    for (i, l) in lines.enumerate() {
        let vals: Vec<f64> = l
            .split(',')
            .map(|v| v.parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("{}: row {} is not numeric", path.display(), i + 1))?;
        times.push(vals[0]);
        rows.push(vals[1..].to_vec());
    }
    Ok((names, times, rows))
}
