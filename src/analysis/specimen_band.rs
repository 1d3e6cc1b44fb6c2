//! The shear band of a specimen between two states (the start of loading and now): which
//! grains vote, what marks them (rotation, frictional dissipation, broken bonds), the band
//! ([`crate::analysis::band::detect_band`]), its summary and, for bonded specimens, whether it
//! separated the specimen (thesis §5.2). The files are written by [`crate::io::band_files`].

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::analysis::band::{BandInput, BandParams, BandReport, BandSearch, Localisation, detect_bands};
use crate::analysis::local_strain::{DEFAULT_RADIUS_D50, deviatoric_strain};
use crate::analysis::membership::stayed_with_specimen;
use crate::analysis::pieces::{Pieces, pieces};
use crate::dem::SimState;
use crate::prep::specimen::WallRole;

/// The grains that vote in a band analysis of `st`: those of `material` that move freely and
/// stayed with the specimen ([`stayed_with_specimen`]), less those within `boundary_d50` d50
/// (count median of the voters) of the extent of the grains along the loaded axes: x and z
/// for plane strain (membranes and platens), z for a cylinder (its driven layers).
pub fn voting_grains(st: &SimState, material: u16, plane_strain: bool, boundary_d50: f64) -> Vec<bool> {
    let mine: Vec<bool> = st.particles.material.iter().map(|&m| m == material).collect();
    let stayed = stayed_with_specimen(&st.particles.position, &st.particles.radius, &mine);
    let body = specimen_body(st, &mine, &stayed);
    let layer = boundary_d50 * body_d50(st, &body);
    without_boundary_layer(st, body, plane_strain, layer)
}

/// The grains of the specimen's material (`mine`) that move freely and `stayed` with it.
fn specimen_body(st: &SimState, mine: &[bool], stayed: &[bool]) -> Vec<bool> {
    (0..st.particles.len()).map(|i| mine[i] && st.particles.motion[i].is_free() && stayed[i]).collect()
}

/// Median diameter by count of the `body` grains, m (0 when there are none).
fn body_d50(st: &SimState, body: &[bool]) -> f64 {
    let radii: Vec<f64> = (0..st.particles.len()).filter(|&i| body[i]).map(|i| st.particles.radius[i]).collect();
    crate::prep::grading::median_diameter(&radii).unwrap_or(0.0)
}

/// `body` less the grains within `layer` (m) of its extent along the loaded axes; a zero
/// layer keeps every grain.
fn without_boundary_layer(st: &SimState, body: Vec<bool>, plane_strain: bool, layer: f64) -> Vec<bool> {
    if layer == 0.0 {
        return body;
    }
    let p = &st.particles;
    let (lo, hi) =
        (0..p.len()).filter(|&i| body[i]).fold((Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY)), |(a, b), i| {
            (a.inf(&p.position[i]), b.sup(&p.position[i]))
        });
    let axes: &[usize] = if plane_strain { &[0, 2] } else { &[2] };
    (0..p.len()).map(|i| body[i] && axes.iter().all(|&a| p.position[i][a] > lo[a] + layer && p.position[i][a] < hi[a] - layer)).collect()
}

/// What marks a grain as "in the band" for [`analyse_specimen_band`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
pub enum BandScore {
    /// Broken-bond fraction where bonds broke, else the local shear strain (which, unlike the
    /// dissipation, does not also mark the frictional layers along platens and membranes).
    #[default]
    Auto,
    /// |rotation since the reference| (the experiments tests' measure).
    Rotation,
    /// Frictional dissipation since the reference per grain volume (Fig 5.7).
    Dissipation,
    /// Broken fraction of the grain's initial bonds (Figs 5.3, 5.6).
    BrokenBonds,
    /// Local equivalent shear strain since the reference, the best fit over the neighbours
    /// within 2.5 d50 (analysis::local_strain).
    Strain,
}

/// The specimen of a saved pair of states, for a band analysis without its scene: the material
/// of most grains in `reference`, and plane strain where `current` has membranes or
/// plane-strain walls ([`WallRole::WallFront`]).
pub fn specimen_of(reference: &SimState, current: &SimState) -> (u16, bool) {
    let mut counts = vec![0usize; reference.materials.len()];
    for &m in &reference.particles.material {
        if let Some(c) = counts.get_mut(m as usize) {
            *c += 1;
        }
    }
    let material = (0..counts.len()).max_by_key(|&m| counts[m]).unwrap_or(0) as u16;
    let plane_strain = !current.membranes.is_empty() || current.walls.iter().any(|w| WallRole::of(&w.name) == Some(WallRole::WallFront));
    (material, plane_strain)
}

/// A specimen's band with the per-grain fields it was found from (one value per particle).
#[derive(Debug, Clone)]
pub struct SpecimenBand {
    /// The strongest band.
    pub report: BandReport,
    /// Crossing bands after it, strongest first ([`detect_bands`], at most [`MAX_BANDS`] in all).
    pub more: Vec<BandReport>,
    pub summary: BandSummary,
    /// Rotation since the reference, rad.
    pub rotation: Vec<Vector3<f64>>,
    /// Frictional dissipation since the reference per grain volume, J/m³.
    pub dissipation: Vec<f64>,
    /// Broken fraction of each grain's initial bonds.
    pub broken: Vec<f64>,
    /// Local equivalent shear strain since the reference (NaN where it has no fit), 1.
    pub strain: Vec<f64>,
    /// The voting grains ([`voting_grains`]).
    pub include: Vec<bool>,
    /// Whether `broken` is worth a map (the specimen has bonds).
    pub bonded: bool,
    indicator: Option<Indicator>,
}

#[derive(Debug, Clone, Copy)]
enum Indicator {
    Dissipation,
    Broken,
    Strain,
}

impl SpecimenBand {
    /// The band input the report was made from, over the positions and radii of `current`.
    pub fn input<'a>(&'a self, current: &'a SimState) -> BandInput<'a> {
        let indicator = self.indicator.map(|k| match k {
            Indicator::Dissipation => &self.dissipation[..],
            Indicator::Broken => &self.broken[..],
            Indicator::Strain => &self.strain[..],
        });
        BandInput {
            positions: &current.particles.position,
            rotations: &self.rotation,
            radii: &current.particles.radius,
            include: Some(&self.include),
            indicator,
        }
    }
}

/// The summary of a specimen's band: `experiment.json`'s `band` and the output of `shearlab band`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BandSummary {
    /// Step of the analysed state and of the reference.
    pub step: u64,
    pub reference_step: u64,
    /// Unit normal of the band plane.
    pub normal: [f64; 3],
    /// The centre plane is n·x = offset, m.
    pub offset: f64,
    /// FWHM width, m and in d50; `None` where it could not be measured.
    pub width: Option<f64>,
    pub width_d50: Option<f64>,
    /// Inclination against the plane normal to the loading axis, degrees.
    pub inclination_deg: f64,
    pub localisation: Localisation,
    /// Share of the band's in-plane rotation within ±30° of the strike.
    pub polarisation_strike_fraction: Option<f64>,
    /// Grains in the band.
    pub band_grains: usize,
    /// What marked the votes, in words.
    pub detected_from: String,
    /// Grains within this many d50 of the loaded faces did not vote.
    pub boundary_layer_d50: f64,
    pub grains_voting: usize,
    /// Grains of the specimen's material that left it (fragments, escaped grains).
    pub grains_left_specimen: usize,
    pub separation: Option<Separation>,
    /// The pieces the bonded state has broken into and where the pieces holding its driven
    /// ends came away ([`crate::analysis::pieces`]); `None` without bonds.
    #[serde(default)]
    pub pieces: Option<Pieces>,
    pub notes: Vec<String>,
    /// Bands crossing the first, strongest first (an X of conjugate bands gives one here).
    #[serde(default)]
    pub more_bands: Vec<BandPlane>,
}

/// Bands a specimen analysis looks for: the conjugate pair of a biaxial test, or one band and
/// a dead cone's edge.
pub const MAX_BANDS: usize = 2;

/// A further band of a [`BandSummary`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BandPlane {
    pub normal: [f64; 3],
    /// The centre plane is n·x = offset, m.
    pub offset: f64,
    pub inclination_deg: f64,
    /// FWHM width in d50, where measured.
    pub width_d50: Option<f64>,
    pub localisation: Localisation,
}

impl BandPlane {
    fn of(r: &BandReport) -> BandPlane {
        BandPlane {
            normal: [r.normal.x, r.normal.y, r.normal.z],
            offset: r.offset_m,
            inclination_deg: r.inclination_deg,
            width_d50: r.width.as_ref().map(|w| w.fwhm_d50),
            localisation: r.localisation.clone(),
        }
    }
}

/// The shear band of `current` measured from `reference` (the start of loading).
///
/// Grains: those of `material` that move freely (driven layers and membrane nodes out) and
/// stayed with the specimen in `current` ([`stayed_with_specimen`]: ejected fragments and
/// escaped grains out, counted as `grains_left_specimen`), and the grains within `boundary_d50` d50 of the
/// specimen's loaded faces left out of the vote (as in the experiments tests: the x and z
/// extent of the grains for plane strain, platens and membranes; z only for a cylinder, its
/// driven layers). 0 keeps every grain.
pub fn analyse_specimen_band(
    reference: &SimState,
    current: &SimState,
    material: u16,
    plane_strain: bool,
    score: BandScore,
    boundary_d50: f64,
) -> Result<SpecimenBand, String> {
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
    let body = specimen_body(current, &mine, &stayed);
    let d50 = body_d50(current, &body);
    let mut include = without_boundary_layer(current, body.clone(), plane_strain, boundary_d50 * d50);
    let left = (0..p.len()).filter(|&i| mine[i] && !stayed[i]).count();
    let rotation: Vec<Vector3<f64>> = (0..p.len()).map(|i| p.rotation[i] - p0.rotation[i]).collect();
    let broken: Vec<f64> = (0..p.len()).map(|i| current.bonds.broken_fraction(i)).collect();
    let dissipation: Vec<f64> =
        (0..p.len()).map(|i| (p.dissipated[i] - p0.dissipated[i]) / (4.0 / 3.0 * std::f64::consts::PI * p.radius[i].powi(3))).collect();
    let strain: Vec<f64> = if d50 > 0.0 {
        deviatoric_strain(&p0.position, &p.position, &body, DEFAULT_RADIUS_D50 * d50, plane_strain, &current.periodic)
            .into_iter()
            .map(|g| g.unwrap_or(f64::NAN))
            .collect()
    } else {
        vec![f64::NAN; p.len()]
    };
    let bonds_broke = current.bonds.broken.len() > reference.bonds.broken.len();
    let (indicator, detected_from) = match score {
        BandScore::Auto if bonds_broke => (Some(Indicator::Broken), "broken-bond fraction"),
        BandScore::BrokenBonds => (Some(Indicator::Broken), "broken-bond fraction"),
        BandScore::Dissipation => (Some(Indicator::Dissipation), "frictional dissipation since the reference, per grain volume"),
        BandScore::Rotation => (None, "rotation since the reference"),
        BandScore::Auto | BandScore::Strain => (Some(Indicator::Strain), "local equivalent shear strain since the reference"),
    };
    if matches!(indicator, Some(Indicator::Strain)) {
        for (inc, g) in include.iter_mut().zip(&strain) {
            *inc &= g.is_finite();
        }
    }
    let params = BandParams { search: if plane_strain { BandSearch::PlaneStrain } else { BandSearch::Spatial }, ..BandParams::default() };
    let values = indicator.map(|k| match k {
        Indicator::Dissipation => &dissipation[..],
        Indicator::Broken => &broken[..],
        Indicator::Strain => &strain[..],
    });
    let input = BandInput { positions: &p.position, rotations: &rotation, radii: &p.radius, include: Some(&include), indicator: values };
    let mut bands = detect_bands(&input, &params, MAX_BANDS).map_err(|e| e.to_string())?;
    let more = bands.split_off(1);
    let report = bands.pop().expect("detect_bands returns one band or an error");
    let width = report.width.as_ref();
    let separation = if current.bonds.is_empty() { None } else { band_separation(current, &report, &include, 2.0, 5) };
    let summary = BandSummary {
        step: current.step,
        reference_step: reference.step,
        normal: [report.normal.x, report.normal.y, report.normal.z],
        offset: report.offset_m,
        width: width.map(|w| w.fwhm_m),
        width_d50: width.map(|w| w.fwhm_d50),
        inclination_deg: report.inclination_deg,
        localisation: report.localisation.clone(),
        polarisation_strike_fraction: report.polarisation.as_ref().map(|q| q.strike_fraction),
        band_grains: report.band_grains.len(),
        detected_from: detected_from.into(),
        boundary_layer_d50: boundary_d50,
        grains_voting: include.iter().filter(|&&x| x).count(),
        grains_left_specimen: left,
        separation,
        pieces: pieces(current),
        notes: report.notes.clone(),
        more_bands: more.iter().map(BandPlane::of).collect(),
    };
    let bonded = !current.bonds.is_empty();
    Ok(SpecimenBand { report, more, summary, rotation, dissipation, broken, strain, include, bonded, indicator })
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
pub fn band_separation(st: &SimState, report: &BandReport, include: &[bool], bin_d50: f64, min_bonds: usize) -> Option<Separation> {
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
