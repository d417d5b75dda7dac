//! `sacmrl simulate`: one scenario to its end; trajectory CSV, summary JSON, path diagram.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::Args;
use sacmrl_rollout::PolicyChooser;
use sacmrl_sim::env::VesselStatus;
use sacmrl_sim::episode::{EpisodeRecord, amidships, run_episode};
use sacmrl_sim::risk::{ColregsThresholds, EncounterClass, Kinematics, classify_encounter, cpa};
use sacmrl_sim::{Controller, Scenario};
use sacmrl_train::CheckpointPolicy;
use sacmrl_train::eval::check_policy_env;
use serde::Serialize;

use crate::files;
use sacmrl_train::figures as diagram;

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Seed of the policy's action draws (scripted controllers and the simulator are
    /// deterministic: for them it is only recorded).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Who steers the scenario's `policy` vessels: policy (the trained policy of
    /// --checkpoint), goal-seeking, vo (COLREGs velocity obstacles, docs/controllers.md) or
    /// keep-course. Default: policy with --checkpoint, else goal-seeking.
    #[arg(long)]
    pub controller: Option<String>,
    /// The trained policy: a run directory, checkpoint directory or policy file (.sacmrlw),
    /// as for `sacmrl eval --checkpoint`.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// With a policy: take the most likely action instead of sampling (seeded by --seed).
    #[arg(long, requires = "checkpoint")]
    pub greedy: bool,
    /// Env config (time step, collision model, reward...): the fields it sets override the
    /// checkpoint's env (tables merged key by key), else the built-in defaults.
    #[arg(long)]
    pub env_config: Option<PathBuf>,
    /// Output directory (created).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Serialize)]
pub struct EncounterReport {
    pub a: String,
    pub b: String,
    /// COLREGs class of `a` with respect to `b` at the start.
    pub class_a: EncounterClass,
    pub class_b: EncounterClass,
    pub initial_tcpa_s: f64,
    pub initial_dcpa_m: f64,
    /// Over the recorded frames (end of each step).
    pub min_separation_m: f64,
}

#[derive(Debug, Serialize)]
struct SimulateSummary<'a> {
    scenario: &'a str,
    scenario_file: String,
    seed: u64,
    controller: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    checkpoint: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    action_selection: Option<sacmrl_rollout::ActionSelection>,
    steps: u32,
    duration_s: f64,
    success: bool,
    vessels: &'a [sacmrl_sim::VesselOutcome],
    encounters: Vec<EncounterReport>,
}

pub fn encounters(record: &EpisodeRecord) -> Vec<EncounterReport> {
    let s = &record.scenario;
    let thresholds = ColregsThresholds::default();
    let first = &record.frames[0];
    let mut reports = Vec::new();
    for a in 0..s.vessels.len() {
        for b in (a + 1)..s.vessels.len() {
            let k = |v: usize| Kinematics {
                x_m: first.vessels[v].x_m,
                y_m: first.vessels[v].y_m,
                heading_deg: first.vessels[v].heading_deg,
                speed_mps: first.vessels[v].speed_mps,
            };
            let c = cpa(&k(a), &k(b));
            let min_sep = record
                .frames
                .iter()
                .map(|f| {
                    (f.vessels[a].x_m - f.vessels[b].x_m).hypot(f.vessels[a].y_m - f.vessels[b].y_m)
                })
                .fold(f64::INFINITY, f64::min);
            reports.push(EncounterReport {
                a: s.vessels[a].name.clone(),
                b: s.vessels[b].name.clone(),
                class_a: classify_encounter(&k(a), &k(b), &thresholds),
                class_b: classify_encounter(&k(b), &k(a), &thresholds),
                initial_tcpa_s: c.tcpa_s,
                initial_dcpa_m: c.dcpa_m,
                min_separation_m: min_sep,
            });
        }
    }
    reports
}

/// The trajectory as CSV: one row per vessel per frame.
pub fn trajectory_csv(record: &EpisodeRecord) -> String {
    let mut csv = String::from(
        "step,t_s,vessel,x_m,y_m,heading_deg,speed_mps,rudder_deg,yaw_rate_deg_per_s,reward,return,status\n",
    );
    for f in &record.frames {
        for (v, view) in f.vessels.iter().enumerate() {
            let status = match view.status {
                VesselStatus::Active => "active".to_string(),
                VesselStatus::Done(o) => serde_json::to_value(o)
                    .ok()
                    .and_then(|j| j.as_str().map(str::to_owned))
                    .unwrap_or_default(),
            };
            let _ = writeln!(
                csv,
                "{},{:.1},{},{:.3},{:.3},{:.4},{:.3},{:.3},{:.5},{:.6},{:.6},{}",
                f.step,
                f.t_s,
                record.scenario.vessels[v].name,
                view.x_m,
                view.y_m,
                view.heading_deg,
                view.speed_mps,
                view.rudder_deg,
                view.yaw_rate_deg_per_s,
                view.last_reward,
                view.episode_return,
                status
            );
        }
    }
    csv
}

/// Who drove a simulated episode, for summary.json.
pub struct Driver<'a> {
    pub controller: &'a str,
    pub checkpoint: Option<&'a Path>,
    pub selection: Option<sacmrl_rollout::ActionSelection>,
}

/// Writes trajectory.csv, summary.json, path.png and path.svg into `out`.
pub fn write_outputs(
    record: &EpisodeRecord,
    scenario_file: &Path,
    seed: u64,
    driver: &Driver<'_>,
    out: &Path,
) -> Result<()> {
    let controller = driver.controller;
    files::create_dir(out)?;
    files::write_atomic(
        &out.join("trajectory.csv"),
        trajectory_csv(record).as_bytes(),
    )?;
    let summary = SimulateSummary {
        scenario: &record.scenario.name,
        scenario_file: scenario_file.display().to_string(),
        seed,
        controller,
        checkpoint: driver.checkpoint.map(|p| p.display().to_string()),
        action_selection: driver.selection,
        steps: record.summary.steps,
        duration_s: record.summary.duration_s,
        success: record.summary.success(),
        vessels: &record.summary.vessels,
        encounters: encounters(record),
    };
    files::write_atomic(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    let d = diagram::path_diagram(record, &format!("{} — {controller}", record.scenario.name));
    sacmrl_render::write_path_diagram_png(&d, &out.join("path.png"), 1000)
        .context("writing path.png")?;
    sacmrl_render::write_path_diagram_svg(&d, &out.join("path.svg"), 1000)
        .context("writing path.svg")?;
    Ok(())
}

pub fn run(args: SimulateArgs) -> Result<()> {
    let controller = match (&args.controller, &args.checkpoint) {
        (Some(name), _) => Controller::parse(name)?,
        (None, Some(_)) => Controller::Policy,
        (None, None) => Controller::GoalSeeking,
    };
    let (record, label, selection) = match (controller, &args.checkpoint) {
        (Controller::Policy, None) => bail!(
            "`--controller policy` needs a trained policy: give --checkpoint PATH (a run directory, checkpoint directory or .sacmrlw file)"
        ),
        (Controller::Policy, Some(ck)) => {
            let selection = crate::train_cmd::selection(args.greedy);
            let policy = CheckpointPolicy::load(ck)
                .with_context(|| format!("loading the policy of `{}`", ck.display()))?;
            let env = files::env_with_overrides(&policy.env(), args.env_config.as_deref())?;
            check_policy_env(&policy.weights, &env)?;
            let scenario: Scenario = files::load_scenario(&args.scenario, &env)?;
            let mut chooser =
                PolicyChooser::new(&policy.weights, selection, policy.comm_range_m(), args.seed)?;
            let record = run_episode(&env, Arc::new(scenario), None, &mut chooser)?;
            (record, policy.controller(selection).name(), Some(selection))
        }
        (c, Some(_)) => bail!(
            "--checkpoint goes with `--controller policy`, not `--controller {}`",
            c.name()
        ),
        (c, None) => {
            let env = files::load_env_config(args.env_config.as_deref())?;
            let scenario: Scenario = files::load_scenario(&args.scenario, &env)?;
            let record = run_episode(&env, Arc::new(scenario), Some(c), &mut amidships)?;
            (record, c.name().to_string(), None)
        }
    };
    write_outputs(
        &record,
        &args.scenario,
        args.seed,
        &Driver {
            controller: &label,
            checkpoint: args.checkpoint.as_deref(),
            selection,
        },
        &args.out,
    )?;
    let s = &record.summary;
    for v in &s.vessels {
        println!(
            "{:<6} {:<18} min separation {:>7.1} m  return {:>9.2}{}",
            v.name,
            format!("{:?}", v.outcome),
            v.min_separation_m,
            v.episode_return,
            v.collided_with
                .as_ref()
                .map(|w| format!("  (with {w})"))
                .unwrap_or_default()
        );
    }
    println!(
        "wrote {}/{{trajectory.csv,summary.json,path.png,path.svg}}",
        args.out.display()
    );
    Ok(())
}
