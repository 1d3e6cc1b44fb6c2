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
//! | 5 | [`DemSystems::Checkpoint`] | `write_checkpoint` | with [`Checkpointing`]: writes `checkpoint.json` when due and when an interrupt (SIGINT, SIGTERM) arrived, then ends the run ([`crate::io::checkpoint`]) |
//!
//! A render plugin orders its systems after `DemSystems::WriteBack` and reads
//! `DemSimulation` (state) and `DemStatus`. Headless, each `app.update()` runs one tick: the
//! runner sets `TimeUpdateStrategy::ManualDuration` to the fixed timestep. Results do not
//! depend on how steps fall into ticks: outputs are taken at fixed simulated times.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use bevy::app::AppExit;
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use indicatif::{ProgressBar, ProgressStyle};

use crate::dem::sim::{StepStats, SystemChoice};
use crate::dem::{SimState, Simulation};
use crate::io::checkpoint::{
    CHECKPOINT_FORMAT, Checkpoint, CheckpointEvery, ClockCheckpoint, RecordingCheckpoint, SnapshotsCheckpoint, find_stream,
};
use crate::io::experiment_files::ExperimentFiles;
use crate::io::run_files::{RunOutputs, RunSummary, refuse_used_run_dir, state_step, write_state};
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
    /// Write a checkpoint when due or interrupted ([`Checkpointing`]).
    Checkpoint,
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
    /// Set (by a signal handler, [`install_interrupt_handler`], or a test) to stop the run at
    /// the next step boundary: with [`Checkpointing`] the run writes a checkpoint and its
    /// outputs and ends "interrupted"; without, the flag is ignored. Checked every
    /// [`DEADLINE_CHECK_STEPS`] steps.
    pub interrupt: Option<&'static AtomicBool>,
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
            interrupt: None,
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
    /// An interrupt arrived ([`DemControl::interrupt`]); the checkpoint comes at the end of this tick.
    pub interrupt_pending: bool,
    /// The run was interrupted and its checkpoint written: what the summary says, with how to resume.
    pub interrupted: Option<String>,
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
    fn checkpoint(&self) -> ClockCheckpoint {
        ClockCheckpoint {
            end_time: self.end_time,
            output_interval: self.output_interval,
            next_output: self.next_output,
            last_output_step: self.last_output_step,
            auto_step: self.auto_step,
        }
    }

    fn resume(c: ClockCheckpoint) -> Self {
        DemClock {
            end_time: c.end_time,
            output_interval: c.output_interval,
            next_output: c.next_output,
            last_output_step: c.last_output_step,
            auto_step: c.auto_step,
            budget: 0,
        }
    }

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
            .configure_sets(
                FixedUpdate,
                (DemSystems::SyncIn, DemSystems::Step, DemSystems::WriteBack, DemSystems::Output, DemSystems::Checkpoint).chain(),
            )
            .add_systems(
                FixedUpdate,
                (
                    apply_controls.in_set(DemSystems::SyncIn),
                    advance_simulation.in_set(DemSystems::Step),
                    publish_status.in_set(DemSystems::WriteBack),
                    (write_outputs, collect_run_end).chain().in_set(DemSystems::Output),
                    write_checkpoint.in_set(DemSystems::Checkpoint),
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
    checkpointing: Option<Res<Checkpointing>>,
) {
    if status.finished || status.error.is_some() || status.interrupted.is_some() || status.interrupt_pending {
        return;
    }
    let sim = &mut sim.0;
    let started = Instant::now();
    let interrupt = control.interrupt.as_ref().filter(|_| checkpointing.is_some());
    for k in 0..clock.budget {
        if clock.due(sim) || clock.at_end(sim) {
            break;
        }
        if k % DEADLINE_CHECK_STEPS == 0 && interrupt.is_some_and(|f| f.load(Ordering::SeqCst)) {
            status.interrupt_pending = true;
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
        sim.check_step_against_running_limit(clock.auto_step);
        if let Some(exp) = experiment.as_mut() {
            exp.0.after_step_with_auto_step(sim, clock.output_interval, clock.auto_step);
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
    let ending = clock.at_end(sim) || status.error.is_some() || status.interrupted.is_some();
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
                && let Err(e) = files.record(&row, &sim.state)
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
        let interrupted = status.interrupted.is_some();
        let error = status.error.clone().or(status.interrupted.clone());
        if control.end_outputs_off_thread {
            // The band analysis and the charts take seconds on a large specimen: a window
            // must not stall on them. The writer owns copies of what it reads.
            let (scene, st, stats) = (rec.scene.clone(), sim.state.clone(), sim.stats().clone());
            let systems = sim.system_choices(threads);
            let files = files.zip(exp.cloned());
            rec.end_writer = Some(std::thread::spawn(move || {
                let (files, exp) = files.map_or((None, None), |(f, e)| (Some(f), Some(e)));
                write_run_end(outputs, files.zip(exp.as_ref()), &scene, &st, &stats, systems, (wall, threads), error, interrupted)
            }));
            status.writing_outputs = true;
        } else {
            let systems = sim.system_choices(threads);
            let (summary, error) =
                write_run_end(outputs, files.zip(exp), &rec.scene, &sim.state, sim.stats(), systems, (wall, threads), error, interrupted);
            conclude(&mut status, summary, error, &control, &mut exit);
        }
    }
}

/// What the end of a run writes: the experiment's files (charts, band analysis,
/// `experiment.json`), then the streams' renames and `summary.json`. Returns the summary and
/// the run's error, if any (the one it ended with, or the first write that failed; an
/// interrupted run's says how to resume).
#[allow(clippy::too_many_arguments)]
fn write_run_end(
    mut outputs: RunOutputs,
    experiment: Option<(ExperimentFiles, &Experiment)>,
    scene: &Scene,
    st: &SimState,
    stats: &StepStats,
    systems: Vec<SystemChoice>,
    (wall, threads): (f64, usize),
    mut error: Option<String>,
    interrupted: bool,
) -> (Option<RunSummary>, Option<String>) {
    if let Some((files, exp)) = experiment {
        match files.finish(exp, st, error.as_deref()) {
            Ok(files) => outputs.add_outputs(files),
            Err(e) => {
                error.get_or_insert(format!("writing the experiment outputs: {e}"));
            }
        }
    }
    match outputs.finish(scene, st, stats, systems, wall, threads, error.clone(), interrupted) {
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
    /// A folder holding another run's outputs is refused ([`refuse_used_run_dir`]: a caller
    /// that means to replace them clears it first, [`crate::io::run_files::claim_run_dir`]),
    /// so two runs' files are never mixed.
    pub fn new(scene: &Scene, out: &Path, threads: usize, progress: bool) -> Result<DemRun, RunError> {
        refuse_used_run_dir(out).map_err(RunError::UsedFolder)?;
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
    Ok(headless_app_of(DemRun::new(scene, out, threads, progress)?))
}

/// The headless app of `run`.
fn headless_app_of(run: DemRun) -> App {
    let tick = Duration::from_millis(10);
    let mut app = App::new();
    app.add_plugins(MinimalPlugins)
        .insert_resource(Time::<Fixed>::from_duration(tick))
        .insert_resource(TimeUpdateStrategy::ManualDuration(tick))
        .add_plugins(DemPlugin);
    run.insert_into(app.world_mut());
    app
}

/// Why a run could not start.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Scene(SceneError),
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// A run that cannot be resumed, and why (the message names the file).
    #[error("{0}")]
    Resume(String),
    /// The output folder holds another run's outputs.
    #[error("{0}")]
    UsedFolder(String),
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
    add_snapshots(app, StateSnapshots { dir: out.into(), every: every.max(1), rows: 0, last_step: None });
}

fn add_snapshots(app: &mut App, snapshots: StateSnapshots) {
    app.insert_resource(snapshots).add_systems(FixedUpdate, write_state_snapshot.in_set(DemSystems::Output).before(write_outputs));
}

impl StateSnapshots {
    fn checkpoint(&self) -> SnapshotsCheckpoint {
        SnapshotsCheckpoint { every: self.every, rows: self.rows, last_step: self.last_step }
    }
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

/// Checkpoints of a headless run ([`crate::io::checkpoint`]): `checkpoint.json` in the run
/// folder at the first output row at or after every `every` (if given), and whenever
/// [`DemControl::interrupt`] is raised, after which the run ends "interrupted". Checkpoints
/// come at the end of a tick ([`DemSystems::Checkpoint`]), after every output of the tick.
#[derive(Resource, Debug, Clone)]
pub struct Checkpointing {
    pub every: Option<CheckpointEvery>,
    /// The next due point (s or steps).
    next_due: f64,
    last_step: Option<u64>,
    /// Checkpoints written by this process.
    pub written: u64,
}

impl Checkpointing {
    /// Checkpoints every `every` (none: only on an interrupt), the first at the first output row.
    pub fn new(every: Option<CheckpointEvery>) -> Self {
        Checkpointing { every, next_due: 0.0, last_step: None, written: 0 }
    }
}

/// The recording's cursor, published by the recording plugin at every frame so a checkpoint
/// can hold it (the recording is an optional adapter; the runner does not depend on it).
#[derive(Resource, Debug, Clone, Default)]
pub struct RecordingCursor(pub Option<RecordingCheckpoint>);

/// Adds checkpoints ([`Checkpointing`]) to a headless app.
pub fn checkpoint_every(app: &mut App, every: Option<CheckpointEvery>) {
    app.insert_resource(Checkpointing::new(every));
}

/// Raised by the signal handler of [`install_interrupt_handler`].
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Installs a handler of SIGINT, SIGTERM and SIGHUP (Ctrl-C, a cluster's wall-clock limit, a
/// closed terminal) that raises the returned flag; put it into [`DemControl::interrupt`]. A
/// signal the process was started ignoring (`nohup`, a background job's SIGINT) stays ignored,
/// as the shell meant. A second signal ends the process at once (exit status 130): the last
/// checkpoint is whole, being written atomically. Returns the flag and the signals handled.
#[cfg(unix)]
pub fn install_interrupt_handler() -> (&'static AtomicBool, Vec<&'static str>) {
    extern "C" fn on_signal(_: libc::c_int) {
        // Only async-signal-safe calls here: an atomic swap, write(2), _exit(2).
        let second = INTERRUPTED.swap(true, Ordering::SeqCst);
        let msg: &[u8] = if second {
            b"\nsecond interrupt: stopping now; resume from the last checkpoint\n"
        } else {
            b"\ninterrupt: writing a checkpoint and the outputs so far (interrupt again to stop at once)\n"
        };
        // SAFETY: write(2) and _exit(2) are async-signal-safe; `msg` is a static byte string.
        unsafe {
            libc::write(libc::STDERR_FILENO, msg.as_ptr().cast(), msg.len());
            if second {
                libc::_exit(130);
            }
        }
    }
    let mut handled = vec![];
    for (signal, name) in [(libc::SIGINT, "SIGINT"), (libc::SIGTERM, "SIGTERM"), (libc::SIGHUP, "SIGHUP")] {
        // SAFETY: sigaction with a zeroed, then filled struct; the handler only touches an
        // atomic and async-signal-safe calls.
        unsafe {
            let mut old: libc::sigaction = std::mem::zeroed();
            if libc::sigaction(signal, std::ptr::null(), &mut old) != 0 || old.sa_sigaction == libc::SIG_IGN {
                continue;
            }
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as *const () as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            if libc::sigaction(signal, &action, std::ptr::null_mut()) == 0 {
                handled.push(name);
            }
        }
    }
    (&INTERRUPTED, handled)
}

/// No signals are handled off Unix: a run stops where it is killed and resumes from its
/// last periodic checkpoint.
#[cfg(not(unix))]
pub fn install_interrupt_handler() -> (&'static AtomicBool, Vec<&'static str>) {
    (&INTERRUPTED, vec![])
}

#[allow(clippy::too_many_arguments)]
fn write_checkpoint(
    cp: Option<ResMut<Checkpointing>>,
    sim: Res<DemSimulation>,
    clock: Res<DemClock>,
    mut rec: ResMut<DemRecorder>,
    mut status: ResMut<DemStatus>,
    experiment: Option<Res<DemExperiment>>,
    mut experiment_files: Option<ResMut<DemExperimentFiles>>,
    snapshots: Option<Res<StateSnapshots>>,
    recording: Option<Res<RecordingCursor>>,
) {
    let Some(mut cp) = cp else { return };
    let sim = &sim.0;
    let st = &sim.state;
    if status.finished || rec.outputs.is_none() || status.error.is_some() {
        return;
    }
    if cp.last_step == Some(st.step) {
        // The checkpoint on disk is this step's (written at the end of the last tick, or the
        // one this run resumed from), and nothing was written since: an interrupt that came
        // before the next step needs no other.
        if status.interrupt_pending {
            status.interrupted = Some(interrupted_message(st, &rec.dir));
        }
        return;
    }
    let at_row = clock.last_output_step == Some(st.step) && !clock.at_end(sim);
    let due = at_row && cp.every.is_some_and(|e| e.due(cp.next_due, st.step, st.time, st.dt));
    if !(due || status.interrupt_pending) {
        return;
    }
    if let Some(e) = cp.every
        && at_row
    {
        cp.next_due = e.advance(cp.next_due, st.step, st.time, st.dt);
    }
    cp.last_step = Some(st.step);
    let reason = if status.interrupt_pending { "interrupt" } else { "interval" };
    let written = (|| -> Result<PathBuf, String> {
        let dir = rec.dir.clone();
        let outputs = rec.outputs.as_mut().expect("checked above").checkpoint().map_err(|e| format!("flushing the outputs: {e}"))?;
        let experiment = match (experiment.as_ref(), experiment_files.as_mut().and_then(|f| f.files.as_mut())) {
            (Some(exp), Some(files)) => Some(files.checkpoint(&exp.0).map_err(|e| format!("flushing experiment.csv: {e}"))?),
            _ => None,
        };
        let checkpoint = Checkpoint {
            format: CHECKPOINT_FORMAT,
            shearlab_version: env!("CARGO_PKG_VERSION").into(),
            scene_path: rec.scene.path.clone(),
            scene_text: rec.scene.text.clone(),
            threads: rec.threads,
            wall_seconds: rec.started.elapsed().as_secs_f64(),
            reason: reason.into(),
            state: st.clone(),
            sim: sim.checkpoint(),
            clock: clock.checkpoint(),
            outputs,
            experiment,
            snapshots: snapshots.map(|s| s.checkpoint()),
            recording: recording.and_then(|r| r.0.clone()),
            every: cp.every,
            next_due: cp.next_due,
        };
        checkpoint.write(&dir).map_err(|e| format!("{}: {e}", dir.join(crate::io::checkpoint::CHECKPOINT_FILE).display()))
    })();
    match written {
        Ok(_) => {
            cp.written += 1;
            if status.interrupt_pending {
                status.interrupted = Some(interrupted_message(st, &rec.dir));
            }
        }
        Err(e) => {
            status.error.get_or_insert(format!("writing the checkpoint at step {}: {e}", st.step));
        }
    }
}

/// What an interrupted run's summary says: where it stopped and how to go on.
fn interrupted_message(st: &SimState, dir: &Path) -> String {
    format!("interrupted at step {} (t = {:e} s); checkpoint written: continue with `shearlab resume {}`", st.step, st.time, dir.display())
}

/// What a resumed run keeps beside the app: the scene, and the recording's cursor (the
/// caller reattaches the recording, [`crate::app::recording`]).
pub struct Resumed {
    pub scene: Scene,
    /// The step the run resumes at.
    pub step: u64,
    pub recording: Option<RecordingCheckpoint>,
}

impl DemRun {
    /// The run of the checkpoint in `dir` ([`Checkpoint::read`]), its streams reopened at
    /// their recorded lengths; `threads` overrides the run's (results do not depend on it).
    /// The interrupted run's `summary.json` and any state saved after the checkpoint's step
    /// (by a run killed later) are removed: the resumed run writes them again.
    pub fn resume(
        dir: &Path,
        threads: Option<usize>,
        progress: bool,
    ) -> Result<(DemRun, Checkpointing, Option<StateSnapshots>, Resumed), RunError> {
        let cp = Checkpoint::read(dir).map_err(RunError::Resume)?;
        let summary = dir.join("summary.json");
        if let Ok(text) = std::fs::read_to_string(&summary)
            && let Ok(s) = serde_json::from_str::<RunSummary>(&text)
            && s.status == "completed"
        {
            return Err(RunError::Resume(format!("{}: the run completed; there is nothing to resume", summary.display())));
        }
        let scene = Scene::parse(&cp.scene_path, cp.scene_text).map_err(RunError::Scene)?;
        let threads = threads.unwrap_or(cp.threads);
        let step = cp.state.step;
        let shown = dir.join(crate::io::checkpoint::CHECKPOINT_FILE).display().to_string();
        let sim = Simulation::resume(cp.state, cp.sim, threads).map_err(|e| RunError::Resume(format!("{shown}: state: {e}")))?;
        if scene.file.stages.is_empty() == cp.experiment.is_some() {
            return Err(RunError::Resume(format!("{shown}: experiment: the checkpoint's experiment does not match the scene's stages")));
        }
        // Everything is checked before the first stream is cut: a resume that fails leaves the
        // folder as the interrupted run left it.
        let resumed_err = |e: String| RunError::Resume(format!("{shown}: {e}"));
        let reference = match &cp.experiment {
            Some(ec) => ExperimentFiles::resumable(dir, ec, &sim.state).map_err(resumed_err)?,
            None => None,
        };
        for mark in cp.outputs.streams.iter().chain(cp.experiment.iter().map(|e| &e.csv)) {
            find_stream(dir, mark).map_err(|e| resumed_err(e.to_string()))?;
        }
        let outputs = RunOutputs::resume(dir, &scene, cp.outputs).map_err(|e| resumed_err(e.to_string()))?;
        let experiment = match cp.experiment {
            Some(ec) => {
                let (files, exp) = ExperimentFiles::resume(dir, ec, reference.clone()).map_err(resumed_err)?;
                Some((DemExperiment(exp), DemExperimentFiles { files: Some(files), reference }))
            }
            None => None,
        };
        remove_after(dir, step).map_err(|e| RunError::Io(dir.into(), e))?;
        let started = Instant::now().checked_sub(Duration::from_secs_f64(cp.wall_seconds.max(0.0))).unwrap_or_else(Instant::now);
        let run = DemRun {
            sim: DemSimulation(sim),
            clock: DemClock::resume(cp.clock),
            recorder: DemRecorder {
                scene: scene.clone(),
                dir: dir.into(),
                outputs: Some(outputs),
                threads,
                started,
                progress: progress.then(|| (progress_bar(), Instant::now())),
                end_writer: None,
            },
            experiment,
        };
        let checkpointing = Checkpointing { every: cp.every, next_due: cp.next_due, last_step: Some(step), written: 0 };
        let snapshots =
            cp.snapshots.map(|s| StateSnapshots { dir: dir.into(), every: s.every.max(1), rows: s.rows, last_step: s.last_step });
        Ok((run, checkpointing, snapshots, Resumed { scene, step, recording: cp.recording }))
    }
}

/// Removes what a run interrupted at `step` wrote that its resumption writes again: the
/// summary, and states saved after `step` (with their temporary files).
fn remove_after(dir: &Path, step: u64) -> std::io::Result<()> {
    match std::fs::remove_file(dir.join("summary.json")) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
        _ => {}
    }
    let Ok(entries) = std::fs::read_dir(dir.join("states")) else { return Ok(()) };
    for entry in entries {
        let entry = entry?;
        let Ok(name) = entry.file_name().into_string() else { continue };
        let (base, tmp) = match name.strip_suffix(".tmp") {
            Some(b) => (b, true),
            None => (name.as_str(), false),
        };
        if state_step(base).is_some_and(|s| s > step || tmp) {
            std::fs::remove_file(entry.path())?;
        }
    }
    Ok(())
}

/// The headless app that resumes the run in `dir` from its checkpoint ([`DemRun::resume`]),
/// with its checkpoints and saved states going on as before. The caller reattaches a
/// recording from [`Resumed::recording`] and sets [`DemControl::interrupt`].
pub fn resume_app(dir: &Path, threads: Option<usize>, progress: bool) -> Result<(App, Resumed), RunError> {
    let (run, checkpointing, snapshots, resumed) = DemRun::resume(dir, threads, progress)?;
    let mut app = headless_app_of(run);
    app.insert_resource(checkpointing);
    if let Some(s) = snapshots {
        add_snapshots(&mut app, s);
    }
    Ok((app, resumed))
}
