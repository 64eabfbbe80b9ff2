use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,zenoh=warn,zenoh::net::runtime::orchestrator=error,mujoco=warn".into()))
        .with_writer(std::io::stderr)
        .init();
    let cli = maxent_actor::cli::Cli::parse();
    cli.configure_process();
    let shutdown = Arc::new(AtomicBool::new(false));
    maxent_actor::signals::on_terminate({
        let s = shutdown.clone();
        move || s.store(true, Ordering::Relaxed)
    });
    maxent_actor::cli::run(cli, shutdown)
}
