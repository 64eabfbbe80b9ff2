//! `learner export --onnx`: a policy file as an ONNX model (issue 28), for
//! the runtimes policies reach robots and game engines through
//! (onnxruntime, TensorRT, OpenVINO, Unity Sentis).
//!
//! The graph (opset 13, IR version 8; only `Gemm`, `Relu`, `Slice`,
//! `Tanh`, `Add`, `Mul`, `Clip`, `Identity`, and `Sub`, `Div` for a policy
//! that normalises observations), for `obs: float32[batch, obs_dim]`:
//! a normalising policy's `clip((obs - mean) / std, -clip, clip)` first, then
//! `head = MLP(obs)` (`Gemm` with `transB = 1` on the file's `[out, in]`
//! weights, `Relu` between), `mu = head[:, :act_dim]`, and the
//! deterministic action scaled to the env's bounds,
//! `action = low + (tanh(mu) + 1) * 0.5 * (high - low)`: the operations,
//! in the order and precision, of `maxent_proto::policy::PolicyNet::act`
//! (`actor rollout`, evaluation). With the distribution, also
//! `mean = mu` (before the squash) and
//! `log_std = clip(head[:, act_dim:], log_std_min, log_std_max)`: a sample
//! is `tanh(mean + exp(log_std) * eps)`, scaled the same way.
//!
//! The protobuf is written here (field numbers of `onnx/onnx.proto`): a
//! model of a few tensors needs no protobuf library.
use maxent_proto::policy::PolicyConfig;

/// ONNX's IR version and the default domain's opset the graph uses.
pub const IR_VERSION: u64 = 8;
pub const OPSET: u64 = 13;

/// What the exported graph outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OnnxOutputs {
    /// Also `mean` and `log_std` (the policy's distribution), besides `action`.
    pub distribution: bool,
}

/// Errors exporting a policy.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    #[error("policy: {0}")]
    Policy(#[from] maxent_proto::policy::PolicyError),
    #[error("the policy file's tensor {0} is missing or not f32 of the declared shape")]
    Tensor(String),
}

// --- protobuf wire format ----------------------------------------------------

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn key(out: &mut Vec<u8>, field: u32, wire: u8) {
    varint(out, (u64::from(field) << 3) | u64::from(wire));
}

fn uint(out: &mut Vec<u8>, field: u32, v: u64) {
    key(out, field, 0);
    varint(out, v);
}

fn bytes(out: &mut Vec<u8>, field: u32, b: &[u8]) {
    key(out, field, 2);
    varint(out, b.len() as u64);
    out.extend_from_slice(b);
}

fn string(out: &mut Vec<u8>, field: u32, s: &str) {
    bytes(out, field, s.as_bytes());
}

fn float(out: &mut Vec<u8>, field: u32, f: f32) {
    key(out, field, 5);
    out.extend_from_slice(&f.to_le_bytes());
}

// TensorProto.DataType
const FLOAT: u64 = 1;
const INT64: u64 = 7;
// AttributeProto.AttributeType
const ATTR_FLOAT: u64 = 1;
const ATTR_INT: u64 = 2;

/// A `TensorProto` initializer: `dims`, `data_type`, `name`, `raw_data` (little-endian).
fn tensor(name: &str, dims: &[usize], data_type: u64, raw: &[u8]) -> Vec<u8> {
    let mut t = Vec::with_capacity(raw.len() + 32);
    for &d in dims {
        uint(&mut t, 1, d as u64);
    }
    uint(&mut t, 2, data_type);
    string(&mut t, 8, name);
    bytes(&mut t, 9, raw);
    t
}

fn f32_tensor(name: &str, dims: &[usize], v: &[f32]) -> Vec<u8> {
    tensor(name, dims, FLOAT, &v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())
}

fn i64_tensor(name: &str, v: &[i64]) -> Vec<u8> {
    tensor(name, &[v.len()], INT64, &v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())
}

enum Attr {
    Int(&'static str, i64),
    Float(&'static str, f32),
}

/// A `NodeProto`: inputs, outputs, name, op_type, attributes.
fn node(op: &str, name: &str, inputs: &[&str], outputs: &[&str], attrs: &[Attr]) -> Vec<u8> {
    let mut n = Vec::new();
    for i in inputs {
        string(&mut n, 1, i);
    }
    for o in outputs {
        string(&mut n, 2, o);
    }
    string(&mut n, 3, name);
    string(&mut n, 4, op);
    for a in attrs {
        let mut p = Vec::new();
        match a {
            Attr::Int(k, v) => {
                string(&mut p, 1, k);
                uint(&mut p, 3, *v as u64);
                uint(&mut p, 20, ATTR_INT);
            }
            Attr::Float(k, v) => {
                string(&mut p, 1, k);
                float(&mut p, 2, *v);
                uint(&mut p, 20, ATTR_FLOAT);
            }
        }
        bytes(&mut n, 5, &p);
    }
    n
}

/// A `ValueInfoProto` of a float32 `[batch, width]` tensor (`batch` symbolic).
fn value_info(name: &str, width: usize) -> Vec<u8> {
    let mut shape = Vec::new();
    let mut d0 = Vec::new();
    string(&mut d0, 2, "batch");
    bytes(&mut shape, 1, &d0);
    let mut d1 = Vec::new();
    uint(&mut d1, 1, width as u64);
    bytes(&mut shape, 1, &d1);
    let mut tt = Vec::new();
    uint(&mut tt, 1, FLOAT);
    bytes(&mut tt, 2, &shape);
    let mut ty = Vec::new();
    bytes(&mut ty, 1, &tt);
    let mut v = Vec::new();
    string(&mut v, 1, name);
    bytes(&mut v, 2, &ty);
    v
}

// --- the policy graph -----------------------------------------------------------

/// The ONNX model of a policy: `cfg` and its layers' (`[out, in]` weight, bias).
pub fn policy_model(cfg: &PolicyConfig, layers: &[(Vec<f32>, Vec<f32>)], outputs: OnnxOutputs) -> Result<Vec<u8>, OnnxError> {
    let mut sizes = vec![cfg.obs_dim];
    sizes.extend_from_slice(&cfg.hidden);
    sizes.push(2 * cfg.act_dim);
    if layers.len() != sizes.len() - 1 {
        return Err(OnnxError::Tensor(format!("l{}", layers.len())));
    }
    let ad = cfg.act_dim as i64;
    let mut nodes: Vec<Vec<u8>> = Vec::new();
    let mut inits: Vec<Vec<u8>> = Vec::new();
    let mut x = "obs".to_string();
    if let Some(n) = &cfg.obs_norm {
        // clip((obs - mean) / std, -clip, clip): PolicyNet::act's normalisation, in f32.
        inits.push(f32_tensor("obs_norm.mean", &[cfg.obs_dim], &n.mean));
        inits.push(f32_tensor("obs_norm.std", &[cfg.obs_dim], &n.std));
        inits.push(f32_tensor("obs_norm.low", &[], &[-n.clip]));
        inits.push(f32_tensor("obs_norm.high", &[], &[n.clip]));
        nodes.push(node("Sub", "obs_minus_mean", &["obs", "obs_norm.mean"], &["obs_centred"], &[]));
        nodes.push(node("Div", "obs_over_std", &["obs_centred", "obs_norm.std"], &["obs_scaled"], &[]));
        nodes.push(node("Clip", "obs_clip", &["obs_scaled", "obs_norm.low", "obs_norm.high"], &["obs_normalised"], &[]));
        x = "obs_normalised".to_string();
    }
    for (i, (w, b)) in layers.iter().enumerate() {
        let (inp, out) = (sizes[i], sizes[i + 1]);
        if w.len() != inp * out || b.len() != out {
            return Err(OnnxError::Tensor(format!("l{i}")));
        }
        let (wn, bn) = (format!("l{i}.weight"), format!("l{i}.bias"));
        inits.push(f32_tensor(&wn, &[out, inp], w));
        inits.push(f32_tensor(&bn, &[out], b));
        let y = format!("l{i}.out");
        nodes.push(node("Gemm", &format!("l{i}"), &[&x, &wn, &bn], &[&y], &[Attr::Int("transB", 1), Attr::Float("alpha", 1.0), Attr::Float("beta", 1.0)]));
        x = y;
        if i + 1 < layers.len() {
            let r = format!("l{i}.relu");
            nodes.push(node("Relu", &format!("relu{i}"), &[&x], &[&r], &[]));
            x = r;
        }
    }
    // head[:, :act_dim] and head[:, act_dim:]
    inits.push(i64_tensor("mu.starts", &[0]));
    inits.push(i64_tensor("mu.ends", &[ad]));
    inits.push(i64_tensor("slice.axes", &[1]));
    nodes.push(node("Slice", "mu", &[&x, "mu.starts", "mu.ends", "slice.axes"], &["mu"], &[]));
    nodes.push(node("Tanh", "squash", &["mu"], &["unit"], &[]));
    // low + (unit + 1) * 0.5 * (high - low), as PolicyNet::act computes it.
    let range: Vec<f32> = cfg.act_high.iter().zip(&cfg.act_low).map(|(h, l)| h - l).collect();
    inits.push(f32_tensor("one", &[], &[1.0]));
    inits.push(f32_tensor("half", &[], &[0.5]));
    inits.push(f32_tensor("act_range", &[cfg.act_dim], &range));
    inits.push(f32_tensor("act_low", &[cfg.act_dim], &cfg.act_low));
    nodes.push(node("Add", "unit_plus_one", &["unit", "one"], &["u1"], &[]));
    nodes.push(node("Mul", "times_half", &["u1", "half"], &["u2"], &[]));
    nodes.push(node("Mul", "times_range", &["u2", "act_range"], &["u3"], &[]));
    nodes.push(node("Add", "plus_low", &["act_low", "u3"], &["action"], &[]));
    let mut outs = vec![value_info("action", cfg.act_dim)];
    if outputs.distribution {
        nodes.push(node("Identity", "mean", &["mu"], &["mean"], &[]));
        inits.push(i64_tensor("log_std.starts", &[ad]));
        inits.push(i64_tensor("log_std.ends", &[2 * ad]));
        nodes.push(node("Slice", "log_std_raw", &[&x, "log_std.starts", "log_std.ends", "slice.axes"], &["log_std_raw"], &[]));
        inits.push(f32_tensor("log_std_min", &[], &[cfg.log_std_min]));
        inits.push(f32_tensor("log_std_max", &[], &[cfg.log_std_max]));
        nodes.push(node("Clip", "log_std", &["log_std_raw", "log_std_min", "log_std_max"], &["log_std"], &[]));
        outs.push(value_info("mean", cfg.act_dim));
        outs.push(value_info("log_std", cfg.act_dim));
    }

    let mut graph = Vec::new();
    for n in &nodes {
        bytes(&mut graph, 1, n);
    }
    string(&mut graph, 2, &format!("maxent policy for {}", cfg.env_id));
    for t in &inits {
        bytes(&mut graph, 5, t);
    }
    string(
        &mut graph,
        10,
        &format!(
            "obs [batch, {}] -> action [batch, {}] in the env's bounds (the deterministic action tanh(mu), scaled); hidden {:?}",
            cfg.obs_dim, cfg.act_dim, cfg.hidden
        ),
    );
    bytes(&mut graph, 11, &value_info("obs", cfg.obs_dim));
    for o in &outs {
        bytes(&mut graph, 12, o);
    }

    let mut model = Vec::new();
    uint(&mut model, 1, IR_VERSION);
    string(&mut model, 2, "maxent");
    string(&mut model, 3, env!("CARGO_PKG_VERSION"));
    bytes(&mut model, 7, &graph);
    let mut opset = Vec::new();
    string(&mut opset, 1, "");
    uint(&mut opset, 2, OPSET);
    bytes(&mut model, 8, &opset);
    Ok(model)
}

/// The ONNX model of a `policy.safetensors` (its bytes), checked as an actor checks a policy.
pub fn from_policy_file(bytes: &[u8], outputs: OnnxOutputs) -> Result<Vec<u8>, OnnxError> {
    let net = maxent_proto::policy::PolicyNet::from_safetensors(bytes)?;
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| maxent_proto::policy::PolicyError::Format(e.to_string()))?;
    let n_layers = net.cfg.hidden.len() + 1;
    let mut layers = Vec::with_capacity(n_layers);
    for i in 0..n_layers {
        let read = |name: String| -> Result<Vec<f32>, OnnxError> {
            let t = st.tensor(&name).map_err(|_| OnnxError::Tensor(name.clone()))?;
            match t.dtype() {
                safetensors::Dtype::F32 => Ok(t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()),
                safetensors::Dtype::F16 => Ok(t.data().chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect()),
                _ => Err(OnnxError::Tensor(name)),
            }
        };
        layers.push((read(format!("l{i}.weight"))?, read(format!("l{i}.bias"))?));
    }
    policy_model(&net.cfg, &layers, outputs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_are_protobufs() {
        let mut v = Vec::new();
        varint(&mut v, 300);
        assert_eq!(v, [0xac, 0x02]);
        let mut k = Vec::new();
        string(&mut k, 4, "Gemm");
        assert_eq!(k, [0x22, 4, b'G', b'e', b'm', b'm']);
    }

    #[test]
    fn layers_that_do_not_fit_the_config_are_refused() {
        let cfg = PolicyConfig {
            env_id: "X".into(),
            obs_dim: 3,
            act_dim: 1,
            hidden: vec![4],
            log_std_min: -5.0,
            log_std_max: 2.0,
            act_low: vec![-1.0],
            act_high: vec![1.0],
            obs_norm: None,
        };
        let ok = vec![(vec![0.0; 12], vec![0.0; 4]), (vec![0.0; 8], vec![0.0; 2])];
        assert!(policy_model(&cfg, &ok, OnnxOutputs { distribution: true }).is_ok());
        let bad = vec![(vec![0.0; 12], vec![0.0; 4]), (vec![0.0; 7], vec![0.0; 2])];
        assert!(matches!(policy_model(&cfg, &bad, OnnxOutputs { distribution: false }), Err(OnnxError::Tensor(n)) if n == "l1"));
    }
}
