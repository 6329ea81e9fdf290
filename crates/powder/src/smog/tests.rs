//! Tests of the smog, with the face-by-face references that the row-wise passes must match
//! to the bit.

use super::*;
use crate::grid::region::nodes_of;

/// `project` by rows gives the bits of the face-by-face reference: velocities and
/// pressure, with walls and open sides, solids, sand and a partial band.
#[test]
fn projection_by_rows_matches_the_reference() {
    let domain = crate::params::Domain {
        resolution: [23, 17, 13],
        cell_size: 0.1,
        open: [false, true, false, true, true, false],
    };
    let mut g = MacGrid::new(&domain, &[], 0.0);
    let mut seed = 7u32;
    let mut next = || {
        seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        seed >> 8
    };
    for l in &mut g.label {
        *l = match next() % 7 {
            0 => Label::Solid,
            1 | 2 => Label::Fluid,
            _ => Label::Air,
        };
    }
    for a in 0..3 {
        for v in &mut g.vel[a].data {
            *v = (next() % 1000) as f32 / 500.0 - 1.0;
        }
    }
    let mut smog = SmogField::new(&g);
    for c in 0..smog.rho.len() {
        let [i, _, k] = smog.coords(c);
        if i > 4 && k < 9 && next() % 3 == 0 {
            smog.rho[c] = 1e-3;
        }
    }
    for a in 0..3 {
        for v in &mut smog.vel[a].data {
            *v = (next() % 1000) as f32 / 500.0 - 1.0;
        }
    }
    smog.update_band();
    assert!(smog.band.contains(&false) && smog.band.contains(&true));
    let mut want = smog.clone();
    let solver = || powder_pressure::PoissonSolver::new(g.n, g.pressure_boundary());
    let got = smog.project(&g, &mut solver(), 1e-6, 50);
    let stats = want.project_reference(&g, &mut solver(), 1e-6, 50);
    assert!(got == stats && got.iterations > 0);
    let bits = |s: &SmogField| {
        let v = s
            .vel
            .iter()
            .flat_map(|f| f.data.iter().map(|v| v.to_bits() as u64));
        v.chain(s.p.iter().map(|p| p.to_bits())).collect::<Vec<_>>()
    };
    assert!(bits(&smog) == bits(&want));
}

/// `sweep` face by face with its branches, as it was before the rows' inner runs took
/// the vectorised path.
fn sweep_reference(s: &mut SmogField, grid: &MacGrid, settling: f32, dt: f32, a: usize) -> f64 {
    let (n, dx, open, region) = (s.n, s.dx, s.open, s.region);
    let spans = &s.spans;
    let label = &grid.label;
    let lin = |c: [usize; 3]| cell_index(n, c);
    let dims = s.vel[a].dims;
    let fidx = |f: [usize; 3]| f[0] + dims[0] * (f[1] + dims[1] * f[2]);
    let faces = region.faces(a);
    // Along `a`, the cell `d` cells past a face's high side is `d * cs` further on.
    let cs = cell_stride(n, a);
    let fs = [1, dims[0], dims[0] * dims[1]][a];
    let settle = if a == 1 { settling } else { 0.0 };
    // Fluxes through each face, in density units (kg/m^3 moved into the high side).
    {
        let (vel, rho, band) = (&s.vel[a].data, &s.rho, &s.band);
        spans.for_each_row(&mut s.flux, Some(a), dims, faces, |idx, f0, row| {
            // The cell on the high side of the row's first face (when there is one).
            let h0 = lin(f0);
            for (q, fl) in row.iter_mut().enumerate() {
                *fl = 0.0;
                let fa = f0[a] + if a == 0 { q } else { 0 };
                let h = h0 + q;
                if !face_in_band_at(band, n, a, fa, h) {
                    continue;
                }
                let u = vel[idx + q] - settle;
                let cell_at = |d: isize| -> Option<usize> {
                    let p = fa as isize + d;
                    if p < 0 || p >= n[a] as isize {
                        return None;
                    }
                    let c = (h as isize + d * cs as isize) as usize;
                    (label[c] != Label::Solid).then_some(c)
                };
                let courant = (u * dt / dx) as f64;
                match (cell_at(-1), cell_at(0)) {
                    (Some(l), Some(h)) => {
                        let (up, down, far) = if u > 0.0 {
                            (l, h, cell_at(-2))
                        } else {
                            (h, l, cell_at(1))
                        };
                        let r_up = rho[up];
                        let r_far = far.map_or(r_up, |c| rho[c]);
                        // QUICKEST (Leonard 1979): third order in space and time. It is
                        // not limited, which keeps peaks; positivity comes from the
                        // scaling below.
                        let c = courant.abs().min(1.0);
                        let r_down = rho[down];
                        let face = r_up + 0.5 * (1.0 - c) * (r_down - r_up)
                            - (1.0 - c * c) / 6.0 * (r_down - 2.0 * r_up + r_far);
                        *fl = courant * face.max(0.0);
                    }
                    // Out through an open side; nothing comes in.
                    (Some(l), None) if fa == n[a] && open[2 * a + 1] && u > 0.0 => {
                        *fl = courant * rho[l]
                    }
                    (None, Some(h)) if fa == 0 && open[2 * a] && u < 0.0 => *fl = courant * rho[h],
                    _ => {}
                }
            }
        });
    }
    // Scale each cell's outgoing fluxes so it never gives more than it holds.
    {
        let (flux, rho) = (&s.flux, &s.rho);
        spans.for_each_row(&mut s.sweep[0], None, n, region, |c0, ijk, row| {
            let f0 = fidx(ijk);
            for (q, s) in row.iter_mut().enumerate() {
                let (c, lo) = (c0 + q, f0 + q);
                let outgoing = flux[lo + fs].max(0.0) + (-flux[lo]).max(0.0);
                *s = if outgoing > rho[c] {
                    rho[c] / outgoing
                } else {
                    1.0
                };
            }
        });
    }
    // A face's flux times its donor's scale (the donor is the upwind cell, if it is in
    // the region along `a`); `c` is the face's high-side cell index, `fa` its place.
    let (scale, flux) = (&s.sweep[0], &s.flux);
    let (rlo, rhi) = (region.lo[a], region.hi[a]);
    let scaled = |fl: f64, fa: usize, c: usize| -> f64 {
        let donor = if fl > 0.0 {
            (fa > rlo && fa <= rhi).then(|| c - cs)
        } else {
            (fa < n[a] && fa >= rlo && fa < rhi).then_some(c)
        };
        donor.map_or(fl, |d| fl * scale[d])
    };
    // Apply (antisymmetric, so the sum is kept).
    spans.for_each_row(&mut s.rho, None, n, region, |c0, ijk, row| {
        let f0 = fidx(ijk);
        for (q, r) in row.iter_mut().enumerate() {
            let (c, lo) = (c0 + q, f0 + q);
            let fa = ijk[a] + if a == 0 { q } else { 0 };
            let from_lo = scaled(flux[lo], fa, c);
            let to_hi = scaled(flux[lo + fs], fa + 1, c + cs);
            *r = (*r + from_lo - to_hi).max(0.0);
        }
    });
    // What left through open sides.
    let vol = (dx as f64).powi(3);
    let mut left = 0.0f64;
    for (side, fa) in [(0, 0), (1, n[a])] {
        if !open[2 * a + side] || fa < faces.lo[a] || fa >= faces.hi[a] {
            continue;
        }
        let mut plane = faces;
        plane.lo[a] = fa;
        plane.hi[a] = fa + 1;
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        for q in plane.lo[c]..plane.hi[c] {
            for p in plane.lo[b]..plane.hi[b] {
                let mut f = [0; 3];
                (f[a], f[b], f[c]) = (fa, p, q);
                // Faces beyond the runs were not written this sweep.
                if !face_in_band(&s.band, n, a, f) {
                    continue;
                }
                let fl = scaled(flux[fidx(f)], fa, lin(f));
                left += if side == 0 {
                    (-fl).max(0.0)
                } else {
                    fl.max(0.0)
                } * vol;
            }
        }
    }
    left
}

/// `max_face_speed` face by face, as it was before the lanes.
fn max_face_speed_reference(s: &SmogField, a: usize) -> f32 {
    let (rho, n, f, spans) = (&s.rho, s.n, &s.vel[a], &s.spans);
    let r = s.region.faces(a);
    let cs = cell_stride(n, a);
    r.slabs()
        .into_par_iter()
        .map(|k| {
            let mut fastest = 0.0f32;
            for j in r.lo[1]..r.hi[1] {
                let (lo, hi) = spans.row(Some(a), j, k);
                for i in lo.max(r.lo[0])..hi.min(r.hi[0]) {
                    let fa = [i, j, k][a];
                    let h = i + n[0] * (j + n[1] * k);
                    if (fa < n[a] && rho[h] > QUIET_DENSITY)
                        || (fa > 0 && rho[h - cs] > QUIET_DENSITY)
                    {
                        fastest = fastest.max(f.at(i, j, k).abs());
                    }
                }
            }
            fastest
        })
        .reduce(|| 0.0, f32::max)
}

/// A smog field on a small grid with solids, quiet and dense smog, and velocities up
/// to 1.5 cells a step; `inset` keeps the smog that far from the walls.
fn random_smog(inset: usize, seed: u32) -> (MacGrid, SmogField, f32) {
    use crate::params::Domain;
    let domain = Domain {
        resolution: [37, 9, 8],
        cell_size: 0.1,
        open: [false; 6],
    };
    let mut grid = MacGrid::new(&domain, &[], 0.0);
    let mut s = SmogField::new(&grid);
    let mut state = seed;
    let mut next = || {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (state >> 8) as f64 / (1u32 << 24) as f64
    };
    let n = s.n;
    let dt = 0.05;
    for c in 0..s.rho.len() {
        let [i, j, k] = node_coords(n, c);
        let inside = i >= inset && i + inset < n[0] && j >= inset.min(2) && k + inset.min(2) < n[2];
        grid.label[c] = match next() {
            x if x < 0.1 => Label::Solid,
            x if x < 0.3 => Label::Fluid,
            _ => Label::Air,
        };
        s.rho[c] = match next() {
            _ if !inside => 0.0,
            x if x < 0.2 => 0.0,
            x if x < 0.3 => 1e-8 * x,
            x => x * x,
        };
    }
    for f in &mut s.vel {
        for v in &mut f.data {
            *v = ((next() - 0.5) * 3.0 * 0.1 / dt as f64) as f32;
        }
        // Some faces at rest, as walls and rested faces are.
        for v in f.data.iter_mut().step_by(7) {
            *v = 0.0;
        }
    }
    s.update_band();
    (grid, s, dt)
}

/// The sweeps and the fastest face are those face by face to the bit: every axis, walls
/// and open sides, smog at the walls and away from them.
#[test]
fn sweeps_are_those_face_by_face() {
    for (inset, seed) in [(0, 3), (5, 8), (9, 21)] {
        let (grid, base, dt) = random_smog(inset, seed);
        assert!(!base.region.is_empty());
        for a in 0..3 {
            assert_eq!(
                base.max_face_speed(a).to_bits(),
                max_face_speed_reference(&base, a).to_bits(),
                "fastest face on lattice {a}"
            );
        }
        let opens = [
            [false; 6],
            [true; 6],
            [true, false, false, true, true, false],
        ];
        for (open, a) in opens.iter().flat_map(|&o| (0..3).map(move |a| (o, a))) {
            let mut fast = base.clone();
            fast.open = open;
            let mut slow = fast.clone();
            let left = fast.sweep(&grid, 0.3, dt, a);
            let want = sweep_reference(&mut slow, &grid, 0.3, dt, a);
            assert_eq!(
                left.to_bits(),
                want.to_bits(),
                "outflow, axis {a}, {open:?}"
            );
            for (c, (x, y)) in fast.rho.iter().zip(&slow.rho).enumerate() {
                assert_eq!(x.to_bits(), y.to_bits(), "cell {c}, axis {a}, {open:?}");
            }
        }
    }
}

/// `diffuse` cell by cell with its branches, as it was before the inner rows' path, in
/// `sweeps` sweeps or as many as `diffuse` takes.
fn diffuse_reference(s: &mut SmogField, grid: &MacGrid, mu: f32, dt: f32, sweeps: Option<usize>) {
    if mu <= 0.0 || s.region.is_empty() {
        return;
    }
    let (n, region) = (s.n, s.region);
    let lambda = (mu * dt / (s.dx * s.dx)) as f64;
    let open_cell = |c: usize| grid.label[c] != Label::Solid;
    let stride = [1, n[0], n[0] * n[1]];
    let (band, rho0, spans) = (&s.band, &s.rho, &s.spans);
    // Who is open around each cell, once for all the sweeps.
    spans.for_each_row(&mut s.links, None, n, region, |c0, ijk, row| {
        for (q, l) in row.iter_mut().enumerate() {
            let (c, ijk) = (c0 + q, [ijk[0] + q, ijk[1], ijk[2]]);
            *l = 0;
            for a in 0..3 {
                if ijk[a] > 0 && open_cell(c - stride[a]) {
                    *l |= 1 << (2 * a);
                }
                if ijk[a] + 1 < n[a] && open_cell(c + stride[a]) {
                    *l |= 1 << (2 * a + 1);
                }
            }
            if open_cell(c) {
                *l |= 1 << 6 | u8::from(band[c]) << 7;
            }
        }
    });
    let links = &s.links;
    let offsets = [
        -1,
        1,
        -(n[0] as isize),
        n[0] as isize,
        -((n[0] * n[1]) as isize),
    ];
    let offsets = [
        offsets[0],
        offsets[1],
        offsets[2],
        offsets[3],
        offsets[4],
        -offsets[4],
    ];
    // The open cells next to cell `c`, -x, +x, -y, +y, -z, +z.
    let neighbours = move |c: usize| {
        let l = links[c];
        (0..6)
            .filter(move |&b| l & (1 << b) != 0)
            .map(move |b| (c as isize + offsets[b]) as usize)
    };
    let sweeps = sweeps.unwrap_or_else(|| diffusion_sweeps(lambda));
    let [mut r, mut prev] = std::mem::take(&mut s.sweep);
    spans.for_each_row(&mut prev, None, n, region, |c0, _, row| {
        row.copy_from_slice(&rho0[c0..c0 + row.len()])
    });
    for _ in 0..sweeps {
        spans.for_each_row(&mut r, None, n, region, |c0, _, row| {
            for (q, out) in row.iter_mut().enumerate() {
                let c = c0 + q;
                // Beyond the band `r` stays `rho`: quiet smog is not moved.
                if links[c] & 1 << 7 == 0 {
                    *out = rho0[c];
                    continue;
                }
                let count = (links[c] & 0x3f).count_ones() as f64;
                let sum: f64 = neighbours(c).map(|q| prev[q]).sum();
                *out = (rho0[c] + lambda * sum) / (1.0 + lambda * count);
            }
        });
        std::mem::swap(&mut r, &mut prev);
    }
    let (r, mut new) = (prev, r);
    // Conservative update from the fluxes of `r` across faces of the band.
    spans.for_each_row(&mut new, None, n, region, |c0, _, row| {
        for (q, out) in row.iter_mut().enumerate() {
            let c = c0 + q;
            *out = rho0[c];
            if links[c] & 1 << 6 == 0 {
                continue;
            }
            for q in neighbours(c) {
                if band[c] || band[q] {
                    *out += lambda * (r[q] - r[c]);
                }
            }
        }
    });
    // Only a wildly unconverged solve could take a cell below zero: keep the old field.
    let ok = region.slabs().into_par_iter().all(|k| {
        (region.lo[1]..region.hi[1]).all(|j| {
            let (lo, hi) = spans.row(None, j, k);
            let c0 = n[0] * (j + n[1] * k);
            (lo.max(region.lo[0])..hi.min(region.hi[0])).all(|i| new[c0 + i] >= 0.0)
        })
    });
    if ok {
        let new = &new;
        spans.for_each_row(&mut s.rho, None, n, region, |c0, _, row| {
            row.copy_from_slice(&new[c0..c0 + row.len()])
        });
    }
    s.sweep = [new, r];
}

/// The diffusion is that cell by cell to the bit, with one sweep and with the most.
#[test]
fn diffusion_is_that_cell_by_cell() {
    for (inset, seed) in [(0, 5), (5, 13)] {
        let (grid, base, dt) = random_smog(inset, seed);
        for mu in [1e-5, 1e-2] {
            let (mut fast, mut slow) = (base.clone(), base.clone());
            fast.diffuse(&grid, mu, dt);
            diffuse_reference(&mut slow, &grid, mu, dt, None);
            assert_ne!(fast.rho, base.rho);
            for (c, (x, y)) in fast.rho.iter().zip(&slow.rho).enumerate() {
                assert_eq!(x.to_bits(), y.to_bits(), "cell {c}, mu {mu}");
            }
        }
    }
}

/// `diffusion_sweeps` stops where more sweeps change no density by 1e-12 of the peak, and
/// at the scenes' `lambda` (2e-4 to 4e-4) after 3.
#[test]
fn the_diffusion_stops_within_1e_12_of_the_converged_one() {
    assert_eq!(diffusion_sweeps(2e-4), 3);
    assert_eq!(diffusion_sweeps(4e-4), 3);
    assert_eq!(diffusion_sweeps(0.0), 1);
    let (grid, base, dt) = random_smog(0, 5);
    let dx = base.dx as f64;
    for lambda in [1e-5, 2e-4, 4e-4, 1e-2] {
        let mu = (lambda * dx * dx / dt as f64) as f32;
        let (mut fast, mut converged) = (base.clone(), base.clone());
        fast.diffuse(&grid, mu, dt);
        diffuse_reference(&mut converged, &grid, mu, dt, Some(DIFFUSION_SWEEPS));
        let peak = base.rho.iter().fold(0.0f64, |m, &r| m.max(r));
        let off = fast
            .rho
            .iter()
            .zip(&converged.rho)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(off <= 1e-12 * peak, "lambda {lambda}: {off:e} of {peak}");
        let moved = fast.rho.iter().zip(&base.rho).any(|(a, b)| a != b);
        assert!(moved, "lambda {lambda}: nothing diffused");
    }
}

/// A row at a time, the faces' velocities are `velocity_on_face`'s to the bit, on
/// every lattice, at the walls and across chunks.
#[test]
fn velocities_along_a_row_are_those_face_by_face() {
    let n = [37, 5, 4];
    let mut seed = 11u32;
    let vel = [0, 1, 2].map(|a| {
        let mut f = FaceField::new(face_dims(n, a));
        for v in &mut f.data {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            *v = (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5;
        }
        f
    });
    for (a, lattice) in vel.iter().enumerate() {
        let d = lattice.dims;
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i0 in (0..d[0]).step_by(ROW_CHUNK) {
                    let len = ROW_CHUNK.min(d[0] - i0);
                    let mut out = [[0.0; ROW_CHUNK]; 3];
                    velocities_along_row(&vel, a, [i0, j, k], &mut out, len);
                    for q in 0..len {
                        let want = velocity_on_face(&vel, a, [i0 + q, j, k]);
                        let got = [out[0][q], out[1][q], out[2][q]];
                        assert_eq!(
                            got.map(f32::to_bits),
                            want.to_array().map(f32::to_bits),
                            "lattice {a}, face {:?}",
                            [i0 + q, j, k]
                        );
                    }
                }
            }
        }
    }
}

impl SmogField {
    /// `project` as it was, face by face: the reference of its rows.
    fn project_reference(
        &mut self,
        grid: &MacGrid,
        solver: &mut PoissonSolver,
        tolerance: f64,
        max_iterations: u32,
    ) -> SolveStats {
        debug_assert_eq!(self.solver_dims, grid.n);
        let (n, dx, region) = (self.n, self.dx, self.region);
        let (band, spans) = (&self.band, &self.spans);
        self.cells.par_iter_mut().for_each(|c| *c = Cell::Air);
        spans.for_each(&mut self.cells, None, n, region, |c, _, cell| {
            *cell = match (band[c], grid.label[c]) {
                (false, _) => Cell::Air,
                (true, Label::Solid) => Cell::Solid,
                (true, _) => Cell::Fluid,
            };
        });
        // Faces touching a solid are at rest; faces touching sand take the grains' velocity.
        let lin = |c: [usize; 3]| cell_index(n, c);
        for a in 0..3 {
            let dims = self.vel[a].dims;
            let (cells, open) = (&self.cells, self.open);
            let cs = cell_stride(n, a);
            let grain = &grid.vel[a].data;
            spans.for_each_row(
                &mut self.vel[a].data,
                Some(a),
                dims,
                region.faces(a),
                |idx, f0, row| {
                    let h0 = lin(f0);
                    for (q, u) in row.iter_mut().enumerate() {
                        let (fa, h) = (f0[a] + if a == 0 { q } else { 0 }, h0 + q);
                        // The cells either side, `None` beyond the domain.
                        let sides = [(fa > 0).then(|| h - cs), (fa < n[a]).then_some(h)];
                        if !sides.iter().flatten().any(|&c| band[c]) {
                            continue;
                        }
                        let mut touches_material = false;
                        let mut touches_solid = false;
                        for (s, side) in sides.into_iter().enumerate() {
                            match side {
                                None => touches_solid |= !open[2 * a + s],
                                Some(c) if cells[c] == Cell::Solid => touches_solid = true,
                                Some(c) => touches_material |= grid.label[c] == Label::Fluid,
                            }
                        }
                        if touches_solid {
                            *u = 0.0;
                        } else if touches_material {
                            *u = grain[idx + q];
                        }
                    }
                },
            );
        }
        {
            let (cells, vel) = (&self.cells, &self.vel);
            self.rhs.par_iter_mut().for_each(|r| *r = 0.0);
            let [u, v, w] = [0, 1, 2].map(|a| &vel[a].data);
            let (du, dv) = (vel[0].dims, vel[1].dims);
            let dw = vel[2].dims;
            let (sv, sw) = (dv[0], dw[0] * dw[1]);
            spans.for_each_row(&mut self.rhs, None, n, region, |c0, [i0, j, k], row| {
                let (iu, iv) = (i0 + du[0] * (j + du[1] * k), i0 + dv[0] * (j + dv[1] * k));
                let iw = i0 + dw[0] * (j + dw[1] * k);
                for (q, r) in row.iter_mut().enumerate() {
                    if cells[c0 + q] == Cell::Fluid {
                        let (iu, iv, iw) = (iu + q, iv + q, iw + q);
                        // `divergence`, by offsets.
                        let div =
                            (u[iu + 1] - u[iu] + v[iv + sv] - v[iv] + w[iw + sw] - w[iw]) / dx;
                        *r = -(div * dx * dx) as f64;
                    }
                }
            });
        }
        let stats = solver.solve(
            &self.cells,
            &self.rhs,
            &mut self.p,
            tolerance,
            max_iterations,
        );
        // u -= grad p on faces with a Fluid side and no Solid side.
        for a in 0..3 {
            let dims = self.vel[a].dims;
            let (cells, p, open) = (&self.cells, &self.p, self.open);
            let cs = cell_stride(n, a);
            // A wall is a solid; an open side is air at `p = 0`.
            let side = |open: bool| (if open { Cell::Air } else { Cell::Solid }, 0.0);
            spans.for_each_row(
                &mut self.vel[a].data,
                Some(a),
                dims,
                region.faces(a),
                |_, f0, row| {
                    let h0 = lin(f0);
                    for (q, u) in row.iter_mut().enumerate() {
                        let (fa, h) = (f0[a] + if a == 0 { q } else { 0 }, h0 + q);
                        let (lo, p_lo) = if fa == 0 {
                            side(open[2 * a])
                        } else {
                            (cells[h - cs], p[h - cs])
                        };
                        let (hi, p_hi) = if fa == n[a] {
                            side(open[2 * a + 1])
                        } else {
                            (cells[h], p[h])
                        };
                        if lo == Cell::Solid
                            || hi == Cell::Solid
                            || (lo != Cell::Fluid && hi != Cell::Fluid)
                        {
                            continue;
                        }
                        *u -= ((p_hi - p_lo) / dx as f64) as f32;
                    }
                },
            );
        }
        stats
    }
}

/// The velocity at face `f` of lattice `a`: its own component, and the mean of the four
/// nearest faces of each other lattice (what trilinear interpolation gives there, with
/// the same clamping at walls). One face at a time: `velocities_along_row` is what runs.
fn velocity_on_face(vel: &[FaceField; 3], a: usize, f: [usize; 3]) -> Vec3 {
    let mut out = Vec3::ZERO;
    out[a] = vel[a].at(f[0], f[1], f[2]);
    for b in (0..3).filter(|&b| b != a) {
        let (data, d) = (&vel[b].data, vel[b].dims);
        let stride = [1, d[0], d[0] * d[1]];
        let top = d[a] - 1;
        let (lo, hi) = (f[a].saturating_sub(1).min(top), f[a].min(top));
        let mut g = f;
        g[a] = lo;
        // The faces (lo, f_b), (lo, f_b + 1), (hi, f_b), (hi, f_b + 1), summed in that order.
        let i0 = g[0] + d[0] * (g[1] + d[1] * g[2]);
        let i1 = i0 + (hi - lo) * stride[a];
        let s = 0.0 + data[i0] + data[i0 + stride[b]] + data[i1] + data[i1 + stride[b]];
        out[b] = 0.25 * s;
    }
    out
}

/// The density passes keep every pass under `MAX_COURANT`, and stay few when the velocity
/// has blown up.
#[test]
fn density_passes_are_bounded() {
    assert_eq!(density_passes(0.0), 1);
    assert_eq!(density_passes(MAX_COURANT), 1);
    assert_eq!(density_passes(MAX_COURANT * 1.01), 2);
    assert_eq!(density_passes(10.0), 12);
    for c in [1e30, f32::MAX, f32::INFINITY, f32::NAN] {
        assert!((1..=MAX_PASSES).contains(&density_passes(c)), "{c}");
    }
}

/// A solid moving through smog pushes the air: its faces carry its velocity, the air
/// ahead of it moves on and the band stays divergence-free. With the solid held at rest
/// the air ahead stays still.
#[test]
fn a_moving_solid_pushes_the_smog() {
    use crate::solids::{Collider, Motion, Shape};
    let domain = crate::params::Domain {
        resolution: [24, 12, 12],
        cell_size: 0.1,
        open: [false; 6],
    };
    let motion = Motion::Keyframed {
        times: vec![-1.0, 1.0],
        positions: vec![Vec3::new(-1.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0)],
        rotations: vec![Vec3::ZERO; 2],
    };
    let block = Collider {
        shape: Shape::Box {
            min: Vec3::new(0.6, 0.4, 0.4),
            max: Vec3::new(1.0, 0.8, 0.8),
        },
        friction: 0.0,
        motion,
    };
    let g = MacGrid::new(&domain, &[block], 0.0);
    assert!(g.moving_solids);
    let (lo, hi) = ([6, 4, 4], [10, 8, 8]);
    let inside = |c: [usize; 3]| (0..3).all(|d| c[d] >= lo[d] && c[d] < hi[d]);
    let mut g = g;
    for c in 0..g.label.len() {
        let ijk = g.cell_coords(c);
        g.label[c] = if inside(ijk) {
            Label::Solid
        } else {
            Label::Air
        };
    }
    let mut smog = SmogField::new(&g);
    smog.rho.iter_mut().for_each(|r| *r = 1e-3);
    smog.update_band();
    let solver = || powder_pressure::PoissonSolver::new(g.n, g.pressure_boundary());
    let mut still = smog.clone();
    let stats = smog.project(&g, &mut solver(), 1e-8, 200);
    assert!(stats.converged, "{stats:?}");
    // The face inside the block, and the cells just ahead of it.
    let mid = smog.vel[0].idx(8, 6, 6);
    assert!(
        (smog.vel[0].data[mid] - 1.0).abs() < 1e-3,
        "{}",
        smog.vel[0].data[mid]
    );
    let ahead = smog.vel[0].data[smog.vel[0].idx(11, 6, 6)];
    assert!(ahead > 0.3, "air ahead moves at {ahead}");
    for c in 0..smog.rho.len() {
        if smog.cells[c] == Cell::Fluid {
            assert!(
                smog.divergence(c).abs() < 1e-4,
                "cell {c}: {}",
                smog.divergence(c)
            );
        }
    }
    // At rest, as the smog had it before solids moved it.
    let mut g_still = g.clone();
    g_still.moving_solids = false;
    still.project(&g_still, &mut solver(), 1e-8, 200);
    let ahead = still.vel[0].data[still.vel[0].idx(11, 6, 6)];
    assert!(ahead.abs() < 1e-6, "{ahead}");
}

/// `advect_velocity` face by face, as it was before the lanes: per moving face of the
/// band the step back and the range of its 8 values, then the step forward and the clamp.
fn advect_velocity_reference(s: &mut SmogField, dt: f32) {
    use crate::grid::kernel::{gather8, trilinear};
    let src = s.vel.clone();
    let (n, dx) = (s.n, s.dx);
    let kernel = MacKernel::new(1.0 / dx, [src[0].dims, src[1].dims, src[2].dims]);
    for a in 0..3 {
        let (phi, dims) = (&src[a].data, src[a].dims);
        let mut faces = Vec::new();
        let r = s.region.faces(a);
        for k in r.lo[2]..r.hi[2] {
            for j in r.lo[1]..r.hi[1] {
                let (lo, hi) = s.spans.row(Some(a), j, k);
                for i in lo.max(r.lo[0])..hi.min(r.hi[0]) {
                    let f = [i, j, k];
                    let u = velocity_on_face(&src, a, f);
                    if face_in_band(&s.band, n, a, f) && u != Vec3::ZERO {
                        let x = (Vec3::new(i as f32, j as f32, k as f32) + face_offset(a)) * dx;
                        faces.push((src[a].idx(i, j, k), x, u));
                    }
                }
            }
        }
        let mut hat = phi.clone();
        let mut bounds = vec![[0.0f32; 2]; phi.len()];
        for &(i, x, u) in &faces {
            let (base, w) = kernel.lattice_stencil(x - u * dt, a);
            let around = gather8(phi, dims, base);
            hat[i] = trilinear(&around, &w);
            let (lo, hi) = around
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
                    (l.min(v), h.max(v))
                });
            bounds[i] = [lo, hi];
        }
        for &(i, x, u) in &faces {
            let (base, w) = kernel.lattice_stencil(x + u * dt, a);
            let again = trilinear(&gather8(&hat, dims, base), &w);
            let corrected = hat[i] + 0.5 * (phi[i] - again);
            let [lo, hi] = bounds[i];
            s.vel[a].data[i] = if lo <= hi {
                corrected.clamp(lo, hi)
            } else {
                corrected
            };
        }
    }
}

/// `advect_velocity` by lanes gives the face-by-face bits: smog at the walls and away,
/// velocities up to 1.5 cells a step, faces at rest, signed zeros and a NaN.
#[test]
fn velocity_advection_is_that_face_by_face() {
    for (inset, seed) in [(0, 4), (5, 9), (9, 17), (0, 31)] {
        let (_, mut base, dt) = random_smog(inset, seed);
        if seed == 31 {
            // Signed zeros, which min, max and clamp must treat as the reference does.
            for (q, v) in base.vel[1].data.iter_mut().enumerate() {
                if q % 3 == 0 {
                    *v = -0.0;
                }
            }
            for (q, v) in base.vel[0].data.iter_mut().enumerate() {
                if q % 5 == 1 {
                    *v = if q % 2 == 0 { 0.0 } else { -0.0 };
                }
            }
            base.vel[2].data[200] = f32::NAN;
        }
        let (mut fast, mut slow) = (base.clone(), base.clone());
        fast.advect_velocity(dt);
        advect_velocity_reference(&mut slow, dt);
        for a in 0..3 {
            assert_ne!(fast.vel[a].data, base.vel[a].data, "lattice {a} unchanged");
            for (i, (x, y)) in fast.vel[a].data.iter().zip(&slow.vel[a].data).enumerate() {
                assert_eq!(
                    x.to_bits(),
                    y.to_bits(),
                    "lattice {a}, face {i}, seed {seed}"
                );
            }
        }
    }
}

/// In still air the drag folded into the advection gives what the drag pass after it
/// gives: at every face the same value (a face at rest may keep a -0.0 that the pass
/// makes +0.0), NaN where that is NaN.
#[test]
fn drag_in_still_air_is_the_drag_pass() {
    let k = 2.0;
    for (inset, seed) in [(0, 4), (5, 9), (0, 31)] {
        let (_, mut base, dt) = random_smog(inset, seed);
        if seed == 31 {
            base.vel[0]
                .data
                .iter_mut()
                .step_by(4)
                .for_each(|v| *v = -0.0);
            base.vel[2].data[200] = f32::NAN;
        }
        base.rest_outside_band();
        let (mut folded, mut passes) = (base.clone(), base.clone());
        folded.advect_velocity_in_still_air(dt, k);
        passes.advect_velocity(dt);
        let undragged = passes.clone();
        passes.apply_air_drag(k, &FaceWinds::default(), dt);
        let mut moving = 0;
        for a in 0..3 {
            let faces = folded.vel[a].data.iter().zip(&passes.vel[a].data);
            for (i, (x, y)) in faces.enumerate() {
                let same = x == y || (x.is_nan() && y.is_nan());
                assert!(same, "seed {seed}, lattice {a}, face {i}: {x} against {y}");
                moving += usize::from(*x != 0.0 && *x != undragged.vel[a].data[i]);
            }
        }
        assert!(moving > 100, "seed {seed}: only {moving} faces dragged");
    }
}

/// The band cell by cell: within `BAND` cells (along each axis) of smog denser than
/// `QUIET_DENSITY`, and the region its box grown by `BAND + 1`.
fn band_reference(s: &SmogField) -> (Vec<bool>, Region) {
    let n = s.n;
    let dense: Vec<[usize; 3]> = (0..s.rho.len())
        .filter(|&c| s.rho[c] > QUIET_DENSITY)
        .map(|c| node_coords(n, c))
        .collect();
    let band = (0..s.rho.len())
        .map(|c| {
            let p = node_coords(n, c);
            dense
                .iter()
                .any(|d| (0..3).all(|a| d[a].abs_diff(p[a]) <= BAND))
        })
        .collect();
    let mut region = Region::default();
    for d in &dense {
        let one = Region {
            lo: *d,
            hi: d.map(|x| x + 1),
        };
        region = region.union(&one);
    }
    let region = if dense.is_empty() {
        region
    } else {
        region.grown(BAND + 1, n)
    };
    (band, region)
}

/// The band on grids thinner than `BAND` along some axis, and around a few dense cells at
/// the edges, the corners and inside: the passes' runs are cut at the grid's sides.
#[test]
fn band_is_that_cell_by_cell_on_thin_grids_and_at_the_edges() {
    let mut rng = crate::sampling::Rng::new(11);
    for resolution in [
        [1, 1, 1],
        [5, 1, 4],
        [3, 2, 1],
        [1, 7, 2],
        [20, 12, 9],
        [9, 4, 13],
    ] {
        let domain = crate::params::Domain {
            resolution,
            cell_size: 0.1,
            open: [false; 6],
        };
        let mut s = SmogField::new(&MacGrid::new(&domain, &[], 0.0));
        let n = s.n;
        for step in 0..6 {
            s.rho.iter_mut().for_each(|r| *r = 0.0);
            for _ in 0..step {
                let c = [0, 1, 2].map(|a| match rng.next_f32() {
                    x if x < 0.3 => 0,
                    x if x < 0.6 => n[a] - 1,
                    x => ((x * n[a] as f32) as usize).min(n[a] - 1),
                });
                s.rho[cell_index(n, c)] = 1.0;
            }
            s.update_band();
            let (band, region) = band_reference(&s);
            assert_eq!(s.band, band, "{resolution:?}, step {step}");
            assert_eq!(s.region, region, "{resolution:?}, step {step}");
        }
    }
}

/// `update_band` and `rest_outside_band` by rows give the band, region and faces at rest
/// of the cell-by-cell and face-by-face references, as the smog moves (so that an old band
/// is cleared) and when it is gone.
#[test]
fn band_and_rest_are_those_cell_by_cell() {
    for (inset, seed) in [(0, 2), (5, 6), (9, 40)] {
        let (_, mut s, _) = random_smog(inset, seed);
        for step in 0..4 {
            let (band, region) = band_reference(&s);
            assert_eq!(s.band, band, "seed {seed}, step {step}");
            assert_eq!(s.region, region, "seed {seed}, step {step}");
            let mut want = s.vel.clone();
            let (n, old) = (s.n, s.rested);
            for (a, w) in want.iter_mut().enumerate() {
                let r = old.faces(a);
                for f in nodes_of(r).collect::<Vec<_>>() {
                    if !face_in_band(&s.band, n, a, f) {
                        let i = w.idx(f[0], f[1], f[2]);
                        w.data[i] = 0.0;
                    }
                }
            }
            s.rest_outside_band();
            for a in 0..3 {
                let bits = |f: &FaceField| f.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&s.vel[a]), bits(&want[a]), "lattice {a}, step {step}");
            }
            // Move the smog: shift it along x, thin a part out, and at the end clear it.
            let c = s.rho.len();
            if step == 2 {
                s.rho.iter_mut().for_each(|r| *r = 0.0);
            } else {
                s.rho.rotate_right(3 + step);
                s.rho[..c / 3].iter_mut().for_each(|r| *r *= 1e-7);
            }
            s.update_band();
        }
    }
}

/// Advections one after another as the smog moves: nothing the advection's buffers kept
/// from the step before (the copy of the velocity, the step back, the batches of moving
/// faces) may leak into the next. Each step the smog moves 7 cells along x, the band and
/// the region with it (and the faces left behind come to rest), and the faces still match
/// the reference, which starts afresh every step.
#[test]
fn velocity_advection_follows_the_band_as_it_moves() {
    let (_, mut fast, dt) = random_smog(9, 5);
    fast.rest_outside_band();
    let mut slow = fast.clone();
    let n = fast.n;
    for step in 0..5 {
        let before = fast.region;
        for s in [&mut fast, &mut slow] {
            // The density shifted by 7 cells, to the left and then back.
            let shift = if step < 2 { -7 } else { 7 };
            let old = s.rho.clone();
            for (c, r) in s.rho.iter_mut().enumerate() {
                let [i, j, k] = node_coords(n, c);
                let from = i as isize - shift;
                *r = if (0..n[0] as isize).contains(&from) {
                    old[from as usize + n[0] * (j + n[1] * k)]
                } else {
                    0.0
                };
            }
            s.update_band();
            s.rest_outside_band();
        }
        assert_ne!(fast.region, before, "step {step}: the band did not move");
        fast.advect_velocity(dt);
        advect_velocity_reference(&mut slow, dt);
        for a in 0..3 {
            for (i, (x, y)) in fast.vel[a].data.iter().zip(&slow.vel[a].data).enumerate() {
                assert_eq!(
                    x.to_bits(),
                    y.to_bits(),
                    "step {step}, lattice {a}, face {i}"
                );
            }
        }
    }
}
