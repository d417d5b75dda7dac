//! The batched multi-vessel environment: many episodes stepped per call, laid out as a struct of
//! arrays (one `Vec` per state variable over all vessel slots of all episodes), with automatic
//! reset through a [`ScenarioSource`].
//!
//! Each of the `n_envs` episodes has `max_vessels` slots; slot `e * max_vessels + v` holds vessel
//! `v` of episode `e`. A step, per episode: scripted controllers choose their rudder, policy
//! vessels take theirs from `actions`, all moving vessels integrate (`vessel::integrate`), then
//! collisions are checked over the whole step (closest approach between the start and the end
//! positions, so nothing tunnels), goals, area bounds, rewards and the step limit are applied,
//! and observations of the new state are written. An episode ends when all its policy vessels
//! are done (or, with none, all vessels), or at the step limit.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::collision::{in_domain_sc, segment_min_distance_sq};
use crate::config::{DoneVessels, EnvConfig, RewardPreset, VesselCollisionModel};
use crate::error::{Result, SimError};
use crate::obs::{OBSTACLE_FEATURES, OWN_FEATURES, TopK, VESSEL_FEATURES, obs_dim};
use crate::reward::{RewardInputs, StepEvent, step_reward};
use crate::risk::cpa_relative;
use crate::scenario::{Controller, Scenario, WaterArea};
use crate::units::{bearing_rad, deg_to_rad, fast_atan2, rad_to_deg, wrap_pi};
use crate::vessel::{Dynamics, VesselState, integrate};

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

/// The batched environment.
#[derive(Debug)]
pub struct BatchEnv {
    config: EnvConfig,
    n_envs: usize,
    max_vessels: usize,
    obs_dim: usize,
    // Per slot (n_envs * max_vessels), struct of arrays.
    x_m: Vec<f64>,
    y_m: Vec<f64>,
    heading_rad: Vec<f64>,
    sin_psi: Vec<f64>,
    cos_psi: Vec<f64>,
    yaw_rate: Vec<f64>,
    rudder: Vec<f64>,
    speed_mps: Vec<f64>,
    goal_x_m: Vec<f64>,
    goal_y_m: Vec<f64>,
    goal_radius_m: Vec<f64>,
    goal_distance_m: Vec<f64>,
    dynamics: Vec<Dynamics>,
    length_m: Vec<f64>,
    beam_m: Vec<f64>,
    obstacle_clearance_m: Vec<f64>,
    pd_gains: Vec<(f64, f64)>,
    controller: Vec<Controller>,
    is_agent: Vec<bool>,
    present: Vec<bool>,
    status: Vec<VesselStatus>,
    collided_with: Vec<Option<u32>>,
    last_reward: Vec<f64>,
    episode_return: Vec<f64>,
    min_separation_m: Vec<f64>,
    path_length_m: Vec<f64>,
    steps_active: Vec<u32>,
    // Scratch per slot.
    x0: Vec<f64>,
    y0: Vec<f64>,
    event: Vec<StepEvent>,
    near_miss: Vec<f64>,
    // Per episode.
    scenario: Vec<Option<Arc<Scenario>>>,
    n_vessels: Vec<usize>,
    area: Vec<WaterArea>,
    obstacles: Vec<Vec<[f64; 3]>>,
    step_count: Vec<u32>,
    max_steps: Vec<u32>,
    episode_over: Vec<bool>,
}

/// Euclidean norm without `hypot`'s overflow guards (several times faster; coordinates here are
/// far from overflow).
#[inline]
fn norm(x: f64, y: f64) -> f64 {
    (x * x + y * y).sqrt()
}

/// Hard-over PD heading controller for `goal-seeking`: δ = kp·e − kd·r, with kd chosen for a
/// damping ratio of 0.9 on the Nomoto model (ω² = K·kp/T, 2ζω = (1 + K·kd)/T).
fn pd_gains(d: &Dynamics) -> (f64, f64) {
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
        let zero_dyn = Dynamics {
            gain_per_s: 0.0,
            inv_time_constant_per_s: 1.0,
            n3_s2: 0.0,
            max_rudder_rad: 0.0,
            rudder_rate_rad_per_s: 0.0,
            max_yaw_rate_rad_per_s: 0.0,
        };
        let empty_area = WaterArea {
            x_min_m: 0.0,
            x_max_m: 1.0,
            y_min_m: 0.0,
            y_max_m: 1.0,
        };
        let mut env = Self {
            config,
            n_envs,
            max_vessels,
            obs_dim,
            x_m: vec![0.0; n],
            y_m: vec![0.0; n],
            heading_rad: vec![0.0; n],
            sin_psi: vec![0.0; n],
            cos_psi: vec![1.0; n],
            yaw_rate: vec![0.0; n],
            rudder: vec![0.0; n],
            speed_mps: vec![0.0; n],
            goal_x_m: vec![0.0; n],
            goal_y_m: vec![0.0; n],
            goal_radius_m: vec![0.0; n],
            goal_distance_m: vec![0.0; n],
            dynamics: vec![zero_dyn; n],
            length_m: vec![0.0; n],
            beam_m: vec![0.0; n],
            obstacle_clearance_m: vec![0.0; n],
            pd_gains: vec![(0.0, 0.0); n],
            controller: vec![Controller::KeepCourse; n],
            is_agent: vec![false; n],
            present: vec![false; n],
            status: vec![VesselStatus::Done(Outcome::Timeout); n],
            collided_with: vec![None; n],
            last_reward: vec![0.0; n],
            episode_return: vec![0.0; n],
            min_separation_m: vec![f64::INFINITY; n],
            path_length_m: vec![0.0; n],
            steps_active: vec![0; n],
            x0: vec![0.0; n],
            y0: vec![0.0; n],
            event: vec![StepEvent::None; n],
            near_miss: vec![0.0; n],
            scenario: vec![None; n_envs],
            n_vessels: vec![0; n_envs],
            area: vec![empty_area; n_envs],
            obstacles: vec![Vec::new(); n_envs],
            step_count: vec![0; n_envs],
            max_steps: vec![0; n_envs],
            episode_over: vec![false; n_envs],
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
        for v in 0..self.max_vessels {
            let i = base + v;
            self.present[i] = false;
            self.is_agent[i] = false;
            self.status[i] = VesselStatus::Done(Outcome::Timeout);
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
            let i = base + v;
            let s = VesselState::new(spec.x_m, spec.y_m, wrap_pi(deg_to_rad(spec.heading_deg)));
            self.x_m[i] = s.x_m;
            self.y_m[i] = s.y_m;
            self.heading_rad[i] = s.heading_rad;
            self.sin_psi[i] = s.sin_psi;
            self.cos_psi[i] = s.cos_psi;
            self.yaw_rate[i] = 0.0;
            self.rudder[i] = 0.0;
            self.speed_mps[i] = spec.speed_mps.unwrap_or(t.service_speed_mps);
            self.goal_x_m[i] = spec.goal_x_m;
            self.goal_y_m[i] = spec.goal_y_m;
            self.goal_radius_m[i] = spec.goal_radius_m;
            self.goal_distance_m[i] = norm(spec.goal_x_m - spec.x_m, spec.goal_y_m - spec.y_m);
            self.dynamics[i] = Dynamics::from_type(t);
            self.length_m[i] = t.length_m;
            self.beam_m[i] = t.beam_m;
            self.obstacle_clearance_m[i] = self
                .config
                .collision
                .obstacle_clearance_m
                .unwrap_or(0.5 * t.length_m);
            self.pd_gains[i] = pd_gains(&self.dynamics[i]);
            self.controller[i] = spec.controller;
            self.is_agent[i] = spec.controller == Controller::Policy;
            self.present[i] = true;
            self.status[i] = VesselStatus::Active;
            self.collided_with[i] = None;
            self.last_reward[i] = 0.0;
            self.episode_return[i] = 0.0;
            self.min_separation_m[i] = f64::INFINITY;
            self.path_length_m[i] = 0.0;
            self.steps_active[i] = 0;
        }
        self.n_vessels[e] = scenario.vessels.len();
        self.area[e] = scenario.area;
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
        // Initial separations count toward the minimum.
        for a in 0..self.n_vessels[e] {
            for b in (a + 1)..self.n_vessels[e] {
                let (i, j) = (base + a, base + b);
                let d = norm(self.x_m[j] - self.x_m[i], self.y_m[j] - self.y_m[i]);
                self.min_separation_m[i] = self.min_separation_m[i].min(d);
                self.min_separation_m[j] = self.min_separation_m[j].min(d);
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
            self.is_agent[base + v] = a;
        }
    }

    /// A view of vessel `v` of episode `e`.
    pub fn vessel(&self, e: usize, v: usize) -> VesselView {
        let i = e * self.max_vessels + v;
        VesselView {
            x_m: self.x_m[i],
            y_m: self.y_m[i],
            heading_deg: crate::units::wrap_360_deg(rad_to_deg(self.heading_rad[i])),
            speed_mps: self.speed_mps[i],
            rudder_deg: rad_to_deg(self.rudder[i]),
            yaw_rate_deg_per_s: rad_to_deg(self.yaw_rate[i]),
            status: self.status[i],
            last_reward: self.last_reward[i],
            episode_return: self.episode_return[i],
        }
    }

    /// Number of vessels in episode `e`.
    pub fn n_vessels(&self, e: usize) -> usize {
        self.n_vessels[e]
    }

    /// Positions of the slots of episode `e` that still interact (for communication masks).
    pub fn interacting(&self, e: usize, v: usize) -> bool {
        let i = e * self.max_vessels + v;
        self.present[i] && self.interacts(i)
    }

    #[inline]
    fn interacts(&self, i: usize) -> bool {
        match self.status[i] {
            VesselStatus::Active => true,
            VesselStatus::Done(_) => self.config.done_vessels != DoneVessels::Remove,
        }
    }

    #[inline]
    fn moves(&self, i: usize) -> bool {
        match self.status[i] {
            VesselStatus::Active => true,
            VesselStatus::Done(_) => self.config.done_vessels == DoneVessels::KeepCourse,
        }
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
        for e in 0..self.n_envs {
            self.write_observations(e, &mut out);
        }
        out
    }

    /// Observations of the current state (e.g. the first of an episode) into `out`.
    pub fn observe(&self, out: &mut StepOutput) {
        for e in 0..self.n_envs {
            self.write_observations(e, out);
        }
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
        if let Some(bad) = actions.iter().enumerate().find(|&(i, &a)| {
            (a as usize) >= N_ACTIONS
                && self.present[i]
                && self.status[i] == VesselStatus::Active
                && self.controller[i] == Controller::Policy
        }) {
            return Err(SimError::Shape {
                what: "action index (must be < 5)",
                expected: N_ACTIONS,
                actual: *bad.1 as usize,
            });
        }
        if out.reward.len() != n
            || out.obs.len() != n * self.obs_dim
            || out.episode_done.len() != self.n_envs
        {
            *out = self.new_output();
        }
        out.finished.clear();
        for e in 0..self.n_envs {
            let base = e * self.max_vessels;
            for v in 0..self.max_vessels {
                out.reward[base + v] = 0.0;
                out.vessel_done[base + v] = false;
                out.truncated[base + v] = false;
            }
            out.episode_done[e] = false;
            if self.episode_over[e] {
                self.write_observations(e, out);
                continue;
            }
            let ended = self.step_episode(e, &actions[base..base + self.max_vessels], out);
            if ended {
                out.episode_done[e] = true;
                out.finished.push(self.summary(e));
                self.episode_over[e] = true;
                if let Some(src) = source.as_deref_mut() {
                    let next = src.next_scenario(e);
                    self.reset_env(e, next)?;
                }
            }
            self.write_observations(e, out);
        }
        Ok(())
    }

    /// One step of episode `e`; returns whether the episode ended.
    fn step_episode(&mut self, e: usize, actions: &[u8], out: &mut StepOutput) -> bool {
        let base = e * self.max_vessels;
        let nv = self.n_vessels[e];
        let dt = self.config.time_step_s;
        let substeps = self.config.integration_substeps;

        // 1. Controls and dynamics.
        for v in 0..nv {
            let i = base + v;
            self.x0[i] = self.x_m[i];
            self.y0[i] = self.y_m[i];
            self.event[i] = StepEvent::None;
            self.near_miss[i] = 0.0;
            if !self.moves(i) {
                continue;
            }
            let active = self.status[i] == VesselStatus::Active;
            let command = if !active {
                0.0
            } else {
                match self.controller[i] {
                    Controller::Policy => deg_to_rad(RUDDER_ACTIONS_DEG[actions[v] as usize]),
                    Controller::KeepCourse => 0.0,
                    Controller::GoalSeeking => {
                        let desired = bearing_rad(
                            self.goal_x_m[i] - self.x_m[i],
                            self.goal_y_m[i] - self.y_m[i],
                        );
                        let err = wrap_pi(desired - self.heading_rad[i]);
                        let (kp, kd) = self.pd_gains[i];
                        kp * err - kd * self.yaw_rate[i]
                    }
                }
            };
            let mut s = VesselState {
                x_m: self.x_m[i],
                y_m: self.y_m[i],
                heading_rad: self.heading_rad[i],
                sin_psi: self.sin_psi[i],
                cos_psi: self.cos_psi[i],
                yaw_rate_rad_per_s: self.yaw_rate[i],
                rudder_rad: self.rudder[i],
            };
            integrate(
                &self.dynamics[i],
                &mut s,
                command,
                self.speed_mps[i],
                dt,
                substeps,
            );
            self.x_m[i] = s.x_m;
            self.y_m[i] = s.y_m;
            self.heading_rad[i] = s.heading_rad;
            self.sin_psi[i] = s.sin_psi;
            self.cos_psi[i] = s.cos_psi;
            self.yaw_rate[i] = s.yaw_rate_rad_per_s;
            self.rudder[i] = s.rudder_rad;
            self.path_length_m[i] += self.speed_mps[i] * dt;
        }

        // 2. Vessel–vessel: closest approach over the step.
        let collision = &self.config.collision;
        let sd2 = collision.safety_distance_m * collision.safety_distance_m;
        let near_d = self.config.reward.shaped.near_miss_distance_m;
        for a in 0..nv {
            let i = base + a;
            if !self.interacts(i) {
                continue;
            }
            for b in (a + 1)..nv {
                let j = base + b;
                if !self.interacts(j) {
                    continue;
                }
                let (p0x, p0y) = (self.x0[j] - self.x0[i], self.y0[j] - self.y0[i]);
                let (p1x, p1y) = (self.x_m[j] - self.x_m[i], self.y_m[j] - self.y_m[i]);
                let (min_d2, tau) = segment_min_distance_sq(p0x, p0y, p1x - p0x, p1y - p0y);
                let min_d = min_d2.sqrt();
                self.min_separation_m[i] = self.min_separation_m[i].min(min_d);
                self.min_separation_m[j] = self.min_separation_m[j].min(min_d);
                if min_d < near_d {
                    let w = 1.0 - min_d / near_d;
                    self.near_miss[i] += w;
                    self.near_miss[j] += w;
                }
                let hit = match collision.vessel_model {
                    VesselCollisionModel::Circle => min_d2 < sd2,
                    VesselCollisionModel::Domain => {
                        let (mx, my) = (p0x + tau * (p1x - p0x), p0y + tau * (p1y - p0y));
                        let s = collision.domain_scale;
                        in_domain_sc(
                            self.length_m[i],
                            self.beam_m[i],
                            s,
                            self.sin_psi[i],
                            self.cos_psi[i],
                            mx,
                            my,
                        ) || in_domain_sc(
                            self.length_m[j],
                            self.beam_m[j],
                            s,
                            self.sin_psi[j],
                            self.cos_psi[j],
                            -mx,
                            -my,
                        )
                    }
                };
                if hit {
                    if self.status[i] == VesselStatus::Active
                        && self.event[i] != StepEvent::VesselCollision
                    {
                        self.event[i] = StepEvent::VesselCollision;
                        self.collided_with[i] = Some(b as u32);
                    }
                    if self.status[j] == VesselStatus::Active
                        && self.event[j] != StepEvent::VesselCollision
                    {
                        self.event[j] = StepEvent::VesselCollision;
                        self.collided_with[j] = Some(a as u32);
                    }
                }
            }
        }

        // 3. Obstacles, area, goal; 4. rewards and statuses.
        let area = self.area[e];
        for v in 0..nv {
            let i = base + v;
            if self.status[i] != VesselStatus::Active {
                continue;
            }
            let (dx, dy) = (self.x_m[i] - self.x0[i], self.y_m[i] - self.y0[i]);
            if self.event[i] == StepEvent::None {
                let clearance = self.obstacle_clearance_m[i];
                let step_len = self.speed_mps[i] * dt;
                for (k, o) in self.obstacles[e].iter().enumerate() {
                    let r = o[2] + clearance;
                    // Cheap rejection: farther than radius + step length at the start.
                    let (sx, sy) = (self.x0[i] - o[0], self.y0[i] - o[1]);
                    let reach = r + step_len;
                    if sx * sx + sy * sy >= reach * reach {
                        continue;
                    }
                    let (min_d2, _) = segment_min_distance_sq(sx, sy, dx, dy);
                    if min_d2 < r * r {
                        self.event[i] = StepEvent::ObstacleCollision;
                        self.collided_with[i] = Some(k as u32);
                        break;
                    }
                }
            }
            if self.event[i] == StepEvent::None && !area.contains(self.x_m[i], self.y_m[i]) {
                self.event[i] = StepEvent::OutOfArea;
            }
            let (gdx, gdy) = (
                self.goal_x_m[i] - self.x_m[i],
                self.goal_y_m[i] - self.y_m[i],
            );
            let goal_d = norm(gdx, gdy);
            // The goal can only be reached when it was within radius + step length.
            if self.event[i] == StepEvent::None
                && self.goal_distance_m[i] < self.goal_radius_m[i] + self.speed_mps[i] * dt
            {
                let (min_d2, _) = segment_min_distance_sq(
                    self.x0[i] - self.goal_x_m[i],
                    self.y0[i] - self.goal_y_m[i],
                    dx,
                    dy,
                );
                if min_d2 < self.goal_radius_m[i] * self.goal_radius_m[i] {
                    self.event[i] = StepEvent::GoalReached;
                }
            }
            // Δψ = bearing to goal − heading, from the goal vector in the own frame (one atan2, no
            // wrapping needed): atan2(starboard, ahead).
            // Only computed when the reward uses it.
            let needs_heading = match self.config.reward.preset {
                RewardPreset::Paper => {
                    self.event[i] != StepEvent::None && self.event[i] != StepEvent::GoalReached
                }
                RewardPreset::Shaped => self.config.reward.shaped.heading_weight != 0.0,
            };
            let heading_error = if needs_heading {
                let (sp, cp) = (self.sin_psi[i], self.cos_psi[i]);
                fast_atan2(gdx * cp - gdy * sp, gdx * sp + gdy * cp)
            } else {
                0.0
            };
            let inputs = RewardInputs {
                goal_distance_before_m: self.goal_distance_m[i],
                goal_distance_m: goal_d,
                heading_error_rad: heading_error,
                rudder_fraction: self.rudder[i].abs() / self.dynamics[i].max_rudder_rad,
                near_miss_sum: self.near_miss[i],
                event: self.event[i],
            };
            let r = step_reward(&self.config.reward, &inputs);
            self.goal_distance_m[i] = goal_d;
            self.last_reward[i] = r;
            self.episode_return[i] += r;
            self.steps_active[i] += 1;
            out.reward[i] = r as f32;
            let outcome = match self.event[i] {
                StepEvent::None => None,
                StepEvent::GoalReached => Some(Outcome::Goal),
                StepEvent::VesselCollision => Some(Outcome::VesselCollision),
                StepEvent::ObstacleCollision => Some(Outcome::ObstacleCollision),
                StepEvent::OutOfArea => Some(Outcome::OutOfArea),
            };
            if let Some(o) = outcome {
                self.status[i] = VesselStatus::Done(o);
                out.vessel_done[i] = true;
                if self.config.done_vessels == DoneVessels::Hold {
                    self.yaw_rate[i] = 0.0;
                }
            }
        }

        // 5. Step limit and episode end.
        self.step_count[e] += 1;
        let timed_out = self.step_count[e] >= self.max_steps[e];
        if timed_out {
            for v in 0..nv {
                let i = base + v;
                if self.status[i] == VesselStatus::Active {
                    self.status[i] = VesselStatus::Done(Outcome::Timeout);
                    out.vessel_done[i] = true;
                    out.truncated[i] = true;
                }
            }
        }
        let any_agent = (0..nv).any(|v| self.is_agent[base + v]);
        let all_done = (0..nv)
            .filter(|&v| !any_agent || self.is_agent[base + v])
            .all(|v| self.status[base + v] != VesselStatus::Active);
        timed_out || all_done
    }

    fn summary(&self, e: usize) -> EpisodeSummary {
        let base = e * self.max_vessels;
        let scenario = self.scenario(e);
        let vessels = (0..self.n_vessels[e])
            .map(|v| {
                let i = base + v;
                let outcome = match self.status[i] {
                    VesselStatus::Done(o) => o,
                    VesselStatus::Active => Outcome::Timeout,
                };
                let collided_with = match (outcome, self.collided_with[i]) {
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
                    is_agent: self.is_agent[i],
                    controller: self.controller[i],
                    outcome,
                    collided_with,
                    min_separation_m: self.min_separation_m[i],
                    episode_return: self.episode_return[i],
                    steps: self.steps_active[i],
                    path_length_m: self.path_length_m[i],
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

    /// Writes the observations (and agent_active flags) of episode `e`.
    fn write_observations(&self, e: usize, out: &mut StepOutput) {
        let base = e * self.max_vessels;
        let od = self.obs_dim;
        let oc = &self.config.observation;
        let d_scale = 1.0 / oc.distance_scale_m;
        let s_scale = 1.0 / oc.speed_scale_mps;
        let t_scale = 1.0 / oc.time_scale_s;
        let clip = oc.clip;
        let range2 = oc.sensor_range_m * oc.sensor_range_m;
        let area = self.area[e];
        let (cx, cy) = (
            0.5 * (area.x_min_m + area.x_max_m),
            0.5 * (area.y_min_m + area.y_max_m),
        );
        let (inv_hw, inv_hh) = (2.0 / area.width_m(), 2.0 / area.height_m());
        let nv = self.n_vessels[e];
        for v in 0..self.max_vessels {
            let i = base + v;
            let o = &mut out.obs[i * od..(i + 1) * od];
            let acting = v < nv
                && self.present[i]
                && self.is_agent[i]
                && self.controller[i] == Controller::Policy
                && self.status[i] == VesselStatus::Active
                && !self.episode_over[e];
            out.agent_active[i] = acting;
            o.fill(0.0);
            if !acting {
                continue;
            }
            let c = |x: f64| x.clamp(-clip, clip) as f32;
            let (sp, cp) = (self.sin_psi[i], self.cos_psi[i]);
            let (x, y) = (self.x_m[i], self.y_m[i]);
            let (gdx, gdy) = (self.goal_x_m[i] - x, self.goal_y_m[i] - y);
            o[0] = sp as f32;
            o[1] = cp as f32;
            o[2] = c(self.rudder[i] / self.dynamics[i].max_rudder_rad);
            o[3] = c((x - cx) * inv_hw);
            o[4] = c((y - cy) * inv_hh);
            o[5] = c((gdx * sp + gdy * cp) * d_scale);
            o[6] = c((gdx * cp - gdy * sp) * d_scale);
            o[7] = c(norm(gdx, gdy) * d_scale);
            o[8] = c(self.yaw_rate[i] / self.dynamics[i].max_yaw_rate_rad_per_s);
            o[9] = ((area.x_max_m - x) * d_scale).clamp(0.0, 1.0) as f32;
            o[10] = ((x - area.x_min_m) * d_scale).clamp(0.0, 1.0) as f32;
            o[11] = ((area.y_max_m - y) * d_scale).clamp(0.0, 1.0) as f32;
            o[12] = ((y - area.y_min_m) * d_scale).clamp(0.0, 1.0) as f32;

            let (vx, vy) = (self.speed_mps[i] * sp, self.speed_mps[i] * cp);
            let mut near = TopK::new(oc.nearest_vessels);
            for u in 0..nv {
                let j = base + u;
                if u == v || !self.interacts(j) {
                    continue;
                }
                let d2 = (self.x_m[j] - x).powi(2) + (self.y_m[j] - y).powi(2);
                if d2 <= range2 {
                    near.push(d2, u as u32);
                }
            }
            let mut off = OWN_FEATURES + crate::obs::BOUNDARY_FEATURES;
            for (&d2, &u) in near.keys().iter().zip(near.items()) {
                let j = base + u as usize;
                let (px, py) = (self.x_m[j] - x, self.y_m[j] - y);
                let moving = self.moves(j);
                let (ux, uy) = if moving {
                    (
                        self.speed_mps[j] * self.sin_psi[j],
                        self.speed_mps[j] * self.cos_psi[j],
                    )
                } else {
                    (0.0, 0.0)
                };
                let (rvx, rvy) = (ux - vx, uy - vy);
                let cpa = cpa_relative(px, py, rvx, rvy);
                let f = &mut o[off..off + VESSEL_FEATURES];
                f[0] = 1.0;
                f[1] = c((px * sp + py * cp) * d_scale);
                f[2] = c((px * cp - py * sp) * d_scale);
                f[3] = c((rvx * sp + rvy * cp) * s_scale);
                f[4] = c((rvx * cp - rvy * sp) * s_scale);
                f[5] = c(d2.sqrt() * d_scale);
                f[6] = c(cpa.dcpa_m * d_scale);
                f[7] = (cpa.tcpa_s * t_scale).clamp(-1.0, 1.0) as f32;
                off += VESSEL_FEATURES;
            }
            off =
                OWN_FEATURES + crate::obs::BOUNDARY_FEATURES + VESSEL_FEATURES * oc.nearest_vessels;
            let mut near_obs = TopK::new(oc.nearest_obstacles);
            for (k, ob) in self.obstacles[e].iter().enumerate() {
                let d = norm(ob[0] - x, ob[1] - y) - ob[2];
                if d * d.abs() <= range2 {
                    near_obs.push(d, k as u32);
                }
            }
            for (&edge_d, &k) in near_obs.keys().iter().zip(near_obs.items()) {
                let ob = self.obstacles[e][k as usize];
                let (px, py) = (ob[0] - x, ob[1] - y);
                let f = &mut o[off..off + OBSTACLE_FEATURES];
                f[0] = 1.0;
                f[1] = c((px * sp + py * cp) * d_scale);
                f[2] = c((px * cp - py * sp) * d_scale);
                f[3] = c(ob[2] * d_scale);
                f[4] = c(edge_d * d_scale);
                off += OBSTACLE_FEATURES;
            }
        }
    }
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
        let s = scenario(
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
                name: Some("rock".into()),
                x_m: 0.0,
                y_m: 1000.0,
                radius_m: 200.0,
            }],
        );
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
