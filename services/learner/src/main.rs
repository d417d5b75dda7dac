//! `sacmrl-learner`: the learner service on its own (the same as `sacmrl learner`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "sacmrl-learner", version, about = "The sacmrl learner service")]
struct Cli {
    #[command(flatten)]
    args: sacmrl_learner_svc::LearnerCli,
    #[command(flatten)]
    log: sacmrl_runtime::LogArgs,
}

fn main() {
    let cli = Cli::parse();
    sacmrl_runtime::init_tracing("learner", cli.log.log_format);
    if let Err(e) = sacmrl_learner_svc::run_cli(cli.args) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
