//! The transitions of Sec. 5 (DESIGN §2.8-9 and §2.13): fast particles at the surface
//! become smog, fast grains inside split into dust (Eq. 16), and dense, slow or still smog
//! condenses into dust (Eq. 17). Mass and momentum are kept exactly by each rule.
//!
//! Decisions are made in parallel from a snapshot; the changes to the particle store are
//! applied afterwards in particle order, so the result does not depend on thread count.

use crate::grid::kernel::MacKernel;
use crate::grid::{Label, MacGrid};
use crate::params::{Material, Transition};
use crate::particles::{Kind, Particles};
use crate::sampling::Rng;
use crate::smog::SmogField;
use glam::Vec3;
use rayon::prelude::*;

/// What a particle does this step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fate {
    Stays,
    /// Becomes smog in the Air cells around it.
    ToSmog,
    /// Breaks into this many dust particles of equal mass (Eq. 16).
    Split(u32),
}

/// Changes to the particle store, applied at the end of the step.
#[derive(Clone, Debug, Default)]
pub struct Pending {
    /// Particles to remove (same indexing as the store when they were decided).
    pub remove: Vec<bool>,
    /// New particles to append.
    pub spawn: Particles,
}

/// What the transitions did in one step (masses in kg, momenta in kg m/s).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TransitionReport {
    pub to_smog: u32,
    pub splits: u32,
    pub condensed: u32,
    pub mass_to_smog: f64,
    pub mass_from_smog: f64,
    /// Momentum carried from particles into smog, and from smog into dust.
    pub momentum_to_smog: [f64; 3],
    pub momentum_from_smog: [f64; 3],
    /// Still, thin smog dissipated (DESIGN §2.13).
    pub dissipated: f64,
}

/// Thresholds scaled for a particle of mass `m` (the paper's future work, DESIGN §3):
/// `(r / r_grain)^beta` with `r / r_grain = (m / m_grain)^(1/3)`.
#[inline]
fn size_scale(t: &Transition, m: f32, grain_mass: f32) -> f32 {
    if t.size_exponent == 0.0 {
        1.0
    } else {
        (m / grain_mass).powf(t.size_exponent / 3.0)
    }
}

/// DESIGN §2.8: a particle is at the surface when any of the 26 cells around its cell is
/// Air (beyond an open side counts as Air, beyond a wall does not).
pub fn at_surface(grid: &MacGrid, x: Vec3) -> bool {
    cell_at_surface(grid, grid.cell_of(x))
}

/// `at_surface` of every particle. Particles come mostly in cell order, so the last cell's
/// test is remembered (a pure memo: the result does not depend on how rayon splits).
pub fn at_surface_each(grid: &MacGrid, x: &[Vec3]) -> Vec<bool> {
    x.par_iter()
        .map_init(
            || (usize::MAX, false),
            |memo, &x| {
                let c = grid.cell_of(x);
                if memo.0 != c {
                    *memo = (c, cell_at_surface(grid, c));
                }
                memo.1
            },
        )
        .collect()
}

/// `at_surface` of the particles in cell `c`.
fn cell_at_surface(grid: &MacGrid, c: usize) -> bool {
    let [i, j, k] = grid.cell_coords(c);
    for dk in -1i32..=1 {
        for dj in -1i32..=1 {
            for di in -1i32..=1 {
                if di == 0 && dj == 0 && dk == 0 {
                    continue;
                }
                let q = [i as i32 + di, j as i32 + dj, k as i32 + dk];
                let mut outside = None;
                for a in 0..3 {
                    if q[a] < 0 {
                        outside = Some(2 * a);
                    } else if q[a] >= grid.n[a] as i32 {
                        outside = Some(2 * a + 1);
                    }
                }
                match outside {
                    Some(side) if grid.open[side] => return true,
                    Some(_) => {}
                    None => {
                        if grid.label[grid.cell(q[0] as usize, q[1] as usize, q[2] as usize)]
                            == Label::Air
                        {
                            return true;
                        }
                    }
                }
            }
        }
    }
    false
}

/// Eq. 15 and the rule table of DESIGN §2.9: each particle's fate. The neighbourhood's
/// mean velocity is the grid's velocity before projection at the particle (`vel_old`,
/// the mass-weighted average the transfer made).
pub fn decide(particles: &Particles, grid: &MacGrid, t: &Transition, grain_mass: f32) -> Vec<Fate> {
    let vel = &grid.vel_old;
    let kernel = MacKernel::new(1.0 / grid.dx, [vel[0].dims, vel[1].dims, vel[2].dims]);
    particles
        .x
        .par_iter()
        .zip(particles.v.par_iter())
        .zip(particles.m.par_iter().zip(particles.kind.par_iter()))
        // Particles are sorted by cell: remember the last cell's surface test (a pure
        // memo, so the result does not depend on how rayon splits the work).
        .map_init(
            || (usize::MAX, false),
            |memo, ((&x, &v), (&m, &kind))| {
                let scale = size_scale(t, m, grain_mass);
                let speed = v.length();
                // A fast particle moves on whatever its relative velocity.
                if speed < t.u_max * scale {
                    let mean = kernel.interpolate(vel, x);
                    if (v - mean).length() < t.u_rel * scale {
                        return Fate::Stays;
                    }
                }
                let c = grid.cell_of(x);
                if memo.0 != c {
                    *memo = (c, cell_at_surface(grid, c));
                }
                let surface = memo.1;
                let split = || {
                    let n = (speed / (t.u_max * scale) * t.split_gain)
                        .round()
                        .clamp(2.0, t.split_max.max(2) as f32);
                    Fate::Split(n as u32)
                };
                match (kind, surface) {
                    (_, true) if t.smog => Fate::ToSmog,
                    (Kind::Grain, _) if t.split => split(),
                    _ => Fate::Stays,
                }
            },
        )
        .collect()
}

/// Sec. 5.1: carries out the fates. Smog gets its mass and momentum at once; particles
/// to remove and dust to add go into `pending`. `step_seed` makes the dust jitter
/// reproducible.
#[allow(clippy::too_many_arguments)]
pub fn particles_to_smog_and_dust(
    particles: &Particles,
    fates: &[Fate],
    grid: &MacGrid,
    smog: &mut SmogField,
    material: &Material,
    step_seed: u64,
    next_id: &mut u32,
    pending: &mut Pending,
) -> TransitionReport {
    let mut report = TransitionReport::default();
    pending.remove.clear();
    pending.remove.resize(particles.len(), false);
    let dx = grid.dx;
    let grain_mass = material.grain_mass(dx);
    let grain_radius = material.grain_radius(dx);
    // In order, but only the particles that do anything: most stay (the Explosion holds
    // 1.45M particles, of which some 25k change in a substep of its blast).
    let active: Vec<usize> = fates
        .par_iter()
        .enumerate()
        .filter(|(_, f)| **f != Fate::Stays)
        .map(|(p, _)| p)
        .collect();
    for p in active {
        let (x, v, m) = (particles.x[p], particles.v[p], particles.m[p]);
        let mut fate = fates[p];
        if fate == Fate::ToSmog {
            if smog.deposit(grid, x, m, v) {
                pending.remove[p] = true;
                report.to_smog += 1;
                report.mass_to_smog += m as f64;
                for a in 0..3 {
                    report.momentum_to_smog[a] += m as f64 * v[a] as f64;
                }
                continue;
            }
            // No Air cell among its 8 after all: a grain splits instead, dust stays.
            fate = if particles.kind[p] == Kind::Grain {
                Fate::Split(2)
            } else {
                Fate::Stays
            };
        }
        if let Fate::Split(n) = fate {
            pending.remove[p] = true;
            report.splits += 1;
            let radius = grain_radius * (m / grain_mass).cbrt();
            let mut rng =
                Rng::new(step_seed ^ (particles.id[p] as u64).wrapping_mul(0x2545_F491_4F6C_DD1D));
            for child in split_masses(m, n) {
                let offset = loop {
                    let o = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0;
                    if o.length_squared() <= 1.0 {
                        break o * radius;
                    }
                };
                let y = clamp_into(grid, x + offset);
                pending.spawn.push(y, v, child, Kind::Dust, *next_id);
                *next_id += 1;
            }
        }
    }
    report
}

/// `n` masses that add up to `m` exactly: `m / n` each, the last taking the remainder
/// (exact in f32: both are multiples of the ulp of `m / n`).
pub fn split_masses(m: f32, n: u32) -> Vec<f32> {
    let n = n.max(1);
    let each = m / n as f32;
    let last = (m as f64 - (n - 1) as f64 * each as f64) as f32;
    let mut out = vec![each; n as usize];
    out[n as usize - 1] = last;
    out
}

/// Keeps a jittered position inside the domain.
fn clamp_into(grid: &MacGrid, x: Vec3) -> Vec3 {
    let margin = 1e-3 * grid.dx;
    x.clamp(Vec3::splat(margin), grid.size() - margin)
}

/// Sec. 5.2, Eq. 17 (DESIGN §2.13): per cell, dense slow smog condenses into dust and
/// still smog settles into dust, whole dust masses at a time (the remainder stays); still
/// smog too thin to matter dissipates. New dust takes the cell's smog velocity.
pub fn smog_to_dust(
    smog: &mut SmogField,
    grid: &MacGrid,
    t: &Transition,
    material: &Material,
    step_seed: u64,
    next_id: &mut u32,
    pending: &mut Pending,
) -> TransitionReport {
    let mut report = TransitionReport::default();
    let dx = grid.dx;
    let vol = (dx as f64).powi(3);
    let m_dust = material.grain_mass(dx) * t.dust_mass;
    // Eq. 17 with N = 8 trilinear cells and rho_bar = m_dust / (8 dx^3).
    let rho_thres = t.alpha as f64 * m_dust as f64 / vol;
    enum Action {
        Condense(u32),
        Dissipate,
    }
    // Only the cells that act, in cell order.
    let act = |c: usize, speed: f32| {
        let rho = smog.rho[c];
        let whole = (rho * vol / m_dust as f64).floor() as u32;
        if (rho > rho_thres && speed < t.u_min) || (speed < t.u_stop && rho > t.rho_dis as f64) {
            (whole > 0).then_some(Action::Condense(whole))
        } else if speed < t.u_stop {
            Some(Action::Dissipate)
        } else {
            None
        }
    };
    // Row by row (smog's `cell_velocity` by offsets); quiet smog anywhere takes part.
    let (n, [u, v, w]) = (smog.n, [0, 1, 2].map(|a| &smog.vel[a]));
    let (sv, sw) = (v.dims[0], w.dims[0] * w.dims[1]);
    let actions: Vec<(usize, Action)> = (0..n[2])
        .into_par_iter()
        .flat_map_iter(|k| {
            let mut acts = Vec::new();
            for j in 0..n[1] {
                let c0 = n[0] * (j + n[1] * k);
                let (iu, iv, iw) = (u.idx(0, j, k), v.idx(0, j, k), w.idx(0, j, k));
                for i in 0..n[0] {
                    let c = c0 + i;
                    if smog.rho[c] <= 0.0 || grid.label[c] == Label::Solid {
                        continue;
                    }
                    let (iu, iv, iw) = (iu + i, iv + i, iw + i);
                    let vel = 0.5
                        * Vec3::new(
                            u.data[iu] + u.data[iu + 1],
                            v.data[iv] + v.data[iv + sv],
                            w.data[iw] + w.data[iw + sw],
                        );
                    if let Some(a) = act(c, vel.length()) {
                        acts.push((c, a));
                    }
                }
            }
            acts
        })
        .collect();
    for (c, action) in actions {
        match action {
            Action::Dissipate => {
                report.dissipated += smog.rho[c] * vol;
                smog.rho[c] = 0.0;
            }
            Action::Condense(count) => {
                let [i, j, k] = grid.cell_coords(c);
                let corner = Vec3::new(i as f32, j as f32, k as f32) * dx;
                let mut rng = Rng::new(step_seed ^ (c as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
                for _ in 0..count {
                    let v = smog.take_from_cell(c, m_dust as f64);
                    let jitter = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
                    let x = clamp_into(grid, corner + (Vec3::splat(0.1) + jitter * 0.8) * dx);
                    pending.spawn.push(x, v, m_dust, Kind::Dust, *next_id);
                    *next_id += 1;
                    report.condensed += 1;
                    report.mass_from_smog += m_dust as f64;
                    for a in 0..3 {
                        report.momentum_from_smog[a] += m_dust as f64 * v[a] as f64;
                    }
                }
            }
        }
    }
    report
}

/// Two-way drag between particles and smog (DESIGN §2.11), equal and opposite: the
/// relative velocity `w` of a particle and the smog of its cell decays by `exp(-k dt)`,
/// exchanging the impulse `mu (w - w')` with `mu` the reduced mass of the particle and
/// its share of the cell's smog. Particles `removed` this step take no part.
pub fn drag_particles(
    particles: &mut Particles,
    smog: &mut SmogField,
    cell_start: &[u32],
    removed: &[bool],
    k: f32,
    dt: f32,
) {
    if k <= 0.0 {
        return;
    }
    let decay = 1.0 - (-k * dt).exp();
    let vol = (smog.dx as f64).powi(3);
    // Particles are sorted by cell and have not moved since: cell `c` holds the particles
    // `cell_start[c]..cell_start[c + 1]`, and those are all of them.
    debug_assert_eq!(
        cell_start.last().map(|&l| l as usize),
        Some(particles.len())
    );
    let takes_drag = |c: usize| smog.band[c] && smog.rho[c] > 0.0;
    let impulse = |p: usize, c: usize, v: Vec3, m: f32, v_smog: Vec3| -> Vec3 {
        if removed.get(p).copied().unwrap_or(false) {
            return Vec3::ZERO;
        }
        // The particle's share of the cell's smog, and the pair's reduced mass.
        let count = (cell_start[c + 1] - cell_start[c]) as f64;
        let share = smog.rho[c] * vol / count;
        let mu = (m as f64 * share / (m as f64 + share)) as f32;
        (v - v_smog) * decay * mu
    };
    // One z slab's cells hold one run of the sorted particles: the slabs go in parallel.
    let (n, plane) = (smog.n, smog.n[0] * smog.n[1]);
    let mut slabs = Vec::with_capacity(n[2]);
    let mut rest = &mut particles.v[..cell_start[n[2] * plane] as usize];
    for k in 0..n[2] {
        let len = (cell_start[(k + 1) * plane] - cell_start[k * plane]) as usize;
        let (slab, tail) = rest.split_at_mut(len);
        slabs.push((k, slab));
        rest = tail;
    }
    let m = &particles.m;
    // Each particle gives its impulse to its cell's smog, whose share is summed in particle
    // order; only cells with smog in the band (quiet smog beyond it does not move, and so
    // takes no impulse).
    let given: Vec<(usize, Vec3)> = slabs
        .into_par_iter()
        .flat_map_iter(|(k, v)| {
            let first = cell_start[k * plane] as usize;
            let mut given = Vec::new();
            for c in k * plane..(k + 1) * plane {
                let (lo, hi) = (cell_start[c] as usize, cell_start[c + 1] as usize);
                if lo == hi || !takes_drag(c) {
                    continue;
                }
                let v_smog = smog.cell_velocity(c);
                let mut sum = Vec3::ZERO;
                for p in lo..hi {
                    let j = impulse(p, c, v[p - first], m[p], v_smog);
                    sum += j;
                    v[p - first] -= j / m[p];
                }
                if sum != Vec3::ZERO {
                    given.push((c, sum));
                }
            }
            given
        })
        .collect();
    smog.add_momenta(&given);
}
