//! Record-level pieces shared by the indexed reader and the linear scan:
//! bounded chunk decompression with CRC and length checks, the index both
//! build, and the channel lookup.

use std::collections::BTreeMap;

use crate::{bail, ensure};
use mcap::records::{ChunkHeader, ChunkIndex, Record};

use super::{RunMetadata, REFERENCE_TOPIC, SAMPLES_ENCODING, SAMPLES_TOPIC};

/// Opcode + u64 length that precede every record body.
pub(super) const RECORD_PREFIX: u64 = 9;
/// Largest uncompressed chunk accepted. mcap reserves a chunk's claimed
/// size up front, so a corrupt size must be refused before decoding; the
/// writer caps a batch at [`super::writer::MAX_BATCH_BYTES`], well below.
const MAX_CHUNK_UNCOMPRESSED: u64 = 1 << 30;

/// Checks a chunk header's sizes, decompresses it into a buffer of exactly
/// the claimed size, checks its CRC, and parses its records with every
/// record length checked against the bytes left, so a corrupt length is an
/// error, never an allocation of what it claims.
pub(super) fn chunk_records(
    header: ChunkHeader,
    data: &[u8],
) -> crate::error::Result<Vec<Record<'static>>> {
    ensure!(
        header.uncompressed_size <= MAX_CHUNK_UNCOMPRESSED,
        "chunk claims {} uncompressed bytes (limit {MAX_CHUNK_UNCOMPRESSED})",
        header.uncompressed_size
    );
    ensure!(
        header.compressed_size == data.len() as u64
            && (!header.compression.is_empty() || header.uncompressed_size == data.len() as u64),
        "chunk sizes disagree with its data"
    );
    let size = header.uncompressed_size as usize;
    let plain: std::borrow::Cow<[u8]> = match header.compression.as_str() {
        "" => std::borrow::Cow::Borrowed(data),
        "zstd" => {
            let v = zstd::bulk::decompress(data, size)
                .map_err(|e| crate::err!("chunk does not decompress: {e}"))?;
            ensure!(
                v.len() == size,
                "chunk decompresses to {} bytes, its header says {size}",
                v.len()
            );
            std::borrow::Cow::Owned(v)
        }
        "lz4" => {
            use std::io::Read;
            let mut v = Vec::with_capacity(size);
            lz4::Decoder::new(data)
                .and_then(|d| d.take(size as u64 + 1).read_to_end(&mut v))
                .map_err(|e| crate::err!("chunk does not decompress: {e}"))?;
            ensure!(
                v.len() == size,
                "chunk decompresses to {} bytes or more, its header says {size}",
                v.len()
            );
            std::borrow::Cow::Owned(v)
        }
        other => bail!("chunk compression '{other}' is not supported (zstd, lz4 or none)"),
    };
    // A CRC of 0 means "not computed" in MCAP.
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&plain);
        ensure!(
            crc == header.uncompressed_crc,
            "chunk CRC {crc:08x} does not match its header's {:08x}",
            header.uncompressed_crc
        );
    }
    let mut out = Vec::new();
    let mut rest: &[u8] = &plain;
    while !rest.is_empty() {
        ensure!(
            rest.len() >= RECORD_PREFIX as usize,
            "chunk ends inside a record header"
        );
        let opcode = rest[0];
        let len = u64::from_le_bytes(rest[1..9].try_into().expect("8 bytes"));
        let body_end = (len as usize).checked_add(RECORD_PREFIX as usize);
        let body_end = match body_end {
            Some(e) if len <= rest.len() as u64 && e <= rest.len() => e,
            _ => bail!(
                "chunk record claims {len} bytes but only {} remain",
                rest.len() - RECORD_PREFIX as usize
            ),
        };
        out.push(mcap::parse_record(opcode, &rest[RECORD_PREFIX as usize..body_end])?.into_owned());
        rest = &rest[body_end..];
    }
    Ok(out)
}

/// What either index source yields.
pub(super) struct Index {
    pub(super) meta: RunMetadata,
    pub(super) ended: bool,
    pub(super) chunks: Vec<ChunkIndex>,
    pub(super) samples_channel: Option<u16>,
    pub(super) reference_channel: Option<u16>,
    pub(super) frame_chunks: BTreeMap<usize, Vec<usize>>,
    pub(super) reference_chunks: Vec<usize>,
}

pub(super) fn channel_ids<'a>(
    channels: impl Iterator<Item = (u16, &'a str, &'a str)>,
) -> crate::error::Result<(Option<u16>, Option<u16>)> {
    let (mut samples, mut reference) = (None, None);
    for (id, topic, encoding) in channels {
        if topic == SAMPLES_TOPIC {
            ensure!(
                encoding == SAMPLES_ENCODING,
                "{SAMPLES_TOPIC} has message encoding {encoding:?}; this build reads {SAMPLES_ENCODING:?}"
            );
            samples = Some(id);
        } else if topic == REFERENCE_TOPIC {
            reference = Some(id);
        }
    }
    Ok((samples, reference))
}
