//! Certificate expiry: what a process checks of the certificates it uses
//! before it starts (issue 26). An expired one is a clear error naming the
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

/// Now, as Unix seconds.
pub fn now() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs() as i64)
}
