//! `sacmrl-rollout-worker`: one rollout worker (the same as `sacmrl worker`). It links no
//! libtorch: the policy runs in pure Rust.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "sacmrl-rollout-worker",
    version,
    about = "A sacmrl rollout worker"
)]
struct Cli {
    #[command(flatten)]
    args: sacmrl_rollout_worker::WorkerCli,
}

fn main() {
    sacmrl_runtime::init_tracing("worker");
    if let Err(e) = sacmrl_rollout_worker::run_cli(Cli::parse().args) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
