//! `powder validate`: check a scene and say what a run of it will cost.

use crate::run::load;
use crate::{transfer_name, Failure};
use powder::{Kind, Shape, SIDE_NAMES};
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

pub fn validate(path: &Path) -> Result<(), Failure> {
    let (scene, label) = load(Some(path))?;
    let p = &scene.params;
    let d = &p.domain;
    let counts = scene.body_counts();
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
    println!("  colliders  {}", scene.colliders.len());
    println!(
        "  frames     {} at {} fps = {:.3} s simulated; {} transfer",
        scene.frames,
        p.time.fps,
        scene.frames as f64 / p.time.fps as f64,
        transfer_name(p.solver.transfer)
    );
    println!("  memory     about {}", bytes(e.memory_bytes as f64));
    println!(
        "  disk       about {} per frame, {} in all",
        bytes(e.frame_bytes as f64),
        bytes(e.frame_bytes as f64 * scene.frames as f64)
    );
    Ok(())
}
