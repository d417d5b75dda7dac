//! The training config. The data, its `base` merging and its validation live in `sacmrl-config`
//! (which links no libtorch, so the scheduler service can load it) and are re-exported here;
//! this module adds what needs tch: building the learner.

pub use sacmrl_config::train::{EvalSection, ModelSection, RunSection, TrainConfig};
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
