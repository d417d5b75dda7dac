//! The policy's forward step on `f32` slices, batched over every vessel slot of every
//! environment, with the same semantics as the tch model in `sacmrl-learner`.
//!
//! Memory layout: every per-slot array is row-major with the slot index `s = env * V + vessel`
//! outermost, e.g. `obs[s * obs_dim + i]`. Internally an activation of width `F` for `N = B·V`
//! slots is an `F × N` column-major `DMatrix`, which is the same bytes as a row-major `[N, F]`
//! array: inputs go in and outputs come out without transposes, and each layer is one
//! matrix-matrix product over all slots.

use nalgebra::{DMatrix, DMatrixView};

use crate::{InferError, ModelConfig, PolicyWeights, WeightTensor, tensor_names};

/// Inputs of one time step for `n_envs` environments of `n_vessels` slots each (`N = B·V`).
#[derive(Clone, Copy, Debug)]
pub struct StepInputs<'a> {
    /// B.
    pub n_envs: usize,
    /// V: vessel slots per environment, learning or not, present or not.
    pub n_vessels: usize,
    /// `[B, V, obs_dim]`
    pub obs: &'a [f32],
    /// `[B, V]`, the action taken at the previous step; -1 for none (first step of a
    /// meta-rollout), which encodes as an all-zero one-hot.
    pub prev_action: &'a [i64],
    /// `[B, V]`, the reward received at the previous step (0 when there is none).
    pub prev_reward: &'a [f32],
    /// `[B, V]`, 1 if the previous step ended an episode of the meta-rollout, else 0.
    pub prev_done: &'a [f32],
    /// `[B, V, V]`, `comm_mask[b, i, j] > 0.5` lets vessel i read vessel j's thought. The caller
    /// decides range, presence and `j ≠ i`; the network applies the mask as given.
    pub comm_mask: &'a [f32],
}

/// Outputs of [`Policy::forward_step`], plus the scratch buffers it reuses from call to call.
/// Keep one per worker thread: after the first call with a given batch size no step allocates.
///
/// Slices are row-major with the slot index outermost, like the inputs.
#[derive(Debug)]
pub struct StepOutputs {
    n_envs: usize,
    n_vessels: usize,
    logits: DMatrix<f32>,
    value: DMatrix<f32>,
    gate_prob: Vec<f32>,
    gate_on: Vec<f32>,
    h_next: DMatrix<f32>,
    workspace: Workspace,
}

/// Intermediate activations, each `width × N`.
#[derive(Debug)]
struct Workspace {
    encoder_input: DMatrix<f32>,
    encoder_hidden: DMatrix<f32>,
    thought: DMatrix<f32>,
    gate_logit: DMatrix<f32>,
    query: DMatrix<f32>,
    key: DMatrix<f32>,
    message: DMatrix<f32>,
    integrated: DMatrix<f32>,
    gates_input: DMatrix<f32>,
    gates_hidden: DMatrix<f32>,
    /// `[V]` attention scores of one receiving vessel.
    scores: Vec<f32>,
    /// `[thought_dim]` context of one receiving vessel.
    context: Vec<f32>,
}

fn empty() -> DMatrix<f32> {
    DMatrix::zeros(0, 0)
}

fn ensure_shape(matrix: &mut DMatrix<f32>, rows: usize, cols: usize) {
    if matrix.shape() != (rows, cols) {
        *matrix = DMatrix::zeros(rows, cols);
    }
}

impl Default for StepOutputs {
    fn default() -> Self {
        Self::new()
    }
}

impl StepOutputs {
    /// Empty buffers; the first [`Policy::forward_step`] sizes them.
    pub fn new() -> Self {
        Self {
            n_envs: 0,
            n_vessels: 0,
            logits: empty(),
            value: empty(),
            gate_prob: Vec::new(),
            gate_on: Vec::new(),
            h_next: empty(),
            workspace: Workspace {
                encoder_input: empty(),
                encoder_hidden: empty(),
                thought: empty(),
                gate_logit: empty(),
                query: empty(),
                key: empty(),
                message: empty(),
                integrated: empty(),
                gates_input: empty(),
                gates_hidden: empty(),
                scores: Vec::new(),
                context: Vec::new(),
            },
        }
    }

    /// B of the last step.
    pub fn n_envs(&self) -> usize {
        self.n_envs
    }

    /// V of the last step.
    pub fn n_vessels(&self) -> usize {
        self.n_vessels
    }

    /// `[B, V, n_actions]` unnormalised action scores.
    pub fn logits(&self) -> &[f32] {
        self.logits.as_slice()
    }

    /// `[n_actions]` logits of slot `s = env * V + vessel`.
    pub fn slot_logits(&self, slot: usize) -> &[f32] {
        let n_actions = self.logits.nrows();
        &self.logits.as_slice()[slot * n_actions..(slot + 1) * n_actions]
    }

    /// `[B, V]` critic values.
    pub fn value(&self) -> &[f32] {
        self.value.as_slice()
    }

    /// `[B, V]` initiation-gate probabilities.
    pub fn gate_prob(&self) -> &[f32] {
        &self.gate_prob
    }

    /// `[B, V]` hard gate decisions, 1 where `gate_prob > 0.5` (the vessel integrated its
    /// neighbours' thoughts), else 0.
    pub fn gate_on(&self) -> &[f32] {
        &self.gate_on
    }

    /// `[B, V, gru_hidden]` the recurrent state after this step: the `h` of the next one.
    pub fn h_next(&self) -> &[f32] {
        self.h_next.as_slice()
    }

    fn prepare(&mut self, config: &ModelConfig, n_envs: usize, n_vessels: usize) {
        let n_slots = n_envs * n_vessels;
        self.n_envs = n_envs;
        self.n_vessels = n_vessels;
        ensure_shape(&mut self.logits, config.n_actions, n_slots);
        ensure_shape(&mut self.value, 1, n_slots);
        self.gate_prob.resize(n_slots, 0.0);
        self.gate_on.resize(n_slots, 0.0);
        ensure_shape(&mut self.h_next, config.gru_hidden, n_slots);
        let ws = &mut self.workspace;
        ensure_shape(&mut ws.encoder_input, config.encoder_input_dim(), n_slots);
        ensure_shape(&mut ws.encoder_hidden, config.encoder_hidden, n_slots);
        ensure_shape(&mut ws.thought, config.thought_dim, n_slots);
        ensure_shape(&mut ws.gate_logit, 1, n_slots);
        ensure_shape(&mut ws.query, config.attention_dim, n_slots);
        ensure_shape(&mut ws.key, config.attention_dim, n_slots);
        ensure_shape(&mut ws.message, config.thought_dim, n_slots);
        ensure_shape(&mut ws.integrated, config.thought_dim, n_slots);
        ensure_shape(&mut ws.gates_input, 3 * config.gru_hidden, n_slots);
        ensure_shape(&mut ws.gates_hidden, 3 * config.gru_hidden, n_slots);
        ws.scores.resize(n_vessels, 0.0);
        ws.context.resize(config.thought_dim, 0.0);
    }
}

/// The policy network, ready to run on the CPU.
#[derive(Clone, Debug)]
pub struct Policy {
    config: ModelConfig,
    policy_version: u64,
    // Weights are `[out, in]` matrices; biases `[out]`.
    encoder_fc1_weight: DMatrix<f32>,
    encoder_fc1_bias: Vec<f32>,
    encoder_fc2_weight: DMatrix<f32>,
    encoder_fc2_bias: Vec<f32>,
    gate_weight: DMatrix<f32>,
    gate_bias: f32,
    query_weight: DMatrix<f32>,
    key_weight: DMatrix<f32>,
    value_weight: DMatrix<f32>,
    gru_weight_ih: DMatrix<f32>,
    gru_weight_hh: DMatrix<f32>,
    gru_bias_ih: Vec<f32>,
    gru_bias_hh: Vec<f32>,
    policy_head_weight: DMatrix<f32>,
    policy_head_bias: Vec<f32>,
    value_head_weight: DMatrix<f32>,
    value_head_bias: f32,
    /// With `noisy_actor`: the noise scales of the policy head's weights and biases.
    policy_head_sigma: Option<(DMatrix<f32>, Vec<f32>)>,
}

impl Policy {
    /// Validates the weights against their config and lays them out for inference.
    pub fn new(weights: &PolicyWeights) -> Result<Self, InferError> {
        weights.validate()?;
        let tensor = |name: &str| -> &WeightTensor {
            // validate() proved that every expected tensor is present.
            &weights.tensors[name]
        };
        let matrix = |name: &str| {
            let t = tensor(name);
            DMatrix::from_row_slice(t.shape[0], t.shape[1], &t.data)
        };
        let vector = |name: &str| tensor(name).data.clone();
        use tensor_names::*;
        Ok(Self {
            config: weights.config.clone(),
            policy_version: weights.policy_version,
            encoder_fc1_weight: matrix(ENCODER_FC1_WEIGHT),
            encoder_fc1_bias: vector(ENCODER_FC1_BIAS),
            encoder_fc2_weight: matrix(ENCODER_FC2_WEIGHT),
            encoder_fc2_bias: vector(ENCODER_FC2_BIAS),
            gate_weight: matrix(GATE_WEIGHT),
            gate_bias: tensor(GATE_BIAS).data[0],
            query_weight: matrix(ATTENTION_QUERY_WEIGHT),
            key_weight: matrix(ATTENTION_KEY_WEIGHT),
            value_weight: matrix(ATTENTION_VALUE_WEIGHT),
            gru_weight_ih: matrix(GRU_WEIGHT_IH),
            gru_weight_hh: matrix(GRU_WEIGHT_HH),
            gru_bias_ih: vector(GRU_BIAS_IH),
            gru_bias_hh: vector(GRU_BIAS_HH),
            policy_head_weight: matrix(POLICY_HEAD_WEIGHT),
            policy_head_bias: vector(POLICY_HEAD_BIAS),
            value_head_weight: matrix(VALUE_HEAD_WEIGHT),
            value_head_bias: tensor(VALUE_HEAD_BIAS).data[0],
            policy_head_sigma: weights.config.noisy_actor.then(|| {
                (
                    matrix(POLICY_HEAD_WEIGHT_SIGMA),
                    vector(POLICY_HEAD_BIAS_SIGMA),
                )
            }),
        })
    }

    /// Adds a NoisyNet actor head's noise to the logits of `slot` in `out` (after
    /// [`Policy::forward_step`]): `logits += ((h' ⊙ f(ε_in)) · σ_wᵀ + σ_b) ⊙ f(ε_out)`, with
    /// `noise` from [`crate::actor_noise`]. Nothing for a network without `noisy_actor`.
    ///
    /// # Panics
    /// If `slot` is outside the last step's batch or `noise` has the wrong lengths.
    pub fn add_actor_noise(&self, out: &mut StepOutputs, slot: usize, noise: &crate::ActorNoise) {
        let Some((sigma_w, sigma_b)) = &self.policy_head_sigma else {
            return;
        };
        let (hidden, n_actions) = (self.config.gru_hidden, self.config.n_actions);
        assert_eq!(noise.input.len(), hidden, "noise input length");
        assert_eq!(noise.output.len(), n_actions, "noise output length");
        let h = &out.h_next.as_slice()[slot * hidden..(slot + 1) * hidden];
        let logits = &mut out.logits.as_mut_slice()[slot * n_actions..(slot + 1) * n_actions];
        for (a, logit) in logits.iter_mut().enumerate() {
            let mut sum = sigma_b[a];
            for k in 0..hidden {
                sum += sigma_w[(a, k)] * h[k] * noise.input[k];
            }
            *logit += sum * noise.output[a];
        }
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The learner's version of these weights.
    pub fn policy_version(&self) -> u64 {
        self.policy_version
    }

    /// `[B·V, gru_hidden]` zeros: the recurrent state at the start of a meta-rollout.
    pub fn initial_hidden(&self, n_slots: usize) -> Vec<f32> {
        vec![0.0; n_slots * self.config.gru_hidden]
    }

    /// One time step for every slot (`N = B·V`), `h` is `[B, V, gru_hidden]`.
    ///
    /// Per slot: encoder `e = tanh(W2 tanh(W1 [obs, onehot(prev_action), prev_reward,
    /// prev_done] + b1) + b2)`; gate `p = σ(w_g·e + b_g)`, on iff `p > 0.5`; attention over the
    /// slots the comm mask allows, `c_i = Σ_j softmax_j(q_i·k_j / √attention_dim) v_j`, zero for
    /// a vessel with no neighbour; `u_i = e_i + gate_on_i · c_i`; PyTorch's GRU cell
    /// `h' = GRU(u, h)`; heads `logits = W_π h' + b_π`, `value = w_v·h' + b_v`. Every slot is
    /// computed; callers ignore slots that hold no learning vessel.
    pub fn forward_step(
        &self,
        inputs: &StepInputs<'_>,
        h: &[f32],
        out: &mut StepOutputs,
    ) -> Result<(), InferError> {
        let config = &self.config;
        let n_vessels = inputs.n_vessels;
        let n_slots = inputs.n_envs * n_vessels;
        let obs_dim = config.obs_dim;
        let n_actions = config.n_actions;
        let hidden = config.gru_hidden;
        check_len("obs", inputs.obs.len(), n_slots * obs_dim)?;
        check_len("prev_action", inputs.prev_action.len(), n_slots)?;
        check_len("prev_reward", inputs.prev_reward.len(), n_slots)?;
        check_len("prev_done", inputs.prev_done.len(), n_slots)?;
        check_len("comm_mask", inputs.comm_mask.len(), n_slots * n_vessels)?;
        check_len("h", h.len(), n_slots * hidden)?;
        for (slot, &action) in inputs.prev_action.iter().enumerate() {
            if action < -1 || action >= n_actions as i64 {
                return Err(InferError::InvalidPrevAction {
                    slot,
                    action,
                    n_actions,
                });
            }
        }

        out.prepare(config, inputs.n_envs, n_vessels);
        let StepOutputs {
            logits,
            value,
            gate_prob,
            gate_on,
            h_next,
            workspace: ws,
            ..
        } = out;

        // Encoder input, one column per slot: [obs, one-hot previous action, reward, done].
        let input_dim = config.encoder_input_dim();
        for (slot, column) in ws
            .encoder_input
            .as_mut_slice()
            .chunks_exact_mut(input_dim)
            .enumerate()
        {
            column[..obs_dim].copy_from_slice(&inputs.obs[slot * obs_dim..(slot + 1) * obs_dim]);
            let one_hot = &mut column[obs_dim..obs_dim + n_actions];
            one_hot.fill(0.0);
            if let Ok(action) = usize::try_from(inputs.prev_action[slot]) {
                one_hot[action] = 1.0;
            }
            column[obs_dim + n_actions] = inputs.prev_reward[slot];
            column[obs_dim + n_actions + 1] = inputs.prev_done[slot];
        }

        // [encoder_hidden, N] then [thought_dim, N]
        ws.encoder_hidden
            .gemm(1.0, &self.encoder_fc1_weight, &ws.encoder_input, 0.0);
        add_bias_then(&mut ws.encoder_hidden, &self.encoder_fc1_bias, tanh);
        ws.thought
            .gemm(1.0, &self.encoder_fc2_weight, &ws.encoder_hidden, 0.0);
        add_bias_then(&mut ws.thought, &self.encoder_fc2_bias, tanh);

        // [1, N]
        ws.gate_logit.gemm(1.0, &self.gate_weight, &ws.thought, 0.0);
        for (slot, &logit) in ws.gate_logit.as_slice().iter().enumerate() {
            let p = sigmoid(logit + self.gate_bias);
            gate_prob[slot] = p;
            gate_on[slot] = if p > 0.5 { 1.0 } else { 0.0 };
        }

        // [attention_dim, N], [attention_dim, N], [thought_dim, N]
        ws.query.gemm(1.0, &self.query_weight, &ws.thought, 0.0);
        ws.key.gemm(1.0, &self.key_weight, &ws.thought, 0.0);
        ws.message.gemm(1.0, &self.value_weight, &ws.thought, 0.0);
        ws.integrated.copy_from(&ws.thought);
        self.attend(inputs, gate_on, ws);

        // [3H, N] each; rows are the r, z, n gates.
        ws.gates_input
            .gemm(1.0, &self.gru_weight_ih, &ws.integrated, 0.0);
        add_bias_then(&mut ws.gates_input, &self.gru_bias_ih, |x| x);
        let h_matrix = DMatrixView::from_slice(h, hidden, n_slots);
        ws.gates_hidden
            .gemm(1.0, &self.gru_weight_hh, &h_matrix, 0.0);
        add_bias_then(&mut ws.gates_hidden, &self.gru_bias_hh, |x| x);
        let gates_input = ws.gates_input.as_slice().chunks_exact(3 * hidden);
        let gates_hidden = ws.gates_hidden.as_slice().chunks_exact(3 * hidden);
        let h_prev = h.chunks_exact(hidden);
        let h_out = h_next.as_mut_slice().chunks_exact_mut(hidden);
        for (((gi, gh), h_prev), h_out) in gates_input.zip(gates_hidden).zip(h_prev).zip(h_out) {
            for k in 0..hidden {
                let reset = sigmoid(gi[k] + gh[k]);
                let update = sigmoid(gi[hidden + k] + gh[hidden + k]);
                let candidate = tanh(gi[2 * hidden + k] + reset * gh[2 * hidden + k]);
                // PyTorch's form of (1 − z)·n + z·h, kept for bitwise-close parity.
                h_out[k] = (h_prev[k] - candidate) * update + candidate;
            }
        }

        // [n_actions, N] and [1, N]
        logits.gemm(1.0, &self.policy_head_weight, h_next, 0.0);
        add_bias_then(logits, &self.policy_head_bias, |x| x);
        value.gemm(1.0, &self.value_head_weight, h_next, 0.0);
        value.add_scalar_mut(self.value_head_bias);
        Ok(())
    }

    /// Adds the attention context to `ws.integrated` for every slot whose gate is on. Attention
    /// is within an environment only, so this is V×V per environment rather than a product
    /// over all N slots.
    fn attend(&self, inputs: &StepInputs<'_>, gate_on: &[f32], ws: &mut Workspace) {
        let n_vessels = inputs.n_vessels;
        let attention_dim = self.config.attention_dim;
        let thought_dim = self.config.thought_dim;
        let heads = self.config.attention_heads;
        // Per head: queries and keys of width dq, messages of width dv.
        let (dq, dv) = (attention_dim / heads, thought_dim / heads);
        let scale = (dq as f32).sqrt();
        let query = ws.query.as_slice();
        let key = ws.key.as_slice();
        let message = ws.message.as_slice();
        let integrated = ws.integrated.as_mut_slice();
        for env in 0..inputs.n_envs {
            let first = env * n_vessels;
            for receiver in 0..n_vessels {
                let slot = first + receiver;
                // gate_on·c is exactly e when the gate is off: no need to compute c.
                if gate_on[slot] == 0.0 {
                    continue;
                }
                let mask = &inputs.comm_mask[slot * n_vessels..(slot + 1) * n_vessels];
                // No neighbour: c = 0, u = e.
                if !mask.iter().any(|&m| m > 0.5) {
                    continue;
                }
                ws.context.fill(0.0);
                for head in 0..heads {
                    let q = &query[slot * attention_dim + head * dq..][..dq];
                    let mut max_score = f32::NEG_INFINITY;
                    for (sender, &allowed) in mask.iter().enumerate() {
                        if allowed > 0.5 {
                            let k = &key[(first + sender) * attention_dim + head * dq..][..dq];
                            let score = dot(q, k) / scale;
                            ws.scores[sender] = score;
                            max_score = max_score.max(score);
                        }
                    }
                    let mut total = 0.0;
                    for (sender, &allowed) in mask.iter().enumerate() {
                        if allowed > 0.5 {
                            let weight = (ws.scores[sender] - max_score).exp();
                            ws.scores[sender] = weight;
                            total += weight;
                        }
                    }
                    let context = &mut ws.context[head * dv..(head + 1) * dv];
                    for (sender, &allowed) in mask.iter().enumerate() {
                        if allowed > 0.5 {
                            let weight = ws.scores[sender] / total;
                            let v = &message[(first + sender) * thought_dim + head * dv..][..dv];
                            for (c, &v) in context.iter_mut().zip(v) {
                                *c += weight * v;
                            }
                        }
                    }
                }
                let u = &mut integrated[slot * thought_dim..(slot + 1) * thought_dim];
                for (u, &c) in u.iter_mut().zip(&ws.context) {
                    *u += c;
                }
            }
        }
    }
}

fn check_len(input: &'static str, found: usize, expected: usize) -> Result<(), InferError> {
    if found == expected {
        Ok(())
    } else {
        Err(InferError::InputLength {
            input,
            expected,
            found,
        })
    }
}

/// `matrix[:, s] = f(matrix[:, s] + bias)` for every column.
fn add_bias_then(matrix: &mut DMatrix<f32>, bias: &[f32], f: impl Fn(f32) -> f32) {
    for column in matrix.as_mut_slice().chunks_exact_mut(bias.len()) {
        for (x, &b) in column.iter_mut().zip(bias) {
            *x = f(*x + b);
        }
    }
}

/// `tanh` from one `exp`: glibc's `tanhf` goes through `expm1f` and cost ~30 ns a call, which
/// was two thirds of a forward step (`perf`, 192 slots). Within a few ulp of the exact value:
/// a Taylor polynomial near 0, where `(1 − t)/(1 + t)` would lose relative precision, and
/// `(1 − e^{−2|x|}) / (1 + e^{−2|x|})` elsewhere (saturating to ±1, no overflow).
fn tanh(x: f32) -> f32 {
    let a = x.abs();
    if a < 0.0625 {
        // x − x³/3 + 2x⁵/15 − 17x⁷/315; the next term is below 1e-12 here.
        let x2 = x * x;
        return x * (1.0 + x2 * (-1.0 / 3.0 + x2 * (2.0 / 15.0 + x2 * (-17.0 / 315.0))));
    }
    let t = (-2.0 * a).exp();
    ((1.0 - t) / (1.0 + t)).copysign(x)
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(a, b)| a * b).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    #[test]
    fn tanh_is_within_a_few_ulp() {
        let mut worst_ulps = 0.0f64;
        for i in -200_000..=200_000 {
            let x = i as f32 * 1e-4; // [-20, 20] in steps of 1e-4
            let exact = (x as f64).tanh();
            let ulp = f64::from(f32::EPSILON) * exact.abs().max(f64::from(f32::MIN_POSITIVE));
            worst_ulps = worst_ulps.max((f64::from(tanh(x)) - exact).abs() / ulp);
        }
        assert!(worst_ulps < 4.0, "worst error {worst_ulps} ulp");
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(1e-30), 1e-30);
        assert_eq!(tanh(100.0), 1.0);
        assert_eq!(tanh(f32::NEG_INFINITY), -1.0);
        assert!(tanh(f32::NAN).is_nan());
    }

    /// A 1-wide network whose every stage can be followed by hand.
    fn tiny_config() -> ModelConfig {
        ModelConfig {
            obs_dim: 1,
            n_actions: 2,
            encoder_hidden: 1,
            thought_dim: 1,
            gru_hidden: 1,
            attention_dim: 1,
            attention_heads: 1,
            noisy_actor: false,
        }
    }

    fn tiny_weights(gate_bias: f32) -> PolicyWeights {
        use tensor_names::*;
        let t = |shape: Vec<usize>, data: Vec<f32>| WeightTensor { shape, data };
        let tensors: BTreeMap<String, WeightTensor> = [
            // encoder input = [obs, a0, a1, reward, done]
            (
                ENCODER_FC1_WEIGHT,
                t(vec![1, 5], vec![1.0, 0.5, -0.5, 0.25, 2.0]),
            ),
            (ENCODER_FC1_BIAS, t(vec![1], vec![0.0])),
            (ENCODER_FC2_WEIGHT, t(vec![1, 1], vec![1.0])),
            (ENCODER_FC2_BIAS, t(vec![1], vec![0.0])),
            (GATE_WEIGHT, t(vec![1, 1], vec![0.0])),
            (GATE_BIAS, t(vec![1], vec![gate_bias])),
            (ATTENTION_QUERY_WEIGHT, t(vec![1, 1], vec![1.0])),
            (ATTENTION_KEY_WEIGHT, t(vec![1, 1], vec![1.0])),
            (ATTENTION_VALUE_WEIGHT, t(vec![1, 1], vec![1.0])),
            // r, z, n rows
            (GRU_WEIGHT_IH, t(vec![3, 1], vec![0.0, 0.0, 1.0])),
            (GRU_WEIGHT_HH, t(vec![3, 1], vec![0.0, 0.0, 0.0])),
            (GRU_BIAS_IH, t(vec![3], vec![0.0, 0.0, 0.0])),
            (GRU_BIAS_HH, t(vec![3], vec![0.0, 0.0, 0.0])),
            (POLICY_HEAD_WEIGHT, t(vec![2, 1], vec![1.0, -1.0])),
            (POLICY_HEAD_BIAS, t(vec![2], vec![0.0, 0.5])),
            (VALUE_HEAD_WEIGHT, t(vec![1, 1], vec![2.0])),
            (VALUE_HEAD_BIAS, t(vec![1], vec![0.1])),
        ]
        .into_iter()
        .map(|(name, tensor)| (name.to_owned(), tensor))
        .collect();
        PolicyWeights::new(3, tiny_config(), tensors).unwrap()
    }

    /// One environment with three vessels: 0 and 1 hear each other, 2 is isolated.
    fn run_tiny(gate_bias: f32, h: [f32; 3]) -> StepOutputs {
        let policy = Policy::new(&tiny_weights(gate_bias)).unwrap();
        let comm_mask = [0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let inputs = StepInputs {
            n_envs: 1,
            n_vessels: 3,
            obs: &[0.2, -0.4, 0.1],
            prev_action: &[-1, 0, 1],
            prev_reward: &[0.0, 0.4, 0.0],
            prev_done: &[0.0, 0.0, 1.0],
            comm_mask: &comm_mask,
        };
        let mut out = StepOutputs::new();
        policy.forward_step(&inputs, &h, &mut out).unwrap();
        out
    }

    // Thoughts by hand: e = tanh(tanh(pre)) with pre = obs + 0.5·a0 − 0.5·a1 + 0.25·r + 2·done.
    fn thoughts() -> [f32; 3] {
        [0.2f32, -0.4 + 0.5 + 0.1, 0.1 - 0.5 + 2.0].map(|pre| pre.tanh().tanh())
    }

    #[test]
    fn gate_off_means_no_communication() {
        let e = thoughts();
        // With r = z = σ(0) = 0.5 and W_hh = 0: n = tanh(u), h' = n + 0.5·(h − n).
        let h = [0.3, -0.2, 0.0];
        let out = run_tiny(-1.0, h);
        assert_eq!(out.gate_on(), &[0.0, 0.0, 0.0]);
        let p = 1.0 / (1.0 + 1.0f32.exp());
        for slot in 0..3 {
            assert!((out.gate_prob()[slot] - p).abs() < 1e-6);
            let n = e[slot].tanh();
            let expected_h = n + 0.5 * (h[slot] - n);
            assert!(
                (out.h_next()[slot] - expected_h).abs() < 1e-6,
                "slot {slot}"
            );
            let logits = out.slot_logits(slot);
            assert!((logits[0] - expected_h).abs() < 1e-6);
            assert!((logits[1] - (0.5 - expected_h)).abs() < 1e-6);
            assert!((out.value()[slot] - (2.0 * expected_h + 0.1)).abs() < 1e-6);
        }
    }

    #[test]
    fn gate_on_integrates_the_only_neighbour_and_isolated_vessel_gets_zero() {
        let e = thoughts();
        let out = run_tiny(1.0, [0.0; 3]);
        assert_eq!(out.gate_on(), &[1.0, 1.0, 1.0]);
        // One neighbour: softmax weight 1, c = W_v e_neighbour = e_neighbour.
        let u = [e[0] + e[1], e[1] + e[0], e[2]];
        for (slot, u) in u.iter().enumerate() {
            let expected_h = 0.5 * u.tanh();
            assert!(
                (out.h_next()[slot] - expected_h).abs() < 1e-6,
                "slot {slot}"
            );
            assert!(out.h_next()[slot].is_finite());
        }
    }

    #[test]
    fn softmax_weights_follow_scores() {
        // Vessel 0 hears 1 and 2; with 1-wide q = k = v = e the weights are
        // softmax(e0·e1, e0·e2) and c = w1·e1 + w2·e2.
        let policy = Policy::new(&tiny_weights(1.0)).unwrap();
        let comm_mask = [0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let inputs = StepInputs {
            n_envs: 1,
            n_vessels: 3,
            obs: &[0.2, -0.4, 0.1],
            prev_action: &[-1, 0, 1],
            prev_reward: &[0.0, 0.4, 0.0],
            prev_done: &[0.0, 0.0, 1.0],
            comm_mask: &comm_mask,
        };
        let mut out = StepOutputs::new();
        policy.forward_step(&inputs, &[0.0; 3], &mut out).unwrap();
        let e = thoughts();
        let (s1, s2) = (e[0] * e[1], e[0] * e[2]);
        let w1 = s1.exp() / (s1.exp() + s2.exp());
        let c = w1 * e[1] + (1.0 - w1) * e[2];
        let expected_h = 0.5 * (e[0] + c).tanh();
        assert!((out.h_next()[0] - expected_h).abs() < 1e-6);
    }

    #[test]
    fn bad_inputs_are_rejected_by_name() {
        let policy = Policy::new(&tiny_weights(1.0)).unwrap();
        let mut out = StepOutputs::new();
        let inputs = StepInputs {
            n_envs: 1,
            n_vessels: 2,
            obs: &[0.0, 0.0],
            prev_action: &[0, 2],
            prev_reward: &[0.0, 0.0],
            prev_done: &[0.0, 0.0],
            comm_mask: &[0.0; 4],
        };
        let message = policy
            .forward_step(&inputs, &[0.0; 2], &mut out)
            .unwrap_err()
            .to_string();
        assert!(message.contains("previous action 2 of slot 1"), "{message}");

        let inputs = StepInputs {
            prev_action: &[0, 1],
            comm_mask: &[0.0; 3],
            ..inputs
        };
        let message = policy
            .forward_step(&inputs, &[0.0; 2], &mut out)
            .unwrap_err()
            .to_string();
        assert!(
            message.contains("`comm_mask` has 3 values, expected 4"),
            "{message}"
        );
    }

    #[test]
    fn buffers_follow_a_change_of_batch_size() {
        let policy = Policy::new(&tiny_weights(1.0)).unwrap();
        let mut out = StepOutputs::new();
        for n_envs in [2, 1, 3] {
            let n = n_envs * 2;
            let mask: Vec<f32> = (0..n_envs).flat_map(|_| [0.0, 1.0, 1.0, 0.0]).collect();
            let inputs = StepInputs {
                n_envs,
                n_vessels: 2,
                obs: &vec![0.3; n],
                prev_action: &vec![-1; n],
                prev_reward: &vec![0.0; n],
                prev_done: &vec![0.0; n],
                comm_mask: &mask,
            };
            policy
                .forward_step(&inputs, &policy.initial_hidden(n), &mut out)
                .unwrap();
            assert_eq!(out.logits().len(), n * 2);
            assert_eq!(out.h_next().len(), n);
            // Identical environments give identical outputs.
            assert!(out.h_next().iter().all(|&x| x == out.h_next()[0]));
        }
    }
}
