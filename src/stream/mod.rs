//! MCAP sample streams: every kept MCMC draw, plus the run metadata and the
//! per-frame deterministic references, in one file per run (or shard) that a
//! lab can keep, share and re-read in Python with the official `mcap` package.
//!
//! The on-disk schema is described (and versioned) in `docs/mcap.md`; the
//! constants below are its names. In short:
//! - metadata record [`RUN_METADATA_NAME`]: [`RunMetadata`] as JSON, written
//!   first so that a killed run's file still says what it holds;
//! - topic [`SAMPLES_TOPIC`], encoding [`SAMPLES_ENCODING`]: one message per
//!   batch, a 25-byte little-endian header then the row-major payload;
//! - topic [`REFERENCE_TOPIC`], encoding `json`: one [`FrameReference`] per
//!   frame, each alone in its own small chunk so it is cheap to find;
//! - every message has `log_time = frame_idx` (not nanoseconds): the chunk
//!   index then works as a frame index; and `publish_time` = the run's
//!   [`RunMetadata::identity`], so a chunk spliced in from another run (or
//!   another shard) is refused by the reader;
//! - metadata record [`END_METADATA_NAME`]: written by `finish()` only.
//!
//! Writers write `<path>.partial` and rename it on `finish()`; readers
//! recover complete chunks from a killed run (see [`SampleReader::open`]).

mod format;
mod reader;
mod records;
mod scan;
mod writer;

use std::collections::BTreeMap;

pub use reader::SampleReader;

pub use crate::error::StreamError;
pub use writer::{partial_path, Compression, SampleWriter, WriterOptions};

/// Version of the file layout described in `docs/mcap.md`. Bump it on any
/// change a v1 reader would misread; readers refuse newer versions.
pub const SCHEMA_VERSION: u32 = 1;
/// MCAP header profile of musclespace sample files.
pub const PROFILE: &str = "musclespace";
/// Name of the metadata record holding [`RunMetadata`] (key `run_json`).
pub const RUN_METADATA_NAME: &str = "musclespace.run";
/// Name of the metadata record `finish()` writes last; its absence means the
/// writer never finished (killed, or dropped after an error).
pub const END_METADATA_NAME: &str = "musclespace.end";
/// Topic of the sample batches.
pub const SAMPLES_TOPIC: &str = "/samples";
/// Message encoding of [`SAMPLES_TOPIC`]; the header layout is in `format.rs`.
pub const SAMPLES_ENCODING: &str = "musclespace.samples.v1";
/// Topic of the per-frame deterministic references (JSON).
pub const REFERENCE_TOPIC: &str = "/reference";

/// What a sample file is about: enough to re-analyse it without the run
/// directory (config text, seed, inputs hash, column names and units).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunMetadata {
    /// Must equal [`SCHEMA_VERSION`] when writing.
    pub schema_version: u32,
    /// The run config text, verbatim.
    pub config_toml: String,
    pub seed: u64,
    /// Crate name -> version, e.g. `musclespace` and `musclespace-samplers`.
    pub crate_versions: BTreeMap<String, String>,
    /// Hex hash of the problem inputs (computed by the caller).
    pub inputs_hash: String,
    /// Column names of each sample row: muscles, then reserve actuators.
    pub actuator_names: Vec<String>,
    /// The first `n_muscles` columns are muscles.
    pub n_muscles: usize,
    pub coordinate_names: Vec<String>,
    /// Frames of the run; every batch and reference must name one of them.
    pub frame_indices: Vec<usize>,
    /// Time of each entry of `frame_indices`, seconds.
    pub frame_times_s: Vec<f64>,
    /// Quantity -> unit, e.g. `"activation" -> "1 (force / max isometric force)"`.
    pub units: BTreeMap<String, String>,
    /// Storage precision of the sample payloads; must equal
    /// [`WriterOptions::precision`].
    pub precision: Precision,
    /// Extension records by name (JSON text), e.g. `"reduce_contexts"`: the
    /// per-frame reducer contexts, so `musclespace reduce` needs only this file.
    #[serde(default)]
    pub extra: BTreeMap<String, String>,
}

impl RunMetadata {
    /// The run's identity in every message (`publish_time`): FNV-1a over
    /// this metadata as JSON, so it binds each batch to the config, seed,
    /// inputs hash and frames of the file it was written into.
    pub fn identity(&self) -> u64 {
        let json = serde_json::to_string(self).unwrap_or_default();
        json.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
        })
    }
}

/// Storage precision of sample values.
///
/// `F32` (the default) halves the file. Rounding to f32 costs at most
/// 2^-24 ≈ 6e-8 relative error per value (1 ULP of f32 ≈ 1.2e-7), far below
/// the Monte Carlo error of any statistic of the samples, but enough that
/// `R·diag(F)·a = τ` re-checked on stored f32 rows holds only to ~1e-6
/// relative. Use `F64` to keep the chain's values bit for bit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    F64,
}

impl Precision {
    /// Bytes per stored value.
    pub fn width(self) -> usize {
        match self {
            Precision::F32 => 4,
            Precision::F64 => 8,
        }
    }
}

/// The deterministic solutions of one frame (J_act optimum and per-actuator
/// ranges), stored next to the samples so that a file is self-contained.
/// Infeasible frames may carry empty or non-finite vectors: non-finite
/// values are stored as the JSON strings `"nan"`, `"inf"`, `"-inf"`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameReference {
    pub frame_idx: usize,
    #[serde(with = "format::json_f64")]
    pub time_s: f64,
    /// `"optimal"`, `"infeasible"`, ...
    pub status: String,
    /// Solver status details as JSON text.
    pub status_json: String,
    #[serde(with = "format::json_f64_vec")]
    pub j_act: Vec<f64>,
    #[serde(with = "format::json_f64_vec")]
    pub range_min: Vec<f64>,
    #[serde(with = "format::json_f64_vec")]
    pub range_max: Vec<f64>,
    #[serde(with = "format::json_f64_vec")]
    pub lo: Vec<f64>,
    #[serde(with = "format::json_f64_vec")]
    pub hi: Vec<f64>,
}

/// One stored batch: `samples` is row-major `n_rows × n_cols`, widened to
/// f64 (exactly) when the file stores f32.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    pub frame_idx: usize,
    pub chain_idx: usize,
    pub first_step: u64,
    pub n_cols: usize,
    pub samples: Vec<f64>,
}

impl Batch {
    pub fn n_rows(&self) -> usize {
        self.samples.len() / self.n_cols.max(1)
    }
}
