//! `sacmrl-scheduler`: the scheduler service on its own (the same as `sacmrl scheduler`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "sacmrl-scheduler",
    version,
    about = "The sacmrl scheduler service (TSHR task leases over gRPC)"
)]
struct Cli {
    #[command(flatten)]
    args: sacmrl_scheduler_svc::SchedulerCli,
    #[command(flatten)]
    log: sacmrl_runtime::LogArgs,
}

fn main() {
    let cli = Cli::parse();
    sacmrl_runtime::init_tracing("scheduler", cli.log.log_format);
    if let Err(e) = sacmrl_scheduler_svc::run_cli(cli.args) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
