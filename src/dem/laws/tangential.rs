//! Coulomb stick/slip with a tangential spring history (4.17), (4.18), MODEL.md §4.

use nalgebra::Vector3;

use super::rotate_into_tangent_plane;

/// Result of a tangential-law evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TangentialResponse {
    /// Tangential force on particle i, N (on j: the negative).
    pub force: Vector3<f64>,
    /// Whether the contact slid this step.
    pub sliding: bool,
    /// Energy dissipated by friction in this step, J: the work the relative motion did
    /// against the friction force, −f_t·v_t Δt, minus the rise of the stored spring energy.
    /// Zero while sticking; |f_t·v_t| Δt in steady sliding (MODEL.md §4); at the onset of
    /// sliding it also books the spring energy the reset to μ_d f_n/K_t releases, so the
    /// energy balance of a run closes.
    pub dissipation: f64,
    /// Energy stored in the spring ½ K_t |u_t|², J.
    pub energy: f64,
}

/// Advances the spring `spring` (u_t, m) of a contact with unit normal `n` by one step
/// `dt` (s) with the tangential velocity `v_t` (m/s) of i's contact point relative to j's
/// over the step (the half-step velocity: the midpoint rule makes the displacement increment
/// second-order accurate), and returns the force on i. The dashpot acts on `v_t_end`, the
/// velocity predicted at the end of the step (also second order; the half-step velocity
/// would lag by Δt/2 and make the damping first order).
///
/// 1. rotate u_t into the current tangent plane, keeping its length;
/// 2. u_t += v_t Δt;
/// 3. trial f_t = −K_t u_t − D_t v_t  (4.17), with K_t in N/m, D_t in N·s/m;
/// 4. stick while |f_t| ≤ μ_s f_n; else slide (4.18): the trial force scaled back onto the
///    Coulomb cone, f_t = μ_d f_n f_trial/|f_trial| (Cundall–Strack, as LAMMPS, LIGGGHTS and
///    YADE), and u_t = −f_t/K_t so the spring holds no more than the sliding force and cannot
///    release energy it never stored. The direction is the trial force's, not the slip
///    velocity's: while a contact unloads (an oblique impact rebounding) v_t is tiny and flips
///    sign from step to step, and a force along −v_t/|v_t| would flip with it, lock the
///    contact and erase its tangential recoil (MODEL.md §4; Chung & Ooi 2011, tests 3–8).
///
/// A contact that slid in the previous step (`was_sliding`) keeps sliding while the trial
/// force exceeds μ_d f_n: the static limit μ_s f_n applies to a sticking contact only. Read
/// literally, step 4 would re-stick a steadily driven contact right after every slip (its
/// reset spring plus one increment is below μ_s f_n) and make it stick-slip between μ_d f_n
/// and μ_s f_n every few steps, a sawtooth that Fig 4.5 (μ_d = 0.8 μ_s) does not show.
///
/// `dt = 0` evaluates the force without advancing the history (used for the initial force).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn tangential_force(
    spring: &mut Vector3<f64>,
    n: &Vector3<f64>,
    v_t: &Vector3<f64>,
    v_t_end: &Vector3<f64>,
    dt: f64,
    k_t: f64,
    d_t: f64,
    mu_s: f64,
    mu_d: f64,
    f_n: f64,
    was_sliding: bool,
) -> TangentialResponse {
    rotate_into_tangent_plane(spring, n);
    let stored_before = 0.5 * k_t * spring.norm_squared();
    *spring += v_t * dt;
    let trial = -*spring * k_t - v_t_end * d_t;
    let limit = if was_sliding { mu_d } else { mu_s } * f_n;
    if trial.norm_squared() <= limit * limit {
        return TangentialResponse { force: trial, sliding: false, dissipation: 0.0, energy: 0.5 * k_t * spring.norm_squared() };
    }
    // |trial| > limit ≥ 0 here, so the direction is defined.
    let force = trial * (mu_d * f_n / trial.norm());
    *spring = if k_t > 0.0 { -force / k_t } else { Vector3::zeros() };
    let energy = 0.5 * k_t * spring.norm_squared();
    TangentialResponse { force, sliding: true, dissipation: -force.dot(v_t) * dt - (energy - stored_before), energy }
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: Vector3<f64> = Vector3::new(0.0, 0.0, 1.0);

    #[test]
    fn sticks_below_static_limit() {
        let mut s = Vector3::zeros();
        let v = Vector3::new(1e-3, 0.0, 0.0);
        // One step of 1 ms: u = 1e-6 m, f = −500 N/mm · 1e-6 m = −0.5 N, limit 0.24·10 N.
        let r = tangential_force(&mut s, &N, &v, &v, 1e-3, 5e5, 0.0, 0.24, 0.166, 10.0, false);
        assert!(!r.sliding);
        assert!((r.force.x + 0.5).abs() < 1e-12);
    }

    #[test]
    fn slides_at_dynamic_limit_and_caps_spring() {
        let mut s = Vector3::new(1e-5, 0.0, 0.0); // 5 N stored, limit 2.4 N
        let v = Vector3::new(1e-3, 0.0, 0.0);
        let r = tangential_force(&mut s, &N, &v, &v, 1e-6, 5e5, 0.0, 0.24, 0.166, 10.0, false);
        assert!(r.sliding);
        assert!((r.force.x + 1.66).abs() < 1e-12);
        assert!((s.x - 1.66 / 5e5).abs() < 1e-18);
        // Work against friction 1.66 N · 1e-9 m plus the spring energy released by the reset
        // from 5 N (2.5e-5 J, before the increment) to 1.66 N (2.7556e-6 J).
        let expected = 1.66e-9 + 0.5 * 5e5 * 1e-5f64.powi(2) - 0.5 * 1.66f64.powi(2) / 5e5;
        assert!((r.dissipation - expected).abs() < 1e-18, "{}", r.dissipation);
    }

    #[test]
    fn sliding_force_follows_the_trial_force_not_the_slip_velocity() {
        // A loaded spring (5 N along −x on i) while the contact creeps back the other way: the
        // unloading of an oblique rebound. The sliding force stays along the spring's force.
        let mut s = Vector3::new(1e-5, 0.0, 0.0);
        let v = Vector3::new(-1e-9, 0.0, 0.0);
        let r = tangential_force(&mut s, &N, &v, &v, 1e-6, 5e5, 0.0, 0.24, 0.166, 10.0, true);
        assert!(r.sliding);
        assert!((r.force.x + 1.66).abs() < 1e-12 && r.force.y == 0.0, "{:?}", r.force);
        // A trial force at an angle to v_t keeps its own direction, with magnitude μ_d f_n.
        let mut s = Vector3::new(1e-5, 1e-5, 0.0);
        let v = Vector3::new(0.0, 1e-3, 0.0);
        let r = tangential_force(&mut s, &N, &v, &v, 1e-6, 5e5, 0.0, 0.24, 0.166, 10.0, false);
        let trial: Vector3<f64> = -Vector3::new(1e-5, 1e-5 + 1e-9, 0.0) * 5e5;
        assert!((r.force - trial * (1.66 / trial.norm())).norm() < 1e-12, "{:?}", r.force);
        assert!((s + r.force / 5e5).norm() < 1e-20);
    }

    #[test]
    fn spring_is_rotated_not_shortened() {
        let mut s = Vector3::new(1.0, 0.0, 1.0);
        rotate_into_tangent_plane(&mut s, &N);
        assert!((s.norm() - 2f64.sqrt()).abs() < 1e-15);
        assert_eq!(s.z, 0.0);
    }
}
