//! Linear spring–dashpot impacts against case LIN-1 (restitution and contact duration).
//!
//! The contact force is clamped at zero (a dashpot never pulls, MODEL.md §3), so the rebound
//! is fixed when f_n returns to 0, before δ does: the case's "force-end" columns apply.
//! Tolerance: e_abs = 1e-4 and t_c relative 1e-3 from the case, for N ≥ 50 steps per contact.
//! Our dashpot sees the end-of-step velocity prediction (second order), so at N ≈ 400 the
//! error is ~(ω₀Δt)² ≈ 6e-5 of the dissipated fraction; with the plain half-step velocity it
//! would be ~ζω₀Δt/2 ≈ 1e-3 and this test would fail.

use nalgebra::Vector3;
use shearlab::dem::Simulation;
use shearlab::dem::material::NormalDamping;

use crate::common::*;

/// The constant dashpot makes the force jump by D_n v at first touch. Velocity Verlet
/// applies each force sample over a whole step centred on it, so a jump at phase θ of a step
/// costs an impulse error ∝ (θ − ½) D_n v Δt: first order in Δt, ≈ 2ζω₀Δt(θ − ½) of the
/// rebound (6e-4 at N = 400 in a quick sweep). With the first touch at mid-step (θ = ½) that term
/// vanishes and the error left is second order, which is what the case's tolerance assumes.
/// Returns the initial gap (m) that closes at 20 m/s exactly 10.5 steps after the start.
fn mid_step_gap(dt: f64) -> f64 {
    20.0 * 10.5 * dt
}

/// LIN-1: glass pair of CO-T1 (r = 0.01 m, ρ = 2800 kg/m³, m* = 5.86431e-3 kg) with
/// K_n^lin = 1e8 N/m, relative speed 20 m/s.
fn lin1(zeta: f64) -> (f64, f64) {
    lin1_n(zeta, 400.0)
}

fn lin1_n(zeta: f64, steps: f64) -> (f64, f64) {
    let mut m = linear_material("glass", 1e8, 2800.0);
    let m_star: f64 = 0.00586431;
    m.normal_damping = NormalDamping::Coefficient(2.0 * zeta * (m_star * 1e8).sqrt());
    let omega0 = 130585.0;
    let dt = std::f64::consts::PI / omega0 / steps;
    let st = pair_state(vec![m], 0.01, 0.01, mid_step_gap(dt), Vector3::new(10.0, 0.0, 0.0), Vector3::new(-10.0, 0.0, 0.0), dt);
    let mut sim = Simulation::new(st, 1).unwrap();
    // The force-end moment: f_n drops to 0 while δ > 0.
    let mut touched = false;
    let (mut t0, mut t_end) = (None, None);
    for _ in 0..(50.0 * steps) as usize {
        let prev = (sim.state.time, pair_overlap(&sim));
        sim.step().unwrap();
        let d = pair_overlap(&sim);
        if t0.is_none() && d > 0.0 {
            t0 = Some(prev.0 + sim.state.dt * (-prev.1) / (d - prev.1));
        }
        let f = pair_force(&sim);
        touched |= f > 0.0;
        if touched && t_end.is_none() && f == 0.0 {
            t_end = Some(sim.state.time);
        }
        if d < -1e-4 {
            break;
        }
    }
    let v = sim.state.particles.velocity[1].x - sim.state.particles.velocity[0].x;
    let duration = t_end.unwrap() - t0.unwrap();
    (v / 20.0, duration * omega0)
}

#[test]
fn lin1_force_end_restitution() {
    // (ζ, e force-end, t_c ω₀ force-end) from the case table.
    for (zeta, e, tcw) in [(0.05, 0.85876, 3.04536), (0.2, 0.57174, 2.79535), (0.5, 0.29844, 2.4184)] {
        let (e_sim, tcw_sim) = lin1(zeta);
        assert!((e_sim - e).abs() < 1e-4, "ζ = {zeta}: e = {e_sim}, expected {e}");
        // The force-end instant is found to within one step (π/400 in ω₀t): 1e-3 of t_c ω₀
        // plus that step.
        assert!((tcw_sim - tcw).abs() < 1e-3 * tcw + std::f64::consts::PI / 400.0, "ζ = {zeta}: t_c ω₀ = {tcw_sim}, expected {tcw}");
    }
}

#[test]
fn lin1_undamped_is_elastic() {
    let (e, tcw) = lin1(0.0);
    assert!((e - 1.0).abs() < 1e-4, "e = {e}");
    assert!((tcw - std::f64::consts::PI).abs() < 1e-3 * std::f64::consts::PI + std::f64::consts::PI / 400.0);
}

#[test]
fn restitution_target_maps_to_damping() {
    // A scene may state e instead of D_n: with the overlap-end mapping the clamped contact
    // rebounds at the force-end value of the same ζ (ζ = 0.2 ↔ e_overlap = 0.52662 → 0.57174).
    let mut m = linear_material("glass", 1e8, 2800.0);
    m.normal_damping = NormalDamping::Restitution(0.52662);
    let dt = std::f64::consts::PI / 130585.0 / 400.0;
    let st = pair_state(vec![m], 0.01, 0.01, mid_step_gap(dt), Vector3::new(10.0, 0.0, 0.0), Vector3::new(-10.0, 0.0, 0.0), dt);
    let mut sim = Simulation::new(st, 1).unwrap();
    sim.run_steps(2000).unwrap();
    let v = sim.state.particles.velocity[1].x - sim.state.particles.velocity[0].x;
    assert!((v / 20.0 - 0.57174).abs() < 1e-4, "e = {}", v / 20.0);
}
