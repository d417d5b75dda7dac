//! The observation vector of one vessel: the paper's Eq. 2 plus what a policy needs to avoid
//! obstacles and moving ships. Fixed size, own-frame, normalised, with masks.
//!
//! Own frame: "ahead" is along the heading, "starboard" is 90° clockwise from it. D is
//! `distance_scale_m`, S is `speed_scale_mps`, τ is `time_scale_s`. Every feature is clipped to
//! [−clip, clip].
//!
//! | index | feature | source |
//! |---|---|---|
//! | 0, 1 | sin ψ, cos ψ (compass heading) | Eq. 2: ψ |
//! | 2 | δ / δ_max (rudder) | Eq. 2: R |
//! | 3, 4 | (x − x_centre)/(width/2), (y − y_centre)/(height/2) | Eq. 2: P, normalised to the area |
//! | 5, 6 | goal ahead / D, goal starboard / D | Eq. 2: P^g − P, in own frame |
//! | 7 | ‖P^g − P‖ / D | Eq. 2 (distance of the same vector) |
//! | 8 | r / r_max (yaw rate) | addition: the rudder acts through r |
//! | 9–12 | min(1, distance to the east, west, north, south edge / D) | addition: leaving the area ends the episode |
//! | then k_v × 8 | per nearest vessel: mask, ahead/D, starboard/D, relative velocity ahead/S, starboard/S, distance/D, DCPA/D, TCPA/τ | Eq. 2: P^j − P, plus relative velocity and CPA (addition) |
//! | then k_o × 5 | per nearest obstacle: mask, ahead/D, starboard/D, radius/D, distance to its edge/D | addition: the reward punishes obstacle collisions the paper's state cannot see |
//! | then n_r | per land ray (`land_rays`, ray j at j·360°/n_r clockwise from the bow): min(1, distance to the first obstacle edge along it / `land_ray_range_m`) | addition: the shape of a bank or channel, which the k nearest circles do not give |
//! | then k_v × 2 | with `colregs_roles`, per vessel entry (same order): own ship gives way (head-on, crossing with the other to starboard, overtaking), own ship stands on (crossing with the other to port, being overtaken), by `risk::classify_geometry` | addition: what Rules 13–17 ask of the own ship |
//! | then 2 | with `goal_bearing`: sin, cos of the goal's bearing from the bow (0, 1: dead ahead) | addition: features 5, 6 clip beyond `clip`·D and lose the direction |
//!
//! Vessels are sorted by distance, obstacles by distance to their edge; only those within
//! `sensor_range_m` appear; empty entries are all zero (mask 0). Vessels that are done and
//! removed (`done_vessels = "remove"`) are not observed.

use crate::config::ObservationConfig;

pub const OWN_FEATURES: usize = 9;
pub const BOUNDARY_FEATURES: usize = 4;
pub const VESSEL_FEATURES: usize = 8;
pub const OBSTACLE_FEATURES: usize = 5;

/// Distance from `(0, 0)` along the unit direction `(dx, dy)` to the edge of the circle at
/// `(cx, cy)` (relative) with radius `r`: 0 from inside, `f64::INFINITY` when the ray misses.
#[inline(always)]
pub(crate) fn ray_circle_m(dx: f64, dy: f64, cx: f64, cy: f64, r: f64) -> f64 {
    let along = cx * dx + cy * dy;
    let c2 = cx * cx + cy * cy - r * r;
    if c2 <= 0.0 {
        return 0.0;
    }
    if along <= 0.0 {
        return f64::INFINITY;
    }
    let disc = along * along - c2;
    if disc < 0.0 {
        f64::INFINITY
    } else {
        along - disc.sqrt()
    }
}

/// Length of one vessel's observation vector for a config.
pub fn obs_dim(c: &ObservationConfig) -> usize {
    OWN_FEATURES
        + BOUNDARY_FEATURES
        + VESSEL_FEATURES * c.nearest_vessels
        + OBSTACLE_FEATURES * c.nearest_obstacles
        + c.land_rays
        + if c.colregs_roles {
            ROLE_FEATURES * c.nearest_vessels
        } else {
            0
        }
        + if c.goal_bearing {
            GOAL_BEARING_FEATURES
        } else {
            0
        }
}

/// Features of the goal bearing (`goal_bearing`): sin and cos of the bearing from the bow.
pub const GOAL_BEARING_FEATURES: usize = 2;

/// Features per vessel entry of the COLREGs roles (`colregs_roles`).
pub const ROLE_FEATURES: usize = 2;

/// Human-readable names of every feature, index by index (for docs, debugging and exports).
pub fn feature_names(c: &ObservationConfig) -> Vec<String> {
    let mut names: Vec<String> = [
        "sin_heading",
        "cos_heading",
        "rudder",
        "x_in_area",
        "y_in_area",
        "goal_ahead",
        "goal_starboard",
        "goal_distance",
        "yaw_rate",
        "edge_east",
        "edge_west",
        "edge_north",
        "edge_south",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for k in 0..c.nearest_vessels {
        for f in [
            "mask",
            "ahead",
            "starboard",
            "rel_vel_ahead",
            "rel_vel_starboard",
            "distance",
            "dcpa",
            "tcpa",
        ] {
            names.push(format!("vessel{k}_{f}"));
        }
    }
    for k in 0..c.nearest_obstacles {
        for f in ["mask", "ahead", "starboard", "radius", "edge_distance"] {
            names.push(format!("obstacle{k}_{f}"));
        }
    }
    for j in 0..c.land_rays {
        let deg = 360.0 * j as f64 / c.land_rays as f64;
        names.push(format!("land_ray_{deg:.0}deg"));
    }
    if c.colregs_roles {
        for k in 0..c.nearest_vessels {
            names.push(format!("vessel{k}_gives_way"));
            names.push(format!("vessel{k}_stands_on"));
        }
    }
    if c.goal_bearing {
        names.push("goal_bearing_sin".into());
        names.push("goal_bearing_cos".into());
    }
    names
}

/// Keeps the `k` smallest keys seen so far, sorted ascending (k ≤ 16; insertion is cheapest for
/// such small k).
#[derive(Debug, Clone, Copy)]
pub(crate) struct TopK {
    keys: [f64; 16],
    items: [u32; 16],
    len: usize,
    k: usize,
}

impl TopK {
    #[inline(always)]
    pub(crate) fn new(k: usize) -> Self {
        assert!(k <= 16, "at most 16 entries (validated by the config)");
        Self {
            keys: [0.0; 16],
            items: [0; 16],
            len: 0,
            k,
        }
    }

    /// Inserts `key` in order (after equal keys), dropping the largest when full. Indices are
    /// masked to the arrays' size (they are below 16 anyway, as `k` ≤ 16), which removes the
    /// bounds checks from the insertion loop.
    #[inline(always)]
    pub(crate) fn push(&mut self, key: f64, item: u32) {
        let k = self.k;
        let mut len = self.len;
        if len == k {
            if k == 0 || key >= self.keys[(k - 1) & 15] {
                return;
            }
            len = k - 1;
        }
        let mut pos = len & 15;
        while pos > 0 && self.keys[(pos - 1) & 15] > key {
            self.keys[pos] = self.keys[(pos - 1) & 15];
            self.items[pos] = self.items[(pos - 1) & 15];
            pos -= 1;
        }
        self.keys[pos] = key;
        self.items[pos] = item;
        self.len = len + 1;
    }

    /// Forgets every key (the buffers are reused, not cleared).
    #[inline(always)]
    pub(crate) fn clear(&mut self) {
        self.len = 0;
    }

    #[inline]
    pub(crate) fn keys(&self) -> &[f64] {
        &self.keys[..self.len]
    }

    #[inline]
    pub(crate) fn items(&self) -> &[u32] {
        &self.items[..self.len]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dimension_matches_feature_names() {
        let c = ObservationConfig::default();
        assert_eq!(obs_dim(&c), 9 + 4 + 8 * 3 + 5 * 3);
        assert_eq!(feature_names(&c).len(), obs_dim(&c));
    }

    #[test]
    fn land_rays_add_one_feature_each() {
        let c = ObservationConfig {
            land_rays: 8,
            ..ObservationConfig::default()
        };
        assert_eq!(obs_dim(&c), 9 + 4 + 8 * 3 + 5 * 3 + 8);
        let names = feature_names(&c);
        assert_eq!(names.len(), obs_dim(&c));
        assert_eq!(names[names.len() - 8], "land_ray_0deg");
        assert_eq!(names[names.len() - 6], "land_ray_90deg");
    }

    #[test]
    fn a_ray_meets_the_near_edge_of_a_circle_ahead_and_misses_one_behind_or_aside() {
        // North (0, 1), circle 1000 m north, radius 200: the edge at 800 m.
        assert!((ray_circle_m(0.0, 1.0, 0.0, 1000.0, 200.0) - 800.0).abs() < 1e-9);
        assert_eq!(ray_circle_m(0.0, 1.0, 0.0, -1000.0, 200.0), f64::INFINITY);
        assert_eq!(ray_circle_m(0.0, 1.0, 300.0, 1000.0, 200.0), f64::INFINITY);
        // From inside: 0.
        assert_eq!(ray_circle_m(1.0, 0.0, 50.0, 0.0, 200.0), 0.0);
        // Grazing at 45°: the chord's near end.
        let d = std::f64::consts::FRAC_1_SQRT_2;
        let t = ray_circle_m(d, d, 1000.0, 1000.0, 100.0);
        assert!((t - (2f64.sqrt() * 1000.0 - 100.0)).abs() < 1e-6, "{t}");
    }

    #[test]
    fn top_k_keeps_the_smallest_sorted() {
        let mut t = TopK::new(3);
        for (key, item) in [(5.0, 0), (1.0, 1), (4.0, 2), (0.5, 3), (9.0, 4), (2.0, 5)] {
            t.push(key, item);
        }
        assert_eq!(t.items(), &[3, 1, 5]);
        let mut empty = TopK::new(0);
        empty.push(1.0, 1);
        assert!(empty.items().is_empty());
    }
}
