//! MAPPO's centralised critic (`[learner] critic = { kind = "centralised" }`): a value function
//! on a global state, in the learner only (workers never run it, the exported policy does not
//! hold it; it is checkpointed with the learner's optimiser state).
//!
//! The global state of policy vessel i at a step ([`central_state`]) is built from what the
//! workers record, the observations of every policy vessel:
//! `[o_i, mean_j o_j, max_j o_j, n_j / 4]` over the other vessels j acting at that step (zeros
//! and 0 when there are none). Pooling instead of concatenating keeps the critic's input the
//! same for any number of vessel slots and for any order of them; MAPPO's own "agent-specific"
//! state concatenates, which would tie the critic to one vessel count. Scripted vessels are not
//! in it beyond what the policy vessels observe of them: the workers record no observation for
//! a vessel that does not act.

use tch::{Tensor, nn};

use sacmrl_rollout::TrajectoryChunk;

/// Divides the count of other acting vessels in the global state.
const COUNT_SCALE: f32 = 4.0;

/// Width of the global state for observations of `obs_dim` entries.
pub(super) fn central_state_dim(obs_dim: usize) -> usize {
    3 * obs_dim + 1
}

/// Appends the global state of slot `v` at step `t` of chunk `c` to `out`
/// ([`central_state_dim`] values).
pub(super) fn central_state(c: &TrajectoryChunk, t: usize, v: usize, out: &mut Vec<f32>) {
    let (v_n, d) = (c.n_vessels, c.obs_dim);
    let obs = |j: usize| &c.obs[(t * v_n + j) * d..(t * v_n + j + 1) * d];
    out.extend_from_slice(obs(v));
    let others: Vec<usize> = (1..v_n)
        .map(|k| (v + k) % v_n)
        .filter(|&j| c.active[t * v_n + j] > 0.5)
        .collect();
    let start = out.len();
    out.resize(start + 2 * d, 0.0);
    if !others.is_empty() {
        let (mean, max) = out[start..].split_at_mut(d);
        max.fill(f32::NEG_INFINITY);
        for &j in &others {
            for ((m, x), &o) in mean.iter_mut().zip(max.iter_mut()).zip(obs(j)) {
                *m += o;
                *x = x.max(o);
            }
        }
        let scale = 1.0 / others.len() as f32;
        mean.iter_mut().for_each(|m| *m *= scale);
    }
    out.push(others.len() as f32 / COUNT_SCALE);
}

/// The critic: two tanh layers and a linear output, `[N, central_state_dim]` → `[N]`.
#[derive(Debug)]
pub(super) struct CentralCritic {
    fc1: nn::Linear,
    fc2: nn::Linear,
    out: nn::Linear,
}

impl CentralCritic {
    /// Parameters under `path` (named `central_critic.*` by [`CentralCritic::named_parameters`]).
    pub(super) fn new(path: &nn::Path, obs_dim: usize, hidden: usize) -> Self {
        let (input, hidden) = (central_state_dim(obs_dim) as i64, hidden as i64);
        Self {
            fc1: nn::linear(path / "fc1", input, hidden, Default::default()),
            fc2: nn::linear(path / "fc2", hidden, hidden, Default::default()),
            out: nn::linear(path / "out", hidden, 1, Default::default()),
        }
    }

    pub(super) fn forward(&self, state: &Tensor) -> Tensor {
        state
            .apply(&self.fc1)
            .tanh()
            .apply(&self.fc2)
            .tanh()
            .apply(&self.out)
            .squeeze_dim(-1)
    }

    /// Every parameter with its checkpoint name.
    pub(super) fn named_parameters(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (layer, linear) in [("fc1", &self.fc1), ("fc2", &self.fc2), ("out", &self.out)] {
            out.push((
                format!("central_critic.{layer}.weight"),
                linear.ws.shallow_clone(),
            ));
            if let Some(b) = &linear.bs {
                out.push((format!("central_critic.{layer}.bias"), b.shallow_clone()));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk() -> TrajectoryChunk {
        // 1 step, 3 slots, obs_dim 2; slots 0 and 2 act.
        TrajectoryChunk {
            task_id: 0,
            chunk_index: 0,
            policy_version: 0,
            steps: 1,
            n_vessels: 3,
            obs_dim: 2,
            hidden: 1,
            h0: vec![0.0; 3],
            obs: vec![1.0, 2.0, 9.0, 9.0, 3.0, -4.0],
            prev_action: vec![-1; 3],
            prev_reward: vec![0.0; 3],
            prev_done: vec![0.0; 3],
            comm_mask: vec![0.0; 9],
            active: vec![1.0, 0.0, 1.0],
            action: vec![0, -1, 1],
            behaviour_log_prob: vec![0.0; 3],
            behaviour_value: vec![0.0; 3],
            reward: vec![0.0; 3],
            done: vec![0.0; 3],
        }
    }

    #[test]
    fn the_global_state_pools_the_other_acting_vessels_only() {
        let c = chunk();
        let mut s = Vec::new();
        central_state(&c, 0, 0, &mut s);
        // own, mean of slot 2 alone, max of slot 2 alone, one other / 4; slot 1 (scripted) out.
        assert_eq!(s, vec![1.0, 2.0, 3.0, -4.0, 3.0, -4.0, 0.25]);
        s.clear();
        central_state(&c, 0, 2, &mut s);
        assert_eq!(s, vec![3.0, -4.0, 1.0, 2.0, 1.0, 2.0, 0.25]);
        assert_eq!(s.len(), central_state_dim(2));
    }

    #[test]
    fn a_lone_vessel_sees_zeros_for_the_others() {
        let mut c = chunk();
        c.active = vec![1.0, 0.0, 0.0];
        let mut s = Vec::new();
        central_state(&c, 0, 0, &mut s);
        assert_eq!(s, vec![1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn the_two_acting_vessels_pool_mean_and_max() {
        let mut c = chunk();
        c.active = vec![1.0, 1.0, 1.0];
        let mut s = Vec::new();
        central_state(&c, 0, 1, &mut s);
        assert_eq!(&s[..2], &[9.0, 9.0]);
        assert_eq!(&s[2..4], &[2.0, -1.0]); // mean of (3, -4) and (1, 2)
        assert_eq!(&s[4..6], &[3.0, 2.0]); // max
        assert_eq!(s[6], 0.5);
    }
}

/// The centralised critic and MA2CL inside the learner's update.
#[cfg(test)]
mod learner_tests {
    use super::super::tests_support::{batch, model};
    use super::super::{Learner, LearnerConfig};

    fn learner(extra: &str) -> Learner {
        let config: LearnerConfig = toml::from_str(&format!(
            "minibatch_chunks = 4\nepochs = 2\nouter = {{ kind = \"inner_only\" }}\n{extra}"
        ))
        .unwrap();
        Learner::new(model(), config, 5).unwrap()
    }

    fn host(l: &Learner, prefix: &str) -> Vec<Vec<f32>> {
        l.adam
            .params
            .iter()
            .filter(|(n, _, _)| n.starts_with(prefix))
            .map(|(_, p, _)| Vec::<f32>::try_from(&p.flatten(0, -1)).unwrap())
            .collect()
    }

    #[test]
    fn the_centralised_critic_learns_in_place_of_the_shared_head() {
        let mut l = learner("critic = { kind = \"centralised\", hidden = 16 }");
        let plain = learner("");
        // The policy starts from the same weights as with the shared critic.
        assert_eq!(host(&l, "encoder"), host(&plain, "encoder"));
        assert_eq!(host(&l, "policy_head"), host(&plain, "policy_head"));
        let (critic0, head0, actor0) = (
            host(&l, "central_critic"),
            host(&l, "value_head"),
            host(&l, "policy_head"),
        );
        assert_eq!(critic0.len(), 6);
        let first = l.update(&batch(0), 0.0).unwrap();
        let mut last = first.clone();
        for _ in 0..20 {
            last = l.update(&batch(0), 0.0).unwrap();
        }
        assert_ne!(host(&l, "central_critic"), critic0);
        assert_ne!(host(&l, "policy_head"), actor0);
        // Neither the value loss nor the gate's reach the shared head.
        assert_eq!(host(&l, "value_head"), head0);
        assert_eq!(first.gate_loss, 0.0);
        assert!(
            last.value_loss < 0.5 * first.value_loss,
            "{} -> {}",
            first.value_loss,
            last.value_loss
        );
    }

    #[test]
    fn the_centralised_critic_and_ma2cl_are_checkpointed() {
        let extra = "critic = { kind = \"centralised\", hidden = 16 }\nma2cl = { coef = 0.5 }";
        let mut a = learner(extra);
        let stats = a.update(&batch(0), 0.0).unwrap();
        assert!(stats.ma2cl_loss > 0.0, "{stats:?}");
        let dir = tempfile::tempdir().unwrap();
        a.save(dir.path()).unwrap();
        let mut b = learner(extra);
        assert_ne!(host(&b, "central_critic"), host(&a, "central_critic"));
        b.load(dir.path()).unwrap();
        for prefix in ["central_critic", "ma2cl", "encoder"] {
            assert_eq!(host(&b, prefix), host(&a, prefix), "{prefix}");
        }
    }

    #[test]
    fn ma2cl_moves_the_encoder_differently_and_its_weight_zero_does_not() {
        let mut plain = learner("");
        let mut zero = learner("ma2cl = { coef = 0.0 }");
        let mut on = learner("ma2cl = { coef = 1.0 }");
        for l in [&mut plain, &mut zero, &mut on] {
            l.update(&batch(0), 0.0).unwrap();
        }
        // Weight 0: the same update as without MA2CL (its draws do not touch the shuffling
        // stream).
        assert_eq!(host(&zero, "encoder"), host(&plain, "encoder"));
        assert_ne!(host(&on, "encoder"), host(&plain, "encoder"));
    }

    #[test]
    fn a_noisy_actor_learns_its_noise_scales_from_the_behaviour_noise() {
        use sacmrl_infer::ModelConfig;
        let config: LearnerConfig =
            toml::from_str("minibatch_chunks = 4\nepochs = 2\nouter = { kind = \"inner_only\" }")
                .unwrap();
        let noisy = ModelConfig {
            noisy_actor: true,
            attention_heads: 2,
            ..model()
        };
        let mut l = Learner::new(noisy, config, 5).unwrap();
        let (w0, b0) = (
            host(&l, "policy_head.weight_sigma"),
            host(&l, "policy_head.bias_sigma"),
        );
        assert_eq!((w0.len(), b0.len()), (1, 1));
        l.update(&batch(0), 0.0).unwrap();
        assert_ne!(host(&l, "policy_head.weight_sigma"), w0);
        assert_ne!(host(&l, "policy_head.bias_sigma"), b0);
        // The noise scales are exported with the policy, for the workers.
        let w = l.weights().unwrap();
        assert!(w.tensors.contains_key("policy_head.weight_sigma"));
        // Each entry of a minibatch carries the noise its worker drew: that of its chunk's
        // task and its vessel slot.
        let b = batch(0);
        let ids: Vec<(usize, usize)> = b
            .iter()
            .enumerate()
            .flat_map(|(mi, m)| (0..m.chunks.len()).map(move |ci| (mi, ci)))
            .collect();
        let len = b
            .iter()
            .flat_map(|m| &m.chunks)
            .map(|c| c.steps)
            .max()
            .unwrap();
        let mb = l.minibatch(&b, &ids, None, None, len, true);
        let noise = mb.actor_noise.as_ref().unwrap();
        let input = Vec::<f32>::try_from(&noise.input.flatten(0, -1)).unwrap();
        let h = l.model_config().gru_hidden;
        assert_eq!(input.len(), mb.entry_source.len() * h);
        for (e, &(bi, k)) in mb.entry_source.iter().enumerate() {
            let c = &b[ids[bi].0].chunks[ids[bi].1];
            let expected = sacmrl_infer::actor_noise(c.task_id, k % c.n_vessels, h, 5);
            assert_eq!(&input[e * h..(e + 1) * h], expected.input.as_slice());
        }
    }

    #[test]
    fn trpo_refuses_the_centralised_critic_and_ma2cl() {
        for extra in ["critic = { kind = \"centralised\" }", "ma2cl = {}"] {
            let config: Result<LearnerConfig, _> = toml::from_str(&format!(
                "outer = {{ kind = \"inner_only\" }}\npolicy_update = {{ kind = \"trpo\" }}\n{extra}"
            ));
            assert!(config.unwrap().validate().is_err(), "{extra}");
        }
    }
}
