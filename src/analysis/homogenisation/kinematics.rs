//! REV deformation averages (HOMOGENISATION.md §4, thesis section 3.4.2, (2.136),
//! (3.66)–(3.71)), geometrically linear: displacements u = x(t) − x(t_ref) and total rotations
//! ϕ̄ = ϕ̄(t) − ϕ̄(t_ref) (accumulated rotation vectors) are measured from a reference state, and
//! the geometry (x_M, V_R, A_P n, V_P(i)R) is that of the REV's members in the reference
//! configuration, as the linear theory requires: the REV's current surface carried back to the
//! members' reference positions.

use nalgebra::{Matrix3, Vector3};

use super::rev::RevError;
use super::rev::{Rev, RevGeometry};
use super::tensor::{Tensor3, add_scaled3, axial, dyad_2_1, permutation_dot, scale3, sym, zero3};
use crate::dem::SimState;

/// The REV's deformation averages.
#[derive(Debug, Clone, PartialEq)]
pub struct RevKinematics {
    /// ⟨Grad u⟩ = (1/V_R) Σ_∂R A_P u ⊗ n (3.69).
    pub grad_u: Matrix3<f64>,
    /// ⟨ε⟩ = sym⟨Grad u⟩.
    pub strain: Matrix3<f64>,
    /// Continuum rotation ϕ = axl(skw⟨Grad u⟩), rad.
    pub rotation: Vector3<f64>,
    /// ⟨κ̄⟩ = ⟨Grad ϕ̄⟩ = (1/V_R) Σ_∂R A_P ϕ̄ ⊗ n (3.71), rad/m.
    pub curvature: Matrix3<f64>,
    /// ⟨(ϕ_m)_B⟩ = (1/V_R) Σ_R V_P(i)R (ϕ̄^(i) − ϕ) (3.70), rad.
    pub microrotation: Vector3<f64>,
    /// ⟨ϕ̄⟩ = (1/V_R) Σ_R V_P(i)R ϕ̄^(i) = ϕ + ⟨(ϕ_m)_B⟩ (the partial volumes sum to V_R), rad.
    pub mean_rotation: Vector3<f64>,
    /// ⟨(ε_m)_B⟩ = (1/V_R) Σ_R V_P(i)R ⟨ε_m^(i)⟩ (3.67).
    pub microstrain: Matrix3<f64>,
    /// ⟨Grad (ε_m)_B⟩_jkl = (1/V_R) Σ_∂R A_P ⟨ε_m^(i)⟩_jk n_l (3.68), 1/m; symmetric in j, k.
    pub microstrain_gradient: Tensor3,
    /// Micromorphic strain ⟨ε̄⟩ = ⟨Grad u⟩ − ⟨(ε_m)_B⟩ + E⟨ϕ̄⟩ (2.136); without bonds the
    /// micropolar strain. sym⟨ε̄⟩ = ⟨ε⟩ − ⟨(ε_m)_B⟩, skw⟨ε̄⟩ = E⟨(ϕ_m)_B⟩ (2.137).
    pub micromorphic_strain: Matrix3<f64>,
    /// ⟨ē⟩ = axl⟨ε̄⟩ = −⟨(ϕ_m)_B⟩, rad.
    pub micromorphic_axial: Vector3<f64>,
    /// Geometry quality of the reference configuration: see [`RevGeometry::patch_residual`].
    pub patch_residual: f64,
    pub translation_residual: f64,
}

/// ⟨ε_m^(i)⟩ of grain `g` (3.66) with particle volume `volume` (m³):
/// (1/V_P) Σ_b ½ [(A_b ū_b) ⊗ n_b + n_b ⊗ (A_b ū_b)] over its intact bonds `bonds` (indices into
/// `state.bonds.bonds`), with ū_b the mean stretching displacement of the cut relative to g's
/// centre, g's own rotation removed (so a rigidly moving grain pair gives none) and n_b the
/// current bond axis away from g (the reference axis differs by O(ε²) terms).
pub fn particle_microstrain(state: &SimState, g: usize, bonds: &[usize], volume: f64) -> Matrix3<f64> {
    let mut e = Matrix3::zeros();
    for &k in bonds {
        let cut = state.bonds.cut(&state.particles, k, g);
        e += sym(&(cut.stretch * cut.normal.transpose())) * cut.area;
    }
    e / volume
}

/// The deformation averages of `rev` (built in `state`, which gives the bonds' stretches) between
/// the reference positions and accumulated rotations (m, rad; indexed like the particles) and the
/// current ones of `state`. The REV's members are kept, and its surface is carried back to the
/// reference positions ([`RevGeometry::carried`]): the averages are over the material region
/// that forms the REV now (an error if that region has turned inside out).
pub fn rev_kinematics(
    state: &SimState,
    rev: &Rev,
    reference_position: &[Vector3<f64>],
    reference_rotation: &[Vector3<f64>],
) -> Result<RevKinematics, RevError> {
    let x0 = super::rev::unwrapped_around(&state.periodic, reference_position, rev.centre);
    let geometry = rev.geometry.carried(&x0, &state.particles.radius, rev.centre, rev.diameter, &rev.members)?;
    rev_kinematics_in(state, rev, &geometry, reference_position, reference_rotation)
}

/// [`rev_kinematics`] with the reference geometry given.
pub fn rev_kinematics_in(
    state: &SimState,
    rev: &Rev,
    geometry: &RevGeometry,
    reference_position: &[Vector3<f64>],
    reference_rotation: &[Vector3<f64>],
) -> Result<RevKinematics, RevError> {
    let p = &state.particles;
    if let Some(&i) = rev.members.iter().find(|&&i| i >= reference_rotation.len() || i >= reference_position.len()) {
        return Err(RevError::NoPosition { centre: rev.centre, grain: i });
    }
    let g = geometry;
    let v = g.volume;
    // Bonds of each member, in the REV's bond order.
    let bonded = !rev.bonds.is_empty();
    let microstrain_of = |k: usize, i: usize| -> Matrix3<f64> {
        if !bonded {
            return Matrix3::zeros();
        }
        let mine: Vec<usize> = rev
            .bonds
            .iter()
            .copied()
            .filter(|&b| {
                let b = &state.bonds.bonds[b];
                b.i as usize == i || b.j as usize == i
            })
            .collect();
        particle_microstrain(state, i, &mine, g.cell_volume[k])
    };
    let eps_m: Vec<Matrix3<f64>> = rev.members.iter().enumerate().map(|(k, &i)| microstrain_of(k, i)).collect();
    let mut grad_u = Matrix3::zeros();
    let mut curvature = Matrix3::zeros();
    let mut microstrain_gradient = zero3();
    // The boundary sums run over the reference hull's vertices with a = A_P n (rev.rs).
    for sp in &g.surface {
        let b = sp.grain;
        let a = &sp.vector_area;
        // Through the nearest image: a grain wrapped at a periodic face moved by u, not by L − u.
        let u = state.periodic.min_image(p.position[b] - reference_position[b]);
        let phi = p.rotation[b] - reference_rotation[b];
        grad_u += u * a.transpose();
        curvature += phi * a.transpose();
        if bonded {
            add_scaled3(&mut microstrain_gradient, &dyad_2_1(&eps_m[sp.member], a), 1.0);
        }
    }
    grad_u /= v;
    curvature /= v;
    let microstrain_gradient = scale3(&microstrain_gradient, 1.0 / v);
    let strain = sym(&grad_u);
    let rotation = axial(&grad_u);
    let mut mean_rotation = Vector3::zeros();
    let mut microstrain = Matrix3::zeros();
    for (k, &i) in rev.members.iter().enumerate() {
        mean_rotation += (p.rotation[i] - reference_rotation[i]) * g.partial_volume[k];
        microstrain += eps_m[k] * g.partial_volume[k];
    }
    mean_rotation /= v;
    microstrain /= v;
    // Σ V_P(i)R = V_R, so ⟨(ϕ_m)_B⟩ = ⟨ϕ̄⟩ − ϕ.
    let microrotation = mean_rotation - rotation;
    let micromorphic_strain = grad_u - microstrain + permutation_dot(&mean_rotation);
    Ok(RevKinematics {
        grad_u,
        strain,
        rotation,
        curvature,
        microrotation,
        mean_rotation,
        microstrain,
        microstrain_gradient,
        micromorphic_strain,
        micromorphic_axial: axial(&micromorphic_strain),
        patch_residual: g.patch_residual,
        translation_residual: g.translation_residual,
    })
}
