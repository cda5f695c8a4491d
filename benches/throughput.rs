//! Throughput of the sample stream at m = 43 (gait2392 right leg) and 92
//! (gait2392, all muscles), radius 0.1, hit-and-run at the default thinning
//! (10): samples/s for sampling alone, writing alone (MCAP, default options)
//! and both (a chain streaming into the writer). Needs ../shared/fixtures.
//! Run: `cargo bench --bench throughput`. Under `cargo test` each runs once.

use musclespace::config::LoadedConfig;
use musclespace::pipeline::sample::{prepare, Prepared};
use musclespace::progress::ProgressMode;
use musclespace::stream::{Precision, RunMetadata, SampleWriter, WriterOptions};
use musclespace_samplers::{run_chain, stream, ChainConfig, CollectSink, SampleSink, Walk};
use std::path::Path;
use std::sync::OnceLock;

#[allow(dead_code)]
#[path = "../tests/common/shared_fixtures.rs"]
mod shared_fixtures;

fn main() {
    divan::main();
}

const DRAWS: u64 = 20_000;
const THIN: u64 = 10;

fn load(label: &str) -> Option<Prepared> {
    let bundle = shared_fixtures::fixture("gait2392_walk")?.join("bundle");
    let select = match label {
        "m43" => "muscles = [\"*_r\"]\nexclude = [\"ercspn_r\", \"intobl_r\", \"extobl_r\"]\n",
        _ => "muscles = [\"*\"]\n",
    };
    let text = format!(
        "schema_version = 1\n[inputs]\nbundle = \"{}\"\n[frames]\nstart_s = 0.85\nend_s = 0.86\n[problem]\n{select}[actuators]\nmuscle_bounds = [0.0, 1.0]\nreserves = \"none\"\n[sampling]\nwalk = \"hit-and-run\"\nsamples_per_frame = 4\nseed = 5\nradius = 0.1\n",
        bundle.display()
    );
    let lc = LoadedConfig::from_str(&text, Path::new("bench.toml"), Path::new(".")).ok()?;
    let solved = musclespace::commands::solve::solve(&lc, ProgressMode::None).ok()?;
    let plan = musclespace::pipeline::RunPlan::from_config(&lc, &Default::default()).ok()?;
    prepare(&solved, plan.sampling(), 0).ok()
}

fn case(label: &str) -> &'static Prepared {
    static CASES: OnceLock<Vec<(String, Prepared)>> = OnceLock::new();
    let all = CASES.get_or_init(|| {
        ["m43", "m92"]
            .iter()
            .filter_map(|l| load(l).map(|p| (l.to_string(), p)))
            .collect()
    });
    &all.iter().find(|(l, _)| l == label).expect("listed case").1
}

fn cases() -> Vec<&'static str> {
    let v: Vec<&str> = ["m43", "m92"]
        .into_iter()
        .filter(|l| load(l).is_some())
        .collect();
    if v.is_empty() {
        eprintln!("note: ../shared/fixtures missing; nothing to benchmark");
    }
    v
}

fn cfg() -> ChainConfig {
    ChainConfig::new(Walk::HitAndRun { rounding: false }, DRAWS, THIN, 0)
}

fn meta(m: usize) -> RunMetadata {
    RunMetadata {
        schema_version: musclespace::stream::SCHEMA_VERSION,
        config_toml: String::new(),
        seed: 5,
        crate_versions: Default::default(),
        inputs_hash: String::new(),
        actuator_names: (0..m).map(|i| format!("a{i}")).collect(),
        n_muscles: m,
        coordinate_names: vec![],
        frame_indices: vec![0],
        frame_times_s: vec![0.0],
        units: Default::default(),
        precision: Precision::F32,
        extra: Default::default(),
    }
}

struct Count(u64);
impl SampleSink for Count {
    type Error = std::convert::Infallible;
    fn batch(&mut self, _: usize, _: usize, _: u64, s: &[f64]) -> Result<bool, Self::Error> {
        self.0 += s.len() as u64;
        Ok(true)
    }
}

struct Streaming<'a>(&'a mut SampleWriter);
impl SampleSink for Streaming<'_> {
    type Error = musclespace::error::Error;
    fn batch(&mut self, f: usize, c: usize, first: u64, s: &[f64]) -> Result<bool, Self::Error> {
        self.0.write_batch(f, c, first, s)?;
        Ok(true)
    }
}

#[divan::bench(args = cases(), sample_count = 5, sample_size = 1)]
fn sampling_alone(bencher: divan::Bencher, label: &str) {
    let p = case(label);
    bencher
        .counter(divan::counter::ItemsCount::new(DRAWS))
        .bench(|| {
            let mut sink = Count(0);
            run_chain(
                &p.problem,
                &p.basis,
                &p.starts[0],
                &cfg(),
                &mut stream(5, 0, 0),
                0,
                0,
                &mut sink,
            )
            .unwrap();
            sink.0
        });
}

#[divan::bench(args = cases(), sample_count = 5, sample_size = 1)]
fn writing_alone(bencher: divan::Bencher, label: &str) {
    let p = case(label);
    let mut draws = CollectSink::default();
    let c = ChainConfig {
        batch: 256,
        ..cfg()
    };
    run_chain(
        &p.problem,
        &p.basis,
        &p.starts[0],
        &c,
        &mut stream(5, 0, 0),
        0,
        0,
        &mut draws,
    )
    .unwrap();
    let m = p.problem.n_cols;
    let dir = tempfile::tempdir().unwrap();
    bencher
        .counter(divan::counter::ItemsCount::new(DRAWS))
        .bench(|| {
            let mut w = SampleWriter::create(
                &dir.path().join("w.mcap"),
                &meta(m),
                &WriterOptions::default(),
            )
            .unwrap();
            for (i, rows) in draws.samples.chunks(256 * m).enumerate() {
                w.write_batch(0, 0, (i * 256) as u64, rows).unwrap();
            }
            w.finish().unwrap();
        });
}

#[divan::bench(args = cases(), sample_count = 5, sample_size = 1)]
fn sampling_and_writing(bencher: divan::Bencher, label: &str) {
    let p = case(label);
    let m = p.problem.n_cols;
    let dir = tempfile::tempdir().unwrap();
    bencher
        .counter(divan::counter::ItemsCount::new(DRAWS))
        .bench(|| {
            let mut w = SampleWriter::create(
                &dir.path().join("b.mcap"),
                &meta(m),
                &WriterOptions::default(),
            )
            .unwrap();
            run_chain(
                &p.problem,
                &p.basis,
                &p.starts[0],
                &cfg(),
                &mut stream(5, 0, 0),
                0,
                0,
                &mut Streaming(&mut w),
            )
            .unwrap();
            w.finish().unwrap();
        });
}
