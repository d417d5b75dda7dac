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

use std::sync::Arc;

use multiversion::multiversion;
use serde::{Deserialize, Serialize};

use crate::collision::{in_domain_sc, segment_min_distance_sq};
use crate::config::{
    DoneVessels, EnvConfig, RewardConfig, RewardPreset, RudderChangeOn, VesselCollisionModel,
};
use crate::error::{Result, SimError};
use crate::obs::{
    BOUNDARY_FEATURES, GOAL_BEARING_FEATURES, OBSTACLE_FEATURES, OWN_FEATURES, ROLE_FEATURES, TopK,
    VESSEL_FEATURES, obs_dim, ray_circle_m,
};
use crate::reward::{RewardInputs, StepEvent, colregs_violation, step_reward_scaled};
use crate::risk::{
    ColregsThresholds, EncounterClass, classify_geometry, cpa_relative, relative_geometry_deg,
};
use crate::scenario::{Controller, Scenario, WaterArea};
use crate::units::{bearing_rad, deg_to_rad, fast_atan2, rad_to_deg, wrap_pi};
use crate::vessel::{Dynamics, VesselBatch, VesselState};
use crate::vo::{self, OwnShip, Target, VoMemory, VoScratch};

/// The paper's action set (§3.2.2): rudder commands in degrees, negative = port.
pub const RUDDER_ACTIONS_DEG: [f64; 5] = [-35.0, -15.0, 0.0, 15.0, 35.0];
/// Number of discrete actions.
pub const N_ACTIONS: usize = RUDDER_ACTIONS_DEG.len();

/// How a vessel's episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    Goal,
    VesselCollision,
    ObstacleCollision,
    OutOfArea,
    Timeout,
}

impl Outcome {
    pub fn is_collision(self) -> bool {
        matches!(
            self,
            Self::VesselCollision | Self::ObstacleCollision | Self::OutOfArea
        )
    }
}

/// A vessel's status during an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VesselStatus {
    Active,
    Done(Outcome),
}

/// One vessel's result in a finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VesselOutcome {
    pub name: String,
    /// The vessel was a `policy` vessel in the scenario (even if a scripted controller drove it).
    pub is_agent: bool,
    pub controller: Controller,
    pub outcome: Outcome,
    /// The other vessel's name or the obstacle's label for collisions.
    pub collided_with: Option<String>,
    /// Smallest separation to any other vessel present, over the episode (within steps too).
    pub min_separation_m: f64,
    pub episode_return: f64,
    pub steps: u32,
    pub path_length_m: f64,
}

/// A finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    pub env_index: usize,
    pub scenario: String,
    pub steps: u32,
    pub duration_s: f64,
    pub vessels: Vec<VesselOutcome>,
}

impl EpisodeSummary {
    /// Every policy vessel reached its goal.
    pub fn success(&self) -> bool {
        self.vessels
            .iter()
            .filter(|v| v.is_agent)
            .all(|v| v.outcome == Outcome::Goal)
    }
}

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
    /// [n_envs]: the episode ended on this step.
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

/// Per-episode constants of the observation, computed at reset: the area's centre and the
/// reciprocals of its half extents.
#[derive(Debug, Clone, Copy)]
struct ObsGeom {
    cx: f64,
    cy: f64,
    inv_hw: f64,
    inv_hh: f64,
}

impl ObsGeom {
    fn new(area: &WaterArea) -> Self {
        Self {
            cx: 0.5 * (area.x_min_m + area.x_max_m),
            cy: 0.5 * (area.y_min_m + area.y_max_m),
            inv_hw: 2.0 / area.width_m(),
            inv_hh: 2.0 / area.height_m(),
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
            let t = self.config.vessel_type(&spec.vessel_type).ok_or_else(|| {
                SimError::UnknownVesselType {
                    vessel: spec.name.clone(),
                    vessel_type: spec.vessel_type.clone(),
                    known: self
                        .config
                        .vessel_types
                        .keys()
                        .cloned()
                        .collect::<Vec<_>>()
                        .join(", "),
                }
            })?;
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

    /// Step 1 of every running episode, in one pass over the slots before anything else:
    /// controls (scripted controllers, policy actions) and dynamics. Vessels do not interact
    /// here, so doing all episodes first changes nothing but the order of independent work.
    #[inline(always)]
    fn integrate_all(&mut self, actions: &[u8]) {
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
    fn vo_all(&mut self) {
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

    /// Steps 2 and 3 of every running episode (after `integrate_all`): vessel–vessel
    /// collisions, then obstacles, area and goal, and the inputs of the rewards.
    ///
    /// The episode's slots are taken as one sub-slice of length `n_vessels` and the config's
    /// switches are read once, so the per-vessel loops carry almost no bounds checks.
    #[inline(always)]
    fn step_events(&mut self) {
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
        let change_weight = cfg.reward.shaped.rudder_change_weight;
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
                rw_term[i] = event_term[ev as usize]
                    - colregs_weight * slot.colregs
                    - change_weight * slot.command_change
                    - land_weight * land;
                rw_collision[i] = if ev.is_collision() { u64::MAX } else { 0 };
            }
        }
    }

    /// Step 4 of every running episode, after [`RewardBatch::compute`]: rewards and statuses;
    /// then step 5, the step limit and the episode's end (`out.episode_done`).
    #[inline(always)]
    fn finish_episodes(&mut self, out: &mut StepOutput) {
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

    /// Writes the observations (and agent_active flags) of every episode: one pass over all
    /// slots, after every episode has stepped (and reset), with the config's constants computed
    /// once.
    ///
    /// Every entry of an acting slot's vector is written exactly once (features, or zeros for
    /// empty vessel and obstacle entries), so the buffer is never cleared first.
    #[inline(always)]
    fn write_observations(&self, out: &mut StepOutput) {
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
fn encounter_class(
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

/// Per slot, what this step's reward needs and the reward itself, as arrays (entries of slots
/// without an active vessel are stale and ignored), so that the goal distances, heading errors
/// and rewards of all vessels run in vector instructions, with exactly the operations of
/// `norm`, `fast_atan2` and `step_reward` per vessel.
#[derive(Debug, Clone)]
struct RewardBatch {
    /// The shaped reward's term per [`StepEvent`] (as its discriminant).
    event_term: [f64; 5],
    gdx: Vec<f64>,
    gdy: Vec<f64>,
    /// The goal vector in the own frame: atan2(starboard, ahead) is the heading error.
    starboard: Vec<f64>,
    ahead: Vec<f64>,
    before: Vec<f64>,
    rudder_fraction: Vec<f64>,
    near_miss: Vec<f64>,
    /// Σ of the step's COLREGs violations (for the scalar fix-up; `term` holds its share).
    colregs: Vec<f64>,
    /// The step's rudder command change (for the scalar fix-up; `term` holds its share).
    command_change: Vec<f64>,
    /// The step's land near miss (for the scalar fix-up; `term` holds its share).
    land_near_miss: Vec<f64>,
    /// `event_term` of the step's event.
    term: Vec<f64>,
    /// All ones for collision events (vessel, obstacle, out of area).
    collision: Vec<u64>,
    goal_d: Vec<f64>,
    reward: Vec<f64>,
}

impl RewardBatch {
    fn new(n: usize, cfg: &RewardConfig) -> Self {
        let s = &cfg.shaped;
        let v = |x: f64| vec![x; n];
        Self {
            event_term: [
                0.0,
                s.goal_bonus,
                -s.vessel_collision_penalty,
                -s.obstacle_collision_penalty,
                -s.out_of_area_penalty,
            ],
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
    fn compute(&mut self, cfg: &RewardConfig, slots: &[Slot]) {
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
                let (he, zero) = atan2_lane(starboard[i], ahead[i]);
                let he = if heading { he } else { 0.0 };
                fixup |= heading & zero;
                let mut r = s.progress_weight * (before[i] - d) * inv_scale
                    - s.distance_weight * d * inv_scale
                    - s.heading_weight * he.abs() * std::f64::consts::FRAC_1_PI
                    - s.rudder_weight * rudder_fraction[i]
                    - s.near_miss_weight * near_miss[i]
                    - s.step_penalty;
                r += term[i];
                reward[i] = r;
            }
        }
        RewardPreset::Paper => {
            let p = &cfg.paper;
            for i in 0..n {
                let d = (gdx[i] * gdx[i] + gdy[i] * gdy[i]).sqrt();
                goal_d[i] = d;
                let hit = collision[i] != 0;
                let (he, zero) = atan2_lane(starboard[i], ahead[i]);
                let he = if hit { he } else { 0.0 };
                fixup |= hit & zero;
                let r_dist = -d / p.distance_scale_m;
                let r_angle = -he.abs();
                reward[i] = if hit {
                    r_dist + r_angle - p.lambda_collision
                } else {
                    r_dist
                };
            }
        }
    }
    fixup
}

/// [`fast_atan2`] without its branches (selects instead), and whether both arguments are zero
/// (then the value is not `fast_atan2`'s and the caller must take the library's).
#[inline(always)]
fn atan2_lane(y: f64, x: f64) -> (f64, bool) {
    use std::f64::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let swap = ay > ax;
    let num = if swap { ax } else { ay };
    let den = if swap { ay } else { ax };
    let t = num / den;
    let t2 = t * t;
    const C: [f64; 7] = crate::units::FAST_ATAN2_COEFFS;
    let r = t
        * (C[0] + t2 * (C[1] + t2 * (C[2] + t2 * (C[3] + t2 * (C[4] + t2 * (C[5] + t2 * C[6]))))));
    let r = if swap { FRAC_PI_2 - r } else { r };
    let r = if x < 0.0 { PI - r } else { r };
    (r.copysign(y), den == 0.0)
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

/// `x.clamp(lo, hi) as f32` without `f64::clamp`'s check of its bounds (NaN passes through as
/// in `clamp`).
#[inline(always)]
fn clamp_f32(x: f64, lo: f64, hi: f64) -> f32 {
    let v = if x < lo { lo } else { x };
    let v = if v > hi { hi } else { v };
    v as f32
}

/// The land near miss of a vessel at (x, y) (`ShapedReward`): over the obstacles, the largest
/// max(0, 1 − gap / `distance_m`), gap the distance to the obstacle's edge widened by the
/// vessel's `clearance_m`. 0 where no obstacle is that close; 1 on the boundary or inside it.
#[inline]
fn land_near_miss(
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{Obstacle, VesselSpec};

    fn vessel(
        name: &str,
        controller: Controller,
        x: f64,
        y: f64,
        heading: f64,
        gx: f64,
        gy: f64,
    ) -> VesselSpec {
        VesselSpec {
            name: name.into(),
            vessel_type: "coastal".into(),
            controller,
            x_m: x,
            y_m: y,
            heading_deg: heading,
            speed_mps: Some(6.0),
            goal_x_m: gx,
            goal_y_m: gy,
            goal_name: None,
            goal_radius_m: 150.0,
        }
    }

    fn area() -> WaterArea {
        WaterArea {
            x_min_m: -5000.0,
            x_max_m: 5000.0,
            y_min_m: -5000.0,
            y_max_m: 5000.0,
        }
    }

    fn scenario(vessels: Vec<VesselSpec>, obstacles: Vec<Obstacle>) -> Arc<Scenario> {
        let s = Scenario {
            name: "t".into(),
            description: String::new(),
            max_duration_s: None,
            area: area(),
            obstacles,
            vessels,
        };
        s.validate(&EnvConfig::default()).unwrap();
        Arc::new(s)
    }

    /// One keep-course vessel from the origin heading north to (0, 4000) and one named round
    /// obstacle.
    fn northbound_past(name: &str, x_m: f64, y_m: f64, radius_m: f64) -> Arc<Scenario> {
        scenario(
            vec![vessel(
                "A",
                Controller::KeepCourse,
                0.0,
                0.0,
                0.0,
                0.0,
                4000.0,
            )],
            vec![Obstacle {
                name: Some(name.into()),
                x_m,
                y_m,
                radius_m,
            }],
        )
    }

    fn run_to_end(env: &mut BatchEnv, action: u8) -> EpisodeSummary {
        let mut out = env.new_output();
        let actions = vec![action; env.n_envs() * env.max_vessels()];
        for _ in 0..10_000 {
            env.step(&actions, &mut out, None).unwrap();
            if let Some(s) = out.finished.first() {
                return s.clone();
            }
        }
        panic!("episode did not end");
    }

    /// Two keep-course vessels on a collision course: A heads north from (0, −3000), B heads west
    /// from (3000, 0); both at 6 m/s reach the origin at t = 500 s. With a 150 m circle they
    /// collide shortly before: separation √2·(3000 − 6t) < 150 ⇒ t > 482.3 s, i.e. step 97.
    #[test]
    fn crossing_keep_course_vessels_collide_at_the_hand_computed_step() {
        let s = scenario(
            vec![
                vessel("A", Controller::KeepCourse, 0.0, -3000.0, 0.0, 0.0, 4000.0),
                vessel(
                    "B",
                    Controller::KeepCourse,
                    3000.0,
                    0.0,
                    270.0,
                    -4000.0,
                    0.0,
                ),
            ],
            vec![],
        );
        let mut env = BatchEnv::new(EnvConfig::default(), 1, 2, s).unwrap();
        let sum = run_to_end(&mut env, 0);
        assert_eq!(sum.steps, 97, "{sum:?}");
        assert_eq!(sum.vessels[0].outcome, Outcome::VesselCollision);
        assert_eq!(sum.vessels[0].collided_with.as_deref(), Some("B"));
        assert_eq!(sum.vessels[1].collided_with.as_deref(), Some("A"));
        // At the end of step 97 (t = 485 s) the separation is √2·(3000 − 2910) = 127.28 m, the
        // minimum so far.
        assert!(
            (sum.vessels[0].min_separation_m - 2f64.sqrt() * 90.0).abs() < 1e-6,
            "{}",
            sum.vessels[0].min_separation_m
        );
    }

    /// Fast vessels cannot tunnel: two vessels 100 m apart head straight at each other at 20 m/s
    /// each and a 10 s step; they would swap places within one step.
    #[test]
    fn collision_inside_a_step_is_detected() {
        let mut v1 = vessel("A", Controller::KeepCourse, 0.0, -200.0, 0.0, 0.0, 4000.0);
        let mut v2 = vessel("B", Controller::KeepCourse, 0.0, 200.0, 180.0, 0.0, -4000.0);
        v1.speed_mps = Some(20.0);
        v2.speed_mps = Some(20.0);
        let s = scenario(vec![v1, v2], vec![]);
        let cfg = EnvConfig {
            time_step_s: 20.0,
            ..EnvConfig::default()
        };
        let mut env = BatchEnv::new(cfg, 1, 2, s).unwrap();
        let sum = run_to_end(&mut env, 0);
        assert_eq!(sum.steps, 1);
        assert_eq!(sum.vessels[0].outcome, Outcome::VesselCollision);
        assert!(sum.vessels[0].min_separation_m < 1e-6);
    }

    /// A vessel heading straight for a rock of radius 200 m at 1000 m hits it when its centre
    /// comes within 200 + 53 m (half of the coaster's 106 m): after (1000 − 253)/6 = 124.5 s,
    /// i.e. during step 25.
    #[test]
    fn obstacle_collision_at_the_hand_computed_step() {
        let s = northbound_past("rock", 0.0, 1000.0, 200.0);
        let mut env = BatchEnv::new(EnvConfig::default(), 1, 1, s).unwrap();
        let sum = run_to_end(&mut env, 0);
        assert_eq!(sum.steps, 25);
        assert_eq!(sum.vessels[0].outcome, Outcome::ObstacleCollision);
        assert_eq!(sum.vessels[0].collided_with.as_deref(), Some("rock"));
    }

    #[test]
    fn goal_seeking_reaches_a_goal_behind_it_and_keep_course_leaves_the_area() {
        let s = scenario(
            vec![vessel(
                "A",
                Controller::GoalSeeking,
                0.0,
                0.0,
                180.0,
                2000.0,
                3000.0,
            )],
            vec![],
        );
        let mut env = BatchEnv::new(EnvConfig::default(), 1, 1, s).unwrap();
        let sum = run_to_end(&mut env, 0);
        assert_eq!(sum.vessels[0].outcome, Outcome::Goal, "{sum:?}");
        let s = scenario(
            vec![vessel(
                "A",
                Controller::KeepCourse,
                0.0,
                0.0,
                90.0,
                0.0,
                3000.0,
            )],
            vec![],
        );
        let mut env = BatchEnv::new(EnvConfig::default(), 1, 1, s).unwrap();
        let sum = run_to_end(&mut env, 0);
        assert_eq!(sum.vessels[0].outcome, Outcome::OutOfArea);
        // 5000 m at 6 m/s: the boundary is crossed during step ceil(5000/30) = 167.
        assert_eq!(sum.steps, 167);
    }

    #[test]
    fn policy_actions_turn_to_starboard_and_port() {
        let s = scenario(
            vec![vessel("A", Controller::Policy, 0.0, 0.0, 0.0, 0.0, 4000.0)],
            vec![],
        );
        let mut env = BatchEnv::new(EnvConfig::default(), 1, 1, s.clone()).unwrap();
        let mut out = env.new_output();
        for _ in 0..10 {
            env.step(&[4], &mut out, None).unwrap(); // +35°: starboard
        }
        assert!(
            env.vessel(0, 0).x_m > 0.0
                && env.vessel(0, 0).heading_deg > 0.0
                && env.vessel(0, 0).heading_deg < 180.0
        );
        let mut env = BatchEnv::new(EnvConfig::default(), 1, 1, s).unwrap();
        for _ in 0..10 {
            env.step(&[0], &mut out, None).unwrap(); // −35°: port
        }
        assert!(env.vessel(0, 0).x_m < 0.0 && env.vessel(0, 0).heading_deg > 180.0);
        assert!(env.step(&[7], &mut out, None).is_err());
    }

    #[test]
    fn observation_features_in_own_frame() {
        // Own vessel heading east at the origin; the other is 1000 m north (port side) heading
        // south; goal 2000 m east (dead ahead).
        let s = scenario(
            vec![
                vessel("A", Controller::Policy, 0.0, 0.0, 90.0, 2000.0, 0.0),
                vessel(
                    "B",
                    Controller::KeepCourse,
                    0.0,
                    1000.0,
                    180.0,
                    0.0,
                    -4000.0,
                ),
            ],
            vec![Obstacle {
                name: None,
                x_m: 0.0,
                y_m: -600.0,
                radius_m: 100.0,
            }],
        );
        let env = BatchEnv::new(EnvConfig::default(), 1, 2, s).unwrap();
        let out = env.new_output();
        let o = &out.obs[..env.obs_dim()];
        let close = |a: f32, b: f64| (f64::from(a) - b).abs() < 1e-6;
        assert!(close(o[0], 1.0) && close(o[1], 0.0), "sin/cos heading");
        assert!(
            close(o[5], 2.0) && close(o[6], 0.0) && close(o[7], 2.0),
            "goal ahead 2 km"
        );
        let v = &o[13..21];
        assert!(close(v[0], 1.0));
        assert!(
            close(v[1], 0.0) && close(v[2], -1.0),
            "other is 1 km to port"
        );
        // relative velocity (0,−6) − (6,0) = (−6,−6) → ahead −0.6, starboard +0.6
        assert!(close(v[3], -0.6) && close(v[4], 0.6), "{:?}", v);
        assert!(close(v[5], 1.0));
        // cpa: p=(0,1000), v=(−6,−6): tcpa = 6000/72 = 83.33 s; dcpa = |(−500, 500)| = 707.1 m
        assert!(
            close(v[6], std::f64::consts::FRAC_1_SQRT_2) && close(v[7], 83.333333 / 600.0),
            "{:?}",
            v
        );
        let ob = &o[13 + 24..13 + 24 + 5];
        // obstacle 600 m south = starboard side when heading east
        assert!(
            close(ob[0], 1.0)
                && close(ob[1], 0.0)
                && close(ob[2], 0.6)
                && close(ob[3], 0.1)
                && close(ob[4], 0.5),
            "{:?}",
            ob
        );
        // empty vessel slots stay zero
        assert!(o[21..37].iter().all(|&f| f == 0.0));
        // scripted slot gets no observation
        assert!(!out.agent_active[1] && out.agent_active[0]);
    }

    /// Land rays: heading east with an island 600 m south (radius 100 m), the starboard ray
    /// (90° clockwise from the bow) meets its edge at 500 m; the others see no land.
    #[test]
    fn land_rays_see_the_island_on_the_starboard_side() {
        let s = scenario(
            vec![vessel("A", Controller::Policy, 0.0, 0.0, 90.0, 2000.0, 0.0)],
            vec![Obstacle {
                name: None,
                x_m: 0.0,
                y_m: -600.0,
                radius_m: 100.0,
            }],
        );
        let mut config = EnvConfig::default();
        config.observation.land_rays = 4;
        config.observation.land_ray_range_m = 2000.0;
        let env = BatchEnv::new(config, 1, 1, s).unwrap();
        let out = env.new_output();
        let o = &out.obs[..env.obs_dim()];
        let rays = &o[o.len() - 4..];
        assert!((rays[1] - 0.25).abs() < 1e-6, "{rays:?}");
        assert_eq!([rays[0], rays[2], rays[3]], [1.0, 1.0, 1.0], "{rays:?}");
    }

    /// Goal bearing: heading east (090°) with the goal 8.5 km east and 8.5 km south (135°,
    /// 45° to starboard of the bow). The clipped distance features read (5, 5) whatever the
    /// ratio; the bearing features read (sin 45°, cos 45°), and after the last block.
    #[test]
    fn goal_bearing_gives_the_direction_beyond_the_clip() {
        let s = scenario(
            vec![vessel(
                "A",
                Controller::Policy,
                -4000.0,
                4000.0,
                90.0,
                4500.0,
                -4500.0,
            )],
            vec![],
        );
        let mut config = EnvConfig::default();
        config.observation.goal_bearing = true;
        config.observation.colregs_roles = true;
        let env = BatchEnv::new(config, 1, 1, s).unwrap();
        let out = env.new_output();
        let o = &out.obs[..env.obs_dim()];
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert!(
            (o[o.len() - 2] - h).abs() < 1e-6 && (o[o.len() - 1] - h).abs() < 1e-6,
            "{o:?}"
        );
        assert_eq!([o[5], o[6]], [5.0, 5.0]);
        // a goal 3 km dead astern and 4 km to port: bearing 180° + 53.13° from the bow
        let s = scenario(
            vec![vessel(
                "A",
                Controller::Policy,
                2000.0,
                2000.0,
                0.0,
                -2000.0,
                -1000.0,
            )],
            vec![],
        );
        let mut config = EnvConfig::default();
        config.observation.goal_bearing = true;
        let env = BatchEnv::new(config, 1, 1, s).unwrap();
        let out = env.new_output();
        let o = &out.obs[..env.obs_dim()];
        assert!(
            (o[o.len() - 2] + 0.8).abs() < 1e-6 && (o[o.len() - 1] + 0.6).abs() < 1e-6,
            "{o:?}"
        );
    }

    /// COLREGs roles: heading north with a target dead ahead on the reciprocal course
    /// (head-on: give way) and one coming from the port side on a collision course (crossing
    /// with the other to port: stand on).
    #[test]
    fn colregs_roles_follow_rules_14_and_15() {
        let s = scenario(
            vec![
                vessel("A", Controller::Policy, 0.0, 0.0, 0.0, 0.0, 4000.0),
                vessel(
                    "B",
                    Controller::KeepCourse,
                    0.0,
                    2500.0,
                    180.0,
                    0.0,
                    -4000.0,
                ),
                // Reaches (0, 1800) when A does (300 s at 6 m/s) from 1800 m to port.
                vessel(
                    "C",
                    Controller::KeepCourse,
                    -1800.0,
                    1800.0,
                    90.0,
                    4000.0,
                    1800.0,
                ),
            ],
            vec![],
        );
        let mut config = EnvConfig::default();
        config.observation.colregs_roles = true;
        let env = BatchEnv::new(config, 1, 3, s).unwrap();
        let out = env.new_output();
        let o = &out.obs[..env.obs_dim()];
        let roles = &o[o.len() - 6..];
        // Sorted by distance: B (2500 m) then C (2546 m); the third entry is empty.
        assert_eq!(roles, &[1.0, 0.0, 0.0, 1.0, 0.0, 0.0], "{roles:?}");
    }

    /// The COLREGs reward term: head-on at 2500 m, own ship (the policy vessel) turning to port
    /// is charged, turning to starboard is not; with the weight 0 nothing changes.
    #[test]
    fn the_colregs_term_charges_a_port_turn_in_a_head_on_encounter() {
        let s = scenario(
            vec![
                vessel("A", Controller::Policy, 0.0, 0.0, 0.0, 0.0, 4000.0),
                vessel(
                    "B",
                    Controller::KeepCourse,
                    0.0,
                    2500.0,
                    180.0,
                    0.0,
                    -4000.0,
                ),
            ],
            vec![],
        );
        let rewards = |weight: f64, action: u8| -> f64 {
            let mut config = EnvConfig::default();
            config.reward.shaped.colregs_weight = weight;
            let mut env = BatchEnv::new(config, 1, 2, s.clone()).unwrap();
            let mut out = env.new_output();
            let mut sum = 0.0;
            for _ in 0..6 {
                env.step(&[action, 2], &mut out, None).unwrap();
                sum += f64::from(out.reward[0]);
            }
            sum
        };
        let (port, starboard) = (0u8, 4u8);
        assert!(
            rewards(1.0, port) < rewards(0.0, port) - 0.5,
            "port turn charged"
        );
        assert_eq!(rewards(1.0, starboard), rewards(0.0, starboard));
        assert_eq!(
            rewards(0.0, 2),
            rewards(1.0, 2),
            "holding course is no violation"
        );
    }

    /// The rudder-change term: a steady command (even a hard turn) pays nothing after the first
    /// step; alternating between 15° port and 15° starboard pays 30/70 of the weight every step
    /// after the first; with the weight 0 the rewards are those of the default.
    #[test]
    fn the_rudder_change_term_charges_a_changing_command_only() {
        let s = scenario(
            vec![vessel("A", Controller::Policy, 0.0, 0.0, 0.0, 0.0, 4000.0)],
            vec![],
        );
        let rewards = |weight: f64, actions: &[u8]| -> Vec<f64> {
            let mut config = EnvConfig::default();
            config.reward.shaped.rudder_change_weight = weight;
            let mut env = BatchEnv::new(config, 1, 1, s.clone()).unwrap();
            let mut out = env.new_output();
            actions
                .iter()
                .map(|&a| {
                    env.step(&[a], &mut out, None).unwrap();
                    f64::from(out.reward[0])
                })
                .collect()
        };
        let steady = [4u8; 6];
        let (with, without) = (rewards(1.0, &steady), rewards(0.0, &steady));
        // The first step swings the command from the initial 0 to 35° (half the travel).
        assert!(
            (without[0] - with[0] - 0.5).abs() < 1e-6,
            "{with:?} {without:?}"
        );
        assert_eq!(with[1..], without[1..]);
        let dither = [1u8, 3, 1, 3, 1, 3];
        let (with, without) = (rewards(1.0, &dither), rewards(0.0, &dither));
        for (k, (w, o)) in with.iter().zip(&without).enumerate().skip(1) {
            assert!((o - w - 30.0 / 70.0).abs() < 1e-6, "step {k}: {w} {o}");
        }
        let straight = [2u8; 6];
        assert_eq!(rewards(1.0, &straight), rewards(0.0, &straight));
    }

    /// The land near miss: a keep-course vessel passing 250 m abeam of a round island is charged,
    /// per step, the weight times max(0, 1 − gap/150 m) (the default distance), gap its
    /// distance to the island's edge widened by its clearance, computed here from its
    /// positions; nothing while it is far.
    #[test]
    fn the_land_near_miss_charges_the_gap_to_the_nearest_obstacle() {
        let s = northbound_past("island", 250.0, 2000.0, 100.0);
        let run = |weight: f64| -> (Vec<f64>, Vec<f64>) {
            let mut config = EnvConfig::default();
            config.reward.shaped.land_near_miss_weight = weight;
            let clearance = 0.5 * config.vessel_type("coastal").unwrap().length_m;
            let mut env = BatchEnv::new(config, 1, 1, s.clone()).unwrap();
            let mut out = env.new_output();
            let (mut rewards, mut expected) = (vec![], vec![]);
            for _ in 0..100 {
                env.step(&[0], &mut out, None).unwrap();
                let v = env.vessel(0, 0);
                let gap = ((v.x_m - 250.0).hypot(v.y_m - 2000.0) - 100.0 - clearance).max(0.0);
                rewards.push(f64::from(out.reward[0]));
                expected.push((1.0 - gap / 150.0).max(0.0));
            }
            (rewards, expected)
        };
        let (with, expected) = run(0.5);
        let (without, _) = run(0.0);
        assert!(
            expected[0] == 0.0 && expected.iter().any(|&e| e > 0.2),
            "{expected:?}"
        );
        for (k, ((w, o), e)) in with.iter().zip(&without).zip(&expected).enumerate() {
            assert!((o - w - 0.5 * e).abs() < 1e-5, "step {k}: {w} {o} {e}");
        }
    }

    /// Only the nearest obstacle counts, so a bank drawn with more circles costs no more.
    #[test]
    fn the_land_near_miss_takes_the_nearest_obstacle_only() {
        let one = [[0.0, 0.0, 100.0]];
        let two = [[0.0, 0.0, 100.0], [0.0, 10.0, 100.0]];
        // 250 m from the centre, 100 m radius, 50 m clearance: gap 100 m of 200 m.
        assert!((land_near_miss(&one, 50.0, 250.0, 0.0, 200.0) - 0.5).abs() < 1e-12);
        assert_eq!(
            land_near_miss(&two, 50.0, 250.0, 0.0, 200.0),
            land_near_miss(&one, 50.0, 250.0, 0.0, 200.0).max(land_near_miss(
                &two[1..],
                50.0,
                250.0,
                0.0,
                200.0
            ))
        );
        assert_eq!(land_near_miss(&one, 50.0, 400.0, 0.0, 200.0), 0.0);
        assert_eq!(land_near_miss(&one, 50.0, 120.0, 0.0, 200.0), 1.0);
        assert_eq!(land_near_miss(&[], 50.0, 0.0, 0.0, 200.0), 0.0);
    }

    /// `rudder_change_on = "reversal"`: a dither through midships (15° port, 0, 15° starboard,
    /// 0, ...) pays 30/70 of the weight at every swing to the other side and nothing at the
    /// steps to midships; putting the rudder over to one side and back (a course correction)
    /// pays nothing at all.
    #[test]
    fn the_reversal_term_charges_only_a_swing_to_the_other_side() {
        let s = scenario(
            vec![vessel("A", Controller::Policy, 0.0, 0.0, 0.0, 0.0, 4000.0)],
            vec![],
        );
        let rewards = |weight: f64, actions: &[u8]| -> Vec<f64> {
            let mut config = EnvConfig::default();
            config.reward.shaped.rudder_change_weight = weight;
            config.reward.shaped.rudder_change_on = RudderChangeOn::Reversal;
            let mut env = BatchEnv::new(config, 1, 1, s.clone()).unwrap();
            let mut out = env.new_output();
            actions
                .iter()
                .map(|&a| {
                    env.step(&[a], &mut out, None).unwrap();
                    f64::from(out.reward[0])
                })
                .collect()
        };
        let dither = [1u8, 2, 3, 2, 1, 2, 3];
        let (with, without) = (rewards(1.0, &dither), rewards(0.0, &dither));
        for (k, (w, o)) in with.iter().zip(&without).enumerate() {
            let charged = if matches!(k, 2 | 4 | 6) {
                30.0 / 70.0
            } else {
                0.0
            };
            assert!((o - w - charged).abs() < 1e-6, "step {k}: {w} {o}");
        }
        let correction = [0u8, 0, 1, 2, 2, 2];
        assert_eq!(rewards(1.0, &correction), rewards(0.0, &correction));
        // Hard port straight to hard starboard: the whole travel.
        let (with, without) = (rewards(1.0, &[0, 4]), rewards(0.0, &[0, 4]));
        assert!(
            (without[1] - with[1] - 1.0).abs() < 1e-6,
            "{with:?} {without:?}"
        );
    }

    /// The rewards of all vessels at once equal `step_reward` of each, bit for bit: both
    /// presets, with and without the heading term, every event, and vessels exactly on their
    /// goal (the atan2 fix-up).
    #[test]
    fn reward_batch_equals_step_reward() {
        use crate::reward::step_reward;
        let events = [
            StepEvent::None,
            StepEvent::GoalReached,
            StepEvent::VesselCollision,
            StepEvent::ObstacleCollision,
            StepEvent::OutOfArea,
        ];
        let mut unit = crate::fixtures::uniform_draws(0x1234_5678_9abc_def1);
        let mut next = move || unit() - 0.5;
        for (preset, heading_weight) in [
            (RewardPreset::Shaped, 0.02),
            (RewardPreset::Shaped, 0.0),
            (RewardPreset::Paper, 0.02),
        ] {
            let mut cfg = EnvConfig::default().reward;
            cfg.preset = preset;
            cfg.shaped.heading_weight = heading_weight;
            cfg.shaped.colregs_weight = 0.3;
            cfg.shaped.rudder_change_weight = 0.05;
            cfg.shaped.land_near_miss_weight = 0.1;
            let n = 37;
            let mut batch = RewardBatch::new(n, &cfg);
            let mut slots = vec![Slot::empty(); n];
            for (i, slot) in slots.iter_mut().enumerate() {
                slot.status = VesselStatus::Active;
                let ev = events[i % events.len()];
                slot.event = ev;
                let (gdx, gdy) = if i % 7 == 3 {
                    (0.0, 0.0)
                } else {
                    (next() * 8000.0, next() * 8000.0)
                };
                let (sp, cp) = (next() * 2.0).sin_cos();
                batch.gdx[i] = gdx;
                batch.gdy[i] = gdy;
                batch.starboard[i] = gdx * cp - gdy * sp;
                batch.ahead[i] = gdx * sp + gdy * cp;
                batch.before[i] = (next() + 0.5) * 5000.0;
                batch.rudder_fraction[i] = next().abs() * 2.0;
                batch.near_miss[i] = next().abs();
                batch.colregs[i] = if i % 3 == 0 { next().abs() } else { 0.0 };
                batch.command_change[i] = next().abs();
                batch.land_near_miss[i] = if i % 4 == 1 { next().abs() } else { 0.0 };
                batch.term[i] = batch.event_term[ev as usize]
                    - cfg.shaped.colregs_weight * batch.colregs[i]
                    - cfg.shaped.rudder_change_weight * batch.command_change[i]
                    - cfg.shaped.land_near_miss_weight * batch.land_near_miss[i];
                batch.collision[i] = if ev.is_collision() { u64::MAX } else { 0 };
            }
            batch.compute(&cfg, &slots);
            for (i, slot) in slots.iter().enumerate() {
                let ev = slot.event;
                let needs_heading = match preset {
                    RewardPreset::Paper => ev != StepEvent::None && ev != StepEvent::GoalReached,
                    RewardPreset::Shaped => heading_weight != 0.0,
                };
                let goal_d = norm(batch.gdx[i], batch.gdy[i]);
                let inputs = RewardInputs {
                    goal_distance_before_m: batch.before[i],
                    goal_distance_m: goal_d,
                    heading_error_rad: if needs_heading {
                        fast_atan2(batch.starboard[i], batch.ahead[i])
                    } else {
                        0.0
                    },
                    rudder_fraction: batch.rudder_fraction[i],
                    near_miss_sum: batch.near_miss[i],
                    colregs_sum: batch.colregs[i],
                    command_change: batch.command_change[i],
                    land_near_miss: batch.land_near_miss[i],
                    event: ev,
                };
                assert_eq!(
                    batch.goal_d[i].to_bits(),
                    goal_d.to_bits(),
                    "{preset:?} {i}"
                );
                assert_eq!(
                    batch.reward[i].to_bits(),
                    step_reward(&cfg, &inputs).to_bits(),
                    "{preset:?} heading {heading_weight} slot {i} {ev:?}"
                );
            }
        }
    }

    #[test]
    fn auto_reset_restarts_finished_episodes() {
        let s = scenario(
            vec![vessel(
                "A",
                Controller::KeepCourse,
                0.0,
                0.0,
                90.0,
                0.0,
                3000.0,
            )],
            vec![],
        );
        let mut env = BatchEnv::new(EnvConfig::default(), 2, 1, s.clone()).unwrap();
        let mut src = FixedScenario(s);
        let mut out = env.new_output();
        let mut finished = 0;
        for _ in 0..400 {
            env.step(&[0, 0], &mut out, Some(&mut src)).unwrap();
            finished += out.finished.len();
        }
        assert_eq!(
            finished, 4,
            "two episodes of 167 steps each in each of 2 envs"
        );
        assert!(!env.episode_over(0));
    }
}
