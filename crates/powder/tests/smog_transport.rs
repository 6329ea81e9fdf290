//! Eq. 14: smog density moves conservatively, stays non-negative, settles at its terminal
//! speed and ends as dust on the floor.
mod common;
use common::*;
use powder::grid::face_offset;
use powder::{Particles, Vec3};

/// Sets the smog to a cosine bell of peak 1 kg/m^3 and `radius` (m) around `centre`, by
/// the distance in the x-y plane (a column through every z layer).
fn cosine_bell(s: &mut powder::Simulation, centre: Vec3, radius: f32) {
    let (n, dx) = (s.smog.n, s.smog.dx);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let x = (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * dx;
                let r = (x - centre).truncate().length() / radius;
                let c = s.smog.cell(i, j, k);
                s.smog.rho[c] = if r < 1.0 {
                    0.5 * (1.0 + (std::f64::consts::PI * r as f64).cos())
                } else {
                    0.0
                };
            }
        }
    }
}

#[test]
fn rotating_blob_keeps_mass_exactly_and_most_of_its_peak() {
    let n = 48;
    let dx = 0.01;
    let p = params([n, n, 4], dx);
    let mut s = sim(p, vec![], Particles::default());
    let centre = Vec3::new(0.24, 0.24, 0.02);
    let omega = 2.0 * std::f32::consts::PI; // one turn per second
    for a in 0..3 {
        let f = &mut s.smog.vel[a];
        let dims = f.dims;
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let x =
                        (Vec3::new(i as f32, j as f32, k as f32) + face_offset(a)) * dx - centre;
                    let u = Vec3::new(-omega * x.y, omega * x.x, 0.0);
                    let idx = f.idx(i, j, k);
                    f.data[idx] = u[a];
                }
            }
        }
    }
    // A smooth blob (a cosine bell of radius 8 cells), 12 cells from the centre.
    cosine_bell(&mut s, Vec3::new(0.36, 0.24, 0.02), 0.08);
    let m0 = s.smog.mass();
    let peak0 = s.smog.rho.iter().cloned().fold(0.0, f64::max);
    let steps = 160;
    let dt = 1.0 / steps as f32;
    let mut min_seen = f64::INFINITY;
    for _ in 0..steps {
        let out = s.smog.advect_density(&s.grid, 0.0, dt);
        assert_eq!(out, 0.0);
        min_seen = s.smog.rho.iter().cloned().fold(min_seen, f64::min);
    }
    let m1 = s.smog.mass();
    let peak1 = s.smog.rho.iter().cloned().fold(0.0, f64::max);
    println!("one turn: mass {m0:.12e} -> {m1:.12e} (rel {:.1e}), peak {peak0:.3} -> {peak1:.3} ({:.0}%), min {min_seen:.1e}", (m1 - m0).abs() / m0, 100.0 * peak1 / peak0);
    assert!((m1 - m0).abs() <= 1e-12 * m0, "mass changed");
    assert!(min_seen >= 0.0, "negative density {min_seen}");
    assert!(
        peak1 >= 0.8 * peak0,
        "peak fell to {:.0}%",
        100.0 * peak1 / peak0
    );
}

/// A blob in a uniform stream that crosses 1.7 cells a step along y and 0.4 along x: y
/// takes two sweeps a step, x one (`advect_density` sweeps each axis as often as its own
/// Courant number needs). Mass is exact, density non-negative, the blob's centre moves
/// with the stream and its peak survives.
#[test]
fn a_blob_in_a_fast_diagonal_stream_moves_with_it() {
    let (n, dx) = ([40, 64, 4], 0.01);
    let mut s = sim(params(n, dx), vec![], Particles::default());
    let dt = 0.01;
    let u = Vec3::new(0.4, 1.7, 0.0) * dx / dt;
    for a in 0..3 {
        s.smog.vel[a].data.iter_mut().for_each(|v| *v = u[a]);
    }
    let start = Vec3::new(0.12, 0.12, 0.02);
    let centre_of = |s: &powder::Simulation| {
        let (mut sum, mut m) = (Vec3::ZERO.as_dvec3(), 0.0f64);
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let r = s.smog.rho[s.smog.cell(i, j, k)];
                    let x = (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * dx;
                    sum += x.as_dvec3() * r;
                    m += r;
                }
            }
        }
        (sum / m).as_vec3()
    };
    cosine_bell(&mut s, start, 0.06);
    let (m0, c0) = (s.smog.mass(), centre_of(&s));
    let peak0 = s.smog.rho.iter().cloned().fold(0.0, f64::max);
    let steps = 20;
    let mut min_seen = f64::INFINITY;
    for _ in 0..steps {
        assert_eq!(s.smog.advect_density(&s.grid, 0.0, dt), 0.0);
        min_seen = s.smog.rho.iter().cloned().fold(min_seen, f64::min);
    }
    let moved = (centre_of(&s) - c0) / dx;
    let peak = s.smog.rho.iter().cloned().fold(0.0, f64::max) / peak0;
    println!("moved {moved} cells (exact [8, 34]), peak kept {peak:.3}");
    assert!((s.smog.mass() - m0).abs() <= 1e-12 * m0, "mass changed");
    assert!(min_seen >= 0.0, "negative density {min_seen}");
    let exact = u * dt * steps as f32 / dx;
    assert!(
        (moved - exact).length() < 0.05,
        "moved {moved}, not {exact}"
    );
    assert!(peak > 0.5, "peak fell to {peak:.3}");
}

/// Eq. 13: the smog's velocity is advected to second order (MacCormack), not by a plain
/// semi-Lagrangian step. A transverse wave of 16 cells in a uniform stream keeps its
/// amplitude; the step back alone keeps 0.982 of it per step at Courant 0.4, 0.69 after 20.
#[test]
fn a_wave_in_a_uniform_stream_keeps_its_amplitude() {
    let (n, dx) = ([64, 8, 8], 0.01);
    let mut s = sim(params(n, dx), vec![], Particles::default());
    s.smog.rho.iter_mut().for_each(|r| *r = 1.0);
    let (speed, amplitude) = (1.0f32, 0.01f32);
    let k = 2.0 * std::f32::consts::PI / (16.0 * dx);
    // v on the y faces, which sit at the cells' centres along x.
    let wave = |x: f32| amplitude * (k * x).sin();
    s.smog.vel[0].data.iter_mut().for_each(|u| *u = speed);
    let v = &mut s.smog.vel[1];
    for kk in 0..v.dims[2] {
        for j in 0..v.dims[1] {
            for i in 0..v.dims[0] {
                let idx = v.idx(i, j, kk);
                v.data[idx] = wave((i as f32 + 0.5) * dx);
            }
        }
    }
    let (dt, steps) = (0.4 * dx / speed, 20);
    for _ in 0..steps {
        s.smog.update_band();
        s.smog.advect_velocity(dt);
    }
    // Least-squares amplitude against the exact solution, away from the inflow at x = 0
    // (8 cells behind the wave's travel) and the walls.
    let shift = speed * dt * steps as f32;
    let (mut dot, mut norm) = (0.0f64, 0.0f64);
    let v = &s.smog.vel[1];
    for kk in 2..6 {
        for j in 2..7 {
            for i in 24..56 {
                let e = wave((i as f32 + 0.5) * dx - shift) as f64 / amplitude as f64;
                dot += v.data[v.idx(i, j, kk)] as f64 * e;
                norm += e * e;
            }
        }
    }
    let kept = dot / norm / amplitude as f64;
    println!("amplitude kept after {steps} steps: {kept:.4}");
    assert!((0.9..1.02).contains(&kept), "kept {kept:.4} of the wave");
    // The stream itself is uniform, and so stays.
    let u = &s.smog.vel[0].data;
    assert!(
        u.iter().all(|&u| (u - speed).abs() < 1e-5),
        "the stream changed"
    );
}

#[test]
fn still_smog_falls_at_the_settling_speed_and_ends_as_dust_on_the_floor() {
    let dx = 0.01;
    let mut p = params([12, 24, 12], dx);
    p.smog.settling_speed = 0.1;
    p.smog.diffusion = 0.0;
    let w = p.smog.settling_speed as f64;
    let mut s = sim(p, vec![], Particles::default());
    // 4^3 cells of 20 kg/m^3: each cell holds less than one dust particle's mass, so it
    // stays smog in the air and condenses only once the floor has gathered enough.
    for k in 4..8 {
        for j in 12..16 {
            for i in 4..8 {
                let c = s.smog.cell(i, j, k);
                s.smog.rho[c] = 20.0;
            }
        }
    }
    let mass = s.smog.mass();
    s.ledger.smog = mass;
    s.ledger.initial = mass;
    let height = |s: &powder::Simulation| {
        let mut m = 0.0;
        let mut my = 0.0;
        for (c, &r) in s.smog.rho.iter().enumerate() {
            let [_, j, _] = s.grid.cell_coords(c);
            m += r;
            my += r * (j as f64 + 0.5) * dx as f64;
        }
        my / m
    };
    let y0 = height(&s);
    run_for(&mut s, 0.5);
    let y1 = height(&s);
    let speed = (y0 - y1) / s.time;
    println!(
        "smog centroid {y0:.4} -> {y1:.4} m in {:.2} s: {speed:.4} m/s (settling speed {w})",
        s.time
    );
    assert!((speed / w - 1.0).abs() < 0.1, "fell at {speed} m/s");
    run_for(&mut s, 3.0);
    let dust = s.particles.len();
    let low = s.particles.x.iter().all(|x| x.y < 3.0 * dx);
    println!(
        "after 3 s: {dust} dust particles, smog left {:.3e} kg of {mass:.3e}, ledger error {:.1e}",
        s.ledger.smog,
        s.ledger.relative_error()
    );
    assert!(dust > 0 && low, "smog should end as dust on the floor");
    assert!(
        s.ledger.relative_error() < 1e-9,
        "ledger error {}",
        s.ledger.relative_error()
    );
}

/// Eq. 13 with sand porous to the air: a slab of grains falling at 1 m/s over all of a
/// closed box but a one-cell gap at one wall. Were the grains impermeable, the air under
/// them would have to leave through the gap at about 20 m/s; air that passes through the
/// sand moves at about the sand's speed.
#[test]
fn sand_falling_through_smog_does_not_jet_the_air_through_gaps() {
    use powder::grid::Label;
    let n = 20;
    let p = params([n, n, n], 0.01);
    let mut s = sim(p, vec![], Particles::default());
    s.smog.rho.iter_mut().for_each(|r| *r = 1e-3);
    let (grid, smog) = (&mut s.grid, &mut s.smog);
    for k in 0..n {
        for j in 8..12 {
            for i in 1..n {
                let c = grid.cell(i, j, k);
                grid.label[c] = Label::Fluid;
            }
        }
    }
    // The grains' velocity on every face of the slab, -1 m/s down.
    let v = &mut grid.vel[1];
    for k in 0..n {
        for j in 8..=12 {
            for i in 1..n {
                let idx = v.idx(i, j, k);
                v.data[idx] = -1.0;
            }
        }
    }
    smog.update_band();
    let mut solver = powder_pressure::PoissonSolver::new(grid.n, grid.pressure_boundary());
    let stats = smog.project(grid, &mut solver, 1e-6, 500);
    assert!(stats.relative_residual <= 1e-5, "{stats:?}");
    let fastest = (0..3)
        .flat_map(|a| smog.vel[a].data.iter())
        .fold(0.0f32, |m, u| m.max(u.abs()));
    println!("fastest smog face {fastest:.2} m/s");
    assert!(fastest < 2.0, "the air jets at {fastest} m/s");
    // Still divergence-free in every cell.
    for c in 0..smog.rho.len() {
        assert!(
            smog.divergence(c).abs() < 1e-2,
            "div {} in {c}",
            smog.divergence(c)
        );
    }
}

/// `[smog] step_every`: the smog steps once every few substeps, over their time, and at
/// each frame's end. Still smog falls at its settling speed frame by frame whether it
/// steps every substep, every third, or (16, more than a frame has) once a frame at its
/// end; its mass is kept exactly.
#[test]
fn smog_stepped_less_often_keeps_pace_with_the_frames() {
    let dx = 0.01;
    let run = |every: u32| {
        let mut p = params([8, 32, 8], dx);
        p.smog.settling_speed = 0.1;
        p.smog.step_every = every;
        // Frames of 0.2 s: 13 substeps each at CFL 0.25 with nothing moving.
        p.time.fps = 5.0;
        p.time.cfl = 0.25;
        let mut s = sim(p, vec![], Particles::default());
        for k in 2..6 {
            for j in 20..26 {
                for i in 2..6 {
                    let c = s.smog.cell(i, j, k);
                    // Less than a dust particle a cell, and above `rho_dis`: none of it
                    // condenses in the air or dissipates (thin smog, still in its own
                    // velocity, would dissipate at its edges).
                    s.smog.rho[c] = 20.0;
                }
            }
        }
        (s.ledger.smog, s.ledger.initial) = (s.smog.mass(), s.smog.mass());
        let mut falls = Vec::new();
        let mut last = 23.0 * dx as f64;
        for _ in 0..3 {
            assert_eq!(s.step_frame().substeps, 13);
            let (mut m, mut my) = (0.0, 0.0);
            for (c, &r) in s.smog.rho.iter().enumerate() {
                m += r;
                my += r * (s.grid.cell_coords(c)[1] as f64 + 0.5) * dx as f64;
            }
            falls.push(last - my / m);
            last = my / m;
            assert!(
                s.ledger.relative_error() < 1e-12,
                "{}",
                s.ledger.relative_error()
            );
        }
        falls
    };
    // 0.1 m/s for 0.2 s: 2 cells a frame.
    for every in [1, 3, 16] {
        let falls = run(every);
        println!("step_every {every}: fell {falls:?} m a frame");
        for (f, fell) in falls.into_iter().enumerate() {
            assert!(
                (fell / 0.02 - 1.0).abs() < 0.03,
                "every {every}, frame {f}: fell {fell}"
            );
        }
    }
}
