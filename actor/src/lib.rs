//! The maxent actor: the distributed actor loop over zenoh, rollouts,
//! videos and the env benchmark. The envs themselves are the `maxent-env`
//! crate, the network and process set-up the `maxent-net` crate: both sit
//! below this crate and the learner.
//!
//! # Layout
//! - [`rollout`]: the `actor rollout` and `actor replay` commands.
//! - [`video`]: `actor rollout --video`: offscreen MuJoCo rendering (EGL) to GIF or MP4.
//! - [`bench`](mod@bench): the `actor bench-env` benchmark (env steps/s vs bare `mj_step`).
//! - [`cli`]: the command line (`main.rs` only parses it and calls [`cli::run`]).
//! - [`actor`](mod@actor): the distributed actor ([`actor::run`]), its outbox and counters.
//! - [`inbound`]: what may reach the actor's policy (the `info` reply, weights, control).
//!
//! # Data flow
//! ```text
//!   actor process                                 learner process
//!   VecEnv (MuJoCo) -> select_action -> step  --transitions-->  replay buffer -> SAC/TAC
//!                  ^                                  zenoh
//!                  +------------- policy weights <-----------------------+
//! ```
pub mod bench;
pub mod actor;
pub mod inbound;
pub mod cli;
pub mod rollout;
pub mod video;

