//! The policy network as the wire carries it: a candle MLP
//! `obs -> [mu | log_std]` (ReLU between `Linear` layers named `l0`, `l1`,
//! ...), and acting with it: the deterministic action `tanh(mu)` or a sample
//! `tanh(mu + exp(clamp(log_std)) * eps)`, scaled to the env's bounds.
//!
//! File format (`policy.safetensors`): tensors `l{i}.weight` `[out, in]` and
//! `l{i}.bias` `[out]`; metadata `format = maxent-policy-v1`, `env_id`,
//! `obs_dim`, `act_dim`, `hidden` (comma-separated widths), `log_std_min`,
//! `log_std_max`, `act_low`, `act_high` (JSON arrays of f32). Tensors are
//! f32, or f16 in a broadcast that asks for half the bytes ([`WireDtype`]).
//! A policy that normalises its observations (`--normalize-obs`) is
//! `format = maxent-policy-v2`: also tensors `obs_norm.mean` and
//! `obs_norm.std` `[obs_dim]` (always f32) and metadata `obs_clip`; its input
//! is `clamp((obs - mean) / std, -obs_clip, obs_clip)` in f32
//! ([`ObsNormalization::apply`]), wherever it acts.
//! [`to_safetensors`] writes it (the learner's policy export and broadcast),
//! [`PolicyNet::from_safetensors`] reads it.
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Linear, VarBuilder};

/// Errors loading or running a policy.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("policy file: {0}")]
    Format(String),
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("policy is for {policy} (obs {obs_dim}, act {act_dim}), the env is {env} (obs {env_obs}, act {env_act})")]
    Mismatch { policy: String, obs_dim: usize, act_dim: usize, env: String, env_obs: usize, env_act: usize },
    #[error("observation has {got} values, the policy takes {expected}")]
    Obs { got: usize, expected: usize },
    #[error("the policy's output holds a NaN or an infinity")]
    NotFinite,
}

/// How a policy file's tensors are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WireDtype {
    /// The learner's f32 weights, exactly.
    #[default]
    F32,
    /// IEEE half precision: half the bytes; each weight rounded to the
    /// nearest f16 (relative error at most 2^-11 for |w| >= 6.1e-5, absolute
    /// at most 3e-8 below). Actors widen it back to f32 and act in f32.
    F16,
}

impl std::str::FromStr for WireDtype {
    type Err = String;
    fn from_str(s: &str) -> Result<WireDtype, String> {
        match s {
            "f32" => Ok(WireDtype::F32),
            "f16" => Ok(WireDtype::F16),
            other => Err(format!("{other:?}: expected f32 or f16")),
        }
    }
}

/// Writes a policy file: `cfg` and, per layer `l0, l1, ...`, its weight
/// (`[out, in]` row-major) and bias, stored as `dtype`. Refused: layers
/// whose sizes are not `cfg`'s, a non-finite weight, and in f16 a weight
/// beyond f16's range (never stored as an infinity).
pub fn to_safetensors(cfg: &PolicyConfig, layers: &[(&[f32], &[f32])], dtype: WireDtype) -> Result<Vec<u8>, PolicyError> {
    check_config(cfg)?;
    if let Some(n) = &cfg.obs_norm {
        n.check(cfg.obs_dim)?;
    }
    let mut sizes = vec![cfg.obs_dim];
    sizes.extend_from_slice(&cfg.hidden);
    sizes.push(2 * cfg.act_dim);
    if layers.len() + 1 != sizes.len() {
        return Err(PolicyError::Format(format!("{} layers for sizes {sizes:?}", layers.len())));
    }
    let mut raw: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(2 * layers.len());
    for (l, (&(w, b), io)) in layers.iter().zip(sizes.windows(2)).enumerate() {
        let (i, o) = (io[0], io[1]);
        if w.len() != o * i || b.len() != o {
            return Err(PolicyError::Format(format!("layer {l}: {} weights and {} biases for {i} -> {o}", w.len(), b.len())));
        }
        for (name, shape, v) in [(format!("l{l}.weight"), vec![o, i], w), (format!("l{l}.bias"), vec![o], b)] {
            let mut bytes = Vec::with_capacity(4 * v.len());
            for &x in v {
                if !x.is_finite() {
                    return Err(PolicyError::Format(format!("{name} holds a NaN or an infinity")));
                }
                match dtype {
                    WireDtype::F32 => bytes.extend_from_slice(&x.to_le_bytes()),
                    WireDtype::F16 => {
                        let h = half::f16::from_f32(x);
                        if !h.is_finite() {
                            return Err(PolicyError::Format(format!("{name} holds {x:e}, beyond f16's 65504")));
                        }
                        bytes.extend_from_slice(&h.to_le_bytes());
                    }
                }
            }
            raw.push((name, shape, bytes));
        }
    }
    let json = |v: &[f32]| serde_json::to_string(v).unwrap_or_default();
    let hidden: Vec<String> = cfg.hidden.iter().map(|h| h.to_string()).collect();
    let mut norm_views = Vec::new();
    if let Some(n) = &cfg.obs_norm {
        for (name, v) in [("obs_norm.mean", &n.mean), ("obs_norm.std", &n.std)] {
            norm_views.push((name.to_string(), vec![v.len()], v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>()));
        }
    }
    let format = if cfg.obs_norm.is_some() { "maxent-policy-v2" } else { "maxent-policy-v1" };
    let mut meta: std::collections::HashMap<String, String> = [
        ("format", format.to_string()),
        ("env_id", cfg.env_id.clone()),
        ("obs_dim", cfg.obs_dim.to_string()),
        ("act_dim", cfg.act_dim.to_string()),
        ("hidden", hidden.join(",")),
        ("log_std_min", cfg.log_std_min.to_string()),
        ("log_std_max", cfg.log_std_max.to_string()),
        ("act_low", json(&cfg.act_low)),
        ("act_high", json(&cfg.act_high)),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    if let Some(n) = &cfg.obs_norm {
        meta.insert("obs_clip".into(), n.clip.to_string());
    }
    let st_dtype = match dtype {
        WireDtype::F32 => safetensors::Dtype::F32,
        WireDtype::F16 => safetensors::Dtype::F16,
    };
    let views = raw
        .iter()
        .map(|(n, s, b)| safetensors::tensor::TensorView::new(st_dtype, s.clone(), b).map(|v| (n.clone(), v)))
        .chain(norm_views.iter().map(|(n, s, b)| safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b).map(|v| (n.clone(), v))))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| PolicyError::Format(e.to_string()))?;
    safetensors::serialize(views, Some(meta)).map_err(|e| PolicyError::Format(e.to_string()))
}

/// The policy's shape and action space.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyConfig {
    pub env_id: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub hidden: Vec<usize>,
    pub log_std_min: f32,
    pub log_std_max: f32,
    pub act_low: Vec<f32>,
    pub act_high: Vec<f32>,
    /// The observation normalisation the network was trained with (`None`: raw observations).
    pub obs_norm: Option<ObsNormalization>,
}

/// What a policy does to an observation before its first layer: `clamp((obs
/// - mean) / std, -clip, clip)`, element by element in f32 (the learner, the
/// actors, the Python loader and the ONNX graph all compute exactly this).
#[derive(Debug, Clone, PartialEq)]
pub struct ObsNormalization {
    /// `[obs_dim]`
    pub mean: Vec<f32>,
    /// `[obs_dim]`, each > 0.
    pub std: Vec<f32>,
    /// The bound of a normalised value (> 0).
    pub clip: f32,
}

impl ObsNormalization {
    /// Normalises `obs` (rows of `mean.len()` values) into `out`.
    pub fn apply(&self, obs: &[f32], out: &mut Vec<f32>) {
        out.clear();
        let d = self.mean.len().max(1);
        out.extend(obs.iter().enumerate().map(|(k, &o)| ((o - self.mean[k % d]) / self.std[k % d]).clamp(-self.clip, self.clip)));
    }

    /// Normalises `obs` in place.
    pub fn apply_in_place(&self, obs: &mut [f32]) {
        let d = self.mean.len().max(1);
        for (k, o) in obs.iter_mut().enumerate() {
            *o = ((*o - self.mean[k % d]) / self.std[k % d]).clamp(-self.clip, self.clip);
        }
    }

    fn check(&self, obs_dim: usize) -> Result<(), PolicyError> {
        if self.mean.len() != obs_dim || self.std.len() != obs_dim {
            return Err(PolicyError::Format(format!("obs_norm has {} means and {} stds for {obs_dim} observations", self.mean.len(), self.std.len())));
        }
        let finite_positive = self.std.iter().all(|s| s.is_finite() && *s > 0.0) && self.clip.is_finite() && self.clip > 0.0;
        if !finite_positive || !self.mean.iter().all(|m| m.is_finite()) {
            return Err(PolicyError::Format("obs_norm must be finite, with std and obs_clip > 0".into()));
        }
        Ok(())
    }
}

/// The candle policy network.
#[derive(Debug, Clone)]
pub struct PolicyNet {
    pub cfg: PolicyConfig,
    layers: Vec<Linear>,
}

impl PolicyNet {
    /// Builds the network from `vb` (`l0`, `l1`, ... under it).
    pub fn new(cfg: PolicyConfig, vb: VarBuilder) -> candle_core::Result<PolicyNet> {
        let mut sizes = vec![cfg.obs_dim];
        sizes.extend_from_slice(&cfg.hidden);
        sizes.push(2 * cfg.act_dim);
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| candle_nn::linear(w[0], w[1], vb.pp(format!("l{i}"))))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(PolicyNet { cfg, layers })
    }

    /// Loads a `policy.safetensors` from its bytes.
    pub fn from_safetensors(bytes: &[u8]) -> Result<PolicyNet, PolicyError> {
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes).map_err(|e| PolicyError::Format(e.to_string()))?;
        let m = meta.metadata().clone().unwrap_or_default();
        let get = |k: &str| m.get(k).cloned().ok_or_else(|| PolicyError::Format(format!("metadata lacks {k}")));
        let format = get("format")?;
        if format != "maxent-policy-v1" && format != "maxent-policy-v2" {
            return Err(PolicyError::Format("not a maxent-policy-v1 or -v2 file".into()));
        }
        let num = |k: &str| -> Result<usize, PolicyError> { get(k)?.parse().map_err(|_| PolicyError::Format(format!("bad {k}"))) };
        let f = |k: &str| -> Result<f32, PolicyError> { get(k)?.parse().map_err(|_| PolicyError::Format(format!("bad {k}"))) };
        let arr = |k: &str| -> Result<Vec<f32>, PolicyError> { serde_json::from_str(&get(k)?).map_err(|_| PolicyError::Format(format!("bad {k}"))) };
        let hidden: Vec<usize> = get("hidden")?
            .split(',')
            .filter(|s| !s.is_empty())
            .map(|s| s.parse().map_err(|_| PolicyError::Format("bad hidden".into())))
            .collect::<Result<_, _>>()?;
        let cfg = PolicyConfig {
            env_id: get("env_id")?,
            obs_dim: num("obs_dim")?,
            act_dim: num("act_dim")?,
            hidden,
            log_std_min: f("log_std_min")?,
            log_std_max: f("log_std_max")?,
            act_low: arr("act_low")?,
            act_high: arr("act_high")?,
            obs_norm: None,
        };
        check_config(&cfg)?;
        // The tensor data is read once, and each tensor copied once (an actor
        // does this on every broadcast); safetensors 0.8 has no accessor for
        // the metadata of a deserialized file, so its small header is parsed
        // twice (above and in `checked_tensors`).
        let mut tensors = checked_tensors(bytes)?;
        let mut cfg = cfg;
        let norm = (tensors.remove("obs_norm.mean"), tensors.remove("obs_norm.std"));
        cfg.obs_norm = match (format.as_str(), norm) {
            ("maxent-policy-v1", (None, None)) => None,
            ("maxent-policy-v2", (Some(mean), Some(std))) => {
                let n = ObsNormalization { mean: mean.to_vec1()?, std: std.to_vec1()?, clip: f("obs_clip")? };
                n.check(cfg.obs_dim)?;
                Some(n)
            }
            _ => return Err(PolicyError::Format("a v2 policy has obs_norm.mean, obs_norm.std and obs_clip; a v1 policy none of them".into())),
        };
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        Ok(PolicyNet::new(cfg, vb)?)
    }

    /// Loads a policy for an env of this spec: sizes must match, and the
    /// file's action bounds must be the spec's (acting uses the spec's: a
    /// file's bounds are never trusted).
    pub fn for_env(bytes: &[u8], spec: &crate::EnvSpec) -> Result<PolicyNet, PolicyError> {
        let mut p = Self::from_safetensors(bytes)?;
        p.check_env(spec)?;
        if p.cfg.act_low != spec.act_low || p.cfg.act_high != spec.act_high {
            return Err(PolicyError::Format(format!("action bounds differ from {}'s", spec.id)));
        }
        p.cfg.act_low = spec.act_low.clone();
        p.cfg.act_high = spec.act_high.clone();
        Ok(p)
    }

    /// Loads a policy file (for an env of `spec`: see [`PolicyNet::for_env`]).
    pub fn load(path: &std::path::Path, spec: &crate::EnvSpec) -> Result<PolicyNet, PolicyError> {
        let bytes = std::fs::read(path).map_err(|e| PolicyError::Format(format!("{}: {e}", path.display())))?;
        Self::for_env(&bytes, spec)
    }

    /// Checks that the policy fits an env of this spec.
    pub fn check_env(&self, spec: &crate::EnvSpec) -> Result<(), PolicyError> {
        if spec.obs_dim != self.cfg.obs_dim || spec.act_dim != self.cfg.act_dim {
            return Err(PolicyError::Mismatch {
                policy: self.cfg.env_id.clone(),
                obs_dim: self.cfg.obs_dim,
                act_dim: self.cfg.act_dim,
                env: spec.id.clone(),
                env_obs: spec.obs_dim,
                env_act: spec.act_dim,
            });
        }
        Ok(())
    }

    /// Actions for `n` observations (`obs` is `[n, obs_dim]`): in the policy's
    /// [-1, 1] space (for the replay buffer) and scaled to the env's bounds.
    /// `eps` (`[n, act_dim]`) is the sampling noise; `None` gives `tanh(mu)`.
    pub fn act(&self, obs: &[f32], n: usize, eps: Option<&[f32]>) -> Result<(Vec<f32>, Vec<f32>), PolicyError> {
        let (od, ad) = (self.cfg.obs_dim, self.cfg.act_dim);
        if obs.len() != n * od {
            return Err(PolicyError::Obs { got: obs.len(), expected: n * od });
        }
        let normalised;
        let obs = match &self.cfg.obs_norm {
            Some(norm) => {
                let mut v = Vec::with_capacity(obs.len());
                norm.apply(obs, &mut v);
                normalised = v;
                &normalised[..]
            }
            None => obs,
        };
        let x = Tensor::from_slice(obs, (n, od), &Device::Cpu)?;
        let head = self.forward(&x)?;
        debug_assert_eq!(head.dims(), &[n, 2 * ad]);
        let head: Vec<f32> = head.flatten_all()?.to_vec1()?;
        let mut unit = Vec::with_capacity(n * ad);
        let mut scaled = Vec::with_capacity(n * ad);
        for b in 0..n {
            for i in 0..ad {
                let mu = head[b * 2 * ad + i];
                let u = match eps {
                    Some(e) => {
                        let log_std = head[b * 2 * ad + ad + i].clamp(self.cfg.log_std_min, self.cfg.log_std_max);
                        mu + log_std.exp() * e[b * ad + i]
                    }
                    None => mu,
                };
                if !u.is_finite() {
                    return Err(PolicyError::NotFinite);
                }
                let a = u.tanh();
                let (lo, hi) = (self.cfg.act_low[i], self.cfg.act_high[i]);
                unit.push(a);
                scaled.push(lo + (a + 1.0) * 0.5 * (hi - lo));
            }
        }
        Ok((unit, scaled))
    }
}

/// The most hidden layers, and the widest layer, a policy file may declare.
const MAX_LAYERS: usize = 16;
const MAX_WIDTH: usize = 65_536;

/// Metadata a policy may carry: sizes in range, log-std limits finite with
/// `min < max`, action bounds finite with `low < high`.
fn check_config(c: &PolicyConfig) -> Result<(), PolicyError> {
    let bad = |m: &str| Err(PolicyError::Format(m.to_string()));
    if c.obs_dim == 0 || c.act_dim == 0 || c.obs_dim > MAX_WIDTH || c.act_dim > MAX_WIDTH {
        return bad("obs_dim/act_dim out of range");
    }
    if c.hidden.len() > MAX_LAYERS || c.hidden.iter().any(|&h| h == 0 || h > MAX_WIDTH) {
        return bad("hidden widths out of range");
    }
    if !(c.log_std_min.is_finite() && c.log_std_max.is_finite() && c.log_std_min < c.log_std_max) {
        return bad("log_std_min/log_std_max must be finite with min < max");
    }
    if c.act_low.len() != c.act_dim || c.act_high.len() != c.act_dim {
        return bad("action bounds do not match act_dim");
    }
    if !c.act_low.iter().zip(&c.act_high).all(|(l, h)| l.is_finite() && h.is_finite() && l < h) {
        return bad("action bounds must be finite with low < high");
    }
    Ok(())
}

/// The file's tensors, each checked to be f32 (or f16, widened to f32) and finite (the network's
/// [`VarBuilder`] then checks names and shapes).
fn checked_tensors(bytes: &[u8]) -> Result<std::collections::HashMap<String, Tensor>, PolicyError> {
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| PolicyError::Format(e.to_string()))?;
    let mut out = std::collections::HashMap::new();
    for (name, view) in st.tensors() {
        let not_finite = || PolicyError::Format(format!("tensor {} holds a NaN or an infinity", crate::codec::short(&name, 32)));
        let t = match view.dtype() {
            safetensors::Dtype::F32 => {
                if !view.data().chunks_exact(4).all(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite()) {
                    return Err(not_finite());
                }
                Tensor::from_raw_buffer(view.data(), DType::F32, view.shape(), &Device::Cpu)?
            }
            // A compact broadcast (`learner --broadcast-dtype f16`): widened
            // to f32 here, once, so acting is f32 as with any policy.
            safetensors::Dtype::F16 => {
                let v: Vec<f32> = view.data().chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect();
                if !v.iter().all(|x| x.is_finite()) {
                    return Err(not_finite());
                }
                Tensor::from_vec(v, view.shape(), &Device::Cpu)?
            }
            _ => return Err(PolicyError::Format(format!("tensor {} is neither f32 nor f16", crate::codec::short(&name, 32)))),
        };
        out.insert(name, t);
    }
    Ok(out)
}

/// The forward pass of `Linear` layers with a ReLU between each two (none
/// after the last): every MLP of maxent, the actors' policy and the
/// learner's candle networks.
pub fn relu_mlp(layers: &[Linear], xs: &Tensor) -> candle_core::Result<Tensor> {
    let mut x = xs.clone();
    for (i, l) in layers.iter().enumerate() {
        x = l.forward(&x)?;
        if i + 1 < layers.len() {
            x = x.relu()?;
        }
    }
    Ok(x)
}

impl Module for PolicyNet {
    /// `[n, obs_dim] -> [n, 2 act_dim]` (`mu | raw log_std`).
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        relu_mlp(&self.layers, xs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn the_writer_round_trips_through_the_reader_and_refuses_what_it_cannot_hold() {
        let spec = crate::EnvSpec::lookup("InvertedPendulum-v5").unwrap();
        let cfg = PolicyConfig { env_id: spec.id.clone(), obs_dim: 4, act_dim: 1, hidden: vec![3], log_std_min: -5.0, log_std_max: 2.0, act_low: spec.act_low.clone(), act_high: spec.act_high.clone(), obs_norm: None };
        let (w0, b0, w1, b1): (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) = ((0..12).map(|k| k as f32 * 0.1 - 0.5).collect(), vec![0.1, -0.2, 0.3], (0..6).map(|k| 0.25 - k as f32 * 0.1).collect(), vec![0.05, -1.0]);
        let layers = [(&w0[..], &b0[..]), (&w1[..], &b1[..])];
        let obs = [0.1f32, -0.2, 0.3, 0.05];
        let act = |bytes: &[u8]| PolicyNet::for_env(bytes, &spec).unwrap().act(&obs, 1, None).unwrap().0;
        let f32_file = to_safetensors(&cfg, &layers, WireDtype::F32).unwrap();
        assert_eq!(PolicyNet::from_safetensors(&f32_file).unwrap().cfg, cfg);
        let f16_file = to_safetensors(&cfg, &layers, WireDtype::F16).unwrap();
        assert!(f16_file.len() < f32_file.len());
        let (a32, a16) = (act(&f32_file), act(&f16_file));
        assert!((a32[0] - a16[0]).abs() < 1e-2, "{a32:?} {a16:?}");
        assert!(to_safetensors(&cfg, &layers[..1], WireDtype::F32).is_err(), "a layer short");
        let nan = [f32::NAN, 0.0, 0.0];
        assert!(to_safetensors(&cfg, &[(&w0[..], &nan[..]), layers[1]], WireDtype::F32).is_err());
        let big = [7e4f32, 0.0, 0.0];
        assert!(to_safetensors(&cfg, &[(&w0[..], &big[..]), layers[1]], WireDtype::F32).is_ok());
        assert!(to_safetensors(&cfg, &[(&w0[..], &big[..]), layers[1]], WireDtype::F16).is_err(), "beyond f16's range");
        assert_eq!("f16".parse::<WireDtype>(), Ok(WireDtype::F16));
        assert!("bf16".parse::<WireDtype>().is_err());
    }

    #[test]
    fn a_normalising_policy_is_v2_and_acts_on_normalised_observations() {
        let spec = crate::EnvSpec::lookup("InvertedPendulum-v5").unwrap();
        let raw = PolicyConfig { env_id: spec.id.clone(), obs_dim: 4, act_dim: 1, hidden: vec![3], log_std_min: -5.0, log_std_max: 2.0, act_low: spec.act_low.clone(), act_high: spec.act_high.clone(), obs_norm: None };
        let norm = ObsNormalization { mean: vec![1.0, -2.0, 0.5, 0.0], std: vec![2.0, 0.5, 1.0, 4.0], clip: 3.0 };
        let cfg = PolicyConfig { obs_norm: Some(norm.clone()), ..raw.clone() };
        let (w0, b0, w1, b1): (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) = ((0..12).map(|k| k as f32 * 0.1 - 0.5).collect(), vec![0.1, -0.2, 0.3], (0..6).map(|k| 0.25 - k as f32 * 0.1).collect(), vec![0.05, -1.0]);
        let layers = [(&w0[..], &b0[..]), (&w1[..], &b1[..])];
        let file = to_safetensors(&cfg, &layers, WireDtype::F16).unwrap();
        let p = PolicyNet::from_safetensors(&file).unwrap();
        assert_eq!(p.cfg.obs_norm.as_ref(), Some(&norm), "the statistics travel in f32, also in an f16 broadcast");
        let obs = [3.0f32, -2.0, 100.0, -1.0];
        let mut normalised = Vec::new();
        norm.apply(&obs, &mut normalised);
        assert_eq!(normalised, vec![1.0, 0.0, 3.0, -0.25], "(obs - mean) / std, clipped to 3");
        let plain = PolicyNet::from_safetensors(&to_safetensors(&raw, &layers, WireDtype::F16).unwrap()).unwrap();
        assert_eq!(p.act(&obs, 1, None).unwrap(), plain.act(&normalised, 1, None).unwrap());
        let bad = PolicyConfig { obs_norm: Some(ObsNormalization { std: vec![1.0, 0.0, 1.0, 1.0], ..norm }), ..raw };
        assert!(to_safetensors(&bad, &layers, WireDtype::F32).is_err(), "a zero std");
    }

    /// A policy file for InvertedPendulum-v5 (obs 4, act 1, hidden [3]), weights `w`, metadata overridden.
    fn file(w: f32, overrides: &[(&str, &str)]) -> Vec<u8> {
        file_as(safetensors::Dtype::F32, w, overrides)
    }

    /// [`file`] with the tensors in `dtype` (F32 or F16).
    fn file_as(dtype: safetensors::Dtype, w: f32, overrides: &[(&str, &str)]) -> Vec<u8> {
        let sizes = [4usize, 3, 2];
        let mut bufs = Vec::new();
        for (i, s) in sizes.windows(2).enumerate() {
            bufs.push((format!("l{i}.weight"), vec![s[1], s[0]], vec![w; s[0] * s[1]]));
            bufs.push((format!("l{i}.bias"), vec![s[1]], vec![w; s[1]]));
        }
        let bytes = |v: Vec<f32>| -> Vec<u8> {
            match dtype {
                safetensors::Dtype::F16 => v.iter().flat_map(|&x| half::f16::from_f32(x).to_le_bytes()).collect(),
                safetensors::Dtype::BF16 => v.iter().flat_map(|&x| half::bf16::from_f32(x).to_le_bytes()).collect(),
                _ => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            }
        };
        let raw: Vec<(String, Vec<usize>, Vec<u8>)> = bufs.into_iter().map(|(n, s, v)| (n, s, bytes(v))).collect();
        let views: Vec<(String, safetensors::tensor::TensorView)> =
            raw.iter().map(|(n, s, b)| (n.clone(), safetensors::tensor::TensorView::new(dtype, s.clone(), b).unwrap())).collect();
        let mut m: HashMap<String, String> = [
            ("format", "maxent-policy-v1"),
            ("env_id", "InvertedPendulum-v5"),
            ("obs_dim", "4"),
            ("act_dim", "1"),
            ("hidden", "3"),
            ("log_std_min", "-5"),
            ("log_std_max", "2"),
            ("act_low", "[-3.0]"),
            ("act_high", "[3.0]"),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        for (k, v) in overrides {
            m.insert(k.to_string(), v.to_string());
        }
        safetensors::serialize(views, Some(m)).unwrap()
    }

    #[test]
    fn a_policy_must_fit_the_spec_and_be_finite() {
        let spec = crate::EnvSpec::lookup("InvertedPendulum-v5").unwrap();
        let p = PolicyNet::for_env(&file(0.1, &[]), &spec).unwrap();
        let (_, scaled) = p.act(&[0.1, 0.2, 0.3, 0.4], 1, Some(&[0.5])).unwrap();
        assert!(scaled[0].abs() <= 3.0);
        for bad in [
            vec![("act_low", "[-3e38]"), ("act_high", "[3e38]")],
            vec![("log_std_min", "NaN")],
            vec![("log_std_min", "2"), ("log_std_max", "-5")],
            vec![("act_low", "[1.0]"), ("act_high", "[-1.0]")],
            vec![("hidden", "1000000")],
            // The tensors are 3 wide: every shape is checked against the metadata.
            vec![("hidden", "4")],
            vec![("hidden", "3,3")],
        ] {
            assert!(PolicyNet::for_env(&file(0.1, &bad), &spec).is_err(), "{bad:?}");
        }
        assert!(PolicyNet::for_env(&file(f32::NAN, &[]), &spec).is_err(), "non-finite weights");
        assert!(PolicyNet::for_env(&file(0.1, &[]), &crate::EnvSpec::lookup("Hopper-v5").unwrap()).is_err(), "another env's sizes");
        // Finite but huge weights give non-finite outputs: an error, never a NaN action.
        let huge = PolicyNet::for_env(&file(3e38, &[]), &spec).unwrap();
        assert!(matches!(huge.act(&[1.0, 1.0, 1.0, 1.0], 1, Some(&[0.5])), Err(PolicyError::NotFinite)));
    }

    #[test]
    fn f16_weights_are_widened_and_checked_like_f32_ones() {
        let spec = crate::EnvSpec::lookup("InvertedPendulum-v5").unwrap();
        let obs = [0.1, 0.2, 0.3, 0.4];
        let (exact, _) = PolicyNet::for_env(&file(0.1, &[]), &spec).unwrap().act(&obs, 1, Some(&[0.5])).unwrap();
        let compact = file_as(safetensors::Dtype::F16, 0.1, &[]);
        assert!(compact.len() < file(0.1, &[]).len(), "f16 is smaller");
        let (rounded, _) = PolicyNet::for_env(&compact, &spec).unwrap().act(&obs, 1, Some(&[0.5])).unwrap();
        // 0.1 in f16 is 0.0999755859375: the means differ by f16's rounding only.
        assert!((exact[0] - rounded[0]).abs() < 1e-3 && exact[0] != rounded[0], "{exact:?} vs {rounded:?}");
        assert!(PolicyNet::for_env(&file_as(safetensors::Dtype::F16, f32::NAN, &[]), &spec).is_err(), "a NaN in f16");
        assert!(PolicyNet::for_env(&file_as(safetensors::Dtype::F16, 1e6, &[]), &spec).is_err(), "an f16 infinity");
        let e = PolicyNet::for_env(&file_as(safetensors::Dtype::BF16, 0.1, &[]), &spec).err().map(|e| e.to_string());
        assert!(e.as_deref().is_some_and(|e| e.contains("neither f32 nor f16")), "{e:?}");
    }
}
