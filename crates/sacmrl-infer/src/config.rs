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
    /// Heads of the communication attention (multi-head attention, Vaswani et al. 2017):
    /// the queries and keys split into heads of `attention_dim / heads`, the messages into
    /// heads of `thought_dim / heads`, one softmax per head, the heads' contexts concatenated.
    /// Must divide both widths. Default 1 (the method's single head); absent from files
    /// written before it existed.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub attention_heads: usize,
    /// A NoisyNet actor head (Fortunato et al. 2018, factorised Gaussian noise): the policy
    /// head's weights and biases get learned noise scales (`policy_head.weight_sigma`,
    /// `policy_head.bias_sigma`), and a rollout worker's logits add
    /// `((h ⊙ f(ε_in)) · σ_wᵀ + σ_b) ⊙ f(ε_out)` with noise drawn per task and vessel slot
    /// ([`crate::actor_noise`]). Evaluation and deployment run the mean weights. Default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub noisy_actor: bool,
}

fn one() -> usize {
    1
}

fn is_one(n: &usize) -> bool {
    *n == 1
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
    /// With `noisy_actor`: the noise scale of each policy-head weight, `[A, H]`.
    pub const POLICY_HEAD_WEIGHT_SIGMA: &str = "policy_head.weight_sigma";
    /// With `noisy_actor`: the noise scale of each policy-head bias, `[A]`.
    pub const POLICY_HEAD_BIAS_SIGMA: &str = "policy_head.bias_sigma";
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
            attention_heads: 1,
            noisy_actor: false,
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
        let heads = self.attention_heads;
        if heads == 0
            || !self.attention_dim.is_multiple_of(heads)
            || !self.thought_dim.is_multiple_of(heads)
        {
            return Err(InferError::InvalidConfig {
                field: "attention_heads",
                value: heads,
                reason: "must be positive and divide attention_dim and thought_dim",
            });
        }
        Ok(())
    }

    /// Every tensor the network has, with its shape, in PyTorch's layout (`Linear` weights are
    /// `[out, in]`; GRU gate rows are ordered r, z, n).
    pub fn expected_tensors(&self) -> Vec<(&'static str, Vec<usize>)> {
        use tensor_names::*;
        let gates = 3 * self.gru_hidden;
        let mut tensors = vec![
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
        ];
        if self.noisy_actor {
            tensors.push((
                POLICY_HEAD_WEIGHT_SIGMA,
                vec![self.n_actions, self.gru_hidden],
            ));
            tensors.push((POLICY_HEAD_BIAS_SIGMA, vec![self.n_actions]));
        }
        tensors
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
    fn heads_must_divide_both_widths_and_files_without_the_new_fields_read() {
        let base = ModelConfig::with_defaults(4);
        for (heads, ok) in [(1, true), (4, true), (0, false), (3, false), (64, false)] {
            let c = ModelConfig {
                attention_heads: heads,
                ..base.clone()
            };
            assert_eq!(c.validate().is_ok(), ok, "{heads}");
        }
        let old = r#"{"obs_dim":1,"n_actions":5,"encoder_hidden":2,"thought_dim":2,
            "gru_hidden":2,"attention_dim":2}"#;
        let c: ModelConfig = serde_json::from_str(old).unwrap();
        assert_eq!((c.attention_heads, c.noisy_actor), (1, false));
        // The defaults are not written: a file of the method's network is as before.
        assert_eq!(
            serde_json::to_string(&c).unwrap(),
            r#"{"obs_dim":1,"n_actions":5,"encoder_hidden":2,"thought_dim":2,"gru_hidden":2,"attention_dim":2}"#
        );
        let noisy = ModelConfig {
            noisy_actor: true,
            ..base
        };
        assert_eq!(noisy.expected_tensors().len(), 19);
    }

    #[test]
    fn expected_tensor_names_are_unique() {
        let tensors = ModelConfig::with_defaults(3).expected_tensors();
        let names: std::collections::BTreeSet<_> = tensors.iter().map(|(n, _)| *n).collect();
        assert_eq!(names.len(), tensors.len());
        assert_eq!(tensors.len(), 17);
    }
}
