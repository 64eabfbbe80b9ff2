//! The Python actor (`python/maxent_actor`, issue 28): its codec equals the
//! Rust codec's bytes both ways, it trains an env maxent does not know
//! (Pendulum-v1 through `--env-spec`), it shares a run with a Rust actor,
//! it joins under the run's certificates and is refused under another CA's,
//! and bad env specs and an env that is not the run's are refused with
//! messages that name both.
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use maxent_proto::msg::*;
use maxent_proto::{codec, EnvSpec, Message};
use maxent_tests::cluster::{self, actor, free_port, learner, learner_status, wait_for, Proc};
use maxent_tests::{python, repo_root, run_python, temp_dir};

/// Messages with every field kind at its edges: varints at each width's
/// boundary, f32 specials the wire allows, env indices past one byte,
/// `Option`s both ways, a lockstep schedule with states, a policy file's bytes.
fn golden() -> Vec<(&'static str, Message)> {
    let hopper = EnvSpec::lookup("Hopper-v5").unwrap();
    let custom = EnvSpec {
        id: "my.pkg:Reacher-v0".into(),
        obs_dim: 300,
        act_dim: 2,
        act_low: vec![-0.4, -1e-3],
        act_high: vec![0.4, 2.5],
        max_episode_steps: 70_000,
        max_reward: Some(-0.125),
        obs_bound: Some(1e4),
        reward_bound: None,
    };
    let n = 300;
    let batch = TransitionBatch {
        actor_id: "py-actor.1".into(),
        seq: 250,
        incarnation: 1_766_400_000_123_456,
        policy_version: 65_536,
        obs: (0..n * 3).map(|i| (i as f32 * 0.37).sin() * 1e3).collect(),
        actions: (0..n).map(|i| ((i as f32) / n as f32) * 2.0 - 1.0).collect(),
        rewards: (0..n).map(|i| if i == 7 { -0.0 } else { f32::MIN_POSITIVE * i as f32 }).collect(),
        next_obs: (0..n * 3).map(|i| i as f32 * 1e-30).collect(),
        terminated: (0..n).map(|i| i % 7 == 0).collect(),
        truncated: (0..n).map(|i| i % 11 == 0 && i % 7 != 0).collect(),
        env_index: (0..n).map(|i| (i * 223 % 65_536) as u16).collect(),
        episode_step: (0..n).map(|i| [0, 250, 251, 65_535, 65_536, u32::MAX][i % 6]).collect(),
        lockstep_state: Some("{\"tick\": 3, \"ü\": \"ß\"}".into()),
    };
    let lockstep = Lockstep { actors: vec!["a1".into(), "b.2".into()], envs: 4096, sync_ticks: 1_000_000, start_steps: 10_000, checkpoint_ticks: 0, start_tick: 1 << 40, states: vec!["{}".into(), "x".repeat(300)] };
    vec![
        ("hello", Message::Hello(Hello { actor_id: "a".into(), n_envs: 251, eval: true })),
        ("hello-big", Message::Hello(Hello { actor_id: "x".repeat(64), n_envs: u32::MAX, eval: false })),
        ("info-builtin", Message::RunInfo(RunInfo { run: "r1".into(), spec: hopper, algo: "sac".into(), hidden: vec![256, 256], seed: 0, epoch: u64::MAX, lockstep: None })),
        ("info-custom-lockstep", Message::RunInfo(RunInfo { run: "golden".into(), spec: custom, algo: "tac".into(), hidden: vec![250, 251, 65_536], seed: 1 << 32, epoch: (1 << 32) - 1, lockstep: Some(lockstep) })),
        ("transitions", Message::Transitions(batch.clone())),
        ("transitions-empty", Message::Transitions(TransitionBatch::empty("e".into(), 0))),
        ("policy", Message::Policy(PolicyWeights { epoch: 1_766_400_000_000_000, version: 1, updates: 252, published_us: 65_535, safetensors: (0..70_000u32).map(|i| (i * 7 % 251) as u8).collect() })),
        ("episode", Message::Episode(EpisodeResult { actor_id: "ev-1".into(), episode_return: -1234.567_890_123, length: 1000, eval: true, policy_version: 9 })),
        ("episode-tiny", Message::Episode(EpisodeResult { actor_id: "a".into(), episode_return: 5e-324, length: 0, eval: false, policy_version: 0 })),
        (
            "control",
            Message::Control(Control {
                epoch: 7,
                warmup: false,
                paused: true,
                policy_version: 300,
                inserted: 1 << 33,
                updates: 12,
                acks: vec![Ack { actor_id: "a1".into(), incarnation: 5, next_seq: 250 }, Ack { actor_id: "py-actor.1".into(), incarnation: u64::MAX, next_seq: 251 }],
                window: 65_536,
            }),
        ),
    ]
}

#[test]
fn the_python_codec_reads_and_writes_the_rust_codecs_bytes_for_every_message() {
    let dir = temp_dir("py-codec");
    let msgs = golden();
    let kinds: std::collections::BTreeSet<&str> = msgs.iter().map(|(_, m)| m.kind()).collect();
    assert_eq!(kinds.len(), 6, "every message type: {kinds:?}");
    for (name, m) in &msgs {
        std::fs::write(dir.join(format!("{name}.bin")), codec::encode(m)).unwrap();
        std::fs::write(dir.join(format!("{name}.json")), serde_json::to_string(m).unwrap()).unwrap();
    }
    let (private, public) = maxent_proto::sign::generate().unwrap();
    let signer = maxent_proto::sign::Signer::from_text(&private, "golden").unwrap();
    let signed = signer.sign(codec::encode(&msgs[9].1));
    let mut tampered = signed.clone();
    tampered[9] ^= 1;
    std::fs::write(dir.join("signed.bin"), &signed).unwrap();
    std::fs::write(dir.join("tampered.bin"), &tampered).unwrap();
    std::fs::write(dir.join("learner-sign.pub"), public).unwrap();

    let script = repo_root().join("tests/python_codec.py");
    let out = run_python(&[script.to_str().unwrap(), dir.to_str().unwrap()]);
    eprintln!("{out}");
    assert!(out.contains("signatures: the learner's verifies"), "{out}");
    // The other way: what Python wrote from the JSON alone, the Rust codec decodes to the same message.
    for (name, m) in &msgs {
        let py = std::fs::read(dir.join(format!("py-{name}.bin"))).unwrap_or_else(|e| panic!("py-{name}.bin: {e}"));
        assert_eq!(codec::decode(&py).as_ref(), Ok(m), "{name}: Python's bytes decode to the message");
        assert_eq!(py, codec::encode(m), "{name}: byte for byte");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `python -m maxent_actor args...` from this checkout's `python/`, its log in `dir/<name>.log`.
fn py_actor(dir: &Path, name: &str, args: &[&str]) -> Proc {
    py_actor_in(dir, dir, name, args)
}

/// [`py_actor`] started in directory `cwd`.
fn py_actor_in(dir: &Path, cwd: &Path, name: &str, args: &[&str]) -> Proc {
    let log = std::fs::File::create(dir.join(format!("{name}.log"))).unwrap();
    let child = Command::new(python())
        .current_dir(cwd)
        .args(["-m", "maxent_actor"])
        .args(args)
        .env("PYTHONPATH", repo_root().join("python"))
        .stdout(Stdio::from(log.try_clone().unwrap()))
        .stderr(Stdio::from(log))
        .spawn()
        .expect("start the Python actor");
    Proc { child, name: name.into() }
}

fn py_status(dir: &Path, id: &str) -> Option<serde_json::Value> {
    serde_json::from_slice(&std::fs::read(dir.join(format!("{id}.json"))).ok()?).ok()
}

fn write_spec(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const PENDULUM: &str = r#"# Gymnasium's Pendulum-v1 (classic control)
id = "Pendulum-v1"
obs_dim = 3
act_dim = 1
act_low = [-2.0]
act_high = [2.0]
max_episode_steps = 200
max_reward = 0.0     # every term of its reward is a cost
obs_bound = 10.0     # cos, sin and an angular speed clipped to 8
"#;

/// Python actors train Pendulum-v1, an env maxent does not know, through
/// `--env-spec`: a deterministic evaluation (the mean of 10 consecutive
/// episodes of the Python evaluator) reaches -250 within 20k env steps.
#[test]
fn python_actors_train_pendulum_through_an_env_spec() {
    let dir = temp_dir("py-pendulum");
    let spec = write_spec(&dir, "pendulum.toml", PENDULUM);
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let spec_arg = spec.display().to_string();
    let _learner = learner(
        port,
        "pend",
        &dir.join("out"),
        &["--env-spec", &spec_arg, "--hidden", "64,64", "--start-steps", "1000", "--batch-size", "128", "--weight-sync-period", "200", "--seed", "3", "--max-updates", "30000"],
    );
    let a1 = dir.join("a1.json").display().to_string();
    let a2 = dir.join("a2.json").display().to_string();
    let ev = dir.join("ev.json").display().to_string();
    let _actors = [
        py_actor(&dir, "a1", &["--connect", &ep, "--run", "pend", "--id", "a1", "--env", "Pendulum-v1", "--status", &a1, "--batch-size", "32"]),
        py_actor(&dir, "a2", &["--connect", &ep, "--run", "pend", "--id", "a2", "--env", "Pendulum-v1", "--envs", "2", "--status", &a2, "--batch-size", "32"]),
        py_actor(&dir, "ev", &["--connect", &ep, "--run", "pend", "--id", "ev", "--env", "Pendulum-v1", "--eval", "--status", &ev]),
    ];
    let out = dir.join("out");
    let (mean, inserted) = wait_for("10 consecutive evaluations averaging >= -250, or 20k env steps", Duration::from_secs(600), &dir, || {
        let s = learner_status(&out)?;
        let e = py_status(&dir, "ev")?;
        let recent: Vec<f64> = e["recent_returns"].as_array()?.iter().filter_map(|x| x.as_f64()).collect();
        let last10 = recent.len().checked_sub(10).map(|k| recent[k..].iter().sum::<f64>() / 10.0);
        match last10 {
            Some(m) if m >= -250.0 => Some((m, s.inserted)),
            _ if s.inserted > 22_000 => Some((last10.unwrap_or(f64::NEG_INFINITY), s.inserted)),
            _ => None,
        }
    });
    let s = learner_status(&out).unwrap();
    eprintln!("mean of 10 evaluations {mean:.1} at {inserted} env steps inserted; by actor {:?}; rejections {:?}", s.inserted_by_actor, s.rejections);
    assert!(mean >= -250.0, "the evaluation reached only {mean:.1} by {inserted} env steps");
    assert!(inserted <= 20_000 + 2_000, "{inserted} env steps (20k, and what was in flight)");
    assert!(s.inserted_by_actor.get("a1").is_some_and(|&n| n > 1000) && s.inserted_by_actor.get("a2").is_some_and(|&n| n > 1000), "{:?}", s.inserted_by_actor);
    assert_eq!(s.env, "Pendulum-v1");
    assert!(s.rejections.is_empty(), "nothing the Python actors sent was refused: {:?}", s.rejections);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A Python actor and a Rust actor in one run of a built-in task: both
/// insert, nothing is refused, and the Python evaluator's episodes count.
#[test]
fn a_python_actor_and_a_rust_actor_share_a_run() {
    let dir = temp_dir("py-rust");
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let out = dir.join("out");
    let _learner = learner(port, "mixed", &out, &["--env", "InvertedPendulum-v5", "--hidden", "32,32", "--start-steps", "500", "--weight-sync-period", "50"]);
    let _rust = actor(port, "mixed", "rust-1", &dir, &[]);
    let st = dir.join("py-1.json").display().to_string();
    let ev = dir.join("py-ev.json").display().to_string();
    let _py = py_actor(&dir, "py-1", &["--connect", &ep, "--run", "mixed", "--id", "py-1", "--env", "InvertedPendulum-v5", "--envs", "3", "--status", &st]);
    let _ev = py_actor(&dir, "py-ev", &["--connect", &ep, "--run", "mixed", "--id", "py-ev", "--env", "InvertedPendulum-v5", "--eval", "--status", &ev]);
    let s = wait_for("both actors inserted 2000 transitions and 3 evaluations counted", Duration::from_secs(180), &dir, || {
        let s = learner_status(&out)?;
        let both = s.inserted_by_actor.get("rust-1").is_some_and(|&n| n >= 2000) && s.inserted_by_actor.get("py-1").is_some_and(|&n| n >= 2000);
        (both && s.eval_episodes >= 3 && s.updates > 0).then_some(s)
    });
    assert!(s.rejections.is_empty(), "refused: {:?}", s.rejections);
    assert_eq!(s.lost_batches, 0, "the Python actor's sequence numbers have no gap");
    let py = py_status(&dir, "py-1").expect("the Python actor's status");
    assert!(py["policy_version"].as_u64().is_some_and(|v| v > 0), "the Python actor acts with the broadcast weights: {py}");
    assert_eq!(py["refused"].as_object().map(|m| m.len()), Some(0), "it refused nothing the learner sent: {py}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A Python actor with the run's certificates (its own, `--actor-id`) joins a
/// TLS run and checks the learner's signatures; one whose certificate
/// another CA signed never gets in.
#[test]
fn a_python_actor_joins_under_the_runs_certificates_and_not_under_another_cas() {
    let dir = temp_dir("py-tls");
    let certs = dir.join("certs");
    let other = dir.join("other");
    for (d, extra) in [(&certs, vec!["--actor-id", "py-1"]), (&other, vec!["--actor-id", "py-1"])] {
        let mut args = vec!["certs".to_string(), "--out".into(), d.display().to_string(), "--san".into(), "127.0.0.1".into()];
        args.extend(extra.iter().map(|s| s.to_string()));
        let o = Command::new(cluster::bin_dir().join("learner")).args(&args).output().expect("learner certs");
        assert!(o.status.success(), "learner certs: {}", String::from_utf8_lossy(&o.stderr));
    }
    let port = free_port();
    let ep = format!("tls/127.0.0.1:{port}");
    let out = dir.join("out");
    let certs_arg = certs.display().to_string();
    let _learner = cluster::learner_at(&ep, "tlsrun", &out, &["--env", "InvertedPendulum-v5", "--hidden", "32,32", "--start-steps", "300", "--tls", &certs_arg]);
    let good = dir.join("py-1.json").display().to_string();
    let bad = dir.join("py-bad.json").display().to_string();
    let other_arg = other.display().to_string();
    let _ok = py_actor(&dir, "py-1", &["--connect", &ep, "--run", "tlsrun", "--id", "py-1", "--env", "InvertedPendulum-v5", "--tls", &certs_arg, "--status", &good]);
    let _refused = py_actor(&dir, "py-bad", &["--connect", &ep, "--run", "tlsrun", "--id", "py-1", "--env", "InvertedPendulum-v5", "--tls", &other_arg, "--status", &bad]);
    let s = wait_for("the Python actor with the run's certificate inserted 1000 transitions and got weights", Duration::from_secs(120), &dir, || {
        let s = learner_status(&out)?;
        let py = py_status(&dir, "py-1")?;
        (s.inserted_by_actor.get("py-1").is_some_and(|&n| n >= 1000) && py["policy_version"].as_u64()? > 0).then_some(s)
    });
    assert!(s.rejections.is_empty(), "{:?}", s.rejections);
    let py = py_status(&dir, "py-1").unwrap();
    assert_eq!(py["refused"].as_object().map(|m| m.len()), Some(0), "signed policy, control and info all verified: {py}");
    // The other CA's actor: no session, so no status (it never heard the learner), and nothing inserted beyond py-1's own.
    std::thread::sleep(Duration::from_secs(2));
    assert!(py_status(&dir, "py-bad").is_none_or(|b| b["learner_epoch"].as_u64() == Some(0) && b["env_steps"].as_u64() == Some(0)), "the other CA's actor heard the learner");
    let log = std::fs::read_to_string(dir.join("py-bad.log")).unwrap_or_default();
    assert!(!log.contains("joined run"), "the other CA's actor joined: {log}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs `learner --env-spec FILE` and returns its stderr (it must fail).
fn refused_spec(dir: &Path, name: &str, text: &str, extra: &[&str]) -> String {
    let spec = write_spec(dir, name, text);
    let out = dir.join(format!("out-{name}"));
    let o = Command::new(cluster::bin_dir().join("learner"))
        .args(cluster::learner_args(&format!("tcp/127.0.0.1:{}", free_port()), "bad", &out, &[&["--env-spec", spec.to_str().unwrap()][..], extra].concat()))
        .args(["--max-updates", "1"])
        .output()
        .expect("learner");
    assert!(!o.status.success(), "{name} was accepted");
    assert!(!out.join("learner.safetensors").exists() && !out.join("status.json").exists(), "{name}: a refused spec wrote nothing");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn bad_env_specs_and_an_env_that_is_not_the_runs_are_refused_naming_both() {
    let dir = temp_dir("py-bad-spec");
    let cases: &[(&str, String, &str)] = &[
        ("negative.toml", PENDULUM.replace("obs_dim = 3", "obs_dim = -3"), "obs_dim"),
        ("zero.toml", PENDULUM.replace("obs_dim = 3", "obs_dim = 0"), "obs_dim 0 is not in"),
        ("crossed.toml", PENDULUM.replace("act_low = [-2.0]", "act_low = [3.0]"), "act_low 3 is not below act_high 2"),
        ("nan.toml", PENDULUM.replace("act_high = [2.0]", "act_high = [nan]"), "not finite"),
        ("short.toml", PENDULUM.replace("act_high = [2.0]", "act_high = [2.0, 2.0]"), "act_low and act_high need act_dim = 1"),
        ("typo.toml", PENDULUM.replace("max_reward", "max_rewards"), "unknown field `max_rewards`"),
        ("hopper.toml", PENDULUM.replace("Pendulum-v1", "Hopper-v5"), "differs from maxent's built-in Hopper-v5"),
        ("nan-bound.toml", PENDULUM.replace("obs_bound = 10.0", "obs_bound = nan"), "obs_bound must be a positive finite number"),
    ];
    for (name, text, needle) in cases {
        let err = refused_spec(&dir, name, text, &[]);
        assert!(err.contains(needle) && err.contains(name), "{name}: {err}");
    }
    let two = refused_spec(&dir, "two.toml", PENDULUM, &["--env", "Hopper-v5"]);
    assert!(two.contains("name two envs"), "{two}");
    let bad_json = refused_spec(&dir, "bad.json", "{\"id\": \"X-v0\", \"obs_dim\": 3}", &[]);
    assert!(bad_json.contains("missing field"), "{bad_json}");

    // An actor whose env is not the run's stops before sending anything, naming both; the learner inserts nothing.
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let out = dir.join("out");
    let spec = write_spec(&dir, "pendulum.toml", PENDULUM);
    let spec_arg = spec.display().to_string();
    let _learner = learner(port, "mismatch", &out, &["--env-spec", &spec_arg, "--hidden", "32,32"]);
    let mut wrong = py_actor(&dir, "wrong", &["--connect", &ep, "--run", "mismatch", "--id", "wrong", "--env", "MountainCarContinuous-v0"]);
    let code = wait_for("the mismatched actor exits", Duration::from_secs(60), &dir, || wrong.child.try_wait().ok().flatten());
    assert_eq!(code.code(), Some(2));
    let log = std::fs::read_to_string(dir.join("wrong.log")).unwrap();
    assert!(log.contains("the run's env spec is Pendulum-v1 (obs_dim 3") && log.contains("this actor's env is MountainCarContinuous-v0 (obs_dim 2"), "{log}");
    // A Rust actor cannot step an env of --env-spec: it says which actor can.
    let mut rust = actor(port, "mismatch", "rust-1", &dir, &[]);
    let code = wait_for("the Rust actor exits", Duration::from_secs(60), &dir, || rust.child.try_wait().ok().flatten());
    assert!(!code.success());
    let log = std::fs::read_to_string(dir.join("rust-1.log")).unwrap();
    assert!(log.contains("Pendulum-v1") && log.contains("Python actor"), "{log}");
    let s = wait_for("the learner's status", Duration::from_secs(20), &dir, || learner_status(&out));
    // (The Rust actor's hello may have come in before it read the spec: no transition did.)
    assert_eq!((s.inserted, s.lost_batches), (0, 0), "nothing reached the buffer");
    assert!(s.rejections.is_empty(), "nothing was sent to refuse: {:?}", s.rejections);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The custom MuJoCo example (`examples/custom_mujoco`): ArmReach-v0, a
/// user's own MJCF model and reward, joins a run through `--env-spec`,
/// once registered by `--import` and once as `module:factory`.
#[test]
fn the_custom_mujoco_example_trains_through_the_python_actor() {
    let dir = temp_dir("py-arm");
    let example = repo_root().join("examples/custom_mujoco");
    let spec = example.join("arm_reach.toml").display().to_string();
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let out = dir.join("out");
    let _learner = learner(port, "arm", &out, &["--env-spec", &spec, "--hidden", "64,64", "--start-steps", "1000", "--weight-sync-period", "100"]);
    let s1 = dir.join("reg.json").display().to_string();
    let s2 = dir.join("fac.json").display().to_string();
    let _a = py_actor_in(&dir, &example, "reg", &["--connect", &ep, "--run", "arm", "--id", "reg", "--import", "arm_reach", "--env", "ArmReach-v0", "--envs", "2", "--status", &s1]);
    let _b = py_actor_in(&dir, &example, "fac", &["--connect", &ep, "--run", "arm", "--id", "fac", "--env", "arm_reach:make", "--status", &s2]);
    let s = wait_for("both ArmReach-v0 actors inserted 1500 transitions and got weights", Duration::from_secs(180), &dir, || {
        let s = learner_status(&out)?;
        let versions = ["reg", "fac"].iter().all(|id| py_status(&dir, id).and_then(|p| p["policy_version"].as_u64()).is_some_and(|v| v > 0));
        let both = ["reg", "fac"].iter().all(|id| s.inserted_by_actor.get(*id).is_some_and(|&n| n >= 1500));
        (both && versions && s.updates > 0).then_some(s)
    });
    assert_eq!(s.env, "ArmReach-v0");
    assert!(s.rejections.is_empty(), "{:?}", s.rejections);
    assert!(s.episodes >= 10 && s.recent_return.is_some_and(|r| r <= 0.0), "episodes of at most 0 a step: {:?} over {}", s.recent_return, s.episodes);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The learner restarts (SIGTERM, then `--resume`): the Python actor learns
/// its new epoch from `info`, takes its weights and controls, and its
/// batches go into the new learner's buffer; nothing is refused either way.
#[test]
fn a_python_actor_goes_on_with_a_restarted_learner() {
    let dir = temp_dir("py-restart");
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let out = dir.join("out");
    let out_arg = out.display().to_string();
    let args = ["--env", "InvertedPendulum-v5", "--hidden", "32,32", "--start-steps", "500", "--checkpoint-every", "500"];
    let mut first = learner(port, "restart", &out, &args);
    let st = dir.join("p1.json").display().to_string();
    let _py = py_actor(&dir, "p1", &["--connect", &ep, "--run", "restart", "--id", "p1", "--env", "InvertedPendulum-v5", "--status", &st]);
    let before = wait_for("the first learner inserted 2000 of the Python actor's transitions", Duration::from_secs(120), &dir, || {
        let s = learner_status(&out)?;
        (s.inserted_by_actor.get("p1").is_some_and(|&n| n >= 2000) && s.updates > 0).then_some(s)
    });
    assert!(first.terminate(Duration::from_secs(30)), "the learner stops on SIGTERM");
    let _second = learner(port, "restart", &out, &[&args[..], &["--resume", &out_arg]].concat());
    let after = wait_for("the restarted learner inserted 2000 more, and the actor follows its epoch and weights", Duration::from_secs(120), &dir, || {
        let s = learner_status(&out).filter(|s| s.epoch != before.epoch)?;
        let py = py_status(&dir, "p1")?;
        let follows = py["learner_epoch"].as_u64() == Some(s.epoch) && py["policy_version"].as_u64().is_some_and(|v| v > 0);
        (follows && s.inserted_by_actor.get("p1").is_some_and(|&n| n >= 2000)).then_some(s)
    });
    assert!(after.resumed_from_updates > 0, "resumed from the first learner's checkpoint");
    assert!(before.rejections.is_empty() && after.rejections.is_empty(), "{:?} {:?}", before.rejections, after.rejections);
    let py = py_status(&dir, "p1").unwrap();
    // Between the new learner's first control and the actor's new info, a control of the new epoch is refused as another epoch's: nothing else.
    assert!(py["refused"].as_object().is_some_and(|m| m.keys().all(|k| k == "epoch/other")), "the actor refused only controls that came before it relearned the epoch: {py}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The Python actor's watchdog, as the Rust actor's
/// (`distributed::an_actor_that_hears_nothing_opens_a_new_session_and_carries_on`):
/// a learner that says nothing (SIGSTOP: its transports stay open, its
/// control stops) makes the actor close its zenoh session and open a new
/// one; when the learner speaks again the actor is on the new session,
/// sends what it kept, and the learner sees every batch once.
#[test]
fn a_python_actor_that_hears_nothing_opens_a_new_session_and_carries_on() {
    let dir = temp_dir("py-relink");
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let out = dir.join("out");
    let l = learner(port, "pyrelink", &out, &["--env", "InvertedPendulum-v5", "--hidden", "32,32", "--start-steps", "500", "--checkpoint-every", "0"]);
    let st = dir.join("p1.json").display().to_string();
    let _py = py_actor(&dir, "p1", &["--connect", &ep, "--run", "pyrelink", "--id", "p1", "--env", "InvertedPendulum-v5", "--relink-after-s", "2", "--status", &st]);
    wait_for("the Python actor sends and the learner trains", Duration::from_secs(90), &dir, || {
        let (s, p) = (learner_status(&out)?, py_status(&dir, "p1")?);
        (s.updates > 0 && p["batches_sent"].as_u64()? > 0 && p["links"].as_u64()? == 1).then_some(())
    });
    l.signal(libc::SIGSTOP);
    let silent = wait_for("the actor takes the silent learner as away", Duration::from_secs(30), &dir, || py_status(&dir, "p1").filter(|p| p["learner_alive"] == false));
    std::thread::sleep(Duration::from_secs(6));
    l.signal(libc::SIGCONT);
    let before = learner_status(&out).expect("learner status");
    let p = wait_for("the actor is back on a new session and sends again", Duration::from_secs(60), &dir, || {
        let (s, p) = (learner_status(&out)?, py_status(&dir, "p1")?);
        let back = p["links"].as_u64()? >= 2 && p["learner_alive"] == true && p["batches_sent"].as_u64()? > silent["batches_sent"].as_u64()?;
        (back && s.actors_alive == vec!["p1".to_string()] && s.inserted > before.inserted).then_some(p)
    });
    eprintln!("relinked: {p}");
    assert_eq!(p["batches_dropped"].as_u64(), Some(0), "the outbox kept everything over a 6 s silence: {p}");
    let log = std::fs::read_to_string(dir.join("p1.log")).unwrap_or_default();
    assert!(log.contains("closing this zenoh session and opening a new one"), "{log}");
    let s = learner_status(&out).expect("learner status");
    assert_eq!(s.rejected, 0, "nothing was rejected: {:?}", s.rejections);
    assert_eq!(s.lost_batches, 0, "no gap in the actor's sequence numbers");
    let _ = std::fs::remove_dir_all(&dir);
}
