//! Sampling through the engine: the three walks agree on a real frame;
//! output is independent of thread count and of how frames are split.

use crate::fixtures::{bundle_config, config, fixture};
use musclespace::commands::solve::solve;
use musclespace::config::WalkKind;
use musclespace::files::run::diagnostics_csv;
use musclespace::pipeline::sample::{prepare, run, walk_of};
use musclespace::progress::ProgressMode;
use musclespace_samplers::{run_tasks, ChainConfig, CollectSink, Task};

/// Per-coordinate mean and batch-means standard error over several chains.
fn mean_and_se(chains: &[Vec<f64>], m: usize, batches_per_chain: usize) -> (Vec<f64>, Vec<f64>) {
    let mut means = Vec::new();
    for c in chains {
        let n = c.len() / m;
        let b = n / batches_per_chain;
        for k in 0..batches_per_chain {
            let rows = &c[k * b * m..(k + 1) * b * m];
            let mut mu = vec![0.0; m];
            for r in rows.chunks_exact(m) {
                for i in 0..m {
                    mu[i] += r[i] / b as f64;
                }
            }
            means.push(mu);
        }
    }
    let nb = means.len() as f64;
    let mean: Vec<f64> = (0..m)
        .map(|i| means.iter().map(|v| v[i]).sum::<f64>() / nb)
        .collect();
    let se = (0..m)
        .map(|i| {
            (means.iter().map(|v| (v[i] - mean[i]).powi(2)).sum::<f64>() / (nb - 1.0) / nb).sqrt()
        })
        .collect();
    (mean, se)
}

#[test]
fn every_walk_agrees_on_a_real_gait2392_frame() {
    let Some(dir) = fixture("gait2392_walk") else {
        return;
    };
    let mut per_walk = Vec::new();
    for walk in [
        "hit-and-run",
        "coordinate-hit-and-run",
        "random-walk",
        "billiard",
    ] {
        // Mid-stance frame, right leg, 0.1 activation radius.
        let lc = bundle_config(
            &dir,
            &format!(
                "[frames]\nstart_s = 0.85\nend_s = 0.86\n[problem]\nmuscles = [\"*_r\"]\nexclude = [\"ercspn_r\", \"intobl_r\", \"extobl_r\"]\n[sampling]\nwalk = \"{walk}\"\nsamples_per_frame = 4\nseed = 7\nradius = 0.1\n"
            ),
        );
        let plan = musclespace::pipeline::RunPlan::from_config(&lc, &Default::default()).unwrap();
        let s = plan.sampling();
        let solved = solve(&lc, ProgressMode::None).unwrap();
        assert_eq!(solved.solutions.len(), 1);
        let p = prepare(&solved, s, 0).expect("frame samples");
        let m = p.problem.n_cols;
        let (n, thin) = match s.walk() {
            WalkKind::RandomWalk => (20_000, 200),
            WalkKind::Billiard => (20_000, 1),
            _ => (20_000, 20),
        };
        let cfg = ChainConfig::new(walk_of(s, p.basis.dim), n, thin, 20_000);
        let tasks: Vec<Task> = (0..4)
            .map(|c| Task {
                frame_idx: 0,
                chain_idx: c,
                problem: &p.problem,
                basis: &p.basis,
                start: &p.starts[c],
                cfg: &cfg,
            })
            .collect();
        let out = run_tasks(&tasks, s.seed(), |_, _| CollectSink::default());
        let chains: Vec<Vec<f64>> = out.into_iter().map(|o| o.sink.samples).collect();
        for c in &chains {
            for x in c.chunks_exact(m) {
                assert!(p.problem.is_feasible(x));
            }
        }
        per_walk.push((walk, mean_and_se(&chains, m, 20), m));
    }
    let m = per_walk[0].2;
    let mut worst = 0.0f64;
    let n_walks = per_walk.len();
    for a in 0..n_walks {
        for b in a + 1..n_walks {
            let ((wa, (ma, sa), _), (wb, (mb, sb), _)) = (&per_walk[a], &per_walk[b]);
            for i in 0..m {
                let z = (ma[i] - mb[i]).abs() / (sa[i].powi(2) + sb[i].powi(2)).sqrt().max(1e-12);
                worst = worst.max(z);
                assert!(
                    z < 5.0,
                    "{wa} vs {wb}, actuator {i}: means {} vs {} (z = {z:.2})",
                    ma[i],
                    mb[i]
                );
            }
        }
    }
    eprintln!("three walks on gait2392 t=0.85 s, {m} actuators: largest |mean difference| = {worst:.2} standard errors");
}

const SAMPLING: &str = "[sampling]\nwalk = \"hit-and-run\"\nsamples_per_frame = 2001\nchains_per_frame = 3\nthin = 3\nburn_in = 500\nseed = 42\n";

#[test]
fn diagnostics_identical_for_1_and_2_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let lc = config(&format!("schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nstride = 5\n{SAMPLING}"), tmp.path());
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| run(&lc, ProgressMode::None).unwrap());
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap()
        .install(|| run(&lc, ProgressMode::None).unwrap());
    assert_eq!(diagnostics_csv(&one), diagnostics_csv(&two));
}

#[test]
fn frames_split_in_two_runs_equal_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let base = "schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n";
    let whole = run(
        &config(
            &format!("{base}[frames]\nend_s = 0.9\n{SAMPLING}"),
            tmp.path(),
        ),
        ProgressMode::None,
    )
    .unwrap();
    let a = run(
        &config(
            &format!("{base}[frames]\nend_s = 0.75\n{SAMPLING}"),
            tmp.path(),
        ),
        ProgressMode::None,
    )
    .unwrap();
    let b = run(
        &config(
            &format!("{base}[frames]\nstart_s = 0.76\nend_s = 0.9\n{SAMPLING}"),
            tmp.path(),
        ),
        ProgressMode::None,
    )
    .unwrap();
    let csv = diagnostics_csv(&whole);
    let (ca, cb) = (diagnostics_csv(&a), diagnostics_csv(&b));
    let merged = format!("{ca}{}", cb.split_once('\n').unwrap().1);
    assert!(a.frames.len() >= 2 && b.frames.len() >= 2);
    assert_eq!(csv, merged);
}

#[test]
fn frame_without_interior_is_skipped_and_reported() {
    let tmp = tempfile::tempdir().unwrap();
    // Max moment is (0.05 + 0.04 + 0.03)·1000 = 120 N·m: frame 1 asks exactly that,
    // so its polytope is a single point (every muscle at 1).
    crate::closed_form::tiny_bundle(
        tmp.path(),
        &[0.05, 0.04, 0.03],
        &[1000.0, 1000.0, 1000.0],
        &[30.0, 120.0],
    );
    let lc = config(
        "schema_version = 1\n[inputs]\nbundle = \".\"\n[actuators]\nmuscle_bounds = [0.0, 1.0]\nreserves = \"none\"\n[sampling]\nwalk = \"hit-and-run\"\nsamples_per_frame = 100\nseed = 3\n",
        tmp.path(),
    );
    let out = run(&lc, ProgressMode::None).unwrap();
    assert!(matches!(
        out.frames[0],
        musclespace::pipeline::sample::FrameRun::Sampled { .. }
    ));
    match &out.frames[1] {
        musclespace::pipeline::sample::FrameRun::Skipped(why) => {
            assert!(
                matches!(
                    why,
                    musclespace::pipeline::sample::SkipReason::NoInterior(_)
                ),
                "{why}"
            )
        }
        other => panic!("expected a skipped frame, got {other:?}"),
    }
    let csv = diagnostics_csv(&out);
    assert!(
        csv.lines()
            .any(|l| l.starts_with("1,") && l.contains("interior")),
        "{csv}"
    );
}

/// Dispersed starts give split-R-hat its power: a deliberately short run
/// (no burn-in, 200 draws, no thinning) is flagged, and the defaults on the
/// same frames converge by the stated targets.
#[test]
fn short_runs_are_flagged_and_the_defaults_converge() {
    use musclespace::pipeline::sample::FrameRun;
    use musclespace::pipeline::verdict::{FrameVerdict, RHAT_MAX};
    let base =
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nstart_s = 1.0\nend_s = 1.1\n";
    let tmp = tempfile::tempdir().unwrap();
    let verdicts = |extra: &str| -> Vec<FrameVerdict> {
        let lc = config(&format!("{base}[sampling]\nseed = 7\n{extra}"), tmp.path());
        let out = run(&lc, ProgressMode::None).unwrap();
        out.frames
            .iter()
            .map(|f| match f {
                FrameRun::Sampled {
                    diagnostics,
                    reports,
                    ..
                } => FrameVerdict::of(diagnostics, reports),
                FrameRun::Skipped(why) => panic!("skipped: {why}"),
            })
            .collect()
    };
    let short = verdicts("samples_per_frame = 200\nthin = 1\nburn_in = 0\n");
    assert!(short.len() >= 3);
    for v in &short {
        assert!(
            v.max_rhat > RHAT_MAX,
            "a 200-draw run from dispersed starts passed: {v:?}"
        );
        assert!(!v.converged());
    }
    for v in verdicts("") {
        assert!(v.converged(), "defaults did not converge: {v:?}");
        assert_eq!(v.residual_failures, 0);
        assert_eq!(v.max_bound_violation, 0.0);
    }
}

/// The minimal config (`[inputs]` plus `[sampling] seed = 1`) runs.
#[test]
fn the_minimal_config_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let lc = config(
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.65\n[sampling]\nseed = 1\n",
        tmp.path(),
    );
    let out = run(&lc, ProgressMode::None).unwrap();
    assert!(matches!(
        out.frames[0],
        musclespace::pipeline::sample::FrameRun::Sampled { .. }
    ));
}

/// `sampling.tilt = β` on a real frame: `auto` runs exact HMC,
/// every draw stays feasible, and the draws move toward J_act as β grows
/// (the mean's distance to J_act, and J at the mean, fall); β = 0 is the
/// uniform run. A walk without a tilted kernel is refused, naming the key.
#[test]
fn tilt_draws_toward_j_act_as_beta_grows() {
    use musclespace::pipeline::sample::FrameRun;
    let tmp = tempfile::tempdir().unwrap();
    let where_ = std::cell::RefCell::new(Vec::new());
    let run_beta = |beta: f64| {
        let lc = config(
            &format!(
                "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nstride = 25\n\
                 [sampling]\nseed = 3\nsamples_per_frame = 2000\ntilt = {beta:?}\n"
            ),
            tmp.path(),
        );
        let out = run(&lc, ProgressMode::None).unwrap();
        out.frames
            .iter()
            .enumerate()
            .map(|(k, f)| match f {
                FrameRun::Sampled {
                    diagnostics,
                    walk,
                    reports,
                    mean_j,
                    mean_distance,
                    ..
                } => {
                    // Where the draws sit: J and the distance fall with β.
                    where_.borrow_mut().push((k, *mean_j, *mean_distance));
                    assert_eq!(
                        walk.name(),
                        if beta > 0.0 { "exact-hmc" } else { "billiard" }
                    );
                    assert!(reports
                        .iter()
                        .all(|r| r.residual_failures == 0 && r.max_bound_violation <= 0.0));
                    let a = &out.solved.solutions[k].activation;
                    diagnostics
                        .mean
                        .iter()
                        .zip(a)
                        .map(|(m, x)| (m - x) * (m - x))
                        .sum::<f64>()
                        .sqrt()
                }
                FrameRun::Skipped(why) => panic!("frame {k} skipped: {why}"),
            })
            .collect::<Vec<f64>>()
    };
    // Measured: ~1.5, 0.44, 0.10 (seed 3); the mean of 2000 correlated
    // draws is good to a few hundredths here.
    let (d0, d1, d2) = (run_beta(0.0), run_beta(10.0), run_beta(100.0));
    for k in 0..d0.len() {
        assert!(
            d1[k] < 0.8 * d0[k] && d2[k] < 0.5 * d1[k],
            "frame {k}: {} {} {}",
            d0[k],
            d1[k],
            d2[k]
        );
        let w: Vec<(f64, f64)> = where_
            .borrow()
            .iter()
            .filter(|r| r.0 == k)
            .map(|r| (r.1, r.2))
            .collect();
        assert_eq!(w.len(), 3);
        assert!(
            w[0].0 > w[1].0 && w[1].0 > w[2].0,
            "frame {k}: mean J {w:?}"
        );
        assert!(
            w[0].1 > w[1].1 && w[1].1 > w[2].1,
            "frame {k}: mean distance {w:?}"
        );
    }
    let bad = musclespace::config::LoadedConfig::from_str(
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[sampling]\nseed = 1\nwalk = \"billiard\"\ntilt = 5.0\n",
        &tmp.path().join("c.toml"),
        tmp.path(),
    );
    let e = bad
        .err()
        .expect("billiard with a tilt is refused")
        .to_string();
    assert!(
        e.contains("sampling.tilt") && e.contains("coordinate"),
        "{e}"
    );
    // Exact HMC samples a tilted target only.
    let e = musclespace::config::LoadedConfig::from_str(
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[sampling]\nseed = 1\nwalk = \"exact-hmc\"\n",
        &tmp.path().join("c.toml"),
        tmp.path(),
    )
    .err()
    .expect("exact HMC without a tilt is refused")
    .to_string();
    assert!(e.contains("sampling.walk") && e.contains("tilt"), "{e}");
}
