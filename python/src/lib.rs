//! `sacmrl._core`: the native half of the `sacmrl` Python package.
//!
//! Thin bindings, no simulation or network logic of their own:
//! - `sim::Sim`: a `BatchEnv` of `n_envs` episodes with its scenario source (a scenario, or a
//!   generator with per-environment seeded RNGs), single-agent views (one own ship per
//!   episode, the other policy vessels handed to a scripted controller) for `ShipEnv` and
//!   `ShipVectorEnv`, per-slot views for `ShipParallelEnv`, the two Gymnasium autoreset modes,
//!   encounter information (DCPA/TCPA, COLREGs class) and the path diagram as RGB pixels.
//! - `policy::RustPolicy`: the pure-Rust network (`sacmrl-infer`) on numpy arrays, its
//!   weights as numpy arrays (what the PyTorch module loads), and `policy::Agent`, which
//!   drives the policy vessels of a `Sim` exactly as `sacmrl simulate` and `sacmrl eval` do.
//! - `maps`: the evaluation maps of `sacmrl eval` (same z draws and scenario seeds).
//!
//! The Python modules (`sacmrl.env`, `sacmrl.policy`, ...) build the Gymnasium and PettingZoo
//! APIs on top.

use pyo3::prelude::*;

mod maps;
mod policy;
mod render;
mod sim;

/// A Python `ValueError` carrying an error's message (with its source chain).
pub(crate) fn value_error(e: impl std::fmt::Display) -> PyErr {
    pyo3::exceptions::PyValueError::new_err(e.to_string())
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("N_ACTIONS", sacmrl_sim::N_ACTIONS)?;
    m.add(
        "RUDDER_ACTIONS_DEG",
        sacmrl_sim::RUDDER_ACTIONS_DEG.to_vec(),
    )?;
    m.add(
        "GENERATOR_NAMES",
        sacmrl_sim::generators::GENERATOR_NAMES.to_vec(),
    )?;
    m.add("TRAIN_CONFIG_TOML", sim::TRAIN_CONFIG_TOML)?;
    m.add("WATER_AREA_B_TOML", sim::WATER_AREA_B_TOML)?;
    m.add_class::<sim::Sim>()?;
    m.add_class::<policy::RustPolicy>()?;
    m.add_class::<policy::Agent>()?;
    m.add_function(wrap_pyfunction!(maps::eval_maps, m)?)?;
    m.add_function(wrap_pyfunction!(maps::generator_dims, m)?)?;
    m.add_function(wrap_pyfunction!(sim::feature_names, m)?)?;
    m.add_function(wrap_pyfunction!(policy::sample_actions, m)?)?;
    Ok(())
}
