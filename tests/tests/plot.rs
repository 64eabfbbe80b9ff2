//! `learner plot` on four `learner train` runs (two settings x two seeds):
//! a PNG that decodes, of the asked size, with each setting's mean line and
//! min/max band in its colour, and a table whose numbers are the runs'
//! evaluations (mean, min and max at the last step).
use std::path::Path;
use std::process::Command;

use maxent_learner::plot::{BAND_ALPHA, PALETTE};
use maxent_tests::cluster::bin_dir;
use maxent_tests::temp_dir;

fn last_eval(run: &Path) -> (u64, f64) {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let (s, e) = (header.iter().position(|c| *c == "global_step").unwrap(), header.iter().position(|c| *c == "charts/eval_return").unwrap());
    lines.filter_map(|l| {
        let c: Vec<&str> = l.split(',').collect();
        Some((c[s].parse().ok()?, c[e].parse().ok()?))
    })
    .last()
    .unwrap()
}

#[test]
fn learner_plot_draws_a_band_per_setting_and_tabulates_the_runs() {
    let dir = temp_dir("plot");
    let runs = dir.join("runs");
    let learner = bin_dir().join("learner");
    for algo in ["sac", "tac"] {
        for seed in [1, 2] {
            let out = runs.join(format!("{algo}-seed{seed}"));
            let o = Command::new(&learner)
                .args(["train", "--env", "InvertedPendulum-v5", "--algo", algo, "--steps", "3000", "--start-steps", "500", "--eval-every", "500"])
                .args(["--eval-episodes", "2", "--hidden", "32,32", "--seed", &seed.to_string(), "--out"])
                .arg(&out)
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
    }
    let (png, table) = (dir.join("curves.png"), dir.join("table.csv"));
    let t = std::time::Instant::now();
    let o = Command::new(&learner).arg("plot").arg(&runs).arg("--out").arg(&png).args(["--width", "900", "--height", "600", "--table"]).arg(&table).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    eprintln!("learner plot: {:.0} ms\n{}", t.elapsed().as_secs_f64() * 1e3, String::from_utf8_lossy(&o.stdout));

    // The PNG decodes, at the asked size.
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (900, 600));
    let channels = info.color_type.samples();
    let pixels: Vec<[u8; 3]> = buf[..info.buffer_size()].chunks_exact(channels).map(|p| [p[0], p[1], p[2]]).collect();
    // Settings are coloured in name order: sac, tac. Each has its line and its band.
    for (k, setting) in ["sac", "tac"].iter().enumerate() {
        let c = PALETTE[k];
        let line = pixels.iter().filter(|p| **p == [c.0, c.1, c.2]).count();
        let blend = |x: u8| (BAND_ALPHA * x as f64 + (1.0 - BAND_ALPHA) * 255.0).round() as i32;
        let want = [blend(c.0), blend(c.1), blend(c.2)];
        let band = pixels.iter().filter(|p| p.iter().zip(want).all(|(&a, b)| (a as i32 - b).abs() <= 2)).count();
        eprintln!("{setting}: {line} line pixels, {band} band pixels");
        assert!(line > 200, "{setting}: its mean line ({line} pixels of {c:?})");
        assert!(band > 500, "{setting}: its min/max band ({band} pixels near {want:?})");
    }
    // The table: mean, min and max of the two seeds' last evaluations.
    let text = std::fs::read_to_string(&table).unwrap();
    for algo in ["sac", "tac"] {
        let evals: Vec<(u64, f64)> = [1, 2].iter().map(|s| last_eval(&runs.join(format!("{algo}-seed{s}")))).collect();
        let row: Vec<String> = text.lines().find(|l| l.split(',').nth(1) == Some(algo)).unwrap_or_else(|| panic!("a row for {algo}:\n{text}")).split(',').map(String::from).collect();
        assert_eq!(row[0], "InvertedPendulum-v5");
        assert_eq!(row[2].parse::<u64>().unwrap(), evals[0].0);
        let (mean, min, max): (f64, f64, f64) = (row[3].parse().unwrap(), row[4].parse().unwrap(), row[5].parse().unwrap());
        assert!((mean - (evals[0].1 + evals[1].1) / 2.0).abs() < 1e-9, "{algo}: mean {mean} of {evals:?}");
        assert_eq!((min, max), (evals[0].1.min(evals[1].1), evals[0].1.max(evals[1].1)));
        assert_eq!(row[6], "2", "two seeds");
    }
    std::fs::remove_dir_all(&dir).ok();
}
