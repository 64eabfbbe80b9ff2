//! Behaviour of the environments that parity with gymnasium does not cover:
//! bad input, time limits, instability, shared models and threads.
use maxent_env::{Env, EnvError, TaskKind, VecEnv, ModelSource};
use maxent_proto::{EnvSpec, ENV_SPECS};

#[test]
fn every_env_matches_the_spec_table_and_its_model() {
    for id in ENV_SPECS {
        let mut env = Env::make(id).unwrap();
        let spec = EnvSpec::lookup(id).unwrap();
        assert_eq!(env.spec(), &spec);
        let obs = env.reset(Some(0));
        assert_eq!(obs.len(), spec.obs_dim, "{id}");
        // The action bounds are the model's actuator ctrlrange, as float32 (gymnasium's Box).
        let range = env.sim().model().actuator_ctrlrange();
        assert_eq!(range.len(), spec.act_dim, "{id}");
        for (i, r) in range.iter().enumerate() {
            assert_eq!(r[0] as f32, spec.act_low[i], "{id}");
            assert_eq!(r[1] as f32, spec.act_high[i], "{id}");
        }
        assert_eq!(TaskKind::from_id(id).unwrap().id(), id);
    }
}

#[test]
fn unknown_env_is_an_error_listing_known_ids() {
    let msg = Env::make("Hopper-v3").err().expect("unknown id must fail").to_string();
    assert!(msg.contains("Hopper-v3") && msg.contains("Hopper-v5") && msg.contains("HumanoidStandup-v5"), "{msg}");
}

#[test]
fn bad_actions_are_errors_and_change_nothing() {
    let mut env = Env::make("Hopper-v5").unwrap();
    env.reset(Some(1));
    let before = env.obs();
    assert!(matches!(env.step(&[0.0, 0.0]), Err(EnvError::ActionLength { expected: 3, got: 2, .. })));
    assert!(matches!(env.step(&[0.0, f32::NAN, 0.0]), Err(EnvError::ActionNotFinite { index: 1, .. })));
    assert!(matches!(env.step(&[f32::INFINITY, 0.0, 0.0]), Err(EnvError::ActionNotFinite { index: 0, .. })));
    assert_eq!(env.obs(), before, "a rejected action must not move the simulation");
    assert_eq!(env.elapsed_steps(), 0);
    env.step(&[0.0, 0.0, 0.0]).unwrap();
}

#[test]
fn step_before_reset_is_an_error() {
    let mut env = Env::make("Swimmer-v5").unwrap();
    assert!(matches!(env.step(&[0.0, 0.0]), Err(EnvError::NeedsReset)));
}

#[test]
fn time_limit_truncates_without_terminating() {
    let mut env = Env::make("Reacher-v5").unwrap();
    env.reset(Some(3));
    let mut n = 0;
    loop {
        let s = env.step(&[0.1, -0.1]).unwrap();
        n += 1;
        if s.terminated || s.truncated {
            assert!(s.truncated && !s.terminated && !s.unstable);
            break;
        }
    }
    assert_eq!(n, 50);
    assert!(matches!(env.step(&[0.0, 0.0]), Err(EnvError::NeedsReset)));
}

#[test]
fn same_seed_same_episode_other_seed_other_state() {
    let run = |seed| {
        let mut env = Env::make("Ant-v5").unwrap();
        let mut v = env.reset(Some(seed));
        for _ in 0..20 {
            env.step(&[0.3; 8]).unwrap();
            v.extend(env.obs());
        }
        v
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7), run(8));
}

#[test]
fn unstable_simulation_ends_the_episode_with_a_flag() {
    let mut env = Env::make("Hopper-v5").unwrap();
    env.reset(Some(0));
    let qpos = env.sim().qpos().to_vec();
    // A velocity beyond MuJoCo's limit (1e10) makes it warn (BADQVEL) and reset the data.
    let qvel = vec![1e12; env.sim().nv()];
    env.reset_to_state(&qpos, &qvel).unwrap();
    let s = env.step(&[0.0; 3]).unwrap();
    assert!(s.unstable && s.truncated, "{s:?}");
    assert_eq!(env.unstable_episodes(), 1);
    assert!(matches!(env.step(&[0.0; 3]), Err(EnvError::NeedsReset)));
    // A normal episode afterwards is not flagged.
    env.reset(Some(0));
    assert!(!env.step(&[0.0; 3]).unwrap().unstable);
}

#[test]
fn mujoco_writes_no_log_file() {
    // The warning of the test above goes through `log`/`tracing`, never to MUJOCO_LOG.TXT.
    let dir = std::env::temp_dir().join(format!("maxent-log-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::env::set_current_dir(&dir).unwrap();
    let mut env = Env::make("Hopper-v5").unwrap();
    env.reset(Some(0));
    let qpos = env.sim().qpos().to_vec();
    env.reset_to_state(&qpos, &vec![1e12; 6]).unwrap();
    assert!(env.step(&[0.0; 3]).unwrap().unstable);
    assert!(!dir.join("MUJOCO_LOG.TXT").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn user_xml_is_accepted_and_a_missing_one_is_a_clear_error() {
    let dir = std::env::temp_dir().join(format!("maxent-xml-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let xml = maxent_env::GYM_ASSETS.iter().find(|(n, _)| *n == "hopper.xml").unwrap().1;
    // Weaker gravity: same task, different physics.
    let p = dir.join("moon_hopper.xml");
    std::fs::write(&p, xml.replace("<option ", "<option gravity=\"0 0 -5\" ")).unwrap();
    let opts = |m| maxent_env::EnvOptions { id: "Hopper-v5".into(), model: m };
    let mut a = Env::make_with(&opts(ModelSource::File(p.clone()))).unwrap();
    let mut b = Env::make("Hopper-v5").unwrap();
    a.reset(Some(0));
    b.reset(Some(0));
    for _ in 0..5 {
        a.step(&[0.5; 3]).unwrap();
        b.step(&[0.5; 3]).unwrap();
    }
    assert_ne!(a.obs(), b.obs());
    let err = Env::make_with(&opts(ModelSource::File(dir.join("nope.xml")))).err().unwrap().to_string();
    assert!(err.contains("nope.xml"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn vec_env_on_threads_equals_one_thread_and_single_envs() {
    let n = 5;
    let act = |t: usize, i: usize| -> Vec<f32> { (0..3).map(|k| (((t * 7 + i * 3 + k) % 11) as f32 / 5.5) - 1.0).collect() };
    let mut one = VecEnv::new("Hopper-v5", &ModelSource::Gymnasium, n, 1, 10).unwrap();
    let mut two = VecEnv::new("Hopper-v5", &ModelSource::Gymnasium, n, 2, 10).unwrap();
    let mut singles: Vec<Env> = (0..n).map(|_| Env::make("Hopper-v5").unwrap()).collect();
    let mut single_obs: Vec<Vec<f64>> = singles.iter_mut().enumerate().map(|(i, e)| e.reset(Some(10 + i as u64))).collect();
    assert_eq!(one.obs(), two.obs());
    let mut episodes = 0;
    for t in 0..200 {
        let actions: Vec<f32> = (0..n).flat_map(|i| act(t, i)).collect();
        let a = one.step(&actions).unwrap();
        let b = two.step(&actions).unwrap();
        assert_eq!(a.obs, b.obs);
        assert_eq!(a.next_obs, b.next_obs);
        assert_eq!(a.steps, b.steps);
        assert_eq!(a.episodes, b.episodes);
        episodes += a.episodes.len();
        for (i, e) in singles.iter_mut().enumerate() {
            let s = e.step(&act(t, i)).unwrap();
            assert_eq!(&a.next_obs[i * 11..(i + 1) * 11], e.obs().as_slice());
            assert_eq!(a.steps[i], s);
            single_obs[i] = if s.terminated || s.truncated { e.reset(None) } else { e.obs() };
            assert_eq!(&a.obs[i * 11..(i + 1) * 11], single_obs[i].as_slice());
        }
    }
    assert!(episodes > 0, "the test should cross episode boundaries");
    assert!(matches!(one.step(&[0.0; 3]), Err(EnvError::ActionLength { .. })));
    let mut bad = vec![0.0f32; n * 3];
    bad[4] = f32::NAN;
    assert!(matches!(two.step(&bad), Err(EnvError::ActionNotFinite { .. })));
}

/// Steps `env` with a fixed pseudo-random action sequence (resetting at episode ends); returns
/// every observation and reward as bits.
fn roll(env: &mut Env, steps: usize, salt: u64) -> Vec<u64> {
    let ad = env.spec().act_dim;
    let mut out = Vec::new();
    for t in 0..steps {
        // A cheap deterministic "random" action in [-1, 1].
        let a: Vec<f32> = (0..ad).map(|i| (((t as u64 * 7919 + i as u64 * 104_729 + salt) % 2001) as f32 / 1000.0) - 1.0).collect();
        let low = &env.spec().act_low.clone();
        let high = &env.spec().act_high.clone();
        let a: Vec<f32> = a.iter().zip(low.iter().zip(high)).map(|(x, (l, h))| l + (x + 1.0) * 0.5 * (h - l)).collect();
        let s = env.step(&a).unwrap();
        out.push(s.reward.to_bits());
        out.extend(env.obs().iter().map(|x| x.to_bits()));
        if s.terminated || s.truncated {
            env.reset(None);
            out.extend(env.obs().iter().map(|x| x.to_bits()));
        }
    }
    out
}

#[test]
fn a_restored_env_takes_the_saved_envs_next_steps_bit_for_bit() {
    for id in ENV_SPECS {
        let mut env = Env::make(id).unwrap();
        env.reset(Some(3));
        roll(&mut env, 40, 1);
        // Mid-episode, and (for envs that fall) across the resets of the rollout after it.
        let state = env.state();
        let json = serde_json::to_string(&state).unwrap();
        let expected = roll(&mut env, 60, 2);
        let mut other = Env::make(id).unwrap();
        other.reset(Some(99));
        other.restore(&serde_json::from_str(&json).unwrap()).unwrap();
        assert_eq!(roll(&mut other, 60, 2), expected, "{id}: the restored env diverged");
        // At an episode's start too.
        env.reset(Some(5));
        let fresh = env.state();
        assert!(fresh.before_last_step.is_none());
        let expected = roll(&mut env, 20, 3);
        other.restore(&fresh).unwrap();
        assert_eq!(roll(&mut other, 20, 3), expected, "{id}: restored at an episode's start");
    }
    // A state that does not fit is refused with a reason.
    let mut hopper = Env::make("Hopper-v5").unwrap();
    hopper.reset(Some(0));
    let mut s = hopper.state();
    let err = Env::make("Walker2d-v5").unwrap().restore(&s).unwrap_err().to_string();
    assert!(err.contains("taken from Hopper-v5"), "{err}");
    s.physics.pop();
    assert!(hopper.restore(&s).unwrap_err().to_string().contains("physics values"));
    let mut s = hopper.state();
    s.physics[1] = f64::NAN.to_bits();
    assert!(hopper.restore(&s).unwrap_err().to_string().contains("not finite"));
    let mut s = hopper.state();
    s.rng_seed = "zz".into();
    assert!(hopper.restore(&s).unwrap_err().to_string().contains("RNG seed"));
}
