//! Scene files, format v1: typed RON, unknown fields rejected, values in SI or in the
//! thesis's consistent {mm, g, ms} system, converted to SI on load.
//!
//! A bad scene gets an error naming the file, line and column, the field path and the value
//! (`scenes/x.ron:12:31: materials[0].poisson_ratio = 0.7: must lie in (-1, 0.5)`). Values
//! that are wrong on their own are caught while parsing (so the position is exact); those that
//! are wrong only together with others (an unknown material name, μ_d > μ_s, a time step above
//! the critical one) are checked after parsing and located by searching the text for the field.

use std::fmt;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::{Deserialize, Deserializer, Serialize};

use crate::dem::bonds::BondParams;
use crate::dem::laws::bond::BondMaterial;
use crate::dem::material::{HertzModulus, Material, NormalDamping, NormalLawKind, TangentialStiffness};
use crate::dem::state::{ContactProbe, ExternalLoad, StepEstimate};
use crate::dem::{Motion, SimState, Simulation, Wall, WallShape};
use crate::lab::experiment::{ExperimentPlan, Stage};
use crate::prep::grading::Grading;
use crate::prep::packing::{LatticePacking, box_of_walls, fill_lattice, random_dense_packing};
use crate::prep::specimen::Drive;
use crate::prep::specimen::{Shape, SpecimenPlan, prepare};

/// The unit system a scene's numbers are written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Units {
    /// SI: m, kg, s, N, Pa, kg/m³, N/m, N·s/m.
    #[default]
    SI,
    /// The thesis's consistent system {mm, g, ms} (MODEL.md §9): lengths in mm, masses in g,
    /// times in ms, hence forces in N, stresses in N/mm² = MPa, densities in g/mm³,
    /// stiffnesses in N/mm, damping in N·ms/mm = N·s/m, velocities in mm/ms = m/s,
    /// angular velocities in rad/ms, accelerations in mm/ms² = 1000 m/s².
    Thesis,
}

/// Physical dimension of a scene value, for unit conversion.
#[derive(Debug, Clone, Copy)]
pub enum Dim {
    Length,
    Time,
    Velocity,
    AngularVelocity,
    Acceleration,
    Stress,
    Density,
    Stiffness,
    Damping,
    Force,
    Torque,
}

impl Units {
    /// Factor that turns a value of dimension `d` in these units into SI.
    pub fn factor(self, d: Dim) -> f64 {
        let (l, m, t) = match self {
            Units::SI => (1.0, 1.0, 1.0),
            Units::Thesis => (1e-3, 1e-3, 1e-3),
        };
        match d {
            Dim::Length => l,
            Dim::Time => t,
            Dim::Velocity => l / t,
            Dim::AngularVelocity => 1.0 / t,
            Dim::Acceleration => l / (t * t),
            Dim::Stress => m / (l * t * t),
            Dim::Density => m / (l * l * l),
            Dim::Stiffness => m / (t * t),
            Dim::Damping => m / t,
            Dim::Force => m * l / (t * t),
            Dim::Torque => m * l * l / (t * t),
        }
    }
}

macro_rules! checked_f64 {
    ($(#[$doc:meta])* $name:ident, $check:expr, $what:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Serialize)]
        #[serde(transparent)]
        pub struct $name(pub f64);
        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let v = f64::deserialize(d)?;
                let ok: fn(f64) -> bool = $check;
                if v.is_finite() && ok(v) { Ok($name(v)) } else { Err(serde::de::Error::custom(format!("value {v} {}", $what))) }
            }
        }
    };
}

checked_f64!(
    /// A finite value > 0.
    Positive, |v| v > 0.0, "must be positive and finite"
);
checked_f64!(
    /// A finite value ≥ 0.
    NonNegative, |v| v >= 0.0, "must be non-negative and finite"
);
checked_f64!(
    /// A Poisson ratio in (−1, 0.5).
    Poisson, |v| v > -1.0 && v < 0.5, "must lie in (-1, 0.5)"
);
checked_f64!(
    /// A coefficient of restitution in (0, 1].
    Restitution, |v| v > 0.0 && v <= 1.0, "must lie in (0, 1]"
);
checked_f64!(
    /// A fraction in (0, 1].
    Fraction, |v| v > 0.0 && v <= 1.0, "must lie in (0, 1]"
);

/// A 3-vector written as `(x, y, z)`.
pub type Vec3Spec = (f64, f64, f64);

/// The most grains (particles, packed, specimen and membrane nodes) a scene may ask for. A grain
/// costs ~2 kB in a run (its 13 state arrays ~0.3 kB, the workspace's copies ~0.2 kB, and ~8
/// listed contacts of ~0.18 kB with their force slots), so 1e7 grains need ~20 GB: more than
/// any machine we run on (a larger count aborted on allocation, issue #16). The largest
/// shipped specimen has 8 160.
pub const MAX_GRAINS: usize = 10_000_000;

/// The largest length (coordinate, radius, box or specimen size, gap, spacing) a scene may
/// give, m: 1 km. Grains are sand to boulders; above this the cubes in the laws and the
/// packings (r³, side³, cells per edge³) leave the range where f64 sums stay exact to 1e-16
/// of their terms, and 1e308 overflowed to infinity (a capacity overflow in the inflation's
/// grid, a hang in the random packing, issue #16).
pub const MAX_LENGTH: f64 = 1e3;

/// The most time steps a run may take: duration / Δt. The longest shipped run (the full
/// bonded biaxial test) takes ~2e6 steps; 1e10 steps of the smallest scene (two grains,
/// ~1 µs a step) are ~3 h, of a specimen years. A Δt of 1e-300 s asked for 1e297 steps.
pub const MAX_STEPS: f64 = 1e10;

/// Solid fraction of a face-centred-cubic lattice of equal touching spheres, π/(3√2): a
/// lattice packing cannot be denser without every neighbour pair overlapping.
pub const FCC_SOLID_FRACTION: f64 = 0.740_480_489_693_061;

/// Whether a wall name can stand in a CSV header (`wall_<name>_fx`) and a recording's entity
/// path unquoted: no comma, quote, slash or control character, not empty.
fn plain_name(name: &str) -> bool {
    !name.is_empty() && !name.chars().any(|c| c.is_control() || matches!(c, ',' | '"' | '\'' | '/' | '\\'))
}

fn finite3(v: Vec3Spec) -> bool {
    v.0.is_finite() && v.1.is_finite() && v.2.is_finite()
}

fn within3(v: Vec3Spec, bound: f64) -> bool {
    finite3(v) && v.0.abs() <= bound && v.1.abs() <= bound && v.2.abs() <= bound
}

fn vec3(v: Vec3Spec, f: f64) -> Vector3<f64> {
    Vector3::new(v.0, v.1, v.2) * f
}

/// Normal damping as written in a scene.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum DampingSpec {
    #[default]
    None,
    /// D_n in N·s/m (SI) or N·ms/mm (thesis units, the same number).
    Coefficient(NonNegative),
    /// Target coefficient of restitution (see [`NormalDamping::Restitution`]).
    Restitution(Restitution),
}

/// Tangential stiffness as written in a scene.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum TangentialSpec {
    /// K_t in N/m (SI) or N/mm (thesis).
    Constant(NonNegative),
    /// K_t = 8 G* √(R* δ).
    #[default]
    Mindlin,
}

fn default_rolling_limit() -> Positive {
    Positive(2.1)
}

/// A material (MODEL.md §3–5, §9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    pub name: String,
    /// kg/m³ or g/mm³. Walls ignore it.
    pub density: Positive,
    /// Pa or MPa.
    pub youngs_modulus: Positive,
    pub poisson_ratio: Poisson,
    /// A rigid wall material: no compliance of its own.
    #[serde(default)]
    pub rigid: bool,
    #[serde(default = "default_normal_law")]
    pub normal_law: NormalLawKind,
    #[serde(default)]
    pub modulus: HertzModulus,
    /// K_n^lin in N/m or N/mm: the linear law's stiffness, also used by rolling resistance.
    #[serde(default)]
    pub linear_stiffness: Option<Positive>,
    #[serde(default)]
    pub normal_damping: DampingSpec,
    #[serde(default)]
    pub tangential_stiffness: TangentialSpec,
    /// D_t in N·s/m (N·ms/mm).
    #[serde(default = "zero")]
    pub tangential_damping: NonNegative,
    #[serde(default = "zero")]
    pub static_friction: NonNegative,
    /// Defaults to the static coefficient.
    #[serde(default)]
    pub dynamic_friction: Option<NonNegative>,
    /// c_s of (4.20); 0 = no rolling resistance.
    #[serde(default = "zero")]
    pub rolling_shape: NonNegative,
    /// ζ of (4.24).
    #[serde(default = "default_rolling_limit")]
    pub rolling_limit: Positive,
    #[serde(default)]
    pub rolling_damping: bool,
    /// Whether grains of this material touch each other (membranes: false).
    #[serde(default = "yes")]
    pub self_contact: bool,
    /// A frictionless rigid surface (rigid materials only): no tangential force on the grains
    /// touching it, whatever their friction.
    #[serde(default)]
    pub smooth: bool,
}

fn yes() -> bool {
    true
}

fn zero() -> NonNegative {
    NonNegative(0.0)
}

fn default_normal_law() -> NormalLawKind {
    NormalLawKind::Hertz
}

/// One particle written out explicitly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParticleSpec {
    /// m or mm.
    pub radius: Positive,
    /// m or mm.
    pub position: Vec3Spec,
    /// m/s (either system).
    #[serde(default)]
    pub velocity: Vec3Spec,
    /// rad/s or rad/ms.
    #[serde(default)]
    pub angular_velocity: Vec3Spec,
    pub material: String,
    /// Held in place: no translation, no rotation.
    #[serde(default)]
    pub fixed: bool,
    /// Translation at this constant velocity instead of by forces.
    #[serde(default)]
    pub prescribed_velocity: Option<Vec3Spec>,
    /// Rotation at this constant angular velocity instead of by torques.
    #[serde(default)]
    pub prescribed_angular_velocity: Option<Vec3Spec>,
    /// Written to `trace.csv` at every output.
    #[serde(default)]
    pub traced: bool,
}

/// Generated particles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum PackingSpec {
    /// A jittered face-centred-cubic lattice filling a box (see [`LatticePacking`]).
    Lattice {
        /// Box corners, m or mm.
        min: Vec3Spec,
        max: Vec3Spec,
        /// Mean radius, m or mm.
        radius: Positive,
        /// Radii uniform in r (1 ± spread).
        radius_spread: NonNegative,
        /// Target solid fraction of the box.
        solid_fraction: Fraction,
        /// Random velocity components in ±this, m/s.
        velocity_spread: NonNegative,
        material: String,
    },
    /// A random dense packing of `count` grains in a cube at the origin whose side follows
    /// from the solid fraction (see [`random_dense_packing`]; overlaps ≤ 1 % of the mean
    /// radius remain), optionally closed by six walls of material `box_walls`.
    RandomDense {
        count: usize,
        /// Mean radius, m or mm.
        radius: Positive,
        radius_spread: NonNegative,
        /// Must stay below random close packing (0.64); 0.6 converges in a few hundred sweeps.
        solid_fraction: Fraction,
        material: String,
        #[serde(default)]
        box_walls: Option<String>,
    },
    /// The grains of a LAMMPS data file, atom_style sphere, in SI units
    /// ([`crate::io::lammps_data`]; what `shearlab import lammps-data` writes a scene around):
    /// each grain with the file's diameter, density, position and velocities, of material
    /// `material`. `file` is relative to the scene's folder. On the axes flagged in `periodic`
    /// (default: all three) the file's box becomes the run's periodic box.
    LammpsData {
        file: String,
        material: String,
        #[serde(default = "all_axes")]
        periodic: (bool, bool, bool),
    },
}

fn all_axes() -> (bool, bool, bool) {
    (true, true, true)
}

/// Geometry of a wall as written in a scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum WallShapeSpec {
    /// Grains live on the side `normal` points to.
    HalfSpace { normal: Vec3Spec },
    /// Half extents, m or mm.
    Cuboid { half_extents: Vec3Spec },
}

/// A wall or platen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallSpec {
    pub name: String,
    pub shape: WallShapeSpec,
    /// m or mm.
    pub position: Vec3Spec,
    /// Constant velocity, m/s.
    #[serde(default)]
    pub velocity: Vec3Spec,
    pub material: String,
}

/// How the time step is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum TimeStepSpec {
    /// This fraction of the smallest critical step (MODEL.md §8).
    FractionOfCritical(Positive),
    /// An absolute step, s or ms.
    Absolute(Positive),
    /// Automatic: this fraction, in (0, 1], of the running critical step (MODEL.md §8), set
    /// at the start and again at every output row from the set-up limits and the contact
    /// network as it is then (Hertz stiffness grows with the overlap, a grain with z contacts
    /// oscillates up to √z faster; [`crate::dem::Simulation::running_critical_step`]).
    /// Deterministic: the step changes only at output rows, from the state alone.
    Auto(Positive),
    /// Automatic as `Auto`, on the network's fastest mode itself instead of its Gershgorin
    /// bound: ω_max by Lanczos on the tangent stiffness of the contacts, bonds and membrane
    /// springs ([`crate::dem::state::StepEstimate::Modes`]). Sharp, where the bound is up to
    /// 1.8 × strict in a dense packing, so the fraction must carry the margin itself
    /// (README, *Where methods fail*).
    AutoModes(Positive),
}

impl TimeStepSpec {
    /// The safety factor of an automatic step.
    pub fn auto_safety(&self) -> Option<f64> {
        match self {
            TimeStepSpec::Auto(x) | TimeStepSpec::AutoModes(x) => Some(x.0),
            _ => None,
        }
    }

    /// The running estimate this step follows or is checked against.
    pub fn estimate(&self) -> StepEstimate {
        match self {
            TimeStepSpec::AutoModes(_) => StepEstimate::Modes,
            _ => StepEstimate::Bound,
        }
    }
}

/// A grain pair, or a grain and a wall, whose contact is written to `contacts.csv` at every
/// output: `(a: 0, b: 1)` or `(a: 0, wall: "floor")` (one of `b`, `wall`). A wall partner is
/// one of the scene's `walls` by name; its row has `j = wall:<name>`, the overlap from the
/// step's own wall query (m, negative: a gap) and the contact state of that grain–wall pair
/// (forces in N, the relative motion integrated with the wall's velocity).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactTraceSpec {
    /// Index into `particles`.
    pub a: usize,
    /// The partner particle (index into `particles`).
    #[serde(default)]
    pub b: Option<usize>,
    /// The partner wall, by name.
    #[serde(default)]
    pub wall: Option<String>,
    /// Series name in charts.
    #[serde(default)]
    pub label: String,
}

/// A column of `contacts.csv` a chart can plot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ContactColumn {
    Time,
    Overlap,
    NormalForce,
    TangentialForce,
    TangentialDisplacement,
    TangentialSpring,
    RollingMoment,
    RollingAngle,
    RollingSpring,
}

impl ContactColumn {
    /// The CSV header name.
    pub fn header(self) -> &'static str {
        match self {
            ContactColumn::Time => "t",
            ContactColumn::Overlap => "overlap",
            ContactColumn::NormalForce => "normal_force",
            ContactColumn::TangentialForce => "tangential_force",
            ContactColumn::TangentialDisplacement => "tangential_displacement",
            ContactColumn::TangentialSpring => "tangential_spring",
            ContactColumn::RollingMoment => "rolling_moment",
            ContactColumn::RollingAngle => "rolling_angle",
            ContactColumn::RollingSpring => "rolling_spring",
        }
    }

    /// Axis label with SI unit.
    pub fn label(self) -> &'static str {
        match self {
            ContactColumn::Time => "time t (s)",
            ContactColumn::Overlap => "overlap δ (m)",
            ContactColumn::NormalForce => "normal force f_n (N)",
            ContactColumn::TangentialForce => "tangential force |f_t| (N)",
            ContactColumn::TangentialDisplacement => "relative tangential displacement |u_c,t| (m)",
            ContactColumn::TangentialSpring => "tangential spring |u_t| (m)",
            ContactColumn::RollingMoment => "rolling moment |m| (N·m)",
            ContactColumn::RollingAngle => "relative rolling angle |ϕ_r| (rad)",
            ContactColumn::RollingSpring => "rolling spring (rad)",
        }
    }
}

/// A PNG chart of traced contacts, one series per trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChartSpec {
    /// File name inside the output directory.
    pub file: String,
    #[serde(default)]
    pub title: String,
    pub x: ContactColumn,
    pub y: ContactColumn,
    /// Indices into `contact_traces`; empty = all.
    #[serde(default)]
    pub traces: Vec<usize>,
    /// Indices of traces drawn dashed.
    #[serde(default)]
    pub dashed: Vec<usize>,
}

/// A specimen prepared by radius inflation (SCENES.md "Specimen preparation"). The specimen
/// stands on z = 0 with its axis along z; plane strain: width along x, depth along y.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpecimenSpec {
    pub shape: SpecimenShape,
    /// Number of grains.
    pub count: usize,
    /// Size distribution; the shipped Hostun curve by default.
    #[serde(default)]
    pub grading: GradingSpec,
    /// Grain material.
    pub material: String,
    /// Material of the container, platens and plane-strain walls (rigid).
    pub wall_material: String,
    /// Material of the plane-strain walls in depth (front/back) and of the side walls of a
    /// specimen without membranes, if it differs from `wall_material` (e.g. a `smooth` one:
    /// lubricated walls that do not carry the specimen by friction).
    #[serde(default)]
    pub side_wall_material: Option<String>,
    /// Mean coordination number at which inflation stops.
    #[serde(default = "default_coordination")]
    pub target_coordination: Positive,
    /// Membranes on the two lateral faces (plane strain only).
    #[serde(default)]
    pub membrane: Option<MembraneSpec>,
    /// How the load is applied.
    #[serde(default)]
    pub drive: DriveSpec,
    /// `Clamped` (default): the membranes' end rows or the driven layers follow the drive in
    /// all three directions; `Sliding`: along the axis only, free across it.
    #[serde(default)]
    pub ends: crate::prep::specimen::Ends,
}

fn default_coordination() -> Positive {
    Positive(5.5)
}

/// Specimen geometry, m or mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum SpecimenShape {
    PlaneStrain { width: Positive, height: Positive, depth: Positive },
    Cylinder { diameter: Positive, height: Positive },
}

/// A cumulative size distribution.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub enum GradingSpec {
    /// Hostun sand, `assets/grading/hostun.csv` (source in its header), radii 0.08–0.4 mm.
    #[default]
    Hostun,
    /// Points (diameter in m or mm, mass fraction passing in [0, 1]), increasing.
    Curve(Vec<(f64, f64)>),
}

/// A membrane of spring-linked particles (MODEL.md §7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MembraneSpec {
    /// Node material (give it `self_contact: false`).
    pub material: String,
    /// Node radius, m or mm.
    pub radius: Positive,
    /// Largest node spacing, m or mm (below twice the radius the sheet has no holes).
    pub spacing: Positive,
    /// Spring stiffness between neighbouring nodes, N/m or N/mm.
    pub stiffness: Positive,
}

/// Axial loading device.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum DriveSpec {
    /// Rigid platens `platen_top`/`platen_bottom`.
    #[default]
    Platens,
    /// The top and bottom grain layers of this thickness (m or mm) get prescribed velocities.
    Layers { thickness: Positive },
}

/// Binder of the bonds (MODEL.md §6, Table 5.1), Pa or MPa.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinderSpec {
    pub youngs_modulus: Positive,
    pub shear_modulus: Positive,
    #[serde(default = "default_shear_factor")]
    pub shear_factor: Positive,
    #[serde(default = "default_compression_factor")]
    pub compression_factor: Positive,
    pub yield_stress: Positive,
    /// The stress the break criterion reads: `OuterFibre` (default, MODEL.md §6) or `Thesis`
    /// ((4.27) literally: axial and shear stress of the beam, no bending term).
    #[serde(default)]
    pub stress: crate::dem::laws::bond::BondStress,
    /// Beam radius r_b from the grains' radii r_i, r_j: `Mean` (default, (r_i + r_j)/2, the
    /// thesis and MODEL.md §6), `Min` (min(r_i, r_j)) or `ScaledMin(λ)` (λ min(r_i, r_j), λ > 0
    /// dimensionless, the parallel-bond radius multiplier); see [`crate::dem::laws::bond::BondRadius`].
    #[serde(default)]
    pub radius: BondRadiusSpec,
}

/// [`crate::dem::laws::bond::BondRadius`] as written in a scene, its factor checked.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum BondRadiusSpec {
    #[default]
    Mean,
    Min,
    ScaledMin(Positive),
}

impl BondRadiusSpec {
    fn law(self) -> crate::dem::laws::bond::BondRadius {
        use crate::dem::laws::bond::BondRadius;
        match self {
            BondRadiusSpec::Mean => BondRadius::Mean,
            BondRadiusSpec::Min => BondRadius::Min,
            BondRadiusSpec::ScaledMin(lambda) => BondRadius::ScaledMin(lambda.0),
        }
    }
}

fn default_shear_factor() -> Positive {
    Positive(0.87)
}

fn default_compression_factor() -> Positive {
    Positive(4.0)
}

/// A constant external force and torque on a listed particle, added in the force stage of every
/// step at the grain's centre (a dead load; MODEL.md §1, (4.1)). Force in N (either system),
/// torque in N·m (SI) or N·mm (thesis). Its work counts as external work in the energy balance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadSpec {
    /// Index into `particles`.
    pub particle: usize,
    #[serde(default)]
    pub force: Vec3Spec,
    #[serde(default)]
    pub torque: Vec3Spec,
}

/// A bond between two listed particles, created at load time unloaded as the grains stand
/// (MODEL.md §6, thesis (4.25)–(4.28)): a Timoshenko beam of radius r_b = (r_a + r_b)/2 and
/// length L₀ = the centre distance at load (the grains need not touch), axial stiffness
/// E_b π r_b²/L₀, torsional G_b (π r_b⁴/2)/L₀. `a` and `b` index `particles` (packings and
/// specimens add no bonds here). A state has one binder: every listed bond must give the same
/// `binder` and `damping_ratio`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BondSpec {
    pub a: usize,
    pub b: usize,
    /// Pa or MPa.
    pub binder: BinderSpec,
    /// Damping ratio ζ_b of the bond modes (0 = undamped), as the `Bond` stage's.
    #[serde(default = "zero")]
    pub damping_ratio: NonNegative,
}

/// One stage of an experiment (see [`crate::lab::experiment`]). Times in s or ms, rates in 1/s or
/// 1/ms, pressures in Pa or MPa.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum StageSpec {
    Relax {
        damping: Positive,
        energy_ratio: Fraction,
        max_duration: Positive,
        /// Membrane pressure while relaxing; none: membranes unloaded.
        #[serde(default)]
        pressure: Option<Positive>,
    },
    Confine {
        pressure: Positive,
        damping: Positive,
        tolerance: Positive,
        max_duration: Positive,
        /// Grains frictionless while confining (denser packing); friction returns after.
        #[serde(default)]
        frictionless: bool,
        /// Largest platen strain rate of the stress servo, 1/s or 1/ms; default
        /// [`crate::lab::experiment::DEFAULT_SERVO_RATE`] (0.1 1/s).
        #[serde(default)]
        servo_rate: Option<Positive>,
    },
    Bond {
        gap: NonNegative,
        binder: BinderSpec,
        damping_ratio: NonNegative,
    },
    Load {
        /// Positive compresses, negative stretches.
        strain_rate: f64,
        until_strain: Positive,
        #[serde(default)]
        until_stress_drop: Option<Fraction>,
        #[serde(default = "zero")]
        damping: NonNegative,
    },
}

/// A scene file as written (format v1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// Format version: 1.
    pub version: u32,
    #[serde(default)]
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub units: Units,
    /// Seed of the random-number generator (packings).
    #[serde(default)]
    pub seed: u64,
    /// m/s² or mm/ms².
    #[serde(default)]
    pub gravity: Vec3Spec,
    pub materials: Vec<MaterialSpec>,
    #[serde(default)]
    pub particles: Vec<ParticleSpec>,
    #[serde(default)]
    pub packings: Vec<PackingSpec>,
    #[serde(default)]
    pub walls: Vec<WallSpec>,
    pub time_step: TimeStepSpec,
    /// Accept a step above the critical one (stability studies); the guard still stops a
    /// diverging run.
    #[serde(default)]
    pub allow_above_critical: bool,
    /// How the normal dashpots are integrated: `Explicit` (default, second order, stable below
    /// (2/ω)(√(1+ζ²) − ζ)) or `Implicit` (backward-Euler impulses after the kick, any D_n;
    /// MODEL.md §8). See [`crate::dem::state::DashpotScheme`].
    #[serde(default)]
    pub normal_dashpot: crate::dem::state::DashpotScheme,
    /// The common radius of grain–wall contacts: `TwiceGrain` (default, r_ij = 2 r_i, R* = r_i,
    /// MODEL.md §2) or `Grain` (r_ij = r_i, R* = r_i/2). See [`crate::dem::state::WallRadius`].
    #[serde(default)]
    pub wall_radius: crate::dem::state::WallRadius,
    /// Branch length from a grain's centre to the contact point, for the torque b n × f_t and
    /// the contact-point velocity (4.6): `MidOverlap` (default, b = r − δ/2, one common contact
    /// point) or `Radius` (b = r, the thesis's l_c = r n, MODEL.md §2). See
    /// [`crate::dem::state::LeverArm`].
    #[serde(default)]
    pub lever_arm: crate::dem::state::LeverArm,
    /// Simulated duration, s or ms.
    pub duration: Positive,
    /// Interval between output rows, s or ms.
    pub output_interval: Positive,
    /// Verlet skin, m or mm; default 0.1 × the mean radius.
    #[serde(default)]
    pub skin: Option<Positive>,
    /// Constant external forces and torques on listed particles (see [`LoadSpec`]).
    #[serde(default)]
    pub loads: Vec<LoadSpec>,
    /// Bonds between listed particles, created at load (see [`BondSpec`]).
    #[serde(default)]
    pub bonds: Vec<BondSpec>,
    #[serde(default)]
    pub contact_traces: Vec<ContactTraceSpec>,
    #[serde(default)]
    pub charts: Vec<ChartSpec>,
    /// A specimen built by inflation (with its walls and membranes).
    #[serde(default)]
    pub specimen: Option<SpecimenSpec>,
    /// Experiment stages, run in order; the run ends when the last one does (or at
    /// `duration`, whichever comes first).
    #[serde(default)]
    pub stages: Vec<StageSpec>,
}

/// A scene-file error with its location.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneError {
    pub file: PathBuf,
    /// 1-based line and column, where known.
    pub position: Option<(usize, usize)>,
    /// Field path, e.g. `materials[0].poisson_ratio`.
    pub field: String,
    pub message: String,
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some((l, c)) = self.position {
            write!(f, ":{l}:{c}")?;
        }
        if self.field.is_empty() { write!(f, ": {}", self.message) } else { write!(f, ": {}: {}", self.field, self.message) }
    }
}

impl std::error::Error for SceneError {}

/// A loaded scene: the parsed file, its text and where it came from.
#[derive(Debug, Clone)]
pub struct Scene {
    pub path: PathBuf,
    pub text: String,
    pub file: SceneFile,
}

/// ron reads `10.5` where an integer belongs as the integer 10 followed by junk and says
/// "Expected comma" at the `.`: if the text at (`line`, `col`) (1-based) continues a number
/// with a fraction or an exponent, says so instead.
fn not_a_whole_number(text: &str, line: usize, col: usize) -> Option<String> {
    let l = text.lines().nth(line.checked_sub(1)?)?;
    let at = l.char_indices().nth(col.checked_sub(1)?)?.0;
    let (before, after) = l.split_at(at);
    if !(after.starts_with(['.', 'e', 'E']) && before.ends_with(|c: char| c.is_ascii_digit())) {
        return None;
    }
    let start = before.rfind(|c: char| !(c.is_ascii_digit() || c == '-' || c == '+')).map_or(0, |i| i + 1);
    let end = after.find(|c: char| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '+'))).map_or(l.len(), |i| at + i);
    Some(format!("{}: a whole number is expected here (no decimal point or exponent)", &l[start..end]))
}

/// FNV-1a 64 of the scene text, hex: identifies the exact input in summaries.
pub fn text_hash(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

impl Scene {
    /// The LAMMPS data file `file` of a [`PackingSpec::LammpsData`], relative to the scene's folder.
    fn lammps_data(&self, file: &str) -> Result<crate::io::lammps_data::LammpsData, crate::io::lammps_data::LammpsDataError> {
        let dir = self.path.parent().unwrap_or(Path::new(""));
        crate::io::lammps_data::LammpsData::load(&dir.join(file))
    }

    /// Reads and parses a scene file.
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|e| SceneError {
            file: path.into(),
            position: None,
            field: String::new(),
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(path, text)
    }

    /// Parses scene text; `path` names it in errors.
    pub fn parse(path: &Path, text: String) -> Result<Scene, SceneError> {
        let err = |position, field: String, message: String| SceneError { file: path.into(), position, field, message };
        // `implicit_some`: optional fields are written as plain values, `linear_stiffness: 3580`.
        let options = ron::Options::default().with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME);
        let mut de = ron::Deserializer::from_str_with_options(&text, &options)
            .map_err(|e| err(Some((e.span.start.line, e.span.start.col)), String::new(), e.code.to_string()))?;
        let file: SceneFile = match serde_path_to_error::deserialize(&mut de) {
            Ok(f) => f,
            Err(e) => {
                let field = e.path().to_string();
                let spanned = de.span_error(e.into_inner());
                let (line, col) = (spanned.span.start.line, spanned.span.start.col);
                return Err(err(
                    Some((line, col)),
                    if field == "." || field == "?" { String::new() } else { field },
                    not_a_whole_number(&text, line, col).unwrap_or_else(|| spanned.code.to_string()),
                ));
            }
        };
        if let Err(e) = de.end() {
            let spanned = de.span_error(e);
            return Err(err(Some((spanned.span.start.line, spanned.span.start.col)), String::new(), spanned.code.to_string()));
        }
        let scene = Scene { path: path.into(), text, file };
        scene.check()?;
        Ok(scene)
    }

    /// An error at the first occurrence of `key:` in the text (best effort).
    fn error_at(&self, key: &str, occurrence: usize, field: String, message: String) -> SceneError {
        let needle = format!("{key}:");
        let mut position = None;
        let mut seen = 0;
        for (l, line) in self.text.lines().enumerate() {
            // Comments may quote field names: search the code before `//` only.
            let code = line.find("//").map_or(line, |c| &line[..c]);
            let mut from = 0;
            while let Some(c) = code[from..].find(&needle) {
                if seen == occurrence {
                    position = Some((l + 1, from + c + 1));
                    break;
                }
                seen += 1;
                from += c + needle.len();
            }
            if position.is_some() {
                break;
            }
        }
        SceneError { file: self.path.clone(), position, field, message }
    }

    /// An error at the `occurrence`-th `key:` after the first `anchor:` in the text (the entry
    /// of a list, say `bonds` … `a:`), or at `anchor:` if there is no such key (best effort).
    fn error_after(&self, anchor: &str, key: &str, occurrence: usize, field: String, message: String) -> SceneError {
        let mut e = self.error_at(anchor, 0, field, message);
        let Some((l0, c0)) = e.position else { return e };
        let needle = format!("{key}:");
        let mut seen = 0;
        for (l, line) in self.text.lines().enumerate().skip(l0 - 1) {
            let code = line.find("//").map_or(line, |c| &line[..c]);
            let mut from = if l + 1 == l0 { c0 - 1 + anchor.len() + 1 } else { 0 };
            while from <= code.len() {
                let Some(c) = code[from..].find(&needle) else { break };
                // A whole key: not the tail of a longer name (`data:` for `a:`).
                let start = from + c;
                let whole = start == 0 || !code.as_bytes()[start - 1].is_ascii_alphanumeric() && code.as_bytes()[start - 1] != b'_';
                if whole {
                    if seen == occurrence {
                        e.position = Some((l + 1, start + 1));
                        return e;
                    }
                    seen += 1;
                }
                from = start + needle.len();
            }
        }
        e
    }

    fn material_index(&self, name: &str, key: &str, occurrence: usize, field: String) -> Result<u16, SceneError> {
        self.file.materials.iter().position(|m| m.name == name).map(|i| i as u16).ok_or_else(|| {
            let names: Vec<&str> = self.file.materials.iter().map(|m| m.name.as_str()).collect();
            self.error_at(key, occurrence, field, format!("\"{name}\": no material of that name (defined: {})", names.join(", ")))
        })
    }

    /// Cross-field checks that parsing alone cannot make.
    pub fn check(&self) -> Result<(), SceneError> {
        let f = &self.file;
        if f.version != 1 {
            return Err(self.error_at("version", 0, "version".into(), format!("{}: only version 1 is known", f.version)));
        }
        if f.materials.is_empty() {
            return Err(self.error_at("materials", 0, "materials".into(), "at least one material is needed".into()));
        }
        if let Some(x) = f.time_step.auto_safety()
            && x > 1.0
        {
            return Err(self.error_at(
                "time_step",
                0,
                if matches!(f.time_step, TimeStepSpec::AutoModes(_)) { "time_step.AutoModes" } else { "time_step.Auto" }.into(),
                format!("value {x} must lie in (0, 1]: it is the fraction of the running critical step"),
            ));
        }
        for (k, m) in f.materials.iter().enumerate() {
            if f.materials[..k].iter().any(|o| o.name == m.name) {
                return Err(self.error_at("name", k, format!("materials[{k}].name"), format!("\"{}\" is defined twice", m.name)));
            }
            if let Some(mu_d) = m.dynamic_friction
                && mu_d.0 > m.static_friction.0
            {
                return Err(self.error_at(
                    "dynamic_friction",
                    f.materials[..k].iter().filter(|o| o.dynamic_friction.is_some()).count(),
                    format!("materials[{k}].dynamic_friction"),
                    format!("{} exceeds static_friction {}", mu_d.0, m.static_friction.0),
                ));
            }
            if m.normal_law == NormalLawKind::Linear && m.linear_stiffness.is_none() && !m.rigid {
                return Err(self.error_at(
                    "name",
                    k,
                    format!("materials[{k}].linear_stiffness"),
                    "the linear normal law needs linear_stiffness".into(),
                ));
            }
            if m.smooth && !m.rigid {
                return Err(self.error_at(
                    "smooth",
                    f.materials[..k].iter().filter(|o| o.smooth).count(),
                    format!("materials[{k}].smooth"),
                    format!("true on \"{}\", which is not rigid: only a rigid wall can be smooth", m.name),
                ));
            }
        }
        let lf = f.units.factor(Dim::Length);
        let too_long = |v: f64| v * lf > MAX_LENGTH;
        if !finite3(f.gravity) {
            return Err(self.error_at("gravity", 0, "gravity".into(), format!("{:?}: must be finite", f.gravity)));
        }
        let mut occurrence = 0;
        for (k, p) in f.particles.iter().enumerate() {
            self.material_index(&p.material, "material", occurrence, format!("particles[{k}].material"))?;
            occurrence += 1;
            let at = |key: &str, message: String| self.error_after("particles", key, k, format!("particles[{k}].{key}"), message);
            if !within3(p.position, MAX_LENGTH / lf) {
                return Err(at("position", format!("{:?}: must be finite, within ±{MAX_LENGTH:e} m", p.position)));
            }
            if too_long(p.radius.0) {
                return Err(at("radius", format!("{:e}: above the bound of {MAX_LENGTH:e} m", p.radius.0)));
            }
            for (key, v) in [
                ("velocity", Some(p.velocity)),
                ("angular_velocity", Some(p.angular_velocity)),
                ("prescribed_velocity", p.prescribed_velocity),
                ("prescribed_angular_velocity", p.prescribed_angular_velocity),
            ] {
                if let Some(v) = v
                    && !finite3(v)
                {
                    return Err(self.error_at(key, 0, format!("particles[{k}].{key}"), format!("{v:?}: must be finite")));
                }
            }
            if p.fixed && (p.prescribed_velocity.is_some() || p.prescribed_angular_velocity.is_some()) {
                return Err(self.error_at(
                    "fixed",
                    0,
                    format!("particles[{k}].fixed"),
                    "a fixed particle cannot also have a prescribed velocity".into(),
                ));
            }
        }
        // A packing's grain size: the radius within the length bound, the spread below 1.
        let grain_size = |k: usize, radius: f64, spread: f64| -> Result<(), SceneError> {
            if too_long(radius) {
                return Err(self.error_at(
                    "radius",
                    0,
                    format!("packings[{k}].radius"),
                    format!("{radius:e}: above the bound of {MAX_LENGTH:e} m"),
                ));
            }
            if spread >= 1.0 {
                return Err(self.error_at(
                    "radius_spread",
                    0,
                    format!("packings[{k}].radius_spread"),
                    format!("{spread}: must lie in [0, 1) (radii r(1 ± spread) must stay positive)"),
                ));
            }
            Ok(())
        };
        for (k, p) in f.packings.iter().enumerate() {
            match p {
                PackingSpec::Lattice { material, min, max, radius, radius_spread, solid_fraction, velocity_spread } => {
                    self.material_index(material, "material", occurrence, format!("packings[{k}].material"))?;
                    occurrence += 1;
                    for (key, v) in [("min", *min), ("max", *max)] {
                        if !within3(v, MAX_LENGTH / lf) {
                            return Err(self.error_at(
                                key,
                                k,
                                format!("packings[{k}].{key}"),
                                format!("{v:?}: must be finite, within ±{MAX_LENGTH:e} m"),
                            ));
                        }
                    }
                    grain_size(k, radius.0, radius_spread.0)?;
                    if solid_fraction.0 > FCC_SOLID_FRACTION {
                        return Err(self.error_at(
                            "solid_fraction",
                            0,
                            format!("packings[{k}].solid_fraction"),
                            format!(
                                "{}: a lattice of equal spheres is full at π/(3√2) ≈ 0.7405; denser, every neighbour pair overlaps",
                                solid_fraction.0
                            ),
                        ));
                    }
                    let spec = LatticePacking {
                        min: vec3(*min, 1.0),
                        max: vec3(*max, 1.0),
                        radius: radius.0,
                        radius_spread: radius_spread.0,
                        solid_fraction: solid_fraction.0,
                        velocity_spread: velocity_spread.0,
                    };
                    let a = spec.lattice_constant();
                    let sites: f64 = 4.0 * (spec.max - spec.min).iter().map(|e| (e / a).ceil().max(0.0) + 1.0).product::<f64>();
                    if sites > MAX_GRAINS as f64 {
                        return Err(self.error_at(
                            "radius",
                            0,
                            format!("packings[{k}]"),
                            format!("the lattice would hold ~{sites:.3e} grains, above the bound of {MAX_GRAINS}"),
                        ));
                    }
                    if !(max.0 > min.0 && max.1 > min.1 && max.2 > min.2) {
                        return Err(self.error_at(
                            "max",
                            k,
                            format!("packings[{k}].max"),
                            format!("{max:?} must exceed min {min:?} in every coordinate"),
                        ));
                    }
                }
                PackingSpec::RandomDense { material, box_walls, solid_fraction, count, radius, radius_spread } => {
                    if *count > MAX_GRAINS {
                        return Err(self.error_at(
                            "count",
                            0,
                            format!("packings[{k}].count"),
                            format!("{count}: above the bound of {MAX_GRAINS} grains (~2 kB each in a run)"),
                        ));
                    }
                    grain_size(k, radius.0, radius_spread.0)?;
                    self.material_index(material, "material", occurrence, format!("packings[{k}].material"))?;
                    occurrence += 1;
                    if let Some(w) = box_walls {
                        self.material_index(w, "box_walls", 0, format!("packings[{k}].box_walls"))?;
                    }
                    if solid_fraction.0 > 0.63 {
                        return Err(self.error_at(
                            "solid_fraction",
                            0,
                            format!("packings[{k}].solid_fraction"),
                            format!("{}: random packings do not exceed random close packing (≈ 0.64)", solid_fraction.0),
                        ));
                    }
                    if *count == 0 {
                        return Err(self.error_at("count", 0, format!("packings[{k}].count"), "0: a packing needs grains".into()));
                    }
                }
                PackingSpec::LammpsData { file, material, periodic } => {
                    self.material_index(material, "material", occurrence, format!("packings[{k}].material"))?;
                    occurrence += 1;
                    // The `file:` keys before this one are the earlier LammpsData packings'.
                    let nth = f.packings[..k].iter().filter(|p| matches!(p, PackingSpec::LammpsData { .. })).count();
                    let data =
                        self.lammps_data(file).map_err(|e| self.error_at("file", nth, format!("packings[{k}].file"), e.to_string()))?;
                    if data.atoms.len() > MAX_GRAINS {
                        return Err(self.error_at(
                            "file",
                            nth,
                            format!("packings[{k}].file"),
                            format!("{} atoms: above the bound of {MAX_GRAINS} grains", data.atoms.len()),
                        ));
                    }
                    let periodic_before =
                        f.packings[..k].iter().any(|p| matches!(p, PackingSpec::LammpsData { periodic: (a, b, c), .. } if *a || *b || *c));
                    if (periodic.0 || periodic.1 || periodic.2) && periodic_before {
                        return Err(self.error_at(
                            "periodic",
                            0,
                            format!("packings[{k}].periodic"),
                            "a run has one periodic box: an earlier LammpsData packing already sets it".into(),
                        ));
                    }
                }
            }
        }
        for (k, w) in f.walls.iter().enumerate() {
            self.material_index(&w.material, "material", occurrence, format!("walls[{k}].material"))?;
            occurrence += 1;
            let at = |key: &str, field: &str, message: String| self.error_after("walls", key, k, format!("walls[{k}].{field}"), message);
            if !plain_name(&w.name) {
                return Err(at(
                    "name",
                    "name",
                    format!(
                        "{:?}: a wall name must be non-empty, without commas, quotes, slashes or control characters (it names CSV columns)",
                        w.name
                    ),
                ));
            }
            if let Some(first) = f.walls[..k].iter().position(|o| o.name == w.name) {
                return Err(at("name", "name", format!("\"{}\" is already the name of walls[{first}]", w.name)));
            }
            match w.shape {
                WallShapeSpec::HalfSpace { normal } => {
                    if !finite3(normal) || vec3(normal, 1.0).norm() == 0.0 {
                        return Err(self.error_at(
                            "normal",
                            k,
                            format!("walls[{k}].shape.normal"),
                            format!("{normal:?}: must be finite and not zero"),
                        ));
                    }
                }
                WallShapeSpec::Cuboid { half_extents: h } => {
                    if !(within3(h, MAX_LENGTH / lf) && h.0 > 0.0 && h.1 > 0.0 && h.2 > 0.0) {
                        return Err(at(
                            "half_extents",
                            "shape.half_extents",
                            format!("{h:?}: must be positive and finite, at most {MAX_LENGTH:e} m"),
                        ));
                    }
                }
            }
            if !within3(w.position, MAX_LENGTH / lf) {
                return Err(at("position", "position", format!("{:?}: must be finite, within ±{MAX_LENGTH:e} m", w.position)));
            }
            if !finite3(w.velocity) {
                return Err(at("velocity", "velocity", format!("{:?}: must be finite", w.velocity)));
            }
        }
        let n = f.particles.len();
        for (k, t) in f.contact_traces.iter().enumerate() {
            let at = |key: &str, field: String, message: String| self.error_after("contact_traces", key, k, field, message);
            for (key, idx) in [("a", Some(t.a)), ("b", t.b)] {
                if let Some(idx) = idx
                    && idx >= n
                {
                    return Err(at(key, format!("contact_traces[{k}].{key}"), format!("{idx}: only {n} particles are listed")));
                }
            }
            match (&t.b, &t.wall) {
                (Some(_), Some(w)) => {
                    return Err(at(
                        "a",
                        format!("contact_traces[{k}]"),
                        format!("b and wall \"{w}\" both given: a trace has one partner, a particle (b) or a wall"),
                    ));
                }
                (None, None) => {
                    return Err(at("a", format!("contact_traces[{k}]"), "no partner: give b (a particle) or wall (a wall's name)".into()));
                }
                (Some(b), None) if *b == t.a => {
                    return Err(at("a", format!("contact_traces[{k}]"), "a particle has no contact with itself".into()));
                }
                (None, Some(w)) => {
                    if !f.walls.iter().any(|x| &x.name == w) {
                        let names: Vec<&str> = f.walls.iter().map(|x| x.name.as_str()).collect();
                        return Err(at(
                            "wall",
                            format!("contact_traces[{k}].wall"),
                            format!("\"{w}\": no wall of that name among `walls` (defined: {})", names.join(", ")),
                        ));
                    }
                    if f.specimen.is_some() {
                        return Err(at(
                            "wall",
                            format!("contact_traces[{k}].wall"),
                            "wall traces are for scenes without a specimen (its stages replace walls)".into(),
                        ));
                    }
                }
                _ => {}
            }
        }
        for (k, l) in f.loads.iter().enumerate() {
            if l.particle >= n {
                return Err(self.error_after(
                    "loads",
                    "particle",
                    k,
                    format!("loads[{k}].particle"),
                    format!("{}: only {n} particles are listed", l.particle),
                ));
            }
            for (key, v) in [("force", l.force), ("torque", l.torque)] {
                if ![v.0, v.1, v.2].iter().all(|c| c.is_finite()) {
                    return Err(self.error_after("loads", key, k, format!("loads[{k}].{key}"), format!("{v:?}: must be finite")));
                }
            }
        }
        let mut bonded: Vec<(usize, usize)> = vec![];
        for (k, bd) in f.bonds.iter().enumerate() {
            for (key, idx) in [("a", bd.a), ("b", bd.b)] {
                if idx >= n {
                    return Err(self.error_after(
                        "bonds",
                        key,
                        k,
                        format!("bonds[{k}].{key}"),
                        format!("{idx}: only {n} particles are listed"),
                    ));
                }
            }
            if bd.a == bd.b {
                return Err(self.error_after(
                    "bonds",
                    "a",
                    k,
                    format!("bonds[{k}]"),
                    format!("a = b = {}: a grain cannot be bonded to itself", bd.a),
                ));
            }
            let pair = (bd.a.min(bd.b), bd.a.max(bd.b));
            if let Some(first) = bonded.iter().position(|&q| q == pair) {
                return Err(self.error_after(
                    "bonds",
                    "a",
                    k,
                    format!("bonds[{k}]"),
                    format!("({}, {}): the pair is already bonded by bonds[{first}]", bd.a, bd.b),
                ));
            }
            bonded.push(pair);
            let first = &f.bonds[0];
            if (bd.binder, bd.damping_ratio) != (first.binder, first.damping_ratio) {
                return Err(self.error_after(
                    "bonds",
                    "binder",
                    k,
                    format!("bonds[{k}].binder"),
                    "differs from bonds[0]: a state has one binder and one damping ratio for all its bonds".into(),
                ));
            }
        }
        if !f.bonds.is_empty() && f.specimen.is_some() {
            return Err(self.error_at(
                "bonds",
                0,
                "bonds".into(),
                "explicit bonds are for scenes without a specimen (its preparation moves and inflates the grains; bond a specimen with a `Bond` stage)".into(),
            ));
        }
        for (k, c) in f.charts.iter().enumerate() {
            if f.contact_traces.is_empty() {
                return Err(self.error_at("file", k, format!("charts[{k}]"), "charts plot contact traces, and there are none".into()));
            }
            if let Some(&bad) = c.traces.iter().chain(&c.dashed).find(|&&t| t >= f.contact_traces.len()) {
                return Err(self.error_at(
                    "traces",
                    k,
                    format!("charts[{k}].traces"),
                    format!("{bad}: only {} contact traces", f.contact_traces.len()),
                ));
            }
            if !c.file.ends_with(".png") || c.file.len() <= 4 || c.file.contains(['/', '\\']) || c.file.chars().any(char::is_control) {
                return Err(self.error_at(
                    "file",
                    k,
                    format!("charts[{k}].file"),
                    format!("\"{}\" must be a plain file name ending in .png", c.file),
                ));
            }
        }
        if let Some(sp) = &f.specimen {
            let grain = self.material_index(&sp.material, "material", occurrence, "specimen.material".into())?;
            let wall = self.material_index(&sp.wall_material, "wall_material", 0, "specimen.wall_material".into())?;
            // The grains touch the membrane nodes and the walls from the first step: a pair of
            // materials without a common law is a scene error, not a failure at step 0.
            let mut partners = vec![("wall_material", "wall_material", &sp.wall_material, wall)];
            if let Some(side) = &sp.side_wall_material {
                let k = self.material_index(side, "side_wall_material", 0, "specimen.side_wall_material".into())?;
                partners.push(("side_wall_material", "side_wall_material", side, k));
            }
            if let Some(m) = &sp.membrane {
                // An unknown membrane material is reported further down, with its own message.
                if let Some(k) = f.materials.iter().position(|x| x.name == m.material) {
                    partners.push(("membrane", "membrane.material", &m.material, k as u16));
                }
            }
            let materials = self.materials();
            for (key, field, name, k) in partners {
                if let Err(e) = crate::dem::material::mix(&materials[grain as usize], &materials[k as usize]) {
                    return Err(self.error_at(
                        key,
                        0,
                        format!("specimen.{field}"),
                        format!("\"{name}\" cannot touch the grains' material \"{}\": {e}", sp.material),
                    ));
                }
            }
            if sp.count == 0 {
                return Err(self.error_at("count", 0, "specimen.count".into(), "0: a specimen needs grains".into()));
            }
            if sp.count > MAX_GRAINS {
                return Err(self.error_at(
                    "count",
                    0,
                    "specimen.count".into(),
                    format!("{}: above the bound of {MAX_GRAINS} grains (~2 kB each in a run)", sp.count),
                ));
            }
            let sides: Vec<(&str, f64)> = match sp.shape {
                SpecimenShape::PlaneStrain { width, height, depth } => vec![("width", width.0), ("height", height.0), ("depth", depth.0)],
                SpecimenShape::Cylinder { diameter, height } => vec![("diameter", diameter.0), ("height", height.0)],
            };
            for (key, v) in &sides {
                if too_long(*v) {
                    return Err(self.error_at(
                        key,
                        0,
                        format!("specimen.shape.{key}"),
                        format!("{v:e}: above the bound of {MAX_LENGTH:e} m"),
                    ));
                }
            }
            if let (Some(m), SpecimenShape::PlaneStrain { height, depth, .. }) = (&sp.membrane, sp.shape) {
                for (key, v) in [("radius", m.radius.0), ("spacing", m.spacing.0)] {
                    if too_long(v) {
                        return Err(self.error_at(
                            key,
                            0,
                            format!("specimen.membrane.{key}"),
                            format!("{v:e}: above the bound of {MAX_LENGTH:e} m"),
                        ));
                    }
                }
                // As `add_membranes` lays them: two sheets of rows × cols nodes.
                let count = |side: f64| ((side - 2.0 * m.radius.0) / m.spacing.0).ceil().max(0.0) + 1.0;
                let nodes = 2.0 * count(height.0) * count(depth.0);
                if nodes + sp.count as f64 > MAX_GRAINS as f64 {
                    return Err(self.error_at(
                        "spacing",
                        0,
                        "specimen.membrane.spacing".into(),
                        format!("{:e}: the membranes would have ~{nodes:.3e} nodes, above the bound of {MAX_GRAINS} grains", m.spacing.0),
                    ));
                }
            }
            if let Some(m) = &sp.membrane {
                self.material_index(&m.material, "material", occurrence + 1, "specimen.membrane.material".into())?;
                if matches!(sp.shape, SpecimenShape::Cylinder { .. }) {
                    return Err(self.error_at(
                        "membrane",
                        0,
                        "specimen.membrane".into(),
                        "membranes are for plane-strain specimens only".into(),
                    ));
                }
            }
            if sp.ends == crate::prep::specimen::Ends::Sliding && sp.membrane.is_none() && matches!(sp.drive, DriveSpec::Platens) {
                return Err(self.error_at(
                    "ends",
                    0,
                    "specimen.ends".into(),
                    "Sliding: nothing slides, the specimen has no membrane and no driven layers (drive: Platens)".into(),
                ));
            }
            self.grading(sp)?;
        }
        if !f.stages.is_empty() && f.specimen.is_none() {
            return Err(self.error_at("stages", 0, "stages".into(), "stages drive a specimen: give `specimen`".into()));
        }
        if let Some(sp) = &f.specimen {
            let d_max = self.grading(sp)?.d_max();
            for (k, st) in f.stages.iter().enumerate() {
                if let StageSpec::Bond { gap, .. } = st
                    && gap.0 * lf > d_max
                {
                    return Err(self.error_at(
                        "gap",
                        0,
                        format!("stages[{k}].gap"),
                        format!("{:e}: wider than the largest grain ({d_max:e} m): a binder bridges neighbours, and a wider gap bonds every pair in reach (n² bonds)", gap.0),
                    ));
                }
            }
        }
        for (k, st) in f.stages.iter().enumerate() {
            if let StageSpec::Load { strain_rate, .. } = st
                && !(strain_rate.is_finite() && *strain_rate != 0.0)
            {
                return Err(self.error_at(
                    "strain_rate",
                    0,
                    format!("stages[{k}].strain_rate"),
                    format!("{strain_rate}: must be non-zero and finite (positive compresses, negative stretches)"),
                ));
            }
        }
        if f.output_interval.0 > f.duration.0 {
            return Err(self.error_at(
                "output_interval",
                0,
                "output_interval".into(),
                format!("{} exceeds the duration {}", f.output_interval.0, f.duration.0),
            ));
        }
        Ok(())
    }

    /// Simulated duration, s.
    pub fn duration(&self) -> f64 {
        self.file.duration.0 * self.file.units.factor(Dim::Time)
    }

    /// Output interval, s.
    pub fn output_interval(&self) -> f64 {
        self.file.output_interval.0 * self.file.units.factor(Dim::Time)
    }

    /// Indices of traced particles.
    pub fn traced(&self) -> Vec<usize> {
        self.file.particles.iter().enumerate().filter(|(_, p)| p.traced).map(|(i, _)| i).collect()
    }

    /// Materials in SI.
    pub fn materials(&self) -> Vec<Material> {
        let u = self.file.units;
        self.file
            .materials
            .iter()
            .map(|m| Material {
                name: m.name.clone(),
                density: m.density.0 * u.factor(Dim::Density),
                youngs_modulus: m.youngs_modulus.0 * u.factor(Dim::Stress),
                poisson_ratio: m.poisson_ratio.0,
                rigid: m.rigid,
                normal_law: m.normal_law,
                modulus: m.modulus,
                linear_stiffness: m.linear_stiffness.map(|k| k.0 * u.factor(Dim::Stiffness)),
                normal_damping: match m.normal_damping {
                    DampingSpec::None => NormalDamping::None,
                    DampingSpec::Coefficient(d) => NormalDamping::Coefficient(d.0 * u.factor(Dim::Damping)),
                    DampingSpec::Restitution(e) => NormalDamping::Restitution(e.0),
                },
                tangential_stiffness: match m.tangential_stiffness {
                    TangentialSpec::Constant(k) => TangentialStiffness::Constant(k.0 * u.factor(Dim::Stiffness)),
                    TangentialSpec::Mindlin => TangentialStiffness::Mindlin,
                },
                tangential_damping: m.tangential_damping.0 * u.factor(Dim::Damping),
                static_friction: m.static_friction.0,
                dynamic_friction: m.dynamic_friction.unwrap_or(m.static_friction).0,
                rolling_shape: m.rolling_shape.0,
                rolling_limit: m.rolling_limit.0,
                rolling_damping: m.rolling_damping,
                self_contact: m.self_contact,
                smooth: m.smooth,
            })
            .collect()
    }

    fn grading(&self, sp: &SpecimenSpec) -> Result<Grading, SceneError> {
        let lf = self.file.units.factor(Dim::Length);
        match &sp.grading {
            GradingSpec::Hostun => Ok(Grading::hostun()),
            GradingSpec::Curve(points) => {
                let (d, p): (Vec<f64>, Vec<f64>) = points.iter().map(|&(d, p)| (d * lf, p)).unzip();
                Grading::from_points(d, p).map_err(|e| self.error_at("grading", 0, "specimen.grading".into(), e.to_string()))
            }
        }
    }

    /// The specimen in SI, if the scene has one.
    pub fn specimen_plan(&self) -> Result<Option<SpecimenPlan>, SceneError> {
        let Some(sp) = &self.file.specimen else { return Ok(None) };
        let lf = self.file.units.factor(Dim::Length);
        let index = |name: &str| self.file.materials.iter().position(|m| m.name == name).expect("checked") as u16;
        Ok(Some(SpecimenPlan {
            shape: match sp.shape {
                SpecimenShape::PlaneStrain { width, height, depth } => {
                    Shape::PlaneStrain { width: width.0 * lf, height: height.0 * lf, depth: depth.0 * lf }
                }
                SpecimenShape::Cylinder { diameter, height } => Shape::Cylinder { diameter: diameter.0 * lf, height: height.0 * lf },
            },
            count: sp.count,
            grading: self.grading(sp)?,
            material: index(&sp.material),
            wall_material: index(&sp.wall_material),
            side_wall_material: index(sp.side_wall_material.as_deref().unwrap_or(&sp.wall_material)),
            target_coordination: sp.target_coordination.0,
            membrane: sp
                .membrane
                .as_ref()
                .map(|m| (index(&m.material), m.radius.0 * lf, m.spacing.0 * lf, m.stiffness.0 * self.file.units.factor(Dim::Stiffness))),
            drive: match sp.drive {
                DriveSpec::Platens => Drive::Platens,
                DriveSpec::Layers { thickness } => Drive::Layers { thickness: thickness.0 * lf },
            },
            ends: sp.ends,
        }))
    }

    /// A binder and damping ratio in SI.
    fn bond_params(&self, binder: &BinderSpec, damping_ratio: NonNegative) -> BondParams {
        let stress = self.file.units.factor(Dim::Stress);
        BondParams {
            material: BondMaterial {
                youngs_modulus: binder.youngs_modulus.0 * stress,
                shear_modulus: binder.shear_modulus.0 * stress,
                shear_factor: binder.shear_factor.0,
                yield_stress: binder.yield_stress.0 * stress,
                compression_factor: binder.compression_factor.0,
                stress: binder.stress,
                radius: binder.radius.law(),
            },
            damping_ratio: damping_ratio.0,
        }
    }

    /// The stages in SI.
    pub fn stages(&self) -> Vec<Stage> {
        let u = self.file.units;
        let (t, rate, stress) = (u.factor(Dim::Time), u.factor(Dim::AngularVelocity), u.factor(Dim::Stress));
        self.file
            .stages
            .iter()
            .map(|s| match s {
                StageSpec::Relax { damping, energy_ratio, max_duration, pressure } => Stage::Relax {
                    damping: damping.0 * rate,
                    energy_ratio: energy_ratio.0,
                    max_duration: max_duration.0 * t,
                    pressure: pressure.map(|p| p.0 * stress),
                },
                StageSpec::Confine { pressure, damping, tolerance, max_duration, frictionless, servo_rate } => Stage::Confine {
                    pressure: pressure.0 * stress,
                    damping: damping.0 * rate,
                    tolerance: tolerance.0,
                    max_duration: max_duration.0 * t,
                    frictionless: *frictionless,
                    servo_rate: servo_rate.map_or(crate::lab::experiment::DEFAULT_SERVO_RATE, |r| r.0 * rate),
                },
                StageSpec::Bond { gap, binder, damping_ratio } => {
                    Stage::Bond { gap: gap.0 * u.factor(Dim::Length), params: self.bond_params(binder, *damping_ratio) }
                }
                StageSpec::Load { strain_rate, until_strain, until_stress_drop, damping } => Stage::Load {
                    strain_rate: strain_rate * rate,
                    until_strain: until_strain.0,
                    until_stress_drop: until_stress_drop.map(|d| d.0),
                    damping: damping.0 * rate,
                },
            })
            .collect()
    }

    /// Builds the initial simulation state in SI. Fails (with the scene's location) if the
    /// time step is above the critical one or the materials cannot be mixed.
    pub fn build(&self, threads: usize) -> Result<Simulation, SceneError> {
        self.build_experiment(threads).map(|(sim, _)| sim)
    }

    /// [`Scene::build`] plus the experiment plan of a scene with a specimen and stages.
    pub fn build_experiment(&self, threads: usize) -> Result<(Simulation, Option<ExperimentPlan>), SceneError> {
        let f = &self.file;
        let u = f.units;
        let (lf, vf, wf) = (u.factor(Dim::Length), u.factor(Dim::Velocity), u.factor(Dim::AngularVelocity));
        let materials = self.materials();
        let mut st = SimState::new(materials.clone(), 1.0, 0.0, f.seed);
        st.gravity = vec3(f.gravity, u.factor(Dim::Acceleration));
        st.allow_above_critical = f.allow_above_critical;
        st.normal_dashpot = f.normal_dashpot;
        st.wall_radius = f.wall_radius;
        st.lever_arm = f.lever_arm;
        let find = |name: &str| f.materials.iter().position(|m| m.name == name).expect("checked") as u16;
        for p in &f.particles {
            let mat = find(&p.material);
            let i = st.particles.push(vec3(p.position, lf), p.radius.0 * lf, materials[mat as usize].density, mat);
            st.particles.velocity[i] = vec3(p.velocity, vf);
            st.particles.angular_velocity[i] = vec3(p.angular_velocity, wf);
            st.particles.motion[i] = if p.fixed {
                Motion::FIXED
            } else {
                Motion {
                    velocity: p.prescribed_velocity.map(|v| vec3(v, vf)),
                    angular_velocity: p.prescribed_angular_velocity.map(|w| vec3(w, wf)),
                    along: None,
                }
            };
            if let Some(v) = st.particles.motion[i].velocity {
                st.particles.velocity[i] = v;
            }
            if let Some(w) = st.particles.motion[i].angular_velocity {
                st.particles.angular_velocity[i] = w;
            }
        }
        let mut box_walls = vec![];
        for p in &f.packings {
            match p {
                PackingSpec::Lattice { min, max, radius, radius_spread, solid_fraction, velocity_spread, material } => {
                    let spec = LatticePacking {
                        min: vec3(*min, lf),
                        max: vec3(*max, lf),
                        radius: radius.0 * lf,
                        radius_spread: radius_spread.0,
                        solid_fraction: solid_fraction.0,
                        velocity_spread: velocity_spread.0 * vf,
                    };
                    fill_lattice(&mut st, &spec, find(material));
                }
                PackingSpec::RandomDense { count, radius, radius_spread, solid_fraction, material, box_walls: walls } => {
                    let mat = find(material);
                    let (x, r, side, _, _) =
                        random_dense_packing(*count, radius.0 * lf, radius_spread.0, solid_fraction.0, 0.01, 5000, &mut st.rng);
                    for (x, r) in x.into_iter().zip(r) {
                        st.particles.push(x, r, materials[mat as usize].density, mat);
                    }
                    if let Some(w) = walls {
                        box_walls.extend(box_of_walls(side, find(w)));
                    }
                }
                PackingSpec::LammpsData { file, material, periodic } => {
                    // Read again (the check read it too): only a file changed since the check fails here.
                    let data = self.lammps_data(file).map_err(|e| self.error_at("file", 0, "packings.file".into(), e.to_string()))?;
                    let mat = find(material);
                    let axes = [periodic.0, periodic.1, periodic.2];
                    if axes.iter().any(|&a| a) {
                        st.periodic = crate::dem::Periodic { axes, lo: data.lo, hi: data.hi };
                    }
                    data.push_into(&mut st, mat);
                }
            }
        }
        st.walls.extend(box_walls);
        let specimen = self.specimen_plan()?;
        let mut preparation = serde_json::Value::Null;
        let mut final_shape = None;
        if let Some(plan) = &specimen {
            let (report, shape) =
                prepare(&mut st, plan, &materials, f.seed, threads).map_err(|e| self.error_at("specimen", 0, "specimen".into(), e))?;
            preparation = report;
            final_shape = Some(shape);
        }
        let first_scene_wall = st.walls.len();
        for w in &f.walls {
            st.walls.push(Wall {
                name: w.name.clone(),
                shape: match w.shape {
                    WallShapeSpec::HalfSpace { normal } => WallShape::HalfSpace { normal: vec3(normal, 1.0).normalize() },
                    WallShapeSpec::Cuboid { half_extents } => WallShape::Cuboid { half_extents: vec3(half_extents, lf) },
                },
                position: vec3(w.position, lf),
                velocity: vec3(w.velocity, vf),
                material: find(&w.material),
                force: Vector3::zeros(),
                displacement: Vector3::zeros(),
            });
        }
        st.probes = f
            .contact_traces
            .iter()
            .map(|t| match (t.b, &t.wall) {
                (Some(b), _) => ContactProbe::new(t.a, b),
                (None, Some(w)) => {
                    ContactProbe::with_wall(t.a, first_scene_wall + f.walls.iter().position(|x| &x.name == w).expect("checked"))
                }
                (None, None) => unreachable!("checked: a trace has a partner"),
            })
            .collect();
        st.loads = f
            .loads
            .iter()
            .map(|l| ExternalLoad {
                particle: l.particle as u32,
                force: vec3(l.force, u.factor(Dim::Force)),
                torque: vec3(l.torque, u.factor(Dim::Torque)),
            })
            .collect();
        if let Some(first) = f.bonds.first() {
            let pairs: Vec<(usize, usize)> = f.bonds.iter().map(|b| (b.a, b.b)).collect();
            st.bonds.create_listed(&st.particles.clone(), self.bond_params(&first.binder, first.damping_ratio), &pairs, 0.0);
        }
        if st.particles.is_empty() {
            return Err(self.error_at(
                "particles",
                0,
                "particles".into(),
                "the scene has no particles (give `particles` or `packings`)".into(),
            ));
        }
        let mean_r = st.particles.radius.iter().sum::<f64>() / st.particles.len() as f64;
        st.skin = f.skin.map_or(0.1 * mean_r, |s| s.0 * lf);
        // The critical step needs the mixed laws: probe with a tiny step first.
        st.dt = f64::MIN_POSITIVE;
        st.step_estimate = f.time_step.estimate();
        let probe = Simulation::new(st.clone(), 1).map_err(|e| self.error_at("materials", 0, "materials".into(), e.to_string()))?;
        // An automatic step starts from the running estimate (the contact network of a
        // prepared specimen included); a fraction of the critical step keeps the set-up one.
        let critical = match f.time_step {
            TimeStepSpec::Auto(_) | TimeStepSpec::AutoModes(_) => probe.running_critical_step(),
            _ => probe.critical_time_step().smallest(),
        };
        st.dt = match f.time_step {
            TimeStepSpec::Absolute(dt) => dt.0 * u.factor(Dim::Time),
            TimeStepSpec::FractionOfCritical(frac) | TimeStepSpec::Auto(frac) | TimeStepSpec::AutoModes(frac) => match critical {
                Some(c) => frac.0 * c.dt,
                None => {
                    return Err(self.error_at(
                        "time_step",
                        0,
                        "time_step".into(),
                        "FractionOfCritical and Auto need a contact law with a stiffness; give Absolute".into(),
                    ));
                }
            },
        };
        // An output row per step at the most: an interval below the step would ask the output
        // clock for rows it can never reach (issue #16: 1e-300 s looped for ever).
        let interval = self.output_interval();
        if interval < st.dt {
            return Err(self.error_at(
                "output_interval",
                0,
                "output_interval".into(),
                format!("{interval:e} s is below the time step {:e} s: at most one row per step", st.dt),
            ));
        }
        // A bound on the steps (issue #16: `dt: 1e-300` or `duration: 1e308` were accepted and
        // `check` printed "inf steps").
        let steps = self.duration() / st.dt;
        if !(steps <= MAX_STEPS) {
            return Err(self.error_at(
                "duration",
                0,
                "duration".into(),
                format!("{:e} s at a time step of {:e} s is {steps:e} steps, above the bound of {MAX_STEPS:e}", self.duration(), st.dt),
            ));
        }
        let sim = Simulation::new(st, threads).map_err(|e| {
            let field = "time_step";
            self.error_at(field, 0, field.into(), e.to_string())
        })?;
        let plan = specimen.filter(|_| !f.stages.is_empty()).map(|sp| ExperimentPlan {
            stages: self.stages(),
            drive: sp.drive,
            ends: sp.ends,
            section: final_shape.unwrap_or(sp.shape).section(),
            specimen_material: sp.material,
            dt_fraction: match f.time_step {
                TimeStepSpec::FractionOfCritical(x) | TimeStepSpec::Auto(x) | TimeStepSpec::AutoModes(x) => Some(x.0),
                TimeStepSpec::Absolute(_) => None,
            },
            preparation,
        });
        Ok((sim, plan))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"(
    version: 1,
    materials: [(name: "glass", density: 2800, youngs_modulus: 4.8e10, poisson_ratio: 0.2)],
    particles: [
        (radius: 0.01, position: (0, 0, 0), material: "glass"),
        (radius: 0.01, position: (0.03, 0, 0), velocity: (-1, 0, 0), material: "glass", traced: true),
    ],
    time_step: FractionOfCritical(0.1),
    duration: 1e-3,
    output_interval: 1e-4,
)"#;

    fn parse(text: &str) -> Result<Scene, SceneError> {
        Scene::parse(Path::new("t.ron"), text.to_string())
    }

    #[test]
    fn good_scene_builds() {
        let s = parse(GOOD).unwrap();
        let sim = s.build(1).unwrap();
        assert_eq!(sim.state.particles.len(), 2);
        assert_eq!(s.traced(), vec![1]);
    }

    #[test]
    fn thesis_units_convert() {
        let text = GOOD
            .replace("version: 1,", "version: 1, units: Thesis,")
            .replace("youngs_modulus: 4.8e10", "youngs_modulus: 94000")
            .replace("density: 2800", "density: 1.5e-3");
        let m = &parse(&text).unwrap().materials()[0];
        assert!((m.youngs_modulus - 9.4e10).abs() < 1.0);
        assert!((m.density - 1500.0).abs() < 1e-9);
    }

    #[test]
    fn thesis_units_convert_loads_and_listed_bonds() {
        // Thesis units: a force in N stays N, a torque in N·mm is 1e-3 N·m, a binder in MPa is
        // 1e6 Pa.
        let text = GOOD
            .replace("version: 1,", "version: 1, units: Thesis,")
            .replace("youngs_modulus: 4.8e10", "youngs_modulus: 48000")
            .replace("density: 2800", "density: 2.8e-3")
            .replace("(0.03, 0, 0)", "(30, 0, 0)")
            .replace("radius: 0.01", "radius: 10")
            .replace("duration: 1e-3,", "duration: 1,")
            .replace("output_interval: 1e-4,", "output_interval: 0.1,")
            .replace(
                "time_step:",
                "loads: [(particle: 1, force: (0, 2, 0), torque: (0, 0, 5))],\n    \
                 bonds: [(a: 0, b: 1, binder: (youngs_modulus: 71100, shear_modulus: 20385, yield_stress: 3500))],\n    time_step:",
            );
        let sim = parse(&text).unwrap().build(1).unwrap();
        let l = &sim.state.loads[0];
        assert_eq!((l.particle, l.force, l.torque), (1, Vector3::new(0.0, 2.0, 0.0), Vector3::new(0.0, 0.0, 5e-3)));
        let b = &sim.state.bonds;
        assert_eq!(b.bonds.len(), 1);
        assert!((b.params.unwrap().material.youngs_modulus - 7.11e10).abs() < 1.0);
        assert!((b.bonds[0].reference.length - 0.03).abs() < 1e-15, "L₀ = {} m", b.bonds[0].reference.length);
    }

    #[test]
    fn binder_radius_convention_reaches_the_bond_law() {
        use crate::dem::laws::bond::BondRadius;
        use crate::lab::experiment::Stage;
        // Without `radius` the binder keeps MODEL.md's mean radius; a factor is dimensionless
        // (Thesis units leave it alone).
        let bond = |radius: &str| {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/uniaxial_compression_small.ron");
            let text = std::fs::read_to_string(&path).unwrap().replace("yield_stress: 3500)", &format!("yield_stress: 3500{radius})"));
            match parse(&text).unwrap().stages()[1] {
                Stage::Bond { params, .. } => params.material.radius,
                ref s => panic!("{s:?}"),
            }
        };
        assert_eq!(bond(""), BondRadius::Mean);
        assert_eq!(bond(", radius: Min"), BondRadius::Min);
        assert_eq!(bond(", radius: ScaledMin(0.5)"), BondRadius::ScaledMin(0.5));
    }

    #[test]
    fn bad_value_names_line_field_and_value() {
        let e = parse(&GOOD.replace("poisson_ratio: 0.2", "poisson_ratio: 0.7")).unwrap_err();
        assert_eq!(e.field, "materials[0].poisson_ratio");
        assert_eq!(e.position.map(|p| p.0), Some(3));
        assert!(e.to_string().contains("0.7") && e.to_string().contains("(-1, 0.5)"), "{e}");
    }

    #[test]
    fn unknown_field_is_rejected() {
        let e = parse(&GOOD.replace("duration: 1e-3,", "duration: 1e-3, durration: 2,")).unwrap_err();
        assert!(e.to_string().contains("durration"), "{e}");
        assert_eq!(e.position.map(|p| p.0), Some(9));
    }

    #[test]
    fn unknown_material_is_located() {
        let e =
            parse(&GOOD.replace(r#"velocity: (-1, 0, 0), material: "glass""#, r#"velocity: (-1, 0, 0), material: "glas""#)).unwrap_err();
        assert_eq!(e.field, "particles[1].material");
        assert_eq!(e.position.map(|p| p.0), Some(6));
        assert!(e.message.contains("\"glas\""), "{e}");
    }
}
