//! Parity with gymnasium 1.4.0 (mujoco 3.17.0), both ways, for all eleven tasks:
//! Rust trajectories replayed in gymnasium from their recorded states, and
//! gymnasium trajectories replayed in Rust. Any difference above 1e-9 in an
//! observation or reward, or any terminated/truncated mismatch, fails (the
//! measured difference is exactly 0).
use maxent_env::{Env, ModelSource};
use maxent_env::record::{replay, Recording};
use maxent_actor::rollout::{rollout, RolloutConfig};
use maxent_tests::{repo_root, run_python, temp_dir};

const TOLERANCE: f64 = 1e-9;

fn script() -> String {
    repo_root().join("tests/parity/gym_parity.py").display().to_string()
}

/// Rust -> gymnasium.
fn rust_in_gymnasium(id: &str, episodes: u32) {
    let dir = temp_dir(&format!("parity-r-{id}"));
    let rec = dir.join("rust.npz");
    let cfg = RolloutConfig { env: id.into(), model: ModelSource::Gymnasium, episodes, seed: 11, record: Some(rec.clone()), policy: None, video: None };
    let eps = rollout(&cfg).unwrap();
    let steps: u32 = eps.iter().map(|e| e.length).sum();
    let out = run_python(&[&script(), "replay", rec.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    println!("{id} rust->gymnasium: {v}");
    assert_eq!(v["env"], id);
    assert_eq!(v["steps"].as_u64().unwrap(), steps as u64, "gymnasium replayed a different number of steps");
    for k in ["reset_obs", "obs", "reward"] {
        let d = v[k].as_f64().unwrap();
        assert!(d <= TOLERANCE, "{id}: max |{k} diff| = {d:e} > {TOLERANCE:e}");
    }
    assert_eq!(v["terminated"], 0, "{id}: terminated mismatches");
    assert_eq!(v["truncated"], 0, "{id}: truncated mismatches");
    std::fs::remove_dir_all(dir).unwrap();
}

/// gymnasium -> Rust.
fn gymnasium_in_rust(id: &str, episodes: u32) {
    let dir = temp_dir(&format!("parity-g-{id}"));
    let rec = dir.join("gym.npz");
    run_python(&[&script(), "record", id, rec.to_str().unwrap(), "--episodes", &episodes.to_string(), "--seed", "23"]);
    let r = Recording::load(&rec).unwrap();
    assert_eq!(r.env_id, id);
    assert_eq!(r.episodes(), episodes as usize);
    let mut env = Env::make(id).unwrap();
    let (ours, d) = replay(&mut env, &r).unwrap();
    println!("{id} gymnasium->rust: {d:?} over {} steps", r.rewards.len());
    assert_eq!(ours.rewards.len(), r.rewards.len());
    assert!(d.max() <= TOLERANCE, "{id}: {d:?}");
    std::fs::remove_dir_all(dir).unwrap();
}

macro_rules! parity {
    ($($name:ident: $id:literal, $eps:literal;)*) => {$(
        mod $name {
            #[test]
            fn rust_trajectories_replay_in_gymnasium() {
                super::rust_in_gymnasium($id, $eps);
            }
            #[test]
            fn gymnasium_trajectories_replay_in_rust() {
                super::gymnasium_in_rust($id, $eps);
            }
        }
    )*};
}

parity! {
    hopper: "Hopper-v5", 8;
    walker2d: "Walker2d-v5", 8;
    half_cheetah: "HalfCheetah-v5", 2;
    ant: "Ant-v5", 5;
    humanoid: "Humanoid-v5", 5;
    swimmer: "Swimmer-v5", 2;
    pusher: "Pusher-v5", 5;
    inverted_pendulum: "InvertedPendulum-v5", 10;
    inverted_double_pendulum: "InvertedDoublePendulum-v5", 10;
    reacher: "Reacher-v5", 5;
    humanoid_standup: "HumanoidStandup-v5", 2;
}
