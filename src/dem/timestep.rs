//! Critical time steps of the explicit integration (MODEL.md §8, verification case DT-1).
//!
//! The estimate is made on the lightest free grain (the one with the highest contact
//! frequencies) for every law the scene uses:
//! - Rayleigh step Δt_R = π r_min √(ρ/G)/(0.1631 ν + 0.8766) (elastic wave transit);
//! - normal springs: ω = √(k/m*) with m* = m/2 between grains and m against a wall; for
//!   Hertz k is the tangent stiffness 2E*√(R*δ) at the largest current overlap;
//! - constant tangential springs: ω = √(7 k_t/m) (two spheres), √(3.5 k_t/m) (sphere–wall),
//!   the rotation coupling of a solid sphere (DT-1);
//! - rolling springs K_ϕ = k (c_s r_ij)²/4: ω² = 2K_ϕ/Θ between equal grains, K_ϕ/Θ on a wall;
//! - each oscillator's limit is (2/ω)(√(1+ζ²) − ζ) with its damping ratio ζ: an explicit step of
//!   a damped spring is unstable earlier than an undamped one (ζ ≈ 4 for the thesis's smallest
//!   grains makes it ~8× smaller). Under [`DashpotScheme::Implicit`] the normal dashpots are
//!   solved after the kick and leave the normal spring's limit at its undamped 2/ω.
//!
//! The running estimates read the network as it is: [`network_limit`], a block-Gershgorin
//! bound (`time_step: Auto`), and [`modes_limit`], its fastest mode by Lanczos
//! ([`super::modes`], `time_step: AutoModes`).

use serde::{Deserialize, Serialize};

use super::bonds::{damping_coefficients, highest_mode};
use super::laws::normal::tangent_stiffness;
use super::material::{HertzDampingParams, LinearDampingParams, PairNormal, PairParams, PairTable, PairTangential};
use super::state::{DashpotScheme, SimState};

/// One stability limit and where it comes from.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StepLimit {
    /// Largest stable Δt for this mode, s.
    pub dt: f64,
    /// Which oscillator gives it, e.g. "normal spring grain–grain (material sand)".
    pub mode: String,
}

/// The critical steps of a state.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
pub struct CriticalStep {
    /// Rayleigh step of the softest grain material, s.
    pub rayleigh: Option<f64>,
    /// Every spring limit found, smallest first.
    pub springs: Vec<StepLimit>,
}

impl CriticalStep {
    /// The smallest limit, s, and its mode; `None` if the state has nothing that oscillates.
    pub fn smallest(&self) -> Option<StepLimit> {
        let mut best = self.springs.first().cloned();
        if let Some(r) = self.rayleigh
            && best.as_ref().is_none_or(|b| r < b.dt)
        {
            best = Some(StepLimit { dt: r, mode: "Rayleigh wave step".into() });
        }
        best
    }
}

/// (2/ω)(√(1+ζ²) − ζ): stability limit of velocity Verlet for a damped oscillator (DT-1).
pub fn damped_limit(omega: f64, zeta: f64) -> f64 {
    2.0 / omega * ((1.0 + zeta * zeta).sqrt() - zeta)
}

/// Rayleigh step π r √(ρ/G)/(0.1631 ν + 0.8766), s.
pub fn rayleigh_step(radius: f64, density: f64, shear_modulus: f64, poisson: f64) -> f64 {
    std::f64::consts::PI * radius * (density / shear_modulus).sqrt() / (0.1631 * poisson + 0.8766)
}

/// Critical steps of `state` with mixed laws `table`.
pub fn critical_time_step(state: &SimState, table: &PairTable) -> CriticalStep {
    critical_time_step_under(state, table, state.normal_dashpot)
}

/// Critical steps of `state` as if its normal dashpots were solved by `scheme` (what the
/// other scheme would allow, for the run's systems report).
pub fn critical_time_step_under(state: &SimState, table: &PairTable, scheme: DashpotScheme) -> CriticalStep {
    let p = &state.particles;
    let mut out = CriticalStep::default();
    // Lightest grain that can move, per material: it has the highest frequencies.
    let mut lightest: Vec<Option<usize>> = vec![None; state.materials.len()];
    for i in 0..p.len() {
        if p.motion[i].velocity.is_some() && p.motion[i].angular_velocity.is_some() {
            continue;
        }
        let slot = &mut lightest[p.material[i] as usize];
        if slot.is_none_or(|k| p.mass[i] < p.mass[k]) {
            *slot = Some(i);
        }
    }
    let mut max_overlap = vec![0.0f64; p.len()];
    let image = state.periodic.image();
    for c in state.pairs.iter().filter(|c| c.state.touching) {
        let d =
            p.radius[c.i as usize] + p.radius[c.j as usize] - image.min_image(p.position[c.j as usize] - p.position[c.i as usize]).norm();
        max_overlap[c.i as usize] = max_overlap[c.i as usize].max(d);
        max_overlap[c.j as usize] = max_overlap[c.j as usize].max(d);
    }
    let global_overlap = max_overlap.iter().cloned().fold(0.0, f64::max);
    let sorted = |mut m: Vec<u16>| {
        m.sort_unstable();
        m.dedup();
        m
    };
    let wall_materials = sorted(state.walls.iter().map(|w| w.material).collect());
    let grain_materials = sorted(p.material.clone());
    for (ma, grain) in lightest.iter().enumerate() {
        let Some(i) = *grain else { continue };
        let mat = &state.materials[ma];
        let (m, r) = (p.mass[i], p.radius[i]);
        let rs = rayleigh_step(r, mat.density, mat.shear_modulus(), mat.poisson_ratio);
        out.rayleigh = Some(out.rayleigh.map_or(rs, |x: f64| x.min(rs)));
        // Partners: grains of any material present, and every wall material.
        let mut partners: Vec<(u16, bool)> = grain_materials.iter().map(|&b| (b, false)).collect();
        partners.extend(wall_materials.iter().map(|&w| (w, true)));
        for (mb, wall) in partners {
            let Some(pp) = table.try_get(ma as u16, mb) else {
                continue;
            };
            let what = if wall { "grain–wall" } else { "grain–grain" };
            let m_star = if wall { m } else { 0.5 * m };
            let r_star = if wall { state.wall_radius.r_star(r) } else { 0.5 * r };
            let (k, d) = match pp.normal {
                PairNormal::Linear { k, damping } => (
                    k,
                    match damping {
                        LinearDampingParams::Constant(d) => d,
                        LinearDampingParams::Ratio(z) => 2.0 * z * (m_star * k).sqrt(),
                    },
                ),
                PairNormal::Hertz { damping, .. } => {
                    let k = tangent_stiffness(&pp.normal, global_overlap, r_star);
                    let d = match damping {
                        HertzDampingParams::Constant(d) => d,
                        HertzDampingParams::Tsuji { factor } => factor * (m_star * k).sqrt(),
                    };
                    (k, d)
                }
            };
            // Implicit dashpots take nothing from the explicit step: only the spring limits it.
            let d = if scheme == DashpotScheme::Implicit { 0.0 } else { d };
            if k > 0.0 {
                let omega = (k / m_star).sqrt();
                let zeta = d / (2.0 * (m_star * k).sqrt());
                out.springs.push(StepLimit {
                    dt: damped_limit(omega, zeta),
                    mode: if scheme == DashpotScheme::Implicit {
                        format!("normal spring {what} ({}, implicit dashpot)", mat.name)
                    } else {
                        format!("normal spring {what} ({}, ζ = {zeta:.3})", mat.name)
                    },
                });
            }
            if let PairTangential::Constant(kt) = pp.tangential
                && kt > 0.0
            {
                let w2 = if wall { 3.5 * kt / m } else { 7.0 * kt / m };
                let zeta = pp.tangential_damping / (2.0 * (m_star * kt).sqrt());
                out.springs.push(StepLimit { dt: damped_limit(w2.sqrt(), zeta), mode: format!("tangential spring {what} ({})", mat.name) });
            }
            if pp.rolling_shape > 0.0 {
                let r_ij = if wall { 2.0 * r } else { r };
                let k_phi = pp.rolling_spring(r_ij);
                let w2 = if wall { k_phi / p.inertia[i] } else { 2.0 * k_phi / p.inertia[i] };
                out.springs.push(StepLimit { dt: 2.0 / w2.sqrt(), mode: format!("rolling spring {what} ({})", mat.name) });
            }
        }
    }
    // Bonds: the highest mode of every bond's two-grain beam element (the smallest, most
    // stiffly bonded pair decides).
    if let Some(params) = state.bonds.params {
        let mut best: Option<(f64, usize)> = None;
        for (k, b) in state.bonds.bonds.iter().enumerate() {
            let (i, j) = (b.i as usize, b.j as usize);
            let (mass, inertia) = ((p.mass[i], p.mass[j]), (p.inertia[i], p.inertia[j]));
            let w = highest_mode(&b.reference, &params.material, mass, inertia);
            let mut dt = 2.0 / w;
            if params.damping_ratio > 0.0 {
                let c = damping_coefficients(&b.reference, &params.material, params.damping_ratio, mass, inertia);
                dt = dt.min(1.0 / c.fastest_rate(b.reference.length, mass, inertia));
            }
            if best.is_none_or(|(d, _)| dt < d) {
                best = Some((dt, k));
            }
        }
        if let Some((dt, k)) = best {
            let b = &state.bonds.bonds[k];
            out.springs.push(StepLimit {
                dt,
                mode: format!("bond beam modes and dampers (grains {} and {}, ζ_b = {})", b.i, b.j, params.damping_ratio),
            });
        }
    }
    for m in &state.membranes {
        out.springs.push(StepLimit { dt: 2.0 / m.highest_mode(p), mode: format!("membrane springs ({})", m.name) });
    }
    // A frictionless law has no tangential oscillator: keep only real limits.
    out.springs.retain(|l| l.dt.is_finite() && l.dt > 0.0);
    out.springs.sort_by(|a, b| a.dt.total_cmp(&b.dt));
    out
}

/// The stability limit of the contact network as it is now (MODEL.md §8: "a grain with z
/// contacts oscillates up to √z faster"; Hertz stiffness grows with the overlap).
///
/// The undamped step of velocity Verlet is stable while Δt < 2/ω_max, with ω_max² the largest
/// eigenvalue of M^(-1/2) K M^(-1/2) (K the tangent stiffness of every touching contact, M the
/// masses and moments of inertia of the free degrees of freedom). Block Gershgorin
/// (Feingold–Varga) bounds it by the largest row sum of block norms: for grain i's
/// translation and its rotation, each touching contact adds
///
/// - normal spring k_n = ∂f_n/∂δ (Hertz 2E*√(R*δ), linear k): k_n (1/m_i + 1/√(m_i m_j)) to
///   the translation;
/// - tangential spring k_t (Mindlin 8G*√(R*δ), or the constant K_t), acting on the slip
///   u_i − u_j + (r_i θ_i + r_j θ_j) × n: k_t (1/m_i + r_i/√(m_i Θ_i) + 1/√(m_i m_j) +
///   r_j/√(m_i Θ_j)) to the translation and k_t (r_i²/Θ_i + r_i/√(Θ_i m_i) + r_i/√(Θ_i m_j) +
///   r_i r_j/√(Θ_i Θ_j)) to the rotation;
/// - rolling spring K_ϕ = k (c_s r_ij)²/4 (4.21): K_ϕ (1/Θ_i + 1/√(Θ_i Θ_j)) to the rotation;
///
/// with a wall, or a grain whose motion is prescribed, infinitely heavy (its terms vanish), and
/// no row for a prescribed degree of freedom. For one linear pair this is exact (2k/m = k/m*);
/// for two equal spheres' tangential mode it gives 8.2 k_t/m against the exact 7 k_t/m (DT-1),
/// and for a packing it is an upper bound of ω_max (a lower bound of the limit; the test
/// compares it with the eigenvalues of the assembled K). Dashpots (explicit scheme) are bounded
/// the same way by their rate c (N·s/m per kg): the limit is then 2/(√(ω² + (c/2)²) + c/2),
/// the damped limit (2/ω)(√(1+ζ²) − ζ) at ζ = c/(2ω), conservative in both ω and c.
///
/// `wall_overlap(grain, wall)` is the overlap δ of a wall contact, m (the step's own query).
/// Returns `None` when nothing touches and nothing is bonded or held by a membrane spring.
pub fn network_limit(state: &SimState, table: &PairTable, wall_overlap: impl Fn(usize, usize) -> f64) -> Option<StepLimit> {
    let p = &state.particles;
    let n = p.len();
    // Row sums: stiffness and damping, translation and rotation (per unit mass or inertia).
    let mut k_u = vec![0.0f64; n];
    let mut k_w = vec![0.0f64; n];
    let mut c_u = vec![0.0f64; n];
    let mut c_w = vec![0.0f64; n];
    let mut z = vec![0u32; n];
    let implicit = state.normal_dashpot == DashpotScheme::Implicit;
    let free_u = |i: usize| p.motion[i].velocity.is_none();
    let free_w = |i: usize| p.motion[i].angular_velocity.is_none();
    // 1/√(a b) of grain i's inertia `a` against partner inertia `b`, 0 for an immovable partner.
    let inv = |a: f64, b: Option<f64>| b.map_or(0.0, |b| 1.0 / (a * b).sqrt());
    let mut add = |i: usize, j: Option<usize>, pp: &PairParams, delta: f64, r_star: f64, r_ij: f64| {
        let (mi, ti, ri) = (p.mass[i], p.inertia[i], p.radius[i]);
        let mj = j.filter(|&j| free_u(j)).map(|j| p.mass[j]);
        let tj = j.filter(|&j| free_w(j)).map(|j| p.inertia[j]);
        let rj = j.map_or(0.0, |j| p.radius[j]);
        let m_star = mj.map_or(mi, |mj| mi * mj / (mi + mj));
        let k_n = tangent_stiffness(&pp.normal, delta, r_star);
        let d_n = if implicit { 0.0 } else { crate::dem::laws::normal_force(&pp.normal, delta, 0.0, r_star, m_star).damping };
        let k_t = pp.tangential.stiffness(r_star, delta);
        let k_phi = pp.rolling_spring(r_ij);
        let d_t = pp.tangential_damping;
        let u_t = 1.0 / mi + ri / (mi * ti).sqrt() + inv(mi, mj) + rj * inv(mi, tj);
        let w_t = ri * ri / ti + ri / (ti * mi).sqrt() + ri * inv(ti, mj) + ri * rj * inv(ti, tj);
        let w_r = 1.0 / ti + inv(ti, tj);
        let u_n = 1.0 / mi + inv(mi, mj);
        k_u[i] += k_n * u_n + k_t * u_t;
        c_u[i] += d_n * u_n + d_t * u_t;
        k_w[i] += k_t * w_t + k_phi * w_r;
        c_w[i] += d_t * w_t;
        z[i] += 1;
    };
    let image = state.periodic.image();
    for c in state.pairs.iter().filter(|c| c.state.touching) {
        let (i, j) = (c.i as usize, c.j as usize);
        let (ri, rj) = (p.radius[i], p.radius[j]);
        let delta = ri + rj - image.min_image(p.position[j] - p.position[i]).norm();
        if delta <= 0.0 {
            continue;
        }
        let r_star = ri * rj / (ri + rj);
        let pp = table.get(p.material[i], p.material[j]);
        add(i, Some(j), pp, delta, r_star, 2.0 * r_star);
        add(j, Some(i), pp, delta, r_star, 2.0 * r_star);
    }
    for c in state.wall_contacts.iter().filter(|c| c.state.touching) {
        let (g, w) = (c.grain as usize, c.wall as usize);
        let delta = wall_overlap(g, w);
        if !(delta > 0.0) {
            continue;
        }
        let r_star = state.wall_radius.r_star(p.radius[g]);
        add(g, None, table.get(p.material[g], state.walls[w].material), delta, r_star, 2.0 * r_star);
    }
    // Bonds and membrane springs: the same weighted bound. A bond's mass-normalised stiffness
    // A_b acts on its two grains' degrees of freedom only, so xᵀ(Σ A_b)x ≤ Σ_i |x_i|² Σ_{b∋i}
    // λ_max(A_b): grain i's rows gain λ_max = ω_b² of each of its bonds ([`highest_mode`],
    // with a prescribed partner infinitely heavy), on translation and rotation alike. A
    // membrane spring adds k(1/m_a + 1/m_b) to both nodes' translation. A bond's dampers
    // (explicit, predicted velocity: alone stable for rate·Δt < 1, half a dashpot's 2/c) add
    // twice their fastest rate to c, so that the damped limit below reduces to 1/Σ rate
    // without springs (measured on a bonded chain: a min of the two limits instead let
    // ζ_b = 0.02 fail at 0.98 of it).
    let mut bonded = vec![0u32; n];
    if let Some(params) = state.bonds.params {
        let heavy = |free: bool, x: f64| if free { x } else { f64::INFINITY };
        for b in &state.bonds.bonds {
            let (i, j) = (b.i as usize, b.j as usize);
            let mass = (heavy(free_u(i), p.mass[i]), heavy(free_u(j), p.mass[j]));
            let inertia = (heavy(free_w(i), p.inertia[i]), heavy(free_w(j), p.inertia[j]));
            let w2 = highest_mode(&b.reference, &params.material, mass, inertia).powi(2);
            // The law's dampers come from the grains' own masses (a prescribed partner's
            // infinite one would make m* = ∞/∞); the rate they give is felt against the
            // partner as it moves: not at all when prescribed.
            let rate = if params.damping_ratio > 0.0 {
                let own = ((p.mass[i], p.mass[j]), (p.inertia[i], p.inertia[j]));
                damping_coefficients(&b.reference, &params.material, params.damping_ratio, own.0, own.1).fastest_rate(
                    b.reference.length,
                    mass,
                    inertia,
                )
            } else {
                0.0
            };
            for g in [i, j] {
                k_u[g] += w2;
                k_w[g] += w2;
                c_u[g] += 2.0 * rate;
                c_w[g] += 2.0 * rate;
                bonded[g] += 1;
            }
        }
    }
    for m in &state.membranes {
        for s in &m.springs {
            let (a, b) = (s.a as usize, s.b as usize);
            let inv = |k: usize| if free_u(k) { 1.0 / p.mass[k] } else { 0.0 };
            let w2 = m.stiffness * (inv(a) + inv(b));
            k_u[a] += w2;
            k_u[b] += w2;
            bonded[a] += 1;
            bonded[b] += 1;
        }
    }
    let mut best: Option<(f64, usize, &str)> = None;
    for i in 0..n {
        for (free, k, c, what) in [(free_u(i), k_u[i], c_u[i], "translation"), (free_w(i), k_w[i], c_w[i], "rotation")] {
            if free && k > 0.0 {
                let dt = damped_rate_limit(k, c);
                if best.is_none_or(|(b, _, _)| dt < b) {
                    best = Some((dt, i, what));
                }
            }
        }
    }
    best.map(|(dt, i, what)| {
        let springs = if bonded[i] > 0 { format!(", {} bonds or membrane springs", bonded[i]) } else { String::new() };
        StepLimit { dt, mode: format!("contact network at grain {i} ({what}, {} contacts{springs})", z[i]) }
    })
}

/// 2/(√(k + c²/4) + c/2): the limit of an oscillator of squared frequency `k` (1/s²) and
/// damping rate `c` (1/s), the damped limit (2/ω)(√(1+ζ²) − ζ) at ζ = c/(2ω).
fn damped_rate_limit(k: f64, c: f64) -> f64 {
    2.0 / ((k + 0.25 * c * c).sqrt() + 0.5 * c)
}

/// The stability limit from the network's fastest mode itself (`time_step: AutoModes`):
/// ω_max² by Lanczos on the tangent stiffness ([`super::modes::NetworkOperator`]) and the
/// fastest decay rate c of the explicit dampers by Lanczos on the damping operator, combined
/// as one oscillator: 2/(√(ω_max² + c²/4) + c/2) (the damped limit (2/ω)(√(1+ζ²) − ζ) at
/// ζ = c/(2ω)). Taking both extremes as one mode is on the safe side; it is sharper than
/// [`network_limit`]'s rows wherever many contacts share a grain (Gershgorin sums them all at
/// once, 1.8 × strict in a dense packing).
///
/// `wall_hit(grain, wall)`: a wall contact's overlap (m) and unit normal from the grain to the
/// wall. `None` when nothing touches, is bonded or is held by a spring.
pub fn modes_limit(
    state: &SimState,
    table: &PairTable,
    wall_hit: impl Fn(usize, usize) -> Option<(f64, nalgebra::Vector3<f64>)>,
) -> Option<StepLimit> {
    use super::modes::{LANCZOS_STEPS, NetworkOperator, Operator};
    let lambda = NetworkOperator::new(state, table, Operator::Stiffness, &wall_hit).largest_eigenvalue(LANCZOS_STEPS)?;
    let c = NetworkOperator::new(state, table, Operator::Damping, &wall_hit).largest_eigenvalue(LANCZOS_STEPS).unwrap_or(0.0);
    let dt = damped_rate_limit(lambda, c);
    let damping = if c > 0.0 { format!(", fastest damping rate {c:.3e} 1/s") } else { String::new() };
    Some(StepLimit { dt, mode: format!("fastest network mode (Lanczos: ω_max = {:.4e} rad/s{damping})", lambda.sqrt()) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dt1_reference_values() {
        // cases.toml DT-1: k = 1e8 N/m, m* = 5.86431e-3 kg: 2√(m*/k) = 1.53158e-5 s,
        // with ζ = 0.2: 1.25559e-5 s.
        let omega = (1e8f64 / 0.00586431).sqrt();
        assert!((damped_limit(omega, 0.0) / 1.53158e-5 - 1.0).abs() < 1e-5);
        assert!((damped_limit(omega, 0.2) / 1.25559e-5 - 1.0).abs() < 1e-5);
    }

    #[test]
    fn rayleigh_reference_values() {
        // CO-T1 glass: r = 0.01 m, ρ = 2800, E = 4.8e10, ν = 0.2 → 1.29284e-5 s.
        let g = 4.8e10 / (2.0 * 1.2);
        assert!((rayleigh_step(0.01, 2800.0, g, 0.2) / 1.29284e-5 - 1.0).abs() < 1e-5);
        // CO-T2 Al alloy: r = 0.1, ρ = 2699, E = 7e10, ν = 0.3 → 1.07473e-4 s.
        let g = 7e10 / 2.6;
        assert!((rayleigh_step(0.1, 2699.0, g, 0.3) / 1.07473e-4 - 1.0).abs() < 1e-5);
    }
}
