//! The headless ECS runner: a Bevy `App` with `MinimalPlugins` that steps the core as
//! systems. The physics never learns it runs inside an ECS (the bevy_rapier pattern).
//!
//! [`DemPlugin`] puts four chained system sets into `FixedUpdate`, one tick each:
//!
//! | # | set | system | what it does |
//! |---|-----|--------|--------------|
//! | 1 | [`DemSystems::SyncIn`] | `apply_controls` | turns [`DemControl`] (pause, single steps, budget) into this tick's step budget; `EditsPlugin` adds `apply_edits` here for the lab's queued edits ([`crate::app::edits`]) |
//! | 2 | [`DemSystems::Step`] | `advance_simulation` | steps [`DemSimulation`] until the next output time, the end, or the budget |
//! | 3 | [`DemSystems::WriteBack`] | `publish_status` | copies clock, energies and contact counts into [`DemStatus`] for renderers and UIs |
//! | 4 | [`DemSystems::Output`] | `write_outputs` | writes output rows when due, the progress line, and at the end the summary; then sends `AppExit` |
//!
//! A render plugin orders its systems after `DemSystems::WriteBack` and reads
//! `DemSimulation` (state) and `DemStatus`. Headless, each `app.update()` runs one tick: the
//! runner sets `TimeUpdateStrategy::ManualDuration` to the fixed timestep. Results do not
//! depend on how steps fall into ticks: outputs are taken at fixed simulated times.

use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use bevy::app::AppExit;
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use indicatif::{ProgressBar, ProgressStyle};

use crate::dem::sim::{StepStats, SystemChoice};
use crate::dem::{SimState, Simulation};
use crate::io::experiment_files::ExperimentFiles;
use crate::io::run_files::{RunOutputs, RunSummary, write_state};
use crate::io::scene::{Scene, SceneError};
use crate::lab::experiment::Experiment;

/// The chained system sets of one DEM tick, in order.
#[derive(SystemSet, Debug, Clone, PartialEq, Eq, Hash)]
pub enum DemSystems {
    /// Apply controls and queued edits to the simulation.
    SyncIn,
    /// Advance the simulation.
    Step,
    /// Publish the new state to the ECS.
    WriteBack,
    /// Measure and write outputs.
    Output,
}

/// The simulation, owned by the app.
#[derive(Resource)]
pub struct DemSimulation(pub Simulation);

/// The scripted experiment of a scene with stages ([`crate::lab::experiment`]): advanced after
/// every step in `DemSystems::Step`, measured at every output row in `DemSystems::Output`.
#[derive(Resource)]
pub struct DemExperiment(pub Experiment);

/// The experiment's files ([`ExperimentFiles`]): its rows, the reference state when loading
/// starts, and what it writes at the end; and that reference state itself, for a renderer
/// (the lab's fields, band and REVs are measured from it, as `homogenise` measures them).
#[derive(Resource)]
pub struct DemExperimentFiles {
    files: Option<ExperimentFiles>,
    reference: Option<SimState>,
}

impl DemExperimentFiles {
    /// Saves the reference state if the experiment asks for one now, and keeps a copy.
    fn keep_reference(&mut self, exp: &mut Experiment, sim: &Simulation) -> Result<(), String> {
        let Some(step) = exp.take_reference_request() else { return Ok(()) };
        self.reference = Some(sim.state.clone());
        match self.files.as_mut() {
            Some(files) => files.save_reference(&sim.state).map_err(|e| format!("saving the reference state at step {step}: {e}")),
            None => Ok(()),
        }
    }

    /// The state at the start of loading (the experiment's reference), once loading began.
    pub fn reference(&self) -> Option<&SimState> {
        self.reference.as_ref()
    }
}

/// Play / pause / single-step, set by a UI or a test.
#[derive(Resource, Debug, Clone)]
pub struct DemControl {
    pub paused: bool,
    /// Steps to take while paused (consumed by the next tick).
    pub single_steps: u64,
    /// Most steps one tick may take while playing.
    pub max_steps_per_tick: u64,
    /// A wall-clock deadline for this frame's steps (the lab sets it each frame to a share of
    /// the frame time, so a window stays responsive on any scene); `None` headless. Checked
    /// every [`DEADLINE_CHECK_STEPS`] steps; it never cuts a single step short.
    pub deadline: Option<Instant>,
    /// Send `AppExit` when the run ends (headless); the lab keeps its window open.
    pub exit_when_finished: bool,
    /// Write the end of the run (band analysis, charts, summary) on a worker thread; the
    /// lab sets it so that no frame waits on them. [`DemStatus::writing_outputs`] is true
    /// until they are written, then `summary` (or `error`) is set.
    pub end_outputs_off_thread: bool,
}

/// Steps between two reads of the clock against [`DemControl::deadline`] (a step of a
/// 100-grain scene takes ~10 µs, so the deadline is met within ~0.1 ms).
pub const DEADLINE_CHECK_STEPS: u64 = 8;

impl Default for DemControl {
    fn default() -> Self {
        Self {
            paused: false,
            single_steps: 0,
            max_steps_per_tick: 100_000,
            deadline: None,
            exit_when_finished: true,
            end_outputs_off_thread: false,
        }
    }
}

/// What a renderer or UI reads after each tick.
#[derive(Resource, Debug, Clone, Default)]
pub struct DemStatus {
    pub step: u64,
    /// s.
    pub time: f64,
    /// J.
    pub kinetic_energy: f64,
    pub contacts: usize,
    /// Wall-clock seconds spent stepping so far (the physics' share of a window's frames).
    pub step_seconds: f64,
    pub finished: bool,
    /// The end-of-run outputs are being written off the frame thread (see
    /// [`DemControl::end_outputs_off_thread`]).
    pub writing_outputs: bool,
    pub error: Option<String>,
    /// The summary, once finished.
    pub summary: Option<RunSummary>,
}

/// When outputs are due and when the run ends.
#[derive(Resource, Debug, Clone)]
pub struct DemClock {
    /// s.
    pub end_time: f64,
    /// s.
    pub output_interval: f64,
    pub next_output: f64,
    /// Step of the last written row.
    pub last_output_step: Option<u64>,
    /// `time_step: Auto(safety)`: the step is `safety` × the running critical step, set at
    /// every output row.
    pub auto_step: Option<f64>,
    budget: u64,
}

impl DemClock {
    fn due(&self, sim: &Simulation) -> bool {
        sim.state.time >= self.next_output - 0.5 * sim.state.dt
    }

    fn at_end(&self, sim: &Simulation) -> bool {
        sim.state.time >= self.end_time - 0.5 * sim.state.dt
    }
}

/// Output writers and run bookkeeping.
#[derive(Resource)]
pub struct DemRecorder {
    scene: Scene,
    /// The run's folder.
    dir: PathBuf,
    outputs: Option<RunOutputs>,
    threads: usize,
    started: Instant,
    /// The progress bar (indicatif: drawn on a terminal, silent otherwise) and its last update.
    progress: Option<(ProgressBar, Instant)>,
    /// The end-of-run writer, while it runs off the frame thread: the summary and the error.
    end_writer: Option<JoinHandle<(Option<RunSummary>, Option<String>)>>,
}

impl DemRecorder {
    /// The run's scene (with the edits accepted so far).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The run's scene, for an edit.
    pub fn scene_mut(&mut self) -> &mut Scene {
        &mut self.scene
    }

    /// The run's output folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// The DEM systems and their sets (see the module documentation).
pub struct DemPlugin;

impl Plugin for DemPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<DemControl>()
            .init_resource::<DemStatus>()
            .configure_sets(FixedUpdate, (DemSystems::SyncIn, DemSystems::Step, DemSystems::WriteBack, DemSystems::Output).chain())
            .add_systems(
                FixedUpdate,
                (
                    apply_controls.in_set(DemSystems::SyncIn),
                    advance_simulation.in_set(DemSystems::Step),
                    publish_status.in_set(DemSystems::WriteBack),
                    (write_outputs, collect_run_end).chain().in_set(DemSystems::Output),
                ),
            );
    }
}

fn apply_controls(mut control: ResMut<DemControl>, mut clock: ResMut<DemClock>) {
    clock.budget = if control.paused { std::mem::take(&mut control.single_steps) } else { control.max_steps_per_tick };
}

fn advance_simulation(
    control: Res<DemControl>,
    mut sim: ResMut<DemSimulation>,
    mut clock: ResMut<DemClock>,
    mut status: ResMut<DemStatus>,
    mut experiment: Option<ResMut<DemExperiment>>,
    mut experiment_files: Option<ResMut<DemExperimentFiles>>,
) {
    if status.finished || status.error.is_some() {
        return;
    }
    let sim = &mut sim.0;
    let started = Instant::now();
    for k in 0..clock.budget {
        if clock.due(sim) || clock.at_end(sim) {
            break;
        }
        // Single steps asked for while paused are always taken; playing stops at the deadline.
        if !control.paused && k % DEADLINE_CHECK_STEPS == 0 && control.deadline.is_some_and(|d| Instant::now() >= d) {
            break;
        }
        if let Err(e) = sim.step() {
            status.error = Some(e.to_string());
            break;
        }
        if let Some(exp) = experiment.as_mut() {
            exp.0.after_step(sim, clock.output_interval);
            if let Some(files) = experiment_files.as_mut()
                && let Err(e) = files.keep_reference(&mut exp.0, sim)
            {
                status.error = Some(e);
                break;
            }
            if exp.0.finished {
                // The last stage is over: the run ends at this step.
                clock.end_time = sim.state.time;
                break;
            }
        }
    }
    status.step_seconds += started.elapsed().as_secs_f64();
}

fn publish_status(sim: Res<DemSimulation>, mut status: ResMut<DemStatus>) {
    let st = &sim.0.state;
    status.step = st.step;
    status.time = st.time;
    status.kinetic_energy = st.energy.kinetic;
    status.contacts = st.contact_count().0;
}

/// Writes output rows when due, the progress line and, at the end, the summary.
pub fn write_outputs(
    mut sim: ResMut<DemSimulation>,
    mut clock: ResMut<DemClock>,
    mut rec: ResMut<DemRecorder>,
    mut status: ResMut<DemStatus>,
    mut exit: MessageWriter<AppExit>,
    control: Res<DemControl>,
    mut experiment: Option<ResMut<DemExperiment>>,
    mut experiment_files: Option<ResMut<DemExperimentFiles>>,
) {
    if status.finished {
        return;
    }
    let sim = &mut sim.0;
    let ending = clock.at_end(sim) || status.error.is_some();
    if (clock.due(sim) || ending) && clock.last_output_step != Some(sim.state.step) {
        match rec.outputs.as_mut().map(|out| out.record(sim)) {
            Some(Err(e)) => {
                status.error.get_or_insert(format!("writing outputs: {e}"));
            }
            // `time_step: Auto(safety)`: the step follows the running critical step, changed
            // only here, at output rows (deterministic).
            Some(Ok(Some(limit))) if !ending => {
                if let Some(safety) = clock.auto_step {
                    sim.state.dt = safety * limit.dt;
                }
            }
            _ => {}
        }
        if let Some(exp) = experiment.as_mut() {
            let row = exp.0.record(&sim.state);
            if let Some(Some(files)) = experiment_files.as_mut().map(|f| f.files.as_mut())
                && let Err(e) = files.record(&row)
            {
                status.error.get_or_insert(format!("writing experiment.csv: {e}"));
            }
        }
        clock.last_output_step = Some(sim.state.step);
    }
    while clock.due(sim) {
        clock.next_output += clock.output_interval;
    }
    let wall = rec.started.elapsed().as_secs_f64();
    if let Some((bar, last)) = rec.progress.as_mut()
        && (last.elapsed() > Duration::from_millis(500) || ending)
    {
        *last = Instant::now();
        show_progress(bar, sim, &clock, wall, ending);
    }
    if ending || status.error.is_some() {
        let rec = &mut *rec;
        let outputs = rec.outputs.take().expect("outputs are finished once");
        let files = experiment_files.as_mut().and_then(|f| f.files.take());
        let exp = experiment.as_ref().map(|e| &e.0);
        let (wall, threads) = (wall, rec.threads);
        status.finished = true;
        if control.end_outputs_off_thread {
            // The band analysis and the charts take seconds on a large specimen: a window
            // must not stall on them. The writer owns copies of what it reads.
            let (scene, st, stats, error) = (rec.scene.clone(), sim.state.clone(), sim.stats().clone(), status.error.clone());
            let systems = sim.system_choices(threads);
            let files = files.zip(exp.cloned());
            rec.end_writer = Some(std::thread::spawn(move || {
                let (files, exp) = files.map_or((None, None), |(f, e)| (Some(f), Some(e)));
                write_run_end(outputs, files.zip(exp.as_ref()), &scene, &st, &stats, systems, wall, threads, error)
            }));
            status.writing_outputs = true;
        } else {
            let systems = sim.system_choices(threads);
            let (summary, error) =
                write_run_end(outputs, files.zip(exp), &rec.scene, &sim.state, sim.stats(), systems, wall, threads, status.error.clone());
            conclude(&mut status, summary, error, &control, &mut exit);
        }
    }
}

/// What the end of a run writes: the experiment's files (charts, band analysis,
/// `experiment.json`), then the streams' renames and `summary.json`. Returns the summary and
/// the run's error, if any (the one it ended with, or the first write that failed).
#[allow(clippy::too_many_arguments)]
fn write_run_end(
    mut outputs: RunOutputs,
    experiment: Option<(ExperimentFiles, &Experiment)>,
    scene: &Scene,
    st: &SimState,
    stats: &StepStats,
    systems: Vec<SystemChoice>,
    wall: f64,
    threads: usize,
    mut error: Option<String>,
) -> (Option<RunSummary>, Option<String>) {
    if let Some((files, exp)) = experiment {
        match files.finish(exp, st, error.as_deref()) {
            Ok(files) => outputs.add_outputs(files),
            Err(e) => {
                error.get_or_insert(format!("writing the experiment outputs: {e}"));
            }
        }
    }
    match outputs.finish(scene, st, stats, systems, wall, threads, error.clone()) {
        Ok(summary) => (Some(summary), error),
        Err(e) => (None, Some(error.unwrap_or(format!("writing outputs: {e}")))),
    }
}

/// Publishes the end of the run and, headless, ends the app.
fn conclude(
    status: &mut DemStatus,
    summary: Option<RunSummary>,
    error: Option<String>,
    control: &DemControl,
    exit: &mut MessageWriter<AppExit>,
) {
    status.summary = summary;
    status.error = error;
    status.writing_outputs = false;
    if control.exit_when_finished {
        exit.write(if status.error.is_some() { AppExit::error() } else { AppExit::Success });
    }
}

/// Takes the result of an end-of-run writer started off the frame thread, once it is done.
fn collect_run_end(
    mut rec: ResMut<DemRecorder>,
    mut status: ResMut<DemStatus>,
    control: Res<DemControl>,
    mut exit: MessageWriter<AppExit>,
) {
    if !rec.end_writer.as_ref().is_some_and(|h| h.is_finished()) {
        return;
    }
    let (summary, error) = match rec.end_writer.take().expect("checked above").join() {
        Ok(r) => r,
        Err(_) => (None, Some("the end-of-run writer panicked; the run's outputs are incomplete".to_string())),
    };
    conclude(&mut status, summary, error, &control, &mut exit);
}

/// Progress in thousandths of the simulated duration.
const PROGRESS_STEPS: u64 = 1000;

fn progress_bar() -> ProgressBar {
    let bar = ProgressBar::new(PROGRESS_STEPS);
    let style = ProgressStyle::with_template("[{bar:30}] {msg}  ETA {eta}").expect("a valid template").progress_chars("#-");
    bar.set_style(style);
    bar
}

fn show_progress(bar: &ProgressBar, sim: &Simulation, clock: &DemClock, wall: f64, done: bool) {
    let st = &sim.state;
    let frac = (st.time / clock.end_time).clamp(0.0, 1.0);
    let rate = st.particles.len() as f64 * st.step as f64 / wall.max(1e-9);
    bar.set_position((frac * PROGRESS_STEPS as f64) as u64);
    bar.set_message(format!("step {} t = {:.4e} s  {:.3e} particle-steps/s", st.step, st.time, rate));
    if done {
        bar.finish();
    }
}

/// Everything a run of `scene` puts into an app: the simulation, its clock, its output
/// writers and, for a scene with stages, the experiment. [`headless_app`] inserts it into a
/// `MinimalPlugins` app; the lab inserts it into its window's app (and again on reset).
pub struct DemRun {
    sim: DemSimulation,
    clock: DemClock,
    recorder: DemRecorder,
    experiment: Option<(DemExperiment, DemExperimentFiles)>,
}

impl DemRun {
    /// Builds the simulation of `scene` and creates its outputs in `out`.
    pub fn new(scene: &Scene, out: &Path, threads: usize, progress: bool) -> Result<DemRun, RunError> {
        let (mut sim, plan) = scene.build_experiment(threads).map_err(RunError::Scene)?;
        // The energy guard checks each output interval against what it was given.
        sim.set_guard_window((scene.output_interval() / sim.state.dt).round() as u64);
        let outputs = RunOutputs::create(out, scene, &sim).map_err(|e| RunError::Io(out.into(), e))?;
        let experiment = match plan {
            Some(plan) => {
                let mut exp = Experiment::start(plan, &mut sim);
                let files = ExperimentFiles::create(out).map_err(|e| RunError::Io(out.into(), e))?;
                let mut files = DemExperimentFiles { files: Some(files), reference: None };
                files.keep_reference(&mut exp, &sim).map_err(|e| RunError::Io(out.into(), std::io::Error::other(e)))?;
                Some((DemExperiment(exp), files))
            }
            None => None,
        };
        Ok(DemRun {
            sim: DemSimulation(sim),
            clock: DemClock {
                end_time: scene.duration(),
                output_interval: scene.output_interval(),
                next_output: 0.0,
                last_output_step: None,
                auto_step: scene.file.time_step.auto_safety(),
                budget: 0,
            },
            recorder: DemRecorder {
                scene: scene.clone(),
                dir: out.into(),
                outputs: Some(outputs),
                threads,
                started: Instant::now(),
                progress: progress.then(|| (progress_bar(), Instant::now())),
                end_writer: None,
            },
            experiment,
        })
    }

    /// Inserts the run into `app` (which has [`DemPlugin`]), replacing a previous run's
    /// resources, and resets [`DemStatus`].
    pub fn insert_into(self, world: &mut World) {
        world.insert_resource(self.sim);
        world.insert_resource(self.clock);
        world.insert_resource(self.recorder);
        world.insert_resource(DemStatus::default());
        match self.experiment {
            Some((e, files)) => {
                world.insert_resource(e);
                world.insert_resource(files);
            }
            None => {
                world.remove_resource::<DemExperiment>();
                world.remove_resource::<DemExperimentFiles>();
            }
        }
    }
}

/// Builds the headless app for `scene`, writing into `out`. More plugins (the recording) may
/// be added; then [`finish_plugins`] (or [`run_to_end`]) readies it, and each `app.update()`
/// runs one tick; `DemStatus::finished` says when the run is over.
pub fn headless_app(scene: &Scene, out: &Path, threads: usize, progress: bool) -> Result<App, RunError> {
    let run = DemRun::new(scene, out, threads, progress)?;
    let tick = Duration::from_millis(10);
    let mut app = App::new();
    app.add_plugins(MinimalPlugins)
        .insert_resource(Time::<Fixed>::from_duration(tick))
        .insert_resource(TimeUpdateStrategy::ManualDuration(tick))
        .add_plugins(DemPlugin);
    run.insert_into(app.world_mut());
    Ok(app)
}

/// Why a run could not start.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Scene(SceneError),
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
}

/// Runs `scene` headless to its end and returns the summary (which carries the error if the
/// run stopped early; its outputs are complete up to that step).
pub fn run_scene(scene: &Scene, out: &Path, threads: usize, progress: bool) -> Result<RunSummary, RunError> {
    run_to_end(headless_app(scene, out, threads, progress)?, out)
}

/// Completes plugin set-up (`App::finish`, `App::cleanup`) once all plugins are added.
pub fn finish_plugins(app: &mut App) {
    if app.plugins_state() != bevy::app::PluginsState::Cleaned {
        app.finish();
        app.cleanup();
    }
}

/// Updates `app` until the run is finished and returns its summary.
pub fn run_to_end(mut app: App, out: &Path) -> Result<RunSummary, RunError> {
    finish_plugins(&mut app);
    loop {
        app.update();
        let status = app.world().resource::<DemStatus>();
        if status.finished {
            return match &status.summary {
                Some(s) => Ok(s.clone()),
                None => Err(RunError::Io(out.into(), std::io::Error::other(status.error.clone().unwrap_or_default()))),
            };
        }
    }
}

/// Saved states of a run: `states/state_<step>.json` (the whole [`crate::dem::SimState`],
/// exact floats) at every k-th output row and at the end. Later commands (`shearlab
/// homogenise`) read them back; a resumed run could start from one.
#[derive(Resource, Debug, Clone)]
pub struct StateSnapshots {
    /// The run directory (the states go into its `states/`).
    pub dir: PathBuf,
    pub every: u64,
    rows: u64,
    last_step: Option<u64>,
}

/// Saves states into `<out>/states/` every `every` output rows (see [`StateSnapshots`]).
pub fn save_states(app: &mut App, out: &Path, every: u64) {
    app.insert_resource(StateSnapshots { dir: out.into(), every: every.max(1), rows: 0, last_step: None })
        .add_systems(FixedUpdate, write_state_snapshot.in_set(DemSystems::Output).before(write_outputs));
}

fn write_state_snapshot(sim: Res<DemSimulation>, clock: Res<DemClock>, mut snaps: ResMut<StateSnapshots>, mut status: ResMut<DemStatus>) {
    let sim = &sim.0;
    let due = clock.due(sim) || clock.at_end(sim) || status.error.is_some();
    if !due || snaps.last_step == Some(sim.state.step) || status.finished {
        return;
    }
    snaps.last_step = Some(sim.state.step);
    let take = snaps.rows.is_multiple_of(snaps.every) || clock.at_end(sim) || status.error.is_some();
    snaps.rows += 1;
    if !take {
        return;
    }
    if let Err(e) = write_state(&snaps.dir, &sim.state) {
        status.error.get_or_insert(format!("saving the state at step {}: {e}", sim.state.step));
    }
}
