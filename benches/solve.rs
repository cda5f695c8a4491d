//! Deterministic solve cost per frame: J_act (QP) and the 2m LPs of the
//! feasible ranges, at m = 18 (built-in gait10dof18musc), 43 (gait2392 right
//! leg) and 92 (gait2392, all muscles; the last two need ../shared/fixtures).
//! Run: `cargo bench --bench solve`. Under `cargo test` each runs once.

use musclespace::config::LoadedConfig;
use musclespace::problem::{FrameData, ProblemSpec};
use musclespace::static_opt::{bounds_in_force, j_act, lp_ranges, SolveOptions};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

#[allow(dead_code)]
#[path = "../tests/common/shared_fixtures.rs"]
mod shared_fixtures;

fn main() {
    divan::main();
}

struct Case {
    spec: ProblemSpec,
    frame: FrameData,
}

const OPTS: SolveOptions = SolveOptions {
    tolerance: 1e-10,
    max_iterations: 200,
    radius: None,
    ranges: true,
};

fn shared_bundle(name: &str) -> Option<PathBuf> {
    shared_fixtures::fixture(name).map(|p| p.join("bundle"))
}

fn load(label: &str) -> Option<Case> {
    let text = match label {
        "m18" => "schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n".to_string(),
        "m43" => format!(
            "schema_version = 1\n[inputs]\nbundle = \"{}\"\n[problem]\nmuscles = [\"*_r\"]\nexclude = [\"ercspn_r\", \"intobl_r\", \"extobl_r\"]\n",
            shared_bundle("gait2392_walk")?.display()
        ),
        "m92" => format!("schema_version = 1\n[inputs]\nbundle = \"{}\"\n", shared_bundle("gait2392_walk")?.display()),
        _ => return None,
    };
    let lc = LoadedConfig::from_str(&text, Path::new("bench.toml"), Path::new(".")).ok()?;
    let (inputs, spec) = musclespace::load::problem(&lc).ok()?;
    // A loading-response frame (about 15 % of the gait cycle).
    let k = spec.frames.len() * 15 / 100;
    let frame = spec.frame(&inputs, k);
    Some(Case { spec, frame })
}

fn case(label: &str) -> &'static Case {
    static CASES: OnceLock<Vec<(String, Case)>> = OnceLock::new();
    let all = CASES.get_or_init(|| {
        ["m18", "m43", "m92"]
            .iter()
            .filter_map(|l| load(l).map(|c| (l.to_string(), c)))
            .collect()
    });
    &all.iter().find(|(l, _)| l == label).expect("listed case").1
}

fn cases() -> Vec<&'static str> {
    let v: Vec<&str> = ["m18", "m43", "m92"]
        .into_iter()
        .filter(|l| load(l).is_some())
        .collect();
    if v.len() < 3 {
        eprintln!("note: ../shared/fixtures missing; benchmarking only {v:?}");
    }
    v
}

#[divan::bench(args = cases())]
fn j_act_qp(bencher: divan::Bencher, label: &str) {
    let c = case(label);
    bencher
        .counter(divan::counter::ItemsCount::new(1usize))
        .bench(|| j_act(&c.spec, &c.frame, &OPTS));
}

#[divan::bench(args = cases(), sample_count = 10, sample_size = 1)]
fn lp_ranges_2m(bencher: divan::Bencher, label: &str) {
    let c = case(label);
    let (x, _, _) = j_act(&c.spec, &c.frame, &OPTS);
    let (lo, hi) = bounds_in_force(&c.spec, &x, None);
    bencher
        .counter(divan::counter::ItemsCount::new(2 * c.spec.n_muscles()))
        .bench(|| lp_ranges(&c.spec, &c.frame, &lo, &hi, &OPTS).expect("feasible frame"));
}
