//! The pieces a bonded specimen has broken into: grains held together by intact bonds. The
//! thesis calls a bonded cylinder "fully separated" when more than half of the bonds along the
//! band have broken across its whole width (section 5.2, Fig 5.3 point 2); [`pieces`] tells
//! the same thing from the bonds themselves, without a band to read along: whether the
//! driven top and bottom layers are still joined, and along which surface the piece that
//! holds each end came away (a brittle cylinder shatters after its peak, and the surface need
//! not be the plane a band detector picks: README, "The bonded cylinder: damping, ends and the
//! break branch").

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};

use crate::analysis::membership::components;
use crate::dem::SimState;

/// How many of the largest pieces [`Pieces::largest`] lists.
pub const LISTED: usize = 5;

/// The pieces of a bonded state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pieces {
    /// Grains that had a bond at creation.
    pub bonded_grains: usize,
    /// Pieces of two or more grains joined by intact bonds.
    pub count: usize,
    /// Their sizes in grains, largest first, the first [`LISTED`].
    pub largest: Vec<usize>,
    /// Grains that had bonds and have none left.
    pub loose: usize,
    /// Whether one piece holds grains of both driven layers (prescribed motion, above and below
    /// their mid-height); `None` without two driven layers of bonded grains.
    pub ends_joined: Option<bool>,
    /// Where the piece with most of the top layer's grains and the one with most of the
    /// bottom layer's came away from the rest (`None` while the ends are joined).
    pub top: Option<PieceSurface>,
    pub bottom: Option<PieceSurface>,
}

/// The surface along which one piece came away: the broken bonds with exactly one grain in
/// the piece, at the midpoints where they broke, and the plane that fits them best.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PieceSurface {
    /// Grains in the piece.
    pub grains: usize,
    /// Broken bonds on its surface.
    pub bonds: usize,
    /// Angle of the best-fit plane to the horizontal (the plane normal to the loading axis z),
    /// degrees in [0, 90]: the least-squares plane through the break points, normal along the
    /// eigenvector of their covariance with the smallest eigenvalue.
    pub inclination_deg: f64,
    /// Root-mean-square distance of the break points from that plane, m: small against the
    /// piece's size for a plane, large for a cone or a rough surface.
    pub rms_m: f64,
    /// Centroid of the break points, m.
    pub centre_m: Vector3<f64>,
}

/// The pieces of `st`; `None` when it has never had bonds.
pub fn pieces(st: &SimState) -> Option<Pieces> {
    if st.bonds.is_empty() {
        return None;
    }
    let n = st.particles.len();
    let piece = components(n, st.bonds.bonds.iter().map(|b| (b.i as usize, b.j as usize)));
    let bonded: Vec<bool> = (0..n).map(|i| st.bonds.initial_per_grain.get(i).is_some_and(|&k| k > 0)).collect();
    let mut size = vec![0usize; n];
    for i in (0..n).filter(|&i| bonded[i]) {
        size[piece[i]] += 1;
    }
    let mut sizes: Vec<usize> = size.iter().copied().filter(|&s| s >= 2).collect();
    sizes.sort_unstable_by(|a, b| b.cmp(a));
    let loose = (0..n).filter(|&i| bonded[i] && size[piece[i]] == 1).count();

    let p = &st.particles;
    let driven: Vec<usize> = (0..n).filter(|&i| bonded[i] && !p.motion[i].is_free()).collect();
    let (mut top, mut bottom) = (None, None);
    let mut ends_joined = None;
    if let (Some(lo), Some(hi)) =
        (driven.iter().map(|&i| p.position[i].z).reduce(f64::min), driven.iter().map(|&i| p.position[i].z).reduce(f64::max))
    {
        let mid = 0.5 * (lo + hi);
        let holder = |upper: bool| most_common(driven.iter().filter(|&&i| (p.position[i].z > mid) == upper).map(|&i| piece[i]));
        if let (Some(t), Some(b)) = (holder(true), holder(false)) {
            ends_joined = Some(t == b);
            if t != b {
                top = surface(st, &piece, t, size[t]);
                bottom = surface(st, &piece, b, size[b]);
            }
        }
    }
    let count = sizes.len();
    sizes.truncate(LISTED);
    Some(Pieces { bonded_grains: bonded.iter().filter(|&&b| b).count(), count, largest: sizes, loose, ends_joined, top, bottom })
}

/// The value met most often (the smallest of equals, so the answer does not hang on order).
fn most_common(values: impl Iterator<Item = usize>) -> Option<usize> {
    let mut counts = std::collections::BTreeMap::new();
    for v in values {
        *counts.entry(v).or_insert(0usize) += 1;
    }
    counts.into_iter().max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0))).map(|(v, _)| v)
}

/// The surface of the piece `which` (of `grains` grains); `None` with fewer than 3 bonds on it.
fn surface(st: &SimState, piece: &[usize], which: usize, grains: usize) -> Option<PieceSurface> {
    let points: Vec<Vector3<f64>> =
        st.bonds.broken.iter().filter(|b| (piece[b.i as usize] == which) != (piece[b.j as usize] == which)).map(|b| b.position).collect();
    let (inclination_deg, rms_m, centre_m) = best_plane(&points)?;
    Some(PieceSurface { grains, bonds: points.len(), inclination_deg, rms_m, centre_m })
}

/// The least-squares plane through `points` (at least 3): its angle to the horizontal
/// (degrees), the points' rms distance from it (m) and their centroid (m).
fn best_plane(points: &[Vector3<f64>]) -> Option<(f64, f64, Vector3<f64>)> {
    if points.len() < 3 {
        return None;
    }
    let centre = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let cov = points.iter().map(|q| (q - centre) * (q - centre).transpose()).sum::<Matrix3<f64>>() / points.len() as f64;
    let eig = SymmetricEigen::new(cov);
    let k = eig.eigenvalues.imin();
    let normal = eig.eigenvectors.column(k);
    let inclination = normal.z.abs().min(1.0).acos().to_degrees();
    Some((inclination, eig.eigenvalues[k].max(0.0).sqrt(), centre))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::bonds::{BondParams, BrokenBond};
    use crate::dem::laws::bond::{BondMaterial, BreakMode};
    use crate::dem::{Material, Motion};

    /// Spacing of the lattice, m (grains of radius h/2 touching).
    const H: f64 = 2e-4;
    /// Grains across (x and y) and up (z).
    const NX: usize = 9;
    const NZ: usize = 18;

    /// A column of grains on a simple-cubic lattice of spacing H, bonded to its six
    /// neighbours, its top and bottom layers driven; with `cut`, every bond that crosses the
    /// plane z = z₀ + tan(θ) (x − x_c) through the column's centre is broken.
    fn column(theta_deg: f64, cut: bool) -> SimState {
        let mut st = SimState::new(vec![Material::elastic("m", 2500.0, 1e8, 0.3)], 1e-8, 1e-5, 1);
        for z in 0..NZ {
            for y in 0..NX {
                for x in 0..NX {
                    let i = st.particles.push(Vector3::new(x as f64, y as f64, z as f64) * H, 0.5 * H, 2500.0, 0);
                    if z == 0 || z == NZ - 1 {
                        st.particles.motion[i] = Motion { velocity: Some(Vector3::zeros()), ..Default::default() };
                    }
                }
            }
        }
        let params = BondParams { material: BondMaterial::table_5_1(), damping_ratio: 0.0 };
        st.bonds.create_within_gap(&st.particles, params, 0.01 * H, 0.0, |_, _| true);
        if cut {
            let (t, z0, xc) = (theta_deg.to_radians().tan(), 0.5 * (NZ - 1) as f64 * H, 0.5 * (NX - 1) as f64 * H);
            let x = st.particles.position.clone();
            let above = |i: u32| x[i as usize].z > z0 + t * (x[i as usize].x - xc);
            let (kept, cut): (Vec<_>, Vec<_>) = st.bonds.bonds.drain(..).partition(|b| above(b.i) == above(b.j));
            st.bonds.bonds = kept;
            for b in cut {
                st.bonds.broken_per_grain[b.i as usize] += 1;
                st.bonds.broken_per_grain[b.j as usize] += 1;
                let position = 0.5 * (x[b.i as usize] + x[b.j as usize]);
                st.bonds.broken.push(BrokenBond {
                    i: b.i,
                    j: b.j,
                    created: 0.0,
                    broken: 1e-3,
                    step: 1,
                    mode: BreakMode::Tension,
                    position,
                });
            }
        }
        st
    }

    #[test]
    fn a_column_cut_along_an_inclined_plane_falls_into_two_pieces_whose_surfaces_lie_at_its_angle() {
        for theta in [0.0, 30.0, 45.0] {
            let st = column(theta, true);
            let p = pieces(&st).unwrap();
            assert_eq!(p.count, 2, "θ = {theta}: {p:?}");
            assert_eq!(p.ends_joined, Some(false), "θ = {theta}");
            assert_eq!(p.largest.iter().sum::<usize>(), p.bonded_grains, "θ = {theta}");
            assert_eq!(p.loose, 0);
            // The break points are bond midpoints within half a spacing of the cut, on a
            // lattice that steps by one spacing H: the fitted plane is resolved to about
            // atan(H / L) over the column's width L = (NX − 1) H, 7.1°.
            let tol = (1.0 / (NX - 1) as f64).atan().to_degrees();
            for s in [p.top.as_ref().unwrap(), p.bottom.as_ref().unwrap()] {
                assert!((s.inclination_deg - theta).abs() < tol, "θ = {theta}: surface at {:.2}° ({s:?})", s.inclination_deg);
                assert_eq!(s.bonds, st.bonds.broken.len(), "θ = {theta}: every cut bond bounds both pieces");
            }
        }
    }

    #[test]
    fn an_intact_column_is_one_piece_with_its_ends_joined() {
        let p = pieces(&column(0.0, false)).unwrap();
        assert_eq!((p.count, p.loose, p.ends_joined), (1, 0, Some(true)));
        assert_eq!(p.largest, vec![NX * NX * NZ]);
        assert!(p.top.is_none() && p.bottom.is_none());
    }
}
