//! The Chebyshev centre of every frame of the real models (the built-in
//! example, gait2392's right leg, Rajagopal's right leg with its coupled
//! knee; full box and radius r = 0.1) comes from the engine's dense
//! interior-point method, not from its Clarabel fallback.

use musclespace::config::LoadedConfig;
use musclespace::pipeline::sample::prepare;
use musclespace::progress::ProgressMode;
use musclespace_samplers::{centre_solver, CentreSolver};
use std::path::Path;

#[test]
fn real_frames_get_their_centre_from_the_interior_point_method() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut report = Vec::new();
    for name in [
        "example.toml",
        "gait2392_right_leg_sampling.toml",
        "rajagopal2016_right_leg.toml",
    ] {
        let text = if name == "example.toml" {
            std::fs::read_to_string(dir.join(name)).unwrap()
        } else {
            let Some((text, _)) = crate::fixtures::shipped_config(name) else {
                continue;
            };
            text
        };
        let full: String = text
            .lines()
            .filter(|l| !l.starts_with("radius ="))
            .map(|l| format!("{l}\n"))
            .collect();
        let radius = full.replace("[sampling]\n", "[sampling]\nradius = 0.1\n");
        for (bounds, body) in [("full", full), ("r = 0.1", radius)] {
            let lc = LoadedConfig::from_str(&body, &dir.join(name), &dir).unwrap();
            let spec =
                musclespace::pipeline::RunPlan::from_config(&lc, &Default::default()).unwrap();
            let solved = musclespace::pipeline::solve(&spec.solve(), ProgressMode::None).unwrap();
            let (mut tight, mut loose, mut fallback) = (0, 0, Vec::new());
            for k in 0..solved.solutions.len() {
                let Ok(p) = prepare(&solved, &spec.sampling(), k) else {
                    continue;
                };
                match centre_solver(&p.problem, &p.basis) {
                    CentreSolver::InteriorPoint => tight += 1,
                    CentreSolver::InteriorPointLoose => loose += 1,
                    CentreSolver::Clarabel => fallback.push(k),
                }
            }
            report.push(format!(
                "{name} {bounds}: {tight} converged, {loose} within 1e-8, fallback at frames {fallback:?}"
            ));
            assert!(tight + loose > 0, "{name} {bounds}: no frame prepared");
            assert!(fallback.is_empty(), "{}", report.join("\n"));
        }
    }
    eprintln!("{}", report.join("\n"));
}
