//! Mutual TLS and access control on loopback: credentials from
//! `learner certs`, a learner listening on `tls/...` with `--tls`, actors
//! and an evaluator connecting as zenoh clients with the actor certificate.
//! A client without a certificate, or with one from another CA, cannot open
//! a session; a client holding the actor certificate cannot put on `policy`
//! or `control` nor answer `info` / `policy/latest` (nothing it sends there
//! reaches the actors). Insiders (issue 26): the shared actor certificate
//! cannot report an evaluation (not on `evaluations/*`, which its access
//! control denies, nor on `episodes/<id>`, which the learner refuses), and a
//! per-actor certificate cannot speak for another id (another actor's
//! transitions with a future incarnation, the lockout measured before, never
//! arrive); the run learns as before. A site router that forges `control`
//! and `policy` is refused by the actor behind it (the learner signs them
//! end to end). A revoked actor is cut off within seconds, without a restart.
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use maxent_proto::msg::{EpisodeResult, RunInfo};
use maxent_proto::{codec, EnvSpec, Keys, Message};
use maxent_tests::cluster::{actor_at, actor_status, bin_dir, free_port, learner_at, learner_status, wait_for};
use maxent_tests::hostile::{batch, control_msg, info_msg, policy_file, policy_msg, transitions_msg};
use maxent_tests::temp_dir;

fn certs(out: &Path, extra: &[&str]) {
    let st = Command::new(bin_dir().join("learner")).arg("certs").arg("--out").arg(out).args(extra).status().expect("learner certs");
    assert!(st.success(), "learner certs failed");
}

/// A zenoh client of `endpoint` trusting `pki/ca.pem`, presenting `cert` (a name in `certs`, e.g. `actor`) or none.
fn client(endpoint: &str, pki: &Path, cert: Option<(&Path, &str)>) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    let path = |d: &Path, n: &str| serde_json::to_string(&d.join(n).display().to_string()).unwrap();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| c.insert_json5(k, v).unwrap_or_else(|e| panic!("{k}: {e}"));
    set(&mut c, "mode", "\"client\"");
    set(&mut c, "connect/endpoints", &format!("[\"{endpoint}\"]"));
    set(&mut c, "connect/timeout_ms", "3000");
    set(&mut c, "connect/exit_on_failure", "true");
    set(&mut c, "scouting/multicast/enabled", "false");
    let tls = match cert {
        Some((d, n)) => format!(
            "{{ root_ca_certificate: {}, connect_certificate: {}, connect_private_key: {}, enable_mtls: true }}",
            path(pki, "ca.pem"),
            path(d, &format!("{n}.pem")),
            path(d, &format!("{n}.key"))
        ),
        None => format!("{{ root_ca_certificate: {} }}", path(pki, "ca.pem")),
    };
    set(&mut c, "transport/link/tls", &tls);
    c
}

#[test]
fn only_certificate_holders_connect_and_an_actor_certificate_cannot_speak_for_the_learner() {
    let dir = temp_dir("tls");
    let pki = dir.join("pki");
    certs(&pki, &["--actor-id", "a1", "--evaluator-id", "eval", "--shared-actor-cert", "--router-san", "127.0.0.1"]);
    let other = dir.join("other-pki");
    certs(&other, &["--shared-actor-cert"]);
    let port = free_port();
    let ep = format!("tls/127.0.0.1:{port}");
    let run = "tls";
    let tls = pki.display().to_string();
    let _l = learner_at(
        &ep,
        run,
        &dir,
        &["--tls", &tls, "--env", "InvertedPendulum-v5", "--seed", "3", "--start-steps", "5000", "--weight-sync-period", "50", "--checkpoint-every", "0"],
    );
    // a1 has its own certificate (CN actor-a1: its own keys only), the evaluator its own (CN evaluator-eval); a2 shares `actor`.
    let _a1 = actor_at(&ep, run, "a1", &dir, &["--tls", &tls, "--envs", "1"]);
    let _a2 = actor_at(&ep, run, "a2", &dir, &["--tls", &tls, "--envs", "1"]);
    let _ev = actor_at(&ep, run, "eval", &dir, &["--tls", &tls, "--eval"]);
    let st = wait_for("three TLS actors alive and training under way", Duration::from_secs(120), &dir, || {
        learner_status(&dir).filter(|s| s.actors_alive.len() >= 3 && s.updates > 100)
    });
    let epoch = st.epoch;

    let rt = tokio::runtime::Runtime::new().unwrap();
    let _late = rt.block_on(async {
        // No certificate, another CA's certificate, plain TCP on the TLS port: no session.
        assert!(zenoh::open(client(&ep, &pki, None)).await.is_err(), "a client without a certificate opened a session");
        // Another CA's actor certificate, trusting the real CA (so the learner's client check is what refuses it).
        assert!(zenoh::open(client(&ep, &pki, Some((&other, "actor")))).await.is_err(), "a certificate of another CA was accepted");
        let mut plain = client(&format!("tcp/127.0.0.1:{port}"), &pki, None);
        plain.insert_json5("transport/link/tls", "{}").unwrap();
        assert!(zenoh::open(plain).await.is_err(), "plain TCP reached the TLS port");

        // The actor certificate: a session, but none of the learner's powers.
        let z = zenoh::open(client(&ep, &pki, Some((&pki, "actor")))).await.expect("the actor certificate opens a session");
        let keys = Keys::new(run).unwrap();
        let spec = EnvSpec::lookup("InvertedPendulum-v5").unwrap();
        let forged_info = info_msg(RunInfo { run: run.into(), spec: spec.clone(), algo: "sac".into(), hidden: vec![8], seed: 0, epoch: 1, lockstep: None });
        let qi = z.declare_queryable(keys.info_all()).await.unwrap();
        let ql = z.declare_queryable(keys.policy_latest_all()).await.unwrap();
        // A well-formed policy of the real epoch with the highest version: if it
        // reached an actor, the actor would follow it and ignore the learner.
        let forged = policy_msg(epoch, u64::MAX, policy_file(&spec, &[8], 0.0, &[]));
        let f2 = forged.clone();
        tokio::spawn(async move {
            while let Ok(q) = qi.recv_async().await {
                let _ = q.reply(q.key_expr().clone(), forged_info.clone()).await;
            }
        });
        tokio::spawn(async move {
            while let Ok(q) = ql.recv_async().await {
                let _ = q.reply(q.key_expr().clone(), f2.clone()).await;
            }
        });
        for _ in 0..20 {
            let _ = z.put(keys.policy(), forged.clone()).await;
            let _ = z.put(keys.control(), control_msg(epoch, true)).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        // Insiders. The shared actor certificate reports forged evaluations
        // on the evaluator's key (999999, which the learner would refuse as
        // more than the task can give, had it arrived) and on a training key
        // (1000, the task's maximum); a1's own certificate puts a batch for
        // a2 with an incarnation 23 h ahead (which, had it arrived, would
        // refuse a2's real batches as stale) and an evaluation of its own.
        let forged_eval = |id: &str, r: f64| codec::encode(&Message::Episode(EpisodeResult { actor_id: id.into(), episode_return: r, length: 1000, eval: true, policy_version: 1 }));
        let mine = zenoh::open(client(&ep, &pki, Some((&pki, "actor-a1")))).await.expect("a1's certificate opens a session");
        let ahead = maxent_proto::now_us() + 23 * 3600 * 1_000_000;
        for seq in 0..5 {
            let _ = z.put(keys.evaluations("eval"), forged_eval("eval", 999_999.0)).await;
            let _ = z.put(keys.episodes("a2"), forged_eval("a2", 1000.0)).await;
            let _ = mine.put(keys.evaluations("a1"), forged_eval("a1", 999_999.0)).await;
            let _ = mine.put(keys.transitions("a2"), transitions_msg(batch(&spec, "a2", ahead, seq, 8))).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let _ = mine.close().await;
        // Keep the intruder's queryables up while an actor joins late.
        let late = actor_at(&ep, run, "late", &dir, &["--tls", &tls, "--envs", "1"]);
        wait_for("a late actor joins through the real info reply", Duration::from_secs(60), &dir, || {
            actor_status(&dir, "late").filter(|a| a.learner_epoch == epoch && a.weights_applied >= 1)
        });
        let _ = z.close().await;
        late
    });
    let before = learner_status(&dir).unwrap();
    let s = wait_for("every actor keeps following the learner", Duration::from_secs(120), &dir, || {
        let s = learner_status(&dir)?;
        ["a1", "a2", "eval", "late"]
            .iter()
            .all(|id| actor_status(&dir, id).is_some_and(|a| a.learner_epoch == epoch && a.policy_version > before.policy_version && a.policy_version <= s.policy_version))
            .then_some(s)
    });
    for id in ["a1", "a2", "eval", "late"] {
        let a = actor_status(&dir, id).unwrap();
        assert!(!a.refused.contains_key("info/conflicting"), "{id} heard the intruder's info reply: {:?}", a.refused);
    }
    assert!(s.actors_alive.contains(&"a1".to_string()), "the per-actor certificate works: {:?}", s.actors_alive);
    let reason = |s: &maxent_learner::server::Status, r: &str| s.rejections.get(r).copied().unwrap_or(0);
    assert!(reason(&s, "key/eval_mismatch") >= 1, "the shared certificate's evaluation on episodes/a2 arrived and was refused: {:?}", s.rejections);
    for r in ["seq/stale_incarnation", "seq/future_incarnation", "key/actor_mismatch"] {
        assert_eq!(reason(&s, r), 0, "{r}: a1's batch for a2 never arrives (access control), nor is a2 locked out: {:?}", s.rejections);
    }
    assert_eq!(reason(&s, "invalid/return_above_env_max"), 0, "no put on evaluations/* but the evaluator's arrives (access control): {:?}", s.rejections);
    let s = wait_for("deterministic evaluation return >= 950 over TLS", Duration::from_secs(600), &dir, || {
        let s = learner_status(&dir)?;
        actor_status(&dir, "eval").filter(|a| a.last_episode_return.is_some_and(|r| r >= 950.0))?;
        Some(s)
    });
    let s = wait_for("the learner has the evaluator's returns", Duration::from_secs(60), &dir, || learner_status(&dir).filter(|x| x.best_eval_return.is_some_and(|r| r >= 950.0)).or(Some(s.clone())));
    assert!(s.best_eval_return.is_some_and(|r| r <= 1000.0), "only the evaluator's returns count: best {:?}", s.best_eval_return);

    // A router that forges: a site router with the run's router certificate
    // (between the learner and actor r1) publishes its own control (pause)
    // and policy (the highest version). r1 holds the learner's public key
    // (learner-sign.pub): it refuses both and goes on following the learner.
    let rport = free_port();
    let rep = format!("tls/127.0.0.1:{rport}");
    let _r1 = rt.block_on(async {
        let args = maxent_net::ZenohArgs { listen: vec![rep.clone()], connect: vec![ep.clone()], ..Default::default() };
        let mut rc = zenoh::Config::try_from(&args).unwrap();
        maxent_net::secure_router(&mut rc, &pki, run).unwrap();
        let router = zenoh::open(rc).await.expect("the forging router opens");
        let r1 = actor_at(&rep, run, "r1", &dir, &["--tls", &tls, "--envs", "1"]);
        let keys = Keys::new(run).unwrap();
        let spec = EnvSpec::lookup("InvertedPendulum-v5").unwrap();
        let forged_policy = policy_msg(epoch, u64::MAX, policy_file(&spec, &[8], 0.0, &[]));
        let mut badly_signed = control_msg(epoch, true);
        badly_signed.extend_from_slice(b"MXSG");
        badly_signed.extend_from_slice(&[7u8; 64]);
        for _ in 0..100 {
            let _ = router.put(keys.control(), control_msg(epoch, true)).await;
            let _ = router.put(keys.control(), badly_signed.clone()).await;
            let _ = router.put(keys.policy(), forged_policy.clone()).await;
            if actor_status(&dir, "r1").is_some_and(|a| a.refused.contains_key("sig/missing") && a.refused.contains_key("sig/bad") && a.weights_applied > 0) {
                break;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let _ = router.close().await;
        r1
    });
    let r1 = actor_status(&dir, "r1").expect("r1's status");
    assert!(r1.refused.contains_key("sig/missing") && r1.refused.contains_key("sig/bad"), "the router's forgeries are refused: {:?}", r1.refused);
    assert!(r1.learner_epoch == epoch && r1.weights_applied > 0, "r1 follows the learner through the router: {r1:?}");
    // Its policy is one the learner published (the status files are written
    // every half second: the learner's may be a version behind for a moment;
    // the forged version 2^64-1 it never reaches).
    wait_for("r1's policy version is the learner's, not the router's", Duration::from_secs(10), &dir, || learner_status(&dir).filter(|x| x.policy_version >= r1.policy_version));

    // Revocation without a restart: a1 is listed in revoked.txt; within
    // seconds everything it sends is refused and it leaves the live actors,
    // while a2 goes on inserting.
    std::fs::write(pki.join("revoked.txt"), "a1 # revoked by the test\n").unwrap();
    let cut = wait_for("a1 is cut off", Duration::from_secs(15), &dir, || {
        learner_status(&dir).filter(|x| reason(x, "key/revoked") >= 1 && !x.actors_alive.iter().any(|i| i == "a1"))
    });
    wait_for("a2 goes on inserting after a1's revocation", Duration::from_secs(60), &dir, || {
        let a2 = actor_status(&dir, "a2")?;
        let x = learner_status(&dir)?;
        (x.inserted > cut.inserted + 1000 && a2.batches_sent > 0).then_some(x)
    });
}
