//! SAC learns: InvertedPendulum-v5 reaches a deterministic evaluation return
//! of at least 950 (of 1000) within 30k env steps, for a fixed seed, on the
//! fast engine (fp32 and bf16 matmuls) and on the candle engine.
use maxent_env::Env;
use maxent_learner::agent::Algo;
use maxent_learner::nn::bf16::Matmul;
use maxent_learner::candle::Engine;
use maxent_learner::fast::sac_v2::SacV2Config;
use maxent_learner::train::{evaluate, TrainConfig, Trainer};

/// Trains until the deterministic evaluation (5 episodes, every 2.5k steps)
/// reaches 950 or 30k env steps pass; panics with the curve if it does not.
fn learns_inverted_pendulum(name: &str, engine: Engine, matmul: Matmul, hidden: Vec<usize>) {
    let out = std::env::temp_dir().join(format!("maxent-learn-ip-{name}-{}", std::process::id()));
    let mut cfg = TrainConfig::new("InvertedPendulum-v5", Algo::Sac(SacV2Config { hidden, ..SacV2Config::default() }));
    cfg.total_steps = 30_000;
    cfg.start_steps = 5_000;
    cfg.seed = 1;
    cfg.out_dir = out.clone();
    cfg.verbose = false;
    cfg.compute.engine = engine;
    cfg.compute.matmul = matmul;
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
    learns_inverted_pendulum("fast", Engine::Fast, Matmul::F32, vec![256, 256]);
}

/// bf16 matmul operands with fp32 accumulation and fp32 weights (`--matmul
/// bf16`): what bf16 resolves to on this CPU (AMX, else AVX-512 BF16), else
/// the same numerics emulated.
#[test]
fn sac_learns_inverted_pendulum_with_bf16_matmuls() {
    let matmul = match maxent_learner::nn::bf16::MatmulMode::Bf16.resolve() {
        Ok(Matmul::F32) | Err(_) => {
            eprintln!("no AMX and no AVX512-BF16 here: bf16 emulated in software");
            Matmul::Bf16Emulated
        }
        Ok(m) => m,
    };
    learns_inverted_pendulum(&format!("fast-{matmul:?}"), Engine::Fast, matmul, vec![256, 256]);
}

/// The candle engine with 64x64 networks: at 256x256 it updates ~40-55
/// times a second on these 2-core machines (7+ minutes for this test); at
/// 64x64 ~250 (the fast engine ~860), so the test stays CI-sized.
#[test]
fn candle_sac_learns_inverted_pendulum_within_30k_steps() {
    learns_inverted_pendulum("candle", Engine::Candle, Matmul::F32, vec![64, 64]);
}

/// REINFORCE (learned baseline) improves InvertedPendulum-v5 well above a
/// random policy within a CI-sized budget. A uniform-random policy scores
/// ~5-10 there (the pole falls within a few dozen steps); the threshold,
/// a best deterministic evaluation of at least 500, is far above that
/// (50 times random); this seed first reached it at 90k env steps (1000 at 130k) when
/// the test was written (`learner train --algo reinforce --hidden 64,64 --lr 1e-3`).
/// REINFORCE needs far more env steps than SAC, but its steps are cheap
/// (one gradient step per 1000 env steps), so the budget is 200k.
#[test]
fn reinforce_improves_inverted_pendulum_well_above_random() {
    use maxent_learner::candle::reinforce::ReinforceConfig;
    const THRESHOLD: f64 = 500.0;
    let out = std::env::temp_dir().join(format!("maxent-learn-ip-reinforce-{}", std::process::id()));
    let algo = Algo::Reinforce(ReinforceConfig { hidden: vec![64, 64], policy_lr: 1e-3, ..ReinforceConfig::default() });
    let mut cfg = TrainConfig::new("InvertedPendulum-v5", algo);
    cfg.total_steps = 200_000;
    cfg.seed = 1;
    cfg.out_dir = out.clone();
    cfg.verbose = false;
    let mut t = Trainer::new(cfg).unwrap();
    let mut eval_env = Env::make("InvertedPendulum-v5").unwrap();
    let random = {
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(3);
        let mut total = 0.0;
        for ep in 0..20 {
            eval_env.reset(Some(100 + ep));
            loop {
                let a = [rand::Rng::random_range(&mut rng, -3.0f32..=3.0)];
                let s = eval_env.step(&a).unwrap();
                total += s.reward;
                if s.terminated || s.truncated {
                    break;
                }
            }
        }
        total / 20.0
    };
    let (mut best, mut curve) = (f64::MIN, Vec::new());
    while t.global_step < 200_000 {
        t.step().unwrap();
        if t.global_step % 10_000 == 0 {
            let r = evaluate(&t.agent, &mut eval_env, 5, 12_345);
            curve.push((t.global_step, r));
            eprintln!("reinforce: step {:>6}: deterministic eval return {r:.1} (updates {})", t.global_step, t.updates);
            best = best.max(r);
            if r >= THRESHOLD {
                break;
            }
        }
    }
    eprintln!("random policy: {random:.1}");
    assert!(random < 20.0, "a random policy scores {random:.1}");
    assert!(best >= THRESHOLD, "REINFORCE: best deterministic eval {best:.1} < {THRESHOLD} within 200k steps (random: {random:.1}); curve {curve:?}");
    assert!(t.updates >= 1 && t.updates <= t.global_step / 1000, "one update per >= 1000 env steps: {} updates", t.updates);
    std::fs::remove_dir_all(out).unwrap();
}
