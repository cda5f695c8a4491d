//! MCAP sample streams (`musclespace::stream`): round trips in Rust and
//! Python, recovery of cut files, indexed frame reads, deterministic bytes.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;

use musclespace::stream::{
    Batch, Compression, FrameReference, Precision, RunMetadata, SampleReader, SampleWriter,
    WriterOptions, SCHEMA_VERSION,
};

/// SplitMix64: tiny, seedable, enough for test data and cut offsets.
struct SplitMix(u64);
impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

const N_COLS: usize = 7;

fn meta(precision: Precision, frames: &[usize]) -> RunMetadata {
    RunMetadata {
        schema_version: SCHEMA_VERSION,
        config_toml: "[chains]\nn_chains = 3\n".into(),
        seed: 42,
        crate_versions: BTreeMap::from([("musclespace".into(), "0.1.0".into())]),
        inputs_hash: "deadbeef".into(),
        actuator_names: (0..N_COLS).map(|i| format!("act_{i}")).collect(),
        n_muscles: 5,
        coordinate_names: vec!["hip_flexion_r".into(), "knee_angle_r".into()],
        frame_indices: frames.to_vec(),
        frame_times_s: frames.iter().map(|&f| 0.01 * f as f64 + 0.1).collect(),
        units: BTreeMap::from([("activation".into(), "1".into())]),
        precision,
        extra: Default::default(),
    }
}

fn reference(frame_idx: usize, rng: &mut SplitMix) -> FrameReference {
    let v = |rng: &mut SplitMix| (0..N_COLS).map(|_| rng.unit()).collect::<Vec<_>>();
    let mut range_max = v(rng);
    range_max[0] = f64::NAN;
    range_max[1] = f64::INFINITY;
    FrameReference {
        frame_idx,
        time_s: 0.01 * frame_idx as f64 + 0.1,
        status: if frame_idx.is_multiple_of(2) {
            "optimal"
        } else {
            "infeasible"
        }
        .into(),
        status_json: r#"{"iterations": 12}"#.into(),
        j_act: v(rng),
        range_min: v(rng),
        range_max,
        lo: vec![0.0; N_COLS],
        hi: vec![f64::NEG_INFINITY; N_COLS],
    }
}

/// The written call sequence: references and batches interleaved over
/// frames and chains, as parallel chains would write them.
struct Plan {
    refs: Vec<FrameReference>,
    /// In write order; a reference is written before batch `ref_before[i]`.
    batches: Vec<Batch>,
    ref_before: Vec<usize>,
}

fn plan(frames: &[usize], n_chains: usize, batches_per_chain: usize, rows: usize) -> Plan {
    let mut rng = SplitMix(7);
    let (mut refs, mut batches, mut ref_before) = (Vec::new(), Vec::new(), Vec::new());
    for &f in frames {
        refs.push(reference(f, &mut rng));
        ref_before.push(batches.len());
        for b in 0..batches_per_chain {
            for c in 0..n_chains {
                // Fractions with full 53-bit mantissas: f32 storage must round.
                let samples = (0..rows * N_COLS).map(|_| rng.unit()).collect();
                batches.push(Batch {
                    frame_idx: f,
                    chain_idx: c,
                    first_step: (b * rows) as u64,
                    n_cols: N_COLS,
                    samples,
                });
            }
        }
    }
    Plan {
        refs,
        batches,
        ref_before,
    }
}

/// Writes `plan` up to (not including) batch `upto`; returns the writer.
fn write_prefix(path: &Path, p: &Plan, opts: &WriterOptions, frames: &[usize]) -> SampleWriter {
    let mut w = SampleWriter::create(path, &meta(opts.precision, frames), opts).unwrap();
    let mut next_ref = 0;
    for (i, b) in p.batches.iter().enumerate() {
        while next_ref < p.refs.len() && p.ref_before[next_ref] == i {
            w.write_reference(&p.refs[next_ref]).unwrap();
            next_ref += 1;
        }
        w.write_batch(b.frame_idx, b.chain_idx, b.first_step, &b.samples)
            .unwrap();
    }
    w
}

fn write_file(path: &Path, p: &Plan, opts: &WriterOptions, frames: &[usize]) {
    write_prefix(path, p, opts, frames).finish().unwrap();
}

fn stored(b: &Batch, precision: Precision) -> Batch {
    let mut b = b.clone();
    if precision == Precision::F32 {
        b.samples.iter_mut().for_each(|x| *x = *x as f32 as f64);
    }
    b
}

fn expected_frame(p: &Plan, frame: usize, precision: Precision) -> Vec<Batch> {
    let mut v: Vec<Batch> = p
        .batches
        .iter()
        .filter(|b| b.frame_idx == frame)
        .map(|b| stored(b, precision))
        .collect();
    v.sort_by_key(|b| (b.chain_idx, b.first_step));
    v
}

fn same_reference(a: &FrameReference, b: &FrameReference) -> bool {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    a.frame_idx == b.frame_idx
        && a.time_s.to_bits() == b.time_s.to_bits()
        && (a.status.as_str(), a.status_json.as_str()) == (b.status.as_str(), b.status_json.as_str())
        && [(&a.j_act, &b.j_act), (&a.range_min, &b.range_min)]
            .into_iter()
            .chain([(&a.lo, &b.lo), (&a.hi, &b.hi)])
            .all(|(x, y)| bits(x) == bits(y))
        // NaN != NaN, so compare bit patterns (our NaN is the canonical one).
        && bits(&a.range_max) == bits(&b.range_max)
}

const FRAMES: [usize; 3] = [3, 5, 11];

fn small_chunks(precision: Precision) -> WriterOptions {
    WriterOptions {
        chunk_size_bytes: 4096,
        precision,
        ..WriterOptions::default()
    }
}

fn check_round_trip(precision: Precision, compression: Compression) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("samples.mcap");
    let p = plan(&FRAMES, 3, 4, 16);
    let opts = WriterOptions {
        compression,
        ..small_chunks(precision)
    };
    write_file(&path, &p, &opts, &FRAMES);
    assert!(!dir.path().join("samples.mcap.partial").exists());

    let r = SampleReader::open(&path).unwrap();
    assert!(r.is_complete(), "{:?}", r.recovery_note());
    assert_eq!(r.metadata(), &meta(precision, &FRAMES));
    assert_eq!(r.frames(), FRAMES.to_vec());
    for &f in &FRAMES {
        assert_eq!(
            r.frame_batches(f).unwrap(),
            expected_frame(&p, f, precision)
        );
    }
    assert!(r.frame_batches(4).unwrap().is_empty());
    let refs = r.references().unwrap();
    assert_eq!(refs.len(), p.refs.len());
    assert!(refs.iter().zip(&p.refs).all(|(a, b)| same_reference(a, b)));
}

#[test]
fn stream_round_trip_f64_is_exact() {
    check_round_trip(Precision::F64, Compression::Zstd(1));
    check_round_trip(Precision::F64, Compression::Lz4);
}

#[test]
fn stream_round_trip_f32_equals_the_f32_cast() {
    check_round_trip(Precision::F32, Compression::Zstd(1));
    check_round_trip(Precision::F32, Compression::None);
}

#[test]
fn stream_frame_batches_reads_only_that_frames_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("samples.mcap");
    let frames: Vec<usize> = (0..10).collect();
    let p = plan(&frames, 2, 6, 32);
    write_file(&path, &p, &small_chunks(Precision::F64), &frames);
    let file_len = std::fs::metadata(&path).unwrap().len();

    let r = SampleReader::open(&path).unwrap();
    assert!(r.is_complete());
    let before = r.chunk_bytes_read();
    let got = r.frame_batches(6).unwrap();
    let read = r.chunk_bytes_read() - before;
    assert_eq!(got, expected_frame(&p, 6, Precision::F64));
    // One frame is a tenth of the data; allow a chunk of overlap each side.
    assert!(
        read < file_len / 10 + 3 * 4096,
        "read {read} of {file_len} bytes"
    );
}

#[test]
fn stream_identical_calls_give_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let p = plan(&FRAMES, 2, 3, 8);
    let files: Vec<PathBuf> = ["a.mcap", "b.mcap"]
        .iter()
        .map(|n| dir.path().join(n))
        .collect();
    for path in &files {
        write_file(path, &p, &WriterOptions::default(), &FRAMES);
    }
    let a = std::fs::read(&files[0]).unwrap();
    assert_eq!(a, std::fs::read(&files[1]).unwrap());
}

/// Written batch positions recovered from a (possibly partial) file; asserts
/// every recovered batch equals the written one.
fn recovered_positions(r: &SampleReader, p: &Plan, precision: Precision) -> Vec<usize> {
    let pos: HashMap<(usize, usize, u64), usize> = p
        .batches
        .iter()
        .enumerate()
        .map(|(i, b)| ((b.frame_idx, b.chain_idx, b.first_step), i))
        .collect();
    let mut out = Vec::new();
    for f in r.frames() {
        for b in r.frame_batches(f).unwrap() {
            let i = pos[&(b.frame_idx, b.chain_idx, b.first_step)];
            assert_eq!(b, stored(&p.batches[i], precision), "wrong data recovered");
            out.push(i);
        }
    }
    out.sort();
    out
}

#[test]
fn stream_cut_files_recover_a_prefix_or_fail_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    let p = plan(&FRAMES, 3, 6, 16);
    write_file(&path, &p, &small_chunks(Precision::F32), &FRAMES);
    let bytes = std::fs::read(&path).unwrap();

    let mut rng = SplitMix(2024);
    let mut cuts: Vec<usize> = (0..24)
        .map(|_| (rng.next_u64() % bytes.len() as u64) as usize)
        .collect();
    cuts.extend([0, 5, 8, 9, 200, bytes.len() - 1]);
    cuts.sort();
    let mut last_n = 0;
    for cut in cuts {
        let cut_path = dir.path().join(format!("cut-{cut}.mcap"));
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        match SampleReader::open(&cut_path) {
            Ok(r) => {
                assert!(!r.is_complete(), "cut at {cut} reported complete");
                assert!(r.recovery_note().is_some());
                assert_eq!(r.metadata(), &meta(Precision::F32, &FRAMES));
                let got = recovered_positions(&r, &p, Precision::F32);
                assert_eq!(got, (0..got.len()).collect::<Vec<_>>(), "not a prefix");
                assert!(got.len() >= last_n, "a longer cut recovered less");
                last_n = got.len();
                let refs = r.references().unwrap();
                assert!(refs.iter().zip(&p.refs).all(|(a, b)| same_reference(a, b)));
            }
            Err(e) => {
                let msg = format!("{e:#}");
                assert!(msg.contains(&format!("cut-{cut}.mcap")), "{msg}");
                assert_eq!(
                    last_n, 0,
                    "cut at {cut} failed after a shorter one opened: {msg}"
                );
            }
        }
    }
    assert!(last_n > 0, "no cut recovered anything");
}

#[test]
fn stream_flipped_bytes_give_errors_not_wrong_data() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    let p = plan(&FRAMES, 2, 4, 16);
    write_file(&path, &p, &small_chunks(Precision::F64), &FRAMES);
    let bytes = std::fs::read(&path).unwrap();
    let mut rng = SplitMix(99);
    for k in 0..24 {
        let mut bad = bytes.clone();
        let at = (rng.next_u64() % bytes.len() as u64) as usize;
        bad[at] ^= 1 << (k % 8);
        let bad_path = dir.path().join(format!("bad-{at}.mcap"));
        std::fs::write(&bad_path, &bad).unwrap();
        // Open may fail; if it opens, each frame is right or an error.
        let Ok(r) = SampleReader::open(&bad_path) else {
            continue;
        };
        for f in r.frames() {
            if let Ok(got) = r.frame_batches(f) {
                // A flipped log_time can move a batch between frames, so
                // check each batch against what was written for its key.
                for b in got {
                    let want = p.batches.iter().find(|w| {
                        (w.frame_idx, w.chain_idx, w.first_step)
                            == (b.frame_idx, b.chain_idx, b.first_step)
                    });
                    assert_eq!(Some(&b), want, "wrong data after flipping byte {at}");
                }
            }
        }
    }
}

#[test]
fn stream_killed_writer_leaves_a_readable_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("samples.mcap");
    let frames: Vec<usize> = (0..4).collect();
    let p = plan(&frames, 2, 8, 64);
    let w = write_prefix(&path, &p, &small_chunks(Precision::F64), &frames);
    // A kill: nothing more is flushed, no summary, no rename.
    std::mem::forget(w);
    assert!(!path.exists());

    let r = SampleReader::open(&path).unwrap();
    assert!(r.path().ends_with("samples.mcap.partial"));
    assert!(!r.is_complete());
    let got = recovered_positions(&r, &p, Precision::F64);
    assert_eq!(got, (0..got.len()).collect::<Vec<_>>());
    // A reference flushes everything before it.
    assert!(got.len() >= *p.ref_before.last().unwrap());
}

#[test]
fn stream_dropped_writer_is_indexed_but_not_complete() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("samples.mcap");
    let p = plan(&FRAMES, 2, 2, 8);
    drop(write_prefix(
        &path,
        &p,
        &small_chunks(Precision::F64),
        &FRAMES,
    ));
    let r = SampleReader::open(&path).unwrap();
    assert!(!r.is_complete());
    assert_eq!(r.recovery_note(), None);
    assert_eq!(
        r.frame_batches(5).unwrap(),
        expected_frame(&p, 5, Precision::F64)
    );
}

#[test]
fn stream_bad_files_and_calls_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.mcap");
    let err = format!("{:#}", SampleReader::open(&missing).err().unwrap());
    assert!(err.contains("missing.mcap"), "{err}");

    let garbage = dir.path().join("garbage.mcap");
    std::fs::write(&garbage, b"definitely not an mcap file").unwrap();
    let err = format!("{:#}", SampleReader::open(&garbage).err().unwrap());
    assert!(
        err.contains("garbage.mcap") && err.contains("MCAP"),
        "{err}"
    );

    let foreign = dir.path().join("foreign.mcap");
    let mut w = mcap::Writer::new(std::fs::File::create(&foreign).unwrap()).unwrap();
    w.finish().unwrap();
    drop(w);
    let err = format!("{:#}", SampleReader::open(&foreign).err().unwrap());
    assert!(err.contains("not a musclespace"), "{err}");

    let path = dir.path().join("s.mcap");
    let m = meta(Precision::F32, &FRAMES);
    let f64_opts = small_chunks(Precision::F64);
    assert!(SampleWriter::create(&path, &m, &f64_opts).is_err());
    let mut w = SampleWriter::create(&path, &m, &small_chunks(Precision::F32)).unwrap();
    assert!(w.write_batch(3, 0, 0, &[0.5; N_COLS + 1]).is_err());
    assert!(w.write_batch(4, 0, 0, &[0.5; N_COLS]).is_err());
    assert!(w.write_batch(3, 0, 0, &[]).is_err());
    w.write_batch(3, 0, 0, &[0.5; N_COLS]).unwrap();
    w.finish().unwrap();
}

#[test]
fn stream_python_reader_matches() {
    let have = Command::new("python3")
        .args(["-c", "import mcap, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        let msg = "python3 with the `mcap` and `numpy` packages is needed (pip install mcap numpy)";
        if std::env::var("CI").as_deref() == Ok("true") {
            panic!("{msg}");
        }
        eprintln!("SKIP stream_python_reader_matches: {msg}");
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/read_samples.py");
    let dir = tempfile::tempdir().unwrap();
    for precision in [Precision::F32, Precision::F64] {
        let path = dir.path().join("samples.mcap");
        let dump = dir.path().join("dump.json");
        let p = plan(&FRAMES, 3, 3, 10);
        write_file(&path, &p, &small_chunks(precision), &FRAMES);
        let out = Command::new("python3")
            .arg(&script)
            .arg(&path)
            .arg("--dump")
            .arg(&dump)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&dump).unwrap()).unwrap();
        let names: Vec<String> = serde_json::from_value(json["actuator_names"].clone()).unwrap();
        assert_eq!(names, meta(precision, &FRAMES).actuator_names);
        let frames = json["frames"].as_object().unwrap();
        assert_eq!(frames.len(), FRAMES.len());
        for &f in &FRAMES {
            let rows: Vec<Vec<f64>> =
                serde_json::from_value(frames[&f.to_string()].clone()).unwrap();
            let want: Vec<f64> = expected_frame(&p, f, precision)
                .into_iter()
                .flat_map(|b| b.samples)
                .collect();
            assert!(rows.iter().all(|r| r.len() == N_COLS));
            let got: Vec<f64> = rows.into_iter().flatten().collect();
            assert_eq!(
                got.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                "frame {f}, {precision:?}"
            );
        }
    }
}

/// Reliability round 2, item 2: every message carries its run's identity
/// (`publish_time`), so a chunk spliced in from another run's file (here
/// seed 43 instead of 42, other values, every CRC valid) is refused when it
/// is read instead of changing the tables; the unspliced files read.
#[test]
fn item02_a_chunk_spliced_from_another_run_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let opts = WriterOptions {
        compression: Compression::None,
        ..small_chunks(Precision::F64)
    };
    let write = |name: &str, seed: u64, value: f64| {
        let path = dir.path().join(name);
        let m = RunMetadata {
            seed,
            ..meta(Precision::F64, &FRAMES)
        };
        let mut w = SampleWriter::create(&path, &m, &opts).unwrap();
        for &f in &FRAMES {
            for c in 0..2 {
                w.write_batch(f, c, 0, &[value; N_COLS * 100]).unwrap();
            }
        }
        w.finish().unwrap();
        std::fs::read(&path).unwrap()
    };
    let (a, b) = (write("a.mcap", 42, 0.5), write("b.mcap", 43, 0.25));
    assert_eq!(
        a.len(),
        b.len(),
        "same layout: the splice keeps every offset"
    );
    // The bytes where the two files differ, past the metadata record: the
    // sample chunks. Take the second half of them from b.
    let diff: Vec<usize> = (0..a.len()).filter(|&i| a[i] != b[i]).collect();
    let mid = diff[diff.len() / 2];
    let mut spliced = a.clone();
    spliced[mid..].copy_from_slice(&b[mid..]);
    // b's summary has b's chunk CRCs and offsets, equal to a's layout; keep
    // a's metadata record (the start of the file) so the file says "seed 42".
    let path = dir.path().join("spliced.mcap");
    std::fs::write(&path, &spliced).unwrap();
    for name in ["a.mcap", "b.mcap"] {
        let r = SampleReader::open(&dir.path().join(name)).unwrap();
        for &f in &FRAMES {
            r.frame_batches(f).unwrap();
        }
    }
    let r = SampleReader::open(&path).unwrap();
    assert_eq!(r.metadata().seed, 42);
    // A frame either reads as a's draws or is refused (the cut itself falls
    // inside one chunk, whose CRC then fails); b's whole chunks say why.
    let mut refused = Vec::new();
    for &f in &FRAMES {
        match r.frame_batches(f) {
            Ok(batches) => {
                assert!(batches.iter().all(|b| b.samples.iter().all(|&x| x == 0.5)));
            }
            Err(e) => refused.push(format!("{e:#}")),
        }
    }
    assert!(
        refused
            .iter()
            .any(|e| e.contains("another run") && e.contains("spliced")),
        "{refused:?}"
    );
}
