//! Flexible membranes (MODEL.md §7, thesis section 5.1): a sheet of small particles on a
//! lateral face of the specimen, neighbours joined by unbreakable linear springs, loaded by the
//! confining pressure p along the sheet's current outward normal.
//!
//! The sheet is a grid of `rows × cols` particles (row-major; rows run along the loading axis,
//! columns along the depth). Each node carries p times its share of the current sheet area,
//! A_k = t_r × t_c with the half-differences of its grid neighbours t_r = (x_{r+1} − x_{r−1})/2
//! (one-sided and halved at an edge), so the node forces sum to p times the sheet area and
//! follow every local bulge: that freedom is what lets a shear band form. The force points
//! against `outward` (the pressure pushes the sheet onto the specimen).
//!
//! Membrane particles do not touch each other (their material has `self_contact: false`);
//! they touch the grains, walls and platens through the ordinary contact laws.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::particles::Particles;

/// One spring of a membrane.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MembraneSpring {
    pub a: u32,
    pub b: u32,
    /// Rest length, m.
    pub rest: f64,
}

/// One membrane sheet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Membrane {
    /// Name used in outputs.
    pub name: String,
    /// Particle indices, row-major `rows × cols`.
    pub nodes: Vec<u32>,
    pub rows: usize,
    pub cols: usize,
    /// Direction away from the specimen at creation (unit); fixes the sign of the normals.
    pub outward: Vector3<f64>,
    /// Confining pressure p, Pa.
    pub pressure: f64,
    /// Spring stiffness between neighbouring nodes, N/m.
    pub stiffness: f64,
    /// Springs between row and column neighbours.
    pub springs: Vec<MembraneSpring>,
    /// How far the loaded area reaches beyond the edge nodes, m: the node radius, so a sheet
    /// whose edge nodes touch the platens and walls carries p over the whole face.
    #[serde(default)]
    pub edge_margin: f64,
}

/// Loads of all membranes on their nodes.
#[derive(Debug, Clone, Copy, Default)]
pub struct MembraneTotals {
    /// Elastic energy of the springs, J.
    pub elastic: f64,
}

impl Membrane {
    /// The nodes of the top row (`top`) or of the bottom row, in column order: the rows that
    /// follow the platens.
    pub fn end_row(&self, top: bool) -> impl Iterator<Item = usize> + '_ {
        let r = if top { self.rows - 1 } else { 0 };
        self.nodes[r * self.cols..(r + 1) * self.cols].iter().map(|&k| k as usize)
    }

    /// A sheet over the nodes `nodes` (row-major) with springs between grid neighbours at their
    /// current distances.
    pub fn new(
        name: &str,
        p: &Particles,
        nodes: Vec<u32>,
        rows: usize,
        cols: usize,
        outward: Vector3<f64>,
        pressure: f64,
        stiffness: f64,
    ) -> Self {
        assert_eq!(nodes.len(), rows * cols, "membrane grid {rows}×{cols} needs {} nodes", rows * cols);
        let mut springs = vec![];
        let at = |r: usize, c: usize| nodes[r * cols + c];
        for r in 0..rows {
            for c in 0..cols {
                let a = at(r, c);
                let mut link =
                    |b: u32| springs.push(MembraneSpring { a, b, rest: (p.position[b as usize] - p.position[a as usize]).norm() });
                if c + 1 < cols {
                    link(at(r, c + 1));
                }
                if r + 1 < rows {
                    link(at(r + 1, c));
                }
            }
        }
        Self { name: name.into(), nodes, rows, cols, outward: outward.normalize(), pressure, stiffness, springs, edge_margin: 0.0 }
    }

    /// Area vector of node (r, c), m², pointing outward.
    pub fn node_area(&self, x: &[Vector3<f64>], r: usize, c: usize) -> Vector3<f64> {
        let at = |r: usize, c: usize| x[self.nodes[r * self.cols + c] as usize];
        // Half the distance to each neighbour; an edge node reaches `edge_margin` beyond itself.
        let margin = self.edge_margin;
        let half_diff = |lo: Vector3<f64>, hi: Vector3<f64>, edges: usize| {
            let d = (hi - lo) * 0.5;
            let len = d.norm();
            if len > 0.0 { d * (1.0 + edges as f64 * margin / len) } else { d }
        };
        let t_r = if self.rows == 1 {
            Vector3::zeros()
        } else {
            let edges = (r == 0) as usize + (r == self.rows - 1) as usize;
            half_diff(at(r.saturating_sub(1), c), at((r + 1).min(self.rows - 1), c), edges)
        };
        let t_c = if self.cols == 1 {
            Vector3::zeros()
        } else {
            let edges = (c == 0) as usize + (c == self.cols - 1) as usize;
            half_diff(at(r, c.saturating_sub(1)), at(r, (c + 1).min(self.cols - 1)), edges)
        };
        let a = t_r.cross(&t_c);
        if a.dot(&self.outward) < 0.0 { -a } else { a }
    }

    /// Current sheet area, m².
    pub fn area(&self, x: &[Vector3<f64>]) -> f64 {
        let mut sum = Vector3::zeros();
        for r in 0..self.rows {
            for c in 0..self.cols {
                sum += self.node_area(x, r, c);
            }
        }
        sum.norm()
    }

    /// Adds the pressure and spring forces to `force` (indexed like the particles) in a fixed
    /// order: pressure node by node, then springs in list order. Returns the springs' energy
    /// (J) and the pressure's power with the velocities `v` (W).
    pub fn add_loads(&self, x: &[Vector3<f64>], v: &[Vector3<f64>], force: &mut [Vector3<f64>]) -> (f64, f64) {
        let mut power = 0.0;
        for r in 0..self.rows {
            for c in 0..self.cols {
                let k = self.nodes[r * self.cols + c] as usize;
                let f = self.node_area(x, r, c) * -self.pressure;
                force[k] += f;
                power += f.dot(&v[k]);
            }
        }
        let mut energy = 0.0;
        for s in &self.springs {
            let (a, b) = (s.a as usize, s.b as usize);
            let d = x[b] - x[a];
            let len = d.norm();
            let stretch = len - s.rest;
            let f = d * (self.stiffness * stretch / len.max(f64::MIN_POSITIVE));
            force[a] += f;
            force[b] -= f;
            energy += 0.5 * self.stiffness * stretch * stretch;
        }
        (energy, power)
    }

    /// Highest angular frequency of the spring grid, rad/s: ω² ≤ 8k/m for a square grid of
    /// nodes of mass m (the checkerboard mode; Gershgorin bound with four springs per node).
    pub fn highest_mode(&self, p: &Particles) -> f64 {
        let m = self.nodes.iter().map(|&k| p.mass[k as usize]).fold(f64::INFINITY, f64::min);
        (8.0 * self.stiffness / m).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat_sheet(rows: usize, cols: usize, s: f64) -> (Particles, Membrane) {
        let mut p = Particles::default();
        let mut nodes = vec![];
        for r in 0..rows {
            for c in 0..cols {
                nodes.push(p.push(Vector3::new(0.0, c as f64 * s, r as f64 * s), 0.4 * s, 1000.0, 0) as u32);
            }
        }
        let m = Membrane::new("m", &p, nodes, rows, cols, Vector3::x(), 1e5, 100.0);
        (p, m)
    }

    #[test]
    fn pressure_forces_sum_to_pressure_times_area() {
        // A flat 5×4 sheet with spacing s spans (4s)(3s); the dual cells tile it exactly.
        let s = 1e-3;
        let (p, m) = flat_sheet(5, 4, s);
        let mut f = vec![Vector3::zeros(); p.len()];
        let (e, _) = m.add_loads(&p.position, &p.velocity, &mut f);
        assert_eq!(e, 0.0, "springs at rest");
        let total: Vector3<f64> = f.iter().sum();
        let expected = -1e5 * 12.0 * s * s;
        assert!((total.x / expected - 1.0).abs() < 1e-12 && total.yz().norm() < 1e-15, "{total:?}");
        assert!((m.area(&p.position) - 12.0 * s * s).abs() < 1e-18);
        // With the edge margin the loaded area reaches a margin beyond the edge nodes on all
        // four sides: (4s + 2a)(3s + 2a).
        let a = 0.4 * s;
        let m = Membrane { edge_margin: a, ..m };
        assert!((m.area(&p.position) / ((4.0 * s + 2.0 * a) * (3.0 * s + 2.0 * a)) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_bulge_tilts_the_pressure_with_the_sheet() {
        // Push the middle node outward: its neighbours' normals tilt away from x, towards the
        // bulge's flanks, and the springs pull the node back.
        let s = 1e-3;
        let (mut p, m) = flat_sheet(5, 5, s);
        let mid = m.nodes[2 * 5 + 2] as usize;
        p.position[mid].x += 0.5 * s;
        let above = m.node_area(&p.position, 3, 2);
        let below = m.node_area(&p.position, 1, 2);
        assert!(above.z > 0.0 && below.z < 0.0, "normals follow the bulge: {above:?} {below:?}");
        let mut f = vec![Vector3::zeros(); p.len()];
        m.add_loads(&p.position, &p.velocity, &mut f);
        let spring_only = f[mid].x + m.node_area(&p.position, 2, 2).x * m.pressure;
        assert!(spring_only < 0.0, "the springs pull the bulge back: {spring_only}");
    }
}
