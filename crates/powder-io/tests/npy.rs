//! Smog NPY files: exact header, round trip, and numpy's own reader.

mod common;

use common::{missing, python_with, run_python, scratch};
use powder_io::npy::{decode_npy_f32, npy_header};
use powder_io::{read_npy_f32, write_npy_f32};

/// Cell (i, j, k) holds `100 i + 10 j + k + 0.5`, in solver layout (x fastest).
fn sample(dims: [usize; 3]) -> Vec<f32> {
    let [nx, ny, nz] = dims;
    let mut d = vec![0.0; nx * ny * nz];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                d[i + nx * (j + ny * k)] = (100 * i + 10 * j + k) as f32 + 0.5;
            }
        }
    }
    d
}

#[test]
fn npy_header_is_exact() {
    let mut want = b"\x93NUMPY\x01\x00\x76\x00".to_vec(); // version 1.0, 118 header bytes
    want.extend_from_slice(b"{'descr': '<f4', 'fortran_order': False, 'shape': (64, 64, 64), }");
    want.extend_from_slice(&[b' '; 52]);
    want.push(b'\n');
    assert_eq!(want.len(), 128);
    assert_eq!(npy_header([64, 64, 64]), want);

    let dims = [5, 3, 4];
    let dir = scratch("npy-header");
    let path = dir.join("0001.npy");
    write_npy_f32(&path, dims, &sample(dims)).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let mut want = b"\x93NUMPY\x01\x00\x76\x00".to_vec();
    want.extend_from_slice(b"{'descr': '<f4', 'fortran_order': False, 'shape': (5, 3, 4), }");
    want.extend_from_slice(&[b' '; 55]);
    want.push(b'\n');
    assert_eq!(&bytes[..128], &want[..]);
    assert_eq!(bytes.len(), 128 + 4 * 60);
    // C order: z fastest, so the second value is cell (0, 0, 1), the fifth (0, 1, 0).
    let at = |n: usize| f32::from_le_bytes(bytes[128 + 4 * n..132 + 4 * n].try_into().unwrap());
    assert_eq!(at(0), 0.5);
    assert_eq!(at(1), 1.5);
    assert_eq!(at(4), 10.5);
    assert_eq!(at(12), 100.5);
    assert_eq!(at(59), 423.5);
}

#[test]
fn npy_round_trip() {
    let dir = scratch("npy-round-trip");
    for dims in [[5, 3, 4], [1, 1, 1], [7, 1, 2], [0, 3, 3]] {
        let path = dir.join("smog.npy");
        let mut data = sample(dims);
        if let Some(v) = data.first_mut() {
            *v = -0.0; // bits survive, not just values
        }
        if data.len() > 2 {
            data[1] = f32::MIN_POSITIVE / 4.0;
            data[2] = f32::INFINITY;
        }
        write_npy_f32(&path, dims, &data).unwrap();
        let (back_dims, back) = read_npy_f32(&path).unwrap();
        assert_eq!(back_dims, dims);
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&data), "{dims:?}");
    }
    assert!(write_npy_f32(&dir.join("bad.npy"), [2, 2, 2], &[0.0; 3]).is_err());
    assert!(!dir.join("bad.npy").exists());
    assert!(decode_npy_f32(&npy_header([2, 2, 2])).is_err()); // no data
}

const NUMPY_CHECK: &str = r#"
import json, sys
import numpy as np
a = np.load(sys.argv[1])
nx, ny, nz = a.shape
i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
want = (100 * i + 10 * j + k).astype(np.float32) + np.float32(0.5)
print(json.dumps({
    "numpy": np.__version__,
    "shape": list(a.shape),
    "dtype": a.dtype.str,
    "c_contiguous": bool(a.flags.c_contiguous),
    "equal": bool(np.array_equal(a, want)),
    "a_4_2_3": float(a[4, 2, 3]),
}))
"#;

#[test]
fn numpy_loads_the_file() {
    let Some((py, _)) = python_with(&["numpy"]) else {
        return missing("Python with numpy (Debian python3-numpy)");
    };
    let dims = [5, 3, 4];
    let dir = scratch("npy-numpy");
    let path = dir.join("0001.npy");
    write_npy_f32(&path, dims, &sample(dims)).unwrap();
    let out = run_python(&py, NUMPY_CHECK, &[path.display().to_string()], &[]);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    eprintln!("numpy {} read {}", v["numpy"], path.display());
    assert_eq!(v["shape"], serde_json::json!([5, 3, 4]));
    assert_eq!(v["dtype"], "<f4");
    assert_eq!(v["c_contiguous"], true);
    assert_eq!(v["a_4_2_3"], 423.5);
    assert_eq!(v["equal"], true, "{v}");
}
