//! Every shipped config parses and validates; the template is one of them.

use musclespace::config::{LoadedConfig, TEMPLATE};
use std::path::Path;

#[test]
fn every_shipped_config_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|x| x.to_str()) == Some("toml") {
            LoadedConfig::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 2, "configs/ holds {n} configs");
    LoadedConfig::from_str(TEMPLATE, Path::new("template.toml"), Path::new(".")).unwrap();
}

#[test]
fn builtin_example_solves() {
    let lc = LoadedConfig::from_str(
        musclespace::example::EXAMPLE_CONFIG,
        Path::new("example.toml"),
        Path::new("."),
    )
    .unwrap();
    let out = musclespace::commands::solve::solve(&lc, musclespace::progress::ProgressMode::None)
        .unwrap();
    assert_eq!(out.spec.n_muscles(), 18);
    assert_eq!(out.solutions.len(), 51);
    assert_eq!(out.n_not_optimal(), 0);
}
