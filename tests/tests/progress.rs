//! `learner train`'s progress: on a terminal (a pty made by `script`) a bar
//! with env steps, ETA, SPS, updates/s and the recent return, evaluation
//! lines kept above it; not on a terminal (a pipe), the progress lines as
//! before, one per `--log-every` steps, and no bar.
use std::process::Command;

use maxent_tests::cluster::bin_dir;
use maxent_tests::temp_dir;

fn args(out: &std::path::Path) -> Vec<String> {
    ["train", "--env", "InvertedPendulum-v5", "--steps", "3000", "--start-steps", "1000", "--hidden", "32,32", "--log-every", "500", "--eval-every", "1500", "--eval-episodes", "1", "--out"]
        .iter()
        .map(|s| s.to_string())
        .chain([out.display().to_string()])
        .collect()
}

#[test]
fn a_bar_on_a_terminal_and_the_log_lines_elsewhere() {
    let dir = temp_dir("progress");
    let learner = bin_dir().join("learner");
    let piped = Command::new(&learner).args(args(&dir.join("piped"))).output().expect("learner train");
    assert!(piped.status.success());
    let piped = String::from_utf8_lossy(&piped.stdout).into_owned();
    let lines: Vec<&str> = piped.lines().filter(|l| l.starts_with("step ")).collect();
    assert_eq!(lines.len(), 6, "one progress line per 500 steps when piped:\n{piped}");
    assert!(!piped.contains("ETA"), "no bar when piped:\n{piped}");

    // A pty: `script -qec CMD /dev/null` runs CMD on a terminal and copies what it shows.
    let cmd = std::iter::once(learner.display().to_string()).chain(args(&dir.join("tty"))).collect::<Vec<_>>().join(" ");
    let tty = Command::new("script").args(["-qec", &cmd, "/dev/null"]).output().expect("script (util-linux)");
    assert!(tty.status.success(), "{}", String::from_utf8_lossy(&tty.stderr));
    let shown = String::from_utf8_lossy(&tty.stdout).replace('\r', "\n");
    for s in ["env steps, ETA", "SPS", "updates/s", "return", "3000/3000 env steps"] {
        assert!(shown.contains(s), "the bar shows {s:?}:\n{shown}");
    }
    assert!(!shown.contains("step      500/3000"), "no plain progress lines under the bar:\n{shown}");
    assert!(shown.contains("step     1500/3000") && shown.contains("eval "), "evaluation lines stay:\n{shown}");
    std::fs::remove_dir_all(&dir).ok();
}
