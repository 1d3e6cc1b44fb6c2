//! Normal force laws: Hertz (4.15) and linear (4.16), each with damping and the no-pull clamp.

use crate::dem::material::{HertzDampingParams, LinearDampingParams, PairNormal};

/// Result of a normal-law evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalResponse {
    /// Normal force magnitude f_n ≥ 0 in N, repulsive (force on i is −f_n n).
    pub force: f64,
    /// Elastic part of the force in N (before damping and clamp).
    pub elastic: f64,
    /// Elastic energy stored in the contact, J.
    pub energy: f64,
    /// Power dissipated by the dashpot (after the clamp), W, ≥ 0.
    pub dissipation: f64,
    /// Normal damping coefficient actually used, N·s/m (for D_ϕ = D_n R²/4, (4.22)).
    pub damping: f64,
}

/// Normal force for overlap `delta` (m, > 0) and overlap rate `delta_dot` (m/s, > 0 while
/// approaching), effective radius `r_star` = r_ij/2 (m) and effective mass `m_star` (kg).
///
/// - Hertz (4.15): f = (4/3) E* √(R*) δ^{3/2} + D_n δ̇, with E* the mixed modulus
///   (see [`crate::dem::material`]); stored energy (8/15) E* √(R*) δ^{5/2}.
/// - Linear (4.16): f = K_n^lin δ + D_n δ̇; stored energy ½ K_n^lin δ².
///
/// The sum is clamped at 0 (a damped contact never pulls, MODEL.md §3).
#[inline(always)]
pub fn normal_force(law: &PairNormal, delta: f64, delta_dot: f64, r_star: f64, m_star: f64) -> NormalResponse {
    let (elastic, energy, damping) = match *law {
        PairNormal::Hertz { e_star, damping } => {
            let root = (r_star * delta).sqrt();
            let elastic = (4.0 / 3.0) * e_star * root * delta;
            let d = match damping {
                HertzDampingParams::Constant(d) => d,
                // S_n = 2E*√(R*δ) is the tangent stiffness of the Hertz spring.
                HertzDampingParams::Tsuji { factor } => factor * (m_star * 2.0 * e_star * root).sqrt(),
            };
            (elastic, 0.4 * elastic * delta, d)
        }
        PairNormal::Linear { k, damping } => {
            let d = match damping {
                LinearDampingParams::Constant(d) => d,
                LinearDampingParams::Ratio(zeta) => 2.0 * zeta * (m_star * k).sqrt(),
            };
            (k * delta, 0.5 * k * delta * delta, d)
        }
    };
    let force = (elastic + damping * delta_dot).max(0.0);
    NormalResponse { force, elastic, energy, dissipation: (force - elastic) * delta_dot, damping }
}

/// Tangent stiffness df/dδ of the elastic part at overlap `delta`, N/m: 2E*√(R*δ) for Hertz,
/// K_n^lin for the linear law. Used by the critical time step (MODEL.md §8).
pub fn tangent_stiffness(law: &PairNormal, delta: f64, r_star: f64) -> f64 {
    match *law {
        PairNormal::Hertz { e_star, .. } => 2.0 * e_star * (r_star * delta.max(0.0)).sqrt(),
        PairNormal::Linear { k, .. } => k,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hertz_force_by_hand() {
        // E* = 2.5e10 Pa, R* = 5 mm, δ = 0.274113 mm: F = 4/3·2.5e10·√(0.005)·δ^1.5
        // = 4/3·2.5e10·0.0707107·4.53838e-6 = 10 696.9 N (cases.toml CO-T1 F_max).
        let law = PairNormal::Hertz { e_star: 2.5e10, damping: HertzDampingParams::Constant(0.0) };
        let r = normal_force(&law, 0.000274113, 0.0, 0.005, 1.0);
        assert!((r.force / 10696.9 - 1.0).abs() < 1e-5, "{}", r.force);
        assert_eq!(r.dissipation, 0.0);
    }

    #[test]
    fn damped_contact_never_pulls() {
        let law = PairNormal::Linear { k: 1e8, damping: LinearDampingParams::Constant(1e4) };
        // Separating fast: k δ = 100 N, D δ̇ = −1000 N → clamped to 0.
        let r = normal_force(&law, 1e-6, -0.1, 0.005, 1.0);
        assert_eq!(r.force, 0.0);
        assert!(r.dissipation >= 0.0);
    }

    #[test]
    fn linear_ratio_damping_by_hand() {
        // ζ = 0.2, m* = 0.00586431 kg, k = 1e8 N/m: D = 2·0.2·√(5.86431e5) = 306.31 N·s/m.
        let law = PairNormal::Linear { k: 1e8, damping: LinearDampingParams::Ratio(0.2) };
        let r = normal_force(&law, 1e-5, 1.0, 0.005, 0.00586431);
        assert!((r.damping - 306.31).abs() < 0.01, "{}", r.damping);
        assert!((r.force - (1000.0 + 306.31)).abs() < 0.01);
    }
}
