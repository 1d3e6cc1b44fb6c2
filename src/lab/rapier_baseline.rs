//! The baseline this project replaces: rapier's own rigid-body impulse solver (issue #14),
//! on the two cases where a game engine and a DEM part ways.
//!
//! - **The CO-T1 impact** (two glass spheres, r = 10 mm, E = 48 GPa, ν = 0.2, ρ = 2 800 kg/m³,
//!   ±10 m/s, [`crate::lab::impact::HertzImpact`] for the analytic answer): rapier resolves it
//!   with an impulse that honours the restitution coefficient it is given. There is no contact
//!   law behind it: the contact lasts however many steps the solver's soft constraint takes
//!   (a number set by `dt` and the solver's softness, never by E or r), and the force it
//!   reports (impulse/Δt) grows as Δt shrinks. Hertz's t_c (40 µs) and F_max (10.7 kN) come out
//!   of no Δt: measured, the contact lasts one step at every Δt from 1/60 s to 10 ns, and its
//!   impulse is exactly the momentum change m(1 + e)v that the restitution prescribes.
//! - **A pile at rest** (glass grains poured into a box under gravity): rapier settles it at
//!   the step a game uses, thousands of times faster than a DEM can, and its supports carry the
//!   weight. But its contact forces are its solver's impulses (Lagrange multipliers of rigid,
//!   hyperstatic contacts, softened by a penetration bias set in Hz), not a material law: the
//!   grains sink into each other by a fraction of their radius where glass would deform by
//!   10⁻⁶ of it, so no stress–strain relation of the material can be read from them. The DEM's
//!   forces follow F = (4/3)E*√R* δ^{3/2} contact by contact. [`pile`] reports, for both
//!   engines, the supports' load over the weight, the median and deepest overlap, the rank
//!   correlation of force with overlap over the grain–grain contacts, and the cost.
//!
//! rapier works in glam (f64 here); positions and velocities are converted at the edges.

use std::time::Instant;

use nalgebra::Vector3;
use rapier3d_f64::prelude::*;

use crate::analysis::band::median;
use crate::dem::material::{Material, NormalDamping};
use crate::dem::rng::Rng;
use crate::dem::{SimState, Simulation, Wall, WallShape};
use crate::lab::impact::co_t1::{self, DENSITY, RADIUS, SPEED};

/// One rapier impact.
#[derive(Debug, Clone)]
pub struct RapierImpact {
    /// Time step, s, and the analytic Hertz duration over it.
    pub dt: f64,
    pub steps_per_hertz_contact: f64,
    /// Restitution given to rapier's colliders.
    pub restitution: f64,
    /// Steps with a non-zero contact impulse, and that many steps' time, s.
    pub contact_steps: u64,
    pub duration: f64,
    /// Largest contact impulse of a step over Δt, N.
    pub peak_force: f64,
    /// Relative separation speed after over before.
    pub rebound: f64,
    /// Relative errors against the analytic Hertz duration and peak force.
    pub duration_error: f64,
    pub peak_force_error: f64,
    pub wall_seconds: f64,
}

fn vec(v: Vector3<f64>) -> Vector {
    Vector::new(v.x, v.y, v.z)
}

fn nvec(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

/// A rapier world under `gravity` (m/s²) at step `dt` (s), its tolerances scaled to objects
/// `size` (m) across: rapier is tuned for objects about a metre across, and its default slop
/// (5 mm) and prediction distance (20 mm) would swallow millimetre grains whole.
fn world(dt: f64, gravity: Vector3<f64>, size: f64) -> PhysicsWorld {
    let mut w = PhysicsWorld::new();
    w.gravity = vec(gravity);
    w.integration_parameters.dt = dt;
    w.integration_parameters.length_unit = size;
    w
}

/// The CO-T1 impact under rapier at step `dt` with restitution `e`: the spheres start a tenth of
/// the Hertz peak overlap apart and are stepped until they separate (or 10 000 steps).
pub fn impact(dt: f64, e: f64) -> RapierImpact {
    let h = co_t1::analytic();
    let started = Instant::now();
    let mut w = world(dt, Vector3::zeros(), 1.0);
    let gap = 0.1 * h.peak_overlap;
    let ball = |x: f64, v: f64| {
        (
            RigidBodyBuilder::dynamic().translation(Vector::new(x, 0.0, 0.0)).linvel(Vector::new(v, 0.0, 0.0)),
            ColliderBuilder::ball(RADIUS).density(DENSITY).restitution(e).friction(0.0),
        )
    };
    let (a, ca) = {
        let (b, c) = ball(-RADIUS - 0.5 * gap, SPEED);
        w.insert(b, c)
    };
    let (b, cb) = {
        let (b, c) = ball(RADIUS + 0.5 * gap, -SPEED);
        w.insert(b, c)
    };
    let (mut contact_steps, mut peak_impulse) = (0u64, 0.0f64);
    for _ in 0..10_000 {
        w.step();
        let impulse = w.narrow_phase.contact_pair(ca, cb).map_or(0.0, |p| p.total_impulse_magnitude());
        if impulse > 0.0 {
            contact_steps += 1;
            peak_impulse = peak_impulse.max(impulse);
        }
        let (va, vb) = (w.bodies[a].linvel().x, w.bodies[b].linvel().x);
        if contact_steps > 0 && impulse == 0.0 && vb > va {
            break;
        }
    }
    let rebound = (w.bodies[b].linvel().x - w.bodies[a].linvel().x) / (2.0 * SPEED);
    let duration = contact_steps as f64 * dt;
    let peak_force = peak_impulse / dt;
    RapierImpact {
        dt,
        steps_per_hertz_contact: h.duration / dt,
        restitution: e,
        contact_steps,
        duration,
        peak_force,
        rebound,
        duration_error: ((duration - h.duration) / h.duration).abs(),
        peak_force_error: ((peak_force - h.peak_force) / h.peak_force).abs(),
        wall_seconds: started.elapsed().as_secs_f64(),
    }
}

/// Glass grains of the pile: density kg/m³, Young's modulus Pa, Poisson ratio, friction, and
/// the radius range, m.
const PILE_DENSITY: f64 = 2500.0;
const PILE_YOUNGS: f64 = 7.0e10;
const PILE_POISSON: f64 = 0.2;
const PILE_FRICTION: f64 = 0.5;
const PILE_RADII: (f64, f64) = (0.9e-3, 1.1e-3);
/// Background damping of both engines' piles, 1/s (rapier's linear and angular damping, the
/// DEM's background damping γ): without it a grain rolling on a flat layer keeps rolling for
/// seconds, and neither pile would be at rest.
const PILE_DAMPING: f64 = 100.0;

/// One engine's pile.
#[derive(Debug, Clone)]
pub struct PileResult {
    pub engine: &'static str,
    pub dt: f64,
    pub steps: u64,
    pub wall_seconds: f64,
    /// The floor's vertical load over the grains' weight at the end, 1.
    pub floor_over_weight: f64,
    /// The vertical load of the floor and the side walls (friction) together over the weight, 1:
    /// 1 at rest.
    pub support_over_weight: f64,
    /// Kinetic energy at the end over m g r̄ of the pile: at rest ≪ 1.
    pub kinetic_over_weight_radius: f64,
    /// Grain–grain contacts carrying force at the end.
    pub contacts: usize,
    /// Spearman rank correlation of each contact's normal force with its own Hertz force's
    /// shape √R* δ^{3/2} (its overlap δ and R* = r_i r_j/(r_i + r_j): the radii differ by
    /// ±10 %), 1.
    pub force_overlap_correlation: f64,
    /// Deepest and median grain–grain overlap over the mean radius, 1.
    pub max_overlap_over_radius: f64,
    pub median_overlap_over_radius: f64,
}

/// √R* δ^{3/2}, m²: what Hertz's force (4.12) is proportional to for radii `ri`, `rj` (m) at
/// overlap `delta` (m), one material.
fn hertz_shape(ri: f64, rj: f64, delta: f64) -> f64 {
    (ri * rj / (ri + rj)).sqrt() * delta.max(0.0).powf(1.5)
}

/// The grains of the pile: `n` radii and start positions on a jittered lattice in a box
/// `side` wide, from `seed`, and the box side, m.
fn pile_grains(n: usize, seed: u64) -> (Vec<(Vector3<f64>, f64)>, f64) {
    let mut rng = Rng::new(seed);
    let pitch = 2.3 * PILE_RADII.1;
    let per_side = 4usize;
    let side = per_side as f64 * pitch;
    let grains = (0..n)
        .map(|k| {
            let (ix, iy, iz) = (k % per_side, (k / per_side) % per_side, k / (per_side * per_side));
            let jitter = 0.1 * PILE_RADII.0;
            let x = (ix as f64 + 0.5) * pitch + rng.range(-jitter, jitter);
            let y = (iy as f64 + 0.5) * pitch + rng.range(-jitter, jitter);
            let z = (iz as f64 + 0.5) * pitch + PILE_RADII.1;
            (Vector3::new(x, y, z), rng.range(PILE_RADII.0, PILE_RADII.1))
        })
        .collect();
    (grains, side)
}

/// Spearman's rank correlation of `a` and `b` (ties by order of appearance), 1; NaN for fewer
/// than 3 pairs.
pub fn rank_correlation(a: &[f64], b: &[f64]) -> f64 {
    if a.len() < 3 || a.len() != b.len() {
        return f64::NAN;
    }
    let ranks = |v: &[f64]| {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        for (rank, &i) in idx.iter().enumerate() {
            r[i] = rank as f64;
        }
        r
    };
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let mean = (n - 1.0) / 2.0;
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - mean) * (y - mean)).sum();
    let var: f64 = ra.iter().map(|x| (x - mean).powi(2)).sum();
    cov / var
}

/// `n` glass grains poured into a box (floor and four side walls) under g = 9.81 m/s² in −z,
/// from rest on a lattice, stepped for `duration` s by rapier at each of `rapier_dts` (s) and by
/// shearlab (Hertz–Mindlin, e = 0.5, μ = 0.5, 0.2 × the critical step), all from the same start
/// and with the same background damping ([`PILE_DAMPING`]); shearlab's result last.
pub fn pile(n: usize, duration: f64, rapier_dts: &[f64], seed: u64) -> Result<Vec<PileResult>, String> {
    let (grains, side) = pile_grains(n, seed);
    let g = Vector3::new(0.0, 0.0, -9.81);
    let weight: f64 = grains.iter().map(|(_, r)| PILE_DENSITY * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3) * 9.81).sum();
    let mean_r = grains.iter().map(|g| g.1).sum::<f64>() / n as f64;
    let mut out: Vec<PileResult> = rapier_dts.iter().map(|&dt| rapier_pile(&grains, side, duration, dt, weight, mean_r)).collect();
    // shearlab: the same grains and box, soft contacts.
    let started = Instant::now();
    let mut glass = Material::elastic("glass", PILE_DENSITY, PILE_YOUNGS, PILE_POISSON);
    glass.normal_damping = NormalDamping::Restitution(0.5);
    glass.tangential_stiffness = crate::dem::material::TangentialStiffness::Mindlin;
    glass.static_friction = PILE_FRICTION;
    glass.dynamic_friction = PILE_FRICTION;
    let wall = Material { rigid: true, ..glass.clone() };
    let mut st = SimState::new(vec![glass, wall], 1.0, 0.1 * mean_r, seed);
    st.gravity = g;
    st.background_damping = PILE_DAMPING;
    for (x, r) in &grains {
        st.particles.push(*x, *r, PILE_DENSITY, 0);
    }
    let plane = |name: &str, normal: Vector3<f64>, position: Vector3<f64>| Wall {
        name: name.into(),
        shape: WallShape::HalfSpace { normal },
        position,
        velocity: Vector3::zeros(),
        material: 1,
        force: Vector3::zeros(),
        displacement: Vector3::zeros(),
    };
    st.walls = vec![
        plane("floor", Vector3::z(), Vector3::zeros()),
        plane("x0", Vector3::x(), Vector3::zeros()),
        plane("x1", -Vector3::x(), Vector3::new(side, 0.0, 0.0)),
        plane("y0", Vector3::y(), Vector3::zeros()),
        plane("y1", -Vector3::y(), Vector3::new(0.0, side, 0.0)),
    ];
    st.dt = f64::MIN_POSITIVE;
    let probe = Simulation::new(st.clone(), 1).map_err(|e| e.to_string())?;
    st.dt = 0.2 * probe.critical_time_step().smallest().ok_or("the pile has no critical step")?.dt;
    let mut sim = Simulation::new(st, 1).map_err(|e| e.to_string())?;
    let steps = (duration / sim.state.dt).ceil() as u64;
    sim.run_steps(steps).map_err(|e| e.to_string())?;
    let s = &sim.state;
    let p = &s.particles;
    let (mut forces, mut overlaps, mut hertz) = (vec![], vec![], vec![]);
    for c in s.pairs.iter().filter(|c| c.state.touching && c.state.normal_force > 0.0) {
        let (i, j) = (c.i as usize, c.j as usize);
        forces.push(c.state.normal_force);
        overlaps.push(p.radius[i] + p.radius[j] - (p.position[i] - p.position[j]).norm());
        hertz.push(hertz_shape(p.radius[i], p.radius[j], *overlaps.last().unwrap()));
    }
    // The grains' push on the floor (wall 0), the reaction the floor carries.
    let floor_load = s.walls[0].force.z.abs();
    let shearlab = PileResult {
        engine: "shearlab soft contacts",
        dt: s.dt,
        steps,
        wall_seconds: started.elapsed().as_secs_f64(),
        floor_over_weight: floor_load / weight,
        support_over_weight: s.walls.iter().map(|w| w.force.z).sum::<f64>().abs() / weight,
        kinetic_over_weight_radius: s.energy.kinetic / (weight * mean_r),
        contacts: forces.len(),
        force_overlap_correlation: rank_correlation(&forces, &hertz),
        max_overlap_over_radius: overlaps.iter().copied().fold(0.0, f64::max) / mean_r,
        median_overlap_over_radius: median(overlaps) / mean_r,
    };
    out.push(shearlab);
    Ok(out)
}

/// The pile of [`pile`] under rapier at step `rapier_dt`.
fn rapier_pile(grains: &[(Vector3<f64>, f64)], side: f64, duration: f64, rapier_dt: f64, weight: f64, mean_r: f64) -> PileResult {
    let g = Vector3::new(0.0, 0.0, -9.81);
    // rapier: fixed cuboids for the floor and the walls, one dynamic ball per grain.
    let started = Instant::now();
    let mut w = world(rapier_dt, g, 2.0 * mean_r);
    let t = side;
    let floor =
        w.insert(RigidBodyBuilder::fixed().translation(Vector::new(0.5 * side, 0.5 * side, -t)), ColliderBuilder::cuboid(side, side, t)).1;
    let mut fixed = vec![floor];
    for (x, y, hx, hy) in
        [(-t, 0.5 * side, t, side), (side + t, 0.5 * side, t, side), (0.5 * side, -t, side, t), (0.5 * side, side + t, side, t)]
    {
        fixed.push(
            w.insert(RigidBodyBuilder::fixed().translation(Vector::new(x, y, 2.0 * side)), ColliderBuilder::cuboid(hx, hy, 4.0 * side)).1,
        );
    }
    let handles: Vec<(RigidBodyHandle, ColliderHandle)> = grains
        .iter()
        .map(|(x, r)| {
            w.insert(
                RigidBodyBuilder::dynamic().translation(vec(*x)).linear_damping(PILE_DAMPING).angular_damping(PILE_DAMPING),
                ColliderBuilder::ball(*r).density(PILE_DENSITY).friction(PILE_FRICTION).restitution(0.5),
            )
        })
        .collect();
    let steps = (duration / rapier_dt).ceil() as u64;
    for _ in 0..steps {
        w.step();
    }
    let index: std::collections::HashMap<ColliderHandle, usize> = handles.iter().enumerate().map(|(k, h)| (h.1, k)).collect();
    let (mut floor_impulse, mut support_impulse, mut forces, mut overlaps, mut hertz) = (0.0, 0.0, vec![], vec![], vec![]);
    for pair in w.narrow_phase.contact_pairs() {
        let impulse = pair.total_impulse();
        if fixed.contains(&pair.collider1) || fixed.contains(&pair.collider2) {
            support_impulse += impulse.z.abs();
            if pair.collider1 == floor || pair.collider2 == floor {
                floor_impulse += impulse.z.abs();
            }
        } else if let (Some(&i), Some(&j)) = (index.get(&pair.collider1), index.get(&pair.collider2)) {
            let magnitude = pair.total_impulse_magnitude();
            if magnitude > 0.0 {
                let (xi, xj) = (nvec(w.bodies[handles[i].0].translation()), nvec(w.bodies[handles[j].0].translation()));
                forces.push(magnitude / rapier_dt);
                overlaps.push(grains[i].1 + grains[j].1 - (xi - xj).norm());
                hertz.push(hertz_shape(grains[i].1, grains[j].1, *overlaps.last().unwrap()));
            }
        }
    }
    let kinetic: f64 = handles
        .iter()
        .map(|h| {
            let b = &w.bodies[h.0];
            0.5 * b.mass() * nvec(b.linvel()).norm_squared()
        })
        .sum();
    PileResult {
        engine: "rapier impulses",
        dt: rapier_dt,
        steps,
        wall_seconds: started.elapsed().as_secs_f64(),
        floor_over_weight: floor_impulse / rapier_dt / weight,
        support_over_weight: support_impulse / rapier_dt / weight,
        kinetic_over_weight_radius: kinetic / (weight * mean_r),
        contacts: forces.len(),
        force_overlap_correlation: rank_correlation(&forces, &hertz),
        max_overlap_over_radius: overlaps.iter().copied().fold(0.0, f64::max) / mean_r,
        median_overlap_over_radius: median(overlaps) / mean_r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_correlation_is_one_for_a_monotone_relation_and_minus_one_reversed() {
        let a = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(rank_correlation(&a, &[1.0, 8.0, 27.0, 64.0]), 1.0);
        assert_eq!(rank_correlation(&a, &[4.0, 3.0, 2.0, 1.0]), -1.0);
    }
}
