//! `learner bench`: updates per second of one algorithm at given sizes on
//! synthetic data (Hopper sizes by default: obs 11, act 3, batch 256,
//! 256 x 256 hidden), the number the PyTorch comparison script matches.
use std::time::Instant;

use rand::{Rng, SeedableRng};

use crate::agent::{Agent, Algo};
use crate::replay::ReplayBuffer;

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    pub algo: Algo,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Minibatch size, transitions.
    pub batch_size: usize,
    /// Timed updates (after `warmup` untimed ones).
    pub updates: u64,
    pub warmup: u64,
    pub seed: u64,
    /// How the update computes: engine, device, matmuls, subnormals, threads.
    pub compute: crate::engine::Compute,

}

/// The measurement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchResult {
    pub algo: String,
    /// The matmul implementation that ran: `F32`, `Amx` or `Bf16Emulated`.
    pub matmul: String,
    /// Whether the timed updates ran with subnormals flushed (read on the benchmark's thread).
    pub denormals_flushed: bool,
    pub updates: u64,
    pub seconds: f64,
    pub updates_per_s: f64,
    /// Mean time of the minibatch sampling, in microseconds per update.
    pub sample_us: f64,
    /// Mean time of the update itself, in microseconds.
    pub update_us: f64,
}

/// Runs the benchmark.
pub fn run(cfg: &BenchConfig) -> anyhow::Result<BenchResult> {
    let _fp = crate::fpu::scoped(cfg.compute.denormals);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let (o, a) = (cfg.obs_dim, cfg.act_dim);
    let mut replay = ReplayBuffer::new(10_000, o, a)?;
    for _ in 0..10_000 {
        let obs: Vec<f32> = (0..o).map(|_| rng.random_range(-1.0..1.0)).collect();
        let next: Vec<f32> = (0..o).map(|_| rng.random_range(-1.0..1.0)).collect();
        let act: Vec<f32> = (0..a).map(|_| rng.random_range(-1.0..1.0)).collect();
        replay.push(&obs, &act, rng.random_range(-1.0..1.0), &next, rng.random_bool(0.01))?;
    }
    let mut agent = Agent::for_compute(&cfg.compute, &cfg.algo, o, a, cfg.seed)?;
    let mut batch = Default::default();
    for _ in 0..cfg.warmup {
        replay.sample_into(cfg.batch_size, &mut rng, &mut batch);
        agent.update(&batch)?;
    }
    let (mut t_sample, mut t_update) = (0.0, 0.0);
    let start = Instant::now();
    for _ in 0..cfg.updates {
        let t0 = Instant::now();
        replay.sample_into(cfg.batch_size, &mut rng, &mut batch);
        let t1 = Instant::now();
        agent.update(&batch)?;
        t_sample += (t1 - t0).as_secs_f64();
        t_update += t1.elapsed().as_secs_f64();
    }
    let secs = start.elapsed().as_secs_f64();
    let denormals_flushed = crate::fpu::flushing();
    let n = cfg.updates.max(1) as f64;
    Ok(BenchResult {
        algo: cfg.algo.name().to_string(),
        matmul: format!("{:?}", cfg.compute.matmul),
        denormals_flushed,
        updates: cfg.updates,
        seconds: secs,
        updates_per_s: cfg.updates as f64 / secs,
        sample_us: t_sample / n * 1e6,
        update_us: t_update / n * 1e6,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fast::sac_v2::SacV2Config;

    /// `--denormals` reaches the thread that runs the timed updates, and the
    /// caller's mode is back afterwards.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_timed_updates_run_in_the_asked_subnormal_mode() {
        let before = crate::fpu::state();
        for (mode, flushed) in [(crate::fpu::Denormals::Flush, true), (crate::fpu::Denormals::Keep, false)] {
            let cfg = BenchConfig {
                algo: Algo::Sac(SacV2Config::default()),
                obs_dim: 3,
                act_dim: 1,
                batch_size: 8,
                updates: 2,
                warmup: 1,
                seed: 0,
                compute: crate::engine::Compute { denormals: mode, ..Default::default() },
            };
            let r = run(&cfg).unwrap();
            assert_eq!(r.denormals_flushed, flushed, "{mode:?}");
            assert_eq!(crate::fpu::state(), before, "{mode:?}: the caller's mode is restored");
        }
    }
}
