//! Bonds inside the running simulation (MODEL.md §6): a bonded cantilever chain settles to the
//! Timoshenko beam's static deflection, a bond breaks when σ_V reaches σ_y in tension and
//! α_c σ_y in compression, and the break log and broken fractions say so.

use nalgebra::Vector3;
use shearlab::dem::bonds::BondParams;
use shearlab::dem::laws::bond::{BondMaterial, BreakMode};
use shearlab::dem::material::Material;
use shearlab::dem::{Motion, SimState, Simulation};

/// Table 5.1 binder, SI.
fn binder() -> BondMaterial {
    BondMaterial::table_5_1()
}

const R: f64 = 0.2e-3;

fn chain(n: usize, damping_ratio: f64) -> SimState {
    let grain = Material::elastic("quartz", 1500.0, 9.4e10, 0.1);
    let mut st = SimState::new(vec![grain], 1.0, 0.1 * R, 1);
    for k in 0..=n {
        st.particles.push(Vector3::new(2.0 * R * k as f64, 0.0, 0.0), R, 1500.0, 0);
    }
    st.particles.motion[0] = Motion::FIXED;
    let params = BondParams { material: binder(), damping_ratio };
    let made = st.bonds.create_within_gap(&st.particles.clone(), params, 1e-9, 0.0, |_, _| true);
    assert_eq!(made, n, "a straight chain of touching grains has n bonds");
    st
}

fn with_critical_step(st: SimState, fraction: f64) -> Simulation {
    let probe = Simulation::new(SimState { dt: f64::MIN_POSITIVE, ..st.clone() }, 1).unwrap();
    let c = probe.critical_time_step().smallest().unwrap();
    assert!(c.mode.contains("bond"), "the bond modes are the stiffest here: {c:?}");
    Simulation::new(SimState { dt: fraction * c.dt, ..st }, 1).unwrap()
}

#[test]
fn bonded_cantilever_chain_settles_to_timoshenko_deflection() {
    // Four bonds, grain 0 clamped, gravity g along −y on every free grain: point loads
    // P = m g at a_k = 2R k. Timoshenko beam theory, superposed:
    // w_tip = Σ_k P [a_k² (3L − a_k)/(6 E I) + a_k/(α_s G A)], L = 8R.
    let n = 4;
    let mut st = chain(n, 0.3);
    let g = 10.0;
    st.gravity = Vector3::new(0.0, -g, 0.0);
    // Lowest bending mode ω₁ ≈ 3.5 √(EI/(μL⁴)) ≈ 4e4 rad/s: damp it near critically.
    st.background_damping = 4e4;
    let mut sim = with_critical_step(st, 0.5);
    let steps = (2e-3 / sim.state.dt) as u64;
    sim.run_steps(steps).unwrap();
    let m = binder();
    let (a, i) = (std::f64::consts::PI * R * R, 0.25 * std::f64::consts::PI * R.powi(4));
    let p = sim.state.particles.mass[1] * g;
    let l = 2.0 * R * n as f64;
    let expected: f64 = (1..=n)
        .map(|k| {
            let ak = 2.0 * R * k as f64;
            p * (ak * ak * (3.0 * l - ak) / (6.0 * m.youngs_modulus * i) + ak / (m.shear_factor * m.shear_modulus * a))
        })
        .sum();
    let tip = -sim.state.particles.position[n].y;
    // After 2 ms ≈ 80 periods of the damped fundamental the transient is below 1e-6 of the
    // static value; the residual error is the co-rotated beam's O(θ²) non-linearity, θ ~ 1e-8.
    assert!((tip / expected - 1.0).abs() < 1e-4, "tip deflection {tip:e} m vs Timoshenko {expected:e} m");
    // The clamp carries the whole weight: the bond pulls grain 0 down by n P (its total force
    // minus its own weight −m g).
    let weight = p * n as f64;
    let clamp = -(sim.state.particles.force[0].y + sim.state.particles.mass[0] * g);
    assert!((clamp - weight).abs() < 1e-4 * weight, "clamp reaction {clamp:e} N vs weight {weight:e} N");
    assert!(sim.state.bonds.broken.is_empty());
}

/// Pulls (v > 0) or pushes grain 1 of a bonded pair away from the clamped grain 0 and returns
/// the axial strain at the break and the mode.
fn break_pair(v: f64) -> (f64, BreakMode, SimState) {
    let mut st = chain(1, 0.0);
    st.particles.motion[1] = Motion { velocity: Some(Vector3::new(v, 0.0, 0.0)), angular_velocity: Some(Vector3::zeros()), along: None };
    st.particles.velocity[1] = Vector3::new(v, 0.0, 0.0);
    let mut sim = with_critical_step(st, 0.5);
    let l0 = 2.0 * R;
    for _ in 0..1_000_000 {
        sim.step().unwrap();
        if let Some(b) = sim.state.bonds.broken.first() {
            let strain = ((sim.state.particles.position[1] - sim.state.particles.position[0]).norm() - l0) / l0;
            return (strain, b.mode, sim.state);
        }
    }
    panic!("the bond never broke");
}

#[test]
fn bond_breaks_at_sigma_y_in_tension_and_alpha_c_sigma_y_in_compression() {
    // Pure axial load: σ₁₁ = E ε, no shear, so σ_V = |σ₁₁| and the break strain is σ_y/E in
    // tension and α_c σ_y/E in compression. The break is detected in the first step past it:
    // the strain overshoots by at most v Δt/L₀.
    let m = binder();
    for (v, mode, limit) in
        [(0.5, BreakMode::Tension, m.yield_stress), (-0.5, BreakMode::Compression, -m.compression_factor * m.yield_stress)]
    {
        let (strain, got, st) = break_pair(v);
        let expected = limit / m.youngs_modulus;
        let step = v.abs() * st.dt / (2.0 * R);
        assert_eq!(got, mode);
        assert!(
            strain.abs() >= expected.abs() && strain.abs() <= expected.abs() + step,
            "{mode:?}: break at strain {strain:e}, expected {expected:e} (+{step:e})"
        );
        assert!(st.bonds.bonds.is_empty() && st.bonds.broken.len() == 1);
        assert_eq!((st.bonds.broken_fraction(0), st.bonds.broken_fraction(1)), (1.0, 1.0));
        // The stored energy ½ EA ΔL²/L₀ went to fracture.
        let a = std::f64::consts::PI * R * R;
        let stored = 0.5 * m.youngs_modulus * a * (expected * 2.0 * R).powi(2) / (2.0 * R);
        assert!(
            (st.energy.fracture / stored - 1.0).abs() < 2.0 * step / expected.abs() + 1e-9,
            "fracture energy {:e} J vs {stored:e} J",
            st.energy.fracture
        );
    }
}

#[test]
fn a_second_bond_stage_adds_only_new_pairs() {
    // issue #16: the second `Bond` stage binary-searched its bonds while appending to them
    // unsorted, so an existing pair past the first new one could be bonded twice. A random
    // cloud of 400 grains bonded at a small gap, then at a larger one, must hold exactly the
    // bonds one pass at the larger gap makes, each pair once.
    let grain = Material::elastic("quartz", 1500.0, 9.4e10, 0.1);
    let mut rng = shearlab::dem::rng::Rng::new(3);
    let mut st = SimState::new(vec![grain], 1.0, 0.1 * R, 1);
    for _ in 0..400 {
        let x = Vector3::new(rng.range(0.0, 1.0), rng.range(0.0, 1.0), rng.range(0.0, 1.0)) * 3e-3;
        st.particles.push(x, R * rng.range(0.8, 1.2), 1500.0, 0);
    }
    let params = BondParams { material: binder(), damping_ratio: 0.0 };
    let p = st.particles.clone();
    let mut once = st.bonds.clone();
    let all = once.create_within_gap(&p, params, 0.4 * R, 0.0, |_, _| true);
    let first = st.bonds.create_within_gap(&p, params, 0.1 * R, 0.0, |_, _| true);
    let second = st.bonds.create_within_gap(&p, params, 0.4 * R, 1.0, |_, _| true);
    assert!(first > 20 && all > first, "{first} then {all}: the gaps must make different sets");
    assert_eq!(first + second, all, "{first} + {second} bonds against {all} in one pass");
    let pairs: Vec<(u32, u32)> = st.bonds.bonds.iter().map(|b| (b.i, b.j)).collect();
    let mut unique = pairs.clone();
    unique.dedup();
    assert_eq!(pairs.len(), unique.len(), "a pair bonded twice");
    assert!(pairs.windows(2).all(|w| w[0] < w[1]), "bonds sorted by pair");
}
