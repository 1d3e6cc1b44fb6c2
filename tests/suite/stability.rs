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

#[test]
fn energy_guard_checks_each_interval_not_the_whole_run() {
    // issue #16: the guard compared the residual with 20 × all energy ever supplied, so a run
    // that had dissipated much early on could later create energy unchecked. Book a past
    // dissipation of 1e6 × the grain's energy (the residual does not change), then let the
    // integration "create" 2 × ENERGY_GROWTH_FACTOR × the energy the window holds: far below
    // 20 × the cumulative supply, far above any window tolerance.
    let (st, _) = crate::common::resting_grain(0.0, 0.5);
    let mut sim = Simulation::new(st, 1).unwrap();
    sim.set_guard_window(100);
    sim.run_steps(100).unwrap();
    let e = sim.state.energy.mechanical();
    let past = 1e6 * e;
    sim.state.energy.initial += past;
    sim.state.energy.damping += past;
    // The window restarts at step 100 with the ledger above; the next step adds the energy.
    sim.run_steps(1).unwrap();
    let injected = 2.0 * shearlab::dem::sim::ENERGY_GROWTH_FACTOR * e;
    let p = &mut sim.state.particles;
    let v = (2.0 * injected / p.mass[1]).sqrt();
    p.velocity[1].x += v;
    let err = sim.run_steps(10).expect_err("energy created within one interval must stop the run");
    match &err {
        SimError::EnergyGrowth { energy, window_start, factor, .. } => {
            assert_eq!(*window_start, 100, "{err}");
            // The injected energy, give or take what one step of the oscillation adds (its
            // energy is e ≪ injected).
            assert!((energy - injected).abs() < 2.0 * e, "{energy:e} J created, {injected:e} J injected: {err}");
            assert!(*factor < shearlab::dem::sim::ENERGY_GROWTH_FACTOR, "{err}");
        }
        other => panic!("unexpected error {other}"),
    }
    assert!(injected < 1e-3 * past, "the cumulative test would have let it pass");
}

#[test]
fn energy_tolerance_follows_the_step_fraction() {
    use shearlab::dem::sim::{ENERGY_GROWTH_FACTOR, ENERGY_TOLERANCE_FLOOR, energy_tolerance};
    // 5c²/(1 − c²) + 2c: c = 0.5 → 5/3 + 1; c = 0.1 → 0.0505 + 0.2; clamped at both ends.
    assert!((energy_tolerance(Some(0.5)) - (5.0 / 3.0 + 1.0)).abs() < 1e-12);
    assert!((energy_tolerance(Some(0.1)) - (0.05 / 0.99 + 0.2)).abs() < 1e-12);
    assert_eq!(energy_tolerance(Some(0.0001)), ENERGY_TOLERANCE_FLOOR);
    assert_eq!(energy_tolerance(Some(0.99)), ENERGY_GROWTH_FACTOR);
    assert_eq!(energy_tolerance(Some(1.5)), ENERGY_GROWTH_FACTOR);
    assert_eq!(energy_tolerance(None), ENERGY_TOLERANCE_FLOOR);
}

#[test]
fn a_nan_wall_velocity_is_caught_before_the_neighbour_grid() {
    // issue #16: a NaN wall velocity ran to `completed` with NaN rows.
    let (mut st, _) = resting_grain(0.5);
    st.walls.push(shearlab::dem::Wall {
        name: "floor".into(),
        shape: shearlab::dem::WallShape::HalfSpace { normal: nalgebra::Vector3::z() },
        position: nalgebra::Vector3::new(0.0, 0.0, -0.5),
        velocity: nalgebra::Vector3::zeros(),
        material: 0,
        force: nalgebra::Vector3::zeros(),
        displacement: nalgebra::Vector3::zeros(),
    });
    let mut sim = Simulation::new(st.clone(), 1).unwrap();
    sim.run_steps(3).unwrap();
    sim.state.walls[0].velocity.z = f64::NAN;
    let err = sim.step().expect_err("a NaN wall velocity must stop the run");
    assert!(matches!(&err, SimError::NonFiniteWall { wall, step: 4, quantity: "position", .. } if wall == "floor"), "{err}");
    // And a state that starts with one is refused.
    st.walls[0].velocity.x = f64::NAN;
    let err = Simulation::new(st, 1).err().expect("refused").to_string();
    assert!(err.contains("wall 'floor': non-finite position or velocity"), "{err}");
}

#[test]
fn a_grain_leaving_the_domain_stops_the_run() {
    let (st, _) = resting_grain(0.5);
    let (lo, hi) = Simulation::new(st, 1).unwrap().domain();
    // The box of the two grains is 2 × 2 × 4 radii; padded by 100 × its largest edge (400 r)
    // on every side.
    let r = 0.01;
    // (δ_eq = 1.2e-7 m shortens the edge, by 100 δ_eq in the padding: within 1e-4 m.)
    assert!((hi.x - lo.x - 802.0 * r).abs() < 1e-4 && (hi.z - lo.z - 804.0 * r).abs() < 1e-4, "{lo:?} {hi:?}");
    // Shot off at the start (its energy is the run's own): 1.08 m a step, out after four.
    let (mut st, _) = resting_grain(0.5);
    st.particles.velocity[1].x = 1e5;
    let mut sim = Simulation::new(st, 1).unwrap();
    let err = sim.run_steps(1000).expect_err("a grain at 100 km/s leaves");
    match &err {
        SimError::LeftDomain { particle, speed, position, .. } => {
            assert_eq!(*particle, 1, "{err}");
            assert!(*speed > 9e4 && position[0] > hi.x, "{err}");
        }
        other => panic!("unexpected error {other}"),
    }
    assert!(err.to_string().contains("time step too large"), "{err}");
}

#[test]
fn an_overlap_beyond_the_bound_stops_the_run() {
    // issue #16: two grains starting at 90 % overlap ran to completion and left at 1.9 km/s.
    let (mut st, _) = resting_grain(0.5);
    st.particles.position[1].z = 0.1 * 0.01;
    // A step small enough that the first push leaves the overlap where it started.
    st.dt *= 1e-3;
    let mut sim = Simulation::new(st, 1).unwrap();
    let err = sim.step().expect_err("90 % overlap must stop the run");
    match &err {
        SimError::Overlap { particle: 0, partner, fraction, step: 1, .. } => {
            assert_eq!(partner, "particle 1", "{err}");
            assert!((fraction - 1.9).abs() < 0.01 && *fraction > shearlab::dem::sim::MAX_OVERLAP_FRACTION, "δ/r {fraction}: {err}");
        }
        other => panic!("unexpected error {other}"),
    }
}

/// ω_max² of the contact network: the largest eigenvalue of M^(-1/2) K M^(-1/2) for the
/// tangent stiffness K of every touching contact (normal, tangential with the rotation
/// coupling through the lever arms, rolling), by power iteration on the matrix-free product,
/// written here apart from the core's Lanczos operator (`dem::modes`) as its reference. The
/// operator is the Hessian of ½ Σ [k_n (s·n)² + k_t |s_t|² + K_ϕ |θ_t|²] with the slip
/// s = u_i − u_j + (b_i θ_i + b_j θ_j) × n: symmetric, positive semi-definite.
fn fastest_mode_squared(sim: &Simulation, iterations: usize) -> (f64, f64) {
    use shearlab::dem::material::{PairNormal, PairTangential};
    let st = &sim.state;
    let p = &st.particles;
    let n = p.len();
    let table = sim.pair_table();
    // (i, partner j or a wall, normal, k_n, k_t, K_ϕ, lever arms b_i, b_j)
    let mut contacts: Vec<(usize, Option<usize>, Vector3<f64>, f64, f64, f64, f64, f64)> = vec![];
    let mut push = |i: usize,
                    j: Option<usize>,
                    nrm: Vector3<f64>,
                    delta: f64,
                    r_star: f64,
                    pp: &shearlab::dem::material::PairParams,
                    arms: (f64, f64)| {
        let k_n = match pp.normal {
            PairNormal::Hertz { e_star, .. } => 2.0 * e_star * (r_star * delta).sqrt(),
            PairNormal::Linear { k, .. } => k,
        };
        let k_t = match pp.tangential {
            PairTangential::Constant(k) => k,
            PairTangential::Mindlin { g_star } => 8.0 * g_star * (r_star * delta).sqrt(),
        };
        let k_phi = pp.rolling_stiffness * (pp.rolling_shape * 2.0 * r_star).powi(2) / 4.0;
        contacts.push((i, j, nrm, k_n, k_t, k_phi, arms.0, arms.1));
    };
    for c in st.pairs.iter().filter(|c| c.state.touching) {
        let (i, j) = (c.i as usize, c.j as usize);
        let d = p.position[j] - p.position[i];
        let delta = p.radius[i] + p.radius[j] - d.norm();
        if delta > 0.0 {
            let r_star = p.radius[i] * p.radius[j] / (p.radius[i] + p.radius[j]);
            let arm = |r: f64| st.lever_arm.velocity_branch(r, delta);
            push(i, Some(j), d.normalize(), delta, r_star, table.get(p.material[i], p.material[j]), (arm(p.radius[i]), arm(p.radius[j])));
        }
    }
    for c in st.wall_contacts.iter().filter(|c| c.state.touching) {
        let (g, w) = (c.grain as usize, c.wall as usize);
        let delta = sim.wall_overlap(g, w);
        if delta > 0.0 {
            let r_star = st.wall_radius.r_star(p.radius[g]);
            // The normal from the grain to the wall: the wall's inward normal reversed.
            let shearlab::dem::WallShape::HalfSpace { normal } = st.walls[w].shape else { panic!("the packing's walls are planes") };
            let nrm = -normal.normalize();
            let arm = st.lever_arm.wall_branch(p.radius[g], delta);
            push(g, None, nrm, delta, r_star, table.get(p.material[g], st.walls[w].material), (arm, 0.0));
        }
    }
    let free_u: Vec<bool> = (0..n).map(|i| p.motion[i].velocity.is_none()).collect();
    let free_w: Vec<bool> = (0..n).map(|i| p.motion[i].angular_velocity.is_none()).collect();
    let (sm, st_): (Vec<f64>, Vec<f64>) = (p.mass.iter().map(|m| m.sqrt()).collect(), p.inertia.iter().map(|t| t.sqrt()).collect());
    let apply = |y: &[Vector3<f64>]| -> Vec<Vector3<f64>> {
        // y = [translations (n) | rotations (n)], mass-weighted: x = M^(-1/2) y.
        let u = |i: usize| if free_u[i] { y[i] / sm[i] } else { Vector3::zeros() };
        let t = |i: usize| if free_w[i] { y[n + i] / st_[i] } else { Vector3::zeros() };
        let mut f = vec![Vector3::zeros(); 2 * n];
        for &(i, j, nrm, k_n, k_t, k_phi, ri, rj) in &contacts {
            let (uj, tj) = j.map_or((Vector3::zeros(), Vector3::zeros()), |j| (u(j), t(j)));
            let s = u(i) - uj + (t(i) * ri + tj * rj).cross(&nrm);
            let sn = s.dot(&nrm);
            let force = nrm * (k_n * sn) + (s - nrm * sn) * k_t;
            let ft = (s - nrm * sn) * k_t;
            let rel = t(i) - tj;
            let m_roll = (rel - nrm * rel.dot(&nrm)) * k_phi;
            f[i] += force;
            f[n + i] += nrm.cross(&ft) * ri + m_roll;
            if let Some(j) = j {
                f[j] -= force;
                f[n + j] += nrm.cross(&ft) * rj - m_roll;
            }
        }
        (0..2 * n)
            .map(|a| {
                let (free, w) = if a < n { (free_u[a], sm[a]) } else { (free_w[a - n], st_[a - n]) };
                if free { f[a] / w } else { Vector3::zeros() }
            })
            .collect()
    };
    // A deterministic start with a component along every mode.
    let mut y: Vec<Vector3<f64>> =
        (0..2 * n).map(|a| Vector3::new(1.0 + (a % 7) as f64, 1.0 + (a % 5) as f64, 1.0 + (a % 3) as f64)).collect();
    let norm = |v: &[Vector3<f64>]| v.iter().map(|x| x.norm_squared()).sum::<f64>().sqrt();
    let (mut lambda, mut previous) = (0.0, 0.0);
    for k in 0..iterations {
        let s = norm(&y);
        y.iter_mut().for_each(|v| *v /= s);
        let ay = apply(&y);
        // The Rayleigh quotient of the unit vector: a lower bound of λ_max, rising to it.
        let q: f64 = y.iter().zip(&ay).map(|(a, b)| a.dot(b)).sum();
        if k == iterations - 100 {
            previous = q;
        }
        lambda = q;
        y = ay;
    }
    (lambda, (lambda - previous) / lambda)
}

/// `scenes/dense_box.ron` (1 000 grains pre-stressed in a walled box) after `steps` steps.
fn dense_box_stepped(steps: usize) -> Simulation {
    let scene = shearlab::io::scene::Scene::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/dense_box.ron")).unwrap();
    let mut sim = scene.build(1).unwrap();
    for _ in 0..steps {
        sim.step().unwrap();
    }
    sim
}

#[test]
fn the_network_limit_bounds_the_packing_s_fastest_mode() {
    // dense_box: 1 000 grains pre-stressed in a walled box, Hertz–Mindlin with Tsuji damping.
    // The running estimate (block Gershgorin over every touching contact) must lie below the
    // true undamped limit 2/ω_max of the network as it is, and not far below it: Gershgorin's
    // row sum exceeds λ_max by at most the off-diagonal share of the row times the anisotropy
    // of the diagonal block (λ_max ≥ the largest diagonal block's eigenvalue). For spheres the
    // off-diagonal blocks of a row sum to at most 4.16 × its diagonal ones (the tangential
    // rotation coupling: (1.58 + 1 + 1.58)/1) and z contacts spread over directions give a
    // diagonal block of at least 1/3 of the sum of their norms, so ω_bound² ≤ 3 · 5.16 · ω_max²
    // and the estimate is at least 2/√15.5 ≈ 0.25 of the true limit.
    let sim = dense_box_stepped(200);
    let (touching, walls) = sim.state.contact_count();
    assert!(touching > 2000 && walls > 50, "a dense network: {touching} pairs, {walls} wall contacts");
    // Undamped, as the eigenvalue problem: the dashpot term is checked separately below.
    let undamped = {
        let mut st = sim.state.clone();
        st.normal_dashpot = shearlab::dem::state::DashpotScheme::Implicit;
        let table = sim.pair_table();
        shearlab::dem::timestep::network_limit(&st, table, |g, w| sim.wall_overlap(g, w)).expect("contacts touch")
    };
    let (lambda, change) = fastest_mode_squared(&sim, 3000);
    assert!(change.abs() < 1e-4, "power iteration converged: relative change {change:e} over the last 100 iterations");
    let exact = 2.0 / lambda.sqrt();
    let ratio = undamped.dt / exact;
    eprintln!("network limit {:.4e} s, power iteration {exact:.4e} s: ratio {ratio:.3} ({})", undamped.dt, undamped.mode);
    assert!(ratio <= 1.0 && ratio >= 0.25, "estimate / true limit = {ratio}");
    // With the explicit Tsuji dashpots the limit is lower still, and the scene's step below it.
    let damped = sim.network_limit().unwrap();
    assert!(damped.dt < undamped.dt && sim.state.dt < damped.dt, "{} {} {}", damped.dt, undamped.dt, sim.state.dt);
}

#[test]
fn the_fastest_mode_estimate_lies_just_above_the_packing_s_fastest_mode() {
    // dense_box again (1 000 grains, z ≈ 6 with the walls): the core's Lanczos estimate of
    // ω_max² (`AutoModes`' estimate: 32 steps, plus the residual bound) against 3 000 steps of
    // power iteration on this file's own operator. On the safe side: not below the converged
    // value (which is itself a lower bound, converged to 1e-4); sharp: within 2 % above it (the
    // residual bound of 32 steps), where Gershgorin's bound lies 2–4 × above it.
    let sim = dense_box_stepped(200);
    use shearlab::dem::modes::{LANCZOS_STEPS, NetworkOperator, Operator};
    let op = NetworkOperator::new(&sim.state, sim.pair_table(), Operator::Stiffness, |g, w| sim.wall_hit(g, w));
    let lanczos = op.largest_eigenvalue(LANCZOS_STEPS).expect("contacts touch");
    let (power, change) = fastest_mode_squared(&sim, 3000);
    assert!(change.abs() < 1e-4, "power iteration converged: relative change {change:e}");
    eprintln!("ω_max²: Lanczos {lanczos:.6e}, power iteration {power:.6e} 1/s²: {:.5}", lanczos / power);
    assert!(lanczos >= power * (1.0 - 1e-4) && lanczos <= 1.02 * power, "Lanczos {lanczos:e} against {power:e}");
    // The step limits: the bound below the sharp estimate, which lies below the true one.
    let mut undamped = sim.state.clone();
    undamped.normal_dashpot = shearlab::dem::state::DashpotScheme::Implicit;
    let table = sim.pair_table();
    let bound = shearlab::dem::timestep::network_limit(&undamped, table, |g, w| sim.wall_overlap(g, w)).unwrap();
    let modes = shearlab::dem::timestep::modes_limit(&undamped, table, |g, w| sim.wall_hit(g, w)).unwrap();
    let exact = 2.0 / power.sqrt();
    eprintln!("limits: bound {:.4e} s, modes {:.4e} s ({}), true {exact:.4e} s", bound.dt, modes.dt, modes.mode);
    assert!(bound.dt < modes.dt && modes.dt <= exact * (1.0 + 1e-4), "{} < {} ≤ {exact}", bound.dt, modes.dt);
    assert!(modes.mode.contains("Lanczos"), "{}", modes.mode);
}

#[test]
fn the_network_limit_of_one_linear_pair_is_the_pair_s_exact_limit() {
    // LIN-1: k = 1e8 N/m, two 1 cm glass grains, frictionless and undamped: Gershgorin is
    // exact for one spring, 2/√(k/m*) = 1.53158e-5 s (DT-1).
    let mut mat = linear_material("glass", 1e8, 2800.0);
    mat.normal_damping = shearlab::dem::material::NormalDamping::Coefficient(0.0);
    let st = pair_state(vec![mat], 0.01, 0.01, -1e-6, Vector3::zeros(), Vector3::zeros(), 1e-6);
    let mut sim = Simulation::new(st, 1).unwrap();
    sim.step().unwrap();
    let limit = sim.network_limit().expect("the pair touches");
    assert!((limit.dt - 1.53158e-5).abs() < 1e-5 * 1.53158e-5, "{} ({})", limit.dt, limit.mode);
}

/// Grains of the dense confined packing (e) in the tests: z = 5.9 contacts per grain (walls
/// included), measured and asserted below.
const LIMIT_GRAINS: usize = 200;

#[test]
fn each_scheme_stays_bounded_at_its_documented_limit_and_the_guard_stops_it_beyond() {
    // issue #14 item 2: MODEL.md §8's oscillators, each scheme. The documented limit is the
    // contact network's estimate (the running bound `Auto` and the step check use), times
    // `documented_limit` (below 1 only for a contact that opens and closes under the Hertz law).
    use shearlab::lab::limits::{HORIZON_STEPS, LimitCase, LimitScheme, find_limit, run_at};
    let mut rows = vec![];
    for case in LimitCase::ALL {
        for &scheme in case.schemes() {
            let row = find_limit(case, scheme, LIMIT_GRAINS, HORIZON_STEPS).unwrap();
            let (what, e) = (format!("{} {}", case.label(), scheme.label()), &row.estimates);
            eprintln!(
                "{what}: fails at {:.3} × {:e} s ({}), {:.3} × undamped, {:.3} × set-up; z = {:.2}",
                row.failing_ratio,
                e.limit,
                e.mode,
                row.failing_over_undamped(),
                row.failing_over_setup(),
                e.contacts_per_grain
            );
            // Bounded at the documented limit: the whole horizon, the residual within the
            // guard's own tolerance at that step fraction (it never stopped the run).
            let documented = case.documented_limit();
            let st = case.state(scheme, LIMIT_GRAINS);
            let at = run_at(&st, documented * e.limit, documented, HORIZON_STEPS).unwrap();
            assert!(at.failure.is_none(), "{what} at its documented limit {documented}: {:?}", at.failure);
            // The same under the sharp estimate (`AutoModes`): bounded at its documented
            // fraction, and failing within 10 % above the estimate, except where the damped
            // oscillator's formula itself is loose (the explicit over-damped pair fails at 1.8 ×
            // it, as at 1.8 × the bound, which is exact there but for the formula).
            let documented_modes = case.documented_modes_limit();
            let at = run_at(&st, documented_modes * e.modes, documented_modes, HORIZON_STEPS).unwrap();
            assert!(at.failure.is_none(), "{what} at {documented_modes} × its fastest-mode limit: {:?}", at.failure);
            let over_modes = row.failing_over_modes();
            assert!(over_modes > documented_modes, "{what}: fails at {over_modes} × its fastest-mode limit");
            if !(case == LimitCase::OverDampedPair && scheme == LimitScheme::ExplicitDamping) {
                assert!(over_modes < 1.1, "{what}: the fastest-mode estimate is not sharp: fails at {over_modes} × it");
            }
            assert!(
                row.stable_ratio >= documented,
                "{what}: the bracket's last bounded ratio {} lies below {documented}",
                row.stable_ratio
            );
            // Beyond it the guard stops the run, with the step, the grain, the quantity and Δt
            // over the running critical step in its message.
            assert!(row.failing_ratio.is_finite(), "{what}: nothing failed up to {}×", shearlab::lab::limits::RATIO_GRID.last().unwrap());
            let msg = row.failure.clone().unwrap();
            let t = row.trials.iter().find(|t| t.ratio == row.failing_ratio).unwrap();
            assert!(t.reported_ratio.is_finite() && t.reported_ratio > 0.0, "{what}: no Δt ratio in {msg}");
            let ratio = format!("{:.3} × the running critical step (", t.reported_ratio);
            assert!(
                msg.contains("at step ") && msg.contains("particle ") && msg.contains(&ratio),
                "{what}: {msg} lacks its step, particle or {ratio}"
            );
            rows.push(row);
        }
    }
    let find = |c: LimitCase, s: LimitScheme| rows.iter().find(|r| r.case == c && r.scheme == s).unwrap();
    // (b): the explicit damped step fails below the undamped springs' limit, near its damped
    // limit √(1+ζ²) − ζ = 0.122 of it at ζ = 4.07 (the bound is exact for one linear pair up
    // to the tangential terms, so within a factor 2); the implicit one runs to the springs'.
    let explicit = find(LimitCase::OverDampedPair, LimitScheme::ExplicitDamping);
    let implicit = find(LimitCase::OverDampedPair, LimitScheme::ImplicitDamping);
    let zeta: f64 = 100.0 / (2.0 * (0.5 * 1.5e6 * 4.0 / 3.0 * std::f64::consts::PI * 0.08e-3f64.powi(3) * 9.4e7).sqrt());
    let damped = (1.0 + zeta * zeta).sqrt() - zeta;
    assert!(
        explicit.failing_over_undamped() > damped && explicit.failing_over_undamped() < 2.0 * damped,
        "explicit ζ = {zeta}: {}",
        explicit.failing_over_undamped()
    );
    assert!(implicit.failing_over_undamped() >= 1.0, "implicit: {}", implicit.failing_over_undamped());
    // (c): the set-up's one-bond mode is no bound for a grain with two bonds (ω² up to twice
    // one bond's); the network sums them per grain, and a chain's bound is then near tight.
    let chain = find(LimitCase::BondedChain, LimitScheme::Undamped);
    assert!(chain.failing_ratio < 1.2, "the chain's bound is loose: fails at {}", chain.failing_ratio);
    // (e): the packing is the z ≈ 6 case it claims to be.
    let packing = find(LimitCase::DensePacking, LimitScheme::Undamped);
    assert!((packing.estimates.contacts_per_grain - 6.0).abs() < 0.5, "z = {}", packing.estimates.contacts_per_grain);
}

#[test]
fn a_bond_to_a_prescribed_grain_keeps_the_network_limit_finite_and_below_the_one_bond_mode() {
    // A chain bonded to a held grain (a loading layer, a clamped row), with bond dampers: the
    // held grain is infinitely heavy in the bound. Its m* once came out ∞/∞ = NaN, the NaN
    // limit won the grain loop, and the running check fell back on the set-up's one-bond
    // mode (uniaxial_compression_small: running minimum = the set-up bond limit exactly).
    use shearlab::dem::particles::Motion;
    use shearlab::lab::limits::{LimitCase, LimitScheme};
    let mut st = LimitCase::BondedChain.state(LimitScheme::ExplicitDamping, 0);
    st.particles.motion[0] = Motion::FIXED;
    let mut sim = Simulation::new(st, 1).unwrap();
    sim.run_steps(1).unwrap();
    let network = sim.network_limit().expect("bonds give a limit");
    let bond = sim.critical_time_step().springs.into_iter().find(|l| l.mode.contains("bond")).expect("a bond mode");
    eprintln!("network {:e} s ({}); one-bond set-up {:e} s", network.dt, network.mode, bond.dt);
    assert!(network.dt.is_finite() && network.dt > 0.0, "{network:?}");
    // Two bonds on each inner grain: the per-grain sum is stricter than one bond's mode.
    assert!(network.dt < bond.dt, "network {:e} s not below the one-bond {:e} s", network.dt, bond.dt);
}
