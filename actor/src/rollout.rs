//! `actor rollout`: run episodes, print their returns, optionally record them;
//! `actor replay`: re-simulate a recording and report the differences.
use std::path::PathBuf;

use anyhow::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use maxent_env::{Env, EnvOptions, ModelSource};
use maxent_env::record::{replay, Recording};
use crate::video::{VideoConfig, VideoWriter};

/// Options of `actor rollout`.
#[derive(Debug, Clone)]
pub struct RolloutConfig {
    /// Gymnasium id, e.g. `Hopper-v5`.
    pub env: String,
    /// Model XML (default: gymnasium's own).
    pub model: ModelSource,
    /// Episodes to run.
    pub episodes: u32,
    /// Seed of the first reset and of the random actions.
    pub seed: u64,
    /// Where to write the `.npz` recording, if anywhere.
    pub record: Option<PathBuf>,
    /// Act deterministically with this policy file (default: uniform-random actions).
    pub policy: Option<PathBuf>,
    /// Render the episodes into this video, if anywhere.
    pub video: Option<VideoConfig>,
}

/// One finished episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeSummary {
    pub episode_return: f64,
    pub length: u32,
    pub terminated: bool,
    pub unstable: bool,
}

/// Uniform-random actions in the env's bounds (gymnasium's `Box.sample`
/// distribution, from a seeded stream).
pub struct RandomPolicy {
    rng: ChaCha8Rng,
    low: Vec<f32>,
    high: Vec<f32>,
}

impl RandomPolicy {
    /// A policy for `env`'s action bounds, seeded by `seed`.
    pub fn new(low: &[f32], high: &[f32], seed: u64) -> RandomPolicy {
        // A stream distinct from the env's reset noise, still a function of the seed.
        RandomPolicy { rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6163_7469_6f6e_7321), low: low.to_vec(), high: high.to_vec() }
    }
    /// One action into `out`.
    pub fn sample_into(&mut self, out: &mut Vec<f32>) {
        out.clear();
        for (&lo, &hi) in self.low.iter().zip(&self.high) {
            out.push(self.rng.random_range(lo..=hi));
        }
    }
}

/// Runs the episodes and returns their summaries (writing the recording if asked).
pub fn rollout(cfg: &RolloutConfig) -> anyhow::Result<Vec<EpisodeSummary>> {
    let mut env = Env::make_with(&EnvOptions { id: cfg.env.clone(), model: cfg.model.clone() })?;
    let spec = env.spec().clone();
    let mut random = RandomPolicy::new(&spec.act_low, &spec.act_high, cfg.seed);
    let net = match &cfg.policy {
        Some(p) => {
            let net = maxent_proto::policy::PolicyNet::load(p, &spec)?;
            Some(net)
        }
        None => None,
    };
    let mut rec = Recording::new(&env, cfg.seed);
    let mut video: Option<VideoWriter> = None;
    let mut out = Vec::new();
    let (mut action, mut obs) = (Vec::new(), Vec::new());
    for ep in 0..cfg.episodes {
        let reset_obs = env.reset(if ep == 0 { Some(cfg.seed) } else { None });
        rec.begin_episode(&env, &reset_obs);
        if let Some(v) = &cfg.video {
            // The viewer is made at the first frame, as gymnasium's is at
            // its first render (after the first reset): that is where its
            // camera takes the geoms' median.
            if video.is_none() {
                video = Some(VideoWriter::new(&env, v.clone())?);
            }
        }
        if let Some(v) = video.as_mut() {
            v.capture(&mut env)?;
        }
        let mut summary = EpisodeSummary { episode_return: 0.0, length: 0, terminated: false, unstable: false };
        loop {
            match &net {
                Some(n) => {
                    let o: Vec<f32> = env.obs().iter().map(|&x| x as f32).collect();
                    action = n.act(&o, 1, None)?.1;
                }
                None => random.sample_into(&mut action),
            }
            let s = env.step(&action)?;
            env.obs_into(&mut obs);
            rec.push_step(&action, &obs, &s);
            if let Some(v) = video.as_mut() {
                v.capture(&mut env)?;
            }
            summary.episode_return += s.reward;
            summary.length += 1;
            if s.terminated || s.truncated {
                summary.terminated = s.terminated;
                summary.unstable = s.unstable;
                break;
            }
        }
        out.push(summary);
    }
    if let Some(p) = &cfg.record {
        rec.save(p).with_context(|| format!("writing {}", p.display()))?;
    }
    if cfg.video.is_some() && video.is_none() {
        anyhow::bail!("no episode to record (--episodes 0): no video written");
    }
    if let Some(v) = video {
        let path = v.path().to_path_buf();
        let frames = v.finish()?;
        tracing::info!(frames, path = %path.display(), "video written");
    }
    Ok(out)
}

/// Options of `actor replay`.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    /// The recording to replay (from `rollout --record` or gymnasium).
    pub input: PathBuf,
    /// Where to write what this env produced, if anywhere.
    pub output: Option<PathBuf>,
    /// Model XML (default: gymnasium's own).
    pub model: ModelSource,
}

/// Replays a recording; returns the differences.
pub fn replay_file(cfg: &ReplayConfig) -> anyhow::Result<maxent_env::record::Diff> {
    let rec = Recording::load(&cfg.input).with_context(|| format!("reading {}", cfg.input.display()))?;
    let mut env = Env::make_with(&EnvOptions { id: rec.env_id.clone(), model: cfg.model.clone() })?;
    let (ours, diff) = replay(&mut env, &rec)?;
    if let Some(p) = &cfg.output {
        ours.save(p).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(diff)
}
