//! Reducers and plots on in-memory synthetic draws: statistics equal direct
//! computations, merging shards equals one reducer exactly, Met_close /
//! J_met / RMSE / R² on constructed cases, convergence prefixes, plot files.

use musclespace::plot;
use musclespace::reducers::write::{self, RatioRef};
use musclespace::reducers::{
    fit_metrics, r_squared, rmse, DistanceBins, FrameContext, FrameReducer, JointMap, ReduceConfig,
    Reduction, Tables,
};
use musclespace_samplers::{splitmix64, SampleSink};
use std::sync::Arc;

/// Uniform on [0, 1) from (seed, k).
fn unif(seed: u64, k: u64) -> f64 {
    (splitmix64(seed ^ splitmix64(k)) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// 3 muscles + 1 reserve; muscle 2 has a zero-width LP range.
fn ctx3(frame_idx: usize, measured_force_n: Option<f64>) -> FrameContext {
    FrameContext {
        frame_idx,
        time_s: 0.01 * frame_idx as f64,
        n_muscles: 3,
        n_cols: 4,
        muscle_names: vec!["vas".into(), "gmax".into(), "sol".into()],
        reserve_names: vec!["knee_reserve".into()],
        j_act: vec![0.2, 0.3, 0.4],
        range_min: vec![0.0, 0.1, 0.4],
        range_max: vec![0.5, 0.9, 0.4],
        box_lo: vec![0.0, 0.0, 0.0],
        box_hi: vec![1.0, 1.0, 1.0],
        max_force_n: vec![1000.0, 2000.0, 500.0],
        joints: vec![
            JointMap {
                name: "knee".into(),
                f0: [10.0, -700.0, 5.0],
                g: vec![
                    0.1, 0.0, 0.2, //
                    -1.0, -0.5, -2.0, //
                    0.0, 0.05, 0.0,
                ],
            },
            JointMap {
                name: "hip r".into(),
                f0: [0.0, -300.0, 0.0],
                g: vec![0.0, 0.0, 0.0, -0.3, -1.0, 0.0, 0.0, 0.0, 0.1],
            },
        ],
        body_weight_n: 700.0,
        measured_force_n,
    }
}

/// Draws of (frame, chain): `n` rows of 4 columns, muscles in [0, 0.6).
fn draws(seed: u64, frame: usize, chain: usize, n: usize) -> Vec<f64> {
    let s = seed ^ ((frame as u64) << 32) ^ (chain as u64) << 48;
    (0..n * 4)
        .map(|k| {
            if k % 4 == 2 {
                0.4
            } else {
                0.6 * unif(s, k as u64)
            }
        })
        .collect()
}

/// Feeds `data` to `sink` in batches of `batch` rows.
fn feed(sink: &mut impl SampleSink, frame: usize, chain: usize, data: &[f64], batch: usize) {
    for (b, rows) in data.chunks(4 * batch).enumerate() {
        let _ = sink.batch(frame, chain, (b * batch) as u64, rows);
    }
}

fn norm3(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn small_cfg() -> ReduceConfig {
    ReduceConfig {
        checkpoints: vec![100, 300, 800],
        ..ReduceConfig::new(2)
    }
}

#[test]
fn ranges_and_distances_equal_direct_computation() {
    let cfg = Arc::new(small_cfg());
    let ctx = Arc::new(ctx3(0, None));
    let mut r = FrameReducer::new(ctx.clone(), cfg).unwrap();
    let mut all = Vec::new();
    for c in 0..2 {
        let d = draws(1, 0, c, 500);
        feed(&mut r, 0, c, &d, 37);
        all.extend(d);
    }
    let f = r.finish();
    assert_eq!(f.n_draws, 1000);
    for i in 0..3 {
        let col = all.chunks_exact(4).map(|row| row[i]);
        let lo = col.clone().fold(f64::INFINITY, f64::min);
        let hi = col.fold(f64::NEG_INFINITY, f64::max);
        assert_eq!((f.sampled_min[i], f.sampled_max[i]), (lo, hi));
        let w_lp = ctx.range_max[i] - ctx.range_min[i];
        let expect_lp = if w_lp <= 1e-9 { 1.0 } else { (hi - lo) / w_lp };
        assert_eq!(f.ratio_lp[i], expect_lp);
        assert_eq!(f.ratio_box[i], hi - lo);
    }
    // Zero-width LP range (muscle 2, fixed at 0.4) is defined as 1.
    assert_eq!(f.ratio_lp[2], 1.0);
    // Default edges: 0 .. sqrt(3) · 1, 100 bins; nothing overflows.
    let h = &f.distance;
    assert_eq!(h.counts().len(), 100);
    assert_eq!(h.max(), 3f64.sqrt());
    assert_eq!(h.overflow(), 0);
    let mut counts = vec![0u64; 100];
    for row in all.chunks_exact(4) {
        let d = (0..3)
            .map(|i| (row[i] - ctx.j_act[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        counts[(d / h.max() * 100.0) as usize] += 1;
    }
    assert_eq!(h.counts(), &counts[..]);
}

#[test]
fn joint_force_is_f0_plus_g_times_muscle_force() {
    let ctx = ctx3(0, None);
    let a = [0.5, 0.25, 0.4];
    // F = a ∘ Fmax = [500, 500, 200] N.
    let knee = [
        10.0 + 0.1 * 500.0 + 0.2 * 200.0,
        -700.0 - 500.0 - 0.5 * 500.0 - 2.0 * 200.0,
        5.0 + 0.05 * 500.0,
    ];
    assert_eq!(knee, [100.0, -1850.0, 30.0]);
    let got = ctx.joint_force(0, &a);
    for r in 0..3 {
        assert!((got[r] - knee[r]).abs() < 1e-9, "{got:?}");
    }
    let mut red = FrameReducer::new(Arc::new(ctx), Arc::new(small_cfg())).unwrap();
    red.batch(0, 0, 0, &[0.5, 0.25, 0.4, 0.9]).unwrap();
    let f = red.finish();
    let k = &f.joints[0];
    let want = norm3(knee);
    assert!((k.min_n - want).abs() < 1e-9 && k.max_n == k.min_n);
    assert!((k.mean_n - want).abs() < 1e-6);
    assert!(k.quantiles_n.iter().all(|&q| q == k.min_n));
    // J_act = [0.2, 0.3, 0.4] → F = [200, 600, 200] N.
    let jact = [
        10.0 + 20.0 + 40.0,
        -700.0 - 200.0 - 300.0 - 400.0,
        5.0 + 30.0,
    ];
    assert!((k.j_act_n - norm3(jact)).abs() < 1e-9);
    // Hip: [0, -300 - 150 - 500, 20].
    assert!((f.joints[1].min_n - norm3([0.0, -950.0, 20.0])).abs() < 1e-9);
}

/// (frame, chain, draws).
type Draws = Vec<(usize, usize, Vec<f64>)>;

/// Everything of a 3-frame, 3-chain run, fed to one reducer.
fn full_run(seed: u64) -> (Vec<FrameContext>, Draws) {
    let contexts: Vec<_> = (0..3)
        .map(|f| ctx3(f, Some(1500.0 + 100.0 * f as f64)))
        .collect();
    let mut data = Vec::new();
    for f in 0..3 {
        for c in 0..3 {
            let mut d = draws(seed, f, c, 400 + 50 * c);
            if c == 1 {
                // Duplicate chain 0's first 50 draws: J_met ties across chains.
                let d0 = draws(seed, f, 0, 50);
                d[..200].copy_from_slice(&d0);
            }
            data.push((f, c, d));
        }
    }
    (contexts, data)
}

#[test]
fn merged_shards_equal_one_reducer_exactly() {
    let cfg = ReduceConfig {
        n_chains: 3,
        ..small_cfg()
    };
    let (contexts, data) = full_run(7);
    let mut one = Reduction::new(cfg.clone(), contexts.clone()).unwrap();
    for (f, c, d) in &data {
        feed(&mut one, *f, *c, d, 64);
    }
    let want = one.finish();
    assert!(want
        .frames
        .iter()
        .all(|f| f.met.as_ref().unwrap().count > 0));

    // Split by frames: {0, 2} and {1}, merged both ways.
    let mut a = Reduction::new(cfg.clone(), [contexts[0].clone(), contexts[2].clone()]).unwrap();
    let mut b = Reduction::new(cfg.clone(), [contexts[1].clone()]).unwrap();
    for (f, c, d) in &data {
        let s = if *f == 1 { &mut b } else { &mut a };
        feed(s, *f, *c, d, 100);
    }
    let mut ab = a.clone();
    ab.merge(&b);
    let mut ba = b.clone();
    ba.merge(&a);
    assert_eq!(ab.finish(), want);
    assert_eq!(ba.finish(), want);

    // Split by chains: one sink per (frame, chain), added in reverse order to
    // two shards, merged.
    let base = Reduction::new(cfg.clone(), contexts.clone()).unwrap();
    let (mut s0, mut s1) = (base.clone(), base.clone());
    for (f, c, d) in data.iter().rev() {
        let mut sink = base.sink(*f).unwrap();
        feed(&mut sink, *f, *c, d, 33);
        let shard = if *c == 1 { &mut s1 } else { &mut s0 };
        shard.add(&sink);
    }
    // Shard 0 goes through another "process": saved state, loaded back.
    let json = s0.state_json();
    let s0 = Reduction::from_state_json(cfg.clone(), contexts.clone(), &json).unwrap();
    assert_eq!(s0.state_json(), json);
    s1.merge(&s0);
    let got = s1.finish();
    assert_eq!(got, want);
    assert_eq!(
        write::output_files(&got, &[]),
        write::output_files(&want, &[])
    );
    // The J_met tie (chain 0 and 1 share their first 50 draws) goes to chain 0.
    for f in &want.frames {
        let j = f.met.as_ref().unwrap().j_met.as_ref().unwrap();
        assert!(j.chain_idx != 1 || j.step >= 50, "{j:?}");
    }
}

/// 1 muscle, Fmax 1000 N, ‖F‖ = 1000 a (f0 = 0, G = [1, 0, 0]).
fn ctx1(frame_idx: usize, measured: Option<f64>) -> FrameContext {
    FrameContext {
        frame_idx,
        time_s: frame_idx as f64,
        n_muscles: 1,
        n_cols: 1,
        muscle_names: vec!["m".into()],
        reserve_names: vec![],
        j_act: vec![0.5],
        range_min: vec![0.0],
        range_max: vec![1.0],
        box_lo: vec![0.0],
        box_hi: vec![1.0],
        max_force_n: vec![1000.0],
        joints: vec![JointMap {
            name: "knee".into(),
            f0: [0.0; 3],
            g: vec![1.0, 0.0, 0.0],
        }],
        body_weight_n: 500.0,
        measured_force_n: measured,
    }
}

#[test]
fn met_close_and_j_met_on_a_constructed_trajectory() {
    let cfg = ReduceConfig::new(2);
    let mut red = Reduction::new(
        cfg,
        [
            ctx1(0, Some(500.0)),
            ctx1(1, Some(900.0)),
            ctx1(2, Some(500.0)),
            ctx1(3, None),
        ],
    )
    .unwrap();
    // Frame 0: within 25 N of 500 N are 490, 500, 520 N.
    red.batch(0, 0, 0, &[0.40, 0.47, 0.49, 0.5]).unwrap();
    red.batch(0, 1, 0, &[0.52, 0.53, 0.6]).unwrap();
    // Frame 1: nothing within 45 N of 900 N; closest 600 N.
    red.batch(1, 0, 0, &[0.1, 0.6, 0.3]).unwrap();
    // Frame 2: a tie at 250 N off: chain 0 step 3 beats chain 1 step 0.
    red.batch(2, 1, 0, &[0.25]).unwrap();
    red.batch(2, 0, 3, &[0.75]).unwrap();
    red.batch(3, 0, 0, &[0.5]).unwrap();
    let t = red.finish();

    let m0 = t.frames[0].met.as_ref().unwrap();
    assert_eq!(m0.count, 3);
    assert!((m0.ratio_box[0] - 0.03).abs() < 1e-12);
    let j0 = m0.j_met.as_ref().unwrap();
    assert_eq!(
        (j0.chain_idx, j0.step, j0.sample.clone()),
        (0, 3, vec![0.5])
    );

    let m1 = t.frames[1].met.as_ref().unwrap();
    assert_eq!(m1.count, 0);
    assert!(m1.ratio_box[0].is_nan());
    assert_eq!(m1.j_met.as_ref().unwrap().sample, vec![0.6]);

    let j2 = t.frames[2].met.as_ref().unwrap().j_met.as_ref().unwrap();
    assert_eq!((j2.chain_idx, j2.step), (0, 3));
    assert!(t.frames[3].met.is_none());

    let csv = write::met_close_csv(&t);
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows[0], "time,frame,reference_n,tolerance,count,empty,m");
    assert_eq!(rows.len(), 4, "{csv}");
    assert!(rows[1].starts_with("0.0,0,500.0,0.05,3,0,"));
    assert_eq!(rows[2], "1.0,1,900.0,0.05,0,1,NaN");

    // J_met vs measured over frames 0..2 in BW (500 N): errors 0, -0.6, 0.5.
    let fits = t.fit_metrics(&[("offset".into(), vec![600.0, 1000.0, 600.0, 100.0])]);
    let jmet = &fits.iter().find(|(n, _)| n == "J_met").unwrap().1;
    assert_eq!(jmet.n_frames, 3);
    let want = ((0.0 + 0.36 + 0.25) / 3.0f64).sqrt();
    assert!((jmet.rmse - want).abs() < 1e-12, "{jmet:?}");
    let off = &fits.iter().find(|(n, _)| n == "offset").unwrap().1;
    assert!((off.rmse - 0.2).abs() < 1e-12);
}

#[test]
fn rmse_and_r2_match_hand_computation() {
    let meas = [1.0, 2.0, 4.0, 3.5, 0.5];
    let off: Vec<f64> = meas.iter().map(|m| m - 0.3).collect();
    assert!((rmse(&off, &meas) - 0.3).abs() < 1e-12);
    assert_eq!(r_squared(&meas, &meas), 1.0);
    assert_eq!(rmse(&meas, &meas), 0.0);
    let m = fit_metrics(&[1.0, 2.0, 3.0], &[1.0, 2.0, 4.0]);
    assert!((m.rmse - (1.0f64 / 3.0).sqrt()).abs() < 1e-15);
    assert!((m.r2 - 33.0 / 42.0).abs() < 1e-15);
    // Non-finite pairs are skipped.
    let m = fit_metrics(&[1.0, f64::NAN, 3.0], &[1.0, 2.0, 4.0]);
    assert_eq!(m.n_frames, 2);
    assert!((m.rmse - 0.5f64.sqrt()).abs() < 1e-15);
    assert!(fit_metrics(&[1.0, 1.0], &[2.0, 2.0]).r2.is_nan());
}

#[test]
fn convergence_checkpoints_are_per_chain_prefixes() {
    // C = 2; N = 3, 6, 10 → each chain's first 2, 3, 5 draws.
    let cfg = ReduceConfig {
        checkpoints: vec![3, 6, 10],
        ..ReduceConfig::new(2)
    };
    let c0 = [0.5, 0.4, 0.6, 0.1, 0.9, 0.0];
    let c1 = [0.5, 0.55, 0.45, 0.3, 0.7, 1.0];
    let ctx = ctx1(0, None);
    let want = [(4, 0.55 - 0.4), (6, 0.6 - 0.4), (10, 0.9 - 0.1)];
    let mut tables = Vec::new();
    for order in 0..2 {
        let mut red = Reduction::new(cfg.clone(), [ctx.clone()]).unwrap();
        // Batches straddle prefix boundaries, chains and order interleaved.
        if order == 0 {
            red.batch(0, 0, 0, &c0[..1]).unwrap();
            red.batch(0, 1, 0, &c1[..4]).unwrap();
            red.batch(0, 0, 1, &c0[1..]).unwrap();
            red.batch(0, 1, 4, &c1[4..]).unwrap();
        } else {
            red.batch(0, 1, 3, &c1[3..]).unwrap();
            red.batch(0, 0, 2, &c0[2..]).unwrap();
            red.batch(0, 1, 0, &c1[..3]).unwrap();
            red.batch(0, 0, 0, &c0[..2]).unwrap();
        }
        let t = red.finish();
        let conv = &t.frames[0].convergence;
        for (c, (n, r)) in conv.iter().zip(want) {
            assert_eq!(c.n_draws, n);
            assert!(c.complete);
            assert!((c.ratio_lp[0] - r).abs() < 1e-15, "{c:?}");
        }
        assert_eq!(
            conv.iter().map(|c| c.per_chain).collect::<Vec<_>>(),
            [2, 3, 5]
        );
        assert_eq!(t.frames[0].ratio_lp[0], 1.0);
        // 0.2 → 0.8 between the last two checkpoints: still changing.
        assert!(t.verdicts[0].still_changing);
        assert!((t.verdicts[0].max_change - 0.6).abs() < 1e-12);
        tables.push(t);
    }
    assert_eq!(tables[0], tables[1]);
    let csv = write::convergence_csv(&tables[0]);
    assert_eq!(csv.lines().count(), 1 + 3);
}

#[test]
fn bad_config_and_context_are_errors() {
    let mut cfg = ReduceConfig::new(2);
    cfg.checkpoints = vec![10, 5];
    assert!(cfg.validate().is_err());
    let mut ctx = ctx3(4, None);
    ctx.j_act.pop();
    let e = Reduction::new(ReduceConfig::new(1), [ctx]).unwrap_err();
    assert!(
        e.to_string().contains("frame 4") && e.to_string().contains("j_act"),
        "{e}"
    );
    let cfg = ReduceConfig {
        met_joint: Some("ankle".into()),
        ..ReduceConfig::new(1)
    };
    assert!(Reduction::new(cfg, [ctx3(0, Some(1.0))]).is_err());
}

/// A gait-like synthetic run: `n_frames` frames, `m` muscles, 2 chains of
/// `n` draws.
fn gait_tables(seed: u64, n_frames: usize, m: usize, n: usize) -> Tables {
    let contexts: Vec<FrameContext> = (0..n_frames)
        .map(|f| {
            let ph = f as f64 / n_frames as f64 * std::f64::consts::TAU;
            let j_act: Vec<f64> = (0..m).map(|i| 0.3 + 0.2 * (ph + i as f64).sin()).collect();
            FrameContext {
                frame_idx: f,
                time_s: 0.01 * f as f64,
                n_muscles: m,
                n_cols: m,
                muscle_names: (0..m).map(|i| format!("muscle_{i}_r")).collect(),
                reserve_names: vec![],
                range_min: j_act.iter().map(|a| (a - 0.1f64).max(0.0)).collect(),
                range_max: j_act.iter().map(|a| (a + 0.1f64).min(1.0)).collect(),
                box_lo: j_act.iter().map(|a| (a - 0.1f64).max(0.0)).collect(),
                box_hi: j_act.iter().map(|a| (a + 0.1f64).min(1.0)).collect(),
                j_act,
                max_force_n: vec![1500.0; m],
                joints: vec![JointMap {
                    name: "knee_r".into(),
                    f0: [0.0, -600.0 * (1.0 + ph.sin()), 0.0],
                    g: (0..3 * m)
                        .map(|k| if k / m == 1 { -4.8 } else { 0.16 } / m as f64)
                        .collect(),
                }],
                body_weight_n: 700.0,
                measured_force_n: Some(700.0 * (2.2 + 0.8 * (ph + 0.3).sin())),
            }
        })
        .collect();
    let cfg = ReduceConfig {
        distance_bins: Some(DistanceBins {
            max: 0.6,
            n_bins: 60,
        }),
        checkpoints: vec![n as u64 / 2, 2 * n as u64],
        ..ReduceConfig::new(2)
    };
    let mut red = Reduction::new(cfg, contexts.clone()).unwrap();
    for ctx in &contexts {
        for c in 0..2 {
            let s = seed ^ ((ctx.frame_idx as u64) << 20) ^ c;
            // Mean of two uniforms: a bell-shaped spread inside the box.
            let rows: Vec<f64> = (0..n * m)
                .map(|k| {
                    let i = k % m;
                    let u = 0.5 * (unif(s, 2 * k as u64) + unif(s, 2 * k as u64 + 1));
                    ctx.box_lo[i] + u * (ctx.box_hi[i] - ctx.box_lo[i])
                })
                .collect();
            red.batch(ctx.frame_idx, c as usize, 0, &rows).unwrap();
        }
    }
    red.finish()
}

#[test]
fn plots_are_small_valid_pngs_that_follow_the_data() {
    const PNG: &[u8] = b"\x89PNG\r\n\x1a\n";
    let keep = std::env::var_os("MUSCLESPACE_PLOT_DIR");
    let tmp = tempfile::tempdir().unwrap();
    let root = keep.map_or_else(|| tmp.path().to_path_buf(), Into::into);
    let mut bytes = Vec::new();
    for (k, seed) in [1u64, 2].into_iter().enumerate() {
        let t = gait_tables(seed, 40, 8, 1500);
        let dir = root.join(format!("run{k}"));
        let plots = plot::write_plots(&t, &dir).unwrap();
        let files = write::output_files(&t, &[]);
        let entries = write::write_dir(&dir, &files, &plots).unwrap();
        let manifest: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap())
                .unwrap();
        let listed = manifest["files"].as_array().unwrap();
        assert_eq!(listed.len(), entries.len());
        for e in listed {
            let name = e["file"].as_str().unwrap();
            assert!(dir.join(name).is_file(), "{name} missing");
            assert!(!e["units"].as_str().unwrap().is_empty());
        }
        for want in [
            "range_ratio_lp.csv",
            "range_ratio_box.csv",
            "distance_hist.csv",
            "joint_force_knee_r.csv",
            "met_close.csv",
            "j_met.csv",
            "fit_metrics.csv",
            "convergence.csv",
            "convergence_verdict.csv",
            "range_ratio_lp.png",
            "distance_hist.png",
            "joint_force_knee_r.png",
            "range_ratio_convergence.png",
        ] {
            assert!(
                listed.iter().any(|e| e["file"] == want),
                "{want} not listed"
            );
        }
        let mut run = Vec::new();
        for p in &plots {
            let b = std::fs::read(dir.join(&p.file)).unwrap();
            assert!(b.starts_with(PNG), "{} is not a PNG", p.file);
            assert!(
                (3_000..150_000).contains(&b.len()),
                "{}: {} bytes",
                p.file,
                b.len()
            );
            run.push(b);
        }
        bytes.push(run);
        let header = std::fs::read_to_string(dir.join("range_ratio_lp.csv")).unwrap();
        assert!(header.starts_with("time,muscle_0_r,"));
        assert_eq!(
            write::range_ratio_csv(&t, RatioRef::Box).lines().count(),
            41
        );
    }
    for (a, b) in bytes[0].iter().zip(&bytes[1]) {
        assert_ne!(a, b, "plots of different data are identical");
    }
    // Thesis size (92 muscles, 100 frames) stays small.
    let t = gait_tables(3, 100, 92, 200);
    let dir = root.join("large");
    for p in plot::write_plots(&t, &dir).unwrap() {
        let n = std::fs::metadata(dir.join(&p.file)).unwrap().len();
        assert!(n < 150_000, "{}: {n} bytes", p.file);
    }
}

/// Plots over the frames take the full 900 pixels from about 20 frames on
/// and shrink (to 480) for fewer, so a one-frame run's columns are not
/// stretched; the plots over N keep their width.
#[test]
fn plots_over_few_frames_are_narrower() {
    // IHDR: width and height, big-endian, after the 8-byte signature and
    // the chunk's length and type.
    let size = |p: &std::path::Path| {
        let b = std::fs::read(p).unwrap();
        let be = |k: usize| u32::from_be_bytes(b[k..k + 4].try_into().unwrap());
        (be(16), be(20))
    };
    let tmp = tempfile::tempdir().unwrap();
    let over_frames = [
        "range_ratio_lp.png",
        "distance_hist.png",
        "joint_force_knee_r.png",
    ];
    let mut last = [0u32; 3];
    for frames in [1usize, 4, 12, 20, 40] {
        let t = gait_tables(7, frames, 30, 800);
        let dir = tmp.path().join(format!("f{frames}"));
        plot::write_plots(&t, &dir).unwrap();
        for (k, name) in over_frames.iter().enumerate() {
            let (w, h) = size(&dir.join(name));
            assert!(
                (480..=900).contains(&w),
                "{frames} frames, {name}: {w} wide"
            );
            assert!(w >= last[k], "{frames} frames, {name}: {w} < {}", last[k]);
            assert!(h >= 480, "{name}: {h} high");
            last[k] = w;
            match frames {
                1 => assert_eq!(w, 480, "{name}"),
                20 | 40 => assert_eq!(w, 900, "{frames} frames, {name}"),
                _ => {}
            }
        }
        let (w, _) = size(&dir.join("range_ratio_convergence.png"));
        assert_eq!(w, 900, "{frames} frames: the plot over N keeps its width");
    }
    assert!(last.iter().all(|&w| w == 900));
}

/// The settling point of r_i(N): the first checkpoint after which no step
/// changes r_i by more than the threshold; a curve still moving at its
/// last step has none; an incomplete step (NaN) counts as moving.
#[test]
fn a_muscle_settles_where_its_later_changes_stay_small() {
    let c = |steps: &[f64]| plot::Curve {
        mean: vec![0.5; steps.len()],
        max_step_change: steps.to_vec(),
    };
    assert_eq!(
        plot::settled_at(&c(&[f64::NAN, 0.1, 0.004, 0.001]), 0.005),
        Some(1)
    );
    assert_eq!(
        plot::settled_at(&c(&[f64::NAN, 0.001, 0.004, 0.001]), 0.005),
        Some(0)
    );
    assert_eq!(
        plot::settled_at(&c(&[f64::NAN, 0.001, 0.1, 0.006]), 0.005),
        None
    );
    assert_eq!(
        plot::settled_at(&c(&[f64::NAN, 0.001, f64::NAN]), 0.005),
        None
    );
    assert_eq!(plot::settled_at(&c(&[f64::NAN]), 0.005), None);
    // The curve of real tables: means within the ratios' range, one step
    // change per checkpoint after the first.
    let t = gait_tables(1, 10, 4, 400);
    let k = plot::curve(&t, 0);
    assert_eq!(k.mean.len(), t.checkpoints.len());
    assert!(k.mean[0] > 0.0 && k.mean[0] <= 1.0 + 1e-9, "{:?}", k.mean);
    assert!(k.max_step_change[0].is_nan());
}
