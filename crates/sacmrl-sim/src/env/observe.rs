//! The observation writer: the vector that `obs` documents (own state, goal, boundaries, the
//! nearest vessels and obstacles, range rays, COLREGs roles), written for every acting policy
//! vessel in one pass after all episodes have stepped.

use crate::obs::{
    BOUNDARY_FEATURES, GOAL_BEARING_FEATURES, OBSTACLE_FEATURES, OWN_FEATURES, ROLE_FEATURES, TopK,
    VESSEL_FEATURES, ray_circle_m,
};
use crate::risk::{ColregsThresholds, EncounterClass, cpa_relative};
use crate::scenario::{Controller, WaterArea};

use super::events::encounter_class;
use super::{BatchEnv, DoneRules, StepOutput, norm};

/// Per-episode constants of the observation, computed at reset: the area's centre and the
/// reciprocals of its half extents.
#[derive(Debug, Clone, Copy)]
pub(super) struct ObsGeom {
    pub(super) cx: f64,
    pub(super) cy: f64,
    pub(super) inv_hw: f64,
    pub(super) inv_hh: f64,
}

impl ObsGeom {
    pub(super) fn new(area: &WaterArea) -> Self {
        Self {
            cx: 0.5 * (area.x_min_m + area.x_max_m),
            cy: 0.5 * (area.y_min_m + area.y_max_m),
            inv_hw: 2.0 / area.width_m(),
            inv_hh: 2.0 / area.height_m(),
        }
    }
}

impl BatchEnv {
    /// Writes the observations (and agent_active flags) of every episode: one pass over all
    /// slots, after every episode has stepped (and reset), with the config's constants computed
    /// once.
    ///
    /// Every entry of an acting slot's vector is written exactly once (features, or zeros for
    /// empty vessel and obstacle entries), so the buffer is never cleared first.
    #[inline(always)]
    pub(super) fn write_observations(&self, out: &mut StepOutput) {
        let mv = self.max_vessels;
        let od = self.obs_dim;
        let oc = &self.config.observation;
        let d_scale = 1.0 / oc.distance_scale_m;
        let s_scale = 1.0 / oc.speed_scale_mps;
        let t_scale = 1.0 / oc.time_scale_s;
        let clip = oc.clip;
        let range2 = oc.sensor_range_m * oc.sensor_range_m;
        let done = DoneRules::new(self.config.done_vessels);
        let own_end = OWN_FEATURES + BOUNDARY_FEATURES;
        let vessels_len = VESSEL_FEATURES * oc.nearest_vessels;
        let obstacles_len = OBSTACLE_FEATURES * oc.nearest_obstacles;
        let ray_range = oc.land_ray_range_m;
        // Ray j's angle clockwise from the bow, as (sin, cos).
        let ray_angles: Vec<(f64, f64)> = (0..oc.land_rays)
            .map(|j| (std::f64::consts::TAU * j as f64 / oc.land_rays as f64).sin_cos())
            .collect();
        let mut near_land: Vec<[f64; 3]> = Vec::new();
        let roles_len = if oc.colregs_roles {
            ROLE_FEATURES * oc.nearest_vessels
        } else {
            0
        };
        let bearing_len = if oc.goal_bearing {
            GOAL_BEARING_FEATURES
        } else {
            0
        };
        let colregs = ColregsThresholds::default();
        let mut near = TopK::new(oc.nearest_vessels);
        let mut near_obs = TopK::new(oc.nearest_obstacles);
        let c = |x: f64| clamp_f32(x, -clip, clip);

        for e in 0..self.n_envs {
            let base = e * mv;
            let obs_e = &mut out.obs[base * od..(base + mv) * od];
            let agent_active = &mut out.agent_active[base..base + mv];
            let all_slots = &self.slots[base..base + mv];
            let area = self.area[e];
            let geom = self.geom[e];
            let (cx, cy, inv_hw, inv_hh) = (geom.cx, geom.cy, geom.inv_hw, geom.inv_hh);
            let nv = self.n_vessels[e];
            let episode_over = self.episode_over[e];
            let slots = &all_slots[..nv];
            let obstacles = &self.obstacles[e][..];

            for v in 0..mv {
                let me = &all_slots[v];
                let o = &mut obs_e[v * od..(v + 1) * od];
                let acting = v < nv
                    && me.present
                    && me.is_agent
                    && me.controller == Controller::Policy
                    && me.active()
                    && !episode_over;
                agent_active[v] = acting;
                if !acting {
                    o.fill(0.0);
                    continue;
                }
                let (own, rest) = o.split_at_mut(own_end);
                let (vessel_part, rest) = rest.split_at_mut(vessels_len);
                let (obstacle_part, rest) = rest.split_at_mut(obstacles_len);
                let (rest, bearing_part) = rest.split_at_mut(rest.len() - bearing_len);
                let (ray_part, role_part) = rest.split_at_mut(rest.len() - roles_len);
                role_part.fill(0.0);
                let own: &mut [f32; OWN_FEATURES + BOUNDARY_FEATURES] =
                    own.try_into().expect("own features");
                let s = &me.state;
                let (sp, cp) = (s.sin_psi, s.cos_psi);
                let (x, y) = (s.x_m, s.y_m);
                let (gdx, gdy) = (me.goal_x_m - x, me.goal_y_m - y);
                own[0] = sp as f32;
                own[1] = cp as f32;
                own[2] = c(me.rudder_ratio);
                own[3] = c((x - cx) * inv_hw);
                own[4] = c((y - cy) * inv_hh);
                own[5] = c((gdx * sp + gdy * cp) * d_scale);
                own[6] = c((gdx * cp - gdy * sp) * d_scale);
                own[7] = c(me.goal_distance_m * d_scale);
                own[8] = c(s.yaw_rate_rad_per_s / me.dynamics.max_yaw_rate_rad_per_s);
                if let [b_sin, b_cos] = bearing_part {
                    // (starboard, ahead) of the goal over its distance; dead ahead at the goal.
                    let ahead = gdx * sp + gdy * cp;
                    let starboard = gdx * cp - gdy * sp;
                    let d = ahead.hypot(starboard);
                    (*b_sin, *b_cos) = if d > 0.0 {
                        ((starboard / d) as f32, (ahead / d) as f32)
                    } else {
                        (0.0, 1.0)
                    };
                }
                own[9] = clamp_f32((area.x_max_m - x) * d_scale, 0.0, 1.0);
                own[10] = clamp_f32((x - area.x_min_m) * d_scale, 0.0, 1.0);
                own[11] = clamp_f32((area.y_max_m - y) * d_scale, 0.0, 1.0);
                own[12] = clamp_f32((y - area.y_min_m) * d_scale, 0.0, 1.0);

                let (vx, vy) = (me.speed_mps * sp, me.speed_mps * cp);
                near.clear();
                for (u, other) in slots.iter().enumerate() {
                    if u == v || !(other.active() || done.interact) {
                        continue;
                    }
                    let d2 = (other.state.x_m - x).powi(2) + (other.state.y_m - y).powi(2);
                    if d2 <= range2 {
                        near.push(d2, u as u32);
                    }
                }
                // Found entries, then zeros, in one loop (no separate clearing pass).
                let (keys, items) = (near.keys(), near.items());
                for (n, f) in vessel_part.chunks_exact_mut(VESSEL_FEATURES).enumerate() {
                    let f: &mut [f32; VESSEL_FEATURES] =
                        f.try_into().expect("chunks of the entry size");
                    let (Some(&d2), Some(&u)) = (keys.get(n), items.get(n)) else {
                        *f = [0.0; VESSEL_FEATURES];
                        continue;
                    };
                    let other = &slots[u as usize];
                    let t = &other.state;
                    let (px, py) = (t.x_m - x, t.y_m - y);
                    let (ux, uy) = if other.active() || done.move_on {
                        (other.speed_mps * t.sin_psi, other.speed_mps * t.cos_psi)
                    } else {
                        (0.0, 0.0)
                    };
                    let (rvx, rvy) = (ux - vx, uy - vy);
                    let cpa = cpa_relative(px, py, rvx, rvy);
                    if roles_len > 0 {
                        // The latched role, else (before the first step) the current one.
                        let latched = self.colregs_roles[(base + v) * mv + u as usize];
                        let class = if latched == EncounterClass::NoEncounter {
                            encounter_class(px, py, s.heading_rad, t.heading_rad, cpa, &colregs)
                        } else {
                            latched
                        };
                        role_part[ROLE_FEATURES * n] = f32::from(u8::from(class.gives_way()));
                        role_part[ROLE_FEATURES * n + 1] = f32::from(u8::from(class.stands_on()));
                    }
                    *f = [
                        1.0,
                        c((px * sp + py * cp) * d_scale),
                        c((px * cp - py * sp) * d_scale),
                        c((rvx * sp + rvy * cp) * s_scale),
                        c((rvx * cp - rvy * sp) * s_scale),
                        c(d2.sqrt() * d_scale),
                        c(cpa.dcpa_m * d_scale),
                        clamp_f32(cpa.tcpa_s * t_scale, -1.0, 1.0),
                    ];
                }

                near_obs.clear();
                for (k, ob) in obstacles.iter().enumerate() {
                    let d = norm(ob[0] - x, ob[1] - y) - ob[2];
                    if d * d.abs() <= range2 {
                        near_obs.push(d, k as u32);
                    }
                }
                let (keys, items) = (near_obs.keys(), near_obs.items());
                for (n, f) in obstacle_part
                    .chunks_exact_mut(OBSTACLE_FEATURES)
                    .enumerate()
                {
                    let f: &mut [f32; OBSTACLE_FEATURES] =
                        f.try_into().expect("chunks of the entry size");
                    let (Some(&edge_d), Some(&k)) = (keys.get(n), items.get(n)) else {
                        *f = [0.0; OBSTACLE_FEATURES];
                        continue;
                    };
                    let ob = obstacles[k as usize];
                    let (px, py) = (ob[0] - x, ob[1] - y);
                    *f = [
                        1.0,
                        c((px * sp + py * cp) * d_scale),
                        c((px * cp - py * sp) * d_scale),
                        c(ob[2] * d_scale),
                        c(edge_d * d_scale),
                    ];
                }

                if !ray_part.is_empty() {
                    near_land.clear();
                    for ob in obstacles {
                        let (px, py) = (ob[0] - x, ob[1] - y);
                        if norm(px, py) - ob[2] <= ray_range {
                            near_land.push([px, py, ob[2]]);
                        }
                    }
                    for (f, &(st, ct)) in ray_part.iter_mut().zip(&ray_angles) {
                        // The ray's compass direction ψ + θ as a unit vector (east, north).
                        let (dx, dy) = (sp * ct + cp * st, cp * ct - sp * st);
                        let hit = near_land
                            .iter()
                            .map(|l| ray_circle_m(dx, dy, l[0], l[1], l[2]))
                            .fold(ray_range, f64::min);
                        *f = (hit / ray_range) as f32;
                    }
                }
            }
        }
    }
}

/// `x.clamp(lo, hi) as f32` without `f64::clamp`'s check of its bounds (NaN passes through as
/// in `clamp`).
#[inline(always)]
fn clamp_f32(x: f64, lo: f64, hi: f64) -> f32 {
    let v = if x < lo { lo } else { x };
    let v = if v > hi { hi } else { v };
    v as f32
}
