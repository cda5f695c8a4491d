//! r_i against the sample size N (the thesis's Sec 3.4 question): the range
//! ratio vs the LP range at each checkpoint, averaged over the frames whose
//! prefix is complete, on a log N axis; the slowest muscles in colour with
//! the checkpoint where each settled, the others in grey, and the 1.0 line.

use super::{draw_legend, err, render_png};
use crate::error::Result;
use crate::reducers::Tables;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::Path;

/// Muscles drawn in colour (the largest change at the last checkpoint).
pub const SLOWEST: usize = 8;

const COLOURS: [RGBColor; SLOWEST] = [
    RGBColor(220, 30, 30),
    RGBColor(30, 90, 200),
    RGBColor(20, 150, 60),
    RGBColor(240, 140, 0),
    RGBColor(130, 60, 170),
    RGBColor(0, 150, 170),
    RGBColor(160, 100, 40),
    RGBColor(0, 0, 0),
];

/// One muscle's curve: mean r_i over frames per checkpoint (NaN where no
/// frame completed it), and the largest change over frames at each step.
pub struct Curve {
    pub mean: Vec<f64>,
    pub max_step_change: Vec<f64>,
}

/// The curve of muscle `i` over `t.checkpoints`.
pub fn curve(t: &Tables, i: usize) -> Curve {
    let k = t.checkpoints.len();
    let (mut sum, mut n) = (vec![0.0; k], vec![0u32; k]);
    let mut step = vec![f64::NAN; k];
    for f in &t.frames {
        for (c, cp) in f.convergence.iter().enumerate().take(k) {
            if !cp.complete || !cp.ratio_lp[i].is_finite() {
                continue;
            }
            sum[c] += cp.ratio_lp[i];
            n[c] += 1;
            if c > 0 && f.convergence[c - 1].complete {
                let d = (cp.ratio_lp[i] - f.convergence[c - 1].ratio_lp[i]).abs();
                step[c] = if step[c].is_nan() { d } else { step[c].max(d) };
            }
        }
    }
    Curve {
        mean: sum
            .iter()
            .zip(&n)
            .map(|(s, &n)| if n == 0 { f64::NAN } else { s / n as f64 })
            .collect(),
        max_step_change: step,
    }
}

/// The first checkpoint from which no later step changes r_i by more than
/// `threshold` in any frame (None: still changing at the last one).
pub fn settled_at(c: &Curve, threshold: f64) -> Option<usize> {
    let k = c.max_step_change.len();
    let mut at = None;
    for s in (1..k).rev() {
        let d = c.max_step_change[s];
        if d.is_finite() && d <= threshold {
            at = Some(s - 1);
        } else {
            break;
        }
    }
    at
}

/// A draw count to two significant digits (`25k`, `1.3M`): log-axis ticks.
fn n_label(n: f64) -> String {
    let round2 = |x: f64| {
        let p = 10f64.powi(x.abs().log10().floor() as i32 - 1);
        (x / p).round() * p
    };
    let n = round2(n);
    if n >= 1e6 {
        format!("{}M", n / 1e6)
    } else if n >= 1e3 {
        format!("{}k", n / 1e3)
    } else {
        format!("{n}")
    }
}

/// A chart with a log-N x axis (`x` in log10 N) and the plots' style.
fn n_chart<'a, DB: DrawingBackend + 'a, S: AsRef<str>>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    caption: S,
    caption_size: u32,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
    y_desc: &str,
) -> Result<ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>> {
    let mut c = ChartBuilder::on(area)
        .caption(caption.as_ref(), ("sans-serif", caption_size))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(x, y)
        .map_err(err)?;
    c.configure_mesh()
        .disable_mesh()
        .x_desc("draws per frame N (log scale)")
        .y_desc(y_desc)
        .x_label_formatter(&|v| n_label(10f64.powf(*v)))
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    Ok(c)
}

/// The [`SLOWEST`] muscles: the largest change at the last checkpoint.
fn slowest(curves: &[Curve]) -> Vec<usize> {
    let last = |c: &Curve| c.max_step_change.last().copied().unwrap_or(f64::NAN);
    let mut order: Vec<usize> = (0..curves.len()).collect();
    order.sort_by(|&a, &b| {
        last(&curves[b])
            .total_cmp(&last(&curves[a]))
            .then(a.cmp(&b))
    });
    order.truncate(SLOWEST);
    order
}

/// `range_ratio_convergence.png`; needs at least two checkpoints.
pub fn range_ratio_convergence(t: &Tables, path: &Path) -> Result<()> {
    let curves: Vec<Curve> = (0..t.muscle_names.len()).map(|i| curve(t, i)).collect();
    let slow = slowest(&curves);
    let xs: Vec<f64> = t.checkpoints.iter().map(|&n| (n as f64).log10()).collect();
    let (x0, x1) = (xs[0] - 0.05, xs[xs.len() - 1] + 0.05);
    render_png(path, (900, 520), |root| {
        let caption = format!(
            "r_i vs the LP range against N, mean over frames (big dot: settled, no later change > {})",
            t.convergence_threshold
        );
        let mut c = n_chart(root, caption, 16, x0..x1, 0.0..1.1, "r_i")?;
        let grey = RGBColor(200, 200, 200);
        let line = |i: usize| -> Vec<(f64, f64)> {
            xs.iter()
                .zip(&curves[i].mean)
                .filter(|(_, y)| y.is_finite())
                .map(|(&x, &y)| (x, y))
                .collect()
        };
        for i in (0..curves.len()).filter(|i| !slow.contains(i)) {
            c.draw_series(LineSeries::new(line(i), grey.stroke_width(1)))
                .map_err(err)?;
        }
        c.draw_series(LineSeries::new(
            vec![(x0, 1.0), (x1, 1.0)],
            BLACK.stroke_width(1),
        ))
        .map_err(err)?;
        for (k, &i) in slow.iter().enumerate() {
            let col = COLOURS[k];
            c.draw_series(line(i).into_iter().map(|p| Circle::new(p, 2, col.filled())))
                .map_err(err)?;
            c.draw_series(LineSeries::new(line(i), col.stroke_width(2)))
                .map_err(err)?
                .label(t.muscle_names[i].clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2))
                });
            if let Some(s) = settled_at(&curves[i], t.convergence_threshold) {
                if curves[i].mean[s].is_finite() {
                    c.draw_series(std::iter::once(Circle::new(
                        (xs[s], curves[i].mean[s]),
                        6,
                        col.filled(),
                    )))
                    .map_err(err)?;
                }
            }
        }
        draw_legend(&mut c, SeriesLabelPosition::LowerRight)?;
        Ok(())
    })
}

/// One campaign study panel: per muscle, (N, prefix r, independent r) in
/// ascending N (NaN where the campaign has no such run).
pub struct StudyPanel {
    pub title: String,
    pub y_desc: String,
    /// Draw the 1.0 line and fix y to 0..1.1 (range ratios); otherwise y
    /// runs from 0 to the data's maximum.
    pub unit_line: bool,
    /// Series (a muscle, or a joint's band width) of (N, prefix, independent).
    pub muscles: Vec<(String, Vec<(u64, f64, f64)>)>,
}

/// `results/convergence.png` of a campaign: one panel per study, the
/// [`SLOWEST`] muscles with the largest prefix change at the largest N,
/// prefixes of the longest run solid, independent runs of N draws as dots
/// joined by a thin line.
pub fn study_convergence(panels: &[StudyPanel], path: &Path) -> Result<()> {
    let h = 420 * panels.len().max(1) as u32;
    render_png(path, (900, h), |root| {
        for (area, panel) in root
            .split_evenly((panels.len().max(1), 1))
            .iter()
            .zip(panels)
        {
            study_panel(area, panel)?;
        }
        Ok(())
    })
}

fn study_panel(
    area: &DrawingArea<super::Backend<'_>, plotters::coord::Shift>,
    panel: &StudyPanel,
) -> Result<()> {
    let ns: Vec<f64> = panel
        .muscles
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| (q.0 as f64).log10()))
        .collect();
    let x0 = ns.iter().copied().fold(f64::INFINITY, f64::min) - 0.05;
    let x1 = ns.iter().copied().fold(f64::NEG_INFINITY, f64::max) + 0.05;
    let change = |pts: &[(u64, f64, f64)]| {
        let v: Vec<f64> = pts.iter().map(|q| q.1).filter(|x| x.is_finite()).collect();
        match v.len() {
            0 | 1 => f64::NAN,
            k => (v[k - 1] - v[k - 2]).abs(),
        }
    };
    let mut order: Vec<usize> = (0..panel.muscles.len()).collect();
    order.sort_by(|&a, &b| {
        change(&panel.muscles[b].1)
            .total_cmp(&change(&panel.muscles[a].1))
            .then(a.cmp(&b))
    });
    let caption = format!("{} (solid: prefixes; dots: independent runs)", panel.title);
    let top = if panel.unit_line {
        1.1
    } else {
        1.1 * panel
            .muscles
            .iter()
            .flat_map(|(_, p)| p.iter().flat_map(|q| [q.1, q.2]))
            .filter(|v| v.is_finite())
            .fold(0.01, f64::max)
    };
    let mut c = n_chart(area, caption, 15, x0..x1, 0.0..top, &panel.y_desc)?;
    if panel.unit_line {
        c.draw_series(LineSeries::new(
            vec![(x0, 1.0), (x1, 1.0)],
            BLACK.stroke_width(1),
        ))
        .map_err(err)?;
    }
    for (k, &i) in order.iter().take(SLOWEST).enumerate() {
        let (name, pts) = &panel.muscles[i];
        let col = COLOURS[k];
        let series = |pick: fn(&(u64, f64, f64)) -> f64| -> Vec<(f64, f64)> {
            pts.iter()
                .filter(|q| pick(q).is_finite())
                .map(|q| ((q.0 as f64).log10(), pick(q)))
                .collect()
        };
        c.draw_series(LineSeries::new(series(|q| q.1), col.stroke_width(2)))
            .map_err(err)?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
        let ind = series(|q| q.2);
        c.draw_series(LineSeries::new(ind.clone(), col.mix(0.5).stroke_width(1)))
            .map_err(err)?;
        c.draw_series(ind.into_iter().map(|p| Circle::new(p, 4, col.filled())))
            .map_err(err)?;
    }
    draw_legend(&mut c, SeriesLabelPosition::LowerRight)?;
    Ok(())
}

/// Mean over frames (complete prefixes only) of a joint's band widths at
/// each checkpoint, in body weights: (q05-q95, min-max).
pub fn band_widths(t: &Tables, joint: &str) -> Vec<(f64, f64)> {
    let k = t.checkpoints.len();
    let mut acc = vec![(0.0, 0.0, 0u32); k];
    for f in &t.frames {
        let Some(j) = f.joints.iter().position(|j| j.name == joint) else {
            continue;
        };
        for (c, cp) in f.convergence.iter().enumerate().take(k) {
            let b = cp.joints[j];
            let (w1, w2) = (
                (b.q95_n - b.q05_n) / f.body_weight_n,
                (b.max_n - b.min_n) / f.body_weight_n,
            );
            if cp.complete && w1.is_finite() && w2.is_finite() {
                acc[c].0 += w1;
                acc[c].1 += w2;
                acc[c].2 += 1;
            }
        }
    }
    acc.iter()
        .map(|&(a, b, n)| {
            if n == 0 {
                (f64::NAN, f64::NAN)
            } else {
                (a / n as f64, b / n as f64)
            }
        })
        .collect()
}

/// `joint_force_band_convergence.png`: every reduced joint's band width
/// against N (q05-q95 solid, min-max thin); needs two checkpoints.
pub fn band_convergence(t: &Tables, path: &Path) -> Result<()> {
    let joints = t.joint_names();
    let widths: Vec<Vec<(f64, f64)>> = joints.iter().map(|j| band_widths(t, j)).collect();
    let xs: Vec<f64> = t.checkpoints.iter().map(|&n| (n as f64).log10()).collect();
    let (x0, x1) = (xs[0] - 0.05, xs[xs.len() - 1] + 0.05);
    let top = widths
        .iter()
        .flatten()
        .flat_map(|w| [w.0, w.1])
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        .max(0.01)
        * 1.1;
    render_png(path, (900, 480), |root| {
        let mut c = n_chart(
            root,
            "sampled joint-force band width against N (mean over frames)",
            16,
            x0..x1,
            0.0..top,
            "band width (BW)",
        )?;
        for (k, (joint, w)) in joints.iter().zip(&widths).enumerate() {
            let col = COLOURS[k % COLOURS.len()];
            let pts = |pick: fn(&(f64, f64)) -> f64| -> Vec<(f64, f64)> {
                xs.iter()
                    .zip(w)
                    .filter(|(_, v)| pick(v).is_finite())
                    .map(|(&x, v)| (x, pick(v)))
                    .collect()
            };
            c.draw_series(
                pts(|v| v.0)
                    .into_iter()
                    .map(|p| Circle::new(p, 3, col.filled())),
            )
            .map_err(err)?;
            c.draw_series(LineSeries::new(pts(|v| v.0), col.stroke_width(2)))
                .map_err(err)?
                .label(format!("{joint} q05-q95"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2))
                });
            c.draw_series(LineSeries::new(pts(|v| v.1), col.mix(0.6).stroke_width(1)))
                .map_err(err)?
                .label(format!("{joint} min-max"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], col.mix(0.6).stroke_width(1))
                });
        }
        draw_legend(&mut c, SeriesLabelPosition::UpperLeft)?;
        Ok(())
    })
}
