//! The linear scan that indexes a file without a readable summary (a killed
//! run's `.partial`, a cut copy): same index as the summary would give, built
//! from the complete, CRC-valid records before the first bad one.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};

use crate::bail;
use crate::error::Context;
use mcap::records::{op, ChunkIndex, Record};

use super::format::decode_run_metadata;
use super::records::{channel_ids, chunk_records, Index, RECORD_PREFIX};
use super::{END_METADATA_NAME, RUN_METADATA_NAME};

/// One pass over the data section, building the same index the summary
/// would hold. Stops at the first incomplete or corrupt record: what came
/// before it is a prefix of what was written, so nothing wrong is returned.
pub(super) fn scan(
    file: &mut File,
    file_len: u64,
    why: &str,
) -> crate::error::Result<(Index, Option<String>)> {
    let mut meta = None;
    let mut ended = false;
    let mut channels: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut chunks = Vec::new();
    let mut chunk_contents: Vec<(BTreeSet<(u16, u64)>, usize)> = Vec::new();
    let mut pos = 8u64;
    let stop = loop {
        if pos == file_len {
            break format!("file ends after {pos} bytes, at a record boundary");
        }
        if pos + RECORD_PREFIX > file_len {
            break format!("incomplete record header at byte {pos} of {file_len}");
        }
        let mut prefix = [0u8; RECORD_PREFIX as usize];
        file.seek(SeekFrom::Start(pos))?;
        file.read_exact(&mut prefix)?;
        let opcode = prefix[0];
        let len = u64::from_le_bytes(prefix[1..].try_into().expect("8 bytes"));
        if len > file_len - pos - RECORD_PREFIX {
            break format!("incomplete record (opcode {opcode:#04x}) at byte {pos} of {file_len}");
        }
        let next = pos + RECORD_PREFIX + len;
        match opcode {
            op::CHUNK | op::METADATA => {
                let mut body = vec![0u8; len as usize];
                file.read_exact(&mut body)?;
                match scan_record(opcode, &body, pos, &mut channels) {
                    Ok(Scanned::Chunk(index, contents)) => {
                        chunks.push(index);
                        chunk_contents.push((contents, chunks.len() - 1));
                    }
                    Ok(Scanned::Metadata(m)) if m.name == RUN_METADATA_NAME && meta.is_none() => {
                        meta = Some(decode_run_metadata(&m.metadata)?);
                    }
                    Ok(Scanned::Metadata(m)) => ended |= m.name == END_METADATA_NAME,
                    Err(e) => break format!("corrupt record at byte {pos}: {e:#}"),
                }
            }
            op::DATA_END => break format!("data section ends at byte {pos}"),
            _ => {}
        }
        pos = next;
    };
    let meta = meta.with_context(|| {
        format!(
            "no {RUN_METADATA_NAME:?} metadata record before the scan stopped ({stop}): \
             truncated too early, or not a musclespace sample file"
        )
    })?;
    let (samples_channel, reference_channel) = channel_ids(
        channels
            .iter()
            .map(|(&id, (topic, enc))| (id, topic.as_str(), enc.as_str())),
    )?;
    let (frame_chunks, reference_chunks) =
        chunk_lists(&chunk_contents, samples_channel, reference_channel);
    let index = Index {
        meta,
        ended,
        chunks,
        samples_channel,
        reference_channel,
        frame_chunks,
        reference_chunks,
    };
    Ok((
        index,
        Some(format!("{why}; recovered by linear scan: {stop}")),
    ))
}

/// Chunks per frame (samples) and the chunks holding references, from
/// each chunk's (channel, log_time) set.
fn chunk_lists(
    chunk_contents: &[(BTreeSet<(u16, u64)>, usize)],
    samples_channel: Option<u16>,
    reference_channel: Option<u16>,
) -> (BTreeMap<usize, Vec<usize>>, Vec<usize>) {
    let mut frame_chunks: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    let mut reference_chunks = Vec::new();
    for (contents, i) in chunk_contents {
        let mut has_reference = false;
        for &(ch, t) in contents {
            if Some(ch) == samples_channel {
                frame_chunks.entry(t as usize).or_default().push(*i);
            }
            has_reference |= Some(ch) == reference_channel;
        }
        if has_reference {
            reference_chunks.push(*i);
        }
    }
    (frame_chunks, reference_chunks)
}

enum Scanned {
    /// A chunk's index entry and its set of (channel, log_time).
    Chunk(ChunkIndex, BTreeSet<(u16, u64)>),
    Metadata(mcap::records::Metadata),
}

/// Parses one top-level record met by the scan; a chunk is decompressed and
/// CRC-checked in full, collecting its channel definitions.
fn scan_record(
    opcode: u8,
    body: &[u8],
    pos: u64,
    channels: &mut BTreeMap<u16, (String, String)>,
) -> crate::error::Result<Scanned> {
    match mcap::parse_record(opcode, body)? {
        Record::Metadata(m) => Ok(Scanned::Metadata(m)),
        Record::Chunk { header, data } => {
            let mut contents = BTreeSet::new();
            let mut new_channels = Vec::new();
            for record in chunk_records(header.clone(), &data)? {
                match record {
                    Record::Channel(c) => new_channels.push((c.id, (c.topic, c.message_encoding))),
                    Record::Message { header, .. } => {
                        contents.insert((header.channel_id, header.log_time));
                    }
                    _ => {}
                }
            }
            // Only a chunk that decoded whole contributes channels.
            channels.extend(new_channels);
            let index = ChunkIndex {
                message_start_time: header.message_start_time,
                message_end_time: header.message_end_time,
                chunk_start_offset: pos,
                chunk_length: RECORD_PREFIX + body.len() as u64,
                message_index_offsets: BTreeMap::new(),
                message_index_length: 0,
                compression: header.compression,
                compressed_size: header.compressed_size,
                uncompressed_size: header.uncompressed_size,
            };
            Ok(Scanned::Chunk(index, contents))
        }
        _ => bail!("unexpected record opcode {opcode:#04x}"),
    }
}
