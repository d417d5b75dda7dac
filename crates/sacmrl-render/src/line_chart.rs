//! Line charts in the style of the paper's Fig. 4 (reward per episode for several algorithms),
//! with optional shaded bands, plus the moving-window smoothing those noisy curves need.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::bitmap_text::BitmapBackendWithText;
use crate::error::{RenderError, check_output_dir, draw_error};
use crate::font::ensure_font_registered;
use crate::style::{
    GRID_BOLD, GRID_LIGHT, TEXT, check_chart_size, format_number, px, series_colour, text_style,
};

/// One named curve. `band`, when given, is a shaded region `(x, lo, hi)` drawn under the line
/// in the same colour (e.g. mean ± one standard deviation); its x values must not decrease.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub band: Option<Vec<(f64, f64, f64)>>,
}

/// A chart of one or more series against a shared x axis.
#[derive(Debug, Clone, PartialEq)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

pub fn write_line_chart_png(
    chart: &LineChart,
    path: &Path,
    width_px: u32,
    height_px: u32,
) -> Result<(), RenderError> {
    let ranges = prepare(chart, path, width_px, height_px)?;
    let root = BitmapBackendWithText::new(BitMapBackend::new(path, (width_px, height_px)))?
        .into_drawing_area();
    draw_line_chart(
        &root,
        chart,
        &ranges,
        (width_px, height_px),
        BandFill::PixelColumns,
    )
    .map_err(|e| draw_error(path, e))?;
    root.present().map_err(|e| draw_error(path, e))
}

pub fn write_line_chart_svg(
    chart: &LineChart,
    path: &Path,
    width_px: u32,
    height_px: u32,
) -> Result<(), RenderError> {
    let ranges = prepare(chart, path, width_px, height_px)?;
    let root = SVGBackend::new(path, (width_px, height_px)).into_drawing_area();
    draw_line_chart(
        &root,
        chart,
        &ranges,
        (width_px, height_px),
        BandFill::Polygon,
    )
    .map_err(|e| draw_error(path, e))?;
    root.present().map_err(|e| draw_error(path, e))
}

/// Trailing moving average: point `i` keeps its x and gets the mean y of points
/// `i + 1 - window ..= i` (fewer at the start, so the output has the input's length).
///
/// # Panics
/// If `window` is 0.
pub fn moving_average(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    moving_stats(points, window)
        .into_iter()
        .map(|(x, mean, _)| (x, mean))
        .collect()
}

/// Trailing moving mean ± one (population) standard deviation over the same windows as
/// [`moving_average`], as `(x, lo, hi)` ready for [`Series::band`].
///
/// # Panics
/// If `window` is 0.
pub fn moving_std_band(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64, f64)> {
    moving_stats(points, window)
        .into_iter()
        .map(|(x, mean, std)| (x, mean - std, mean + std))
        .collect()
}

/// `(x, mean, std)` per point over trailing windows, with running sums of values shifted by the
/// first y to keep the variance from cancelling catastrophically on large offsets.
fn moving_stats(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64, f64)> {
    assert!(window > 0, "moving window must hold at least one point");
    let Some(&(_, shift)) = points.first() else {
        return Vec::new();
    };
    let mut sum = 0.0;
    let mut sum_sq = 0.0;
    let mut out = Vec::with_capacity(points.len());
    for (i, &(x, y)) in points.iter().enumerate() {
        let v = y - shift;
        sum += v;
        sum_sq += v * v;
        if i >= window {
            let old = points[i - window].1 - shift;
            sum -= old;
            sum_sq -= old * old;
        }
        let n = (i + 1).min(window) as f64;
        let mean = sum / n;
        let variance = (sum_sq / n - mean * mean).max(0.0);
        out.push((x, mean + shift, variance.sqrt()));
    }
    out
}

/// The band's envelope per pixel column: for each column of `x_px` (which spans
/// `x_min..x_max`) that the band covers, the lowest lo and highest hi over the column's x
/// interval, counting both the band's points inside it and its interpolated edges.
fn band_columns(
    band: &[(f64, f64, f64)],
    x_min: f64,
    x_max: f64,
    x_px: std::ops::Range<i32>,
) -> Vec<(i32, f64, f64)> {
    let (Some(first), Some(last)) = (band.first(), band.last()) else {
        return Vec::new();
    };
    let n_cols = f64::from(x_px.end - x_px.start).max(1.0);
    let col_start = x_px.start;
    let x_of = |col: i32| x_min + f64::from(col - col_start) / n_cols * (x_max - x_min);
    let interpolate = |x: f64| {
        let i = band.partition_point(|p| p.0 < x);
        if i == 0 {
            (first.1, first.2)
        } else if i == band.len() {
            (last.1, last.2)
        } else {
            let (a, b) = (band[i - 1], band[i]);
            let span = b.0 - a.0;
            let t = if span > 0.0 { (x - a.0) / span } else { 1.0 };
            (a.1 + t * (b.1 - a.1), a.2 + t * (b.2 - a.2))
        }
    };
    let mut columns = Vec::new();
    for col in x_px {
        let (xa, xb) = (x_of(col).max(first.0), x_of(col + 1).min(last.0));
        if xa >= xb {
            continue;
        }
        let (lo_a, hi_a) = interpolate(xa);
        let (lo_b, hi_b) = interpolate(xb);
        let (mut lo, mut hi) = (lo_a.min(lo_b), hi_a.max(hi_b));
        let inside_start = band.partition_point(|p| p.0 < xa);
        let inside_end = band.partition_point(|p| p.0 < xb);
        for p in &band[inside_start..inside_end] {
            lo = lo.min(p.1);
            hi = hi.max(p.2);
        }
        columns.push((col, lo, hi));
    }
    columns
}

const FIGURE: &str = "line chart";

#[derive(Debug, Clone, Copy, PartialEq)]
struct Ranges {
    x_min: f64,
    x_max: f64,
    y_min: f64,
    y_max: f64,
}

fn prepare(
    chart: &LineChart,
    path: &Path,
    width_px: u32,
    height_px: u32,
) -> Result<Ranges, RenderError> {
    check_chart_size("line chart width", "line chart height", width_px, height_px)?;
    let ranges = data_ranges(chart)?;
    ensure_font_registered()?;
    check_output_dir(path)?;
    Ok(ranges)
}

fn invalid(reason: String) -> RenderError {
    RenderError::InvalidInput {
        figure: FIGURE,
        reason,
    }
}

/// Axis ranges covering every point and band, with 4 % headroom on y; a flat or single-point
/// extent is widened so the axis still has a span.
fn data_ranges(chart: &LineChart) -> Result<Ranges, RenderError> {
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for s in &chart.series {
        for (i, &(x, y)) in s.points.iter().enumerate() {
            if !(x.is_finite() && y.is_finite()) {
                return Err(invalid(format!(
                    "series `{}` point {i} ({x}, {y}) is not finite",
                    s.name
                )));
            }
            xs.push(x);
            ys.push(y);
        }
        for (i, &(x, lo, hi)) in s.band.iter().flatten().enumerate() {
            if !(x.is_finite() && lo.is_finite() && hi.is_finite()) {
                return Err(invalid(format!(
                    "series `{}` band point {i} ({x}, {lo}, {hi}) is not finite",
                    s.name
                )));
            }
            if lo > hi {
                return Err(invalid(format!(
                    "series `{}` band point {i} has lo {lo} above hi {hi}",
                    s.name
                )));
            }
            if let Some(previous) = i.checked_sub(1).and_then(|j| s.band.as_ref()?.get(j))
                && x < previous.0
            {
                return Err(invalid(format!(
                    "series `{}` band point {i} at x {x} comes before the previous x {}",
                    s.name, previous.0
                )));
            }
            xs.push(x);
            ys.extend([lo, hi]);
        }
    }
    if xs.is_empty() {
        return Err(invalid(format!(
            "chart `{}` has no points in its {} series",
            chart.title,
            chart.series.len()
        )));
    }
    let (x_min, x_max) = widen(min_max(&xs));
    let (y_min, y_max) = widen(min_max(&ys));
    let headroom = 0.04 * (y_max - y_min);
    Ok(Ranges {
        x_min,
        x_max,
        y_min: y_min - headroom,
        y_max: y_max + headroom,
    })
}

fn min_max(values: &[f64]) -> (f64, f64) {
    values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        })
}

fn widen((lo, hi): (f64, f64)) -> (f64, f64) {
    if hi > lo {
        (lo, hi)
    } else {
        let half = (0.5 * lo.abs()).max(0.5);
        (lo - half, hi + half)
    }
}

/// How bands are filled. plotters' bitmap polygon filler paints some pixels of a translucent
/// polygon twice, which streaks a band with thousands of vertices; for PNG the band is instead
/// drawn as one vertical line per pixel column. SVG viewers fill polygons exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BandFill {
    Polygon,
    PixelColumns,
}

const BAND_ALPHA: f64 = 0.18;

fn draw_line_chart<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &LineChart,
    r: &Ranges,
    (width_px, height_px): (u32, u32),
    band_fill: BandFill,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let s = (f64::from(width_px) / 1000.0)
        .min(f64::from(height_px) / 600.0)
        .max(0.7);
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(&c.title, text_style(24.0, s, TEXT))
        .margin(px(18.0, s))
        .x_label_area_size(px(56.0, s))
        .y_label_area_size(px(86.0, s))
        .build_cartesian_2d(r.x_min..r.x_max, r.y_min..r.y_max)?;
    let x_span = r.x_max - r.x_min;
    let y_span = r.y_max - r.y_min;
    // Enough decimals to tell neighbouring ticks apart, none beyond that.
    let decimals = |span: f64| (2.0 - span.log10().floor()).clamp(0.0, 6.0) as usize;
    let (x_decimals, y_decimals) = (decimals(x_span), decimals(y_span));
    let x_tick = |v: &f64| format_number(*v, x_decimals);
    let y_tick = |v: &f64| format_number(*v, y_decimals);
    chart
        .configure_mesh()
        .x_desc(c.x_label.as_str())
        .y_desc(c.y_label.as_str())
        .x_label_formatter(&x_tick)
        .y_label_formatter(&y_tick)
        .x_labels(8)
        .y_labels(8)
        .max_light_lines(4)
        .label_style(text_style(15.0, s, TEXT))
        .axis_desc_style(text_style(17.0, s, TEXT))
        .bold_line_style(GRID_BOLD.stroke_width(1))
        .light_line_style(GRID_LIGHT.stroke_width(1))
        .axis_style(TEXT.stroke_width(1))
        .draw()?;

    for (i, series) in c.series.iter().enumerate() {
        let colour = series_colour(i);
        let Some(band) = series.band.as_deref().filter(|b| b.len() >= 2) else {
            continue;
        };
        match band_fill {
            BandFill::Polygon => {
                let outline: Vec<(f64, f64)> = band
                    .iter()
                    .map(|&(x, lo, _)| (x, lo))
                    .chain(band.iter().rev().map(|&(x, _, hi)| (x, hi)))
                    .collect();
                chart.draw_series(std::iter::once(Polygon::new(
                    outline,
                    colour.mix(BAND_ALPHA).filled(),
                )))?;
            }
            BandFill::PixelColumns => {
                let (x_px, _) = chart.plotting_area().get_pixel_range();
                let columns = band_columns(band, r.x_min, r.x_max, x_px.clone());
                let style = colour.mix(BAND_ALPHA).stroke_width(1);
                for (col, lo, hi) in columns {
                    let top = chart.backend_coord(&(r.x_min, hi)).1;
                    let bottom = chart.backend_coord(&(r.x_min, lo)).1;
                    root.draw(&PathElement::new(vec![(col, top), (col, bottom)], style))?;
                }
            }
        }
    }
    for (i, series) in c.series.iter().enumerate() {
        let colour = series_colour(i);
        let style = colour.stroke_width(px(2.2, s) as u32);
        let legend_len = px(26.0, s);
        chart
            .draw_series(LineSeries::new(series.points.iter().copied(), style))?
            .label(series.name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + legend_len, y)], style));
    }
    if c.series.iter().any(|s| !s.name.is_empty()) {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .margin(px(10.0, s))
            .legend_area_size(px(34.0, s))
            .label_font(text_style(15.0, s, TEXT))
            .background_style(WHITE.mix(0.88))
            .border_style(GRID_BOLD)
            .draw()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_close(actual: f64, expected: f64, tolerance: f64) {
        assert!(
            (actual - expected).abs() <= tolerance,
            "{actual} is not within {tolerance} of {expected}"
        );
    }

    #[test]
    fn moving_average_uses_trailing_windows_with_a_short_start() {
        let points = [(0.0, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 10.0)];
        let smoothed = moving_average(&points, 3);
        let expected = [1.0, 1.5, 2.0, 3.0, 17.0 / 3.0];
        assert_eq!(smoothed.len(), points.len());
        for ((x, y), ((x0, _), e)) in smoothed.iter().zip(points.iter().zip(expected)) {
            assert_eq!(x, x0);
            assert_close(*y, e, 1e-12);
        }
        assert!(moving_average(&[], 4).is_empty());
    }

    #[test]
    fn std_band_is_mean_plus_minus_population_std() {
        // Window [2, 3, 4]: mean 3, population variance (1 + 0 + 1) / 3.
        let points = [(0.0, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 4.0)];
        let band = moving_std_band(&points, 3);
        let (x, lo, hi) = band[3];
        assert_eq!(x, 3.0);
        let std = (2.0_f64 / 3.0).sqrt();
        assert_close(lo, 3.0 - std, 1e-12);
        assert_close(hi, 3.0 + std, 1e-12);
        // A single point has no spread.
        assert_eq!(band[0], (0.0, 1.0, 1.0));
    }

    #[test]
    fn std_band_survives_large_offsets() {
        let points: Vec<(f64, f64)> = (0..100)
            .map(|i| (f64::from(i), 1e9 + f64::from(i % 2)))
            .collect();
        let (_, lo, hi) = moving_std_band(&points, 10)[99];
        assert_close(hi - lo, 1.0, 1e-6);
    }

    fn reward_chart() -> LineChart {
        let noisy: Vec<(f64, f64)> = (0..200)
            .map(|i| {
                let x = f64::from(i);
                (x, -200.0 + 1.5 * x + 30.0 * (x * 0.7).sin())
            })
            .collect();
        LineChart {
            title: "Meta-training reward".to_string(),
            x_label: "Episode".to_string(),
            y_label: "Average cumulative reward".to_string(),
            series: vec![
                Series {
                    name: "SACMRL".to_string(),
                    points: moving_average(&noisy, 20),
                    band: Some(moving_std_band(&noisy, 20)),
                },
                Series {
                    name: "TRPO".to_string(),
                    points: noisy.iter().map(|&(x, y)| (x, 0.6 * y - 40.0)).collect(),
                    band: None,
                },
            ],
        }
    }

    #[test]
    fn png_has_requested_size_and_shows_the_first_series_colour() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("chart.png");
        write_line_chart_png(&reward_chart(), &path, 900, 500).unwrap();
        let image = image::open(&path).unwrap().to_rgb8();
        assert_eq!((image.width(), image.height()), (900, 500));
        let RGBColor(r, g, b) = series_colour(0);
        let n_line_pixels = image.pixels().filter(|p| p.0 == [r, g, b]).count();
        assert!(
            n_line_pixels > 200,
            "only {n_line_pixels} pixels of the first series"
        );
    }

    #[test]
    fn svg_names_title_axes_and_series() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("chart.svg");
        write_line_chart_svg(&reward_chart(), &path, 900, 500).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        let texts = crate::style::svg_texts(&svg);
        for text in [
            "Meta-training reward",
            "Episode",
            "Average cumulative reward",
            "SACMRL",
            "TRPO",
        ] {
            assert!(
                texts.iter().any(|t| t == text),
                "svg lacks {text}: {texts:?}"
            );
        }
    }

    #[test]
    fn bad_data_is_rejected_naming_the_series() {
        let mut chart = reward_chart();
        chart.series[1].points[7].1 = f64::INFINITY;
        let message = data_ranges(&chart).unwrap_err().to_string();
        assert!(
            message.contains("TRPO") && message.contains("point 7"),
            "{message}"
        );

        let mut chart = reward_chart();
        if let Some(band) = chart.series[0].band.as_mut() {
            band.swap(3, 4);
        }
        let message = data_ranges(&chart).unwrap_err().to_string();
        assert!(
            message.contains("SACMRL") && message.contains("band point 4"),
            "{message}"
        );

        let empty = LineChart {
            series: Vec::new(),
            ..reward_chart()
        };
        assert!(data_ranges(&empty).is_err());
    }

    #[test]
    fn band_columns_cover_the_envelope_inside_each_column() {
        // 4 columns over x 0..4; the band spans x 0..3 and spikes at x = 1.5.
        let band = [
            (0.0, 0.0, 1.0),
            (1.0, 0.0, 1.0),
            (1.5, -2.0, 5.0),
            (2.0, 0.0, 1.0),
            (3.0, 0.0, 1.0),
        ];
        let columns = band_columns(&band, 0.0, 4.0, 10..14);
        assert_eq!(
            columns,
            vec![(10, 0.0, 1.0), (11, -2.0, 5.0), (12, 0.0, 1.0)]
        );
    }

    #[test]
    fn flat_single_point_ranges_are_widened() {
        let chart = LineChart {
            series: vec![Series {
                name: "one".to_string(),
                points: vec![(3.0, 10.0)],
                band: None,
            }],
            ..reward_chart()
        };
        let r = data_ranges(&chart).unwrap();
        assert_close(r.x_min, 1.5, 1e-12);
        assert_close(r.x_max, 4.5, 1e-12);
        // y widened to 5..15, then 4 % of the 10 span added on each side.
        assert_close(r.y_min, 4.6, 1e-12);
        assert_close(r.y_max, 15.4, 1e-12);
    }
}
