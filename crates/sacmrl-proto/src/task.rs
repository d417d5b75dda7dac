//! Tasks (scheduler → worker) and policy snapshots (learner → worker) on the wire.

use std::sync::Arc;

use sacmrl_infer::PolicyWeights;
use sacmrl_scheduler::TaskSpec;
use sacmrl_sim::{EnvConfig, Scenario};

use crate::WireError;
use crate::trajectory::check_z;
use crate::v1;

/// A leased task on the wire; the scenario travels as TOML (`Scenario::to_toml_string`).
pub fn task_to_proto(
    spec: &TaskSpec,
    generator: &str,
    z_names: &[String],
    policy_version: u64,
    lease_deadline_unix_ms: u64,
) -> v1::Task {
    v1::Task {
        task_id: spec.task_id,
        generator: generator.to_string(),
        z: spec.z.clone(),
        z_names: z_names.to_vec(),
        scenario_toml: spec.scenario.to_toml_string(),
        importance_weight: spec.importance_weight,
        from_nominal: spec.from_nominal,
        round: spec.round,
        episodes: spec.episodes,
        policy_version,
        lease_deadline_unix_ms,
    }
}

/// A leased task back from the wire. Parses and validates `scenario_toml` against `env`
/// (errors name the source `task <id>`, the line and the field), and checks that `z` is finite
/// in [0, 1] (and as long as `z_names` when names are given), `importance_weight` finite and
/// > 0 and `episodes` ≥ 1.
pub fn task_from_proto(t: &v1::Task, env: &EnvConfig) -> Result<TaskSpec, WireError> {
    check_z(&t.z, "z")?;
    if !t.z_names.is_empty() && t.z_names.len() != t.z.len() {
        return Err(WireError::Inconsistent {
            message: format!(
                "task {}: {} z values but {} z_names",
                t.task_id,
                t.z.len(),
                t.z_names.len()
            ),
        });
    }
    if !t.importance_weight.is_finite() {
        return Err(WireError::NonFinite {
            field: "importance_weight".into(),
            index: 0,
        });
    }
    if t.importance_weight <= 0.0 {
        return Err(WireError::OutOfRange {
            field: "importance_weight".into(),
            message: format!("{} is not > 0", t.importance_weight),
        });
    }
    if t.episodes == 0 {
        return Err(WireError::OutOfRange {
            field: "episodes".into(),
            message: "0 episodes; a task has at least 1".into(),
        });
    }
    if t.scenario_toml.is_empty() {
        return Err(WireError::Missing {
            field: "scenario_toml".into(),
        });
    }
    let scenario = Scenario::from_toml_str(&t.scenario_toml, &format!("task {}", t.task_id), env)
        .map_err(|e| WireError::Scenario {
        message: e.to_string(),
    })?;
    Ok(TaskSpec {
        task_id: t.task_id,
        z: t.z.clone(),
        importance_weight: t.importance_weight,
        from_nominal: t.from_nominal,
        round: t.round,
        scenario: Arc::new(scenario),
        episodes: t.episodes,
    })
}

/// A policy snapshot on the wire: the weights in the SACMRLW format, stamped with their
/// version.
pub fn snapshot_of(w: &PolicyWeights, updates: u64, published_unix_ms: u64) -> v1::PolicySnapshot {
    v1::PolicySnapshot {
        policy_version: w.policy_version,
        weights: w.to_bytes(),
        updates,
        published_unix_ms,
    }
}

/// The weights of a snapshot, fully validated by `PolicyWeights::from_bytes`; the snapshot's
/// `policy_version` must equal the version inside the weights.
pub fn weights_of(s: &v1::PolicySnapshot) -> Result<PolicyWeights, WireError> {
    if s.weights.is_empty() {
        return Err(WireError::Missing {
            field: "weights".into(),
        });
    }
    let weights = PolicyWeights::from_bytes(&s.weights).map_err(|e| WireError::Inconsistent {
        message: format!("policy snapshot {} weights: {e}", s.policy_version),
    })?;
    if weights.policy_version != s.policy_version {
        return Err(WireError::Inconsistent {
            message: format!(
                "policy snapshot says version {} but its weights are version {}",
                s.policy_version, weights.policy_version
            ),
        });
    }
    Ok(weights)
}
