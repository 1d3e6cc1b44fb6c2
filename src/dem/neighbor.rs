//! Verlet neighbour lists: a cell grid finds every grain pair closer than r_i + r_j + skin.
//!
//! Correctness for polydisperse packings (radii 0.08–0.4 mm, size ratio 5): the cell edge
//! is h = 2 r_max + skin, the largest possible cut-off, so every candidate pair lies in the
//! 27 cells around a grain whatever the two radii. The list stays valid while no pair can have
//! closed its gap by more than the skin: the caller rebuilds when
//! 2 · max_i(|x_i − x_i⁰| + max(r_i − r_i⁰, 0)) > skin (radius growth counts, for inflation).
//!
//! Periodic axes ([`Periodic`]): the grid spans the box there, with at least three cells,
//! the neighbour cells wrap around, and distances are minimum-image ones; the positions must
//! have been wrapped into the box.
//!
//! The output is sorted by (i, j) and independent of the thread count.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::periodic::{Image, Periodic};

/// Particles handled per task in the parallel pair search.
const SEARCH_CHUNK: usize = 512;

/// A uniform cell grid over the bounding box of the particles: scratch workspace.
#[derive(Debug, Default, Clone)]
pub struct CellGrid {
    origin: Vector3<f64>,
    /// Cells per metre on each axis.
    inv_h: Vector3<f64>,
    dims: [usize; 3],
    /// Which axes wrap around.
    periodic: [bool; 3],
    image: Option<Image>,
    /// `cell_start[c]..cell_start[c+1]` indexes `items` for cell c.
    cell_start: Vec<u32>,
    /// Particle indices, grouped by cell, ascending inside a cell.
    items: Vec<u32>,
    /// Cell of each particle.
    cell_of: Vec<u32>,
}

impl CellGrid {
    /// Bins `positions` into cells of edge at least `h` (m). The edge grows if the bounding
    /// box would need more than ~4 cells per particle (a grain that flew far away must not
    /// blow up the grid's memory). On the periodic axes of `box_` the grid spans the box
    /// (at least three cells; [`Periodic::check`] guarantees L ≥ 3h) and the positions must lie in it.
    pub fn rebuild(&mut self, positions: &[Vector3<f64>], h: f64, box_: &Periodic) {
        let n = positions.len();
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        // The box of the finite positions: an infinite one made the cell count infinite and
        // the edge search below loop for ever (inf/inf is NaN). A non-finite position lands in
        // a clamped edge cell and is no one's neighbour (its distances are not finite).
        for x in positions.iter().filter(|x| x.iter().all(|c| c.is_finite())) {
            lo = lo.inf(x);
            hi = hi.sup(x);
        }
        if lo.x > hi.x {
            lo = Vector3::zeros();
            hi = Vector3::zeros();
        }
        for a in (0..3).filter(|&a| box_.axes[a]) {
            lo[a] = box_.lo[a];
            hi[a] = box_.hi[a];
        }
        let extent = hi - lo;
        let cells_on = |a: usize, h: f64| if box_.axes[a] { ((extent[a] / h).floor()).max(3.0) } else { (extent[a] / h).floor() + 1.0 };
        let max_cells = (4 * n).max(64) as f64;
        let mut h = h;
        loop {
            let cells: f64 = (0..3).map(|a| cells_on(a, h)).product();
            if cells <= max_cells {
                break;
            }
            h *= (cells / max_cells).cbrt().max(1.01);
        }
        self.origin = lo;
        self.periodic = box_.axes;
        self.image = box_.any().then(|| box_.image());
        for a in 0..3 {
            let cells = cells_on(a, h);
            self.dims[a] = cells as usize;
            self.inv_h[a] = if box_.axes[a] { cells / extent[a] } else { 1.0 / h };
        }
        let total = self.dims.iter().product::<usize>();
        self.cell_start.clear();
        self.cell_start.resize(total + 1, 0);
        self.cell_of.clear();
        for x in positions {
            let c = self.cell_index(self.coords(x));
            self.cell_of.push(c as u32);
            self.cell_start[c + 1] += 1;
        }
        for c in 0..total {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        self.items.clear();
        self.items.resize(n, 0);
        let mut fill = self.cell_start.clone();
        for (i, &c) in self.cell_of.iter().enumerate() {
            self.items[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
    }

    fn coords(&self, x: &Vector3<f64>) -> [usize; 3] {
        let mut c = [0; 3];
        for a in 0..3 {
            c[a] = (((x[a] - self.origin[a]) * self.inv_h[a]) as usize).min(self.dims[a] - 1);
        }
        c
    }

    fn cell_index(&self, c: [usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    /// Appends to `out` every j > i with |x_j − x_i| < r_i + r_j + skin, ascending in j.
    fn pairs_of(&self, i: usize, positions: &[Vector3<f64>], radii: &[f64], skin: f64, out: &mut Vec<(u32, u32)>) {
        let start = out.len();
        let xi = positions[i];
        let c = self.coords(&xi);
        // The neighbour cells on one axis: clipped at the grid's edge, or wrapped around on a
        // periodic axis (three distinct cells, since it has at least three).
        let range = |a: usize| -> ([usize; 3], usize) {
            let d = self.dims[a];
            if self.periodic[a] {
                ([(c[a] + d - 1) % d, c[a], (c[a] + 1) % d], 3)
            } else {
                let first = c[a].saturating_sub(1);
                let last = (c[a] + 1).min(d - 1);
                ([first, first + 1, first + 2], last - first + 1)
            }
        };
        let (zs, nz) = range(2);
        let (ys, ny) = range(1);
        let (xs, nx) = range(0);
        for &cz in &zs[..nz] {
            for &cy in &ys[..ny] {
                for &cx in &xs[..nx] {
                    let cell = self.cell_index([cx, cy, cz]);
                    let items = &self.items[self.cell_start[cell] as usize..self.cell_start[cell + 1] as usize];
                    for &j in items {
                        let j = j as usize;
                        if j <= i {
                            continue;
                        }
                        let cut = radii[i] + radii[j] + skin;
                        let d = positions[j] - xi;
                        let d = match &self.image {
                            None => d,
                            Some(image) => image.min_image(d),
                        };
                        if d.norm_squared() < cut * cut {
                            out.push((i as u32, j as u32));
                        }
                    }
                }
            }
        }
        out[start..].sort_unstable_by_key(|p| p.1);
    }

    /// All candidate pairs, sorted by (i, j). `pool` parallelises the search; the result does
    /// not depend on it.
    pub fn candidate_pairs(
        &self,
        positions: &[Vector3<f64>],
        radii: &[f64],
        skin: f64,
        pool: Option<&rayon::ThreadPool>,
    ) -> Vec<(u32, u32)> {
        let n = positions.len();
        match pool {
            None => {
                let mut out = Vec::with_capacity(8 * n);
                for i in 0..n {
                    self.pairs_of(i, positions, radii, skin, &mut out);
                }
                out
            }
            Some(pool) => pool.install(|| {
                // PERF: per-chunk vectors are allocated at every rebuild (every few dozen steps).
                let chunks: Vec<Vec<(u32, u32)>> = (0..n.div_ceil(SEARCH_CHUNK))
                    .into_par_iter()
                    .map(|c| {
                        let mut out = Vec::with_capacity(8 * SEARCH_CHUNK);
                        for i in c * SEARCH_CHUNK..((c + 1) * SEARCH_CHUNK).min(n) {
                            self.pairs_of(i, positions, radii, skin, &mut out);
                        }
                        out
                    })
                    .collect();
                chunks.concat()
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::rng::Rng;

    #[test]
    fn a_non_finite_position_neither_hangs_the_grid_nor_finds_neighbours() {
        // issue #16: one grain at x = ∞ made `rebuild` loop for ever. Now the finite grains get
        // exactly their brute-force pairs and the non-finite ones none.
        let mut rng = Rng::new(9);
        let mut x: Vec<Vector3<f64>> = (0..300).map(|_| Vector3::new(rng.uniform(), rng.uniform(), rng.uniform())).collect();
        let r = vec![0.04; 302];
        let reference = brute(&x, &r[..300], 0.01);
        x.push(Vector3::new(f64::INFINITY, 0.5, 0.5));
        x.push(Vector3::new(f64::NAN, 0.5, 0.5));
        let mut grid = CellGrid::default();
        grid.rebuild(&x, 0.09, &Periodic::none());
        assert_eq!(grid.candidate_pairs(&x, &r, 0.01, None), reference);
        let mut only_bad = CellGrid::default();
        only_bad.rebuild(&x[300..], 0.09, &Periodic::none());
        assert!(only_bad.candidate_pairs(&x[300..], &r[..2], 0.01, None).is_empty());
    }

    /// Brute force reference: every pair within the cut-off.
    fn brute(positions: &[Vector3<f64>], radii: &[f64], skin: f64) -> Vec<(u32, u32)> {
        let mut out = vec![];
        for i in 0..positions.len() {
            for j in i + 1..positions.len() {
                let cut = radii[i] + radii[j] + skin;
                if (positions[j] - positions[i]).norm_squared() < cut * cut {
                    out.push((i as u32, j as u32));
                }
            }
        }
        out
    }

    #[test]
    fn polydisperse_size_ratio_5_matches_brute_force() {
        // Hostun-like radii 0.08–0.4 mm in a 4 mm box: big–small pairs are the ones a cell
        // edge sized on the mean radius would miss.
        let mut rng = Rng::new(7);
        let n = 600;
        let radii: Vec<f64> = (0..n).map(|_| 0.08e-3 + 0.32e-3 * rng.uniform()).collect();
        let positions: Vec<_> = (0..n).map(|_| Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()) * 4e-3).collect();
        let skin = 0.02e-3;
        let mut grid = CellGrid::default();
        grid.rebuild(&positions, 2.0 * 0.4e-3 + skin, &Periodic::none());
        let expected = brute(&positions, &radii, skin);
        assert!(expected.len() > 500, "test packing too sparse: {}", expected.len());
        assert_eq!(grid.candidate_pairs(&positions, &radii, skin, None), expected);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        assert_eq!(grid.candidate_pairs(&positions, &radii, skin, Some(&pool)), expected);
    }

    #[test]
    fn periodic_axes_find_every_minimum_image_pair_once() {
        // Periodic on x and z, open on y, polydisperse, with a box of exactly three cells on z
        // (the smallest allowed: the wrapped neighbours c−1 and c+1 are still distinct cells).
        let mut rng = Rng::new(11);
        let (r_lo, r_hi, skin) = (0.05, 0.1, 0.01);
        let h = 2.0 * r_hi + skin;
        let b = Periodic { axes: [true, false, true], lo: Vector3::new(-1.0, 0.0, 0.0), hi: Vector3::new(1.0, 0.0, 3.0 * h) };
        let n = 500;
        let radii: Vec<f64> = (0..n).map(|_| r_lo + (r_hi - r_lo) * rng.uniform()).collect();
        let positions: Vec<_> =
            (0..n).map(|_| Vector3::new(-1.0 + 2.0 * rng.uniform(), 1.5 * rng.uniform(), 3.0 * h * rng.uniform())).collect();
        let mut expected = vec![];
        for i in 0..n {
            for j in i + 1..n {
                let cut = radii[i] + radii[j] + skin;
                if b.min_image(positions[j] - positions[i]).norm_squared() < cut * cut {
                    expected.push((i as u32, j as u32));
                }
            }
        }
        let across = expected.iter().filter(|&&(i, j)| (positions[j as usize] - positions[i as usize]).norm() > 0.5).count();
        assert!(across > 50, "too few pairs across the faces to test: {across}");
        let mut grid = CellGrid::default();
        grid.rebuild(&positions, h, &b);
        assert_eq!(grid.dims[2], 3);
        assert_eq!(grid.candidate_pairs(&positions, &radii, skin, None), expected);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        assert_eq!(grid.candidate_pairs(&positions, &radii, skin, Some(&pool)), expected);
    }

    #[test]
    fn far_away_grain_does_not_explode_the_grid() {
        let positions = vec![Vector3::zeros(), Vector3::new(1e3, 1e3, 1e3), Vector3::new(1e-4, 0.0, 0.0)];
        let radii = vec![1e-4; 3];
        let mut grid = CellGrid::default();
        grid.rebuild(&positions, 3e-4, &Periodic::none());
        assert!(grid.cell_start.len() <= 100);
        assert_eq!(grid.candidate_pairs(&positions, &radii, 1e-5, None), vec![(0, 2)]);
    }
}
