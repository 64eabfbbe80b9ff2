//! [`Algo`] (which algorithm, with its hyperparameters) and [`Agent`]: the
//! learner of any algorithm on either engine, behind the [`Learner`] seam,
//! for the training loop, checkpoints and benchmarks.
use std::borrow::Cow;

use crate::candle::reinforce::{CandleReinforce, Episodes, ReinforceConfig};
use crate::candle::sac_v2::CandleSacV2;
use crate::candle::v_sac::{candle_tac, CandleVSac};
use crate::candle::DeviceSpec;
use crate::engine::{CandleError, Engine, Learner};
use crate::engine::{LearnerRng, Metrics};
use crate::variables::{StateError, Variables};
use crate::nn::Threads;
use crate::nn::policy::GaussianPolicy;
use crate::replay::Batch;
use crate::fast::sac_v1::{VSac, VSacConfig};
use crate::fast::sac_v2::{SacV2, SacV2Config};
use crate::tac::{Tac, TacConfig};
use crate::obs_norm::ObsNorm;

/// Which algorithm, with its hyperparameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Algo {
    /// SAC v2 (`--algo sac`).
    Sac(SacV2Config),
    /// SAC v1 (`--algo sac-v1`).
    SacV1(VSacConfig),
    /// TAC (`--algo tac`).
    Tac(TacConfig),
    /// REINFORCE with a learned baseline (`--algo reinforce`; on-policy, candle engine).
    Reinforce(ReinforceConfig),
}

impl Algo {
    /// The CLI name.
    pub fn name(&self) -> &'static str {
        match self {
            Algo::Sac(_) => "sac",
            Algo::SacV1(_) => "sac-v1",
            Algo::Tac(_) => "tac",
            Algo::Reinforce(_) => "reinforce",
        }
    }

    /// The hidden layer widths of every network (`--hidden`).
    pub fn hidden(&self) -> &[usize] {
        match self {
            Algo::Sac(c) => &c.hidden,
            Algo::SacV1(c) => &c.hidden,
            Algo::Tac(c) => &c.base.hidden,
            Algo::Reinforce(c) => &c.hidden,
        }
    }

    /// The discount factor gamma.
    pub fn gamma(&self) -> f32 {
        match self {
            Algo::Sac(c) => c.gamma,
            Algo::SacV1(c) => c.gamma,
            Algo::Tac(c) => c.base.gamma,
            Algo::Reinforce(c) => c.gamma,
        }
    }

    /// Whether it learns from whole episodes of the current policy
    /// ([`Agent::update_episodes`]) rather than from replay ([`Agent::update`]).
    pub fn on_policy(&self) -> bool {
        matches!(self, Algo::Reinforce(_))
    }
}

/// A learner of any algorithm on either engine: one [`Learner`] behind the
/// seam, and the observation normalisation its networks see
/// (`--normalize-obs`, [`crate::obs_norm`]). `Clone` is a deep copy.
#[derive(Debug)]
pub struct Agent {
    learner: Box<dyn Learner>,
    obs_norm: Option<ObsNorm>,
    /// A minibatch with normalised observations (reused between updates).
    normalised: Batch,
}

impl Clone for Agent {
    fn clone(&self) -> Agent {
        Agent { learner: self.learner.boxed_clone(), obs_norm: self.obs_norm.clone(), normalised: Batch::default() }
    }
}

impl From<Box<dyn Learner>> for Agent {
    fn from(learner: Box<dyn Learner>) -> Agent {
        Agent { learner, obs_norm: None, normalised: Batch::default() }
    }
}

impl Agent {
    /// Fresh networks for `obs_dim -> act_dim` on the fast engine (REINFORCE: candle on the CPU), initialised from `seed`.
    pub fn new(algo: &Algo, obs_dim: usize, act_dim: usize, seed: u64) -> Agent {
        let learner: Box<dyn Learner> = match algo {
            Algo::Sac(c) => Box::new(SacV2::new(obs_dim, act_dim, c.clone(), seed)),
            Algo::SacV1(c) => Box::new(VSac::new(obs_dim, act_dim, c.clone(), seed)),
            Algo::Tac(c) => Box::new(Tac::new(obs_dim, act_dim, c, seed)),
            Algo::Reinforce(c) => Box::new(CandleReinforce::new(obs_dim, act_dim, c.clone(), seed, &candle_core::Device::Cpu).expect("candle on the CPU")),
        };
        Agent::from(learner)
    }

    /// Fresh networks on `engine` (`device`: the candle engine's; the fast engine runs on the CPU).
    /// Both engines start from the same values for the same seed.
    pub fn with_engine(engine: Engine, device: DeviceSpec, algo: &Algo, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Agent, CandleError> {
        let learner: Box<dyn Learner> = match (engine, algo) {
            // REINFORCE exists in candle only, whichever engine is asked for.
            (_, Algo::Reinforce(c)) => Box::new(CandleReinforce::new(obs_dim, act_dim, c.clone(), seed, &device.open()?)?),
            (Engine::Fast, _) => return Ok(Agent::new(algo, obs_dim, act_dim, seed)),
            (Engine::Candle, Algo::Sac(c)) => Box::new(CandleSacV2::new(obs_dim, act_dim, c.clone(), seed, &device.open()?)?),
            (Engine::Candle, Algo::SacV1(c)) => Box::new(CandleVSac::new(obs_dim, act_dim, c.clone(), seed, &device.open()?)?),
            (Engine::Candle, Algo::Tac(c)) => Box::new(candle_tac(obs_dim, act_dim, c, seed, &device.open()?)?),
        };
        Ok(Agent::from(learner))
    }

    /// Fresh networks as `compute` says: its engine and device, matmuls and threads.
    pub fn for_compute(compute: &crate::engine::Compute, algo: &Algo, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Agent, CandleError> {
        let mut agent = Agent::with_engine(compute.engine, compute.device, algo, obs_dim, act_dim, seed)?;
        agent.set_matmul(compute.matmul);
        agent.set_threads(compute.threads);
        Ok(agent)
    }

    /// The learner behind the seam.
    pub fn learner(&self) -> &dyn Learner {
        self.learner.as_ref()
    }

    /// The engine this learner runs on.
    pub fn engine(&self) -> Engine {
        self.learner.engine()
    }

    /// One gradient step on every loss (on normalised observations with
    /// `--normalize-obs`: the statistics of this moment, for the whole step).
    pub fn update(&mut self, b: &Batch) -> Result<Metrics, CandleError> {
        let Some(norm) = &self.obs_norm else { return self.learner.step(b) };
        let n = norm.snapshot();
        self.normalised.clone_from(b);
        n.apply_in_place(&mut self.normalised.obs);
        n.apply_in_place(&mut self.normalised.next_obs);
        self.learner.step(&self.normalised)
    }

    /// Normalises observations from now on (`--normalize-obs`), statistics
    /// starting from nothing seen, normalised values clipped to `clip`.
    pub fn normalize_obs(&mut self, obs_dim: usize, clip: f32) {
        self.obs_norm = Some(ObsNorm::new(obs_dim, clip));
    }

    /// The observation statistics (with `--normalize-obs`).
    pub fn obs_norm(&self) -> Option<&ObsNorm> {
        self.obs_norm.as_ref()
    }

    /// Replaces the statistics (a checkpoint's); sizes and values checked.
    pub fn set_obs_norm(&mut self, norm: ObsNorm) -> Result<(), String> {
        let d = self.learner.policy_arch().mlp.sizes()[0];
        norm.check(d)?;
        self.obs_norm = Some(norm);
        Ok(())
    }

    /// Counts inserted observations (`[n, obs_dim]`) into the statistics (no-op without `--normalize-obs`).
    pub fn observe_inserted(&mut self, obs: &[f32]) {
        if let Some(n) = &mut self.obs_norm {
            n.update(obs);
        }
    }

    /// What the policy network takes for these raw observations: the
    /// normalised values with `--normalize-obs`, else the observations.
    pub fn policy_input<'a>(&self, obs: &'a [f32]) -> Cow<'a, [f32]> {
        match &self.obs_norm {
            Some(n) => {
                let mut v = Vec::with_capacity(obs.len());
                n.snapshot().apply(obs, &mut v);
                Cow::Owned(v)
            }
            None => Cow::Borrowed(obs),
        }
    }

    /// One on-policy gradient step on whole episodes of the current policy (REINFORCE).
    pub fn update_episodes(&mut self, e: &Episodes) -> Result<Metrics, CandleError> {
        match self.learner.as_any_mut().downcast_mut::<CandleReinforce>() {
            Some(r) => r.update(e),
            None => Err(CandleError::Msg("only REINFORCE learns from whole episodes; this learner samples replay".into())),
        }
    }

    /// Tells the learner how far training is (0..1), for TAC's q schedule.
    pub fn set_progress(&mut self, progress: f32) {
        self.learner.set_progress(progress)
    }

    /// Matmul threads.
    pub fn set_threads(&mut self, t: Threads) {
        self.learner.set_threads(t)
    }

    /// How the fast engine's matmuls run (fp32, or bf16 operands on AMX, with
    /// AVX-512 BF16 or emulated); the candle engine always runs fp32 and ignores it.
    pub fn set_matmul(&mut self, m: crate::nn::bf16::Matmul) {
        self.learner.set_matmul(m)
    }

    /// The policy architecture and its parameters.
    pub fn policy(&self) -> Result<(&GaussianPolicy, Cow<'_, [f32]>), CandleError> {
        self.learner.policy()
    }

    /// The policy architecture.
    pub fn policy_arch(&self) -> &GaussianPolicy {
        self.learner.policy_arch()
    }

    /// The update RNG (noise of the losses).
    pub fn rng(&self) -> &LearnerRng {
        self.learner.rng()
    }

    /// The update RNG, mutable (restored from checkpoints).
    pub fn rng_mut(&mut self) -> &mut LearnerRng {
        self.learner.rng_mut()
    }

    /// Every variable by name: parameters, targets, Adam moments and step
    /// counts, the temperature, the RNG position. A checkpoint is exactly this.
    pub fn variables(&self) -> Variables {
        self.learner.variables()
    }

    /// Whether every variable is finite (what may be broadcast or saved).
    pub fn all_finite(&self) -> bool {
        crate::variables::first_non_finite(&self.variables()).is_none()
    }

    /// Restores what [`Agent::variables`] gave (sizes checked, nothing changed on error).
    pub fn load_variables(&mut self, vars: &Variables) -> Result<(), StateError> {
        self.learner.load_variables(vars)
    }
}
