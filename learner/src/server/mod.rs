//! The distributed learner (`learner --listen ...`).
//!
//! # Layout
//!
//! ```text
//!  actors ── transitions/<id> ──> tasks::transitions (zenoh callback: byte budget)
//!                                   └─> tasks::ingest (crate::ingest gate) ──mpsc──> trainer (its own thread;
//!                                                         fair_queue: per-id turns, acks on insert)
//!  actors ── episodes/<id> ─────> tasks::episodes ──> stats (returns)                  │
//!  evaluators ── evaluations/<id> ─> tasks::episodes ─> stats (evaluation returns)    │
//!  actors ── alive/<id> ────────> tasks::alive ─────> stats (live ids), flow::Acks      │
//!  actors <── policy, policy/latest ─ tasks::policy <──watch── trainer::publish ───────┤
//!  actors <── control ────────────── flow::control  <──watch── trainer::control ───────┘
//!  actors <── info ───────────────── tasks::info (run name, env, algorithm, seed, epoch)
//! ```
//!
//! - [`run`] wires the pieces: everything that can fail on bad input fails
//!   before the network starts; then one function per zenoh task
//!   ([`tasks`], [`flow`]) and the training thread ([`trainer`]).
//! - [`trainer`]: inserts admitted batches, updates under the rate limiter,
//!   broadcasts every `weight_sync_period` updates, checkpoints
//!   ([`crate::durable`]: a failed write never stops training), logs.
//! - [`stats`]: the counters the tasks share and the `status.json` they make.
//!
//! What may reach the replay buffer is decided in [`crate::ingest`]; what
//! may reach the policy broadcast and the checkpoint is decided in
//! `Trainer::guard`: an update whose losses are not finite is rolled back
//! to the last finite variables, and non-finite parameters are never
//! published or saved.
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;

use maxent_proto::msg::{Control, TransitionBatch};
use maxent_proto::{EnvSpec, Keys};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokio::sync::watch;

use crate::agent::{Agent, Algo};
use crate::checkpoint;
use crate::ingest::{IngestConfig, QueueBudget};
use crate::replay::ReplayBuffer;

mod fair_queue;
mod lockstep;
pub mod flow;
pub mod stats;
mod tasks;
mod trainer;

pub use flow::{Acks, ACK_PERIOD, MAX_ACKS};
pub use stats::{LockstepStatus, Stats, Status};
pub use trainer::episode_stream;
use trainer::{Outputs, Trainer, TrainerParts};

/// Configuration of the distributed learner.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// A deterministic run's schedule (`--lockstep`), or `None`: actors run free.
    pub lockstep: Option<maxent_proto::msg::Lockstep>,
    /// Normalise observations, clipping normalised values to this (`--normalize-obs`); `None`: raw.
    pub normalize_obs: Option<f32>,
    /// The zenoh session's configuration.
    pub zenoh: zenoh::Config,
    /// Run name: every key is under `maxent/<run>/`.
    pub run: String,
    /// The env the actors must step: a built-in row (`--env ID`) or a
    /// user's spec (`--env-spec FILE`); what the ingest gate, the policy
    /// files and the `info` reply use.
    pub spec: EnvSpec,
    /// Algorithm and hyperparameters.
    pub algo: Algo,
    /// Seed of the learner's random sources (actors derive theirs from it).
    pub seed: u64,
    /// Transitions inserted before learning starts; actors act uniformly at random until then.
    pub start_steps: u64,
    /// Minibatch size, transitions.
    pub batch_size: usize,
    /// Replay capacity, transitions.
    pub buffer_size: usize,
    /// How minibatches are drawn (uniform, or by episode return).
    pub sampler: crate::replay::Sampler,
    /// The samples-per-insert rate limiter (its `min_size` is `start_steps`).
    pub updates_per_insert: f64,
    /// n-step returns ([`crate::nstep`]): each actor env's stream goes
    /// through its own window (1: one-step targets).
    pub n_step: usize,
    /// Allowed drift of the update count, updates.
    pub error_buffer: f64,
    /// Broadcast the policy every this many updates (Acme's variable update period).
    pub weight_sync_period: u64,
    /// How the broadcast weights are stored (f16: half the bytes, rounded;
    /// checkpoints and `policy.safetensors` are always f32).
    pub broadcast_dtype: checkpoint::WireDtype,
    /// Stop after this many updates (None: run until shutdown).
    pub max_updates: Option<u64>,
    /// Output directory: metrics.csv, status.json, checkpoint, policy.
    pub out_dir: PathBuf,
    /// Checkpoint every this many updates (0: only at shutdown).
    pub checkpoint_every: u64,
    /// Put the replay buffer in checkpoints.
    pub checkpoint_buffer: bool,
    /// Resume from the checkpoint in this directory.
    pub resume: Option<PathBuf>,
    /// Progress line, metrics row and status.json every this many seconds.
    pub log_every: Duration,
    /// How the update computes: engine, device, matmuls, subnormals, threads.
    pub compute: crate::engine::Compute,
    /// Print the progress line.
    pub verbose: bool,
    /// Limits of what may enter the replay buffer.
    pub ingest: IngestConfig,
    /// Signs `policy`, `control` and `info` ([`maxent_proto::sign`]; `--tls DIR` gives `DIR/learner-sign.key`).
    pub signer: Option<Arc<maxent_proto::sign::Signer>>,
}

/// What `run` returns when it stops.
#[derive(Debug, Clone)]
pub struct ServeSummary {
    pub status: Status,
}

/// A checkpoint's counters (updates, inserted, policy version), checked like
/// wire data: present, numbers, at most [`checkpoint::MAX_COUNTER`] (a poisoned
/// `u64::MAX` would overflow the run's arithmetic), and no fewer inserted
/// transitions than the buffer holds.
fn resume_counters(meta: &checkpoint::CheckpointMeta, buffered: usize) -> anyhow::Result<(u64, u64, u64)> {
    let get = |k: &str| checkpoint::counter(meta, k);
    let (updates, inserted, version) = (get("updates")?, get("inserted")?, get("policy_version")?);
    anyhow::ensure!(inserted >= buffered as u64, "the checkpoint's buffer holds {buffered} transitions but says {inserted} were inserted");
    Ok((updates, inserted, version))
}

/// What a run starts from: the agent, its replay buffer and counters, fresh or from `--resume`.
struct Start {
    spec: EnvSpec,
    agent: Agent,
    replay: ReplayBuffer,
    replay_rng: ChaCha8Rng,
    version: u64,
    resumed_from: u64,
    stats: Arc<Stats>,
    /// A lockstep run's schedule, from the tick the checkpoint was taken at.
    lockstep: Option<maxent_proto::msg::Lockstep>,
}

/// Builds the agent and the buffer and loads the checkpoint: everything that
/// can fail on bad input, before the network starts.
fn start(cfg: &ServeConfig) -> anyhow::Result<Start> {
    let spec = cfg.spec.clone();
    std::fs::create_dir_all(&cfg.out_dir)?;
    crate::durable::remove_stale_temp_files(&cfg.out_dir);
    let mut agent = Agent::for_compute(&cfg.compute, &cfg.algo, spec.obs_dim, spec.act_dim, cfg.seed)?;
    if let Some(clip) = cfg.normalize_obs {
        agent.normalize_obs(spec.obs_dim, clip);
    }
    if let crate::replay::Sampler::ReturnPrioritized(p) = &cfg.sampler {
        p.check(cfg.batch_size)?;
    }
    let mut replay = ReplayBuffer::new(cfg.buffer_size, spec.obs_dim, spec.act_dim)?.with_sampler(cfg.sampler).with_n_step(cfg.n_step, cfg.algo.gamma())?;
    let stats = Arc::new(Stats::default());
    let mut replay_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7e91_a75e);
    let (mut version, mut resumed_from) = (0u64, 0u64);
    let mut lockstep = cfg.lockstep.clone();
    if let Some(dir) = &cfg.resume {
        let asked = checkpoint::RunIdentity::new(&spec.id, &cfg.algo);
        let meta = checkpoint::load(dir, Some(&asked), &mut agent, Some(&mut replay))?;
        let (updates, inserted, policy_version) = resume_counters(&meta, replay.len()).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        stats.updates.store(updates, Ordering::Relaxed);
        stats.inserted.store(inserted, Ordering::Relaxed);
        version = policy_version;
        resumed_from = updates;
        if let Some(r) = meta.entries.get("rng.replay") {
            replay_rng = checkpoint::rng_from_state(r)?;
        }
        if let Some(l) = lockstep.as_mut() {
            // A lockstep run goes on from the tick its checkpoint was taken at,
            // the actors' envs as they were then; the policy of that tick is
            // the checkpoint's (the tick is a multiple of --sync-ticks).
            let (tick, states) = lockstep_resume(&meta).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            anyhow::ensure!(states.len() == l.actors.len(), "{}: a lockstep checkpoint of {} actors, the run names {}", dir.display(), states.len(), l.actors.len());
            (l.start_tick, l.states) = (tick, states);
            version = tick;
        }
        tracing::info!(dir = %dir.display(), updates = resumed_from, version, buffer = replay.len(), "resumed from checkpoint");
    }
    stats.policy_version.store(version, Ordering::Relaxed);
    Ok(Start { spec, agent, replay, replay_rng, version, resumed_from, stats, lockstep })
}

/// A lockstep checkpoint's tick and actor states (`lockstep.tick`,
/// `lockstep.states`: written only at the run's checkpoint ticks).
fn lockstep_resume(meta: &checkpoint::CheckpointMeta) -> anyhow::Result<(u64, Vec<String>)> {
    let tick = checkpoint::counter(meta, "lockstep.tick").map_err(|_| anyhow::anyhow!("not a lockstep checkpoint (no lockstep.tick: it was taken by a free-running learner, or at the end of a finished run)"))?;
    let states: Vec<String> = serde_json::from_str(meta.entries.get("lockstep.states").map(String::as_str).unwrap_or("")).map_err(|e| anyhow::anyhow!("lockstep.states: {e}"))?;
    anyhow::ensure!(tick > 0, "lockstep.tick is 0");
    Ok((tick, states))
}

/// Runs the distributed learner until `shutdown` resolves (or `max_updates`).
pub async fn run(cfg: ServeConfig, shutdown: impl std::future::Future<Output = ()> + Send) -> anyhow::Result<ServeSummary> {
    let keys = Keys::new(&cfg.run)?;
    let Start { spec, agent, replay, replay_rng, version, resumed_from, stats, lockstep } = start(&cfg)?;
    let cfg = ServeConfig { lockstep, ..cfg };
    // This process's epoch: actors learn it from the info reply.
    let epoch = maxent_proto::now_us();

    let session = zenoh::open(cfg.zenoh.clone()).await.map_err(|e| anyhow::anyhow!("zenoh open: {e}"))?;
    let _token = session.liveliness().declare_token(keys.alive_learner()).await.map_err(tasks::zerr)?;

    // Network -> training thread: admitted batches with their payload size
    // (released from the byte budget once inserted).
    let budget = Arc::new(QueueBudget::new(cfg.ingest.queue_bytes));
    let (batch_tx, batch_rx) = mpsc::channel::<(TransitionBatch, usize)>();
    let (weights_tx, weights_rx) = watch::channel::<Option<Arc<Vec<u8>>>>(None);
    let first_control = Control { epoch, warmup: true, paused: false, policy_version: version, inserted: 0, updates: 0, acks: vec![], window: 0 };
    let (control_tx, control_rx) = watch::channel(first_control);
    let acks = Arc::new(Acks::default());
    let revoked = Arc::new(cfg.ingest.revoked.clone().map(crate::revoked::Revoked::from_file).unwrap_or_default());

    let (transitions, raw) = tasks::transitions(&session, &keys, stats.clone(), budget.clone(), &cfg.ingest.id_limits, cfg.ingest.max_actors).await?;
    let info = tasks::RunInfoFor { run: &cfg.run, spec: &spec, algo: &cfg.algo, sizes: agent.policy_arch().mlp.sizes(), seed: cfg.seed, epoch, lockstep: cfg.lockstep.as_ref(), signer: cfg.signer.as_deref() };
    let episode_gate = || tasks::EpisodeGate { spec: spec.clone(), max_abs_value: cfg.ingest.max_abs_value, limits: cfg.ingest.id_limits, max_ids: cfg.ingest.max_actors, revoked: revoked.clone() };
    let query_gate = Arc::new(tasks::QueryGate {
        keys: keys.clone(),
        rates: std::sync::Mutex::new(crate::id_rates::IdRates::new(cfg.ingest.id_limits.queries_per_s, 1.0, cfg.ingest.max_actors)),
        revoked: revoked.clone(),
        stats: stats.clone(),
    });
    let spawned = [
        tasks::ingest(raw, crate::ingest::TransitionGate::new(keys.clone(), spec.clone(), cfg.ingest.clone(), stats.paused.clone()).with_revoked(revoked.clone()).with_resends(cfg.lockstep.is_some()), batch_tx, stats.clone(), budget.clone()),
        tasks::episodes(&session, &keys, keys.episodes_all(), episode_gate(), stats.clone()).await?,
        tasks::episodes(&session, &keys, keys.evaluations_all(), episode_gate(), stats.clone()).await?,
        tasks::alive(&session, &keys, cfg.ingest.max_actors, stats.clone(), acks.clone(), revoked.clone()).await?,
        tasks::revocations(revoked, stats.clone(), acks.clone()),
        tasks::info(&session, &keys, info, query_gate.clone()).await?,
        tasks::policy_broadcast(&session, &keys, weights_rx.clone()).await?,
        tasks::policy_latest(&session, &keys, weights_rx, query_gate).await?,
        flow::control(&session, &keys, control_rx, acks.clone(), flow::Window { error_buffer: cfg.error_buffer, updates_per_insert: cfg.updates_per_insert }, cfg.signer.clone()).await?,
    ];

    // The training thread.
    let stop = Arc::new(AtomicBool::new(false));
    let trainer = Trainer::new(TrainerParts {
        cfg: cfg.clone(),
        spec,
        agent,
        replay,
        replay_rng,
        epoch,
        version,
        resumed_from,
        batches: batch_rx,
        budget,
        out: Outputs { weights: weights_tx, control: control_tx },
        stats,
        stop: stop.clone(),
        acks,
    });
    let train = std::thread::Builder::new().name("train".into()).spawn(move || trainer.run())?;
    let train_done = tokio::task::spawn_blocking(move || train.join());
    tokio::pin!(train_done);
    // The training thread's result, whether it ends first (--max-updates) or
    // after the shutdown signal (a finished JoinHandle must not be polled again).
    let joined = tokio::select! {
        _ = shutdown => {
            tracing::info!("shutting down");
            stop.store(true, Ordering::Relaxed);
            (&mut train_done).await
        }
        r = &mut train_done => r,
    };
    let status = match joined {
        Ok(Ok(r)) => r?,
        Ok(Err(_)) => anyhow::bail!("the training thread panicked"),
        Err(e) => anyhow::bail!("training task: {e}"),
    };
    for t in spawned {
        t.abort();
    }
    drop(transitions);
    let _ = session.close().await;
    Ok(ServeSummary { status })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poisoned_checkpoint_counters_are_refused_with_a_message() {
        let meta = |u: &str, i: &str, v: &str| {
            let mut m = checkpoint::CheckpointMeta::default();
            for (k, x) in [("updates", u), ("inserted", i), ("policy_version", v)] {
                m.entries.insert(k.into(), x.into());
            }
            m
        };
        assert_eq!(resume_counters(&meta("10", "500", "3"), 500).unwrap(), (10, 500, 3));
        let err = |m, n| resume_counters(&m, n).unwrap_err().to_string();
        assert!(err(meta("10", "500", &u64::MAX.to_string()), 0).contains("policy_version"), "a version that would overflow");
        assert!(err(meta("-1", "500", "3"), 0).contains("updates"));
        assert!(err(meta("10", "5", "3"), 500).contains("holds 500"));
        let mut missing = meta("1", "1", "1");
        missing.entries.remove("inserted");
        assert!(err(missing, 0).contains("lacks inserted"));
    }
}
