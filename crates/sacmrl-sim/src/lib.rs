//! sacmrl-sim: the multi-vessel encounter simulator of the SACMRL paper (§3.2, Figs. 2, 3, 7).
//!
//! Design decisions:
//! - Synchronous, no IO, deterministic for a seed: it knows nothing of tokio, tonic, iceoryx2 or
//!   prometheus. Text in (TOML strings), values out; the CLI and services do the IO.
//! - Planar 3-DOF kinematics with first-order Nomoto yaw dynamics, Norrbin term, rudder-rate and
//!   yaw-rate limits, constant speed (`vessel`); the paper's five rudder commands (`env`).
//! - One batched environment ([`BatchEnv`]) steps many episodes per call with automatic reset; a
//!   single episode is a batch of one. It keeps one array of per-vessel slots over all episodes
//!   and steps in phases over all of them (dynamics, then per-episode events, then
//!   observations), bit-identical to stepping the episodes one by one.
//! - Observations (`obs`) are Eq. 2 plus documented additions (obstacles, relative velocities,
//!   CPA, area edges) in the vessel's own frame, fixed size with masks.
//! - Rewards (`reward`): the `paper` preset is Eq. 8 exactly as printed; `shaped` is the
//!   learnable variant; the table in `reward` puts them side by side.
//! - Scripted controllers besides the policy: `keep-course`, `goal-seeking` (PD to the goal) and
//!   `vo` (COLREGs-constrained velocity obstacles, `vo`), whose encounter classes come from
//!   `risk` (Rules 13–15).
//! - Scenario generators (`generators`) map a bounded parameter vector z ∈ \[0,1\]^d and a seed to
//!   a valid scenario; the CEM task sampler moves the distribution of z.
//!
//! Non-goals: hydrodynamic hull models (MMG), wind, waves and currents; rendering (see
//! `sacmrl-render`); file IO.

pub mod canonical;
pub mod collision;
pub mod config;
pub mod env;
pub mod episode;
pub mod error;
pub mod fixtures;
pub mod generators;
pub mod obs;
pub mod reward;
pub mod risk;
pub mod scenario;
pub mod seed;
pub mod units;
pub mod vessel;
pub mod vo;

pub use config::EnvConfig;
pub use env::{
    BatchEnv, EpisodeSummary, FixedScenario, N_ACTIONS, Outcome, RUDDER_ACTIONS_DEG,
    ScenarioSource, StepOutput, VesselOutcome,
};
pub use error::SimError;
pub use scenario::{Controller, Scenario};
