//! Materials of grains and walls, and the per-pair contact parameters mixed from them.
//!
//! Mixing rules (stated once, here; MODEL.md §3–5 and `verification/cases.toml` conventions):
//! - effective modulus: 1/E* = (1−ν₁²)/E₁ + (1−ν₂²)/E₂ (textbook, the default) or, with
//!   [`HertzModulus::Thesis`], 1/E* = (1−ν₁)/E₁ + (1−ν₂)/E₂, which reproduces the thesis's
//!   K_n = E/(2(1−ν)) (4.13) for identical materials. A `rigid` material adds no compliance.
//! - effective shear modulus (Mindlin tangential law): 1/G* = (2−ν₁)/G₁ + (2−ν₂)/G₂.
//! - stiffnesses given per material (linear K_n^lin, constant K_t): springs of the two bodies
//!   are *not* put in series; the pair gets the harmonic mean 2k₁k₂/(k₁+k₂), which is k for
//!   identical materials (as the thesis uses them) and the grain's own k against a rigid wall.
//! - damping coefficients, restitution, friction coefficients, rolling shape coefficient c_s
//!   and the rolling limit factor ζ: geometric mean √(a₁a₂) (the LAMMPS `pair granular`
//!   convention), which is the value itself for identical materials.
//! - the normal law, modulus convention and tangential-stiffness model must agree between
//!   the two materials of a pair (a mixed Hertz/linear pair has no defined law): checked
//!   when the table is built.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::dem::laws::restitution::{linear_damping_ratio, linear_restitution, tsuji_coefficient};

/// Which normal force law a material uses (MODEL.md §3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum NormalLawKind {
    /// Hertz (4.15): f_n = (4/3) E* √(R*) δ^{3/2} + damping.
    Hertz,
    /// Linear (4.16): f_n = K_n^lin δ + D_n δ̇.
    Linear,
}

/// Which effective-modulus convention the Hertz law uses (MODEL.md §3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum HertzModulus {
    /// E* = E/(2(1−ν²)) for identical spheres: the textbook value, used by the Chung & Ooi benchmarks.
    #[default]
    Textbook,
    /// K_n = E/(2(1−ν)) as printed in the thesis (4.13).
    Thesis,
}

/// Normal damping of a material.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum NormalDamping {
    /// No damping: elastic contact.
    None,
    /// Constant dashpot D_n in N·s/m, as in the thesis (4.15), (4.16). The restitution it
    /// gives depends on the impact speed under Hertz and on m* under either law.
    Coefficient(f64),
    /// Target coefficient of restitution e ∈ (0, 1], realised by the clamped contact
    /// (force-end, MODEL.md §3; [`crate::dem::laws::restitution`]). Linear law:
    /// D_n = 2ζ√(m* K_n^lin) with ζ the force-end ratio of e. Hertz law: Tsuji-type damping
    /// D_n = α √(m* k_h) δ^{1/4} (k_h = (4/3)E*√R*), with α the force-end coefficient of e,
    /// which makes e independent of the impact speed. A fixed or prescribed partner has
    /// infinite mass in m*.
    Restitution(f64),
}

/// Tangential spring stiffness model (MODEL.md §4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum TangentialStiffness {
    /// Constant K_t in N/m, as in the thesis (4.17) (Table 5.1: 500 N/mm).
    Constant(f64),
    /// Mindlin no-slip stiffness K_t = 8 G* √(R* δ) (the LAMMPS/LIGGGHTS Hertz–Mindlin choice).
    Mindlin,
}

/// One material, all values SI.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Name scenes refer to.
    pub name: String,
    /// Density ρ in kg/m³ (grains only; walls ignore it).
    pub density: f64,
    /// Young's modulus E in Pa.
    pub youngs_modulus: f64,
    /// Poisson ratio ν, dimensionless, in (−1, 0.5).
    pub poisson_ratio: f64,
    /// A rigid body (wall, platen) adds no compliance to E* or G*.
    pub rigid: bool,
    /// Normal law.
    pub normal_law: NormalLawKind,
    /// Hertz modulus convention.
    pub modulus: HertzModulus,
    /// Linear normal stiffness K_n^lin in N/m; required by the linear law and by rolling
    /// resistance (4.21).
    pub linear_stiffness: Option<f64>,
    /// Normal damping.
    pub normal_damping: NormalDamping,
    /// Tangential stiffness model.
    pub tangential_stiffness: TangentialStiffness,
    /// Tangential dashpot D_t in N·s/m, acting only while sticking (4.17).
    pub tangential_damping: f64,
    /// Static friction coefficient μ_s.
    pub static_friction: f64,
    /// Dynamic (sliding) friction coefficient μ_d ≤ μ_s.
    pub dynamic_friction: f64,
    /// Rolling-resistance shape coefficient c_s (4.20); 0 switches rolling resistance off.
    pub rolling_shape: f64,
    /// Rolling limit factor ζ of (4.24); 2.1 by default (Fig 4.4).
    pub rolling_limit: f64,
    /// Rolling dashpot factor: D_ϕ = D_n R²/4 (4.22) is used when true.
    pub rolling_damping: bool,
    /// Whether two particles of this material touch each other (default true). Membrane
    /// particles overlap their neighbours by design and are joined by springs instead.
    #[serde(default = "yes")]
    pub self_contact: bool,
    /// A frictionless rigid surface (default false): grains touching it feel no tangential
    /// force, whatever their own friction (lubricated plane-strain walls). A rigid wall
    /// otherwise takes the grain's friction coefficients.
    #[serde(default)]
    pub smooth: bool,
}

fn yes() -> bool {
    true
}

impl Material {
    /// An elastic, frictionless Hertz material (textbook E*, no damping, no rolling
    /// resistance, ζ = 2.1) with density `density` (kg/m³), Young's modulus `youngs_modulus`
    /// (Pa) and Poisson ratio `poisson_ratio`; set the other fields with struct update syntax.
    pub fn elastic(name: &str, density: f64, youngs_modulus: f64, poisson_ratio: f64) -> Self {
        Self {
            name: name.into(),
            density,
            youngs_modulus,
            poisson_ratio,
            rigid: false,
            normal_law: NormalLawKind::Hertz,
            modulus: HertzModulus::Textbook,
            linear_stiffness: None,
            normal_damping: NormalDamping::None,
            tangential_stiffness: TangentialStiffness::Constant(0.0),
            tangential_damping: 0.0,
            static_friction: 0.0,
            dynamic_friction: 0.0,
            rolling_shape: 0.0,
            rolling_limit: 2.1,
            rolling_damping: false,
            self_contact: true,
            smooth: false,
        }
    }

    /// Shear modulus G = E/(2(1+ν)) in Pa.
    pub fn shear_modulus(&self) -> f64 {
        self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))
    }
}

/// Errors found when materials are combined into pair laws.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum MaterialError {
    #[error("materials '{a}' and '{b}' use different {what}; a contact between them has no defined law")]
    Incompatible { a: String, b: String, what: &'static str },
    #[error("material '{name}': the linear normal law needs `linear_stiffness`")]
    MissingLinearStiffness { name: String },
    #[error("material '{name}': rolling resistance (rolling_shape = {c_s}) needs `linear_stiffness` for K_ϕ (4.21)")]
    RollingNeedsStiffness { name: String, c_s: f64 },
    #[error("two rigid materials '{a}' and '{b}' cannot be in contact")]
    BothRigid { a: String, b: String },
}

/// Normal law of one material pair, mixed and ready for the pair loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum PairNormal {
    /// Hertz with effective modulus `e_star` (Pa) and damping.
    Hertz { e_star: f64, damping: HertzDampingParams },
    /// Linear with stiffness `k` (N/m) and damping.
    Linear { k: f64, damping: LinearDampingParams },
}

impl PairNormal {
    /// The coefficient of restitution this law realises for a pair of effective mass `m_star`
    /// (kg), force-end ([`crate::dem::laws::restitution`]): exact for the linear law and for
    /// Tsuji damping (at any impact speed); `None` for a constant D_n under Hertz, whose
    /// restitution falls with the impact speed.
    pub fn restitution(&self, m_star: f64) -> Option<f64> {
        match *self {
            PairNormal::Linear { k, damping } => Some(linear_restitution(match damping {
                LinearDampingParams::Constant(d) => d / (2.0 * (m_star * k).sqrt()),
                LinearDampingParams::Ratio(zeta) => zeta,
            })),
            PairNormal::Hertz { damping: HertzDampingParams::Tsuji { factor }, .. } => {
                // factor = α √(2/3) and α = √5 ζ.
                Some(linear_restitution(factor * (1.5f64).sqrt() / 5f64.sqrt()))
            }
            PairNormal::Hertz { damping: HertzDampingParams::Constant(d), .. } => (d == 0.0).then_some(1.0),
        }
    }
}

/// Hertz damping, resolved.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum HertzDampingParams {
    /// Constant D_n in N·s/m (0 = elastic).
    Constant(f64),
    /// Tsuji-type: D_n = `factor` √(m* S_n), S_n = 2E*√(R*δ) the tangent stiffness; factor =
    /// α √(2/3) for the Tsuji coefficient α of f = k_h δ^{3/2} + α √(m* k_h) δ^{1/4} δ̇.
    Tsuji { factor: f64 },
}

/// Linear damping, resolved.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum LinearDampingParams {
    /// Constant D_n in N·s/m (0 = elastic).
    Constant(f64),
    /// Damping ratio ζ: D_n = 2ζ√(m* k).
    Ratio(f64),
}

/// Contact parameters of one material pair (MODEL.md §3–5), all SI.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairParams {
    pub normal: PairNormal,
    /// Tangential stiffness: constant K_t (N/m) or Mindlin with G* (Pa).
    pub tangential: PairTangential,
    /// Tangential dashpot D_t, N·s/m.
    pub tangential_damping: f64,
    pub static_friction: f64,
    pub dynamic_friction: f64,
    /// c_s of (4.20); 0 = no rolling resistance.
    pub rolling_shape: f64,
    /// ζ of (4.24).
    pub rolling_limit: f64,
    /// Linear stiffness used for K_ϕ (4.21) and the elastic limit moment; N/m.
    pub rolling_stiffness: f64,
    /// Whether D_ϕ = D_n R²/4 (4.22) is applied.
    pub rolling_damping: bool,
}

impl PairParams {
    /// The rolling spring K_ϕ = k R²/4 with R = c_s r_ij (4.20)–(4.21), N·m/rad, of a contact
    /// of common radius `r_ij` (m); 0 without rolling resistance.
    pub fn rolling_spring(&self, r_ij: f64) -> f64 {
        if self.rolling_shape > 0.0 { self.rolling_stiffness * (self.rolling_shape * r_ij).powi(2) / 4.0 } else { 0.0 }
    }
}

/// Tangential stiffness, resolved.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum PairTangential {
    Constant(f64),
    Mindlin { g_star: f64 },
}

impl PairTangential {
    /// K_t in N/m at overlap `delta` (m) and effective radius `r_star` (m): the constant, or
    /// Mindlin's 8 G* √(R* δ) (MODEL.md §4).
    #[inline(always)]
    pub fn stiffness(&self, r_star: f64, delta: f64) -> f64 {
        match *self {
            PairTangential::Constant(kt) => kt,
            PairTangential::Mindlin { g_star } => 8.0 * g_star * (r_star * delta).sqrt(),
        }
    }
}

fn geometric_mean(a: f64, b: f64) -> f64 {
    (a * b).sqrt()
}

fn harmonic_mean(a: f64, b: f64) -> f64 {
    if a + b == 0.0 { 0.0 } else { 2.0 * a * b / (a + b) }
}

/// Stiffness of a pair when one side may be rigid: harmonic mean, or the compliant side's value.
fn pair_stiffness(a: &Material, ka: f64, b: &Material, kb: f64) -> f64 {
    match (a.rigid, b.rigid) {
        (true, false) => kb,
        (false, true) => ka,
        _ => harmonic_mean(ka, kb),
    }
}

/// Mixes two materials into the parameters of their contact.
pub fn mix(a: &Material, b: &Material) -> Result<PairParams, MaterialError> {
    if a.rigid && b.rigid {
        return Err(MaterialError::BothRigid { a: a.name.clone(), b: b.name.clone() });
    }
    let incompatible = |what| MaterialError::Incompatible { a: a.name.clone(), b: b.name.clone(), what };
    // A rigid wall takes the grain's law, whatever its own says.
    let (law, modulus) = match (a.rigid, b.rigid) {
        (true, false) => (b.normal_law, b.modulus),
        (false, true) => (a.normal_law, a.modulus),
        _ => {
            if a.normal_law != b.normal_law {
                return Err(incompatible("normal laws"));
            }
            if a.normal_law == NormalLawKind::Hertz && a.modulus != b.modulus {
                return Err(incompatible("Hertz modulus conventions"));
            }
            (a.normal_law, a.modulus)
        }
    };
    let compliance = |m: &Material| -> f64 {
        if m.rigid {
            return 0.0;
        }
        match modulus {
            HertzModulus::Textbook => (1.0 - m.poisson_ratio * m.poisson_ratio) / m.youngs_modulus,
            HertzModulus::Thesis => (1.0 - m.poisson_ratio) / m.youngs_modulus,
        }
    };
    let damping = |m: &Material| m.normal_damping;
    let mixed_damping = match (damping(a), damping(b)) {
        (NormalDamping::None, NormalDamping::None) => NormalDamping::None,
        (NormalDamping::Coefficient(x), NormalDamping::Coefficient(y)) => NormalDamping::Coefficient(if a.rigid {
            y
        } else if b.rigid {
            x
        } else {
            geometric_mean(x, y)
        }),
        (NormalDamping::Restitution(x), NormalDamping::Restitution(y)) => NormalDamping::Restitution(if a.rigid {
            y
        } else if b.rigid {
            x
        } else {
            geometric_mean(x, y)
        }),
        // A rigid partner with no damping of its own takes the grain's.
        (d, NormalDamping::None) if b.rigid => d,
        (NormalDamping::None, d) if a.rigid => d,
        _ => return Err(incompatible("normal damping models")),
    };
    let linear_k = |m: &Material| m.linear_stiffness;
    let k_lin = match (linear_k(a), linear_k(b)) {
        (Some(x), Some(y)) => Some(pair_stiffness(a, x, b, y)),
        (Some(x), None) if b.rigid => Some(x),
        (None, Some(y)) if a.rigid => Some(y),
        _ => None,
    };
    let normal = match law {
        NormalLawKind::Hertz => {
            let c = compliance(a) + compliance(b);
            let damping = match mixed_damping {
                NormalDamping::None => HertzDampingParams::Constant(0.0),
                NormalDamping::Coefficient(d) => HertzDampingParams::Constant(d),
                NormalDamping::Restitution(e) => HertzDampingParams::Tsuji { factor: tsuji_coefficient(e) * (2.0f64 / 3.0).sqrt() },
            };
            PairNormal::Hertz { e_star: 1.0 / c, damping }
        }
        NormalLawKind::Linear => {
            let grain = if a.rigid { b } else { a };
            let k = k_lin.ok_or_else(|| MaterialError::MissingLinearStiffness { name: grain.name.clone() })?;
            let damping = match mixed_damping {
                NormalDamping::None => LinearDampingParams::Constant(0.0),
                NormalDamping::Coefficient(d) => LinearDampingParams::Constant(d),
                NormalDamping::Restitution(e) => LinearDampingParams::Ratio(linear_damping_ratio(e)),
            };
            PairNormal::Linear { k, damping }
        }
    };
    let tangential = match (a.tangential_stiffness, b.tangential_stiffness) {
        (TangentialStiffness::Constant(x), TangentialStiffness::Constant(y)) => PairTangential::Constant(pair_stiffness(a, x, b, y)),
        (TangentialStiffness::Mindlin, TangentialStiffness::Mindlin) => {
            let cg = |m: &Material| {
                if m.rigid { 0.0 } else { (2.0 - m.poisson_ratio) / m.shear_modulus() }
            };
            PairTangential::Mindlin { g_star: 1.0 / (cg(a) + cg(b)) }
        }
        (t, _) if b.rigid => match t {
            TangentialStiffness::Constant(x) => PairTangential::Constant(x),
            TangentialStiffness::Mindlin => PairTangential::Mindlin { g_star: a.shear_modulus() / (2.0 - a.poisson_ratio) },
        },
        (_, t) if a.rigid => match t {
            TangentialStiffness::Constant(y) => PairTangential::Constant(y),
            TangentialStiffness::Mindlin => PairTangential::Mindlin { g_star: b.shear_modulus() / (2.0 - b.poisson_ratio) },
        },
        _ => return Err(incompatible("tangential stiffness models")),
    };
    let pick = |x: f64, y: f64| {
        if a.rigid {
            y
        } else if b.rigid {
            x
        } else {
            geometric_mean(x, y)
        }
    };
    let smooth = (a.rigid && a.smooth) || (b.rigid && b.smooth);
    let rolling_shape = if smooth { 0.0 } else { pick(a.rolling_shape, b.rolling_shape) };
    let rolling_stiffness = match (rolling_shape > 0.0, k_lin) {
        (false, _) => 0.0,
        (true, Some(k)) => k,
        (true, None) => {
            let grain = if a.rigid { b } else { a };
            return Err(MaterialError::RollingNeedsStiffness { name: grain.name.clone(), c_s: rolling_shape });
        }
    };
    Ok(PairParams {
        normal,
        tangential,
        tangential_damping: pick(a.tangential_damping, b.tangential_damping),
        static_friction: if smooth { 0.0 } else { pick(a.static_friction, b.static_friction) },
        dynamic_friction: if smooth { 0.0 } else { pick(a.dynamic_friction, b.dynamic_friction) },
        rolling_shape,
        rolling_limit: pick(a.rolling_limit, b.rolling_limit),
        rolling_stiffness,
        rolling_damping: a.rolling_damping || b.rolling_damping,
    })
}

/// Symmetric table of mixed pair parameters, indexed by material indices.
///
/// A pair of materials that cannot be mixed (different normal laws, two rigid bodies) is not
/// an error until two such bodies come within reach: a scene may hold a Hertz pair and a
/// linear pair side by side. The simulation checks every candidate pair when it lists it.
#[derive(Debug, Clone)]
pub struct PairTable {
    count: usize,
    /// Row-major `count × count`.
    entries: Vec<Result<PairParams, MaterialError>>,
}

impl PairTable {
    /// Mixes every pair of `materials`.
    pub fn build(materials: &[Material]) -> Self {
        let count = materials.len();
        let mut entries = Vec::with_capacity(count * count);
        for a in 0..count {
            for b in 0..count {
                entries.push(mix(&materials[a], &materials[b]));
            }
        }
        Self { count, entries }
    }

    /// Whether any pair of materials has rolling resistance (then the contacts keep rolling
    /// histories).
    pub fn any_rolling(&self) -> bool {
        self.entries.iter().any(|e| e.as_ref().is_ok_and(|p| p.rolling_shape > 0.0))
    }

    /// Parameters of the pair (a, b). Only called for pairs [`PairTable::check`] accepted.
    #[inline]
    pub fn get(&self, a: u16, b: u16) -> &PairParams {
        self.entries[a as usize * self.count + b as usize].as_ref().expect("pair checked when listed")
    }

    /// Parameters of the pair (a, b), if it has a law.
    pub fn try_get(&self, a: u16, b: u16) -> Option<&PairParams> {
        self.entries.get(a as usize * self.count + b as usize).and_then(|p| p.as_ref().ok())
    }

    /// Why the pair (a, b) has no law, if it has none.
    pub fn check(&self, a: u16, b: u16) -> Result<(), MaterialError> {
        match &self.entries[a as usize * self.count + b as usize] {
            Ok(_) => Ok(()),
            Err(e) => Err(e.clone()),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub fn glass() -> Material {
        Material {
            tangential_stiffness: TangentialStiffness::Mindlin,
            static_friction: 0.35,
            dynamic_friction: 0.35,
            ..Material::elastic("glass", 2800.0, 4.8e10, 0.2)
        }
    }

    #[test]
    fn identical_spheres_mix_to_textbook_e_star() {
        // cases.toml CO-T1: E* = E/(2(1−ν²)) = 4.8e10/(2·0.96) = 2.5e10 Pa.
        let p = mix(&glass(), &glass()).unwrap();
        let PairNormal::Hertz { e_star, .. } = p.normal else { panic!() };
        assert!((e_star - 2.5e10).abs() < 1.0);
    }

    #[test]
    fn thesis_modulus_is_e_over_2_1_minus_nu() {
        let mut g = glass();
        g.modulus = HertzModulus::Thesis;
        let PairNormal::Hertz { e_star, .. } = mix(&g, &g).unwrap().normal else { panic!() };
        assert!((e_star - 4.8e10 / (2.0 * 0.8)).abs() < 1.0);
    }

    #[test]
    fn rigid_wall_adds_no_compliance() {
        // cases.toml CO-T2: E* = E/(1−ν²) = 7e10/0.91 = 7.69231e10 Pa against a rigid plane.
        let mut al = glass();
        al.youngs_modulus = 7e10;
        al.poisson_ratio = 0.3;
        let mut wall = glass();
        wall.rigid = true;
        let PairNormal::Hertz { e_star, .. } = mix(&al, &wall).unwrap().normal else { panic!() };
        assert!((e_star / 7.69231e10 - 1.0).abs() < 1e-5);
    }

    #[test]
    fn restitution_maps_to_the_force_end_damping_ratio() {
        // LIN-1 table, force-end column: ζ = 0.2 ↔ e = 0.57174 (the overlap-end 0.52662 is
        // what the clamp-free oscillator would give).
        let mut lin = glass();
        lin.normal_law = NormalLawKind::Linear;
        lin.linear_stiffness = Some(1e8);
        lin.normal_damping = NormalDamping::Restitution(0.57174);
        let PairNormal::Linear { damping: LinearDampingParams::Ratio(zeta), .. } = mix(&lin, &lin).unwrap().normal else { panic!() };
        assert!((zeta - 0.2).abs() < 1e-4, "ζ = {zeta}");
        lin.normal_damping = NormalDamping::Restitution(1.0);
        assert_eq!(mix(&lin, &lin).unwrap().normal, PairNormal::Linear { k: 1e8, damping: LinearDampingParams::Ratio(0.0) });
    }

    #[test]
    fn pair_laws_report_the_restitution_they_realise() {
        let mut lin = glass();
        lin.normal_law = NormalLawKind::Linear;
        lin.linear_stiffness = Some(1e8);
        // LIN-1: ζ = 0.2 for the glass pair (m* = 5.86431e-3 kg) rebounds at 0.57174.
        lin.normal_damping = NormalDamping::Coefficient(2.0 * 0.2 * (5.86431e-3f64 * 1e8).sqrt());
        let e = mix(&lin, &lin).unwrap().normal.restitution(5.86431e-3).unwrap();
        assert!((e - 0.57174).abs() < 1e-5, "{e}");
        // A target comes back as itself, under either law.
        let mut hertz = glass();
        for m in [&mut lin, &mut hertz] {
            m.normal_damping = NormalDamping::Restitution(0.5);
            let e = mix(m, m).unwrap().normal.restitution(1.0).unwrap();
            assert!((e - 0.5).abs() < 1e-12, "{e}");
        }
        // A constant dashpot under Hertz has no single restitution.
        hertz.normal_damping = NormalDamping::Coefficient(100.0);
        assert_eq!(mix(&hertz, &hertz).unwrap().normal.restitution(1.0), None);
    }

    #[test]
    fn mixed_laws_are_refused() {
        let mut lin = glass();
        lin.normal_law = NormalLawKind::Linear;
        lin.linear_stiffness = Some(1e8);
        assert!(matches!(mix(&glass(), &lin), Err(MaterialError::Incompatible { .. })));
    }
}
