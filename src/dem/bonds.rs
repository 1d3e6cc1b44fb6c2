//! The bonds of a state: which grain pairs are bonded, what each bond carries, and the log
//! of broken bonds (MODEL.md §6, thesis (4.25)–(4.28), Figs 5.3 and 5.6). The beam law itself
//! is [`crate::dem::laws::bond`].
//!
//! Order of evaluation inside a step (see [`crate::dem::sim`]): all bonds are evaluated in list
//! order (sorted by (i, j)) before the contact passes; a bond whose von Mises stress passes its
//! limit (4.28) is deleted in that same evaluation and gives no load from then on; its stored
//! elastic energy is booked as fracture energy. The loads of the surviving bonds are summed per
//! grain in list order, so the result does not depend on the thread count.
//!
//! Damping (MODEL.md §6, after Obermayr et al.): viscous and objective — it acts on the
//! relative velocity of the centres minus the part a rigid rotation of the pair at the mean
//! spin would give, v_r = v_j − v_i − ω̄ × d (ω̄ = (ω_i + ω_j)/2), and on the relative spin
//! ω_j − ω_i, so a rigidly moving pair is not damped. Coefficients from a damping ratio ζ_b of
//! the bond's axial and torsional modes: c = 2 ζ_b √(m* EA/L₀), c_r = 2 ζ_b √(Θ* GJ/L₀).

use nalgebra::{Matrix4, Vector3};
use serde::{Deserialize, Serialize};

use super::laws::bond::{BondMaterial, BondRadius, BondReference, BondResponse, BreakMode, bond_response};
use super::neighbor::CellGrid;
use super::particles::Particles;
use super::periodic::Periodic;

/// Binder parameters of a state's bonds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BondParams {
    pub material: BondMaterial,
    /// Damping ratio ζ_b of the bond modes (dimensionless; 0 = undamped).
    pub damping_ratio: f64,
}

/// One intact bond and what it carried in the last force evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bond {
    /// The grains, i < j.
    pub i: u32,
    pub j: u32,
    pub reference: BondReference,
    /// Simulated time of creation, s.
    pub created: f64,
    /// Elastic load (beam law, without damping) on grain i and on grain j: force (N) and
    /// moment about the grain's centre (N·m). The beam runs between the centres, so the force
    /// at the mid-length cut equals the end force.
    pub force_i: Vector3<f64>,
    pub moment_i: Vector3<f64>,
    pub force_j: Vector3<f64>,
    pub moment_j: Vector3<f64>,
    /// Largest von Mises stress the break criterion reads ([`super::laws::bond::BondStress`]: the two outer
    /// fibres, or (4.27)'s one value) over σ_y (or α_c σ_y in compression): the bond breaks
    /// when it passes 1.
    pub utilisation: f64,
    /// Stored elastic energy, J.
    #[serde(default)]
    pub energy: f64,
}

/// A broken bond (Fig 5.3, 5.6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BrokenBond {
    pub i: u32,
    pub j: u32,
    /// Creation and break time, s; break step.
    pub created: f64,
    pub broken: f64,
    pub step: u64,
    pub mode: BreakMode,
    /// Midpoint of the two centres at the break, m.
    pub position: Vector3<f64>,
}

/// All bonds of a state.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BondSet {
    /// Binder; `None` while the state has never had bonds.
    pub params: Option<BondParams>,
    /// Intact bonds, sorted by (i, j).
    pub bonds: Vec<Bond>,
    /// Broken bonds in the order they broke.
    pub broken: Vec<BrokenBond>,
    /// Per grain: bonds it had when bonds were created, and how many of them have broken.
    pub initial_per_grain: Vec<u32>,
    pub broken_per_grain: Vec<u32>,
}

/// The mid-cut quantities one bond gives one of its grains (HOMOGENISATION.md §2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BondCut {
    /// Force on the grain, N.
    pub force: Vector3<f64>,
    /// Moment on the grain about its centre, N·m.
    pub moment: Vector3<f64>,
    /// Branch l_b from the grain's centre to the mid-length cut, m.
    pub branch: Vector3<f64>,
    /// Bond axis n_b pointing away from the grain.
    pub normal: Vector3<f64>,
    /// Mean stretching displacement ū_b of the cut relative to the grain's centre with the
    /// grain's own rotation removed: ½ (d − R d₀), d the current vector to the partner, d₀ the
    /// one at creation, R the grain's rotation since creation, m.
    pub stretch: Vector3<f64>,
    /// Cross-section A_b = π r_b², m².
    pub area: f64,
}

impl BondSet {
    /// Whether any bond exists or ever existed.
    pub fn is_empty(&self) -> bool {
        self.bonds.is_empty() && self.broken.is_empty()
    }

    /// Fraction of grain `g`'s initial bonds that are broken (0 if it had none).
    pub fn broken_fraction(&self, g: usize) -> f64 {
        match self.initial_per_grain.get(g) {
            Some(&n) if n > 0 => self.broken_per_grain[g] as f64 / n as f64,
            _ => 0.0,
        }
    }

    /// Broken bonds over all bonds ever created.
    pub fn broken_share(&self) -> f64 {
        let total = self.bonds.len() + self.broken.len();
        if total == 0 { 0.0 } else { self.broken.len() as f64 / total as f64 }
    }

    /// Bonds every grain pair whose surfaces are closer than `gap` (m) and for which
    /// `eligible(i, j)` holds, unloaded as the grains stand, at time `time` (s). Pairs already
    /// bonded are left alone. Returns the number of new bonds.
    pub fn create_within_gap(
        &mut self,
        particles: &Particles,
        params: BondParams,
        gap: f64,
        time: f64,
        eligible: impl Fn(usize, usize) -> bool,
    ) -> usize {
        let n = particles.len();
        let r_max = particles.radius.iter().cloned().fold(0.0, f64::max);
        let mut grid = CellGrid::default();
        grid.rebuild(&particles.position, 2.0 * r_max + gap, &Periodic::none());
        let candidates = grid.candidate_pairs(&particles.position, &particles.radius, gap, None);
        self.params = Some(params);
        self.initial_per_grain.resize(n, 0);
        self.broken_per_grain.resize(n, 0);
        let mut added = 0;
        // The bonds made so far are sorted; new ones are appended unsorted and sorted at the
        // end, so only the old ones are searched (candidate pairs are unique).
        let existing = self.bonds.len();
        for (i, j) in candidates {
            let (a, b) = (i as usize, j as usize);
            if !eligible(a, b) || self.bonds[..existing].binary_search_by_key(&(i, j), |c| (c.i, c.j)).is_ok() {
                continue;
            }
            self.push_unloaded(particles, a, b, time, params.material.radius);
            added += 1;
        }
        self.bonds.sort_by_key(|c| (c.i, c.j));
        added
    }

    /// Bonds the listed grain pairs (any order within a pair; the grains need not touch: a
    /// bond spans the centre distance as it stands, MODEL.md §6), unloaded, at time `time` (s),
    /// with the binder `params` for the whole state. Pairs already bonded are left alone; the
    /// caller checks the indices. Returns the number of new bonds.
    pub fn create_listed(&mut self, particles: &Particles, params: BondParams, pairs: &[(usize, usize)], time: f64) -> usize {
        let n = particles.len();
        self.params = Some(params);
        self.initial_per_grain.resize(n, 0);
        self.broken_per_grain.resize(n, 0);
        let mut added = 0;
        for &(a, b) in pairs {
            let (a, b) = (a.min(b), a.max(b));
            if self.bonds.iter().any(|c| (c.i as usize, c.j as usize) == (a, b)) {
                continue;
            }
            self.push_unloaded(particles, a, b, time, params.material.radius);
            added += 1;
        }
        self.bonds.sort_by_key(|c| (c.i, c.j));
        added
    }

    /// Appends an unloaded bond between grains a < b as they stand (the list is sorted by the
    /// callers).
    fn push_unloaded(&mut self, p: &Particles, a: usize, b: usize, time: f64, radius: BondRadius) {
        let reference =
            BondReference::new(&p.position[a], &p.orientation[a], p.radius[a], &p.position[b], &p.orientation[b], p.radius[b], radius);
        self.bonds.push(Bond {
            i: a as u32,
            j: b as u32,
            reference,
            created: time,
            force_i: Vector3::zeros(),
            moment_i: Vector3::zeros(),
            force_j: Vector3::zeros(),
            moment_j: Vector3::zeros(),
            utilisation: 0.0,
            energy: 0.0,
        });
        self.initial_per_grain[a] += 1;
        self.initial_per_grain[b] += 1;
    }

    /// The mid-cut quantities of bond `k` as seen from grain `g` (one of its two grains).
    pub fn cut(&self, particles: &Particles, k: usize, g: usize) -> BondCut {
        let b = &self.bonds[k];
        let (i, j) = (b.i as usize, b.j as usize);
        let r = &b.reference;
        let p = particles;
        let d = p.position[j] - p.position[i];
        let area = std::f64::consts::PI * r.radius * r.radius;
        if g == i {
            let d0 = r.q_i * r.axis_in_i * r.length;
            let rot = p.orientation[i] * r.q_i.inverse();
            BondCut { force: b.force_i, moment: b.moment_i, branch: d * 0.5, normal: d.normalize(), stretch: (d - rot * d0) * 0.5, area }
        } else {
            debug_assert_eq!(g, j);
            let d0 = r.q_j * r.axis_in_j * r.length;
            let rot = p.orientation[j] * r.q_j.inverse();
            BondCut { force: b.force_j, moment: b.moment_j, branch: -d * 0.5, normal: -d.normalize(), stretch: (-d + rot * d0) * 0.5, area }
        }
    }
}

/// Everything one bond gives its two grains in one evaluation (elastic plus damping).
#[derive(Debug, Clone, Copy, Default)]
pub struct BondLoad {
    pub force_i: Vector3<f64>,
    pub torque_i: Vector3<f64>,
    pub force_j: Vector3<f64>,
    pub torque_j: Vector3<f64>,
    /// Stored elastic energy, J; dissipated power of the damper, W.
    pub energy: f64,
    pub damping_power: f64,
}

/// Elastic energy of a beam in the state `r` gives (J): ½ (N ΔL + T ψ + θ_i·M_i + θ_j·M_j),
/// recomputed from the loads (the element stiffness is symmetric positive definite).
fn elastic_energy(
    resp: &BondResponse,
    reference: &BondReference,
    m: &BondMaterial,
    stretch: f64,
    theta: (Vector3<f64>, Vector3<f64>),
) -> f64 {
    let rb = reference.radius;
    let polar = 0.5 * std::f64::consts::PI * rb.powi(4);
    let twist_energy = 0.5 * resp.torque * resp.torque * reference.length / (m.shear_modulus * polar);
    // M_i = −moment_i − T e₁ has no axial part: θ · moment equals −θ · M.
    0.5 * resp.axial * stretch + twist_energy - 0.5 * (theta.0.dot(&resp.moment_i) + theta.1.dot(&resp.moment_j))
}

/// Evaluates bond `b` on `p` with the end-of-step predicted velocities `v_end`, `w_end`.
/// Returns the load and, if the bond breaks, how.
pub fn evaluate_bond(
    b: &mut Bond,
    params: &BondParams,
    p: &Particles,
    v_end: &[Vector3<f64>],
    w_end: &[Vector3<f64>],
) -> (BondLoad, Option<BreakMode>) {
    let (i, j) = (b.i as usize, b.j as usize);
    let m = &params.material;
    let r = &b.reference;
    let resp = bond_response(&p.position[i], &p.orientation[i], &p.position[j], &p.orientation[j], r, m);
    if let Some(mode) = resp.breaks(m) {
        return (BondLoad::default(), Some(mode));
    }
    let s_tension = resp.sigma_v_tension_fibre
        / if resp.sigma_11_tension_fibre >= 0.0 { m.yield_stress } else { m.compression_factor * m.yield_stress };
    let s_compr = resp.sigma_v_compression_fibre
        / if resp.sigma_11_compression_fibre >= 0.0 { m.yield_stress } else { m.compression_factor * m.yield_stress };
    b.utilisation = s_tension.max(s_compr);
    b.force_i = resp.force_i;
    b.moment_i = resp.moment_i;
    b.force_j = resp.force_j;
    b.moment_j = resp.moment_j;
    let d = p.position[j] - p.position[i];
    let len = d.norm();
    let e1 = d / len;
    let theta = (e1.cross(&(p.orientation[i] * r.axis_in_i)), e1.cross(&(p.orientation[j] * r.axis_in_j)));
    let energy = elastic_energy(&resp, r, m, len - r.length, theta);
    b.energy = energy;
    let mut load = BondLoad {
        force_i: resp.force_i,
        torque_i: resp.moment_i,
        force_j: resp.force_j,
        torque_j: resp.moment_j,
        energy,
        damping_power: 0.0,
    };
    if params.damping_ratio > 0.0 {
        let c = damping_coefficients(r, m, params.damping_ratio, (p.mass[i], p.mass[j]), (p.inertia[i], p.inertia[j]));
        let w_mean = (w_end[i] + w_end[j]) * 0.5;
        let v_r = v_end[j] - v_end[i] - w_mean.cross(&d);
        let v_ax = e1 * e1.dot(&v_r);
        let v_perp = v_r - v_ax;
        let f = v_ax * c.axial + v_perp * c.transverse; // on i
        let couple = d.cross(&f) * 0.5;
        let dw = w_end[j] - w_end[i];
        let t = dw * c.rotation; // on i
        load.force_i += f;
        load.force_j -= f;
        load.torque_i += couple + t;
        load.torque_j += couple - t;
        load.damping_power = c.axial * v_ax.norm_squared() + c.transverse * v_perp.norm_squared() + c.rotation * dw.norm_squared();
    }
    (load, None)
}

/// Section A, I, J and Φ of a bond (m², m⁴, m⁴, 1).
pub(crate) fn section(r: &BondReference, m: &BondMaterial) -> (f64, f64, f64, f64) {
    let rb = r.radius;
    let area = std::f64::consts::PI * rb * rb;
    let inertia = 0.25 * std::f64::consts::PI * rb.powi(4);
    let phi = 12.0 * m.youngs_modulus * inertia / (m.shear_factor * m.shear_modulus * area * r.length * r.length);
    (area, inertia, 2.0 * inertia, phi)
}

/// Damping coefficients of one bond: axial and transverse (N·s/m) and rotational (N·m·s),
/// each 2 ζ_b √(m* k) of its own mode: axial k = EA/L₀, transverse k = 12EI/(L₀³(1+Φ)),
/// torsion k = GJ/L₀ with Θ*.
#[derive(Debug, Clone, Copy)]
pub struct BondDamping {
    pub axial: f64,
    pub transverse: f64,
    pub rotation: f64,
}

impl BondDamping {
    /// The fastest decay rate these dampers give a grain (1/s): the predicted-velocity damper
    /// of the step (see [`crate::dem::sim`]) is stable for rate × Δt < 1 (characteristic
    /// polynomial 2z² + (3x − 2)z − x of the decay with x = rate·Δt has a root at −1 for x = 1).
    /// The transverse damper also spins both grains through its couple ½ d × f.
    pub fn fastest_rate(&self, length: f64, mass: (f64, f64), inertia: (f64, f64)) -> f64 {
        let inv_m = 1.0 / mass.0 + 1.0 / mass.1;
        let inv_i = 1.0 / inertia.0 + 1.0 / inertia.1;
        (self.axial * inv_m).max(self.transverse * (inv_m + 0.25 * length * length * inv_i)).max(self.rotation * inv_i)
    }
}

/// The dampers of a bond with damping ratio `zeta` between grains of masses `mass` (kg) and
/// inertias `inertia` (kg·m²).
pub fn damping_coefficients(r: &BondReference, m: &BondMaterial, zeta: f64, mass: (f64, f64), inertia: (f64, f64)) -> BondDamping {
    let (area, i_b, polar, phi) = section(r, m);
    let m_star = mass.0 * mass.1 / (mass.0 + mass.1);
    let i_star = inertia.0 * inertia.1 / (inertia.0 + inertia.1);
    let l = r.length;
    let k = m.youngs_modulus * area / l;
    let k_t = 12.0 * m.youngs_modulus * i_b / (l.powi(3) * (1.0 + phi));
    let k_r = m.shear_modulus * polar / l;
    BondDamping {
        axial: 2.0 * zeta * (m_star * k).sqrt(),
        transverse: 2.0 * zeta * (m_star * k_t).sqrt(),
        rotation: 2.0 * zeta * (i_star * k_r).sqrt(),
    }
}

/// The highest angular frequency of one bond's two-grain system (rad/s) with its damping
/// ratio for the stability limit: the largest of the axial, torsional and bending modes of
/// the 3-D Timoshenko element (bending: the 4×4 element matrix of one plane, mass-normalised
/// with diag(m_i, Θ_i, m_j, Θ_j)).
pub fn highest_mode(r: &BondReference, m: &BondMaterial, mass: (f64, f64), inertia: (f64, f64)) -> f64 {
    let (area, i_b, polar, phi) = section(r, m);
    let l = r.length;
    let axial = m.youngs_modulus * area / l * (1.0 / mass.0 + 1.0 / mass.1);
    let torsion = m.shear_modulus * polar / l * (1.0 / inertia.0 + 1.0 / inertia.1);
    let c = m.youngs_modulus * i_b / (l.powi(3) * (1.0 + phi));
    #[rustfmt::skip]
    let k = Matrix4::new(
        12.0, 6.0 * l, -12.0, 6.0 * l,
        6.0 * l, (4.0 + phi) * l * l, -6.0 * l, (2.0 - phi) * l * l,
        -12.0, -6.0 * l, 12.0, -6.0 * l,
        6.0 * l, (2.0 - phi) * l * l, -6.0 * l, (4.0 + phi) * l * l,
    ) * c;
    let s = nalgebra::Vector4::new(mass.0, inertia.0, mass.1, inertia.1).map(|x| 1.0 / x.sqrt());
    let kn = Matrix4::from_fn(|a, b| k[(a, b)] * s[a] * s[b]);
    let bending = kn.symmetric_eigenvalues().max();
    axial.max(torsion).max(bending).sqrt()
}
