//! REINFORCE with a learned state-value baseline, in candle (Williams 1992,
//! "Simple statistical gradient-following algorithms for connectionist
//! reinforcement learning"; Sutton and Barto 2018, section 13.4, eq. 13.11):
//! seed 001's baseline against SAC.
//!
//! The policy is SAC's tanh-Gaussian network (same layout, same policy
//! file: an actor or `scripts/policy.py` runs it unchanged). Episodes are
//! collected by the current policy, sampling `u = mu + sigma eps`,
//! `a = tanh(u)`; every `episode_steps` env steps (whole episodes) the
//! learner takes one gradient step on
//!
//! - the policy-gradient loss [`CandleReinforce::policy_loss`]:
//!   `J(theta) = -1/N sum_t log pi_theta(a_t|s_t) (G_t - V(s_t))`, whose
//!   gradient is the REINFORCE estimate of `-grad E[G_0]` (the baseline
//!   `V(s_t)` does not depend on the action, so it adds no bias);
//! - the baseline loss [`CandleReinforce::baseline_loss`]:
//!   `L(w) = 1/N sum_t 1/2 (V_w(s_t) - G_t)^2`;
//!
//! with `G_t = sum_{k >= t} gamma^(k-t) r_k` the discounted return to the
//! end of the episode ([`Episodes::push_episode`]). A time-limit truncation
//! ends the sum as a termination does (Monte-Carlo returns, no bootstrap).
//! `log pi(a|s)` of a stored `u` is `sum_i log N(u_i; mu_i, sigma_i) -
//! log(1 - tanh(u_i)^2)`; the second term does not depend on `theta`.
use std::collections::BTreeMap;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};

use super::mlp::{flat_grads, load_net, net_variables, CandleMlp, VarAdam};
use super::policy::{tanh_log_det, HALF_LOG_2PI};
use super::CandleError;
use crate::engine::Learner;
use crate::variables::Variables;
use crate::variables::{StateError, Variable};
use crate::engine::{rng, LearnerRng, Metrics};
use crate::nn::Mlp;
use crate::nn::policy::{GaussianPolicy, LOG_STD_MAX, LOG_STD_MIN};


/// REINFORCE's hyperparameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReinforceConfig {
    /// Hidden widths of the policy and of the baseline.
    pub hidden: Vec<usize>,
    /// Discount factor of the returns `G_t`.
    pub gamma: f32,
    /// Adam learning rate of the policy.
    pub policy_lr: f32,
    /// Adam learning rate of the baseline `V`.
    pub vf_lr: f32,
    /// Env steps (whole episodes, so at least this many) per gradient step.
    pub episode_steps: usize,
    /// Scale the advantages `G_t - V(s_t)` of each batch to mean 0, std 1.
    pub normalize_advantages: bool,
}

impl Default for ReinforceConfig {
    fn default() -> Self {
        ReinforceConfig { hidden: vec![256, 256], gamma: 0.99, policy_lr: 3e-4, vf_lr: 1e-3, episode_steps: 1000, normalize_advantages: false }
    }
}

/// Whole episodes of the current policy: what one REINFORCE step learns from.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Episodes {
    /// `[n, obs_dim]`
    pub obs: Vec<f32>,
    /// The pre-squash Gaussian samples `u`, `[n, act_dim]` (`a = tanh(u)`).
    pub u: Vec<f32>,
    /// `G_t`, `[n]`.
    pub returns: Vec<f32>,
    /// Episodes held.
    pub episodes: usize,
}

impl Episodes {
    /// Steps held.
    pub fn len(&self) -> usize {
        self.returns.len()
    }
    /// True when no step is held.
    pub fn is_empty(&self) -> bool {
        self.returns.is_empty()
    }
    /// Forgets everything (after an update: the policy has moved).
    pub fn clear(&mut self) {
        self.obs.clear();
        self.u.clear();
        self.returns.clear();
        self.episodes = 0;
    }
    /// Appends one finished episode, computing `G_t = r_t + gamma G_{t+1}`
    /// backwards from `G_T = 0` (in f64).
    pub fn push_episode(&mut self, obs: &[f32], u: &[f32], rewards: &[f32], gamma: f32) {
        debug_assert_eq!(obs.len() % rewards.len().max(1), 0, "obs rows and rewards");
        let start = self.returns.len();
        self.returns.resize(start + rewards.len(), 0.0);
        let mut g = 0.0f64;
        for (t, r) in rewards.iter().enumerate().rev() {
            g = *r as f64 + gamma as f64 * g;
            self.returns[start + t] = g as f32;
        }
        self.obs.extend_from_slice(obs);
        self.u.extend_from_slice(u);
        self.episodes += 1;
    }
}

/// The REINFORCE learner's variables, as candle `Var`s.
pub struct CandleReinforce {
    pub cfg: ReinforceConfig,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub policy: GaussianPolicy,
    pub value: Mlp,
    pub device: Device,
    _varmap: VarMap,
    pub pi: CandleMlp,
    pub vf: CandleMlp,
    pi_adam: VarAdam,
    vf_adam: VarAdam,
    /// Unused by the update (no noise in its losses); kept so that the
    /// checkpoint and the agent seam look like every other learner's.
    pub rng: LearnerRng,
}

/// `log pi(a|s)` per row for stored `u`, from the policy head `[n, 2 act_dim]`.
pub fn log_prob(head: &Tensor, u: &Tensor) -> candle_core::Result<Tensor> {
    let ad = u.dim(1)?;
    debug_assert_eq!(head.dims(), &[u.dim(0)?, 2 * ad], "policy head and u shapes");
    let mu = head.narrow(1, 0, ad)?;
    let log_std = head.narrow(1, ad, ad)?.clamp(LOG_STD_MIN, LOG_STD_MAX)?;
    let z = ((u - mu)? / log_std.exp()?)?;
    let log_normal = ((z.sqr()? * -0.5)? - &log_std)?.affine(1.0, -HALF_LOG_2PI)?;
    (log_normal - tanh_log_det(u)?)?.sum(1)
}

impl CandleReinforce {
    /// Fresh networks for `obs_dim -> act_dim`, initialised from `seed`
    /// (PyTorch's init, as every other learner: policy first, then V).
    pub fn new(obs_dim: usize, act_dim: usize, cfg: ReinforceConfig, seed: u64, device: &Device) -> Result<CandleReinforce, CandleError> {
        let mut r = rng(seed);
        let policy = GaussianPolicy::new(obs_dim, act_dim, &cfg.hidden);
        let mut sizes = vec![obs_dim];
        sizes.extend_from_slice(&cfg.hidden);
        sizes.push(1);
        let value = Mlp::new(&sizes);
        let (pi_init, vf_init) = (policy.mlp.init(&mut r), value.init(&mut r));
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let pi = CandleMlp::new(&policy.mlp, &varmap, vb.pp("pi"))?;
        let vf = CandleMlp::new(&value, &varmap, vb.pp("vf"))?;
        pi.load_flat(&pi_init)?;
        vf.load_flat(&vf_init)?;
        Ok(CandleReinforce {
            pi_adam: VarAdam::new(pi.vars().to_vec(), cfg.policy_lr)?,
            vf_adam: VarAdam::new(vf.vars().to_vec(), cfg.vf_lr)?,
            cfg,
            obs_dim,
            act_dim,
            policy,
            value,
            device: device.clone(),
            _varmap: varmap,
            pi,
            vf,
            rng: r,
        })
    }

    fn tensors(&self, e: &Episodes) -> Result<(Tensor, Tensor, Tensor), CandleError> {
        let n = e.len();
        let obs = Tensor::from_slice(&e.obs, (n, self.obs_dim), &self.device)?;
        let u = Tensor::from_slice(&e.u, (n, self.act_dim), &self.device)?;
        let g = Tensor::from_slice(&e.returns, n, &self.device)?;
        Ok((obs, u, g))
    }

    /// `G_t - V(s_t)` with V held fixed, normalised if configured.
    fn advantages(&self, obs: &Tensor, g: &Tensor) -> Result<Tensor, CandleError> {
        let v = self.vf.forward(obs)?.squeeze(1)?.detach();
        let adv = (g - v)?;
        if !self.cfg.normalize_advantages || adv.dim(0)? < 2 {
            return Ok(adv);
        }
        let mean = adv.mean_all()?;
        let centred = adv.broadcast_sub(&mean)?;
        let std = centred.sqr()?.mean_all()?.sqrt()?.affine(1.0, 1e-8)?;
        Ok(centred.broadcast_div(&std)?)
    }

    /// The policy-gradient loss (Sutton and Barto eq. 13.11, as a loss):
    /// `J(theta) = -1/N sum_t log pi_theta(a_t|s_t) A_t`, `A_t = G_t - V(s_t)`
    /// held fixed. Returns (loss, mean log pi).
    pub fn policy_loss(&self, obs: &Tensor, u: &Tensor, advantages: &Tensor) -> Result<(Tensor, Tensor), CandleError> {
        let log_pi = log_prob(&self.pi.forward(obs)?, u)?;
        debug_assert_eq!(log_pi.dims(), advantages.dims(), "log pi and advantages");
        let loss = (&log_pi * advantages)?.mean_all()?.neg()?;
        Ok((loss, log_pi.mean_all()?))
    }

    /// The baseline's regression onto the returns: `L(w) = 1/N sum_t 1/2 (V_w(s_t) - G_t)^2`.
    pub fn baseline_loss(&self, obs: &Tensor, g: &Tensor) -> Result<Tensor, CandleError> {
        let v = self.vf.forward(obs)?.squeeze(1)?;
        debug_assert_eq!(v.dims(), g.dims(), "V and G");
        Ok(((v - g)?.sqr()?.mean_all()? * 0.5)?)
    }

    /// The gradient of the policy loss alone, flat in the policy's layout
    /// (no step taken): the REINFORCE estimate of `-grad_theta E[G_0]`.
    pub fn policy_gradient(&self, e: &Episodes) -> Result<Vec<f32>, CandleError> {
        let (obs, u, g) = self.tensors(e)?;
        let adv = self.advantages(&obs, &g)?;
        let (loss, _) = self.policy_loss(&obs, &u, &adv)?;
        Ok(flat_grads(self.pi.vars(), &loss.backward()?)?)
    }

    /// One gradient step of the policy and the baseline on `e`.
    pub fn update(&mut self, e: &Episodes) -> Result<Metrics, CandleError> {
        if e.is_empty() {
            return Err(CandleError::Msg("REINFORCE update with no episode".into()));
        }
        let (obs, u, g) = self.tensors(e)?;
        let adv = self.advantages(&obs, &g)?;
        let (actor_loss, mean_log_pi) = self.policy_loss(&obs, &u, &adv)?;
        let vf_loss = self.baseline_loss(&obs, &g)?;
        // The two losses share no parameters: one backward pass serves both.
        let grads = (&actor_loss + &vf_loss)?.backward()?;
        self.pi_adam.step(&grads)?;
        self.vf_adam.step(&grads)?;
        let scalar = |t: &Tensor| -> Result<f32, CandleError> { Ok(t.to_scalar::<f32>()?) };
        Ok(Metrics { actor_loss: scalar(&actor_loss)?, vf_loss: scalar(&vf_loss)?, log_pi: scalar(&mean_log_pi)?, ..Metrics::default() })
    }

    /// The policy's parameters, flat (what the policy file holds).
    pub fn policy_params(&self) -> Result<Vec<f32>, CandleError> {
        Ok(self.pi.to_flat()?)
    }

    /// Every variable by name: `pi`, `vf` and their Adam states.
    pub fn variables(&self) -> Result<BTreeMap<String, Variable>, CandleError> {
        let mut v = BTreeMap::new();
        net_variables(&mut v, "pi", &self.pi, &self.pi_adam)?;
        net_variables(&mut v, "vf", &self.vf, &self.vf_adam)?;
        Ok(v)
    }

    /// Checks names and sizes against [`CandleReinforce::variables`] without changing anything.
    pub fn check_variables(&self, vars: &BTreeMap<String, Variable>) -> Result<(), StateError> {
        crate::variables::check_layout(vars, &self.variables().map_err(|e| StateError::Engine(e.to_string()))?)
    }

    /// Sets every variable from a map of [`CandleReinforce::variables`]' shape.
    pub fn load_variables(&mut self, vars: &BTreeMap<String, Variable>) -> Result<(), CandleError> {
        load_net(vars, "pi", &self.pi, &mut self.pi_adam)?;
        load_net(vars, "vf", &self.vf, &mut self.vf_adam)?;
        Ok(())
    }

    /// A deep copy (candle `Var`s share storage when cloned).
    pub fn deep_clone(&self) -> Result<CandleReinforce, CandleError> {
        let mut c = CandleReinforce::new(self.obs_dim, self.act_dim, self.cfg.clone(), 0, &self.device)?;
        c.load_variables(&self.variables()?)?;
        c.rng = self.rng.clone();
        Ok(c)
    }
}

impl std::fmt::Debug for CandleReinforce {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CandleReinforce").field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

impl Learner for CandleReinforce {
    /// REINFORCE learns from whole episodes ([`CandleReinforce::update`]), not from replay.
    fn step(&mut self, _batch: &crate::replay::Batch) -> Result<Metrics, CandleError> {
        Err(CandleError::Msg("REINFORCE learns from whole episodes (update_episodes), not from replay".into()))
    }
    fn load_variables(&mut self, vars: &Variables) -> Result<(), StateError> {
        self.check_variables(vars)?;
        Self::load_variables(self, vars).map_err(|e| StateError::Engine(e.to_string()))
    }
    crate::engine::candle_learner_items!();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::Threads;
    use crate::nn::policy::Sample;

    #[test]
    fn returns_are_discounted_to_the_end_of_each_episode() {
        let mut e = Episodes::default();
        e.push_episode(&[0.0; 3], &[0.0; 3], &[1.0, 2.0, 3.0], 0.5);
        e.push_episode(&[0.0; 2], &[0.0; 2], &[4.0, -1.0], 0.5);
        // G_2 = 3, G_1 = 2 + 0.5 * 3, G_0 = 1 + 0.5 * 3.5; the next episode starts afresh.
        assert_eq!(e.returns, vec![2.75, 3.5, 3.0, 3.5, -1.0]);
        assert_eq!((e.len(), e.episodes), (5, 2));
    }

    /// `r(a) = -(a - 0.3)^2`: a one-step bandit whose expected reward under
    /// `u ~ N(mu, sigma)`, `a = tanh(u)`, has the derivatives below
    /// (trapezoid rule over z in [-10, 10], f64).
    fn reward(a: f64) -> f64 {
        -(a - 0.3).powi(2)
    }
    fn exact_dj(mu: f64, log_std: f64) -> (f64, f64) {
        let (n, lim) = (40_001, 10.0);
        let h = 2.0 * lim / (n - 1) as f64;
        let (mut d_mu, mut d_ls) = (0.0, 0.0);
        for k in 0..n {
            let z = -lim + k as f64 * h;
            let w = if k == 0 || k == n - 1 { 0.5 } else { 1.0 } * h * (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
            let a = (mu + log_std.exp() * z).tanh();
            let dr_du = -2.0 * (a - 0.3) * (1.0 - a * a);
            d_mu += w * dr_du;
            d_ls += w * dr_du * log_std.exp() * z;
        }
        (d_mu, d_ls)
    }

    #[test]
    fn the_policy_gradient_is_unbiased_on_a_bandit_with_a_known_gradient() {
        let cfg = ReinforceConfig { hidden: vec![4], normalize_advantages: false, ..ReinforceConfig::default() };
        let r = CandleReinforce::new(1, 1, cfg, 7, &Device::Cpu).unwrap();
        let obs = [1.0f32];
        // The exact gradient of -J(theta): d(-J)/d(mu, log_std) through the network.
        let head = r.pi.forward(&Tensor::from_slice(&obs, (1, 1), &Device::Cpu).unwrap()).unwrap();
        let hv = head.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!((LOG_STD_MIN..=LOG_STD_MAX).contains(&hv[1]), "log_std inside the clamp");
        let (d_mu, d_ls) = exact_dj(hv[0] as f64, hv[1] as f64);
        let coef = Tensor::from_slice(&[-(d_mu as f32), -(d_ls as f32)], (1, 2), &Device::Cpu).unwrap();
        let surrogate = (head * coef).unwrap().sum_all().unwrap();
        let exact = flat_grads(r.pi.vars(), &surrogate.backward().unwrap()).unwrap();
        let scale = exact.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!(scale > 1e-3, "a problem with a gradient to find ({exact:?})");
        // The estimator, averaged over K independent batches of N one-step episodes.
        let (k, n) = (40, 4000);
        let params = r.policy_params().unwrap();
        let mut noise = crate::engine::rng(11);
        let mut sample = Sample::default();
        let mut estimates: Vec<Vec<f32>> = Vec::new();
        for _ in 0..k {
            let mut e = Episodes::default();
            let batch_obs = vec![1.0f32; n];
            let eps = r.policy.noise(n, &mut noise);
            r.policy.sample(&params, &batch_obs, n, &eps, &mut sample, Threads::One);
            for i in 0..n {
                e.push_episode(&obs, &sample.u[i..i + 1], &[reward(sample.a[i] as f64) as f32], 0.99);
            }
            estimates.push(r.policy_gradient(&e).unwrap());
        }
        for (j, &want) in exact.iter().enumerate() {
            let xs: Vec<f64> = estimates.iter().map(|g| g[j] as f64).collect();
            let mean = xs.iter().sum::<f64>() / k as f64;
            let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (k - 1) as f64).sqrt();
            let se = sd / (k as f64).sqrt();
            assert!(
                (mean - want as f64).abs() <= 5.0 * se + 1e-3 * scale as f64,
                "component {j}: estimate {mean:.5} +- {se:.5}, exact {want:.5}"
            );
        }
        // And the estimate is informative: within 20% of the exact gradient's norm.
        let mean: Vec<f64> = (0..exact.len()).map(|j| estimates.iter().map(|g| g[j] as f64).sum::<f64>() / k as f64).collect();
        let err: f64 = mean.iter().zip(&exact).map(|(m, e)| (m - *e as f64).powi(2)).sum::<f64>().sqrt();
        let norm: f64 = exact.iter().map(|e| (*e as f64).powi(2)).sum::<f64>().sqrt();
        assert!(err < 0.2 * norm, "|mean - exact| = {err:.5}, |exact| = {norm:.5}");
    }

    #[test]
    fn an_update_favours_the_better_than_baseline_action() {
        let cfg = ReinforceConfig { hidden: vec![8], policy_lr: 1e-2, ..ReinforceConfig::default() };
        let mut r = CandleReinforce::new(2, 1, cfg, 3, &Device::Cpu).unwrap();
        let mut e = Episodes::default();
        // Two one-step episodes from the same state: u = 0.5 returned 10, u = -0.5 returned -10.
        e.push_episode(&[0.2, -0.1], &[0.5], &[10.0], 0.99);
        e.push_episode(&[0.2, -0.1], &[-0.5], &[-10.0], 0.99);
        let (obs, u, _) = r.tensors(&e).unwrap();
        let lp = |r: &CandleReinforce| log_prob(&r.pi.forward(&obs).unwrap(), &u).unwrap().to_vec1::<f32>().unwrap();
        let before = lp(&r);
        let m = r.update(&e).unwrap();
        let after = lp(&r);
        // Adam's first step moves every parameter by about lr, the spread's
        // too, so both may move one way: the better action gains on the worse.
        assert!(after[0] > before[0] && after[0] - after[1] > before[0] - before[1], "{before:?} -> {after:?}");
        assert!(m.vf_loss > 0.0 && m.actor_loss.is_finite());
        assert!(r.update(&Episodes::default()).is_err(), "no episode: an error, not a NaN step");
    }
}
