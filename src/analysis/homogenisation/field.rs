//! One REV evaluated end to end, and REV fields: one REV per grain (or per chosen centre grain)
//! with the scalar norms of HOMOGENISATION.md §6 in a [`RevRow`].

use nalgebra::{Matrix3, Vector3};

use super::kinematics::{RevKinematics, rev_kinematics_in};
use super::loads::LoadContext;
use super::rev::RevError;
use super::rev::{ContactIndex, Rev, RevGeometry, build_rev_indexed};
use super::stress::{ParticleStresses, RevStress, particle_stresses, rev_stress_from};
use super::tensor::{axial, norm3, spectral_norm, sym, sym12};
use super::work::WorkSplit;
use crate::dem::SimState;

/// d50 of a state's grains (membrane nodes excluded), m: their median diameter by count
/// ([`crate::prep::grading::median_diameter`]); NaN without grains.
pub fn d50(state: &SimState) -> f64 {
    let r: Vec<f64> = grains(state).into_iter().map(|i| state.particles.radius[i]).collect();
    crate::prep::grading::median_diameter(&r).unwrap_or(f64::NAN)
}

/// Everything about one REV.
#[derive(Debug, Clone, PartialEq)]
pub struct RevAverages {
    /// The REV as built in the current state.
    pub rev: Rev,
    /// Its geometry in the reference configuration (the kinematics' geometry).
    pub reference_geometry: RevGeometry,
    pub particles: ParticleStresses,
    pub stress: RevStress,
    pub kinematics: RevKinematics,
    pub work: WorkSplit,
}

/// The two states of an evaluation and what is built once per pair of states.
pub struct FieldContext<'a> {
    pub reference: &'a SimState,
    pub current: &'a SimState,
    pub index: ContactIndex,
    same_positions: bool,
}

impl<'a> FieldContext<'a> {
    /// Indexes `current` for REVs of diameter up to `d_r` (m).
    pub fn new(reference: &'a SimState, current: &'a SimState, d_r: f64) -> Self {
        let index = ContactIndex::with_grid(current, 0.5 * d_r);
        let same_positions = reference.particles.position == current.particles.position;
        Self { reference, current, index, same_positions }
    }

    /// The REV of diameter `d_r` (m) around grain `centre`, built in the current state (members,
    /// boundary and the stress geometry of the current configuration; stresses from the current
    /// loads), with the kinematics measured from the reference state in the reference geometry
    /// of the same members.
    pub fn evaluate(&self, centre: usize, d_r: f64) -> Result<RevAverages, RevError> {
        let loads = LoadContext::new(self.current, &self.index);
        self.evaluate_with(&loads, centre, d_r)
    }

    /// [`FieldContext::evaluate`] with a prebuilt [`LoadContext`] of the current state.
    pub fn evaluate_with(&self, loads: &LoadContext, centre: usize, d_r: f64) -> Result<RevAverages, RevError> {
        let (reference, current) = (self.reference, self.current);
        let rev = build_rev_indexed(current, &self.index, centre, d_r)?;
        let (x0, phi0) = (&reference.particles.position, &reference.particles.rotation);
        let reference_geometry = if self.same_positions {
            rev.geometry.clone()
        } else {
            let x0 = super::rev::unwrapped_around(&reference.periodic, x0, centre);
            rev.geometry.carried(&x0, &current.particles.radius, centre, d_r, &rev.members)?
        };
        let kinematics = rev_kinematics_in(current, &rev, &reference_geometry, x0, phi0)?;
        let particles = particle_stresses(loads, &rev);
        let stress = rev_stress_from(loads, &rev, &particles);
        let work = WorkSplit::new(&stress, &kinematics);
        Ok(RevAverages { rev, reference_geometry, particles, stress, kinematics, work })
    }
}

/// One REV of a field study: its centre grain, size, checks and the norms of §6.
/// Units: stresses Pa, couple stresses and stress moments N/m, rotations rad, curvature rad/m,
/// gradients of microstrain 1/m, work J/m³. Every number is NaN when `error` says why the REV
/// has no averages.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RevRow {
    pub id: usize,
    /// Centre grain position in the current state, m.
    pub position: [f64; 3],
    pub members: usize,
    /// Grains of ∂R (a contact or bond with something outside) and vertices of the hull.
    pub boundary: usize,
    pub hull_vertices: usize,
    /// Intact bonds with at least one member.
    pub bonds: usize,
    /// V_R in the current configuration, m³.
    pub volume: f64,
    /// ν_R (current configuration).
    pub solid_fraction: f64,
    /// Isoperimetric quality 36π V_R²/A³ of the hull (1 for a ball, 0.30 for a regular
    /// tetrahedron, → 0 for a flat one): the smallest REVs of a polydisperse packing are often
    /// slivers whose boundary averages amplify the grain-scale scatter (area/V_R is large).
    pub hull_quality: f64,
    /// Largest patch-test residual of the two configurations (see `RevGeometry`): the relative
    /// error an affine field's gradient can have; round-off (a check).
    pub patch_residual: f64,
    /// |Σ_∂R f_ex|, N.
    pub resultant: f64,
    /// ||⟨T⟩ − Love–Weber||, Pa.
    pub love_weber_gap: f64,
    /// ||⟨T_M⟩ − (1/V_R) Σ V_P(i)R T_M^(i)||, Pa.
    pub particle_stress_gap: f64,
    /// ||⟨T⟩||.
    pub cauchy: f64,
    /// |axl⟨T⟩|: the skew-symmetric stress.
    pub cauchy_skew: f64,
    /// ||⟨M⟩||.
    pub stress_moment: f64,
    /// ||⟨M̄⟩||.
    pub couple: f64,
    /// ||⟨T_M⟩||.
    pub particle_stress: f64,
    /// |axl⟨T_M⟩|.
    pub particle_stress_skew: f64,
    /// ||⟨T_M − T⟩||.
    pub stress_difference: f64,
    /// ||⟨M̃⟩|| (third order).
    pub dyadic_difference: f64,
    /// ||sym₍₁₂₎⟨μ̄d⟩|| = ||sym₍₁₂₎⟨M̄d_M⟩|| (third order).
    pub dyadic_moment_sym: f64,
    /// ||⟨ε⟩||.
    pub strain: f64,
    /// |ϕ|.
    pub rotation: f64,
    /// ||⟨κ̄⟩||.
    pub curvature: f64,
    /// |⟨(ϕ_m)_B⟩|.
    pub microrotation: f64,
    /// ||⟨(ε_m)_B⟩||.
    pub microstrain: f64,
    /// ||⟨Grad (ε_m)_B⟩|| (third order).
    pub microstrain_gradient: f64,
    /// ||sym⟨ε̄⟩|| of the micromorphic (micropolar, without bonds) strain.
    pub micromorphic_strain_sym: f64,
    /// |⟨ē⟩| = |axl⟨ε̄⟩|.
    pub micromorphic_strain_axial: f64,
    /// W_sf, W_mp, W_ms.
    pub w_sf: f64,
    pub w_mp: f64,
    pub w_ms: f64,
    /// |W_mp|/Σ|W| and |W_ms|/Σ|W|: NaN for an REV that did no work (e.g. at the reference).
    pub micropolar_share: f64,
    pub microstrain_share: f64,
    /// Empty, or why the REV has no averages (then the numbers are NaN).
    pub error: String,
}

/// One REV's tensors, as the lab's inspector shows them and the recording logs them for a
/// pinned REV (SI: Pa, N/m, 1, rad/m, J/m³).
#[derive(Debug, Clone)]
pub struct RevTensors {
    /// ⟨T⟩.
    pub cauchy: Matrix3<f64>,
    /// ⟨M̄⟩.
    pub couple: Matrix3<f64>,
    /// ⟨T_M − T⟩.
    pub stress_difference: Matrix3<f64>,
    /// ⟨ε⟩.
    pub strain: Matrix3<f64>,
    /// ⟨κ̄⟩.
    pub curvature: Matrix3<f64>,
    /// ⟨(ε_m)_B⟩.
    pub microstrain: Matrix3<f64>,
    /// Rotation of the REV, rad.
    pub rotation: Vector3<f64>,
    pub work: WorkSplit,
}

impl RevTensors {
    pub fn new(s: &RevStress, k: &RevKinematics, w: &WorkSplit) -> Self {
        RevTensors {
            cauchy: s.cauchy,
            couple: s.couple,
            stress_difference: s.stress_difference,
            strain: k.strain,
            curvature: k.curvature,
            microstrain: k.microstrain,
            rotation: k.rotation,
            work: *w,
        }
    }

    /// The tensors by name (the recording's entity names), with their unit.
    pub fn named(&self) -> [(&'static str, &'static str, &Matrix3<f64>); 6] {
        [
            ("cauchy", "Pa", &self.cauchy),
            ("couple", "N/m", &self.couple),
            ("stress_difference", "Pa", &self.stress_difference),
            ("strain", "1", &self.strain),
            ("curvature", "rad/m", &self.curvature),
            ("microstrain", "1", &self.microstrain),
        ]
    }

    /// Whether every number is finite (the window test asserts it).
    pub fn all_finite(&self) -> bool {
        let m = [self.cauchy, self.couple, self.stress_difference, self.strain, self.curvature, self.microstrain];
        m.iter().all(|m| m.iter().all(|v| v.is_finite()))
            && self.rotation.iter().all(|v| v.is_finite())
            && [self.work.w_sf, self.work.w_mp, self.work.w_ms].iter().all(|v| v.is_finite())
    }
}

impl RevRow {
    /// The row of a REV that could not be evaluated.
    pub fn failed(id: usize, position: Vector3<f64>, error: String) -> Self {
        let nan = f64::NAN;
        RevRow {
            id,
            position: [position.x, position.y, position.z],
            members: 0,
            boundary: 0,
            hull_vertices: 0,
            bonds: 0,
            volume: nan,
            solid_fraction: nan,
            hull_quality: nan,
            patch_residual: nan,
            resultant: nan,
            love_weber_gap: nan,
            particle_stress_gap: nan,
            cauchy: nan,
            cauchy_skew: nan,
            stress_moment: nan,
            couple: nan,
            particle_stress: nan,
            particle_stress_skew: nan,
            stress_difference: nan,
            dyadic_difference: nan,
            dyadic_moment_sym: nan,
            strain: nan,
            rotation: nan,
            curvature: nan,
            microrotation: nan,
            microstrain: nan,
            microstrain_gradient: nan,
            micromorphic_strain_sym: nan,
            micromorphic_strain_axial: nan,
            w_sf: nan,
            w_mp: nan,
            w_ms: nan,
            micropolar_share: nan,
            microstrain_share: nan,
            error,
        }
    }

    /// The norms of one evaluated REV.
    pub fn new(id: usize, position: Vector3<f64>, a: &RevAverages) -> Self {
        let (s, k, w) = (&a.stress, &a.kinematics, &a.work);
        let g = &a.rev.geometry;
        RevRow {
            id,
            position: [position.x, position.y, position.z],
            members: a.rev.members.len(),
            boundary: a.rev.boundary.len(),
            hull_vertices: g.surface.len(),
            bonds: a.rev.bonds.len(),
            volume: g.volume,
            solid_fraction: g.solid_fraction,
            hull_quality: 36.0 * std::f64::consts::PI * g.volume * g.volume / g.area.powi(3),
            patch_residual: g.patch_residual.max(k.patch_residual),
            resultant: s.resultant.norm(),
            love_weber_gap: spectral_norm(&(s.cauchy - s.love_weber)),
            particle_stress_gap: spectral_norm(&(s.particle_stress - s.particle_stress_volume)),
            cauchy: spectral_norm(&s.cauchy),
            cauchy_skew: axial(&s.cauchy).norm(),
            stress_moment: spectral_norm(&s.stress_moment),
            couple: spectral_norm(&s.couple),
            particle_stress: spectral_norm(&s.particle_stress),
            particle_stress_skew: axial(&s.particle_stress).norm(),
            stress_difference: spectral_norm(&s.stress_difference),
            dyadic_difference: norm3(&s.dyadic_difference),
            dyadic_moment_sym: norm3(&sym12(&s.dyadic_moment)),
            strain: spectral_norm(&k.strain),
            rotation: k.rotation.norm(),
            curvature: spectral_norm(&k.curvature),
            microrotation: k.microrotation.norm(),
            microstrain: spectral_norm(&k.microstrain),
            microstrain_gradient: norm3(&k.microstrain_gradient),
            micromorphic_strain_sym: spectral_norm(&sym(&k.micromorphic_strain)),
            micromorphic_strain_axial: k.micromorphic_axial.norm(),
            w_sf: w.w_sf,
            w_mp: w.w_mp,
            w_ms: w.w_ms,
            micropolar_share: w.micropolar_share(),
            microstrain_share: w.microstrain_share(),
            error: String::new(),
        }
    }

    /// Whether the REV has averages.
    pub fn is_ok(&self) -> bool {
        self.error.is_empty()
    }
}

/// A scalar of [`RevRow`] that studies can pick by name.
#[derive(Debug, Clone, Copy)]
pub struct Quantity {
    /// Column name in the CSVs and on the command line.
    pub name: &'static str,
    /// How the thesis writes it (chart labels).
    pub symbol: &'static str,
    /// SI unit ("1" for dimensionless).
    pub unit: &'static str,
    pub get: fn(&RevRow) -> f64,
}

/// Every scalar of a [`RevRow`], in CSV column order: checks, the stress norms, the
/// deformation norms, the work split.
pub const QUANTITIES: &[Quantity] = &[
    Quantity { name: "volume", symbol: "V_R", unit: "m³", get: |r| r.volume },
    Quantity { name: "solid_fraction", symbol: "ν_R", unit: "1", get: |r| r.solid_fraction },
    Quantity { name: "hull_quality", symbol: "36π V²/A³", unit: "1", get: |r| r.hull_quality },
    Quantity { name: "patch_residual", symbol: "patch residual", unit: "1", get: |r| r.patch_residual },
    Quantity { name: "resultant", symbol: "|Σ f_ex|", unit: "N", get: |r| r.resultant },
    Quantity { name: "love_weber_gap", symbol: "||⟨T⟩ − T_LW||", unit: "Pa", get: |r| r.love_weber_gap },
    Quantity { name: "particle_stress_gap", symbol: "||⟨T_M⟩ − ⟨T_M⟩_V||", unit: "Pa", get: |r| r.particle_stress_gap },
    Quantity { name: "cauchy", symbol: "||⟨T⟩||", unit: "Pa", get: |r| r.cauchy },
    Quantity { name: "cauchy_skew", symbol: "|axl⟨T⟩|", unit: "Pa", get: |r| r.cauchy_skew },
    Quantity { name: "stress_moment", symbol: "||⟨M⟩||", unit: "N/m", get: |r| r.stress_moment },
    Quantity { name: "couple", symbol: "||⟨M̄⟩||", unit: "N/m", get: |r| r.couple },
    Quantity { name: "particle_stress", symbol: "||⟨T_M⟩||", unit: "Pa", get: |r| r.particle_stress },
    Quantity { name: "particle_stress_skew", symbol: "|axl⟨T_M⟩|", unit: "Pa", get: |r| r.particle_stress_skew },
    Quantity { name: "stress_difference", symbol: "||⟨T_M − T⟩||", unit: "Pa", get: |r| r.stress_difference },
    Quantity { name: "dyadic_difference", symbol: "||⟨M̃⟩||", unit: "N/m", get: |r| r.dyadic_difference },
    Quantity { name: "dyadic_moment_sym", symbol: "||sym⟨μ̄d⟩||", unit: "N/m", get: |r| r.dyadic_moment_sym },
    Quantity { name: "strain", symbol: "||⟨ε⟩||", unit: "1", get: |r| r.strain },
    Quantity { name: "rotation", symbol: "|ϕ|", unit: "rad", get: |r| r.rotation },
    Quantity { name: "curvature", symbol: "||⟨κ̄⟩||", unit: "rad/m", get: |r| r.curvature },
    Quantity { name: "microrotation", symbol: "|⟨(ϕ_m)_B⟩|", unit: "rad", get: |r| r.microrotation },
    Quantity { name: "microstrain", symbol: "||⟨(ε_m)_B⟩||", unit: "1", get: |r| r.microstrain },
    Quantity { name: "microstrain_gradient", symbol: "||⟨Grad(ε_m)_B⟩||", unit: "1/m", get: |r| r.microstrain_gradient },
    Quantity { name: "micromorphic_strain_sym", symbol: "||sym⟨ε̄⟩||", unit: "1", get: |r| r.micromorphic_strain_sym },
    Quantity { name: "micromorphic_strain_axial", symbol: "|⟨ē⟩|", unit: "rad", get: |r| r.micromorphic_strain_axial },
    Quantity { name: "w_sf", symbol: "W_sf", unit: "J/m³", get: |r| r.w_sf },
    Quantity { name: "w_mp", symbol: "W_mp", unit: "J/m³", get: |r| r.w_mp },
    Quantity { name: "w_ms", symbol: "W_ms", unit: "J/m³", get: |r| r.w_ms },
    Quantity { name: "micropolar_share", symbol: "|W_mp|/W", unit: "1", get: |r| r.micropolar_share },
    Quantity { name: "microstrain_share", symbol: "|W_ms|/W", unit: "1", get: |r| r.microstrain_share },
];

/// The overlay norms of HOMOGENISATION.md §6, in the thesis's order.
pub const OVERLAY_NORMS: &[&str] = &[
    "stress_difference",
    "dyadic_difference",
    "dyadic_moment_sym",
    "couple",
    "cauchy_skew",
    "microstrain",
    "microstrain_gradient",
    "curvature",
    "micromorphic_strain_axial",
    "micromorphic_strain_sym",
];

/// The quantity called `name`, or an error listing the names.
pub fn quantity(name: &str) -> Result<&'static Quantity, String> {
    QUANTITIES
        .iter()
        .find(|q| q.name == name)
        .ok_or_else(|| format!("unknown quantity '{name}'; known: {}", QUANTITIES.iter().map(|q| q.name).collect::<Vec<_>>().join(", ")))
}

/// CSV header of [`RevRow::csv_line`].
pub fn csv_header() -> String {
    let mut h = String::from("id,x,y,z,members,boundary,hull_vertices,bonds");
    for q in QUANTITIES {
        h.push(',');
        h.push_str(q.name);
    }
    h.push_str(",error\n");
    h
}

impl RevRow {
    /// One CSV line (with the newline) in the order of [`csv_header`]; the error is quoted.
    pub fn csv_line(&self) -> String {
        let p = self.position;
        let mut s =
            format!("{},{},{},{},{},{},{},{}", self.id, p[0], p[1], p[2], self.members, self.boundary, self.hull_vertices, self.bonds);
        for q in QUANTITIES {
            s.push(',');
            s.push_str(&(q.get)(self).to_string());
        }
        s.push_str(&format!(",\"{}\"\n", self.error.replace('"', "'")));
        s
    }
}

/// The REVs of diameter `d_r` (m) around each grain of `centres` in `current`, kinematics from
/// `reference` (see [`FieldContext::evaluate`]); rows in the order of `centres`. Runs on rayon's
/// global pool; every REV is independent, so the rows do not depend on the thread count.
pub fn rev_rows(reference: &SimState, current: &SimState, centres: &[usize], d_r: f64) -> Vec<RevRow> {
    let ctx = FieldContext::new(reference, current, d_r);
    let loads = LoadContext::new(current, &ctx.index);
    use rayon::prelude::*;
    centres
        .par_iter()
        .map(|&id| {
            let x = current.particles.position.get(id).copied().unwrap_or_else(|| Vector3::repeat(f64::NAN));
            match ctx.evaluate_with(&loads, id, d_r) {
                Ok(a) => RevRow::new(id, x, &a),
                Err(e) => RevRow::failed(id, x, e.to_string()),
            }
        })
        .collect()
}

/// The REV field of a run: one REV of diameter `d_r` (m) around every grain of `current`
/// (membrane nodes are no grains and get no row), in grain order.
pub fn rev_field(reference: &SimState, current: &SimState, d_r: f64) -> Vec<RevRow> {
    rev_rows(reference, current, &grains(current), d_r)
}

/// The grains of `state` (every particle but the membrane nodes), ascending.
pub fn grains(state: &SimState) -> Vec<usize> {
    let mut grain = vec![true; state.particles.len()];
    for m in &state.membranes {
        for &n in &m.nodes {
            if let Some(g) = grain.get_mut(n as usize) {
                *g = false;
            }
        }
    }
    (0..grain.len()).filter(|&i| grain[i]).collect()
}
