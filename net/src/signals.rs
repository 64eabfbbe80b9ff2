//! Clean shutdown on SIGINT / SIGTERM, for both binaries: a flag the run
//! loops poll ([`shutdown_flag`]), and the same flag as a future for the
//! async `run` functions ([`until_set`]).
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Calls `f` once when the process receives SIGINT or SIGTERM.
pub fn on_terminate(f: impl FnOnce() + Send + 'static) {
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
        rt.block_on(async {
            let Ok(mut term) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) else { return };
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
            f();
        });
    });
}

/// A flag that SIGINT or SIGTERM sets.
pub fn shutdown_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    on_terminate({
        let f = flag.clone();
        move || f.store(true, Ordering::Relaxed)
    });
    flag
}

/// A future that resolves once `flag` is set, looking every `period`: the
/// shutdown signal of `server::run(cfg, shutdown)`-style functions.
pub fn until_set(flag: Arc<AtomicBool>, period: Duration) -> impl std::future::Future<Output = ()> + Send + 'static {
    async move {
        while !flag.load(Ordering::Relaxed) {
            tokio::time::sleep(period).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn until_set_resolves_only_after_the_flag_is_set() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let flag = Arc::new(AtomicBool::new(false));
        let waited = rt.block_on(async {
            let f = flag.clone();
            let setter = tokio::spawn(async move {
                tokio::time::sleep(Duration::from_millis(60)).await;
                f.store(true, Ordering::Relaxed);
            });
            let t = std::time::Instant::now();
            until_set(flag.clone(), Duration::from_millis(5)).await;
            setter.await.unwrap();
            t.elapsed()
        });
        assert!(waited >= Duration::from_millis(60), "resolved before the flag was set ({waited:?})");
        assert!(flag.load(Ordering::Relaxed));
    }
}
