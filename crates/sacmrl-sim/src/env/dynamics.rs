//! Step 1 of a step: the rudder of every moving vessel (scripted controllers, `vo` courses
//! chosen from the state before the step, policy actions) and the dynamics of all of them at
//! once through [`VesselBatch`].

use crate::config::{EnvConfig, RudderChangeOn, VesselCollisionModel};
use crate::reward::StepEvent;
use crate::scenario::{Controller, WaterArea};
use crate::units::{bearing_rad, deg_to_rad, wrap_pi};
use crate::vessel::{VesselBatch, VesselState};
use crate::vo::{self, OwnShip, Target, VoMemory, VoScratch};

use super::{BatchEnv, DoneRules, RUDDER_ACTIONS_DEG, Slot};

impl BatchEnv {
    /// Step 1 of every running episode, in one pass over the slots before anything else:
    /// controls (scripted controllers, policy actions) and dynamics. Vessels do not interact
    /// here, so doing all episodes first changes nothing but the order of independent work.
    #[inline(always)]
    pub(super) fn integrate_all(&mut self, actions: &[u8]) {
        let mv = self.max_vessels;
        let dt = self.config.time_step_s;
        let substeps = self.config.integration_substeps;
        let done = DoneRules::new(self.config.done_vessels);
        let change_on = self.config.reward.shaped.rudder_change_on;
        if self.vo_episodes > 0 {
            self.vo_all();
        }
        self.moving.clear();
        for e in 0..self.n_envs {
            if self.episode_over[e] {
                continue;
            }
            let base = e * mv;
            let nv = self.n_vessels[e];
            let (slots, actions) = (&mut self.slots[base..base + nv], &actions[base..base + nv]);
            for (v, (slot, &action)) in slots.iter_mut().zip(actions).enumerate() {
                slot.x0 = slot.state.x_m;
                slot.y0 = slot.state.y_m;
                slot.event = StepEvent::None;
                slot.near_miss = 0.0;
                slot.colregs = 0.0;
                let active = slot.active();
                if !(active || done.move_on) {
                    continue;
                }
                let command = if !active {
                    0.0
                } else {
                    match slot.controller {
                        Controller::Policy => deg_to_rad(RUDDER_ACTIONS_DEG[action as usize]),
                        Controller::KeepCourse => 0.0,
                        Controller::GoalSeeking => {
                            let s = &slot.state;
                            let desired = bearing_rad(slot.goal_x_m - s.x_m, slot.goal_y_m - s.y_m);
                            let err = wrap_pi(desired - s.heading_rad);
                            let (kp, kd) = slot.pd_gains;
                            kp * err - kd * s.yaw_rate_rad_per_s
                        }
                        Controller::Vo => {
                            let s = &slot.state;
                            let err = wrap_pi(self.vo_course[base + v] - s.heading_rad);
                            let (kp, kd) = slot.pd_gains;
                            kp * err - kd * s.yaw_rate_rad_per_s
                        }
                    }
                };
                slot.path_length_m += slot.speed_mps * dt;
                slot.command_change = command_change(
                    change_on,
                    command,
                    slot.command_rad,
                    slot.side_command_rad,
                    slot.dynamics.max_rudder_rad,
                );
                slot.command_rad = command;
                if command != 0.0 {
                    slot.side_command_rad = command;
                }
                self.moving.push((e * mv + v) as u32);
            }
        }
        // Every moving vessel at once: gathered into arrays, integrated, written back.
        gather_moving(&mut self.batch, &self.slots, &self.moving);
        self.batch.integrate(dt, substeps);
        scatter_moving(&self.batch, &mut self.slots, &self.moving);
    }

    /// The courses of the `vo` vessels of every running episode that has one, from the state
    /// before the step, into `vo_course`. Out of line, so that the step's own loops stay as
    /// they are for the other controllers.
    #[inline(never)]
    pub(super) fn vo_all(&mut self) {
        let mv = self.max_vessels;
        for e in 0..self.n_envs {
            if self.episode_over[e] || !self.has_vo[e] {
                continue;
            }
            let base = e * mv;
            let nv = self.n_vessels[e];
            vo_courses(
                &self.config,
                &self.slots[base..base + nv],
                &self.route_start[base..base + nv],
                &self.obstacles[e],
                &self.area[e],
                &mut self.vo_memory[base..base + nv],
                &mut self.vo_scratch,
                &mut self.vo_targets,
                &mut self.vo_course[base..base + nv],
            );
        }
    }
}

/// Copies the state, constants and command of the slots `moving` into the first entries of
/// `batch`. One pass over arrays sliced to the same length, so no per-store bounds checks.
#[inline(always)]
fn gather_moving(batch: &mut VesselBatch, slots: &[Slot], moving: &[u32]) {
    let m = moving.len();
    batch.set_len(m);
    let (x, y, psi, sin, cos, r, d) = (
        &mut batch.x_m[..m],
        &mut batch.y_m[..m],
        &mut batch.heading_rad[..m],
        &mut batch.sin_psi[..m],
        &mut batch.cos_psi[..m],
        &mut batch.yaw_rate_rad_per_s[..m],
        &mut batch.rudder_rad[..m],
    );
    let (gain, inv_t, n3, max_d, rate, max_r, speed, command) = (
        &mut batch.gain_per_s[..m],
        &mut batch.inv_time_constant_per_s[..m],
        &mut batch.n3_s2[..m],
        &mut batch.max_rudder_rad[..m],
        &mut batch.rudder_rate_rad_per_s[..m],
        &mut batch.max_yaw_rate_rad_per_s[..m],
        &mut batch.speed_mps[..m],
        &mut batch.command_rad[..m],
    );
    for (j, &i) in moving.iter().enumerate() {
        let slot = &slots[i as usize];
        let (st, dy) = (&slot.state, &slot.dynamics);
        x[j] = st.x_m;
        y[j] = st.y_m;
        psi[j] = st.heading_rad;
        sin[j] = st.sin_psi;
        cos[j] = st.cos_psi;
        r[j] = st.yaw_rate_rad_per_s;
        d[j] = st.rudder_rad;
        gain[j] = dy.gain_per_s;
        inv_t[j] = dy.inv_time_constant_per_s;
        n3[j] = dy.n3_s2;
        max_d[j] = dy.max_rudder_rad;
        rate[j] = dy.rudder_rate_rad_per_s;
        max_r[j] = dy.max_yaw_rate_rad_per_s;
        speed[j] = slot.speed_mps;
        command[j] = slot.command_rad;
    }
}

/// The courses the `vo` controller chooses for the active `vo` vessels of one episode, from
/// the state before the step (entries of other vessels are left as they are).
#[allow(clippy::too_many_arguments)]
fn vo_courses(
    config: &EnvConfig,
    slots: &[Slot],
    route_start: &[(f64, f64)],
    obstacles: &[[f64; 3]],
    area: &WaterArea,
    memory: &mut [VoMemory],
    scratch: &mut VoScratch,
    targets: &mut Vec<Target>,
    courses: &mut [f64],
) {
    let done = DoneRules::new(config.done_vessels);
    let sensor_range_m = config.observation.sensor_range_m;
    let range2 = sensor_range_m * sensor_range_m;
    let collision = &config.collision;
    // The largest semi-axis of a vessel's scaled domain: a circle of that radius contains it.
    let domain_radius = |s: &Slot| {
        collision.domain_scale * (3.5 * s.length_m).max(3.0 * s.length_m + 0.5 * s.beam_m)
    };
    for (v, me) in slots.iter().enumerate() {
        if me.controller != Controller::Vo || !me.active() {
            continue;
        }
        let st = &me.state;
        targets.clear();
        for (u, other) in slots.iter().enumerate() {
            if u == v || !other.present || !(other.active() || done.interact) {
                continue;
            }
            let t = &other.state;
            let (dx, dy) = (t.x_m - st.x_m, t.y_m - st.y_m);
            if dx * dx + dy * dy > range2 {
                continue;
            }
            let (vx, vy) = if other.active() || done.move_on {
                (other.speed_mps * t.sin_psi, other.speed_mps * t.cos_psi)
            } else {
                (0.0, 0.0)
            };
            targets.push(Target {
                id: u,
                x_m: t.x_m,
                y_m: t.y_m,
                vx_mps: vx,
                vy_mps: vy,
                heading_rad: t.heading_rad,
                collision_distance_m: match collision.vessel_model {
                    VesselCollisionModel::Circle => collision.safety_distance_m,
                    VesselCollisionModel::Domain => domain_radius(me).max(domain_radius(other)),
                },
            });
        }
        let own = OwnShip {
            x_m: st.x_m,
            y_m: st.y_m,
            heading_rad: st.heading_rad,
            yaw_rate_rad_per_s: st.yaw_rate_rad_per_s,
            rudder_rad: st.rudder_rad,
            speed_mps: me.speed_mps,
            dynamics: me.dynamics,
            pd_gains: me.pd_gains,
            goal_x_m: me.goal_x_m,
            goal_y_m: me.goal_y_m,
            goal_radius_m: me.goal_radius_m,
            route_start_x_m: route_start[v].0,
            route_start_y_m: route_start[v].1,
            obstacle_clearance_m: me.obstacle_clearance_m,
        };
        courses[v] = vo::choose_course(
            &config.vo,
            &own,
            targets,
            obstacles,
            area,
            sensor_range_m,
            &mut memory[v],
            scratch,
        );
    }
}

/// Writes the integrated states of `batch` back into the slots `moving`.
#[inline(always)]
fn scatter_moving(batch: &VesselBatch, slots: &mut [Slot], moving: &[u32]) {
    let m = moving.len();
    let (x, y, psi, sin, cos, r, d) = (
        &batch.x_m[..m],
        &batch.y_m[..m],
        &batch.heading_rad[..m],
        &batch.sin_psi[..m],
        &batch.cos_psi[..m],
        &batch.yaw_rate_rad_per_s[..m],
        &batch.rudder_rad[..m],
    );
    for (j, &i) in moving.iter().enumerate() {
        slots[i as usize].state = VesselState {
            x_m: x[j],
            y_m: y[j],
            heading_rad: psi[j],
            sin_psi: sin[j],
            cos_psi: cos[j],
            yaw_rate_rad_per_s: r[j],
            rudder_rad: d[j],
        };
    }
}

/// The change of the rudder command that `reward.shaped.rudder_change_weight` charges, per
/// full travel 2 δ_max: every change (`Any`), or only a swing to the side opposite the last
/// non-zero command `side` (`Reversal`).
fn command_change(on: RudderChangeOn, command: f64, previous: f64, side: f64, max: f64) -> f64 {
    let swing = match on {
        RudderChangeOn::Any => command - previous,
        RudderChangeOn::Reversal if command * side < 0.0 => command - side,
        RudderChangeOn::Reversal => 0.0,
    };
    swing.abs() * 0.5 / max
}
