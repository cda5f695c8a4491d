//! Minimal reader/writer for NumPy `.npy` files holding little-endian float64
//! arrays in C order, the only kind the bundles use. Written by hand because
//! the format is tiny and the crates that read it pull in ndarray.

use crate::error::InputError;
use std::path::Path;

#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

/// Parses `.npy` bytes; `path` is only used in messages.
pub fn parse(bytes: &[u8], path: &Path) -> Result<NpyArray, InputError> {
    let err = |m: String| InputError::format(path, m);
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(err("not a .npy file (bad magic)".into()));
    }
    let major = bytes[6];
    let (header_len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(err("truncated .npy header".into()));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(err(format!("unsupported .npy version {v}"))),
    };
    let end = start + header_len;
    if bytes.len() < end {
        return Err(err("truncated .npy header".into()));
    }
    let header = std::str::from_utf8(&bytes[start..end])
        .map_err(|_| err("npy header is not text".into()))?;
    let descr =
        dict_value(header, "descr").ok_or_else(|| err("npy header has no 'descr'".into()))?;
    let descr = descr.trim().trim_matches(|c| c == '\'' || c == '"');
    if descr != "<f8" && descr != "f8" {
        return Err(err(format!(
            "array dtype is '{descr}', expected little-endian float64 '<f8'"
        )));
    }
    let fortran = dict_value(header, "fortran_order")
        .unwrap_or("False")
        .trim()
        .starts_with("True");
    let shape_txt =
        dict_value(header, "shape").ok_or_else(|| err("npy header has no 'shape'".into()))?;
    let inner = shape_txt
        .trim()
        .trim_start_matches('(')
        .split(')')
        .next()
        .unwrap_or("");
    let mut shape = Vec::new();
    for part in inner.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        shape.push(
            part.parse::<usize>()
                .map_err(|_| err(format!("bad shape entry '{part}'")))?,
        );
    }
    let count: usize = shape.iter().product();
    let need = count * 8;
    let body = &bytes[end..];
    if body.len() < need {
        return Err(err(format!(
            "truncated: shape {shape:?} needs {need} data bytes, file has {}",
            body.len()
        )));
    }
    let raw: Vec<f64> = body[..need]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk")))
        .collect();
    let data = if fortran && shape.len() > 1 {
        fortran_to_c(&raw, &shape)
    } else {
        raw
    };
    Ok(NpyArray { shape, data })
}

/// Reorders a column-major (Fortran) array into row-major (C) order.
fn fortran_to_c(raw: &[f64], shape: &[usize]) -> Vec<f64> {
    let mut out = vec![0.0; raw.len()];
    let mut idx = vec![0usize; shape.len()];
    for v in out.iter_mut() {
        let (mut off, mut stride) = (0, 1);
        for (k, &i) in idx.iter().enumerate() {
            off += i * stride;
            stride *= shape[k];
        }
        *v = raw[off];
        // Advance the C-order multi-index (last axis fastest).
        for k in (0..shape.len()).rev() {
            idx[k] += 1;
            if idx[k] < shape[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    out
}

/// Value text after `'key':` up to the next top-level comma (shape keeps its parens).
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let pat1 = format!("'{key}':");
    let pat2 = format!("\"{key}\":");
    let pos = header
        .find(&pat1)
        .map(|p| p + pat1.len())
        .or_else(|| header.find(&pat2).map(|p| p + pat2.len()))?;
    let rest = &header[pos..];
    let mut depth = 0i32;
    for (i, c) in rest.char_indices() {
        match c {
            '(' => depth += 1,
            ')' => depth -= 1,
            ',' | '}' if depth == 0 => return Some(&rest[..i]),
            _ => {}
        }
    }
    Some(rest)
}

/// Serialises a float64 C-order array as `.npy` version 1.0.
pub fn to_bytes(shape: &[usize], data: &[f64]) -> Vec<u8> {
    assert_eq!(
        shape.iter().product::<usize>(),
        data.len(),
        "shape/data mismatch"
    );
    let shape_txt = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape_txt}, }}");
    // Pad so that the data starts on a 64-byte boundary, as numpy does.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len() * 8);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rewrites the header flag of a `.npy` made by `to_bytes` to Fortran order.
    fn fortran_bytes(data: &[f64]) -> Vec<u8> {
        let mut b = to_bytes(&[2, 3], data);
        let pos = b.windows(5).position(|w| w == b"False").unwrap();
        b[pos..pos + 5].copy_from_slice(b"True ");
        b
    }

    #[test]
    fn round_trip_and_truncation() {
        let data: Vec<f64> = (0..24).map(|i| i as f64 * 0.5 - 3.0).collect();
        let bytes = to_bytes(&[2, 3, 4], &data);
        let arr = parse(&bytes, Path::new("x.npy")).unwrap();
        assert_eq!(arr.shape, vec![2, 3, 4]);
        assert_eq!(arr.data, data);
        let cut = &bytes[..bytes.len() - 3];
        let e = parse(cut, Path::new("x.npy")).unwrap_err().to_string();
        assert!(e.contains("x.npy") && e.contains("truncated"), "{e}");
        // Fortran order: element (i, j) of a 2×3 array stored column-major.
        let f: Vec<f64> = vec![0.0, 10.0, 1.0, 11.0, 2.0, 12.0];
        let arr = parse(&fortran_bytes(&f), Path::new("f.npy")).unwrap();
        assert_eq!(arr.data, vec![0.0, 1.0, 2.0, 10.0, 11.0, 12.0]);
        let one = to_bytes(&[5], &[1.0; 5]);
        assert_eq!(parse(&one, Path::new("y.npy")).unwrap().shape, vec![5]);
    }
}
