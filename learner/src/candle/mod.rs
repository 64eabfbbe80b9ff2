//! The candle engine: the learner's networks as `candle_nn::Linear` layers
//! in a `VarMap`, losses written as tensor expressions, gradients from
//! candle's autograd, and an Adam over `Var`s with PyTorch's update rule.
//!
//! It is the engine to extend (a new layer, loss or device needs no
//! hand-written backward pass), and it is the oracle of the fast engine
//! (`crate::nn`): from the same variables, batch and noise, one update in
//! each gives the same losses, gradients and new parameters (the tests of
//! [`sac_v2`] and [`v_sac`]).
//!
//! Both engines keep the same variables under the same names and flat
//! layout (per layer `weight [out, in]` row-major, then `bias [out]`), so a
//! checkpoint written by one resumes in the other, and the policy they
//! export is the same file.
//!
//! # Layout
//! - [`mlp`]: [`mlp::CandleMlp`] (`new(cfg, vb)`, `impl Module`), flat
//!   parameter import/export, target networks, [`mlp::VarAdam`].
//! - [`policy`]: the tanh-Gaussian policy's sample and log-density.
//! - [`sac_v2`]: SAC v2 (twin Q, learned temperature).
//! - [`v_sac`]: SAC v1 and TAC (V network, twin Q, fixed temperature,
//!   Shannon or Tsallis entropy term).
//! - [`reinforce`]: REINFORCE with a learned baseline (candle only: there
//!   is no fast-engine twin).
pub mod mlp;
pub mod policy;
pub mod reinforce;
pub mod sac_v2;
pub mod v_sac;
#[cfg(test)]
mod testing;

use candle_core::Device;

pub use crate::engine::{CandleError, Engine};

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
