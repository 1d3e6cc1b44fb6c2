//! Which grains stayed with the specimen: one rule for the band analysis, the experiment's
//! measurements and the REV selection of the studies, computable from any saved state.

use nalgebra::Vector3;

use crate::dem::neighbor::CellGrid;
use crate::dem::periodic::Periodic;

/// Surface gap within which two grains are neighbours for [`stayed_with_specimen`], in units of
/// the grains' median diameter d50 (dimensionless).
pub const SPECIMEN_GAP_D50: f64 = 0.25;

/// Smallest share of the grains (dimensionless) that a cluster of neighbours must hold to be
/// (a piece of) the specimen in [`stayed_with_specimen`].
pub const SPECIMEN_MIN_SHARE: f64 = 0.1;

/// Which grains stayed with the specimen in one configuration — the single rule of the band
/// analysis ([`crate::analysis::specimen_band::analyse_specimen_band`]), [`crate::lab::experiment::Experiment::with_specimen`] and the
/// REV selection of the homogenisation studies ([`crate::analysis::study`]); it needs no reference state,
/// so it works on any saved state.
///
/// The grains are the particles with `grains[i]` (positions in m, radii in m; a missing flag, a
/// non-finite position or a radius that is not positive counts as no grain). Two grains are
/// neighbours when their surfaces are less than [`SPECIMEN_GAP_D50`] d50 apart (d50 the median
/// diameter of the grains by count, [`crate::prep::grading::median_diameter`]); the clusters are the
/// connected sets of neighbours. A grain stayed with the specimen if its cluster holds at least
/// [`SPECIMEN_MIN_SHARE`] of the grains, or is the largest (every cluster of the largest size).
///
/// Why this rule: fragments ejected at a brittle failure and grains that escaped through the
/// membrane leave as single grains or small bonded pieces, and lose contact with the body within
/// a few steps, whatever their displacement; the pieces of a specimen that separated (the two
/// halves of a tension test, the blocks on either side of a band) each keep ≥ 10 % of the grains
/// and both count. The gap of a quarter d50 keeps the rattlers of a dense packing (grains
/// without contacts in their cage) and the grains in momentarily open contacts. On the
/// uniaxial compression run (4 355 grains, `scenes/uniaxial_compression.ron`): at the start of
/// loading every grain is in one cluster (with no gap, 214 rattlers would be cut off); at the
/// end the body holds 3 640 grains and the largest ejected piece 288 (6.6 %); gaps of 0.1 and
/// 0.5 d50 change the body by 2 grains. A loose gas of separated grains (no body) keeps every
/// grain, since every cluster is of the largest size.
///
/// One flag per particle (false for the non-grains); cost: one cell-grid pair search.
pub fn stayed_with_specimen(positions: &[Vector3<f64>], radii: &[f64], grains: &[bool]) -> Vec<bool> {
    let n = positions.len().min(radii.len());
    let ids: Vec<usize> = (0..n)
        .filter(|&i| grains.get(i).copied().unwrap_or(false))
        .filter(|&i| positions[i].iter().all(|v| v.is_finite()) && radii[i].is_finite() && radii[i] > 0.0)
        .collect();
    let mut out = vec![false; positions.len()];
    if ids.is_empty() {
        return out;
    }
    let x: Vec<Vector3<f64>> = ids.iter().map(|&i| positions[i]).collect();
    let r: Vec<f64> = ids.iter().map(|&i| radii[i]).collect();
    let gap = SPECIMEN_GAP_D50 * crate::prep::grading::median_diameter(&r).expect("positive radii");
    let r_max = r.iter().copied().fold(0.0, f64::max);
    let mut grid = CellGrid::default();
    grid.rebuild(&x, 2.0 * r_max + gap, &Periodic::none());
    let roots = components(ids.len(), grid.candidate_pairs(&x, &r, gap, None).into_iter().map(|(i, j)| (i as usize, j as usize)));
    let mut size = vec![0usize; ids.len()];
    for &a in &roots {
        size[a] += 1;
    }
    let largest = size.iter().copied().max().unwrap_or(0);
    let least = SPECIMEN_MIN_SHARE * ids.len() as f64;
    for (k, &i) in ids.iter().enumerate() {
        let s = size[roots[k]];
        out[i] = s == largest || s as f64 >= least;
    }
    out
}

/// The connected components of the graph on `0..n` with edges `pairs`: for each node, the
/// smallest node of its component. Union–find with the smaller index as root, so the
/// partition, and the labels, do not depend on the order of the pairs.
pub fn components(n: usize, pairs: impl IntoIterator<Item = (usize, usize)>) -> Vec<usize> {
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut a: usize) -> usize {
        while parent[a] != a {
            parent[a] = parent[parent[a]];
            a = parent[a];
        }
        a
    }
    for (i, j) in pairs {
        let (a, b) = (root(&mut parent, i), root(&mut parent, j));
        if a != b {
            parent[a.max(b)] = a.min(b);
        }
    }
    (0..n).map(|k| root(&mut parent, k)).collect()
}
