//! `musclespace reduce`.

use crate::error::Result;
use crate::exit::Exit;
use std::path::{Path, PathBuf};

/// `reduce`: tables, plots and manifest of stored samples into `out`.
pub fn reduce(
    files: &[PathBuf],
    out: &Path,
    m: Option<crate::commands::reduce::MeasuredArg>,
    trajectories: &[String],
    force: bool,
) -> Result<Exit> {
    let done = crate::commands::reduce::reduce_folder(files, out, m, trajectories, force)?;
    for n in &done.notes {
        eprintln!("warning: {n}");
    }
    println!(
        "reduced {} frames from {} file(s); tables, plots and manifest.json in {}",
        done.frames,
        files.len(),
        out.display()
    );
    Ok(done.exit)
}
