//! `[sampling] stop`: frames run in rounds until their targets are met or
//! the cap; the rounds depend only on the config, so draws and stopping
//! points are the same for 1 and 2 threads and for a split campaign.

use crate::fixtures::config;
use musclespace::campaign::plan::{plan, Manifest};
use musclespace::campaign::run_all;
use musclespace::campaign::Layout;
use musclespace::commands::run::run_to_dir;
use musclespace::progress::ProgressMode;
use std::collections::BTreeMap;
use std::path::Path;

const BASE: &str = "schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n\
                    [frames]\nstride = 10\n";

fn sampling(stop: &str) -> String {
    format!(
        "[sampling]\nwalk = \"coordinate-hit-and-run\"\nsamples_per_frame = 24000\n\
         chains_per_frame = 3\nburn_in = 500\nseed = 5\nradius = 0.1\nstop = {stop}\n\
         [reduce]\njoints = [\"knee_r\"]\n"
    )
}

/// Per frame: (stop, frame_draws, stop_rounds, stop_criteria, stop_last_muscles)
/// and the worst (min ESS bulk, max R-hat) over its actuators.
type FrameStop = (String, u64, u32, String, String, f64, f64);

fn frame_stops(diagnostics: &str) -> BTreeMap<usize, FrameStop> {
    let mut lines = diagnostics.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (f, ess, rhat) = (col("frame"), col("ess_bulk"), col("rhat"));
    let (stop, draws, rounds) = (col("stop"), col("frame_draws"), col("stop_rounds"));
    let (crit, last) = (col("stop_criteria"), col("stop_last_muscles"));
    let mut out: BTreeMap<usize, FrameStop> = BTreeMap::new();
    for l in lines {
        let v: Vec<&str> = l.split(',').collect();
        let e = out.entry(v[f].parse().unwrap()).or_insert((
            v[stop].into(),
            v[draws].parse().unwrap(),
            v[rounds].parse().unwrap(),
            v[crit].into(),
            v[last].into(),
            f64::INFINITY,
            0.0,
        ));
        e.5 = e.5.min(v[ess].parse().unwrap());
        e.6 = e.6.max(v[rhat].parse().unwrap());
    }
    out
}

/// Met targets stop a frame at a round (1000, 2000, 4000, … draws) with
/// the targets holding; a stricter target runs longer; an unreachable one
/// runs to the cap and names the criterion and the muscles that missed it.
#[test]
fn frames_stop_when_their_targets_are_met_and_not_before() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let run = |name: &str, stop: &str| {
        let lc = config(&format!("{BASE}{}", sampling(stop)), t);
        run_to_dir(&lc, &t.join(name), ProgressMode::None).unwrap();
        frame_stops(&std::fs::read_to_string(t.join(name).join("diagnostics.csv")).unwrap())
    };
    let loose = run("loose", "{ ess_bulk = 150, rhat = 1.05 }");
    let strict = run("strict", "{ ess_bulk = 600, rhat = 1.02, r_change = 0.01 }");
    let never = run("never", "{ ess_tail = 1e9 }");
    assert_eq!(loose.len(), 6);
    let rounds = [1000u64, 2000, 4000, 8000, 16000, 24000];
    for (f, s) in &loose {
        assert_eq!(s.0, "targets", "frame {f}: {s:?}");
        assert!(s.1 < 24000, "frame {f} ran to the cap: {s:?}");
        assert_eq!(
            s.1,
            rounds[s.2 as usize - 1],
            "frame {f}: draws off the schedule"
        );
        assert!(
            s.5 >= 150.0 && s.6 <= 1.05,
            "frame {f}: stopped unconverged {s:?}"
        );
    }
    // Stopped at the first round that meets them: the round before did not.
    assert!(loose.values().all(|s| s.2 == 1 || !s.3.is_empty()));
    let more = strict.iter().filter(|(f, s)| s.1 > loose[f].1).count();
    assert!(
        more >= 3,
        "a stricter target did not run longer: {strict:?}"
    );
    for (f, s) in &strict {
        assert!(s.1 >= loose[f].1, "frame {f}");
        if s.0 == "targets" {
            assert!(s.5 >= 600.0 && s.6 <= 1.02, "frame {f}: {s:?}");
        }
    }
    for (f, s) in &never {
        assert_eq!((s.0.as_str(), s.1, s.2), ("cap", 24000, 6), "frame {f}");
        assert_eq!(s.3, "ess_tail", "frame {f}");
        assert_eq!(s.4.split(';').count(), 5, "frame {f}: five slowest named");
    }
}

/// 1 and 2 threads give the same files byte for byte; a campaign split
/// into frame shards stops every frame at the same point with the same
/// draws (its merged reductions equal the direct run's).
#[test]
fn stop_rule_is_thread_and_shard_independent() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let stop = "{ ess_bulk = 300, rhat = 1.03 }";
    let lc = config(
        &format!("{BASE}{}[output]\nstore_samples = true\n", sampling(stop)),
        t,
    );
    crate::fixtures::run_on_threads(&lc, t, &[1, 2]);
    let bytes = |p: &str| std::fs::read(t.join(p)).unwrap();
    assert_eq!(bytes("t1/samples.mcap"), bytes("t2/samples.mcap"));
    assert_eq!(bytes("t1/diagnostics.csv"), bytes("t2/diagnostics.csv"));
    let direct = frame_stops(&String::from_utf8(bytes("t1/diagnostics.csv")).unwrap());
    assert!(direct.values().any(|s| s.0 == "targets" && s.2 > 1));

    let file = t.join("c.toml");
    std::fs::write(
        &file,
        format!(
            "schema_version = 1\nname = \"stop\"\n\
             [[inputs]]\nname = \"example\"\nbuiltin = \"gait10dof18musc_walk\"\n\
             [grid]\nwalk = [\"coordinate-hit-and-run\"]\nseed = [5]\nradius = [0.1]\n\
             samples_per_frame = [24000]\n\
             [shards]\nframes = 2\nchains = 1\n\
             [run.frames]\nstride = 10\n\
             [run.sampling]\nchains_per_frame = 3\nburn_in = 500\nstop = {stop}\n\
             [run.reduce]\njoints = [\"knee_r\"]\n"
        ),
    )
    .unwrap();
    let dir = t.join("c");
    let p = plan(&file, &dir, false).unwrap();
    // Frames split in 3 shards; chains never (the rule needs all three).
    assert_eq!(p.manifest.shards.len(), 3);
    assert!(p.manifest.shards.iter().all(|s| s.chains == [0, 3]));
    let o = run_all(&dir, ProgressMode::None, true).unwrap();
    assert!(o.failed.is_empty());
    let m = Manifest::load(&dir).unwrap();
    let mut shard_rows = String::new();
    for s in &m.shards {
        let d = std::fs::read_to_string(Layout::new(&dir).shard(s.index).join("diagnostics.csv"))
            .unwrap();
        if shard_rows.is_empty() {
            shard_rows = d;
        } else {
            shard_rows.extend(d.lines().skip(1).map(|l| format!("{l}\n")));
        }
    }
    assert_eq!(frame_stops(&shard_rows), direct);
    let merged = dir.join("results").join(&m.runs[0].entry.id);
    for f in ["range_ratio_lp.csv", "joint_force_knee_r.csv"] {
        assert_eq!(
            std::fs::read(merged.join(f)).unwrap(),
            bytes(&format!("t1/reduced/{f}")),
            "{f}"
        );
    }
    assert!(Path::new(&merged).exists());
}
