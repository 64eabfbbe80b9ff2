//! Trajectory recordings: everything needed to replay an episode in
//! gymnasium (or here), in an `.npz` that numpy reads alone.
//!
//! | array | shape | dtype | meaning |
//! |---|---|---|---|
//! | `env_id` | () | str | Gymnasium id |
//! | `seed` | (1,) | int64 | the run's seed |
//! | `init_qpos` | (E, nq) | float64 | `data.qpos` right after `reset` (noise applied) |
//! | `init_qvel` | (E, nv) | float64 | `data.qvel` right after `reset` |
//! | `reset_obs` | (E, obs_dim) | float64 | observation returned by `reset` |
//! | `episode_start` | (E,) | int64 | index of the episode's first step in the step arrays |
//! | `episode_length` | (E,) | int64 | steps in the episode |
//! | `actions` | (T, act_dim) | float32 | action passed to `step` |
//! | `obs` | (T, obs_dim) | float64 | observation returned by `step` |
//! | `rewards` | (T,) | float64 | reward returned by `step` |
//! | `terminated` | (T,) | bool | |
//! | `truncated` | (T,) | bool | time limit (or instability) |
//!
//! Every task's full simulator state after reset is (qpos, qvel): the goal
//! and object positions of Reacher and Pusher are joints, and no task has
//! actuator activations; `time` is 0 after `mj_resetData`.
use std::path::Path;

use crate::{Env, EnvError, Step};
use crate::npz::{self, Array, Npz, NpzError, NpzExt};

/// A set of recorded episodes of one env.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recording {
    pub env_id: String,
    pub seed: i64,
    pub nq: usize,
    pub nv: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub init_qpos: Vec<f64>,
    pub init_qvel: Vec<f64>,
    pub reset_obs: Vec<f64>,
    pub episode_start: Vec<i64>,
    pub episode_length: Vec<i64>,
    pub actions: Vec<f32>,
    pub obs: Vec<f64>,
    pub rewards: Vec<f64>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
}

/// Errors reading or replaying a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Npz(#[from] NpzError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("recording is inconsistent: {0}")]
    Inconsistent(String),
}

impl Recording {
    /// An empty recording for `env`.
    pub fn new(env: &Env, seed: u64) -> Recording {
        Recording {
            env_id: env.spec().id.clone(),
            seed: seed as i64,
            nq: env.sim().nq(),
            nv: env.sim().nv(),
            obs_dim: env.spec().obs_dim,
            act_dim: env.spec().act_dim,
            ..Default::default()
        }
    }

    /// Number of episodes.
    pub fn episodes(&self) -> usize {
        self.episode_start.len()
    }

    /// Marks the start of an episode: call right after `env.reset`.
    pub fn begin_episode(&mut self, env: &Env, reset_obs: &[f64]) {
        self.init_qpos.extend_from_slice(env.sim().qpos());
        self.init_qvel.extend_from_slice(env.sim().qvel());
        self.reset_obs.extend_from_slice(reset_obs);
        self.episode_start.push(self.rewards.len() as i64);
        self.episode_length.push(0);
    }

    /// Appends one step of the current episode.
    pub fn push_step(&mut self, action: &[f32], obs: &[f64], step: &Step) {
        self.actions.extend_from_slice(action);
        self.obs.extend_from_slice(obs);
        self.rewards.push(step.reward);
        self.terminated.push(step.terminated);
        self.truncated.push(step.truncated);
        if let Some(l) = self.episode_length.last_mut() {
            *l += 1;
        }
    }

    /// Writes the recording as `.npz`.
    pub fn save(&self, path: &Path) -> Result<(), NpzError> {
        let e = self.episodes();
        let t = self.rewards.len();
        let mut a = Npz::new();
        a.insert("env_id".into(), Array::str(&self.env_id));
        a.insert("seed".into(), Array::i64(vec![1], vec![self.seed]));
        a.insert("init_qpos".into(), Array::f64(vec![e, self.nq], self.init_qpos.clone()));
        a.insert("init_qvel".into(), Array::f64(vec![e, self.nv], self.init_qvel.clone()));
        a.insert("reset_obs".into(), Array::f64(vec![e, self.obs_dim], self.reset_obs.clone()));
        a.insert("episode_start".into(), Array::i64(vec![e], self.episode_start.clone()));
        a.insert("episode_length".into(), Array::i64(vec![e], self.episode_length.clone()));
        a.insert("actions".into(), Array::f32(vec![t, self.act_dim], self.actions.clone()));
        a.insert("obs".into(), Array::f64(vec![t, self.obs_dim], self.obs.clone()));
        a.insert("rewards".into(), Array::f64(vec![t], self.rewards.clone()));
        a.insert("terminated".into(), Array::bool(vec![t], self.terminated.clone()));
        a.insert("truncated".into(), Array::bool(vec![t], self.truncated.clone()));
        npz::write(path, &a)
    }

    /// Reads a recording (written here or by `tests/parity/gym_record.py`).
    pub fn load(path: &Path) -> Result<Recording, RecordError> {
        let a = npz::read(path)?;
        let (qs, init_qpos) = a.f64s("init_qpos")?;
        let (vs, init_qvel) = a.f64s("init_qvel")?;
        let (os, reset_obs) = a.f64s("reset_obs")?;
        let (as_, actions) = a.f32s("actions")?;
        let dim = |s: &[usize], name: &str| -> Result<usize, RecordError> {
            s.get(1).copied().ok_or_else(|| RecordError::Inconsistent(format!("{name} must be 2-D")))
        };
        let r = Recording {
            env_id: a.string("env_id")?.to_string(),
            seed: a.i64s("seed")?.1.first().copied().unwrap_or(0),
            nq: dim(qs, "init_qpos")?,
            nv: dim(vs, "init_qvel")?,
            obs_dim: dim(os, "reset_obs")?,
            act_dim: dim(as_, "actions")?,
            init_qpos: init_qpos.to_vec(),
            init_qvel: init_qvel.to_vec(),
            reset_obs: reset_obs.to_vec(),
            episode_start: a.i64s("episode_start")?.1.to_vec(),
            episode_length: a.i64s("episode_length")?.1.to_vec(),
            actions: actions.to_vec(),
            obs: a.f64s("obs")?.1.to_vec(),
            rewards: a.f64s("rewards")?.1.to_vec(),
            terminated: a.bools("terminated")?.1.to_vec(),
            truncated: a.bools("truncated")?.1.to_vec(),
        };
        r.check()?;
        Ok(r)
    }

    fn check(&self) -> Result<(), RecordError> {
        let e = self.episodes();
        let t = self.rewards.len();
        let bad = |m: &str| Err(RecordError::Inconsistent(m.to_string()));
        if self.init_qpos.len() != e * self.nq || self.init_qvel.len() != e * self.nv || self.reset_obs.len() != e * self.obs_dim {
            return bad("per-episode arrays disagree on the episode count");
        }
        if self.episode_length.len() != e
            || self.actions.len() != t * self.act_dim
            || self.obs.len() != t * self.obs_dim
            || self.terminated.len() != t
            || self.truncated.len() != t
        {
            return bad("per-step arrays disagree on the step count");
        }
        for (s, l) in self.episode_start.iter().zip(&self.episode_length) {
            if *s < 0 || *l < 0 || (*s + *l) as usize > t {
                return bad("an episode lies outside the step arrays");
            }
        }
        Ok(())
    }
}

/// The largest differences between two recordings of the same episodes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Diff {
    pub reset_obs: f64,
    pub obs: f64,
    pub reward: f64,
    /// Steps where `terminated` differs.
    pub terminated: usize,
    /// Steps where `truncated` differs.
    pub truncated: usize,
}

impl Diff {
    /// The largest numeric difference, counting a flag mismatch as infinite.
    pub fn max(&self) -> f64 {
        let flags = if self.terminated + self.truncated > 0 { f64::INFINITY } else { 0.0 };
        self.reset_obs.max(self.obs).max(self.reward).max(flags)
    }
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| if x == y { 0.0 } else { (x - y).abs() })
        .map(|d| if d.is_nan() { f64::INFINITY } else { d })
        .fold(0.0, f64::max)
}

/// Replays `rec` in `env` from each episode's recorded state and actions,
/// returning what this env produced (same layout) and the differences.
pub fn replay(env: &mut Env, rec: &Recording) -> Result<(Recording, Diff), RecordError> {
    if env.spec().id != rec.env_id {
        return Err(RecordError::Inconsistent(format!("recording is of {}, env is {}", rec.env_id, env.spec().id)));
    }
    let mut out = Recording::new(env, rec.seed as u64);
    let (nq, nv, od, ad) = (rec.nq, rec.nv, rec.obs_dim, rec.act_dim);
    if od != env.spec().obs_dim || ad != env.spec().act_dim {
        return Err(RecordError::Inconsistent("recording's obs/act sizes differ from the env's".into()));
    }
    let mut diff = Diff::default();
    let mut obs = Vec::new();
    for ep in 0..rec.episodes() {
        let reset_obs = env.reset_to_state(&rec.init_qpos[ep * nq..(ep + 1) * nq], &rec.init_qvel[ep * nv..(ep + 1) * nv])?;
        diff.reset_obs = diff.reset_obs.max(max_abs_diff(&reset_obs, &rec.reset_obs[ep * od..(ep + 1) * od]));
        out.begin_episode(env, &reset_obs);
        let start = rec.episode_start[ep] as usize;
        for t in start..start + rec.episode_length[ep] as usize {
            let a = &rec.actions[t * ad..(t + 1) * ad];
            let s = env.step(a)?;
            env.obs_into(&mut obs);
            diff.obs = diff.obs.max(max_abs_diff(&obs, &rec.obs[t * od..(t + 1) * od]));
            diff.reward = diff.reward.max(max_abs_diff(&[s.reward], &[rec.rewards[t]]));
            diff.terminated += usize::from(s.terminated != rec.terminated[t]);
            diff.truncated += usize::from(s.truncated != rec.truncated[t]);
            out.push_step(a, &obs, &s);
            if s.terminated || s.truncated {
                break;
            }
        }
    }
    Ok((out, diff))
}
