include!("../build_support/mujoco_rpath.rs");

fn main() {
    mujoco_rpath();
    // `learner plot`'s font (fetched by scripts/setup.sh) is embedded in the binary.
    println!("cargo::rerun-if-env-changed=MAXENT_FONT");
    let font = std::env::var("MAXENT_FONT").expect("MAXENT_FONT is not set: build from the repository root (.cargo/config.toml)");
    assert!(std::path::Path::new(&font).exists(), "the plot font is missing at {font}: run `scripts/setup.sh`");
    println!("cargo::rerun-if-changed={font}");
}
