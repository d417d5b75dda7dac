//! A bitmap backend that rasterises text itself, because plotters 0.3.7's `ab_glyph` text
//! drawing drops each glyph's left side bearing and so spaces letters unevenly ("ob stacle").
//!
//! Everything but text is handed to plotters' `BitMapBackend` unchanged. Text is laid out with
//! the same font and the same scale convention as plotters (`PxScale` = the style's size), so
//! sizes and measured widths stay consistent with the SVG output and with plotters' layout.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};
use plotters::prelude::BitMapBackend;
use plotters::style::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingBackend, DrawingErrorKind,
};

use crate::error::{FontLoadError, RenderError};
use crate::font::loaded_font;

type BitmapError = <BitMapBackend<'static> as DrawingBackend>::ErrorType;

/// `BitMapBackend` with correctly spaced text.
pub(crate) struct BitmapBackendWithText<'a> {
    inner: BitMapBackend<'a>,
    font: FontRef<'static>,
}

impl<'a> BitmapBackendWithText<'a> {
    pub(crate) fn new(inner: BitMapBackend<'a>) -> Result<Self, RenderError> {
        let loaded = loaded_font()?;
        let font = FontRef::try_from_slice(loaded.bytes).map_err(|_| FontLoadError::Invalid {
            path: loaded.path.to_path_buf(),
        })?;
        Ok(Self { inner, font })
    }
}

/// Pen positions of a single line of text: each glyph placed at its advance plus kerning, with
/// the baseline at `ascent` so that y = 0 is the top of the line box.
struct LineLayout {
    glyphs: Vec<ab_glyph::Glyph>,
    width_px: f32,
    height_px: f32,
}

fn layout_line(font: &FontRef<'static>, size_px: f64, text: &str) -> LineLayout {
    let scaled = font.as_scaled(PxScale::from(size_px as f32));
    let mut x = 0.0f32;
    let mut previous = None;
    let mut glyphs = Vec::with_capacity(text.len());
    for c in text.chars() {
        let id = scaled.glyph_id(c);
        if let Some(previous) = previous {
            x += scaled.kern(previous, id);
        }
        glyphs.push(id.with_scale_and_position(scaled.scale(), point(x, scaled.ascent())));
        x += scaled.h_advance(id);
        previous = Some(id);
    }
    LineLayout {
        glyphs,
        width_px: x,
        height_px: scaled.ascent() - scaled.descent(),
    }
}

impl DrawingBackend for BitmapBackendWithText<'_> {
    type ErrorType = BitmapError;

    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.present()
    }

    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_pixel(point, color)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_rect(upper_left, bottom_right, style, fill)
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_path(path, style)
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_circle(center, radius, style, fill)
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.fill_polygon(vert, style)
    }

    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.blit_bitmap(pos, size, src)
    }

    fn estimate_text_size<TStyle: BackendTextStyle>(
        &self,
        text: &str,
        style: &TStyle,
    ) -> Result<(u32, u32), DrawingErrorKind<Self::ErrorType>> {
        let line = layout_line(&self.font, style.size(), text);
        Ok((line.width_px.ceil() as u32, line.height_px.ceil() as u32))
    }

    fn draw_text<TStyle: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &TStyle,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        let colour = style.color();
        if colour.alpha == 0.0 {
            return Ok(());
        }
        let line = layout_line(&self.font, style.size(), text);
        let anchor = style.anchor();
        let dx = match anchor.h_pos {
            HPos::Left => 0.0,
            HPos::Center => -0.5 * line.width_px,
            HPos::Right => -line.width_px,
        };
        let dy = match anchor.v_pos {
            VPos::Top => 0.0,
            VPos::Center => -0.5 * line.height_px,
            VPos::Bottom => -line.height_px,
        };
        let transform = style.transform();
        let (width, height) = self.inner.get_size();
        let mut pixels = Vec::new();
        for glyph in line.glyphs {
            let Some(outline) = self.font.outline_glyph(glyph) else {
                continue; // a space or a glyph without ink
            };
            let bounds = outline.px_bounds();
            // Round the glyph's origin once, not each pixel: rounding pixels separately leaves
            // an empty row or column where coordinates cross zero (round(-0.5) = -1).
            let x0 = (bounds.min.x + dx).round() as i32;
            let y0 = (bounds.min.y + dy).round() as i32;
            outline.draw(|gx, gy, coverage| {
                pixels.push((x0 + gx as i32, y0 + gy as i32, coverage));
            });
        }
        for (x, y, coverage) in pixels {
            let (x, y) = transform.transform(x, y);
            let (x, y) = (pos.0 + x, pos.1 + y);
            if coverage <= 0.0 || x < 0 || y < 0 || x >= width as i32 || y >= height as i32 {
                continue;
            }
            self.inner.draw_pixel(
                (x, y),
                BackendColor {
                    alpha: colour.alpha * f64::from(coverage.min(1.0)),
                    rgb: colour.rgb,
                },
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::prelude::*;
    use plotters::style::text_anchor::Pos;

    use crate::font::FONT_FAMILY;

    /// Columns (x) that hold any ink in rows `0..height`.
    fn ink_columns(buffer: &[u8], width: u32, height: u32) -> Vec<bool> {
        (0..width)
            .map(|x| {
                (0..height).any(|y| {
                    let i = ((y * width + x) * 3) as usize;
                    buffer[i] < 200
                })
            })
            .collect()
    }

    #[test]
    fn vertically_centred_text_has_no_empty_row() {
        // The stem of an "I" is solid ink from top to bottom; an empty row inside it means a
        // rounding seam. Odd sizes put the line centre on a half pixel, where the seam showed.
        for size_px in [13.0, 15.0, 17.0, 41.0] {
            let (width, height) = (80u32, 80u32);
            let mut buffer = vec![255u8; (width * height * 3) as usize];
            {
                let backend = BitmapBackendWithText::new(BitMapBackend::with_buffer(
                    &mut buffer,
                    (width, height),
                ))
                .unwrap();
                let root = backend.into_drawing_area();
                let style = (FONT_FAMILY, size_px)
                    .into_font()
                    .color(&BLACK)
                    .pos(Pos::new(HPos::Center, VPos::Center));
                root.draw(&Text::new("I", (40, 40), style)).unwrap();
                root.present().unwrap();
            }
            let dark = |x: u32, y: u32| buffer[((y * width + x) * 3) as usize] < 128;
            let stem_x = (0..width)
                .max_by_key(|&x| (0..height).filter(|&y| dark(x, y)).count())
                .unwrap();
            let rows: Vec<u32> = (0..height).filter(|&y| dark(stem_x, y)).collect();
            let (top, bottom) = (rows[0], *rows.last().unwrap());
            assert!(
                bottom - top > 5,
                "size {size_px}: stem only {top}..{bottom}"
            );
            assert_eq!(
                rows.len() as u32,
                bottom - top + 1,
                "size {size_px}: gap in the stem rows {rows:?}"
            );
        }
    }

    #[test]
    fn second_glyph_starts_at_advance_plus_its_side_bearing() {
        let loaded = loaded_font().unwrap();
        let font = FontRef::try_from_slice(loaded.bytes).unwrap();
        let size_px = 60.0;
        let (width, height) = (200u32, 100u32);
        let mut buffer = vec![255u8; (width * height * 3) as usize];
        {
            let backend = BitmapBackendWithText::new(BitMapBackend::with_buffer(
                &mut buffer,
                (width, height),
            ))
            .unwrap();
            let root = backend.into_drawing_area();
            let style = (FONT_FAMILY, size_px)
                .into_font()
                .color(&BLACK)
                .pos(Pos::new(HPos::Left, VPos::Top));
            root.draw(&Text::new("ob", (20, 10), style)).unwrap();
            root.present().unwrap();
        }
        let scaled = font.as_scaled(PxScale::from(size_px as f32));
        let o = scaled.glyph_id('o');
        let b = scaled.glyph_id('b');
        let expected_b_start =
            20.0 + scaled.h_advance(o) + scaled.kern(o, b) + scaled.h_side_bearing(b);

        let ink = ink_columns(&buffer, width, height);
        let o_start = ink.iter().position(|&c| c).unwrap();
        let o_end = o_start + ink[o_start..].iter().position(|&c| !c).unwrap();
        let b_start = o_end + ink[o_end..].iter().position(|&c| c).unwrap();
        assert!(
            (b_start as f32 - expected_b_start).abs() <= 1.5,
            "'b' ink starts at column {b_start}, expected {expected_b_start:.1}"
        );
        let expected_o_start = 20.0 + scaled.h_side_bearing(o);
        assert!(
            (o_start as f32 - expected_o_start).abs() <= 1.5,
            "'o' ink starts at column {o_start}, expected {expected_o_start:.1}"
        );
    }
}
