//! TensorBoard event files, read with TensorBoard's own reader
//! (`EventAccumulator`, tests/tensorboard/read_events.py), hold exactly what
//! `metrics.csv` holds: every finite cell of every row under the column's
//! name at step = `global_step`, for `learner train` and the distributed
//! learner; a fresh run replaces old event files, a resumed one adds to them.
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use maxent_tests::cluster::{actor, bin_dir, free_port, learner, learner_status, wait_for};
use maxent_tests::{repo_root, run_python, temp_dir};

type Scalars = BTreeMap<String, Vec<(i64, f32)>>;

fn read_events(dir: &Path) -> Scalars {
    let script = repo_root().join("tests/tensorboard/read_events.py");
    let v: BTreeMap<String, Vec<(i64, f64)>> = serde_json::from_str(run_python(&[script.to_str().unwrap(), dir.to_str().unwrap()]).trim()).unwrap();
    v.into_iter().map(|(k, pts)| (k, pts.into_iter().map(|(s, x)| (s, x as f32)).collect())).collect()
}

/// What metrics.csv (and `learner train`'s timing.csv beside it) say TensorBoard should hold.
fn from_csv(dir: &Path) -> Scalars {
    let mut out = csv_scalars(&std::fs::read_to_string(dir.join("metrics.csv")).unwrap());
    if let Ok(timing) = std::fs::read_to_string(dir.join("timing.csv")) {
        for (tag, points) in csv_scalars(&timing) {
            assert!(out.insert(tag.clone(), points).is_none(), "{tag} is in both metrics.csv and timing.csv");
        }
    }
    out
}

fn csv_scalars(text: &str) -> Scalars {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let step_col = header.iter().position(|c| *c == "global_step").unwrap();
    let mut out = Scalars::new();
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        let step: i64 = cells[step_col].parse().unwrap();
        for (c, v) in header.iter().zip(&cells) {
            if *c == "global_step" || *c == "time_s" {
                continue;
            }
            if let Ok(x) = v.parse::<f32>() {
                if x.is_finite() {
                    out.entry(c.to_string()).or_default().push((step, x));
                }
            }
        }
    }
    out
}

fn event_files(dir: &Path) -> usize {
    std::fs::read_dir(dir).unwrap().flatten().filter(|e| e.file_name().to_string_lossy().starts_with("events.out.tfevents.")).count()
}

fn assert_same(what: &str, dir: &Path) -> Scalars {
    let (tb, csv) = (read_events(dir), from_csv(dir));
    assert!(csv.contains_key("charts/episodic_return") && csv.contains_key("losses/qf1_loss"), "{what}: CleanRL names in metrics.csv: {:?}", csv.keys());
    assert_eq!(tb, csv, "{what}: TensorBoard holds metrics.csv's values");
    let points: usize = tb.values().map(Vec::len).sum();
    eprintln!("{what}: {} tags, {points} points, the same in metrics.csv and the event files", tb.len());
    tb
}

fn train(out: &Path, steps: u64, resume: bool) {
    let mut c = Command::new(bin_dir().join("learner"));
    c.args(["train", "--env", "InvertedPendulum-v5", "--steps", &steps.to_string(), "--start-steps", "1000", "--hidden", "32,32"]);
    c.args(["--log-every", "500", "--eval-every", "1000", "--eval-episodes", "1", "--out"]).arg(out);
    if resume {
        c.arg("--resume").arg(out);
    }
    let o = c.output().expect("learner train");
    assert!(o.status.success(), "learner train: {}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn learner_train_writes_tensorboard_events_with_the_metrics_csv_values() {
    let dir = temp_dir("tb-train");
    let out = dir.join("run");
    train(&out, 3000, false);
    let tb = assert_same("learner train", &out);
    assert_eq!(tb["charts/eval_return"].iter().map(|p| p.0).collect::<Vec<_>>(), vec![1000, 2000, 3000], "the x axis is env steps");
    assert_eq!(event_files(&out), 1);
    // A resumed run adds a file and keeps the old one; TensorBoard reads both.
    train(&out, 4000, true);
    assert_eq!(event_files(&out), 2);
    let tb = assert_same("learner train, resumed", &out);
    assert_eq!(tb["charts/SPS"].last().unwrap().0, 4000);
    assert!(tb["time/wall_s"].windows(2).all(|w| w[1].1 >= w[0].1), "wall-clock adds up across the resume");
    assert!(tb["charts/episodic_length"].iter().all(|p| p.1 >= 1.0), "one point per finished episode");
    // A fresh run in the same directory replaces them (as metrics.csv is replaced).
    train(&out, 2000, false);
    assert_eq!(event_files(&out), 1);
    assert_same("learner train, fresh again", &out);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_distributed_learner_writes_tensorboard_events_with_the_metrics_csv_values() {
    let dir = temp_dir("tb-serve");
    let out = dir.join("learner");
    let port = free_port();
    let run = format!("tb{}", std::process::id());
    let mut l = learner(port, &run, &out, &["--env", "InvertedPendulum-v5", "--start-steps", "500", "--hidden", "32,32"]);
    let _a = actor(port, &run, "tb-actor", &dir, &[]);
    wait_for("updates and a few metrics rows", Duration::from_secs(60), &dir, || {
        let rows = std::fs::read_to_string(out.join("metrics.csv")).map(|t| t.lines().count()).unwrap_or(0);
        learner_status(&out).filter(|s| s.updates > 200 && rows >= 4)
    });
    assert!(l.terminate(Duration::from_secs(10)), "the learner stops on SIGTERM");
    let tb = assert_same("distributed learner", &out);
    assert!(tb["losses/qf1_loss"].iter().any(|p| p.1 != 0.0), "losses were logged");
    std::fs::remove_dir_all(&dir).ok();
}
