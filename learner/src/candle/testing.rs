//! Test helpers shared by the candle engine's tests: batches, the
//! engine-equality assertions, and a finite-difference check.
use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};

use super::mlp::CandleMlp;
use crate::variables::Variable;
use crate::engine::Metrics;
use crate::replay::Batch;

/// A random batch of `n` transitions (`obs_dim`, `act_dim`); every fifth
/// terminated, or all of them.
pub fn batch(n: usize, obs_dim: usize, act_dim: usize, seed: u64, all_terminated: bool) -> Batch {
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut v = |k: usize, lo: f32, hi: f32| (0..k).map(|_| r.random_range(lo..hi)).collect::<Vec<f32>>();
    let (obs, actions, rewards, next_obs) = (v(n * obs_dim, -1.0, 1.0), v(n * act_dim, -1.0, 1.0), v(n, -1.0, 1.0), v(n * obs_dim, -1.0, 1.0));
    let terminated = (0..n).map(|k| if all_terminated || k % 5 == 0 { 1.0 } else { 0.0 }).collect();
    Batch { size: n, obs, actions, rewards, next_obs, terminated, discount: vec![], rows: vec![] }
}

pub fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0.0f32, |m, x| m.max(x.abs()))
}

pub fn assert_close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= tol, "{what}[{k}]: candle {g} vs fast {w} (tolerance {tol})");
    }
}

/// A variable as a vector (a scalar as one value).
pub fn tensor(v: &BTreeMap<String, Variable>, name: &str) -> Vec<f32> {
    match &v[name] {
        Variable::Tensor(t) => t.clone(),
        Variable::Scalar(s) => vec![*s as f32],
    }
}

/// Every metric within `rel` (relative, plus `rel` absolute).
pub fn assert_metrics_close(what: &str, fast: &Metrics, candle: &Metrics, rel: f32) {
    for ((name, f), (_, c)) in fast.named().iter().zip(candle.named().iter()) {
        assert!((f - c).abs() <= rel * (1.0 + f.abs()), "{what}, {name}: candle {c} vs fast {f}");
    }
}

/// The gradients agree within 1e-4 of the largest, and the gradient is not all zero.
pub fn assert_grads_close(what: &str, candle: &[f32], fast: &[f32]) {
    assert!(max_abs(fast) > 0.0, "{what}: a gradient");
    assert_close(&format!("{what}: d"), candle, fast, 1e-4 * max_abs(fast));
}

/// Parameters after one Adam step from equal parameters: within 1e-6 where
/// the gradient is above rounding noise (1e-3 of the largest); elsewhere
/// Adam's first step `lr * sign(g)` may go either way (`2 lr`).
pub fn assert_params_after_step(what: &str, candle: &[f32], fast: &[f32], grads: &[f32], lr: f32) {
    assert_eq!(candle.len(), fast.len(), "{what}: lengths");
    let noise = 1e-3 * max_abs(grads);
    for k in 0..fast.len() {
        let tol = if grads[k].abs() > noise { 1e-6 } else { 2.0 * lr + 1e-6 };
        assert!((fast[k] - candle[k]).abs() <= tol, "{what}[{k}] after the update: candle {} vs fast {} (grad {})", candle[k], fast[k], grads[k]);
    }
}

/// Central finite differences (step `h`) of `loss` over every parameter of
/// `net` against `analytic`, within `5e-3 (1 + |fd|)`.
pub fn assert_matches_finite_differences(what: &str, net: &CandleMlp, analytic: &[f32], h: f32, mut loss: impl FnMut() -> f64) {
    let p0 = net.to_flat().unwrap();
    assert_eq!(p0.len(), analytic.len(), "{what}: lengths");
    for k in 0..p0.len() {
        let mut p = p0.clone();
        p[k] += h;
        net.load_flat(&p).unwrap();
        let up = loss();
        p[k] -= 2.0 * h;
        net.load_flat(&p).unwrap();
        let down = loss();
        let fd = (up - down) / (2.0 * h as f64);
        assert!((fd - analytic[k] as f64).abs() < 5e-3 * (1.0 + fd.abs()), "{what} param {k}: fd {fd} vs autograd {}", analytic[k]);
    }
    net.load_flat(&p0).unwrap();
}
