//! The tables, plots and manifest of a finished reduction: one writer for
//! a run's `reduced/`, `reduce` and a campaign's merged runs.

use crate::error::{Context, Result};
use crate::reducers::Tables;
use std::path::Path;

/// Writes the tables, plots and manifest of a finished reduction into `dir`.
pub fn write_tables(t: &Tables, dir: &Path) -> Result<()> {
    write_tables_with(t, dir, None, &[], true)
}

/// Every frame of a run (index, time) and its muscle names: frames without
/// samples (infeasible, no interior, cut off in a killed run) still get a
/// row in the wide tables, with NaN values and a count of 0.
pub struct RunFrames<'a> {
    pub frames: &'a [(usize, f64)],
    pub muscle_names: &'a [String],
}

/// [`write_tables`] with NaN rows for `all`'s frames that have no samples,
/// extra trajectories for the RMSE/R² table, and the plots only if `plots`.
pub fn write_tables_with(
    t: &Tables,
    dir: &Path,
    all: Option<RunFrames>,
    supplied: &[(String, Vec<f64>)],
    plots: bool,
) -> Result<()> {
    let mut over_run = t.clone();
    if let Some(all) = all {
        over_run.run_frames = all.frames.to_vec();
        if over_run.muscle_names.is_empty() {
            // No frame had samples: the columns are still the run's muscles.
            over_run.muscle_names = all.muscle_names.to_vec();
        }
    }
    let files = crate::reducers::write::output_files(&over_run, supplied);
    let plots = if plots {
        crate::plot::write_plots(&over_run, dir)?
    } else {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        Vec::new()
    };
    crate::reducers::write::write_dir(dir, &files, &plots)?;
    Ok(())
}
