//! Periodic boundaries (issue #15): the minimum image, the wrap at rebuilds, and the peers'
//! LAMMPS data file stepped here.

use std::path::Path;

use nalgebra::Vector3;
use shearlab::dem::material::{NormalDamping, TangentialStiffness};
use shearlab::dem::{Periodic, SimState, Simulation};
use shearlab::io::lammps_data::LammpsData;

use crate::common::*;

const PEER_DATA: &str = "assets/peer_start_1000.data";

/// An oblique frictional, damped impact of two unequal grains at `offset` in a periodic cube
/// [0, 4 mm)³, with velocities that carry grain b across the face x = 4 mm during the contact
/// when `offset` puts the pair there.
fn pair_in_box(offset: Vector3<f64>) -> SimState {
    let mut m = hertz_material("sand", 1e8, 0.3, 2650.0);
    m.normal_damping = NormalDamping::Restitution(0.5);
    m.tangential_stiffness = TangentialStiffness::Mindlin;
    m.static_friction = 0.5;
    let mut st = SimState::new(vec![m], 2e-8, 2e-5, 1);
    st.periodic = Periodic::cube(Vector3::zeros(), Vector3::repeat(4e-3));
    let a = st.particles.push(st.periodic.wrap(Vector3::new(-0.21e-3, -0.04e-3, 0.0) + offset), 0.2e-3, 2650.0, 0);
    let b = st.particles.push(st.periodic.wrap(Vector3::new(0.25e-3, 0.04e-3, 0.01e-3) + offset), 0.25e-3, 2650.0, 0);
    let p = &mut st.particles;
    p.velocity[a] = Vector3::new(0.5, 0.1, 0.0);
    p.velocity[b] = Vector3::new(-0.4, 0.0, 0.05);
    p.angular_velocity[a] = Vector3::new(0.0, 0.0, 300.0);
    st
}

#[test]
fn a_collision_across_a_periodic_face_equals_the_same_collision_inside_the_box() {
    let run = |offset: Vector3<f64>| {
        let mut sim = Simulation::new(pair_in_box(offset), 1).unwrap();
        let mut touched = 0;
        for _ in 0..3000 {
            sim.step().unwrap();
            touched += sim.state.pair(0, 1).is_some_and(|c| c.state.touching) as usize;
        }
        (sim.state, touched)
    };
    // Inside: the pair sits at the box centre. Across: grain a stays near x = 4 mm while b
    // starts through the face (its centre wrapped to x ≈ 0.05 mm), and a drifts out through it.
    let (inside, touched) = run(Vector3::repeat(2e-3));
    let (across, touched_across) = run(Vector3::new(4e-3 - 0.2e-3, 2e-3, 2e-3));
    assert!(touched > 300, "the grains touched for only {touched} steps");
    assert_eq!(touched, touched_across, "the contact lasted a different number of steps across the face");
    let b = across.periodic;
    assert!(b.length(0) > 0.0 && across.particles.position[1].x < 1e-3, "grain b did not start across the face");
    // Tolerance: the positions differ by whole box lengths (4 mm), so each separation carries
    // ~ε · 4 mm = 1e-18 m of round-off against overlaps of ~1e-6 m: relative 1e-12 per step,
    // ~1e-9 after 3 000 steps. A missing or doubled image would differ at O(1).
    for i in 0..2 {
        let (p, q) = (&inside.particles, &across.particles);
        let dv = (p.velocity[i] - q.velocity[i]).norm() / p.velocity[i].norm();
        let dw = (p.angular_velocity[i] - q.angular_velocity[i]).norm() / p.angular_velocity[i].norm();
        assert!(dv < 1e-8 && dw < 1e-8, "grain {i}: relative differences v {dv:e}, ω {dw:e}");
    }
    let (f, g) = (inside.energy.friction, across.energy.friction);
    assert!(f > 0.0 && (f - g).abs() <= 1e-8 * f, "friction {f:e} J inside, {g:e} J across");
}

#[test]
fn the_peers_packing_has_the_contacts_an_independent_periodic_search_finds() {
    // The LAMMPS data file the peers step (scenes/peer_packing.ron says where it comes from). Its 2 822 touching pairs were
    // counted by scipy's periodic cKDTree when the file was made; the cell grid with wrapped
    // neighbour cells and the minimum image must find exactly those (a missing image loses the
    // pairs across the six faces, ~15 % of them here; a doubled one counts them twice).
    let data = LammpsData::load(Path::new(PEER_DATA)).unwrap();
    assert_eq!(data.atoms.len(), 1000);
    let st = shearlab::app::bench::data_state(&data);
    let sim = Simulation::new(st, 1).unwrap();
    let touching = sim.state.pairs.iter().filter(|c| c.state.touching).count();
    assert_eq!(touching, 2822, "touching pairs at the start");
    let p = &sim.state.particles;
    let across =
        sim.state.pairs.iter().filter(|c| c.state.touching && (p.position[c.j as usize] - p.position[c.i as usize]).norm() > 1e-3).count();
    assert!(across > 100, "only {across} contacts across the faces: the test would not see a missing image");
}

/// The peers' packing stirred with random velocities of up to `speed` (m/s) per component and
/// a skin of 0.1 R₀, so that within a few hundred steps grains cross the faces and the lists
/// are rebuilt several times (the peers' own velocities, 0.05 m/s, move a grain 2e-8 m per step).
fn stirred_peer_packing(speed: f64) -> SimState {
    let data = LammpsData::load(Path::new(PEER_DATA)).unwrap();
    let mut st = shearlab::app::bench::data_state(&data);
    st.skin = 0.15e-4;
    let mut rng = shearlab::dem::rng::Rng::new(5);
    for v in st.particles.velocity.iter_mut() {
        *v = Vector3::new(rng.range(-speed, speed), rng.range(-speed, speed), rng.range(-speed, speed));
    }
    st
}

#[test]
fn a_periodic_packing_conserves_momentum_and_keeps_its_grains_in_the_box() {
    // No walls, no gravity: total momentum is conserved to round-off (every contact force
    // acts on both grains through the same image), and the grains that leave through a face
    // come back through the opposite one at the next rebuild.
    let st = stirred_peer_packing(0.5);
    let mut sim = Simulation::new(st, 1).unwrap();
    let p0 = sim.state.particles.linear_momentum();
    let scale: f64 = sim.state.particles.mass.iter().zip(&sim.state.particles.velocity).map(|(m, v)| m * v.norm()).sum();
    let start = sim.state.particles.position.clone();
    sim.run_steps(600).unwrap();
    assert!(sim.stats().rebuilds >= 2, "no rebuild: the wrap was not exercised");
    // Round-off: O(ε) of the momentum scale per contact and step, 3 000 contacts × 600 steps
    // ≈ 2e6 ε ≈ 4e-10 of the scale as an upper bound.
    let dp = (sim.state.particles.linear_momentum() - p0).norm();
    assert!(dp <= 1e-9 * scale, "|Δp| = {dp:e} of {scale:e} kg m/s");
    let b = sim.state.periodic;
    let half_skin = 0.5 * sim.state.skin;
    let mut wrapped = 0;
    for (x, x0) in sim.state.particles.position.iter().zip(&start) {
        for a in 0..3 {
            assert!(x[a] >= b.lo[a] - half_skin && x[a] <= b.hi[a] + half_skin, "a grain at {x:?} is outside the box");
        }
        wrapped += ((x - x0).norm() > 1e-3) as usize;
    }
    assert!(wrapped > 0, "no grain crossed a face in 600 steps: the test did not exercise the wrap");
    let e = &sim.state.energy;
    assert!(e.balance_residual().abs() < 1e-3 * e.supplied(), "energy residual {:e} of {:e} J", e.balance_residual(), e.supplied());
}

#[test]
fn a_periodic_run_is_the_same_on_two_threads() {
    let st = stirred_peer_packing(0.5);
    let run = |threads: usize| {
        let mut sim = Simulation::new(st.clone(), threads).unwrap();
        sim.set_parallel_threshold(0);
        sim.run_steps(300).unwrap();
        assert!(sim.stats().rebuilds >= 2);
        sim.state
    };
    assert!(run(1) == run(2), "the two-thread periodic state differs from the one-thread state");
}

#[test]
fn impossible_periodic_boxes_are_refused_with_the_axis_and_the_reason() {
    let mut st = pair_in_box(Vector3::repeat(2e-3));
    st.periodic.hi.y = 1.2e-3; // three cells need 3 × (2 × 0.25 + 0.02) mm = 1.56 mm
    let e = Simulation::new(st, 1).err().expect("a box shorter than three cells ran").to_string();
    assert!(e.contains("periodic box on y") && e.contains("three neighbour cells"), "{e}");
    let mut st = pair_in_box(Vector3::repeat(2e-3));
    let params =
        shearlab::dem::bonds::BondParams { material: shearlab::dem::laws::bond::BondMaterial::new(1e9, 4e8, 2e6), damping_ratio: 0.1 };
    st.bonds.create_listed(&st.particles.clone(), params, &[(0, 1)], 0.0);
    let e = Simulation::new(st, 1).err().expect("bonds in a periodic box ran").to_string();
    assert!(e.contains("bonds and membranes across periodic axes are not supported"), "{e}");
}

#[test]
fn an_imported_lammps_file_becomes_a_scene_that_runs_its_grains() {
    let dir = std::env::temp_dir().join(format!("shearlab_import_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let data_file = dir.join("peers.data");
    std::fs::copy(PEER_DATA, &data_file).unwrap();
    let data = LammpsData::load(&data_file).unwrap();
    let scene_file = dir.join("peers.ron");
    let report = shearlab::io::lammps_data::write_scene(&data, &scene_file).unwrap();
    assert!((report.solid_fraction - 0.6036).abs() < 1e-4, "solid fraction {}", report.solid_fraction);
    let again = shearlab::io::lammps_data::write_scene(&data, &scene_file).err().expect("overwrote a scene").to_string();
    assert!(again.contains("already exists"), "{again}");
    let scene = shearlab::io::scene::Scene::load(&scene_file).unwrap();
    let sim = scene.build(1).unwrap();
    let st = &sim.state;
    assert_eq!(st.particles.len(), 1000);
    assert_eq!(st.periodic.axes, [true; 3]);
    assert_eq!(st.periodic.hi, data.hi);
    // The peers' deck step: 0.1 π 0.9 R₀ √(ρ/G)/(0.1631 ν + 0.8766) = 3.6945e-7 s for R₀ = 0.15 mm;
    // the file's smallest radius, 0.13506 mm, is 0.9 R₀ within 0.05 %, and so is the step.
    assert!((st.dt / 3.6945e-7 - 1.0).abs() < 5e-4, "dt {:e} s", st.dt);
    let (grain, atom) = (&st.particles, &data.atoms[0]);
    assert_eq!(grain.radius[0], 0.5 * atom.diameter);
    assert_eq!(grain.velocity[0], atom.velocity);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_rev_across_periodic_faces_equals_the_same_rev_moved_into_the_middle() {
    // The REV of the grain nearest a corner of the box spans three faces: its members are the
    // nearest images. Shifting the whole periodic packing (both states) by half a box on every
    // axis and wrapping moves that REV into the middle, where no image is needed; the members,
    // the Cauchy stress, the couple stress and the displacement gradient must not change.
    // Tolerance: the shifted coordinates differ by ~L/2 = 1.4 mm, so every branch vector carries
    // ~ε · 1.4 mm ≈ 3e-19 m of round-off against grain sizes of 3e-4 m: 1e-9 relative is far above
    // it, and a missing image (a member lost, a branch vector off by L) is O(1).
    use shearlab::analysis::homogenisation::{FieldContext, d50};
    let mut sim = Simulation::new(stirred_peer_packing(0.2), 1).unwrap();
    let reference = sim.state.clone();
    sim.run_steps(300).unwrap();
    let current = sim.state.clone();
    let b = current.periodic;
    let corner = (0..current.particles.len())
        .min_by(|&i, &j| {
            let d = |k: usize| b.min_image(current.particles.position[k] - b.lo).norm();
            d(i).total_cmp(&d(j))
        })
        .unwrap();
    let d_r = 4.0 * d50(&current);
    let x = current.particles.position[corner] - b.lo;
    let crosses = (0..3).filter(|&a| x[a].min(b.length(a) - x[a]) < 0.5 * d_r).count();
    assert_eq!(crosses, 3, "the corner grain's REV does not cross three faces");
    let shift = |st: &SimState| {
        let mut s = st.clone();
        let half = (b.hi - b.lo) * 0.5;
        s.particles.position.iter_mut().for_each(|x| *x = b.wrap(*x + half));
        s
    };
    let (reference_s, current_s) = (shift(&reference), shift(&current));
    let a = FieldContext::new(&reference, &current, d_r).evaluate(corner, d_r).unwrap();
    let m = FieldContext::new(&reference_s, &current_s, d_r).evaluate(corner, d_r).unwrap();
    assert!(a.rev.members.len() > 20, "{} members", a.rev.members.len());
    assert_eq!(a.rev.members, m.rev.members, "the members changed with the shift");
    let close = |p: &nalgebra::Matrix3<f64>, q: &nalgebra::Matrix3<f64>, what: &str| {
        let scale = p.norm().max(q.norm());
        assert!(scale > 0.0 && (p - q).norm() <= 1e-9 * scale, "{what}: {p} against {q}");
    };
    close(&a.stress.cauchy, &m.stress.cauchy, "Cauchy stress");
    close(&a.stress.couple, &m.stress.couple, "couple stress");
    close(&a.kinematics.grad_u, &m.kinematics.grad_u, "displacement gradient");
}
