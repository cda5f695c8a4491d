//! Locating the shared fixtures and building configs that point at them.

use musclespace::config::LoadedConfig;
use std::path::{Path, PathBuf};

/// `../shared/fixtures/<name>` beside the repo (or `$MUSCLESPACE_SHARED/fixtures`).
pub fn fixture(name: &str) -> Option<PathBuf> {
    let shared = std::env::var_os("MUSCLESPACE_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    let p = shared.join("fixtures").join(name);
    if p.is_dir() {
        Some(p)
    } else if std::env::var("CI").as_deref() == Ok("true") {
        panic!(
            "CI=true but fixture {} is missing: ../shared must sit beside the repo",
            p.display()
        );
    } else {
        eprintln!(
            "SKIP: fixture {} not found (expected ../shared beside the repo, or MUSCLESPACE_SHARED)",
            p.display()
        );
        None
    }
}

/// Copies the files of `src` into a new folder `dst` (test copies of bundles).
pub fn copy_dir(src: &Path, dst: &Path, keep: impl Fn(&Path) -> bool) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let p = e.unwrap().path();
        if keep(&p) {
            std::fs::copy(&p, dst.join(p.file_name().unwrap())).unwrap();
        }
    }
}

/// A config parsed from text, with relative paths resolved against `base`.
pub fn config(text: &str, base: &Path) -> LoadedConfig {
    LoadedConfig::from_str(text, &base.join("test.toml"), base).expect("valid test config")
}

/// `run_to_dir` of `lc` into `dir/t<n>` on a pool of `n` threads, for each `n`.
pub fn run_on_threads(lc: &LoadedConfig, dir: &Path, threads: &[usize]) {
    for &n in threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
            .install(|| {
                musclespace::commands::run::run_to_dir(
                    lc,
                    &dir.join(format!("t{n}")),
                    musclespace::progress::ProgressMode::None,
                )
                .unwrap()
            });
    }
}

/// A config reading a fixture's bundle.
pub fn bundle_config(fixture_dir: &Path, extra: &str) -> LoadedConfig {
    let text = format!(
        "schema_version = 1\n[inputs]\nbundle = \"{}\"\n{extra}",
        fixture_dir.join("bundle").display()
    );
    config(&text, fixture_dir)
}

/// Reads a float64 `.npy` from a fixture bundle.
pub fn npy(fixture_dir: &Path, name: &str) -> (Vec<usize>, Vec<f64>) {
    let p = fixture_dir.join("bundle").join(name);
    let bytes = std::fs::read(&p).expect("fixture array");
    let a = musclespace::inputs::npy::parse(&bytes, &p).expect("valid npy");
    (a.shape, a.data)
}
