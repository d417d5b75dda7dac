//! `sacmrl export --safetensors`: a trained policy's weights as a safetensors file, the format
//! PyTorch users load (`safetensors.torch.load_file`, `sacmrl.policy.load` in the Python
//! package). Tensor names and layouts are those of the weight format (`encoder.fc1.weight`
//! `[out, in]`, GRU gate rows r, z, n: PyTorch's own), so the file is a `state_dict`.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use sacmrl_infer::PolicyWeights;
use sacmrl_train::CheckpointPolicy;
use safetensors::tensor::{Dtype, TensorView};

use crate::files;

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The trained policy: a run directory, checkpoint directory or policy file (.sacmrlw),
    /// as for `sacmrl eval --checkpoint`.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Write safetensors (the only format so far; required so that later formats can be
    /// added without changing what this command means).
    #[arg(long)]
    pub safetensors: bool,
    /// Output file, e.g. policy.safetensors.
    #[arg(long)]
    pub out: PathBuf,
}

/// Metadata keys of the exported file.
pub const MODEL_CONFIG_KEY: &str = "sacmrl.model_config";
pub const POLICY_VERSION_KEY: &str = "sacmrl.policy_version";
pub const TRAIN_CONFIG_KEY: &str = "sacmrl.train_config";

/// The safetensors bytes of `weights`: f32 little-endian tensors by name, and the model
/// config (JSON), policy version and, when given, the training config (TOML) as metadata.
pub fn to_safetensors(weights: &PolicyWeights, train_config_toml: Option<&str>) -> Result<Vec<u8>> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = weights
        .tensors
        .iter()
        .map(|(name, t)| {
            let data = t.data.iter().flat_map(|x| x.to_le_bytes()).collect();
            (name.clone(), t.shape.clone(), data)
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(name, shape, data)| {
            TensorView::new(Dtype::F32, shape.clone(), data)
                .map(|v| (name.as_str(), v))
                .with_context(|| format!("tensor `{name}`"))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut metadata = HashMap::from([
        ("format".to_string(), "pt".to_string()),
        (
            MODEL_CONFIG_KEY.to_string(),
            serde_json::to_string(&weights.config)?,
        ),
        (
            POLICY_VERSION_KEY.to_string(),
            weights.policy_version.to_string(),
        ),
    ]);
    if let Some(toml) = train_config_toml {
        metadata.insert(TRAIN_CONFIG_KEY.to_string(), toml.to_string());
    }
    Ok(safetensors::serialize(views, Some(metadata))?)
}

pub fn run(args: ExportArgs) -> Result<()> {
    if !args.safetensors {
        bail!("say which format to write: --safetensors");
    }
    let policy = CheckpointPolicy::load(&args.checkpoint)
        .with_context(|| format!("loading the policy of `{}`", args.checkpoint.display()))?;
    let config = policy.config.as_ref().map(|c| c.to_toml_string());
    let bytes = to_safetensors(&policy.weights, config.as_deref())?;
    files::write_atomic(&args.out, &bytes)?;
    println!(
        "wrote {} ({} tensors, policy v{}, obs_dim {})",
        args.out.display(),
        policy.weights.tensors.len(),
        policy.weights.policy_version,
        policy.weights.config.obs_dim
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use sacmrl_infer::ModelConfig;
    use safetensors::SafeTensors;

    #[test]
    fn every_tensor_round_trips_bit_for_bit_with_its_config_in_the_metadata() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let weights =
            PolicyWeights::random_uniform(ModelConfig::with_defaults(11), 7, 0.5, &mut rng)
                .unwrap();
        let bytes = to_safetensors(&weights, Some("name = \"x\"\n")).unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let meta = header.metadata().clone().unwrap();
        let config: ModelConfig = serde_json::from_str(&meta[MODEL_CONFIG_KEY]).unwrap();
        assert_eq!(config, weights.config);
        assert_eq!(meta[POLICY_VERSION_KEY], "7");
        assert_eq!(meta[TRAIN_CONFIG_KEY], "name = \"x\"\n");
        let st = SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(st.len(), weights.tensors.len());
        for (name, t) in &weights.tensors {
            let view = st.tensor(name).unwrap();
            assert_eq!(view.dtype(), Dtype::F32);
            assert_eq!(view.shape(), t.shape.as_slice());
            let data: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            assert_eq!(data, t.data, "{name}");
        }
    }
}
