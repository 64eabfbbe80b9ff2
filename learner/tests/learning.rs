//! SAC learns: InvertedPendulum-v5 reaches a deterministic evaluation return
//! of at least 950 (of 1000) within 30k env steps, for a fixed seed, on the
//! fast engine and on the candle engine.
use maxent_actor::env::Env;
use maxent_learner::agent::Algo;
use maxent_learner::candle::Engine;
use maxent_learner::sac_v2::SacV2Config;
use maxent_learner::train::{evaluate, TrainConfig, Trainer};

/// Trains until the deterministic evaluation (5 episodes, every 2.5k steps)
/// reaches 950 or 30k env steps pass; panics with the curve if it does not.
fn learns_inverted_pendulum(name: &str, engine: Engine, hidden: Vec<usize>) {
    let out = std::env::temp_dir().join(format!("maxent-learn-ip-{name}-{}", std::process::id()));
    let mut cfg = TrainConfig::new("InvertedPendulum-v5", Algo::Sac(SacV2Config { hidden, ..SacV2Config::default() }));
    cfg.total_steps = 30_000;
    cfg.start_steps = 5_000;
    cfg.seed = 1;
    cfg.out_dir = out.clone();
    cfg.verbose = false;
    cfg.engine = engine;
    let mut t = Trainer::new(cfg).unwrap();
    assert_eq!(t.agent.engine(), engine);
    let mut eval_env = Env::make("InvertedPendulum-v5").unwrap();
    let mut curve = Vec::new();
    let mut best = f64::MIN;
    let started = std::time::Instant::now();
    while t.global_step < 30_000 {
        t.step().unwrap();
        if t.global_step % 2_500 == 0 {
            let r = evaluate(&t.agent, &mut eval_env, 5, 12_345);
            curve.push((t.global_step, r));
            eprintln!("{name}: step {:>6}: deterministic eval return {r:.1} ({:.0} s)", t.global_step, started.elapsed().as_secs_f64());
            best = best.max(r);
            if r >= 950.0 {
                break;
            }
        }
    }
    assert!(best >= 950.0, "{name}: best deterministic eval return {best:.1} < 950 within 30k steps; curve {curve:?}");
    assert!(t.updates > 0 && t.updates <= t.global_step);
    std::fs::remove_dir_all(out).unwrap();
}

#[test]
fn sac_learns_inverted_pendulum_within_30k_steps() {
    learns_inverted_pendulum("fast", Engine::Fast, vec![256, 256]);
}

/// The candle engine with 64x64 networks: at 256x256 it updates ~40-55
/// times a second on these 2-core machines (7+ minutes for this test); at
/// 64x64 ~250 (the fast engine ~860), so the test stays CI-sized.
#[test]
fn candle_sac_learns_inverted_pendulum_within_30k_steps() {
    learns_inverted_pendulum("candle", Engine::Candle, vec![64, 64]);
}
