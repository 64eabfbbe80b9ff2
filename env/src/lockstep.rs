//! How the envs of a deterministic run act and what they report, written
//! once for the actors of a lockstep run (`learner --lockstep`) and for
//! `learner train --envs K` (K ≥ 2), so the two make the same transitions.
//!
//! A run of K envs numbers them globally: actor `a` of a lockstep run with E
//! envs each owns envs `g = a·E .. a·E + E - 1`, and `learner train --envs K`
//! owns `0 .. K - 1`. Everything an env draws depends on `(seed, g)` only:
//! - its first episode resets with seed `seed + g` ([`crate::VecEnv::new`]'s
//!   rule), later ones continue that env's noise stream;
//! - its actions come from its own ChaCha8 stream ([`action_rng`]): uniform
//!   in [-1, 1] while its env step `tick · K + g` is before `start_steps`,
//!   then the policy's mean plus `exp(log_std)` times standard-normal noise,
//!   one env at a time (a batched forward pass could round differently with
//!   the batch's size);
//! - the policy it acts with is the one taken at the last multiple of the
//!   weight-sync period, in ticks (vector steps).
use maxent_proto::msg::TransitionBatch;
use maxent_proto::policy::PolicyNet;
use maxent_proto::EnvSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::VecStep;

/// Salt of every action RNG (the actors' and `learner train`'s since the first wave).
pub const ACTION_RNG_SALT: u64 = 0xac70_5eed;

/// The action RNG of env `g` of a run seeded `seed`: ChaCha8 seeded with
/// `seed ^ ACTION_RNG_SALT`, on stream `g` (env 0's is `learner train`'s
/// single-env RNG).
pub fn action_rng(seed: u64, g: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed ^ ACTION_RNG_SALT);
    r.set_stream(g);
    r
}

/// The policy version a lockstep env acts with at `tick`: the one published
/// after the updates of tick `⌊tick / sync_ticks⌋ · sync_ticks - 1` (version
/// 1 is the learner's first, before any tick).
pub fn policy_version_for(tick: u64, sync_ticks: u64) -> u64 {
    let p = sync_ticks.max(1);
    tick / p * p + 1
}

/// The actions of one vector step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Actions {
    /// In the policy's [-1, 1] space (what the replay buffer stores), `[n, act_dim]`.
    pub unit: Vec<f32>,
    /// Scaled to the env's bounds (what the envs step with), `[n, act_dim]`.
    pub scaled: Vec<f32>,
    /// Every env acted uniformly at random (the warm-up).
    pub random: bool,
    /// Envs whose policy action was not finite (they acted at random instead).
    pub failed: usize,
}

/// The envs `first .. first + n` of a run of `total` envs: their action RNGs.
#[derive(Debug, Clone)]
pub struct EnvGroup {
    first: u64,
    total: u64,
    rngs: Vec<ChaCha8Rng>,
}

impl EnvGroup {
    /// Envs `first .. first + n` of `total`, for a run seeded `seed`.
    pub fn new(seed: u64, first: u64, n: usize, total: u64) -> EnvGroup {
        EnvGroup { first, total: total.max(1), rngs: (0..n as u64).map(|i| action_rng(seed, first + i)).collect() }
    }

    /// Number of envs.
    pub fn len(&self) -> usize {
        self.rngs.len()
    }

    /// True when the group has no env.
    pub fn is_empty(&self) -> bool {
        self.rngs.is_empty()
    }

    /// The env step (of the whole run) of env `i` at `tick`.
    fn env_step(&self, tick: u64, i: usize) -> u64 {
        tick.saturating_mul(self.total).saturating_add(self.first + i as u64)
    }

    /// Whether any env of the group acts with the policy at `tick`.
    pub fn needs_policy(&self, tick: u64, start_steps: u64) -> bool {
        !self.rngs.is_empty() && self.env_step(tick, self.rngs.len() - 1) >= start_steps
    }

    /// The actions at `tick` for observations `obs` (`[n, obs_dim]`): uniform
    /// for env steps before `start_steps` (or without a policy), else sampled
    /// from `policy` one env at a time.
    pub fn act(&mut self, tick: u64, start_steps: u64, policy: Option<&PolicyNet>, spec: &EnvSpec, obs: &[f32]) -> Actions {
        let (od, ad) = (spec.obs_dim, spec.act_dim);
        let mut out = Actions { random: true, ..Actions::default() };
        for i in 0..self.rngs.len() {
            let step = self.env_step(tick, i);
            let rng = &mut self.rngs[i];
            let sampled = match policy.filter(|_| step >= start_steps) {
                Some(p) => {
                    let eps: Vec<f32> = (0..ad).map(|_| rng.sample::<f32, _>(StandardNormal)).collect();
                    match p.act(&obs[i * od..(i + 1) * od], 1, Some(&eps)) {
                        Ok(a) => Some(a),
                        Err(_) => {
                            out.failed += 1;
                            None
                        }
                    }
                }
                None => None,
            };
            match sampled {
                Some((unit, scaled)) => {
                    out.random = false;
                    out.unit.extend_from_slice(&unit);
                    out.scaled.extend_from_slice(&scaled);
                }
                None => {
                    for k in 0..ad {
                        let a: f32 = rng.random_range(-1.0f32..=1.0);
                        out.unit.push(a);
                        out.scaled.push(spec.act_low[k] + (a + 1.0) * 0.5 * (spec.act_high[k] - spec.act_low[k]));
                    }
                }
            }
        }
        out
    }

    /// The RNGs' positions (for a checkpoint): (seed bytes, stream, word position) each.
    pub fn rngs(&self) -> &[ChaCha8Rng] {
        &self.rngs
    }

    /// Restores the RNGs' positions; `rngs.len()` must be the group's size.
    pub fn restore_rngs(&mut self, rngs: Vec<ChaCha8Rng>) -> Result<(), String> {
        if rngs.len() != self.rngs.len() {
            return Err(format!("{} action RNGs for a group of {} envs", rngs.len(), self.rngs.len()));
        }
        self.rngs = rngs;
        Ok(())
    }
}

/// A ChaCha8 RNG's position, as text and numbers (JSON carries it exactly).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RngState {
    /// The 32-byte seed, hex.
    pub seed: String,
    pub stream: u64,
    /// The word position (a u128), decimal.
    pub word_pos: String,
}

impl RngState {
    /// The position of `r`.
    pub fn of(r: &ChaCha8Rng) -> RngState {
        RngState { seed: r.get_seed().iter().map(|b| format!("{b:02x}")).collect(), stream: r.get_stream(), word_pos: r.get_word_pos().to_string() }
    }

    /// The RNG at this position.
    pub fn rng(&self) -> Result<ChaCha8Rng, String> {
        if self.seed.len() != 64 || !self.seed.is_ascii() {
            return Err("an RNG seed is not 32 bytes of hex".into());
        }
        let mut seed = [0u8; 32];
        for (i, b) in seed.iter_mut().enumerate() {
            *b = u8::from_str_radix(&self.seed[2 * i..2 * i + 2], 16).map_err(|_| "an RNG seed is not hex".to_string())?;
        }
        let pos: u128 = self.word_pos.parse().map_err(|_| "an RNG word position is not a number".to_string())?;
        let mut r = ChaCha8Rng::from_seed(seed);
        r.set_stream(self.stream);
        r.set_word_pos(pos);
        Ok(r)
    }
}

/// Where a group of envs stands between two ticks: the next tick, the
/// envs ([`crate::VecEnvState`]), each env's step in its episode and its
/// action RNG. Restored, the group goes on as it would have.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct GroupState {
    pub tick: u64,
    pub envs: crate::VecEnvState,
    pub episode_step: Vec<u32>,
    pub rngs: Vec<RngState>,
}

impl GroupState {
    /// The state of `group` and `venv` before `tick`.
    pub fn take(tick: u64, group: &EnvGroup, venv: &crate::VecEnv, episode_step: &[u32]) -> GroupState {
        GroupState { tick, envs: venv.snapshot(), episode_step: episode_step.to_vec(), rngs: group.rngs.iter().map(RngState::of).collect() }
    }

    /// Puts `group`, `venv` and `episode_step` where this state says
    /// (sizes checked first: on an error nothing changes but what the
    /// message names). Returns the tick to go on with.
    pub fn restore(&self, group: &mut EnvGroup, venv: &mut crate::VecEnv, episode_step: &mut Vec<u32>) -> Result<u64, String> {
        if self.rngs.len() != group.len() || self.episode_step.len() != group.len() || venv.len() != group.len() {
            return Err(format!("a state of {} envs for a group of {}", self.rngs.len(), group.len()));
        }
        let rngs = self.rngs.iter().map(RngState::rng).collect::<Result<Vec<_>, _>>()?;
        venv.restore(&self.envs).map_err(|e| e.to_string())?;
        group.restore_rngs(rngs)?;
        *episode_step = self.episode_step.clone();
        Ok(self.tick)
    }
}

/// Appends the transitions of one vector step to `batch` (the actor's
/// rule, also `learner train --envs K`'s): each env's observation, action
/// (in [-1, 1]), reward, true next observation, `terminated`, `truncated`
/// (a time limit, never with `terminated`), env index and step in its
/// episode. A step where MuJoCo went unstable is left out (it is not the
/// task's physics); `episode_step` (per env) is advanced either way.
pub fn record_step(obs: &[f32], unit: &[f32], step: &VecStep, episode_step: &mut [u32], spec: &EnvSpec, batch: &mut TransitionBatch) {
    let (od, ad) = (spec.obs_dim, spec.act_dim);
    for (i, s) in step.steps.iter().enumerate() {
        let t = episode_step[i];
        episode_step[i] = if s.terminated || s.truncated { 0 } else { t + 1 };
        if s.unstable {
            continue;
        }
        batch.obs.extend_from_slice(&obs[i * od..(i + 1) * od]);
        batch.actions.extend_from_slice(&unit[i * ad..(i + 1) * ad]);
        batch.rewards.push(s.reward as f32);
        batch.next_obs.extend(step.next_obs[i * od..(i + 1) * od].iter().map(|&x| x as f32));
        batch.terminated.push(s.terminated);
        batch.truncated.push(s.truncated && !s.terminated);
        batch.env_index.push(i.min(u16::MAX as usize) as u16);
        batch.episode_step.push(t);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_zero_draws_what_the_single_env_rng_draws_and_others_differ() {
        let mut a = action_rng(7, 0);
        let mut single = ChaCha8Rng::seed_from_u64(7 ^ ACTION_RNG_SALT);
        assert_eq!(a.random::<u64>(), single.random::<u64>());
        let (mut b, mut c) = (action_rng(7, 1), action_rng(7, 2));
        assert_ne!(b.random::<u64>(), c.random::<u64>());
    }

    #[test]
    fn the_policy_version_changes_at_multiples_of_the_sync_period() {
        assert_eq!((0..5).map(|t| policy_version_for(t, 1)).collect::<Vec<_>>(), vec![1, 2, 3, 4, 5]);
        assert_eq!((0..7).map(|t| policy_version_for(t, 3)).collect::<Vec<_>>(), vec![1, 1, 1, 4, 4, 4, 7]);
        assert_eq!(policy_version_for(5, 0), 6, "a period of 0 is read as 1");
    }

    #[test]
    fn a_group_draws_the_same_whatever_splits_the_run() {
        let spec = EnvSpec {
            id: "T".into(),
            obs_dim: 1,
            act_dim: 2,
            act_low: vec![-1.0, -2.0],
            act_high: vec![1.0, 2.0],
            max_episode_steps: 10,
            max_reward: None,
            obs_bound: None,
            reward_bound: None,
        };
        let obs = vec![0.0f32; 4];
        // 4 envs in one group, or two groups of two: the same actions, env by env.
        let mut whole = EnvGroup::new(3, 0, 4, 4);
        let (mut left, mut right) = (EnvGroup::new(3, 0, 2, 4), EnvGroup::new(3, 2, 2, 4));
        let mut beyond_one = false;
        for tick in 0..5 {
            let w = whole.act(tick, 100, None, &spec, &obs);
            let mut split = left.act(tick, 100, None, &spec, &obs[..2]).unit;
            split.extend(right.act(tick, 100, None, &spec, &obs[2..]).unit);
            assert_eq!(w.unit, split, "tick {tick}");
            assert!(w.random);
            assert!(w.scaled.iter().all(|x| x.abs() <= 2.0));
            beyond_one |= w.scaled.iter().skip(1).step_by(2).any(|x| x.abs() > 1.0);
        }
        assert!(beyond_one, "the second action is scaled to its bounds [-2, 2]");
        assert!(!whole.needs_policy(24, 100) && whole.needs_policy(24, 99), "env 3 at tick 24 is env step 99");
    }
}
