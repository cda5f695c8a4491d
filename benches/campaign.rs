//! `campaign run` on 4 shards (the built-in example: 51 frames, 13 frames x
//! 4 chains per shard) with a 1-thread and a 2-thread rayon pool; prints the
//! wall times and their ratio (1 thread / 2 threads: 2.0 = both cores fully
//! used). Run: `cargo bench --bench campaign`. Under `cargo test` it runs
//! once at a tiny size.

use musclespace::campaign::plan::plan;
use musclespace::campaign::run_all;
use musclespace::progress::ProgressMode;
use std::time::Instant;

fn campaign(dir: &std::path::Path, samples: u64, burn_in: u64) -> std::path::PathBuf {
    let p = dir.join("bench.toml");
    std::fs::write(
        &p,
        format!(
            "schema_version = 1\nname = \"bench\"\n\
             [[inputs]]\nname = \"example\"\nbuiltin = \"gait10dof18musc_walk\"\n\
             [shards]\nframes = 13\nchains = 4\n\
             [run.sampling]\nwalk = \"hit-and-run\"\nseed = 1\nsamples_per_frame = {samples}\n\
             chains_per_frame = 4\nthin = 10\nburn_in = {burn_in}\nradius = 0.1\n\
             [run.output]\nstore_samples = false\n"
        ),
    )
    .unwrap();
    p
}

/// Wall seconds of `campaign run` (plan excluded) on a pool of `threads`:
/// (the 4 shards, the merge).
fn time_run(
    file: &std::path::Path,
    root: &std::path::Path,
    threads: usize,
    rep: usize,
) -> (f64, f64) {
    let dir = root.join(format!("c{threads}_{rep}"));
    plan(file, &dir, false).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let t = Instant::now();
    let o = pool.install(|| run_all(&dir, ProgressMode::None, false).unwrap());
    let shards = t.elapsed().as_secs_f64();
    assert_eq!(o.ran.len(), 4);
    assert!(o.failed.is_empty());
    let t = Instant::now();
    pool.install(|| musclespace::campaign::merge::merge(&dir).unwrap());
    (shards, t.elapsed().as_secs_f64())
}

fn main() {
    let bench = std::env::args().any(|a| a == "--bench");
    let tmp = tempfile::tempdir().unwrap();
    let (samples, burn_in, reps) = if bench {
        (20_000, 5_000, 3)
    } else {
        (400, 200, 1)
    };
    let file = campaign(tmp.path(), samples, burn_in);
    // best[threads - 1] = (shards, merge, total)
    let mut best = [[f64::INFINITY; 3]; 2];
    for rep in 0..reps {
        for threads in [1, 2] {
            let (s, m) = time_run(&file, tmp.path(), threads, rep);
            let b = &mut best[threads - 1];
            *b = [b[0].min(s), b[1].min(m), b[2].min(s + m)];
        }
    }
    let [one, two] = best;
    println!(
        "campaign run, 4 shards, {samples} draws/frame x 51 frames, best of {reps} ({} cores):",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    for (i, what) in ["shards", "merge", "shards + merge"].iter().enumerate() {
        println!(
            "  {what:>14}: 1 thread {:.3} s, 2 threads {:.3} s, wall-time ratio {:.2}",
            one[i],
            two[i],
            one[i] / two[i]
        );
    }
}
