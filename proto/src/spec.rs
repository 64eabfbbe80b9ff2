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
        })
    }

    /// The most reward one step of this env can give, from gymnasium's v5
    /// reward with its default weights: exact where the reward is bounded
    /// (InvertedPendulum 1, InvertedDoublePendulum's alive bonus 10,
    /// Reacher and Pusher 0: every term is a cost); where it grows with the
    /// robot's speed, at a forward speed of 50 m/s (about three times the
    /// fastest published HalfCheetah, ~17 m/s at a return of 17k) plus the
    /// healthy bonus; HumanoidStandup at a torso 6 m up (`z / 0.003 + 1`).
    /// An episode claiming more than this times its length is refused.
    /// `None` for an id not in the table.
    pub fn max_reward_per_step(&self) -> Option<f64> {
        ROWS.iter().find(|r| r.id == self.id).map(|r| r.max_reward)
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

    #[test]
    fn unknown_id_lists_known_ones() {
        let e = EnvSpec::lookup("Hopper-v4").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("Hopper-v4") && msg.contains("Hopper-v5") && msg.contains("Reacher-v5"), "{msg}");
    }
}
