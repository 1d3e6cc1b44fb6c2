//! The saved state of a run ([`SimState`], serde, exact floats): everything that defines it
//! at one instant, for checkpoints and exact resume; scratch data lives in the simulation's
//! workspace ([`crate::dem::sim`]).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::bonds::BondSet;
use super::contact::{DashpotHistory, PairContact, RollingHistory, WallContact};
use super::material::{Material, PairTable};
use super::membrane::Membrane;
use super::particles::Particles;
use super::periodic::Periodic;
use super::rng::Rng;
use super::walls::Wall;

/// The energy account of a run, J.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EnergyLedger {
    /// Kinetic energy Σ ½mv² + ½Θω² after the last step.
    pub kinetic: f64,
    /// Elastic energy stored in all contact springs after the last step.
    pub elastic: f64,
    /// Cumulative frictional dissipation (sliding + plastic rolling).
    pub friction: f64,
    /// Cumulative viscous dissipation (normal, tangential and rolling dashpots).
    pub damping: f64,
    /// Cumulative work done on the grains by walls and velocity drives, signed.
    pub external_work: f64,
    /// Cumulative positive work of walls and drives: the energy they ever supplied.
    pub energy_input: f64,
    /// Cumulative work of gravity, signed (minus the change of potential energy).
    pub gravity_work: f64,
    /// Largest `gravity_work` so far: the potential energy gravity has released.
    pub gravity_released: f64,
    /// Mechanical energy at the start of the run.
    pub initial: f64,
    /// Cumulative elastic energy released by broken bonds.
    #[serde(default)]
    pub fracture: f64,
}

impl EnergyLedger {
    /// Kinetic plus elastic energy, J.
    pub fn mechanical(&self) -> f64 {
        self.kinetic + self.elastic
    }

    /// Energy dissipated by the laws, friction plus damping, J (fracture energy is not
    /// dissipation: see [`EnergyLedger::lost`]).
    pub fn dissipated(&self) -> f64 {
        self.friction + self.damping
    }

    /// Energy that left the mechanical account: dissipated (friction, damping) plus the
    /// elastic energy of broken bonds (fracture), J.
    pub fn lost(&self) -> f64 {
        self.dissipated() + self.fracture
    }

    /// Energy-balance residual R, J: the energy the integration created (positive) or lost
    /// (negative) beyond the laws' own dissipation and fracture; the guard checks its growth
    /// per window ([`crate::dem::sim::energy_tolerance`]).
    pub fn balance_residual(&self) -> f64 {
        self.mechanical() - self.gravity_work + self.lost() - self.initial - self.external_work
    }

    /// The energy the run was given, J: the scale the guard compares the residual with.
    pub fn supplied(&self) -> f64 {
        self.initial + self.energy_input + self.gravity_released
    }
}

/// Everything that defines a run at one instant; serialisable for checkpoints and exact
/// resume. Scratch data lives in the
/// simulation's workspace ([`crate::dem::sim`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimState {
    /// Simulated time, s.
    pub time: f64,
    /// Steps taken.
    pub step: u64,
    /// Time step Δt, s.
    pub dt: f64,
    /// Gravitational acceleration, m/s².
    pub gravity: Vector3<f64>,
    /// Verlet skin, m: extra distance in the neighbour lists (see [`crate::dem::neighbor`]).
    pub skin: f64,
    /// Run with Δt above the estimated critical step (stability studies); the guard still acts.
    pub allow_above_critical: bool,
    pub materials: Vec<Material>,
    pub particles: Particles,
    pub walls: Vec<Wall>,
    /// Candidate grain pairs with their histories, sorted by (i, j).
    pub pairs: Vec<PairContact>,
    /// The rolling histories of `pairs`, one per pair where a material pair has rolling
    /// resistance, else empty.
    #[serde(default)]
    pub pair_rolling: Vec<RollingHistory>,
    /// The implicit dashpots' records of `pairs`, one per pair under
    /// [`DashpotScheme::Implicit`], else empty.
    #[serde(default)]
    pub pair_dashpot: Vec<DashpotHistory>,
    /// Candidate grain–wall pairs with their histories, sorted by (grain, wall).
    pub wall_contacts: Vec<WallContact>,
    pub energy: EnergyLedger,
    pub rng: Rng,
    /// Grain pairs whose relative motion is integrated each step (contact-law curves).
    pub probes: Vec<ContactProbe>,
    /// Bonds, their binder and the break log.
    #[serde(default)]
    pub bonds: BondSet,
    /// Membranes with their confining pressure.
    #[serde(default)]
    pub membranes: Vec<Membrane>,
    /// Background viscous damping rate γ, 1/s: every free grain feels −γ m v and −γ Θ ω
    /// (strongly damped relaxation during specimen preparation; 0 while loading).
    #[serde(default)]
    pub background_damping: f64,
    /// How the normal dashpots D_n δ̇ are integrated.
    #[serde(default)]
    pub normal_dashpot: DashpotScheme,
    /// Constant external forces and torques on listed grains, added in the force stage of
    /// every step (MODEL.md §1: part of f_i, m_i in (4.1)).
    #[serde(default)]
    pub loads: Vec<ExternalLoad>,
    /// The common radius r_ij of a grain–wall contact.
    #[serde(default)]
    pub wall_radius: WallRadius,
    /// The branch length from a grain's centre to the contact point.
    #[serde(default)]
    pub lever_arm: LeverArm,
    /// Periodic axes and their box ([`Periodic`]); none by default (and then not written, so a
    /// state without it reads and writes as before).
    #[serde(default, skip_serializing_if = "Periodic::is_none")]
    pub periodic: Periodic,
    /// Which estimate of the stability limit the running critical step is
    /// ([`crate::dem::Simulation::running_critical_step`]): `time_step: Auto` follows it and the
    /// step check compares with it. Not written when it is the default bound, so states keep
    /// their bytes.
    #[serde(default, skip_serializing_if = "StepEstimate::is_bound")]
    pub step_estimate: StepEstimate,
}

/// The running estimate of the explicit step's stability limit (MODEL.md §8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum StepEstimate {
    /// Block Gershgorin over the touching contacts, bonds and springs
    /// ([`crate::dem::timestep::network_limit`]): a proven bound, 1.8 × strict in a dense packing.
    #[default]
    Bound,
    /// The network's fastest mode by Lanczos ([`crate::dem::timestep::modes_limit`]): sharp, so
    /// its safety factor must leave the margin the bound had (a Hertz contact that opens and
    /// closes fails at 0.89 of its exact limit).
    Modes,
}

impl StepEstimate {
    pub fn is_bound(&self) -> bool {
        *self == StepEstimate::Bound
    }
}

/// Where a contact's forces act: the branch length b from each body's centre to the contact
/// point, used for the torque b n × f_t and in the contact-point velocity
/// v_c = v_i − v_j + (b_i ω_i + b_j ω_j) × n (4.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum LeverArm {
    /// b = r − δ/2: both bodies use the middle of the overlap, one common contact point, so an
    /// isolated frictional pair conserves angular momentum to round-off (the `invariants`
    /// test). LAMMPS' `pair granular` takes the same torque arm (`dist_to_contact = radi -
    /// 0.5*delta`) but r in the velocity ([`LeverArm::Lammps`]).
    #[default]
    MidOverlap,
    /// b = r: the thesis's l_c = r_i n (MODEL.md §2). The two bodies' contact points differ by
    /// δ n, and a frictional pair gains δ n × f_t of angular momentum per step.
    Radius,
    /// LAMMPS' own mix (src/GRANULAR/pair_granular.cpp and fix_wall_gran.cpp, 29 Sep 2021 to
    /// 2023): r in the contact-point velocity, r − δ/2 in a grain pair's torque and r in a
    /// wall's. For stepping a packing exactly as LAMMPS does (`shearlab export lammps`, the
    /// cross-validation test); it neither conserves angular momentum nor follows the thesis.
    Lammps,
}

impl LeverArm {
    /// The torque arm b (m) of a body of radius `r` (m) in a grain pair at overlap `delta` (m).
    #[inline(always)]
    pub fn branch(self, r: f64, delta: f64) -> f64 {
        match self {
            LeverArm::MidOverlap | LeverArm::Lammps => r - 0.5 * delta,
            LeverArm::Radius => r,
        }
    }

    /// The arm b (m) in the contact-point velocity (b_i ω_i + b_j ω_j) × n, pairs and walls.
    #[inline(always)]
    pub fn velocity_branch(self, r: f64, delta: f64) -> f64 {
        match self {
            LeverArm::Lammps => r,
            arm => arm.branch(r, delta),
        }
    }

    /// The torque arm b (m) of a grain of radius `r` (m) on a wall at overlap `delta` (m).
    #[inline(always)]
    pub fn wall_branch(self, r: f64, delta: f64) -> f64 {
        match self {
            LeverArm::Lammps => r,
            arm => arm.branch(r, delta),
        }
    }
}

/// The common radius r_ij a grain–wall contact uses in (4.14)–(4.24): R* = r_ij/2 in the Hertz
/// and Mindlin laws (4.15), (4.17) and R = c_s r_ij in rolling resistance (4.20). m* = m_i
/// either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum WallRadius {
    /// r_ij = 2 r_i, R* = r_i (MODEL.md §2): the wall as the limit of a partner sphere whose
    /// radius goes to infinity, r_i r_j/(r_i + r_j) → r_i. LAMMPS does the same: `fix
    /// wall/gran` on a flat wall sets the wall radius to 0 and `GranularModel::check_contact`
    /// (src/GRANULAR/granular_model.cpp) then takes Reff = radi; Chung & Ooi's test 2 (case
    /// CO-T2, sphere on a rigid plane) is this convention.
    #[default]
    TwiceGrain,
    /// r_ij = r_i, R* = r_i/2: the grain's own radius taken as the common radius (the other
    /// reading of "r_ij" for a wall). Softer: a static Hertz overlap 2^{1/3} ≈ 1.26× deeper, an
    /// impact's peak force 2^{−1/5} ≈ 0.87× and duration 2^{1/5} ≈ 1.15×; half the rolling
    /// lever R.
    Grain,
}

impl WallRadius {
    /// R* (m) of a grain of radius `r` (m) against a wall.
    #[inline(always)]
    pub fn r_star(self, r: f64) -> f64 {
        match self {
            WallRadius::TwiceGrain => r,
            WallRadius::Grain => 0.5 * r,
        }
    }
}

/// A constant force and torque on one grain, applied at its centre every step (a dead load:
/// its direction does not follow the grain). Its work f·Δx + τ·Δϕ counts as external work.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ExternalLoad {
    pub particle: u32,
    /// Force, N.
    pub force: Vector3<f64>,
    /// Torque about the centre, N·m.
    pub torque: Vector3<f64>,
}

/// How the normal dashpots D_n δ̇ of (4.15), (4.16) are integrated (MODEL.md §8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum DashpotScheme {
    /// In the force pass with the end-of-step velocities predicted from the last forces:
    /// second order, but stable only for Δt < (2/ω)(√(1+ζ²) − ζ), which Table 5.1's
    /// D_n = 100 N·s/m (ζ ≈ 4 on the smallest linear-law pairs, ζ → ∞ at the first touch of a
    /// Hertz pair, whose stiffness starts at 0) makes 8× to 100× smaller than the spring limit.
    #[default]
    Explicit,
    /// After the closing kick, as impulses P_c = Δt D_n δ̇_c(t + Δt) solved with the end-of-step
    /// velocities (backward Euler over the step, projected SOR, P_c ≥ −Δt f_elastic so a
    /// contact never pulls). Backward Euler on a dashpot network only removes kinetic energy,
    /// whatever D_n Δt/m: the step is limited by the springs alone. First order in Δt for the
    /// dashpot (the split from the spring); see the `dashpots` tests.
    Implicit,
}

/// Relative motion of one grain pair or grain–wall pair, integrated while the pair touches:
/// what Fig 4.5 plots on its abscissae (the springs themselves saturate at the sliding and
/// rolling limits).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactProbe {
    pub i: u32,
    /// The partner grain; [`ContactProbe::WALL`] when the partner is `wall`.
    pub j: u32,
    /// The partner wall (index into `SimState::walls`), if the partner is a wall.
    #[serde(default)]
    pub wall: Option<u16>,
    /// Σ v_t Δt: relative tangential displacement of the contact points, m.
    pub tangential_displacement: Vector3<f64>,
    /// Σ Δϕ_r: relative rolling rotation (4.9), rad.
    pub rolling_angle: Vector3<f64>,
}

impl ContactProbe {
    /// A probe of the pair (i, j), starting from zero.
    pub fn new(i: usize, j: usize) -> Self {
        Self { i: i as u32, j: j as u32, wall: None, tangential_displacement: Vector3::zeros(), rolling_angle: Vector3::zeros() }
    }

    /// `j` of a probe whose partner is a wall.
    pub const WALL: u32 = u32::MAX;

    /// A probe of grain `i` against wall `wall`, starting from zero.
    pub fn with_wall(i: usize, wall: usize) -> Self {
        Self { wall: Some(wall as u16), j: Self::WALL, ..Self::new(i, 0) }
    }
}

/// The restitution one material pair realises ([`SimState::median_restitutions`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PairRestitution {
    /// The grain material and its partner (the same one, or a rigid material).
    pub grain: String,
    pub partner: String,
    /// m* of the pair of median grains (m/2), or of a median grain and a rigid partner (m), kg.
    pub m_star: f64,
    /// Force-end restitution; `None` for a constant D_n under Hertz (it falls with the speed).
    pub restitution: Option<f64>,
}

impl SimState {
    /// An empty state with the given materials, time step `dt` (s) and skin (m).
    pub fn new(materials: Vec<Material>, dt: f64, skin: f64, seed: u64) -> Self {
        Self {
            time: 0.0,
            step: 0,
            dt,
            gravity: Vector3::zeros(),
            skin,
            allow_above_critical: false,
            materials,
            particles: Particles::default(),
            walls: vec![],
            pairs: vec![],
            pair_rolling: vec![],
            pair_dashpot: vec![],
            wall_contacts: vec![],
            energy: EnergyLedger::default(),
            rng: Rng::new(seed),
            probes: vec![],
            bonds: BondSet::default(),
            membranes: vec![],
            background_damping: 0.0,
            normal_dashpot: DashpotScheme::Explicit,
            loads: vec![],
            wall_radius: WallRadius::TwiceGrain,
            lever_arm: LeverArm::MidOverlap,
            periodic: Periodic::none(),
            step_estimate: StepEstimate::Bound,
        }
    }

    /// The candidate entry of the grain pair (i, j), in either order.
    pub fn pair(&self, i: usize, j: usize) -> Option<&PairContact> {
        self.pair_index(i, j).map(|k| &self.pairs[k])
    }

    /// Where the grain pair (i, j), in either order, sits in `pairs`.
    pub fn pair_index(&self, i: usize, j: usize) -> Option<usize> {
        let key = (i.min(j) as u32, i.max(j) as u32);
        self.pairs.binary_search_by_key(&key, |c| (c.i, c.j)).ok()
    }

    /// The rolling history of pair `k` of `pairs` (at rest where the scene has no rolling
    /// resistance).
    pub fn pair_rolling(&self, k: usize) -> RollingHistory {
        self.pair_rolling.get(k).copied().unwrap_or_default()
    }

    /// The candidate entry of grain `grain` against wall `wall`.
    pub fn wall_contact(&self, grain: usize, wall: usize) -> Option<&WallContact> {
        let key = (grain as u32, wall as u16);
        self.wall_contacts.binary_search_by_key(&key, |c| (c.grain, c.wall)).ok().map(|k| &self.wall_contacts[k])
    }

    /// What the median free grain of every grain material rebounds with against another one and
    /// against each rigid material ([`crate::dem::material::PairNormal::restitution`]): how a
    /// scene's `Coefficient(D_n)` or `Restitution(e)` reads as e.
    pub fn median_restitutions(&self, table: &PairTable) -> Vec<PairRestitution> {
        let p = &self.particles;
        let mut out = vec![];
        for (a, grain) in self.materials.iter().enumerate().filter(|(_, m)| !m.rigid) {
            let mut masses: Vec<f64> =
                (0..p.len()).filter(|&i| p.material[i] as usize == a && p.motion[i].is_free()).map(|i| p.mass[i]).collect();
            if masses.is_empty() {
                continue;
            }
            masses.sort_by(f64::total_cmp);
            let m = masses[masses.len() / 2];
            for (b, other) in self.materials.iter().enumerate().filter(|&(b, o)| b == a || o.rigid) {
                let Some(pair) = table.try_get(a as u16, b as u16) else { continue };
                let m_star = if b == a { 0.5 * m } else { m };
                out.push(PairRestitution {
                    grain: grain.name.clone(),
                    partner: other.name.clone(),
                    m_star,
                    restitution: pair.normal.restitution(m_star),
                });
            }
        }
        out
    }

    /// Number of touching contacts (grain pairs, grain–wall).
    pub fn contact_count(&self) -> (usize, usize) {
        (self.pairs.iter().filter(|c| c.state.touching).count(), self.wall_contacts.iter().filter(|c| c.state.touching).count())
    }

    /// Touching contacts of each particle (grains and walls): its coordination number.
    pub fn touching_per_particle(&self) -> Vec<f64> {
        let mut z = vec![0.0; self.particles.len()];
        for c in self.pairs.iter().filter(|c| c.state.touching) {
            z[c.i as usize] += 1.0;
            z[c.j as usize] += 1.0;
        }
        for c in self.wall_contacts.iter().filter(|c| c.state.touching) {
            z[c.grain as usize] += 1.0;
        }
        z
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dissipated_energy_is_friction_and_damping_and_fracture_is_its_own() {
        // issue #16: `dissipated()` also counted the fracture energy of broken bonds.
        let e = EnergyLedger { friction: 2.0, damping: 3.0, fracture: 7.0, kinetic: 1.0, initial: 13.0, ..Default::default() };
        assert_eq!(e.dissipated(), 5.0);
        assert_eq!(e.lost(), 12.0);
        // 1 J kinetic + 12 J lost = the 13 J it started with: nothing created.
        assert_eq!(e.balance_residual(), 0.0);
    }
}
