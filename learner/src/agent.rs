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
/// seam. `Clone` is a deep copy.
#[derive(Debug)]
pub struct Agent(Box<dyn Learner>);

impl Clone for Agent {
    fn clone(&self) -> Agent {
        Agent(self.0.boxed_clone())
    }
}

impl Agent {
    /// Fresh networks for `obs_dim -> act_dim` on the fast engine (REINFORCE: candle on the CPU), initialised from `seed`.
    pub fn new(algo: &Algo, obs_dim: usize, act_dim: usize, seed: u64) -> Agent {
        Agent(match algo {
            Algo::Sac(c) => Box::new(SacV2::new(obs_dim, act_dim, c.clone(), seed)),
            Algo::SacV1(c) => Box::new(VSac::new(obs_dim, act_dim, c.clone(), seed)),
            Algo::Tac(c) => Box::new(Tac::new(obs_dim, act_dim, c, seed)),
            Algo::Reinforce(c) => Box::new(CandleReinforce::new(obs_dim, act_dim, c.clone(), seed, &candle_core::Device::Cpu).expect("candle on the CPU")),
        })
    }

    /// Fresh networks on `engine` (`device`: the candle engine's; the fast engine runs on the CPU).
    /// Both engines start from the same values for the same seed.
    pub fn with_engine(engine: Engine, device: DeviceSpec, algo: &Algo, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Agent, CandleError> {
        Ok(Agent(match (engine, algo) {
            // REINFORCE exists in candle only, whichever engine is asked for.
            (_, Algo::Reinforce(c)) => Box::new(CandleReinforce::new(obs_dim, act_dim, c.clone(), seed, &device.open()?)?),
            (Engine::Fast, _) => return Ok(Agent::new(algo, obs_dim, act_dim, seed)),
            (Engine::Candle, Algo::Sac(c)) => Box::new(CandleSacV2::new(obs_dim, act_dim, c.clone(), seed, &device.open()?)?),
            (Engine::Candle, Algo::SacV1(c)) => Box::new(CandleVSac::new(obs_dim, act_dim, c.clone(), seed, &device.open()?)?),
            (Engine::Candle, Algo::Tac(c)) => Box::new(candle_tac(obs_dim, act_dim, c, seed, &device.open()?)?),
        }))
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
        self.0.as_ref()
    }

    /// The engine this learner runs on.
    pub fn engine(&self) -> Engine {
        self.0.engine()
    }

    /// One gradient step on every loss.
    pub fn update(&mut self, b: &Batch) -> Result<Metrics, CandleError> {
        self.0.step(b)
    }

    /// One on-policy gradient step on whole episodes of the current policy (REINFORCE).
    pub fn update_episodes(&mut self, e: &Episodes) -> Result<Metrics, CandleError> {
        match self.0.as_any_mut().downcast_mut::<CandleReinforce>() {
            Some(r) => r.update(e),
            None => Err(CandleError::Msg("only REINFORCE learns from whole episodes; this learner samples replay".into())),
        }
    }

    /// Tells the learner how far training is (0..1), for TAC's q schedule.
    pub fn set_progress(&mut self, progress: f32) {
        self.0.set_progress(progress)
    }

    /// Matmul threads.
    pub fn set_threads(&mut self, t: Threads) {
        self.0.set_threads(t)
    }

    /// How the fast engine's matmuls run (fp32, or bf16 operands on AMX or
    /// emulated); the candle engine always runs fp32 and ignores it.
    pub fn set_matmul(&mut self, m: crate::nn::bf16::Matmul) {
        self.0.set_matmul(m)
    }

    /// The policy architecture and its parameters.
    pub fn policy(&self) -> Result<(&GaussianPolicy, Cow<'_, [f32]>), CandleError> {
        self.0.policy()
    }

    /// The policy architecture.
    pub fn policy_arch(&self) -> &GaussianPolicy {
        self.0.policy_arch()
    }

    /// The update RNG (noise of the losses).
    pub fn rng(&self) -> &LearnerRng {
        self.0.rng()
    }

    /// The update RNG, mutable (restored from checkpoints).
    pub fn rng_mut(&mut self) -> &mut LearnerRng {
        self.0.rng_mut()
    }

    /// Every variable by name: parameters, targets, Adam moments and step
    /// counts, the temperature, the RNG position. A checkpoint is exactly this.
    pub fn variables(&self) -> Variables {
        self.0.variables()
    }

    /// Whether every variable is finite (what may be broadcast or saved).
    pub fn all_finite(&self) -> bool {
        crate::variables::first_non_finite(&self.variables()).is_none()
    }

    /// Restores what [`Agent::variables`] gave (sizes checked, nothing changed on error).
    pub fn load_variables(&mut self, vars: &Variables) -> Result<(), StateError> {
        self.0.load_variables(vars)
    }
}
