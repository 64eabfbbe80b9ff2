//! MLPs of candle `Linear` layers over a `VarMap`, their flat-vector
//! import/export (the fast engine's layout), and Adam on `Var`s.
use std::collections::BTreeMap;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{Linear, Module, VarBuilder, VarMap};
use maxent_proto::policy::relu_mlp;

use crate::variables::Variable;
use crate::nn::{AdamRule, Mlp};

/// A ReLU MLP of `Linear` layers, `vb.pp("0")`, `vb.pp("1")`, ...
#[derive(Debug, Clone)]
pub struct CandleMlp {
    pub shape: Mlp,
    layers: Vec<Linear>,
    /// The trainable tensors in flat order: weight 0, bias 0, weight 1, ...
    vars: Vec<Var>,
}

impl CandleMlp {
    /// Layers of widths `shape.sizes()` under `vb`, registered in `varmap`
    /// (candle's init; [`CandleMlp::load_flat`] sets the values).
    pub fn new(shape: &Mlp, varmap: &VarMap, vb: VarBuilder) -> candle_core::Result<CandleMlp> {
        let s = shape.sizes();
        let mut layers = Vec::new();
        for l in 0..shape.n_layers() {
            layers.push(candle_nn::linear(s[l], s[l + 1], vb.pp(l.to_string()))?);
        }
        let data = varmap.data().lock().map_err(|_| candle_core::Error::Msg("varmap lock poisoned".into()))?;
        let prefix = vb.prefix();
        let mut vars = Vec::new();
        for l in 0..shape.n_layers() {
            for what in ["weight", "bias"] {
                let name = if prefix.is_empty() { format!("{l}.{what}") } else { format!("{prefix}.{l}.{what}") };
                let v = data.get(&name).ok_or_else(|| candle_core::Error::Msg(format!("no variable {name}")))?;
                vars.push(v.clone());
            }
        }
        Ok(CandleMlp { shape: shape.clone(), layers, vars })
    }

    /// The trainable variables, flat order.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// Sets every parameter from a flat vector in the fast engine's layout.
    pub fn load_flat(&self, flat: &[f32]) -> candle_core::Result<()> {
        for (v, t) in self.vars.iter().zip(split_flat(&self.shape, flat, self.vars[0].device())?) {
            v.set(&t)?;
        }
        Ok(())
    }

    /// The parameters as a flat vector in the fast engine's layout.
    pub fn to_flat(&self) -> candle_core::Result<Vec<f32>> {
        flatten(self.vars.iter().map(|v| v.as_tensor()))
    }

    /// A detached copy of the parameters (a target network's start).
    pub fn snapshot(&self) -> candle_core::Result<Vec<Tensor>> {
        self.vars.iter().map(|v| v.as_tensor().detach().copy()).collect()
    }
}

impl Module for CandleMlp {
    /// The same function as [`relu_mlp`] over the `Linear` layers, with each
    /// bias added as the rank-1 product `1 b^T`: autograd then forms the
    /// bias gradient `1^T dY` as a matmul instead of candle's column sum
    /// over the batch (15% of a CPU update, measured, before this).
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let ones = Tensor::ones((x.dim(0)?, 1), x.dtype(), x.device())?;
        let mut x = x.clone();
        for (i, l) in self.layers.iter().enumerate() {
            let b = l.bias().ok_or_else(|| candle_core::Error::Msg("a layer without bias".into()))?;
            x = (x.matmul(&l.weight().t()?)? + ones.matmul(&b.unsqueeze(0)?)?)?;
            if i + 1 < self.layers.len() {
                x = x.relu()?;
            }
        }
        Ok(x)
    }
}

/// The forward pass of an MLP given its (weight, bias) tensors (a target network).
pub fn forward_params(params: &[Tensor], x: &Tensor) -> candle_core::Result<Tensor> {
    debug_assert_eq!(params.len() % 2, 0, "(weight, bias) pairs");
    let layers: Vec<Linear> = params.chunks_exact(2).map(|wb| Linear::new(wb[0].clone(), Some(wb[1].clone()))).collect();
    relu_mlp(&layers, x)
}

/// A flat vector (fast-engine layout) as per-layer (weight, bias) tensors.
pub fn split_flat(shape: &Mlp, flat: &[f32], device: &Device) -> candle_core::Result<Vec<Tensor>> {
    if flat.len() != shape.n_params() {
        return Err(candle_core::Error::Msg(format!("{} values for a network of {}", flat.len(), shape.n_params())));
    }
    let s = shape.sizes();
    let mut out = Vec::new();
    for l in 0..shape.n_layers() {
        let (w, b) = shape.layer_ranges(l);
        out.push(Tensor::from_slice(&flat[w], (s[l + 1], s[l]), device)?);
        out.push(Tensor::from_slice(&flat[b], s[l + 1], device)?);
    }
    Ok(out)
}

/// Tensors concatenated into one flat f32 vector.
pub fn flatten<'a>(ts: impl Iterator<Item = &'a Tensor>) -> candle_core::Result<Vec<f32>> {
    let mut out = Vec::new();
    for t in ts {
        out.extend(t.flatten_all()?.to_dtype(DType::F32)?.to_vec1::<f32>()?);
    }
    Ok(out)
}

/// Polyak averaging: `target = tau * online + (1 - tau) * target`.
pub fn polyak(target: &mut [Tensor], online: &[Var], tau: f32) -> candle_core::Result<()> {
    for (t, o) in target.iter_mut().zip(online) {
        *t = (o.as_tensor().detach().affine(tau as f64, 0.0)? + t.affine(1.0 - tau as f64, 0.0)?)?;
    }
    Ok(())
}

/// Adam (Kingma & Ba 2015) over `Var`s with PyTorch's update rule
/// ([`AdamRule`], shared with the fast engine's [`crate::nn::Adam`]), in tensors:
/// `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
/// `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
/// Its moments export in the fast engine's flat layout.
#[derive(Debug, Clone)]
pub struct VarAdam {
    vars: Vec<Var>,
    pub m: Vec<Tensor>,
    pub v: Vec<Tensor>,
    pub t: u64,
    pub rule: AdamRule,
}

impl VarAdam {
    /// Adam over `vars` with PyTorch's defaults except `lr`.
    pub fn new(vars: Vec<Var>, lr: f32) -> candle_core::Result<VarAdam> {
        let m = vars.iter().map(|v| v.as_tensor().zeros_like()).collect::<candle_core::Result<Vec<_>>>()?;
        let v = m.clone();
        Ok(VarAdam { vars, m, v, t: 0, rule: AdamRule::pytorch(lr) })
    }

    /// One step with the gradients in `grads` (a variable without one steps with zero).
    pub fn step(&mut self, grads: &candle_core::backprop::GradStore) -> candle_core::Result<()> {
        self.t += 1;
        let AdamRule { beta1: b1, beta2: b2, eps, .. } = self.rule;
        let (step_size, bc2_sqrt) = self.rule.corrections(self.t);
        for ((var, m), v) in self.vars.iter().zip(&mut self.m).zip(&mut self.v) {
            // A variable's gradient still records the op that made it (a
            // matmul with the variable): detached, so the moments do not
            // chain every update's graph to the previous one (that chain
            // grew by one link per update and overflowed the stack when dropped).
            let g = match grads.get(var.as_tensor()) {
                Some(g) => g.detach(),
                None => var.as_tensor().zeros_like()?,
            };
            *m = (m.affine(b1 as f64, 0.0)? + g.affine((1.0 - b1) as f64, 0.0)?)?.detach();
            *v = (v.affine(b2 as f64, 0.0)? + g.sqr()?.affine((1.0 - b2) as f64, 0.0)?)?.detach();
            let denom = (v.sqrt()? / bc2_sqrt as f64)?.affine(1.0, eps as f64)?;
            let next = (var.as_tensor() - (m.affine(step_size as f64, 0.0)? / denom)?)?;
            var.set(&next)?;
        }
        Ok(())
    }

    /// The moments as flat vectors (fast-engine layout).
    pub fn moments_flat(&self) -> candle_core::Result<(Vec<f32>, Vec<f32>)> {
        Ok((flatten(self.m.iter())?, flatten(self.v.iter())?))
    }

    /// Sets the moments and step count (fast-engine layout).
    pub fn load_flat(&mut self, shape: &Mlp, m: &[f32], v: &[f32], t: u64) -> candle_core::Result<()> {
        let device = self.vars[0].device().clone();
        self.m = split_flat(shape, m, &device)?;
        self.v = split_flat(shape, v, &device)?;
        self.t = t;
        Ok(())
    }
}

/// A network and its Adam state as checkpoint variables, under the fast
/// engine's names: `name`, `name.adam.m`, `name.adam.v`, `name.adam.t`.
pub fn net_variables(out: &mut BTreeMap<String, Variable>, name: &str, net: &CandleMlp, adam: &VarAdam) -> candle_core::Result<()> {
    let (m, v) = adam.moments_flat()?;
    out.insert(name.to_string(), Variable::Tensor(net.to_flat()?));
    out.insert(format!("{name}.adam.m"), Variable::Tensor(m));
    out.insert(format!("{name}.adam.v"), Variable::Tensor(v));
    out.insert(format!("{name}.adam.t"), Variable::Scalar(adam.t as f64));
    Ok(())
}

/// Restores what [`net_variables`] wrote.
pub fn load_net(vars: &BTreeMap<String, Variable>, name: &str, net: &CandleMlp, adam: &mut VarAdam) -> candle_core::Result<()> {
    net.load_flat(tensor_var(vars, name)?)?;
    let (m, v) = (tensor_var(vars, &format!("{name}.adam.m"))?, tensor_var(vars, &format!("{name}.adam.v"))?);
    adam.load_flat(&net.shape, m, v, scalar_var(vars, &format!("{name}.adam.t"))? as u64)
}

/// The tensor variable `name`.
pub fn tensor_var<'a>(vars: &'a BTreeMap<String, Variable>, name: &str) -> candle_core::Result<&'a [f32]> {
    match vars.get(name) {
        Some(Variable::Tensor(t)) => Ok(t),
        _ => Err(candle_core::Error::Msg(format!("no tensor {name}"))),
    }
}

/// The scalar variable `name`.
pub fn scalar_var(vars: &BTreeMap<String, Variable>, name: &str) -> candle_core::Result<f64> {
    match vars.get(name) {
        Some(Variable::Scalar(s)) => Ok(*s),
        _ => Err(candle_core::Error::Msg(format!("no scalar {name}"))),
    }
}

/// The gradients of `vars` in `grads`, flat (fast-engine layout; zeros where a variable has none).
pub fn flat_grads(vars: &[Var], grads: &GradStore) -> candle_core::Result<Vec<f32>> {
    let mut flat = Vec::new();
    for v in vars {
        match grads.get(v.as_tensor()) {
            Some(g) => flat.extend(g.flatten_all()?.to_vec1::<f32>()?),
            None => flat.extend(std::iter::repeat_n(0.0, v.as_tensor().elem_count())),
        }
    }
    Ok(flat)
}

/// The tensors of `net` with autograd cut: the network's function, its parameters held fixed.
pub fn fixed(net: &CandleMlp) -> Vec<Tensor> {
    net.vars().iter().map(|v| v.as_tensor().detach()).collect()
}

/// J_Q for twin critics: `E[1/2 (Q_i(s, a) - y)^2]` for i = 1, 2 (1812.05905
/// eq. 5; 1801.01290 eq. 7), `y` held fixed. Returns (qf1_loss, qf2_loss, Q1(s, a), Q2(s, a)).
pub fn twin_critic_loss(qf1: &CandleMlp, qf2: &CandleMlp, obs_act: &Tensor, next_q_value: &Tensor) -> candle_core::Result<(Tensor, Tensor, Tensor, Tensor)> {
    let qf1_a_values = qf1.forward(obs_act)?.squeeze(1)?;
    let qf2_a_values = qf2.forward(obs_act)?.squeeze(1)?;
    debug_assert_eq!(qf1_a_values.dims(), next_q_value.dims(), "Q and its target");
    let qf1_loss = ((&qf1_a_values - next_q_value)?.sqr()?.mean_all()? * 0.5)?;
    let qf2_loss = ((&qf2_a_values - next_q_value)?.sqr()?.mean_all()? * 0.5)?;
    Ok((qf1_loss, qf2_loss, qf1_a_values, qf2_a_values))
}
