//! Online (during `run`) and offline (`reduce` on samples.mcap) reductions
//! agree byte for byte, and shards merge to the whole.

use crate::fixtures::config;
use musclespace::commands::reduce::{reduce_files, MeasuredArg};
use musclespace::commands::run::run_to_dir;
use musclespace::files::tables::write_tables;
use musclespace::inputs::measured::ForceUnit;
use musclespace::progress::ProgressMode;
use std::path::Path;

const BASE: &str = "schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n";
const SAMPLING: &str = "[sampling]\nwalk = \"coordinate-hit-and-run\"\nsamples_per_frame = 3000\nchains_per_frame = 3\nthin = 2\nburn_in = 1000\nseed = 11\nradius = 0.1\n[reduce]\njoints = [\"knee_r\", \"hip_r\"]\ncheckpoints = [1000, 2000, 3000]\n";

fn csv_files(dir: &Path) -> Vec<(String, String)> {
    let mut v: Vec<(String, String)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "csv"))
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().to_string(),
                std::fs::read_to_string(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn offline_equals_online_and_shards_merge_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let whole = config(&format!("{BASE}[frames]\nstride = 5\n{SAMPLING}"), t);
    run_to_dir(&whole, &t.join("whole"), ProgressMode::None).unwrap();
    let online = csv_files(&t.join("whole/reduced"));
    assert!(online.iter().any(|(n, _)| n == "joint_force_knee_r.csv"));
    assert!(
        online.len() >= 7,
        "{:?}",
        online.iter().map(|x| &x.0).collect::<Vec<_>>()
    );

    let (tables, notes) = reduce_files(&[t.join("whole/samples.mcap")], None).unwrap();
    assert!(notes.is_empty());
    write_tables(&tables, &t.join("offline")).unwrap();
    assert_eq!(
        csv_files(&t.join("offline")),
        online,
        "offline reduction differs from online"
    );

    // Two shards by frames (the same stride-5 frames, split at 1.2 s).
    let a = config(
        &format!("{BASE}[frames]\nstride = 5\nend_s = 1.2\n{SAMPLING}"),
        t,
    );
    let b = config(
        &format!("{BASE}[frames]\nstride = 5\nstart_s = 1.235\n{SAMPLING}"),
        t,
    );
    run_to_dir(&a, &t.join("a"), ProgressMode::None).unwrap();
    run_to_dir(&b, &t.join("b"), ProgressMode::None).unwrap();
    // stride applies within each window: check that the shards hold the same frames as the whole.
    let (ta, _) = reduce_files(&[t.join("a/samples.mcap")], None).unwrap();
    let (tb, _) = reduce_files(&[t.join("b/samples.mcap")], None).unwrap();
    let times: Vec<f64> = ta.times().into_iter().chain(tb.times()).collect();
    if times == tables.times() {
        let (merged, _) =
            reduce_files(&[t.join("a/samples.mcap"), t.join("b/samples.mcap")], None).unwrap();
        write_tables(&merged, &t.join("merged")).unwrap();
        assert_eq!(
            csv_files(&t.join("merged")),
            online,
            "merged shards differ from the whole"
        );
    } else {
        panic!(
            "test setup: shard frames {times:?} differ from the whole's {:?}",
            tables.times()
        );
    }
}

#[test]
fn measured_force_gives_met_close_and_fit_tables() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let lc = config(&format!("{BASE}[frames]\nstride = 10\n{SAMPLING}"), t);
    run_to_dir(&lc, &t.join("run"), ProgressMode::None).unwrap();
    // A constructed "measured" knee force: J_act's own knee force + 5 %, in N.
    let jf = std::fs::read_to_string(t.join("run/reduced/joint_force_knee_r.csv")).unwrap();
    let header: Vec<&str> = jf.lines().next().unwrap().split(',').collect();
    let col = header
        .iter()
        .position(|h| *h == "j_act_n")
        .expect("j_act_n column");
    let mut meas = String::from("time,force\n");
    for l in jf.lines().skip(1) {
        let c: Vec<&str> = l.split(',').collect();
        meas.push_str(&format!(
            "{},{}\n",
            c[0],
            c[col].parse::<f64>().unwrap() * 1.05
        ));
    }
    std::fs::write(t.join("knee.csv"), meas).unwrap();
    let m = MeasuredArg {
        path: t.join("knee.csv"),
        unit: ForceUnit::Newton,
        joint: Some("knee_r".into()),
        label: None,
    };
    let (tables, _) = reduce_files(&[t.join("run/samples.mcap")], Some(&m)).unwrap();
    write_tables(&tables, &t.join("red")).unwrap();
    // A force is "measured" only where the user says so.
    for f in [
        "manifest.json",
        "met_close.csv",
        "j_met.csv",
        "fit_metrics.csv",
    ] {
        let text = std::fs::read_to_string(t.join("red").join(f)).unwrap();
        assert!(
            !text.to_lowercase().contains("measured"),
            "{f} calls the force measured:\n{text}"
        );
    }
    let manifest = std::fs::read_to_string(t.join("red/manifest.json")).unwrap();
    assert!(manifest.contains("reference force"), "{manifest}");
    let labelled = MeasuredArg {
        label: Some("implant".into()),
        ..MeasuredArg {
            path: t.join("knee.csv"),
            unit: ForceUnit::Newton,
            joint: Some("knee_r".into()),
            label: None,
        }
    };
    let (tl, _) = reduce_files(&[t.join("run/samples.mcap")], Some(&labelled)).unwrap();
    assert_eq!(tl.reference_label, "implant");
    let files: Vec<String> = csv_files(&t.join("red")).into_iter().map(|x| x.0).collect();
    for f in ["met_close.csv", "j_met.csv", "fit_metrics.csv"] {
        assert!(files.contains(&f.to_string()), "{f} missing: {files:?}");
    }
    let fit = std::fs::read_to_string(t.join("red/fit_metrics.csv")).unwrap();
    // J_act is 5 % below the constructed measurement at every frame; J_met is closer.
    let row = |name: &str| -> Vec<f64> {
        let l = fit
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("{name} in {fit}"));
        l.split(',')
            .skip(1)
            .map(|v| v.parse().unwrap_or(f64::NAN))
            .collect()
    };
    let (act, met) = (row("J_act"), row("J_met"));
    assert!(
        met[1] < act[1],
        "J_met RMSE {} should beat J_act's {}\n{fit}",
        met[1],
        act[1]
    );
    assert!(act[1] > 0.0 && met[2] > act[2]);
}

#[test]
fn frames_without_samples_keep_nan_rows_in_the_reduced_tables() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    // With muscles capped at 0.4 some frames of the example cannot be balanced.
    let lc = config(
        &format!("{BASE}[frames]\nstride = 10\n[actuators]\nmuscle_bounds = [0.0, 0.4]\nreserves = \"none\"\n{}", SAMPLING.replace("radius = 0.1\n", "")),
        t,
    );
    let out = run_to_dir(&lc, &t.join("run"), ProgressMode::None).unwrap();
    let infeasible: Vec<usize> = (0..out.frames.len())
        .filter(|&k| {
            matches!(
                out.frames[k],
                musclespace::pipeline::sample::FrameRun::Skipped(_)
            )
        })
        .collect();
    assert!(
        !infeasible.is_empty() && infeasible.len() < out.frames.len(),
        "test needs both kinds of frame: {infeasible:?}"
    );
    let j_act = std::fs::read_to_string(t.join("run/j_act.csv")).unwrap();
    for dir in ["run/reduced", "offline"] {
        if dir == "offline" {
            let (tables, _) = reduce_files(&[t.join("run/samples.mcap")], None).unwrap();
            let (frames, muscles) =
                musclespace::commands::reduce::run_frames_of(&[t.join("run/samples.mcap")])
                    .unwrap();
            let all = musclespace::files::tables::RunFrames {
                frames: &frames,
                muscle_names: &muscles,
            };
            musclespace::files::tables::write_tables_with(
                &tables,
                &t.join(dir),
                Some(all),
                &[],
                true,
            )
            .unwrap();
        }
        let rr = std::fs::read_to_string(t.join(dir).join("range_ratio_lp.csv")).unwrap();
        assert_eq!(
            rr.lines().count(),
            j_act.lines().count(),
            "{dir}: one row per frame"
        );
        assert_eq!(
            rr.lines().next().unwrap(),
            j_act.lines().next().unwrap(),
            "{dir}: same header"
        );
        for &k in &infeasible {
            let row = rr.lines().nth(k + 1).unwrap();
            assert!(
                row.split(',').skip(1).all(|v| v == "NaN"),
                "{dir} frame {k}: {row}"
            );
        }
        let jf = std::fs::read_to_string(t.join(dir).join("joint_force_knee_r.csv")).unwrap();
        assert_eq!(jf.lines().count(), j_act.lines().count());
    }
    assert_eq!(
        std::fs::read_to_string(t.join("run/reduced/range_ratio_lp.csv")).unwrap(),
        std::fs::read_to_string(t.join("offline/range_ratio_lp.csv")).unwrap()
    );
}

#[test]
fn run_directory_is_byte_identical_for_1_and_2_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let lc = config(&format!("{BASE}[frames]\nstride = 10\n{SAMPLING}"), t);
    crate::fixtures::run_on_threads(&lc, t, &[1, 2]);
    let bytes = |p: &str| std::fs::read(t.join(p)).unwrap();
    assert_eq!(
        bytes("t1/samples.mcap"),
        bytes("t2/samples.mcap"),
        "samples.mcap differs"
    );
    assert_eq!(bytes("t1/diagnostics.csv"), bytes("t2/diagnostics.csv"));
    assert_eq!(
        csv_files(&t.join("t1/reduced")),
        csv_files(&t.join("t2/reduced"))
    );
}

/// `output.plots = false`: the same tables and no PNG, in the folder or in
/// `manifest.json`.
#[test]
fn plots_off_writes_the_same_tables_and_no_png() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let frames = "[frames]\nstride = 25\n";
    let out = "[output]\nstore_samples = false\n";
    let on = config(&format!("{BASE}{frames}{SAMPLING}{out}"), t);
    let off = config(&format!("{BASE}{frames}{SAMPLING}{out}plots = false\n"), t);
    run_to_dir(&on, &t.join("on"), ProgressMode::None).unwrap();
    run_to_dir(&off, &t.join("off"), ProgressMode::None).unwrap();
    let (a, b) = (t.join("on/reduced"), t.join("off/reduced"));
    assert_eq!(csv_files(&a), csv_files(&b));
    let pngs = |d: &Path| {
        std::fs::read_dir(d)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "png")
            })
            .count()
    };
    assert!(pngs(&a) >= 4, "plots on: {} PNGs", pngs(&a));
    assert_eq!(pngs(&b), 0);
    let manifest = std::fs::read_to_string(b.join("manifest.json")).unwrap();
    assert!(!manifest.contains(".png"), "{manifest}");
    assert!(manifest.contains("range_ratio_lp.csv"));
}

/// The joint-force band at each checkpoint: nested prefixes, so min-max
/// never narrows with N and q05 ≤ q95 inside it; at the last checkpoint
/// (every draw) it is the whole run's band of `joint_force_<joint>.csv`.
/// Both sample-size plots are written and listed.
#[test]
fn joint_force_band_at_checkpoints_grows_to_the_whole_band() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let out = "[output]\nstore_samples = false\n";
    let lc = config(&format!("{BASE}[frames]\nstride = 25\n{SAMPLING}{out}"), t);
    run_to_dir(&lc, &t.join("r"), ProgressMode::None).unwrap();
    let read = |f: &str| std::fs::read_to_string(t.join("r/reduced").join(f)).unwrap();
    let band = read("convergence_joint_force.csv");
    let mut lines = band.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (fr, jt, cn) = (col("frame"), col("joint"), col("checkpoint_n"));
    let (lo, q05, q95, hi) = (col("min_n"), col("q05_n"), col("q95_n"), col("max_n"));
    let mut last: std::collections::BTreeMap<(String, String), (u64, f64, f64)> =
        Default::default();
    let mut rows = 0;
    for l in lines {
        let v: Vec<&str> = l.split(',').collect();
        let x = |i: usize| v[i].parse::<f64>().unwrap();
        assert!(
            x(lo) <= x(q05) && x(q05) <= x(q95) && x(q95) <= x(hi),
            "{l}"
        );
        let key = (v[fr].to_string(), v[jt].to_string());
        let n: u64 = v[cn].parse().unwrap();
        if let Some(&(pn, plo, phi)) = last.get(&key) {
            assert!(n > pn && x(lo) <= plo && x(hi) >= phi, "band narrowed: {l}");
        }
        last.insert(key, (n, x(lo), x(hi)));
        rows += 1;
    }
    // 3 frames x 2 joints x 3 checkpoints.
    assert_eq!(rows, 3 * 2 * 3);
    let whole = read("joint_force_knee_r.csv");
    let mut wl = whole.lines();
    let wh: Vec<&str> = wl.next().unwrap().split(',').collect();
    let wc = |n: &str| wh.iter().position(|h| *h == n).unwrap();
    for l in wl {
        let v: Vec<&str> = l.split(',').collect();
        let key = (v[wc("frame")].to_string(), "knee_r".to_string());
        let (_, blo, bhi) = last[&key];
        assert_eq!(v[wc("min_n")].parse::<f64>().unwrap(), blo, "{l}");
        assert_eq!(v[wc("max_n")].parse::<f64>().unwrap(), bhi, "{l}");
    }
    let manifest = read("manifest.json");
    for f in [
        "convergence_joint_force.csv",
        "range_ratio_convergence.png",
        "joint_force_band_convergence.png",
    ] {
        assert!(manifest.contains(f), "{f} not in manifest.json");
        assert!(t.join("r/reduced").join(f).is_file(), "{f}");
    }
}
