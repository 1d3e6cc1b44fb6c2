//! Linear spring–dashpot impacts against case LIN-1 (restitution and contact duration).
//!
//! The contact force is clamped at zero (a dashpot never pulls, MODEL.md §3), so the rebound
//! is fixed when f_n returns to 0, before δ does: the case's "force-end" columns apply.
//! Tolerance: e_abs = 1e-4 and t_c relative 1e-3 from the case, for N ≥ 50 steps per contact.
//! Our dashpot sees the end-of-step velocity prediction (second order), so at N ≈ 400 the
//! error is ~(ω₀Δt)² ≈ 6e-5 of the dissipated fraction; with the plain half-step velocity it
//! would be ~ζω₀Δt/2 ≈ 1e-3 and this test would fail.

use nalgebra::Vector3;
use shearlab::dem::material::NormalDamping;
use shearlab::dem::state::DashpotScheme;
use shearlab::dem::{Along, Motion, Simulation};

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

/// Head-on impact of two identical glass spheres (r = 0.01 m, ρ = 2800 kg/m³) at relative
/// speed `v` (m/s) with `Restitution(e)`, stepped at `dt`; the second sphere is fixed (its
/// velocity prescribed to 0) when `fixed`, or `density_ratio` times denser (free) otherwise.
/// Returns the realised e: the rebound speed over the impact speed, of the relative motion.
fn impact_restitution(law: Law, e: f64, v: f64, dt: f64, fixed: bool, density_ratio: f64) -> f64 {
    let partner = if fixed { Partner::Prescribed(FIXED) } else { Partner::Free { density_ratio } };
    impact_against(law, e, v, dt, partner, DashpotScheme::Explicit).0
}

/// The second sphere of [`impact_against`].
#[derive(Debug, Clone, Copy)]
enum Partner {
    /// Free, this many times denser than the first.
    Free { density_ratio: f64 },
    /// Identical, with this motion (fixed, or prescribed along x or z, [`Along`]); both
    /// spheres move with its prescribed velocity besides the impact, which stays head-on
    /// along x.
    Prescribed(Motion),
}

/// The head-on impact of [`impact_restitution`] against `partner` under `scheme`. Returns
/// the realised e, the partner's velocity at the end (m/s) and the energy-balance residual
/// over the impact as a fraction of the relative motion's kinetic energy.
fn impact_against(law: Law, e: f64, v: f64, dt: f64, partner: Partner, scheme: DashpotScheme) -> (f64, Vector3<f64>, f64) {
    let mut m = match law {
        Law::Linear => linear_material("glass", 1e8, 2800.0),
        Law::Hertz => hertz_material("glass", 4.8e10, 0.2, 2800.0),
    };
    m.normal_damping = NormalDamping::Restitution(e);
    let mut heavy = m.clone();
    heavy.name = "heavy".into();
    let density_ratio = match partner {
        Partner::Free { density_ratio } => density_ratio,
        Partner::Prescribed(_) => 1.0,
    };
    heavy.density *= density_ratio;
    // Velocities along x (sphere 1, partner) and a common velocity of both: the partner's
    // prescribed one where it has one, so that the impact is head-on along x at speed v.
    let (v1, v2, common) = match partner {
        Partner::Free { .. } => (0.5 * v, -0.5 * v, Vector3::zeros()),
        Partner::Prescribed(Motion { velocity: Some(vp), .. }) => (v, 0.0, vp),
        Partner::Prescribed(Motion { along: Some(a), .. }) if a.axis == Vector3::x() => (v, 0.0, a.axis * a.speed),
        Partner::Prescribed(Motion { along: Some(a), .. }) => (0.5 * v, -0.5 * v, a.axis * a.speed),
        Partner::Prescribed(m) => panic!("{m:?}: not a partner this impact knows"),
    };
    let mut st =
        pair_state(vec![m, heavy], 0.01, 0.01, v * 10.5 * dt, Vector3::new(v1, 0.0, 0.0) + common, Vector3::new(v2, 0.0, 0.0) + common, dt);
    st.normal_dashpot = scheme;
    st.particles.material[1] = 1;
    let (mass, inertia) = (st.particles.mass[1] * density_ratio, st.particles.inertia[1] * density_ratio);
    (st.particles.mass[1], st.particles.inertia[1]) = (mass, inertia);
    if let Partner::Prescribed(motion) = partner {
        st.particles.motion[1] = motion;
    }
    let mut sim = Simulation::new(st, 1).unwrap();
    record_impact(&mut sim, pair_overlap, pair_force, 200_000);
    let p = &sim.state.particles;
    let relative_kinetic = 0.5 * p.mass[0] * v * v;
    ((p.velocity[0].x - p.velocity[1].x) / -v, p.velocity[1], sim.state.energy.balance_residual() / relative_kinetic)
}

#[derive(Debug, Clone, Copy)]
enum Law {
    Linear,
    Hertz,
}

/// Steps per contact the tolerance below assumes, at the fastest impact.
const STEPS: f64 = 400.0;

/// The step that resolves the impact at relative speed `v_max` (m/s) with [`STEPS`] steps:
/// the undamped contact duration (cases.toml: linear π/ω₀, Hertz 2.868 (m*²/(R* E*² v))^0.2
/// of the glass pair, m* = 5.86431e-3 kg, R* = 5e-3 m, E* = 2.5e10 Pa).
fn step_for(law: Law, v_max: f64) -> f64 {
    let t_c = match law {
        Law::Linear => std::f64::consts::PI / 130585.0,
        Law::Hertz => 2.868 * (0.00586431f64.powi(2) / (5e-3 * 2.5e10f64.powi(2) * v_max)).powf(0.2),
    };
    t_c / STEPS
}

#[test]
fn restitution_target_is_realised_at_every_speed() {
    // Tolerance: case LIN-1's e_abs = 1e-4 for a resolved contact (≥ 50 steps; here ≥ 400 at
    // the fastest impact, more at the slower ones: the Hertz contact lasts ∝ v^(-1/5)). The
    // dashpot acts on the end-of-step velocity (second order); the linear law's force jumps
    // by D_n v at first touch, which costs a first-order impulse error unless the touch falls
    // mid-step, so every impact starts 10.5 steps before touching; Tsuji damping starts at 0.
    let mut worst = 0.0f64;
    for law in [Law::Linear, Law::Hertz] {
        let dt = step_for(law, 20.0);
        for e in [0.1, 0.3, 0.5, 0.7, 0.9] {
            for v in [0.2, 2.0, 20.0] {
                let got = impact_restitution(law, e, v, dt, false, 1.0);
                worst = worst.max((got - e).abs());
                assert!((got - e).abs() < 1e-4, "{law:?} e = {e} at {v} m/s: realised {got}");
            }
        }
    }
    eprintln!("restitution sweep: largest |e − target| = {worst:.2e}");
}

#[test]
fn a_fixed_partner_is_infinitely_heavy() {
    // Against a fixed identical sphere m* = m_i: the rebound is the target's, as against a
    // free sphere 10⁶ times denser (m* = m_i (1 − 10⁻⁶)). With the finite m* of the fixed
    // sphere the damping was √2 too small (Restitution(0.8) realised 0.859).
    for law in [Law::Linear, Law::Hertz] {
        let dt = step_for(law, 2.0);
        let fixed = impact_restitution(law, 0.8, 2.0, dt, true, 1.0);
        let dense = impact_restitution(law, 0.8, 2.0, dt, false, 1e6);
        assert!((fixed - 0.8).abs() < 1e-4, "{law:?}: against a fixed sphere e = {fixed}");
        // Same tolerance, plus the 1e-6 of m* the dense partner still yields.
        assert!((dense - 0.8).abs() < 1e-4 + 1e-6, "{law:?}: against a dense free sphere e = {dense}");
    }
}

#[test]
fn a_partner_prescribed_along_one_axis_is_heavy_along_it_and_free_across_it() {
    // A sphere whose velocity is prescribed along one axis only (a membrane node sliding on a
    // platen, `ends: Sliding`). Hit along its axis it is a fixed partner: m* = m_i, the target
    // e (1e-4, as above), its speed along the axis kept exactly. Hit across it, it is a free
    // identical sphere: m* = m/2, the free pair's rebound and momentum exchange (to 1e-9: the
    // two paths differ only in how m* is rounded), while it keeps its speed along the axis
    // (0.3 m/s here, not 0, so a drive that lost it would show). Both dashpot schemes; the
    // implicit stage takes the axial share of its impulses into the drive.
    for scheme in [DashpotScheme::Explicit, DashpotScheme::Implicit] {
        for law in [Law::Linear, Law::Hertz] {
            let dt = step_for(law, 2.0);
            let along = |axis: Vector3<f64>| Partner::Prescribed(Motion { along: Some(Along { axis, speed: 0.3 }), ..Motion::default() });
            let (fixed, _, r_fixed) = impact_against(law, 0.8, 2.0, dt, Partner::Prescribed(FIXED), scheme);
            let (free, v_free, r_free) = impact_against(law, 0.8, 2.0, dt, Partner::Free { density_ratio: 1.0 }, scheme);
            let (heavy, v_heavy, r_heavy) = impact_against(law, 0.8, 2.0, dt, along(Vector3::x()), scheme);
            let (sliding, v_sliding, r_sliding) = impact_against(law, 0.8, 2.0, dt, along(Vector3::z()), scheme);
            // The drive's work along the axis is booked: the energy-balance residual is the
            // equivalent partner's (themselves ~3e-6 of the impact energy, the step's O(Δt²)
            // error) to 1e-9 of the impact energy; a drive power left out or counted whole would
            // leave the heavy partner's 0.3 m/s × its impulse, ~0.3 of it.
            assert!((r_heavy - r_fixed).abs() < 1e-9, "{scheme:?} {law:?}: residual {r_heavy:e}, fixed partner {r_fixed:e}");
            assert!((r_sliding - r_free).abs() < 1e-9, "{scheme:?} {law:?}: residual {r_sliding:e}, free partner {r_free:e}");
            let tag = format!("{scheme:?} {law:?}");
            if scheme == DashpotScheme::Explicit {
                assert!((fixed - 0.8).abs() < 1e-4 && (free - 0.8).abs() < 1e-4, "{tag}: fixed {fixed}, free {free}");
            }
            assert!((heavy - fixed).abs() < 1e-9, "{tag}: held along the normal e = {heavy}, fixed partner {fixed}");
            assert_eq!(v_heavy.x, 0.3, "{tag}: the speed along the axis is prescribed");
            assert!((sliding - free).abs() < 1e-9, "{tag}: free across the normal e = {sliding}, free partner {free}");
            assert!(
                (v_sliding.x - v_free.x).abs() < 1e-9 * 2.0,
                "{tag}: partner's x velocity {} against the free one's {}",
                v_sliding.x,
                v_free.x
            );
            assert_eq!(v_sliding.z, 0.3, "{tag}: the speed along the axis is prescribed");
        }
    }
}
