//! A hostile peer on plain zenoh (no TLS) against a learner, two actors and
//! an evaluator learning InvertedPendulum-v5. It speaks the wire format and
//! sends every attack the trust issue measured or found by reading:
//! a forged future epoch (hijack), bounds of +-3e38 and NaN / inverted
//! log-std limits in policy files (crash), huge rewards (poison), forged
//! pauses and an actor that ignores its flow-control window (stall), a run info with a wrong
//! spec, long and ever-new actor ids, u64::MAX sequence numbers and
//! key/payload id mismatches, one id flooding valid transitions and hellos
//! beyond its per-id rate (issue 26, fair shares). Nothing may die, the actors must keep
//! following the real learner, no non-finite weight may be saved, every
//! refusal is counted under a fixed reason, and SAC still learns.
//!
//! Not here, because plain zenoh cannot stop it: a well-formed, finite
//! policy of the learner's real epoch with a higher version. Any peer can
//! read the epoch and send one; only `--tls` (tests/tls.rs: the actor
//! certificate may not put on `policy`) keeps it from the actors.
use std::time::Duration;

use maxent_proto::msg::RunInfo;
use maxent_proto::{EnvSpec, Keys};
use maxent_tests::cluster::{actor, actor_status, free_port, learner, learner_status, wait_for};
use maxent_tests::hostile::{all_finite, batch, control_msg, info_msg, peer_config, policy_msg, policy_file, transitions_msg};
use maxent_tests::temp_dir;

#[test]
fn a_hostile_peer_cannot_crash_hijack_poison_or_stall_a_run() {
    let dir = temp_dir("hostile");
    let port = free_port();
    let run = "hostile";
    let spec = EnvSpec::lookup("InvertedPendulum-v5").unwrap();
    let keys = Keys::new(run).unwrap();
    let mut l = learner(
        port,
        run,
        &dir,
        &["--env", "InvertedPendulum-v5", "--seed", "3", "--start-steps", "5000", "--weight-sync-period", "50", "--checkpoint-every", "500", "--error-buffer", "200", "--pause-quota", "256", "--pause-grace", "0.5", "--max-id-transitions", "20000", "--max-id-episodes", "2000"],
    );
    let mut a1 = actor(port, run, "a1", &dir, &["--envs", "1"]);
    let mut a2 = actor(port, run, "a2", &dir, &["--envs", "1"]);
    let mut ev = actor(port, run, "eval", &dir, &["--eval"]);
    let st = wait_for("actors alive and the first policies out", Duration::from_secs(90), &dir, || {
        learner_status(&dir).filter(|s| s.actors_alive.len() >= 3 && s.updates > 100)
    });
    let epoch = st.epoch;
    assert!(epoch > 0);

    let rt = tokio::runtime::Runtime::new().unwrap();
    let late = rt.block_on(async {
        let z = zenoh::open(peer_config(&format!("tcp/127.0.0.1:{port}"))).await.unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        // A forged info answerer: a spec that would index past the bounds, bounds of 3e38.
        let mut bad_spec = spec.clone();
        bad_spec.act_dim = 3;
        bad_spec.act_high = vec![3e38; 3];
        let forged_info = info_msg(RunInfo { run: run.into(), spec: bad_spec, algo: "sac".into(), hidden: vec![8], seed: 0, epoch: u64::MAX, lockstep: None });
        let q = z.declare_queryable(keys.info_all()).await.unwrap();
        let info_task = tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                let _ = query.reply(query.key_expr().clone(), forged_info.clone()).await;
            }
        });
        let good_file = policy_file(&spec, &[8], 0.5, &[]);
        let attacks: Vec<(&str, Vec<u8>)> = vec![
            // Hijack: a "newer" epoch than every real broadcast.
            ("policy", policy_msg(u64::MAX, u64::MAX, good_file.clone())),
            // Crash: the real epoch (learned like any peer could), poisonous metadata.
            ("policy", policy_msg(epoch, u64::MAX, policy_file(&spec, &[8], 0.5, &[("act_low", "[-3e38]"), ("act_high", "[3e38]")]))),
            ("policy", policy_msg(epoch, u64::MAX, policy_file(&spec, &[8], 0.5, &[("log_std_min", "NaN")]))),
            ("policy", policy_msg(epoch, u64::MAX, policy_file(&spec, &[8], 0.5, &[("log_std_min", "3"), ("log_std_max", "-3")]))),
            ("policy", policy_msg(epoch, u64::MAX, policy_file(&spec, &[8], f32::NAN, &[]))),
            ("policy", policy_msg(epoch, u64::MAX, policy_file(&spec, &[8], f32::INFINITY, &[]))),
            ("policy", b"MXNT\x02\x00garbage".to_vec()),
            // Stall: forged pauses (the real learner's control overrides them within 200 ms).
            ("control", control_msg(epoch, true)),
            ("control", control_msg(u64::MAX, true)),
        ];
        for _ in 0..3 {
            for (k, p) in &attacks {
                let key = if *k == "policy" { keys.policy() } else { keys.control() };
                z.put(key, p.clone()).await.unwrap();
                // Spaced out: a subscriber keeps only the newest weights, so each attack gets its turn.
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
        // Poison: finite but huge values.
        let t = keys.transitions("evil");
        let mut poison = batch(&spec, "evil", 1, 0, 16);
        poison.rewards[3] = 3e38;
        z.put(t.as_str(), transitions_msg(poison)).await.unwrap();
        let mut poison_obs = batch(&spec, "evil", 1, 1, 16);
        poison_obs.next_obs[0] = -1e30;
        z.put(t.as_str(), transitions_msg(poison_obs)).await.unwrap();
        // Sequence numbers: an overflow, then a replay of an old batch.
        z.put(t.as_str(), transitions_msg(batch(&spec, "evil", 1, u64::MAX, 4))).await.unwrap();
        z.put(t.as_str(), transitions_msg(batch(&spec, "evil", 1, 10, 4))).await.unwrap();
        z.put(t.as_str(), transitions_msg(batch(&spec, "evil", 1, 10, 4))).await.unwrap();
        // Key / payload mismatch, and a 100 kB actor id.
        z.put(t.as_str(), transitions_msg(batch(&spec, "a1", 1, 0, 4))).await.unwrap();
        z.put(t.as_str(), transitions_msg(batch(&spec, &"x".repeat(100_000), 1, 0, 4))).await.unwrap();
        // Ever-new ids with long rejected names: counters must not grow per sender.
        for i in 0..300 {
            let id = format!("ghost-{i}-{}", "y".repeat(60));
            z.put(keys.transitions("ghost").as_str(), transitions_msg(batch(&spec, &id, i, 0, 1))).await.unwrap();
        }
        // An actor that ignores its flow-control window: a flood of valid
        // batches, then a second one. Its batches wait in its own queue of
        // the learner's fair queue, which takes the real actors' batches in
        // their turn (nobody is paused by it); beyond the 256 transitions its
        // queue holds (--pause-quota here, above the error buffer of 200),
        // they are refused (rate/share).
        for seq in 0..200 {
            z.put(keys.transitions("greedy").as_str(), transitions_msg(batch(&spec, "greedy", 7, seq, 8))).await.unwrap();
        }
        tokio::time::sleep(Duration::from_millis(1000)).await;
        for seq in 200..300 {
            z.put(keys.transitions("greedy").as_str(), transitions_msg(batch(&spec, "greedy", 7, seq, 8))).await.unwrap();
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        // One id's flood beyond its share: 51,200 valid transitions in well
        // under a second against 20,000/s with a burst of one second's worth
        // (the honest actors, after their 5000 warm-up steps, insert at the
        // learner's update rate: far below), and 5000 hellos against 2000/s
        // (the honest actors end a few hundred random episodes a second at most).
        for seq in 0..200 {
            z.put(keys.transitions("flooder").as_str(), transitions_msg(batch(&spec, "flooder", 9, seq, 256))).await.unwrap();
        }
        let hello = maxent_proto::codec::encode(&maxent_proto::Message::Hello(maxent_proto::msg::Hello { actor_id: "flooder".into(), n_envs: 1, eval: false }));
        for _ in 0..5000 {
            z.put(keys.episodes("flooder").as_str(), hello.clone()).await.unwrap();
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        (info_task, z)
    });
    // A late joiner hears the forged info reply (and the real one) and must pick the real one.
    let mut late_actor = actor(port, run, "late", &dir, &["--envs", "1"]);
    wait_for("the late actor joined with the real spec", Duration::from_secs(60), &dir, || {
        actor_status(&dir, "late").filter(|a| a.learner_epoch == epoch && a.weights_applied >= 1)
    });
    drop(late);

    // The actors keep following the real learner.
    let before = learner_status(&dir).unwrap();
    let after = wait_for("the actors keep applying the real learner's new weights", Duration::from_secs(120), &dir, || {
        let s = learner_status(&dir)?;
        let ok = ["a1", "a2", "eval"].iter().all(|id| {
            actor_status(&dir, id).is_some_and(|a| a.learner_epoch == epoch && a.policy_version > before.policy_version && a.policy_version <= s.policy_version)
        });
        ok.then_some(s)
    });
    for id in ["a1", "a2", "eval"] {
        let a = actor_status(&dir, id).unwrap();
        eprintln!("{id} refused: {:?}", a.refused);
        assert!(a.refused.get("epoch/other").copied().unwrap_or(0) >= 1, "{id}: {:?}", a.refused);
        assert!(a.refused.get("policy/bad_file").copied().unwrap_or(0) >= 1, "{id}: {:?}", a.refused);
    }
    let la = actor_status(&dir, "late").unwrap();
    assert!(la.refused.get("invalid/spec").copied().unwrap_or(0) >= 1, "late: {:?}", la.refused);

    // The learner refused the poison, counted by fixed reasons.
    eprintln!("learner rejections: {:#?}", after.rejections);
    for code in ["invalid/out_of_bounds", "seq/overflow", "seq/duplicate", "key/actor_mismatch", "invalid/name", "rate/share", "rate/transitions", "rate/episodes"] {
        assert!(after.rejections.get(code).copied().unwrap_or(0) >= 1, "{code}: {:?}", after.rejections);
    }
    assert!(after.rejections.len() <= 14, "reason codes stay a fixed set: {:?}", after.rejections);
    assert_eq!(after.non_finite_updates, 0, "no update went non-finite");

    // And SAC still learns: the evaluator's own deterministic return.
    wait_for("deterministic evaluation return >= 950", Duration::from_secs(600), &dir, || {
        actor_status(&dir, "eval").filter(|a| a.last_episode_return.is_some_and(|r| r >= 950.0))
    });
    for (name, p) in [("learner", &mut l), ("a1", &mut a1), ("a2", &mut a2), ("eval", &mut ev), ("late", &mut late_actor)] {
        assert!(p.alive(), "{name} died");
    }
    assert!(l.terminate(Duration::from_secs(30)), "the learner stops cleanly");
    let ckpt = dir.join("learner.safetensors");
    assert!(ckpt.exists());
    assert!(all_finite(&ckpt), "no non-finite value was saved");
    assert!(all_finite(&dir.join("policy.safetensors")));
}
