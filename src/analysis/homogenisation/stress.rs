//! REV stress averages (HOMOGENISATION.md §3, thesis table 3.3 and (3.52)).
//!
//! All averages are taken in the configuration the REV was built in (its
//! [`super::RevGeometry`]: x_M, V_R, A_P n), with the loads the state carries. The external
//! loads f_ex, m̄_ex, M̄d_M live on the boundary grains ∂R of the contact network, the micro forces
//! f_M on the hull's vertices (which carry the surface shares); sums run in ascending grain order.

use nalgebra::{Matrix3, Vector3};

use super::loads::{GrainLoads, LoadContext};
use super::rev::Rev;
use super::tensor::{Tensor3, add_scaled3, dyad_2_1, dyad3, scale3, zero3};

/// The REV's stress averages; force ⊗ position index order (row = force component).
#[derive(Debug, Clone, PartialEq)]
pub struct RevStress {
    /// Cauchy stress ⟨T⟩ = (1/V_R) Σ_∂R f_ex ⊗ x_M, Pa (tension positive).
    pub cauchy: Matrix3<f64>,
    /// Stress moment ⟨M⟩ = (1/V_R) Σ_∂R x_M × (f_ex ⊗ x_M) = (1/V_R) Σ (x_M × f_ex) ⊗ x_M (3.40),
    /// N/m: a second-order tensor (the cross product acts on the first slot).
    pub stress_moment: Matrix3<f64>,
    /// Couple stress ⟨M̄⟩ = (1/V_R) Σ_∂R m̄_ex ⊗ x_M (3.41), N/m.
    pub couple: Matrix3<f64>,
    /// Particle stress average ⟨T_M⟩ = (1/V_R) Σ_∂R f_M ⊗ x_M, f_M = A_P T_M^(i) n (the sum over
    /// the hull's vertices, which carry the surface shares), Pa.
    pub particle_stress: Matrix3<f64>,
    /// Micromorphic stress difference ⟨T_M − T⟩ = (1/V_R) Σ_∂R (f_M − f_ex) ⊗ x_M, Pa.
    pub stress_difference: Matrix3<f64>,
    /// Micromorphic dyadic stress moment ⟨M̃⟩_jkl = (1/V_R) Σ_∂R x_M,j (f_M − f_ex)_k x_M,l, N/m.
    pub dyadic_difference: Tensor3,
    /// Third-order dyadic stress moment ⟨M̄d_M⟩_jkl = (1/V_R) Σ_∂R (M̄d_M^(i))ᵀ_jk x_M,l (3.52),
    /// N/m (force index j, branch index k, position index l).
    pub dyadic_moment: Tensor3,
    /// Cross-check of ⟨T_M⟩: the volume average (1/V_R) Σ_R V_P(i)R T_M^(i), Pa. Equal to
    /// `particle_stress` for a uniform particle stress (both rules are exact for it).
    pub particle_stress_volume: Matrix3<f64>,
    /// Love–Weber stress (1/V_R) Σ_{contacts and bonds inside R} f_ij ⊗ (x_j − x_i), Pa: equals
    /// ⟨T⟩ when every member is in force equilibrium (more precisely, ⟨T⟩ − Love–Weber =
    /// (1/V_R) Σ_R F_i ⊗ x_M with F_i the members' net interaction forces).
    pub love_weber: Matrix3<f64>,
    /// Σ_∂R f_ex, N: zero for an REV in static equilibrium.
    pub resultant: Vector3<f64>,
}

/// The particle quantities of every member, in member order, with T_M^(i) (member order, Pa)
/// and f_M of every hull vertex (the order of `RevGeometry::surface`, N).
#[derive(Debug, Clone, PartialEq)]
pub struct ParticleStresses {
    pub loads: Vec<GrainLoads>,
    /// T_M^(i) = (1/V_P(i)) Σ ∫ t ⊗ x da (3.63), Pa, member order.
    pub particle_stress: Vec<Matrix3<f64>>,
    /// f_M^(i) = A_P(i) T_M^(i) n^(i) (3.64), N, in the order of `RevGeometry::surface`.
    ///
    /// Reading: the extracted (3.64) says f_M = T_M n, a traction (N/m²) that cannot be
    /// subtracted from the force f_ex. Weighted with the boundary share A_P it is the force the
    /// particle stresses transmit through i's part of ∂R, consistent with the divergence theorem
    /// ∫_R T_M dv = ∫_∂R (T_M n) ⊗ x da; the cross-check is [`RevStress::particle_stress_volume`].
    pub micro_force: Vec<Vector3<f64>>,
}

/// T_M^(i), f_M^(i) and the loads of every member of `rev`.
pub fn particle_stresses(ctx: &LoadContext, rev: &Rev) -> ParticleStresses {
    let g = &rev.geometry;
    let loads: Vec<GrainLoads> = rev.members.iter().map(|&i| GrainLoads::new(rev, &ctx.interactions(i))).collect();
    let particle_stress: Vec<Matrix3<f64>> = loads.iter().zip(&g.cell_volume).map(|(l, v)| l.dyadic / *v).collect();
    let micro_force = g.surface.iter().map(|sp| particle_stress[sp.member] * sp.vector_area).collect();
    ParticleStresses { loads, particle_stress, micro_force }
}

/// Every stress average of `rev` with the loads of `ctx.state`.
pub fn rev_stress(ctx: &LoadContext, rev: &Rev) -> RevStress {
    let ps = particle_stresses(ctx, rev);
    rev_stress_from(ctx, rev, &ps)
}

/// [`rev_stress`] from precomputed particle quantities.
pub fn rev_stress_from(ctx: &LoadContext, rev: &Rev, ps: &ParticleStresses) -> RevStress {
    let g = &rev.geometry;
    let mut cauchy = Matrix3::zeros();
    let mut stress_moment = Matrix3::zeros();
    let mut couple = Matrix3::zeros();
    let mut particle_stress = Matrix3::zeros();
    let mut dyadic_difference = zero3();
    let mut dyadic_moment = zero3();
    let mut resultant = Vector3::zeros();
    // ∂R of the contact network carries f_ex; the hull's vertices carry f_M. The differences
    // (f_M − f_ex) ⊗ x are summed as the two parts.
    for &grain in &rev.boundary {
        let k = rev.member_slot(grain).expect("boundary grains are members");
        let l = &ps.loads[k];
        let x = g.relative[k];
        let f = l.external_force;
        cauchy += f * x.transpose();
        stress_moment += x.cross(&f) * x.transpose();
        couple += l.external_couple * x.transpose();
        add_scaled3(&mut dyadic_difference, &dyad3(&x, &f, &x), -1.0);
        add_scaled3(&mut dyadic_moment, &dyad_2_1(&l.external_dyadic, &x), 1.0);
        resultant += f;
    }
    for (sp, f_m) in g.surface.iter().zip(&ps.micro_force) {
        let x = g.relative[sp.member];
        particle_stress += f_m * x.transpose();
        add_scaled3(&mut dyadic_difference, &dyad3(&x, f_m, &x), 1.0);
    }
    let mut particle_stress_volume = Matrix3::zeros();
    for (t, v) in ps.particle_stress.iter().zip(&g.partial_volume) {
        particle_stress_volume += t * *v;
    }
    // Love–Weber: every internal contact and bond once, force on the lower index i.
    let st = ctx.state;
    let x = &st.particles.position;
    let mut love_weber = Matrix3::zeros();
    for c in rev.contacts.iter().map(|&k| &st.pairs[k]) {
        let (i, j) = (c.i as usize, c.j as usize);
        if rev.contains(i) && rev.contains(j) {
            let d = st.periodic.min_image(x[j] - x[i]);
            let n = d / d.norm();
            let f_on_i = c.state.tangential_force - n * c.state.normal_force;
            love_weber += f_on_i * d.transpose();
        }
    }
    for b in rev.bonds.iter().map(|&k| &st.bonds.bonds[k]) {
        let (i, j) = (b.i as usize, b.j as usize);
        if rev.contains(i) && rev.contains(j) {
            love_weber += b.force_i * st.periodic.min_image(x[j] - x[i]).transpose();
        }
    }
    let v = g.volume;
    RevStress {
        cauchy: cauchy / v,
        stress_moment: stress_moment / v,
        couple: couple / v,
        particle_stress: particle_stress / v,
        stress_difference: (particle_stress - cauchy) / v,
        dyadic_difference: scale3(&dyadic_difference, 1.0 / v),
        dyadic_moment: scale3(&dyadic_moment, 1.0 / v),
        particle_stress_volume: particle_stress_volume / v,
        love_weber: love_weber / v,
        resultant,
    }
}
