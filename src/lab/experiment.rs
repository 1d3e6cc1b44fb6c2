//! Laboratory experiments as scripted stages (SCENES.md, thesis chapter 5): a specimen is
//! prepared, confined, bonded and loaded, and every loading run measures what a researcher
//! reads off such a test. No Bevy here: the runner calls [`Experiment::after_step`] after every
//! step and [`Experiment::record`] at every output row.
//!
//! Stages run in the order the scene lists them:
//! - **Relax**: strongly damped free motion (background damping γ) until the mechanical
//!   energy has fallen to a fraction of its value at the stage start; container walls
//!   (`container_*`) are removed first, so an inflated cylinder relaxes to a stress-free state.
//! - **Confine**: the membranes carry the confining pressure p, the platens are servo-driven
//!   to the same axial stress, background damping on, until a steady state (criterion below).
//! - **Bond**: bonds between all specimen grains whose surfaces are closer than a gap; the time
//!   step is reduced if the bonds' modes need it.
//! - **Load**: platens (or the top and bottom grain layers) move apart or together at a
//!   constant nominal strain rate until an axial strain, or until the stress has dropped to a
//!   fraction of its peak.
//!
//! Measurements (one row per output interval, `experiment.csv`), all from the start of loading:
//! - axial strain ε_a = (h₀ − h)/h₀ (compression positive), h the platen distance, or the
//!   distance of the mean heights of the two driven layers;
//! - axial stress σ_a = F/A (compression positive), F the mean of the reactions on the two
//!   platens (layers: on the driven grains) along z, A the current cross-section: plane strain
//!   w·d with the current width w = w₀ · mean|x − x̄|(t)/mean|x − x̄|(t₀) of the specimen's grains
//!   (the depth d is fixed by the walls); cylinder π R², R = R₀ · mean ρ(t)/mean ρ(t₀);
//! - volumetric strain ε_v = (V − V₀)/V₀ with V = A h (dilation positive);
//! - inertial number I = ε̇ d50 √(ρ/p) with p the mean stress (quasi-static: I ≪ 10⁻³);
//! - broken-bond percentage, frictional and viscous dissipation, kinetic energy, coordination.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::analysis::membership::stayed_with_specimen;
use crate::dem::bonds::BondParams;
use crate::dem::membrane::Membrane;
use crate::dem::{Along, Motion, SimState, Simulation};
use crate::prep::specimen::{Drive, Ends, Section, WallRole};

/// One stage, SI.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Stage {
    Relax {
        /// Background damping γ, 1/s.
        damping: f64,
        /// Ends when kinetic + elastic energy < this fraction of its value at the stage start.
        energy_ratio: f64,
        /// Longest the stage may take, s.
        max_duration: f64,
        /// Membrane pressure during the relaxation, Pa (keeps the grains inside while the
        /// inflation's overlaps are released); `None`: membranes unloaded.
        pressure: Option<f64>,
    },
    Confine {
        /// Confining pressure p, Pa.
        pressure: f64,
        damping: f64,
        /// Steady when, over one output interval, the relative volume change and the
        /// relative platen-stress error are below this, and kinetic < this × elastic energy.
        tolerance: f64,
        max_duration: f64,
        /// Friction off while confining (the specimen's grains): the packing densifies towards
        /// the frictionless random close packing; friction returns when the stage ends.
        frictionless: bool,
        /// Largest strain rate of the platen servo, 1/s ([`DEFAULT_SERVO_RATE`]).
        servo_rate: f64,
    },
    Bond {
        /// Surface gap within which grains are bonded, m.
        gap: f64,
        params: BondParams,
    },
    Load {
        /// Nominal axial strain rate, 1/s; positive compresses, negative stretches.
        strain_rate: f64,
        /// Ends at this |axial strain|.
        until_strain: f64,
        /// Ends once the stress has fallen below this fraction of its peak (after the peak).
        until_stress_drop: Option<f64>,
        damping: f64,
    },
}

impl Stage {
    pub fn kind(&self) -> StageKind {
        match self {
            Stage::Relax { .. } => StageKind::Relax,
            Stage::Confine { .. } => StageKind::Confine,
            Stage::Bond { .. } => StageKind::Bond,
            Stage::Load { .. } => StageKind::Load,
        }
    }
}

/// Which stage a record or a row belongs to; written lower case (`relax`, …) in the files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageKind {
    Relax,
    Confine,
    Bond,
    Load,
}

impl StageKind {
    /// The name in `experiment.csv` and `experiment.json`.
    pub fn name(self) -> &'static str {
        match self {
            StageKind::Relax => "relax",
            StageKind::Confine => "confine",
            StageKind::Bond => "bond",
            StageKind::Load => "load",
        }
    }
}

/// One output row of an experiment (`experiment.csv`), SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExperimentRow {
    /// Simulated time, s.
    pub time: f64,
    pub step: u64,
    /// The stage running; `None` once the last one ended (`done` in the file).
    pub stage: Option<StageKind>,
    pub measurement: Measurement,
    /// Intact bonds.
    pub bonds: usize,
    /// Energies, J.
    pub friction_energy: f64,
    pub damping_energy: f64,
    pub kinetic_energy: f64,
    pub elastic_energy: f64,
}

/// Default largest strain rate of the confining servo, 1/s. The servo moves both platens at a
/// combined strain rate ε̇ = servo_rate · clamp(σ_error/p, −1, 1), so near the target the stress
/// relaxes with the time constant τ = p/(E ε̇_max) (E the specimen's axial stiffness). A servo
/// faster than the axial wave's travel time h/√(E/ρ) (~0.8 ms for the full biaxial specimen:
/// E ≈ 200 MPa at 0.1 MPa, mass-scaled ρ) overshoots: at 2 1/s (τ ≈ 0.25 ms) the platen stress
/// of the full specimen cycled between 0.02 and 0.18 MPa through the whole confinement and
/// loading started at 1.8 p. At 0.1 1/s, τ ≈ 5 ms ≈ 6 travel times, and 30 ms of confinement
/// can move the platens by 0.3 % of the height, ~0.6 MPa of stress.
pub const DEFAULT_SERVO_RATE: f64 = 0.1;

/// Axial strain over which a loading stage ramps its drive linearly from rest to the full
/// strain rate. Started at full speed, the platens' impact on the confined specimen put a
/// force spike into the first 0.1 ms that exceeded the later peak of the unbonded biaxial
/// specimen (the "peak" came at 1e-5 strain). Over 0.1 % strain the ramp lasts 1.25 ms at
/// 0.8 1/s, about one and a half axial wave travel times of the full specimen.
pub const LOAD_RAMP_STRAIN: f64 = 1e-3;

/// A scripted experiment, SI.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentPlan {
    pub stages: Vec<Stage>,
    pub drive: Drive,
    /// How the membranes' end rows or the driven layers follow the drive (absent from older
    /// checkpoints: clamped, the only kind then).
    #[serde(default, skip_serializing_if = "is_clamped")]
    pub ends: Ends,
    pub section: Section,
    /// The specimen's grains (membrane nodes excluded).
    pub specimen_material: u16,
    /// The time step as a fraction of the critical step, if the scene gives it so.
    pub dt_fraction: Option<f64>,
    /// What the preparation reported (inflation), kept for `experiment.json`.
    pub preparation: serde_json::Value,
}

fn is_clamped(e: &Ends) -> bool {
    *e == Ends::Clamped
}

/// What happened in one stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    pub stage: StageKind,
    pub start_step: u64,
    pub start_time: f64,
    pub end_step: u64,
    pub end_time: f64,
    /// Why it ended.
    pub reason: String,
    /// Stage-specific figures (criterion values, bonds created, …).
    pub figures: serde_json::Value,
}

/// The axial reference of the loading stage.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct LoadRef {
    h0: f64,
    spread0: f64,
    section0: f64,
    rotation0: Vec<Vector3<f64>>,
    top: Vec<usize>,
    bottom: Vec<usize>,
    rate: f64,
}

/// One row of measurements.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    pub axial_strain: f64,
    pub axial_stress: f64,
    pub lateral_stress: f64,
    pub volumetric_strain: f64,
    pub height: f64,
    pub section: f64,
    pub broken_percent: f64,
    pub inertial_number: f64,
    pub coordination: f64,
}

/// Friction and dilatancy mobilised at the peak of a confined compression test (or at a given
/// strain, [`StrengthAngles::mobilised_at`]), and the classic bounds of a plane-strain shear
/// band's inclination to the minor principal stress direction (here the horizontal: σ₃ is
/// lateral), all in degrees.
///
/// - friction angle φ: sin φ = (σ₁ − σ₃)/(σ₁ + σ₃) at the specimen's peak ([`specimen_peak`]:
///   the largest row past the drive's start-up), not at the largest row of all, which at a fast
///   rate is the start-up spike;
/// - dilatancy angle ψ: sin ψ = −ε̇_v/(ε̇₁ − ε̇₃) with compression positive, which in plane strain
///   (ε₂ = 0) and with r = dε_v/dε₁ (dilation positive, the rows' volumetric strain) reads
///   sin ψ = r/(2 + r); r is the least-squares slope of ε_v against ε₁ over the rows within
///   [`DILATANCY_WINDOW`] of the peak strain;
/// - Roscoe (1970) 45° + ψ/2, Arthur et al. (1977) 45° + (φ + ψ)/4, Coulomb 45° + φ/2
///   (Vardoulakis & Sulem 1995, ch. 1; Vermeer 1990 for the range a band may take between them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StrengthAngles {
    /// Axial strain the angles are read at: the peak's ([`StrengthAngles::of`]) or the one
    /// asked for ([`StrengthAngles::mobilised_at`]).
    #[serde(alias = "peak_strain")]
    pub strain: f64,
    pub friction_deg: f64,
    pub dilatancy_deg: f64,
    pub roscoe_deg: f64,
    pub arthur_deg: f64,
    pub coulomb_deg: f64,
}

/// Half-width of the strain window about the peak over which the dilatancy rate is fitted
/// (1 % axial strain: about ten output rows of the shipped biaxial scenes).
pub const DILATANCY_WINDOW: f64 = 0.01;

impl StrengthAngles {
    /// The angles of the loading rows `rows` (axial strain increasing, compression positive);
    /// `None` when there is no peak with a confining stress σ₃ > 0 (an unconfined test has no
    /// friction angle to read) or fewer than 3 rows lie in the window.
    pub fn of(rows: &[Measurement]) -> Option<StrengthAngles> {
        let peak = specimen_peak(rows)?;
        Self::read(&window(rows, peak.axial_strain), peak.axial_strain, peak.axial_stress, peak.lateral_stress)
    }

    /// The angles mobilised at axial strain `strain`: φ from the mean σ₁ and σ₃ of the rows
    /// within [`DILATANCY_WINDOW`] of it (one row carries the stick-slip noise of the specimen),
    /// ψ from the slope of ε_v against ε₁ over the same rows, as at the peak. After the peak the
    /// specimen deforms in its band and its rigid remainder adds no strain, so these are the
    /// band's own friction and dilatancy, and Roscoe's 45° + ψ/2 is the zero-extension direction
    /// of the band's current deformation (README, "Band inclinations"). `None` as for
    /// [`StrengthAngles::of`].
    pub fn mobilised_at(rows: &[Measurement], strain: f64) -> Option<StrengthAngles> {
        let near = window(rows, strain);
        let k = near.len() as f64;
        let s1 = near.iter().map(|m| m.axial_stress).sum::<f64>() / k;
        let s3 = near.iter().map(|m| m.lateral_stress).sum::<f64>() / k;
        Self::read(&near, strain, s1, s3)
    }

    /// φ from σ₁ and σ₃ (Pa), ψ from the rows `near` ([`window`] about `strain`).
    fn read(near: &[&Measurement], strain: f64, s1: f64, s3: f64) -> Option<StrengthAngles> {
        if !(s3 > 0.0 && s1 > s3) {
            return None;
        }
        let near: Vec<(f64, f64)> = near.iter().map(|m| (m.axial_strain, m.volumetric_strain)).collect();
        if near.len() < 3 {
            return None;
        }
        let k = near.len() as f64;
        let (mx, my) = (near.iter().map(|p| p.0).sum::<f64>() / k, near.iter().map(|p| p.1).sum::<f64>() / k);
        let sxx: f64 = near.iter().map(|p| (p.0 - mx).powi(2)).sum();
        if sxx <= 0.0 {
            return None;
        }
        let r = near.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>() / sxx;
        let friction = ((s1 - s3) / (s1 + s3)).asin().to_degrees();
        let dilatancy = (r / (2.0 + r)).clamp(-1.0, 1.0).asin().to_degrees();
        Some(StrengthAngles {
            strain,
            friction_deg: friction,
            dilatancy_deg: dilatancy,
            roscoe_deg: 45.0 + dilatancy / 2.0,
            arthur_deg: 45.0 + (friction + dilatancy) / 4.0,
            coulomb_deg: 45.0 + friction / 2.0,
        })
    }
}

/// The rows within [`DILATANCY_WINDOW`] of axial strain `strain`, in order.
fn window(rows: &[Measurement], strain: f64) -> Vec<&Measurement> {
    rows.iter().filter(|m| (m.axial_strain - strain).abs() <= DILATANCY_WINDOW).collect()
}

/// Width of the running mean of [`smoothed_peak`]: 1 % axial strain, six rows of the shipped
/// biaxial scenes. One row's stress carries the specimen's stick-slip noise (±5 % at 1 400
/// grains, measured); the mean over six rows a third of it.
pub const SMOOTHING_STRAIN: f64 = 0.01;

/// Strain before which rows do not enter [`smoothed_peak`]: five times the drive's ramp
/// ([`LOAD_RAMP_STRAIN`], 0.1 %), past the start-up spike that the platens' acceleration sends
/// through the specimen (0.39 MPa at 0.1 % strain at four times the shipped rate of the reduced
/// unbonded biaxial test, twice the specimen's strength).
pub const START_STRAIN: f64 = 5.0 * LOAD_RAMP_STRAIN;

/// The specimen's peak row: the largest axial stress (finite) past [`START_STRAIN`], where
/// the drive's start-up spike has passed; `None` without such a row. A brittle specimen's peak
/// is one row wide (the bonded cylinder's falls 15 % within ±0.5 % strain), so no smoothing
/// here: [`smoothed_peak`] is for comparing noisy unbonded runs.
pub fn specimen_peak(rows: &[Measurement]) -> Option<&Measurement> {
    rows.iter().filter(|m| may_be_the_peak(m)).max_by(|a, b| a.axial_stress.total_cmp(&b.axial_stress))
}

/// Whether row `m` counts for [`specimen_peak`]: past [`START_STRAIN`], with a finite stress.
/// Of rows with equal stresses the peak is the last (`max_by`).
pub fn may_be_the_peak(m: &Measurement) -> bool {
    m.axial_strain >= START_STRAIN && m.axial_stress.is_finite()
}

/// The largest running mean of the axial stress over [`SMOOTHING_STRAIN`] of strain (each row
/// past [`START_STRAIN`] with the rows within half of it, those before [`START_STRAIN`] left
/// out), Pa, and the strain of its centre row; `None` without rows past [`START_STRAIN`].
pub fn smoothed_peak(rows: &[Measurement]) -> Option<(f64, f64)> {
    let used: Vec<&Measurement> = rows.iter().filter(|m| m.axial_strain >= START_STRAIN).collect();
    used.iter()
        .map(|c| {
            let near: Vec<f64> =
                used.iter().filter(|m| (m.axial_strain - c.axial_strain).abs() <= 0.5 * SMOOTHING_STRAIN).map(|m| m.axial_stress).collect();
            (near.iter().sum::<f64>() / near.len() as f64, c.axial_strain)
        })
        .max_by(|a, b| a.0.total_cmp(&b.0))
}

/// The running experiment (cloned for the end-of-run writer, which may run off the frame
/// thread; serialised whole into a run's checkpoint, so a resumed run goes on in the same
/// stage with the same servo, peak and reference).
#[derive(Clone, Serialize, Deserialize)]
pub struct Experiment {
    pub plan: ExperimentPlan,
    current: usize,
    stage_start: (u64, f64),
    stage_energy0: f64,
    last_check: Option<(f64, f64)>,
    load: Option<LoadRef>,
    /// Largest axial stress so far in the loading stage (compression positive for
    /// compression, tension positive for tension), Pa, and the strain there.
    pub peak: (f64, f64),
    pub records: Vec<StageRecord>,
    pub finished: bool,
    /// The step of a state the files must keep (the start of loading, the reference of the
    /// homogenisation), until [`Self::take_reference_request`] hands it over.
    reference_request: Option<u64>,
    last: Measurement,
    d50: f64,
    /// Which grains were with the specimen at the last recorded row ([`Self::with_specimen`];
    /// empty before the first): the lateral spread, hence the section, the stress and the
    /// volumetric strain, follow the specimen, not the fragments a brittle failure ejects.
    members: Vec<bool>,
    /// The materials before a frictionless confinement.
    saved_materials: Option<Vec<crate::dem::Material>>,
}

impl Experiment {
    /// Checks an experiment read back from a checkpoint against the state it resumes with:
    /// every index in range and every per-grain list as long as the state's, so that no later
    /// step can fail on a damaged file. Errors name the field.
    pub fn check_against(&self, st: &SimState) -> Result<(), String> {
        let n = st.particles.len();
        if self.current > self.plan.stages.len() {
            return Err(format!("experiment.current: stage {} of {}", self.current, self.plan.stages.len()));
        }
        if self.plan.specimen_material as usize >= st.materials.len() {
            return Err(format!("experiment.plan.specimen_material: {} of {} materials", self.plan.specimen_material, st.materials.len()));
        }
        if let Some(l) = &self.load {
            if let Some(&i) = l.top.iter().chain(&l.bottom).find(|&&i| i >= n) {
                return Err(format!("experiment.load: grain {i} of {n}"));
            }
            if l.rotation0.len() != n {
                return Err(format!("experiment.load.rotation0: {} rotations for {n} grains", l.rotation0.len()));
            }
            if !(l.rate.is_finite() && l.rate != 0.0 && l.h0.is_finite()) {
                return Err(format!("experiment.load: rate {} 1/s, height {} m", l.rate, l.h0));
            }
        }
        if !(self.members.is_empty() || self.members.len() == n) {
            return Err(format!("experiment.members: {} flags for {n} grains", self.members.len()));
        }
        if let Some(saved) = &self.saved_materials {
            let mut probe = st.clone();
            probe.materials = saved.clone();
            crate::dem::sim::validate_state(&probe).map_err(|e| format!("experiment.saved_materials: {e}"))?;
        }
        Ok(())
    }

    /// Starts `plan` on `sim` (the first stage begins now).
    pub fn start(plan: ExperimentPlan, sim: &mut Simulation) -> Self {
        let d50 = crate::analysis::homogenisation::d50(&sim.state);
        let mut e = Experiment {
            plan,
            current: 0,
            stage_start: (sim.state.step, sim.state.time),
            stage_energy0: 0.0,
            last_check: None,
            load: None,
            peak: (0.0, 0.0),
            records: vec![],
            finished: false,
            reference_request: None,
            last: Measurement::default(),
            d50,
            members: vec![],
            saved_materials: None,
        };
        e.enter_stage(sim);
        e
    }

    /// The stage now running, if any.
    pub fn stage(&self) -> Option<&Stage> {
        self.plan.stages.get(self.current)
    }

    /// Index of the stage now running (`plan.stages.len()` once the last one ended).
    pub fn stage_index(&self) -> usize {
        self.current
    }

    /// Whether the grains' friction is switched off by a frictionless confinement right now
    /// (the materials of the scene return when it ends).
    pub fn friction_suspended(&self) -> bool {
        self.saved_materials.is_some()
    }

    /// Multiplies the times the running stage keeps (its start, the last steady-state check)
    /// by `factor`, for a state whose clock was scaled by the same factor (mass scaling,
    /// [`crate::lab::protocols`]): the stage's elapsed time, hence the loading's ramp, scales
    /// exactly with it.
    pub fn rescale_time(&mut self, factor: f64) {
        self.stage_start.1 *= factor;
        if let Some(c) = &mut self.last_check {
            c.0 *= factor;
        }
    }

    /// Changes the nominal strain rate (1/s) of every loading stage from now on: of the one
    /// running (its drive at once, or its ramp towards the new rate) and of those to come. A
    /// running load may not change direction (its peak and stop criteria assume one sign).
    pub fn set_strain_rate(&mut self, sim: &mut Simulation, rate: f64) -> Result<(), String> {
        if !(rate.is_finite() && rate != 0.0) {
            return Err(format!("{rate}: must be non-zero and finite"));
        }
        if let Some(l) = &self.load
            && l.rate.signum() != rate.signum()
        {
            return Err(format!("{rate}: the running load goes the other way ({} 1/s); a load cannot change direction", l.rate));
        }
        let from = self.current.min(self.plan.stages.len());
        for s in &mut self.plan.stages[from..] {
            if let Stage::Load { strain_rate, .. } = s {
                *strain_rate = rate;
            }
        }
        if let Some(l) = &mut self.load {
            l.rate = rate;
            let elapsed = sim.state.time - self.stage_start.1;
            let ramp = (elapsed * rate.abs() / LOAD_RAMP_STRAIN).min(1.0);
            let (v, top, bottom) = (0.5 * rate * l.h0 * ramp, l.top.clone(), l.bottom.clone());
            self.set_drive(sim, -v, v, &top, &bottom);
        }
        Ok(())
    }

    /// Changes the confining pressure p (Pa) of the confinement stages to come and, once
    /// confinement has begun, the membranes' pressure now (the servo of a running confinement
    /// follows the new target).
    pub fn set_confining_pressure(&mut self, sim: &mut Simulation, p: f64) -> Result<(), String> {
        if !(p.is_finite() && p > 0.0) {
            return Err(format!("value {p} must be positive and finite"));
        }
        let mut confined = false;
        for (k, s) in self.plan.stages.iter_mut().enumerate() {
            if let Stage::Confine { pressure, .. } = s {
                confined |= k <= self.current;
                if k >= self.current {
                    *pressure = p;
                }
            }
        }
        if confined {
            for m in &mut sim.state.membranes {
                m.pressure = p;
            }
        }
        Ok(())
    }

    /// Step at which loading started.
    pub fn load_start_step(&self) -> Option<u64> {
        self.records
            .iter()
            .find(|r| r.stage == StageKind::Load)
            .map(|r| r.start_step)
            .or_else(|| matches!(self.stage(), Some(Stage::Load { .. })).then_some(self.stage_start.0))
    }

    /// The specimen's grains (material [`ExperimentPlan::specimen_material`]) that stayed with
    /// it in `st`: [`stayed_with_specimen`], the one rule of the band analysis and the studies.
    pub fn with_specimen(&self, st: &SimState) -> Vec<bool> {
        let mat = self.plan.specimen_material;
        let mine: Vec<bool> = st.particles.material.iter().map(|&m| m == mat).collect();
        stayed_with_specimen(&st.particles.position, &st.particles.radius, &mine)
    }

    /// Rotation of every grain since the start of loading, rad (zero before).
    pub fn rotation_since_load(&self, st: &SimState) -> Vec<Vector3<f64>> {
        match &self.load {
            Some(l) => st.particles.rotation.iter().zip(&l.rotation0).map(|(a, b)| a - b).collect(),
            None => vec![Vector3::zeros(); st.particles.len()],
        }
    }

    fn enter_stage(&mut self, sim: &mut Simulation) {
        self.stage_start = (sim.state.step, sim.state.time);
        self.last_check = None;
        let st = &mut sim.state;
        self.stage_energy0 = st.energy.kinetic + st.energy.elastic;
        let Some(stage) = self.plan.stages.get(self.current).cloned() else {
            self.finished = true;
            return;
        };
        match stage {
            Stage::Relax { damping, pressure, .. } => {
                st.background_damping = damping;
                for m in &mut st.membranes {
                    m.pressure = pressure.unwrap_or(0.0);
                }
                let container = |w: &crate::dem::Wall| WallRole::of(&w.name).is_some_and(WallRole::is_container);
                if st.walls.iter().any(container) {
                    let walls = st.walls.iter().filter(|w| !container(w)).cloned().collect();
                    sim.set_walls(walls);
                }
                self.stage_energy0 = sim.state.energy.kinetic + sim.state.energy.elastic;
            }
            Stage::Confine { pressure, damping, frictionless, .. } => {
                st.background_damping = damping;
                for m in &mut st.membranes {
                    m.pressure = pressure;
                }
                if frictionless {
                    let mut materials = st.materials.clone();
                    let m = &mut materials[self.plan.specimen_material as usize];
                    (m.static_friction, m.dynamic_friction) = (0.0, 0.0);
                    self.saved_materials = Some(st.materials.clone());
                    sim.set_materials(materials);
                }
            }
            Stage::Bond { gap, params } => {
                let mat = self.plan.specimen_material;
                let p = &st.particles;
                let eligible = |i: usize, j: usize| p.material[i] == mat && p.material[j] == mat;
                let added = st.bonds.create_within_gap(p, params, gap, st.time, eligible);
                let mut figures = serde_json::json!({ "bonds_created": added, "gap_m": gap });
                if let Some(frac) = self.plan.dt_fraction {
                    let critical = sim.critical_time_step().smallest();
                    if let Some(c) = critical
                        && frac * c.dt < sim.state.dt
                    {
                        figures["dt_before_s"] = sim.state.dt.into();
                        sim.state.dt = frac * c.dt;
                        figures["dt_after_s"] = sim.state.dt.into();
                        figures["critical_mode"] = c.mode.into();
                    }
                }
                let n = sim.state.particles.material.iter().filter(|&&m| m == mat).count();
                figures["bonds_per_grain"] = (2.0 * added as f64 / n.max(1) as f64).into();
                self.close_stage(sim, "bonds created".into(), figures);
            }
            Stage::Load { strain_rate, damping, .. } => {
                st.background_damping = damping;
                self.begin_load(sim, strain_rate);
                // The reference state of the homogenisation (HOMOGENISATION.md: displacements
                // and rotations are measured from the start of loading): the files keep it.
                self.reference_request = Some(sim.state.step);
            }
        }
    }

    fn close_stage(&mut self, sim: &mut Simulation, reason: String, figures: serde_json::Value) {
        let stage = self.plan.stages[self.current].kind();
        self.records.push(StageRecord {
            stage,
            start_step: self.stage_start.0,
            start_time: self.stage_start.1,
            end_step: sim.state.step,
            end_time: sim.state.time,
            reason,
            figures,
        });
        self.current += 1;
        self.enter_stage(sim);
    }

    fn specimen_grains<'a>(&self, st: &'a SimState) -> impl Iterator<Item = usize> + 'a {
        let mat = self.plan.specimen_material;
        (0..st.particles.len()).filter(move |&i| st.particles.material[i] == mat)
    }

    /// Lateral spread of the grains with the specimen: mean |x − x̄| (plane strain) or mean
    /// radial distance (cylinder), m.
    fn spread(&self, st: &SimState) -> f64 {
        let p = &st.particles;
        let idx: Vec<usize> = self.specimen_grains(st).filter(|&i| self.members.get(i).is_none_or(|&m| m)).collect();
        let n = idx.len().max(1) as f64;
        match self.plan.section {
            Section::PlaneStrain { .. } => {
                let mean = idx.iter().map(|&i| p.position[i].x).sum::<f64>() / n;
                idx.iter().map(|&i| (p.position[i].x - mean).abs()).sum::<f64>() / n
            }
            Section::Cylinder => {
                let (cx, cy) =
                    (idx.iter().map(|&i| p.position[i].x).sum::<f64>() / n, idx.iter().map(|&i| p.position[i].y).sum::<f64>() / n);
                idx.iter().map(|&i| (p.position[i].x - cx).hypot(p.position[i].y - cy)).sum::<f64>() / n
            }
        }
    }

    /// Current cross-section, m². Plane strain with membranes: the mean distance of the two
    /// sheets' contact surfaces (node centres ∓ r_m) times the depth; otherwise from the grains'
    /// outer extent (plane strain: x extent times depth; cylinder: π R², R the largest radial
    /// reach).
    fn extent_section(&self, st: &SimState) -> f64 {
        let p = &st.particles;
        if let (Section::PlaneStrain { depth }, [a, b, ..]) = (self.plan.section, &st.membranes[..]) {
            let mean_x = |m: &Membrane| m.nodes.iter().map(|&k| p.position[k as usize].x).sum::<f64>() / m.nodes.len() as f64;
            let r_m = p.radius[a.nodes[0] as usize];
            return ((mean_x(b) - mean_x(a)).abs() - 2.0 * r_m) * depth;
        }
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut rmax: f64 = 0.0;
        for i in self.specimen_grains(st) {
            lo = lo.min(p.position[i].x - p.radius[i]);
            hi = hi.max(p.position[i].x + p.radius[i]);
            rmax = rmax.max(p.position[i].x.hypot(p.position[i].y) + p.radius[i]);
        }
        match self.plan.section {
            Section::PlaneStrain { depth } => (hi - lo) * depth,
            Section::Cylinder => std::f64::consts::PI * rmax * rmax,
        }
    }

    /// The implicit dashpots' share of the axial force [`Self::height_and_force`] reports, N
    /// (0 under explicit dashpots, whose share is not kept apart): the contacts of the platens
    /// and of the membrane rows clamped to them, halved top minus bottom as there.
    fn platen_dashpot_force(&self, st: &SimState) -> f64 {
        if st.normal_dashpot != crate::dem::state::DashpotScheme::Implicit || !matches!(self.plan.drive, Drive::Platens) {
            return 0.0;
        }
        let side = |role: WallRole| st.walls.iter().position(|w| w.name == role.name());
        let (Some(top), Some(bottom)) = (side(WallRole::PlatenTop), side(WallRole::PlatenBottom)) else { return 0.0 };
        // +1 for the top platen and its rows, −1 for the bottom ones.
        let mut row = vec![0.0f64; st.particles.len()];
        for m in &st.membranes {
            for (top, sign) in [(true, 1.0), (false, -1.0)] {
                for k in m.end_row(top) {
                    row[k] = sign;
                }
            }
        }
        let mut f = 0.0;
        for c in st.wall_contacts.iter().filter(|c| c.state.touching) {
            let sign = if c.wall as usize == top {
                1.0
            } else if c.wall as usize == bottom {
                -1.0
            } else {
                0.0
            };
            f += sign * c.dashpot.damper_force * c.dashpot.normal.z;
        }
        for (c, d) in st.pairs.iter().zip(&st.pair_dashpot).filter(|(c, d)| c.state.touching && d.damper_force != 0.0) {
            // The force on j is +damper n, on i −damper n.
            f += (row[c.j as usize] - row[c.i as usize]) * d.damper_force * d.normal.z;
        }
        0.5 * f
    }

    fn height_and_force(&self, st: &SimState) -> (f64, f64) {
        match self.plan.drive {
            Drive::Platens => {
                let find = |role: WallRole| st.walls.iter().find(|w| w.name == role.name());
                // The membranes' end rows follow the platens along z: what the grains push onto
                // them along z reaches the loading machine too (their drive supplies −f_z).
                let rows =
                    |top: bool| -> f64 { st.membranes.iter().map(|m| m.end_row(top).map(|k| st.particles.force[k].z).sum::<f64>()).sum() };
                match (find(WallRole::PlatenTop), find(WallRole::PlatenBottom)) {
                    (Some(t), Some(b)) => (t.position.z - b.position.z, 0.5 * ((t.force.z + rows(true)) - (b.force.z + rows(false)))),
                    _ => (f64::NAN, f64::NAN),
                }
            }
            Drive::Layers { thickness } => {
                let p = &st.particles;
                let (top, bottom) = match &self.load {
                    Some(l) => (l.top.clone(), l.bottom.clone()),
                    None => self.layers(st, thickness),
                };
                let mean_z = |s: &[usize]| s.iter().map(|&i| p.position[i].z).sum::<f64>() / s.len().max(1) as f64;
                // Force the specimen exerts on each layer: minus what the layer's drive supplies.
                let fz = |s: &[usize]| s.iter().map(|&i| p.force[i].z).sum::<f64>();
                (mean_z(&top) - mean_z(&bottom), 0.5 * (fz(&top) - fz(&bottom)))
            }
        }
    }

    fn layers(&self, st: &SimState, thickness: f64) -> (Vec<usize>, Vec<usize>) {
        let p = &st.particles;
        let idx: Vec<usize> = self.specimen_grains(st).collect();
        let zmax = idx.iter().map(|&i| p.position[i].z + p.radius[i]).fold(f64::NEG_INFINITY, f64::max);
        let zmin = idx.iter().map(|&i| p.position[i].z - p.radius[i]).fold(f64::INFINITY, f64::min);
        let top = idx.iter().copied().filter(|&i| p.position[i].z > zmax - thickness).collect();
        let bottom = idx.iter().copied().filter(|&i| p.position[i].z < zmin + thickness).collect();
        (top, bottom)
    }

    fn begin_load(&mut self, sim: &mut Simulation, rate: f64) {
        let (h0, _) = self.height_and_force(&sim.state);
        let (top, bottom) = match self.plan.drive {
            Drive::Layers { thickness } => self.layers(&sim.state, thickness),
            Drive::Platens => (vec![], vec![]),
        };
        self.set_drive(sim, 0.0, 0.0, &top, &bottom);
        self.load = Some(LoadRef {
            h0,
            spread0: self.spread(&sim.state),
            section0: self.extent_section(&sim.state),
            rotation0: sim.state.particles.rotation.clone(),
            top,
            bottom,
            rate,
        });
        self.peak = (0.0, 0.0);
    }

    /// Top moves at `v_top`, bottom at `v_bottom` along z (m/s). The membranes' end rows
    /// follow the platens, and the driven layers their velocity: in all three directions
    /// ([`Ends::Clamped`]: a membrane sealed to the end caps; wholly free end rows slid along
    /// the frictionless platens and let grains escape at the corners) or along z only
    /// ([`Ends::Sliding`]: they slide across it). The pressure on those rows goes to the
    /// platens, as on the end caps of a real cell.
    fn set_drive(&self, sim: &mut Simulation, v_top: f64, v_bottom: f64, top: &[usize], bottom: &[usize]) {
        let st = &mut sim.state;
        for w in &mut st.walls {
            match WallRole::of(&w.name) {
                Some(WallRole::PlatenTop) => w.velocity = Vector3::new(0.0, 0.0, v_top),
                Some(WallRole::PlatenBottom) => w.velocity = Vector3::new(0.0, 0.0, v_bottom),
                _ => {}
            }
        }
        let p = &mut st.particles;
        let ends = self.plan.ends;
        let mut drive = |k: usize, v: f64| {
            let w = Vector3::zeros();
            match ends {
                Ends::Clamped => {
                    let vel = Vector3::new(0.0, 0.0, v);
                    p.motion[k] = Motion { velocity: Some(vel), angular_velocity: Some(w), along: None };
                    p.velocity[k] = vel;
                }
                Ends::Sliding => {
                    let along = Along { axis: Vector3::z(), speed: v };
                    p.motion[k] = Motion { velocity: None, angular_velocity: Some(w), along: Some(along) };
                    p.velocity[k] = along.impose(p.velocity[k]);
                }
            }
            p.angular_velocity[k] = w;
        };
        for (set, v) in [(top, v_top), (bottom, v_bottom)] {
            for &i in set {
                drive(i, v);
            }
        }
        for m in &st.membranes {
            for (top, v) in [(true, v_top), (false, v_bottom)] {
                for k in m.end_row(top) {
                    drive(k, v);
                }
            }
        }
    }

    /// The measurements of the current state.
    pub fn measure(&self, st: &SimState) -> Measurement {
        let (h, f) = self.height_and_force(st);
        let lateral = st.membranes.first().map_or(0.0, |m| m.pressure);
        let mut m =
            Measurement { height: h, lateral_stress: lateral, broken_percent: 100.0 * st.bonds.broken_share(), ..Default::default() };
        let grains: Vec<usize> = self.specimen_grains(st).collect();
        let touching = st
            .pairs
            .iter()
            .filter(|c| {
                c.state.touching
                    && st.particles.material[c.i as usize] == self.plan.specimen_material
                    && st.particles.material[c.j as usize] == self.plan.specimen_material
            })
            .count();
        m.coordination = 2.0 * touching as f64 / grains.len().max(1) as f64;
        let (section, spread_ratio) = match &self.load {
            Some(l) => {
                let ratio = self.spread(st) / l.spread0;
                let s = match self.plan.section {
                    Section::PlaneStrain { .. } => l.section0 * ratio,
                    Section::Cylinder => l.section0 * ratio * ratio,
                };
                (s, ratio)
            }
            None => (self.extent_section(st), 1.0),
        };
        let _ = spread_ratio;
        m.section = section;
        // The reaction on the top platen points up (+z) under compression: compression positive.
        m.axial_stress = f / section;
        if let Some(l) = &self.load {
            m.axial_strain = (l.h0 - h) / l.h0;
            m.volumetric_strain = section * h / (l.section0 * l.h0) - 1.0;
            let rho = st.materials[self.plan.specimen_material as usize].density;
            let p_mean = match self.plan.section {
                Section::PlaneStrain { .. } => (m.axial_stress + 2.0 * lateral) / 3.0,
                Section::Cylinder => m.axial_stress / 3.0,
            }
            .abs()
            .max(1.0);
            m.inertial_number = l.rate.abs() * self.d50 * (rho / p_mean).sqrt();
        }
        m
    }

    /// [`Self::after_step`], then, where it started a new stage, the automatic step
    /// (`time_step: Auto(safety)`; `None`: a fixed step) lowered to the running limit at once
    /// ([`Simulation::lower_step_to_running_limit`]): a stage may change the stiffness (the Bond
    /// stage makes thousands of bonds in one step and lowers the critical step 3×). The runner
    /// and the biaxial suite both step experiments through this, so their steps agree bit for bit.
    pub fn after_step_with_auto_step(&mut self, sim: &mut Simulation, interval: f64, auto_safety: Option<f64>) {
        let stage = self.current;
        self.after_step(sim, interval);
        if self.current != stage {
            sim.lower_step_to_running_limit(auto_safety);
        }
    }

    /// Called after every step: checks the stage's end criterion and moves on.
    pub fn after_step(&mut self, sim: &mut Simulation, output_interval: f64) {
        let Some(stage) = self.stage().cloned() else {
            self.finished = true;
            return;
        };
        let elapsed = sim.state.time - self.stage_start.1;
        match stage {
            Stage::Relax { energy_ratio, max_duration, .. } => {
                let e = sim.state.energy.kinetic + sim.state.energy.elastic;
                let reached = e < energy_ratio * self.stage_energy0;
                if reached || elapsed >= max_duration {
                    let figures = serde_json::json!({ "energy_start_J": self.stage_energy0, "energy_end_J": e, "energy_ratio": e / self.stage_energy0.max(f64::MIN_POSITIVE) });
                    let reason =
                        if reached { format!("energy below {energy_ratio} of its start value") } else { "max_duration reached".into() };
                    sim.state.background_damping = 0.0;
                    self.close_stage(sim, reason, figures);
                }
            }
            Stage::Confine { pressure, tolerance, max_duration, servo_rate, .. } => {
                // Servo: the platens close or open at up to `servo_rate` (strain rate), in
                // proportion to the relative stress error ([`DEFAULT_SERVO_RATE`]).
                let (h, f) = self.height_and_force(&sim.state);
                let section = self.extent_section(&sim.state);
                // The servo reads the elastic reaction: implicit dashpots at the platens push
                // back with N_c D_n v at the servo's own speed (Table 5.1's D_n = 100 N·s/m:
                // ~2 p on the reduced specimen at 0.1 1/s), which made it limit-cycle between
                // 0.1 p and 2 p with the grains at rest.
                let error = ((f - self.platen_dashpot_force(&sim.state)) / section - pressure) / pressure;
                if matches!(self.plan.drive, Drive::Platens) {
                    let v = 0.5 * servo_rate * h * error.clamp(-1.0, 1.0);
                    self.set_drive(sim, v, -v, &[], &[]);
                }
                let since = sim.state.time - self.last_check.map_or(self.stage_start.1, |c| c.0);
                if since >= output_interval - 0.5 * sim.state.dt {
                    let volume = section * h;
                    let dv = self.last_check.map_or(f64::INFINITY, |c| ((volume - c.1) / c.1).abs());
                    self.last_check = Some((sim.state.time, volume));
                    let ke_ratio = sim.state.energy.kinetic / sim.state.energy.elastic.max(f64::MIN_POSITIVE);
                    let steady = dv < tolerance
                        && ke_ratio < tolerance
                        && (error.abs() < 10.0 * tolerance || !matches!(self.plan.drive, Drive::Platens));
                    if steady || elapsed >= max_duration {
                        let figures = serde_json::json!({
                            "volume_change_per_interval": dv, "kinetic_over_elastic": ke_ratio,
                            "platen_stress_error": error, "tolerance": tolerance,
                        });
                        let reason = if steady { "steady state".to_string() } else { "max_duration reached".into() };
                        self.set_drive(sim, 0.0, 0.0, &[], &[]);
                        sim.state.background_damping = 0.0;
                        if let Some(m) = self.saved_materials.take() {
                            sim.set_materials(m);
                        }
                        self.close_stage(sim, reason, figures);
                    }
                }
            }
            Stage::Bond { .. } => unreachable!("bond stages close when entered"),
            Stage::Load { until_strain, until_stress_drop, .. } => {
                if let Some(l) = &self.load {
                    let ramp = elapsed * l.rate.abs() / LOAD_RAMP_STRAIN;
                    if ramp <= 1.0 + sim.state.dt * l.rate.abs() / LOAD_RAMP_STRAIN {
                        let v = 0.5 * l.rate * l.h0 * ramp.min(1.0);
                        self.set_drive(sim, -v, v, &l.top, &l.bottom);
                    }
                }
                let m = self.measure(&sim.state);
                let signed = if self.load.as_ref().is_some_and(|l| l.rate < 0.0) { -m.axial_stress } else { m.axial_stress };
                if signed > self.peak.0 {
                    self.peak = (signed, m.axial_strain);
                }
                // A drop counts only well past the peak (twice its strain and a tenth of the target
                // strain), not in the start-up transient of the drive.
                let past_peak = m.axial_strain.abs() > (2.0 * self.peak.1.abs()).max(0.1 * until_strain);
                let dropped = until_stress_drop.is_some_and(|d| self.peak.0 > 0.0 && signed < d * self.peak.0 && past_peak);
                if m.axial_strain.abs() >= until_strain || dropped {
                    let figures =
                        serde_json::json!({ "peak_stress_Pa": self.peak.0, "strain_at_peak": self.peak.1, "final_strain": m.axial_strain });
                    let reason = if dropped {
                        format!("stress fell below {} of the peak", until_stress_drop.unwrap_or(0.0))
                    } else {
                        format!("axial strain {until_strain} reached")
                    };
                    self.last = m;
                    // Loading ends: the drives stop where they are; without a next stage the
                    // experiment is finished.
                    self.close_stage(sim, reason, figures);
                }
            }
        }
    }

    /// Measures one output row ([`ExperimentRow`], `experiment.csv`).
    pub fn record(&mut self, st: &SimState) -> ExperimentRow {
        self.members = self.with_specimen(st);
        let m = self.measure(st);
        self.last = m;
        let e = &st.energy;
        ExperimentRow {
            time: st.time,
            step: st.step,
            stage: self.stage().map(Stage::kind),
            measurement: m,
            bonds: st.bonds.bonds.len(),
            friction_energy: e.friction,
            damping_energy: e.damping,
            kinetic_energy: e.kinetic,
            elastic_energy: e.elastic,
        }
    }

    /// The step of the state to keep as the reference of later analyses, once: the start of
    /// loading, requested when the loading stage begins. The caller saves the state now, before
    /// the next step.
    pub fn take_reference_request(&mut self) -> Option<u64> {
        self.reference_request.take()
    }

    /// The last row's measurements.
    pub fn last(&self) -> Measurement {
        self.last
    }

    /// d50 of the specimen at the start, m.
    pub fn d50(&self) -> f64 {
        self.d50
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cube of `side`³ grains of radius `r` (m) on a simple cubic lattice of spacing
    /// `2 r + gap` (m) starting at `origin`.
    fn block(side: usize, r: f64, gap: f64, origin: Vector3<f64>, x: &mut Vec<Vector3<f64>>, radii: &mut Vec<f64>) {
        for k in 0..side {
            for j in 0..side {
                for i in 0..side {
                    x.push(origin + Vector3::new(i as f64, j as f64, k as f64) * (2.0 * r + gap));
                    radii.push(r);
                }
            }
        }
    }

    #[test]
    fn strength_angles_follow_from_the_peak_past_the_start_up_spike_and_the_dilatancy_rate() {
        // σ₁ = 3 σ₃ at the peak, 3 % strain, σ₃ = 0.1 MPa: sin φ = 2/4, φ = 30°, rows 0.15 %
        // apart, after a start-up spike of 0.9 MPa at 0.1 % strain that the largest row of all
        // would take for the peak. Dilation rate r = 0.5 through the ±1 % window: sin ψ =
        // 0.5/2.5, ψ = 11.54°.
        let mut rows: Vec<Measurement> = (0..40)
            .map(|k| {
                let e = 0.0015 * f64::from(k);
                let s = 3e5 - 1e7 * (e - 0.03).abs().powi(2);
                Measurement {
                    axial_strain: e,
                    axial_stress: s,
                    lateral_stress: 1e5,
                    volumetric_strain: 0.5 * e - 0.004,
                    ..Default::default()
                }
            })
            .collect();
        rows.insert(
            1,
            Measurement { axial_strain: 0.001, axial_stress: 9e5, lateral_stress: 1e5, volumetric_strain: -0.0035, ..Default::default() },
        );
        let a = StrengthAngles::of(&rows).unwrap();
        let (phi, psi) = (30.0, 0.2f64.asin().to_degrees());
        assert!((a.friction_deg - phi).abs() < 1e-9 && (a.dilatancy_deg - psi).abs() < 1e-9, "{a:?}");
        assert!((a.coulomb_deg - (45.0 + phi / 2.0)).abs() < 1e-9 && (a.roscoe_deg - (45.0 + psi / 2.0)).abs() < 1e-9);
        assert!(a.roscoe_deg < a.arthur_deg && a.arthur_deg < a.coulomb_deg);
        assert!((a.strain - 0.03).abs() < 1e-12, "{}", a.strain);
        // Unconfined (σ₃ = 0): no friction angle.
        let free: Vec<Measurement> = rows.iter().map(|m| Measurement { lateral_stress: 0.0, ..*m }).collect();
        assert_eq!(StrengthAngles::of(&free), None);
    }

    #[test]
    fn mobilised_angles_read_the_mean_stresses_and_the_dilatancy_about_the_strain_asked_for() {
        // Softening after a peak at 2 %: from 4 % on σ₁ falls linearly, 2.5e5 Pa at 6 % and
        // 2.0e5 at 8 %, and the dilation rate falls from r = 0.5 to r = 0.1 (piecewise linear
        // ε_v, kink at 5 %). Read at 8 % (rows 7–9 %, all at r = 0.1, mean σ₁ = σ₁(8 %) since it is
        // linear and the rows are symmetric about 8 %): sin φ = (2 − 1)/(2 + 1), sin ψ = 0.1/2.1.
        let rows: Vec<Measurement> = (0..=100)
            .map(|k| {
                let e = 0.001 * f64::from(k);
                let s1 = if e < 0.04 { 3e5 - 1e7 * (e - 0.02).abs().powi(2) * 25.0 } else { 3e5 - 2.5e6 * (e - 0.04) };
                let ev = if e < 0.05 { 0.5 * e } else { 0.025 + 0.1 * (e - 0.05) };
                Measurement { axial_strain: e, axial_stress: s1, lateral_stress: 1e5, volumetric_strain: ev, ..Default::default() }
            })
            .collect();
        let a = StrengthAngles::mobilised_at(&rows, 0.08).unwrap();
        let (phi, psi) = ((1.0f64 / 3.0).asin().to_degrees(), (0.1f64 / 2.1).asin().to_degrees());
        assert!((a.friction_deg - phi).abs() < 1e-9 && (a.dilatancy_deg - psi).abs() < 1e-9, "{a:?}");
        assert!((a.roscoe_deg - (45.0 + psi / 2.0)).abs() < 1e-9 && a.strain == 0.08, "{a:?}");
        // At the peak the dilation rate is the faster one: the two readings differ.
        let peak = StrengthAngles::of(&rows).unwrap();
        assert!((peak.dilatancy_deg - 0.2f64.asin().to_degrees()).abs() < 1e-9 && peak.roscoe_deg > a.roscoe_deg + 3.0, "{peak:?}");
        // At the last row only the rows before it count (the window is cut by the end).
        let end = StrengthAngles::mobilised_at(&rows, 0.1).unwrap();
        assert!((end.dilatancy_deg - psi).abs() < 1e-9, "{end:?}");
        assert_eq!(StrengthAngles::mobilised_at(&rows[..2], 0.001), None, "two rows give no slope");
    }

    #[test]
    fn flung_grains_leave_the_specimen_rattlers_and_separated_halves_stay() {
        let r = 0.5e-3;
        let (mut x, mut radii) = (vec![], vec![]);
        // A body of 8³ = 512 grains with surface gaps of 0.1 d50 (within the 0.25 d50 rule:
        // the rattler case), and a smaller one of 6³ = 216 (29 % of the grains, not the
        // largest) a whole d50 beyond it: the separated piece of a tension test.
        block(8, r, 0.1e-3, Vector3::zeros(), &mut x, &mut radii);
        block(6, r, 0.1e-3, Vector3::new(0.0, 0.0, 8.0 * 1.1e-3 + 1e-3), &mut x, &mut radii);
        // A grain flung 10 d away, a bonded piece of 3 touching grains 20 d away (3 of 733
        // grains, far below 10 %), a grain 0.3 d50 off the body's face (just beyond the gap).
        let flung = x.len();
        x.push(Vector3::new(-10e-3, 0.0, 0.0));
        let piece = x.len();
        for k in 0..3 {
            x.push(Vector3::new(20e-3 + k as f64 * 1e-3, 0.0, 0.0));
        }
        let off = x.len();
        x.push(Vector3::new(-1e-3 - 0.3e-3, 0.0, 0.0));
        // A membrane node touching the body: no grain, never with the specimen.
        let node = x.len();
        x.push(Vector3::new(0.0, -1e-3, 0.0));
        radii.resize(x.len(), r);
        let mut grains = vec![true; x.len()];
        grains[node] = false;
        let with = stayed_with_specimen(&x, &radii, &grains);
        assert!(with[..728].iter().all(|&w| w), "both bodies, every grain of them, stay");
        assert!(!with[flung] && !with[piece..piece + 3].iter().any(|&w| w), "the flung grain and piece leave");
        assert!(!with[off], "0.3 d50 off the face is beyond the 0.25 d50 gap");
        assert!(!with[node]);
        // The same grains with the grain off the face moved to 0.2 d50: now a neighbour.
        x[off].x = -1e-3 - 0.2e-3;
        assert!(stayed_with_specimen(&x, &radii, &grains)[off]);
        // A gas of separated grains has no body: all of it is kept (all clusters are largest).
        let gas: Vec<Vector3<f64>> = (0..20).map(|i| Vector3::new(i as f64 * 5e-3, 0.0, 0.0)).collect();
        assert!(stayed_with_specimen(&gas, &[r; 20], &[true; 20]).iter().all(|&w| w));
        // Bad input is no grain, not a panic.
        let mut bad = gas.clone();
        bad[3] = Vector3::new(f64::NAN, 0.0, 0.0);
        let w = stayed_with_specimen(&bad, &[r; 20], &[true; 19]);
        assert!(!w[3] && !w[19] && w[0]);
        assert!(stayed_with_specimen(&[], &[], &[]).is_empty());
    }
}
