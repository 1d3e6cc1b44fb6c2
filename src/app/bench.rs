//! The throughput benchmark: a dense packing of N grains in a walled box, stepped 2 000
//! times, timed for each thread count. Particle-steps per second = N × steps / wall seconds.
//!
//! Workload (the issue's, chosen to match LAMMPS `pair granular` Hertz + Mindlin history
//! runs): radius 0.15 mm ± 10 %, E = 1e8 Pa, ν = 0.3, restitution 0.5, friction 0.5, Hertz
//! normal law with Tsuji damping, Mindlin tangential springs with history, no gravity,
//! solid fraction ≈ 0.6, six rigid walls, Δt = 0.1 × the Rayleigh step.

use std::time::Instant;

use serde::Serialize;

use crate::dem::material::{Material, NormalDamping, TangentialStiffness};
use crate::dem::timestep::rayleigh_step;
use crate::dem::{Periodic, SimError, SimState, Simulation};
use crate::io::lammps_data::LammpsData;
use crate::prep::packing::{box_of_walls, random_dense_packing, space_order};

/// One measured row.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRow {
    pub particles: usize,
    pub threads: usize,
    pub steps: u64,
    pub wall_seconds: f64,
    pub particle_steps_per_second: f64,
    /// Mean grain–grain contacts per grain during the timed steps (end of run).
    pub contacts_per_particle: f64,
    pub neighbour_rebuilds: u64,
    /// Whether the final state equals the one-thread run bit for bit.
    pub matches_one_thread: Option<bool>,
    /// Per-stage timers of the timed steps.
    pub stages: crate::dem::sim::StepStats,
    /// Wall seconds of one running-limit estimate on the final state: the Gershgorin bound
    /// (`Auto`, [`Simulation::network_limit`]) and the fastest mode (`AutoModes`,
    /// [`Simulation::modes_limit`]); a run under `Auto` makes one every 500 steps. `None`
    /// where they were not timed.
    pub bound_estimate_seconds: Option<f64>,
    pub modes_estimate_seconds: Option<f64>,
}

fn bench_material() -> Vec<Material> {
    let sand = Material {
        normal_damping: NormalDamping::Restitution(0.5),
        tangential_stiffness: TangentialStiffness::Mindlin,
        static_friction: 0.5,
        dynamic_friction: 0.5,
        ..Material::elastic("bench", 2500.0, 1e8, 0.3)
    };
    let wall = Material { name: "wall".into(), rigid: true, ..sand.clone() };
    vec![sand, wall]
}

/// The benchmark's initial state: `n` grains in a random dense packing
/// ([`random_dense_packing`], overlaps ≤ 1 % of r₀) in a box of six rigid walls, at rest.
pub fn bench_state(n: usize, seed: u64) -> SimState {
    let materials = bench_material();
    let r0 = 0.15e-3;
    let g = materials[0].shear_modulus();
    let dt = 0.1 * rayleigh_step(r0 * 0.9, materials[0].density, g, materials[0].poisson_ratio);
    let mut st = SimState::new(materials.clone(), dt, 0.1 * r0, seed);
    let t = Instant::now();
    let (x, radii, side, worst, sweeps) = random_dense_packing(n, r0, 0.1, 0.6, 0.01, 5000, &mut st.rng);
    let solid: f64 = radii.iter().map(|r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3)).sum();
    eprintln!(
        "packing: {n} grains, box solid fraction {:.3}, {sweeps} sweeps, largest overlap {worst:.4} r0, {:.1} s",
        solid / side.powi(3),
        t.elapsed().as_secs_f64()
    );
    for (x, r) in x.into_iter().zip(radii) {
        st.particles.push(x, r, materials[0].density, 0);
    }
    st.walls = box_of_walls(side, 1);
    st
}

/// The peers' workload read from a LAMMPS data file (`../shared/bench/peers/`, `data/start_N.data`):
/// the file's grains and velocities in its box, periodic on all three axes, the benchmark
/// material ([`bench_material`], each grain with the file's density), Δt = 0.1 × the Rayleigh
/// step of the smallest grain and skin 0.5 R₀, R₀ the mean radius (the peers' decks take
/// 0.9 R₀ for the smallest radius of R₀ ± 10 %: 3.694e-7 s and 7.5e-5 m for R₀ = 0.15 mm).
/// The grains are renumbered in space order ([`space_order`]), as LAMMPS' `atom_modify sort`
/// (on by default) keeps its atoms.
pub fn data_state(data: &LammpsData) -> SimState {
    let materials = bench_material();
    let r0 = data.mean_radius();
    let g = materials[0].shear_modulus();
    let dt = 0.1 * rayleigh_step(data.smallest_radius(), materials[0].density, g, materials[0].poisson_ratio);
    let box_ = Periodic::cube(data.lo, data.hi);
    let wrapped: Vec<_> = data.atoms.iter().map(|a| box_.wrap(a.position)).collect();
    let sorted = LammpsData {
        path: data.path.clone(),
        lo: data.lo,
        hi: data.hi,
        atoms: space_order(&wrapped, data.lo, 2.0 * r0).into_iter().map(|i| data.atoms[i].clone()).collect(),
    };
    sorted.to_state(materials, dt, 0.5 * r0, [true; 3], 1)
}

/// Runs `steps` timed steps (after 20 untimed warm-up steps) for each thread count on the
/// walled packing of [`bench_state`].
pub fn run(n: usize, steps: u64, threads: &[usize], estimates: bool) -> Result<Vec<BenchRow>, SimError> {
    run_state(bench_state(n, 1), 20, steps, threads, estimates)
}

/// Runs `steps` timed steps of `initial` after `warm_up` untimed ones (the first builds the
/// neighbour lists, as the peers' set-up does) for each thread count; with `estimates`, times
/// the two running-limit estimates on each final state.
///
/// The process holds one simulation at a time, and a copy of the first run's final state only
/// where a later thread count is compared with it, so that its peak resident memory is the
/// engine's own (the peers' table divides it by N).
pub fn run_state(initial: SimState, warm_up: u64, steps: u64, threads: &[usize], estimates: bool) -> Result<Vec<BenchRow>, SimError> {
    let mut rows = vec![];
    let mut reference = None;
    let n = initial.particles.len();
    let mut initial = Some(initial);
    for (k, &t) in threads.iter().enumerate() {
        let last = k + 1 == threads.len();
        let start_state = if last { initial.take() } else { initial.clone() };
        let mut sim = Simulation::new(start_state.expect("taken at the last thread count only"), t)?;
        sim.run_steps(warm_up)?;
        let before = sim.stats().clone();
        let rebuilds = before.rebuilds;
        let start = Instant::now();
        sim.run_steps(steps)?;
        let wall = start.elapsed().as_secs_f64();
        let contacts = sim.state.contact_count().0 as f64 * 2.0 / n as f64;
        let timed = |estimate: &dyn Fn()| {
            estimates.then(|| {
                let start = Instant::now();
                estimate();
                start.elapsed().as_secs_f64()
            })
        };
        let bound_estimate_seconds = timed(&|| {
            std::hint::black_box(sim.network_limit());
        });
        let modes_estimate_seconds = timed(&|| {
            std::hint::black_box(sim.modes_limit());
        });
        let matches = match &reference {
            None => {
                if !last {
                    reference = Some(sim.state.clone());
                }
                None
            }
            Some(r) => Some(*r == sim.state),
        };
        rows.push(BenchRow {
            particles: n,
            threads: t,
            steps,
            wall_seconds: wall,
            particle_steps_per_second: n as f64 * steps as f64 / wall,
            contacts_per_particle: contacts,
            neighbour_rebuilds: sim.stats().rebuilds - rebuilds,
            matches_one_thread: matches,
            bound_estimate_seconds,
            modes_estimate_seconds,
            stages: {
                let s = sim.stats();
                crate::dem::sim::StepStats {
                    rebuilds: s.rebuilds - before.rebuilds,
                    kick_drift_seconds: s.kick_drift_seconds - before.kick_drift_seconds,
                    neighbour_seconds: s.neighbour_seconds - before.neighbour_seconds,
                    force_seconds: s.force_seconds - before.force_seconds,
                    dashpot_seconds: s.dashpot_seconds - before.dashpot_seconds,
                    dashpot_sweeps: s.dashpot_sweeps - before.dashpot_sweeps,
                    dashpot_slabs: s.dashpot_slabs,
                }
            },
        });
    }
    Ok(rows)
}

/// One timed REV field (all grains, one REV each).
#[derive(Debug, Clone, Serialize)]
pub struct RevBenchRow {
    pub particles: usize,
    pub threads: usize,
    /// d_R / d50.
    pub ratio: f64,
    pub mean_members: f64,
    pub degenerate: usize,
    pub seconds: f64,
}

/// Times [`crate::analysis::homogenisation::rev_field`] on the benchmark packing of `n` grains after
/// `steps` steps of relaxation (so there are displacements, rotations and contacts), for each
/// thread count.
pub fn rev_field_bench(n: usize, steps: u64, ratio: f64, threads: &[usize]) -> Result<Vec<RevBenchRow>, SimError> {
    let reference = bench_state(n, 1);
    let mut sim = Simulation::new(reference.clone(), 2)?;
    sim.run_steps(steps)?;
    let d_r = ratio * crate::analysis::homogenisation::d50(&reference);
    let mut rows = vec![];
    for &t in threads {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().map_err(|e| SimError::Invalid(e.to_string()))?;
        let start = Instant::now();
        let field = pool.install(|| crate::analysis::homogenisation::rev_field(&reference, &sim.state, d_r));
        let seconds = start.elapsed().as_secs_f64();
        let ok: Vec<_> = field.iter().filter(|r| r.error.is_empty()).collect();
        rows.push(RevBenchRow {
            particles: n,
            threads: t,
            ratio,
            mean_members: ok.iter().map(|r| r.members as f64).sum::<f64>() / ok.len().max(1) as f64,
            degenerate: field.len() - ok.len(),
            seconds,
        });
    }
    Ok(rows)
}
