//! The `sacmrl` command-line tool: train (a local cluster of processes, or in process),
//! evaluate, simulate scenarios, sample scenario files, benchmark, export policies, and run or
//! inspect the services of a distributed training (scheduler, learner, worker, status, scale).
//!
//! Thin by design: it parses arguments, loads files, calls the library crates and writes
//! results. Errors are printed with their whole context chain and give exit code 1 (2 for
//! usage errors, from clap).

mod bench;
mod bench_net;
mod cluster;
mod experiment;
mod export;
mod files;
mod scenario_cmd;
mod secrets_cmd;
mod simulate;
mod suite_cmd;
mod train_cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "sacmrl",
    version,
    about = "Meta-RL training of multi-vessel collision-avoidance policies (SACMRL)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    log: sacmrl_runtime::LogArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run one scenario to its end and write trajectory, summary and path diagram.
    Simulate(simulate::SimulateArgs),
    /// Work with scenario files.
    #[command(subcommand)]
    Scenario(scenario_cmd::ScenarioCommand),
    /// Train a policy (SACMRL or an ablation, per config) and evaluate it.
    Train(train_cmd::TrainArgs),
    /// Meta-testing: continue a trained policy on another config's tasks for a number of
    /// episodes, with a fresh optimiser and sampler and the same logging.
    Finetune(train_cmd::FinetuneArgs),
    /// Evaluate a policy or a scripted controller on fixed or random maps; `eval suite` runs
    /// every evaluation family for several controllers side by side.
    Eval(train_cmd::EvalArgs),
    /// The paper's experiments: every arm and seed trained, evaluated, fine-tuned and
    /// reported (`experiment paper`).
    #[command(subcommand)]
    Experiment(experiment::ExperimentCommand),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Write a trained policy's weights for other frameworks (`--safetensors`: PyTorch).
    Export(export::ExportArgs),
    /// The status of a running training (policy version, vessel-steps, workers, collision rate).
    Status(cluster::StatusArgs),
    /// Change the number of worker processes of a running `sacmrl train`.
    Scale(cluster::ScaleArgs),
    /// TLS material and tokens of a cluster (`secrets generate`).
    #[command(subcommand)]
    Secrets(secrets_cmd::SecretsCommand),
    /// Run the scheduler service (TSHR task leases over gRPC).
    Scheduler(sacmrl_scheduler_svc::SchedulerCli),
    /// Run the learner service (trajectory ingest, updates, policy snapshots, Act).
    Learner(sacmrl_learner_svc::LearnerCli),
    /// Run one rollout worker against a scheduler and a learner.
    Worker(sacmrl_rollout_worker::WorkerCli),
}

impl Command {
    /// The name each log line of this process starts with (or carries as `role` in JSON).
    fn role(&self) -> &'static str {
        match self {
            Self::Simulate(_) => "simulate",
            Self::Scenario(_) => "scenario",
            Self::Train(_) => "train",
            Self::Finetune(_) => "finetune",
            Self::Eval(_) => "eval",
            Self::Experiment(_) => "experiment",
            Self::Bench(_) => "bench",
            Self::Export(_) => "export",
            Self::Status(_) => "status",
            Self::Scale(_) => "scale",
            Self::Secrets(_) => "secrets",
            Self::Scheduler(_) => "scheduler",
            Self::Learner(_) => "learner",
            Self::Worker(_) => "worker",
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    sacmrl_runtime::init_tracing(cli.command.role(), cli.log.log_format);
    let result = match cli.command {
        Command::Simulate(args) => simulate::run(args),
        Command::Scenario(cmd) => scenario_cmd::run(cmd),
        Command::Train(args) => train_cmd::run_train(args),
        Command::Finetune(args) => train_cmd::run_finetune(args),
        Command::Eval(args) => train_cmd::run_eval(args),
        Command::Experiment(cmd) => experiment::run(cmd),
        Command::Bench(cmd) => bench::run(cmd),
        Command::Export(args) => export::run(args),
        Command::Status(args) => cluster::run_status(args),
        Command::Scale(args) => cluster::run_scale(args),
        Command::Secrets(cmd) => secrets_cmd::run(cmd),
        Command::Scheduler(args) => sacmrl_scheduler_svc::run_cli(args),
        Command::Learner(args) => sacmrl_learner_svc::run_cli(args),
        Command::Worker(args) => sacmrl_rollout_worker::run_cli(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
