//! SAC v1 (Haarnoja et al. 2018, arXiv:1801.01290; seed 000 Algorithm 1)
//! and TAC (Lee et al., RSS 2020; seed 000 "Tsallis Actor Critic") in
//! candle: the five-network actor-critic of [`crate::fast::sac_v1`] (policy, twin
//! Q, V and a Polyak-averaged target V, fixed temperature), with the entropy
//! term `log pi` (SAC v1) or `log_q pi` (TAC, [`crate::entropy`]) as a
//! tensor expression and every gradient from candle's autograd.
//!
//! The same conventions and variables as the fast engine: one fresh action
//! sample per update shared by J_V and J_pi, every gradient taken from the
//! pre-update parameters, then all Adam steps, then the Polyak update of V-bar.
use std::collections::BTreeMap;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};

use super::mlp::{fixed, flat_grads, forward_params, load_net, net_variables, polyak, scalar_var, split_flat, tensor_var, CandleMlp, VarAdam};
use super::CandleError;
use crate::engine::Learner;
use crate::variables::{StateError, Variables};
use crate::tac::TacConfig;
use crate::variables::Variable;
use crate::engine::{LearnerRng, Metrics};
use crate::entropy::{EntropyTerm, LogQForm, TsallisTerm, DENSITY_CAP, DENSITY_FLOOR};
use crate::nn::Mlp;
use crate::nn::policy::GaussianPolicy;
use crate::replay::Batch;
use crate::fast::sac_v1::{PolicyQ, VSac, VSacConfig};

/// The SAC v1 / TAC learner's variables, as candle `Var`s.
pub struct CandleVSac {
    pub cfg: VSacConfig,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub policy: GaussianPolicy,
    pub critic: Mlp,
    pub value: Mlp,
    pub device: Device,
    _varmap: VarMap,
    pub pi: CandleMlp,
    pub qf1: CandleMlp,
    pub qf2: CandleMlp,
    pub vf: CandleMlp,
    pub vf_target: Vec<Tensor>,
    pi_adam: VarAdam,
    qf1_adam: VarAdam,
    qf2_adam: VarAdam,
    vf_adam: VarAdam,
    pub rng: LearnerRng,
    /// Keep the last update's gradients in [`CandleVSac::grads`] (for the engine-equality tests).
    pub record_grads: bool,
    /// The last update's gradients by variable name (flat layout), when `record_grads`.
    pub grads: BTreeMap<String, Vec<f32>>,
}

/// `expm1(x) = e^x - 1` without the cancellation of forming `e^x` near 0:
/// `tanh(x/2) (e^x + 1)` (candle has no expm1; this is exact in real
/// arithmetic, and its autograd derivative is `e^x`).
fn expm1(x: &Tensor) -> candle_core::Result<Tensor> {
    (x.affine(0.5, 0.0)?.tanh()? * (x.exp()? + 1.0)?)?.contiguous()
}

/// `log_q(p)` of `p = exp(log_p)`, elementwise, in log space:
/// `(p^(q-1) - 1)/(q-1) = expm1((q-1) log p)/(q-1)`, the density clamped to
/// [`DENSITY_FLOOR`] (and [`DENSITY_CAP`] for `q >= 2`) as in
/// [`TsallisTerm::log_q_of_exp`]; the identity at `q = 1`.
fn log_q_of_exp(t: &TsallisTerm, log_p: &Tensor) -> candle_core::Result<Tensor> {
    let q = t.q as f64;
    if t.q == 1.0 {
        return Ok(log_p.clone());
    }
    let lo = (DENSITY_FLOOR as f64).ln();
    let clamped = if t.q >= 2.0 { log_p.clamp(lo, (DENSITY_CAP as f64).ln())? } else { log_p.maximum(lo)? };
    expm1(&clamped.affine(q - 1.0, 0.0)?)?.affine(1.0 / (q - 1.0), 0.0)
}

/// The entropy term per sample `[batch]` from the per-dimension `log pi_i`
/// `[batch, act_dim]`: `log pi = sum_i log pi_i` (Shannon), or `log_q pi`
/// in either form (Tsallis: factorised `sum_i log_q(pi_i)`, joint `log_q(pi)`).
pub fn entropy_term(term: &EntropyTerm, log_pi_dims: &Tensor) -> candle_core::Result<Tensor> {
    match term {
        EntropyTerm::Shannon => log_pi_dims.sum(1),
        EntropyTerm::Tsallis(t) => match t.form {
            LogQForm::Factorised => log_q_of_exp(t, log_pi_dims)?.sum(1),
            LogQForm::Joint => log_q_of_exp(t, &log_pi_dims.sum(1)?),
        },
    }
}

impl CandleVSac {
    /// Fresh networks for `obs_dim -> act_dim` on `device`, initialised from
    /// `seed` exactly as the fast engine's [`VSac::new`] (same values).
    pub fn new(obs_dim: usize, act_dim: usize, cfg: VSacConfig, seed: u64, device: &Device) -> Result<CandleVSac, CandleError> {
        Self::from_fast(&VSac::new(obs_dim, act_dim, cfg, seed), device)
    }

    /// The same variables (and entropy term) as a fast-engine learner, on `device`.
    pub fn from_fast(f: &VSac, device: &Device) -> Result<CandleVSac, CandleError> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let pi = CandleMlp::new(&f.policy.mlp, &varmap, vb.pp("pi"))?;
        let qf1 = CandleMlp::new(&f.critic, &varmap, vb.pp("qf1"))?;
        let qf2 = CandleMlp::new(&f.critic, &varmap, vb.pp("qf2"))?;
        let vf = CandleMlp::new(&f.value, &varmap, vb.pp("vf"))?;
        let mut a = CandleVSac {
            cfg: f.cfg.clone(),
            obs_dim: f.obs_dim,
            act_dim: f.act_dim,
            policy: f.policy.clone(),
            critic: f.critic.clone(),
            value: f.value.clone(),
            device: device.clone(),
            pi_adam: VarAdam::new(pi.vars().to_vec(), f.cfg.policy_lr)?,
            qf1_adam: VarAdam::new(qf1.vars().to_vec(), f.cfg.q_lr)?,
            qf2_adam: VarAdam::new(qf2.vars().to_vec(), f.cfg.q_lr)?,
            vf_adam: VarAdam::new(vf.vars().to_vec(), f.cfg.v_lr)?,
            vf_target: vf.snapshot()?,
            pi,
            qf1,
            qf2,
            vf,
            _varmap: varmap,
            rng: f.rng.clone(),
            record_grads: false,
            grads: BTreeMap::new(),
        };
        a.load_variables(&f.variables())?;
        Ok(a)
    }

    /// Sets TAC's entropic index (the q schedule); SAC v1 has none.
    pub fn set_q(&mut self, q: f32) {
        if let EntropyTerm::Tsallis(t) = &mut self.cfg.entropy {
            t.q = q;
        }
    }

    /// The Q target (1801.01290 eq. 8), no gradient:
    /// `y = reward_scale * r + gamma (1 - terminated) Vbar(s')`. A time-limit
    /// truncation is not `terminated`: it bootstraps. `discount`: each row's
    /// `gamma^m` for n-step rows ([`crate::nstep`]), None: `gamma`.
    pub fn next_q_value(&self, next_obs: &Tensor, rewards: &Tensor, terminated: &Tensor, discount: Option<&Tensor>) -> Result<Tensor, CandleError> {
        let v_next_target = forward_params(&self.vf_target, next_obs)?.squeeze(1)?;
        let not_done = terminated.affine(-1.0, 1.0)?;
        let bootstrap = match discount {
            None => (not_done * v_next_target)?.affine(self.cfg.gamma as f64, 0.0)?,
            Some(d) => ((not_done * v_next_target)? * d)?,
        };
        Ok((rewards.affine(self.cfg.reward_scale as f64, 0.0)? + bootstrap)?.detach())
    }

    /// J_Q (1801.01290 eq. 7): `J_Q(theta_i) = E[1/2 (Q_i(s, a) - y)^2]` for each critic.
    /// Returns (qf1_loss, qf2_loss, Q1(s, a), Q2(s, a)).
    fn critic_loss(&self, obs_act: &Tensor, next_q_value: &Tensor) -> Result<(Tensor, Tensor, Tensor, Tensor), CandleError> {
        Ok(super::mlp::twin_critic_loss(&self.qf1, &self.qf2, obs_act, next_q_value)?)
    }

    /// J_V (1801.01290 eq. 5): `J_V(psi) = E_s[1/2 (V_psi(s) - (min_i Q_i(s, a) - alpha H(a|s)))^2]`,
    /// `a ~ pi(.|s)`, `H` = `log pi` or `log_q pi`; the target is held fixed.
    fn value_loss(&self, obs: &Tensor, q_pi: (&Tensor, &Tensor), entropy: &Tensor) -> Result<Tensor, CandleError> {
        let min_q_pi = q_pi.0.minimum(q_pi.1)?;
        let v_target = (min_q_pi - entropy.affine(self.cfg.alpha as f64, 0.0)?)?.detach();
        let v = self.vf.forward(obs)?.squeeze(1)?;
        debug_assert_eq!(v.dims(), v_target.dims(), "V and its target");
        Ok(((v - v_target)?.sqr()?.mean_all()? * 0.5)?)
    }

    /// J_pi (1801.01290 eq. 12; TAC: seed 000): `J_pi(phi) = E_s,eps[alpha H(f(eps; s)|s) - Q(s, f(eps; s))]`,
    /// `Q` = min(Q1, Q2) or Q1 ([`PolicyQ`]), evaluated by critics whose
    /// parameters are held fixed (`q_pi` from [`fixed`] tensors).
    fn actor_loss(&self, q_pi: (&Tensor, &Tensor), entropy: &Tensor) -> Result<Tensor, CandleError> {
        let q = match self.cfg.policy_q {
            PolicyQ::Min => q_pi.0.minimum(q_pi.1)?,
            PolicyQ::Q1 => q_pi.0.clone(),
        };
        Ok((entropy.affine(self.cfg.alpha as f64, 0.0)? - q)?.mean_all()?)
    }

    /// One step of Algorithm 1: one fresh action sample, every loss from the
    /// pre-update parameters, one backward pass (the losses share no
    /// parameters: each target is detached and the policy sees fixed
    /// critics), all Adam steps, then the Polyak update of V-bar.
    pub fn update(&mut self, b: &Batch) -> Result<Metrics, CandleError> {
        let (n, od, ad, dev) = (b.size, self.obs_dim, self.act_dim, self.device.clone());
        let obs = Tensor::from_slice(&b.obs, (n, od), &dev)?;
        let actions = Tensor::from_slice(&b.actions, (n, ad), &dev)?;
        let rewards = Tensor::from_slice(&b.rewards, n, &dev)?;
        let next_obs = Tensor::from_slice(&b.next_obs, (n, od), &dev)?;
        let terminated = Tensor::from_slice(&b.terminated, n, &dev)?;
        let eps = Tensor::from_vec(self.policy.noise(n, &mut self.rng), (n, ad), &dev)?;

        let (a, log_pi_dims) = super::policy::sample(&self.pi.forward(&obs)?, &eps)?;
        let entropy = entropy_term(&self.cfg.entropy, &log_pi_dims)?;
        let s_pi = Tensor::cat(&[&obs, &a], 1)?;
        let q1_pi = forward_params(&fixed(&self.qf1), &s_pi)?.squeeze(1)?;
        let q2_pi = forward_params(&fixed(&self.qf2), &s_pi)?.squeeze(1)?;
        let actor_loss = self.actor_loss((&q1_pi, &q2_pi), &entropy)?;
        let vf_loss = self.value_loss(&obs, (&q1_pi, &q2_pi), &entropy)?;
        let discount = (!b.discount.is_empty()).then(|| Tensor::from_slice(&b.discount, n, &dev)).transpose()?;
        let next_q_value = self.next_q_value(&next_obs, &rewards, &terminated, discount.as_ref())?;
        let (qf1_loss, qf2_loss, q1, q2) = self.critic_loss(&Tensor::cat(&[&obs, &actions], 1)?, &next_q_value)?;

        let grads = (((&actor_loss + &vf_loss)? + &qf1_loss)? + &qf2_loss)?.backward()?;
        if self.record_grads {
            for (name, net) in [("pi", &self.pi), ("qf1", &self.qf1), ("qf2", &self.qf2), ("vf", &self.vf)] {
                self.grads.insert(name.to_string(), flat_grads(net.vars(), &grads)?);
            }
        }
        self.vf_adam.step(&grads)?;
        self.qf1_adam.step(&grads)?;
        self.qf2_adam.step(&grads)?;
        self.pi_adam.step(&grads)?;
        polyak(&mut self.vf_target, self.vf.vars(), self.cfg.tau)?;
        let q = self.cfg.entropy.q();
        Ok(Metrics {
            qf1_loss: qf1_loss.to_scalar::<f32>()?,
            qf2_loss: qf2_loss.to_scalar::<f32>()?,
            qf1_values: q1.mean_all()?.to_scalar::<f32>()?,
            qf2_values: q2.mean_all()?.to_scalar::<f32>()?,
            vf_loss: vf_loss.to_scalar::<f32>()?,
            actor_loss: actor_loss.to_scalar::<f32>()?,
            alpha: self.cfg.alpha,
            log_pi: log_pi_dims.sum(1)?.mean_all()?.to_scalar::<f32>()?,
            q,
            ..Default::default()
        })
    }

    /// The policy's parameters, flat (fast-engine layout).
    pub fn policy_params(&self) -> Result<Vec<f32>, CandleError> {
        Ok(self.pi.to_flat()?)
    }

    /// Every variable by name, as [`crate::agent::Agent::variables`] (same names and layout as the fast engine).
    pub fn variables(&self) -> Result<BTreeMap<String, Variable>, CandleError> {
        let mut v = BTreeMap::new();
        for (name, net, adam) in [("pi", &self.pi, &self.pi_adam), ("qf1", &self.qf1, &self.qf1_adam), ("qf2", &self.qf2, &self.qf2_adam), ("vf", &self.vf, &self.vf_adam)] {
            net_variables(&mut v, name, net, adam)?;
        }
        v.insert("vf_target".into(), Variable::Tensor(super::mlp::flatten(self.vf_target.iter())?));
        if let EntropyTerm::Tsallis(t) = &self.cfg.entropy {
            v.insert("q".into(), Variable::Scalar(t.q as f64));
        }
        Ok(v)
    }

    /// Sets every variable from a map of [`CandleVSac::variables`]' shape.
    /// The caller checks names and sizes first ([`crate::agent::Agent::load_variables`]).
    pub fn load_variables(&mut self, vars: &BTreeMap<String, Variable>) -> Result<(), CandleError> {
        for (name, net, adam) in [
            ("pi", &self.pi, &mut self.pi_adam),
            ("qf1", &self.qf1, &mut self.qf1_adam),
            ("qf2", &self.qf2, &mut self.qf2_adam),
            ("vf", &self.vf, &mut self.vf_adam),
        ] {
            load_net(vars, name, net, adam)?;
        }
        self.vf_target = split_flat(&self.value, tensor_var(vars, "vf_target")?, &self.device)?;
        if matches!(self.cfg.entropy, EntropyTerm::Tsallis(_)) {
            self.set_q(scalar_var(vars, "q")? as f32);
        }
        Ok(())
    }

    /// A deep copy (candle `Var`s share storage when cloned; this does not).
    pub fn deep_clone(&self) -> Result<CandleVSac, CandleError> {
        let mut fast = VSac::new(self.obs_dim, self.act_dim, self.cfg.clone(), 0);
        fast.rng = self.rng.clone();
        let mut c = Self::from_fast(&fast, &self.device)?;
        c.load_variables(&self.variables()?)?;
        Ok(c)
    }
}

impl std::fmt::Debug for CandleVSac {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CandleVSac {{ obs_dim: {}, act_dim: {}, entropy: {:?}, device: {:?} }}", self.obs_dim, self.act_dim, self.cfg.entropy, self.device)
    }
}

impl Learner for CandleVSac {
    fn step(&mut self, batch: &Batch) -> Result<Metrics, CandleError> {
        self.update(batch)
    }
    fn load_variables(&mut self, vars: &Variables) -> Result<(), StateError> {
        // Names and sizes checked on a fast-engine twin first: a bad checkpoint changes nothing.
        VSac::new(self.obs_dim, self.act_dim, self.cfg.clone(), 0).load_variables(vars)?;
        Self::load_variables(self, vars).map_err(|e| StateError::Engine(e.to_string()))
    }
    crate::engine::candle_learner_items!();
}

/// TAC on the candle engine is [`crate::tac::Tac`] over this learner.
impl crate::tac::TsallisLearner for CandleVSac {
    fn set_q(&mut self, q: f32) {
        CandleVSac::set_q(self, q)
    }
    fn duplicate(&self) -> CandleVSac {
        // Reading and writing tensors of known shapes: only a device failure can fail here.
        self.deep_clone().expect("copying the candle learner's tensors")
    }
}

/// TAC on the candle engine, from the same initial values as the fast engine's for the same seed.
pub fn candle_tac(obs_dim: usize, act_dim: usize, cfg: &TacConfig, seed: u64, device: &Device) -> Result<crate::tac::Tac<CandleVSac>, CandleError> {
    Ok(crate::tac::Tac { inner: CandleVSac::from_fast(&crate::tac::new(obs_dim, act_dim, cfg, seed), device)?, cfg: cfg.clone() })
}

#[cfg(test)]
mod tests {
    //! The candle engine as the fast engine's oracle for SAC v1 and TAC
    //! (every q and both log_q forms), and the oracle itself against
    //! finite differences.
    use super::*;
    use crate::agent::{Agent, Algo};
    use crate::candle::testing::{self, assert_close, assert_grads_close, assert_matches_finite_differences, assert_metrics_close, assert_params_after_step, tensor};
    use crate::candle::{DeviceSpec, Engine};
    use crate::tac::{self, QSchedule, TacConfig};

    const OD: usize = 5;
    const AD: usize = 2;

    fn base() -> VSacConfig {
        VSacConfig { hidden: vec![16, 16], ..VSacConfig::default() }
    }

    fn tac_cfg(q: f32, form: LogQForm, policy_q: PolicyQ) -> TacConfig {
        TacConfig { q, form, schedule: None, base: VSacConfig { policy_q, ..base() } }
    }

    /// SAC v1, and TAC at q = 0.5, 1, 1.5, 2, 3 in both forms (with Q1, as
    /// the reference implementation, and with min Q at q = 1.5).
    fn learners(seed: u64) -> Vec<(String, VSac)> {
        let mut v = vec![("sac-v1".to_string(), VSac::new(OD, AD, base(), seed))];
        for q in [0.5f32, 1.0, 1.5, 2.0, 3.0] {
            for form in [LogQForm::Factorised, LogQForm::Joint] {
                v.push((format!("tac q {q} {form:?}"), tac::new(OD, AD, &tac_cfg(q, form, PolicyQ::Q1), seed)));
            }
        }
        v.push(("tac q 1.5 min-Q".into(), tac::new(OD, AD, &tac_cfg(1.5, LogQForm::Factorised, PolicyQ::Min), seed)));
        v
    }

    fn batch(n: usize, seed: u64, all_terminated: bool) -> Batch {
        testing::batch(n, OD, AD, seed, all_terminated)
    }

    /// From the same variables, batch and noise, one update in each engine
    /// gives the same losses, gradients (the policy through the critics'
    /// input gradient and the entropy term's chain, V, both critics) and new
    /// variables. Tolerances as for SAC v2 (`testing`): metrics 1e-5
    /// relative, gradients 1e-4 of the largest, parameters 1e-6.
    #[test]
    fn one_update_equals_the_fast_engine() {
        for (what, mut fast) in learners(11) {
            let mut cand = CandleVSac::from_fast(&fast, &Device::Cpu).unwrap();
            cand.record_grads = true;
            let b = batch(64, 3, false);
            let mf = fast.update(&b);
            let mc = cand.update(&b).unwrap();
            assert_metrics_close(&what, &mf, &mc, 1e-5);
            let fast_grads = [("pi", &fast.pi.grads), ("qf1", &fast.qf1.grads), ("qf2", &fast.qf2.grads), ("vf", &fast.vf.grads)];
            for (name, g_fast) in fast_grads {
                assert_grads_close(&format!("{what}: {name}"), &cand.grads[name], g_fast);
            }
            let (vf, vc) = (fast.variables(), cand.variables().unwrap());
            assert_eq!(vf.keys().collect::<Vec<_>>(), vc.keys().collect::<Vec<_>>(), "{what}: the same variables");
            for (name, grads) in fast_grads {
                assert_params_after_step(&format!("{what}: {name}"), &tensor(&vc, name), &tensor(&vf, name), grads, 3e-4);
            }
            assert_close(&format!("{what}: vf_target"), &tensor(&vc, "vf_target"), &tensor(&vf, "vf_target"), 1e-6);
            for name in ["pi.adam.m", "qf1.adam.m", "vf.adam.v"] {
                let m = tensor(&vf, name);
                assert_close(&format!("{what}: {name}"), &tensor(&vc, name), &m, 1e-4 * testing::max_abs(&m));
            }
            assert_eq!(fast.rng, cand.rng, "{what}: the same noise drawn");
        }
    }

    /// Over 20 updates the two engines stay together (metrics within 1e-3 relative).
    #[test]
    fn twenty_updates_stay_with_the_fast_engine() {
        for (what, mut fast) in learners(5).into_iter().filter(|(w, _)| w == "sac-v1" || w == "tac q 1.5 Factorised" || w == "tac q 2 Joint") {
            let mut cand = CandleVSac::from_fast(&fast, &Device::Cpu).unwrap();
            for k in 0..20 {
                let b = batch(32, 100 + k, false);
                let (mf, mc) = (fast.update(&b), cand.update(&b).unwrap());
                assert_metrics_close(&format!("{what}, update {k}"), &mf, &mc, 1e-3);
            }
        }
    }

    /// `(1 - terminated)`: with every transition terminal the target is the (scaled) reward.
    #[test]
    fn a_terminal_transition_does_not_bootstrap() {
        let cand = CandleVSac::new(OD, AD, VSacConfig { reward_scale: 2.0, ..base() }, 2, &Device::Cpu).unwrap();
        let t = |v: &[f32], s: usize| Tensor::from_slice(v, s, &Device::Cpu).unwrap();
        for all in [true, false] {
            let b = batch(16, 9, all);
            let next_obs = Tensor::from_slice(&b.next_obs, (16, OD), &Device::Cpu).unwrap();
            let y = cand.next_q_value(&next_obs, &t(&b.rewards, 16), &t(&b.terminated, 16), None).unwrap().to_vec1::<f32>().unwrap();
            for k in 0..16 {
                assert_eq!(y[k] == 2.0 * b.rewards[k], b.terminated[k] == 1.0, "sample {k}: bootstraps unless terminated");
            }
        }
    }

    /// The oracle checked: autograd's gradients of J_V (over V) and of J_pi
    /// (over the policy, through the fixed critics and the entropy term)
    /// against central finite differences, for SAC v1 and TAC (q = 1.5 and
    /// 3, both forms), on a tiny network.
    #[test]
    fn autograd_matches_finite_differences() {
        let small = VSacConfig { hidden: vec![6], ..base() };
        let dev = Device::Cpu;
        let b = testing::batch(8, 3, 2, 21, false);
        let obs = Tensor::from_slice(&b.obs, (8, 3), &dev).unwrap();
        let mut cfgs = vec![("sac-v1", small.clone())];
        for (what, q, form) in [("tac 1.5 factorised", 1.5, LogQForm::Factorised), ("tac 1.5 joint", 1.5, LogQForm::Joint), ("tac 3 joint", 3.0, LogQForm::Joint)] {
            cfgs.push((what, VSacConfig { entropy: EntropyTerm::Tsallis(TsallisTerm { q, form }), ..small.clone() }));
        }
        for (what, c) in cfgs {
            let cand = CandleVSac::new(3, 2, c, 4, &dev).unwrap();
            let eps = Tensor::from_vec(cand.policy.noise(8, &mut cand.rng.clone()), (8, 2), &dev).unwrap();
            // (J_pi, J_V) at the current parameters, the same noise each time.
            let losses = |m: &CandleVSac| -> (Tensor, Tensor) {
                let (a, log_pi_dims) = crate::candle::policy::sample(&m.pi.forward(&obs).unwrap(), &eps).unwrap();
                let entropy = entropy_term(&m.cfg.entropy, &log_pi_dims).unwrap();
                let s_pi = Tensor::cat(&[&obs, &a], 1).unwrap();
                let q1 = forward_params(&fixed(&m.qf1), &s_pi).unwrap().squeeze(1).unwrap();
                let q2 = forward_params(&fixed(&m.qf2), &s_pi).unwrap().squeeze(1).unwrap();
                (m.actor_loss((&q1, &q2), &entropy).unwrap(), m.value_loss(&obs, (&q1, &q2), &entropy).unwrap())
            };
            let scalar = |t: Tensor| t.to_scalar::<f32>().unwrap() as f64;
            let (actor, value) = losses(&cand);
            let g = value.backward().unwrap();
            assert!(cand.pi.vars().iter().all(|v| g.get(v.as_tensor()).is_none()), "{what}: J_V's target is held fixed");
            let analytic = flat_grads(cand.vf.vars(), &g).unwrap();
            assert_matches_finite_differences(&format!("{what}: J_V"), &cand.vf, &analytic, 1e-2, || scalar(losses(&cand).1));
            let g = actor.backward().unwrap();
            assert!(cand.qf1.vars().iter().all(|v| g.get(v.as_tensor()).is_none()), "{what}: J_pi holds the critics fixed");
            let analytic = flat_grads(cand.pi.vars(), &g).unwrap();
            assert_matches_finite_differences(&format!("{what}: J_pi"), &cand.pi, &analytic, 1e-2, || scalar(losses(&cand).0));
        }
    }

    /// TAC with log-densities near and past exp's f32 range: finite losses
    /// in both engines, and the same. At q = 1.5 the density inside the
    /// term is just below 88.7 (where forming `p = exp(log p)` overflows;
    /// J_V squares the term, ~1e37 there, so this is as far as f32 losses
    /// go at q = 1.5); at q = 1.2 it is well past it (~120-150), where the
    /// old `p^(q-1)` was inf and `expm1((q-1) log p)` is not.
    #[test]
    fn tac_near_the_overflow_point_gives_finite_losses() {
        // (q, form, mean of the policy's Gaussian: sets the log density; the term's density range)
        let cases = [
            (1.5f32, LogQForm::Joint, 20.0f32, 80.0f32..88.7f32),
            (1.5, LogQForm::Factorised, 41.3, 80.0..88.7),
            (1.2, LogQForm::Joint, 36.0, 88.7..177.0),
            (1.2, LogQForm::Factorised, 58.6, 88.7..177.0),
        ];
        for (q, form, mean, range) in cases {
            let what = format!("q {q} {form:?}");
            let mut fast = tac::new(OD, AD, &tac_cfg(q, form, PolicyQ::Q1), 6);
            // The policy's last layer: that mean (tanh saturated) and log std -5, whatever the state.
            let mlp = fast.policy.mlp.clone();
            let (w, bias) = mlp.layer_ranges(mlp.n_layers() - 1);
            fast.pi.params[w].iter_mut().for_each(|x| *x = 0.0);
            let head = &mut fast.pi.params[bias];
            head[..AD].iter_mut().for_each(|x| *x = mean);
            head[AD..].iter_mut().for_each(|x| *x = -5.0);
            let mut cand = CandleVSac::from_fast(&fast, &Device::Cpu).unwrap();
            let b = batch(32, 8, false);
            let (mf, mc) = (fast.update(&b), cand.update(&b).unwrap());
            // The density inside log_q: the joint one, or one dimension's.
            let term_log_p = if form == LogQForm::Joint { mf.log_pi } else { mf.log_pi / AD as f32 };
            assert!(range.contains(&term_log_p), "{what}: the term's mean log density {term_log_p} is not in {range:?}");
            for (name, v) in mc.named().into_iter().chain(mf.named()) {
                assert!(v.is_finite(), "{what}: {name} = {v}");
            }
            assert!(mc.vf_loss > 1e20, "{what}: the term is large ({})", mc.vf_loss);
            assert_metrics_close(&what, &mf, &mc, 1e-3);
        }
    }

    /// A checkpoint's variables move between engines (TAC: q too): the next update is the same, and back.
    #[test]
    fn variables_move_between_engines() {
        let c = tac_cfg(2.0, LogQForm::Joint, PolicyQ::Q1);
        let mut fast = tac::new(OD, AD, &c, 8);
        for k in 0..3 {
            fast.update(&batch(32, 40 + k, false));
        }
        tac::set_q(&mut fast, 1.75);
        let vars = fast.variables();
        let mut cand = CandleVSac::from_fast(&tac::new(OD, AD, &c, 999), &Device::Cpu).unwrap();
        cand.load_variables(&vars).unwrap();
        cand.rng = fast.rng.clone();
        assert_eq!(cand.variables().unwrap(), vars, "candle holds exactly the fast engine's variables");
        let b = batch(32, 77, false);
        let (mf, mc) = (fast.update(&b), cand.update(&b).unwrap());
        assert_eq!(mc.q, 1.75);
        assert_metrics_close("after the move", &mf, &mc, 1e-5);
        let mut back = Agent::new(&Algo::Tac(c), OD, AD, 0);
        back.load_variables(&cand.variables().unwrap()).unwrap();
        assert_eq!(back.variables(), cand.variables().unwrap());
    }

    /// Through the seam: `--engine candle` runs SAC v1 and TAC; a clone is a
    /// deep snapshot; TAC's q schedule moves q on the candle engine too; a
    /// checkpoint of another algorithm is refused and changes nothing.
    #[test]
    fn the_agent_seam_runs_sac_v1_and_tac_on_candle() {
        let sched = TacConfig { schedule: Some(QSchedule::default()), ..tac_cfg(2.0, LogQForm::Factorised, PolicyQ::Q1) };
        for algo in [Algo::SacV1(base()), Algo::Tac(sched)] {
            let mut agent = Agent::with_engine(Engine::Candle, DeviceSpec::Cpu, &algo, OD, AD, 3).unwrap();
            assert_eq!(agent.engine(), Engine::Candle, "{}", algo.name());
            let fast = Agent::new(&algo, OD, AD, 3);
            assert_eq!(agent.variables(), fast.variables(), "{}: both engines start from the same values", algo.name());
            let snapshot = agent.clone();
            let before = snapshot.variables();
            agent.set_progress(0.5);
            let m = agent.update(&batch(16, 1, false)).unwrap();
            assert_eq!(snapshot.variables(), before, "{}: the snapshot did not move", algo.name());
            assert_ne!(agent.variables(), before, "{}: the learner did", algo.name());
            if matches!(algo, Algo::Tac(_)) {
                assert!((m.q - 1.5).abs() < 1e-6, "q half-way through the schedule: {}", m.q);
            }
            let other = Agent::new(&Algo::Sac(crate::fast::sac_v2::SacV2Config { hidden: vec![16, 16], ..Default::default() }), OD, AD, 3);
            let now = agent.variables();
            assert!(agent.load_variables(&other.variables()).is_err(), "{}: SAC v2 variables refused", algo.name());
            assert_eq!(agent.variables(), now, "{}: a refused load changes nothing", algo.name());
        }
    }
}

#[cfg(test)]
mod long_run {
    use crate::agent::{Agent, Algo};
    use crate::candle::{DeviceSpec, Engine};

    /// Many updates keep no graph from one update to the next: the learner
    /// (SAC v2, SAC v1, TAC) is dropped after 3000 updates on a thread with
    /// a 256 KiB stack. Before Adam's moments were detached, each update
    /// added a link to a chain of tensors whose recursive drop overflowed
    /// the stack (and the chain leaked ~4 KB per update).
    #[test]
    fn three_thousand_updates_leave_no_chain_of_graphs() {
        let algos = [
            Algo::Sac(crate::fast::sac_v2::SacV2Config { hidden: vec![8], ..Default::default() }),
            Algo::SacV1(crate::fast::sac_v1::VSacConfig { hidden: vec![8], ..Default::default() }),
            Algo::Tac(crate::tac::TacConfig { base: crate::fast::sac_v1::VSacConfig { hidden: vec![8], ..Default::default() }, ..Default::default() }),
        ];
        for algo in algos {
            let name = algo.name();
            let t = std::thread::Builder::new()
                .stack_size(256 << 10)
                .spawn(move || {
                    let mut agent = Agent::with_engine(Engine::Candle, DeviceSpec::Cpu, &algo, 3, 1, 1).unwrap();
                    let b = crate::candle::testing::batch(8, 3, 1, 5, false);
                    for _ in 0..3000 {
                        agent.update(&b).unwrap();
                    }
                    drop(agent);
                })
                .unwrap();
            assert!(t.join().is_ok(), "{name}: the learner drops on a small stack after 3000 updates");
        }
    }
}
