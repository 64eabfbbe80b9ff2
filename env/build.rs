include!("../build_support/mujoco_rpath.rs");

// The rpath serves this crate's own tests; the XMLs are embedded for every user of the crate.

fn main() {
    mujoco_rpath();
    // Gymnasium's model XMLs (fetched by scripts/setup.sh) are embedded in
    // the binary, so an actor needs only libmujoco at run time.
    println!("cargo::rerun-if-env-changed=MAXENT_GYM_ASSETS");
    let assets = std::env::var("MAXENT_GYM_ASSETS")
        .expect("MAXENT_GYM_ASSETS is not set: build from the repository root (.cargo/config.toml)");
    let mut code = String::from("/// Gymnasium 1.4.0's MuJoCo model XMLs, by file name.\npub const GYM_ASSETS: &[(&str, &str)] = &[\n");
    let mut names: Vec<_> = std::fs::read_dir(&assets)
        .unwrap_or_else(|e| panic!("Gymnasium assets missing at {assets} ({e}): run `scripts/setup.sh`"))
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".xml"))
        .collect();
    names.sort();
    for n in names {
        let p = std::path::Path::new(&assets).join(&n);
        println!("cargo::rerun-if-changed={}", p.display());
        code.push_str(&format!("    ({n:?}, include_str!({:?})),\n", p.display().to_string()));
    }
    code.push_str("];\n");
    let out = std::path::Path::new(&std::env::var("OUT_DIR").unwrap()).join("gym_assets.rs");
    std::fs::write(out, code).unwrap();
}
