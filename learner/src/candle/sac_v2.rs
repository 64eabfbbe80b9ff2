//! SAC v2 in candle (Haarnoja et al. 2018, arXiv:1812.05905; seed 004):
//! the same algorithm, conventions and variables as [`crate::fast::sac_v2`],
//! with gradients from candle's autograd.
use std::collections::BTreeMap;

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

use super::mlp::{fixed, flat_grads, flatten, forward_params, load_net, net_variables, polyak, scalar_var, split_flat, tensor_var, CandleMlp, VarAdam};
use super::CandleError;
use crate::engine::Learner;
use crate::variables::{StateError, Variables};
use crate::variables::Variable;
use crate::engine::{LearnerRng, Metrics};
use crate::nn::Mlp;
use crate::nn::policy::GaussianPolicy;
use crate::replay::Batch;
use crate::fast::sac_v2::{SacV2, SacV2Config};

/// The SAC v2 learner's variables, as candle `Var`s.
pub struct CandleSacV2 {
    pub cfg: SacV2Config,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub policy: GaussianPolicy,
    pub critic: Mlp,
    pub device: Device,
    _varmap: VarMap,
    pub pi: CandleMlp,
    pub qf1: CandleMlp,
    pub qf2: CandleMlp,
    pub qf1_target: Vec<Tensor>,
    pub qf2_target: Vec<Tensor>,
    pub log_alpha: Var,
    pi_adam: VarAdam,
    qf1_adam: VarAdam,
    qf2_adam: VarAdam,
    alpha_adam: VarAdam,
    pub rng: LearnerRng,
    /// Keep the last update's gradients in [`CandleSacV2::grads`] (for the engine-equality tests).
    pub record_grads: bool,
    /// The last update's gradients by variable name (flat layout), when `record_grads`.
    pub grads: BTreeMap<String, Vec<f32>>,
    /// The last policy step's (actor_loss, log_pi, alpha_loss): what an update
    /// without one reports under `policy_frequency` > 1.
    last_policy: (f32, f32, f32),
}

impl CandleSacV2 {
    /// Fresh networks for `obs_dim -> act_dim` on `device`, initialised from
    /// `seed` exactly as the fast engine's [`SacV2::new`] (same values).
    pub fn new(obs_dim: usize, act_dim: usize, cfg: SacV2Config, seed: u64, device: &Device) -> Result<CandleSacV2, CandleError> {
        let fast = SacV2::new(obs_dim, act_dim, cfg, seed);
        Self::from_fast(&fast, device)
    }

    /// The same variables as a fast-engine learner, on `device`.
    pub fn from_fast(f: &SacV2, device: &Device) -> Result<CandleSacV2, CandleError> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let pi = CandleMlp::new(&f.policy.mlp, &varmap, vb.pp("pi"))?;
        let qf1 = CandleMlp::new(&f.critic, &varmap, vb.pp("qf1"))?;
        let qf2 = CandleMlp::new(&f.critic, &varmap, vb.pp("qf2"))?;
        let log_alpha = Var::from_tensor(&Tensor::new(&[f.log_alpha], device)?)?;
        let mut a = CandleSacV2 {
            cfg: f.cfg.clone(),
            obs_dim: f.obs_dim,
            act_dim: f.act_dim,
            policy: f.policy.clone(),
            critic: f.critic.clone(),
            device: device.clone(),
            pi_adam: VarAdam::new(pi.vars().to_vec(), f.cfg.policy_lr)?,
            qf1_adam: VarAdam::new(qf1.vars().to_vec(), f.cfg.q_lr)?,
            qf2_adam: VarAdam::new(qf2.vars().to_vec(), f.cfg.q_lr)?,
            alpha_adam: VarAdam::new(vec![log_alpha.clone()], f.cfg.alpha_lr)?,
            qf1_target: qf1.snapshot()?,
            qf2_target: qf2.snapshot()?,
            pi,
            qf1,
            qf2,
            log_alpha,
            _varmap: varmap,
            rng: f.rng.clone(),
            record_grads: false,
            grads: BTreeMap::new(),
            last_policy: f.last_policy,
        };
        a.load_variables(&f.variables())?;
        Ok(a)
    }

    /// The current temperature.
    pub fn alpha(&self) -> Result<f32, CandleError> {
        Ok(self.log_alpha.as_tensor().exp()?.to_vec1::<f32>()?[0])
    }

    fn target_entropy(&self) -> f32 {
        self.cfg.target_entropy.unwrap_or(-(self.act_dim as f32))
    }

    fn noise(&mut self, n: usize) -> Result<Tensor, CandleError> {
        let eps = self.policy.noise(n, &mut self.rng);
        Ok(Tensor::from_vec(eps, (n, self.act_dim), &self.device)?)
    }

    /// The soft Q target (1812.05905 eq. 3 and 5), no gradient:
    /// `y = r + gamma (1 - terminated) [min_j Qbar_j(s', a') - alpha log pi(a'|s')]`, `a' ~ pi(.|s')`;
    /// `discount`: each row's `gamma^m` for n-step rows ([`crate::nstep`]), None: `gamma`.
    pub fn next_q_value(&mut self, next_obs: &Tensor, rewards: &Tensor, terminated: &Tensor, discount: Option<&Tensor>, alpha: f32) -> Result<Tensor, CandleError> {
        let eps = self.noise(next_obs.dim(0)?)?;
        let (next_a, next_log_pi_dims) = super::policy::sample(&self.pi.forward(next_obs)?.detach(), &eps)?;
        let next_log_pi = next_log_pi_dims.sum(1)?;
        let next_sa = Tensor::cat(&[next_obs, &next_a], 1)?;
        let q1 = forward_params(&self.qf1_target, &next_sa)?.squeeze(1)?;
        let q2 = forward_params(&self.qf2_target, &next_sa)?.squeeze(1)?;
        let min_q_next_target = (q1.minimum(&q2)? - next_log_pi.affine(alpha as f64, 0.0)?)?;
        let not_done = terminated.affine(-1.0, 1.0)?;
        let not_done_gamma = match discount {
            None => not_done.affine(self.cfg.gamma as f64, 0.0)?,
            Some(d) => (not_done * d)?,
        };
        Ok(((not_done_gamma * min_q_next_target)? + rewards)?.detach())
    }

    /// J_Q (1812.05905 eq. 5): `J_Q(phi_i) = E[1/2 (Q_i(s, a) - y)^2]` for each critic.
    /// Returns (qf1_loss, qf2_loss, Q1(s, a), Q2(s, a)).
    fn critic_loss(&self, obs_act: &Tensor, next_q_value: &Tensor) -> Result<(Tensor, Tensor, Tensor, Tensor), CandleError> {
        Ok(super::mlp::twin_critic_loss(&self.qf1, &self.qf2, obs_act, next_q_value)?)
    }

    /// J_pi (1812.05905 eq. 7): `E_s,eps[alpha log pi(f(eps; s)|s) - min_i Q_i(s, f(eps; s))]`,
    /// through the (just updated) critics, whose parameters are held fixed.
    /// Returns (loss, log pi per sample).
    fn actor_loss(&mut self, obs: &Tensor, alpha: f32) -> Result<(Tensor, Tensor), CandleError> {
        let eps = self.noise(obs.dim(0)?)?;
        let (a, log_pi_dims) = super::policy::sample(&self.pi.forward(obs)?, &eps)?;
        let log_pi = log_pi_dims.sum(1)?;
        let sa = Tensor::cat(&[obs, &a], 1)?;
        let q1 = forward_params(&fixed(&self.qf1), &sa)?.squeeze(1)?;
        let q2 = forward_params(&fixed(&self.qf2), &sa)?.squeeze(1)?;
        let min_qf_pi = q1.minimum(&q2)?;
        let loss = (log_pi.affine(alpha as f64, 0.0)? - min_qf_pi)?.mean_all()?;
        Ok((loss, log_pi))
    }

    /// J(alpha) (1812.05905 eq. 18): `E[-alpha (log pi(a|s) + H-bar)]`, over
    /// log alpha, with the actor step's log pi held fixed.
    fn alpha_loss(&self, mean_log_pi: f32) -> Result<Tensor, CandleError> {
        let h = mean_log_pi + self.target_entropy();
        Ok(self.log_alpha.as_tensor().exp()?.affine(-(h as f64), 0.0)?.sum_all()?)
    }

    /// One gradient step on every loss, then the Polyak target update.
    pub fn update(&mut self, b: &Batch) -> Result<Metrics, CandleError> {
        let (n, od, ad, dev) = (b.size, self.obs_dim, self.act_dim, self.device.clone());
        let obs = Tensor::from_slice(&b.obs, (n, od), &dev)?;
        let actions = Tensor::from_slice(&b.actions, (n, ad), &dev)?;
        let rewards = Tensor::from_slice(&b.rewards, n, &dev)?;
        let next_obs = Tensor::from_slice(&b.next_obs, (n, od), &dev)?;
        let terminated = Tensor::from_slice(&b.terminated, n, &dev)?;
        let alpha = self.alpha()?;

        let discount = (!b.discount.is_empty()).then(|| Tensor::from_slice(&b.discount, n, &dev)).transpose()?;
        let next_q_value = self.next_q_value(&next_obs, &rewards, &terminated, discount.as_ref(), alpha)?;
        let (qf1_loss, qf2_loss, q1, q2) = self.critic_loss(&Tensor::cat(&[&obs, &actions], 1)?, &next_q_value)?;
        let grads = (&qf1_loss + &qf2_loss)?.backward()?;
        self.record("qf1", &self.qf1.vars().to_vec(), &grads)?;
        self.record("qf2", &self.qf2.vars().to_vec(), &grads)?;
        self.qf1_adam.step(&grads)?;
        self.qf2_adam.step(&grads)?;

        // Delayed policy updates: on every k-th update (counted by the
        // critics' steps, as the fast engine), k policy and alpha steps.
        let k = u64::from(self.cfg.policy_frequency.max(1));
        if self.qf1_adam.t % k == 0 {
            let mut alpha_now = alpha;
            for _ in 0..k {
                let (actor_loss, log_pi) = self.actor_loss(&obs, alpha_now)?;
                let grads = actor_loss.backward()?;
                self.record("pi", &self.pi.vars().to_vec(), &grads)?;
                self.pi_adam.step(&grads)?;
                let log_pi = log_pi.mean_all()?.to_scalar::<f32>()?;
                let alpha_loss = if self.cfg.autotune {
                    let loss = self.alpha_loss(log_pi)?;
                    self.alpha_adam.step(&loss.backward()?)?;
                    loss.to_scalar::<f32>()?
                } else {
                    0.0
                };
                self.last_policy = (actor_loss.to_scalar::<f32>()?, log_pi, alpha_loss);
                alpha_now = self.alpha()?;
            }
        }
        let (actor_loss, log_pi, alpha_loss) = self.last_policy;
        polyak(&mut self.qf1_target, self.qf1.vars(), self.cfg.tau)?;
        polyak(&mut self.qf2_target, self.qf2.vars(), self.cfg.tau)?;
        Ok(Metrics {
            qf1_loss: qf1_loss.to_scalar::<f32>()?,
            qf2_loss: qf2_loss.to_scalar::<f32>()?,
            qf1_values: q1.mean_all()?.to_scalar::<f32>()?,
            qf2_values: q2.mean_all()?.to_scalar::<f32>()?,
            actor_loss,
            alpha,
            alpha_loss,
            log_pi,
            ..Default::default()
        })
    }

    fn record(&mut self, name: &str, vars: &[Var], grads: &candle_core::backprop::GradStore) -> Result<(), CandleError> {
        if self.record_grads {
            self.grads.insert(name.to_string(), flat_grads(vars, grads)?);
        }
        Ok(())
    }

    /// The policy's parameters, flat (fast-engine layout).
    pub fn policy_params(&self) -> Result<Vec<f32>, CandleError> {
        Ok(self.pi.to_flat()?)
    }

    /// Every variable by name, as [`crate::agent::Agent::variables`] (same names and layout as the fast engine).
    pub fn variables(&self) -> Result<BTreeMap<String, Variable>, CandleError> {
        let mut v = BTreeMap::new();
        for (name, net, adam) in [("pi", &self.pi, &self.pi_adam), ("qf1", &self.qf1, &self.qf1_adam), ("qf2", &self.qf2, &self.qf2_adam)] {
            net_variables(&mut v, name, net, adam)?;
        }
        v.insert("qf1_target".into(), Variable::Tensor(flatten(self.qf1_target.iter())?));
        v.insert("qf2_target".into(), Variable::Tensor(flatten(self.qf2_target.iter())?));
        let scalar = |t: &Tensor| -> Result<f64, CandleError> { Ok(t.to_vec1::<f32>()?[0] as f64) };
        v.insert("log_alpha".into(), Variable::Scalar(scalar(self.log_alpha.as_tensor())?));
        v.insert("log_alpha.adam.m".into(), Variable::Scalar(scalar(&self.alpha_adam.m[0])?));
        v.insert("log_alpha.adam.v".into(), Variable::Scalar(scalar(&self.alpha_adam.v[0])?));
        v.insert("log_alpha.adam.t".into(), Variable::Scalar(self.alpha_adam.t as f64));
        Ok(v)
    }

    /// Sets every variable from a map of [`CandleSacV2::variables`]' shape.
    /// The caller checks names and sizes first ([`crate::agent::Agent::load_variables`]).
    pub fn load_variables(&mut self, vars: &BTreeMap<String, Variable>) -> Result<(), CandleError> {
        let tensor = |name: &str| tensor_var(vars, name);
        let scalar = |name: &str| scalar_var(vars, name);
        for (name, net, adam) in [("pi", &self.pi, &mut self.pi_adam), ("qf1", &self.qf1, &mut self.qf1_adam), ("qf2", &self.qf2, &mut self.qf2_adam)] {
            load_net(vars, name, net, adam)?;
        }
        self.qf1_target = split_flat(&self.critic, tensor("qf1_target")?, &self.device)?;
        self.qf2_target = split_flat(&self.critic, tensor("qf2_target")?, &self.device)?;
        self.log_alpha.set(&Tensor::new(&[scalar("log_alpha")? as f32], &self.device)?)?;
        self.alpha_adam.m = vec![Tensor::new(&[scalar("log_alpha.adam.m")? as f32], &self.device)?];
        self.alpha_adam.v = vec![Tensor::new(&[scalar("log_alpha.adam.v")? as f32], &self.device)?];
        self.alpha_adam.t = scalar("log_alpha.adam.t")? as u64;
        Ok(())
    }

    /// A deep copy (candle `Var`s share storage when cloned; this does not).
    pub fn deep_clone(&self) -> Result<CandleSacV2, CandleError> {
        let mut fast = SacV2::new(self.obs_dim, self.act_dim, self.cfg.clone(), 0);
        fast.rng = self.rng.clone();
        let mut c = Self::from_fast(&fast, &self.device)?;
        c.load_variables(&self.variables()?)?;
        c.last_policy = self.last_policy;
        Ok(c)
    }
}

impl std::fmt::Debug for CandleSacV2 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CandleSacV2 {{ obs_dim: {}, act_dim: {}, device: {:?} }}", self.obs_dim, self.act_dim, self.device)
    }
}

impl Learner for CandleSacV2 {
    fn step(&mut self, batch: &Batch) -> Result<Metrics, CandleError> {
        self.update(batch)
    }
    fn load_variables(&mut self, vars: &Variables) -> Result<(), StateError> {
        // Names and sizes checked on a fast-engine twin first: a bad checkpoint changes nothing.
        SacV2::new(self.obs_dim, self.act_dim, self.cfg.clone(), 0).load_variables(vars)?;
        Self::load_variables(self, vars).map_err(|e| StateError::Engine(e.to_string()))
    }
    crate::engine::candle_learner_items!();
}

#[cfg(test)]
mod tests {
    //! The candle engine as the fast engine's oracle (SAC v2), and the
    //! oracle itself against finite differences.
    use super::*;
    use crate::agent::Agent;
    use crate::candle::testing::{self, assert_close, assert_grads_close, assert_matches_finite_differences, assert_metrics_close, assert_params_after_step, tensor};

    const OD: usize = 5;
    const AD: usize = 2;

    fn cfg() -> SacV2Config {
        SacV2Config { hidden: vec![16, 16], ..SacV2Config::default() }
    }

    fn batch(n: usize, seed: u64, all_terminated: bool) -> Batch {
        testing::batch(n, OD, AD, seed, all_terminated)
    }

    /// From the same variables, batch and noise, one update in each engine
    /// gives the same losses, gradients (policy through the critics' input
    /// gradient, critics) and new variables. f32; tolerances relative to the
    /// largest gradient (1e-4) and, for parameters, 1e-6 absolute where the
    /// gradient is above rounding noise (Adam's first step is lr * sign(g)).
    #[test]
    fn one_update_equals_the_fast_engine() {
        for autotune in [true, false] {
            let c = SacV2Config { autotune, alpha_init: 0.2, ..cfg() };
            let mut fast = SacV2::new(OD, AD, c, 11);
            let mut cand = CandleSacV2::from_fast(&fast, &Device::Cpu).unwrap();
            cand.record_grads = true;
            let b = batch(64, 3, false);
            let mf = fast.update(&b);
            let mc = cand.update(&b).unwrap();
            assert_metrics_close("one update", &mf, &mc, 1e-5);
            for (name, g_fast) in [("qf1", &fast.qf1.grads), ("qf2", &fast.qf2.grads), ("pi", &fast.pi.grads)] {
                assert_grads_close(name, &cand.grads[name], g_fast);
            }
            let (vf, vc) = (fast.variables(), cand.variables().unwrap());
            assert_eq!(vf.keys().collect::<Vec<_>>(), vc.keys().collect::<Vec<_>>());
            for (name, grads) in [("qf1", &fast.qf1.grads), ("qf2", &fast.qf2.grads), ("pi", &fast.pi.grads)] {
                assert_params_after_step(name, &tensor(&vc, name), &tensor(&vf, name), grads, 3e-4);
            }
            for name in ["qf1_target", "qf2_target", "log_alpha", "log_alpha.adam.m", "log_alpha.adam.v"] {
                assert_close(name, &tensor(&vc, name), &tensor(&vf, name), 1e-6);
            }
            // Same noise drawn: the RNGs are at the same place.
            assert_eq!(fast.rng, cand.rng);
        }
    }

    /// Over 20 updates the two engines stay together (losses within 1e-3 relative).
    #[test]
    fn twenty_updates_stay_with_the_fast_engine() {
        let mut fast = SacV2::new(OD, AD, cfg(), 5);
        let mut cand = CandleSacV2::from_fast(&fast, &Device::Cpu).unwrap();
        for k in 0..20 {
            let b = batch(32, 100 + k, false);
            let (mf, mc) = (fast.update(&b), cand.update(&b).unwrap());
            assert_metrics_close(&format!("update {k}"), &mf, &mc, 1e-3);
        }
    }

    /// Delayed policy updates (`policy_frequency` 2 and 3): the candle engine
    /// stays the fast engine's oracle, the policy steps only on every k-th
    /// update (k times), the critics on every one, and the noise drawn is the same.
    #[test]
    fn delayed_policy_updates_stay_with_the_fast_engine() {
        for k in [2u32, 3] {
            let mut fast = SacV2::new(OD, AD, SacV2Config { policy_frequency: k, ..cfg() }, 5);
            let mut cand = CandleSacV2::from_fast(&fast, &Device::Cpu).unwrap();
            let pi0 = fast.pi.params.clone();
            for u in 1..=(2 * k as u64) {
                let b = batch(32, 200 + u, false);
                let (pi_before, q_before) = (fast.pi.params.clone(), fast.qf1.params.clone());
                let (mf, mc) = (fast.update(&b), cand.update(&b).unwrap());
                assert_metrics_close(&format!("k {k}, update {u}"), &mf, &mc, 1e-3);
                assert_ne!(fast.qf1.params, q_before, "the critics step every update");
                assert_eq!(fast.pi.params != pi_before, u % k as u64 == 0, "k {k}, update {u}: the policy steps on every k-th update only");
                assert_eq!(fast.rng, cand.rng, "k {k}, update {u}: the same noise drawn");
            }
            assert_eq!(fast.pi.adam.t, 2 * k as u64, "as many policy steps in all as updates");
            assert_close(&format!("k {k}: pi"), &tensor(&cand.variables().unwrap(), "pi"), &fast.pi.params, 1e-4);
            assert_ne!(fast.pi.params, pi0);
        }
    }

    /// `(1 - terminated)`: with every transition terminal the target is the reward.
    #[test]
    fn a_terminal_transition_does_not_bootstrap() {
        let mut cand = CandleSacV2::new(OD, AD, cfg(), 2, &Device::Cpu).unwrap();
        let b = batch(16, 9, true);
        let t = |v: &[f32], s: (usize, usize)| Tensor::from_slice(v, s, &Device::Cpu).unwrap();
        let y = cand
            .next_q_value(&t(&b.next_obs, (16, OD)), &t(&b.rewards, (16, 1)).squeeze(1).unwrap(), &t(&b.terminated, (16, 1)).squeeze(1).unwrap(), None, 0.2)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(y, b.rewards);
        let b = batch(16, 9, false);
        let y = cand
            .next_q_value(&t(&b.next_obs, (16, OD)), &t(&b.rewards, (16, 1)).squeeze(1).unwrap(), &t(&b.terminated, (16, 1)).squeeze(1).unwrap(), None, 0.2)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        for k in 0..16 {
            assert_eq!(y[k] == b.rewards[k], b.terminated[k] == 1.0, "sample {k}: bootstraps unless terminated");
        }
    }

    /// n-step rows (`--n-step`): `y = R + gamma^m (1 - terminated) V(s_{t+m})`
    /// with each row's own `gamma^m` (`Batch::discount`), in both engines.
    /// From the same noise, a row's bootstrapped part `y - R` is its
    /// discount times the soft value `V(s') = min_j Qbar_j(s', a') - alpha
    /// log pi(a'|s')`, which the 1-step target gives as `(y_1 - R) / gamma`;
    /// a terminated row is its sum of rewards alone, whatever its discount.
    #[test]
    fn n_step_targets_bootstrap_with_each_rows_discount() {
        let gamma = cfg().gamma;
        let mut fast = SacV2::new(OD, AD, cfg(), 13);
        let mut cand = CandleSacV2::from_fast(&fast, &Device::Cpu).unwrap();
        let mut b = batch(6, 17, false);
        // A full window of 3 (gamma^3), two shortened by a truncation (gamma^2, gamma), a termination inside windows.
        b.terminated = vec![0.0, 0.0, 0.0, 1.0, 1.0, 0.0];
        b.discount = vec![gamma.powi(3), gamma.powi(2), gamma, gamma.powi(3), gamma, gamma.powi(3)];
        let one_step = Batch { discount: vec![], ..b.clone() };
        let (fast_rng, cand_rng) = (fast.rng.clone(), cand.rng.clone());
        let y_fast = fast.next_q_value(&b, 0.2);
        fast.rng = fast_rng;
        let y1_fast = fast.next_q_value(&one_step, 0.2);
        let t = |v: &[f32], s: (usize, usize)| Tensor::from_slice(v, s, &Device::Cpu).unwrap();
        let mut target = |d: Option<&[f32]>| {
            cand.rng = cand_rng.clone();
            let d = d.map(|d| t(d, (6, 1)).squeeze(1).unwrap());
            cand.next_q_value(&t(&b.next_obs, (6, OD)), &t(&b.rewards, (6, 1)).squeeze(1).unwrap(), &t(&b.terminated, (6, 1)).squeeze(1).unwrap(), d.as_ref(), 0.2).unwrap().to_vec1::<f32>().unwrap()
        };
        let (y_cand, y1_cand) = (target(Some(&b.discount)), target(None));
        for (engine, y, y1) in [("fast", &y_fast, &y1_fast), ("candle", &y_cand, &y1_cand)] {
            for k in 0..6 {
                let soft_value = (y1[k] - b.rewards[k]) / gamma;
                let expected = b.rewards[k] + b.discount[k] * (1.0 - b.terminated[k]) * soft_value;
                assert!((y[k] - expected).abs() <= 1e-5 * (1.0 + expected.abs()), "{engine}, row {k}: y {} against {expected}", y[k]);
                if b.terminated[k] == 1.0 {
                    assert_eq!(y[k], b.rewards[k], "{engine}, row {k}: terminated, no bootstrap");
                } else {
                    assert!((y[k] - b.rewards[k]).abs() > 1e-4, "{engine}, row {k}: bootstraps");
                }
            }
        }
        assert_close("candle's n-step targets against the fast engine's", &y_cand, &y_fast, 1e-4);
    }

    /// The oracle checked: autograd's gradient of the critic loss and of
    /// the actor loss (through both critics) against central finite
    /// differences of the same loss, on a tiny network.
    #[test]
    fn autograd_matches_finite_differences() {
        let c = SacV2Config { hidden: vec![6], ..cfg() };
        let mut cand = CandleSacV2::new(3, 1, c, 4, &Device::Cpu).unwrap();
        let b = batch(8, 21, false);
        let dev = Device::Cpu;
        let obs = Tensor::from_slice(&b.obs[..8 * 3], (8, 3), &dev).unwrap();
        let act = Tensor::from_slice(&b.actions[..8], (8, 1), &dev).unwrap();
        let y = Tensor::from_slice(&b.rewards, 8, &dev).unwrap();
        let sa = Tensor::cat(&[&obs, &act], 1).unwrap();
        // Critic loss w.r.t. qf1's parameters.
        let critic = |m: &CandleSacV2| -> f64 { m.critic_loss(&sa, &y).unwrap().0.to_scalar::<f32>().unwrap() as f64 };
        let (l1, ..) = cand.critic_loss(&sa, &y).unwrap();
        let g = l1.backward().unwrap();
        let analytic = flatten(cand.qf1.vars().iter().map(|v| g.get(v.as_tensor()).unwrap())).unwrap();
        assert_matches_finite_differences("critic", &cand.qf1, &analytic, 1e-2, || critic(&cand));
        // Actor loss w.r.t. the policy's parameters, the same noise each time.
        let rng0 = cand.rng.clone();
        let actor = |m: &mut CandleSacV2| -> (f64, Tensor) {
            m.rng = rng0.clone();
            let (loss, _) = m.actor_loss(&obs, 0.2).unwrap();
            (loss.to_scalar::<f32>().unwrap() as f64, loss)
        };
        let (_, loss) = actor(&mut cand);
        let g = loss.backward().unwrap();
        let analytic = flatten(cand.pi.vars().iter().map(|v| g.get(v.as_tensor()).unwrap())).unwrap();
        let pi = cand.pi.clone();
        assert_matches_finite_differences("policy", &pi, &analytic, 1e-2, || actor(&mut cand).0);
    }

    /// A checkpoint's variables move between engines: the next update is the same.
    #[test]
    fn variables_move_between_engines() {
        let mut fast = SacV2::new(OD, AD, cfg(), 8);
        for k in 0..3 {
            fast.update(&batch(32, 40 + k, false));
        }
        let vars = fast.variables();
        let mut cand = CandleSacV2::new(OD, AD, cfg(), 999, &Device::Cpu).unwrap();
        cand.load_variables(&vars).unwrap();
        cand.rng = fast.rng.clone();
        assert_eq!(cand.variables().unwrap(), vars, "candle holds exactly the fast engine's variables");
        let b = batch(32, 77, false);
        let (mf, mc) = (fast.update(&b), cand.update(&b).unwrap());
        assert_metrics_close("after the move", &mf, &mc, 1e-5);
        // And back: the candle learner's variables load into a fresh fast one.
        let mut back = Agent::new(&crate::agent::Algo::Sac(cfg()), OD, AD, 0);
        back.load_variables(&cand.variables().unwrap()).unwrap();
        assert_eq!(back.variables(), cand.variables().unwrap());
    }

    /// The server's roll-back snapshot is `Agent::clone`: for the candle engine a deep copy
    /// (candle `Var`s share storage), so updating the learner leaves the snapshot as it was.
    #[test]
    fn a_cloned_candle_agent_is_a_snapshot() {
        use crate::agent::Algo;
        use crate::candle::{DeviceSpec, Engine};
        let mut agent = Agent::with_engine(Engine::Candle, DeviceSpec::Cpu, &Algo::Sac(cfg()), OD, AD, 3).unwrap();
        assert_eq!(agent.engine(), Engine::Candle);
        let snapshot = agent.clone();
        let before = snapshot.variables();
        agent.update(&batch(16, 1, false)).unwrap();
        assert_eq!(snapshot.variables(), before, "the snapshot did not move");
        assert_ne!(agent.variables(), before, "the learner did");
    }
}
