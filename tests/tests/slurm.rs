//! maxent on a real Slurm (issue 29): a one-node cluster started by the
//! test (`tests/slurm/cluster.sh`: munged, slurmctld, slurmd, private to a
//! temporary directory), a grid submitted as a job array with one task
//! cancelled mid-cell (it checkpoints, is requeued and resumes: every cell
//! equals the local runner's, bit for bit), the distributed sbatch script
//! (learner and actors as job steps) learning InvertedPendulum-v5, and
//! Slurm's refusals passed through. Needs root and Debian's slurm-wlm and
//! munge (`scripts/slurm-env.sh`, which `scripts/test.sh` runs).
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use maxent_tests::cluster::{bin_dir, learner_state, learner_status, wait_for};
use maxent_tests::{repo_root, temp_dir};

/// One cluster at a time on this machine (2 cores).
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A running one-node cluster; stopped (every job killed) when dropped.
struct Slurm {
    dir: PathBuf,
}

impl Slurm {
    fn start(dir: &Path) -> Slurm {
        let o = Command::new(repo_root().join("tests/slurm/cluster.sh")).arg("start").arg(dir).output().expect("tests/slurm/cluster.sh");
        assert!(o.status.success(), "the one-node Slurm cluster did not start: {}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        Slurm { dir: dir.to_path_buf() }
    }
    fn conf(&self) -> PathBuf {
        self.dir.join("slurm.conf")
    }
    /// A Slurm client command against this cluster.
    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", self.conf());
        c
    }
    fn run(&self, program: &str, args: &[&str]) -> String {
        let o = self.cmd(program).args(args).output().unwrap_or_else(|e| panic!("{program}: {e}"));
        assert!(o.status.success(), "{program} {args:?}: {}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    }
    /// `learner args...` with this cluster's configuration.
    fn learner(&self, args: &[&str]) -> std::process::Output {
        self.cmd(bin_dir().join("learner").to_str().unwrap()).args(args).output().expect("learner")
    }
    /// The tasks of job `id` still in the queue (`id_task state`).
    fn queued(&self, id: &str) -> Vec<String> {
        self.run("squeue", &["-h", "-r", "-j", id, "-o", "%i %T"]).lines().map(str::to_string).collect()
    }
}

impl Drop for Slurm {
    fn drop(&mut self) {
        let _ = Command::new(repo_root().join("tests/slurm/cluster.sh")).arg("stop").arg(&self.dir).output();
    }
}

const GRID: &str = r#"
name = "slurm-grid"
steps = 20000
seeds = [1, 2]
[common]
hidden = "32,32"
start-steps = 1000
eval-every = 3000
eval-episodes = 3
checkpoint-every = 2500
[[grid]]
env = ["InvertedPendulum-v5"]
algo = ["sac", "tac"]
"#;

/// The columns of a metrics.csv that do not depend on the clock.
fn clockless_metrics(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len()).filter(|&i| !(header[i].contains("time") || header[i].contains("SPS") || header[i].contains("per_s"))).collect();
    std::iter::once(keep.iter().map(|&i| header[i]).collect::<Vec<_>>().join(","))
        .chain(lines.map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&i| v.get(i).copied().unwrap_or("")).collect::<Vec<_>>().join(",")
        }))
        .collect()
}

fn seconds_of(done: &Path) -> f64 {
    std::fs::read_to_string(done).ok().and_then(|t| t.split_whitespace().nth(2).and_then(|s| s.parse().ok())).unwrap_or(f64::NAN)
}

#[test]
fn a_grid_on_slurm_survives_a_cancelled_task_and_equals_the_local_runner() {
    let _g = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = temp_dir("slurm-grid");
    let slurm = Slurm::start(&dir.join("cluster"));
    let grid = dir.join("grid.toml");
    std::fs::write(&grid, GRID).unwrap();
    let g = grid.to_str().unwrap();

    // The local runner, for the reference.
    let local = dir.join("local");
    let t = Instant::now();
    let o = slurm.learner(&["experiment", g, "--out", local.to_str().unwrap(), "--parallel", "2"]);
    assert!(o.status.success(), "local runner: {}", String::from_utf8_lossy(&o.stderr));
    let local_s = t.elapsed().as_secs_f64();

    // Bad input first: Slurm's refusals come through, and nothing is submitted.
    let out = dir.join("slurm");
    let o = slurm.learner(&["experiment", g, "--out", out.to_str().unwrap(), "--slurm", "--partition", "nope"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("sbatch refused") && err.contains("nvalid partition"), "{err}");
    let o = slurm.learner(&["experiment", g, "--out", out.to_str().unwrap(), "--slurm", "--time", "bogus"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("sbatch refused") && err.to_lowercase().contains("time"), "{err}");
    let empty = dir.join("no-slurm");
    std::fs::create_dir_all(&empty).unwrap();
    let o = Command::new(bin_dir().join("learner")).args(["experiment", g, "--out", out.to_str().unwrap(), "--slurm"]).env("PATH", &empty).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("no `sbatch` on the PATH"), "{err}");
    assert!(slurm.run("squeue", &["-h"]).trim().is_empty(), "nothing was submitted");

    // The grid as a job array.
    let t = Instant::now();
    let o = slurm.learner(&["experiment", g, "--out", out.to_str().unwrap(), "--slurm", "--cpus-per-cell", "1"]);
    let said = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "submission: {}{said}", String::from_utf8_lossy(&o.stderr));
    let job = said.split("Slurm job array ").nth(1).and_then(|r| r.split_whitespace().next()).expect("the job id").to_string();
    let cells: Vec<String> = std::fs::read_to_string(std::fs::read_dir(out.join("slurm")).unwrap().flatten().next().unwrap().path().join("cells.txt"))
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    assert_eq!(cells.len(), 4, "2 settings x 2 seeds");

    // Task 0's cell, mid-way (after a checkpoint): signalled the way Slurm warns a task before its time limit.
    let victim = out.join(&cells[0]);
    wait_for("task 0's cell has checkpointed and is not done", Duration::from_secs(300), &dir, || {
        let m: serde_json::Value = serde_json::from_slice(&std::fs::read(victim.join("meta.json")).ok()?).ok()?;
        let at: u64 = m["global_step"].as_str()?.parse().ok()?;
        (at >= 2500 && !victim.join("done").exists()).then_some(())
    });
    // USR1 is the array's --signal before a time limit (scancel itself can linger after the task it signalled was requeued: bounded).
    let mut scancel = slurm.cmd("scancel").args(["--batch", "--signal=USR1", &format!("{job}_0")]).spawn().expect("scancel");
    let _ = wait_for("scancel returned (or 10 s)", Duration::from_secs(15), &dir, || {
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(10) {
            if scancel.try_wait().ok().flatten().is_some() {
                return Some(());
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = scancel.kill();
        let _ = scancel.wait();
        Some(())
    });
    // Requeued: Slurm holds a requeued task for ~2 minutes; the test lets it go at once.
    wait_for("task 0 is requeued", Duration::from_secs(120), &dir, || {
        slurm.queued(&job).iter().any(|l| l.starts_with(&format!("{job}_0 PENDING"))).then_some(())
    });
    let _ = slurm.cmd("scontrol").args(["update", &format!("JobId={job}_0"), "StartTime=now"]).output();
    wait_for("every cell done and the array gone from the queue", Duration::from_secs(600), &dir, || {
        (cells.iter().all(|c| out.join(c).join("done").exists()) && slurm.queued(&job).is_empty()).then_some(())
    });
    let slurm_s = t.elapsed().as_secs_f64();

    // The interrupted cell resumed from its checkpoint, and its task said so.
    let task_logs: String = std::fs::read_dir(out.join("slurm")).unwrap().flatten().flat_map(|d| std::fs::read_dir(d.path()).unwrap().flatten()).filter(|f| f.path().extension().is_some_and(|x| x == "out")).map(|f| std::fs::read_to_string(f.path()).unwrap()).collect();
    assert!(task_logs.contains("requeued Slurm task") && task_logs.contains(&format!("start  {} (resuming from its checkpoint)", cells[0])), "{task_logs}");
    // Every cell equals the local runner's: the learner's state byte for byte, the curves without the clock.
    for c in &cells {
        assert_eq!(learner_state(&out.join(c)), learner_state(&local.join(c)), "{c}: the Slurm cell's final state is the local one's");
        assert_eq!(clockless_metrics(&out.join(c)), clockless_metrics(&local.join(c)), "{c}: metrics");
    }
    assert!(out.join("summary.md").exists() && out.join("curves.png").exists(), "the last task wrote the summary");

    // --status reads it all from the directory.
    let o = slurm.learner(&["experiment", "--status", out.to_str().unwrap()]);
    let status = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && status.contains("4 done, 0 partial, 0 not started") && status.contains(&job), "{status}");
    // Submitted again: every cell is done, nothing goes to Slurm.
    let o = slurm.learner(&["experiment", g, "--out", out.to_str().unwrap(), "--slurm"]);
    assert!(o.status.success() && String::from_utf8_lossy(&o.stdout).contains("every cell is done"), "{}", String::from_utf8_lossy(&o.stdout));

    let per_cell = |root: &Path| cells.iter().map(|c| seconds_of(&root.join(c).join("done"))).collect::<Vec<_>>();
    eprintln!(
        "local runner: {local_s:.1} s for 4 cells 2 at a time, each {:?} s; Slurm: {slurm_s:.1} s from submission to the last cell (a requeue included), the uninterrupted cells {:?} s",
        per_cell(&local),
        &per_cell(&out)[1..]
    );
    drop(slurm);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Submits `deploy/slurm/distributed.sbatch` on one node of all its CPUs
/// (InvertedPendulum-v5 into `out`, its log `dir/<log>`, more settings in
/// `env`); returns the job id.
fn submit_distributed(slurm: &Slurm, dir: &Path, out: &Path, log: &str, env: &[(&str, &str)]) -> String {
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2);
    let o = slurm
        .cmd("sbatch")
        .current_dir(dir)
        .args(["--parsable", "--nodes=1", "--ntasks-per-node=1", &format!("--cpus-per-task={cpus}"), "-o"])
        .arg(dir.join(log))
        .arg(repo_root().join("deploy/slurm/distributed.sbatch"))
        .env("MAXENT_BIN", bin_dir())
        .env("MAXENT_ENV", "InvertedPendulum-v5")
        .env("MAXENT_OUT", out)
        .envs(env.iter().copied())
        .output()
        .expect("sbatch");
    assert!(o.status.success(), "sbatch: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).trim().to_string()
}

#[test]
fn the_distributed_sbatch_script_learns_inverted_pendulum_on_slurm() {
    let _g = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = temp_dir("slurm-distributed");
    let slurm = Slurm::start(&dir.join("cluster"));
    let out = dir.join("run");
    let port = maxent_tests::cluster::free_port().to_string();
    let job = submit_distributed(&slurm, &dir, &out, "job.out", &[
        ("MAXENT_PORT", port.as_str()),
        ("MAXENT_LEARNER_ARGS", "--max-updates 30000 --hidden 64,64 --seed 3 --start-steps 5000 --weight-sync-period 50 --log-every 5"),
    ]);
    wait_for("the job ended", Duration::from_secs(600), &dir, || slurm.queued(&job).is_empty().then_some(()));
    let log = std::fs::read_to_string(dir.join("job.out")).unwrap_or_default();
    let s = learner_status(&out).unwrap_or_else(|| panic!("no learner status; the job said:\n{log}"));
    eprintln!("updates {}, inserted by actor {:?}, best evaluation {:?}", s.updates, s.inserted_by_actor, s.best_eval_return);
    assert_eq!(s.updates, 30_000, "{log}");
    assert!(s.best_eval_return.is_some_and(|r| r >= 950.0), "best evaluation {:?}", s.best_eval_return);
    assert!(s.inserted_by_actor.contains_key("a0") && s.inserted_by_actor.contains_key("a1"), "both actors, each its own job step: {:?}", s.inserted_by_actor);
    assert!(s.rejections.is_empty(), "{:?}", s.rejections);
    assert!(out.join("learner.safetensors").exists() && out.join("tls/actor-a0.pem").exists(), "the job's end checkpointed the learner; its credentials were made for it");
    assert!(log.contains("learner on ") && log.contains("learner done (exit 0)"), "{log}");

    // The same run again (MAXENT_RESUME=1, new certificates under its CA), stopped as Slurm stops a job before
    // its time limit (SIGTERM to the batch shell): the learner checkpoints before it goes, and the job ends cleanly.
    let job2 = submit_distributed(&slurm, &dir, &out, "job2.out", &[
        ("MAXENT_RUN", "resumed"),
        ("MAXENT_RESUME", "1"),
        ("MAXENT_LEARNER_ARGS", "--max-updates 10000000 --hidden 64,64 --seed 3 --start-steps 5000 --weight-sync-period 50 --log-every 1 --checkpoint-every 1000000"),
    ]);
    wait_for("the resumed learner went 3000 updates on", Duration::from_secs(300), &dir, || learner_status(&out).filter(|s| s.resumed_from_updates == 30_000 && s.updates >= 33_000).map(|_| ()));
    slurm.run("scancel", &["--batch", "--signal=TERM", &job2]);
    wait_for("the second job ended", Duration::from_secs(120), &dir, || slurm.queued(&job2).is_empty().then_some(()));
    let log2 = std::fs::read_to_string(dir.join("job2.out")).unwrap_or_default();
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("meta.json")).unwrap()).unwrap();
    let at: u64 = meta["updates"].as_str().and_then(|u| u.parse().ok()).unwrap_or(0);
    assert!(at >= 33_000, "the learner checkpointed on the job's SIGTERM (checkpoint at {at} updates; --checkpoint-every would not have): {log2}");
    assert!(log2.contains("learner done (exit 0)"), "{log2}");
    drop(slurm);
    let _ = std::fs::remove_dir_all(&dir);
}
