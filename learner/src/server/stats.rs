//! The counters the learner's tasks share ([`Stats`]) and the `status.json`
//! the trainer makes of them ([`Status`]).
use std::collections::{BTreeMap, HashSet};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use maxent_proto::msg::EpisodeResult;

use crate::durable::IoFailures;
use crate::ingest::Rejections;

/// Counters shared by the tasks (all monotone).
#[derive(Debug, Default)]
pub struct Stats {
    pub received: AtomicU64,
    pub lost_batches: AtomicU64,
    pub inserted: AtomicU64,
    pub updates: AtomicU64,
    pub policy_version: AtomicU64,
    pub lag_sum: AtomicU64,
    pub lag_count: AtomicU64,
    pub episodes: AtomicU64,
    pub eval_episodes: AtomicU64,
    /// Updates rolled back because a loss or a parameter was not finite.
    pub non_finite_updates: AtomicU64,
    /// Refused payloads, by reason code.
    pub rejections: Rejections,
    /// Failed writes, by what was written.
    pub io_failures: IoFailures,
    /// Actor ids with a live liveliness token (at most `max_actors`).
    pub alive: Mutex<HashSet<String>>,
    /// Recent training returns and evaluation returns (the last [`RECENT_RETURNS`] of each).
    pub returns: Mutex<(Vec<f64>, Vec<f64>)>,
    /// Set while the rate limiter pauses the actors (the ingest gate enforces it).
    pub paused: Arc<AtomicBool>,
    /// Transitions of uniformly random actions (batches of policy version 0)
    /// that arrived after `--start-steps` were in the buffer: warm-up that was
    /// in flight (over a slow link, when the pause came) or from an actor
    /// without weights yet. Discarded, not inserted: `--start-steps` is how
    /// much random data the run asked for.
    /// Lockstep batches that arrived again (an actor's resend of one the assembler had).
    pub lockstep_duplicates: AtomicU64,
    pub warmup_surplus: AtomicU64,
}

/// Episode returns kept for the status.
pub const RECENT_RETURNS: usize = 100;

/// Where a lockstep run stands (`status.json`'s `lockstep`).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct LockstepStatus {
    /// The next tick (vector step of every env) to go in.
    pub tick: u64,
    /// Env steps gone in (ticks x envs).
    pub global_step: u64,
    /// The actors whose batch of `tick` has not come: the run waits for them.
    pub waiting_on: Vec<String>,
}

/// The learner's `status.json`: what tests and operators read.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Status {
    pub run: String,
    pub env: String,
    /// Lockstep batches that arrived again and were dropped (resends of batches it had).
    #[serde(default)]
    pub lockstep_duplicates: u64,
    /// A lockstep run: the next tick to go in and whose batch of it has not come.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lockstep: Option<LockstepStatus>,
    pub updates: u64,
    pub inserted: u64,
    pub policy_version: u64,
    pub actors_alive: Vec<String>,
    /// Transitions of random actions that arrived after `--start-steps` were in the buffer (discarded).
    #[serde(default)]
    pub warmup_surplus: u64,
    /// Admitted transitions waiting for the rate limiter (the fair queue, all ids).
    #[serde(default)]
    pub waiting: u64,
    /// Transitions inserted per actor id (what each id's fair share came
    /// to; at most `--max-actors` ids, the least recent forgotten).
    #[serde(default)]
    pub inserted_by_actor: BTreeMap<String, u64>,
    pub received: u64,
    pub rejected: u64,
    pub lost_batches: u64,
    pub mean_policy_lag: f64,
    pub updates_per_s: f64,
    pub inserts_per_s: f64,
    pub episodes: u64,
    pub eval_episodes: u64,
    pub recent_return: Option<f64>,
    pub last_eval_return: Option<f64>,
    pub best_eval_return: Option<f64>,
    /// Refusals by reason code (a fixed set: `decode/*`, `invalid/*`, `key/*`, `seq/*`, `rate/*`, `queue/*`).
    pub rejections: BTreeMap<String, u64>,
    pub resumed_from_updates: u64,
    /// The learner is behind its rate limiter: admitted batches wait in the
    /// fair queue (the actors are not paused: their windows hold them back).
    pub paused: bool,
    pub warmup: bool,
    /// Updates rolled back because a loss or parameter was not finite.
    #[serde(default)]
    pub non_finite_updates: u64,
    /// Failed writes by what was written (`checkpoint`, `status`, `metrics`).
    #[serde(default)]
    pub io_failures: BTreeMap<String, u64>,
    /// Checkpoints written by this process.
    #[serde(default)]
    pub checkpoints: u64,
    /// The learner process's epoch (what actors accept weights from).
    #[serde(default)]
    pub epoch: u64,
}

pub fn record_episode(stats: &Stats, e: &EpisodeResult) {
    let mut r = stats.returns.lock().unwrap_or_else(|e| e.into_inner());
    let list = if e.eval {
        stats.eval_episodes.fetch_add(1, Ordering::Relaxed);
        &mut r.1
    } else {
        stats.episodes.fetch_add(1, Ordering::Relaxed);
        &mut r.0
    };
    list.push(e.episode_return);
    if list.len() > RECENT_RETURNS {
        list.drain(..RECENT_RETURNS / 2);
    }
}
