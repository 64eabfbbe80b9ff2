//! Learner checkpoints and policy exports, as safetensors files.
//!
//! A checkpoint is one file, `learner.safetensors`, written atomically
//! (temp file + rename): every tensor of [`Agent::variables`] (f32, 1-D),
//! optionally the replay buffer (`replay.*`), and in the safetensors metadata
//! the scalars, the counters, the RNG positions and the run's config (JSON).
//! `meta.json` beside it repeats the metadata for people and tools.
//!
//! A policy export (`policy.safetensors`) holds only the policy MLP under
//! candle `Linear` names, `l{i}.weight` `[out, in]` and `l{i}.bias` `[out]`
//! for layer `i`, the last layer's output being `[mu (act_dim) | log_std
//! (act_dim)]`, and metadata `format = maxent-policy-v1`, `env_id`,
//! `obs_dim`, `act_dim`, `hidden` (comma-separated), `log_std_min`,
//! `log_std_max`, `act_low`, `act_high` (JSON arrays). It is what
//! `actor rollout --policy` and the distributed actors load.
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, TensorView};

use crate::agent::{Agent, Algo};
use crate::variables::{first_non_finite, StateError, Variable};
use crate::nn::policy::{LOG_STD_MAX, LOG_STD_MIN};
use crate::replay::ReplayBuffer;

/// Checkpoint errors.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("i/o on {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("safetensors: {0}")]
    Format(#[from] safetensors::SafeTensorError),
    #[error("checkpoint metadata: {0}")]
    Meta(String),
    #[error(transparent)]
    State(#[from] StateError),
    #[error(transparent)]
    Replay(#[from] crate::replay::ReplayError),
    #[error("variable {0:?} holds a NaN or an infinity: not saved / not loaded")]
    NotFinite(String),
    #[error(
        "{} holds a checkpoint for {found}, but this run asks for {asked}: resume it with {advice}, or start afresh with another --out (the checkpoint is left as it is)",
        dir.display(),
        advice = found.flags_differing_from(asked)
    )]
    Mismatch { dir: PathBuf, found: RunIdentity, asked: RunIdentity },
}

/// What a checkpoint's networks were made for: the env, the algorithm and
/// the hidden widths. A checkpoint resumes only into a run with the same
/// identity (learning rates, alpha and the like may change on resume).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunIdentity {
    /// Gymnasium id (`--env`).
    pub env_id: String,
    /// CLI name of the algorithm (`--algo`).
    pub algo: String,
    /// Hidden layer widths (`--hidden`).
    pub hidden: Vec<usize>,
}

impl RunIdentity {
    /// The identity of a run of `algo` on `env_id`.
    pub fn new(env_id: &str, algo: &Algo) -> RunIdentity {
        RunIdentity { env_id: env_id.to_string(), algo: algo.name().to_string(), hidden: algo.hidden().to_vec() }
    }

    fn hidden_flag(&self) -> String {
        self.hidden.iter().map(|h| h.to_string()).collect::<Vec<_>>().join(",")
    }

    /// The identity a checkpoint's metadata records (`env_id`, `algo` as
    /// JSON); `None` for a checkpoint written before they were recorded.
    fn recorded(meta: &HashMap<String, String>) -> Option<RunIdentity> {
        let algo: Algo = serde_json::from_str(meta.get("algo")?).ok()?;
        Some(RunIdentity::new(meta.get("env_id")?, &algo))
    }

    /// The flags (with this identity's values) where `other` differs.
    fn flags_differing_from(&self, other: &RunIdentity) -> String {
        let mut f = Vec::new();
        if self.env_id != other.env_id {
            f.push(format!("--env {}", self.env_id));
        }
        if self.algo != other.algo {
            f.push(format!("--algo {}", self.algo));
        }
        if self.hidden != other.hidden {
            f.push(format!("--hidden {}", self.hidden_flag()));
        }
        f.join(" ")
    }
}

impl std::fmt::Display for RunIdentity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} with --algo {} --hidden {}", self.env_id, self.algo, self.hidden_flag())
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io { path: path.to_path_buf(), source }
}

/// Writes `bytes` to `path` atomically ([`maxent_proto::write_atomic`]; a
/// temp file a killed process leaves is cleared by
/// [`crate::durable::remove_stale_temp_files`] at the next start).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    maxent_proto::write_atomic(path, bytes).map_err(|source| CheckpointError::Io { path: path.to_path_buf(), source })
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Serialises named f32 tensors (with shapes) and string metadata.
pub fn tensors_to_bytes(tensors: &[(String, Vec<usize>, &[f32])], meta: HashMap<String, String>) -> Result<Vec<u8>, CheckpointError> {
    let raw: Vec<(String, Vec<usize>, Vec<u8>)> = tensors.iter().map(|(n, s, v)| (n.clone(), s.clone(), f32_bytes(v))).collect();
    raw_tensors_to_bytes(Dtype::F32, &raw, meta)
}

/// Serialises named tensors already encoded as little-endian `dtype` bytes.
fn raw_tensors_to_bytes(dtype: Dtype, raw: &[(String, Vec<usize>, Vec<u8>)], meta: HashMap<String, String>) -> Result<Vec<u8>, CheckpointError> {
    let views: Vec<(String, TensorView)> = raw
        .iter()
        .map(|(n, s, b)| Ok((n.clone(), TensorView::new(dtype, s.clone(), b)?)))
        .collect::<Result<_, safetensors::SafeTensorError>>()?;
    Ok(safetensors::serialize(views, Some(meta))?)
}

/// Reads every f32 tensor and the metadata of a safetensors file.
pub fn read_tensors(path: &Path, max_bytes: u64) -> Result<(BTreeMap<String, (Vec<usize>, Vec<f32>)>, HashMap<String, String>), CheckpointError> {
    // The size first: a huge (or growing) file is never read into memory.
    let size = std::fs::metadata(path).map_err(io(path))?.len();
    if size > max_bytes {
        return Err(CheckpointError::Meta(format!("{} is {size} bytes, more than a checkpoint of this run can be ({max_bytes})", path.display())));
    }
    let bytes = std::fs::read(path).map_err(io(path))?;
    let st = safetensors::SafeTensors::deserialize(&bytes)?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(CheckpointError::Meta(format!("tensor {name} is {:?}, expected F32", view.dtype())));
        }
        let v: Vec<f32> = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        out.insert(name, (view.shape().to_vec(), v));
    }
    Ok((out, meta.metadata().clone().unwrap_or_default()))
}

/// An RNG's exact position, as text.
pub fn rng_state(r: &ChaCha8Rng) -> String {
    let seed: String = r.get_seed().iter().map(|b| format!("{b:02x}")).collect();
    format!("{seed}:{}:{}", r.get_stream(), r.get_word_pos())
}

/// Rebuilds an RNG from [`rng_state`].
pub fn rng_from_state(s: &str) -> Result<ChaCha8Rng, CheckpointError> {
    use rand::SeedableRng;
    let bad = || CheckpointError::Meta(format!("bad RNG state {s:?}"));
    let mut parts = s.split(':');
    let (hex, stream, pos) = (parts.next().ok_or_else(bad)?, parts.next().ok_or_else(bad)?, parts.next().ok_or_else(bad)?);
    if hex.len() != 64 || !hex.is_ascii() {
        return Err(bad());
    }
    let mut seed = [0u8; 32];
    for (i, b) in seed.iter_mut().enumerate() {
        *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
    }
    let mut r = ChaCha8Rng::from_seed(seed);
    r.set_stream(stream.parse().map_err(|_| bad())?);
    r.set_word_pos(pos.parse().map_err(|_| bad())?);
    Ok(r)
}

/// What a checkpoint holds besides the agent's variables.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CheckpointMeta {
    /// Free-form string entries: counters, config JSON, RNG positions.
    pub entries: BTreeMap<String, String>,
}

/// Saves `agent` (and the buffer, if given) into `dir/learner.safetensors` atomically.
pub fn save(dir: &Path, agent: &Agent, replay: Option<&ReplayBuffer>, meta: &CheckpointMeta) -> Result<(), CheckpointError> {
    let vars = agent.variables();
    if let Some(name) = first_non_finite(&vars) {
        return Err(CheckpointError::NotFinite(name));
    }
    let nstep = replay.and_then(ReplayBuffer::nstep_state);
    let mut tensors: Vec<(String, Vec<usize>, &[f32])> = Vec::new();
    let mut m: HashMap<String, String> = meta.entries.clone().into_iter().collect();
    for (name, v) in &vars {
        match v {
            Variable::Tensor(t) => tensors.push((name.clone(), vec![t.len()], t)),
            // Scalars as exact decimal text (f64 round-trips f32 exactly).
            Variable::Scalar(s) => {
                m.insert(format!("scalar.{name}"), format!("{s:e}"));
            }
        }
    }
    m.insert("rng.agent".into(), rng_state(agent.rng()));
    if let Some(n) = agent.obs_norm() {
        // f64s as JSON numbers: serde_json writes the shortest text that reads back exactly.
        m.insert("obs_norm".into(), serde_json::to_string(n).map_err(|e| CheckpointError::Meta(e.to_string()))?);
    }
    if let Some(r) = replay {
        let names = ["replay.obs", "replay.actions", "replay.rewards", "replay.next_obs", "replay.terminated"];
        for (n, a) in names.iter().zip(r.arrays()) {
            tensors.push((n.to_string(), vec![a.len()], a));
        }
        let (head, len, inserted) = r.position();
        m.insert("replay.position".into(), format!("{head}:{len}:{inserted}"));
        if let Some((of_slot, rest)) = r.return_state() {
            tensors.push(("replay.episode_return".into(), vec![of_slot.len()], of_slot));
            let json = serde_json::to_string(&rest).map_err(|e| CheckpointError::Meta(e.to_string()))?;
            m.insert("replay.returns".into(), json);
        }
        if let Some(d) = r.discounts() {
            tensors.push(("replay.discount".into(), vec![d.len()], d));
        }
        // The n-step adder's windows: steps of running episodes not yet in the ring.
        if let Some(st) = &nstep {
            m.insert("replay.nstep".into(), serde_json::to_string(&st.meta).map_err(|e| CheckpointError::Meta(e.to_string()))?);
            for (n, a) in [("replay.nstep.obs", &st.obs), ("replay.nstep.actions", &st.actions), ("replay.nstep.rewards", &st.rewards), ("replay.nstep.next_obs", &st.next_obs)] {
                tensors.push((n.to_string(), vec![a.len()], &a[..]));
            }
        }
    }
    m.insert("format".into(), "maxent-checkpoint-v1".into());
    let bytes = tensors_to_bytes(&tensors, m.clone())?;
    write_atomic(&dir.join("learner.safetensors"), &bytes)?;
    let sorted: BTreeMap<_, _> = m.into_iter().collect();
    let json = serde_json::to_vec_pretty(&sorted).map_err(|e| CheckpointError::Meta(e.to_string()))?;
    write_atomic(&dir.join("meta.json"), &json)?;
    Ok(())
}

/// The largest counter (env steps, updates, transitions, policy versions) a
/// checkpoint may hold: 2^53, beyond any run (a billion updates a day for
/// 25 years); a poisoned `u64::MAX` would overflow the run's arithmetic.
pub const MAX_COUNTER: u64 = 1 << 53;

/// A checkpoint's counter `key`, checked like wire data: present, a number, at most [`MAX_COUNTER`].
pub fn counter(meta: &CheckpointMeta, key: &str) -> Result<u64, CheckpointError> {
    let text = meta.entries.get(key).ok_or_else(|| CheckpointError::Meta(format!("the checkpoint lacks {key}")))?;
    let v: u64 = text.parse().map_err(|e| CheckpointError::Meta(format!("checkpoint counter {key} = {:?}: {e}", maxent_proto::codec::short(text, 32))))?;
    if v > MAX_COUNTER {
        return Err(CheckpointError::Meta(format!("checkpoint counter {key} = {v} is beyond {MAX_COUNTER}: not a checkpoint this learner wrote")));
    }
    Ok(v)
}

/// Loads a checkpoint into `agent` (and `replay`, if given and saved); returns the metadata.
///
/// With `asked`, a checkpoint recorded for another env, algorithm or hidden
/// widths is refused with [`CheckpointError::Mismatch`] before anything is
/// loaded. On any error `agent` and `replay` are unchanged.
pub fn load(dir: &Path, asked: Option<&RunIdentity>, agent: &mut Agent, replay: Option<&mut ReplayBuffer>) -> Result<CheckpointMeta, CheckpointError> {
    let path = dir.join("learner.safetensors");
    // The networks with their Adam moments and targets (a few times the
    // parameters), the replay buffer this run could hold, and room for metadata.
    let nets = agent.variables().values().map(|v| match v { Variable::Tensor(t) => t.len() as u64 * 4, Variable::Scalar(_) => 8 }).sum::<u64>();
    let buffer = replay.as_ref().map_or(0, |r| r.capacity() as u64 * (ReplayBuffer::bytes_per_transition(r.obs_dim(), r.act_dim()) as u64 + 4));
    let (tensors, meta) = read_tensors(&path, 2 * nets + buffer + (64 << 20))?;
    if meta.get("format").map(String::as_str) != Some("maxent-checkpoint-v1") {
        return Err(CheckpointError::Meta(format!("{} is not a maxent checkpoint", path.display())));
    }
    if let (Some(asked), Some(found)) = (asked, RunIdentity::recorded(&meta)) {
        if &found != asked {
            return Err(CheckpointError::Mismatch { dir: dir.to_path_buf(), found, asked: asked.clone() });
        }
    }
    let mut vars = BTreeMap::new();
    for (name, (_, v)) in &tensors {
        if !name.starts_with("replay.") {
            vars.insert(name.clone(), Variable::Tensor(v.clone()));
        }
    }
    for (k, s) in &meta {
        if let Some(name) = k.strip_prefix("scalar.") {
            let x: f64 = s.parse().map_err(|_| CheckpointError::Meta(format!("bad scalar {k} = {s:?}")))?;
            vars.insert(name.to_string(), Variable::Scalar(x));
        }
    }
    if let Some(name) = first_non_finite(&vars) {
        return Err(CheckpointError::NotFinite(name));
    }
    let rng = rng_from_state(meta.get("rng.agent").ok_or_else(|| CheckpointError::Meta("no rng.agent".into()))?)?;
    let mut next = agent.clone();
    next.load_variables(&vars)?;
    *next.rng_mut() = rng;
    // --normalize-obs: the statistics go on from the checkpoint's (a run and
    // its checkpoint must agree on whether observations are normalised).
    match (meta.get("obs_norm"), agent.obs_norm().is_some()) {
        (Some(text), true) => {
            let n: crate::obs_norm::ObsNorm = serde_json::from_str(text).map_err(|e| CheckpointError::Meta(format!("bad obs_norm: {e}")))?;
            next.set_obs_norm(n).map_err(|e| CheckpointError::Meta(format!("bad obs_norm: {e}")))?;
        }
        (None, false) => {}
        (Some(_), false) => return Err(CheckpointError::Meta("the checkpoint's networks take normalised observations: resume with --normalize-obs".into())),
        (None, true) => return Err(CheckpointError::Meta("the checkpoint's networks take raw observations: resume without --normalize-obs".into())),
    }
    if let Some(r) = replay {
        if let Some(pos) = meta.get("replay.position") {
            let p: Vec<u64> = pos.split(':').map(|x| x.parse().unwrap_or(u64::MAX)).collect();
            let get = |n: &str| tensors.get(n).map(|t| t.1.clone()).ok_or_else(|| CheckpointError::Meta(format!("no {n}")));
            if p.len() != 3 || p.contains(&u64::MAX) {
                return Err(CheckpointError::Meta(format!("bad replay.position {pos:?}")));
            }
            let arrays = [get("replay.obs")?, get("replay.actions")?, get("replay.rewards")?, get("replay.next_obs")?, get("replay.terminated")?];
            let returns = match meta.get("replay.returns") {
                Some(text) => {
                    let rest: crate::replay::ReturnMeta =
                        serde_json::from_str(text).map_err(|e| CheckpointError::Meta(format!("bad replay.returns: {e}")))?;
                    let of_slot = get("replay.episode_return")?;
                    let late = rest.open.values().flat_map(|e| &e.inserts).any(|&k| k >= p[2]);
                    if of_slot.len() as u64 != p[1] || late {
                        return Err(CheckpointError::Meta(format!("bad replay.returns ({} returns for {} transitions)", of_slot.len(), p[1])));
                    }
                    Some((of_slot, rest))
                }
                None => None,
            };
            // n-step rows (`--n-step`): their discounts, checked like the rest.
            let discount = tensors.get("replay.discount").map(|t| t.1.clone());
            if let Some(d) = &discount {
                if r.n_step() == 1 {
                    return Err(CheckpointError::Meta("the checkpoint's buffer holds n-step transitions (replay.discount): resume with the run's --n-step".into()));
                }
                if d.len() as u64 != p[1] || !d.iter().all(|x| x.is_finite() && (0.0..=1.0).contains(x)) {
                    return Err(CheckpointError::Meta(format!("bad replay.discount ({} values for {} transitions, each in [0, 1])", d.len(), p[1])));
                }
            }
            // The n-step adder's windows, checked against this run's --n-step and sizes.
            let nstep = match meta.get("replay.nstep") {
                Some(text) => {
                    let m: crate::nstep::NStepMeta = serde_json::from_str(text).map_err(|e| CheckpointError::Meta(format!("bad replay.nstep: {e}")))?;
                    let st = crate::nstep::NStepState { meta: m, obs: get("replay.nstep.obs")?, actions: get("replay.nstep.actions")?, rewards: get("replay.nstep.rewards")?, next_obs: get("replay.nstep.next_obs")? };
                    r.check_nstep_state(&st).map_err(|e| CheckpointError::Meta(format!("bad replay.nstep: {e}")))?;
                    Some(st)
                }
                None => None,
            };
            // Checked above: restore_returns, restore_discounts and
            // restore_nstep cannot fail after restore has succeeded, so an
            // error leaves `replay` unchanged.
            r.restore(arrays, p[0] as usize, p[1] as usize, p[2])?;
            r.restore_returns(returns)?;
            r.restore_discounts(discount)?;
            r.restore_nstep(nstep)?;
        }
    }
    *agent = next;
    Ok(CheckpointMeta { entries: meta.into_iter().filter(|(k, _)| !k.starts_with("scalar.")).collect() })
}

/// Writes the policy alone (see the module doc for names) to `path`, atomically.
pub fn export_policy(path: &Path, agent: &Agent, env_id: &str, act_low: &[f32], act_high: &[f32]) -> Result<(), CheckpointError> {
    write_atomic(path, &policy_to_bytes(agent, env_id, act_low, act_high)?)
}

/// The policy export's bytes (also what crosses the wire to actors).
pub fn policy_to_bytes(agent: &Agent, env_id: &str, act_low: &[f32], act_high: &[f32]) -> Result<Vec<u8>, CheckpointError> {
    policy_to_bytes_as(agent, env_id, act_low, act_high, WireDtype::F32)
}

pub use maxent_proto::policy::WireDtype;

/// [`policy_to_bytes`] with the tensors in `dtype`, written by the policy
/// format's own writer ([`maxent_proto::policy::to_safetensors`], beside its
/// reader). A weight that f16 cannot hold (|w| > 65504) is refused, never
/// stored as an infinity.
pub fn policy_to_bytes_as(agent: &Agent, env_id: &str, act_low: &[f32], act_high: &[f32], dtype: WireDtype) -> Result<Vec<u8>, CheckpointError> {
    let (policy, params) = agent.policy().map_err(|e| CheckpointError::NotFinite(format!("pi ({e})")))?;
    if !params.iter().all(|x| x.is_finite()) {
        return Err(CheckpointError::NotFinite("pi".into()));
    }
    let mlp = &policy.mlp;
    let sizes = mlp.sizes();
    let cfg = maxent_proto::policy::PolicyConfig {
        env_id: env_id.to_string(),
        obs_dim: sizes[0],
        act_dim: policy.act_dim,
        hidden: sizes[1..sizes.len() - 1].to_vec(),
        log_std_min: LOG_STD_MIN,
        log_std_max: LOG_STD_MAX,
        act_low: act_low.to_vec(),
        act_high: act_high.to_vec(),
        obs_norm: agent.obs_norm().map(crate::obs_norm::ObsNorm::snapshot),
    };
    let layers: Vec<(&[f32], &[f32])> = (0..mlp.n_layers())
        .map(|l| {
            let (w, b) = mlp.layer_ranges(l);
            (&params[w], &params[b])
        })
        .collect();
    maxent_proto::policy::to_safetensors(&cfg, &layers, dtype).map_err(|e| match e {
        maxent_proto::policy::PolicyError::Format(m) if m.contains("f16") || m.contains("NaN") => CheckpointError::NotFinite(format!("pi: {m}")),
        other => CheckpointError::Meta(format!("policy file: {other}")),
    })
}

