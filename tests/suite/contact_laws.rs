//! The tangential and rolling laws and the contact kinematics, driven kinematically
//! (prescribed motion) so every expected value follows from the law's formula.
//!
//! Tolerances: with prescribed velocities the spring grows by exactly v·Δt per step, so
//! forces match their formulas to round-off (1e-9 relative); instants (slip onset, zero
//! crossing) are resolved to one step.

use nalgebra::Vector3;
use shearlab::dem::{Motion, SimState, Simulation};

use crate::common::*;

/// A 0.2 mm grain pressed onto a rigid floor by a fixed overlap giving f_n = 1 N, then
/// dragged along x at `v` (m/s) for `steps`, reversed for as many. Returns the x component of
/// the tangential force on the grain at every step and the step at which it reverses.
fn drag_on_floor(mu_s: f64, mu_d: f64, v: f64, steps: usize) -> (Vec<f64>, f64) {
    let k_n = 9.4e7;
    let mut sand = linear_material("sand", k_n, 1500.0);
    sand.tangential_stiffness = shearlab::dem::material::TangentialStiffness::Constant(5e5); // 500 N/mm (Table 5.1)
    sand.static_friction = mu_s;
    sand.dynamic_friction = mu_d;
    let dt = 1e-6;
    let mut st = SimState::new(vec![sand, rigid()], dt, 1e-5, 1);
    st.walls.push(floor(1));
    let r = 2e-4;
    let a = st.particles.push(Vector3::new(0.0, 0.0, r - 1.0 / k_n), r, 1500.0, 0);
    st.particles.motion[a] = Motion { velocity: Some(Vector3::new(v, 0.0, 0.0)), angular_velocity: Some(Vector3::zeros()), along: None };
    let mut sim = Simulation::new(st, 1).unwrap();
    let mut fx = vec![];
    for n in 0..2 * steps {
        if n == steps {
            sim.state.particles.motion[0].velocity = Some(Vector3::new(-v, 0.0, 0.0));
        }
        sim.step().unwrap();
        let c = &sim.state.wall_contacts[0].state;
        assert!((c.normal_force - 1.0).abs() < 1e-6, "normal force {}", c.normal_force);
        fx.push(c.tangential_force.x);
    }
    (fx, steps as f64)
}

#[test]
fn coulomb_stick_slip_and_unloading() {
    let (k_t, f_n, v, dt) = (5e5, 1.0, 1e-3, 1e-6);
    for (mu_s, mu_d) in [(0.24, 0.24), (0.24, 0.8 * 0.24)] {
        let (fx, rev) = drag_on_floor(mu_s, mu_d, v, 1000);
        // Sticking: |f_t| = K_t v t exactly, up to μ_s f_n.
        let onset = (mu_s * f_n / (k_t * v * dt)) as usize; // 480 steps
        for (n, f) in fx.iter().enumerate().take(onset - 1) {
            let expected = -k_t * v * dt * (n + 1) as f64;
            assert!((f - expected).abs() < 1e-9 * expected.abs(), "step {n}: f_t = {f}, K_t u = {expected}");
        }
        let peak = fx[..rev as usize].iter().map(|f| f.abs()).fold(0.0, f64::max);
        assert!(peak <= mu_s * f_n * (1.0 + 1e-12), "peak {peak} above μ_s f_n");
        assert!(peak >= mu_s * f_n - k_t * v * dt, "peak {peak} never reached μ_s f_n");
        // Sliding at μ_d f_n.
        for f in &fx[onset + 2..rev as usize] {
            assert!((f.abs() - mu_d * f_n).abs() < 1e-12, "sliding force {f}, μ_d f_n = {}", mu_d * f_n);
        }
        // Reversal: the spring holds only μ_d f_n / K_t, so the force crosses zero after that
        // displacement (not after μ_s f_n / K_t) and the work it releases is ½(μ_d f_n)²/K_t.
        let rev = rev as usize;
        let zero = fx[rev..].iter().position(|f| *f >= 0.0).unwrap() as f64;
        let expected = mu_d * f_n / (k_t * v * dt);
        assert!((zero - expected).abs() <= 1.0, "zero crossing after {zero} steps, expected {expected}");
        let released: f64 = fx[rev..rev + zero as usize].iter().map(|f| f * -v * dt).sum();
        let stored = 0.5 * (mu_d * f_n).powi(2) / k_t;
        assert!(released <= stored * (1.0 + 2.0 / expected), "released {released} J > stored {stored} J");
        assert!(released >= stored * (1.0 - 2.0 / expected), "released {released} J, stored {stored} J");
    }
}

/// Two grains with r2 = 2 r1 (Fig 4.5), held at a fixed overlap giving f_n = 1 N; P1 spun
/// about y at ω, P2 held. Returns the |rolling moment| per step and the contact parameters.
fn spin_pair(c_s: f64, omega: f64, steps: usize) -> Vec<f64> {
    let k_n = 9.4e7;
    let mut sand = linear_material("sand", k_n, 1500.0);
    sand.rolling_shape = c_s;
    let (r1, r2) = (1e-4, 2e-4);
    let mut st = pair_state(vec![sand], r1, r2, -1.0 / k_n, Vector3::zeros(), Vector3::zeros(), 1e-6);
    st.particles.motion[0] =
        Motion { velocity: Some(Vector3::zeros()), angular_velocity: Some(Vector3::new(0.0, omega, 0.0)), along: None };
    st.particles.motion[1] = FIXED;
    let mut sim = Simulation::new(st, 1).unwrap();
    (0..steps)
        .map(|_| {
            sim.step().unwrap();
            sim.state.pair_rolling(sim.state.pair_index(0, 1).unwrap()).moment.norm()
        })
        .collect()
}

#[test]
fn rolling_moment_linear_then_capped() {
    let (k_n, f_n, omega, dt) = (9.4e7, 1.0, 1.0, 1e-6);
    let r_ij = 2.0 * 1e-4 * 2e-4 / 3e-4; // (4.14)
    for c_s in [0.5, 1.0] {
        let big_r = c_s * r_ij; // (4.20)
        let k_phi = k_n * big_r * big_r / 4.0; // (4.21)
        let limit = 2.1 * f_n * big_r / 4.0; // ζ |m̄|, (B.34), (4.24)
        let onset = (limit / (k_phi * omega * dt)) as usize;
        let m = spin_pair(c_s, omega, 2 * onset);
        for (n, mn) in m.iter().enumerate().take(onset - 1) {
            let expected = k_phi * omega * dt * (n + 1) as f64;
            assert!((mn - expected).abs() < 1e-9 * expected, "c_s {c_s}, step {n}: |m| = {mn}, K_ϕ ϕ = {expected}");
        }
        for mn in &m[onset + 1..] {
            assert!((mn - limit).abs() < 1e-12 * limit, "c_s {c_s}: capped |m| = {mn}, ζ|m̄| = {limit}");
        }
    }
}

#[test]
fn meshing_gears_have_no_relative_contact_velocity() {
    let run = |omega_j: f64| {
        let mut m = linear_material("m", 1e7, 2500.0);
        m.tangential_stiffness = shearlab::dem::material::TangentialStiffness::Constant(1e6);
        m.static_friction = 0.5;
        m.dynamic_friction = 0.5;
        let mut st = pair_state(vec![m], 1e-3, 1e-3, -1e-6, Vector3::zeros(), Vector3::zeros(), 1e-7);
        st.particles.motion[0] =
            Motion { velocity: Some(Vector3::zeros()), angular_velocity: Some(Vector3::new(0.0, 0.0, 10.0)), along: None };
        st.particles.motion[1] =
            Motion { velocity: Some(Vector3::zeros()), angular_velocity: Some(Vector3::new(0.0, 0.0, omega_j)), along: None };
        let mut sim = Simulation::new(st, 1).unwrap();
        sim.run_steps(100).unwrap();
        sim.state.pair(0, 1).unwrap().state
    };
    // Counter-rotating like meshing gears (ω_j = −ω_i): v_c = 0, no spring, no force.
    let gears = run(-10.0);
    assert!(gears.touching);
    assert_eq!(gears.tangential_spring, Vector3::zeros());
    assert_eq!(gears.tangential_force, Vector3::zeros());
    // Control: co-rotating surfaces slide past each other at 2 b ω.
    let sliding = run(10.0);
    assert!(sliding.tangential_force.norm() > 0.0);
}
