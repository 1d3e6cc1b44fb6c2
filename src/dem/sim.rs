//! The simulation: saved state (serde), scratch workspace, and the fixed sequence of a step.
//!
//! One step of velocity Verlet (MODEL.md §8), in this order:
//! 1. **kick–drift**: v += Δt/2 · f/m, ω += Δt/2 · τ/Θ, then x += Δt v, q ← exp(Δt ω) q
//!    (renormalised), ϕ̄ += Δt ω; prescribed velocities replace the kick; walls translate.
//! 2. **neighbours**: rebuild the Verlet lists when the skin criterion says so
//!    ([`crate::dem::neighbor`]), carrying every contact history over.
//! 3. **forces**: body forces (gravity, bonds, membranes, the constant external loads of
//!    [`crate::dem::state::ExternalLoad`]), then grain pairs in list order, then grain–wall contacts (the
//!    laws of [`crate::dem::laws`] through [`crate::dem::contact::evaluate`]). Spring
//!    increments use the half-step velocities (midpoint rule); dashpots use the velocities
//!    predicted at the end of the step, v* = v_{n+½} + Δt/2 · f_n/m. Both are second-order
//!    accurate; plain velocity Verlet feeds v_{n+½} to the dashpot, which lags by Δt/2 and
//!    makes restitution first-order in Δt.
//! 4. **kick**: v += Δt/2 · f/m; kinetic energy and external power.
//! 5. **guard**: a non-finite value (checked after the drift, before the neighbour grid sees
//!    the positions), a grain outside the run's domain ([`DOMAIN_PADDING`]), an overlap beyond
//!    [`MAX_OVERLAP_FRACTION`] of a radius, or energy created within one guard window (the
//!    output interval) beyond [`Simulation::energy_tolerance`] × what that window was given,
//!    stops the run with an error naming the step, the grain and the quantity.
//!
//! Determinism: every reduction runs over fixed chunks in a fixed order, and every grain sums
//! its forces in one canonical order (body force, its pairs as i in list order, its pairs as j
//! in list order, its walls), on one thread or many: results are bitwise identical for any
//! thread count. The two force passes make that possible without locks: pass 1 walks the
//! list (sorted by i) per chunk of grains and parks each pair's j side; pass 2 adds them.

use std::time::Instant;

use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::bonds::{BondLoad, BrokenBond, evaluate_bond};
use super::contact::{ContactKinematics, ContactState, DashpotHistory, Extras, PairContact, RollingHistory, WallContact, evaluate};
use super::material::{Material, MaterialError, PairTable};
use super::neighbor::CellGrid;
use super::particles::{Motion, Particles, pair_effective_mass};
use super::periodic::Image;
use super::state::{DashpotScheme, EnergyLedger, LeverArm, SimState, StepEstimate, WallRadius};
use super::timestep::{CriticalStep, StepLimit, critical_time_step, critical_time_step_under};
use super::walls::{Wall, WallColliders};

/// Contacts per task in the force loop, and per partial sum of the energy reductions.
pub const PAIR_CHUNK: usize = 1024;

/// Below this many particles every loop runs on the calling thread (see `Workspace::pool_for`).
/// Measured with `shearlab bench`: at 1 000 grains two threads were 10 % slower than one.
pub const PARALLEL_MIN_PARTICLES: usize = 4096;
/// Most worker threads a simulation starts (issue #16: `--threads 100000` started that many
/// and seemed to hang). The loops split into chunks of at least 256 particles ([`particle_chunk`]), so more
/// threads than a few hundred cannot be used by any specimen shipped.
pub const MAX_THREADS: usize = 256;
/// Particles per task in the integration loops, and per partial sum, for a system of `n`
/// particles: n/16 rounded up to a power of two, within [256, 1 024]. It depends on n alone,
/// so every thread count sums in the same order. A pair whose grains share a chunk adds its j
/// side in the first force pass; a larger chunk keeps more pairs there (issue #15: 1 024
/// against 256 gave +3 % on the peers' 10 000-grain workload), while at least ~14 chunks keep
/// two threads balanced on the 6 720-grain specimens (7 chunks of 1 024 would split 4 : 3).
pub fn particle_chunk(n: usize) -> usize {
    (n / 16).next_power_of_two().clamp(256, 1024)
}
/// The largest tolerance of the energy guard (see [`energy_tolerance`]): a step at or above its
/// estimated limit (a stability study) may create up to this multiple of the energy a window
/// was given. A stable Verlet step near its limit (0.95 Δt_c) shows up to ~10× the true
/// energy at full steps (its shadow energy is ½mv²(1−(ωΔt/2)²) + ½kx²); an unstable one grows
/// by ~1.9× per step and passes 20× within five steps.
pub const ENERGY_GROWTH_FACTOR: f64 = 20.0;

/// The smallest tolerance of the energy guard, for steps far below their limit: 1e-3 of what
/// a window was given. Measured worst windows (energy created / given): hertz_impact 1.2e-5
/// (Δt/Δt_c = 0.015, tolerance 0.032), dense_box 4.3e-3 (Δt/Δt_c = 0.1, tolerance 0.25).
pub const ENERGY_TOLERANCE_FLOOR: f64 = 1e-3;

/// A guard window spans at least this many steps, however short the output interval: an
/// unstable step grows the energy ~1.9× per step, which a one-step window (created ≈ 0.9 ×
/// given) would never flag; over 16 steps it is 1.9¹⁶ ≈ 3e4 ≫ [`ENERGY_GROWTH_FACTOR`].
pub const GUARD_MIN_WINDOW_STEPS: u64 = 16;

/// Steps per guard window of a simulation that is not told its output interval
/// ([`Simulation::set_guard_window`]; the runner sets it to the output interval).
pub const DEFAULT_GUARD_WINDOW_STEPS: u64 = 1000;

/// Energy the ledger's sums may be off by through rounding alone, as a fraction of all the
/// energy the run was ever given (n steps of f64 sums: ~n ε, 1e-9 at n = 1e7).
pub const ENERGY_ROUNDOFF: f64 = 1e-9;

/// The energy guard's tolerance for a step at the fraction c = Δt/Δt_c of its smallest
/// critical step: energy created within a window may not exceed this multiple of the energy
/// the window was given (mechanical energy at its start, the positive work of walls, drives
/// and growth in it, and gravity's positive work in it).
///
/// Derivation: velocity Verlet conserves a shadow energy H̃ = ½mv²(1 − c²) + ½kx² of a linear
/// spring (c = ωΔt/2, Δt_c = 2/ω), so the energy measured at full steps swings within
/// [H̃, H̃/(1 − c²)]: up to c²/(1 − c²) of the energy in the mode, which is at most what the
/// window was given. A contact that opens inside a step is first felt at an overlap ≤ vΔt,
/// an error of ≤ ½k(vΔt)² = 4c² × ½mv² per impact. The dashpots (and the friction work) are
/// booked with the velocity predicted at the end of the step, v* = v + Δt/2 f/m, which is
/// off the one the step ends with by O(ωΔt) = O(2c) relatively, so while a contact is
/// damped the booked dissipation (at most what the window was given) is off by up to 2c of
/// it (measured: `shearlab accuracy`'s explicit-dashpot impact at N = 50, c = 0.062, shows
/// 2.1 % created at its 4th step, which 5c²/(1 − c²) = 1.95 % alone would stop). Together
/// ≤ 5c²/(1 − c²) + 2c, the tolerance; below [`ENERGY_TOLERANCE_FLOOR`] and above
/// [`ENERGY_GROWTH_FACTOR`] (c → 1) it is clamped.
/// Δt_c is the smallest critical step of the state (MODEL.md §8), a Rayleigh or spring limit
/// at or below 2/ω, so c here is at least the true ωΔt/2.
pub fn energy_tolerance(c: Option<f64>) -> f64 {
    match c {
        Some(c) if c < 1.0 => (5.0 * c * c / (1.0 - c * c) + 2.0 * c).clamp(ENERGY_TOLERANCE_FLOOR, ENERGY_GROWTH_FACTOR),
        Some(_) => ENERGY_GROWTH_FACTOR,
        None => ENERGY_TOLERANCE_FLOOR,
    }
}

/// The material indices of the grains and walls of `state`, sorted, each once.
fn materials_present(state: &SimState) -> Vec<u16> {
    let mut m = state.particles.material.clone();
    m.extend(state.walls.iter().map(|w| w.material));
    m.sort_unstable();
    m.dedup();
    m
}

/// The share of a window's energy that the Mindlin tangential law leaves unbooked, added to
/// [`energy_tolerance`]: the ledger holds the tangential spring's energy as ½ K_t |u_t|² with
/// K_t = 8G*√(R*δ), which changes with δ at fixed u_t without any work done (the README's
/// "~2 % unbooked" of an impact; a constant K_t books exactly). The change is at most the
/// spring's largest energy, (μ_s f_n)²/(2 K_t) at the Coulomb limit; against the Hertz energy
/// (2/5) f_n δ of the same contact, which is at most what the window was given, that is
/// (5/4) μ_s² f_n/(K_t δ) = (5/24) μ_s² E*/G*. The largest over the pairs present (grains and
/// walls) with Hertz and Mindlin laws; 0 without them. Chung & Ooi's test 6 (nylon, μ = 0.4,
/// ν = 0.4: E*/G* = 2(2 − ν)/(1 − ν) = 5.33) gives 0.18 and created 2.6 % of its window.
pub fn mindlin_unbooked_share(state: &SimState, table: &PairTable) -> f64 {
    let present = materials_present(state);
    let mut share = 0.0f64;
    for (k, &a) in present.iter().enumerate() {
        for &b in &present[k..] {
            if let Some(pp) = table.try_get(a, b)
                && let (super::material::PairNormal::Hertz { e_star, .. }, super::material::PairTangential::Mindlin { g_star }) =
                    (pp.normal, pp.tangential)
                && g_star > 0.0
            {
                share = share.max(5.0 / 24.0 * pp.static_friction * pp.static_friction * e_star / g_star);
            }
        }
    }
    share
}

/// The largest overlap δ a contact may reach, as a fraction of the smaller radius of the pair
/// (of the grain's radius against a wall). Hertz's law (MODEL.md §3, (4.12)) assumes a
/// contact radius a = √(R* δ) small against R*, i.e. δ/r of order 1e-2 (where elastic quartz
/// or glass would also yield). The bound is not where Hertz stops being accurate (far lower)
/// but where a contact stops being one: at δ = r the smaller grain's centre reaches its
/// partner's surface (a wall's plane), past it the centre line no longer crosses the contact
/// and against a wall the normal flips: the grain has passed into another or through a wall
/// (a time step too large for the impact speed, or a scene that starts overlapped). It is not
/// lower because a shipped experiment already goes far beyond Hertz's range:
/// uniaxial_compression_small reaches δ = 0.263 r at step 60 905 and 0.501 r at step 60 947
/// (grain 412 on 486, bonded grains under compression; issue #16, not yet understood), which
/// 0.25 and 0.5 stopped. Fig 4.5 presses to 0.12 r₁, lattice packings start at ≤ 0.05 r₀.
pub const MAX_OVERLAP_FRACTION: f64 = 1.0;

/// The run's domain is the bounding box of the initial grains (centre ± radius) and walls
/// (reference points, boxes' corners), widened on every side by this many times its largest
/// edge (at least 10 largest grain diameters). A grain outside it has left everything it
/// could touch by a hundred specimen sizes: a runaway (km/s), not a grain knocked loose. The
/// factor is that large because loose grains are real: uniaxial_tension_small ejects grain
/// 600 at 9.9 m/s when its bonds break (step 92 577), one specimen size out by then and
/// 0.2 m by the end of the run; a padding of one edge stopped it (issue #16).
pub const DOMAIN_PADDING: f64 = 100.0;

/// Sweeps of the implicit dashpot stage stop when no impulse changes by more than this
/// fraction of the largest one (or after [`IMPLICIT_DASHPOT_MAX_SWEEPS`]). On the reduced
/// biaxial specimen with D_n = 100 N·s/m (first 2 ms, relaxation): 21 sweeps per step at
/// 1e-6, 12 at 1e-4 (ω = 1.5), and the damping energy of the two runs agreed to 2e-5.
pub const IMPLICIT_DASHPOT_TOLERANCE: f64 = 1e-4;
/// Over-relaxation factor ω of the sweeps (projected SOR; converges for 0 < ω < 2). Measured
/// there at 1e-4: 14 sweeps per step at ω = 1, 12 at 1.5, 29 at 1.8.
pub const IMPLICIT_DASHPOT_RELAXATION: f64 = 1.5;
/// At most this many sweeps per step (a safeguard; the tolerance ends the sweeps first).
pub const IMPLICIT_DASHPOT_MAX_SWEEPS: u32 = 100;

/// Why a run stopped or could not start.
#[derive(Debug, Error, PartialEq)]
pub enum SimError {
    #[error(transparent)]
    Material(#[from] MaterialError),
    #[error("particles {a} and {b} came within reach at step {step}, but {source}")]
    NoContactLaw { a: usize, b: usize, step: u64, source: MaterialError },
    #[error("particle {grain} came within reach of wall '{wall}' at step {step}, but {source}")]
    NoWallLaw { grain: usize, wall: String, step: u64, source: MaterialError },
    #[error("invalid state: {0}")]
    Invalid(String),
    #[error(
        "time step {dt:e} s exceeds the critical step {critical:e} s ({mode}); choose a smaller step, or set allow_above_critical for a stability study"
    )]
    TimeStepAboveCritical { dt: f64, critical: f64, mode: String },
    #[error(
        "non-finite {quantity} of particle {particle} at step {step} (t = {time:e} s): the integration diverged; the time step {dt:e} s is {}", ratio_text(*dt_ratio, critical_mode)
    )]
    NonFinite { step: u64, time: f64, particle: usize, quantity: &'static str, dt: f64, dt_ratio: f64, critical_mode: String },
    #[error("non-finite {quantity} of wall '{wall}' at step {step} (t = {time:e} s)")]
    NonFiniteWall { step: u64, time: f64, wall: String, quantity: &'static str },
    #[error(
        "particle {particle} left the domain at step {step} (t = {time:e} s): position ({:e}, {:e}, {:e}) m is outside [{:e}, {:e}] × [{:e}, {:e}] × [{:e}, {:e}] m, speed {speed:e} m/s. It was shot out of the packing: look for a time step too large for the impact speeds (Δt is {}), or overlapping grains at the start", position[0], position[1], position[2], lo[0], hi[0], lo[1], hi[1], lo[2], hi[2], ratio_text(*dt_ratio, critical_mode)
    )]
    LeftDomain {
        step: u64,
        time: f64,
        particle: usize,
        position: [f64; 3],
        lo: [f64; 3],
        hi: [f64; 3],
        speed: f64,
        dt_ratio: f64,
        critical_mode: String,
    },
    #[error(
        "overlap of particle {particle} with {partner} at step {step} (t = {time:e} s): δ = {overlap:e} m is {fraction:.3} of the radius {radius:e} m, beyond {limit} (Hertz holds for small δ/r only). A grain passed into another or into a wall: the time step {dt:e} s ({}) is too large for the impact speed, or the scene starts with grains overlapping", ratio_text(*dt_ratio, critical_mode)
    )]
    Overlap {
        step: u64,
        time: f64,
        particle: usize,
        partner: String,
        overlap: f64,
        radius: f64,
        fraction: f64,
        limit: f64,
        dt: f64,
        dt_ratio: f64,
        critical_mode: String,
    },
    #[error(
        "energy grows without a source at step {step} (t = {time:e} s): the integration created {energy:e} J since step {window_start}, more than {factor:e}× the {supplied:e} J that interval was given; fastest particle {particle}. The time step {dt:e} s, {}, is probably above the stable limit", ratio_text(*dt_ratio, critical_mode)
    )]
    EnergyGrowth {
        step: u64,
        time: f64,
        particle: usize,
        energy: f64,
        supplied: f64,
        factor: f64,
        dt: f64,
        window_start: u64,
        dt_ratio: f64,
        critical_mode: String,
    },
}

/// "1.340 × the running critical step (normal spring grain–grain …)": how a diverged run's Δt stands to the running
/// critical step ([`Simulation::running_critical_step`], evaluated on the state the guard
/// stopped), or why that ratio is unknown.
fn ratio_text(dt_ratio: f64, critical_mode: &str) -> String {
    if dt_ratio.is_finite() {
        format!("{dt_ratio:.3} × the running critical step ({critical_mode})")
    } else {
        format!("of unknown ratio to the running critical step ({critical_mode})")
    }
}

impl SimError {
    /// The Δt-ratio fields of a guard's error (none for other errors).
    fn step_ratio_slot(&mut self) -> Option<(&mut f64, &mut String)> {
        match self {
            SimError::NonFinite { dt_ratio, critical_mode, .. }
            | SimError::LeftDomain { dt_ratio, critical_mode, .. }
            | SimError::Overlap { dt_ratio, critical_mode, .. }
            | SimError::EnergyGrowth { dt_ratio, critical_mode, .. } => Some((dt_ratio, critical_mode)),
            _ => None,
        }
    }

    /// The guard's non-finite error (its Δt ratio is stamped by [`Simulation::step`]).
    fn non_finite(step: u64, time: f64, particle: usize, quantity: &'static str, dt: f64) -> Self {
        SimError::NonFinite { step, time, particle, quantity, dt, dt_ratio: f64::NAN, critical_mode: String::new() }
    }

    /// Δt over the running critical step when the guard stopped the run (NaN for other
    /// errors, or where no limit could be evaluated).
    pub fn dt_ratio(&self) -> f64 {
        match self {
            SimError::NonFinite { dt_ratio, .. }
            | SimError::LeftDomain { dt_ratio, .. }
            | SimError::Overlap { dt_ratio, .. }
            | SimError::EnergyGrowth { dt_ratio, .. } => *dt_ratio,
            _ => f64::NAN,
        }
    }
}

/// Totals of the bond and membrane loads of one evaluation.
#[derive(Debug, Clone, Copy, Default)]
struct ExtraLoads {
    /// Elastic energy in bonds and membrane springs, J.
    elastic: f64,
    /// Power dissipated by the bond dampers, W.
    damping_power: f64,
    /// Power of the confining pressure on the membranes, W.
    external_power: f64,
    /// Elastic energy of the bonds that broke, J.
    fracture: f64,
}

/// What one grain pair gives each side.
#[derive(Debug, Clone, Copy, Default)]
struct PairOut {
    force_i: Vector3<f64>,
    torque_i: Vector3<f64>,
    torque_j: Vector3<f64>,
    friction: f64,
}

/// The j side of one pair, parked between the two force passes.
#[derive(Debug, Clone, Copy, Default)]
struct JOut {
    force: Vector3<f64>,
    torque: Vector3<f64>,
    friction: f64,
}

/// Hands out disjoint mutable sub-slices of one slice to parallel tasks. It holds the
/// slice's exclusive borrow for its lifetime, so nothing else can touch the slice meanwhile.
struct DisjointSlices<'a, T> {
    ptr: *mut T,
    len: usize,
    _borrow: std::marker::PhantomData<&'a mut [T]>,
}

// SAFETY: it is a `&mut [T]` split across threads; `range`'s contract keeps the parts disjoint.
unsafe impl<T: Send> Send for DisjointSlices<'_, T> {}
unsafe impl<T: Send> Sync for DisjointSlices<'_, T> {}

impl<'a, T> DisjointSlices<'a, T> {
    fn new(s: &'a mut [T]) -> Self {
        Self { ptr: s.as_mut_ptr(), len: s.len(), _borrow: std::marker::PhantomData }
    }

    /// # Safety
    /// No two ranges handed out and alive at the same time may overlap.
    #[allow(clippy::mut_from_ref)]
    unsafe fn range(&self, a: usize, b: usize) -> &'a mut [T] {
        assert!(a <= b && b <= self.len);
        // SAFETY: in bounds by the assert; disjointness is the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(a), b - a) }
    }

    /// Element k.
    /// # Safety
    /// No other thread may write element k meanwhile.
    #[inline(always)]
    unsafe fn get(&self, k: usize) -> T
    where
        T: Copy,
    {
        assert!(k < self.len);
        // SAFETY: in bounds by the assert; no concurrent write by the caller's contract.
        unsafe { *self.ptr.add(k) }
    }

    /// Writes element k.
    /// # Safety
    /// No other thread may read or write element k meanwhile, nor hold a range holding it.
    #[inline(always)]
    unsafe fn set(&self, k: usize, x: T) {
        assert!(k < self.len);
        // SAFETY: in bounds by the assert; exclusive by the caller's contract.
        unsafe { *self.ptr.add(k) = x }
    }
}

/// Partial sums of one chunk of contacts, and its deepest overlap.
#[derive(Debug, Clone, Copy, Default)]
struct ContactSums {
    elastic: f64,
    friction: f64,
    damping: f64,
    deepest: Deepest,
}

impl ContactSums {
    fn add(&mut self, o: &ContactSums) {
        self.elastic += o.elastic;
        self.friction += o.friction;
        self.damping += o.damping;
        if o.deepest.fraction > self.deepest.fraction {
            self.deepest = o.deepest;
        }
    }
}

/// The deepest overlap of an evaluation: δ over the smaller radius of the pair (the grain's
/// against a wall), with its contact (the first in list order on ties).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Deepest {
    fraction: f64,
    overlap: f64,
    grain: u32,
    /// The partner grain, or the wall index with `wall`.
    partner: u32,
    wall: bool,
}

/// Counters and per-stage wall-clock timers (s, cumulative) a profiler or the benchmark
/// reads. Timing never feeds back into the physics.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StepStats {
    /// Neighbour-list rebuilds so far.
    pub rebuilds: u64,
    pub kick_drift_seconds: f64,
    pub neighbour_seconds: f64,
    /// Both force passes (pairs and walls) and the closing kick.
    pub force_seconds: f64,
    /// The implicit dashpot stage.
    pub dashpot_seconds: f64,
    /// Gauss–Seidel sweeps of the implicit dashpot stage, summed over the steps.
    pub dashpot_sweeps: u64,
    /// Slabs of the implicit dashpot stage's current plan (1: a serial solve; 0: none built).
    pub dashpot_slabs: u64,
}

/// What a running simulation holds beside its [`SimState`] that its future depends on, for
/// a checkpoint ([`Simulation::checkpoint`], [`Simulation::resume`]): the neighbour lists'
/// reference (when the next rebuild comes, hence which candidate pairs the state lists), the
/// counters a summary reports, the energy guard's window and tolerance, and the domain. All
/// SI (m, J).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimCheckpoint {
    /// Positions (m) and radii (m) of the grains, and the wall positions (m), at the last
    /// neighbour rebuild.
    pub ref_position: Vec<Vector3<f64>>,
    pub ref_radius: Vec<f64>,
    pub ref_wall: Vec<Vector3<f64>>,
    /// Largest grain displacement since that rebuild, m; `None`: a rebuild is due before the
    /// next force evaluation ([`Simulation::invalidate_neighbours`]).
    pub max_displacement: Option<f64>,
    /// Largest radius growth since that rebuild, m.
    pub max_growth: f64,
    /// Neighbour rebuilds so far.
    pub rebuilds: u64,
    /// Gauss–Seidel sweeps of the implicit dashpots so far.
    pub dashpot_sweeps: u64,
    /// The run's domain, lower and upper corner, m ([`DOMAIN_PADDING`]).
    pub domain: [Vector3<f64>; 2],
    /// The ledger at the start of the guard's current window, and that step.
    pub window_start: EnergyLedger,
    pub window_step: u64,
    /// Steps per guard window.
    pub window_steps: u64,
    /// The energy guard's tolerance ([`energy_tolerance`]), dimensionless.
    pub energy_tolerance: f64,
}

/// Scratch data of a running simulation: rebuilt from the state, never saved.
struct Workspace {
    table: PairTable,
    grid: CellGrid,
    colliders: WallColliders,
    ref_position: Vec<Vector3<f64>>,
    ref_radius: Vec<f64>,
    ref_wall: Vec<Vector3<f64>>,
    max_displacement: f64,
    max_growth: f64,
    /// Velocities predicted at the end of the step (for the dashpots).
    v_end: Vec<Vector3<f64>>,
    w_end: Vec<Vector3<f64>>,
    /// The pool and the particle count from which it is used.
    pool: Option<(rayon::ThreadPool, usize)>,
    /// `pair_start[i]..pair_start[i+1]`: the list entries with first grain i.
    pair_start: Vec<u32>,
    /// `j_out[j_start[j]..j_start[j+1]]`: the j sides of the pairs whose first grain lies in
    /// another particle chunk than j, parked by the first force pass in list order (the pairs
    /// within one chunk add their j side there and then).
    j_start: Vec<u32>,
    /// Each list entry's slot in `j_out`, or [`IN_CHUNK`].
    j_slot: Vec<u32>,
    j_out: Vec<JOut>,
    /// `wall_start[g]..wall_start[g+1]`: the wall-contact entries of grain g.
    wall_start: Vec<u32>,
    /// What each wall contact gives its grain, written by the first force pass.
    wall_out: Vec<JOut>,
    /// Bond and membrane loads per grain, summed before the contact passes.
    extra_f: Vec<Vector3<f64>>,
    extra_t: Vec<Vector3<f64>>,
    bond_out: Vec<(BondLoad, Option<super::laws::bond::BreakMode>)>,
    /// The machine code of the pair loop ([`Kernels::detect`]; [`Simulation::set_kernels`]).
    kernels: Kernels,
    /// The implicit dashpot stage's order and rows, rebuilt with the neighbour lists.
    dashpot: DashpotPlan,
    /// Its stopping tolerance, sweep limit ([`Simulation::set_dashpot_tolerance`]) and
    /// relaxation ω ([`Simulation::set_dashpot_relaxation`]).
    dashpot_solve: (f64, u32, f64),
    stats: StepStats,
    /// The deepest overlap of the last force evaluation.
    deepest: Deepest,
    /// The run's domain, m ([`DOMAIN_PADDING`]).
    domain: (Vector3<f64>, Vector3<f64>),
    /// The ledger at the start of the current guard window, and that step.
    window: (EnergyLedger, u64),
    /// Steps per guard window.
    window_steps: u64,
    /// The energy guard's tolerance ([`energy_tolerance`]).
    energy_tolerance: f64,
}

/// One optional system of a run, whether it runs and why ([`Simulation::system_choices`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SystemChoice {
    pub system: String,
    pub on: bool,
    pub reason: String,
}

impl SystemChoice {
    fn on(system: &str, reason: impl Into<String>) -> Self {
        SystemChoice { system: system.into(), on: true, reason: reason.into() }
    }

    fn off(system: &str, reason: impl Into<String>) -> Self {
        SystemChoice { system: system.into(), on: false, reason: reason.into() }
    }
}

/// The thread pool, if the state is large enough to gain from it: below
/// [`PARALLEL_MIN_PARTICLES`] the fork–join latency (tens of µs per parallel region on this
/// 2-core machine) exceeds the work. Results are the same either way.
fn pool_for(pool: &Option<(rayon::ThreadPool, usize)>, particles: usize) -> Option<&rayon::ThreadPool> {
    pool.as_ref().filter(|(_, min)| particles >= *min).map(|(p, _)| p)
}

/// Read-only particle data the pair kernel needs.
#[derive(Clone, Copy)]
struct View<'a> {
    x: &'a [Vector3<f64>],
    v: &'a [Vector3<f64>],
    w: &'a [Vector3<f64>],
    v_end: &'a [Vector3<f64>],
    w_end: &'a [Vector3<f64>],
    r: &'a [f64],
    m: &'a [f64],
    /// Prescribed motions: a grain whose velocity is prescribed is infinitely heavy for its
    /// partners (m* of MODEL.md §3).
    motion: &'a [Motion],
    mat: &'a [u16],
    /// Normal dashpots left to the implicit stage ([`DashpotScheme::Implicit`]).
    implicit: bool,
    /// R* of grain–wall contacts.
    wall_radius: WallRadius,
    /// Branch lengths to the contact point.
    lever_arm: LeverArm,
    /// The periodic box, for minimum-image separations.
    image: Image,
}

/// One particle chunk's share of the first force pass: its pairs as i, in list order, with
/// their side histories (empty where a scene has none), each pair's slot in `j_out`
/// ([`IN_CHUNK`] if both grains lie in the chunk) and the chunk's first grain `p0`.
struct ChunkPairs<'a, 'b> {
    pairs: &'a mut [PairContact],
    rolling: &'a mut [RollingHistory],
    dashpot: &'a mut [DashpotHistory],
    j_slot: &'a [u32],
    j_out: &'a DisjointSlices<'b, JOut>,
    p0: usize,
}

/// Which machine code runs the pair loop ([`chunk_pairs`]): the build's baseline (x86-64: SSE2),
/// or the same source compiled for AVX2 and FMA where the CPU has them (checked at run time,
/// so one binary runs on any x86-64). Rust never contracts a·b + c into a fused multiply-add
/// by itself, so both give the same bits (`invariants::the_avx2_pair_loop_…`); the wider
/// instruction set saves register copies (three-operand forms) and packs more of nalgebra's
/// vector arithmetic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    Baseline,
    Avx2Fma,
}

/// Whether this CPU has AVX2 and FMA (always false off x86-64).
fn cpu_has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

impl Kernels {
    /// The fastest this CPU runs: `Avx2Fma` on an x86-64 with AVX2 and FMA, else `Baseline`.
    /// `SHEARLAB_KERNELS=baseline` in the environment forces the baseline (for comparisons).
    pub fn detect() -> Self {
        if std::env::var("SHEARLAB_KERNELS").is_ok_and(|v| v == "baseline") {
            return Kernels::Baseline;
        }
        if cpu_has_avx2_fma() { Kernels::Avx2Fma } else { Kernels::Baseline }
    }
}

/// The pairs of one particle chunk ([`ChunkPairs`]) into the chunk's forces `f`, torques `t`
/// and frictional dissipation `d` (the j side there and then when j lies in the chunk, else
/// parked in `j_out`); returns the chunk's energy sums. Always inlined, so that each
/// [`Kernels`] wrapper compiles it (and the contact laws inlined into it) for its own
/// instruction set.
#[inline(always)]
fn chunk_pairs(
    view: View,
    table: &PairTable,
    chunk: ChunkPairs,
    (f, t, d): (&mut [Vector3<f64>], &mut [Vector3<f64>], &mut [f64]),
    dt: f64,
) -> ContactSums {
    let ChunkPairs { pairs, rolling, dashpot, j_slot, j_out, p0 } = chunk;
    let p1 = p0 + f.len();
    let mut local = ContactSums::default();
    for (k, pc) in pairs.iter_mut().enumerate() {
        let (i, j) = (pc.i as usize - p0, pc.j as usize);
        let extras = Extras { rolling: rolling.get_mut(k), dashpot: dashpot.get_mut(k) };
        let out = eval_pair(view, table, pc, extras, dt);
        if let Some((o, s)) = &out {
            f[i] += o.force_i;
            t[i] += o.torque_i;
            d[i] += 0.5 * o.friction;
            local.add(s);
        }
        if j < p1 {
            if let Some((o, _)) = &out {
                f[j - p0] -= o.force_i;
                t[j - p0] += o.torque_j;
                d[j - p0] += 0.5 * o.friction;
            }
        } else {
            let slot = j_slot[k] as usize;
            // SAFETY: every pair has its own slot, and each pair is in one task.
            let parked = unsafe { j_out.range(slot, slot + 1) };
            parked[0] = match &out {
                Some((o, _)) => JOut { force: -o.force_i, torque: o.torque_j, friction: 0.5 * o.friction },
                None => JOut::default(),
            };
        }
    }
    local
}

/// [`chunk_pairs`] compiled for AVX2 and FMA ([`Kernels::Avx2Fma`]).
/// # Safety
/// The CPU must have AVX2 and FMA ([`Kernels::detect`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn chunk_pairs_avx2_fma(
    view: View,
    table: &PairTable,
    chunk: ChunkPairs,
    out: (&mut [Vector3<f64>], &mut [Vector3<f64>], &mut [f64]),
    dt: f64,
) -> ContactSums {
    chunk_pairs(view, table, chunk, out, dt)
}

/// One grain pair: geometry, the laws, and what each side receives. `None` if apart.
#[inline(always)]
fn eval_pair(view: View, table: &PairTable, c: &mut PairContact, extras: Extras, dt: f64) -> Option<(PairOut, ContactSums)> {
    let (i, j) = (c.i as usize, c.j as usize);
    let d = view.image.min_image(view.x[j] - view.x[i]);
    let (ri, rj) = (view.r[i], view.r[j]);
    let sum = ri + rj;
    let dist2 = d.norm_squared();
    if dist2 >= sum * sum {
        if c.state.touching {
            c.state.release();
            if let Some(r) = extras.rolling {
                *r = RollingHistory::default();
            }
            if let Some(d) = extras.dashpot {
                *d = DashpotHistory::default();
            }
        }
        return None;
    }
    let dist = dist2.sqrt();
    let n = d / dist;
    let delta = sum - dist;
    // Branch lengths by default to the middle of the overlap, so both bodies see one contact
    // point (MODEL.md §2 uses r_i n, `LeverArm::Radius`; with it a frictional pair gains
    // δ n × f_t of angular momentum per step, see the momentum test).
    let (bi, bj) = (view.lever_arm.branch(ri, delta), view.lever_arm.branch(rj, delta));
    let (ui, uj) = (view.lever_arm.velocity_branch(ri, delta), view.lever_arm.velocity_branch(rj, delta));
    let k = ContactKinematics {
        n,
        delta,
        r_star: ri * rj / sum,
        m_star: pair_effective_mass(&view.motion[i], view.m[i], &view.motion[j], view.m[j], &n),
        // (4.6) in kinematically exact form: v_c = v_i − v_j + (b_i ω_i + b_j ω_j) × n.
        v_c: view.v[i] - view.v[j] + (view.w[i] * ui + view.w[j] * uj).cross(&n),
        v_c_end: view.v_end[i] - view.v_end[j] + (view.w_end[i] * ui + view.w_end[j] * uj).cross(&n),
        omega_rel: view.w[i] - view.w[j],
        omega_rel_end: view.w_end[i] - view.w_end[j],
    };
    let p = table.get(view.mat[i], view.mat[j]);
    let resp = evaluate(p, &k, &mut c.state, extras, dt, view.implicit);
    let arm = n.cross(&resp.tangential);
    let out = PairOut { force_i: resp.force, torque_i: arm * bi + resp.moment, torque_j: arm * bj - resp.moment, friction: resp.friction };
    let deepest = Deepest { fraction: delta / ri.min(rj), overlap: delta, grain: c.i, partner: c.j, wall: false };
    Some((out, ContactSums { elastic: resp.energy, friction: resp.friction, damping: resp.damping, deepest }))
}

/// One grain–wall contact: the wall is a partner of infinite mass, m* = m_i, and by default of
/// infinite radius, R* = r_i (MODEL.md §2; [`WallRadius`]). Returns what the grain receives;
/// `None` if apart.
#[inline(always)]
fn eval_wall(
    view: View,
    table: &PairTable,
    colliders: &WallColliders,
    walls: &[Wall],
    c: &mut WallContact,
    dt: f64,
) -> Option<(JOut, ContactSums)> {
    let (a, k) = (c.grain as usize, c.wall as usize);
    let hit = colliders.query(k, &view.x[a], view.r[a], 0.0).filter(|h| h.overlap > 0.0);
    let Some(hit) = hit else {
        if c.state.touching {
            c.release();
        }
        return None;
    };
    let wall = &walls[k];
    let n = hit.normal;
    let b = view.lever_arm.wall_branch(view.r[a], hit.overlap);
    let u = view.lever_arm.velocity_branch(view.r[a], hit.overlap);
    let kin = ContactKinematics {
        n,
        delta: hit.overlap,
        r_star: view.wall_radius.r_star(view.r[a]),
        m_star: view.m[a],
        v_c: view.v[a] - wall.velocity + (view.w[a] * u).cross(&n),
        v_c_end: view.v_end[a] - wall.velocity + (view.w_end[a] * u).cross(&n),
        omega_rel: view.w[a],
        omega_rel_end: view.w_end[a],
    };
    let extras = Extras { rolling: Some(&mut c.rolling), dashpot: Some(&mut c.dashpot) };
    let resp = evaluate(table.get(view.mat[a], wall.material), &kin, &mut c.state, extras, dt, view.implicit);
    let out = JOut { force: resp.force, torque: n.cross(&resp.tangential) * b + resp.moment, friction: resp.friction };
    let deepest = Deepest { fraction: hit.overlap / view.r[a], overlap: hit.overlap, grain: c.grain, partner: c.wall as u32, wall: true };
    Some((out, ContactSums { elastic: resp.energy, friction: resp.friction, damping: resp.damping, deepest }))
}

/// The unit quaternion of the rotation vector `rot` (angle |rot|, rad), exp(rot/2). For the
/// small angles of one time step the series of cos and sin/x to fourth order is exact to
/// round-off (error < θ⁶/46080 ≈ 2e-23 at θ = 1e-3) and avoids the trigonometric calls.
#[inline]
fn rotation_quaternion(rot: &Vector3<f64>) -> nalgebra::Quaternion<f64> {
    let t2 = rot.norm_squared();
    if t2 < 1e-6 {
        let h2 = 0.25 * t2; // (θ/2)²
        let c = 1.0 - h2 / 2.0 + h2 * h2 / 24.0;
        let s = 0.5 * (1.0 - h2 / 6.0 + h2 * h2 / 120.0); // sin(θ/2)/θ
        nalgebra::Quaternion::new(c, rot.x * s, rot.y * s, rot.z * s)
    } else {
        UnitQuaternion::from_scaled_axis(*rot).into_inner()
    }
}

/// The kick–drift half of velocity Verlet over one chunk of particles. Returns the largest
/// displacement and radius growth since the last neighbour build.
#[allow(clippy::too_many_arguments)]
fn kick_drift_chunk(
    dt: f64,
    x: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    q: &mut [UnitQuaternion<f64>],
    w: &mut [Vector3<f64>],
    phi: &mut [Vector3<f64>],
    (v_end, w_end): (&mut [Vector3<f64>], &mut [Vector3<f64>]),
    f: &[Vector3<f64>],
    t: &[Vector3<f64>],
    m: &[f64],
    inertia: &[f64],
    motion: &[Motion],
    r: &[f64],
    x_ref: &[Vector3<f64>],
    r_ref: &[f64],
) -> (f64, f64) {
    let half = 0.5 * dt;
    let mut max_d2 = 0.0f64;
    let mut max_growth = 0.0f64;
    for a in 0..x.len() {
        (v[a], v_end[a]) = match (motion[a].velocity, motion[a].along) {
            (Some(vp), _) => (vp, vp),
            (None, None) => {
                let kick = f[a] * (half / m[a]);
                (v[a] + kick, v[a] + kick * 2.0)
            }
            // Prescribed along one axis: the force moves the grain across it only.
            (None, Some(al)) => {
                let kick = al.across(f[a]) * (half / m[a]);
                (al.impose(v[a] + kick), al.impose(v[a] + kick * 2.0))
            }
        };
        (w[a], w_end[a]) = match motion[a].angular_velocity {
            Some(wp) => (wp, wp),
            None => {
                let kick = t[a] * (half / inertia[a]);
                (w[a] + kick, w[a] + kick * 2.0)
            }
        };
        x[a] += v[a] * dt;
        let rot = w[a] * dt;
        phi[a] += rot;
        if rot != Vector3::zeros() {
            q[a] = UnitQuaternion::new_normalize(rotation_quaternion(&rot) * q[a].into_inner());
        }
        max_d2 = max_d2.max((x[a] - x_ref[a]).norm_squared());
        max_growth = max_growth.max(r[a] - r_ref[a]);
    }
    (max_d2.sqrt(), max_growth)
}

/// One touching contact in the implicit dashpot stage.
#[derive(Debug, Clone, Copy, Default)]
struct DashpotRow {
    i: u32,
    /// The partner grain, or [`WALL_PARTNER`] for a wall moving at `wall_velocity`.
    j: u32,
    /// Index of the contact in `pairs` (grain partner) or `wall_contacts` (wall).
    contact: u32,
    /// Unit normal from i towards the partner.
    n: Vector3<f64>,
    wall_velocity: Vector3<f64>,
    /// 1/m_i and 1/m_j along `n`, 1/kg (0 for prescribed motion and walls;
    /// [`Motion::inverse_mass_along`]).
    inv_i: f64,
    inv_j: f64,
    /// Bit 0: i is prescribed along one axis only ([`crate::dem::Along`]), bit 1: j is; such a
    /// body yields across its axis, and its drive takes the impulse's component along it.
    along: u8,
    /// Δt D_n, kg.
    h_damping: f64,
    /// 1/(1 + Δt D_n (1/m_i + 1/m_j)).
    gain: f64,
    /// −Δt f_elastic, N·s: the smallest impulse that leaves the contact pushing.
    floor: f64,
    /// The dashpot impulse P so far, N·s (positive: repulsive).
    impulse: f64,
    /// The last step's impulse, N·s: the first guess (warm start).
    warm: f64,
}

const WALL_PARTNER: u32 = u32::MAX;

/// `Workspace::j_slot` of a pair whose two grains lie in one particle chunk.
const IN_CHUNK: u32 = u32::MAX;

/// At most this many slabs split the grains for the implicit dashpot solve
/// ([`DashpotPlan`]); a power of two, so that each phase's slabs share out evenly among 2, 4
/// or 8 threads.
const DASHPOT_MAX_SLABS: usize = 16;
/// At least this many grains per slab: under 4 × this (1 024 grains) one slab, a serial solve,
/// where a parallel region costs more than a sweep.
const DASHPOT_MIN_SLAB_GRAINS: usize = 256;
/// Histogram bins per slab (of the largest count) that cut the grains into slabs of nearly
/// equal counts ([`dashpot_plan`]).
const DASHPOT_SLAB_BINS: usize = 64;

/// One candidate contact of the implicit dashpot solve: grain `i`, partner `j` (or
/// [`WALL_PARTNER`]) and its index in `pairs` or `wall_contacts`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct DashpotKey {
    i: u32,
    j: u32,
    contact: u32,
}

/// The implicit dashpot solve's order, built once per neighbour rebuild from the candidate
/// lists and the positions at that rebuild (the checkpoint's reference: a resumed run builds
/// the same plan). The grains are cut into `slabs` slabs of nearly equal grain counts along
/// the longest axis of the packing; every candidate contact belongs to the lower slab of its
/// two grains (a wall contact to its grain's; across a periodic seam, to the last slab), and
/// every candidate joins two grains of the same or of adjacent slabs (checked; if not, the
/// slab count halves, down to one slab). So the contacts of the even slabs share no grain
/// across slabs, nor those of the odd ones: a sweep runs the even slabs in parallel, then
/// the odd ones, each slab in list order, whatever the thread count.
#[derive(Debug, Default)]
struct DashpotPlan {
    /// Whether the candidate lists changed since the plan was built.
    stale: bool,
    slabs: usize,
    /// The candidates, slab by slab, each slab in list order (pairs, then wall contacts).
    keys: Vec<DashpotKey>,
    /// `keys[start[s]..start[s + 1]]`: slab s.
    start: Vec<usize>,
    /// The two phases of a sweep ([`dashpot_phases`]).
    phases: [Vec<usize>; 2],
    /// Each step: slab s's touching, damped contacts at `rows[start[s]..start[s] + active[s]]`.
    rows: Vec<DashpotRow>,
    active: Vec<usize>,
    /// One phase's per-slab sums (reused, so a sweep allocates nothing).
    sums: Vec<SlabSums>,
}

/// The even slabs, then the odd ones: the two phases of a sweep.
fn dashpot_phases(slabs: usize) -> [Vec<usize>; 2] {
    [(0..slabs).step_by(2).collect(), (1..slabs).step_by(2).collect()]
}

/// Cuts the grains at positions `x` into slabs for the contacts `pairs` and `walls`
/// ([`DashpotPlan`]); returns the slab count, the keys slab by slab and the slab starts.
fn dashpot_plan(pairs: &[PairContact], walls: &[WallContact], x: &[Vector3<f64>]) -> (usize, Vec<DashpotKey>, Vec<usize>) {
    let n = x.len();
    let mut slabs = 1;
    while slabs * 2 <= DASHPOT_MAX_SLABS && slabs * 2 * DASHPOT_MIN_SLAB_GRAINS <= n {
        slabs *= 2;
    }
    let mut slab_of = vec![0u32; n];
    if slabs >= 4 {
        let (lo, hi) =
            x.iter().fold((Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY)), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
        let axis = (hi - lo).imax();
        // Equal grain counts per slab without a sort (the plan is rebuilt with every list): a
        // histogram of DASHPOT_SLAB_BINS bins per slab along the axis; a bin goes to the slab
        // of its middle grain's rank, so the slabs are contiguous along the axis.
        let bins = DASHPOT_SLAB_BINS * DASHPOT_MAX_SLABS;
        let scale = if hi[axis] > lo[axis] { bins as f64 / (hi[axis] - lo[axis]) } else { 0.0 };
        let bin_of: Vec<u32> = x.iter().map(|p| (((p[axis] - lo[axis]) * scale) as usize).min(bins - 1) as u32).collect();
        let mut below = vec![0usize; bins + 1];
        for &b in &bin_of {
            below[b as usize + 1] += 1;
        }
        for b in 0..bins {
            below[b + 1] += below[b];
        }
        while slabs >= 4 {
            let slab_of_bin: Vec<u32> = (0..bins).map(|b| (((below[b] + below[b + 1]) / 2) * slabs / n) as u32).collect();
            for (g, &b) in bin_of.iter().enumerate() {
                slab_of[g] = slab_of_bin[b as usize];
            }
            let last = slabs as u32 - 1;
            let adjacent = |a: u32, b: u32| a.abs_diff(b) <= 1 || a.min(b) == 0 && a.max(b) == last;
            if pairs.iter().all(|c| adjacent(slab_of[c.i as usize], slab_of[c.j as usize])) {
                break;
            }
            slabs /= 2;
        }
        if slabs < 4 {
            slabs = 1;
            slab_of.fill(0);
        }
    }
    let last = slabs as u32 - 1;
    let owner = |a: u32, b: u32| if a.min(b) == 0 && a.max(b) == last && last > 1 { last } else { a.min(b) };
    let keys: Vec<(u32, DashpotKey)> = pairs
        .iter()
        .enumerate()
        .map(|(k, c)| (owner(slab_of[c.i as usize], slab_of[c.j as usize]), DashpotKey { i: c.i, j: c.j, contact: k as u32 }))
        .chain(
            walls
                .iter()
                .enumerate()
                .map(|(k, c)| (slab_of[c.grain as usize], DashpotKey { i: c.grain, j: WALL_PARTNER, contact: k as u32 })),
        )
        .collect();
    let mut start = vec![0usize; slabs + 1];
    for (s, _) in &keys {
        start[*s as usize + 1] += 1;
    }
    for s in 0..slabs {
        start[s + 1] += start[s];
    }
    let mut fill = start.clone();
    let mut sorted = vec![DashpotKey { i: 0, j: 0, contact: 0 }; keys.len()];
    for (s, k) in keys {
        sorted[fill[s as usize]] = k;
        fill[s as usize] += 1;
    }
    (slabs, sorted, start)
}

/// What one slab's pass did: energy sums (J) and the largest impulse and impulse change (N·s).
#[derive(Debug, Clone, Copy, Default)]
struct SlabSums {
    kinetic_change: f64,
    external_work: f64,
    largest: f64,
    largest_change: f64,
}

/// What the implicit dashpot stage did to the energy account, J.
struct DashpotStage {
    /// Change of kinetic energy of the free grains (≤ 0 when only grains touch).
    kinetic_change: f64,
    /// Work of the walls and prescribed motions on the grains through the dashpots.
    external_work: f64,
    sweeps: u32,
}

/// The implicit normal dashpots ([`DashpotScheme::Implicit`], MODEL.md §8): after the closing
/// kick, finds the impulses P_c = Δt D_n δ̇_c with δ̇_c = n·(v_i − v_j) taken *after* all
/// impulses (backward Euler over the step), subject to P_c ≥ −Δt f_elastic (the no-pull clamp
/// of MODEL.md §3, now a constraint of the solve). The exact update of one contact,
///   P_c ← max(floor, Δt D_n (δ̇_c + P_c (1/m_i + 1/m_j)) / (1 + Δt D_n (1/m_i + 1/m_j))),
/// is the backward-Euler step of that pair alone. The solution of the whole system is
/// v⁺ = (M + Δt C)⁻¹ M v with C ⪰ 0, a contraction in kinetic energy for any D_n Δt/m*, so the
/// time step is left to the springs.
///
/// The solve is projected SOR (relaxation `omega`, default [`IMPLICIT_DASHPOT_RELAXATION`]),
/// started from the last step's impulses, in the order of the `plan` ([`DashpotPlan`]): the
/// even slabs, then the odd ones, each slab's contacts in list order. The slabs of one phase
/// share no grain, so running them at once (on `pool`) gives the same updates as running
/// them one after another: each sweep *is* a serial Gauss–Seidel sweep in that fixed
/// permuted order, and projected SOR converges for any fixed order and 0 < ω < 2 (the system
/// M + Δt C is symmetric positive definite, the constraints are bounds). The energy sums are
/// summed per slab, and the slabs' sums in slab order, so the result is the same bits on any
/// number of threads, with or without the pool.
///
/// The impulses go into the velocities, the stored normal forces (f_n = f_elastic + P/Δt,
/// read by the homogenisation), the wall reactions and the forces of prescribed grains (what
/// a loading layer or a clamped membrane row measures); the energy they remove is counted as
/// damping, exactly (kinetic energy change plus the work of walls and drives, update by
/// update).
fn implicit_dashpot_stage(
    st: &mut SimState,
    plan: &mut DashpotPlan,
    ref_position: &[Vector3<f64>],
    (tolerance, max_sweeps, omega): (f64, u32, f64),
    pool: Option<&rayon::ThreadPool>,
    dt: f64,
) -> DashpotStage {
    if plan.stale {
        (plan.slabs, plan.keys, plan.start) = dashpot_plan(&st.pairs, &st.wall_contacts, ref_position);
        plan.rows.clear();
        plan.rows.resize(plan.keys.len(), DashpotRow::default());
        plan.active = vec![0; plan.slabs];
        plan.phases = dashpot_phases(plan.slabs);
        plan.stale = false;
    }
    let parallel = pool.is_some() && plan.slabs > 1;
    let solve = |st: &mut SimState, plan: &mut DashpotPlan| -> DashpotStage {
        let DashpotPlan { slabs, keys, start, phases, rows, active, sums: phase_sums, .. } = plan;
        let (slabs, keys, start) = (*slabs, &keys[..], &start[..]);
        // Runs `f` on each slab of `list`, in parallel or in order, into `out` in list order.
        let each = |list: &[usize], f: &(dyn Fn(usize) -> SlabSums + Sync), out: &mut Vec<SlabSums>| {
            if parallel {
                list.par_iter().map(|&s| f(s)).collect_into_vec(out);
            } else {
                out.clear();
                out.extend(list.iter().map(|&s| f(s)));
            }
        };
        // This step's rows: the touching, damped candidates, slab by slab.
        {
            let p = &st.particles;
            let (pairs, pair_dashpot, wall_contacts, walls) = (&st.pairs, &st.pair_dashpot, &st.wall_contacts, &st.walls);
            let out = DisjointSlices::new(rows);
            let fill = |s: usize| -> usize {
                // SAFETY: slab s's range, handed to this call only.
                let rows = unsafe { out.range(start[s], start[s + 1]) };
                let mut m = 0;
                for key in &keys[start[s]..start[s + 1]] {
                    let (c, d, wall_velocity) = if key.j == WALL_PARTNER {
                        let w = &wall_contacts[key.contact as usize];
                        (&w.state, &w.dashpot, walls[w.wall as usize].velocity)
                    } else {
                        (&pairs[key.contact as usize].state, &pair_dashpot[key.contact as usize], Vector3::zeros())
                    };
                    if !(c.touching && d.damping_coefficient > 0.0) {
                        continue;
                    }
                    let (i, j) = (key.i, key.j);
                    let h_damping = dt * d.damping_coefficient;
                    let inv = |k: u32| p.motion[k as usize].inverse_mass_along(p.mass[k as usize], &d.normal);
                    let (inv_i, inv_j) = (inv(i), if j == WALL_PARTNER { 0.0 } else { inv(j) });
                    let along = |k: u32| k != WALL_PARTNER && p.motion[k as usize].along().is_some();
                    rows[m] = DashpotRow {
                        i,
                        j,
                        contact: key.contact,
                        n: d.normal,
                        wall_velocity,
                        inv_i,
                        inv_j,
                        along: along(i) as u8 | (along(j) as u8) << 1,
                        h_damping,
                        gain: 1.0 / (1.0 + h_damping * (inv_i + inv_j)),
                        floor: -dt * c.normal_force,
                        impulse: 0.0,
                        warm: dt * d.damper_force,
                    };
                    m += 1;
                }
                m
            };
            if parallel {
                active.par_iter_mut().enumerate().for_each(|(s, m)| *m = fill(s));
            } else {
                active.iter_mut().enumerate().for_each(|(s, m)| *m = fill(s));
            }
        }
        let (mut kinetic_change, mut external_work) = (0.0, 0.0);
        let mut sweeps = 0;
        let Particles { velocity, motion, mass, force, .. } = &mut st.particles;
        let (motion, mass) = (&*motion, &*mass);
        {
            let v = DisjointSlices::new(velocity);
            let rows = DisjointSlices::new(rows);
            let active = &active[..];
            // One pass over slab s: the warm start (`warm`) or one SOR sweep.
            let pass = |s: usize, warm: bool| -> SlabSums {
                // SAFETY: slab s's rows, handed to this call only; the grains of its rows are
                // touched by no other slab of its phase ([`dashpot_plan`]), and the phases run
                // one after the other.
                let rows = unsafe { rows.range(start[s], start[s] + active[s]) };
                let mut sums = SlabSums::default();
                for r in rows.iter_mut() {
                    let (i, j) = (r.i as usize, r.j as usize);
                    // SAFETY (every get and set below): i and j are grains of slab s's rows.
                    let vi = unsafe { v.get(i) };
                    let vj = if r.j == WALL_PARTNER { r.wall_velocity } else { unsafe { v.get(j) } };
                    let target = if warm {
                        r.warm.max(r.floor)
                    } else {
                        let free_rate = r.n.dot(&(vi - vj)) + r.impulse * (r.inv_i + r.inv_j);
                        let exact = r.h_damping * free_rate * r.gain;
                        (r.impulse + omega * (exact - r.impulse)).max(r.floor)
                    };
                    let dp = target - r.impulse;
                    sums.largest = sums.largest.max(target.abs());
                    sums.largest_change = sums.largest_change.max(dp.abs());
                    if dp == 0.0 {
                        continue;
                    }
                    let (ni, nj) = (r.n.dot(&vi), r.n.dot(&vj));
                    r.impulse = target;
                    // i receives −dP n, the partner +dP n. A prescribed body keeps its velocity:
                    // its drive supplies the opposite impulse and does the work. One prescribed
                    // along an axis a moves across it, along n⊥ = n − a(a·n) (n·n⊥ = 1 − (a·n)²,
                    // so n·Δv = ∓dP inv as for a free body), and its drive takes the rest,
                    // ±dP (n − n⊥).
                    if r.along & 1 != 0 {
                        let nt = motion[i].along().map_or(r.n, |a| a.across(r.n));
                        let nti = nt.dot(&vi);
                        unsafe { v.set(i, vi - nt * (dp / mass[i])) };
                        sums.kinetic_change += dp * (0.5 * dp * r.inv_i - nti);
                        sums.external_work += dp * (ni - nti);
                    } else if r.inv_i > 0.0 {
                        unsafe { v.set(i, vi - r.n * (dp * r.inv_i)) };
                        sums.kinetic_change += dp * (0.5 * dp * r.inv_i - ni);
                    } else {
                        sums.external_work += dp * ni;
                    }
                    if r.along & 2 != 0 {
                        let nt = motion[j].along().map_or(r.n, |a| a.across(r.n));
                        let ntj = nt.dot(&vj);
                        unsafe { v.set(j, vj + nt * (dp / mass[j])) };
                        sums.kinetic_change += dp * (0.5 * dp * r.inv_j + ntj);
                        sums.external_work -= dp * (nj - ntj);
                    } else if r.inv_j > 0.0 {
                        unsafe { v.set(j, vj + r.n * (dp * r.inv_j)) };
                        sums.kinetic_change += dp * (0.5 * dp * r.inv_j + nj);
                    } else {
                        sums.external_work -= dp * nj;
                    }
                }
                sums
            };
            // Warm start: the last step's impulses (the dashpot forces change little from step
            // to step); then the sweeps.
            let warm_pass = |s: usize| pass(s, true);
            let sweep_pass = |s: usize| pass(s, false);
            for phase in phases.iter() {
                each(phase, &warm_pass, phase_sums);
                for x in phase_sums.iter() {
                    kinetic_change += x.kinetic_change;
                    external_work += x.external_work;
                }
            }
            while sweeps < max_sweeps {
                sweeps += 1;
                let (mut largest, mut largest_change) = (0.0f64, 0.0f64);
                for phase in phases.iter() {
                    each(phase, &sweep_pass, phase_sums);
                    for x in phase_sums.iter() {
                        kinetic_change += x.kinetic_change;
                        external_work += x.external_work;
                        largest = largest.max(x.largest);
                        largest_change = largest_change.max(x.largest_change);
                    }
                }
                if largest_change <= tolerance * largest {
                    break;
                }
            }
        }
        for s in 0..slabs {
            for r in &rows[start[s]..start[s] + active[s]] {
                let f = r.impulse / dt;
                let (i, j) = (r.i as usize, r.j as usize);
                let (c, d) = if r.j == WALL_PARTNER {
                    let w = &mut st.wall_contacts[r.contact as usize];
                    (&mut w.state, &mut w.dashpot)
                } else {
                    (&mut st.pairs[r.contact as usize].state, &mut st.pair_dashpot[r.contact as usize])
                };
                d.damper_force = f;
                c.normal_force = (c.normal_force + f).max(0.0);
                // What the drives take (their reactions): the whole force, or its part along the axis.
                let driven = |k: usize| motion[k].along().map_or(r.n, |a| r.n - a.across(r.n));
                if r.along & 1 != 0 || r.inv_i == 0.0 {
                    force[i] -= driven(i) * f;
                }
                if r.j == WALL_PARTNER {
                    st.walls[st.wall_contacts[r.contact as usize].wall as usize].force += r.n * f;
                } else if r.along & 2 != 0 || r.inv_j == 0.0 {
                    force[j] += driven(j) * f;
                }
            }
        }
        DashpotStage { kinetic_change, external_work, sweeps }
    };
    match pool {
        Some(pool) if parallel => pool.install(|| solve(st, plan)),
        _ => solve(st, plan),
    }
}

/// A running simulation: the state and the workspace that steps it.
pub struct Simulation {
    /// The saved state. Change particle radii or positions through it only between steps,
    /// and call [`Simulation::invalidate_neighbours`] afterwards.
    pub state: SimState,
    ws: Workspace,
}

impl Simulation {
    /// Validates `state`, mixes the materials, checks the time step against the critical step
    /// and evaluates the initial forces. `threads` = 1 runs on the calling thread.
    pub fn new(state: SimState, threads: usize) -> Result<Self, SimError> {
        let table = admit(&state, threads)?;
        let mut sim = Simulation::new_unstarted(state, table, threads)?;
        sim.rebuild_neighbours()?;
        sim.ws.v_end.clone_from(&sim.state.particles.velocity);
        sim.ws.w_end.clone_from(&sim.state.particles.angular_velocity);
        if sim.state.step == 0 {
            // Forces at t = 0 without advancing any history (a resumed state has its own).
            sim.state.energy.kinetic = sim.forces_and_kick(0.0, false)[0];
            sim.state.energy.initial = sim.state.energy.mechanical();
        }
        sim.ws.window = (sim.state.energy.clone(), sim.state.step);
        Ok(sim)
    }

    /// The simulation of a validated `state` under `table`, with an empty workspace: no
    /// neighbour lists, no forces evaluated ([`Simulation::new`] and [`Simulation::resume`]
    /// finish it).
    fn new_unstarted(state: SimState, table: PairTable, threads: usize) -> Result<Self, SimError> {
        let pool = if threads > 1 {
            let pool =
                rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| SimError::Invalid(format!("thread pool: {e}")))?;
            Some((pool, PARALLEL_MIN_PARTICLES))
        } else {
            None
        };
        let colliders = WallColliders::new(&state.walls);
        let domain = domain_of(&state);
        let energy_tolerance = (energy_tolerance(critical_time_step(&state, &table).smallest().map(|c| state.dt / c.dt))
            + mindlin_unbooked_share(&state, &table))
        .min(ENERGY_GROWTH_FACTOR);
        Ok(Simulation {
            state,
            ws: Workspace {
                table,
                grid: CellGrid::default(),
                colliders,
                ref_position: vec![],
                ref_radius: vec![],
                ref_wall: vec![],
                max_displacement: 0.0,
                max_growth: 0.0,
                v_end: vec![],
                w_end: vec![],
                pool,
                pair_start: vec![],
                j_start: vec![],
                j_slot: vec![],
                j_out: vec![],
                wall_start: vec![],
                wall_out: vec![],
                extra_f: vec![],
                extra_t: vec![],
                bond_out: vec![],
                kernels: Kernels::detect(),
                dashpot: DashpotPlan { stale: true, ..DashpotPlan::default() },
                dashpot_solve: (IMPLICIT_DASHPOT_TOLERANCE, IMPLICIT_DASHPOT_MAX_SWEEPS, IMPLICIT_DASHPOT_RELAXATION),
                stats: StepStats::default(),
                deepest: Deepest::default(),
                domain,
                window: (EnergyLedger::default(), 0),
                window_steps: DEFAULT_GUARD_WINDOW_STEPS,
                energy_tolerance,
            },
        })
    }

    /// What this simulation needs beside its state to go on bit for bit from here
    /// ([`SimCheckpoint`]); with the state, [`Simulation::resume`] continues it.
    pub fn checkpoint(&self) -> SimCheckpoint {
        let ws = &self.ws;
        SimCheckpoint {
            ref_position: ws.ref_position.clone(),
            ref_radius: ws.ref_radius.clone(),
            ref_wall: ws.ref_wall.clone(),
            max_displacement: Some(ws.max_displacement).filter(|d| d.is_finite()),
            max_growth: ws.max_growth,
            rebuilds: ws.stats.rebuilds,
            dashpot_sweeps: ws.stats.dashpot_sweeps,
            domain: [ws.domain.0, ws.domain.1],
            window_start: ws.window.0.clone(),
            window_step: ws.window.1,
            window_steps: ws.window_steps,
            energy_tolerance: ws.energy_tolerance,
        }
    }

    /// Continues a simulation from `state` and its [`SimCheckpoint`] (both taken at the same
    /// step by [`Simulation::checkpoint`]): the neighbour lists are the state's own candidate
    /// lists with their reference positions, so the next rebuild comes at the step it would
    /// have come at, and the guard's window, tolerance and domain are the run's. The steps that
    /// follow equal those of the uninterrupted run bit for bit, on any thread count. The state
    /// is validated ([`validate_state`]) and the checkpoint checked against it.
    pub fn resume(state: SimState, checkpoint: SimCheckpoint, threads: usize) -> Result<Self, SimError> {
        let table = admit(&state, threads)?;
        let c = checkpoint;
        let n = state.particles.len();
        let bad = |s: String| Err(SimError::Invalid(format!("checkpoint: {s}")));
        if c.ref_position.len() != n || c.ref_radius.len() != n || c.ref_wall.len() != state.walls.len() {
            return bad(format!(
                "neighbour reference of {} positions, {} radii and {} walls for a state of {n} particles and {} walls",
                c.ref_position.len(),
                c.ref_radius.len(),
                c.ref_wall.len(),
                state.walls.len()
            ));
        }
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        if !(c.ref_position.iter().chain(&c.ref_wall).chain(&c.domain).all(finite)
            && c.ref_radius.iter().all(|r| r.is_finite())
            && c.max_displacement.is_none_or(|d| d >= 0.0 && d.is_finite())
            && c.max_growth.is_finite()
            && c.energy_tolerance.is_finite()
            && c.energy_tolerance > 0.0)
        {
            return bad("a non-finite or negative neighbour reference, domain or guard tolerance".into());
        }
        if !state.pairs.windows(2).all(|w| (w[0].i, w[0].j) < (w[1].i, w[1].j))
            || !state.wall_contacts.windows(2).all(|w| (w[0].grain, w[0].wall) < (w[1].grain, w[1].wall))
        {
            return bad("the state's contact lists are not sorted".into());
        }
        if c.window_step > state.step {
            return bad(format!("guard window starts at step {} after the state's step {}", c.window_step, state.step));
        }
        for pc in &state.pairs {
            pair_law(&table, &state, pc.i as usize, pc.j as usize)?;
        }
        for wc in &state.wall_contacts {
            wall_law(&table, &state, wc.grain as usize, wc.wall as usize)?;
        }
        let mut sim = Simulation::new_unstarted(state, table, threads)?;
        let ws = &mut sim.ws;
        ws.ref_position = c.ref_position;
        ws.ref_radius = c.ref_radius;
        ws.ref_wall = c.ref_wall;
        ws.max_displacement = c.max_displacement.unwrap_or(f64::INFINITY);
        ws.max_growth = c.max_growth;
        ws.stats.rebuilds = c.rebuilds;
        ws.stats.dashpot_sweeps = c.dashpot_sweeps;
        ws.domain = (c.domain[0], c.domain[1]);
        ws.window = (c.window_start, c.window_step);
        ws.window_steps = c.window_steps.max(GUARD_MIN_WINDOW_STEPS);
        ws.energy_tolerance = c.energy_tolerance;
        index_lists(&sim.state, &mut sim.ws);
        sim.ws.v_end.clone_from(&sim.state.particles.velocity);
        sim.ws.w_end.clone_from(&sim.state.particles.angular_velocity);
        Ok(sim)
    }

    /// Sets the guard window to `steps` steps (at least [`GUARD_MIN_WINDOW_STEPS`]): the
    /// energy created within each window is checked against what that window was given. The
    /// runner sets it to the output interval; the default is [`DEFAULT_GUARD_WINDOW_STEPS`].
    pub fn set_guard_window(&mut self, steps: u64) {
        self.ws.window_steps = steps.max(GUARD_MIN_WINDOW_STEPS);
    }

    /// The energy guard's tolerance of this run ([`energy_tolerance`] at its Δt/Δt_c).
    pub fn energy_tolerance(&self) -> f64 {
        self.ws.energy_tolerance
    }

    /// The run's domain (lower and upper corner, m; see [`DOMAIN_PADDING`]).
    pub fn domain(&self) -> (Vector3<f64>, Vector3<f64>) {
        self.ws.domain
    }

    /// Replaces the materials as [`Simulation::set_materials`] does, unless the time step is
    /// then above the new critical one ([`check_time_step`]); on that error nothing changes.
    pub fn try_set_materials(&mut self, materials: Vec<Material>) -> Result<(), SimError> {
        let old = std::mem::replace(&mut self.state.materials, materials);
        let table = PairTable::build(&self.state.materials);
        if let Err(e) = check_time_step(&self.state, &table) {
            self.state.materials = old;
            return Err(e);
        }
        self.ws.table = table;
        Ok(())
    }

    /// The critical time steps of the current state.
    pub fn critical_time_step(&self) -> CriticalStep {
        critical_time_step(&self.state, &self.ws.table)
    }

    /// The stability limit of the contact network as it is now
    /// ([`super::timestep::network_limit`]): the running estimate, which grows stricter as
    /// overlaps (Hertz) and coordination grow. Costs one pass over the touching contacts.
    pub fn network_limit(&self) -> Option<StepLimit> {
        super::timestep::network_limit(&self.state, &self.ws.table, |g, w| self.wall_overlap(g, w))
    }

    /// The stability limit from the network's fastest mode ([`super::timestep::modes_limit`]:
    /// Lanczos on the tangent stiffness). Costs [`super::modes::LANCZOS_STEPS`] matrix-free
    /// products over the touching contacts, bonds and springs.
    pub fn modes_limit(&self) -> Option<StepLimit> {
        super::timestep::modes_limit(&self.state, &self.ws.table, |g, w| self.wall_hit(g, w))
    }

    /// The running critical step: the smallest of the set-up estimate's limits
    /// ([`Self::critical_time_step`], which also holds bonds, membranes and the Rayleigh step)
    /// and [`Self::network_limit`].
    pub fn running_critical_step(&self) -> Option<StepLimit> {
        let setup = self.critical_time_step().smallest();
        let network = match self.state.step_estimate {
            StepEstimate::Bound => self.network_limit(),
            StepEstimate::Modes => self.modes_limit(),
        };
        match (setup, network) {
            (Some(a), Some(b)) => Some(if b.dt < a.dt { b } else { a }),
            (a, b) => a.or(b),
        }
    }

    /// `time_step: Auto(safety)` (MODEL.md §8): Δt set to `safety` × [`Self::running_critical_step`]
    /// from the state now; with `None` (a fixed step) nothing changes. Returns Δt over the running
    /// critical step before the change (0 without an estimate). Drivers call it at output rows
    /// (deterministic).
    pub fn follow_running_step(&mut self, safety: Option<f64>) -> f64 {
        let Some(limit) = self.running_critical_step() else { return 0.0 };
        let ratio = self.state.dt / limit.dt;
        if let Some(safety) = safety {
            self.state.dt = safety * limit.dt;
        }
        ratio
    }

    /// Between rows, every [`AUTO_STEP_CHECK_STEPS`]-th step (by the step count, so a resumed
    /// run checks where the uninterrupted one did): [`Self::lower_step_to_running_limit`]. A
    /// packing densifying under confinement lowers its limit by 20 % within one row of
    /// `rolling_cs0_small` (1 ms, 11 000 steps), which put the step at 1.13 × the limit by the
    /// next row when it followed at rows only.
    pub fn check_step_against_running_limit(&mut self, safety: Option<f64>) {
        if safety.is_some() && self.state.step % AUTO_STEP_CHECK_STEPS == 0 {
            self.lower_step_to_running_limit(safety);
        }
    }

    /// Where a stage changes the stiffness between rows (the Bond stage joins thousands of pairs
    /// in one step and lowers the limit 3×; a frictionless confinement raises it, and then
    /// densifies the packing, which lowers it again before the next row): under
    /// `Auto(safety)` the step falls to `safety` × the running critical step if it is above it,
    /// and never rises here; it rises at the next row, from the state there. Measured on
    /// `rolling_cs0_small`: following the limit up at the frictionless confinement put the step
    /// at 1.69 × the limit by the next row.
    pub fn lower_step_to_running_limit(&mut self, safety: Option<f64>) {
        if let (Some(safety), Some(limit)) = (safety, self.running_critical_step()) {
            self.state.dt = self.state.dt.min(safety * limit.dt);
        }
    }

    /// Which optional systems this run evaluates, and why (issue #14: model no more than a
    /// scene needs). Each is decided by the scene's own data, which can change it: `rolling_shape`
    /// per material, `normal_dashpot`, the bonds and membranes a scene or stage makes,
    /// `--threads`, `skin`.
    pub fn system_choices(&self, threads: usize) -> Vec<SystemChoice> {
        let st = &self.state;
        let mut out = vec![];
        let present = materials_present(st);
        let mut rolling = vec![];
        for (k, &a) in present.iter().enumerate() {
            for &b in &present[k..] {
                if let Some(pp) = self.ws.table.try_get(a, b)
                    && pp.rolling_shape > 0.0
                {
                    rolling.push(format!(
                        "c_s = {} for {}–{}",
                        pp.rolling_shape, st.materials[a as usize].name, st.materials[b as usize].name
                    ));
                }
            }
        }
        out.push(if rolling.is_empty() {
            SystemChoice::off("rolling resistance", "c_s = 0 for every pair present: the rolling law (4.20)–(4.24) is not evaluated")
        } else {
            SystemChoice::on("rolling resistance", rolling.join(", "))
        });
        let b = &st.bonds;
        out.push(if b.bonds.is_empty() && b.broken.is_empty() {
            SystemChoice::off("bonds", "no bonds listed or created: the beam law is not evaluated")
        } else {
            SystemChoice::on("bonds", format!("{} intact, {} broken", b.bonds.len(), b.broken.len()))
        });
        out.push(if st.membranes.is_empty() {
            SystemChoice::off("membranes", "none in the scene")
        } else {
            let nodes: usize = st.membranes.iter().map(|m| m.nodes.len()).sum();
            SystemChoice::on("membranes", format!("{} membranes, {nodes} nodes", st.membranes.len()))
        });
        // What the explicit dashpots cost in step: the damped against the undamped limit.
        let under = |scheme| critical_time_step_under(st, &self.ws.table, scheme).smallest();
        let (damped, undamped) = (under(DashpotScheme::Explicit), under(DashpotScheme::Implicit));
        let ratio = match (&damped, &undamped) {
            (Some(d), Some(u)) if u.dt > 0.0 => d.dt / u.dt,
            _ => 1.0,
        };
        out.push(match st.normal_dashpot {
            DashpotScheme::Implicit => SystemChoice::on(
                "implicit normal dashpots",
                format!("normal_dashpot: Implicit; explicit dashpots would give {ratio:.3} of this critical step"),
            ),
            DashpotScheme::Explicit if ratio < 0.5 => SystemChoice::off(
                "implicit normal dashpots",
                format!(
                    "explicit: the damped critical step is {ratio:.3} of the undamped one; normal_dashpot: Implicit would allow a {:.1}× larger step (MODEL.md §8)",
                    1.0 / ratio
                ),
            ),
            DashpotScheme::Explicit => {
                SystemChoice::off("implicit normal dashpots", format!("explicit: the damped critical step is {ratio:.3} of the undamped one, no gain"))
            }
        });
        let pb = &st.periodic;
        out.push(if pb.any() {
            let axes: Vec<String> =
                (0..3).filter(|&a| pb.axes[a]).map(|a| format!("{} (L = {:e} m)", ["x", "y", "z"][a], pb.length(a))).collect();
            SystemChoice::on("periodic boundaries", format!("minimum-image contacts on {}", axes.join(", ")))
        } else {
            SystemChoice::off("periodic boundaries", "no periodic axis")
        });
        let n = st.particles.len();
        // The threshold in use (`set_parallel_threshold` lowers it), so the report says whether
        // the step really ran on the pool.
        let min = self.ws.pool.as_ref().map_or(PARALLEL_MIN_PARTICLES, |(_, min)| *min);
        out.push(if threads > 1 && pool_for(&self.ws.pool, n).is_some() {
            SystemChoice::on("thread pool", format!("{threads} threads, {n} particles ≥ {min}"))
        } else if threads > 1 {
            SystemChoice::off("thread pool", format!("{n} particles < {min}: below it the fork–join latency exceeds the work; serial"))
        } else {
            SystemChoice::off("thread pool", "--threads 1")
        });
        out.push(match self.ws.kernels {
            Kernels::Avx2Fma => {
                SystemChoice::on("AVX2 pair loop", "this CPU has AVX2 and FMA: the pair loop runs in them, with the baseline's bits")
            }
            Kernels::Baseline => {
                SystemChoice::off("AVX2 pair loop", "baseline x86-64 code (no AVX2 and FMA here, or SHEARLAB_KERNELS=baseline)")
            }
        });
        let rebuilds = self.ws.stats.rebuilds;
        let mean_r = if n > 0 { st.particles.radius.iter().sum::<f64>() / n as f64 } else { f64::NAN };
        out.push(SystemChoice::on(
            "neighbour lists",
            format!(
                "skin {:e} m = {:.3} r_mean; {rebuilds} rebuilds in {} steps{}",
                st.skin,
                st.skin / mean_r,
                st.step,
                if rebuilds > 0 { format!(" (one per {:.0} steps)", st.step as f64 / rebuilds as f64) } else { String::new() }
            ),
        ));
        out
    }

    /// Mixed contact parameters.
    pub fn pair_table(&self) -> &PairTable {
        &self.ws.table
    }

    /// Counters.
    pub fn stats(&self) -> &StepStats {
        &self.ws.stats
    }

    /// Runs the pair loop in `kernels` ([`Kernels`]; default [`Kernels::detect`]); tests compare
    /// the two. Panics if this CPU cannot run them.
    pub fn set_kernels(&mut self, kernels: Kernels) {
        assert!(kernels == Kernels::Baseline || cpu_has_avx2_fma(), "this CPU has no AVX2 and FMA");
        self.ws.kernels = kernels;
    }

    /// The machine code the pair loop runs in.
    pub fn kernels(&self) -> Kernels {
        self.ws.kernels
    }

    /// Stops the implicit dashpot sweeps when no impulse changes by more than `tolerance` of the
    /// largest one, or after `max_sweeps` (defaults [`IMPLICIT_DASHPOT_TOLERANCE`],
    /// [`IMPLICIT_DASHPOT_MAX_SWEEPS`]); tests converge the solve further to check it.
    pub fn set_dashpot_tolerance(&mut self, tolerance: f64, max_sweeps: u32) {
        (self.ws.dashpot_solve.0, self.ws.dashpot_solve.1) = (tolerance, max_sweeps);
    }

    /// Sets the over-relaxation factor ω of the implicit dashpot sweeps (0 < ω < 2; default
    /// [`IMPLICIT_DASHPOT_RELAXATION`]), for a study of its convergence.
    pub fn set_dashpot_relaxation(&mut self, omega: f64) {
        assert!(omega > 0.0 && omega < 2.0, "projected SOR converges for 0 < ω < 2, not {omega}");
        self.ws.dashpot_solve.2 = omega;
    }

    /// Uses the thread pool from `particles` grains on (default [`PARALLEL_MIN_PARTICLES`]);
    /// tests set 0 to run the parallel path on small states.
    pub fn set_parallel_threshold(&mut self, particles: usize) {
        if let Some((_, min)) = &mut self.ws.pool {
            *min = particles;
        }
    }

    /// Replaces the materials (a stage switching friction off and on, say) and re-mixes the
    /// pair laws. Contact histories are kept.
    pub fn set_materials(&mut self, materials: Vec<Material>) {
        self.ws.table = PairTable::build(&materials);
        self.state.materials = materials;
    }

    /// Replaces the walls (a stage removing a container, say) and rebuilds the lists.
    pub fn set_walls(&mut self, walls: Vec<Wall>) {
        self.state.walls = walls;
        self.state.wall_contacts.clear();
        self.ws.colliders = WallColliders::new(&self.state.walls);
        self.invalidate_neighbours();
    }

    /// Forces a neighbour rebuild before the next force evaluation (after editing radii or
    /// positions by hand).
    pub fn invalidate_neighbours(&mut self) {
        self.ws.max_displacement = f64::INFINITY;
    }

    /// Advances one step Δt = `state.dt` (see the module documentation for the sequence).
    pub fn step(&mut self) -> Result<(), SimError> {
        self.advance().map_err(|e| self.stamp_step_ratio(e))
    }

    /// A guard's error with Δt over the running critical step of the state it stopped: what a
    /// user needs to choose the next step. Evaluated once, on the error path.
    fn stamp_step_ratio(&self, mut e: SimError) -> SimError {
        if let Some((ratio, mode)) = e.step_ratio_slot() {
            (*ratio, *mode) = match self.running_critical_step() {
                Some(limit) if limit.dt > 0.0 => (self.state.dt / limit.dt, limit.mode),
                _ => (f64::NAN, "no spring limit".into()),
            };
        }
        e
    }

    fn advance(&mut self) -> Result<(), SimError> {
        let dt = self.state.dt;
        let t0 = Instant::now();
        self.kick_drift(dt);
        let t1 = Instant::now();
        self.ws.stats.kick_drift_seconds += (t1 - t0).as_secs_f64();
        self.check_drift()?;
        let wall_travel = self.state.walls.iter().zip(&self.ws.ref_wall).map(|(w, r)| (w.position - r).norm()).fold(0.0, f64::max);
        let d = self.ws.max_displacement + self.ws.max_growth;
        if 2.0 * d > self.state.skin || d + wall_travel > self.state.skin {
            self.rebuild_neighbours()?;
        }
        let t2 = Instant::now();
        self.ws.stats.neighbour_seconds += (t2 - t1).as_secs_f64();
        let [ke, drive_power, gravity_power, wall_power] = self.forces_and_kick(dt, true);
        self.update_probes(dt);
        let e = &mut self.state.energy;
        e.kinetic = ke;
        let p = drive_power + wall_power;
        e.external_work += p * dt;
        e.energy_input += p.max(0.0) * dt;
        e.gravity_work += gravity_power * dt;
        e.gravity_released = e.gravity_released.max(e.gravity_work);
        self.state.time += dt;
        self.state.step += 1;
        self.guard()?;
        if self.state.step - self.ws.window.1 >= self.ws.window_steps {
            self.ws.window = (self.state.energy.clone(), self.state.step);
        }
        Ok(())
    }

    /// After the drift, before the neighbour grid bins the positions: every position,
    /// velocity and wall is finite, and every grain inside the domain. Reports the step being
    /// taken.
    fn check_drift(&self) -> Result<(), SimError> {
        let st = &self.state;
        let (step, time) = (st.step + 1, st.time + st.dt);
        let p = &st.particles;
        let (lo, hi) = self.ws.domain;
        let finite = |v: &Vector3<f64>| v.iter().all(|c| c.is_finite());
        for w in &st.walls {
            for (quantity, ok) in [("position", finite(&w.position)), ("velocity", finite(&w.velocity))] {
                if !ok {
                    return Err(SimError::NonFiniteWall { step, time, wall: w.name.clone(), quantity });
                }
            }
        }
        for (i, x) in p.position.iter().enumerate() {
            // One comparison per coordinate in the common case: NaN fails both.
            if (0..3).all(|a| x[a] >= lo[a] && x[a] <= hi[a]) {
                continue;
            }
            for (quantity, v) in [("position", x), ("velocity", &p.velocity[i]), ("angular velocity", &p.angular_velocity[i])] {
                if !finite(v) {
                    return Err(SimError::non_finite(step, time, i, quantity, st.dt));
                }
            }
            return Err(SimError::LeftDomain {
                step,
                time,
                particle: i,
                position: [x.x, x.y, x.z],
                lo: [lo.x, lo.y, lo.z],
                hi: [hi.x, hi.y, hi.z],
                speed: p.velocity[i].norm(),
                dt_ratio: f64::NAN,
                critical_mode: String::new(),
            });
        }
        if let Some(i) = p.velocity.iter().zip(&p.angular_velocity).position(|(v, w)| !(finite(v) && finite(w))) {
            let quantity = if finite(&p.velocity[i]) { "angular velocity" } else { "velocity" };
            return Err(SimError::non_finite(step, time, i, quantity, st.dt));
        }
        Ok(())
    }

    /// Steps `n` times, stopping at the first error.
    pub fn run_steps(&mut self, n: u64) -> Result<(), SimError> {
        for _ in 0..n {
            self.step()?;
        }
        Ok(())
    }

    fn kick_drift(&mut self, dt: f64) {
        let ws = &mut self.ws;
        let p = &mut self.state.particles;
        let Particles { position, velocity, orientation, angular_velocity, rotation, radius, mass, inertia, force, torque, motion, .. } = p;
        let (disp, growth) = match pool_for(&ws.pool, position.len()) {
            None => kick_drift_chunk(
                dt,
                position,
                velocity,
                orientation,
                angular_velocity,
                rotation,
                (&mut ws.v_end, &mut ws.w_end),
                force,
                torque,
                mass,
                inertia,
                motion,
                radius,
                &ws.ref_position,
                &ws.ref_radius,
            ),
            Some(pool) => pool.install(|| {
                let c = particle_chunk(position.len());
                (
                    position.par_chunks_mut(c),
                    velocity.par_chunks_mut(c),
                    orientation.par_chunks_mut(c),
                    angular_velocity.par_chunks_mut(c),
                    rotation.par_chunks_mut(c),
                    (ws.v_end.par_chunks_mut(c), ws.w_end.par_chunks_mut(c)),
                    force.par_chunks(c),
                    torque.par_chunks(c),
                    mass.par_chunks(c),
                    inertia.par_chunks(c),
                    motion.par_chunks(c),
                    (radius.par_chunks(c), ws.ref_position.par_chunks(c), ws.ref_radius.par_chunks(c)),
                )
                    .into_par_iter()
                    .map(|(x, v, q, w, phi, (ve, we), f, t, m, i, mo, (r, xr, rr))| {
                        kick_drift_chunk(dt, x, v, q, w, phi, (ve, we), f, t, m, i, mo, r, xr, rr)
                    })
                    .reduce(|| (0.0, 0.0), |a, b| (a.0.max(b.0), a.1.max(b.1)))
            }),
        };
        ws.max_displacement = ws.max_displacement.max(disp);
        ws.max_growth = ws.max_growth.max(growth);
        for w in &mut self.state.walls {
            w.position += w.velocity * dt;
            w.displacement += w.velocity * dt;
        }
        ws.colliders.sync(&self.state.walls);
    }

    /// Rebuilds the grain-pair and grain–wall candidate lists, carrying histories over. Fails
    /// if a listed pair has no contact law.
    fn rebuild_neighbours(&mut self) -> Result<(), SimError> {
        let st = &mut self.state;
        let ws = &mut self.ws;
        if st.periodic.any() {
            // Back into the box (LAMMPS remaps at re-neighbouring too): the grid bins the box.
            let b = st.periodic;
            st.particles.position.iter_mut().for_each(|x| *x = b.wrap(*x));
        }
        let p = &st.particles;
        ws.stats.rebuilds += 1;
        let r_max = p.radius.iter().cloned().fold(0.0, f64::max);
        ws.grid.rebuild(&p.position, 2.0 * r_max + st.skin, &st.periodic);
        let mut candidates = ws.grid.candidate_pairs(&p.position, &p.radius, st.skin, pool_for(&ws.pool, p.len()));
        if st.materials.iter().any(|m| !m.self_contact) {
            let (mat, materials) = (&p.material, &st.materials);
            candidates.retain(|&(i, j)| {
                let (a, b) = (mat[i as usize], mat[j as usize]);
                a != b || materials[a as usize].self_contact
            });
        }
        for &(i, j) in &candidates {
            pair_law(&ws.table, st, i as usize, j as usize)?;
        }
        // The search reserves 8 pairs a grain; ~5 are found. Returned before the carry-over
        // grows the pair list, so the two do not peak together.
        candidates.shrink_to_fit();
        // The histories beside the pairs move with them; `forces_and_kick` fits them to the
        // scene's needs next.
        carry_pairs_over(st, &candidates);
        drop(candidates);
        let p = &st.particles;
        let old = std::mem::take(&mut st.wall_contacts);
        let mut o = old.iter().peekable();
        let mut walls = Vec::new();
        for g in 0..p.len() {
            for k in 0..st.walls.len() {
                if ws.colliders.query(k, &p.position[g], p.radius[g], st.skin).is_none() {
                    continue;
                }
                wall_law(&ws.table, st, g, k)?;
                let key = (g as u32, k as u16);
                while o.peek().is_some_and(|c| (c.grain, c.wall) < key) {
                    o.next();
                }
                walls.push(match o.peek() {
                    Some(c) if (c.grain, c.wall) == key => **c,
                    _ => WallContact::open(key.0, key.1),
                });
            }
        }
        st.wall_contacts = walls;
        ws.ref_position.clone_from(&p.position);
        ws.ref_radius.clone_from(&p.radius);
        ws.ref_wall = st.walls.iter().map(|w| w.position).collect();
        ws.max_displacement = 0.0;
        ws.max_growth = 0.0;
        index_lists(st, ws);
        Ok(())
    }

    /// Evaluates all forces and torques with history increment `dt` (0: no advance) and, if
    /// `kick`, closes the step with v += Δt/2 · f/m. Two parallel passes over chunks of
    /// grains: (1) each grain's pairs as i, its wall contacts; (2) its pairs as j, then the
    /// kick. Returns [kinetic energy, drive power, gravity power, wall power].
    fn forces_and_kick(&mut self, dt: f64, kick: bool) -> [f64; 4] {
        let extra = self.bond_membrane_and_external_loads(kick);
        let st = &mut self.state;
        let ws = &mut self.ws;
        fit_histories(st, &ws.table);
        let g = st.gravity;
        let gamma = st.background_damping;
        let Particles { position, velocity, angular_velocity, radius, mass, inertia, material, force, torque, dissipated, motion, .. } =
            &mut st.particles;
        let n_particles = position.len();
        let pool = pool_for(&ws.pool, n_particles);
        let c = particle_chunk(n_particles);
        let t_pairs = Instant::now();
        // Pass 1, per particle chunk: each grain's pairs as i in list order. The j side goes to
        // j there and then when j lies in the same chunk, else it is parked in j_out (added in
        // pass 2); then the chunk's wall contacts (also kept in wall_out for the walls'
        // reactions). Every grain thus sums its contacts in one order fixed by the list and
        // the chunking, whatever the thread count.
        let (sums, wall_power) = {
            let view = View {
                x: position,
                v: velocity,
                w: angular_velocity,
                v_end: &ws.v_end,
                w_end: &ws.w_end,
                r: radius,
                m: mass,
                motion,
                mat: material,
                implicit: st.normal_dashpot == DashpotScheme::Implicit,
                wall_radius: st.wall_radius,
                lever_arm: st.lever_arm,
                image: st.periodic.image(),
            };
            let (table, walls, colliders, kernels) = (&ws.table, &st.walls, &ws.colliders, ws.kernels);
            let pairs = DisjointSlices::new(&mut st.pairs);
            let (has_rolling, has_dashpot) = (!st.pair_rolling.is_empty(), !st.pair_dashpot.is_empty());
            let pair_rolling = DisjointSlices::new(&mut st.pair_rolling);
            let pair_dashpot = DisjointSlices::new(&mut st.pair_dashpot);
            let j_out = DisjointSlices::new(&mut ws.j_out);
            let wall_contacts = DisjointSlices::new(&mut st.wall_contacts);
            let wall_out = DisjointSlices::new(&mut ws.wall_out);
            let (pair_start, wall_start, j_slot) = (&ws.pair_start, &ws.wall_start, &ws.j_slot);
            let (extra_f, extra_t) = (&ws.extra_f, &ws.extra_t);
            let pass_i = |k: usize, f: &mut [Vector3<f64>], t: &mut [Vector3<f64>], d: &mut [f64]| -> (ContactSums, f64) {
                let p0 = k * c;
                let p1 = p0 + f.len();
                let (k0, k1) = (pair_start[p0] as usize, pair_start[p1] as usize);
                let (w0, w1) = (wall_start[p0] as usize, wall_start[p1] as usize);
                // SAFETY: each task gets one particle chunk, chunks are disjoint, and the pairs
                // and wall contacts are sorted by their first grain, so the ranges are too.
                let (cs, wcs, wouts) = unsafe { (pairs.range(k0, k1), wall_contacts.range(w0, w1), wall_out.range(w0, w1)) };
                // SAFETY: the histories beside the pairs are as long as the pairs (or empty).
                let rolling = if has_rolling { unsafe { pair_rolling.range(k0, k1) } } else { &mut [] };
                let dashpot = if has_dashpot { unsafe { pair_dashpot.range(k0, k1) } } else { &mut [] };
                if extra_f.is_empty() {
                    for a in 0..f.len() {
                        f[a] = g * mass[p0 + a];
                        t[a] = Vector3::zeros();
                    }
                } else {
                    for a in 0..f.len() {
                        f[a] = g * mass[p0 + a] + extra_f[p0 + a];
                        t[a] = extra_t[p0 + a];
                    }
                }
                let chunk = ChunkPairs { pairs: cs, rolling, dashpot, j_slot: &j_slot[k0..k1], j_out: &j_out, p0 };
                let mut local = match kernels {
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: `Kernels::Avx2Fma` is chosen only where the CPU has both.
                    Kernels::Avx2Fma => unsafe { chunk_pairs_avx2_fma(view, table, chunk, (f, t, d), dt) },
                    _ => chunk_pairs(view, table, chunk, (f, t, d), dt),
                };
                let mut wall_power = 0.0;
                for (c, out) in wcs.iter_mut().zip(wouts.iter_mut()) {
                    *out = match eval_wall(view, table, colliders, walls, c, dt) {
                        Some((o, s)) => {
                            let a = c.grain as usize - p0;
                            f[a] += o.force;
                            t[a] += o.torque;
                            d[a] += o.friction;
                            wall_power += o.force.dot(&walls[c.wall as usize].velocity);
                            local.add(&s);
                            o
                        }
                        None => JOut::default(),
                    };
                }
                (local, wall_power)
            };
            let partial: Vec<(ContactSums, f64)> = match pool {
                None => force
                    .chunks_mut(c)
                    .zip(torque.chunks_mut(c))
                    .zip(dissipated.chunks_mut(c))
                    .enumerate()
                    .map(|(k, ((f, t), d))| pass_i(k, f, t, d))
                    .collect(),
                Some(pool) => pool.install(|| {
                    (force.par_chunks_mut(c), torque.par_chunks_mut(c), dissipated.par_chunks_mut(c))
                        .into_par_iter()
                        .enumerate()
                        .map(|(k, (f, t, d))| pass_i(k, f, t, d))
                        .collect()
                }),
            };
            let mut sums = ContactSums::default();
            let mut wall_power = 0.0;
            for (s, wp) in &partial {
                sums.add(s);
                wall_power += wp;
            }
            (sums, wall_power)
        };
        // Pass 2: each grain adds its parked j sides in list order, then the kick.
        let (j_start, j_out) = (&ws.j_start, &ws.j_out);
        let (v_end, w_end) = (&ws.v_end, &ws.w_end);
        let half = 0.5 * dt;
        let pass_j = |k: usize,
                      f: &mut [Vector3<f64>],
                      t: &mut [Vector3<f64>],
                      d: &mut [f64],
                      v: &mut [Vector3<f64>],
                      w: &mut [Vector3<f64>]|
         -> [f64; 4] {
            let p0 = k * c;
            let (mut ke, mut drive, mut grav, mut background) = (0.0, 0.0, 0.0, 0.0);
            for a in 0..f.len() {
                let p = p0 + a;
                for o in &j_out[j_start[p] as usize..j_start[p + 1] as usize] {
                    f[a] += o.force;
                    t[a] += o.torque;
                    d[a] += o.friction;
                }
                if gamma > 0.0 {
                    // Background damping with the predicted end-of-step velocities (as the
                    // dashpots); prescribed motions are not damped.
                    match (motion[p].velocity, motion[p].along) {
                        (Some(_), _) => {}
                        (None, None) => {
                            f[a] -= v_end[p] * (gamma * mass[p]);
                            background += gamma * mass[p] * v_end[p].norm_squared();
                        }
                        // Only the free components are damped.
                        (None, Some(al)) => {
                            let u = al.across(v_end[p]);
                            f[a] -= u * (gamma * mass[p]);
                            background += gamma * mass[p] * u.norm_squared();
                        }
                    }
                    if motion[p].angular_velocity.is_none() {
                        t[a] -= w_end[p] * (gamma * inertia[p]);
                        background += gamma * inertia[p] * w_end[p].norm_squared();
                    }
                }
                if !kick {
                    ke += 0.5 * (mass[p] * v[a].norm_squared() + inertia[p] * w[a].norm_squared());
                    continue;
                }
                // Powers with the half-step velocities the forces were evaluated with, so
                // gravity's work is exactly m g·Δx.
                grav += mass[p] * g.dot(&v[a]);
                match (motion[p].velocity, motion[p].along) {
                    // The drive cancels the total force f (contacts and gravity): it puts in −f·v.
                    (Some(vp), _) => drive -= f[a].dot(&vp),
                    (None, None) => v[a] += f[a] * (half / mass[p]),
                    // Along one axis it cancels f's component there only: −(f·a)(a·v).
                    (None, Some(al)) => {
                        drive -= al.axis.dot(&f[a]) * al.speed;
                        v[a] = al.impose(v[a] + al.across(f[a]) * (half / mass[p]));
                    }
                }
                match motion[p].angular_velocity {
                    Some(wp) => drive -= t[a].dot(&wp),
                    None => w[a] += t[a] * (half / inertia[p]),
                }
                ke += 0.5 * (mass[p] * v[a].norm_squared() + inertia[p] * w[a].norm_squared());
            }
            [ke, drive, grav, background]
        };
        let partial: Vec<[f64; 4]> = match pool {
            None => force
                .chunks_mut(c)
                .zip(torque.chunks_mut(c))
                .zip(dissipated.chunks_mut(c))
                .zip(velocity.chunks_mut(c))
                .zip(angular_velocity.chunks_mut(c))
                .enumerate()
                .map(|(k, ((((f, t), d), v), w))| pass_j(k, f, t, d, v, w))
                .collect(),
            Some(pool) => pool.install(|| {
                (
                    force.par_chunks_mut(c),
                    torque.par_chunks_mut(c),
                    dissipated.par_chunks_mut(c),
                    velocity.par_chunks_mut(c),
                    angular_velocity.par_chunks_mut(c),
                )
                    .into_par_iter()
                    .enumerate()
                    .map(|(k, (f, t, d, v, w))| pass_j(k, f, t, d, v, w))
                    .collect()
            }),
        };
        let mut totals = [0.0; 4];
        for x in &partial {
            for q in 0..4 {
                totals[q] += x[q];
            }
        }
        // Reactions on the walls, in list order.
        for w in &mut st.walls {
            w.force = Vector3::zeros();
        }
        for (c, o) in st.wall_contacts.iter().zip(&ws.wall_out) {
            st.walls[c.wall as usize].force -= o.force;
        }
        ws.stats.force_seconds += t_pairs.elapsed().as_secs_f64();
        if kick && st.normal_dashpot == DashpotScheme::Implicit && dt > 0.0 {
            let t_dashpot = Instant::now();
            let stage = implicit_dashpot_stage(st, &mut ws.dashpot, &ws.ref_position, ws.dashpot_solve, pool, dt);
            totals[0] += stage.kinetic_change;
            totals[1] += stage.external_work / dt;
            st.energy.damping += stage.external_work - stage.kinetic_change;
            ws.stats.dashpot_sweeps += stage.sweeps as u64;
            ws.stats.dashpot_slabs = ws.dashpot.slabs as u64;
            ws.stats.dashpot_seconds += t_dashpot.elapsed().as_secs_f64();
        }
        ws.deepest = sums.deepest;
        let e = &mut st.energy;
        e.elastic = sums.elastic + extra.elastic;
        e.friction += sums.friction;
        e.damping += sums.damping + (extra.damping_power + totals[3]) * dt;
        e.fracture += extra.fracture;
        [totals[0], totals[1] + extra.external_power, totals[2], wall_power]
    }

    /// Bond, membrane and external loads per grain into `extra_f`/`extra_t`, in a fixed order:
    /// bonds in list order (evaluated in parallel, summed serially), then each membrane, then
    /// the external loads in list order. If `advance`, bonds past their limit (4.28) are
    /// deleted and logged.
    fn bond_membrane_and_external_loads(&mut self, advance: bool) -> ExtraLoads {
        let st = &mut self.state;
        let ws = &mut self.ws;
        let n = st.particles.len();
        let mut out = ExtraLoads::default();
        if st.bonds.bonds.is_empty() && st.membranes.is_empty() && st.loads.is_empty() {
            // Nothing to add: no per-grain arrays to clear every step (nor to hold: 48 B per
            // grain), and the force pass starts from gravity alone.
            ws.extra_f = vec![];
            ws.extra_t = vec![];
            return out;
        }
        ws.extra_f.clear();
        ws.extra_f.resize(n, Vector3::zeros());
        ws.extra_t.clear();
        ws.extra_t.resize(n, Vector3::zeros());
        if let Some(params) = st.bonds.params
            && !st.bonds.bonds.is_empty()
        {
            let p = &st.particles;
            let (v_end, w_end) = (&ws.v_end, &ws.w_end);
            ws.bond_out.resize(st.bonds.bonds.len(), (BondLoad::default(), None));
            let eval = |bonds: &mut [super::bonds::Bond], outs: &mut [(BondLoad, Option<super::laws::bond::BreakMode>)]| {
                for (b, o) in bonds.iter_mut().zip(outs.iter_mut()) {
                    *o = evaluate_bond(b, &params, p, v_end, w_end);
                }
            };
            match pool_for(&ws.pool, n) {
                None => eval(&mut st.bonds.bonds, &mut ws.bond_out),
                Some(pool) => pool.install(|| {
                    st.bonds.bonds.par_chunks_mut(PAIR_CHUNK).zip(ws.bond_out.par_chunks_mut(PAIR_CHUNK)).for_each(|(b, o)| eval(b, o))
                }),
            }
            let mut any_broken = false;
            for (b, (load, broke)) in st.bonds.bonds.iter().zip(&ws.bond_out) {
                let (i, j) = (b.i as usize, b.j as usize);
                match broke {
                    Some(mode) if advance => {
                        any_broken = true;
                        st.bonds.broken.push(BrokenBond {
                            i: b.i,
                            j: b.j,
                            created: b.created,
                            broken: st.time,
                            step: st.step,
                            mode: *mode,
                            position: (p.position[i] + p.position[j]) * 0.5,
                        });
                        st.bonds.broken_per_grain[i] += 1;
                        st.bonds.broken_per_grain[j] += 1;
                        // The energy it stored at its last evaluation is lost to fracture.
                        out.fracture += b.energy;
                    }
                    _ => {
                        ws.extra_f[i] += load.force_i;
                        ws.extra_t[i] += load.torque_i;
                        ws.extra_f[j] += load.force_j;
                        ws.extra_t[j] += load.torque_j;
                        out.elastic += load.energy;
                        out.damping_power += load.damping_power;
                    }
                }
            }
            if any_broken {
                let outs = &ws.bond_out;
                let mut k = 0;
                st.bonds.bonds.retain(|_| {
                    k += 1;
                    outs[k - 1].1.is_none()
                });
            }
        }
        let p = &st.particles;
        for m in &st.membranes {
            let (energy, power) = m.add_loads(&p.position, &p.velocity, &mut ws.extra_f);
            out.elastic += energy;
            out.external_power += power;
        }
        for l in &st.loads {
            let i = l.particle as usize;
            ws.extra_f[i] += l.force;
            ws.extra_t[i] += l.torque;
            // With the half-step velocities, as gravity: the work over the step is f·Δx + τ·Δϕ.
            out.external_power += l.force.dot(&p.velocity[i]) + l.torque.dot(&p.angular_velocity[i]);
        }
        out
    }

    /// A touching wall contact's overlap (m) and unit normal from `grain` towards `wall`, by
    /// the step's own query; `None` where they do not touch.
    pub fn wall_hit(&self, grain: usize, wall: usize) -> Option<(f64, Vector3<f64>)> {
        let p = &self.state.particles;
        self.ws.colliders.query(wall, &p.position[grain], p.radius[grain], 0.0).filter(|h| h.overlap > 0.0).map(|h| (h.overlap, h.normal))
    }

    /// Overlap δ (m) of grain `grain` with wall `wall` from the step's own geometric query:
    /// negative is a gap, NaN where the query finds no closest point.
    pub fn wall_overlap(&self, grain: usize, wall: usize) -> f64 {
        let p = &self.state.particles;
        self.ws.colliders.query(wall, &p.position[grain], p.radius[grain], f64::INFINITY).map_or(f64::NAN, |h| h.overlap)
    }

    /// Integrates the probes' relative motion with the half-step velocities of this step.
    fn update_probes(&mut self, dt: f64) {
        let p = &self.state.particles;
        for probe in &mut self.state.probes {
            if let Some(k) = probe.wall {
                // The wall partner, as `eval_wall` sees it: normal from the grain to the wall.
                let (i, k) = (probe.i as usize, k as usize);
                let Some(hit) = self.ws.colliders.query(k, &p.position[i], p.radius[i], 0.0).filter(|h| h.overlap > 0.0) else {
                    continue;
                };
                let n = hit.normal;
                let b = self.state.lever_arm.velocity_branch(p.radius[i], hit.overlap);
                let v_c = p.velocity[i] - self.state.walls[k].velocity + (p.angular_velocity[i] * b).cross(&n);
                probe.tangential_displacement += (v_c - n * n.dot(&v_c)) * dt;
                let w = p.angular_velocity[i] * dt;
                probe.rolling_angle += w - n * n.dot(&w);
                continue;
            }
            let (i, j) = (probe.i as usize, probe.j as usize);
            let d = self.state.periodic.min_image(p.position[j] - p.position[i]);
            let dist = d.norm();
            let delta = p.radius[i] + p.radius[j] - dist;
            if delta <= 0.0 {
                continue;
            }
            let n = d / dist;
            let arm = self.state.lever_arm;
            let (bi, bj) = (arm.velocity_branch(p.radius[i], delta), arm.velocity_branch(p.radius[j], delta));
            let v_c = p.velocity[i] - p.velocity[j] + (p.angular_velocity[i] * bi + p.angular_velocity[j] * bj).cross(&n);
            probe.tangential_displacement += (v_c - n * n.dot(&v_c)) * dt;
            let w = (p.angular_velocity[i] - p.angular_velocity[j]) * dt;
            probe.rolling_angle += w - n * n.dot(&w);
        }
    }

    fn guard(&self) -> Result<(), SimError> {
        let st = &self.state;
        let e = &st.energy;
        let p = &st.particles;
        if !(e.kinetic.is_finite() && e.elastic.is_finite()) {
            // The state first (where a NaN starts), then the forces it spread to.
            let finite = |v: &Vector3<f64>| v.iter().all(|c| c.is_finite());
            let fields: [(&'static str, &Vec<Vector3<f64>>); 5] = [
                ("position", &p.position),
                ("velocity", &p.velocity),
                ("angular velocity", &p.angular_velocity),
                ("force", &p.force),
                ("torque", &p.torque),
            ];
            for (quantity, values) in fields {
                if let Some(particle) = values.iter().position(|v| !finite(v)) {
                    return Err(SimError::non_finite(st.step, st.time, particle, quantity, st.dt));
                }
            }
            return Err(SimError::non_finite(st.step, st.time, 0, "contact energy", st.dt));
        }
        let d = self.ws.deepest;
        if d.fraction > MAX_OVERLAP_FRACTION {
            let partner = if d.wall { format!("wall '{}'", st.walls[d.partner as usize].name) } else { format!("particle {}", d.partner) };
            return Err(SimError::Overlap {
                step: st.step,
                time: st.time,
                particle: d.grain as usize,
                partner,
                overlap: d.overlap,
                radius: d.overlap / d.fraction,
                fraction: d.fraction,
                limit: MAX_OVERLAP_FRACTION,
                dt: st.dt,
                dt_ratio: f64::NAN,
                critical_mode: String::new(),
            });
        }
        // Energy created in this window against what the window was given.
        let (w, window_start) = (&self.ws.window.0, self.ws.window.1);
        let created = e.balance_residual() - w.balance_residual();
        let supplied = w.mechanical() + (e.energy_input - w.energy_input) + (e.gravity_work - w.gravity_work).max(0.0);
        let tolerance = self.ws.energy_tolerance;
        if created > tolerance * supplied + ENERGY_ROUNDOFF * e.supplied() {
            let particle = (0..p.len())
                .max_by(|&a, &b| {
                    let ke = |i: usize| p.mass[i] * p.velocity[i].norm_squared() + p.inertia[i] * p.angular_velocity[i].norm_squared();
                    ke(a).total_cmp(&ke(b))
                })
                .unwrap_or(0);
            return Err(SimError::EnergyGrowth {
                step: st.step,
                time: st.time,
                particle,
                energy: created,
                supplied,
                factor: tolerance,
                dt: st.dt,
                window_start,
                dt_ratio: f64::NAN,
                critical_mode: String::new(),
            });
        }
        Ok(())
    }
}

/// The domain of `st` (see [`DOMAIN_PADDING`]): lower and upper corner, m.
fn domain_of(st: &SimState) -> (Vector3<f64>, Vector3<f64>) {
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    let p = &st.particles;
    for (x, r) in p.position.iter().zip(&p.radius) {
        lo = lo.inf(&x.add_scalar(-r));
        hi = hi.sup(&x.add_scalar(*r));
    }
    for w in &st.walls {
        let half = match w.shape {
            super::walls::WallShape::Cuboid { half_extents } => half_extents,
            super::walls::WallShape::CylinderInside { radius } => Vector3::new(radius, radius, 0.0),
            super::walls::WallShape::HalfSpace { .. } => Vector3::zeros(),
        };
        lo = lo.inf(&(w.position - half));
        hi = hi.sup(&(w.position + half));
    }
    let r_max = p.radius.iter().cloned().fold(0.0, f64::max);
    let pad = (DOMAIN_PADDING * (hi - lo).max()).max(10.0 * 2.0 * r_max);
    let (mut lo, mut hi) = (lo.add_scalar(-pad), hi.add_scalar(pad));
    // A periodic axis has no outside: a grain beyond one box length from it has moved more
    // than the skin between two rebuilds, which the skin criterion rules out.
    for a in (0..3).filter(|&a| st.periodic.axes[a]) {
        let l = st.periodic.length(a);
        lo[a] = st.periodic.lo[a] - l;
        hi[a] = st.periodic.hi[a] + l;
    }
    (lo, hi)
}

/// Replaces the candidate list `st.pairs` (sorted by (i, j)) by `keys` (sorted, unique),
/// carrying the state of every pair in both over (with its rolling and dashpot histories, where
/// kept) and opening the new ones, in place: the pairs that left are dropped in one forward
/// pass, then the list is spread to its new length backwards (each kept pair moves to a higher
/// or equal index, so none is overwritten before it is read). Holding the old and the new list
/// at once, as a merge into a new vector does, would double the largest allocation of the step
/// at every rebuild (issue #15's memory).
fn carry_pairs_over(st: &mut SimState, keys: &[(u32, u32)]) {
    let SimState { pairs, pair_rolling: rolling, pair_dashpot: dashpot, .. } = st;
    let (has_rolling, has_dashpot) = (!rolling.is_empty(), !dashpot.is_empty());
    let mut k = 0;
    let mut kept = 0;
    for r in 0..pairs.len() {
        let c = pairs[r];
        while k < keys.len() && keys[k] < (c.i, c.j) {
            k += 1;
        }
        if k < keys.len() && keys[k] == (c.i, c.j) {
            pairs[kept] = c;
            if has_rolling {
                rolling[kept] = rolling[r];
            }
            if has_dashpot {
                dashpot[kept] = dashpot[r];
            }
            kept += 1;
        }
    }
    pairs.truncate(kept);
    resize_with_headroom(pairs, keys.len(), PairContact { i: 0, j: 0, state: ContactState::default() });
    if has_rolling {
        rolling.truncate(kept);
        resize_with_headroom(rolling, keys.len(), RollingHistory::default());
    }
    if has_dashpot {
        dashpot.truncate(kept);
        resize_with_headroom(dashpot, keys.len(), DashpotHistory::default());
    }
    let mut s = kept;
    for (slot, &(i, j)) in keys.iter().enumerate().rev() {
        let carried = s > 0 && (pairs[s - 1].i, pairs[s - 1].j) == (i, j);
        if carried {
            s -= 1;
        }
        pairs[slot] = PairContact { i, j, state: if carried { pairs[s].state } else { ContactState::default() } };
        if has_rolling {
            rolling[slot] = if carried { rolling[s] } else { RollingHistory::default() };
        }
        if has_dashpot {
            dashpot[slot] = if carried { dashpot[s] } else { DashpotHistory::default() };
        }
    }
    debug_assert_eq!(s, 0);
}

/// Resizes `v` to `len` with `fill`. Where that outgrows its allocation, the new one is `len`
/// and 1/32 more, exactly: `resize` alone would round a large list's capacity up to twice what
/// it needs (issue #15's memory), and a list that grows slowly during a test would otherwise
/// reallocate, holding two copies for a moment, at every rebuild.
fn resize_with_headroom<T: Clone>(v: &mut Vec<T>, len: usize, fill: T) {
    if len > v.capacity() {
        v.reserve_exact(len + len / 32 - v.len());
    }
    v.resize(len, fill);
}

/// Keeps the optional histories beside the pairs where the scene needs them: one per pair
/// with rolling resistance in `table`, or implicit dashpots; none otherwise. A history that
/// starts here starts at rest, as a new contact's does.
fn fit_histories(st: &mut SimState, table: &PairTable) {
    let n = st.pairs.len();
    if table.any_rolling() {
        st.pair_rolling.resize(n, RollingHistory::default());
    } else if !st.pair_rolling.is_empty() {
        st.pair_rolling = vec![];
    }
    if st.normal_dashpot == DashpotScheme::Implicit {
        st.pair_dashpot.resize(n, DashpotHistory::default());
    } else if !st.pair_dashpot.is_empty() {
        st.pair_dashpot = vec![];
    }
}

/// The CSR indices of the candidate lists `st.pairs` (sorted by i) and `st.wall_contacts`
/// (sorted by grain): by i, by j (slots in increasing pair order), by grain.
fn index_lists(st: &SimState, ws: &mut Workspace) {
    let p = &st.particles;
    let n = p.len();
    // The implicit dashpot stage's plan follows the lists (built at its next call, from the
    // positions of this rebuild, `ref_position`).
    ws.dashpot.stale = true;
    ws.pair_start.clear();
    ws.pair_start.resize(n + 1, 0);
    ws.j_start.clear();
    ws.j_start.resize(n + 1, 0);
    let chunk = particle_chunk(n);
    let crosses = |c: &PairContact| c.i as usize / chunk != c.j as usize / chunk;
    for c in &st.pairs {
        ws.pair_start[c.i as usize + 1] += 1;
        if crosses(c) {
            ws.j_start[c.j as usize + 1] += 1;
        }
    }
    for a in 0..n {
        ws.pair_start[a + 1] += ws.pair_start[a];
        ws.j_start[a + 1] += ws.j_start[a];
    }
    let mut fill = ws.j_start.clone();
    ws.j_slot.clear();
    ws.j_slot.extend(st.pairs.iter().map(|c| {
        if crosses(c) {
            fill[c.j as usize] += 1;
            fill[c.j as usize] - 1
        } else {
            IN_CHUNK
        }
    }));
    ws.j_out.clear();
    resize_with_headroom(&mut ws.j_out, ws.j_start[n] as usize, JOut::default());
    ws.wall_start.clear();
    ws.wall_start.resize(n + 1, 0);
    for c in &st.wall_contacts {
        ws.wall_start[c.grain as usize + 1] += 1;
    }
    for a in 0..n {
        ws.wall_start[a + 1] += ws.wall_start[a];
    }
    ws.wall_out.resize(st.wall_contacts.len(), JOut::default());
}

/// What [`Simulation::new`] and [`Simulation::resume`] check of a state before they build
/// on it: the thread count, the state itself ([`validate_state`]), no rigid grain, and the
/// time step against the critical step. Returns the mixed pair laws.
fn admit(state: &SimState, threads: usize) -> Result<PairTable, SimError> {
    if !(1..=MAX_THREADS).contains(&threads) {
        return Err(SimError::Invalid(format!("threads: {threads} must lie in 1..={MAX_THREADS}")));
    }
    validate_state(state)?;
    let table = PairTable::build(&state.materials);
    refuse_rigid_particles(state)?;
    check_time_step(state, &table)?;
    Ok(table)
}

/// Refuses a listed grain pair (i, j) whose materials have no contact law in `table`.
fn pair_law(table: &PairTable, st: &SimState, i: usize, j: usize) -> Result<(), SimError> {
    let m = &st.particles.material;
    table.check(m[i], m[j]).map_err(|source| SimError::NoContactLaw { a: i, b: j, step: st.step, source })
}

/// Refuses a listed grain–wall pair whose materials have no contact law in `table`.
fn wall_law(table: &PairTable, st: &SimState, grain: usize, wall: usize) -> Result<(), SimError> {
    let w = &st.walls[wall];
    table.check(st.particles.material[grain], w.material).map_err(|source| SimError::NoWallLaw {
        grain,
        wall: w.name.clone(),
        step: st.step,
        source,
    })
}

/// Refuses a grain of a rigid material (only walls may be rigid).
fn refuse_rigid_particles(state: &SimState) -> Result<(), SimError> {
    for (i, &m) in state.particles.material.iter().enumerate() {
        if state.materials[m as usize].rigid {
            return Err(SimError::Invalid(format!(
                "particle {i} has the rigid material '{}'; only walls may be rigid",
                state.materials[m as usize].name
            )));
        }
    }
    Ok(())
}

/// Refuses a time step above the smallest critical step of `state` under `table`, unless the
/// state allows it (a stability study).
pub fn check_time_step(state: &SimState, table: &PairTable) -> Result<(), SimError> {
    match critical_time_step(state, table).smallest() {
        Some(limit) if state.dt > limit.dt && !state.allow_above_critical => {
            Err(SimError::TimeStepAboveCritical { dt: state.dt, critical: limit.dt, mode: limit.mode })
        }
        _ => Ok(()),
    }
}

/// Checks that `st` is a state a simulation can run and an analysis can read: positive
/// finite step, skin, radii and masses, finite positions and velocities, array lengths that
/// agree, and every index (materials, pair and wall contacts, bonds, membranes, probes,
/// loads) in range. Saved states are checked with it when they are read back.
pub fn validate_state(st: &SimState) -> Result<(), SimError> {
    let bad = |s: String| Err(SimError::Invalid(s));
    if !(st.dt.is_finite() && st.dt > 0.0) {
        return bad(format!("time step dt = {} s must be positive and finite", st.dt));
    }
    if !(st.skin.is_finite() && st.skin >= 0.0) {
        return bad(format!("skin = {} m must be non-negative and finite", st.skin));
    }
    let p = &st.particles;
    let n = p.len();
    let lens = [
        p.velocity.len(),
        p.orientation.len(),
        p.angular_velocity.len(),
        p.rotation.len(),
        p.radius.len(),
        p.mass.len(),
        p.inertia.len(),
        p.force.len(),
        p.torque.len(),
        p.material.len(),
        p.motion.len(),
        p.dissipated.len(),
    ];
    if lens.iter().any(|&l| l != n) {
        return bad(format!("particle arrays have different lengths: {n} positions, others {lens:?}"));
    }
    for i in 0..n {
        if !(p.radius[i] > 0.0 && p.radius[i].is_finite()) {
            return bad(format!("particle {i}: radius {} m must be positive", p.radius[i]));
        }
        if !(p.mass[i] > 0.0 && p.inertia[i] > 0.0 && p.mass[i].is_finite()) {
            return bad(format!("particle {i}: mass {} kg must be positive", p.mass[i]));
        }
        if !(p.position[i].iter().chain(p.velocity[i].iter()).chain(p.angular_velocity[i].iter()).all(|c| c.is_finite())) {
            return bad(format!("particle {i}: non-finite position or velocity"));
        }
        if p.material[i] as usize >= st.materials.len() {
            return bad(format!("particle {i}: material index {} out of range", p.material[i]));
        }
    }
    for (name, len) in [("pair_rolling", st.pair_rolling.len()), ("pair_dashpot", st.pair_dashpot.len())] {
        if len != 0 && len != st.pairs.len() {
            return bad(format!("{name} has {len} entries for {} pairs (one per pair, or none)", st.pairs.len()));
        }
    }
    for (k, probe) in st.probes.iter().enumerate() {
        let partner_ok = match probe.wall {
            Some(w) => (w as usize) < st.walls.len(),
            None => (probe.j as usize) < n,
        };
        if probe.i as usize >= n || !partner_ok {
            return bad(format!("contact probe {k}: grain {} or its partner out of range", probe.i));
        }
    }
    for (k, l) in st.loads.iter().enumerate() {
        if l.particle as usize >= n {
            return bad(format!("load {k}: particle {} out of range ({n} particles)", l.particle));
        }
        if !(l.force.iter().chain(l.torque.iter()).all(|c| c.is_finite())) {
            return bad(format!("load {k}: non-finite force or torque"));
        }
    }
    if !st.gravity.iter().all(|c| c.is_finite()) {
        return bad(format!("gravity {:?} m/s² must be finite", st.gravity.as_slice()));
    }
    for w in &st.walls {
        if w.material as usize >= st.materials.len() {
            return bad(format!("wall '{}': material index {} out of range", w.name, w.material));
        }
        if !(w.position.iter().chain(w.velocity.iter()).all(|c| c.is_finite())) {
            return bad(format!("wall '{}': non-finite position or velocity", w.name));
        }
        let shape_ok = match w.shape {
            super::walls::WallShape::HalfSpace { normal } => normal.iter().all(|c| c.is_finite()) && normal.norm() > 0.0,
            super::walls::WallShape::Cuboid { half_extents } => half_extents.iter().all(|c| c.is_finite() && *c > 0.0),
            super::walls::WallShape::CylinderInside { radius } => radius.is_finite() && radius > 0.0,
        };
        if !shape_ok {
            return bad(format!("wall '{}': shape {:?} needs a finite non-zero normal or positive finite sizes", w.name, w.shape));
        }
    }
    if let Some(c) = st.pairs.iter().find(|c| !(c.i < c.j && (c.j as usize) < n)) {
        return bad(format!("pair contact ({}, {}): not two particles i < j of {n}", c.i, c.j));
    }
    if let Some(c) = st.wall_contacts.iter().find(|c| c.grain as usize >= n || c.wall as usize >= st.walls.len()) {
        return bad(format!("wall contact of grain {} with wall {}: out of range", c.grain, c.wall));
    }
    if let Some(b) = st.bonds.bonds.iter().find(|b| !(b.i < b.j && (b.j as usize) < n)) {
        return bad(format!("bond ({}, {}): not two particles i < j of {n}", b.i, b.j));
    }
    for m in &st.membranes {
        if m.nodes.len() != m.rows * m.cols || m.nodes.iter().any(|&k| k as usize >= n) {
            return bad(format!("membrane '{}': {} nodes for {} × {}, or a node out of range", m.name, m.nodes.len(), m.rows, m.cols));
        }
    }
    if st.periodic.any() {
        let r_max = p.radius.iter().cloned().fold(0.0, f64::max);
        st.periodic.check(2.0 * r_max + st.skin).map_err(SimError::Invalid)?;
        // Bonds and membranes difference positions without the minimum image (their reference
        // lengths and node grids would need image flags): refused rather than wrong.
        if !st.bonds.bonds.is_empty() || !st.membranes.is_empty() {
            return bad(format!(
                "periodic box: {} bonds and {} membranes in the state; bonds and membranes across periodic axes are not supported",
                st.bonds.bonds.len(),
                st.membranes.len()
            ));
        }
    }
    Ok(())
}

/// How often, in steps, an automatic step is checked against the running critical step
/// between rows ([`Simulation::check_step_against_running_limit`]): one estimate (a pass over
/// the contacts and bonds, about one force pass) per 500 steps costs 0.2 % of the run
/// (`AutoModes`' Lanczos estimate: 16 steps' worth, 3 %). In 500 steps of a densifying packing
/// (`rolling_cs0_small`) the fastest mode's limit moved 0.4 %, the bound's up to 2.7 % (a new
/// contact at a grain with z others lowers the bound by up to 1 − √(z/(z+1))).
pub const AUTO_STEP_CHECK_STEPS: u64 = 500;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::rng::Rng;

    /// The merge into a new vector that `carry_pairs_over` replaces.
    fn merged(old: &[PairContact], keys: &[(u32, u32)]) -> Vec<PairContact> {
        let mut o = old.iter().peekable();
        keys.iter()
            .map(|&(i, j)| {
                while o.peek().is_some_and(|c| (c.i, c.j) < (i, j)) {
                    o.next();
                }
                let state = match o.peek() {
                    Some(c) if (c.i, c.j) == (i, j) => c.state,
                    _ => ContactState::default(),
                };
                PairContact { i, j, state }
            })
            .collect()
    }

    /// Sorted unique keys, each of `0..n × 0..n` kept with probability `keep`.
    fn keys(rng: &mut Rng, n: u32, keep: f64) -> Vec<(u32, u32)> {
        (0..n).flat_map(|i| (i + 1..n).map(move |j| (i, j))).filter(|_| rng.uniform() < keep).collect()
    }

    #[test]
    fn the_in_place_carry_over_keeps_every_surviving_state_and_opens_the_new_pairs() {
        let mut rng = Rng::new(11);
        let (mut carried, mut opened) = (0, 0);
        // Lists that shrink, grow, lose their ends, or are emptied: pairs that left, joined
        // and stayed interleave in every pattern.
        for (keep_old, keep_new) in [(0.5, 0.5), (0.9, 0.2), (0.2, 0.9), (0.0, 0.7), (0.7, 0.0), (1.0, 1.0)] {
            for _ in 0..20 {
                let old: Vec<PairContact> = keys(&mut rng, 30, keep_old)
                    .into_iter()
                    .map(|(i, j)| {
                        let mut state = ContactState { touching: true, normal_force: rng.uniform(), ..Default::default() };
                        state.tangential_spring.x = rng.uniform();
                        PairContact { i, j, state }
                    })
                    .collect();
                let new = keys(&mut rng, 30, keep_new);
                let mut st = SimState::new(vec![], 1e-6, 0.0, 1);
                st.pairs = old.clone();
                // Each pair's histories beside it carry its mark: they must move with it.
                st.pair_rolling =
                    old.iter().map(|c| RollingHistory { spring: Vector3::x() * c.state.normal_force, ..Default::default() }).collect();
                st.pair_dashpot = old.iter().map(|c| DashpotHistory { damper_force: c.state.normal_force, ..Default::default() }).collect();
                carry_pairs_over(&mut st, &new);
                let expected = merged(&old, &new);
                assert_eq!(st.pairs, expected, "keep {keep_old} → {keep_new}");
                // Histories kept for no pair are not made up (the next force pass fits them).
                let kept = if old.is_empty() { 0 } else { expected.len() };
                assert_eq!((st.pair_rolling.len(), st.pair_dashpot.len()), (kept, kept));
                for (k, c) in expected.iter().enumerate().take(kept) {
                    assert_eq!(st.pair_rolling[k].spring.x, c.state.normal_force, "pair {k}'s rolling history");
                    assert_eq!(st.pair_dashpot[k].damper_force, c.state.normal_force, "pair {k}'s dashpot record");
                }
                carried += expected.iter().filter(|c| c.state.touching).count();
                opened += expected.iter().filter(|c| !c.state.touching).count();
            }
        }
        assert!(carried > 1000 && opened > 1000, "both paths ran: {carried} carried, {opened} opened");
    }

    /// Checks a plan: the keys are the candidates (each once), and within each phase no grain
    /// belongs to rows of two different slabs. Returns how many rows each phase holds.
    fn check_plan(pairs: &[PairContact], walls: &[WallContact], slabs: usize, keys: &[DashpotKey], start: &[usize]) -> [usize; 2] {
        assert_eq!(start.len(), slabs + 1);
        assert_eq!(start[slabs], keys.len());
        assert_eq!(keys.len(), pairs.len() + walls.len());
        let mut seen = vec![false; keys.len()];
        for k in keys {
            let (index, expect) = if k.j == WALL_PARTNER {
                (pairs.len() + k.contact as usize, (walls[k.contact as usize].grain, WALL_PARTNER))
            } else {
                (k.contact as usize, (pairs[k.contact as usize].i, pairs[k.contact as usize].j))
            };
            assert_eq!((k.i, k.j), expect, "key {k:?} names another contact");
            assert!(!std::mem::replace(&mut seen[index], true), "contact {index} listed twice");
        }
        let mut rows = [0; 2];
        for (phase, list) in dashpot_phases(slabs).iter().enumerate() {
            let mut owner: std::collections::HashMap<u32, usize> = Default::default();
            for &s in list {
                for k in &keys[start[s]..start[s + 1]] {
                    rows[phase] += 1;
                    for g in [k.i, k.j] {
                        if g == WALL_PARTNER {
                            continue;
                        }
                        let o = *owner.entry(g).or_insert(s);
                        assert_eq!(o, s, "phase {phase}: grain {g} in rows of slabs {o} and {s}");
                    }
                }
            }
        }
        rows
    }

    #[test]
    fn no_dashpot_phase_holds_two_slabs_sharing_a_grain() {
        // A simple cubic lattice of 13³ = 2 197 unit-spaced grains (8 slabs: 2 197 / 256 grains,
        // rounded down to a power of two), each paired with its 18 neighbours within 1.5
        // (faces and edges of its cell), with walls on the faces x = 0 and x = 12.
        let m = 13;
        let x: Vec<Vector3<f64>> =
            (0..m * m * m).map(|k| Vector3::new((k / (m * m)) as f64, ((k / m) % m) as f64, (k % m) as f64)).collect();
        let mut pairs = vec![];
        let mut walls = vec![];
        for i in 0..x.len() {
            for j in i + 1..x.len() {
                if (x[j] - x[i]).norm_squared() <= 2.25 {
                    pairs.push(PairContact { i: i as u32, j: j as u32, state: ContactState::default() });
                }
            }
            for (wall, face) in [(0u16, 0.0), (1, (m - 1) as f64)] {
                if x[i].x == face {
                    walls.push(WallContact::open(i as u32, wall));
                }
            }
        }
        let (slabs, keys, start) = dashpot_plan(&pairs, &walls, &x);
        assert_eq!(slabs, 8);
        let rows = check_plan(&pairs, &walls, slabs, &keys, &start);
        eprintln!("{slabs} slabs, rows per phase {rows:?}, slab starts {start:?}");
        // Nearly equal grain counts per slab: each phase holds about half the rows.
        assert!(rows.iter().all(|&r| r > keys.len() / 4), "rows per phase {rows:?}");
        // A periodic chain of 2 048 grains (8 slabs): the seam pair (0, 2047) joins the first
        // and the last slab and belongs to the last, an odd one.
        let n = 2048;
        let x: Vec<Vector3<f64>> = (0..n).map(|k| Vector3::new(k as f64, 0.0, 0.0)).collect();
        let chain: Vec<PairContact> = (0..n as u32 - 1)
            .map(|k| (k, k + 1))
            .chain([(0, n as u32 - 1)])
            .map(|(i, j)| PairContact { i, j, state: ContactState::default() })
            .collect();
        let walls = [WallContact::open(5, 0)];
        let (slabs, keys, start) = dashpot_plan(&chain, &walls, &x);
        assert_eq!(slabs, 8);
        check_plan(&chain, &walls, slabs, &keys, &start);
        let seam = keys.iter().position(|k| (k.i, k.j) == (0, n as u32 - 1)).unwrap();
        assert!(seam >= start[7], "the seam pair sits in slab {}", start.iter().rposition(|&s| s <= seam).unwrap());
        // Pairs reaching across half the chain: no slab cut keeps them adjacent, so one slab.
        let far: Vec<PairContact> =
            (0..n as u32 / 2).map(|k| PairContact { i: k, j: k + n as u32 / 2, state: ContactState::default() }).collect();
        let (slabs, keys, start) = dashpot_plan(&far, &[], &x);
        assert_eq!(slabs, 1);
        check_plan(&far, &[], slabs, &keys, &start);
    }
}
