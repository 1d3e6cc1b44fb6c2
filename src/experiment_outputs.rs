//! What a finished (or stopped) experiment writes besides `experiment.csv`:
//!
//! | file | content |
//! |---|---|
//! | `experiment.json` | stages with start/end step and time, why each ended and its criterion figures; the preparation report; load start step (the homogenisation reference); peak stress and the strain there; final measurements; the band summary |
//! | `grains.csv` | per grain at the end: position, radius, material, rotation since the start of loading (vector and magnitude), frictionally dissipated energy, broken fraction of its initial bonds |
//! | `bonds_broken.csv` | the break log: grains, creation and break time, step, mode, position |
//! | `stress_strain.png`, `volumetric_strain.png`, `broken_bonds.png` | charts of `experiment.csv` (loading stage) |
//! | `band.json`, `band_profile.csv`, `polarisation.csv`, `band_profile.png`, `polarisation.png`, `grains_rotation.png` | the shear-band analysis of the final state ([`crate::band`]) |

use std::io;
use std::path::Path;

use serde_json::json;

use crate::band::{BandInput, BandParams, BandSearch, SliceField, detect_band, write_band_outputs};
use crate::chart::{Chart, Series};
use crate::dem::SimState;
use crate::experiment::{Experiment, Section, stayed_with_specimen};
use crate::output::write_atomic;

fn chart(path: &Path, title: &str, x: &str, y: &str, points: Vec<(f64, f64)>) -> io::Result<()> {
    let c = Chart {
        title: title.into(),
        x_label: x.into(),
        y_label: y.into(),
        series: vec![Series { label: String::new(), points, dashed: false }],
    };
    c.write_png(path).map_err(io::Error::other)
}

/// Writes the files of the table above; returns their names.
pub fn write(exp: &Experiment, st: &SimState, out: &Path, error: Option<&str>) -> io::Result<Vec<String>> {
    let mut files = vec![];
    let rotation = exp.rotation_since_load(st);
    let p = &st.particles;
    // Per-grain table.
    let mut text = String::from("id,x,y,z,radius,material,rot_x,rot_y,rot_z,rotation,dissipated,broken_fraction\n");
    for i in 0..p.len() {
        let (x, r) = (p.position[i], rotation[i]);
        text += &format!(
            "{i},{},{},{},{},{},{},{},{},{},{},{}\n",
            x.x,
            x.y,
            x.z,
            p.radius[i],
            st.materials[p.material[i] as usize].name,
            r.x,
            r.y,
            r.z,
            r.norm(),
            p.dissipated[i],
            st.bonds.broken_fraction(i)
        );
    }
    write_atomic(&out.join("grains.csv"), text.as_bytes())?;
    files.push("grains.csv".into());
    if !st.bonds.is_empty() {
        let mut text = String::from("i,j,created,broken,step,mode,x,y,z\n");
        for b in &st.bonds.broken {
            text += &format!(
                "{},{},{},{},{},{:?},{},{},{}\n",
                b.i, b.j, b.created, b.broken, b.step, b.mode, b.position.x, b.position.y, b.position.z
            );
        }
        write_atomic(&out.join("bonds_broken.csv"), text.as_bytes())?;
        files.push("bonds_broken.csv".into());
    }
    // Charts from the rows of the loading stage.
    let rows = read_rows(&out.join("experiment.csv.partial")).or_else(|_| read_rows(&out.join("experiment.csv"))).unwrap_or_default();
    let load: Vec<&Row> = rows.iter().filter(|r| r.stage == "load" || r.stage == "done").collect();
    if load.len() >= 2 {
        chart(
            &out.join("stress_strain.png"),
            "Axial stress vs axial strain",
            "axial strain (compression +)",
            "axial stress, MPa (compression +)",
            load.iter().map(|r| (r.axial_strain, r.axial_stress * 1e-6)).collect(),
        )?;
        chart(
            &out.join("volumetric_strain.png"),
            "Volumetric strain",
            "axial strain",
            "volumetric strain (dilation +)",
            load.iter().map(|r| (r.axial_strain, r.volumetric_strain)).collect(),
        )?;
        files.extend(["stress_strain.png".into(), "volumetric_strain.png".into()]);
        if !st.bonds.is_empty() {
            chart(
                &out.join("broken_bonds.png"),
                "Broken bonds",
                "axial strain",
                "broken bonds, %",
                load.iter().map(|r| (r.axial_strain, r.broken_percent)).collect(),
            )?;
            files.push("broken_bonds.png".into());
        }
    }
    let band = band_analysis(exp, st, out, &mut files);
    let m = exp.last();
    let summary = json!({
        "stages": exp.records,
        "stage_plan": exp.plan.stages,
        "preparation": exp.plan.preparation,
        "load_start_step": exp.load_start_step(),
        "reference_state": exp.load_start_step().map(|s| format!("states/state_{s:010}.json")),
        "d50_m": exp.d50(),
        "peak_stress_Pa": exp.peak.0,
        "strain_at_peak": exp.peak.1,
        "final": m,
        "bonds_intact": st.bonds.bonds.len(),
        "bonds_broken": st.bonds.broken.len(),
        "broken_tension": st.bonds.broken.iter().filter(|b| matches!(b.mode, crate::dem::laws::bond::BreakMode::Tension)).count(),
        "band": band,
        "error": error,
        "files": files,
    });
    let bytes = serde_json::to_vec_pretty(&summary).map_err(io::Error::other)?;
    write_atomic(&out.join("experiment.json"), &bytes)?;
    files.push("experiment.json".into());
    Ok(files)
}

#[derive(Debug, Clone, Default)]
struct Row {
    stage: String,
    axial_strain: f64,
    axial_stress: f64,
    volumetric_strain: f64,
    broken_percent: f64,
}

fn read_rows(path: &Path) -> io::Result<Vec<Row>> {
    let text = std::fs::read_to_string(path)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let (Some(s), Some(ea), Some(sa), Some(ev), Some(bp)) =
        (col("stage"), col("axial_strain"), col("axial_stress"), col("volumetric_strain"), col("broken_percent"))
    else {
        return Ok(vec![]);
    };
    Ok(lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |k: usize| f.get(k).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN);
            Row {
                stage: f.get(s).unwrap_or(&"").to_string(),
                axial_strain: num(ea),
                axial_stress: num(sa),
                volumetric_strain: num(ev),
                broken_percent: num(bp),
            }
        })
        .collect())
}

/// The shear-band analysis of the final state against the state at the start of loading.
fn band_analysis(exp: &Experiment, st: &SimState, out: &Path, files: &mut Vec<String>) -> serde_json::Value {
    let Some(step) = exp.load_start_step() else {
        return json!({ "error": "no loading stage was reached" });
    };
    let reference = match std::fs::read(crate::output::state_file(out, step))
        .map_err(|e| e.to_string())
        .and_then(|b| serde_json::from_slice::<SimState>(&b).map_err(|e| e.to_string()))
    {
        Ok(r) => r,
        Err(e) => return json!({ "error": format!("reading the load-start state: {e}") }),
    };
    let plane_strain = matches!(exp.plan.section, Section::PlaneStrain { .. });
    match analyse_band(&reference, st, exp.plan.specimen_material, plane_strain, out) {
        Ok((summary, f)) => {
            files.extend(f);
            summary
        }
        Err(e) => json!({ "error": e }),
    }
}

/// The shear band of `current` measured from `reference` (the start of loading), written into
/// `out` ([`crate::band::write_band_outputs`]); returns the summary and the files written.
///
/// Grains: those of `material` that move freely (driven layers and membrane nodes out) and
/// stayed with the specimen in `current` ([`stayed_with_specimen`]: ejected fragments and
/// escaped grains out, counted as `grains_left_specimen`). Indicator: the broken fraction of the initial bonds where
/// bonds broke (Figs 5.3, 5.6), else the frictional dissipation since `reference` per grain
/// volume (Fig 5.7); the profile and the polarisation use the rotations since `reference`.
pub fn analyse_band(
    reference: &SimState,
    current: &SimState,
    material: u16,
    plane_strain: bool,
    out: &Path,
) -> Result<(serde_json::Value, Vec<String>), String> {
    analyse_band_with(reference, current, material, plane_strain, out, BandScore::Auto, 0.0)
}

/// The grains that vote in a band analysis of `st`: those of `material` that move freely and
/// stayed with the specimen ([`stayed_with_specimen`]), less those within `boundary_d50` d50
/// (count median of the voters) of the extent of the grains along the loaded axes: x and z
/// for plane strain (membranes and platens), z for a cylinder (its driven layers).
pub fn voting_grains(st: &SimState, material: u16, plane_strain: bool, boundary_d50: f64) -> Vec<bool> {
    let p = &st.particles;
    let mine: Vec<bool> = p.material.iter().map(|&m| m == material).collect();
    let stayed = stayed_with_specimen(&p.position, &p.radius, &mine);
    let body: Vec<bool> = (0..p.len()).map(|i| mine[i] && p.motion[i].is_free() && stayed[i]).collect();
    if boundary_d50 == 0.0 {
        return body;
    }
    let radii: Vec<f64> = (0..p.len()).filter(|&i| body[i]).map(|i| p.radius[i]).collect();
    let layer = boundary_d50 * crate::dem::grading::median_diameter(&radii).unwrap_or(0.0);
    let (lo, hi) = (0..p.len())
        .filter(|&i| body[i])
        .fold((nalgebra::Vector3::repeat(f64::INFINITY), nalgebra::Vector3::repeat(f64::NEG_INFINITY)), |(a, b), i| {
            (a.inf(&p.position[i]), b.sup(&p.position[i]))
        });
    let axes: &[usize] = if plane_strain { &[0, 2] } else { &[2] };
    (0..p.len()).map(|i| body[i] && axes.iter().all(|&a| p.position[i][a] > lo[a] + layer && p.position[i][a] < hi[a] - layer)).collect()
}

/// What marks a grain as "in the band" for [`analyse_band_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum BandScore {
    /// Broken-bond fraction where bonds broke, else frictional dissipation ([`analyse_band`]).
    #[default]
    Auto,
    /// |rotation since the reference| (the experiments tests' measure).
    Rotation,
    /// Frictional dissipation since the reference per grain volume (Fig 5.7).
    Dissipation,
    /// Broken fraction of the grain's initial bonds (Figs 5.3, 5.6).
    BrokenBonds,
}

/// [`analyse_band`] with a chosen score, and the grains within `boundary_d50` d50 of the
/// specimen's loaded faces left out of the vote (as in the experiments tests: the x and z
/// extent of the grains for plane strain, platens and membranes; z only for a cylinder, its
/// driven layers). 0 keeps every grain.
pub fn analyse_band_with(
    reference: &SimState,
    current: &SimState,
    material: u16,
    plane_strain: bool,
    out: &Path,
    score: BandScore,
    boundary_d50: f64,
) -> Result<(serde_json::Value, Vec<String>), String> {
    let p = &current.particles;
    let p0 = &reference.particles;
    if p0.len() != p.len() {
        return Err(format!("the reference has {} particles, the state {}", p0.len(), p.len()));
    }
    if !(boundary_d50 >= 0.0 && boundary_d50.is_finite()) {
        return Err(format!("boundary layer {boundary_d50} d50: must be a finite number ≥ 0"));
    }
    let mine: Vec<bool> = p.material.iter().map(|&m| m == material).collect();
    let stayed = stayed_with_specimen(&p.position, &p.radius, &mine);
    let include = voting_grains(current, material, plane_strain, boundary_d50);
    let left = (0..p.len()).filter(|&i| mine[i] && !stayed[i]).count();
    let rotation: Vec<nalgebra::Vector3<f64>> = (0..p.len()).map(|i| p.rotation[i] - p0.rotation[i]).collect();
    let broken: Vec<f64> = (0..p.len()).map(|i| current.bonds.broken_fraction(i)).collect();
    let dissipation: Vec<f64> =
        (0..p.len()).map(|i| (p.dissipated[i] - p0.dissipated[i]) / (4.0 / 3.0 * std::f64::consts::PI * p.radius[i].powi(3))).collect();
    let bonded = current.bonds.broken.len() > reference.bonds.broken.len();
    let (indicator, detected_from) = match score {
        BandScore::Auto if bonded => (Some(&broken[..]), "broken-bond fraction"),
        BandScore::BrokenBonds => (Some(&broken[..]), "broken-bond fraction"),
        BandScore::Auto | BandScore::Dissipation => {
            (Some(&dissipation[..]), "frictional dissipation since the reference, per grain volume")
        }
        BandScore::Rotation => (None, "rotation since the reference"),
    };
    let input = BandInput { positions: &p.position, rotations: &rotation, radii: &p.radius, include: Some(&include), indicator };
    let params = BandParams { search: if plane_strain { BandSearch::PlaneStrain } else { BandSearch::Spatial }, ..BandParams::default() };
    let report = detect_band(&input, &params).map_err(|e| e.to_string())?;
    let mut fields = vec![SliceField { name: "dissipated", label: "dissipation since loading (J/m³)", values: &dissipation }];
    if !current.bonds.is_empty() {
        fields.push(SliceField { name: "broken_bonds", label: "broken fraction of initial bonds", values: &broken });
    }
    std::fs::create_dir_all(out).map_err(|e| e.to_string())?;
    let files = write_band_outputs(out, &report, &input, &fields).map_err(|e| format!("writing the band outputs: {e}"))?;
    let width = report.width.as_ref();
    let separation = if current.bonds.is_empty() { None } else { band_separation(current, &report, &include, 2.0, 5) };
    let summary = json!({
        "step": current.step,
        "reference_step": reference.step,
        "normal": [report.normal.x, report.normal.y, report.normal.z],
        "offset": report.offset_m,
        "width": width.map(|w| w.fwhm_m),
        "width_d50": width.map(|w| w.fwhm_d50),
        "inclination_deg": report.inclination_deg,
        "localisation": report.localisation,
        "polarisation_strike_fraction": report.polarisation.as_ref().map(|q| q.strike_fraction),
        "band_grains": report.band_grains.len(),
        "detected_from": detected_from,
        "boundary_layer_d50": boundary_d50,
        "grains_voting": include.iter().filter(|&&x| x).count(),
        "grains_left_specimen": left,
        "separation": separation,
        "notes": report.notes,
    });
    Ok((summary, files))
}

/// Separation of a bonded specimen along its band (thesis §5.2: fully separated "when the
/// percentage of broken bonds along the shearing direction is larger than 50 % throughout the
/// complete width of the sample").
///
/// Bonds: every bond ever created (intact and broken) between two `include`d grains (those
/// still with the specimen: fragments flung out do not count) whose midpoint, in the current
/// positions, lies inside the band (between its half-maximum edges, or within half the voting slab when it
/// has no width). They are binned along the band's dip direction, across the specimen, into bins
/// `bin_d50` d50 wide; a bin counts when it holds at least `min_bonds` bonds. The specimen is
/// separated when every counted bin has more than half of its bonds broken.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Separation {
    /// Bin width along the dip, m.
    pub bin_m: f64,
    /// Per counted bin: centre along the dip (m, from the band centre), bonds, broken share.
    pub bins: Vec<(f64, usize, f64)>,
    /// The smallest broken share over the counted bins.
    pub min_share: f64,
    /// Broken share over all bonds in the band.
    pub share: f64,
    /// Every counted bin above 50 % broken.
    pub separated: bool,
}

/// [`Separation`] of `st` along the band of `report`.
pub fn band_separation(
    st: &SimState,
    report: &crate::band::BandReport,
    include: &[bool],
    bin_d50: f64,
    min_bonds: usize,
) -> Option<Separation> {
    let x = &st.particles.position;
    let (lo, hi) = match &report.width {
        Some(w) => (w.lower_m, w.upper_m),
        None => (-0.5 * report.slab_width_m, 0.5 * report.slab_width_m),
    };
    let bin_m = bin_d50 * report.d50_m;
    let mut cells: std::collections::BTreeMap<i64, (usize, usize)> = Default::default();
    let pairs = st.bonds.bonds.iter().map(|b| (b.i, b.j, false)).chain(st.bonds.broken.iter().map(|b| (b.i, b.j, true)));
    for (i, j, broken) in pairs {
        if !include[i as usize] || !include[j as usize] {
            continue;
        }
        let m = 0.5 * (x[i as usize] + x[j as usize]);
        let d = report.normal.dot(&m) - report.offset_m;
        if d < lo || d > hi {
            continue;
        }
        let along = report.dip.dot(&(m - report.centre_m));
        let cell = cells.entry((along / bin_m).floor() as i64).or_default();
        cell.0 += 1;
        cell.1 += broken as usize;
    }
    let total: usize = cells.values().map(|c| c.0).sum();
    let broken: usize = cells.values().map(|c| c.1).sum();
    let bins: Vec<(f64, usize, f64)> =
        cells.iter().filter(|(_, c)| c.0 >= min_bonds).map(|(&k, c)| ((k as f64 + 0.5) * bin_m, c.0, c.1 as f64 / c.0 as f64)).collect();
    if bins.is_empty() {
        return None;
    }
    let min_share = bins.iter().map(|b| b.2).fold(f64::INFINITY, f64::min);
    Some(Separation { bin_m, bins, min_share, share: broken as f64 / total as f64, separated: min_share > 0.5 })
}
