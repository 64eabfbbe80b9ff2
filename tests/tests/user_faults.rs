//! Faults a new user hits first: a waiting actor (or learner) that ignores
//! Ctrl-C / SIGTERM, and a resume into the wrong env, algorithm or network.
//!
//! - Every wait ends promptly on SIGTERM and on SIGINT: an actor with no
//!   learner to reach, an actor paused by the learner's rate limiter, and a
//!   learner with no actors each exit within [`STOP_WITHIN`] with status 0
//!   (a clean stop, as documented in the README), leaving no process behind.
//! - `learner train --resume` and the distributed learner's `--resume` into
//!   another `--env`, `--algo` or `--hidden` exit non-zero with a message
//!   naming both sides, before anything is written, and leave the checkpoint
//!   byte for byte as it was.
use std::path::Path;
use std::process::{Command, ExitStatus};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use maxent_tests::cluster::{actor, actor_status, bin_dir, free_port, learner, learner_status, wait_for, Proc};
use maxent_tests::temp_dir;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// How soon a signalled process must be gone (the bound).
const STOP_WITHIN: Duration = Duration::from_secs(2);

/// Pids of the processes whose parent is `pid` (from /proc).
fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(p) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else { continue };
        // "pid (comm) state ppid ...": comm may hold spaces, so split after the last ')'.
        let ppid = stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().nth(1)?.parse::<u32>().ok());
        if ppid == Some(pid) {
            out.push(p);
        }
    }
    out
}

/// Processes whose command line mentions `needle` (a test's unique run name).
fn processes_mentioning(needle: &str) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(p) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
        if let Ok(cmd) = std::fs::read(format!("/proc/{p}/cmdline")) {
            if String::from_utf8_lossy(&cmd).contains(needle) {
                out.push(p);
            }
        }
    }
    out
}

/// Sends `sig` and returns how long the process took to exit and its status;
/// panics (with its log) if it is still running after [`STOP_WITHIN`].
fn stop(p: &mut Proc, sig: i32, what: &str, log: &Path) -> (Duration, ExitStatus) {
    assert!(p.alive(), "{what}: died before the signal:\n{}", std::fs::read_to_string(log).unwrap_or_default());
    assert_eq!(children_of(p.child.id()), Vec::<u32>::new(), "{what}: has child processes");
    p.signal(sig);
    let t = Instant::now();
    loop {
        if let Ok(Some(st)) = p.child.try_wait() {
            return (t.elapsed(), st);
        }
        if t.elapsed() > STOP_WITHIN {
            let log = std::fs::read_to_string(log).unwrap_or_default();
            p.kill();
            panic!("{what}: still running {:?} after signal {sig}; log:\n{log}", STOP_WITHIN);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn assert_clean_exit(what: &str, sig: i32, (took, st): (Duration, ExitStatus), run: &str) {
    eprintln!("{what}: signal {sig} -> exited in {:.0} ms with {st}", took.as_secs_f64() * 1e3);
    assert!(st.success(), "{what}: signal {sig} gave {st}, expected a clean exit (0)");
    let left = processes_mentioning(run);
    assert!(left.is_empty(), "{what}: processes of run {run} left behind: {left:?}");
}

#[test]
fn an_actor_waiting_for_a_learner_that_is_not_there_stops_on_sigterm_and_sigint() {
    let _g = serial();
    let dir = temp_dir("stop-waiting");
    // Nobody listens on this port: the actor waits for its learner.
    let port = free_port();
    for sig in [libc::SIGTERM, libc::SIGINT] {
        let run = format!("nobody{sig}x{}", std::process::id());
        let id = format!("waiter{sig}");
        let mut a = actor(port, &run, &id, &dir, &[]);
        let log = dir.join(format!("{id}.log"));
        // Well into the wait (past zenoh's first connect attempts).
        std::thread::sleep(Duration::from_secs(3));
        let r = stop(&mut a, sig, "waiting actor", &log);
        assert_clean_exit("waiting actor", sig, r, &run);
        let text = std::fs::read_to_string(&log).unwrap();
        let waits = text.matches("waiting for the learner").count();
        // Said once, then backed off (not twice a second: that was 6 lines in 3 s).
        assert!((1..=2).contains(&waits), "the waiting message was logged {waits} times in 3 s:\n{text}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_actor_whose_learner_is_gone_stops_on_sigterm_and_sigint() {
    let _g = serial();
    let dir = temp_dir("stop-gone");
    for sig in [libc::SIGTERM, libc::SIGINT] {
        let port = free_port();
        let run = format!("gone{sig}x{}", std::process::id());
        let out = dir.join(format!("learner{sig}"));
        let mut l = learner(port, &run, &out, &["--env", "InvertedPendulum-v5", "--hidden", "32,32"]);
        let id = format!("orphan{sig}");
        // Relinking 2 s after the learner's last word: by the signal it waits on a new session.
        let mut a = actor(port, &run, &id, &dir, &["--relink-after-s", "2"]);
        wait_for("the actor sends", Duration::from_secs(60), &dir, || actor_status(&dir, &id).filter(|s| s.batches_sent > 0));
        l.kill();
        wait_for("the actor sees the learner gone", Duration::from_secs(30), &dir, || actor_status(&dir, &id).filter(|s| !s.learner_alive));
        std::thread::sleep(Duration::from_secs(4));
        let log = std::fs::read_to_string(dir.join(format!("{id}.log"))).unwrap();
        assert!(log.contains("opening a new one"), "the actor relinked before the signal:\n{log}");
        let r = stop(&mut a, sig, "actor without its learner", &dir.join(format!("{id}.log")));
        assert_clean_exit("actor without its learner", sig, r, &run);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_actor_paused_by_the_rate_limiter_and_an_idle_learner_stop_on_sigterm_and_sigint() {
    let _g = serial();
    let dir = temp_dir("stop-paused");
    for sig in [libc::SIGTERM, libc::SIGINT] {
        let port = free_port();
        let run = format!("paused{sig}x{}", std::process::id());
        let out = dir.join(format!("learner{sig}"));
        // 200 updates per inserted transition: the actor is paused almost all the time.
        let mut l = learner(
            port,
            &run,
            &out,
            &["--env", "InvertedPendulum-v5", "--start-steps", "100", "--updates-per-insert", "200", "--error-buffer", "10", "--hidden", "32,32"],
        );
        let id = format!("paused{sig}");
        let mut a = actor(port, &run, &id, &dir, &[]);
        wait_for("the learner pauses its actors", Duration::from_secs(60), &dir, || learner_status(&out).filter(|s| s.paused));
        wait_for("the actor is paused", Duration::from_secs(30), &dir, || actor_status(&dir, &id).filter(|s| s.learner_alive));
        let r = stop(&mut a, sig, "paused actor", &dir.join(format!("{id}.log")));
        eprintln!("paused actor: signal {sig} -> exited in {:.0} ms with {}", r.0.as_secs_f64() * 1e3, r.1);
        assert!(r.1.success(), "paused actor: signal {sig} gave {}", r.1);
        // The learner, now without actors, waits for data: it stops too (and checkpoints).
        let logs = std::fs::read_dir(&out).unwrap().flatten().map(|e| e.path()).find(|p| p.extension().is_some_and(|x| x == "log")).unwrap();
        let r = stop(&mut l, sig, "idle learner", &logs);
        assert_clean_exit("idle learner", sig, r, &run);
        assert!(out.join("learner.safetensors").exists(), "the learner checkpoints on its way out");
    }
    std::fs::remove_dir_all(&dir).ok();
}

fn learner_cmd(args: &[&str]) -> std::process::Output {
    Command::new(bin_dir().join("learner")).args(args).env("RUST_LOG", "info,zenoh=warn").output().expect("start learner")
}

fn tree_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> =
        std::fs::read_dir(dir).unwrap().flatten().map(|e| (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap())).collect();
    v.sort();
    v
}

/// Runs `args` (a resume of `ckpt`) and checks it is refused with a message
/// naming `found` and `asked`, and the `--out` flag, leaving `ckpt` as it was.
fn assert_refused(args: &[&str], ckpt: &Path, found: &str, asked: &str, advice: &str) {
    let before = tree_bytes(ckpt);
    let o = learner_cmd(args);
    let err = String::from_utf8_lossy(&o.stderr);
    eprintln!("learner {args:?}:\n  {}", err.lines().last().unwrap_or(""));
    assert!(!o.status.success(), "learner {args:?} resumed a mismatched checkpoint:\n{err}");
    for s in [found, asked, advice, "--out"] {
        assert!(err.contains(s), "the error for {args:?} does not name {s:?}:\n{err}");
    }
    assert!(!err.contains("values, the learner has"), "the internal size message leaked:\n{err}");
    assert_eq!(tree_bytes(ckpt), before, "the checkpoint changed");
}

#[test]
fn resuming_into_another_env_algorithm_or_network_is_refused_with_both_sides_named() {
    let _g = serial();
    let dir = temp_dir("resume-mismatch");
    let ckpt = dir.join("ip");
    let ck = ckpt.to_str().unwrap();
    let o = learner_cmd(&["train", "--env", "InvertedPendulum-v5", "--steps", "300", "--start-steps", "200", "--hidden", "32,32", "--eval-every", "0", "--out", ck]);
    assert!(o.status.success(), "learner train failed:\n{}", String::from_utf8_lossy(&o.stderr));
    let out2 = dir.join("out2");
    let o2 = out2.to_str().unwrap();
    let base = ["train", "--steps", "400", "--start-steps", "200", "--resume", ck, "--out", o2];
    let with = |extra: &[&'static str]| -> Vec<&str> { base.iter().copied().chain(extra.iter().copied()).collect() };
    let ip = ["--env", "InvertedPendulum-v5"];
    let found = "InvertedPendulum-v5 with --algo sac --hidden 32,32";
    assert_refused(&with(&["--env", "Hopper-v5", "--hidden", "32,32"]), &ckpt, found, "Hopper-v5 with --algo sac --hidden 32,32", "--env InvertedPendulum-v5");
    assert_refused(&with(&[ip[0], ip[1], "--algo", "sac-v1", "--hidden", "32,32"]), &ckpt, found, "--algo sac-v1", "resume it with --algo sac");
    assert_refused(&with(&[ip[0], ip[1], "--hidden", "64,64"]), &ckpt, found, "--hidden 64,64", "resume it with --hidden 32,32");
    assert!(!out2.join("learner.safetensors").exists(), "a refused resume wrote a checkpoint");
    // The matching resume still works.
    let o = learner_cmd(&with(&[ip[0], ip[1], "--hidden", "32,32"]));
    assert!(o.status.success(), "the matching resume failed:\n{}", String::from_utf8_lossy(&o.stderr));

    // The distributed learner: a checkpoint it wrote itself (on SIGTERM), resumed into Hopper.
    let served = dir.join("served");
    let port = free_port();
    let run = format!("mismatch{}", std::process::id());
    let mut l = learner(port, &run, &served, &["--env", "InvertedPendulum-v5", "--hidden", "32,32"]);
    wait_for("the learner is up", Duration::from_secs(30), &dir, || learner_status(&served));
    assert!(l.terminate(Duration::from_secs(10)), "the learner did not stop on SIGTERM");
    assert!(served.join("learner.safetensors").exists());
    let sv = served.to_str().unwrap();
    let ep = format!("tcp/127.0.0.1:{port}");
    assert_refused(
        &["--listen", &ep, "--run", &run, "--env", "Hopper-v5", "--hidden", "32,32", "--resume", sv, "--out", o2],
        &served,
        found,
        "Hopper-v5 with --algo sac --hidden 32,32",
        "--env InvertedPendulum-v5",
    );
    std::fs::remove_dir_all(&dir).ok();
}
