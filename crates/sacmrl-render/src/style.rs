//! Colours, font sizes and small pixel-space helpers shared by the path diagram and the charts.

use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{Color, IntoFont, RGBColor, TextStyle};

use crate::font::FONT_FAMILY;

/// Track colours, picked to stay apart from the event colours (red, orange) and the sandy
/// obstacle fill; vessels beyond eight reuse them in order.
pub(crate) const SERIES_COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
];

pub(crate) const WATER_FILL: RGBColor = RGBColor(234, 244, 251);
pub(crate) const WATER_BORDER: RGBColor = RGBColor(40, 90, 140);
pub(crate) const OBSTACLE_FILL: RGBColor = RGBColor(238, 202, 112);
pub(crate) const OBSTACLE_BORDER: RGBColor = RGBColor(165, 125, 45);
pub(crate) const GRID_BOLD: RGBColor = RGBColor(205, 210, 215);
pub(crate) const GRID_LIGHT: RGBColor = RGBColor(232, 235, 238);
pub(crate) const TEXT: RGBColor = RGBColor(25, 25, 25);
pub(crate) const VESSEL_COLLISION: RGBColor = RGBColor(215, 25, 28);
pub(crate) const OBSTACLE_COLLISION: RGBColor = RGBColor(245, 130, 0);
pub(crate) const OUT_OF_AREA: RGBColor = RGBColor(20, 20, 20);
pub(crate) const GOAL_REACHED: RGBColor = RGBColor(0, 140, 60);

pub(crate) fn series_colour(index: usize) -> RGBColor {
    SERIES_COLOURS[index % SERIES_COLOURS.len()]
}

/// Font sizes and strokes are designed at 1000 px and scaled with the image; the floor keeps
/// text legible on small thumbnails.
pub(crate) fn scale_for_width(width_px: u32) -> f64 {
    (f64::from(width_px) / 1000.0).max(0.7)
}

/// Rounds a design-size length (pixels at 1000 px width) to pixels at `scale`, at least 1.
pub(crate) fn px(design_px: f64, scale: f64) -> i32 {
    ((design_px * scale).round() as i32).max(1)
}

pub(crate) fn text_style(size_design_px: f64, scale: f64, colour: RGBColor) -> TextStyle<'static> {
    (FONT_FAMILY, size_design_px * scale)
        .into_font()
        .color(&colour.to_rgba())
}

pub(crate) fn anchored(style: TextStyle<'static>, h: HPos, v: VPos) -> TextStyle<'static> {
    style.pos(Pos::new(h, v))
}

/// Chooses a text anchor so that text placed at a pixel offset `(dx, dy)` from a point extends
/// away from that point instead of back over it.
pub(crate) fn anchor_away(dx: f64, dy: f64) -> (HPos, VPos) {
    let len = dx.hypot(dy).max(f64::EPSILON);
    let (ux, uy) = (dx / len, dy / len);
    let h = if ux > 0.38 {
        HPos::Left
    } else if ux < -0.38 {
        HPos::Right
    } else {
        HPos::Center
    };
    // Pixel y grows downwards: an offset upwards (uy < 0) means the text sits above the point.
    let v = if uy < -0.38 {
        VPos::Bottom
    } else if uy > 0.38 {
        VPos::Top
    } else {
        VPos::Center
    };
    (h, v)
}

/// Formats a tick value without trailing zeros ("2", "2.5", "-0.25"), never "-0".
pub(crate) fn format_number(value: f64, max_decimals: usize) -> String {
    let text = format!("{value:.max_decimals$}");
    let text = if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        text
    };
    if text == "-0" { "0".to_string() } else { text }
}

/// The contents of every `<text>` element of an SVG, trimmed and unescaped enough for tests.
#[cfg(test)]
pub(crate) fn svg_texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|rest| {
            let start = rest.find('>')? + 1;
            let end = rest.find("</text>")?;
            Some(rest[start..end].trim().replace("&amp;", "&"))
        })
        .collect()
}

/// Smallest and largest side of a chart image, in pixels.
pub(crate) const CHART_SIDE_PX: std::ops::RangeInclusive<u32> = 200..=10_000;

/// Checks a chart's size against [`CHART_SIDE_PX`]; `what` names the figure ("line chart").
pub(crate) fn check_chart_size(
    width_what: &'static str,
    height_what: &'static str,
    width_px: u32,
    height_px: u32,
) -> Result<(), crate::RenderError> {
    for (what, value_px) in [(width_what, width_px), (height_what, height_px)] {
        if !CHART_SIDE_PX.contains(&value_px) {
            return Err(crate::RenderError::ImageSize {
                what,
                value_px,
                min_px: *CHART_SIDE_PX.start(),
                max_px: *CHART_SIDE_PX.end(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svg_texts_are_extracted() {
        let svg =
            "<svg><text x=\"1\" dy=\"0.5ex\">\nA &amp; B\n</text><rect/><text>\nC\n</text></svg>";
        assert_eq!(svg_texts(svg), vec!["A & B".to_string(), "C".to_string()]);
    }

    #[test]
    fn numbers_lose_trailing_zeros_and_negative_zero() {
        assert_eq!(format_number(2.0, 3), "2");
        assert_eq!(format_number(2.5, 3), "2.5");
        assert_eq!(format_number(-0.25, 3), "-0.25");
        assert_eq!(format_number(-0.0001, 3), "0");
        assert_eq!(format_number(1500.0, 0), "1500");
    }

    #[test]
    fn anchors_point_away_from_the_offset_direction() {
        // plotters' anchors implement neither PartialEq nor Debug.
        assert!(matches!(anchor_away(10.0, 0.0), (HPos::Left, VPos::Center)));
        assert!(matches!(
            anchor_away(-10.0, -10.0),
            (HPos::Right, VPos::Bottom)
        ));
        assert!(matches!(anchor_away(0.0, 10.0), (HPos::Center, VPos::Top)));
    }
}
