//! Grains as structure-of-arrays, indexed by `usize` handles (MODEL.md §1).

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// How a particle's motion is governed: free, or with prescribed translational and/or
/// angular velocity (a fixed particle prescribes both as zero), or with its velocity prescribed
/// along one direction only ([`Along`]). A prescribed component ignores forces; the force that
/// the drive must supply is still computed (reactions).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Motion {
    /// Prescribed velocity, m/s.
    pub velocity: Option<Vector3<f64>>,
    /// Prescribed angular velocity, rad/s.
    pub angular_velocity: Option<Vector3<f64>>,
    /// Velocity prescribed along one direction only, free across it (ignored where `velocity`
    /// is set). Not written when absent, so states without it keep their bytes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub along: Option<Along>,
}

/// A velocity component prescribed along the unit direction `axis`, the other two free: a
/// grain that follows a moving platen along its normal and slides freely in its plane (a
/// lubricated end of a specimen). The drive cancels the force along `axis` only.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Along {
    /// Unit direction.
    pub axis: Vector3<f64>,
    /// Velocity along `axis`, m/s.
    pub speed: f64,
}

impl Along {
    /// `u` with its component along the axis replaced by the prescribed speed, m/s.
    #[inline(always)]
    pub fn impose(&self, u: Vector3<f64>) -> Vector3<f64> {
        u + self.axis * (self.speed - self.axis.dot(&u))
    }

    /// `u` less its component along the axis (what the drive does not cancel).
    #[inline(always)]
    pub fn across(&self, u: Vector3<f64>) -> Vector3<f64> {
        u - self.axis * self.axis.dot(&u)
    }
}

impl Motion {
    /// A particle held in place, unable to translate or rotate.
    pub const FIXED: Motion =
        Motion { velocity: Some(Vector3::new(0.0, 0.0, 0.0)), angular_velocity: Some(Vector3::new(0.0, 0.0, 0.0)), along: None };

    /// Whether neither translation nor rotation is prescribed, in any direction.
    pub fn is_free(&self) -> bool {
        self.velocity.is_none() && self.angular_velocity.is_none() && self.along.is_none()
    }

    /// The translational drive along one direction, where the velocity is not prescribed whole.
    #[inline(always)]
    pub fn along(&self) -> Option<Along> {
        if self.velocity.is_some() { None } else { self.along }
    }

    /// 1/kg: the particle's inverse mass along the unit direction `n` as a contact partner sees
    /// it: 1/m when free, 0 when its velocity is prescribed, (1 − (a·n)²)/m when it is
    /// prescribed along `a` only (it yields across the axis).
    #[inline(always)]
    pub fn inverse_mass_along(&self, mass: f64, n: &Vector3<f64>) -> f64 {
        match (self.velocity, self.along) {
            (Some(_), _) => 0.0,
            (None, Some(a)) => {
                let c = a.axis.dot(n);
                (1.0 - c * c).max(0.0) / mass
            }
            (None, None) => 1.0 / mass,
        }
    }
}

/// m* of a grain pair along the normal `n` (kg), grain masses `mi`, `mj`: m_i m_j/(m_i + m_j),
/// with a grain of prescribed velocity infinitely heavy (it does not yield to the contact), as
/// the implicit dashpot stage treats it. A grain prescribed along one axis only ([`Along`])
/// yields across it: m* = 1/(Σ (1 − (a·n)²)/m) ([`Motion::inverse_mass_along`]). Two prescribed
/// grains (inside a driven layer) keep the finite m*, so their damping stays finite; neither
/// moves in response to it.
#[inline(always)]
pub fn pair_effective_mass(a: &Motion, mi: f64, b: &Motion, mj: f64, n: &Vector3<f64>) -> f64 {
    if a.along.is_none() && b.along.is_none() {
        return match (a.velocity.is_some(), b.velocity.is_some()) {
            (true, false) => mj,
            (false, true) => mi,
            _ => mi * mj / (mi + mj),
        };
    }
    let inv = a.inverse_mass_along(mi, n) + b.inverse_mass_along(mj, n);
    if inv > 0.0 { 1.0 / inv } else { mi * mj / (mi + mj) }
}

/// The grains: rigid spheres. Every vector has one entry per particle.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Particles {
    /// Centre x_i, m.
    pub position: Vec<Vector3<f64>>,
    /// Velocity v_i, m/s.
    pub velocity: Vec<Vector3<f64>>,
    /// Orientation q_i (unit quaternion, body → world).
    pub orientation: Vec<UnitQuaternion<f64>>,
    /// Angular velocity ω_i, rad/s.
    pub angular_velocity: Vec<Vector3<f64>>,
    /// Accumulated rotation vector ϕ̄_i = ∫ω_i dt, rad (not the orientation's logarithm once
    /// rotations are large; needed by the homogenisation and the rotation overlays).
    pub rotation: Vec<Vector3<f64>>,
    /// Radius r_i, m.
    pub radius: Vec<f64>,
    /// Mass m_i, kg.
    pub mass: Vec<f64>,
    /// Moment of inertia Θ_i = (2/5) m_i r_i², kg·m².
    pub inertia: Vec<f64>,
    /// Total force f_i of the last force evaluation, N.
    pub force: Vec<Vector3<f64>>,
    /// Total torque of the last force evaluation, N·m.
    pub torque: Vec<Vector3<f64>>,
    /// Material index into the simulation's material list.
    pub material: Vec<u16>,
    /// Motion constraint.
    pub motion: Vec<Motion>,
    /// Frictionally dissipated energy (sliding and plastic rolling), J; half of each
    /// contact's dissipation goes to each partner (MODEL.md §4; Fig 5.7).
    pub dissipated: Vec<f64>,
}

impl Particles {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.position.len()
    }

    /// Whether there are no particles.
    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }

    /// Makes room for `additional` more particles in every field, exactly: pushing one by one
    /// rounds each field's capacity up to a power of two, up to twice what a large import needs.
    pub fn reserve_exact(&mut self, additional: usize) {
        self.position.reserve_exact(additional);
        self.velocity.reserve_exact(additional);
        self.orientation.reserve_exact(additional);
        self.angular_velocity.reserve_exact(additional);
        self.rotation.reserve_exact(additional);
        self.radius.reserve_exact(additional);
        self.mass.reserve_exact(additional);
        self.inertia.reserve_exact(additional);
        self.force.reserve_exact(additional);
        self.torque.reserve_exact(additional);
        self.material.reserve_exact(additional);
        self.motion.reserve_exact(additional);
        self.dissipated.reserve_exact(additional);
    }

    /// Appends a sphere of radius `radius` (m) and density `density` (kg/m³) at rest at
    /// `position`; returns its index.
    pub fn push(&mut self, position: Vector3<f64>, radius: f64, density: f64, material: u16) -> usize {
        let mass = density * 4.0 / 3.0 * std::f64::consts::PI * radius.powi(3);
        self.position.push(position);
        self.velocity.push(Vector3::zeros());
        self.orientation.push(UnitQuaternion::identity());
        self.angular_velocity.push(Vector3::zeros());
        self.rotation.push(Vector3::zeros());
        self.radius.push(radius);
        self.mass.push(mass);
        self.inertia.push(0.4 * mass * radius * radius);
        self.force.push(Vector3::zeros());
        self.torque.push(Vector3::zeros());
        self.material.push(material);
        self.motion.push(Motion::default());
        self.dissipated.push(0.0);
        self.len() - 1
    }

    /// Linear momentum Σ m v, kg·m/s.
    pub fn linear_momentum(&self) -> Vector3<f64> {
        self.mass.iter().zip(&self.velocity).map(|(m, v)| v * *m).sum()
    }

    /// Angular momentum about the origin Σ (x × m v + Θ ω), kg·m²/s.
    pub fn angular_momentum(&self) -> Vector3<f64> {
        (0..self.len())
            .map(|i| self.position[i].cross(&(self.velocity[i] * self.mass[i])) + self.angular_velocity[i] * self.inertia[i])
            .sum()
    }

    /// Kinetic energy Σ ½ m v² + ½ Θ ω², J.
    pub fn kinetic_energy(&self) -> f64 {
        (0..self.len())
            .map(|i| 0.5 * (self.mass[i] * self.velocity[i].norm_squared() + self.inertia[i] * self.angular_velocity[i].norm_squared()))
            .sum()
    }
}
