//! A checkpoint written by `learner train` on one engine resumes on the
//! other (the CLI's `--resume DIR --engine E` path: `Trainer` with
//! `resume`): for SAC v2, SAC v1 and TAC, in both directions, the resumed
//! run's next updates are the same as those of a resume on the engine that
//! wrote it.
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use maxent_learner::agent::Algo;
use maxent_learner::variables::Variable;
use maxent_learner::candle::Engine;
use maxent_learner::fast::sac_v1::VSacConfig;
use maxent_learner::fast::sac_v2::SacV2Config;
use maxent_learner::tac::TacConfig;
use maxent_learner::train::{TrainConfig, Trainer};

/// Resumed runs go this many env steps (one update each) past the checkpoint.
const MORE: u64 = 20;

fn config(algo: &Algo, engine: Engine, steps: u64, out: &Path, resume: Option<PathBuf>) -> TrainConfig {
    let mut c = TrainConfig::new("InvertedPendulum-v5", algo.clone());
    c.total_steps = steps;
    c.start_steps = 300;
    c.batch_size = 64;
    c.buffer_size = 10_000;
    c.eval_every = 0;
    c.eval_episodes = 1;
    c.log_every = 10_000;
    c.checkpoint_buffer = true;
    c.out_dir = out.to_path_buf();
    c.resume = resume;
    c.compute.engine = engine;
    c.verbose = false;
    c
}

fn run(cfg: TrainConfig) -> Trainer {
    let mut t = Trainer::new(cfg).expect("trainer");
    t.run(&AtomicBool::new(false)).expect("train");
    t
}

fn pi(t: &Trainer) -> Vec<f32> {
    match &t.agent.variables()["pi"] {
        Variable::Tensor(v) => v.clone(),
        Variable::Scalar(_) => unreachable!("pi is a tensor"),
    }
}

#[test]
fn a_checkpoint_of_one_engine_resumes_in_the_other_with_the_same_next_updates() {
    let root = std::env::temp_dir().join(format!("maxent-engines-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let hidden = vec![32, 32];
    let algos = [
        Algo::Sac(SacV2Config { hidden: hidden.clone(), ..SacV2Config::default() }),
        Algo::SacV1(VSacConfig { hidden: hidden.clone(), ..VSacConfig::default() }),
        Algo::Tac(TacConfig { base: VSacConfig { hidden: hidden.clone(), ..TacConfig::default().base }, ..TacConfig::default() }),
    ];
    for algo in &algos {
        for (writer, other) in [(Engine::Fast, Engine::Candle), (Engine::Candle, Engine::Fast)] {
            let what = format!("{} written by {writer:?}, resumed by {other:?}", algo.name());
            let dir = root.join(format!("{}-{writer:?}", algo.name()));
            let first = run(config(algo, writer, 400, &dir.join("ckpt"), None));
            assert_eq!(first.agent.engine(), writer);
            let ckpt = Some(dir.join("ckpt"));
            let same = run(config(algo, writer, 400 + MORE, &dir.join("same"), ckpt.clone()));
            let crossed = run(config(algo, other, 400 + MORE, &dir.join("crossed"), ckpt));
            assert_eq!(crossed.agent.engine(), other, "{what}");
            assert_eq!((crossed.global_step, crossed.updates), (same.global_step, same.updates), "{what}: counters resumed");
            assert_eq!(crossed.updates, first.updates + MORE, "{what}: trained on");
            let (ms, mc) = (same.last_metrics.named(), crossed.last_metrics.named());
            for ((name, s), (_, c)) in ms.iter().zip(mc.iter()) {
                assert!(s.is_finite() && (s - c).abs() <= 1e-3 * (1.0 + s.abs()), "{what}: {name} {c} vs {s}");
            }
            let (ps, pc) = (pi(&same), pi(&crossed));
            let moved = pi(&first).iter().zip(&ps).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            let apart = ps.iter().zip(&pc).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(moved > 1e-3, "{what}: the resumed runs trained (policy moved {moved})");
            assert!(apart < 1e-2 * moved, "{what}: the two resumes' policies differ by {apart} (they moved {moved})");
        }
    }
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn updates_per_step_sets_the_update_to_data_ratio_and_one_is_todays_run() {
    let root = std::env::temp_dir().join(format!("maxent-ups-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let algo = Algo::Sac(SacV2Config { hidden: vec![16, 16], ..SacV2Config::default() });
    let with = |ups: f64, name: &str| {
        let mut c = config(&algo, Engine::Fast, 500, &root.join(name), None);
        c.updates_per_step = ups;
        run(c)
    };
    // 500 steps, learning from step 300 on: 201 steps that update.
    let one = with(1.0, "one");
    assert_eq!(one.updates, 201);
    let again = with(1.0, "again");
    assert_eq!(pi(&one), pi(&again), "the default is deterministic");
    assert_eq!(with(0.25, "quarter").updates, 50, "floor(201 / 4)");
    let two = with(2.0, "two");
    assert_eq!(two.updates, 402);
    assert_ne!(pi(&two), pi(&one), "more updates, another policy");
    assert_eq!(with(1.5, "one-and-a-half").updates, 301, "floor(201 x 1.5)");
    std::fs::remove_dir_all(&root).ok();
}

/// n-step returns (`--n-step 3`) on both engines: a checkpoint with the
/// buffer (its per-row discounts and the windows of the running episode)
/// written by the fast engine resumes on the fast engine as the unbroken
/// run, bit for bit, and on the candle engine, the oracle, with the same
/// next updates, for SAC v2, SAC v1 and TAC; and n = 3 trains another
/// policy than n = 1.
#[test]
fn n_step_targets_are_the_same_on_both_engines_and_survive_a_resume() {
    let root = std::env::temp_dir().join(format!("maxent-nstep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let hidden = vec![32, 32];
    let algos = [
        Algo::Sac(SacV2Config { hidden: hidden.clone(), ..SacV2Config::default() }),
        Algo::SacV1(VSacConfig { hidden: hidden.clone(), ..VSacConfig::default() }),
        Algo::Tac(TacConfig { base: VSacConfig { hidden: hidden.clone(), ..TacConfig::default().base }, ..TacConfig::default() }),
    ];
    for algo in &algos {
        let dir = root.join(algo.name());
        let with_n = |n: usize, engine: Engine, steps: u64, out: &str, resume: Option<PathBuf>| {
            let mut c = config(algo, engine, steps, &dir.join(out), resume);
            c.n_step = n;
            run(c)
        };
        let first = with_n(3, Engine::Fast, 400, "ckpt", None);
        let one = with_n(1, Engine::Fast, 400, "one", None);
        assert_ne!(pi(&first), pi(&one), "{}: 3-step targets train another policy", algo.name());
        let ckpt = Some(dir.join("ckpt"));
        let meta = std::fs::read_to_string(dir.join("ckpt/meta.json")).unwrap();
        assert!(meta.contains("replay.nstep"), "{}: the checkpoint holds the n-step windows", algo.name());
        let same = with_n(3, Engine::Fast, 400 + MORE, "same", ckpt.clone());
        let unbroken = with_n(3, Engine::Fast, 400 + MORE, "unbroken", None);
        assert_eq!(pi(&same), pi(&unbroken), "{}: the resumed 3-step run is the unbroken one", algo.name());
        let crossed = with_n(3, Engine::Candle, 400 + MORE, "crossed", ckpt.clone());
        let (ps, pc) = (pi(&same), pi(&crossed));
        let moved = pi(&first).iter().zip(&ps).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        let apart = ps.iter().zip(&pc).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(moved > 1e-3, "{}: the resumed runs trained (policy moved {moved})", algo.name());
        assert!(apart < 1e-2 * moved, "{}: fast and candle 3-step updates differ by {apart} (they moved {moved})", algo.name());
        let (ms, mc) = (same.last_metrics.named(), crossed.last_metrics.named());
        for ((name, s), (_, c)) in ms.iter().zip(mc.iter()) {
            assert!(s.is_finite() && (s - c).abs() <= 1e-3 * (1.0 + s.abs()), "{}: {name} {c} vs {s}", algo.name());
        }
        // The checkpoint's buffer holds n-step rows: a 1-step resume is refused, with the flag named.
        let mut c = config(algo, Engine::Fast, 400 + MORE, &dir.join("refused"), ckpt);
        c.n_step = 1;
        let e = Trainer::new(c).err().map(|e| format!("{e:#}")).unwrap_or_default();
        assert!(e.contains("--n-step"), "{}: {e}", algo.name());
    }
    std::fs::remove_dir_all(&root).ok();
}

/// Separate learning rates (`--q-lr`, `--policy-lr`, `--alpha-lr`; SAC
/// v1/TAC's V network takes the critics' rate): each reaches its optimiser
/// on both engines. With three different rates the candle engine, resumed
/// from the fast engine's checkpoint, makes the fast engine's next updates;
/// the rates given one by one equal `--lr` when they are all `--lr`'s; and
/// swapping two of them trains another policy.
#[test]
fn separate_learning_rates_reach_their_networks_on_both_engines() {
    let root = std::env::temp_dir().join(format!("maxent-lrs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let hidden = vec![32, 32];
    let v2 = |q: f32, p: f32, a: f32| Algo::Sac(SacV2Config { hidden: hidden.clone(), q_lr: q, policy_lr: p, alpha_lr: a, ..SacV2Config::default() });
    let v1 = |q: f32, p: f32| Algo::SacV1(VSacConfig { hidden: hidden.clone(), q_lr: q, v_lr: q, policy_lr: p, ..VSacConfig::default() });
    let cases = [
        ("sac", v2(1e-3, 3e-4, 2e-3), v2(3e-4, 1e-3, 2e-3), v2(3e-4, 3e-4, 3e-4)),
        ("sac-v1", v1(1e-3, 3e-4), v1(3e-4, 1e-3), v1(3e-4, 3e-4)),
    ];
    for (name, algo, swapped, same_rates) in &cases {
        let dir = root.join(name);
        let first = run(config(algo, Engine::Fast, 400, &dir.join("ckpt"), None));
        let ckpt = Some(dir.join("ckpt"));
        let same = run(config(algo, Engine::Fast, 400 + MORE, &dir.join("same"), ckpt.clone()));
        let crossed = run(config(algo, Engine::Candle, 400 + MORE, &dir.join("crossed"), ckpt));
        let (ps, pc) = (pi(&same), pi(&crossed));
        let moved = pi(&first).iter().zip(&ps).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        let apart = ps.iter().zip(&pc).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(moved > 1e-3 && apart < 1e-2 * moved, "{name}: fast and candle with separate rates: moved {moved}, apart {apart}");
        let (ms, mc) = (same.last_metrics.named(), crossed.last_metrics.named());
        for ((m, s), (_, c)) in ms.iter().zip(mc.iter()) {
            assert!(s.is_finite() && (s - c).abs() <= 1e-3 * (1.0 + s.abs()), "{name}: {m} {c} vs {s}");
        }
        let other = run(config(swapped, Engine::Fast, 400, &dir.join("swapped"), None));
        assert_ne!(pi(&other), pi(&first), "{name}: swapping the critics' and the policy's rates changed nothing");
        // All three at --lr's default: the default run, bit for bit.
        let given = run(config(same_rates, Engine::Fast, 400, &dir.join("given"), None));
        let default = match name {
            &"sac" => Algo::Sac(SacV2Config { hidden: hidden.clone(), ..SacV2Config::default() }),
            _ => Algo::SacV1(VSacConfig { hidden: hidden.clone(), ..VSacConfig::default() }),
        };
        let plain = run(config(&default, Engine::Fast, 400, &dir.join("default"), None));
        assert_eq!(pi(&given), pi(&plain), "{name}: the rates given one by one at 3e-4 are the default run");
    }
    std::fs::remove_dir_all(&root).ok();
}

/// `--normalize-obs`: the statistics grow with the inserted observations,
/// survive a resume (a run resumed from a checkpoint ends with the
/// statistics and policy of the unbroken run, bit for bit), reach the policy
/// file (v2), and the candle engine follows the fast one on normalised
/// minibatches; a checkpoint of one kind does not resume into the other.
#[test]
fn observation_statistics_survive_a_resume_and_both_engines_follow_them() {
    let root = std::env::temp_dir().join(format!("maxent-obsnorm-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let algo = Algo::Sac(SacV2Config { hidden: vec![32, 32], ..SacV2Config::default() });
    let normalised = |engine: Engine, steps: u64, out: &str, resume: Option<PathBuf>| {
        let mut c = config(&algo, engine, steps, &root.join(out), resume);
        c.normalize_obs = Some(5.0);
        run(c)
    };
    let unbroken = normalised(Engine::Fast, 400 + MORE, "unbroken", None);
    let first = normalised(Engine::Fast, 400, "ckpt", None);
    let resumed = normalised(Engine::Fast, 400 + MORE, "resumed", Some(root.join("ckpt")));
    let stats = |t: &Trainer| t.agent.obs_norm().cloned().expect("statistics");
    assert!((stats(&first).count - 400.0).abs() < 1e-3, "one count per inserted transition: {}", stats(&first).count);
    assert_eq!(stats(&resumed), stats(&unbroken), "the statistics went on from the checkpoint's");
    assert_eq!(pi(&resumed), pi(&unbroken), "the resumed run is the unbroken one");
    let raw = run(config(&algo, Engine::Fast, 400, &root.join("raw"), None));
    assert_ne!(pi(&raw), pi(&first), "normalised observations train another policy");
    // The policy file carries the statistics; the actors' policy acts on normalised input.
    let file = std::fs::read(root.join("unbroken/policy.safetensors")).unwrap();
    let net = maxent_proto::policy::PolicyNet::from_safetensors(&file).unwrap();
    assert_eq!(net.cfg.obs_norm, Some(stats(&unbroken).snapshot()));
    // Candle from the same checkpoint: the same next updates (within float error).
    let crossed = normalised(Engine::Candle, 400 + MORE, "crossed", Some(root.join("ckpt")));
    let moved = pi(&first).iter().zip(pi(&resumed)).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    let apart = pi(&resumed).iter().zip(pi(&crossed)).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(moved > 1e-3 && apart < 1e-2 * moved, "fast and candle on normalised batches: moved {moved}, apart {apart}");
    // A raw resume of a normalising checkpoint (and the reverse) is refused, naming the flag.
    for (dir, norm) in [("ckpt", None), ("raw", Some(5.0))] {
        let mut c = config(&algo, Engine::Fast, 400 + MORE, &root.join(format!("refused-{dir}")), Some(root.join(dir)));
        c.normalize_obs = norm;
        let e = Trainer::new(c).err().map(|e| format!("{e:#}")).unwrap_or_default();
        assert!(e.contains("--normalize-obs"), "{e}");
    }
    std::fs::remove_dir_all(&root).ok();
}

/// `learner train --envs K`: a run resumed from a checkpoint taken between
/// two sync ticks (the policy copy saved with it) ends as the unbroken run,
/// bit for bit: every env's state, episode, action RNG and the buffer went
/// on. A resume with another env count is refused.
#[test]
fn a_run_of_three_envs_resumes_exactly() {
    let root = std::env::temp_dir().join(format!("maxent-envs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let algo = Algo::Sac(SacV2Config { hidden: vec![32, 32], ..SacV2Config::default() });
    let three = |steps: u64, out: &str, resume: Option<PathBuf>| {
        let mut c = config(&algo, Engine::Fast, steps, &root.join(out), resume);
        (c.envs, c.sync_ticks) = (3, 2);
        c
    };
    // 399 env steps: tick 133, between two sync ticks; then 60 more.
    let unbroken = run(three(459, "unbroken", None));
    let first = run(three(399, "ckpt", None));
    assert_eq!((first.global_step, unbroken.global_step), (399, 459));
    let meta = std::fs::read_to_string(root.join("ckpt/meta.json")).unwrap();
    assert!(meta.contains("train.policy_copy"), "a checkpoint between sync ticks keeps the policy copy");
    let resumed = run(three(459, "resumed", Some(root.join("ckpt"))));
    assert_eq!(resumed.updates, unbroken.updates);
    assert_eq!(pi(&resumed), pi(&unbroken), "the resumed run of 3 envs is the unbroken one");
    assert_eq!(resumed.replay.len(), unbroken.replay.len());
    let mut one = config(&algo, Engine::Fast, 459, &root.join("refused"), Some(root.join("ckpt")));
    one.envs = 1;
    let e = Trainer::new(one).err().map(|e| format!("{e:#}")).unwrap_or_default();
    assert!(e.contains("--envs 3"), "{e}");
    std::fs::remove_dir_all(&root).ok();
}
