fn main() -> anyhow::Result<()> {
    maxent_net::logging::init("info,zenoh=warn,mujoco=warn");
    let cli = <maxent_learner::cli::Cli as clap::Parser>::parse();
    cli.configure_process(); // before any thread starts
    maxent_learner::cli::run(cli, &maxent_net::signals::shutdown_flag())
}
