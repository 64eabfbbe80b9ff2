//! The actor's counters ([`ActorStats`], shared with the network tasks) and
//! its `--status` file ([`ActorStatus`]).
use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use super::Shared;
use crate::inbound::Refusals;

/// The actor's `--status` file.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct ActorStatus {
    pub actor_id: String,
    pub env_steps: u64,
    pub batches_sent: u64,
    pub batches_dropped: u64,
    pub outbox: usize,
    pub policy_version: u64,
    pub weights_applied: u64,
    pub last_apply_latency_us: u64,
    pub episodes: u64,
    pub learner_alive: bool,
    /// The learner epoch this actor accepts weights and control from.
    #[serde(default)]
    pub learner_epoch: u64,
    /// Refused network messages by reason code.
    #[serde(default)]
    pub refused: BTreeMap<String, u64>,
    /// Return of the last episode (the evaluator's: deterministic).
    #[serde(default)]
    pub last_episode_return: Option<f64>,
    /// Bytes in the outbox.
    #[serde(default)]
    pub outbox_bytes: usize,
    /// zenoh sessions opened so far (1 + relinks after the learner fell silent).
    #[serde(default)]
    pub links: u64,
    /// Publication-to-application latencies of the last (up to 128) weights applied, microseconds, oldest first.
    #[serde(default)]
    pub recent_apply_latency_us: Vec<u64>,
    /// Times the env loop waited for the learner's acknowledgements (flow control, `--max-unacked`).
    #[serde(default)]
    pub flow_waits: u64,
    /// Times the flow-control window slid after 2 s without an acknowledgement from a learner that was there.
    #[serde(default)]
    pub ack_timeouts: u64,
    /// Weights received and accepted into the slot (decoded, of the learner's
    /// epoch, newer); a newer arrival can replace one before it is applied.
    #[serde(default)]
    pub weights_received: u64,
    /// Publication-to-receipt latencies of the last (up to 128) weights
    /// received, microseconds, oldest first: the transport's share of the
    /// apply latency (the rest is waiting for the env loop, and the load).
    #[serde(default)]
    pub recent_receive_latency_us: Vec<u64>,
    /// A lockstep run: the ticks (vector steps) done, and how often the env
    /// loop waited for a tick's policy version.
    #[serde(default)]
    pub lockstep_tick: u64,
    #[serde(default)]
    pub lockstep_waits: u64,
    /// Lockstep batches sent again for want of an acknowledgement.
    #[serde(default)]
    pub lockstep_resends: u64,
}

/// Counters of one actor (shared with the network tasks).
#[derive(Debug, Default)]
pub struct ActorStats {
    pub env_steps: AtomicU64,
    pub batches_sent: AtomicU64,
    pub batches_dropped: AtomicU64,
    pub policy_version: AtomicU64,
    pub weights_applied: AtomicU64,
    /// Latency from publication to application of the last weights, microseconds.
    pub last_apply_latency_us: AtomicU64,
    pub episodes: AtomicU64,
    /// The learner's epoch (from its info reply; 0 before).
    pub learner_epoch: AtomicU64,
    /// Refused network messages by reason code.
    pub refused: Refusals,
    /// Return of the last episode, f64 bits (NaN bits: none yet).
    pub last_episode_return: AtomicU64,
    /// Publication-to-application latencies of the last [`RECENT_LATENCIES`] weights applied, microseconds, oldest first.
    pub recent_apply_latency_us: Mutex<VecDeque<u64>>,
    /// The learner's acknowledgement of this actor id (its control's `acks`): incarnation, next sequence number.
    pub acked_incarnation: AtomicU64,
    pub acked_next_seq: AtomicU64,
    /// Times the env loop waited for acknowledgements (flow control).
    pub flow_waits: AtomicU64,
    /// Times the window slid without an acknowledgement ([`ACK_TIMEOUT`]).
    pub ack_timeouts: AtomicU64,
    /// Weights accepted into the slot.
    pub weights_received: AtomicU64,
    /// Publication-to-receipt latencies of the last [`RECENT_LATENCIES`] weights received, microseconds, oldest first.
    pub recent_receive_latency_us: Mutex<VecDeque<u64>>,
    /// Lockstep ticks done.
    pub lockstep_tick: AtomicU64,
    /// Times the env loop waited for a lockstep tick's policy version.
    pub lockstep_waits: AtomicU64,
    /// Lockstep batches sent again for want of an acknowledgement.
    pub lockstep_resends: AtomicU64,
}

/// Keeps the last [`RECENT_LATENCIES`] values, oldest first.
pub(super) fn remember(recent: &Mutex<VecDeque<u64>>, v: u64) {
    let mut recent = recent.lock().unwrap_or_else(|e| e.into_inner());
    if recent.len() == RECENT_LATENCIES {
        recent.pop_front();
    }
    recent.push_back(v);
}

/// How many apply latencies the status keeps (`ActorStatus::recent_apply_latency_us`).
pub const RECENT_LATENCIES: usize = 128;

impl ActorStatus {
    /// The status now: the counters, the outbox, what the actor knows of the learner.
    pub(super) fn now(id: &str, sh: &Shared, links: u64) -> ActorStatus {
        let stats = &sh.stats;
        let recent = |m: &Mutex<VecDeque<u64>>| m.lock().unwrap_or_else(|e| e.into_inner()).iter().copied().collect();
        ActorStatus {
            actor_id: id.to_string(),
            env_steps: stats.env_steps.load(Ordering::Relaxed),
            batches_sent: stats.batches_sent.load(Ordering::Relaxed),
            batches_dropped: stats.batches_dropped.load(Ordering::Relaxed),
            outbox: sh.outbox.len(),
            policy_version: stats.policy_version.load(Ordering::Relaxed),
            weights_applied: stats.weights_applied.load(Ordering::Relaxed),
            last_apply_latency_us: stats.last_apply_latency_us.load(Ordering::Relaxed),
            episodes: stats.episodes.load(Ordering::Relaxed),
            learner_alive: sh.learner_alive.load(Ordering::Relaxed),
            learner_epoch: stats.learner_epoch.load(Ordering::Relaxed),
            refused: stats.refused.by_reason(),
            last_episode_return: Some(f64::from_bits(stats.last_episode_return.load(Ordering::Relaxed))).filter(|r| r.is_finite()),
            outbox_bytes: sh.outbox.bytes(),
            links,
            recent_apply_latency_us: recent(&stats.recent_apply_latency_us),
            flow_waits: stats.flow_waits.load(Ordering::Relaxed),
            ack_timeouts: stats.ack_timeouts.load(Ordering::Relaxed),
            weights_received: stats.weights_received.load(Ordering::Relaxed),
            recent_receive_latency_us: recent(&stats.recent_receive_latency_us),
            lockstep_tick: stats.lockstep_tick.load(Ordering::Relaxed),
            lockstep_waits: stats.lockstep_waits.load(Ordering::Relaxed),
            lockstep_resends: stats.lockstep_resends.load(Ordering::Relaxed),
        }
    }

    /// Writes the status file atomically (a failure is logged; the actor goes on).
    pub(super) fn write(&self, path: &std::path::Path) {
        if let Err(e) = serde_json::to_vec(self).map_err(std::io::Error::other).and_then(|b| maxent_proto::write_atomic(path, &b)) {
            tracing::warn!("actor status: {e}");
        }
    }
}

/// The progress line every 5 s.
pub(super) fn log_progress(sh: &Shared, started: Instant, links: u64) {
    let stats = &sh.stats;
    tracing::info!(
        steps = stats.env_steps.load(Ordering::Relaxed),
        sps = stats.env_steps.load(Ordering::Relaxed) as f64 / started.elapsed().as_secs_f64().max(1e-9),
        sent = stats.batches_sent.load(Ordering::Relaxed),
        dropped = stats.batches_dropped.load(Ordering::Relaxed),
        outbox = sh.outbox.len(),
        policy_version = stats.policy_version.load(Ordering::Relaxed),
        learner_alive = sh.learner_alive.load(Ordering::Relaxed),
        links,
        "actor progress"
    );
}
