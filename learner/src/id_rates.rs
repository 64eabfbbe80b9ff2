//! Per-identity rates (issue 26, fair shares): what one id may send per
//! second on its own keys, so that one certificate's flood cannot crowd out
//! the others (it would otherwise fill the shared ingest budget, and every
//! honest batch behind it would be refused `queue/full`).
//!
//! One token bucket per id and kind of traffic: `rate` tokens a second, at
//! most `burst` held; a message of cost `n` passes when `n` tokens are
//! there, and takes them. With `--tls` the id of a key is bound to the
//! certificate that put it (the access control lets a certificate put on
//! its own id's keys only), so the bucket is the certificate's.
use std::collections::HashMap;
use std::time::Instant;

/// What one id may send per second; 0 turns a limit off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdLimits {
    /// Transitions per second one actor id may insert (`rate/transitions`).
    pub transitions_per_s: f64,
    /// Payload bytes per second one id may put on `transitions/<id>`,
    /// charged before anything is decoded or queued (`rate/bytes`).
    pub bytes_per_s: f64,
    /// Messages per second one id may put on `episodes/<id>` or
    /// `evaluations/<id>` (hellos and episode results; `rate/episodes`).
    pub episodes_per_s: f64,
    /// Queries per second one id may ask of `info/<id>` and
    /// `policy/latest/<id>` together (`rate/queries`; beyond: unanswered).
    pub queries_per_s: f64,
}

impl Default for IdLimits {
    /// Far above what one learner trains on (~200 updates/s of 256
    /// transitions, each inserted once by default), far below what one
    /// peer can send on loopback (~1 GB/s). Episodes: an honest actor ends
    /// one per episode of each env, and a random policy's InvertedPendulum
    /// episodes last a few steps (one actor of one env sent over 200 a
    /// second in the tests), so the bound is what a flood costs, not what
    /// an honest actor sends. Queries: an actor asks `info` every 200 ms at
    /// most while it waits for the learner, and `policy/latest` when it
    /// joins or lacks weights.
    fn default() -> IdLimits {
        IdLimits { transitions_per_s: 100_000.0, bytes_per_s: 64.0 * (1 << 20) as f64, episodes_per_s: 20_000.0, queries_per_s: 20.0 }
    }
}

#[derive(Debug, Clone, Copy)]
struct Bucket {
    tokens: f64,
    last: Instant,
}

/// Token buckets by id.
#[derive(Debug)]
pub struct IdRates {
    /// Tokens per second (<= 0 or non-finite: unlimited).
    rate: f64,
    /// Tokens a bucket holds at most (a fresh id starts full).
    burst: f64,
    /// Ids with a bucket at most ([`IdRates::take`] forgets the fullest to make room).
    max_ids: usize,
    buckets: HashMap<String, Bucket>,
}

impl IdRates {
    /// `rate` tokens a second per id; a bucket holds one second's worth or
    /// `min_burst`, whichever is more (so the largest allowed message can
    /// always pass at some point).
    pub fn new(rate: f64, min_burst: f64, max_ids: usize) -> IdRates {
        IdRates { rate, burst: rate.max(min_burst), max_ids: max_ids.max(1), buckets: HashMap::new() }
    }

    /// Whether this limit is on.
    pub fn limited(&self) -> bool {
        self.rate > 0.0 && self.rate.is_finite()
    }

    /// Takes `cost` tokens from `id`'s bucket at `now`; false (nothing
    /// taken) when the bucket has fewer. A new id beyond `max_ids` makes
    /// room by forgetting the fullest bucket (a full one is the same as
    /// none; a part-spent one starts full again, a bounded gift).
    pub fn take(&mut self, id: &str, cost: f64, now: Instant) -> bool {
        if !self.limited() {
            return true;
        }
        let (rate, burst) = (self.rate, self.burst);
        let refill = |b: &Bucket| (b.tokens + rate * now.saturating_duration_since(b.last).as_secs_f64()).min(burst);
        if !self.buckets.contains_key(id) && self.buckets.len() >= self.max_ids {
            let fullest = self.buckets.iter().max_by(|x, y| refill(x.1).total_cmp(&refill(y.1))).map(|(k, _)| k.clone());
            if let Some(k) = fullest {
                self.buckets.remove(&k);
            }
        }
        let b = self.buckets.entry(id.to_string()).or_insert(Bucket { tokens: burst, last: now });
        let tokens = refill(b);
        b.last = now;
        let passed = tokens >= cost;
        b.tokens = if passed { tokens - cost } else { tokens };
        passed
    }

    /// Ids with a bucket now.
    pub fn len(&self) -> usize {
        self.buckets.len()
    }

    /// Whether no id has a bucket.
    pub fn is_empty(&self) -> bool {
        self.buckets.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_flood_is_cut_to_the_rate_and_others_are_untouched() {
        let t0 = Instant::now();
        let mut r = IdRates::new(100.0, 10.0, 16);
        // One second of burst, then nothing until tokens come back.
        assert_eq!((0..150).filter(|_| r.take("flood", 1.0, t0)).count(), 100);
        assert!(!r.take("flood", 1.0, t0));
        // Another id has its own bucket.
        assert!(r.take("honest", 50.0, t0));
        // Over 10 s at 1000 asks a second, the flood gets its 100/s (plus the burst it had spent).
        let mut passed = 0;
        for i in 1..=10_000 {
            if r.take("flood", 1.0, t0 + Duration::from_millis(i)) {
                passed += 1;
            }
        }
        assert!((995..=1001).contains(&passed), "{passed}");
    }

    #[test]
    fn a_message_larger_than_one_second_of_rate_still_passes() {
        let t0 = Instant::now();
        let mut r = IdRates::new(10.0, 500.0, 4);
        assert!(r.take("a", 500.0, t0));
        assert!(!r.take("a", 500.0, t0 + Duration::from_secs(10)));
        assert!(r.take("a", 500.0, t0 + Duration::from_secs(50)));
    }

    #[test]
    fn ids_are_bounded_and_the_fullest_bucket_is_forgotten() {
        let t0 = Instant::now();
        let mut r = IdRates::new(1.0, 10.0, 2);
        assert!(r.take("a", 10.0, t0));
        assert!(r.take("b", 1.0, t0));
        assert!(r.take("c", 1.0, t0), "b's bucket (the fullest) made room");
        assert_eq!(r.len(), 2);
        assert!(!r.take("a", 1.0, t0), "a, the spender, is still tracked and still empty");
    }

    #[test]
    fn zero_is_unlimited() {
        let mut r = IdRates::new(0.0, 0.0, 1);
        let t0 = Instant::now();
        assert!((0..10_000).all(|i| r.take(&i.to_string(), 1e9, t0)));
        assert!(r.is_empty());
    }
}
