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
//!
//! # Layout
//! - this module: [`ActorConfig`], the acting half ([`Actor`]) and [`run`],
//!   which wires the rest and keeps the link alive;
//! - `link`: one zenoh session and its tasks, one function each;
//! - `env_loop`: the env loop thread and its flow control;
//! - [`outbox`]: batches waiting for the sender;
//! - [`status`]: counters and the `--status` file.
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use maxent_proto::msg::{Control, EpisodeResult, PolicyWeights, RunInfo, TransitionBatch};
use maxent_proto::policy::PolicyNet;
use maxent_proto::{codec, EnvSpec, Keys, Message};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::inbound::{accept_weights, PolicyGate};
use maxent_env::{ModelSource, VecStep};

mod env_loop;
mod link;
pub mod outbox;
pub mod status;

pub use env_loop::{batch_len, ACK_TIMEOUT};
use link::{fetch_latest, Link};
pub use outbox::{Outbox, OUTBOX_HIGH_WATER, SENDER_IDLE};
use status::remember;
pub use status::{ActorStats, ActorStatus, RECENT_LATENCIES};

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
    /// The learner's public key (`learner-sign.pub` of `--tls DIR`): when
    /// given, `policy`, `control` and `info` the learner did not sign are
    /// refused, and control counters and learner epochs may only move forward.
    pub verifier: Option<maxent_proto::sign::Verifier>,
}

/// The newest weights received, not yet applied.
pub(super) type WeightSlot = Arc<Mutex<Option<PolicyWeights>>>;

/// Wakes the env loop when the learner's control or new weights arrive, so
/// a paused actor (or an evaluator waiting for a new policy) sleeps instead
/// of polling: with 64 actors on a 2-core machine, polling every
/// millisecond cost the learner a share of a core.
#[derive(Debug, Default)]
pub(super) struct Wake {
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
    /// returns an encoded batch when `batch_size` transitions are pending
    /// (0: every step's, even an empty one: a lockstep tick).
    pub fn observe(&mut self, action: &[f32], step: &VecStep, batch_size: usize) -> Option<Vec<u8>> {
        if self.pending.is_empty() {
            // 0: uniformly random actions (what the learner counts as warm-up).
            self.pending.policy_version = if self.random { 0 } else { self.gate.applied().1 };
        }
        maxent_env::lockstep::record_step(&self.obs, action, step, &mut self.episode_step, &self.spec, &mut self.pending);
        self.observe_first(&step.obs);
        if self.pending.len() < batch_size || (batch_size > 0 && self.pending.is_empty()) {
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

/// This actor's place in a lockstep run (its id's index in the schedule),
/// or `None` for a free-running run or an evaluator (which is not part of
/// the trajectory). A schedule without this id, or with another env count,
/// is an error: the run would stall without it or go another way with it.
fn lockstep_place(info: &RunInfo, id: &str, cfg: &ActorConfig) -> anyhow::Result<Option<(maxent_proto::msg::Lockstep, usize)>> {
    let Some(l) = info.lockstep.as_ref().filter(|_| !cfg.eval) else { return Ok(None) };
    let index = l.actors.iter().position(|a| a == id).ok_or_else(|| {
        anyhow::anyhow!("run {} is a lockstep run of actors {}: this actor's id {id} is not one of them (start it with --id <one of them>)", info.run, l.actors.join(","))
    })?;
    anyhow::ensure!(cfg.envs == l.envs as usize, "run {} is a lockstep run of {} envs per actor: start this actor with --envs {} (not {})", info.run, l.envs, l.envs, cfg.envs);
    anyhow::ensure!(cfg.seed.is_none(), "--seed: a lockstep run's seeds are the learner's (run seed + env index)");
    anyhow::ensure!(cfg.max_unacked > 0, "--max-unacked 0: a lockstep actor needs its flow-control window (the learner holds at most {} batches ahead of the run)", 1024);
    Ok(Some((l.clone(), index)))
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
    /// The learner's public key (see [`ActorConfig::verifier`]).
    verifier: Option<Arc<maxent_proto::sign::Verifier>>,
    /// The newest control accepted: (epoch, updates, inserted). With a
    /// verifier an older one is a replay (`sig/replayed`).
    newest_control: Arc<Mutex<(u64, u64, u64)>>,
    /// This actor's id: its queries ask `info/<id>` and `policy/latest/<id>`
    /// (the learner's access control and query limits go by it).
    id: Arc<str>,
}

impl Shared {
    /// The body of a message from the learner: signed by it when this actor
    /// has its public key (else any trailer is removed unchecked).
    fn open<'a>(&self, bytes: &'a [u8]) -> Result<&'a [u8], crate::inbound::Refusal> {
        match &self.verifier {
            Some(v) => v.open(bytes).map_err(|e| (e.code(), e.to_string())),
            None => Ok(maxent_proto::sign::body_of(bytes)),
        }
    }

    /// With a verifier: whether control `c` is not older than the newest
    /// accepted (a signed control replayed by something between the learner
    /// and this actor must not pause it or undo an acknowledgement).
    fn fresh_control(&self, c: &Control) -> bool {
        let mut newest = self.newest_control.lock().unwrap_or_else(|e| e.into_inner());
        let this = (c.epoch, c.updates, c.inserted);
        if self.verifier.is_some() && this.0 == newest.0 && (this.1 < newest.1 || this.2 < newest.2) {
            return false;
        }
        *newest = this;
        true
    }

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
        match self.open(bytes).and_then(|body| accept_weights(body, self.stats.learner_epoch.load(Ordering::Relaxed))) {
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
        verifier: cfg.verifier.clone().map(Arc::new),
        newest_control: Arc::new(Mutex::new((0, 0, 0))),
        id: id.as_str().into(),
    };
    let stats = sh.stats.clone();
    // A client waits for the learner's endpoint, and then for its info: let a shutdown interrupt that.
    let (link, info) = tokio::select! {
        r = Link::open(cfg.clone(), keys.clone(), id.clone(), sh.clone(), None) => r?,
        _ = &mut shutdown => return Ok(stats),
    };
    let spec = info.spec.clone();
    anyhow::ensure!(
        EnvSpec::is_builtin(&spec.id),
        "run {} trains {}, an env of the learner's --env-spec: this actor steps maxent's built-in MuJoCo tasks only ({}); \
         step your env with the Python actor (`pip install ./python`, then `maxent-actor --connect ... --env {}`)",
        info.run,
        spec.id,
        maxent_proto::ENV_SPECS.join(", "),
        spec.id
    );
    let lockstep = lockstep_place(&info, &id, &cfg)?;
    let seed = match &lockstep {
        // Env g of the run resets first with the run's seed + g.
        Some((l, a)) => info.seed.wrapping_add(*a as u64 * u64::from(l.envs)),
        None => cfg.seed.unwrap_or_else(|| info.seed ^ hash(&id)),
    };
    tracing::info!(actor = %id, env = %spec.id, seed, envs = cfg.envs, eval = cfg.eval, epoch = info.epoch, "joined run {}", info.run);

    let stop = Arc::new(AtomicBool::new(false));
    let env_loop = {
        let l = env_loop::EnvLoop {
            cfg: cfg.clone(),
            spec: spec.clone(),
            id: id.clone(),
            seed,
            stop: stop.clone(),
            stats: stats.clone(),
            outbox: sh.outbox.clone(),
            control: sh.control.clone(),
            slot: sh.slot.clone(),
            wake: sh.wake.clone(),
            learner_alive: sh.learner_alive.clone(),
            episodes: ep_tx,
            seed_of_run: info.seed,
            lockstep,
        };
        std::thread::Builder::new().name("env-loop".into()).spawn(move || env_loop::run(l))?
    };
    let done = tokio::task::spawn_blocking(move || env_loop.join());
    let mut links = Links { cfg, keys, id, sh, env_id: spec.id, link: Some(link), opening: None, count: 1 };
    let result = links.serve(done, shutdown).await;
    stop.store(true, Ordering::Relaxed);
    links.close().await;
    result.map(|_| stats)
}

/// The actor's zenoh link over time: the one open, or the one being opened.
struct Links {
    cfg: ActorConfig,
    keys: Keys,
    id: String,
    sh: Shared,
    env_id: String,
    link: Option<Link>,
    opening: Option<Opening>,
    /// Links opened so far.
    count: u64,
}

impl Links {
    /// Until shutdown or the env loop ends: opens new links when needed,
    /// and once a second refetches weights, checks the learner's silence
    /// and writes the status.
    async fn serve(&mut self, done: tokio::task::JoinHandle<std::thread::Result<anyhow::Result<()>>>, shutdown: impl std::future::Future<Output = ()>) -> anyhow::Result<()> {
        tokio::pin!(done);
        tokio::pin!(shutdown);
        let started = Instant::now();
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        let mut ticks = 0u64;
        loop {
            tokio::select! {
                _ = &mut shutdown => return Ok(()),
                r = &mut done => return match r {
                    Ok(Ok(r)) => r,
                    Ok(Err(_)) => Err(anyhow::anyhow!("the env loop panicked")),
                    Err(e) => Err(anyhow::anyhow!("env loop: {e}")),
                },
                r = async { match self.opening.as_mut() { Some(f) => f.await, None => std::future::pending().await } } => self.opened(r),
                _ = tick.tick() => {
                    ticks += 1;
                    self.tick(ticks).await;
                    if ticks % 5 == 0 {
                        status::log_progress(&self.sh, started, self.count);
                    }
                }
            }
        }
    }

    /// A new link's open finished: use it, or try again in a second.
    fn opened(&mut self, r: anyhow::Result<(Link, RunInfo)>) {
        self.opening = None;
        match r {
            Ok((l, i)) => {
                self.count += 1;
                tracing::info!(links = self.count, epoch = i.epoch, "new zenoh session: the learner answered");
                self.link = Some(l);
            }
            Err(e) => {
                tracing::warn!("opening a new zenoh session failed: {e:#}; trying again");
                let (c, k, i, s, e) = (self.cfg.clone(), self.keys.clone(), self.id.clone(), self.sh.clone(), self.env_id.clone());
                self.opening = Some(Box::pin(async move {
                    tokio::time::sleep(Duration::from_secs(1)).await;
                    Link::open(c, k, i, s, Some(e)).await
                }));
            }
        }
    }

    async fn tick(&mut self, ticks: u64) {
        let sh = &self.sh;
        // Past the warm-up without any weights (the join-time fetch failed, the
        // broadcasts were dropped on a slow link): ask again every 5 s, since the
        // learner discards random transitions once its warm-up is done.
        if ticks % 5 == 0 && sh.stats.weights_applied.load(Ordering::Relaxed) == 0 && !sh.control.lock().unwrap_or_else(|e| e.into_inner()).warmup {
            if let Some(l) = &self.link {
                let (session, keys, sh) = (l.session.clone(), self.keys.clone(), sh.clone());
                tokio::spawn(async move { fetch_latest(&session, &keys, &sh).await });
            }
        }
        if let (Some(after), true) = (self.cfg.relink_after, self.link.is_some()) {
            let silent = sh.silent_for();
            if silent > after {
                tracing::warn!(silent_s = silent.as_secs_f64(), "no word from the learner: closing this zenoh session and opening a new one");
                sh.learner_alive.store(false, Ordering::Relaxed);
                if let Some(l) = self.link.take() {
                    l.close().await;
                }
                self.opening = Some(Box::pin(Link::open(self.cfg.clone(), self.keys.clone(), self.id.clone(), self.sh.clone(), Some(self.env_id.clone()))));
            }
        }
        if let Some(p) = &self.cfg.status_file {
            ActorStatus::now(&self.id, &self.sh, self.count).write(p);
        }
    }

    async fn close(mut self) {
        drop(self.opening.take());
        if let Some(l) = self.link.take() {
            l.close().await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::link::control_moves_env_loop;
    use super::*;
    use maxent_env::VecEnv;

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

    fn shared(verifier: Option<maxent_proto::sign::Verifier>) -> Shared {
        let (_tx, rx) = tokio::sync::mpsc::unbounded_channel();
        Shared {
            stats: Arc::new(ActorStats::default()),
            slot: Arc::new(Mutex::new(None)),
            control: Arc::new(Mutex::new(Control { epoch: 0, warmup: true, paused: true, policy_version: 0, inserted: 0, updates: 0, acks: vec![], window: 0 })),
            wake: Arc::new(Wake::default()),
            outbox: Arc::new(Outbox::new(4, 1 << 20)),
            episodes: Arc::new(tokio::sync::Mutex::new(rx)),
            learner_alive: Arc::new(AtomicBool::new(false)),
            heard_ms: Arc::new(AtomicU64::new(0)),
            born: Instant::now(),
            verifier: verifier.map(Arc::new),
            newest_control: Arc::new(Mutex::new((0, 0, 0))),
            id: "a".into(),
        }
    }

    /// With the learner's public key: only what it signed opens, and a
    /// signed control older than the newest accepted is a replay.
    #[test]
    fn a_verifier_refuses_unsigned_messages_and_replayed_controls() {
        let (private, public) = maxent_proto::sign::generate().unwrap();
        let signer = maxent_proto::sign::Signer::from_text(&private, "r").unwrap();
        let sh = shared(Some(maxent_proto::sign::Verifier::from_text(&public, "r").unwrap()));
        let c = |updates: u64, inserted: u64| Control { epoch: 3, warmup: false, paused: false, policy_version: 1, inserted, updates, acks: vec![], window: 0 };
        let body = codec::encode(&Message::Control(c(10, 100)));
        assert_eq!(sh.open(&signer.sign(body.clone())).map_err(|e| e.0), Ok(&body[..]));
        assert_eq!(sh.open(&body).map_err(|e| e.0), Err("sig/missing"));
        assert!(sh.fresh_control(&c(10, 100)) && sh.fresh_control(&c(11, 100)));
        assert!(!sh.fresh_control(&c(10, 100)), "older updates: a replay");
        assert!(!sh.fresh_control(&c(12, 99)), "older inserted: a replay");
        assert!(sh.fresh_control(&Control { epoch: 4, ..c(0, 0) }), "a new learner epoch starts over");
        // Without a key: trailers are removed unchecked, and nothing is a replay.
        let plain = shared(None);
        assert_eq!(plain.open(&signer.sign(body.clone())).map_err(|e| e.0), Ok(&body[..]));
        assert!(plain.fresh_control(&c(10, 100)) && plain.fresh_control(&c(1, 1)));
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

