//! Parity of the tch policy network (`sacmrl_learner::model`) and its pure-Rust twin
//! (`sacmrl_infer::Policy`) over chained recurrent steps, and the weights file round trip.

use sacmrl_infer::{InferError, Policy, PolicyWeights, StepOutputs};
use sacmrl_learner::model::{ModelConfig, PolicyNet, SequenceInputs, StepInputs};
use tch::{Device, Kind, Tensor, nn};

const N_ENVS: i64 = 4;
const N_VESSELS: i64 = 5;
const N_STEPS: i64 = 6;
const TOLERANCE: f32 = 1e-5;

fn config() -> ModelConfig {
    ModelConfig::with_defaults(52)
}

/// A seeded network whose gate weights are scaled up 4× so the gate probabilities spread
/// away from 0.5 (both decisions occur, and none sits on the threshold), and whose actor head
/// is scaled up 100× from its near-uniform initialisation so the logits are O(1) and their
/// comparison means something.
fn network() -> (nn::VarStore, PolicyNet) {
    network_for(config())
}

/// MSCCADRL's network: four attention heads and a NoisyNet actor head.
fn msccadrl_config() -> ModelConfig {
    ModelConfig {
        attention_heads: 4,
        noisy_actor: true,
        ..config()
    }
}

fn network_for(config: ModelConfig) -> (nn::VarStore, PolicyNet) {
    let vs = nn::VarStore::new(Device::Cpu);
    let mut net = sacmrl_learner::with_seeded_torch_rng(20240611, || {
        PolicyNet::new(&vs.root(), config).unwrap()
    });
    let mut weights = net.export_weights(5).unwrap();
    for value in &mut weights.tensors.get_mut("gate.weight").unwrap().data {
        *value *= 4.0;
    }
    for value in &mut weights.tensors.get_mut("policy_head.weight").unwrap().data {
        *value *= 100.0;
    }
    net.load_weights(&weights).unwrap();
    (vs, net)
}

/// `[S, B, V, V]` comm masks: random links, never to oneself; in env 0 vessel 0 is isolated
/// (hears nobody, heard by nobody) and env 1 has no links at all.
fn comm_masks() -> Tensor {
    let random = Tensor::rand(
        [N_STEPS, N_ENVS, N_VESSELS, N_VESSELS],
        (Kind::Float, Device::Cpu),
    )
    .lt(0.6)
    .to_kind(Kind::Float);
    let not_self = Tensor::ones([N_VESSELS, N_VESSELS], (Kind::Float, Device::Cpu))
        - Tensor::eye(N_VESSELS, (Kind::Float, Device::Cpu));
    let keep = Tensor::ones(
        [N_STEPS, N_ENVS, N_VESSELS, N_VESSELS],
        (Kind::Float, Device::Cpu),
    );
    let _ = keep.select(1, 0).select(1, 0).fill_(0.0);
    let _ = keep.select(1, 0).select(2, 0).fill_(0.0);
    let _ = keep.select(1, 1).fill_(0.0);
    let masks = random * not_self * keep;
    let links = |t: Tensor| t.sum(Kind::Float).double_value(&[]);
    assert_eq!(links(masks.select(1, 1)), 0.0);
    assert_eq!(links(masks.select(1, 0).select(1, 0)), 0.0);
    assert_eq!(links(masks.select(1, 0).select(2, 0)), 0.0);
    assert!(links(masks.select(1, 2)) > 0.0);
    masks
}

/// Random inputs, the same in every run (drawn from a seeded generator no other test of
/// this binary draws from at the same time).
fn sequence_inputs() -> SequenceInputs {
    sacmrl_learner::with_seeded_torch_rng(7, draw_sequence_inputs)
}

fn draw_sequence_inputs() -> SequenceInputs {
    let options = (Kind::Float, Device::Cpu);
    SequenceInputs {
        obs: Tensor::randn([N_STEPS, N_ENVS, N_VESSELS, 52], options),
        // -1 (no previous action) through 4.
        prev_action: Tensor::randint_low(
            -1,
            5,
            [N_STEPS, N_ENVS, N_VESSELS],
            (Kind::Int64, Device::Cpu),
        ),
        prev_reward: Tensor::randn([N_STEPS, N_ENVS, N_VESSELS], options),
        prev_done: Tensor::rand([N_STEPS, N_ENVS, N_VESSELS], options)
            .lt(0.2)
            .to_kind(Kind::Float),
        comm_mask: comm_masks(),
    }
}

fn to_vec_f32(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(&t.to_kind(Kind::Float).contiguous().view([-1])).unwrap()
}

fn to_vec_i64(t: &Tensor) -> Vec<i64> {
    Vec::<i64>::try_from(&t.contiguous().view([-1])).unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn pure_rust_policy_matches_tch_over_chained_steps() {
    chained_parity(config());
}

#[test]
fn multi_head_attention_matches_tch_over_chained_steps() {
    chained_parity(msccadrl_config());
}

/// A NoisyNet head's noise: the worker's logits (`Policy::add_actor_noise`) equal the
/// learner's (`forward_acting` with the same `actor_noise` draws), and the noise moves them.
#[test]
fn noisy_actor_logits_match_tch() {
    use sacmrl_learner::model::{ActingNoise, ActingPlan};
    let (_vs, net) = network_for(msccadrl_config());
    let inputs = sequence_inputs();
    let first = inputs.step(0);
    let one = |t: &Tensor| t.unsqueeze(0);
    let seq = SequenceInputs {
        obs: one(&first.obs),
        prev_action: one(&first.prev_action),
        prev_reward: one(&first.prev_reward),
        prev_done: one(&first.prev_done),
        comm_mask: one(&first.comm_mask),
    };
    let n = (N_ENVS * N_VESSELS) as usize;
    let (hidden, n_actions) = (config().gru_hidden, config().n_actions);
    let h0 = net.initial_hidden(N_ENVS, N_VESSELS);
    let rows: Vec<i64> = (0..n as i64).collect();
    let plan = ActingPlan::new(1, &rows, &vec![true; n]);
    let noise: Vec<sacmrl_infer::ActorNoise> = (0..n)
        .map(|slot| sacmrl_infer::actor_noise(42, slot % N_VESSELS as usize, hidden, n_actions))
        .collect();
    let flat = |f: &dyn Fn(&sacmrl_infer::ActorNoise) -> &Vec<f32>, width: usize| {
        let v: Vec<f32> = noise.iter().flat_map(|x| f(x).clone()).collect();
        Tensor::from_slice(&v).view([n as i64, width as i64])
    };
    let acting_noise = ActingNoise {
        input: flat(&|x| &x.input, hidden),
        output: flat(&|x| &x.output, n_actions),
    };
    let tch_noisy = tch::no_grad(|| {
        net.forward_acting(&seq, &h0, &plan, Some(&acting_noise))
            .unwrap()
    });
    let tch_mean = tch::no_grad(|| net.forward_acting(&seq, &h0, &plan, None).unwrap());

    let policy = Policy::new(&net.export_weights(3).unwrap()).unwrap();
    let (obs, prev_action, prev_reward, prev_done, comm_mask) = (
        to_vec_f32(&first.obs),
        to_vec_i64(&first.prev_action),
        to_vec_f32(&first.prev_reward),
        to_vec_f32(&first.prev_done),
        to_vec_f32(&first.comm_mask),
    );
    let step_inputs = sacmrl_infer::StepInputs {
        n_envs: N_ENVS as usize,
        n_vessels: N_VESSELS as usize,
        obs: &obs,
        prev_action: &prev_action,
        prev_reward: &prev_reward,
        prev_done: &prev_done,
        comm_mask: &comm_mask,
    };
    let mut out = StepOutputs::new();
    policy
        .forward_step(&step_inputs, &policy.initial_hidden(n), &mut out)
        .unwrap();
    let mean = out.logits().to_vec();
    assert!(max_abs_diff(&mean, &to_vec_f32(&tch_mean.logits)) <= TOLERANCE);
    for (slot, noise) in noise.iter().enumerate() {
        policy.add_actor_noise(&mut out, slot, noise);
    }
    let noisy_diff = max_abs_diff(out.logits(), &to_vec_f32(&tch_noisy.logits));
    assert!(
        noisy_diff <= TOLERANCE,
        "noisy logits differ by {noisy_diff}"
    );
    assert!(
        max_abs_diff(out.logits(), &mean) > 1e-3,
        "the noise did not move the logits"
    );
}

fn chained_parity(config: ModelConfig) {
    let (_vs, net) = network_for(config.clone());
    let inputs = sequence_inputs();
    let h0 = sacmrl_learner::with_seeded_torch_rng(8, || {
        Tensor::randn(
            [N_ENVS, N_VESSELS, config.gru_hidden as i64],
            (Kind::Float, Device::Cpu),
        ) * 0.5
    });
    let reference = tch::no_grad(|| net.forward_sequence(&inputs, &h0).unwrap());

    let policy = Policy::new(&net.export_weights(5).unwrap()).unwrap();
    let mut out = StepOutputs::new();
    let mut h = to_vec_f32(&h0);
    let (mut gates_on, mut gates_off) = (0, 0);
    for t in 0..N_STEPS {
        let step = inputs.step(t);
        let obs = to_vec_f32(&step.obs);
        let prev_action = to_vec_i64(&step.prev_action);
        let prev_reward = to_vec_f32(&step.prev_reward);
        let prev_done = to_vec_f32(&step.prev_done);
        let comm_mask = to_vec_f32(&step.comm_mask);
        let step_inputs = sacmrl_infer::StepInputs {
            n_envs: N_ENVS as usize,
            n_vessels: N_VESSELS as usize,
            obs: &obs,
            prev_action: &prev_action,
            prev_reward: &prev_reward,
            prev_done: &prev_done,
            comm_mask: &comm_mask,
        };
        policy.forward_step(&step_inputs, &h, &mut out).unwrap();

        let gate_prob = to_vec_f32(&reference.gate_prob.get(t));
        assert!(
            gate_prob.iter().all(|p| (p - 0.5).abs() > 1e-4),
            "step {t}: a gate probability is within 1e-4 of the threshold, parity is undefined"
        );
        assert_eq!(
            out.gate_on(),
            to_vec_f32(&reference.gate_on.get(t)),
            "step {t}"
        );
        gates_on += out.gate_on().iter().filter(|&&g| g == 1.0).count();
        gates_off += out.gate_on().iter().filter(|&&g| g == 0.0).count();

        let diffs = [
            (
                "logits",
                max_abs_diff(out.logits(), &to_vec_f32(&reference.logits.get(t))),
            ),
            (
                "value",
                max_abs_diff(out.value(), &to_vec_f32(&reference.value.get(t))),
            ),
            ("gate_prob", max_abs_diff(out.gate_prob(), &gate_prob)),
            (
                "h_next",
                max_abs_diff(out.h_next(), &to_vec_f32(&reference.hidden.get(t))),
            ),
        ];
        eprintln!("step {t}: max abs differences {diffs:?}");
        for (name, diff) in diffs {
            assert!(diff <= TOLERANCE, "step {t}: {name} differs by {diff}");
        }
        // Each side carries its own state: errors would accumulate over the chain.
        h.copy_from_slice(out.h_next());
    }
    assert!(
        gates_on > 0 && gates_off > 0,
        "on {gates_on}, off {gates_off}"
    );
}

#[test]
fn communication_changes_the_pure_rust_outputs() {
    // Guards the parity test against passing with attention silently disabled on both sides.
    let (_vs, net) = network();
    let inputs = sequence_inputs();
    let step = inputs.step(0);
    let policy = Policy::new(&net.export_weights(0).unwrap()).unwrap();
    let obs = to_vec_f32(&step.obs);
    let prev_action = to_vec_i64(&step.prev_action);
    let prev_reward = to_vec_f32(&step.prev_reward);
    let prev_done = to_vec_f32(&step.prev_done);
    let comm_mask = to_vec_f32(&step.comm_mask);
    let no_links = vec![0.0; comm_mask.len()];
    let h = policy.initial_hidden((N_ENVS * N_VESSELS) as usize);
    let run = |mask: &[f32]| {
        let mut out = StepOutputs::new();
        let step_inputs = sacmrl_infer::StepInputs {
            n_envs: N_ENVS as usize,
            n_vessels: N_VESSELS as usize,
            obs: &obs,
            prev_action: &prev_action,
            prev_reward: &prev_reward,
            prev_done: &prev_done,
            comm_mask: mask,
        };
        policy.forward_step(&step_inputs, &h, &mut out).unwrap();
        out.h_next().to_vec()
    };
    assert!(max_abs_diff(&run(&comm_mask), &run(&no_links)) > 1e-3);
}

#[test]
fn step_inputs_from_tch_match_the_sequence_slices() {
    // forward_step on a hand-built StepInputs equals forward_sequence's first step.
    let (_vs, net) = network();
    let inputs = sequence_inputs();
    let h0 = net.initial_hidden(N_ENVS, N_VESSELS);
    let sequence = tch::no_grad(|| net.forward_sequence(&inputs, &h0).unwrap());
    let first = inputs.step(0);
    let step = StepInputs {
        obs: first.obs.copy(),
        prev_action: first.prev_action.copy(),
        prev_reward: first.prev_reward.copy(),
        prev_done: first.prev_done.copy(),
        comm_mask: first.comm_mask.copy(),
    };
    let out = tch::no_grad(|| net.forward_step(&step, &h0).unwrap());
    assert!(
        max_abs_diff(
            &to_vec_f32(&out.logits),
            &to_vec_f32(&sequence.logits.get(0))
        ) == 0.0
    );
}

#[test]
fn weights_bytes_round_trip_is_identity() {
    let (_vs, net) = network();
    let weights = net.export_weights(77).unwrap();
    let bytes = weights.to_bytes();
    let decoded = PolicyWeights::from_bytes(&bytes).unwrap();
    assert_eq!(decoded, weights);
    assert_eq!(decoded.to_bytes(), bytes);

    let dir = tempfile_dir();
    let path = dir.join("policy-77.sacmrlw");
    weights.write_to(&path).unwrap();
    let read = PolicyWeights::read_from(&path).unwrap();
    assert_eq!(read.policy_version, 77);
    assert_eq!(read.to_bytes(), bytes);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn truncated_and_bad_magic_files_are_rejected() {
    let (_vs, net) = network();
    let bytes = net.export_weights(1).unwrap().to_bytes();
    for cut in [0, 7, 12, 15, 16, 100, bytes.len() / 2, bytes.len() - 1] {
        let error = PolicyWeights::from_bytes(&bytes[..cut]).unwrap_err();
        assert!(
            matches!(
                error,
                InferError::Truncated { .. } | InferError::Header { .. }
            ),
            "cut at {cut}: {error}"
        );
    }
    let mut bad_magic = bytes.clone();
    bad_magic[..8].copy_from_slice(b"PYTORCH\0");
    let error = PolicyWeights::from_bytes(&bad_magic).unwrap_err();
    assert!(matches!(error, InferError::BadMagic { .. }), "{error}");
}

/// A fresh directory under the system temp dir, unique per process and test.
fn tempfile_dir() -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("sacmrl-parity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
