//! Contact-force trajectories of several solutions (J_act, J_F<joint>,
//! J_Fmatch) over the gait cycle, one panel per joint, y in body weights.

use super::{err, legend_row, render_png};
use crate::error::Result;
use plotters::prelude::*;
use std::path::Path;

const COLOURS: [RGBColor; 6] = [
    RGBColor(220, 30, 30),
    RGBColor(30, 90, 200),
    RGBColor(20, 150, 60),
    RGBColor(240, 140, 0),
    RGBColor(130, 60, 170),
    RGBColor(0, 0, 0),
];

/// `panels`: (joint, [(solution label, ‖F‖ per frame in BW)]).
pub fn force_trajectories(
    times: &[f64],
    panels: &[(String, Vec<(String, Vec<f64>)>)],
    path: &Path,
) -> Result<()> {
    let (w, h) = (900u32, 260 * panels.len().max(1) as u32);
    let (x0, x1) = (
        times.first().copied().unwrap_or(0.0),
        times.last().copied().unwrap_or(1.0),
    );
    render_png(path, (w, h), |root| {
        for (area, (joint, series)) in root
            .split_evenly((panels.len().max(1), 1))
            .iter()
            .zip(panels)
        {
            let top = series
                .iter()
                .flat_map(|(_, v)| v.iter().copied().filter(|x| x.is_finite()))
                .fold(0.0f64, f64::max)
                .max(0.1)
                * 1.1;
            // The legend in its own strip above the panel, off the curves.
            let (legend, area) = area.split_vertically(22);
            let mut c = ChartBuilder::on(&area)
                .caption(format!("|F_{joint}| by solution"), ("sans-serif", 16))
                .margin(8)
                .x_label_area_size(34)
                .y_label_area_size(50)
                .build_cartesian_2d(x0..x1, 0.0..top)
                .map_err(err)?;
            c.configure_mesh()
                .disable_mesh()
                .x_desc("time (s)")
                .y_desc("force (BW)")
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(err)?;
            let mut entries = Vec::new();
            for (k, (label, v)) in series.iter().enumerate() {
                let col = COLOURS[k % COLOURS.len()];
                entries.push((label.clone(), col, true));
                let pts: Vec<(f64, f64)> = times
                    .iter()
                    .zip(v)
                    .filter(|(_, y)| y.is_finite())
                    .map(|(&t, &y)| (t, y))
                    .collect();
                c.draw_series(LineSeries::new(pts, col.stroke_width(2)))
                    .map_err(err)?;
            }
            legend_row(&legend, 58, &entries)?;
        }
        Ok(())
    })
}
