//! Tsallis Actor-Critic (Lee et al., RSS 2020; seed 000 "Tsallis Actor
//! Critic"): SAC v1's five networks ([`crate::fast::sac_v1::VSac`]) with the
//! Shannon term `log pi` replaced by `log_q pi`, entropic index `q`, a
//! constant alpha, and optionally a linear schedule of `q`.
//!
//! The term itself (both `log_q` forms, floor and cap) is in
//! [`crate::entropy`], below both algorithms.
pub use crate::entropy::{LogQForm, TsallisTerm, DENSITY_CAP, DENSITY_FLOOR};
use crate::entropy::EntropyTerm;
use crate::nn::bf16::Matmul;
use crate::engine::{LearnerRng, Metrics};
use crate::engine::{CandleError, Engine, Learner};
use crate::nn::Threads;
use crate::nn::policy::GaussianPolicy;
use crate::replay::Batch;
use crate::fast::sac_v1::{PolicyQ, VSac, VSacConfig};
use crate::variables::{StateError, Variables};

/// The linear schedule of "TAC2": q ramps from 1 to the target between
/// `start` and `end` (fractions of training).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QSchedule {
    pub start: f32,
    pub end: f32,
}

impl Default for QSchedule {
    fn default() -> Self {
        QSchedule { start: 0.1, end: 0.9 }
    }
}

impl QSchedule {
    /// q at `progress` in [0, 1] of training, for target `q_target`.
    pub fn q_at(&self, q_target: f32, progress: f32) -> f32 {
        let t = ((progress - self.start) / (self.end - self.start)).clamp(0.0, 1.0);
        1.0 + (q_target - 1.0) * t
    }
}

/// TAC hyperparameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TacConfig {
    /// The entropic index q (the target of the schedule, if any).
    pub q: f32,
    pub form: LogQForm,
    /// The linear q schedule, if any.
    pub schedule: Option<QSchedule>,
    /// The shared V-network actor-critic settings (alpha 0.2; Q1 in the policy loss).
    pub base: VSacConfig,
}

impl Default for TacConfig {
    fn default() -> Self {
        TacConfig {
            q: 1.5,
            form: LogQForm::Factorised,
            schedule: None,
            base: VSacConfig { policy_q: PolicyQ::Q1, ..VSacConfig::default() },
        }
    }
}

/// Builds the TAC learner.
pub fn new(obs_dim: usize, act_dim: usize, cfg: &TacConfig, seed: u64) -> VSac {
    let q0 = if cfg.schedule.is_some() { 1.0 } else { cfg.q };
    let base = VSacConfig { entropy: EntropyTerm::Tsallis(TsallisTerm { q: q0, form: cfg.form }), ..cfg.base.clone() };
    VSac::new(obs_dim, act_dim, base, seed)
}

/// Sets the entropic index of a TAC learner (for the schedule).
pub fn set_q(learner: &mut VSac, q: f32) {
    if let EntropyTerm::Tsallis(t) = &mut learner.cfg.entropy {
        t.q = q;
    }
}

/// A SAC v1 learner with the Tsallis entropy term, on either engine: what
/// [`Tac`] drives.
pub trait TsallisLearner: Learner + Sized + 'static {
    /// Sets the entropic index q of its entropy term.
    fn set_q(&mut self, q: f32);
    /// A deep copy (the candle engine's `Var`s share storage).
    fn duplicate(&self) -> Self;
}

impl TsallisLearner for VSac {
    fn set_q(&mut self, q: f32) {
        set_q(self, q)
    }
    fn duplicate(&self) -> VSac {
        self.clone()
    }
}

/// The TAC learner: SAC v1's networks and update with the Tsallis entropy
/// term (`inner`, [`VSac`] or the candle engine's `CandleVSac`), its
/// entropic index following the schedule (if any) over training.
#[derive(Debug)]
pub struct Tac<L> {
    pub inner: L,
    pub cfg: TacConfig,
}

impl Tac<VSac> {
    /// On the fast engine.
    pub fn new(obs_dim: usize, act_dim: usize, cfg: &TacConfig, seed: u64) -> Tac<VSac> {
        Tac { inner: new(obs_dim, act_dim, cfg, seed), cfg: cfg.clone() }
    }
}

impl<L: TsallisLearner> Learner for Tac<L> {
    fn engine(&self) -> Engine {
        self.inner.engine()
    }
    fn step(&mut self, batch: &Batch) -> Result<Metrics, CandleError> {
        self.inner.step(batch)
    }
    fn variables(&self) -> Variables {
        Learner::variables(&self.inner)
    }
    fn load_variables(&mut self, vars: &Variables) -> Result<(), StateError> {
        Learner::load_variables(&mut self.inner, vars)
    }
    fn policy(&self) -> Result<(&GaussianPolicy, std::borrow::Cow<'_, [f32]>), CandleError> {
        Learner::policy(&self.inner)
    }
    fn policy_arch(&self) -> &GaussianPolicy {
        self.inner.policy_arch()
    }
    fn rng(&self) -> &LearnerRng {
        self.inner.rng()
    }
    fn rng_mut(&mut self) -> &mut LearnerRng {
        self.inner.rng_mut()
    }
    fn set_progress(&mut self, progress: f32) {
        if let Some(s) = self.cfg.schedule {
            self.inner.set_q(s.q_at(self.cfg.q, progress));
        }
    }
    fn set_threads(&mut self, threads: Threads) {
        self.inner.set_threads(threads);
    }
    fn set_matmul(&mut self, m: Matmul) {
        self.inner.set_matmul(m);
    }
    fn boxed_clone(&self) -> Box<dyn Learner> {
        Box::new(Tac { inner: self.inner.duplicate(), cfg: self.cfg.clone() })
    }
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_ramps_linearly_between_10_and_90_percent() {
        let s = QSchedule::default();
        assert_eq!(s.q_at(2.0, 0.0), 1.0);
        assert_eq!(s.q_at(2.0, 0.1), 1.0);
        assert!((s.q_at(2.0, 0.5) - 1.5).abs() < 1e-6);
        assert_eq!(s.q_at(2.0, 0.95), 2.0);
    }
}
