//! Where methods fail (issue #14, item 2; MODEL.md §8): the time step, as a multiple of the
//! project's own estimate of the stability limit, at which each integration scheme goes
//! unstable on five oscillators, each the stiffest part of some scene:
//!
//! - (a) [`LimitCase::HertzPair`]: an undamped Hertz grain (CO-T1's glass, r = 10 mm)
//!   released at rest from twice its equilibrium overlap on a fixed one, under 1 000 m/s²;
//! - (b) [`LimitCase::OverDampedPair`]: the smallest grain pair of Table 5.1 (r = 0.08 mm,
//!   ρ = 1.5 g/mm³, linear K_n = 94 000 N/mm, D_n = 100 N·s/m: ζ = D_n/(2√(m* K_n)) = 4.07),
//!   two free grains pressed together by equal and opposite loads, released at half the
//!   equilibrium overlap;
//! - (c) [`LimitCase::BondedChain`]: six grains (r = 0.2 mm) in a line, Table 5.1's binder
//!   between neighbours, every grain given a random velocity and spin;
//! - (d) [`LimitCase::Membrane`]: a 6 × 6 membrane sheet (springs only, p = 0), random node
//!   velocities;
//! - (e) [`LimitCase::DensePacking`]: a dense Hertz–Mindlin packing confined by six walls,
//!   its radii inflated until it carries z ≈ 6 contacts per grain.
//!
//! Each case is measured against the contact network's limit at the start
//! ([`crate::dem::Simulation::network_limit`]: block Gershgorin over the touching contacts,
//! with the explicit dashpots' rates, the bonds' beam modes and dampers and the membrane
//! springs summed per grain), the project's running bound and meant as a lower bound of the
//! true limit; how far above 1 a scheme fails says how conservative it is. Each row also gives
//! the failing Δt over the same case's undamped springs' limit (one Δt for every scheme of a
//! case, so an explicit damped scheme's early failure shows), over the set-up estimate
//! (`FractionOfCritical`'s: one contact, bond or membrane at a time) and over the running
//! critical step that `Auto` and the step check use
//! ([`crate::dem::Simulation::running_critical_step`]).
//!
//! A run "fails" when the guard stops it within [`HORIZON_STEPS`] steps (energy created
//! without a source, a non-finite value, an overlap beyond the bound, a grain leaving the
//! domain); the first failing ratio is bracketed on a √2 grid and bisected.

use nalgebra::Vector3;
use serde::Serialize;

use crate::dem::bonds::BondParams;
use crate::dem::laws::bond::BondMaterial;
use crate::dem::material::{Material, NormalDamping, NormalLawKind, TangentialStiffness};
use crate::dem::membrane::Membrane;
use crate::dem::particles::Motion;
use crate::dem::state::{DashpotScheme, ExternalLoad};
use crate::dem::timestep::StepLimit;
use crate::dem::{SimState, Simulation};
use crate::prep::packing::{box_of_walls, random_dense_packing};

/// Steps each trial runs: beyond the limit Verlet's amplification per step is at least
/// 1 + 2√(2ε) at ε above it (ε = 10⁻³: 1.09), so a round-off seed reaches the guard's
/// thresholds within a few hundred steps; below it nothing grows.
pub const HORIZON_STEPS: u64 = 2000;

/// The ratio grid the first failure is bracketed on (√2 apart), and the bisection steps
/// after it: (√2)^(1/2⁶), a resolution of 0.55 %.
pub const RATIO_GRID: [f64; 13] = [0.5, 0.707, 1.0, 1.414, 2.0, 2.828, 4.0, 5.657, 8.0, 11.31, 16.0, 22.63, 32.0];
pub const BISECTIONS: u32 = 6;

/// The oscillators of MODEL.md §8's list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum LimitCase {
    HertzPair,
    OverDampedPair,
    BondedChain,
    Membrane,
    DensePacking,
}

/// The integration choice a case is run with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum LimitScheme {
    /// No damping anywhere: velocity Verlet on the springs alone.
    Undamped,
    /// The case's damping (normal dashpots, or ζ_b = 0.02 in the bonds) in the explicit force.
    ExplicitDamping,
    /// The same normal dashpots solved implicitly after the kick ([`DashpotScheme::Implicit`]).
    ImplicitDamping,
}

impl LimitCase {
    pub const ALL: [LimitCase; 5] =
        [LimitCase::HertzPair, LimitCase::OverDampedPair, LimitCase::BondedChain, LimitCase::Membrane, LimitCase::DensePacking];

    pub fn label(&self) -> &'static str {
        match self {
            LimitCase::HertzPair => "(a) undamped Hertz pair",
            LimitCase::OverDampedPair => "(b) over-damped Table 5.1 pair",
            LimitCase::BondedChain => "(c) bonded chain",
            LimitCase::Membrane => "(d) membrane springs",
            LimitCase::DensePacking => "(e) dense confined packing",
        }
    }

    /// The schemes that apply: a bond's damping is always explicit, a membrane has none.
    pub fn schemes(&self) -> &'static [LimitScheme] {
        match self {
            LimitCase::HertzPair | LimitCase::Membrane => &[LimitScheme::Undamped],
            LimitCase::OverDampedPair => &[LimitScheme::ExplicitDamping, LimitScheme::ImplicitDamping],
            LimitCase::BondedChain => &[LimitScheme::Undamped, LimitScheme::ExplicitDamping],
            LimitCase::DensePacking => &[LimitScheme::Undamped, LimitScheme::ExplicitDamping, LimitScheme::ImplicitDamping],
        }
    }

    /// The documented stable limit as a multiple of the network estimate at the start: 1
    /// (the estimate is a lower bound of the linearised system's limit), except for the Hertz
    /// pair, whose contact opens and closes: Verlet's overshoot carries the overlap past its
    /// start, the Hertz tangent stiffens with it, and the run fails at 0.89 of the start's
    /// estimate (measured by this suite); 0.85 leaves that margin. `Auto(safety)` re-estimates
    /// only at output rows, so a bouncing Hertz contact wants safety ≤ 0.85.
    pub fn documented_limit(&self) -> f64 {
        if *self == LimitCase::HertzPair { 0.85 } else { 1.0 }
    }

    /// The documented stable limit as a multiple of the fastest-mode estimate at the start
    /// (`time_step: AutoModes`' estimate, [`crate::dem::Simulation::modes_limit`]), which is
    /// sharp: a case fails within 10 % of it. 0.85 for the Hertz pair, as above; 0.95 for the
    /// others: the membrane sheet's run is stopped at 0.992 of it, still below the linear limit,
    /// because near the limit Verlet's energy error grows as 1/(1 − (ω_max Δt/2)²) and passes
    /// the guard's tolerance.
    pub fn documented_modes_limit(&self) -> f64 {
        if *self == LimitCase::HertzPair { 0.85 } else { 0.95 }
    }

    /// The case's initial state with `scheme` (Δt a placeholder; [`run_at`] sets it). `grains`
    /// sizes the dense packing (e) only.
    pub fn state(&self, scheme: LimitScheme, grains: usize) -> SimState {
        let mut st = match self {
            LimitCase::HertzPair => hertz_pair(),
            LimitCase::OverDampedPair => over_damped_pair(),
            LimitCase::BondedChain => bonded_chain(),
            LimitCase::Membrane => membrane_sheet(),
            LimitCase::DensePacking => dense_packing(grains),
        };
        if scheme == LimitScheme::Undamped {
            without_damping(&mut st);
        }
        st.normal_dashpot = if scheme == LimitScheme::ImplicitDamping { DashpotScheme::Implicit } else { DashpotScheme::Explicit };
        st.allow_above_critical = true;
        st
    }
}

/// No normal dashpots and no bond dampers: the springs alone.
fn without_damping(st: &mut SimState) {
    for m in &mut st.materials {
        m.normal_damping = NormalDamping::None;
    }
    if let Some(params) = &mut st.bonds.params {
        params.damping_ratio = 0.0;
    }
}

impl LimitScheme {
    pub fn label(&self) -> &'static str {
        match self {
            LimitScheme::Undamped => "undamped",
            LimitScheme::ExplicitDamping => "explicit damping",
            LimitScheme::ImplicitDamping => "implicit dashpots",
        }
    }
}

/// CO-T1's glass: kg/m³, Pa.
fn glass() -> Material {
    Material::elastic("glass", 2800.0, 4.8e10, 0.2)
}

fn hertz_pair() -> SimState {
    let (r, g): (f64, f64) = (0.01, 1000.0);
    let mat = glass();
    let m = mat.density * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
    // Static Hertz overlap on a fixed equal sphere: m g = (4/3) E* √R* δ^(3/2), R* = r/2.
    let e_star = mat.youngs_modulus / (2.0 * (1.0 - mat.poisson_ratio.powi(2)));
    let delta_eq = (m * g / (4.0 / 3.0 * e_star * (0.5 * r).sqrt())).powf(2.0 / 3.0);
    let mut st = SimState::new(vec![mat], 1e-9, 1e-4, 1);
    st.gravity = Vector3::new(0.0, 0.0, -g);
    let a = st.particles.push(Vector3::zeros(), r, 2800.0, 0);
    st.particles.motion[a] = Motion::FIXED;
    st.particles.push(Vector3::new(0.0, 0.0, 2.0 * r - 2.0 * delta_eq), r, 2800.0, 0);
    st
}

/// Table 5.1's grain on the linear law (its rolling-study variant): density kg/m³ (mass
/// scaled), K_n N/m, D_n N·s/m, K_t N/m.
fn table_5_1_grain() -> Material {
    Material {
        normal_law: NormalLawKind::Linear,
        linear_stiffness: Some(9.4e7),
        normal_damping: NormalDamping::Coefficient(100.0),
        tangential_stiffness: TangentialStiffness::Constant(5.0e5),
        static_friction: 0.24,
        dynamic_friction: 0.166,
        ..Material::elastic("sand", 1.5e6, 9.4e10, 0.1)
    }
}

fn over_damped_pair() -> SimState {
    let r = 0.08e-3;
    let mat = table_5_1_grain();
    let k = mat.linear_stiffness.unwrap();
    let density = mat.density;
    let mut st = SimState::new(vec![mat], 1e-12, 0.1 * r, 1);
    // Pressed to δ_eq = 0.01 r by ±F; released at rest from δ_eq/2.
    let delta_eq = 0.01 * r;
    let f = k * delta_eq;
    let a = st.particles.push(Vector3::new(-r + 0.25 * delta_eq, 0.0, 0.0), r, density, 0);
    let b = st.particles.push(Vector3::new(r - 0.25 * delta_eq, 0.0, 0.0), r, density, 0);
    st.loads.push(ExternalLoad { particle: a as u32, force: Vector3::new(f, 0.0, 0.0), torque: Vector3::zeros() });
    st.loads.push(ExternalLoad { particle: b as u32, force: Vector3::new(-f, 0.0, 0.0), torque: Vector3::zeros() });
    st
}

fn bonded_chain() -> SimState {
    let r = 0.2e-3;
    let mat = Material { normal_damping: NormalDamping::None, ..table_5_1_grain() };
    let density = mat.density;
    let mut st = SimState::new(vec![mat], 1e-12, 0.1 * r, 7);
    // 1 % apart: the bonds span the centres, no contact forms.
    for k in 0..6 {
        st.particles.push(Vector3::new(k as f64 * 2.02 * r, 0.0, 0.0), r, density, 0);
    }
    let pairs: Vec<(usize, usize)> = (0..5).map(|k| (k, k + 1)).collect();
    let params = BondParams { material: BondMaterial::table_5_1(), damping_ratio: 0.02 };
    st.bonds.create_listed(&st.particles, params, &pairs, 0.0);
    stir(&mut st, 1e-3, 1e-3 / r);
    st
}

fn membrane_sheet() -> SimState {
    let s = 1e-3;
    let mat = Material { self_contact: false, ..Material::elastic("membrane", 1000.0, 1e7, 0.3) };
    let mut st = SimState::new(vec![mat], 1e-12, 0.1 * s, 11);
    let (rows, cols) = (6, 6);
    let mut nodes = vec![];
    for r in 0..rows {
        for c in 0..cols {
            nodes.push(st.particles.push(Vector3::new(0.0, c as f64 * s, r as f64 * s), 0.4 * s, 1000.0, 0) as u32);
        }
    }
    let sheet = Membrane::new("sheet", &st.particles, nodes, rows, cols, Vector3::x(), 0.0, 100.0);
    st.membranes.push(sheet);
    stir(&mut st, 1e-3, 0.0);
    st
}

/// Random velocities (each component uniform in ±`speed`, m/s) and spins (±`spin`, rad/s)
/// from the state's own generator.
fn stir(st: &mut SimState, speed: f64, spin: f64) {
    for i in 0..st.particles.len() {
        let rng = &mut st.rng;
        let v = Vector3::new(rng.range(-speed, speed), rng.range(-speed, speed), rng.range(-speed, speed));
        let w = Vector3::new(rng.range(-spin, spin), rng.range(-spin, spin), rng.range(-spin, spin));
        st.particles.velocity[i] = v;
        st.particles.angular_velocity[i] = w;
    }
}

/// Radius factor applied after packing: raises the mean coordination of the walled random
/// packing from 4.4 to about 6 (measured by [`contacts_per_grain`] in the suite's rows).
pub const PACKING_INFLATION: f64 = 1.012;

fn dense_packing(grains: usize) -> SimState {
    let r0 = 0.15e-3;
    let mat = Material {
        normal_damping: NormalDamping::Restitution(0.5),
        tangential_stiffness: TangentialStiffness::Mindlin,
        static_friction: 0.5,
        dynamic_friction: 0.5,
        ..Material::elastic("grain", 2500.0, 7.0e10, 0.3)
    };
    let wall = Material { rigid: true, ..Material::elastic("wall", 2500.0, 7.0e10, 0.3) };
    let mut st = SimState::new(vec![mat, wall], 1e-12, 0.1 * r0, 3);
    let (x, radii, side, _, _) = random_dense_packing(grains, r0, 0.1, 0.6, 0.01, 5000, &mut st.rng);
    for (x, r) in x.into_iter().zip(radii) {
        st.particles.push(x, PACKING_INFLATION * r, 2500.0, 0);
    }
    st.walls = box_of_walls(side, 1);
    st
}

/// Touching contacts per free grain, walls included (each pair counts for both grains).
pub fn contacts_per_grain(sim: &Simulation) -> f64 {
    let st = &sim.state;
    let pairs = st.pairs.iter().filter(|c| c.state.touching).count();
    let walls = st.wall_contacts.iter().filter(|c| c.state.touching).count();
    let free = (0..st.particles.len()).filter(|&i| st.particles.motion[i].is_free()).count().max(1);
    (2 * pairs + walls) as f64 / free as f64
}

/// The estimates of one case and scheme, s.
#[derive(Debug, Clone, Serialize)]
pub struct Estimates {
    /// The reference limit and its mode.
    pub limit: f64,
    pub mode: String,
    /// The same case's undamped springs' limit (the reference without its normal dashpots and
    /// bond dampers).
    pub undamped: f64,
    /// The running critical step at the start (`Auto`'s and the step check's).
    pub running: f64,
    /// The set-up estimate's smallest spring limit (per contact law, bond or membrane, before
    /// any contact network exists: what `FractionOfCritical` scales) and its mode.
    pub setup: f64,
    pub setup_mode: String,
    /// The network's fastest mode (Lanczos, with the same dampers' rate:
    /// [`crate::dem::Simulation::modes_limit`], what `AutoModes` follows).
    pub modes: f64,
    pub contacts_per_grain: f64,
}

fn network(sim: &Simulation) -> Result<(f64, String), String> {
    sim.network_limit().map(|l| (l.dt, l.mode)).ok_or_else(|| "nothing touches, is bonded or held by a spring".to_string())
}

/// The estimates of a case's state `st` ([`LimitCase::state`]).
pub fn estimates(st: &SimState) -> Result<Estimates, String> {
    // One step at the placeholder Δt builds the neighbour lists the network limit reads.
    let probe = |st: SimState| -> Result<Simulation, String> {
        let mut sim = Simulation::new(st, 1).map_err(|e| e.to_string())?;
        sim.run_steps(1).map_err(|e| e.to_string())?;
        Ok(sim)
    };
    let damped = probe(st.clone())?;
    let (limit, mode) = network(&damped)?;
    let mut springs = st.clone();
    without_damping(&mut springs);
    let (undamped, _) = network(&probe(springs)?)?;
    let running = damped.running_critical_step().map_or(f64::NAN, |l| l.dt);
    let setup = damped.critical_time_step().springs.into_iter().next().unwrap_or(StepLimit { dt: f64::NAN, mode: "none".into() });
    Ok(Estimates {
        limit,
        mode,
        undamped,
        running,
        setup: setup.dt,
        setup_mode: setup.mode,
        modes: damped.modes_limit().map_or(f64::NAN, |l| l.dt),
        contacts_per_grain: contacts_per_grain(&damped),
    })
}

/// One trial: the case at Δt = `ratio` × its reference limit for [`HORIZON_STEPS`] steps.
#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    pub ratio: f64,
    /// Largest energy-balance residual over the run as a fraction of the energy supplied (the
    /// guard's measure; a bounded run keeps it small).
    pub residual: f64,
    /// The guard's message when it stopped the run, and the Δt ratio it reported.
    pub failure: Option<String>,
    pub reported_ratio: f64,
}

/// Runs `st` at Δt = `dt` for `steps` steps.
pub fn run_at(st: &SimState, dt: f64, ratio: f64, steps: u64) -> Result<Trial, String> {
    let mut st = st.clone();
    st.dt = dt;
    let mut sim = Simulation::new(st, 1).map_err(|e| e.to_string())?;
    let mut residual = 0.0f64;
    for _ in 0..steps {
        match sim.step() {
            Ok(()) => {
                let e = &sim.state.energy;
                residual = residual.max(e.balance_residual().abs() / e.supplied().max(f64::MIN_POSITIVE));
            }
            Err(err) => {
                let e = &sim.state.energy;
                let at_stop = e.balance_residual().abs() / e.supplied().max(f64::MIN_POSITIVE);
                return Ok(Trial {
                    ratio,
                    residual: if at_stop.is_finite() { residual.max(at_stop) } else { f64::INFINITY },
                    failure: Some(err.to_string()),
                    reported_ratio: err.dt_ratio(),
                });
            }
        }
    }
    Ok(Trial { ratio, residual, failure: None, reported_ratio: f64::NAN })
}

/// One case and scheme, measured.
#[derive(Debug, Clone, Serialize)]
pub struct LimitRow {
    pub case: LimitCase,
    pub scheme: LimitScheme,
    pub estimates: Estimates,
    /// Largest ratio that ran bounded, and the smallest that failed (NaN if none up to the
    /// grid's end).
    pub stable_ratio: f64,
    pub failing_ratio: f64,
    /// The guard's message at `failing_ratio`.
    pub failure: Option<String>,
    /// Every trial, in the order run.
    pub trials: Vec<Trial>,
}

impl LimitRow {
    /// The failing Δt over the undamped springs' limit of the same case.
    pub fn failing_over_undamped(&self) -> f64 {
        self.failing_ratio * self.estimates.limit / self.estimates.undamped
    }

    /// The failing Δt over the set-up estimate's smallest spring limit.
    pub fn failing_over_setup(&self) -> f64 {
        self.failing_ratio * self.estimates.limit / self.estimates.setup
    }

    /// The failing Δt over the running critical step at the start.
    pub fn failing_over_running(&self) -> f64 {
        self.failing_ratio * self.estimates.limit / self.estimates.running
    }

    /// The failing Δt over the fastest-mode limit at the start (`AutoModes`' estimate).
    pub fn failing_over_modes(&self) -> f64 {
        self.failing_ratio * self.estimates.limit / self.estimates.modes
    }
}

/// Brackets and bisects the first failing ratio of `case` under `scheme`.
pub fn find_limit(case: LimitCase, scheme: LimitScheme, grains: usize, steps: u64) -> Result<LimitRow, String> {
    let st = case.state(scheme, grains);
    let estimates = estimates(&st)?;
    let mut trials = vec![];
    let trial = |ratio: f64, trials: &mut Vec<Trial>| -> Result<bool, String> {
        let t = run_at(&st, ratio * estimates.limit, ratio, steps)?;
        let failed = t.failure.is_some();
        trials.push(t);
        Ok(failed)
    };
    let (mut lo, mut hi) = (f64::NAN, f64::NAN);
    for &r in &RATIO_GRID {
        if trial(r, &mut trials)? {
            hi = r;
            break;
        }
        lo = r;
    }
    if hi.is_finite() && lo.is_finite() {
        for _ in 0..BISECTIONS {
            let mid = (lo * hi).sqrt();
            if trial(mid, &mut trials)? { hi = mid } else { lo = mid }
        }
    }
    let failure = trials.iter().find(|t| t.ratio == hi).and_then(|t| t.failure.clone());
    Ok(LimitRow { case, scheme, estimates, stable_ratio: lo, failing_ratio: hi, failure, trials })
}

/// Every case and scheme; `grains` sizes the dense packing.
pub fn limits_suite(grains: usize, steps: u64) -> Result<Vec<LimitRow>, String> {
    let mut rows = vec![];
    for case in LimitCase::ALL {
        for &scheme in case.schemes() {
            rows.push(find_limit(case, scheme, grains, steps).map_err(|e| format!("{} {}: {e}", case.label(), scheme.label()))?);
        }
    }
    Ok(rows)
}
