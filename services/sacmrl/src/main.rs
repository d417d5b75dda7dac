//! The `sacmrl` command-line tool: train, evaluate, simulate scenarios, sample scenario files,
//! benchmark.
//!
//! Thin by design: it parses arguments, loads files, calls the library crates and writes
//! results. Errors are printed with their whole context chain and give exit code 1 (2 for
//! usage errors, from clap).

mod bench;
mod files;
mod scenario_cmd;
mod simulate;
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
    /// Evaluate a policy or a scripted controller on fixed or random maps.
    Eval(train_cmd::EvalArgs),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(args) => simulate::run(args),
        Command::Scenario(cmd) => scenario_cmd::run(cmd),
        Command::Train(args) => train_cmd::run_train(args),
        Command::Eval(args) => train_cmd::run_eval(args),
        Command::Bench(cmd) => bench::run(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
