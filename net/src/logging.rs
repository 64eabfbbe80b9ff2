//! Tracing set-up, the same for both binaries: `RUST_LOG` if set, else the
//! binary's default filter; to stderr (stdout carries results).

/// Starts the global tracing subscriber with `default_filter` unless `RUST_LOG` says otherwise.
pub fn init(default_filter: &str) {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| default_filter.into()))
        .with_writer(std::io::stderr)
        .init();
}
