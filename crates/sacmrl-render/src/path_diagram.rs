//! Path diagrams in the style of the paper's Fig. 7: the water area, sandy obstacles, each
//! vessel's start, goal and track with hull markers, event marks and a legend.
//!
//! Coordinates are metres, x east and y north; the plot keeps one metre the same number of
//! pixels on both axes, so the image height follows from the area's aspect ratio.

use std::path::Path;

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};

use crate::bitmap_text::BitmapBackendWithText;
use crate::error::{RenderError, check_output_dir, draw_error};
use crate::font::ensure_font_registered;
use crate::style::{
    GOAL_REACHED, GRID_BOLD, GRID_LIGHT, OBSTACLE_BORDER, OBSTACLE_COLLISION, OBSTACLE_FILL,
    OUT_OF_AREA, TEXT, VESSEL_COLLISION, WATER_BORDER, WATER_FILL, anchor_away, anchored,
    format_number, px, scale_for_width, series_colour, text_style,
};

/// The navigable water area, an axis-aligned rectangle in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AreaRect {
    pub x_min_m: f64,
    pub x_max_m: f64,
    pub y_min_m: f64,
    pub y_max_m: f64,
}

/// A static circular obstacle (a breakwater in the paper's figures).
#[derive(Debug, Clone, PartialEq)]
pub struct ObstacleCircle {
    pub x_m: f64,
    pub y_m: f64,
    pub radius_m: f64,
    pub label: Option<String>,
}

/// One recorded state of a vessel. `heading_deg` is a compass heading: 0 = north, 90 = east.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackPoint {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub heading_deg: f64,
}

/// What an [`EventMark`] records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MarkKind {
    VesselCollision,
    ObstacleCollision,
    OutOfArea,
    GoalReached,
}

impl MarkKind {
    const ALL: [MarkKind; 4] = [
        MarkKind::VesselCollision,
        MarkKind::ObstacleCollision,
        MarkKind::OutOfArea,
        MarkKind::GoalReached,
    ];

    fn legend_text(self) -> &'static str {
        match self {
            MarkKind::VesselCollision => "vessel collision",
            MarkKind::ObstacleCollision => "obstacle collision",
            MarkKind::OutOfArea => "out of area",
            MarkKind::GoalReached => "goal reached",
        }
    }

    fn is_collision(self) -> bool {
        matches!(
            self,
            MarkKind::VesselCollision | MarkKind::ObstacleCollision
        )
    }
}

/// Something that happened to a vessel at a place and time.
#[derive(Debug, Clone, PartialEq)]
pub struct EventMark {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub kind: MarkKind,
    pub label: Option<String>,
}

/// One vessel's start, goal and recorded track. `track` must be ordered by time.
#[derive(Debug, Clone, PartialEq)]
pub struct VesselTrack {
    pub name: String,
    /// Label written beside the goal circle, e.g. "DR".
    pub goal_name: String,
    pub start_x_m: f64,
    pub start_y_m: f64,
    pub goal_x_m: f64,
    pub goal_y_m: f64,
    pub goal_radius_m: f64,
    /// Driven by the learned policy (solid track) rather than scripted (dashed track).
    pub is_policy: bool,
    pub track: Vec<TrackPoint>,
    /// Where the vessel went after it was done (reached its goal, collided, ...) in an env
    /// whose done vessels keep their course: drawn lighter and dotted, from the last point of
    /// `track` on, with a faint hull at its end. Empty when the vessel stopped or left.
    pub after_done: Vec<TrackPoint>,
    pub events: Vec<EventMark>,
}

/// Everything one path diagram shows.
#[derive(Debug, Clone, PartialEq)]
pub struct PathDiagram {
    pub title: String,
    pub area: AreaRect,
    pub obstacles: Vec<ObstacleCircle>,
    pub vessels: Vec<VesselTrack>,
    /// A hull marker is drawn at every multiple of this interval along each track.
    pub time_mark_interval_s: f64,
    /// When set, a dashed circle of this radius is drawn around every collision mark.
    pub safety_distance_m: Option<f64>,
}

/// Writes the diagram as a PNG `width_px` wide; the height follows from the area's aspect.
pub fn write_path_diagram_png(
    diagram: &PathDiagram,
    path: &Path,
    width_px: u32,
) -> Result<(), RenderError> {
    let layout = prepare(diagram, path, width_px)?;
    let root = BitmapBackendWithText::new(BitMapBackend::new(
        path,
        (layout.width_px, layout.height_px),
    ))?
    .into_drawing_area();
    draw_path_diagram(&root, diagram, &layout).map_err(|e| draw_error(path, e))?;
    root.present().map_err(|e| draw_error(path, e))
}

/// Writes the diagram as an SVG with the same layout as the PNG.
pub fn write_path_diagram_svg(
    diagram: &PathDiagram,
    path: &Path,
    width_px: u32,
) -> Result<(), RenderError> {
    let layout = prepare(diagram, path, width_px)?;
    let root = SVGBackend::new(path, (layout.width_px, layout.height_px)).into_drawing_area();
    draw_path_diagram(&root, diagram, &layout).map_err(|e| draw_error(path, e))?;
    root.present().map_err(|e| draw_error(path, e))
}

const FIGURE: &str = "path diagram";
const MIN_WIDTH_PX: u32 = 400;
const MAX_WIDTH_PX: u32 = 10_000;
/// Flatter areas get extra water above and below so the plot stays at least this tall
/// relative to its width.
const MIN_PLOT_HEIGHT_PER_WIDTH: f64 = 0.3;
/// Taller areas are drawn narrower so the image is at most this many widths tall.
const MAX_PLOT_HEIGHT_PER_IMAGE_WIDTH: f64 = 1.3;
/// Areas whose larger side reaches this are labelled in kilometres.
const KILOMETRE_AXES_FROM_M: f64 = 5_000.0;
/// Guards against a time interval given in the wrong unit producing millions of markers.
const MAX_TIME_MARKS_PER_VESSEL: f64 = 5_000.0;
const CIRCLE_SEGMENTS: usize = 96;

fn prepare(
    diagram: &PathDiagram,
    path: &Path,
    width_px: u32,
) -> Result<DiagramLayout, RenderError> {
    validate(diagram)?;
    ensure_font_registered()?;
    check_output_dir(path)?;
    DiagramLayout::compute(diagram, width_px)
}

fn invalid(reason: String) -> RenderError {
    RenderError::InvalidInput {
        figure: FIGURE,
        reason,
    }
}

fn check_finite(what: &str, values: &[(&str, f64)]) -> Result<(), RenderError> {
    for (name, value) in values {
        if !value.is_finite() {
            return Err(invalid(format!("{what} has non-finite {name} {value}")));
        }
    }
    Ok(())
}

fn validate(d: &PathDiagram) -> Result<(), RenderError> {
    let a = &d.area;
    check_finite(
        "area",
        &[
            ("x_min_m", a.x_min_m),
            ("x_max_m", a.x_max_m),
            ("y_min_m", a.y_min_m),
            ("y_max_m", a.y_max_m),
        ],
    )?;
    if a.x_min_m >= a.x_max_m || a.y_min_m >= a.y_max_m {
        return Err(invalid(format!(
            "area x {}..{} m, y {}..{} m is empty",
            a.x_min_m, a.x_max_m, a.y_min_m, a.y_max_m
        )));
    }
    if !(d.time_mark_interval_s.is_finite() && d.time_mark_interval_s > 0.0) {
        return Err(invalid(format!(
            "time_mark_interval_s {} must be positive",
            d.time_mark_interval_s
        )));
    }
    if let Some(safety_m) = d.safety_distance_m
        && !(safety_m.is_finite() && safety_m > 0.0)
    {
        return Err(invalid(format!(
            "safety_distance_m {safety_m} must be positive"
        )));
    }
    for (i, o) in d.obstacles.iter().enumerate() {
        let what = format!("obstacle {i}");
        check_finite(
            &what,
            &[("x_m", o.x_m), ("y_m", o.y_m), ("radius_m", o.radius_m)],
        )?;
        if o.radius_m <= 0.0 {
            return Err(invalid(format!(
                "{what} radius_m {} must be positive",
                o.radius_m
            )));
        }
    }
    for v in &d.vessels {
        let what = format!("vessel `{}`", v.name);
        check_finite(
            &what,
            &[
                ("start_x_m", v.start_x_m),
                ("start_y_m", v.start_y_m),
                ("goal_x_m", v.goal_x_m),
                ("goal_y_m", v.goal_y_m),
                ("goal_radius_m", v.goal_radius_m),
            ],
        )?;
        if v.goal_radius_m < 0.0 {
            return Err(invalid(format!(
                "{what} goal_radius_m {} is negative",
                v.goal_radius_m
            )));
        }
        for (i, p) in v.track.iter().enumerate() {
            check_finite(
                &format!("{what} track point {i}"),
                &[
                    ("t_s", p.t_s),
                    ("x_m", p.x_m),
                    ("y_m", p.y_m),
                    ("heading_deg", p.heading_deg),
                ],
            )?;
            if i > 0 && p.t_s < v.track[i - 1].t_s {
                return Err(invalid(format!(
                    "{what} track point {i} at t_s {} is earlier than the previous one at {}",
                    p.t_s,
                    v.track[i - 1].t_s
                )));
            }
        }
        for (i, p) in v.after_done.iter().enumerate() {
            check_finite(
                &format!("{what} after-done point {i}"),
                &[
                    ("t_s", p.t_s),
                    ("x_m", p.x_m),
                    ("y_m", p.y_m),
                    ("heading_deg", p.heading_deg),
                ],
            )?;
        }
        if let (Some(first), Some(last)) = (v.track.first(), v.track.last()) {
            let n_marks = (last.t_s - first.t_s) / d.time_mark_interval_s;
            if n_marks > MAX_TIME_MARKS_PER_VESSEL {
                return Err(invalid(format!(
                    "{what} would get {n_marks:.0} hull markers (track {} s, interval {} s), \
                     more than {MAX_TIME_MARKS_PER_VESSEL}",
                    last.t_s - first.t_s,
                    d.time_mark_interval_s
                )));
            }
        }
        for (i, e) in v.events.iter().enumerate() {
            check_finite(
                &format!("{what} event {i}"),
                &[("t_s", e.t_s), ("x_m", e.x_m), ("y_m", e.y_m)],
            )?;
        }
    }
    Ok(())
}

/// A rectangle of the plane in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Extent {
    x_min_m: f64,
    x_max_m: f64,
    y_min_m: f64,
    y_max_m: f64,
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

    fn width_m(&self) -> f64 {
        self.x_max_m - self.x_min_m
    }

    fn height_m(&self) -> f64 {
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
enum DistanceUnit {
    Metres,
    Kilometres,
}

impl DistanceUnit {
    fn axis_label(self, direction: &str) -> String {
        match self {
            DistanceUnit::Metres => format!("{direction} (m)"),
            DistanceUnit::Kilometres => format!("{direction} (km)"),
        }
    }

    fn format_tick(self, value_m: f64) -> String {
        match self {
            DistanceUnit::Metres => format_number(value_m, 1),
            DistanceUnit::Kilometres => format_number(value_m / 1000.0, 2),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum LegendSample {
    Track { colour: RGBColor, dashed: bool },
    AfterDone,
    Obstacle,
    GoalArea,
    Hull,
    Event(MarkKind),
    SafetyCircle,
}

#[derive(Debug, Clone, PartialEq)]
struct LegendEntry {
    sample: LegendSample,
    text: String,
    /// Pixel position of the sample's left end, relative to the legend strip; y is its centre.
    x_px: i32,
    y_px: i32,
}

/// Pixel geometry of the whole image, decided before anything is drawn so that the height can
/// be given to the backend.
#[derive(Debug, Clone, PartialEq)]
struct DiagramLayout {
    scale: f64,
    width_px: u32,
    height_px: u32,
    title_h_px: u32,
    /// Margin above the plot + the plot + the x tick-label strip.
    chart_h_px: u32,
    margin_top_px: u32,
    margin_left_px: u32,
    margin_right_px: u32,
    y_label_area_px: u32,
    x_label_area_px: u32,
    plot_w_px: u32,
    plot_h_px: u32,
    extent: Extent,
    px_per_m: f64,
    unit: DistanceUnit,
    legend: Vec<LegendEntry>,
    legend_sample_w_px: i32,
}

impl DiagramLayout {
    fn compute(d: &PathDiagram, width_px: u32) -> Result<Self, RenderError> {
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

const LEGEND_TEXT_SIZE: f64 = 15.0;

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

/// Position and heading at time `t_s`, linearly interpolated (heading along the shorter arc);
/// `None` outside the track's time span.
fn sample_track(track: &[TrackPoint], t_s: f64) -> Option<TrackPoint> {
    let first = track.first()?;
    let last = track.last()?;
    if t_s < first.t_s || t_s > last.t_s {
        return None;
    }
    let after = track.partition_point(|p| p.t_s < t_s);
    if after == 0 {
        return Some(*first);
    }
    let a = track[after - 1];
    let b = track[after];
    let span_s = b.t_s - a.t_s;
    let frac = if span_s > 0.0 {
        (t_s - a.t_s) / span_s
    } else {
        1.0
    };
    let turn_deg = (b.heading_deg - a.heading_deg + 180.0).rem_euclid(360.0) - 180.0;
    Some(TrackPoint {
        t_s,
        x_m: a.x_m + frac * (b.x_m - a.x_m),
        y_m: a.y_m + frac * (b.y_m - a.y_m),
        heading_deg: (a.heading_deg + frac * turn_deg).rem_euclid(360.0),
    })
}

/// Hull-marker times: multiples of the interval strictly after the track's first point (the
/// start marker stands there) up to its last point. Returns (multiple index, sample).
fn time_marks(track: &[TrackPoint], interval_s: f64) -> Vec<(u64, TrackPoint)> {
    let (Some(first), Some(last)) = (track.first(), track.last()) else {
        return Vec::new();
    };
    let mut marks = Vec::new();
    let mut k = (first.t_s / interval_s).floor() as i64 + 1;
    loop {
        let t_s = k as f64 * interval_s;
        if t_s > last.t_s + 1e-9 * interval_s {
            break;
        }
        if let Some(p) = sample_track(track, t_s.min(last.t_s)) {
            marks.push((k.max(0) as u64, p));
        }
        k += 1;
    }
    marks
}

/// The colour blended 55 % toward white: the after-done runs.
fn lighter(c: RGBColor) -> RGBColor {
    let blend = |v: u8| (f64::from(v) + 0.55 * (255.0 - f64::from(v))).round() as u8;
    RGBColor(blend(c.0), blend(c.1), blend(c.2))
}

/// Unit pixel vector (x right, y down) of a compass heading.
fn heading_px(heading_deg: f64) -> (f64, f64) {
    let h = heading_deg.to_radians();
    (h.sin(), -h.cos())
}

/// Unit pixel vector of the direction a vessel travels: start to goal, or its first heading
/// when start and goal coincide.
fn travel_px(v: &VesselTrack) -> (f64, f64) {
    let (dx, dy) = (v.goal_x_m - v.start_x_m, v.goal_y_m - v.start_y_m);
    let len = dx.hypot(dy);
    if len > 0.0 {
        (dx / len, -dy / len)
    } else {
        heading_px(v.track.first().map_or(0.0, |p| p.heading_deg))
    }
}

fn circle_points(x_m: f64, y_m: f64, radius_m: f64) -> Vec<(f64, f64)> {
    (0..=CIRCLE_SEGMENTS)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / CIRCLE_SEGMENTS as f64;
            (x_m + radius_m * a.cos(), y_m + radius_m * a.sin())
        })
        .collect()
}

/// Seconds up to 1000 s, minutes beyond, so long passages keep short labels.
fn time_label(t_s: f64) -> String {
    if t_s.abs() < 1000.0 {
        format!("{} s", format_number(t_s, 1))
    } else {
        format!("{} min", format_number(t_s / 60.0, 1))
    }
}

/// Every event once: a collision between two vessels is usually recorded in both vessels'
/// lists with the same time, place and label, and drawing it twice would double its label.
fn distinct_events(d: &PathDiagram) -> Vec<&EventMark> {
    let mut seen: Vec<&EventMark> = Vec::new();
    for ev in d.vessels.iter().flat_map(|v| &v.events) {
        if !seen.contains(&ev) {
            seen.push(ev);
        }
    }
    seen
}

/// Where the plot ended up in the image, for tests that check pixels.
#[derive(Debug, Clone, PartialEq)]
struct PlotPixels {
    x_px: std::ops::Range<i32>,
    y_px: std::ops::Range<i32>,
    extent: Extent,
}

type DrawResult<T, DB> = Result<T, DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn draw_path_diagram<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    d: &PathDiagram,
    layout: &DiagramLayout,
) -> DrawResult<PlotPixels, DB> {
    let s = layout.scale;
    let stroke = |design: f64| px(design, s) as u32;
    root.fill(&WHITE)?;
    let (title_area, rest) = root.split_vertically(layout.title_h_px);
    let (chart_area, legend_area) = rest.split_vertically(layout.chart_h_px);

    title_area.draw(&Text::new(
        d.title.clone(),
        (
            layout.width_px as i32 / 2,
            layout.title_h_px as i32 / 2 + px(4.0, s),
        ),
        anchored(text_style(24.0, s, TEXT), HPos::Center, VPos::Center),
    ))?;

    let e = layout.extent;
    let mut chart = ChartBuilder::on(&chart_area)
        .margin_top(layout.margin_top_px)
        .margin_bottom(0)
        .margin_left(layout.margin_left_px)
        .margin_right(layout.margin_right_px)
        .x_label_area_size(layout.x_label_area_px)
        .y_label_area_size(layout.y_label_area_px)
        .build_cartesian_2d(e.x_min_m..e.x_max_m, e.y_min_m..e.y_max_m)?;

    let a = d.area;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(a.x_min_m, a.y_min_m), (a.x_max_m, a.y_max_m)],
        WATER_FILL.filled(),
    )))?;
    let unit = layout.unit;
    let tick = |v: &f64| unit.format_tick(*v);
    chart
        .configure_mesh()
        .x_desc(unit.axis_label("East"))
        .y_desc(unit.axis_label("North"))
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .x_labels((layout.plot_w_px as f64 / (110.0 * s)).round().max(2.0) as usize)
        .y_labels((layout.plot_h_px as f64 / (90.0 * s)).round().max(2.0) as usize)
        .max_light_lines(4)
        .label_style(text_style(15.0, s, TEXT))
        .axis_desc_style(text_style(17.0, s, TEXT))
        .bold_line_style(GRID_BOLD.stroke_width(1))
        .light_line_style(GRID_LIGHT.stroke_width(1))
        .axis_style(TEXT.stroke_width(1))
        .draw()?;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(a.x_min_m, a.y_min_m), (a.x_max_m, a.y_max_m)],
        WATER_BORDER.stroke_width(stroke(2.0)),
    )))?;

    for o in &d.obstacles {
        chart.draw_series(std::iter::once(Polygon::new(
            circle_points(o.x_m, o.y_m, o.radius_m),
            OBSTACLE_FILL.filled(),
        )))?;
        chart.draw_series(std::iter::once(PathElement::new(
            circle_points(o.x_m, o.y_m, o.radius_m),
            OBSTACLE_BORDER.stroke_width(stroke(1.5)),
        )))?;
    }

    for (i, v) in d.vessels.iter().enumerate() {
        let colour = series_colour(i);
        if v.goal_radius_m > 0.0 {
            chart.draw_series(std::iter::once(Polygon::new(
                circle_points(v.goal_x_m, v.goal_y_m, v.goal_radius_m),
                colour.mix(0.12).filled(),
            )))?;
            chart.draw_series(std::iter::once(PathElement::new(
                circle_points(v.goal_x_m, v.goal_y_m, v.goal_radius_m),
                colour.stroke_width(stroke(1.5)),
            )))?;
        }
        let centre = chart.backend_coord(&(v.goal_x_m, v.goal_y_m));
        draw_cross(root, centre, px(5.0, s), colour.stroke_width(stroke(2.0)))?;
    }

    // The runs after done first, so the tracks proper stay on top.
    for (i, v) in d.vessels.iter().enumerate() {
        let light = lighter(series_colour(i));
        let points: Vec<(f64, f64)> = v
            .track
            .last()
            .into_iter()
            .chain(&v.after_done)
            .map(|p| (p.x_m, p.y_m))
            .collect();
        if v.after_done.is_empty() || points.len() < 2 {
            continue;
        }
        chart.draw_series(std::iter::once(DashedPathElement::new(
            points,
            px(3.0, s),
            px(5.0, s),
            light.stroke_width(stroke(2.0)),
        )))?;
        if let Some(end) = v.after_done.last() {
            let at = chart.backend_coord(&(end.x_m, end.y_m));
            draw_hull(root, at, end.heading_deg, light, s)?;
        }
    }

    for (i, v) in d.vessels.iter().enumerate() {
        let colour = series_colour(i);
        let points: Vec<(f64, f64)> = v.track.iter().map(|p| (p.x_m, p.y_m)).collect();
        if points.len() < 2 {
            continue;
        }
        if v.is_policy {
            chart.draw_series(std::iter::once(PathElement::new(
                points,
                colour.stroke_width(stroke(2.6)),
            )))?;
        } else {
            chart.draw_series(std::iter::once(DashedPathElement::new(
                points,
                px(11.0, s),
                px(6.0, s),
                colour.stroke_width(stroke(2.2)),
            )))?;
        }
    }

    if let Some(safety_m) = d.safety_distance_m {
        for ev in distinct_events(d) {
            if !ev.kind.is_collision() {
                continue;
            }
            let colour = event_colour(ev.kind);
            chart.draw_series(std::iter::once(DashedPathElement::new(
                circle_points(ev.x_m, ev.y_m, safety_m),
                px(7.0, s),
                px(5.0, s),
                colour.stroke_width(stroke(1.6)),
            )))?;
        }
    }

    // Shapes first, labels last so no shape covers a label. `occupied` collects the pixel boxes
    // that labels must keep clear of: markers first, then each label as it is placed.
    let mut occupied: Vec<PixelBox> = Vec::new();
    let mut time_labels = Vec::new();
    let label_spacing_px = 64.0 * s;
    let time_label_off = 13.0 * s;
    for (i, v) in d.vessels.iter().enumerate() {
        let colour = series_colour(i);
        let marks = time_marks(&v.track, d.time_mark_interval_s);
        let mark_px: Vec<(i32, i32)> = marks
            .iter()
            .map(|(_, p)| chart.backend_coord(&(p.x_m, p.y_m)))
            .collect();
        let path_px: f64 = mark_px
            .windows(2)
            .map(|w| f64::from(w[1].0 - w[0].0).hypot(f64::from(w[1].1 - w[0].1)))
            .sum();
        let spacing_px = path_px / (marks.len().max(2) - 1) as f64;
        let label_every = (label_spacing_px / spacing_px.max(1.0)).ceil().max(1.0) as u64;
        for ((k, p), at) in marks.iter().zip(&mark_px) {
            draw_hull(root, *at, p.heading_deg, colour, s)?;
            occupied.push(PixelBox::around(*at, px(7.0, s)));
            if k % label_every == 0 {
                let (fx, fy) = heading_px(p.heading_deg);
                // Port side (the forward vector turned a quarter to the left), else starboard.
                let port = (fy * time_label_off, -fx * time_label_off);
                time_labels.push(PendingLabel {
                    text: time_label(p.t_s),
                    at: *at,
                    candidates: vec![port, (-port.0, -port.1)],
                    style: text_style(12.0, s, colour),
                    required: false,
                });
            }
        }
        if let Some(last) = v.track.last()
            && v.track.len() >= 2
        {
            let at = chart.backend_coord(&(last.x_m, last.y_m));
            draw_hull(root, at, last.heading_deg, colour, s)?;
            occupied.push(PixelBox::around(at, px(7.0, s)));
        }
    }

    let mut name_labels = Vec::new();
    for (i, v) in d.vessels.iter().enumerate() {
        let colour = series_colour(i);
        let at = chart.backend_coord(&(v.start_x_m, v.start_y_m));
        root.draw(&Circle::new(at, px(7.0, s), WHITE.filled()))?;
        root.draw(&Circle::new(
            at,
            px(7.0, s),
            colour.stroke_width(stroke(3.0)),
        ))?;
        occupied.push(PixelBox::around(at, px(9.0, s)));

        let (ux, uy) = travel_px(v);
        let start_off = 15.0 * s;
        name_labels.push(PendingLabel {
            text: v.name.clone(),
            at,
            candidates: directions_around((-ux * start_off, -uy * start_off)),
            style: text_style(18.0, s, colour),
            required: true,
        });
        let goal_at = chart.backend_coord(&(v.goal_x_m, v.goal_y_m));
        occupied.push(PixelBox::around(goal_at, px(6.0, s)));
        let goal_off = v.goal_radius_m * layout.px_per_m + 9.0 * s;
        name_labels.push(PendingLabel {
            text: v.goal_name.clone(),
            at: goal_at,
            candidates: directions_around((ux * goal_off, uy * goal_off)),
            style: text_style(16.0, s, colour),
            required: true,
        });
    }

    let mut event_labels = Vec::new();
    for ev in distinct_events(d) {
        let at = chart.backend_coord(&(ev.x_m, ev.y_m));
        draw_event_glyph(root, at, ev.kind, s)?;
        occupied.push(PixelBox::around(at, px(12.0, s)));
        if let Some(text) = &ev.label {
            let off = 14.0 * s;
            event_labels.push(PendingLabel {
                text: text.clone(),
                at,
                candidates: vec![(off, -off), (-off, -off), (off, off), (-off, off)],
                style: text_style(13.0, s, event_colour(ev.kind)),
                required: true,
            });
        }
    }

    let obstacle_labels = d.obstacles.iter().filter_map(|o| {
        o.label.as_ref().map(|text| PendingLabel {
            text: text.clone(),
            at: chart.backend_coord(&(o.x_m, o.y_m)),
            candidates: vec![(0.0, 0.0)],
            style: text_style(14.0, s, TEXT),
            required: true,
        })
    });

    let (plot_x_px, plot_y_px) = chart.plotting_area().get_pixel_range();
    let plot_box = PixelBox {
        left: plot_x_px.start,
        top: plot_y_px.start,
        right: plot_x_px.end,
        bottom: plot_y_px.end,
    };
    // Fixed labels first, then names, events and, where room is left, times.
    let pending = obstacle_labels
        .chain(name_labels)
        .chain(event_labels)
        .chain(time_labels);
    place_and_draw_labels(root, pending, plot_box, &mut occupied, s)?;

    draw_legend(&legend_area, layout)?;

    let (x_px, y_px) = chart.plotting_area().get_pixel_range();
    Ok(PlotPixels {
        x_px,
        y_px,
        extent: layout.extent,
    })
}

/// A label waiting for a place: candidate pixel offsets from its anchor point, best first.
struct PendingLabel {
    text: String,
    at: (i32, i32),
    candidates: Vec<(f64, f64)>,
    style: TextStyle<'static>,
    /// Required labels go at their first candidate when every candidate collides; optional
    /// ones (time labels) are then left out.
    required: bool,
}

/// An axis-aligned pixel rectangle, edges inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct PixelBox {
    left: i32,
    top: i32,
    right: i32,
    bottom: i32,
}

impl PixelBox {
    fn around(centre: (i32, i32), half_px: i32) -> Self {
        Self {
            left: centre.0 - half_px,
            top: centre.1 - half_px,
            right: centre.0 + half_px,
            bottom: centre.1 + half_px,
        }
    }

    fn overlaps(&self, other: &PixelBox) -> bool {
        self.left <= other.right
            && other.left <= self.right
            && self.top <= other.bottom
            && other.top <= self.bottom
    }

    fn inside(&self, outer: &PixelBox) -> bool {
        self.left >= outer.left
            && self.right <= outer.right
            && self.top >= outer.top
            && self.bottom <= outer.bottom
    }
}

/// The preferred offset, then the same distance turned by ±45°, ±90°, ±135° and 180°.
fn directions_around(preferred: (f64, f64)) -> Vec<(f64, f64)> {
    [0.0f64, 45.0, -45.0, 90.0, -90.0, 135.0, -135.0, 180.0]
        .iter()
        .map(|turn_deg| {
            let (sin, cos) = turn_deg.to_radians().sin_cos();
            (
                preferred.0 * cos - preferred.1 * sin,
                preferred.0 * sin + preferred.1 * cos,
            )
        })
        .collect()
}

/// Where a label of `size` goes for one candidate offset: its anchor, text position and the
/// box its halo covers.
fn label_placement(
    at: (i32, i32),
    offset: (f64, f64),
    size: (u32, u32),
    pad_px: i32,
) -> (HPos, VPos, (i32, i32), PixelBox) {
    let (h, v) = if offset == (0.0, 0.0) {
        (HPos::Center, VPos::Center)
    } else {
        anchor_away(offset.0, offset.1)
    };
    let pos = (
        at.0 + offset.0.round() as i32,
        at.1 + offset.1.round() as i32,
    );
    let (w, ht) = (size.0 as i32, size.1 as i32);
    let left = match h {
        HPos::Left => pos.0,
        HPos::Center => pos.0 - w / 2,
        HPos::Right => pos.0 - w,
    };
    let top = match v {
        VPos::Top => pos.1,
        VPos::Center => pos.1 - ht / 2,
        VPos::Bottom => pos.1 - ht,
    };
    let halo = PixelBox {
        left: left - pad_px,
        top: top - pad_px / 2,
        right: left + w + pad_px,
        bottom: top + ht + pad_px / 2,
    };
    (h, v, pos, halo)
}

/// Draws each label at its first candidate that stays inside the plot and clear of everything
/// placed so far, on a translucent white halo so it stays legible over tracks and grid lines.
fn place_and_draw_labels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    labels: impl IntoIterator<Item = PendingLabel>,
    plot_box: PixelBox,
    occupied: &mut Vec<PixelBox>,
    s: f64,
) -> DrawResult<(), DB> {
    let pad_px = px(2.0, s);
    for label in labels {
        let size = root.estimate_text_size(&label.text, &label.style)?;
        let placements = label
            .candidates
            .iter()
            .map(|&offset| label_placement(label.at, offset, size, pad_px));
        let free = placements.clone().find(|(_, _, _, halo)| {
            halo.inside(&plot_box) && !occupied.iter().any(|o| o.overlaps(halo))
        });
        let chosen = match free {
            Some(placement) => placement,
            None if label.required => match placements.clone().next() {
                Some(placement) => placement,
                None => continue,
            },
            None => continue,
        };
        let (h, v, pos, halo) = chosen;
        occupied.push(halo);
        root.draw(&Rectangle::new(
            [(halo.left, halo.top), (halo.right, halo.bottom)],
            WHITE.mix(0.72).filled(),
        ))?;
        root.draw(&Text::new(label.text, pos, anchored(label.style, h, v)))?;
    }
    Ok(())
}

fn event_colour(kind: MarkKind) -> RGBColor {
    match kind {
        MarkKind::VesselCollision => VESSEL_COLLISION,
        MarkKind::ObstacleCollision => OBSTACLE_COLLISION,
        MarkKind::OutOfArea => OUT_OF_AREA,
        MarkKind::GoalReached => GOAL_REACHED,
    }
}

fn offset(at: (i32, i32), dx: i32, dy: i32) -> (i32, i32) {
    (at.0 + dx, at.1 + dy)
}

fn draw_cross<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    at: (i32, i32),
    half_px: i32,
    style: ShapeStyle,
) -> DrawResult<(), DB> {
    let a = half_px;
    area.draw(&PathElement::new(
        vec![offset(at, -a, -a), offset(at, a, a)],
        style,
    ))?;
    area.draw(&PathElement::new(
        vec![offset(at, -a, a), offset(at, a, -a)],
        style,
    ))
}

/// A filled triangle with its tip along the compass heading.
fn draw_hull<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    at: (i32, i32),
    heading_deg: f64,
    colour: RGBColor,
    s: f64,
) -> DrawResult<(), DB> {
    let (fx, fy) = heading_px(heading_deg);
    let (lx, ly) = (fy, -fx);
    let length = 16.0 * s;
    let half_beam = 5.5 * s;
    let point = |along: f64, across: f64| {
        (
            at.0 + (fx * along + lx * across).round() as i32,
            at.1 + (fy * along + ly * across).round() as i32,
        )
    };
    let tip = point(0.6 * length, 0.0);
    let port = point(-0.4 * length, half_beam);
    let starboard = point(-0.4 * length, -half_beam);
    area.draw(&Polygon::new(vec![tip, port, starboard], colour.filled()))?;
    area.draw(&PathElement::new(
        vec![tip, port, starboard, tip],
        BLACK.mix(0.55).stroke_width(1),
    ))
}

fn draw_event_glyph<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    at: (i32, i32),
    kind: MarkKind,
    s: f64,
) -> DrawResult<(), DB> {
    let colour = event_colour(kind);
    match kind {
        MarkKind::VesselCollision => {
            area.draw(&Circle::new(at, px(11.0, s), WHITE.mix(0.7).filled()))?;
            area.draw(&Circle::new(
                at,
                px(11.0, s),
                colour.stroke_width(px(2.5, s) as u32),
            ))?;
            draw_cross(area, at, px(6.0, s), colour.stroke_width(px(2.5, s) as u32))
        }
        MarkKind::ObstacleCollision => {
            draw_cross(area, at, px(8.0, s), colour.stroke_width(px(3.5, s) as u32))
        }
        MarkKind::OutOfArea => {
            let a = px(7.0, s);
            area.draw(&Rectangle::new(
                [offset(at, -a, -a), offset(at, a, a)],
                colour.stroke_width(px(2.5, s) as u32),
            ))
        }
        MarkKind::GoalReached => {
            let u = |v: f64| px(v, s);
            area.draw(&PathElement::new(
                vec![
                    offset(at, -u(7.0), -u(1.0)),
                    offset(at, -u(2.0), u(5.0)),
                    offset(at, u(8.0), -u(7.0)),
                ],
                colour.stroke_width(px(3.0, s) as u32),
            ))
        }
    }
}

fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    layout: &DiagramLayout,
) -> DrawResult<(), DB> {
    let s = layout.scale;
    let w = layout.legend_sample_w_px;
    for entry in &layout.legend {
        let left = (entry.x_px, entry.y_px);
        let mid = (entry.x_px + w / 2, entry.y_px);
        match &entry.sample {
            LegendSample::Track { colour, dashed } => {
                let line = vec![left, (entry.x_px + w, entry.y_px)];
                if *dashed {
                    area.draw(&DashedPathElement::new(
                        line,
                        px(8.0, s),
                        px(5.0, s),
                        colour.stroke_width(px(2.2, s) as u32),
                    ))?;
                } else {
                    area.draw(&PathElement::new(
                        line,
                        colour.stroke_width(px(2.6, s) as u32),
                    ))?;
                }
                draw_hull(area, mid, 90.0, *colour, s)?;
            }
            LegendSample::AfterDone => {
                let grey = lighter(RGBColor(90, 90, 90));
                area.draw(&DashedPathElement::new(
                    vec![left, (entry.x_px + w, entry.y_px)],
                    px(3.0, s),
                    px(5.0, s),
                    grey.stroke_width(px(2.0, s) as u32),
                ))?;
            }
            LegendSample::Obstacle => {
                area.draw(&Circle::new(mid, px(9.0, s), OBSTACLE_FILL.filled()))?;
                area.draw(&Circle::new(
                    mid,
                    px(9.0, s),
                    OBSTACLE_BORDER.stroke_width(px(1.5, s) as u32),
                ))?;
            }
            LegendSample::GoalArea => {
                let grey = RGBColor(90, 90, 90);
                area.draw(&Circle::new(mid, px(9.0, s), grey.mix(0.12).filled()))?;
                area.draw(&Circle::new(
                    mid,
                    px(9.0, s),
                    grey.stroke_width(px(1.5, s) as u32),
                ))?;
                draw_cross(area, mid, px(4.0, s), grey.stroke_width(px(2.0, s) as u32))?;
            }
            LegendSample::Hull => draw_hull(area, mid, 90.0, RGBColor(150, 150, 150), s)?,
            LegendSample::Event(kind) => draw_event_glyph(area, mid, *kind, s)?,
            LegendSample::SafetyCircle => {
                let r = f64::from(px(10.0, s));
                let points: Vec<(i32, i32)> = (0..=32)
                    .map(|i| {
                        let a = std::f64::consts::TAU * f64::from(i) / 32.0;
                        (
                            mid.0 + (r * a.cos()).round() as i32,
                            mid.1 + (r * a.sin()).round() as i32,
                        )
                    })
                    .collect();
                area.draw(&DashedPathElement::new(
                    points,
                    px(4.0, s),
                    px(3.0, s),
                    VESSEL_COLLISION.stroke_width(px(1.6, s) as u32),
                ))?;
            }
        }
        area.draw(&Text::new(
            entry.text.clone(),
            (entry.x_px + w + px(8.0, s), entry.y_px),
            anchored(
                text_style(LEGEND_TEXT_SIZE, s, TEXT),
                HPos::Left,
                VPos::Center,
            ),
        ))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight track from `from` to `to` at `speed_mps`, one point every `dt_s`.
    fn straight_track(
        from: (f64, f64),
        to: (f64, f64),
        speed_mps: f64,
        dt_s: f64,
    ) -> Vec<TrackPoint> {
        let (dx, dy) = (to.0 - from.0, to.1 - from.1);
        let length_m = dx.hypot(dy);
        let heading_deg = dx.atan2(dy).to_degrees().rem_euclid(360.0);
        let n_steps = (length_m / (speed_mps * dt_s)).ceil() as usize;
        (0..=n_steps)
            .map(|i| {
                let frac = (i as f64 * speed_mps * dt_s / length_m).min(1.0);
                TrackPoint {
                    t_s: i as f64 * dt_s,
                    x_m: from.0 + frac * dx,
                    y_m: from.1 + frac * dy,
                    heading_deg,
                }
            })
            .collect()
    }

    fn two_vessel_diagram() -> PathDiagram {
        let crossing = (1000.0, 750.0);
        PathDiagram {
            title: "Two vessels crossing".to_string(),
            area: AreaRect {
                x_min_m: 0.0,
                x_max_m: 2000.0,
                y_min_m: 0.0,
                y_max_m: 1500.0,
            },
            obstacles: vec![
                ObstacleCircle {
                    x_m: 600.0,
                    y_m: 1050.0,
                    radius_m: 140.0,
                    label: None,
                },
                ObstacleCircle {
                    x_m: 1450.0,
                    y_m: 450.0,
                    radius_m: 110.0,
                    label: Some("breakwater".to_string()),
                },
            ],
            vessels: vec![
                VesselTrack {
                    name: "Alpha".to_string(),
                    goal_name: "DA".to_string(),
                    start_x_m: 200.0,
                    start_y_m: 200.0,
                    goal_x_m: 1800.0,
                    goal_y_m: 1300.0,
                    goal_radius_m: 60.0,
                    is_policy: true,
                    track: straight_track((200.0, 200.0), crossing, 8.0, 10.0),
                    after_done: Vec::new(),
                    events: vec![EventMark {
                        t_s: 120.0,
                        x_m: crossing.0,
                        y_m: crossing.1,
                        kind: MarkKind::VesselCollision,
                        label: Some("Alpha-Bravo".to_string()),
                    }],
                },
                VesselTrack {
                    name: "Bravo".to_string(),
                    goal_name: "DB".to_string(),
                    start_x_m: 1800.0,
                    start_y_m: 200.0,
                    goal_x_m: 200.0,
                    goal_y_m: 1300.0,
                    goal_radius_m: 60.0,
                    is_policy: false,
                    track: straight_track((1800.0, 200.0), crossing, 8.0, 10.0),
                    after_done: Vec::new(),
                    events: Vec::new(),
                },
            ],
            time_mark_interval_s: 20.0,
            safety_distance_m: Some(100.0),
        }
    }

    fn assert_close(actual: f64, expected: f64, tolerance: f64) {
        assert!(
            (actual - expected).abs() <= tolerance,
            "{actual} is not within {tolerance} of {expected}"
        );
    }

    /// Draws into memory with the same layout the file writers use, to learn where the plot
    /// landed.
    fn plot_pixels(d: &PathDiagram, width_px: u32) -> (DiagramLayout, PlotPixels) {
        ensure_font_registered().unwrap();
        let layout = DiagramLayout::compute(d, width_px).unwrap();
        let mut buffer = vec![0u8; (layout.width_px * layout.height_px * 3) as usize];
        let pixels = {
            let root = BitMapBackend::with_buffer(&mut buffer, (layout.width_px, layout.height_px))
                .into_drawing_area();
            draw_path_diagram(&root, d, &layout).unwrap()
        };
        (layout, pixels)
    }

    fn to_pixel(p: &PlotPixels, x_m: f64, y_m: f64) -> (u32, u32) {
        let e = p.extent;
        let w_px = f64::from(p.x_px.end - p.x_px.start);
        let h_px = f64::from(p.y_px.end - p.y_px.start);
        let col = f64::from(p.x_px.start) + (x_m - e.x_min_m) / e.width_m() * w_px;
        let row = f64::from(p.y_px.start) + (e.y_max_m - y_m) / e.height_m() * h_px;
        (col.round() as u32, row.round() as u32)
    }

    #[test]
    fn png_has_requested_width_equal_aspect_and_sandy_obstacles() {
        let d = two_vessel_diagram();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("diagram.png");
        write_path_diagram_png(&d, &path, 1000).unwrap();

        let (layout, plot) = plot_pixels(&d, 1000);
        let image = image::open(&path).unwrap().to_rgb8();
        assert_eq!(image.width(), 1000);
        assert_eq!(image.height(), layout.height_px);

        let x_px_per_m = f64::from(plot.x_px.end - plot.x_px.start) / plot.extent.width_m();
        let y_px_per_m = f64::from(plot.y_px.end - plot.y_px.start) / plot.extent.height_m();
        assert_close(x_px_per_m / y_px_per_m, 1.0, 0.005);

        // Halfway between centre and rim, south of the centre, nothing but the fill is drawn
        // (the first obstacle has no label).
        let o = &d.obstacles[0];
        let (col, row) = to_pixel(&plot, o.x_m, o.y_m - 0.5 * o.radius_m);
        let image::Rgb([r, g, b]) = *image.get_pixel(col, row);
        assert_eq!(RGBColor(r, g, b), OBSTACLE_FILL, "pixel at ({col}, {row})");

        // Open water far from everything shows the water fill (between grid lines), proving
        // the area is drawn too.
        let (col, row) = to_pixel(&plot, 150.0, 1400.0);
        let n_water = (col - 3..=col + 3)
            .flat_map(|c| (row - 3..=row + 3).map(move |r| (c, r)))
            .filter(|&(c, r)| image.get_pixel(c, r).0 == [WATER_FILL.0, WATER_FILL.1, WATER_FILL.2])
            .count();
        assert!(
            n_water >= 25,
            "only {n_water} of 49 pixels near ({col}, {row}) are water"
        );
    }

    #[test]
    fn svg_names_every_vessel_and_goal() {
        let d = two_vessel_diagram();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("diagram.svg");
        write_path_diagram_svg(&d, &path, 1000).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        let texts = crate::style::svg_texts(&svg);
        for text in [
            "Alpha",
            "Bravo",
            "DA",
            "DB",
            "Alpha (policy)",
            "Bravo (scripted)",
            "breakwater",
            "vessel collision",
            "Two vessels crossing",
        ] {
            assert!(
                texts.iter().any(|t| t == text),
                "svg lacks {text}: {texts:?}"
            );
        }
    }

    /// A vessel that kept its course after reaching its goal: the run after done is drawn in
    /// the lighter colour (pixels of it halfway along), the legend names it, and the plot
    /// grows to hold it.
    #[test]
    fn the_track_after_done_is_drawn_lighter_and_named_in_the_legend() {
        let mut d = two_vessel_diagram();
        let plain_extent = DiagramLayout::compute(&d, 1000).unwrap().extent;
        let last = *d.vessels[1].track.last().unwrap();
        // Bravo goes on north-west from the crossing point to (200, 1600), beyond the area.
        d.vessels[1].after_done = straight_track((last.x_m, last.y_m), (200.0, 1600.0), 8.0, 10.0)
            .into_iter()
            .map(|p| TrackPoint {
                t_s: p.t_s + last.t_s,
                ..p
            })
            .collect();
        let (layout, plot) = plot_pixels(&d, 1000);
        assert!(layout.extent.y_max_m > plain_extent.y_max_m);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("after.png");
        write_path_diagram_png(&d, &path, 1000).unwrap();
        let image = image::open(&path).unwrap().to_rgb8();
        let light = lighter(series_colour(1));
        let mid = (0.5 * (last.x_m + 200.0), 0.5 * (last.y_m + 1600.0));
        let (col, row) = to_pixel(&plot, mid.0, mid.1);
        let near = (col - 12..=col + 12)
            .flat_map(|c| (row - 12..=row + 12).map(move |r| (c, r)))
            .filter(|&(c, r)| image.get_pixel(c, r).0 == [light.0, light.1, light.2])
            .count();
        assert!(near > 0, "no after-done pixels near ({col}, {row})");
        let svg_path = dir.path().join("after.svg");
        write_path_diagram_svg(&d, &svg_path, 1000).unwrap();
        let texts = crate::style::svg_texts(&std::fs::read_to_string(&svg_path).unwrap());
        assert!(
            texts.iter().any(|t| t == "after done (kept course)"),
            "{texts:?}"
        );
    }

    #[test]
    fn missing_output_directory_is_an_error_naming_it() {
        let d = two_vessel_diagram();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("no-such-dir").join("diagram.png");
        let error = write_path_diagram_png(&d, &path, 1000).unwrap_err();
        assert!(
            matches!(error, RenderError::OutputDirMissing { .. }),
            "{error:?}"
        );
        assert!(error.to_string().contains("no-such-dir"), "{error}");
        assert!(!path.exists());
    }

    #[test]
    fn height_follows_the_area_aspect_and_tall_areas_are_capped() {
        let mut d = two_vessel_diagram();
        let (wide, _) = plot_pixels(&d, 1000);
        // The data extent is the 2000 x 1500 area plus 5 % of 2000 on each side.
        assert_close(
            f64::from(wide.plot_h_px) / f64::from(wide.plot_w_px),
            1700.0 / 2200.0,
            0.005,
        );

        d.area.y_max_m = 20_000.0;
        let tall = DiagramLayout::compute(&d, 1000).unwrap();
        assert!(f64::from(tall.plot_h_px) <= MAX_PLOT_HEIGHT_PER_IMAGE_WIDTH * 1000.0 + 1.0);
        assert!(tall.plot_w_px < wide.plot_w_px);
        assert_eq!(tall.unit, DistanceUnit::Kilometres);
        assert_eq!(wide.unit, DistanceUnit::Metres);
        assert_close(
            tall.px_per_m * tall.extent.width_m(),
            f64::from(tall.plot_w_px),
            1e-6,
        );
        assert_close(
            tall.px_per_m * tall.extent.height_m(),
            f64::from(tall.plot_h_px),
            1e-6,
        );
    }

    #[test]
    fn track_sampling_interpolates_position_and_heading_across_north() {
        let track = [
            TrackPoint {
                t_s: 0.0,
                x_m: 0.0,
                y_m: 0.0,
                heading_deg: 350.0,
            },
            TrackPoint {
                t_s: 10.0,
                x_m: 10.0,
                y_m: 20.0,
                heading_deg: 20.0,
            },
        ];
        let p = sample_track(&track, 5.0).unwrap();
        assert_close(p.x_m, 5.0, 1e-12);
        assert_close(p.y_m, 10.0, 1e-12);
        // Halfway along the 30° turn through north: 350 + 15 = 365 = 5.
        assert_close(p.heading_deg, 5.0, 1e-9);
        assert!(sample_track(&track, 10.5).is_none());
        assert!(sample_track(&track, -0.1).is_none());
    }

    #[test]
    fn time_marks_fall_on_multiples_after_the_start() {
        let track: Vec<TrackPoint> = (0..=19)
            .map(|i| TrackPoint {
                t_s: 5.0 * f64::from(i),
                x_m: f64::from(i),
                y_m: 0.0,
                heading_deg: 90.0,
            })
            .collect();
        let marks = time_marks(&track, 30.0);
        let ks: Vec<u64> = marks.iter().map(|(k, _)| *k).collect();
        assert_eq!(ks, vec![1, 2, 3]);
        assert_close(marks[2].1.x_m, 18.0, 1e-12);
    }

    #[test]
    fn shared_collision_events_are_drawn_once() {
        let mut d = two_vessel_diagram();
        let shared = d.vessels[0].events[0].clone();
        d.vessels[1].events.push(shared.clone());
        d.vessels[1].events.push(EventMark {
            kind: MarkKind::GoalReached,
            ..shared
        });
        let kinds: Vec<MarkKind> = distinct_events(&d).iter().map(|e| e.kind).collect();
        assert_eq!(
            kinds,
            vec![MarkKind::VesselCollision, MarkKind::GoalReached]
        );
    }

    #[test]
    fn time_labels_switch_to_minutes_for_long_passages() {
        assert_eq!(time_label(90.0), "90 s");
        assert_eq!(time_label(12_000.0), "200 min");
        assert_eq!(time_label(1_230.0), "20.5 min");
    }

    #[test]
    fn label_boxes_avoid_occupied_space() {
        let a = PixelBox::around((100, 100), 10);
        assert!(a.overlaps(&PixelBox::around((115, 100), 5)));
        assert!(!a.overlaps(&PixelBox::around((116, 100), 5)));
        let (_, _, pos, halo) = label_placement((100, 100), (10.0, 0.0), (40, 12), 2);
        assert_eq!(pos, (110, 100));
        assert_eq!(
            halo,
            PixelBox {
                left: 108,
                top: 93,
                right: 152,
                bottom: 107
            }
        );
        let turned = directions_around((10.0, 0.0));
        assert_eq!(turned.len(), 8);
        assert_close(turned[3].0, 0.0, 1e-9);
        assert_close(turned[3].1, 10.0, 1e-9);
        assert_close(turned[7].0, -10.0, 1e-9);
    }

    #[test]
    fn compass_heading_maps_to_pixel_directions() {
        let (x, y) = heading_px(0.0);
        assert_close(x, 0.0, 1e-12);
        assert_close(y, -1.0, 1e-12);
        let (x, y) = heading_px(90.0);
        assert_close(x, 1.0, 1e-12);
        assert_close(y, 0.0, 1e-12);
    }

    #[test]
    fn invalid_diagrams_are_rejected_with_the_offending_value() {
        let mut d = two_vessel_diagram();
        d.vessels[1].track[3].t_s = -1.0;
        let message = validate(&d).unwrap_err().to_string();
        assert!(
            message.contains("Bravo") && message.contains("track point 3"),
            "{message}"
        );

        let mut d = two_vessel_diagram();
        d.area.x_max_m = d.area.x_min_m;
        let message = validate(&d).unwrap_err().to_string();
        assert!(message.contains("is empty"), "{message}");

        let mut d = two_vessel_diagram();
        d.obstacles[1].y_m = f64::NAN;
        let message = validate(&d).unwrap_err().to_string();
        assert!(
            message.contains("obstacle 1") && message.contains("y_m"),
            "{message}"
        );

        let d = two_vessel_diagram();
        let error = DiagramLayout::compute(&d, 50).unwrap_err();
        assert!(error.to_string().contains("50 px"), "{error}");
    }

    #[test]
    fn kilometre_ticks_drop_trailing_zeros() {
        assert_eq!(DistanceUnit::Kilometres.format_tick(2500.0), "2.5");
        assert_eq!(DistanceUnit::Kilometres.format_tick(4000.0), "4");
        assert_eq!(DistanceUnit::Metres.format_tick(250.0), "250");
    }
}
