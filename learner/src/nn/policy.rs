//! The tanh-squashed Gaussian policy shared by SAC v1, SAC v2 and TAC
//! (algorithms.md "Shared pieces"): an MLP `obs -> [mu, log_std]` (one head
//! of width `2 * act_dim`), `log_std` clamped to `[LOG_STD_MIN, LOG_STD_MAX]`
//! = [-5, 2] (a hard clamp: no gradient outside), the reparameterised sample
//! `u = mu + sigma * eps`, and the action `a = tanh(u)` in [-1, 1] (scaled to
//! the env's bounds by the actor, outside the learner).
//!
//! Per action dimension `i` the log-density of the squashed action is
//! `log pi_i = log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2)`, with the
//! stable form `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`;
//! `log pi = sum_i log pi_i`.
use rand::Rng;
use rand_distr::StandardNormal;

use crate::nn::{Cache, Mlp, Threads};

/// Lower clamp of the policy's log standard deviation.
pub const LOG_STD_MIN: f32 = -5.0;
/// Upper clamp of the policy's log standard deviation.
pub const LOG_STD_MAX: f32 = 2.0;
const HALF_LOG_2PI: f32 = 0.918_938_5;
const LN_2: f32 = std::f32::consts::LN_2;

/// `softplus(x) = ln(1 + e^x)`, stable for large |x|.
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// The policy network's architecture.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GaussianPolicy {
    pub mlp: Mlp,
    pub act_dim: usize,
}

/// A batch of reparameterised samples and what their backward pass needs.
#[derive(Debug, Clone, Default)]
pub struct Sample {
    /// Squashed actions `tanh(u)`, `[batch, act_dim]`.
    pub a: Vec<f32>,
    /// The Gaussian samples `u = mu + sigma eps` before the squash, `[batch, act_dim]`.
    pub u: Vec<f32>,
    /// Per-dimension log-densities `log pi_i`, `[batch, act_dim]`.
    pub log_pi_dims: Vec<f32>,
    /// `log pi = sum_i log pi_i`, `[batch]`.
    pub log_pi: Vec<f32>,
    /// The noise `eps`, `[batch, act_dim]`.
    eps: Vec<f32>,
    /// `sigma = exp(log_std)`.
    std: Vec<f32>,
    /// Whether `log_std` was inside the clamp (gradient passes).
    in_clamp: Vec<bool>,
    /// The network's forward activations.
    pub cache: Cache,
}

impl GaussianPolicy {
    /// A policy for `obs_dim -> act_dim` with the given hidden widths.
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize]) -> GaussianPolicy {
        let mut sizes = vec![obs_dim];
        sizes.extend_from_slice(hidden);
        sizes.push(2 * act_dim);
        GaussianPolicy { mlp: Mlp::new(&sizes), act_dim }
    }

    /// Draws `eps ~ N(0, 1)` for a batch.
    pub fn noise(&self, batch: usize, rng: &mut impl Rng) -> Vec<f32> {
        (0..batch * self.act_dim).map(|_| rng.sample::<f32, _>(StandardNormal)).collect()
    }

    /// Samples `a = tanh(mu + sigma * eps)` for each observation, with log-densities.
    pub fn sample(&self, params: &[f32], obs: &[f32], batch: usize, eps: &[f32], out: &mut Sample, threads: Threads) {
        let ad = self.act_dim;
        debug_assert_eq!(eps.len(), batch * ad);
        self.mlp.forward(params, obs, batch, &mut out.cache, threads);
        let head = out.cache.output();
        out.a.clear();
        out.u.clear();
        out.log_pi_dims.clear();
        out.log_pi.clear();
        out.std.clear();
        out.in_clamp.clear();
        out.eps.clear();
        out.eps.extend_from_slice(eps);
        for b in 0..batch {
            let row = &head[b * 2 * ad..(b + 1) * 2 * ad];
            let mut sum = 0.0f32;
            for i in 0..ad {
                let mu = row[i];
                let raw = row[ad + i];
                let log_std = raw.clamp(LOG_STD_MIN, LOG_STD_MAX);
                let std = log_std.exp();
                let e = eps[b * ad + i];
                let u = mu + std * e;
                let a = u.tanh();
                let log_normal = -0.5 * e * e - log_std - HALF_LOG_2PI;
                let log_det = 2.0 * (LN_2 - u - softplus(-2.0 * u));
                let lp = log_normal - log_det;
                out.a.push(a);
                out.u.push(u);
                out.log_pi_dims.push(lp);
                out.std.push(std);
                out.in_clamp.push((LOG_STD_MIN..=LOG_STD_MAX).contains(&raw));
                sum += lp;
            }
            out.log_pi.push(sum);
        }
    }

    /// Backward pass of a loss `L(a, log pi_i)` given `d_a = dL/da` and
    /// `d_log_pi_dims = dL/d(log pi_i)` (both `[batch, act_dim]`), adding
    /// dL/d(params) into `grads`.
    ///
    /// With `u = mu + sigma eps` held as a function of (mu, log_std):
    /// `d log N / d mu = 0`, `d log N / d log_std = -1`,
    /// `d(-log(1 - tanh^2 u))/du = 2 tanh u`, `da/du = 1 - a^2`,
    /// `du/d mu = 1`, `du/d log_std = sigma eps`.
    pub fn backward(&self, params: &[f32], s: &mut Sample, d_a: &[f32], d_log_pi_dims: &[f32], grads: &mut [f32], threads: Threads) {
        let ad = self.act_dim;
        let batch = s.a.len() / ad;
        debug_assert_eq!(d_a.len(), batch * ad);
        debug_assert_eq!(d_log_pi_dims.len(), batch * ad);
        let mut d_head = vec![0.0f32; batch * 2 * ad];
        for b in 0..batch {
            for i in 0..ad {
                let k = b * ad + i;
                let a = s.a[k];
                let gl = d_log_pi_dims[k];
                let d_u = d_a[k] * (1.0 - a * a) + gl * 2.0 * a;
                d_head[b * 2 * ad + i] = d_u;
                d_head[b * 2 * ad + ad + i] = if s.in_clamp[k] { d_u * s.std[k] * s.eps[k] - gl } else { 0.0 };
            }
        }
        self.mlp.backward(params, &mut s.cache, &d_head, Some(grads), None, threads);
    }

    /// The deterministic action `tanh(mu)` for each observation.
    pub fn mean_action(&self, params: &[f32], obs: &[f32], batch: usize, cache: &mut Cache) -> Vec<f32> {
        let ad = self.act_dim;
        self.mlp.forward(params, obs, batch, cache, Threads::One);
        let head = cache.output();
        (0..batch).flat_map(|b| (0..ad).map(move |i| (b, i))).map(|(b, i)| head[b * 2 * ad + i].tanh()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn log_density_matches_the_naive_formula() {
        let p = GaussianPolicy::new(3, 2, &[8]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let params = p.mlp.init(&mut rng);
        let obs = [0.1f32, -0.2, 0.3, 1.0, 0.5, -0.5];
        let eps = p.noise(2, &mut rng);
        let mut s = Sample::default();
        p.sample(&params, &obs, 2, &eps, &mut s, Threads::One);
        let head = s.cache.output().to_vec();
        for b in 0..2 {
            let mut total = 0.0f64;
            for i in 0..2 {
                let (mu, ls) = (head[b * 4 + i] as f64, (head[b * 4 + 2 + i] as f64).clamp(-5.0, 2.0));
                let u = mu + ls.exp() * eps[b * 2 + i] as f64;
                let n = -0.5 * ((u - mu) / ls.exp()).powi(2) - ls - 0.5 * (2.0 * std::f64::consts::PI).ln();
                total += n - (1.0 - u.tanh().powi(2)).ln();
                assert!((s.a[b * 2 + i] as f64 - u.tanh()).abs() < 1e-6);
            }
            assert!((s.log_pi[b] as f64 - total).abs() < 1e-4, "{} vs {total}", s.log_pi[b]);
        }
    }

    /// The analytic gradient of L = sum(w_a * a) + sum(w_l * log pi_i) against finite differences.
    #[test]
    fn backward_matches_finite_differences() {
        let p = GaussianPolicy::new(3, 2, &[6]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let params = p.mlp.init(&mut rng);
        let obs = [0.3f32, -0.7, 0.2, -0.1, 0.4, 0.9];
        let eps = p.noise(2, &mut rng);
        let wa = [0.5f32, -1.0, 0.25, 2.0];
        let wl = [0.2f32, 0.1, -0.3, 0.7];
        let loss = |prm: &[f32]| -> f64 {
            let mut s = Sample::default();
            p.sample(prm, &obs, 2, &eps, &mut s, Threads::One);
            (0..4).map(|k| wa[k] as f64 * s.a[k] as f64 + wl[k] as f64 * s.log_pi_dims[k] as f64).sum()
        };
        let mut s = Sample::default();
        p.sample(&params, &obs, 2, &eps, &mut s, Threads::One);
        let mut g = vec![0.0f32; p.mlp.n_params()];
        p.backward(&params, &mut s, &wa, &wl, &mut g, Threads::One);
        let h = 1e-2f32;
        for k in 0..params.len() {
            let (mut a, mut b) = (params.clone(), params.clone());
            a[k] += h;
            b[k] -= h;
            let fd = (loss(&a) - loss(&b)) / (2.0 * h as f64);
            assert!((fd - g[k] as f64).abs() < 5e-3 * (1.0 + fd.abs()), "param {k}: fd {fd} vs {}", g[k]);
        }
    }
}
