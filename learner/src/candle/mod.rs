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

pub use crate::engine::{CandleError, DeviceSpec, Engine};
