//! Cross-validation against LAMMPS (issue #17): the peers' 1000-grain periodic packing under
//! the elastic Hertz–Mindlin law with Coulomb friction, exported by `shearlab export lammps`,
//! stepped by Debian's `lmp` (29 Sep 2021; `.ci/run` installs it) and read back by `shearlab
//! import lammps`, against the same scene stepped here.
//!
//! Tolerances:
//! - **Per grain, steps 1–10.** Both codes evaluate the same expressions in a different order.
//!   The overlap δ = r_i + r_j − |d| loses |d|/δ ≈ 10²–10³ of the position's relative
//!   round-off (1e-16), so a contact force carries ~1e-13 of itself. LAMMPS also skips
//!   rotating a tangential spring into the new tangent plane while its normal component is
//!   below 1e-10 μ f_n / K_t (`frameupdate`, pair_granular.cpp), which leaves up to
//!   1e-10 μ f_n ≤ 5e-11 f_n in a contact force. A grain sums ≈ 6 contacts, and its force is
//!   compared against the largest contact force F of the packing: |ΔF_i| ≤ 6 · 6e-11 F ≈
//!   4e-10 F, taken as 1e-9 F (the amplification of a dense packing over ten steps stays
//!   below 2.5). Positions move by Δt² ΔF/m per step, far below 1e-12 of a radius.
//! - **The stress of a region** ([`rev_stress`]'s Love–Weber sum over the contacts inside an
//!   REV, from the LAMMPS state) against LAMMPS' `compute stress/atom` summed over the REV's
//!   grains: the two differ by exactly half the branch dyads of the contacts that cross the
//!   REV's boundary (each atom of a pair takes half of it in LAMMPS); with that share added
//!   they agree to the round-off of a sum of dyads, 1e-12 of the largest entry.
//! - **After 1 000 steps** ensemble quantities are compared within their own fluctuation:
//!   kinetic energy and coordination within 3 standard deviations of their values over the
//!   last 100 steps of the shearlab run. (Round-off grows chaotically in a dense packing; here
//!   it had grown only to 1.4e-12 F per grain by step 1 000, measured and printed, not asserted.)

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Matrix3, Vector3};
use shearlab::analysis::homogenisation::LoadContext;
use shearlab::analysis::homogenisation::rev::{ContactIndex, build_rev};
use shearlab::analysis::homogenisation::stress::rev_stress;
use shearlab::dem::{SimState, Simulation};
use shearlab::io::lammps_deck::{DECK_FILE, DUMP_DIR, export};
use shearlab::io::lammps_dump::import;
use shearlab::io::run_files::{read_state, state_file};
use shearlab::io::scene::Scene;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Debian's `lmp` on PATH, or why not.
fn lammps() -> Result<PathBuf, String> {
    let out = Command::new("lmp").arg("-h").output().map_err(|e| format!("lmp not found ({e}); `.ci/run` installs Debian's lammps"))?;
    let help = String::from_utf8_lossy(&out.stdout);
    if !help.contains("GRANULAR") {
        return Err("lmp has no GRANULAR package".into());
    }
    Ok(PathBuf::from("lmp"))
}

/// `lmp`, or None (the test prints why and passes) when it is missing outside CI; in CI
/// (`CI` set: `.ci/run` installs Debian's lammps) a missing `lmp` fails the test, unless
/// `.ci/run` could not install it for want of apt-get and said so in `SHEARLAB_LAMMPS_SKIP`.
fn lammps_or_skip() -> Option<PathBuf> {
    if let Some(why) = std::env::var_os("SHEARLAB_LAMMPS_SKIP") {
        eprintln!("skipped: {}", why.to_string_lossy());
        return None;
    }
    match lammps() {
        Ok(l) => Some(l),
        Err(why) if std::env::var_os("CI").is_none() => {
            eprintln!("skipped: {why}");
            None
        }
        Err(why) => panic!("{why}"),
    }
}

/// An empty `target/test-out/<name>`.
fn fresh_dir(name: &str) -> PathBuf {
    let dir = root().join("target/test-out").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The shipped scene `name` under the elastic law (no dashpots) with LAMMPS' lever arms and
/// `material_fields` added to its first material (the grains'); the data file of the peers'
/// packing by its absolute path.
fn elastic_scene(dir: &Path, name: &str, material_fields: &str) -> Scene {
    let text = std::fs::read_to_string(root().join("scenes").join(format!("{name}.ron"))).unwrap();
    let data = root().join("assets/peer_start_1000.data");
    let text = text
        .replace("normal_damping: Restitution(0.5)", "normal_damping: None")
        .replace("\"../assets/peer_start_1000.data\"", &format!("{:?}", data.display().to_string()))
        .replace("    seed: 1,", "    seed: 1,\n    lever_arm: Lammps,")
        .replacen("static_friction: 0.5)", &format!("static_friction: 0.5{material_fields})"), 1);
    assert!(text.contains("lever_arm: Lammps") && !text.contains("Restitution"), "the scene changed shape");
    assert!(text.contains(material_fields), "no grain material to add {material_fields} to");
    let path = dir.join(format!("{name}_elastic.ron"));
    std::fs::write(&path, text).unwrap();
    Scene::load(&path).unwrap()
}

/// Steps `sim` here for `steps` steps against the LAMMPS run `run` (dumped every step):
/// every grain's force within `tolerance` of the largest contact force F of the first state,
/// its position within 1e-12 of its radius, the same number of touching pairs. Returns the
/// simulation where it stopped, the largest differences seen (force / F, distance / r) and F.
fn agree_step_by_step(mut sim: Simulation, run: &Path, steps: u64, tolerance: f64) -> (Simulation, f64, f64, f64) {
    let initial = read_state(&state_file(run, 0)).unwrap();
    let f_max = largest_contact_force(&initial);
    let mut worst = (0.0f64, 0.0f64);
    for k in 1..=steps {
        sim.step().unwrap();
        let theirs = read_state(&state_file(run, k)).unwrap();
        let ours = &sim.state;
        assert_eq!(theirs.particles.len(), ours.particles.len());
        let image = ours.periodic.image();
        for i in 0..ours.particles.len() {
            let df = (theirs.particles.force[i] - ours.particles.force[i]).norm() / f_max;
            let dx = image.min_image(theirs.particles.position[i] - ours.particles.position[i]).norm() / ours.particles.radius[i];
            assert!(
                df <= tolerance,
                "step {k}, grain {i}: force {:?} here, {:?} in LAMMPS ({df:.2e} F)",
                ours.particles.force[i],
                theirs.particles.force[i]
            );
            assert!(dx <= 1e-12, "step {k}, grain {i}: positions differ by {dx:.2e} r");
            worst = (worst.0.max(df), worst.1.max(dx));
        }
        let touching = ours.pairs.iter().filter(|c| c.state.touching).count();
        assert_eq!(theirs.pairs.len(), touching, "step {k}: touching pairs");
    }
    (sim, worst.0, worst.1, f_max)
}

/// Exports, adds a per-atom stress dump, runs LAMMPS and imports; returns the run folder.
fn lammps_run(lmp: &Path, scene: &Scene, dir: &Path, steps: u64, every: u64) -> PathBuf {
    lammps_run_from(lmp, scene, None, dir, steps, every)
}

/// [`lammps_run`] from `state` (a state of `scene`'s run) instead of the scene's initial one.
fn lammps_run_from(lmp: &Path, scene: &Scene, state: Option<SimState>, dir: &Path, steps: u64, every: u64) -> PathBuf {
    let deck_dir = dir.join("deck");
    let export = export(scene, state, &deck_dir, Some(steps), Some(every)).unwrap();
    assert!(export.differences.is_empty(), "{:?}", export.differences);
    let deck = deck_dir.join(DECK_FILE);
    let text = std::fs::read_to_string(&deck).unwrap().replace(
        &format!("run             {steps}"),
        &format!(
            "compute         sa all stress/atom NULL virial\ndump            stress all custom {every} {DUMP_DIR}/stress.*.dump id c_sa[1] c_sa[2] c_sa[3] c_sa[4] c_sa[5] c_sa[6]\n\
             dump_modify     stress sort id format float %.17g\nrun             {steps}"
        ),
    );
    std::fs::write(&deck, text).unwrap();
    let out = Command::new(lmp).args(["-in", DECK_FILE, "-log", "none"]).current_dir(&deck_dir).output().unwrap();
    assert!(out.status.success(), "lmp failed:\n{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let atoms: Vec<PathBuf> =
        (0..=steps).step_by(every as usize).map(|k| deck_dir.join(DUMP_DIR).join(format!("atoms.{k}.dump"))).collect();
    let run = dir.join("run");
    import(&atoms, &[], Some(scene), &run).unwrap();
    run
}

/// LAMMPS' per-atom virial stress at `step`, by atom: pressure × volume, in its order xx yy zz
/// xy xz yz, where the xy entry is −½ Σ_j Δx f_y (not symmetrised: `Pair::ev_tally_xyz`).
fn stress_atom(dir: &Path, step: u64) -> Vec<[f64; 6]> {
    let text = std::fs::read_to_string(dir.join("deck").join(DUMP_DIR).join(format!("stress.{step}.dump"))).unwrap();
    let rows = text.lines().skip_while(|l| !l.starts_with("ITEM: ATOMS")).skip(1);
    rows.map(|l| {
        let v: Vec<f64> = l.split_whitespace().skip(1).map(|x| x.parse().unwrap()).collect();
        [v[0], v[1], v[2], v[3], v[4], v[5]]
    })
    .collect()
}

fn largest_contact_force(st: &SimState) -> f64 {
    st.pairs
        .iter()
        .filter(|c| c.state.touching)
        .map(|c| (c.state.normal_force.powi(2) + c.state.tangential_force.norm_squared()).sqrt())
        .fold(0.0, f64::max)
}

/// The largest per-grain difference between two vector fields (forces, torques), in their unit.
fn largest_difference(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max)
}

fn coordination(st: &SimState) -> f64 {
    2.0 * st.pairs.iter().filter(|c| c.state.touching).count() as f64 / st.particles.len() as f64
}

#[test]
fn lammps_steps_the_peer_packing_as_shearlab_does_and_its_stress_is_ours() {
    let Some(lmp) = lammps_or_skip() else { return };
    let dir = fresh_dir("lammps_cross_validation");
    let scene = elastic_scene(&dir, "peer_packing", "");
    let run = lammps_run(&lmp, &scene, &dir.join("short"), 10, 1);
    let (_, df, dx, f_max) = agree_step_by_step(scene.build(1).unwrap(), &run, 10, 1e-9);
    eprintln!("steps 1–10: largest force difference {df:.2e} F (F = {f_max:.4e} N), position {dx:.2e} r");

    // The stress of a region from the LAMMPS state against LAMMPS' stress/atom.
    let st = read_state(&state_file(&run, 10)).unwrap();
    let per_atom = stress_atom(&dir.join("short"), 10);
    let index = ContactIndex::new(&st);
    let ctx = LoadContext::new(&st, &index);
    let d50 = shearlab::analysis::homogenisation::d50(&st);
    for centre in [0usize, 500, 999] {
        let rev = build_rev(&st, centre, 5.0 * d50).unwrap();
        let ours = rev_stress(&ctx, &rev);
        let volume = rev.geometry.volume;
        let x = &st.particles.position;
        let mut crossing = Matrix3::zeros();
        for c in &st.pairs {
            let (i, j) = (c.i as usize, c.j as usize);
            if rev.contains(i) != rev.contains(j) {
                let d = st.periodic.min_image(x[j] - x[i]);
                let f_on_i = c.state.tangential_force - d / d.norm() * c.state.normal_force;
                crossing += f_on_i * d.transpose();
            }
        }
        // stress/atom is −(virial): a pair gives each of its atoms −½ (x_i − x_j) ⊗ f_i, which
        // is ½ f_i ⊗ (x_j − x_i) transposed (branch ⊗ force order). The members' sum is the
        // Love–Weber sum of the inner contacts plus half of each crossing one, transposed.
        let sum = (0..st.particles.len()).filter(|&i| rev.contains(i)).fold([0.0; 6], |mut acc, i| {
            for (a, v) in acc.iter_mut().zip(per_atom[i]) {
                *a += v;
            }
            acc
        });
        let m = (ours.love_weber * volume + crossing * 0.5).transpose();
        let predicted = [m[(0, 0)], m[(1, 1)], m[(2, 2)], m[(0, 1)], m[(0, 2)], m[(1, 2)]];
        let scale = sum.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let err = sum.iter().zip(&predicted).fold(0.0f64, |a, (x, y)| a.max((x - y).abs())) / scale;
        eprintln!(
            "REV at grain {centre}: {} grains, stress/atom sum vs Love–Weber + ½ crossing: {err:.2e} of {scale:.4e} N·m",
            rev.members.len()
        );
        assert!(err <= 1e-12, "REV at grain {centre}: {sum:?} vs {predicted:?}");
    }

    // After 1 000 steps: ensemble quantities within their fluctuation.
    let long = lammps_run(&lmp, &scene, &dir.join("long"), 1000, 1000);
    let theirs = read_state(&state_file(&long, 1000)).unwrap();
    let mut sim = scene.build(1).unwrap();
    let (mut ke, mut z) = (vec![], vec![]);
    for k in 1..=1000u64 {
        sim.step().unwrap();
        if k > 900 {
            ke.push(sim.state.energy.kinetic);
            z.push(coordination(&sim.state));
        }
    }
    let mean_sd = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt())
    };
    let p = &theirs.particles;
    let ke_theirs: f64 = (0..p.len())
        .map(|i| 0.5 * p.mass[i] * p.velocity[i].norm_squared() + 0.5 * p.inertia[i] * p.angular_velocity[i].norm_squared())
        .sum();
    let ours_ke = sim.state.energy.kinetic;
    let ((ke_m, ke_sd), (z_m, z_sd)) = (mean_sd(&ke), mean_sd(&z));
    let force_gap = largest_difference(&p.force, &sim.state.particles.force) / f_max;
    eprintln!(
        "after 1000 steps: kinetic energy {ke_theirs:.6e} J in LAMMPS, {ours_ke:.6e} J here (last 100 steps {ke_m:.6e} ± {ke_sd:.2e}); coordination {:.4} vs {:.4} ({z_m:.4} ± {z_sd:.4}); largest per-grain force gap {force_gap:.2e} F",
        coordination(&theirs),
        coordination(&sim.state)
    );
    assert!((ke_theirs - ours_ke).abs() <= 3.0 * ke_sd, "kinetic energy {ke_theirs:e} vs {ours_ke:e} J");
    assert!((coordination(&theirs) - coordination(&sim.state)).abs() <= 3.0 * z_sd, "coordination");
}

/// The walled box (`scenes/dense_box.ron`: 1 000 pre-stressed grains between six rigid walls)
/// under the elastic law: LAMMPS' walls are `fix wall/gran/region` planes, each grain–wall
/// contact with its own Mindlin spring. The tolerance is the pair test's, derived the same way
/// (a grain touches at most three walls besides its ≈ 6 neighbours).
#[test]
fn lammps_steps_the_walled_box_as_shearlab_does() {
    let Some(lmp) = lammps_or_skip() else { return };
    let dir = fresh_dir("lammps_walled_box");
    let scene = elastic_scene(&dir, "dense_box", "");
    let run = lammps_run(&lmp, &scene, &dir, 10, 1);
    let sim = scene.build(1).unwrap();
    let on_walls = sim.state.wall_contacts.iter().filter(|c| c.state.touching).count();
    assert!(on_walls > 50, "{on_walls} grain–wall contacts: the test must load the walls");
    let (_, df, dx, f_max) = agree_step_by_step(sim, &run, 10, 1e-9);
    eprintln!(
        "walled box, {on_walls} grains on walls, steps 1–10: largest force difference {df:.2e} F (F = {f_max:.4e} N), position {dx:.2e} r"
    );
}

/// A platen: the walled box with its top wall driven down at 5 mm/s (exported as a moving
/// `region plane`, whose velocity LAMMPS differentiates from its displacement each step) and
/// gravity on (`fix gravity`). The grains' contact velocities include the wall's, so this
/// checks the platen's motion and its velocity in the laws; tolerance as the walled box's.
#[test]
fn lammps_drives_a_platen_as_shearlab_does() {
    let Some(lmp) = lammps_or_skip() else { return };
    let dir = fresh_dir("lammps_platen");
    let scene = elastic_scene(&dir, "dense_box", "");
    let mut state = scene.build(1).unwrap().state;
    let top = state
        .walls
        .iter()
        .position(|w| w.position.z > 0.0 && matches!(w.shape, shearlab::dem::WallShape::HalfSpace { normal } if normal.z < 0.0))
        .expect("a top wall");
    state.walls[top].velocity = nalgebra::Vector3::new(0.0, 0.0, -5e-3);
    state.gravity = nalgebra::Vector3::new(0.0, 0.0, -9.81);
    let run = lammps_run_from(&lmp, &scene, Some(state.clone()), &dir, 10, 1);
    let sim = Simulation::new(state, 1).unwrap();
    let on_top = sim.state.wall_contacts.iter().filter(|c| c.state.touching && c.wall as usize == top).count();
    assert!(on_top > 5, "{on_top} grains on the platen");
    let (_, df, dx, f_max) = agree_step_by_step(sim, &run, 10, 1e-9);
    eprintln!(
        "platen at 5 mm/s with gravity, {on_top} grains on it, steps 1–10: largest force difference {df:.2e} F (F = {f_max:.4e} N), position {dx:.2e} r"
    );
}

/// Rolling resistance (4.20)–(4.24) against LAMMPS' `rolling sds`, on the peers' packing with
/// c_s = 0.5 and K_n^lin = 1 000 N/m (K_ϕ = K_n^lin (c_s r_ij)²/4, cap ζ f_n c_s r_ij/4, ζ = 2.1):
/// the exporter's k_roll = K_n^lin c_s², μ_roll = ζ c_s/2 give the same moment.
///
/// The grains start without spin, so the rolling springs are born at step 2 (ϕ = ω Δt with
/// the first spin) and carried into a rotated tangent plane from step 3 on. There the codes
/// part at second order: shearlab carries the spring as a rotation ϕ_r (4.24), LAMMPS as the
/// displacement R_eff ϕ_r × n, and projecting one or the other onto the new tangent plane
/// agrees to first order in the normal's turn ε per step only (ε ≈ 3e-4 here: moments part by
/// ε² ≈ 1e-7 of themselves at step 3, measured). So the torques are compared at step 2, where
/// the moments exist and nothing has been rotated yet, with the pair test's tolerance (1e-9 of
/// the largest contact force times the largest radius), as are the forces and positions of
/// steps 1 and 2.
#[test]
fn lammps_rolls_the_peer_packing_as_shearlab_does() {
    let Some(lmp) = lammps_or_skip() else { return };
    let dir = fresh_dir("lammps_rolling");
    let scene = elastic_scene(&dir, "peer_packing", ", rolling_shape: 0.5, linear_stiffness: 1000");
    let run = lammps_run(&lmp, &scene, &dir, 10, 1);
    let (mut sim, df, dx, f_max) = agree_step_by_step(scene.build(1).unwrap(), &run, 2, 1e-9);
    let rolling = sim.state.pair_rolling.iter().filter(|r| r.moment.norm() > 0.0).count();
    assert!(rolling > 1000, "{rolling} contacts carry a rolling moment at step 2");
    let theirs = read_state(&state_file(&run, 2)).unwrap();
    let r_max = sim.state.particles.radius.iter().cloned().fold(0.0, f64::max);
    let gap = largest_difference(&theirs.particles.torque, &sim.state.particles.torque) / (f_max * r_max);
    assert!(gap <= 1e-9, "torques at step 2 differ by {gap:e} F r_max");
    sim.run_steps(8).unwrap();
    let theirs = read_state(&state_file(&run, 10)).unwrap();
    let p = &theirs.particles;
    let gap_10 = largest_difference(&p.torque, &sim.state.particles.torque) / (f_max * r_max);
    let force_10 = largest_difference(&p.force, &sim.state.particles.force) / f_max;
    eprintln!(
        "rolling, {rolling} contacts with a moment: steps 1–2 forces within {df:.2e} F (F = {f_max:.4e} N), positions {dx:.2e} r, torques {gap:.2e} F r_max; at step 10 (second-order spring transport, not asserted) forces {force_10:.2e} F, torques {gap_10:.2e} F r_max"
    );
}

/// `shearlab import lammps` on a truncated dump: an error naming the file and line, exit code
/// non-zero, and nothing written (the states of the good frames before it included).
#[test]
fn a_truncated_dump_is_refused_with_its_file_and_line_and_nothing_is_written() {
    let dir = fresh_dir("lammps_truncated_dump");
    let frame = |step: u64, atoms: usize| {
        let mut f = format!(
            "ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS pp pp pp\n0 1e-2\n0 1e-2\n0 1e-2\nITEM: ATOMS id type radius mass x y z vx vy vz\n"
        );
        for k in 0..atoms {
            f.push_str(&format!("{} 1 1e-3 1e-5 {:e} 5e-3 5e-3 0 0 0\n", k + 1, 2e-3 + 3e-3 * k as f64));
        }
        f
    };
    let good = dir.join("atoms.0.dump");
    let bad = dir.join("atoms.100.dump");
    std::fs::write(&good, frame(0, 2)).unwrap();
    std::fs::write(&bad, frame(100, 1)).unwrap();
    let out = dir.join("run");
    let run = Command::new(env!("CARGO_BIN_EXE_shearlab"))
        .args(["import", "lammps"])
        .arg(&good)
        .arg(&bad)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(stderr.contains(&format!("{}:10:", bad.display())) && stderr.contains("truncated"), "{stderr}");
    assert!(!out.join("states").exists(), "a state was written before the fault was found");
    // The good frame alone imports.
    let run = Command::new(env!("CARGO_BIN_EXE_shearlab")).args(["import", "lammps"]).arg(&good).arg("--out").arg(&out).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert_eq!(read_state(&state_file(&out, 0)).unwrap().particles.len(), 2);
}
