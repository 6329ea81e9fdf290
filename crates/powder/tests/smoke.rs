mod common;
use common::*;
use powder::{Shape, Vec3};

#[test]
fn smoke_column() {
    let p = params([32, 24, 32], 0.01);
    let parts = grains(&p, Shape::Cylinder { base: Vec3::new(0.16, 0.0, 0.16), radius: 0.05, height: 0.15 }, Vec3::ZERO, Vec3::ZERO, 1);
    let mut s = sim(p, vec![], parts);
    println!("particles {}", s.particles.len());
    for _ in 0..40 {
        let r = s.step_frame();
        let xs: Vec<f32> = s.particles.x.iter().map(|x| ((x.x - 0.16).powi(2) + (x.z - 0.16).powi(2)).sqrt()).collect();
        let runout = xs.iter().cloned().fold(0.0, f32::max);
        let h = s.particles.x.iter().map(|x| x.y).fold(0.0, f32::max);
        let mut sp: Vec<f32> = s.particles.v.iter().map(|v| v.length()).collect();
        sp.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let mat = s.grid.label.iter().filter(|l| **l == powder::grid::Label::Fluid).count();
        println!("   mat {} p50 {:.4} p99 {:.4}", mat, sp[sp.len()/2], sp[sp.len()*99/100]);
        println!("frame {} sub {} it {} res {:.1e} groups {} vmax {:.4} runout {:.3} h {:.3} ms {:.1} ledger {:.2e}", r.frame, r.substeps, r.pressure_iterations_max, r.pressure_residual, r.rigid_groups, max_speed(&s.particles), runout, h, r.stage_ms.total, s.ledger.relative_error());
    }
}
