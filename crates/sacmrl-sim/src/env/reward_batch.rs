//! The rewards of every vessel at once: `reward`'s formulas over arrays, in vector
//! instructions, with a scalar pass for the few vessels exactly on their goal.

use multiversion::multiversion;

use crate::config::{RewardConfig, RewardPreset};
use crate::reward::{
    RewardInputs, StepEvent, paper_reward, shaped_base, shaped_event_terms, step_reward_scaled,
};
use crate::units::{fast_atan2, fast_atan2_lane};

use super::Slot;

/// Per slot, what this step's reward needs and the reward itself, as arrays (entries of slots
/// without an active vessel are stale and ignored), so that the goal distances, heading errors
/// and rewards of all vessels run in vector instructions, with exactly the operations of
/// `norm`, `fast_atan2` and `step_reward` per vessel.
#[derive(Debug, Clone)]
pub(super) struct RewardBatch {
    /// The shaped reward's term per [`StepEvent`] (as its discriminant).
    pub(super) event_term: [f64; 5],
    pub(super) gdx: Vec<f64>,
    pub(super) gdy: Vec<f64>,
    /// The goal vector in the own frame: atan2(starboard, ahead) is the heading error.
    pub(super) starboard: Vec<f64>,
    pub(super) ahead: Vec<f64>,
    pub(super) before: Vec<f64>,
    pub(super) rudder_fraction: Vec<f64>,
    pub(super) near_miss: Vec<f64>,
    /// Σ of the step's COLREGs violations (for the scalar fix-up; `term` holds its share).
    pub(super) colregs: Vec<f64>,
    /// The step's rudder command change (for the scalar fix-up; `term` holds its share).
    pub(super) command_change: Vec<f64>,
    /// The step's land near miss (for the scalar fix-up; `term` holds its share).
    pub(super) land_near_miss: Vec<f64>,
    /// `event_term` of the step's event.
    pub(super) term: Vec<f64>,
    /// All ones for collision events (vessel, obstacle, out of area).
    pub(super) collision: Vec<u64>,
    pub(super) goal_d: Vec<f64>,
    pub(super) reward: Vec<f64>,
}

impl RewardBatch {
    pub(super) fn new(n: usize, cfg: &RewardConfig) -> Self {
        let v = |x: f64| vec![x; n];
        Self {
            event_term: shaped_event_terms(&cfg.shaped),
            gdx: v(0.0),
            gdy: v(0.0),
            starboard: v(0.0),
            // Not zero: a zero "ahead" would send never-used entries to the atan2 fix-up.
            ahead: v(1.0),
            before: v(0.0),
            rudder_fraction: v(0.0),
            near_miss: v(0.0),
            colregs: v(0.0),
            command_change: v(0.0),
            land_near_miss: v(0.0),
            term: v(0.0),
            collision: vec![0; n],
            goal_d: v(0.0),
            reward: v(0.0),
        }
    }

    /// Goal distances and rewards of every slot. A heading error whose atan2 has both arguments
    /// zero (the vessel exactly on its goal) takes the library's atan2, as in `fast_atan2`, in a
    /// scalar pass over the few slots concerned.
    #[inline(always)]
    pub(super) fn compute(&mut self, cfg: &RewardConfig, slots: &[Slot]) {
        let inv_scale = 1.0 / cfg.shaped.distance_scale_m;
        let fixup = reward_lanes(
            cfg,
            inv_scale,
            [&self.gdx, &self.gdy],
            [&self.starboard, &self.ahead],
            [
                &self.before,
                &self.rudder_fraction,
                &self.near_miss,
                &self.term,
            ],
            &self.collision,
            &mut self.goal_d,
            &mut self.reward,
        );
        if fixup {
            for (i, slot) in slots.iter().enumerate() {
                if slot.active() && self.starboard[i] == 0.0 && self.ahead[i] == 0.0 {
                    self.reward[i] = self.scalar_reward(cfg, inv_scale, i, slot.event);
                }
            }
        }
    }

    /// The reward of slot `i` through `fast_atan2` and `step_reward` themselves.
    #[cold]
    #[inline(never)]
    fn scalar_reward(&self, cfg: &RewardConfig, inv_scale: f64, i: usize, ev: StepEvent) -> f64 {
        let needs_heading = match cfg.preset {
            RewardPreset::Paper => ev != StepEvent::None && ev != StepEvent::GoalReached,
            RewardPreset::Shaped => cfg.shaped.heading_weight != 0.0,
        };
        let heading_error = if needs_heading {
            fast_atan2(self.starboard[i], self.ahead[i])
        } else {
            0.0
        };
        let inputs = RewardInputs {
            goal_distance_before_m: self.before[i],
            goal_distance_m: self.goal_d[i],
            heading_error_rad: heading_error,
            rudder_fraction: self.rudder_fraction[i],
            near_miss_sum: self.near_miss[i],
            colregs_sum: self.colregs[i],
            command_change: self.command_change[i],
            land_near_miss: self.land_near_miss[i],
            event: ev,
        };
        step_reward_scaled(cfg, inv_scale, &inputs)
    }
}

/// The body of [`RewardBatch::compute`] over all slots; returns whether some entry needs the
/// atan2 fix-up (both arguments zero where the heading error is used).
#[allow(clippy::too_many_arguments)]
#[multiversion(targets("x86_64+avx2"))]
fn reward_lanes(
    cfg: &RewardConfig,
    inv_scale: f64,
    goal: [&[f64]; 2],
    frame: [&[f64]; 2],
    inputs: [&[f64]; 4],
    collision: &[u64],
    goal_d: &mut [f64],
    reward: &mut [f64],
) -> bool {
    let n = reward.len();
    let [gdx, gdy] = goal;
    let [starboard, ahead] = frame;
    let [before, rudder_fraction, near_miss, term] = inputs;
    let (gdx, gdy, starboard, ahead, before, rudder_fraction, near_miss, term, collision, goal_d) = (
        &gdx[..n],
        &gdy[..n],
        &starboard[..n],
        &ahead[..n],
        &before[..n],
        &rudder_fraction[..n],
        &near_miss[..n],
        &term[..n],
        &collision[..n],
        &mut goal_d[..n],
    );
    let mut fixup = false;
    match cfg.preset {
        RewardPreset::Shaped => {
            let s = &cfg.shaped;
            let heading = s.heading_weight != 0.0;
            for i in 0..n {
                let d = (gdx[i] * gdx[i] + gdy[i] * gdy[i]).sqrt();
                goal_d[i] = d;
                let (he, zero) = fast_atan2_lane(starboard[i], ahead[i]);
                let he = if heading { he } else { 0.0 };
                fixup |= heading & zero;
                reward[i] = shaped_base(
                    s,
                    inv_scale,
                    before[i],
                    d,
                    he,
                    rudder_fraction[i],
                    near_miss[i],
                ) + term[i];
            }
        }
        RewardPreset::Paper => {
            let p = &cfg.paper;
            for i in 0..n {
                let d = (gdx[i] * gdx[i] + gdy[i] * gdy[i]).sqrt();
                goal_d[i] = d;
                let hit = collision[i] != 0;
                let (he, zero) = fast_atan2_lane(starboard[i], ahead[i]);
                let he = if hit { he } else { 0.0 };
                fixup |= hit & zero;
                reward[i] = paper_reward(p, d, he, hit);
            }
        }
    }
    fixup
}
