//! The one seam between the training loop and an engine: the [`Learner`]
//! trait that every engine's learner implements (Acme's learner: a step,
//! and its variables by name), [`Engine`], and the engines' error type.
//!
//! The fast engine's learners ([`crate::fast::sac_v2::SacV2`], [`crate::fast::sac_v1::VSac`],
//! [`crate::tac::Tac`]) and the candle engine's ([`crate::candle`]) implement
//! it beside their update; [`crate::agent::Agent`] holds one, whichever.
use std::borrow::Cow;

use candle_core::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::nn::bf16::Matmul;
use crate::nn::Threads;
use crate::nn::policy::GaussianPolicy;
use crate::replay::Batch;
use crate::variables::{StateError, Variables};

/// The RNG of the learner (minibatch sampling and policy noise).
pub type LearnerRng = ChaCha8Rng;

/// A seeded learner RNG.
pub fn rng(seed: u64) -> LearnerRng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// What one update reports, under CleanRL's metric names (`losses/...`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Metrics {
    pub qf1_loss: f32,
    pub qf2_loss: f32,
    pub qf1_values: f32,
    pub qf2_values: f32,
    /// SAC v1 / TAC only.
    pub vf_loss: f32,
    pub actor_loss: f32,
    pub alpha: f32,
    /// SAC v2 only.
    pub alpha_loss: f32,
    /// Mean log pi of the fresh actions (the entropy estimate is its negative).
    pub log_pi: f32,
    /// TAC only: the entropic index used.
    pub q: f32,
}

impl Metrics {
    /// (name, value) pairs with CleanRL's names.
    pub fn named(&self) -> [(&'static str, f32); 10] {
        [
            ("losses/qf1_loss", self.qf1_loss),
            ("losses/qf2_loss", self.qf2_loss),
            ("losses/qf1_values", self.qf1_values),
            ("losses/qf2_values", self.qf2_values),
            ("losses/vf_loss", self.vf_loss),
            ("losses/actor_loss", self.actor_loss),
            ("losses/alpha", self.alpha),
            ("losses/alpha_loss", self.alpha_loss),
            ("losses/log_pi", self.log_pi),
            ("losses/q", self.q),
        ]
    }
}

/// Which engine trains the networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Engine {
    /// The hand-written engine on `gemm` (`crate::nn`): the fastest on CPU.
    #[default]
    Fast,
    /// candle tensors and autograd: extensible, any candle device.
    Candle,
}

/// Errors of the candle engine.
#[derive(Debug, thiserror::Error)]
pub enum CandleError {
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("unknown device {0:?}: expected cpu, cuda:N or metal")]
    UnknownDevice(String),
    #[error("device {0:?} needs maxent built with the learner's `{1}` cargo feature")]
    NotBuilt(String, &'static str),
    #[error("{0}")]
    Msg(String),
}

/// The candle engine's device (`--device`): `cpu`, `cuda:N` (cargo feature
/// `cuda`), `metal` (feature `metal`). Parsing checks the name and that this
/// build has the backend; [`DeviceSpec::open`] opens it, once, when the
/// candle engine starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceSpec {
    #[default]
    Cpu,
    Cuda(usize),
    Metal,
}

impl std::str::FromStr for DeviceSpec {
    type Err = CandleError;
    fn from_str(name: &str) -> Result<DeviceSpec, CandleError> {
        match name {
            "cpu" => Ok(DeviceSpec::Cpu),
            "metal" if cfg!(feature = "metal") => Ok(DeviceSpec::Metal),
            "metal" => Err(CandleError::NotBuilt(name.into(), "metal")),
            n if n.starts_with("cuda:") => {
                let ord: usize = n[5..].parse().map_err(|_| CandleError::UnknownDevice(n.into()))?;
                if cfg!(feature = "cuda") {
                    Ok(DeviceSpec::Cuda(ord))
                } else {
                    Err(CandleError::NotBuilt(name.into(), "cuda"))
                }
            }
            n => Err(CandleError::UnknownDevice(n.into())),
        }
    }
}

impl std::fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DeviceSpec::Cpu => write!(f, "cpu"),
            DeviceSpec::Cuda(n) => write!(f, "cuda:{n}"),
            DeviceSpec::Metal => write!(f, "metal"),
        }
    }
}

/// As its `--device` name (`cpu`, `cuda:0`, `metal`): a run's recorded settings read as its flags.
impl serde::Serialize for DeviceSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for DeviceSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<DeviceSpec, D::Error> {
        let name = <String as serde::Deserialize>::deserialize(d)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

impl DeviceSpec {
    /// Opens the device.
    pub fn open(self) -> Result<Device, CandleError> {
        Ok(match self {
            DeviceSpec::Cpu => Device::Cpu,
            DeviceSpec::Cuda(n) => Device::new_cuda(n)?,
            DeviceSpec::Metal => Device::new_metal(0)?,
        })
    }
}

/// How a learner computes (`--engine`, `--device`, `--matmul`, `--denormals`,
/// `--threads`): one struct for `learner train`, the distributed learner and
/// `learner bench`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compute {
    /// Which engine trains the networks (fast: hand-written on gemm; candle: candle autograd).
    pub engine: Engine,
    /// The candle engine's device: `cpu`, `cuda:N` or `metal` (cargo features `cuda`/`metal`).
    pub device: DeviceSpec,
    /// The fast engine's matmuls: fp32, or bf16 operands (AMX, AVX-512 BF16 or emulated).
    pub matmul: Matmul,
    /// Subnormal floats on the threads that run the updates: flushed to zero or kept ([`crate::fpu`]).
    pub denormals: crate::fpu::Denormals,
    /// Matmul threads of the update.
    pub threads: Threads,
}

impl Default for Compute {
    /// The fast engine, fp32, subnormals flushed, one thread.
    fn default() -> Compute {
        Compute { engine: Engine::Fast, device: DeviceSpec::Cpu, matmul: Matmul::F32, denormals: crate::fpu::Denormals::Flush, threads: Threads::One }
    }
}

impl Compute {
    /// The settings as this machine resolved them (what `--matmul bf16` became, threads, ...), for a run's meta.json.
    pub fn resolved(&self) -> serde_json::Value {
        serde_json::json!({
            "engine": self.engine,
            "device": self.device.to_string(),
            "matmul": format!("{:?}", self.matmul),
            "threads": format!("{:?}", self.threads),
            "denormals": self.denormals,
        })
    }
}

/// A learner of one algorithm on one engine.
pub trait Learner: std::fmt::Debug + Send {
    /// The engine it runs on.
    fn engine(&self) -> Engine;
    /// One gradient step on every loss from a replay minibatch.
    fn step(&mut self, batch: &Batch) -> Result<Metrics, CandleError>;
    /// Every variable by name: parameters, targets, Adam moments and step
    /// counts, the temperature, the RNG position. A checkpoint is exactly this.
    fn variables(&self) -> Variables;
    /// Restores what [`Learner::variables`] gave (names and sizes checked; nothing changed on error).
    fn load_variables(&mut self, vars: &Variables) -> Result<(), StateError>;
    /// The policy architecture and its parameters (copied out of a device).
    fn policy(&self) -> Result<(&GaussianPolicy, Cow<'_, [f32]>), CandleError>;
    /// The policy architecture.
    fn policy_arch(&self) -> &GaussianPolicy;
    /// The update RNG (noise of the losses).
    fn rng(&self) -> &LearnerRng;
    /// The update RNG, mutable (restored from checkpoints).
    fn rng_mut(&mut self) -> &mut LearnerRng;
    /// How far training is (0..1): TAC's q schedule; the others ignore it.
    fn set_progress(&mut self, _progress: f32) {}
    /// Matmul threads (the fast engine; candle's CPU matmuls use its own pool).
    fn set_threads(&mut self, _threads: Threads) {}
    /// How the fast engine's matmuls run (fp32, or bf16 operands); candle always runs fp32.
    fn set_matmul(&mut self, _matmul: Matmul) {}
    /// A deep copy (candle `Var`s share storage: their copy is of the tensors).
    fn boxed_clone(&self) -> Box<dyn Learner>;
    /// For the learners with more than this seam (REINFORCE's episode update).
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any;
}

/// The [`Learner`] items every learner of either engine shares: fields
/// `policy` (the architecture) and `rng`; used by [`fast_learner_items`]
/// and [`candle_learner_items`].
macro_rules! learner_items {
    () => {
        fn policy_arch(&self) -> &$crate::nn::policy::GaussianPolicy {
            &self.policy
        }
        fn rng(&self) -> &$crate::engine::LearnerRng {
            &self.rng
        }
        fn rng_mut(&mut self) -> &mut $crate::engine::LearnerRng {
            &mut self.rng
        }
        fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
            self
        }
    };
}
pub(crate) use learner_items;

/// The [`Learner`] items every fast-engine learner shares, written once: the
/// learner has fields `policy` (the architecture), `pi` (the policy's
/// parameters), `rng` and `threads`, derives `Clone`, and has inherent
/// `variables` / `load_variables`. Used inside an `impl Learner` block,
/// beside the learner's own `step` and `set_matmul`.
macro_rules! fast_learner_items {
    () => {
        $crate::engine::learner_items!();
        fn engine(&self) -> $crate::engine::Engine {
            $crate::engine::Engine::Fast
        }
        fn variables(&self) -> $crate::variables::Variables {
            Self::variables(self)
        }
        fn load_variables(&mut self, vars: &$crate::variables::Variables) -> Result<(), $crate::variables::StateError> {
            Self::load_variables(self, vars)
        }
        fn policy(&self) -> Result<(&$crate::nn::policy::GaussianPolicy, std::borrow::Cow<'_, [f32]>), $crate::engine::CandleError> {
            Ok((&self.policy, std::borrow::Cow::Borrowed(&self.pi.params)))
        }
        fn set_threads(&mut self, threads: $crate::nn::Threads) {
            self.threads = threads;
        }
        fn boxed_clone(&self) -> Box<dyn $crate::engine::Learner> {
            Box::new(self.clone())
        }
    };
}
pub(crate) use fast_learner_items;

/// The [`Learner`] items every candle-engine learner shares, written once:
/// fields `policy` and `rng`, inherent `variables() -> Result`,
/// `policy_params()` and `deep_clone()` (candle `Var`s share storage: a
/// copy is of the tensors). Reading or copying tensors of known shapes can
/// only fail on a device failure, which is a panic here.
macro_rules! candle_learner_items {
    () => {
        $crate::engine::learner_items!();
        fn engine(&self) -> $crate::engine::Engine {
            $crate::engine::Engine::Candle
        }
        fn variables(&self) -> $crate::variables::Variables {
            Self::variables(self).expect("reading the candle learner's tensors")
        }
        fn policy(&self) -> Result<(&$crate::nn::policy::GaussianPolicy, std::borrow::Cow<'_, [f32]>), $crate::engine::CandleError> {
            Ok((&self.policy, std::borrow::Cow::Owned(self.policy_params()?)))
        }
        fn boxed_clone(&self) -> Box<dyn $crate::engine::Learner> {
            Box::new(self.deep_clone().expect("copying the candle learner's tensors"))
        }
    };
}
pub(crate) use candle_learner_items;
