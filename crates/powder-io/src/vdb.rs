//! Smog as an OpenVDB file (DESIGN §6): a float grid `density` and, optionally, a vec3s
//! grid `velocity`, in the standard `Tree_*_5_4_3` layout (root, internal nodes of 32^3
//! and 16^3 children, leaves of 8^3 voxels), holding only the leaves that contain non-zero
//! density. Empty air costs nothing.
//!
//! No written specification of the format exists; the layout below follows OpenVDB's own
//! writer (file format 224, as OpenVDB 10 writes it), with the source file for each part:
//!
//! ```text
//! header     io/Archive.cc writeHeader: i64 magic 0x56444220, u32 file version 224,
//!            u32 library major, minor, u8 has-grid-offsets = 1, 36-char ASCII UUID
//! file meta  MetaMap.cc writeMeta: u32 count, then per entry string name, string type
//!            name, u32 byte size, value (strings: u32 length + bytes, no terminator)
//! i32 grid count, then per grid (io/Archive.cc writeGrid):
//!   descriptor   io/GridDescriptor.cc: unique name, type name (+ "_HalfFloat"),
//!                instance parent (""), i64 grid / block / end offsets from file start
//!   u32 compression flags (Archive::setGridCompression): 0x2 = COMPRESS_ACTIVE_MASK
//!   grid meta    "class", "name", statistics, ...; the same MetaMap layout
//!   transform    math/Transform.cc: map type name "UniformScaleTranslateMap", then
//!                math/Maps.h ScaleTranslateMap::write: Vec3d translation, scale,
//!                voxel size, 1/scale, 1/scale^2, 1/(2 scale)
//!   topology     tree/Tree.h writeTopology: i32 buffer count = 1;
//!                tree/RootNode.h: background (full precision), u32 tiles = 0,
//!                u32 children, each i32x3 origin + internal node;
//!                tree/InternalNode.h: child mask, value mask (NodeMask words, u64),
//!                tile values via io/Compression.h writeCompressedValues, children;
//!                tree/LeafNode.h writeTopology: value mask
//!   buffers      tree/LeafNode.h writeBuffers, per leaf in tree order: value mask, then
//!                writeCompressedValues
//! ```
//!
//! Compression is active-mask only (no zlib or Blosc): every inactive value is the
//! background 0, so `writeCompressedValues` writes the per-node byte 0
//! (`NO_MASK_OR_INACTIVE_VALS`) followed by the active values alone, in mask order. An
//! internal node has no active tiles, so its values cost that one byte.
//!
//! Tree order, which the reader relies on to pair buffers with leaves: root children by
//! origin (x, then y, then z; RootNode's `std::map<Coord>`), and inside a node by child
//! offset `(x << 2n) | (y << n) | z` in local child coordinates, i.e. z fastest.
//!
//! Transform: index-space voxel `(i, j, k)` is solver cell `(i, j, k)`. OpenVDB puts a
//! voxel's centre at its integer index coordinate, so the map is
//! `world = dx * index + (dx/2, dx/2, dx/2)`: the cell whose corner is `(i, j, k) dx` has
//! its centre at `((i + 0.5) dx, (j + 0.5) dx, (k + 0.5) dx)`, where the particles see it.
//!
//! The UUID is derived from what the file holds (sizes, voxel size and every value) rather
//! than drawn at random, so the same smog gives the same file, bit for bit (DESIGN §4).
//! Knowing it, and the grids' offsets from a first pass that only counts bytes, the file
//! is written front to back without being held in memory.

use crate::atomic::{write_temporary, Temporary};
use crate::IoError;
use std::io::Write;
use std::path::Path;

/// The file format version written: OpenVDB 10's `OPENVDB_FILE_VERSION`.
pub const FILE_VERSION: u32 = 224;

/// The library version stamped in the header: the OpenVDB release whose writer this
/// layout follows (readers use it only to pick legacy paths for older files).
pub const LIBRARY_VERSION: (u32, u32) = (10, 0);

/// `0x56444220` ("VDB " in ASCII, high byte first), written as a little-endian i64
/// (version.h `OPENVDB_MAGIC`).
const MAGIC: i64 = 0x5644_4220;

/// io/Compression.h `COMPRESS_ACTIVE_MASK`.
const COMPRESS_ACTIVE_MASK: u32 = 0x2;

/// io/Compression.h: no selection mask, every inactive value is +background.
const NO_MASK_OR_INACTIVE_VALS: u8 = 0;

/// log2 of the voxels a node spans per axis: leaf 3, internal 4 + 3, internal 5 + 4 + 3.
const LEAF_TOTAL: u32 = 3;
const INT4_TOTAL: u32 = 7;
const INT5_TOTAL: u32 = 12;

/// What to write: the smog grid in solver layout (x fastest, `i + nx * (j + ny * k)`).
#[derive(Clone, Copy)]
pub struct SmogVdb<'a> {
    /// Cells along x, y, z.
    pub dims: [usize; 3],
    /// Cell side in metres: the voxel size.
    pub cell_size: f64,
    /// Density in kg/m^3; voxels holding 0 are inactive background.
    pub density: &'a [f32],
    /// Optional cell-centred velocity in m/s of cell index `c`, written as grid
    /// `velocity` on the voxels where the density is non-zero (elsewhere it is background
    /// 0). A function, so that no copy of the grid's velocities is made for the file.
    pub velocity: Option<&'a (dyn Fn(usize) -> [f32; 3] + Sync)>,
    /// Store voxel values as 16-bit half floats (OpenVDB's `saveFloatAsHalf`): half the
    /// bytes, about 3 significant digits, values above 65504 become infinite and values
    /// below about 3e-8 become 0 (still active).
    pub half: bool,
}

/// Writes `smog` to `path` atomically.
pub fn write_vdb(path: &Path, smog: &SmogVdb) -> Result<(), IoError> {
    vdb_temporary(path, smog)?.publish()
}

/// `write_vdb`'s file, written but not yet in place (see `Temporary`). Streamed: the file
/// is never held whole (17 MB in the Explosion, beside the state it is made from).
pub fn vdb_temporary(path: &Path, smog: &SmogVdb) -> Result<Temporary, IoError> {
    let plan = Plan::new(smog).map_err(|why| {
        IoError::new(
            "encode the VDB file",
            path,
            std::io::Error::new(std::io::ErrorKind::InvalidInput, why),
        )
    })?;
    write_temporary(path, |w| {
        let mut out = encode(smog, &plan, Stream::new(w));
        out.sink.finish()
    })
}

/// The whole file in memory.
pub fn encode_vdb(smog: &SmogVdb) -> Result<Vec<u8>, String> {
    let plan = Plan::new(smog)?;
    Ok(encode(smog, &plan, Vec::new()).sink)
}

/// What the file holds before it is written: its leaves, its UUID, and each grid's
/// offsets (found by encoding once into a counter), so that it can be written in one
/// pass from the first byte.
struct Plan {
    leaves: Vec<Leaf>,
    uuid: String,
    offsets: Vec<[i64; 3]>,
}

impl Plan {
    fn new(smog: &SmogVdb) -> Result<Self, String> {
        check(smog)?;
        let mut plan = Plan {
            leaves: find_leaves(smog.dims, smog.density),
            uuid: uuid_of(smog),
            offsets: Vec::new(),
        };
        plan.offsets = encode(smog, &plan, Count).offsets;
        Ok(plan)
    }
}

/// Sizes and values that a file cannot be made from.
fn check(smog: &SmogVdb) -> Result<(), String> {
    let dims = smog.dims;
    let n = dims[0]
        .checked_mul(dims[1])
        .and_then(|n| n.checked_mul(dims[2]))
        .ok_or("grid size overflows")?;
    if dims.iter().any(|&d| d > i32::MAX as usize) {
        return Err(format!("{dims:?}: VDB coordinates are 32-bit"));
    }
    if smog.density.len() != n {
        return Err(format!(
            "{dims:?} cells need {n} density values, got {}",
            smog.density.len()
        ));
    }
    if !(smog.cell_size.is_finite() && smog.cell_size > 0.0) {
        return Err(format!("cell size {}: must be > 0", smog.cell_size));
    }
    Ok(())
}

/// The file into `sink`, with the offsets `plan` has (none yet: zeros, and the `Out`
/// returned records them).
fn encode<S: Sink>(smog: &SmogVdb, plan: &Plan, sink: S) -> Out<S> {
    let mut w = Out {
        sink,
        at: 0,
        offsets: plan.offsets.clone(),
        grids: 0,
    };
    w.i64(MAGIC);
    w.u32(FILE_VERSION);
    w.u32(LIBRARY_VERSION.0);
    w.u32(LIBRARY_VERSION.1);
    w.u8(1); // has grid offsets
    w.bytes(plan.uuid.as_bytes());
    write_meta(&mut w, &mut [("creator", Meta::Str("powder"))]);

    let count = 1 + smog.velocity.is_some() as i32;
    w.i32(count);
    let leaves = &plan.leaves;
    let density = |idx: usize, w: &mut Out<S>| w.value(smog.density[idx], smog.half);
    write_grid(&mut w, smog, leaves, "density", Kind::Float, &density);
    if let Some(v) = smog.velocity {
        let velocity = |idx: usize, w: &mut Out<S>| {
            for c in v(idx) {
                w.value(c, smog.half);
            }
        };
        write_grid(&mut w, smog, leaves, "velocity", Kind::Vec3, &velocity);
    }
    w
}

/// A leaf: its origin (a multiple of 8) and value mask, bit `(x << 6) | (y << 3) | z` of
/// the local voxel, in 64-bit words (tree/LeafNode.h `coordToOffset`, util/NodeMasks.h).
struct Leaf {
    origin: [i32; 3],
    mask: [u64; 8],
}

/// The leaves holding non-zero density, in tree order.
fn find_leaves(dims: [usize; 3], density: &[f32]) -> Vec<Leaf> {
    let [nx, ny, nz] = dims;
    let mut leaves = Vec::new();
    for bz in (0..nz).step_by(8) {
        for by in (0..ny).step_by(8) {
            for bx in (0..nx).step_by(8) {
                let mut mask = [0u64; 8];
                for z in bz..(bz + 8).min(nz) {
                    for y in by..(by + 8).min(ny) {
                        let row = nx * (y + ny * z);
                        for x in bx..(bx + 8).min(nx) {
                            if density[row + x] != 0.0 {
                                mask[x - bx] |= 1 << ((y - by) * 8 + (z - bz));
                            }
                        }
                    }
                }
                if mask.iter().any(|&m| m != 0) {
                    let origin = [bx as i32, by as i32, bz as i32];
                    leaves.push(Leaf { origin, mask });
                }
            }
        }
    }
    leaves.sort_by_key(|l| {
        let o = l.origin;
        (
            node_origin(o, INT5_TOTAL),
            child_offset(o, INT5_TOTAL, INT4_TOTAL),
            child_offset(o, INT4_TOTAL, LEAF_TOTAL),
        )
    });
    leaves
}

/// The origin of the node spanning `2^total` voxels per axis that holds `o`.
fn node_origin(o: [i32; 3], total: u32) -> [i32; 3] {
    o.map(|c| c & !((1 << total) - 1))
}

/// The child slot of `o` in its node (tree/InternalNode.h `coordToOffset`).
fn child_offset(o: [i32; 3], total: u32, child_total: u32) -> usize {
    let log2 = total - child_total;
    let local = o.map(|c| ((c & ((1 << total) - 1)) >> child_total) as usize);
    (local[0] << (2 * log2)) | (local[1] << log2) | local[2]
}

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Float,
    Vec3,
}

fn write_grid<S: Sink>(
    w: &mut Out<S>,
    smog: &SmogVdb,
    leaves: &[Leaf],
    name: &str,
    kind: Kind,
    value: &dyn Fn(usize, &mut Out<S>),
) {
    // Descriptor (io/GridDescriptor.cc writeHeader, writeStreamPos).
    w.string(name);
    let tree = match kind {
        Kind::Float => "Tree_float_5_4_3",
        Kind::Vec3 => "Tree_vec3s_5_4_3",
    };
    let suffix = if smog.half { "_HalfFloat" } else { "" };
    w.string(&format!("{tree}{suffix}"));
    w.string(""); // not an instance of another grid
    let known = w.offsets.get(w.grids).copied();
    w.grids += 1;
    known.unwrap_or_default().iter().for_each(|&o| w.i64(o));
    let grid_pos = w.at;

    w.u32(COMPRESS_ACTIVE_MASK);

    // Grid metadata: what OpenVDB's own writer puts there (Grid.cc, addStatsMetadata).
    let voxels: u64 = leaves
        .iter()
        .flat_map(|l| l.mask)
        .map(|m| m.count_ones() as u64)
        .sum();
    let mut meta = vec![
        ("name", Meta::Str(name)),
        ("file_compression", Meta::Str("active values")),
        ("file_voxel_count", Meta::I64(voxels as i64)),
    ];
    if let Some((lo, hi)) = active_bbox(leaves) {
        meta.push(("file_bbox_min", Meta::Vec3i(lo)));
        meta.push(("file_bbox_max", Meta::Vec3i(hi)));
    }
    match kind {
        Kind::Float => meta.push(("class", Meta::Str("fog volume"))),
        Kind::Vec3 => {
            // Values are world-space m/s, transformed as displacements (Types.h VecType).
            meta.push(("vector_type", Meta::Str("contravariant relative")));
            meta.push(("is_local_space", Meta::Bool(false)));
        }
    }
    if smog.half {
        meta.push(("is_saved_as_half_float", Meta::Bool(true)));
    }
    write_meta(w, &mut meta);

    // Transform (math/Transform.cc write, math/Maps.h ScaleTranslateMap::write).
    let dx = smog.cell_size;
    w.string("UniformScaleTranslateMap");
    for v in [0.5 * dx, dx, dx, 1.0 / dx, 1.0 / (dx * dx), 0.5 / dx] {
        for _ in 0..3 {
            w.f64(v);
        }
    }

    // Topology (tree/Tree.h, RootNode.h, InternalNode.h, LeafNode.h writeTopology).
    w.i32(1); // buffer count
    let components = if kind == Kind::Vec3 { 3 } else { 1 };
    for _ in 0..components {
        w.f32(0.0); // background, full precision even in a half-float grid
    }
    let roots = groups(leaves, INT5_TOTAL);
    w.u32(0); // root tiles
    w.u32(roots.len() as u32);
    for root in &roots {
        for c in node_origin(root[0].origin, INT5_TOTAL) {
            w.i32(c);
        }
        let int4s = groups(root, INT4_TOTAL);
        let offsets = int4s
            .iter()
            .map(|g| child_offset(g[0].origin, INT5_TOTAL, INT4_TOTAL));
        write_internal_masks(w, 1 << (3 * (INT5_TOTAL - INT4_TOTAL)), offsets);
        for int4 in &int4s {
            let offsets = int4
                .iter()
                .map(|l| child_offset(l.origin, INT4_TOTAL, LEAF_TOTAL));
            write_internal_masks(w, 1 << (3 * (INT4_TOTAL - LEAF_TOTAL)), offsets);
            for leaf in int4.iter() {
                leaf.mask.iter().for_each(|&m| w.u64(m));
            }
        }
    }
    let block_pos = w.at;

    // Buffers (tree/LeafNode.h writeBuffers): mask, compression byte, active values.
    let [nx, ny, _] = smog.dims;
    let voxel_bytes = components * if smog.half { 2 } else { 4 };
    for leaf in leaves {
        leaf.mask.iter().for_each(|&m| w.u64(m));
        w.u8(NO_MASK_OR_INACTIVE_VALS);
        if S::COUNTS {
            let voxels: u32 = leaf.mask.iter().map(|m| m.count_ones()).sum();
            w.at += voxels as usize * voxel_bytes;
            continue;
        }
        let [ox, oy, oz] = leaf.origin.map(|c| c as usize);
        for (x, &word) in leaf.mask.iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                let b = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let (y, z) = (b >> 3, b & 7);
                value(ox + x + nx * (oy + y + ny * (oz + z)), w);
            }
        }
    }
    let found = [grid_pos, block_pos, w.at].map(|p| p as i64);
    match known {
        None => w.offsets.push(found),
        Some(k) => debug_assert_eq!(k, found, "the counting pass wrote another file"),
    }
}

/// An internal node's child mask (bits at `offsets`) and empty value mask, then its tile
/// values: compressed as no active tiles, all inactive values background.
fn write_internal_masks<S: Sink>(
    w: &mut Out<S>,
    slots: usize,
    offsets: impl Iterator<Item = usize>,
) {
    let mut words = vec![0u64; slots / 64];
    for o in offsets {
        words[o / 64] |= 1 << (o % 64);
    }
    words.iter().for_each(|&m| w.u64(m));
    (0..slots / 64).for_each(|_| w.u64(0));
    w.u8(NO_MASK_OR_INACTIVE_VALS);
}

/// Splits sorted leaves into runs that share the node spanning `2^total` voxels.
fn groups(leaves: &[Leaf], total: u32) -> Vec<&[Leaf]> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=leaves.len() {
        if i == leaves.len()
            || node_origin(leaves[i].origin, total) != node_origin(leaves[start].origin, total)
        {
            out.push(&leaves[start..i]);
            start = i;
        }
    }
    out
}

/// The inclusive index bounding box of the active voxels.
fn active_bbox(leaves: &[Leaf]) -> Option<([i32; 3], [i32; 3])> {
    let mut lo = [i32::MAX; 3];
    let mut hi = [i32::MIN; 3];
    for l in leaves {
        for (x, &word) in l.mask.iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                let b = bits.trailing_zeros() as i32;
                bits &= bits - 1;
                let p = [x as i32, b >> 3, b & 7];
                for a in 0..3 {
                    lo[a] = lo[a].min(l.origin[a] + p[a]);
                    hi[a] = hi[a].max(l.origin[a] + p[a]);
                }
            }
        }
    }
    (!leaves.is_empty()).then_some((lo, hi))
}

enum Meta<'a> {
    Str(&'a str),
    Bool(bool),
    I64(i64),
    Vec3i([i32; 3]),
}

/// A MetaMap (MetaMap.cc writeMeta), entries in name order as its `std::map` keeps them.
fn write_meta<S: Sink>(w: &mut Out<S>, entries: &mut [(&str, Meta)]) {
    entries.sort_by(|a, b| a.0.cmp(b.0));
    w.u32(entries.len() as u32);
    for (name, value) in entries.iter() {
        w.string(name);
        match value {
            Meta::Str(s) => {
                w.string("string");
                w.string(s); // byte size, then the bytes
            }
            Meta::Bool(b) => {
                w.string("bool");
                w.u32(1);
                w.u8(*b as u8);
            }
            Meta::I64(v) => {
                w.string("int64");
                w.u32(8);
                w.i64(*v);
            }
            Meta::Vec3i(v) => {
                w.string("vec3i");
                w.u32(12);
                v.iter().for_each(|&c| w.i32(c));
            }
        }
    }
}

/// A 36-character UUID-shaped tag from two 64-bit hashes of what the file holds (sizes,
/// voxel size, precision, the density's bits and the velocity's where there is smog),
/// taken a word at a time: byte by byte (FNV-1a, one pass a hash) they took a tenth of
/// the output thread's time.
fn uuid_of(smog: &SmogVdb) -> String {
    let mut h: [u64; 2] = [0xcbf2_9ce4_8422_2325, 0x6c62_272e_07bb_0142];
    let mut mix = |w: u64| {
        h[0] = (h[0] ^ w)
            .wrapping_mul(0x0000_0100_0000_01b3)
            .rotate_left(29);
        h[1] = (h[1] ^ w)
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .rotate_left(31);
    };
    smog.dims.iter().for_each(|&d| mix(d as u64));
    mix(smog.cell_size.to_bits());
    mix(smog.half as u64 | (smog.velocity.is_some() as u64) << 1);
    let mut pairs = |values: &mut dyn Iterator<Item = f32>| {
        while let Some(a) = values.next() {
            let b = values.next().map_or(0, f32::to_bits);
            mix(a.to_bits() as u64 | (b as u64) << 32);
        }
    };
    pairs(&mut smog.density.iter().copied());
    if let Some(v) = smog.velocity {
        // Where the file holds it: the voxels with smog.
        let held = smog.density.iter().enumerate().filter(|(_, &r)| r != 0.0);
        pairs(&mut held.flat_map(|(c, _)| v(c)));
    }
    let hex = format!("{:016x}{:016x}", h[0], h[1]);
    format!(
        "{}-{}-{}-{}-{}",
        &hex[0..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..32]
    )
}

/// Where the encoder's bytes go: memory, a count of them, or a file.
trait Sink {
    /// Only the positions matter: voxel values need not be made, just counted.
    const COUNTS: bool = false;
    fn put(&mut self, b: &[u8]);
}

impl Sink for Vec<u8> {
    fn put(&mut self, b: &[u8]) {
        self.extend_from_slice(b);
    }
}

/// Nothing kept: the counting pass only needs the positions.
struct Count;

impl Sink for Count {
    const COUNTS: bool = true;
    fn put(&mut self, _: &[u8]) {}
}

/// Into a writer, through a buffer of its own (values come 2 or 4 bytes at a time); the
/// first error stops the writing and is kept for `finish`.
struct Stream<'a> {
    w: &'a mut dyn Write,
    buf: Vec<u8>,
    error: Option<std::io::Error>,
}

impl<'a> Stream<'a> {
    const CHUNK: usize = 1 << 16;

    fn new(w: &'a mut dyn Write) -> Self {
        Self {
            w,
            buf: Vec::with_capacity(Self::CHUNK),
            error: None,
        }
    }

    fn flush(&mut self) {
        if self.error.is_none() {
            self.error = self.w.write_all(&self.buf).err();
        }
        self.buf.clear();
    }

    fn finish(&mut self) -> std::io::Result<()> {
        self.flush();
        self.error.take().map_or(Ok(()), Err)
    }
}

impl Sink for Stream<'_> {
    fn put(&mut self, b: &[u8]) {
        self.buf.extend_from_slice(b);
        if self.buf.len() >= Self::CHUNK {
            self.flush();
        }
    }
}

/// Little-endian output, as OpenVDB writes on every platform it supports, into `sink`.
struct Out<S> {
    sink: S,
    /// Bytes written: the file position.
    at: usize,
    /// Per grid, the file positions of its grid, buffers and end: known from the counting
    /// pass, or recorded by it.
    offsets: Vec<[i64; 3]>,
    /// Grids begun.
    grids: usize,
}

impl<S: Sink> Out<S> {
    fn bytes(&mut self, b: &[u8]) {
        self.sink.put(b);
        self.at += b.len();
    }
    fn u8(&mut self, v: u8) {
        self.bytes(&[v]);
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.bytes(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn i64(&mut self, v: i64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.bytes(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.bytes(&v.to_le_bytes());
    }
    /// util/Name.h writeString: u32 length, then the bytes.
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.bytes(s.as_bytes());
    }
    /// A voxel value at full or half precision.
    fn value(&mut self, v: f32, half: bool) {
        if half {
            self.bytes(&f32_to_f16(v).to_le_bytes());
        } else {
            self.f32(v);
        }
    }
}

/// IEEE binary16 bits of `x`, rounded to nearest, ties to even (as Imath's `half`).
pub fn f32_to_f16(x: f32) -> u16 {
    let b = x.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let exp = ((b >> 23) & 0xff) as i32;
    let man = b & 0x7f_ffff;
    if exp == 0xff {
        // Infinity stays infinite; NaN stays NaN (quiet bit set so it cannot become inf).
        let nan = if man != 0 {
            0x200 | (man >> 13) as u16
        } else {
            0
        };
        return sign | 0x7c00 | nan;
    }
    let e = exp - 127 + 15;
    if e >= 0x1f {
        return sign | 0x7c00;
    }
    if e <= 0 {
        // Subnormal half (or zero): the mantissa with its implicit bit, shifted down.
        if e < -10 {
            return sign;
        }
        let m = man | 0x80_0000;
        let shift = (14 - e) as u32;
        let (q, rem, halfway) = (m >> shift, m & ((1 << shift) - 1), 1 << (shift - 1));
        let up = rem > halfway || (rem == halfway && q & 1 == 1);
        return sign | (q + up as u32) as u16;
    }
    let h = ((e as u32) << 10) | (man >> 13);
    let rem = man & 0x1fff;
    // A carry out of the mantissa correctly bumps the exponent (up to infinity).
    let up = rem > 0x1000 || (rem == 0x1000 && h & 1 == 1);
    sign | (h + up as u32) as u16
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A write that fails stops the stream, and `finish` reports it: the bytes before it
    /// went out whole, nothing after it was tried.
    #[test]
    fn a_failed_write_is_reported_and_ends_the_stream() {
        struct Fails {
            taken: usize,
            calls: usize,
        }
        impl Write for Fails {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                self.calls += 1;
                if self.taken + b.len() > 100_000 {
                    return Err(std::io::Error::other("disk full"));
                }
                self.taken += b.len();
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let mut w = Fails { taken: 0, calls: 0 };
        let mut s = Stream::new(&mut w);
        for _ in 0..50_000 {
            s.put(&[7; 10]);
        }
        let e = s.finish().expect_err("the error is kept");
        assert_eq!(e.to_string(), "disk full");
        // One chunk (the first put past 64 KiB sends it), then the failed one.
        assert_eq!((w.taken, w.calls), (65_540, 2));
    }

    #[test]
    fn half_conversion_rounds_to_nearest_even() {
        assert_eq!(f32_to_f16(0.0), 0x0000);
        assert_eq!(f32_to_f16(-0.0), 0x8000);
        assert_eq!(f32_to_f16(1.0), 0x3c00);
        assert_eq!(f32_to_f16(-2.0), 0xc000);
        assert_eq!(f32_to_f16(65504.0), 0x7bff);
        assert_eq!(f32_to_f16(65519.0), 0x7bff);
        assert_eq!(f32_to_f16(65520.0), 0x7c00); // halfway to the next: even is inf
        assert_eq!(f32_to_f16(f32::INFINITY), 0x7c00);
        assert_eq!(f32_to_f16(f32::NAN) & 0x7e00, 0x7e00);
        assert_eq!(f32_to_f16(2f32.powi(-14)), 0x0400); // smallest normal
        assert_eq!(f32_to_f16(2f32.powi(-24)), 0x0001); // smallest subnormal
        assert_eq!(f32_to_f16(2f32.powi(-25)), 0x0000); // tie, to even
        assert_eq!(f32_to_f16(1.5 * 2f32.powi(-25)), 0x0001);
        assert_eq!(f32_to_f16(1e-10), 0x0000);
        // 1 + 2^-11 is halfway between 1 and 1 + 2^-10: to even (1).
        assert_eq!(f32_to_f16(1.0 + 2f32.powi(-11)), 0x3c00);
        assert_eq!(f32_to_f16(1.0 + 3.0 * 2f32.powi(-11)), 0x3c02);
        assert_eq!(f32_to_f16(0.1), 0x2e66);
    }

    #[test]
    fn child_offsets_are_z_fastest() {
        assert_eq!(child_offset([8, 0, 0], INT4_TOTAL, LEAF_TOTAL), 256);
        assert_eq!(child_offset([0, 8, 0], INT4_TOTAL, LEAF_TOTAL), 16);
        assert_eq!(child_offset([0, 0, 8], INT4_TOTAL, LEAF_TOTAL), 1);
        assert_eq!(child_offset([128 + 8, 0, 0], INT4_TOTAL, LEAF_TOTAL), 256);
        assert_eq!(
            child_offset([128, 256, 384], INT5_TOTAL, INT4_TOTAL),
            1024 + 64 + 3
        );
        assert_eq!(node_origin([4100, 130, 7], INT5_TOTAL), [4096, 0, 0]);
        assert_eq!(node_origin([4100, 130, 7], INT4_TOTAL), [4096, 128, 0]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let d = [0.0f32; 8];
        let ok = SmogVdb {
            dims: [2, 2, 2],
            cell_size: 0.1,
            density: &d,
            velocity: None,
            half: false,
        };
        assert!(encode_vdb(&ok).is_ok());
        assert!(encode_vdb(&SmogVdb {
            dims: [2, 2, 3],
            ..ok
        })
        .is_err());
        assert!(encode_vdb(&SmogVdb {
            cell_size: 0.0,
            ..ok
        })
        .is_err());
        assert!(encode_vdb(&SmogVdb {
            cell_size: f64::NAN,
            ..ok
        })
        .is_err());
    }
}
