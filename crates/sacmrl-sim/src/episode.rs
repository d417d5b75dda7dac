//! Running one episode to the end while recording every step: what `sacmrl simulate` and
//! evaluation need (the training path uses [`BatchEnv`] directly).

use std::sync::Arc;

use crate::config::EnvConfig;
use crate::env::{BatchEnv, EpisodeSummary, StepOutput, VesselView};
use crate::error::Result;
use crate::scenario::{Controller, Scenario};

/// All vessels at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub step: u32,
    pub t_s: f64,
    pub vessels: Vec<VesselView>,
}

/// A recorded episode: the scenario as written, every frame (the initial state first) and the
/// summary.
#[derive(Debug, Clone)]
pub struct EpisodeRecord {
    pub scenario: Arc<Scenario>,
    /// The controller that replaced `policy` vessels, if any.
    pub controller_override: Option<Controller>,
    pub frames: Vec<Frame>,
    pub summary: EpisodeSummary,
}

/// Chooses actions for the acting policy vessels of a one-episode batch.
pub trait ActionChooser {
    /// `out` holds the current observations and `agent_active` flags (and, after the first
    /// step, the previous step's rewards and done flags); `env` gives positions and statuses.
    /// Write one action per slot into `actions` (only acting slots are read).
    fn choose(&mut self, env: &BatchEnv, out: &StepOutput, actions: &mut [u8]);
}

impl<F: FnMut(&StepOutput, &mut [u8])> ActionChooser for F {
    fn choose(&mut self, _env: &BatchEnv, out: &StepOutput, actions: &mut [u8]) {
        self(out, actions)
    }
}

fn frame(env: &BatchEnv) -> Frame {
    let step = env.step_count(0);
    Frame {
        step,
        t_s: f64::from(step) * env.config().time_step_s,
        vessels: (0..env.n_vessels(0)).map(|v| env.vessel(0, v)).collect(),
    }
}

/// Runs `scenario` to its end. With `controller_override`, every `policy` vessel is driven by
/// that scripted controller instead (and still counts as the agent in the summary); otherwise
/// `chooser` supplies the policy vessels' actions.
pub fn run_episode(
    config: &EnvConfig,
    scenario: Arc<Scenario>,
    controller_override: Option<Controller>,
    chooser: &mut dyn ActionChooser,
) -> Result<EpisodeRecord> {
    scenario.validate(config)?;
    let driven = match controller_override {
        Some(c) => Arc::new(scenario.with_policy_controller(c)),
        None => scenario.clone(),
    };
    let mut env = BatchEnv::new(config.clone(), 1, scenario.vessels.len(), driven)?;
    let agents: Vec<bool> = scenario
        .vessels
        .iter()
        .map(|v| v.controller == Controller::Policy)
        .collect();
    env.set_agent_flags(0, &agents);
    let mut out = env.new_output();
    let mut actions = vec![2u8; scenario.vessels.len()];
    let mut frames = vec![frame(&env)];
    loop {
        actions.fill(2);
        chooser.choose(&env, &out, &mut actions);
        env.step(&actions, &mut out, None)?;
        frames.push(frame(&env));
        if let Some(summary) = out.finished.pop() {
            return Ok(EpisodeRecord {
                scenario,
                controller_override,
                frames,
                summary,
            });
        }
    }
}

/// An [`ActionChooser`] that always commands rudder amidships (for scripted-only runs).
pub fn amidships(_: &StepOutput, actions: &mut [u8]) {
    actions.fill(2);
}
