//! Smog VDB files, judged by OpenVDB itself: Debian's python3-openvdb reads every voxel
//! back, and `vdb_print` lists the grids. Plus what can be checked without it: sparseness
//! and determinism.

mod common;

use common::{hash01, missing, python_with, run_python, scratch};
use powder_io::vdb::encode_vdb;
use powder_io::{write_vdb, SmogVdb};
use std::path::Path;
use std::process::Command;

/// Smog in solver layout: a few separated blobs (one across internal-node boundaries at
/// x = 128 and z = 128), values at the eight grid corners, a negative, a tiny and a large
/// value, and an all-zero slab `60 <= x < 100`. Velocity everywhere (also where the air is
/// clear, which the writer must drop).
fn sample(dims: [usize; 3]) -> (Vec<f32>, Vec<[f32; 3]>) {
    let [nx, ny, nz] = dims;
    let n = nx * ny * nz;
    let idx = |i: usize, j: usize, k: usize| i + nx * (j + ny * k);
    let mut rho = vec![0.0f32; n];
    let blobs = [
        ([20.0, 20.0, 20.0], 9.0),
        ([130.0, 10.0, 126.0], 7.5),
        ([40.0, 30.0, 100.0], 5.0),
        ([110.0, 25.0, 30.0], 3.2),
    ];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let p = [i as f32, j as f32, k as f32];
                for (c, r) in blobs {
                    let d2: f32 = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum();
                    if d2 <= r * r && !(60..100).contains(&i) {
                        let n = idx(i, j, k) as u64;
                        rho[idx(i, j, k)] = 0.01 + 12.0 * hash01(n, 1);
                    }
                }
            }
        }
    }
    for (c, &(i, j, k)) in [
        (0, 0, 0),
        (nx - 1, 0, 0),
        (0, ny - 1, 0),
        (0, 0, nz - 1),
        (nx - 1, ny - 1, 0),
        (nx - 1, 0, nz - 1),
        (0, ny - 1, nz - 1),
        (nx - 1, ny - 1, nz - 1),
    ]
    .iter()
    .enumerate()
    {
        rho[idx(i, j, k)] = 1.0 + c as f32;
    }
    rho[idx(50, 5, 5)] = -0.25;
    rho[idx(51, 5, 5)] = 1.0e-7; // a half subnormal
    rho[idx(52, 5, 5)] = 60000.0; // near the top of half's range
    rho[idx(53, 5, 5)] = 1.0 + 2f32.powi(-11); // a half tie, to even
    let vel = (0..n as u64)
        .map(|n| [0, 1, 2].map(|s| 4.0 * hash01(n, 10 + s) - 2.0))
        .collect();
    (rho, vel)
}

fn write_raw(path: &Path, values: impl Iterator<Item = f32>) {
    let bytes: Vec<u8> = values.flat_map(f32::to_le_bytes).collect();
    std::fs::write(path, bytes).unwrap();
}

/// Reads a VDB with OpenVDB's Python module and compares it with the expected density
/// (and velocity), given as raw little-endian f32 in solver layout. Expected half values
/// are numpy's float16 rounding, independent of the writer's.
const OPENVDB_CHECK: &str = r#"
import json, sys
import numpy as np
try:
    import openvdb as vdb
except ImportError:
    import pyopenvdb as vdb

path, rho_raw, vel_raw = sys.argv[1:4]
dims = tuple(int(a) for a in sys.argv[4:7])
half = sys.argv[7] == "1"
rho = np.fromfile(rho_raw, "<f4").reshape(dims[::-1]).transpose(2, 1, 0)
active = rho != 0
rnd = (lambda a: a.astype(np.float16).astype(np.float32)) if half else (lambda a: a)
want = {"density": rnd(rho)}
if vel_raw != "-":
    vel = np.fromfile(vel_raw, "<f4").reshape(dims[::-1] + (3,)).transpose(2, 1, 0, 3)
    want["velocity"] = rnd(np.where(active[..., None], vel, np.float32(0)))

def dense(g):
    a = np.zeros(dims + ((3,) if g.valueTypeName == "vec3s" else ()), np.float32)
    g.copyToArray(a)
    return a

grids, file_meta = vdb.readAll(path)
out = {"library": list(vdb.LIBRARY_VERSION), "file_format": vdb.FILE_FORMAT_VERSION,
       "file_meta": file_meta, "grids": []}
for g in grids:
    mask = np.zeros(dims, bool)
    tiles = outside = 0
    for it in g.iterOnValues():
        if it["count"] != 1:
            tiles += 1
            continue
        i, j, k = it["min"]
        if not all(0 <= c < n for c, n in zip((i, j, k), dims)):
            outside += 1
            continue
        mask[i, j, k] = True
    got = dense(g)
    exp = want[g.name]
    bad = got != exp
    if bad.ndim == 4:
        bad = bad.any(axis=3)
    info = {
        "name": g.name, "class": g.gridClass, "value_type": g.valueTypeName,
        "vector_type": g.vectorType, "half": g.saveFloatAsHalf,
        "voxel_size": list(g.transform.voxelSize()),
        "world_of_first": list(g.transform.indexToWorld((0, 0, 0))),
        "world_of_last": list(g.transform.indexToWorld(tuple(n - 1 for n in dims))),
        "background": g.background, "active_voxels": g.activeVoxelCount(),
        "leaves": g.leafCount(), "tiles": tiles, "outside": outside,
        "expected_active": int(active.sum()),
        "active_mismatches": int((mask != active).sum()),
        "value_mismatches": int(bad.sum()),
        "metadata": {k: str(v) for k, v in g.metadata.items()},
    }
    if bad.any():
        at = tuple(int(c) for c in np.argwhere(bad)[0])
        info["first_mismatch"] = [list(at), str(got[at]), str(exp[at])]
    # One grid by name: the reader seeks with the descriptor's offsets.
    alone = vdb.read(path, g.name)
    info["by_name_equal"] = bool(np.array_equal(dense(alone), got))
    out["grids"].append(info)
print(json.dumps(out, default=str))
"#;

struct Case {
    name: &'static str,
    dims: [usize; 3],
    dx: f64,
    velocity: bool,
    half: bool,
}

fn check_with_openvdb(py: &str, case: &Case, rho: &[f32], vel: &[[f32; 3]]) {
    let dir = scratch(&format!("vdb-{}", case.name));
    let path = dir.join("0001.vdb");
    let at = |c: usize| vel[c];
    let smog = SmogVdb {
        dims: case.dims,
        cell_size: case.dx,
        density: rho,
        velocity: case.velocity.then_some(&at),
        half: case.half,
    };
    write_vdb(&path, &smog).unwrap();
    write_raw(&dir.join("rho.f32"), rho.iter().copied());
    let vel_raw = if case.velocity {
        write_raw(&dir.join("vel.f32"), vel.iter().flatten().copied());
        dir.join("vel.f32").display().to_string()
    } else {
        "-".into()
    };
    let mut args = vec![
        path.display().to_string(),
        dir.join("rho.f32").display().to_string(),
        vel_raw,
    ];
    args.extend(case.dims.map(|d| d.to_string()));
    args.push((case.half as u8).to_string());

    // Both of OpenVDB's read paths: delayed (memory-mapped, leaf masks skipped) and not.
    for env in [&[][..], &[("OPENVDB_DISABLE_DELAYED_LOAD", "1")][..]] {
        let out = run_python(py, OPENVDB_CHECK, &args, env);
        let v: serde_json::Value =
            serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
        eprintln!(
            "{}: OpenVDB {} (file format {}) read {} bytes, env {env:?}",
            case.name,
            v["library"],
            v["file_format"],
            std::fs::metadata(&path).unwrap().len()
        );
        assert_eq!(v["file_meta"]["creator"], "powder");
        let grids = v["grids"].as_array().unwrap();
        let names: Vec<_> = grids.iter().map(|g| g["name"].as_str().unwrap()).collect();
        let want_names: &[&str] = if case.velocity {
            &["density", "velocity"]
        } else {
            &["density"]
        };
        assert_eq!(names, want_names);
        let expected_active = grids[0]["expected_active"].as_u64().unwrap();
        assert!(expected_active > 0, "the sample has smog");
        for g in grids {
            let ctx = format!("{} grid {}", case.name, g["name"]);
            let is_vec = g["name"] == "velocity";
            assert_eq!(
                g["value_type"],
                if is_vec { "vec3s" } else { "float" },
                "{ctx}"
            );
            assert_eq!(
                g["class"],
                if is_vec { "unknown" } else { "fog volume" },
                "{ctx}"
            );
            if is_vec {
                assert_eq!(g["vector_type"], "contravariant relative", "{ctx}");
            }
            assert_eq!(g["half"], case.half, "{ctx}");
            assert_eq!(g["tiles"], 0, "{ctx}");
            assert_eq!(g["outside"], 0, "{ctx}");
            assert_eq!(g["active_voxels"], expected_active, "{ctx}");
            assert_eq!(g["active_mismatches"], 0, "{ctx}");
            assert_eq!(g["value_mismatches"], 0, "{ctx}: {}", g["first_mismatch"]);
            assert_eq!(g["by_name_equal"], true, "{ctx}");
            let zero = if is_vec {
                serde_json::json!([0.0, 0.0, 0.0])
            } else {
                0.0.into()
            };
            assert_eq!(g["background"], zero, "{ctx}");
            let f = |x: &serde_json::Value| x.as_f64().unwrap();
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1.0);
            for a in 0..3 {
                assert!(
                    close(f(&g["voxel_size"][a]), case.dx),
                    "{ctx}: {}",
                    g["voxel_size"]
                );
                let first = f(&g["world_of_first"][a]);
                assert!(
                    close(first, 0.5 * case.dx),
                    "{ctx}: centre of voxel 0 at {first}"
                );
                let last = f(&g["world_of_last"][a]);
                let want = (case.dims[a] as f64 - 0.5) * case.dx;
                assert!(
                    close(last, want),
                    "{ctx}: centre of the last voxel at {last}"
                );
            }
            let meta = &g["metadata"];
            assert_eq!(
                meta["file_voxel_count"],
                expected_active.to_string(),
                "{ctx}"
            );
            assert_eq!(meta["name"], g["name"], "{ctx}");
        }
    }
}

#[test]
fn openvdb_reads_every_voxel_back() {
    let Some((py, module)) = python_with(&["openvdb", "pyopenvdb"]) else {
        return missing("OpenVDB's Python module (Debian python3-openvdb)");
    };
    eprintln!("reader: {py} with module {module}");
    let dims = [150, 40, 140];
    let (rho, vel) = sample(dims);
    for (name, velocity, half) in [("full", true, false), ("half", true, true)] {
        let case = Case {
            name,
            dims,
            dx: 0.01,
            velocity,
            half,
        };
        check_with_openvdb(&py, &case, &rho, &vel);
    }
}

#[test]
fn openvdb_reads_several_root_children_in_order() {
    let Some((py, _)) = python_with(&["openvdb", "pyopenvdb"]) else {
        return missing("OpenVDB's Python module (Debian python3-openvdb)");
    };
    // Past 4096 voxels a second internal-5 node begins: four root children, which the
    // reader orders by (x, y, z), so (0, 0, 4096) precedes (4096, 0, 0).
    let dims = [4100, 1, 4100];
    let [nx, ny, _] = dims;
    let mut rho = vec![0.0f32; dims.iter().product()];
    let spots = [
        (0, 0),
        (4099, 0),
        (0, 4099),
        (4099, 4099),
        (4095, 4096),
        (4096, 4095),
    ];
    for (n, &(i, k)) in spots.iter().enumerate() {
        for di in 0..3.min(nx - i) {
            rho[i + di + nx * ny * k] = 1.0 + n as f32 + 0.125 * di as f32;
        }
    }
    let case = Case {
        name: "roots",
        dims,
        dx: 0.25,
        velocity: false,
        half: false,
    };
    check_with_openvdb(&py, &case, &rho, &[]);
}

#[test]
fn vdb_print_lists_the_grids() {
    let found = Command::new("vdb_print").arg("-version").output().is_ok();
    if !found {
        return missing("vdb_print (Debian libopenvdb-tools)");
    }
    let dims = [150, 40, 140];
    let (rho, vel) = sample(dims);
    let dir = scratch("vdb-print");
    let path = dir.join("0001.vdb");
    let smog = SmogVdb {
        dims,
        cell_size: 0.01,
        density: &rho,
        velocity: Some(&|c| vel[c]),
        half: false,
    };
    write_vdb(&path, &smog).unwrap();
    let out = Command::new("vdb_print")
        .arg("-l")
        .arg(&path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "vdb_print failed:\n{err}\n{text}");
    assert!(!err.contains("ERROR"), "{err}");
    let active = rho.iter().filter(|&&v| v != 0.0).count();
    assert!(text.contains("VDB version: 10.0/224"), "{text}");
    for grid in ["density", "velocity"] {
        assert!(text.contains(&format!("Name: {grid}")), "{text}");
    }
    assert!(text.contains("Type: Tree_float_5_4_3"), "{text}");
    assert!(text.contains("Type: Tree_vec3s_5_4_3"), "{text}");
    assert!(text.contains("voxel size: 0.01"), "{text}");
    let counts: Vec<usize> = text
        .lines()
        .filter_map(|l| l.trim().strip_prefix("Number of active voxels:"))
        .map(|n| n.trim().replace(',', "").parse().unwrap())
        .collect();
    assert_eq!(counts, [active, active], "{text}");
    // The short listing reads the metadata only.
    let short = Command::new("vdb_print").arg(&path).output().unwrap();
    assert!(short.status.success());
    assert!(String::from_utf8_lossy(&short.stdout).contains("density"));
}

fn encode(dims: [usize; 3], rho: &[f32], half: bool) -> Vec<u8> {
    encode_vdb(&SmogVdb {
        dims,
        cell_size: 0.01,
        density: rho,
        velocity: None,
        half,
    })
    .unwrap()
}

#[test]
fn empty_air_costs_nothing() {
    let dims = [64, 64, 64];
    let idx = |i: usize, j: usize, k: usize| i + 64 * (j + 64 * k);
    let mut rho = vec![0.0f32; 64 * 64 * 64];
    let empty = encode(dims, &rho, false).len();
    assert!(empty < 1000, "an empty grid is {empty} bytes");
    rho[idx(3, 3, 3)] = 1.0;
    let one = encode(dims, &rho, false).len();
    rho[idx(4, 3, 3)] = 2.0;
    let same_leaf = encode(dims, &rho, false).len();
    // A voxel in an existing leaf costs its value; in a new leaf of the same internal
    // nodes, the leaf's mask twice (topology and buffer), its compression byte and value.
    assert_eq!(same_leaf - one, 4);
    rho[idx(40, 3, 3)] = 3.0;
    let new_leaf = encode(dims, &rho, false).len();
    assert_eq!(new_leaf - same_leaf, 64 + 64 + 1 + 4);
    // Half floats: 2 bytes less per value; the type name gains "_HalfFloat" and the grid
    // the bool metadata "is_saved_as_half_float" (name, type name, size, value).
    let half_meta = (4 + 22) + (4 + 4) + 4 + 1;
    let half = encode(dims, &rho, true).len();
    assert_eq!(half, new_leaf - 3 * 2 + "_HalfFloat".len() + half_meta);
    // The first leaf brings a root child, an internal-5 and an internal-4 node: their
    // masks (2 x 4096 and 2 x 512 bytes) dominate a nearly empty file.
    assert!(
        one - empty < 10_000,
        "one voxel costs {} bytes",
        one - empty
    );
}

#[test]
fn same_smog_same_bytes() {
    let dims = [150, 40, 140];
    let (rho, vel) = sample(dims);
    let smog = SmogVdb {
        dims,
        cell_size: 0.01,
        density: &rho,
        velocity: Some(&|c| vel[c]),
        half: false,
    };
    let a = encode_vdb(&smog).unwrap();
    assert_eq!(a, encode_vdb(&smog).unwrap());
    // ...and a different smog gets a different UUID (bytes 21..57 of the header).
    let mut rho2 = rho.clone();
    rho2[0] = 9.0;
    let b = encode_vdb(&SmogVdb {
        density: &rho2,
        ..smog
    })
    .unwrap();
    assert_ne!(a[21..57], b[21..57]);
    assert_eq!(a[..8], 0x5644_4220i64.to_le_bytes());
    // ...and so does a different velocity where the density is the same (in a voxel
    // with smog: elsewhere the file holds no velocity).
    let held = rho.iter().rposition(|&r| r != 0.0).unwrap();
    let mut vel2 = vel.clone();
    vel2[held][2] += 1.0;
    let c = encode_vdb(&SmogVdb {
        velocity: Some(&|c| vel2[c]),
        ..smog
    })
    .unwrap();
    assert_ne!(a[21..57], c[21..57]);
    assert_eq!(a.len(), c.len());
    // The file streamed to disk is the one made in memory, byte for byte.
    let path = scratch("vdb-same").join("0001.vdb");
    write_vdb(&path, &smog).unwrap();
    assert!(
        std::fs::read(&path).unwrap() == a,
        "the streamed file differs"
    );
}

/// Each grid's descriptor gives its own start (right after the descriptor) and its end,
/// where the next grid's descriptor or the file ends: the counting pass found the
/// positions that the writing pass then filled, at full and half precision.
#[test]
fn the_offsets_point_at_each_grid_and_the_end() {
    let dims = [150, 40, 140];
    let (rho, vel) = sample(dims);
    for half in [false, true] {
        let bytes = encode_vdb(&SmogVdb {
            dims,
            cell_size: 0.01,
            density: &rho,
            velocity: Some(&|c| vel[c]),
            half,
        })
        .unwrap();
        let u32_at = |p: usize| u32::from_le_bytes(bytes[p..p + 4].try_into().unwrap()) as usize;
        let i64_at = |p: usize| i64::from_le_bytes(bytes[p..p + 8].try_into().unwrap()) as usize;
        // A descriptor: name, type name, instance parent (strings), then 3 offsets.
        let descriptor = |name: &str| {
            let mut tag = (name.len() as u32).to_le_bytes().to_vec();
            tag.extend_from_slice(name.as_bytes());
            let start = bytes.windows(tag.len()).position(|w| w == tag).unwrap();
            let mut p = start + tag.len();
            p += 4 + u32_at(p); // type name
            p += 4 + u32_at(p); // instance parent
            let offsets = [i64_at(p), i64_at(p + 8), i64_at(p + 16)];
            (start, p + 24, offsets)
        };
        let (_, after_d, [grid_d, block_d, end_d]) = descriptor("density");
        let (start_v, after_v, [grid_v, block_v, end_v]) = descriptor("velocity");
        assert_eq!(grid_d, after_d, "half {half}");
        assert!(grid_d < block_d && block_d < end_d, "half {half}");
        assert_eq!(end_d, start_v, "half {half}");
        assert_eq!(grid_v, after_v, "half {half}");
        assert!(grid_v < block_v && block_v < end_v, "half {half}");
        assert_eq!(end_v, bytes.len(), "half {half}");
    }
}

#[test]
fn file_sizes_at_the_throwing_resolution() {
    // 64^3 with about 5% of the cells holding smog, in blobs as smog is.
    let n = 64usize;
    let mut rho = vec![0.0f32; n * n * n];
    let centres = [[16.0, 12.0, 20.0], [40.0, 20.0, 44.0], [48.0, 8.0, 12.0]];
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let p = [i as f32, j as f32, k as f32];
                let inside = centres
                    .iter()
                    .any(|c| (0..3).map(|a| (p[a] - c[a]).powi(2)).sum::<f32>() <= 10.0f32.powi(2));
                if inside {
                    rho[i + n * (j + n * k)] = 0.01 + hash01((i + n * (j + n * k)) as u64, 3);
                }
            }
        }
    }
    let active = rho.iter().filter(|&&v| v != 0.0).count();
    let share = active as f64 / rho.len() as f64;
    assert!((0.04..0.07).contains(&share), "{share}");
    let full = encode([n; 3], &rho, false).len();
    let half = encode([n; 3], &rho, true).len();
    let npy = 128 + 4 * rho.len();
    eprintln!(
        "64^3, {active} voxels with smog ({:.1}%): VDB {full} bytes, half {half} bytes; NPY {npy} bytes",
        100.0 * share
    );
    assert!(full < npy / 5);
    assert!(half < full);
}
