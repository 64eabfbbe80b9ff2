//! Properties of the updates that must hold exactly: TAC at q = 1 is SAC v1,
//! terminal masking, and checkpoint/resume.
use maxent_learner::agent::{Agent, Algo};
use maxent_learner::variables::Variable;
use maxent_learner::checkpoint;
use maxent_learner::engine::rng;
use maxent_learner::replay::{Batch, ReplayBuffer};
use maxent_learner::fast::sac_v1::{PolicyQ, VSac, VSacConfig};
use maxent_learner::fast::sac_v2::{SacV2, SacV2Config};
use maxent_learner::tac::{LogQForm, TacConfig};
use rand::Rng;

const OBS: usize = 5;
const ACT: usize = 2;

fn small() -> Vec<usize> {
    vec![32, 32]
}

/// A replay buffer of synthetic transitions (some terminal).
fn buffer(seed: u64) -> ReplayBuffer {
    synthetic_buffer(seed, OBS, ACT, 2_000, 1.0)
}

/// `n` transitions with observations in [-scale, scale], actions and rewards
/// in [-1, 1], 5% terminal.
fn synthetic_buffer(seed: u64, obs: usize, act: usize, n: usize, scale: f32) -> ReplayBuffer {
    let mut r = rng(seed);
    let mut b = ReplayBuffer::new(n, obs, act).unwrap();
    for _ in 0..n {
        let o: Vec<f32> = (0..obs).map(|_| r.random_range(-scale..scale)).collect();
        let next: Vec<f32> = (0..obs).map(|_| r.random_range(-scale..scale)).collect();
        let a: Vec<f32> = (0..act).map(|_| r.random_range(-1.0..1.0)).collect();
        b.push(&o, &a, r.random_range(-1.0..1.0), &next, r.random_bool(0.05)).unwrap();
    }
    b
}

fn run_updates(agent: &mut Agent, replay: &mut ReplayBuffer, batch_rng: &mut maxent_learner::engine::LearnerRng, n: usize) {
    let mut batch = Batch::default();
    for _ in 0..n {
        replay.sample_into(64, batch_rng, &mut batch);
        agent.update(&batch).unwrap();
    }
}

fn assert_bitwise_equal(a: &Agent, b: &Agent, what: &str) {
    let (va, vb) = (a.variables(), b.variables());
    let keys_a: Vec<_> = va.keys().filter(|k| k.as_str() != "q").collect();
    let keys_b: Vec<_> = vb.keys().filter(|k| k.as_str() != "q").collect();
    assert_eq!(keys_a, keys_b, "{what}: different variables");
    for k in keys_a {
        match (&va[k], &vb[k]) {
            (Variable::Tensor(x), Variable::Tensor(y)) => {
                assert!(x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()), "{what}: {k} differs");
            }
            (x, y) => assert_eq!(x, y, "{what}: {k} differs"),
        }
    }
}

#[test]
fn tac_with_q_one_is_sac_v1_bit_for_bit() {
    let mut replay = buffer(1);
    let base = VSacConfig { hidden: small(), policy_q: PolicyQ::Min, ..VSacConfig::default() };
    for form in [LogQForm::Factorised, LogQForm::Joint] {
        let mut sac = Agent::new(&Algo::SacV1(base.clone()), OBS, ACT, 7);
        let tac_cfg = TacConfig { q: 1.0, form, schedule: None, base: base.clone() };
        let mut tac = Agent::new(&Algo::Tac(tac_cfg), OBS, ACT, 7);
        run_updates(&mut sac, &mut replay, &mut rng(3), 100);
        run_updates(&mut tac, &mut replay, &mut rng(3), 100);
        assert_bitwise_equal(&sac, &tac, "TAC(q=1) vs SAC v1");
        // And they did learn something: parameters moved from the initialisation.
        let fresh = Agent::new(&Algo::SacV1(base.clone()), OBS, ACT, 7);
        assert_ne!(fresh.variables()["pi"], sac.variables()["pi"]);
    }
    // q != 1 really is different.
    let mut sac = Agent::new(&Algo::SacV1(base.clone()), OBS, ACT, 7);
    let mut tac = Agent::new(&Algo::Tac(TacConfig { q: 1.5, form: LogQForm::Factorised, schedule: None, base }), OBS, ACT, 7);
    run_updates(&mut sac, &mut replay, &mut rng(3), 10);
    run_updates(&mut tac, &mut replay, &mut rng(3), 10);
    assert_ne!(sac.variables()["pi"], tac.variables()["pi"]);
}

fn masking_batch() -> Batch {
    // Two identical transitions but for the flag: terminated, and truncated (stored as not terminated).
    Batch {
        size: 2,
        obs: vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.1, 0.2, 0.3, 0.4, 0.5],
        actions: vec![0.5, -0.5, 0.5, -0.5],
        rewards: vec![1.5, 1.5],
        next_obs: vec![0.3, -0.2, 0.1, 0.0, 0.9, 0.3, -0.2, 0.1, 0.0, 0.9],
        terminated: vec![1.0, 0.0],
        discount: vec![],
        rows: vec![],
    }
}

#[test]
fn terminated_transitions_do_not_bootstrap_truncated_ones_do() {
    let b = masking_batch();
    let mut v2 = SacV2::new(OBS, ACT, SacV2Config { hidden: small(), ..SacV2Config::default() }, 1);
    let y = v2.next_q_value(&b, 0.2);
    assert_eq!(y[0], 1.5, "a terminated transition's target is its reward");
    assert_ne!(y[1], 1.5, "a truncated transition bootstraps");
    let mut v1 = VSac::new(OBS, ACT, VSacConfig { hidden: small(), ..VSacConfig::default() }, 1);
    let y = v1.next_q_value(&b);
    assert_eq!(y[0], 1.5);
    let vbar = y[1] - 1.5;
    assert!(vbar.abs() > 0.0);
    // With gamma 0 both are the reward: the bootstrap term is what differs.
    let mut v1 = VSac::new(OBS, ACT, VSacConfig { hidden: small(), gamma: 0.0, ..VSacConfig::default() }, 1);
    assert_eq!(v1.next_q_value(&b), vec![1.5, 1.5]);
}

#[test]
fn resume_continues_bit_for_bit() {
    let mut replay = buffer(2);
    let dir = std::env::temp_dir().join(format!("maxent-resume-{}", std::process::id()));
    for algo in [
        Algo::Sac(SacV2Config { hidden: small(), ..SacV2Config::default() }),
        Algo::SacV1(VSacConfig { hidden: small(), ..VSacConfig::default() }),
        Algo::Tac(TacConfig { base: VSacConfig { hidden: small(), ..VSacConfig::default() }, ..TacConfig::default() }),
    ] {
        let mut straight = Agent::new(&algo, OBS, ACT, 5);
        let mut batch_rng = rng(9);
        run_updates(&mut straight, &mut replay, &mut batch_rng, 70);

        let mut first = Agent::new(&algo, OBS, ACT, 5);
        let mut batch_rng2 = rng(9);
        run_updates(&mut first, &mut replay, &mut batch_rng2, 30);
        let mut meta = checkpoint::CheckpointMeta::default();
        meta.entries.insert("rng.replay".into(), checkpoint::rng_state(&batch_rng2));
        checkpoint::save(&dir, &first, Some(&replay), &meta).unwrap();
        drop(first);

        let mut resumed = Agent::new(&algo, OBS, ACT, 999); // different init: everything must come from the file
        let mut replay2 = ReplayBuffer::new(2_000, OBS, ACT).unwrap();
        let meta = checkpoint::load(&dir, None, &mut resumed, Some(&mut replay2)).unwrap();
        assert_eq!(replay2, replay, "the buffer is restored exactly");
        let mut batch_rng3 = checkpoint::rng_from_state(&meta.entries["rng.replay"]).unwrap();
        run_updates(&mut resumed, &mut replay2, &mut batch_rng3, 40);
        assert_bitwise_equal(&straight, &resumed, algo.name());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_bad_checkpoint_is_an_error_and_changes_nothing() {
    let dir = std::env::temp_dir().join(format!("maxent-badckpt-{}", std::process::id()));
    let small_net = Agent::new(&Algo::Sac(SacV2Config { hidden: vec![8], ..SacV2Config::default() }), OBS, ACT, 1);
    checkpoint::save(&dir, &small_net, None, &Default::default()).unwrap();
    let mut other = Agent::new(&Algo::Sac(SacV2Config { hidden: small(), ..SacV2Config::default() }), OBS, ACT, 1);
    let before = other.variables();
    assert!(checkpoint::load(&dir, None, &mut other, None).is_err(), "a checkpoint of other sizes must not load");
    assert_eq!(other.variables(), before);
    std::fs::write(dir.join("learner.safetensors"), b"garbage").unwrap();
    assert!(checkpoint::load(&dir, None, &mut other, None).is_err());
    assert!(checkpoint::load(&dir.join("missing"), None, &mut other, None).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Rewrites `learner.safetensors` in `dir` with `f` applied to its tensors (an attacker's edit: through the safetensors crate, not the project's writer).
fn tamper(dir: &std::path::Path, f: impl Fn(&str, &mut Vec<f32>)) {
    let path = dir.join("learner.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, view) in st.tensors() {
        let mut v: Vec<f32> = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        f(&name, &mut v);
        owned.push((name, view.shape().to_vec(), v.iter().flat_map(|x| x.to_le_bytes()).collect()));
    }
    let views: Vec<(String, safetensors::tensor::TensorView)> =
        owned.iter().map(|(n, sh, b)| (n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, sh.clone(), b).unwrap())).collect();
    std::fs::write(&path, safetensors::serialize(views, meta.metadata().clone()).unwrap()).unwrap();
}

#[test]
fn a_poisoned_checkpoint_is_refused_on_resume_with_a_message() {
    let dir = std::env::temp_dir().join(format!("maxent-poisoned-{}", std::process::id()));
    let algo = Algo::Sac(SacV2Config { hidden: small(), ..SacV2Config::default() });
    let agent = Agent::new(&algo, OBS, ACT, 1);
    let replay = buffer(3);
    for (tensor, value, says) in [
        ("replay.rewards", f32::NAN, "non-finite reward"),
        ("replay.obs", f32::INFINITY, "non-finite obs"),
        ("replay.actions", f32::NEG_INFINITY, "non-finite action"),
        ("replay.terminated", 0.5, "terminated flag"),
    ] {
        checkpoint::save(&dir, &agent, Some(&replay), &Default::default()).unwrap();
        tamper(&dir, |name, v| {
            if name == tensor {
                v[17] = value;
            }
        });
        let mut into = Agent::new(&algo, OBS, ACT, 2);
        let mut buf = ReplayBuffer::new(2_000, OBS, ACT).unwrap();
        let before = (into.variables(), buf.clone());
        let err = checkpoint::load(&dir, None, &mut into, Some(&mut buf)).expect_err(tensor);
        assert!(err.to_string().contains(says), "{tensor}: {err}");
        assert_eq!((into.variables(), buf), before, "{tensor}: nothing loaded");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn exported_policy_runs_the_same_in_candle() {
    use maxent_proto::policy::PolicyNet;
    let mut agent = Agent::new(&Algo::Sac(SacV2Config { hidden: small(), ..SacV2Config::default() }), OBS, ACT, 4);
    run_updates(&mut agent, &mut buffer(4), &mut rng(1), 20);
    let (low, high) = (vec![-2.0f32, -0.5], vec![2.0f32, 1.5]);
    let bytes = checkpoint::policy_to_bytes(&agent, "Test-v0", &low, &high).unwrap();
    let net = PolicyNet::from_safetensors(&bytes).unwrap();
    assert_eq!(net.cfg.hidden, small());
    let mut r = rng(8);
    let obs: Vec<f32> = (0..3 * OBS).map(|_| r.random_range(-2.0..2.0)).collect();
    let (policy, params) = agent.policy().unwrap();
    let ours = policy.mean_action(&params, &obs, 3, &mut Default::default());
    let (unit, scaled) = net.act(&obs, 3, None).unwrap();
    for k in 0..3 * ACT {
        assert!((ours[k] - unit[k]).abs() < 1e-5, "{k}: {} vs {}", ours[k], unit[k]);
        let i = k % ACT;
        let want = low[i] + (unit[k] + 1.0) * 0.5 * (high[i] - low[i]);
        assert!((scaled[k] - want).abs() < 1e-6);
    }
    assert!(PolicyNet::from_safetensors(b"not a policy").is_err());
}

/// The return-prioritised sampler's state (each transition's episode return,
/// the running episode, the counters) goes through a checkpoint and the
/// resumed buffer draws the same minibatches; a checkpoint of a uniform
/// run resumes into a prioritised buffer with the returns unknown.
#[test]
fn return_prioritized_replay_resumes_from_a_checkpoint_exactly() {
    use maxent_learner::replay::{ReturnPriority, Sampler};
    let sampler = Sampler::ReturnPrioritized(ReturnPriority { threshold: 0.9, recent: 2 });
    let fresh = || ReplayBuffer::new(500, OBS, ACT).unwrap().with_sampler(sampler);
    let mut r = rng(4);
    let mut replay = fresh();
    let mut ret = 0.0;
    for k in 0..700 {
        let o: Vec<f32> = (0..OBS).map(|_| r.random_range(-1.0..1.0)).collect();
        let a: Vec<f32> = (0..ACT).map(|_| r.random_range(-1.0..1.0)).collect();
        let rew: f32 = r.random_range(-1.0..1.0);
        replay.push(&o, &a, rew, &o, false).unwrap();
        ret += rew as f64;
        if k % 37 == 36 {
            replay.end_episode(ret);
            ret = 0.0;
        }
    }
    let mut batch = Batch::default();
    let mut batch_rng = rng(6);
    for _ in 0..20 {
        replay.sample_into(32, &mut batch_rng, &mut batch);
    }
    assert!(replay.prioritized_share().unwrap() > 0.0, "threshold 0.9 ranks some minibatches");
    let dir = std::env::temp_dir().join(format!("maxent-resume-rp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let agent = Agent::new(&Algo::Sac(SacV2Config { hidden: small(), ..SacV2Config::default() }), OBS, ACT, 1);
    checkpoint::save(&dir, &agent, Some(&replay), &checkpoint::CheckpointMeta::default()).unwrap();
    let mut resumed = fresh();
    let mut agent2 = agent.clone();
    checkpoint::load(&dir, None, &mut agent2, Some(&mut resumed)).unwrap();
    assert_eq!(resumed, replay, "returns, running episode and counters restored");
    let (mut a, mut b) = (Batch::default(), Batch::default());
    let mut rng_b = batch_rng.clone();
    for _ in 0..50 {
        replay.sample_into(32, &mut batch_rng, &mut a);
        resumed.sample_into(32, &mut rng_b, &mut b);
        assert_eq!(a, b);
    }
    // A uniform run's checkpoint into a prioritised buffer: nothing is a
    // candidate until an episode ends after the resume.
    let uniform = buffer(3);
    checkpoint::save(&dir, &agent, Some(&uniform), &checkpoint::CheckpointMeta::default()).unwrap();
    let mut into = ReplayBuffer::new(2_000, OBS, ACT).unwrap().with_sampler(sampler);
    checkpoint::load(&dir, None, &mut agent2, Some(&mut into)).unwrap();
    assert!(into.return_state().unwrap().1.open.is_empty(), "no running episode");
    assert!(into.return_state().unwrap().0.iter().all(|x| x.is_nan()));
    std::fs::remove_dir_all(dir).unwrap();
}

/// `||x - y||_2` over every tensor variable of two agents.
fn distance(a: &Agent, b: &Agent) -> f64 {
    let (va, vb) = (a.variables(), b.variables());
    let mut d = 0.0f64;
    for (k, x) in &va {
        if let (Variable::Tensor(x), Some(Variable::Tensor(y))) = (x, vb.get(k)) {
            d += x.iter().zip(y).map(|(p, q)| ((p - q) as f64).powi(2)).sum::<f64>();
        }
    }
    d.sqrt()
}

/// The whole update's oracle for each fast matmul path, at Hopper sizes
/// (obs 11, act 3, 256 x 256, batch 256), 20 updates from the same variables
/// on the same minibatches, for SAC v2 and TAC:
/// - fp32 with the twin critics on two threads is fp32 on one, bit for bit
///   (the same arithmetic in the same order);
/// - AMX and AVX-512 BF16 (each where the CPU has it) against the software
///   emulation of the same numerics (bf16 operands, fp32 accumulation): they
///   differ in accumulation order only; the distance between them is bounded
///   by 2% of the distance the updates moved the variables (measured AMX on
///   an AMX Xeon: 0.005% for SAC v2, 0.3% for TAC);
/// - bf16 against fp32: printed (the size of the bf16 effect: measured 0.9%
///   for SAC v2, 6% for TAC), and bounded
///   by 50% of the travel, so that a path that ignored the rounding, or
///   broke the update, fails.
#[test]
fn every_fast_matmul_path_gives_the_reference_update() {
    use maxent_learner::nn::bf16::{amx_available, avx512_bf16_available, Matmul};
    use maxent_learner::candle::{DeviceSpec, Engine};
    use maxent_learner::nn::Threads;
    const HOPPER_OBS: usize = 11;
    const HOPPER_ACT: usize = 3;
    // The bf16 hardware paths this CPU runs (each is checked where the CPU has it).
    let mut hardware = Vec::new();
    for (label, matmul, available) in [("AMX", Matmul::Amx, amx_available()), ("AVX-512 BF16", Matmul::Avx512Bf16, avx512_bf16_available())] {
        match available {
            Ok(()) => hardware.push((label, matmul)),
            Err(e) => eprintln!("{e}: the {label} path is checked where the CPU has it"),
        }
    }
    let tac = TacConfig { q: 1.5, ..TacConfig::default() };
    for algo in [Algo::Sac(SacV2Config::default()), Algo::Tac(tac)] {
        let mut replay = synthetic_buffer(7, HOPPER_OBS, HOPPER_ACT, 4_000, 2.0);
        let start = Agent::with_engine(Engine::Fast, DeviceSpec::Cpu, &algo, HOPPER_OBS, HOPPER_ACT, 3).unwrap();
        let mut run = |matmul: Matmul, threads: Threads| {
            let mut agent = start.clone();
            agent.set_matmul(matmul);
            agent.set_threads(threads);
            let mut batch_rng = rng(11);
            let mut batch = Batch::default();
            for _ in 0..20 {
                replay.sample_into(256, &mut batch_rng, &mut batch);
                agent.update(&batch).unwrap();
            }
            agent
        };
        let name = algo.name();
        let f32_one = run(Matmul::F32, Threads::One);
        assert_bitwise_equal(&f32_one, &run(Matmul::F32, Threads::TwinCritics), &format!("{name}: fp32 on 1 vs 2 threads"));
        let emulated = run(Matmul::Bf16Emulated, Threads::One);
        let travel = distance(&f32_one, &start);
        assert!(travel > 0.0, "{name}: the updates moved nothing");
        let bf16_effect = distance(&emulated, &f32_one) / travel;
        eprintln!("{name}: |bf16 - fp32| = {:.4} of the travel", bf16_effect);
        assert!(bf16_effect > 0.0 && bf16_effect < 0.5, "{name}: bf16 vs fp32 {bf16_effect}");
        for &(label, matmul) in &hardware {
            let hw_run = run(matmul, Threads::One);
            let d = distance(&hw_run, &emulated) / distance(&emulated, &start);
            eprintln!("{name}: |{label} - emulated| = {d:.5} of the travel");
            assert!(d < 0.02, "{name}: {label} vs emulated bf16: {d} of the travel");
            assert_bitwise_equal(&hw_run, &run(matmul, Threads::TwinCritics), &format!("{name}: {label} on 1 vs 2 threads"));
        }
    }
}
