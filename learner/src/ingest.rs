//! What may reach the replay buffer, in one place.
//!
//! Every payload that arrives on `maxent/<run>/transitions/<id>` passes
//! [`TransitionGate::admit`] before the training thread sees it, and every
//! payload on `maxent/<run>/episodes/<id>` or `evaluations/<id>` passes
//! [`admit_episode`] (bound to the key's id; evaluations only from evaluators):
//!
//! ```text
//!   zenoh sample ──▶ byte budget ──▶ decode ──▶ kind ──▶ validate ──▶ key id = payload id
//!   (QueueBudget: in-flight bytes)   (codec)            (sizes, finite, |v| <= bound)
//!        ──▶ sequence (duplicates, stale incarnations, checked arithmetic)
//!        ──▶ pause quota (the rate limiter, enforced) ──▶ training thread ──▶ replay
//! ```
//!
//! Each refusal is counted under a fixed reason code ([`Rejections`]), so no
//! sender can grow the learner's memory by choosing what it sends: the
//! sequence table and the pause quotas are bounded by [`IngestConfig::max_actors`],
//! the queue between zenoh and the training thread by
//! [`IngestConfig::queue_bytes`].
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

use maxent_proto::codec::{self, short, Invalid};
use maxent_proto::msg::{EpisodeResult, Hello, TransitionBatch};
use maxent_proto::{EnvSpec, Keys, Message};

use crate::id_rates::{IdLimits, IdRates};

/// Limits of the ingest layer.
#[derive(Debug, Clone, PartialEq)]
pub struct IngestConfig {
    /// Largest |value| of an observation or reward accepted (rewards, obs, next_obs).
    pub max_abs_value: f32,
    /// Transitions each actor may still insert while the rate limiter
    /// pauses the actors, per pause, counted from the pause's first
    /// transition (what was in flight when the pause came fits in it).
    pub pause_quota: u64,
    /// How long after a pause begins batches are admitted without counting
    /// against the quota (default 0: a free grace let any sender insert
    /// without limit for its length, every pause).
    pub pause_grace: std::time::Duration,
    /// Actors tracked at once (sequence numbers, pause quotas, liveliness);
    /// the least recently seen is forgotten beyond this.
    pub max_actors: usize,
    /// Bytes of payloads in flight between zenoh and the replay buffer; a
    /// payload that does not fit is dropped and counted (`queue/full`).
    pub queue_bytes: usize,
    /// The revocation list ([`crate::revoked`]; `--tls DIR` gives `DIR/revoked.txt`), read again when it changes.
    pub revoked: Option<std::path::PathBuf>,
    /// What one id may send per second ([`crate::id_rates`]).
    pub id_limits: IdLimits,
}

impl Default for IngestConfig {
    fn default() -> Self {
        IngestConfig {
            max_abs_value: codec::DEFAULT_MAX_ABS_VALUE,
            pause_quota: 4096,
            pause_grace: std::time::Duration::ZERO,
            max_actors: 1024,
            queue_bytes: 256 << 20,
            revoked: None,
            id_limits: IdLimits::default(),
        }
    }
}

/// Refusals counted by fixed reason code: [`maxent_net::Refusals`], the same counter the actor keeps.
pub use maxent_net::Refusals as Rejections;

/// Bytes in flight between zenoh and the replay buffer, with a cap.
#[derive(Debug)]
pub struct QueueBudget {
    used: AtomicUsize,
    cap: usize,
}

impl QueueBudget {
    pub fn new(cap: usize) -> QueueBudget {
        QueueBudget { used: AtomicUsize::new(0), cap }
    }
    /// Takes `n` bytes of the budget if they fit.
    pub fn try_acquire(&self, n: usize) -> bool {
        self.used
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |u| u.checked_add(n).filter(|&t| t <= self.cap))
            .is_ok()
    }
    /// Gives `n` bytes back.
    pub fn release(&self, n: usize) {
        let _ = self.used.fetch_update(Ordering::AcqRel, Ordering::Acquire, |u| Some(u.saturating_sub(n)));
    }
    /// Bytes in flight now.
    pub fn used(&self) -> usize {
        self.used.load(Ordering::Acquire)
    }
}

#[derive(Debug, Clone, Copy)]
struct SeqState {
    incarnation: u64,
    next: u64,
    last_seen: u64,
}

/// The largest gap accepted in an actor's sequence numbers, batches (far
/// beyond what an outbox loses; a bigger one is a forged or corrupt number).
pub const MAX_SEQ_JUMP: u64 = 1 << 24;
/// How far ahead of the learner's clock an incarnation may be, microseconds
/// (10 minutes: hosts kept by NTP are within milliseconds; an incarnation
/// further ahead would hold the id's real batches stale until the clocks
/// passed it, so the lockout it buys is at most this long).
pub const MAX_CLOCK_SKEW_US: u64 = 600_000_000;

/// Per-actor sequence numbers, bounded to `max_actors` entries (the least
/// recently seen is evicted). One entry per actor id: a newer incarnation
/// (a restarted actor) replaces the old one, an older one is refused.
#[derive(Debug)]
pub struct Sequences {
    actors: HashMap<String, SeqState>,
    max_actors: usize,
    clock: u64,
}

impl Sequences {
    pub fn new(max_actors: usize) -> Sequences {
        Sequences { actors: HashMap::new(), max_actors: max_actors.max(1), clock: 0 }
    }

    /// Checks batch `seq` of `(actor, incarnation)` without recording it:
    /// `Ok(lost)` is the number of batches missing before it. An
    /// incarnation from the future (an actor's is its start time, in
    /// microseconds since the Unix epoch) or a jump of more than
    /// [`MAX_SEQ_JUMP`] batches is refused, so one forged batch cannot lock
    /// an actor id out.
    pub fn check(&self, actor: &str, incarnation: u64, seq: u64) -> Result<u64, &'static str> {
        seq.checked_add(1).ok_or("seq/overflow")?;
        if incarnation > maxent_proto::now_us().saturating_add(MAX_CLOCK_SKEW_US) {
            return Err("seq/future_incarnation");
        }
        let lost = match self.actors.get(actor) {
            None => 0,
            // A restarted actor: its first batches are 0, 1, ...
            Some(s) if incarnation > s.incarnation => seq,
            Some(s) if incarnation < s.incarnation => return Err("seq/stale_incarnation"),
            Some(s) if seq < s.next => return Err("seq/duplicate"),
            Some(s) => seq - s.next,
        };
        if lost > MAX_SEQ_JUMP {
            return Err("seq/jump");
        }
        Ok(lost)
    }

    /// Records batch `seq` (after [`Sequences::check`] accepted it).
    pub fn record(&mut self, actor: &str, incarnation: u64, seq: u64) {
        self.clock += 1;
        let state = SeqState { incarnation, next: seq.saturating_add(1), last_seen: self.clock };
        if let Some(s) = self.actors.get_mut(actor) {
            *s = state;
            return;
        }
        if self.actors.len() >= self.max_actors {
            if let Some(oldest) = self.actors.iter().min_by_key(|(_, s)| s.last_seen).map(|(k, _)| k.clone()) {
                self.actors.remove(&oldest);
            }
        }
        self.actors.insert(actor.to_string(), state);
    }

    /// Actors tracked.
    pub fn len(&self) -> usize {
        self.actors.len()
    }
    pub fn is_empty(&self) -> bool {
        self.actors.is_empty()
    }
}

/// A batch that passed the gate.
#[derive(Debug)]
pub struct Admitted {
    pub batch: TransitionBatch,
    /// Batches of this actor missing before this one.
    pub lost: u64,
}

/// The gate of `transitions/<id>`: decode, validate, match the key, order,
/// and the rate limiter's pause.
#[derive(Debug)]
pub struct TransitionGate {
    keys: Keys,
    spec: EnvSpec,
    cfg: IngestConfig,
    seqs: Sequences,
    /// Set by the training thread while the rate limiter pauses the actors.
    paused: Arc<AtomicBool>,
    /// When the current pause was first seen (None: not paused).
    pause_began: Option<std::time::Instant>,
    quota_used: HashMap<String, u64>,
    revoked: Arc<crate::revoked::Revoked>,
    /// Transitions per second per actor id.
    rates: IdRates,
    /// A lockstep run: a batch again (a lockstep actor's resend of what it
    /// saw no acknowledgement for) is let through; the lockstep assembler
    /// keeps it only if it lacks it.
    resends: bool,
}

impl TransitionGate {
    pub fn new(keys: Keys, spec: EnvSpec, cfg: IngestConfig, paused: Arc<AtomicBool>) -> TransitionGate {
        let seqs = Sequences::new(cfg.max_actors);
        let rates = IdRates::new(cfg.id_limits.transitions_per_s, maxent_proto::invalid::MAX_BATCH as f64, cfg.max_actors);
        TransitionGate { keys, spec, cfg, seqs, paused, pause_began: None, quota_used: HashMap::new(), revoked: Arc::default(), rates, resends: false }
    }

    /// Lets resent batches through (`--lockstep`: see [`TransitionGate::resends`]).
    pub fn with_resends(mut self, resends: bool) -> TransitionGate {
        self.resends = resends;
        self
    }

    /// Refuses the ids that `revoked` lists (`key/revoked`).
    pub fn with_revoked(mut self, revoked: Arc<crate::revoked::Revoked>) -> TransitionGate {
        self.revoked = revoked;
        self
    }

    /// Admits one payload that arrived on `key`, or says why not (a reason code).
    pub fn admit(&mut self, key: &str, bytes: &[u8]) -> Result<Admitted, (&'static str, String)> {
        let msg = codec::decode(bytes).map_err(|e| (e.code(), e.to_string()))?;
        let Message::Transitions(b) = msg else {
            let e = Invalid::Kind { got: msg.kind(), expected: "transitions" };
            return Err((e.code(), e.to_string()));
        };
        codec::validate_transitions(&b, &self.spec, self.cfg.max_abs_value).map_err(|e| (e.code(), e.to_string()))?;
        if self.keys.actor_of_transitions_key(key) != Some(b.actor_id.as_str()) {
            return Err(("key/actor_mismatch", format!("payload says actor {:?}", short(&b.actor_id, 32))));
        }
        if self.revoked.contains(&b.actor_id) {
            return Err(("key/revoked", format!("actor {:?} is revoked", short(&b.actor_id, 32))));
        }
        if !self.rates.take(&b.actor_id, b.len() as f64, std::time::Instant::now()) {
            return Err(("rate/transitions", format!("over {} transitions/s", self.cfg.id_limits.transitions_per_s)));
        }
        let lost = match self.seqs.check(&b.actor_id, b.incarnation, b.seq) {
            // A lockstep actor's resend: the assembler keeps what it lacks.
            Err("seq/duplicate") if self.resends => 0,
            r => {
                let lost = r.map_err(|c| (c, format!("seq {} incarnation {}", b.seq, b.incarnation)))?;
                self.seqs.record(&b.actor_id, b.incarnation, b.seq);
                lost
            }
        };
        let paused = self.paused.load(Ordering::Relaxed);
        if paused != self.pause_began.is_some() {
            self.quota_used.clear();
            self.pause_began = paused.then(std::time::Instant::now);
        }
        let enforced = self.pause_began.is_some_and(|t| t.elapsed() >= self.cfg.pause_grace);
        if enforced {
            if !self.quota_used.contains_key(&b.actor_id) && self.quota_used.len() >= self.cfg.max_actors {
                return Err(("rate/paused_quota", "too many actors while paused".into()));
            }
            let used = self.quota_used.entry(b.actor_id.clone()).or_insert(0);
            let after = used.saturating_add(b.len() as u64);
            if after > self.cfg.pause_quota {
                return Err(("rate/paused_quota", format!("{after} transitions while paused (quota {})", self.cfg.pause_quota)));
            }
            *used = after;
        }
        Ok(Admitted { batch: b, lost })
    }
}

/// What may arrive on `episodes`.
#[derive(Debug, Clone, PartialEq)]
pub enum EpisodeMsg {
    Hello(Hello),
    Episode(EpisodeResult),
}

/// The largest payload accepted on `episodes/<id>` or `evaluations/<id>` (a hello or an episode result is tens of bytes).
pub const MAX_EPISODE_PAYLOAD: usize = 4096;

/// Admits one payload of `episodes/<id>` or `evaluations/<id>` (`key`), or
/// says why not. The id in the key must be the payload's (with `--tls`, the
/// access control lets each certificate put on its own id's keys only), and
/// evaluations come only on `evaluations/<id>`, which only evaluator
/// certificates may put on: a training actor cannot report an evaluation.
pub fn admit_episode(keys: &Keys, key: &str, bytes: &[u8], spec: &EnvSpec, max_abs_value: f32) -> Result<EpisodeMsg, (&'static str, String)> {
    if bytes.len() > MAX_EPISODE_PAYLOAD {
        return Err(("decode/too_large", format!("{} bytes on an episodes key", bytes.len())));
    }
    let (key_id, on_evaluations) = match (keys.id_in(key, "episodes"), keys.id_in(key, "evaluations")) {
        (Some(id), _) => (id, false),
        (None, Some(id)) => (id, true),
        (None, None) => return Err(("key/unknown", format!("{:?} is not an episodes or evaluations key", short(key, 64)))),
    };
    let msg = codec::decode(bytes).map_err(|e| (e.code(), e.to_string()))?;
    codec::validate(&msg, spec, max_abs_value).map_err(|e| (e.code(), e.to_string()))?;
    let (actor_id, eval) = match &msg {
        Message::Hello(h) => (h.actor_id.as_str(), h.eval),
        Message::Episode(e) => (e.actor_id.as_str(), e.eval),
        other => {
            let e = Invalid::Kind { got: other.kind(), expected: "hello or episode" };
            return Err((e.code(), e.to_string()));
        }
    };
    if actor_id != key_id {
        return Err(("key/actor_mismatch", format!("payload says actor {:?}", short(actor_id, 32))));
    }
    if eval != on_evaluations {
        let why = if eval { "an evaluation on episodes/<id>: only evaluators report evaluations, on evaluations/<id>" } else { "a training episode on evaluations/<id>" };
        return Err(("key/eval_mismatch", why.into()));
    }
    Ok(match msg {
        Message::Hello(h) => EpisodeMsg::Hello(h),
        Message::Episode(e) => EpisodeMsg::Episode(e),
        _ => unreachable!("matched above"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> EnvSpec {
        EnvSpec::lookup("InvertedPendulum-v5").unwrap()
    }

    fn batch(id: &str, incarnation: u64, seq: u64, n: usize) -> TransitionBatch {
        TransitionBatch {
            actor_id: id.into(),
            seq,
            incarnation,
            policy_version: 1,
            obs: vec![0.1; n * 4],
            actions: vec![0.5; n],
            rewards: vec![1.0; n],
            next_obs: vec![0.2; n * 4],
            terminated: vec![false; n],
            truncated: vec![false; n],
            env_index: vec![0; n],
            episode_step: (0..n as u32).collect(),
            lockstep_state: None,
        }
    }

    fn gate(cfg: IngestConfig) -> (TransitionGate, Arc<AtomicBool>) {
        let paused = Arc::new(AtomicBool::new(false));
        (TransitionGate::new(Keys::new("r").unwrap(), spec(), cfg, paused.clone()), paused)
    }

    fn put(g: &mut TransitionGate, key_id: &str, b: &TransitionBatch) -> Result<u64, &'static str> {
        g.admit(&format!("maxent/r/transitions/{key_id}"), &codec::encode(&Message::Transitions(b.clone()))).map(|a| a.lost).map_err(|e| e.0)
    }

    #[test]
    fn the_key_must_name_the_payloads_actor() {
        let (mut g, _) = gate(IngestConfig::default());
        assert_eq!(put(&mut g, "a1", &batch("a2", 1, 0, 4)), Err("key/actor_mismatch"));
        assert_eq!(put(&mut g, "a1", &batch("a1", 1, 0, 4)), Ok(0));
        assert!(g.admit("maxent/other/transitions/a1", &codec::encode(&Message::Transitions(batch("a1", 1, 1, 4)))).is_err());
    }

    #[test]
    fn old_duplicate_and_overflowing_sequence_numbers_are_dropped() {
        let (mut g, _) = gate(IngestConfig::default());
        assert_eq!(put(&mut g, "a", &batch("a", 5, 0, 4)), Ok(0));
        assert_eq!(put(&mut g, "a", &batch("a", 5, 0, 4)), Err("seq/duplicate"));
        assert_eq!(put(&mut g, "a", &batch("a", 5, 3, 4)), Ok(2), "a gap is loss");
        assert_eq!(put(&mut g, "a", &batch("a", 5, 1, 4)), Err("seq/duplicate"), "older than the newest");
        assert_eq!(put(&mut g, "a", &batch("a", 4, 9, 4)), Err("seq/stale_incarnation"));
        assert_eq!(put(&mut g, "a", &batch("a", 5, u64::MAX, 4)), Err("seq/overflow"));
        assert_eq!(put(&mut g, "a", &batch("a", 6, 0, 4)), Ok(0), "a restarted actor starts over");
        assert_eq!(put(&mut g, "a", &batch("a", 6, 1 << 30, 4)), Err("seq/jump"), "no lock-out by one huge sequence number");
        assert_eq!(put(&mut g, "a", &batch("a", u64::MAX, 0, 4)), Err("seq/future_incarnation"), "nor by an incarnation from the future");
        let ahead = maxent_proto::now_us() + 11 * 60 * 1_000_000;
        assert_eq!(put(&mut g, "a", &batch("a", ahead, 0, 4)), Err("seq/future_incarnation"), "11 minutes ahead is the future (issue 26 measured a lockout at 23 h)");
        assert_eq!(put(&mut g, "a", &batch("a", 6, 1, 4)), Ok(0), "the real actor goes on");
        assert_eq!(put(&mut g, "a", &batch("a", 7, 3, 4)), Ok(3), "a restart's missing first batches are lost");
    }

    #[test]
    fn poisoned_values_are_refused() {
        let (mut g, _) = gate(IngestConfig::default());
        let mut b = batch("a", 1, 0, 4);
        b.rewards[2] = 3e38;
        assert_eq!(put(&mut g, "a", &b), Err("invalid/out_of_bounds"));
        let (mut g, _) = gate(IngestConfig { max_abs_value: 1e39_f64 as f32, ..IngestConfig::default() });
        assert_eq!(put(&mut g, "a", &b), Ok(0), "the bound is the configured one");
    }

    #[test]
    fn the_pause_is_enforced_with_a_per_actor_quota() {
        let (mut g, paused) = gate(IngestConfig { pause_quota: 10, pause_grace: std::time::Duration::ZERO, ..IngestConfig::default() });
        assert!(put(&mut g, "a", &batch("a", 1, 0, 8)).is_ok());
        paused.store(true, Ordering::Relaxed);
        assert!(put(&mut g, "a", &batch("a", 1, 1, 8)).is_ok(), "in flight when the pause began");
        assert_eq!(put(&mut g, "a", &batch("a", 1, 2, 8)), Err("rate/paused_quota"));
        assert!(put(&mut g, "b", &batch("b", 1, 0, 8)).is_ok(), "the quota is per actor");
        paused.store(false, Ordering::Relaxed);
        assert!(put(&mut g, "a", &batch("a", 1, 3, 8)).is_ok());
        paused.store(true, Ordering::Relaxed);
        assert!(put(&mut g, "a", &batch("a", 1, 4, 8)).is_ok(), "a new pause, a new quota");
    }

    #[test]
    fn batches_in_flight_when_a_pause_begins_are_admitted() {
        let (mut g, paused) = gate(IngestConfig { pause_quota: 10, pause_grace: std::time::Duration::from_secs(3600), ..IngestConfig::default() });
        paused.store(true, Ordering::Relaxed);
        for seq in 0..100 {
            assert!(put(&mut g, "a", &batch("a", 1, seq, 8)).is_ok(), "within the grace period");
        }
    }

    #[test]
    fn one_actors_flood_is_cut_to_its_rate_and_the_others_go_on() {
        let limits = IdLimits { transitions_per_s: 1000.0, ..IdLimits::default() };
        let (mut g, _) = gate(IngestConfig { id_limits: limits, ..IngestConfig::default() });
        // A burst of one second's worth passes (with MAX_BATCH the burst is at least one largest batch).
        let burst = limits.transitions_per_s.max(maxent_proto::invalid::MAX_BATCH as f64) as u64;
        let mut admitted = 0;
        for seq in 0..(burst / 100 + 50) {
            if put(&mut g, "flood", &batch("flood", 1, seq, 100)).is_ok() {
                admitted += 100;
            }
        }
        // Refilled at 1000/s while the loop runs: allow a second of it.
        assert!((burst - 100..burst + 1000).contains(&admitted), "{admitted} of a {burst} burst");
        assert_eq!(put(&mut g, "flood", &batch("flood", 1, 10_000, 100)), Err("rate/transitions"));
        assert_eq!(put(&mut g, "honest", &batch("honest", 1, 0, 100)), Ok(0), "another id has its own share");
    }

    #[test]
    fn tracked_actors_are_bounded() {
        let (mut g, _) = gate(IngestConfig { max_actors: 8, ..IngestConfig::default() });
        for i in 0..1000 {
            let id = format!("a{i}");
            assert!(put(&mut g, &id, &batch(&id, i, 0, 1)).is_ok());
        }
        assert_eq!(g.seqs.len(), 8);
        let mut s = Sequences::new(2);
        s.record("x", 1, 0);
        s.record("y", 1, 0);
        s.record("x", 1, 1);
        s.record("z", 1, 0); // evicts y, the least recently seen
        assert_eq!(s.check("x", 1, 1), Err("seq/duplicate"));
        assert_eq!(s.check("y", 1, 0), Ok(0));
    }

    #[test]
    fn rejections_are_keyed_by_a_fixed_set_of_codes() {
        let (mut g, _) = gate(IngestConfig::default());
        let r = Rejections::default();
        for i in 0..500 {
            let id = format!("intruder-{i}-{}", "x".repeat(40));
            if let Err((code, detail)) = put(&mut g, "a", &batch(&id, 1, 0, 1)).map_err(|c| (c, String::new())) {
                r.count(code, "k", &detail);
            }
        }
        assert_eq!(r.total(), 500);
        assert_eq!(r.by_reason().len(), 1, "{:?}", r.by_reason());
    }

    #[test]
    fn the_byte_budget_caps_what_is_in_flight() {
        let q = QueueBudget::new(100);
        assert!(q.try_acquire(60));
        assert!(!q.try_acquire(41));
        assert!(q.try_acquire(40));
        q.release(60);
        assert_eq!(q.used(), 40);
        assert!(!q.try_acquire(usize::MAX));
    }

    #[test]
    fn episodes_gate() {
        let keys = Keys::new("t").unwrap();
        let on = |key: String, m: Message| admit_episode(&keys, &key, &codec::encode(&m), &spec(), 1e6).map_err(|e| e.0);
        let e = |m: Message| on(keys.evaluations("a"), m);
        let ok = EpisodeResult { actor_id: "a".into(), episode_return: 1000.0, length: 1000, eval: true, policy_version: 3 };
        assert!(e(Message::Episode(ok.clone())).is_ok());
        assert_eq!(e(Message::Episode(EpisodeResult { length: 5000, ..ok.clone() })), Err("invalid/episode_length"));
        assert_eq!(e(Message::Episode(EpisodeResult { episode_return: 999_999.0, ..ok.clone() })), Err("invalid/return_above_env_max"));
        assert_eq!(e(Message::Transitions(batch("a", 1, 0, 1))), Err("invalid/kind"));
        assert_eq!(admit_episode(&keys, &keys.evaluations("a"), &vec![0u8; 10_000], &spec(), 1e6).map_err(|e| e.0), Err("decode/too_large"));
        // Bound to the key: the id, and evaluations only on evaluations/<id>.
        assert_eq!(on(keys.evaluations("b"), Message::Episode(ok.clone())), Err("key/actor_mismatch"));
        assert_eq!(on(keys.episodes("a"), Message::Episode(ok.clone())), Err("key/eval_mismatch"), "a training actor cannot report an evaluation");
        let train = EpisodeResult { eval: false, ..ok.clone() };
        assert!(on(keys.episodes("a"), Message::Episode(train.clone())).is_ok());
        assert_eq!(on(keys.evaluations("a"), Message::Episode(train)), Err("key/eval_mismatch"));
        let hello = Hello { actor_id: "a".into(), n_envs: 1, eval: false };
        assert!(on(keys.episodes("a"), Message::Hello(hello.clone())).is_ok());
        assert_eq!(on(keys.episodes("b"), Message::Hello(hello)), Err("key/actor_mismatch"));
        assert_eq!(on("maxent/t/episodes".into(), Message::Episode(ok)), Err("key/unknown"));
    }
}
