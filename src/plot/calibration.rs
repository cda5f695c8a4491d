//! `calibration.png`: the calibration's score (mean CRPS, BW) against the
//! tilt β on a log axis, fitted and held-out trials, the chosen β marked.
//! β = 0 (the uniform target) sits one decade left of the smallest β > 0.

use super::{draw_legend, err, render_png};
use anyhow::Result;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::Path;

/// The score curve, ascending β (held-out NaN without held-out trials).
pub struct CalibrationCurve {
    pub beta: Vec<f64>,
    pub fit: Vec<f64>,
    pub held_out: Vec<f64>,
}

/// Draws `curve` with a vertical line at `chosen`.
pub fn calibration_curve(
    curve: &CalibrationCurve,
    chosen: f64,
    joint: &str,
    path: &Path,
) -> Result<()> {
    let (min_pos, zero_at) = beta_axis(&curve.beta);
    let zero_at = zero_at.floor();
    let x = |b: f64| if b > 0.0 { b.log10() } else { zero_at };
    let xs: Vec<f64> = curve.beta.iter().map(|&b| x(b)).collect();
    let (x0, x1) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let top = 1.1
        * curve
            .fit
            .iter()
            .chain(&curve.held_out)
            .copied()
            .filter(|v| v.is_finite())
            .fold(1e-6, f64::max);
    // Ticks fall where plotters puts them: label β to 3 significant digits,
    // "0" at the uniform target's position, nothing between it and the
    // first β > 0 (no β lies there).
    let label = move |v: &f64| {
        if !min_pos.is_finite() || *v >= zero_at + 0.99 {
            sig3(10f64.powf(*v))
        } else if (*v - zero_at).abs() < 0.05 {
            "0".to_string()
        } else {
            String::new()
        }
    };
    render_png(path, (900, 480), |root| {
        let mut c = ChartBuilder::on(root)
            .caption(
                format!("calibration of the tilt beta: {joint} force, CRPS against the reference"),
                ("sans-serif", 16),
            )
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d((x0 - 0.2)..(x1 + 0.2), 0.0..top)
            .map_err(err)?;
        c.configure_mesh()
            .disable_mesh()
            .x_desc("beta (log scale; 0 = uniform)")
            .y_desc("mean CRPS per frame, BW")
            .x_label_formatter(&label)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(err)?;
        let cx = x(chosen);
        c.draw_series(LineSeries::new(
            vec![(cx, 0.0), (cx, top)],
            BLACK.mix(0.4).stroke_width(1),
        ))
        .map_err(err)?
        .label(format!("chosen beta = {}", sig3(chosen)))
        .legend(|(a, b)| {
            PathElement::new(vec![(a, b), (a + 18, b)], BLACK.mix(0.4).stroke_width(1))
        });
        for (vals, col, name) in [
            (&curve.fit, RGBColor(30, 90, 200), "fitted trials"),
            (&curve.held_out, RGBColor(220, 30, 30), "held-out trials"),
        ] {
            let pts: Vec<(f64, f64)> = xs
                .iter()
                .zip(vals)
                .filter(|(_, v)| v.is_finite())
                .map(|(&a, &v)| (a, v))
                .collect();
            draw_curve(&mut c, pts, col, name)?;
        }
        draw_legend(&mut c, SeriesLabelPosition::UpperRight)?;
        Ok(())
    })
}

/// One score curve: a line with a dot per evaluated β (nothing if empty).
fn draw_curve<'a, DB: DrawingBackend + 'a>(
    c: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    pts: Vec<(f64, f64)>,
    col: RGBColor,
    name: &str,
) -> Result<()> {
    if pts.is_empty() {
        return Ok(());
    }
    c.draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))
        .map_err(err)?
        .label(name)
        .legend(move |(a, b)| PathElement::new(vec![(a, b), (a + 18, b)], col.stroke_width(2)));
    c.draw_series(pts.into_iter().map(|p| Circle::new(p, 4, col.filled())))
        .map_err(err)?;
    Ok(())
}

/// The smallest β > 0 (∞ if none) and the axis position of β = 0: one
/// decade left of it on the log10 axis.
fn beta_axis(beta: &[f64]) -> (f64, f64) {
    let min_pos = beta
        .iter()
        .copied()
        .filter(|&b| b > 0.0)
        .fold(f64::INFINITY, f64::min);
    let zero_at = if min_pos.is_finite() {
        min_pos.log10() - 1.0
    } else {
        0.0
    };
    (min_pos, zero_at)
}

/// `v` to 3 significant digits, without trailing zeros.
fn sig3(v: f64) -> String {
    if !(v.is_finite() && v.abs() >= f64::MIN_POSITIVE) {
        return format!("{v}");
    }
    let digits = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}
