//! rerun recordings: one logging schema for everything a run produces, the ECS plugin that
//! logs it, and the reader that decodes a recording back (tests, `shearlab inspect`).
//!
//! An adapter over the core: the core never imports rerun. Entity paths are the constants
//! below; the README lists them with archetype, cadence and unit. Two timelines: `step`
//! (sequence) and `sim_time` (seconds). Static data (scene text, parameters, the legend of the
//! colour scale) is logged once.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use bevy::prelude::*;
use rerun::external::arrow::array::Float64Array;
use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg};
use rerun::{AsComponents, RecordingStream};
use serde::Serialize;

use crate::app::runner::{DemClock, DemExperiment, DemSimulation, DemStatus, DemSystems, RecordingCursor, write_outputs};
use crate::io::checkpoint::RecordingCheckpoint;
use nalgebra::Vector3;

use crate::analysis::band::BandReport;
use crate::analysis::homogenisation::field::{OVERLAY_NORMS, RevRow, RevTensors, quantity};
use crate::dem::{SimState, Simulation, WallShape};
use crate::io::chart::{ColourRange, colour_map};
use crate::io::scene::Scene;
use crate::lab::experiment::Measurement;

/// Scene file text, markdown (static).
pub const SCENE_FILE: &str = "scene/file";
/// Scene parameters: seed, version, time step, critical step, counts (static, markdown).
pub const SCENE_PARAMETERS: &str = "scene/parameters";
/// Grains: positions (m), radii (m), colours by the chosen field, and the raw per-grain
/// fields as extra values (see [`GRAIN_FIELDS`]).
pub const GRAINS: &str = "world/grains";
/// Walls and platens, one child entity per wall (`world/walls/<name>`), as boxes.
pub const WALLS: &str = "world/walls";
/// Contact force network: one segment between centres per touching pair, radius ∝ f_n.
pub const CONTACT_NETWORK: &str = "world/contacts";
/// Energies, J: `plots/energy/{kinetic, elastic, friction, damping, dissipated, fracture, residual}`
/// (dissipated = friction + damping; fracture: the elastic energy of broken bonds).
pub const ENERGY: &str = "plots/energy";
/// Touching contacts: `plots/contacts/{pairs, walls}`.
pub const CONTACTS: &str = "plots/contacts";
/// Force of the grains on each wall, N: `plots/walls/<name>/{fx, fy, fz}`.
pub const WALL_FORCES: &str = "plots/walls";
/// Intact bonds: one segment between the bonded grains' centres each (Timoshenko beams).
pub const BONDS: &str = "world/bonds";
/// Bonds broken since the last frame, at their break point, labelled with the mode.
pub const BREAKS: &str = "world/breaks";
/// Membrane springs: one segment each, all membranes together.
pub const MEMBRANE: &str = "world/membrane";
/// Bond counts: `plots/bonds/{intact, broken}`.
pub const BOND_COUNTS: &str = "plots/bonds";
/// The experiment's measurements of the row (SI, compression positive):
/// `plots/experiment/{axial_strain, axial_stress, lateral_stress, volumetric_strain,
/// inertial_number, coordination, broken_percent}` (Pa for stresses, 1 otherwise).
pub const EXPERIMENT: &str = "plots/experiment";
/// The shear band (logged by the lab each time its live band is refreshed while recording):
/// the mid-plane and the two half-maximum planes as lines along the dip across the grains'
/// bounding box, in front of its y = min face ([`band_lines`]).
pub const BAND: &str = "world/band";
/// The band's figures: `plots/band/{inclination_deg, fwhm_d50, localisation}` (°, d50, 1).
pub const BAND_PLOTS: &str = "plots/band";
/// Rotation axes of the band's grains per angle ψ from the dip, all magnitudes together
/// (BarChart; the lab's polar histogram summed over |ϕ|).
pub const POLARISATION: &str = "plots/polarisation";
/// The REV-norm field (logged by the lab at each refresh while recording and colouring by a
/// REV norm): Points3D at the REV centres coloured by the shown norm, with every overlay norm of
/// HOMOGENISATION.md §6 as an extra value (their units in [`crate::analysis::homogenisation::field::QUANTITIES`]).
pub const REV_FIELD: &str = "world/rev_field";
/// Pinned REVs' norms: `plots/rev/<grain>/<norm>` for every overlay norm (SI).
pub const PINNED_REVS: &str = "plots/rev";
/// The name of the step timeline (sequence).
pub const STEP: &str = "step";
/// The name of the simulated-time timeline (seconds).
pub const SIM_TIME: &str = "sim_time";

/// Per-grain fields logged as extra values on [`GRAINS`] (so the viewer shows numbers), and
/// the choices for the colour: (name, unit).
pub const GRAIN_FIELDS: [(&str, &str); 5] =
    [("speed", "m/s"), ("spin", "rad/s"), ("rotation", "rad"), ("dissipated", "J"), ("coordination", "contacts")];

/// Which per-grain field sets the colour (the charts' viridis, [`colour_map`], over the same
/// robust range as the PNG maps, [`ColourRange::ROBUST`], of the frame's values).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
pub enum ColorBy {
    /// |v|, m/s.
    #[default]
    Speed,
    /// |ω|, rad/s.
    Spin,
    /// |ϕ̄|, the accumulated rotation, rad.
    Rotation,
    /// Frictionally dissipated energy, J (the band marker of Fig 5.7).
    Dissipated,
    /// Number of touching contacts (grains and walls).
    Coordination,
}

impl ColorBy {
    fn index(self) -> usize {
        self as usize
    }
}

/// Where a recording goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Sink {
    /// An .rrd file.
    File(PathBuf),
    /// A viewer started on this machine (`rerun` on PATH).
    Spawn,
    /// A running viewer, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
}

/// How a run is recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingOptions {
    pub sink: Sink,
    /// Log every k-th output row (1 = every row). Bounds the size of long runs.
    pub every: u64,
    /// Log the contact network on every k-th logged frame.
    pub contact_every: u64,
    pub color_by: ColorBy,
}

impl Default for RecordingOptions {
    fn default() -> Self {
        Self { sink: Sink::File("out/run.rrd".into()), every: 1, contact_every: 5, color_by: ColorBy::Speed }
    }
}

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("recording: {0}")]
    Stream(String),
    #[error("{path}: not a rerun recording: {reason}")]
    NotARecording { path: String, reason: String },
    #[error("{path}: damaged recording: {reason}")]
    Damaged { path: String, reason: String },
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

/// The live recording of a run: a resource of the ECS app.
#[derive(Resource)]
pub struct DemRecording {
    rec: RecordingStream,
    options: RecordingOptions,
    /// The recording id (a resumed run's continuation file carries the same).
    recording_id: String,
    /// The first file of a file recording (what a checkpoint names).
    first_file: Option<PathBuf>,
    frames: u64,
    rows_seen: u64,
    last_step: Option<u64>,
    /// Broken bonds already logged as breaks.
    breaks_logged: usize,
    /// Wall-clock seconds spent logging (the overhead the README reports).
    pub seconds: f64,
}

/// Logs every output frame of the run to rerun (see the module documentation). Add it after
/// [`crate::app::runner::DemPlugin`] with a [`DemRecording`] resource; it logs after
/// `write_outputs` in [`DemSystems::Output`], so a recorded frame is also a row of the CSVs.
pub struct RecordingPlugin;

impl Plugin for RecordingPlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(FixedUpdate, record_frame.in_set(DemSystems::Output).after(write_outputs));
    }
}

/// The default layout, the lab's: the 3-D view (grains, walls, bonds, membrane, band, REV
/// field) beside the experiment's and the band's plots, the polarisation bar chart, and the
/// energy, wall-force, bond and contact plots.
fn blueprint() -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{BarChartView, Blueprint, Horizontal, Spatial3DView, TimeSeriesView, Vertical};
    Blueprint::new(
        Horizontal::new([
            Spatial3DView::new("grains").with_origin("/world").into(),
            Vertical::new([
                TimeSeriesView::new("experiment (SI)").with_origin(format!("/{EXPERIMENT}")).into(),
                TimeSeriesView::new("band").with_origin(format!("/{BAND_PLOTS}")).into(),
                BarChartView::new("polarisation").with_origin(format!("/{POLARISATION}")).into(),
                TimeSeriesView::new("pinned REVs").with_origin(format!("/{PINNED_REVS}")).into(),
            ])
            .into(),
            Vertical::new([
                TimeSeriesView::new("energy (J)").with_origin(format!("/{ENERGY}")).into(),
                TimeSeriesView::new("wall forces (N)").with_origin(format!("/{WALL_FORCES}")).into(),
                TimeSeriesView::new("bonds").with_origin(format!("/{BOND_COUNTS}")).into(),
                TimeSeriesView::new("contacts").with_origin(format!("/{CONTACTS}")).into(),
            ])
            .into(),
        ])
        .with_column_shares([3.0, 2.0, 2.0]),
    )
}

impl DemRecording {
    /// Opens the sink, sends the blueprint and logs the static scene data.
    pub fn start(scene: &Scene, sim: &Simulation, options: RecordingOptions) -> Result<Self, RecordingError> {
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        let id = format!("shearlab-{}-{nanos:x}", crate::io::scene::text_hash(&scene.text));
        let first_file = match &options.sink {
            Sink::File(p) => Some(p.clone()),
            _ => None,
        };
        Self::open(scene, sim, options, id, first_file)
    }

    /// Goes on with the file recording of a checkpoint ([`RecordingCheckpoint`]) for a run
    /// resumed at `step`: into [`RecordingCheckpoint::continuation`], under the same recording
    /// id (the viewer opens both files as one recording), with the same options and cursor.
    pub fn resume(scene: &Scene, sim: &Simulation, cp: &RecordingCheckpoint, step: u64) -> Result<Self, RecordingError> {
        let color_by = <ColorBy as clap::ValueEnum>::from_str(&cp.color_by, true)
            .map_err(|e| RecordingError::Stream(format!("checkpoint: recording.color_by: {e}")))?;
        let options =
            RecordingOptions { sink: Sink::File(cp.continuation(step)), every: cp.every, contact_every: cp.contact_every, color_by };
        let mut r = Self::open(scene, sim, options, cp.recording_id.clone(), Some(cp.file.clone()))?;
        (r.frames, r.rows_seen, r.last_step, r.breaks_logged) = (cp.frames, cp.rows_seen, cp.last_step, cp.breaks_logged);
        Ok(r)
    }

    /// The cursor a checkpoint keeps (file recordings only: a viewer's stream is not resumed).
    pub fn checkpoint(&self) -> Option<RecordingCheckpoint> {
        Some(RecordingCheckpoint {
            file: self.first_file.clone()?,
            recording_id: self.recording_id.clone(),
            every: self.options.every,
            contact_every: self.options.contact_every,
            color_by: format!("{:?}", self.options.color_by).to_lowercase(),
            frames: self.frames,
            rows_seen: self.rows_seen,
            last_step: self.last_step,
            breaks_logged: self.breaks_logged,
        })
    }

    fn open(
        scene: &Scene,
        sim: &Simulation,
        options: RecordingOptions,
        id: String,
        first_file: Option<PathBuf>,
    ) -> Result<Self, RecordingError> {
        let err = |e: &dyn std::fmt::Display| RecordingError::Stream(e.to_string());
        let builder = rerun::RecordingStreamBuilder::new("shearlab")
            .recording_id(id.clone())
            .recording_name(if scene.file.name.is_empty() { scene.path.display().to_string() } else { scene.file.name.clone() })
            .enabled(true)
            .with_blueprint(blueprint());
        let rec = match &options.sink {
            Sink::File(p) => {
                if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).map_err(|e| RecordingError::Io { path: dir.display().to_string(), source: e })?;
                }
                builder.save(p).map_err(|e| err(&e))?
            }
            Sink::Spawn => builder.spawn().map_err(|e| err(&e))?,
            Sink::Connect(url) => builder.connect_grpc_opts(url.clone()).map_err(|e| err(&e))?,
        };
        rec.log_static(SCENE_FILE, &rerun::TextDocument::from_markdown(format!("```ron\n{}\n```", scene.text))).map_err(|e| err(&e))?;
        let st = &sim.state;
        let critical = sim.critical_time_step().smallest();
        let params = format!(
            "| parameter | value |\n|---|---|\n| scene | `{}` |\n| scene hash | `{}` |\n| shearlab | {} |\n| seed | {} |\n| particles | {} |\n| walls | {} |\n| Δt | {:e} s |\n| critical Δt | {} |\n| duration | {:e} s |\n| output interval | {:e} s |\n| colour | {:?} |\n",
            scene.path.display(),
            crate::io::scene::text_hash(&scene.text),
            env!("CARGO_PKG_VERSION"),
            scene.file.seed,
            st.particles.len(),
            st.walls.len(),
            st.dt,
            critical.map_or("-".to_string(), |c| format!("{:e} s ({})", c.dt, c.mode)),
            scene.duration(),
            scene.output_interval(),
            options.color_by,
        );
        rec.log_static(SCENE_PARAMETERS, &rerun::TextDocument::from_markdown(params)).map_err(|e| err(&e))?;
        for (name, path) in [
            ("kinetic", "kinetic"),
            ("elastic", "elastic"),
            ("friction", "friction"),
            ("damping", "damping"),
            ("dissipated", "dissipated"),
            ("fracture", "fracture"),
            ("balance residual", "residual"),
        ] {
            rec.log_static(format!("{ENERGY}/{path}"), &rerun::SeriesLines::new().with_names([name])).map_err(|e| err(&e))?;
        }
        Ok(Self { rec, options, recording_id: id, first_file, frames: 0, rows_seen: 0, last_step: None, breaks_logged: 0, seconds: 0.0 })
    }

    /// Logs one frame of the state, with the experiment's measurements of the row if the run
    /// is an experiment.
    pub fn log_frame(&mut self, sim: &Simulation, measurement: Option<&Measurement>) -> Result<(), RecordingError> {
        let err = |e: &dyn std::fmt::Display| RecordingError::Stream(e.to_string());
        let st = &sim.state;
        let rec = &self.rec;
        rec.set_time_sequence(STEP, st.step as i64);
        rec.set_duration_secs(SIM_TIME, st.time.max(0.0));
        let p = &st.particles;
        let n = p.len();
        let coordination = st.touching_per_particle();
        let fields: [Vec<f64>; 5] = [
            p.velocity.iter().map(|v| v.norm()).collect(),
            p.angular_velocity.iter().map(|w| w.norm()).collect(),
            p.rotation.iter().map(|r| r.norm()).collect(),
            p.dissipated.clone(),
            coordination,
        ];
        let shown = &fields[self.options.color_by.index()];
        let ((lo, hi), _) = ColourRange::ROBUST.of(shown).unwrap_or(((0.0, 0.0), false));
        let colors: Vec<[u8; 3]> = shown.iter().map(|&v| colour_map(if hi > lo { (v - lo) / (hi - lo) } else { 0.5 })).collect();
        let points = rerun::Points3D::new(p.position.iter().map(|x| [x.x as f32, x.y as f32, x.z as f32]))
            .with_radii(p.radius.iter().map(|&r| r as f32))
            .with_colors(colors);
        let mut extras = rerun::AnyValues::default()
            .with_component_from_data("id", Arc::new(Float64Array::from((0..n).map(|i| i as f64).collect::<Vec<_>>())));
        for ((name, _), values) in GRAIN_FIELDS.iter().zip(fields) {
            extras = extras.with_component_from_data(*name, Arc::new(Float64Array::from(values)));
        }
        rec.log(GRAINS, &[&points as &dyn AsComponents, &extras]).map_err(|e| err(&e))?;
        self.log_walls(sim).map_err(|e| err(&e))?;
        if self.frames.is_multiple_of(self.options.contact_every.max(1)) {
            self.log_contact_network(sim).map_err(|e| err(&e))?;
        }
        let e = &st.energy;
        for (path, v) in [
            ("kinetic", e.kinetic),
            ("elastic", e.elastic),
            ("friction", e.friction),
            ("damping", e.damping),
            ("dissipated", e.dissipated()),
            ("fracture", e.fracture),
            ("residual", e.balance_residual()),
        ] {
            rec.log(format!("{ENERGY}/{path}"), &rerun::Scalars::single(v)).map_err(|e| err(&e))?;
        }
        if let Some(m) = measurement {
            for (path, v) in [
                ("axial_strain", m.axial_strain),
                ("axial_stress", m.axial_stress),
                ("lateral_stress", m.lateral_stress),
                ("volumetric_strain", m.volumetric_strain),
                ("inertial_number", m.inertial_number),
                ("coordination", m.coordination),
                ("broken_percent", m.broken_percent),
            ] {
                rec.log(format!("{EXPERIMENT}/{path}"), &rerun::Scalars::single(v)).map_err(|e| err(&e))?;
            }
        }
        let (pairs, walls) = st.contact_count();
        rec.log(format!("{CONTACTS}/pairs"), &rerun::Scalars::single(pairs as f64)).map_err(|e| err(&e))?;
        rec.log(format!("{CONTACTS}/walls"), &rerun::Scalars::single(walls as f64)).map_err(|e| err(&e))?;
        for w in &st.walls {
            for (axis, v) in ["fx", "fy", "fz"].iter().zip(w.force.iter()) {
                rec.log(format!("{WALL_FORCES}/{}/{axis}", w.name), &rerun::Scalars::single(*v)).map_err(|e| err(&e))?;
            }
        }
        self.log_bonds_and_membranes(sim).map_err(|e| err(&e))?;
        self.frames += 1;
        Ok(())
    }

    fn log_walls(&self, sim: &Simulation) -> rerun::RecordingStreamResult<()> {
        let st = &sim.state;
        // Half-spaces are drawn as slabs as large as the grains' bounding box, one mean
        // radius thick, on the solid side.
        let (lo, hi) = st
            .particles
            .position
            .iter()
            .fold((nalgebra::Vector3::repeat(f64::INFINITY), nalgebra::Vector3::repeat(f64::NEG_INFINITY)), |(a, b), x| {
                (a.inf(x), b.sup(x))
            });
        let size = (hi - lo).norm().max(1e-9);
        let thickness = st.particles.radius.iter().sum::<f64>() / st.particles.len().max(1) as f64;
        for w in &st.walls {
            let (center, half, rotation) = match w.shape {
                WallShape::Cuboid { half_extents } => (w.position, half_extents, rerun::Quaternion::IDENTITY),
                WallShape::CylinderInside { radius } => {
                    // The mantle over the grains' height, on the axis through the wall position.
                    let length = (hi.z - lo.z).max(0.0) + 2.0 * thickness;
                    let centre = [w.position.x as f32, w.position.y as f32, (0.5 * (lo.z + hi.z)) as f32];
                    self.rec.log(
                        format!("{WALLS}/{}", w.name),
                        &rerun::Cylinders3D::from_lengths_and_radii([length as f32], [radius as f32])
                            .with_centers([centre])
                            .with_colors([[150u8, 150, 160, 60]])
                            .with_labels([w.name.as_str()]),
                    )?;
                    continue;
                }
                WallShape::HalfSpace { normal } => {
                    let n = normal.normalize();
                    let rot = nalgebra::UnitQuaternion::rotation_between(&nalgebra::Vector3::z(), &n)
                        .unwrap_or_else(|| nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::x_axis(), std::f64::consts::PI));
                    let q = rot.into_inner();
                    // Centred on the grains' bounding box, projected onto the plane.
                    let mid = 0.5 * (lo + hi);
                    let on_plane = mid - n * (mid - w.position).dot(&n);
                    (
                        on_plane - n * (0.5 * thickness),
                        nalgebra::Vector3::new(0.6 * size, 0.6 * size, 0.5 * thickness),
                        rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
                    )
                }
            };
            self.rec.log(
                format!("{WALLS}/{}", w.name),
                &rerun::Boxes3D::from_centers_and_half_sizes(
                    [[center.x as f32, center.y as f32, center.z as f32]],
                    [[half.x as f32, half.y as f32, half.z as f32]],
                )
                .with_quaternions([rotation])
                .with_colors([[150u8, 150, 160, 60]])
                .with_labels([w.name.as_str()]),
            )?;
        }
        Ok(())
    }

    /// Intact bonds, the breaks since the last frame, the bond counts and the membranes.
    fn log_bonds_and_membranes(&mut self, sim: &Simulation) -> rerun::RecordingStreamResult<()> {
        let st = &sim.state;
        let p = &st.particles;
        let f32x3 = |v: &nalgebra::Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        let bonded = !st.bonds.bonds.is_empty() || !st.bonds.broken.is_empty();
        if bonded {
            let strips: Vec<Vec<[f32; 3]>> =
                st.bonds.bonds.iter().map(|b| vec![f32x3(&p.position[b.i as usize]), f32x3(&p.position[b.j as usize])]).collect();
            // An empty list clears the entity once the last bond has broken.
            self.rec.log(BONDS, &rerun::LineStrips3D::new(strips).with_colors([[240u8, 150, 50]]))?;
            let new = &st.bonds.broken[self.breaks_logged.min(st.bonds.broken.len())..];
            let breaks = rerun::Points3D::new(new.iter().map(|b| f32x3(&b.position)))
                .with_colors([[230u8, 30, 30]])
                .with_labels(new.iter().map(|b| format!("{:?}", b.mode)));
            self.rec.log(BREAKS, &breaks)?;
            self.breaks_logged = st.bonds.broken.len();
            self.rec.log(format!("{BOND_COUNTS}/intact"), &rerun::Scalars::single(st.bonds.bonds.len() as f64))?;
            self.rec.log(format!("{BOND_COUNTS}/broken"), &rerun::Scalars::single(st.bonds.broken.len() as f64))?;
        }
        if !st.membranes.is_empty() {
            let strips: Vec<Vec<[f32; 3]>> = st
                .membranes
                .iter()
                .flat_map(|m| m.springs.iter().map(|s| vec![f32x3(&p.position[s.a as usize]), f32x3(&p.position[s.b as usize])]))
                .collect();
            self.rec.log(MEMBRANE, &rerun::LineStrips3D::new(strips).with_colors([[200u8, 200, 200]]))?;
        }
        Ok(())
    }

    fn log_contact_network(&self, sim: &Simulation) -> rerun::RecordingStreamResult<()> {
        let st = &sim.state;
        let p = &st.particles;
        let touching: Vec<_> = st.pairs.iter().filter(|c| c.state.touching).collect();
        let f_max = touching.iter().map(|c| c.state.normal_force).fold(0.0, f64::max);
        let r_mean = p.radius.iter().sum::<f64>() / p.len().max(1) as f64;
        let f32x3 = |v: &nalgebra::Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        let strips: Vec<Vec<[f32; 3]>> =
            touching.iter().map(|c| vec![f32x3(&p.position[c.i as usize]), f32x3(&p.position[c.j as usize])]).collect();
        let scale = |c: &&crate::dem::contact::PairContact| if f_max > 0.0 { c.state.normal_force / f_max } else { 0.0 };
        let radii: Vec<f32> = touching.iter().map(|c| (0.4 * r_mean * scale(c)) as f32).collect();
        let colors: Vec<[u8; 3]> = touching.iter().map(|c| colour_map(scale(c))).collect();
        let forces = Arc::new(Float64Array::from(touching.iter().map(|c| c.state.normal_force).collect::<Vec<_>>()));
        let network = rerun::LineStrips3D::new(strips).with_radii(radii).with_colors(colors);
        let extras = rerun::AnyValues::default().with_component_from_data("normal_force", forces);
        self.rec.log(CONTACT_NETWORK, &[&network as &dyn AsComponents, &extras])
    }

    /// Flushes and writes the file footer: the recording is complete.
    pub fn finish(&mut self) -> Result<(), RecordingError> {
        self.rec.flush_blocking().map_err(|e| RecordingError::Stream(e.to_string()))?;
        self.rec.finalize_deferred_sinks();
        Ok(())
    }
}

/// Records the saved states of a run folder (`dir/states/`, e.g. a LAMMPS run read in by
/// `shearlab import lammps`) as frames of one recording, in step order, under `scene` (the
/// blueprint and the static data). Each state is logged as saved: a state past step 0 keeps
/// its own forces, and a step-0 state's are evaluated by [`Simulation::new`]. Returns the
/// number of frames.
pub fn record_saved_states(scene: &Scene, dir: &Path, options: RecordingOptions) -> Result<usize, String> {
    let steps = crate::io::study_files::saved_steps(dir).map_err(|e| e.to_string())?;
    let mut recording: Option<DemRecording> = None;
    for step in &steps {
        let path = crate::io::run_files::state_file(dir, *step);
        let state = crate::io::run_files::read_state(&path)?;
        let sim = Simulation::new(state, 1).map_err(|e| format!("{}: {e}", path.display()))?;
        if recording.is_none() {
            recording = Some(DemRecording::start(scene, &sim, options.clone()).map_err(|e| e.to_string())?);
        }
        // Every saved state is a frame (the options' `every` thins a live run's output rows).
        recording.as_mut().expect("started").log_frame(&sim, None).map_err(|e| e.to_string())?;
    }
    recording.expect("at least one state").finish().map_err(|e| e.to_string())?;
    Ok(steps.len())
}

/// The band's mid-plane and its lower and upper half-maximum planes (in that order) as
/// segments along the dip, clipped to the grains' bounding box and put in front of its
/// y = min face (so a view along the depth axis sees them over the grains), m.
pub fn band_lines(band: &BandReport, st: &SimState) -> Vec<[Vector3<f64>; 2]> {
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for x in st.particles.position.iter().filter(|x| x.iter().all(|v| v.is_finite())) {
        lo = lo.inf(x);
        hi = hi.sup(x);
    }
    if !lo.x.is_finite() {
        return vec![];
    }
    let n = band.normal.normalize();
    let dip = band.dip.normalize();
    let reach = (hi - lo).norm();
    let (lower, upper) = band.width.as_ref().map_or((0.0, 0.0), |w| (w.lower_m, w.upper_m));
    let front = Vector3::new(lo.x, lo.y - reach, lo.z);
    let mut lines = vec![];
    for off in [0.0, lower, upper] {
        let mut c = band.centre_m + n * off;
        c.y = lo.y - 0.05 * reach;
        if let Some((t0, t1)) = clip_to_box(&c, &dip, -reach, reach, &front, &hi) {
            lines.push([c + dip * t0, c + dip * t1]);
        }
    }
    lines
}

/// The part [t0, t1] of the segment c + t·d, t in [t0, t1], inside the box [lo, hi]
/// (Liang–Barsky); `None` when it misses the box. A direction component of 0 keeps the
/// segment when c lies within that slab.
pub fn clip_to_box(
    c: &Vector3<f64>,
    d: &Vector3<f64>,
    mut t0: f64,
    mut t1: f64,
    lo: &Vector3<f64>,
    hi: &Vector3<f64>,
) -> Option<(f64, f64)> {
    for k in 0..3 {
        if d[k].abs() < 1e-15 {
            if c[k] < lo[k] - 1e-12 || c[k] > hi[k] + 1e-12 {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[k] - c[k]) / d[k], (hi[k] - c[k]) / d[k]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t0 <= t1).then_some((t0, t1))
}

impl DemRecording {
    /// Logs `band`, detected on the state of step `step`, at that step ([`BAND`],
    /// [`BAND_PLOTS`], [`POLARISATION`]); the lines span the grains of `st` (the current state:
    /// a live band arrives a few hundred steps after the state it was found on).
    pub fn log_band(&mut self, step: u64, st: &SimState, band: &BandReport) -> Result<(), RecordingError> {
        let err = |e: &dyn std::fmt::Display| RecordingError::Stream(e.to_string());
        let rec = &self.rec;
        rec.set_time_sequence(STEP, step as i64);
        let f32x3 = |v: &Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        let strips: Vec<Vec<[f32; 3]>> = band_lines(band, st).iter().map(|[a, b]| vec![f32x3(a), f32x3(b)]).collect();
        rec.log(BAND, &rerun::LineStrips3D::new(strips).with_colors([[255u8, 150, 25]])).map_err(|e| err(&e))?;
        for (path, v) in [
            ("inclination_deg", band.inclination_deg),
            ("fwhm_d50", band.width.as_ref().map_or(f64::NAN, |w| w.fwhm_d50)),
            ("localisation", band.localisation.ratio),
        ] {
            rec.log(format!("{BAND_PLOTS}/{path}"), &rerun::Scalars::single(v)).map_err(|e| err(&e))?;
        }
        if let Some(p) = &band.polarisation {
            let nm = p.magnitude_edges_rad.len() - 1;
            let per_angle: Vec<f64> = p.counts.chunks(nm).map(|c| c.iter().map(|&k| f64::from(k)).sum()).collect();
            rec.log(POLARISATION, &rerun::BarChart::new(per_angle.as_slice())).map_err(|e| err(&e))?;
        }
        Ok(())
    }
}

impl DemRecording {
    /// Logs the REV field `rows` of the state of step `step` ([`REV_FIELD`]), coloured by
    /// the norm `shown` over the robust range; REVs without averages are left out.
    pub fn log_rev_field(&mut self, step: u64, rows: &[RevRow], shown: &str) -> Result<(), RecordingError> {
        let err = |e: &dyn std::fmt::Display| RecordingError::Stream(e.to_string());
        let q = quantity(shown).map_err(RecordingError::Stream)?;
        let ok: Vec<&RevRow> = rows.iter().filter(|r| r.is_ok()).collect();
        let values: Vec<f64> = ok.iter().map(|r| (q.get)(r)).collect();
        let ((lo, hi), _) = ColourRange::ROBUST.of(&values).unwrap_or(((0.0, 0.0), false));
        let colors: Vec<[u8; 3]> = values.iter().map(|&v| colour_map(if hi > lo { (v - lo) / (hi - lo) } else { 0.5 })).collect();
        let points = rerun::Points3D::new(ok.iter().map(|r| r.position.map(|x| x as f32))).with_colors(colors);
        let mut extras = rerun::AnyValues::default()
            .with_component_from_data("id", Arc::new(Float64Array::from(ok.iter().map(|r| r.id as f64).collect::<Vec<_>>())));
        for name in OVERLAY_NORMS {
            let q = quantity(name).map_err(RecordingError::Stream)?;
            extras =
                extras.with_component_from_data(*name, Arc::new(Float64Array::from(ok.iter().map(|r| (q.get)(r)).collect::<Vec<_>>())));
        }
        self.rec.set_time_sequence(STEP, step as i64);
        self.rec.log(REV_FIELD, &[&points as &dyn AsComponents, &extras]).map_err(|e| err(&e))
    }

    /// Logs a pinned REV at step `step` ([`PINNED_REVS`]): its overlay norms as scalars
    /// (`<grain>/<norm>`), and, when the REV could be built, its tensors as 3 × 3 rerun
    /// tensors (`<grain>/tensors/<name>`, rows i, columns j, SI units of
    /// [`RevTensors::named`]), the REV's rotation as a 3-vector (rad) and the work split
    /// W_sf, W_mp, W_ms as scalars (`<grain>/work/<part>`, J/m³).
    pub fn log_pinned_rev(&mut self, step: u64, row: &RevRow, tensors: Option<&RevTensors>) -> Result<(), RecordingError> {
        let err = |e: &dyn std::fmt::Display| RecordingError::Stream(e.to_string());
        self.rec.set_time_sequence(STEP, step as i64);
        let at = format!("{PINNED_REVS}/{}", row.id);
        for name in OVERLAY_NORMS {
            let q = quantity(name).map_err(RecordingError::Stream)?;
            self.rec.log(format!("{at}/{name}"), &rerun::Scalars::single((q.get)(row))).map_err(|e| err(&e))?;
        }
        let Some(t) = tensors else { return Ok(()) };
        let tensor = |shape: Vec<u64>, values: Vec<f64>, names: &[&str]| {
            let data = rerun::datatypes::TensorData::new(shape, rerun::datatypes::TensorBuffer::F64(values.into()));
            rerun::Tensor::new(data).with_dim_names(names.iter().copied())
        };
        for (name, _unit, m) in t.named() {
            // Row-major: element (i, j) at 3 i + j.
            let values = (0..3).flat_map(|i| (0..3).map(move |j| m[(i, j)])).collect();
            self.rec.log(format!("{at}/tensors/{name}"), &tensor(vec![3, 3], values, &["i", "j"])).map_err(|e| err(&e))?;
        }
        self.rec
            .log(format!("{at}/tensors/rotation"), &tensor(vec![3], t.rotation.iter().copied().collect(), &["i"]))
            .map_err(|e| err(&e))?;
        for (part, w) in [("w_sf", t.work.w_sf), ("w_mp", t.work.w_mp), ("w_ms", t.work.w_ms)] {
            self.rec.log(format!("{at}/work/{part}"), &rerun::Scalars::single(w)).map_err(|e| err(&e))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod arrow_payload_tests {
    use super::check_arrow_ipc;
    use rerun::external::arrow::array::{ArrayRef, Int64Array};
    use rerun::external::arrow::ipc::writer::StreamWriter;
    use rerun::external::arrow::record_batch::RecordBatch;

    #[test]
    fn an_arrow_body_longer_than_its_payload_is_found_before_anything_allocates_it() {
        let column: ArrayRef = std::sync::Arc::new(Int64Array::from((0..1000).collect::<Vec<i64>>()));
        let batch = RecordBatch::try_from_iter([("x", column)]).unwrap();
        let mut buf = vec![];
        let mut w = StreamWriter::try_new(&mut buf, &batch.schema()).unwrap();
        w.write(&batch).unwrap();
        w.finish().unwrap();
        drop(w);
        assert_eq!(check_arrow_ipc(&buf), Ok(()));
        // The batch's body (8 000 bytes of values, padded) is named once in its metadata as an
        // i64; claim 2^60 bytes instead, as a flipped byte can. Arrow's reader would allocate it.
        let body = 8000i64.to_le_bytes();
        let at = buf.windows(8).position(|w| w == body).expect("the body length in the metadata");
        buf[at..at + 8].copy_from_slice(&(1i64 << 60).to_le_bytes());
        let e = check_arrow_ipc(&buf).unwrap_err();
        assert!(e.contains("a body of 1152921504606846976 bytes"), "{e}");
        // Cut inside the metadata.
        assert!(check_arrow_ipc(&buf[..20]).is_err());
    }
}

#[cfg(test)]
mod band_line_tests {
    use super::*;

    #[test]
    fn a_band_line_is_clipped_to_the_box_it_crosses() {
        let (lo, hi) = (Vector3::new(0.0, 0.0, 0.0), Vector3::new(2.0, 1.0, 4.0));
        // A 45° line through the box centre in the x–z plane leaves through x = 0 and x = 2.
        let c = Vector3::new(1.0, 0.0, 2.0);
        let d = Vector3::new(1.0, 0.0, 1.0).normalize();
        let (t0, t1) = clip_to_box(&c, &d, -10.0, 10.0, &lo, &hi).expect("it crosses");
        assert!((t0 + 2f64.sqrt()).abs() < 1e-12 && (t1 - 2f64.sqrt()).abs() < 1e-12, "{t0} {t1}");
        // Outside the box in y: nothing to draw.
        assert!(clip_to_box(&Vector3::new(1.0, 2.0, 2.0), &d, -10.0, 10.0, &lo, &hi).is_none());
    }
}

/// Adds the recording of `scene` to a headless app built by
/// [`crate::app::runner::headless_app`]: opens the sink, logs the static data and the first frame's
/// context, and installs [`RecordingPlugin`].
pub fn attach(app: &mut App, scene: &Scene, options: RecordingOptions) -> Result<(), RecordingError> {
    let recording = DemRecording::start(scene, &app.world().resource::<DemSimulation>().0, options)?;
    let cursor = RecordingCursor(recording.checkpoint());
    app.insert_resource(recording).insert_resource(cursor).add_plugins(RecordingPlugin);
    Ok(())
}

/// Reattaches the file recording of a resumed run ([`DemRecording::resume`]) to the app of
/// [`crate::app::runner::resume_app`]; returns the continuation file.
pub fn attach_resumed(app: &mut App, scene: &Scene, cp: &RecordingCheckpoint, step: u64) -> Result<PathBuf, RecordingError> {
    let recording = DemRecording::resume(scene, &app.world().resource::<DemSimulation>().0, cp, step)?;
    let cursor = RecordingCursor(recording.checkpoint());
    app.insert_resource(recording).insert_resource(cursor).add_plugins(RecordingPlugin);
    Ok(cp.continuation(step))
}

fn record_frame(
    sim: Res<DemSimulation>,
    clock: Res<DemClock>,
    experiment: Option<Res<DemExperiment>>,
    mut status: ResMut<DemStatus>,
    r: Option<ResMut<DemRecording>>,
    cursor: Option<ResMut<RecordingCursor>>,
) {
    // The lab adds the plugin at start and the recording only while its record button is on.
    let Some(mut r) = r else { return };
    let sim = &sim.0;
    let t0 = std::time::Instant::now();
    if clock.last_output_step == Some(sim.state.step) && r.last_step != Some(sim.state.step) {
        r.last_step = Some(sim.state.step);
        let every = r.options.every.max(1);
        // Every k-th output row, and always the last one.
        if (r.rows_seen.is_multiple_of(every) || status.finished)
            && let Err(e) = r.log_frame(sim, experiment.as_ref().map(|e| e.0.last()).as_ref())
        {
            status.error.get_or_insert(e.to_string());
        }
        r.rows_seen += 1;
        if let Some(mut c) = cursor {
            c.0 = r.checkpoint();
        }
    }
    if status.finished
        && let Err(e) = r.finish()
    {
        status.error.get_or_insert(e.to_string());
    }
    r.seconds += t0.elapsed().as_secs_f64();
}

/// What one entity of a recording holds.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EntityContents {
    /// Component identifiers, e.g. `Points3D:positions`.
    pub components: BTreeSet<String>,
    /// Logged rows (static rows included).
    pub rows: usize,
    pub is_static: bool,
    /// Smallest and largest step logged.
    pub steps: Option<(i64, i64)>,
    /// Instances per row of the first position-like component (`Points3D:positions`,
    /// `LineStrips3D:strips`, `Boxes3D:half_sizes`), in row order.
    pub instances: Vec<usize>,
    /// (step, value) of `Scalars:scalars`, in row order.
    pub scalars: Vec<(i64, f64)>,
    /// (step, shape, values in row-major order) of `Tensor:data` (f64 tensors), in row order.
    pub tensors: Vec<(i64, Vec<u64>, Vec<f64>)>,
}

/// A decoded recording.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RecordingContents {
    /// Entity path (without the leading `/`) → contents.
    pub entities: BTreeMap<String, EntityContents>,
    pub bytes: u64,
}

/// Decodes the recording at `path`. A file that is not a recording, that is damaged, or that
/// was cut short (the writer never wrote its footer, e.g. a killed run) is an error naming the
/// file; whatever could be decoded before the damage is not returned.
pub fn read_recording(path: &Path) -> Result<RecordingContents, RecordingError> {
    let name = path.display().to_string();
    let mut file = std::fs::File::open(path).map_err(|e| RecordingError::Io { path: name.clone(), source: e })?;
    let bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
    // rerun's decoder allocates a message's claimed length before reading it (a flipped length
    // byte asked for terabytes and aborted the process) and stops silently at junk after the
    // footer or decodes a second recording appended to the first (issue #16): the framing is
    // walked first.
    check_rrd_framing(&mut file, bytes).map_err(|reason| RecordingError::Damaged { path: name.clone(), reason })?;
    file.seek(SeekFrom::Start(0)).map_err(|e| RecordingError::Io { path: name.clone(), source: e })?;
    // Inside a message, an Arrow payload claims its uncompressed size and each Arrow IPC body
    // its length, and the decoder allocates them before reading (a flipped byte there asked for
    // 2e17 bytes and aborted the fuzz test in CI): they are checked first as well.
    let transport = file.try_clone().map_err(|e| RecordingError::Io { path: name.clone(), source: e })?;
    check_arrow_payloads(transport).map_err(|reason| RecordingError::Damaged { path: name.clone(), reason })?;
    file.seek(SeekFrom::Start(0)).map_err(|e| RecordingError::Io { path: name.clone(), source: e })?;
    // The decoder also panics on some damaged Arrow buffers (an offset beyond its buffer): a
    // damaged file is an error, not a crash of `shearlab inspect` or the lab's replay.
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| decode_recording(&name, file, bytes))).unwrap_or_else(|p| {
        let why = p.downcast_ref::<String>().cloned().or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
        Err(RecordingError::Damaged { path: name.clone(), reason: format!("the decoder failed: {why}") })
    })
}

/// Bytes of rerun's framing (re_log_encoding 0.36, RRF2): the stream header, each message's
/// header (kind and payload length, u64 LE each), the stream footer after the `End` message.
const RRD_STREAM_HEADER: u64 = 12;
const RRD_MESSAGE_HEADER: u64 = 16;
const RRD_STREAM_FOOTER: u64 = 32;
const RRD_KIND_END: u64 = 0;
const RRD_KIND_LAST: u64 = 3;

/// Walks the framing of one rerun stream in `file` (`n` bytes): every message's length must fit in what
/// follows it, and nothing may follow the stream's footer (junk appended, or a second
/// recording written after the first). A file cut between messages passes: the decoder
/// reports it, with how far it got. A file that does not start with a stream header is left to the decoder too.
fn check_rrd_framing(file: &mut (impl Read + Seek), n: u64) -> Result<(), String> {
    let mut head = [0u8; RRD_MESSAGE_HEADER as usize];
    let mut read_at = |p: u64, buf: &mut [u8]| -> Result<(), String> {
        file.seek(SeekFrom::Start(p)).and_then(|_| file.read_exact(buf)).map_err(|e| format!("byte {p}: {e}"))
    };
    if n < RRD_STREAM_HEADER {
        return Ok(());
    }
    read_at(0, &mut head[..4])?;
    if &head[..4] != b"RRF2" {
        return Ok(());
    }
    let mut p = RRD_STREAM_HEADER;
    loop {
        if n - p < RRD_MESSAGE_HEADER {
            return Ok(());
        }
        read_at(p, &mut head)?;
        let kind = u64::from_le_bytes(head[..8].try_into().expect("8 bytes"));
        let len = u64::from_le_bytes(head[8..].try_into().expect("8 bytes"));
        let left = n - p - RRD_MESSAGE_HEADER;
        if kind > RRD_KIND_LAST {
            return Err(format!("byte {p}: not a message header (kind {kind}): the file is damaged or has junk inside"));
        }
        if len > left {
            // A file cut inside a message, or a damaged length: either way nothing to decode there.
            return Err(format!("cut short or damaged: the message at byte {p} claims {len} bytes, only {left} follow"));
        }
        p += RRD_MESSAGE_HEADER + len;
        if kind == RRD_KIND_END {
            if n - p < RRD_STREAM_FOOTER {
                return Ok(());
            }
            p += RRD_STREAM_FOOTER;
            break;
        }
    }
    if p < n {
        read_at(p, &mut head[..4.min((n - p) as usize)])?;
        let what = if n - p >= 4 && &head[..4] == b"RRF2" { "a second recording" } else { "junk" };
        return Err(format!("{} bytes after the recording's footer at byte {p}: {what} appended", n - p));
    }
    Ok(())
}

/// LZ4 expands a block at most ~255-fold: a claimed uncompressed size beyond that is damage.
const LZ4_MAX_RATIO: usize = 255;

/// Decodes `file` at rerun's transport level (protobuf; every length is checked against its
/// buffer there) and checks each Arrow message before rerun decodes it: its claimed
/// uncompressed size within what LZ4 can expand its payload to, and every Arrow IPC message
/// of the (decompressed) payload with its metadata and body inside it. Transport errors are
/// left to the decoder, which reports them with its own words.
fn check_arrow_payloads(file: std::fs::File) -> Result<(), String> {
    use re_protos::common::v1alpha1::Compression;
    use re_protos::log_msg::v1alpha1::log_msg::Msg;
    use rerun::external::re_log_encoding::DecoderTransport;
    let Ok(messages) = DecoderTransport::decode_eager(BufReader::new(file)) else { return Ok(()) };
    for (k, msg) in messages.enumerate() {
        let Ok(Msg::ArrowMsg(a)) = msg else { continue };
        let payload: std::borrow::Cow<[u8]> = if a.compression == Compression::Lz4 as i32 {
            let claimed = usize::try_from(a.uncompressed_size).unwrap_or(usize::MAX);
            if claimed > a.payload.len().saturating_mul(LZ4_MAX_RATIO).saturating_add(64) {
                return Err(format!("message {k}: claims {claimed} uncompressed bytes from {} compressed", a.payload.len()));
            }
            let mut out = vec![0u8; claimed];
            rerun::external::re_log_encoding::external::lz4_flex::block::decompress_into(&a.payload, &mut out)
                .map_err(|e| format!("message {k}: its LZ4 payload does not decompress: {e}"))?;
            out.into()
        } else {
            (&a.payload[..]).into()
        };
        check_arrow_ipc(&payload).map_err(|e| format!("message {k}: {e}"))?;
    }
    Ok(())
}

/// Every Arrow IPC stream message in `buf` (continuation marker, metadata length, flatbuffer
/// metadata, body) has its metadata and its body inside `buf`.
fn check_arrow_ipc(buf: &[u8]) -> Result<(), String> {
    let word = |p: usize| buf.get(p..p + 4).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")));
    let mut p = 0usize;
    while let Some(mut len) = word(p) {
        p += 4;
        if len == 0xFFFF_FFFF {
            len = word(p).ok_or_else(|| format!("Arrow IPC: cut after the continuation marker at byte {p}"))?;
            p += 4;
        }
        if len == 0 {
            return Ok(()); // end of stream
        }
        let len = len as usize;
        let meta = buf
            .get(p..p.saturating_add(len))
            .ok_or_else(|| format!("Arrow IPC: metadata of {len} bytes at byte {p} runs past the payload"))?;
        let message =
            rerun::external::arrow::ipc::root_as_message(meta).map_err(|e| format!("Arrow IPC: damaged metadata at byte {p}: {e}"))?;
        p += len;
        let body = usize::try_from(message.bodyLength()).map_err(|_| format!("Arrow IPC: negative body length at byte {p}"))?;
        if body > buf.len() - p {
            return Err(format!("Arrow IPC: a body of {body} bytes at byte {p}, only {} follow", buf.len() - p));
        }
        p += body;
    }
    Ok(())
}

fn decode_recording(name: &str, file: std::fs::File, bytes: u64) -> Result<RecordingContents, RecordingError> {
    let name = name.to_string();
    let mut it = DecoderApp::decode_eager(BufReader::new(file))
        .map_err(|e| RecordingError::NotARecording { path: name.clone(), reason: e.to_string() })?;
    let mut out = RecordingContents { bytes, ..Default::default() };
    let step = rerun::TimelineName::from(STEP);
    let mut messages = 0;
    for msg in &mut it {
        let msg = msg.map_err(|e| RecordingError::Damaged { path: name.clone(), reason: e.to_string() })?;
        messages += 1;
        let LogMsg::ArrowMsg(store, arrow) = msg else { continue };
        if store.kind() != rerun::StoreKind::Recording {
            continue;
        }
        let chunk = Chunk::from_arrow_msg(&arrow).map_err(|e| RecordingError::Damaged { path: name.clone(), reason: e.to_string() })?;
        let entity = chunk.entity_path().to_string().trim_start_matches('/').to_string();
        let e = out.entities.entry(entity).or_default();
        e.rows += chunk.num_rows();
        e.is_static |= chunk.is_static();
        for c in chunk.components_identifiers() {
            e.components.insert(c.to_string());
        }
        let steps: Vec<i64> = if chunk.is_static() { vec![] } else { chunk.iter_indices(&step).map(|(t, _)| t.as_i64()).collect() };
        if let (Some(lo), Some(hi)) = (steps.iter().min(), steps.iter().max()) {
            e.steps = Some(e.steps.map_or((*lo, *hi), |(a, b)| (a.min(*lo), b.max(*hi))));
        }
        for id in ["Points3D:positions", "LineStrips3D:strips", "Boxes3D:half_sizes"] {
            if e.components.contains(id) {
                e.instances.extend(chunk.iter_component_offsets(id.into()).map(|span| span.len));
                break;
            }
        }
        let values: Vec<f64> = chunk.iter_slices::<f64>("Scalars:scalars".into()).map(|s| s.first().copied().unwrap_or(f64::NAN)).collect();
        if !values.is_empty() {
            let at: Vec<i64> = if steps.len() == values.len() { steps } else { vec![-1; values.len()] };
            e.scalars.extend(at.into_iter().zip(values));
        }
        let tensors: Vec<(Vec<u64>, Vec<f64>)> = chunk
            .iter_component::<rerun::components::TensorData>("Tensor:data".into())
            .filter_map(|row| row.first().cloned())
            .filter_map(|t| match &t.0.buffer {
                rerun::datatypes::TensorBuffer::F64(v) => Some((t.0.shape.to_vec(), v.to_vec())),
                _ => None,
            })
            .collect();
        if !tensors.is_empty() {
            let at: Vec<i64> = chunk.iter_indices(&step).map(|(t, _)| t.as_i64()).collect();
            let at = if at.len() == tensors.len() { at } else { vec![-1; tensors.len()] };
            e.tensors.extend(at.into_iter().zip(tensors).map(|(t, (shape, v))| (t, shape, v)));
        }
    }
    let complete = it.rrd_manifests().map(|m| !m.is_empty()).unwrap_or(false);
    if messages == 0 {
        return Err(RecordingError::NotARecording { path: name, reason: "no messages (empty or cut before the first message)".into() });
    }
    if !complete {
        return Err(RecordingError::Damaged {
            path: name,
            reason: format!(
                "cut short: {} of {bytes} bytes decoded and no footer (the writer stopped before closing it)",
                it.num_bytes_processed()
            ),
        });
    }
    Ok(out)
}
