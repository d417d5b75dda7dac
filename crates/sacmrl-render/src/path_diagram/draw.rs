//! Drawing: the water area, obstacles, tracks with hull and time marks, event glyphs and the
//! legend, onto any plotters backend.

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};

use crate::style::{
    GOAL_REACHED, GRID_BOLD, GRID_LIGHT, OBSTACLE_BORDER, OBSTACLE_COLLISION, OBSTACLE_FILL,
    OUT_OF_AREA, TEXT, VESSEL_COLLISION, WATER_BORDER, WATER_FILL, anchored, format_number, px,
    series_colour, text_style,
};

use super::labels::{PendingLabel, PixelBox, directions_around, place_and_draw_labels};
use super::layout::{DiagramLayout, Extent, LEGEND_TEXT_SIZE, LegendSample};
use super::*;

/// Position and heading at time `t_s`, linearly interpolated (heading along the shorter arc);
/// `None` outside the track's time span.
pub(super) fn sample_track(track: &[TrackPoint], t_s: f64) -> Option<TrackPoint> {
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
pub(super) fn time_marks(track: &[TrackPoint], interval_s: f64) -> Vec<(u64, TrackPoint)> {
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
pub(super) fn lighter(c: RGBColor) -> RGBColor {
    let blend = |v: u8| (f64::from(v) + 0.55 * (255.0 - f64::from(v))).round() as u8;
    RGBColor(blend(c.0), blend(c.1), blend(c.2))
}

/// Unit pixel vector (x right, y down) of a compass heading.
pub(super) fn heading_px(heading_deg: f64) -> (f64, f64) {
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
pub(super) fn time_label(t_s: f64) -> String {
    if t_s.abs() < 1000.0 {
        format!("{} s", format_number(t_s, 1))
    } else {
        format!("{} min", format_number(t_s / 60.0, 1))
    }
}

/// Every event once: a collision between two vessels is usually recorded in both vessels'
/// lists with the same time, place and label, and drawing it twice would double its label.
pub(super) fn distinct_events(d: &PathDiagram) -> Vec<&EventMark> {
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
pub(super) struct PlotPixels {
    pub(super) x_px: std::ops::Range<i32>,
    pub(super) y_px: std::ops::Range<i32>,
    pub(super) extent: Extent,
}

pub(super) type DrawResult<T, DB> =
    Result<T, DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

pub(super) fn draw_path_diagram<DB: DrawingBackend>(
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

fn event_colour(kind: MarkKind) -> RGBColor {
    match kind {
        MarkKind::VesselCollision => VESSEL_COLLISION,
        MarkKind::ObstacleCollision => OBSTACLE_COLLISION,
        MarkKind::OutOfArea => OUT_OF_AREA,
        MarkKind::GoalReached => GOAL_REACHED,
    }
}

pub(super) fn offset(at: (i32, i32), dx: i32, dy: i32) -> (i32, i32) {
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
