//! Loading scenario and config files, writing outputs atomically.

use std::path::Path;

use anyhow::{Context, Result};
use sacmrl_sim::{EnvConfig, Scenario};

/// The env config from a file over the documented defaults, or the defaults.
pub fn load_env_config(path: Option<&Path>) -> Result<EnvConfig> {
    env_with_overrides(&EnvConfig::default(), path)
}

/// `base` with what the env config file at `path` sets: the file's tables are merged into the
/// base's key by key, recursively (`[observation] sensor_range_m = 2000` changes that one field
/// and keeps the base's other observation settings); any other value, arrays included, replaces
/// the base's. The result is parsed (unknown keys, types) and validated as a whole. No file:
/// `base` unchanged.
pub fn env_with_overrides(base: &EnvConfig, path: Option<&Path>) -> Result<EnvConfig> {
    let Some(p) = path else {
        return Ok(base.clone());
    };
    let name = p.display().to_string();
    let text =
        std::fs::read_to_string(p).with_context(|| format!("reading env config `{name}`"))?;
    merge_env_toml(base, &text, &name)
}

/// [`env_with_overrides`] on a file's text; `name` appears in errors.
pub fn merge_env_toml(base: &EnvConfig, text: &str, name: &str) -> Result<EnvConfig> {
    // TOML syntax errors carry the file's own lines; unknown keys and wrong types are found
    // in the merged text, whose error quotes the offending line.
    let overrides: toml::Table =
        toml::from_str(text).with_context(|| format!("parsing env config `{name}`"))?;
    let mut merged = match toml::Value::try_from(base).context("serialising the base env config")? {
        toml::Value::Table(t) => t,
        other => anyhow::bail!("the base env config serialised to {other:?}, not a table"),
    };
    merge_tables(&mut merged, overrides);
    let merged_text = toml::to_string(&merged).context("serialising the merged env config")?;
    Ok(EnvConfig::from_toml_str(
        &merged_text,
        &format!("{name} merged over the base env config"),
    )?)
}

fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

pub fn load_scenario(path: &Path, env: &EnvConfig) -> Result<Scenario> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading scenario `{}`", path.display()))?;
    Ok(Scenario::from_toml_str(
        &text,
        &path.display().to_string(),
        env,
    )?)
}

/// Writes `contents` to `path` atomically and durably (the project's one helper,
/// `sacmrl_fs::write_atomic`), so a reader never sees a half-written file.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    sacmrl_runtime::write_atomic(path, contents)
}

pub fn create_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path)
        .with_context(|| format!("creating output directory `{}`", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A checkpoint's env with non-default observation settings: a partial file that sets
    /// only `max_steps` keeps them (replacing the env wholesale reset them to the defaults
    /// and changed the observation size the policy was trained with).
    #[test]
    fn a_partial_env_file_overrides_only_its_fields() {
        let mut base = EnvConfig::default();
        base.observation.sensor_range_m = 2500.0;
        base.observation.nearest_vessels = 5;
        base.vo.safe_distance_m = 600.0;
        base.collision.obstacle_clearance_m = Some(40.0);
        let merged = merge_env_toml(&base, "max_steps = 77\n", "partial.toml").unwrap();
        assert_eq!(merged.max_steps, 77);
        assert_eq!(merged.observation, base.observation);
        assert_eq!(merged.obs_dim(), base.obs_dim());
        assert_eq!(merged.vo, base.vo);
        assert_eq!(merged.collision, base.collision);
        // A nested table merges field by field.
        let merged = merge_env_toml(
            &base,
            "[observation]\nsensor_range_m = 3000.0\n[vessel_types.coastal]\nservice_speed_mps = 5.0\n",
            "partial.toml",
        )
        .unwrap();
        assert_eq!(merged.observation.sensor_range_m, 3000.0);
        assert_eq!(merged.observation.nearest_vessels, 5);
        let coastal = merged.vessel_type("coastal").unwrap();
        assert_eq!(coastal.service_speed_mps, 5.0);
        assert_eq!(
            coastal.length_m,
            base.vessel_type("coastal").unwrap().length_m
        );
        // Nothing set: the base itself.
        assert_eq!(merge_env_toml(&base, "", "empty.toml").unwrap(), base);
    }

    #[test]
    fn a_bad_key_is_reported_against_the_file_and_a_bad_value_is_validated() {
        let base = EnvConfig::default();
        let err = merge_env_toml(&base, "max_step = 5\n", "typo.toml").unwrap_err();
        let msg = format!("{err:#}");
        assert!(
            msg.contains("typo.toml") && msg.contains("max_step"),
            "{msg}"
        );
        let err = merge_env_toml(&base, "[observation]\nsensor_range_m = -1.0\n", "neg.toml")
            .unwrap_err();
        let msg = format!("{err:#}");
        assert!(msg.contains("sensor_range_m"), "{msg}");
    }
}
