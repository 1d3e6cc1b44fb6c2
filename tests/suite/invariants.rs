//! Physical invariants of the core: momentum conservation and translation invariance.

use nalgebra::Vector3;
use shearlab::dem::material::{NormalDamping, TangentialStiffness};
use shearlab::dem::{SimState, Simulation};

use crate::common::*;

/// An oblique, spinning, frictional, damped impact with rolling resistance of two unequal
/// grains: every force and torque path of a pair is active.
fn frictional_pair(offset: Vector3<f64>, tangential: TangentialStiffness) -> SimState {
    let mut m = hertz_material("sand", 1e8, 0.3, 2650.0);
    m.linear_stiffness = Some(2e4);
    m.normal_damping = NormalDamping::Restitution(0.5);
    m.tangential_stiffness = tangential;
    m.static_friction = 0.5;
    m.dynamic_friction = 0.4;
    m.rolling_shape = 0.5;
    let mut st = SimState::new(vec![m], 2e-7, 1e-4, 1);
    let a = st.particles.push(Vector3::new(-1.05e-3, -0.4e-3, 0.1e-3) + offset, 1e-3, 2650.0, 0);
    let b = st.particles.push(Vector3::new(1.5e-3, 0.4e-3, 0.0) + offset, 1.5e-3, 2650.0, 0);
    let p = &mut st.particles;
    p.velocity[a] = Vector3::new(0.5, 0.3, -0.1);
    p.velocity[b] = Vector3::new(-0.4, -0.1, 0.05);
    p.angular_velocity[a] = Vector3::new(100.0, -300.0, 50.0);
    p.angular_velocity[b] = Vector3::new(-20.0, 80.0, 200.0);
    st
}

#[test]
fn isolated_frictional_pair_conserves_momentum() {
    let mut sim = Simulation::new(frictional_pair(Vector3::zeros(), TangentialStiffness::Mindlin), 1).unwrap();
    let p0 = sim.state.particles.linear_momentum();
    let l0 = sim.state.particles.angular_momentum();
    let scale_p: f64 = (0..2).map(|i| sim.state.particles.mass[i] * sim.state.particles.velocity[i].norm()).sum();
    let scale_l = |s: &Simulation| -> f64 {
        let p = &s.state.particles;
        (0..2).map(|i| p.position[i].norm() * p.mass[i] * p.velocity[i].norm() + p.inertia[i] * p.angular_velocity[i].norm()).sum()
    };
    let mut max_l_scale = scale_l(&sim);
    let mut touched = 0;
    for _ in 0..6000 {
        sim.step().unwrap();
        touched += sim.state.pair(0, 1).is_some_and(|c| c.state.touching) as usize;
        max_l_scale = max_l_scale.max(scale_l(&sim));
        // Round-off: each step adds O(ε) of the momentum scale per particle; 6000 steps stay
        // below 1e-12 of it. A branch vector of r_i n instead of the common contact point
        // would leak δ n × f_t Δt per step, ~1e-6 of the scale here.
        let dp = (sim.state.particles.linear_momentum() - p0).norm();
        let dl = (sim.state.particles.angular_momentum() - l0).norm();
        assert!(dp <= 1e-12 * scale_p, "step {}: |Δp| = {dp:e}", sim.state.step);
        assert!(dl <= 1e-12 * max_l_scale, "step {}: |ΔL| = {dl:e} (scale {max_l_scale:e})", sim.state.step);
    }
    assert!(touched > 50, "the grains touched for only {touched} steps");
    assert!(sim.state.energy.friction > 0.0, "no sliding happened: the test did not exercise friction");
}

#[test]
fn translating_the_scene_changes_nothing() {
    let run = |offset: Vector3<f64>| {
        let mut sim = Simulation::new(frictional_pair(offset, TangentialStiffness::Mindlin), 1).unwrap();
        sim.run_steps(6000).unwrap();
        sim.state
    };
    let a = run(Vector3::zeros());
    let b = run(Vector3::new(0.3, -0.2, 0.1));
    // Shifting by T = 0.3 m perturbs relative positions by ~ε|T| = 3e-17 m per step, ~1e-11 of
    // the smallest length in the forces (overlaps of ~1e-5 m); over 6000 steps that stays
    // far below 1e-7. Any physics tied to absolute coordinates would show at O(1).
    let pa = &a.particles;
    let pb = &b.particles;
    for i in 0..2 {
        let dv = (pa.velocity[i] - pb.velocity[i]).norm() / pa.velocity[i].norm();
        let dw = (pa.angular_velocity[i] - pb.angular_velocity[i]).norm() / pa.angular_velocity[i].norm();
        assert!(dv < 1e-7 && dw < 1e-7, "grain {i}: relative differences v {dv:e}, ω {dw:e}");
    }
    assert!((a.energy.friction - b.energy.friction).abs() <= 1e-7 * a.energy.friction);
}

#[test]
fn energy_balance_closes_for_a_dissipative_impact() {
    // Kinetic + elastic + dissipated (friction, dashpots) = initial: what the laws take out
    // is booked. Tolerance: the powers are sampled once per step (~2 000 steps in contact),
    // a first-order rule in the dashpot power: 1e-3 of the supplied energy.
    // The constant K_t of the thesis (4.17) is used: with Mindlin's K_t ∝ √δ the stored
    // spring energy ½K_t|u_t|² changes with δ at fixed u_t, energy no law books (2 % here).
    let mut sim = Simulation::new(frictional_pair(Vector3::zeros(), TangentialStiffness::Constant(7e3)), 1).unwrap();
    sim.run_steps(6000).unwrap();
    let e = &sim.state.energy;
    assert!(e.dissipated() > 0.1 * e.supplied(), "too little dissipation to test: {e:?}");
    assert!(e.balance_residual().abs() < 1e-3 * e.supplied(), "residual {:e} J of {:e} J: {e:?}", e.balance_residual(), e.supplied());
}

#[test]
fn parallel_force_pass_matches_serial_bit_for_bit() {
    // The benchmark workload at 1 500 grains (walls, Mindlin history, damping, rebuilds),
    // with the pool forced on for this small state: every f64 of the state must agree.
    let mut initial = shearlab::app::bench::bench_state(1500, 3);
    // Stir it so grains travel past the skin and the lists are rebuilt with histories.
    for i in 0..initial.particles.len() {
        let rng = &mut initial.rng;
        initial.particles.velocity[i] = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
    }
    // Bonds between the first half of the grains, weak enough that many break while stirred:
    // the bond pass, its deletions and the break log must not depend on the thread count either.
    let binder = shearlab::dem::laws::bond::BondMaterial::new(1e9, 4e8, 2e6);
    let params = shearlab::dem::bonds::BondParams { material: binder, damping_ratio: 0.1 };
    let half = initial.particles.len() / 2;
    let r_mean = initial.particles.radius[0];
    let grains = initial.particles.clone();
    let made = initial.bonds.create_within_gap(&grains, params, 0.05 * r_mean, 0.0, |i, j| i < half && j < half);
    assert!(made > 500, "too few bonds to test: {made}");
    let run = |threads: usize| {
        let mut sim = Simulation::new(initial.clone(), threads).unwrap();
        sim.set_parallel_threshold(0);
        sim.run_steps(800).unwrap();
        assert!(sim.stats().rebuilds >= 2, "no neighbour rebuild happened: histories were not carried over");
        sim.state
    };
    let (a, b) = (run(1), run(2));
    let bits = |s: &SimState| -> Vec<u64> {
        let p = &s.particles;
        let mut v: Vec<u64> = vec![];
        for i in 0..p.len() {
            for x in [p.position[i], p.velocity[i], p.angular_velocity[i], p.force[i], p.torque[i], p.rotation[i]] {
                v.extend(x.iter().map(|c| c.to_bits()));
            }
            v.push(p.dissipated[i].to_bits());
        }
        for c in &s.pairs {
            v.extend(c.state.tangential_spring.iter().map(|c| c.to_bits()));
            v.push(c.state.normal_force.to_bits());
        }
        v.push(s.energy.friction.to_bits());
        v.push(s.energy.damping.to_bits());
        v.push(s.energy.fracture.to_bits());
        v.push(s.bonds.bonds.len() as u64);
        v.extend(s.bonds.broken.iter().map(|b| (b.i as u64) << 32 | b.j as u64));
        v
    };
    assert!(
        !a.bonds.broken.is_empty() && !a.bonds.bonds.is_empty(),
        "bonds must both break and survive: {} intact, {} broken",
        a.bonds.bonds.len(),
        a.bonds.broken.len()
    );
    assert!(a.contact_count().0 > 1000, "too few contacts to test: {:?}", a.contact_count());
    assert!(bits(&a) == bits(&b), "one and two threads differ");
}

#[test]
fn a_saved_state_resumes_bit_for_bit() {
    // The state is the whole story: serialise it mid-run (JSON, exact float round trip),
    // rebuild a simulation from it, and the continuation matches the uninterrupted run bit
    // for bit, although the resumed run rebuilds its neighbour lists at a different step.
    let mut initial = shearlab::app::bench::bench_state(1200, 5);
    for i in 0..initial.particles.len() {
        let rng = &mut initial.rng;
        initial.particles.velocity[i] = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
    }
    let mut straight = Simulation::new(initial.clone(), 1).unwrap();
    straight.run_steps(600).unwrap();
    let mut first = Simulation::new(initial, 1).unwrap();
    first.run_steps(250).unwrap();
    let saved = serde_json::to_string(&first.state).unwrap();
    let mut resumed = Simulation::new(serde_json::from_str(&saved).unwrap(), 1).unwrap();
    resumed.run_steps(350).unwrap();
    assert!(straight.stats().rebuilds >= 2, "no rebuild in the uninterrupted run");
    // The candidate lists (pairs within the skin that do not touch) depend on when the lists
    // were rebuilt; everything physical must not.
    let physics = |s: &SimState| {
        let touching: Vec<_> = s.pairs.iter().filter(|c| c.state.touching).collect();
        let walls: Vec<_> = s.wall_contacts.iter().filter(|c| c.state.touching).collect();
        serde_json::to_string(&(&s.particles, &s.walls, touching, walls, &s.energy, s.step, s.time, &s.rng)).unwrap()
    };
    assert!(physics(&resumed.state) == physics(&straight.state), "the resumed run differs from the uninterrupted one");
}

#[test]
fn the_avx2_pair_loop_gives_the_baseline_bits() {
    // The pair loop compiled for AVX2 and FMA (chosen at run time where the CPU has them) must
    // step the same bits as the baseline build: Rust contracts no a·b + c into a fused
    // multiply-add by itself, so only the encoding differs. The benchmark workload at 1 500
    // grains, stirred (rebuilds with histories), with rolling resistance on (every path of a
    // pair, its side histories included), 400 steps on one thread with each kernel.
    use shearlab::dem::sim::Kernels;
    if Kernels::detect() != Kernels::Avx2Fma {
        // Not this path's machine: say so rather than pass silently.
        eprintln!("this CPU (or SHEARLAB_KERNELS) runs the baseline only: nothing to compare");
        return;
    }
    let mut initial = shearlab::app::bench::bench_state(1500, 5);
    for m in &mut initial.materials {
        // K_ϕ from a soft K_n^lin (4.21), so the rolling spring stays far inside the step.
        (m.rolling_shape, m.linear_stiffness) = (0.5, Some(1e4));
    }
    for i in 0..initial.particles.len() {
        let rng = &mut initial.rng;
        initial.particles.velocity[i] = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
    }
    let run = |kernels: Kernels| {
        let mut sim = Simulation::new(initial.clone(), 1).unwrap();
        sim.set_kernels(kernels);
        sim.run_steps(400).unwrap();
        assert!(sim.stats().rebuilds >= 2, "no neighbour rebuild happened");
        sim.state
    };
    let (a, b) = (run(Kernels::Baseline), run(Kernels::Avx2Fma));
    assert!(a.contact_count().0 > 1000, "too few contacts to test: {:?}", a.contact_count());
    assert!(a.pair_rolling.iter().any(|r| r.moment != Vector3::zeros()), "no rolling moment acted");
    assert!(a == b, "the AVX2 pair loop differs from the baseline");
}
