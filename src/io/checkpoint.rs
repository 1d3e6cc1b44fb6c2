//! Checkpoints: `checkpoint.json` in a run folder holds everything a run needs to go on from
//! one step as if it had never stopped (issue #16): the simulation state and what the
//! simulation holds beside it ([`SimCheckpoint`]), the output clock, the byte length of every
//! stream at that step, the experiment with its stage, servo and reference, and the cursors of
//! the saved states and the recording. `shearlab run --checkpoint-every` writes it, atomically
//! (the previous checkpoint stays whole until the new one is renamed over it), and so does a
//! run stopped by SIGINT or SIGTERM; `shearlab resume <run dir>` truncates every stream to its
//! recorded length and continues, appending. The result is the uninterrupted run's, byte for
//! byte (wall times aside).

use std::fs::OpenOptions;
use std::io;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::dem::SimState;
use crate::dem::sim::SimCheckpoint;
use crate::dem::timestep::{CriticalStep, StepLimit};
use crate::io::atomic::write_atomic;
use crate::lab::experiment::{Experiment, Measurement};

/// The checkpoint's file name in a run folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";

/// The format of [`Checkpoint`]; a checkpoint of another format is refused. 2 (2026-12-24):
/// the contacts' rolling and implicit-dashpot histories moved out of `ContactState`.
pub const CHECKPOINT_FORMAT: u32 = 2;

/// How far one output stream (a CSV file) had been written: its file name in the run folder
/// and its length in bytes (flushed and synced when the checkpoint was taken).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamMark {
    pub file: String,
    pub bytes: u64,
}

/// The output clock of the runner (s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockCheckpoint {
    pub end_time: f64,
    pub output_interval: f64,
    pub next_output: f64,
    pub last_output_step: Option<u64>,
    /// `time_step: Auto(safety)`.
    pub auto_step: Option<f64>,
}

/// What the run's writers ([`crate::io::run_files::RunOutputs`]) hold in memory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputsCheckpoint {
    pub streams: Vec<StreamMark>,
    pub traced: Vec<usize>,
    /// The contact traces' rows so far (for the charts at the end).
    pub contact_rows: Vec<Vec<[f64; 9]>>,
    /// The critical steps at the start, s.
    pub critical: CriticalStep,
    pub running_min: Option<StepLimit>,
    pub time_step_warning: Option<String>,
    /// The largest Δt / running critical step met so far and its step (absent in older
    /// checkpoints: then counted from the resume on).
    #[serde(default)]
    pub largest_ratio: Option<(f64, u64)>,
    pub wall_names: Vec<String>,
    pub extra: Vec<String>,
}

/// An experiment's progress and its files' ([`crate::io::experiment_files::ExperimentFiles`]).
#[derive(Clone, Serialize, Deserialize)]
pub struct ExperimentCheckpoint {
    pub experiment: Experiment,
    pub csv: StreamMark,
    /// The loading-stage rows so far.
    pub curves: Vec<Measurement>,
    /// The step of the saved reference state (`states/state_<step>.json`), once loading began.
    pub reference_step: Option<u64>,
}

/// The saved-state cursor (`--save-states K`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SnapshotsCheckpoint {
    pub every: u64,
    pub rows: u64,
    pub last_step: Option<u64>,
}

/// The recording's cursor (`--rrd`): a resumed run records into a new file beside the first
/// ([`RecordingCheckpoint::continuation`]) under the same recording id, so the viewer opens
/// both files as one recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingCheckpoint {
    /// The first file of the recording, as given to `--rrd`.
    pub file: PathBuf,
    pub recording_id: String,
    pub every: u64,
    pub contact_every: u64,
    /// The `--color-by` field's name.
    pub color_by: String,
    pub frames: u64,
    pub rows_seen: u64,
    pub last_step: Option<u64>,
    pub breaks_logged: usize,
}

impl RecordingCheckpoint {
    /// The file a run resumed at `step` records into: `<stem>.resumed_<step>.rrd` beside the first.
    pub fn continuation(&self, step: u64) -> PathBuf {
        let stem = self.file.file_stem().map_or("recording".into(), |s| s.to_string_lossy().into_owned());
        self.file.with_file_name(format!("{stem}.resumed_{step:010}.rrd"))
    }
}

/// How often a run writes its checkpoint (`--checkpoint-every`): at the first output row at or
/// after every multiple of a simulated time or of a step count.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum CheckpointEvery {
    /// Simulated seconds, s.
    Seconds(f64),
    Steps(u64),
}

impl std::str::FromStr for CheckpointEvery {
    type Err = String;

    /// `0.01` (simulated seconds) or `20000steps`.
    fn from_str(text: &str) -> Result<Self, String> {
        let t = text.trim();
        if let Some(n) = t.strip_suffix("steps").or_else(|| t.strip_suffix("step")) {
            return match n.trim().parse::<u64>() {
                Ok(k) if k > 0 => Ok(CheckpointEvery::Steps(k)),
                _ => Err(format!("{text}: the step count must be a whole number of at least 1, e.g. 20000steps")),
            };
        }
        match t.parse::<f64>() {
            Ok(s) if s.is_finite() && s > 0.0 => Ok(CheckpointEvery::Seconds(s)),
            _ => Err(format!("{text}: give simulated seconds (e.g. 0.01) or a step count (e.g. 20000steps)")),
        }
    }
}

impl CheckpointEvery {
    /// Whether a checkpoint is due at `step`, `time` (s) with the step `dt` (s), given the next
    /// due point `next` (s or steps).
    pub fn due(&self, next: f64, step: u64, time: f64, dt: f64) -> bool {
        match self {
            CheckpointEvery::Seconds(_) => time >= next - 0.5 * dt,
            CheckpointEvery::Steps(_) => step as f64 >= next,
        }
    }

    /// The next due point after one at `step`, `time`, starting from `next`.
    pub fn advance(&self, mut next: f64, step: u64, time: f64, dt: f64) -> f64 {
        let by = match self {
            CheckpointEvery::Seconds(s) => *s,
            CheckpointEvery::Steps(k) => *k as f64,
        };
        while self.due(next, step, time, dt) {
            next += by;
        }
        next
    }
}

/// Everything a run needs to go on (see the module documentation).
#[derive(Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    pub format: u32,
    pub shearlab_version: String,
    /// The scene as it was read when the run started: a resumed run does not see later edits
    /// of the file.
    pub scene_path: PathBuf,
    pub scene_text: String,
    pub threads: usize,
    /// Wall-clock seconds the run had taken.
    pub wall_seconds: f64,
    /// Why this checkpoint was written: `interval` (`--checkpoint-every`) or `interrupt` (a signal).
    pub reason: String,
    pub state: SimState,
    pub sim: SimCheckpoint,
    pub clock: ClockCheckpoint,
    pub outputs: OutputsCheckpoint,
    pub experiment: Option<ExperimentCheckpoint>,
    pub snapshots: Option<SnapshotsCheckpoint>,
    pub recording: Option<RecordingCheckpoint>,
    /// The checkpoints' cadence and the next due point (s or steps).
    pub every: Option<CheckpointEvery>,
    pub next_due: f64,
}

impl Checkpoint {
    /// Writes `dir/checkpoint.json` atomically, after reading the text back: a checkpoint that
    /// would not resume (a non-finite number, which JSON cannot hold) is an error now, not at
    /// the resume.
    pub fn write(&self, dir: &Path) -> io::Result<PathBuf> {
        let path = dir.join(CHECKPOINT_FILE);
        let json = serde_json::to_vec(self).map_err(io::Error::other)?;
        if let Err(e) = serde_json::from_slice::<Checkpoint>(&json) {
            return Err(io::Error::other(format!("the checkpoint at step {} does not read back: {e}", self.state.step)));
        }
        write_atomic(&path, &json)?;
        Ok(path)
    }

    /// Reads `dir/checkpoint.json`; errors name the file and what is wrong with it.
    pub fn read(dir: &Path) -> Result<Checkpoint, String> {
        let path = dir.join(CHECKPOINT_FILE);
        let text = std::fs::read(&path).map_err(|e| {
            if e.kind() == io::ErrorKind::NotFound {
                format!("{}: no checkpoint (run with --checkpoint-every, or stop a run with Ctrl-C, to write one)", path.display())
            } else {
                format!("{}: {e}", path.display())
            }
        })?;
        let c: Checkpoint = serde_json::from_slice(&text).map_err(|e| format!("{}: not a shearlab checkpoint: {e}", path.display()))?;
        if c.format != CHECKPOINT_FORMAT {
            return Err(format!("{}: format: {} (this shearlab reads format {CHECKPOINT_FORMAT})", path.display(), c.format));
        }
        c.check().map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(c)
    }

    /// What [`Checkpoint::read`] checks beyond the format: values the runner's loops and
    /// indices depend on (the state itself is checked by [`crate::dem::Simulation::resume`],
    /// the experiment by [`Experiment::check_against`]). Errors name the field.
    fn check(&self) -> Result<(), String> {
        let streams = self.outputs.streams.iter().chain(self.experiment.iter().map(|e| &e.csv));
        if let Some(s) = streams.into_iter().find(|s| s.file.contains(['/', '\\']) || s.file.starts_with('.')) {
            return Err(format!("outputs.streams: {} lies outside the run folder", s.file));
        }
        let k = &self.clock;
        if !(k.output_interval.is_finite() && k.output_interval > 0.0) {
            return Err(format!("clock.output_interval: {} s must be positive and finite", k.output_interval));
        }
        if !(k.end_time.is_finite() && k.next_output.is_finite()) {
            return Err(format!("clock: end {} s and next output {} s must be finite", k.end_time, k.next_output));
        }
        if k.auto_step.is_some_and(|a| !(a > 0.0 && a <= 1.0)) {
            return Err(format!("clock.auto_step: {:?} must lie in (0, 1]", k.auto_step));
        }
        match self.every {
            Some(CheckpointEvery::Seconds(t)) if !(t.is_finite() && t > 0.0) => {
                return Err(format!("every: {t} s must be positive and finite"));
            }
            Some(CheckpointEvery::Steps(0)) => return Err("every: 0 steps".into()),
            _ => {}
        }
        if !self.next_due.is_finite() {
            return Err(format!("next_due: {}", self.next_due));
        }
        let n = self.state.particles.len();
        if let Some(&i) = self.outputs.traced.iter().find(|&&i| i >= n) {
            return Err(format!("outputs.traced: grain {i} of {n}"));
        }
        if !(1..=crate::dem::sim::MAX_THREADS).contains(&self.threads) {
            return Err(format!("threads: {}", self.threads));
        }
        Ok(())
    }
}

/// The file of the stream `dir/<mark.file>`: its `.partial` name (a run that was killed) or
/// its final name (a run that stopped cleanly and renamed it), holding at least the recorded
/// length. Missing or shorter is an error: rows the checkpoint counts on are gone. Changes
/// nothing, so a resume can check every stream before it cuts any.
pub fn find_stream(dir: &Path, mark: &StreamMark) -> io::Result<PathBuf> {
    let path = dir.join(&mark.file);
    let partial = partial_name(&path);
    let found = if partial.exists() {
        partial
    } else if path.exists() {
        path
    } else {
        return Err(io::Error::new(io::ErrorKind::NotFound, format!("{}: the stream to resume is missing", path.display())));
    };
    let len = std::fs::metadata(&found)?.len();
    if len < mark.bytes {
        return Err(io::Error::other(format!(
            "{}: {len} bytes, shorter than the checkpoint's {} bytes: rows the checkpoint counts on are gone",
            found.display(),
            mark.bytes
        )));
    }
    Ok(found)
}

/// Readies the stream `dir/<mark.file>` for appending at `mark.bytes`: the file
/// ([`find_stream`]) is moved to its `.partial` name and cut to the recorded length. Returns
/// the stream's final name and the file, open for appending.
pub fn reopen_stream(dir: &Path, mark: &StreamMark) -> io::Result<(PathBuf, std::fs::File)> {
    let path = dir.join(&mark.file);
    let partial = partial_name(&path);
    if find_stream(dir, mark)? != partial {
        std::fs::rename(&path, &partial)?;
    }
    let file = OpenOptions::new().write(true).open(&partial)?;
    file.set_len(mark.bytes)?;
    file.sync_all()?;
    drop(file);
    let file = OpenOptions::new().append(true).open(&partial)?;
    Ok((path, file))
}

/// `<path>.partial` for `name.csv` (the stream's name while it is written): `name.csv.partial`.
pub fn partial_name(path: &Path) -> PathBuf {
    let mut p = path.as_os_str().to_owned();
    p.push(".partial");
    PathBuf::from(p)
}
