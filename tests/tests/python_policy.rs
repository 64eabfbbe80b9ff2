//! `scripts/policy.py`, the policy in Python (numpy + safetensors), against
//! maxent: the same actions as the candle policy the actors run, and, in
//! real gymnasium from the same start states, the same returns as
//! `actor rollout --policy` for a trained InvertedPendulum-v5 policy; and a
//! policy that normalises its observations (`--normalize-obs`) acts the same
//! in both.
use std::process::Command;

use maxent_env::npz::{self, Array};
use maxent_proto::policy::PolicyNet;
use maxent_proto::EnvSpec;
use maxent_tests::cluster::{bin_dir, train_inverted_pendulum, train_inverted_pendulum_with};
use maxent_tests::{repo_root, run_python, temp_dir};
use rand::{Rng, SeedableRng};

fn script() -> String {
    repo_root().join("scripts/policy.py").display().to_string()
}

/// Same actions within 1e-5 (f32 matmuls summed in different orders), returns equal.
#[test]
fn the_python_policy_acts_and_scores_as_maxent() {
    let dir = temp_dir("python-policy");
    let out = dir.join("run");
    // A partly trained policy (returns ~70 of 1000: long enough episodes to compare).
    let policy = train_inverted_pendulum(&out, 8000);
    let spec = EnvSpec::lookup("InvertedPendulum-v5").unwrap();
    let net = PolicyNet::load(&policy, &spec).unwrap();

    same_actions(&dir, &policy, &net, &spec);

    // Returns: maxent's rollout, then gymnasium from the recorded start states.
    let rec = dir.join("rollout.npz");
    let o = Command::new(bin_dir().join("actor"))
        .args(["rollout", "--env", "InvertedPendulum-v5", "--episodes", "5", "--seed", "7", "--policy"])
        .arg(&policy)
        .arg("--record")
        .arg(&rec)
        .output()
        .expect("actor rollout");
    assert!(o.status.success(), "actor rollout: {}", String::from_utf8_lossy(&o.stderr));
    let ours: Vec<f64> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| l.strip_prefix("episode ").and_then(|l| l.split(" return ").nth(1)).and_then(|l| l.split_whitespace().next()).and_then(|x| x.parse().ok()))
        .collect();
    assert_eq!(ours.len(), 5, "rollout output: {}", String::from_utf8_lossy(&o.stdout));
    let v: serde_json::Value =
        serde_json::from_str(run_python(&[&script(), "eval", policy.to_str().unwrap(), "--starts", rec.to_str().unwrap(), "--json"]).trim()).unwrap();
    let py: Vec<f64> = v["returns"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    println!("returns: maxent {ours:?}, gymnasium via scripts/policy.py {py:?}");
    assert!(ours.iter().sum::<f64>() / 5.0 > 20.0, "the policy is trained (random ~8): {ours:?}");
    assert_eq!(py, ours, "the same returns from the same start states");
    std::fs::remove_dir_all(&dir).ok();
}

/// Deterministic and sampled actions for the same observations and noise: python within 1e-5 of candle.
fn same_actions(dir: &std::path::Path, policy: &std::path::Path, net: &PolicyNet, spec: &EnvSpec) {
    let n = 64;
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let obs: Vec<f32> = (0..n * spec.obs_dim).map(|_| r.random_range(-2.0..2.0)).collect();
    let eps: Vec<f32> = (0..n * spec.act_dim).map(|_| r.random_range(-2.0..2.0)).collect();
    let input = dir.join("in.npz");
    let mut arrays = npz::Npz::new();
    arrays.insert("obs".into(), Array::f32(vec![n, spec.obs_dim], obs.clone()));
    let only_obs = dir.join("obs.npz");
    npz::write(&only_obs, &arrays).unwrap();
    arrays.insert("eps".into(), Array::f32(vec![n, spec.act_dim], eps.clone()));
    npz::write(&input, &arrays).unwrap();
    for (file, noise) in [(&input, Some(&eps[..])), (&only_obs, None)] {
        let v: serde_json::Value = serde_json::from_str(run_python(&[&script(), "act", policy.to_str().unwrap(), "--obs", file.to_str().unwrap()]).trim()).unwrap();
        let (unit, scaled) = net.act(&obs, n, noise).unwrap();
        for (key, ours) in [("unit", &unit), ("scaled", &scaled)] {
            let py: Vec<f32> = v[key].as_array().unwrap().iter().flat_map(|row| row.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32)).collect();
            assert_eq!(py.len(), ours.len());
            let worst = py.iter().zip(ours.iter()).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            println!("{key} actions ({}): max |python - candle| = {worst:e}", if noise.is_some() { "sampled" } else { "deterministic" });
            assert!(worst <= 1e-5, "{key}: python and candle differ by {worst}");
        }
    }
}

#[test]
fn a_normalising_policy_acts_the_same_in_python_and_in_the_actors() {
    let dir = temp_dir("python-policy-norm");
    let policy = train_inverted_pendulum_with(&dir.join("run"), 2000, &["--normalize-obs", "--obs-clip", "3"]);
    let spec = EnvSpec::lookup("InvertedPendulum-v5").unwrap();
    let net = PolicyNet::load(&policy, &spec).unwrap();
    let norm = net.cfg.obs_norm.clone().expect("a v2 policy with its statistics");
    assert_eq!(norm.clip, 3.0);
    assert!(norm.std.iter().any(|s| (s - 1.0).abs() > 1e-3), "statistics of the inserted observations: {norm:?}");
    same_actions(&dir, &policy, &net, &spec);
    std::fs::remove_dir_all(&dir).ok();
}
