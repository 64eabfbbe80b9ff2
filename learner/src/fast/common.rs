//! Pieces the fast engine's algorithms share: a trainable network
//! (parameters, gradients, Adam) and its variables by name, the critic
//! input, and the critics' regression.
use crate::engine::LearnerRng;
use crate::nn::{Adam, Cache, Mlp, Threads};
use crate::variables::{take_scalar, take_tensor, StateError, Variable, Variables};

/// Trainable parameters: values, gradient accumulator and optimiser.
#[derive(Debug, Clone, PartialEq)]
pub struct Net {
    pub params: Vec<f32>,
    pub grads: Vec<f32>,
    pub adam: Adam,
}

impl Net {
    /// A network of `mlp`'s shape, PyTorch-initialised from `rng`, with Adam at `lr`.
    pub fn new(mlp: &Mlp, lr: f32, rng: &mut LearnerRng) -> Net {
        let params = mlp.init(rng);
        let n = params.len();
        Net { params, grads: vec![0.0; n], adam: Adam::new(n, lr) }
    }
    /// Zeroes the gradient accumulator.
    pub fn zero_grad(&mut self) {
        self.grads.fill(0.0);
    }
    /// One Adam step with the accumulated gradient.
    pub fn step(&mut self) {
        self.adam.step(&mut self.params, &self.grads);
    }
}

/// Inserts network `name`'s parameters and Adam state.
pub fn put_net(v: &mut Variables, name: &str, n: &Net) {
    v.insert(name.to_string(), Variable::Tensor(n.params.clone()));
    v.insert(format!("{name}.adam.m"), Variable::Tensor(n.adam.m.clone()));
    v.insert(format!("{name}.adam.v"), Variable::Tensor(n.adam.v.clone()));
    v.insert(format!("{name}.adam.t"), Variable::Scalar(n.adam.t as f64));
}

/// Network `name`'s parameters and Adam state, into `n` (sizes checked).
pub fn take_net(vars: &Variables, name: &str, n: &mut Net) -> Result<(), StateError> {
    take_tensor(vars, name, &mut n.params)?;
    take_tensor(vars, &format!("{name}.adam.m"), &mut n.adam.m)?;
    take_tensor(vars, &format!("{name}.adam.v"), &mut n.adam.v)?;
    n.adam.t = take_scalar(vars, &format!("{name}.adam.t"))? as u64;
    Ok(())
}

/// `[obs | act]` rows: the critic's input.
pub fn concat_rows(a: &[f32], a_dim: usize, b: &[f32], b_dim: usize, out: &mut Vec<f32>) {
    let n = a.len() / a_dim;
    debug_assert_eq!(b.len(), n * b_dim, "row counts differ");
    out.clear();
    for r in 0..n {
        out.extend_from_slice(&a[r * a_dim..(r + 1) * a_dim]);
        out.extend_from_slice(&b[r * b_dim..(r + 1) * b_dim]);
    }
}

/// Mean of a slice (0 for an empty one).
pub fn mean(v: &[f32]) -> f32 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f32>() / v.len() as f32
    }
}

/// `0.5 * mean((pred - target)^2)` and its gradient `(pred - target) / n` into `grad`.
pub fn half_mse(pred: &[f32], target: &[f32], grad: &mut Vec<f32>) -> f32 {
    debug_assert_eq!(pred.len(), target.len());
    let n = pred.len() as f32;
    grad.clear();
    let mut loss = 0.0f32;
    for (&p, &t) in pred.iter().zip(target) {
        let d = p - t;
        loss += d * d;
        grad.push(d / n);
    }
    0.5 * loss / n
}

/// One critic's forward cache and gradient buffers (one per critic, so the two can run in parallel).
#[derive(Debug, Clone, Default)]
pub struct CriticScratch {
    pub cache: Cache,
    pub grad: Vec<f32>,
    pub d_input: Vec<f32>,
}

/// One critic's half of J_Q: forward on (s, a), `1/2 mean((Q - y)^2)`, backward into `net.grads`.
/// Returns (loss, mean Q).
pub fn critic_regression(critic: &Mlp, net: &mut Net, sa: &[f32], y: &[f32], s: &mut CriticScratch, th: Threads) -> (f32, f32) {
    let n = y.len();
    critic.forward(&net.params, sa, n, &mut s.cache, th);
    let qf_a_values = s.cache.output();
    let value = mean(qf_a_values);
    let loss = half_mse(qf_a_values, y, &mut s.grad);
    net.zero_grad();
    critic.backward(&net.params, &mut s.cache, &s.grad, Some(&mut net.grads), None, th);
    (loss, value)
}

/// dQ/d(input) of one critic at the inputs of its last forward, for upstream gradient `d_q`.
pub fn critic_input_grad(critic: &Mlp, params: &[f32], s: &mut CriticScratch, th: Threads) {
    let CriticScratch { cache, grad, d_input } = s;
    critic.backward(params, cache, grad, None, Some(d_input), th);
}


/// Both critics' half of J_Q on the batch's (s, a) against the same target
/// `y` (run in parallel under [`Threads::TwinCritics`]).
/// Returns (qf1_loss, qf2_loss, mean Q1, mean Q2).
#[allow(clippy::too_many_arguments)]
pub fn twin_critic_regression(
    critic: &Mlp,
    (qf1, qf2): (&mut Net, &mut Net),
    b: &crate::replay::Batch,
    (obs_dim, act_dim): (usize, usize),
    y: &[f32],
    sa: &mut Vec<f32>,
    (s1, s2): (&mut CriticScratch, &mut CriticScratch),
    th: Threads,
) -> (f32, f32, f32, f32) {
    concat_rows(&b.obs, obs_dim, &b.actions, act_dim, sa);
    let sa = &*sa;
    let ((qf1_loss, qf1_values), (qf2_loss, qf2_values)) =
        th.join(|| critic_regression(critic, qf1, sa, y, s1, th), || critic_regression(critic, qf2, sa, y, s2, th));
    (qf1_loss, qf2_loss, qf1_values, qf2_values)
}
