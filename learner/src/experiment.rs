//! `learner experiment GRID.toml`: a grid of `learner train` runs (env x
//! algorithm x settings x seeds), N at a time, resumable, and a summary.
//!
//! ```toml
//! name = "ip-sac-vs-tac"          # output under runs/<name> unless `out` is given
//! steps = 20000                   # env steps per cell
//! seeds = [1, 2, 3]
//! parallel = 2                    # cells at once (default: the cores)
//! [common]                        # flags of every cell (learner train's, without the dashes)
//! eval-every = 2500
//! hidden = "64,64"
//! [[grid]]                        # every combination of these is a cell (x seeds)
//! env = ["InvertedPendulum-v5"]
//! algo = ["sac", "tac"]
//! [[grid]]                        # more tables: more cells (e.g. another alpha on another env)
//! env = ["Humanoid-v5"]
//! algo = ["sac-v1"]
//! alpha = [0.5]
//! ```
//!
//! Each cell runs `learner train` in `OUT/env=E,k=v,...,seed=S` (its log in
//! `train.log` there) and is done when that exits successfully (`done`
//! written). Started again, an experiment skips the cells that are done and
//! resumes the others from their checkpoints (written every
//! `checkpoint-every` env steps, default a tenth of the run, with the replay
//! buffer, so a resumed cell continues as if never stopped; a cell stopped by
//! SIGTERM checkpoints on its way out). A cell's process gets SIGTERM if the
//! experiment dies. `learner experiment A.toml B.toml` runs several grids
//! as one queue (A's cells, then B's), `--parallel` at a time across them,
//! so B starts on the cores A's last cells leave free; each grid keeps its
//! output directory and its summary. On a terminal each running cell has a progress bar;
//! otherwise a status line every 30 s says where the running cells are. At the end the experiment writes `OUT/summary.md` (mean,
//! min, max of the final evaluations over seeds) and `OUT/curves.png`.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A grid file.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct GridFile {
    /// The experiment's name (its default output directory is `runs/<name>`).
    pub name: String,
    /// Output directory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub out: Option<PathBuf>,
    /// Env steps per cell.
    pub steps: u64,
    /// Seeds of every setting.
    pub seeds: Vec<u64>,
    /// Cells run at once (default: the cores).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parallel: Option<usize>,
    /// `learner train` flags of every cell (key without dashes = value).
    #[serde(default)]
    pub common: BTreeMap<String, toml::Value>,
    /// Tables of axes; each table's product is a set of cells.
    pub grid: Vec<BTreeMap<String, Vec<toml::Value>>>,
}

/// One cell: its settings (flag -> value, env first) and seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub settings: Vec<(String, String)>,
    pub seed: u64,
}

impl Cell {
    /// The directory name: `env=Hopper-v5,algo=sac,alpha=0.2,seed=1`.
    pub fn name(&self) -> String {
        let mut parts: Vec<String> = self.settings.iter().map(|(k, v)| format!("{k}={v}")).collect();
        parts.push(format!("seed={}", self.seed));
        parts.join(",")
    }
}

fn value_text(v: &toml::Value) -> Result<String, String> {
    match v {
        toml::Value::String(s) => Ok(s.clone()),
        toml::Value::Integer(i) => Ok(i.to_string()),
        toml::Value::Float(f) => Ok(f.to_string()),
        toml::Value::Boolean(b) => Ok(b.to_string()),
        other => Err(format!("{other} is not a string, number or boolean")),
    }
}

/// A flag name a grid may set: lower-case letters, digits and dashes.
fn check_key(k: &str) -> Result<(), String> {
    if k.is_empty() || !k.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-') {
        return Err(format!("{k:?} is not a learner train flag name (lower-case, dashes)"));
    }
    if matches!(k, "out" | "resume" | "seed" | "steps") {
        return Err(format!("--{k} is set by the experiment itself"));
    }
    Ok(())
}

impl GridFile {
    /// Parses a grid file.
    pub fn parse(text: &str) -> Result<GridFile, String> {
        let g: GridFile = toml::from_str(text).map_err(|e| e.to_string())?;
        if g.seeds.is_empty() || g.grid.is_empty() || g.steps == 0 {
            return Err("a grid needs steps > 0, at least one seed and at least one [[grid]] table".into());
        }
        for k in g.common.keys() {
            check_key(k)?;
        }
        for t in &g.grid {
            if !t.contains_key("env") {
                return Err("every [[grid]] table needs an env list".into());
            }
            for (k, vs) in t {
                check_key(k)?;
                if vs.is_empty() {
                    return Err(format!("{k} = [] gives no cells"));
                }
            }
        }
        Ok(g)
    }

    /// Every cell, in file order (seeds innermost).
    pub fn cells(&self) -> Result<Vec<Cell>, String> {
        let mut out = Vec::new();
        for t in &self.grid {
            // env first, then the other axes in name order.
            let mut axes: Vec<(&String, &Vec<toml::Value>)> = t.iter().collect();
            axes.sort_by_key(|(k, _)| (k.as_str() != "env", k.as_str() != "algo", (*k).clone()));
            let mut combos: Vec<Vec<(String, String)>> = vec![vec![]];
            for (k, vs) in axes {
                let mut next = Vec::new();
                for c in &combos {
                    for v in vs {
                        let mut c = c.clone();
                        c.push((k.clone(), value_text(v)?));
                        next.push(c);
                    }
                }
                combos = next;
            }
            for settings in combos {
                for &seed in &self.seeds {
                    out.push(Cell { settings: settings.clone(), seed });
                }
            }
        }
        let mut names: Vec<String> = out.iter().map(Cell::name).collect();
        names.sort();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("the cell {} appears twice", w[0]));
        }
        Ok(out)
    }

    /// The output directory.
    pub fn out_dir(&self) -> PathBuf {
        self.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(&self.name))
    }

    /// `learner train`'s arguments for a cell in `dir`.
    pub fn train_args(&self, cell: &Cell, dir: &Path) -> Result<Vec<String>, String> {
        let mut flags: BTreeMap<String, String> = BTreeMap::new();
        flags.insert("checkpoint-every".into(), (self.steps / 10).max(1).to_string());
        flags.insert("checkpoint-buffer".into(), "true".into());
        for (k, v) in &self.common {
            flags.insert(k.clone(), value_text(v)?);
        }
        for (k, v) in &cell.settings {
            flags.insert(k.clone(), v.clone());
        }
        let mut args = vec!["train".to_string(), "--steps".into(), self.steps.to_string(), "--seed".into(), cell.seed.to_string()];
        args.extend(["--out".into(), dir.display().to_string()]);
        for (k, v) in flags {
            match v.as_str() {
                "true" => args.push(format!("--{k}")),
                "false" => {}
                _ => args.extend([format!("--{k}"), v]),
            }
        }
        if dir.join("learner.safetensors").exists() {
            args.extend(["--resume".into(), dir.display().to_string()]);
        }
        Ok(args)
    }
}

/// How an experiment went.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Summary {
    /// Cells done before this start (skipped).
    pub skipped: usize,
    /// Cells run to the end now.
    pub finished: usize,
    /// Of those, cells that resumed from a checkpoint.
    pub resumed: usize,
    /// Cells whose `learner train` failed (their logs say why).
    pub failed: Vec<String>,
    /// Cells left when a shutdown stopped the experiment.
    pub stopped: usize,
}

struct Running {
    cell: String,
    /// Its grid (an index into the grids being run).
    grid: usize,
    dir: PathBuf,
    child: Child,
    started: Instant,
    /// The cell's bar, on a terminal.
    bar: Option<indicatif::ProgressBar>,
}

/// Where the experiment's lines go: above the cells' bars on a terminal, else stdout.
struct Out(Option<indicatif::MultiProgress>);

impl Out {
    fn line(&self, s: String) {
        match &self.0 {
            Some(m) => {
                let _ = m.println(s);
            }
            None => println!("{s}"),
        }
    }

    fn bar(&self, cell: &str, steps: u64, at: u64) -> Option<indicatif::ProgressBar> {
        let m = self.0.as_ref()?;
        let style = indicatif::ProgressStyle::with_template("{prefix} [{bar:25}] {pos}/{len} env steps, ETA {eta}")
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        let b = m.add(indicatif::ProgressBar::new(steps).with_position(at).with_style(style).with_prefix(cell.to_string()));
        Some(b)
    }
}

/// The env steps a cell has reached (its metrics.csv's last row).
fn reached(dir: &Path) -> u64 {
    std::fs::read_to_string(dir.join("metrics.csv"))
        .ok()
        .and_then(|t| t.lines().last().and_then(|l| l.split(',').next()).and_then(|s| s.parse().ok()))
        .unwrap_or(0)
}

/// Runs the grid with `learner` (the path of this binary) until every cell
/// is done or `shutdown` is set (running cells then get SIGTERM, checkpoint
/// and stop; they resume at the next start).
pub fn run(grid: &GridFile, learner: &Path, shutdown: &AtomicBool) -> anyhow::Result<Summary> {
    run_all(std::slice::from_ref(grid), None, learner, shutdown)
}

/// Runs several grids as one queue: their unfinished cells in the order of
/// the grids, `parallel` at a time (default: the first grid's `parallel`,
/// else the cores), so a grid's last cells run beside the next grid's first
/// instead of leaving cores idle. Each grid keeps its own output directory
/// and gets its summary once all its cells are done. A cell two grids share
/// (the same name in the same output directory) runs once.
pub fn run_all(grids: &[GridFile], parallel: Option<usize>, learner: &Path, shutdown: &AtomicBool) -> anyhow::Result<Summary> {
    anyhow::ensure!(!grids.is_empty(), "no grid to run");
    let parallel = parallel.or(grids[0].parallel).unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).max(1);
    let mut summary = Summary::default();
    let mut queue = std::collections::VecDeque::new();
    let mut seen = std::collections::BTreeSet::new();
    for (g, grid) in grids.iter().enumerate() {
        let out = grid.out_dir();
        std::fs::create_dir_all(&out)?;
        grid.record(&out)?;
        let (mut done, mut to_run, mut shared) = (0, 0, 0);
        for c in grid.cells().map_err(|e| anyhow::anyhow!("grid {}: {e}", grid.name))? {
            if !seen.insert(out.join(c.name())) {
                shared += 1;
                continue;
            }
            if out.join(c.name()).join("done").exists() {
                done += 1;
            } else {
                to_run += 1;
                queue.push_back((g, c));
            }
        }
        summary.skipped += done;
        let shared = if shared > 0 { format!(" ({shared} shared with a grid before it)") } else { String::new() };
        println!("experiment {}: {done} cells done, {to_run} to run{shared}, {parallel} at a time, in {}", grid.name, out.display());
    }
    let mut running: Vec<Running> = Vec::new();
    let mut last_report = Instant::now();
    let out_lines = {
        use std::io::IsTerminal;
        Out(std::io::stdout().is_terminal().then(indicatif::MultiProgress::new))
    };
    loop {
        while running.len() < parallel && !shutdown.load(Ordering::Relaxed) {
            let Some((g, cell)) = queue.pop_front() else { break };
            running.push(start_cell(&grids[g], g, &cell, learner, parallel, &out_lines, &mut summary)?);
        }
        if running.is_empty() {
            break;
        }
        if shutdown.load(Ordering::Relaxed) {
            for r in &running {
                // SAFETY: kill(2) on our own child.
                unsafe { libc::kill(r.child.id() as i32, libc::SIGTERM) };
            }
        }
        reap(&mut running, grids, shutdown, &out_lines, &mut summary)?;
        for r in &running {
            if let Some(b) = &r.bar {
                b.set_position(reached(&r.dir));
            }
        }
        if out_lines.0.is_none() && last_report.elapsed() > Duration::from_secs(30) && !running.is_empty() {
            last_report = Instant::now();
            let now: Vec<String> = running.iter().map(|r| format!("{} at {}/{}", r.cell, reached(&r.dir), grids[r.grid].steps)).collect();
            println!("running: {} | {} queued", now.join(" | "), queue.len());
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    summary.stopped += queue.len();
    let mut summarized = std::collections::BTreeSet::new();
    for grid in grids {
        if summarized.insert((grid.out_dir(), grid.name.clone())) {
            summarize_if_done(grid)?;
        }
    }
    Ok(summary)
}

/// The file in an experiment's output directory that records its grid as
/// resolved (flags such as `--steps` and `--out` applied): what Slurm's
/// tasks run and `--status` reads.
pub const RECORDED_GRID: &str = "grid.toml";

impl GridFile {
    /// Writes the resolved grid to `out/grid.toml`.
    pub fn record(&self, out: &Path) -> anyhow::Result<()> {
        let text = toml::to_string(self).map_err(|e| anyhow::anyhow!("recording the grid: {e}"))?;
        maxent_proto::write_atomic(&out.join(RECORDED_GRID), text.as_bytes())?;
        Ok(())
    }

    /// The grid recorded in an experiment's output directory.
    pub fn recorded(out: &Path) -> anyhow::Result<GridFile> {
        let p = out.join(RECORDED_GRID);
        let text = std::fs::read_to_string(&p).map_err(|e| anyhow::anyhow!("{}: {e} (not the output directory of a `learner experiment`?)", p.display()))?;
        let mut g = GridFile::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
        g.out = Some(out.to_path_buf());
        Ok(g)
    }

    /// The cell named `name`.
    pub fn cell(&self, name: &str) -> anyhow::Result<Cell> {
        let cells = self.cells().map_err(|e| anyhow::anyhow!("grid: {e}"))?;
        cells.into_iter().find(|c| c.name() == name).ok_or_else(|| anyhow::anyhow!("grid {} has no cell {name:?}", self.name))
    }
}

/// How one cell's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellEnd {
    /// It reached the grid's steps (`done` written).
    Done,
    /// A shutdown stopped it after its checkpoint; it resumes at the next start.
    Stopped,
    /// `learner train` failed (its `train.log` says why).
    Failed,
}

/// Runs one cell to its end in the calling process, as the local runner
/// runs each (the same command, the same directory, `done` when it is):
/// what a Slurm array task does. `shutdown` (SIGTERM: Slurm's `--signal`
/// before a time limit or a preemption) makes the cell checkpoint and stop.
pub fn run_one(grid: &GridFile, cell: &Cell, learner: &Path, shutdown: &AtomicBool) -> anyhow::Result<CellEnd> {
    let out = grid.out_dir();
    if out.join(cell.name()).join("done").exists() {
        println!("done   {} (before this start)", cell.name());
        return Ok(CellEnd::Done);
    }
    let out_lines = Out(None);
    let mut summary = Summary::default();
    // `--threads auto` in the cell: the CPUs Slurm gave this task, not the node's.
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let sharing = std::env::var("SLURM_CPUS_PER_TASK").ok().and_then(|c| c.parse::<usize>().ok()).filter(|&c| c >= 1).map_or(1, |c| (cpus / c).max(1));
    let mut running = vec![start_cell(grid, 0, cell, learner, sharing, &out_lines, &mut summary)?];
    let mut signalled = false;
    while !running.is_empty() {
        if shutdown.load(Ordering::Relaxed) && !signalled {
            signalled = true;
            // SAFETY: kill(2) on our own child.
            unsafe { libc::kill(running[0].child.id() as i32, libc::SIGTERM) };
        }
        reap(&mut running, std::slice::from_ref(grid), shutdown, &out_lines, &mut summary)?;
        std::thread::sleep(Duration::from_millis(200));
    }
    Ok(if summary.finished == 1 {
        summarize_if_done(grid)?;
        CellEnd::Done
    } else if summary.stopped == 1 {
        CellEnd::Stopped
    } else {
        CellEnd::Failed
    })
}

/// Writes `summary.md` and `curves.png` once every cell of the grid is done.
pub fn summarize_if_done(grid: &GridFile) -> anyhow::Result<()> {
    let out = grid.out_dir();
    if grid.cells().map_err(|e| anyhow::anyhow!("grid: {e}"))?.iter().all(|c| out.join(c.name()).join("done").exists()) {
        write_summary(grid, &out)?;
    }
    Ok(())
}

/// Where one cell of an experiment stands, from its output directory alone.
#[derive(Debug, Clone, PartialEq)]
pub struct CellStatus {
    pub cell: String,
    /// `done`, `partial` (has a checkpoint or metrics, no `done`) or `not started`.
    pub state: &'static str,
    /// Env steps its metrics reached.
    pub steps: u64,
    /// The env steps of its checkpoint, if it has one.
    pub checkpoint: Option<u64>,
    /// Its last deterministic evaluation return.
    pub eval: Option<f64>,
}

/// Every cell of the experiment in `out` (its recorded grid), in grid order.
pub fn status(out: &Path) -> anyhow::Result<(GridFile, Vec<CellStatus>)> {
    let grid = GridFile::recorded(out)?;
    let mut rows = Vec::new();
    for c in grid.cells().map_err(|e| anyhow::anyhow!("grid: {e}"))? {
        let dir = out.join(c.name());
        let steps = reached(&dir);
        let checkpoint = checkpoint_step(&dir);
        let state = if dir.join("done").exists() {
            "done"
        } else if steps > 0 || checkpoint.is_some() || dir.join("train.log").exists() {
            "partial"
        } else {
            "not started"
        };
        rows.push(CellStatus { cell: c.name(), state, steps, checkpoint, eval: last_eval(&dir) });
    }
    Ok((grid, rows))
}

/// The env steps of a cell's checkpoint (its `meta.json`'s `global_step`), if it has one.
fn checkpoint_step(dir: &Path) -> Option<u64> {
    if !dir.join("learner.safetensors").exists() {
        return None;
    }
    let m: BTreeMap<String, serde_json::Value> = serde_json::from_slice(&std::fs::read(dir.join("meta.json")).ok()?).ok()?;
    m.get("global_step")?.as_str()?.parse().ok()
}

/// The last value of a cell's `charts/eval_return` column.
fn last_eval(dir: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).ok()?;
    let mut lines = text.lines();
    let col = lines.next()?.split(',').position(|h| h == "charts/eval_return")?;
    lines.filter_map(|l| l.split(',').nth(col).and_then(|v| v.parse().ok())).last()
}

/// Starts one cell's `learner train` (resuming from its checkpoint if it has one), logging to its `train.log`.
fn start_cell(grid: &GridFile, g: usize, cell: &Cell, learner: &Path, parallel: usize, out_lines: &Out, summary: &mut Summary) -> anyhow::Result<Running> {
    let dir = grid.out_dir().join(cell.name());
    std::fs::create_dir_all(&dir)?;
    let args = grid.train_args(cell, &dir).map_err(|e| anyhow::anyhow!("grid: {e}"))?;
    let resumed = args.iter().any(|a| a == "--resume");
    summary.resumed += usize::from(resumed);
    let log = std::fs::OpenOptions::new().create(true).append(true).open(dir.join("train.log"))?;
    let mut cmd = Command::new(learner);
    // `--threads auto` in a cell counts the cells sharing the machine.
    cmd.env("MAXENT_CELLS_PER_MACHINE", parallel.to_string());
    cmd.args(&args).stdout(Stdio::from(log.try_clone()?)).stderr(Stdio::from(log)).stdin(Stdio::null());
    // The cell stops (and checkpoints) if the experiment dies.
    // SAFETY: prctl in the forked child before exec, async-signal-safe.
    unsafe {
        use std::os::unix::process::CommandExt;
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    let child = cmd.spawn().map_err(|e| anyhow::anyhow!("starting {}: {e}", learner.display()))?;
    out_lines.line(format!("start  {}{}", cell.name(), if resumed { " (resuming from its checkpoint)" } else { "" }));
    let bar = out_lines.bar(&cell.name(), grid.steps, reached(&dir));
    Ok(Running { cell: cell.name(), grid: g, dir, child, started: Instant::now(), bar })
}

/// Collects the cells that ended: done (reached the grid's steps), paused (shutdown) or failed.
fn reap(running: &mut Vec<Running>, grids: &[GridFile], shutdown: &AtomicBool, out_lines: &Out, summary: &mut Summary) -> anyhow::Result<()> {
    let mut k = 0;
    while k < running.len() {
        let Some(status) = running[k].child.try_wait()? else {
            k += 1;
            continue;
        };
        let r = running.swap_remove(k);
        if let Some(b) = &r.bar {
            b.finish_and_clear();
        }
        let secs = r.started.elapsed().as_secs_f64();
        if status.success() && reached(&r.dir) >= grids[r.grid].steps {
            std::fs::write(r.dir.join("done"), format!("finished in {secs:.0} s\n"))?;
            summary.finished += 1;
            out_lines.line(format!("done   {} ({secs:.0} s)", r.cell));
        } else if shutdown.load(Ordering::Relaxed) {
            summary.stopped += 1;
            out_lines.line(format!("paused {} at {} env steps (resumes at the next start)", r.cell, reached(&r.dir)));
        } else {
            out_lines.line(format!("FAILED {} ({status}; see {})", r.cell, r.dir.join("train.log").display()));
            summary.failed.push(r.cell);
        }
    }
    Ok(())
}

/// When every cell is done: `curves.png` and `summary.md` of the grid's evaluation returns.
fn write_summary(grid: &GridFile, out: &Path) -> anyhow::Result<()> {
    let cfg = crate::plot::PlotConfig {
        dirs: vec![out.to_path_buf()],
        out: out.join("curves.png"),
        metric: "charts/eval_return".into(),
        size: (1200, 800),
        title: Some(format!("{}: deterministic evaluation return, mean and min-max over seeds", grid.name)),
        at: vec![],
        bin: 0,
        every: 0,
        max_step: 0,
        references: vec![],
    };
    match crate::plot::plot(&cfg) {
        Ok(runs) => {
            let md = crate::plot::markdown(&crate::plot::table(&runs, &[]), &cfg.metric);
            maxent_proto::write_atomic(&out.join("summary.md"), md.as_bytes())?;
            print!("{md}");
            println!("wrote {} and {}", out.join("summary.md").display(), cfg.out.display());
        }
        Err(e) => println!("no summary: {e}"),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: &str = r#"
name = "t"
steps = 1000
seeds = [1, 2]
[common]
hidden = "32,32"
checkpoint-buffer = false
[[grid]]
env = ["InvertedPendulum-v5"]
algo = ["sac", "tac"]
[[grid]]
env = ["Hopper-v5"]
alpha = [0.5]
"#;

    #[test]
    fn a_grid_is_the_product_of_each_table_times_the_seeds() {
        let g = GridFile::parse(GRID).unwrap();
        let names: Vec<String> = g.cells().unwrap().iter().map(Cell::name).collect();
        assert_eq!(
            names,
            [
                "env=InvertedPendulum-v5,algo=sac,seed=1",
                "env=InvertedPendulum-v5,algo=sac,seed=2",
                "env=InvertedPendulum-v5,algo=tac,seed=1",
                "env=InvertedPendulum-v5,algo=tac,seed=2",
                "env=Hopper-v5,alpha=0.5,seed=1",
                "env=Hopper-v5,alpha=0.5,seed=2",
            ]
        );
        let cell = &g.cells().unwrap()[4];
        let args = g.train_args(cell, Path::new("/x")).unwrap();
        assert_eq!(
            args.join(" "),
            "train --steps 1000 --seed 1 --out /x --alpha 0.5 --checkpoint-every 100 --env Hopper-v5 --hidden 32,32",
            "common flags, the cell's settings, checkpoints every tenth; a false flag is left out"
        );
    }

    #[test]
    fn bad_grids_are_refused_with_a_reason() {
        for (bad, why) in [
            ("name='t'\nsteps=1\nseeds=[]\n[[grid]]\nenv=['A']", "seed"),
            ("name='t'\nsteps=1\nseeds=[1]\n[[grid]]\nalgo=['sac']", "env"),
            ("name='t'\nsteps=1\nseeds=[1]\n[[grid]]\nenv=['A']\nout=['x']", "set by the experiment"),
            ("name='t'\nsteps=1\nseeds=[1]\n[[grid]]\nenv=['A']\nAlpha=[1]", "flag name"),
            ("name='t'\nsteps=1\nseeds=[1, 1]\n[[grid]]\nenv=['A']", "twice"),
            ("name='t'\nsteps=1\nseeds=[1]\ntypo=3\n[[grid]]\nenv=['A']", "unknown field"),
        ] {
            let err = GridFile::parse(bad).and_then(|g| g.cells().map(|_| ())).unwrap_err();
            assert!(err.contains(why), "{bad:?}: {err}");
        }
    }
}
