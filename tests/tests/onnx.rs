//! `learner export --onnx` (issue 28): the exported graph, run by
//! onnxruntime from PyPI, gives the candle policy's deterministic actions
//! (and its mean and clamped log-std) within 1e-5 on 10,000 observations,
//! for a policy trained on InvertedPendulum-v5 (bounds [-3, 3]: the
//! scaling is checked too). Bad input: a file that is not a policy.
use std::process::Command;

use candle_core::{Device, Module, Tensor};
use maxent_env::npz::{self, Array};
use maxent_proto::policy::PolicyNet;
use maxent_proto::EnvSpec;
use maxent_tests::cluster::{bin_dir, train_inverted_pendulum, train_inverted_pendulum_with};
use maxent_tests::{repo_root, run_python, temp_dir};
use rand::{Rng, SeedableRng};

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max)
}

#[test]
fn the_onnx_export_acts_as_the_candle_policy() {
    let dir = temp_dir("onnx");
    let out = dir.join("run");
    let policy = train_inverted_pendulum(&out, 3000);
    let file = exports_and_acts_the_same(&dir, &policy);

    // Not a policy: a clear error, nothing written.
    let bad = dir.join("bad.onnx");
    let o = Command::new(bin_dir().join("learner")).arg("export").arg("--onnx").arg(&file).arg(&bad).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("policy"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!bad.exists());
    std::fs::remove_dir_all(&dir).ok();
}

/// A policy that normalises its observations (`--normalize-obs`): the graph normalises them the same way.
#[test]
fn the_onnx_export_of_a_normalising_policy_normalises_as_the_actors() {
    let dir = temp_dir("onnx-norm");
    let policy = train_inverted_pendulum_with(&dir.join("run"), 2000, &["--normalize-obs", "--obs-clip", "2"]);
    exports_and_acts_the_same(&dir, &policy);
    std::fs::remove_dir_all(&dir).ok();
}

/// Exports `policy` with its distribution and checks onnxruntime's outputs
/// against the candle policy on 10,000 observations; returns the npz of them.
fn exports_and_acts_the_same(dir: &std::path::Path, policy: &std::path::Path) -> std::path::PathBuf {
    let onnx = dir.join("policy.onnx");
    let o = Command::new(bin_dir().join("learner")).arg("export").arg("--onnx").arg(policy).arg(&onnx).arg("--distribution").output().expect("learner export");
    assert!(o.status.success(), "learner export: {}", String::from_utf8_lossy(&o.stderr));

    let spec = EnvSpec::lookup("InvertedPendulum-v5").unwrap();
    let net = PolicyNet::load(policy, &spec).unwrap();
    let (n, od, ad) = (10_000, spec.obs_dim, spec.act_dim);
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let obs: Vec<f32> = (0..n * od).map(|_| r.random_range(-3.0..3.0)).collect();
    let file = dir.join("obs.npz");
    let mut arrays = npz::Npz::new();
    arrays.insert("obs".into(), Array::f32(vec![n, od], obs.clone()));
    npz::write(&file, &arrays).unwrap();
    let script = repo_root().join("tests/onnx_run.py");
    let v: serde_json::Value = serde_json::from_str(run_python(&[script.to_str().unwrap(), onnx.to_str().unwrap(), file.to_str().unwrap()]).trim()).unwrap();
    let got = |k: &str| -> Vec<f32> { v["outputs"][k].as_array().unwrap_or_else(|| panic!("no output {k}: {v}")).iter().map(|x| x.as_f64().unwrap() as f32).collect() };

    let (_, action) = net.act(&obs, n, None).unwrap();
    let mut input = obs.clone();
    if let Some(norm) = &net.cfg.obs_norm {
        norm.apply(&obs, &mut input);
        assert!(input.iter().any(|x| x.abs() == norm.clip), "the clip is exercised");
    }
    let head: Vec<f32> = net.forward(&Tensor::from_slice(&input, (n, od), &Device::Cpu).unwrap()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    let mean: Vec<f32> = (0..n).flat_map(|b| head[b * 2 * ad..b * 2 * ad + ad].to_vec()).collect();
    let log_std: Vec<f32> = (0..n).flat_map(|b| head[b * 2 * ad + ad..(b + 1) * 2 * ad].iter().map(|x| x.clamp(-5.0, 2.0)).collect::<Vec<_>>()).collect();
    for (k, want) in [("action", &action), ("mean", &mean), ("log_std", &log_std)] {
        let d = max_diff(&got(k), want);
        println!("{k}: max |onnxruntime - candle| = {d:e} over {n} observations");
        assert!(d <= 1e-5, "{k}: onnxruntime and candle differ by {d}");
    }
    assert!(action.iter().any(|a| a.abs() > 1.0), "the scaling to [-3, 3] is exercised");
    assert!(action.iter().all(|a| a.abs() <= 3.0));
    file
}
