//! Multi-process tests of the distributed system on loopback: a learner and
//! actor processes (the built `learner` and `actor` binaries). Each test is
//! bounded in time; they run one at a time (they share 2 cores).
use std::sync::Mutex;
use std::time::Duration;

use maxent_proto::msg::{Control, EpisodeResult, TransitionBatch};
use maxent_proto::{codec, Keys, Message};
use maxent_tests::cluster::{actor, actor_status, free_port, learner, learner_status, wait_for};
use maxent_tests::temp_dir;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

const IP: &[&str] = &["--env", "InvertedPendulum-v5", "--seed", "3"];

#[test]
fn learner_and_two_actors_learn_inverted_pendulum() {
    let _g = serial();
    let dir = temp_dir("e2e-learn");
    let port = free_port();
    let mut args = IP.to_vec();
    args.extend(["--start-steps", "5000", "--checkpoint-every", "0", "--weight-sync-period", "50"]);
    let _l = learner(port, "learn", &dir, &args);
    let _a1 = actor(port, "learn", "a1", &dir, &["--envs", "1"]);
    let _a2 = actor(port, "learn", "a2", &dir, &["--envs", "1"]);
    let _ev = actor(port, "learn", "eval", &dir, &["--eval"]);
    wait_for("both actors alive at the learner", Duration::from_secs(60), &dir, || {
        learner_status(&dir).filter(|s| s.actors_alive.len() >= 3)
    });
    let s = wait_for("deterministic evaluation return >= 950", Duration::from_secs(600), &dir, || {
        learner_status(&dir).filter(|s| s.best_eval_return.is_some_and(|r| r >= 950.0))
    });
    eprintln!("learned: {s:?}");
    assert!(s.inserted <= 40_000, "took {} env steps", s.inserted);
    assert_eq!(s.rejected, 0);
    assert!(s.updates > 0 && s.policy_version > 1);
}

/// `--max-updates N`: the learner stops by itself after N updates, exits 0
/// and leaves its final status and checkpoint (it panicked here once: the
/// finished training task was polled twice). Run with `--matmul bf16`, which
/// is AMX where the CPU has it, else AVX-512 BF16 where it has that, and fp32
/// with a warning elsewhere.
#[test]
fn the_learner_stops_by_itself_at_max_updates() {
    let _g = serial();
    let dir = temp_dir("e2e-max");
    let port = free_port();
    let mut args = IP.to_vec();
    args.extend(["--start-steps", "300", "--checkpoint-every", "0", "--weight-sync-period", "20", "--max-updates", "400", "--matmul", "bf16"]);
    let mut l = learner(port, "max", &dir, &args);
    let _a1 = actor(port, "max", "a1", &dir, &[]);
    let deadline = std::time::Instant::now() + Duration::from_secs(180);
    let code = loop {
        if let Some(st) = l.child.try_wait().expect("learner wait") {
            break st;
        }
        assert!(std::time::Instant::now() < deadline, "the learner did not stop at --max-updates 400 within 180 s: {:?}", learner_status(&dir));
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(code.success(), "the learner exited with {code:?}; log in {}", dir.display());
    let s = learner_status(&dir).expect("final status");
    assert_eq!(s.updates, 400, "{s:?}");
    assert!(dir.join("policy.safetensors").exists() && dir.join("learner.safetensors").exists(), "final checkpoint and policy in {}", dir.display());
}

#[test]
fn a_killed_actor_rejoins_and_gets_the_latest_weights() {
    let _g = serial();
    let dir = temp_dir("e2e-kill");
    let port = free_port();
    let mut args = IP.to_vec();
    args.extend(["--start-steps", "500", "--weight-sync-period", "20", "--checkpoint-every", "0"]);
    let _l = learner(port, "kill", &dir, &args);
    let mut a1 = actor(port, "kill", "a1", &dir, &[]);
    let _a2 = actor(port, "kill", "a2", &dir, &[]);
    wait_for("two actors with policy version >= 3", Duration::from_secs(120), &dir, || {
        let s = learner_status(&dir)?;
        let ok = s.actors_alive.len() == 2 && actor_status(&dir, "a1")?.policy_version >= 3;
        ok.then_some(())
    });
    a1.kill(); // SIGKILL
    let before = wait_for("the learner sees one actor", Duration::from_secs(30), &dir, || {
        learner_status(&dir).filter(|s| s.actors_alive == vec!["a2".to_string()])
    });
    wait_for("training goes on without it", Duration::from_secs(60), &dir, || {
        learner_status(&dir).filter(|s| s.updates > before.updates + 50)
    });
    let _ = std::fs::remove_file(dir.join("a1.json"));
    let _a1 = actor(port, "kill", "a1", &dir, &[]);
    wait_for("the restarted actor is back and applied the latest weights", Duration::from_secs(60), &dir, || {
        let s = learner_status(&dir)?;
        let a = actor_status(&dir, "a1")?;
        (s.actors_alive.len() == 2 && a.weights_applied >= 1 && a.policy_version + 2 >= s.policy_version && a.policy_version > before.policy_version)
            .then_some(())
    });
}

/// The actor's watchdog: a learner that says nothing (SIGSTOP: its
/// transports stay open, its control stops) makes the actor close its zenoh
/// session and open a new one; when the learner speaks again, the actor is
/// on the new session, sends what it kept, and the learner sees it once.
#[test]
fn an_actor_that_hears_nothing_opens_a_new_session_and_carries_on() {
    let _g = serial();
    let dir = temp_dir("e2e-relink");
    let port = free_port();
    let mut args = IP.to_vec();
    args.extend(["--start-steps", "500", "--checkpoint-every", "0"]);
    let l = learner(port, "relink", &dir, &args);
    let _a1 = actor(port, "relink", "a1", &dir, &["--relink-after-s", "2"]);
    wait_for("the actor sends and the learner trains", Duration::from_secs(90), &dir, || {
        let (s, a) = (learner_status(&dir)?, actor_status(&dir, "a1")?);
        (s.updates > 0 && a.batches_sent > 0 && a.links == 1).then_some(())
    });
    l.signal(libc::SIGSTOP);
    let silent = wait_for("the actor opens a new session while the learner is silent", Duration::from_secs(30), &dir, || {
        actor_status(&dir, "a1").filter(|a| a.links >= 1 && !a.learner_alive)
    });
    std::thread::sleep(Duration::from_secs(6));
    l.signal(libc::SIGCONT);
    let before = learner_status(&dir).expect("learner status");
    let a = wait_for("the actor is back on a new session and sends again", Duration::from_secs(60), &dir, || {
        let (s, a) = (learner_status(&dir)?, actor_status(&dir, "a1")?);
        (a.links >= 2 && a.learner_alive && a.batches_sent > silent.batches_sent && s.actors_alive == vec!["a1".to_string()] && s.inserted > before.inserted)
            .then_some(a)
    });
    eprintln!("relinked: {a:?}");
    assert_eq!(a.batches_dropped, 0, "the outbox kept everything over a 6 s silence");
    let s = learner_status(&dir).expect("learner status");
    assert_eq!(s.rejected, 0, "nothing was rejected: {s:?}");
}

#[test]
fn actors_survive_a_learner_restart_and_training_resumes_from_the_checkpoint() {
    let _g = serial();
    let dir = temp_dir("e2e-restart");
    let port = free_port();
    let mut args = IP.to_vec();
    args.extend(["--start-steps", "500", "--weight-sync-period", "20", "--checkpoint-every", "100", "--checkpoint-buffer"]);
    let mut l = learner(port, "restart", &dir, &args);
    let _a1 = actor(port, "restart", "a1", &dir, &[]);
    let _a2 = actor(port, "restart", "a2", &dir, &[]);
    let before = wait_for("500 updates", Duration::from_secs(120), &dir, || learner_status(&dir).filter(|s| s.updates >= 500));
    assert!(l.terminate(Duration::from_secs(20)), "the learner stops cleanly on SIGTERM");
    let stopped = learner_status(&dir).expect("final status");
    assert!(stopped.updates >= before.updates);
    std::thread::sleep(Duration::from_secs(2));
    let a_mid = actor_status(&dir, "a1").expect("actor status");
    assert!(!a_mid.learner_alive, "the actor noticed the learner left");
    let mut args2 = args.clone();
    let out = dir.display().to_string();
    args2.extend(["--resume", &out]);
    let _l2 = learner(port, "restart", &dir, &args2);
    let s = wait_for("resumed, both actors reconnected, training past the checkpoint", Duration::from_secs(120), &dir, || {
        learner_status(&dir).filter(|s| {
            s.resumed_from_updates == stopped.updates && s.actors_alive.len() == 2 && s.updates > stopped.updates + 100
        })
    });
    assert!(s.policy_version > stopped.policy_version);
    wait_for("the actors act with the resumed learner's weights", Duration::from_secs(60), &dir, || {
        let a = actor_status(&dir, "a1")?;
        (a.learner_alive && a.policy_version > stopped.policy_version).then_some(())
    });
}

#[test]
fn bad_payloads_are_rejected_counted_and_never_enter_the_buffer() {
    let _g = serial();
    let dir = temp_dir("e2e-garbage");
    let port = free_port();
    let _l = learner(port, "garbage", &dir, &["--env", "Hopper-v5", "--start-steps", "64", "--checkpoint-every", "0"]);
    wait_for("learner up", Duration::from_secs(60), &dir, || learner_status(&dir));
    let keys = Keys::new("garbage").unwrap();
    let good = |seq: u64| TransitionBatch {
        actor_id: "probe".into(),
        seq,
        incarnation: 1,
        policy_version: 1, // a policy's actions (random ones after --start-steps are discarded)
        obs: vec![0.1; 32 * 11],
        actions: vec![0.5; 32 * 3],
        rewards: vec![1.0; 32],
        next_obs: vec![0.2; 32 * 11],
        terminated: vec![false; 32],
        truncated: vec![false; 32],
        env_index: vec![0; 32],
        episode_step: (0..32 as u32).collect(),
        lockstep_state: None,
    };
    let mut bad: Vec<(String, Vec<u8>)> = Vec::new();
    let tk = keys.transitions("probe");
    let ek = keys.episodes("probe");
    for key in [&tk, &ek] {
        bad.push((key.clone(), b"garbage".to_vec()));
        let v = codec::encode(&Message::Transitions(good(0)));
        bad.push((key.clone(), v[..v.len() / 2].to_vec())); // truncated
        let mut wrong_version = v.clone();
        wrong_version[4] = 99;
        bad.push((key.clone(), wrong_version));
        bad.push((key.clone(), vec![]));
    }
    let mut wrong_dims = good(0);
    wrong_dims.obs.truncate(31 * 11);
    bad.push((tk.clone(), codec::encode(&Message::Transitions(wrong_dims))));
    let mut nan = good(0);
    nan.rewards[3] = f32::NAN;
    bad.push((tk.clone(), codec::encode(&Message::Transitions(nan))));
    let mut inf_obs = good(0);
    inf_obs.next_obs[0] = f32::INFINITY;
    bad.push((tk.clone(), codec::encode(&Message::Transitions(inf_obs))));
    let wrong_kind = Message::Control(Control { epoch: 0, warmup: false, paused: false, policy_version: 1, inserted: 0, updates: 0, acks: vec![], window: 0 });
    bad.push((tk.clone(), codec::encode(&wrong_kind)));
    let nan_return = EpisodeResult { actor_id: "probe".into(), episode_return: f64::NAN, length: 3, eval: false, policy_version: 0 };
    bad.push((ek.clone(), codec::encode(&Message::Episode(nan_return))));
    let n_bad = bad.len() as u64;

    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5("mode", "\"peer\"").unwrap();
        c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]")).unwrap();
        c.insert_json5("scouting/multicast/enabled", "false").unwrap();
        let s = zenoh::open(c).await.unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        for (k, p) in &bad {
            s.put(k.as_str(), p.clone()).await.unwrap();
        }
        // Then 10 good batches (320 transitions): these, and only these, are inserted.
        for seq in 0..10 {
            s.put(tk.as_str(), codec::encode(&Message::Transitions(good(seq)))).await.unwrap();
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        s.close().await.unwrap();
    });
    let st = wait_for("every payload counted", Duration::from_secs(30), &dir, || {
        learner_status(&dir).filter(|s| s.rejected + s.inserted / 32 >= n_bad + 10 && s.updates > 0)
    });
    eprintln!("rejections: {:#?}", st.rejections);
    assert_eq!(st.rejected, n_bad, "each bad payload is rejected once");
    assert_eq!(st.inserted, 320, "only the good transitions entered the buffer");
    assert_eq!(st.lost_batches, 0);
    // The learner keeps training on the good data.
    wait_for("updates keep coming", Duration::from_secs(30), &dir, || learner_status(&dir).filter(|s| s.updates > st.updates));
}

#[test]
fn two_runs_on_one_endpoint_do_not_see_each_other() {
    let _g = serial();
    let dir_a = temp_dir("e2e-run-a");
    let dir_b = temp_dir("e2e-run-b");
    let port = free_port();
    let _la = learner(port, "run-a", &dir_a, &["--env", "InvertedPendulum-v5", "--start-steps", "200", "--checkpoint-every", "0"]);
    // Run b's learner joins the same zenoh network through run a's endpoint.
    let port_b = free_port();
    let _lb = learner(port_b, "run-b", &dir_b, &["--env", "Swimmer-v5", "--start-steps", "200", "--checkpoint-every", "0", "--connect", &format!("tcp/127.0.0.1:{port}")]);
    let _a = actor(port, "run-a", "only-a", &dir_a, &[]);
    let _b = actor(port, "run-b", "only-b", &dir_b, &[]);
    let sa = wait_for("run a trains with its actor", Duration::from_secs(90), &dir_a, || {
        learner_status(&dir_a).filter(|s| s.updates > 100 && !s.actors_alive.is_empty())
    });
    let sb = wait_for("run b trains with its actor", Duration::from_secs(90), &dir_b, || {
        learner_status(&dir_b).filter(|s| s.updates > 100 && !s.actors_alive.is_empty())
    });
    assert_eq!(sa.actors_alive, vec!["only-a".to_string()]);
    assert_eq!(sb.actors_alive, vec!["only-b".to_string()]);
    assert_eq!(sa.rejected + sb.rejected, 0, "no cross-run payload reached either learner");
    // Each actor runs its own run's env.
    assert_eq!(actor_status(&dir_a, "only-a").unwrap().actor_id, "only-a");
}

#[test]
fn a_learner_resumed_without_its_buffer_refills_it_and_trains_on() {
    let _g = serial();
    let dir = temp_dir("e2e-resume-nobuf");
    let port = free_port();
    let mut args = IP.to_vec();
    args.extend(["--start-steps", "500", "--weight-sync-period", "20", "--checkpoint-every", "100"]);
    let mut l = learner(port, "nobuf", &dir, &args);
    let _a = actor(port, "nobuf", "a1", &dir, &[]);
    wait_for("300 updates", Duration::from_secs(120), &dir, || learner_status(&dir).filter(|s| s.updates >= 300));
    assert!(l.terminate(Duration::from_secs(20)));
    let stopped = learner_status(&dir).expect("final status");
    let out = dir.display().to_string();
    let mut args2 = args.clone();
    args2.extend(["--resume", &out]);
    let _l2 = learner(port, "nobuf", &dir, &args2);
    let s = wait_for("updates resume after the buffer refills", Duration::from_secs(120), &dir, || {
        learner_status(&dir).filter(|s| s.resumed_from_updates == stopped.updates && s.updates > stopped.updates + 100)
    });
    assert!(!s.warmup, "a resumed learner does not send its actors back to random actions");
}
