fn main() -> anyhow::Result<()> {
    maxent_net::logging::init("info,zenoh=warn,zenoh::net::runtime::orchestrator=error,mujoco=warn");
    let cli = <maxent_actor::cli::Cli as clap::Parser>::parse();
    cli.configure_process();
    maxent_actor::cli::run(cli, maxent_net::signals::shutdown_flag())
}
