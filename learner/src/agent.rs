//! One type over the three algorithms, for the training loop, checkpoints
//! and benchmarks; and the learner's variables by name.
use std::borrow::Cow;

use crate::candle::reinforce::{CandleReinforce, Episodes, ReinforceConfig};
use crate::candle::sac_v2::CandleSacV2;
use crate::candle::v_sac::CandleVSac;
use crate::candle::{CandleError, DeviceSpec, Engine};
use crate::common::{LearnerRng, Metrics};
use crate::variables::{StateError, Variables};
use crate::nn::Threads;
use crate::policy::GaussianPolicy;
use crate::replay::Batch;
use crate::sac_v1::{VSac, VSacConfig};
use crate::sac_v2::{SacV2, SacV2Config};
use crate::tac::{self, TacConfig};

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

    /// Whether it learns from whole episodes of the current policy
    /// ([`Agent::update_episodes`]) rather than from replay ([`Agent::update`]).
    pub fn on_policy(&self) -> bool {
        matches!(self, Algo::Reinforce(_))
    }
}

/// A learner of any algorithm.
#[derive(Debug, Clone)]
pub enum Agent {
    SacV2(SacV2),
    /// SAC v1, or TAC when `tac` is set (the same networks and update).
    VSac { inner: VSac, tac: Option<TacConfig> },
    /// SAC v2 on the candle engine.
    CandleSacV2(CandleBox),
    /// SAC v1, or TAC when `tac` is set, on the candle engine.
    CandleVSac { inner: CandleVBox, tac: Option<TacConfig> },
    /// REINFORCE (candle engine only).
    Reinforce(ReinforceBox),
}

/// The REINFORCE learner; `Clone` is a deep copy.
pub struct ReinforceBox(pub Box<CandleReinforce>);

impl Clone for ReinforceBox {
    fn clone(&self) -> Self {
        // Reading and writing CPU tensors of known shapes: only a device failure can fail here.
        ReinforceBox(Box::new(self.0.deep_clone().expect("copying the REINFORCE learner's tensors")))
    }
}

impl std::fmt::Debug for ReinforceBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CandleReinforce").field("cfg", &self.0.cfg).finish_non_exhaustive()
    }
}

/// The candle SAC v2 learner; `Clone` is a deep copy (candle `Var`s share storage).
pub struct CandleBox(pub Box<CandleSacV2>);

impl Clone for CandleBox {
    fn clone(&self) -> Self {
        // Reading and writing CPU tensors of known shapes: only a device failure can fail here.
        CandleBox(Box::new(self.0.deep_clone().expect("copying the candle learner's tensors")))
    }
}

impl std::fmt::Debug for CandleBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CandleSacV2 {{ obs_dim: {}, act_dim: {}, device: {:?} }}", self.0.obs_dim, self.0.act_dim, self.0.device)
    }
}

/// The candle SAC v1 / TAC learner; `Clone` is a deep copy.
pub struct CandleVBox(pub Box<CandleVSac>);

impl Clone for CandleVBox {
    fn clone(&self) -> Self {
        // As for CandleBox: only a device failure can fail here.
        CandleVBox(Box::new(self.0.deep_clone().expect("copying the candle learner's tensors")))
    }
}

impl std::fmt::Debug for CandleVBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CandleVSac {{ obs_dim: {}, act_dim: {}, entropy: {:?}, device: {:?} }}", self.0.obs_dim, self.0.act_dim, self.0.cfg.entropy, self.0.device)
    }
}

impl Agent {
    /// Fresh networks for `obs_dim -> act_dim`, initialised from `seed`.
    pub fn new(algo: &Algo, obs_dim: usize, act_dim: usize, seed: u64) -> Agent {
        match algo {
            Algo::Sac(c) => Agent::SacV2(SacV2::new(obs_dim, act_dim, c.clone(), seed)),
            Algo::SacV1(c) => Agent::VSac { inner: VSac::new(obs_dim, act_dim, c.clone(), seed), tac: None },
            Algo::Tac(c) => Agent::VSac { inner: tac::new(obs_dim, act_dim, c, seed), tac: Some(c.clone()) },
            Algo::Reinforce(c) => Agent::Reinforce(ReinforceBox(Box::new(
                CandleReinforce::new(obs_dim, act_dim, c.clone(), seed, &candle_core::Device::Cpu).expect("candle on the CPU"),
            ))),
        }
    }

    /// Fresh networks on `engine` (`device`: the candle engine's; the fast engine runs on the CPU).
    /// Both engines start from the same values for the same seed.
    pub fn with_engine(engine: Engine, device: DeviceSpec, algo: &Algo, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Agent, CandleError> {
        match (engine, algo) {
            // REINFORCE exists in candle only, whichever engine is asked for.
            (_, Algo::Reinforce(c)) => Ok(Agent::Reinforce(ReinforceBox(Box::new(CandleReinforce::new(obs_dim, act_dim, c.clone(), seed, &device.open()?)?)))),
            (Engine::Fast, _) => Ok(Agent::new(algo, obs_dim, act_dim, seed)),
            (Engine::Candle, Algo::Sac(c)) => Ok(Agent::CandleSacV2(CandleBox(Box::new(CandleSacV2::new(obs_dim, act_dim, c.clone(), seed, &device.open()?)?)))),
            (Engine::Candle, Algo::SacV1(c)) => {
                let inner = CandleVSac::new(obs_dim, act_dim, c.clone(), seed, &device.open()?)?;
                Ok(Agent::CandleVSac { inner: CandleVBox(Box::new(inner)), tac: None })
            }
            (Engine::Candle, Algo::Tac(c)) => {
                let inner = CandleVSac::from_fast(&tac::new(obs_dim, act_dim, c, seed), &device.open()?)?;
                Ok(Agent::CandleVSac { inner: CandleVBox(Box::new(inner)), tac: Some(c.clone()) })
            }
        }
    }

    /// The engine this learner runs on.
    pub fn engine(&self) -> Engine {
        match self {
            Agent::CandleSacV2(_) | Agent::CandleVSac { .. } | Agent::Reinforce(_) => Engine::Candle,
            _ => Engine::Fast,
        }
    }

    /// One gradient step on every loss.
    pub fn update(&mut self, b: &Batch) -> Result<Metrics, CandleError> {
        match self {
            Agent::SacV2(a) => Ok(a.update(b)),
            Agent::VSac { inner, .. } => Ok(inner.update(b)),
            Agent::CandleSacV2(a) => a.0.update(b),
            Agent::CandleVSac { inner, .. } => inner.0.update(b),
            Agent::Reinforce(_) => Err(CandleError::Msg("REINFORCE learns from whole episodes (update_episodes), not from replay".into())),
        }
    }

    /// One on-policy gradient step on whole episodes of the current policy (REINFORCE).
    pub fn update_episodes(&mut self, e: &Episodes) -> Result<Metrics, CandleError> {
        match self {
            Agent::Reinforce(a) => a.0.update(e),
            _ => Err(CandleError::Msg("only REINFORCE learns from whole episodes; this learner samples replay".into())),
        }
    }

    /// Tells the learner how far training is (0..1), for TAC's q schedule.
    pub fn set_progress(&mut self, progress: f32) {
        match self {
            Agent::VSac { inner, tac: Some(c) } => {
                if let Some(s) = c.schedule {
                    tac::set_q(inner, s.q_at(c.q, progress));
                }
            }
            Agent::CandleVSac { inner, tac: Some(c) } => {
                if let Some(s) = c.schedule {
                    inner.0.set_q(s.q_at(c.q, progress));
                }
            }
            _ => {}
        }
    }

    /// Matmul threads.
    pub fn set_threads(&mut self, t: Threads) {
        match self {
            Agent::SacV2(a) => a.threads = t,
            Agent::VSac { inner, .. } => inner.threads = t,
            // candle's CPU matmuls use its own thread pool (RAYON_NUM_THREADS).
            Agent::CandleSacV2(_) | Agent::CandleVSac { .. } | Agent::Reinforce(_) => {}
        }
    }

    /// How the fast engine's matmuls run (fp32, or bf16 operands on AMX or
    /// emulated); the candle engine always runs fp32 and ignores it.
    pub fn set_matmul(&mut self, m: crate::bf16::Matmul) {
        match self {
            Agent::SacV2(a) => {
                a.policy.mlp.matmul = m;
                a.critic.matmul = m;
            }
            Agent::VSac { inner, .. } => {
                inner.policy.mlp.matmul = m;
                inner.critic.matmul = m;
                inner.value.matmul = m;
            }
            Agent::CandleSacV2(_) | Agent::CandleVSac { .. } | Agent::Reinforce(_) => {}
        }
    }

    /// The policy architecture and its parameters.
    pub fn policy(&self) -> Result<(&GaussianPolicy, Cow<'_, [f32]>), CandleError> {
        Ok(match self {
            Agent::SacV2(a) => (&a.policy, Cow::Borrowed(&a.pi.params)),
            Agent::VSac { inner, .. } => (&inner.policy, Cow::Borrowed(&inner.pi.params)),
            Agent::CandleSacV2(a) => (&a.0.policy, Cow::Owned(a.0.policy_params()?)),
            Agent::CandleVSac { inner, .. } => (&inner.0.policy, Cow::Owned(inner.0.policy_params()?)),
            Agent::Reinforce(a) => (&a.0.policy, Cow::Owned(a.0.policy_params()?)),
        })
    }

    /// The policy architecture.
    pub fn policy_arch(&self) -> &GaussianPolicy {
        match self {
            Agent::SacV2(a) => &a.policy,
            Agent::VSac { inner, .. } => &inner.policy,
            Agent::CandleSacV2(a) => &a.0.policy,
            Agent::CandleVSac { inner, .. } => &inner.0.policy,
            Agent::Reinforce(a) => &a.0.policy,
        }
    }

    /// The update RNG (noise of the losses).
    pub fn rng(&self) -> &LearnerRng {
        match self {
            Agent::SacV2(a) => &a.rng,
            Agent::VSac { inner, .. } => &inner.rng,
            Agent::CandleSacV2(a) => &a.0.rng,
            Agent::CandleVSac { inner, .. } => &inner.0.rng,
            Agent::Reinforce(a) => &a.0.rng,
        }
    }

    /// The update RNG, mutable (restored from checkpoints).
    pub fn rng_mut(&mut self) -> &mut LearnerRng {
        match self {
            Agent::SacV2(a) => &mut a.rng,
            Agent::VSac { inner, .. } => &mut inner.rng,
            Agent::CandleSacV2(a) => &mut a.0.rng,
            Agent::CandleVSac { inner, .. } => &mut inner.0.rng,
            Agent::Reinforce(a) => &mut a.0.rng,
        }
    }

    /// Every variable by name: parameters, targets, Adam moments and step
    /// counts, the temperature, the RNG position. A checkpoint is exactly this.
    pub fn variables(&self) -> Variables {
        // Reading CPU tensors of known shapes: only a device failure can fail for the candle engine.
        match self {
            Agent::SacV2(a) => a.variables(),
            Agent::VSac { inner, .. } => inner.variables(),
            Agent::CandleSacV2(a) => a.0.variables().expect("reading the candle learner's tensors"),
            Agent::CandleVSac { inner, .. } => inner.0.variables().expect("reading the candle learner's tensors"),
            Agent::Reinforce(a) => a.0.variables().expect("reading the REINFORCE learner's tensors"),
        }
    }

    /// Whether every variable is finite (what may be broadcast or saved).
    pub fn all_finite(&self) -> bool {
        crate::variables::first_non_finite(&self.variables()).is_none()
    }

    /// Restores what [`Agent::variables`] gave (sizes checked, nothing changed on error).
    pub fn load_variables(&mut self, vars: &Variables) -> Result<(), StateError> {
        match self {
            Agent::SacV2(a) => a.load_variables(vars),
            Agent::VSac { inner, .. } => inner.load_variables(vars),
            Agent::CandleSacV2(a) => {
                // Names and sizes checked on a fast-engine twin first: a bad checkpoint changes nothing.
                let c = &a.0;
                SacV2::new(c.obs_dim, c.act_dim, c.cfg.clone(), 0).load_variables(vars)?;
                a.0.load_variables(vars).map_err(|e| StateError::Engine(e.to_string()))
            }
            Agent::CandleVSac { inner, .. } => {
                let c = &inner.0;
                VSac::new(c.obs_dim, c.act_dim, c.cfg.clone(), 0).load_variables(vars)?;
                inner.0.load_variables(vars).map_err(|e| StateError::Engine(e.to_string()))
            }
            Agent::Reinforce(a) => {
                a.0.check_variables(vars)?;
                a.0.load_variables(vars).map_err(|e| StateError::Engine(e.to_string()))
            }
        }
    }
}
