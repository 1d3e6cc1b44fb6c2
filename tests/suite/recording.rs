//! rerun recordings read back with rerun's own decoder: entity paths, component and instance
//! counts, time ranges and values against the run's CSV; damaged files are reported.

use std::path::PathBuf;

use shearlab::app::recording::{self, ColorBy, RecordingOptions, Sink, read_recording};
use shearlab::app::runner::{headless_app, run_to_end};
use shearlab::io::scene::Scene;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn record(scene: &str, tag: &str, every: u64) -> (PathBuf, PathBuf, shearlab::io::run_files::RunSummary) {
    record_path(&root().join("scenes").join(scene), tag, every)
}

fn record_path(scene: &std::path::Path, tag: &str, every: u64) -> (PathBuf, PathBuf, shearlab::io::run_files::RunSummary) {
    let scene = Scene::load(scene).unwrap_or_else(|e| panic!("{e}"));
    let out = root().join("target/test-out").join(format!("rec-{tag}"));
    let _ = std::fs::remove_dir_all(&out);
    let rrd = out.join("run.rrd");
    let mut app = headless_app(&scene, &out, 1, false).unwrap();
    recording::attach(
        &mut app,
        &scene,
        RecordingOptions { sink: Sink::File(rrd.clone()), every, contact_every: 2, color_by: ColorBy::Dissipated },
    )
    .unwrap();
    let summary = run_to_end(app, &out).unwrap();
    assert_eq!(summary.status, "completed");
    (out, rrd, summary)
}

/// Column `name` of `timeseries.csv` as (step, value).
fn csv_column(out: &std::path::Path, name: &str) -> Vec<(i64, f64)> {
    let text = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let (s, c) = (header.iter().position(|h| *h == "step").unwrap(), header.iter().position(|h| *h == name).unwrap());
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[s].parse().unwrap(), f[c].parse().unwrap())
        })
        .collect()
}

#[test]
fn recording_of_a_walled_packing_reads_back() {
    let (out, rrd, summary) = record("dense_box.ron", "dense", 1);
    let rec = read_recording(&rrd).unwrap_or_else(|e| panic!("{e}"));
    for path in [
        recording::GRAINS,
        recording::SCENE_FILE,
        recording::SCENE_PARAMETERS,
        recording::CONTACT_NETWORK,
        "world/walls/xmin",
        "world/walls/zmax",
        "plots/energy/kinetic",
        "plots/contacts/pairs",
        "plots/walls/zmax/fz",
    ] {
        assert!(rec.entities.contains_key(path), "{path} missing; entities: {:?}", rec.entities.keys().collect::<Vec<_>>());
    }
    let grains = &rec.entities[recording::GRAINS];
    for c in ["Points3D:positions", "Points3D:radii", "Points3D:colors", "speed", "rotation", "dissipated", "coordination"] {
        assert!(grains.components.contains(c), "grains lack {c}: {:?}", grains.components);
    }
    // One frame per output row, each with every grain; the step timeline spans the run.
    let rows = csv_column(&out, "kinetic_energy");
    assert_eq!(grains.instances.len(), rows.len());
    assert!(grains.instances.iter().all(|&n| n == summary.particles), "{:?}", &grains.instances[..3]);
    assert_eq!(grains.steps, Some((0, summary.steps as i64)));
    assert!(rec.entities[recording::SCENE_FILE].is_static);
    // The contact network every second frame.
    assert_eq!(rec.entities[recording::CONTACT_NETWORK].instances.len(), rows.len().div_ceil(2));
    // Scalars equal the CSV's values exactly (both are the same f64).
    let kinetic = &rec.entities["plots/energy/kinetic"].scalars;
    assert_eq!(kinetic, &rows);
    assert_eq!(rec.entities["plots/walls/zmax/fz"].scalars, csv_column(&out, "wall_zmax_fz"));
}

#[test]
fn decimation_bounds_the_recording() {
    let (_, full, _) = record("hertz_impact.ron", "full", 1);
    let (out, sparse, _) = record("hertz_impact.ron", "sparse", 10);
    let (a, b) = (read_recording(&full).unwrap(), read_recording(&sparse).unwrap());
    let rows = csv_column(&out, "kinetic_energy").len();
    assert_eq!(a.entities[recording::GRAINS].instances.len(), rows);
    // Every 10th row, plus the last.
    assert_eq!(b.entities[recording::GRAINS].instances.len(), rows.div_ceil(10) + usize::from(!(rows - 1).is_multiple_of(10)));
    assert!(b.bytes < a.bytes, "decimated {} B, full {} B", b.bytes, a.bytes);
}

#[test]
fn damaged_recordings_are_reported() {
    let (out, rrd, _) = record("hertz_impact.ron", "damage", 1);
    let bytes = std::fs::read(&rrd).unwrap();
    // Cut in half: the footer is gone.
    let cut = out.join("cut.rrd");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = read_recording(&cut).unwrap_err().to_string();
    assert!(e.contains("cut.rrd") && e.contains("cut short"), "{e}");
    // Not a recording at all.
    let junk = out.join("junk.rrd");
    std::fs::write(&junk, b"this is not a rerun recording, just text").unwrap();
    let e = read_recording(&junk).unwrap_err().to_string();
    assert!(e.contains("junk.rrd") && e.contains("not a rerun recording"), "{e}");
    // Empty.
    let empty = out.join("empty.rrd");
    std::fs::write(&empty, b"").unwrap();
    assert!(read_recording(&empty).is_err());
    // Bytes flipped in the middle: an error, not a crash.
    let mut flipped = bytes.clone();
    for b in &mut flipped[bytes.len() / 3..bytes.len() / 3 + 64] {
        *b ^= 0x5a;
    }
    let bad = out.join("flipped.rrd");
    std::fs::write(&bad, &flipped).unwrap();
    assert!(read_recording(&bad).is_err(), "a corrupted recording was accepted");
    // issue #16: `inspect` read junk after the footer and a recording written twice over
    // without a word, and a damaged message length (bytes 20..28: the first message header's
    // u64 length after the 12-byte stream header and its u64 kind) made the decoder allocate
    // that many bytes and abort the process.
    let damaged = |name: &str, data: &[u8]| {
        let path = out.join(name);
        std::fs::write(&path, data).unwrap();
        read_recording(&path).err().unwrap_or_else(|| panic!("{name} was accepted")).to_string()
    };
    let e = damaged("junk_after.rrd", &[bytes.as_slice(), b"some junk after the footer"].concat());
    assert!(e.contains("junk_after.rrd") && e.contains("26 bytes after the recording's footer") && e.contains("junk appended"), "{e}");
    let e = damaged("twice.rrd", &[bytes.as_slice(), bytes.as_slice()].concat());
    assert!(
        e.contains(&format!("{} bytes after the recording's footer at byte {}: a second recording appended", bytes.len(), bytes.len())),
        "{e}"
    );
    let mut long = bytes.clone();
    long[20..28].copy_from_slice(&(1u64 << 40).to_le_bytes());
    let e = damaged("length.rrd", &long);
    assert!(e.contains("the message at byte 12 claims 1099511627776 bytes"), "{e}");
}

/// A scene written from `text` into the test output folder.
fn scene_file(name: &str, text: &str) -> PathBuf {
    let dir = root().join("target/test-out/rec-scenes");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn bonds_their_breaks_and_the_bond_counts_are_recorded() {
    // Two bonded quartz grains, grain 1 pulled along the bond at 1 m/s: the beam (E_b = 71.1
    // GPa, L₀ = 0.44 mm) reaches its 50 MPa yield stress at ΔL/L₀ ≈ 7e-4, after ~0.3 µs, so
    // it is intact in the first frame (t = 0) and broken in every later one.
    let path = scene_file(
        "pulled_bond.ron",
        r#"(
    version: 1,
    materials: [(name: "quartz", density: 2650, youngs_modulus: 9.4e10, poisson_ratio: 0.1)],
    particles: [
        (radius: 2e-4, position: (0, 0, 0), material: "quartz", fixed: true),
        (radius: 2e-4, position: (4.4e-4, 0, 0), material: "quartz", prescribed_velocity: (1, 0, 0)),
    ],
    bonds: [(a: 0, b: 1, binder: (youngs_modulus: 7.11e10, shear_modulus: 2.0385e10, yield_stress: 5e7))],
    time_step: FractionOfCritical(0.2),
    duration: 1e-5,
    output_interval: 1e-6,
)"#,
    );
    let (_, rrd, summary) = record_path(&path, "bond", 1);
    let rec = read_recording(&rrd).unwrap_or_else(|e| panic!("{e}"));
    let frames = rec.entities[recording::GRAINS].instances.len();
    let bonds = &rec.entities[recording::BONDS];
    assert_eq!(bonds.instances.len(), frames, "the bonds every frame");
    assert_eq!(bonds.instances[0], 1, "intact at t = 0");
    assert!(bonds.instances[1..].iter().all(|&n| n == 0), "broken after: {:?}", bonds.instances);
    let breaks = &rec.entities[recording::BREAKS];
    assert_eq!(breaks.instances.iter().sum::<usize>(), 1, "one break, logged once: {:?}", breaks.instances);
    assert!(breaks.components.contains("Points3D:labels"), "{:?}", breaks.components);
    let broken = &rec.entities[&format!("{}/broken", recording::BOND_COUNTS)].scalars;
    assert_eq!((broken[0].1, broken[broken.len() - 1].1), (0.0, 1.0));
    assert_eq!(broken.last().unwrap().0, summary.steps as i64);
}

#[test]
fn an_experiment_records_its_membrane_and_its_measurements() {
    // The reduced biaxial specimen for its first 0.5 ms (relaxing under the membrane): the
    // membrane's springs every frame, and every measurement equal to experiment.csv's (the same
    // f64, written by the same output row).
    let text = std::fs::read_to_string(root().join("scenes/biaxial_unbonded_small.ron")).unwrap();
    let text = text.replace("duration: 120,", "duration: 0.5,").replace("output_interval: 1.0,", "output_interval: 0.1,");
    assert!(text.contains("duration: 0.5,") && text.contains("output_interval: 0.1,"), "the scene's clock lines changed");
    let path = scene_file("biaxial_short.ron", &text);
    let (out, rrd, _) = record_path(&path, "biaxial", 1);
    let rec = read_recording(&rrd).unwrap_or_else(|e| panic!("{e}"));
    let scene = Scene::load(&path).unwrap();
    let sim = scene.build(1).unwrap();
    let springs: usize = sim.state.membranes.iter().map(|m| m.springs.len()).sum();
    assert!(springs > 0);
    let membrane = &rec.entities[recording::MEMBRANE];
    assert!(membrane.instances.iter().all(|&n| n == springs), "{springs} springs: {:?}", membrane.instances);
    let mut csv = csv::Reader::from_path(out.join("experiment.csv")).unwrap();
    let header = csv.headers().unwrap().clone();
    let column = |name: &str| header.iter().position(|h| h == name).unwrap();
    let rows: Vec<csv::StringRecord> = csv.records().map(|r| r.unwrap()).collect();
    for name in ["axial_stress", "volumetric_strain", "coordination", "inertial_number"] {
        let expected: Vec<(i64, f64)> =
            rows.iter().map(|r| (r[column("step")].parse().unwrap(), r[column(name)].parse().unwrap())).collect();
        let got = &rec.entities[&format!("{}/{name}", recording::EXPERIMENT)].scalars;
        assert_eq!(got, &expected, "{name}");
    }
}

#[test]
fn the_lab_s_band_is_recorded_with_its_figures_and_polarisation() {
    use nalgebra::Vector3;
    use shearlab::analysis::band::{BandInput, BandParams, BandSearch, detect_band};
    // A lattice of grains (0.5 mm apart, r = 0.2 mm) in an 8 × 2 × 16 mm plane-strain box with
    // a planted band: |ϕ| = exp(−(d/σ)²) + 0.05 about y, d the distance from the plane through
    // the centre at 30° to the horizontal, σ = 1 mm. The detector finds it; the lab logs it.
    let mm = 1e-3;
    let mut st = shearlab::dem::SimState::new(vec![shearlab::dem::Material::elastic("sand", 2650.0, 7e10, 0.2)], 1e-7, 0.0, 1);
    let beta = 30f64.to_radians();
    let n = Vector3::new(-beta.sin(), 0.0, beta.cos());
    let centre = Vector3::new(4.0, 1.0, 8.0) * mm;
    for i in 0..16 {
        for j in 0..4 {
            for k in 0..32 {
                let x = Vector3::new(0.25 + 0.5 * i as f64, 0.25 + 0.5 * j as f64, 0.25 + 0.5 * k as f64) * mm;
                let g = st.particles.push(x, 0.2 * mm, 2650.0, 0);
                let d = (x - centre).dot(&n) / mm;
                st.particles.rotation[g] = Vector3::new(0.0, (-(d * d)).exp() + 0.05, 0.0);
            }
        }
    }
    st.step = 1234;
    let p = &st.particles;
    let input = BandInput { positions: &p.position, rotations: &p.rotation, radii: &p.radius, include: None, indicator: None };
    let band = detect_band(&input, &BandParams { search: BandSearch::PlaneStrain, ..BandParams::default() }).unwrap();
    // Inclination from the horizontal: the planted 30° within the 1° search grid.
    assert!((band.inclination_deg - 30.0).abs() <= 1.0, "{}", band.inclination_deg);

    let scene = Scene::load(&root().join("scenes/fig4_5_normal.ron")).unwrap();
    let sim = scene.build(1).unwrap();
    let out = root().join("target/test-out/rec-band");
    let _ = std::fs::remove_dir_all(&out);
    let rrd = out.join("band.rrd");
    let options = RecordingOptions { sink: Sink::File(rrd.clone()), every: 1, contact_every: 5, color_by: ColorBy::Speed };
    let mut rec = recording::DemRecording::start(&scene, &sim, options).unwrap();
    rec.log_band(st.step, &st, &band).unwrap();
    rec.finish().unwrap();
    drop(rec);
    let got = read_recording(&rrd).unwrap_or_else(|e| panic!("{e}"));
    let lines = &got.entities[recording::BAND];
    assert_eq!(lines.instances, vec![3], "the mid-plane and two half-maximum lines");
    assert_eq!(lines.steps, Some((1234, 1234)));
    let inclination = &got.entities[&format!("{}/inclination_deg", recording::BAND_PLOTS)].scalars;
    assert_eq!(inclination, &vec![(1234, band.inclination_deg)]);
    let fwhm = &got.entities[&format!("{}/fwhm_d50", recording::BAND_PLOTS)].scalars;
    assert_eq!(fwhm, &vec![(1234, band.width.as_ref().expect("a width").fwhm_d50)]);
    let polar = &got.entities[recording::POLARISATION];
    assert!(polar.components.iter().any(|c| c.starts_with("BarChart")), "{:?}", polar.components);
}

#[test]
fn the_lab_s_rev_field_and_pinned_revs_are_recorded() {
    use shearlab::analysis::homogenisation::d50;
    use shearlab::analysis::homogenisation::field::{OVERLAY_NORMS, rev_field};
    // The REV field of dense_box's first state (d_R = 2.5 d50; reference = current), logged as
    // the lab logs it while colouring by a REV norm, and one REV pinned.
    let scene = Scene::load(&root().join("scenes/dense_box.ron")).unwrap();
    let sim = scene.build(1).unwrap();
    let st = &sim.state;
    let rows = rev_field(st, st, 2.5 * d50(st));
    let ok: Vec<_> = rows.iter().filter(|r| r.is_ok()).collect();
    assert!(ok.len() > rows.len() / 2, "{} of {} REVs built", ok.len(), rows.len());
    let out = root().join("target/test-out/rec-rev");
    let _ = std::fs::remove_dir_all(&out);
    let rrd = out.join("rev.rrd");
    let options = RecordingOptions { sink: Sink::File(rrd.clone()), every: 1, contact_every: 5, color_by: ColorBy::Speed };
    let mut rec = recording::DemRecording::start(&scene, &sim, options).unwrap();
    rec.log_rev_field(7, &rows, "couple").unwrap();
    // The pinned REV as the lab inspects it: its norms and its tensors.
    let pinned = shearlab::app::window::inspect::inspect(st, st, ok[0].id, 2.5);
    let tensors = pinned.tensors.as_ref().expect("the REV is built");
    rec.log_pinned_rev(7, &pinned.row, Some(tensors)).unwrap();
    rec.finish().unwrap();
    drop(rec);
    let got = read_recording(&rrd).unwrap_or_else(|e| panic!("{e}"));
    let field = &got.entities[recording::REV_FIELD];
    assert_eq!(field.instances, vec![ok.len()], "one point per built REV");
    for name in OVERLAY_NORMS {
        assert!(field.components.contains(*name), "{name} missing: {:?}", field.components);
    }
    let at = format!("{}/{}", recording::PINNED_REVS, ok[0].id);
    let couple = &got.entities[&format!("{at}/couple")].scalars;
    assert_eq!(couple, &vec![(7, ok[0].couple)]);
    // Every tensor reads back element for element, row-major, at its step.
    for (name, _, m) in tensors.named() {
        let t = &got.entities[&format!("{at}/tensors/{name}")].tensors;
        let want: Vec<f64> = (0..3).flat_map(|i| (0..3).map(move |j| m[(i, j)])).collect();
        assert_eq!(t, &vec![(7, vec![3, 3], want)], "{name}");
    }
    // The couple-stress norm of the row is the spectral norm of the logged tensor (§6).
    let logged = &got.entities[&format!("{at}/tensors/couple")].tensors[0].2;
    let norm = shearlab::analysis::homogenisation::spectral_norm(&nalgebra::Matrix3::from_row_slice(logged));
    assert!((norm - ok[0].couple).abs() <= 1e-12 * ok[0].couple.abs(), "{norm} vs {}", ok[0].couple);
    let rotation = &got.entities[&format!("{at}/tensors/rotation")].tensors;
    assert_eq!(rotation, &vec![(7, vec![3], tensors.rotation.iter().copied().collect())]);
    for (part, w) in [("w_sf", tensors.work.w_sf), ("w_mp", tensors.work.w_mp), ("w_ms", tensors.work.w_ms)] {
        assert_eq!(got.entities[&format!("{at}/work/{part}")].scalars, vec![(7, w)], "{part}");
    }
}
