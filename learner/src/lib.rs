//! The maxent learner: replay buffer, SAC v1, SAC v2 and TAC.
//!
//! # Layout
//! - [`nn`], [`common`], [`policy`]: the fast MLP engine, shared training
//!   pieces, the tanh-Gaussian policy.
//! - [`sac_v2`], [`sac_v1`], [`tac`], [`tsallis`]: the algorithms and the Tsallis maths.
//! - [`agent`], [`checkpoint`]: one seam over the algorithms; checkpoints and policy exports.
//! - [`replay`], [`rate_limiter`]: the replay buffer and the samples-per-insert limiter.
//! - [`train`], [`bench`], [`cli`], [`certs`]: `learner train`, `bench`, the command line, `certs`.
//! - [`server`]: the distributed learner; [`ingest`]: what may reach its
//!   replay buffer; [`durable`]: writes that survive a full disk.
//!
//! # Data flow
//! ```text
//!   actor (xN) --transitions--> zenoh --> ingest gate --> replay --> update --> guard
//!        ^                                                                       |
//!        +------------ policy weights (finite, this epoch) <---- zenoh <---------+
//! ```
pub mod common;
pub mod nn;
pub mod policy;
pub mod replay;
pub mod sac_v1;
pub mod sac_v2;
pub mod tac;
pub mod tsallis;
pub mod agent;
pub mod candle;
pub mod checkpoint;
pub mod train;
pub mod bench;
pub mod cli;
pub mod rate_limiter;
pub mod server;
pub mod ingest;
pub mod durable;
pub mod certs;
