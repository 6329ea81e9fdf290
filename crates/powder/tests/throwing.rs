//! The Throwing scene at reduced size (the paper's Fig. 6): the mass ledger closes every
//! substep with every transition active, and the thresholds of Table 2 order the smog.
mod common;
use common::*;
use powder::step::{cfl_dt, substep};
use powder::{Shape, Simulation, Vec3};

fn throwing(u_max: f32, u_rel: f32) -> Simulation {
    let mut p = params([32, 32, 32], 0.02);
    p.transition.u_max = u_max;
    p.transition.u_rel = u_rel;
    let ball = Shape::Sphere {
        center: Vec3::new(0.3, 0.35, 0.32),
        radius: 0.1,
    };
    let parts = grains(&p, ball, Vec3::new(3.0, 1.0, 0.5), Vec3::ZERO, 6);
    sim(p, vec![], parts)
}

/// Runs `seconds` substep by substep; returns the mass that became smog and the worst
/// relative ledger error seen after any substep.
fn run(s: &mut Simulation, seconds: f64) -> (f64, f64) {
    let mut to_smog = 0.0;
    let mut worst: f64 = 0.0;
    while s.time < seconds {
        let dt = cfl_dt(s).min(1.0 / 60.0);
        let r = substep(s, dt);
        s.time += dt as f64;
        to_smog += r.transitions.mass_to_smog;
        worst = worst.max(s.ledger.relative_error());
    }
    (to_smog, worst)
}

#[test]
fn ledger_closes_every_substep_with_every_transition_active() {
    let mut s = throwing(1.0, 0.2);
    let (to_smog, worst) = run(&mut s, 0.6);
    let l = s.ledger;
    println!(
        "0.6 s: grains {:.4} dust {:.4} smog {:.4} dissipated {:.2e} outflow {:.2e} of {:.4} kg; {:.4} kg went to smog; worst ledger error {worst:.1e}",
        l.grains, l.dust, l.smog, l.dissipated, l.outflow, l.initial, to_smog
    );
    assert!(
        to_smog > 0.0 && l.dust > 0.0,
        "the scene must exercise the transitions"
    );
    assert!(worst < 1e-9, "ledger error {worst:.2e}");
}

/// `[smog] step_every = 3`: the smog steps every third substep and at each frame's end;
/// the ledger still closes after every frame, and smog still forms and condenses.
#[test]
fn ledger_closes_with_the_smog_stepped_every_third_substep() {
    let mut s = throwing(1.0, 0.2);
    s.params.smog.step_every = 3;
    let (mut to_smog, mut condensed, mut substeps, mut worst) = (0, 0, 0, 0.0f64);
    while s.time < 0.6 {
        let r = s.step_frame();
        assert!(r.failure.is_none(), "{:?}", r.failure);
        (to_smog, condensed) = (to_smog + r.to_smog, condensed + r.condensed);
        substeps = substeps.max(r.substeps);
        worst = worst.max(s.ledger.relative_error());
    }
    println!(
        "0.6 s: {to_smog} particles to smog, {condensed} dust from smog, at most {substeps} substeps a frame, worst ledger error {worst:.1e}"
    );
    assert!(substeps > 3, "the smog must skip substeps");
    assert!(
        to_smog > 0 && condensed > 0,
        "the scene must exercise the smog"
    );
    assert!(worst < 1e-9, "ledger error {worst:.2e}");
}

#[test]
fn thresholds_of_table_2_order_the_smog() {
    let (none, _) = run(&mut throwing(100.0, 100.0), 0.5);
    let (some, _) = run(&mut throwing(4.3, 0.8), 0.5);
    let (lots, _) = run(&mut throwing(1.0, 0.2), 0.5);
    println!("mass to smog in 0.5 s: Fig. 6b {none:.4} kg, 6c {some:.4} kg, 6d {lots:.4} kg");
    assert_eq!(none, 0.0, "u_max = 100 must make no smog");
    assert!(
        lots > 3.0 * some.max(1e-12),
        "Fig. 6d should make much more smog than 6c"
    );
}
