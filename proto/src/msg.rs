//! The messages. Each says who sends it, on which key, and who receives it.
use serde::{Deserialize, Serialize};

use crate::spec::EnvSpec;

/// Actor -> learner, on `episodes` when an actor starts: who it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    pub actor_id: String,
    /// Envs the actor steps.
    pub n_envs: u32,
    /// Evaluator (deterministic episodes, no transitions).
    pub eval: bool,
}

/// Learner -> actor, the reply of the `info` queryable: what the run is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    pub run: String,
    pub spec: EnvSpec,
    /// `sac`, `sac-v1` or `tac`.
    pub algo: String,
    /// Hidden widths of the policy network.
    pub hidden: Vec<u32>,
    /// Seed of the run (actors derive theirs from it and their index).
    pub seed: u64,
    /// The learner process's incarnation ([`PolicyWeights::epoch`]): actors
    /// accept weights and control of this epoch only, and learn it again
    /// from this reply whenever the learner's liveliness token returns, so a
    /// forged future epoch cannot lock them out of the real learner.
    pub epoch: u64,
    /// A deterministic run (`learner --lockstep`): who steps which envs and
    /// when the policy changes. `None`: actors run free.
    pub lockstep: Option<Lockstep>,
}

/// The schedule of a lockstep run: actor `a` (its place in `actors`) steps
/// envs `a·envs .. a·envs + envs - 1` of `actors.len() · envs`, sends one
/// batch per tick (vector step) with `seq` = the tick, and acts at tick `t`
/// with policy version `⌊t / sync_ticks⌋ · sync_ticks + 1`
/// (`maxent_env::lockstep`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lockstep {
    /// The actors' ids, in index order.
    pub actors: Vec<String>,
    /// Envs per actor.
    pub envs: u32,
    /// The weight-sync period, in ticks.
    pub sync_ticks: u64,
    /// Env steps (of the whole run) of uniform-random actions.
    pub start_steps: u64,
    /// The learner checkpoints after every tick `t` with `(t + 1) %
    /// checkpoint_ticks == 0` (a multiple of `sync_ticks`; 0: never), and
    /// the actors send their envs' state with those ticks' batches
    /// ([`TransitionBatch::lockstep_state`]).
    pub checkpoint_ticks: u64,
    /// The tick the run goes on from (0, or a resumed checkpoint's).
    pub start_tick: u64,
    /// A resumed run: each actor's envs as they stood before `start_tick`
    /// (`maxent_env::lockstep::GroupState` as JSON), in actor order; empty at tick 0.
    pub states: Vec<String>,
}

/// Actor -> learner, on `transitions/<actor_id>`: a batch of transitions.
/// Actions are in the policy's [-1, 1] space; `terminated` excludes
/// time-limit truncations (they bootstrap).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransitionBatch {
    pub actor_id: String,
    /// Per-actor sequence number, from 0 and +1 per batch: a gap is loss.
    pub seq: u64,
    /// Actor process incarnation (a restarted actor starts a new sequence).
    pub incarnation: u64,
    /// Version of the policy that chose these actions (0: uniform random).
    pub policy_version: u64,
    /// `[n, obs_dim]`
    pub obs: Vec<f32>,
    /// `[n, act_dim]`
    pub actions: Vec<f32>,
    /// `[n]`
    pub rewards: Vec<f32>,
    /// `[n, obs_dim]`
    pub next_obs: Vec<f32>,
    /// `[n]`
    pub terminated: Vec<bool>,
    /// `[n]`: the episode ended at this step by its time limit (it bootstraps).
    pub truncated: Vec<bool>,
    /// `[n]`: which of the actor's envs the step is from.
    pub env_index: Vec<u16>,
    /// `[n]`: the step's place in its episode (0: the first step after a
    /// reset). With `env_index` it tells the learner where episodes begin
    /// and end (return-prioritised replay ranks by episode return).
    pub episode_step: Vec<u32>,
    /// A lockstep actor's envs after this tick (`maxent_env::lockstep::GroupState`
    /// as JSON), on the run's checkpoint ticks only; `None` otherwise.
    pub lockstep_state: Option<String>,
}

impl TransitionBatch {
    /// A batch of no transitions from `actor_id` (sequence and incarnation 0).
    pub fn empty(actor_id: String, policy_version: u64) -> TransitionBatch {
        TransitionBatch {
            actor_id,
            seq: 0,
            incarnation: 0,
            policy_version,
            obs: vec![],
            actions: vec![],
            rewards: vec![],
            next_obs: vec![],
            terminated: vec![],
            truncated: vec![],
            env_index: vec![],
            episode_step: vec![],
            lockstep_state: None,
        }
    }
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }
    /// True when the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
}

/// Learner -> actors, on `policy` (broadcast) and from `policy/latest`
/// (queryable): the policy's weights in the policy safetensors format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyWeights {
    /// The learner process's incarnation (its start time, microseconds since
    /// the Unix epoch): a restarted learner's weights win even if it resumed
    /// from an older checkpoint with a lower version.
    pub epoch: u64,
    /// Monotonically increasing within an epoch, from 1.
    pub version: u64,
    /// Learner updates done when these weights were taken.
    pub updates: u64,
    /// Learner wall-clock time of publication, microseconds since the Unix epoch (for latency).
    pub published_us: u64,
    /// A `policy.safetensors` file's bytes. Encoded as one byte string
    /// (length, then the bytes: the same wire bytes as a sequence of u8, but
    /// copied in one piece rather than byte by byte, which cost every actor
    /// ~0.5 ms per Hopper policy).
    #[serde(with = "serde_bytes")]
    pub safetensors: Vec<u8>,
}

/// Actor -> learner, on `episodes`: a finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub actor_id: String,
    pub episode_return: f64,
    pub length: u32,
    /// A deterministic evaluation episode.
    pub eval: bool,
    pub policy_version: u64,
}

/// Learner -> actors, on `control`, periodically and on change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Control {
    /// The learner's epoch (as in [`RunInfo::epoch`]); actors ignore other epochs.
    pub epoch: u64,
    /// Act uniformly at random (the learner has not reached `start_steps`).
    pub warmup: bool,
    /// Asks actors to stop sending for now. Today's learner never sets it
    /// (its fair queue and each actor's flow-control window hold actors
    /// back, one id at a time); actors still obey it.
    pub paused: bool,
    /// Latest policy version.
    pub policy_version: u64,
    /// Transitions inserted into the buffer.
    pub inserted: u64,
    /// Updates done.
    pub updates: u64,
    /// Flow control: for each live actor the learner has admitted batches
    /// from (its newest incarnation), the next sequence number it expects. An actor
    /// keeps at most `--max-unacked` batches beyond its entry in flight, so
    /// what a slow link holds when the rate limiter pauses is bounded.
    pub acks: Vec<Ack>,
    /// Flow control: transitions each actor may have in flight beyond its
    /// acknowledgement (the rate limiter's error buffer, in transitions,
    /// shared among the actors alive); an actor keeps `min(--max-unacked,
    /// max(1, window / batch size))` batches in flight. 0: no advice (the
    /// warm-up).
    pub window: u64,
}

/// The learner has admitted every batch of `actor_id`'s `incarnation` below `next_seq` (or counted it lost).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ack {
    pub actor_id: String,
    pub incarnation: u64,
    pub next_seq: u64,
}

/// Every message, as the codec carries it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Message {
    Hello(Hello),
    RunInfo(RunInfo),
    Transitions(TransitionBatch),
    Policy(PolicyWeights),
    Episode(EpisodeResult),
    Control(Control),
}

impl Message {
    /// A short name of the variant, for counters and logs.
    pub fn kind(&self) -> &'static str {
        match self {
            Message::Hello(_) => "hello",
            Message::RunInfo(_) => "run_info",
            Message::Transitions(_) => "transitions",
            Message::Policy(_) => "policy",
            Message::Episode(_) => "episode",
            Message::Control(_) => "control",
        }
    }
}
