//! Figures: recorded episodes as path diagrams (Fig. 7) and training curves (Fig. 4).

use sacmrl_render::{
    AreaRect, EventMark, MarkKind, ObstacleCircle, PathDiagram, TrackPoint, VesselTrack,
};
use sacmrl_sim::env::VesselStatus;
use sacmrl_sim::episode::EpisodeRecord;
use sacmrl_sim::{Controller, Outcome};

pub fn path_diagram(record: &EpisodeRecord, title: &str) -> PathDiagram {
    let s = &record.scenario;
    let vessels = s
        .vessels
        .iter()
        .enumerate()
        .map(|(v, spec)| {
            let mut track = Vec::new();
            let mut events = Vec::new();
            let mut done = false;
            for f in &record.frames {
                let view = &f.vessels[v];
                if done {
                    break;
                }
                track.push(TrackPoint {
                    t_s: f.t_s,
                    x_m: view.x_m,
                    y_m: view.y_m,
                    heading_deg: view.heading_deg,
                });
                if let VesselStatus::Done(o) = view.status {
                    done = true;
                    let kind = match o {
                        Outcome::Goal => Some(MarkKind::GoalReached),
                        Outcome::VesselCollision => Some(MarkKind::VesselCollision),
                        Outcome::ObstacleCollision => Some(MarkKind::ObstacleCollision),
                        Outcome::OutOfArea => Some(MarkKind::OutOfArea),
                        Outcome::Timeout => None,
                    };
                    if let Some(kind) = kind {
                        let label = record.summary.vessels[v]
                            .collided_with
                            .as_ref()
                            .map(|w| format!("{} × {w}", spec.name));
                        events.push(EventMark {
                            t_s: f.t_s,
                            x_m: view.x_m,
                            y_m: view.y_m,
                            kind,
                            label,
                        });
                    }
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
                is_policy: spec.controller == Controller::Policy
                    && record.controller_override.is_none(),
                track,
                events,
            }
        })
        .collect();
    PathDiagram {
        title: title.to_string(),
        area: AreaRect {
            x_min_m: s.area.x_min_m,
            x_max_m: s.area.x_max_m,
            y_min_m: s.area.y_min_m,
            y_max_m: s.area.y_max_m,
        },
        obstacles: obstacle_circles(&s.obstacles),
        vessels,
        time_mark_interval_s: 100.0,
        safety_distance_m: None,
    }
}

/// The name of the group an obstacle belongs to: `west breakwater 3` → `west breakwater`,
/// `bank 2.1` → `bank 2`.
fn obstacle_group_label(name: &str) -> String {
    let trimmed = name.trim_end_matches(|c: char| c.is_ascii_digit());
    let trimmed = trimmed.strip_suffix('.').unwrap_or(trimmed);
    trimmed.trim_end().to_string()
}

/// Obstacles drawn as circles; a breakwater written as a row of circles named `west breakwater 1`,
/// `west breakwater 2`, ... is labelled once, by its group name.
fn obstacle_circles(obstacles: &[sacmrl_sim::scenario::Obstacle]) -> Vec<ObstacleCircle> {
    let mut seen = std::collections::BTreeSet::new();
    obstacles
        .iter()
        .map(|o| {
            let label = o.name.as_ref().and_then(|n| {
                let base = obstacle_group_label(n);
                seen.insert(base.clone()).then_some(base)
            });
            ObstacleCircle {
                x_m: o.x_m,
                y_m: o.y_m,
                radius_m: o.radius_m,
                label,
            }
        })
        .collect()
}

/// One point of the training curves: a row of `training.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// Episodes so far (the x axis).
    pub episodes: f64,
    pub mean_return: f64,
    pub collision_rate: f64,
    pub success_rate: f64,
}

impl From<&crate::Progress> for CurvePoint {
    fn from(p: &crate::Progress) -> Self {
        Self {
            episodes: p.episodes as f64,
            mean_return: p.mean_return,
            collision_rate: p.collision_rate,
            success_rate: p.success_rate,
        }
    }
}

/// The figure files [`training_curves`] writes into a run directory.
pub const TRAINING_CURVE_FILES: [&str; 4] = [
    "training.png",
    "training.svg",
    "collision_rate.png",
    "collision_rate.svg",
];

/// Fig. 4-style curves of a run: `training.png/svg` (mean meta-rollout return per update with a
/// moving average and ±1 std band) and `collision_rate.png/svg` (collision and success rates).
/// Each file is drawn under a temporary name and renamed into place, so a reader never sees a
/// half-written figure. Fewer than two points draw nothing.
pub fn training_curves(
    points: &[CurvePoint],
    out_dir: &std::path::Path,
) -> Result<(), crate::TrainError> {
    use sacmrl_render::{
        LineChart, Series, moving_average, moving_std_band, write_line_chart_png,
        write_line_chart_svg,
    };
    if points.len() < 2 {
        return Ok(());
    }
    let window = (points.len() / 10).clamp(1, 50);
    let returns: Vec<(f64, f64)> = points.iter().map(|p| (p.episodes, p.mean_return)).collect();
    let returns_chart = LineChart {
        title: "meta-training return".into(),
        x_label: "episodes".into(),
        y_label: "mean meta-rollout return".into(),
        series: vec![
            Series {
                name: "per update".into(),
                points: returns.clone(),
                band: None,
            },
            Series {
                name: format!("moving average ({window})"),
                points: moving_average(&returns, window),
                band: Some(moving_std_band(&returns, window)),
            },
        ],
    };
    let collisions: Vec<(f64, f64)> = points
        .iter()
        .map(|p| (p.episodes, p.collision_rate))
        .collect();
    let successes: Vec<(f64, f64)> = points
        .iter()
        .map(|p| (p.episodes, p.success_rate))
        .collect();
    let rates_chart = LineChart {
        title: "collision and success rate".into(),
        x_label: "episodes".into(),
        y_label: "share of episodes".into(),
        series: vec![
            Series {
                name: "collision rate".into(),
                points: moving_average(&collisions, window),
                band: None,
            },
            Series {
                name: "success rate".into(),
                points: moving_average(&successes, window),
                band: None,
            },
        ],
    };
    for (chart, stem) in [
        (&returns_chart, "training"),
        (&rates_chart, "collision_rate"),
    ] {
        for ext in ["png", "svg"] {
            // The temporary name keeps the extension: the PNG encoder goes by it.
            let tmp = out_dir.join(format!(".{stem}.tmp.{ext}"));
            let dst = out_dir.join(format!("{stem}.{ext}"));
            if ext == "png" {
                write_line_chart_png(chart, &tmp, 1000, 600)?;
            } else {
                write_line_chart_svg(chart, &tmp, 1000, 600)?;
            }
            std::fs::rename(&tmp, &dst).map_err(|e| crate::checkpoint::io_err(&dst, e))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::obstacle_group_label;

    #[test]
    fn obstacle_groups_drop_their_numbering() {
        assert_eq!(obstacle_group_label("west breakwater 3"), "west breakwater");
        assert_eq!(obstacle_group_label("bank 2.11"), "bank 2");
        assert_eq!(obstacle_group_label("rock"), "rock");
    }
}
