//! The sampled joint-force band (thesis Fig 5.3): per frame the histogram of
//! ‖F_j‖ over the draws, coloured by draws per bin, with the measured force,
//! J_act and J_met lines; y in body weights.

use super::{
    caption_with_unsampled, colour_bar, draw_unsampled, err, legend_row, render_png, time_edges,
    time_plot_width, time_range, unsampled, viridis, UNSAMPLED_FILL,
};
use crate::error::Result;
use crate::reducers::{FrameSummary, Tables};
use plotters::prelude::*;
use std::path::Path;

const W: u32 = 900;
const H: u32 = 480;
const BAR_W: u32 = 90;
/// The legend's strip above the chart (legends stay off the data).
const LEGEND_H: u32 = 24;
/// Draws above the histogram's last edge: one grey cell up to the maximum.
const OVERFLOW: RGBColor = RGBColor(160, 160, 160);

/// Splits a trajectory at non-finite values into drawable runs.
fn runs(times: &[f64], v: &[f64]) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![Vec::new()];
    for (&t, &y) in times.iter().zip(v) {
        if y.is_finite() {
            out.last_mut().expect("non-empty").push((t, y));
        } else if !out.last().expect("non-empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

/// Band plot for `joint` (frames without it are left blank). Draws above
/// the histogram range are one grey cell from its last edge to the maximum.
pub fn joint_force_band(t: &Tables, joint: &str, path: &Path) -> Result<()> {
    let times = t.times();
    let bw: Vec<f64> = t.frames.iter().map(|f| f.body_weight_n).collect();
    let to_bw = |v: Vec<f64>| -> Vec<f64> { v.iter().zip(&bw).map(|(x, b)| x / b).collect() };
    let is_met = t.met_joint() == Some(joint);
    let measured = if is_met {
        to_bw(t.measured_n())
    } else {
        vec![f64::NAN; times.len()]
    };
    let j_act = to_bw(t.j_act_n(joint));
    let j_met = if is_met {
        to_bw(t.j_met_n())
    } else {
        vec![f64::NAN; times.len()]
    };
    let (y_top, c_max) = extent(t, joint, [&measured, &j_act, &j_met]);
    let flags = unsampled(t);
    let overflow_bw = t.frames.iter().find_map(|f| {
        f.joints
            .iter()
            .find(|j| j.name == joint && j.hist.overflow() > 0)
            .map(|j| j.hist.max() / f.body_weight_n)
    });
    // Labels 56 and margins 2 × 10 beside the colour bar.
    let (w, x_labels) = time_plot_width(times.len(), BAR_W + 76, W);
    render_png(path, (w, H), |root| {
        let (left, right) = root.split_horizontally(w - BAR_W);
        let (legend, left) = left.split_vertically(LEGEND_H);
        let (x0, x1) = time_range(&times);
        let mut c = ChartBuilder::on(&left)
            .caption(
                caption_with_unsampled(
                    &format!("Joint contact force |F_{joint}| of the draws"),
                    &flags,
                ),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(x0..x1, 0.0..y_top)
            .map_err(err)?;
        c.configure_mesh()
            .disable_mesh()
            .x_desc("time (s)")
            .x_labels(x_labels)
            .y_desc("force (BW)")
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        let edges = time_edges(&times);
        draw_unsampled(&mut c, &edges, &flags, (0.0, y_top))?;
        let scale = c_max.max(1) as f64;
        let cells = t.frames.iter().zip(&edges);
        c.draw_series(cells.flat_map(|(f, &edge)| hist_cells(f, joint, edge, scale)))
            .map_err(err)?;
        let lines: [(&str, &[f64], RGBColor); 3] = [
            (t.reference_label.as_str(), &measured, BLACK),
            ("J_act", &j_act, RGBColor(220, 30, 30)),
            ("J_met", &j_met, RGBColor(240, 140, 0)),
        ];
        let mut entries = Vec::new();
        for (name, v, col) in lines {
            let rs = runs(&times, v);
            if !rs.is_empty() {
                entries.push((name.to_string(), col, true));
            }
            for r in rs {
                c.draw_series(LineSeries::new(r, col.stroke_width(2)))
                    .map_err(err)?;
            }
        }
        entries.extend(box_entries(overflow_bw, flags.contains(&true)));
        legend_row(&legend, 66, &entries)?;
        colour_bar(&right, c_max as f64, "draws per bin", 40 + LEGEND_H, 50)
    })
}

/// Legend entries of the grey cells: the overflow above `force_max_bw`
/// (its edge in BW) and the unsampled frames.
fn box_entries(overflow_bw: Option<f64>, unsampled: bool) -> Vec<(String, RGBColor, bool)> {
    let mut e = Vec::new();
    if let Some(top) = overflow_bw {
        e.push((format!("> force_max_bw ({top} BW)"), OVERFLOW, false));
    }
    if unsampled {
        e.push(("not sampled (x)".into(), UNSAMPLED_FILL, false));
    }
    e
}

/// The y range (BW, 10 % above the highest band or line) and the largest
/// bin count of `joint`'s bands.
fn extent(t: &Tables, joint: &str, lines: [&[f64]; 3]) -> (f64, u64) {
    let mut y_top: f64 = 0.0;
    let mut c_max: u64 = 0;
    for f in &t.frames {
        if let Some(j) = f.joints.iter().find(|j| j.name == joint) {
            if j.max_n.is_finite() {
                y_top = y_top.max(j.max_n / f.body_weight_n);
            }
            c_max = c_max.max(j.hist.counts().iter().copied().max().unwrap_or(0));
        }
    }
    for v in lines.into_iter().flatten() {
        if v.is_finite() {
            y_top = y_top.max(*v);
        }
    }
    (if y_top > 0.0 { y_top * 1.1 } else { 1.0 }, c_max)
}

/// One frame's histogram cells (time span `(a, b)`), coloured by count /
/// `scale`, and the grey overflow cell.
fn hist_cells(
    f: &FrameSummary,
    joint: &str,
    (a, b): (f64, f64),
    scale: f64,
) -> Vec<Rectangle<(f64, f64)>> {
    f.joints
        .iter()
        .filter(|j| j.name == joint)
        .flat_map(|j| {
            let h = &j.hist;
            let bwn = f.body_weight_n;
            h.counts()
                .iter()
                .enumerate()
                .filter(|(_, &c)| c > 0)
                .map(move |(k, &c)| {
                    Rectangle::new(
                        [(a, h.edge(k) / bwn), (b, h.edge(k + 1) / bwn)],
                        viridis(c as f64 / scale).filled(),
                    )
                })
                .chain((h.overflow() > 0).then(|| {
                    Rectangle::new([(a, h.max() / bwn), (b, j.max_n / bwn)], OVERFLOW.filled())
                }))
        })
        .collect()
}
