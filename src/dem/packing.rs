//! Generated packings: a face-centred-cubic lattice filling a box at a target solid
//! fraction, with random radii and velocities. Dense specimens by radius inflation come with
//! the specimen issue; this is the quick dense start used by the benchmark.

use nalgebra::Vector3;

use super::sim::SimState;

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
