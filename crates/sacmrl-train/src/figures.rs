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
            let mut after_done = Vec::new();
            let mut events = Vec::new();
            let mut done = false;
            for f in &record.frames {
                let view = &f.vessels[v];
                let point = TrackPoint {
                    t_s: f.t_s,
                    x_m: view.x_m,
                    y_m: view.y_m,
                    heading_deg: view.heading_deg,
                };
                if done {
                    // Done vessels that keep their course (`done_vessels = "keep-course"`)
                    // go on moving; removed and held ones stay where they finished.
                    after_done.push(point);
                    continue;
                }
                track.push(point);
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
            let end = track.last().copied();
            let moved = after_done.iter().any(|p: &TrackPoint| {
                end.is_some_and(|e| (p.x_m - e.x_m).hypot(p.y_m - e.y_m) > 1.0)
            });
            if !moved {
                after_done.clear();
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
                after_done,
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
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePoint {
    /// Episodes so far (the x axis).
    pub episodes: f64,
    pub mean_return: f64,
    pub collision_rate: f64,
    pub success_rate: f64,
    /// Per task family of a multi-family generator (`mixed`), in the generator's order:
    /// (family, collision rate, success rate) of the update's batch; NaN rates where the batch
    /// had no task of the family. Empty for a single-family generator.
    pub families: Vec<(String, f64, f64)>,
}

impl From<&crate::Progress> for CurvePoint {
    fn from(p: &crate::Progress) -> Self {
        Self {
            episodes: p.episodes as f64,
            mean_return: p.mean_return,
            collision_rate: p.collision_rate,
            success_rate: p.success_rate,
            families: p
                .families
                .iter()
                .map(|f| (f.family.clone(), f.collision_rate, f.success_rate))
                .collect(),
        }
    }
}

/// The figure files [`training_curves`] writes into a run directory (`families.png/svg` only
/// for a multi-family generator).
pub const TRAINING_CURVE_FILES: [&str; 4] = [
    "training.png",
    "training.svg",
    "collision_rate.png",
    "collision_rate.svg",
];

/// Fig. 4-style curves of a run: `training.png/svg` (mean meta-rollout return per update with a
/// moving average and ±1 std band), `collision_rate.png/svg` (collision and success rates) and,
/// for a multi-family generator, `families.png/svg` (collision and success rate per family,
/// moving averages over the updates whose batch had a task of the family). Each file is drawn under a temporary name and renamed into place, so a reader never sees a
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
    let family_names: Vec<String> = points
        .last()
        .map(|p| p.families.iter().map(|f| f.0.clone()).collect())
        .unwrap_or_default();
    let mut family_series = Vec::new();
    for (k, name) in family_names.iter().enumerate() {
        let pick = |rate: fn(&(String, f64, f64)) -> f64| -> Vec<(f64, f64)> {
            points
                .iter()
                .filter_map(|p| p.families.get(k).map(|f| (p.episodes, rate(f))))
                .filter(|(_, r)| r.is_finite())
                .collect()
        };
        for (what, series) in [("collision", pick(|f| f.1)), ("success", pick(|f| f.2))] {
            if series.len() >= 2 {
                let w = (series.len() / 10).clamp(1, 50);
                family_series.push(Series {
                    name: format!("{name} {what}"),
                    points: moving_average(&series, w),
                    band: None,
                });
            }
        }
    }
    let families_chart = LineChart {
        title: "collision and success rate per task family".into(),
        x_label: "episodes".into(),
        y_label: "share of the family's episodes".into(),
        series: family_series,
    };
    let mut charts = vec![
        (&returns_chart, "training"),
        (&rates_chart, "collision_rate"),
    ];
    if !families_chart.series.is_empty() {
        charts.push((&families_chart, "families"));
    }
    for (chart, stem) in charts {
        for ext in ["png", "svg"] {
            // Through a path: the PNG encoder picks its format by the temporary's extension.
            let dst = out_dir.join(format!("{stem}.{ext}"));
            sacmrl_fs::write_atomic_via_path(&dst, |tmp| {
                let drawn = if ext == "png" {
                    write_line_chart_png(chart, tmp, 1000, 600)
                } else {
                    write_line_chart_svg(chart, tmp, 1000, 600)
                };
                drawn.map_err(|e| std::io::Error::other(e.to_string()))
            })
            .map_err(|e| crate::checkpoint::io_err(&dst, e))?;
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

    /// Two goal-seeking vessels far apart, A with a 1 km route, B with a 4 km one: A is done
    /// long before the episode ends. With `done_vessels = "keep-course"` its diagram track
    /// stops at the goal and the rest of its run (on past the goal) is the after-done part;
    /// a removed vessel has none.
    #[test]
    fn a_vessel_that_keeps_moving_after_it_is_done_gets_its_after_done_track() {
        use sacmrl_sim::config::DoneVessels;
        use sacmrl_sim::episode::{amidships, run_episode};
        use sacmrl_sim::scenario::{Scenario, VesselSpec, WaterArea};
        use sacmrl_sim::{Controller, EnvConfig};
        let vessel = |name: &str, x_m: f64, goal_y_m: f64| VesselSpec {
            name: name.into(),
            vessel_type: "coastal".into(),
            controller: Controller::Policy,
            x_m,
            y_m: 0.0,
            heading_deg: 0.0,
            speed_mps: None,
            goal_x_m: x_m,
            goal_y_m,
            goal_name: None,
            goal_radius_m: 150.0,
        };
        let scenario = std::sync::Arc::new(Scenario {
            name: "two routes".into(),
            description: String::new(),
            max_duration_s: None,
            area: WaterArea {
                x_min_m: -1000.0,
                x_max_m: 4000.0,
                y_min_m: -1000.0,
                y_max_m: 6000.0,
            },
            obstacles: Vec::new(),
            vessels: vec![vessel("A", 0.0, 1000.0), vessel("B", 3000.0, 4000.0)],
        });
        let diagram = |done_vessels| {
            let env = EnvConfig {
                done_vessels,
                ..EnvConfig::default()
            };
            let rec = run_episode(
                &env,
                scenario.clone(),
                Some(Controller::GoalSeeking),
                &mut amidships,
            )
            .unwrap();
            super::path_diagram(&rec, "t")
        };
        let keep = diagram(DoneVessels::KeepCourse);
        let a = &keep.vessels[0];
        let end = a.track.last().unwrap();
        assert!((850.0..850.0 + 6.17 * 5.0).contains(&end.y_m), "{end:?}");
        let last = a.after_done.last().unwrap();
        // B needs about 3850 / 6.17 = 624 s; A sails on north for the ~460 s after its goal.
        assert!(last.y_m > end.y_m + 2000.0, "{last:?}");
        assert!(keep.vessels[1].after_done.is_empty());
        let removed = diagram(DoneVessels::Remove);
        assert!(removed.vessels[0].after_done.is_empty());
        assert_eq!(removed.vessels[0].track, keep.vessels[0].track);
    }
}
