//! Scenario files: the water area, static obstacles and each vessel's start, goal and controller.
//!
//! Format (TOML, units in the field names, unknown keys rejected):
//!
//! ```toml
//! name = "water-area-b"
//! description = "..."          # optional
//! max_duration_s = 2000.0      # optional; else the env config's max_steps
//!
//! [area]                       # the navigable rectangle; leaving it ends a vessel's episode
//! x_min_m = 0.0
//! x_max_m = 6000.0
//! y_min_m = 0.0
//! y_max_m = 6000.0
//!
//! [[obstacles]]                # circles: breakwaters, islands, reefs
//! name = "north breakwater"    # optional
//! x_m = 3000.0
//! y_m = 3500.0
//! radius_m = 200.0
//!
//! [[vessels]]
//! name = "R"
//! type = "coastal"             # a vessel type of the env config; default "coastal"
//! controller = "policy"        # policy | keep-course | goal-seeking | vo
//! x_m = 500.0
//! y_m = 500.0
//! heading_deg = 45.0           # compass: 0 = north, 90 = east
//! speed_mps = 6.0              # optional; default the type's service speed
//! goal_x_m = 5500.0
//! goal_y_m = 5500.0
//! goal_name = "DR"             # optional; default "D" + name
//! goal_radius_m = 150.0        # optional; default 150 m
//! ```

use serde::{Deserialize, Serialize};

use crate::config::{EnvConfig, VesselCollisionModel};
use crate::error::{Result, SimError};
use crate::units::deg_to_rad;

/// Who steers a vessel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Controller {
    /// A learning agent: its rudder comes from the actions passed to `step`.
    Policy,
    /// Keeps course and speed (rudder amidships).
    KeepCourse,
    /// Steers straight for its goal with a PD heading controller; ignores traffic.
    GoalSeeking,
    /// COLREGs-constrained velocity obstacles (`vo`): steers for its goal and avoids the
    /// vessels within sensor range and the obstacles by the rules; the same PD heading
    /// controller tracks its chosen course.
    Vo,
}

impl Controller {
    pub const NAMES: [&'static str; 4] = ["policy", "keep-course", "goal-seeking", "vo"];

    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "policy" => Ok(Self::Policy),
            "keep-course" => Ok(Self::KeepCourse),
            "goal-seeking" => Ok(Self::GoalSeeking),
            "vo" => Ok(Self::Vo),
            other => Err(SimError::UnknownName {
                what: "controller",
                name: other.to_string(),
                known: Self::NAMES.join(", "),
            }),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Policy => "policy",
            Self::KeepCourse => "keep-course",
            Self::GoalSeeking => "goal-seeking",
            Self::Vo => "vo",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaterArea {
    pub x_min_m: f64,
    pub x_max_m: f64,
    pub y_min_m: f64,
    pub y_max_m: f64,
}

impl WaterArea {
    pub fn contains(&self, x_m: f64, y_m: f64) -> bool {
        x_m >= self.x_min_m && x_m <= self.x_max_m && y_m >= self.y_min_m && y_m <= self.y_max_m
    }
    pub fn width_m(&self) -> f64 {
        self.x_max_m - self.x_min_m
    }
    pub fn height_m(&self) -> f64 {
        self.y_max_m - self.y_min_m
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    pub x_m: f64,
    pub y_m: f64,
    pub radius_m: f64,
}

impl Obstacle {
    pub fn label(&self, index: usize) -> String {
        self.name
            .clone()
            .unwrap_or_else(|| format!("obstacle {index}"))
    }
}

fn default_vessel_type() -> String {
    "coastal".to_string()
}
fn default_goal_radius_m() -> f64 {
    150.0
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VesselSpec {
    pub name: String,
    #[serde(rename = "type", default = "default_vessel_type")]
    pub vessel_type: String,
    pub controller: Controller,
    pub x_m: f64,
    pub y_m: f64,
    pub heading_deg: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_mps: Option<f64>,
    pub goal_x_m: f64,
    pub goal_y_m: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_name: Option<String>,
    #[serde(default = "default_goal_radius_m")]
    pub goal_radius_m: f64,
}

impl VesselSpec {
    pub fn goal_label(&self) -> String {
        self.goal_name
            .clone()
            .unwrap_or_else(|| format!("D{}", self.name))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub description: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_duration_s: Option<f64>,
    pub area: WaterArea,
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    pub vessels: Vec<VesselSpec>,
}

/// Line (1-based) of the `index`-th `[[table]]` header in a TOML text, for error messages.
fn array_table_line(text: &str, table: &str, index: usize) -> Option<usize> {
    let header = format!("[[{table}]]");
    text.lines()
        .enumerate()
        .filter(|(_, l)| l.trim_start().starts_with(&header))
        .nth(index)
        .map(|(n, _)| n + 1)
}

/// Line of `key = ...` inside the `index`-th `[[table]]`, falling back to the header line.
fn field_line(text: &str, table: &str, index: usize, key: &str) -> Option<usize> {
    let start = array_table_line(text, table, index)?;
    for (n, line) in text.lines().enumerate().skip(start) {
        let t = line.trim_start();
        if t.starts_with('[') {
            break;
        }
        if let Some(rest) = t.strip_prefix(key)
            && rest.trim_start().starts_with('=')
        {
            return Some(n + 1);
        }
    }
    Some(start)
}

impl Scenario {
    /// Parses and validates a scenario file's text. `source_name` (usually the path) and the
    /// line of the offending table or key appear in every error.
    pub fn from_toml_str(text: &str, source_name: &str, env: &EnvConfig) -> Result<Self> {
        let scenario: Scenario = toml::from_str(text).map_err(|e| SimError::Parse {
            source_name: source_name.to_string(),
            message: e.to_string(),
        })?;
        scenario.validate(env).map_err(|e| match e {
            SimError::InvalidScenario {
                field,
                message,
                line: None,
                ..
            } => {
                let line = locate(text, &field);
                SimError::InvalidScenario {
                    source_name: source_name.to_string(),
                    line,
                    field,
                    message,
                }
            }
            SimError::InvalidScenario {
                field,
                message,
                line,
                ..
            } => SimError::InvalidScenario {
                source_name: source_name.to_string(),
                line,
                field,
                message,
            },
            other => other,
        })?;
        Ok(scenario)
    }

    /// Serialises to TOML (what `sacmrl scenario sample` writes).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("a scenario always serialises to TOML")
    }

    /// Checks that the scenario is physically possible: positive sizes, every vessel and goal
    /// inside the area, no vessel starting inside an obstacle (with clearance) or within the
    /// collision distance of another vessel, known vessel types, unique names.
    pub fn validate(&self, env: &EnvConfig) -> Result<()> {
        let invalid = |field: String, message: String| SimError::InvalidScenario {
            source_name: self.name.clone(),
            line: None,
            field,
            message,
        };
        let a = &self.area;
        for (f, v) in [
            ("x_min_m", a.x_min_m),
            ("x_max_m", a.x_max_m),
            ("y_min_m", a.y_min_m),
            ("y_max_m", a.y_max_m),
        ] {
            if !v.is_finite() {
                return Err(invalid(format!("area.{f}"), format!("{v} is not finite")));
            }
        }
        if a.x_max_m <= a.x_min_m || a.y_max_m <= a.y_min_m {
            return Err(invalid("area".into(), format!("empty area {a:?}")));
        }
        if let Some(d) = self.max_duration_s
            && !(d.is_finite() && d > 0.0)
        {
            return Err(invalid(
                "max_duration_s".into(),
                format!("{d} must be positive"),
            ));
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            if !(o.x_m.is_finite() && o.y_m.is_finite()) {
                return Err(invalid(
                    format!("obstacles[{i}].x_m"),
                    "position is not finite".into(),
                ));
            }
            if !(o.radius_m.is_finite() && o.radius_m > 0.0) {
                return Err(invalid(
                    format!("obstacles[{i}].radius_m"),
                    format!("{} must be positive", o.radius_m),
                ));
            }
        }
        if self.vessels.is_empty() {
            return Err(invalid(
                "vessels".into(),
                "a scenario needs at least one vessel".into(),
            ));
        }
        if self.vessels.len() > 32 {
            return Err(invalid(
                "vessels".into(),
                format!("{} vessels, at most 32", self.vessels.len()),
            ));
        }
        for (i, v) in self.vessels.iter().enumerate() {
            let who = format!("vessels[{i}] (`{}`)", v.name);
            if self.vessels[..i].iter().any(|u| u.name == v.name) {
                return Err(invalid(
                    format!("{who}.name"),
                    "duplicate vessel name".into(),
                ));
            }
            let Some(t) = env.vessel_type(&v.vessel_type) else {
                return Err(invalid(
                    format!("{who}.type"),
                    format!(
                        "unknown vessel type `{}` (known: {})",
                        v.vessel_type,
                        env.vessel_types
                            .keys()
                            .cloned()
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            };
            for (f, x) in [
                ("x_m", v.x_m),
                ("y_m", v.y_m),
                ("heading_deg", v.heading_deg),
                ("goal_x_m", v.goal_x_m),
                ("goal_y_m", v.goal_y_m),
            ] {
                if !x.is_finite() {
                    return Err(invalid(format!("{who}.{f}"), format!("{x} is not finite")));
                }
            }
            if let Some(s) = v.speed_mps
                && !(s.is_finite() && s > 0.0 && s < 30.0)
            {
                return Err(invalid(
                    format!("{who}.speed_mps"),
                    format!("{s} must be in (0, 30) m/s"),
                ));
            }
            if !(v.goal_radius_m.is_finite() && v.goal_radius_m > 0.0) {
                return Err(invalid(
                    format!("{who}.goal_radius_m"),
                    format!("{} must be positive", v.goal_radius_m),
                ));
            }
            if !a.contains(v.x_m, v.y_m) {
                return Err(invalid(
                    format!("{who}.x_m"),
                    format!("start ({}, {}) is outside the area", v.x_m, v.y_m),
                ));
            }
            if !a.contains(v.goal_x_m, v.goal_y_m) {
                return Err(invalid(
                    format!("{who}.goal_x_m"),
                    format!("goal ({}, {}) is outside the area", v.goal_x_m, v.goal_y_m),
                ));
            }
            let clearance = env
                .collision
                .obstacle_clearance_m
                .unwrap_or(0.5 * t.length_m);
            for (j, o) in self.obstacles.iter().enumerate() {
                let d = ((v.x_m - o.x_m).powi(2) + (v.y_m - o.y_m).powi(2)).sqrt();
                if d < o.radius_m + clearance {
                    return Err(invalid(
                        format!("{who}.x_m"),
                        format!(
                            "starts inside obstacle `{}` (distance {:.1} m < radius {:.1} m + clearance {:.1} m)",
                            o.label(j),
                            d,
                            o.radius_m,
                            clearance
                        ),
                    ));
                }
                let dg = ((v.goal_x_m - o.x_m).powi(2) + (v.goal_y_m - o.y_m).powi(2)).sqrt();
                if dg < o.radius_m {
                    return Err(invalid(
                        format!("{who}.goal_x_m"),
                        format!(
                            "goal lies inside obstacle `{}` (distance {:.1} m < radius {:.1} m)",
                            o.label(j),
                            dg,
                            o.radius_m
                        ),
                    ));
                }
            }
        }
        for i in 0..self.vessels.len() {
            for j in (i + 1)..self.vessels.len() {
                if self.start_in_collision(env, i, j) {
                    let (vi, vj) = (&self.vessels[i], &self.vessels[j]);
                    let d = ((vi.x_m - vj.x_m).powi(2) + (vi.y_m - vj.y_m).powi(2)).sqrt();
                    return Err(invalid(
                        format!("vessels[{j}] (`{}`).x_m", vj.name),
                        format!(
                            "starts in collision with `{}` (separation {d:.1} m)",
                            vi.name
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    fn start_in_collision(&self, env: &EnvConfig, i: usize, j: usize) -> bool {
        let (vi, vj) = (&self.vessels[i], &self.vessels[j]);
        let (dx, dy) = (vj.x_m - vi.x_m, vj.y_m - vi.y_m);
        match env.collision.vessel_model {
            VesselCollisionModel::Circle => {
                dx * dx + dy * dy < env.collision.safety_distance_m.powi(2)
            }
            VesselCollisionModel::Domain => {
                let ti = &env.vessel_types[&vi.vessel_type];
                let tj = &env.vessel_types[&vj.vessel_type];
                let s = env.collision.domain_scale;
                crate::collision::in_domain(ti, s, deg_to_rad(vi.heading_deg), dx, dy)
                    || crate::collision::in_domain(tj, s, deg_to_rad(vj.heading_deg), -dx, -dy)
            }
        }
    }

    /// The scenario mirrored about the x-axis (y → −y): headings ψ → 180° − ψ. A mirrored
    /// scenario must give mirrored tracks with mirrored rudder commands.
    pub fn mirrored_about_x_axis(&self) -> Scenario {
        let mut m = self.clone();
        m.name = format!("{}-mirrored", self.name);
        m.area.y_min_m = -self.area.y_max_m;
        m.area.y_max_m = -self.area.y_min_m;
        for o in &mut m.obstacles {
            o.y_m = -o.y_m;
        }
        for v in &mut m.vessels {
            v.y_m = -v.y_m;
            v.goal_y_m = -v.goal_y_m;
            v.heading_deg = crate::units::wrap_360_deg(180.0 - v.heading_deg);
        }
        m
    }

    /// Replaces the controller of every `policy` vessel (e.g. to run a scripted baseline).
    pub fn with_policy_controller(&self, controller: Controller) -> Scenario {
        let mut s = self.clone();
        for v in &mut s.vessels {
            if v.controller == Controller::Policy {
                v.controller = controller;
            }
        }
        s
    }
}

/// Finds the line of a field path such as `vessels[1] (`G`).x_m` or `obstacles[0].radius_m`.
fn locate(text: &str, field: &str) -> Option<usize> {
    for table in ["vessels", "obstacles"] {
        if let Some(rest) = field.strip_prefix(table)
            && let Some(rest) = rest.strip_prefix('[')
        {
            let (idx, after) = rest.split_once(']')?;
            let index: usize = idx.parse().ok()?;
            let key = after.rsplit('.').next().unwrap_or("");
            return field_line(text, table, index, key);
        }
    }
    let key = field.split('.').next_back().unwrap_or(field);
    text.lines()
        .position(|l| {
            let t = l.trim_start();
            t.starts_with(&format!("[{key}]"))
                || t.strip_prefix(key)
                    .is_some_and(|r| r.trim_start().starts_with('='))
        })
        .map(|n| n + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_SHIPS: &str = r#"
name = "two"
[area]
x_min_m = 0.0
x_max_m = 4000.0
y_min_m = 0.0
y_max_m = 4000.0

[[obstacles]]
name = "rock"
x_m = 2000.0
y_m = 3000.0
radius_m = 100.0

[[vessels]]
name = "A"
controller = "policy"
x_m = 500.0
y_m = 2000.0
heading_deg = 90.0
goal_x_m = 3500.0
goal_y_m = 2000.0

[[vessels]]
name = "B"
controller = "keep-course"
x_m = 2000.0
y_m = 500.0
heading_deg = 0.0
goal_x_m = 2000.0
goal_y_m = 3500.0
"#;

    #[test]
    fn a_valid_file_parses_with_defaults_filled_in() {
        let env = EnvConfig::default();
        let s = Scenario::from_toml_str(TWO_SHIPS, "two.toml", &env).unwrap();
        assert_eq!(s.vessels.len(), 2);
        assert_eq!(s.vessels[0].vessel_type, "coastal");
        assert_eq!(s.vessels[0].goal_radius_m, 150.0);
        assert_eq!(s.vessels[1].controller, Controller::KeepCourse);
        assert_eq!(s.vessels[0].goal_label(), "DA");
        // round trip through the writer
        let again = Scenario::from_toml_str(&s.to_toml_string(), "again", &env).unwrap();
        assert_eq!(again, s);
    }

    #[test]
    fn unknown_field_error_names_file_line_and_field() {
        let text = TWO_SHIPS.replace("heading_deg = 0.0", "heading = 0.0");
        let err = Scenario::from_toml_str(&text, "bad.toml", &EnvConfig::default())
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("bad.toml"), "{err}");
        assert!(err.contains("heading"), "{err}");
        let line = text
            .lines()
            .position(|l| l.starts_with("heading ="))
            .unwrap()
            + 1;
        assert!(err.contains(&format!("line {line}")), "{err}");
    }

    #[test]
    fn vessel_inside_obstacle_is_an_error_with_line() {
        let text = TWO_SHIPS.replace("x_m = 500.0\ny_m = 2000.0", "x_m = 2000.0\ny_m = 2950.0");
        let err = Scenario::from_toml_str(&text, "rock.toml", &EnvConfig::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("inside obstacle `rock`"), "{err}");
        assert!(err.contains("vessels[0]"), "{err}");
        let vessels_start = text.lines().position(|l| l == "[[vessels]]").unwrap();
        let line = vessels_start
            + text
                .lines()
                .skip(vessels_start)
                .position(|l| l == "x_m = 2000.0")
                .unwrap()
            + 1;
        assert!(err.contains(&format!("line {line}")), "{err}");
    }

    #[test]
    fn vessels_starting_in_collision_are_an_error() {
        let text = TWO_SHIPS.replace("x_m = 2000.0\ny_m = 500.0", "x_m = 550.0\ny_m = 2050.0");
        let err = Scenario::from_toml_str(&text, "c.toml", &EnvConfig::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("starts in collision with `A`"), "{err}");
    }

    #[test]
    fn wrong_type_and_unknown_controller_are_errors() {
        let text = TWO_SHIPS.replace("controller = \"keep-course\"", "controller = \"autopilot\"");
        let err = Scenario::from_toml_str(&text, "c.toml", &EnvConfig::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("autopilot"), "{err}");
        let text = TWO_SHIPS.replacen("name = \"B\"", "name = \"B\"\ntype = \"submarine\"", 1);
        let err = Scenario::from_toml_str(&text, "c.toml", &EnvConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("unknown vessel type `submarine`") && err.contains("type"),
            "{err}"
        );
    }

    #[test]
    fn mirroring_twice_is_the_identity() {
        let env = EnvConfig::default();
        let s = Scenario::from_toml_str(TWO_SHIPS, "two.toml", &env).unwrap();
        let m = s.mirrored_about_x_axis();
        assert_eq!(m.vessels[0].heading_deg, 90.0);
        assert_eq!(m.vessels[1].heading_deg, 180.0);
        m.validate(&env).unwrap();
        let mm = m.mirrored_about_x_axis();
        assert_eq!(mm.vessels, s.vessels);
        assert_eq!(mm.obstacles, s.obstacles);
    }
}
