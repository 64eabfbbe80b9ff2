//! Why a message is refused ([`Invalid`], each with a fixed reason code),
//! and the helpers every check shares. Below the codec and the keys, which
//! both refuse things with it.

/// The most transitions one batch may carry.
pub const MAX_BATCH: usize = 16_384;

/// Why a decoded message is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Invalid {
    #[error("{field} has {got} values, expected {expected}")]
    Dims { field: &'static str, got: usize, expected: usize },
    #[error("{0} holds a NaN or an infinity")]
    NotFinite(&'static str),
    #[error("{field} holds a value beyond +-{bound:e}")]
    OutOfBounds { field: &'static str, bound: f32 },
    #[error("action outside [-1, 1]")]
    ActionRange,
    #[error("batch of {0} transitions (limit {MAX_BATCH})")]
    TooMany(usize),
    #[error("empty batch")]
    Empty,
    #[error("{0}")]
    Name(String),
    #[error("unexpected {got} message on this key (expected {expected})")]
    Kind { got: &'static str, expected: &'static str },
    #[error("policy version must be at least 1")]
    Version,
    #[error("episode of {got} steps (the env's limit is {limit})")]
    Length { got: u32, limit: u32 },
    #[error("run info's env spec for {0} is neither the spec table's row nor a valid env spec")]
    Spec(String),
    #[error("episode return {got} is more than the env can give in {length} steps ({most})")]
    AboveEnvMax { got: f64, most: f64, length: u32 },
}

impl Invalid {
    /// A fixed reason code, for counters (never the sender's text).
    pub fn code(&self) -> &'static str {
        match self {
            Invalid::Dims { .. } => "invalid/dims",
            Invalid::NotFinite(_) => "invalid/not_finite",
            Invalid::OutOfBounds { .. } => "invalid/out_of_bounds",
            Invalid::ActionRange => "invalid/action_range",
            Invalid::TooMany(_) => "invalid/too_many",
            Invalid::Empty => "invalid/empty",
            Invalid::Name(_) => "invalid/name",
            Invalid::Kind { .. } => "invalid/kind",
            Invalid::Version => "invalid/policy_version",
            Invalid::Length { .. } => "invalid/episode_length",
            Invalid::Spec(_) => "invalid/spec",
            Invalid::AboveEnvMax { .. } => "invalid/return_above_env_max",
        }
    }
}

/// At most `n` characters of `s` (for logs: a sender's text never floods them).
pub fn short(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_string()
    } else {
        let mut t: String = s.chars().take(n).collect();
        t.push('…');
        t
    }
}
