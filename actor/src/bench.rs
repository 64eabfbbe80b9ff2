//! `actor bench-env`: single-threaded env steps per second, and the env's
//! overhead over bare MuJoCo stepping. A benchmark, not a test
//! (`scripts/bench-env.sh` runs it against gymnasium and raw Python MuJoCo).
//!
//! Two loops run on the same model, alternating in chunks so that machine
//! noise hits both alike:
//! - **env**: [`Env::step`] plus [`Env::obs_into`] (what an actor needs each
//!   step), with uniform-random `f32` actions pre-generated from a seeded
//!   stream; a finished episode is reset ([`Env::reset`]) before the next
//!   step, and that reset time is counted in (and also reported apart).
//! - **bare**: on a second `MjData` of the same model, `ctrl = action` and
//!   `mj_step` x frame_skip, nothing else (no `mj_rnePostConstraint`, obs,
//!   reward or checks). It replays the env's trajectory exactly: where the env
//!   started an episode, the bare loop does `mj_resetData` and copies the
//!   episode's initial `qpos`/`qvel` (the copy is timed apart), so both loops
//!   simulate the same states and the difference is the env's own cost.
//!   [`EnvBench::same_trajectory`] checks the two stayed bitwise equal.
//!
//! The overhead is the median over chunk pairs (see [`CHUNKS`]).
//!
//! Times are this thread's CPU time where the OS gives it (Linux:
//! `CLOCK_THREAD_CPUTIME_ID`), so that time spent descheduled by other
//! processes on a shared machine does not count; wall time otherwise
//! ([`EnvBench::clock`]). Wall-clock totals are reported too. Cache sharing
//! with other processes still shows, so compare rates within one run only.
use std::time::Instant;

use anyhow::Context;
use mujoco_rs::prelude::*;

use maxent_env::Env;
use crate::rollout::RandomPolicy;

/// Options of [`bench_env`].
#[derive(Debug, Clone)]
pub struct BenchConfig {
    /// Gymnasium id, e.g. `Hopper-v5`.
    pub env: String,
    /// Timed env steps (each loop runs this many; at least 1).
    pub steps: usize,
    /// Seed of the first reset and of the actions.
    pub seed: u64,
}

/// Actions pre-generated at most (they are cycled beyond this), so memory stays
/// bounded for long runs: `ACTION_POOL * act_dim * 4` bytes.
pub const ACTION_POOL: usize = 100_000;

/// Loops alternate in this many chunks (fewer when `steps` is smaller, so
/// that a chunk has at least [`MIN_CHUNK`] steps). Short chunks keep each env
/// chunk and its bare twin close in time, so a burst of load from another
/// process lands on one pair, which the median in
/// [`EnvBench::overhead_pct`] then discards.
pub const CHUNKS: usize = 200;

/// The fewest env steps in a chunk.
pub const MIN_CHUNK: usize = 20;

/// What [`bench_env`] measured. Times are seconds of [`EnvBench::clock`].
#[derive(Debug, Clone, PartialEq)]
pub struct EnvBench {
    /// Gymnasium id.
    pub env: String,
    /// The clock of the times: `"thread_cpu"` (this thread's CPU time) or `"wall"`.
    pub clock: &'static str,
    /// `mj_step` calls per env step.
    pub frame_skip: usize,
    /// Timed env steps (each loop).
    pub steps: usize,
    /// Episodes started in the timed env loop (resets, including the first).
    pub episodes: usize,
    /// Seconds in the env loop (steps, observations and resets).
    pub env_s: f64,
    /// Of [`EnvBench::env_s`], seconds in [`Env::reset`].
    pub env_reset_s: f64,
    /// Seconds in the bare loop (`mj_step` x frame_skip and state restores).
    pub bare_s: f64,
    /// Of [`EnvBench::bare_s`], seconds restoring episode starts (`mj_resetData` + copy).
    pub bare_restore_s: f64,
    /// Wall-clock seconds of the env loop (for reference: includes time descheduled).
    pub env_wall_s: f64,
    /// Wall-clock seconds of the bare loop.
    pub bare_wall_s: f64,
    /// The env's per-step overhead over bare `mj_step` x frame_skip, in
    /// percent: the median over chunks of `env / bare - 1`, each with its
    /// resets (restores) left out. Robust to load bursts from other processes.
    pub overhead_pct: f64,
    /// The bare loop's state equalled the env's, bitwise, at every chunk end.
    pub same_trajectory: bool,
}

impl EnvBench {
    /// Env steps per second, resets included.
    pub fn env_sps(&self) -> f64 {
        self.steps as f64 / self.env_s
    }
    /// Env steps per second, reset time left out.
    pub fn env_step_sps(&self) -> f64 {
        self.steps as f64 / (self.env_s - self.env_reset_s)
    }
    /// Bare `mj_step` x frame_skip per second, restores left out.
    pub fn bare_sps(&self) -> f64 {
        self.steps as f64 / (self.bare_s - self.bare_restore_s)
    }
    /// The env's per-step overhead from the total times (resets and restores
    /// left out of both), in percent; noisier than [`EnvBench::overhead_pct`].
    pub fn overhead_total_pct(&self) -> f64 {
        100.0 * ((self.env_s - self.env_reset_s) / (self.bare_s - self.bare_restore_s) - 1.0)
    }
    /// The env's overhead from the total times with its resets counted in (the
    /// bare loop's cheap restores too), in percent.
    pub fn overhead_with_resets_pct(&self) -> f64 {
        100.0 * (self.env_s / self.bare_s - 1.0)
    }

    /// One JSON object (one line), rates in steps per second.
    pub fn to_json(&self) -> String {
        fn num(x: f64) -> String {
            if x.is_finite() {
                format!("{x}")
            } else {
                "null".into()
            }
        }
        let id: String = self.env.chars().filter(|c| c.is_ascii_alphanumeric() || "-_.".contains(*c)).collect();
        format!(
            concat!(
                "{{\"env\":\"{}\",\"clock\":\"{}\",\"frame_skip\":{},\"steps\":{},\"episodes\":{},",
                "\"env_s\":{},\"env_reset_s\":{},\"bare_s\":{},\"bare_restore_s\":{},",
                "\"env_wall_s\":{},\"bare_wall_s\":{},",
                "\"env_sps\":{},\"env_step_sps\":{},\"bare_sps\":{},",
                "\"overhead_pct\":{},\"overhead_total_pct\":{},\"overhead_with_resets_pct\":{},",
                "\"same_trajectory\":{}}}"
            ),
            id,
            self.clock,
            self.frame_skip,
            self.steps,
            self.episodes,
            num(self.env_s),
            num(self.env_reset_s),
            num(self.bare_s),
            num(self.bare_restore_s),
            num(self.env_wall_s),
            num(self.bare_wall_s),
            num(self.env_sps()),
            num(self.env_step_sps()),
            num(self.bare_sps()),
            num(self.overhead_pct),
            num(self.overhead_total_pct()),
            num(self.overhead_with_resets_pct()),
            self.same_trajectory
        )
    }
}

/// Episode starts logged by the env loop for the bare loop to replay:
/// global step index, then `qpos` and `qvel` after the reset.
#[derive(Default)]
struct StartLog {
    index: Vec<usize>,
    /// `nq + nv` numbers per start.
    state: Vec<f64>,
}

impl StartLog {
    fn clear(&mut self) {
        self.index.clear();
        self.state.clear();
    }
}

/// The env loop's state between chunks.
struct EnvLoop {
    env: Env,
    obs: Vec<f64>,
    /// The next step must first reset the env.
    done: bool,
    /// Seed of the next reset (only the very first one is seeded).
    seed: Option<u64>,
    episodes: usize,
}

/// The benchmark's clock: seconds of this thread's CPU time, or of wall time
/// where that is not available.
#[derive(Clone, Copy)]
enum Clock {
    ThreadCpu,
    Wall(Instant),
}

impl Clock {
    /// The thread CPU clock if it works here, else a wall clock.
    fn new() -> Clock {
        if thread_cpu_s().is_some() {
            Clock::ThreadCpu
        } else {
            Clock::Wall(Instant::now())
        }
    }
    fn name(self) -> &'static str {
        match self {
            Clock::ThreadCpu => "thread_cpu",
            Clock::Wall(_) => "wall",
        }
    }
    /// Seconds since an arbitrary origin.
    fn now(self) -> f64 {
        match self {
            Clock::ThreadCpu => thread_cpu_s().unwrap_or(f64::NAN),
            Clock::Wall(t0) => t0.elapsed().as_secs_f64(),
        }
    }
}

/// This thread's CPU time in seconds (`clock_gettime(CLOCK_THREAD_CPUTIME_ID)`).
#[cfg(target_os = "linux")]
fn thread_cpu_s() -> Option<f64> {
    use std::ffi::{c_int, c_long};
    /// `struct timespec` of the Linux C ABI (`time_t` and `long` are both `long`).
    #[repr(C)]
    struct Timespec {
        tv_sec: c_long,
        tv_nsec: c_long,
    }
    extern "C" {
        fn clock_gettime(clock: c_int, tp: *mut Timespec) -> c_int;
    }
    const CLOCK_THREAD_CPUTIME_ID: c_int = 3;
    let mut ts = Timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime (libc, linked by std) writes one timespec to a valid pointer.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

/// No thread CPU clock here: [`Clock`] falls back to wall time.
#[cfg(not(target_os = "linux"))]
fn thread_cpu_s() -> Option<f64> {
    None
}

/// Timings of one chunk: [`Clock`] seconds, and wall seconds for reference.
#[derive(Default, Clone, Copy)]
struct Times {
    total: f64,
    resets: f64,
    wall: f64,
}

impl std::ops::AddAssign for Times {
    fn add_assign(&mut self, o: Times) {
        self.total += o.total;
        self.resets += o.resets;
        self.wall += o.wall;
    }
}

fn action(pool: &[f32], act_dim: usize, i: usize) -> &[f32] {
    let k = i % (pool.len() / act_dim);
    &pool[k * act_dim..(k + 1) * act_dim]
}

impl EnvLoop {
    /// Env steps `from..to`, logging each episode start.
    fn chunk(
        &mut self,
        clock: Clock,
        pool: &[f32],
        from: usize,
        to: usize,
        log: &mut StartLog,
    ) -> anyhow::Result<Times> {
        let act_dim = self.env.spec().act_dim;
        let mut resets = 0.0;
        let w0 = Instant::now();
        let t0 = clock.now();
        for i in from..to {
            if self.done {
                let t = clock.now();
                self.env.reset(self.seed.take());
                log.index.push(i);
                log.state.extend_from_slice(self.env.sim().qpos());
                log.state.extend_from_slice(self.env.sim().qvel());
                resets += clock.now() - t;
                self.done = false;
                self.episodes += 1;
            }
            let s = self.env.step(action(pool, act_dim, i))?;
            self.env.obs_into(&mut self.obs);
            self.done = s.terminated || s.truncated;
        }
        Ok(Times { total: clock.now() - t0, resets, wall: w0.elapsed().as_secs_f64() })
    }
}

/// Bare `mj_step` x frame_skip over `from..to`, replaying the env's episode starts.
#[allow(clippy::too_many_arguments)]
fn bare_chunk(
    clock: Clock,
    data: &mut MjData<std::sync::Arc<MjModel>>,
    frame_skip: usize,
    act_dim: usize,
    pool: &[f32],
    from: usize,
    to: usize,
    log: &StartLog,
) -> Times {
    let (nq, nv) = (data.qpos().len(), data.qvel().len());
    let mut next = 0;
    let mut resets = 0.0;
    let w0 = Instant::now();
    let t0 = clock.now();
    for i in from..to {
        if next < log.index.len() && log.index[next] == i {
            let t = clock.now();
            let s = &log.state[next * (nq + nv)..(next + 1) * (nq + nv)];
            data.reset();
            data.qpos_mut().copy_from_slice(&s[..nq]);
            data.qvel_mut().copy_from_slice(&s[nq..]);
            resets += clock.now() - t;
            next += 1;
        }
        for (c, &a) in data.ctrl_mut().iter_mut().zip(action(pool, act_dim, i)) {
            *c = a as f64;
        }
        for _ in 0..frame_skip {
            data.step();
        }
    }
    Times { total: clock.now() - t0, resets, wall: w0.elapsed().as_secs_f64() }
}

/// Runs the benchmark: an untimed warm-up (a tenth of the steps, at most
/// 2000), then `steps` env steps and as many bare steps, alternating in
/// [`CHUNKS`] chunks.
pub fn bench_env(cfg: &BenchConfig) -> anyhow::Result<EnvBench> {
    anyhow::ensure!(cfg.steps > 0, "--steps must be at least 1");
    let env = Env::make(&cfg.env).with_context(|| format!("making {}", cfg.env))?;
    let spec = env.spec().clone();
    let frame_skip = env.sim().frame_skip();
    let model = env.sim().model().clone();
    let mut data = MjData::try_new(model).context("allocating MjData")?;

    let n_pool = cfg.steps.min(ACTION_POOL);
    let mut policy = RandomPolicy::new(&spec.act_low, &spec.act_high, cfg.seed);
    let mut pool = Vec::with_capacity(n_pool * spec.act_dim);
    let mut a = Vec::with_capacity(spec.act_dim);
    for _ in 0..n_pool {
        policy.sample_into(&mut a);
        pool.extend_from_slice(&a);
    }

    let mut lp = EnvLoop { env, obs: Vec::with_capacity(spec.obs_dim), done: true, seed: Some(cfg.seed), episodes: 0 };
    let mut log = StartLog::default();

    // Warm-up, untimed: caches, branch predictors, CPU frequency.
    let warmup = (cfg.steps / 10).clamp(1, 2000);
    let clock = Clock::new();
    lp.chunk(clock, &pool, 0, warmup, &mut log)?;
    bare_chunk(clock, &mut data, frame_skip, spec.act_dim, &pool, 0, warmup, &log);
    log.clear();
    (lp.done, lp.seed, lp.episodes) = (true, Some(cfg.seed), 0);

    let chunk = cfg.steps.div_ceil(CHUNKS).max(MIN_CHUNK);
    let (mut env_t, mut bare_t) = (Times::default(), Times::default());
    let mut ratios = Vec::with_capacity(cfg.steps.div_ceil(chunk));
    let mut same = true;
    let mut from = 0;
    while from < cfg.steps {
        let to = (from + chunk).min(cfg.steps);
        log.clear();
        let e = lp.chunk(clock, &pool, from, to, &mut log)?;
        let b = bare_chunk(clock, &mut data, frame_skip, spec.act_dim, &pool, from, to, &log);
        ratios.push((e.total - e.resets) / (b.total - b.resets));
        env_t += e;
        bare_t += b;
        same &= data.qpos() == lp.env.sim().qpos() && data.qvel() == lp.env.sim().qvel();
        from = to;
    }
    Ok(EnvBench {
        env: spec.id,
        clock: clock.name(),
        frame_skip,
        steps: cfg.steps,
        episodes: lp.episodes,
        env_s: env_t.total,
        env_reset_s: env_t.resets,
        bare_s: bare_t.total,
        bare_restore_s: bare_t.resets,
        env_wall_s: env_t.wall,
        bare_wall_s: bare_t.wall,
        overhead_pct: 100.0 * (median(&mut ratios) - 1.0),
        same_trajectory: same,
    })
}

/// The median (mean of the middle two for an even count); NaN if empty.
fn median(x: &mut [f64]) -> f64 {
    x.sort_by(f64::total_cmp);
    match x.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => x[n / 2],
        n => 0.5 * (x[n / 2 - 1] + x[n / 2]),
    }
}
