//! `learner experiment GRID.toml --slurm`: the grid as one Slurm job array.
//!
//! Submission writes `OUT/slurm/<stamp>/` (the resolved grid, `cells.txt`
//! with one unfinished cell per line, `array.sbatch`, the job id) and runs
//! `sbatch --parsable array.sbatch`. Task `i` of the array runs
//! `learner experiment OUT/slurm/<stamp>/grid.toml --cell <line i+1>`:
//! the local runner's code for one cell ([`crate::experiment::run_one`]),
//! the same `learner train` command in the same directory, `done` when it
//! reaches the grid's steps. Slurm's `--signal=B:TERM@S` (S seconds before
//! the time limit, and on preemption) reaches the task: the cell
//! checkpoints with its buffer and stops, and the task asks Slurm to
//! requeue it (`scontrol requeue`); the requeued task resumes the cell
//! from its checkpoint, exactly. Submitting again skips the cells that are
//! done. The last task to finish writes `summary.md` and `curves.png`, as
//! the local runner does.
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::experiment::GridFile;

/// What `--slurm` submits with.
#[derive(Debug, Clone)]
pub struct SlurmOptions {
    /// `--partition` (default: the cluster's default partition).
    pub partition: Option<String>,
    /// `--time` of each task, Slurm's format (e.g. `4:00:00`; default: the partition's).
    pub time: Option<String>,
    /// CPUs of each task (`--cpus-per-task`).
    pub cpus_per_cell: usize,
    /// Seconds before the time limit at which Slurm sends SIGTERM (`--signal=B:TERM@S`).
    pub signal_before_s: u32,
    /// More `sbatch` options, passed as they are (e.g. `--account=X`, `--qos=Y`).
    pub sbatch_args: Vec<String>,
}

/// A submitted array.
#[derive(Debug, Clone)]
pub struct Submitted {
    /// Slurm's job id of the array.
    pub job_id: String,
    /// Cells in the array (the grid's unfinished ones).
    pub cells: usize,
    /// The submission's directory (`OUT/slurm/<stamp>`).
    pub dir: PathBuf,
}

/// The executable `name` on `PATH`, if any.
pub fn on_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).map(|d| d.join(name)).find(|p| {
        use std::os::unix::fs::PermissionsExt;
        p.metadata().is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    })
}

/// `s` as one single-quoted shell word.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// Submits the grid's unfinished cells as one job array; `None` when every
/// cell is done (then the summary is written, as the local runner does).
pub fn submit(grid: &GridFile, learner: &Path, opts: &SlurmOptions) -> anyhow::Result<Option<Submitted>> {
    let sbatch = on_path("sbatch").ok_or_else(|| {
        anyhow::anyhow!("--slurm: no `sbatch` on the PATH (run this on a Slurm login node, or without --slurm to run the grid on this machine)")
    })?;
    anyhow::ensure!(opts.cpus_per_cell >= 1, "--cpus-per-cell must be at least 1");
    let mut grid = grid.clone();
    let out = std::path::absolute(grid.out_dir())?;
    grid.out = Some(out.clone());
    std::fs::create_dir_all(&out)?;
    grid.record(&out)?;
    // An earlier array of this experiment still queued or running would run its cells twice.
    let earlier = job_ids(&out);
    if let Some(q) = queue_states(&earlier).filter(|q| !q.is_empty()) {
        anyhow::bail!(
            "--slurm: jobs of this experiment are still in the queue ({}): wait for them, or scancel them, before submitting again (two tasks would train one cell at once)",
            q.iter().take(8).cloned().collect::<Vec<_>>().join("; ")
        );
    }
    let cells = grid.cells().map_err(|e| anyhow::anyhow!("grid: {e}"))?;
    let todo: Vec<String> = cells.iter().map(|c| c.name()).filter(|n| !out.join(n).join("done").exists()).collect();
    if todo.is_empty() {
        println!("experiment {}: every cell is done in {}", grid.name, out.display());
        crate::experiment::summarize_if_done(&grid)?;
        return Ok(None);
    }
    let stamp = format!("{}-{}", chrono_stamp(), std::process::id());
    let dir = out.join("slurm").join(stamp);
    std::fs::create_dir_all(&dir)?;
    grid.record(&dir)?;
    std::fs::write(dir.join("cells.txt"), todo.join("\n") + "\n")?;
    let learner = std::path::absolute(learner)?;
    let mut s = String::from("#!/bin/sh\n");
    s += &format!("# maxent: grid {} as a Slurm job array (learner experiment --slurm); task i runs cell i+1 of cells.txt.\n", grid.name);
    s += &format!("#SBATCH --job-name=maxent-{}\n", grid.name);
    s += &format!("#SBATCH --array=0-{}\n", todo.len() - 1);
    s += &format!("#SBATCH --output={}/%A_%a.out\n", dir.display());
    s += "#SBATCH --open-mode=append\n";
    s += &format!("#SBATCH --cpus-per-task={}\n", opts.cpus_per_cell);
    s += "#SBATCH --requeue\n";
    s += &format!("#SBATCH --signal=B:USR1@{}\n", opts.signal_before_s);
    if let Some(p) = &opts.partition {
        s += &format!("#SBATCH --partition={p}\n");
    }
    if let Some(t) = &opts.time {
        s += &format!("#SBATCH --time={t}\n");
    }
    s += &format!(
        "cell=$(sed -n \"$((SLURM_ARRAY_TASK_ID + 1))p\" {})\n[ -n \"$cell\" ] || {{ echo \"no cell for task $SLURM_ARRAY_TASK_ID\" >&2; exit 1; }}\n",
        quote(&dir.join("cells.txt").display().to_string())
    );
    s += &format!("exec {} experiment {} --cell \"$cell\"\n", quote(&learner.display().to_string()), quote(&dir.join(crate::experiment::RECORDED_GRID).display().to_string()));
    let script = dir.join("array.sbatch");
    std::fs::write(&script, s)?;
    let o = Command::new(&sbatch).arg("--parsable").args(&opts.sbatch_args).arg(&script).output().map_err(|e| anyhow::anyhow!("{}: {e}", sbatch.display()))?;
    if !o.status.success() {
        let _ = std::fs::remove_dir_all(&dir);
        anyhow::bail!(
            "sbatch refused the grid's job array (its script was {}): {}",
            script.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        );
    }
    let job_id = String::from_utf8_lossy(&o.stdout).trim().split(';').next().unwrap_or_default().to_string();
    anyhow::ensure!(!job_id.is_empty(), "sbatch printed no job id");
    std::fs::write(dir.join("job_id"), format!("{job_id}\n"))?;
    Ok(Some(Submitted { job_id, cells: todo.len(), dir }))
}

/// UTC time as `YYYYmmddTHHMMSSZ` (a directory name without `-` or `:`).
fn chrono_stamp() -> String {
    crate::provenance::utc_now().replace(['-', ':'], "")
}

/// A flag that SIGUSR1 sets (with `shutdown`): Slurm's `--signal=B:USR1@S`
/// before a task's time limit, after which the task requeues itself.
pub fn requeue_signal(shutdown: std::sync::Arc<std::sync::atomic::AtomicBool>) -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::Ordering;
    let requeue = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = requeue.clone();
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
        rt.block_on(async {
            let Ok(mut usr1) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::user_defined1()) else { return };
            if usr1.recv().await.is_some() {
                flag.store(true, Ordering::Relaxed);
                shutdown.store(true, Ordering::Relaxed);
            }
        });
    });
    requeue
}

/// Inside a Slurm array task whose cell was stopped by a signal: asks Slurm
/// to requeue this task (it resumes the cell from its checkpoint). Returns
/// what it did, for the task's log.
pub fn requeue_this_task() -> anyhow::Result<String> {
    let (Ok(job), Ok(task)) = (std::env::var("SLURM_ARRAY_JOB_ID"), std::env::var("SLURM_ARRAY_TASK_ID")) else {
        return Ok("not a Slurm array task: nothing requeued (start the experiment again to resume)".into());
    };
    let id = format!("{job}_{task}");
    let o = Command::new("scontrol").args(["requeue", &id]).output().map_err(|e| anyhow::anyhow!("scontrol requeue {id}: {e}"))?;
    anyhow::ensure!(o.status.success(), "scontrol requeue {id}: {}", String::from_utf8_lossy(&o.stderr).trim());
    Ok(format!("requeued Slurm task {id}: it resumes from the checkpoint"))
}

/// The Slurm job ids of an experiment's submissions (`OUT/slurm/*/job_id`), oldest first.
pub fn job_ids(out: &Path) -> Vec<String> {
    let mut v: Vec<(PathBuf, String)> = std::fs::read_dir(out.join("slurm"))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| Some((e.path(), std::fs::read_to_string(e.path().join("job_id")).ok()?.trim().to_string())))
        .collect();
    v.sort();
    v.into_iter().map(|(_, id)| id).collect()
}

/// `squeue`'s view of those jobs' tasks (`id state`), where `squeue` is on the PATH.
pub fn queue_states(ids: &[String]) -> Option<Vec<String>> {
    if ids.is_empty() {
        return Some(vec![]);
    }
    let squeue = on_path("squeue")?;
    let o = Command::new(squeue).args(["-h", "-r", "-o", "%i %T %M %R", "-j", &ids.join(",")]).output().ok()?;
    Some(String::from_utf8_lossy(&o.stdout).lines().map(str::to_string).collect())
}
