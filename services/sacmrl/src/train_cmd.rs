//! `sacmrl train` and `sacmrl eval`: training with a progress bar, evaluation of policies and
//! scripted controllers on the same maps.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use sacmrl_config::TrainConfig;
use sacmrl_rollout::ActionSelection;
use sacmrl_sim::{Controller, EnvConfig, Scenario};
use sacmrl_train::trainer::{checkpoint_config, checkpoint_weights};
use sacmrl_train::{
    BuildLearner as _, CheckpointPolicy, EvalController, EvalReport, evaluate, generate_maps, train,
};

use crate::files;

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Training config (TOML); presets in configs/presets/.
    #[arg(long, required_unless_present = "resume")]
    pub config: Option<PathBuf>,
    /// Output directory: training.csv, curves, checkpoint/, eval.json, path diagrams.
    #[arg(long)]
    pub out: PathBuf,
    /// Overrides the config's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Overrides run.updates.
    #[arg(long)]
    pub updates: Option<u64>,
    /// Overrides run.workers (0 = lockstep, reproducible).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Continue from a run directory or checkpoint (its config is used).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Skip the evaluation at the end.
    #[arg(long)]
    pub no_eval: bool,
    /// Run the roles inside this process (threads; lockstep and bit-reproducible with
    /// run.workers = 0) instead of the local cluster of processes.
    #[arg(long)]
    pub in_process: bool,
    #[command(flatten)]
    pub cluster: crate::cluster::ClusterArgs,
}

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct EvalArgs {
    #[command(subcommand)]
    pub command: Option<EvalCommand>,
    /// A run directory, checkpoint directory or policy file (.sacmrlw).
    #[arg(long, conflicts_with = "controller")]
    pub checkpoint: Option<PathBuf>,
    /// A scripted controller instead of a policy: goal-seeking, vo (COLREGs velocity
    /// obstacles, docs/controllers.md) or keep-course.
    #[arg(long, conflicts_with = "untrained")]
    pub controller: Option<String>,
    /// The untrained (initial) policy of this training config, as a baseline.
    #[arg(long, conflicts_with = "checkpoint")]
    pub untrained: Option<PathBuf>,
    /// One fixed scenario file.
    #[arg(long, conflicts_with = "generator")]
    pub scenario: Option<PathBuf>,
    /// A generator of random maps: water-area-a, high-risk, long-range, mixed or water-area-b
    /// (`sacmrl scenario generators`).
    #[arg(long)]
    pub generator: Option<String>,
    #[arg(long, default_value_t = 100)]
    pub maps: usize,
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
    /// z dimensions held fixed, e.g. `vessels=0.0,obstacles=0.0`.
    #[arg(long, value_delimiter = ',')]
    pub fixed_z: Vec<String>,
    /// Env config: the fields it sets override the checkpoint's env (tables merged key by
    /// key), else the built-in defaults.
    #[arg(long)]
    pub env_config: Option<PathBuf>,
    /// Take the most likely action instead of sampling (seeded) from the policy.
    #[arg(long)]
    pub greedy: bool,
    /// Write eval.json and path diagrams of the first maps here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Path diagrams to write (with --out).
    #[arg(long, default_value_t = 3)]
    pub diagrams: usize,
    /// Also write each map's trajectory.csv (as `sacmrl simulate` does) to OUT/maps/NNN/.
    #[arg(long, requires = "out")]
    pub trajectories: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Subcommand)]
pub enum EvalCommand {
    /// Every evaluation family (high-risk, Water Area A and B, the training crossing, the
    /// canonical COLREGs encounters, empty sea) for one or more controllers side by side:
    /// suite.json, suite.md and path diagrams (docs/evaluation.md).
    Suite(crate::suite_cmd::SuiteArgs),
}

fn parse_fixed_z(items: &[String]) -> Result<BTreeMap<String, f64>> {
    let mut map = BTreeMap::new();
    for item in items {
        let (k, v) = item
            .split_once('=')
            .with_context(|| format!("--fixed-z `{item}`: expected name=value"))?;
        let v: f64 = v
            .parse()
            .with_context(|| format!("--fixed-z `{item}`: `{v}` is not a number"))?;
        map.insert(k.to_string(), v);
    }
    Ok(map)
}

fn bar(total: u64) -> ProgressBar {
    let pb = ProgressBar::new(total);
    pb.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} updates  {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb
}

/// Writes eval.json and the first `diagrams` path diagrams into `out`; with `trajectories`,
/// every map's trajectory.csv into `out/maps/NNN/`.
fn write_eval(
    out: &Path,
    report: &EvalReport,
    records: &[sacmrl_sim::episode::EpisodeRecord],
    diagrams: usize,
    trajectories: bool,
) -> Result<()> {
    files::create_dir(out)?;
    if trajectories {
        for (k, rec) in records.iter().enumerate() {
            let dir = out.join("maps").join(format!("{k:03}"));
            files::create_dir(&dir)?;
            files::write_atomic(
                &dir.join("trajectory.csv"),
                crate::simulate::trajectory_csv(rec).as_bytes(),
            )?;
        }
    }
    files::write_atomic(
        &out.join("eval.json"),
        serde_json::to_string_pretty(report)?.as_bytes(),
    )?;
    for (k, rec) in records.iter().take(diagrams).enumerate() {
        let d = sacmrl_train::figures::path_diagram(
            rec,
            &format!("{} — {}", rec.scenario.name, report.controller),
        );
        sacmrl_render::write_path_diagram_png(&d, &out.join(format!("map-{k:03}.png")), 1000)?;
        sacmrl_render::write_path_diagram_svg(&d, &out.join(format!("map-{k:03}.svg")), 1000)?;
    }
    Ok(())
}

pub fn print_report(r: &EvalReport) {
    println!(
        "{}: {} maps, success {:.1}%, vessel collisions {}, obstacle collisions {}, out of area {}, timeouts {}, mean return {:.2}, min separation {:.0} m",
        r.controller,
        r.maps,
        100.0 * r.success_rate,
        r.vessel_collisions,
        r.obstacle_collisions,
        r.out_of_area,
        r.timeouts,
        r.mean_return,
        r.min_separation_m
    );
}

#[derive(Debug, Args)]
pub struct FinetuneArgs {
    /// The policy to start from: a run or checkpoint directory, or a policy file (its weights
    /// only; the optimiser, counters and task sampler start fresh). Its model and observation
    /// must equal those of --config.
    #[arg(long, required_unless_present = "resume", conflicts_with = "resume")]
    pub checkpoint: Option<PathBuf>,
    /// Episodes to fine-tune for (the paper's meta-testing: 4000); sets run.updates to
    /// episodes / (learner.meta_rollouts_per_update × task.episodes_per_task), rounded up.
    #[arg(long, conflicts_with_all = ["updates", "resume"])]
    pub episodes: Option<u64>,
    #[command(flatten)]
    pub train: TrainArgs,
}

/// `sacmrl finetune`: `sacmrl train` with `run.init_from` set to the checkpoint, so the run
/// starts from its policy (written to the run's config, so `--resume` continues a fine-tuning).
pub fn run_finetune(args: FinetuneArgs) -> Result<()> {
    let FinetuneArgs {
        checkpoint,
        episodes,
        train: args,
    } = args;
    if args.resume.is_some() {
        // A resumed fine-tuning reads `run.init_from` from its own config (clap refuses
        // --checkpoint beside --resume).
        return run_train(args);
    }
    let mut config = train_config(&args)?;
    let source = checkpoint.expect("clap requires --checkpoint without --resume");
    let source = source
        .canonicalize()
        .with_context(|| format!("--checkpoint `{}`", source.display()))?;
    config.run.init_from = Some(source);
    if let Some(n) = episodes {
        let per_update = config.learner.meta_rollouts_per_update as u64
            * u64::from(config.task.episodes_per_task);
        config.run.updates = n.div_ceil(per_update).max(1);
    }
    config.validate()?;
    run_config(config, &args)
}

pub fn run_train(args: TrainArgs) -> Result<()> {
    let config = train_config(&args)?;
    run_config(config, &args)
}

/// The config of `sacmrl train`: the file's or the resumed checkpoint's, with the flags'
/// overrides.
fn train_config(args: &TrainArgs) -> Result<TrainConfig> {
    let mut config = match (&args.resume, &args.config) {
        (Some(r), _) => checkpoint_config(r)
            .with_context(|| format!("reading the config of checkpoint `{}`", r.display()))?,
        (None, Some(c)) => TrainConfig::load(c)?,
        (None, None) => bail!("give --config FILE or --resume DIR"),
    };
    if let Some(s) = args.seed {
        if args.resume.is_some() {
            bail!(
                "--seed cannot change a resumed run (its seed is {})",
                config.seed
            );
        }
        config.seed = s;
    }
    if let Some(u) = args.updates {
        config.run.updates = u;
    }
    if let Some(w) = args.workers {
        config.run.workers = w;
    }
    Ok(config)
}

fn run_config(config: TrainConfig, args: &TrainArgs) -> Result<()> {
    let checkpoint_dir = if args.in_process {
        train_in_process(&config, args)?
    } else {
        if let Some(r) = &args.resume
            && r.canonicalize().ok() != args.out.canonicalize().ok()
        {
            bail!(
                "the local cluster resumes a run in its own directory: give --out {} --resume {}",
                r.display(),
                r.display()
            );
        }
        if args.resume.is_none() && args.out.join("training.csv").exists() {
            bail!(
                "`{}` already holds a run: resume it (--resume {}) or choose another output directory",
                args.out.display(),
                args.out.display()
            );
        }
        let n_workers = args.workers.unwrap_or(config.run.workers).max(1);
        let pb = bar(config.run.updates);
        let outcome =
            crate::cluster::run_cluster(&config, &args.out, n_workers, &args.cluster, &pb)?;
        pb.finish();
        println!(
            "trained {} updates in {:.0} s with {n_workers} worker process(es) over {} (seed {}); checkpoint {}",
            outcome.updates,
            outcome.seconds,
            args.cluster.transport.label(),
            config.seed,
            outcome.checkpoint_dir.display()
        );
        if outcome.updates < config.run.updates {
            println!(
                "stopped before the end: continue with --out {0} --resume {0}",
                args.out.display()
            );
            return Ok(());
        }
        outcome.checkpoint_dir
    };
    if args.no_eval {
        return Ok(());
    }
    final_eval(&config, &args.out, &checkpoint_dir)
}

fn train_in_process(config: &TrainConfig, args: &TrainArgs) -> Result<PathBuf> {
    let pb = bar(config.run.updates);
    let mut sink = |p: &sacmrl_train::Progress| {
        pb.set_position(p.update);
        pb.set_message(format!(
            "v{}  episodes {}  return {:.2}  collisions {:.0}%  success {:.0}%  {:.0} vessel-steps/s",
            p.policy_version,
            p.episodes,
            p.mean_return,
            100.0 * p.collision_rate,
            100.0 * p.success_rate,
            p.vessel_steps_per_sec
        ));
    };
    let outcome = train(config, &args.out, args.resume.as_deref(), &mut sink)?;
    pb.finish();
    println!(
        "trained {} updates in {:.0} s (seed {}); checkpoint {}",
        outcome.final_progress.update,
        outcome.seconds,
        config.seed,
        outcome.checkpoint_dir.display()
    );
    Ok(outcome.checkpoint_dir)
}

/// The evaluation that ends a training: the policy and goal-seeking on the same unseen maps.
fn final_eval(config: &TrainConfig, out: &Path, checkpoint_dir: &Path) -> Result<()> {
    let generator = config
        .eval
        .generator
        .clone()
        .unwrap_or_else(|| config.task.generator.clone());
    let fixed = config
        .eval
        .fixed_z
        .clone()
        .unwrap_or_else(|| config.task.fixed_z.clone());
    let maps = generate_maps(
        &generator,
        &fixed,
        config.eval.maps,
        config.eval.seed,
        &config.env,
    )?;
    let weights = checkpoint_weights(checkpoint_dir)?;
    let policy = EvalController::Policy {
        weights: Box::new(weights),
        comm_range_m: config.worker.comm_range_m,
        selection: config.eval.action_selection,
    };
    let (report, records) = evaluate(&config.env, &maps, &policy, config.eval.seed)?;
    let (scripted, _) = evaluate(
        &config.env,
        &maps,
        &EvalController::Scripted(Controller::GoalSeeking),
        config.eval.seed,
    )?;
    println!(
        "evaluation on {} unseen `{generator}` maps (seed {}):",
        maps.len(),
        config.eval.seed
    );
    print_report(&report);
    print_report(&scripted);
    write_eval(&out.join("eval"), &report, &records, 3, false)?;
    files::write_atomic(
        &out.join("eval").join("eval-goal-seeking.json"),
        serde_json::to_string_pretty(&scripted)?.as_bytes(),
    )?;
    Ok(())
}

pub fn selection(greedy: bool) -> ActionSelection {
    if greedy {
        ActionSelection::Greedy
    } else {
        ActionSelection::Sample
    }
}

/// The policy of `--checkpoint PATH` and its env: the checkpoint's (defaults for a bare
/// weights file) with `--env-config`'s fields over it.
pub fn load_policy(
    checkpoint: &Path,
    env_config: Option<&Path>,
    selection: ActionSelection,
) -> Result<(EvalController, EnvConfig)> {
    let policy = CheckpointPolicy::load(checkpoint)
        .with_context(|| format!("loading the policy of `{}`", checkpoint.display()))?;
    let env = files::env_with_overrides(&policy.env(), env_config)?;
    Ok((policy.controller(selection), env))
}

pub fn run_eval(args: EvalArgs) -> Result<()> {
    if let Some(EvalCommand::Suite(suite)) = args.command {
        return crate::suite_cmd::run(suite);
    }
    let selection = selection(args.greedy);
    if let Some(cfg_path) = &args.untrained {
        let cfg = TrainConfig::load(cfg_path)?;
        let learner = cfg.build_learner()?;
        let controller = EvalController::Policy {
            weights: Box::new(learner.weights()?),
            comm_range_m: cfg.worker.comm_range_m,
            selection,
        };
        let env = files::env_with_overrides(&cfg.env, args.env_config.as_deref())?;
        return eval_maps(&args, controller, env);
    }
    let (controller, env) = match (&args.checkpoint, &args.controller) {
        (Some(ck), None) => load_policy(ck, args.env_config.as_deref(), selection)?,
        (None, Some(name)) => {
            let c = Controller::parse(name)?;
            if c == Controller::Policy {
                bail!("`--controller policy` needs --checkpoint");
            }
            (
                EvalController::Scripted(c),
                files::load_env_config(args.env_config.as_deref())?,
            )
        }
        (None, None) => bail!("give --checkpoint PATH, --controller NAME or --untrained CONFIG"),
        (Some(_), Some(_)) => unreachable!("clap rejects both"),
    };
    eval_maps(&args, controller, env)
}

fn eval_maps(args: &EvalArgs, controller: EvalController, env: EnvConfig) -> Result<()> {
    let maps: Vec<Arc<Scenario>> = match (&args.scenario, &args.generator) {
        (Some(path), None) => vec![Arc::new(files::load_scenario(path, &env)?)],
        (None, Some(g)) => generate_maps(
            g,
            &parse_fixed_z(&args.fixed_z)?,
            args.maps,
            args.seed,
            &env,
        )?,
        (None, None) => bail!("give --scenario FILE or --generator NAME"),
        (Some(_), Some(_)) => unreachable!("clap rejects both"),
    };
    let (report, records) = evaluate(&env, &maps, &controller, args.seed)?;
    if let Some(out) = &args.out {
        write_eval(out, &report, &records, args.diagrams, args.trajectories)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_report(&report);
    }
    Ok(())
}
