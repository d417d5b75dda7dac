//! Path diagrams in the style of the paper's Fig. 7: the water area, sandy obstacles, each
//! vessel's start, goal and track with hull markers, event marks and a legend.
//!
//! Coordinates are metres, x east and y north; the plot keeps one metre the same number of
//! pixels on both axes, so the image height follows from the area's aspect ratio.
//!
//! This file holds the model (`PathDiagram` and its parts), its validation and the two
//! writers; `layout` decides the pixel geometry and the legend before anything is drawn,
//! `draw` draws onto any plotters backend, `labels` places labels where they overlap nothing.

mod draw;
mod labels;
mod layout;
#[cfg(test)]
mod tests;

use std::path::Path;

use plotters::prelude::*;

use crate::bitmap_text::BitmapBackendWithText;
use crate::error::{RenderError, check_output_dir, draw_error};
use crate::font::ensure_font_registered;

use draw::draw_path_diagram;
use layout::DiagramLayout;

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
