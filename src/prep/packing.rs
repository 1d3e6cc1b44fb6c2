//! Generated packings: a face-centred-cubic lattice filling a box at a target solid
//! fraction, with random radii and velocities. Dense specimens by radius inflation come with
//! the specimen issue; this is the quick dense start used by the benchmark.

use nalgebra::Vector3;

use crate::dem::SimState;
use crate::dem::periodic::Periodic;
use crate::dem::walls::{Wall, WallShape};

/// A lattice packing in SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct LatticePacking {
    /// Box corners, m.
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
    /// Mean radius r₀, m.
    pub radius: f64,
    /// Radii uniform in r₀(1 ± spread).
    pub radius_spread: f64,
    /// Target solid fraction φ of the box.
    pub solid_fraction: f64,
    /// Each velocity component uniform in ±this, m/s.
    pub velocity_spread: f64,
}

impl LatticePacking {
    /// FCC cube edge a for the target fraction: 4 spheres per a³ with ⟨r³⟩ = r₀³(1 + s²) for
    /// radii uniform in r₀(1 ± s), so φ = 16π⟨r³⟩/(3a³).
    pub fn lattice_constant(&self) -> f64 {
        let r3 = self.radius.powi(3) * (1.0 + self.radius_spread * self.radius_spread);
        (16.0 * std::f64::consts::PI * r3 / (3.0 * self.solid_fraction)).cbrt()
    }
}

/// Appends the packing's grains (material `material`) to `state`, drawing radii and
/// velocities from the state's generator; returns how many were added. Sites whose sphere
/// would cross the box are left empty, so walls on the box faces start free of overlap.
/// Neighbouring spheres overlap where r_i + r_j exceeds the site distance a/√2 (at φ = 0.6 and
/// ±10 % radii: up to 5 % of r₀), which the first steps relax.
pub fn fill_lattice(state: &mut SimState, spec: &LatticePacking, material: u16) -> usize {
    let a = spec.lattice_constant();
    let density = state.materials[material as usize].density;
    let basis = [Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.5, 0.5, 0.0), Vector3::new(0.5, 0.0, 0.5), Vector3::new(0.0, 0.5, 0.5)];
    let r_max = spec.radius * (1.0 + spec.radius_spread);
    let cells = (spec.max - spec.min).map(|e| (e / a).ceil() as usize + 1);
    let before = state.particles.len();
    // z outermost, then y, then x: grains that are neighbours in space are near in memory.
    for k in 0..cells.z {
        for j in 0..cells.y {
            for i in 0..cells.x {
                for b in &basis {
                    let x = spec.min + (Vector3::new(i as f64, j as f64, k as f64) + b) * a + Vector3::repeat(r_max);
                    if (0..3).any(|d| x[d] + r_max > spec.max[d]) {
                        continue;
                    }
                    let r = spec.radius * (1.0 + spec.radius_spread * (2.0 * state.rng.uniform() - 1.0));
                    let id = state.particles.push(x, r, density, material);
                    let s = spec.velocity_spread;
                    let rng = &mut state.rng;
                    state.particles.velocity[id] = Vector3::new(rng.range(-s, s), rng.range(-s, s), rng.range(-s, s));
                }
            }
        }
    }
    state.particles.len() - before
}

/// A random dense packing by collective rearrangement: `n` spheres of radii uniform in
/// r₀(1 ± spread) are dropped at random into the cube [0, side]³ sized for solid fraction φ,
/// then every overlapping pair is pushed apart by its overlap (half to each, Gauss–Seidel
/// sweeps through the cell grid's pair list) until no overlap found in a sweep exceeds
/// `tolerance` × r₀ or `max_sweeps` is reached. Below random close packing (φ ≈ 0.64) this converges to a disordered packing
/// whose near-contacts keep small overlaps: a pre-stressed contact network. Returns
/// (centres, radii, side, largest remaining overlap / r₀, sweeps); the box's own solid
/// fraction is Σ V_i / side³.
pub fn random_dense_packing(
    n: usize,
    r0: f64,
    spread: f64,
    solid_fraction: f64,
    tolerance: f64,
    max_sweeps: usize,
    rng: &mut crate::dem::rng::Rng,
) -> (Vec<Vector3<f64>>, Vec<f64>, f64, f64, usize) {
    use crate::dem::neighbor::CellGrid;
    let radii: Vec<f64> = (0..n).map(|_| r0 * (1.0 + spread * (2.0 * rng.uniform() - 1.0))).collect();
    let volume: f64 = radii.iter().map(|r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3)).sum::<f64>() / solid_fraction;
    // Walls deplete the layer next to them (centres stay one radius away), so the bulk would
    // have to be denser than φ, past jamming for small boxes: 0.15 r₀ is added on each face.
    // The box's own fraction is then a little below φ (0.59 at 10 000 grains, 0.57 at 1 000).
    let side = volume.cbrt() + 0.3 * r0;
    let mut x: Vec<Vector3<f64>> =
        radii.iter().map(|&r| Vector3::new(rng.range(r, side - r), rng.range(r, side - r), rng.range(r, side - r))).collect();
    let r_max = radii.iter().cloned().fold(0.0, f64::max);
    let mut grid = CellGrid::default();
    let mut worst = f64::INFINITY;
    let mut sweeps = 0;
    while sweeps < max_sweeps {
        sweeps += 1;
        // Gauss–Seidel: each pair is separated with the positions its predecessors in the
        // (sorted, so deterministic) list left behind; converges far faster than Jacobi
        // sweeps near jamming. The skin catches pairs that an earlier push brought closer.
        grid.rebuild(&x, 2.0 * r_max + 0.1 * r0, &Periodic::none());
        worst = 0.0f64;
        for (i, j) in grid.candidate_pairs(&x, &radii, 0.1 * r0, None) {
            let (i, j) = (i as usize, j as usize);
            let d = x[j] - x[i];
            let dist = d.norm().max(1e-12 * r0);
            let overlap = radii[i] + radii[j] - dist;
            if overlap <= 0.0 {
                continue;
            }
            worst = worst.max(overlap);
            let n = d / dist;
            // Half the overlap each; what the box keeps i from taking goes to j.
            let before = x[i];
            x[i] -= n * (0.5 * overlap);
            clamp_into_box(&mut x[i], radii[i], side);
            let taken = (before - x[i]).dot(&n);
            x[j] += n * (overlap - taken);
            clamp_into_box(&mut x[j], radii[j], side);
        }
        worst /= r0;
        if worst <= tolerance {
            break;
        }
    }
    // Number grains in space order, so grains that touch are near in memory, as in the
    // lattice packing.
    let order = space_order(&x, Vector3::zeros(), 2.0 * r0);
    let x = order.iter().map(|&i| x[i]).collect();
    let radii = order.iter().map(|&i| radii[i]).collect();
    (x, radii, side, worst, sweeps)
}

/// The indices of `positions` in space order: by slabs of thickness `h` (m) in z from `origin`
/// (m), then in y, then in x, ties by index. Grains that touch end up near each other in memory.
pub fn space_order(positions: &[Vector3<f64>], origin: Vector3<f64>, h: f64) -> Vec<usize> {
    let key = |p: &Vector3<f64>| {
        let c = p - origin;
        ((c.z / h) as u64, (c.y / h) as u64, (c.x / h) as u64)
    };
    let mut order: Vec<usize> = (0..positions.len()).collect();
    order.sort_by(|&a, &b| key(&positions[a]).cmp(&key(&positions[b])).then(a.cmp(&b)));
    order
}

/// Moves a centre back into [r, side − r]³.
fn clamp_into_box(x: &mut Vector3<f64>, r: f64, side: f64) {
    for c in x.iter_mut() {
        *c = c.clamp(r, side - r);
    }
}

/// Six rigid half-space walls closing the cube [0, side]³ (names xmin … zmax), material `material`.
pub fn box_of_walls(side: f64, material: u16) -> Vec<Wall> {
    let mut walls = vec![];
    for (k, axis) in [Vector3::x(), Vector3::y(), Vector3::z()].iter().enumerate() {
        for (low, sign) in [(true, 1.0), (false, -1.0)] {
            walls.push(Wall {
                name: format!("{}{}", ["x", "y", "z"][k], if low { "min" } else { "max" }),
                shape: WallShape::HalfSpace { normal: axis * sign },
                position: if low { Vector3::zeros() } else { axis * side },
                velocity: Vector3::zeros(),
                material,
                force: Vector3::zeros(),
                displacement: Vector3::zeros(),
            });
        }
    }
    walls
}
