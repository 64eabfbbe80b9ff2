//! Writes that must not stop training: checkpoints, `status.json` and
//! `metrics.csv`. A failed write (a full disk, a read-only remount) is
//! logged, counted and retried with exponential backoff; the training loop
//! goes on. Metrics rows wait in a bounded queue until the disk takes them
//! (the oldest are dropped, and counted, beyond it), and a partly written
//! batch of rows is cut off again so the CSV never holds a torn line.
use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The first retry waits this long; each further failure doubles it.
const BACKOFF_START: Duration = Duration::from_millis(500);
/// The longest wait between retries.
const BACKOFF_MAX: Duration = Duration::from_secs(30);
/// Metrics rows kept while the disk refuses them.
const MAX_PENDING_ROWS: usize = 10_000;

/// Failed writes by what was written (`checkpoint`, `status`, `metrics`, `metrics_dropped_rows`).
#[derive(Debug, Default)]
pub struct IoFailures(Mutex<BTreeMap<&'static str, u64>>);

impl IoFailures {
    pub fn add(&self, what: &'static str, n: u64) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()).entry(what).or_insert(0) += n;
    }
    pub fn snapshot(&self) -> BTreeMap<String, u64> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).iter().map(|(k, v)| (k.to_string(), *v)).collect()
    }
}

/// Backoff state of one kind of write.
#[derive(Debug)]
pub struct Retry {
    what: &'static str,
    backoff: Duration,
    next_try: Option<Instant>,
    failing: bool,
}

impl Retry {
    pub fn new(what: &'static str) -> Retry {
        Retry { what, backoff: BACKOFF_START, next_try: None, failing: false }
    }
    /// Whether a write may be tried now (not inside a backoff wait).
    pub fn due(&self) -> bool {
        self.next_try.is_none_or(|t| Instant::now() >= t)
    }
    /// Whether the last try failed.
    pub fn failing(&self) -> bool {
        self.failing
    }
    /// Records the outcome of a try; returns whether it succeeded.
    pub fn record<E: std::fmt::Display>(&mut self, r: Result<(), E>, failures: &IoFailures) -> bool {
        match r {
            Ok(()) => {
                if self.failing {
                    tracing::info!(what = self.what, "write succeeded again");
                }
                (self.backoff, self.next_try, self.failing) = (BACKOFF_START, None, false);
                true
            }
            Err(e) => {
                failures.add(self.what, 1);
                tracing::error!(what = self.what, error = %e, retry_in_s = self.backoff.as_secs_f64(), "write failed; training goes on");
                self.next_try = Some(Instant::now() + self.backoff);
                self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
                self.failing = true;
                false
            }
        }
    }
}

/// `metrics.csv`, appended row by row through a bounded queue.
#[derive(Debug)]
pub struct MetricsCsv {
    path: PathBuf,
    pending: VecDeque<String>,
    retry: Retry,
}

impl MetricsCsv {
    /// Opens (creates, or truncates when `fresh`) the CSV and queues its header.
    pub fn new(path: &Path, header: &str, fresh: bool) -> MetricsCsv {
        let mut m = MetricsCsv { path: path.to_path_buf(), pending: VecDeque::new(), retry: Retry::new("metrics") };
        if fresh || !path.exists() {
            let _ = std::fs::remove_file(path);
            m.pending.push_back(header.to_string());
        }
        m
    }
    /// Queues a row and tries to write what is queued.
    pub fn push(&mut self, row: String, failures: &IoFailures) {
        if self.pending.len() >= MAX_PENDING_ROWS {
            // Keep the header if it has not reached the disk yet.
            let at = usize::from(self.pending.front().is_some_and(|r| r.starts_with("time_s,")));
            self.pending.remove(at);
            failures.add("metrics_dropped_rows", 1);
        }
        self.pending.push_back(row);
        self.flush(failures);
    }
    /// Writes the queued rows if the backoff allows.
    pub fn flush(&mut self, failures: &IoFailures) {
        if self.pending.is_empty() || !self.retry.due() {
            return;
        }
        let r = append_rows(&self.path, &self.pending);
        if self.retry.record(r, failures) {
            self.pending.clear();
        }
    }
    /// Rows waiting for the disk.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }
}

fn append_rows(path: &Path, rows: &VecDeque<String>) -> std::io::Result<()> {
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
    let before = f.metadata()?.len();
    let mut text = String::new();
    for r in rows {
        text.push_str(r);
        text.push('\n');
    }
    let r = f.write_all(text.as_bytes()).and_then(|_| f.flush());
    if r.is_err() {
        // Cut a torn write back off (no half line in the CSV).
        let _ = f.set_len(before);
    }
    r
}

/// Removes temp files that a killed process left in `dir` (`NAME.tmp.PID`,
/// as [`crate::checkpoint::write_atomic`] names them); returns how many.
pub fn remove_stale_temp_files(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    let mut n = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let stale = name
            .rsplit_once(".tmp.")
            .is_some_and(|(stem, pid)| !stem.is_empty() && !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()));
        if stale && std::fs::remove_file(e.path()).is_ok() {
            tracing::info!(file = %name, "removed a temp file left by an earlier process");
            n += 1;
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retry_backs_off_and_recovers() {
        let f = IoFailures::default();
        let mut r = Retry::new("status");
        assert!(r.due());
        assert!(!r.record(Err("disk full"), &f));
        assert!(!r.due(), "waits before the next try");
        assert!(r.failing());
        assert!(r.record(Ok::<(), &str>(()), &f));
        assert!(r.due() && !r.failing());
        assert_eq!(f.snapshot().get("status"), Some(&1));
    }

    #[test]
    fn stale_temp_files_are_removed_and_nothing_else() {
        let d = std::env::temp_dir().join(format!("maxent-durable-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for n in ["learner.tmp.123", "status.tmp.9", "learner.safetensors", "meta.json", "x.tmp.abc"] {
            std::fs::write(d.join(n), b"x").unwrap();
        }
        assert_eq!(remove_stale_temp_files(&d), 2);
        let mut left: Vec<String> = std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).collect();
        left.sort();
        assert_eq!(left, ["learner.safetensors", "meta.json", "x.tmp.abc"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn metrics_rows_wait_for_the_disk() {
        let d = std::env::temp_dir().join(format!("maxent-durable-csv-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let f = IoFailures::default();
        // The directory does not exist yet: writes fail, rows wait.
        let path = d.join("metrics.csv");
        let mut m = MetricsCsv::new(&path, "time_s,x", true);
        m.push("1,2".into(), &f);
        assert_eq!(m.pending(), 2);
        assert_eq!(f.snapshot().get("metrics"), Some(&1));
        std::fs::create_dir_all(&d).unwrap();
        m.retry.next_try = None; // skip the backoff wait
        m.push("3,4".into(), &f);
        assert_eq!(m.pending(), 0);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "time_s,x\n1,2\n3,4\n");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
