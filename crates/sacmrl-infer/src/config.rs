//! The policy network's architecture hyperparameters, shared by the tch model and this crate.

use serde::{Deserialize, Serialize};

use crate::InferError;

/// Architecture of the SACMRL policy network (the layers: `Policy::forward_step`).
///
/// The learner builds its tch model from this, the weight file carries it in its header, and
/// [`crate::Policy`] checks every tensor shape against it, so a worker can never run weights with
/// a network they were not trained for.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Length of one vessel's observation vector (the simulator's layout).
    pub obs_dim: usize,
    /// Number of discrete actions; 5 rudder commands in the paper.
    pub n_actions: usize,
    /// Width of the encoder's hidden layer; default 64.
    pub encoder_hidden: usize,
    /// Width of a vessel's "thought" (encoder output, the message shared by communication);
    /// default 64.
    pub thought_dim: usize,
    /// Width of the GRU state; default 64.
    pub gru_hidden: usize,
    /// Width of the attention queries and keys; default 32.
    pub attention_dim: usize,
}

/// Tensor names of the exported weights. They are the tch model's parameter names relative to
/// the path the model was built on, so a checkpoint, the wire format and the tch variable store
/// all speak of the same things.
pub mod tensor_names {
    pub const ENCODER_FC1_WEIGHT: &str = "encoder.fc1.weight";
    pub const ENCODER_FC1_BIAS: &str = "encoder.fc1.bias";
    pub const ENCODER_FC2_WEIGHT: &str = "encoder.fc2.weight";
    pub const ENCODER_FC2_BIAS: &str = "encoder.fc2.bias";
    pub const GATE_WEIGHT: &str = "gate.weight";
    pub const GATE_BIAS: &str = "gate.bias";
    pub const ATTENTION_QUERY_WEIGHT: &str = "attention.query.weight";
    pub const ATTENTION_KEY_WEIGHT: &str = "attention.key.weight";
    pub const ATTENTION_VALUE_WEIGHT: &str = "attention.value.weight";
    pub const GRU_WEIGHT_IH: &str = "gru.weight_ih";
    pub const GRU_WEIGHT_HH: &str = "gru.weight_hh";
    pub const GRU_BIAS_IH: &str = "gru.bias_ih";
    pub const GRU_BIAS_HH: &str = "gru.bias_hh";
    pub const POLICY_HEAD_WEIGHT: &str = "policy_head.weight";
    pub const POLICY_HEAD_BIAS: &str = "policy_head.bias";
    pub const VALUE_HEAD_WEIGHT: &str = "value_head.weight";
    pub const VALUE_HEAD_BIAS: &str = "value_head.bias";
}

impl ModelConfig {
    /// The paper-sized network for a given observation length: 5 actions, 64-wide encoder,
    /// thought and GRU, 32-wide attention.
    pub fn with_defaults(obs_dim: usize) -> Self {
        Self {
            obs_dim,
            n_actions: 5,
            encoder_hidden: 64,
            thought_dim: 64,
            gru_hidden: 64,
            attention_dim: 32,
        }
    }

    /// Width of the encoder input: observation, one-hot previous action, previous reward and
    /// previous done flag (the RL² inputs).
    pub fn encoder_input_dim(&self) -> usize {
        self.obs_dim + self.n_actions + 2
    }

    /// Checks that every width is positive.
    pub fn validate(&self) -> Result<(), InferError> {
        let fields = [
            ("obs_dim", self.obs_dim),
            ("n_actions", self.n_actions),
            ("encoder_hidden", self.encoder_hidden),
            ("thought_dim", self.thought_dim),
            ("gru_hidden", self.gru_hidden),
            ("attention_dim", self.attention_dim),
        ];
        for (field, value) in fields {
            if value == 0 {
                return Err(InferError::InvalidConfig {
                    field,
                    value,
                    reason: "must be positive",
                });
            }
        }
        Ok(())
    }

    /// Every tensor the network has, with its shape, in PyTorch's layout (`Linear` weights are
    /// `[out, in]`; GRU gate rows are ordered r, z, n).
    pub fn expected_tensors(&self) -> Vec<(&'static str, Vec<usize>)> {
        use tensor_names::*;
        let gates = 3 * self.gru_hidden;
        vec![
            (
                ENCODER_FC1_WEIGHT,
                vec![self.encoder_hidden, self.encoder_input_dim()],
            ),
            (ENCODER_FC1_BIAS, vec![self.encoder_hidden]),
            (
                ENCODER_FC2_WEIGHT,
                vec![self.thought_dim, self.encoder_hidden],
            ),
            (ENCODER_FC2_BIAS, vec![self.thought_dim]),
            (GATE_WEIGHT, vec![1, self.thought_dim]),
            (GATE_BIAS, vec![1]),
            (
                ATTENTION_QUERY_WEIGHT,
                vec![self.attention_dim, self.thought_dim],
            ),
            (
                ATTENTION_KEY_WEIGHT,
                vec![self.attention_dim, self.thought_dim],
            ),
            (
                ATTENTION_VALUE_WEIGHT,
                vec![self.thought_dim, self.thought_dim],
            ),
            (GRU_WEIGHT_IH, vec![gates, self.thought_dim]),
            (GRU_WEIGHT_HH, vec![gates, self.gru_hidden]),
            (GRU_BIAS_IH, vec![gates]),
            (GRU_BIAS_HH, vec![gates]),
            (POLICY_HEAD_WEIGHT, vec![self.n_actions, self.gru_hidden]),
            (POLICY_HEAD_BIAS, vec![self.n_actions]),
            (VALUE_HEAD_WEIGHT, vec![1, self.gru_hidden]),
            (VALUE_HEAD_BIAS, vec![1]),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoder_input_counts_rl2_inputs() {
        let config = ModelConfig::with_defaults(52);
        // 52 observation values + 5 one-hot action + reward + done.
        assert_eq!(config.encoder_input_dim(), 59);
    }

    #[test]
    fn zero_width_is_rejected_by_name() {
        let config = ModelConfig {
            attention_dim: 0,
            ..ModelConfig::with_defaults(4)
        };
        let message = config.validate().unwrap_err().to_string();
        assert!(message.contains("attention_dim"), "{message}");
    }

    #[test]
    fn unknown_config_field_is_rejected() {
        let json = r#"{"obs_dim":1,"n_actions":5,"encoder_hidden":2,"thought_dim":2,
            "gru_hidden":2,"attention_dim":2,"dropout":0.1}"#;
        let error = serde_json::from_str::<ModelConfig>(json).unwrap_err();
        assert!(error.to_string().contains("dropout"), "{error}");
    }

    #[test]
    fn expected_tensor_names_are_unique() {
        let tensors = ModelConfig::with_defaults(3).expected_tensors();
        let names: std::collections::BTreeSet<_> = tensors.iter().map(|(n, _)| *n).collect();
        assert_eq!(names.len(), tensors.len());
        assert_eq!(tensors.len(), 17);
    }
}
