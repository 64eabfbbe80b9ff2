//! I/O failures are survived: a learner whose `--out` is a full disk (a
//! tiny tmpfs) keeps training, counts its failed writes, and writes its
//! checkpoint once space returns; a learner killed with SIGKILL in the
//! middle of writing a checkpoint resumes from the previous one.
//!
//! The disk-full test mounts a tmpfs, so it needs root (as CI runs); it
//! fails, never skips, without it.
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use maxent_tests::cluster::{actor, free_port, learner, learner_logged, learner_status, wait_for};
use maxent_tests::temp_dir;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// A tmpfs mounted for the test, unmounted when dropped (also on failure).
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Tmpfs {
        std::fs::create_dir_all(at).unwrap();
        let st = Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"]).arg(at).status().expect("run mount");
        assert!(st.success(), "mounting a tmpfs at {} failed: this test needs root (CI runs as root)", at.display());
        Tmpfs(at.to_path_buf())
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

fn fill(path: &Path, bytes: usize) {
    // Fill until the disk refuses (ENOSPC is the point).
    let chunk = vec![0u8; 64 << 10];
    let mut f = std::fs::File::create(path).unwrap();
    let mut n = 0;
    use std::io::Write;
    while n < bytes && f.write_all(&chunk).is_ok() {
        n += chunk.len();
    }
    let _ = f.sync_all();
}

#[test]
fn a_full_disk_does_not_stop_training_and_writes_resume_when_space_returns() {
    let _g = serial();
    let dir = temp_dir("diskfull");
    let out = dir.join("out");
    let _disk = Tmpfs::mount(&out, "8m");
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    // Leave ~256 KiB: status.json fits, a checkpoint (~3 MB) does not.
    fill(&out.join("filler"), (8 << 20) - (256 << 10));
    let _l = learner_logged(
        &ep,
        "disk",
        &out,
        &dir,
        &["--env", "InvertedPendulum-v5", "--start-steps", "500", "--checkpoint-every", "100", "--weight-sync-period", "20", "--buffer-size", "20000"],
    );
    let _a = actor(port, "disk", "a1", &dir, &[]);
    let s = wait_for("checkpoint writes fail and training goes on", Duration::from_secs(120), &dir, || {
        learner_status(&out).filter(|s| s.io_failures.get("checkpoint").copied().unwrap_or(0) >= 2 && s.updates >= 400)
    });
    assert_eq!(s.checkpoints, 0);
    let leftovers: Vec<String> = std::fs::read_dir(&out).unwrap().flatten().map(|e| e.file_name().to_string_lossy().to_string()).filter(|n| n.contains(".tmp.")).collect();
    assert!(leftovers.is_empty(), "failed writes leave no temp files: {leftovers:?}");
    std::fs::remove_file(out.join("filler")).unwrap();
    let s2 = wait_for("space is back: the checkpoint is written and training went on", Duration::from_secs(120), &dir, || {
        learner_status(&out).filter(|t| t.checkpoints >= 1 && t.updates > s.updates)
    });
    assert!(out.join("learner.safetensors").exists() && out.join("policy.safetensors").exists());
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert!(csv.starts_with("time_s,"), "the metrics header reached the disk");
    assert!(csv.lines().skip(1).all(|l| l.split(',').count() == 22), "no torn metrics line");
    eprintln!("io failures: {:?}, checkpoints {}", s2.io_failures, s2.checkpoints);
}

#[test]
fn a_learner_killed_during_a_checkpoint_write_resumes_from_the_previous_checkpoint() {
    let _g = serial();
    let dir = temp_dir("killckpt");
    let port = free_port();
    // A big checkpoint (the buffer in it) so the write takes a while.
    let args = ["--env", "InvertedPendulum-v5", "--start-steps", "500", "--checkpoint-every", "200", "--checkpoint-buffer", "--weight-sync-period", "20"];
    let mut l = learner(port, "killckpt", &dir, &args);
    let _a = actor(port, "killckpt", "a1", &dir, &[]);
    wait_for("a first checkpoint", Duration::from_secs(120), &dir, || learner_status(&dir).filter(|s| s.checkpoints >= 1));
    let meta = || -> Option<u64> {
        let m: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("meta.json")).ok()?).ok()?;
        m.get("updates")?.as_str()?.parse().ok()
    };
    // Kill it while a checkpoint temp file is being written.
    let t = Instant::now();
    let previous = loop {
        let before = meta();
        let writing = std::fs::read_dir(&dir).unwrap().flatten().any(|e| e.file_name().to_string_lossy().starts_with("learner.tmp."));
        if writing {
            l.kill();
            break before.expect("a previous checkpoint");
        }
        assert!(t.elapsed() < Duration::from_secs(120), "never saw a checkpoint being written");
        std::thread::sleep(Duration::from_micros(500));
    };
    let stale = std::fs::read_dir(&dir).unwrap().flatten().filter(|e| e.file_name().to_string_lossy().contains(".tmp.")).count();
    assert!(stale >= 1, "killed mid-write: a temp file is left");
    let out = dir.display().to_string();
    let mut args2 = args.to_vec();
    args2.extend(["--resume", &out]);
    let _l2 = learner(port, "killckpt", &dir, &args2);
    let s = wait_for("resumed from the previous checkpoint", Duration::from_secs(120), &dir, || {
        learner_status(&dir).filter(|s| s.resumed_from_updates > 0 && s.updates > s.resumed_from_updates)
    });
    // The checkpoint on disk was the previous one, or the one whose rename had already completed.
    assert!(s.resumed_from_updates == previous || s.resumed_from_updates == previous + 200, "resumed from {} (previous {previous})", s.resumed_from_updates);
    let left = std::fs::read_dir(&dir).unwrap().flatten().filter(|e| e.file_name().to_string_lossy().starts_with("learner.tmp.")).count();
    assert_eq!(left, 0, "the stale temp file was removed at start");
}
