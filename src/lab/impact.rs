//! A single impact measured as the verification literature measures it (Chung & Ooi 2011:
//! contact duration with the start and end of the overlap interpolated between steps, peak
//! force, peak overlap, impulse), and the analytic Hertz impact it is compared with.

use crate::dem::Simulation;

/// What one impact looked like.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Impact {
    /// Contact duration t_c, s.
    pub duration: f64,
    /// Largest normal force, N.
    pub peak_force: f64,
    /// Largest overlap, m.
    pub peak_overlap: f64,
    /// ∫ force dt over the contact (rectangle rule on step ends: exact to O(Δt²) because the
    /// force vanishes at both ends), N·s.
    pub impulse: f64,
    /// Steps taken until the contact ended.
    pub steps: u64,
}

/// Steps `sim` until the overlap given by `overlap(sim)` has been positive and returned to
/// zero; the contact's start and end are interpolated linearly between steps. `force(sim)`
/// gives the normal force. Errors: a step fails, or the contact has not ended after
/// `max_steps` steps.
pub fn record_impact(
    sim: &mut Simulation,
    overlap: impl Fn(&Simulation) -> f64,
    force: impl Fn(&Simulation) -> f64,
    max_steps: u64,
) -> Result<Impact, String> {
    let mut out = Impact::default();
    let (mut start, mut prev_t, mut prev_d) = (None, sim.state.time, overlap(sim));
    for k in 0..max_steps {
        sim.step().map_err(|e| format!("step {k}: {e}"))?;
        let (t, d) = (sim.state.time, overlap(sim));
        if start.is_none() && d > 0.0 && prev_d <= 0.0 {
            start = Some(prev_t + (t - prev_t) * (-prev_d) / (d - prev_d));
        }
        if let Some(t0) = start {
            out.peak_overlap = out.peak_overlap.max(d);
            let f = force(sim);
            out.peak_force = out.peak_force.max(f);
            out.impulse += f * (t - prev_t);
            if d <= 0.0 && prev_d > 0.0 {
                let end = prev_t + (t - prev_t) * prev_d / (prev_d - d);
                out.duration = end - t0;
                out.steps = k + 1;
                return Ok(out);
            }
        }
        prev_t = t;
        prev_d = d;
    }
    Err(format!("the impact did not end within {max_steps} steps"))
}

/// Overlap of particles 0 and 1, m.
pub fn pair_overlap(sim: &Simulation) -> f64 {
    let p = &sim.state.particles;
    p.radius[0] + p.radius[1] - (p.position[1] - p.position[0]).norm()
}

/// Normal force of the pair (0, 1), N, or 0 when they have no contact entry.
pub fn pair_force(sim: &Simulation) -> f64 {
    sim.state.pair(0, 1).map_or(0.0, |c| c.state.normal_force)
}

/// The elastic Hertz impact F = (4/3) E* √R* δ^{3/2} of effective modulus E* (Pa), radius R*
/// (m) and mass m* (kg) at the relative normal speed v (m/s) (Johnson 1985 §11.4; the
/// conventions of ../shared/verification/cases.toml).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HertzImpact {
    /// δ_max = (15 m* v² / (16 E* √R*))^{2/5}, m.
    pub peak_overlap: f64,
    /// F_max = (4/3) E* √R* δ_max^{3/2}, N.
    pub peak_force: f64,
    /// t_c = c δ_max / v with c = 2 · (2/5) B(2/5, 1/2) = 2.94327518…, s (the integral of
    /// dδ/v(δ) through the loading half, doubled; the cases' formula rounds it to 2.9432, their
    /// values use it unrounded).
    pub duration: f64,
    /// Tangent stiffness at δ_max, 2 E* √(R* δ_max), N/m: with m* it gives the highest
    /// frequency ω_max = √(k/m*) of the contact and velocity Verlet's limit 2/ω_max.
    pub peak_stiffness: f64,
}

/// 2 · (2/5) · Γ(2/5) Γ(1/2) / Γ(9/10): t_c v / δ_max of the elastic Hertz impact.
pub const HERTZ_DURATION_FACTOR: f64 = 2.9432751843247047;

impl HertzImpact {
    pub fn new(e_star: f64, r_star: f64, m_star: f64, v: f64) -> Self {
        let peak_overlap = (15.0 * m_star * v * v / (16.0 * e_star * r_star.sqrt())).powf(0.4);
        HertzImpact {
            peak_overlap,
            peak_force: 4.0 / 3.0 * e_star * r_star.sqrt() * peak_overlap.powf(1.5),
            duration: HERTZ_DURATION_FACTOR * peak_overlap / v,
            peak_stiffness: 2.0 * e_star * (r_star * peak_overlap).sqrt(),
        }
    }

    /// Velocity Verlet's stability limit at the stiffest point of the contact, 2/ω_max, s.
    pub fn verlet_limit(&self, m_star: f64) -> f64 {
        2.0 * (m_star / self.peak_stiffness).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hertz_impact_matches_the_verification_case() {
        // CO-T1-glass (cases.toml): E* = 25 GPa, R* = 5 mm, m* = 5.86431 g, v = 20 m/s:
        // δ_max = 0.274113 mm, F_max = 10 696.9 N, t_c = 40.3395 µs (six figures given).
        let m = 2800.0 * 4.0 / 3.0 * std::f64::consts::PI * 0.01f64.powi(3);
        let h = HertzImpact::new(25e9, 0.005, 0.5 * m, 20.0);
        assert!((h.peak_overlap / 0.000274113 - 1.0).abs() < 2e-6, "{h:?}");
        assert!((h.peak_force / 10696.9 - 1.0).abs() < 1e-5, "{h:?}");
        assert!((h.duration / 4.03395e-5 - 1.0).abs() < 2e-6, "{h:?}");
    }
}

/// Chung & Ooi's test 1, verification case CO-T1-glass: two glass spheres meeting head-on,
/// the impact `shearlab accuracy --suite impact` sweeps and `--suite rapier` hands to rapier.
pub mod co_t1 {
    use super::HertzImpact;

    /// Sphere radius, m.
    pub const RADIUS: f64 = 0.01;
    /// Young's modulus, Pa, and Poisson ratio.
    pub const YOUNGS: f64 = 4.8e10;
    pub const POISSON: f64 = 0.2;
    /// Density, kg/m³.
    pub const DENSITY: f64 = 2800.0;
    /// Speed of each sphere, m/s.
    pub const SPEED: f64 = 10.0;

    /// One sphere's mass, kg.
    pub fn mass() -> f64 {
        DENSITY * 4.0 / 3.0 * std::f64::consts::PI * RADIUS.powi(3)
    }

    /// The analytic impact: E* = E/(2(1 − ν²)), R* = r/2, m* = m/2, v = 2 × 10 m/s.
    pub fn analytic() -> HertzImpact {
        HertzImpact::new(YOUNGS / (2.0 * (1.0 - POISSON * POISSON)), 0.5 * RADIUS, 0.5 * mass(), 2.0 * SPEED)
    }
}
