//! The pure-Rust policy network (`sacmrl-infer`) on numpy arrays, and `Agent`, which drives a
//! `Sim`'s policy vessels as `sacmrl simulate` and `sacmrl eval` do.

use std::path::{Path, PathBuf};

use numpy::ndarray::{Array2, Array3, ArrayD, IxDyn};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDyn, PyReadonlyArray2, PyReadonlyArray3,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sacmrl_config::TrainConfig;
use sacmrl_infer::{Policy, PolicyWeights, StepInputs, StepOutputs, greedy_action, sample_action};
use sacmrl_rollout::{ActionSelection, PolicyChooser, WorkerConfig};
use sacmrl_sim::episode::ActionChooser;
use sacmrl_sim::{BatchEnv, StepOutput};

use crate::value_error;

/// The weights file and config file of a checkpoint path, as `sacmrl eval --checkpoint`
/// reads them: a `.sacmrlw` file (no config), a checkpoint directory (`policy.sacmrlw`,
/// `config.toml`, as the shipped `policies/*`) or a run directory (its `checkpoint/`).
fn checkpoint_files(path: &Path) -> (PathBuf, Option<PathBuf>) {
    if path.is_file() {
        return (path.to_path_buf(), None);
    }
    let policy_only = path.join("policy.sacmrlw").exists() && !path.join("checkpoint").is_dir();
    let dir = if path.join("learner.ot").exists() || policy_only {
        path.to_path_buf()
    } else {
        path.join("checkpoint")
    };
    (dir.join("policy.sacmrlw"), Some(dir.join("config.toml")))
}

/// A trained policy run by the pure-Rust network.
#[pyclass(module = "sacmrl._core")]
pub struct RustPolicy {
    weights: PolicyWeights,
    policy: Policy,
    out: StepOutputs,
    config: Option<TrainConfig>,
    config_file: Option<PathBuf>,
}

#[pymethods]
impl RustPolicy {
    /// Loads a checkpoint: a run or checkpoint directory, or a `.sacmrlw` weights file.
    #[new]
    fn new(checkpoint: PathBuf) -> PyResult<Self> {
        let (weights_file, config_file) = checkpoint_files(&checkpoint);
        let weights = PolicyWeights::read_from(&weights_file).map_err(value_error)?;
        let config = match &config_file {
            Some(f) => Some(TrainConfig::load(f).map_err(value_error)?),
            None => None,
        };
        let policy = Policy::new(&weights).map_err(value_error)?;
        Ok(Self {
            weights,
            policy,
            out: StepOutputs::new(),
            config,
            config_file,
        })
    }

    /// The architecture: obs_dim, n_actions, encoder_hidden, thought_dim, gru_hidden,
    /// attention_dim.
    fn model_config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.weights.config;
        let d = PyDict::new(py);
        d.set_item("obs_dim", c.obs_dim)?;
        d.set_item("n_actions", c.n_actions)?;
        d.set_item("encoder_hidden", c.encoder_hidden)?;
        d.set_item("thought_dim", c.thought_dim)?;
        d.set_item("gru_hidden", c.gru_hidden)?;
        d.set_item("attention_dim", c.attention_dim)?;
        Ok(d)
    }

    #[getter]
    fn policy_version(&self) -> u64 {
        self.weights.policy_version
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.weights.config.obs_dim
    }
    #[getter]
    fn gru_hidden(&self) -> usize {
        self.weights.config.gru_hidden
    }
    #[getter]
    fn n_actions(&self) -> usize {
        self.weights.config.n_actions
    }
    /// The communication range of the run (the documented default for a bare weights file).
    #[getter]
    fn comm_range_m(&self) -> f64 {
        self.config.as_ref().map_or_else(
            || WorkerConfig::default().comm_range_m,
            |c| c.worker.comm_range_m,
        )
    }
    /// The checkpoint's config.toml (None for a bare weights file).
    #[getter]
    fn config_path(&self) -> Option<PathBuf> {
        self.config_file.clone()
    }

    /// Every tensor by name (`encoder.fc1.weight`, ...) in PyTorch's layout, as float32
    /// arrays: what `sacmrl.policy.load` puts into the PyTorch module.
    fn tensors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, t) in &self.weights.tensors {
            let a: Bound<'py, PyArrayDyn<f32>> =
                ArrayD::from_shape_vec(IxDyn(&t.shape), t.data.clone())
                    .map_err(value_error)?
                    .into_pyarray(py);
            d.set_item(name, a)?;
        }
        Ok(d)
    }

    /// One step of the network for `B` envs of `V` slots: `obs [B, V, obs_dim]`,
    /// `h [B, V, gru_hidden]`, `prev_action [B, V]` (-1 for none), `prev_reward [B, V]`,
    /// `prev_done [B, V]`, `comm_mask [B, V, V]`. Returns `(logits [B, V, n_actions],
    /// value [B, V], h_next [B, V, gru_hidden], gate_prob [B, V])`.
    #[allow(clippy::type_complexity, clippy::too_many_arguments)]
    fn forward<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray3<'py, f32>,
        h: PyReadonlyArray3<'py, f32>,
        prev_action: PyReadonlyArray2<'py, i64>,
        prev_reward: PyReadonlyArray2<'py, f32>,
        prev_done: PyReadonlyArray2<'py, f32>,
        comm_mask: PyReadonlyArray3<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArray3<f32>>,
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray3<f32>>,
        Bound<'py, PyArray2<f32>>,
    )> {
        let shape = obs.shape();
        let (b, v) = (shape[0], shape[1]);
        let inputs = StepInputs {
            n_envs: b,
            n_vessels: v,
            obs: obs.as_slice().map_err(value_error)?,
            prev_action: prev_action.as_slice().map_err(value_error)?,
            prev_reward: prev_reward.as_slice().map_err(value_error)?,
            prev_done: prev_done.as_slice().map_err(value_error)?,
            comm_mask: comm_mask.as_slice().map_err(value_error)?,
        };
        self.policy
            .forward_step(&inputs, h.as_slice().map_err(value_error)?, &mut self.out)
            .map_err(value_error)?;
        let c = self.policy.config();
        let o = &self.out;
        Ok((
            Array3::from_shape_vec((b, v, c.n_actions), o.logits().to_vec())
                .map_err(value_error)?
                .into_pyarray(py),
            Array2::from_shape_vec((b, v), o.value().to_vec())
                .map_err(value_error)?
                .into_pyarray(py),
            Array3::from_shape_vec((b, v, c.gru_hidden), o.h_next().to_vec())
                .map_err(value_error)?
                .into_pyarray(py),
            Array2::from_shape_vec((b, v), o.gate_prob().to_vec())
                .map_err(value_error)?
                .into_pyarray(py),
        ))
    }
}

/// Drives the policy vessels of a one-env `Sim` with a `RustPolicy`: the RL² inputs, the
/// communication masks, the recurrent-state rule and the seeded action draws of
/// `sacmrl simulate` and `sacmrl eval` (the same ChaCha8 stream for the same seed).
#[pyclass(module = "sacmrl._core")]
pub struct Agent {
    weights: PolicyWeights,
    selection: ActionSelection,
    comm_range_m: f64,
    seed: u64,
    chooser: PolicyChooser,
}

impl Agent {
    pub fn choose(&mut self, env: &BatchEnv, out: &StepOutput, actions: &mut [u8]) -> PyResult<()> {
        let dim = self.weights.config.obs_dim;
        if env.obs_dim() != dim {
            return Err(value_error(format!(
                "the policy takes {dim} observation features but the env gives {}: its \
                 [observation] settings differ from the ones the policy was trained with",
                env.obs_dim()
            )));
        }
        self.chooser.choose(env, out, actions);
        Ok(())
    }
}

#[pymethods]
impl Agent {
    /// An agent with `policy`'s weights, drawing actions with `seed` (or the most likely
    /// action with `greedy`).
    #[new]
    #[pyo3(signature = (policy, seed=0, greedy=false))]
    fn new(policy: PyRef<'_, RustPolicy>, seed: u64, greedy: bool) -> PyResult<Self> {
        let selection = if greedy {
            ActionSelection::Greedy
        } else {
            ActionSelection::Sample
        };
        let comm_range_m = policy.comm_range_m();
        let chooser = PolicyChooser::new(&policy.weights, selection, comm_range_m, seed)
            .map_err(value_error)?;
        Ok(Self {
            weights: policy.weights.clone(),
            selection,
            comm_range_m,
            seed,
            chooser,
        })
    }

    /// Forgets the recurrent state (a new episode) and reseeds the draws with `seed`, else
    /// with the seed it was made with.
    #[pyo3(signature = (seed=None))]
    fn reset(&mut self, seed: Option<u64>) -> PyResult<()> {
        if let Some(s) = seed {
            self.seed = s;
        }
        self.chooser =
            PolicyChooser::new(&self.weights, self.selection, self.comm_range_m, self.seed)
                .map_err(value_error)?;
        Ok(())
    }
}

/// One action per row of `logits [N, n_actions]`: drawn from the categorical distribution
/// with a ChaCha8 RNG seeded with `seed` (the rollout workers' sampler), or the most likely
/// one with `greedy`.
#[pyfunction]
#[pyo3(signature = (logits, seed=0, greedy=false))]
pub fn sample_actions<'py>(
    py: Python<'py>,
    logits: PyReadonlyArray2<'py, f32>,
    seed: u64,
    greedy: bool,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let a = logits.shape()[1];
    let flat = logits.as_slice().map_err(value_error)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let actions: Vec<i64> = flat
        .chunks_exact(a.max(1))
        .map(|row| {
            let (k, _) = if greedy {
                greedy_action(row)
            } else {
                sample_action(row, &mut rng)
            };
            k as i64
        })
        .collect();
    Ok(PyArray1::from_vec(py, actions))
}
