//! The one codec: `MAGIC` (4 bytes), the protocol version (u16 little
//! endian), then the [`Message`] in bincode 2 (standard config, a size
//! limit). Decoding never panics (property-tested on arbitrary bytes) and
//! [`validate`] checks dimensions against the env spec, finiteness, value
//! bounds and sizes. Every refusal has a fixed reason code
//! ([`DecodeError::code`], [`Invalid::code`]) so counters stay bounded.
pub use crate::invalid::{short, Invalid, MAX_BATCH};
use crate::keys::Keys;
use crate::msg::{Message, RunInfo, TransitionBatch};
use crate::spec::EnvSpec;

/// The first bytes of every payload.
pub const MAGIC: [u8; 4] = *b"MXNT";
/// The wire protocol version; a peer with another version is rejected.
/// 5: per-id `episodes/<id>` and `evaluations/<id>` keys; the learner's
/// signature trailer on `policy`, `control` and `info` ([`crate::sign`]).
/// 6: the run info's lockstep schedule ([`crate::msg::Lockstep`]).
/// 7: env specs beyond the table (`max_reward`, `obs_bound`, `reward_bound`
/// in [`EnvSpec`]; the learner's `--env-spec`).
pub const PROTOCOL_VERSION: u16 = 7;
/// The largest payload accepted, bytes.
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

const HEADER: usize = MAGIC.len() + 2;

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_MESSAGE_BYTES>()
}

/// Why a payload could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("payload of {0} bytes is shorter than the header")]
    TooShort(usize),
    #[error("payload does not start with the maxent magic")]
    BadMagic,
    #[error("protocol version {got}, this build speaks {PROTOCOL_VERSION}")]
    Version { got: u16 },
    #[error("payload of {0} bytes exceeds the limit")]
    TooLarge(usize),
    #[error("malformed payload: {0}")]
    Malformed(String),
    #[error("{0} trailing bytes after the message")]
    Trailing(usize),
}

impl DecodeError {
    /// A fixed reason code, for counters (never the sender's text).
    pub fn code(&self) -> &'static str {
        match self {
            DecodeError::TooShort(_) => "decode/too_short",
            DecodeError::BadMagic => "decode/bad_magic",
            DecodeError::Version { .. } => "decode/protocol_version",
            DecodeError::TooLarge(_) => "decode/too_large",
            DecodeError::Malformed(_) => "decode/malformed",
            DecodeError::Trailing(_) => "decode/trailing_bytes",
        }
    }
}

/// The default bound on every |value| of a transition (observations and
/// rewards): generous for every Gymnasium MuJoCo task, far below where the
/// critics' f32 losses overflow.
pub const DEFAULT_MAX_ABS_VALUE: f32 = 1e6;

/// Encodes a message.
pub fn encode(msg: &Message) -> Vec<u8> {
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    // Encoding into a Vec cannot fail for these types (no maps with non-serialisable keys).
    let body = bincode::serde::encode_to_vec(msg, config()).unwrap_or_default();
    out.extend_from_slice(&body);
    out
}

/// Decodes a payload (header, version, bincode body with no trailing bytes).
pub fn decode(bytes: &[u8]) -> Result<Message, DecodeError> {
    if bytes.len() < HEADER {
        return Err(DecodeError::TooShort(bytes.len()));
    }
    if bytes.len() > MAX_MESSAGE_BYTES + HEADER {
        return Err(DecodeError::TooLarge(bytes.len()));
    }
    if bytes[..4] != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    let v = u16::from_le_bytes([bytes[4], bytes[5]]);
    if v != PROTOCOL_VERSION {
        return Err(DecodeError::Version { got: v });
    }
    let (msg, used): (Message, usize) =
        bincode::serde::decode_from_slice(&bytes[HEADER..], config()).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    let rest = bytes.len() - HEADER - used;
    if rest != 0 {
        return Err(DecodeError::Trailing(rest));
    }
    Ok(msg)
}

fn dims(field: &'static str, got: usize, expected: usize) -> Result<(), Invalid> {
    if got != expected {
        return Err(Invalid::Dims { field, got, expected });
    }
    Ok(())
}

/// Every value finite and within `+-bound`.
fn bounded(field: &'static str, v: &[f32], bound: f32) -> Result<(), Invalid> {
    if !v.iter().all(|x| x.is_finite()) {
        return Err(Invalid::NotFinite(field));
    }
    if v.iter().any(|x| x.abs() > bound) {
        return Err(Invalid::OutOfBounds { field, bound });
    }
    Ok(())
}

/// Checks a transition batch against the run's env spec: sizes, finiteness,
/// every observation and reward within `+-max_abs`, actions in [-1, 1].
pub fn validate_transitions(b: &TransitionBatch, spec: &EnvSpec, max_abs: f32) -> Result<(), Invalid> {
    crate::keys::check_actor_id(&b.actor_id)?;
    let n = b.rewards.len();
    if n == 0 {
        return Err(Invalid::Empty);
    }
    if n > MAX_BATCH {
        return Err(Invalid::TooMany(n));
    }
    dims("obs", b.obs.len(), n * spec.obs_dim)?;
    dims("next_obs", b.next_obs.len(), n * spec.obs_dim)?;
    dims("actions", b.actions.len(), n * spec.act_dim)?;
    dims("terminated", b.terminated.len(), n)?;
    dims("truncated", b.truncated.len(), n)?;
    dims("env_index", b.env_index.len(), n)?;
    dims("episode_step", b.episode_step.len(), n)?;
    let (obs_limit, reward_limit) = (spec.obs_limit(max_abs), spec.reward_limit(max_abs));
    bounded("obs", &b.obs, obs_limit)?;
    bounded("next_obs", &b.next_obs, obs_limit)?;
    bounded("rewards", &b.rewards, reward_limit)?;
    bounded("actions", &b.actions, f32::MAX)?;
    if b.actions.iter().any(|a| a.abs() > 1.0) {
        return Err(Invalid::ActionRange);
    }
    Ok(())
}

/// Checks any decoded message against the run's env spec (`max_abs`: the
/// bound on transition values; episode returns may reach it times the
/// episode length).
pub fn validate(msg: &Message, spec: &EnvSpec, max_abs: f32) -> Result<(), Invalid> {
    match msg {
        Message::Transitions(b) => validate_transitions(b, spec, max_abs),
        Message::Hello(h) => crate::keys::check_actor_id(&h.actor_id),
        Message::Episode(e) => {
            crate::keys::check_actor_id(&e.actor_id)?;
            if e.length > spec.max_episode_steps {
                return Err(Invalid::Length { got: e.length, limit: spec.max_episode_steps });
            }
            let bound = spec.reward_limit(max_abs) as f64 * spec.max_episode_steps as f64;
            if !e.episode_return.is_finite() {
                Err(Invalid::NotFinite("episode_return"))
            } else if e.episode_return.abs() > bound {
                Err(Invalid::OutOfBounds { field: "episode_return", bound: bound as f32 })
            } else if let Some(most) = spec.max_reward_per_step().map(|r| r * e.length as f64).filter(|&m| e.episode_return > m) {
                Err(Invalid::AboveEnvMax { got: e.episode_return, most, length: e.length })
            } else {
                Ok(())
            }
        }
        Message::Policy(p) if p.version == 0 => Err(Invalid::Version),
        Message::RunInfo(i) => validate_run_info(i),
        Message::Policy(_) | Message::Control(_) => Ok(()),
    }
}

/// An actor that steps `ours` may join a run whose spec is `run`: the same
/// env, sizes and bounds. The error names both.
pub fn check_spec_for(run: &EnvSpec, ours: &EnvSpec) -> Result<(), String> {
    if run == ours {
        return Ok(());
    }
    Err(format!("the run's env spec is {} ({}), this actor's env is {} ({})", run.id, run.describe(), ours.id, ours.describe()))
}

/// The most actors a lockstep schedule may name.
pub const MAX_LOCKSTEP_ACTORS: usize = 1024;

/// A run info is valid only when its spec is exactly the spec table's row
/// for a built-in env id, or, for another id (a learner's `--env-spec`), a
/// spec that passes [`EnvSpec::check`]. An actor that steps a built-in env
/// knows its sizes and bounds itself and compares them
/// ([`check_spec_for`]): they never come from the wire.
pub fn validate_run_info(i: &RunInfo) -> Result<(), Invalid> {
    Keys::new(&i.run)?;
    match EnvSpec::lookup(&i.spec.id) {
        Ok(row) if row == i.spec => {}
        Ok(_) => return Err(Invalid::Spec(short(&i.spec.id, 32))),
        Err(_) if i.spec.check().is_ok() => {}
        Err(_) => return Err(Invalid::Spec(short(&i.spec.id, 32))),
    }
    if i.hidden.is_empty() || i.hidden.len() > 16 || i.hidden.iter().any(|&h| h == 0 || h > 65_536) {
        return Err(Invalid::Name("run info's hidden widths are out of range".into()));
    }
    if let Some(l) = &i.lockstep {
        let bad = |m: &str| Err(Invalid::Name(format!("run info's lockstep schedule: {m}")));
        if l.actors.is_empty() || l.actors.len() > MAX_LOCKSTEP_ACTORS {
            return bad("1 to 1024 actors");
        }
        if l.envs == 0 || l.envs > 4096 || l.sync_ticks == 0 || l.sync_ticks > 1_000_000 {
            return bad("envs in 1..=4096 and sync_ticks in 1..=1000000");
        }
        if l.checkpoint_ticks % l.sync_ticks != 0 {
            return bad("checkpoint_ticks a multiple of sync_ticks");
        }
        if (l.start_tick == 0) != l.states.is_empty() || (!l.states.is_empty() && l.states.len() != l.actors.len()) {
            return bad("one state per actor exactly when the run goes on from a tick after 0");
        }
        for (k, id) in l.actors.iter().enumerate() {
            if crate::keys::check_actor_id(id).is_err() || l.actors[..k].contains(id) {
                return bad("actor ids must be valid and distinct");
            }
        }
    }
    Ok(())
}


#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::*;
    use rand::{Rng, SeedableRng};

    fn batch(spec: &EnvSpec, n: usize) -> TransitionBatch {
        TransitionBatch {
            actor_id: "a-1".into(),
            seq: 3,
            incarnation: 9,
            policy_version: 2,
            obs: vec![0.5; n * spec.obs_dim],
            actions: vec![0.25; n * spec.act_dim],
            rewards: vec![1.0; n],
            next_obs: vec![-0.5; n * spec.obs_dim],
            terminated: vec![false; n],
            truncated: vec![false; n],
            env_index: vec![0; n],
            episode_step: (0..n as u32).collect(),
            lockstep_state: None,
        }
    }

    #[test]
    fn round_trip_every_message() {
        let spec = EnvSpec::lookup("Hopper-v5").unwrap();
        let msgs = vec![
            Message::Hello(Hello { actor_id: "x".into(), n_envs: 4, eval: false }),
            Message::RunInfo(RunInfo { run: "r".into(), spec: spec.clone(), algo: "sac".into(), hidden: vec![256, 256], seed: 1, epoch: 5, lockstep: None }),
            Message::RunInfo(RunInfo {
                run: "r".into(),
                spec: spec.clone(),
                algo: "sac".into(),
                hidden: vec![256, 256],
                seed: 1,
                epoch: 5,
                lockstep: Some(crate::msg::Lockstep { actors: vec!["a1".into(), "a2".into()], envs: 2, sync_ticks: 1, start_steps: 100, checkpoint_ticks: 50, start_tick: 0, states: vec![] }),
            }),
            Message::Transitions(batch(&spec, 7)),
            Message::Policy(PolicyWeights { epoch: 11, version: 1, updates: 5, published_us: 7, safetensors: vec![1, 2, 3] }),
            Message::Episode(EpisodeResult { actor_id: "x".into(), episode_return: 12.5, length: 100, eval: true, policy_version: 3 }),
            Message::Control(Control { epoch: 5, warmup: true, paused: false, policy_version: 0, inserted: 10, updates: 0, acks: vec![], window: 0 }),
        ];
        for m in msgs {
            let b = encode(&m);
            assert_eq!(&b[..4], b"MXNT");
            assert_eq!(decode(&b).unwrap(), m);
            assert!(validate(&m, &spec, DEFAULT_MAX_ABS_VALUE).is_ok());
        }
    }

    /// The policy file travels as one byte string, and its wire bytes are
    /// those of a plain sequence of u8 (wire protocol unchanged): a peer
    /// that encodes the file as a sequence decodes the same message.
    #[test]
    fn policy_bytes_keep_the_sequence_wire_format() {
        #[derive(serde::Serialize)]
        struct AsSequence {
            epoch: u64,
            version: u64,
            updates: u64,
            published_us: u64,
            safetensors: Vec<u8>,
        }
        let file: Vec<u8> = (0..70_000u32).map(|i| (i * 7 % 251) as u8).collect();
        let w = PolicyWeights { epoch: 3, version: 9, updates: 900, published_us: 12, safetensors: file.clone() };
        let ours = bincode::serde::encode_to_vec(&w, config()).unwrap();
        let seq = bincode::serde::encode_to_vec(&AsSequence { epoch: 3, version: 9, updates: 900, published_us: 12, safetensors: file }, config()).unwrap();
        assert_eq!(ours, seq);
        let (back, used): (PolicyWeights, usize) = bincode::serde::decode_from_slice(&seq, config()).unwrap();
        assert_eq!((back, used), (w, seq.len()));
        // A length beyond the payload is an error, not a read past it.
        let mut cut = encode(&Message::Policy(PolicyWeights { epoch: 3, version: 9, updates: 900, published_us: 12, safetensors: vec![5; 1000] }));
        cut.truncate(cut.len() - 10);
        assert!(matches!(decode(&cut), Err(DecodeError::Malformed(_))));
    }

    #[test]
    fn header_problems_are_named() {
        let m = encode(&Message::Control(Control { epoch: 1, warmup: false, paused: false, policy_version: 1, inserted: 0, updates: 0, acks: vec![], window: 0 }));
        assert_eq!(decode(&m[..3]), Err(DecodeError::TooShort(3)));
        let mut bad = m.clone();
        bad[0] = b'X';
        assert_eq!(decode(&bad), Err(DecodeError::BadMagic));
        let mut v2 = m.clone();
        v2[4] = 1;
        assert_eq!(decode(&v2), Err(DecodeError::Version { got: 1 }));
        let mut long = m.clone();
        long.push(0);
        assert_eq!(decode(&long), Err(DecodeError::Trailing(1)));
        assert!(matches!(decode(&m[..m.len() - 1]), Err(DecodeError::Malformed(_))));
    }

    #[test]
    fn invalid_batches_are_refused_with_a_reason() {
        let spec = EnvSpec::lookup("Hopper-v5").unwrap();
        let mut b = batch(&spec, 4);
        b.obs.pop();
        assert!(matches!(validate_transitions(&b, &spec, DEFAULT_MAX_ABS_VALUE), Err(Invalid::Dims { field: "obs", .. })));
        let mut b = batch(&spec, 4);
        b.rewards[2] = f32::NAN;
        assert_eq!(validate_transitions(&b, &spec, DEFAULT_MAX_ABS_VALUE), Err(Invalid::NotFinite("rewards")));
        let mut b = batch(&spec, 4);
        b.actions[0] = 1.5;
        assert_eq!(validate_transitions(&b, &spec, DEFAULT_MAX_ABS_VALUE), Err(Invalid::ActionRange));
        let other = EnvSpec::lookup("Walker2d-v5").unwrap();
        assert!(matches!(validate_transitions(&batch(&other, 2), &spec, DEFAULT_MAX_ABS_VALUE), Err(Invalid::Dims { .. })));
        let mut b = batch(&spec, 4);
        b.rewards[1] = 3e38; // finite, but it would overflow the critics' losses
        assert_eq!(validate_transitions(&b, &spec, DEFAULT_MAX_ABS_VALUE), Err(Invalid::OutOfBounds { field: "rewards", bound: 1e6 }));
        let mut b = batch(&spec, 4);
        b.next_obs[5] = -2e6;
        assert_eq!(validate_transitions(&b, &spec, DEFAULT_MAX_ABS_VALUE).map_err(|e| e.code()), Err("invalid/out_of_bounds"));
        assert!(validate_transitions(&b, &spec, 1e7).is_ok(), "the bound is configurable");
        let mut b = batch(&spec, 1);
        b.actor_id = "../x".into();
        assert!(matches!(validate_transitions(&b, &spec, DEFAULT_MAX_ABS_VALUE), Err(Invalid::Name(_))));
    }

    #[test]
    fn run_info_must_be_the_spec_tables_row() {
        let spec = EnvSpec::lookup("Hopper-v5").unwrap();
        let good = RunInfo { run: "r".into(), spec: spec.clone(), algo: "sac".into(), hidden: vec![256, 256], seed: 1, epoch: 5, lockstep: None };
        assert!(validate_run_info(&good).is_ok());
        let mut wide = good.clone();
        wide.spec.act_high = vec![3e38; 3];
        assert_eq!(validate_run_info(&wide).map_err(|e| e.code()), Err("invalid/spec"));
        let mut short_act = good.clone();
        short_act.spec.act_dim = 2; // would index past the bounds in the actor
        assert!(validate_run_info(&short_act).is_err());
        // An id the table does not have: a learner's --env-spec, valid when the spec is.
        let mut users = good.clone();
        users.spec.id = "Pendulum-v1".into();
        assert!(validate_run_info(&users).is_ok());
        let mut crossed = users.clone();
        crossed.spec.act_low = vec![2.0; 3];
        assert_eq!(validate_run_info(&crossed).map_err(|e| e.code()), Err("invalid/spec"));
        let mut sizes = users.clone();
        sizes.spec.act_dim = 2;
        assert!(validate_run_info(&sizes).is_err(), "bounds of another size than the actions");
        let mut no_limit = users.clone();
        no_limit.spec.max_episode_steps = 0;
        assert!(validate_run_info(&no_limit).is_err());
        let mut huge = good.clone();
        huge.hidden = vec![1 << 30];
        assert!(validate_run_info(&huge).is_err());
        let schedule = |actors: &[&str], envs: u32, sync_ticks: u64| {
            let mut i = good.clone();
            i.lockstep = Some(crate::msg::Lockstep { actors: actors.iter().map(|a| a.to_string()).collect(), envs, sync_ticks, start_steps: 0, checkpoint_ticks: 0, start_tick: 0, states: vec![] });
            validate_run_info(&i).is_ok()
        };
        assert!(schedule(&["a1", "a2"], 2, 1));
        assert!(!schedule(&[], 2, 1), "no actor");
        assert!(!schedule(&["a1", "a1"], 2, 1), "an actor twice");
        assert!(!schedule(&["a/1"], 2, 1), "not an actor id");
        assert!(!schedule(&["a1"], 0, 1), "no env");
        assert!(!schedule(&["a1"], 1, 0), "no sync period");
    }

    #[test]
    fn episodes_are_bounded_by_the_env() {
        let spec = EnvSpec::lookup("Reacher-v5").unwrap();
        let e = |ret: f64, length: u32| Message::Episode(EpisodeResult { actor_id: "a".into(), episode_return: ret, length, eval: true, policy_version: 1 });
        assert!(validate(&e(-3.5, 50), &spec, DEFAULT_MAX_ABS_VALUE).is_ok());
        assert_eq!(validate(&e(1.0, 51), &spec, DEFAULT_MAX_ABS_VALUE).map_err(|e| e.code()), Err("invalid/episode_length"));
        assert_eq!(validate(&e(1e300, 10), &spec, DEFAULT_MAX_ABS_VALUE).map_err(|e| e.code()), Err("invalid/out_of_bounds"));
        assert_eq!(validate(&e(f64::NAN, 10), &spec, DEFAULT_MAX_ABS_VALUE).map_err(|e| e.code()), Err("invalid/not_finite"));
        // Reacher's every reward term is a cost: no episode returns more than 0.
        assert_eq!(validate(&e(1.0, 10), &spec, DEFAULT_MAX_ABS_VALUE).map_err(|e| e.code()), Err("invalid/return_above_env_max"));
        // InvertedPendulum gives at most 1 a step: the forged 999999 of issue 26, and one step too many.
        let ip = EnvSpec::lookup("InvertedPendulum-v5").unwrap();
        assert!(validate(&e(1000.0, 1000), &ip, DEFAULT_MAX_ABS_VALUE).is_ok());
        assert_eq!(validate(&e(999_999.0, 1000), &ip, DEFAULT_MAX_ABS_VALUE).map_err(|e| e.code()), Err("invalid/return_above_env_max"));
        assert_eq!(validate(&e(11.0, 10), &ip, DEFAULT_MAX_ABS_VALUE).map_err(|e| e.code()), Err("invalid/return_above_env_max"));
        for id in crate::ENV_SPECS {
            assert!(EnvSpec::lookup(id).unwrap().max_reward_per_step().is_some_and(|r| r >= 0.0), "{id}");
        }
    }

    #[test]
    fn reasons_never_quote_a_long_sender_text() {
        let long = "x".repeat(10_000);
        let e = crate::keys::check_actor_id(&long).unwrap_err();
        assert!(e.to_string().len() < 200, "{}", e.to_string().len());
        assert_eq!(e.code(), "invalid/name");
    }

    /// Property: no input makes the decoder panic (random bytes, and random
    /// corruptions and truncations of valid payloads).
    #[test]
    fn decoder_never_panics_on_arbitrary_bytes() {
        let spec = EnvSpec::lookup("Ant-v5").unwrap();
        let good = encode(&Message::Transitions(batch(&spec, 3)));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        for i in 0..20_000 {
            let bytes: Vec<u8> = match i % 4 {
                0 => (0..rng.random_range(0..200)).map(|_| rng.random()).collect(),
                1 => {
                    let mut b = good.clone();
                    for _ in 0..rng.random_range(1..8) {
                        let k = rng.random_range(0..b.len());
                        b[k] = rng.random();
                    }
                    b
                }
                2 => good[..rng.random_range(0..good.len())].to_vec(),
                _ => {
                    // A valid header followed by noise (huge length prefixes included).
                    let mut b = good[..HEADER].to_vec();
                    b.extend((0..rng.random_range(0..64)).map(|_| rng.random::<u8>() | 0xf0));
                    b
                }
            };
            if let Ok(m) = decode(&bytes) {
                let _ = validate(&m, &spec, DEFAULT_MAX_ABS_VALUE);
            }
        }
    }
}
