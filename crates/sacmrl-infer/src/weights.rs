//! Exported policy weights and their versioned binary file format.
//!
//! Layout of a weights file (all integers and floats little-endian):
//!
//! | bytes            | content                                                        |
//! |------------------|----------------------------------------------------------------|
//! | 8                | magic `SACMRLW\0`                                              |
//! | 4                | `u32` format version ([`FORMAT_VERSION`])                      |
//! | 4                | `u32` header length `n` in bytes                               |
//! | `n`              | UTF-8 JSON header: config, policy version, tensor directory    |
//! | rest             | tensor data: `f32` values, row-major, in directory order       |
//!
//! The directory lists each tensor's name, shape and byte offset into the data section. The
//! writer emits tensors in name order and back to back, and the reader insists on exactly that
//! layout, so a file has one valid encoding and `bytes → weights → bytes` is the identity.

use std::collections::BTreeMap;
use std::path::Path;

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::{InferError, ModelConfig};

/// First bytes of every weights file.
pub const MAGIC: [u8; 8] = *b"SACMRLW\0";
/// The only format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

const PREAMBLE_LEN: usize = MAGIC.len() + 4 + 4;
const F32_BYTES: usize = 4;

/// One named parameter tensor: row-major `f32` values and their shape.
#[derive(Clone, Debug, PartialEq)]
pub struct WeightTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl WeightTensor {
    /// Checks that `data` holds exactly `shape.iter().product()` values.
    pub fn new(name: &str, shape: Vec<usize>, data: Vec<f32>) -> Result<Self, InferError> {
        let expected = shape.iter().product::<usize>();
        if data.len() != expected {
            return Err(InferError::TensorLength {
                name: name.to_owned(),
                shape,
                expected,
                found: data.len(),
            });
        }
        Ok(Self { shape, data })
    }
}

/// A policy snapshot: the network's config, its parameters and the learner's policy version
/// (workers stamp trajectories with it so the learner can measure staleness).
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyWeights {
    /// The format version these weights were read with or will be written with; always
    /// [`FORMAT_VERSION`] since this build knows no other.
    pub format_version: u32,
    pub policy_version: u64,
    pub config: ModelConfig,
    /// Parameter tensors by name ([`crate::tensor_names`]).
    pub tensors: BTreeMap<String, WeightTensor>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    policy_version: u64,
    config: ModelConfig,
    tensors: Vec<TensorEntry>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TensorEntry {
    name: String,
    shape: Vec<usize>,
    /// Byte offset into the data section.
    offset: usize,
}

impl PolicyWeights {
    /// Bundles tensors with their config and checks them against it.
    pub fn new(
        policy_version: u64,
        config: ModelConfig,
        tensors: BTreeMap<String, WeightTensor>,
    ) -> Result<Self, InferError> {
        let weights = Self {
            format_version: FORMAT_VERSION,
            policy_version,
            config,
            tensors,
        };
        weights.validate()?;
        Ok(weights)
    }

    /// Weights drawn uniformly from `[-bound, bound]` (biases included), for tests, benchmarks
    /// and smoke runs of a worker without a learner. The learner's own initialisation lives in
    /// the tch model.
    pub fn random_uniform<R: Rng + ?Sized>(
        config: ModelConfig,
        policy_version: u64,
        bound: f32,
        rng: &mut R,
    ) -> Result<Self, InferError> {
        config.validate()?;
        let tensors = config
            .expected_tensors()
            .into_iter()
            .map(|(name, shape)| {
                let len = shape.iter().product::<usize>();
                let data = (0..len).map(|_| rng.random_range(-bound..=bound)).collect();
                (name.to_owned(), WeightTensor { shape, data })
            })
            .collect();
        Self::new(policy_version, config, tensors)
    }

    /// Checks the config, that every tensor the config needs is present with the right shape and
    /// data length, and that no other tensor is.
    pub fn validate(&self) -> Result<(), InferError> {
        if self.format_version != FORMAT_VERSION {
            return Err(InferError::UnsupportedFormatVersion {
                found: self.format_version,
                supported: FORMAT_VERSION,
            });
        }
        self.config.validate()?;
        let expected = self.config.expected_tensors();
        for (name, shape) in &expected {
            let tensor = self
                .tensors
                .get(*name)
                .ok_or_else(|| InferError::MissingTensor {
                    name: (*name).to_owned(),
                })?;
            if &tensor.shape != shape {
                return Err(InferError::ShapeMismatch {
                    name: (*name).to_owned(),
                    expected: shape.clone(),
                    found: tensor.shape.clone(),
                });
            }
            let len = shape.iter().product::<usize>();
            if tensor.data.len() != len {
                return Err(InferError::TensorLength {
                    name: (*name).to_owned(),
                    shape: shape.clone(),
                    expected: len,
                    found: tensor.data.len(),
                });
            }
        }
        if let Some(name) = self
            .tensors
            .keys()
            .find(|name| !expected.iter().any(|(known, _)| known == name))
        {
            return Err(InferError::UnexpectedTensor { name: name.clone() });
        }
        Ok(())
    }

    /// Encodes the weights in the binary format described in the module docs.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut offset = 0;
        let entries = self
            .tensors
            .iter()
            .map(|(name, tensor)| {
                let entry = TensorEntry {
                    name: name.clone(),
                    shape: tensor.shape.clone(),
                    offset,
                };
                offset += tensor.data.len() * F32_BYTES;
                entry
            })
            .collect();
        let header = Header {
            policy_version: self.policy_version,
            config: self.config.clone(),
            tensors: entries,
        };
        let header_json =
            serde_json::to_vec(&header).expect("a header of strings and integers always encodes");
        let header_len =
            u32::try_from(header_json.len()).expect("a weights header is far below 4 GiB");

        let mut bytes = Vec::with_capacity(PREAMBLE_LEN + header_json.len() + offset);
        bytes.extend_from_slice(&MAGIC);
        bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        bytes.extend_from_slice(&header_len.to_le_bytes());
        bytes.extend_from_slice(&header_json);
        for tensor in self.tensors.values() {
            for value in &tensor.data {
                bytes.extend_from_slice(&value.to_le_bytes());
            }
        }
        bytes
    }

    /// Decodes and validates weights written by [`Self::to_bytes`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, InferError> {
        let magic = take(bytes, 0, MAGIC.len(), "magic")?;
        if magic != MAGIC {
            return Err(InferError::BadMagic {
                found: magic.to_vec(),
            });
        }
        let version = read_u32(bytes, MAGIC.len(), "format version")?;
        if version != FORMAT_VERSION {
            return Err(InferError::UnsupportedFormatVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let header_len = read_u32(bytes, MAGIC.len() + 4, "header length")? as usize;
        let header_json = take(bytes, PREAMBLE_LEN, header_len, "header")?;
        let header: Header =
            serde_json::from_slice(header_json).map_err(|source| InferError::Header { source })?;
        let data = &bytes[PREAMBLE_LEN + header_len..];

        let mut tensors = BTreeMap::new();
        let mut expected_offset = 0;
        for entry in header.tensors {
            if entry.offset != expected_offset {
                return Err(InferError::TensorOffset {
                    name: entry.name,
                    found: entry.offset,
                    expected: expected_offset,
                });
            }
            let len = entry.shape.iter().product::<usize>();
            let raw = take(data, entry.offset, len * F32_BYTES, "tensor data")?;
            let values = raw
                .chunks_exact(F32_BYTES)
                .map(|chunk| f32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]))
                .collect();
            expected_offset += len * F32_BYTES;
            if tensors.contains_key(&entry.name) {
                return Err(InferError::DuplicateTensor { name: entry.name });
            }
            tensors.insert(
                entry.name,
                WeightTensor {
                    shape: entry.shape,
                    data: values,
                },
            );
        }
        if data.len() != expected_offset {
            return Err(InferError::DataLength {
                expected: expected_offset,
                found: data.len(),
            });
        }
        Self::new(header.policy_version, header.config, tensors)
    }

    /// Writes the weights atomically and durably (`sacmrl_fs::write_atomic`: a unique
    /// temporary file next to `path`, fsynced, renamed over `path`, the directory fsynced), so
    /// a worker polling the file never reads half a snapshot and a crash leaves the old one.
    pub fn write_to(&self, path: &Path) -> Result<(), InferError> {
        sacmrl_fs::write_atomic(path, &self.to_bytes()).map_err(|source| InferError::Io {
            operation: "writing weights to",
            path: path.to_owned(),
            source,
        })
    }

    /// Reads and validates a weights file.
    pub fn read_from(path: &Path) -> Result<Self, InferError> {
        let bytes = std::fs::read(path).map_err(|source| InferError::Io {
            operation: "reading weights from",
            path: path.to_owned(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }
}

fn take<'a>(
    bytes: &'a [u8],
    start: usize,
    len: usize,
    section: &'static str,
) -> Result<&'a [u8], InferError> {
    let available = bytes.len().saturating_sub(start);
    if len > available {
        return Err(InferError::Truncated {
            section,
            needed: len,
            available,
        });
    }
    Ok(&bytes[start..start + len])
}

fn read_u32(bytes: &[u8], start: usize, section: &'static str) -> Result<u32, InferError> {
    let raw = take(bytes, start, 4, section)?;
    Ok(u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn small_config() -> ModelConfig {
        ModelConfig {
            obs_dim: 3,
            n_actions: 5,
            encoder_hidden: 4,
            thought_dim: 4,
            gru_hidden: 2,
            attention_dim: 2,
            attention_heads: 1,
            noisy_actor: false,
        }
    }

    fn small_weights() -> PolicyWeights {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        PolicyWeights::random_uniform(small_config(), 42, 0.5, &mut rng).unwrap()
    }

    #[test]
    fn bytes_round_trip_is_identity() {
        let weights = small_weights();
        let bytes = weights.to_bytes();
        let decoded = PolicyWeights::from_bytes(&bytes).unwrap();
        assert_eq!(decoded, weights);
        assert_eq!(decoded.to_bytes(), bytes);
    }

    #[test]
    fn preamble_is_magic_version_and_header_length() {
        let bytes = small_weights().to_bytes();
        assert_eq!(&bytes[..8], b"SACMRLW\0");
        assert_eq!(&bytes[8..12], &1u32.to_le_bytes());
        let header_len = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
        let header: serde_json::Value =
            serde_json::from_slice(&bytes[16..16 + header_len]).unwrap();
        assert_eq!(header["policy_version"], 42);
        // Everything after the header is f32 data: 4 bytes per parameter.
        let n_params: usize = small_config()
            .expected_tensors()
            .iter()
            .map(|(_, shape)| shape.iter().product::<usize>())
            .sum();
        assert_eq!(bytes.len() - 16 - header_len, 4 * n_params);
    }

    #[test]
    fn bad_magic_is_rejected() {
        let mut bytes = small_weights().to_bytes();
        bytes[0] = b'X';
        let error = PolicyWeights::from_bytes(&bytes).unwrap_err();
        assert!(matches!(error, InferError::BadMagic { .. }), "{error}");
    }

    #[test]
    fn unsupported_version_names_both_numbers() {
        let mut bytes = small_weights().to_bytes();
        bytes[8..12].copy_from_slice(&7u32.to_le_bytes());
        let message = PolicyWeights::from_bytes(&bytes).unwrap_err().to_string();
        assert!(message.contains("version 7"), "{message}");
        assert!(message.contains("version 1"), "{message}");
    }

    #[test]
    fn every_truncation_is_an_error() {
        let bytes = small_weights().to_bytes();
        for len in 0..bytes.len() {
            let result = PolicyWeights::from_bytes(&bytes[..len]);
            assert!(result.is_err(), "a file cut to {len} bytes was accepted");
        }
    }

    #[test]
    fn truncated_data_names_the_section() {
        let bytes = small_weights().to_bytes();
        let error = PolicyWeights::from_bytes(&bytes[..bytes.len() - 1]).unwrap_err();
        assert!(
            matches!(
                error,
                InferError::Truncated {
                    section: "tensor data",
                    ..
                }
            ),
            "{error}"
        );
    }

    #[test]
    fn trailing_bytes_are_rejected() {
        let mut bytes = small_weights().to_bytes();
        bytes.extend_from_slice(&[0, 0, 0, 0]);
        let error = PolicyWeights::from_bytes(&bytes).unwrap_err();
        assert!(matches!(error, InferError::DataLength { .. }), "{error}");
    }

    #[test]
    fn wrong_shape_names_the_tensor() {
        let mut weights = small_weights();
        weights.tensors.insert(
            "gate.weight".to_owned(),
            WeightTensor {
                shape: vec![1, 3],
                data: vec![0.0; 3],
            },
        );
        let message = weights.validate().unwrap_err().to_string();
        assert!(message.contains("`gate.weight`"), "{message}");
        assert!(message.contains("[1, 4]"), "{message}");
    }

    #[test]
    fn missing_and_unknown_tensors_are_rejected() {
        let mut weights = small_weights();
        weights.tensors.remove("value_head.bias");
        let message = weights.validate().unwrap_err().to_string();
        assert!(
            message.contains("`value_head.bias` is missing"),
            "{message}"
        );

        let mut weights = small_weights();
        weights.tensors.insert(
            "critic.extra".to_owned(),
            WeightTensor {
                shape: vec![1],
                data: vec![0.0],
            },
        );
        let error = weights.validate().unwrap_err();
        assert!(
            matches!(error, InferError::UnexpectedTensor { .. }),
            "{error}"
        );
    }

    #[test]
    fn tensor_data_length_is_checked() {
        let error = WeightTensor::new("gru.bias_ih", vec![2, 3], vec![0.0; 5]).unwrap_err();
        assert!(error.to_string().contains("`gru.bias_ih`"), "{error}");
    }

    #[test]
    fn file_round_trip_leaves_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("policy.sacmrlw");
        let weights = small_weights();
        weights.write_to(&path).unwrap();
        // Overwriting an existing snapshot must work too (workers poll one path).
        weights.write_to(&path).unwrap();
        assert_eq!(PolicyWeights::read_from(&path).unwrap(), weights);
        let entries: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(entries.len(), 1);
    }

    #[test]
    fn missing_file_error_names_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("absent.sacmrlw");
        let message = PolicyWeights::read_from(&path).unwrap_err().to_string();
        assert!(message.contains("absent.sacmrlw"), "{message}");
    }
}
