//! Benchmarks of the wire (not tests):
//!
//! 1. Transitions per second through zenoh into the replay buffer on
//!    loopback: one publisher session sends pre-encoded Hopper batches as fast
//!    as it can (congestion control Block), one subscriber session runs the
//!    learner's ingest path (decode, validate, sequence accounting) and
//!    inserts every transition into a `ReplayBuffer`.
//! 2. Weight broadcast latency at 1, 4 and 8 subscribers: the learner's
//!    `PolicyWeights` message for a Hopper policy (256x256) is published;
//!    each subscriber decodes it and builds the candle policy (what an actor
//!    does to apply it); latency is publish -> applied.
//!
//! Each runs twice, in one process: on plain TCP (peers, as the loopback
//! main job), then on mutual TLS with the learner's access control (the
//! learner's and actors' real `--tls` configuration, credentials from
//! `learner certs` in a temp directory): the cost of TLS, side by side.
//!
//! `cargo run --release -p maxent-tests --bin bench-zenoh [-- --seconds S --batch B]`
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use maxent_learner::agent::{Agent, Algo};
use maxent_learner::replay::ReplayBuffer;
use maxent_learner::fast::sac_v2::SacV2Config;
use maxent_learner::ingest::{IngestConfig, TransitionGate};
use maxent_proto::msg::{PolicyWeights, TransitionBatch};
use maxent_proto::policy::PolicyNet;
use maxent_proto::{codec, EnvSpec, Keys, Message};
use zenoh::qos::CongestionControl;

/// Plain TCP or mutual TLS with the credentials in this directory.
static TLS: std::sync::OnceLock<Option<std::path::PathBuf>> = std::sync::OnceLock::new();

fn tls() -> Option<&'static std::path::Path> {
    TLS.get().and_then(|t| t.as_deref())
}

/// A learner-side (listen) or actor-side (connect) session config, built as the binaries build theirs.
fn config(listen: Option<u16>, connect: Option<u16>) -> zenoh::Config {
    let scheme = if tls().is_some() { "tls" } else { "tcp" };
    let args = maxent_net::ZenohArgs {
        listen: listen.map(|p| vec![format!("{scheme}/127.0.0.1:{p}")]).unwrap_or_default(),
        connect: connect.map(|p| vec![format!("{scheme}/127.0.0.1:{p}")]).unwrap_or_default(),
        ..Default::default()
    };
    let mut c = zenoh::Config::try_from(&args).expect("zenoh config");
    if let Some(dir) = tls() {
        if listen.is_some() {
            maxent_net::secure_learner(&mut c, dir, "bench").expect("tls learner");
        } else {
            maxent_net::secure_actor(&mut c, dir, None, false).expect("tls actor");
        }
    }
    c
}

fn arg(name: &str, default: f64) -> f64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

async fn throughput(seconds: f64, batch: usize) -> anyhow::Result<()> {
    let spec = EnvSpec::lookup("Hopper-v5")?;
    let keys = Keys::new("bench")?;
    let port = maxent_tests::cluster::free_port();
    let learner = zenoh::open(config(Some(port), None)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let sub = learner.declare_subscriber(keys.transitions_all()).with(flume::bounded(8192)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let inserted = Arc::new(AtomicU64::new(0));
    let ins = inserted.clone();
    let spec2 = spec.clone();
    let consumer = std::thread::spawn(move || {
        let mut gate = TransitionGate::new(Keys::new("bench").expect("run name"), spec2.clone(), IngestConfig::default(), Default::default());
        let mut lost = 0u64;
        let mut replay = ReplayBuffer::new(1_000_000, spec2.obs_dim, spec2.act_dim).expect("buffer");
        let (o, a) = (spec2.obs_dim, spec2.act_dim);
        while let Ok(sample) = sub.recv() {
            let bytes = sample.payload().to_bytes();
            if let Ok(adm) = gate.admit(sample.key_expr().as_str(), &bytes) {
                let b = adm.batch;
                lost += adm.lost;
                for k in 0..b.len() {
                    let _ = replay.push(&b.obs[k * o..(k + 1) * o], &b.actions[k * a..(k + 1) * a], b.rewards[k], &b.next_obs[k * o..(k + 1) * o], b.terminated[k]);
                }
                ins.fetch_add(b.len() as u64, Ordering::Relaxed);
            }
        }
        lost
    });
    let actor = zenoh::open(config(None, Some(port))).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let publ = actor
        .declare_publisher(keys.transitions("bench-actor"))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut seq = 0u64;
    let mk = |seq: u64| {
        codec::encode(&Message::Transitions(TransitionBatch {
            actor_id: "bench-actor".into(),
            seq,
            incarnation: 1,
            policy_version: 1,
            obs: (0..batch * spec.obs_dim).map(|i| (i % 13) as f32 * 0.1).collect(),
            actions: vec![0.3; batch * spec.act_dim],
            rewards: vec![1.0; batch],
            next_obs: vec![0.2; batch * spec.obs_dim],
            terminated: vec![false; batch],
            truncated: vec![false; batch],
            env_index: vec![0; batch],
            episode_step: (0..batch as u32).collect(),
            lockstep_state: None,
        }))
    };
    let payload_len = mk(0).len();
    let start = Instant::now();
    let base = inserted.load(Ordering::Relaxed);
    while start.elapsed().as_secs_f64() < seconds {
        // Encoding is part of the actor's cost: encode every batch.
        publ.put(mk(seq)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        seq += 1;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let got = inserted.load(Ordering::Relaxed) - base;
    let secs = start.elapsed().as_secs_f64() - 0.5;
    println!(
        "ingest: batch {batch} transitions ({payload_len} bytes): sent {} batches, inserted {got} transitions in {secs:.2} s = {:.0} transitions/s ({:.1} MB/s)",
        seq,
        got as f64 / secs,
        (got as f64 / batch as f64) * payload_len as f64 / secs / 1e6
    );
    drop(publ);
    actor.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    learner.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let lost = consumer.join().unwrap_or(0);
    println!("ingest: lost batches (sequence gaps): {lost}");
    Ok(())
}

async fn broadcast(n_subs: usize, rounds: usize) -> anyhow::Result<()> {
    let spec = EnvSpec::lookup("Hopper-v5")?;
    let keys = Keys::new("bench")?;
    let agent = Agent::new(&Algo::Sac(SacV2Config::default()), spec.obs_dim, spec.act_dim, 1);
    let weights = maxent_learner::checkpoint::policy_to_bytes(&agent, &spec.id, &spec.act_low, &spec.act_high)?;
    let port = maxent_tests::cluster::free_port();
    let learner = zenoh::open(config(Some(port), None)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let publ = learner.declare_publisher(keys.policy()).congestion_control(CongestionControl::Drop).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let lat = Arc::new(std::sync::Mutex::new(Vec::<u64>::new()));
    let mut subs = Vec::new();
    for _ in 0..n_subs {
        let s = zenoh::open(config(None, Some(port))).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let sub = s.declare_subscriber(keys.policy()).with(zenoh::handlers::RingChannel::new(1)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let lat = lat.clone();
        let t = tokio::spawn(async move {
            while let Ok(sample) = sub.recv_async().await {
                if let Ok(Message::Policy(w)) = codec::decode(&sample.payload().to_bytes()) {
                    if PolicyNet::from_safetensors(&w.safetensors).is_ok() {
                        lat.lock().unwrap().push(maxent_proto::now_us().saturating_sub(w.published_us));
                    }
                }
            }
        });
        subs.push((s, t));
    }
    tokio::time::sleep(Duration::from_millis(800)).await;
    for v in 1..=rounds as u64 {
        let msg = codec::encode(&Message::Policy(PolicyWeights { epoch: 1, version: v, updates: v, published_us: maxent_proto::now_us(), safetensors: weights.clone() }));
        publ.put(msg).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut l = lat.lock().unwrap().clone();
    l.sort_unstable();
    let pct = |p: f64| l.get(((l.len() as f64 * p) as usize).min(l.len().saturating_sub(1))).copied().unwrap_or(0) as f64 / 1000.0;
    println!(
        "broadcast: {n_subs} subscribers, {} weights of {} KB, {} applications: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        rounds,
        weights.len() / 1024,
        l.len(),
        pct(0.5),
        pct(0.99),
        l.last().copied().unwrap_or(0) as f64 / 1000.0
    );
    for (s, t) in subs {
        t.abort();
        let _ = s.close().await;
    }
    Ok(())
}

/// What one actor spends applying a Hopper policy, stage by stage, on one
/// thread (no transport): the broadcast's per-actor CPU cost.
fn apply_stages(rounds: usize) -> anyhow::Result<()> {
    let spec = EnvSpec::lookup("Hopper-v5")?;
    let agent = Agent::new(&Algo::Sac(SacV2Config::default()), spec.obs_dim, spec.act_dim, 1);
    let weights = maxent_learner::checkpoint::policy_to_bytes(&agent, &spec.id, &spec.act_low, &spec.act_high)?;
    let msg = codec::encode(&Message::Policy(PolicyWeights { epoch: 1, version: 1, updates: 1, published_us: 0, safetensors: weights.clone() }));
    let time = |f: &mut dyn FnMut()| {
        let t = Instant::now();
        for _ in 0..rounds {
            f();
        }
        t.elapsed().as_secs_f64() * 1e6 / rounds as f64
    };
    let encode = time(&mut || {
        std::hint::black_box(codec::encode(&Message::Policy(PolicyWeights { epoch: 1, version: 1, updates: 1, published_us: 0, safetensors: weights.clone() })));
    });
    let decode = time(&mut || {
        std::hint::black_box(codec::decode(&msg).ok());
    });
    let load = time(&mut || {
        std::hint::black_box(PolicyNet::for_env(&weights, &spec).ok());
    });
    println!("apply stages, Hopper policy of {} KB (message {} KB), per call: encode {encode:.0} us, decode {decode:.0} us, load (check + candle) {load:.0} us", weights.len() / 1024, msg.len() / 1024);
    Ok(())
}

fn main() -> anyhow::Result<()> {
    if std::env::args().any(|a| a == "--stages") {
        return apply_stages(200);
    }
    let seconds = arg("--seconds", 5.0);
    let batch = arg("--batch", 256.0) as usize;
    // One pass per child process (each sets the transport once): tcp, then tls.
    if let Ok(pass) = std::env::var("MAXENT_BENCH_PASS") {
        let _ = TLS.set(std::env::var_os("MAXENT_BENCH_PKI").filter(|_| pass == "tls").map(std::path::PathBuf::from));
        println!("== {pass} ==");
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
        return rt.block_on(async {
            throughput(seconds, batch).await?;
            for n in [1, 4, 8] {
                broadcast(n, 100).await?;
            }
            anyhow::Ok(())
        });
    }
    let pki = std::env::temp_dir().join(format!("maxent-bench-pki-{}", std::process::id()));
    maxent_learner::certs::make(&maxent_learner::certs::CertsConfig {
        out: pki.clone(),
        learner_names: vec![],
        router_names: vec![],
        actor_ids: vec![],
        evaluator_ids: vec![],
        shared_actor_cert: true,
        days: 30,
        ca_days: 30,
        reuse_ca: false,
        force: true,
    })?;
    let mut result = Ok(());
    for pass in ["tcp", "tls"] {
        let st = std::process::Command::new(std::env::current_exe()?)
            .args(std::env::args().skip(1))
            .env("MAXENT_BENCH_PASS", pass)
            .env("MAXENT_BENCH_PKI", &pki)
            .status()?;
        if !st.success() {
            result = Err(anyhow::anyhow!("the {pass} pass failed"));
        }
    }
    let _ = std::fs::remove_dir_all(&pki);
    result
}
