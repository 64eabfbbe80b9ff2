//! Refused network messages, counted by fixed reason code: the learner's
//! ingest gate (`decode/*`, `invalid/*`, `key/*`, `seq/*`, `rate/*`,
//! `queue/*`) and the actor's inbound checks (`epoch/*`, `policy/*`,
//! `info/*`) keep one each.
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use maxent_proto::codec::short;

/// Refusals by fixed reason code. Keyed by codes, never by the sender's
/// text, so no sender grows it by choosing what it sends.
#[derive(Debug, Default)]
pub struct Refusals {
    total: AtomicU64,
    by_reason: Mutex<BTreeMap<&'static str, u64>>,
}

impl Refusals {
    /// Counts one refusal of a message on `what` (its key, or what it was);
    /// logs the first of each reason and every 1000th (`what` and `detail`
    /// shortened: a sender's text never floods the log).
    pub fn count(&self, code: &'static str, what: &str, detail: &dyn std::fmt::Display) {
        self.total.fetch_add(1, Ordering::Relaxed);
        let mut m = self.by_reason.lock().unwrap_or_else(|e| e.into_inner());
        let n = m.entry(code).or_insert(0);
        *n += 1;
        if *n == 1 || *n % 1000 == 0 {
            tracing::warn!(what = %short(what, 96), reason = code, detail = %short(&detail.to_string(), 160), count = *n, "refused a message");
        }
    }

    /// Refusals in all.
    pub fn total(&self) -> u64 {
        self.total.load(Ordering::Relaxed)
    }

    /// Refusals by reason code.
    pub fn by_reason(&self) -> BTreeMap<String, u64> {
        self.by_reason.lock().unwrap_or_else(|e| e.into_inner()).iter().map(|(k, v)| (k.to_string(), *v)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_by_code_and_in_all() {
        let r = Refusals::default();
        for i in 0..5 {
            r.count(if i % 2 == 0 { "seq/duplicate" } else { "key/actor_mismatch" }, &"x".repeat(1000), &"detail");
        }
        assert_eq!(r.total(), 5);
        assert_eq!(r.by_reason().get("seq/duplicate"), Some(&3));
        assert_eq!(r.by_reason().len(), 2);
    }
}
