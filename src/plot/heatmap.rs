//! Heatmaps over frames: range ratio (time × muscle) and distance histogram
//! (time × distance bin).

use super::{
    caption_with_unsampled, colour_bar, draw_unsampled, err, render_png, time_edges,
    time_plot_width, time_range, unsampled, viridis,
};
use crate::error::Result;
use crate::reducers::write::RatioRef;
use crate::reducers::Tables;
use plotters::prelude::*;
use std::path::Path;

const W: u32 = 900;
const BAR_W: u32 = 90;
const CAPTION_PX: u32 = 40;
const X_AREA: u32 = 40;
const MARGIN: u32 = 10;
/// The distance heatmap's y label area.
const Y_AREA: u32 = 56;
const GREY: RGBColor = RGBColor(200, 200, 200);

/// r_i per frame (x, time) and muscle (y, first muscle at the top); colour
/// = r_i on 0..1 (values above 1 saturate, NaN grey).
pub fn range_ratio_heatmap(t: &Tables, r: RatioRef, path: &Path) -> Result<()> {
    let m = t.muscle_names.len();
    let times = t.times();
    let h = 60 + CAPTION_PX + X_AREA + 12 * m.max(10) as u32;
    let label_w = 20 + 7 * t.muscle_names.iter().map(|n| n.len()).max().unwrap_or(4) as u32;
    let title = match r {
        RatioRef::Lp => "Range ratio vs LP range (Eq 3.4)",
        RatioRef::Box => "Range ratio vs allowed box (Eq 5.7)",
    };
    let (w, x_labels) = time_plot_width(times.len(), BAR_W + label_w + 2 * MARGIN, W);
    render_png(path, (w, h), |root| {
        let (left, right) = root.split_horizontally(w - BAR_W);
        let (x0, x1) = time_range(&times);
        let y_top = m.max(1) as f64 - 0.5;
        let mut c = ChartBuilder::on(&left)
            .caption(
                caption_with_unsampled(title, &unsampled(t)),
                ("sans-serif", 18),
            )
            .margin(MARGIN)
            .x_label_area_size(X_AREA)
            .y_label_area_size(label_w)
            .build_cartesian_2d(x0..x1, -0.5..y_top)
            .map_err(err)?;
        let names = &t.muscle_names;
        let fmt = |y: &f64| {
            let k = y.round();
            if (y - k).abs() > 1e-6 || k < 0.0 || k as usize >= m {
                return String::new();
            }
            names[m - 1 - k as usize].clone()
        };
        c.configure_mesh()
            .disable_mesh()
            .x_desc("time (s)")
            .x_labels(x_labels)
            .y_labels(m.max(1))
            .y_label_formatter(&fmt)
            .label_style(("sans-serif", 11))
            .axis_desc_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        let edges = time_edges(&times);
        c.draw_series(t.frames.iter().zip(&edges).flat_map(|(f, &(a, b))| {
            let v = match r {
                RatioRef::Lp => &f.ratio_lp,
                RatioRef::Box => &f.ratio_box,
            };
            v.iter().enumerate().map(move |(i, &x)| {
                let y = (m - 1 - i) as f64;
                let col = if x.is_finite() { viridis(x) } else { GREY };
                Rectangle::new([(a, y - 0.5), (b, y + 0.5)], col.filled())
            })
        }))
        .map_err(err)?;
        draw_unsampled(&mut c, &edges, &unsampled(t), (-0.5, y_top))?;
        colour_bar(
            &right,
            1.0,
            "r_i",
            MARGIN + CAPTION_PX - 10,
            MARGIN + X_AREA,
        )
    })
}

/// Distance histogram per frame: x time, y d_k (Eq 3.5), colour = draws per
/// bin (empty bins white). The y axis ends just above the highest non-empty
/// regular bin of any frame; the overflow bin is not drawn.
pub fn distance_heatmap(t: &Tables, path: &Path) -> Result<()> {
    let times = t.times();
    let mut y_top: f64 = 0.0;
    let mut c_max: u64 = 0;
    for f in &t.frames {
        let h = &f.distance;
        for (k, &c) in h.counts().iter().enumerate() {
            if c > 0 {
                y_top = y_top.max(h.edge(k + 1));
                c_max = c_max.max(c);
            }
        }
    }
    if y_top <= 0.0 {
        y_top = t.frames.first().map_or(1.0, |f| f.distance.max());
    }
    let y_top = y_top * 1.05;
    let (w, x_labels) = time_plot_width(times.len(), BAR_W + Y_AREA + 2 * MARGIN, W);
    render_png(path, (w, 480), |root| {
        let (left, right) = root.split_horizontally(w - BAR_W);
        let (x0, x1) = time_range(&times);
        let mut c = ChartBuilder::on(&left)
            .caption(
                caption_with_unsampled("Distance to J_act, ||a - a_act|| (Eq 3.5)", &unsampled(t)),
                ("sans-serif", 18),
            )
            .margin(MARGIN)
            .x_label_area_size(X_AREA)
            .y_label_area_size(Y_AREA)
            .build_cartesian_2d(x0..x1, 0.0..y_top)
            .map_err(err)?;
        c.configure_mesh()
            .disable_mesh()
            .x_desc("time (s)")
            .x_labels(x_labels)
            .y_desc("distance (activation)")
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        let edges = time_edges(&times);
        let scale = c_max.max(1) as f64;
        c.draw_series(t.frames.iter().zip(&edges).flat_map(|(f, &(a, b))| {
            let h = &f.distance;
            h.counts()
                .iter()
                .enumerate()
                .filter(|(_, &c)| c > 0)
                .map(move |(k, &c)| {
                    Rectangle::new(
                        [(a, h.edge(k)), (b, h.edge(k + 1))],
                        viridis(c as f64 / scale).filled(),
                    )
                })
        }))
        .map_err(err)?;
        draw_unsampled(&mut c, &edges, &unsampled(t), (0.0, y_top))?;
        colour_bar(
            &right,
            c_max as f64,
            "draws per bin",
            MARGIN + CAPTION_PX - 10,
            MARGIN + X_AREA,
        )
    })
}
