//! The `learner` command line.
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use clap::{Args, Parser, Subcommand, ValueEnum};

use crate::agent::Algo;
use crate::nn::Threads;
use crate::fast::sac_v1::{PolicyQ, VSacConfig};
use crate::fast::sac_v2::SacV2Config;
use crate::tac::{LogQForm, QSchedule, TacConfig};

/// maxent learner: SAC v1, SAC v2 and TAC.
///
/// With no subcommand it is the distributed learner:
/// `learner --listen tls/0.0.0.0:7447 --tls pki --env Hopper-v5 --algo sac`.
#[derive(Debug, Parser)]
#[command(name = "learner", version, about, args_conflicts_with_subcommands = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    #[command(flatten)]
    pub serve: ServeArgs,
}

impl Cli {
    /// The engine flags of whichever command this is (`certs` has none).
    pub fn engine_args(&self) -> Option<(&EngineArgs, usize)> {
        match &self.command {
            None => Some((&self.serve.engine, self.serve.threads)),
            Some(Command::Train(t)) => Some((&t.engine, t.threads.fixed().unwrap_or(1))),
            Some(Command::Bench(b)) => Some((&b.engine, b.threads)),
            Some(Command::Rerun(_) | Command::Certs(_) | Command::Plot(_) | Command::Experiment(_) | Command::Router(_) | Command::Export(_)) => None,
        }
    }

    /// Process-wide settings the flags imply; call before any thread starts.
    /// The candle engine's CPU matmuls split over `RAYON_NUM_THREADS` threads
    /// (default: every core), which at these sizes is several times slower
    /// than `--threads` (default 1): unless the variable is set, it is set to `--threads`.
    pub fn configure_process(&self) {
        if let Some((e, threads)) = self.engine_args() {
            if e.engine == crate::candle::Engine::Candle && std::env::var_os("RAYON_NUM_THREADS").is_none() {
                std::env::set_var("RAYON_NUM_THREADS", threads.max(1).to_string());
            }
        }
    }
}

/// Seed, warm-up and replay options shared by `train` and the distributed learner.
#[derive(Debug, Clone, Args, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataArgs {
    /// Seed of every random source (distributed actors derive theirs from it).
    #[arg(long, default_value_t = 1, env = "MAXENT_SEED")]
    pub seed: u64,
    /// Transitions of uniform-random actions before learning starts.
    #[arg(long, default_value_t = 10_000)]
    pub start_steps: u64,
    /// Minibatch size.
    #[arg(long, default_value_t = 256)]
    pub batch_size: usize,
    /// Gradient updates per env step once learning starts (the update-to-data
    /// ratio; fractional allowed: 0.25 is one update every 4 steps, 2 is two
    /// per step). The distributed learner's samples-per-insert rate limiter
    /// follows it (updates per inserted transition; `--updates-per-insert` is
    /// its old name).
    #[arg(long, visible_alias = "updates-per-insert", default_value_t = 1.0)]
    #[serde(default = "one_update_per_step")]
    pub updates_per_step: f64,
    /// n-step returns: each stored transition sums the next N discounted
    /// rewards and bootstraps from the state N steps on, with gamma^N
    /// (shorter where the episode ends inside the window). 1: SAC's own
    /// one-step target. The targets are biased off-policy: the rewards of
    /// the N-1 later steps are the behaviour policy's, with no importance
    /// correction (docs/training.md, "n-step returns"). A checkpoint with
    /// the buffer keeps the windows of the running episodes.
    #[arg(long, default_value_t = 1)]
    #[serde(default = "one_step")]
    pub n_step: usize,
    /// Normalise observations (SB3's VecNormalize for off-policy): running
    /// mean and variance of the inserted transitions' observations, each
    /// minibatch normalised with the statistics of its update, the buffer
    /// raw. The statistics are in the checkpoint and in every policy file
    /// (maxent-policy-v2), so actors, `actor rollout`, scripts/policy.py and
    /// the ONNX export act on the same input.
    #[arg(long)]
    #[serde(default)]
    pub normalize_obs: bool,
    /// With --normalize-obs: the bound of a normalised value (SB3's clip_obs).
    #[arg(long, default_value_t = crate::obs_norm::DEFAULT_CLIP)]
    #[serde(default = "default_obs_clip")]
    pub obs_clip: f32,
    /// Replay capacity, transitions.
    #[arg(long, default_value_t = 1_000_000)]
    pub buffer_size: usize,
    /// How minibatches are drawn: uniform, or return-prioritized (Banerjee,
    /// Chen and Noman 2022: favour transitions of high-return episodes, mix in
    /// the newest; see the README).
    #[arg(long, value_enum, default_value = "uniform")]
    pub replay: ReplayKind,
    /// return-prioritized: cosine similarity of the two candidate halves' episode
    /// returns below which the candidates are ranked by return.
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    pub rp_threshold: f64,
    /// return-prioritized: newest transitions put in every minibatch.
    #[arg(long, default_value_t = 1)]
    pub rp_recent: usize,
}

/// `--replay`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReplayKind {
    /// Uniform with replacement (SAC's).
    Uniform,
    /// Return-prioritised with on-policy mixing (Banerjee et al. 2022).
    ReturnPrioritized,
}

/// `--policy-frequency`'s default, also for runs recorded before it existed.
fn every_update() -> u32 {
    1
}

/// `--n-step`'s default, also for runs recorded before it existed.
fn one_step() -> usize {
    1
}

fn default_obs_clip() -> f32 {
    crate::obs_norm::DEFAULT_CLIP
}

/// `--updates-per-step`'s default, also for runs recorded before it existed.
fn one_update_per_step() -> f64 {
    1.0
}

impl DataArgs {
    /// `--normalize-obs`'s clip, or `None` for raw observations.
    pub fn normalize_obs(&self) -> Option<f32> {
        self.normalize_obs.then_some(self.obs_clip)
    }

    fn check(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.batch_size > 0 && self.buffer_size > 0, "--batch-size and --buffer-size must be positive");
        anyhow::ensure!(
            self.updates_per_step > 0.0 && self.updates_per_step <= 1e6 && self.updates_per_step.is_finite(),
            "--updates-per-step must be a positive number (at most 1e6), got {}",
            self.updates_per_step
        );
        if let crate::replay::Sampler::ReturnPrioritized(p) = self.sampler() {
            p.check(self.batch_size)?;
            anyhow::ensure!(self.n_step == 1, "--n-step above 1 does not combine with --replay return-prioritized (its episode bookkeeping follows single steps)");
        }
        anyhow::ensure!((1..=1000).contains(&self.n_step), "--n-step must be 1 to 1000, got {}", self.n_step);
        anyhow::ensure!(self.obs_clip.is_finite() && self.obs_clip > 0.0, "--obs-clip must be a positive number, got {}", self.obs_clip);
        Ok(())
    }

    /// The replay sampler the flags ask for.
    pub fn sampler(&self) -> crate::replay::Sampler {
        match self.replay {
            ReplayKind::Uniform => crate::replay::Sampler::Uniform,
            ReplayKind::ReturnPrioritized => crate::replay::Sampler::ReturnPrioritized(crate::replay::ReturnPriority {
                threshold: self.rp_threshold,
                recent: self.rp_recent,
            }),
        }
    }
}

/// The distributed learner's options.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    #[command(flatten)]
    pub zenoh: maxent_net::ZenohArgs,
    /// Run name: keys live under maxent/<run>/.
    #[arg(long, default_value = "default", env = "MAXENT_RUN")]
    pub run: String,
    /// Gymnasium id the actors step, one of maxent's built-in tasks, e.g. Hopper-v5
    /// (for any other env: --env-spec).
    #[arg(long, env = "MAXENT_ENV")]
    pub env: Option<String>,
    /// An env maxent does not know, stepped by Python actors: a TOML or JSON
    /// file with its id, obs_dim, act_dim, act_low, act_high (the env's
    /// action units), max_episode_steps and, optionally, max_reward (per
    /// step), obs_bound and reward_bound (|value| bounds of the ingest gate).
    /// See docs/envs.md.
    #[arg(long, env = "MAXENT_ENV_SPEC")]
    pub env_spec: Option<PathBuf>,
    #[command(flatten)]
    pub algo: AlgoArgs,
    #[command(flatten)]
    pub data: DataArgs,
    /// Rate limiter: allowed drift, in updates.
    #[arg(long, default_value_t = 1_000.0)]
    pub error_buffer: f64,
    /// Broadcast policy weights every this many updates.
    #[arg(long, default_value_t = 100)]
    pub weight_sync_period: u64,
    /// How the broadcast weights are stored: f32 (exact) or f16 (half the
    /// bytes: 138 KB instead of 275 KB for Hopper; each weight rounded to
    /// 11 significant bits, the actors act in f32 on the rounded weights).
    /// Checkpoints and policy.safetensors stay f32.
    #[arg(long, default_value = "f32", value_parser = { use clap::builder::TypedValueParser; clap::builder::PossibleValuesParser::new(["f32", "f16"]).map(|s| s.parse::<crate::checkpoint::WireDtype>().unwrap_or_default()) })]
    pub broadcast_dtype: crate::checkpoint::WireDtype,
    /// Stop after this many updates (default: run until Ctrl-C / SIGTERM).
    #[arg(long)]
    pub max_updates: Option<u64>,
    /// Output directory (metrics.csv, status.json, checkpoint, policy.safetensors).
    #[arg(long, default_value = "runs/learner")]
    pub out: PathBuf,
    /// Checkpoint every this many updates (0: only at shutdown).
    #[arg(long, default_value_t = 5_000)]
    pub checkpoint_every: u64,
    /// Put the replay buffer in checkpoints.
    #[arg(long)]
    pub checkpoint_buffer: bool,
    /// Resume from the checkpoint in this directory (e.g. the previous --out).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Seconds between progress lines / metrics rows.
    #[arg(long, default_value_t = 5.0)]
    pub log_every: f64,
    /// Matmul threads of the update (2: the twin critics in parallel).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    #[command(flatten)]
    pub engine: EngineArgs,
    /// Refuse transitions holding an observation or reward with |value| above this.
    #[arg(long, default_value_t = maxent_proto::codec::DEFAULT_MAX_ABS_VALUE)]
    pub max_abs_value: f32,
    /// Transitions one actor id may have waiting in the learner's fair queue
    /// (the error buffer in transitions, if that is more; beyond: `rate/share`).
    /// Also the ingest gate's quota per pause, for a pause the learner
    /// enforces (today's learner never pauses its actors: windows hold them back).
    #[arg(long, default_value_t = 4096)]
    pub pause_quota: u64,
    /// Seconds after a pause begins during which batches are admitted without counting against the pause quota (0: it counts from the first transition).
    #[arg(long, default_value_t = 0.0)]
    pub pause_grace: f64,
    /// Actors tracked at once (sequence numbers, quotas, liveliness).
    #[arg(long, default_value_t = 1024)]
    pub max_actors: usize,
    /// MiB of payloads in flight between zenoh and the replay buffer (beyond: dropped, counted).
    #[arg(long, default_value_t = 256)]
    pub ingest_queue_mib: usize,
    /// Transitions per second one actor id may insert, burst one second's worth (beyond: refused, `rate/transitions`; 0: no limit).
    #[arg(long, default_value_t = crate::id_rates::IdLimits::default().transitions_per_s)]
    pub max_id_transitions: f64,
    /// MiB per second one actor id may put on its transitions key, charged before decoding (beyond: refused, `rate/bytes`; 0: no limit).
    #[arg(long, default_value_t = crate::id_rates::IdLimits::default().bytes_per_s / (1 << 20) as f64)]
    pub max_id_mib: f64,
    /// Hellos and episode results per second one id may put (beyond: refused, `rate/episodes`; 0: no limit).
    #[arg(long, default_value_t = crate::id_rates::IdLimits::default().episodes_per_s)]
    pub max_id_episodes: f64,
    /// Queries per second one id may ask of `info` and `policy/latest` together (beyond: unanswered, `rate/queries`; 0: no limit).
    #[arg(long, default_value_t = crate::id_rates::IdLimits::default().queries_per_s)]
    pub max_id_queries: f64,
    /// Deterministic training: the actors' ids, comma-separated, in index
    /// order (actor a steps envs a·E .. a·E + E - 1). The learner inserts
    /// each tick's transitions in order (actor, then env) once every actor's
    /// batch of that tick is in, runs `learner train`'s update schedule,
    /// and publishes every --sync-ticks ticks; the actors act with the
    /// policy version of their tick. Same seed: the weights of `learner
    /// train --envs N·E`, bit for bit, whatever the network does. A missing
    /// batch stalls the run (status.json says whose); it never changes it.
    #[arg(long, value_delimiter = ',')]
    pub lockstep: Vec<String>,
    /// Envs per actor of a lockstep run (each actor's --envs).
    #[arg(long, default_value_t = 1)]
    pub lockstep_envs: u32,
    /// A lockstep run's weight-sync period, in ticks (vector steps):
    /// the actors act with the policy taken every this many ticks.
    #[arg(long, default_value_t = 1)]
    pub sync_ticks: u64,
}

impl ServeArgs {
    /// The learner's configuration these flags describe.
    pub fn config(&self) -> anyhow::Result<crate::server::ServeConfig> {
        let spec = self.spec()?;
        self.data.check()?;
        anyhow::ensure!(self.error_buffer >= 1.0, "--error-buffer must be at least 1");
        anyhow::ensure!(self.log_every > 0.0 && self.log_every.is_finite(), "--log-every must be positive");
        anyhow::ensure!(self.pause_grace >= 0.0 && self.pause_grace.is_finite(), "--pause-grace must be a non-negative number of seconds");
        anyhow::ensure!(self.max_abs_value > 0.0 && self.max_abs_value.is_finite(), "--max-abs-value must be a positive number");
        anyhow::ensure!(self.max_actors >= 1 && self.ingest_queue_mib >= 1, "--max-actors and --ingest-queue-mib must be at least 1");
        for (flag, v) in [("--max-id-transitions", self.max_id_transitions), ("--max-id-mib", self.max_id_mib), ("--max-id-episodes", self.max_id_episodes), ("--max-id-queries", self.max_id_queries)] {
            anyhow::ensure!(v >= 0.0 && v.is_finite(), "{flag} must be a non-negative number (0: no limit), got {v}");
        }
        let mut zenoh = zenoh::Config::try_from(&self.zenoh)?;
        match &self.zenoh.tls {
            Some(dir) => {
                maxent_net::secure_learner(&mut zenoh, dir, &self.run)?;
                tracing::info!(dir = %dir.display(), "mutual TLS with access control by certificate");
            }
            None => {
                maxent_net::check_plain_listen(&zenoh, &self.zenoh)?;
                tracing::warn!("plain zenoh (no --tls): anyone who reaches the endpoints can join the run; see README, Security")
            }
        }
        self.engine.check()?;
        let algo = self.algo.algo()?;
        anyhow::ensure!(
            !algo.on_policy(),
            "--algo reinforce runs in `learner train` only: it learns from whole episodes of the current policy, \
             and the distributed learner's actors stream transitions of older policies into a replay buffer"
        );
        if matches!(&algo, crate::agent::Algo::Tac(c) if c.schedule.is_some()) && self.max_updates.is_none() {
            anyhow::bail!("--q-schedule needs --max-updates in the distributed learner: the schedule ramps q over that many updates");
        }
        let lockstep = self.lockstep_schedule()?;
        Ok(crate::server::ServeConfig {
            lockstep,
            normalize_obs: self.data.normalize_obs(),
            zenoh,
            run: self.run.clone(),
            spec,
            algo,
            seed: self.data.seed,
            start_steps: self.data.start_steps,
            batch_size: self.data.batch_size,
            buffer_size: self.data.buffer_size,
            sampler: self.data.sampler(),
            updates_per_insert: self.data.updates_per_step,
            n_step: self.data.n_step,
            error_buffer: self.error_buffer,
            weight_sync_period: self.weight_sync_period,
            broadcast_dtype: self.broadcast_dtype,
            max_updates: self.max_updates,
            out_dir: self.out.clone(),
            checkpoint_every: self.checkpoint_every,
            checkpoint_buffer: self.checkpoint_buffer,
            resume: self.resume.clone(),
            log_every: std::time::Duration::try_from_secs_f64(self.log_every).map_err(|e| anyhow::anyhow!("--log-every: {e}"))?,
            compute: self.engine.compute(threads(self.threads))?,
            verbose: true,
            ingest: crate::ingest::IngestConfig {
                max_abs_value: self.max_abs_value,
                pause_quota: self.pause_quota,
                pause_grace: std::time::Duration::try_from_secs_f64(self.pause_grace).map_err(|e| anyhow::anyhow!("--pause-grace: {e}"))?,
                max_actors: self.max_actors,
                queue_bytes: self.ingest_queue_mib.saturating_mul(1 << 20),
                revoked: self.zenoh.tls.as_ref().map(|d| d.join(crate::revoked::REVOKED_FILE)),
                id_limits: crate::id_rates::IdLimits {
                    transitions_per_s: self.max_id_transitions,
                    bytes_per_s: self.max_id_mib * (1 << 20) as f64,
                    episodes_per_s: self.max_id_episodes,
                    queries_per_s: self.max_id_queries,
                },
            },
            signer: match &self.zenoh.tls {
                Some(dir) => signer(dir, &self.run)?,
                None => None,
            },
        })
    }
}

impl ServeArgs {
    /// The env the actors step: `--env`'s built-in row, or `--env-spec`'s
    /// file (whose id `--env`, if also given, must name).
    pub fn spec(&self) -> anyhow::Result<maxent_proto::EnvSpec> {
        match (&self.env, &self.env_spec) {
            (None, None) => anyhow::bail!("--env is required (e.g. --env Hopper-v5), or --env-spec FILE for an env maxent does not know"),
            (Some(env), None) => Ok(maxent_proto::EnvSpec::lookup(env).map_err(|e| anyhow::anyhow!("{e} (for any other env: --env-spec FILE, stepped by the Python actor)"))?),
            (env, Some(path)) => {
                let spec = read_env_spec(path)?;
                if let Some(env) = env.as_ref().filter(|e| **e != spec.id) {
                    anyhow::bail!("--env {env} and --env-spec {} (id {}) name two envs: give one", path.display(), spec.id);
                }
                Ok(spec)
            }
        }
    }

    /// `--lockstep`'s schedule (checked as the actors will check it), or
    /// `None` for a free-running run.
    fn lockstep_schedule(&self) -> anyhow::Result<Option<maxent_proto::msg::Lockstep>> {
        if self.lockstep.is_empty() {
            anyhow::ensure!(self.sync_ticks == 1 && self.lockstep_envs == 1, "--sync-ticks and --lockstep-envs are options of a lockstep run (--lockstep ID,...)");
            return Ok(None);
        }
        // --checkpoint-every (updates) in ticks: the first multiple of --sync-ticks at or past it.
        let per_tick = (self.data.updates_per_step * self.lockstep.len() as f64 * f64::from(self.lockstep_envs)).max(1.0);
        let p = self.sync_ticks.max(1);
        let checkpoint_ticks = if self.checkpoint_every == 0 { 0 } else { ((self.checkpoint_every as f64 / per_tick).ceil() as u64).div_ceil(p).max(1) * p };
        let l = maxent_proto::msg::Lockstep {
            actors: self.lockstep.clone(),
            envs: self.lockstep_envs,
            sync_ticks: self.sync_ticks,
            start_steps: self.data.start_steps,
            checkpoint_ticks,
            start_tick: 0,
            states: vec![],
        };
        let probe = maxent_proto::msg::RunInfo {
            run: self.run.clone(),
            spec: self.spec()?,
            algo: String::new(),
            hidden: vec![1],
            seed: 0,
            epoch: 0,
            lockstep: Some(l.clone()),
        };
        maxent_proto::codec::validate_run_info(&probe).map_err(|e| anyhow::anyhow!("--lockstep {}: {e} (ids of 1 to {} distinct actors, --lockstep-envs 1..=4096, --sync-ticks 1..=1000000)", self.lockstep.join(","), maxent_proto::codec::MAX_LOCKSTEP_ACTORS))?;
        anyhow::ensure!(self.broadcast_dtype == crate::checkpoint::WireDtype::F32, "--lockstep: the actors must act on the learner's exact weights (--broadcast-dtype f32)");
        anyhow::ensure!(self.resume.is_none() || self.checkpoint_buffer, "--lockstep with --resume: a lockstep run resumes exactly, from checkpoints with the replay buffer (--checkpoint-buffer)");
        anyhow::ensure!(!matches!(self.data.sampler(), crate::replay::Sampler::ReturnPrioritized(_)), "--lockstep with return-prioritised replay: not supported");
        Ok(Some(l))
    }
}

/// Reads an `--env-spec` file: TOML, or JSON where the name ends in
/// `.json`; unknown keys and bad values are errors naming the file.
pub fn read_env_spec(path: &std::path::Path) -> anyhow::Result<maxent_proto::EnvSpec> {
    let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("--env-spec {}: {e}", path.display()))?;
    let file: EnvSpecFile = if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json")) {
        serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("--env-spec {}: {e}", path.display()))?
    } else {
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("--env-spec {}: {e}", path.display()))?
    };
    let spec = maxent_proto::EnvSpec {
        id: file.id,
        obs_dim: file.obs_dim,
        act_dim: file.act_dim,
        act_low: file.act_low,
        act_high: file.act_high,
        max_episode_steps: file.max_episode_steps,
        max_reward: file.max_reward,
        obs_bound: file.obs_bound,
        reward_bound: file.reward_bound,
    };
    spec.check().map_err(|e| anyhow::anyhow!("--env-spec {}: {e}", path.display()))?;
    Ok(spec)
}

/// An `--env-spec` file (TOML or JSON): [`maxent_proto::EnvSpec`]'s fields,
/// the optional ones optional, nothing else.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct EnvSpecFile {
    id: String,
    obs_dim: usize,
    act_dim: usize,
    act_low: Vec<f32>,
    act_high: Vec<f32>,
    max_episode_steps: u32,
    #[serde(default)]
    max_reward: Option<f64>,
    #[serde(default)]
    obs_bound: Option<f32>,
    #[serde(default)]
    reward_bound: Option<f32>,
}

/// The learner's signing key in `--tls DIR` (`learner-sign.key`): what
/// steers the actors is signed end to end. Credentials made before signing
/// existed have none: then nothing is signed, with a warning.
fn signer(dir: &std::path::Path, run: &str) -> anyhow::Result<Option<std::sync::Arc<maxent_proto::sign::Signer>>> {
    let path = dir.join(maxent_proto::sign::SIGNING_KEY_FILE);
    if !path.is_file() {
        tracing::warn!(dir = %dir.display(), "no {}: policy, control and info go out unsigned (re-issue with `learner certs --reuse-ca`)", maxent_proto::sign::SIGNING_KEY_FILE);
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(Some(std::sync::Arc::new(maxent_proto::sign::Signer::from_text(&text, run)?)))
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train in one process (in-process actor, no network).
    Train(TrainArgs),
    /// Repeat a `learner train` run from its meta.json alone (every flag as it resolved them), into a new directory.
    Rerun(RerunArgs),
    /// Measure updates/s on synthetic data.
    Bench(BenchArgs),
    /// Make a run's credentials for `--tls DIR`: a CA, the learner's and the actors' certificates.
    Certs(CertsArgs),
    /// Learning curves over seeds as a PNG (a panel per env, mean and min/max band per setting), and a table.
    Plot(PlotArgs),
    /// A site's zenoh router: actors connect to it, it connects to the learner (`--listen` for the actors, `--connect` to the learner).
    Router(RouterArgs),
    /// Run a grid of `learner train` cells (env x algorithm x settings x seeds) from a TOML file, resumably.
    Experiment(ExperimentArgs),
    /// Export a policy file for other runtimes: `--onnx POLICY.safetensors OUT.onnx` (ONNX opset 13).
    Export(ExportArgs),
}

/// `learner router`.
#[derive(Debug, Clone, Args)]
pub struct RouterArgs {
    #[command(flatten)]
    pub zenoh: maxent_net::ZenohArgs,
    /// The run whose actors this router serves (needed with --tls: its access control names the run's keys).
    #[arg(long, env = "MAXENT_RUN")]
    pub run: Option<String>,
    /// Seconds between looks at who is connected (logged when it changes).
    #[arg(long, default_value_t = 10.0)]
    pub log_every: f64,
    /// Write who is connected (sessions by kind) to this JSON file every --log-every seconds.
    #[arg(long)]
    pub status: Option<PathBuf>,
}

impl RouterArgs {
    /// The router's configuration: zenoh in router mode, with `--tls` its certificate and the run's access control.
    pub fn config(&self) -> anyhow::Result<crate::router::RouterConfig> {
        anyhow::ensure!(self.log_every.is_finite() && (0.1..=86_400.0).contains(&self.log_every), "--log-every must be between 0.1 and 86400 seconds, got {}", self.log_every);
        anyhow::ensure!(!self.zenoh.listen.is_empty() || self.zenoh.config.is_some(), "learner router needs --listen ENDPOINT for the actors to connect to");
        anyhow::ensure!(!self.zenoh.connect.is_empty() || self.zenoh.config.is_some(), "learner router needs --connect ENDPOINT of the learner (or of another router)");
        if let Some(m) = self.zenoh.mode {
            anyhow::ensure!(m == maxent_net::Mode::Router, "learner router is always --mode router");
        }
        let mut zenoh = zenoh::Config::try_from(&maxent_net::ZenohArgs { mode: Some(maxent_net::Mode::Router), ..self.zenoh.clone() })?;
        // Its sessions are read from zenoh's admin space (read-only; with --tls
        // the access control keeps everyone else out of `@/**`).
        zenoh
            .insert_json5("adminspace", "{ enabled: true, permissions: { read: true, write: false } }")
            .map_err(|e| anyhow::anyhow!("zenoh configuration: {e}"))?;
        if let Some(dir) = &self.zenoh.tls {
            let run = self.run.as_deref().ok_or_else(|| anyhow::anyhow!("learner router --tls needs --run NAME: its access control is the run's"))?;
            maxent_proto::Keys::new(run)?;
            maxent_net::secure_router(&mut zenoh, dir, run)?;
        } else {
            maxent_net::check_plain_listen(&zenoh, &self.zenoh)?;
        }
        Ok(crate::router::RouterConfig { zenoh, log_every: std::time::Duration::from_secs_f64(self.log_every), status: self.status.clone() })
    }
}

/// `learner rerun`.
#[derive(Debug, Clone, Args)]
pub struct RerunArgs {
    /// The run's directory (its meta.json records the flags).
    pub run: PathBuf,
    /// Where the rerun writes (must not be the run's own directory).
    #[arg(long)]
    pub out: PathBuf,
    /// Env steps (default: the run's): a shorter rerun of the same run.
    #[arg(long)]
    pub steps: Option<u64>,
}

/// `learner experiment`.
#[derive(Debug, Clone, Args)]
pub struct ExperimentArgs {
    /// The grid file (see experiments/ and the README). Several grids run
    /// as one queue, in their order, `--parallel` cells at a time across
    /// them, each in its own output directory (the file's `out` or
    /// runs/<name>).
    #[arg(required_unless_present = "status", num_args = 1..)]
    pub grid: Vec<PathBuf>,
    /// Report every cell of the experiment in this output directory (done,
    /// partial with its env steps and checkpoint, not started; the Slurm
    /// jobs' tasks where squeue is on the PATH), whoever ran it.
    #[arg(long, conflicts_with_all = ["grid", "slurm", "cell"])]
    pub status: Option<PathBuf>,
    /// Submit the grid's unfinished cells as one Slurm job array (`sbatch --array`),
    /// a task a cell, instead of running them here (docs/cluster.md, Slurm).
    #[arg(long)]
    pub slurm: bool,
    /// --slurm: the partition (default: the cluster's default).
    #[arg(long, requires = "slurm")]
    pub partition: Option<String>,
    /// --slurm: each task's time limit, in Slurm's format (e.g. 4:00:00; default: the partition's).
    #[arg(long, requires = "slurm")]
    pub time: Option<String>,
    /// --slurm: CPUs of each task (--cpus-per-task).
    #[arg(long, default_value_t = 1, requires = "slurm")]
    pub cpus_per_cell: usize,
    /// --slurm: seconds before its time limit at which a task gets SIGUSR1 (its cell
    /// checkpoints and the task is requeued; SIGTERM, from scancel, does not requeue).
    #[arg(long, default_value_t = 120, requires = "slurm")]
    pub signal_before: u32,
    /// --slurm: one more sbatch option, as it is (repeatable; e.g. --sbatch-arg=--account=rl).
    #[arg(long, requires = "slurm", allow_hyphen_values = true)]
    pub sbatch_arg: Vec<String>,
    /// Run only this cell (what a Slurm array task runs): requeues the task
    /// if a signal stops the cell before it is done.
    #[arg(long, conflicts_with = "slurm")]
    pub cell: Option<String>,
    /// Cells at once (overrides the file's `parallel`; default: the cores).
    #[arg(long)]
    pub parallel: Option<usize>,
    /// Output directory (overrides the file's `out`; default runs/<name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Env steps per cell (overrides the file's `steps`: a shorter run of the same grid).
    #[arg(long)]
    pub steps: Option<u64>,
}

/// `learner plot`.
#[derive(Debug, Clone, Args)]
pub struct PlotArgs {
    /// Run directories (metrics.csv and meta.json), or directories holding runs (e.g. a grid's output).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(long, default_value = "curves.png")]
    pub out: PathBuf,
    /// The metrics.csv column on the y axis.
    #[arg(long, default_value = "charts/eval_return")]
    pub metric: String,
    /// Figure width, pixels.
    #[arg(long, default_value_t = 1200)]
    pub width: u32,
    /// Figure height, pixels.
    #[arg(long, default_value_t = 800)]
    pub height: u32,
    /// Title above the panels.
    #[arg(long)]
    pub title: Option<String>,
    /// Env steps for the table, comma-separated (default: each setting's last step all its runs have).
    #[arg(long, value_delimiter = ',')]
    pub at: Vec<u64>,
    /// Also write the table to this file (.md: markdown, otherwise CSV).
    #[arg(long)]
    pub table: Option<PathBuf>,
    /// Average each run's points over windows of this many env steps (for
    /// per-episode columns like charts/episodic_return; 0: none).
    #[arg(long, default_value_t = 0)]
    pub bin: u64,
    /// Keep only points at multiples of this many env steps (the evaluation grid; 0: all).
    #[arg(long, default_value_t = 0)]
    pub every: u64,
    /// Leave out points past this env step (0: none).
    #[arg(long, default_value_t = 0)]
    pub max_step: u64,
    /// Published values to mark in the panels: a CSV `env,step,value,label`.
    #[arg(long)]
    pub reference: Option<PathBuf>,
}

/// `learner certs`.
#[derive(Debug, Clone, Args)]
pub struct CertsArgs {
    /// Directory to write ca.pem, learner.pem/.key, actor-<id>.pem/.key, evaluator-<id>.pem/.key (and actor.pem/.key with --shared-actor-cert).
    #[arg(long)]
    pub out: PathBuf,
    /// A name or address the actors reach the learner by (repeatable; localhost, 127.0.0.1 and `learner` are always in).
    #[arg(long = "san")]
    pub san: Vec<String>,
    /// A name or address the actors of a site reach its router (`learner router`) by (repeatable): makes router.pem/.key.
    #[arg(long = "router-san")]
    pub router_san: Vec<String>,
    /// An actor id that gets its own certificate, allowed only its own keys (repeatable).
    #[arg(long = "actor-id")]
    pub actor_id: Vec<String>,
    /// An evaluator id that gets its own certificate: only evaluators report evaluation returns (repeatable).
    #[arg(long = "evaluator-id")]
    pub evaluator_id: Vec<String>,
    /// Also make one certificate every actor may share (actor.pem): its holders can speak for each other's ids; it never reports evaluations.
    #[arg(long)]
    pub shared_actor_cert: bool,
    /// Validity of the leaf certificates, days (short by default: renew with --reuse-ca; processes warn a week before expiry and refuse an expired one).
    #[arg(long, default_value_t = 30)]
    pub days: u32,
    /// Validity of a new CA, days.
    #[arg(long, default_value_t = 3650)]
    pub ca_days: u32,
    /// Re-issue the certificates under the CA already in --out (rotation without redistributing ca.pem).
    #[arg(long)]
    pub reuse_ca: bool,
    /// Replace existing credentials (a new CA).
    #[arg(long)]
    pub force: bool,
}

/// `--algo`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AlgoName {
    /// SAC v2: twin Q, learned temperature.
    Sac,
    /// SAC v1: V network, twin Q, fixed temperature.
    SacV1,
    /// Tsallis Actor-Critic.
    Tac,
    /// REINFORCE with a learned state-value baseline (on-policy; `learner train` only).
    Reinforce,
}

/// `--q-form`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum QForm {
    Factorised,
    Joint,
}

/// Algorithm options shared by `train`, `bench` and the distributed learner.
#[derive(Debug, Clone, Args, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlgoArgs {
    /// Algorithm.
    #[arg(long, value_enum, default_value_t = AlgoName::Sac)]
    pub algo: AlgoName,
    /// TAC entropic index q.
    #[arg(long, default_value_t = 1.5)]
    pub q: f32,
    /// TAC: how log_q of the multivariate density is formed.
    #[arg(long, value_enum, default_value_t = QForm::Factorised)]
    pub q_form: QForm,
    /// TAC: ramp q linearly from 1 to --q between 10% and 90% of training.
    #[arg(long)]
    pub q_schedule: bool,
    /// TAC: use min(Q1, Q2) instead of Q1 in the policy loss.
    #[arg(long)]
    pub tac_min_q: bool,
    /// Temperature alpha (fixed for sac-v1/tac; initial for sac).
    #[arg(long)]
    pub alpha: Option<f32>,
    /// SAC v2: keep alpha fixed instead of learning it.
    #[arg(long)]
    pub no_autotune: bool,
    /// SAC v1/TAC: reward scale in the Q target.
    #[arg(long, default_value_t = 1.0)]
    pub reward_scale: f32,
    /// Discount factor.
    #[arg(long, default_value_t = 0.99)]
    pub gamma: f32,
    /// Polyak coefficient of the targets, per update.
    #[arg(long, default_value_t = 0.005)]
    pub tau: f32,
    /// Adam learning rate of every network (and of log alpha), unless
    /// --q-lr, --policy-lr or --alpha-lr set their own.
    #[arg(long, default_value_t = 3e-4)]
    pub lr: f32,
    /// Adam learning rate of the critics (Q networks; SAC v1/TAC: also the
    /// V network). Default: --lr. CleanRL's and Tianshou's SAC use 1e-3.
    #[arg(long)]
    #[serde(default)]
    pub q_lr: Option<f32>,
    /// Adam learning rate of the policy. Default: --lr.
    #[arg(long)]
    #[serde(default)]
    pub policy_lr: Option<f32>,
    /// SAC v2: Adam learning rate of log alpha (the learned temperature). Default: --lr.
    #[arg(long)]
    #[serde(default)]
    pub alpha_lr: Option<f32>,
    /// Hidden layer widths, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "256,256")]
    pub hidden: Vec<usize>,
    /// SAC v2: delayed policy updates: the policy and alpha step on every
    /// Nth update, N times (CleanRL's `policy_frequency`, whose default is 2;
    /// 1: every update, as the papers).
    #[arg(long, default_value_t = 1)]
    #[serde(default = "every_update")]
    pub policy_frequency: u32,
    /// REINFORCE: env steps of whole episodes per gradient step.
    #[arg(long, default_value_t = 1000)]
    pub episode_steps: usize,
    /// REINFORCE: Adam learning rate of the value baseline.
    #[arg(long, default_value_t = 1e-3)]
    pub vf_lr: f32,
    /// REINFORCE: scale each batch's advantages to mean 0, std 1.
    #[arg(long)]
    pub normalize_advantages: bool,
}

impl AlgoArgs {
    /// The algorithm configuration these flags describe.
    pub fn algo(&self) -> anyhow::Result<Algo> {
        anyhow::ensure!(self.hidden.iter().all(|&h| h > 0) && !self.hidden.is_empty(), "--hidden needs positive widths");
        // What actors accept from a run's info reply (maxent_proto::codec::validate_run_info).
        anyhow::ensure!(self.hidden.len() <= 16 && self.hidden.iter().all(|&h| h <= 65_536), "--hidden: at most 16 layers of at most 65536 units");
        anyhow::ensure!(self.q > 0.0 && self.q.is_finite(), "--q must be a positive number (got {})", self.q);
        anyhow::ensure!((0.0..1.0).contains(&self.gamma), "--gamma must be in [0, 1)");
        anyhow::ensure!(self.tau > 0.0 && self.tau <= 1.0, "--tau must be in (0, 1]");
        anyhow::ensure!(self.lr > 0.0 && self.lr.is_finite(), "--lr must be positive");
        let lr = |flag: &str, v: Option<f32>| -> anyhow::Result<f32> {
            let v = v.unwrap_or(self.lr);
            anyhow::ensure!(v > 0.0 && v.is_finite(), "--{flag} must be a positive number (got {v})");
            Ok(v)
        };
        let (q_lr, policy_lr, alpha_lr) = (lr("q-lr", self.q_lr)?, lr("policy-lr", self.policy_lr)?, lr("alpha-lr", self.alpha_lr)?);
        anyhow::ensure!(
            self.alpha_lr.is_none() || (self.algo == AlgoName::Sac && !self.no_autotune),
            "--alpha-lr is the learned temperature's: it needs --algo sac without --no-autotune"
        );
        anyhow::ensure!(self.q_lr.is_none() || self.algo != AlgoName::Reinforce, "--q-lr: REINFORCE has no critic (its baseline's rate is --vf-lr)");
        anyhow::ensure!((1..=1000).contains(&self.policy_frequency), "--policy-frequency must be in 1..=1000 (got {})", self.policy_frequency);
        anyhow::ensure!(self.policy_frequency == 1 || self.algo == AlgoName::Sac, "--policy-frequency: delayed policy updates are SAC v2's (--algo sac)");
        if let Some(a) = self.alpha {
            anyhow::ensure!(a > 0.0 && a.is_finite(), "--alpha must be positive");
        }
        let v1 = VSacConfig {
            gamma: self.gamma,
            tau: self.tau,
            policy_lr,
            q_lr,
            v_lr: q_lr,
            alpha: self.alpha.unwrap_or(0.2),
            reward_scale: self.reward_scale,
            hidden: self.hidden.clone(),
            ..VSacConfig::default()
        };
        Ok(match self.algo {
            AlgoName::Sac => Algo::Sac(SacV2Config {
                gamma: self.gamma,
                tau: self.tau,
                policy_lr,
                q_lr,
                alpha_lr,
                // CleanRL's fixed alpha is 0.2; a learned one starts at 1.
                alpha_init: self.alpha.unwrap_or(if self.no_autotune { 0.2 } else { 1.0 }),
                autotune: !self.no_autotune,
                target_entropy: None,
                hidden: self.hidden.clone(),
                policy_frequency: self.policy_frequency,
            }),
            AlgoName::SacV1 => Algo::SacV1(v1),
            AlgoName::Reinforce => {
                anyhow::ensure!(self.episode_steps > 0, "--episode-steps must be positive");
                anyhow::ensure!(self.vf_lr > 0.0 && self.vf_lr.is_finite(), "--vf-lr must be positive");
                Algo::Reinforce(crate::candle::reinforce::ReinforceConfig {
                    hidden: self.hidden.clone(),
                    gamma: self.gamma,
                    policy_lr,
                    vf_lr: self.vf_lr,
                    episode_steps: self.episode_steps,
                    normalize_advantages: self.normalize_advantages,
                })
            }
            AlgoName::Tac => Algo::Tac(TacConfig {
                q: self.q,
                form: match self.q_form {
                    QForm::Factorised => LogQForm::Factorised,
                    QForm::Joint => LogQForm::Joint,
                },
                schedule: self.q_schedule.then(QSchedule::default),
                base: VSacConfig { policy_q: if self.tac_min_q { PolicyQ::Min } else { PolicyQ::Q1 }, ..v1 },
            }),
        })
    }
}

/// `learner train --threads`: a count, or `auto`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ThreadCount {
    /// Chosen at start for this machine ([`choose_threads`]).
    Auto,
    /// This many (1: one thread; 2 or more: the twin critics on two threads).
    Fixed(usize),
}

impl ThreadCount {
    /// The count, unless `auto`.
    pub fn fixed(self) -> Option<usize> {
        match self {
            ThreadCount::Auto => None,
            ThreadCount::Fixed(n) => Some(n),
        }
    }
}

impl std::str::FromStr for ThreadCount {
    type Err = String;
    fn from_str(s: &str) -> Result<ThreadCount, String> {
        match s {
            "auto" => Ok(ThreadCount::Auto),
            n => match n.parse::<usize>() {
                Ok(n) if (1..=1024).contains(&n) => Ok(ThreadCount::Fixed(n)),
                _ => Err(format!("{s:?} is not a thread count: 1, 2, ... or auto")),
            },
        }
    }
}

impl std::fmt::Display for ThreadCount {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ThreadCount::Auto => write!(f, "auto"),
            ThreadCount::Fixed(n) => write!(f, "{n}"),
        }
    }
}

impl serde::Serialize for ThreadCount {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for ThreadCount {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<ThreadCount, D::Error> {
        // A count as a JSON number or string, or "auto".
        match serde_json::Value::deserialize(d)? {
            serde_json::Value::Number(n) => n.to_string().parse().map_err(serde::de::Error::custom),
            serde_json::Value::String(s) => s.parse().map_err(serde::de::Error::custom),
            v => Err(serde::de::Error::custom(format!("{v} is not a thread count"))),
        }
    }
}

/// What `--threads` becomes for a `learner train` run on this machine, and why (printed).
///
/// `auto`: one thread where there is one CPU, where `MAXENT_CELLS_PER_MACHINE`
/// (set by `learner experiment`) says other cells take the other cores, or
/// on the candle engine; otherwise 40 timed updates each way at the run's
/// sizes, and two threads where they were at least 10% faster.
pub fn choose_threads(count: ThreadCount, algo: &Algo, dims: (usize, usize), batch_size: usize, engine: &EngineArgs) -> anyhow::Result<(Threads, String)> {
    if let Some(n) = count.fixed() {
        return Ok((threads(n), format!("{n} (--threads {n})")));
    }
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let cells = std::env::var("MAXENT_CELLS_PER_MACHINE").ok().and_then(|v| v.parse::<usize>().ok()).unwrap_or(1).max(1);
    if cpus / cells < 2 {
        return Ok((Threads::One, format!("1 (auto: {cpus} CPUs for {cells} run(s) at once)")));
    }
    if engine.engine != crate::candle::Engine::Fast {
        return Ok((Threads::One, "1 (auto: the candle engine's matmuls use RAYON_NUM_THREADS)".into()));
    }
    if algo.on_policy() {
        return Ok((Threads::One, "1 (auto: REINFORCE's updates are on one thread)".into()));
    }
    let bench = |t: Threads| {
        crate::bench::run(&crate::bench::BenchConfig {
            algo: algo.clone(),
            obs_dim: dims.0,
            act_dim: dims.1,
            batch_size,
            updates: 40,
            warmup: 10,
            seed: 0,
            compute: crate::engine::Compute { engine: engine.engine, device: engine.device, matmul: engine.matmul.resolve().unwrap_or(crate::nn::bf16::Matmul::F32), denormals: engine.denormals, threads: t },
        })
        .map(|r| r.updates_per_s)
    };
    let (one, two) = (bench(Threads::One)?, bench(Threads::TwinCritics)?);
    let ratio = two / one.max(1e-9);
    Ok(if ratio >= 1.1 {
        (Threads::TwinCritics, format!("2 (auto: two threads measured {ratio:.2}x one here)"))
    } else {
        (Threads::One, format!("1 (auto: two threads measured {ratio:.2}x one here, not worth a second core)"))
    })
}

/// `--threads N`: 1 = one thread; 2 or more = the twin critics on two threads
/// (measured faster than splitting each matmul at these sizes).
fn threads(n: usize) -> Threads {
    if n <= 1 {
        Threads::One
    } else {
        Threads::TwinCritics
    }
}

/// `learner train`.
#[derive(Debug, Clone, Args, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainArgs {
    /// Gymnasium id, e.g. Hopper-v5.
    #[arg(long)]
    pub env: String,
    #[command(flatten)]
    pub algo: AlgoArgs,
    /// Total env steps.
    #[arg(long, default_value_t = 1_000_000)]
    pub steps: u64,
    #[command(flatten)]
    pub data: DataArgs,
    /// Evaluate every this many env steps.
    #[arg(long, default_value_t = 10_000)]
    pub eval_every: u64,
    /// Deterministic episodes per evaluation.
    #[arg(long, default_value_t = 5)]
    pub eval_episodes: u32,
    /// Progress line and metrics row every this many env steps.
    #[arg(long, default_value_t = 1_000)]
    pub log_every: u64,
    /// Output directory (metrics.csv, checkpoint, policy.safetensors).
    #[arg(long, default_value = "runs/train")]
    pub out: PathBuf,
    /// Checkpoint every this many env steps (0: at the end only).
    #[arg(long, default_value_t = 0)]
    pub checkpoint_every: u64,
    /// Put the replay buffer in checkpoints (exact resume).
    #[arg(long)]
    pub checkpoint_buffer: bool,
    /// Resume from the checkpoint in this directory.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Threads of the update: 1, 2 (the twin critics on two threads), or
    /// auto: 1 where the machine has one CPU or other cells share it (a
    /// `learner experiment` with a cell per core), else whichever of 1 and 2
    /// a 0.5 s measurement at start finds faster (2 pays on two real cores,
    /// not on two hyper-thread siblings). The choice is printed and recorded;
    /// the update is bit for bit the same either way.
    #[arg(long, default_value_t = ThreadCount::Auto)]
    pub threads: ThreadCount,
    #[command(flatten)]
    pub engine: EngineArgs,
    /// Model XML instead of gymnasium's.
    #[arg(long)]
    pub xml: Option<PathBuf>,
    /// Envs stepped together, a tick (one step of each) at a time; the
    /// updates due after each tick follow it (`--updates-per-step` per env
    /// step). 1: the single-env loop. K ≥ 2: the envs act as the actors of
    /// `learner --lockstep` do (env g: its own action RNG, first reset with
    /// seed + g, the broadcast policy's f32 forward pass), so K = N x E
    /// equals a lockstep run of N actors with E envs each, bit for bit.
    #[arg(long, default_value_t = 1)]
    #[serde(default = "one_env")]
    pub envs: usize,
    /// With --envs ≥ 2: the envs act with a copy of the policy taken every
    /// this many ticks (the weight-sync period of `learner --lockstep`).
    #[arg(long, default_value_t = 1)]
    #[serde(default = "one_tick")]
    pub sync_ticks: u64,
}

fn one_env() -> usize {
    1
}

fn one_tick() -> u64 {
    1
}

/// `--engine` and `--device`, shared by the learner's commands.
#[derive(Debug, Clone, Args, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EngineArgs {
    /// Which engine trains the networks: fast (hand-written on gemm, the fastest on CPU)
    /// or candle (candle autograd: extensible, any candle device). Both take and give the
    /// same checkpoints and policy files.
    #[arg(long, value_enum, default_value_t = crate::candle::Engine::Fast)]
    pub engine: crate::candle::Engine,
    /// The candle engine's device: cpu, cuda:N or metal (cuda and metal need the
    /// learner's `cuda`/`metal` cargo features).
    #[arg(long, default_value = "cpu")]
    pub device: crate::candle::DeviceSpec,
    /// The fast engine's matmuls: f32 (default); bf16 (bf16 operands, fp32 accumulation,
    /// on Intel AMX where the CPU and kernel allow it, else with AVX-512 BF16 where the
    /// CPU has it (AMD Zen 4 and later), else f32 with a warning); amx (AMX or an error);
    /// avx512-bf16 (AVX-512 BF16 or an error); bf16-emulated (bf16 rounding in software
    /// on any CPU: slow, the reference). Weights, Adam and Polyak stay fp32.
    #[arg(long, value_enum, default_value_t = crate::nn::bf16::MatmulMode::F32)]
    pub matmul: crate::nn::bf16::MatmulMode,
    /// Subnormal floats on the threads that train: flush (to zero, FTZ + DAZ on
    /// x86-64: much faster once training makes them) or keep (IEEE gradual underflow).
    #[arg(long, value_enum, default_value_t = crate::fpu::Denormals::Flush)]
    pub denormals: crate::fpu::Denormals,
}

impl EngineArgs {
    /// Refuses a device the chosen engine does not use (clap has parsed the name),
    /// and bf16 matmuls outside the fast engine.
    fn check(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.engine == crate::candle::Engine::Candle || self.device == crate::candle::DeviceSpec::Cpu,
            "--device {} needs --engine candle (the fast engine runs on the CPU)",
            self.device
        );
        anyhow::ensure!(
            self.engine == crate::candle::Engine::Fast || self.matmul == crate::nn::bf16::MatmulMode::F32,
            "--matmul {:?} needs --engine fast (the candle engine runs fp32)",
            self.matmul
        );
        Ok(())
    }

    /// The matmul implementation on this machine (checked; `amx` without AMX is an error).
    fn matmul(&self) -> anyhow::Result<crate::nn::bf16::Matmul> {
        let m = self.matmul.resolve()?;
        if m != crate::nn::bf16::Matmul::F32 {
            tracing::info!(matmul = ?m, "bf16 matmul operands, fp32 accumulation and weights");
        }
        Ok(m)
    }

    /// The compute settings with `threads` (the matmul resolved on this machine).
    fn compute(&self, threads: Threads) -> anyhow::Result<crate::engine::Compute> {
        Ok(crate::engine::Compute { engine: self.engine, device: self.device, matmul: self.matmul()?, denormals: self.denormals, threads })
    }
}

/// `learner export`.
#[derive(Debug, Clone, Args)]
pub struct ExportArgs {
    /// The policy file (`policy.safetensors` of a run, or a checkpoint's export) and the ONNX file to write.
    #[arg(long, num_args = 2, value_names = ["POLICY", "OUT"], required = true)]
    pub onnx: Vec<PathBuf>,
    /// Also output the policy's distribution: `mean` (before the tanh) and `log_std` (clamped), besides `action`.
    #[arg(long)]
    pub distribution: bool,
}

/// `learner export --onnx`: the policy as an ONNX graph ([`crate::onnx`]), written atomically.
fn export(x: ExportArgs) -> anyhow::Result<()> {
    let [policy, out] = &x.onnx[..] else { anyhow::bail!("--onnx takes two paths: POLICY.safetensors OUT.onnx") };
    let bytes = std::fs::read(policy).map_err(|e| anyhow::anyhow!("{}: {e}", policy.display()))?;
    let model = crate::onnx::from_policy_file(&bytes, crate::onnx::OnnxOutputs { distribution: x.distribution }).map_err(|e| anyhow::anyhow!("{}: {e}", policy.display()))?;
    maxent_proto::files::write_atomic(out, &model).map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    println!(
        "wrote {} ({} bytes): ONNX opset {}, input obs [batch, obs_dim], outputs action{}",
        out.display(),
        model.len(),
        crate::onnx::OPSET,
        if x.distribution { ", mean, log_std" } else { "" }
    );
    Ok(())
}

/// `learner bench`'s options.
#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    #[command(flatten)]
    pub algo: AlgoArgs,
    /// Timed updates.
    #[arg(long, default_value_t = 2_000)]
    pub updates: u64,
    /// Observation size (Hopper: 11).
    #[arg(long, default_value_t = 11)]
    pub obs_dim: usize,
    /// Action size (Hopper: 3).
    #[arg(long, default_value_t = 3)]
    pub act_dim: usize,
    /// Minibatch size.
    #[arg(long, default_value_t = 256)]
    pub batch_size: usize,
    /// Matmul threads.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    #[command(flatten)]
    pub engine: EngineArgs,
    /// Print one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `task(stop)` on a 2-worker tokio runtime, `stop` resolving once `shutdown` is set
/// (the distributed learner and `learner router`).
fn until_shutdown<T, F>(shutdown: &std::sync::Arc<AtomicBool>, task: impl FnOnce(std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>) -> F) -> anyhow::Result<T>
where
    F: std::future::Future<Output = anyhow::Result<T>>,
{
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let flag = shutdown.clone();
    let stop = Box::pin(async move {
        while !flag.load(std::sync::atomic::Ordering::Relaxed) {
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
    });
    rt.block_on(task(stop))
}

/// Runs a parsed command line until done or `shutdown`.
pub fn run(cli: Cli, shutdown: &std::sync::Arc<AtomicBool>) -> anyhow::Result<()> {
    let Some(command) = cli.command else {
        let cfg = cli.serve.config()?;
        let summary = until_shutdown(shutdown, |stop| crate::server::run(cfg, stop))?;
        println!("stopped after {} updates; outputs in {}", summary.status.updates, cli.serve.out.display());
        return Ok(());
    };
    match command {
        Command::Certs(c) => certs(c),
        Command::Router(r) => {
            let cfg = r.config()?;
            until_shutdown(shutdown, |stop| crate::router::run(cfg, stop))
        }
        Command::Train(t) => train(t, shutdown),
        Command::Rerun(r) => {
            let (args, note) = rerun_args(&r)?;
            println!("rerun of {} into {}{note}", r.run.display(), args.out.display());
            train(args, shutdown)
        }
        Command::Experiment(e) => experiment(e, shutdown),
        Command::Export(x) => export(x),
        Command::Plot(p) => plot(p),
        Command::Bench(b) => bench(b),
    }
}

/// `learner certs`: the run's CA, the learner's, the routers' and the actors' certificates.
fn certs(c: CertsArgs) -> anyhow::Result<()> {
    let files = crate::certs::make(&crate::certs::CertsConfig {
        out: c.out.clone(),
        learner_names: c.san,
        router_names: c.router_san,
        actor_ids: c.actor_id,
        evaluator_ids: c.evaluator_id,
        shared_actor_cert: c.shared_actor_cert,
        days: c.days,
        ca_days: c.ca_days,
        reuse_ca: c.reuse_ca,
        force: c.force,
    })?;
    println!("wrote {} files to {} (the .key files are private: keep ca.key offline)", files.len(), c.out.display());
    Ok(())
}

/// `learner experiment`: a grid of train runs, resumable.
fn experiment(e: ExperimentArgs, shutdown: &std::sync::Arc<AtomicBool>) -> anyhow::Result<()> {
    if let Some(dir) = &e.status {
        return experiment_status(dir);
    }
    anyhow::ensure!(!e.grid.is_empty(), "learner experiment: a grid file, or --status DIR");
    if e.grid.len() > 1 {
        for (given, flag) in [(e.out.is_some(), "--out"), (e.cell.is_some(), "--cell"), (e.slurm, "--slurm")] {
            anyhow::ensure!(!given, "{flag} takes one grid file ({} given): each grid's output directory is its file's `out` or runs/<name>", e.grid.len());
        }
    }
    if let Some(n) = e.parallel {
        anyhow::ensure!(n >= 1, "--parallel must be at least 1");
    }
    if let Some(n) = e.steps {
        anyhow::ensure!(n >= 1, "--steps must be at least 1");
    }
    let mut grids = Vec::new();
    for path in &e.grid {
        let text = std::fs::read_to_string(path).map_err(|err| anyhow::anyhow!("{}: {err}", path.display()))?;
        let mut grid = crate::experiment::GridFile::parse(&text).map_err(|err| anyhow::anyhow!("{}: {err}", path.display()))?;
        grid.parallel = e.parallel.or(grid.parallel);
        if let Some(o) = &e.out {
            grid.out = Some(o.clone());
        }
        if let Some(n) = e.steps {
            grid.steps = n;
        }
        grids.push(grid);
    }
    let learner = std::env::current_exe()?;
    let grid = &grids[0];
    if let Some(name) = &e.cell {
        let cell = grid.cell(name)?;
        // SIGUSR1: Slurm's warning before the time limit (requeue); SIGTERM: scancel or a preemption (no requeue).
        let requeue = crate::slurm::requeue_signal(shutdown.clone());
        return match crate::experiment::run_one(grid, &cell, &learner, shutdown)? {
            crate::experiment::CellEnd::Done => Ok(()),
            crate::experiment::CellEnd::Stopped if requeue.load(std::sync::atomic::Ordering::Relaxed) => {
                println!("{}", crate::slurm::requeue_this_task()?);
                Ok(())
            }
            crate::experiment::CellEnd::Stopped => {
                println!("stopped by SIGTERM after the cell's checkpoint (not requeued: a cancelled or preempted task; resubmit the grid to go on)");
                Ok(())
            }
            crate::experiment::CellEnd::Failed => anyhow::bail!("cell {name} failed (see its train.log)"),
        };
    }
    if e.slurm {
        let opts = crate::slurm::SlurmOptions { partition: e.partition, time: e.time, cpus_per_cell: e.cpus_per_cell, signal_before_s: e.signal_before, sbatch_args: e.sbatch_arg };
        if let Some(s) = crate::slurm::submit(grid, &learner, &opts)? {
            println!(
                "experiment {}: submitted {} cells as Slurm job array {} (script and task logs in {}); `learner experiment --status {}` follows it",
                grid.name,
                s.cells,
                s.job_id,
                s.dir.display(),
                grid.out_dir().display()
            );
        }
        return Ok(());
    }
    let s = crate::experiment::run_all(&grids, e.parallel, &learner, shutdown)?;
    println!(
        "experiment {}: {} done before, {} finished now ({} resumed), {} failed, {} left",
        grids.iter().map(|g| g.name.as_str()).collect::<Vec<_>>().join(" + "),
        s.skipped,
        s.finished,
        s.resumed,
        s.failed.len(),
        s.stopped
    );
    anyhow::ensure!(s.failed.is_empty(), "cells failed: {}", s.failed.join(" "));
    Ok(())
}

/// `learner experiment --status DIR`.
fn experiment_status(dir: &std::path::Path) -> anyhow::Result<()> {
    let (grid, rows) = crate::experiment::status(dir)?;
    println!("experiment {} in {}: {} env steps a cell", grid.name, dir.display(), grid.steps);
    for r in &rows {
        let ckpt = r.checkpoint.map(|c| format!(", checkpoint at {c}")).unwrap_or_default();
        let eval = r.eval.map(|e| format!(", last eval {e:.1}")).unwrap_or_default();
        println!("{:<12} {:>9}/{} env steps{ckpt}{eval}  {}", r.state, r.steps, grid.steps, r.cell);
    }
    let count = |s: &str| rows.iter().filter(|r| r.state == s).count();
    println!("{} done, {} partial, {} not started", count("done"), count("partial"), count("not started"));
    let ids = crate::slurm::job_ids(dir);
    if !ids.is_empty() {
        match crate::slurm::queue_states(&ids) {
            Some(q) if q.is_empty() => println!("Slurm jobs {}: none in the queue", ids.join(", ")),
            Some(q) => println!("Slurm jobs {} in the queue:\n  {}", ids.join(", "), q.join("\n  ")),
            None => println!("Slurm jobs {} (no squeue on the PATH)", ids.join(", ")),
        }
    }
    Ok(())
}

/// `learner plot`: learning curves and the table at given steps.
fn plot(p: PlotArgs) -> anyhow::Result<()> {
    anyhow::ensure!((64..=8192).contains(&p.width) && (64..=8192).contains(&p.height), "--width and --height must be 64..8192 pixels");
    let references = match &p.reference {
        Some(f) => crate::plot::read_references(f)?,
        None => Vec::new(),
    };
    let cfg = crate::plot::PlotConfig { dirs: p.dirs, out: p.out.clone(), metric: p.metric.clone(), size: (p.width, p.height), title: p.title, at: p.at, bin: p.bin, every: p.every, max_step: p.max_step, references };
    let runs = crate::plot::plot(&cfg)?;
    let rows = crate::plot::table(&runs, &cfg.at);
    let md = crate::plot::markdown(&rows, &cfg.metric);
    if let Some(t) = &p.table {
        let text = if t.extension().is_some_and(|e| e == "md") { md.clone() } else { crate::plot::csv(&rows) };
        std::fs::write(t, text).map_err(|e| anyhow::anyhow!("{}: {e}", t.display()))?;
    }
    print!("{md}");
    println!("wrote {} ({} runs)", p.out.display(), runs.len());
    Ok(())
}

/// `learner bench`: update throughput of one engine.
fn bench(b: BenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(b.batch_size > 0 && b.obs_dim > 0 && b.act_dim > 0, "sizes must be positive");
    b.engine.check()?;
    let algo = b.algo.algo()?;
    anyhow::ensure!(!algo.on_policy(), "learner bench times replay updates; --algo reinforce has none (time it with learner train)");
    let cfg = crate::bench::BenchConfig {
        algo,
        obs_dim: b.obs_dim,
        act_dim: b.act_dim,
        batch_size: b.batch_size,
        updates: b.updates,
        warmup: 50,
        seed: 0,
        compute: b.engine.compute(threads(b.threads))?,
    };
    let r = crate::bench::run(&cfg)?;
    if b.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "{} ({:?} engine): {} updates in {:.2} s = {:.1} updates/s (sample {:.0} us, update {:.0} us, threads {})",
            r.algo, b.engine.engine, r.updates, r.seconds, r.updates_per_s, r.sample_us, r.update_us, b.threads
        );
    }
    Ok(())
}

/// `learner rerun`'s train flags: the recorded ones of `r.run`, into `r.out`,
/// fresh (no resume), with a note on what may keep the rerun from matching.
fn rerun_args(r: &RerunArgs) -> anyhow::Result<(TrainArgs, String)> {
    let path = r.run.join("meta.json");
    let text = std::fs::read_to_string(&path).map_err(|e| anyhow::anyhow!("{}: {e} (a run directory of learner train holds meta.json)", path.display()))?;
    let meta: std::collections::BTreeMap<String, String> = serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let recorded = meta.get("train.args").ok_or_else(|| {
        anyhow::anyhow!("{} records no train.args: it was written by a learner older than `learner rerun` (or by the distributed learner); its flags are not known", path.display())
    })?;
    let mut args: TrainArgs = serde_json::from_str(recorded).map_err(|e| anyhow::anyhow!("{}: train.args: {e}", path.display()))?;
    anyhow::ensure!(
        r.out.canonicalize().ok().is_none() || r.out.canonicalize().ok() != r.run.canonicalize().ok(),
        "--out {} is the run being repeated: give the rerun its own directory",
        r.out.display()
    );
    args.out = r.out.clone();
    args.resume = None;
    if let Some(steps) = r.steps {
        anyhow::ensure!(steps >= 1, "--steps must be at least 1");
        args.steps = steps;
    }
    let mut notes = Vec::new();
    let built = crate::provenance::build();
    if let Some(b) = meta.get("provenance.build").and_then(|b| serde_json::from_str::<serde_json::Value>(b).ok()) {
        if b["commit"] != built.commit || b["dirty"] != "false" || built.dirty != "false" {
            notes.push(format!("recorded by commit {} (dirty: {}), this binary is {} (dirty: {})", b["commit"], b["dirty"], built.commit, built.dirty));
        }
    }
    let segments = std::fs::read_to_string(r.run.join("provenance.jsonl")).map(|t| t.lines().count()).unwrap_or(1);
    if segments > 1 {
        notes.push(format!("the run was resumed {} times: each resume restarts the running episode, a rerun runs straight through", segments - 1));
    }
    let note = if notes.is_empty() { String::new() } else { format!(" (it may differ: {})", notes.join("; ")) };
    Ok((args, note))
}

/// `learner train`.
fn train(t: TrainArgs, shutdown: &AtomicBool) -> anyhow::Result<()> {
    let recorded_args = Some(serde_json::value::to_raw_value(&t)?);
    let mut cfg = crate::train::TrainConfig::new(&t.env, t.algo.algo()?);
    cfg.recorded_args = recorded_args;
    t.data.check()?;
    anyhow::ensure!(t.log_every > 0, "--log-every must be positive");
    cfg.model = t.xml.map(maxent_env::ModelSource::File).unwrap_or_default();
    cfg.total_steps = t.steps;
    cfg.seed = t.data.seed;
    cfg.start_steps = t.data.start_steps;
    cfg.updates_per_step = t.data.updates_per_step;
    cfg.n_step = t.data.n_step;
    cfg.envs = t.envs;
    cfg.normalize_obs = t.data.normalize_obs();
    cfg.sync_ticks = t.sync_ticks;
    cfg.batch_size = t.data.batch_size;
    cfg.buffer_size = t.data.buffer_size;
    cfg.sampler = t.data.sampler();
    cfg.eval_every = t.eval_every;
    cfg.eval_episodes = t.eval_episodes;
    cfg.log_every = t.log_every;
    cfg.out_dir = t.out;
    cfg.checkpoint_every = t.checkpoint_every;
    cfg.checkpoint_buffer = t.checkpoint_buffer;
    cfg.resume = t.resume;
    let spec = maxent_proto::EnvSpec::lookup(&t.env)?;
    let (chosen, why) = choose_threads(t.threads, &cfg.algo, (spec.obs_dim, spec.act_dim), t.data.batch_size, &t.engine)?;
    println!("threads: {why}");
    t.engine.check()?;
    cfg.compute = t.engine.compute(chosen)?;
    let mut trainer = crate::train::Trainer::new(cfg)?;
    let evals = trainer.run(shutdown)?;
    if let Some(e) = evals.last() {
        println!("final deterministic evaluation at step {}: {:.2}", e.step, e.mean_return);
    }
    println!("outputs in {}", trainer.cfg.out_dir.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        algo: AlgoArgs,
    }

    fn algo(args: &[&str]) -> anyhow::Result<Algo> {
        Flags::try_parse_from(std::iter::once("learner").chain(args.iter().copied()))?.algo.algo()
    }

    /// `--lr` sets every rate not given its own; each of `--q-lr`,
    /// `--policy-lr`, `--alpha-lr` reaches its network (SAC v1/TAC's V takes
    /// the critics'); a rate a run has no network for is refused, naming it.
    #[test]
    fn lr_sets_every_rate_not_given_its_own() {
        let v2 = |args: &[&str]| match algo(args).unwrap() {
            Algo::Sac(c) => (c.q_lr, c.policy_lr, c.alpha_lr),
            other => panic!("{other:?}"),
        };
        assert_eq!(v2(&[]), (3e-4, 3e-4, 3e-4));
        assert_eq!(v2(&["--lr", "1e-3"]), (1e-3, 1e-3, 1e-3));
        assert_eq!(v2(&["--lr", "1e-3", "--q-lr", "2e-3"]), (2e-3, 1e-3, 1e-3));
        assert_eq!(v2(&["--q-lr", "1e-3", "--alpha-lr", "1e-3"]), (1e-3, 3e-4, 1e-3), "CleanRL's");
        assert_eq!(v2(&["--policy-lr", "5e-4"]), (3e-4, 5e-4, 3e-4));
        match algo(&["--algo", "sac-v1", "--lr", "1e-3", "--q-lr", "2e-3"]).unwrap() {
            Algo::SacV1(c) => assert_eq!((c.q_lr, c.v_lr, c.policy_lr), (2e-3, 2e-3, 1e-3)),
            other => panic!("{other:?}"),
        }
        for (args, flag) in [
            (&["--algo", "sac-v1", "--alpha-lr", "1e-3"][..], "--alpha-lr"),
            (&["--no-autotune", "--alpha-lr", "1e-3"][..], "--alpha-lr"),
            (&["--algo", "reinforce", "--q-lr", "1e-3"][..], "--q-lr"),
            (&["--q-lr", "0"][..], "--q-lr"),
            (&["--policy-lr", "nan"][..], "--policy-lr"),
            (&["--lr=-1"][..], "--lr"),
        ] {
            let e = format!("{:#}", algo(args).err().unwrap_or_else(|| panic!("{args:?} accepted")));
            assert!(e.contains(flag), "{args:?}: {e}");
        }
    }

    /// Every committed grid (`experiments/*.toml`) parses, and each of its
    /// cells' `learner train` command lines parses and checks out: the
    /// algorithm and its rates, the data flags, the engine, the env's name.
    /// A typo in a grid fails CI here, not hours into the protocol.
    #[test]
    fn every_committed_grid_gives_cells_that_learner_train_accepts() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
        let (mut grids, mut cells) = (0, 0);
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_none_or(|e| e != "toml") {
                continue;
            }
            let grid = crate::experiment::GridFile::parse(&std::fs::read_to_string(&path).unwrap()).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            for cell in grid.cells().unwrap_or_else(|e| panic!("{}: {e}", path.display())) {
                let args = grid.train_args(&cell, std::path::Path::new("cell-dir")).unwrap();
                let what = format!("{}, cell {}: learner {}", path.display(), cell.name(), args.join(" "));
                let cli = Cli::try_parse_from(std::iter::once("learner".to_string()).chain(args.iter().cloned())).unwrap_or_else(|e| panic!("{what}: {e}"));
                let Some(Command::Train(t)) = cli.command else { panic!("{what}: not `learner train`") };
                let checked = t.algo.algo().and_then(|_| t.data.check()).and_then(|()| t.engine.check());
                checked.and_then(|()| Ok(maxent_proto::EnvSpec::lookup(&t.env)?)).unwrap_or_else(|e| panic!("{what}: {e:#}"));
                cells += 1;
            }
            grids += 1;
        }
        assert!(grids >= 10 && cells >= 100, "{grids} grids, {cells} cells in {}", dir.display());
    }
}
