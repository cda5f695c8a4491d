//! `calibration.png`: the calibration's score (mean CRPS, BW) against the
//! tilt β on a log axis, fitted and held-out trials, the chosen β marked.
//! β = 0 (the uniform target) sits one decade left of the smallest β > 0.
//! `tilt.png` (a campaign's `grid.tilt` sweep): band widths and the mean
//! distance to J_act against β on the same axis.

use super::{draw_legend, err, render_png};
use crate::error::Result;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::Path;

/// The score surface: one point per evaluated (β, γ), ascending γ then β
/// (held-out NaN without held-out frames).
pub struct CalibrationCurve {
    pub beta: Vec<f64>,
    pub gamma: Vec<f64>,
    pub fit: Vec<f64>,
    pub held_out: Vec<f64>,
}

const GAMMA_COLOURS: [RGBColor; 6] = [
    RGBColor(30, 90, 200),
    RGBColor(0, 150, 110),
    RGBColor(230, 140, 0),
    RGBColor(150, 60, 180),
    RGBColor(120, 120, 120),
    RGBColor(180, 110, 60),
];

fn log10_pos(v: &[f64]) -> Vec<f64> {
    // The score on a log axis: the minimum is a few percent below its
    // neighbours, while β = 0 scores tens of times higher.
    v.iter()
        .map(|&x| if x > 0.0 { x.log10() } else { f64::NAN })
        .collect()
}

/// Draws the score against β (the effort-only calibration: one panel, fit
/// and held-out curves), or with a load weight the score surface in two
/// panels: against β, one curve per γ, and against γ, one curve per β
/// (each for the values evaluated at two points or more; fit solid,
/// held-out lighter at the chosen weights), the chosen weights marked.
pub fn calibration_curve(
    curve: &CalibrationCurve,
    chosen: (f64, f64),
    joint: &str,
    path: &Path,
) -> Result<()> {
    let surface = curve.gamma.iter().any(|&g| g > 0.0);
    let size = if surface { (1400, 520) } else { (900, 480) };
    render_png(path, size, |root| {
        if !surface {
            let caption =
                format!("calibration of the tilt beta: {joint} force, CRPS against the reference");
            return surface_panel(root, curve, chosen, &caption, true, false);
        }
        let (left, right) = root.split_horizontally(size.0 / 2);
        let caption = format!("{joint} force, CRPS against the reference, by effort weight beta");
        surface_panel(&left, curve, chosen, &caption, true, true)?;
        let caption = format!("the same by joint-load weight gamma of {joint}");
        surface_panel(&right, curve, chosen, &caption, false, true)
    })
}

/// One panel of [`calibration_curve`]: the score against β (`by_beta`) or
/// γ, a curve per value of the other weight.
fn surface_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    curve: &CalibrationCurve,
    chosen: (f64, f64),
    caption: &str,
    by_beta: bool,
    surface: bool,
) -> Result<()> {
    let (x, other, at, other_at) = if by_beta {
        (&curve.beta, &curve.gamma, chosen.0, chosen.1)
    } else {
        (&curve.gamma, &curve.beta, chosen.1, chosen.0)
    };
    let ys = log10_pos(&curve.fit)
        .into_iter()
        .chain(log10_pos(&curve.held_out));
    let x_desc = if by_beta {
        "beta (log scale; 0 = uniform)"
    } else {
        "gamma (log scale; 0 = effort only)"
    };
    let y_desc = "mean CRPS per frame, BW (log scale)";
    let (mut c, xs, (bottom, top)) = beta_chart(area, caption, 16, x, ys, y_desc, true, x_desc)?;
    let (min_pos, zero_at) = beta_axis(x);
    let cx = if at > 0.0 || !min_pos.is_finite() {
        at.log10()
    } else {
        zero_at.floor()
    };
    let label = if surface {
        format!(
            "chosen beta = {}, gamma = {}",
            sig3(chosen.0),
            sig3(chosen.1)
        )
    } else {
        format!("chosen beta = {}", sig3(chosen.0))
    };
    c.draw_series(LineSeries::new(
        vec![(cx, bottom), (cx, top)],
        BLACK.mix(0.4).stroke_width(1),
    ))
    .map_err(err)?
    .label(label)
    .legend(|(a, b)| PathElement::new(vec![(a, b), (a + 18, b)], BLACK.mix(0.4).stroke_width(1)));
    draw_panel_curves(&mut c, curve, &xs, (x, other, other_at), by_beta, surface)?;
    draw_legend(&mut c, SeriesLabelPosition::UpperRight)?;
    Ok(())
}

/// The curves of one panel: per value of the other weight evaluated at two
/// points or more, the fit score (and at the chosen value the held-out one).
fn draw_panel_curves<'a, DB: DrawingBackend + 'a>(
    c: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    curve: &CalibrationCurve,
    xs: &[f64],
    (x, other, other_at): (&[f64], &[f64], f64),
    by_beta: bool,
    surface: bool,
) -> Result<()> {
    let mut values: Vec<f64> = other.to_vec();
    values.sort_by(f64::total_cmp);
    values.dedup();
    let name = if by_beta { "gamma" } else { "beta" };
    let mut k = 0;
    for v in values {
        let idx: Vec<usize> = (0..x.len()).filter(|&i| other[i] == v).collect();
        if surface && idx.len() < 2 {
            continue;
        }
        let mut idx = idx;
        idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
        let pick =
            |w: &[f64]| -> Vec<f64> { log10_pos(&idx.iter().map(|&i| w[i]).collect::<Vec<_>>()) };
        let px: Vec<f64> = idx.iter().map(|&i| xs[i]).collect();
        let (fit, held) = (pick(&curve.fit), pick(&curve.held_out));
        if !surface {
            draw_curve(c, &px, &fit, RGBColor(30, 90, 200), "fitted frames")?;
            draw_curve(c, &px, &held, RGBColor(220, 30, 30), "held-out frames")?;
            continue;
        }
        let col = GAMMA_COLOURS[k % GAMMA_COLOURS.len()];
        k += 1;
        draw_curve(c, &px, &fit, col, &format!("fit, {name} = {}", sig3(v)))?;
        if v == other_at {
            let light = RGBColor(col.0 / 2 + 128, col.1 / 2 + 128, col.2 / 2 + 128);
            draw_curve(
                c,
                &px,
                &held,
                light,
                &format!("held out, {name} = {}", sig3(v)),
            )?;
        }
    }
    Ok(())
}

/// One curve at `xs`: a line with a dot per finite value (nothing if none).
fn draw_curve<'a, DB: DrawingBackend + 'a>(
    c: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    xs: &[f64],
    vals: &[f64],
    col: RGBColor,
    name: &str,
) -> Result<()> {
    let pts: Vec<(f64, f64)> = xs
        .iter()
        .zip(vals)
        .filter(|(_, v)| v.is_finite())
        .map(|(&a, &v)| (a, v))
        .collect();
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

/// One `grid.tilt` sweep: per β (ascending), each joint's mean q05-q95
/// band width (BW) and the mean distance to J_act.
pub struct TiltSweep {
    pub title: String,
    pub beta: Vec<f64>,
    pub joints: Vec<(String, Vec<f64>)>,
    pub distance: Vec<f64>,
}

const JOINT_COLOURS: [RGBColor; 4] = [
    RGBColor(30, 90, 200),
    RGBColor(220, 30, 30),
    RGBColor(20, 150, 60),
    RGBColor(130, 60, 170),
];

/// `tilt.png`: one row per sweep, band widths left, mean distance right.
pub fn tilt_sweep(sweeps: &[TiltSweep], path: &Path) -> Result<()> {
    let h = 380 * sweeps.len().max(1) as u32;
    render_png(path, (1100, h), |root| {
        for (row, sw) in root
            .split_evenly((sweeps.len().max(1), 1))
            .iter()
            .zip(sweeps)
        {
            let (left, right) = row.split_horizontally(620);
            let width: Vec<(String, Vec<f64>, RGBColor)> = sw
                .joints
                .iter()
                .enumerate()
                .map(|(k, (j, v))| (j.clone(), v.clone(), JOINT_COLOURS[k % JOINT_COLOURS.len()]))
                .collect();
            sweep_panel(
                &left,
                sw,
                &width,
                &format!("{}: q05-q95 band width", sw.title),
                "mean band width over frames, BW",
            )?;
            let dist = vec![("distance".to_string(), sw.distance.clone(), BLACK)];
            sweep_panel(
                &right,
                sw,
                &dist,
                "mean distance to J_act",
                "mean over draws and frames",
            )?;
        }
        Ok(())
    })
}

fn sweep_panel(
    area: &DrawingArea<super::Backend<'_>, plotters::coord::Shift>,
    sw: &TiltSweep,
    series: &[(String, Vec<f64>, RGBColor)],
    caption: &str,
    y_desc: &str,
) -> Result<()> {
    let ys = series.iter().flat_map(|s| s.1.iter()).copied();
    let x_desc = "beta (log scale; 0 = uniform)";
    let (mut c, xs, _) = beta_chart(area, caption, 14, &sw.beta, ys, y_desc, false, x_desc)?;
    for (name, vals, col) in series {
        draw_curve(&mut c, &xs, vals, *col, name)?;
    }
    draw_legend(&mut c, SeriesLabelPosition::UpperRight)?;
    Ok(())
}

/// A chart over β on a log axis (β = 0 one decade below the smallest β > 0,
/// labelled "0") and y from 0 to 1.1 × the largest finite of `ys` (with
/// `log_y`, `ys` are log10 values: their range ± 0.1, labelled 10^y); also
/// each β's x position and the y range.
#[allow(clippy::type_complexity)]
fn beta_chart<'a, DB: DrawingBackend + 'a>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    caption: &str,
    caption_size: u32,
    beta: &[f64],
    ys: impl Iterator<Item = f64>,
    y_desc: &str,
    log_y: bool,
    x_desc: &str,
) -> Result<(
    ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    Vec<f64>,
    (f64, f64),
)> {
    let (min_pos, zero_at) = beta_axis(beta);
    let zero_at = zero_at.floor();
    let xs: Vec<f64> = beta
        .iter()
        .map(|&b| if b > 0.0 { b.log10() } else { zero_at })
        .collect();
    let (x0, x1) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let ys: Vec<f64> = ys.filter(|v| v.is_finite()).collect();
    let (bottom, top) = if log_y {
        let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if lo.is_finite() {
            (lo - 0.1, hi + 0.1)
        } else {
            (-1.0, 1.0)
        }
    } else {
        (0.0, 1.1 * ys.iter().copied().fold(1e-6, f64::max))
    };
    let y_label = move |v: &f64| {
        if log_y {
            sig3(10f64.powf(*v))
        } else {
            sig3(*v)
        }
    };
    // Ticks fall where plotters puts them: β to 3 significant digits, "0"
    // at the uniform target's position, nothing between it and the first
    // β > 0 (no β lies there).
    let label = move |v: &f64| {
        if !min_pos.is_finite() || *v >= zero_at + 0.99 {
            sig3(10f64.powf(*v))
        } else if (*v - zero_at).abs() < 0.05 {
            "0".to_string()
        } else {
            String::new()
        }
    };
    let mut c = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", caption_size))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d((x0 - 0.2)..(x1 + 0.2), bottom..top)
        .map_err(err)?;
    c.configure_mesh()
        .disable_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(&label)
        .y_label_formatter(&y_label)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    Ok((c, xs, (bottom, top)))
}
