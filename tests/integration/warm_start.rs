//! Warm starts across frames (`[sampling] warm_start`): reproducible for any
//! thread count, the same draws as before when off, cold where a segment
//! begins or the frame before was skipped, a cold fallback where the
//! polytope jumped, the same per-frame means as cold runs within Monte Carlo
//! error, and clear refusals.

use crate::fixtures::{config, run_on_threads};
use musclespace::files::run::diagnostics_csv;
use musclespace::pipeline::sample::run;
use musclespace::progress::ProgressMode;
use std::path::Path;

const BASE: &str = "schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n";
const SAMPLING: &str = "[sampling]\nwalk = \"coordinate-hit-and-run\"\nsamples_per_frame = 2000\nchains_per_frame = 3\nseed = 21\n";

/// `starts.csv` rows: (frame, chain, start, lambda, burn-in).
fn starts(dir: &Path) -> Vec<(usize, u32, String, f64, u64)> {
    let text = std::fs::read_to_string(dir.join("starts.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("frame,time_s,chain,start,lambda,burn_in_steps")
    );
    lines
        .map(|l| {
            // The start may be a quoted cell with commas.
            let (head, rest) = l.split_at(l.find(',').unwrap());
            let f: Vec<&str> = rest[1..].splitn(3, ',').collect();
            let (start, tail) = match f[2].strip_prefix('"') {
                Some(q) => {
                    let end = q.find('"').unwrap();
                    (q[..end].to_string(), &q[end + 2..])
                }
                None => {
                    let (s, t) = f[2].split_at(f[2].find(',').unwrap());
                    (s.to_string(), &t[1..])
                }
            };
            let (lambda, burn) = tail.split_once(',').unwrap();
            (
                head.parse().unwrap(),
                f[1].parse().unwrap(),
                start,
                lambda.parse().unwrap(),
                burn.parse().unwrap(),
            )
        })
        .collect()
}

/// Warm runs (full box, a radius box that moves with J_act, and in rounds
/// under a stop rule) are byte-identical on 1 and 2 threads; segments start cold, later frames
/// warm with the shorter burn-in.
#[test]
fn warm_runs_are_thread_independent_and_start_as_documented() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, extra) in [
        ("full", ""),
        ("radius", "radius = 0.1\n"),
        (
            "stop rule",
            "stop = { ess_bulk = 100, first_round = 600 }\n",
        ),
    ] {
        let t = tmp.path().join(name.replace(' ', "_"));
        std::fs::create_dir_all(&t).unwrap();
        let lc = config(
            &format!("{BASE}[frames]\nstride = 3\n{SAMPLING}{extra}warm_start = {{ segment_frames = 4, burn_in = 86 }}\n[reduce]\njoints = [\"knee_r\"]\n"),
            &t,
        );
        run_on_threads(&lc, &t, &[1, 2]);
        let bytes = |p: &str| std::fs::read(t.join(p)).unwrap();
        for f in [
            "samples.mcap",
            "diagnostics.csv",
            "starts.csv",
            "reduced/joint_force_knee_r.csv",
        ] {
            assert!(
                bytes(&format!("t1/{f}")) == bytes(&format!("t2/{f}")),
                "{name}: {f} differs"
            );
        }
        let rows = starts(&t.join("t1"));
        // 51 frames at stride 3: positions 0..17, 3 chains each.
        assert_eq!(rows.len(), 17 * 3, "{name}");
        let frames: Vec<usize> = rows.iter().map(|r| r.0).step_by(3).collect();
        let (mut warm, mut fallback) = (0, 0);
        for (pos, &f) in frames.iter().enumerate() {
            for r in rows.iter().filter(|r| r.0 == f) {
                if pos % 4 == 0 {
                    assert_eq!(r.2, "cold", "{name}: frame {f} begins a segment");
                    assert!(r.3.is_nan() && r.4 > 1000, "{name}: cold burn-in {}", r.4);
                } else if r.2 == "warm" {
                    warm += 1;
                    assert_eq!(r.4, 86, "{name}: warm burn-in");
                    assert!(r.3 > 0.0 && r.3 <= 0.99 + 1e-12, "{name}: lambda {}", r.3);
                } else {
                    fallback += 1;
                    assert!(
                        r.2.starts_with("cold-fallback: the polytope moved (lambda_max"),
                        "{name}: {}",
                        r.2
                    );
                    assert!(r.3.is_nan() && r.4 > 1000);
                }
            }
        }
        // Carried to the moved box and projected back in, no start falls
        // back, not even where the radius box moves with J_act.
        assert_eq!((warm, fallback), (12 * 3, 0), "{name}");
        // Every draw feasible: the diagnostics' own checks.
        let diag = String::from_utf8(bytes("t1/diagnostics.csv")).unwrap();
        assert!(
            diag.lines()
                .skip(1)
                .all(|l| l.contains(",sampled,") || l.contains(",not_converged,")),
            "{name}"
        );
    }
}

/// Off, or segments of one frame, is today's sampling draw for draw; the
/// warm-start key only adds `starts.csv`.
#[test]
fn warm_start_off_or_one_frame_segments_change_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let frames = "[frames]\nstride = 10\n";
    let off = run(
        &config(&format!("{BASE}{frames}{SAMPLING}"), t),
        ProgressMode::None,
    )
    .unwrap();
    let one = run(
        &config(
            &format!("{BASE}{frames}{SAMPLING}warm_start = {{ segment_frames = 1 }}\n"),
            t,
        ),
        ProgressMode::None,
    )
    .unwrap();
    let on = run(
        &config(
            &format!("{BASE}{frames}{SAMPLING}warm_start = {{ segment_frames = 3 }}\n"),
            t,
        ),
        ProgressMode::None,
    )
    .unwrap();
    assert_eq!(diagnostics_csv(&off), diagnostics_csv(&one));
    assert_ne!(diagnostics_csv(&off), diagnostics_csv(&on));
    // A segment's first frame draws what a cold run draws.
    let rows = |csv: &str, f: &str| -> Vec<String> {
        csv.lines()
            .filter(|l| l.starts_with(&format!("{f},")))
            .map(String::from)
            .collect()
    };
    let (a, b) = (diagnostics_csv(&off), diagnostics_csv(&on));
    assert_eq!(rows(&a, "0"), rows(&b, "0"));
    assert_eq!(rows(&a, "30"), rows(&b, "30"));
    assert_ne!(rows(&a, "10"), rows(&b, "10"));
}

/// Warm and cold runs sample the same polytopes: per frame and muscle the
/// means agree within 5 combined Monte Carlo standard errors.
#[test]
fn warm_and_cold_means_agree_within_monte_carlo_error() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let frames = "[frames]\nstride = 5\n";
    let s = "[sampling]\nsamples_per_frame = 8000\nseed = 5\n";
    let cold = run(
        &config(&format!("{BASE}{frames}{s}"), t),
        ProgressMode::None,
    )
    .unwrap();
    let warm = run(
        &config(
            &format!("{BASE}{frames}{s}warm_start = {{ segment_frames = 11 }}\n"),
            t,
        ),
        ProgressMode::None,
    )
    .unwrap();
    let table = |csv: String| -> Vec<(String, f64, f64)> {
        csv.lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (
                    format!("{},{}", f[0], f[2]),
                    f[3].parse().unwrap(),
                    f[4].parse().unwrap(),
                )
            })
            .collect()
    };
    let (c, w) = (table(diagnostics_csv(&cold)), table(diagnostics_csv(&warm)));
    assert_eq!(c.len(), w.len());
    let mut worst: f64 = 0.0;
    for (a, b) in c.iter().zip(&w) {
        assert_eq!(a.0, b.0);
        let se = (a.2 * a.2 + b.2 * b.2).sqrt();
        if se > 0.0 {
            worst = worst.max((a.1 - b.1).abs() / se);
        }
    }
    eprintln!(
        "largest |warm - cold| / SE over {} (frame, muscle): {worst:.2}",
        c.len()
    );
    assert!(worst < 5.0, "warm and cold means differ by {worst:.2} SE");
}

/// A frame after a skipped one starts cold, with the reason.
#[test]
fn the_frame_after_a_skipped_one_starts_cold() {
    let tmp = tempfile::tempdir().unwrap();
    // Frame 1 asks the full 120 N·m: its polytope is a point (skipped).
    crate::closed_form::tiny_bundle(
        tmp.path(),
        &[0.05, 0.04, 0.03],
        &[1000.0, 1000.0, 1000.0],
        &[30.0, 120.0, 30.0, 40.0],
    );
    let lc = config(
        "schema_version = 1\n[inputs]\nbundle = \".\"\n[actuators]\nmuscle_bounds = [0.0, 1.0]\nreserves = \"none\"\n[sampling]\nwalk = \"hit-and-run\"\nsamples_per_frame = 100\nchains_per_frame = 2\nseed = 3\nwarm_start = { segment_frames = 4 }\n",
        tmp.path(),
    );
    let dir = tmp.path().join("out");
    musclespace::commands::run::run_to_dir(&lc, &dir, ProgressMode::None).unwrap();
    let rows = starts(&dir);
    let by_frame = |f: usize| -> Vec<String> {
        rows.iter()
            .filter(|r| r.0 == f)
            .map(|r| r.2.clone())
            .collect()
    };
    assert_eq!(by_frame(0), ["cold", "cold"]);
    assert!(by_frame(1).is_empty(), "frame 1 is skipped");
    assert_eq!(
        by_frame(2),
        ["cold-fallback: the frame before was not sampled"; 2]
    );
    assert_eq!(by_frame(3), ["warm", "warm"]);
}

/// A shard or selection that cuts a segment is refused, naming the key.
#[test]
fn cutting_a_segment_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let lc = config(
        &format!("{BASE}[frames]\nstride = 10\n{SAMPLING}warm_start = {{ segment_frames = 2 }}\n"),
        tmp.path(),
    );
    let spec = musclespace::pipeline::RunPlan::from_config(&lc, &Default::default()).unwrap();
    let Err(err) = musclespace::files::run::compute_into(
        &spec,
        1..3,
        0..3,
        false,
        &tmp.path().join("shard"),
        ProgressMode::None,
    ) else {
        panic!("a shard cutting a segment ran");
    };
    let msg = format!("{err:#}");
    assert!(
        msg.contains("sampling.warm_start")
            && msg.contains("frame position 1")
            && msg.contains("select whole segments"),
        "{msg}"
    );
    // Whole segments are fine.
    let ok = musclespace::files::run::compute_into(
        &spec,
        2..4,
        0..3,
        false,
        &tmp.path().join("ok"),
        ProgressMode::None,
    );
    assert!(ok.is_ok(), "whole segments run");
}
