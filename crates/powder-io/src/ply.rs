//! Particle frames as binary little-endian PLY (DESIGN §6): one vertex per particle with
//! float `x y z vx vy vz mass radius`, uchar `kind` (0 grain, 1 dust) and uint `id`.

use crate::atomic::{write_temporary, Temporary};
use crate::IoError;
use powder::{Kind, Particles, Vec3};
use std::path::Path;

/// Properties in file order, as `(type, name)`.
pub const PROPERTIES: [(&str, &str); 10] = [
    ("float", "x"),
    ("float", "y"),
    ("float", "z"),
    ("float", "vx"),
    ("float", "vy"),
    ("float", "vz"),
    ("float", "mass"),
    ("float", "radius"),
    ("uchar", "kind"),
    ("uint", "id"),
];

/// Bytes of one vertex record.
pub const VERTEX_BYTES: usize = 8 * 4 + 1 + 4;

/// The header for `n` vertices, exactly as written.
pub fn header(n: usize) -> String {
    let mut h = String::from(
        "ply\nformat binary_little_endian 1.0\ncomment powder particles: kind 0 grain, 1 dust; SI units, y up\n",
    );
    h.push_str(&format!("element vertex {n}\n"));
    for (t, name) in PROPERTIES {
        h.push_str(&format!("property {t} {name}\n"));
    }
    h.push_str("end_header\n");
    h
}

/// Drawn radius of a particle of mass `m`: `r_grain (m / m_grain)^(1/3)` (DESIGN §3).
pub fn radius(m: f32, grain_mass: f32, grain_radius: f32) -> f32 {
    if grain_mass > 0.0 {
        grain_radius * (m / grain_mass).cbrt()
    } else {
        grain_radius
    }
}

/// The whole file in memory: header then records.
pub fn encode(p: &Particles, grain_mass: f32, grain_radius: f32) -> Vec<u8> {
    let mut out = Vec::with_capacity(header(p.len()).len() + p.len() * VERTEX_BYTES);
    encode_into(&mut out, p, grain_mass, grain_radius).expect("writing to a Vec cannot fail");
    out
}

/// Writes the file to `w`, header then records, a record at a time (a frame of a million
/// particles is 37 MB that need not sit in memory).
pub fn encode_into(
    w: &mut dyn std::io::Write,
    p: &Particles,
    grain_mass: f32,
    grain_radius: f32,
) -> std::io::Result<()> {
    w.write_all(header(p.len()).as_bytes())?;
    let mut record = [0u8; VERTEX_BYTES];
    for i in 0..p.len() {
        let (x, v, m) = (p.x[i], p.v[i], p.m[i]);
        let r = radius(m, grain_mass, grain_radius);
        for (q, f) in [x.x, x.y, x.z, v.x, v.y, v.z, m, r].into_iter().enumerate() {
            record[4 * q..4 * q + 4].copy_from_slice(&f.to_le_bytes());
        }
        record[32] = p.kind[i] as u8;
        record[33..].copy_from_slice(&p.id[i].to_le_bytes());
        w.write_all(&record)?;
    }
    Ok(())
}

/// Writes `p` to `path` atomically.
pub fn write_ply(
    path: &Path,
    p: &Particles,
    grain_mass: f32,
    grain_radius: f32,
) -> Result<(), IoError> {
    write_ply_temporary(path, p, grain_mass, grain_radius)?.publish()
}

/// `write_ply`'s file, written but not yet in place (see `Temporary`).
pub fn write_ply_temporary(
    path: &Path,
    p: &Particles,
    grain_mass: f32,
    grain_radius: f32,
) -> Result<Temporary, IoError> {
    write_temporary(path, |w| encode_into(w, p, grain_mass, grain_radius))
}

/// A frame read back: the particles (with `C = 0`, which PLY does not keep) and their
/// drawn radii.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlyFrame {
    pub particles: Particles,
    pub radius: Vec<f32>,
}

fn bad(path: &Path, why: String) -> IoError {
    IoError::new(
        "read the PLY file",
        path,
        std::io::Error::new(std::io::ErrorKind::InvalidData, why),
    )
}

/// Reads a file that `write_ply` wrote; any other layout is an error naming what differs.
pub fn read_ply(path: &Path) -> Result<PlyFrame, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::new("read", path, e))?;
    decode(&bytes).map_err(|why| bad(path, why))
}

/// Parses PLY bytes in the layout of `encode`.
pub fn decode(bytes: &[u8]) -> Result<PlyFrame, String> {
    const END: &[u8] = b"end_header\n";
    let end = bytes
        .windows(END.len())
        .position(|w| w == END)
        .ok_or("no `end_header` line")?
        + END.len();
    let head = std::str::from_utf8(&bytes[..end]).map_err(|_| "header is not text")?;
    let mut lines = head.lines().filter(|l| !l.starts_with("comment"));
    if lines.next() != Some("ply") {
        return Err("not a PLY file".into());
    }
    if lines.next() != Some("format binary_little_endian 1.0") {
        return Err("expected `format binary_little_endian 1.0`".into());
    }
    let n: usize = lines
        .next()
        .and_then(|l| l.strip_prefix("element vertex "))
        .and_then(|n| n.trim().parse().ok())
        .ok_or("expected `element vertex N`")?;
    for (t, name) in PROPERTIES {
        let want = format!("property {t} {name}");
        if lines.next() != Some(&want[..]) {
            return Err(format!("expected `{want}`"));
        }
    }
    if lines.next() != Some("end_header") {
        return Err("unexpected property or element".into());
    }
    let body = &bytes[end..];
    // Check the size before allocating from a count the file claims.
    if n.checked_mul(VERTEX_BYTES) != Some(body.len()) {
        return Err(format!(
            "{n} vertices need {} bytes after the header, found {}",
            n.saturating_mul(VERTEX_BYTES),
            body.len()
        ));
    }
    let mut frame = PlyFrame::default();
    frame.radius.reserve(n);
    for rec in body.chunks_exact(VERTEX_BYTES) {
        let f = |k: usize| {
            f32::from_le_bytes([rec[4 * k], rec[4 * k + 1], rec[4 * k + 2], rec[4 * k + 3]])
        };
        let kind = match rec[32] {
            0 => Kind::Grain,
            1 => Kind::Dust,
            k => return Err(format!("unknown kind {k}")),
        };
        let id = u32::from_le_bytes([rec[33], rec[34], rec[35], rec[36]]);
        frame.particles.push(
            Vec3::new(f(0), f(1), f(2)),
            Vec3::new(f(3), f(4), f(5)),
            f(6),
            kind,
            id,
        );
        frame.radius.push(f(7));
    }
    Ok(frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_is_37_bytes() {
        assert_eq!(VERTEX_BYTES, 37);
        assert_eq!(
            encode(&Particles::default(), 1.0, 1.0),
            header(0).into_bytes()
        );
    }

    #[test]
    fn truncated_and_foreign_files_are_errors() {
        let mut p = Particles::default();
        p.push(Vec3::ONE, Vec3::ZERO, 1.0, Kind::Grain, 3);
        let bytes = encode(&p, 1.0, 0.5);
        assert!(decode(&bytes[..bytes.len() - 1]).is_err());
        assert!(decode(b"ply\nformat ascii 1.0\nend_header\n").is_err());
        assert!(decode(b"hello").is_err());
        let mut bad_kind = bytes.clone();
        let at = bad_kind.len() - 5;
        bad_kind[at] = 7;
        assert!(decode(&bad_kind).is_err());
        let huge = header(usize::MAX / 2).into_bytes();
        assert!(decode(&huge).is_err());
    }
}
