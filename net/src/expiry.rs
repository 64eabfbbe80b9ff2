//! Certificate expiry: what a process checks of the certificates it uses
//! when it starts, and every hour while it runs (issue 26). An expired one
//! at start is a clear error naming the
//! renewal command instead of a TLS handshake failure; one that expires
//! within [`WARN_BEFORE`] is a warning. Links already open close when the
//! peer's certificate expires (zenoh's `close_link_on_expiration`, set by
//! `secure_*`).
use std::path::Path;
use std::time::Duration;

use x509_parser::pem::Pem;

use crate::ZenohConfigError;

/// How long before expiry a certificate in use is warned about.
pub const WARN_BEFORE: Duration = Duration::from_secs(7 * 24 * 3600);

/// When the certificate in PEM file `path` stops being valid, as seconds since the Unix epoch.
pub fn not_after(path: &Path) -> Result<i64, ZenohConfigError> {
    let bad = |e: String| ZenohConfigError(format!("{}: {e}", path.display()));
    let text = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    let (pem, _) = Pem::read(std::io::Cursor::new(&text)).map_err(|e| bad(format!("not a PEM certificate: {e}")))?;
    let cert = pem.parse_x509().map_err(|e| bad(format!("not an X.509 certificate: {e}")))?;
    Ok(cert.validity().not_after.timestamp())
}

/// Checks the certificates `names` (files of `dir`) at `now` (Unix seconds):
/// an error if one has expired, a warning for each that expires within
/// [`WARN_BEFORE`]; returns the seconds left of the first to expire.
pub fn check(dir: &Path, names: &[&str], now: i64) -> Result<i64, ZenohConfigError> {
    let mut soonest = i64::MAX;
    for name in names {
        let path = dir.join(name);
        let end = not_after(&path)?;
        let left = end - now;
        if left <= 0 {
            return Err(ZenohConfigError(format!(
                "{} expired {} days ago: renew the certificates with `learner certs --out {} --reuse-ca [the same --actor-id/--evaluator-id]`",
                path.display(),
                -left / 86_400,
                dir.display()
            )));
        }
        if left < WARN_BEFORE.as_secs() as i64 {
            tracing::warn!(certificate = %path.display(), hours_left = left / 3600, "certificate expires soon: renew with `learner certs --reuse-ca`");
        }
        soonest = soonest.min(left);
    }
    Ok(soonest)
}

/// How often a running process checks its certificates again ([`watch`]).
pub const WATCH_EVERY: Duration = Duration::from_secs(3600);

/// Checks `names` of `dir` again every [`WATCH_EVERY`], for the life of the
/// process (a thread): the warning within [`WARN_BEFORE`] of expiry, an
/// error line once one has expired (its links close then). A run of weeks
/// hears about its certificates while it runs, not only at its start.
pub fn watch(dir: &Path, names: &[&str]) {
    let (dir, names): (std::path::PathBuf, Vec<String>) = (dir.to_path_buf(), names.iter().map(|n| n.to_string()).collect());
    let spawned = std::thread::Builder::new().name("cert-expiry".into()).spawn(move || loop {
        std::thread::sleep(WATCH_EVERY);
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        if let Err(e) = check(&dir, &names, now()) {
            tracing::error!("{}; links close as their certificates expire", e.0);
        }
    });
    if let Err(e) = spawned {
        tracing::warn!("cannot watch the certificates' expiry: {e}");
    }
}

/// Now, as Unix seconds.
pub fn now() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs() as i64)
}
