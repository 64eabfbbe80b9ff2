//! The fast engine: SAC v2 ([`sac_v2`]) and SAC v1 ([`sac_v1`], which TAC
//! ([`crate::tac`]) extends) on flat `f32` parameter vectors, with the
//! hand-written forward and backward passes of [`crate::nn`]; each update
//! reads top to bottom in its file, one function per loss. [`common`] holds
//! what both share: a trainable network and its variables by name, the
//! critic input, the critics' regression.
//!
//! It mirrors [`crate::candle`] (the same algorithms on candle's autograd,
//! built from and checked against these learners' variables); both
//! implement [`crate::engine::Learner`].
pub mod common;
pub mod sac_v1;
pub mod sac_v2;
