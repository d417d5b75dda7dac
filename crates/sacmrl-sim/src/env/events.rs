//! Steps 2 to 4 of a step, episode by episode: vessel–vessel collisions over the whole step
//! (closest approach between the start and end positions), obstacles, area bounds and goals,
//! the COLREGs roles and violations toward every vessel in sensor range, and the inputs of
//! every vessel's reward; after the rewards, statuses and the end of episodes.

use crate::collision::{in_domain_sc, segment_min_distance_sq};
use crate::config::VesselCollisionModel;
use crate::reward::{StepEvent, colregs_violation, shaped_addend};
use crate::risk::{
    ColregsThresholds, EncounterClass, classify_geometry, cpa_relative, relative_geometry_deg,
};

use super::{BatchEnv, DoneRules, Outcome, Slot, StepOutput, VesselStatus};

impl BatchEnv {
    /// Steps 2 and 3 of every running episode (after `integrate_all`): vessel–vessel
    /// collisions, then obstacles, area and goal, and the inputs of the rewards.
    ///
    /// The episode's slots are taken as one sub-slice of length `n_vessels` and the config's
    /// switches are read once, so the per-vessel loops carry almost no bounds checks.
    #[inline(always)]
    pub(super) fn step_events(&mut self) {
        let mv = self.max_vessels;
        let cfg = &self.config;
        let dt = cfg.time_step_s;
        let done = DoneRules::new(cfg.done_vessels);
        let collision = &cfg.collision;
        let sd2 = collision.safety_distance_m * collision.safety_distance_m;
        let near_d = cfg.reward.shaped.near_miss_distance_m;
        let rw = &mut self.rewards;
        let event_term = rw.event_term;
        let n = self.slots.len();
        let (rw_gdx, rw_gdy, rw_starboard, rw_ahead) = (
            &mut rw.gdx[..n],
            &mut rw.gdy[..n],
            &mut rw.starboard[..n],
            &mut rw.ahead[..n],
        );
        let (rw_before, rw_rudder, rw_near, rw_term, rw_collision) = (
            &mut rw.before[..n],
            &mut rw.rudder_fraction[..n],
            &mut rw.near_miss[..n],
            &mut rw.term[..n],
            &mut rw.collision[..n],
        );
        let rw_colregs = &mut rw.colregs[..n];
        let rw_change = &mut rw.command_change[..n];
        let rw_land = &mut rw.land_near_miss[..n];
        let land_weight = cfg.reward.shaped.land_near_miss_weight;
        let land_d = cfg.reward.shaped.land_near_miss_distance_m;
        let colregs_weight = cfg.reward.shaped.colregs_weight;
        let shaped = &cfg.reward.shaped;
        let stand_on_m = cfg.reward.shaped.colregs_stand_on_m;
        let range2 = cfg.observation.sensor_range_m * cfg.observation.sensor_range_m;
        let colregs = ColregsThresholds::default();
        let track_roles = colregs_weight > 0.0 || cfg.observation.colregs_roles;
        let roles = &mut self.colregs_roles;
        for (e, all_slots) in self.slots.chunks_exact_mut(mv).enumerate() {
            if self.episode_over[e] {
                continue;
            }
            let base = e * mv;
            let nv = self.n_vessels[e];
            let slots = &mut all_slots[..nv];

            // 2. Vessel–vessel: closest approach over the step.
            for a in 0..nv {
                let (head, tail) = slots.split_at_mut(a + 1);
                let sa = &mut head[a];
                if !(sa.active() || done.interact) {
                    continue;
                }
                for (k, sb) in tail.iter_mut().enumerate() {
                    if !(sb.active() || done.interact) {
                        continue;
                    }
                    let b = a + 1 + k;
                    let (p0x, p0y) = (sb.x0 - sa.x0, sb.y0 - sa.y0);
                    let (p1x, p1y) = (sb.state.x_m - sa.state.x_m, sb.state.y_m - sa.state.y_m);
                    let (min_d2, tau) = segment_min_distance_sq(p0x, p0y, p1x - p0x, p1y - p0y);
                    // The square root only where the separation can lower either minimum or count
                    // as a near miss: beyond (1 + 1e-9)² times the largest of those squared, the
                    // rounded root is larger than all three, so skipping it changes nothing.
                    let t = sa.min_separation_m.max(sb.min_separation_m).max(near_d) * (1.0 + 1e-9);
                    // Not `<`: a NaN takes the square root, as before.
                    #[allow(clippy::neg_cmp_op_on_partial_ord)]
                    let maybe_closer = !(min_d2 >= t * t);
                    if maybe_closer {
                        let min_d = min_d2.sqrt();
                        sa.min_separation_m = sa.min_separation_m.min(min_d);
                        sb.min_separation_m = sb.min_separation_m.min(min_d);
                        if min_d < near_d {
                            let w = 1.0 - min_d / near_d;
                            sa.near_miss += w;
                            sb.near_miss += w;
                        }
                    }
                    let hit = match collision.vessel_model {
                        VesselCollisionModel::Circle => min_d2 < sd2,
                        VesselCollisionModel::Domain => {
                            let (mx, my) = (p0x + tau * (p1x - p0x), p0y + tau * (p1y - p0y));
                            let sc = collision.domain_scale;
                            in_domain_sc(
                                sa.length_m,
                                sa.beam_m,
                                sc,
                                sa.state.sin_psi,
                                sa.state.cos_psi,
                                mx,
                                my,
                            ) || in_domain_sc(
                                sb.length_m,
                                sb.beam_m,
                                sc,
                                sb.state.sin_psi,
                                sb.state.cos_psi,
                                -mx,
                                -my,
                            )
                        }
                    };
                    if hit {
                        if sa.active() && sa.event != StepEvent::VesselCollision {
                            sa.event = StepEvent::VesselCollision;
                            sa.collided_with = Some(b as u32);
                        }
                        if sb.active() && sb.event != StepEvent::VesselCollision {
                            sb.event = StepEvent::VesselCollision;
                            sb.collided_with = Some(a as u32);
                        }
                    }
                }
            }

            // 2b. COLREGs roles (latched) and violations (reward option), from the positions
            //     after the step.
            if track_roles {
                for a in 0..nv {
                    if !slots[a].active() || !slots[a].is_agent {
                        continue;
                    }
                    let mut sum = 0.0;
                    for b in 0..nv {
                        let role = &mut roles[(base + a) * mv + b];
                        let now = if b != a && (slots[b].active() || done.interact) {
                            pair_encounter(&slots[a], &slots[b], range2, &colregs)
                        } else {
                            None
                        };
                        let Some(now) = now.filter(|p| p.class != EncounterClass::NoEncounter)
                        else {
                            *role = EncounterClass::NoEncounter;
                            continue;
                        };
                        if *role == EncounterClass::NoEncounter {
                            *role = now.class;
                        }
                        let r_max = slots[a].dynamics.max_yaw_rate_rad_per_s;
                        let yaw_ratio = if r_max > 0.0 {
                            slots[a].state.yaw_rate_rad_per_s / r_max
                        } else {
                            0.0
                        };
                        sum += colregs_violation(
                            *role,
                            yaw_ratio,
                            now.crossing_ahead,
                            now.distance_m,
                            stand_on_m,
                        );
                    }
                    slots[a].colregs = if colregs_weight > 0.0 { sum } else { 0.0 };
                }
            }

            // 3. Obstacles, area, goal: the events, and what the rewards need (computed for all
            //    episodes at once by `rewards`).
            let area = self.area[e];
            let obstacles = &self.obstacles[e][..];
            for (v, slot) in slots.iter_mut().enumerate() {
                if !slot.active() {
                    continue;
                }
                let i = base + v;
                let (x, y) = (slot.state.x_m, slot.state.y_m);
                let (x0, y0) = (slot.x0, slot.y0);
                let (dx, dy) = (x - x0, y - y0);
                let step_len = slot.speed_mps * dt;
                let mut ev = slot.event;
                if ev == StepEvent::None {
                    let clearance = slot.obstacle_clearance_m;
                    for (k, o) in obstacles.iter().enumerate() {
                        let r = o[2] + clearance;
                        // Cheap rejection: farther than radius + step length at the start.
                        let (sx, sy) = (x0 - o[0], y0 - o[1]);
                        let reach = r + step_len;
                        if sx * sx + sy * sy >= reach * reach {
                            continue;
                        }
                        let (min_d2, _) = segment_min_distance_sq(sx, sy, dx, dy);
                        if min_d2 < r * r {
                            ev = StepEvent::ObstacleCollision;
                            slot.collided_with = Some(k as u32);
                            break;
                        }
                    }
                }
                if ev == StepEvent::None && !area.contains(x, y) {
                    ev = StepEvent::OutOfArea;
                }
                let (gx, gy, gr) = (slot.goal_x_m, slot.goal_y_m, slot.goal_radius_m);
                let (gdx, gdy) = (gx - x, gy - y);
                // The goal can only be reached when it was within radius + step length.
                if ev == StepEvent::None && slot.goal_distance_m < gr + step_len {
                    let (min_d2, _) = segment_min_distance_sq(x0 - gx, y0 - gy, dx, dy);
                    if min_d2 < gr * gr {
                        ev = StepEvent::GoalReached;
                    }
                }
                slot.event = ev;
                // δ/δ_max, kept for the observation (|δ|/δ_max = |δ/δ_max| exactly).
                let rudder_ratio = slot.state.rudder_rad / slot.dynamics.max_rudder_rad;
                slot.rudder_ratio = rudder_ratio;
                // Δψ = bearing to goal − heading, from the goal vector in the own frame (one atan2,
                // no wrapping needed): atan2(starboard, ahead).
                let (sp, cp) = (slot.state.sin_psi, slot.state.cos_psi);
                rw_gdx[i] = gdx;
                rw_gdy[i] = gdy;
                rw_starboard[i] = gdx * cp - gdy * sp;
                rw_ahead[i] = gdx * sp + gdy * cp;
                rw_before[i] = slot.goal_distance_m;
                rw_rudder[i] = rudder_ratio.abs();
                rw_near[i] = slot.near_miss;
                rw_colregs[i] = slot.colregs;
                rw_change[i] = slot.command_change;
                let land = if land_weight > 0.0 {
                    land_near_miss(obstacles, slot.obstacle_clearance_m, x, y, land_d)
                } else {
                    0.0
                };
                rw_land[i] = land;
                rw_term[i] = shaped_addend(
                    shaped,
                    event_term[ev as usize],
                    slot.colregs,
                    slot.command_change,
                    land,
                );
                rw_collision[i] = if ev.is_collision() { u64::MAX } else { 0 };
            }
        }
    }

    /// Step 4 of every running episode, after [`RewardBatch::compute`]: rewards and statuses;
    /// then step 5, the step limit and the episode's end (`out.episode_done`).
    #[inline(always)]
    pub(super) fn finish_episodes(&mut self, out: &mut StepOutput) {
        let mv = self.max_vessels;
        let done = DoneRules::new(self.config.done_vessels);
        let rw = &self.rewards;
        for (e, ((((all_slots, goal_d), reward), (reward_out, done_out)), truncated_out)) in self
            .slots
            .chunks_exact_mut(mv)
            .zip(rw.goal_d.chunks_exact(mv))
            .zip(rw.reward.chunks_exact(mv))
            .zip(
                out.reward
                    .chunks_exact_mut(mv)
                    .zip(out.vessel_done.chunks_exact_mut(mv)),
            )
            .zip(out.truncated.chunks_exact_mut(mv))
            .enumerate()
        {
            if self.episode_over[e] {
                continue;
            }
            let nv = self.n_vessels[e];
            let slots = &mut all_slots[..nv];
            let (goal_d, reward) = (&goal_d[..nv], &reward[..nv]);
            let (reward_out, done_out, truncated_out) = (
                &mut reward_out[..nv],
                &mut done_out[..nv],
                &mut truncated_out[..nv],
            );
            for (((slot, reward_out), done_out), (&goal_d, &r)) in slots
                .iter_mut()
                .zip(reward_out.iter_mut())
                .zip(done_out.iter_mut())
                .zip(goal_d.iter().zip(reward))
            {
                if !slot.active() {
                    continue;
                }
                slot.goal_distance_m = goal_d;
                slot.last_reward = r;
                slot.episode_return += r;
                slot.steps_active += 1;
                *reward_out = r as f32;
                let outcome = match slot.event {
                    StepEvent::None => None,
                    StepEvent::GoalReached => Some(Outcome::Goal),
                    StepEvent::VesselCollision => Some(Outcome::VesselCollision),
                    StepEvent::ObstacleCollision => Some(Outcome::ObstacleCollision),
                    StepEvent::OutOfArea => Some(Outcome::OutOfArea),
                };
                if let Some(o) = outcome {
                    slot.status = VesselStatus::Done(o);
                    *done_out = true;
                    if done.hold {
                        slot.state.yaw_rate_rad_per_s = 0.0;
                    }
                }
            }

            // 5. Step limit and episode end.
            self.step_count[e] += 1;
            let timed_out = self.step_count[e] >= self.max_steps[e];
            if timed_out {
                for ((slot, done_out), truncated_out) in slots
                    .iter_mut()
                    .zip(done_out.iter_mut())
                    .zip(truncated_out.iter_mut())
                {
                    if slot.active() {
                        slot.status = VesselStatus::Done(Outcome::Timeout);
                        *done_out = true;
                        *truncated_out = true;
                    }
                }
            }
            let any_agent = slots.iter().any(|s| s.is_agent);
            let all_done = slots
                .iter()
                .filter(|s| !any_agent || s.is_agent)
                .all(|s| !s.active());
            if timed_out || all_done {
                out.episode_done[e] = true;
            }
        }
    }
}

/// The encounter of vessel `a` with `b` now: own ship's class by Rules 13–15, whether her
/// closest approach lies ahead of the other's bow, and the separation.
#[derive(Debug, Clone, Copy)]
struct PairEncounter {
    class: EncounterClass,
    crossing_ahead: bool,
    distance_m: f64,
}

/// [`PairEncounter`] of `a` toward `b`; `None` beyond `range2` (the squared sensor range).
fn pair_encounter(
    a: &Slot,
    b: &Slot,
    range2: f64,
    thresholds: &ColregsThresholds,
) -> Option<PairEncounter> {
    let (px, py) = (b.state.x_m - a.state.x_m, b.state.y_m - a.state.y_m);
    let d2 = px * px + py * py;
    if d2 > range2 {
        return None;
    }
    let (sp, cp) = (a.state.sin_psi, a.state.cos_psi);
    let (ts, tc) = (b.state.sin_psi, b.state.cos_psi);
    let (ux, uy) = if b.active() {
        (b.speed_mps * ts, b.speed_mps * tc)
    } else {
        (0.0, 0.0)
    };
    let (rvx, rvy) = (ux - a.speed_mps * sp, uy - a.speed_mps * cp);
    let cpa = cpa_relative(px, py, rvx, rvy);
    let class = encounter_class(
        px,
        py,
        a.state.heading_rad,
        b.state.heading_rad,
        cpa,
        thresholds,
    );
    // Own ship's position relative to the other at the CPA, along the other's heading.
    let t = cpa.tcpa_s.max(0.0);
    let (qx, qy) = (-(px + rvx * t), -(py + rvy * t));
    Some(PairEncounter {
        class,
        crossing_ahead: qx * ts + qy * tc > 0.0,
        distance_m: d2.sqrt(),
    })
}

/// `risk::classify_geometry` from the relative position `(px, py)` of the other vessel and both
/// headings (rad).
#[inline]
pub(super) fn encounter_class(
    px: f64,
    py: f64,
    own_heading_rad: f64,
    other_heading_rad: f64,
    cpa: crate::risk::Cpa,
    thresholds: &ColregsThresholds,
) -> EncounterClass {
    let (beta_own, beta_other, course_diff) =
        relative_geometry_deg(px, py, own_heading_rad, other_heading_rad);
    classify_geometry(beta_own, beta_other, course_diff, cpa, thresholds)
}

/// The land near miss of a vessel at (x, y) (`ShapedReward`): over the obstacles, the largest
/// max(0, 1 − gap / `distance_m`), gap the distance to the obstacle's edge widened by the
/// vessel's `clearance_m`. 0 where no obstacle is that close; 1 on the boundary or inside it.
#[inline]
pub(super) fn land_near_miss(
    obstacles: &[[f64; 3]],
    clearance_m: f64,
    x: f64,
    y: f64,
    distance_m: f64,
) -> f64 {
    let mut nearest = 0.0f64;
    for o in obstacles {
        let r = o[2] + clearance_m;
        let (sx, sy) = (x - o[0], y - o[1]);
        let reach = r + distance_m;
        let d2 = sx * sx + sy * sy;
        if d2 >= reach * reach {
            continue;
        }
        let gap = (d2.sqrt() - r).max(0.0);
        nearest = nearest.max(1.0 - gap / distance_m);
    }
    nearest
}
