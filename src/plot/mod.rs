//! PNG plots of the reduced tables in the manner of the thesis figures:
//! range-ratio heatmap (Fig 3.1 style), distance histogram over the gait
//! cycle (Fig 3.2), and the sampled joint-force band with the measured force
//! and J_act / J_met (Fig 5.3). The x axis is frame time in s (gait events are
//! not known here).
//!
//! Pure Rust: plotters' bitmap backend and `ab_glyph` text (glyphs cached
//! per thread, `text.rs`) with the bundled Ubuntu Light font from
//! `epaint_default_fonts` (no fontconfig/freetype).
//! Files are written to a temporary name and renamed.

mod band;
mod calibration;
mod convergence;
mod heatmap;
mod lines;
mod text;

pub use band::joint_force_band;
pub use calibration::{calibration_curve, tilt_sweep, CalibrationCurve, TiltSweep};
pub use convergence::{
    band_convergence, band_widths, curve, range_ratio_convergence, settled_at, study_convergence,
    Curve, StudyPanel,
};
pub use heatmap::{distance_heatmap, range_ratio_heatmap};
pub use lines::force_trajectories;

use crate::err;
use crate::error::Result;
use crate::reducers::write::{joint_file_name, ManifestEntry, RatioRef};
use crate::reducers::Tables;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// Registers the bundled font as "sans-serif" (once per process).
/// A plotters error as an error of ours (plotters' errors are generic over
/// the backend, so they are formatted, not wrapped).
pub(crate) fn err<E: std::fmt::Debug>(e: E) -> crate::error::Error {
    err!("plot: {e:?}")
}

pub(crate) fn ensure_font() -> Result<()> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font(text::FAMILY, FontStyle::Normal, text::FONT_BYTES).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(err!("bundled font could not be parsed"))
    }
}

/// The plots' legend box at `pos`.
pub(crate) fn draw_legend<'a, DB, CT>(
    c: &mut ChartContext<'a, DB, CT>,
    pos: SeriesLabelPosition,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    CT: plotters::coord::CoordTranslate,
{
    c.configure_series_labels()
        .position(pos)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(err)
}

/// Viridis (matplotlib), `v` clamped to [0, 1]; 9 stops, linear in between.
pub(crate) fn viridis(v: f64) -> RGBColor {
    const STOPS: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (71, 44, 122),
        (59, 81, 139),
        (44, 113, 142),
        (33, 144, 141),
        (39, 173, 129),
        (92, 200, 99),
        (170, 220, 50),
        (253, 231, 37),
    ];
    let v = if v.is_finite() {
        v.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = v * (STOPS.len() - 1) as f64;
    let k = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - k as f64;
    let lerp = |a: u8, b: u8| (a as f64 + f * (b as f64 - a as f64)).round() as u8;
    let (a, b) = (STOPS[k], STOPS[k + 1]);
    RGBColor(lerp(a.0, b.0), lerp(a.1, b.1), lerp(a.2, b.2))
}

/// Cell edges along time: midpoints between neighbouring frame times, the
/// ends half a gap out (±5 ms for a single frame).
pub(crate) fn time_edges(times: &[f64]) -> Vec<(f64, f64)> {
    let n = times.len();
    (0..n)
        .map(|k| {
            let left_gap = if k > 0 {
                times[k] - times[k - 1]
            } else if n > 1 {
                times[1] - times[0]
            } else {
                0.01
            };
            let right_gap = if k + 1 < n {
                times[k + 1] - times[k]
            } else {
                left_gap
            };
            (times[k] - left_gap / 2.0, times[k] + right_gap / 2.0)
        })
        .collect()
}

/// Size of a plot over the frames (time on x): `full` wide from about 20
/// frames on; fewer frames get 40 pixels each (at least 4 frames' worth, so
/// long muscle names still leave a time axis) beside the `fixed` parts
/// (labels, colour bar, margins), at least 480, so that a small run does
/// not stretch a few columns over the full width (and draws and encodes
/// fewer pixels: plots were about half of a one-frame run's fixed cost).
/// Returns the width and the number of time labels (plotters' default 11
/// at full width, one per 80 pixels of the time axis when narrower).
pub(crate) fn time_plot_width(frames: usize, fixed: u32, full: u32) -> (u32, usize) {
    const PX_PER_FRAME: u32 = 40;
    const MIN_W: u32 = 480;
    let frames = u32::try_from(frames).unwrap_or(u32::MAX).max(4);
    let w = fixed
        .saturating_add(PX_PER_FRAME.saturating_mul(frames))
        .clamp(MIN_W.min(full), full);
    let labels = if w == full {
        11
    } else {
        (w.saturating_sub(fixed) / 80).max(2) as usize
    };
    (w, labels)
}

/// x range covering all cells.
pub(crate) fn time_range(times: &[f64]) -> (f64, f64) {
    let e = time_edges(times);
    match (e.first(), e.last()) {
        (Some(a), Some(b)) => (a.0, b.1),
        _ => (0.0, 1.0),
    }
}

/// Draws a vertical colour bar for `0..=vmax` labelled `desc` in `area`.
pub(crate) fn colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    vmax: f64,
    desc: &str,
    top: u32,
    bottom: u32,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let vmax = if vmax > 0.0 { vmax } else { 1.0 };
    let mut c = ChartBuilder::on(area)
        .margin_top(top)
        .margin_bottom(bottom)
        .margin_right(8)
        .y_label_area_size(44)
        .build_cartesian_2d(0.0..1.0, 0.0..vmax)
        .map_err(|e| err!("colour bar: {e:?}"))?;
    c.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(6)
        .y_label_formatter(&|v: &f64| {
            if vmax >= 10.0 {
                format!("{v:.0}")
            } else {
                format!("{v:.1}")
            }
        })
        .y_desc(desc)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| err!("colour bar: {e:?}"))?;
    let n = 64;
    c.draw_series((0..n).map(|k| {
        let (a, b) = (k as f64 / n as f64, (k + 1) as f64 / n as f64);
        Rectangle::new(
            [(0.0, a * vmax), (1.0, b * vmax)],
            viridis((a + b) / 2.0).filled(),
        )
    }))
    .map_err(|e| err!("colour bar: {e:?}"))?;
    Ok(())
}

/// The backend every plot draws on: a bitmap with cached glyphs.
pub(crate) type Backend<'a> = text::CachedText<BitMapBackend<'a>>;

/// Renders with `draw` into an RGB buffer and writes it to `path` as a PNG
/// (fast deflate with the Sub filter, or zlib when that comes out large;
/// atomically).
pub(crate) fn render_png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<Backend<'_>, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    use image::codecs::png::{CompressionType, FilterType};
    ensure_font()?;
    let (w, h) = size;
    // White from the start: the same pixels as a fill, one pass fewer.
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = text::CachedText(BitMapBackend::with_buffer(&mut rgb, size)).into_drawing_area();
        draw(&root)?;
        root.present().map_err(|e| err!("{e:?}"))?;
    }
    // Encoding was most of a small run's fixed cost: on a one-frame run's
    // eight plots fast deflate (fdeflate) with the Sub filter took 3.5 ms,
    // zlib level 6 with adaptive filters 61 ms, for files 2.5x larger (40-80
    // KB). Large many-coloured plots (heatmaps of 100 frames) come out 4x
    // larger that way, so a file above FAST_PNG_MAX_BYTES is encoded again
    // at level 6.
    let png = encode_png(&rgb, size, CompressionType::Fast, FilterType::Sub, path)?;
    let png = if png.len() > FAST_PNG_MAX_BYTES {
        encode_png(
            &rgb,
            size,
            CompressionType::Default,
            FilterType::Adaptive,
            path,
        )?
    } else {
        png
    };
    crate::output::write_atomic(path, &png)
}

/// Largest PNG kept from the fast encoder (see [`render_png`]).
const FAST_PNG_MAX_BYTES: usize = 128 * 1024;

fn encode_png(
    rgb: &[u8],
    (w, h): (u32, u32),
    compression: image::codecs::png::CompressionType,
    filter: image::codecs::png::FilterType,
    path: &Path,
) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(&mut png, compression, filter)
        .write_image(rgb, w, h, image::ColorType::Rgb8)
        .map_err(|e| err!("encoding {}: {e}", path.display()))?;
    Ok(png)
}

/// Writes every plot for `t` into `dir`; returns their manifest lines (pass
/// them to [`crate::reducers::write::write_dir`]). The plots are rendered
/// in parallel on the rayon pool (each is independent; the bytes do not
/// depend on the order).
pub fn write_plots(t: &Tables, dir: &Path) -> Result<Vec<ManifestEntry>> {
    use rayon::prelude::*;
    type Render<'a> = Box<dyn Fn(&Path) -> Result<()> + Send + Sync + 'a>;
    std::fs::create_dir_all(dir).map_err(|e| err!("creating {}: {e}", dir.display()))?;
    ensure_font()?;
    // The plots over time show every run frame, unsampled ones as marked gaps.
    let full = with_unsampled_frames(t);
    let tt = full.as_ref().unwrap_or(t);
    fn plot<'a>(
        file: String,
        description: String,
        units: &str,
        render: Render<'a>,
    ) -> (ManifestEntry, Render<'a>) {
        let entry = ManifestEntry {
            file,
            description,
            units: units.into(),
        };
        (entry, render)
    }
    let mut plots = vec![
        plot(
            "range_ratio_lp.png".into(),
            "heatmap of r_i vs the LP range (Eq 3.4): time x muscle".into(),
            "time s; colour = ratio 0..1",
            Box::new(|p| range_ratio_heatmap(tt, RatioRef::Lp, p)),
        ),
        plot(
            "range_ratio_box.png".into(),
            "heatmap of r_i vs the allowed box (Eq 5.7): time x muscle".into(),
            "time s; colour = ratio 0..1",
            Box::new(|p| range_ratio_heatmap(tt, RatioRef::Box, p)),
        ),
        plot(
            "distance_hist.png".into(),
            "histogram of ||a_k - a_act||_2 (Eq 3.5) per frame: time x distance".into(),
            "time s; distance in activation units; colour = draws per bin",
            Box::new(|p| distance_heatmap(tt, p)),
        ),
    ];
    if t.checkpoints.len() >= 2 {
        plots.push(plot(
            "range_ratio_convergence.png".into(),
            format!(
                "r_i vs the LP range against the checkpoint N, mean over frames: the {} slowest muscles (largest change at the last checkpoint) in colour, a dot where each settled (no later change above {}), the others grey",
                convergence::SLOWEST,
                t.convergence_threshold
            ),
            "N draws per frame (log); r_i dimensionless",
            Box::new(|p| range_ratio_convergence(t, p)),
        ));
        if !t.joint_names().is_empty() {
            plots.push(plot(
                "joint_force_band_convergence.png".into(),
                "width of the sampled ||F_j|| band against the checkpoint N, mean over frames: q05-q95 (thick) and min-max (thin) per joint".into(),
                "N draws per frame (log); width in body weights",
                Box::new(|p| band_convergence(t, p)),
            ));
        }
    }
    for j in t.joint_names() {
        let file = joint_file_name(&j).replace(".csv", ".png");
        let description = format!("sampled ||F_{j}|| band per frame (colour = draws per bin) with the {} force, J_act and J_met", t.reference_label);
        plots.push(plot(
            file,
            description,
            "time s; force in body weights",
            Box::new(move |p| joint_force_band(tt, &j, p)),
        ));
    }
    plots
        .par_iter()
        .map(|(e, render)| render(&dir.join(&e.file)))
        .collect::<Result<Vec<()>>>()?;
    Ok(plots.into_iter().map(|(e, _)| e).collect())
}

#[cfg(test)]
mod width_tests {
    /// However wide the labels, a narrowed plot keeps a time axis of at
    /// least 4 frames' width (160 px) unless the full width cannot hold it,
    /// and never exceeds the full width.
    #[test]
    fn narrowed_plots_keep_a_time_axis() {
        for fixed in [0u32, 166, 207, 410, 700, 880, 2000] {
            for frames in [0usize, 1, 3, 10, 19, 1000] {
                let (w, labels) = super::time_plot_width(frames, fixed, 900);
                assert!((480..=900).contains(&w), "{fixed} {frames}: {w}");
                assert!(
                    w >= fixed.saturating_add(160).min(900),
                    "{fixed} {frames}: {w}"
                );
                assert!(labels >= 2, "{fixed} {frames}");
            }
        }
        assert_eq!(super::time_plot_width(1000, 207, 900), (900, 11));
    }
}

/// `t` with a draw-less summary for every run frame that has none (so the
/// time plots mark it); None when every run frame has a summary.
fn with_unsampled_frames(t: &Tables) -> Option<Tables> {
    let first = t.frames.first()?;
    if !t.fills_missing() || t.run_frames.len() == t.frames.len() {
        return None;
    }
    let m = t.muscle_names.len();
    let frames = t
        .rows()
        .into_iter()
        .map(|r| match r.summary {
            Some(f) => f.clone(),
            None => crate::reducers::FrameSummary {
                frame_idx: r.frame_idx,
                time_s: r.time_s,
                body_weight_n: first.body_weight_n,
                n_draws: 0,
                sampled_min: vec![f64::NAN; m],
                sampled_max: vec![f64::NAN; m],
                ratio_lp: vec![f64::NAN; m],
                ratio_box: vec![f64::NAN; m],
                distance: crate::reducers::Histogram::new(
                    first.distance.max(),
                    first.distance.counts().len(),
                ),
                mean_distance: f64::NAN,
                joints: Vec::new(),
                met: None,
                convergence: Vec::new(),
            },
        })
        .collect();
    Some(Tables {
        frames,
        ..t.clone()
    })
}

/// Unsampled frames (no draws) on a time axis: a pale strip over the
/// frame's span and a red cross at the bottom, so they show as a gap with a
/// mark, never as missing time.
pub(crate) const UNSAMPLED_FILL: RGBColor = RGBColor(238, 238, 238);
pub(crate) const UNSAMPLED_MARK: RGBColor = RGBColor(200, 30, 30);

/// Per frame of `t`: true when it has no draws.
pub(crate) fn unsampled(t: &crate::reducers::Tables) -> Vec<bool> {
    t.frames.iter().map(|f| f.n_draws == 0).collect()
}

/// `caption`, with the count of unsampled frames when there are any.
pub(crate) fn caption_with_unsampled(caption: &str, flags: &[bool]) -> String {
    let k = flags.iter().filter(|&&u| u).count();
    if k == 0 {
        caption.to_string()
    } else {
        format!("{caption} [{k} of {} frames not sampled: x]", flags.len())
    }
}

/// Draws the strips and crosses of the unsampled frames between `y0` and `y1`.
pub(crate) fn draw_unsampled<'a, DB>(
    c: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    edges: &[(f64, f64)],
    flags: &[bool],
    (y0, y1): (f64, f64),
) -> Result<()>
where
    DB: DrawingBackend + 'a,
{
    let spans: Vec<(f64, f64)> = edges
        .iter()
        .zip(flags)
        .filter(|(_, &u)| u)
        .map(|(&e, _)| e)
        .collect();
    if spans.is_empty() {
        return Ok(());
    }
    c.draw_series(
        spans
            .iter()
            .map(|&(a, b)| Rectangle::new([(a, y0), (b, y1)], UNSAMPLED_FILL.filled())),
    )
    .map_err(err)?;
    let y_mark = y0 + 0.03 * (y1 - y0);
    c.draw_series(
        spans
            .iter()
            .map(|&(a, b)| Cross::new(((a + b) / 2.0, y_mark), 5, UNSAMPLED_MARK.stroke_width(2))),
    )
    .map_err(err)?;
    Ok(())
}

/// A legend in its own strip `area` (outside the data): entries in a row,
/// each a swatch (`line` true: a line, else a filled square) and its label.
pub(crate) fn legend_row<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    x0: i32,
    entries: &[(String, RGBColor, bool)],
) -> Result<()> {
    let font: TextStyle = ("sans-serif", 12).into_font().color(&BLACK);
    let (_, h) = area.dim_in_pixel();
    let y = h as i32 / 2;
    let mut x = x0;
    for (label, col, line) in entries {
        if *line {
            area.draw(&PathElement::new(
                vec![(x, y), (x + 18, y)],
                col.stroke_width(2),
            ))
            .map_err(err)?;
        } else {
            area.draw(&Rectangle::new(
                [(x + 3, y - 6), (x + 15, y + 6)],
                col.filled(),
            ))
            .map_err(err)?;
        }
        let tw = area.estimate_text_size(label, &font).map_err(err)?.0 as i32;
        area.draw(&Text::new(label.clone(), (x + 24, y - 7), font.clone()))
            .map_err(err)?;
        x += 24 + tw + 18;
    }
    Ok(())
}
