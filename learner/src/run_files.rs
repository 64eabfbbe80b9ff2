//! The files `learner train` writes beside its checkpoint, and how a resume
//! reopens them:
//! - `metrics.csv` ([`METRICS_HEADER`]): only what the seed determines, so a
//!   rerun of a run (`learner rerun`) writes it byte for byte again. Two
//!   kinds of rows share it, as in CleanRL's logs: one per finished episode
//!   (`global_step`, `charts/episodic_return`, `charts/episodic_length`,
//!   the rest empty) and one every `--log-every` env steps (the mean of the
//!   last 10 episodes as `charts/episodic_return_mean`, the evaluation, the
//!   losses).
//! - `timing.csv` ([`TIMING_HEADER`]): `charts/SPS`, `charts/updates_per_s`
//!   and `time/wall_s` (wall-clock seconds of the run so far, across resumes).
//! - `provenance.jsonl`: one JSON line per start or resume (time, env step,
//!   build, CPU, resolved engine settings, the flags).
//!
//! On resume both CSV files lose the rows past the checkpoint's env step
//! (written after the last checkpoint by a run that was then killed: the
//! resumed run writes those steps again), and a `metrics.csv` of the older
//! layout ([`METRICS_HEADER_V1`]: timing columns inside, the running mean
//! under `charts/episodic_return`) is split into the two files.
use std::io::Write;
use std::path::Path;

/// `metrics.csv`'s columns.
pub const METRICS_HEADER: &str = "global_step,charts/episodic_return,charts/episodic_length,charts/episodic_return_mean,charts/eval_return,losses/qf1_loss,losses/qf2_loss,losses/qf1_values,losses/qf2_values,losses/vf_loss,losses/actor_loss,losses/alpha,losses/alpha_loss,losses/log_pi,losses/q,charts/prioritized_share";

/// `timing.csv`'s columns.
pub const TIMING_HEADER: &str = "global_step,charts/SPS,charts/updates_per_s,time/wall_s";

/// `metrics.csv` as maxent wrote it before timing moved out (read on resume only).
pub const METRICS_HEADER_V1: &str = "global_step,charts/SPS,charts/updates_per_s,charts/episodic_return,charts/eval_return,losses/qf1_loss,losses/qf2_loss,losses/qf1_values,losses/qf2_values,losses/vf_loss,losses/actor_loss,losses/alpha,losses/alpha_loss,losses/log_pi,losses/q,charts/prioritized_share";

/// Errors reopening a run's files.
#[derive(Debug, thiserror::Error)]
pub enum RunFilesError {
    #[error("i/o on {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path} has columns this learner does not write ({found:?}); resume it with the maxent that wrote it, or start afresh in another --out")]
    UnknownLayout { path: String, found: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RunFilesError + '_ {
    move |source| RunFilesError::Io { path: path.display().to_string(), source }
}

/// A row of `header`'s columns, filled by name; the rest stay empty.
pub struct Row {
    names: Vec<&'static str>,
    cells: Vec<String>,
}

impl Row {
    /// An empty row of `header` at `global_step`.
    pub fn new(header: &'static str, global_step: u64) -> Row {
        let names: Vec<&'static str> = header.split(',').collect();
        let mut cells = vec![String::new(); names.len()];
        cells[0] = global_step.to_string();
        Row { names, cells }
    }

    /// Sets column `name` (a NaN stays empty). Panics on a column the header lacks: a bug, not input.
    pub fn set(&mut self, name: &str, value: f64) -> &mut Row {
        let i = self.names.iter().position(|&n| n == name).unwrap_or_else(|| panic!("no column {name}"));
        self.cells[i] = if value.is_nan() { String::new() } else { format!("{value}") };
        self
    }

    /// Sets column `name` to an f32, written as f32 prints (shortest round-trip digits).
    pub fn set_f32(&mut self, name: &str, value: f32) -> &mut Row {
        let i = self.names.iter().position(|&n| n == name).unwrap_or_else(|| panic!("no column {name}"));
        self.cells[i] = if value.is_nan() { String::new() } else { format!("{value}") };
        self
    }

    /// The CSV line, without the newline.
    pub fn line(&self) -> String {
        self.cells.join(",")
    }
}

/// Opens `dir/name` for appending rows of `header`: a new file (header
/// written) unless `resume_at` is given, in which case an existing file keeps
/// its rows up to that env step. A missing file on resume starts afresh.
pub fn open_csv(dir: &Path, name: &str, header: &str, resume_at: Option<u64>) -> Result<std::fs::File, RunFilesError> {
    let path = dir.join(name);
    if let (Some(step), true) = (resume_at, path.exists()) {
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let found = text.lines().next().unwrap_or("");
        if found != header {
            return Err(RunFilesError::UnknownLayout { path: path.display().to_string(), found: found.into() });
        }
        let kept = rows_up_to(&text, step);
        if kept.len() != text.len() {
            crate::checkpoint::write_atomic(&path, kept.as_bytes()).map_err(|e| RunFilesError::Io { path: path.display().to_string(), source: std::io::Error::other(e.to_string()) })?;
        }
        return std::fs::OpenOptions::new().append(true).open(&path).map_err(io(&path));
    }
    let mut f = std::fs::File::create(&path).map_err(io(&path))?;
    writeln!(f, "{header}").map_err(io(&path))?;
    Ok(f)
}

/// The header and every whole row whose `global_step` is at most `step`.
fn rows_up_to(text: &str, step: u64) -> String {
    let mut out = String::with_capacity(text.len());
    for (i, line) in text.split_inclusive('\n').enumerate() {
        if !line.ends_with('\n') {
            break; // a row cut by a kill
        }
        let keep = i == 0 || line.split(',').next().and_then(|s| s.parse::<u64>().ok()).is_some_and(|s| s <= step);
        if keep {
            out.push_str(line);
        }
    }
    out
}

/// Splits a `metrics.csv` of the v1 layout in `dir` into today's
/// `metrics.csv` and `timing.csv` (no-op for any other file). Returns
/// whether it did.
pub fn migrate_v1(dir: &Path) -> Result<bool, RunFilesError> {
    let path = dir.join("metrics.csv");
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(false) };
    if text.lines().next() != Some(METRICS_HEADER_V1) {
        return Ok(false);
    }
    let mut metrics = format!("{METRICS_HEADER}\n");
    let mut timing = format!("{TIMING_HEADER}\n");
    for line in text.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        if c.len() != 16 {
            continue; // a row cut by a kill
        }
        // v1: step, SPS, updates/s, mean return, eval, 10 losses, share.
        metrics.push_str(&format!("{},,,{},{}\n", c[0], c[3], c[4..].join(",")));
        timing.push_str(&format!("{},{},{},\n", c[0], c[1], c[2]));
    }
    let write = |p: &Path, s: &str| crate::checkpoint::write_atomic(p, s.as_bytes()).map_err(|e| RunFilesError::Io { path: p.display().to_string(), source: std::io::Error::other(e.to_string()) });
    write(&dir.join("timing.csv"), &timing)?;
    write(&path, &metrics)?;
    tracing::info!(dir = %dir.display(), "metrics.csv of the older layout split into metrics.csv and timing.csv");
    Ok(true)
}

/// Appends one JSON line to `dir/provenance.jsonl`.
pub fn append_provenance(dir: &Path, line: &serde_json::Value) -> Result<(), RunFilesError> {
    let path = dir.join("provenance.jsonl");
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&path).map_err(io(&path))?;
    writeln!(f, "{line}").map_err(io(&path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("maxent-run-files-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_resume_keeps_the_rows_up_to_its_checkpoint_and_drops_a_cut_row() {
        let dir = scratch("resume");
        let header = "global_step,x";
        std::fs::write(dir.as_path().join("m.csv"), "global_step,x\n1000,1\n2000,2\n2500,3\n3000,4\n30").unwrap();
        let mut f = open_csv(dir.as_path(), "m.csv", header, Some(2500)).unwrap();
        writeln!(f, "3000,9").unwrap();
        assert_eq!(std::fs::read_to_string(dir.as_path().join("m.csv")).unwrap(), "global_step,x\n1000,1\n2000,2\n2500,3\n3000,9\n");
        let err = open_csv(dir.as_path(), "m.csv", "global_step,y", Some(1)).unwrap_err();
        assert!(err.to_string().contains("columns this learner does not write"), "{err}");
        drop(open_csv(dir.as_path(), "m.csv", header, None).unwrap());
        assert_eq!(std::fs::read_to_string(dir.as_path().join("m.csv")).unwrap(), "global_step,x\n", "a fresh run starts the file afresh");
    }

    #[test]
    fn a_v1_metrics_file_is_split_into_metrics_and_timing() {
        let dir = scratch("v1");
        let row = "1000,50.5,0,12.5,,1,2,3,4,5,6,7,8,9,10,";
        std::fs::write(dir.as_path().join("metrics.csv"), format!("{METRICS_HEADER_V1}\n{row}\n2000,51")).unwrap();
        assert!(migrate_v1(dir.as_path()).unwrap());
        let m = std::fs::read_to_string(dir.as_path().join("metrics.csv")).unwrap();
        assert_eq!(m, format!("{METRICS_HEADER}\n1000,,,12.5,,1,2,3,4,5,6,7,8,9,10,\n"));
        let t = std::fs::read_to_string(dir.as_path().join("timing.csv")).unwrap();
        assert_eq!(t, format!("{TIMING_HEADER}\n1000,50.5,0,\n"));
        assert!(!migrate_v1(dir.as_path()).unwrap(), "today's layout is left alone");
        let mut r = Row::new(METRICS_HEADER, 7);
        r.set("charts/episodic_return", 1.5).set("charts/eval_return", f64::NAN);
        assert_eq!(r.line(), format!("7,1.5{}", ",".repeat(14)));
    }
}
