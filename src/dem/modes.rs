//! The fastest mode of the network as it is (MODEL.md §8), by Lanczos iteration on the
//! matrix-free tangent stiffness: the sharp estimate behind `time_step: AutoModes(safety)`.
//!
//! Velocity Verlet is stable while Δt < 2/ω_max, ω_max² the largest eigenvalue of
//! M^(-1/2) K M^(-1/2) over the free degrees of freedom (translations and rotations). The
//! running bound [`super::timestep::network_limit`] bounds ω_max² by block Gershgorin, which is
//! exact for one pair and for a bonded chain but 1.8 × too strict in a dense packing (the
//! README's *Where methods fail*: case (e) fails at 1.85 × it). This module estimates ω_max²
//! itself. K is the Hessian of the network's elastic energy at the current configuration,
//! without the geometric (initial-stress) terms:
//!
//! - a touching contact (grain pair or grain–wall, MODEL.md §3–4): ½ [k_n (s·n)² + k_t |s_t|²
//!   + K_ϕ |θ_t|²] with the slip s = u_i − u_j + (b_i θ_i + b_j θ_j) × n (b the lever arm of
//!   the scene's convention), k_n = ∂f_n/∂δ (Hertz 2E*√(R*δ)), k_t (Mindlin 8G*√(R*δ) or
//!   the constant K_t), K_ϕ = k (c_s r_ij)²/4 (4.21), θ_t the relative rotation across n;
//! - a bond (4.22)–(4.26), the Timoshenko beam of [`super::bonds::highest_mode`] in its current
//!   axis e: axial EA/L₀ and torsion GJ/L₀ along e, and in the section plane the 4 × 4
//!   bending block on each end's transverse displacement and tilt θ × e;
//! - a membrane spring: k along its current direction.
//!
//! The explicit dashpots and bond dampers form the damping operator M^(-1/2) C M^(-1/2) of the
//! same shape ([`Operator::Damping`]): the dashpots D_n (and a tangential dashpot) on the same
//! slip, each bond's axial, transverse and rotational dampers on its relative velocity
//! v_j − v_i − ω̄ × d and spin ω_j − ω_i, counted twice (the predicted-velocity damper is alone
//! stable for rate·Δt < 1, half a dashpot's 2/c: [`super::bonds::BondDamping::fastest_rate`]).
//!
//! Lanczos' largest Ritz value θ rises to λ_max from below; Kahan's residual bound β_k |s_k|
//! (an eigenvalue lies within it of θ) is added, so that the estimate is θ + β_k |s_k|. The
//! start vector is a fixed pseudo-random sequence, so the estimate is a function of the state
//! alone (deterministic, the same on any thread count).

use nalgebra::{DMatrix, Vector3};

use super::bonds::{damping_coefficients, section};
use super::laws::normal::{normal_force, tangent_stiffness};
use super::material::{PairParams, PairTable};
use super::particles::pair_effective_mass;
use super::state::{DashpotScheme, SimState};

/// Lanczos steps per estimate. On `dense_box` (1 000 grains, z ≈ 6) the estimate with its
/// residual bound lies 3.5e-6 above 3 000 steps of power iteration
/// (`stability::the_fastest_mode_estimate_…`, which allows 2 %).
pub const LANCZOS_STEPS: usize = 32;

/// One touching contact's tangent stiffness.
#[derive(Debug, Clone, Copy)]
struct ContactTerm {
    i: usize,
    /// The partner grain; `None` for a wall (immovable).
    j: Option<usize>,
    /// Unit normal from i towards the partner.
    n: Vector3<f64>,
    k_n: f64,
    k_t: f64,
    k_phi: f64,
    /// Lever arms of i and j, m.
    b_i: f64,
    b_j: f64,
}

/// One bond's beam, in its current axis.
#[derive(Debug, Clone, Copy)]
struct BondTerm {
    i: usize,
    j: usize,
    e: Vector3<f64>,
    /// EA/L₀ (N/m) and GJ/L₀ (N·m).
    axial: f64,
    torsion: f64,
    /// EI/(L₀³(1+Φ)) (N/m), L₀ (m) and Φ.
    bending: f64,
    length: f64,
    phi: f64,
}

/// One bond's dampers (N·s/m, N·s/m, N·m·s), doubled (module docs), with its branch d = x_j − x_i (m).
#[derive(Debug, Clone, Copy)]
struct BondDamperTerm {
    i: usize,
    j: usize,
    e: Vector3<f64>,
    d: Vector3<f64>,
    axial: f64,
    transverse: f64,
    rotation: f64,
}

/// Which quadratic form of the network an operator holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operator {
    /// The tangent stiffness K: eigenvalues ω² (1/s²).
    Stiffness,
    /// The explicit dampers C: eigenvalues are decay rates (1/s). Empty under implicit
    /// normal dashpots unless bonds or tangential dashpots damp.
    Damping,
}

/// One membrane spring along its current direction.
#[derive(Debug, Clone, Copy)]
struct SpringTerm {
    a: usize,
    b: usize,
    e: Vector3<f64>,
    k: f64,
}

/// The mass-weighted tangent stiffness M^(-1/2) K M^(-1/2) of a state, matrix-free.
#[derive(Debug, Clone)]
pub struct NetworkOperator {
    n: usize,
    contacts: Vec<ContactTerm>,
    bonds: Vec<BondTerm>,
    dampers: Vec<BondDamperTerm>,
    springs: Vec<SpringTerm>,
    /// 1/√m and 1/√Θ of the free degrees of freedom, 0 where the motion is prescribed. A grain
    /// prescribed along one axis only (`Along`) counts as free: constraining a degree of
    /// freedom can only lower λ_max (Cauchy interlacing), so the estimate stays on the safe side.
    inv_sqrt_m: Vec<f64>,
    inv_sqrt_theta: Vec<f64>,
}

impl NetworkOperator {
    /// The stiffness or damping operator of `state` with laws `table`; `wall_hit(grain, wall)`
    /// is a wall contact's overlap (m) and unit normal from the grain towards the wall, `None`
    /// where it does not touch.
    pub fn new(
        state: &SimState,
        table: &PairTable,
        what: Operator,
        wall_hit: impl Fn(usize, usize) -> Option<(f64, Vector3<f64>)>,
    ) -> Self {
        let p = &state.particles;
        let stiffness = what == Operator::Stiffness;
        let explicit = state.normal_dashpot == DashpotScheme::Explicit;
        // A contact's three coefficients: springs k_n, k_t, K_ϕ, or dashpots D_n, D_t, 0.
        let coefficients = |pp: &PairParams, delta: f64, r_star: f64, m_star: f64| {
            if stiffness {
                (tangent_stiffness(&pp.normal, delta, r_star), pp.tangential.stiffness(r_star, delta), pp.rolling_spring(2.0 * r_star))
            } else {
                let d_n = if explicit { normal_force(&pp.normal, delta, 0.0, r_star, m_star).damping } else { 0.0 };
                (d_n, pp.tangential_damping, 0.0)
            }
        };
        let count = p.len();
        let image = state.periodic.image();
        let mut contacts = Vec::new();
        for c in state.pairs.iter().filter(|c| c.state.touching) {
            let (i, j) = (c.i as usize, c.j as usize);
            let d = image.min_image(p.position[j] - p.position[i]);
            let dist = d.norm();
            let (ri, rj) = (p.radius[i], p.radius[j]);
            let delta = ri + rj - dist;
            if !(delta > 0.0) {
                continue;
            }
            let r_star = ri * rj / (ri + rj);
            let pp = table.get(p.material[i], p.material[j]);
            let n = d / dist;
            // The dashpot's m*, as the contact law takes it (MODEL.md §3).
            let m_star = pair_effective_mass(&p.motion[i], p.mass[i], &p.motion[j], p.mass[j], &n);
            let (k_n, k_t, k_phi) = coefficients(pp, delta, r_star, m_star);
            contacts.push(ContactTerm {
                i,
                j: Some(j),
                n,
                k_n,
                k_t,
                k_phi,
                b_i: state.lever_arm.velocity_branch(ri, delta),
                b_j: state.lever_arm.velocity_branch(rj, delta),
            });
        }
        for c in state.wall_contacts.iter().filter(|c| c.state.touching) {
            let (g, w) = (c.grain as usize, c.wall as usize);
            let Some((delta, normal)) = wall_hit(g, w).filter(|h| h.0 > 0.0) else { continue };
            let r_star = state.wall_radius.r_star(p.radius[g]);
            let pp = table.get(p.material[g], state.walls[w].material);
            let (k_n, k_t, k_phi) = coefficients(pp, delta, r_star, p.mass[g]);
            contacts.push(ContactTerm {
                i: g,
                j: None,
                n: normal,
                k_n,
                k_t,
                k_phi,
                b_i: state.lever_arm.wall_branch(p.radius[g], delta),
                b_j: 0.0,
            });
        }
        let (mut bonds, mut dampers) = (Vec::new(), Vec::new());
        if let Some(params) = state.bonds.params {
            let m = &params.material;
            for b in &state.bonds.bonds {
                let (i, j) = (b.i as usize, b.j as usize);
                let d = image.min_image(p.position[j] - p.position[i]);
                if !stiffness {
                    if params.damping_ratio > 0.0 {
                        let own = ((p.mass[i], p.mass[j]), (p.inertia[i], p.inertia[j]));
                        let c = damping_coefficients(&b.reference, m, params.damping_ratio, own.0, own.1);
                        let (axial, transverse, rotation) = (2.0 * c.axial, 2.0 * c.transverse, 2.0 * c.rotation);
                        dampers.push(BondDamperTerm { i, j, e: d.normalize(), d, axial, transverse, rotation });
                    }
                    continue;
                }
                let (area, i_b, polar, phi) = section(&b.reference, m);
                let l = b.reference.length;
                bonds.push(BondTerm {
                    i,
                    j,
                    e: d.normalize(),
                    axial: m.youngs_modulus * area / l,
                    torsion: m.shear_modulus * polar / l,
                    bending: m.youngs_modulus * i_b / (l.powi(3) * (1.0 + phi)),
                    length: l,
                    phi,
                });
            }
        }
        let mut springs = Vec::new();
        for m in state.membranes.iter().filter(|_| stiffness) {
            for s in &m.springs {
                let (a, b) = (s.a as usize, s.b as usize);
                let d = p.position[b] - p.position[a];
                let len = d.norm();
                if len > 0.0 {
                    springs.push(SpringTerm { a, b, e: d / len, k: m.stiffness });
                }
            }
        }
        let inv_sqrt_m = (0..count).map(|i| if p.motion[i].velocity.is_none() { 1.0 / p.mass[i].sqrt() } else { 0.0 }).collect();
        let inv_sqrt_theta =
            (0..count).map(|i| if p.motion[i].angular_velocity.is_none() { 1.0 / p.inertia[i].sqrt() } else { 0.0 }).collect();
        Self { n: count, contacts, bonds, dampers, springs, inv_sqrt_m, inv_sqrt_theta }
    }

    /// Degrees of freedom: 3 translations then 3 rotations per grain, as `[u_0 … u_{n-1} | θ_0 … θ_{n-1}]`.
    pub fn len(&self) -> usize {
        2 * self.n
    }

    /// Whether the state has no grain.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// out = M^(-1/2) K M^(-1/2) y (mass-weighted: y_u = √m u, y_θ = √Θ θ).
    pub fn apply(&self, y: &[Vector3<f64>], out: &mut [Vector3<f64>]) {
        let n = self.n;
        let u = |i: usize| y[i] * self.inv_sqrt_m[i];
        let t = |i: usize| y[n + i] * self.inv_sqrt_theta[i];
        out.iter_mut().for_each(|v| *v = Vector3::zeros());
        for c in &self.contacts {
            let (uj, tj) = c.j.map_or((Vector3::zeros(), Vector3::zeros()), |j| (u(j), t(j)));
            let ti = t(c.i);
            let s = u(c.i) - uj + (ti * c.b_i + tj * c.b_j).cross(&c.n);
            let sn = s.dot(&c.n);
            let f_t = (s - c.n * sn) * c.k_t;
            let force = c.n * (c.k_n * sn) + f_t;
            let rel = ti - tj;
            let m_roll = (rel - c.n * rel.dot(&c.n)) * c.k_phi;
            let lever = c.n.cross(&f_t);
            out[c.i] += force;
            out[n + c.i] += lever * c.b_i + m_roll;
            if let Some(j) = c.j {
                out[j] -= force;
                out[n + j] += lever * c.b_j - m_roll;
            }
        }
        for b in &self.bonds {
            let (e, l, phi) = (b.e, b.length, b.phi);
            let (ui, uj, ti, tj) = (u(b.i), u(b.j), t(b.i), t(b.j));
            // Along the axis: stretch and twist.
            let fa = e * (b.axial * e.dot(&(ui - uj)));
            let ma = e * (b.torsion * e.dot(&(ti - tj)));
            // In the section plane: transverse displacements w and tilts τ = θ × e, the beam's
            // (v, φ) of each bending plane at once (the section is round).
            let perp = |v: Vector3<f64>| v - e * e.dot(&v);
            let (wi, wj, si, sj) = (perp(ui), perp(uj), ti.cross(&e), tj.cross(&e));
            let c = b.bending;
            let f_wi = (wi * 12.0 + si * (6.0 * l) - wj * 12.0 + sj * (6.0 * l)) * c;
            let f_si = (wi * (6.0 * l) + si * ((4.0 + phi) * l * l) - wj * (6.0 * l) + sj * ((2.0 - phi) * l * l)) * c;
            let f_wj = -f_wi;
            let f_sj = (wi * (6.0 * l) + si * ((2.0 - phi) * l * l) - wj * (6.0 * l) + sj * ((4.0 + phi) * l * l)) * c;
            // A tilt's conjugate load is the moment e × F_τ (δτ = δθ × e).
            out[b.i] += fa + f_wi;
            out[b.j] += -fa + f_wj;
            out[n + b.i] += ma + e.cross(&f_si);
            out[n + b.j] += -ma + e.cross(&f_sj);
        }
        for b in &self.dampers {
            let (ui, uj, ti, tj) = (u(b.i), u(b.j), t(b.i), t(b.j));
            // ½ vᵀCv = ½ [c_a |v_ax|² + c_t |v_⊥|² + c_r |ω_j − ω_i|²], v = v_j − v_i − ω̄ × d.
            let v = uj - ui - ((ti + tj) * 0.5).cross(&b.d);
            let v_ax = b.e * b.e.dot(&v);
            let f = v_ax * b.axial + (v - v_ax) * b.transverse; // −∂/∂v_i, the load on i
            let couple = b.d.cross(&f) * 0.5;
            let spin = (tj - ti) * b.rotation;
            out[b.i] -= f;
            out[b.j] += f;
            out[n + b.i] -= couple + spin;
            out[n + b.j] -= couple - spin;
        }
        for s in &self.springs {
            let f = s.e * (s.k * s.e.dot(&(u(s.a) - u(s.b))));
            out[s.a] += f;
            out[s.b] -= f;
        }
        for i in 0..n {
            out[i] *= self.inv_sqrt_m[i];
            out[n + i] *= self.inv_sqrt_theta[i];
        }
    }

    /// The largest eigenvalue of the operator by `steps` Lanczos steps (ω_max², 1/s², of the
    /// stiffness; the fastest decay rate, 1/s, of the dampers): the largest Ritz value plus its
    /// residual bound. `None` when nothing is stiff.
    pub fn largest_eigenvalue(&self, steps: usize) -> Option<f64> {
        let dim = self.len();
        if dim == 0 {
            return None;
        }
        let dot = |a: &[Vector3<f64>], b: &[Vector3<f64>]| a.iter().zip(b).map(|(x, y)| x.dot(y)).sum::<f64>();
        // Start: a fixed splitmix sequence, on the free degrees of freedom only.
        let mut seed = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            seed = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = seed;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let n = self.n;
        let mut q: Vec<Vector3<f64>> = (0..dim)
            .map(|a| {
                let free = if a < n { self.inv_sqrt_m[a] } else { self.inv_sqrt_theta[a - n] } > 0.0;
                let v = Vector3::new(next(), next(), next());
                if free { v } else { Vector3::zeros() }
            })
            .collect();
        let norm = dot(&q, &q).sqrt();
        if !(norm > 0.0) {
            return None;
        }
        q.iter_mut().for_each(|v| *v /= norm);
        let mut q_prev = vec![Vector3::zeros(); dim];
        let mut w = vec![Vector3::zeros(); dim];
        let (mut alpha, mut beta) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
        let mut b_prev = 0.0;
        for _ in 0..steps {
            self.apply(&q, &mut w);
            let a = dot(&w, &q);
            for k in 0..dim {
                w[k] -= q[k] * a + q_prev[k] * b_prev;
            }
            alpha.push(a);
            let b = dot(&w, &w).sqrt();
            beta.push(b);
            // An invariant subspace: the Ritz values are exact.
            if !(b > 1e-12 * a.abs().max(f64::MIN_POSITIVE)) {
                break;
            }
            for k in 0..dim {
                q_prev[k] = q[k];
                q[k] = w[k] / b;
            }
            b_prev = b;
        }
        let m = alpha.len();
        let tri = DMatrix::from_fn(m, m, |r, c| {
            if r == c {
                alpha[r]
            } else if r + 1 == c {
                beta[r]
            } else if c + 1 == r {
                beta[c]
            } else {
                0.0
            }
        });
        let eig = tri.symmetric_eigen();
        let (top, &theta) = eig.eigenvalues.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
        let residual = beta[m - 1] * eig.eigenvectors[(m - 1, top)].abs();
        let lambda = theta + residual;
        (lambda > 0.0 && lambda.is_finite()).then_some(lambda)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::bonds::{BondParams, highest_mode};
    use crate::dem::laws::bond::BondMaterial;
    use crate::dem::material::{Material, NormalDamping};
    use crate::dem::particles::Motion;

    /// Two grains (r = 0.2 mm and `ratio` × it, 1 % apart along `axis`) joined by Table 5.1's
    /// binder with bond dampers ζ_b, no contact.
    fn one_bond_of(axis: Vector3<f64>, zeta: f64, ratio: f64) -> SimState {
        let r = 0.2e-3;
        let mat = Material { normal_damping: NormalDamping::None, ..Material::elastic("sand", 1.5e6, 9.4e10, 0.1) };
        let mut st = SimState::new(vec![mat], 1e-12, 0.1 * r, 1);
        st.particles.push(Vector3::zeros(), r, 1.5e6, 0);
        st.particles.push(axis.normalize() * 1.01 * (1.0 + ratio) * r, ratio * r, 1.5e6, 0);
        let params = BondParams { material: BondMaterial::table_5_1(), damping_ratio: zeta };
        st.bonds.create_listed(&st.particles, params, &[(0, 1)], 0.0);
        st
    }

    fn one_bond(axis: Vector3<f64>, zeta: f64) -> SimState {
        one_bond_of(axis, zeta, 0.8)
    }

    fn no_wall(_: usize, _: usize) -> Option<(f64, Vector3<f64>)> {
        None
    }

    #[test]
    fn one_bond_s_fastest_mode_is_its_beam_element_s_highest_mode_in_any_direction() {
        // The 12 degrees of freedom are spanned within 12 Lanczos steps: the estimate is the
        // exact λ_max of the element, which `highest_mode` takes from the axial, torsional and
        // 4 × 4 bending blocks separately (round off: 1e-9).
        for axis in [Vector3::x(), Vector3::new(0.3, -1.0, 0.7)] {
            let st = one_bond(axis, 0.0);
            let table = PairTable::build(&st.materials);
            let p = &st.particles;
            let b = &st.bonds.bonds[0];
            let params = st.bonds.params.unwrap();
            let exact = highest_mode(&b.reference, &params.material, (p.mass[0], p.mass[1]), (p.inertia[0], p.inertia[1])).powi(2);
            let op = NetworkOperator::new(&st, &table, Operator::Stiffness, no_wall);
            let lambda = op.largest_eigenvalue(LANCZOS_STEPS).unwrap();
            assert!((lambda / exact - 1.0).abs() < 1e-9, "axis {axis:?}: Lanczos {lambda:e}, element {exact:e}");
        }
    }

    #[test]
    fn a_held_partner_takes_its_degrees_of_freedom_out_of_the_bond_s_modes() {
        // Grain 0 fixed: the element's modes with grain 0 infinitely heavy (`highest_mode` at
        // m_0 = Θ_0 = ∞), below the free pair's.
        let mut st = one_bond(Vector3::z(), 0.0);
        st.particles.motion[0] = Motion::FIXED;
        let table = PairTable::build(&st.materials);
        let p = &st.particles;
        let b = &st.bonds.bonds[0];
        let params = st.bonds.params.unwrap();
        let held = highest_mode(&b.reference, &params.material, (f64::INFINITY, p.mass[1]), (f64::INFINITY, p.inertia[1])).powi(2);
        let lambda = NetworkOperator::new(&st, &table, Operator::Stiffness, no_wall).largest_eigenvalue(LANCZOS_STEPS).unwrap();
        assert!((lambda / held - 1.0).abs() < 1e-9, "Lanczos {lambda:e}, held element {held:e}");
    }

    #[test]
    fn a_bond_s_fastest_damping_rate_is_twice_its_dampers_fastest_rate() {
        // Each damper is rank one per direction, c |a|² with a its velocity map: the transverse
        // one c_t (1/m_i + 1/m_j + L²/4 (1/Θ_i + 1/Θ_j)), as `fastest_rate` has it; doubled for
        // the predicted-velocity damper (module docs). Between equal grains the three act on
        // orthogonal motions (the transverse one on the mean spin, the rotational one on the
        // difference), so λ_max is the largest of them; between unequal grains they couple
        // through the spins, and λ_max lies between the largest and the sum of the three.
        for ratio in [1.0, 0.8] {
            let st = one_bond_of(Vector3::new(1.0, 2.0, -0.5), 0.02, ratio);
            let table = PairTable::build(&st.materials);
            let p = &st.particles;
            let b = &st.bonds.bonds[0];
            let params = st.bonds.params.unwrap();
            let (mass, inertia) = ((p.mass[0], p.mass[1]), (p.inertia[0], p.inertia[1]));
            let c = damping_coefficients(&b.reference, &params.material, 0.02, mass, inertia);
            let largest = 2.0 * c.fastest_rate(b.reference.length, mass, inertia);
            let (inv_m, inv_i, l) = (1.0 / mass.0 + 1.0 / mass.1, 1.0 / inertia.0 + 1.0 / inertia.1, b.reference.length);
            let sum = 2.0 * (c.axial * inv_m + c.transverse * (inv_m + 0.25 * l * l * inv_i) + c.rotation * inv_i);
            let rate = NetworkOperator::new(&st, &table, Operator::Damping, no_wall).largest_eigenvalue(LANCZOS_STEPS).unwrap();
            if ratio == 1.0 {
                assert!((rate / largest - 1.0).abs() < 1e-9, "equal grains: Lanczos {rate:e}, dampers {largest:e}");
            } else {
                assert!(rate >= largest * (1.0 - 1e-9) && rate <= sum * (1.0 + 1e-9), "{largest:e} ≤ {rate:e} ≤ {sum:e}");
            }
        }
    }

    #[test]
    fn the_operator_is_symmetric() {
        // xᵀ(Ay) = yᵀ(Ax) for random x, y on a bonded, damped pair: the Hessians are symmetric, so
        // Lanczos' three-term recurrence applies.
        let st = one_bond(Vector3::new(0.2, 0.9, 0.4), 0.05);
        let table = PairTable::build(&st.materials);
        for what in [Operator::Stiffness, Operator::Damping] {
            let op = NetworkOperator::new(&st, &table, what, no_wall);
            let x: Vec<Vector3<f64>> = (0..4).map(|k| Vector3::new(1.0 + k as f64, -0.5 * k as f64, 0.3)).collect();
            let y: Vec<Vector3<f64>> = (0..4).map(|k| Vector3::new(0.7, 2.0 - k as f64, (k * k) as f64)).collect();
            let (mut ax, mut ay) = (vec![Vector3::zeros(); 4], vec![Vector3::zeros(); 4]);
            op.apply(&x, &mut ax);
            op.apply(&y, &mut ay);
            let xay: f64 = x.iter().zip(&ay).map(|(a, b)| a.dot(b)).sum();
            let yax: f64 = y.iter().zip(&ax).map(|(a, b)| a.dot(b)).sum();
            assert!((xay - yax).abs() <= 1e-12 * xay.abs().max(yax.abs()), "{what:?}: {xay:e} against {yax:e}");
        }
    }
}
