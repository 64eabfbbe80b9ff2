//! A run records what made it (issue 24): meta.json names the commit, the
//! CPU and every resolved flag; `learner rerun DIR` repeats the run from its
//! meta.json alone and writes the same metrics.csv byte for byte; a metrics
//! row per finished episode as CleanRL logs them.
use std::path::Path;
use std::process::Command;

use maxent_tests::cluster::bin_dir;
use maxent_tests::temp_dir;

fn learner(args: &[&str], out: &Path) -> String {
    let o = Command::new(bin_dir().join("learner")).args(args).arg("--out").arg(out).output().expect("learner");
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "learner {args:?}: {text}");
    text
}

fn meta(dir: &Path) -> serde_json::Map<String, serde_json::Value> {
    serde_json::from_slice(&std::fs::read(dir.join("meta.json")).unwrap()).unwrap()
}

#[test]
fn a_rerun_from_meta_json_alone_writes_the_same_metrics_byte_for_byte() {
    let dir = temp_dir("rerun");
    let (a, b) = (dir.join("a"), dir.join("b"));
    // Flags off their defaults, so the rerun must read them from meta.json.
    learner(
        &[
            "train", "--env", "InvertedPendulum-v5", "--steps", "3000", "--start-steps", "500", "--hidden", "32,32", "--seed", "7",
            "--eval-every", "1000", "--eval-episodes", "2", "--log-every", "250", "--q-lr", "1e-3", "--batch-size", "64",
        ],
        &a,
    );
    let m = meta(&a);
    let build: serde_json::Value = serde_json::from_str(m["provenance.build"].as_str().unwrap()).unwrap();
    let commit = build["commit"].as_str().unwrap();
    assert!(commit == "unknown" || commit.len() == 40, "the commit: {build}");
    let cpu: serde_json::Value = serde_json::from_str(m["provenance.cpu"].as_str().unwrap()).unwrap();
    assert!(cpu["model"].as_str().is_some_and(|s| !s.is_empty()) && cpu["features"].is_array(), "the CPU: {cpu}");
    assert!(cpu["id"].as_str().is_some_and(|s| !s.is_empty()), "the CPU's family and model: {cpu}");
    let args: serde_json::Value = serde_json::from_str(m["train.args"].as_str().unwrap()).unwrap();
    assert_eq!(args["data"]["seed"], 7);
    assert_eq!(args["data"]["batch_size"], 64);
    assert_eq!(args["algo"]["q_lr"].as_f64().map(|x| x as f32), Some(1e-3));
    assert_eq!(args["engine"]["denormals"], "flush", "defaults are recorded too");
    assert!(m["wall_s"].as_str().unwrap().parse::<f64>().unwrap() > 0.0);

    let said = learner(&["rerun", a.to_str().unwrap()], &b);
    assert!(said.contains("rerun of"), "{said}");
    let (ma, mb) = (std::fs::read(a.join("metrics.csv")).unwrap(), std::fs::read(b.join("metrics.csv")).unwrap());
    assert!(ma.len() > 1000);
    assert!(ma == mb, "the rerun's metrics.csv differs from the run's");

    // Per-episode rows (CleanRL's charts/episodic_return) and the mean on the log rows.
    let text = String::from_utf8(ma).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (ret, len, mean) = (col("charts/episodic_return"), col("charts/episodic_length"), col("charts/episodic_return_mean"));
    let rows: Vec<Vec<&str>> = text.lines().skip(1).map(|l| l.split(',').collect()).collect();
    let episodes: Vec<&Vec<&str>> = rows.iter().filter(|r| !r[ret].is_empty()).collect();
    assert!(episodes.len() >= 10, "{} episode rows", episodes.len());
    for r in &episodes {
        // InvertedPendulum-v5: reward 1 per step the pole is up, 0 on the step it falls.
        let (g, l): (f64, f64) = (r[ret].parse().unwrap(), r[len].parse().unwrap());
        assert!(g <= l && g >= l - 1.0, "return {g} over {l} steps");
        assert!(r[mean].is_empty());
    }
    assert!(rows.iter().filter(|r| !r[mean].is_empty()).count() >= 10, "log rows carry the running mean");
    assert!(!header.contains(&"charts/SPS"), "timing is in timing.csv, so that metrics.csv is reproducible");
    let timing = std::fs::read_to_string(a.join("timing.csv")).unwrap();
    assert!(timing.starts_with("global_step,charts/SPS,charts/updates_per_s,time/wall_s\n") && timing.lines().count() == 13, "a row per --log-every: {timing}");

    // A shorter rerun is a prefix of the run.
    let c = dir.join("c");
    learner(&["rerun", a.to_str().unwrap(), "--steps", "1000"], &c);
    let short = std::fs::read_to_string(c.join("metrics.csv")).unwrap();
    let upto: String = text.lines().take_while(|l| l.split(',').next().unwrap().parse::<u64>().map_or(true, |s| s <= 1000)).map(|l| format!("{l}\n")).collect();
    assert_eq!(short, upto, "the first 1000 steps of a rerun are the run's");

    // The thread count is a speed choice only: two threads learn the same bits.
    let e = dir.join("e");
    let said = learner(
        &[
            "train", "--env", "InvertedPendulum-v5", "--steps", "3000", "--start-steps", "500", "--hidden", "32,32", "--seed", "7",
            "--eval-every", "1000", "--eval-episodes", "2", "--log-every", "250", "--q-lr", "1e-3", "--batch-size", "64", "--threads", "2",
        ],
        &e,
    );
    assert!(said.contains("threads: 2 (--threads 2)"), "the choice is printed: {said}");
    assert!(std::fs::read(e.join("metrics.csv")).unwrap() == text.as_bytes(), "--threads 2 changed the run");

    // A directory without the record is refused with a reason.
    let o = Command::new(bin_dir().join("learner")).args(["rerun"]).arg(&dir).arg("--out").arg(dir.join("d")).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("meta.json"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_run_stopped_and_resumed_from_its_checkpoint_is_the_uninterrupted_run() {
    let dir = temp_dir("exact-resume");
    let (straight, resumed) = (dir.join("straight"), dir.join("resumed"));
    let common = [
        "train", "--env", "Hopper-v5", "--start-steps", "500", "--hidden", "32,32", "--seed", "3", "--eval-every", "500", "--eval-episodes", "1",
        "--log-every", "250", "--batch-size", "64", "--checkpoint-buffer",
    ];
    let with = |steps: &'static str| [&common[..], &["--steps", steps]].concat();
    learner(&with("2000"), &straight);
    // Stopped at 1000 env steps (on the evaluation and log grid, so the first
    // segment's rows are the straight run's), in the middle of an episode.
    learner(&with("1000"), &resumed);
    let m = meta(&resumed);
    let state: serde_json::Value = serde_json::from_str(m["train.env_state"].as_str().unwrap()).unwrap();
    assert!(state["elapsed_steps"].as_u64().unwrap() > 0, "the checkpoint was taken mid-episode: {}", state["elapsed_steps"]);
    let mut resume = with("2000");
    let r = resumed.to_str().unwrap().to_string();
    resume.extend(["--resume", r.as_str()]);
    learner(&resume, &resumed);
    let (a, b) = (std::fs::read_to_string(straight.join("metrics.csv")).unwrap(), std::fs::read_to_string(resumed.join("metrics.csv")).unwrap());
    assert!(a.lines().count() > 40);
    assert!(a == b, "the resumed run's metrics differ from the uninterrupted run's:\n{}", first_difference(&a, &b));
    let prov = std::fs::read_to_string(resumed.join("provenance.jsonl")).unwrap();
    assert_eq!(prov.lines().count(), 2, "a start and a resume: {prov}");
    assert!(prov.lines().nth(1).unwrap().contains(r#""event":"resume""#));
    std::fs::remove_dir_all(&dir).ok();
}

fn first_difference(a: &str, b: &str) -> String {
    a.lines().zip(b.lines()).enumerate().find(|(_, (x, y))| x != y).map(|(i, (x, y))| format!("line {}: {x}\n    vs: {y}", i + 1)).unwrap_or_else(|| "one is a prefix of the other".into())
}
