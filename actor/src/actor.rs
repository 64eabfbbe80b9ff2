//! The distributed actor (`actor --connect ...`): steps N envs, acts with the
//! newest policy the learner broadcast (uniformly at random while the
//! learner says warm-up is on), publishes transition batches stamped with
//! actor id, sequence number and policy version, and survives the learner
//! going away: a bounded outbox keeps the newest batches (dropping, and
//! counting, the oldest) until the learner's liveliness token is back. Flow
//! control: an actor has at most `--max-unacked` batches beyond the learner's
//! acknowledgement (its control's `acks`) in flight, on a slow link and while
//! the learner is away alike.
//!
//! Acme's actor seams: [`Actor::select_action`], [`Actor::observe_first`],
//! [`Actor::observe`], [`Actor::update`]. What the network may change in
//! the actor (its policy, its control, the run's spec) passes
//! [`crate::inbound`] first.
use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use maxent_proto::msg::{Control, EpisodeResult, Hello, PolicyWeights, RunInfo, TransitionBatch};
use maxent_proto::policy::PolicyNet;

use crate::inbound::{accept_control, accept_info, accept_weights, PolicyGate, Refusals};
use maxent_proto::{codec, EnvSpec, Keys, Message};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

use maxent_env::{ModelSource, VecEnv, VecStep};

/// Configuration of one actor process.
#[derive(Debug, Clone)]
pub struct ActorConfig {
    /// The zenoh session's configuration.
    pub zenoh: zenoh::Config,
    /// Run name (keys under `maxent/<run>/`).
    pub run: String,
    /// Actor id (default: derived from the host name and process id).
    pub id: Option<String>,
    /// Envs stepped by this actor.
    pub envs: usize,
    /// Threads stepping them.
    pub env_threads: usize,
    /// Seed (default: the run's seed mixed with a hash of the actor id).
    pub seed: Option<u64>,
    /// Evaluator: deterministic episodes, one per new policy version; no transitions.
    pub eval: bool,
    /// Transitions per published batch.
    pub batch_size: usize,
    /// Batches kept while the learner is away.
    pub outbox_capacity: usize,
    /// Flow control: batches sent but not yet acknowledged by the learner
    /// (its control's `acks`) beyond which the actor stops stepping until
    /// they are; 0: no limit. Bounds what a slow link holds when the rate
    /// limiter pauses.
    pub max_unacked: usize,
    /// Bytes of encoded batches kept while the learner is away (whichever bound is hit first).
    pub outbox_bytes: usize,
    /// Without a word from the learner for this long (its control comes every
    /// 200 ms), close the zenoh session and open a new one. `None`: never.
    pub relink_after: Option<Duration>,
    /// Model XML (default: gymnasium's).
    pub model: ModelSource,
    /// Write the actor's counters here as JSON every second (for tests and health checks).
    pub status_file: Option<std::path::PathBuf>,
}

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
}

/// Keeps the last [`RECENT_LATENCIES`] values, oldest first.
fn remember(recent: &Mutex<VecDeque<u64>>, v: u64) {
    let mut recent = recent.lock().unwrap_or_else(|e| e.into_inner());
    if recent.len() == RECENT_LATENCIES {
        recent.pop_front();
    }
    recent.push_back(v);
}

/// Batches waiting in the outbox beyond which an actor whose learner is
/// there stops stepping until the sender catches up (backpressure).
pub const OUTBOX_HIGH_WATER: usize = 4;

/// A learner that is there but has acknowledged nothing new for this long
/// (it refused what was in flight) does not hold the actor back: the flow
/// control window slides.
pub const ACK_TIMEOUT: Duration = Duration::from_secs(2);

/// Transitions per batch: `--batch-size`, or the learner's advised window
/// (its error buffer shared among the actors alive, in transitions; 0: no
/// advice) where that is smaller. With 64 actors and a 1000-update error
/// buffer the window is 15 transitions: batches of 64, one in flight per
/// actor, overshot the rate limiter by ~8000 transitions each time it let
/// the actors go, and it then held them for ~40 s (measured: a 4 s burst,
/// then a pause, policy lag 13.6 versions).
pub fn batch_len(batch_size: usize, window: u64) -> usize {
    let b = batch_size.max(1);
    if window == 0 {
        b
    } else {
        b.min(usize::try_from(window).unwrap_or(usize::MAX))
    }
}

/// The longest the outbox's sender sleeps with nothing pushed. It wakes at
/// once on a push and when the learner is heard again
/// ([`Outbox::wake_sender`]); this is only a safety net. (At 50 ms it woke
/// each idle actor 20 times a second.)
pub const SENDER_IDLE: Duration = Duration::from_secs(1);

/// How many apply latencies the status keeps (`ActorStatus::recent_apply_latency_us`).
pub const RECENT_LATENCIES: usize = 128;

/// A bounded outbox of encoded batches, bounded in count and in bytes: the
/// oldest are dropped (and counted) to make room. Its sender sleeps until a
/// batch is pushed ([`Outbox::wait_push`]) rather than polling: a sender
/// polling every 2 ms woke each actor ~350 times a second, 0.36 of a core
/// for 64 mostly paused actors on the learner's 2-core host.
#[derive(Debug)]
pub struct Outbox {
    queue: Mutex<(VecDeque<Vec<u8>>, usize)>,
    capacity: usize,
    max_bytes: usize,
    pushed: tokio::sync::Notify,
}

impl Outbox {
    pub fn new(capacity: usize, max_bytes: usize) -> Outbox {
        Outbox { queue: Mutex::new((VecDeque::new(), 0)), capacity: capacity.max(1), max_bytes, pushed: tokio::sync::Notify::new() }
    }
    /// Waits until a payload is pushed, or `timeout`. A push since the last
    /// wait returns at once (it left a permit), so none is missed between a
    /// `pop` that found nothing and this wait.
    pub async fn wait_push(&self, timeout: Duration) {
        let _ = tokio::time::timeout(timeout, self.pushed.notified()).await;
    }
    /// Wakes the sender without a push (the learner is back: what is queued
    /// can go). Like a push, it leaves a permit if the sender is not waiting.
    pub fn wake_sender(&self) {
        self.pushed.notify_one();
    }
    /// Queues a payload; returns how many old ones were dropped to make room.
    pub fn push(&self, b: Vec<u8>) -> usize {
        let mut g = self.queue.lock().unwrap_or_else(|e| e.into_inner());
        let (q, bytes) = &mut *g;
        let mut dropped = 0;
        while !q.is_empty() && (q.len() >= self.capacity || *bytes + b.len() > self.max_bytes) {
            if let Some(old) = q.pop_front() {
                *bytes -= old.len();
                dropped += 1;
            }
        }
        *bytes += b.len();
        q.push_back(b);
        drop(g);
        self.pushed.notify_one();
        dropped
    }
    pub fn pop(&self) -> Option<Vec<u8>> {
        let mut g = self.queue.lock().unwrap_or_else(|e| e.into_inner());
        let b = g.0.pop_front()?;
        g.1 -= b.len();
        Some(b)
    }
    pub fn len(&self) -> usize {
        self.queue.lock().unwrap_or_else(|e| e.into_inner()).0.len()
    }
    /// Bytes queued.
    pub fn bytes(&self) -> usize {
        self.queue.lock().unwrap_or_else(|e| e.into_inner()).1
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The newest weights received, not yet applied.
type WeightSlot = Arc<Mutex<Option<PolicyWeights>>>;

/// Wakes the env loop when the learner's control or new weights arrive, so
/// a paused actor (or an evaluator waiting for a new policy) sleeps instead
/// of polling: with 64 actors on a 2-core machine, polling every
/// millisecond cost the learner a share of a core.
#[derive(Debug, Default)]
struct Wake {
    generation: Mutex<u64>,
    changed: std::sync::Condvar,
}

impl Wake {
    fn notify(&self) {
        *self.generation.lock().unwrap_or_else(|e| e.into_inner()) += 1;
        self.changed.notify_all();
    }
    /// The current generation (read it before looking at what may change).
    fn generation(&self) -> u64 {
        *self.generation.lock().unwrap_or_else(|e| e.into_inner())
    }
    /// Waits until the generation differs from `seen`, or `timeout`.
    fn wait(&self, seen: u64, timeout: Duration) {
        let g = self.generation.lock().unwrap_or_else(|e| e.into_inner());
        let _ = self.changed.wait_timeout_while(g, timeout, |g| *g == seen);
    }
}

/// The acting half: policy copy, transition accumulation, sequence numbers.
pub struct Actor {
    id: String,
    incarnation: u64,
    spec: EnvSpec,
    n: usize,
    policy: Option<PolicyNet>,
    /// Which weights are applied, and which may replace them.
    gate: PolicyGate,
    rng: ChaCha8Rng,
    seq: u64,
    obs: Vec<f32>,
    pending: TransitionBatch,
    /// Each env's step within its current episode.
    episode_step: Vec<u32>,
    slot: WeightSlot,
    stats: Arc<ActorStats>,
    /// Whether the last actions were uniformly random (warm-up, no policy yet, a failed policy).
    random: bool,
}

impl Actor {
    fn new(id: String, spec: EnvSpec, n: usize, seed: u64, slot: WeightSlot, stats: Arc<ActorStats>) -> Actor {
        let pending = TransitionBatch::empty(id.clone(), 0);
        Actor {
            id,
            incarnation: maxent_proto::now_us(),
            spec: spec.clone(),
            n,
            policy: None,
            gate: PolicyGate::new(spec.clone()),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xac70_5eed),
            seq: 0,
            obs: vec![],
            pending,
            episode_step: vec![0; n],
            random: true,
            slot,
            stats,
        }
    }

    /// Applies the newest weights received since the last call, if any and
    /// if [`PolicyGate`] accepts them (the learner's epoch, newer, a finite
    /// policy for this env).
    pub fn update(&mut self) {
        let w = self.slot.lock().unwrap_or_else(|e| e.into_inner()).take();
        let Some(w) = w else { return };
        let epoch = self.stats.learner_epoch.load(Ordering::Relaxed);
        if !self.gate.wants(&w, epoch) {
            return;
        }
        match self.gate.load(&w, epoch) {
            Ok(p) => {
                self.policy = Some(p);
                self.stats.policy_version.store(w.version, Ordering::Relaxed);
                self.stats.weights_applied.fetch_add(1, Ordering::Relaxed);
                let latency = maxent_proto::now_us().saturating_sub(w.published_us);
                self.stats.last_apply_latency_us.store(latency, Ordering::Relaxed);
                remember(&self.stats.recent_apply_latency_us, latency);
            }
            Err((code, detail)) => self.stats.refused.count(code, "policy", &detail),
        }
    }

    /// Batches made so far (the next batch's sequence number) and this process's incarnation.
    pub fn made(&self) -> (u64, u64) {
        (self.seq, self.incarnation)
    }

    /// (learner epoch, version) of the applied weights.
    pub fn applied(&self) -> (u64, u64) {
        self.gate.applied()
    }

    /// Actions for the current observations: (policy space [-1, 1], env bounds).
    /// Uniform random while `warmup` or before any weights; deterministic if asked.
    pub fn select_action(&mut self, warmup: bool, deterministic: bool) -> (Vec<f32>, Vec<f32>) {
        let ad = self.spec.act_dim;
        self.random = true;
        match (&self.policy, warmup) {
            (Some(p), false) => {
                let eps: Option<Vec<f32>> =
                    (!deterministic).then(|| (0..self.n * ad).map(|_| self.rng.sample::<f32, _>(StandardNormal)).collect());
                match p.act(&self.obs, self.n, eps.as_deref()) {
                    Ok(a) => {
                        self.random = false;
                        a
                    }
                    Err(e) => {
                        self.stats.refused.count("policy/failed_to_act", "policy", &e);
                        self.random_action()
                    }
                }
            }
            _ => self.random_action(),
        }
    }

    fn random_action(&mut self) -> (Vec<f32>, Vec<f32>) {
        let unit: Vec<f32> = (0..self.n * self.spec.act_dim).map(|_| self.rng.random_range(-1.0f32..=1.0)).collect();
        let ad = self.spec.act_dim;
        let scaled = unit
            .iter()
            .enumerate()
            .map(|(k, &a)| {
                let (lo, hi) = (self.spec.act_low[k % ad], self.spec.act_high[k % ad]);
                lo + (a + 1.0) * 0.5 * (hi - lo)
            })
            .collect();
        (unit, scaled)
    }

    /// Starts episodes at these observations.
    pub fn observe_first(&mut self, obs: &[f64]) {
        self.obs = obs.iter().map(|&x| x as f32).collect();
    }

    /// Records the transitions of one vector step (actions in [-1, 1]);
    /// returns an encoded batch when `batch_size` transitions are pending.
    pub fn observe(&mut self, action: &[f32], step: &VecStep, batch_size: usize) -> Option<Vec<u8>> {
        let (od, ad) = (self.spec.obs_dim, self.spec.act_dim);
        for (i, s) in step.steps.iter().enumerate() {
            let t = self.episode_step[i];
            self.episode_step[i] = if s.terminated || s.truncated { 0 } else { t + 1 };
            if s.unstable {
                continue; // MuJoCo reset the state: not a transition of the task.
            }
            let p = &mut self.pending;
            if p.is_empty() {
                // 0: uniformly random actions (what the learner counts as warm-up).
                p.policy_version = if self.random { 0 } else { self.gate.applied().1 };
            }
            p.obs.extend_from_slice(&self.obs[i * od..(i + 1) * od]);
            p.actions.extend_from_slice(&action[i * ad..(i + 1) * ad]);
            p.rewards.push(s.reward as f32);
            p.next_obs.extend(step.next_obs[i * od..(i + 1) * od].iter().map(|&x| x as f32));
            p.terminated.push(s.terminated);
            p.truncated.push(s.truncated && !s.terminated);
            p.env_index.push(i.min(u16::MAX as usize) as u16);
            p.episode_step.push(t);
        }
        self.observe_first(&step.obs);
        if self.pending.len() < batch_size {
            return None;
        }
        let mut b = std::mem::replace(
            &mut self.pending,
            TransitionBatch::empty(self.id.clone(), self.gate.applied().1),
        );
        b.seq = self.seq;
        b.incarnation = self.incarnation;
        self.seq += 1;
        Some(codec::encode(&Message::Transitions(b)))
    }
}

fn default_id() -> String {
    let host = std::env::var("HOSTNAME")
        .ok()
        .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
        .map(|h| h.trim().chars().filter(|c| c.is_ascii_alphanumeric() || *c == '-').collect::<String>())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "actor".into());
    let mut id = format!("{host}-{}", std::process::id());
    id.truncate(64);
    id
}

fn hash(s: &str) -> u64 {
    // FNV-1a: a stable hash (std's is randomised per process).
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// Asks the learner's `info` queryable once; returns the first reply that
/// [`accept_info`] accepts (others are counted). Two different valid
/// replies mean a second answerer on the network: logged (use `--tls`).
async fn query_info(session: &zenoh::Session, keys: &Keys, refused: &Refusals) -> Option<RunInfo> {
    // Every reply, unconsolidated: a second answerer must not silently replace the learner's.
    let replies = session
        .get(keys.info())
        .consolidation(zenoh::query::ConsolidationMode::None)
        .target(zenoh::query::QueryTarget::All)
        .timeout(Duration::from_secs(2))
        .await
        .ok()?;
    let mut chosen: Option<RunInfo> = None;
    loop {
        // Once one reply is accepted, wait only briefly for others (conflicts), not for the
        // timeout: 250 ms, so a second answerer on a loaded machine is still heard.
        let next = match chosen {
            None => replies.recv_async().await,
            Some(_) => match tokio::time::timeout(Duration::from_millis(250), replies.recv_async()).await {
                Ok(r) => r,
                Err(_) => break,
            },
        };
        let Ok(reply) = next else { break };
        let Ok(sample) = reply.result() else { continue };
        match accept_info(&sample.payload().to_bytes(), keys.run()) {
            Ok(i) => match &chosen {
                None => chosen = Some(i),
                Some(c) if *c != i => refused.count("info/conflicting", "info", &"two different valid info replies: is another process answering? (use --tls)"),
                Some(_) => {}
            },
            Err((code, detail)) => refused.count(code, "info", &detail),
        }
    }
    chosen
}

/// What outlives a zenoh session: the counters, the newest-weights slot, the
/// learner's last control, the outbox, the episode queue and what the actor
/// knows of the learner.
#[derive(Clone)]
struct Shared {
    stats: Arc<ActorStats>,
    slot: WeightSlot,
    control: Arc<Mutex<Control>>,
    /// Notified when `control` or `slot` changes.
    wake: Arc<Wake>,
    outbox: Arc<Outbox>,
    episodes: Arc<tokio::sync::Mutex<tokio::sync::mpsc::UnboundedReceiver<EpisodeResult>>>,
    learner_alive: Arc<AtomicBool>,
    /// When the learner was last heard from, milliseconds since `born`.
    heard_ms: Arc<AtomicU64>,
    born: Instant,
}

impl Shared {
    /// The learner said something this actor accepted (control, info, liveliness).
    fn hear(&self) {
        self.heard_ms.store(self.born.elapsed().as_millis() as u64, Ordering::Relaxed);
    }
    /// Time since the learner was last heard from.
    fn silent_for(&self) -> Duration {
        self.born.elapsed().saturating_sub(Duration::from_millis(self.heard_ms.load(Ordering::Relaxed)))
    }
    /// Offers a policy message to the slot: accepted only from the learner's epoch, newest version kept.
    fn offer(&self, bytes: &[u8]) {
        match accept_weights(bytes, self.stats.learner_epoch.load(Ordering::Relaxed)) {
            Ok(w) => {
                let mut s = self.slot.lock().unwrap_or_else(|e| e.into_inner());
                if s.as_ref().is_none_or(|old| old.epoch != w.epoch || w.version > old.version) {
                    self.stats.weights_received.fetch_add(1, Ordering::Relaxed);
                    remember(&self.stats.recent_receive_latency_us, maxent_proto::now_us().saturating_sub(w.published_us));
                    *s = Some(w);
                    drop(s);
                    self.wake.notify();
                }
            }
            Err((code, detail)) => self.stats.refused.count(code, "policy", &detail),
        }
    }
}

/// Whether a new control changes what the env loop does: the epoch (its
/// acknowledgement floor), warm-up, pause, or the window. Counters and other
/// actors' acknowledgements do not.
fn control_moves_env_loop(old: &Control, new: &Control) -> bool {
    (old.epoch, old.warmup, old.paused, old.window) != (new.epoch, new.warmup, new.paused, new.window)
}

/// `zenoh::open` on a thread of its own (a client's open blocks its thread
/// until it connects or its connect timeout passes). If the returned future
/// is dropped, the thread finishes its try and closes what it opened.
async fn open_session(cfg: zenoh::Config) -> Result<zenoh::Session, String> {
    let (tx, rx) = tokio::sync::oneshot::channel();
    std::thread::Builder::new()
        .name("zenoh-open".into())
        .spawn(move || {
            let _ = tx.send(zenoh::Wait::wait(zenoh::open(cfg)).map_err(|e| e.to_string()));
        })
        .map_err(|e| format!("cannot start a thread: {e}"))?;
    rx.await.map_err(|_| "the zenoh open thread stopped".to_string())?
}

/// Whether a failed open is zenoh not reaching its endpoint (worth another
/// try) rather than a configuration error (which no retry mends).
fn is_connect_failure(e: &str) -> bool {
    e.contains("Unable to connect") || e.contains("Timeout") || e.contains("timed out") || e.contains("onnection refused")
}

/// Asks `policy/latest` once and offers every reply.
async fn fetch_latest(session: &zenoh::Session, keys: &Keys, sh: &Shared) {
    let get = session.get(keys.policy_latest()).consolidation(zenoh::query::ConsolidationMode::None).target(zenoh::query::QueryTarget::All);
    // Long enough for a policy file over a slow WAN.
    if let Ok(replies) = get.timeout(Duration::from_secs(10)).await {
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                sh.offer(&sample.payload().to_bytes());
            }
        }
    }
}

/// Learns the learner's epoch from `info` (and, once the actor runs an env,
/// `env_id`, checks the learner still runs it); `None` when nobody answered.
async fn relearn(session: &zenoh::Session, keys: &Keys, sh: &Shared, env_id: Option<&str>) -> Option<RunInfo> {
    let i = query_info(session, keys, &sh.stats.refused).await?;
    sh.hear();
    if env_id.is_some_and(|ours| ours != i.spec.id) {
        tracing::error!(env = %i.spec.id, ours = ?env_id, "the learner now runs another env; its weights will be refused");
    }
    let old = sh.stats.learner_epoch.swap(i.epoch, Ordering::Relaxed);
    if old != 0 && old != i.epoch {
        tracing::info!(epoch = i.epoch, old, "learner epoch changed (restarted learner)");
    }
    Some(i)
}

/// When to say that a wait goes on: at once, after 10 s, then every 30 s.
struct WaitNotes {
    since: Instant,
    next: Duration,
}

impl WaitNotes {
    fn new() -> WaitNotes {
        WaitNotes { since: Instant::now(), next: Duration::ZERO }
    }

    /// `Some(None)` the first time, `Some(Some(waited))` when another note is
    /// due, `None` in between.
    fn due(&mut self) -> Option<Option<Duration>> {
        let waited = self.since.elapsed();
        if waited < self.next {
            return None;
        }
        let first = self.next.is_zero();
        self.next = if first { Duration::from_secs(10) } else { waited + Duration::from_secs(30) };
        Some((!first).then_some(waited))
    }
}

/// One zenoh session and the tasks that use it. Dropping the tasks' handles
/// does not stop them: [`Link::close`] does.
struct Link {
    session: zenoh::Session,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    /// Callback subscribers (policy, control): undeclared when dropped.
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Link {
    /// Opens a session, declares the actor's token, waits for the learner's
    /// `info` (the run's spec and the learner's epoch), then starts the tasks
    /// that move messages: liveliness of the learner, policy, control,
    /// outbox → transitions, episodes. Waits as long as the learner is away.
    /// `env_id`: the env this actor already runs (`None` on its first link).
    async fn open(cfg: ActorConfig, keys: Keys, id: String, sh: Shared, env_id: Option<String>) -> anyhow::Result<(Link, RunInfo)> {
        let zerr = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
        // A zenoh client's open returns only once it has reached its endpoint,
        // and blocks the thread it runs on while it tries (each try bounded by
        // the client connect timeout): it runs on a thread of its own, so a
        // shutdown is heard at once.
        let client = cfg.zenoh.get_json("mode").is_ok_and(|m| m.contains("client"));
        let mut wait = WaitNotes::new();
        let session = loop {
            let attempt = open_session(cfg.zenoh.clone());
            tokio::pin!(attempt);
            // Say so while a try is under way (once, then backing off).
            let r = loop {
                tokio::select! {
                    r = &mut attempt => break r,
                    _ = tokio::time::sleep(Duration::from_millis(500)), if client => {
                        if let Some(waited) = wait.due() {
                            match waited {
                                None => tracing::info!(run = %cfg.run, "waiting for the learner (connecting to its endpoint)"),
                                Some(w) => tracing::info!(run = %cfg.run, waited_s = w.as_secs(), "still waiting for the learner (connecting to its endpoint)"),
                            }
                        }
                    }
                }
            };
            match r {
                Ok(s) => break s,
                Err(e) if client && is_connect_failure(&e) => {
                    tracing::debug!("zenoh open: {e}; trying again");
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                Err(e) => return Err(anyhow::anyhow!("zenoh open: {e}")),
            }
        };
        let token = session.liveliness().declare_token(keys.alive(&id)).await.map_err(zerr)?;
        let mut tasks = Vec::new();

        // Is the learner there? (its liveliness token)
        let learner_sub = session.liveliness().declare_subscriber(keys.alive_learner()).history(true).await.map_err(zerr)?;
        let (back_tx, mut back_rx) = tokio::sync::mpsc::unbounded_channel::<()>();
        let back_tx2 = back_tx.clone();
        let sh1 = sh.clone();
        tasks.push(tokio::spawn(async move {
            let _token = token; // undeclared when this task stops
            while let Ok(s) = learner_sub.recv_async().await {
                let up = s.kind() == SampleKind::Put;
                sh1.learner_alive.store(up, Ordering::Relaxed);
                tracing::info!(learner_alive = up, "learner liveliness");
                if up {
                    sh1.outbox.wake_sender();
                    sh1.hear();
                    let _ = back_tx.send(());
                }
            }
        }));

        // The run's env spec and the learner's epoch, from the learner (wait for it).
        let mut wait = WaitNotes::new();
        let info: RunInfo = loop {
            if let Some(i) = relearn(&session, &keys, &sh, env_id.as_deref()).await {
                break i;
            }
            if let Some(waited) = wait.due() {
                match waited {
                    None => tracing::info!(run = %cfg.run, "waiting for the learner"),
                    Some(w) => tracing::info!(run = %cfg.run, waited_s = w.as_secs(), "still waiting for the learner"),
                }
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        };
        let env_id = env_id.unwrap_or_else(|| info.spec.id.clone());

        let episodes_pub = session.declare_publisher(keys.episodes()).await.map_err(zerr)?;
        episodes_pub
            .put(codec::encode(&Message::Hello(Hello { actor_id: id.clone(), n_envs: cfg.envs as u32, eval: cfg.eval })))
            .await
            .map_err(zerr)?;

        // Newest weights of the learner's epoch: broadcast subscriber and the
        // queryable for joining; the slot keeps only the newest version. The
        // env loop's PolicyGate checks the file before anything is applied.
        // Policy files are bounded by the codec's limit; the slot holds one.
        // The callback runs on zenoh's receiving thread: no task is woken
        // per broadcast (with 64 actors on a host, each wake-up is one more
        // process switch before the last actor has the weights).
        let sh2 = sh.clone();
        let policy_sub = session
            .declare_subscriber(keys.policy())
            .callback(move |sample| sh2.offer(&sample.payload().to_bytes()))
            .await
            .map_err(zerr)?;
        fetch_latest(&session, &keys, &sh).await;
        // When the learner comes back: learn its epoch again, then ask for its latest weights.
        {
            let (session, keys, sh) = (session.clone(), keys.clone(), sh.clone());
            let env_id = env_id.clone();
            tasks.push(tokio::spawn(async move {
                while back_rx.recv().await.is_some() {
                    // Until the learner answers (or goes away again): never stay on an old epoch.
                    while sh.learner_alive.load(Ordering::Relaxed) {
                        tokio::time::sleep(Duration::from_millis(200)).await;
                        if relearn(&session, &keys, &sh, Some(&env_id)).await.is_some() {
                            break;
                        }
                    }
                    fetch_latest(&session, &keys, &sh).await;
                }
            }));
        }

        // Control: warm-up and pause, of the learner's epoch only.
        let sh3 = sh.clone();
        let ack_id = id.clone();
        let mut other_epoch = 0u32;
        // On zenoh's receiving thread too (decoding a control is microseconds).
        let control_sub = session
            .declare_subscriber(keys.control())
            .callback_mut(move |sample| {
                match accept_control(&sample.payload().to_bytes(), sh3.stats.learner_epoch.load(Ordering::Relaxed)) {
                    Ok(mut c) => {
                        other_epoch = 0;
                        sh3.hear();
                        // Only this actor's acknowledgement is kept (the env loop reads the control every step).
                        let acked = c.acks.iter().find(|a| a.actor_id == ack_id).is_some_and(|a| {
                            let i = sh3.stats.acked_incarnation.swap(a.incarnation, Ordering::Relaxed);
                            let n = sh3.stats.acked_next_seq.swap(a.next_seq, Ordering::Relaxed);
                            (i, n) != (a.incarnation, a.next_seq)
                        });
                        c.acks = Vec::new();
                        // The env loop is woken only for what it acts on (the learner sends
                        // the control every 50 ms while anyone's acknowledgement moves).
                        let changed = {
                            let mut slot = sh3.control.lock().unwrap_or_else(|e| e.into_inner());
                            let changed = control_moves_env_loop(&slot, &c);
                            *slot = c;
                            changed
                        };
                        if changed || acked {
                            sh3.wake.notify();
                        }
                        // The learner's control (every 200 ms) is proof of life too: after a
                        // partition a zenoh client may get its subscriptions back without the
                        // learner's liveliness token being replayed to it.
                        if !sh3.learner_alive.swap(true, Ordering::Relaxed) {
                            sh3.outbox.wake_sender();
                            tracing::info!("learner heard again (its control): sending resumes");
                            let _ = back_tx2.send(());
                        }
                    }
                    Err((code, detail)) => {
                        sh3.stats.refused.count(code, "control", &detail);
                        // Controls of another epoch keep coming (the learner restarted
                        // and its token's return was missed): learn the epoch again.
                        other_epoch += u32::from(code == "epoch/other");
                        if other_epoch >= 10 {
                            other_epoch = 0;
                            let _ = back_tx2.send(());
                        }
                    }
                }
            })
            .await
            .map_err(zerr)?;

        // Outbox -> learner, only while the learner is alive.
        let tx_pub = session
            .declare_publisher(keys.transitions(&id))
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(zerr)?;
        let sh4 = sh.clone();
        tasks.push(tokio::spawn(async move {
            loop {
                if sh4.learner_alive.load(Ordering::Relaxed) {
                    if let Some(b) = sh4.outbox.pop() {
                        sh4.wake.notify(); // an env loop waiting on a full outbox
                        if tx_pub.put(b).await.is_ok() {
                            sh4.stats.batches_sent.fetch_add(1, Ordering::Relaxed);
                        }
                        continue;
                    }
                }
                // Until the env loop queues a batch, or 50 ms (a learner that came
                // back is served from the outbox within that).
                sh4.outbox.wait_push(SENDER_IDLE).await;
            }
        }));
        let episodes = sh.episodes.clone();
        tasks.push(tokio::spawn(async move {
            let mut rx = episodes.lock().await;
            while let Some(e) = rx.recv().await {
                let _ = episodes_pub.put(codec::encode(&Message::Episode(e))).await;
            }
        }));
        Ok((Link { session, tasks, _subscribers: vec![policy_sub, control_sub] }, info))
    }

    /// Stops the tasks (undeclaring the actor's token) and closes the session.
    async fn close(self) {
        for t in &self.tasks {
            t.abort();
        }
        for t in self.tasks {
            let _ = t.await;
        }
        // A half-dead transport must not hold the actor: bounded.
        let _ = tokio::time::timeout(Duration::from_secs(2), self.session.close()).await;
    }
}

type Opening = std::pin::Pin<Box<dyn std::future::Future<Output = anyhow::Result<(Link, RunInfo)>> + Send>>;

/// Runs an actor until `shutdown` resolves. Returns its counters.
///
/// The zenoh session lives in a [`Link`]; when the learner has not been
/// heard from for [`ActorConfig::relink_after`] the link is closed and a new
/// one opened (zenoh may keep a reconnected client's link inside a
/// transport it is still tearing down, and then nothing reaches the client:
/// a new session has a new zenoh id). The env loop, the outbox and the
/// counters carry on across links.
pub async fn run(cfg: ActorConfig, shutdown: impl std::future::Future<Output = ()> + Send) -> anyhow::Result<Arc<ActorStats>> {
    let keys = Keys::new(&cfg.run)?;
    let id = cfg.id.clone().unwrap_or_else(default_id);
    maxent_proto::keys::check_actor_id(&id)?;
    anyhow::ensure!(cfg.envs >= 1 && cfg.batch_size >= 1, "--envs and --batch-size must be at least 1");
    tokio::pin!(shutdown);
    let (ep_tx, ep_rx) = tokio::sync::mpsc::unbounded_channel::<EpisodeResult>();
    let sh = Shared {
        stats: Arc::new(ActorStats { last_episode_return: AtomicU64::new(f64::NAN.to_bits()), ..ActorStats::default() }),
        slot: Arc::new(Mutex::new(None)),
        // Paused until the learner's first control arrives (it may be pausing everyone).
        control: Arc::new(Mutex::new(Control { epoch: 0, warmup: true, paused: true, policy_version: 0, inserted: 0, updates: 0, acks: vec![], window: 0 })),
        wake: Arc::new(Wake::default()),
        outbox: Arc::new(Outbox::new(cfg.outbox_capacity, cfg.outbox_bytes)),
        episodes: Arc::new(tokio::sync::Mutex::new(ep_rx)),
        learner_alive: Arc::new(AtomicBool::new(false)),
        heard_ms: Arc::new(AtomicU64::new(0)),
        born: Instant::now(),
    };
    let stats = sh.stats.clone();
    // A client waits for the learner's endpoint, and then for its info: let a shutdown interrupt that.
    let (link, info) = tokio::select! {
        r = Link::open(cfg.clone(), keys.clone(), id.clone(), sh.clone(), None) => r?,
        _ = &mut shutdown => return Ok(stats),
    };
    let mut link = Some(link);
    let mut opening: Option<Opening> = None;
    let mut links = 1u64;
    let spec = info.spec.clone();
    let seed = cfg.seed.unwrap_or_else(|| info.seed ^ hash(&id));
    tracing::info!(actor = %id, env = %spec.id, seed, envs = cfg.envs, eval = cfg.eval, epoch = info.epoch, "joined run {}", info.run);

    // The env loop, on its own thread.
    let stop = Arc::new(AtomicBool::new(false));
    let env_loop = {
        let (stop, stats, outbox, control, slot, wake) = (stop.clone(), stats.clone(), sh.outbox.clone(), sh.control.clone(), sh.slot.clone(), sh.wake.clone());
        let learner_alive = sh.learner_alive.clone();
        let (cfg, spec, id) = (cfg.clone(), spec.clone(), id.clone());
        std::thread::Builder::new().name("env-loop".into()).spawn(move || -> anyhow::Result<()> {
            let n = if cfg.eval { 1 } else { cfg.envs };
            let mut venv = VecEnv::new(&spec.id, &cfg.model, n, cfg.env_threads, seed)?;
            let mut actor = Actor::new(id.clone(), spec.clone(), n, seed, slot, stats.clone());
            actor.observe_first(venv.obs());
            let mut evaluated_version = (0u64, 0u64);
            // Flow control: batches made before this learner epoch are not its to acknowledge.
            let mut ack_floor = (0u64, 0u64);
            let (mut last_ack, mut blocked_since) = (0u64, None::<Instant>);
            while !stop.load(Ordering::Relaxed) {
                let seen = wake.generation();
                actor.update();
                let c = control.lock().unwrap_or_else(|e| e.into_inner()).clone();
                if cfg.eval {
                    // One deterministic episode per new policy version.
                    if actor.applied() == evaluated_version || c.warmup {
                        wake.wait(seen, Duration::from_millis(100));
                        continue;
                    }
                } else if c.paused {
                    // Until the control or the weights change (the stop flag: within 100 ms).
                    wake.wait(seen, Duration::from_millis(100));
                    continue;
                } else if cfg.max_unacked > 0 && {
                    // Flow control, also while the learner is away: then the outbox
                    // holds at most the window, and a learner that comes back is not
                    // flooded with data it did not ask for.
                    let (made, incarnation) = actor.made();
                    let acked = if stats.acked_incarnation.load(Ordering::Relaxed) == incarnation { stats.acked_next_seq.load(Ordering::Relaxed) } else { 0 };
                    if ack_floor.0 != c.epoch {
                        ack_floor = (c.epoch, made);
                    }
                    if acked != last_ack {
                        (last_ack, blocked_since) = (acked, None);
                    }
                    // The learner's advice: its error buffer shared among the actors alive.
                    let window = if c.window > 0 { (c.window / batch_len(cfg.batch_size, c.window) as u64).max(1).min(cfg.max_unacked as u64) } else { cfg.max_unacked as u64 };
                    let full = made.saturating_sub(acked.max(ack_floor.1)) >= window;
                    if !full {
                        blocked_since = None;
                    } else if learner_alive.load(Ordering::Relaxed) && blocked_since.get_or_insert_with(Instant::now).elapsed() > ACK_TIMEOUT {
                        // The learner is there but has acknowledged nothing for a while
                        // (it refused what was in flight): slide the window rather than
                        // wait forever.
                        stats.ack_timeouts.fetch_add(1, Ordering::Relaxed);
                        (ack_floor.1, blocked_since) = (made, None);
                    }
                    full && ack_floor.1 != made
                } {
                    // Until the next control (its acknowledgements), or 100 ms.
                    stats.flow_waits.fetch_add(1, Ordering::Relaxed);
                    wake.wait(seen, Duration::from_millis(100));
                    continue;
                } else if learner_alive.load(Ordering::Relaxed) && outbox.len() >= OUTBOX_HIGH_WATER {
                    // The link carries less than the envs make (a WAN, a warm-up at
                    // full speed): wait for the sender instead of queueing. The
                    // outbox is for a learner that is away, not a send queue, and
                    // what is queued here the learner's rate limiter cannot see.
                    wake.wait(seen, Duration::from_millis(20));
                    continue;
                }
                let (unit, scaled) = actor.select_action(c.warmup && !cfg.eval, cfg.eval);
                let step = venv.step(&scaled)?;
                stats.env_steps.fetch_add(n as u64, Ordering::Relaxed);
                for &(_, ret, len) in &step.episodes {
                    stats.episodes.fetch_add(1, Ordering::Relaxed);
                    stats.last_episode_return.store(ret.to_bits(), Ordering::Relaxed);
                    let _ = ep_tx.send(EpisodeResult { actor_id: id.clone(), episode_return: ret, length: len, eval: cfg.eval, policy_version: actor.applied().1 });
                    if cfg.eval {
                        evaluated_version = actor.applied();
                    }
                }
                if cfg.eval {
                    actor.observe_first(&step.obs);
                } else if let Some(b) = actor.observe(&unit, &step, batch_len(cfg.batch_size, c.window)) {
                    let dropped = outbox.push(b);
                    stats.batches_dropped.fetch_add(dropped as u64, Ordering::Relaxed);
                }
            }
            Ok(())
        })?
    };
    let stop2 = stop.clone();
    let done = tokio::task::spawn_blocking(move || env_loop.join());
    tokio::pin!(done);
    let started = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    let mut ticks = 0u64;
    let result = loop {
        tokio::select! {
            _ = &mut shutdown => break Ok(()),
            r = &mut done => break match r {
                Ok(Ok(r)) => r,
                Ok(Err(_)) => Err(anyhow::anyhow!("the env loop panicked")),
                Err(e) => Err(anyhow::anyhow!("env loop: {e}")),
            },
            r = async { match opening.as_mut() { Some(f) => f.await, None => std::future::pending().await } } => {
                opening = None;
                match r {
                    Ok((l, i)) => {
                        links += 1;
                        tracing::info!(links, epoch = i.epoch, "new zenoh session: the learner answered");
                        link = Some(l);
                    }
                    Err(e) => {
                        tracing::warn!("opening a new zenoh session failed: {e:#}; trying again");
                        let (c, k, i, s, e) = (cfg.clone(), keys.clone(), id.clone(), sh.clone(), spec.id.clone());
                        opening = Some(Box::pin(async move {
                            tokio::time::sleep(Duration::from_secs(1)).await;
                            Link::open(c, k, i, s, Some(e)).await
                        }));
                    }
                }
            }
            _ = tick.tick() => {
                ticks += 1;
                // Past the warm-up without any weights (the join-time fetch failed, the
                // broadcasts were dropped on a slow link): ask again every 5 s, since the
                // learner discards random transitions once its warm-up is done.
                if ticks % 5 == 0 && stats.weights_applied.load(Ordering::Relaxed) == 0 && !sh.control.lock().unwrap_or_else(|e| e.into_inner()).warmup {
                    if let Some(l) = &link {
                        let (session, keys, sh) = (l.session.clone(), keys.clone(), sh.clone());
                        tokio::spawn(async move { fetch_latest(&session, &keys, &sh).await });
                    }
                }
                if let (Some(after), true) = (cfg.relink_after, link.is_some()) {
                    let silent = sh.silent_for();
                    if silent > after {
                        tracing::warn!(silent_s = silent.as_secs_f64(), "no word from the learner: closing this zenoh session and opening a new one");
                        sh.learner_alive.store(false, Ordering::Relaxed);
                        if let Some(l) = link.take() {
                            l.close().await;
                        }
                        opening = Some(Box::pin(Link::open(cfg.clone(), keys.clone(), id.clone(), sh.clone(), Some(spec.id.clone()))));
                    }
                }
                if let Some(p) = &cfg.status_file {
                    let st = ActorStatus {
                        actor_id: id.clone(),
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
                        refused: stats.refused.snapshot(),
                        last_episode_return: Some(f64::from_bits(stats.last_episode_return.load(Ordering::Relaxed))).filter(|r| r.is_finite()),
                        outbox_bytes: sh.outbox.bytes(),
                        links,
                        recent_apply_latency_us: stats.recent_apply_latency_us.lock().unwrap_or_else(|e| e.into_inner()).iter().copied().collect(),
                        flow_waits: stats.flow_waits.load(Ordering::Relaxed),
                        ack_timeouts: stats.ack_timeouts.load(Ordering::Relaxed),
                        weights_received: stats.weights_received.load(Ordering::Relaxed),
                        recent_receive_latency_us: stats.recent_receive_latency_us.lock().unwrap_or_else(|e| e.into_inner()).iter().copied().collect(),
                    };
                    if let Err(e) = serde_json::to_vec(&st).map_err(std::io::Error::other).and_then(|b| maxent_proto::write_atomic(p, &b)) {
                        tracing::warn!("actor status: {e}");
                    }
                }
                if ticks % 5 != 0 {
                    continue;
                }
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
        }
    };
    stop2.store(true, Ordering::Relaxed);
    drop(opening);
    if let Some(l) = link {
        l.close().await;
    }
    result.map(|_| stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each transition says which env it came from and its place in that
    /// env's episode: 0 after every reset, +1 per step, and the end marked
    /// (terminated, or truncated by the time limit).
    #[test]
    fn batches_mark_each_envs_episodes() {
        let spec = EnvSpec::lookup("InvertedPendulum-v5").unwrap();
        let mut venv = VecEnv::new(&spec.id, &maxent_env::ModelSource::Gymnasium, 3, 1, 5).unwrap();
        let mut actor = Actor::new("t".into(), spec.clone(), 3, 5, Arc::new(Mutex::new(None)), Arc::new(ActorStats::default()));
        actor.observe_first(venv.obs());
        let mut batches = Vec::new();
        while batches.len() < 4 {
            let (unit, scaled) = actor.select_action(true, false);
            let step = venv.step(&scaled).unwrap();
            if let Some(bytes) = actor.observe(&unit, &step, 64) {
                match codec::decode(&bytes).unwrap() {
                    Message::Transitions(b) => batches.push(b),
                    other => panic!("{other:?}"),
                }
            }
        }
        let mut next = [0u32; 3];
        let mut ended = 0;
        for b in &batches {
            assert_eq!((b.env_index.len(), b.episode_step.len(), b.truncated.len()), (b.len(), b.len(), b.len()));
            for k in 0..b.len() {
                let e = b.env_index[k] as usize;
                assert!(e < 3);
                assert_eq!(b.episode_step[k], next[e], "env {e}'s steps count up from 0");
                let end = b.terminated[k] || b.truncated[k];
                assert!(!(b.terminated[k] && b.truncated[k]), "a termination is not also a truncation");
                next[e] = if end { 0 } else { next[e] + 1 };
                ended += end as usize;
            }
        }
        assert!(ended >= 3, "random InvertedPendulum episodes end within a few dozen steps ({ended} ended)");
    }

    /// The outbox's sender sleeps until a push: a waiter is woken by a push
    /// long before its timeout, a push that came first is not missed (it
    /// left a permit), and with no push the wait lasts its timeout.
    #[test]
    fn the_sender_wakes_on_a_push_and_only_then() {
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
        rt.block_on(async {
            let outbox = Arc::new(Outbox::new(4, 1 << 20));
            // Woken by a push: the waiter, on its own task, returns long before its 30 s.
            let waiter = {
                let o = outbox.clone();
                tokio::spawn(async move {
                    let t = Instant::now();
                    o.wait_push(Duration::from_secs(30)).await;
                    t.elapsed()
                })
            };
            tokio::time::sleep(Duration::from_millis(50)).await;
            outbox.push(vec![1, 2, 3]);
            let woke = tokio::time::timeout(Duration::from_secs(10), waiter).await.expect("the push woke the sender").unwrap();
            assert!(woke < Duration::from_secs(10), "woken after {woke:?}");
            assert_eq!(outbox.pop(), Some(vec![1, 2, 3]));
            // A push before the wait: the wait returns at once.
            outbox.push(vec![4]);
            let t = Instant::now();
            outbox.wait_push(Duration::from_secs(30)).await;
            assert!(t.elapsed() < Duration::from_secs(10));
            // Nothing pushed (that permit is spent): the wait lasts its timeout.
            let t = Instant::now();
            outbox.wait_push(Duration::from_millis(150)).await;
            assert!(t.elapsed() >= Duration::from_millis(150), "returned after {:?} with nothing pushed", t.elapsed());
            // The learner heard again: the sender looks at once, nothing pushed.
            outbox.wake_sender();
            let t = Instant::now();
            outbox.wait_push(Duration::from_secs(30)).await;
            assert!(t.elapsed() < Duration::from_secs(10), "wake_sender left a permit");
        });
    }

    /// A control wakes the env loop only when what it acts on changes.
    #[test]
    fn only_a_control_the_env_loop_acts_on_wakes_it() {
        let c = Control { epoch: 3, warmup: false, paused: false, policy_version: 7, inserted: 10, updates: 9, acks: vec![], window: 15 };
        let counters = Control { policy_version: 8, inserted: 11, updates: 12, ..c.clone() };
        assert!(!control_moves_env_loop(&c, &counters), "counters alone");
        for moved in [
            Control { paused: true, ..c.clone() },
            Control { warmup: true, ..c.clone() },
            Control { window: 16, ..c.clone() },
            Control { epoch: 4, ..c.clone() },
        ] {
            assert!(control_moves_env_loop(&c, &moved), "{moved:?}");
        }
    }

    /// Batches shrink to the learner's window when it is the smaller, and
    /// never to nothing; no advice (0, the warm-up) keeps `--batch-size`.
    #[test]
    fn batches_are_no_larger_than_the_learners_window() {
        assert_eq!(batch_len(64, 0), 64, "no advice");
        assert_eq!(batch_len(64, 15), 15, "64 actors sharing a 1000-update error buffer");
        assert_eq!(batch_len(64, 1000), 64);
        assert_eq!(batch_len(64, 1), 1);
        assert_eq!(batch_len(0, 0), 1, "a batch holds at least one transition");
        assert_eq!(batch_len(64, u64::MAX), 64);
    }
}
