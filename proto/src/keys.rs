//! Key expressions, all under one run namespace `maxent/<run>/...`, so two
//! runs on the same zenoh network never see each other's messages.
use crate::invalid::{short, Invalid};

/// The keys of one run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    run: String,
}

impl Keys {
    /// Keys for run `run` (letters, digits, `-` and `_` only).
    pub fn new(run: &str) -> Result<Keys, Invalid> {
        if run.is_empty() || run.len() > 64 || !run.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
            return Err(Invalid::Name(format!("run name {:?}: use 1-64 letters, digits, '-' or '_'", short(run, 32))));
        }
        Ok(Keys { run: run.to_string() })
    }
    /// The run name.
    pub fn run(&self) -> &str {
        &self.run
    }
    /// Actor -> learner: [`crate::msg::TransitionBatch`] of actor `id`.
    pub fn transitions(&self, id: &str) -> String {
        format!("maxent/{}/transitions/{id}", self.run)
    }
    /// What the learner subscribes to for transitions.
    pub fn transitions_all(&self) -> String {
        format!("maxent/{}/transitions/*", self.run)
    }
    /// Learner -> actors: [`crate::msg::PolicyWeights`] broadcast.
    pub fn policy(&self) -> String {
        format!("maxent/{}/policy", self.run)
    }
    /// What actor `id` queries for the latest [`crate::msg::PolicyWeights`]
    /// (late joiners). The id in the key is what the learner's access control
    /// binds to the asker's certificate and its query rate limit counts by.
    pub fn policy_latest(&self, id: &str) -> String {
        format!("maxent/{}/policy/latest/{id}", self.run)
    }
    /// The learner's latest-policy queryable.
    pub fn policy_latest_all(&self) -> String {
        format!("maxent/{}/policy/latest/*", self.run)
    }
    /// What actor `id` queries for [`crate::msg::RunInfo`] (the env spec and the run's state).
    pub fn info(&self, id: &str) -> String {
        format!("maxent/{}/info/{id}", self.run)
    }
    /// The learner's info queryable.
    pub fn info_all(&self) -> String {
        format!("maxent/{}/info/*", self.run)
    }
    /// Actor `id` -> learner: its [`crate::msg::Hello`] and training [`crate::msg::EpisodeResult`]s.
    pub fn episodes(&self, id: &str) -> String {
        format!("maxent/{}/episodes/{id}", self.run)
    }
    /// What the learner subscribes to for training episodes.
    pub fn episodes_all(&self) -> String {
        format!("maxent/{}/episodes/*", self.run)
    }
    /// Evaluator `id` -> learner: its [`crate::msg::Hello`] and evaluation
    /// [`crate::msg::EpisodeResult`]s (only evaluator certificates may put here).
    pub fn evaluations(&self, id: &str) -> String {
        format!("maxent/{}/evaluations/{id}", self.run)
    }
    /// What the learner subscribes to for evaluations.
    pub fn evaluations_all(&self) -> String {
        format!("maxent/{}/evaluations/*", self.run)
    }
    /// Learner -> actors: [`crate::msg::Control`] (warm-up, flow control).
    pub fn control(&self) -> String {
        format!("maxent/{}/control", self.run)
    }
    /// Liveliness token of actor `id`.
    pub fn alive(&self, id: &str) -> String {
        format!("maxent/{}/alive/{id}", self.run)
    }
    /// The actor id a `transitions/<id>` key names (None for any other key).
    pub fn actor_of_transitions_key<'a>(&self, key: &'a str) -> Option<&'a str> {
        self.id_in(key, "transitions")
    }
    /// The id a per-actor key `maxent/<run>/<family>/<id>` names (`family`:
    /// `transitions`, `episodes`, `evaluations`, `alive`, `info`,
    /// `policy/latest`); None for any other key, and for an id with a
    /// wildcard (`*`, `$`): a key names one id or none.
    pub fn id_in<'a>(&self, key: &'a str, family: &str) -> Option<&'a str> {
        let id = key.strip_prefix("maxent/")?.strip_prefix(self.run.as_str())?.strip_prefix('/')?.strip_prefix(family)?.strip_prefix('/')?;
        (!id.is_empty() && !id.contains(['/', '*', '$'])).then_some(id)
    }
    /// The learner's liveliness token (actors watch it).
    pub fn alive_learner(&self) -> String {
        self.alive(LEARNER_ALIVE_ID)
    }
    /// Every key of the run (the access-control rules of the learner's own certificate).
    pub fn everything(&self) -> String {
        format!("maxent/{}/**", self.run)
    }
    /// What the learner watches for actor liveliness.
    pub fn alive_all(&self) -> String {
        format!("maxent/{}/alive/*", self.run)
    }
}

/// The id in the learner's liveliness key (`alive/learner`), which no actor may take.
const LEARNER_ALIVE_ID: &str = "learner";

/// Checks an actor id (one key chunk: letters, digits, `-`, `_`, `.`).
pub fn check_actor_id(id: &str) -> Result<(), Invalid> {
    if id.is_empty() || id.len() > 64 || !id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')) {
        return Err(Invalid::Name(format!("actor id {:?}: use 1-64 letters, digits, '-', '_' or '.'", short(id, 32))));
    }
    if id == LEARNER_ALIVE_ID {
        return Err(Invalid::Name("actor id \"learner\" is reserved (the learner's liveliness token)".into()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_with_key_syntax_are_rejected() {
        for bad in ["", "a/b", "a*", "$x", "a b", "ä"] {
            assert!(Keys::new(bad).is_err(), "{bad:?}");
            assert!(check_actor_id(bad).is_err(), "{bad:?}");
        }
        let k = Keys::new("exp-1").unwrap();
        assert_eq!(k.transitions("a1"), "maxent/exp-1/transitions/a1");
        assert_eq!(k.alive_all(), "maxent/exp-1/alive/*");
        assert_eq!(k.alive_learner(), "maxent/exp-1/alive/learner");
        assert_eq!(k.everything(), "maxent/exp-1/**");
        assert_eq!(k.id_in(&k.episodes("a1"), "episodes"), Some("a1"));
        assert_eq!(k.id_in(&k.evaluations("e.1"), "evaluations"), Some("e.1"));
        assert_eq!(k.id_in(&k.episodes("a1"), "evaluations"), None, "the family is part of the key");
        assert_eq!(k.id_in("maxent/exp-1/episodes/a/b", "episodes"), None);
        assert_eq!(k.id_in("maxent/exp-2/episodes/a1", "episodes"), None, "another run");
        assert!(check_actor_id("learner").is_err(), "the learner's liveliness id is not an actor's");
    }
}
