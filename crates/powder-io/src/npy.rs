//! Smog density as NumPy `.npy` (DESIGN §6): format version 1.0, dtype `<f4`, shape
//! `(nx, ny, nz)`, C order, so `numpy.load(f)[i, j, k]` is cell `(i, j, k)`.
//!
//! The solver stores x fastest (`i + nx * (j + ny * k)`); C order has z fastest, so the
//! writer transposes and the reader transposes back. Layout after NumPy's own
//! `numpy/lib/format.py`: the magic `\x93NUMPY`, version bytes `1 0`, a little-endian u16
//! header length, then a Python dict literal padded with spaces and ended by `\n` so that
//! the data starts at a multiple of 64 bytes.

use crate::atomic::{write_temporary, Temporary};
use crate::IoError;
use std::path::Path;

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// The data starts at a multiple of this (NumPy's `ARRAY_ALIGN`).
const ALIGN: usize = 64;

/// The header of a version 1.0 file for `dims`, magic to `\n` inclusive, exactly as written.
pub fn npy_header(dims: [usize; 3]) -> Vec<u8> {
    let [nx, ny, nz] = dims;
    let mut dict =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({nx}, {ny}, {nz}), }}");
    // Magic (6) + version (2) + length (2) + dict + '\n' is padded to ALIGN.
    let unpadded = MAGIC.len() + 4 + dict.len() + 1;
    dict.push_str(&" ".repeat(unpadded.next_multiple_of(ALIGN) - unpadded));
    dict.push('\n');
    let mut out = Vec::with_capacity(MAGIC.len() + 4 + dict.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    // Three usize values print in well under 65535 characters.
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

fn cell_count(dims: [usize; 3]) -> Option<usize> {
    dims[0].checked_mul(dims[1])?.checked_mul(dims[2])
}

/// The whole file in memory; `data_xyz` is in solver layout (x fastest).
pub fn encode_npy_f32(dims: [usize; 3], data_xyz: &[f32]) -> Result<Vec<u8>, String> {
    let n = cell_count(dims).ok_or("grid size overflows")?;
    if data_xyz.len() != n {
        return Err(format!(
            "{dims:?} cells need {n} values, got {}",
            data_xyz.len()
        ));
    }
    let [nx, ny, nz] = dims;
    let mut out = npy_header(dims);
    out.reserve(4 * n);
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                out.extend_from_slice(&data_xyz[i + nx * (j + ny * k)].to_le_bytes());
            }
        }
    }
    Ok(out)
}

/// Writes `data_xyz` (solver layout, x fastest) to `path` atomically as `(nx, ny, nz)`
/// float32 in C order.
pub fn write_npy_f32(path: &Path, dims: [usize; 3], data_xyz: &[f32]) -> Result<(), IoError> {
    npy_temporary(path, dims, data_xyz)?.publish()
}

/// `write_npy_f32`'s file, written but not yet in place (see `Temporary`).
pub fn npy_temporary(
    path: &Path,
    dims: [usize; 3],
    data_xyz: &[f32],
) -> Result<Temporary, IoError> {
    let bytes = encode_npy_f32(dims, data_xyz).map_err(|why| {
        IoError::new(
            "encode the NPY file",
            path,
            std::io::Error::new(std::io::ErrorKind::InvalidInput, why),
        )
    })?;
    write_temporary(path, |w| w.write_all(&bytes))
}

/// Reads a 3-D float32 little-endian NPY file (any version, C or Fortran order) into
/// `(dims, data)` with `data` in solver layout (x fastest).
pub fn read_npy_f32(path: &Path) -> Result<([usize; 3], Vec<f32>), IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::new("read", path, e))?;
    decode_npy_f32(&bytes).map_err(|why| {
        IoError::new(
            "read the NPY file",
            path,
            std::io::Error::new(std::io::ErrorKind::InvalidData, why),
        )
    })
}

/// Parses NPY bytes; see `read_npy_f32`.
pub fn decode_npy_f32(bytes: &[u8]) -> Result<([usize; 3], Vec<f32>), String> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err("not an NPY file".into());
    }
    // Version 1 has a u16 header length; versions 2 and 3 a u32 (format.py).
    let (len, start): (usize, usize) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!("unsupported NPY version {v}")),
    };
    let end = start
        .checked_add(len)
        .filter(|&e| e <= bytes.len())
        .ok_or("header runs past the end of the file")?;
    let header = std::str::from_utf8(&bytes[start..end]).map_err(|_| "header is not text")?;
    let descr = dict_value(header, "descr").ok_or("header has no 'descr'")?;
    if !matches!(descr, "'<f4'" | "\"<f4\"") {
        return Err(format!(
            "dtype {descr}: expected '<f4' (little-endian float32)"
        ));
    }
    let fortran = match dict_value(header, "fortran_order") {
        Some("False") => false,
        Some("True") => true,
        _ => return Err("header has no 'fortran_order' True/False".into()),
    };
    let shape = dict_value(header, "shape").ok_or("header has no 'shape'")?;
    let dims: Vec<usize> = shape
        .trim_start_matches('(')
        .trim_end_matches(')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| format!("bad shape {shape}")))
        .collect::<Result<_, _>>()?;
    let dims: [usize; 3] = dims
        .try_into()
        .map_err(|_| format!("shape {shape}: expected 3 dimensions"))?;
    let n = cell_count(dims).ok_or("shape overflows")?;
    let body = &bytes[end..];
    // Check the size before allocating from a shape the file claims.
    if n.checked_mul(4) != Some(body.len()) {
        return Err(format!(
            "shape {dims:?} needs {} data bytes, found {}",
            n.saturating_mul(4),
            body.len()
        ));
    }
    let value = |at: usize| {
        let b = &body[4 * at..4 * at + 4];
        f32::from_le_bytes([b[0], b[1], b[2], b[3]])
    };
    if fortran {
        // Fortran order is x fastest: already the solver's layout.
        return Ok((dims, (0..n).map(value).collect()));
    }
    let [nx, ny, nz] = dims;
    let mut data = vec![0.0; n];
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                data[i + nx * (j + ny * k)] = value((i * ny + j) * nz + k);
            }
        }
    }
    Ok((dims, data))
}

/// The text of `'key': VALUE` in a header dict, up to the next top-level comma or brace.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header
        .find(&format!("'{key}'"))
        .or_else(|| header.find(&format!("\"{key}\"")))?;
    let rest = header[at + key.len() + 2..]
        .trim_start()
        .strip_prefix(':')?;
    let rest = rest.trim_start();
    let mut depth = 0usize;
    for (i, c) in rest.char_indices() {
        match c {
            '(' => depth += 1,
            ')' => depth = depth.checked_sub(1)?,
            ',' | '}' if depth == 0 => return Some(rest[..i].trim_end()),
            _ => {}
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_aligned_for_any_shape() {
        for dims in [
            [1, 1, 1],
            [64, 64, 64],
            [128, 128, 64],
            [123456789, 1, 99999],
        ] {
            let h = npy_header(dims);
            assert_eq!(h.len() % ALIGN, 0, "{dims:?}");
            assert_eq!(*h.last().unwrap(), b'\n');
        }
    }

    #[test]
    fn foreign_and_truncated_files_are_errors() {
        let good = encode_npy_f32([2, 1, 1], &[1.0, 2.0]).unwrap();
        assert!(decode_npy_f32(&good[..good.len() - 1]).is_err());
        assert!(decode_npy_f32(b"hello").is_err());
        let mut f8 = good.clone();
        let at = f8.windows(3).position(|w| w == b"<f4").unwrap();
        f8[at + 2] = b'8';
        assert!(decode_npy_f32(&f8).is_err());
        let mut v9 = good.clone();
        v9[6] = 9;
        assert!(decode_npy_f32(&v9).is_err());
        assert!(encode_npy_f32([2, 2, 2], &[0.0; 7]).is_err());
        assert!(encode_npy_f32([usize::MAX, 2, 2], &[]).is_err());
    }

    #[test]
    fn fortran_order_reads_without_transpose() {
        let mut bytes = encode_npy_f32([2, 3, 1], &[0.0; 6]).unwrap();
        let header_len = npy_header([2, 3, 1]).len();
        let at = bytes.windows(5).position(|w| w == b"False").unwrap();
        bytes[at..at + 5].copy_from_slice(b"True ");
        for (n, v) in (0..6).zip(bytes[header_len..].chunks_exact_mut(4)) {
            v.copy_from_slice(&(n as f32).to_le_bytes());
        }
        let (dims, data) = decode_npy_f32(&bytes).unwrap();
        assert_eq!(dims, [2, 3, 1]);
        assert_eq!(data, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }
}
