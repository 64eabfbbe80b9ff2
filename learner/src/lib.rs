//! The maxent learner: replay buffer, SAC v1, SAC v2 and TAC.
//!
//! # Layout
//! Two engines run the same three algorithms behind one seam
//! ([`engine::Learner`], held by [`agent::Agent`]; `--engine fast|candle`),
//! with the same variables, checkpoints and policy file:
//! - [`fast`]: the hand-written engine (its `sac_v2`, `sac_v1` and their
//!   `common` pieces), the fastest on CPU;
//! - [`candle`]: the same algorithms on candle tensors and autograd (its
//!   `sac_v2`, `v_sac` = SAC v1 and TAC, `mlp`, `policy`), any candle device,
//!   built from and checked against the fast engine's variables (its oracle);
//! - [`tac`]: TAC, one learner generic over either engine's SAC v1.
//!
//! Below both engines, importing neither: [`engine`] (the `Learner` trait,
//! `Compute`, the update's RNG and metrics), [`nn`] (MLPs and the
//! tanh-Gaussian policy on flat vectors: shapes, init, Adam rule, kernels;
//! bf16 matmuls on AMX tiles in `nn::bf16`, `--matmul`), [`variables`]
//! (variables by name), [`entropy`] (the Shannon and Tsallis entropy terms;
//! `tsallis`, the Tsallis maths, is its test oracle), [`replay`], [`fpu`]
//! (subnormal floats flushed on the training threads, `--denormals`).
//! - [`agent`], [`checkpoint`]: the seam over engines and algorithms; checkpoints and policy exports.
//! - [`replay`], [`nstep`], [`rate_limiter`]: the replay buffer, its n-step adder and the samples-per-insert limiter.
//! - [`train`], [`bench`], [`cli`], [`certs`]: `learner train`, `bench`, the command line, `certs`;
//!   [`run_files`]: a train run's metrics.csv, timing.csv and provenance.jsonl;
//!   [`provenance`]: the build, CPU and settings every run records;
//!   [`tensorboard`]: event files beside `metrics.csv`; [`plot`]: `learner plot`;
//!   [`experiment`]: `learner experiment` (grids of train runs); [`onnx`]: `learner export --onnx`.
//! - [`server`]: the distributed learner; [`ingest`]: what may reach its
//!   replay buffer; [`id_rates`]: what one id may send per second; [`durable`]: writes that survive a full disk;
//!   [`router`]: `learner router`, a site's zenoh router in front of its actors.
//!
//! # Data flow
//! ```text
//!   actor (xN) --transitions--> zenoh --> ingest gate --> replay --> update --> guard
//!        ^                                                                       |
//!        +------------ policy weights (finite, this epoch) <---- zenoh <---------+
//! ```
pub mod nn;
pub mod fpu;
pub mod nstep;
pub mod obs_norm;
pub mod replay;
pub mod entropy;
pub mod fast;
pub mod tac;
/// The f64 Tsallis maths and tabular solvers: the test oracle of [`entropy`] (not built into the library).
#[cfg(test)]
pub mod tsallis;
pub mod variables;
pub mod engine;
pub mod agent;
pub mod candle;
pub mod checkpoint;
pub mod onnx;
pub mod experiment;
pub mod slurm;
pub mod plot;
pub mod tensorboard;
pub mod train;
pub mod run_files;
pub mod provenance;
pub mod bench;
pub mod cli;
pub mod rate_limiter;
pub mod server;
pub mod ingest;
pub mod id_rates;
pub mod revoked;
pub mod durable;
pub mod certs;
pub mod router;
