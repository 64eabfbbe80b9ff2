//! The `actor` command line.
use std::path::PathBuf;

use clap::{Parser, Subcommand};

use crate::bench::{bench_env, BenchConfig};
use maxent_env::ModelSource;
use crate::rollout::{replay_file, rollout, ReplayConfig, RolloutConfig};

/// maxent actor: Gymnasium-exact MuJoCo environments.
///
/// With no subcommand it is a distributed actor:
/// `actor --connect tcp/HOST:7447 [--envs 4] [--seed S] [--eval]`.
#[derive(Debug, Parser)]
#[command(name = "actor", version, about, args_conflicts_with_subcommands = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    #[command(flatten)]
    pub actor: ActorArgs,
}

impl Cli {
    /// Process-wide settings; call before any thread starts. candle's CPU
    /// matmuls ask how many threads to split over on *every* call: without
    /// `RAYON_NUM_THREADS` candle 0.11 counts the physical cores by reading
    /// and parsing `/proc/cpuinfo` each time, three times per env step of a
    /// policy (measured: `strace -e openat` on an actor). An actor's matmuls
    /// are a few rows (`--envs`) by 256, too small to split, and several
    /// actors share a host: unless the variable is set, it is set to 1.
    pub fn configure_process(&self) {
        if let Some(v) = rayon_threads(std::env::var_os("RAYON_NUM_THREADS")) {
            std::env::set_var("RAYON_NUM_THREADS", v);
        }
    }
}

/// What `RAYON_NUM_THREADS` is set to, given what it is: 1 when unset or
/// empty, nothing (left as it is) when set.
pub fn rayon_threads(current: Option<std::ffi::OsString>) -> Option<&'static str> {
    match current {
        Some(v) if !v.is_empty() => None,
        _ => Some("1"),
    }
}

/// The distributed actor's options.
#[derive(Debug, Clone, clap::Args)]
pub struct ActorArgs {
    #[command(flatten)]
    pub zenoh: maxent_net::ZenohArgs,
    /// Run name: keys live under maxent/<run>/.
    #[arg(long, default_value = "default", env = "MAXENT_RUN")]
    pub run: String,
    /// Actor id (default: host name and process id). With `--tls`, the id
    /// of this process's own certificate (`actor-<id>.pem`).
    #[arg(long, env = "MAXENT_ACTOR_ID")]
    pub id: Option<String>,
    /// Envs stepped by this actor.
    #[arg(long, default_value_t = 1, env = "MAXENT_ACTOR_ENVS")]
    pub envs: usize,
    /// Threads stepping the envs.
    #[arg(long, default_value_t = 1)]
    pub env_threads: usize,
    /// Seed (default: the run's seed mixed with a hash of the id).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run deterministic evaluation episodes (one per new policy version) instead of collecting.
    #[arg(long)]
    pub eval: bool,
    /// Transitions per published batch.
    #[arg(long, default_value_t = 64)]
    pub batch_size: usize,
    /// Batches kept while the learner is away (the oldest are dropped, and counted); with flow
    /// control (--max-unacked > 0) at most that many are ever unacknowledged, so this bound is for --max-unacked 0.
    #[arg(long, default_value_t = 4096)]
    pub outbox: usize,
    /// Flow control: batches in flight (sent, not yet acknowledged by the learner) beyond which
    /// the actor waits; bounds what a slow link (a WAN) holds when the rate limiter pauses. 0: no limit.
    #[arg(long, default_value_t = 16)]
    pub max_unacked: usize,
    /// MiB of batches kept while the learner is away (whichever of --outbox and this is hit first).
    #[arg(long, default_value_t = 128)]
    pub outbox_mib: usize,
    /// Seconds without a word from the learner (its control every 200 ms, its
    /// liveliness, an info reply) after which the actor closes its zenoh session
    /// and opens a new one (a new zenoh id: a learner still holding the old,
    /// half-dead transport cannot swallow the new link). 0: never.
    #[arg(long, default_value_t = 20.0)]
    pub relink_after_s: f64,
    /// Write counters as JSON to this file every second.
    #[arg(long)]
    pub status: Option<PathBuf>,
    /// Use this model XML instead of gymnasium's.
    #[arg(long)]
    pub xml: Option<PathBuf>,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run episodes (uniform-random actions) and print each return and length.
    Rollout(RolloutArgs),
    /// Re-simulate a recording from its states and actions and print the largest differences.
    Replay(ReplayArgs),
    /// Benchmark one env, single-threaded: `Env::step` steps/s (uniform-random
    /// actions, resets counted in) and bare `mj_step` x frame_skip steps/s.
    BenchEnv(BenchEnvArgs),
}

/// `actor rollout`'s options.
#[derive(Debug, Clone, clap::Args)]
pub struct RolloutArgs {
    /// Gymnasium id, e.g. Hopper-v5.
    #[arg(long)]
    pub env: String,
    /// Number of episodes.
    #[arg(long, default_value_t = 1)]
    pub episodes: u32,
    /// Seed of the first reset and of the actions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write a recording (.npz, see the README) to this file.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Act with this policy (a policy.safetensors from the learner), deterministically.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Use this model XML instead of gymnasium's.
    #[arg(long)]
    pub xml: Option<PathBuf>,
    /// Render the episodes offscreen into this video: .gif, or .mp4 (needs ffmpeg).
    /// One frame after each reset and each step, at the env's frame rate (1/dt).
    #[arg(long)]
    pub video: Option<PathBuf>,
    /// Video frame size, WIDTHxHEIGHT in pixels (gymnasium's: 480x480).
    #[arg(long, default_value = "480x480", value_parser = parse_size)]
    pub video_size: (u32, u32),
    /// Keep every N-th frame (a GIF frame lasts at least 20 ms: use 3 for Hopper's 8 ms steps).
    #[arg(long, default_value_t = 1)]
    pub video_stride: u32,
    /// Camera: gymnasium (its default camera, fixed) or track (follows the torso).
    #[arg(long, default_value = "gymnasium")]
    pub camera: crate::video::CameraMode,
}

/// `actor replay`'s options.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The recording (.npz).
    #[arg(long)]
    pub input: PathBuf,
    /// Write this env's own trajectory (same format) here.
    #[arg(long)]
    pub output: Option<PathBuf>,
    /// Use this model XML instead of gymnasium's.
    #[arg(long)]
    pub xml: Option<PathBuf>,
    /// Fail (exit 1) if any difference exceeds this.
    #[arg(long)]
    pub tolerance: Option<f64>,
}

/// `actor bench-env`'s options.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchEnvArgs {
    /// Gymnasium id, e.g. Hopper-v5.
    #[arg(long)]
    pub env: String,
    /// Timed env steps (the bare loop runs as many).
    #[arg(long, default_value_t = 20_000)]
    pub steps: usize,
    /// Seed of the first reset and of the actions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print one JSON line instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `--relink-after-s`: finite and >= 0 (0 turns the watchdog off); at least 1 s otherwise.
fn relink_after(s: f64) -> anyhow::Result<Option<std::time::Duration>> {
    anyhow::ensure!(s.is_finite() && (s == 0.0 || (1.0..=86_400.0).contains(&s)), "--relink-after-s must be 0 (off) or between 1 and 86400 seconds, got {s}");
    Ok((s > 0.0).then(|| std::time::Duration::from_secs_f64(s)))
}

fn model(xml: Option<PathBuf>) -> ModelSource {
    xml.map(ModelSource::File).unwrap_or_default()
}

/// Runs a parsed command line; the distributed actor stops when `shutdown` is set.
pub fn run(cli: Cli, shutdown: std::sync::Arc<std::sync::atomic::AtomicBool>) -> anyhow::Result<()> {
    match cli.command {
        None => serve(cli.actor, shutdown),
        Some(Command::Rollout(r)) => rollout_command(r),
        Some(Command::Replay(r)) => replay_command(r),
        Some(Command::BenchEnv(b)) => bench_env_command(b),
    }
}

/// The distributed actor's configuration from its flags.
pub fn actor_config(a: ActorArgs) -> anyhow::Result<crate::actor::ActorConfig> {
    // An actor is a zenoh client of its learner unless told otherwise: one
    // session to the learner, no listening port, no mesh with other actors.
    let args = maxent_net::ZenohArgs { mode: Some(a.zenoh.mode.unwrap_or(maxent_net::Mode::Client)), ..a.zenoh.clone() };
    let mut zenoh = zenoh::Config::try_from(&args)?;
    let mut verifier = None;
    match &a.zenoh.tls {
        Some(dir) => {
            maxent_net::secure_actor(&mut zenoh, dir, a.id.as_deref(), a.eval)?;
            let path = dir.join(maxent_proto::sign::VERIFYING_KEY_FILE);
            match std::fs::read_to_string(&path) {
                Ok(text) => verifier = Some(maxent_proto::sign::Verifier::from_text(&text, &a.run)?),
                Err(_) => tracing::warn!(dir = %dir.display(), "no {}: the learner's messages are not checked end to end (anything between it and this actor is trusted)", maxent_proto::sign::VERIFYING_KEY_FILE),
            }
        }
        None => tracing::warn!("plain zenoh (no --tls): messages are not authenticated; see README, Security"),
    }
    // A client's open blocks until it connects: each try is bounded (10 s: TCP,
    // TLS and zenoh's handshake over a long WAN), and the actor tries again.
    zenoh
        .insert_json5("connect/timeout_ms", "{ router: -1, peer: -1, client: 10000 }")
        .map_err(|e| anyhow::anyhow!("zenoh configuration: {e}"))?;
    Ok(crate::actor::ActorConfig {
        zenoh,
        run: a.run,
        id: a.id,
        envs: a.envs,
        env_threads: a.env_threads,
        seed: a.seed,
        eval: a.eval,
        batch_size: a.batch_size,
        outbox_capacity: a.outbox,
        max_unacked: a.max_unacked,
        outbox_bytes: a.outbox_mib.saturating_mul(1 << 20),
        relink_after: relink_after(a.relink_after_s)?,
        model: model(a.xml),
        status_file: a.status,
        verifier,
    })
}

/// `actor --connect ...`: the distributed actor until `shutdown`.
fn serve(a: ActorArgs, shutdown: std::sync::Arc<std::sync::atomic::AtomicBool>) -> anyhow::Result<()> {
    let cfg = actor_config(a)?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
    rt.block_on(crate::actor::run(cfg, maxent_net::signals::until_set(shutdown, std::time::Duration::from_millis(200))))?;
    Ok(())
}

/// `actor rollout`: episodes with random actions or a policy; recordings and videos.
fn rollout_command(r: RolloutArgs) -> anyhow::Result<()> {
    let RolloutArgs { env, episodes, seed, record, policy, xml, video, video_size, video_stride, camera } = r;
    let video = video.map(|path| crate::video::VideoConfig {
        path,
        width: video_size.0,
        height: video_size.1,
        stride: video_stride,
        camera,
    });
    let cfg = RolloutConfig { env, model: model(xml), episodes, seed, record, policy, video };
    for (i, ep) in rollout(&cfg)?.iter().enumerate() {
        println!(
            "episode {i}: return {:.6} length {}{}{}",
            ep.episode_return,
            ep.length,
            if ep.terminated { " terminated" } else { "" },
            if ep.unstable { " unstable" } else { "" }
        );
    }
    if let Some(p) = &cfg.record {
        println!("recorded to {}", p.display());
    }
    if let Some(v) = &cfg.video {
        println!("video written to {}", v.path.display());
    }
    Ok(())
}

/// `actor replay`: re-simulates a recording and prints the largest differences.
fn replay_command(r: ReplayArgs) -> anyhow::Result<()> {
    let ReplayArgs { input, output, xml, tolerance } = r;
    let d = replay_file(&ReplayConfig { input, output, model: model(xml) })?;
    println!(
        "max |diff|: reset_obs {:e} obs {:e} reward {:e}; terminated mismatches {}, truncated mismatches {}",
        d.reset_obs, d.obs, d.reward, d.terminated, d.truncated
    );
    if let Some(t) = tolerance {
        anyhow::ensure!(d.max() <= t, "replay differs by more than {t:e}");
    }
    Ok(())
}

/// `actor bench-env`: one env's steps/s against bare `mj_step`.
fn bench_env_command(b: BenchEnvArgs) -> anyhow::Result<()> {
    let BenchEnvArgs { env, steps, seed, json } = b;
    let b = bench_env(&BenchConfig { env, steps, seed })?;
    if json {
        println!("{}", b.to_json());
    } else {
        println!(
            "{}: {} steps, {} episodes, frame_skip {}, rates in {} time\n  env (step + obs, resets in): {:.0} steps/s\n  env, resets left out:        {:.0} steps/s\n  bare mj_step x {}:            {:.0} steps/s\n  env overhead: {:.1}% per step (median over chunks; {:.1}% from totals, {:.1}% with resets){}",
            b.env,
            b.steps,
            b.episodes,
            b.frame_skip,
            b.clock,
            b.env_sps(),
            b.env_step_sps(),
            b.frame_skip,
            b.bare_sps(),
            b.overhead_pct,
            b.overhead_total_pct(),
            b.overhead_with_resets_pct(),
            if b.same_trajectory { "" } else { "\n  WARNING: the bare loop's trajectory diverged from the env's" }
        );
    }
    Ok(())
}

/// `WIDTHxHEIGHT`, e.g. `480x480`.
fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT (e.g. 480x480)"))?;
    let n = |v: &str| v.trim().parse::<u32>().map_err(|e| format!("{s:?} is not WIDTHxHEIGHT: {e}"));
    Ok((n(w)?, n(h)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An actor's candle matmuls run on one thread unless the user chose
    /// otherwise; a chosen value is kept.
    #[test]
    fn rayon_threads_default_to_one_and_a_users_choice_stays() {
        assert_eq!(rayon_threads(None), Some("1"));
        assert_eq!(rayon_threads(Some("".into())), Some("1"));
        assert_eq!(rayon_threads(Some("4".into())), None);
    }
}
