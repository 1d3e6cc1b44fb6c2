//! Local deviatoric strain per grain: the displacement gradient that best fits the
//! displacements of a grain's neighbours between two states (the least-squares "best-fit"
//! strain of Cundall and Strack, as used to map shear bands in DEM, e.g. Bagi 1996), a band
//! indicator that needs neither rotations nor contacts.
//!
//! For grain i with neighbours j (included grains whose reference centres lie within the
//! radius R of i's), ΔX_j = X_j − X_i in the reference state and Δu_j = u_j − u_i the
//! relative displacement since then (m):
//!
//! F = (Σ_j Δu_j ⊗ ΔX_j)(Σ_j ΔX_j ⊗ ΔX_j)⁻¹,  ε = ½(F + Fᵀ),  e = ε − ⅓ tr ε I,
//!
//! and the grain's value is the equivalent shear strain γ = √(2 e : e) (dimensionless; simple
//! shear of amount γ gives γ). In plane strain the fit is made in the x–z plane (the depth y is
//! a few grains and held by walls: ε_yy = 0, ε_xy = ε_yz = 0). A grain with too few neighbours
//! to span the fit (fewer than 2 dimensions + 1, or a degenerate ΔX cloud) has no value.

use nalgebra::{Matrix2, Matrix3, Vector3};

use crate::dem::neighbor::CellGrid;
use crate::dem::periodic::Periodic;

/// Neighbourhood radius of [`deviatoric_strain`], in d50 (2.5: some 75 neighbour centres in a
/// sphere of that radius at a solid fraction of 0.6 with uniform d50 grains; a plane-strain
/// slab 4 d50 deep holds most of them).
pub const DEFAULT_RADIUS_D50: f64 = 2.5;

/// The equivalent shear strain γ = √(2 e : e) of every grain between `reference` and `current`
/// centres (m), fitted over the `include`d grains within `radius` (m) of each included grain;
/// `None` for grains not included or whose neighbours do not span the fit. In a periodic box
/// (`periodic`) every difference takes the minimum image, so a grain that crossed a face has
/// moved by its step, not by the box. Deterministic: the sums run over neighbours in
/// increasing index.
pub fn deviatoric_strain(
    reference: &[Vector3<f64>],
    current: &[Vector3<f64>],
    include: &[bool],
    radius: f64,
    plane_strain: bool,
    periodic: &Periodic,
) -> Vec<Option<f64>> {
    let n = reference.len();
    assert!(current.len() == n && include.len() == n, "deviatoric_strain: slices of different lengths");
    let image = periodic.image();
    let mut grid = CellGrid::default();
    grid.rebuild(reference, radius, periodic);
    let half = vec![0.5 * radius; n];
    let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (i, j) in grid.candidate_pairs(reference, &half, 0.0, None) {
        let (i, j) = (i as usize, j as usize);
        if include[i] && include[j] && image.min_image(reference[j] - reference[i]).norm() < radius {
            neighbours[i].push(j as u32);
            neighbours[j].push(i as u32);
        }
    }
    (0..n)
        .map(|i| {
            if !include[i] {
                return None;
            }
            let mut nb = neighbours[i].clone();
            nb.sort_unstable();
            let u_i = image.min_image(current[i] - reference[i]);
            let pairs = nb.iter().map(|&j| {
                let j = j as usize;
                (image.min_image(reference[j] - reference[i]), image.min_image(current[j] - reference[j]) - u_i)
            });
            let scale = radius * radius;
            if plane_strain { fit_2d(pairs, scale) } else { fit_3d(pairs, scale) }
        })
        .collect()
}

/// γ of the x–z fit, with ε_yy = 0.
fn fit_2d(pairs: impl Iterator<Item = (Vector3<f64>, Vector3<f64>)>, scale: f64) -> Option<f64> {
    let (mut a, mut b, mut count) = (Matrix2::zeros(), Matrix2::zeros(), 0);
    for (dx, du) in pairs {
        let (x, u) = (nalgebra::Vector2::new(dx.x, dx.z), nalgebra::Vector2::new(du.x, du.z));
        a += x * x.transpose();
        b += u * x.transpose();
        count += 1;
    }
    // A cloud that does not span the plane: det(A) small against (count · R²)².
    if count < 3 || a.determinant() <= 1e-6 * (count as f64 * scale).powi(2) {
        return None;
    }
    let f = b * a.try_inverse()?;
    let e = 0.5 * (f + f.transpose());
    let eps = Matrix3::new(e[(0, 0)], 0.0, e[(0, 1)], 0.0, 0.0, 0.0, e[(1, 0)], 0.0, e[(1, 1)]);
    Some(equivalent_shear(&eps))
}

/// γ of the 3-D fit.
fn fit_3d(pairs: impl Iterator<Item = (Vector3<f64>, Vector3<f64>)>, scale: f64) -> Option<f64> {
    let (mut a, mut b, mut count) = (Matrix3::zeros(), Matrix3::zeros(), 0);
    for (dx, du) in pairs {
        a += dx * dx.transpose();
        b += du * dx.transpose();
        count += 1;
    }
    if count < 4 || a.determinant() <= 1e-6 * (count as f64 * scale).powi(3) {
        return None;
    }
    let f = b * a.try_inverse()?;
    Some(equivalent_shear(&(0.5 * (f + f.transpose()))))
}

/// √(2 e : e) of the deviator e of a symmetric strain ε.
fn equivalent_shear(eps: &Matrix3<f64>) -> f64 {
    let e = eps - Matrix3::identity() * (eps.trace() / 3.0);
    (2.0 * e.component_mul(&e).sum()).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::rng::Rng;

    fn cloud(seed: u64, n: usize, depth: f64) -> Vec<Vector3<f64>> {
        let mut rng = Rng::new(seed);
        (0..n).map(|_| Vector3::new(rng.range(0.0, 10.0), rng.range(0.0, depth), rng.range(0.0, 20.0))).collect()
    }

    #[test]
    fn an_affine_field_is_fitted_exactly() {
        // Simple shear u_x = γ z of amount γ = 0.03 plus a rigid rotation and a dilation:
        // γ_eq = √(2 e:e) = γ for simple shear; the rotation adds nothing, the isotropic part
        // is not deviatoric. A least-squares fit of an affine field is exact (to rounding).
        let x = cloud(3, 4000, 4.0);
        let (g, w, dil) = (0.03, 0.2, 0.01);
        let rot = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), w);
        let f = Matrix3::new(1.0 + dil, 0.0, g, 0.0, 1.0 + dil, 0.0, 0.0, 0.0, 1.0 + dil);
        let moved: Vec<Vector3<f64>> = x.iter().map(|p| rot * (f * p) + Vector3::new(1.0, 2.0, 3.0)).collect();
        let include = vec![true; x.len()];
        // The rotation of 0.2 rad is not small: the fit is linear, so compare with the
        // symmetric part of the full gradient R F − I, computed the same way.
        let grad = rot.matrix() * f - Matrix3::identity();
        let expected = equivalent_shear(&(0.5 * (grad + grad.transpose())));
        for (plane, exp) in [
            (false, expected),
            (true, {
                let e2 = 0.5 * (grad + grad.transpose());
                equivalent_shear(&Matrix3::new(e2[(0, 0)], 0.0, e2[(0, 2)], 0.0, 0.0, 0.0, e2[(2, 0)], 0.0, e2[(2, 2)]))
            }),
        ] {
            let s = deviatoric_strain(&x, &moved, &include, 2.5, plane, &Periodic::none());
            let got: Vec<f64> = s.iter().flatten().copied().collect();
            assert!(got.len() > x.len() * 9 / 10, "{} of {} fitted", got.len(), x.len());
            for v in got {
                assert!((v - exp).abs() < 1e-9 * exp.max(1.0), "γ {v} vs {exp} (plane strain {plane})");
            }
        }
        // Small rotation: simple shear alone gives γ.
        let sheared: Vec<Vector3<f64>> = x.iter().map(|p| p + Vector3::new(g * p.z, 0.0, 0.0)).collect();
        let s = deviatoric_strain(&x, &sheared, &include, 2.5, false, &Periodic::none());
        assert!(s.iter().flatten().all(|v| (v - g).abs() < 1e-12), "simple shear of {g}");
    }

    #[test]
    fn a_slip_plane_marks_the_grains_beside_it() {
        // Block slip of 0.5 along the plane z = 10: grains within R of the plane see the
        // jump, the others move rigidly (γ = 0 exactly, to rounding).
        let x = cloud(5, 4000, 4.0);
        let moved: Vec<Vector3<f64>> = x.iter().map(|p| p + Vector3::new(if p.z > 10.0 { 0.5 } else { 0.0 }, 0.0, 0.0)).collect();
        let s = deviatoric_strain(&x, &moved, &vec![true; x.len()], 2.0, true, &Periodic::none());
        for (p, v) in x.iter().zip(&s) {
            let Some(v) = v else { continue };
            if (p.z - 10.0).abs() >= 2.0 {
                assert!(*v < 1e-12, "γ {v} at z {} (far from the slip)", p.z);
            } else if (p.z - 10.0).abs() < 0.5 {
                assert!(*v > 0.05, "γ {v} at z {} (on the slip)", p.z);
            }
        }
    }

    #[test]
    fn a_grain_that_crosses_a_periodic_face_moved_by_its_step() {
        // A periodic box 10 × 10 × 20 (cloud's extent), every grain shifted by (3, 0, 7) and
        // wrapped back in: a rigid translation, γ = 0 everywhere; without the minimum image the
        // grains that crossed a face would have moved by a box length and mark both faces.
        let x = cloud(13, 4000, 10.0);
        let periodic = Periodic { axes: [true; 3], lo: Vector3::zeros(), hi: Vector3::new(10.0, 10.0, 20.0) };
        let moved: Vec<Vector3<f64>> = x.iter().map(|p| periodic.wrap(p + Vector3::new(3.0, 0.0, 7.0))).collect();
        assert!(moved.iter().zip(&x).filter(|(m, p)| (*m - *p).norm() > 8.0).count() > 1000, "grains crossed faces");
        let s = deviatoric_strain(&x, &moved, &vec![true; x.len()], 2.5, false, &periodic);
        assert!(s.iter().all(|v| v.is_some_and(|v| v < 1e-12)), "largest γ {:?}", s.iter().flatten().cloned().fold(0.0, f64::max));
    }

    #[test]
    fn excluded_and_isolated_grains_have_no_value() {
        let mut x = cloud(7, 500, 4.0);
        x.push(Vector3::new(100.0, 0.0, 100.0));
        let mut include = vec![true; x.len()];
        include[0] = false;
        let s = deviatoric_strain(&x, &x, &include, 2.5, false, &Periodic::none());
        assert!(s[0].is_none() && s[x.len() - 1].is_none());
        assert!(s[1..x.len() - 1].iter().flatten().all(|&v| v == 0.0));
    }
}
