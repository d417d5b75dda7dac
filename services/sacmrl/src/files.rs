//! Loading scenario and config files, writing outputs atomically.

use std::path::Path;

use anyhow::{Context, Result};
use sacmrl_sim::{EnvConfig, Scenario};

/// The env config from a file, or the documented defaults.
pub fn load_env_config(path: Option<&Path>) -> Result<EnvConfig> {
    match path {
        None => Ok(EnvConfig::default()),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading env config `{}`", p.display()))?;
            Ok(EnvConfig::from_toml_str(&text, &p.display().to_string())?)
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

/// Writes `contents` to `path` through a temporary file in the same directory and a rename, so
/// a reader never sees a half-written file.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = dir.join(format!(
        ".{}.tmp",
        path.file_name().and_then(|n| n.to_str()).unwrap_or("out")
    ));
    std::fs::write(&tmp, contents).with_context(|| format!("writing `{}`", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming `{}` to `{}`", tmp.display(), path.display()))?;
    Ok(())
}

pub fn create_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path)
        .with_context(|| format!("creating output directory `{}`", path.display()))
}
