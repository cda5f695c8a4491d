//! `musclespace calibrate`: the CRPS, recovery of a known β from a simulated
//! reference (fitted and held out), and refusals of bad arguments.

use musclespace::commands::calibrate::crps;
use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_musclespace"))
}

/// The O(n) CRPS equals its two definitions on random data with ties:
/// E|X − y| − ½ E|X − X'| over all pairs, and ∫ (F_n(x) − 1{x ≥ y})² dx
/// integrated exactly over the pieces where both are constant.
#[test]
fn crps_matches_its_definitions() {
    let mut state = 12345u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for n in [1usize, 2, 7, 100] {
        let mut x: Vec<f64> = (0..n)
            .map(|_| (next() * 50.0).round() * 3.0 + 700.0)
            .collect();
        x.sort_by(f64::total_cmp);
        for y in [x[0] - 40.0, x[n / 2], x[n - 1] + 10.0, 760.5] {
            let nf = n as f64;
            let abs: f64 = x.iter().map(|v| (v - y).abs()).sum::<f64>() / nf;
            let pair: f64 = x
                .iter()
                .flat_map(|a| x.iter().map(move |b| (a - b).abs()))
                .sum::<f64>()
                / (nf * nf);
            let by_pairs = abs - 0.5 * pair;
            let mut pts: Vec<f64> = x.iter().copied().chain([y]).collect();
            pts.sort_by(f64::total_cmp);
            let integral: f64 = pts
                .windows(2)
                .map(|w| {
                    let mid = 0.5 * (w[0] + w[1]);
                    let f = x.iter().filter(|&&v| v <= mid).count() as f64 / nf;
                    let h = if mid >= y { 1.0 } else { 0.0 };
                    (f - h) * (f - h) * (w[1] - w[0])
                })
                .sum();
            let got = crps(&x, y);
            let scale = 1e-12 * (1.0 + x[n - 1].abs());
            assert!(
                (got - by_pairs).abs() <= scale,
                "n {n} y {y}: {got} vs pairs {by_pairs}"
            );
            assert!(
                (got - integral).abs() <= scale,
                "n {n} y {y}: {got} vs integral {integral}"
            );
        }
    }
}

/// Runs `cmd`, fails the test with its stderr unless it succeeds, and
/// returns its stdout.
fn ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// `ex.toml`: the built-in example, seed 1, `samples` draws per frame.
fn example_config(dir: &Path, samples: u64) -> std::path::PathBuf {
    write(
        dir,
        "ex.toml",
        &format!(
            "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[sampling]\nseed = 1\nsamples_per_frame = {samples}\n"
        ),
    )
}

/// A CSV file's rows as maps from column name to cell (no quoting).
pub(crate) fn csv_rows(p: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let head: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines
        .map(|l| {
            head.iter()
                .cloned()
                .zip(l.split(',').map(String::from))
                .collect()
        })
        .collect()
}

/// A reference simulated from the tilted model at β* = 30 (one draw per
/// frame, a seed the scoring chains do not use) is calibrated back: the
/// chosen β lies within a factor 2 of β*, and a second simulated trial,
/// held out, scores better there than at the grid's ends. Measured over 7
/// simulated references (seeds 2, 11-16; 2000 draws per frame, exact HMC):
/// β̂ = 30 for every one, its bracket 22.8-40.5 (a factor 1.35); with
/// coordinate hit-and-run, β̂ between 22.8 and 40.5.
#[test]
fn calibrate_recovers_the_beta_of_a_simulated_reference() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = example_config(tmp.path(), 2000);
    let refs = tmp.path().join("refs");
    for seed in ["11", "12"] {
        let out = ok(bin()
            .args([
                "calibrate",
                "--joint",
                "knee_r",
                "--simulate",
                "30",
                "--simulate-seed",
                seed,
            ])
            .arg(&cfg)
            .arg("--out")
            .arg(&refs));
        assert!(out.contains("not measured data"));
    }
    let r = |s: &str| refs.join(format!("simulated_knee_r_ex_beta30_seed{s}.csv"));
    let dir = tmp.path().join("cal");
    let stdout = ok(bin()
        .args([
            "calibrate",
            "--joint",
            "knee_r",
            "--betas",
            "0,3,10,30,100,300",
        ])
        .args(["--refine", "2", "--hold-out", "2", "--measured"])
        .arg(r("11"))
        .arg("--measured")
        .arg(r("12"))
        .arg(&cfg)
        .arg(&cfg)
        .arg("--out")
        .arg(&dir));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("calibration.json")).unwrap())
            .unwrap();
    let chosen = json["chosen_beta"].as_f64().unwrap();
    assert!(
        (15.0..=60.0).contains(&chosen),
        "chosen beta {chosen}\n{stdout}"
    );
    assert_eq!(json["at_edge_of_grid"], false);
    let held_best = json["held_out_best_beta"][0]["best_beta"].as_f64().unwrap();
    assert!(
        (15.0..=60.0).contains(&held_best),
        "held-out best {held_best}"
    );
    let rows = csv_rows(&dir.join("calibration.csv"));
    let num = |row: &std::collections::HashMap<String, String>, k: &str| -> f64 {
        row[k].parse().unwrap()
    };
    let betas: Vec<f64> = rows.iter().map(|r| num(r, "beta")).collect();
    assert!(
        betas.windows(2).all(|w| w[0] < w[1]),
        "ascending: {betas:?}"
    );
    assert_eq!(
        rows.len(),
        6 + 4,
        "grid plus two bisection steps of two points"
    );
    let at = |b: f64| rows.iter().find(|r| num(r, "beta") == b).unwrap();
    let best = rows.iter().find(|r| r["chosen"] == "1").unwrap();
    for end in [0.0, 300.0] {
        assert!(num(at(end), "crps_fit_bw") > 1.2 * num(best, "crps_fit_bw"));
        assert!(num(at(end), "crps_held_out_bw") > num(best, "crps_held_out_bw"));
    }
    // Where the draws sit moves toward J_act with β.
    assert!(num(at(300.0), "mean_distance_j_act") < num(at(0.0), "mean_distance_j_act"));
    let frames = csv_rows(&dir.join("calibration_frames.csv"));
    assert_eq!(frames.iter().filter(|f| f["role"] == "fit").count(), 51);
    assert_eq!(
        frames.iter().filter(|f| f["role"] == "held_out").count(),
        51
    );
    for f in &frames {
        let (q05, med, q95) = (num(f, "q05_n"), num(f, "median_n"), num(f, "q95_n"));
        assert!(q05 <= med && med <= q95 && num(f, "crps_n") >= 0.0);
    }
    let png = std::fs::read(dir.join("calibration.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG") && png.len() > 10_000);
    // --replot redraws the same figure from the tables alone.
    std::fs::remove_file(dir.join("calibration.png")).unwrap();
    ok(bin().args(["calibrate", "--replot", "--out"]).arg(&dir));
    assert_eq!(std::fs::read(dir.join("calibration.png")).unwrap(), png);
    assert!(stdout.contains("chosen beta ="), "{stdout}");
}

/// Bad arguments are refused before any sampling, naming what is wrong.
#[test]
fn calibrate_refuses_bad_arguments_naming_them() {
    let tmp = tempfile::tempdir().unwrap();
    let ok = "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[sampling]\nseed = 1\nsamples_per_frame = 200\n";
    let cfg = write(tmp.path(), "ok.toml", ok);
    let hr = write(
        tmp.path(),
        "hr.toml",
        &ok.replace("seed = 1", "seed = 1\nwalk = \"hit-and-run\""),
    );
    let exact = write(
        tmp.path(),
        "exact.toml",
        &ok.replace("seed = 1", "seed = 1\nwalk = \"exact-hmc\"\ntilt = 1"),
    );
    let meas = write(tmp.path(), "m.csv", "time,force\n0.5,1000\n2.0,1000\n");
    let late = write(tmp.path(), "late.csv", "time,force\n5.0,1000\n6.0,1000\n");
    let run = |args: &[&str], cfgs: &[&Path]| {
        let out = bin()
            .arg("calibrate")
            .args(args)
            .args(cfgs)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let m = meas.to_str().unwrap();
    let out = tmp.path().join("o");
    let o = out.to_str().unwrap();
    let cases: Vec<(Vec<&str>, Vec<&Path>, &str)> = vec![
        (
            vec!["--joint", "knee_r", "--measured", m, "--out", o],
            vec![&hr],
            "sampling.tilt",
        ),
        (
            vec!["--joint", "nope_r", "--measured", m, "--out", o],
            vec![&cfg],
            "nope_r",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--betas",
                "3,1",
                "--out",
                o,
            ],
            vec![&cfg],
            "strictly ascending",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--betas=-1,1",
                "--out",
                o,
            ],
            vec![&cfg],
            ">= 0",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--hold-out",
                "1",
                "--out",
                o,
            ],
            vec![&cfg],
            "no trial to fit",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--hold-out",
                "3",
                "--out",
                o,
            ],
            vec![&cfg, &cfg],
            "numbered 1..=2",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--measured",
                m,
                "--out",
                o,
            ],
            vec![&cfg, &cfg, &cfg],
            "--measured given 2 times",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                late.to_str().unwrap(),
                "--out",
                o,
            ],
            vec![&cfg],
            "time range",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--gammas=-1,1",
                "--out",
                o,
            ],
            vec![&cfg],
            "--gammas must be finite values >= 0",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--gammas",
                "3,1",
                "--out",
                o,
            ],
            vec![&cfg],
            "--gammas must be strictly ascending",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--fit-window",
                "1.2",
                "--out",
                o,
            ],
            vec![&cfg],
            "not a window T0:T1",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--fit-window",
                "1.2:0.7",
                "--out",
                o,
            ],
            vec![&cfg],
            "must end after it starts",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--fit-window",
                "0.6:1.2",
            ]
            .into_iter()
            .chain(["--test-window", "1.1:1.9", "--out", o])
            .collect(),
            vec![&cfg],
            "overlap",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--fit-window",
                "3:4",
                "--out",
                o,
            ],
            vec![&cfg],
            "left to fit on in --fit-window 3:4",
        ),
        (
            vec![
                "--joint",
                "knee_r",
                "--measured",
                m,
                "--test-window",
                "3:4",
                "--out",
                o,
            ],
            vec![&cfg],
            "no frame with a measured force to test on",
        ),
        (
            vec!["--joint", "knee_r", "--measured", m, "--betas", "0,10"]
                .into_iter()
                .chain(["--gammas", "1,2", "--out", o])
                .collect(),
            vec![&exact],
            "beta = 0, gamma = 1",
        ),
    ];
    for (args, cfgs, want) in cases {
        let err = run(&args, &cfgs);
        assert!(err.contains(want), "{args:?}: expected '{want}' in: {err}");
    }
    assert!(
        !out.exists(),
        "nothing is written when the arguments are refused"
    );
}

/// The two-term tilt from one window: a reference simulated at (β*, γ*) =
/// (30, 3) on the built-in example is calibrated on the first half of the
/// cycle only; the second half, which did not choose the weights, is
/// covered near the nominal 90 % by q05-q95. Measured over simulated
/// references with seeds 11-13 (3000 draws per frame, this grid): γ̂ = 3
/// every time, β̂ 10-54.8 (β is the weaker-identified weight on this
/// 18-muscle model: 25 frames of one draw each), held-out coverage
/// 0.84-0.96 (25 frames: a binomial sd of 0.06 around 0.9). Hence γ within
/// a factor 2, β within a factor 3.
#[test]
fn calibrate_recovers_both_weights_from_one_window_and_covers_the_other() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = example_config(tmp.path(), 3000);
    let refs = tmp.path().join("refs");
    let out = ok(bin()
        .args(["calibrate", "--joint", "knee_r", "--simulate", "30"])
        .args(["--simulate-gamma", "3", "--simulate-seed", "11"])
        .arg(&cfg)
        .arg("--out")
        .arg(&refs));
    assert!(
        out.contains("gamma = 3") && out.contains("not measured data"),
        "{out}"
    );
    let reference = refs.join("simulated_knee_r_ex_beta30_gamma3_seed11.csv");
    let dir = tmp.path().join("cal");
    let stdout = ok(bin()
        .args(["calibrate", "--joint", "knee_r", "--betas", "10,30,100"])
        .args(["--gammas", "1,3,10", "--refine", "1"])
        .args(["--fit-window", "0.6:1.235", "--test-window", "1.24:1.9"])
        .arg("--measured")
        .arg(&reference)
        .arg(&cfg)
        .arg("--out")
        .arg(&dir));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("calibration.json")).unwrap())
            .unwrap();
    let (b, g) = (
        json["chosen_beta"].as_f64().unwrap(),
        json["chosen_gamma"].as_f64().unwrap(),
    );
    assert!((10.0..=90.0).contains(&b), "beta {b}\n{stdout}");
    assert!((1.5..=6.0).contains(&g), "gamma {g}\n{stdout}");
    let held = &json["held_out"];
    let cover = held["inside_q05_q95"].as_f64().unwrap();
    assert!((0.72..=1.0).contains(&cover), "held-out coverage {cover}");
    assert!(held["frames"].as_u64().unwrap() >= 20);
    assert_eq!(json["fit_window_s"], serde_json::json!([0.6, 1.235]));
    // Every frame is in exactly one window: fitted before 1.235 s, held out after.
    let frames = csv_rows(&dir.join("calibration_frames.csv"));
    for f in &frames {
        let t: f64 = f["time_s"].parse().unwrap();
        assert_eq!(
            f["role"] == "fit",
            t <= 1.235,
            "frame at {t} s: {}",
            f["role"]
        );
    }
    // The grid is every (beta, gamma) pair, then one refinement in each.
    let rows = csv_rows(&dir.join("calibration.csv"));
    let grid = rows.iter().filter(|r| r["stage"] == "grid").count();
    assert_eq!(grid, 9);
    assert!(rows.iter().any(|r| r["stage"] == "refine"));
    // The load term's mean falls with gamma at a fixed beta.
    let load = |gamma: &str| -> f64 {
        rows.iter()
            .find(|r| r["beta"] == "30" && r["gamma"] == gamma)
            .unwrap()["mean_load_sq_bw2"]
            .parse()
            .unwrap()
    };
    assert!(load("10") < load("3") && load("3") < load("1"));
    // Where the band sits, per weight pair: ordered, and lower with gamma.
    let band = |gamma: &str, k: &str| -> f64 {
        rows.iter()
            .find(|r| r["beta"] == "30" && r["gamma"] == gamma)
            .unwrap()[k]
            .parse()
            .unwrap()
    };
    for r in &rows {
        let q = |k: &str| -> f64 { r[k].parse().unwrap() };
        assert!(q("mean_q05_bw") <= q("mean_median_bw") && q("mean_median_bw") <= q("mean_q95_bw"));
    }
    assert!(band("10", "mean_median_bw") < band("1", "mean_median_bw"));
    // --replot redraws the surface from the tables.
    let png = std::fs::read(dir.join("calibration.png")).unwrap();
    std::fs::remove_file(dir.join("calibration.png")).unwrap();
    ok(bin().args(["calibrate", "--replot", "--out"]).arg(&dir));
    assert_eq!(std::fs::read(dir.join("calibration.png")).unwrap(), png);
}
