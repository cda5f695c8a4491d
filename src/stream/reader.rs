//! Reads a sample file without loading it: the chunk list comes from the
//! MCAP summary (complete files) or from one linear scan that stops at the
//! first incomplete or corrupt record (killed runs); afterwards both kinds
//! are read the same way, one indexed chunk at a time.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use crate::error::Context;
use crate::{bail, ensure};
use mcap::records::{op, ChunkIndex, Record};
use mcap::sans_io::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};

use super::format::{decode_run_metadata, decode_samples};
use super::records::{channel_ids, chunk_records, Index, RECORD_PREFIX};
use super::scan::scan;
use super::writer::partial_path;
use super::{
    Batch, FrameReference, RunMetadata, StreamError, END_METADATA_NAME, RUN_METADATA_NAME,
};

/// An open sample file. See [`SampleReader::open`] for which files open.
pub struct SampleReader {
    path: PathBuf,
    complete: bool,
    recovery_note: Option<String>,
    meta: RunMetadata,
    /// `meta.identity()`: every message must carry it.
    identity: u64,
    file: Mutex<File>,
    file_len: u64,
    chunks: Vec<ChunkIndex>,
    samples_channel: Option<u16>,
    reference_channel: Option<u16>,
    /// frame_idx -> positions in `chunks` holding that frame's samples.
    frame_chunks: BTreeMap<usize, Vec<usize>>,
    reference_chunks: Vec<usize>,
    chunk_bytes_read: AtomicU64,
}

impl SampleReader {
    /// Opens `path`, or `<path>.partial` when `path` does not exist.
    ///
    /// A file with an intact MCAP summary is read through its chunk and
    /// message indexes. Any other file (a killed run's `.partial`, a cut
    /// copy) is scanned once from the start; every message of every complete,
    /// CRC-valid chunk before the first incomplete or corrupt record is
    /// recovered, and the rest ignored ([`Self::recovery_note`] says where
    /// it stopped). Files that are not musclespace sample files, or lack the
    /// run metadata record, are errors naming the file.
    pub fn open(path: &Path) -> Result<Self, StreamError> {
        let path = if path.exists() {
            path.to_path_buf()
        } else {
            let partial = partial_path(path);
            if !partial.exists() {
                return Err(StreamError(crate::err!(
                    "{}: no such file (nor {})",
                    path.display(),
                    partial.display()
                )));
            }
            partial
        };
        Self::open_exact(&path)
            .with_context(|| format!("reading {}", path.display()))
            .map_err(StreamError)
    }

    fn open_exact(path: &Path) -> crate::error::Result<Self> {
        let mut file = File::open(path)?;
        let file_len = file.metadata()?.len();
        let mut magic = [0u8; 8];
        ensure!(
            file_len >= 8 && file.read_exact(&mut magic).is_ok() && magic == mcap::MAGIC,
            "not an MCAP file (no MCAP magic at the start)"
        );
        let (index, note) = match read_summary(&mut file, file_len) {
            Ok(Some(summary)) => (index_from_summary(&mut file, file_len, &summary)?, None),
            Ok(None) => scan(&mut file, file_len, "the file has no summary section")?,
            Err(e) => scan(&mut file, file_len, &format!("no readable summary ({e})"))?,
        };
        Ok(Self {
            path: path.to_path_buf(),
            complete: index.ended && note.is_none(),
            recovery_note: note,
            identity: index.meta.identity(),
            meta: index.meta,
            file: Mutex::new(file),
            file_len,
            chunks: index.chunks,
            samples_channel: index.samples_channel,
            reference_channel: index.reference_channel,
            frame_chunks: index.frame_chunks,
            reference_chunks: index.reference_chunks,
            chunk_bytes_read: AtomicU64::new(0),
        })
    }

    /// True when the writer's `finish()` completed: the end record and the
    /// MCAP summary are both present.
    pub fn is_complete(&self) -> bool {
        self.complete
    }

    /// For files opened by linear scan: why, and where the scan stopped.
    pub fn recovery_note(&self) -> Option<&str> {
        self.recovery_note.as_deref()
    }

    /// The file actually opened (`path` or `<path>.partial`).
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn metadata(&self) -> &RunMetadata {
        &self.meta
    }

    /// Bytes of chunk records read so far by `frame_batches`/`references`
    /// (shows that a frame read touches only its chunks).
    pub fn chunk_bytes_read(&self) -> u64 {
        self.chunk_bytes_read.load(Ordering::Relaxed)
    }

    /// All references in file order (reads only the reference chunks).
    pub fn references(&self) -> Result<Vec<FrameReference>, StreamError> {
        let Some(channel) = self.reference_channel else {
            return Ok(Vec::new());
        };
        let mut out = Vec::new();
        for &c in &self.reference_chunks {
            self.for_each_message(c, channel, None, |data| {
                out.push(serde_json::from_slice(data).context("parsing a /reference message")?);
                Ok(())
            })
            .with_context(|| format!("reading {} references", self.path.display()))
            .map_err(StreamError)?;
        }
        Ok(out)
    }

    /// Frames that have at least one sample batch, ascending.
    pub fn frames(&self) -> Vec<usize> {
        self.frame_chunks.keys().copied().collect()
    }

    /// All batches of one frame, sorted by (chain, first_step). Reads only
    /// the chunks that the index lists for this frame. Holds the whole frame
    /// in memory; [`Self::for_each_frame_batch`] holds one chunk.
    pub fn frame_batches(&self, frame_idx: usize) -> Result<Vec<Batch>, StreamError> {
        let mut out = Vec::new();
        self.for_each_frame_batch(frame_idx, |b| {
            out.push(b);
            Ok(())
        })?;
        out.sort_by_key(|b| (b.chain_idx, b.first_step));
        Ok(out)
    }

    /// Calls `f` with each batch of one frame in file order (a chain's
    /// batches in step order, chains interleaved as the run streamed them),
    /// decompressing one chunk at a time.
    pub fn for_each_frame_batch(
        &self,
        frame_idx: usize,
        mut f: impl FnMut(Batch) -> crate::error::Result<()>,
    ) -> Result<(), StreamError> {
        let (Some(channel), Some(chunks)) =
            (self.samples_channel, self.frame_chunks.get(&frame_idx))
        else {
            return Ok(());
        };
        let n_cols = self.meta.actuator_names.len();
        for &c in chunks {
            self.for_each_message(c, channel, Some(frame_idx as u64), |data| {
                let batch = decode_samples(data)?;
                ensure!(
                    batch.n_cols == n_cols && batch.frame_idx == frame_idx,
                    "sample message for frame {} with {} columns, expected frame {frame_idx} with {n_cols}",
                    batch.frame_idx,
                    batch.n_cols
                );
                f(batch)
            })
            .with_context(|| format!("reading {} frame {frame_idx}", self.path.display()))
            .map_err(StreamError)?;
        }
        Ok(())
    }

    /// Calls `f` with the data of each message of `channel` (and `log_time`,
    /// if given) in chunk `c`; the chunk CRC is checked while decompressing.
    fn for_each_message(
        &self,
        c: usize,
        channel: u16,
        log_time: Option<u64>,
        mut f: impl FnMut(&[u8]) -> crate::error::Result<()>,
    ) -> crate::error::Result<()> {
        let index = &self.chunks[c];
        let body = {
            let mut file = self.file.lock().unwrap_or_else(|e| e.into_inner());
            read_record(
                &mut file,
                self.file_len,
                index.chunk_start_offset,
                op::CHUNK,
            )?
        };
        self.chunk_bytes_read
            .fetch_add(body.len() as u64 + RECORD_PREFIX, Ordering::Relaxed);
        let Record::Chunk { header, data } = mcap::parse_record(op::CHUNK, &body)? else {
            bail!("chunk index points at a record that is not a chunk");
        };
        for record in chunk_records(header, &data)? {
            if let Record::Message { header, data } = record {
                if header.channel_id == channel && log_time.is_none_or(|t| header.log_time == t) {
                    ensure!(
                        header.publish_time == self.identity,
                        "the chunk at offset {} holds a message of another run (identity {:016x}, \
                         this file's run {:016x}): it was spliced in from another file",
                        index.chunk_start_offset,
                        header.publish_time,
                        self.identity
                    );
                    f(&data)?;
                }
            }
        }
        Ok(())
    }
}

/// Reads the summary by seeking to the footer; touches no chunk.
fn read_summary(file: &mut File, file_len: u64) -> mcap::McapResult<Option<mcap::Summary>> {
    let mut reader =
        SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(file_len));
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::ReadRequest(n) => {
                let read = file.read(reader.insert(n))?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to)?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

/// Reads the body of the record at `offset`, checking its opcode and that
/// its length fits in the file (a corrupt length is an error, not an
/// allocation).
fn read_record(
    file: &mut File,
    file_len: u64,
    offset: u64,
    opcode: u8,
) -> crate::error::Result<Vec<u8>> {
    let mut prefix = [0u8; RECORD_PREFIX as usize];
    ensure!(
        offset
            .checked_add(RECORD_PREFIX)
            .is_some_and(|e| e <= file_len),
        "record offset {offset} is past the end of the file"
    );
    file.seek(SeekFrom::Start(offset))?;
    file.read_exact(&mut prefix)?;
    ensure!(
        prefix[0] == opcode,
        "expected record opcode {opcode:#04x} at offset {offset}, found {:#04x}",
        prefix[0]
    );
    let len = u64::from_le_bytes(prefix[1..].try_into().expect("8 bytes"));
    ensure!(
        len <= file_len - offset - RECORD_PREFIX,
        "record at offset {offset} claims {len} bytes, past the end of the file"
    );
    let mut body = vec![0u8; len as usize];
    file.read_exact(&mut body)?;
    Ok(body)
}

fn index_from_summary(
    file: &mut File,
    file_len: u64,
    summary: &mcap::Summary,
) -> crate::error::Result<Index> {
    let mut meta = None;
    let mut ended = false;
    for mi in &summary.metadata_indexes {
        if mi.name == RUN_METADATA_NAME && meta.is_none() {
            let body = read_record(file, file_len, mi.offset, op::METADATA)?;
            let Record::Metadata(m) = mcap::parse_record(op::METADATA, &body)? else {
                bail!("metadata index points at a record that is not metadata");
            };
            meta = Some(decode_run_metadata(&m.metadata)?);
        } else if mi.name == END_METADATA_NAME {
            ended = true;
        }
    }
    let meta = meta.with_context(|| {
        format!("no {RUN_METADATA_NAME:?} metadata record: not a musclespace sample file")
    })?;
    let (samples_channel, reference_channel) = channel_ids(
        summary
            .channels
            .values()
            .map(|c| (c.id, c.topic.as_str(), c.message_encoding.as_str())),
    )?;
    let mut frame_chunks: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    let mut reference_chunks = Vec::new();
    let mut chunks = summary.chunk_indexes.clone();
    chunks.sort_by_key(|c| c.chunk_start_offset);
    for (i, chunk) in chunks.iter().enumerate() {
        if chunk.message_index_offsets.is_empty() {
            // No message indexes (not our writer): fall back on the time range.
            let (lo, hi) = (chunk.message_start_time, chunk.message_end_time);
            for &f in meta
                .frame_indices
                .iter()
                .filter(|&&f| (lo..=hi).contains(&(f as u64)))
            {
                frame_chunks.entry(f).or_default().push(i);
            }
            reference_chunks.push(i);
            continue;
        }
        if let Some(&offset) = samples_channel.and_then(|ch| chunk.message_index_offsets.get(&ch)) {
            let body = read_record(file, file_len, offset, op::MESSAGE_INDEX)?;
            let Record::MessageIndex(mi) = mcap::parse_record(op::MESSAGE_INDEX, &body)? else {
                bail!("message index offset points at a record that is not a message index");
            };
            let frames: BTreeSet<u64> = mi.records.iter().map(|e| e.log_time).collect();
            for f in frames {
                frame_chunks.entry(f as usize).or_default().push(i);
            }
        }
        if reference_channel.is_some_and(|ch| chunk.message_index_offsets.contains_key(&ch)) {
            reference_chunks.push(i);
        }
    }
    Ok(Index {
        meta,
        ended,
        chunks,
        samples_channel,
        reference_channel,
        frame_chunks,
        reference_chunks,
    })
}
