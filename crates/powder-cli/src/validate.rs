//! `powder validate`: check a scene and say what a run of it will cost, and warn about
//! what is legal but likely to go wrong (thin colliders, bodies starting inside solids).

use crate::run::load;
use crate::{transfer_name, Failure};
use powder::{Collider, Kind, Params, Particles, Shape, Vec3, SIDE_NAMES};
use powder_scene::bytes;
use std::path::Path;

fn shape_name(s: &Shape) -> &'static str {
    match s {
        Shape::Box { .. } => "box",
        Shape::Sphere { .. } => "sphere",
        Shape::Cylinder { .. } => "cylinder",
        Shape::Capsule { .. } => "capsule",
        Shape::Union(_) => "union",
        Shape::Mesh(_) => "mesh",
    }
}

/// Colliders thinner than this, in cells, get a warning: a particle moving `cfl` cells a
/// substep can cross them.
pub const THIN_CELLS: f32 = 2.0;

/// The first substep of a run: `powder::step::cfl_dt` on the initial particles, and the
/// substeps a frame at that step takes, within `max_substeps`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FirstStep {
    /// Fastest initial particle speed, m/s.
    pub vmax: f32,
    /// s.
    pub dt: f64,
    pub substeps: u32,
    /// `max_substeps` caps the frame, so its steps exceed the CFL number.
    pub capped: bool,
}

pub fn first_step(p: &Params, particles: &Particles) -> FirstStep {
    // As `powder::step::cfl_dt`, which needs a whole `Simulation` (the grid allocated).
    let vmax = particles.v.iter().map(|v| v.length()).fold(0.0, f32::max);
    let dt =
        powder::step::stable_dt(p.time.cfl, p.domain.cell_size, p.gravity.length(), vmax) as f64;
    let frame = 1.0 / p.time.fps as f64;
    let max = p.time.max_substeps.max(1);
    // `Simulation::step_frame` splits the frame evenly once the step reaches its end.
    let wanted = (frame / dt - 1e-9).ceil().max(1.0);
    FirstStep {
        vmax,
        dt: dt.max(frame / max as f64).min(frame),
        substeps: wanted.min(max as f64) as u32,
        capped: wanted > max as f64,
    }
}

/// Thickness of `shape` at its thinnest, m: exact for the primitives, the thinnest part
/// of a union, and for a mesh an estimate from its distance field (`mesh_thickness`).
pub fn thickness(shape: &Shape, dx: f32) -> f32 {
    match shape {
        Shape::Box { min, max } => (*max - *min).min_element(),
        Shape::Sphere { radius, .. } | Shape::Capsule { radius, .. } => 2.0 * radius,
        Shape::Cylinder { radius, height, .. } => (2.0 * radius).min(*height),
        Shape::Union(parts) => parts
            .iter()
            .map(|s| thickness(s, dx))
            .fold(f32::INFINITY, f32::min),
        Shape::Mesh(m) => mesh_thickness(m.values(), m.dims(), m.spacing(), dx),
    }
}

/// A mesh's thickness at its thinnest, m, from its samples: for every sample inside, the
/// deepest sample within a cell and a sample of it (a cube window); twice the least of
/// those depths. A slab of thickness `t < 2 dx` gives `t` (to within a sample spacing);
/// a part thicker than three cells gives more than `2 dx`, its corners and edges
/// included. No sample inside: 0, the mesh is thinner than a sample spacing or open.
pub fn mesh_thickness(values: &[f32], dims: [usize; 3], spacing: f32, dx: f32) -> f32 {
    let depth: Vec<f32> = values.iter().map(|&v| (-v).max(0.0)).collect();
    if !depth.iter().any(|&d| d > 0.0) {
        return 0.0;
    }
    let k = (dx / spacing).ceil().max(1.0) as usize + 1;
    // Separable running maximum, one axis at a time.
    let mut m = depth.clone();
    let stride = [1, dims[0], dims[0] * dims[1]];
    for a in 0..3 {
        let src = m.clone();
        for (i, out) in m.iter_mut().enumerate() {
            let c = (i / stride[a]) % dims[a];
            let lo = c.saturating_sub(k);
            let hi = (c + k).min(dims[a] - 1);
            let base = i - c * stride[a];
            *out = (lo..=hi)
                .map(|j| src[base + j * stride[a]])
                .fold(0.0, f32::max);
        }
    }
    let least = depth
        .iter()
        .zip(&m)
        .filter(|(&d, _)| d > 0.0)
        .map(|(_, &local)| local)
        .fold(f32::INFINITY, f32::min);
    2.0 * least
}

/// Particles `a..b` of `p` (positions and velocities are all the warnings read).
fn slice(p: &Particles, a: usize, b: usize) -> Particles {
    Particles {
        x: p.x[a..b].to_vec(),
        v: p.v[a..b].to_vec(),
        ..Particles::default()
    }
}

/// Warnings about the scene as it starts, one line each.
pub fn warnings(
    p: &Params,
    colliders: &[Collider],
    bodies: &[(usize, &Particles)],
    estimate: u64,
    machine: Option<u64>,
) -> Vec<String> {
    let mut out = Vec::new();
    let dx = p.domain.cell_size;
    let size = p.domain.size();
    for (i, c) in colliders.iter().enumerate() {
        let name = shape_name(&c.shape);
        let (lo, hi) = c.shape.bounds();
        if !(hi.cmpgt(Vec3::ZERO).all() && lo.cmplt(size).all()) && c.motion.is_static() {
            out.push(format!(
                "warning: collider[{i}] ({name}) lies outside the domain; it does nothing"
            ));
            continue;
        }
        let cells = thickness(&c.shape, dx) / dx;
        if cells < THIN_CELLS {
            let t = if cells > 0.0 {
                // Never "2.0" for what is under two.
                let shown = format!("{cells:.1}");
                let shown = if shown == "2.0" {
                    format!("{cells:.2}")
                } else {
                    shown
                };
                format!("{shown} cells thick")
            } else {
                "under half a cell thick (its distance field has no sample inside it)".into()
            };
            out.push(format!(
                "warning: collider[{i}] ({name}) is {t} at its thinnest; thin colliders leak at speed"
            ));
        }
    }
    for &(b, particles) in bodies {
        let mut inside = vec![0usize; colliders.len()];
        for x in &particles.x {
            if let Some(j) = colliders.iter().position(|c| c.sdf(*x, 0.0) < 0.0) {
                inside[j] += 1;
            }
        }
        for (j, &n) in inside.iter().enumerate().filter(|(_, &n)| n > 0) {
            out.push(format!(
                "warning: body[{b}]: {n} of its {} particles start inside collider[{j}]; they are pushed out in the first substep",
                particles.len()
            ));
        }
    }
    if let Some(total) = machine {
        if estimate > total {
            out.push(format!(
                "warning: the run needs about {} but this machine has {}; `powder run` will refuse it",
                bytes(estimate as f64),
                bytes(total as f64)
            ));
        }
    }
    out
}

pub fn validate(path: &Path) -> Result<(), Failure> {
    let (scene, label) = load(Some(path))?;
    let p = &scene.params;
    let d = &p.domain;
    // Bodies fill in order, so each one's particles are a run of `all`.
    let counts = scene.body_counts();
    let all = scene.particles();
    let total: usize = counts.iter().sum();
    let e = scene.estimate(total);
    let size = d.size();
    let open: Vec<&str> = SIDE_NAMES
        .iter()
        .zip(d.open)
        .filter(|(_, o)| *o)
        .map(|(n, _)| *n)
        .collect();

    println!("{label}: scene `{}` is valid", scene.name);
    println!(
        "  grid       {} x {} x {} cells of {} m = {} cells, {} x {} x {} m; open sides: {}",
        d.resolution[0],
        d.resolution[1],
        d.resolution[2],
        d.cell_size,
        e.cells,
        size.x,
        size.y,
        size.z,
        if open.is_empty() {
            "none".to_string()
        } else {
            open.join(", ")
        }
    );
    println!(
        "  particles  {total} ({} per cell, grain mass {:.3e} kg)",
        p.material.particles_per_cell,
        p.material.grain_mass(d.cell_size)
    );
    for (i, (b, n)) in scene.bodies.iter().zip(&counts).enumerate() {
        let kind = match b.kind {
            Kind::Grain => "grain",
            Kind::Dust => "dust",
        };
        println!("    body[{i}]  {} of {kind}: {n}", shape_name(&b.shape));
    }
    if e.emitted > 0 {
        println!(
            "  emitters   {} adding about {} grains over the run",
            p.emitters.len(),
            e.emitted
        );
    }
    println!("  colliders  {}", scene.colliders.len());
    println!(
        "  frames     {} at {} fps = {:.3} s simulated; {} transfer",
        scene.frames,
        p.time.fps,
        scene.frames as f64 / p.time.fps as f64,
        transfer_name(p.solver.transfer)
    );
    let s = first_step(p, &all);
    println!(
        "  time step  first {:.3e} s (CFL {}, fastest particle {:.2} m/s), {} substep{} per frame{}",
        s.dt,
        p.time.cfl,
        s.vmax,
        s.substeps,
        if s.substeps == 1 { "" } else { "s" },
        if s.capped {
            format!(
                " (capped by max_substeps = {}: the steps exceed the CFL number)",
                p.time.max_substeps
            )
        } else {
            String::new()
        }
    );
    if p.smog.enabled && p.smog.step_every > 1 {
        println!(
            "  smog       steps once every {} substeps and at each frame's last",
            p.smog.step_every
        );
    }
    println!(
        "  memory     about {}{}",
        bytes(e.memory_bytes as f64),
        if e.mesh_samples > 0 {
            format!(" ({} mesh distance samples)", e.mesh_samples)
        } else {
            String::new()
        }
    );
    println!(
        "  disk       about {} per frame, {} in all",
        bytes(e.frame_bytes as f64),
        bytes(e.frame_bytes as f64 * scene.frames as f64)
    );
    let mut bodies = Vec::new();
    let mut at = 0;
    for (i, &n) in counts.iter().enumerate() {
        bodies.push((i, slice(&all, at, at + n)));
        at += n;
    }
    let bodies: Vec<(usize, &Particles)> = bodies.iter().map(|(i, p)| (*i, p)).collect();
    for w in warnings(
        p,
        &scene.colliders,
        &bodies,
        e.memory_bytes,
        crate::machine::total_memory(),
    ) {
        println!("{w}");
    }
    Ok(())
}
