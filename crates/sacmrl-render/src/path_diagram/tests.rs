//! Path diagrams against their geometry: layout, legend, labels, track sampling, and images
//! that draw what the model holds.

use super::draw::{
    PlotPixels, distinct_events, heading_px, lighter, sample_track, time_label, time_marks,
};
use super::labels::{PixelBox, directions_around, label_placement};
use super::layout::DistanceUnit;
use super::*;
use crate::style::{OBSTACLE_FILL, WATER_FILL, series_colour};

/// A straight track from `from` to `to` at `speed_mps`, one point every `dt_s`.
fn straight_track(from: (f64, f64), to: (f64, f64), speed_mps: f64, dt_s: f64) -> Vec<TrackPoint> {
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
