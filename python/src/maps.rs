//! The maps of `sacmrl eval --generator NAME --maps N --seed S [--fixed-z ...]`.

use std::collections::BTreeMap;

use pyo3::prelude::*;
use sacmrl_sim::EnvConfig;
use sacmrl_sim::generators;

use crate::value_error;

/// `n` maps of `generator` as scenario TOML texts, exactly those `sacmrl eval` runs: the free
/// dimensions of z drawn uniformly from one RNG seeded with `seed`, `fixed_z` held, map k
/// generated with scenario seed `seed + k`, for the env config `env_toml` (else the defaults).
#[pyfunction]
#[pyo3(signature = (generator, n, seed, fixed_z=None, env_toml=None))]
pub fn eval_maps(
    generator: &str,
    n: usize,
    seed: u64,
    fixed_z: Option<BTreeMap<String, f64>>,
    env_toml: Option<&str>,
) -> PyResult<Vec<String>> {
    let env = match env_toml {
        Some(t) => EnvConfig::from_toml_str(t, "<env config>").map_err(value_error)?,
        None => EnvConfig::default(),
    };
    let maps = generators::eval_maps(generator, &fixed_z.unwrap_or_default(), n, seed, &env)
        .map_err(value_error)?;
    Ok(maps.iter().map(|s| s.to_toml_string()).collect())
}

/// One z dimension: name, description, low, high, unit.
type ZDimRow = (&'static str, &'static str, f64, f64, &'static str);

/// The z dimensions of a generator: (name, description, low, high, unit) each.
#[pyfunction]
pub fn generator_dims(generator: &str) -> PyResult<Vec<ZDimRow>> {
    let g = generators::by_name(generator).map_err(value_error)?;
    Ok(g.dims()
        .iter()
        .map(|d| (d.name, d.description, d.low, d.high, d.unit))
        .collect())
}
