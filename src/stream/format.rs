//! Byte layouts of the v1 schema (see `docs/mcap.md`), kept apart from the
//! MCAP plumbing so that the Python reader and this file can be checked
//! against each other line by line.

use std::collections::BTreeMap;

use crate::error::Context;
use crate::{bail, ensure};

use super::{Batch, Precision, RunMetadata, SCHEMA_VERSION};

/// Sample message header: frame_idx u32, chain_idx u32, first_step u64,
/// n_rows u32, n_cols u32, dtype u8; all little-endian, no padding.
pub(crate) const SAMPLE_HEADER_LEN: usize = 25;
/// `dtype` codes of the sample header.
pub(crate) const DTYPE_F32: u8 = 1;
pub(crate) const DTYPE_F64: u8 = 2;

/// Keys of the [`super::RUN_METADATA_NAME`] record.
pub(crate) const KEY_SCHEMA_VERSION: &str = "schema_version";
pub(crate) const KEY_RUN_JSON: &str = "run_json";
/// CRC-32 (hex) of `run_json`: metadata records, unlike chunks, carry no CRC
/// of their own, and a changed byte there would change every reduction.
pub(crate) const KEY_RUN_JSON_CRC32: &str = "run_json_crc32";

/// JSON Schema of the `/reference` messages, so generic MCAP tools (Foxglove)
/// can show and plot them.
pub(crate) const REFERENCE_JSON_SCHEMA: &str = r#"{"title":"musclespace.FrameReference","type":"object","properties":{"frame_idx":{"type":"integer"},"time_s":{"type":["number","string"]},"status":{"type":"string"},"status_json":{"type":"string"},"j_act":{"type":"array","items":{"type":["number","string"]}},"range_min":{"type":"array","items":{"type":["number","string"]}},"range_max":{"type":"array","items":{"type":["number","string"]}},"lo":{"type":"array","items":{"type":["number","string"]}},"hi":{"type":"array","items":{"type":["number","string"]}}}}"#;

fn dtype_code(p: Precision) -> u8 {
    match p {
        Precision::F32 => DTYPE_F32,
        Precision::F64 => DTYPE_F64,
    }
}

/// Encodes one batch into `out` (cleared first). Sizes were validated by the
/// writer, so the `as u32` casts here cannot truncate.
pub(crate) fn encode_samples(
    out: &mut Vec<u8>,
    frame_idx: u32,
    chain_idx: u32,
    first_step: u64,
    n_cols: u32,
    precision: Precision,
    samples: &[f64],
) {
    let n_rows = (samples.len() / n_cols as usize) as u32;
    out.clear();
    out.reserve(SAMPLE_HEADER_LEN + samples.len() * precision.width());
    out.extend_from_slice(&frame_idx.to_le_bytes());
    out.extend_from_slice(&chain_idx.to_le_bytes());
    out.extend_from_slice(&first_step.to_le_bytes());
    out.extend_from_slice(&n_rows.to_le_bytes());
    out.extend_from_slice(&n_cols.to_le_bytes());
    out.push(dtype_code(precision));
    match precision {
        Precision::F32 => {
            for &x in samples {
                out.extend_from_slice(&(x as f32).to_le_bytes());
            }
        }
        Precision::F64 => {
            for &x in samples {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
    }
}

fn le_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

/// Decodes one sample message; every length is checked against the data so
/// a corrupt message is an error, never a panic or a short read.
pub(crate) fn decode_samples(data: &[u8]) -> crate::error::Result<Batch> {
    ensure!(
        data.len() >= SAMPLE_HEADER_LEN,
        "sample message of {} bytes is shorter than its {SAMPLE_HEADER_LEN}-byte header",
        data.len()
    );
    let frame_idx = le_u32(data, 0) as usize;
    let chain_idx = le_u32(data, 4) as usize;
    let first_step = u64::from_le_bytes(data[8..16].try_into().expect("8 bytes"));
    let n_rows = le_u32(data, 16) as usize;
    let n_cols = le_u32(data, 20) as usize;
    let width = match data[24] {
        DTYPE_F32 => 4,
        DTYPE_F64 => 8,
        other => bail!("sample message has unknown dtype code {other}"),
    };
    let payload = &data[SAMPLE_HEADER_LEN..];
    let expected = n_rows
        .checked_mul(n_cols)
        .and_then(|n| n.checked_mul(width));
    ensure!(
        expected == Some(payload.len()),
        "sample message payload is {} bytes, header says {n_rows} rows x {n_cols} cols x {width} bytes",
        payload.len()
    );
    let samples = if width == 4 {
        payload
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")) as f64)
            .collect()
    } else {
        payload
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
            .collect()
    };
    Ok(Batch {
        frame_idx,
        chain_idx,
        first_step,
        n_cols,
        samples,
    })
}

/// The key/value map of the run metadata record.
pub(crate) fn encode_run_metadata(
    meta: &RunMetadata,
) -> crate::error::Result<BTreeMap<String, String>> {
    let json = serde_json::to_string(meta).context("serialising run metadata")?;
    Ok(BTreeMap::from([
        (
            KEY_SCHEMA_VERSION.to_string(),
            meta.schema_version.to_string(),
        ),
        (
            KEY_RUN_JSON_CRC32.to_string(),
            format!("{:08x}", crc32fast::hash(json.as_bytes())),
        ),
        (KEY_RUN_JSON.to_string(), json),
    ]))
}

pub(crate) fn decode_run_metadata(
    map: &BTreeMap<String, String>,
) -> crate::error::Result<RunMetadata> {
    let version: u32 = map
        .get(KEY_SCHEMA_VERSION)
        .context("run metadata has no schema_version")?
        .parse()
        .context("run metadata schema_version is not an integer")?;
    ensure!(
        (1..=SCHEMA_VERSION).contains(&version),
        "file has schema_version {version}; this build reads 1 to {SCHEMA_VERSION}"
    );
    let json = map
        .get(KEY_RUN_JSON)
        .context("run metadata has no run_json")?;
    let want = map.get(KEY_RUN_JSON_CRC32).context(
        "run metadata has no run_json_crc32: the file is corrupt, or was written before sample files carried checksums",
    )?;
    let got = format!("{:08x}", crc32fast::hash(json.as_bytes()));
    ensure!(
        *want == got,
        "run metadata checksum mismatch (stored {want}, computed {got}): the metadata record is corrupt"
    );
    let meta: RunMetadata = serde_json::from_str(json).context("parsing run metadata JSON")?;
    ensure!(
        meta.schema_version == version,
        "run metadata JSON says schema_version {} but the record says {version}",
        meta.schema_version
    );
    Ok(meta)
}

/// Serde for one f64 that JSON cannot always hold: finite values are
/// numbers (shortest round-trip form), others the strings "nan"/"inf"/"-inf"
/// (which Python's `float()` and numpy parse).
pub(crate) mod json_f64 {
    use serde::de::{self, Visitor};
    use serde::{Deserializer, Serializer};

    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        if x.is_finite() {
            s.serialize_f64(*x)
        } else if x.is_nan() {
            s.serialize_str("nan")
        } else if *x > 0.0 {
            s.serialize_str("inf")
        } else {
            s.serialize_str("-inf")
        }
    }

    struct F64Visitor;
    impl Visitor<'_> for F64Visitor {
        type Value = f64;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a number or one of \"nan\", \"inf\", \"-inf\"")
        }
        fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
            Ok(v)
        }
        fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
            Ok(v as f64)
        }
        fn visit_u64<E: de::Error>(self, v: u64) -> Result<f64, E> {
            Ok(v as f64)
        }
        fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
            match v {
                "nan" => Ok(f64::NAN),
                "inf" => Ok(f64::INFINITY),
                "-inf" => Ok(f64::NEG_INFINITY),
                _ => Err(E::invalid_value(de::Unexpected::Str(v), &self)),
            }
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        d.deserialize_any(F64Visitor)
    }
}

/// [`json_f64`] for vectors.
pub(crate) mod json_f64_vec {
    use serde::ser::SerializeSeq;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    struct Out<'a>(&'a f64);
    impl Serialize for Out<'_> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            super::json_f64::serialize(self.0, s)
        }
    }
    struct In(f64);
    impl<'de> Deserialize<'de> for In {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            super::json_f64::deserialize(d).map(In)
        }
    }

    pub fn serialize<S: Serializer>(xs: &[f64], s: S) -> Result<S::Ok, S::Error> {
        let mut seq = s.serialize_seq(Some(xs.len()))?;
        for x in xs {
            seq.serialize_element(&Out(x))?;
        }
        seq.end()
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<In>::deserialize(d)?
            .into_iter()
            .map(|x| x.0)
            .collect())
    }
}
