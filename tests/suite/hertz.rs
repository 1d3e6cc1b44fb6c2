//! Hertz elastic impacts against Chung & Ooi (2011) tests 1 and 2 (cases CO-T1, CO-T2).
//!
//! Tolerance: the case's 1e-3 (relative) on t_c, F_max and δ_max holds for N = t_c/Δt ≥ 50
//! with velocity Verlet, errors scaling as Δt². We run N ≈ 200, where the peak sampling error
//! alone is ≈ (π/2N)²/2 ≈ 3e-5, so 1e-3 is met with margin and still fails for a wrong
//! modulus convention (7 % off) or a wrong wall radius rule (r_ij = r_i: 29 % off in F_max).
//! The rebound speed (1e-4 in the case, error ~Δt^2.5) is checked at the case's tolerance.

use nalgebra::Vector3;
use shearlab::dem::Simulation;
use shearlab::dem::material::HertzModulus;

use crate::common::*;

fn co_t1(modulus: HertzModulus) -> (Simulation, f64) {
    let mut glass = hertz_material("glass", 4.8e10, 0.2, 2800.0);
    glass.modulus = modulus;
    let t_c = 4.03395e-5;
    let dt = t_c / 200.0;
    let st = pair_state(vec![glass], 0.01, 0.01, 1e-5, Vector3::new(10.0, 0.0, 0.0), Vector3::new(-10.0, 0.0, 0.0), dt);
    (Simulation::new(st, 1).unwrap(), t_c)
}

#[test]
fn co_t1_two_glass_spheres() {
    let (mut sim, _) = co_t1(HertzModulus::Textbook);
    let imp = record_impact(&mut sim, pair_overlap, pair_force, 10_000);
    // cases.toml CO-T1 expected values.
    assert!(rel(imp.duration, 4.03395e-5) < 1e-3, "t_c = {:e}", imp.duration);
    assert!(rel(imp.peak_force, 10696.9) < 1e-3, "F_max = {}", imp.peak_force);
    assert!(rel(imp.peak_overlap, 0.000274113) < 1e-3, "δ_max = {:e}", imp.peak_overlap);
    // Let the grains separate fully before reading the rebound speed.
    sim.run_steps(10).unwrap();
    for (i, sign) in [(0, -1.0), (1, 1.0)] {
        let v = sim.state.particles.velocity[i];
        assert!(rel(sign * v.x, 10.0) < 1e-4, "rebound v_{i} = {v:?}");
    }
    // The 2.87 formula of the brief agrees with the case's interpolated t_c to 6e-4.
    assert!(rel(imp.duration, 4.03638e-05) < 1e-3);
}

#[test]
fn co_t1_thesis_modulus_variant() {
    // With K_n = E/(2(1−ν)) (4.13) the same impact gives the case's `_if_Kn_is_E_over_2_1_minus_nu`
    // values: the test shows which convention `modulus: Thesis` implements.
    let (mut sim, _) = co_t1(HertzModulus::Thesis);
    let imp = record_impact(&mut sim, pair_overlap, pair_force, 10_000);
    assert!(rel(imp.peak_force, 11506.1) < 1e-3, "F_max = {}", imp.peak_force);
    assert!(rel(imp.duration, 3.75023e-05) < 1e-3, "t_c = {:e}", imp.duration);
    assert!(rel(imp.peak_overlap, 0.000254834) < 1e-3);
}

#[test]
fn co_t2_sphere_on_rigid_plane() {
    // Al alloy sphere, r = 0.1 m, v = 0.2 m/s onto a rigid plane: r_ij = 2r, R* = r, m* = m.
    let al = hertz_material("al", 7e10, 0.3, 2699.0);
    let t_c = 0.000731657;
    let mut st = shearlab::dem::SimState::new(vec![al, rigid()], t_c / 200.0, 0.01, 1);
    st.walls.push(floor(1));
    let a = st.particles.push(Vector3::new(0.0, 0.0, 0.1 + 1e-5), 0.1, 2699.0, 0);
    st.particles.velocity[a] = Vector3::new(0.0, 0.0, -0.2);
    let mut sim = Simulation::new(st, 1).unwrap();
    let overlap = |s: &Simulation| s.state.particles.radius[0] - s.state.particles.position[0].z;
    // The platen's recorded reaction: the grain pushes the floor down (−z).
    let force = |s: &Simulation| -s.state.walls[0].force.z;
    let imp = record_impact(&mut sim, overlap, force, 10_000);
    assert!(rel(imp.duration, t_c) < 1e-3, "t_c = {:e}", imp.duration);
    assert!(rel(imp.peak_force, 11369.9) < 1e-3, "F_max = {}", imp.peak_force);
    assert!(rel(imp.peak_overlap, 4.97172e-5) < 1e-3, "δ_max = {:e}", imp.peak_overlap);
    // Elastic rebound: the reaction's impulse is 2 m v = 2 · 11.3055 kg · 0.2 m/s.
    assert!(rel(imp.impulse, 2.0 * 11.3055 * 0.2) < 1e-3, "impulse = {}", imp.impulse);
    sim.run_steps(10).unwrap();
    assert!(rel(sim.state.particles.velocity[0].z, 0.2) < 1e-4);
    assert_eq!(sim.state.walls[0].force, Vector3::zeros());
}
