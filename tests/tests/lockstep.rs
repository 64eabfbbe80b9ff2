//! `learner --lockstep`: a distributed run of 2 actors x 2 envs ends with
//! the weights, optimiser state, RNGs and replay buffer of `learner train
//! --envs 4` with the same seed, bit for bit, and an actor that joins late
//! changes when ticks go in, never what goes in; with every learning option
//! (n-step returns, observation normalisation, delayed policy updates,
//! separate rates) and a resume too.
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use maxent_tests::cluster::{actor, bin_dir, free_port, learner, learner_state, learner_status, wait_for};

/// The settings both sides share: Hopper, small networks, 401 random env
/// steps (so that 2000 updates end on a tick of 4 envs: env step 2400).
const SHARED: [&str; 12] = ["--env", "Hopper-v5", "--hidden", "64,64", "--batch-size", "64", "--start-steps", "401", "--seed", "3", "--threads", "1"];
const UPDATES: u64 = 2000;
const STEPS: u64 = 2400;

fn train_with_four_envs(out: &Path, extra: &[&str]) {
    let o = Command::new(bin_dir().join("learner"))
        .arg("train")
        .args(SHARED)
        .args(["--envs", "4", "--steps", &STEPS.to_string(), "--eval-every", "0", "--eval-episodes", "1", "--checkpoint-buffer"])
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .expect("learner train");
    assert!(o.status.success(), "learner train --envs 4: {}", String::from_utf8_lossy(&o.stderr));
}

/// A lockstep run of actors a1, a2 (2 envs each) until `UPDATES`; `a2_late`
/// seconds pass before a2 starts. Returns the learner's out dir.
fn lockstep_run(dir: &Path, a2_late: u64) -> std::path::PathBuf {
    lockstep_run_until(dir, a2_late, UPDATES, &["--checkpoint-every", "0"])
}

/// [`lockstep_run`] until `updates`, with more learner flags.
fn lockstep_run_until(dir: &Path, a2_late: u64, updates: u64, extra: &[&str]) -> std::path::PathBuf {
    let port = free_port();
    let out = dir.join("learner");
    let run = format!("lockstep{}", std::process::id());
    let mut args: Vec<&str> = SHARED.to_vec();
    let max = updates.to_string();
    args.extend(["--lockstep", "a1,a2", "--lockstep-envs", "2", "--max-updates", &max, "--checkpoint-buffer"]);
    args.extend(extra);
    let mut l = learner(port, &run, &out, &args);
    let mut a1 = actor(port, &run, "a1", dir, &["--envs", "2"]);
    if a2_late > 0 && !extra.contains(&"--resume") {
        // a1 runs ahead by its flow-control window, then waits: the run waits on a2.
        let st = wait_for("the learner waits for a2", Duration::from_secs(60), dir, || learner_status(&out).filter(|s| s.lockstep.as_ref().is_some_and(|l| l.waiting_on == ["a2"])));
        assert_eq!(st.inserted, 0, "nothing goes in before every actor's tick 0");
        std::thread::sleep(Duration::from_secs(a2_late));
    }
    let mut a2 = actor(port, &run, "a2", dir, &["--envs", "2"]);
    wait_for("the learner stops at --max-updates", Duration::from_secs(240), dir, || (!l.alive()).then_some(()));
    a1.kill();
    a2.kill();
    let st = learner_status(&out).expect("status.json");
    assert_eq!(st.updates, updates);
    assert_eq!(st.lockstep.as_ref().map(|l| l.global_step), Some(updates + 400), "{st:?}");
    assert!(st.rejections.keys().all(|k| !k.starts_with("lockstep/")), "{:?}", st.rejections);
    out
}

#[test]
fn two_actors_of_two_envs_equal_learner_train_with_four_envs_bit_for_bit() {
    let dir = maxent_tests::temp_dir("lockstep");
    let train = dir.join("train");
    train_with_four_envs(&train, &[]);
    let expected = learner_state(&train);
    assert!(expected.0.keys().any(|k| k.starts_with("replay.")) && expected.0.len() > 10, "{:?}", expected.0.keys());
    // The comparison can fail: the policy copied every 2 ticks instead of every tick is another run.
    let other = dir.join("train-sync-2");
    train_with_four_envs(&other, &["--sync-ticks", "2"]);
    let different = learner_state(&other);
    assert_eq!(different.0.keys().collect::<Vec<_>>(), expected.0.keys().collect::<Vec<_>>());
    assert!(different.0.iter().any(|(k, v)| expected.0[k] != *v), "--sync-ticks 2 made no difference");

    let on_time = lockstep_run(&dir.join("on-time"), 0);
    let got = learner_state(&on_time);
    assert_eq!(got.1, expected.1, "scalars, RNGs and the replay position");
    assert_eq!(got.0.keys().collect::<Vec<_>>(), expected.0.keys().collect::<Vec<_>>());
    for (name, bytes) in &expected.0 {
        assert!(got.0[name] == *bytes, "tensor {name} differs from learner train --envs 4's");
    }

    // An actor 3 s late: the same run.
    let late = lockstep_run(&dir.join("late"), 3);
    assert!(learner_state(&late) == expected, "a late actor changed the lockstep run");
}

#[test]
fn an_actor_missing_from_the_schedule_is_told_why() {
    let dir = maxent_tests::temp_dir("lockstep-who");
    let port = free_port();
    let out = dir.join("learner");
    let run = format!("lockstepwho{}", std::process::id());
    let mut args: Vec<&str> = SHARED.to_vec();
    args.extend(["--lockstep", "a1,a2", "--lockstep-envs", "2"]);
    let mut l = learner(port, &run, &out, &args);
    let mut stranger = actor(port, &run, "a3", &dir, &["--envs", "2"]);
    let mut wrong_envs = actor(port, &run, "a1", &dir, &["--envs", "3"]);
    wait_for("both actors exit", Duration::from_secs(60), &dir, || (!stranger.alive() && !wrong_envs.alive()).then_some(()));
    let log = |id: &str| std::fs::read_to_string(dir.join(format!("{id}.log"))).unwrap_or_default();
    assert!(log("a3").contains("is not one of them"), "{}", log("a3"));
    assert!(log("a1").contains("--envs 2"), "{}", log("a1"));
    l.kill();
}

/// A lockstep run stopped after its checkpoint at tick 400 (1200 updates)
/// and resumed from it, with fresh actors that take their envs' state from
/// the learner's checkpoint, ends as the unbroken run and as `learner train
/// --envs 4`, bit for bit.
#[test]
fn a_resumed_lockstep_run_is_the_unbroken_one() {
    let dir = maxent_tests::temp_dir("lockstep-resume");
    let train = dir.join("train");
    train_with_four_envs(&train, &[]);
    // --checkpoint-every 400 updates: every 100 ticks of 4 envs.
    let first = lockstep_run_until(&dir.join("run"), 0, 1200, &["--checkpoint-every", "400"]);
    let meta = std::fs::read_to_string(first.join("meta.json")).unwrap();
    assert!(meta.contains("\"lockstep.tick\": \"400\""), "the checkpoint of tick 400 holds the actors' states: {}", &meta[..meta.len().min(400)]);
    let resume = first.display().to_string();
    let resumed = lockstep_run_until(&dir.join("run"), 0, UPDATES, &["--checkpoint-every", "400", "--resume", &resume]);
    assert!(learner_state(&resumed) == learner_state(&train), "the resumed lockstep run is not learner train --envs 4's");
}

/// The learning options of the distributed learner, all at once: 3-step
/// returns, observation normalisation, delayed policy updates, separate
/// rates for the critics and the temperature.
const OPTIONS: [&str; 9] = ["--n-step", "3", "--normalize-obs", "--policy-frequency", "2", "--q-lr", "1e-3", "--alpha-lr", "1e-3"];

/// A lockstep run with [`OPTIONS`], stopped after its checkpoint at tick
/// 400 (which holds the 4 streams' n-step windows and the observation
/// statistics) and resumed from it, ends as `learner train --envs 4` with
/// the same options, bit for bit: the distributed learner's n-step adder,
/// statistics, delayed updates and rates are `learner train`'s.
#[test]
fn a_resumed_lockstep_run_with_every_learning_option_is_learner_trains() {
    let dir = maxent_tests::temp_dir("lockstep-options");
    let train = dir.join("train");
    train_with_four_envs(&train, &OPTIONS);
    let expected = learner_state(&train);
    assert!(expected.1.contains_key("replay.nstep") && expected.1.contains_key("obs_norm"), "{:?}", expected.1.keys());
    // The comparison can fail: the options make another run.
    let plain = dir.join("plain");
    train_with_four_envs(&plain, &[]);
    let plain = learner_state(&plain);
    assert!(plain.0.iter().any(|(k, v)| expected.0.get(k).is_some_and(|e| e != v)), "the options made no difference");

    let mut first_args = OPTIONS.to_vec();
    first_args.extend(["--checkpoint-every", "400"]);
    let first = lockstep_run_until(&dir.join("run"), 0, 1200, &first_args);
    let meta = std::fs::read_to_string(first.join("meta.json")).unwrap();
    assert!(meta.contains("\"lockstep.tick\": \"400\"") && meta.contains("replay.nstep"), "the checkpoint of tick 400 holds the n-step windows: {}", &meta[..meta.len().min(600)]);
    let resume = first.display().to_string();
    let mut more = first_args.clone();
    more.extend(["--resume", &resume]);
    let resumed = lockstep_run_until(&dir.join("run"), 0, UPDATES, &more);
    let got = learner_state(&resumed);
    assert_eq!(got.1, expected.1, "scalars, RNGs, the replay position, the n-step windows, the statistics");
    for (name, bytes) in &expected.0 {
        assert!(got.0.get(name) == Some(bytes), "tensor {name} differs from learner train --envs 4's");
    }
    assert_eq!(got.0.len(), expected.0.len());
}
