//! Grouped bar charts with error bars, in the style of the paper's Figs. 6 and 8 (collision
//! counts per algorithm): one group per category on the x axis, one bar per series in each
//! group, each bar with an optional interval (e.g. a 95% confidence interval over seeds).

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::bitmap_text::BitmapBackendWithText;
use crate::error::{RenderError, check_output_dir, draw_error};
use crate::font::ensure_font_registered;
use crate::style::{
    GRID_BOLD, GRID_LIGHT, TEXT, check_chart_size, format_number, px, series_colour, text_style,
};

/// One bar: its height and, optionally, the interval `(lo, hi)` drawn over it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bar {
    pub value: f64,
    pub interval: Option<(f64, f64)>,
}

/// One series: a bar in every group (`bars[g]` for `groups[g]`; `None` leaves a gap).
#[derive(Debug, Clone, PartialEq)]
pub struct BarSeries {
    pub name: String,
    pub bars: Vec<Option<Bar>>,
}

/// A grouped bar chart; bars start at 0.
#[derive(Debug, Clone, PartialEq)]
pub struct BarChart {
    pub title: String,
    pub y_label: String,
    /// The category of each group, left to right.
    pub groups: Vec<String>,
    pub series: Vec<BarSeries>,
}

const FIGURE: &str = "bar chart";

pub fn write_bar_chart_png(
    chart: &BarChart,
    path: &Path,
    width_px: u32,
    height_px: u32,
) -> Result<(), RenderError> {
    let y_max = prepare(chart, path, width_px, height_px)?;
    let root = BitmapBackendWithText::new(BitMapBackend::new(path, (width_px, height_px)))?
        .into_drawing_area();
    draw(&root, chart, y_max, (width_px, height_px)).map_err(|e| draw_error(path, e))?;
    root.present().map_err(|e| draw_error(path, e))
}

pub fn write_bar_chart_svg(
    chart: &BarChart,
    path: &Path,
    width_px: u32,
    height_px: u32,
) -> Result<(), RenderError> {
    let y_max = prepare(chart, path, width_px, height_px)?;
    let root = SVGBackend::new(path, (width_px, height_px)).into_drawing_area();
    draw(&root, chart, y_max, (width_px, height_px)).map_err(|e| draw_error(path, e))?;
    root.present().map_err(|e| draw_error(path, e))
}

fn invalid(reason: String) -> RenderError {
    RenderError::InvalidInput {
        figure: FIGURE,
        reason,
    }
}

/// Checks sizes and data; the top of the y axis (the highest bar or interval, with 8%
/// headroom; 1 when everything is 0).
fn prepare(
    chart: &BarChart,
    path: &Path,
    width_px: u32,
    height_px: u32,
) -> Result<f64, RenderError> {
    check_chart_size("bar chart width", "bar chart height", width_px, height_px)?;
    let y_max = data_max(chart)?;
    ensure_font_registered()?;
    check_output_dir(path)?;
    Ok(y_max)
}

fn data_max(chart: &BarChart) -> Result<f64, RenderError> {
    if chart.groups.is_empty() || chart.series.is_empty() {
        return Err(invalid(format!(
            "chart `{}` has no groups or no series",
            chart.title
        )));
    }
    let mut top: f64 = 0.0;
    for s in &chart.series {
        if s.bars.len() != chart.groups.len() {
            return Err(invalid(format!(
                "series `{}` has {} bars for {} groups",
                s.name,
                s.bars.len(),
                chart.groups.len()
            )));
        }
        for (g, bar) in s.bars.iter().enumerate() {
            let Some(bar) = bar else { continue };
            let (lo, hi) = bar.interval.unwrap_or((bar.value, bar.value));
            if !(bar.value.is_finite() && lo.is_finite() && hi.is_finite()) || bar.value < 0.0 {
                return Err(invalid(format!(
                    "series `{}` bar {g} ({}, {lo}..{hi}) is not a finite, non-negative value",
                    s.name, bar.value
                )));
            }
            if lo > hi {
                return Err(invalid(format!(
                    "series `{}` bar {g} has its interval's lo {lo} above hi {hi}",
                    s.name
                )));
            }
            top = top.max(bar.value).max(hi);
        }
    }
    Ok(if top > 0.0 { 1.08 * top } else { 1.0 })
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &BarChart,
    y_max: f64,
    (width_px, height_px): (u32, u32),
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let s = (f64::from(width_px) / 1000.0)
        .min(f64::from(height_px) / 600.0)
        .max(0.7);
    root.fill(&WHITE)?;
    let n_groups = c.groups.len();
    let n_series = c.series.len();
    let mut chart = ChartBuilder::on(root)
        .caption(&c.title, text_style(24.0, s, TEXT))
        .margin(px(18.0, s))
        .x_label_area_size(px(56.0, s))
        .y_label_area_size(px(86.0, s))
        .build_cartesian_2d(0.0..n_groups as f64, 0.0..y_max)?;
    let decimals = (2.0 - y_max.log10().floor()).clamp(0.0, 6.0) as usize;
    let y_tick = |v: &f64| format_number(*v, decimals);
    let groups = c.groups.clone();
    let x_tick = move |v: &f64| {
        // Labels at the group centres only.
        let g = (v - 0.5).round();
        if (v - 0.5 - g).abs() < 1e-6 && g >= 0.0 {
            groups.get(g as usize).cloned().unwrap_or_default()
        } else {
            String::new()
        }
    };
    chart
        .configure_mesh()
        .disable_x_mesh()
        .y_desc(c.y_label.as_str())
        .x_label_formatter(&x_tick)
        .y_label_formatter(&y_tick)
        .x_labels(2 * n_groups + 1)
        .y_labels(8)
        .max_light_lines(4)
        .label_style(text_style(15.0, s, TEXT))
        .axis_desc_style(text_style(17.0, s, TEXT))
        .bold_line_style(GRID_BOLD.stroke_width(1))
        .light_line_style(GRID_LIGHT.stroke_width(1))
        .axis_style(TEXT.stroke_width(1))
        .draw()?;
    // Each group spans [g, g + 1): 10% margin either side, the rest shared by the bars.
    let width = 0.8 / n_series as f64;
    for (i, series) in c.series.iter().enumerate() {
        let colour = series_colour(i);
        let bars = series.bars.iter().enumerate().filter_map(|(g, b)| {
            let b = (*b)?;
            let x0 = g as f64 + 0.1 + i as f64 * width;
            Some((x0, b))
        });
        let legend = px(12.0, s);
        chart
            .draw_series(bars.clone().map(|(x0, b)| {
                Rectangle::new(
                    [(x0 + 0.08 * width, 0.0), (x0 + 0.92 * width, b.value)],
                    colour.filled(),
                )
            }))?
            .label(series.name.as_str())
            .legend(move |(x, y)| {
                Rectangle::new(
                    [(x, y - legend / 2), (x + 2 * legend, y + legend / 2)],
                    colour.filled(),
                )
            });
        let whisker = TEXT.stroke_width(px(1.6, s) as u32);
        for (x0, b) in bars {
            if let Some((lo, hi)) = b.interval {
                let (xc, half) = (x0 + 0.5 * width, 0.18 * width);
                chart.draw_series([
                    PathElement::new(vec![(xc, lo), (xc, hi)], whisker),
                    PathElement::new(vec![(xc - half, lo), (xc + half, lo)], whisker),
                    PathElement::new(vec![(xc - half, hi), (xc + half, hi)], whisker),
                ])?;
            }
        }
    }
    if n_series > 1 || c.series.iter().any(|s| !s.name.is_empty()) {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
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

    fn chart() -> BarChart {
        BarChart {
            title: "Collisions on 100 high-risk maps".into(),
            y_label: "vessel collisions".into(),
            groups: vec!["SACMRL".into(), "TRPO".into(), "MA2CL".into()],
            series: vec![
                BarSeries {
                    name: "training".into(),
                    bars: vec![
                        Some(Bar {
                            value: 4.0,
                            interval: Some((2.0, 6.5)),
                        }),
                        Some(Bar {
                            value: 12.0,
                            interval: None,
                        }),
                        None,
                    ],
                },
                BarSeries {
                    name: "fine-tuned".into(),
                    bars: vec![
                        Some(Bar {
                            value: 0.0,
                            interval: Some((0.0, 0.0)),
                        }),
                        Some(Bar {
                            value: 7.0,
                            interval: Some((5.0, 9.0)),
                        }),
                        Some(Bar {
                            value: 3.0,
                            interval: None,
                        }),
                    ],
                },
            ],
        }
    }

    #[test]
    fn png_has_the_size_and_the_series_colours() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bars.png");
        write_bar_chart_png(&chart(), &path, 900, 500).unwrap();
        let image = image::open(&path).unwrap().to_rgb8();
        assert_eq!((image.width(), image.height()), (900, 500));
        for i in 0..2 {
            let RGBColor(r, g, b) = series_colour(i);
            let n = image.pixels().filter(|p| p.0 == [r, g, b]).count();
            assert!(n > 500, "series {i}: only {n} pixels");
        }
    }

    #[test]
    fn svg_names_the_groups_and_series() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bars.svg");
        write_bar_chart_svg(&chart(), &path, 900, 500).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        let texts = crate::style::svg_texts(&svg);
        for text in [
            "SACMRL",
            "TRPO",
            "MA2CL",
            "training",
            "fine-tuned",
            "vessel collisions",
        ] {
            assert!(
                texts.iter().any(|t| t == text),
                "svg lacks {text}: {texts:?}"
            );
        }
    }

    #[test]
    fn bad_data_is_rejected() {
        let mut c = chart();
        c.series[0].bars.pop();
        assert!(
            data_max(&c)
                .unwrap_err()
                .to_string()
                .contains("2 bars for 3 groups")
        );
        let mut c = chart();
        c.series[1].bars[1] = Some(Bar {
            value: 1.0,
            interval: Some((3.0, 2.0)),
        });
        assert!(data_max(&c).is_err());
        let mut c = chart();
        c.series[1].bars[1] = Some(Bar {
            value: f64::NAN,
            interval: None,
        });
        assert!(data_max(&c).is_err());
        // The top covers the highest interval.
        assert!((data_max(&chart()).unwrap() - 1.08 * 12.0).abs() < 1e-12);
    }
}
