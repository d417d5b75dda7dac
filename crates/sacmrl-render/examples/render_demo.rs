//! Writes demo figures (a three-vessel path diagram in metres, a larger one in kilometres and a
//! reward chart) into a directory, for checking the look by eye:
//! `cargo run -p sacmrl-render --example render_demo -- /tmp`.

use std::error::Error;
use std::path::PathBuf;

use sacmrl_render::{
    AreaRect, EventMark, LineChart, MarkKind, ObstacleCircle, PathDiagram, Series, TrackPoint,
    VesselTrack, moving_average, moving_std_band, write_line_chart_png, write_line_chart_svg,
    write_path_diagram_png, write_path_diagram_svg,
};

/// A track from `from` to `to` bending sideways by `bend_m` at mid-way, one point every `dt_s`,
/// with headings taken from the direction of travel.
fn bent_track(
    from: (f64, f64),
    to: (f64, f64),
    bend_m: f64,
    speed_mps: f64,
    dt_s: f64,
) -> Vec<TrackPoint> {
    let (dx, dy) = (to.0 - from.0, to.1 - from.1);
    let length_m = dx.hypot(dy);
    let (nx, ny) = (-dy / length_m, dx / length_m);
    let n_steps = (length_m / (speed_mps * dt_s)).ceil() as usize;
    let position = |frac: f64| {
        let side_m = bend_m * (std::f64::consts::PI * frac).sin();
        (
            from.0 + frac * dx + side_m * nx,
            from.1 + frac * dy + side_m * ny,
        )
    };
    (0..=n_steps)
        .map(|i| {
            let frac = i as f64 / n_steps as f64;
            let (x_m, y_m) = position(frac);
            let (ax, ay) = position((frac + 1e-3).min(1.0));
            let (bx, by) = position((frac - 1e-3).max(0.0));
            TrackPoint {
                t_s: i as f64 * dt_s,
                x_m,
                y_m,
                heading_deg: (ax - bx).atan2(ay - by).to_degrees().rem_euclid(360.0),
            }
        })
        .collect()
}

fn vessel(
    name: &str,
    start: (f64, f64),
    goal: (f64, f64),
    bend_m: f64,
    is_policy: bool,
) -> VesselTrack {
    VesselTrack {
        name: name.to_string(),
        goal_name: format!("D{name}"),
        start_x_m: start.0,
        start_y_m: start.1,
        goal_x_m: goal.0,
        goal_y_m: goal.1,
        goal_radius_m: 60.0,
        is_policy,
        track: bent_track(start, goal, bend_m, 6.0, 5.0),
        after_done: Vec::new(),
        events: Vec::new(),
    }
}

fn harbour_diagram() -> PathDiagram {
    let mut r = vessel("R", (250.0, 300.0), (2700.0, 1650.0), 180.0, true);
    let mut g = vessel("G", (2750.0, 350.0), (300.0, 1700.0), -150.0, true);
    let mut w = vessel("W", (1500.0, 1900.0), (1450.0, 150.0), 0.0, false);
    if let Some(last) = r.track.last() {
        r.events.push(EventMark {
            t_s: last.t_s,
            x_m: last.x_m,
            y_m: last.y_m,
            kind: MarkKind::GoalReached,
            label: None,
        });
    }
    // G and W meet where G crosses W's north-south track (x ≈ 1475 m).
    let meeting = g
        .track
        .iter()
        .copied()
        .min_by(|a, b| (a.x_m - 1475.0).abs().total_cmp(&(b.x_m - 1475.0).abs()))
        .expect("bent_track always returns at least the start point");
    for v in [&mut g, &mut w] {
        v.events.push(EventMark {
            t_s: meeting.t_s,
            x_m: meeting.x_m,
            y_m: meeting.y_m,
            kind: MarkKind::VesselCollision,
            label: Some(format!("{:.0} s", meeting.t_s)),
        });
    }
    w.events.push(EventMark {
        t_s: 300.0,
        x_m: 1450.0,
        y_m: 60.0,
        kind: MarkKind::OutOfArea,
        label: None,
    });
    PathDiagram {
        title: "Water Area B: SACMRL, 3 vessels".to_string(),
        area: AreaRect {
            x_min_m: 0.0,
            x_max_m: 3000.0,
            y_min_m: 100.0,
            y_max_m: 2000.0,
        },
        obstacles: vec![
            ObstacleCircle {
                x_m: 900.0,
                y_m: 1000.0,
                radius_m: 220.0,
                label: Some("breakwater W".to_string()),
            },
            ObstacleCircle {
                x_m: 2100.0,
                y_m: 1050.0,
                radius_m: 200.0,
                label: Some("breakwater E".to_string()),
            },
            ObstacleCircle {
                x_m: 1500.0,
                y_m: 450.0,
                radius_m: 80.0,
                label: None,
            },
        ],
        vessels: vec![r, g, w],
        time_mark_interval_s: 30.0,
        safety_distance_m: Some(120.0),
    }
}

fn open_sea_diagram() -> PathDiagram {
    let mut a = vessel(
        "OS-1",
        (1_000.0, 2_000.0),
        (17_000.0, 11_000.0),
        900.0,
        true,
    );
    let b = vessel(
        "OS-2",
        (16_000.0, 1_500.0),
        (2_000.0, 11_500.0),
        -600.0,
        false,
    );
    for p in a.track.iter_mut() {
        p.t_s *= 4.0;
    }
    PathDiagram {
        title: "Open sea, 18 km x 13 km".to_string(),
        area: AreaRect {
            x_min_m: 0.0,
            x_max_m: 18_000.0,
            y_min_m: 0.0,
            y_max_m: 13_000.0,
        },
        obstacles: vec![ObstacleCircle {
            x_m: 9_000.0,
            y_m: 6_500.0,
            radius_m: 900.0,
            label: Some("island".to_string()),
        }],
        vessels: vec![a, b],
        time_mark_interval_s: 600.0,
        safety_distance_m: None,
    }
}

fn reward_chart() -> LineChart {
    // A deterministic noisy learning curve: a saturating rise plus an irrational-frequency wiggle.
    let curve = |rate: f64, ceiling: f64, seed: f64| -> Vec<(f64, f64)> {
        (0..4000)
            .map(|i| {
                let episode = f64::from(i);
                let trend = -600.0 + (ceiling + 600.0) * (1.0 - (-episode * rate).exp());
                let noise = 90.0 * ((episode * 1.618 + seed).sin() * (episode * 0.377).cos());
                (episode, trend + noise)
            })
            .collect()
    };
    let algorithms = [
        ("SACMRL (ours)", 0.0016, 120.0, 0.0),
        ("MSCCADRL", 0.0011, 40.0, 1.0),
        ("TRPO", 0.0008, -60.0, 2.0),
        ("MA2CL", 0.0010, 0.0, 3.0),
    ];
    LineChart {
        title: "Meta-training reward (moving average of 100 episodes)".to_string(),
        x_label: "Episode".to_string(),
        y_label: "Average cumulative reward".to_string(),
        series: algorithms
            .iter()
            .map(|&(name, rate, ceiling, seed)| {
                let raw = curve(rate, ceiling, seed);
                Series {
                    name: name.to_string(),
                    points: moving_average(&raw, 100),
                    band: Some(moving_std_band(&raw, 100)),
                }
            })
            .collect(),
    }
}

fn main() -> Result<(), Box<dyn Error>> {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .ok_or("usage: render_demo <output directory>")?,
    );
    write_path_diagram_png(&harbour_diagram(), &dir.join("render-demo.png"), 1000)?;
    write_path_diagram_svg(&harbour_diagram(), &dir.join("render-demo.svg"), 1000)?;
    write_path_diagram_png(&open_sea_diagram(), &dir.join("render-demo-km.png"), 1000)?;
    write_line_chart_png(&reward_chart(), &dir.join("render-chart.png"), 1000, 600)?;
    write_line_chart_svg(&reward_chart(), &dir.join("render-chart.svg"), 1000, 600)?;
    write_path_diagram_png(&harbour_diagram(), &dir.join("render-demo-small.png"), 500)?;
    println!(
        "wrote render-demo.png/.svg, render-demo-km.png, render-chart.png/.svg in {}",
        dir.display()
    );
    Ok(())
}
