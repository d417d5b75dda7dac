//! The training config: one TOML file with a section per role, resolved once and written next to
//! every run and checkpoint. A config may name a `base` file whose tables it overrides key by
//! key (how the presets in `configs/presets/` are built on `configs/train.toml`).
//!
//! `sacmrl_train` re-exports these types (`sacmrl_train::TrainConfig`) and adds
//! `BuildLearner::build_learner`, the one part that needs libtorch.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use sacmrl_infer::ModelConfig;
use sacmrl_rollout::{ActionSelection, WorkerConfig};
use sacmrl_scheduler::TaskConfig;
use sacmrl_sim::EnvConfig;

use crate::ConfigError;
use crate::learner::LearnerConfig;

/// Network sizes (the observation length comes from the env config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// Default 64.
    #[serde(default = "d64")]
    pub encoder_hidden: usize,
    /// Default 64.
    #[serde(default = "d64")]
    pub thought_dim: usize,
    /// Default 64.
    #[serde(default = "d64")]
    pub gru_hidden: usize,
    /// Default 32.
    #[serde(default = "d32")]
    pub attention_dim: usize,
    /// Heads of the communication attention, dividing `attention_dim` and `thought_dim`.
    /// Default 1 (`ModelConfig::attention_heads`).
    #[serde(default = "d1", skip_serializing_if = "is_one")]
    pub attention_heads: usize,
    /// A NoisyNet actor head (`ModelConfig::noisy_actor`). Default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub noisy_actor: bool,
}

fn d1() -> usize {
    1
}
fn is_one(n: &usize) -> bool {
    *n == 1
}

fn d64() -> usize {
    64
}
fn d32() -> usize {
    32
}

impl Default for ModelSection {
    fn default() -> Self {
        Self {
            encoder_hidden: 64,
            thought_dim: 64,
            gru_hidden: 64,
            attention_dim: 32,
            attention_heads: 1,
            noisy_actor: false,
        }
    }
}

impl ModelSection {
    pub fn model_config(&self, obs_dim: usize) -> ModelConfig {
        ModelConfig {
            obs_dim,
            n_actions: sacmrl_sim::N_ACTIONS,
            encoder_hidden: self.encoder_hidden,
            thought_dim: self.thought_dim,
            gru_hidden: self.gru_hidden,
            attention_dim: self.attention_dim,
            attention_heads: self.attention_heads,
            noisy_actor: self.noisy_actor,
        }
    }
}

/// Length and bookkeeping of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// Learner updates to run. Default 100.
    #[serde(default = "default_updates")]
    pub updates: u64,
    /// Rollout-worker threads; 0 runs the roles in lockstep on one thread (bit-reproducible for
    /// a seed). Default 0.
    #[serde(default)]
    pub workers: usize,
    /// Capacity of the trajectory channel from the workers to the learner, in meta-rollouts.
    /// Default 64.
    #[serde(default = "default_queue_capacity")]
    pub queue_capacity: usize,
    /// Write a checkpoint every this many updates (and always at the end). Default 25.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every_updates: u64,
    /// Start from the policy weights of this run directory, checkpoint directory or policy file
    /// (`sacmrl finetune`, meta-testing) instead of a fresh initialisation: the network only,
    /// with a fresh optimiser, counters and task sampler. Its model and observation must equal
    /// this config's. Relative to the working directory. Default: none (a fresh network). A
    /// resumed run continues from its own checkpoint and does not read it again.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<std::path::PathBuf>,
}

fn default_updates() -> u64 {
    100
}
fn default_queue_capacity() -> usize {
    64
}
fn default_checkpoint_every() -> u64 {
    25
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            updates: default_updates(),
            workers: 0,
            queue_capacity: default_queue_capacity(),
            checkpoint_every_updates: default_checkpoint_every(),
            init_from: None,
        }
    }
}

/// The evaluation that ends a training run (`sacmrl eval` takes the same fields as flags).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSection {
    /// Generator of the evaluation maps. Default: the training generator.
    #[serde(default)]
    pub generator: Option<String>,
    /// Dimensions of z held fixed for evaluation. Default: the training task's.
    #[serde(default)]
    pub fixed_z: Option<std::collections::BTreeMap<String, f64>>,
    /// Number of maps. Default 100.
    #[serde(default = "default_maps")]
    pub maps: usize,
    /// Seed of the evaluation maps; keep it away from training seeds. Default 1_000_000.
    #[serde(default = "default_eval_seed")]
    pub seed: u64,
    /// `sample` (seeded draws from the stochastic policy, the default: it is what was trained)
    /// or `greedy` (the most likely rudder command; can dither and time out).
    #[serde(default = "default_eval_selection")]
    pub action_selection: ActionSelection,
}

fn default_eval_selection() -> ActionSelection {
    ActionSelection::Sample
}

fn default_maps() -> usize {
    100
}
fn default_eval_seed() -> u64 {
    1_000_000
}

impl Default for EvalSection {
    fn default() -> Self {
        Self {
            generator: None,
            fixed_z: None,
            maps: default_maps(),
            seed: default_eval_seed(),
            action_selection: default_eval_selection(),
        }
    }
}

/// The whole training config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// A name for logs and files. Default "sacmrl".
    #[serde(default = "default_name")]
    pub name: String,
    /// Seeds every RNG of the run. Default 1.
    #[serde(default = "default_seed")]
    pub seed: u64,
    #[serde(default)]
    pub run: RunSection,
    #[serde(default)]
    pub env: EnvConfig,
    pub task: TaskConfig,
    /// `sacmrl_tshr::TshrConfig` without `dims` (set from the generator).
    #[serde(default)]
    pub sampler: toml::Table,
    #[serde(default)]
    pub model: ModelSection,
    #[serde(default)]
    pub worker: WorkerConfig,
    #[serde(default)]
    pub learner: LearnerConfig,
    #[serde(default)]
    pub eval: EvalSection,
}

fn default_name() -> String {
    "sacmrl".into()
}
fn default_seed() -> u64 {
    1
}

/// Merges `over` into `base`: tables recursively, everything else replaced. A table with a
/// `kind` key (a tagged choice such as `learner.outer`) replaces the base's table whole, so that
/// switching the kind does not inherit the old kind's fields.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) if !o.contains_key("kind") => {
                merge(b, o)
            }
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

fn load_table(path: &Path, depth: usize) -> Result<toml::Table, ConfigError> {
    if depth > 8 {
        return Err(ConfigError::Config {
            path: path.display().to_string(),
            message: "`base` chain deeper than 8".into(),
        });
    }
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Config {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    if let Some(base) = table.remove("base") {
        let toml::Value::String(rel) = base else {
            return Err(ConfigError::Config {
                path: path.display().to_string(),
                message: "`base` must be a path string".into(),
            });
        };
        let base_path: PathBuf = path.parent().unwrap_or(Path::new(".")).join(rel);
        let mut merged = load_table(&base_path, depth + 1)?;
        merge(&mut merged, table);
        return Ok(merged);
    }
    Ok(table)
}

impl TrainConfig {
    /// Loads a config file (following `base`), fills defaults and validates.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let table = load_table(path, 0)?;
        Self::from_table(table, &path.display().to_string())
    }

    /// Parses a config text without `base`.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self, ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Config {
            path: source_name.into(),
            message: e.to_string(),
        })?;
        if table.contains_key("base") {
            return Err(ConfigError::Config {
                path: source_name.into(),
                message: "`base` needs a file path: use TrainConfig::load".into(),
            });
        }
        Self::from_table(table, source_name)
    }

    fn from_table(table: toml::Table, source_name: &str) -> Result<Self, ConfigError> {
        // Re-serialise so that errors of the merged table still name keys (and lines of the
        // merged text, which equal the file's for configs without `base`).
        let text = toml::to_string(&table).map_err(|e| ConfigError::Config {
            path: source_name.into(),
            message: e.to_string(),
        })?;
        let mut config: TrainConfig = toml::from_str(&text).map_err(|e| ConfigError::Config {
            path: source_name.into(),
            message: e.to_string(),
        })?;
        config.env = config.env.resolved();
        config.validate().map_err(|e| ConfigError::Config {
            path: source_name.into(),
            message: e.to_string(),
        })?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        self.env.validate()?;
        self.learner.validate()?;
        if self.run.updates == 0 {
            return Err(ConfigError::Invalid("run.updates must be ≥ 1".into()));
        }
        if self.run.checkpoint_every_updates == 0 {
            return Err(ConfigError::Invalid(
                "run.checkpoint_every_updates must be ≥ 1".into(),
            ));
        }
        if self.run.queue_capacity == 0 {
            return Err(ConfigError::Invalid(
                "run.queue_capacity must be ≥ 1".into(),
            ));
        }
        if self.eval.maps == 0 {
            return Err(ConfigError::Invalid("eval.maps must be ≥ 1".into()));
        }
        if !self.learner.critic.is_shared() && self.worker.comm_range_m > 0.0 {
            return Err(ConfigError::Invalid(format!(
                "learner.critic = centralised needs worker.comm_range_m = 0 (it is {}): MAPPO's \
                 actors do not communicate, and the communication gate learns from the shared \
                 value head, which this critic leaves untrained",
                self.worker.comm_range_m
            )));
        }
        self.model
            .model_config(self.env.obs_dim())
            .validate()
            .map_err(|e| ConfigError::Invalid(e.to_string()))?;
        Ok(())
    }

    pub fn model_config(&self) -> ModelConfig {
        self.model.model_config(self.env.obs_dim())
    }

    /// The scheduler role of this config.
    pub fn build_scheduler(&self) -> Result<sacmrl_scheduler::Scheduler, ConfigError> {
        Ok(sacmrl_scheduler::Scheduler::new(
            self.task.clone(),
            &self.sampler,
            self.env.clone(),
            self.seed,
        )?)
    }

    /// The resolved config as TOML (written next to runs and checkpoints).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("a train config always serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objectives::OuterCombination;

    const MINIMAL: &str = "[task]\ngenerator = \"water-area-a\"\n";

    #[test]
    fn a_minimal_config_fills_defaults_and_round_trips() {
        let config = TrainConfig::from_toml_str(MINIMAL, "minimal.toml").unwrap();
        assert_eq!(config.name, "sacmrl");
        assert_eq!(config.seed, 1);
        assert_eq!(config.run, RunSection::default());
        assert_eq!(config.model, ModelSection::default());
        assert_eq!(config.learner, LearnerConfig::default());
        assert_eq!(config.eval, EvalSection::default());
        assert_eq!(config.model_config().obs_dim, config.env.obs_dim());
        let again = TrainConfig::from_toml_str(&config.to_toml_string(), "again.toml").unwrap();
        assert_eq!(again, config);
        config.build_scheduler().unwrap();
    }

    #[test]
    fn errors_name_the_source_and_the_problem() {
        let err = TrainConfig::from_toml_str(&format!("{MINIMAL}[run]\nupdates = 0\n"), "x.toml")
            .unwrap_err();
        assert!(matches!(&err, ConfigError::Config { path, .. } if path == "x.toml"));
        assert_eq!(
            err.to_string(),
            "config `x.toml`: invalid config: run.updates must be ≥ 1"
        );
        let err = TrainConfig::from_toml_str(&format!("{MINIMAL}[learner]\ngamma = 2.0\n"), "g")
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "config `g`: learner config field `gamma` = 2: must be in [0, 1]"
        );
        let err = TrainConfig::from_toml_str(&format!("base = \"a.toml\"\n{MINIMAL}"), "b")
            .unwrap_err()
            .to_string();
        assert!(err.contains("use TrainConfig::load"), "{err}");
        let err = TrainConfig::load(Path::new("/nonexistent/train.toml")).unwrap_err();
        assert!(matches!(err, ConfigError::Io { .. }), "{err}");
    }

    #[test]
    fn base_merges_tables_key_by_key_and_tagged_tables_whole() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("base.toml"),
            format!(
                "name = \"base\"\n{MINIMAL}[run]\nupdates = 7\nworkers = 2\n\
                 [learner]\nouter = {{ kind = \"sum\", sgmra_coef = 0.5 }}\n"
            ),
        )
        .unwrap();
        std::fs::create_dir(dir.path().join("presets")).unwrap();
        let preset = dir.path().join("presets/p.toml");
        std::fs::write(
            &preset,
            "base = \"../base.toml\"\n[run]\nupdates = 9\n\
             [learner]\nouter = { kind = \"inner_only\" }\n",
        )
        .unwrap();
        let config = TrainConfig::load(&preset).unwrap();
        assert_eq!(config.name, "base");
        assert_eq!(config.run.updates, 9);
        assert_eq!(config.run.workers, 2);
        assert_eq!(config.learner.outer, OuterCombination::InnerOnly);

        let looped = dir.path().join("loop.toml");
        std::fs::write(&looped, "base = \"loop.toml\"\n").unwrap();
        let err = TrainConfig::load(&looped).unwrap_err().to_string();
        assert!(err.contains("deeper than 8"), "{err}");
    }
}
