//! The SACMRL policy network in tch: per-vessel encoder, ATOC initiation gate, attention
//! communication, GRU core (RL² inputs), categorical actor head and critic head.
//!
//! `sacmrl_infer::Policy` runs the same network in pure Rust for the rollout workers; the
//! tensor names, shapes and every step of the forward pass are shared with it, and
//! `tests/parity.rs` holds the two to 1e-5.
//!
//! Shapes: B environments, V vessel slots each, S time steps, A = `n_actions`,
//! T = `thought_dim`, H = `gru_hidden`.
//!
//! The forward pass computes every slot; which slots hold learning vessels (`agent_mask`) is
//! not an input of the network but of the losses ([`gate_classifier_loss`] and the learner's).
//! Non-agent and absent slots still produce outputs, which callers ignore; keep their inputs
//! finite (zeros) so they cannot poison a batch with NaN.
//!
//! Deviations from ATOC, and why:
//! - ATOC is DDPG with continuous actions; here the actor is a categorical head over the five
//!   rudder commands, as the discrete action set and Eq. 10's ∇log π require.
//! - ATOC's gate is evaluated every few steps and fixes communication groups in between; here
//!   it is evaluated every step (groups then need no state beyond the GRU's).
//! - ATOC labels the gate with ΔQ = Q(with communication) − Q(without) for the DDPG critic.
//!   This critic is a state value, so ΔQ becomes ΔV: the value head after the GRU fed
//!   `e + c` (communication forced on) minus the value head after the GRU fed `e` alone, at the
//!   same recurrent state. Forcing communication on in the label matters: with the gated value
//!   instead, a vessel whose gate is off would always see ΔV = 0, be labelled "off" and never
//!   learn to communicate.

use sacmrl_infer::{InferError, PolicyWeights, WeightTensor, tensor_names};
use tch::nn;
use tch::{Device, Kind, Reduction, Tensor};

pub use sacmrl_infer::ModelConfig;

/// Optimiser parameter group of the encoder, attention and GRU (`lr_policy` in Table 1).
pub const PARAM_GROUP_SHARED: usize = 0;
/// Optimiser parameter group of the actor head (`actor_lr`).
pub const PARAM_GROUP_ACTOR: usize = 1;
/// Optimiser parameter group of the critic head (`critic_lr`).
pub const PARAM_GROUP_CRITIC: usize = 2;
/// Optimiser parameter group of the initiation gate (`classifier_lr`).
pub const PARAM_GROUP_GATE: usize = 3;

/// Masked attention scores: finite, so that a row with no neighbour gives a uniform softmax
/// (then zeroed by the mask) instead of NaN, and small enough that `exp` of it is exactly 0.
const MASKED_SCORE: f64 = -1e9;

/// Errors of building, running, importing and exporting the policy network.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("invalid policy weights or config: {source}")]
    Weights {
        #[from]
        source: InferError,
    },
    #[error("weights were exported for config {found:?}, this model has {expected:?}")]
    ConfigMismatch {
        expected: Box<ModelConfig>,
        found: Box<ModelConfig>,
    },
    #[error("input `{input}` has shape {found:?}, expected {expected}")]
    InputShape {
        input: &'static str,
        expected: String,
        found: Vec<i64>,
    },
    #[error("input `{input}` has kind {found:?}, expected {expected:?}")]
    InputKind {
        input: &'static str,
        expected: Kind,
        found: Kind,
    },
    #[error("tensor `{name}` could not be copied: {source}")]
    Tensor {
        name: &'static str,
        #[source]
        source: tch::TchError,
    },
}

/// Inputs of one time step. Tensors may live on any device; they are moved to the model's.
#[derive(Debug)]
pub struct StepInputs {
    /// `[B, V, obs_dim]` f32.
    pub obs: Tensor,
    /// `[B, V]` i64: the previous action, -1 for none (all-zero one-hot).
    pub prev_action: Tensor,
    /// `[B, V]` f32: the previous reward.
    pub prev_reward: Tensor,
    /// `[B, V]` f32: 1 if the previous step ended an episode of the meta-rollout.
    pub prev_done: Tensor,
    /// `[B, V, V]` f32: `> 0.5` where vessel i may read vessel j's thought (in range, present,
    /// `j ≠ i`; the caller decides).
    pub comm_mask: Tensor,
}

/// Inputs of S consecutive time steps: [`StepInputs`] with a leading `[S]`.
#[derive(Debug)]
pub struct SequenceInputs {
    /// `[S, B, V, obs_dim]` f32.
    pub obs: Tensor,
    /// `[S, B, V]` i64.
    pub prev_action: Tensor,
    /// `[S, B, V]` f32.
    pub prev_reward: Tensor,
    /// `[S, B, V]` f32.
    pub prev_done: Tensor,
    /// `[S, B, V, V]` f32.
    pub comm_mask: Tensor,
}

impl SequenceInputs {
    /// Number of time steps S.
    pub fn len(&self) -> i64 {
        self.obs.size().first().copied().unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The inputs of step `t` (views, no copies).
    pub fn step(&self, t: i64) -> StepInputs {
        StepInputs {
            obs: self.obs.select(0, t),
            prev_action: self.prev_action.select(0, t),
            prev_reward: self.prev_reward.select(0, t),
            prev_done: self.prev_done.select(0, t),
            comm_mask: self.comm_mask.select(0, t),
        }
    }
}

/// Outputs of one time step. Every slot is computed; losses mask out non-agent slots.
#[derive(Debug)]
pub struct StepOutput {
    /// `[B, V, A]` action logits.
    pub logits: Tensor,
    /// `[B, V]` critic value after the gated communication (the critic's prediction).
    pub value: Tensor,
    /// `[B, V]` value with communication forced on (`u = e + c`), no gradient: gate label.
    pub value_comm: Tensor,
    /// `[B, V]` value without communication (`u = e`), no gradient: gate label.
    pub value_nocomm: Tensor,
    /// `[B, V]` initiation-gate probability; gradient reaches the gate only.
    pub gate_prob: Tensor,
    /// `[B, V]` f32 hard gate decision, `gate_prob > 0.5`; no gradient.
    pub gate_on: Tensor,
    /// `[B, V, H]` recurrent state after the step.
    pub h_next: Tensor,
}

/// Outputs of S steps, each field [`StepOutput`]'s with a leading `[S]`.
#[derive(Debug)]
pub struct SequenceOutput {
    /// `[S, B, V, A]`
    pub logits: Tensor,
    /// `[S, B, V]`
    pub value: Tensor,
    /// `[S, B, V]`
    pub value_comm: Tensor,
    /// `[S, B, V]`
    pub value_nocomm: Tensor,
    /// `[S, B, V]`
    pub gate_prob: Tensor,
    /// `[S, B, V]`
    pub gate_on: Tensor,
    /// `[S, B, V, H]` the state after each step.
    pub hidden: Tensor,
    /// `[B, V, H]` the state after the last step: the next chunk's `h0`.
    pub h_last: Tensor,
}

/// The policy network. Parameters live in the `nn::Path` it was built on, under the names of
/// [`sacmrl_infer::tensor_names`] relative to that path, in the `PARAM_GROUP_*` optimiser groups.
#[derive(Debug)]
pub struct PolicyNet {
    config: ModelConfig,
    device: Device,
    encoder_fc1: nn::Linear,
    encoder_fc2: nn::Linear,
    gate: nn::Linear,
    query: nn::Linear,
    key: nn::Linear,
    value: nn::Linear,
    gru_weight_ih: Tensor,
    gru_weight_hh: Tensor,
    gru_bias_ih: Tensor,
    gru_bias_hh: Tensor,
    policy_head: nn::Linear,
    value_head: nn::Linear,
    /// With `noisy_actor`: NoisyNet's noise scales of the policy head (weight `[A, H]`, bias
    /// `[A]`), in the actor's parameter group.
    policy_head_sigma: Option<(Tensor, Tensor)>,
}

/// NoisyNet's noise of every acting entry of a [`PolicyNet::forward_acting`] call: f(ε_in)
/// `[N, H]` and f(ε_out) `[N, A]` (`sacmrl_infer::actor_noise` of each entry's task and slot).
#[derive(Debug)]
pub struct ActingNoise {
    pub input: Tensor,
    pub output: Tensor,
}

/// Fortunato et al.'s σ₀ for factorised noise: every σ starts at σ₀ / √fan_in.
const NOISY_SIGMA0: f64 = 0.5;

impl PolicyNet {
    /// Creates the parameters under `path`.
    ///
    /// Initialisation: tch's defaults for `Linear` (Kaiming-uniform weights, uniform ±1/√fan_in
    /// biases); PyTorch's for the GRU (uniform ±1/√H); the actor head's weights are scaled down
    /// 100× and its biases are zero so the first policy is close to uniform over the rudder
    /// commands (the usual choice for on-policy actor-critics).
    pub fn new(path: &nn::Path, config: ModelConfig) -> Result<Self, ModelError> {
        config.validate()?;
        let dim = |n: usize| n as i64;
        let shared = path.set_group(PARAM_GROUP_SHARED);
        let encoder = shared.sub("encoder");
        let attention = shared.sub("attention");
        let gru = shared.sub("gru");
        let no_bias = nn::LinearConfig {
            bias: false,
            ..Default::default()
        };
        let thought = dim(config.thought_dim);
        let hidden = dim(config.gru_hidden);
        let gru_bound = 1.0 / (config.gru_hidden as f64).sqrt();
        let gru_init = nn::Init::Uniform {
            lo: -gru_bound,
            up: gru_bound,
        };
        let actor_bound = 0.01 / (config.gru_hidden as f64).sqrt();
        let actor_config = nn::LinearConfig {
            ws_init: nn::Init::Uniform {
                lo: -actor_bound,
                up: actor_bound,
            },
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        };
        Ok(Self {
            device: path.device(),
            encoder_fc1: nn::linear(
                encoder.sub("fc1"),
                dim(config.encoder_input_dim()),
                dim(config.encoder_hidden),
                Default::default(),
            ),
            encoder_fc2: nn::linear(
                encoder.sub("fc2"),
                dim(config.encoder_hidden),
                thought,
                Default::default(),
            ),
            gate: nn::linear(
                path.set_group(PARAM_GROUP_GATE).sub("gate"),
                thought,
                1,
                Default::default(),
            ),
            query: nn::linear(
                attention.sub("query"),
                thought,
                dim(config.attention_dim),
                no_bias,
            ),
            key: nn::linear(
                attention.sub("key"),
                thought,
                dim(config.attention_dim),
                no_bias,
            ),
            value: nn::linear(attention.sub("value"), thought, thought, no_bias),
            gru_weight_ih: gru.var("weight_ih", &[3 * hidden, thought], gru_init),
            gru_weight_hh: gru.var("weight_hh", &[3 * hidden, hidden], gru_init),
            gru_bias_ih: gru.var("bias_ih", &[3 * hidden], gru_init),
            gru_bias_hh: gru.var("bias_hh", &[3 * hidden], gru_init),
            policy_head: nn::linear(
                path.set_group(PARAM_GROUP_ACTOR).sub("policy_head"),
                hidden,
                dim(config.n_actions),
                actor_config,
            ),
            value_head: nn::linear(
                path.set_group(PARAM_GROUP_CRITIC).sub("value_head"),
                hidden,
                1,
                Default::default(),
            ),
            policy_head_sigma: config.noisy_actor.then(|| {
                let head = path.set_group(PARAM_GROUP_ACTOR).sub("policy_head");
                let sigma = nn::Init::Const(NOISY_SIGMA0 / (config.gru_hidden as f64).sqrt());
                let actions = dim(config.n_actions);
                (
                    head.var("weight_sigma", &[actions, hidden], sigma),
                    head.var("bias_sigma", &[actions], sigma),
                )
            }),
            config,
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    pub fn device(&self) -> Device {
        self.device
    }

    /// `[B, V, H]` zeros on the model's device: the state at the start of a meta-rollout.
    pub fn initial_hidden(&self, n_envs: i64, n_vessels: i64) -> Tensor {
        Tensor::zeros(
            [n_envs, n_vessels, self.config.gru_hidden as i64],
            (Kind::Float, self.device),
        )
    }

    /// Every parameter with its exported name, in [`ModelConfig::expected_tensors`] order.
    pub fn named_parameters(&self) -> Vec<(&'static str, Tensor)> {
        use tensor_names::*;
        let bias = |linear: &nn::Linear| {
            linear
                .bs
                .as_ref()
                .expect("every biased layer was built with a bias")
                .shallow_clone()
        };
        let mut parameters = vec![
            (ENCODER_FC1_WEIGHT, self.encoder_fc1.ws.shallow_clone()),
            (ENCODER_FC1_BIAS, bias(&self.encoder_fc1)),
            (ENCODER_FC2_WEIGHT, self.encoder_fc2.ws.shallow_clone()),
            (ENCODER_FC2_BIAS, bias(&self.encoder_fc2)),
            (GATE_WEIGHT, self.gate.ws.shallow_clone()),
            (GATE_BIAS, bias(&self.gate)),
            (ATTENTION_QUERY_WEIGHT, self.query.ws.shallow_clone()),
            (ATTENTION_KEY_WEIGHT, self.key.ws.shallow_clone()),
            (ATTENTION_VALUE_WEIGHT, self.value.ws.shallow_clone()),
            (GRU_WEIGHT_IH, self.gru_weight_ih.shallow_clone()),
            (GRU_WEIGHT_HH, self.gru_weight_hh.shallow_clone()),
            (GRU_BIAS_IH, self.gru_bias_ih.shallow_clone()),
            (GRU_BIAS_HH, self.gru_bias_hh.shallow_clone()),
            (POLICY_HEAD_WEIGHT, self.policy_head.ws.shallow_clone()),
            (POLICY_HEAD_BIAS, bias(&self.policy_head)),
            (VALUE_HEAD_WEIGHT, self.value_head.ws.shallow_clone()),
            (VALUE_HEAD_BIAS, bias(&self.value_head)),
        ];
        if let Some((weight, bias)) = &self.policy_head_sigma {
            parameters.push((POLICY_HEAD_WEIGHT_SIGMA, weight.shallow_clone()));
            parameters.push((POLICY_HEAD_BIAS_SIGMA, bias.shallow_clone()));
        }
        parameters
    }

    /// The initiation gate's parameters (weight `[1, T]`, bias `[1]`), trained by
    /// [`gate_classifier_loss`] alone, at `classifier_lr`.
    pub fn gate_variables(&self) -> Vec<Tensor> {
        self.named_parameters()
            .into_iter()
            .filter(|(name, _)| is_gate(name))
            .map(|(_, tensor)| tensor)
            .collect()
    }

    /// Every parameter except the gate's: what the actor-critic losses train.
    pub fn non_gate_variables(&self) -> Vec<Tensor> {
        self.named_parameters()
            .into_iter()
            .filter(|(name, _)| !is_gate(name))
            .map(|(_, tensor)| tensor)
            .collect()
    }

    /// A CPU snapshot of the parameters for `sacmrl-infer`, stamped with `policy_version`.
    pub fn export_weights(&self, policy_version: u64) -> Result<PolicyWeights, ModelError> {
        let mut tensors = std::collections::BTreeMap::new();
        for (name, tensor) in self.named_parameters() {
            let shape: Vec<usize> = tensor.size().iter().map(|&d| d as usize).collect();
            let flat = tensor
                .detach()
                .to_device(Device::Cpu)
                .to_kind(Kind::Float)
                .contiguous()
                .view([-1]);
            let data = Vec::<f32>::try_from(&flat)
                .map_err(|source| ModelError::Tensor { name, source })?;
            tensors.insert(name.to_owned(), WeightTensor::new(name, shape, data)?);
        }
        Ok(PolicyWeights::new(
            policy_version,
            self.config.clone(),
            tensors,
        )?)
    }

    /// Overwrites the parameters with `weights` (a checkpoint, or weights edited by a test).
    /// Nothing is changed unless the config matches and every tensor validates.
    pub fn load_weights(&mut self, weights: &PolicyWeights) -> Result<(), ModelError> {
        weights.validate()?;
        if weights.config != self.config {
            return Err(ModelError::ConfigMismatch {
                expected: Box::new(self.config.clone()),
                found: Box::new(weights.config.clone()),
            });
        }
        tch::no_grad(|| {
            for (name, mut parameter) in self.named_parameters() {
                // validate() proved every expected tensor is present with this shape.
                let source = &weights.tensors[name];
                let shape: Vec<i64> = source.shape.iter().map(|&d| d as i64).collect();
                let value = Tensor::from_slice(&source.data)
                    .reshape(shape)
                    .to_kind(parameter.kind())
                    .to_device(self.device);
                parameter
                    .f_copy_(&value)
                    .map_err(|source| ModelError::Tensor { name, source })?;
            }
            Ok(())
        })
    }

    /// One time step for all `B·V` slots; `h` is `[B, V, H]`.
    pub fn forward_step(&self, inputs: &StepInputs, h: &Tensor) -> Result<StepOutput, ModelError> {
        let (n_envs, n_vessels) = self.check_step_inputs(inputs, h)?;
        let device = self.device;
        let obs = inputs.obs.to_device(device);
        let prev_action = inputs.prev_action.to_device(device);
        let prev_reward = inputs.prev_reward.to_device(device);
        let prev_done = inputs.prev_done.to_device(device);
        let comm_mask = inputs.comm_mask.to_device(device);
        let h = h.to_device(device);

        let thought = self.thought(&obs, &prev_action, &prev_reward, &prev_done); // [B, V, T]
        let (gate_prob, gate_on) = self.gate(&thought); // [B, V] each

        let context = self.attention_context(&thought, &comm_mask); // [B, V, T]
        let integrated = &thought + gate_on.unsqueeze(-1) * &context; // [B, V, T]
        let h_next = self.gru_cell(&integrated, &h, n_envs, n_vessels); // [B, V, H]
        let logits = h_next.apply(&self.policy_head); // [B, V, A]
        let value = h_next.apply(&self.value_head).squeeze_dim(-1); // [B, V]

        let (value_comm, value_nocomm) = tch::no_grad(|| {
            let forced = self.gru_cell(&(&thought + &context), &h, n_envs, n_vessels);
            let alone = self.gru_cell(&thought, &h, n_envs, n_vessels);
            (
                forced.apply(&self.value_head).squeeze_dim(-1),
                alone.apply(&self.value_head).squeeze_dim(-1),
            )
        });

        Ok(StepOutput {
            logits,
            value,
            value_comm,
            value_nocomm,
            gate_prob,
            gate_on,
            h_next,
        })
    }

    /// S chained steps from `h0` (`[B, V, H]`), for truncated BPTT over a chunk of S steps:
    /// the gradient flows through the whole chunk and into `h0` if `h0` requires it. The state
    /// carries through episode boundaries (the `prev_done` input tells the network); the caller
    /// resets it only at a meta-rollout start.
    pub fn forward_sequence(
        &self,
        inputs: &SequenceInputs,
        h0: &Tensor,
    ) -> Result<SequenceOutput, ModelError> {
        let n_steps = inputs.len();
        if n_steps == 0 || inputs.obs.dim() != 4 {
            return Err(ModelError::InputShape {
                input: "obs",
                expected: "[S, B, V, obs_dim] with S > 0".to_owned(),
                found: inputs.obs.size(),
            });
        }
        for (input, tensor, dims) in [
            ("prev_action", &inputs.prev_action, 3),
            ("prev_reward", &inputs.prev_reward, 3),
            ("prev_done", &inputs.prev_done, 3),
            ("comm_mask", &inputs.comm_mask, 4),
        ] {
            if tensor.dim() != dims || tensor.size()[0] != n_steps {
                return Err(ModelError::InputShape {
                    input,
                    expected: format!("{dims} dimensions with S = {n_steps} first"),
                    found: tensor.size(),
                });
            }
        }
        let mut h = h0.shallow_clone();
        let mut steps = Vec::with_capacity(n_steps as usize);
        for t in 0..n_steps {
            let out = self.forward_step(&inputs.step(t), &h)?;
            h = out.h_next.shallow_clone();
            steps.push(out);
        }
        let stack = |field: fn(&StepOutput) -> &Tensor| {
            Tensor::stack(&steps.iter().map(field).collect::<Vec<_>>(), 0)
        };
        Ok(SequenceOutput {
            logits: stack(|o| &o.logits),
            value: stack(|o| &o.value),
            value_comm: stack(|o| &o.value_comm),
            value_nocomm: stack(|o| &o.value_nocomm),
            gate_prob: stack(|o| &o.gate_prob),
            gate_on: stack(|o| &o.gate_on),
            hidden: stack(|o| &o.h_next),
            h_last: h,
        })
    }

    /// The learner's unroll of S steps, computing only what its losses read: the recurrence
    /// runs on the `plan`'s rows (slots that act at least once in their chunk), and the heads
    /// and gate labels only at its acting entries. Equal, within float rounding, to
    /// [`PolicyNet::forward_sequence`] with the worker's hold rule (a slot that does not act
    /// keeps its state) read at the acting entries; `tests` in `learner.rs` hold the two to
    /// that, loss and gradients.
    ///
    /// What does not depend on the recurrent state is computed once for the whole chunk
    /// batch: the encoder, the gate and the attention context (over every slot, so a
    /// neighbour's thought reaches an acting vessel as before). The recurrence is libtorch's
    /// fused multi-step GRU over each pass of active runs (see [`ActingPlan`]); the gate labels
    /// (`value_comm`, `value_nocomm`) are one batched GRU-cell evaluation after it, from the
    /// recorded states before each acting step.
    ///
    /// `noise`, with a `noisy_actor` network, is the NoisyNet noise each acting entry was
    /// acted with; without it the logits are the mean head's (as in evaluation).
    pub fn forward_acting(
        &self,
        inputs: &SequenceInputs,
        h0: &Tensor,
        plan: &ActingPlan,
        noise: Option<&ActingNoise>,
    ) -> Result<ActingOutput, ModelError> {
        let size = inputs.obs.size();
        if size.len() != 4 || size[3] != self.config.obs_dim as i64 {
            return Err(ModelError::InputShape {
                input: "obs",
                expected: format!("[S, B, V, {}]", self.config.obs_dim),
                found: size,
            });
        }
        let (n_steps, n_envs, n_vessels) = (size[0], size[1], size[2]);
        let (thought_dim, hidden) = (
            self.config.thought_dim as i64,
            self.config.gru_hidden as i64,
        );
        let n_slots = n_envs * n_vessels;
        let n_rows = plan.rows.size()[0];
        if plan.n_steps != n_steps {
            return Err(ModelError::InputShape {
                input: "plan",
                expected: format!("a plan of S = {n_steps} steps"),
                found: vec![plan.n_steps, n_rows],
            });
        }
        let expected = [
            ("h0", h0.size(), vec![n_envs, n_vessels, hidden]),
            (
                "comm_mask",
                inputs.comm_mask.size(),
                vec![n_steps, n_envs, n_vessels, n_vessels],
            ),
        ];
        for (input, found, expected) in expected {
            if found != expected {
                return Err(ModelError::InputShape {
                    input,
                    expected: format!("{expected:?}"),
                    found,
                });
            }
        }
        let device = self.device;
        let thought = self.thought(
            &inputs.obs.to_device(device),
            &inputs.prev_action.to_device(device),
            &inputs.prev_reward.to_device(device),
            &inputs.prev_done.to_device(device),
        ); // [S, B, V, T]
        let (gate_prob, gate_on) = self.gate(&thought); // [S, B, V]
        let rows = plan.rows.to_device(device);
        let entries = plan.entries.to_device(device);
        let on_rows = |x: &Tensor, last: i64| {
            x.reshape([n_steps, n_slots, last]).index_select(1, &rows) // [S, R, last]
        };
        let at_entries = |x: &Tensor, last: i64| {
            x.reshape([n_steps * n_rows, last])
                .index_select(0, &entries) // [N, last]
        };
        let thought_rows = on_rows(&thought, thought_dim);
        let context_rows =
            self.attention_context_on_rows(&thought, &inputs.comm_mask.to_device(device), &rows); // [S, R, T]
        let gate_on_rows = on_rows(&gate_on, 1);
        let integrated = &thought_rows + gate_on_rows * &context_rows; // [S, R, T]
        let h0_rows = h0
            .to_device(device)
            .reshape([n_slots, hidden])
            .index_select(0, &rows); // [R, H]

        let (h_acting, h_prev) = self.recur_runs(&integrated, &h0_rows, plan); // [N, H] each
        let mut logits = h_acting.apply(&self.policy_head);
        if let (Some((sigma_w, sigma_b)), Some(noise)) = (&self.policy_head_sigma, noise) {
            let input = noise.input.to_device(device);
            let output = noise.output.to_device(device);
            // Out of place: `+=` on a tensor in the graph would be an in-place op.
            logits =
                &logits + ((&h_acting * input).matmul(&sigma_w.transpose(0, 1)) + sigma_b) * output;
        }
        let value = h_acting.apply(&self.value_head).squeeze_dim(-1);
        let gate_prob = at_entries(&on_rows(&gate_prob, 1), 1).squeeze_dim(-1);

        let (value_comm, value_nocomm) = tch::no_grad(|| {
            let hidden_gates = h_prev.linear(&self.gru_weight_hh, Some(&self.gru_bias_hh));
            let label_value = |x: &Tensor| {
                let gates =
                    at_entries(x, thought_dim).linear(&self.gru_weight_ih, Some(&self.gru_bias_ih));
                gru_from_gates(&gates, &hidden_gates, &h_prev, hidden)
                    .apply(&self.value_head)
                    .squeeze_dim(-1)
            };
            (
                label_value(&(&thought_rows + &context_rows)),
                label_value(&thought_rows),
            )
        });
        Ok(ActingOutput {
            thought,
            logits,
            value,
            value_comm,
            value_nocomm,
            gate_prob,
        })
    }

    /// The recurrence as libtorch's fused multi-step GRU, one call per pass of the plan's
    /// active runs (see [`ActingPlan`]): a run starts from the state its row held when the run
    /// began, so the hold rule is exact. `x` `[S, R, T]`, `h0` `[R, H]` → the state after
    /// each acting entry and the state before it (detached), `[N, H]` each.
    fn recur_runs(&self, x: &Tensor, h0: &Tensor, plan: &ActingPlan) -> (Tensor, Tensor) {
        let device = self.device;
        let hidden = self.config.gru_hidden as i64;
        let x = x.reshape([-1, self.config.thought_dim as i64]); // [S·R, T]
        let params = [
            &self.gru_weight_ih,
            &self.gru_weight_hh,
            &self.gru_bias_ih,
            &self.gru_bias_hh,
        ];
        let mut outputs: Vec<Tensor> = Vec::with_capacity(plan.passes.len());
        let mut starts: Vec<Tensor> = Vec::with_capacity(plan.passes.len());
        for pass in &plan.passes {
            let h_index = pass.h0_index.to_device(device);
            let hx = match outputs.last() {
                None => h0.index_select(0, &h_index),
                Some(previous) => previous.index_select(0, &h_index),
            }; // [n, H]
            let input = x
                .index_select(0, &pass.input_index.to_device(device))
                .view([pass.max_len, pass.n_runs, -1]);
            let (output, _) =
                input.gru(&hx.unsqueeze(0), &params, true, 1, 0.0, true, false, false);
            outputs.push(output.view([-1, hidden])); // [M·n, H]
            starts.push(hx);
        }
        let all = Tensor::cat(&outputs, 0);
        let h_acting = all.index_select(0, &plan.entry_output.to_device(device));
        let h_prev = Tensor::cat(&[all.detach(), Tensor::cat(&starts, 0).detach()], 0)
            .index_select(0, &plan.entry_previous.to_device(device));
        (h_acting, h_prev)
    }

    /// The encoder: `[.., obs_dim]` observations and the RL² inputs `[..]` → thoughts `[.., T]`.
    fn thought(
        &self,
        obs: &Tensor,
        prev_action: &Tensor,
        prev_reward: &Tensor,
        prev_done: &Tensor,
    ) -> Tensor {
        // -1 matches no class, which gives the all-zero one-hot.
        let classes = Tensor::arange(self.config.n_actions as i64, (Kind::Int64, self.device));
        let one_hot = prev_action
            .unsqueeze(-1)
            .eq_tensor(&classes)
            .to_kind(Kind::Float); // [.., A]
        Tensor::cat(
            &[
                obs.shallow_clone(),
                one_hot,
                prev_reward.unsqueeze(-1),
                prev_done.unsqueeze(-1),
            ],
            -1,
        ) // [.., obs_dim + A + 2]
        .apply(&self.encoder_fc1)
        .tanh()
        .apply(&self.encoder_fc2)
        .tanh()
    }

    /// The initiation gate on thoughts `[.., T]`: (probability, hard decision) `[..]` each.
    /// The gate is a classifier on the thought; detaching keeps its loss out of the encoder.
    fn gate(&self, thought: &Tensor) -> (Tensor, Tensor) {
        let gate_prob = thought.detach().apply(&self.gate).squeeze_dim(-1).sigmoid();
        let gate_on = gate_prob.gt(0.5).to_kind(Kind::Float).detach();
        (gate_prob, gate_on)
    }

    /// `c_i = Σ_j softmax_j(q_i·k_j / √attention_dim) v_j` over the allowed j; 0 for a vessel
    /// with no neighbour. `thought` `[B, V, T]`, `comm_mask` `[B, V, V]` → `[B, V, T]`.
    ///
    /// With `attention_heads` = h > 1: queries, keys and messages split into h heads, one
    /// softmax per head, the heads' contexts concatenated.
    fn attention_context(&self, thought: &Tensor, comm_mask: &Tensor) -> Tensor {
        let heads = self.config.attention_heads as i64;
        let size = thought.size();
        let (b, v) = (size[0], size[1]);
        let split = |x: Tensor| x.reshape([b, v, heads, -1]).transpose(1, 2); // [B, h, V, d]
        let query = split(thought.apply(&self.query));
        let key = split(thought.apply(&self.key));
        let message = split(thought.apply(&self.value));
        let allowed = comm_mask.gt(0.5).unsqueeze(1); // [B, 1, V, V] bool
        let head_dim = (self.config.attention_dim as i64 / heads) as f64;
        let scores = query.matmul(&key.transpose(-1, -2)) / head_dim.sqrt(); // [B, h, V, V]
        let weights = scores
            .masked_fill(&allowed.logical_not(), MASKED_SCORE)
            .softmax(-1, Kind::Float)
            * allowed.to_kind(Kind::Float);
        weights
            .matmul(&message) // [B, h, V, T/h]
            .transpose(1, 2)
            .reshape([b, v, -1])
    }

    /// [`PolicyNet::attention_context`] for the `rows` (`b·V + v`) only: `thought`
    /// `[S, B, V, T]`, `comm_mask` `[S, B, V, V]` → `[S, R, T]`. With a handful of vessels
    /// the products are elementwise multiplies and sums (libtorch's batched matmul of 2×2 to
    /// 4×4 matrices is a slow generic loop), and only the rows that act ask.
    fn attention_context_on_rows(
        &self,
        thought: &Tensor,
        comm_mask: &Tensor,
        rows: &Tensor,
    ) -> Tensor {
        let size = thought.size();
        let (n_steps, n_envs, n_vessels) = (size[0], size[1], size[2]);
        let heads = self.config.attention_heads as i64;
        let n_rows = rows.size()[0];
        let query = thought
            .apply(&self.query)
            .reshape([n_steps, n_envs * n_vessels, -1])
            .index_select(1, rows)
            .reshape([n_steps, n_rows, 1, heads, -1]); // [S, R, 1, h, att/h]
        let env_of_row = rows.floor_divide_scalar(n_vessels); // [R]
        let key = thought
            .apply(&self.key)
            .index_select(1, &env_of_row)
            .reshape([n_steps, n_rows, n_vessels, heads, -1]); // [S, R, V, h, att/h]
        let message = thought
            .apply(&self.value)
            .index_select(1, &env_of_row)
            .reshape([n_steps, n_rows, n_vessels, heads, -1]); // [S, R, V, h, T/h]
        let allowed = comm_mask
            .reshape([n_steps, n_envs * n_vessels, n_vessels])
            .index_select(1, rows)
            .gt(0.5)
            .unsqueeze(-1); // [S, R, V, 1]
        let head_dim = (self.config.attention_dim as i64 / heads) as f64;
        let scores = (query * key).sum_dim_intlist(-1, false, Kind::Float) / head_dim.sqrt(); // [S, R, V, h]
        let weights = scores
            .masked_fill(&allowed.logical_not(), MASKED_SCORE)
            .softmax(2, Kind::Float)
            * allowed.to_kind(Kind::Float); // [S, R, V, h]
        (weights.unsqueeze(-1) * message)
            .sum_dim_intlist(2, false, Kind::Float) // [S, R, h, T/h]
            .reshape([n_steps, n_rows, -1]) // [S, R, T]
    }

    /// PyTorch's GRU cell (gates r, z, n; `b_hn` inside the reset product) on every slot:
    /// `input` `[B, V, T]`, `h` `[B, V, H]` → `[B, V, H]`.
    fn gru_cell(&self, input: &Tensor, h: &Tensor, n_envs: i64, n_vessels: i64) -> Tensor {
        let n_slots = n_envs * n_vessels;
        let hidden = self.config.gru_hidden as i64;
        input
            .reshape([n_slots, self.config.thought_dim as i64])
            .gru_cell(
                &h.reshape([n_slots, hidden]),
                &self.gru_weight_ih,
                &self.gru_weight_hh,
                Some(&self.gru_bias_ih),
                Some(&self.gru_bias_hh),
            )
            .reshape([n_envs, n_vessels, hidden])
    }

    fn check_step_inputs(&self, inputs: &StepInputs, h: &Tensor) -> Result<(i64, i64), ModelError> {
        let obs_size = inputs.obs.size();
        let obs_dim = self.config.obs_dim as i64;
        if obs_size.len() != 3 || obs_size[2] != obs_dim {
            return Err(ModelError::InputShape {
                input: "obs",
                expected: format!("[B, V, {obs_dim}]"),
                found: obs_size,
            });
        }
        let (n_envs, n_vessels) = (obs_size[0], obs_size[1]);
        let hidden = self.config.gru_hidden as i64;
        let expected_shapes: [(&'static str, &Tensor, Vec<i64>, Kind); 5] = [
            (
                "prev_action",
                &inputs.prev_action,
                vec![n_envs, n_vessels],
                Kind::Int64,
            ),
            (
                "prev_reward",
                &inputs.prev_reward,
                vec![n_envs, n_vessels],
                Kind::Float,
            ),
            (
                "prev_done",
                &inputs.prev_done,
                vec![n_envs, n_vessels],
                Kind::Float,
            ),
            (
                "comm_mask",
                &inputs.comm_mask,
                vec![n_envs, n_vessels, n_vessels],
                Kind::Float,
            ),
            ("h", h, vec![n_envs, n_vessels, hidden], Kind::Float),
        ];
        if inputs.obs.kind() != Kind::Float {
            return Err(ModelError::InputKind {
                input: "obs",
                expected: Kind::Float,
                found: inputs.obs.kind(),
            });
        }
        for (input, tensor, shape, kind) in expected_shapes {
            if tensor.size() != shape {
                return Err(ModelError::InputShape {
                    input,
                    expected: format!("{shape:?}"),
                    found: tensor.size(),
                });
            }
            if tensor.kind() != kind {
                return Err(ModelError::InputKind {
                    input,
                    expected: kind,
                    found: tensor.kind(),
                });
            }
        }
        Ok((n_envs, n_vessels))
    }
}

/// Which rows and entries of an `[S, B, V]` chunk batch the learner's losses read (see
/// [`PolicyNet::forward_acting`]), and how the recurrence runs over them.
///
/// Each row's acting steps fall into runs (maximal stretches of consecutive acting steps);
/// between runs the row holds its state. Pass p runs the p-th run of every row that has one,
/// all rows at once, from the state the row's previous run ended in (or `h0`): K = 1
/// meta-rollouts need one pass, a vessel that waits for the next episode of its meta-rollout
/// adds one.
#[derive(Debug)]
pub struct ActingPlan {
    /// `[R]` i64: the slots `b·V + v` that act at least once in the chunk, ascending.
    pub rows: Tensor,
    /// S, the steps the plan covers.
    pub n_steps: i64,
    /// `[N]` i64: the acting entries `t·R + r`, ascending: the order of every output.
    pub entries: Tensor,
    passes: Vec<RunPass>,
    /// `[N]`: each entry's place in the passes' concatenated outputs.
    entry_output: Tensor,
    /// `[N]`: the place of the state before each entry in (outputs, pass start states).
    entry_previous: Tensor,
}

/// One pass of the fused recurrence over `n_runs` runs padded to `max_len` steps.
#[derive(Debug)]
struct RunPass {
    n_runs: i64,
    max_len: i64,
    /// `[max_len · n_runs]`: the `t·R + r` input of step τ of each run (its last step
    /// repeated past its end; those outputs are never read).
    input_index: Tensor,
    /// `[n_runs]`: where each run's start state is: the row of `h0` (first pass) or the
    /// previous pass's output at the end of the row's previous run.
    h0_index: Tensor,
}

impl ActingPlan {
    /// The plan of `rows` (`b·V + v`, ascending) over `n_steps` steps, with `row_active`
    /// `[S, R]` row-major.
    pub fn new(n_steps: usize, rows: &[i64], row_active: &[bool]) -> Self {
        let n_rows = rows.len();
        assert_eq!(row_active.len(), n_steps * n_rows, "row_active is [S, R]");
        // Runs per row: (start, len).
        let mut runs: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n_rows];
        for (r, row_runs) in runs.iter_mut().enumerate() {
            let mut t = 0;
            while t < n_steps {
                if row_active[t * n_rows + r] {
                    let start = t;
                    while t < n_steps && row_active[t * n_rows + r] {
                        t += 1;
                    }
                    row_runs.push((start, t - start));
                } else {
                    t += 1;
                }
            }
        }
        let n_passes = runs.iter().map(Vec::len).max().unwrap_or(0);
        // (pass, index of the run in its pass) of every row's runs.
        let mut place: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n_rows];
        let mut passes = Vec::with_capacity(n_passes);
        let mut offsets = Vec::with_capacity(n_passes); // start of each pass's outputs
        let mut start_offsets = Vec::with_capacity(n_passes); // of its start states
        let (mut output_len, mut starts_len) = (0usize, 0usize);
        let mut shapes: Vec<(usize, usize)> = Vec::with_capacity(n_passes); // (n, M)
        for p in 0..n_passes {
            let members: Vec<usize> = (0..n_rows).filter(|&r| runs[r].len() > p).collect();
            let n = members.len();
            let max_len = members.iter().map(|&r| runs[r][p].1).max().unwrap_or(1);
            let mut input_index = vec![0i64; max_len * n];
            let mut h0_index = vec![0i64; n];
            for (s, &r) in members.iter().enumerate() {
                let (start, len) = runs[r][p];
                for tau in 0..max_len {
                    input_index[tau * n + s] = ((start + tau.min(len - 1)) * n_rows + r) as i64;
                }
                h0_index[s] = if p == 0 {
                    r as i64
                } else {
                    let (_, previous) = place[r][p - 1];
                    let (previous_n, _) = shapes[p - 1];
                    let previous_len = runs[r][p - 1].1;
                    ((previous_len - 1) * previous_n + previous) as i64
                };
                place[r].push((p, s));
            }
            passes.push(RunPass {
                n_runs: n as i64,
                max_len: max_len as i64,
                input_index: Tensor::from_slice(&input_index),
                h0_index: Tensor::from_slice(&h0_index),
            });
            offsets.push(output_len);
            start_offsets.push(starts_len);
            output_len += max_len * n;
            starts_len += n;
            shapes.push((n, max_len));
        }
        let mut entries = Vec::new();
        let mut entry_output = Vec::new();
        let mut entry_previous = Vec::new();
        let mut run_of = vec![0usize; n_rows]; // the run each row is in or next enters
        for t in 0..n_steps {
            for r in 0..n_rows {
                if !row_active[t * n_rows + r] {
                    continue;
                }
                while runs[r][run_of[r]].0 + runs[r][run_of[r]].1 <= t {
                    run_of[r] += 1;
                }
                let k = run_of[r];
                let (p, s) = place[r][k];
                let (n, _) = shapes[p];
                let tau = t - runs[r][k].0;
                entries.push((t * n_rows + r) as i64);
                entry_output.push((offsets[p] + tau * n + s) as i64);
                entry_previous.push(if tau == 0 {
                    (output_len + start_offsets[p] + s) as i64
                } else {
                    (offsets[p] + (tau - 1) * n + s) as i64
                });
            }
        }
        Self {
            rows: Tensor::from_slice(rows),
            n_steps: n_steps as i64,
            entries: Tensor::from_slice(&entries),
            passes,
            entry_output: Tensor::from_slice(&entry_output),
            entry_previous: Tensor::from_slice(&entry_previous),
        }
    }

    /// Number of acting entries N.
    pub fn n_entries(&self) -> usize {
        self.entries.size()[0] as usize
    }
}

/// [`PolicyNet::forward_acting`]'s outputs, one per acting entry (`[N, A]` or `[N]`), with
/// [`StepOutput`]'s meanings.
#[derive(Debug)]
pub struct ActingOutput {
    /// `[S, B, V, T]` every slot's thought (the encoder's output), with gradient.
    pub thought: Tensor,
    pub logits: Tensor,
    pub value: Tensor,
    pub value_comm: Tensor,
    pub value_nocomm: Tensor,
    pub gate_prob: Tensor,
}

/// PyTorch's GRU cell from its precomputed gate pre-activations: `input_gates` = `W_ih·x +
/// b_ih` and `hidden_gates` = `W_hh·h + b_hh` (`[.., 3H]`, gates r, z, n), `h` `[.., H]`. The
/// same operations, in the same order, as ATen's `gru_cell`.
fn gru_from_gates(input_gates: &Tensor, hidden_gates: &Tensor, h: &Tensor, hidden: i64) -> Tensor {
    let rz =
        (input_gates.narrow(-1, 0, 2 * hidden) + hidden_gates.narrow(-1, 0, 2 * hidden)).sigmoid();
    let reset = rz.narrow(-1, 0, hidden);
    let update = rz.narrow(-1, hidden, hidden);
    let new = (input_gates.narrow(-1, 2 * hidden, hidden)
        + hidden_gates.narrow(-1, 2 * hidden, hidden) * reset)
        .tanh();
    (h - &new) * update + new
}

fn is_gate(name: &str) -> bool {
    name == tensor_names::GATE_WEIGHT || name == tensor_names::GATE_BIAS
}

/// ATOC's initiation-gate classifier loss: binary cross-entropy of `gate_prob` against the
/// label "communication helps", `value_comm − value_nocomm > 0` (detached), averaged over the
/// slots where `agent_mask` is 1 (0 if there is none).
///
/// Pass [`StepOutput::value_comm`] / [`SequenceOutput::value_comm`], not `value`: see the
/// module docs for why the label forces communication on. All four tensors share a shape
/// (`[B, V]` or `[S, B, V]`). Only the gate's parameters receive gradient from this loss.
pub fn gate_classifier_loss(
    gate_prob: &Tensor,
    value_comm: &Tensor,
    value_nocomm: &Tensor,
    agent_mask: &Tensor,
) -> Tensor {
    let label = (value_comm - value_nocomm)
        .detach()
        .gt(0.0)
        .to_kind(Kind::Float);
    let cross_entropy = gate_prob.binary_cross_entropy::<Tensor>(&label, None, Reduction::None);
    let mask = agent_mask.to_kind(Kind::Float);
    (cross_entropy * &mask).sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_config() -> ModelConfig {
        ModelConfig {
            obs_dim: 6,
            n_actions: 5,
            encoder_hidden: 8,
            thought_dim: 8,
            gru_hidden: 7,
            attention_dim: 4,
            attention_heads: 1,
            noisy_actor: false,
        }
    }

    /// Two environments of three vessels; in env 0 vessels 0 and 1 hear each other and 2 is
    /// isolated, in env 1 everyone hears everyone else.
    fn inputs(config: &ModelConfig, seed: i64) -> StepInputs {
        let comm_mask = Tensor::from_slice(&[
            0.0f32, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, //
            0.0, 1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 0.0,
        ])
        .reshape([2, 3, 3]);
        StepInputs {
            obs: randn(seed, &[2, 3, config.obs_dim as i64]),
            prev_action: Tensor::from_slice(&[-1i64, 0, 4, 2, -1, 1]).reshape([2, 3]),
            prev_reward: Tensor::from_slice(&[0.0f32, -0.5, 0.2, 1.0, 0.0, -1.0]).reshape([2, 3]),
            prev_done: Tensor::from_slice(&[0.0f32, 0.0, 1.0, 0.0, 1.0, 0.0]).reshape([2, 3]),
            comm_mask,
        }
    }

    /// Standard-normal values drawn from libtorch's generator seeded with `seed`, under its
    /// lock: an unlocked draw could land between two of another test's seeded inits.
    fn randn(seed: i64, shape: &[i64]) -> Tensor {
        crate::with_seeded_torch_rng(seed, || Tensor::randn(shape, (Kind::Float, Device::Cpu)))
    }

    fn build(seed: i64) -> (nn::VarStore, PolicyNet) {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = crate::with_seeded_torch_rng(seed, || PolicyNet::new(&vs.root(), small_config()))
            .unwrap();
        (vs, net)
    }

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn parameter_names_match_the_export_format() {
        let (vs, net) = build(0);
        let mut from_store: Vec<String> = vs.variables().into_keys().collect();
        from_store.sort();
        let mut expected: Vec<String> = small_config()
            .expected_tensors()
            .into_iter()
            .map(|(name, _)| name.to_owned())
            .collect();
        expected.sort();
        assert_eq!(from_store, expected);
        for (name, tensor) in net.named_parameters() {
            let stored = &vs.variables()[name];
            assert_eq!(stored.size(), tensor.size(), "{name}");
        }
        assert_eq!(net.gate_variables().len(), 2);
        assert_eq!(net.non_gate_variables().len(), 15);
    }

    #[test]
    fn export_then_load_round_trips() {
        let (_vs, net) = build(1);
        let weights = net.export_weights(9).unwrap();
        assert_eq!(weights.policy_version, 9);
        let (_vs2, mut other) = build(2);
        assert_ne!(other.export_weights(9).unwrap(), weights);
        other.load_weights(&weights).unwrap();
        assert_eq!(other.export_weights(9).unwrap(), weights);
    }

    #[test]
    fn load_rejects_another_config_and_changes_nothing() {
        let (_vs, mut net) = build(3);
        let before = net.export_weights(0).unwrap();
        let vs = nn::VarStore::new(Device::Cpu);
        let wider = ModelConfig {
            gru_hidden: 9,
            ..small_config()
        };
        let other = PolicyNet::new(&vs.root(), wider).unwrap();
        let error = net
            .load_weights(&other.export_weights(0).unwrap())
            .unwrap_err();
        assert!(
            matches!(error, ModelError::ConfigMismatch { .. }),
            "{error}"
        );
        assert_eq!(net.export_weights(0).unwrap(), before);
    }

    #[test]
    fn output_shapes() {
        let (_vs, net) = build(4);
        let config = small_config();
        let out = net
            .forward_step(&inputs(&config, 1), &net.initial_hidden(2, 3))
            .unwrap();
        assert_eq!(out.logits.size(), [2, 3, 5]);
        for t in [
            &out.value,
            &out.value_comm,
            &out.value_nocomm,
            &out.gate_prob,
            &out.gate_on,
        ] {
            assert_eq!(t.size(), [2, 3]);
        }
        assert_eq!(out.h_next.size(), [2, 3, 7]);
    }

    #[test]
    fn counterfactual_values_agree_with_the_gate_and_isolation() {
        let (_vs, net) = build(5);
        let config = small_config();
        let h = randn(51, &[2, 3, 7]);
        let out = net.forward_step(&inputs(&config, 2), &h).unwrap();
        let gate_on = Vec::<f32>::try_from(&out.gate_on.view([-1])).unwrap();
        let value = Vec::<f32>::try_from(&out.value.view([-1])).unwrap();
        let comm = Vec::<f32>::try_from(&out.value_comm.view([-1])).unwrap();
        let alone = Vec::<f32>::try_from(&out.value_nocomm.view([-1])).unwrap();
        for slot in 0..6 {
            let expected = if gate_on[slot] == 1.0 {
                comm[slot]
            } else {
                alone[slot]
            };
            assert!((value[slot] - expected).abs() < 1e-6, "slot {slot}");
        }
        // Env 0, vessel 2 hears nobody: communication cannot change its value.
        assert!((comm[2] - alone[2]).abs() < 1e-6);
        // A vessel with neighbours does get a different value when it communicates.
        assert!((comm[0] - alone[0]).abs() > 1e-7);
    }

    #[test]
    fn no_neighbour_gives_no_nan_and_no_nan_gradient() {
        let (_vs, net) = build(6);
        let config = small_config();
        let mut step = inputs(&config, 3);
        step.comm_mask = Tensor::zeros([2, 3, 3], (Kind::Float, Device::Cpu));
        let out = net.forward_step(&step, &net.initial_hidden(2, 3)).unwrap();
        (out.value.sum(Kind::Float) + out.logits.sum(Kind::Float)).backward();
        for (name, parameter) in net.named_parameters() {
            let grad = parameter.grad();
            if grad.defined() {
                let finite = grad.isfinite().all().int64_value(&[]) == 1;
                assert!(finite, "{name} has a non-finite gradient");
            }
        }
        assert_eq!(out.value.isnan().any().int64_value(&[]), 0);
    }

    #[test]
    fn gradients_split_between_gate_and_the_rest() {
        let (_vs, net) = build(7);
        let config = small_config();
        let out = net
            .forward_step(&inputs(&config, 4), &net.initial_hidden(2, 3))
            .unwrap();
        let has_grad = |t: &Tensor| {
            let g = t.grad();
            g.defined() && g.abs().sum(Kind::Float).double_value(&[]) > 0.0
        };
        (out.value.sum(Kind::Float) + out.logits.sum(Kind::Float)).backward();
        assert!(net.gate_variables().iter().all(|t| !has_grad(t)));
        assert!(has_grad(&net.encoder_fc1.ws));

        let (_vs, net) = build(7);
        let out = net
            .forward_step(&inputs(&config, 5), &net.initial_hidden(2, 3))
            .unwrap();
        let agent_mask = Tensor::ones([2, 3], (Kind::Float, Device::Cpu));
        gate_classifier_loss(
            &out.gate_prob,
            &out.value_comm,
            &out.value_nocomm,
            &agent_mask,
        )
        .backward();
        assert!(net.gate_variables().iter().all(has_grad));
        assert!(net.non_gate_variables().iter().all(|t| !has_grad(t)));
    }

    #[test]
    fn gate_classifier_loss_matches_hand_values() {
        let gate_prob = Tensor::from_slice(&[0.8f32, 0.3, 0.6]);
        let value_comm = Tensor::from_slice(&[1.0f32, -1.0, 2.0]);
        let value_nocomm = Tensor::from_slice(&[0.0f32, 0.0, 0.0]);
        let agent_mask = Tensor::from_slice(&[1.0f32, 1.0, 0.0]);
        // Labels 1, 0 (and a masked third): (−ln 0.8 − ln 0.7) / 2.
        let loss = gate_classifier_loss(&gate_prob, &value_comm, &value_nocomm, &agent_mask);
        let expected = -(0.8f64.ln() + 0.7f64.ln()) / 2.0;
        assert!((loss.double_value(&[]) - expected).abs() < 1e-6);

        let none = Tensor::zeros([3], (Kind::Float, Device::Cpu));
        let loss = gate_classifier_loss(&gate_prob, &value_comm, &value_nocomm, &none);
        assert_eq!(loss.double_value(&[]), 0.0);
    }

    #[test]
    fn parameter_groups_take_their_own_learning_rate() {
        use tch::nn::OptimizerConfig;
        let (vs, net) = build(8);
        let mut optimizer = nn::Sgd::default().build(&vs, 0.0).unwrap();
        optimizer.set_lr_group(PARAM_GROUP_GATE, 0.5);
        let gate_before = net.gate.ws.detach().copy();
        let value_before = net.value_head.ws.detach().copy();
        // d/dw of Σw is 1 everywhere: a step moves each weight by exactly −lr.
        let loss = net.gate.ws.sum(Kind::Float) + net.value_head.ws.sum(Kind::Float);
        optimizer.backward_step(&loss);
        let gate_step = (&net.gate.ws - gate_before)
            .mean(Kind::Float)
            .double_value(&[]);
        let value_step = (&net.value_head.ws - value_before)
            .mean(Kind::Float)
            .double_value(&[]);
        assert!((gate_step + 0.5).abs() < 1e-6, "{gate_step}");
        assert_eq!(value_step, 0.0);
    }

    #[test]
    fn sequence_equals_chained_steps() {
        let (_vs, net) = build(9);
        let config = small_config();
        let steps: Vec<StepInputs> = (0..3).map(|t| inputs(&config, 100 + t)).collect();
        let stack = |f: fn(&StepInputs) -> &Tensor| {
            Tensor::stack(&steps.iter().map(f).collect::<Vec<_>>(), 0)
        };
        let sequence = SequenceInputs {
            obs: stack(|s| &s.obs),
            prev_action: stack(|s| &s.prev_action),
            prev_reward: stack(|s| &s.prev_reward),
            prev_done: stack(|s| &s.prev_done),
            comm_mask: stack(|s| &s.comm_mask),
        };
        let h0 = randn(52, &[2, 3, 7]);
        let out = net.forward_sequence(&sequence, &h0).unwrap();
        assert_eq!(out.logits.size(), [3, 2, 3, 5]);
        assert_eq!(out.hidden.size(), [3, 2, 3, 7]);
        let mut h = h0;
        for (t, step) in steps.iter().enumerate() {
            let o = net.forward_step(step, &h).unwrap();
            assert_eq!(max_abs_diff(&o.logits, &out.logits.get(t as i64)), 0.0);
            assert_eq!(max_abs_diff(&o.h_next, &out.hidden.get(t as i64)), 0.0);
            h = o.h_next;
        }
        assert_eq!(max_abs_diff(&h, &out.h_last), 0.0);
    }

    #[test]
    fn bad_input_shapes_and_kinds_are_named() {
        let (_vs, net) = build(10);
        let config = small_config();
        let mut step = inputs(&config, 6);
        step.comm_mask = Tensor::zeros([2, 3, 2], (Kind::Float, Device::Cpu));
        let message = net
            .forward_step(&step, &net.initial_hidden(2, 3))
            .unwrap_err()
            .to_string();
        assert!(message.contains("`comm_mask`"), "{message}");

        let mut step = inputs(&config, 7);
        step.prev_action = step.prev_action.to_kind(Kind::Float);
        let message = net
            .forward_step(&step, &net.initial_hidden(2, 3))
            .unwrap_err()
            .to_string();
        assert!(
            message.contains("`prev_action` has kind Float"),
            "{message}"
        );

        let message = net
            .forward_step(&inputs(&config, 8), &net.initial_hidden(2, 4))
            .unwrap_err()
            .to_string();
        assert!(message.contains("`h`"), "{message}");
    }

    #[test]
    fn runs_and_trains_on_the_available_device() {
        // CUDA where present (the learner's production device), CPU otherwise.
        let device = Device::cuda_if_available();
        let vs = nn::VarStore::new(device);
        let net = crate::with_seeded_torch_rng(11, || PolicyNet::new(&vs.root(), small_config()))
            .unwrap();
        let config = small_config();
        // Inputs are built on the CPU: forward_step moves them to the model's device.
        let step = inputs(&config, 9);
        let h = randn(53, &[2, 3, 7]);
        let out = net.forward_step(&step, &h).unwrap();
        assert_eq!(out.logits.device(), device);
        out.value.sum(Kind::Float).backward();
        assert!(net.encoder_fc1.ws.grad().defined());

        // The exported snapshot is a CPU copy whatever the device, and the pure-Rust policy
        // agrees with the device's kernels (looser than the CPU parity test: other kernels).
        let weights = net.export_weights(1).unwrap();
        let policy = sacmrl_infer::Policy::new(&weights).unwrap();
        let flat = |t: &Tensor| Vec::<f32>::try_from(&t.to_device(Device::Cpu).view([-1])).unwrap();
        let (obs, reward, done, mask) = (
            flat(&step.obs),
            flat(&step.prev_reward),
            flat(&step.prev_done),
            flat(&step.comm_mask),
        );
        let prev_action = Vec::<i64>::try_from(&step.prev_action.view([-1])).unwrap();
        let mut rust_out = sacmrl_infer::StepOutputs::new();
        policy
            .forward_step(
                &sacmrl_infer::StepInputs {
                    n_envs: 2,
                    n_vessels: 3,
                    obs: &obs,
                    prev_action: &prev_action,
                    prev_reward: &reward,
                    prev_done: &done,
                    comm_mask: &mask,
                },
                &flat(&h),
                &mut rust_out,
            )
            .unwrap();
        let device_h = flat(&out.h_next.detach());
        let worst = device_h
            .iter()
            .zip(rust_out.h_next())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "device {device:?}: h_next differs by {worst}");
    }
}
