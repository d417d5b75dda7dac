//! The batched multi-vessel environment: many episodes stepped per call, with automatic reset
//! through a [`ScenarioSource`].
//!
//! Each of the `n_envs` episodes has `max_vessels` slots; slot `e * max_vessels + v` holds vessel
//! `v` of episode `e`. A step, per episode: scripted controllers choose their rudder, policy
//! vessels take theirs from `actions`, all moving vessels integrate (`vessel::integrate`), then
//! collisions are checked over the whole step (closest approach between the start and the end
//! positions, so nothing tunnels), goals, area bounds, rewards and the step limit are applied,
//! and observations of the new state are written. An episode ends when all its policy vessels
//! are done (or, with none, all vessels), or at the step limit.
//!
//! Layout and order, chosen for speed (the results are those of stepping each episode on its
//! own with the per-vessel formulas, bit for bit, on every CPU):
//! - One array of slots over all episodes, each slot holding its vessel's whole state, so an
//!   episode's vessels are one contiguous sub-slice (no per-variable bounds checks or pointer
//!   set-up per episode); per-episode data (area, obstacles, counters) in small arrays.
//! - A step runs in phases over all episodes: controls of every moving vessel, then their
//!   dynamics all at once (`vessel::VesselBatch`: the states as arrays, RK4 stage by stage in
//!   loops over all vessels), then collisions and events episode by episode, the rewards of all
//!   vessels at once (`RewardBatch`), statuses and episode ends, resets, and the observations
//!   of every slot in one pass. Vessels of different episodes never interact, so only the
//!   order of independent work changes.
//! - The phases are compiled twice, for baseline x86-64 and for AVX2, and the CPU picks at run
//!   time (`multiversion`). No FMA and no reassociation: every vector lane performs the scalar
//!   operations in the scalar order, so both versions give the same bits.
//! - Loops over many vessels with short bodies, rather than one long body per vessel: a
//!   vessel's RK4 step or reward is a long chain of dependent operations, and short loops let
//!   the processor overlap many vessels' chains (and the compiler use vector registers).
//! - Work the results do not depend on is skipped: a separation's square root where it cannot
//!   lower a minimum or count as a near miss, the closest-approach division where the clamp to
//!   [0, 1] decides; the goal distance and δ/δ_max of the reward are reused by the observation.
//! - Observations are computed only for slots with an acting policy vessel; others are zero.
//! - `vo` vessels choose their course first, from the state before the step, in one pass out of
//!   line over the episodes that have one (`BatchEnv::vo_all`); without `vo` vessels the step
//!   does what it did before, bit for bit.
//!
//! Where each phase lives: this file holds the slots, `BatchEnv`'s set-up, reset and `step`;
//! `dynamics` step 1 (controls and integration), `events` steps 2–4 (collisions, goals,
//! COLREGs roles, the reward inputs, statuses and episode ends), `reward_batch` the rewards
//! of all vessels (the formulas are `reward`'s), `observe` the observation writer (the
//! features `obs` documents), `outcome` what an ended episode reports.

mod dynamics;
mod events;
mod observe;
mod outcome;
mod reward_batch;
#[cfg(test)]
mod tests;

use std::sync::Arc;

use multiversion::multiversion;

use crate::config::{DoneVessels, EnvConfig};
use crate::error::{Result, SimError};
use crate::obs::obs_dim;
use crate::reward::StepEvent;
use crate::risk::EncounterClass;
use crate::scenario::{Controller, Scenario, WaterArea};
use crate::units::{deg_to_rad, rad_to_deg, wrap_pi};
use crate::vessel::{Dynamics, VesselBatch, VesselState};
use crate::vo::{Target, VoMemory, VoScratch};

use observe::ObsGeom;
pub use outcome::{EpisodeSummary, Outcome, VesselOutcome, VesselStatus};
use reward_batch::RewardBatch;

/// The paper's action set (§3.2.2): rudder commands in degrees, negative = port.
pub const RUDDER_ACTIONS_DEG: [f64; 5] = [-35.0, -15.0, 0.0, 15.0, 35.0];
/// Number of discrete actions.
pub const N_ACTIONS: usize = RUDDER_ACTIONS_DEG.len();

/// Supplies the next scenario of an episode that just ended (task sampling lives outside).
pub trait ScenarioSource {
    fn next_scenario(&mut self, env_index: usize) -> Arc<Scenario>;
}

/// The same scenario for ever.
#[derive(Debug, Clone)]
pub struct FixedScenario(pub Arc<Scenario>);

impl ScenarioSource for FixedScenario {
    fn next_scenario(&mut self, _env_index: usize) -> Arc<Scenario> {
        self.0.clone()
    }
}

/// What one `step` produced. Buffers are reused between calls.
#[derive(Debug, Clone, Default)]
pub struct StepOutput {
    /// [n_envs, max_vessels, obs_dim]: observations after the step (after a reset, of the new
    /// episode). Zero for slots that are not acting policy vessels.
    pub obs: Vec<f32>,
    /// [n_envs, max_vessels]: reward of the transition each slot just made.
    pub reward: Vec<f32>,
    /// [n_envs, max_vessels]: the slot's vessel finished on this step.
    pub vessel_done: Vec<bool>,
    /// [n_envs, max_vessels]: the vessel finished by the step limit (a truncation, not a terminal
    /// state: bootstrap from the value).
    pub truncated: Vec<bool>,
    /// [n_envs, max_vessels]: after the step, the slot is a policy vessel that must act next.
    pub agent_active: Vec<bool>,
    /// \[n_envs\]: the episode ended on this step.
    pub episode_done: Vec<bool>,
    /// Summaries of the episodes that ended on this step.
    pub finished: Vec<EpisodeSummary>,
}

/// A read-only view of one vessel, for recording trajectories.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VesselView {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_deg: f64,
    pub speed_mps: f64,
    pub rudder_deg: f64,
    pub yaw_rate_deg_per_s: f64,
    pub status: VesselStatus,
    pub last_reward: f64,
    pub episode_return: f64,
}

/// Everything the environment keeps about one vessel slot, stored together (one array of slots
/// over all episodes) so that a step reaches a vessel's whole state through one index.
#[derive(Debug, Clone)]
struct Slot {
    /// Position, heading (with its sine and cosine), yaw rate and rudder angle.
    state: VesselState,
    speed_mps: f64,
    dynamics: Dynamics,
    goal_x_m: f64,
    goal_y_m: f64,
    goal_radius_m: f64,
    /// Distance to the goal at the end of the last step (or at reset); the observation uses it.
    goal_distance_m: f64,
    /// δ/δ_max at the end of the last step (or at reset); the observation uses it.
    rudder_ratio: f64,
    length_m: f64,
    beam_m: f64,
    obstacle_clearance_m: f64,
    pd_gains: (f64, f64),
    controller: Controller,
    is_agent: bool,
    present: bool,
    status: VesselStatus,
    collided_with: Option<u32>,
    last_reward: f64,
    episode_return: f64,
    min_separation_m: f64,
    path_length_m: f64,
    steps_active: u32,
    // Scratch of the current step: the position before it, what happened, the near-miss sum.
    x0: f64,
    y0: f64,
    event: StepEvent,
    near_miss: f64,
    /// Σ of the step's COLREGs violations (only with `reward.shaped.colregs_weight` > 0).
    colregs: f64,
    /// The rudder command of the current step (at a reset, the initial rudder angle).
    command_rad: f64,
    /// The last non-zero rudder command (0 until there is one): the side the rudder was last
    /// put to, for `RudderChangeOn::Reversal`.
    side_command_rad: f64,
    /// The change of the command that `rudder_change_weight` charges this step, per full
    /// travel 2 δ_max (`RudderChangeOn`).
    command_change: f64,
}

impl Slot {
    /// An empty slot (no vessel).
    fn empty() -> Self {
        Self {
            state: VesselState {
                x_m: 0.0,
                y_m: 0.0,
                heading_rad: 0.0,
                sin_psi: 0.0,
                cos_psi: 1.0,
                yaw_rate_rad_per_s: 0.0,
                rudder_rad: 0.0,
            },
            speed_mps: 0.0,
            dynamics: Dynamics {
                gain_per_s: 0.0,
                inv_time_constant_per_s: 1.0,
                n3_s2: 0.0,
                max_rudder_rad: 0.0,
                rudder_rate_rad_per_s: 0.0,
                max_yaw_rate_rad_per_s: 0.0,
            },
            goal_x_m: 0.0,
            goal_y_m: 0.0,
            goal_radius_m: 0.0,
            goal_distance_m: 0.0,
            rudder_ratio: 0.0,
            length_m: 0.0,
            beam_m: 0.0,
            obstacle_clearance_m: 0.0,
            pd_gains: (0.0, 0.0),
            controller: Controller::KeepCourse,
            is_agent: false,
            present: false,
            status: VesselStatus::Done(Outcome::Timeout),
            collided_with: None,
            last_reward: 0.0,
            episode_return: 0.0,
            min_separation_m: f64::INFINITY,
            path_length_m: 0.0,
            steps_active: 0,
            x0: 0.0,
            y0: 0.0,
            event: StepEvent::None,
            near_miss: 0.0,
            colregs: 0.0,
            command_rad: 0.0,
            side_command_rad: 0.0,
            command_change: 0.0,
        }
    }

    #[inline(always)]
    fn active(&self) -> bool {
        // A match on the discriminant, not the derived `==` (which also compares the payload).
        matches!(self.status, VesselStatus::Active)
    }
}

/// The switches of [`DoneVessels`] as flags, read once per step.
#[derive(Debug, Clone, Copy)]
struct DoneRules {
    /// Done vessels are still seen and collided with (not `remove`).
    interact: bool,
    /// Done vessels keep moving (`keep-course`).
    move_on: bool,
    /// Done vessels stop turning (`hold`).
    hold: bool,
}

impl DoneRules {
    fn new(d: DoneVessels) -> Self {
        Self {
            interact: d != DoneVessels::Remove,
            move_on: d == DoneVessels::KeepCourse,
            hold: d == DoneVessels::Hold,
        }
    }
}

/// The batched environment.
#[derive(Debug)]
pub struct BatchEnv {
    config: EnvConfig,
    n_envs: usize,
    max_vessels: usize,
    obs_dim: usize,
    /// Per slot (n_envs * max_vessels).
    slots: Vec<Slot>,
    /// Scratch: the slots that move in the current step, in order, and their vessels as arrays.
    moving: Vec<u32>,
    batch: VesselBatch,
    /// Scratch: per slot, the inputs and results of this step's rewards.
    rewards: RewardBatch,
    // Per episode.
    scenario: Vec<Option<Arc<Scenario>>>,
    n_vessels: Vec<usize>,
    area: Vec<WaterArea>,
    geom: Vec<ObsGeom>,
    obstacles: Vec<Vec<[f64; 3]>>,
    step_count: Vec<u32>,
    max_steps: Vec<u32>,
    episode_over: Vec<bool>,
    /// Per episode: some vessel is steered by `vo` (only those episodes run it), and how many
    /// episodes have one (none: the step never looks at the `vo` state).
    has_vo: Vec<bool>,
    vo_episodes: usize,
    /// Per slot: what the `vo` controller remembers between steps, and where the vessel
    /// started (its route to the goal begins there; `vo` follows it). Kept out of `Slot`, whose
    /// layout the other controllers' hot loops are tuned for.
    vo_memory: Vec<VoMemory>,
    /// Own ship's latched COLREGs role toward each other vessel, `[slot · max_vessels + other]`:
    /// taken when a risk of collision first appears and kept until it is gone, so that a
    /// give-way vessel's own starboard turn does not make her the stand-on one (`NoEncounter`:
    /// none). Kept only where the reward or the observation uses it.
    colregs_roles: Vec<EncounterClass>,
    route_start: Vec<(f64, f64)>,
    /// Scratch of the `vo` controller: buffers, the targets of one vessel, and per slot the
    /// course chosen for this step.
    vo_scratch: VoScratch,
    vo_targets: Vec<Target>,
    vo_course: Vec<f64>,
}

/// Euclidean norm without `hypot`'s overflow guards (several times faster; coordinates here are
/// far from overflow).
#[inline]
fn norm(x: f64, y: f64) -> f64 {
    (x * x + y * y).sqrt()
}

/// Hard-over PD heading controller for `goal-seeking` and `vo`: δ = kp·e − kd·r, with kd chosen
/// for a damping ratio of 0.9 on the Nomoto model (ω² = K·kp/T, 2ζω = (1 + K·kd)/T).
pub(crate) fn pd_gains(d: &Dynamics) -> (f64, f64) {
    let kp = 2.0;
    let t = 1.0 / d.inv_time_constant_per_s;
    let omega = (d.gain_per_s * kp / t).sqrt();
    let kd = ((2.0 * 0.9 * omega * t - 1.0) / d.gain_per_s).max(0.0);
    (kp, kd)
}

impl BatchEnv {
    /// An environment of `n_envs` episodes with room for `max_vessels` vessels each; every
    /// episode starts from `initial` (use [`BatchEnv::reset_env`] to give them different ones).
    pub fn new(
        config: EnvConfig,
        n_envs: usize,
        max_vessels: usize,
        initial: Arc<Scenario>,
    ) -> Result<Self> {
        config.validate()?;
        if n_envs == 0 || max_vessels == 0 {
            return Err(SimError::InvalidConfig {
                field: "n_envs/max_vessels".into(),
                value: format!("{n_envs}/{max_vessels}"),
                message: "must both be ≥ 1".into(),
            });
        }
        let n = n_envs * max_vessels;
        let obs_dim = obs_dim(&config.observation);
        let empty_area = WaterArea {
            x_min_m: 0.0,
            x_max_m: 1.0,
            y_min_m: 0.0,
            y_max_m: 1.0,
        };
        let rewards = RewardBatch::new(n, &config.reward);
        let mut env = Self {
            config,
            n_envs,
            max_vessels,
            obs_dim,
            slots: vec![Slot::empty(); n],
            moving: Vec::with_capacity(n),
            batch: VesselBatch::with_capacity(n),
            rewards,
            scenario: vec![None; n_envs],
            n_vessels: vec![0; n_envs],
            area: vec![empty_area; n_envs],
            geom: vec![ObsGeom::new(&empty_area); n_envs],
            obstacles: vec![Vec::new(); n_envs],
            step_count: vec![0; n_envs],
            max_steps: vec![0; n_envs],
            episode_over: vec![false; n_envs],
            has_vo: vec![false; n_envs],
            vo_episodes: 0,
            vo_memory: vec![VoMemory::default(); n],
            colregs_roles: vec![EncounterClass::NoEncounter; n * max_vessels],
            route_start: vec![(0.0, 0.0); n],
            vo_scratch: VoScratch::default(),
            vo_targets: Vec::new(),
            vo_course: vec![0.0; n],
        };
        for e in 0..n_envs {
            env.reset_env(e, initial.clone())?;
        }
        Ok(env)
    }

    pub fn config(&self) -> &EnvConfig {
        &self.config
    }
    pub fn n_envs(&self) -> usize {
        self.n_envs
    }
    pub fn max_vessels(&self) -> usize {
        self.max_vessels
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// The scenario episode `e` is running.
    pub fn scenario(&self, e: usize) -> &Arc<Scenario> {
        self.scenario[e]
            .as_ref()
            .expect("every episode has a scenario after new()")
    }
    pub fn step_count(&self, e: usize) -> u32 {
        self.step_count[e]
    }
    pub fn episode_over(&self, e: usize) -> bool {
        self.episode_over[e]
    }

    /// Puts episode `e` at the start of `scenario`. The scenario must be valid for this config
    /// (`Scenario::validate`) and have at most `max_vessels` vessels.
    pub fn reset_env(&mut self, e: usize, scenario: Arc<Scenario>) -> Result<()> {
        if scenario.vessels.len() > self.max_vessels {
            return Err(SimError::Shape {
                what: "scenario vessels (max_vessels)",
                expected: self.max_vessels,
                actual: scenario.vessels.len(),
            });
        }
        let base = e * self.max_vessels;
        for slot in &mut self.slots[base..base + self.max_vessels] {
            slot.present = false;
            slot.is_agent = false;
            slot.status = VesselStatus::Done(Outcome::Timeout);
        }
        for (v, spec) in scenario.vessels.iter().enumerate() {
            let t = self.config.vessel_type_of(&spec.name, &spec.vessel_type)?;
            let slot = &mut self.slots[base + v];
            slot.state =
                VesselState::new(spec.x_m, spec.y_m, wrap_pi(deg_to_rad(spec.heading_deg)));
            slot.speed_mps = spec.speed_mps.unwrap_or(t.service_speed_mps);
            slot.goal_x_m = spec.goal_x_m;
            slot.goal_y_m = spec.goal_y_m;
            slot.goal_radius_m = spec.goal_radius_m;
            self.route_start[base + v] = (spec.x_m, spec.y_m);
            slot.goal_distance_m = norm(spec.goal_x_m - spec.x_m, spec.goal_y_m - spec.y_m);
            slot.dynamics = Dynamics::from_type(t);
            slot.rudder_ratio = slot.state.rudder_rad / slot.dynamics.max_rudder_rad;
            slot.length_m = t.length_m;
            slot.beam_m = t.beam_m;
            slot.obstacle_clearance_m = self
                .config
                .collision
                .obstacle_clearance_m
                .unwrap_or(0.5 * t.length_m);
            slot.pd_gains = pd_gains(&slot.dynamics);
            slot.controller = spec.controller;
            slot.is_agent = spec.controller == Controller::Policy;
            slot.present = true;
            slot.status = VesselStatus::Active;
            slot.collided_with = None;
            slot.last_reward = 0.0;
            slot.episode_return = 0.0;
            slot.min_separation_m = f64::INFINITY;
            slot.path_length_m = 0.0;
            slot.steps_active = 0;
            slot.command_rad = slot.state.rudder_rad;
            slot.side_command_rad = slot.state.rudder_rad;
            slot.command_change = 0.0;
        }
        let nv = scenario.vessels.len();
        self.n_vessels[e] = nv;
        self.area[e] = scenario.area;
        self.geom[e] = ObsGeom::new(&scenario.area);
        self.obstacles[e] = scenario
            .obstacles
            .iter()
            .map(|o| [o.x_m, o.y_m, o.radius_m])
            .collect();
        self.step_count[e] = 0;
        self.max_steps[e] = match scenario.max_duration_s {
            Some(d) => ((d / self.config.time_step_s).ceil() as u32).max(1),
            None => self.config.max_steps,
        };
        self.episode_over[e] = false;
        let has_vo = scenario
            .vessels
            .iter()
            .any(|v| v.controller == Controller::Vo);
        self.vo_episodes = self.vo_episodes + usize::from(has_vo) - usize::from(self.has_vo[e]);
        self.has_vo[e] = has_vo;
        for memory in &mut self.vo_memory[base..base + self.max_vessels] {
            memory.clear();
        }
        let mv = self.max_vessels;
        self.colregs_roles[base * mv..(base + mv) * mv].fill(EncounterClass::NoEncounter);
        // Initial separations count toward the minimum.
        let slots = &mut self.slots[base..base + nv];
        for a in 0..nv {
            for b in (a + 1)..nv {
                let d = norm(
                    slots[b].state.x_m - slots[a].state.x_m,
                    slots[b].state.y_m - slots[a].state.y_m,
                );
                slots[a].min_separation_m = slots[a].min_separation_m.min(d);
                slots[b].min_separation_m = slots[b].min_separation_m.min(d);
            }
        }
        self.scenario[e] = Some(scenario);
        Ok(())
    }

    /// Marks slots as agents (policy vessels in the original scenario) even though a scripted
    /// controller drives them, so that episode termination and summaries treat a scripted
    /// baseline exactly like the policy it is compared with.
    pub fn set_agent_flags(&mut self, e: usize, agent: &[bool]) {
        let base = e * self.max_vessels;
        for (v, &a) in agent.iter().enumerate().take(self.n_vessels[e]) {
            self.slots[base + v].is_agent = a;
        }
    }

    /// A view of vessel `v` of episode `e`.
    pub fn vessel(&self, e: usize, v: usize) -> VesselView {
        let slot = &self.slots[e * self.max_vessels + v];
        let s = &slot.state;
        VesselView {
            x_m: s.x_m,
            y_m: s.y_m,
            heading_deg: crate::units::wrap_360_deg(rad_to_deg(s.heading_rad)),
            speed_mps: slot.speed_mps,
            rudder_deg: rad_to_deg(s.rudder_rad),
            yaw_rate_deg_per_s: rad_to_deg(s.yaw_rate_rad_per_s),
            status: slot.status,
            last_reward: slot.last_reward,
            episode_return: slot.episode_return,
        }
    }

    /// Number of vessels in episode `e`.
    pub fn n_vessels(&self, e: usize) -> usize {
        self.n_vessels[e]
    }

    /// Positions of the slots of episode `e` that still interact (for communication masks).
    pub fn interacting(&self, e: usize, v: usize) -> bool {
        let slot = &self.slots[e * self.max_vessels + v];
        slot.present && (slot.active() || DoneRules::new(self.config.done_vessels).interact)
    }

    /// Allocates output buffers of the right sizes.
    pub fn new_output(&self) -> StepOutput {
        let n = self.n_envs * self.max_vessels;
        let mut out = StepOutput {
            obs: vec![0.0; n * self.obs_dim],
            reward: vec![0.0; n],
            vessel_done: vec![false; n],
            truncated: vec![false; n],
            agent_active: vec![false; n],
            episode_done: vec![false; self.n_envs],
            finished: Vec::new(),
        };
        observe_all(self, &mut out);
        out
    }

    /// Observations of the current state (e.g. the first of an episode) into `out`.
    pub fn observe(&self, out: &mut StepOutput) {
        observe_all(self, out);
    }

    /// Advances every running episode by one decision interval. `actions` has one entry per slot
    /// ([n_envs, max_vessels], an index into [`RUDDER_ACTIONS_DEG`]); entries of slots that are
    /// not acting policy vessels are ignored. Episodes that end are reset from `source` (their
    /// observations in `out` are then the new episode's first); without a source they stay over
    /// and later steps leave them unchanged.
    pub fn step(
        &mut self,
        actions: &[u8],
        out: &mut StepOutput,
        mut source: Option<&mut dyn ScenarioSource>,
    ) -> Result<()> {
        let n = self.n_envs * self.max_vessels;
        if actions.len() != n {
            return Err(SimError::Shape {
                what: "actions",
                expected: n,
                actual: actions.len(),
            });
        }
        // Cheap scan first; the slots are looked at only when some index is out of range.
        if actions.iter().any(|&a| (a as usize) >= N_ACTIONS)
            && let Some((&bad, _)) = actions.iter().zip(&self.slots).find(|&(&a, slot)| {
                (a as usize) >= N_ACTIONS
                    && slot.present
                    && slot.active()
                    && slot.controller == Controller::Policy
            })
        {
            return Err(SimError::Shape {
                what: "action index (must be < 5)",
                expected: N_ACTIONS,
                actual: bad as usize,
            });
        }
        if out.reward.len() != n
            || out.obs.len() != n * self.obs_dim
            || out.episode_done.len() != self.n_envs
        {
            *out = self.new_output();
        }
        out.finished.clear();
        out.reward.fill(0.0);
        out.vessel_done.fill(false);
        out.truncated.fill(false);
        out.episode_done.fill(false);
        // Dynamics, collisions, rewards and statuses of every running episode (compiled for the
        // CPU's vector extensions where it has them), then summaries and resets in episode order.
        advance(self, actions, out);
        for e in 0..self.n_envs {
            if out.episode_done[e] {
                out.finished.push(self.summary(e));
                self.episode_over[e] = true;
                if let Some(src) = source.as_deref_mut() {
                    let next = src.next_scenario(e);
                    self.reset_env(e, next)?;
                }
            }
        }
        // Observations of every episode after all have stepped (an episode's observation
        // depends on its own state only).
        observe_all(self, out);
        Ok(())
    }

    fn summary(&self, e: usize) -> EpisodeSummary {
        let base = e * self.max_vessels;
        let scenario = self.scenario(e);
        let vessels = (0..self.n_vessels[e])
            .map(|v| {
                let slot = &self.slots[base + v];
                let outcome = match slot.status {
                    VesselStatus::Done(o) => o,
                    VesselStatus::Active => Outcome::Timeout,
                };
                let collided_with = match (outcome, slot.collided_with) {
                    (Outcome::VesselCollision, Some(j)) => {
                        Some(scenario.vessels[j as usize].name.clone())
                    }
                    (Outcome::ObstacleCollision, Some(k)) => {
                        Some(scenario.obstacles[k as usize].label(k as usize))
                    }
                    _ => None,
                };
                VesselOutcome {
                    name: scenario.vessels[v].name.clone(),
                    is_agent: slot.is_agent,
                    controller: slot.controller,
                    outcome,
                    collided_with,
                    min_separation_m: slot.min_separation_m,
                    episode_return: slot.episode_return,
                    steps: slot.steps_active,
                    path_length_m: slot.path_length_m,
                }
            })
            .collect();
        EpisodeSummary {
            env_index: e,
            scenario: scenario.name.clone(),
            steps: self.step_count[e],
            duration_s: f64::from(self.step_count[e]) * self.config.time_step_s,
            vessels,
        }
    }
}

/// The hot part of [`BatchEnv::step`]: dynamics of every moving vessel, then collisions,
/// rewards and statuses episode by episode; sets `out.episode_done` for the episodes that end.
/// Compiled twice, for baseline x86-64 and for AVX2, and dispatched on the CPU at run time. No
/// FMA: every lane does exactly the scalar operations, so both versions give the same bits.
#[multiversion(targets("x86_64+avx2"))]
fn advance(env: &mut BatchEnv, actions: &[u8], out: &mut StepOutput) {
    env.integrate_all(actions);
    env.step_events();
    env.rewards.compute(&env.config.reward, &env.slots);
    env.finish_episodes(out);
}

/// [`BatchEnv::write_observations`], dispatched like [`advance`].
#[multiversion(targets("x86_64+avx2"))]
fn observe_all(env: &BatchEnv, out: &mut StepOutput) {
    env.write_observations(out);
}
