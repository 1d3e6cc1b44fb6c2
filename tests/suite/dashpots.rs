//! Implicit normal dashpots (MODEL.md §8, `DashpotScheme::Implicit`): where the explicit
//! damped step fails, the implicit one does not, and where both run they agree with LIN-1.

use nalgebra::Vector3;
use shearlab::dem::SimError;
use shearlab::dem::material::NormalDamping;
use shearlab::dem::state::DashpotScheme;
use shearlab::dem::{SimState, Simulation};

use crate::common::*;

/// LIN-1 pair (glass, r = 0.01 m, K_n^lin = 1e8 N/m, m* = 5.86431e-3 kg, ω₀ = 130 585 1/s),
/// 20 m/s head-on, damping ratio ζ, `steps` steps per undamped half period π/ω₀.
fn lin1_state(zeta: f64, steps: f64, scheme: DashpotScheme) -> SimState {
    let mut m = linear_material("glass", 1e8, 2800.0);
    m.normal_damping = NormalDamping::Coefficient(2.0 * zeta * (0.00586431f64 * 1e8).sqrt());
    let dt = std::f64::consts::PI / 130585.0 / steps;
    // First touch at mid-step, as in `restitution` (removes the first-order phase error of the
    // force jump D_n v at first touch from the comparison).
    let mut st = pair_state(vec![m], 0.01, 0.01, 20.0 * 10.5 * dt, Vector3::new(10.0, 0.0, 0.0), Vector3::new(-10.0, 0.0, 0.0), dt);
    st.normal_dashpot = scheme;
    st
}

/// Restitution of the LIN-1 impact: steps until the pair has separated by 1e-4 m.
fn restitution(st: SimState) -> Result<f64, SimError> {
    let mut sim = Simulation::new(st, 1)?;
    let steps = (3.0 * std::f64::consts::PI / 130585.0 / sim.state.dt) as usize + 200;
    for _ in 0..50 * steps {
        sim.step()?;
        if pair_overlap(&sim) < -1e-4 {
            break;
        }
    }
    let v = sim.state.particles.velocity[1].x - sim.state.particles.velocity[0].x;
    Ok(v / 20.0)
}

#[test]
fn implicit_dashpot_converges_to_lin1_at_first_order() {
    // Force-end restitution of LIN-1 (the stage's clamp P ≥ −Δt f_elastic is the no-pull
    // rule). Splitting the dashpot from the spring costs O(Δt): the error must halve with the
    // step (observed order within 0.8–1.25 of 1) and stay below ζ ω₀ Δt, the size of the split's
    // leading term (measured: 0.29 ζ ω₀ Δt for both ζ).
    for (zeta, e_ref) in [(0.2, 0.57174), (0.5, 0.29844)] {
        let err: Vec<f64> =
            [100.0, 200.0, 400.0].iter().map(|&n| restitution(lin1_state(zeta, n, DashpotScheme::Implicit)).unwrap() - e_ref).collect();
        eprintln!("ζ = {zeta}: e − e_ref at 100/200/400 steps: {err:?}");
        for w in err.windows(2) {
            let order = (w[0] / w[1]).log2();
            assert!((0.8..1.25).contains(&order), "ζ = {zeta}: observed order {order:.3} (errors {err:?})");
        }
        for (e, n) in err.iter().zip([100.0, 200.0, 400.0]) {
            let bound = zeta * std::f64::consts::PI / n;
            assert!(e.abs() < bound, "ζ = {zeta}, {n} steps: e error {e} above ζω₀Δt = {bound}");
        }
    }
}

/// The common resting grain with damping ratio ζ and the given dashpot scheme.
fn resting_grain(zeta: f64, dt_factor: f64, scheme: DashpotScheme) -> (SimState, f64) {
    let (mut st, delta_eq) = crate::common::resting_grain(zeta, dt_factor);
    st.normal_dashpot = scheme;
    (st, delta_eq)
}

#[test]
fn over_damped_pair_steps_implicitly_where_the_explicit_step_fails() {
    // ζ = 4 (Table 5.1's D_n on the smallest grains) at half the undamped limit: 4× the damped
    // explicit limit (√17 − 4 = 0.123 of the undamped one).
    let (explicit, _) = resting_grain(4.0, 0.5, DashpotScheme::Explicit);
    assert!(matches!(Simulation::new(explicit.clone(), 1), Err(SimError::TimeStepAboveCritical { .. })), "explicit set-up must refuse");
    let mut forced = explicit;
    forced.allow_above_critical = true;
    let mut sim = Simulation::new(forced, 1).unwrap();
    let err = sim.run_steps(5000).expect_err("the explicit damped step must diverge");
    eprintln!("explicit: {err}");
    assert!(matches!(err, SimError::EnergyGrowth { .. } | SimError::NonFinite { .. }), "{err}");
    // Implicit: accepted, and the grain creeps to rest at δ_eq (over-damped: no overshoot).
    let (st, delta_eq) = resting_grain(4.0, 0.5, DashpotScheme::Implicit);
    let mut sim = Simulation::new(st, 1).unwrap();
    let (mut lowest, mut last) = (f64::INFINITY, 0.0);
    for _ in 0..5000 {
        sim.step().unwrap();
        last = pair_overlap(&sim);
        lowest = lowest.min(last);
    }
    eprintln!("implicit: overlap {} δ_eq after 5000 steps, lowest {} δ_eq", last / delta_eq, lowest / delta_eq);
    // The slow over-damped mode decays as exp(−ω(ζ − √(ζ²−1)) t) = exp(−0.127 ω t): after
    // 5000 steps of 1/ω it is gone to round-off.
    assert!((last / delta_eq - 1.0).abs() < 1e-9, "overlap {} δ_eq at rest", last / delta_eq);
    // The exact over-damped motion never crosses δ_eq. The split's O(Δt) error may, a little:
    // at most 5 % of the 0.5 δ_eq release offset, the first overshoot of an under-damped
    // ζ = 0.69 (exp(−πζ/√(1−ζ²)) = 0.05), so the grain still behaves over-damped.
    assert!(lowest > (1.0 - 0.05 * 0.5) * delta_eq, "over-damped grain overshot to {} δ_eq", lowest / delta_eq);
}

/// `n` grains of the benchmark packing (seed `seed`), walls removed, stirred (velocities
/// uniform in [−1, 1] m/s per axis), with a dashpot so heavy (D_n = 0.1 N·s/m, ζ ≈ 14 on the
/// lightest pair at the packing's overlaps, Table 5.1's regime) that the explicit step at
/// the returned Δt (half the springs' own limit) would be unstable.
fn heavy_damping_state(n: usize, seed: u64) -> SimState {
    let mut initial = shearlab::app::bench::bench_state(n, seed);
    initial.walls.clear();
    for m in &mut initial.materials {
        m.normal_damping = NormalDamping::Coefficient(0.1);
    }
    initial.normal_dashpot = DashpotScheme::Implicit;
    for i in 0..initial.particles.len() {
        let rng = &mut initial.rng;
        initial.particles.velocity[i] = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
    }
    // Half the springs' own limit, above the explicit damped one.
    let limit = |s: &SimState| Simulation::new(s.clone(), 1).unwrap().critical_time_step().smallest().unwrap();
    let mut explicit = initial.clone();
    explicit.normal_dashpot = DashpotScheme::Explicit;
    let (springs, damped) = (limit(&initial), limit(&explicit));
    initial.dt = 0.5 * springs.dt;
    eprintln!("Δt {:e} s; explicit limit {:e} s ({})", initial.dt, damped.dt, damped.mode);
    assert!(initial.dt > damped.dt, "the test must run where the explicit step cannot");
    initial
}

#[test]
fn implicit_dashpots_conserve_momentum_and_ignore_the_thread_count() {
    // 1 500 grains under heavy dashpots ([`heavy_damping_state`]). The stage's impulses are
    // equal and opposite: total momentum is kept to round-off (1e-12 of Σ m|v|), and the
    // solve gives the same bits on one or two threads (threshold 0: the two-thread run takes
    // the pool's path in every stage).
    let initial = heavy_damping_state(1500, 3);
    let momentum = |s: &SimState| -> (Vector3<f64>, f64) {
        let p = &s.particles;
        (0..p.len()).fold((Vector3::zeros(), 0.0), |(a, b), i| (a + p.velocity[i] * p.mass[i], b + p.velocity[i].norm() * p.mass[i]))
    };
    let (p0, scale) = momentum(&initial);
    let run = |threads: usize| {
        let mut sim = Simulation::new(initial.clone(), threads).unwrap();
        sim.set_parallel_threshold(0);
        sim.run_steps(600).unwrap();
        eprintln!("sweeps per step {}, {} slabs", sim.stats().dashpot_sweeps as f64 / 600.0, sim.stats().dashpot_slabs);
        assert_eq!(sim.stats().dashpot_slabs, 4, "1 500 grains: 4 slabs, the solve in parallel on two threads");
        sim.state
    };
    let (a, b) = (run(1), run(2));
    assert!(a == b, "one and two threads differ");
    let (p1, _) = momentum(&a);
    assert!((p1 - p0).norm() < 1e-12 * scale, "momentum drifted by {:e} of Σ m|v|", (p1 - p0).norm() / scale);
    let e = &a.energy;
    eprintln!("damping {:e} J of {:e} supplied, residual {:e}", e.damping, e.supplied(), e.balance_residual());
    assert!(e.damping > 0.5 * e.supplied(), "the heavy dashpots took only {:e} of {:e} J", e.damping, e.supplied());
}

#[test]
fn the_slab_ordered_solve_agrees_with_the_converged_solution() {
    // 2 100 grains under heavy dashpots: 8 slabs, the solve on two threads. After 30 steps
    // (warm impulses, rebuilt lists) both runs, bitwise equal so far, take one more step: one
    // with the run's tolerance, one converged to 1e-13 on one thread (the solution is unique,
    // the system M + Δt C being positive definite, whatever the sweep order). The stop at
    // tolerance τ leaves each impulse within ρ/(1 − ρ) · τ · P_max of it (the geometric tail
    // of the last change, ρ the contraction per sweep, measured here from the sweeps the
    // converged solve needed beyond the run's: ρ = (1e-13/τ)^(1/extra)); twice that bound
    // covers the gap between the max norm used here and the energy norm in which SOR contracts.
    let initial = heavy_damping_state(2100, 7);
    let mut fast = Simulation::new(initial.clone(), 2).unwrap();
    fast.set_parallel_threshold(0);
    let mut tight = Simulation::new(initial, 1).unwrap();
    fast.run_steps(30).unwrap();
    tight.run_steps(30).unwrap();
    assert!(fast.state == tight.state, "one and two threads differ before the comparison");
    assert_eq!(fast.stats().dashpot_slabs, 8);
    let tau = shearlab::dem::sim::IMPLICIT_DASHPOT_TOLERANCE;
    tight.set_dashpot_tolerance(1e-13, 100_000);
    let (s0, t0) = (fast.stats().dashpot_sweeps, tight.stats().dashpot_sweeps);
    fast.step().unwrap();
    tight.step().unwrap();
    let (k_fast, k_tight) = (fast.stats().dashpot_sweeps - s0, tight.stats().dashpot_sweeps - t0);
    assert!(k_tight > k_fast && k_tight < 100_000, "sweeps: {k_fast} at τ, {k_tight} converged");
    let rho = (1e-13 / tau).powf(1.0 / (k_tight - k_fast) as f64);
    let impulses = |s: &SimState| -> Vec<f64> { s.pair_dashpot.iter().map(|d| d.damper_force * s.dt).collect() };
    let (a, b) = (impulses(&fast.state), impulses(&tight.state));
    let largest = b.iter().fold(0.0f64, |m, p| m.max(p.abs()));
    let gap = a.iter().zip(&b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    let bound = 2.0 * rho / (1.0 - rho) * tau * largest;
    eprintln!(
        "sweeps {k_fast} at τ = {tau:e}, {k_tight} at 1e-13: ρ = {rho:.3}; largest impulse {largest:e} N·s, gap {gap:e} ({:.2} of the bound)",
        gap / bound
    );
    assert!(largest > 0.0 && gap <= bound, "impulses differ by {gap:e} N·s, bound {bound:e}");
}

/// Not a test: times the implicit dashpot stage on the heavy-damping set-up, 1 and 2 threads
/// alternating (the pool from 0 grains on). Prints seconds per step of the stage and sweeps
/// per step; asserts nothing. `SHEARLAB_DASHPOT_TIMING="N STEPS REPS [ω]"` (default "4000 300 5",
/// ω the default relaxation).
/// Run: `$S dashpot_stage_timing --ignored --nocapture`.
#[test]
#[ignore]
fn dashpot_stage_timing() {
    let arg = std::env::var("SHEARLAB_DASHPOT_TIMING").unwrap_or_else(|_| "4000 300 5".into());
    let a: Vec<f64> = arg.split_whitespace().map(|x| x.parse().unwrap()).collect();
    let (n, steps, reps) = (a[0] as usize, a[1] as u64, a[2] as usize);
    let initial = heavy_damping_state(n, 3);
    let mut times: [Vec<f64>; 2] = [vec![], vec![]];
    for rep in 0..reps {
        for (k, threads) in [1, 2].into_iter().enumerate() {
            let mut sim = Simulation::new(initial.clone(), threads).unwrap();
            sim.set_parallel_threshold(0);
            if let Some(&omega) = a.get(3) {
                sim.set_dashpot_relaxation(omega);
            }
            sim.run_steps(20).unwrap();
            let before = sim.stats().clone();
            let t = std::time::Instant::now();
            sim.run_steps(steps).unwrap();
            let wall = t.elapsed().as_secs_f64() / steps as f64;
            let s = sim.stats();
            let per_step = (s.dashpot_seconds - before.dashpot_seconds) / steps as f64;
            let sweeps = (s.dashpot_sweeps - before.dashpot_sweeps) as f64 / steps as f64;
            eprintln!(
                "rep {rep} threads {threads}: dashpot {:.1} µs/step, {sweeps:.2} sweeps/step, whole step {:.1} µs",
                per_step * 1e6,
                wall * 1e6
            );
            times[k].push(per_step);
        }
    }
    for (k, threads) in [1, 2].into_iter().enumerate() {
        let t = &mut times[k];
        t.sort_by(f64::total_cmp);
        eprintln!("median dashpot stage, {threads} thread(s), {n} grains: {:.1} µs/step", t[t.len() / 2] * 1e6);
    }
}

#[test]
fn the_summary_says_which_systems_a_run_evaluates_and_recommends_implicit_dashpots_where_they_pay() {
    // ζ = 4 against the wall (Table 5.1's D_n on the smallest grains). The critical step is
    // the estimate's: its binding mode is the grain–grain spring of the same grain (m* = m/2,
    // so ζ = 4√2), whose damped limit is √33 − √32 = 0.088 of the undamped one. The run's
    // report must name the 11.4× gain of the implicit scheme; under it the choice is on.
    // ζ = 0.1 costs 13 % (√(1+0.02) − 0.141): no recommendation below a factor 2.
    let choice = |zeta: f64, scheme: DashpotScheme| {
        let (mut st, _) = resting_grain(zeta, 0.05, scheme);
        st.allow_above_critical = true;
        let sim = Simulation::new(st, 1).unwrap();
        let all = sim.system_choices(1);
        let names: Vec<&str> = all.iter().map(|c| c.system.as_str()).collect();
        assert_eq!(
            names,
            [
                "rolling resistance",
                "bonds",
                "membranes",
                "implicit normal dashpots",
                "periodic boundaries",
                "thread pool",
                "AVX2 pair loop",
                "neighbour lists"
            ]
        );
        assert!(!all[0].on && !all[1].on && !all[2].on && !all[4].on, "{all:?}");
        all[3].clone()
    };
    let explicit = choice(4.0, DashpotScheme::Explicit);
    assert!(
        !explicit.on && explicit.reason.contains("0.088 of the undamped one") && explicit.reason.contains("11.4× larger step"),
        "{explicit:?}"
    );
    let implicit = choice(4.0, DashpotScheme::Implicit);
    assert!(implicit.on && implicit.reason.contains("would give 0.088"), "{implicit:?}");
    let light = choice(0.1, DashpotScheme::Explicit);
    assert!(!light.on && light.reason.contains("no gain"), "{light:?}");
}
