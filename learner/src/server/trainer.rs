//! The training thread: inserts admitted batches, updates under the rate
//! limiter, guards against non-finite values, publishes every
//! `weight_sync_period` updates, checkpoints, and writes metrics and status.
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use maxent_proto::msg::{Control, PolicyWeights, TransitionBatch};
use maxent_proto::{codec, EnvSpec, Message};
use rand_chacha::ChaCha8Rng;
use tokio::sync::watch;

use super::fair_queue::FairQueue;
use super::flow::Acks;
use super::lockstep::Assembler;
use super::{ServeConfig, Stats, Status};
use crate::agent::Agent;
use crate::checkpoint::{self, CheckpointMeta};
use crate::engine::Metrics;
use crate::durable::{MetricsCsv, Retry};
use crate::ingest::QueueBudget;
use crate::rate_limiter::RateLimiter;
use crate::replay::{Batch, ReplayBuffer};

/// What the training thread hands the network tasks.
pub(super) struct Outputs {
    pub(super) weights: watch::Sender<Option<Arc<Vec<u8>>>>,
    pub(super) control: watch::Sender<Control>,
}

/// Everything the training thread starts with.
pub(super) struct TrainerParts {
    pub(super) cfg: ServeConfig,
    pub(super) spec: EnvSpec,
    pub(super) agent: Agent,
    pub(super) replay: ReplayBuffer,
    pub(super) replay_rng: ChaCha8Rng,
    pub(super) epoch: u64,
    pub(super) version: u64,
    pub(super) resumed_from: u64,
    pub(super) batches: mpsc::Receiver<(TransitionBatch, usize)>,
    pub(super) budget: Arc<QueueBudget>,
    pub(super) out: Outputs,
    pub(super) stats: Arc<Stats>,
    pub(super) stop: Arc<AtomicBool>,
    /// Flow control: a batch is acknowledged when it is inserted.
    pub(super) acks: Arc<Acks>,
}

/// Take a finite snapshot of the variables at most this often, updates.
const SNAPSHOT_EVERY: u64 = 100;

/// The training thread: inserts admitted batches, updates under the rate
/// limiter, guards against non-finite values, publishes, checkpoints, logs.
pub(super) struct Trainer {
    p: TrainerParts,
    limiter: RateLimiter,
    updates: u64,
    inserted: u64,
    /// Rate-limiter baseline (a resume without a buffer refills first).
    base: (u64, u64),
    /// The last variables known finite, and the update count they are from.
    last_good: (Agent, u64),
    metrics: Metrics,
    csv: MetricsCsv,
    /// TensorBoard event file beside metrics.csv, the same rows.
    tb: crate::tensorboard::EventWriter,
    status_retry: Retry,
    checkpoint_retry: Retry,
    checkpoint_pending: bool,
    checkpoints: u64,
    best_eval: Option<f64>,
    last_control: Option<Control>,
    /// Admitted batches waiting for the rate limiter, one queue per actor id.
    waiting: FairQueue,
    /// The rate limiter holds inserts back (the learner is behind).
    behind: bool,
    /// Transitions inserted per actor id, and when each id last inserted (for eviction).
    inserted_by: std::collections::HashMap<String, (u64, u64)>,
    /// A lockstep run: the batches held for the coming ticks, and the env steps gone in.
    lockstep: Option<(Assembler, u64)>,
    /// What the next checkpoint records of a lockstep tick (its actors' states).
    lockstep_meta: Vec<(String, String)>,
}

const CSV_HEADER: &str = "time_s,global_step,charts/SPS,charts/updates_per_s,charts/episodic_return,charts/eval_return,charts/policy_version,charts/policy_lag,charts/actors,counters/received,counters/rejected,counters/lost_batches,losses/qf1_loss,losses/qf2_loss,losses/qf1_values,losses/qf2_values,losses/vf_loss,losses/actor_loss,losses/alpha,losses/alpha_loss,losses/log_pi,losses/q";

impl Trainer {
    pub(super) fn new(p: TrainerParts) -> Trainer {
        let limiter = RateLimiter { ratio: p.cfg.updates_per_insert, min_size: p.cfg.start_steps, error_buffer: p.cfg.error_buffer };
        // What one id may have waiting: the whole error buffer (in
        // transitions) or the pause quota, whichever is more (an honest
        // actor holds at most its window, a share of the error buffer, and
        // --max-unacked batches during the warm-up, which inserts at once);
        // one batch of any size when it has nothing waiting.
        let per_id = (p.cfg.error_buffer / p.cfg.updates_per_insert.max(1e-9)).min(1e12) as u64;
        let waiting = FairQueue::new(per_id.max(p.cfg.ingest.pause_quota));
        let updates = p.stats.updates.load(Ordering::Relaxed);
        let inserted = p.stats.inserted.load(Ordering::Relaxed);
        // The rate limiter counts from a baseline: the start of the run, or a
        // resume whose checkpoint had no replay buffer (then the buffer must fill
        // to `start_steps` again before updates resume, instead of the learner
        // waiting forever on counters whose transitions are gone).
        let base = if (p.replay.len() as u64) < inserted.min(p.cfg.start_steps) { (inserted, updates) } else { (0, 0) };
        if base.0 > 0 {
            tracing::info!(inserted, updates, "resumed without a replay buffer: refilling {} transitions before updating", p.cfg.start_steps);
        }
        let csv_path = p.cfg.out_dir.join("metrics.csv");
        let fresh = p.cfg.resume.is_none() || !csv_path.exists();
        let csv = MetricsCsv::new(&csv_path, CSV_HEADER, fresh);
        let tb = if fresh { crate::tensorboard::EventWriter::fresh(&p.cfg.out_dir) } else { crate::tensorboard::EventWriter::new(&p.cfg.out_dir) };
        let last_good = (p.agent.clone(), updates);
        Trainer {
            limiter,
            updates,
            inserted,
            base,
            last_good,
            metrics: Metrics::default(),
            csv,
            tb,
            status_retry: Retry::new("status"),
            checkpoint_retry: Retry::new("checkpoint"),
            checkpoint_pending: false,
            checkpoints: 0,
            best_eval: None,
            last_control: None,
            waiting,
            behind: false,
            inserted_by: std::collections::HashMap::new(),
            lockstep: p.cfg.lockstep.clone().map(|l| {
                let steps = l.start_tick * l.actors.len() as u64 * u64::from(l.envs);
                (Assembler::new(l), steps)
            }),
            lockstep_meta: Vec::new(),
            p,
        }
    }

    pub(super) fn run(mut self) -> anyhow::Result<Status> {
        // The train thread runs the updates: its subnormal mode.
        let _fp = crate::fpu::scoped(self.p.cfg.compute.denormals);
        self.p.version += 1;
        self.publish();
        let mut batch = Batch::default();
        let started = Instant::now();
        let (mut last_log, mut last_updates, mut last_inserted) = (Instant::now(), self.updates, self.inserted);
        loop {
            if self.p.stop.load(Ordering::Relaxed) || self.p.cfg.max_updates.is_some_and(|m| self.updates >= m) {
                break;
            }
            while let Ok(b) = self.p.batches.try_recv() {
                self.enqueue(b);
            }
            if self.lockstep.is_some() {
                if !self.lockstep_tick(&mut batch) {
                    if let Ok(b) = self.p.batches.recv_timeout(Duration::from_millis(2)) {
                        self.enqueue(b);
                    }
                }
            } else {
                self.free_running_step(&mut batch);
            }
            if self.checkpoint_pending && self.checkpoint_retry.due() {
                self.save();
            }
            let control = self.control();
            if last_log.elapsed() >= self.p.cfg.log_every {
                let dt = last_log.elapsed().as_secs_f64();
                let ups = (self.updates - last_updates) as f64 / dt;
                let ips = (self.inserted - last_inserted) as f64 / dt;
                (last_log, last_updates, last_inserted) = (Instant::now(), self.updates, self.inserted);
                let status = self.status(ups, ips, &control);
                self.write_status(&status);
                if self.p.cfg.verbose {
                    self.print_progress(&status, ups, ips, &control);
                }
                let row = self.metrics_row(&status, started.elapsed().as_secs_f64(), ups, ips);
                if self.tb.csv_row(CSV_HEADER, &row).is_err() {
                    self.p.stats.io_failures.add("tensorboard", 1);
                }
                self.csv.push(row, &self.p.stats.io_failures);
            }
        }
        // At shutdown: one last checkpoint, status and metrics (tried once each;
        // failures counted). A lockstep run that is not finished keeps its
        // last checkpoint tick's (another would not hold the actors' states).
        let finished = self.p.cfg.max_updates.is_some_and(|m| self.updates >= m);
        let at_checkpoint_tick = self.lockstep.as_ref().is_some_and(|(asm, _)| self.p.cfg.lockstep.as_ref().is_some_and(|l| l.checkpoint_ticks > 0 && asm.tick() % l.checkpoint_ticks == 0));
        if self.lockstep.is_none() || (finished && !at_checkpoint_tick) {
            self.save();
        }
        self.csv.flush(&self.p.stats.io_failures);
        let control = self.last_control.clone().unwrap_or(Control {
            epoch: self.p.epoch,
            warmup: true,
            paused: false,
            policy_version: self.p.version,
            inserted: self.inserted,
            updates: self.updates,
            acks: vec![], window: 0,
        });
        let status = self.status(0.0, 0.0, &control);
        self.status_retry = Retry::new("status");
        self.write_status(&status);
        Ok(status)
    }

    /// A free-running learner's turn: inserts what the rate limiter lets
    /// in, then one update if it allows one, else waits up to 2 ms for a batch.
    fn free_running_step(&mut self, batch: &mut Batch) {
        self.insert_waiting();
        let (ins, upd) = self.limiter_counts();
        if self.limiter.can_update(ins, upd) && !self.p.replay.is_empty() {
            self.step(batch);
        } else if let Ok(b) = self.p.batches.recv_timeout(Duration::from_millis(2)) {
            self.enqueue(b);
            self.insert_waiting();
        }
    }

    /// One learner step: sample, update, guard, and publish / checkpoint when due.
    fn step(&mut self, batch: &mut Batch) {
        self.p.replay.sample_into(self.p.cfg.batch_size, &mut self.p.replay_rng, batch);
        if let Some(m) = self.p.cfg.max_updates {
            // TAC's q schedule runs over --max-updates (a no-op for the other algorithms).
            self.p.agent.set_progress(self.updates as f32 / m.max(1) as f32);
        }
        self.metrics = match self.p.agent.update(batch) {
            Ok(m) => m,
            Err(e) => {
                // An engine failure is handled as a non-finite update: the guard rolls back.
                tracing::error!(update = self.updates, "the update failed: {e}");
                Metrics { qf1_loss: f32::NAN, ..Metrics::default() }
            }
        };
        self.updates += 1;
        self.p.stats.updates.store(self.updates, Ordering::Relaxed);
        self.guard();
        // A lockstep run publishes at tick boundaries ([`Trainer::lockstep_tick`]).
        if self.lockstep.is_none() && self.updates % self.p.cfg.weight_sync_period.max(1) == 0 {
            self.p.version += 1;
            self.publish();
        }
        // A lockstep run checkpoints at its checkpoint ticks (Trainer::lockstep_tick).
        if self.lockstep.is_none() && self.p.cfg.checkpoint_every > 0 && self.updates % self.p.cfg.checkpoint_every == 0 {
            self.checkpoint_pending = true;
        }
    }

    /// (inserted, updates) as the rate limiter counts them: from the baseline.
    fn limiter_counts(&self) -> (u64, u64) {
        (self.inserted - self.base.0, self.updates - self.base.1)
    }

    /// Queues an admitted batch behind its actor's earlier ones
    /// ([`FairQueue`]); an id with its share already waiting loses it (`rate/share`).
    fn enqueue(&mut self, b: (TransitionBatch, usize)) {
        if let Some((asm, _)) = self.lockstep.as_mut() {
            // A lockstep run holds batches for their tick (bounded per actor
            // by lockstep::MAX_AHEAD), outside the ingest byte budget.
            self.p.budget.release(b.1);
            if let Err((why, b)) = asm.push(b.0) {
                if why == super::lockstep::Refusal::Duplicate {
                    self.p.stats.lockstep_duplicates.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                let detail = format!("batch {} of incarnation {}: {why:?}; the run waits for it (its actor resends what it has no acknowledgement for)", b.seq, b.incarnation);
                tracing::warn!(actor = %b.actor_id, "lockstep: {detail}");
                self.p.stats.rejections.count(why.code(), &b.actor_id, &detail);
            }
            return;
        }
        if let Err((b, bytes)) = self.waiting.push(b.0, b.1) {
            self.p.budget.release(bytes);
            self.p.stats.rejections.count("rate/share", &b.actor_id, &format_args!("{} transitions over its share of the insert budget", b.len()));
        }
    }

    /// A lockstep run's next tick, if every actor's batch of it is in: its
    /// transitions in actor then env order (stream = the env's global
    /// index), `learner train`'s update schedule, and every `sync_ticks`
    /// ticks the policy the actors act with next (version = the next tick
    /// + 1). Returns whether a tick went in.
    fn lockstep_tick(&mut self, batch: &mut Batch) -> bool {
        let Some((tick, batches, total, sync)) = self.lockstep.as_mut().and_then(|(asm, _)| {
            let (total, sync) = (asm.total_envs(), asm.sync_ticks());
            asm.pop_ready().map(|(t, b)| (t, b, total, sync))
        }) else {
            return false;
        };
        let checkpoint_ticks = self.p.cfg.lockstep.as_ref().map_or(0, |l| l.checkpoint_ticks);
        let checkpoint_tick = checkpoint_ticks > 0 && (tick + 1) % checkpoint_ticks == 0;
        let mut states = Vec::new();
        // The observation statistics take the tick's observations in one
        // merge, as `learner train --envs K` takes its tick's (the merge's
        // rounding depends on how the rows are grouped).
        let mut tick_obs = Vec::new();
        for (first, b) in batches {
            if checkpoint_tick {
                states.push(b.lockstep_state.clone());
            }
            self.inserted += self.p.replay.push_batch(&b, |e| first + u64::from(e)) as u64;
            tick_obs.extend_from_slice(&b.obs);
            self.p.acks.record(&b.actor_id, b.incarnation, b.seq);
            self.count_inserted(b.actor_id.clone(), b.len() as u64);
        }
        self.p.agent.observe_inserted(&tick_obs);
        self.p.stats.inserted.store(self.inserted, Ordering::Relaxed);
        let global_step = match self.lockstep.as_mut() {
            Some((_, steps)) => {
                *steps += total;
                *steps
            }
            None => return false,
        };
        let (start, ups) = (self.p.cfg.start_steps, self.p.cfg.updates_per_insert);
        if global_step >= start && !self.p.replay.is_empty() {
            let due = crate::train::updates_due(global_step, start, ups).min(self.updates + (ups * total as f64).ceil() as u64);
            while self.updates < due {
                self.step(batch);
            }
        }
        if (tick + 1) % sync == 0 {
            self.p.version = tick + 2;
            self.publish();
        }
        if checkpoint_tick {
            // Now or never: a later save would pair these states with a later learner.
            match states.into_iter().collect::<Option<Vec<String>>>() {
                Some(states) => {
                    self.lockstep_meta = vec![("lockstep.tick".into(), (tick + 1).to_string()), ("lockstep.states".into(), serde_json::to_string(&states).unwrap_or_default())];
                    self.save();
                    self.lockstep_meta.clear();
                    self.checkpoint_pending = false;
                }
                None => tracing::warn!(tick, "lockstep: an actor sent no state with a checkpoint tick's batch; no checkpoint"),
            }
        }
        true
    }

    /// Inserts waiting batches, in fair order, while the rate limiter lets
    /// the learner take data (it stops once inserts run ahead of updates by
    /// the error buffer); each is acknowledged as it goes in.
    fn insert_waiting(&mut self) {
        loop {
            let (ins, upd) = self.limiter_counts();
            if self.limiter.should_pause_inserts(ins, upd) {
                return;
            }
            let Some(b) = self.waiting.pop() else { return };
            let (id, incarnation, seq, n) = (b.0.actor_id.clone(), b.0.incarnation, b.0.seq, b.0.len() as u64);
            self.insert(b);
            self.p.acks.record(&id, incarnation, seq);
            self.count_inserted(id, n);
        }
    }

    /// Adds `n` to `id`'s inserted transitions (bounded by `--max-actors` ids).
    fn count_inserted(&mut self, id: String, n: u64) {
        let now = self.inserted;
        if !self.inserted_by.contains_key(&id) && self.inserted_by.len() >= self.p.cfg.ingest.max_actors.max(1) {
            if let Some(oldest) = self.inserted_by.iter().min_by_key(|(_, v)| v.1).map(|(k, _)| k.clone()) {
                self.inserted_by.remove(&oldest);
            }
        }
        let e = self.inserted_by.entry(id).or_insert((0, now));
        *e = (e.0.saturating_add(n), now);
    }

    /// Inserts an admitted batch (sizes and finiteness were checked at ingest).
    fn insert(&mut self, (b, bytes): (TransitionBatch, usize)) {
        if b.policy_version == 0 && self.inserted - self.base.0 >= self.p.cfg.start_steps {
            self.p.stats.warmup_surplus.fetch_add(b.len() as u64, Ordering::Relaxed);
            self.p.budget.release(bytes);
            return;
        }
        // Each env of each actor incarnation is one stream of episodes.
        self.inserted += self.p.replay.push_batch(&b, |env| episode_stream(&b.actor_id, b.incarnation, env)) as u64;
        self.p.agent.observe_inserted(&b.obs);
        self.p.budget.release(bytes);
        let s = &self.p.stats;
        if b.policy_version > 0 {
            // Random actions have no policy to lag behind.
            s.lag_sum.fetch_add(self.p.version.saturating_sub(b.policy_version).saturating_mul(b.len() as u64), Ordering::Relaxed);
            s.lag_count.fetch_add(b.len() as u64, Ordering::Relaxed);
        }
        s.inserted.store(self.inserted, Ordering::Relaxed);
    }

    /// What may reach the broadcast and the checkpoint: after each update,
    /// a non-finite loss rolls the agent back to the last finite variables
    /// (that update, and those since the snapshot, are skipped and counted);
    /// every [`SNAPSHOT_EVERY`] updates the variables are checked and, if
    /// finite, become the new snapshot.
    fn guard(&mut self) {
        let finite_losses = self.metrics.named().iter().all(|(_, v)| v.is_finite());
        if !finite_losses {
            self.roll_back("a loss");
        } else if self.updates - self.last_good.1 >= SNAPSHOT_EVERY {
            if self.p.agent.all_finite() {
                self.last_good = (self.p.agent.clone(), self.updates);
            } else {
                self.roll_back("a parameter");
            }
        }
    }

    fn roll_back(&mut self, what: &str) {
        let n = self.p.stats.non_finite_updates.fetch_add(1, Ordering::Relaxed) + 1;
        if n == 1 || n % 100 == 0 {
            tracing::error!(update = self.updates, snapshot = self.last_good.1, count = n, "{what} is not finite: rolled back to the last finite variables");
        }
        // The observation statistics count what was inserted: they are not rolled back.
        let stats = self.p.agent.obs_norm().cloned();
        self.p.agent = self.last_good.0.clone();
        if let Some(n) = stats {
            let _ = self.p.agent.set_obs_norm(n);
        }
        self.metrics = Metrics::default();
    }

    /// Broadcasts the current policy (never non-finite weights).
    fn publish(&mut self) {
        if !self.p.agent.all_finite() {
            self.roll_back("a parameter");
        }
        let spec = &self.p.spec;
        let dtype = self.p.cfg.broadcast_dtype;
        let bytes = checkpoint::policy_to_bytes_as(&self.p.agent, &spec.id, &spec.act_low, &spec.act_high, dtype).or_else(|e| {
            if dtype == checkpoint::WireDtype::F32 {
                return Err(e);
            }
            // A weight beyond f16's range: this broadcast goes out exact.
            tracing::warn!(error = %e, "policy broadcast in f32 instead");
            checkpoint::policy_to_bytes(&self.p.agent, &spec.id, &spec.act_low, &spec.act_high)
        });
        match bytes {
            Ok(bytes) => {
                let msg = Message::Policy(PolicyWeights { epoch: self.p.epoch, version: self.p.version, updates: self.updates, published_us: maxent_proto::now_us(), safetensors: bytes });
                let bytes = codec::encode(&msg);
                let bytes = match &self.p.cfg.signer {
                    Some(s) => s.sign(bytes),
                    None => bytes,
                };
                let _ = self.p.out.weights.send(Some(Arc::new(bytes)));
                self.p.stats.policy_version.store(self.p.version, Ordering::Relaxed);
            }
            Err(e) => tracing::error!(error = %e, "policy not published"),
        }
    }

    /// The control message, sent when it changes. It never pauses the
    /// actors: when the learner is behind, admitted batches wait in the
    /// fair queue and each actor's flow-control window (acknowledged on
    /// insert) holds it back, one id at a time. A pause for everyone would
    /// let one id that ignores it take every turn while the others wait.
    /// (`behind` is what status.json calls `paused`.)
    fn control(&mut self) -> Control {
        let (ins, upd) = self.limiter_counts();
        self.behind = self.limiter.should_pause_inserts(ins, upd);
        let control = Control {
            epoch: self.p.epoch,
            warmup: self.inserted < self.p.cfg.start_steps,
            paused: false,
            policy_version: self.p.version,
            inserted: self.inserted,
            updates: self.updates,
            acks: vec![], window: 0,
        };
        self.p.stats.paused.store(control.paused, Ordering::Relaxed);
        let changed = self.last_control.as_ref().is_none_or(|c| c.warmup != control.warmup || c.paused != control.paused || c.policy_version != control.policy_version);
        if changed {
            let _ = self.p.out.control.send(control.clone());
            self.last_control = Some(control.clone());
        }
        control
    }

    /// Writes the checkpoint and the policy file (the last finite variables;
    /// a failure is retried with backoff, training goes on).
    fn save(&mut self) {
        if !self.p.agent.all_finite() {
            self.roll_back("a parameter");
        }
        let r = save(&self.p.cfg, &self.p.agent, &self.p.replay, &self.p.replay_rng, (self.updates, self.inserted, self.p.version), &self.lockstep_meta);
        if self.checkpoint_retry.record(r, &self.p.stats.io_failures) {
            self.checkpoint_pending = false;
            self.checkpoints += 1;
        } else {
            self.checkpoint_pending = true;
        }
    }

    fn write_status(&mut self, s: &Status) {
        if !self.status_retry.due() {
            return;
        }
        let r = serde_json::to_vec_pretty(s)
            .map_err(anyhow::Error::from)
            .and_then(|b| checkpoint::write_atomic(&self.p.cfg.out_dir.join("status.json"), &b).map_err(anyhow::Error::from));
        self.status_retry.record(r, &self.p.stats.io_failures);
    }

    fn status(&mut self, ups: f64, ips: f64, control: &Control) -> Status {
        let stats = &self.p.stats;
        let (recent, last_eval) = {
            let r = stats.returns.lock().unwrap_or_else(|e| e.into_inner());
            let recent: Vec<f64> = r.0.iter().rev().take(10).copied().collect();
            let mean = (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64);
            (mean, r.1.last().copied())
        };
        if let Some(e) = last_eval {
            self.best_eval = Some(self.best_eval.map_or(e, |b: f64| b.max(e)));
        }
        let lag_n = stats.lag_count.load(Ordering::Relaxed);
        let mut alive: Vec<String> = stats.alive.lock().unwrap_or_else(|e| e.into_inner()).iter().cloned().collect();
        alive.sort();
        Status {
            lockstep_duplicates: stats.lockstep_duplicates.load(Ordering::Relaxed),
            lockstep: self.lockstep.as_ref().map(|(asm, steps)| super::LockstepStatus { tick: asm.tick(), global_step: *steps, waiting_on: asm.waiting_on() }),
            run: self.p.cfg.run.clone(),
            env: self.p.cfg.spec.id.clone(),
            updates: self.updates,
            inserted: self.inserted,
            policy_version: self.p.version,
            actors_alive: alive,
            warmup_surplus: stats.warmup_surplus.load(Ordering::Relaxed),
            waiting: self.waiting.queued(),
            inserted_by_actor: self.inserted_by.iter().map(|(k, v)| (k.clone(), v.0)).collect(),
            received: stats.received.load(Ordering::Relaxed),
            rejected: stats.rejections.total(),
            lost_batches: stats.lost_batches.load(Ordering::Relaxed),
            mean_policy_lag: if lag_n == 0 { 0.0 } else { stats.lag_sum.load(Ordering::Relaxed) as f64 / lag_n as f64 },
            updates_per_s: ups,
            inserts_per_s: ips,
            episodes: stats.episodes.load(Ordering::Relaxed),
            eval_episodes: stats.eval_episodes.load(Ordering::Relaxed),
            recent_return: recent,
            last_eval_return: last_eval,
            best_eval_return: self.best_eval,
            rejections: stats.rejections.by_reason(),
            resumed_from_updates: self.p.resumed_from,
            paused: self.behind,
            warmup: control.warmup,
            non_finite_updates: stats.non_finite_updates.load(Ordering::Relaxed),
            io_failures: stats.io_failures.snapshot(),
            checkpoints: self.checkpoints,
            epoch: self.p.epoch,
        }
    }

    fn print_progress(&self, status: &Status, ups: f64, ips: f64, control: &Control) {
        let fmt = |x: Option<f64>| x.map(|v| format!("{v:.2}")).unwrap_or_else(|| "-".into());
        let io = if status.io_failures.is_empty() { String::new() } else { format!(" | write failures {:?}", status.io_failures) };
        println!(
            "updates {:>8} | updates/s {:>6.0} | SPS {:>7.0} | buffer {:>8} | actors {} | policy v{} lag {:.1} | recv {} rej {} lost {} | return {} | eval {}{}{}",
            status.updates,
            ups,
            ips,
            self.p.replay.len(),
            status.actors_alive.len(),
            status.policy_version,
            status.mean_policy_lag,
            status.received,
            status.rejected,
            status.lost_batches,
            fmt(status.recent_return),
            fmt(status.last_eval_return),
            match &status.lockstep {
                Some(l) if !l.waiting_on.is_empty() => format!(" | lockstep tick {} waits for {}", l.tick, l.waiting_on.join(",")),
                Some(l) => format!(" | lockstep tick {}", l.tick),
                None if control.warmup => " | warm-up".into(),
                None if self.behind => " | learner behind".into(),
                None => String::new(),
            },
            io,
        );
    }

    fn metrics_row(&self, status: &Status, elapsed_s: f64, ups: f64, ips: f64) -> String {
        let opt = |x: Option<f64>| x.map(|v| v.to_string()).unwrap_or_default();
        let mut row = format!(
            "{elapsed_s:.2},{},{ips:.1},{ups:.1},{},{},{},{:.3},{},{},{},{}",
            status.inserted,
            opt(status.recent_return),
            opt(status.last_eval_return),
            status.policy_version,
            status.mean_policy_lag,
            status.actors_alive.len(),
            status.received,
            status.rejected,
            status.lost_batches
        );
        for (_, v) in self.metrics.named() {
            row.push_str(&format!(",{v}"));
        }
        row
    }
}

fn save(cfg: &ServeConfig, agent: &Agent, replay: &ReplayBuffer, replay_rng: &ChaCha8Rng, (updates, inserted, version): (u64, u64, u64), extra: &[(String, String)]) -> anyhow::Result<()> {
    let mut meta = CheckpointMeta::default();
    let e = &mut meta.entries;
    e.extend(extra.iter().cloned());
    e.insert("updates".into(), updates.to_string());
    e.insert("inserted".into(), inserted.to_string());
    e.insert("policy_version".into(), version.to_string());
    e.insert("rng.replay".into(), checkpoint::rng_state(replay_rng));
    e.insert("env_id".into(), cfg.spec.id.clone());
    e.insert("run".into(), cfg.run.clone());
    e.insert("algo".into(), serde_json::to_string(&cfg.algo)?);
    checkpoint::save(&cfg.out_dir, agent, cfg.checkpoint_buffer.then_some(replay), &meta)?;
    let spec = &cfg.spec;
    checkpoint::export_policy(&cfg.out_dir.join("policy.safetensors"), agent, &spec.id, &spec.act_low, &spec.act_high)?;
    Ok(())
}

/// The replay stream of one env of one actor incarnation (the key of its
/// running episode in the return-prioritised sampler): a fixed hash.
pub fn episode_stream(actor_id: &str, incarnation: u64, env_index: u16) -> u64 {
    use std::hash::{Hash, Hasher};
    // SipHash with zero keys: the same value in every process and run.
    #[allow(deprecated)]
    let mut h = std::hash::SipHasher::new();
    actor_id.hash(&mut h);
    incarnation.hash(&mut h);
    env_index.hash(&mut h);
    h.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::Algo;
    use crate::ingest::IngestConfig;
    use rand::SeedableRng;
    use crate::variables::Variable;
    use crate::fast::sac_v2::SacV2Config;

    fn trainer(dir: &std::path::Path) -> (Trainer, watch::Receiver<Option<Arc<Vec<u8>>>>) {
        trainer_with(dir, Algo::Sac(SacV2Config { hidden: vec![8, 8], ..SacV2Config::default() }), None)
    }

    fn trainer_with(dir: &std::path::Path, algo: Algo, max_updates: Option<u64>) -> (Trainer, watch::Receiver<Option<Arc<Vec<u8>>>>) {
        let spec = EnvSpec::lookup("InvertedPendulum-v5").unwrap();
        let cfg = ServeConfig {
            lockstep: None,
            normalize_obs: None,
            zenoh: zenoh::Config::default(),
            run: "t".into(),
            spec: spec.clone(),
            algo: algo.clone(),
            seed: 1,
            start_steps: 0,
            batch_size: 4,
            buffer_size: 100,
            sampler: crate::replay::Sampler::Uniform,
            updates_per_insert: 1.0,
            n_step: 1,
            error_buffer: 10.0,
            weight_sync_period: 1,
            broadcast_dtype: checkpoint::WireDtype::F32,
            max_updates,
            out_dir: dir.to_path_buf(),
            checkpoint_every: 0,
            checkpoint_buffer: false,
            resume: None,
            log_every: Duration::from_secs(3600),
            compute: crate::engine::Compute::default(),
            verbose: false,
            ingest: IngestConfig::default(),
            signer: None,
        };
        let (_tx, rx) = mpsc::channel();
        let (wtx, wrx) = watch::channel(None);
        let (ctx, _crx) = watch::channel(Control { epoch: 1, warmup: true, paused: false, policy_version: 0, inserted: 0, updates: 0, acks: vec![], window: 0 });
        let parts = TrainerParts {
            agent: Agent::new(&algo, spec.obs_dim, spec.act_dim, 1),
            replay: ReplayBuffer::new(100, spec.obs_dim, spec.act_dim).unwrap(),
            replay_rng: ChaCha8Rng::seed_from_u64(1),
            spec,
            cfg,
            epoch: 1,
            version: 1,
            resumed_from: 0,
            batches: rx,
            budget: Arc::new(QueueBudget::new(1 << 20)),
            out: Outputs { weights: wtx, control: ctx },
            stats: Arc::new(Stats::default()),
            stop: Arc::new(AtomicBool::new(false)),
            acks: Arc::default(),
        };
        (Trainer::new(parts), wrx)
    }

    fn poison(agent: &mut Agent) {
        let mut vars = agent.variables();
        if let Some(Variable::Tensor(t)) = vars.get_mut("pi") {
            t[0] = f32::NAN;
        }
        agent.load_variables(&vars).unwrap();
        assert!(!agent.all_finite());
    }

    /// On both engines: TAC's q ramps over `--max-updates` in the
    /// distributed learner, and the weights it broadcasts are the agent's policy.
    #[test]
    fn the_q_schedule_runs_over_max_updates_in_the_distributed_learner() {
        use crate::candle::{DeviceSpec, Engine};
        use crate::fast::sac_v1::VSacConfig;
        use crate::tac::{LogQForm, QSchedule, TacConfig};
        for engine in [Engine::Fast, Engine::Candle] {
            let dir = std::env::temp_dir().join(format!("maxent-qsched-{engine:?}-{}", std::process::id()));
            let tac = TacConfig { q: 2.0, form: LogQForm::Factorised, schedule: Some(QSchedule::default()), base: VSacConfig { hidden: vec![8], ..VSacConfig::default() } };
            let (mut t, w) = trainer_with(&dir, Algo::Tac(tac.clone()), Some(100));
            t.p.agent = Agent::with_engine(engine, DeviceSpec::Cpu, &Algo::Tac(tac), t.p.spec.obs_dim, t.p.spec.act_dim, 1).unwrap();
            for i in 0..50 {
                let x = i as f32 * 0.01;
                t.p.replay.push(&[x, -x, x, 0.0], &[0.1], 1.0, &[x, x, -x, 0.1], false).unwrap();
            }
            let mut batch = Batch::default();
            let mut qs = vec![];
            for _ in 0..100 {
                t.step(&mut batch);
                qs.push(t.metrics.q);
            }
            assert!((qs[0] - 1.0).abs() < 1e-6, "{engine:?}: q starts at 1: {}", qs[0]);
            assert!(qs[99] > 1.9, "{engine:?}: and ramps to --q by the end: {}", qs[99]);
            assert_eq!(t.p.agent.engine(), engine);
            let net = maxent_proto::policy::PolicyNet::from_safetensors(&published_policy(&mut t, &w)).unwrap();
            let (_, params) = t.p.agent.policy().unwrap();
            let obs = [0.1f32, -0.2, 0.3, 0.0];
            let mut cache = crate::nn::Cache::default();
            let want = t.p.agent.policy_arch().mean_action(&params, &obs, 1, &mut cache);
            let (got, _) = net.act(&obs, 1, None).unwrap();
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() < 1e-5, "{engine:?}: the broadcast policy is the agent's: {got:?} vs {want:?}");
            }
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    /// Publishes the trainer's policy and returns the broadcast's policy file.
    fn published_policy(t: &mut Trainer, w: &watch::Receiver<Option<Arc<Vec<u8>>>>) -> Vec<u8> {
        t.publish();
        let bytes = w.borrow().clone().expect("published weights");
        let Ok(Message::Policy(p)) = codec::decode(&bytes) else { panic!("a policy message") };
        p.safetensors
    }

    /// `--broadcast-dtype f16`: the broadcast holds f16 tensors (half the
    /// bytes of f32's), the actor's policy acts as the agent's does to f16's
    /// rounding, and a weight beyond f16's range sends that broadcast in f32.
    #[test]
    fn an_f16_broadcast_is_half_the_bytes_and_acts_as_the_agent() {
        let dir = std::env::temp_dir().join(format!("maxent-f16-{}", std::process::id()));
        let (mut t, w) = trainer_with(&dir, Algo::Sac(SacV2Config { hidden: vec![64, 64], ..SacV2Config::default() }), None);
        let exact = published_policy(&mut t, &w);
        t.p.cfg.broadcast_dtype = checkpoint::WireDtype::F16;
        let compact = published_policy(&mut t, &w);
        let (_, params) = t.p.agent.policy().unwrap();
        let n = params.len();
        assert!(exact.len() - compact.len() >= 2 * n, "{n} weights: {} f32 bytes, {} f16 bytes", exact.len(), compact.len());
        let st = safetensors::SafeTensors::deserialize(&compact).unwrap();
        assert!(st.tensors().iter().all(|(_, v)| v.dtype() == safetensors::Dtype::F16));
        let net = maxent_proto::policy::PolicyNet::from_safetensors(&compact).unwrap();
        let obs = [0.1f32, -0.2, 0.3, 0.05];
        let mut cache = crate::nn::Cache::default();
        let want = t.p.agent.policy_arch().mean_action(&params, &obs, 1, &mut cache);
        let (got, _) = net.act(&obs, 1, None).unwrap();
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 5e-3, "f16 weights act as the agent's: {got:?} vs {want:?}");
        }
        // A weight f16 cannot hold: that broadcast is f32.
        let mut vars = t.p.agent.variables();
        if let Some(Variable::Tensor(v)) = vars.get_mut("pi") {
            v[0] = 1e5;
        }
        t.p.agent.load_variables(&vars).unwrap();
        let fallback = published_policy(&mut t, &w);
        let st = safetensors::SafeTensors::deserialize(&fallback).unwrap();
        assert!(st.tensors().iter().all(|(_, v)| v.dtype() == safetensors::Dtype::F32), "f32 when f16 overflows");
        assert_eq!(fallback.len(), exact.len());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The acknowledgements the control carries: the next sequence number of
    /// each actor's newest incarnation; an older incarnation cannot move it
    /// back; at most MAX_ACKS actors, the least recently heard forgotten.
    #[test]
    fn random_transitions_after_the_warm_up_are_discarded_and_counted() {
        let dir = std::env::temp_dir().join(format!("maxent-surplus-{}", std::process::id()));
        let (mut t, _w) = trainer(&dir);
        t.p.cfg.start_steps = 10;
        t.limiter.min_size = 10;
        let spec = t.p.spec.clone();
        let batch = |version: u64, n: usize| {
            let mut b = TransitionBatch::empty("a".into(), version);
            b.obs = vec![0.1; n * spec.obs_dim];
            b.next_obs = vec![0.1; n * spec.obs_dim];
            b.actions = vec![0.0; n * spec.act_dim];
            b.rewards = vec![1.0; n];
            b.terminated = vec![false; n];
            b.truncated = vec![false; n];
            b.env_index = vec![0; n];
            b.episode_step = (0..n as u32).collect();
            b
        };
        // Warm-up: batches of 6 random transitions; the one that crosses 10 is
        // kept whole, the ones after it are surplus.
        for _ in 0..2 {
            t.insert((batch(0, 6), 0));
        }
        assert_eq!((t.inserted, t.p.replay.len()), (12, 12));
        for _ in 0..8 {
            t.insert((batch(0, 6), 0));
        }
        assert_eq!((t.inserted, t.p.replay.len()), (12, 12), "48 late random transitions are not inserted");
        assert_eq!(t.p.stats.warmup_surplus.load(Ordering::Relaxed), 48);
        let _ = t.control();
        assert!(!t.behind, "nor owed updates");
        // 20 transitions of a policy: 22 updates owed; beyond the error buffer, a pause.
        t.insert((batch(3, 20), 0));
        assert_eq!((t.inserted, t.p.replay.len()), (32, 32));
        assert!(!t.control().paused, "the actors are never paused (their windows hold them back)");
        assert!(t.behind, "22 owed updates > error buffer 10: behind, inserts wait");
        assert_eq!(t.p.stats.warmup_surplus.load(Ordering::Relaxed), 48, "policy transitions are not surplus");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// One id that sends far more than the learner consumes (a flood) gets
    /// a fair turn and no more: the honest id's batches go in at the same
    /// rate as the flood's, no honest batch is refused, the flood loses what
    /// does not fit its queue, and a batch is acknowledged only once inserted.
    #[test]
    fn a_flooding_id_takes_its_turn_and_the_honest_one_keeps_its_rate() {
        let dir = std::env::temp_dir().join(format!("maxent-fair-{}", std::process::id()));
        let (mut t, _w) = trainer(&dir);
        let spec = t.p.spec.clone();
        let batch = |id: &str, seq: u64, n: usize| {
            let mut b = TransitionBatch::empty(id.into(), 1);
            b.seq = seq;
            b.obs = vec![0.1; n * spec.obs_dim];
            b.next_obs = vec![0.1; n * spec.obs_dim];
            b.actions = vec![0.0; n * spec.act_dim];
            b.rewards = vec![1.0; n];
            b.terminated = vec![false; n];
            b.truncated = vec![false; n];
            b.env_index = vec![0; n];
            b.episode_step = (0..n as u32).collect();
            b
        };
        let (mut honest_seq, mut flood_seq) = (0, 0);
        let inserted_by = |t: &Trainer, id: &str| t.p.acks.snapshot().iter().find(|a| a.actor_id == id).map_or(0, |a| a.next_seq);
        for _round in 0..200 {
            // The flood: 20 batches of 16 per round; the honest actor keeps
            // 2 batches of 4 in flight (its window), as the actor's flow control does.
            for _ in 0..20 {
                t.enqueue((batch("flood", flood_seq, 16), 0));
                flood_seq += 1;
            }
            while honest_seq < inserted_by(&t, "honest") + 2 {
                t.enqueue((batch("honest", honest_seq, 4), 0));
                honest_seq += 1;
            }
            t.insert_waiting();
            // The learner does 8 updates per round: it can take 8 transitions.
            for _ in 0..8 {
                t.updates += 1;
            }
        }
        let honest = inserted_by(&t, "honest") * 4;
        let flood = inserted_by(&t, "flood") * 16;
        assert!(honest > 0 && flood > 0);
        assert_eq!(t.inserted, t.p.replay.len().max(t.inserted as usize) as u64);
        // 1600 updates + the error buffer: about 805 transitions each.
        assert!(honest * 10 >= flood * 8, "honest {honest} transitions against the flood's {flood}");
        let by = t.p.stats.rejections.by_reason();
        assert!(by.get("rate/share").copied().unwrap_or(0) > 1000, "the flood beyond its queue is refused: {by:?}");
        assert_eq!(t.waiting.queued() % 4, 0);
        // Nothing of the honest id was refused: everything it sent is inserted or waiting.
        assert!(honest_seq * 4 - honest <= 8, "honest sent {} inserted {honest}", honest_seq * 4);
        assert!(!t.control().paused, "nobody is paused by the flood");
        assert_eq!(t.inserted_by.get("honest").map(|v| v.0), Some(honest), "status counts each id's inserts");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Episodes from several actors and envs interleave in the learner's
    /// buffer; the return-prioritised sampler still gives each transition
    /// its own episode's return: at a terminated or truncated step, or, when
    /// that step was lost (or went unstable), at the stream's next first step.
    #[test]
    fn episodes_of_interleaved_actor_streams_get_their_own_returns() {
        use crate::replay::{ReturnPriority, Sampler};
        let dir = std::env::temp_dir().join(format!("maxent-rp-streams-{}", std::process::id()));
        let (mut t, _w) = trainer(&dir);
        let spec = t.p.spec.clone();
        t.p.replay = ReplayBuffer::new(100, spec.obs_dim, spec.act_dim).unwrap().with_sampler(Sampler::ReturnPrioritized(ReturnPriority::default()));
        // (actor, env, step in episode, reward, terminated, truncated)
        let batch = |actor: &str, rows: &[(u16, u32, f32, bool, bool)]| {
            let n = rows.len();
            let mut b = TransitionBatch::empty(actor.into(), 1);
            b.obs = vec![0.1; n * spec.obs_dim];
            b.next_obs = vec![0.1; n * spec.obs_dim];
            b.actions = vec![0.0; n * spec.act_dim];
            for &(env, step, r, term, trunc) in rows {
                b.env_index.push(env);
                b.episode_step.push(step);
                b.rewards.push(r);
                b.terminated.push(term);
                b.truncated.push(trunc);
            }
            b
        };
        // Actor a: one env, an episode of 3 steps that terminates (return 6).
        // Actor b: two envs; env 0 runs 2 steps then its end is lost; env 1 is
        // truncated after 2 steps (return 30).
        t.insert((batch("a", &[(0, 0, 1.0, false, false), (0, 1, 2.0, false, false)]), 0));
        t.insert((batch("b", &[(0, 0, 100.0, false, false), (1, 0, 10.0, false, false), (0, 1, 100.0, false, false), (1, 1, 20.0, false, true)]), 0));
        t.insert((batch("a", &[(0, 2, 3.0, true, false)]), 0));
        let returns = |t: &Trainer| t.p.replay.return_state().unwrap().0.to_vec();
        let r = returns(&t);
        // Insertion order: a0 a1 b00 b10 b01 b11 a2.
        assert_eq!([r[0], r[1], r[6]], [6.0, 6.0, 6.0], "{r:?}");
        assert_eq!([r[3], r[5]], [30.0, 30.0]);
        assert!(r[2].is_nan() && r[4].is_nan(), "b's env 0 is still running");
        // b's env 0 starts a new episode: the old one ends with what arrived (200).
        t.insert((batch("b", &[(0, 0, 5.0, false, false)]), 0));
        let r = returns(&t);
        assert_eq!([r[2], r[4]], [200.0, 200.0]);
        assert!(r[7].is_nan());
        // A new incarnation of actor a is another stream.
        let mut b2 = batch("a", &[(0, 1, 7.0, true, false)]);
        b2.incarnation = 99;
        t.insert((b2, 0));
        assert_eq!(returns(&t)[8], 7.0);
        assert_eq!(t.p.replay.return_state().unwrap().1.open.len(), 1, "only b's env 0 runs");
        // A lost batch that held an episode's end and the next one's first
        // steps: the step numbers jump, so the two episodes are not merged.
        t.insert((batch("b", &[(0, 1, 5.0, false, false)]), 0)); // insertion 9: b's env 0 episode now 10
        t.insert((batch("b", &[(0, 7, 1.0, false, false), (0, 8, 1.0, true, false)]), 0)); // 10, 11
        let r = returns(&t);
        assert_eq!([r[7], r[9]], [10.0, 10.0], "the episode whose end was lost: what arrived of it");
        assert_eq!([r[10], r[11]], [2.0, 2.0], "the next one, from where it was picked up");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_non_finite_loss_rolls_the_agent_back_and_is_counted() {
        let dir = std::env::temp_dir().join(format!("maxent-guard-{}", std::process::id()));
        let (mut t, _w) = trainer(&dir);
        let good = t.p.agent.variables();
        poison(&mut t.p.agent);
        t.metrics.qf1_loss = f32::INFINITY;
        t.guard();
        assert!(t.p.agent.all_finite());
        assert_eq!(t.p.agent.variables(), good, "back to the last finite variables");
        assert_eq!(t.p.stats.non_finite_updates.load(Ordering::Relaxed), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn non_finite_weights_are_never_published_or_saved() {
        let dir = std::env::temp_dir().join(format!("maxent-guard-pub-{}", std::process::id()));
        let (mut t, w) = trainer(&dir);
        poison(&mut t.p.agent);
        // The last finite weights are published.
        assert!(maxent_proto::policy::PolicyNet::from_safetensors(&published_policy(&mut t, &w)).is_ok(), "finite weights");
        poison(&mut t.p.agent);
        t.save();
        assert!(t.checkpoints == 1 && !t.checkpoint_pending);
        assert!(checkpoint::load(&dir, None, &mut t.p.agent.clone(), None).is_ok(), "the saved checkpoint is finite");
        assert!(t.p.stats.non_finite_updates.load(Ordering::Relaxed) >= 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}