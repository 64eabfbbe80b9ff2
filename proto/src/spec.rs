//! The env spec table: what each Gymnasium v5 MuJoCo task looks like from the
//! outside. The actor's tests check every entry against the MuJoCo model and
//! against gymnasium itself.
use serde::{Deserialize, Serialize};

/// The outside shape of one environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Gymnasium id, e.g. `Hopper-v5`.
    pub id: String,
    /// Length of an observation vector.
    pub obs_dim: usize,
    /// Length of an action vector.
    pub act_dim: usize,
    /// Lower bound of each action component (the actuator ctrlrange), in the env's control units.
    pub act_low: Vec<f32>,
    /// Upper bound of each action component.
    pub act_high: Vec<f32>,
    /// Steps after which an episode is truncated (gymnasium's `max_episode_steps`).
    pub max_episode_steps: u32,
    /// The most reward one step can give, reward units: an episode claiming
    /// more than this times its length is refused. `None`: no such bound
    /// (an env spec file may leave it out).
    pub max_reward: Option<f64>,
    /// The learner admits no observation component with |value| above this
    /// (observation units). `None`: the learner's `--max-abs-value`.
    pub obs_bound: Option<f32>,
    /// The learner admits no reward with |value| above this (reward units).
    /// `None`: the learner's `--max-abs-value`.
    pub reward_bound: Option<f32>,
}

/// A static row of the table.
struct Row {
    id: &'static str,
    obs_dim: usize,
    act_dim: usize,
    bound: f32,
    max_episode_steps: u32,
    /// The most reward one step can give (see [`EnvSpec::max_reward_per_step`]).
    max_reward: f64,
}

const fn row(id: &'static str, obs_dim: usize, act_dim: usize, bound: f32, max_episode_steps: u32, max_reward: f64) -> Row {
    Row { id, obs_dim, act_dim, bound, max_episode_steps, max_reward }
}

/// Every task maxent knows, with gymnasium 1.4.0's default options.
const ROWS: &[Row] = &[
    row("Hopper-v5", 11, 3, 1.0, 1000, 51.0),
    row("Walker2d-v5", 17, 6, 1.0, 1000, 51.0),
    row("HalfCheetah-v5", 17, 6, 1.0, 1000, 50.0),
    row("Ant-v5", 105, 8, 1.0, 1000, 51.0),
    row("Humanoid-v5", 348, 17, 0.4, 1000, 67.5),
    row("Swimmer-v5", 8, 2, 1.0, 1000, 50.0),
    row("Pusher-v5", 23, 7, 2.0, 100, 0.0),
    row("InvertedPendulum-v5", 4, 1, 3.0, 1000, 1.0),
    row("InvertedDoublePendulum-v5", 9, 1, 1.0, 1000, 10.0),
    row("Reacher-v5", 10, 2, 1.0, 50, 0.0),
    row("HumanoidStandup-v5", 348, 17, 0.4, 1000, 2001.0),
];

/// The ids of [`ROWS`], in table order.
pub const ENV_SPECS: [&str; 11] = [
    "Hopper-v5",
    "Walker2d-v5",
    "HalfCheetah-v5",
    "Ant-v5",
    "Humanoid-v5",
    "Swimmer-v5",
    "Pusher-v5",
    "InvertedPendulum-v5",
    "InvertedDoublePendulum-v5",
    "Reacher-v5",
    "HumanoidStandup-v5",
];

/// The largest observation an env spec may declare (values).
pub const MAX_OBS_DIM: usize = 65_536;
/// The largest action an env spec may declare (values).
pub const MAX_ACT_DIM: usize = 4_096;

/// Why an env spec (a user's `--env-spec` file, or a run info's) cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    #[error("env spec {id:?}: {what}")]
    Bad { id: String, what: String },
    #[error(
        "env spec {id:?} differs from maxent's built-in {id}: the file says {file}, the built-in table says {table} \
         (leave the built-in id to its row, or give your env another id)"
    )]
    Builtin { id: String, file: String, table: String },
}

/// An env id that is not in the table.
#[derive(Debug, Clone, thiserror::Error)]
#[error("unknown env id {id:?}; known ids: {}", ENV_SPECS.join(", "))]
pub struct UnknownEnv {
    /// The id asked for.
    pub id: String,
}

impl EnvSpec {
    /// Looks an env up by its Gymnasium id.
    pub fn lookup(id: &str) -> Result<EnvSpec, UnknownEnv> {
        let r = ROWS.iter().find(|r| r.id == id).ok_or_else(|| UnknownEnv { id: id.to_string() })?;
        Ok(EnvSpec {
            id: r.id.to_string(),
            obs_dim: r.obs_dim,
            act_dim: r.act_dim,
            act_low: vec![-r.bound; r.act_dim],
            act_high: vec![r.bound; r.act_dim],
            max_episode_steps: r.max_episode_steps,
            max_reward: Some(r.max_reward),
            obs_bound: None,
            reward_bound: None,
        })
    }

    /// Checks a spec that does not come from the table (an `--env-spec`
    /// file, a run info of such a run): sizes in range, action bounds finite
    /// with low < high, an episode limit, optional bounds positive and
    /// finite. A spec naming a built-in id must be exactly that row.
    pub fn check(&self) -> Result<(), SpecError> {
        let id = crate::invalid::short(&self.id, 64);
        let bad = |what: String| Err(SpecError::Bad { id: id.clone(), what });
        if self.id.is_empty() || self.id.len() > 128 || !self.id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | ':' | '/')) {
            return bad("the id must be 1-128 letters, digits, '-', '_', '.', ':' or '/'".into());
        }
        if !(1..=MAX_OBS_DIM).contains(&self.obs_dim) {
            return bad(format!("obs_dim {} is not in 1..={MAX_OBS_DIM}", self.obs_dim));
        }
        if !(1..=MAX_ACT_DIM).contains(&self.act_dim) {
            return bad(format!("act_dim {} is not in 1..={MAX_ACT_DIM}", self.act_dim));
        }
        if self.act_low.len() != self.act_dim || self.act_high.len() != self.act_dim {
            return bad(format!("act_low and act_high need act_dim = {} values each (they have {} and {})", self.act_dim, self.act_low.len(), self.act_high.len()));
        }
        for (k, (&lo, &hi)) in self.act_low.iter().zip(&self.act_high).enumerate() {
            if !lo.is_finite() || !hi.is_finite() {
                return bad(format!("action bound {k} is not finite ({lo}, {hi})"));
            }
            if lo >= hi {
                return bad(format!("action bound {k}: act_low {lo} is not below act_high {hi}"));
            }
            if hi - lo > 1e6 {
                return bad(format!("action bound {k}: a range of {} (at most 1e6)", hi - lo));
            }
        }
        if self.max_episode_steps == 0 {
            return bad("max_episode_steps must be at least 1".into());
        }
        if self.max_reward.is_some_and(|r| !r.is_finite()) {
            return bad("max_reward must be a finite number (or left out)".into());
        }
        for (name, b) in [("obs_bound", self.obs_bound), ("reward_bound", self.reward_bound)] {
            if b.is_some_and(|b| !(b.is_finite() && b > 0.0)) {
                return bad(format!("{name} must be a positive finite number (or left out)"));
            }
        }
        if let Ok(row) = EnvSpec::lookup(&self.id) {
            if row != *self {
                return Err(SpecError::Builtin { id: self.id.clone(), file: self.describe(), table: row.describe() });
            }
        }
        Ok(())
    }

    /// The spec in one line (for messages that name two specs).
    pub fn describe(&self) -> String {
        let mut s = format!(
            "obs_dim {}, act_dim {}, act_low {:?}, act_high {:?}, max_episode_steps {}",
            self.obs_dim, self.act_dim, self.act_low, self.act_high, self.max_episode_steps
        );
        if let Some(r) = self.max_reward {
            s += &format!(", max_reward {r}");
        }
        if let Some(b) = self.obs_bound {
            s += &format!(", obs_bound {b}");
        }
        if let Some(b) = self.reward_bound {
            s += &format!(", reward_bound {b}");
        }
        s
    }

    /// The |value| bound on observations the learner admits, given its `--max-abs-value`.
    pub fn obs_limit(&self, max_abs: f32) -> f32 {
        self.obs_bound.map_or(max_abs, |b| b.min(max_abs))
    }

    /// The |value| bound on rewards the learner admits, given its `--max-abs-value`.
    pub fn reward_limit(&self, max_abs: f32) -> f32 {
        self.reward_bound.map_or(max_abs, |b| b.min(max_abs))
    }

    /// Whether `id` names a row of the built-in table.
    pub fn is_builtin(id: &str) -> bool {
        ROWS.iter().any(|r| r.id == id)
    }

    /// The most reward one step of this env can give, from gymnasium's v5
    /// reward with its default weights: exact where the reward is bounded
    /// (InvertedPendulum 1, InvertedDoublePendulum's alive bonus 10,
    /// Reacher and Pusher 0: every term is a cost); where it grows with the
    /// robot's speed, at a forward speed of 50 m/s (about three times the
    /// fastest published HalfCheetah, ~17 m/s at a return of 17k) plus the
    /// healthy bonus; HumanoidStandup at a torso 6 m up (`z / 0.003 + 1`).
    /// An episode claiming more than this times its length is refused.
    /// An env spec file's own value (`max_reward`), or `None` where it gives none.
    pub fn max_reward_per_step(&self) -> Option<f64> {
        self.max_reward
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_and_id_list_agree() {
        assert_eq!(ROWS.len(), ENV_SPECS.len());
        for (r, id) in ROWS.iter().zip(ENV_SPECS) {
            assert_eq!(r.id, id);
            assert!(EnvSpec::lookup(id).is_ok());
        }
    }

    fn pendulum() -> EnvSpec {
        EnvSpec {
            id: "Pendulum-v1".into(),
            obs_dim: 3,
            act_dim: 1,
            act_low: vec![-2.0],
            act_high: vec![2.0],
            max_episode_steps: 200,
            max_reward: Some(0.0),
            obs_bound: Some(10.0),
            reward_bound: None,
        }
    }

    #[test]
    fn every_row_passes_its_own_check_and_a_users_spec_is_checked() {
        for id in ENV_SPECS {
            EnvSpec::lookup(id).unwrap().check().unwrap();
        }
        pendulum().check().unwrap();
        let fails = |f: &dyn Fn(&mut EnvSpec), needle: &str| {
            let mut s = pendulum();
            f(&mut s);
            let e = s.check().expect_err(needle).to_string();
            assert!(e.contains(needle), "{e:?} should say {needle:?}");
        };
        fails(&|s| s.obs_dim = 0, "obs_dim 0");
        fails(&|s| s.act_dim = 0, "act_dim 0");
        fails(&|s| s.act_low = vec![-2.0, -2.0], "act_low and act_high");
        fails(&|s| s.act_low = vec![3.0], "not below act_high");
        fails(&|s| s.act_high = vec![f32::NAN], "not finite");
        fails(&|s| s.act_low = vec![f32::NEG_INFINITY], "not finite");
        fails(&|s| s.max_episode_steps = 0, "max_episode_steps");
        fails(&|s| s.max_reward = Some(f64::NAN), "max_reward");
        fails(&|s| s.obs_bound = Some(-1.0), "obs_bound");
        fails(&|s| s.reward_bound = Some(f32::INFINITY), "reward_bound");
        fails(&|s| s.id = "a b".into(), "the id");
        // A file may not redefine a built-in row: the message names both.
        let mut hopper = EnvSpec::lookup("Hopper-v5").unwrap();
        hopper.obs_dim = 12;
        let e = hopper.check().unwrap_err().to_string();
        assert!(e.contains("obs_dim 12") && e.contains("obs_dim 11"), "{e}");
        assert_eq!(pendulum().obs_limit(1e6), 10.0);
        assert_eq!(pendulum().reward_limit(1e6), 1e6);
        assert_eq!(pendulum().obs_limit(5.0), 5.0, "the flag still caps a spec's bound");
    }

    #[test]
    fn unknown_id_lists_known_ones() {
        let e = EnvSpec::lookup("Hopper-v4").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("Hopper-v4") && msg.contains("Hopper-v5") && msg.contains("Reacher-v5"), "{msg}");
    }
}
