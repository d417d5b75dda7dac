//! The diagram's layout: the extent of the data, the distance unit of the axes, the plot's
//! size in pixels and the legend's entries and rows.

use plotters::prelude::*;

use crate::style::{TEXT, format_number, px, scale_for_width, series_colour, text_style};

use super::*;

/// A rectangle of the plane in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Extent {
    pub(super) x_min_m: f64,
    pub(super) x_max_m: f64,
    pub(super) y_min_m: f64,
    pub(super) y_max_m: f64,
}

impl Extent {
    fn of_area(a: &AreaRect) -> Self {
        Self {
            x_min_m: a.x_min_m,
            x_max_m: a.x_max_m,
            y_min_m: a.y_min_m,
            y_max_m: a.y_max_m,
        }
    }

    fn include_circle(&mut self, x_m: f64, y_m: f64, radius_m: f64) {
        self.x_min_m = self.x_min_m.min(x_m - radius_m);
        self.x_max_m = self.x_max_m.max(x_m + radius_m);
        self.y_min_m = self.y_min_m.min(y_m - radius_m);
        self.y_max_m = self.y_max_m.max(y_m + radius_m);
    }

    pub(super) fn width_m(&self) -> f64 {
        self.x_max_m - self.x_min_m
    }

    pub(super) fn height_m(&self) -> f64 {
        self.y_max_m - self.y_min_m
    }

    /// Same centre, new size.
    fn resized(&self, width_m: f64, height_m: f64) -> Self {
        let cx = 0.5 * (self.x_min_m + self.x_max_m);
        let cy = 0.5 * (self.y_min_m + self.y_max_m);
        Self {
            x_min_m: cx - 0.5 * width_m,
            x_max_m: cx + 0.5 * width_m,
            y_min_m: cy - 0.5 * height_m,
            y_max_m: cy + 0.5 * height_m,
        }
    }
}

/// Everything drawn, so nothing falls off the plot, plus a margin of water around it.
fn data_extent(d: &PathDiagram) -> Extent {
    let mut e = Extent::of_area(&d.area);
    for o in &d.obstacles {
        e.include_circle(o.x_m, o.y_m, o.radius_m);
    }
    for v in &d.vessels {
        e.include_circle(v.start_x_m, v.start_y_m, 0.0);
        e.include_circle(v.goal_x_m, v.goal_y_m, v.goal_radius_m);
        for p in v.track.iter().chain(&v.after_done) {
            e.include_circle(p.x_m, p.y_m, 0.0);
        }
        for ev in &v.events {
            let r = match d.safety_distance_m {
                Some(safety_m) if ev.kind.is_collision() => safety_m,
                _ => 0.0,
            };
            e.include_circle(ev.x_m, ev.y_m, r);
        }
    }
    let pad_m = 0.05 * e.width_m().max(e.height_m());
    e.resized(e.width_m() + 2.0 * pad_m, e.height_m() + 2.0 * pad_m)
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum DistanceUnit {
    Metres,
    Kilometres,
}

impl DistanceUnit {
    pub(super) fn axis_label(self, direction: &str) -> String {
        match self {
            DistanceUnit::Metres => format!("{direction} (m)"),
            DistanceUnit::Kilometres => format!("{direction} (km)"),
        }
    }

    pub(super) fn format_tick(self, value_m: f64) -> String {
        match self {
            DistanceUnit::Metres => format_number(value_m, 1),
            DistanceUnit::Kilometres => format_number(value_m / 1000.0, 2),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub(super) enum LegendSample {
    Track { colour: RGBColor, dashed: bool },
    AfterDone,
    Obstacle,
    GoalArea,
    Hull,
    Event(MarkKind),
    SafetyCircle,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) struct LegendEntry {
    pub(super) sample: LegendSample,
    pub(super) text: String,
    /// Pixel position of the sample's left end, relative to the legend strip; y is its centre.
    pub(super) x_px: i32,
    pub(super) y_px: i32,
}

/// Pixel geometry of the whole image, decided before anything is drawn so that the height can
/// be given to the backend.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct DiagramLayout {
    pub(super) scale: f64,
    pub(super) width_px: u32,
    pub(super) height_px: u32,
    pub(super) title_h_px: u32,
    /// Margin above the plot + the plot + the x tick-label strip.
    pub(super) chart_h_px: u32,
    pub(super) margin_top_px: u32,
    pub(super) margin_left_px: u32,
    pub(super) margin_right_px: u32,
    pub(super) y_label_area_px: u32,
    pub(super) x_label_area_px: u32,
    pub(super) plot_w_px: u32,
    pub(super) plot_h_px: u32,
    pub(super) extent: Extent,
    pub(super) px_per_m: f64,
    pub(super) unit: DistanceUnit,
    pub(super) legend: Vec<LegendEntry>,
    pub(super) legend_sample_w_px: i32,
}

impl DiagramLayout {
    pub(super) fn compute(d: &PathDiagram, width_px: u32) -> Result<Self, RenderError> {
        if !(MIN_WIDTH_PX..=MAX_WIDTH_PX).contains(&width_px) {
            return Err(RenderError::ImageSize {
                what: "path diagram width",
                value_px: width_px,
                min_px: MIN_WIDTH_PX,
                max_px: MAX_WIDTH_PX,
            });
        }
        let s = scale_for_width(width_px);
        let upx = |design: f64| px(design, s) as u32;
        let title_h_px = upx(52.0);
        let margin_top_px = upx(14.0);
        let y_label_area_px = upx(80.0);
        let x_label_area_px = upx(64.0);
        let mut margin_left_px = upx(10.0);
        let mut margin_right_px = upx(30.0);

        let area = Extent::of_area(&d.area);
        let unit = if area.width_m().max(area.height_m()) >= KILOMETRE_AXES_FROM_M {
            DistanceUnit::Kilometres
        } else {
            DistanceUnit::Metres
        };

        let mut extent = data_extent(d);
        let full_plot_w_px = width_px - margin_left_px - y_label_area_px - margin_right_px;
        if extent.height_m() < MIN_PLOT_HEIGHT_PER_WIDTH * extent.width_m() {
            extent = extent.resized(
                extent.width_m(),
                MIN_PLOT_HEIGHT_PER_WIDTH * extent.width_m(),
            );
        }
        let height_per_width = extent.height_m() / extent.width_m();
        let max_plot_h_px = MAX_PLOT_HEIGHT_PER_IMAGE_WIDTH * f64::from(width_px);
        let mut plot_w_px = f64::from(full_plot_w_px);
        let mut plot_h_px = plot_w_px * height_per_width;
        if plot_h_px > max_plot_h_px {
            plot_h_px = max_plot_h_px;
            plot_w_px = plot_h_px / height_per_width;
        }
        let plot_w_px = (plot_w_px.round() as u32).clamp(1, full_plot_w_px);
        let plot_h_px = (plot_h_px.round() as u32).max(1);
        // Rounding to whole pixels changed the aspect slightly; grow the extent on the tighter
        // axis so one metre spans the same number of pixels on both.
        let m_per_px =
            (extent.width_m() / f64::from(plot_w_px)).max(extent.height_m() / f64::from(plot_h_px));
        let extent = extent.resized(
            m_per_px * f64::from(plot_w_px),
            m_per_px * f64::from(plot_h_px),
        );
        let spare_px = full_plot_w_px - plot_w_px;
        margin_left_px += spare_px / 2;
        margin_right_px += spare_px - spare_px / 2;

        let legend_sample_w_px = px(36.0, s);
        let (legend, legend_h_px) =
            layout_legend(legend_entries(d), width_px, legend_sample_w_px, s)?;
        let chart_h_px = margin_top_px + plot_h_px + x_label_area_px;
        Ok(Self {
            scale: s,
            width_px,
            height_px: title_h_px + chart_h_px + legend_h_px,
            title_h_px,
            chart_h_px,
            margin_top_px,
            margin_left_px,
            margin_right_px,
            y_label_area_px,
            x_label_area_px,
            plot_w_px,
            plot_h_px,
            extent,
            px_per_m: 1.0 / m_per_px,
            unit,
            legend,
            legend_sample_w_px,
        })
    }
}

pub(super) const LEGEND_TEXT_SIZE: f64 = 15.0;

fn legend_entries(d: &PathDiagram) -> Vec<(LegendSample, String)> {
    let mut entries = Vec::new();
    for (i, v) in d.vessels.iter().enumerate() {
        let role = if v.is_policy { "policy" } else { "scripted" };
        entries.push((
            LegendSample::Track {
                colour: series_colour(i),
                dashed: !v.is_policy,
            },
            format!("{} ({role})", v.name),
        ));
    }
    if d.vessels.iter().any(|v| !v.after_done.is_empty()) {
        entries.push((
            LegendSample::AfterDone,
            "after done (kept course)".to_string(),
        ));
    }
    if !d.obstacles.is_empty() {
        entries.push((LegendSample::Obstacle, "obstacle".to_string()));
    }
    if !d.vessels.is_empty() {
        entries.push((LegendSample::GoalArea, "goal area".to_string()));
        entries.push((
            LegendSample::Hull,
            format!("hull every {} s", format_number(d.time_mark_interval_s, 2)),
        ));
    }
    let has_kind = |kind: MarkKind| {
        d.vessels
            .iter()
            .any(|v| v.events.iter().any(|e| e.kind == kind))
    };
    for kind in MarkKind::ALL {
        if has_kind(kind) {
            entries.push((LegendSample::Event(kind), kind.legend_text().to_string()));
        }
    }
    if let Some(safety_m) = d.safety_distance_m
        && (has_kind(MarkKind::VesselCollision) || has_kind(MarkKind::ObstacleCollision))
    {
        entries.push((
            LegendSample::SafetyCircle,
            format!("safety distance {} m", format_number(safety_m, 1)),
        ));
    }
    entries
}

/// Flows the entries into centred rows across the image width; returns them placed and the
/// strip height.
fn layout_legend(
    entries: Vec<(LegendSample, String)>,
    width_px: u32,
    sample_w_px: i32,
    s: f64,
) -> Result<(Vec<LegendEntry>, u32), RenderError> {
    if entries.is_empty() {
        return Ok((Vec::new(), px(10.0, s) as u32));
    }
    let font = text_style(LEGEND_TEXT_SIZE, s, TEXT).font;
    let side_px = px(20.0, s);
    let available_px = width_px as i32 - 2 * side_px;
    let sample_gap_px = px(8.0, s);
    let entry_gap_px = px(24.0, s);
    let row_h_px = px(28.0, s);

    let mut rows: Vec<Vec<(LegendSample, String, i32)>> = vec![Vec::new()];
    let mut row_w_px = 0;
    for (sample, text) in entries {
        let (text_w_px, _) = font.box_size(&text).map_err(|e| RenderError::TextLayout {
            text: text.clone(),
            message: e.to_string(),
        })?;
        let entry_w_px = sample_w_px + sample_gap_px + text_w_px as i32;
        let needed_px = if row_w_px == 0 {
            entry_w_px
        } else {
            row_w_px + entry_gap_px + entry_w_px
        };
        if needed_px > available_px && row_w_px > 0 {
            rows.push(Vec::new());
            row_w_px = entry_w_px;
        } else {
            row_w_px = needed_px;
        }
        rows.last_mut()
            .expect("rows starts non-empty and only grows")
            .push((sample, text, entry_w_px));
    }

    let top_pad_px = px(6.0, s);
    let mut placed = Vec::new();
    for (row_index, row) in rows.iter().enumerate() {
        let row_w: i32 =
            row.iter().map(|(_, _, w)| *w).sum::<i32>() + entry_gap_px * (row.len() as i32 - 1);
        let mut x_px = side_px + ((available_px - row_w) / 2).max(0);
        let y_px = top_pad_px + row_h_px * row_index as i32 + row_h_px / 2;
        for (sample, text, entry_w_px) in row {
            placed.push(LegendEntry {
                sample: sample.clone(),
                text: text.clone(),
                x_px,
                y_px,
            });
            x_px += entry_w_px + entry_gap_px;
        }
    }
    let height_px = top_pad_px + row_h_px * rows.len() as i32 + px(10.0, s);
    Ok((placed, height_px as u32))
}
