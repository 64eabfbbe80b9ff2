//! Everything maxent's actor and learner must agree on, and nothing else:
//! the env spec table, the wire messages, their key expressions, the one
//! codec, and the policy network whose weights cross the wire.
//!
//! # Layout
//! - [`spec`]: the env spec table (Gymnasium id -> observation and action
//!   sizes, action bounds, time limit).
//! - [`msg`]: the messages (each documents sender, key and receiver).
//! - [`keys`]: key expressions under `maxent/<run>/...`.
//! - [`codec`]: magic + protocol version + bincode 2, and validation;
//!   [`invalid`]: why a message is refused (below the codec and the keys).
//! - [`policy`]: the candle policy network and its safetensors format.
//! - [`files`]: the wire's clock ([`now_us`]) and atomic file writes.
//! - [`sign`]: the learner's signatures on what steers the actors.
//!
//! # Data flow
//! ```text
//!   actor (xN)                           zenoh                      learner
//!   Hello, EpisodeResult  --------- maxent/<run>/episodes ------->  counters, returns
//!   TransitionBatch       --- maxent/<run>/transitions/<id> ----->  validate -> replay buffer
//!   liveliness token      ------ maxent/<run>/alive/<id> -------->  actors alive
//!                         <------- maxent/<run>/info (query) -----  RunInfo (env spec)
//!   apply newest weights  <-------- maxent/<run>/policy ----------  PolicyWeights every K updates
//!                         <--- maxent/<run>/policy/latest (query)   (late joiners)
//!   warm-up, pause        <-------- maxent/<run>/control ---------  Control (rate limiter)
//! ```
pub mod codec;
pub mod files;
pub mod invalid;
pub mod keys;
pub mod msg;
pub mod policy;
pub mod sign;
pub mod spec;

pub use files::{now_us, write_atomic, write_atomic_with};
pub use codec::{decode, encode, validate, DecodeError, Invalid};
pub use keys::Keys;
pub use msg::Message;
pub use spec::{EnvSpec, UnknownEnv, ENV_SPECS};
