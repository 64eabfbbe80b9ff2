//! What may reach the actor's policy, in one place.
//!
//! An actor hears three things from the network: the `info` reply (the
//! run's env spec and the learner's epoch), policy weights (`policy`
//! broadcasts and `policy/latest` replies) and `control`. Each passes a gate
//! here before it changes anything:
//!
//! - [`accept_info`]: a `RunInfo` for this run whose env spec is exactly the
//!   spec table's row (sizes and bounds never come from the wire).
//! - [`PolicyGate`]: weights of the learner's current epoch (learned from
//!   the info reply, learned again when the learner's liveliness token
//!   returns), newer than the applied ones, whose file is a well-formed
//!   finite policy for the run's env; acting uses the spec's action bounds.
//! - [`accept_control`]: control of the learner's current epoch.
//!
//! Refusals are counted by fixed reason code ([`Refusals`]).

use maxent_proto::codec::{self, Invalid};
use maxent_proto::msg::{Control, PolicyWeights, RunInfo};
use maxent_proto::policy::PolicyNet;
use maxent_proto::{EnvSpec, Message};

pub use maxent_net::Refusals;

/// A refusal: a fixed code and a detail for the log.
pub type Refusal = (&'static str, String);

fn decode(bytes: &[u8]) -> Result<Message, Refusal> {
    codec::decode(bytes).map_err(|e| (e.code(), e.to_string()))
}

/// Accepts an `info` reply for run `run`.
pub fn accept_info(bytes: &[u8], run: &str) -> Result<RunInfo, Refusal> {
    match decode(bytes)? {
        Message::RunInfo(i) => {
            codec::validate_run_info(&i).map_err(|e| (e.code(), e.to_string()))?;
            if i.run != run {
                return Err(("info/other_run", format!("info of run {:?}", codec::short(&i.run, 32))));
            }
            Ok(i)
        }
        m => {
            let e = Invalid::Kind { got: m.kind(), expected: "run_info" };
            Err((e.code(), e.to_string()))
        }
    }
}

/// Accepts a `control` message of the learner's epoch.
pub fn accept_control(bytes: &[u8], epoch: u64) -> Result<Control, Refusal> {
    match decode(bytes)? {
        Message::Control(c) if c.epoch == epoch => Ok(c),
        Message::Control(c) => Err(("epoch/other", format!("control of epoch {}, the learner's is {epoch}", c.epoch))),
        m => {
            let e = Invalid::Kind { got: m.kind(), expected: "control" };
            Err((e.code(), e.to_string()))
        }
    }
}

/// Decodes a policy payload and checks its envelope against the learner's
/// epoch (the weights themselves are checked by [`PolicyGate::load`]).
pub fn accept_weights(bytes: &[u8], epoch: u64) -> Result<PolicyWeights, Refusal> {
    match decode(bytes)? {
        Message::Policy(w) if w.version == 0 => Err((Invalid::Version.code(), Invalid::Version.to_string())),
        Message::Policy(w) if w.epoch != epoch => Err(("epoch/other", format!("weights of epoch {}, the learner's is {epoch}", w.epoch))),
        Message::Policy(w) => Ok(w),
        m => {
            let e = Invalid::Kind { got: m.kind(), expected: "policy" };
            Err((e.code(), e.to_string()))
        }
    }
}

/// The applied policy's identity and what the next one must be.
#[derive(Debug, Clone)]
pub struct PolicyGate {
    spec: EnvSpec,
    /// (epoch, version) of the applied weights.
    applied: (u64, u64),
}

impl PolicyGate {
    pub fn new(spec: EnvSpec) -> PolicyGate {
        PolicyGate { spec, applied: (0, 0) }
    }

    /// (epoch, version) of the applied weights ((0, 0): none yet).
    pub fn applied(&self) -> (u64, u64) {
        self.applied
    }

    /// Whether weights `w` would replace the applied ones, for a learner of `epoch`.
    pub fn wants(&self, w: &PolicyWeights, epoch: u64) -> bool {
        w.epoch == epoch && (w.epoch != self.applied.0 || w.version > self.applied.1)
    }

    /// Loads weights `w` for a learner of `epoch`: the network to act with,
    /// or why not. Changes nothing on refusal.
    pub fn load(&mut self, w: &PolicyWeights, epoch: u64) -> Result<PolicyNet, Refusal> {
        if w.epoch != epoch {
            return Err(("epoch/other", format!("weights of epoch {}, the learner's is {epoch}", w.epoch)));
        }
        if !self.wants(w, epoch) {
            return Err(("policy/not_newer", format!("version {} after {}", w.version, self.applied.1)));
        }
        let net = PolicyNet::for_env(&w.safetensors, &self.spec).map_err(|e| ("policy/bad_file", e.to_string()))?;
        self.applied = (w.epoch, w.version);
        Ok(net)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> EnvSpec {
        EnvSpec::lookup("InvertedPendulum-v5").unwrap()
    }

    fn info() -> RunInfo {
        RunInfo { run: "r".into(), spec: spec(), algo: "sac".into(), hidden: vec![8], seed: 1, epoch: 7, lockstep: None }
    }

    #[test]
    fn info_must_be_this_runs_and_the_tables_row() {
        assert_eq!(accept_info(&codec::encode(&Message::RunInfo(info())), "r").map(|i| i.epoch), Ok(7));
        assert_eq!(accept_info(&codec::encode(&Message::RunInfo(info())), "other").map_err(|e| e.0), Err("info/other_run"));
        let mut wide = info();
        wide.spec.act_low = vec![-3e38];
        assert_eq!(accept_info(&codec::encode(&Message::RunInfo(wide)), "r").map_err(|e| e.0), Err("invalid/spec"));
        let mut fewer = info();
        fewer.spec.act_dim = 0;
        assert!(accept_info(&codec::encode(&Message::RunInfo(fewer)), "r").is_err());
        assert_eq!(accept_info(b"junk", "r").map_err(|e| e.0), Err("decode/too_short"));
    }

    #[test]
    fn control_of_another_epoch_is_ignored() {
        let c = Control { epoch: 7, warmup: false, paused: true, policy_version: 3, inserted: 1, updates: 1, acks: vec![], window: 0 };
        assert!(accept_control(&codec::encode(&Message::Control(c.clone())), 7).is_ok());
        assert_eq!(accept_control(&codec::encode(&Message::Control(c)), 8).map_err(|e| e.0), Err("epoch/other"));
    }

    #[test]
    fn a_forged_future_epoch_cannot_lock_the_actor_out() {
        let mut g = PolicyGate::new(spec());
        let forged = PolicyWeights { epoch: u64::MAX, version: u64::MAX, updates: 0, published_us: 0, safetensors: vec![] };
        assert_eq!(accept_weights(&codec::encode(&Message::Policy(forged.clone())), 7).map_err(|e| e.0), Err("epoch/other"));
        assert_eq!(g.load(&forged, 7).map(|_| ()).map_err(|e| e.0), Err("epoch/other"));
        assert_eq!(g.applied(), (0, 0));
        let real = PolicyWeights { epoch: 7, version: 2, updates: 0, published_us: 0, safetensors: vec![1, 2] };
        assert!(g.wants(&real, 7));
        assert_eq!(g.load(&real, 7).map(|_| ()).map_err(|e| e.0), Err("policy/bad_file"), "a bad file changes nothing");
        assert_eq!(g.applied(), (0, 0));
    }
}
