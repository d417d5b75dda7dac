//! MA2CL's auxiliary loss (`[learner] ma2cl`, Song et al., IJCAI 2023): masked-agent latent
//! reconstruction with a contrastive objective, on the policy's own encoder.
//!
//! At every (environment, step) of a minibatch where at least one policy vessel acts:
//! 1. Tokens: each acting vessel's thought (the encoder's output, with gradient), a share
//!    `mask_share` of them (at least one) replaced by a learned mask token; plus a linear
//!    embedding of the action the vessel took, masked or not.
//! 2. Reconstruction: one attention layer over the acting vessels of that environment and
//!    step (scaled dot product, residual), then a residual two-layer perceptron, then a
//!    two-layer predictor.
//! 3. Loss: InfoNCE over cosine similarities at temperature τ between each masked vessel's
//!    reconstruction and its true thought, held without gradient; the other masked entries
//!    of the minibatch (at most `max_entries`, a random subset) are the negatives.
//!
//! Where the original leaves this open or differs, what is chosen here: MA2CL masks agents'
//! observations and compares with a momentum (EMA) target encoder; here the thought is masked
//! and the target is the online encoder's thought without gradient (SimSiam's stop-gradient),
//! so that the learner keeps no state outside its optimiser's. With one acting vessel (the
//! crossing task) the reconstruction sees only the mask token and the action: the loss then
//! asks the encoder for thoughts that the vessel's own action predicts.

use rand::Rng as _;
use rand::seq::SliceRandom as _;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor, nn};

use super::Ma2clConfig;

/// Attention scores of vessels that do not act (finite, see the model's `MASKED_SCORE`).
const MASKED_SCORE: f64 = -1e9;

/// The reconstruction network: mask token, action embedding, attention, perceptron, predictor.
#[derive(Debug)]
pub(super) struct Ma2cl {
    mask_token: Tensor,
    action: nn::Linear,
    query: nn::Linear,
    key: nn::Linear,
    value: nn::Linear,
    mlp1: nn::Linear,
    mlp2: nn::Linear,
    predictor1: nn::Linear,
    predictor2: nn::Linear,
    n_actions: i64,
    device: Device,
}

impl Ma2cl {
    /// Parameters under `path` for thoughts of `thought_dim` and `n_actions` actions.
    pub(super) fn new(path: &nn::Path, thought_dim: usize, n_actions: usize) -> Self {
        let t = thought_dim as i64;
        let no_bias = nn::LinearConfig {
            bias: false,
            ..Default::default()
        };
        Self {
            mask_token: path.var(
                "mask_token",
                &[t],
                nn::Init::Randn {
                    mean: 0.0,
                    stdev: 0.1,
                },
            ),
            action: nn::linear(path / "action", n_actions as i64, t, no_bias),
            query: nn::linear(path / "query", t, t, no_bias),
            key: nn::linear(path / "key", t, t, no_bias),
            value: nn::linear(path / "value", t, t, no_bias),
            mlp1: nn::linear(path / "mlp1", t, t, Default::default()),
            mlp2: nn::linear(path / "mlp2", t, t, Default::default()),
            predictor1: nn::linear(path / "predictor1", t, t, Default::default()),
            predictor2: nn::linear(path / "predictor2", t, t, Default::default()),
            n_actions: n_actions as i64,
            device: path.device(),
        }
    }

    /// Every parameter with its checkpoint name.
    pub(super) fn named_parameters(&self) -> Vec<(String, Tensor)> {
        let mut out = vec![(
            "ma2cl.mask_token".to_string(),
            self.mask_token.shallow_clone(),
        )];
        for (name, linear) in [
            ("action", &self.action),
            ("query", &self.query),
            ("key", &self.key),
            ("value", &self.value),
            ("mlp1", &self.mlp1),
            ("mlp2", &self.mlp2),
            ("predictor1", &self.predictor1),
            ("predictor2", &self.predictor2),
        ] {
            out.push((format!("ma2cl.{name}.weight"), linear.ws.shallow_clone()));
            if let Some(b) = &linear.bs {
                out.push((format!("ma2cl.{name}.bias"), b.shallow_clone()));
            }
        }
        out
    }

    /// The loss on `thought` `[S, B, V, T]` with `slot_action` the action of each slot
    /// (`[S, B, V]` row-major, −1 where the slot does not act); `None` when fewer than two
    /// entries are masked (no negatives). Masks and the subset are drawn from `rng`.
    pub(super) fn loss(
        &self,
        thought: &Tensor,
        slot_action: &[i64],
        config: &Ma2clConfig,
        rng: &mut ChaCha8Rng,
    ) -> Option<Tensor> {
        let size = thought.size();
        let (v, t) = (size[2] as usize, size[3]);
        let n_groups = slot_action.len() / v.max(1);
        // Groups (environment, step) with an acting vessel; masks drawn per acting vessel.
        let (mut groups, mut masked, mut acting, mut actions) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for g in 0..n_groups {
            let row = &slot_action[g * v..(g + 1) * v];
            let on: Vec<usize> = (0..v).filter(|&s| row[s] >= 0).collect();
            if on.is_empty() {
                continue;
            }
            let mut m = vec![false; v];
            for &s in &on {
                m[s] = rng.random::<f64>() < config.mask_share;
            }
            if !m.iter().any(|&x| x) {
                m[on[rng.random_range(0..on.len())]] = true;
            }
            groups.push(g as i64);
            for s in 0..v {
                masked.push(if m[s] { 1f32 } else { 0.0 });
                acting.push(row[s] >= 0);
                actions.push(row[s]);
            }
        }
        let mut masked_entries: Vec<i64> = masked
            .iter()
            .enumerate()
            .filter(|(_, m)| **m > 0.5)
            .map(|(i, _)| i as i64)
            .collect();
        if masked_entries.len() < 2 {
            return None;
        }
        masked_entries.shuffle(rng);
        masked_entries.truncate(config.max_entries);
        let dev = self.device;
        let gk = groups.len() as i64;
        let vk = v as i64;
        let tokens = thought
            .reshape([n_groups as i64, vk, t])
            .index_select(0, &Tensor::from_slice(&groups).to_device(dev)); // [G, V, T]
        let mask = Tensor::from_slice(&masked).view([gk, vk, 1]).to_device(dev);
        let classes = Tensor::arange(self.n_actions, (Kind::Int64, dev));
        let one_hot = Tensor::from_slice(&actions)
            .view([gk, vk, 1])
            .to_device(dev)
            .eq_tensor(&classes)
            .to_kind(Kind::Float); // [G, V, A], zeros where not acting
        let keep: Tensor = 1.0 - &mask;
        let x: Tensor = &tokens * &keep + &self.mask_token * &mask + one_hot.apply(&self.action);
        let allowed = Tensor::from_slice(&acting).view([gk, 1, vk]).to_device(dev); // keys
        let (q, k, val) = (
            x.apply(&self.query),
            x.apply(&self.key),
            x.apply(&self.value),
        );
        // Elementwise products: a handful of vessels (see the model's attention).
        let scores = (q.unsqueeze(2) * k.unsqueeze(1)).sum_dim_intlist(-1, false, Kind::Float)
            / (t as f64).sqrt(); // [G, V, V]
        let weights = scores
            .masked_fill(&allowed.logical_not(), MASKED_SCORE)
            .softmax(-1, Kind::Float); // every group has an acting key
        let context =
            (weights.unsqueeze(-1) * val.unsqueeze(1)).sum_dim_intlist(2, false, Kind::Float);
        let h = &x + context;
        let h = &h + h.apply(&self.mlp1).relu().apply(&self.mlp2);
        let prediction = h.apply(&self.predictor1).relu().apply(&self.predictor2);
        let index = Tensor::from_slice(&masked_entries).to_device(dev);
        let normalise = |x: &Tensor| {
            let norm = x.norm_scalaropt_dim(2.0, [-1], true).clamp_min(1e-6);
            x / norm
        };
        let p = normalise(&prediction.reshape([gk * vk, t]).index_select(0, &index));
        let z = normalise(
            &tokens
                .detach()
                .reshape([gk * vk, t])
                .index_select(0, &index),
        );
        let logits = p.matmul(&z.transpose(0, 1)) / config.temperature;
        let labels = Tensor::arange(masked_entries.len() as i64, (Kind::Int64, dev));
        Some(logits.cross_entropy_for_logits(&labels))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use tch::nn::OptimizerConfig as _;

    fn setup() -> (nn::VarStore, Ma2cl) {
        let vs = nn::VarStore::new(Device::Cpu);
        let m = crate::with_seeded_torch_rng(3, || Ma2cl::new(&(vs.root() / "ma2cl"), 8, 5));
        (vs, m)
    }

    fn thought(seed: i64) -> Tensor {
        crate::with_seeded_torch_rng(seed, || {
            Tensor::randn([4, 2, 3, 8], (Kind::Float, Device::Cpu))
        })
        .set_requires_grad(true)
    }

    /// [S = 4, B = 2, V = 3]: slots 0 and 1 act everywhere, slot 2 never; one group is empty.
    fn actions() -> Vec<i64> {
        let mut a = Vec::new();
        for g in 0..8 {
            if g == 5 {
                a.extend([-1, -1, -1]);
            } else {
                a.extend([(g % 5) as i64, ((g + 2) % 5) as i64, -1]);
            }
        }
        a
    }

    #[test]
    fn the_loss_is_finite_and_reaches_the_encoder_and_every_parameter() {
        let (_vs, m) = setup();
        let th = thought(1);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let loss = m
            .loss(&th, &actions(), &Ma2clConfig::default(), &mut rng)
            .expect("enough masked entries");
        let value = loss.double_value(&[]);
        assert!(value.is_finite() && value > 0.0, "{value}");
        loss.backward();
        let g = th.grad();
        // The never-acting slot 2 gets no gradient; acting slots do (as tokens or targets).
        assert_eq!(
            g.narrow(2, 2, 1).abs().sum(Kind::Double).double_value(&[]),
            0.0
        );
        assert!(g.narrow(2, 0, 2).abs().sum(Kind::Double).double_value(&[]) > 0.0);
        for (name, p) in m.named_parameters() {
            let gp = p.grad();
            assert!(gp.defined(), "{name} has no gradient");
            assert!(gp.abs().sum(Kind::Double).double_value(&[]) > 0.0, "{name}");
        }
    }

    #[test]
    fn the_same_stream_gives_the_same_loss_and_a_lone_entry_none() {
        let (_vs, m) = setup();
        let th = thought(2);
        let c = Ma2clConfig::default();
        let a = m
            .loss(&th, &actions(), &c, &mut ChaCha8Rng::seed_from_u64(1))
            .unwrap();
        let b = m
            .loss(&th, &actions(), &c, &mut ChaCha8Rng::seed_from_u64(1))
            .unwrap();
        assert_eq!(a.double_value(&[]), b.double_value(&[]));
        // One acting vessel in one group: one masked entry, no negatives.
        let mut lone = vec![-1i64; 24];
        lone[0] = 2;
        assert!(
            m.loss(&th, &lone, &c, &mut ChaCha8Rng::seed_from_u64(1))
                .is_none()
        );
    }

    #[test]
    fn learning_the_reconstruction_lowers_the_loss() {
        // Thoughts that are a function of the action: the reconstruction can learn them.
        let (vs, m) = setup();
        let a = actions();
        let table =
            crate::with_seeded_torch_rng(5, || Tensor::randn([5, 8], (Kind::Float, Device::Cpu)));
        let idx = Tensor::from_slice(&a.iter().map(|&x| x.max(0)).collect::<Vec<_>>());
        let th = table.index_select(0, &idx).view([4, 2, 3, 8]);
        let c = Ma2clConfig {
            mask_share: 1.0,
            ..Default::default()
        };
        let mut opt = nn::Adam::default().build(&vs, 1e-2).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let first = m.loss(&th, &a, &c, &mut rng).unwrap().double_value(&[]);
        for _ in 0..200 {
            let l = m.loss(&th, &a, &c, &mut rng).unwrap();
            opt.backward_step(&l);
        }
        let last = m.loss(&th, &a, &c, &mut rng).unwrap().double_value(&[]);
        // Entries with the same action have the same target, so the floor is above 0.
        assert!(last < 0.75 * first, "{first} -> {last}");
    }
}
