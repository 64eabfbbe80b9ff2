//! Several envs in one process: one shared `MjModel`, one `MjData` per env,
//! stepped in parallel on a fixed set of worker threads. Finished episodes
//! reset automatically (the "next step" autoreset of gymnasium's vector envs
//! is replaced by a same-step reset: [`VecStep::next_obs`] is the true final
//! observation, [`VecStep::obs`] the one to act on next).
use std::sync::mpsc;
use std::sync::Arc;
use std::thread;

use mujoco_rs::prelude::MjModel;

use super::{load_model, Env, EnvError, EnvState, ModelSource, Step};

/// The result of stepping every env once. Vectors are env-major: env `i`'s
/// observation is `obs[i * obs_dim..(i + 1) * obs_dim]`.
#[derive(Debug, Clone, Default)]
pub struct VecStep {
    /// The observation to act on next (a fresh episode's reset observation where one ended).
    pub obs: Vec<f64>,
    /// The observation the step produced (the final one where an episode ended).
    pub next_obs: Vec<f64>,
    /// Per-env outcome of the step.
    pub steps: Vec<Step>,
    /// Episodes that ended this step: (env index, return, length).
    pub episodes: Vec<(usize, f64, u32)>,
}

/// One worker's share of the envs.
struct Shard {
    first: usize,
    envs: Vec<Env>,
    returns: Vec<f64>,
}

impl Shard {
    fn step(&mut self, actions: &[f32], act_dim: usize, out: &mut ShardOut) -> Result<(), EnvError> {
        out.clear();
        for (k, env) in self.envs.iter_mut().enumerate() {
            let a = &actions[k * act_dim..(k + 1) * act_dim];
            let s = env.step(a)?;
            let mut next = Vec::new();
            env.obs_into(&mut next);
            out.next_obs.extend_from_slice(&next);
            self.returns[k] += s.reward;
            if s.terminated || s.truncated {
                out.episodes.push((self.first + k, self.returns[k], env.elapsed_steps()));
                self.returns[k] = 0.0;
                out.obs.extend(env.reset(None));
            } else {
                out.obs.extend_from_slice(&next);
            }
            out.steps.push(s);
        }
        Ok(())
    }
}

/// Where every env of a [`VecEnv`] stands ([`VecEnv::snapshot`]): each
/// env's [`EnvState`], its running episode's return so far (f64 bits), and
/// the observations to act on next (f64 bits), env-major.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct VecEnvState {
    pub envs: Vec<EnvState>,
    pub returns: Vec<u64>,
    pub obs: Vec<u64>,
}

impl Shard {
    fn save(&self) -> Vec<(EnvState, f64)> {
        self.envs.iter().zip(&self.returns).map(|(e, &r)| (e.state(), r)).collect()
    }

    /// Restores every env or none (each state is checked before any env changes).
    fn load(&mut self, states: &[(EnvState, f64)]) -> Result<(), EnvError> {
        let mut fresh = Vec::with_capacity(self.envs.len());
        for (e, (st, _)) in self.envs.iter().zip(states) {
            let mut copy = Env::with_model(&e.spec().id, e.sim.model.clone())?;
            copy.restore(st)?;
            fresh.push(copy);
        }
        self.envs = fresh;
        self.returns = states.iter().map(|(_, r)| *r).collect();
        Ok(())
    }
}

#[derive(Default)]
struct ShardOut {
    obs: Vec<f64>,
    next_obs: Vec<f64>,
    steps: Vec<Step>,
    episodes: Vec<(usize, f64, u32)>,
}

impl ShardOut {
    fn clear(&mut self) {
        self.obs.clear();
        self.next_obs.clear();
        self.steps.clear();
        self.episodes.clear();
    }
}

enum Job {
    Step(Vec<f32>, ShardOut),
    Save,
    Load(Vec<(EnvState, f64)>),
}

enum Done {
    Stepped(ShardOut, Result<(), EnvError>),
    Saved(Vec<(EnvState, f64)>),
    Loaded(Result<(), EnvError>),
}

struct Worker {
    jobs: mpsc::Sender<Job>,
    done: mpsc::Receiver<Done>,
    handle: Option<thread::JoinHandle<Shard>>,
    range: (usize, usize),
    spare: Option<ShardOut>,
}

/// N copies of one task, stepped together.
pub struct VecEnv {
    id: String,
    n: usize,
    obs_dim: usize,
    act_dim: usize,
    model: Arc<MjModel>,
    /// Envs stepped on the calling thread when `threads == 1`.
    local: Option<Shard>,
    workers: Vec<Worker>,
    last_obs: Vec<f64>,
}

impl VecEnv {
    /// `n` envs of task `id` on `threads` worker threads (1 = the calling
    /// thread). Env `i` is reset with seed `seed + i`.
    pub fn new(id: &str, source: &ModelSource, n: usize, threads: usize, seed: u64) -> Result<VecEnv, EnvError> {
        assert!(n >= 1, "a VecEnv needs at least one env");
        let model = load_model(id, source)?;
        let mut envs = (0..n).map(|_| Env::with_model(id, model.clone())).collect::<Result<Vec<_>, _>>()?;
        let (obs_dim, act_dim) = (envs[0].spec().obs_dim, envs[0].spec().act_dim);
        let mut last_obs = Vec::with_capacity(n * obs_dim);
        for (i, e) in envs.iter_mut().enumerate() {
            last_obs.extend(e.reset(Some(seed.wrapping_add(i as u64))));
        }
        let threads = threads.clamp(1, n);
        let mut v = VecEnv { id: id.to_string(), n, obs_dim, act_dim, model, local: None, workers: Vec::new(), last_obs };
        if threads == 1 {
            v.local = Some(Shard { first: 0, returns: vec![0.0; n], envs });
            return Ok(v);
        }
        // Split n envs as evenly as possible over the threads.
        let mut start = 0;
        for t in 0..threads {
            let len = n / threads + usize::from(t < n % threads);
            let shard_envs: Vec<Env> = envs.drain(..len).collect();
            let mut shard = Shard { first: start, returns: vec![0.0; len], envs: shard_envs };
            let (jobs_tx, jobs_rx) = mpsc::channel::<Job>();
            let (done_tx, done_rx) = mpsc::channel::<Done>();
            let handle = thread::Builder::new()
                .name(format!("env-{t}"))
                .spawn(move || {
                    while let Ok(job) = jobs_rx.recv() {
                        let done = match job {
                            Job::Step(actions, mut out) => {
                                let r = shard.step(&actions, act_dim, &mut out);
                                Done::Stepped(out, r)
                            }
                            Job::Save => Done::Saved(shard.save()),
                            Job::Load(states) => Done::Loaded(shard.load(&states)),
                        };
                        if done_tx.send(done).is_err() {
                            break;
                        }
                    }
                    shard
                })
                .expect("spawn env worker thread");
            v.workers.push(Worker {
                jobs: jobs_tx,
                done: done_rx,
                handle: Some(handle),
                range: (start, start + len),
                spare: Some(ShardOut::default()),
            });
            start += len;
        }
        Ok(v)
    }

    /// Number of envs.
    pub fn len(&self) -> usize {
        self.n
    }
    /// Always false: a VecEnv holds at least one env.
    pub fn is_empty(&self) -> bool {
        false
    }
    /// Observation size of one env.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action size of one env.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// The Gymnasium id.
    pub fn id(&self) -> &str {
        &self.id
    }
    /// The shared model.
    pub fn model(&self) -> &Arc<MjModel> {
        &self.model
    }
    /// The observations to act on (env-major).
    pub fn obs(&self) -> &[f64] {
        &self.last_obs
    }

    /// Steps every env with its action (`actions.len() == len() * act_dim`).
    pub fn step(&mut self, actions: &[f32]) -> Result<VecStep, EnvError> {
        if actions.len() != self.n * self.act_dim {
            return Err(EnvError::ActionLength { id: self.id.clone(), expected: self.n * self.act_dim, got: actions.len() });
        }
        // Validate everything before any env moves, so an error leaves all envs where they were.
        if let Some((i, &value)) = actions.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::ActionNotFinite { index: i % self.act_dim, value });
        }
        let mut out = VecStep::default();
        if let Some(shard) = self.local.as_mut() {
            let mut so = ShardOut::default();
            shard.step(actions, self.act_dim, &mut so)?;
            out = VecStep { obs: so.obs, next_obs: so.next_obs, steps: so.steps, episodes: so.episodes };
        } else {
            for w in &mut self.workers {
                let (a, b) = w.range;
                let buf = w.spare.take().unwrap_or_default();
                w.jobs
                    .send(Job::Step(actions[a * self.act_dim..b * self.act_dim].to_vec(), buf))
                    .expect("env worker thread ended");
            }
            let mut first_err = None;
            for w in &mut self.workers {
                let Ok(Done::Stepped(so, r)) = w.done.recv() else { panic!("env worker thread ended") };
                if let Err(e) = r {
                    first_err.get_or_insert(e);
                }
                out.obs.extend_from_slice(&so.obs);
                out.next_obs.extend_from_slice(&so.next_obs);
                out.steps.extend_from_slice(&so.steps);
                out.episodes.extend_from_slice(&so.episodes);
                w.spare = Some(so);
            }
            if let Some(e) = first_err {
                return Err(e);
            }
        }
        self.last_obs.clone_from(&out.obs);
        Ok(out)
    }
}

impl VecEnv {
    /// Where every env stands: restored into a `VecEnv` of the same task,
    /// model and size ([`VecEnv::restore`]), the next steps are the ones
    /// this one would have taken, bit for bit (whatever the thread count).
    pub fn snapshot(&self) -> VecEnvState {
        let mut all = Vec::with_capacity(self.n);
        if let Some(shard) = &self.local {
            all = shard.save();
        } else {
            for w in &self.workers {
                w.jobs.send(Job::Save).expect("env worker thread ended");
            }
            for w in &self.workers {
                let Ok(Done::Saved(part)) = w.done.recv() else { panic!("env worker thread ended") };
                all.extend(part);
            }
        }
        VecEnvState {
            returns: all.iter().map(|(_, r)| r.to_bits()).collect(),
            envs: all.into_iter().map(|(e, _)| e).collect(),
            obs: self.last_obs.iter().map(|x| x.to_bits()).collect(),
        }
    }

    /// Restores a [`VecEnv::snapshot`]; on an error (another size or task,
    /// a state that does not replay) nothing changes.
    pub fn restore(&mut self, state: &VecEnvState) -> Result<(), EnvError> {
        let bad = |msg: String| EnvError::BadState { id: self.id.clone(), msg };
        if state.envs.len() != self.n || state.returns.len() != self.n || state.obs.len() != self.n * self.obs_dim {
            return Err(bad(format!("a snapshot of {} envs ({} observations) for {} envs", state.envs.len(), state.obs.len(), self.n)));
        }
        let obs: Vec<f64> = state.obs.iter().map(|&b| f64::from_bits(b)).collect();
        if !obs.iter().all(|x| x.is_finite()) {
            return Err(bad("an observation is not finite".into()));
        }
        let pairs: Vec<(EnvState, f64)> = state.envs.iter().cloned().zip(state.returns.iter().map(|&b| f64::from_bits(b))).collect();
        // Checked on copies first, so an error leaves every env as it was.
        let model = self.model.clone();
        for (st, _) in &pairs {
            Env::with_model(&self.id, model.clone())?.restore(st)?;
        }
        if let Some(shard) = self.local.as_mut() {
            shard.load(&pairs)?;
        } else {
            for w in &self.workers {
                let (a, b) = w.range;
                w.jobs.send(Job::Load(pairs[a..b].to_vec())).expect("env worker thread ended");
            }
            let mut first_err = None;
            for w in &self.workers {
                let Ok(Done::Loaded(r)) = w.done.recv() else { panic!("env worker thread ended") };
                if let Err(e) = r {
                    first_err.get_or_insert(e);
                }
            }
            if let Some(e) = first_err {
                return Err(e);
            }
        }
        self.last_obs = obs;
        Ok(())
    }
}

impl Drop for VecEnv {
    fn drop(&mut self) {
        for w in &mut self.workers {
            // Closing the job channel ends the worker's loop.
            let (tx, _) = mpsc::channel();
            drop(std::mem::replace(&mut w.jobs, tx));
            if let Some(h) = w.handle.take() {
                let _ = h.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A snapshot taken on 2 worker threads, restored into a `VecEnv` on the
    /// calling thread: the same next steps, bit for bit (episodes end and
    /// reset inside the window).
    #[test]
    fn a_snapshot_restores_the_next_steps_bit_for_bit_whatever_the_threads() {
        let source = ModelSource::Gymnasium;
        let mut a = VecEnv::new("Hopper-v5", &source, 3, 2, 11).unwrap();
        let act = |t: usize| -> Vec<f32> { (0..9).map(|k| (((t * 31 + k * 7) % 13) as f32 / 6.0 - 1.0) * 0.9).collect() };
        for t in 0..40 {
            a.step(&act(t)).unwrap();
        }
        let snap = a.snapshot();
        let mut b = VecEnv::new("Hopper-v5", &source, 3, 1, 99).unwrap();
        assert_ne!(b.obs(), a.obs());
        b.restore(&snap).unwrap();
        assert_eq!(b.obs(), a.obs());
        let mut ended = 0;
        for t in 40..120 {
            let (sa, sb) = (a.step(&act(t)).unwrap(), b.step(&act(t)).unwrap());
            assert_eq!(sa.next_obs, sb.next_obs, "step {t}");
            assert_eq!(sa.episodes, sb.episodes, "step {t}: the same episodes end with the same returns");
            ended += sa.episodes.len();
        }
        assert!(ended > 0, "an episode ended after the snapshot (its return carried over)");
        let mut wrong = VecEnv::new("Hopper-v5", &source, 2, 1, 0).unwrap();
        let before = wrong.obs().to_vec();
        assert!(wrong.restore(&snap).is_err(), "3 envs into 2");
        assert_eq!(wrong.obs(), &before[..], "a refused snapshot changes nothing");
    }
}
