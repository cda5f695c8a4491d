//! Locating the shared fixtures and building configs that point at them.

use musclespace::config::LoadedConfig;
use std::path::{Path, PathBuf};

#[path = "../common/shared_fixtures.rs"]
mod shared_fixtures;
pub use shared_fixtures::{default_shared_dir, fixture, skip};

/// A shipped config (`configs/<name>`) with its fixtures present: its text,
/// with its `../../shared/` paths made absolute paths to the shared folder in
/// use, and `configs/` (where its other relative paths resolve). `None`
/// after a skip.
pub fn shipped_config(name: &str) -> Option<(String, PathBuf)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let text = std::fs::read_to_string(dir.join(name)).expect("shipped config");
    for (i, _) in text.match_indices("shared/fixtures/") {
        let rest = &text[i + "shared/fixtures/".len()..];
        let fx: String = rest
            .chars()
            .take_while(|c| *c != '/' && *c != '"')
            .collect();
        fixture(&fx)?;
    }
    let shared = shared_fixtures::shared_dir();
    Some((
        text.replace("../../shared/", &format!("{}/", shared.display())),
        dir,
    ))
}

/// True when the fixtures in use are the ones beside the repo, where the
/// committed results' configs name them (byte-identical regeneration);
/// otherwise skips with a message.
pub fn fixtures_at_default_location() -> bool {
    fixture("gait2392_walk").is_some()
        && {
            let ok = same_dir(&shared_fixtures::shared_dir(), &default_shared_dir());
            if !ok {
                skip("the committed results name ../shared beside the repo; MUSCLESPACE_SHARED points elsewhere");
            }
            ok
        }
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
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
