//! A hostile peer's toolkit: payloads built from the wire format itself
//! (the codec's envelope around hand-made messages, policy files written
//! with the `safetensors` crate directly), never through the project's
//! happy-path helpers (no learner export, no actor code).
use std::collections::HashMap;

use maxent_proto::msg::{Control, PolicyWeights, RunInfo, TransitionBatch};
use maxent_proto::{codec, EnvSpec, Message};
use safetensors::tensor::{Dtype, TensorView};

/// A `maxent-policy-v1` file for `spec` with hidden widths `hidden`, every
/// weight equal to `w`, and metadata entries replaced by `overrides`.
pub fn policy_file(spec: &EnvSpec, hidden: &[usize], w: f32, overrides: &[(&str, &str)]) -> Vec<u8> {
    let mut sizes = vec![spec.obs_dim];
    sizes.extend_from_slice(hidden);
    sizes.push(2 * spec.act_dim);
    let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (i, win) in sizes.windows(2).enumerate() {
        let (inp, out) = (win[0], win[1]);
        let bytes = |n: usize| -> Vec<u8> { std::iter::repeat_n(w.to_le_bytes(), n).flatten().collect() };
        bufs.push((format!("l{i}.weight"), vec![out, inp], bytes(out * inp)));
        bufs.push((format!("l{i}.bias"), vec![out], bytes(out)));
    }
    let views: Vec<(String, TensorView)> =
        bufs.iter().map(|(n, s, b)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), b).expect("tensor view"))).collect();
    let mut meta: HashMap<String, String> = HashMap::new();
    let json = |v: &[f32]| serde_json::to_string(v).expect("json");
    meta.insert("format".into(), "maxent-policy-v1".into());
    meta.insert("env_id".into(), spec.id.clone());
    meta.insert("obs_dim".into(), spec.obs_dim.to_string());
    meta.insert("act_dim".into(), spec.act_dim.to_string());
    meta.insert("hidden".into(), hidden.iter().map(|h| h.to_string()).collect::<Vec<_>>().join(","));
    meta.insert("log_std_min".into(), "-5".into());
    meta.insert("log_std_max".into(), "2".into());
    meta.insert("act_low".into(), json(&spec.act_low));
    meta.insert("act_high".into(), json(&spec.act_high));
    for (k, v) in overrides {
        meta.insert(k.to_string(), v.to_string());
    }
    safetensors::serialize(views, Some(meta)).expect("serialize")
}

/// A policy message on the wire.
pub fn policy_msg(epoch: u64, version: u64, file: Vec<u8>) -> Vec<u8> {
    codec::encode(&Message::Policy(PolicyWeights { epoch, version, updates: 0, published_us: 0, safetensors: file }))
}

/// A control message on the wire.
pub fn control_msg(epoch: u64, paused: bool) -> Vec<u8> {
    codec::encode(&Message::Control(Control { epoch, warmup: false, paused, policy_version: u64::MAX, inserted: 0, updates: 0, acks: vec![], window: 0 }))
}

/// An info reply on the wire.
pub fn info_msg(info: RunInfo) -> Vec<u8> {
    codec::encode(&Message::RunInfo(info))
}

/// A batch of `n` plausible transitions from `id`.
pub fn batch(spec: &EnvSpec, id: &str, incarnation: u64, seq: u64, n: usize) -> TransitionBatch {
    TransitionBatch {
        actor_id: id.into(),
        seq,
        incarnation,
        policy_version: 1, // a policy's actions (random ones after --start-steps are discarded)
        obs: vec![0.01; n * spec.obs_dim],
        actions: vec![0.0; n * spec.act_dim],
        rewards: vec![1.0; n],
        next_obs: vec![0.01; n * spec.obs_dim],
        terminated: vec![false; n],
        truncated: vec![false; n],
        env_index: vec![0; n],
        episode_step: (0..n as u32).collect(),
        lockstep_state: None,
    }
}

/// A transitions message on the wire.
pub fn transitions_msg(b: TransitionBatch) -> Vec<u8> {
    codec::encode(&Message::Transitions(b))
}

/// A zenoh peer configuration that connects to `endpoint` (plain).
pub fn peer_config(endpoint: &str) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| c.insert_json5(k, v).unwrap_or_else(|e| panic!("zenoh config {k}: {e}"));
    set(&mut c, "mode", "\"peer\"");
    set(&mut c, "connect/endpoints", &format!("[\"{endpoint}\"]"));
    set(&mut c, "scouting/multicast/enabled", "false");
    c
}

/// Every tensor of a safetensors file is finite (f32).
pub fn all_finite(path: &std::path::Path) -> bool {
    let bytes = std::fs::read(path).expect("read safetensors");
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("safetensors");
    st.tensors().iter().all(|(_, v)| v.data().chunks_exact(4).all(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite()))
}
