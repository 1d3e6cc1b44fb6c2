//! The experiment scenes on their reduced variants (SCENES.md; issue #3): a membrane-confined
//! specimen carries the confining pressure, and a bonded cylinder fails in compression along a
//! band of broken bonds that is absent before the peak; homogenised over REVs on that failed
//! state (HOMOGENISATION.md §7, issue #4), ||⟨T_M − T⟩||/||⟨T⟩||, |axl⟨T⟩|/||⟨T⟩|| and ||⟨M̄⟩||
//! of the band REVs shrink from d_R/d50 = 2.5 to 6 (the same run: no second experiment); an
//! unbonded biaxial specimen loaded to 6 % strain is localised in its rotations, its frictional
//! dissipation and its local shear strain (its peak comes at ~0.05 % strain: the onset after
//! the peak is not what is checked). The band's inclination is asserted on the full-size specimen
//! with rolling resistance, between the Roscoe and Coulomb angles of the friction and dilatancy
//! it mobilises (issue #12); the reduced specimens, 15–17 d50 wide, band at 15–27°, outside any
//! window, and no inclination is asserted on them.

use std::path::PathBuf;

use bevy::prelude::App;
use nalgebra::{Matrix3, Vector3};
use shearlab::analysis::band::{BandInput, BandParams, BandReport, BandSearch, detect_band, detect_bands};
use shearlab::analysis::homogenisation::{RevRow, rev_rows};
use shearlab::analysis::specimen_band::BandScore;
use shearlab::analysis::study::{Band, Selection, Side};
use shearlab::app::runner::{DemExperiment, DemSimulation, DemStatus, finish_plugins, headless_app};
use shearlab::dem::{SimState, WallShape};
use shearlab::io::scene::Scene;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Loads `scenes/<name>.ron` with its `stages: [...]` list replaced by `stages`.
fn scene_with_stages(name: &str, stages: Option<&str>) -> Scene {
    edited_scene(name, stages, |t| t)
}

/// Table 5.1's normal damping D_n = 100 N·s/m (N·ms/mm) on every material, with implicit
/// dashpots (the explicit step would have to be 8–100× smaller).
fn table_5_1_damping(text: String) -> String {
    let text = text.replace("normal_damping: Restitution(0.5)", "normal_damping: Coefficient(100)");
    let at = text.find("\n    time_step:").expect("scene has a time step");
    let mut text = text;
    text.insert_str(at, "\n    normal_dashpot: Implicit,");
    text
}

fn edited_scene(name: &str, stages: Option<&str>, edit: impl Fn(String) -> String) -> Scene {
    let path = root().join(format!("scenes/{name}.ron"));
    let mut text = edit(std::fs::read_to_string(&path).unwrap());
    if let Some(stages) = stages {
        let a = text.find("    stages: [").unwrap();
        let b = a + text[a..].find("\n    ],").unwrap() + "\n    ],".len();
        text.replace_range(a..b, &format!("    stages: [{stages}],"));
    }
    Scene::parse(&path, text).unwrap_or_else(|e| panic!("{e}"))
}

/// Runs the app to its end on one thread, calling `each` after every tick.
fn run(scene: &Scene, out: &str, each: impl FnMut(&mut App)) -> App {
    run_on(scene, out, 1, each)
}

/// Runs the app to its end on `threads` threads, calling `each` after every tick.
fn run_on(scene: &Scene, out: &str, threads: usize, mut each: impl FnMut(&mut App)) -> App {
    let out = root().join("target/test-out").join(out);
    let _ = std::fs::remove_dir_all(&out);
    let mut app = headless_app(scene, &out, threads, false).unwrap();
    finish_plugins(&mut app);
    loop {
        app.update();
        each(&mut app);
        let status = app.world().resource::<DemStatus>();
        assert!(status.error.is_none(), "{:?}", status.error);
        if status.finished {
            return app;
        }
    }
}

/// Every touching contact seen from a grain: (grain, force on it, branch from its centre to the
/// contact point, whether the partner is a grain of the same material), over grain pairs and
/// half-space walls. Contact point: the middle of the overlap, as in the core.
fn contacts_of(st: &SimState, mat: u16) -> Vec<(usize, Vector3<f64>, Vector3<f64>, bool)> {
    let p = &st.particles;
    let mut out = vec![];
    for c in st.pairs.iter().filter(|c| c.state.touching) {
        let (i, j) = (c.i as usize, c.j as usize);
        let d = p.position[j] - p.position[i];
        let dist = d.norm();
        let n = d / dist;
        let delta = p.radius[i] + p.radius[j] - dist;
        let f_i = c.state.tangential_force - n * c.state.normal_force;
        let internal = p.material[i] == mat && p.material[j] == mat;
        if p.material[i] == mat {
            out.push((i, f_i, n * (p.radius[i] - 0.5 * delta), internal));
        }
        if p.material[j] == mat {
            out.push((j, -f_i, -n * (p.radius[j] - 0.5 * delta), internal));
        }
    }
    for c in st.wall_contacts.iter().filter(|c| c.state.touching && p.material[c.grain as usize] == mat) {
        let g = c.grain as usize;
        let w = &st.walls[c.wall as usize];
        let WallShape::HalfSpace { normal } = w.shape else { continue };
        let n = -normal.normalize();
        let overlap = p.radius[g] - (w.position - p.position[g]).dot(&n);
        out.push((g, c.state.tangential_force - n * c.state.normal_force, n * (p.radius[g] - 0.5 * overlap), false));
    }
    out
}

/// Love–Weber stress of the grains of material `mat`, Pa (compression negative):
/// σ = (1/V) Σ_grains Σ_contacts f ⊗ l with f the force on the grain and l the branch from its
/// centre to the contact point, over grain–grain, grain–membrane and grain–wall contacts.
fn love_weber(st: &SimState, mat: u16, volume: f64) -> Matrix3<f64> {
    contacts_of(st, mat).iter().map(|(_, f, l, _)| f * l.transpose()).sum::<Matrix3<f64>>() / volume
}

/// The boundary form of the same average: (1/V) Σ f ⊗ x_c over the contacts of the grains of
/// `mat` with anything else (membrane nodes, walls), x_c the contact point. In static
/// equilibrium it equals the Love–Weber stress (divergence theorem: Σ_i x_i ⊗ F_i = 0).
fn boundary_stress(st: &SimState, mat: u16, volume: f64) -> Matrix3<f64> {
    let x = &st.particles.position;
    contacts_of(st, mat).iter().filter(|c| !c.3).map(|(g, f, l, _)| f * (x[*g] + l).transpose()).sum::<Matrix3<f64>>() / volume
}

#[test]
fn membrane_confined_specimen_carries_the_confining_pressure() {
    membrane_confined_specimen_at_rest(|t| t, "membrane-confined");
}

#[test]
fn membrane_confined_specimen_carries_the_confining_pressure_with_table_5_1_dashpots() {
    // The same with D_n = 100 N·s/m, implicit: the dashpots at the platens push back with
    // N_c D_n v at the servo's speed (~2 p here), so a servo reading the whole platen force
    // limit-cycled between 0.1 p and 2 p with the grains at rest (measured); it reads the
    // elastic reaction, and the specimen must come to rest at p as with e = 0.5.
    membrane_confined_specimen_at_rest(table_5_1_damping, "membrane-confined-table-5-1");
}

fn membrane_confined_specimen_at_rest(edit: fn(String) -> String, out: &str) {
    // The reduced biaxial specimen, relaxed and confined at p = 0.1 MPa until at rest (servo
    // platens towards the same axial stress). Its Love–Weber stress must then equal what the
    // platens carry axially (z) and, laterally (x), −p times the share of the face whose
    // pressure reaches the grains: the membranes' end rows are clamped to the platens and pass
    // theirs to the platens, so the expectation is −p A_free/(h d), A_free the loaded area of
    // the free nodes. Tolerance 5 %: the membrane's springs carry part of the pressure where
    // it bulges (tension T over curvature 1/R_b: T ~ k ε with ε < 1 % gives < 1 % of p at R_b
    // ~ the specimen width); the volume is taken between the membranes' contact surfaces
    // (node centres ∓ r_m), which the bulge makes uncertain by ~ r_m/w ≈ 2 %.
    // Confinement may take 80 ms: with the Coulomb cap along the trial force (sliding contacts
    // no longer lock) and the force-end restitution, the steady state came at 77 ms of
    // confinement (measured), where the old laws reached it within 40 ms.
    let scene = edited_scene(
        "biaxial_unbonded_small",
        Some(
            "Relax(damping: 50, energy_ratio: 1e-3, max_duration: 5, pressure: 0.1), Confine(pressure: 0.1, damping: 2.0, tolerance: 2e-3, max_duration: 80)",
        ),
        edit,
    );
    let app = run(&scene, out, |_| {});
    let exp = &app.world().resource::<DemExperiment>().0;
    let confine = exp.records.iter().rfind(|r| r.stage == shearlab::lab::experiment::StageKind::Confine).unwrap();
    // At rest: the kinetic energy is a small fraction of the elastic one.
    let ke = confine.figures["kinetic_over_elastic"].as_f64().unwrap();
    assert!(ke < 2e-3, "not at rest after confinement: {:?}", confine.figures);
    let st = &app.world().resource::<DemSimulation>().0.state;
    let p = &st.particles;
    let mean_x = |name: &str| {
        let m = st.membranes.iter().find(|m| m.name == name).unwrap();
        m.nodes.iter().map(|&k| p.position[k as usize].x).sum::<f64>() / m.nodes.len() as f64
    };
    let r_m = p.radius[st.membranes[0].nodes[0] as usize];
    let width = mean_x("membrane_right") - mean_x("membrane_left") - 2.0 * r_m;
    let wall = |name: &str| st.walls.iter().find(|w| w.name == name).unwrap();
    let depth = wall("wall_back").position.y - wall("wall_front").position.y;
    let height = wall("platen_top").position.z - wall("platen_bottom").position.z;
    let sigma = love_weber(st, 0, width * depth * height);
    let pressure = 1e5;
    let free_area: f64 = st
        .membranes
        .iter()
        .map(|m| {
            (1..m.rows - 1).flat_map(|r| (0..m.cols).map(move |c| (r, c))).map(|(r, c)| m.node_area(&p.position, r, c).norm()).sum::<f64>()
        })
        .sum::<f64>()
        / 2.0;
    let lateral = pressure * free_area / (height * depth);
    assert!(lateral > 0.85 * pressure, "the clamped rows take {:.0} % of the face", 100.0 * (1.0 - lateral / pressure));
    // The servo holds the axial stress (platens and the membrane rows clamped to them) near p;
    // the Love–Weber stress must match what the boundary carries.
    let axial = exp.measure(st).axial_stress;
    assert!((axial / pressure - 1.0).abs() < 0.1, "platen stress {axial:e} Pa, servo target {pressure:e} Pa");
    let got = sigma[(0, 0)];
    assert!((got / -lateral - 1.0).abs() < 0.05, "σ_xx = {got:e} Pa, expected −{lateral:e} Pa; σ = {sigma}");
    // Axially the membranes also push where the sheet is inclined (the bulge, and towards the
    // clamped rows), so σ_zz exceeds the platens' stress; it must equal the boundary average of
    // all the loads on the specimen, platens and membranes (equilibrium; 5 % as above).
    let boundary = boundary_stress(st, 0, width * depth * height);
    let (got, expected) = (sigma[(2, 2)], boundary[(2, 2)]);
    assert!((got / expected - 1.0).abs() < 0.05, "σ_zz = {got:e} Pa, boundary average {expected:e} Pa; σ = {sigma}");
    // Every component, shear included: the packing is static, so the grains' average equals the
    // boundary's to the same 5 % of p.
    let worst = (sigma - boundary).abs().max();
    assert!(worst < 0.05 * pressure, "|σ − σ_boundary| reaches {worst:e} Pa; σ = {sigma}, boundary {boundary}");
}

#[test]
fn bonded_cylinder_fails_along_a_band_of_broken_bonds_absent_before_the_peak() {
    // The reduced bonded cylinder (1 200 grains, Table 5.1 binder) in uniaxial compression to
    // 8 % axial strain (the shipped stages: their 30 % stress-drop criterion counts only past
    // twice the peak strain, 8.4 %, so it never ends this run). Localisation measure (src/band.rs):
    // L = (share of the 15 % highest-scoring grains inside the best slab 4 d50 wide) / (share
    // of all grains inside it), score = broken fraction of a grain's initial bonds; random
    // scores give L ≤ 1.3 (band tests, six random specimens), a band is claimed from L ≥ 1.5.
    // Before the peak (at half its strain) almost no bond has broken (< 1 %), so no strip can
    // be marked; the same measure on the rotations must localise more strongly at the failed
    // state than before the peak (below).
    let scene = scene_with_stages("uniaxial_compression_small", None);
    type Snapshot = (f64, Vec<Vector3<f64>>, Vec<Vector3<f64>>, usize);
    let mut snapshots: Vec<Snapshot> = vec![];
    let app = run(&scene, "uniaxial-band", |app| {
        let exp = &app.world().resource::<DemExperiment>().0;
        let st = &app.world().resource::<DemSimulation>().0.state;
        if exp.load_start_step().is_some() && snapshots.last().is_none_or(|s| exp.last().axial_strain > s.0 + 0.002) {
            snapshots.push((exp.last().axial_strain, exp.rotation_since_load(st), st.particles.position.clone(), st.bonds.broken.len()));
        }
    });
    let exp = &app.world().resource::<DemExperiment>().0;
    let st = &app.world().resource::<DemSimulation>().0.state;
    let (peak, peak_strain) = exp.peak;
    let last = exp.last();
    assert!(peak > 0.0 && last.axial_stress < 0.5 * peak, "no softening: peak {peak:e} Pa, final {:e} Pa", last.axial_stress);
    let total = st.bonds.bonds.len() + st.bonds.broken.len();
    assert!(st.bonds.broken.len() > total / 20, "only {} of {total} bonds broke", st.bonds.broken.len());
    let p = &st.particles;
    let stayed = exp.with_specimen(st);
    let include: Vec<bool> = (0..p.len()).map(|i| p.motion[i].is_free() && stayed[i]).collect();
    let broken: Vec<f64> = (0..p.len()).map(|i| st.bonds.broken_fraction(i)).collect();
    let rotation = exp.rotation_since_load(st);
    let params = BandParams::default();
    let input =
        BandInput { positions: &p.position, rotations: &rotation, radii: &p.radius, include: Some(&include), indicator: Some(&broken) };
    let end = detect_band(&input, &params).unwrap();
    assert!(end.localisation.localised, "broken bonds not in a band: {:?}", end.localisation);
    let before = snapshots.iter().rev().find(|s| s.0 <= 0.5 * peak_strain).expect("a snapshot before the peak");
    assert!(before.3 < total / 100, "{} bonds broken at strain {} (peak at {peak_strain})", before.3, before.0);
    let input = BandInput { positions: &before.2, rotations: &before.1, radii: &p.radius, include: Some(&include), indicator: None };
    // The detection itself must succeed (issue #16: an `if let Ok` let a failed detection pass
    // as "no band").
    let r = detect_band(&input, &params).unwrap_or_else(|e| panic!("no band detection before the peak (strain {}): {e}", before.0));
    // The rotations before the peak are not asserted band-free: at the proven step (Auto(0.9))
    // the 15 % largest rotations at 1.8 % strain (≤ 0.014 rad) concentrate in a near-vertical
    // slab (75°) at L = 2.0, 3.2 σ above the null, and excluding one to three d50 of the free
    // lateral surface leaves L = 1.6–2.0 at 2.4–2.8 σ; at the former step, 1.81 × the bound,
    // the same measure stayed below 1.5. What is asserted is that the band forms through the
    // peak: the rotations' localisation at the failed state exceeds that before the peak by more
    // than twice the standard error of the difference, σ = √(σ_before² + σ_end²) (each σ is the
    // ratio's standard error under the null, `Localisation::sigma`).
    let rot_input = BandInput { positions: &p.position, rotations: &rotation, radii: &p.radius, include: Some(&include), indicator: None };
    let rot_end = detect_band(&rot_input, &params).unwrap();
    let (lb, le) = (&r.localisation, &rot_end.localisation);
    let sigma = lb.sigma.hypot(le.sigma);
    eprintln!(
        "rotations' localisation before the peak (strain {:.4}): L = {:.2} ± {:.2} at {:.1}°; at the failed state: L = {:.2} ± {:.2} at {:.1}°",
        before.0, lb.ratio, lb.sigma, r.inclination_deg, le.ratio, le.sigma, rot_end.inclination_deg
    );
    assert!(
        le.localised && le.ratio - lb.ratio > 2.0 * sigma,
        "the rotations do not localise through the peak: L = {:.2} before (strain {:.4}), {:.2} after, σ of the difference {sigma:.2}",
        lb.ratio,
        before.0,
        le.ratio
    );
    // The same failed state, homogenised: the indicators of the band REVs shrink with the REV
    // size (HOMOGENISATION.md §7; thesis §6.2, Figs 6.6–6.7). Reference: the
    // state the experiment saved at the start of loading. What this asserts is the shrinkage
    // only, which any boundary average over more grains shows; that the indicators concentrate
    // in the band is printed, not asserted (within the REVs' scatter on this specimen). The
    // band's inclination is asserted at the peak, below.
    let out = root().join("target/test-out/uniaxial-band");
    // The record's band at the peak is that of the state at the specimen's peak row: the
    // largest loading row of experiment.csv past the drive's start-up (`specimen_peak`), not the
    // final state's (this cylinder shatters within a row of its peak).
    let record = shearlab::io::experiment_files::ExperimentSummary::read(&out).unwrap();
    let rows = shearlab::io::experiment_files::read_experiment_rows(&out).unwrap();
    let peak_row = rows
        .iter()
        .filter(|r| matches!(r.stage.as_str(), "load" | "done") && r.axial_strain >= shearlab::lab::experiment::START_STRAIN)
        .max_by(|a, b| a.axial_stress.total_cmp(&b.axial_stress))
        .expect("loading rows");
    let Some(shearlab::io::experiment_files::BandOutcome::Found(at_peak)) = &record.band_at_peak else {
        panic!("no band at the peak in the record: {:?}", record.band_at_peak)
    };
    assert_eq!(at_peak.step, peak_row.step, "band at the peak analysed at step {}, the peak row is at {}", at_peak.step, peak_row.step);
    assert!(at_peak.step < st.step && at_peak.detected_from.contains("broken"), "{at_peak:?}");
    // Thesis §5.2: "a primary shear-band under 45° evolves at the peak load". On one cylinder
    // that angle is a draw from a wide distribution: over 22 seeds of this specimen (README, "The
    // bonded cylinder over 22 seeds") the band of the broken bonds at the peak row lies at
    // 42.5° in the mean, standard error 3.2° (the thesis's 45° inside the mean's 95 % interval),
    // standard deviation σ = 15.1° from one seed to the next. The tolerance for one cylinder is
    // therefore 2σ: if cylinders scatter normally about 45°, 45° ± 30.2° holds one of them with
    // ≈ 95 % probability (21 of the 22 measured seeds lie inside). It excludes a near-horizontal
    // slab (spalling, under 15°) and an axial split (over 75°); it cannot tell the peak's band from the remains'
    // after the cascade (23° in the mean): the step assertion above does that.
    const THESIS_DEG: f64 = 45.0;
    const SEED_SIGMA_DEG: f64 = 15.1;
    assert!(
        (at_peak.inclination_deg - THESIS_DEG).abs() <= 2.0 * SEED_SIGMA_DEG,
        "band of broken bonds at the peak at {:.1}°, outside the thesis's {THESIS_DEG}° ± 2σ ({SEED_SIGMA_DEG}° over 22 seeds)",
        at_peak.inclination_deg
    );
    // Thesis §5.2: the bonds in the band "successively fail until the specimen is fully
    // separated" (Fig 5.3, point 2). Read from the bonds themselves (`analysis::pieces`): at the
    // peak one piece still joins the driven top and bottom layers; at the failed state no piece
    // does.
    let Some(shearlab::io::experiment_files::BandOutcome::Found(at_end)) = &record.band else {
        panic!("no band of the final state in the record: {:?}", record.band)
    };
    let (pieces_peak, pieces_end) =
        (at_peak.pieces.as_ref().expect("pieces at the peak"), at_end.pieces.as_ref().expect("pieces at the end"));
    assert_eq!(pieces_peak.ends_joined, Some(true), "the ends already apart at the peak: {pieces_peak:?}");
    assert_eq!(pieces_end.ends_joined, Some(false), "the failed cylinder still joins its ends: {pieces_end:?}");
    let (top, bottom) = (pieces_end.top.as_ref().unwrap(), pieces_end.bottom.as_ref().unwrap());
    eprintln!(
        "bonded cylinder: {} pieces at the end (largest {:?}, {} loose grains); the top piece came away along {:.1}° (rms {:.2} d50), the bottom one along {:.1}° (rms {:.2} d50)",
        pieces_end.count,
        pieces_end.largest,
        pieces_end.loose,
        top.inclination_deg,
        top.rms_m / record.d50_m,
        bottom.inclination_deg,
        bottom.rms_m / record.d50_m
    );
    eprintln!(
        "bonded cylinder: band at the peak (strain {:.4}) {:.1}°, L = {:.2}; at the end {:.1}°",
        peak_row.axial_strain, at_peak.inclination_deg, at_peak.localisation.ratio, end.inclination_deg
    );
    let step0 = exp.load_start_step().expect("loading started");
    let path = shearlab::io::run_files::state_file(&out, step0);
    let reference: SimState = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    band_indicators_shrink_with_the_rev_size(&reference, st, &end);
}

#[test]
fn unbonded_biaxial_localises_by_six_percent_strain_in_rotations_dissipation_and_strain() {
    // The reduced unbonded biaxial specimen (1 400 grains, ~17 d50 wide, smooth walls in depth,
    // membranes at 0.1 MPa) loaded to 6 % axial strain (the thesis reads its band at 5 %,
    // Fig 5.9). Localisation measure (src/band.rs, as for the bonded cylinder): L = (share of
    // the 15 % highest-scoring grains inside the best slab 4 d50 wide, about a quarter of the
    // specimen's width) / (share of all grains inside it); random scores give L ≤ 1.3 over six
    // random specimens and (L − 1)/σ of 1–3 over thirty seeds, a band is claimed from L ≥ 1.5.
    // After the peak both the rotations since the start of loading and the frictional
    // dissipation since then (Fig 5.7) must claim a band.
    let stages = "
        Relax(damping: 50, energy_ratio: 1e-3, max_duration: 5, pressure: 0.1),
        Confine(pressure: 0.1, damping: 2.0, tolerance: 2e-3, max_duration: 15, frictionless: true),
        Confine(pressure: 0.1, damping: 2.0, tolerance: 2e-3, max_duration: 20),
        Load(strain_rate: 0.0016, until_strain: 0.06),";
    let scene = scene_with_stages("biaxial_unbonded_small", Some(stages));
    type Snapshot = (f64, Vec<Vector3<f64>>, Vec<Vector3<f64>>);
    let mut snapshots: Vec<Snapshot> = vec![];
    let mut load_start: Option<SimState> = None;
    let app = run(&scene, "biaxial-unbonded-band", |app| {
        let exp = &app.world().resource::<DemExperiment>().0;
        let st = &app.world().resource::<DemSimulation>().0.state;
        if exp.load_start_step().is_some() {
            load_start.get_or_insert_with(|| st.clone());
            if snapshots.last().is_none_or(|s| exp.last().axial_strain > s.0 + 0.002) {
                snapshots.push((exp.last().axial_strain, exp.rotation_since_load(st), st.particles.position.clone()));
            }
        }
    });
    let exp = &app.world().resource::<DemExperiment>().0;
    let st = &app.world().resource::<DemSimulation>().0.state;
    let (peak, peak_strain) = exp.peak;
    let last = exp.last();
    // The peak comes at ~0.05 % strain on this specimen (see the end of this test), so the run
    // is past it from the start: this checks only that the run went on well beyond it. Hence
    // the name (issue #16: it was "localises_after_the_peak", which any state at 6 % is): the
    // claim is localisation at the end, on three markers, not its onset after the peak.
    assert!(peak_strain < 0.5 * last.axial_strain, "peak at strain {peak_strain}, the run ends at {}", last.axial_strain);
    assert!(last.axial_stress < 0.95 * peak, "no softening: peak {peak:e} Pa, final {:e} Pa", last.axial_stress);
    let p = &st.particles;
    // Grains within 2 d50 of the platens or the membranes (the x and z extent of the specimen
    // now) do not vote: against the rigid platens and the membrane nodes they rotate from the
    // first strain increment (measured: L ≈ 2 on the rotations already at 0.3 % strain, in a
    // slab along a platen), a boundary layer, not a band.
    let include = shearlab::analysis::specimen_band::voting_grains(st, 0, true, 2.0);
    // Rotations and dissipation since the first output of the loading stage (as `shearlab band`
    // measures them from a saved state).
    let reference = load_start.expect("loading started");
    let rotation: Vec<Vector3<f64>> = (0..p.len()).map(|i| p.rotation[i] - reference.particles.rotation[i]).collect();
    let d0 = &reference.particles.dissipated;
    let dissipation: Vec<f64> = (0..p.len()).map(|i| (p.dissipated[i] - d0[i]) / p.radius[i].powi(3)).collect();
    let params = BandParams { search: BandSearch::PlaneStrain, ..BandParams::default() };
    let on = |indicator: Option<&[f64]>| {
        let input = BandInput { positions: &p.position, rotations: &rotation, radii: &p.radius, include: Some(&include), indicator };
        detect_band(&input, &params).unwrap()
    };
    let by_rotation = on(None);
    let by_dissipation = on(Some(&dissipation));
    eprintln!(
        "unbonded band: rotations L {:.2}, {:.1}°, FWHM {:?} d50; dissipation L {:.2}, {:.1}°",
        by_rotation.localisation.ratio,
        by_rotation.inclination_deg,
        by_rotation.width.as_ref().map(|w| w.fwhm_d50),
        by_dissipation.localisation.ratio,
        by_dissipation.inclination_deg
    );
    assert!(by_rotation.localisation.localised, "rotations not in a band: {:?}", by_rotation.localisation);
    assert!(by_dissipation.localisation.localised, "dissipation not in a band: {:?}", by_dissipation.localisation);
    // `shearlab band --score rotation --boundary-d50 2` is this measure, as the conjugate pair
    // it reports: its first band is `detect_bands`' (which refines each band without the grains
    // near the other, so it equals `detect_band`'s only where one band is found).
    let out = root().join("target/test-out/biaxial-unbonded-band/band_cli");
    let (summary, _) = shearlab::io::band_files::analyse_band(&reference, st, 0, true, &out, BandScore::Rotation, 2.0).unwrap();
    let input = BandInput { positions: &p.position, rotations: &rotation, radii: &p.radius, include: Some(&include), indicator: None };
    let pair = detect_bands(&input, &params, shearlab::analysis::specimen_band::MAX_BANDS).unwrap();
    assert_eq!(summary.localisation.ratio, pair[0].localisation.ratio, "{summary:?}");
    assert_eq!(summary.more_bands.len() + 1, pair.len(), "{summary:?}");
    // The run's own record: the band on the local shear strain (the default marker of an
    // unbonded specimen) is localised too, and the friction and dilatancy at the peak are those
    // of a dense frictional packing: 0 < ψ < φ (Rowe's stress–dilatancy: a positive critical-
    // state friction angle; measured φ ≈ 20°, ψ ≈ 9° on this specimen).
    let record = shearlab::io::experiment_files::ExperimentSummary::read(&root().join("target/test-out/biaxial-unbonded-band")).unwrap();
    let Some(shearlab::io::experiment_files::BandOutcome::Found(band)) = &record.band else {
        panic!("no band in the record: {:?}", record.band)
    };
    assert!(band.localisation.localised && band.detected_from.contains("strain"), "{band:?}");
    let angles = record.angles.expect("a confined test has strength angles");
    assert!(0.0 < angles.dilatancy_deg && angles.dilatancy_deg < angles.friction_deg && angles.friction_deg < 45.0, "{angles:?}");
    // Not asserted: the inclination. The Roscoe–Coulomb window of this run is ≈ 49–55°; this
    // reduced specimen (15 d50 wide) puts its bands at 15–27° on every marker (README,
    // "Band inclinations"), the full one at 37–45°.
    let more: Vec<f64> = band.more_bands.iter().map(|b| b.inclination_deg).collect();
    eprintln!(
        "strain bands at {:.1}° and {more:?}; φ {:.1}°, ψ {:.1}°: Roscoe {:.1}°, Coulomb {:.1}°",
        band.inclination_deg, angles.friction_deg, angles.dilatancy_deg, angles.roscoe_deg, angles.coulomb_deg
    );
    // Not asserted: the same measure before the peak. This specimen reaches its peak at ~0.05 %
    // strain (σ₁/σ₃ ≈ 2.2 right after the elastic step, then a plateau to ~1.5 %), and its
    // rotations since loading score L ≈ 1.8 already at the first row (printed below), 1.74 with
    // the grains of fewer than 4 contacts left out. Confined at 1 MPa it hardens to a peak at
    // ~2 %, yet its rotations score L 1.7–2.3 in inclined slabs (43–58°) from 0.1 % on: the
    // rotations concentrate in strips during hardening, before the stress peak. With Table
    // 5.1's damping (D_n = 100 N·s/m, implicit) the peak moves to 0.47 % and the rotations
    // score 1.70–1.77 before it (README, "Damping at Table 5.1"). The contrast before/after
    // the peak is asserted on the bonded cylinder, whose broken bonds are zero before it.
    for s in snapshots.iter().step_by(10) {
        let input = BandInput { positions: &s.2, rotations: &s.1, radii: &p.radius, include: Some(&include), indicator: None };
        if let Ok(r) = detect_band(&input, &params) {
            eprintln!("strain {:.4}: rotations L {:.2} at {:.1}°", s.0, r.localisation.ratio, r.inclination_deg);
        }
    }
}

/// Mean and standard error of the mean of `v` (n ≥ 2).
fn mean_and_error(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

/// REVs a side of the band in [`band_indicators_shrink_with_the_rev_size`]: 20, not the 10 the
/// study commands default to. With 10, the first indicator's paired log ratio came out 0.65–0.72
/// ± 0.12–0.18 at the former fixed step, 0.44 ± 0.18 at `Auto(0.9)`, and 0.20 ± 0.24 on the next
/// trajectory (the same scene after the automatic step's between-row check changed its bits):
/// one realisation's 10 REVs do not carry the claim; the criterion (2 standard errors) stays.
const REVS_A_SIDE: usize = 20;

/// The REV indicators of thesis chapter 6 on the failed bonded cylinder (`current`, band `end`),
/// kinematics from `reference`.
///
/// REVs: 10 centres inside the band (the slab between its half-maximum edges) and 10 outside
/// it (more than 1.5 widths from its centre plane), evenly spread among the grains that move
/// freely and stayed with the specimen (`study::select_centres`: fragments ejected at the failure
/// fly off by ~0.1 m and would otherwise be picked and stretch the bounding box), d_R/2 at the
/// smallest size from those grains' bounding box. d50: the grains' median diameter by count
/// (`homogenisation::d50`, the one d50 of every output; 0.277 mm here, the specimen ~9.4 d50
/// wide, the band's FWHM ~3.2 of these d50). Sizes d_R/d50 = 2.5 (7–9 grains per REV), 4 and 6
/// (~60–70 grains; larger REVs would span the ~14 d50 high free part of the specimen).
///
/// Indicators: ||⟨T_M − T⟩|| (micromorphic stress difference, Figs 6.6–6.7) and |axl⟨T⟩| (the
/// skew-symmetric Cauchy stress, Fig 6.7), each divided by ||⟨T⟩|| of the same REV, and
/// ||⟨M̄⟩|| (couple stress, Fig 6.8). Why normalised: every (1/V_R) Σ_∂R average shares the hull
/// volume V_R of the centres, which underestimates the REV's volume most for the smallest,
/// sliver-like REVs (hull quality 0.1–0.4 at 2.5 d50), so ||⟨T⟩|| itself falls ~3× from 2.5 to
/// 6 d50; the ratio removes that common factor and the stress level of each REV, leaving the
/// size effect of the fluctuations. The couple stress is kept raw, as §7 states it: relative
/// to ||⟨T⟩|| d50 it does not shrink on this specimen (see below).
///
/// Thresholds: statistical, from the REVs themselves, no factor fitted to a run. A fluctuation
/// of the grain-scale loads averaged over the N_b ∝ (d_R/d50)² boundary grains falls like
/// 1/√N_b ∝ d50/d_R, a factor 2.4 from 2.5 to 6 d50 (e^0.88). The claim asserted is that the
/// band REVs shrink at all, beyond their scatter: the paired log ratio ln(q(2.5)/q(6)) over the
/// band REVs that have averages at every size has a mean above 2 standard errors (one-sided
/// ~96 % with 8–9 degrees of freedom). Measured: 0.72 ± 0.18 (||⟨T_M − T⟩||/||⟨T⟩||),
/// 0.82 ± 0.31 (|axl⟨T⟩|/||⟨T⟩||), 1.02 ± 0.29 (||⟨M̄⟩||), i.e. 2.1×, 2.3×, 2.8×, near the
/// 1/√N_b scaling (a later run: 0.65 ± 0.12 for the first). Concentration in the band is
/// printed, not asserted: on this small specimen it is within the REVs' scatter (band vs
/// outside ||⟨T_M − T⟩||/||⟨T⟩|| at 2.5 d50: 0.80 vs 0.59 in one run, ~1.1 combined standard
/// errors; 0.71 vs 0.99 after the loading ramp changed the trajectory; |axl⟨T⟩|/||⟨T⟩||
/// 1.4×, 0.7 standard errors; ||⟨M̄⟩|| 0.8×). At `Auto(0.9)` with 20 REVs: 0.38 ± 0.16, 1.13 ± 0.21,
/// 1.47 ± 0.37. The [`REVS_A_SIDE`] REVs a side are the first candidates whose REVs have averages
/// at every size (inside) or at 2.5 d50 (outside), as the study commands pick them.
fn band_indicators_shrink_with_the_rev_size(reference: &SimState, current: &SimState, end: &BandReport) {
    let d50 = shearlab::analysis::homogenisation::d50(reference);
    let band = match &end.width {
        Some(w) => Band::new(end.normal, end.offset_m + 0.5 * (w.lower_m + w.upper_m), w.upper_m - w.lower_m),
        None => Band::new(end.normal, end.offset_m, end.slab_width_m),
    }
    .unwrap();
    let sizes = [2.5, 4.0, 6.0];
    let diameters: Vec<f64> = sizes.iter().map(|r| r * d50).collect();
    // As `shearlab study sweep` does: a candidate whose REV has no averages at some size (too
    // few grains within d_R/2 around a large grain, a hull without volume) gives way to the
    // next, so the paired statistic has all of them.
    let inside = Selection::pick(reference, current, &band, Side::Inside, REVS_A_SIDE, &diameters, &[current]);
    let outside = Selection::pick(reference, current, &band, Side::Outside, REVS_A_SIDE, &diameters[..1], &[current]);
    assert!(
        inside.centres.len() == REVS_A_SIDE && outside.centres.len() == REVS_A_SIDE,
        "REV centres: {} inside ({} candidates), {} outside ({}) the band {band:?}",
        inside.centres.len(),
        inside.candidates,
        outside.centres.len(),
        outside.candidates
    );
    eprintln!("REVs without averages replaced: {} inside, {} outside", inside.failed.len(), outside.failed.len());
    let (inside, outside) = (inside.centres, outside.centres);
    let rows: Vec<Vec<RevRow>> = diameters.iter().map(|&d| rev_rows(reference, current, &inside, d)).collect();
    let rows_out = rev_rows(reference, current, &outside, diameters[0]);
    let ok_out: Vec<&RevRow> = rows_out.iter().filter(|r| r.is_ok()).collect();
    let paired: Vec<usize> = (0..inside.len()).filter(|&k| rows.iter().all(|rs| rs[k].is_ok())).collect();
    type Get = fn(&RevRow) -> f64;
    let indicators: [(&str, Get); 3] = [
        ("||<T_M - T>||/||<T>||", |r| r.stress_difference / r.cauchy),
        ("|axl<T>|/||<T>||", |r| r.cauchy_skew / r.cauchy),
        ("||<M>|| (N/m)", |r| r.couple),
    ];
    for (name, get) in indicators.iter() {
        let band_means: Vec<f64> =
            rows.iter().map(|rs| mean_and_error(&paired.iter().map(|&i| get(&rs[i])).collect::<Vec<_>>()).0).collect();
        let (out_mean, _) = mean_and_error(&ok_out.iter().map(|r| get(r)).collect::<Vec<_>>());
        let logs: Vec<f64> = paired.iter().map(|&i| (get(&rows[0][i]) / get(&rows[2][i])).ln()).collect();
        let (shrink, error) = mean_and_error(&logs);
        eprintln!(
            "{name}: band mean at d_R/d50 = {sizes:?}: {band_means:.3?}, outside at {}: {out_mean:.3e}; ln(q(2.5)/q(6)) = {shrink:.2} ± {error:.2} over {} REVs",
            sizes[0],
            paired.len()
        );
        assert!(
            shrink > 2.0 * error,
            "{name} does not shrink in the band from 2.5 to 6 d50: ln ratio {shrink:.3} ± {error:.3}; band means {band_means:?}"
        );
    }
}

#[test]
fn sliding_ends_follow_the_platens_along_the_axis_and_move_across_it() {
    // `ends: Sliding` on the reduced biaxial specimen, relaxed briefly and loaded to 0.5 %
    // at 10 1/s (fast: the ends must move, not the specimen be quasi-static), a row every
    // 20 µs (25 rows in the load). Every row, each
    // membrane end-row node moves along z exactly with its platen (the drive prescribes that
    // component; no force may change it), and across z it moves with the specimen: the end
    // rows' nodes travel in x, where `Clamped` holds them exactly (also checked, same run
    // length).
    let stages = "Relax(damping: 50, energy_ratio: 1e-3, max_duration: 1, pressure: 0.1), Load(strain_rate: 0.01, until_strain: 0.005)";
    let end_rows = |st: &SimState| -> Vec<(usize, bool)> {
        st.membranes.iter().flat_map(|m| [false, true].into_iter().flat_map(move |top| m.end_row(top).map(move |k| (k, top)))).collect()
    };
    let mut travel = [0.0f64; 2];
    for (k, ends) in ["Clamped", "Sliding"].into_iter().enumerate() {
        let scene = edited_scene("biaxial_unbonded_small", Some(stages), |t| {
            t.replace("        membrane: (material:", &format!("        ends: {ends},\n        membrane: (material:"))
                .replace("output_interval: 1.0", "output_interval: 0.02")
        });
        let mut start: Option<Vec<f64>> = None;
        let _ = run(&scene, &format!("sliding-ends-{ends}"), |app| {
            let exp = &app.world().resource::<DemExperiment>().0;
            let st = &app.world().resource::<DemSimulation>().0.state;
            if exp.stage().map(|s| s.kind()) != Some(shearlab::lab::experiment::StageKind::Load) {
                return;
            }
            let p = &st.particles;
            let platen =
                |top: bool| st.walls.iter().find(|w| w.name == if top { "platen_top" } else { "platen_bottom" }).unwrap().velocity.z;
            for (i, top) in end_rows(st) {
                // To the rounding of replacing one component (a few ulp).
                let (v, w) = (p.velocity[i].z, platen(top));
                assert!(
                    (v - w).abs() <= 4.0 * f64::EPSILON * w.abs(),
                    "{ends}: end-row node {i} at step {} moves at {v} m/s along z, its platen at {w}",
                    st.step
                );
            }
            let x: Vec<f64> = end_rows(st).iter().map(|&(i, _)| p.position[i].x).collect();
            let x0 = start.get_or_insert_with(|| x.clone());
            travel[k] = x.iter().zip(x0.iter()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        });
    }
    eprintln!("end rows' largest x travel: clamped {:e} m, sliding {:e} m", travel[0], travel[1]);
    assert_eq!(travel[0], 0.0, "clamped end rows moved across the axis");
    // A node's travel above 1 % of its radius (1e-6 m): what a clamp would not let through.
    assert!(travel[1] > 1e-6, "sliding end rows did not move across the axis: {:e} m", travel[1]);
}

#[test]
fn full_size_rolling_specimen_bands_in_the_window_of_its_mobilised_angles() {
    // The full plane-strain specimen (6 720 grains, 7 mm ≈ 25 d50 wide) with rolling
    // resistance c_s = 1.5, loaded to 10 % (`scenes/rolling_cs1_5_soft.ron`: rolling_cs1_5 with
    // its contacts 100× softer, stiffness level κ = 3.4·10⁴, in the rigid-grain regime; see the
    // scene). The band of the run's record (local shear strain since loading, 2 d50 boundary
    // layer out) must lie between Roscoe's 45° + ψ/2 and Coulomb's 45° + φ/2 of the friction
    // and dilatancy this run mobilises where the band is read, over its last 1 % of strain
    // (`experiment.json`'s `angles_at_end`): once localised, the specimen deforms in its band,
    // and these are the band's own angles. Not the peak's: the band forms at 45–49° and stays
    // there while ψ falls from 16° at the peak to ~5–7°, so the peak's Roscoe angle (53°) lies
    // 4–8° above every full-size band measured (README, "Band inclinations").
    //
    // Tolerance, a resolution: the band's centre plane is fixed where it meets the two
    // membranes, and on a specimen of grains each of those places is known to about one grain
    // diameter (which row of grains the band's edge passes). One d50 either way at the two ends,
    // opposite in sense, over the band's run L = W / cos θ across a specimen of width W, tilts
    // the plane by δ = atan(2 d50 cos θ / W): 3.0° at θ = 48°, W = 25 d50. Measured against it
    // (README): band − Roscoe(at 10 %) over seven full-size runs with rolling resistance (c_s
    // 0.5, 1.0, twice 1.5, 1.5 with K_n/10, this scene on seeds 7 and 8) −1.9 to +4.8°; outside
    // it at c_s = 0 (−4.4°), the Hertz specimen without rolling resistance (−10.7°) and a
    // specimen 20 d50 wide (−2.9, −6.2°).
    let scene = scene_with_stages("rolling_cs1_5_soft", None);
    let app = run_on(&scene, "rolling-soft-band", 2, |_| {});
    let exp = &app.world().resource::<DemExperiment>().0;
    let st = &app.world().resource::<DemSimulation>().0.state;
    let last = exp.last();
    assert!(last.axial_strain > 0.099, "the run ended at strain {}", last.axial_strain);
    let record = shearlab::io::experiment_files::ExperimentSummary::read(&root().join("target/test-out/rolling-soft-band")).unwrap();
    let Some(shearlab::io::experiment_files::BandOutcome::Found(band)) = &record.band else {
        panic!("no band in the record: {:?}", record.band)
    };
    assert!(band.localisation.localised && band.detected_from.contains("strain"), "{band:?}");
    let at_end = record.angles_at_end.expect("a confined test has mobilised angles");
    let peak = record.angles.expect("a confined test has strength angles");
    // The width W across the band's run: the extent along x of the grains that stayed with the
    // specimen, at the end.
    let stayed = exp.with_specimen(st);
    let xs: Vec<f64> =
        (0..st.particles.len()).filter(|&i| stayed[i] && st.particles.motion[i].is_free()).map(|i| st.particles.position[i].x).collect();
    let width = xs.iter().cloned().fold(f64::MIN, f64::max) - xs.iter().cloned().fold(f64::MAX, f64::min);
    let theta = band.inclination_deg;
    let delta = (2.0 * record.d50_m * theta.to_radians().cos() / width).atan().to_degrees();
    let more: Vec<f64> = band.more_bands.iter().map(|b| b.inclination_deg).collect();
    eprintln!(
        "rolling_cs1_5_soft: band {theta:.1}° (more {more:?}), FWHM {:?} d50; at the end φ {:.1}°, ψ {:.1}°: window {:.1}–{:.1}° ± {delta:.1}°; \
         at the peak ({:.2} %) φ {:.1}°, ψ {:.1}°: {:.1}–{:.1}°; W = {:.2} mm = {:.1} d50",
        band.width_d50,
        at_end.friction_deg,
        at_end.dilatancy_deg,
        at_end.roscoe_deg,
        at_end.coulomb_deg,
        100.0 * peak.strain,
        peak.friction_deg,
        peak.dilatancy_deg,
        peak.roscoe_deg,
        peak.coulomb_deg,
        width * 1e3,
        width / record.d50_m
    );
    assert!(0.0 < at_end.dilatancy_deg && at_end.dilatancy_deg < at_end.friction_deg, "{at_end:?}");
    assert!(
        at_end.roscoe_deg - delta <= theta && theta <= at_end.coulomb_deg + delta,
        "band at {theta:.2}° outside Roscoe {:.2}° – Coulomb {:.2}° (± {delta:.2}°) of the angles mobilised at the end",
        at_end.roscoe_deg,
        at_end.coulomb_deg
    );
}
