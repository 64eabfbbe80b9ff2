//! Gymnasium v5 MuJoCo environments, bit for bit: the `maxent-env` crate,
//! below both the actor (which steps them for a distributed run) and the
//! learner (whose `learner train` steps them in-process).
//!
//! # Layout
//! - this file: [`Env`] (one task: `reset`, `step`, `state`/`restore`),
//!   [`EnvOptions`], [`ModelSource`], Gymnasium's model XMLs ([`GYM_ASSETS`]);
//! - [`tasks`]: the eleven Gymnasium v5 tasks' observation, reward and
//!   termination rules;
//! - [`numpy`]: numpy-exact arithmetic (pairwise sums);
//! - [`vec_env`]: [`VecEnv`], E envs stepped on worker threads;
//! - [`lockstep`]: how the envs of a deterministic run act and report
//!   (the actors of `learner --lockstep` and `learner train --envs K`);
//! - [`record`]: trajectory recordings (`.npz`) and replay with differences;
//!   [`npz`]: the `.npz` reader/writer behind them.
//!
//! Each task in [`tasks`] is a transcription of gymnasium 1.4.0's
//! `gymnasium/envs/mujoco/*_v5.py` with its default options: the same XML,
//! frame skip, observation, reward terms (reported in [`Info`] under
//! gymnasium's `info` keys), termination rule and reset-noise distributions.
//! Arithmetic follows numpy's dtypes: actions are `f32` and control costs
//! are computed in `f32` where gymnasium's are, and sums use numpy's pairwise
//! order ([`numpy`]). The parity tests replay trajectories in gymnasium and
//! check obs, reward and terminated to 1e-9 (in practice: exactly).
//!
//! Differences from gymnasium, on purpose:
//! - The reset noise comes from a ChaCha8 stream seeded by `reset(seed)`, not
//!   numpy's PCG64: the distributions are gymnasium's, the numbers are not.
//! - An action of the wrong length or with a NaN/inf is an [`EnvError`]
//!   (gymnasium passes it to MuJoCo).
//! - A simulation that goes unstable (MuJoCo raises a `mjWARN_BADQACC`,
//!   `BADQPOS` or `BADQVEL` warning and resets the data by itself) ends the
//!   episode with [`Step::unstable`] set and `truncated = true`, and is
//!   counted ([`Env::unstable_episodes`]); gymnasium would carry on silently
//!   from MuJoCo's reset state.
//! - Stepping a finished episode without `reset` is an error.
pub mod lockstep;
pub mod npz;
pub mod numpy;
pub mod record;
pub mod tasks;
pub mod vec_env;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Once};

use maxent_proto::{EnvSpec, UnknownEnv};
use mujoco_rs::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub use tasks::TaskKind;
pub use vec_env::{VecEnv, VecEnvState, VecStep};

include!(concat!(env!("OUT_DIR"), "/gym_assets.rs"));

/// The RNG behind reset noise.
pub type EnvRng = ChaCha8Rng;

/// What can go wrong making or stepping an env.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The id is not a known Gymnasium task.
    #[error(transparent)]
    UnknownEnv(#[from] UnknownEnv),
    /// The model XML could not be read or compiled.
    #[error("cannot load model {what}: {msg}")]
    Model { what: String, msg: String },
    /// The model does not fit the task (e.g. a user XML without the torso body).
    #[error("model does not fit {id}: {msg}")]
    ModelMismatch { id: String, msg: String },
    /// The action has the wrong number of components.
    #[error("action has {got} components, {id} expects {expected}")]
    ActionLength { id: String, expected: usize, got: usize },
    /// The action holds a NaN or an infinity.
    #[error("action component {index} is not finite ({value})")]
    ActionNotFinite { index: usize, value: f32 },
    /// `step` was called on a finished (or never started) episode.
    #[error("the episode has ended (or was never started): call reset first")]
    NeedsReset,
    /// A state of the wrong size was given to `set_state`.
    #[error("state has qpos {qpos} / qvel {qvel}, model has nq {nq} / nv {nv}")]
    StateSize { qpos: usize, qvel: usize, nq: usize, nv: usize },
    /// A saved [`EnvState`] that does not fit this env (another task or model, or damaged).
    #[error("saved env state does not fit {id}: {msg}")]
    BadState { id: String, msg: String },
}

/// Everything that decides an env's future ([`Env::state`], [`Env::restore`]):
/// MuJoCo's integration state (`mj_getState(mjSTATE_INTEGRATION)`: time,
/// qpos, qvel, act, controls, applied forces, mocap, warm start), the
/// reset-noise RNG's position, and where the episode stands. Restored into an
/// env of the same task and model, the next steps are the ones the saved env
/// would have taken, bit for bit. Floats are kept as their bits, so JSON
/// carries them exactly.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct EnvState {
    /// Gymnasium id of the env it was taken from.
    pub id: String,
    /// `mj_getState` with `mjSTATE_INTEGRATION`, each f64 as its bits.
    pub physics: Vec<u64>,
    /// The reset-noise RNG: ChaCha8 seed (hex), stream, word position.
    pub rng_seed: String,
    pub rng_stream: u64,
    pub rng_word_pos: String,
    /// Steps taken in the running episode.
    pub elapsed_steps: u32,
    /// Whether the episode has ended (the next call must be a reset).
    pub needs_reset: bool,
    /// The state before the episode's last step and that step's action,
    /// none at the episode's start. MuJoCo's derived quantities (body
    /// positions, contact forces) after a step are those of the state the
    /// step began in, and some rewards read them before the next step
    /// (Humanoid's centre of mass): [`Env::restore`] replays the last step
    /// from here to get them bit for bit, and checks that it lands on `physics`.
    /// (Both as bits: f64 physics, f32 action.)
    pub before_last_step: Option<(Vec<u64>, Vec<u32>)>,
}

/// Gymnasium's `info` dict for one step or reset: reward terms and the like.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Info {
    items: Vec<(&'static str, f64)>,
}

impl Info {
    /// Adds a key (gymnasium's name) and value.
    pub fn push(&mut self, key: &'static str, value: f64) {
        self.items.push((key, value));
    }
    /// The value under `key`, if any.
    pub fn get(&self, key: &str) -> Option<f64> {
        self.items.iter().find(|(k, _)| *k == key).map(|(_, v)| *v)
    }
    /// All entries, in gymnasium's order.
    pub fn items(&self) -> &[(&'static str, f64)] {
        &self.items
    }
    fn clear(&mut self) {
        self.items.clear();
    }
}

/// The outcome of one [`Env::step`].
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Gymnasium's reward.
    pub reward: f64,
    /// The task's termination rule fired (e.g. Hopper fell). No bootstrap.
    pub terminated: bool,
    /// The time limit was hit (or the simulation went unstable). Bootstrap.
    pub truncated: bool,
    /// MuJoCo raised an instability warning during this step; the state is
    /// MuJoCo's reset state and the transition should not be learned from.
    pub unstable: bool,
}

/// The simulator: one shared model, one `MjData`, the task's frame skip.
pub struct Sim {
    pub(crate) model: Arc<MjModel>,
    pub(crate) data: MjData<Arc<MjModel>>,
    pub(crate) frame_skip: usize,
}

/// The warnings that mean MuJoCo found the state unstable and reset it.
const INSTABILITY_WARNINGS: [MjtWarning; 3] =
    [MjtWarning::mjWARN_BADQACC, MjtWarning::mjWARN_BADQPOS, MjtWarning::mjWARN_BADQVEL];

impl Sim {
    /// MuJoCo steps per env step.
    pub fn frame_skip(&self) -> usize {
        self.frame_skip
    }
    /// Gymnasium's `dt`: `opt.timestep * frame_skip`.
    pub fn dt(&self) -> f64 {
        self.model.opt().timestep * self.frame_skip as f64
    }

    fn instability_count(&self) -> i64 {
        let w = self.data.warning();
        INSTABILITY_WARNINGS.iter().map(|k| w[*k as usize].number as i64).sum()
    }

    /// Gymnasium's `do_simulation`: `ctrl = action`, `mj_step` x frame_skip,
    /// then `mj_rnePostConstraint` (so that `cfrc_ext` is current).
    /// Returns whether MuJoCo raised an instability warning meanwhile.
    pub(crate) fn do_simulation(&mut self, action: &[f32]) -> bool {
        let before = self.instability_count();
        for (c, &a) in self.data.ctrl_mut().iter_mut().zip(action) {
            *c = a as f64;
        }
        for _ in 0..self.frame_skip {
            self.data.step();
        }
        self.data.rne_post_constraint();
        self.instability_count() != before
    }

    /// Gymnasium's `set_state`: write qpos and qvel, then `mj_forward`.
    pub(crate) fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
    }

    /// The state of a fresh `MjData` (gymnasium's `init_qpos`).
    pub(crate) fn init_qpos(&self) -> &[f64] {
        self.model.qpos0()
    }

    /// Number of position coordinates.
    pub fn nq(&self) -> usize {
        self.model.ffi().nq as usize
    }
    /// Number of velocity coordinates.
    pub fn nv(&self) -> usize {
        self.model.ffi().nv as usize
    }
    /// Number of actuators.
    pub fn nu(&self) -> usize {
        self.model.ffi().nu as usize
    }
    /// Current joint positions.
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }
    /// Current joint velocities.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }
    /// The MuJoCo model.
    pub fn model(&self) -> &Arc<MjModel> {
        &self.model
    }
    /// The MuJoCo data.
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }
    /// The MuJoCo data, mutably: for the renderer, whose scene update takes
    /// `mjData*` (it reads the state and writes no part of it the
    /// simulation uses).
    /// The MuJoCo data, mutably (the renderer's `sync_data` takes it; the
    /// episode is exact only if nothing else changes it).
    pub fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }
}

static MUJOCO_LOG: Once = Once::new();

/// Routes MuJoCo's log (warnings, errors) into `log` and so into `tracing`,
/// instead of stderr and `MUJOCO_LOG.TXT`. Called before any model is made.
pub fn init_mujoco_logging() {
    MUJOCO_LOG.call_once(|| {
        // SAFETY: every path that creates a MuJoCo model goes through this
        // Once first, so no other thread is using MuJoCo while it runs.
        unsafe { install_logging_hook() };
    });
}

/// Where a model's XML comes from.
#[derive(Debug, Clone, Default)]
pub enum ModelSource {
    /// Gymnasium's own XML for the task (embedded at build time).
    #[default]
    Gymnasium,
    /// A user-supplied XML file (it must keep the bodies and joints the task reads).
    File(PathBuf),
}

/// Options for [`Env::make_with`].
#[derive(Debug, Clone)]
pub struct EnvOptions {
    /// Gymnasium id, e.g. `Hopper-v5`.
    pub id: String,
    /// The model XML.
    pub model: ModelSource,
}

/// Loads the model for `id` from `source`.
pub fn load_model(id: &str, source: &ModelSource) -> Result<Arc<MjModel>, EnvError> {
    init_mujoco_logging();
    let kind = TaskKind::from_id(id)?;
    let model = match source {
        ModelSource::Gymnasium => {
            let file = kind.xml_file();
            let xml = GYM_ASSETS
                .iter()
                .find(|(n, _)| *n == file)
                .map(|(_, x)| *x)
                .ok_or_else(|| EnvError::Model { what: file.into(), msg: "not embedded".into() })?;
            MjModel::from_xml_string(xml).map_err(|e| EnvError::Model { what: file.into(), msg: e.to_string() })?
        }
        ModelSource::File(p) => load_xml_file(p)?,
    };
    Ok(Arc::new(model))
}

fn load_xml_file(p: &Path) -> Result<MjModel, EnvError> {
    let what = p.display().to_string();
    if !p.is_file() {
        return Err(EnvError::Model { what, msg: "no such file".into() });
    }
    MjModel::from_xml(p).map_err(|e| EnvError::Model { what, msg: e.to_string() })
}

/// One Gymnasium v5 MuJoCo environment.
pub struct Env {
    spec: EnvSpec,
    kind: TaskKind,
    task: tasks::Task,
    sim: Sim,
    rng: EnvRng,
    elapsed_steps: u32,
    needs_reset: bool,
    unstable_episodes: u64,
    info: Info,
    /// The integration state before the last step, and its action ([`EnvState::before_last_step`]).
    before_last_step: Option<(Vec<f64>, Vec<f32>)>,
}

/// MuJoCo's state components an [`EnvState`] holds.
const STATE_SPEC: u32 = MjtState::mjSTATE_INTEGRATION as u32;

impl Env {
    /// Makes the env with Gymnasium id `id` (e.g. `Hopper-v5`) and its own XML.
    pub fn make(id: &str) -> Result<Env, EnvError> {
        Self::make_with(&EnvOptions { id: id.to_string(), model: ModelSource::Gymnasium })
    }

    /// Makes an env from options (e.g. a user XML).
    pub fn make_with(opts: &EnvOptions) -> Result<Env, EnvError> {
        let model = load_model(&opts.id, &opts.model)?;
        Self::with_model(&opts.id, model)
    }

    /// Makes an env on a shared, already loaded model (one `MjData` of its own).
    pub fn with_model(id: &str, model: Arc<MjModel>) -> Result<Env, EnvError> {
        init_mujoco_logging();
        let spec = EnvSpec::lookup(id)?;
        let kind = TaskKind::from_id(id)?;
        let data = MjData::new(model.clone());
        let sim = Sim { model, data, frame_skip: kind.frame_skip() };
        let task = tasks::Task::new(kind, &sim)?;
        if sim.nu() != spec.act_dim {
            return Err(EnvError::ModelMismatch {
                id: id.into(),
                msg: format!("model has {} actuators, the task expects {}", sim.nu(), spec.act_dim),
            });
        }
        let env = Env {
            spec,
            kind,
            task,
            sim,
            rng: EnvRng::seed_from_u64(0),
            elapsed_steps: 0,
            needs_reset: true,
            unstable_episodes: 0,
            info: Info::default(),
            before_last_step: None,
        };
        let n = env.obs().len();
        if n != env.spec.obs_dim {
            return Err(EnvError::ModelMismatch {
                id: id.into(),
                msg: format!("observation has {n} components, the task expects {}", env.spec.obs_dim),
            });
        }
        Ok(env)
    }

    /// The env's outside shape.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    /// Which task this is.
    pub fn kind(&self) -> TaskKind {
        self.kind
    }
    /// The simulator (model, data).
    pub fn sim(&self) -> &Sim {
        &self.sim
    }
    /// The simulator, mutably (for the renderer).
    pub fn sim_mut(&mut self) -> &mut Sim {
        &mut self.sim
    }
    /// Steps taken in the current episode.
    pub fn elapsed_steps(&self) -> u32 {
        self.elapsed_steps
    }
    /// Episodes ended because MuJoCo found the simulation unstable.
    pub fn unstable_episodes(&self) -> u64 {
        self.unstable_episodes
    }
    /// The `info` of the last step or reset.
    pub fn info(&self) -> &Info {
        &self.info
    }

    /// Gymnasium's `reset(seed=...)`: `mj_resetData`, the task's reset noise,
    /// `mj_forward`. `Some(seed)` reseeds the noise stream; `None` continues it.
    pub fn reset(&mut self, seed: Option<u64>) -> Vec<f64> {
        if let Some(s) = seed {
            self.rng = EnvRng::seed_from_u64(s);
        }
        self.sim.data.reset();
        self.task.reset_model(&mut self.sim, &mut self.rng);
        self.before_last_step = None;
        self.elapsed_steps = 0;
        self.needs_reset = false;
        self.info.clear();
        self.task.reset_info(&self.sim, &mut self.info);
        self.obs()
    }

    /// Starts an episode from a given state (`mj_resetData`, then gymnasium's
    /// `set_state(qpos, qvel)`), as replaying a recorded trajectory needs.
    pub fn reset_to_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<Vec<f64>, EnvError> {
        let (nq, nv) = (self.sim.nq(), self.sim.nv());
        if qpos.len() != nq || qvel.len() != nv {
            return Err(EnvError::StateSize { qpos: qpos.len(), qvel: qvel.len(), nq, nv });
        }
        self.sim.data.reset();
        self.sim.set_state(qpos, qvel);
        self.before_last_step = None;
        self.elapsed_steps = 0;
        self.needs_reset = false;
        self.info.clear();
        self.task.reset_info(&self.sim, &mut self.info);
        Ok(self.obs())
    }

    /// What decides this env's future: see [`EnvState`].
    pub fn state(&self) -> EnvState {
        let mut physics = vec![0.0; self.sim.model.state_size(STATE_SPEC)];
        self.sim.data.read_state_into(STATE_SPEC, &mut physics);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
        EnvState {
            id: self.spec.id.clone(),
            physics: bits(&physics),
            rng_seed: self.rng.get_seed().iter().map(|b| format!("{b:02x}")).collect(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos().to_string(),
            elapsed_steps: self.elapsed_steps,
            needs_reset: self.needs_reset,
            before_last_step: self.before_last_step.as_ref().map(|(p, a)| (bits(p), a.iter().map(|x| x.to_bits()).collect())),
        }
    }

    /// Puts this env where `state` was taken ([`Env::state`]): the same
    /// physics, derived quantities, RNG and episode position, so the steps
    /// that follow are the saved env's bit for bit. On an error the env's
    /// simulation may have been touched: reset it before use.
    pub fn restore(&mut self, state: &EnvState) -> Result<(), EnvError> {
        let bad = |msg: String| EnvError::BadState { id: self.spec.id.clone(), msg };
        if state.id != self.spec.id {
            return Err(bad(format!("it was taken from {}", state.id)));
        }
        let want = self.sim.model.state_size(STATE_SPEC);
        let floats = |v: &[u64], what: &str| -> Result<Vec<f64>, EnvError> {
            let x: Vec<f64> = v.iter().map(|&b| f64::from_bits(b)).collect();
            if x.len() != want {
                return Err(bad(format!("{} {what} values, this model has {want}", x.len())));
            }
            if x.iter().any(|v| !v.is_finite()) {
                return Err(bad(format!("a {what} value is not finite")));
            }
            Ok(x)
        };
        let physics = floats(&state.physics, "physics")?;
        let before = match &state.before_last_step {
            Some((p, a)) => {
                let a: Vec<f32> = a.iter().map(|&b| f32::from_bits(b)).collect();
                self.check_action(&a).map_err(|e| bad(format!("the last action: {e}")))?;
                Some((floats(p, "pre-step physics")?, a))
            }
            None => None,
        };
        let seed_hex = &state.rng_seed;
        if seed_hex.len() != 64 || !seed_hex.is_ascii() {
            return Err(bad("the RNG seed is not 32 bytes of hex".into()));
        }
        let mut seed = [0u8; 32];
        for (i, b) in seed.iter_mut().enumerate() {
            *b = u8::from_str_radix(&seed_hex[2 * i..2 * i + 2], 16).map_err(|_| bad("the RNG seed is not hex".into()))?;
        }
        let word_pos: u128 = state.rng_word_pos.parse().map_err(|_| bad("the RNG position is not a number".into()))?;
        if state.elapsed_steps > self.spec.max_episode_steps {
            return Err(bad(format!("{} steps into an episode of at most {}", state.elapsed_steps, self.spec.max_episode_steps)));
        }
        self.sim.data.reset();
        match &before {
            // Replay the last step: MuJoCo's derived quantities as the saved env had them.
            Some((p, a)) => {
                self.sim.data.set_state(p, STATE_SPEC).map_err(|e| bad(e.to_string()))?;
                self.sim.do_simulation(a);
                let mut now = vec![0.0; want];
                self.sim.data.read_state_into(STATE_SPEC, &mut now);
                if now.iter().zip(&physics).any(|(x, y)| x.to_bits() != y.to_bits()) {
                    return Err(bad("replaying the last step does not land on the saved state (another model or MuJoCo build?)".into()));
                }
            }
            // At an episode's start the env's data is a reset's: the state, then mj_forward.
            None => {
                self.sim.data.set_state(&physics, STATE_SPEC).map_err(|e| bad(e.to_string()))?;
                self.sim.data.forward();
            }
        }
        let mut rng = EnvRng::from_seed(seed);
        rng.set_stream(state.rng_stream);
        rng.set_word_pos(word_pos);
        self.rng = rng;
        self.elapsed_steps = state.elapsed_steps;
        self.needs_reset = state.needs_reset;
        self.before_last_step = before;
        self.info.clear();
        Ok(())
    }

    /// The current observation (gymnasium's `_get_obs`).
    pub fn obs(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.spec.obs_dim);
        self.task.obs(&self.sim, &mut out);
        out
    }

    /// Writes the current observation into `out` (length `obs_dim`).
    pub fn obs_into(&self, out: &mut Vec<f64>) {
        out.clear();
        self.task.obs(&self.sim, out);
    }

    fn check_action(&self, action: &[f32]) -> Result<(), EnvError> {
        if action.len() != self.spec.act_dim {
            return Err(EnvError::ActionLength { id: self.spec.id.clone(), expected: self.spec.act_dim, got: action.len() });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::ActionNotFinite { index, value });
        }
        Ok(())
    }

    /// Gymnasium's `step(action)` under its `TimeLimit`. The new observation
    /// is [`Env::obs`]; reward terms are in [`Env::info`].
    pub fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset);
        }
        self.check_action(action)?;
        self.info.clear();
        let (mut before, mut last_action) = self.before_last_step.take().unwrap_or_default();
        before.resize(self.sim.model.state_size(STATE_SPEC), 0.0);
        self.sim.data.read_state_into(STATE_SPEC, &mut before);
        last_action.clear();
        last_action.extend_from_slice(action);
        self.before_last_step = Some((before, last_action));
        let out = self.task.step(&mut self.sim, action, &mut self.info);
        self.elapsed_steps += 1;
        let time_limit = self.elapsed_steps >= self.spec.max_episode_steps;
        let step = Step {
            reward: out.reward,
            terminated: out.terminated,
            truncated: time_limit || out.unstable,
            unstable: out.unstable,
        };
        if out.unstable {
            self.unstable_episodes += 1;
            tracing::warn!(env = %self.spec.id, step = self.elapsed_steps, "MuJoCo simulation went unstable; episode ended");
        }
        self.needs_reset = step.terminated || step.truncated;
        Ok(step)
    }
}
