//! Helpers for maxent's cross-crate and multi-process tests (in `tests/tests/`).
use std::path::PathBuf;
use std::process::Command;

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ has a parent").to_path_buf()
}

/// The Python with gymnasium 1.4.0 and mujoco 3.17.0: `$MAXENT_PYTHON`, else
/// the repository's `.venv` made by `scripts/python-env.sh`. Panics (never
/// skips) when it is missing, saying which command fixes it.
pub fn python() -> PathBuf {
    let p = std::env::var_os("MAXENT_PYTHON").map(PathBuf::from).unwrap_or_else(|| repo_root().join(".venv/bin/python"));
    assert!(
        p.exists(),
        "{} not found: the parity tests need gymnasium; run `scripts/test.sh` (or `scripts/python-env.sh`) first",
        p.display()
    );
    p
}

/// Runs `python args...`, returning its stdout; panics with stderr on failure.
pub fn run_python(args: &[&str]) -> String {
    let out = Command::new(python()).args(args).output().expect("start python");
    assert!(
        out.status.success(),
        "python {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// A fresh temporary directory for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("maxent-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}
pub mod cluster;
pub mod hostile;
pub mod netns;
