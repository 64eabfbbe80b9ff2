//! Soft Actor-Critic v2 (Haarnoja et al. 2018, arXiv:1812.05905; seed 004):
//! twin Q networks with Polyak-averaged targets, a tanh-Gaussian policy and
//! a learned temperature with target entropy `-act_dim`.
use crate::engine::{rng, LearnerRng, Metrics};
use crate::fast::common::{concat_rows, critic_input_grad, twin_critic_regression, mean, put_net, take_net, CriticScratch, Net};
use crate::nn::{Adam, Mlp, Threads};
use crate::nn::policy::{GaussianPolicy, Sample};
use crate::nn::bf16::Matmul;
use crate::engine::{CandleError, Learner};
use crate::replay::Batch;
use crate::variables::{take_scalar, take_tensor, StateError, Variable, Variables};

/// SAC v2 hyperparameters (defaults: algorithms.md "Shared pieces").
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SacV2Config {
    /// Discount factor gamma.
    pub gamma: f32,
    /// Polyak coefficient tau of the target critics (per update).
    pub tau: f32,
    /// Adam learning rate of the policy.
    pub policy_lr: f32,
    /// Adam learning rate of the critics.
    pub q_lr: f32,
    /// Adam learning rate of log alpha.
    pub alpha_lr: f32,
    /// Initial temperature alpha.
    pub alpha_init: f32,
    /// Learn alpha (true) or keep it at `alpha_init`.
    pub autotune: bool,
    /// Target entropy H-bar; `None` means `-act_dim`.
    pub target_entropy: Option<f32>,
    /// Hidden layer widths of every network.
    pub hidden: Vec<usize>,
    /// Delayed policy updates (TD3's, CleanRL's `policy_frequency`): the
    /// policy and the temperature step only on every this-many-th update,
    /// then this many times (each with fresh noise, against the just
    /// updated critics), so they take as many steps in all. 1: every update.
    #[serde(default = "every_update")]
    pub policy_frequency: u32,
}

/// `policy_frequency`'s default, also for configurations recorded before it existed.
fn every_update() -> u32 {
    1
}

impl Default for SacV2Config {
    fn default() -> Self {
        SacV2Config {
            gamma: 0.99,
            tau: 0.005,
            policy_lr: 3e-4,
            q_lr: 3e-4,
            alpha_lr: 3e-4,
            alpha_init: 1.0,
            autotune: true,
            target_entropy: None,
            hidden: vec![256, 256],
            policy_frequency: 1,
        }
    }
}

/// The SAC v2 learner's variables.
#[derive(Debug, Clone)]
pub struct SacV2 {
    pub cfg: SacV2Config,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub policy: GaussianPolicy,
    pub critic: Mlp,
    pub pi: Net,
    pub qf1: Net,
    pub qf2: Net,
    pub qf1_target: Vec<f32>,
    pub qf2_target: Vec<f32>,
    pub log_alpha: f32,
    pub alpha_adam: Adam,
    pub rng: LearnerRng,
    pub threads: Threads,
    /// The last policy step's (actor_loss, log_pi, alpha_loss): what an update
    /// without one reports under `policy_frequency` > 1.
    pub(crate) last_policy: (f32, f32, f32),
    scratch: Scratch,
}

#[derive(Debug, Clone, Default)]
struct Scratch {
    sa: Vec<f32>,
    next_sa: Vec<f32>,
    /// `a' ~ pi(.|s')` for the target; `sample`: `f(eps; s)` for J_pi.
    next_sample: Sample,
    sample: Sample,
    q1: CriticScratch,
    q2: CriticScratch,
}

impl SacV2 {
    /// Fresh networks for `obs_dim -> act_dim`, initialised from `seed`.
    pub fn new(obs_dim: usize, act_dim: usize, cfg: SacV2Config, seed: u64) -> SacV2 {
        let mut r = rng(seed);
        let policy = GaussianPolicy::new(obs_dim, act_dim, &cfg.hidden);
        let mut sizes = vec![obs_dim + act_dim];
        sizes.extend_from_slice(&cfg.hidden);
        sizes.push(1);
        let critic = Mlp::new(&sizes);
        let pi = Net::new(&policy.mlp, cfg.policy_lr, &mut r);
        let qf1 = Net::new(&critic, cfg.q_lr, &mut r);
        let qf2 = Net::new(&critic, cfg.q_lr, &mut r);
        let (qf1_target, qf2_target) = (qf1.params.clone(), qf2.params.clone());
        SacV2 {
            obs_dim,
            act_dim,
            policy,
            critic,
            pi,
            qf1,
            qf2,
            qf1_target,
            qf2_target,
            log_alpha: cfg.alpha_init.ln(),
            alpha_adam: Adam::new(1, cfg.alpha_lr),
            rng: r,
            threads: Threads::One,
            cfg,
            last_policy: (0.0, 0.0, 0.0),
            scratch: Scratch::default(),
        }
    }

    /// The current temperature.
    pub fn alpha(&self) -> f32 {
        self.log_alpha.exp()
    }

    fn target_entropy(&self) -> f32 {
        self.cfg.target_entropy.unwrap_or(-(self.act_dim as f32))
    }

    /// The soft Q target (seed 004; 1812.05905 eq. 3 and 5):
    /// `y = r + gamma (1 - terminated) [min_j Qbar_j(s', a') - alpha log pi(a'|s')]`, `a' ~ pi(.|s')`.
    /// A time-limit truncation is not `terminated`: it bootstraps. With
    /// n-step returns ([`crate::nstep`]) `r` is the window's discounted sum,
    /// `s'` the state m steps on, and `gamma` the row's `gamma^m` (`Batch::discount`).
    pub fn next_q_value(&mut self, b: &Batch, alpha: f32) -> Vec<f32> {
        let eps = self.policy.noise(b.size, &mut self.rng);
        self.policy.sample(&self.pi.params, &b.next_obs, b.size, &eps, &mut self.scratch.next_sample, self.threads);
        self.next_q_value_of_sample(b, alpha)
    }

    /// [`SacV2::next_q_value`] for the `a' ~ pi(.|s')` already in the scratch.
    fn next_q_value_of_sample(&mut self, b: &Batch, alpha: f32) -> Vec<f32> {
        let (od, ad, n, th) = (self.obs_dim, self.act_dim, b.size, self.threads);
        let s = &mut self.scratch;
        concat_rows(&b.next_obs, od, &s.next_sample.a, ad, &mut s.next_sa);
        let critic = &self.critic;
        let (t1, t2) = (&self.qf1_target, &self.qf2_target);
        let (next_sa, c1, c2) = (&s.next_sa, &mut s.q1.cache, &mut s.q2.cache);
        th.join(|| critic.forward(t1, next_sa, n, c1, th), || critic.forward(t2, next_sa, n, c2, th));
        (0..n)
            .map(|k| {
                let min_qf_next_target = s.q1.cache.output()[k].min(s.q2.cache.output()[k]) - alpha * s.next_sample.log_pi[k];
                let gamma = if b.discount.is_empty() { self.cfg.gamma } else { b.discount[k] };
                b.rewards[k] + (1.0 - b.terminated[k]) * gamma * min_qf_next_target
            })
            .collect()
    }

    /// J_Q (seed 004; 1812.05905 eq. 5): for each critic
    /// `J_Q(phi_i) = E[1/2 (Q_i(s, a) - y)^2]`, `y` = [`SacV2::next_q_value`].
    /// Accumulates the critics' gradients; returns (qf1_loss, qf2_loss, mean Q1, mean Q2).
    /// (`a' ~ pi(.|s')` is in the scratch.)
    fn critic_loss(&mut self, b: &Batch, alpha: f32) -> (f32, f32, f32, f32) {
        let next_q_value = self.next_q_value_of_sample(b, alpha);
        let s = &mut self.scratch;
        let dims = (self.obs_dim, self.act_dim);
        twin_critic_regression(&self.critic, (&mut self.qf1, &mut self.qf2), b, dims, &next_q_value, &mut s.sa, (&mut s.q1, &mut s.q2), self.threads)
    }

    /// J_pi (1812.05905 eq. 7): `J_pi(phi) = E_s,eps[alpha log pi(f(eps; s)|s) - min_i Q_i(s, f(eps; s))]`,
    /// through the (just updated) critics' input gradients only. Returns (loss, mean log pi).
    /// (`f(eps; s)` is in the scratch: the policy has not changed since it was drawn.)
    fn actor_loss(&mut self, b: &Batch, alpha: f32) -> (f32, f32) {
        let (od, ad, n, th) = (self.obs_dim, self.act_dim, b.size, self.threads);
        let s = &mut self.scratch;
        concat_rows(&b.obs, od, &s.sample.a, ad, &mut s.sa);
        let critic = &self.critic;
        let (p1, p2, sa) = (&self.qf1.params, &self.qf2.params, &s.sa);
        let (c1, c2) = (&mut s.q1.cache, &mut s.q2.cache);
        th.join(|| critic.forward(p1, sa, n, c1, th), || critic.forward(p2, sa, n, c2, th));
        // d(-min Q)/dQ_k = -1/n for the smaller critic of each sample, 0 for the other.
        let mut loss = 0.0f32;
        s.q1.grad.clear();
        s.q2.grad.clear();
        for k in 0..n {
            let (q1, q2) = (s.q1.cache.output()[k], s.q2.cache.output()[k]);
            loss += alpha * s.sample.log_pi[k] - q1.min(q2);
            let first = q1 <= q2;
            s.q1.grad.push(if first { -1.0 / n as f32 } else { 0.0 });
            s.q2.grad.push(if first { 0.0 } else { -1.0 / n as f32 });
        }
        let (s1, s2) = (&mut s.q1, &mut s.q2);
        th.join(|| critic_input_grad(critic, p1, s1, th), || critic_input_grad(critic, p2, s2, th));
        // dL/da: the action columns of the critics' input gradients.
        let (d1, d2) = (&s.q1.d_input, &s.q2.d_input);
        let d_a: Vec<f32> = (0..n)
            .flat_map(|k| (0..ad).map(move |i| k * (od + ad) + od + i))
            .map(|j| d1[j] + d2[j])
            .collect();
        let d_log_pi = vec![alpha / n as f32; n * ad];
        self.pi.zero_grad();
        self.policy.backward(&self.pi.params, &mut s.sample, &d_a, &d_log_pi, &mut self.pi.grads, th);
        (loss / n as f32, mean(&s.sample.log_pi))
    }

    /// J(alpha) (1812.05905 eq. 18): `J(alpha) = E[-alpha (log pi(a|s) + H-bar)]`,
    /// optimised over log alpha with the actor step's log pi (held fixed).
    fn alpha_loss(&mut self, mean_log_pi: f32) -> f32 {
        let alpha = self.alpha();
        let h = mean_log_pi + self.target_entropy();
        let loss = -alpha * h;
        // d/d(log alpha) of -exp(log alpha) * h
        let grad = [-alpha * h];
        let mut p = [self.log_alpha];
        self.alpha_adam.step(&mut p, &grad);
        self.log_alpha = p[0];
        loss
    }

    /// Whether the update about to run steps the policy: every
    /// `policy_frequency`-th one (counted by the critics' Adam steps, a
    /// variable: a resumed run keeps the phase).
    pub fn policy_update_due(&self) -> bool {
        (self.qf1.adam.t + 1) % u64::from(self.cfg.policy_frequency.max(1)) == 0
    }

    /// One gradient step on every loss, then the Polyak target update.
    ///
    /// Both policy samples (`a' ~ pi(.|s')` for the target, `f(eps; s)` for
    /// J_pi) depend on the policy before its step only, so they are drawn
    /// first (the noise in that order) and computed side by side under
    /// [`Threads::TwinCritics`], as are the critics' Adam steps and, with the
    /// policy's step, the Polyak averages: the same arithmetic as one thread.
    /// Under `policy_frequency` k > 1 an update steps the policy (and alpha)
    /// only when [`SacV2::policy_update_due`], then k times: its first step
    /// as above, the others each with fresh noise and the temperature just learned.
    pub fn update(&mut self, b: &Batch) -> Metrics {
        let alpha = self.alpha();
        let (n, th) = (b.size, self.threads);
        let policy_update = self.policy_update_due();
        let eps_next = self.policy.noise(n, &mut self.rng);
        let (policy, pi) = (&self.policy, &self.pi.params);
        let (next_sample, sample) = (&mut self.scratch.next_sample, &mut self.scratch.sample);
        if policy_update {
            let eps = policy.noise(n, &mut self.rng);
            th.join(|| policy.sample(pi, &b.next_obs, n, &eps_next, next_sample, th), || policy.sample(pi, &b.obs, n, &eps, sample, th));
        } else {
            policy.sample(pi, &b.next_obs, n, &eps_next, next_sample, th);
        }
        let (qf1_loss, qf2_loss, qf1_values, qf2_values) = self.critic_loss(b, alpha);
        let (qf1, qf2) = (&mut self.qf1, &mut self.qf2);
        th.join(|| qf1.step(), || qf2.step());
        let tau = self.cfg.tau;
        if !policy_update {
            polyak_twins((&mut self.qf1_target, &mut self.qf2_target), (&self.qf1.params, &self.qf2.params), tau);
            let (actor_loss, log_pi, alpha_loss) = self.last_policy;
            return Metrics { qf1_loss, qf2_loss, qf1_values, qf2_values, actor_loss, alpha, alpha_loss, log_pi, ..Default::default() };
        }
        let (actor_loss, log_pi) = self.actor_loss(b, alpha);
        let (pi, targets, online) = (&mut self.pi, (&mut self.qf1_target, &mut self.qf2_target), (&self.qf1.params, &self.qf2.params));
        th.join(|| pi.step(), || polyak_twins(targets, online, tau));
        let alpha_loss = if self.cfg.autotune { self.alpha_loss(log_pi) } else { 0.0 };
        self.last_policy = (actor_loss, log_pi, alpha_loss);
        for _ in 1..self.cfg.policy_frequency.max(1) {
            self.delayed_policy_step(b);
        }
        let (actor_loss, log_pi, alpha_loss) = self.last_policy;
        Metrics { qf1_loss, qf2_loss, qf1_values, qf2_values, actor_loss, alpha, alpha_loss, log_pi, ..Default::default() }
    }

    /// One more J_pi and J(alpha) step on batch `b` (`policy_frequency` > 1):
    /// fresh `f(eps; s)` from the policy as it now is, the temperature as just learned.
    fn delayed_policy_step(&mut self, b: &Batch) {
        let (n, th, alpha) = (b.size, self.threads, self.alpha());
        let eps = self.policy.noise(n, &mut self.rng);
        self.policy.sample(&self.pi.params, &b.obs, n, &eps, &mut self.scratch.sample, th);
        let (actor_loss, log_pi) = self.actor_loss(b, alpha);
        self.pi.step();
        let alpha_loss = if self.cfg.autotune { self.alpha_loss(log_pi) } else { 0.0 };
        self.last_policy = (actor_loss, log_pi, alpha_loss);
    }
}

/// Polyak averaging of both target critics toward the online ones.
fn polyak_twins(targets: (&mut Vec<f32>, &mut Vec<f32>), online: (&Vec<f32>, &Vec<f32>), tau: f32) {
    crate::nn::polyak(targets.0, online.0, tau);
    crate::nn::polyak(targets.1, online.1, tau);
}

/// SAC v2's variables by name (see [`crate::variables`]): what a checkpoint
/// holds and what the candle engine is built from.
impl SacV2 {
    /// Every variable: pi, Q1, Q2 with their Adam state, the two targets, `log_alpha` with its Adam state.
    pub fn variables(&self) -> Variables {
        let mut v = Variables::new();
        put_net(&mut v, "pi", &self.pi);
        put_net(&mut v, "qf1", &self.qf1);
        put_net(&mut v, "qf2", &self.qf2);
        v.insert("qf1_target".into(), Variable::Tensor(self.qf1_target.clone()));
        v.insert("qf2_target".into(), Variable::Tensor(self.qf2_target.clone()));
        v.insert("log_alpha".into(), Variable::Scalar(self.log_alpha as f64));
        v.insert("log_alpha.adam.m".into(), Variable::Scalar(self.alpha_adam.m[0] as f64));
        v.insert("log_alpha.adam.v".into(), Variable::Scalar(self.alpha_adam.v[0] as f64));
        v.insert("log_alpha.adam.t".into(), Variable::Scalar(self.alpha_adam.t as f64));
        v
    }

    /// Restores what [`SacV2::variables`] gave; names and sizes are checked on a copy first, so an error changes nothing.
    pub fn load_variables(&mut self, vars: &Variables) -> Result<(), StateError> {
        let mut next = self.clone();
        take_net(vars, "pi", &mut next.pi)?;
        take_net(vars, "qf1", &mut next.qf1)?;
        take_net(vars, "qf2", &mut next.qf2)?;
        take_tensor(vars, "qf1_target", &mut next.qf1_target)?;
        take_tensor(vars, "qf2_target", &mut next.qf2_target)?;
        next.log_alpha = take_scalar(vars, "log_alpha")? as f32;
        next.alpha_adam.m[0] = take_scalar(vars, "log_alpha.adam.m")? as f32;
        next.alpha_adam.v[0] = take_scalar(vars, "log_alpha.adam.v")? as f32;
        next.alpha_adam.t = take_scalar(vars, "log_alpha.adam.t")? as u64;
        *self = next;
        Ok(())
    }
}

impl Learner for SacV2 {
    fn step(&mut self, batch: &Batch) -> Result<Metrics, CandleError> {
        Ok(self.update(batch))
    }
    fn set_matmul(&mut self, m: Matmul) {
        self.policy.mlp.matmul = m;
        self.critic.matmul = m;
    }
    crate::engine::fast_learner_items!();
}
