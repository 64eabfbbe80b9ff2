//! Soft Actor-Critic v1 (Haarnoja et al. 2018, arXiv:1801.01290; seed 000
//! Algorithm 1, seed 001): a state-value network V with a Polyak-averaged
//! target, twin Q networks, a tanh-Gaussian policy and a fixed temperature.
//!
//! TAC ([`crate::tac`]) is this same five-network actor-critic with the
//! Shannon term `log pi` replaced by a Tsallis term `log_q pi`; the shared
//! update lives here, parameterised by [`EntropyTerm`] ([`crate::entropy`]).
use crate::engine::{rng, LearnerRng, Metrics};
use crate::fast::common::{concat_rows, critic_input_grad, twin_critic_regression, half_mse, mean, put_net, take_net, CriticScratch, Net};
use crate::nn::{Cache, Mlp, Threads};
use crate::nn::policy::{GaussianPolicy, Sample};
use crate::nn::bf16::Matmul;
use crate::engine::{CandleError, Learner};
use crate::replay::Batch;
use crate::variables::{take_scalar, take_tensor, StateError, Variable, Variables};
pub use crate::entropy::EntropyTerm;

/// Which critic the policy loss uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum PolicyQ {
    /// `min(Q1, Q2)` (SAC v1 as in the spec).
    Min,
    /// `Q1` alone (TAC's reference implementation).
    Q1,
}

/// Hyperparameters of the V-network actor-critic (SAC v1 defaults).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VSacConfig {
    /// Discount factor gamma.
    pub gamma: f32,
    /// Polyak coefficient tau of the target V network (per update).
    pub tau: f32,
    /// Adam learning rate of the policy.
    pub policy_lr: f32,
    /// Adam learning rate of the Q networks.
    pub q_lr: f32,
    /// Adam learning rate of the V network.
    pub v_lr: f32,
    /// The fixed temperature alpha.
    pub alpha: f32,
    /// Multiplies rewards in the Q target (the v1 paper's reward scale; 1 = none).
    pub reward_scale: f32,
    /// Which critic the policy loss uses.
    pub policy_q: PolicyQ,
    /// Shannon (SAC v1) or Tsallis (TAC).
    pub entropy: EntropyTerm,
    /// Hidden layer widths of every network.
    pub hidden: Vec<usize>,
}

impl Default for VSacConfig {
    fn default() -> Self {
        VSacConfig {
            gamma: 0.99,
            tau: 0.005,
            policy_lr: 3e-4,
            q_lr: 3e-4,
            v_lr: 3e-4,
            alpha: 0.2,
            reward_scale: 1.0,
            policy_q: PolicyQ::Min,
            entropy: EntropyTerm::Shannon,
            hidden: vec![256, 256],
        }
    }
}

/// The learner's variables: pi, Q1, Q2, V and target V.
#[derive(Debug, Clone)]
pub struct VSac {
    pub cfg: VSacConfig,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub policy: GaussianPolicy,
    pub critic: Mlp,
    pub value: Mlp,
    pub pi: Net,
    pub qf1: Net,
    pub qf2: Net,
    pub vf: Net,
    pub vf_target: Vec<f32>,
    pub rng: LearnerRng,
    pub threads: Threads,
    scratch: Scratch,
}

#[derive(Debug, Clone, Default)]
struct Scratch {
    sa: Vec<f32>,
    s_pi: Vec<f32>,
    sample: Sample,
    q1: CriticScratch,
    q2: CriticScratch,
    cv: Cache,
    term: Vec<f32>,
    d_dims: Vec<f32>,
    grad: Vec<f32>,
}

impl VSac {
    /// Fresh networks for `obs_dim -> act_dim`, initialised from `seed`.
    pub fn new(obs_dim: usize, act_dim: usize, cfg: VSacConfig, seed: u64) -> VSac {
        let mut r = rng(seed);
        let policy = GaussianPolicy::new(obs_dim, act_dim, &cfg.hidden);
        let mlp = |input: usize| {
            let mut sizes = vec![input];
            sizes.extend_from_slice(&cfg.hidden);
            sizes.push(1);
            Mlp::new(&sizes)
        };
        let (critic, value) = (mlp(obs_dim + act_dim), mlp(obs_dim));
        let pi = Net::new(&policy.mlp, cfg.policy_lr, &mut r);
        let qf1 = Net::new(&critic, cfg.q_lr, &mut r);
        let qf2 = Net::new(&critic, cfg.q_lr, &mut r);
        let vf = Net::new(&value, cfg.v_lr, &mut r);
        let vf_target = vf.params.clone();
        VSac {
            obs_dim,
            act_dim,
            policy,
            critic,
            value,
            pi,
            qf1,
            qf2,
            vf,
            vf_target,
            rng: r,
            threads: Threads::One,
            cfg,
            scratch: Scratch::default(),
        }
    }

    /// J_V (1801.01290 eq. 5; seed 000 Algorithm 1):
    /// `J_V(psi) = E_s[1/2 (V_psi(s) - (min_i Q_i(s, a) - alpha H(a|s)))^2]`, `a ~ pi(.|s)`,
    /// where `H` is `log pi` (SAC) or `log_q pi` (TAC). Uses `q_pi` = (Q1, Q2)(s, a).
    fn value_loss(&mut self, b: &Batch, q_pi: (&[f32], &[f32])) -> f32 {
        let (n, th) = (b.size, self.threads);
        let alpha = self.cfg.alpha;
        let s = &mut self.scratch;
        let v_target: Vec<f32> = (0..n).map(|k| q_pi.0[k].min(q_pi.1[k]) - alpha * s.term[k]).collect();
        self.value.forward(&self.vf.params, &b.obs, n, &mut s.cv, th);
        let loss = half_mse(s.cv.output(), &v_target, &mut s.grad);
        self.vf.zero_grad();
        self.value.backward(&self.vf.params, &mut s.cv, &s.grad, Some(&mut self.vf.grads), None, th);
        loss
    }

    /// The Q target (1801.01290 eq. 8): `y = reward_scale * r + gamma (1 - terminated) Vbar(s')`.
    /// A time-limit truncation is not `terminated`: it bootstraps. n-step
    /// rows discount by their own `gamma^m` (`Batch::discount`).
    pub fn next_q_value(&mut self, b: &Batch) -> Vec<f32> {
        let (n, th) = (b.size, self.threads);
        let s = &mut self.scratch;
        self.value.forward(&self.vf_target, &b.next_obs, n, &mut s.cv, th);
        (0..n)
            .map(|k| {
                let gamma = if b.discount.is_empty() { self.cfg.gamma } else { b.discount[k] };
                self.cfg.reward_scale * b.rewards[k] + (1.0 - b.terminated[k]) * gamma * s.cv.output()[k]
            })
            .collect()
    }

    /// J_Q (1801.01290 eq. 7): `J_Q(theta_i) = E[1/2 (Q_i(s, a) - y)^2]`, `y` = [`VSac::next_q_value`].
    fn critic_loss(&mut self, b: &Batch) -> (f32, f32, f32, f32) {
        let next_q_value = self.next_q_value(b);
        let s = &mut self.scratch;
        let dims = (self.obs_dim, self.act_dim);
        twin_critic_regression(&self.critic, (&mut self.qf1, &mut self.qf2), b, dims, &next_q_value, &mut s.sa, (&mut s.q1, &mut s.q2), self.threads)
    }

    /// J_pi (1801.01290 eq. 12; TAC: seed 000 "Tsallis Actor Critic"):
    /// `J_pi(phi) = E_s,eps[alpha H(f(eps; s)|s) - Q(s, f(eps; s))]` with `Q` = min(Q1, Q2) or Q1.
    /// Needs the critics' forward caches on (s, a) in `scratch.q1`, `scratch.q2`.
    fn actor_loss(&mut self, n: usize) -> f32 {
        let (od, ad, th) = (self.obs_dim, self.act_dim, self.threads);
        let alpha = self.cfg.alpha;
        let s = &mut self.scratch;
        let mut loss = 0.0f32;
        s.q1.grad.clear();
        s.q2.grad.clear();
        for k in 0..n {
            let (q1, q2) = (s.q1.cache.output()[k], s.q2.cache.output()[k]);
            let (q, first) = match self.cfg.policy_q {
                PolicyQ::Min => (q1.min(q2), q1 <= q2),
                PolicyQ::Q1 => (q1, true),
            };
            loss += alpha * s.term[k] - q;
            s.q1.grad.push(if first { -1.0 / n as f32 } else { 0.0 });
            s.q2.grad.push(if first { 0.0 } else { -1.0 / n as f32 });
        }
        let critic = &self.critic;
        let (p1, p2) = (&self.qf1.params, &self.qf2.params);
        let (s1, s2) = (&mut s.q1, &mut s.q2);
        th.join(|| critic_input_grad(critic, p1, s1, th), || critic_input_grad(critic, p2, s2, th));
        let (d1, d2) = (&s.q1.d_input, &s.q2.d_input);
        let d_a: Vec<f32> = (0..n)
            .flat_map(|k| (0..ad).map(move |i| k * (od + ad) + od + i))
            .map(|j| d1[j] + d2[j])
            .collect();
        let d_log_pi: Vec<f32> = s.d_dims.iter().map(|d| alpha * d / n as f32).collect();
        self.pi.zero_grad();
        self.policy.backward(&self.pi.params, &mut s.sample, &d_a, &d_log_pi, &mut self.pi.grads, th);
        loss / n as f32
    }

    /// One step of Algorithm 1: every gradient from the pre-update parameters
    /// and one fresh action sample, then all Adam steps, then the Polyak update of Vbar.
    pub fn update(&mut self, b: &Batch) -> Metrics {
        let (od, ad, n, th) = (self.obs_dim, self.act_dim, b.size, self.threads);
        {
            let s = &mut self.scratch;
            let eps = self.policy.noise(n, &mut self.rng);
            self.policy.sample(&self.pi.params, &b.obs, n, &eps, &mut s.sample, th);
            self.cfg.entropy.eval(&s.sample, ad, &mut s.term, &mut s.d_dims);
            concat_rows(&b.obs, od, &s.sample.a, ad, &mut s.s_pi);
        }
        // Q1, Q2 at (s, a ~ pi): used by J_V and J_pi.
        let (q1_pi, q2_pi) = {
            let s = &mut self.scratch;
            let critic = &self.critic;
            let (p1, p2, s_pi) = (&self.qf1.params, &self.qf2.params, &s.s_pi);
            let (c1, c2) = (&mut s.q1.cache, &mut s.q2.cache);
            th.join(|| critic.forward(p1, s_pi, n, c1, th), || critic.forward(p2, s_pi, n, c2, th));
            (s.q1.cache.output().to_vec(), s.q2.cache.output().to_vec())
        };
        let actor_loss = self.actor_loss(n);
        let vf_loss = self.value_loss(b, (&q1_pi, &q2_pi));
        let (qf1_loss, qf2_loss, qf1_values, qf2_values) = self.critic_loss(b);
        self.vf.step();
        self.qf1.step();
        self.qf2.step();
        self.pi.step();
        crate::nn::polyak(&mut self.vf_target, &self.vf.params, self.cfg.tau);
        let q = self.cfg.entropy.q();
        Metrics {
            qf1_loss,
            qf2_loss,
            qf1_values,
            qf2_values,
            vf_loss,
            actor_loss,
            alpha: self.cfg.alpha,
            log_pi: mean(&self.scratch.sample.log_pi),
            q,
            ..Default::default()
        }
    }
}

/// SAC v1's (and TAC's) variables by name (see [`crate::variables`]): what a
/// checkpoint holds and what the candle engine is built from.
impl VSac {
    /// Every variable: pi, Q1, Q2, V with their Adam state, the target V, and TAC's `q`.
    pub fn variables(&self) -> Variables {
        let mut v = Variables::new();
        put_net(&mut v, "pi", &self.pi);
        put_net(&mut v, "qf1", &self.qf1);
        put_net(&mut v, "qf2", &self.qf2);
        put_net(&mut v, "vf", &self.vf);
        v.insert("vf_target".into(), Variable::Tensor(self.vf_target.clone()));
        if let crate::entropy::EntropyTerm::Tsallis(t) = &self.cfg.entropy {
            v.insert("q".into(), Variable::Scalar(t.q as f64));
        }
        v
    }

    /// Restores what [`VSac::variables`] gave; names and sizes are checked on a copy first, so an error changes nothing.
    pub fn load_variables(&mut self, vars: &Variables) -> Result<(), StateError> {
        let mut next = self.clone();
        take_net(vars, "pi", &mut next.pi)?;
        take_net(vars, "qf1", &mut next.qf1)?;
        take_net(vars, "qf2", &mut next.qf2)?;
        take_net(vars, "vf", &mut next.vf)?;
        take_tensor(vars, "vf_target", &mut next.vf_target)?;
        if let crate::entropy::EntropyTerm::Tsallis(t) = &mut next.cfg.entropy {
            t.q = take_scalar(vars, "q")? as f32;
        }
        *self = next;
        Ok(())
    }
}

impl Learner for VSac {
    fn step(&mut self, batch: &Batch) -> Result<Metrics, CandleError> {
        Ok(self.update(batch))
    }
    fn set_matmul(&mut self, m: Matmul) {
        self.policy.mlp.matmul = m;
        self.critic.matmul = m;
        self.value.matmul = m;
    }
    crate::engine::fast_learner_items!();
}
