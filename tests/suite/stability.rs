//! Stability: a time step beyond the critical one is refused at set-up, and a run that is
//! unstable anyway is stopped by the guard with a message naming the step and the particle.
//! Case DT-1: run at 0.95 and 1.05 × Δt_crit, bounded versus exponentially growing energy.

use nalgebra::Vector3;
use shearlab::dem::sim::SimError;
use shearlab::dem::{SimState, Simulation};

use crate::common::*;

#[test]
fn step_above_critical_is_refused() {
    // LIN-1 pair: Δt_c = 2√(m*/k) = 1.53158e-5 s (DT-1).
    let st =
        pair_state(vec![linear_material("glass", 1e8, 2800.0)], 0.01, 0.01, 1e-5, Vector3::zeros(), Vector3::zeros(), 1.05 * 1.53158e-5);
    let err = Simulation::new(st.clone(), 1).err().expect("refused");
    let msg = err.to_string();
    assert!(matches!(err, SimError::TimeStepAboveCritical { .. }), "{msg}");
    assert!(msg.contains("exceeds the critical step 1.53") && msg.contains("normal spring grain–grain"), "{msg}");
    let mut ok = st;
    ok.dt = 0.95 * 1.53158e-5;
    Simulation::new(ok, 1).expect("0.95 Δt_c is accepted");
}

/// The common resting grain, undamped, with the set-up check off: its estimate (m* = m/2)
/// would refuse both runs.
fn resting_grain(dt_factor: f64) -> (SimState, f64) {
    let (mut st, delta_eq) = crate::common::resting_grain(0.0, dt_factor);
    st.allow_above_critical = true;
    (st, delta_eq)
}

#[test]
fn guard_stops_a_run_above_the_limit() {
    let (st, _) = resting_grain(1.05);
    let mut sim = Simulation::new(st, 1).unwrap();
    let err = sim.run_steps(5000).expect_err("the guard must stop the run");
    let msg = err.to_string();
    match err {
        SimError::EnergyGrowth { particle, step, .. } => {
            assert_eq!(particle, 1, "{msg}");
            assert!(step < 500, "the guard took {step} steps: {msg}");
        }
        SimError::NonFinite { particle, .. } => assert_eq!(particle, 1, "{msg}"),
        other => panic!("unexpected error {other}"),
    }
    assert!(msg.contains("step") && msg.contains("particle 1"), "{msg}");
}

#[test]
fn run_below_the_limit_stays_bounded() {
    let (st, delta_eq) = resting_grain(0.95);
    let mut sim = Simulation::new(st, 1).unwrap();
    for _ in 0..20_000 {
        sim.step().expect("stable step stopped by the guard");
        let p = &sim.state.particles;
        let overlap = 2.0 * p.radius[0] - (p.position[1] - p.position[0]).norm();
        // Verlet's oscillation about δ_eq keeps its amplitude (0.5 δ_eq) up to the factor
        // 1/√(1 − (ωΔt/2)²) ≈ 3.2 at 0.95 of the limit: the overlap stays within (−1, 3) δ_eq.
        assert!(overlap > -delta_eq && overlap < 3.0 * delta_eq, "overlap {overlap:e} at step {}", sim.state.step);
    }
}

#[test]
fn nan_in_the_state_is_caught_and_named() {
    let (st, _) = resting_grain(0.5);
    let mut sim = Simulation::new(st, 1).unwrap();
    sim.run_steps(10).unwrap();
    sim.state.particles.velocity[1].y = f64::NAN;
    let err = sim.step().expect_err("NaN must stop the run");
    assert!(matches!(err, SimError::NonFinite { particle: 1, step: 11, .. }), "{err}");
}
