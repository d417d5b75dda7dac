//! Evaluation: a policy (pure-Rust inference, as the workers run it) or a scripted controller on
//! a fixed set of maps; collision counts, success rate, returns, separations.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use serde::Serialize;

use sacmrl_infer::PolicyWeights;
use sacmrl_rollout::{ActionSelection, PolicyChooser};
use sacmrl_sim::episode::{EpisodeRecord, amidships, run_episode};
use sacmrl_sim::generators;
use sacmrl_sim::{Controller, EnvConfig, Outcome, Scenario};

use crate::TrainError;
use sacmrl_config::TrainConfig;

/// Who steers the `policy` vessels during evaluation.
#[derive(Debug, Clone)]
pub enum EvalController {
    Policy {
        weights: Box<PolicyWeights>,
        comm_range_m: f64,
        selection: ActionSelection,
    },
    Scripted(Controller),
}

impl EvalController {
    pub fn name(&self) -> String {
        match self {
            Self::Policy { weights, .. } => format!("policy v{}", weights.policy_version),
            Self::Scripted(c) => c.name().to_string(),
        }
    }
}

/// A trained policy as `--checkpoint PATH` names it: a run directory, a checkpoint directory or
/// a policy file (`.sacmrlw`). What `sacmrl eval`, `sacmrl simulate` and `sacmrl eval suite`
/// load.
#[derive(Debug, Clone)]
pub struct CheckpointPolicy {
    pub weights: PolicyWeights,
    /// The training config of a run or checkpoint directory; `None` for a bare weights file.
    pub config: Option<TrainConfig>,
}

impl CheckpointPolicy {
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let weights = crate::checkpoint::read_weights(path)?;
        let config = if path.is_file() {
            None
        } else {
            Some(crate::checkpoint::read_config(path)?)
        };
        Ok(Self { weights, config })
    }

    /// The env the policy was trained in (the checkpoint's), or the built-in defaults for a
    /// bare weights file.
    pub fn env(&self) -> EnvConfig {
        self.config
            .as_ref()
            .map(|c| c.env.clone())
            .unwrap_or_default()
    }

    /// The worker's communication range of the run; a bare weights file carries no worker
    /// config, so it gets the documented default.
    pub fn comm_range_m(&self) -> f64 {
        self.config
            .as_ref()
            .map(|c| c.worker.comm_range_m)
            .unwrap_or_else(|| sacmrl_rollout::WorkerConfig::default().comm_range_m)
    }

    pub fn controller(&self, selection: ActionSelection) -> EvalController {
        EvalController::Policy {
            weights: Box::new(self.weights.clone()),
            comm_range_m: self.comm_range_m(),
            selection,
        }
    }
}

/// Checks that `env` gives the observation size the policy was trained for (a different
/// observation config would feed the network the wrong features).
pub fn check_policy_env(weights: &PolicyWeights, env: &EnvConfig) -> Result<(), TrainError> {
    let (expected, given) = (weights.config.obs_dim, env.obs_dim());
    if expected != given {
        return Err(TrainError::Invalid(format!(
            "the policy (v{}) takes {expected} observation features but the env config gives {given}: \
             its [observation] settings differ from the ones the policy was trained with",
            weights.policy_version
        )));
    }
    Ok(())
}

/// The figures of an evaluation. Counts are over policy vessels (vessel-episodes).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    pub controller: String,
    pub maps: usize,
    pub agent_vessels: usize,
    /// Share of maps where every policy vessel reached its goal without collision.
    pub success_rate: f64,
    /// Share of policy vessels that reached their goal.
    pub goal_rate: f64,
    pub vessel_collisions: usize,
    pub obstacle_collisions: usize,
    pub out_of_area: usize,
    pub timeouts: usize,
    /// Maps with at least one collision of a policy vessel (vessel, obstacle or area).
    pub maps_with_collision: usize,
    pub mean_return: f64,
    /// Smallest separation of a policy vessel to any other vessel, over all maps.
    pub min_separation_m: f64,
    /// Mean over maps of the smallest separation of a policy vessel.
    pub mean_min_separation_m: f64,
}

/// `n` maps from a generator ([`generators::eval_maps`]: free dimensions of z drawn uniformly,
/// `fixed_z` held, map k with scenario seed `seed + k`), shared for the episode runners.
pub fn generate_maps(
    generator: &str,
    fixed_z: &BTreeMap<String, f64>,
    n: usize,
    seed: u64,
    env: &EnvConfig,
) -> Result<Vec<Arc<Scenario>>, TrainError> {
    Ok(generators::eval_maps(generator, fixed_z, n, seed, env)?
        .into_iter()
        .map(Arc::new)
        .collect())
}

/// Runs every map once with `controller`; returns the report and the recorded episodes.
pub fn evaluate(
    env: &EnvConfig,
    maps: &[Arc<Scenario>],
    controller: &EvalController,
    seed: u64,
) -> Result<(EvalReport, Vec<EpisodeRecord>), TrainError> {
    if let EvalController::Policy { weights, .. } = controller {
        check_policy_env(weights, env)?;
    }
    let mut records = Vec::with_capacity(maps.len());
    for (k, map) in maps.iter().enumerate() {
        let record = match controller {
            EvalController::Policy {
                weights,
                comm_range_m,
                selection,
            } => {
                let mut chooser = PolicyChooser::new(
                    weights,
                    *selection,
                    *comm_range_m,
                    seed.wrapping_add(k as u64),
                )?;
                run_episode(env, map.clone(), None, &mut chooser)?
            }
            EvalController::Scripted(c) => run_episode(env, map.clone(), Some(*c), &mut amidships)?,
        };
        records.push(record);
    }
    Ok((report(controller.name(), &records), records))
}

fn report(controller: String, records: &[EpisodeRecord]) -> EvalReport {
    let mut r = EvalReport {
        controller,
        maps: records.len(),
        agent_vessels: 0,
        success_rate: 0.0,
        goal_rate: 0.0,
        vessel_collisions: 0,
        obstacle_collisions: 0,
        out_of_area: 0,
        timeouts: 0,
        maps_with_collision: 0,
        mean_return: 0.0,
        min_separation_m: f64::INFINITY,
        mean_min_separation_m: 0.0,
    };
    let (mut successes, mut goals, mut ret_sum) = (0usize, 0usize, 0.0);
    for rec in records {
        let agents: Vec<_> = rec.summary.vessels.iter().filter(|v| v.is_agent).collect();
        if rec.summary.success() {
            successes += 1;
        }
        let mut map_min = f64::INFINITY;
        let mut collided = false;
        for v in &agents {
            r.agent_vessels += 1;
            ret_sum += v.episode_return;
            map_min = map_min.min(v.min_separation_m);
            match v.outcome {
                Outcome::Goal => goals += 1,
                Outcome::VesselCollision => r.vessel_collisions += 1,
                Outcome::ObstacleCollision => r.obstacle_collisions += 1,
                Outcome::OutOfArea => r.out_of_area += 1,
                Outcome::Timeout => r.timeouts += 1,
            }
            collided |= v.outcome.is_collision();
        }
        if collided {
            r.maps_with_collision += 1;
        }
        if map_min.is_finite() {
            r.min_separation_m = r.min_separation_m.min(map_min);
            r.mean_min_separation_m += map_min;
        }
    }
    let n = records.len().max(1) as f64;
    r.success_rate = successes as f64 / n;
    r.goal_rate = goals as f64 / r.agent_vessels.max(1) as f64;
    r.mean_return = ret_sum / r.agent_vessels.max(1) as f64;
    r.mean_min_separation_m /= n;
    r
}
