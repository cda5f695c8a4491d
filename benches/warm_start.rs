//! How long the start's transient lasts at a frame after the first: warm
//! starts (each chain from its last draw in the frame before) against every
//! chain from the Chebyshev centre and against dispersed starts.
//!
//! Frames are taken in pairs (warm segments of 2 frames): the first of a
//! pair starts cold with the default burn-in, so a warm chain enters the
//! second from a stationary point of the frame before, as it does in a run
//! (where it has drawn its share of the frame's samples first). Only the
//! second frames of the pairs are measured, for every start. An ensemble of
//! 256 chains per frame runs burn-in B and emits one draw each; per muscle,
//! the ensemble's mean is compared with a long reference run of the frame
//! (16 chains, dispersed starts, default burn-in):
//! `z = (mean − μ_ref) / √(σ²/256 + mcse_ref²)`. The largest |z| over the
//! muscles and the measured frames says whether the start is still
//! visible; the burn-in needed is the smallest B of the grid from which on
//! it stays below 5 (over ~400 (muscle, frame) pairs a stationary start
//! exceeds that with probability ~2e-4 per point, under 1 % over a grid).
//!
//! Run: `cargo bench --bench warm_start -- [--walk coordinate-hit-and-run |
//! billiard] [--radius 0.1] [--modes warm,chebyshev,dispersed]
//! [--out results/warm_start/transient_<...>.csv]`
//! (gait2392's right leg, frames 0.80-1.06 s, from ../shared). Under `cargo
//! test` it runs once at a tiny size on the built-in example.

use musclespace::config::LoadedConfig;
use musclespace::error::Result;
use musclespace::pipeline::sample::{sample, DrawWriter, FrameRun, RunTargets};
use musclespace::pipeline::RunPlan;
use musclespace::progress::ProgressMode;
use musclespace::stream::Precision;
use std::collections::BTreeMap;

#[allow(dead_code)]
#[path = "../tests/common/shared_fixtures.rs"]
mod shared_fixtures;

const ENSEMBLE: u32 = 256;
const Z_MAX: f64 = 5.0;

/// Per frame: the count, Σx and Σx² of every muscle over every draw.
struct Moments {
    muscles: usize,
    cols: usize,
    sums: BTreeMap<usize, (u64, Vec<f64>, Vec<f64>)>,
}

impl DrawWriter for Moments {
    fn write_batch(&mut self, f: usize, _: usize, _: u64, rows: &[f64]) -> Result<()> {
        let m = self.muscles;
        let e = self
            .sums
            .entry(f)
            .or_insert_with(|| (0, vec![0.0; m], vec![0.0; m]));
        for row in rows.chunks_exact(self.cols) {
            e.0 += 1;
            for i in 0..m {
                e.1[i] += row[i];
                e.2[i] += row[i] * row[i];
            }
        }
        Ok(())
    }
}

impl Moments {
    fn mean_sd(&self, f: usize) -> (Vec<f64>, Vec<f64>) {
        let (n, s, s2) = &self.sums[&f];
        let n = *n as f64;
        let mean: Vec<f64> = s.iter().map(|v| v / n).collect();
        let sd = s2
            .iter()
            .zip(&mean)
            .map(|(q, mu)| ((q / n - mu * mu) * n / (n - 1.0).max(1.0)).max(0.0).sqrt())
            .collect();
        (mean, sd)
    }
}

struct Setup {
    base: String,
    walk: String,
    dir: std::path::PathBuf,
}

/// Runs `sampling` (TOML lines of `[sampling]`) on the setup's frames; the
/// moments of every frame's draws, and each frame's MCSE of the mean.
fn run(setup: &Setup, sampling: &str) -> (Moments, BTreeMap<usize, Vec<f64>>) {
    let text = format!(
        "{}[sampling]\nwalk = \"{}\"\nseed = 2026\n{sampling}\n[output]\nstore_samples = false\nplots = false\n",
        setup.base, setup.walk
    );
    let lc = LoadedConfig::from_str(&text, &setup.dir.join("bench.toml"), &setup.dir).unwrap();
    let spec = RunPlan::from_config(&lc, &Default::default()).unwrap();
    let solved = musclespace::pipeline::solve(&spec.solve(), ProgressMode::None).unwrap();
    let mut mo = Moments {
        muscles: solved.spec.muscle_names.len(),
        cols: solved.spec.n_actuators(),
        sums: BTreeMap::new(),
    };
    let out = sample(
        &spec,
        solved,
        ProgressMode::None,
        RunTargets {
            frames: None,
            reduction: None,
            writer: Some(&mut mo),
            precision: Precision::F64,
        },
    )
    .unwrap();
    let mut mcse = BTreeMap::new();
    for (k, fr) in out.frames.iter().enumerate() {
        if let FrameRun::Sampled { diagnostics, .. } = fr {
            mcse.insert(out.solved.spec.frames[k], diagnostics.mcse_mean.clone());
        }
    }
    (mo, mcse)
}

/// Largest |z| over the muscles and the frames after the first.
fn max_z(ens: &Moments, reference: &Moments, mcse: &BTreeMap<usize, Vec<f64>>) -> f64 {
    let frames: Vec<usize> = ens.sums.keys().copied().collect();
    let mut worst: f64 = 0.0;
    // The second frame of each warm pair (see the module comment).
    for &f in frames.iter().skip(1).step_by(2) {
        let (mean, _) = ens.mean_sd(f);
        let (mu, sd) = reference.mean_sd(f);
        let n = ens.sums[&f].0 as f64;
        for i in 0..mean.len() {
            // A muscle fixed by the equalities has nothing to compare.
            if !(sd[i] > 1e-9) {
                continue;
            }
            let se = (sd[i] * sd[i] / n + mcse[&f][i] * mcse[&f][i]).sqrt();
            worst = worst.max((mean[i] - mu[i]).abs() / se);
        }
    }
    worst
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let full = args.iter().any(|a| a == "--bench");
    let arg = |k: &str| {
        args.iter()
            .position(|a| a == k)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let walk = arg("--walk").unwrap_or_else(|| "coordinate-hit-and-run".into());
    let radius = arg("--radius")
        .map(|r| format!("radius = {r}\n"))
        .unwrap_or_default();
    let tmp = tempfile::tempdir().unwrap();
    let (base, grid, d_unit): (String, Vec<u64>, bool) = if full {
        let fixture = shared_fixtures::fixture("gait2392_walk")
            .expect("the full bench needs the gait2392_walk fixture")
            .join("bundle");
        let base = format!(
            "schema_version = 1\n[inputs]\nbundle = \"{}\"\n[frames]\nstart_s = 0.80\nend_s = 1.06\n[problem]\nmuscles = [\"*_r\"]\nexclude = [\"ercspn_r\", \"intobl_r\", \"extobl_r\"]\n[actuators]\nmuscle_bounds = [0.0, 1.0]\n",
            fixture.display()
        );
        let grid = if walk == "billiard" {
            vec![0, 1, 2, 3, 4, 5, 6, 8, 10, 20, 50, 100, 200, 860]
        } else {
            vec![0, 1, 2, 3, 4, 5, 6, 8, 10, 15, 20, 50, 100, 200, 500, 1000]
        };
        (base, grid, walk != "billiard")
    } else {
        let base = "schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.66\n".to_string();
        (base, vec![0, 10], walk != "billiard")
    };
    let setup = Setup {
        base,
        walk: walk.clone(),
        dir: tmp.path().to_path_buf(),
    };
    let t0 = std::time::Instant::now();
    let ref_draws = if full { 16 * 5000 } else { 4 * 500 };
    let (reference, mcse) = run(
        &setup,
        &format!("chains_per_frame = 16\nsamples_per_frame = {ref_draws}\n{radius}"),
    );
    // d from the reference's first frame (the same for every frame here).
    let d = {
        let lc = LoadedConfig::from_str(
            &format!("{}[sampling]\nseed = 1\n{radius}", setup.base),
            &setup.dir.join("d.toml"),
            &setup.dir,
        )
        .unwrap();
        let spec = RunPlan::from_config(&lc, &Default::default()).unwrap();
        let solved = musclespace::pipeline::solve(&spec.solve(), ProgressMode::None).unwrap();
        musclespace::pipeline::sample::prepare(&solved, spec.sampling(), 0)
            .unwrap()
            .basis
            .dim as u64
    };
    let unit = if d_unit { "sweeps" } else { "trajectories" };
    println!(
        "walk {walk}, {}, d = {d}, {} frames ({} measured), ensemble of {ENSEMBLE} chains x 1 draw, reference {ref_draws} draws per frame ({:.1} s)",
        if radius.is_empty() { "full box".to_string() } else { radius.trim().to_string() },
        reference.sums.len(),
        reference.sums.len() / 2,
        t0.elapsed().as_secs_f64()
    );
    let mut rows = Vec::new();
    let mut needed = Vec::new();
    let modes = arg("--modes").unwrap_or_else(|| "warm,chebyshev,dispersed".into());
    for mode in modes.split(',') {
        let mut pts = Vec::new();
        for &b in &grid {
            let steps = if d_unit { b * d } else { b };
            let start = match mode {
                "warm" => format!("warm_start = {{ segment_frames = 2, burn_in = {steps} }}\n"),
                m => format!("start = \"{m}\"\nburn_in = {steps}\n"),
            };
            let t = std::time::Instant::now();
            let (ens, _) = run(
                &setup,
                &format!("chains_per_frame = {ENSEMBLE}\nsamples_per_frame = {ENSEMBLE}\nthin = 1\n{radius}{start}"),
            );
            let z = max_z(&ens, &reference, &mcse);
            println!(
                "{mode:10} burn-in {b:5} {unit} ({steps:6} steps): max |z| {z:7.2}  ({:.1} s)",
                t.elapsed().as_secs_f64()
            );
            rows.push(format!(
                "{walk},{},{d},{mode},{b},{steps},{z:.3}",
                radius.trim().trim_start_matches("radius = ")
            ));
            pts.push((b, z));
        }
        // Smallest grid value from which on every |z| stays below Z_MAX.
        let mut need = None;
        for &(b, z) in pts.iter().rev() {
            if z >= Z_MAX {
                break;
            }
            need = Some(b);
        }
        needed.push((mode, need));
    }
    for (mode, need) in &needed {
        match need {
            Some(b) => {
                println!("burn-in needed (max |z| < {Z_MAX} from there on), {mode}: {b} {unit}")
            }
            None => println!(
                "burn-in needed, {mode}: more than the grid's {} {unit}",
                grid.last().unwrap()
            ),
        }
    }
    if let Some(out) = arg("--out") {
        let mut text =
            format!("walk,radius,d,start,burn_in_{unit},burn_in_steps,max_abs_z_later_frames\n");
        for r in &rows {
            text.push_str(r);
            text.push('\n');
        }
        std::fs::write(&out, text).unwrap();
        println!("wrote {out}");
    }
}
