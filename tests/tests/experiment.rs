//! `learner experiment experiments/ci-tiny.toml` (InvertedPendulum, SAC v2
//! and TAC, two seeds each): killed with SIGKILL mid-way, its running cells
//! stop with a checkpoint (they get SIGTERM when the experiment dies);
//! started again, it skips the finished cells (their files untouched),
//! resumes the interrupted ones from their checkpoints, finishes, and
//! writes a summary table and a figure that decodes.
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use maxent_tests::cluster::bin_dir;
use maxent_tests::{repo_root, temp_dir};

fn cells(out: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(out).map(|r| r.flatten().map(|e| e.path()).filter(|p| p.is_dir()).collect()).unwrap_or_default();
    v.sort();
    v
}

fn experiment(out: &Path) -> Command {
    let mut c = Command::new(bin_dir().join("learner"));
    c.arg("experiment").arg(repo_root().join("experiments/ci-tiny.toml")).arg("--out").arg(out);
    c
}

#[test]
fn a_grid_runs_survives_a_kill_and_resumes_without_redoing_finished_cells() {
    let dir = temp_dir("experiment");
    let out = dir.join("grid");
    let log = std::fs::File::create(dir.join("first.log")).unwrap();
    let mut first = experiment(&out).stdout(Stdio::from(log.try_clone().unwrap())).stderr(Stdio::from(log)).spawn().unwrap();
    // Kill it once one cell is done and another has checkpointed but is not done.
    let t = Instant::now();
    loop {
        let cs = cells(&out);
        let done = cs.iter().filter(|c| c.join("done").exists()).count();
        let midway = cs.iter().filter(|c| !c.join("done").exists() && c.join("learner.safetensors").exists()).count();
        if done >= 1 && midway >= 1 {
            break;
        }
        assert!(first.try_wait().unwrap().is_none(), "the experiment ended before it could be killed: {}", std::fs::read_to_string(dir.join("first.log")).unwrap());
        assert!(t.elapsed() < Duration::from_secs(120), "no cell finished in 120 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    first.kill().unwrap();
    first.wait().unwrap();
    // Its cells stop too (SIGTERM from the kernel when their parent died), checkpointing.
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(20) {
        let alive = Command::new("pgrep").args(["-f", out.to_str().unwrap()]).output().unwrap();
        if alive.stdout.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let orphans = Command::new("pgrep").args(["-f", out.to_str().unwrap()]).output().unwrap();
    assert!(orphans.stdout.is_empty(), "cells outlived their experiment: {}", String::from_utf8_lossy(&orphans.stdout));
    let finished: Vec<(PathBuf, Vec<u8>)> =
        cells(&out).into_iter().filter(|c| c.join("done").exists()).map(|c| (c.clone(), std::fs::read(c.join("metrics.csv")).unwrap())).collect();
    let interrupted: Vec<PathBuf> = cells(&out).into_iter().filter(|c| !c.join("done").exists() && c.join("learner.safetensors").exists()).collect();
    eprintln!("killed with {} cells done, {} interrupted with a checkpoint", finished.len(), interrupted.len());
    assert!(!interrupted.is_empty());

    let second = experiment(&out).output().unwrap();
    let text = String::from_utf8_lossy(&second.stdout).into_owned();
    eprintln!("{text}");
    assert!(second.status.success(), "{text}\n{}", String::from_utf8_lossy(&second.stderr));
    assert!(text.contains(&format!("{} cells done", finished.len())), "the finished cells are skipped:\n{text}");
    for (c, csv) in &finished {
        assert_eq!(&std::fs::read(c.join("metrics.csv")).unwrap(), csv, "{} was not run again", c.display());
    }
    for c in &interrupted {
        let log = std::fs::read_to_string(c.join("train.log")).unwrap();
        assert!(log.contains("resumed"), "{} resumed from its checkpoint:\n{log}", c.display());
    }
    let all = cells(&out);
    assert_eq!(all.len(), 4);
    for c in &all {
        assert!(c.join("done").exists(), "{} done", c.display());
        let csv = std::fs::read_to_string(c.join("metrics.csv")).unwrap();
        assert!(csv.lines().last().unwrap().starts_with("8000,"), "{} reached 8000 env steps", c.display());
    }
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    for s in ["| InvertedPendulum-v5 | algo=sac | 8000 |", "| InvertedPendulum-v5 | algo=tac | 8000 |"] {
        assert!(summary.contains(s), "{s} in the summary:\n{summary}");
    }
    assert!(summary.lines().filter(|l| l.ends_with("| 2 |")).count() == 2, "two seeds per setting:\n{summary}");
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(out.join("curves.png")).unwrap()));
    let info = decoder.read_info().unwrap().info().clone();
    assert_eq!((info.width, info.height), (1200, 800));
    std::fs::remove_dir_all(&dir).ok();
}

/// A grid file of one InvertedPendulum cell (`algo`, seed 1) writing into `out`.
fn one_cell_grid(dir: &Path, name: &str, algo: &str, out: &Path) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    let text = format!(
        "name = \"{name}\"\nout = \"{}\"\nsteps = 3000\nseeds = [1]\nparallel = 1\n[common]\nstart-steps = 500\neval-every = 1000\neval-episodes = 2\nhidden = \"32,32\"\n[[grid]]\nenv = [\"InvertedPendulum-v5\"]\nalgo = [\"{algo}\"]\n",
        out.display()
    );
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn several_grids_run_as_one_queue_each_in_its_own_directory() {
    let dir = temp_dir("experiment-queue");
    let (out_a, out_b) = (dir.join("a"), dir.join("b"));
    let a = one_cell_grid(&dir, "a", "sac", &out_a);
    let b = one_cell_grid(&dir, "b", "tac", &out_b);
    // Grid a twice: its cell is the same cell (same name, same directory) and runs once.
    let o = Command::new(bin_dir().join("learner")).arg("experiment").args([&a, &b, &a]).args(["--parallel", "2"]).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    let at = |line: &str| text.lines().position(|l| l.starts_with(line)).unwrap_or_else(|| panic!("no line {line:?} in:\n{text}"));
    // Both grids' cells at once: b's starts before a's is done, though each file says `parallel = 1`.
    assert!(at("start  env=InvertedPendulum-v5,algo=tac,seed=1") < at("done   env=InvertedPendulum-v5,algo=sac,seed=1"), "{text}");
    assert_eq!(text.lines().filter(|l| l.starts_with("start ")).count(), 2, "two cells ran, the shared one once:\n{text}");
    assert!(text.contains("experiment a: 0 cells done, 0 to run (1 shared with a grid before it)"), "{text}");
    for (out, algo) in [(&out_a, "sac"), (&out_b, "tac")] {
        let cell = out.join(format!("env=InvertedPendulum-v5,algo={algo},seed=1"));
        assert!(cell.join("done").exists(), "{} done:\n{text}", cell.display());
        let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
        assert!(summary.contains(&format!("| InvertedPendulum-v5 | algo={algo} | 3000 |")), "{}:\n{summary}", out.display());
        assert_eq!(cells(out).len(), 1, "{}: only its own grid's cell", out.display());
    }
    // Started again: nothing to run.
    let again = Command::new(bin_dir().join("learner")).arg("experiment").args([&a, &b]).output().unwrap();
    let again_text = String::from_utf8_lossy(&again.stdout);
    assert!(again.status.success() && again_text.contains("2 done before, 0 finished now"), "{again_text}");
    // One output directory cannot hold two grids' cells.
    for flag in [&["--out", "x"][..], &["--cell", "c"], &["--slurm"]] {
        let o = Command::new(bin_dir().join("learner")).arg("experiment").args([&a, &b]).args(flag).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(&format!("{} takes one grid file (2 given)", flag[0])), "{flag:?}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
