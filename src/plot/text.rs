//! Text drawn from cached glyph coverage.
//!
//! plotters' `ab_glyph` path outlines and rasterises every glyph of every
//! label again (about 3000 glyphs for a run's eight plots, most of their
//! rendering time). [`CachedText`] wraps a backend and draws text by the
//! same arithmetic (layout, kerning, integer offsets, the same coverage per
//! pixel and the same blending), with each glyph's coverage rasterised once
//! per thread and size: the pixels are those plotters draws, only sooner.
//! Every other call goes to the wrapped backend unchanged.

use ab_glyph::{Font, FontRef, GlyphId, ScaleFont};
use plotters_backend::{
    text_anchor::{HPos, VPos},
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingBackend, DrawingErrorKind,
};
use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;
use std::sync::OnceLock;

/// The family registered with plotters in [`super::ensure_font`].
pub(crate) const FAMILY: &str = "sans-serif";

/// The bundled font's bytes (the same ones registered with plotters).
pub(crate) const FONT_BYTES: &[u8] = epaint_default_fonts::UBUNTU_LIGHT;

fn font() -> Option<&'static FontRef<'static>> {
    static FONT: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(FONT_BYTES).ok())
        .as_ref()
}

/// Covered pixels (x, y, coverage > 0) relative to a glyph's pixel bounds.
type Coverage = Vec<(i32, i32, f32)>;

/// One glyph at one size: what plotters' ab_glyph path computes per draw.
struct Glyph {
    id: GlyphId,
    advance: f32,
    /// The outline's pixel bounds' top and its covered pixels; `None` for a
    /// glyph without an outline (a space).
    outline: Option<(f32, Coverage)>,
}

type Cache = HashMap<(char, u32), Rc<Glyph>>;

thread_local! {
    // Per thread: plots render in parallel and a glyph is cheap to redo.
    static GLYPHS: RefCell<Cache> = RefCell::new(HashMap::new());
}

fn glyph(cache: &mut Cache, font: &FontRef<'static>, c: char, size: f32) -> Rc<Glyph> {
    cache
        .entry((c, size.to_bits()))
        .or_insert_with(|| {
            let scaled = font.as_scaled(size);
            let id = scaled.glyph_id(c);
            let outline = scaled.outline_glyph(scaled.scaled_glyph(c)).map(|q| {
                let mut px = Vec::new();
                // Zero coverage blends to nothing (the bitmap returns at alpha <= 0).
                q.draw(|x, y, cov| {
                    if cov > 0.0 {
                        px.push((x as i32, y as i32, cov))
                    }
                });
                (q.px_bounds().min.y, px)
            });
            Rc::new(Glyph {
                id,
                advance: scaled.h_advance(id),
                outline,
            })
        })
        .clone()
}

/// The glyphs of `text` at `size` and its layout width in pixels (plotters'
/// `estimate_layout`: advances plus kerning, summed in f32 in text order).
fn layout(font: &FontRef<'static>, size: f64, text: &str) -> (Vec<Rc<Glyph>>, i32) {
    let scaled = font.as_scaled(size as f32);
    GLYPHS.with(|cache| {
        let mut cache = cache.borrow_mut();
        let mut width = 0f32;
        let mut prev: Option<GlyphId> = None;
        let glyphs: Vec<Rc<Glyph>> = text
            .chars()
            .map(|c| {
                let g = glyph(&mut cache, font, c, size as f32);
                width += g.advance;
                if let Some(p) = prev {
                    width += scaled.kern(p, g.id);
                }
                prev = Some(g.id);
                g
            })
            .collect();
        (glyphs, width as i32)
    })
}

/// A backend whose text is drawn from cached glyphs (see the module doc).
pub(crate) struct CachedText<DB>(pub DB);

impl<DB: DrawingBackend> CachedText<DB> {
    fn ours<S: BackendTextStyle>(style: &S) -> Option<&'static FontRef<'static>> {
        (style.family().as_str() == FAMILY).then(font).flatten()
    }
}

impl<DB: DrawingBackend> DrawingBackend for CachedText<DB> {
    type ErrorType = DB::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.0.get_size()
    }
    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        self.0.ensure_prepared()
    }
    fn present(&mut self) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        self.0.present()
    }
    fn draw_pixel(
        &mut self,
        p: BackendCoord,
        c: BackendColor,
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        self.0.draw_pixel(p, c)
    }
    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        self.0.draw_line(from, to, style)
    }
    fn draw_rect<S: BackendStyle>(
        &mut self,
        ul: BackendCoord,
        br: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        self.0.draw_rect(ul, br, style, fill)
    }
    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        self.0.draw_path(path, style)
    }
    fn draw_circle<S: BackendStyle>(
        &mut self,
        centre: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        self.0.draw_circle(centre, radius, style, fill)
    }
    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        self.0.fill_polygon(vert, style)
    }
    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        self.0.blit_bitmap(pos, size, src)
    }

    fn estimate_text_size<S: BackendTextStyle>(
        &self,
        text: &str,
        style: &S,
    ) -> Result<(u32, u32), DrawingErrorKind<DB::ErrorType>> {
        match Self::ours(style) {
            Some(font) => Ok((
                layout(font, style.size(), text).1 as u32,
                (style.size() / 1.24) as i32 as u32,
            )),
            None => self.0.estimate_text_size(text, style),
        }
    }

    /// plotters' `DrawingBackend::draw_text` with its ab_glyph font drawing
    /// inlined, glyphs from the cache.
    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        let Some(font) = Self::ours(style) else {
            return self.0.draw_text(text, style, pos);
        };
        let color = style.color();
        // Invisible ink: every pixel's alpha would be <= 0, which the bitmap skips.
        if color.alpha <= 0.0 {
            return Ok(());
        }
        let size = style.size();
        let (glyphs, width) = layout(font, size, text);
        let height = (size / 1.24) as i32;
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Right => -width,
            HPos::Center => -width / 2,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -height / 2,
            VPos::Bottom => -height,
        };
        let trans = style.transform();
        let (w, h) = self.get_size();
        let scaled = font.as_scaled(size as f32);
        let mut x_shift = 0f32;
        let mut prev: Option<GlyphId> = None;
        for g in &glyphs {
            if let Some(p) = prev {
                x_shift += scaled.kern(p, g.id);
            }
            prev = Some(g.id);
            if let Some((min_y, pixels)) = &g.outline {
                let y_shift = ((size as f32) / 2.0 + min_y) as i32;
                let xs = x_shift as i32;
                for &(x, y, cov) in pixels {
                    let (x, y) = trans.transform(x + xs + dx, y + y_shift + dy);
                    let (x, y) = (pos.0 + x, pos.1 + y);
                    if x >= 0 && x < w as i32 && y >= 0 && y < h as i32 {
                        self.0.draw_pixel((x, y), color.mix(cov as f64))?;
                    }
                }
            }
            x_shift += g.advance;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::prelude::*;
    use plotters::style::text_anchor::{HPos, Pos, VPos};
    use plotters::style::FontTransform;

    /// Draws `texts` on a white bitmap, through the cache or plotters' own
    /// ab_glyph path.
    fn render(cached: bool, texts: &[(&str, f64, Pos, FontTransform, (i32, i32))]) -> Vec<u8> {
        super::super::ensure_font().unwrap();
        let (w, h) = (300u32, 200u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        {
            let bm = BitMapBackend::with_buffer(&mut buf, (w, h));
            let ink = RGBColor(200, 30, 60).mix(0.8);
            let draw = |b: &mut dyn FnMut(&str, &TextStyle, (i32, i32))| {
                for &(s, size, anchor, ref t, at) in texts {
                    let style = TextStyle::from((FAMILY, size).into_font())
                        .transform(t.clone())
                        .pos(anchor)
                        .color(&ink);
                    b(s, &style, at);
                }
            };
            if cached {
                let mut b = CachedText(bm);
                draw(&mut |s, st, at| b.draw_text(s, st, at).unwrap());
                // Layout sizes agree too.
                let mut one = [0u8; 3];
                let plain = BitMapBackend::with_buffer(&mut one, (1, 1));
                for &(s, size, ..) in texts {
                    let st = TextStyle::from((FAMILY, size).into_font());
                    assert_eq!(
                        b.estimate_text_size(s, &st).unwrap(),
                        plain.estimate_text_size(s, &st).unwrap(),
                        "{s} at {size}"
                    );
                }
            } else {
                let mut b = bm;
                draw(&mut |s, st, at| b.draw_text(s, st, at).unwrap());
            }
        }
        buf
    }

    #[test]
    fn cached_glyphs_draw_the_pixels_plotters_draws() {
        let c = Pos::new(HPos::Center, VPos::Center);
        let texts = [
            (
                "AVATAR To Wa 0.123 BW",
                18.0,
                Pos::new(HPos::Left, VPos::Top),
                FontTransform::None,
                (5, 5),
            ),
            (
                "knee_r q05-q95 (N)",
                13.0,
                c,
                FontTransform::Rotate270,
                (20, 100),
            ),
            (
                "time s",
                15.5,
                Pos::new(HPos::Right, VPos::Bottom),
                FontTransform::Rotate90,
                (290, 190),
            ),
            ("gastroc_r  ", 11.0, c, FontTransform::Rotate180, (150, 120)),
            // Overlapping text blends twice; a label half outside is clipped.
            (
                "overlap",
                30.0,
                Pos::new(HPos::Left, VPos::Top),
                FontTransform::None,
                (6, 6),
            ),
            (
                "clipped at the edge",
                24.0,
                Pos::new(HPos::Left, VPos::Top),
                FontTransform::None,
                (200, 185),
            ),
            ("", 12.0, c, FontTransform::None, (10, 10)),
        ];
        let plain = render(false, &texts);
        assert!(plain.iter().any(|&v| v != 255), "plotters drew nothing");
        // Twice: the second run draws from a warm cache.
        for _ in 0..2 {
            assert!(
                render(true, &texts) == plain,
                "cached text differs from plotters'"
            );
        }
    }
}
