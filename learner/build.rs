include!("../build_support/mujoco_rpath.rs");

fn main() {
    mujoco_rpath();
    // `learner plot`'s font (fetched by scripts/setup.sh) is embedded in the binary.
    println!("cargo::rerun-if-env-changed=MAXENT_FONT");
    let font = std::env::var("MAXENT_FONT").expect("MAXENT_FONT is not set: build from the repository root (.cargo/config.toml)");
    assert!(std::path::Path::new(&font).exists(), "the plot font is missing at {font}: run `scripts/setup.sh`");
    println!("cargo::rerun-if-changed={font}");
    git_provenance();
}

/// The commit this binary is built from, and whether the sources that go into
/// it (learner, proto, env, net, actor, the workspace manifest and lock) differ from it:
/// `MAXENT_GIT_COMMIT` ("unknown" outside a git checkout) and `MAXENT_GIT_DIRTY`
/// ("true"/"false"/"unknown"), which every run's meta.json records.
fn git_provenance() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .current_dir(&root)
            // `git status` may rewrite the index to refresh its stat cache: the
            // index is a rerun-if-changed input below, so every build would
            // rerun this script and rebuild the learner. No optional locks, no write.
            .env("GIT_OPTIONAL_LOCKS", "0")
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let sources = ["learner", "proto", "env", "net", "actor", "Cargo.toml", "Cargo.lock"];
    let commit = git(&["rev-parse", "HEAD"]);
    let dirty = match &commit {
        Some(_) => {
            let mut args = vec!["status", "--porcelain", "--untracked-files=no", "--"];
            args.extend(sources);
            git(&args).map(|s| (!s.is_empty()).to_string()).unwrap_or_else(|| "unknown".into())
        }
        None => "unknown".into(),
    };
    println!("cargo::rustc-env=MAXENT_GIT_COMMIT={}", commit.unwrap_or_else(|| "unknown".into()));
    println!("cargo::rustc-env=MAXENT_GIT_DIRTY={dirty}");
    // A new commit or an edit to the sources reruns this. Not the index: `git
    // status` rewrites it to refresh its stat cache, and staging a change does
    // not change what differs from HEAD.
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let dir = std::path::Path::new(&dir);
        // Only those that exist: cargo takes a missing file as always changed.
        for f in ["HEAD", "packed-refs", "refs/heads"].map(|f| dir.join(f)).into_iter().filter(|p| p.exists()) {
            println!("cargo::rerun-if-changed={}", f.display());
        }
    }
    for s in sources {
        let path = if s.contains('.') { root.join(s) } else { root.join(s).join("src") };
        println!("cargo::rerun-if-changed={}", path.display());
    }
}
