//! The path diagram of recorded frames as RGB pixels (the drawing is `sacmrl-render`'s, the
//! same as `sacmrl simulate`'s path.png).

use sacmrl_render::{
    AreaRect, EventMark, MarkKind, ObstacleCircle, PathDiagram, TrackPoint, VesselTrack,
};
use sacmrl_sim::env::VesselStatus;
use sacmrl_sim::episode::Frame;
use sacmrl_sim::{Controller, Outcome, Scenario};

/// The diagram of `frames` of `scenario`.
fn diagram(scenario: &Scenario, frames: &[Frame], title: &str) -> PathDiagram {
    let vessels = scenario
        .vessels
        .iter()
        .enumerate()
        .map(|(v, spec)| {
            let mut track = Vec::new();
            let mut events = Vec::new();
            for f in frames {
                let Some(view) = f.vessels.get(v) else {
                    continue;
                };
                track.push(TrackPoint {
                    t_s: f.t_s,
                    x_m: view.x_m,
                    y_m: view.y_m,
                    heading_deg: view.heading_deg,
                });
                if let VesselStatus::Done(o) = view.status {
                    let kind = match o {
                        Outcome::Goal => Some(MarkKind::GoalReached),
                        Outcome::VesselCollision => Some(MarkKind::VesselCollision),
                        Outcome::ObstacleCollision => Some(MarkKind::ObstacleCollision),
                        Outcome::OutOfArea => Some(MarkKind::OutOfArea),
                        Outcome::Timeout => None,
                    };
                    if let Some(kind) = kind {
                        events.push(EventMark {
                            t_s: f.t_s,
                            x_m: view.x_m,
                            y_m: view.y_m,
                            kind,
                            label: None,
                        });
                    }
                    break;
                }
            }
            VesselTrack {
                name: spec.name.clone(),
                goal_name: spec.goal_label(),
                start_x_m: spec.x_m,
                start_y_m: spec.y_m,
                goal_x_m: spec.goal_x_m,
                goal_y_m: spec.goal_y_m,
                goal_radius_m: spec.goal_radius_m,
                is_policy: spec.controller == Controller::Policy,
                track,
                after_done: Vec::new(),
                events,
            }
        })
        .collect();
    PathDiagram {
        title: title.to_string(),
        area: AreaRect {
            x_min_m: scenario.area.x_min_m,
            x_max_m: scenario.area.x_max_m,
            y_min_m: scenario.area.y_min_m,
            y_max_m: scenario.area.y_max_m,
        },
        obstacles: scenario
            .obstacles
            .iter()
            .map(|o| ObstacleCircle {
                x_m: o.x_m,
                y_m: o.y_m,
                radius_m: o.radius_m,
                label: None,
            })
            .collect(),
        vessels,
        time_mark_interval_s: 100.0,
        safety_distance_m: None,
    }
}

/// Height, width and RGB bytes (row-major) of the diagram, `width_px` wide.
pub fn rgb(
    scenario: &Scenario,
    frames: &[Frame],
    title: &str,
    width_px: u32,
) -> Result<(usize, usize, Vec<u8>), String> {
    let d = diagram(scenario, frames, title);
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let file = dir.path().join("path.png");
    sacmrl_render::write_path_diagram_png(&d, &file, width_px).map_err(|e| e.to_string())?;
    let img = image::open(&file).map_err(|e| e.to_string())?.to_rgb8();
    let (w, h) = img.dimensions();
    Ok((h as usize, w as usize, img.into_raw()))
}
