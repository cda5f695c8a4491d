//! MCAP sample-stream write throughput (`musclespace::stream`) at m = 43 and
//! 92 actuators: the default options against the alternatives that
//! `docs/mcap.md` weighs. Each iteration writes 64 batches x 1024 rows of a
//! bounded random walk (a stand-in for thin-1 chain output) to a file in
//! `CARGO_TARGET_TMPDIR` and finishes it (summary, fsync, rename).
//! Run: `cargo bench --bench stream` (also prints the file size ratios).
//! Under `cargo test` each runs once.

use std::path::Path;
use std::sync::OnceLock;

use divan::counter::{BytesCount, ItemsCount};
use divan::Bencher;
use musclespace::stream::{
    Compression, Precision, RunMetadata, SampleWriter, WriterOptions, SCHEMA_VERSION,
};

fn main() {
    if std::env::args().any(|a| a == "--bench") {
        print_size_ratios();
    }
    divan::main();
}

const ROWS_PER_BATCH: usize = 1024;
const BATCHES: usize = 64;
const MS: [usize; 2] = [43, 92];

/// The options compared: (name, precision, compression, chunk size).
const CONFIGS: [(&str, Precision, Compression, u64); 6] = [
    ("default", Precision::F32, Compression::Zstd(1), 1 << 20),
    ("f32_none", Precision::F32, Compression::None, 1 << 20),
    ("f32_lz4", Precision::F32, Compression::Lz4, 1 << 20),
    ("f32_zstd3", Precision::F32, Compression::Zstd(3), 1 << 20),
    (
        "f32_zstd1_4mib",
        Precision::F32,
        Compression::Zstd(1),
        4 << 20,
    ),
    ("f64_zstd1", Precision::F64, Compression::Zstd(1), 1 << 20),
];

/// Bounded random walk in [0, 1]^m, step 0.02 per coordinate (SplitMix64).
fn samples(m: usize) -> &'static [f64] {
    static DATA: [OnceLock<Vec<f64>>; 2] = [OnceLock::new(), OnceLock::new()];
    let slot = MS.iter().position(|&x| x == m).expect("m in MS");
    DATA[slot].get_or_init(|| {
        let mut s = 0x5EED_u64;
        let mut next = move || {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut a: Vec<f64> = (0..m).map(|_| next()).collect();
        let mut out = Vec::with_capacity(BATCHES * ROWS_PER_BATCH * m);
        for _ in 0..BATCHES * ROWS_PER_BATCH {
            for x in a.iter_mut() {
                *x = (*x + 0.04 * (next() - 0.5)).clamp(0.0, 1.0);
            }
            out.extend_from_slice(&a);
        }
        out
    })
}

fn meta(m: usize, precision: Precision) -> RunMetadata {
    RunMetadata {
        schema_version: SCHEMA_VERSION,
        config_toml: String::new(),
        seed: 1,
        crate_versions: Default::default(),
        inputs_hash: String::new(),
        actuator_names: (0..m).map(|i| format!("muscle_{i}")).collect(),
        n_muscles: m,
        coordinate_names: Vec::new(),
        frame_indices: vec![0],
        frame_times_s: vec![0.0],
        units: Default::default(),
        precision,
        extra: Default::default(),
    }
}

/// Writes the whole data set once; returns the file size.
fn write(path: &Path, m: usize, opts: &WriterOptions) -> u64 {
    let data = samples(m);
    let mut w = SampleWriter::create(path, &meta(m, opts.precision), opts).unwrap();
    for (i, batch) in data.chunks(ROWS_PER_BATCH * m).enumerate() {
        w.write_batch(0, 0, (i * ROWS_PER_BATCH) as u64, batch)
            .unwrap();
    }
    w.finish().unwrap();
    std::fs::metadata(path).unwrap().len()
}

fn opts(config: usize) -> WriterOptions {
    let (_, precision, compression, chunk_size_bytes) = CONFIGS[config];
    WriterOptions {
        compression,
        chunk_size_bytes,
        precision,
    }
}

fn run(bencher: Bencher, m: usize, config: usize) {
    let opts = opts(config);
    let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
    let path = dir.path().join("bench.mcap");
    let n = (BATCHES * ROWS_PER_BATCH) as u64;
    samples(m);
    bencher
        .counter(ItemsCount::new(n))
        .counter(BytesCount::new(n * (m * opts.precision.width()) as u64))
        .bench(|| write(&path, m, &opts));
}

fn print_size_ratios() {
    let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
    println!("file size / raw f32 payload ({BATCHES}x{ROWS_PER_BATCH} rows, random walk):");
    for m in MS {
        let raw = (BATCHES * ROWS_PER_BATCH * m * 4) as f64;
        for (c, (name, ..)) in CONFIGS.iter().enumerate() {
            let size = write(&dir.path().join("r.mcap"), m, &opts(c)) as f64;
            println!("  m={m:<3} {name:<15} ratio raw/size {:.3}", raw / size);
        }
    }
}

#[divan::bench(args = MS, sample_count = 10, sample_size = 1)]
fn default(bencher: Bencher, m: usize) {
    run(bencher, m, 0);
}

#[divan::bench(args = MS, sample_count = 10, sample_size = 1)]
fn f32_none(bencher: Bencher, m: usize) {
    run(bencher, m, 1);
}

#[divan::bench(args = MS, sample_count = 10, sample_size = 1)]
fn f32_lz4(bencher: Bencher, m: usize) {
    run(bencher, m, 2);
}

#[divan::bench(args = MS, sample_count = 10, sample_size = 1)]
fn f32_zstd3(bencher: Bencher, m: usize) {
    run(bencher, m, 3);
}

#[divan::bench(args = MS, sample_count = 10, sample_size = 1)]
fn f32_zstd1_4mib(bencher: Bencher, m: usize) {
    run(bencher, m, 4);
}

#[divan::bench(args = MS, sample_count = 10, sample_size = 1)]
fn f64_zstd1(bencher: Bencher, m: usize) {
    run(bencher, m, 5);
}
