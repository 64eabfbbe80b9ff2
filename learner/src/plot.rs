//! `learner plot`: learning curves over seeds, as in the SAC papers'
//! figures: for each env a panel, for each setting a mean line and a
//! min/max band over its seeds, of the deterministic evaluation return
//! (`charts/eval_return`, or another metrics column) against env steps; and
//! a table of mean, min and max at chosen env steps.
//!
//! A run is a directory with `metrics.csv` and the checkpoint's `meta.json`
//! (its env). Runs are grouped into settings by directory name with the seed
//! left out (`sac-seed1`, `sac-seed2` -> `sac`; `alpha=0.2,seed=3` ->
//! `alpha=0.2`). A directory without `metrics.csv` stands for the runs in
//! its subdirectories (an experiment grid's output).
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

/// DejaVu Sans (fetched by scripts/setup.sh from the matplotlib wheel; build.rs checks it is there).
static FONT: &[u8] = include_bytes!(env!("MAXENT_FONT"));

/// Errors of `learner plot`.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    #[error("{0}: {1}")]
    Csv(PathBuf, String),
    #[error("no runs with a {metric} column under {dirs}")]
    NoRuns { metric: String, dirs: String },
    #[error("drawing: {0}")]
    Draw(String),
}

/// What to plot.
#[derive(Debug, Clone)]
pub struct PlotConfig {
    /// Run directories (or directories of runs).
    pub dirs: Vec<PathBuf>,
    /// The PNG to write.
    pub out: PathBuf,
    /// The metrics column on the y axis.
    pub metric: String,
    /// Figure size, pixels.
    pub size: (u32, u32),
    /// Title above the panels.
    pub title: Option<String>,
    /// Env steps for the table (default: the last step every run of a setting has).
    pub at: Vec<u64>,
    /// Average each run's points over windows of this many env steps first
    /// (0: none): for per-episode columns such as `charts/episodic_return`,
    /// whose steps differ between seeds. A window (k*bin - bin, k*bin] is drawn at k*bin.
    pub bin: u64,
    /// Keep only points at multiples of this many env steps (0: all): the
    /// evaluation grid, leaving out an evaluation made off it (older
    /// learners evaluated once more when stopped).
    pub every: u64,
    /// Leave out points past this env step (0: none), to compare runs of different lengths.
    pub max_step: u64,
    /// Published values drawn as markers in their env's panel.
    pub references: Vec<Reference>,
}

/// A published value to draw beside the curves (`--reference FILE`, a CSV
/// `env,step,value,label`).
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    pub env: String,
    pub step: u64,
    pub value: f64,
    /// The source and its protocol, e.g. "SAC v2 paper (final)".
    pub label: String,
}

/// Reads a reference CSV (`env,step,value,label`, a header line first; `#` lines are comments).
pub fn read_references(path: &Path) -> Result<Vec<Reference>, PlotError> {
    let text = std::fs::read_to_string(path).map_err(|e| PlotError::Io(path.to_path_buf(), e))?;
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#')).skip(1) {
        let c: Vec<&str> = line.splitn(4, ',').map(str::trim).collect();
        let bad = |why: &str| PlotError::Csv(path.to_path_buf(), format!("line {}: {why} (want env,step,value,label)", k + 1));
        let [env, step, value, label] = c[..] else { return Err(bad("four columns")) };
        let step = step.parse::<u64>().map_err(|_| bad("step is not a whole number"))?;
        let value = value.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| bad("value is not a finite number"))?;
        out.push(Reference { env: env.into(), step, value, label: label.trim_matches('"').into() });
    }
    Ok(out)
}

/// One run's curve.
#[derive(Debug, Clone)]
pub struct Run {
    pub dir: PathBuf,
    pub env: String,
    pub setting: String,
    /// (env step, value), in step order.
    pub points: Vec<(u64, f64)>,
}

/// A setting's curve over seeds at each env step: (step, mean, min, max, runs).
pub type Band = Vec<(u64, f64, f64, f64, usize)>;

/// One table row: env, setting, env step, mean, min, max, runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub env: String,
    pub setting: String,
    pub step: u64,
    pub mean: f64,
    pub min: f64,
    pub max: f64,
    pub runs: usize,
}

/// The directory name without its seed: `sac-seed1` -> `sac`, `alpha=0.2,seed=3` -> `alpha=0.2`;
/// an `env=...` part (an experiment cell's) is left out too (the panel says the env).
pub fn setting_of(name: &str) -> String {
    let s = without_seed(name);
    if s.contains("env=") {
        let rest: Vec<&str> = s.split(',').filter(|t| !t.starts_with("env=")).collect();
        return if rest.is_empty() { "run".into() } else { rest.join(",") };
    }
    s
}

fn without_seed(name: &str) -> String {
    let lower = name.to_ascii_lowercase();
    let Some(at) = lower.find("seed") else { return name.to_string() };
    let mut end = at + 4;
    let b = name.as_bytes();
    while end < b.len() && matches!(b[end], b'=' | b'_' | b'-') {
        end += 1;
    }
    let digits = end;
    while end < b.len() && b[end].is_ascii_digit() {
        end += 1;
    }
    if end == digits {
        return name.to_string(); // "seed" without a number is part of the name
    }
    let (head, tail) = (name[..at].trim_end_matches([',', '_', '-', '.']), name[end..].trim_start_matches([',', '_', '-', '.']));
    match (head.is_empty(), tail.is_empty()) {
        (true, true) => "run".into(),
        (true, false) => tail.into(),
        (false, true) => head.into(),
        (false, false) => format!("{head},{tail}"),
    }
}

/// Averages points over windows of `bin` env steps, each drawn at its right end.
pub fn binned(points: &[(u64, f64)], bin: u64) -> Vec<(u64, f64)> {
    if bin == 0 {
        return points.to_vec();
    }
    let mut at: BTreeMap<u64, (f64, usize)> = BTreeMap::new();
    for &(s, v) in points {
        let e = at.entry(s.div_ceil(bin).max(1) * bin).or_default();
        e.0 += v;
        e.1 += 1;
    }
    at.into_iter().map(|(s, (sum, n))| (s, sum / n as f64)).collect()
}

/// Reads one run: its env from `meta.json` and the `metric` column of `metrics.csv`.
pub fn read_run(dir: &Path, metric: &str) -> Result<Run, PlotError> {
    let csv = dir.join("metrics.csv");
    let text = std::fs::read_to_string(&csv).map_err(|e| PlotError::Io(csv.clone(), e))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| header.iter().position(|c| *c == name).ok_or_else(|| PlotError::Csv(csv.clone(), format!("no {name} column")));
    let (step_col, value_col) = (col("global_step")?, col(metric)?);
    let mut points: BTreeMap<u64, f64> = BTreeMap::new();
    for (k, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        let (Some(s), Some(v)) = (cells.get(step_col), cells.get(value_col)) else {
            return Err(PlotError::Csv(csv.clone(), format!("row {} has {} cells", k + 2, cells.len())));
        };
        if let (Ok(s), Ok(v)) = (s.parse::<u64>(), v.parse::<f64>()) {
            if v.is_finite() {
                points.insert(s, v); // a resumed run may repeat a step: the later row wins
            }
        }
    }
    let env = std::fs::read(dir.join("meta.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<BTreeMap<String, String>>(&b).ok())
        .and_then(|m| m.get("env_id").cloned())
        .unwrap_or_else(|| "unknown env".into());
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    Ok(Run { dir: dir.to_path_buf(), env, setting: setting_of(&name), points: points.into_iter().collect() })
}

/// Every run under `dirs` (a directory with metrics.csv, or one level of subdirectories).
pub fn find_runs(dirs: &[PathBuf], metric: &str) -> Result<Vec<Run>, PlotError> {
    find_runs_binned(dirs, metric, 0)
}

/// [`find_runs`], each run's points averaged over windows of `bin` env steps ([`binned`]).
pub fn find_runs_binned(dirs: &[PathBuf], metric: &str, bin: u64) -> Result<Vec<Run>, PlotError> {
    let mut runs = Vec::new();
    for d in dirs {
        if d.join("metrics.csv").exists() {
            runs.push(read_run(d, metric)?);
            continue;
        }
        let rd = std::fs::read_dir(d).map_err(|e| PlotError::Io(d.clone(), e))?;
        let mut subs: Vec<PathBuf> = rd.flatten().map(|e| e.path()).filter(|p| p.join("metrics.csv").exists()).collect();
        subs.sort();
        for s in subs {
            runs.push(read_run(&s, metric)?);
        }
    }
    for r in &mut runs {
        r.points = binned(&r.points, bin);
    }
    runs.retain(|r| !r.points.is_empty());
    if runs.is_empty() {
        let dirs = dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ");
        return Err(PlotError::NoRuns { metric: metric.into(), dirs });
    }
    Ok(runs)
}

/// Mean, min and max over the runs at each env step any of them has.
pub fn band(runs: &[&Run]) -> Band {
    let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for r in runs {
        for &(s, v) in &r.points {
            at.entry(s).or_default().push(v);
        }
    }
    at.into_iter()
        .map(|(s, v)| {
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let (lo, hi) = v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
            (s, mean, lo, hi, v.len())
        })
        .collect()
}

/// Runs grouped by env, then setting.
pub fn groups(runs: &[Run]) -> BTreeMap<String, BTreeMap<String, Vec<&Run>>> {
    let mut g: BTreeMap<String, BTreeMap<String, Vec<&Run>>> = BTreeMap::new();
    for r in runs {
        g.entry(r.env.clone()).or_default().entry(r.setting.clone()).or_default().push(r);
    }
    g
}

/// The table: for each env and setting, at each of `at` (default: the last
/// step all its runs have), the mean, min and max over its runs.
pub fn table(runs: &[Run], at: &[u64]) -> Vec<Row> {
    let mut rows = Vec::new();
    for (env, settings) in groups(runs) {
        for (setting, rs) in settings {
            let b = band(&rs);
            let steps: Vec<u64> = if at.is_empty() {
                b.iter().rev().find(|p| p.4 == rs.len()).map(|p| vec![p.0]).unwrap_or_default()
            } else {
                at.to_vec()
            };
            for s in steps {
                // The last evaluation at or before s.
                if let Some(p) = b.iter().rev().find(|p| p.0 <= s) {
                    rows.push(Row { env: env.clone(), setting: setting.clone(), step: s, mean: p.1, min: p.2, max: p.3, runs: p.4 });
                }
            }
        }
    }
    rows
}

/// The table as markdown.
pub fn markdown(rows: &[Row], metric: &str) -> String {
    let mut s = format!("| env | setting | env steps | mean {metric} | min | max | runs |\n|---|---|---|---|---|---|---|\n");
    for r in rows {
        s.push_str(&format!("| {} | {} | {} | {:.1} | {:.1} | {:.1} | {} |\n", r.env, r.setting, r.step, r.mean, r.min, r.max, r.runs));
    }
    s
}

/// The table as CSV.
pub fn csv(rows: &[Row]) -> String {
    let mut s = String::from("env,setting,env_steps,mean,min,max,runs\n");
    for r in rows {
        s.push_str(&format!("{},{},{},{},{},{},{}\n", r.env, r.setting.replace(',', ";"), r.step, r.mean, r.min, r.max, r.runs));
    }
    s
}

/// The colours of the settings (matplotlib's tab10), in setting order.
pub const PALETTE: [(u8, u8, u8); 10] =
    [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)];

/// Opacity of the min/max bands.
pub const BAND_ALPHA: f64 = 0.2;

/// An env-step axis label: 500, 2.5k, 40k, 1.2M.
fn steps_label(x: f64) -> String {
    let short = |v: f64, unit: &str| if (v - v.round()).abs() < 1e-9 { format!("{v:.0}{unit}") } else { format!("{v:.1}{unit}") };
    if x >= 1e6 {
        short(x / 1e6, "M")
    } else if x >= 1e3 {
        short(x / 1e3, "k")
    } else {
        format!("{x:.0}")
    }
}

/// Draws the figure; returns the runs it drew.
pub fn plot(cfg: &PlotConfig) -> Result<Vec<Run>, PlotError> {
    let mut runs = find_runs_binned(&cfg.dirs, &cfg.metric, cfg.bin)?;
    for r in &mut runs {
        r.points.retain(|p| (cfg.every == 0 || p.0 % cfg.every == 0) && (cfg.max_step == 0 || p.0 <= cfg.max_step));
    }
    runs.retain(|r| !r.points.is_empty());
    let g = groups(&runs);
    // One colour per setting across panels.
    let settings: Vec<String> = {
        let mut v: Vec<String> = runs.iter().map(|r| r.setting.clone()).collect();
        v.sort();
        v.dedup();
        v
    };
    let colour = |s: &str| {
        let (r, gg, b) = PALETTE[settings.iter().position(|x| x == s).unwrap_or(0) % PALETTE.len()];
        RGBColor(r, gg, b)
    };
    let draw = |e: &dyn std::fmt::Display| PlotError::Draw(e.to_string());
    // ab_glyph keeps a reference: the font lives in the binary.
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).map_err(|_| PlotError::Draw("the embedded font does not load".into()))?;
    let root = BitMapBackend::new(&cfg.out, cfg.size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw(&e))?;
    let n_seeds = runs.len();
    let title = cfg.title.clone().unwrap_or_else(|| format!("{} against env steps: mean and min-max over seeds ({n_seeds} runs)", cfg.metric));
    let body = root.titled(&title, ("sans-serif", 22)).map_err(|e| draw(&e))?;
    let cols = if g.len() > 1 { 2 } else { 1 };
    let rows = g.len().div_ceil(cols);
    let panels = body.split_evenly((rows, cols));
    for ((env, by_setting), area) in g.iter().zip(panels.iter()) {
        let bands: Vec<(&String, Band)> = by_setting.iter().map(|(s, rs)| (s, band(rs))).collect();
        let x_max = bands.iter().flat_map(|(_, b)| b.iter().map(|p| p.0)).max().unwrap_or(1).max(1) as f64;
        // References beyond the curves' last step are left out (they would squash the curves).
        let refs: Vec<&Reference> = cfg.references.iter().filter(|r| &r.env == env && r.step as f64 <= x_max * 1.02).collect();
        let (lo, hi) = bands.iter().flat_map(|(_, b)| b.iter()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, c), p| (a.min(p.2), c.max(p.3)));
        let (lo, hi) = refs.iter().fold((lo, hi), |(a, c), r| (a.min(r.value), c.max(r.value)));
        let pad = ((hi - lo) * 0.05).max(1.0);
        let mut chart = ChartBuilder::on(area)
            .caption(env, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..x_max, (lo - pad)..(hi + pad))
            .map_err(|e| draw(&e))?;
        chart
            .configure_mesh()
            .x_desc("env steps")
            .y_desc(cfg.metric.as_str())
            .light_line_style(WHITE)
            .x_label_formatter(&|x| steps_label(*x))
            .draw()
            .map_err(|e| draw(&e))?;
        for (setting, b) in &bands {
            let c = colour(setting);
            let mut outline: Vec<(f64, f64)> = b.iter().map(|p| (p.0 as f64, p.3)).collect();
            outline.extend(b.iter().rev().map(|p| (p.0 as f64, p.2)));
            chart.draw_series(std::iter::once(Polygon::new(outline, c.mix(BAND_ALPHA).filled()))).map_err(|e| draw(&e))?;
        }
        for (setting, b) in &bands {
            let c = colour(setting);
            let seeds = by_setting[*setting].len();
            chart
                .draw_series(LineSeries::new(b.iter().map(|p| (p.0 as f64, p.1)), c.stroke_width(2)))
                .map_err(|e| draw(&e))?
                .label(format!("{setting} ({seeds} seed{})", if seeds == 1 { "" } else { "s" }))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        }
        draw_references(&mut chart, &refs, &cfg.references)?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(|e| draw(&e))?;
    }
    root.present().map_err(|e| draw(&e))?;
    Ok(runs)
}

/// The published reference points on one panel: one marker shape and dark
/// colour per source (`all`: every panel's references), the same in every panel.
fn draw_references<'a>(chart: &mut ChartContext<'a, BitMapBackend<'a>, plotters::coord::cartesian::Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>, refs: &[&Reference], all: &[Reference]) -> Result<(), PlotError> {
    let draw = |e: &dyn std::fmt::Display| PlotError::Draw(e.to_string());
    let mut all_labels: Vec<&str> = all.iter().map(|r| r.label.as_str()).collect();
    all_labels.sort();
    all_labels.dedup();
    let mut labels: Vec<&str> = refs.iter().map(|r| r.label.as_str()).collect();
    labels.sort();
    labels.dedup();
    const INKS: [(u8, u8, u8); 5] = [(0, 0, 0), (120, 40, 0), (80, 0, 120), (0, 90, 40), (90, 90, 90)];
    for label in &labels {
        let k = all_labels.iter().position(|l| l == label).unwrap_or(0);
        let pts: Vec<(f64, f64)> = refs.iter().filter(|r| r.label == *label).map(|r| (r.step as f64, r.value)).collect();
        let (r, gg, b) = INKS[k % INKS.len()];
        let shade = RGBColor(r, gg, b).mix(1.0);
        let series = pts.into_iter().map(move |p| -> DynElement<'static, BitMapBackend, (f64, f64)> {
            match k % 4 {
                0 => Cross::new(p, 6, shade.stroke_width(2)).into_dyn(),
                1 => Circle::new(p, 5, shade.stroke_width(2)).into_dyn(),
                2 => TriangleMarker::new(p, 6, shade.stroke_width(2)).into_dyn(),
                _ => Rectangle::new([(p.0, p.1), (p.0, p.1)], shade.stroke_width(6)).into_dyn(),
            }
        });
        chart
            .draw_series(series)
            .map_err(|e| draw(&e))?
            .label(label.to_string())
            .legend(move |(x, y)| -> DynElement<'static, BitMapBackend, (i32, i32)> {
                match k % 4 {
                    0 => Cross::new((x + 10, y), 6, shade.stroke_width(2)).into_dyn(),
                    1 => Circle::new((x + 10, y), 5, shade.stroke_width(2)).into_dyn(),
                    2 => TriangleMarker::new((x + 10, y), 6, shade.stroke_width(2)).into_dyn(),
                    _ => Rectangle::new([(x + 7, y - 3), (x + 13, y + 3)], shade.filled()).into_dyn(),
                }
            });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_seed_is_left_out_of_the_setting() {
        assert_eq!(setting_of("sac-seed1"), "sac");
        assert_eq!(setting_of("alpha=0.2,seed=3"), "alpha=0.2");
        assert_eq!(setting_of("seed=3,algo=tac"), "algo=tac");
        assert_eq!(setting_of("algo=sac,seed=12,q=1.5"), "algo=sac,q=1.5");
        assert_eq!(setting_of("seed2"), "run");
        assert_eq!(setting_of("seedless"), "seedless");
        assert_eq!(setting_of("hopper"), "hopper");
        assert_eq!(setting_of("env=Hopper-v5,algo=sac,alpha=0.2,seed=1"), "algo=sac,alpha=0.2");
        assert_eq!(setting_of("env=Hopper-v5,seed=1"), "run");
    }

    #[test]
    fn points_are_averaged_per_window_and_references_parse() {
        assert_eq!(binned(&[(5, 1.0), (10, 3.0), (11, 5.0), (25, 7.0)], 10), vec![(10, 2.0), (20, 5.0), (30, 7.0)]);
        assert_eq!(binned(&[(5, 1.0)], 0), vec![(5, 1.0)]);
        let p = std::env::temp_dir().join(format!("maxent-refs-{}.csv", std::process::id()));
        std::fs::write(&p, "# published\nenv,step,value,label\nHopper-v5,1000000,3250,SAC v2 paper, final\n").unwrap();
        assert_eq!(read_references(&p).unwrap(), vec![Reference { env: "Hopper-v5".into(), step: 1_000_000, value: 3250.0, label: "SAC v2 paper, final".into() }]);
        std::fs::write(&p, "env,step,value,label\nHopper-v5,1e6,x,y\n").unwrap();
        assert!(read_references(&p).unwrap_err().to_string().contains("line 2"));
        std::fs::remove_file(&p).ok();
    }

    #[test]
    fn a_band_is_mean_min_and_max_per_step() {
        let r = |pts: &[(u64, f64)]| Run { dir: PathBuf::new(), env: "E".into(), setting: "s".into(), points: pts.to_vec() };
        let (a, b) = (r(&[(10, 1.0), (20, 4.0)]), r(&[(10, 3.0), (20, 8.0), (30, 9.0)]));
        assert_eq!(band(&[&a, &b]), vec![(10, 2.0, 1.0, 3.0, 2), (20, 6.0, 4.0, 8.0, 2), (30, 9.0, 9.0, 9.0, 1)]);
        let rows = table(&[a.clone(), b.clone()], &[]);
        assert_eq!(rows, vec![Row { env: "E".into(), setting: "s".into(), step: 20, mean: 6.0, min: 4.0, max: 8.0, runs: 2 }], "the last step every run has");
        let rows = table(&[a, b], &[15, 30]);
        assert_eq!((rows[0].step, rows[0].mean, rows[1].mean, rows[1].runs), (15, 2.0, 9.0, 1), "the last evaluation at or before each step");
    }
}
