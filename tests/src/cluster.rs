//! Starting learner and actor processes on loopback and watching their status files.
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use maxent_actor::actor::ActorStatus;
use maxent_learner::server::Status;

/// The directory of the built binaries: `$MAXENT_BIN_DIR` if set
/// (`scripts/test.sh` points it at its `checked` build), else
/// `target/<profile>` next to the test executable.
pub fn bin_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("MAXENT_BIN_DIR") {
        return PathBuf::from(d);
    }
    let exe = std::env::current_exe().expect("current exe");
    let deps = exe.parent().expect("deps dir");
    deps.parent().expect("profile dir").to_path_buf()
}

/// A free TCP port on loopback.
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    l.local_addr().expect("addr").port()
}

/// A child process killed (SIGKILL) when dropped.
pub struct Proc {
    pub child: Child,
    pub name: String,
}

impl Proc {
    /// Sends SIGKILL and waits.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
    /// Sends SIGTERM (a clean stop: the learner checkpoints) and waits up to `timeout`.
    pub fn terminate(&mut self, timeout: Duration) -> bool {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let t = Instant::now();
        while t.elapsed() < timeout {
            if let Ok(Some(_)) = self.child.try_wait() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.kill();
        false
    }
}

impl Proc {
    /// Sends a signal (e.g. `libc::SIGSTOP`, `libc::SIGCONT`).
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }
    /// Whether the process is still running.
    pub fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

fn spawn(bin: &str, args: &[String], log: &Path) -> Proc {
    let out = std::fs::File::create(log).expect("log file");
    let err = out.try_clone().expect("log file");
    let child = Command::new(bin_dir().join(bin))
        .args(args)
        .env("RUST_LOG", "info,zenoh=warn")
        .stdout(Stdio::from(out))
        .stderr(Stdio::from(err))
        .spawn()
        .unwrap_or_else(|e| panic!("start {bin}: {e} (build it: cargo build --workspace)"));
    Proc { child, name: bin.to_string() }
}

/// Starts `learner --listen tcp/127.0.0.1:<port> --run <run> --out <dir> extra...`.
pub fn learner(port: u16, run: &str, out: &Path, extra: &[&str]) -> Proc {
    learner_at(&format!("tcp/127.0.0.1:{port}"), run, out, extra)
}

/// Starts `learner --listen <endpoint> --run <run> --out <dir> extra...`.
pub fn learner_at(endpoint: &str, run: &str, out: &Path, extra: &[&str]) -> Proc {
    learner_logged(endpoint, run, out, out, extra)
}

/// [`learner_at`] with its log in `log_dir` (e.g. when `out` is a tiny disk).
pub fn learner_logged(endpoint: &str, run: &str, out: &Path, log_dir: &Path, extra: &[&str]) -> Proc {
    spawn("learner", &learner_args(endpoint, run, out, extra), &log_dir.join(format!("learner-{}.log", std::process::id())))
}

/// The arguments [`learner_at`] gives the learner (makes `out`).
pub fn learner_args(endpoint: &str, run: &str, out: &Path, extra: &[&str]) -> Vec<String> {
    std::fs::create_dir_all(out).expect("out dir");
    let mut args: Vec<String> = vec![
        "--listen".into(),
        endpoint.into(),
        "--run".into(),
        run.into(),
        "--out".into(),
        out.display().to_string(),
        "--log-every".into(),
        "0.5".into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

/// Starts `actor --connect tcp/127.0.0.1:<port> --run <run> --id <id> --status <dir>/<id>.json extra...`.
pub fn actor(port: u16, run: &str, id: &str, dir: &Path, extra: &[&str]) -> Proc {
    actor_at(&format!("tcp/127.0.0.1:{port}"), run, id, dir, extra)
}

/// Starts `actor --connect <endpoint> --run <run> --id <id> --status <dir>/<id>.json extra...`.
pub fn actor_at(endpoint: &str, run: &str, id: &str, dir: &Path, extra: &[&str]) -> Proc {
    spawn("actor", &actor_args(endpoint, run, id, dir, extra), &dir.join(format!("{id}.log")))
}

/// The arguments [`actor_at`] gives the actor (makes `dir`; the status file is `<dir>/<id>.json`).
pub fn actor_args(endpoint: &str, run: &str, id: &str, dir: &Path, extra: &[&str]) -> Vec<String> {
    std::fs::create_dir_all(dir).expect("dir");
    let mut args: Vec<String> = vec![
        "--connect".into(),
        endpoint.into(),
        "--run".into(),
        run.into(),
        "--id".into(),
        id.into(),
        "--status".into(),
        dir.join(format!("{id}.json")).display().to_string(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

/// A policy of `learner train` on InvertedPendulum-v5 (hidden 64,64, 1000
/// random steps, then `steps` in all, no evaluation) in `out`: its
/// `policy.safetensors`. Panics with the learner's stderr on failure.
pub fn train_inverted_pendulum(out: &Path, steps: u64) -> PathBuf {
    train_inverted_pendulum_with(out, steps, &[])
}

/// [`train_inverted_pendulum`] with more flags (e.g. `--normalize-obs`).
pub fn train_inverted_pendulum_with(out: &Path, steps: u64, extra: &[&str]) -> PathBuf {
    let o = Command::new(bin_dir().join("learner"))
        .args(["train", "--env", "InvertedPendulum-v5", "--start-steps", "1000", "--hidden", "64,64", "--eval-every", "0", "--eval-episodes", "1"])
        .args(extra)
        .arg("--steps")
        .arg(steps.to_string())
        .arg("--out")
        .arg(out)
        .output()
        .expect("learner train");
    assert!(o.status.success(), "learner train: {}", String::from_utf8_lossy(&o.stderr));
    out.join("policy.safetensors")
}

/// Reads a learner's status.json, if written yet.
pub fn learner_status(out: &Path) -> Option<Status> {
    serde_json::from_slice(&std::fs::read(out.join("status.json")).ok()?).ok()
}

/// Reads an actor's status file, if written yet.
pub fn actor_status(dir: &Path, id: &str) -> Option<ActorStatus> {
    serde_json::from_slice(&std::fs::read(dir.join(format!("{id}.json"))).ok()?).ok()
}

/// Polls `f` every 200 ms until it returns Some, or panics after `timeout` with `what` and the logs.
pub fn wait_for<T>(what: &str, timeout: Duration, dir: &Path, mut f: impl FnMut() -> Option<T>) -> T {
    let t = Instant::now();
    loop {
        if let Some(v) = f() {
            eprintln!("[{:>6.1}s] {what}", t.elapsed().as_secs_f64());
            return v;
        }
        if t.elapsed() > timeout {
            let mut logs = String::new();
            if let Ok(rd) = std::fs::read_dir(dir) {
                for e in rd.flatten() {
                    let p = e.path();
                    if p.extension().is_some_and(|x| x == "log" || x == "json") {
                        let text = std::fs::read_to_string(&p).unwrap_or_default();
                        let tail: Vec<&str> = text.lines().rev().take(15).collect();
                        logs.push_str(&format!("\n--- {} ---\n{}", p.display(), tail.into_iter().rev().collect::<Vec<_>>().join("\n")));
                    }
                }
            }
            panic!("timed out after {timeout:?} waiting for: {what}{logs}");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Every tensor and every number of a checkpoint in `dir` that is the
/// learner's state: the variables and Adam moments, the scalars, the
/// agent's and the replay's RNG positions, the replay arrays and position
/// (what two runs must share to be the same run).
pub fn learner_state(dir: &Path) -> (std::collections::BTreeMap<String, Vec<u8>>, std::collections::BTreeMap<String, String>) {
    let bytes = std::fs::read(dir.join("learner.safetensors")).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("a safetensors checkpoint");
    let tensors = st.tensors().into_iter().map(|(name, v)| (name, v.data().to_vec())).collect();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).expect("metadata");
    let meta = meta.metadata().clone().unwrap_or_default();
    let numbers = meta.into_iter().filter(|(k, _)| k.starts_with("scalar.") || ["rng.agent", "rng.replay", "replay.position", "replay.nstep", "obs_norm"].contains(&k.as_str())).collect();
    (tensors, numbers)
}
