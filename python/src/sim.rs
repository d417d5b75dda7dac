//! `Sim`: a `BatchEnv` with its scenario source, as the Python environments see it.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use numpy::ndarray::{Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadwriteArray1,
    PyReadwriteArray2,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sacmrl_config::TrainConfig;
use sacmrl_sim::env::VesselStatus;
use sacmrl_sim::episode::Frame;
use sacmrl_sim::generators::{self, ScenarioGenerator};
use sacmrl_sim::risk::{ColregsThresholds, Kinematics, classify_encounter, cpa};
use sacmrl_sim::{
    BatchEnv, Controller, EnvConfig, EpisodeSummary, N_ACTIONS, Scenario, StepOutput,
};

use crate::value_error;

/// The embedded default training config (`configs/train.toml`): the crossing task.
pub const TRAIN_CONFIG_TOML: &str = include_str!("../../configs/train.toml");
/// The fixed test map of the paper (`configs/scenarios/water-area-b.toml`).
pub const WATER_AREA_B_TOML: &str = sacmrl_sim::generators::water_area_b::SCENARIO_TOML;

/// Autoreset of `Sim::step`: none (episodes stay over until `reset`), Gymnasium's next-step
/// mode (the step after an episode's last one resets it) or same-step mode (the last step
/// resets at once; its observation is kept in `final_obs`).
const AUTORESET_NONE: u8 = 0;
const AUTORESET_NEXT_STEP: u8 = 1;
const AUTORESET_SAME_STEP: u8 = 2;

/// Where episodes come from.
enum Maps {
    Fixed(Arc<Scenario>),
    Generator {
        generator: Box<dyn ScenarioGenerator>,
        /// Per z dimension: held at this value, or drawn uniformly per episode.
        z: Vec<Option<f64>>,
    },
}

/// The scenario source of every environment: its own seeded RNG for z and the scenario seed.
struct Source {
    maps: Maps,
    env: EnvConfig,
    /// Single-agent mode: the controller of the policy vessels other than the own ship.
    others: Option<Controller>,
    rngs: Vec<ChaCha8Rng>,
}

impl Source {
    fn draw(&mut self, e: usize) -> Result<(Arc<Scenario>, Vec<f64>), String> {
        let (scenario, z) = match &self.maps {
            Maps::Fixed(s) => (s.clone(), Vec::new()),
            Maps::Generator { generator, z } => {
                let rng = &mut self.rngs[e];
                let z: Vec<f64> = z
                    .iter()
                    .map(|fixed| fixed.unwrap_or_else(|| rng.random::<f64>()))
                    .collect();
                let seed = rng.random::<u64>();
                let s = generator
                    .generate(&z, seed, &self.env)
                    .map_err(|e| e.to_string())?;
                (Arc::new(s), z)
            }
        };
        match self.others {
            Some(others) => Ok((Arc::new(single_agent(&scenario, others)?), z)),
            None => Ok((scenario, z)),
        }
    }

    fn max_vessels(&self) -> usize {
        match &self.maps {
            Maps::Fixed(s) => s.vessels.len(),
            Maps::Generator { generator, .. } => generator.max_vessels(),
        }
    }
}

/// The scenario with its first policy vessel as the own ship and every other policy vessel
/// steered by `others`.
fn single_agent(scenario: &Scenario, others: Controller) -> Result<Scenario, String> {
    let mut s = scenario.clone();
    let mut own = None;
    for (v, vessel) in s.vessels.iter_mut().enumerate() {
        if vessel.controller == Controller::Policy {
            if own.is_none() {
                own = Some(v);
            } else {
                vessel.controller = others;
            }
        }
    }
    if own.is_none() {
        return Err(format!(
            "scenario `{}` has no `policy` vessel to be the own ship",
            s.name
        ));
    }
    Ok(s)
}

fn parse_controller(name: &str) -> PyResult<Controller> {
    Controller::parse(name).map_err(value_error)
}

fn json_str<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_value(value)
        .ok()
        .and_then(|j| j.as_str().map(str::to_owned))
        .unwrap_or_default()
}

/// The environment and task a config file, text or default gives.
fn train_config(path: Option<&str>, text: Option<&str>) -> PyResult<Option<TrainConfig>> {
    match (path, text) {
        (Some(p), _) => {
            let p = Path::new(p);
            // A checkpoint or run directory: its config.toml (or checkpoint/config.toml).
            let file = if p.is_dir() {
                if p.join("config.toml").exists() {
                    p.join("config.toml")
                } else {
                    p.join("checkpoint").join("config.toml")
                }
            } else {
                p.to_path_buf()
            };
            Ok(Some(TrainConfig::load(&file).map_err(value_error)?))
        }
        (None, Some(t)) => Ok(Some(
            TrainConfig::from_toml_str(t, "<config>").map_err(value_error)?,
        )),
        (None, None) => Ok(None),
    }
}

/// A batch of `n_envs` episodes of one scenario source (see the module docs of `sacmrl.env`).
#[pyclass(module = "sacmrl._core")]
pub struct Sim {
    env: BatchEnv,
    out: StepOutput,
    source: Source,
    single: bool,
    n_envs: usize,
    max_vessels: usize,
    obs_dim: usize,
    actions: Vec<u8>,
    /// Per env: the own ship's vessel index (single-agent mode).
    own: Vec<usize>,
    /// Per env: its episode ended and is reset by the next step (next-step autoreset).
    pending: Vec<bool>,
    /// Per env: z of the running episode (empty for a fixed scenario).
    z: Vec<Vec<f64>>,
    /// Summaries of the episodes that ended on the last step.
    finished: Vec<EpisodeSummary>,
    /// Same-step autoreset: the last observation of each env whose episode just ended.
    final_obs: Vec<f32>,
    /// Env 0's frames since its reset (for `render` and `trajectory`), when recording.
    record: bool,
    frames: Vec<Frame>,
    /// Per slot: smallest separation to any other present vessel so far (single-episode use).
    min_separation_m: Vec<f64>,
}

impl Sim {
    fn reset_one(&mut self, e: usize) -> PyResult<()> {
        let (scenario, z) = self.source.draw(e).map_err(value_error)?;
        self.install(e, scenario, z)
    }

    /// Starts env `e` on `scenario` (drawn with `z`).
    fn install(&mut self, e: usize, scenario: Arc<Scenario>, z: Vec<f64>) -> PyResult<()> {
        self.own[e] = scenario
            .vessels
            .iter()
            .position(|v| v.controller == Controller::Policy)
            .unwrap_or(0);
        self.env.reset_env(e, scenario).map_err(value_error)?;
        self.z[e] = z;
        self.pending[e] = false;
        let v_n = self.max_vessels;
        self.min_separation_m[e * v_n..(e + 1) * v_n].fill(f64::INFINITY);
        self.track_separation(e);
        if self.record && e == 0 {
            self.frames.clear();
            self.frames.push(self.frame());
        }
        Ok(())
    }

    fn frame(&self) -> Frame {
        let step = self.env.step_count(0);
        Frame {
            step,
            t_s: f64::from(step) * self.env.config().time_step_s,
            vessels: (0..self.env.n_vessels(0))
                .map(|v| self.env.vessel(0, v))
                .collect(),
        }
    }

    /// Updates the running minimum separations of env `e` (only for small batches: the
    /// environments of one episode, where `info` reports them).
    fn track_separation(&mut self, e: usize) {
        if self.n_envs > 1 {
            return;
        }
        let nv = self.env.n_vessels(e);
        let base = e * self.max_vessels;
        for a in 0..nv {
            let va = self.env.vessel(e, a);
            for b in (a + 1)..nv {
                let vb = self.env.vessel(e, b);
                let d = (va.x_m - vb.x_m).hypot(va.y_m - vb.y_m);
                let m = &mut self.min_separation_m;
                m[base + a] = m[base + a].min(d);
                m[base + b] = m[base + b].min(d);
            }
        }
    }

    fn check_env(&self, e: usize) -> PyResult<()> {
        if e >= self.n_envs {
            return Err(value_error(format!(
                "env index {e} out of range (n_envs = {})",
                self.n_envs
            )));
        }
        Ok(())
    }

    fn after_step(&mut self) {
        self.finished = std::mem::take(&mut self.out.finished);
        if self.n_envs == 1 {
            self.track_separation(0);
        }
        if self.record {
            let f = self.frame();
            self.frames.push(f);
        }
    }
}

#[pymethods]
impl Sim {
    /// A batch of `n_envs` episodes. The source is a scenario (`scenario_toml`, with
    /// `scenario_name` for messages), else a generator (`generator`, `fixed_z` by dimension
    /// name, or a whole `z`), else the task of a training config (`config_path`: a config
    /// file or checkpoint directory; `config_toml`: its text). The env config is
    /// `env_toml` (an env config file's text), else the training config's `[env]`, else the
    /// defaults; `reward` ("paper" or "shaped") overrides its reward preset. With
    /// `single_agent`, the first policy vessel of each scenario is the own ship and the
    /// others are steered by `others`.
    #[new]
    #[pyo3(signature = (n_envs, *, scenario_toml=None, scenario_name=None, generator=None,
        fixed_z=None, z=None, config_path=None, config_toml=None, env_toml=None, reward=None,
        single_agent=true, others="goal-seeking", record=false, seed=0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        n_envs: usize,
        scenario_toml: Option<&str>,
        scenario_name: Option<&str>,
        generator: Option<&str>,
        fixed_z: Option<BTreeMap<String, f64>>,
        z: Option<Vec<f64>>,
        config_path: Option<&str>,
        config_toml: Option<&str>,
        env_toml: Option<&str>,
        reward: Option<&str>,
        single_agent: bool,
        others: &str,
        record: bool,
        seed: u64,
    ) -> PyResult<Self> {
        let train = train_config(config_path, config_toml)?;
        let mut env = match (env_toml, &train) {
            (Some(t), _) => EnvConfig::from_toml_str(t, "<env config>").map_err(value_error)?,
            (None, Some(c)) => c.env.clone(),
            (None, None) => EnvConfig::default(),
        };
        if let Some(r) = reward {
            env.reward.preset = serde_json::from_value(serde_json::Value::String(r.into()))
                .map_err(|_| value_error(format!("unknown reward preset `{r}` (paper, shaped)")))?;
            env.validate().map_err(value_error)?;
        }
        let maps = if let Some(text) = scenario_toml {
            let s = Scenario::from_toml_str(text, scenario_name.unwrap_or("<scenario>"), &env)
                .map_err(value_error)?;
            s.validate(&env).map_err(value_error)?;
            Maps::Fixed(Arc::new(s))
        } else {
            let (g, mut held) = match (generator, &train) {
                (Some(name), _) => (
                    generators::by_name(name).map_err(value_error)?,
                    BTreeMap::new(),
                ),
                (None, Some(c)) => (
                    c.task.generator().map_err(value_error)?,
                    c.task.fixed_z.clone(),
                ),
                (None, None) => {
                    return Err(value_error(
                        "give a scenario, a generator or a config to draw episodes from",
                    ));
                }
            };
            if let Some(f) = fixed_z {
                held.extend(f);
            }
            let dims = g.dims();
            for name in held.keys() {
                if !dims.iter().any(|d| d.name == name) {
                    return Err(value_error(format!(
                        "generator `{}` has no z dimension `{name}` (it has {})",
                        g.name(),
                        dims.iter().map(|d| d.name).collect::<Vec<_>>().join(", ")
                    )));
                }
            }
            let z: Vec<Option<f64>> = match z {
                Some(z) => {
                    generators::check_z(g.as_ref(), &z).map_err(value_error)?;
                    z.into_iter().map(Some).collect()
                }
                None => dims.iter().map(|d| held.get(d.name).copied()).collect(),
            };
            for v in z.iter().flatten() {
                if !(0.0..=1.0).contains(v) {
                    return Err(value_error(format!("z value {v} is outside [0, 1]")));
                }
            }
            Maps::Generator { generator: g, z }
        };
        if n_envs == 0 {
            return Err(value_error("n_envs must be at least 1"));
        }
        let others = if single_agent {
            Some(parse_controller(others)?)
        } else {
            None
        };
        if others == Some(Controller::Policy) {
            return Err(value_error(
                "`others` must be a scripted controller (keep-course, goal-seeking, vo)",
            ));
        }
        let mut source = Source {
            maps,
            env: env.clone(),
            others,
            rngs: (0..n_envs)
                .map(|e| ChaCha8Rng::seed_from_u64(seed.wrapping_add(e as u64)))
                .collect(),
        };
        let max_vessels = source.max_vessels();
        let (first, first_z) = source.draw(0).map_err(value_error)?;
        let batch = BatchEnv::new(env, n_envs, max_vessels, first.clone()).map_err(value_error)?;
        let obs_dim = batch.obs_dim();
        let out = batch.new_output();
        let mut sim = Self {
            env: batch,
            out,
            source,
            single: single_agent,
            n_envs,
            max_vessels,
            obs_dim,
            actions: vec![2; n_envs * max_vessels],
            own: vec![0; n_envs],
            pending: vec![false; n_envs],
            z: vec![Vec::new(); n_envs],
            finished: Vec::new(),
            final_obs: vec![0.0; n_envs * obs_dim],
            record,
            frames: Vec::new(),
            min_separation_m: vec![f64::INFINITY; n_envs * max_vessels],
        };
        // Env 0 starts from the first draw, every other env from its own seeded draw.
        sim.install(0, first, first_z)?;
        for e in 1..n_envs {
            sim.reset_one(e)?;
        }
        sim.env.observe(&mut sim.out);
        Ok(sim)
    }

    #[getter]
    fn n_envs(&self) -> usize {
        self.n_envs
    }
    #[getter]
    fn max_vessels(&self) -> usize {
        self.max_vessels
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    #[getter]
    fn time_step_s(&self) -> f64 {
        self.env.config().time_step_s
    }
    /// The env config in force, as JSON.
    #[getter]
    fn env_json(&self) -> String {
        json_string(self.env.config())
    }

    /// Starts a new episode in every env (`envs=None`) or in the listed ones. With `seed`,
    /// env `e`'s RNG is first seeded with `seed + e` (Gymnasium's rule for vector envs).
    #[pyo3(signature = (seed=None, envs=None))]
    fn reset(&mut self, seed: Option<u64>, envs: Option<Vec<usize>>) -> PyResult<()> {
        let envs = envs.unwrap_or_else(|| (0..self.n_envs).collect());
        for &e in &envs {
            self.check_env(e)?;
            if let Some(s) = seed {
                self.source.rngs[e] = ChaCha8Rng::seed_from_u64(s.wrapping_add(e as u64));
            }
            self.reset_one(e)?;
        }
        self.env.observe(&mut self.out);
        self.finished.clear();
        Ok(())
    }

    /// Single-agent step: `actions[e]` for each env's own ship (every other slot keeps its
    /// rudder amidships; scripted vessels steer themselves). Writes the own ships' next
    /// observations `[n_envs, obs_dim]`, rewards, `terminated` (an ending of the episode's MDP:
    /// goal, collision, out of area) and `truncated` (the step limit). Returns the number of
    /// episodes that ended; `autoreset` is 0 (none), 1 (next step) or 2 (same step).
    fn step<'py>(
        &mut self,
        actions: PyReadonlyArray1<'py, i64>,
        mut obs: PyReadwriteArray2<'py, f32>,
        mut reward: PyReadwriteArray1<'py, f32>,
        mut terminated: PyReadwriteArray1<'py, bool>,
        mut truncated: PyReadwriteArray1<'py, bool>,
        autoreset: u8,
    ) -> PyResult<usize> {
        if !self.single {
            return Err(value_error(
                "step() is for single-agent sims; use step_slots()",
            ));
        }
        let a = actions.as_slice().map_err(value_error)?;
        let obs = obs.as_slice_mut().map_err(value_error)?;
        let reward = reward.as_slice_mut().map_err(value_error)?;
        let terminated = terminated.as_slice_mut().map_err(value_error)?;
        let truncated = truncated.as_slice_mut().map_err(value_error)?;
        let (n, v_n, d) = (self.n_envs, self.max_vessels, self.obs_dim);
        if a.len() != n
            || obs.len() != n * d
            || reward.len() != n
            || terminated.len() != n
            || truncated.len() != n
        {
            return Err(value_error(format!(
                "arrays must have n_envs = {n} rows (obs: [{n}, {d}])"
            )));
        }
        self.actions.fill(2);
        for (e, &action) in a.iter().enumerate() {
            if !(0..N_ACTIONS as i64).contains(&action) {
                return Err(value_error(format!(
                    "action {action} of env {e} is not in 0..{N_ACTIONS}"
                )));
            }
            self.actions[e * v_n + self.own[e]] = action as u8;
        }
        self.env
            .step(&self.actions, &mut self.out, None)
            .map_err(value_error)?;
        self.after_step();
        let mut resets = false;
        for e in 0..n {
            if self.pending[e] {
                // Next-step autoreset: this step starts the env's next episode.
                self.reset_one(e)?;
                resets = true;
                reward[e] = 0.0;
                terminated[e] = false;
                truncated[e] = false;
                continue;
            }
            let s = e * v_n + self.own[e];
            reward[e] = self.out.reward[s];
            let cut = self.out.truncated[s];
            terminated[e] = self.out.vessel_done[s] && !cut;
            truncated[e] = cut || (self.out.episode_done[e] && !self.out.vessel_done[s]);
            if self.out.episode_done[e] {
                match autoreset {
                    AUTORESET_NEXT_STEP => self.pending[e] = true,
                    AUTORESET_SAME_STEP => {
                        self.final_obs[e * d..(e + 1) * d]
                            .copy_from_slice(&self.out.obs[s * d..(s + 1) * d]);
                        self.reset_one(e)?;
                        resets = true;
                    }
                    AUTORESET_NONE => {}
                    other => return Err(value_error(format!("unknown autoreset mode {other}"))),
                }
            }
        }
        if resets {
            self.env.observe(&mut self.out);
        }
        for e in 0..n {
            let s = e * v_n + self.own[e];
            obs[e * d..(e + 1) * d].copy_from_slice(&self.out.obs[s * d..(s + 1) * d]);
        }
        Ok(self.finished.len())
    }

    /// The own ships' current observations `[n_envs, obs_dim]` (after `reset`).
    fn own_obs<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        let d = self.obs_dim;
        let mut rows = Vec::with_capacity(self.n_envs * d);
        for e in 0..self.n_envs {
            let s = e * self.max_vessels + self.own[e];
            rows.extend_from_slice(&self.out.obs[s * d..(s + 1) * d]);
        }
        Array2::from_shape_vec((self.n_envs, d), rows)
            .expect("shape matches")
            .into_pyarray(py)
    }

    /// Same-step autoreset: the last observation `[n_envs, obs_dim]` of the envs whose
    /// episode ended on the last step (other rows are stale).
    fn final_obs<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        Array2::from_shape_vec((self.n_envs, self.obs_dim), self.final_obs.clone())
            .expect("shape matches")
            .into_pyarray(py)
    }

    /// Per-slot step: one action per slot `[n_envs * max_vessels]` (only acting policy
    /// vessels' entries are read). No autoreset: an ended episode stays over until `reset`.
    /// Read the results with `slot_outputs`.
    fn step_slots(&mut self, actions: PyReadonlyArray1<'_, i64>) -> PyResult<usize> {
        let a = actions.as_slice().map_err(value_error)?;
        if a.len() != self.actions.len() {
            return Err(value_error(format!(
                "actions must have n_envs * max_vessels = {} entries",
                self.actions.len()
            )));
        }
        for (slot, (&x, dst)) in a.iter().zip(&mut self.actions).enumerate() {
            *dst = if (0..N_ACTIONS as i64).contains(&x) {
                x as u8
            } else if self.out.agent_active[slot] {
                return Err(value_error(format!(
                    "action {x} of slot {slot} is not in 0..{N_ACTIONS}"
                )));
            } else {
                2
            };
        }
        self.env
            .step(&self.actions, &mut self.out, None)
            .map_err(value_error)?;
        self.after_step();
        Ok(self.finished.len())
    }

    /// Every slot's latest outputs: observations `[n_envs, V, obs_dim]`, rewards, vessel done,
    /// truncated and acting flags `[n_envs, V]`, and per env whether its episode ended.
    #[allow(clippy::type_complexity)]
    fn slot_outputs<'py>(
        &self,
        py: Python<'py>,
    ) -> (
        Bound<'py, PyArray3<f32>>,
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray2<bool>>,
        Bound<'py, PyArray2<bool>>,
        Bound<'py, PyArray2<bool>>,
        Bound<'py, PyArray1<bool>>,
    ) {
        let (n, v) = (self.n_envs, self.max_vessels);
        let o = &self.out;
        let m2 = |x: &Vec<bool>| {
            Array2::from_shape_vec((n, v), x.clone())
                .expect("shape matches")
                .into_pyarray(py)
        };
        (
            Array3::from_shape_vec((n, v, self.obs_dim), o.obs.clone())
                .expect("shape matches")
                .into_pyarray(py),
            Array2::from_shape_vec((n, v), o.reward.clone())
                .expect("shape matches")
                .into_pyarray(py),
            m2(&o.vessel_done),
            m2(&o.truncated),
            m2(&o.agent_active),
            PyArray1::from_slice(py, &o.episode_done),
        )
    }

    /// Summaries of the episodes that ended on the last step, as JSON (the `EpisodeSummary`
    /// of `sacmrl eval`, with `success`).
    fn finished_json(&self) -> String {
        let list: Vec<serde_json::Value> = self
            .finished
            .iter()
            .map(|s| {
                let mut j = serde_json::to_value(s).unwrap_or_default();
                j["success"] = serde_json::Value::Bool(s.success());
                j
            })
            .collect();
        serde_json::Value::Array(list).to_string()
    }

    /// The own ship's vessel index in env `e` (single-agent mode).
    fn own_index(&self, e: usize) -> PyResult<usize> {
        self.check_env(e)?;
        Ok(self.own[e])
    }

    /// Number of vessels in env `e`'s scenario.
    fn n_vessels(&self, e: usize) -> PyResult<usize> {
        self.check_env(e)?;
        Ok(self.env.n_vessels(e))
    }

    /// Steps taken in env `e`'s episode.
    fn step_count(&self, e: usize) -> PyResult<u32> {
        self.check_env(e)?;
        Ok(self.env.step_count(e))
    }

    /// Whether env `e`'s episode is over.
    fn episode_over(&self, e: usize) -> PyResult<bool> {
        self.check_env(e)?;
        Ok(self.env.episode_over(e))
    }

    /// The scenario env `e` runs, as a scenario file's TOML.
    fn scenario_toml(&self, e: usize) -> PyResult<String> {
        self.check_env(e)?;
        Ok(self.env.scenario(e).to_toml_string())
    }

    /// The name of the scenario env `e` runs.
    fn scenario_name(&self, e: usize) -> PyResult<String> {
        self.check_env(e)?;
        Ok(self.env.scenario(e).name.clone())
    }

    /// z of env `e`'s episode (empty for a fixed scenario).
    fn z(&self, e: usize) -> PyResult<Vec<f64>> {
        self.check_env(e)?;
        Ok(self.z[e].clone())
    }

    /// The vessels of env `e` now: name, controller, is_agent, position, heading, speed,
    /// rudder, yaw rate, status ("active" or the outcome), return and the smallest separation
    /// so far (tracked for single-env sims only, else NaN).
    fn vessels<'py>(&self, py: Python<'py>, e: usize) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.check_env(e)?;
        let scenario = self.env.scenario(e);
        let mut list = Vec::new();
        for (v, spec) in scenario.vessels.iter().enumerate() {
            let view = self.env.vessel(e, v);
            let d = PyDict::new(py);
            d.set_item("name", &spec.name)?;
            d.set_item("controller", spec.controller.name())?;
            d.set_item("is_agent", spec.controller == Controller::Policy)?;
            d.set_item("x_m", view.x_m)?;
            d.set_item("y_m", view.y_m)?;
            d.set_item("heading_deg", view.heading_deg)?;
            d.set_item("speed_mps", view.speed_mps)?;
            d.set_item("rudder_deg", view.rudder_deg)?;
            d.set_item("yaw_rate_deg_per_s", view.yaw_rate_deg_per_s)?;
            d.set_item(
                "status",
                match view.status {
                    VesselStatus::Active => "active".to_string(),
                    VesselStatus::Done(o) => json_str(&o),
                },
            )?;
            d.set_item("last_reward", view.last_reward)?;
            d.set_item("episode_return", view.episode_return)?;
            let m = self.min_separation_m[e * self.max_vessels + v];
            d.set_item(
                "min_separation_m",
                if self.n_envs == 1 { m } else { f64::NAN },
            )?;
            list.push(d);
        }
        Ok(list)
    }

    /// Vessel `v` of env `e` toward every other vessel present: name, distance, DCPA, TCPA
    /// and the COLREGs class of Rules 13–15 (`no-encounter` without risk of collision).
    fn encounters<'py>(
        &self,
        py: Python<'py>,
        e: usize,
        v: usize,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.check_env(e)?;
        let nv = self.env.n_vessels(e);
        if v >= nv {
            return Err(value_error(format!(
                "vessel {v} out of range ({nv} vessels)"
            )));
        }
        let k = |i: usize| {
            let view = self.env.vessel(e, i);
            Kinematics {
                x_m: view.x_m,
                y_m: view.y_m,
                heading_deg: view.heading_deg,
                speed_mps: view.speed_mps,
            }
        };
        let thresholds = ColregsThresholds::default();
        let own = k(v);
        let scenario = self.env.scenario(e);
        let mut list = Vec::new();
        for o in (0..nv).filter(|&o| o != v) {
            let other = k(o);
            let c = cpa(&own, &other);
            let d = PyDict::new(py);
            d.set_item("name", &scenario.vessels[o].name)?;
            d.set_item(
                "distance_m",
                (other.x_m - own.x_m).hypot(other.y_m - own.y_m),
            )?;
            d.set_item("dcpa_m", c.dcpa_m)?;
            d.set_item("tcpa_s", c.tcpa_s)?;
            d.set_item(
                "colregs_class",
                json_str(&classify_encounter(&own, &other, &thresholds)),
            )?;
            list.push(d);
        }
        Ok(list)
    }

    /// The communication mask `[V, V]` of env `e` within `range_m` (the worker's rule).
    fn comm_mask<'py>(
        &self,
        py: Python<'py>,
        e: usize,
        range_m: f64,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        self.check_env(e)?;
        let v = self.max_vessels;
        let mut mask = vec![0.0f32; v * v];
        sacmrl_rollout::comm_mask_for_env(&self.env, e, range_m, &mut mask);
        Ok(Array2::from_shape_vec((v, v), mask)
            .expect("shape matches")
            .into_pyarray(py))
    }

    /// Env 0's recorded trajectory since its reset, one row per vessel per frame: step, t_s,
    /// vessel, x_m, y_m, heading_deg, speed_mps, rudder_deg, yaw_rate_deg_per_s, reward,
    /// return (the columns of `sacmrl simulate`'s trajectory.csv). Needs `record=True`.
    fn trajectory<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        if !self.record {
            return Err(value_error("the sim was made without record=True"));
        }
        let mut rows = Vec::new();
        for f in &self.frames {
            for (v, view) in f.vessels.iter().enumerate() {
                rows.extend_from_slice(&[
                    f64::from(f.step),
                    f.t_s,
                    v as f64,
                    view.x_m,
                    view.y_m,
                    view.heading_deg,
                    view.speed_mps,
                    view.rudder_deg,
                    view.yaw_rate_deg_per_s,
                    view.last_reward,
                    view.episode_return,
                ]);
            }
        }
        let n = rows.len() / 11;
        Ok(Array2::from_shape_vec((n, 11), rows)
            .expect("shape matches")
            .into_pyarray(py))
    }

    /// Env 0's path diagram so far as RGB pixels `[height, width, 3]` (`sacmrl simulate`'s
    /// path.png). Needs `record=True`.
    #[pyo3(signature = (width_px=800, title=None))]
    fn render_rgb<'py>(
        &self,
        py: Python<'py>,
        width_px: u32,
        title: Option<&str>,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        if !self.record {
            return Err(value_error("the sim was made without record=True"));
        }
        let scenario = self.env.scenario(0);
        let title = title.map_or_else(|| scenario.name.clone(), str::to_owned);
        let (h, w, pixels) =
            crate::render::rgb(scenario, &self.frames, &title, width_px).map_err(value_error)?;
        Ok(Array3::from_shape_vec((h, w, 3), pixels)
            .expect("shape matches")
            .into_pyarray(py))
    }

    /// Chooses the actions of env 0's acting policy vessels with `agent` (its own RNG and
    /// recurrent state), one per slot `[max_vessels]`; others are 2 (amidships).
    fn agent_actions<'py>(
        &self,
        py: Python<'py>,
        mut agent: PyRefMut<'_, crate::policy::Agent>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        if self.n_envs != 1 {
            return Err(value_error("an Agent drives a sim of one env"));
        }
        let mut actions = vec![2u8; self.max_vessels];
        agent.choose(&self.env, &self.out, &mut actions)?;
        let actions: Vec<i64> = actions.into_iter().map(i64::from).collect();
        Ok(PyArray1::from_vec(py, actions))
    }
}

/// JSON of a serialisable value (the env config), or an empty string.
fn json_string<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_value(value)
        .ok()
        .map(|j| j.to_string())
        .unwrap_or_default()
}

/// The names of the observation features for an env config (`env_toml`, else the defaults).
#[pyfunction]
#[pyo3(signature = (env_toml=None))]
pub fn feature_names(env_toml: Option<&str>) -> PyResult<Vec<String>> {
    let env = match env_toml {
        Some(t) => EnvConfig::from_toml_str(t, "<env config>").map_err(value_error)?,
        None => EnvConfig::default(),
    };
    Ok(sacmrl_sim::obs::feature_names(&env.observation))
}
