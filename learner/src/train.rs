//! Single-process training (`learner train`): an in-process actor on the
//! `actor` crate's envs, the replay buffer, one update per env step after
//! `start_steps` of uniform-random actions, periodic deterministic
//! evaluation, a progress line, a metrics CSV, checkpoints and resume.
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use maxent_env::{Env, EnvOptions, ModelSource};
use maxent_proto::EnvSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::agent::{Agent, Algo};
use crate::checkpoint::{self, CheckpointMeta};
use crate::engine::Metrics;
use crate::nn::{Cache, Threads};
use crate::nn::policy::Sample;
use crate::replay::{Batch, ReplayBuffer};

/// Configuration of `learner train` (CleanRL-style: one documented struct).
#[derive(Debug, Clone)]
pub struct TrainConfig {
    /// Gymnasium id, e.g. `Hopper-v5`.
    pub env: String,
    /// Model XML (default: gymnasium's).
    pub model: ModelSource,
    /// Algorithm and its hyperparameters.
    pub algo: Algo,
    /// Environment steps to train for (total, including any resumed ones).
    pub total_steps: u64,
    /// Seed of every random source of the run.
    pub seed: u64,
    /// Env steps of uniform-random actions before learning starts.
    pub start_steps: u64,
    /// Minibatch size, transitions.
    pub batch_size: usize,
    /// Gradient updates per env step from `start_steps` on (fractional:
    /// `floor((steps since start_steps) x this)` updates in all).
    pub updates_per_step: f64,
    /// n-step returns ([`crate::nstep`]; 1: one-step targets).
    pub n_step: usize,
    /// Envs stepped together, one tick (vector step) at a time. 1: the
    /// single-env loop of every earlier run. K ≥ 2: the envs act as the
    /// actors of a lockstep run do ([`maxent_env::lockstep`]), so K = N x E
    /// equals `learner --lockstep` with N actors of E envs, bit for bit.
    pub envs: usize,
    /// With `envs` ≥ 2: the envs act with a copy of the policy taken every
    /// this many ticks (the lockstep learner's weight-sync period).
    pub sync_ticks: u64,
    /// Normalise observations ([`crate::obs_norm`]), clipping normalised values to this; `None`: raw.
    pub normalize_obs: Option<f32>,
    /// Replay capacity, transitions.
    pub buffer_size: usize,
    /// How minibatches are drawn from the buffer (uniform, or by episode return).
    pub sampler: crate::replay::Sampler,
    /// Evaluate every this many env steps (0: only at the end).
    pub eval_every: u64,
    /// Deterministic episodes per evaluation.
    pub eval_episodes: u32,
    /// Print progress and write a metrics row every this many env steps.
    pub log_every: u64,
    /// Directory for metrics.csv, checkpoints and the exported policy.
    pub out_dir: PathBuf,
    /// Checkpoint every this many env steps (0: only at the end).
    pub checkpoint_every: u64,
    /// Include the replay buffer in checkpoints (exact resume; large).
    pub checkpoint_buffer: bool,
    /// Resume from the checkpoint in this directory.
    pub resume: Option<PathBuf>,
    /// How the update computes: engine, device, matmuls, subnormals, threads.
    pub compute: crate::engine::Compute,
    /// Print the progress line to stdout.
    pub verbose: bool,
    /// The flags this config was made from (`learner train`'s, every one
    /// resolved, as JSON), recorded in meta.json so `learner rerun` can
    /// repeat the run from it alone.
    pub recorded_args: Option<Box<serde_json::value::RawValue>>,
}

impl TrainConfig {
    /// Defaults for `env` and `algo` (SB3/CleanRL MuJoCo settings).
    pub fn new(env: &str, algo: Algo) -> TrainConfig {
        TrainConfig {
            env: env.to_string(),
            model: ModelSource::Gymnasium,
            algo,
            total_steps: 1_000_000,
            seed: 1,
            start_steps: 10_000,
            batch_size: 256,
            updates_per_step: 1.0,
            n_step: 1,
            envs: 1,
            sync_ticks: 1,
            normalize_obs: None,
            buffer_size: 1_000_000,
            sampler: crate::replay::Sampler::Uniform,
            eval_every: 10_000,
            eval_episodes: 5,
            log_every: 1_000,
            out_dir: PathBuf::from("runs/train"),
            checkpoint_every: 0,
            checkpoint_buffer: false,
            resume: None,
            compute: crate::engine::Compute::default(),
            verbose: true,
            recorded_args: None,
        }
    }
}

/// One evaluation: mean deterministic return at an env step.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalPoint {
    pub step: u64,
    pub mean_return: f64,
}

/// Scales a policy action in [-1, 1] to the env's bounds (f32, as gymnasium's Box).
pub fn scale_action(a: &[f32], spec: &EnvSpec, out: &mut Vec<f32>) {
    out.clear();
    for ((&x, &lo), &hi) in a.iter().zip(&spec.act_low).zip(&spec.act_high) {
        out.push(lo + (x + 1.0) * 0.5 * (hi - lo));
    }
}

/// Runs deterministic episodes of `agent`'s policy; returns the mean return.
pub fn evaluate(agent: &Agent, env: &mut Env, episodes: u32, seed: u64) -> f64 {
    let spec = env.spec().clone();
    let Ok((policy, params)) = agent.policy() else { return f64::NAN };
    let mut cache = Cache::default();
    let mut scaled = Vec::new();
    let mut total = 0.0;
    for ep in 0..episodes {
        let mut obs: Vec<f32> = env.reset(Some(seed.wrapping_add(ep as u64))).iter().map(|&x| x as f32).collect();
        loop {
            let a = policy.mean_action(&params, &agent.policy_input(&obs), 1, &mut cache);
            scale_action(&a, &spec, &mut scaled);
            let s = match env.step(&scaled) {
                Ok(s) => s,
                Err(_) => break,
            };
            total += s.reward;
            if s.terminated || s.truncated {
                break;
            }
            obs.clear();
            obs.extend(env.obs().iter().map(|&x| x as f32));
        }
    }
    total / episodes.max(1) as f64
}

/// The training loop's state (Acme's learner seams: `step`, `run`, variables in `agent`).
pub struct Trainer {
    pub cfg: TrainConfig,
    pub spec: EnvSpec,
    pub agent: Agent,
    pub replay: ReplayBuffer,
    env: Env,
    eval_env: Env,
    obs: Vec<f32>,
    episode_return: f64,
    episode_length: u32,
    /// Env steps taken (the CSV's `global_step`).
    pub global_step: u64,
    /// Gradient updates done.
    pub updates: u64,
    actor_rng: ChaCha8Rng,
    replay_rng: ChaCha8Rng,
    batch: Batch,
    sample: Sample,
    pub evals: Vec<EvalPoint>,
    recent_returns: Vec<f64>,
    /// On-policy learners (REINFORCE): the running episode (obs, u, rewards)
    /// and the finished episodes of the current policy.
    episode: (Vec<f32>, Vec<f32>, Vec<f32>),
    episodes: crate::candle::reinforce::Episodes,
    pub last_metrics: Metrics,
    csv: Option<std::fs::File>,
    /// `timing.csv`: SPS, updates/s, wall-clock.
    timing: Option<std::fs::File>,
    /// Wall-clock seconds of the segments before this start (from the checkpoint).
    wall_before: f64,
    /// TensorBoard event file beside metrics.csv, the same rows.
    tb: crate::tensorboard::EventWriter,
    tb_failed: bool,
    /// The progress bar, when stdout is a terminal (else the progress lines are printed).
    bar: Option<indicatif::ProgressBar>,
    started: Instant,
    steps_at_start: u64,
    updates_at_start: u64,
    unstable: u64,
    /// `envs` ≥ 2: the envs and how they act.
    many: Option<ManyEnvs>,
}

/// `learner train --envs K` (K ≥ 2): the envs, their action RNGs and each
/// one's step in its episode, the policy copy they act with, the tick's batch.
struct ManyEnvs {
    venv: maxent_env::VecEnv,
    group: maxent_env::lockstep::EnvGroup,
    episode_step: Vec<u32>,
    obs: Vec<f32>,
    policy: Option<maxent_proto::policy::PolicyNet>,
    /// The copy's policy file (a checkpoint between two sync ticks keeps it).
    policy_bytes: Option<Vec<u8>>,
    batch: maxent_proto::msg::TransitionBatch,
}

/// Updates due after `global_step` env steps: `floor((global_step -
/// start_steps + 1) x updates_per_step)` (one per step from `start_steps`
/// on at the default 1). `learner train` and the lockstep learner keep this
/// schedule, at most `ceil(updates_per_step x envs)` updates a tick.
pub fn updates_due(global_step: u64, start_steps: u64, updates_per_step: f64) -> u64 {
    let steps = (global_step + 1).saturating_sub(start_steps);
    if updates_per_step == 1.0 {
        return steps;
    }
    (steps as f64 * updates_per_step).floor() as u64
}

/// Whether a multiple of `every` lies in `(before, now]` (0: never).
fn crossed(before: u64, now: u64, every: u64) -> bool {
    every > 0 && now / every > before / every
}

use crate::run_files::{self, Row, METRICS_HEADER, TIMING_HEADER};

/// The run's files in `cfg.out_dir`: `metrics.csv` and `timing.csv` (cut
/// back to `global_step` on a resume) and a provenance line; whether they are new.
fn open_run_files(cfg: &TrainConfig, global_step: u64) -> anyhow::Result<(std::fs::File, std::fs::File, bool)> {
    std::fs::create_dir_all(&cfg.out_dir)?;
    let resume_at = cfg.resume.is_some().then_some(global_step);
    if resume_at.is_some() {
        run_files::migrate_v1(&cfg.out_dir)?;
    }
    let csv = run_files::open_csv(&cfg.out_dir, "metrics.csv", METRICS_HEADER, resume_at)?;
    let timing = run_files::open_csv(&cfg.out_dir, "timing.csv", TIMING_HEADER, resume_at)?;
    let new_file = resume_at.is_none();
    run_files::append_provenance(
        &cfg.out_dir,
        &serde_json::json!({
            "time": crate::provenance::utc_now(),
            "event": if new_file { "start" } else { "resume" },
            "global_step": global_step,
            "build": crate::provenance::build(),
            "cpu": crate::provenance::cpu(),
            "resolved": cfg.compute.resolved(),
            "args": cfg.recorded_args,
        }),
    )?;
    Ok((csv, timing, new_file))
}

impl Trainer {
    /// Builds the envs, the agent and the buffer (and loads `cfg.resume`).
    pub fn new(cfg: TrainConfig) -> anyhow::Result<Trainer> {
        anyhow::ensure!((1..=4096).contains(&cfg.envs), "--envs must be in 1..=4096 (got {})", cfg.envs);
        anyhow::ensure!((1..=1_000_000).contains(&cfg.sync_ticks), "--sync-ticks must be in 1..=1000000 (got {})", cfg.sync_ticks);
        if cfg.envs > 1 {
            anyhow::ensure!(!cfg.algo.on_policy(), "--envs: REINFORCE learns from one env's whole episodes");
            anyhow::ensure!(!matches!(cfg.sampler, crate::replay::Sampler::ReturnPrioritized(_)), "--envs with return-prioritised replay: not supported (it ranks one stream's episodes)");
        }
        let opts = EnvOptions { id: cfg.env.clone(), model: cfg.model.clone() };
        let mut env = Env::make_with(&opts)?;
        let eval_env = Env::make_with(&opts)?;
        let spec = env.spec().clone();
        let mut agent = Agent::for_compute(&cfg.compute, &cfg.algo, spec.obs_dim, spec.act_dim, cfg.seed)?;
        if let Some(clip) = cfg.normalize_obs {
            anyhow::ensure!(!cfg.algo.on_policy(), "--normalize-obs: REINFORCE keeps no replay to take the statistics from");
            agent.normalize_obs(spec.obs_dim, clip);
        }
        if let crate::replay::Sampler::ReturnPrioritized(p) = &cfg.sampler {
            p.check(cfg.batch_size)?;
        }
        // An on-policy learner keeps no replay (a one-slot buffer stands in).
        let capacity = if cfg.algo.on_policy() { 1 } else { cfg.buffer_size };
        let mut replay = ReplayBuffer::new(capacity, spec.obs_dim, spec.act_dim)?.with_sampler(cfg.sampler).with_n_step(cfg.n_step, cfg.algo.gamma())?;
        let mut actor_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xac70_5eed);
        let mut replay_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7e91_a75e);
        let (mut global_step, mut updates, mut wall_before) = (0, 0, 0.0);
        let mut running: Option<RunningEpisode> = None;
        let mut many_state: Option<(maxent_env::lockstep::GroupState, Option<Vec<u8>>, Vec<f64>)> = None;
        if let Some(dir) = &cfg.resume {
            let asked = checkpoint::RunIdentity::new(&spec.id, &cfg.algo);
            let meta = checkpoint::load(dir, Some(&asked), &mut agent, Some(&mut replay))?;
            let get = |k: &str| meta.entries.get(k).cloned().ok_or_else(|| anyhow::anyhow!("checkpoint lacks {k}"));
            let envs = meta.entries.get("train.envs").map(String::as_str).unwrap_or("1");
            anyhow::ensure!(envs == cfg.envs.to_string(), "{}: a run of {envs} envs: resume it with --envs {envs} (not {})", dir.display(), cfg.envs);
            if cfg.envs > 1 {
                let state = get("train.many")?;
                let state: maxent_env::lockstep::GroupState = serde_json::from_str(&state).map_err(|e| anyhow::anyhow!("checkpoint's train.many: {e}"))?;
                let copy = meta.entries.get("train.policy_copy").map(hex::decode).transpose().map_err(|e| anyhow::anyhow!("checkpoint's train.policy_copy is not hex: {e}"))?;
                let recent: Vec<f64> = meta.entries.get("train.recent_returns").map(|t| serde_json::from_str::<Vec<u64>>(t)).transpose()?.unwrap_or_default().into_iter().map(f64::from_bits).collect();
                many_state = Some((state, copy, recent));
            }
            // Counters checked like wire data (a poisoned u64::MAX would overflow the run's arithmetic).
            global_step = checkpoint::counter(&meta, "global_step").map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            updates = checkpoint::counter(&meta, "updates").map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            actor_rng = checkpoint::rng_from_state(&get("rng.actor")?)?;
            replay_rng = checkpoint::rng_from_state(&get("rng.replay")?)?;
            wall_before = meta.entries.get("wall_s").and_then(|w| w.parse::<f64>().ok()).filter(|w| w.is_finite()).unwrap_or(0.0);
            running = RunningEpisode::from_meta(&meta, &mut env, spec.obs_dim)?;
            if running.is_none() && cfg.envs == 1 {
                // An older checkpoint (or REINFORCE's): the env restarts below,
                // the episode that was running is over.
                replay.abandon_episode();
            }
            tracing::info!(dir = %dir.display(), global_step, updates, buffer = replay.len(), "resumed");
        }
        let (csv, timing, new_file) = open_run_files(&cfg, global_step)?;
        let running = match running {
            Some(r) => r,
            None => RunningEpisode { obs: env.reset(Some(cfg.seed.wrapping_add(global_step))).iter().map(|&x| x as f32).collect(), ..Default::default() },
        };
        let mut recent_many = Vec::new();
        let many = match cfg.envs {
            1 => None,
            k => {
                let mut m = ManyEnvs {
                    venv: maxent_env::VecEnv::new(&cfg.env, &cfg.model, k, 1, cfg.seed)?,
                    group: maxent_env::lockstep::EnvGroup::new(cfg.seed, 0, k, k as u64),
                    episode_step: vec![0; k],
                    obs: Vec::new(),
                    policy: None,
                    policy_bytes: None,
                    batch: maxent_proto::msg::TransitionBatch::empty(String::new(), 0),
                };
                if let Some((state, copy, recent)) = many_state {
                    // Where the envs, their RNGs and the policy copy stood at the checkpoint.
                    let tick = state.restore(&mut m.group, &mut m.venv, &mut m.episode_step).map_err(|e| anyhow::anyhow!("checkpoint's train.many: {e}"))?;
                    anyhow::ensure!(tick * k as u64 == global_step, "checkpoint's train.many is of tick {tick}, the run is at env step {global_step}");
                    if let Some(bytes) = copy {
                        m.policy = Some(maxent_proto::policy::PolicyNet::for_env(&bytes, &spec)?);
                        m.policy_bytes = Some(bytes);
                    }
                    recent_many = recent;
                }
                m.obs = m.venv.obs().iter().map(|&x| x as f32).collect();
                Some(m)
            }
        };
        Ok(Trainer {
            many,
            spec,
            agent,
            replay,
            env,
            eval_env,
            obs: running.obs,
            episode_return: running.episode_return,
            episode_length: running.episode_length,
            global_step,
            updates,
            actor_rng,
            replay_rng,
            batch: Batch::default(),
            sample: Sample::default(),
            evals: Vec::new(),
            recent_returns: if cfg.envs > 1 { recent_many } else { running.recent_returns },
            episode: Default::default(),
            episodes: Default::default(),
            last_metrics: Metrics::default(),
            csv: Some(csv),
            timing: Some(timing),
            wall_before,
            tb: if new_file { crate::tensorboard::EventWriter::fresh(&cfg.out_dir) } else { crate::tensorboard::EventWriter::new(&cfg.out_dir) },
            tb_failed: false,
            bar: None,
            started: Instant::now(),
            steps_at_start: global_step,
            updates_at_start: updates,
            unstable: 0,
            cfg,
        })
    }

    /// The policy's action for the current observation (uniform-random before `start_steps`), in [-1, 1].
    fn select_action(&mut self) -> Vec<f32> {
        let ad = self.spec.act_dim;
        // On-policy learners act with their policy from the first step.
        if self.global_step < self.cfg.start_steps && !self.cfg.algo.on_policy() {
            return (0..ad).map(|_| self.actor_rng.random_range(-1.0f32..=1.0)).collect();
        }
        let Ok((policy, params)) = self.agent.policy() else { return vec![0.0; ad] };
        let eps = policy.noise(1, &mut self.actor_rng);
        policy.sample(&params, &self.agent.policy_input(&self.obs), 1, &eps, &mut self.sample, Threads::One);
        self.sample.a.clone()
    }

    /// One env step, its transition into the buffer, and one update once learning has started.
    pub fn step(&mut self) -> anyhow::Result<()> {
        if self.many.is_some() {
            return self.step_many();
        }
        let a = self.select_action();
        let mut scaled = Vec::with_capacity(a.len());
        scale_action(&a, &self.spec, &mut scaled);
        let s = self.env.step(&scaled)?;
        let next_obs: Vec<f32> = self.env.obs().iter().map(|&x| x as f32).collect();
        self.global_step += 1;
        self.episode_return += s.reward;
        self.episode_length += 1;
        let on_policy = self.cfg.algo.on_policy();
        if s.unstable {
            // MuJoCo reset the state: this transition is not physics; drop it
            // (and no n-step window spans the reset).
            self.unstable += 1;
            self.replay.flush_window(0);
        } else if on_policy {
            self.episode.0.extend_from_slice(&self.obs);
            self.episode.1.extend_from_slice(&self.sample.u);
            self.episode.2.push(s.reward as f32);
        } else {
            self.replay.push(&self.obs, &a, s.reward as f32, &next_obs, s.terminated)?;
            self.agent.observe_inserted(&self.obs);
        }
        if s.terminated || s.truncated {
            if s.unstable {
                // The last reward is MuJoCo's reset, not the task's: rank the
                // episode by the rewards it stored.
                self.replay.end_stream(0);
            } else {
                self.replay.end_episode(self.episode_return);
            }
            if on_policy && !self.episode.2.is_empty() {
                let gamma = match &self.cfg.algo {
                    crate::agent::Algo::Reinforce(c) => c.gamma,
                    _ => unreachable!("on_policy is REINFORCE"),
                };
                let (obs, u, rewards) = &self.episode;
                self.episodes.push_episode(obs, u, rewards, gamma);
                self.episode.0.clear();
                self.episode.1.clear();
                self.episode.2.clear();
            }
            self.recent_returns.push(self.episode_return);
            let mut row = Row::new(METRICS_HEADER, self.global_step);
            row.set("charts/episodic_return", self.episode_return).set("charts/episodic_length", f64::from(self.episode_length));
            self.write_row(METRICS_HEADER, &row.line(), false)?;
            self.episode_return = 0.0;
            self.episode_length = 0;
            self.obs = self.env.reset(None).iter().map(|&x| x as f32).collect();
        } else {
            self.obs = next_obs;
        }
        if let crate::agent::Algo::Reinforce(c) = &self.cfg.algo {
            // One gradient step per `episode_steps` of whole episodes, then
            // they are spent: the policy they came from has moved.
            if self.episodes.len() >= c.episode_steps {
                self.agent.set_progress(self.global_step as f32 / self.cfg.total_steps.max(1) as f32);
                self.last_metrics = self.agent.update_episodes(&self.episodes)?;
                self.updates += 1;
                self.episodes.clear();
            }
        } else if self.global_step >= self.cfg.start_steps && !self.replay.is_empty() {
            let progress = self.global_step as f32 / self.cfg.total_steps.max(1) as f32;
            self.agent.set_progress(progress);
            // At most ceil(updates_per_step) a step: a resume with other
            // counters never turns into a burst of catch-up updates.
            let due = self.updates_due().min(self.updates + self.cfg.updates_per_step.ceil() as u64);
            for _ in self.updates..due {
                self.replay.sample_into(self.cfg.batch_size, &mut self.replay_rng, &mut self.batch);
                self.last_metrics = self.agent.update(&self.batch)?;
                self.updates += 1;
            }
        }
        Ok(())
    }

    /// Updates due by now ([`updates_due`]).
    fn updates_due(&self) -> u64 {
        updates_due(self.global_step, self.cfg.start_steps, self.cfg.updates_per_step)
    }

    /// One tick of `--envs K`: each env acts as a lockstep actor's does
    /// ([`maxent_env::lockstep::EnvGroup::act`], with the policy copy of
    /// the last multiple of `sync_ticks`), the tick's transitions go in env
    /// by env (stream = env index), then the updates due.
    fn step_many(&mut self) -> anyhow::Result<()> {
        let Some(m) = self.many.as_mut() else { return Ok(()) };
        let k = m.venv.len() as u64;
        let tick = self.global_step / k;
        let sync = self.cfg.sync_ticks.max(1);
        if tick % sync == 0 {
            // The copy the lockstep learner would broadcast now (f32, the same bytes).
            (m.policy, m.policy_bytes) = (None, None);
            if m.group.needs_policy(tick + sync - 1, self.cfg.start_steps) {
                let bytes = checkpoint::policy_to_bytes_as(&self.agent, &self.spec.id, &self.spec.act_low, &self.spec.act_high, checkpoint::WireDtype::F32)?;
                m.policy = Some(maxent_proto::policy::PolicyNet::for_env(&bytes, &self.spec)?);
                m.policy_bytes = Some(bytes);
            }
        }
        let acts = m.group.act(tick, self.cfg.start_steps, m.policy.as_ref(), &self.spec, &m.obs);
        let step = m.venv.step(&acts.scaled)?;
        m.batch = maxent_proto::msg::TransitionBatch::empty(String::new(), 0);
        maxent_env::lockstep::record_step(&m.obs, &acts.unit, &step, &mut m.episode_step, &self.spec, &mut m.batch);
        self.unstable += step.steps.iter().filter(|s| s.unstable).count() as u64;
        self.replay.push_batch(&m.batch, u64::from);
        self.agent.observe_inserted(&m.batch.obs);
        m.obs.clear();
        m.obs.extend(step.obs.iter().map(|&x| x as f32));
        self.global_step += k;
        for &(_, ret, len) in &step.episodes {
            self.recent_returns.push(ret);
            let mut row = Row::new(METRICS_HEADER, self.global_step);
            row.set("charts/episodic_return", ret).set("charts/episodic_length", f64::from(len));
            self.write_row(METRICS_HEADER, &row.line(), false)?;
        }
        if self.global_step >= self.cfg.start_steps && !self.replay.is_empty() {
            self.agent.set_progress(self.global_step as f32 / self.cfg.total_steps.max(1) as f32);
            let due = self.updates_due().min(self.updates + (self.cfg.updates_per_step * k as f64).ceil() as u64);
            for _ in self.updates..due {
                self.replay.sample_into(self.cfg.batch_size, &mut self.replay_rng, &mut self.batch);
                self.last_metrics = self.agent.update(&self.batch)?;
                self.updates += 1;
            }
        }
        Ok(())
    }

    /// Saves a checkpoint (and the exported policy) into `out_dir`.
    pub fn checkpoint(&self) -> anyhow::Result<()> {
        let mut meta = CheckpointMeta::default();
        let e = &mut meta.entries;
        e.insert("global_step".into(), self.global_step.to_string());
        e.insert("updates".into(), self.updates.to_string());
        e.insert("rng.actor".into(), checkpoint::rng_state(&self.actor_rng));
        e.insert("rng.replay".into(), checkpoint::rng_state(&self.replay_rng));
        e.insert("env_id".into(), self.spec.id.clone());
        e.insert("algo".into(), serde_json::to_string(&self.cfg.algo)?);
        e.insert("seed".into(), self.cfg.seed.to_string());
        e.insert("wall_s".into(), format!("{:.1}", self.wall_s()));
        e.insert("provenance.build".into(), serde_json::to_string(&crate::provenance::build())?);
        e.insert("provenance.cpu".into(), serde_json::to_string(&crate::provenance::cpu())?);
        e.insert("provenance.resolved".into(), self.cfg.compute.resolved().to_string());
        if let Some(args) = &self.cfg.recorded_args {
            e.insert("train.args".into(), args.get().to_string());
        }
        e.insert("train.envs".into(), self.cfg.envs.to_string());
        if let Some(m) = &self.many {
            // Where the K envs stand, so a resume goes on exactly (and the
            // policy copy, between two sync ticks).
            let k = m.venv.len() as u64;
            let state = maxent_env::lockstep::GroupState::take(self.global_step / k, &m.group, &m.venv, &m.episode_step);
            e.insert("train.many".into(), serde_json::to_string(&state)?);
            if (self.global_step / k) % self.cfg.sync_ticks.max(1) != 0 {
                if let Some(b) = &m.policy_bytes {
                    e.insert("train.policy_copy".into(), hex::encode(b));
                }
            }
            let keep = self.recent_returns.len().saturating_sub(10);
            e.insert("train.recent_returns".into(), serde_json::to_string(&self.recent_returns[keep..].iter().map(|r| r.to_bits()).collect::<Vec<u64>>())?);
        }
        if !self.cfg.algo.on_policy() && self.many.is_none() {
            // Where the env and its episode stand, so a resume goes on exactly.
            let r = RunningEpisode { obs: self.obs.clone(), episode_return: self.episode_return, episode_length: self.episode_length, recent_returns: self.recent_returns.clone() };
            r.to_meta(&mut meta, &self.env)?;
        }
        let replay = self.cfg.checkpoint_buffer.then_some(&self.replay);
        checkpoint::save(&self.cfg.out_dir, &self.agent, replay, &meta)?;
        checkpoint::export_policy(&self.cfg.out_dir.join("policy.safetensors"), &self.agent, &self.spec.id, &self.spec.act_low, &self.spec.act_high)?;
        Ok(())
    }

    fn eval(&mut self) -> f64 {
        let r = evaluate(&self.agent, &mut self.eval_env, self.cfg.eval_episodes, self.cfg.seed.wrapping_add(1_000_000));
        self.evals.push(EvalPoint { step: self.global_step, mean_return: r });
        r
    }

    fn log(&mut self, eval: Option<f64>) -> anyhow::Result<()> {
        let secs = self.started.elapsed().as_secs_f64().max(1e-9);
        let sps = (self.global_step - self.steps_at_start) as f64 / secs;
        let ups = (self.updates - self.updates_at_start) as f64 / secs;
        let recent: Vec<f64> = self.recent_returns.iter().rev().take(10).copied().collect();
        let ret = if recent.is_empty() { f64::NAN } else { recent.iter().sum::<f64>() / recent.len() as f64 };
        let m = &self.last_metrics;
        if self.cfg.verbose {
            let line = format!(
                "step {:>8}/{} | SPS {:>6.0} | updates/s {:>6.0} | return {:>9.2} | eval {} | {} | actor_loss {:.4}{}",
                self.global_step,
                self.cfg.total_steps,
                sps,
                ups,
                ret,
                eval.map(|e| format!("{e:.2}")).unwrap_or_else(|| "-".into()),
                // REINFORCE has no critic or temperature: its baseline's loss instead.
                if self.cfg.algo.on_policy() { format!("vf_loss {:.4}", m.vf_loss) } else { format!("qf1_loss {:.4}", m.qf1_loss) },
                m.actor_loss,
                if self.cfg.algo.on_policy() { String::new() } else { format!(" | alpha {:.4}", m.alpha) }
            );
            match &self.bar {
                // On a terminal: the bar carries the numbers; evaluations also stay on screen above it.
                Some(bar) => {
                    bar.set_position(self.global_step);
                    bar.set_message(format!("SPS {sps:.0} | updates/s {ups:.0} | return {ret:.1} | eval {}", self.evals.last().map(|e| format!("{:.1}", e.mean_return)).unwrap_or_else(|| "-".into())));
                    if eval.is_some() {
                        bar.println(line);
                    }
                }
                None => println!("{line}"),
            }
        }
        let mut row = Row::new(METRICS_HEADER, self.global_step);
        row.set("charts/episodic_return_mean", ret).set("charts/eval_return", eval.unwrap_or(f64::NAN));
        for (name, v) in m.named() {
            row.set_f32(name, v);
        }
        row.set("charts/prioritized_share", self.replay.prioritized_share().unwrap_or(f64::NAN));
        self.write_row(METRICS_HEADER, &row.line(), false)?;
        let mut t = Row::new(TIMING_HEADER, self.global_step);
        t.set("charts/SPS", (sps * 10.0).round() / 10.0).set("charts/updates_per_s", (ups * 10.0).round() / 10.0).set("time/wall_s", (self.wall_s() * 10.0).round() / 10.0);
        self.write_row(TIMING_HEADER, &t.line(), true)
    }

    /// Wall-clock seconds of the whole run: the segments before this start and this one.
    pub fn wall_s(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    /// Appends a row to metrics.csv (or timing.csv) and the TensorBoard event file.
    fn write_row(&mut self, header: &str, line: &str, timing: bool) -> anyhow::Result<()> {
        if let Some(f) = if timing { self.timing.as_mut() } else { self.csv.as_mut() } {
            writeln!(f, "{line}")?;
        }
        if let Err(e) = self.tb.csv_row(header, line) {
            if !std::mem::replace(&mut self.tb_failed, true) {
                tracing::warn!("writing the TensorBoard event file in {} failed: {e} (metrics.csv goes on)", self.cfg.out_dir.display());
            }
        }
        Ok(())
    }

    /// Runs until `total_steps` or until `shutdown` is set; checkpoints at the end.
    pub fn run(&mut self, shutdown: &AtomicBool) -> anyhow::Result<Vec<EvalPoint>> {
        use std::io::IsTerminal;
        // This thread runs the updates: its subnormal mode, restored on return.
        let _fp = crate::fpu::scoped(self.cfg.compute.denormals);
        if self.cfg.verbose && std::io::stdout().is_terminal() {
            self.bar = Some(progress_bar(self.cfg.total_steps, self.global_step));
        }
        while self.global_step < self.cfg.total_steps && !shutdown.load(Ordering::Relaxed) {
            let before = self.global_step;
            self.step()?;
            let st = self.global_step;
            if let (Some(bar), true) = (&self.bar, crossed(before, st, 100)) {
                bar.set_position(st);
            }
            // With K envs a tick moves K steps: what falls due within it is done after it.
            let eval = if crossed(before, st, self.cfg.eval_every) { Some(self.eval()) } else { None };
            if crossed(before, st, self.cfg.log_every) || eval.is_some() {
                self.log(eval)?;
            }
            if crossed(before, st, self.cfg.checkpoint_every) {
                self.checkpoint()?;
            }
        }
        // A finished run ends on an evaluation; a stopped one (it resumes
        // later) does not, so that its curve is the uninterrupted run's.
        let finished = self.global_step >= self.cfg.total_steps;
        if finished && self.evals.last().map(|e| e.step) != Some(self.global_step) {
            let e = self.eval();
            self.log(Some(e))?;
        }
        if self.unstable > 0 {
            tracing::warn!(count = self.unstable, "transitions dropped because MuJoCo went unstable");
        }
        self.checkpoint()?;
        if let Some(bar) = self.bar.take() {
            bar.finish();
        }
        Ok(self.evals.clone())
    }
}

/// The running episode, saved with a checkpoint so a resume continues it
/// (`train.env_state`: the env's [`maxent_env::EnvState`];
/// `train.episode`: the observation, return and length so far and the last
/// 10 returns, floats as bits). Without a replay buffer in the checkpoint
/// the resume is not exact anyway, but the episode still goes on.
#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
struct RunningEpisode {
    #[serde(with = "f32_bits")]
    obs: Vec<f32>,
    #[serde(with = "f64_bit")]
    episode_return: f64,
    episode_length: u32,
    #[serde(with = "f64_bits")]
    recent_returns: Vec<f64>,
}

impl RunningEpisode {
    fn to_meta(mut self, meta: &mut CheckpointMeta, env: &Env) -> anyhow::Result<()> {
        let keep = self.recent_returns.len().saturating_sub(10);
        self.recent_returns.drain(..keep);
        meta.entries.insert("train.env_state".into(), serde_json::to_string(&env.state())?);
        meta.entries.insert("train.episode".into(), serde_json::to_string(&self)?);
        Ok(())
    }

    /// The saved episode, restored into `env`; None for a checkpoint without one.
    fn from_meta(meta: &CheckpointMeta, env: &mut Env, obs_dim: usize) -> anyhow::Result<Option<RunningEpisode>> {
        let (Some(state), Some(episode)) = (meta.entries.get("train.env_state"), meta.entries.get("train.episode")) else { return Ok(None) };
        let state: maxent_env::EnvState = serde_json::from_str(state).map_err(|e| anyhow::anyhow!("checkpoint's train.env_state: {e}"))?;
        let episode: RunningEpisode = serde_json::from_str(episode).map_err(|e| anyhow::anyhow!("checkpoint's train.episode: {e}"))?;
        anyhow::ensure!(episode.obs.len() == obs_dim && episode.obs.iter().all(|x| x.is_finite()), "checkpoint's train.episode: an observation of {} finite values is needed", obs_dim);
        env.restore(&state).map_err(|e| anyhow::anyhow!("checkpoint's env state: {e}"))?;
        Ok(Some(episode))
    }
}

/// Serde for floats as their bits (JSON carries every f32/f64 exactly then).
mod f32_bits {
    pub fn serialize<S: serde::Serializer>(v: &[f32], s: S) -> Result<S::Ok, S::Error> {
        serde::Serialize::serialize(&v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>(), s)
    }
    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        Ok(<Vec<u32> as serde::Deserialize>::deserialize(d)?.into_iter().map(f32::from_bits).collect())
    }
}

mod f64_bits {
    pub fn serialize<S: serde::Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        serde::Serialize::serialize(&v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>(), s)
    }
    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(<Vec<u64> as serde::Deserialize>::deserialize(d)?.into_iter().map(f64::from_bits).collect())
    }
}

mod f64_bit {
    pub fn serialize<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        serde::Serialize::serialize(&v.to_bits(), s)
    }
    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(f64::from_bits(<u64 as serde::Deserialize>::deserialize(d)?))
    }
}

/// `learner train`'s bar: env steps of the total, ETA, and the latest numbers as its message.
fn progress_bar(total: u64, at: u64) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total).with_position(at);
    let style = indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} env steps, ETA {eta} | {msg}")
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_message("warm-up");
    bar
}
