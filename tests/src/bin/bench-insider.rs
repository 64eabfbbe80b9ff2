//! What one id's flood of valid transitions costs the honest actors (issue
//! 26, fair shares): a benchmark, not a test (it checks nothing, it prints).
//!
//!   cargo build --release -p maxent-learner -p maxent-actor -p maxent-tests
//!   MAXENT_BIN_DIR=target/release target/release/bench-insider [--seconds S] [--flood-rate N]
//!
//! For each configuration, per-id limits off (`--max-id-transitions 0
//! --max-id-mib 0`: what the learner did before them) and on (the
//! defaults, and a tight 2,000 transitions/s), it starts a learner on
//! InvertedPendulum-v5 with two honest actors (one env each) on loopback,
//! waits for the end of the warm-up, measures the honest actors'
//! transitions the learner inserted per second (status.json's
//! `inserted_by_actor`; their env steps are printed too, but they equal
//! inserted transitions only while the flow-control window holds: an
//! actor's window slides after 2 s without acknowledgements) for S seconds
//! (default 15), then again for S seconds while one peer floods valid batches
//! of 256 transitions under one id, as fast as it can put them. It prints
//! the two rates, their ratio, what the flooder sent and what the learner
//! refused. The flooder runs in this process: on a 2-core machine it also
//! takes CPU from the learner, in every configuration alike, so compare
//! the configurations with each other, or cap the flood (`--flood-rate N`
//! transitions/s) so that what it costs in CPU and what it costs through
//! the learner's admission are measured apart.
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use maxent_proto::{EnvSpec, Keys};
use maxent_tests::cluster::{actor, actor_status, free_port, learner, learner_status, wait_for};
use maxent_tests::hostile::{batch, peer_config, transitions_msg};

fn honest_steps(dir: &std::path::Path) -> u64 {
    ["a1", "a2"].iter().filter_map(|id| actor_status(dir, id)).map(|a| a.env_steps).sum()
}

/// The honest actors' transitions the learner inserted (its status).
fn honest_inserted(dir: &std::path::Path) -> u64 {
    learner_status(dir).map_or(0, |s| ["a1", "a2"].iter().filter_map(|id| s.inserted_by_actor.get(*id)).sum())
}

fn measure(dir: &std::path::Path, secs: f64) -> f64 {
    let (s0, i0, t0) = (honest_steps(dir), honest_inserted(dir), Instant::now());
    std::thread::sleep(Duration::from_secs_f64(secs));
    let dt = t0.elapsed().as_secs_f64();
    let inserted = honest_inserted(dir).saturating_sub(i0) as f64 / dt;
    eprintln!("    honest env steps {:.0}/s, honest transitions inserted {inserted:.0}/s", (honest_steps(dir).saturating_sub(s0)) as f64 / dt);
    inserted
}

fn one(label: &str, extra: &[&str], secs: f64, flood_rate: Option<f64>) -> anyhow::Result<()> {
    let dir = maxent_tests::temp_dir("bench-insider");
    let port = free_port();
    let run = "insider";
    let mut args = vec!["--env", "InvertedPendulum-v5", "--seed", "1", "--start-steps", "2000"];
    args.extend_from_slice(extra);
    let mut l = learner(port, run, &dir, &args);
    let mut a1 = actor(port, run, "a1", &dir, &["--envs", "1"]);
    let mut a2 = actor(port, run, "a2", &dir, &["--envs", "1"]);
    wait_for("warm-up done", Duration::from_secs(120), &dir, || learner_status(&dir).filter(|s| s.updates > 500));
    let before = measure(&dir, secs);

    let spec = EnvSpec::lookup("InvertedPendulum-v5")?;
    let keys = Keys::new(run)?;
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let flooder = {
        let (stop, sent, endpoint) = (stop.clone(), sent.clone(), format!("tcp/127.0.0.1:{port}"));
        std::thread::spawn(move || -> anyhow::Result<()> {
            let rt = tokio::runtime::Runtime::new()?;
            rt.block_on(async {
                let z = zenoh::open(peer_config(&endpoint)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
                let key = keys.transitions("flooder");
                let mut seq = 0;
                let t0 = Instant::now();
                while !stop.load(Ordering::Relaxed) {
                    if let Some(rate) = flood_rate {
                        // Ahead of the cap: wait until the next batch is due.
                        let due = Duration::from_secs_f64(sent.load(Ordering::Relaxed) as f64 / rate);
                        if let Some(wait) = due.checked_sub(t0.elapsed()) {
                            tokio::time::sleep(wait).await;
                        }
                    }
                    z.put(key.as_str(), transitions_msg(batch(&spec, "flooder", 1, seq, 256))).await.map_err(|e| anyhow::anyhow!("{e}"))?;
                    seq += 1;
                    sent.fetch_add(256, Ordering::Relaxed);
                }
                anyhow::Ok(())
            })
        })
    };
    let rej0 = learner_status(&dir).map(|s| s.rejections).unwrap_or_default();
    let during = measure(&dir, secs);
    stop.store(true, Ordering::Relaxed);
    flooder.join().map_err(|_| anyhow::anyhow!("the flooder panicked"))??;
    std::thread::sleep(Duration::from_secs(1));
    let rej1 = learner_status(&dir).map(|s| s.rejections).unwrap_or_default();
    let refused: Vec<String> = rej1.iter().filter(|(k, &v)| v > rej0.get(*k).copied().unwrap_or(0)).map(|(k, v)| format!("{k} {}", v - rej0.get(k).copied().unwrap_or(0))).collect();
    println!(
        "{label:<34} honest {before:>7.0} -> {during:>7.0} inserted/s ({:>4.2}x); flooder put {:>9} transitions ({:>7.0}/s); refused: {}",
        during / before.max(1e-9),
        sent.load(Ordering::Relaxed),
        sent.load(Ordering::Relaxed) as f64 / secs,
        if refused.is_empty() { "none".to_string() } else { refused.join(", ") }
    );
    for p in [&mut a1, &mut a2] {
        p.kill();
    }
    l.terminate(Duration::from_secs(30));
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let mut secs = 15.0;
    let mut flood_rate = None;
    let mut args = std::env::args().skip(1);
    let positive = |v: Option<String>, flag: &str| v.and_then(|v| v.parse().ok()).filter(|v: &f64| *v > 0.0 && v.is_finite()).ok_or_else(|| anyhow::anyhow!("{flag} needs a positive number"));
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seconds" => secs = positive(args.next(), "--seconds")?,
            "--flood-rate" => flood_rate = Some(positive(args.next(), "--flood-rate")?),
            _ => anyhow::bail!("unknown argument {a} (--seconds S, --flood-rate N)"),
        }
    }
    let cap = flood_rate.map_or("as fast as it can".to_string(), |r| format!("at most {r} transitions/s"));
    println!("bench-insider: {secs} s per phase, InvertedPendulum-v5, 2 honest actors x 1 env, one flooding id (256-transition batches, {cap})");
    one("per-id limits off (before)", &["--max-id-transitions", "0", "--max-id-mib", "0"], secs, flood_rate)?;
    one("per-id limits on (defaults)", &[], secs, flood_rate)?;
    one("per-id limit 2,000 transitions/s", &["--max-id-transitions", "2000"], secs, flood_rate)?;
    Ok(())
}
