//! The interactive lab: a Bevy window over the same [`DemPlugin`] the headless runner uses.
//!
//! The DEM runs in `FixedUpdate` exactly as headless (the lab adds a wall-clock deadline per
//! frame, [`FrameBudget`]); everything here only reads the state after
//! `DemSystems::WriteBack`, except the queued edits ([`crate::app::edits`]), which the DEM
//! applies itself in `DemSystems::SyncIn`.
//!
//! | schedule | system | what it does |
//! |---|---|---|
//! | `First` | `start_frame` | sets this frame's physics deadline from the last frame's timings |
//! | `Update` | `handle_actions` | load a scene, reset, open a replay (exclusive: swaps the run's resources) |
//! | `Update` | [`view::sync_grains`] | one entity per particle: transform and colour bin |
//! | `Update` | [`view::draw_overlays`] | gizmo lines: walls, bonds, breaks, contact forces, membrane, REV |
//! | `Update` | [`view::orbit_camera`], [`view::pick_on_click`] | camera and the inspector's ray cast |
//! | `Update` | `follow_run` | the reference state, the plot history, the background REV field |
//! | `EguiPrimaryContextPass` | [`panels::draw_panels`] | controls, status, colour bar, inspector, plots |
//!
//! Modules: [`fields`] (colouring), [`inspect`] (picking and the REV), [`view`] (the 3-D
//! world), [`panels`] (egui), [`selftest`] (the scripted run the window test drives).

pub mod fields;
pub mod inspect;
pub mod panels;
pub mod selftest;
pub mod view;

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use bevy::prelude::*;
use bevy::window::{PresentMode, WindowResolution};

use crate::analysis::homogenisation::field::{RevRow, rev_field};
use crate::analysis::specimen_band::{BandScore, analyse_specimen_band, specimen_of};
use crate::app::recording::{DemRecording, RecordingOptions, RecordingPlugin, Sink};
use crate::app::runner::{
    DemClock, DemControl, DemExperiment, DemExperimentFiles, DemPlugin, DemRecorder, DemRun, DemSimulation, DemStatus, DemSystems,
};
use crate::dem::SimState;
use crate::io::chart::ColourRange;
use crate::io::experiment_files::{EXPERIMENT_BOUNDARY_D50, ExperimentCsvRow, read_experiment_rows};
use crate::io::run_files::state_file;
use crate::io::scene::Scene;
use crate::io::study_files::saved_steps;
use crate::lab::experiment::{Measurement, StageKind};
use fields::{Binned, GrainField};
use inspect::Inspection;

/// How the lab starts.
#[derive(Debug, Clone)]
pub struct LabOptions {
    /// The scene opened first.
    pub scene: PathBuf,
    /// Where the picker looks for scenes.
    pub scenes_dir: PathBuf,
    /// Runs write into `out_root/<scene name>/`.
    pub out_root: PathBuf,
    pub threads: usize,
    /// Open this run folder (with `states/`) for replay instead of running the scene.
    pub replay: Option<PathBuf>,
    /// Run the scripted self-test and write its screenshots and report here, then exit.
    pub self_test: Option<PathBuf>,
}

/// The default scene of `shearlab lab`: the reduced unbonded biaxial test.
pub const DEFAULT_SCENE: &str = "scenes/biaxial_unbonded_small.ron";

/// Share of each frame the physics may take while playing, at speed 1.
pub const PHYSICS_SHARE: f64 = 0.7;

/// The wall-clock budget of the physics in a frame: the physics gets `share` of the frame,
/// the rest (render, UI) takes what it took last frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameBudget {
    pub share: f64,
    /// Seconds the last frame took outside the physics (render, UI, overlays).
    pub other: f64,
}

impl FrameBudget {
    /// Bounds of the budget: at least 2 ms of physics a frame (a slow renderer still advances
    /// the run), at most 100 ms (the window answers within a tenth of a second).
    pub const MIN: f64 = 2e-3;
    pub const MAX: f64 = 0.1;

    /// Physics seconds for the next frame: share/(1 − share) × the rest of the last frame.
    pub fn physics(&self) -> f64 {
        let s = self.share.clamp(0.05, 0.95);
        (s / (1.0 - s) * self.other).clamp(Self::MIN, Self::MAX)
    }
}

/// One row of the live plots (SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlotRow {
    pub time: f64,
    /// Whether the row is of the loading stage (or after it): the stress–strain plots show
    /// only these (the preparation's inflation pressure would flatten them).
    pub loading: bool,
    pub measurement: Option<Measurement>,
    pub kinetic: f64,
    pub elastic: f64,
    pub friction: f64,
    pub damping: f64,
    pub residual: f64,
    pub broken: usize,
}

impl PlotRow {
    /// A row of a replayed run's `experiment.csv`.
    pub fn from_csv(r: &ExperimentCsvRow) -> Self {
        PlotRow {
            time: r.t,
            loading: r.stage == StageKind::Load.name() || r.stage == "done",
            measurement: Some(Measurement {
                axial_strain: r.axial_strain,
                axial_stress: r.axial_stress,
                lateral_stress: r.lateral_stress,
                volumetric_strain: r.volumetric_strain,
                broken_percent: r.broken_percent,
                inertial_number: r.inertial_number,
                coordination: r.coordination,
                ..Measurement::default()
            }),
            kinetic: r.kinetic_energy,
            elastic: r.elastic_energy,
            friction: r.friction_energy,
            damping: r.damping_energy,
            residual: f64::NAN,
            broken: 0,
        }
    }
}

/// What the user asked for that swaps the run.
#[derive(Debug, Clone, PartialEq)]
pub enum LabAction {
    Load(PathBuf),
    Reset,
    Replay(PathBuf),
    /// Show saved state `k` of the replay.
    Seek(usize),
    /// Start (true) or stop recording the run to `<run folder>/lab_<step>.rrd`.
    Record(bool),
}

/// A run folder opened for replay: the steps of its saved states, ascending.
#[derive(Debug, Clone)]
pub struct Replay {
    pub dir: PathBuf,
    pub states: Vec<u64>,
    pub current: usize,
}

impl Replay {
    /// Lists `dir/states/state_<step>.json` ([`saved_steps`]); an error names the folder
    /// when there are none.
    pub fn open(dir: &Path) -> Result<Replay, String> {
        let states = saved_steps(dir).map_err(|e| e.to_string())?;
        Ok(Replay { dir: dir.into(), states, current: 0 })
    }
}

/// A computation on a worker thread from copies of the states (the frame thread never waits
/// for it), and its last result with the step it belongs to.
pub struct Job<T> {
    pending: Option<std::sync::Mutex<mpsc::Receiver<(u64, T)>>>,
    pub last: Option<(u64, T)>,
    started: Option<Instant>,
}

impl<T> Default for Job<T> {
    fn default() -> Self {
        Self { pending: None, last: None, started: None }
    }
}

impl<T: Send + 'static> Job<T> {
    pub fn is_running(&self) -> bool {
        self.pending.is_some()
    }

    /// Takes a finished result; true when one arrived.
    pub fn poll(&mut self) -> bool {
        let done = self.pending.as_ref().and_then(|rx| rx.lock().expect("not poisoned").try_recv().ok());
        if let Some(d) = done {
            self.last = Some(d);
            self.pending = None;
            return true;
        }
        false
    }

    /// Starts `work` for `step` unless one is running, the last result is of `step`, or the
    /// last start is less than `every` ago.
    pub fn start_if_due(&mut self, step: u64, every: Duration, work: impl FnOnce() -> T + Send + 'static) {
        let stale = self.last.as_ref().is_none_or(|(s, _)| *s != step);
        let due = self.started.is_none_or(|t| t.elapsed() >= every);
        if self.pending.is_none() && stale && due {
            let (tx, rx) = mpsc::channel();
            std::thread::spawn(move || {
                let _ = tx.send((step, work()));
            });
            self.pending = Some(std::sync::Mutex::new(rx));
            self.started = Some(Instant::now());
        }
    }

    /// Forgets the last result and lets the next start happen at once.
    pub fn invalidate(&mut self) {
        self.last = None;
        self.started = None;
    }
}

/// Wall-clock interval between two refreshes of a background field while a run plays.
pub const REFRESH_EVERY: Duration = Duration::from_secs(2);

/// The live band: plane, width, profile and polarisation, from the detector `band.json`
/// uses ([`analyse_specimen_band`], the experiments' default marker and boundary layer).
pub type LiveBand = Result<crate::analysis::band::BandReport, String>;

/// What colours the grains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Colouring {
    Field(GrainField),
    /// A norm of HOMOGENISATION.md §6 (a column of the REV field) at the lab's d_R/d50.
    RevNorm(&'static str),
}

/// The lab's own state: what is shown and how.
#[derive(Resource)]
pub struct Lab {
    pub options: LabOptions,
    pub scene_path: PathBuf,
    pub scenes: Vec<PathBuf>,
    pub colouring: Colouring,
    /// Auto (robust percentiles) or fixed ends.
    pub range: ColourRange,
    pub binned: Binned,
    pub show_bonds: bool,
    pub show_contacts: bool,
    pub show_membrane: bool,
    pub show_walls: bool,
    /// Show only grains with |y − centre| < half (m): a slab through a cylinder or a
    /// plane-strain specimen.
    pub clip: Option<(f64, f64)>,
    /// The reference of the fields and the REV kinematics: the state at the start of loading
    /// once it has begun, else the first state.
    pub reference_state: SimState,
    pub inspection: Option<Inspection>,
    /// Pinned REVs: grain and the history of (time, norm row).
    pub pinned: Vec<(usize, Vec<(f64, RevRow)>)>,
    /// d_R / d50 of the inspector and the REV-norm colouring.
    pub rev_size_d50: f64,
    pub history: Vec<PlotRow>,
    pub last_history_step: Option<u64>,
    pub budget: FrameBudget,
    /// Physics seconds and steps of the last frame, and frames per second (smoothed).
    pub physics_seconds: f64,
    pub steps_per_second: f64,
    pub fps: f64,
    frame_start: Option<Instant>,
    step_at_frame_start: u64,
    pub pending: Vec<LabAction>,
    /// The last failure of an action (a scene that does not load, a replay without states).
    pub message: Option<String>,
    pub replay: Option<Replay>,
    /// The REV-norm field of the colouring.
    pub rev_job: Job<Vec<RevRow>>,
    /// The live band, while loading (or on a replayed state).
    pub band_job: Job<LiveBand>,
    /// Recolour and re-draw the grains even if the step did not change.
    pub dirty: bool,
    /// The file being recorded to, while the record button is on.
    pub recording: Option<PathBuf>,
    /// A scene being built on a worker thread (Load, Reset).
    pub loading: Option<(PathBuf, std::sync::Mutex<mpsc::Receiver<Result<DemRun, String>>>)>,
    /// The edit boxes should be refilled from the new run.
    pub panel_reset: bool,
}

impl Lab {
    fn new(options: LabOptions, st: &SimState) -> Self {
        let scenes = list_scenes(&options.scenes_dir);
        Lab {
            scene_path: options.scene.clone(),
            options,
            scenes,
            colouring: Colouring::Field(GrainField::Rotation),
            range: ColourRange::ROBUST,
            binned: Binned { span: None, clipped: false, bins: vec![] },
            show_bonds: true,
            show_contacts: false,
            show_membrane: true,
            show_walls: true,
            clip: None,
            reference_state: st.clone(),
            inspection: None,
            pinned: vec![],
            rev_size_d50: 2.5,
            history: vec![],
            last_history_step: None,
            budget: FrameBudget { share: PHYSICS_SHARE, other: 1.0 / 60.0 },
            physics_seconds: 0.0,
            steps_per_second: 0.0,
            fps: 0.0,
            frame_start: None,
            step_at_frame_start: 0,
            pending: vec![],
            message: None,
            replay: None,
            rev_job: Job::default(),
            band_job: Job::default(),
            dirty: true,
            recording: None,
            loading: None,
            panel_reset: false,
        }
    }

    /// Forgets what belonged to the previous run.
    fn restart(&mut self, st: &SimState) {
        self.reference_state = st.clone();
        self.inspection = None;
        self.pinned.clear();
        self.history.clear();
        self.last_history_step = None;
        self.rev_job = Job::default();
        self.band_job = Job::default();
        self.dirty = true;
    }
}

/// The scenes of `dir`, sorted.
pub fn list_scenes(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "ron")).collect())
        .unwrap_or_default();
    v.sort();
    v
}

/// The output folder of a lab run of `scene`.
pub fn run_dir(out_root: &Path, scene: &Path) -> PathBuf {
    out_root.join(scene.file_stem().map_or_else(|| "scene".into(), |s| s.to_string_lossy().into_owned()))
}

/// Builds the run of `scene` for the lab (paused, no exit at the end). The lab's folder for
/// the scene is its own: a new run there (Load, Reset) first removes the previous run's
/// outputs but its recordings ([`crate::io::run_files::clear_lab_run_dir`]), so two runs'
/// files are never mixed.
fn lab_run(scene_path: &Path, out_root: &Path, threads: usize) -> Result<DemRun, String> {
    let scene = Scene::load(scene_path).map_err(|e| e.to_string())?;
    let out = run_dir(out_root, scene_path);
    crate::io::run_files::clear_lab_run_dir(&out)?;
    DemRun::new(&scene, &out, threads, false).map_err(|e| e.to_string())
}

/// Opens the lab window and runs until it is closed (or the self-test ends).
pub fn run_lab(options: LabOptions) -> Result<(), String> {
    let run = lab_run(&options.scene, &options.out_root, options.threads)?;
    let self_test = options.self_test.clone();
    let mut app = App::new();
    app.add_plugins(DefaultPlugins.set(WindowPlugin {
        primary_window: Some(Window {
            title: "shearlab".into(),
            resolution: WindowResolution::new(1280, 800),
            // Frames as fast as the renderer allows: the frame budget, not vsync, paces the run.
            present_mode: PresentMode::AutoNoVsync,
            ..default()
        }),
        ..default()
    }))
    .add_plugins(bevy_egui::EguiPlugin::default())
    .insert_resource(ClearColor(Color::srgb(0.09, 0.09, 0.1)))
    // FixedUpdate ticks at 120 Hz, at most a frame's worth of catching up: the deadline, not
    // the tick count, bounds the physics of a frame.
    .insert_resource(Time::<Fixed>::from_hz(120.0))
    .add_plugins(DemPlugin)
    .add_plugins(crate::app::edits::EditsPlugin)
    .add_plugins(RecordingPlugin);
    run.insert_into(app.world_mut());
    {
        let world = app.world_mut();
        world.resource_mut::<Time<Virtual>>().set_max_delta(Duration::from_secs_f64(1.0 / 30.0));
        let mut control = world.resource_mut::<DemControl>();
        control.exit_when_finished = false;
        control.end_outputs_off_thread = true;
        control.paused = self_test.is_none();
    }
    let st = app.world().resource::<DemSimulation>().0.state.clone();
    let mut lab = Lab::new(options.clone(), &st);
    if let Some(dir) = &options.replay {
        lab.pending.push(LabAction::Replay(dir.clone()));
    }
    app.insert_resource(lab)
        .add_systems(First, start_frame)
        .add_systems(Startup, view::setup)
        .add_systems(
            Update,
            (handle_actions, follow_run, view::sync_grains, view::draw_overlays, view::orbit_camera, view::pick_on_click)
                .chain()
                .after(DemSystems::Output),
        )
        .add_systems(bevy_egui::EguiPrimaryContextPass, panels::draw_panels)
        .add_systems(Last, finish_recording_on_exit);
    view::add_gizmo_groups(&mut app);
    if let Some(dir) = self_test {
        selftest::add(&mut app, dir);
    }
    match app.run() {
        AppExit::Success => Ok(()),
        AppExit::Error(code) => Err(format!("the lab exited with code {code}")),
    }
}

/// Sets the physics deadline of this frame from the last frame's timings.
fn start_frame(mut lab: ResMut<Lab>, mut control: ResMut<DemControl>, sim: Res<DemSimulation>) {
    let now = Instant::now();
    if let Some(start) = lab.frame_start {
        let frame = now.duration_since(start).as_secs_f64();
        let physics = lab.physics_seconds.min(frame);
        lab.budget.other = (frame - physics).max(1e-4);
        let steps = sim.0.state.step.saturating_sub(lab.step_at_frame_start) as f64;
        let a = 0.1;
        lab.fps = if lab.fps == 0.0 { 1.0 / frame } else { (1.0 - a) * lab.fps + a / frame };
        let rate = steps / frame.max(1e-9);
        lab.steps_per_second = if lab.steps_per_second == 0.0 { rate } else { (1.0 - a) * lab.steps_per_second + a * rate };
    }
    let budget = lab.budget.physics();
    lab.physics_seconds = if control.paused { 0.0 } else { budget };
    lab.frame_start = Some(now);
    lab.step_at_frame_start = sim.0.state.step;
    control.deadline = Some(now + Duration::from_secs_f64(budget));
}

/// Swaps the run for a new scene, a reset or a replayed state (exclusive: it replaces the
/// DEM's resources).
fn handle_actions(world: &mut World) {
    // A scene built on its worker thread replaces the run when it is ready.
    let built = world.resource::<Lab>().loading.as_ref().and_then(|(path, rx)| match rx.lock().expect("not poisoned").try_recv() {
        Ok(r) => Some((path.clone(), r)),
        Err(mpsc::TryRecvError::Empty) => None,
        Err(mpsc::TryRecvError::Disconnected) => Some((path.clone(), Err("the scene's build thread ended without a result".into()))),
    });
    if let Some((path, result)) = built {
        world.resource_mut::<Lab>().loading = None;
        match result {
            Ok(run) => {
                run.insert_into(world);
                world.resource_mut::<DemControl>().paused = true;
                let st = world.resource::<DemSimulation>().0.state.clone();
                let mut lab = world.resource_mut::<Lab>();
                lab.scene_path = path;
                lab.replay = None;
                lab.restart(&st);
                lab.message = None;
                lab.panel_reset = true;
            }
            Err(e) => world.resource_mut::<Lab>().message = Some(e),
        }
    }
    // A new run writes into the folder whose end-of-run outputs may still be in writing:
    // loads and resets wait for the writer.
    let writing = world.resource::<DemStatus>().writing_outputs;
    let actions = std::mem::take(&mut world.resource_mut::<Lab>().pending);
    let (actions, later): (Vec<_>, Vec<_>) =
        actions.into_iter().partition(|a| !(writing && matches!(a, LabAction::Load(_) | LabAction::Reset)));
    world.resource_mut::<Lab>().pending.extend(later);
    for action in actions {
        if let LabAction::Record(on) = action {
            let r = if on { start_recording(world) } else { stop_recording(world) };
            if let Err(e) = r {
                world.resource_mut::<Lab>().message = Some(e);
            }
            continue;
        }
        if world.contains_resource::<DemRecording>()
            && let Err(e) = stop_recording(world)
        {
            world.resource_mut::<Lab>().message = Some(e);
        }
        let (out_root, threads, current) = {
            let lab = world.resource::<Lab>();
            (lab.options.out_root.clone(), lab.options.threads, lab.scene_path.clone())
        };
        // Ok(Some(reference)): a new run or replay, whose fields start afresh from `reference`;
        // Ok(None): a seek, which keeps the replay's reference.
        let result: Result<Option<SimState>, String> = match &action {
            LabAction::Load(_) | LabAction::Reset => {
                // Building a specimen (packing by inflation) takes seconds to minutes: it runs
                // on a worker thread while the window shows the old run, paused.
                let path = match &action {
                    LabAction::Load(p) => p.clone(),
                    _ => current,
                };
                world.resource_mut::<DemControl>().paused = true;
                let (tx, rx) = mpsc::channel();
                let job_path = path.clone();
                std::thread::spawn(move || {
                    let _ = tx.send(lab_run(&job_path, &out_root, threads));
                });
                world.resource_mut::<Lab>().loading = Some((path, std::sync::Mutex::new(rx)));
                continue;
            }
            LabAction::Replay(dir) => Replay::open(dir).and_then(|r| {
                let last = r.states.len() - 1;
                let reference = replay_reference(&r)?;
                world.resource_mut::<Lab>().replay = Some(r);
                seek(world, last)?;
                Ok(Some(reference))
            }),
            LabAction::Seek(k) => seek(world, *k).map(|()| None),
            LabAction::Record(_) => unreachable!("handled above"),
        };
        match result {
            Ok(reference) => {
                let mut lab = world.resource_mut::<Lab>();
                if let Some(st) = reference {
                    lab.restart(&st);
                    // A replay's plots are its experiment.csv (absent for a scene without stages).
                    if let LabAction::Replay(dir) = &action
                        && let Ok(rows) = read_experiment_rows(dir)
                    {
                        lab.history = rows.iter().map(PlotRow::from_csv).collect();
                    }
                }
                lab.message = None;
                lab.dirty = true;
                lab.band_job.invalidate();
                lab.rev_job.invalidate();
            }
            Err(e) => world.resource_mut::<Lab>().message = Some(e),
        }
    }
}

/// Starts recording the run from its current state into its folder (the schema of
/// [`crate::app::recording`], every output row, the contact network every 5th).
fn start_recording(world: &mut World) -> Result<(), String> {
    if world.contains_resource::<DemRecording>() {
        return Ok(());
    }
    let (scene, dir) = {
        let rec = world.resource::<DemRecorder>();
        (rec.scene().clone(), rec.dir().to_path_buf())
    };
    let step = world.resource::<DemSimulation>().0.state.step;
    let path = dir.join(format!("lab_{step}.rrd"));
    let options = RecordingOptions { sink: Sink::File(path.clone()), ..RecordingOptions::default() };
    let recording = DemRecording::start(&scene, &world.resource::<DemSimulation>().0, options).map_err(|e| e.to_string())?;
    world.insert_resource(recording);
    world.resource_mut::<Lab>().recording = Some(path);
    Ok(())
}

/// Closing the window (or the self-test's end) completes a recording in progress.
fn finish_recording_on_exit(world: &mut World) {
    let exiting = world.resource::<Messages<AppExit>>().iter_current_update_messages().next().is_some();
    if exiting
        && world.contains_resource::<DemRecording>()
        && let Err(e) = stop_recording(world)
    {
        error!("{e}");
    }
}

/// Finishes the recording (the file is complete when this returns).
fn stop_recording(world: &mut World) -> Result<(), String> {
    world.resource_mut::<Lab>().recording = None;
    match world.remove_resource::<DemRecording>() {
        Some(mut r) => r.finish().map_err(|e| e.to_string()),
        None => Ok(()),
    }
}

/// The reference state of a replay: the start of loading (experiment.json's
/// `load_start_step`, as `shearlab homogenise` takes it) if that state was saved, else the
/// first saved state.
fn replay_reference(r: &Replay) -> Result<SimState, String> {
    let (step, _) = crate::io::study_files::reference_step(&r.dir, None).map_err(|e| e.to_string())?;
    let step = if r.states.contains(&step) { step } else { r.states[0] };
    crate::io::study_files::load_state(&r.dir, step).map_err(|e| e.to_string())
}

/// Shows saved state `k` of the replay: the simulation is rebuilt from it and held paused.
fn seek(world: &mut World, k: usize) -> Result<(), String> {
    let (dir, step, path, threads) = {
        let lab = world.resource::<Lab>();
        let r = lab.replay.as_ref().ok_or("no replay is open")?;
        let step = *r.states.get(k).ok_or_else(|| format!("no saved state {k} (the replay has {})", r.states.len()))?;
        (r.dir.clone(), step, state_file(&r.dir, step), lab.options.threads)
    };
    let st = crate::io::study_files::load_state(&dir, step).map_err(|e| e.to_string())?;
    let sim = crate::dem::Simulation::new(st, threads).map_err(|e| format!("{}: {e}", path.display()))?;
    world.resource_mut::<DemSimulation>().0 = sim;
    world.resource_mut::<DemControl>().paused = true;
    // A replayed state is not a step of the scene's run: nothing may step it or write it as
    // an output row of that run.
    world.resource_mut::<DemStatus>().finished = true;
    if let Some(r) = world.resource_mut::<Lab>().replay.as_mut() {
        r.current = k;
    }
    Ok(())
}

/// The reference at the start of loading, the plot history at each output row, the pinned
/// REVs, and the background REV field.
fn follow_run(
    mut lab: ResMut<Lab>,
    sim: Res<DemSimulation>,
    clock: Res<DemClock>,
    experiment: Option<Res<DemExperiment>>,
    experiment_files: Option<Res<DemExperimentFiles>>,
    mut recording: Option<ResMut<DemRecording>>,
) {
    let st = &sim.0.state;
    // The reference is the state at the start of loading, as the runner kept it at that very
    // step (not the first frame's state after it).
    if let Some(reference) = experiment_files.as_ref().and_then(|f| f.reference())
        && lab.reference_state.step != reference.step
        && lab.replay.is_none()
    {
        lab.reference_state = reference.clone();
        lab.dirty = true;
    }
    if clock.last_output_step != lab.last_history_step && lab.replay.is_none() {
        lab.last_history_step = clock.last_output_step;
        let e = &st.energy;
        let loading = experiment.as_ref().is_some_and(|x| x.0.load_start_step().is_some_and(|l| st.step >= l));
        lab.history.push(PlotRow {
            time: st.time,
            loading,
            measurement: experiment.as_ref().map(|x| x.0.last()),
            kinetic: e.kinetic,
            elastic: e.elastic,
            friction: e.friction,
            damping: e.damping,
            residual: e.balance_residual(),
            broken: st.bonds.broken.len(),
        });
        // Pinned REVs follow the output rows.
        let size = lab.rev_size_d50;
        let reference = lab.reference_state.clone();
        let mut failed = None;
        for (g, hist) in &mut lab.pinned {
            let ins = inspect::inspect(&reference, st, *g, size);
            if let Some(rec) = recording.as_mut()
                && let Err(e) = rec.log_pinned_rev(st.step, &ins.row, ins.tensors.as_ref())
            {
                failed = Some(e.to_string());
            }
            hist.push((st.time, ins.row));
        }
        if failed.is_some() {
            lab.message = failed;
        }
    }
    // The REV-norm colouring and the live band: computed on worker threads from copies of
    // the states, refreshed every REFRESH_EVERY while the state changes.
    let new_band = lab.band_job.poll();
    let new_field = lab.rev_job.poll();
    if new_field || new_band {
        lab.dirty = true;
    }
    if new_field
        && let (Some(rec), Colouring::RevNorm(name)) = (recording.as_mut(), lab.colouring)
        && let Some((step, rows)) = &lab.rev_job.last
        && let Err(e) = rec.log_rev_field(*step, rows, name)
    {
        lab.message = Some(e.to_string());
    }
    // While recording, each refreshed band goes into the recording at its step.
    if new_band
        && let Some(rec) = recording.as_mut()
        && let Some((step, Ok(band))) = &lab.band_job.last
        && let Err(e) = rec.log_band(*step, st, band)
    {
        lab.message = Some(e.to_string());
    }
    if let Colouring::RevNorm(_) = lab.colouring {
        let (reference, current) = (lab.reference_state.clone(), st.clone());
        let d_r = lab.rev_size_d50 * crate::analysis::homogenisation::d50(&current);
        lab.rev_job.start_if_due(st.step, REFRESH_EVERY, move || rev_field(&reference, &current, d_r));
    }
    let loading = experiment_files.as_ref().and_then(|f| f.reference()).is_some_and(|r| st.step > r.step);
    if (loading || lab.replay.is_some()) && lab.reference_state.step < st.step {
        let (reference, current) = (lab.reference_state.clone(), st.clone());
        lab.band_job.start_if_due(st.step, REFRESH_EVERY, move || live_band(&reference, &current));
    }
}

/// The band of `current` since `reference`, as `band.json` finds it.
pub fn live_band(reference: &SimState, current: &SimState) -> LiveBand {
    let (material, plane_strain) = specimen_of(reference, current);
    analyse_specimen_band(reference, current, material, plane_strain, BandScore::Auto, EXPERIMENT_BOUNDARY_D50).map(|b| b.report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lab_measures_from_the_state_at_the_start_of_loading_and_runs_the_live_band() {
        // A live run reaching its loading stage (found by the "band forming" screenshot: the
        // lab took the first frame's state after the load start as its reference, and again on
        // every frame, so rotations read 0 and the live band never started).
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let scene = Scene::load(&root.join("tests/scenes/cylinder_200.ron")).unwrap();
        let out = root.join("target/test-out/lab-reference");
        let _ = std::fs::remove_dir_all(&out);
        let mut app = crate::app::runner::headless_app(&scene, &out, 1, false).unwrap();
        let st = app.world().resource::<DemSimulation>().0.state.clone();
        let options = LabOptions {
            scene: scene.path.clone(),
            scenes_dir: root.join("scenes"),
            out_root: out.clone(),
            threads: 1,
            replay: None,
            self_test: None,
        };
        app.insert_resource(Lab::new(options, &st)).add_systems(Update, follow_run);
        crate::app::runner::finish_plugins(&mut app);
        let (mut band_started, mut references) = (false, std::collections::BTreeSet::new());
        for _ in 0..10_000 {
            app.update();
            let lab = app.world().resource::<Lab>();
            band_started |= lab.band_job.is_running() || lab.band_job.last.is_some();
            references.insert(lab.reference_state.step);
            if app.world().resource::<DemStatus>().finished {
                break;
            }
        }
        let load = app.world().resource::<DemExperiment>().0.load_start_step().expect("loading began");
        let lab = app.world().resource::<Lab>();
        assert!(load > 0 && lab.reference_state.step == load, "reference at step {}, loading began at {load}", lab.reference_state.step);
        assert_eq!(references, [0, load].into(), "the initial state, then the load start: never a later one");
        assert!(band_started, "the live band runs once loading has begun");
    }

    #[test]
    fn the_physics_gets_its_share_of_the_frame_within_bounds() {
        // 70 % of the frame: 7/3 of what the rest took.
        let b = FrameBudget { share: 0.7, other: 0.01 };
        assert!((b.physics() - 0.01 * 7.0 / 3.0).abs() < 1e-12);
        // A fast renderer still leaves the physics 2 ms, a very slow one at most 100 ms.
        assert_eq!(FrameBudget { share: 0.7, other: 1e-5 }.physics(), FrameBudget::MIN);
        assert_eq!(FrameBudget { share: 0.7, other: 1.0 }.physics(), FrameBudget::MAX);
    }

    #[test]
    fn a_replay_lists_saved_states_in_step_order_and_a_folder_without_says_so() {
        let dir = std::env::temp_dir().join(format!("shearlab_replay_{}", std::process::id()));
        let states = dir.join("states");
        std::fs::create_dir_all(&states).expect("temp dir");
        for step in [200u64, 10, 3000] {
            std::fs::write(crate::io::run_files::state_file(&dir, step), "{}").expect("write");
        }
        let r = Replay::open(&dir).expect("states");
        assert_eq!(r.states, vec![10, 200, 3000]);
        let empty = std::env::temp_dir().join(format!("shearlab_replay_empty_{}", std::process::id()));
        std::fs::create_dir_all(&empty).expect("temp dir");
        let e = Replay::open(&empty).expect_err("no states folder");
        assert!(e.contains("--save-states"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&empty);
    }
}
