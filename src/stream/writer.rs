//! Writes a sample file: `<path>.partial` while running, renamed to `path`
//! by `finish()`, so a file under the final name is always complete.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use crate::ensure;
use crate::error::Context;

use super::format::{self, encode_samples};
use super::{
    FrameReference, Precision, RunMetadata, END_METADATA_NAME, PROFILE, REFERENCE_TOPIC,
    RUN_METADATA_NAME, SAMPLES_ENCODING, SAMPLES_TOPIC, SCHEMA_VERSION,
};

/// Chunk compression. Levels are zstd's (1 = fastest; 0 = zstd's default, 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Compression {
    Zstd(u32),
    Lz4,
    None,
}

/// How to write; `Default` is the measured choice in `docs/mcap.md`:
/// f32, zstd level 1, 1 MiB chunks.
#[derive(Clone, Debug, PartialEq)]
pub struct WriterOptions {
    pub compression: Compression,
    /// Target uncompressed chunk size. Larger compresses a little better;
    /// a killed run loses at most about one chunk, and `frame_batches` reads
    /// whole chunks.
    pub chunk_size_bytes: u64,
    pub precision: Precision,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd(1),
            chunk_size_bytes: 1 << 20,
            precision: Precision::F32,
        }
    }
}

/// Streams batches into an MCAP file. Identical call sequences give
/// byte-identical files: nothing in the file depends on the clock, the
/// thread count or hash order (zstd runs single-threaded: rayon owns the
/// cores).
pub struct SampleWriter {
    mcap: mcap::Writer<BufWriter<File>>,
    partial_path: PathBuf,
    final_path: PathBuf,
    n_cols: usize,
    precision: Precision,
    frames: BTreeSet<usize>,
    samples_channel: u16,
    reference_channel: u16,
    samples_seq: u32,
    reference_seq: u32,
    /// [`RunMetadata::identity`], the `publish_time` of every message.
    identity: u64,
    n_rows_total: u64,
    buf: Vec<u8>,
}

/// Largest encoded batch (header + payload); readers refuse chunks over
/// 1 GiB, so split bigger batches (this is ~2.9e5 rows at m = 92, f64).
pub(crate) const MAX_BATCH_BYTES: usize = 256 << 20;

/// `<path>.partial`: where a writer writes until `finish()`.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".partial");
    PathBuf::from(name)
}

fn check_metadata(meta: &RunMetadata, opts: &WriterOptions) -> crate::error::Result<()> {
    ensure!(
        meta.schema_version == SCHEMA_VERSION,
        "RunMetadata.schema_version is {}, this writer writes {SCHEMA_VERSION}",
        meta.schema_version
    );
    ensure!(
        !meta.actuator_names.is_empty(),
        "RunMetadata.actuator_names is empty"
    );
    ensure!(
        meta.actuator_names.len() <= u32::MAX as usize,
        "too many actuators"
    );
    ensure!(
        meta.n_muscles <= meta.actuator_names.len(),
        "RunMetadata.n_muscles ({}) exceeds the {} actuator names",
        meta.n_muscles,
        meta.actuator_names.len()
    );
    ensure!(
        meta.frame_indices.len() == meta.frame_times_s.len(),
        "RunMetadata has {} frame indices but {} frame times",
        meta.frame_indices.len(),
        meta.frame_times_s.len()
    );
    ensure!(
        meta.frame_times_s.iter().all(|t| t.is_finite()),
        "RunMetadata.frame_times_s has a non-finite time"
    );
    ensure!(
        meta.frame_indices.iter().all(|&f| f <= u32::MAX as usize),
        "RunMetadata.frame_indices must fit in u32"
    );
    ensure!(
        meta.precision == opts.precision,
        "RunMetadata.precision ({:?}) differs from WriterOptions.precision ({:?})",
        meta.precision,
        opts.precision
    );
    Ok(())
}

impl SampleWriter {
    /// Creates `<path>.partial` (truncating any stale one) and writes the
    /// header, the run metadata record and the channel definitions.
    pub fn create(
        path: &Path,
        meta: &RunMetadata,
        opts: &WriterOptions,
    ) -> crate::error::Result<Self> {
        check_metadata(meta, opts).with_context(|| format!("creating {}", path.display()))?;
        ensure!(opts.chunk_size_bytes > 0, "chunk_size_bytes must be > 0");
        let partial_path = partial_path(path);
        let ctx = || format!("creating {}", partial_path.display());
        let file = crate::output::create_fresh(&partial_path).with_context(ctx)?;
        let (compression, level) = match opts.compression {
            Compression::Zstd(level) => (Some(mcap::Compression::Zstd), level),
            Compression::Lz4 => (Some(mcap::Compression::Lz4), 0),
            Compression::None => (None, 0),
        };
        let mcap_opts = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!(
                "musclespace/{} {}",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ))
            .compression(compression)
            .compression_level(level)
            .compression_threads(0)
            .chunk_size(Some(opts.chunk_size_bytes));
        let mut mcap = mcap_opts
            .create(BufWriter::with_capacity(256 << 10, file))
            .with_context(ctx)?;

        let meta_map = format::encode_run_metadata(meta).with_context(ctx)?;
        mcap.write_metadata(&mcap::records::Metadata {
            name: RUN_METADATA_NAME.to_string(),
            metadata: meta_map,
        })
        .with_context(ctx)?;

        let n_cols = meta.actuator_names.len();
        let samples_meta = BTreeMap::from([
            (
                "dtype".to_string(),
                format!("{:?}", opts.precision).to_lowercase(),
            ),
            ("n_cols".to_string(), n_cols.to_string()),
            ("layout".to_string(), "row-major".to_string()),
        ]);
        let samples_channel = mcap
            .add_channel(0, SAMPLES_TOPIC, SAMPLES_ENCODING, &samples_meta)
            .with_context(ctx)?;
        let schema = mcap
            .add_schema(
                "musclespace.FrameReference",
                "jsonschema",
                format::REFERENCE_JSON_SCHEMA.as_bytes(),
            )
            .with_context(ctx)?;
        let reference_channel = mcap
            .add_channel(schema, REFERENCE_TOPIC, "json", &BTreeMap::new())
            .with_context(ctx)?;
        Ok(Self {
            mcap,
            partial_path,
            final_path: path.to_path_buf(),
            n_cols,
            precision: opts.precision,
            frames: meta.frame_indices.iter().copied().collect(),
            samples_channel,
            reference_channel,
            samples_seq: 0,
            reference_seq: 0,
            identity: meta.identity(),
            n_rows_total: 0,
            buf: Vec::new(),
        })
    }

    fn ctx(&self) -> String {
        format!("writing {}", self.partial_path.display())
    }

    /// Writes one frame's reference in a chunk of its own (flushed to the OS
    /// at once), so `references()` reads only these small chunks.
    pub fn write_reference(&mut self, r: &FrameReference) -> crate::error::Result<()> {
        ensure!(
            self.frames.contains(&r.frame_idx),
            "reference for frame {} which is not in RunMetadata.frame_indices",
            r.frame_idx
        );
        let json = serde_json::to_vec(r).context("serialising reference")?;
        let header = mcap::records::MessageHeader {
            channel_id: self.reference_channel,
            sequence: self.reference_seq,
            log_time: r.frame_idx as u64,
            publish_time: self.identity,
        };
        let ctx = self.ctx();
        self.mcap.flush().with_context(|| ctx.clone())?;
        self.mcap
            .write_to_known_channel(&header, &json)
            .with_context(|| ctx.clone())?;
        self.mcap.flush().with_context(|| ctx.clone())?;
        self.reference_seq = self.reference_seq.wrapping_add(1);
        Ok(())
    }

    /// Writes one batch of `samples.len() / n_cols` rows (row-major).
    pub fn write_batch(
        &mut self,
        frame_idx: usize,
        chain_idx: usize,
        first_step: u64,
        samples: &[f64],
    ) -> crate::error::Result<()> {
        let n_cols = self.n_cols;
        ensure!(
            !samples.is_empty() && samples.len().is_multiple_of(n_cols),
            "batch of {} values is not a positive multiple of {n_cols} actuators",
            samples.len()
        );
        ensure!(
            self.frames.contains(&frame_idx),
            "batch for frame {frame_idx} which is not in RunMetadata.frame_indices"
        );
        ensure!(
            chain_idx <= u32::MAX as usize,
            "chain_idx {chain_idx} exceeds u32"
        );
        let n_rows = samples.len() / n_cols;
        let bytes = samples.len() * self.precision.width();
        ensure!(
            bytes <= MAX_BATCH_BYTES,
            "batch of {bytes} bytes exceeds {MAX_BATCH_BYTES}; split it"
        );
        encode_samples(
            &mut self.buf,
            frame_idx as u32,
            chain_idx as u32,
            first_step,
            n_cols as u32,
            self.precision,
            samples,
        );
        let header = mcap::records::MessageHeader {
            channel_id: self.samples_channel,
            sequence: self.samples_seq,
            log_time: frame_idx as u64,
            publish_time: self.identity,
        };
        let ctx = self.ctx();
        self.mcap
            .write_to_known_channel(&header, &self.buf)
            .with_context(|| ctx)?;
        self.samples_seq = self.samples_seq.wrapping_add(1);
        self.n_rows_total += n_rows as u64;
        Ok(())
    }

    /// Writes the end record, the summary (indexes) and the footer, syncs,
    /// and renames `<path>.partial` to `path` (replacing an older file).
    pub fn finish(mut self) -> crate::error::Result<()> {
        let ctx = self.ctx();
        let end = BTreeMap::from([
            ("n_batches".to_string(), self.samples_seq.to_string()),
            ("n_samples".to_string(), self.n_rows_total.to_string()),
            ("n_references".to_string(), self.reference_seq.to_string()),
        ]);
        self.mcap
            .write_metadata(&mcap::records::Metadata {
                name: END_METADATA_NAME.to_string(),
                metadata: end,
            })
            .with_context(|| ctx.clone())?;
        self.mcap.finish().with_context(|| ctx.clone())?;
        let file = self
            .mcap
            .into_inner()
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| ctx.clone())?;
        file.sync_all().with_context(|| ctx.clone())?;
        drop(file);
        std::fs::rename(&self.partial_path, &self.final_path).with_context(|| {
            format!(
                "renaming {} to {}",
                self.partial_path.display(),
                self.final_path.display()
            )
        })?;
        Ok(())
    }
}
