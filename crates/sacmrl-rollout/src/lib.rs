//! The rollout-worker role: a batch of environments (`sacmrl-sim`) stepped with the pure-Rust
//! policy (`sacmrl-infer`), organised as RL² meta-rollouts — K episodes of one task with the
//! recurrent state carried across episode boundaries and reset only at the start of a task —
//! and cut into trajectory chunks for the learner.
//!
//! Design decisions:
//! - No libtorch, no async: the worker is a plain struct that a thread, a process or a test
//!   drives step by step; tasks come from a [`TaskSupplier`] (the scheduler role in process
//!   in `sacmrl-train`, the tasks a rollout-worker service leased over gRPC).
//! - Everything the learner needs to recompute the loss travels with a chunk: observations, the
//!   RL² inputs (previous action, reward, done), communication masks, the acting mask, actions,
//!   behaviour log-probs and values, rewards, per-vessel done flags, the policy version and the
//!   recurrent state at the chunk's first step (for truncated BPTT).
//! - A slot whose vessel is not acting (finished, scripted, empty) keeps its recurrent state
//!   unchanged; the learner applies the same rule, so both sides see the same hidden states.
//! - A meta-rollout is delivered whole (all its chunks in one [`MetaRollout`]), so nothing
//!   partial ever reaches the learner.

use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use sacmrl_infer::{
    InferError, Policy, PolicyWeights, StepInputs, StepOutputs, greedy_action, sample_action,
};
use sacmrl_scheduler::{SchedulerError, TaskSpec};
use sacmrl_sim::{
    BatchEnv, EnvConfig, EpisodeSummary, Scenario, ScenarioSource, SimError, StepOutput,
};

/// Errors of the rollout role.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    /// The simulator refused a scenario or a step.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The policy: weights that do not load, or inputs of the wrong size.
    #[error(transparent)]
    Infer(#[from] InferError),
    /// The in-process scheduler the worker leases from.
    #[error(transparent)]
    Scheduler(#[from] SchedulerError),
    /// A policy built for another observation size than this env config's.
    #[error("policy obs_dim {policy} does not match the environment's {env}")]
    ObsDim { policy: usize, env: usize },
    /// The task supplier cannot supply (a remote scheduler is gone, the worker shuts down).
    #[error("task supplier: {0}")]
    Supplier(String),
    /// A `[worker]` setting out of range.
    #[error("worker config field `{field}`: {message}")]
    Config {
        field: &'static str,
        message: String,
    },
}

/// How acting vessels choose among the five rudder commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionSelection {
    /// Draw from the policy's categorical distribution (training).
    Sample,
    /// The most likely action (evaluation).
    Greedy,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkerConfig {
    /// Environments stepped per call. Default 16.
    #[serde(default = "default_n_envs")]
    pub n_envs: usize,
    /// Steps per trajectory chunk (the truncated-BPTT window). Default 32.
    #[serde(default = "default_chunk_steps")]
    pub chunk_steps: usize,
    /// Vessels within this distance exchange thoughts (ATOC communication). Default 2000 m.
    #[serde(default = "default_comm_range_m")]
    pub comm_range_m: f64,
    /// Default `sample`.
    #[serde(default = "default_action_selection")]
    pub action_selection: ActionSelection,
}

fn default_n_envs() -> usize {
    16
}
fn default_chunk_steps() -> usize {
    32
}
fn default_comm_range_m() -> f64 {
    2000.0
}
fn default_action_selection() -> ActionSelection {
    ActionSelection::Sample
}

impl Default for WorkerConfig {
    fn default() -> Self {
        Self {
            n_envs: default_n_envs(),
            chunk_steps: default_chunk_steps(),
            comm_range_m: default_comm_range_m(),
            action_selection: default_action_selection(),
        }
    }
}

/// `steps` consecutive decision steps of one meta-rollout, for all `n_vessels` slots.
/// Layouts are row-major, step outermost: `[S, V]`, `[S, V, obs_dim]`, `[S, V, V]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryChunk {
    pub task_id: u64,
    pub chunk_index: u32,
    /// The oldest policy version that chose an action in this chunk.
    pub policy_version: u64,
    pub steps: usize,
    pub n_vessels: usize,
    pub obs_dim: usize,
    pub hidden: usize,
    /// `[V, hidden]`: recurrent state before the chunk's first step.
    pub h0: Vec<f32>,
    pub obs: Vec<f32>,
    pub prev_action: Vec<i64>,
    pub prev_reward: Vec<f32>,
    pub prev_done: Vec<f32>,
    pub comm_mask: Vec<f32>,
    /// 1 where the slot is a policy vessel choosing an action at this step.
    pub active: Vec<f32>,
    pub action: Vec<i64>,
    pub behaviour_log_prob: Vec<f32>,
    pub behaviour_value: Vec<f32>,
    pub reward: Vec<f32>,
    /// 1 where the slot's vessel finished its episode at this step.
    pub done: Vec<f32>,
}

/// One finished meta-rollout (K episodes of one task), delivered whole.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetaRollout {
    pub task_id: u64,
    pub importance_weight: f64,
    pub z: Vec<f64>,
    pub from_nominal: bool,
    /// R_{i,m}: the sum over the K episodes of the mean return of the policy vessels.
    pub meta_return: f64,
    pub episodes: Vec<EpisodeSummary>,
    pub chunks: Vec<TrajectoryChunk>,
    /// Decision steps of acting policy vessels.
    pub agent_steps: u64,
    /// Steps of all vessels (what the simulator did).
    pub vessel_steps: u64,
    /// The newest policy version that acted in it.
    pub newest_policy_version: u64,
}

/// Where a worker gets its next task.
pub trait TaskSupplier {
    fn next_task(&mut self) -> Result<TaskSpec, RolloutError>;
}

/// The recording of one environment's current meta-rollout.
#[derive(Debug, Default)]
struct Recording {
    steps: usize,
    h_at_chunk_start: Vec<Vec<f32>>,
    obs: Vec<f32>,
    prev_action: Vec<i64>,
    prev_reward: Vec<f32>,
    prev_done: Vec<f32>,
    comm_mask: Vec<f32>,
    active: Vec<f32>,
    action: Vec<i64>,
    log_prob: Vec<f32>,
    value: Vec<f32>,
    reward: Vec<f32>,
    done: Vec<f32>,
    versions: Vec<u64>,
    vessel_steps: u64,
}

#[derive(Debug)]
struct EnvState {
    task: TaskSpec,
    episode_in_task: u32,
    episodes: Vec<EpisodeSummary>,
    recording: Recording,
    /// Set by the scenario source when the task's last episode ended and a new task began.
    next_task: Option<TaskSpec>,
    /// With a `noisy_actor` policy: the task the noise below was drawn for, and each vessel
    /// slot's NoisyNet noise (`sacmrl_infer::actor_noise`, what the learner recomputes).
    noise: Option<(u64, Vec<sacmrl_infer::ActorNoise>)>,
}

/// The scenario source the environment calls on episode ends: the same task until its K
/// episodes are done, then the supplier's next task.
struct MetaSource<'a> {
    states: &'a mut [EnvState],
    supplier: &'a mut dyn TaskSupplier,
    error: Option<RolloutError>,
}

impl ScenarioSource for MetaSource<'_> {
    fn next_scenario(&mut self, env_index: usize) -> Arc<Scenario> {
        let st = &mut self.states[env_index];
        st.episode_in_task += 1;
        if st.episode_in_task < st.task.episodes {
            return st.task.scenario.clone();
        }
        match self.supplier.next_task() {
            Ok(task) => {
                let scenario = task.scenario.clone();
                st.next_task = Some(task);
                scenario
            }
            Err(e) => {
                // Keep the environment consistent; the error is returned after the step.
                self.error.get_or_insert(e);
                st.task.scenario.clone()
            }
        }
    }
}

/// The rollout worker.
#[derive(Debug)]
pub struct RolloutWorker {
    config: WorkerConfig,
    env: BatchEnv,
    policy: Policy,
    policy_out: StepOutputs,
    env_out: StepOutput,
    rng: ChaCha8Rng,
    states: Vec<EnvState>,
    n_vessels: usize,
    hidden: usize,
    h: Vec<f32>,
    h_next: Vec<f32>,
    prev_action: Vec<i64>,
    prev_reward: Vec<f32>,
    prev_done: Vec<f32>,
    comm_mask: Vec<f32>,
    actions: Vec<u8>,
    chosen: Vec<i64>,
    log_prob: Vec<f32>,
}

impl RolloutWorker {
    /// A worker with `config.n_envs` environments of `max_vessels` slots, each starting a task
    /// from `supplier`.
    pub fn new(
        config: WorkerConfig,
        env_config: EnvConfig,
        max_vessels: usize,
        weights: &PolicyWeights,
        seed: u64,
        supplier: &mut dyn TaskSupplier,
    ) -> Result<Self, RolloutError> {
        if config.n_envs == 0 {
            return Err(RolloutError::Config {
                field: "n_envs",
                message: "must be ≥ 1".into(),
            });
        }
        if config.chunk_steps == 0 {
            return Err(RolloutError::Config {
                field: "chunk_steps",
                message: "must be ≥ 1".into(),
            });
        }
        let policy = Policy::new(weights)?;
        let obs_dim = env_config.obs_dim();
        if policy.config().obs_dim != obs_dim {
            return Err(RolloutError::ObsDim {
                policy: policy.config().obs_dim,
                env: obs_dim,
            });
        }
        let mut tasks = Vec::with_capacity(config.n_envs);
        for _ in 0..config.n_envs {
            tasks.push(supplier.next_task()?);
        }
        let mut env = BatchEnv::new(
            env_config,
            config.n_envs,
            max_vessels,
            tasks[0].scenario.clone(),
        )?;
        for (e, t) in tasks.iter().enumerate() {
            env.reset_env(e, t.scenario.clone())?;
        }
        let env_out = env.new_output();
        let hidden = policy.config().gru_hidden;
        let n_slots = config.n_envs * max_vessels;
        let states = tasks
            .into_iter()
            .map(|task| EnvState {
                task,
                episode_in_task: 0,
                episodes: Vec::new(),
                recording: Recording::default(),
                next_task: None,
                noise: None,
            })
            .collect();
        Ok(Self {
            config,
            env,
            policy,
            policy_out: StepOutputs::new(),
            env_out,
            rng: ChaCha8Rng::seed_from_u64(seed),
            states,
            n_vessels: max_vessels,
            hidden,
            h: vec![0.0; n_slots * hidden],
            h_next: vec![0.0; n_slots * hidden],
            prev_action: vec![-1; n_slots],
            prev_reward: vec![0.0; n_slots],
            prev_done: vec![0.0; n_slots],
            comm_mask: vec![0.0; n_slots * max_vessels],
            actions: vec![2; n_slots],
            chosen: vec![2; n_slots],
            log_prob: vec![0.0; n_slots],
        })
    }

    /// Replaces the behaviour policy (takes effect at the next step).
    pub fn set_policy(&mut self, weights: &PolicyWeights) -> Result<(), RolloutError> {
        let policy = Policy::new(weights)?;
        if policy.config() != self.policy.config() {
            return Err(RolloutError::Config {
                field: "policy",
                message: "new weights have a different model config".into(),
            });
        }
        self.policy = policy;
        Ok(())
    }

    pub fn policy_version(&self) -> u64 {
        self.policy.policy_version()
    }

    pub fn n_envs(&self) -> usize {
        self.config.n_envs
    }

    fn write_comm_mask(&mut self) {
        let v_n = self.n_vessels;
        for e in 0..self.config.n_envs {
            comm_mask_for_env(
                &self.env,
                e,
                self.config.comm_range_m,
                &mut self.comm_mask[e * v_n * v_n..(e + 1) * v_n * v_n],
            );
        }
    }

    /// One decision step of every environment; returns the meta-rollouts that finished.
    pub fn step(
        &mut self,
        supplier: &mut dyn TaskSupplier,
    ) -> Result<Vec<MetaRollout>, RolloutError> {
        let v_n = self.n_vessels;
        let h_dim = self.hidden;
        let obs_dim = self.env.obs_dim();
        let n_envs = self.config.n_envs;
        self.write_comm_mask();
        let inputs = StepInputs {
            n_envs,
            n_vessels: v_n,
            obs: &self.env_out.obs,
            prev_action: &self.prev_action,
            prev_reward: &self.prev_reward,
            prev_done: &self.prev_done,
            comm_mask: &self.comm_mask,
        };
        self.policy
            .forward_step(&inputs, &self.h, &mut self.policy_out)?;
        let n_actions = self.policy.config().n_actions;
        let version = self.policy.policy_version();
        let greedy = self.config.action_selection == ActionSelection::Greedy;
        if self.policy.config().noisy_actor && !greedy {
            // NoisyNet exploration: the head's noise, one draw per task and vessel.
            for (e, state) in self.states.iter_mut().enumerate() {
                let task = state.task.task_id;
                if state.noise.as_ref().is_none_or(|(t, _)| *t != task) {
                    let noise = (0..v_n)
                        .map(|v| sacmrl_infer::actor_noise(task, v, h_dim, n_actions))
                        .collect();
                    state.noise = Some((task, noise));
                }
                let (_, noise) = state.noise.as_ref().expect("drawn above");
                for (v, noise) in noise.iter().enumerate() {
                    let slot = e * v_n + v;
                    if self.env_out.agent_active[slot] {
                        self.policy
                            .add_actor_noise(&mut self.policy_out, slot, noise);
                    }
                }
            }
        }
        for slot in 0..n_envs * v_n {
            if self.env_out.agent_active[slot] {
                let logits = &self.policy_out.logits()[slot * n_actions..(slot + 1) * n_actions];
                let (a, lp) = if greedy {
                    greedy_action(logits)
                } else {
                    sample_action(logits, &mut self.rng)
                };
                self.actions[slot] = a as u8;
                self.chosen[slot] = a as i64;
                self.log_prob[slot] = lp;
            } else {
                self.actions[slot] = 2;
                self.chosen[slot] = 0;
                self.log_prob[slot] = 0.0;
            }
        }
        // Record the pre-step half of the transition.
        let chunk_steps = self.config.chunk_steps;
        for e in 0..n_envs {
            let rec = &mut self.states[e].recording;
            let slots = e * v_n..(e + 1) * v_n;
            if rec.steps.is_multiple_of(chunk_steps) {
                rec.h_at_chunk_start
                    .push(self.h[slots.start * h_dim..slots.end * h_dim].to_vec());
            }
            rec.obs
                .extend_from_slice(&self.env_out.obs[slots.start * obs_dim..slots.end * obs_dim]);
            rec.prev_action
                .extend_from_slice(&self.prev_action[slots.clone()]);
            rec.prev_reward
                .extend_from_slice(&self.prev_reward[slots.clone()]);
            rec.prev_done
                .extend_from_slice(&self.prev_done[slots.clone()]);
            rec.comm_mask
                .extend_from_slice(&self.comm_mask[slots.start * v_n..slots.end * v_n]);
            rec.active.extend(
                self.env_out.agent_active[slots.clone()]
                    .iter()
                    .map(|&a| if a { 1.0 } else { 0.0 }),
            );
            rec.action.extend_from_slice(&self.chosen[slots.clone()]);
            rec.log_prob
                .extend_from_slice(&self.log_prob[slots.clone()]);
            rec.value
                .extend_from_slice(&self.policy_out.value()[slots.clone()]);
            rec.versions.push(version);
            rec.steps += 1;
        }
        // Recurrent state: acting slots advance, the others keep theirs.
        self.h_next.copy_from_slice(self.policy_out.h_next());
        for slot in 0..n_envs * v_n {
            if self.env_out.agent_active[slot] {
                self.h[slot * h_dim..(slot + 1) * h_dim]
                    .copy_from_slice(&self.h_next[slot * h_dim..(slot + 1) * h_dim]);
            }
        }
        let acted: Vec<bool> = self.env_out.agent_active.clone();

        // Step the environments; episode ends call the meta source.
        let mut source = MetaSource {
            states: &mut self.states,
            supplier,
            error: None,
        };
        self.env
            .step(&self.actions, &mut self.env_out, Some(&mut source))?;
        if let Some(e) = source.error.take() {
            return Err(e);
        }

        // Post-step half: rewards, dones, RL² inputs, finished meta-rollouts.
        let mut finished = Vec::new();
        for summary in self.env_out.finished.drain(..) {
            let e = summary.env_index;
            self.states[e].recording.vessel_steps += summary
                .vessels
                .iter()
                .map(|v| u64::from(v.steps))
                .sum::<u64>();
            self.states[e].episodes.push(summary);
        }
        for e in 0..n_envs {
            for v in 0..v_n {
                let slot = e * v_n + v;
                let (r, d) = if acted[slot] {
                    (
                        self.env_out.reward[slot],
                        if self.env_out.vessel_done[slot] {
                            1.0
                        } else {
                            0.0
                        },
                    )
                } else {
                    (0.0, 0.0)
                };
                let rec = &mut self.states[e].recording;
                rec.reward.push(r);
                rec.done.push(d);
                if acted[slot] {
                    self.prev_action[slot] = self.chosen[slot];
                    self.prev_reward[slot] = r;
                    self.prev_done[slot] = d;
                }
            }
            if let Some(next) = self.states[e].next_task.take() {
                let st = &mut self.states[e];
                let old_task = std::mem::replace(&mut st.task, next);
                let recording = std::mem::take(&mut st.recording);
                let episodes = std::mem::take(&mut st.episodes);
                st.episode_in_task = 0;
                finished.push(finish_meta_rollout(
                    old_task,
                    recording,
                    episodes,
                    v_n,
                    obs_dim,
                    h_dim,
                    chunk_steps,
                ));
                // A new task starts with a fresh recurrent state and no previous step.
                let slots = e * v_n..(e + 1) * v_n;
                self.h[slots.start * h_dim..slots.end * h_dim].fill(0.0);
                self.prev_action[slots.clone()].fill(-1);
                self.prev_reward[slots.clone()].fill(0.0);
                self.prev_done[slots].fill(0.0);
            }
        }
        Ok(finished)
    }
}

/// The ATOC communication mask of episode `e`, `[V, V]` row-major into `out`: 1 where vessel j
/// still interacts, j ≠ i and j is within `range_m` of vessel i.
pub fn comm_mask_for_env(env: &BatchEnv, e: usize, range_m: f64, out: &mut [f32]) {
    let v_n = env.max_vessels();
    let r2 = range_m * range_m;
    out.fill(0.0);
    let nv = env.n_vessels(e);
    for i in 0..nv {
        let a = env.vessel(e, i);
        for j in 0..nv {
            if i == j || !env.interacting(e, j) {
                continue;
            }
            let b = env.vessel(e, j);
            if (a.x_m - b.x_m).powi(2) + (a.y_m - b.y_m).powi(2) <= r2 {
                out[i * v_n + j] = 1.0;
            }
        }
    }
}

/// Drives the policy vessels of a one-episode run (`sacmrl_sim::episode::run_episode`) with the
/// pure-Rust policy: the same RL² inputs, communication masks and state rule as the worker.
#[derive(Debug)]
pub struct PolicyChooser {
    policy: Policy,
    out: StepOutputs,
    selection: ActionSelection,
    comm_range_m: f64,
    rng: ChaCha8Rng,
    started: bool,
    h: Vec<f32>,
    prev_action: Vec<i64>,
    prev_reward: Vec<f32>,
    prev_done: Vec<f32>,
    comm: Vec<f32>,
    last_action: Vec<i64>,
    acted: Vec<bool>,
}

impl PolicyChooser {
    pub fn new(
        weights: &PolicyWeights,
        selection: ActionSelection,
        comm_range_m: f64,
        seed: u64,
    ) -> Result<Self, RolloutError> {
        Ok(Self {
            policy: Policy::new(weights)?,
            out: StepOutputs::new(),
            selection,
            comm_range_m,
            rng: ChaCha8Rng::seed_from_u64(seed),
            started: false,
            h: Vec::new(),
            prev_action: Vec::new(),
            prev_reward: Vec::new(),
            prev_done: Vec::new(),
            comm: Vec::new(),
            last_action: Vec::new(),
            acted: Vec::new(),
        })
    }
}

impl sacmrl_sim::episode::ActionChooser for PolicyChooser {
    // Slot-indexed loops over several parallel per-slot arrays.
    #[allow(clippy::needless_range_loop)]
    fn choose(&mut self, env: &BatchEnv, out: &StepOutput, actions: &mut [u8]) {
        let v_n = env.max_vessels();
        let h_dim = self.policy.config().gru_hidden;
        if !self.started {
            self.started = true;
            self.h = vec![0.0; v_n * h_dim];
            self.prev_action = vec![-1; v_n];
            self.prev_reward = vec![0.0; v_n];
            self.prev_done = vec![0.0; v_n];
            self.comm = vec![0.0; v_n * v_n];
            self.last_action = vec![0; v_n];
            self.acted = vec![false; v_n];
        } else {
            for v in 0..v_n {
                if self.acted[v] {
                    self.prev_action[v] = self.last_action[v];
                    self.prev_reward[v] = out.reward[v];
                    self.prev_done[v] = if out.vessel_done[v] { 1.0 } else { 0.0 };
                }
            }
        }
        comm_mask_for_env(env, 0, self.comm_range_m, &mut self.comm);
        let inputs = StepInputs {
            n_envs: 1,
            n_vessels: v_n,
            obs: &out.obs,
            prev_action: &self.prev_action,
            prev_reward: &self.prev_reward,
            prev_done: &self.prev_done,
            comm_mask: &self.comm,
        };
        self.policy
            .forward_step(&inputs, &self.h, &mut self.out)
            .expect("policy and environment sizes agree");
        let n_actions = self.policy.config().n_actions;
        for v in 0..v_n {
            self.acted[v] = out.agent_active[v];
            if out.agent_active[v] {
                let logits = &self.out.logits()[v * n_actions..(v + 1) * n_actions];
                let (a, _) = match self.selection {
                    ActionSelection::Greedy => greedy_action(logits),
                    ActionSelection::Sample => sample_action(logits, &mut self.rng),
                };
                actions[v] = a as u8;
                self.last_action[v] = a as i64;
                self.h[v * h_dim..(v + 1) * h_dim]
                    .copy_from_slice(&self.out.h_next()[v * h_dim..(v + 1) * h_dim]);
            }
        }
    }
}

/// A meta-rollout's return (`MetaRollout::meta_return`, the task's score): the sum over its
/// episodes of the mean return of their policy vessels (0 for an episode without one). The
/// learner's admission recomputes it from the pushed episodes with this same function.
pub fn meta_return(episodes: &[EpisodeSummary]) -> f64 {
    episodes
        .iter()
        .map(|ep| {
            let agents: Vec<f64> = ep
                .vessels
                .iter()
                .filter(|v| v.is_agent)
                .map(|v| v.episode_return)
                .collect();
            if agents.is_empty() {
                0.0
            } else {
                agents.iter().sum::<f64>() / agents.len() as f64
            }
        })
        .sum()
}

fn finish_meta_rollout(
    task: TaskSpec,
    rec: Recording,
    episodes: Vec<EpisodeSummary>,
    v_n: usize,
    obs_dim: usize,
    hidden: usize,
    chunk_steps: usize,
) -> MetaRollout {
    let meta_return = meta_return(&episodes);
    let agent_steps = rec.active.iter().filter(|&&a| a > 0.5).count() as u64;
    let mut chunks = Vec::new();
    let mut start = 0;
    let mut index = 0u32;
    while start < rec.steps {
        let end = (start + chunk_steps).min(rec.steps);
        let sv = start * v_n..end * v_n;
        chunks.push(TrajectoryChunk {
            task_id: task.task_id,
            chunk_index: index,
            policy_version: rec.versions[start..end].iter().copied().min().unwrap_or(0),
            steps: end - start,
            n_vessels: v_n,
            obs_dim,
            hidden,
            h0: rec.h_at_chunk_start[index as usize].clone(),
            obs: rec.obs[start * v_n * obs_dim..end * v_n * obs_dim].to_vec(),
            prev_action: rec.prev_action[sv.clone()].to_vec(),
            prev_reward: rec.prev_reward[sv.clone()].to_vec(),
            prev_done: rec.prev_done[sv.clone()].to_vec(),
            comm_mask: rec.comm_mask[start * v_n * v_n..end * v_n * v_n].to_vec(),
            active: rec.active[sv.clone()].to_vec(),
            action: rec.action[sv.clone()].to_vec(),
            behaviour_log_prob: rec.log_prob[sv.clone()].to_vec(),
            behaviour_value: rec.value[sv.clone()].to_vec(),
            reward: rec.reward[sv.clone()].to_vec(),
            done: rec.done[sv].to_vec(),
        });
        start = end;
        index += 1;
    }
    MetaRollout {
        task_id: task.task_id,
        importance_weight: task.importance_weight,
        z: task.z,
        from_nominal: task.from_nominal,
        meta_return,
        episodes,
        chunks,
        agent_steps,
        vessel_steps: rec.vessel_steps,
        newest_policy_version: rec.versions.iter().copied().max().unwrap_or(0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sacmrl_infer::ModelConfig;
    use sacmrl_scheduler::{Scheduler, TaskConfig};

    struct Sched(Scheduler);
    impl TaskSupplier for Sched {
        fn next_task(&mut self) -> Result<TaskSpec, RolloutError> {
            Ok(self.0.lease(0)?)
        }
    }

    fn setup(episodes: u32) -> (RolloutWorker, Sched) {
        setup_with(episodes, |m| m)
    }

    fn setup_with(
        episodes: u32,
        model: impl FnOnce(ModelConfig) -> ModelConfig,
    ) -> (RolloutWorker, Sched) {
        let env = EnvConfig::default();
        let config = TaskConfig {
            generator: "water-area-a".into(),
            episodes_per_task: episodes,
            fixed_z: Default::default(),
            scripted_controller: None,
        };
        let sched = Scheduler::new(config, &toml::Table::new(), env.clone(), 1).unwrap();
        let max_v = sched.max_vessels();
        let mut sched = Sched(sched);
        let model = model(ModelConfig::with_defaults(env.obs_dim()));
        let weights =
            PolicyWeights::random_uniform(model, 0, 0.1, &mut ChaCha8Rng::seed_from_u64(3))
                .unwrap();
        let cfg = WorkerConfig {
            n_envs: 4,
            chunk_steps: 16,
            ..WorkerConfig::default()
        };
        let worker = RolloutWorker::new(cfg, env, max_v, &weights, 9, &mut sched).unwrap();
        (worker, sched)
    }

    fn summary(returns: &[(bool, f64)]) -> EpisodeSummary {
        EpisodeSummary {
            env_index: 0,
            scenario: "s".into(),
            steps: 10,
            duration_s: 100.0,
            vessels: returns
                .iter()
                .enumerate()
                .map(
                    |(i, &(is_agent, episode_return))| sacmrl_sim::VesselOutcome {
                        name: format!("V{i}"),
                        is_agent,
                        controller: sacmrl_sim::Controller::Policy,
                        outcome: sacmrl_sim::Outcome::Goal,
                        collided_with: None,
                        min_separation_m: 1000.0,
                        episode_return,
                        steps: 10,
                        path_length_m: 500.0,
                    },
                )
                .collect(),
        }
    }

    /// The task's score: per episode the mean over its policy vessels (scripted vessels'
    /// returns do not count), summed over the episodes; an episode without one adds 0.
    #[test]
    fn meta_return_sums_each_episodes_mean_policy_return() {
        let episodes = [
            summary(&[(true, 2.0), (true, 4.0), (false, 100.0)]),
            summary(&[(false, -50.0)]),
            summary(&[(true, -1.5)]),
        ];
        assert_eq!(meta_return(&episodes), 3.0 + 0.0 - 1.5);
        assert_eq!(meta_return(&[]), 0.0);
    }

    /// Three vessels on a ring of radius 1000 m are 1732 m apart: within a 2000 m range every
    /// other vessel is in the mask, within 1500 m none is, and never the vessel itself; rows
    /// have the stride of `max_vessels`, and slots without a vessel stay 0.
    #[test]
    fn comm_mask_marks_other_vessels_within_range() {
        let scenario = Arc::new(sacmrl_sim::fixtures::ring_crossing(3, 1000.0));
        let max_v = 4;
        let env = BatchEnv::new(EnvConfig::default(), 1, max_v, scenario).unwrap();
        let mut mask = vec![f32::NAN; max_v * max_v];
        comm_mask_for_env(&env, 0, 2000.0, &mut mask);
        for i in 0..max_v {
            for j in 0..max_v {
                let want = if i < 3 && j < 3 && i != j { 1.0 } else { 0.0 };
                assert_eq!(mask[i * max_v + j], want, "({i}, {j}): {mask:?}");
            }
        }
        comm_mask_for_env(&env, 0, 1500.0, &mut mask);
        assert!(mask.iter().all(|&m| m == 0.0), "{mask:?}");
    }

    #[test]
    fn meta_rollouts_have_k_episodes_and_consistent_chunks() {
        let (mut worker, mut sched) = setup(2);
        let mut done = Vec::new();
        for _ in 0..3000 {
            done.extend(worker.step(&mut sched).unwrap());
            if done.len() >= 4 {
                break;
            }
        }
        assert!(done.len() >= 4, "meta-rollouts finished: {}", done.len());
        for m in &done {
            assert_eq!(m.episodes.len(), 2);
            let total_steps: usize = m.chunks.iter().map(|c| c.steps).sum();
            assert_eq!(
                total_steps as u32,
                m.episodes.iter().map(|e| e.steps).sum::<u32>()
            );
            for (i, c) in m.chunks.iter().enumerate() {
                assert_eq!(c.chunk_index as usize, i);
                assert!(c.steps <= 16);
                assert_eq!(c.obs.len(), c.steps * c.n_vessels * c.obs_dim);
                assert_eq!(c.comm_mask.len(), c.steps * c.n_vessels * c.n_vessels);
                assert_eq!(c.h0.len(), c.n_vessels * c.hidden);
                for k in 0..c.steps * c.n_vessels {
                    if c.active[k] == 0.0 {
                        assert_eq!(c.reward[k], 0.0);
                    } else {
                        assert!((0..5).contains(&c.action[k]));
                        assert!(c.behaviour_log_prob[k] <= 0.0);
                    }
                }
            }
            // A meta-rollout starts with no previous action and a zero recurrent state.
            let first = &m.chunks[0];
            assert!(
                first.prev_action[..first.n_vessels]
                    .iter()
                    .all(|&a| a == -1)
            );
            assert!(first.h0.iter().all(|&h| h == 0.0));
            // The per-episode returns add up to the recorded rewards.
            let rewards: f64 = m
                .chunks
                .iter()
                .flat_map(|c| c.reward.iter())
                .map(|&r| f64::from(r))
                .sum();
            let agent_returns: f64 = m
                .episodes
                .iter()
                .flat_map(|e| e.vessels.iter())
                .filter(|v| v.is_agent)
                .map(|v| v.episode_return)
                .sum();
            assert!(
                (rewards - agent_returns).abs() < 1e-2 * (1.0 + agent_returns.abs()),
                "{rewards} vs {agent_returns}"
            );
        }
    }

    /// With a NoisyNet actor head the behaviour log-probs are those of the noisy logits, with
    /// the noise of the chunk's task and the vessel's slot (what the learner recomputes).
    #[test]
    fn a_noisy_actor_acts_with_the_noise_of_its_task_and_slot() {
        let (mut worker, mut sched) = setup_with(1, |m| ModelConfig {
            noisy_actor: true,
            ..m
        });
        let mut done = Vec::new();
        while done.is_empty() {
            done.extend(worker.step(&mut sched).unwrap());
        }
        let policy = worker.policy.clone();
        let c = &done[0].chunks[0];
        let (v_n, h_dim, a_n) = (c.n_vessels, c.hidden, policy.config().n_actions);
        let mut h = c.h0.clone();
        let mut out = StepOutputs::new();
        let (mut checked, mut moved) = (0, 0);
        for t in 0..c.steps {
            let sv = t * v_n..(t + 1) * v_n;
            let inputs = StepInputs {
                n_envs: 1,
                n_vessels: v_n,
                obs: &c.obs[t * v_n * c.obs_dim..(t + 1) * v_n * c.obs_dim],
                prev_action: &c.prev_action[sv.clone()],
                prev_reward: &c.prev_reward[sv.clone()],
                prev_done: &c.prev_done[sv.clone()],
                comm_mask: &c.comm_mask[t * v_n * v_n..(t + 1) * v_n * v_n],
            };
            policy.forward_step(&inputs, &h, &mut out).unwrap();
            let mean = out.logits().to_vec();
            for v in 0..v_n {
                if c.active[t * v_n + v] > 0.5 {
                    let noise = sacmrl_infer::actor_noise(c.task_id, v, h_dim, a_n);
                    policy.add_actor_noise(&mut out, v, &noise);
                    let logits = &out.logits()[v * a_n..(v + 1) * a_n];
                    let mut lps = vec![0f32; a_n];
                    sacmrl_infer::log_softmax(logits, &mut lps);
                    let lp = lps[c.action[t * v_n + v] as usize];
                    assert!(
                        (lp - c.behaviour_log_prob[t * v_n + v]).abs() < 1e-5,
                        "step {t}"
                    );
                    moved += usize::from(logits != &mean[v * a_n..(v + 1) * a_n]);
                    checked += 1;
                    h[v * h_dim..(v + 1) * h_dim]
                        .copy_from_slice(&out.h_next()[v * h_dim..(v + 1) * h_dim]);
                }
            }
        }
        assert!(
            checked > 0 && moved == checked,
            "{checked} checked, {moved} moved"
        );
    }

    #[test]
    fn same_seed_gives_the_same_meta_rollouts() {
        let run = || {
            let (mut worker, mut sched) = setup(1);
            let mut done = Vec::new();
            while done.len() < 3 {
                done.extend(worker.step(&mut sched).unwrap());
            }
            done
        };
        assert_eq!(run(), run());
    }
}
