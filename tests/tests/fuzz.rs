//! Decoding and validation of every message type, through the same gates
//! the processes use (the learner's [`TransitionGate`] and
//! [`admit_episode`], the actor's `accept_info`, `accept_control`,
//! `accept_weights` and [`PolicyGate`]), on random and mutated inputs:
//! none may panic. 1M inputs in CI; more with
//! `MAXENT_FUZZ_ITERS=100000000 cargo test --release -p maxent-tests --test fuzz -- --nocapture`.
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use maxent_actor::inbound::{accept_control, accept_info, accept_weights, PolicyGate};
use maxent_learner::ingest::{admit_episode, IngestConfig, TransitionGate};
use maxent_proto::msg::{EpisodeResult, Hello, RunInfo};
use maxent_proto::{codec, EnvSpec, Keys, Message};
use maxent_tests::hostile::{batch, control_msg, info_msg, policy_file, policy_msg, transitions_msg};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn mutate(rng: &mut ChaCha8Rng, seed: &[u8], other: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    match rng.random_range(0..7) {
        0 => (0..rng.random_range(0..256)).map(|_| rng.random()).collect(),
        1 => {
            for _ in 0..rng.random_range(1..8) {
                if !b.is_empty() {
                    let k = rng.random_range(0..b.len());
                    b[k] = rng.random();
                }
            }
            b
        }
        2 => {
            b.truncate(rng.random_range(0..=b.len()));
            b
        }
        3 => {
            let k = rng.random_range(0..=b.len());
            let junk: Vec<u8> = (0..rng.random_range(1..16)).map(|_| rng.random::<u8>() | 0x80).collect();
            b.splice(k..k, junk);
            b
        }
        4 => {
            // Splice two valid messages.
            let k = rng.random_range(0..=b.len());
            let j = rng.random_range(0..=other.len());
            b.truncate(k);
            b.extend_from_slice(&other[j..]);
            b
        }
        5 => {
            // Extreme values at a random aligned spot (u64::MAX, NaN, 3e38...).
            let vals: [[u8; 8]; 4] = [u64::MAX.to_le_bytes(), f64::NAN.to_le_bytes(), [0xff, 0xff, 0x7f, 0x7f, 0, 0, 0x80, 0x7f], [0xfb; 8]];
            if b.len() >= 8 {
                let k = rng.random_range(0..b.len() - 7);
                b[k..k + 8].copy_from_slice(&vals[rng.random_range(0..4)]);
            }
            b
        }
        _ => {
            // A valid header, then a varint length prefix claiming gigabytes.
            b.truncate(6.min(b.len()));
            b.extend_from_slice(&[rng.random_range(0..6), 0xfd, 0xff, 0xff, 0xff, 0xff]);
            b.extend((0..rng.random_range(0..32)).map(|_| rng.random::<u8>()));
            b
        }
    }
}

#[test]
fn a_million_random_and_mutated_messages_never_panic_the_gates() {
    let iters: u64 = std::env::var("MAXENT_FUZZ_ITERS").ok().and_then(|v| v.parse().ok()).unwrap_or(1_000_000);
    let spec = EnvSpec::lookup("InvertedPendulum-v5").unwrap();
    let keys = Keys::new("fuzz").unwrap();
    let epoch = 42;
    let info = RunInfo { run: "fuzz".into(), spec: spec.clone(), algo: "sac".into(), hidden: vec![4], seed: 1, epoch, lockstep: None };
    let seeds: Vec<Vec<u8>> = vec![
        transitions_msg(batch(&spec, "a1", 1, 0, 3)),
        codec::encode(&Message::Hello(Hello { actor_id: "a1".into(), n_envs: 2, eval: false })),
        codec::encode(&Message::Episode(EpisodeResult { actor_id: "a1".into(), episode_return: 12.0, length: 40, eval: true, policy_version: 2 })),
        info_msg(info),
        control_msg(epoch, false),
        policy_msg(epoch, 3, policy_file(&spec, &[4], 0.1, &[])),
    ];
    let paused = Arc::new(AtomicBool::new(false));
    let mut gate = TransitionGate::new(keys.clone(), spec.clone(), IngestConfig::default(), paused.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let (mut admitted, mut loaded) = (0u64, 0u64);
    let key = keys.transitions("a1");
    for i in 0..iters {
        let s = &seeds[(i % seeds.len() as u64) as usize];
        let o = &seeds[rng.random_range(0..seeds.len())];
        let bytes = if i < seeds.len() as u64 { s.clone() } else { mutate(&mut rng, s, o) };
        if i % 1000 == 0 {
            paused.store(rng.random(), std::sync::atomic::Ordering::Relaxed);
        }
        if let Ok(m) = codec::decode(&bytes) {
            let _ = codec::validate(&m, &spec, codec::DEFAULT_MAX_ABS_VALUE);
        }
        admitted += u64::from(gate.admit(&key, &bytes).is_ok());
        let keys = maxent_proto::Keys::new("fuzz").unwrap();
        let _ = admit_episode(&keys, &keys.episodes("a"), &bytes, &spec, codec::DEFAULT_MAX_ABS_VALUE);
        let _ = accept_info(&bytes, "fuzz");
        let _ = accept_control(&bytes, epoch);
        if let Ok(w) = accept_weights(&bytes, epoch) {
            // A fresh gate each time so every candidate file is loaded, not skipped as old.
            let mut policy_gate = PolicyGate::new(spec.clone());
            if let Ok(p) = policy_gate.load(&w, epoch) {
                loaded += 1;
                let obs = [0.1f32, -0.2, 0.3, 0.0];
                let _ = p.act(&obs, 1, Some(&[0.5]));
                let _ = p.act(&obs, 1, None);
            }
        }
    }
    eprintln!("{iters} inputs: {admitted} batches admitted, {loaded} policy files loaded");
    assert!(admitted >= 1 && loaded >= 1, "the valid seeds pass: the gates are not refusing everything");
}
