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
    #[command(flatten)]
    log: sacmrl_runtime::LogArgs,
}

fn main() {
    let cli = Cli::parse();
    sacmrl_runtime::init_tracing("worker", cli.log.log_format);
    if let Err(e) = sacmrl_rollout_worker::run_cli(cli.args) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
