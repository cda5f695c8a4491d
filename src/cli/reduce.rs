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
    use crate::commands::reduce::{reduce_files, run_frames_of, supplied_trajectory};
    let (tables, notes) = reduce_files(files, m.as_ref())?;
    for n in &notes {
        eprintln!("warning: {n}");
    }
    let mut supplied = Vec::new();
    for t in trajectories {
        let Some((name, file)) = t.split_once('=') else {
            crate::bail!("--trajectory '{t}': expected NAME=FILE");
        };
        supplied.push(supplied_trajectory(&tables, name, Path::new(file))?);
    }
    let (frames, muscles) = run_frames_of(files)?;
    // The folder is replaced whole, so it must not hold an input.
    let out_abs = std::fs::canonicalize(out).ok();
    if let Some(f) = files.iter().find(|f| {
        let f = std::fs::canonicalize(f).unwrap_or_else(|_| f.to_path_buf());
        out_abs.as_ref().is_some_and(|o| f.starts_with(o))
    }) {
        crate::bail!(
            "--out {} holds the input {}; reduce into another folder",
            out.display(),
            f.display()
        );
    }
    let _lock = crate::output::OutputLock::acquire(out)?;
    // What identifies "the same reduction" for the folder's run.json.
    let what = format!(
        "reduce {files:?} measured={:?} trajectories={trajectories:?}",
        m.as_ref().map(|m| (&m.path, m.unit, &m.joint, &m.label))
    );
    crate::output::claim_output(out, "reduce", &what, None, force)?;
    crate::files::tables::write_tables_with(
        &tables,
        out,
        Some(crate::files::tables::RunFrames {
            frames: &frames,
            muscle_names: &muscles,
        }),
        &supplied,
        true,
    )?;
    println!(
        "reduced {} frames from {} file(s); tables, plots and manifest.json in {}",
        tables.frames.len(),
        files.len(),
        out.display()
    );
    // An incomplete file or frames short of their draws: partial (exit 4).
    let partial = !notes.is_empty();
    crate::output::finish_output(out, "reduce", &what, None, !partial)?;
    Ok(Exit::partial_unless(!partial))
}
