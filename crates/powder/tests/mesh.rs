//! Mesh colliders: the OBJ reader, the sampled SDF (distance and winding-number sign) and
//! the procedural hand.
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use powder::mesh::{procedural_hand, MeshError, MeshSdf, ObjProblem, SdfOptions, TriangleMesh};
use powder::Vec3;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

fn cube() -> TriangleMesh {
    TriangleMesh::from_obj_file(&data("cube.obj")).expect("cube.obj parses")
}

/// Icosahedron subdivided `levels` times, projected onto the sphere of `radius`.
fn icosphere(levels: usize, radius: f32) -> TriangleMesh {
    let t = (1.0 + 5.0f32.sqrt()) / 2.0;
    let mut v: Vec<Vec3> = [
        (-1.0, t, 0.0),
        (1.0, t, 0.0),
        (-1.0, -t, 0.0),
        (1.0, -t, 0.0),
        (0.0, -1.0, t),
        (0.0, 1.0, t),
        (0.0, -1.0, -t),
        (0.0, 1.0, -t),
        (t, 0.0, -1.0),
        (t, 0.0, 1.0),
        (-t, 0.0, -1.0),
        (-t, 0.0, 1.0),
    ]
    .iter()
    .map(|&(x, y, z)| Vec3::new(x, y, z).normalize())
    .collect();
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid = HashMap::new();
        let mut m = |a: u32, b: u32, v: &mut Vec<Vec3>| {
            *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                v.push(((v[a as usize] + v[b as usize]) * 0.5).normalize());
                v.len() as u32 - 1
            })
        };
        let mut g = Vec::with_capacity(f.len() * 4);
        for &[a, b, c] in &f {
            let (ab, bc, ca) = (m(a, b, &mut v), m(b, c, &mut v), m(c, a, &mut v));
            g.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = g;
    }
    TriangleMesh {
        vertices: v.into_iter().map(|p| p * radius).collect(),
        triangles: f,
    }
}

/// A torus about z (radii `big`, `small`) of `nu` x `nv` quads, 2 nu nv triangles.
fn torus(nu: usize, nv: usize, big: f32, small: f32) -> TriangleMesh {
    let tau = std::f32::consts::TAU;
    let mut vertices = Vec::new();
    for i in 0..nu {
        for j in 0..nv {
            let (u, v) = (tau * i as f32 / nu as f32, tau * j as f32 / nv as f32);
            let r = big + small * v.cos();
            vertices.push(Vec3::new(r * u.cos(), r * u.sin(), small * v.sin()));
        }
    }
    let id = |i: usize, j: usize| ((i % nu) * nv + j % nv) as u32;
    let mut triangles = Vec::new();
    for i in 0..nu {
        for j in 0..nv {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
    }
    TriangleMesh {
        vertices,
        triangles,
    }
}

/// A bumpy sphere (latitude-longitude, `nu` x `nv`): `nu (2 nv - 2)` triangles.
fn blob(nu: usize, nv: usize) -> TriangleMesh {
    let (pi, tau) = (std::f32::consts::PI, std::f32::consts::TAU);
    let mut vertices = vec![Vec3::Y, -Vec3::Y];
    for j in 1..nv {
        for i in 0..nu {
            let (u, v) = (tau * i as f32 / nu as f32, pi * j as f32 / nv as f32);
            let r = 1.0 + 0.15 * (5.0 * u).sin() * (4.0 * v).sin();
            vertices.push(r * Vec3::new(v.sin() * u.cos(), v.cos(), v.sin() * u.sin()));
        }
    }
    let id = |i: usize, j: usize| (2 + (j - 1) * nu + i % nu) as u32;
    let mut triangles = Vec::new();
    for i in 0..nu {
        triangles.push([0, id(i + 1, 1), id(i, 1)]);
        triangles.push([1, id(i, nv - 1), id(i + 1, nv - 1)]);
        for j in 1..nv - 1 {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
    }
    TriangleMesh {
        vertices,
        triangles,
    }
}

fn torus_sdf(p: Vec3, big: f32, small: f32) -> f32 {
    let q = Vec3::new(p.x, p.y, 0.0).length() - big;
    (q * q + p.z * p.z).sqrt() - small
}

/// Deterministic points in the box `[lo, hi]`.
fn points(n: usize, lo: Vec3, hi: Vec3) -> Vec<Vec3> {
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    let mut r = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    (0..n)
        .map(|_| lo + (hi - lo) * Vec3::new(r(), r(), r()))
        .collect()
}

fn parse_err(text: &str) -> (usize, ObjProblem) {
    match TriangleMesh::from_obj_str(text) {
        Err(MeshError::Parse { line, problem, .. }) => (line, problem),
        other => panic!("expected a parse error for {text:?}, got {other:?}"),
    }
}

#[test]
fn unit_cube_distances() {
    let mesh = cube();
    assert_eq!(mesh.vertices.len(), 8);
    assert_eq!(mesh.triangles.len(), 12);
    assert_eq!(mesh.bounds(), (Vec3::ZERO, Vec3::ONE));
    let h = 0.02;
    let sdf = MeshSdf::new(&mesh, h);
    let tol = 0.02;
    let c = Vec3::splat(0.5);
    assert!((sdf.sdf(c) + 0.5).abs() < tol, "centre {}", sdf.sdf(c));
    for a in 0..3 {
        for side in [0.0, 1.0] {
            let mut face = c;
            face[a] = side;
            let out = (side - 0.5) * 2.0 * 0.25;
            let mut outside = face;
            outside[a] += out;
            let mut inside = face;
            inside[a] -= out;
            assert!(sdf.sdf(face).abs() < tol, "face {face}: {}", sdf.sdf(face));
            assert!((sdf.sdf(outside) - 0.25).abs() < tol, "{outside}");
            assert!((sdf.sdf(inside) + 0.25).abs() < tol, "{inside}");
        }
    }
    // Off the grid: positive, about the true distance, and growing.
    let (lo, hi) = sdf.bounds();
    assert!(lo.cmple(Vec3::splat(-2.0 * h)).all() && hi.cmpge(Vec3::splat(1.0 + 2.0 * h)).all());
    let far = sdf.sdf(Vec3::new(5.0, 0.5, 0.5));
    assert!((far - 4.0).abs() < tol, "far {far}");
    assert!(sdf.sdf(Vec3::new(9.0, -3.0, 2.0)) > far);
    // A corner region: distance to the corner.
    let p = Vec3::new(1.2, 1.2, 1.2);
    assert!((sdf.sdf(p) - (0.2f32 * 3f32.sqrt())).abs() < tol);
}

#[test]
fn quads_negative_indices_and_ignored_lines_parse() {
    let quads = TriangleMesh::from_obj_file(&data("cube_quads.obj")).unwrap();
    assert_eq!(quads.vertices.len(), 8);
    assert_eq!(quads.triangles.len(), 12);
    // Fan triangulation of `f -8 -5 -6 -7`.
    assert_eq!(quads.triangles[0], [0, 3, 2]);
    assert_eq!(quads.triangles[1], [0, 2, 1]);
    // Same solid as the triangle fixture.
    let a = MeshSdf::new(&quads, 0.05);
    let b = MeshSdf::new(&cube(), 0.05);
    let same = |a: f32, b: f32| (a - b).abs() < 1e-6;
    assert!(a.values().iter().zip(b.values()).all(|(&a, &b)| same(a, b)));
    // CRLF line ends, a pentagon, a lone relative index.
    let text = "v 0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nv 0.5 1.5 0\r\nv 0 1 0\r\nf 1 2 3 4 -1\r\n";
    let m = TriangleMesh::from_obj_str(text).unwrap();
    assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
}

#[test]
fn bad_obj_inputs_name_the_line() {
    let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
    assert_eq!(
        parse_err("v 0 0 0\nv 1 0 x\n"),
        (2, ObjProblem::BadNumber("x".into()))
    );
    assert_eq!(
        parse_err("# c\nv nan 0 0\n"),
        (2, ObjProblem::BadNumber("nan".into()))
    );
    assert_eq!(
        parse_err("v 0 0 1e39\n"),
        (1, ObjProblem::BadNumber("1e39".into()))
    );
    assert_eq!(parse_err("\n\nv 1 2\n"), (3, ObjProblem::ShortVertex(2)));
    assert_eq!(
        parse_err(&format!("{tri}f 1 2 4\n")),
        (
            4,
            ObjProblem::IndexOutOfRange {
                index: 4,
                vertices: 3
            }
        )
    );
    assert_eq!(
        parse_err(&format!("{tri}f 1 2 0\n")),
        (
            4,
            ObjProblem::IndexOutOfRange {
                index: 0,
                vertices: 3
            }
        )
    );
    assert_eq!(
        parse_err(&format!("{tri}f -1 -2 -4\n")),
        (
            4,
            ObjProblem::IndexOutOfRange {
                index: -4,
                vertices: 3
            }
        )
    );
    assert_eq!(
        parse_err(&format!("{tri}f 1 2 -9223372036854775808\n")).0,
        4
    );
    assert_eq!(
        parse_err(&format!("{tri}f 1 2 3\nf 1/1 x/2 3\n")),
        (5, ObjProblem::BadNumber("x/2".into()))
    );
    assert_eq!(
        parse_err(&format!("{tri}\nf 1 2\n")),
        (5, ObjProblem::ShortFace(2))
    );
    assert_eq!(
        parse_err(&format!("{tri}f\n")),
        (4, ObjProblem::ShortFace(0))
    );
    for empty in ["", "# only a comment\n", tri, "vn 0 0 1\nl 1 2\n"] {
        assert!(
            matches!(
                TriangleMesh::from_obj_str(empty),
                Err(MeshError::NoTriangles { .. })
            ),
            "{empty:?}"
        );
    }
    // Files: the path and the line in the message.
    let e = TriangleMesh::from_obj_file(&data("bad_face.obj")).unwrap_err();
    assert_eq!(e.line(), Some(3));
    let msg = e.to_string();
    assert!(
        msg.contains("bad_face.obj:3:") && msg.contains("2 vertices"),
        "{msg}"
    );
    let e = TriangleMesh::from_obj_file(&data("no_such_file.obj")).unwrap_err();
    assert!(matches!(e, MeshError::Io { .. }));
    assert!(e.to_string().contains("no_such_file.obj"), "{e}");
}

#[test]
fn garbage_never_panics() {
    let base = std::fs::read(data("cube_quads.obj")).unwrap();
    let alphabet = b"vf -/0123456789.e#\n\r\t xnai+";
    let mut s = 12345u64;
    let mut r = |n: usize| {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 33) % n as u64) as usize
    };
    let mut parsed = 0;
    for _ in 0..3000 {
        let mut b = base.clone();
        for _ in 0..1 + r(8) {
            let at = r(b.len());
            match r(3) {
                0 => b[at] = alphabet[r(alphabet.len())],
                1 => {
                    b.remove(at);
                }
                _ => b.insert(at, r(256) as u8),
            }
        }
        if let Ok(m) = TriangleMesh::from_obj_str(&String::from_utf8_lossy(&b)) {
            parsed += 1;
            assert!(m
                .triangles
                .iter()
                .flatten()
                .all(|&i| (i as usize) < m.vertices.len()));
        }
    }
    assert!(parsed > 0);
}

#[test]
fn icosphere_matches_the_sphere() {
    let mesh = icosphere(3, 1.0);
    assert_eq!(mesh.triangles.len(), 1280);
    let h = 0.04;
    let sdf = MeshSdf::new(&mesh, h);
    let (lo, hi) = sdf.bounds();
    let mut worst = 0.0f32;
    for p in points(4000, lo, hi) {
        if p.length() < 0.15 {
            continue; // the cone point of |p| - 1 at the centre
        }
        worst = worst.max((sdf.sdf(p) - (p.length() - 1.0)).abs());
    }
    assert!(worst < 0.025, "worst error {worst}");
    // Off the grid: an upper bound on the distance, exact straight out from a face.
    assert!((sdf.sdf(Vec3::new(0.0, 4.0, 0.0)) - 3.0).abs() < 0.03);
    for p in points(1000, Vec3::splat(-4.0), Vec3::splat(4.0)) {
        if p.cmplt(lo).any() || p.cmpgt(hi).any() {
            assert!(sdf.sdf(p) > p.length() - 1.0 - 0.01, "{p}");
        }
    }
    // The clustered winding number gives the same signs as the exact sum.
    let coarse = MeshSdf::new(&mesh, 0.1);
    let exact = MeshSdf::try_new(
        &mesh,
        0.1,
        SdfOptions {
            winding_beta: f32::INFINITY,
            ..SdfOptions::default()
        },
    )
    .unwrap();
    let differ = coarse
        .values()
        .iter()
        .zip(exact.values())
        .filter(|(a, b)| a != b);
    assert_eq!(differ.count(), 0);
}

#[test]
fn torus_matches_the_analytic_torus() {
    let (big, small) = (0.6, 0.25);
    let mesh = torus(96, 48, big, small);
    let sdf = MeshSdf::new(&mesh, 0.02);
    let (lo, hi) = sdf.bounds();
    let mut worst = 0.0f32;
    for p in points(4000, lo, hi) {
        if Vec3::new(p.x, p.y, 0.0).length() < 0.1 {
            continue; // the ridge of the analytic SDF on the axis
        }
        worst = worst.max((sdf.sdf(p) - torus_sdf(p, big, small)).abs());
    }
    assert!(worst < 0.02, "worst error {worst}");
    assert!(sdf.sdf(Vec3::ZERO) > 0.3, "the hole is outside");
}

#[test]
fn open_cube_is_still_inside() {
    let mut mesh = cube();
    // Drop the top face (z = 1).
    let top = |t: &[u32; 3]| t.iter().all(|&i| mesh.vertices[i as usize].z == 1.0);
    let kept: Vec<[u32; 3]> = mesh.triangles.iter().filter(|t| !top(t)).copied().collect();
    assert_eq!(kept.len(), 10);
    mesh.triangles = kept;
    let sdf = MeshSdf::new(&mesh, 0.02);
    assert!(
        sdf.sdf(Vec3::splat(0.5)) < -0.4,
        "{}",
        sdf.sdf(Vec3::splat(0.5))
    );
    assert!(sdf.sdf(Vec3::new(0.5, 0.5, 0.2)) < -0.15);
    assert!(sdf.sdf(Vec3::new(1.3, 0.5, 0.5)) > 0.25);
    assert!(sdf.sdf(Vec3::new(0.5, 0.5, -0.3)) > 0.25);
    // Faces all turned inwards: still a solid (|winding| counts).
    let inward = TriangleMesh {
        vertices: cube().vertices,
        triangles: cube()
            .triangles
            .iter()
            .map(|&[a, b, c]| [a, c, b])
            .collect(),
    };
    let flipped = MeshSdf::new(&inward, 0.02);
    let outward = MeshSdf::new(&cube(), 0.02);
    let same = |a: f32, b: f32| (a - b).abs() < 1e-6;
    assert!(flipped
        .values()
        .iter()
        .zip(outward.values())
        .all(|(&a, &b)| same(a, b)));
}

#[test]
fn transformed_scales_then_moves() {
    let t = Vec3::new(2.0, -1.0, 0.5);
    let big = cube().transformed(2.0, t);
    assert_eq!(big.bounds(), (t, t + Vec3::splat(2.0)));
    let sdf = MeshSdf::new(&big, 0.04);
    assert!((sdf.sdf(t + Vec3::ONE) + 1.0).abs() < 0.04);
    let mirrored = cube().transformed(-1.0, Vec3::ZERO);
    assert_eq!(mirrored.bounds(), (-Vec3::ONE, Vec3::ZERO));
    assert_eq!(mirrored.triangles[0], [0, 2, 3]);
    let sdf = MeshSdf::new(&mirrored, 0.04);
    assert!((sdf.sdf(Vec3::splat(-0.5)) + 0.5).abs() < 0.04);
}

#[test]
fn sdf_errors_instead_of_panics() {
    let mesh = cube();
    let opts = SdfOptions::default();
    for h in [0.0, -1.0, f32::NAN, f32::INFINITY, 1e-5] {
        assert!(
            matches!(MeshSdf::try_new(&mesh, h, opts), Err(MeshError::Sdf(_))),
            "{h}"
        );
    }
    let empty = TriangleMesh::default();
    assert!(MeshSdf::try_new(&empty, 0.1, opts).is_err());
    let bad = TriangleMesh {
        vertices: vec![Vec3::ZERO; 2],
        triangles: vec![[0, 1, 2]],
    };
    assert!(MeshSdf::try_new(&bad, 0.1, opts).is_err());
    // Degenerate triangles (a point, a segment) are fine.
    let degenerate = TriangleMesh {
        vertices: vec![Vec3::ZERO, Vec3::X, Vec3::X * 2.0],
        triangles: vec![[0, 0, 0], [0, 1, 2]],
    };
    let sdf = MeshSdf::try_new(&degenerate, 0.1, opts).unwrap();
    assert!(sdf.values().iter().all(|v| v.is_finite() && *v >= 0.0));
    assert!((sdf.sdf(Vec3::new(1.0, 0.5, 0.0)) - 0.5).abs() < 0.01);
    assert!(sdf.sdf(Vec3::splat(f32::NAN)).is_nan());
}

#[test]
fn same_samples_on_one_and_two_threads() {
    let mesh = torus(64, 32, 0.6, 0.25);
    let build = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| MeshSdf::new(&mesh, 0.03))
    };
    let (a, b) = (build(1), build(2));
    assert_eq!(a.dims(), b.dims());
    let bits = |s: &MeshSdf| s.values().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert!(bits(&a) == bits(&b));
}

fn segment_gap(a: (Vec3, Vec3, f32), b: (Vec3, Vec3, f32)) -> f32 {
    // Sampled closest approach (an upper bound on the true one), minus both radii.
    let n = 64;
    let mut best = f32::INFINITY;
    for i in 0..=n {
        let p = a.0.lerp(a.1, i as f32 / n as f32);
        for j in 0..=n {
            best = best.min(p.distance(b.0.lerp(b.1, j as f32 / n as f32)));
        }
    }
    best - a.2 - b.2
}

#[test]
fn hand_is_one_piece_of_the_claimed_height() {
    let wrist = Vec3::new(0.3, 0.1, 0.2);
    for (scale, curl) in [(0.19, 1.0), (0.5, 0.0), (0.3, 1.5)] {
        let caps = procedural_hand(wrist, scale, curl);
        assert_eq!(caps.len(), 1 + 4 * 4 + 3);
        // Connected: a union-find over overlapping pairs ends with one set.
        let mut root: Vec<usize> = (0..caps.len()).collect();
        fn find(r: &mut [usize], i: usize) -> usize {
            if r[i] == i {
                i
            } else {
                let top = find(r, r[i]);
                r[i] = top;
                top
            }
        }
        for i in 0..caps.len() {
            let mut touches = false;
            for j in 0..caps.len() {
                if i != j && segment_gap(caps[i], caps[j]) < 0.0 {
                    touches = true;
                    let (ri, rj) = (find(&mut root, i), find(&mut root, j));
                    root[ri] = rj;
                }
            }
            assert!(touches, "capsule {i} touches nothing");
        }
        let r0 = find(&mut root, 0);
        assert!((0..caps.len()).all(|i| find(&mut root, i) == r0));
        // Height: wrist to the top of the middle finger is `scale`; nothing far below.
        let top = caps
            .iter()
            .map(|c| c.0.y.max(c.1.y) + c.2)
            .fold(f32::MIN, f32::max);
        let bottom = caps
            .iter()
            .map(|c| c.0.y.min(c.1.y) - c.2)
            .fold(f32::MAX, f32::min);
        assert!((top - wrist.y - scale).abs() < 1e-4 * scale, "top {top}");
        assert!(bottom >= wrist.y - 0.01 * scale, "bottom {bottom}");
        // Pose: thumb on +z, fingers curl to +x, width and thickness plausible.
        let (lo, hi) = caps.iter().fold(
            (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
            |(lo, hi), c| (lo.min(c.0.min(c.1) - c.2), hi.max(c.0.max(c.1) + c.2)),
        );
        assert!(hi.z - wrist.z > wrist.z - lo.z, "thumb side is +z");
        assert!((0.4..0.8).contains(&((hi.z - lo.z) / scale)));
        let tip = caps[8].1; // middle fingertip
        if curl > 0.0 {
            assert!(tip.x > wrist.x + 0.1 * scale * curl.min(1.0), "curl to +x");
        } else {
            assert!((tip.x - wrist.x).abs() < 1e-6);
        }
    }
}

/// Build time and memory of a 10k-triangle mesh at 64^3 samples:
/// `cargo test --release -p powder --test mesh -- --ignored --nocapture`.
#[test]
#[ignore]
fn timing_10k_triangles_64_cubed() {
    let mesh = blob(102, 50);
    assert_eq!(mesh.triangles.len(), 9_996);
    let (lo, hi) = mesh.bounds();
    let extent = (hi - lo).max_element();
    let h = extent / (64.0 - 7.0) * 1.0001;
    let all = rayon::current_num_threads();
    let mut built = Vec::new();
    for (name, beta, threads) in [
        ("clustered", 2.0, 1),
        ("clustered", 2.0, 2),
        ("clustered", 2.0, all),
        ("exact", f32::INFINITY, all),
    ] {
        let opts = SdfOptions {
            winding_beta: beta,
            ..SdfOptions::default()
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let t = Instant::now();
        let sdf = pool.install(|| MeshSdf::try_new(&mesh, h, opts).unwrap());
        let s = t.elapsed().as_secs_f64();
        let n: usize = sdf.dims().iter().product();
        println!(
            "{name:9} winding, {threads:2} thread(s): {:?} = {n} samples, {s:.3} s, {} bytes",
            sdf.dims(),
            std::mem::size_of_val(sdf.values())
        );
        built.push(sdf);
    }
    let (a, b) = (&built[0], &built[3]);
    let signs = a.values().iter().zip(b.values());
    let flips = signs.filter(|(x, y)| (**x < 0.0) != (**y < 0.0)).count();
    println!("samples whose sign differs, clustered vs exact: {flips}");
    assert!(built
        .iter()
        .all(|s| s.values() == a.values() || s.values() == b.values()));
}

/// A mesh far larger than the domain is sampled only over the domain (fuzzing found a
/// torus scaled by mistake that took minutes): inside the region the values are those of
/// the whole field, and the cost is that of the region.
#[test]
fn a_region_clips_the_samples_but_not_the_values_inside_it() {
    let mesh = torus(48, 24, 1.0, 0.3).transformed(1.0, Vec3::new(0.5, 0.4, 0.6));
    let h = 0.05;
    let whole = MeshSdf::new(&mesh, h);
    let region = (Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.8, 1.0));
    let part = MeshSdf::try_new_within(&mesh, h, SdfOptions::default(), Some(region)).unwrap();
    let count = |s: &MeshSdf| s.dims().iter().product::<usize>();
    assert!(
        count(&part) * 3 < count(&whole),
        "{:?} {:?}",
        part.dims(),
        whole.dims()
    );
    // The sampled box holds where the mesh meets the region.
    let (lo, hi) = part.bounds();
    let (mlo, mhi) = mesh.bounds();
    assert!(lo.cmple(mlo.max(region.0)).all(), "{lo}");
    assert!(hi.cmpge(mhi.min(region.1)).all(), "{hi}");
    let mut rng = powder::Rng::new(3);
    for _ in 0..2000 {
        let f = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
        let p = region.0 + (region.1 - region.0) * f;
        let (a, b) = (whole.sdf(p), part.sdf(p));
        assert!((a - b).abs() < 1e-5, "at {p}: {a} whole, {b} clipped");
    }
    // A mesh that misses the region costs a slab, and is outside there.
    let away = mesh.transformed(1.0, Vec3::new(10.0, 0.0, 0.0));
    let slab = MeshSdf::try_new_within(&away, h, SdfOptions::default(), Some(region)).unwrap();
    assert!(count(&slab) < count(&whole));
    assert!(slab.sdf(Vec3::splat(0.5)) > 0.0);
}
