//! Contacts: the per-pair history (state) and the kernel that applies the three laws to one
//! contact (MODEL.md §2–5).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::laws::{self, rolling::RollingParams};
use super::material::PairParams;

/// History and last response of one candidate contact (grain–grain or grain–wall): what
/// every contact law needs. The rolling spring and the implicit dashpot's record live beside
/// it ([`RollingHistory`], [`DashpotHistory`]), only where a scene has rolling resistance or
/// implicit dashpots: a grain pair's record is 72 B instead of 160 (issue #15's memory).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ContactState {
    /// Whether the bodies overlap (δ > 0). The springs exist only while true.
    pub touching: bool,
    /// Whether the tangential force was at the sliding limit in the last step.
    pub sliding: bool,
    /// Tangential spring u_t, m (4.17).
    pub tangential_spring: Vector3<f64>,
    /// Normal force magnitude f_n of the last step, N.
    pub normal_force: f64,
    /// Tangential force on the first body (i, or the grain), N.
    pub tangential_force: Vector3<f64>,
}

impl ContactState {
    /// Opens the contact: the histories are dropped (MODEL.md §4).
    #[inline]
    pub fn release(&mut self) {
        *self = ContactState::default();
    }
}

/// The rolling spring of one contact and its last moment (rolling resistance, MODEL.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RollingHistory {
    /// Whether the rolling moment was at its cap ζ|m̄| in the last step.
    pub plastic: bool,
    /// Rolling spring ϕ_r, rad (4.24).
    pub spring: Vector3<f64>,
    /// Rolling moment on the first body, N·m.
    pub moment: Vector3<f64>,
}

/// What the implicit normal dashpot ([`crate::dem::state::DashpotScheme::Implicit`]) keeps of
/// one contact between the force pass and its solve, and for the next step.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DashpotHistory {
    /// Unit normal from the first body towards the partner in the last step.
    pub normal: Vector3<f64>,
    /// Normal dashpot coefficient D_n of the last step, N·s/m.
    pub damping_coefficient: f64,
    /// The implicit dashpot's share of `normal_force` in the last step, N (≥ −elastic part:
    /// the sum never pulls).
    pub damper_force: f64,
}

/// The optional histories of one contact, where its scene keeps them.
pub struct Extras<'a> {
    pub rolling: Option<&'a mut RollingHistory>,
    pub dashpot: Option<&'a mut DashpotHistory>,
}

/// A candidate grain pair (i < j) of the Verlet list, with its contact state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairContact {
    pub i: u32,
    pub j: u32,
    pub state: ContactState,
}

/// A candidate grain–wall pair, with its contact state. The walls' contacts are few, so they
/// keep their optional histories inline.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WallContact {
    pub grain: u32,
    pub wall: u16,
    pub state: ContactState,
    #[serde(default)]
    pub rolling: RollingHistory,
    #[serde(default)]
    pub dashpot: DashpotHistory,
}

impl WallContact {
    /// A candidate of grain `grain` against wall `wall`, apart: no histories.
    pub fn open(grain: u32, wall: u16) -> Self {
        Self { grain, wall, state: ContactState::default(), rolling: RollingHistory::default(), dashpot: DashpotHistory::default() }
    }

    /// Opens the contact: every history dropped.
    #[inline]
    pub fn release(&mut self) {
        *self = Self::open(self.grain, self.wall);
    }
}

/// Geometry and kinematics of one touching contact, seen from the first body i.
#[derive(Debug, Clone, Copy)]
pub struct ContactKinematics {
    /// Unit normal from i towards the partner.
    pub n: Vector3<f64>,
    /// Overlap δ > 0, m.
    pub delta: f64,
    /// Effective radius R* = r_ij/2, m (wall: r_i).
    pub r_star: f64,
    /// Effective mass m*, kg (wall: m_i).
    pub m_star: f64,
    /// Velocity of i's contact point relative to the partner's over the step (half-step
    /// velocities), v_c, m/s: drives the spring increments.
    pub v_c: Vector3<f64>,
    /// The same, predicted at the end of the step, m/s: drives the dashpots and δ̇.
    pub v_c_end: Vector3<f64>,
    /// Relative angular velocity ω_i − ω_j over the step, rad/s.
    pub omega_rel: Vector3<f64>,
    /// The same, predicted at the end of the step, rad/s.
    pub omega_rel_end: Vector3<f64>,
}

/// What one contact contributes, seen from i.
#[derive(Debug, Clone, Copy)]
pub struct ContactResponse {
    /// Total force on i: −f_n n + f_t, N.
    pub force: Vector3<f64>,
    /// Tangential force on i, N (its torque arm is the caller's).
    pub tangential: Vector3<f64>,
    /// Rolling moment on i, N·m.
    pub moment: Vector3<f64>,
    /// Elastic energy stored (normal, tangential and rolling springs), J.
    pub energy: f64,
    /// Frictional dissipation in this step: sliding plus plastic rolling, J.
    pub friction: f64,
    /// Viscous dissipation of the normal, tangential and rolling dashpots in this step, J.
    pub damping: f64,
}

/// Applies the normal, tangential and rolling laws to one touching contact and advances its
/// history by `dt` (s; 0 evaluates without advancing).
///
/// With `implicit_dashpot` the normal force returned is the elastic part only: the dashpot
/// D_n δ̇ is applied after the kick as an impulse solved with the end-of-step velocities
/// (`Simulation`'s implicit dashpot stage). The Coulomb limit μ f_n and the rolling cap then see
/// the elastic part plus the dashpot force of the previous step (one step late).
#[inline(always)]
pub fn evaluate(
    p: &PairParams,
    k: &ContactKinematics,
    st: &mut ContactState,
    extras: Extras,
    dt: f64,
    implicit_dashpot: bool,
) -> ContactResponse {
    let n = k.n;
    // δ̇ = (v_i − v_j)·n: the rotational terms of v_c are perpendicular to n.
    let vn_end = k.v_c_end.dot(&n);
    let normal = laws::normal_force(&p.normal, k.delta, if implicit_dashpot { 0.0 } else { vn_end }, k.r_star, k.m_star);
    // The normal force the Coulomb limit and the rolling cap see.
    let limit_force = match (implicit_dashpot, &extras.dashpot) {
        (true, Some(d)) => (normal.elastic + d.damper_force).max(0.0),
        _ => normal.force,
    };
    let v_t = k.v_c - n * k.v_c.dot(&n);
    let v_t_end = k.v_c_end - n * vn_end;
    let k_t = p.tangential.stiffness(k.r_star, k.delta);
    let tan = laws::tangential_force(
        &mut st.tangential_spring,
        &n,
        &v_t,
        &v_t_end,
        dt,
        k_t,
        p.tangential_damping,
        p.static_friction,
        p.dynamic_friction,
        limit_force,
        st.sliding,
    );
    let mut damping_power = normal.dissipation;
    if !tan.sliding {
        damping_power += p.tangential_damping * v_t_end.norm_squared();
    }
    let mut friction = tan.dissipation;
    let mut energy = normal.energy + tan.energy;
    let mut moment = Vector3::zeros();
    if let Some(r) = extras.rolling {
        r.plastic = false;
        if p.rolling_shape > 0.0 {
            let d_n = if p.rolling_damping { normal.damping } else { 0.0 };
            let rp = RollingParams::new(p.rolling_shape, 2.0 * k.r_star, p.rolling_stiffness, d_n, limit_force, p.rolling_limit);
            let w = k.omega_rel * dt;
            let dphi_r = w - n * n.dot(&w); // (4.9): twisting is not resisted
            let rate_end = k.omega_rel_end - n * n.dot(&k.omega_rel_end);
            let roll = laws::rolling_moment(&mut r.spring, &n, &dphi_r, &rate_end, &rp);
            moment = roll.moment;
            r.plastic = roll.plastic;
            friction += roll.dissipation;
            energy += roll.energy;
            if !roll.plastic {
                damping_power += rp.damping * rate_end.norm_squared();
            }
        }
        r.moment = moment;
    } else {
        debug_assert!(p.rolling_shape == 0.0, "rolling resistance without a rolling history");
    }
    st.touching = true;
    st.sliding = tan.sliding;
    if implicit_dashpot && let Some(d) = extras.dashpot {
        d.normal = n;
        d.damping_coefficient = normal.damping;
    }
    st.normal_force = normal.force;
    st.tangential_force = tan.force;
    ContactResponse { force: tan.force - n * normal.force, tangential: tan.force, moment, energy, friction, damping: damping_power * dt }
}
