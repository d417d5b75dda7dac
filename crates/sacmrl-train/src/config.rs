//! What a training config needs tch for: building the learner. The config itself, its `base`
//! merging and its validation are `sacmrl_config::TrainConfig` (no libtorch, so the scheduler
//! service loads it too); that is its one import path.

use sacmrl_config::TrainConfig;
pub use sacmrl_config::{ConfigError, LearnerConfig};

use crate::TrainError;

/// A fresh learner (the untrained policy) of a config.
pub trait BuildLearner {
    fn build_learner(&self) -> Result<sacmrl_learner::learner::Learner, TrainError>;
}

impl BuildLearner for TrainConfig {
    fn build_learner(&self) -> Result<sacmrl_learner::learner::Learner, TrainError> {
        Ok(sacmrl_learner::learner::Learner::new(
            self.model_config(),
            self.learner.clone(),
            self.seed,
        )?)
    }
}
