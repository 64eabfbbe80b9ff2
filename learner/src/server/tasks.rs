//! One function per zenoh task of the learner: each declares its
//! subscriber, queryable or publisher and spawns the loop that serves it.
use std::sync::atomic::Ordering;
use std::sync::{mpsc, Arc};

use maxent_proto::msg::{RunInfo, TransitionBatch};
use maxent_proto::{codec, EnvSpec, Keys, Message};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};

use super::flow::Acks;
use super::stats::{record_episode, Stats};
use crate::agent::Algo;
use crate::id_rates::{IdLimits, IdRates};
use crate::revoked::Revoked;
use crate::ingest::{admit_episode, EpisodeMsg, QueueBudget, TransitionGate, MAX_EPISODE_PAYLOAD};

/// Bytes charged to the ingest budget per queued sample on top of its payload.
const SAMPLE_OVERHEAD: usize = 256;

pub(super) fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// The transitions subscriber: zenoh's callback charges each sample's bytes
/// to the ingest budget and queues it, or refuses it (`queue/full`); it
/// never waits. The subscriber lives as long as the returned handle.
pub(super) async fn transitions(session: &zenoh::Session, keys: &Keys, stats: Arc<Stats>, budget: Arc<QueueBudget>, limits: &IdLimits, max_ids: usize) -> anyhow::Result<(zenoh::pubsub::Subscriber<()>, flume::Receiver<Sample>)> {
    let (raw_tx, raw_rx) = flume::unbounded::<Sample>();
    // Bytes per id, before anything is queued: one id's flood cannot fill
    // the budget that every id's batches share.
    let bytes_per_s = limits.bytes_per_s;
    let rates = std::sync::Mutex::new(IdRates::new(bytes_per_s, (codec::MAX_MESSAGE_BYTES + SAMPLE_OVERHEAD) as f64, max_ids));
    let keys = keys.clone();
    let subscriber = session
        .declare_subscriber(keys.transitions_all())
        .callback(move |sample| {
            stats.received.fetch_add(1, Ordering::Relaxed);
            // Payload bytes plus what a queued sample costs, so even empty puts are bounded.
            let n = sample.payload().len() + SAMPLE_OVERHEAD;
            let key = sample.key_expr().as_str();
            if let Some(id) = keys.actor_of_transitions_key(key) {
                if !rates.lock().unwrap_or_else(|e| e.into_inner()).take(id, n as f64, std::time::Instant::now()) {
                    stats.rejections.count("rate/bytes", key, &format!("{n} bytes over {bytes_per_s} bytes/s"));
                    return;
                }
            }
            if budget.try_acquire(n) {
                if raw_tx.send(sample).is_err() {
                    budget.release(n);
                }
            } else {
                stats.rejections.count("queue/full", sample.key_expr().as_str(), &format!("{n} bytes do not fit the ingest budget"));
            }
        })
        .await
        .map_err(zerr)?;
    Ok((subscriber, raw_rx))
}

/// The ingest task: each queued sample through the gate ([`crate::ingest`]),
/// admitted batches to the training thread (never waits on training).
pub(super) fn ingest(raw: flume::Receiver<Sample>, mut gate: TransitionGate, batches: mpsc::Sender<(TransitionBatch, usize)>, stats: Arc<Stats>, budget: Arc<QueueBudget>) -> JoinHandle<()> {
    tokio::spawn(async move {
        while let Ok(sample) = raw.recv_async().await {
            let n = sample.payload().len() + SAMPLE_OVERHEAD;
            let key = sample.key_expr().as_str();
            match gate.admit(key, &sample.payload().to_bytes()) {
                Ok(a) => {
                    stats.lost_batches.fetch_add(a.lost, Ordering::Relaxed);
                    if batches.send((a.batch, n)).is_err() {
                        budget.release(n);
                        break;
                    }
                }
                Err((code, detail)) => {
                    budget.release(n);
                    stats.rejections.count(code, key, &detail);
                }
            }
        }
    })
}

/// The episodes task (`key_expr`: training episodes or evaluations): hellos
/// are logged (at most one line a second), episode returns counted.
pub(super) async fn episodes(session: &zenoh::Session, keys: &Keys, key_expr: String, gate: EpisodeGate, stats: Arc<Stats>) -> anyhow::Result<JoinHandle<()>> {
    let episodes = session.declare_subscriber(key_expr).with(flume::bounded(1024)).await.map_err(zerr)?;
    let keys = keys.clone();
    let EpisodeGate { spec, max_abs_value, limits, max_ids, revoked } = gate;
    Ok(tokio::spawn(async move {
        let mut hellos = LogThrottle::new(std::time::Duration::from_secs(1));
        let mut rates = IdRates::new(limits.episodes_per_s, 1.0, max_ids);
        while let Ok(sample) = episodes.recv_async().await {
            stats.received.fetch_add(1, Ordering::Relaxed);
            let key = sample.key_expr().as_str();
            let id = keys.id_in(key, "episodes").or_else(|| keys.id_in(key, "evaluations"));
            let of_revoked = id.is_some_and(|id| revoked.contains(id));
            let within_rate = id.is_none_or(|id| rates.take(id, 1.0, std::time::Instant::now()));
            // Size first: a huge payload is never copied out of zenoh's buffers.
            let admitted = if of_revoked {
                Err(("key/revoked", "a revoked id".to_string()))
            } else if !within_rate {
                Err(("rate/episodes", format!("over {} messages/s", limits.episodes_per_s)))
            } else if sample.payload().len() > MAX_EPISODE_PAYLOAD {
                Err(("decode/too_large", format!("{} bytes", sample.payload().len())))
            } else {
                admit_episode(&keys, key, &sample.payload().to_bytes(), &spec, max_abs_value)
            };
            match admitted {
                Ok(EpisodeMsg::Hello(h)) => {
                    if let Some(more) = hellos.allow() {
                        tracing::info!(actor = %h.actor_id, envs = h.n_envs, eval = h.eval, unlogged = more, "actor said hello");
                    }
                }
                Ok(EpisodeMsg::Episode(e)) => record_episode(&stats, &e),
                Err((code, detail)) => stats.rejections.count(code, key, &detail),
            }
        }
    }))
}

/// What the episodes task checks a message against.
pub(super) struct EpisodeGate {
    pub spec: EnvSpec,
    pub max_abs_value: f32,
    pub limits: IdLimits,
    /// Ids with a rate bucket at most.
    pub max_ids: usize,
    pub revoked: Arc<Revoked>,
}

/// At most one log line per `period` for events a peer drives; counts the rest.
struct LogThrottle {
    period: std::time::Duration,
    last: Option<std::time::Instant>,
    suppressed: u64,
}

impl LogThrottle {
    fn new(period: std::time::Duration) -> LogThrottle {
        LogThrottle { period, last: None, suppressed: 0 }
    }
    /// `Some(events not logged since the last line)` when a line may be logged.
    fn allow(&mut self) -> Option<u64> {
        if self.last.is_some_and(|t| t.elapsed() < self.period) {
            self.suppressed += 1;
            return None;
        }
        self.last = Some(std::time::Instant::now());
        Some(std::mem::take(&mut self.suppressed))
    }
}

/// The liveliness task: which actor ids are alive (at most `max_actors`
/// are tracked); an actor that goes is forgotten by the acknowledgements.
pub(super) async fn alive(session: &zenoh::Session, keys: &Keys, max_actors: usize, stats: Arc<Stats>, acks: Arc<Acks>, revoked: Arc<Revoked>) -> anyhow::Result<JoinHandle<()>> {
    let alive_sub = session.liveliness().declare_subscriber(keys.alive_all()).history(true).await.map_err(zerr)?;
    Ok(tokio::spawn(async move {
        let mut warned = false;
        while let Ok(sample) = alive_sub.recv_async().await {
            let id = sample.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
            if id == "learner" || (sample.kind() == SampleKind::Put && revoked.contains(&id)) {
                continue;
            }
            let mut a = stats.alive.lock().unwrap_or_else(|e| e.into_inner());
            match sample.kind() {
                SampleKind::Put if a.len() >= max_actors && !a.contains(&id) => {
                    if !warned {
                        tracing::warn!(max = max_actors, "more live actors than --max-actors; not tracking the rest");
                        warned = true;
                    }
                }
                SampleKind::Put => {
                    tracing::info!(actor = %codec::short(&id, 64), "actor alive");
                    a.insert(id);
                }
                SampleKind::Delete => {
                    tracing::info!(actor = %codec::short(&id, 64), "actor gone");
                    a.remove(&id);
                    acks.forget(&id);
                }
            }
        }
    }))
}

/// Reads the revocation list again every second; a newly revoked id is
/// dropped from the live actors and the acknowledgements at once.
pub(super) fn revocations(revoked: Arc<Revoked>, stats: Arc<Stats>, acks: Arc<Acks>) -> JoinHandle<()> {
    tokio::spawn(async move {
        loop {
            tokio::time::sleep(std::time::Duration::from_secs(1)).await;
            if let Some(n) = revoked.reload() {
                tracing::warn!(revoked = n, "revocation list changed");
                let mut alive = stats.alive.lock().unwrap_or_else(|e| e.into_inner());
                alive.retain(|id| {
                    let keep = !revoked.contains(id);
                    if !keep {
                        acks.forget(id);
                    }
                    keep
                });
            }
        }
    })
}

/// What the info queryable answers: the run's identity.
pub(super) struct RunInfoFor<'a> {
    pub run: &'a str,
    pub spec: &'a EnvSpec,
    pub algo: &'a Algo,
    /// The policy network's layer sizes, input to output.
    pub sizes: &'a [usize],
    pub seed: u64,
    pub epoch: u64,
    /// A lockstep run's schedule.
    pub lockstep: Option<&'a maxent_proto::msg::Lockstep>,
    /// Signs the reply.
    pub signer: Option<&'a maxent_proto::sign::Signer>,
}

/// Replies in progress at most (each on a blocking-pool thread); a query
/// beyond them is left unanswered (the asker asks again).
const MAX_REPLIES_IN_FLIGHT: usize = 16;

/// Who may be answered: a query names one id (`info/<id>`,
/// `policy/latest/<id>`; with `--tls` the access control binds it to the
/// asker's certificate), and each id gets `--max-id-queries` answers a
/// second (beyond: `rate/queries`, unanswered). Revoked ids get nothing.
pub(super) struct QueryGate {
    pub keys: Keys,
    pub rates: std::sync::Mutex<IdRates>,
    pub revoked: Arc<Revoked>,
    pub stats: Arc<Stats>,
}

impl QueryGate {
    /// `family`: `info` or `policy/latest`.
    fn admit(&self, q: &zenoh::query::Query, family: &str) -> bool {
        let key = q.key_expr().as_str();
        let Some(id) = self.keys.id_in(key, family) else {
            self.stats.rejections.count("key/unknown", key, &"a query names one id");
            return false;
        };
        if self.revoked.contains(id) {
            self.stats.rejections.count("key/revoked", key, &"a revoked id");
            return false;
        }
        if !self.rates.lock().unwrap_or_else(|e| e.into_inner()).take(id, 1.0, std::time::Instant::now()) {
            self.stats.rejections.count("rate/queries", key, &"over --max-id-queries");
            return false;
        }
        true
    }
}

/// Answers `q` off the async runtime: zenoh sends a reply with the query's
/// congestion control, which the asker chooses, and a blocking send waits
/// on its reader in the sending thread itself. On the blocking pool, a peer
/// that stops reading holds one of [`MAX_REPLIES_IN_FLIGHT`] threads, never
/// a runtime worker that ingest and control need.
fn reply(q: zenoh::query::Query, payload: Vec<u8>, in_flight: &Arc<tokio::sync::Semaphore>) {
    let Ok(permit) = in_flight.clone().try_acquire_owned() else {
        return;
    };
    tokio::task::spawn_blocking(move || {
        let _ = zenoh::Wait::wait(q.reply(q.key_expr().clone(), payload));
        drop(permit);
    });
}

/// The info queryable: run name, env spec, algorithm, hidden sizes, seed, epoch.
pub(super) async fn info(session: &zenoh::Session, keys: &Keys, i: RunInfoFor<'_>, gate: Arc<QueryGate>) -> anyhow::Result<JoinHandle<()>> {
    let info = codec::encode(&Message::RunInfo(RunInfo {
        run: i.run.to_string(),
        spec: i.spec.clone(),
        algo: i.algo.name().into(),
        hidden: i.sizes[1..i.sizes.len() - 1].iter().map(|&h| h as u32).collect(),
        seed: i.seed,
        epoch: i.epoch,
        lockstep: i.lockstep.cloned(),
    }));
    let info = match i.signer {
        Some(s) => s.sign(info),
        None => info,
    };
    let info_q = session.declare_queryable(keys.info_all()).await.map_err(zerr)?;
    Ok(tokio::spawn(async move {
        let in_flight = Arc::new(tokio::sync::Semaphore::new(MAX_REPLIES_IN_FLIGHT));
        while let Ok(q) = info_q.recv_async().await {
            if gate.admit(&q, "info") {
                reply(q, info.clone(), &in_flight);
            }
        }
    }))
}

/// The policy broadcast: the newest weights, on change (dropped under congestion: a newer one follows).
pub(super) async fn policy_broadcast(session: &zenoh::Session, keys: &Keys, mut weights: watch::Receiver<Option<Arc<Vec<u8>>>>) -> anyhow::Result<JoinHandle<()>> {
    let policy_pub = session.declare_publisher(keys.policy()).congestion_control(CongestionControl::Drop).await.map_err(zerr)?;
    Ok(tokio::spawn(async move {
        while weights.changed().await.is_ok() {
            let w = weights.borrow_and_update().clone();
            if let Some(w) = w {
                let _ = policy_pub.put(w.as_slice().to_vec()).await;
            }
        }
    }))
}

/// The latest-policy queryable: late joiners ask for the newest weights.
pub(super) async fn policy_latest(session: &zenoh::Session, keys: &Keys, weights: watch::Receiver<Option<Arc<Vec<u8>>>>, gate: Arc<QueryGate>) -> anyhow::Result<JoinHandle<()>> {
    let latest_q = session.declare_queryable(keys.policy_latest_all()).await.map_err(zerr)?;
    Ok(tokio::spawn(async move {
        let in_flight = Arc::new(tokio::sync::Semaphore::new(MAX_REPLIES_IN_FLIGHT));
        while let Ok(q) = latest_q.recv_async().await {
            let w = weights.borrow().clone();
            if let Some(w) = w.filter(|_| gate.admit(&q, "policy/latest")) {
                reply(q, w.as_slice().to_vec(), &in_flight);
            }
        }
    }))
}
