//! Run folders: `summary.json`, `timeseries.csv`, `trace.csv`, `contacts.csv`, charts and
//! saved states (the one naming of a state file, [`state_file`]).
//!
//! Every file is written atomically: streams go to `<name>.partial` and are renamed when
//! the run ends (also when it stops with an error, so nothing written so far is lost); whole
//! files are written to a temporary name, synced and renamed. The summary is written last and
//! says whether the run completed.

use std::fs::File;
use std::io::{self, BufWriter};
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::dem::sim::{StepStats, SystemChoice};
use crate::dem::timestep::{CriticalStep, StepLimit};
use crate::dem::{SimState, Simulation};
use crate::io::atomic::write_atomic;
use crate::io::chart::{Chart, Series};
use crate::io::checkpoint::{CHECKPOINT_FILE, OutputsCheckpoint, StreamMark, partial_name, reopen_stream};
use crate::io::scene::{ContactColumn, Scene, text_hash};

/// Columns of `trace.csv` (positions m, velocities m/s, angular velocities rad/s, forces N,
/// torques N·m).
pub const TRACE_COLUMNS: [&str; 17] = ["t", "id", "x", "y", "z", "vx", "vy", "vz", "wx", "wy", "wz", "fx", "fy", "fz", "tx", "ty", "tz"];

/// Numeric columns of `contacts.csv` after `t,trace,i,j` (SI units): overlap δ (m, negative
/// = gap), normal force f_n (N), |f_t| (N), |Σ v_t Δt| the relative tangential displacement
/// (m), |u_t| the tangential spring (m), |m| the rolling moment (N·m), |Σ Δϕ_r| the relative
/// rolling angle (rad), |ϕ_r| the rolling spring (rad); then the flags sliding and
/// rolling_plastic (0/1).
pub const CONTACT_COLUMNS: [&str; 9] = [
    "t",
    "overlap",
    "normal_force",
    "tangential_force",
    "tangential_displacement",
    "tangential_spring",
    "rolling_moment",
    "rolling_angle",
    "rolling_spring",
];

/// The file name of the state saved at `step` in the run directory `dir`:
/// `dir/states/state_<step:010>.json`. The one place that names a state file.
pub fn state_file(dir: &Path, step: u64) -> PathBuf {
    dir.join("states").join(format!("state_{step:010}.json"))
}

/// The step of a state file's name (`state_<step>.json`, as [`state_file`] names it).
pub fn state_step(file_name: &str) -> Option<u64> {
    file_name.strip_prefix("state_")?.strip_suffix(".json")?.parse().ok()
}

/// Saves `st` as `dir/states/state_<step>.json` ([`state_file`]; the folder is created),
/// atomically, with exact floats.
pub fn write_state(dir: &Path, st: &SimState) -> io::Result<PathBuf> {
    let path = state_file(dir, st.step);
    std::fs::create_dir_all(path.parent().expect("a state file is inside states/"))?;
    let json = serde_json::to_vec(st).map_err(io::Error::other)?;
    write_atomic(&path, &json)?;
    Ok(path)
}

/// Reads a saved state back and validates it ([`crate::dem::sim::validate_state`]): a state
/// that parses may still be one no simulation or analysis can use. Errors name the file.
pub fn read_state(path: &Path) -> Result<SimState, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    parse_state(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// A saved state's text parsed and validated ([`read_state`] without the file); the error
/// says which of the two failed.
pub fn parse_state(text: &str) -> Result<SimState, String> {
    let state: SimState = if text.contains("\"rolling_spring\"") {
        let mut value: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("not a shearlab state: {e}"))?;
        lift_legacy_histories(&mut value);
        serde_json::from_value(value).map_err(|e| format!("not a shearlab state: {e}"))?
    } else {
        serde_json::from_str(text).map_err(|e| format!("not a shearlab state: {e}"))?
    };
    // A state that parses may still be one no analysis can read (issue #16: a radius array one
    // short panicked `homogenise` and `band`).
    crate::dem::sim::validate_state(&state).map_err(|e| format!("not a valid state: {e}"))?;
    Ok(state)
}

/// States saved before 2026-12-24 kept every contact's rolling spring and implicit-dashpot
/// record inside its `state`; they now sit beside the pairs (`pair_rolling`, `pair_dashpot`)
/// and in each wall contact's `rolling` and `dashpot`. Moves them there, so an old run folder's
/// couple stresses (rolling moments) and dashpot forces read as they were written. Histories
/// that are zero for every pair (a scene without rolling resistance or implicit dashpots) are
/// dropped, as the engine keeps none.
fn lift_legacy_histories(value: &mut serde_json::Value) {
    use serde_json::{Value, json};
    let take = |state: &mut Value, key: &str| state.as_object_mut().and_then(|o| o.remove(key)).unwrap_or(Value::Null);
    let zero = json!([0.0, 0.0, 0.0]);
    let lift = |state: &mut Value| {
        let rolling = json!({
            "plastic": take(state, "rolling_plastic").as_bool().unwrap_or(false),
            "spring": Some(take(state, "rolling_spring")).filter(|v| !v.is_null()).unwrap_or(zero.clone()),
            "moment": Some(take(state, "rolling_moment")).filter(|v| !v.is_null()).unwrap_or(zero.clone()),
        });
        let dashpot = json!({
            "normal": Some(take(state, "normal")).filter(|v| !v.is_null()).unwrap_or(zero.clone()),
            "damping_coefficient": take(state, "damping_coefficient").as_f64().unwrap_or(0.0),
            "damper_force": take(state, "damper_force").as_f64().unwrap_or(0.0),
        });
        (rolling, dashpot)
    };
    let at_rest = |h: &Value| h.as_object().is_some_and(|o| o.values().all(|v| v == &json!(false) || v == &json!(0.0) || v == &zero));
    let Some(root) = value.as_object_mut() else { return };
    if let Some(Value::Array(walls)) = root.get_mut("wall_contacts") {
        for w in walls.iter_mut() {
            if let Some(state) = w.get_mut("state") {
                let (rolling, dashpot) = lift(state);
                w["rolling"] = rolling;
                w["dashpot"] = dashpot;
            }
        }
    }
    let (mut rolling, mut dashpot) = (vec![], vec![]);
    if let Some(Value::Array(pairs)) = root.get_mut("pairs") {
        for c in pairs.iter_mut() {
            if let Some(state) = c.get_mut("state") {
                let (r, d) = lift(state);
                rolling.push(r);
                dashpot.push(d);
            }
        }
    }
    if !rolling.iter().all(at_rest) {
        root.insert("pair_rolling".into(), Value::Array(rolling));
    }
    if !dashpot.iter().all(at_rest) {
        root.insert("pair_dashpot".into(), Value::Array(dashpot));
    }
}

/// Files a run writes into its folder under fixed names, besides those its `summary.json`
/// lists and its saved states: the run's own streams, an experiment's files and its band
/// analysis, the lab's edits.
pub const RUN_FILES: [&str; 19] = [
    "summary.json",
    "checkpoint.json",
    "timeseries.csv",
    "trace.csv",
    "contacts.csv",
    "experiment.csv",
    "experiment.json",
    "grains.csv",
    "bonds_broken.csv",
    "edits.csv",
    "stress_strain.png",
    "volumetric_strain.png",
    "broken_bonds.png",
    "band.json",
    "band_profile.csv",
    "polarisation.csv",
    "band_profile.png",
    "polarisation.png",
    "grains_rotation.png",
];

/// The outputs of an earlier run in `dir`: the files of [`RUN_FILES`] and those its summary
/// lists (plain names only), their `.partial` and `.tmp` leftovers, recordings (`*.rrd`) and
/// the saved states `states/state_<step>.json`. Other files are not a run's and are left
/// out. Sorted.
pub fn previous_run_outputs(dir: &Path) -> io::Result<Vec<PathBuf>> {
    let mut names: Vec<String> = RUN_FILES.iter().map(|s| s.to_string()).collect();
    if let Ok(text) = std::fs::read_to_string(dir.join("summary.json"))
        && let Ok(summary) = serde_json::from_str::<RunSummary>(&text)
    {
        names.extend(summary.outputs.into_iter().filter(|o| !o.is_empty() && !o.contains(['/', '\\']) && o != "." && o != ".."));
    }
    let mut found = vec![];
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(found),
        Err(e) => return Err(e),
    };
    for entry in entries {
        let entry = entry?;
        let Ok(name) = entry.file_name().into_string() else { continue };
        let base = name.strip_suffix(".partial").or_else(|| name.strip_suffix(".tmp")).unwrap_or(&name);
        let base = base.strip_suffix(".partial").unwrap_or(base);
        let ours = names.iter().any(|n| n == base) || (name.ends_with(".rrd") && entry.file_type()?.is_file());
        if ours && entry.file_type()?.is_file() {
            found.push(entry.path());
        }
    }
    if let Ok(states) = std::fs::read_dir(dir.join("states")) {
        for entry in states {
            let entry = entry?;
            if entry.file_name().to_str().and_then(|n| state_step(n.strip_suffix(".tmp").unwrap_or(n))).is_some()
                && entry.file_type()?.is_file()
            {
                found.push(entry.path());
            }
        }
    }
    found.sort();
    Ok(found)
}

/// Readies `dir` for a run: refuses a folder holding an earlier run's outputs
/// ([`previous_run_outputs`]) unless `force`, and with `force` removes them first (and
/// `states/` if that leaves it empty), so two runs' outputs are never mixed. Other files stay.
pub fn claim_run_dir(dir: &Path, force: bool) -> Result<(), String> {
    let found = previous_run_outputs(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    if found.is_empty() {
        return Ok(());
    }
    if !force {
        return Err(used_folder(dir, &found));
    }
    remove_outputs(dir, &found)
}

/// Refuses a folder holding an earlier run's outputs other than recordings (a new run's
/// recording may go there, and the lab keeps its recordings across its runs): what every
/// run checks before it writes ([`claim_run_dir`] is the caller's way to clear it first).
pub fn refuse_used_run_dir(dir: &Path) -> Result<(), String> {
    let outputs = outputs_but_recordings(dir)?;
    if outputs.is_empty() { Ok(()) } else { Err(used_folder(dir, &outputs)) }
}

/// [`previous_run_outputs`] less the recordings (`*.rrd`).
fn outputs_but_recordings(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let found = previous_run_outputs(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    Ok(found.into_iter().filter(|f| f.extension().is_none_or(|e| e != "rrd")).collect())
}

/// What a refusal of the used folder `dir` says: the run's status and scene, its files, and
/// the ways on.
fn used_folder(dir: &Path, found: &[PathBuf]) -> String {
    let names: Vec<String> = found.iter().map(|p| p.strip_prefix(dir).unwrap_or(p).display().to_string()).collect();
    let listed = if names.len() > 6 { format!("{}, … ({} files)", names[..6].join(", "), names.len()) } else { names.join(", ") };
    let status = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<RunSummary>(&t).ok())
        .map_or(String::new(), |s| format!(" of a {} run of {}", s.status, s.scene));
    let resume = if dir.join(CHECKPOINT_FILE).is_file() {
        format!(", or `shearlab resume {}` to continue that run from its checkpoint", dir.display())
    } else {
        String::new()
    };
    format!(
        "{} holds another run's outputs{status}: {listed}. Give --force to remove them and run there, or choose another --out{resume}",
        dir.display()
    )
}

/// Readies the lab's own folder for its next run (Load, Reset): the previous run's outputs
/// are removed, so two runs' files never mix, except its recordings (`*.rrd`), which the
/// user made on purpose and which are named per recording.
pub fn clear_lab_run_dir(dir: &Path) -> Result<(), String> {
    remove_outputs(dir, &outputs_but_recordings(dir)?)
}

fn remove_outputs(dir: &Path, found: &[PathBuf]) -> Result<(), String> {
    for f in found {
        std::fs::remove_file(f).map_err(|e| format!("{}: {e}", f.display()))?;
    }
    let states = dir.join("states");
    if std::fs::read_dir(&states).is_ok_and(|mut d| d.next().is_none()) {
        std::fs::remove_dir(&states).map_err(|e| format!("{}: {e}", states.display()))?;
    }
    Ok(())
}

/// A CSV file streamed to `<path>.partial` and renamed onto `path` by [`CsvStream::finish`].
/// The csv crate quotes a field (a header naming a wall `a,b`, say) where it must.
pub struct CsvStream {
    path: PathBuf,
    partial: PathBuf,
    out: csv::Writer<BufWriter<File>>,
}

impl CsvStream {
    /// Creates the stream and writes the header.
    pub fn create<I, S>(path: PathBuf, header: I) -> io::Result<Self>
    where
        I: IntoIterator<Item = S>,
        S: AsRef<[u8]>,
    {
        let partial = partial_name(&path);
        let mut out = csv::Writer::from_writer(BufWriter::new(File::create(&partial)?));
        out.write_record(header)?;
        Ok(Self { path, partial, out })
    }

    /// Appends one record (as many fields as the header).
    pub fn record<I, S>(&mut self, fields: I) -> io::Result<()>
    where
        I: IntoIterator<Item = S>,
        S: AsRef<[u8]>,
    {
        Ok(self.out.write_record(fields)?)
    }

    /// Flushes and syncs what was written so far, and says how long the stream now is (for a
    /// checkpoint).
    pub fn mark(&mut self) -> io::Result<StreamMark> {
        self.out.flush()?;
        let file = self.out.get_ref().get_ref();
        file.sync_data()?;
        let bytes = file.metadata()?.len();
        let name = self.path.file_name().expect("a stream has a file name").to_string_lossy().into_owned();
        Ok(StreamMark { file: name, bytes })
    }

    /// Reopens the stream `dir/<mark.file>` of a checkpoint for appending after its first
    /// `mark.bytes` bytes ([`reopen_stream`]).
    pub fn resume(dir: &Path, mark: &StreamMark) -> io::Result<Self> {
        let (path, file) = reopen_stream(dir, mark)?;
        let partial = partial_name(&path);
        Ok(Self { path, partial, out: csv::Writer::from_writer(BufWriter::new(file)) })
    }

    /// Flushes, syncs and renames onto the final name.
    pub fn finish(self) -> io::Result<()> {
        let file = self.out.into_inner().map_err(|e| io::Error::other(e.to_string()))?.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&self.partial, &self.path)
    }
}

/// `summary.json`: what ran, how long, and how it ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub shearlab_version: String,
    pub scene: String,
    /// FNV-1a 64 of the scene text.
    pub scene_hash: String,
    pub seed: u64,
    pub particles: usize,
    pub walls: usize,
    pub threads: usize,
    /// Time step, s.
    pub dt: f64,
    /// The smallest critical step at the start, s, and its mode.
    pub critical_dt: Option<f64>,
    pub critical_mode: Option<String>,
    pub steps: u64,
    pub simulated_seconds: f64,
    pub wall_seconds: f64,
    pub particle_steps_per_second: f64,
    /// J.
    pub final_kinetic_energy: f64,
    /// Friction plus damping, J (before issue #16 it also held the fracture energy).
    pub dissipated_energy: f64,
    pub friction_energy: f64,
    pub damping_energy: f64,
    /// Elastic energy released by broken bonds, J.
    #[serde(default)]
    pub fracture_energy: f64,
    /// Energy the integration created (+) or lost (−) beyond the laws' dissipation, J.
    pub energy_balance_residual: f64,
    pub contacts: usize,
    pub wall_contacts: usize,
    pub neighbour_rebuilds: u64,
    /// Mean Gauss–Seidel sweeps per step of the implicit dashpot stage (0: explicit dashpots).
    pub dashpot_sweeps_per_step: f64,
    /// The smallest running critical step met at an output row (the set-up limits and the
    /// contact network's, [`Simulation::running_critical_step`]), s, and its mode.
    #[serde(default)]
    pub running_critical_dt_min: Option<f64>,
    #[serde(default)]
    pub running_critical_mode: Option<String>,
    /// The first output row at which the step exceeded the running critical step (a fixed
    /// step that confinement or coordination overtook), with both values.
    #[serde(default)]
    pub time_step_warning: Option<String>,
    /// The largest Δt over the running critical step met at an output row, and the step of
    /// that row: where `time_step_warning` gives the first crossing, this is the worst one.
    #[serde(default)]
    pub largest_dt_ratio: Option<(f64, u64)>,
    /// Which optional systems ran, and why ([`Simulation::system_choices`]).
    #[serde(default)]
    pub systems: Vec<SystemChoice>,
    /// "completed", "failed" or "interrupted" (by a signal, with a checkpoint to resume from).
    pub status: String,
    pub error: Option<String>,
    /// Files written next to this summary.
    pub outputs: Vec<String>,
}

/// The writers of one run.
pub struct RunOutputs {
    dir: PathBuf,
    timeseries: CsvStream,
    trace: Option<CsvStream>,
    contacts: Option<CsvStream>,
    traced: Vec<usize>,
    /// Per contact trace, the rows written (see [`CONTACT_COLUMNS`]) for charts.
    contact_rows: Vec<Vec<[f64; 9]>>,
    critical: CriticalStep,
    /// The smallest running critical step so far, and the first time the step exceeded it.
    running_min: Option<StepLimit>,
    time_step_warning: Option<String>,
    /// The largest Δt / running critical step so far and its step.
    largest_ratio: Option<(f64, u64)>,
    wall_names: Vec<String>,
    /// Files other writers (the experiment) put into the run directory.
    extra: Vec<String>,
}

/// Columns of `timeseries.csv` before the walls' (s, energies in J); then `wall_<name>_f{x,y,z}`
/// (N) for every wall at the start. `dissipated_energy` is friction plus damping;
/// `fracture_energy`, the elastic energy of broken bonds, is its own column (issue #16: it was
/// counted into `dissipated_energy`).
pub const TIMESERIES_COLUMNS: [&str; 14] = [
    "t",
    "step",
    "kinetic_energy",
    "elastic_energy",
    "friction_energy",
    "damping_energy",
    "dissipated_energy",
    "fracture_energy",
    "external_work",
    "energy_balance_residual",
    "contacts",
    "wall_contacts",
    "dt",
    "critical_dt",
];

fn timeseries_header(sim: &Simulation) -> Vec<String> {
    let mut h: Vec<String> = TIMESERIES_COLUMNS.iter().map(|c| c.to_string()).collect();
    for w in &sim.state.walls {
        for c in ["fx", "fy", "fz"] {
            h.push(format!("wall_{}_{c}", w.name));
        }
    }
    h
}

impl RunOutputs {
    /// Creates `dir` and opens the streams the scene asks for.
    pub fn create(dir: &Path, scene: &Scene, sim: &Simulation) -> io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let traced = scene.traced();
        let contact_traces = &scene.file.contact_traces;
        Ok(Self {
            dir: dir.into(),
            timeseries: CsvStream::create(dir.join("timeseries.csv"), timeseries_header(sim))?,
            trace: if traced.is_empty() { None } else { Some(CsvStream::create(dir.join("trace.csv"), TRACE_COLUMNS)?) },
            contacts: if contact_traces.is_empty() {
                None
            } else {
                let header =
                    ["t", "trace", "i", "j"].into_iter().chain(CONTACT_COLUMNS[1..].iter().copied()).chain(["sliding", "rolling_plastic"]);
                Some(CsvStream::create(dir.join("contacts.csv"), header)?)
            },
            contact_rows: vec![vec![]; contact_traces.len()],
            traced,
            critical: sim.critical_time_step(),
            running_min: None,
            time_step_warning: None,
            largest_ratio: None,
            wall_names: sim.state.walls.iter().map(|w| w.name.clone()).collect(),
            extra: vec![],
        })
    }

    /// Flushes every stream and returns what a checkpoint keeps of the writers.
    pub fn checkpoint(&mut self) -> io::Result<OutputsCheckpoint> {
        let mut streams = vec![self.timeseries.mark()?];
        for s in [&mut self.trace, &mut self.contacts].into_iter().flatten() {
            streams.push(s.mark()?);
        }
        Ok(OutputsCheckpoint {
            streams,
            traced: self.traced.clone(),
            contact_rows: self.contact_rows.clone(),
            critical: self.critical.clone(),
            running_min: self.running_min.clone(),
            time_step_warning: self.time_step_warning.clone(),
            largest_ratio: self.largest_ratio,
            wall_names: self.wall_names.clone(),
            extra: self.extra.clone(),
        })
    }

    /// Reopens the writers of a checkpoint in `dir`: each stream is cut to its recorded
    /// length and appended to ([`CsvStream::resume`]). The scene must be the checkpoint's; the
    /// caller checks the streams first ([`crate::io::checkpoint::find_stream`]), so a resume
    /// that fails cuts nothing.
    pub fn resume(dir: &Path, scene: &Scene, c: OutputsCheckpoint) -> io::Result<Self> {
        let stream = |name: &str| -> io::Result<Option<CsvStream>> {
            c.streams.iter().find(|m| m.file == name).map(|m| CsvStream::resume(dir, m)).transpose()
        };
        // Every check before the first stream is cut.
        let listed = |name: &str| c.streams.iter().any(|m| m.file == name);
        if !listed("timeseries.csv") {
            return Err(io::Error::other(format!("{}: the checkpoint lists no timeseries.csv", dir.join(CHECKPOINT_FILE).display())));
        }
        if listed("trace.csv") != !scene.traced().is_empty() || listed("contacts.csv") != !scene.file.contact_traces.is_empty() {
            return Err(io::Error::other("the checkpoint's streams are not the scene's traces"));
        }
        if c.contact_rows.len() != scene.file.contact_traces.len() {
            return Err(io::Error::other("the checkpoint's contact rows are not the scene's contact traces"));
        }
        Ok(Self {
            dir: dir.into(),
            timeseries: stream("timeseries.csv")?.expect("listed, checked above"),
            trace: stream("trace.csv")?,
            contacts: stream("contacts.csv")?,
            traced: c.traced,
            contact_rows: c.contact_rows,
            critical: c.critical,
            running_min: c.running_min,
            time_step_warning: c.time_step_warning,
            largest_ratio: c.largest_ratio,
            wall_names: c.wall_names,
            extra: c.extra,
        })
    }

    /// Lists `files` (names inside the run directory) in the summary's outputs.
    pub fn add_outputs(&mut self, files: impl IntoIterator<Item = String>) {
        self.extra.extend(files);
    }

    /// Writes one output row of every stream for the current state, with the step and the
    /// running critical step ([`Simulation::running_critical_step`]), which it returns (an
    /// automatic step adapts to it).
    pub fn record(&mut self, sim: &Simulation) -> io::Result<Option<StepLimit>> {
        let st = &sim.state;
        let e = &st.energy;
        let (c, wc) = st.contact_count();
        let limit = sim.running_critical_step();
        if let Some(l) = &limit {
            if self.running_min.as_ref().is_none_or(|m| l.dt < m.dt) {
                self.running_min = Some(l.clone());
            }
            let ratio = st.dt / l.dt;
            if self.largest_ratio.is_none_or(|(r, _)| ratio > r) {
                self.largest_ratio = Some((ratio, st.step));
            }
            if st.dt > l.dt && self.time_step_warning.is_none() && !st.allow_above_critical {
                let w = format!(
                    "step {} (t = {:e} s): the time step {:e} s exceeds the running critical step {:e} s ({}); \
                     give a smaller time_step or time_step: Auto(safety)",
                    st.step, st.time, st.dt, l.dt, l.mode
                );
                eprintln!("warning: {w}");
                self.time_step_warning = Some(w);
            }
        }
        let mut row = vec![st.time.to_string(), st.step.to_string()];
        row.extend(
            [e.kinetic, e.elastic, e.friction, e.damping, e.dissipated(), e.fracture, e.external_work, e.balance_residual()]
                .iter()
                .map(f64::to_string),
        );
        row.extend([c.to_string(), wc.to_string(), st.dt.to_string(), limit.as_ref().map_or(f64::NAN, |l| l.dt).to_string()]);
        // The columns are the walls at the start; a wall removed since (a container) writes 0.
        for name in &self.wall_names {
            let f = st.walls.iter().find(|w| &w.name == name).map_or(Vector3::zeros(), |w| w.force);
            row.extend([f.x, f.y, f.z].iter().map(f64::to_string));
        }
        self.timeseries.record(&row)?;
        if let Some(out) = &mut self.trace {
            let p = &st.particles;
            for &i in &self.traced {
                let (x, v, w, f, t) = (p.position[i], p.velocity[i], p.angular_velocity[i], p.force[i], p.torque[i]);
                let mut fields = vec![st.time.to_string(), i.to_string()];
                fields.extend([x, v, w, f, t].iter().flat_map(|a| [a.x, a.y, a.z]).map(|c| c.to_string()));
                out.record(&fields)?;
            }
        }
        if let Some(out) = &mut self.contacts {
            let p = &st.particles;
            // The scene's traces are the state's probes, in order.
            for (k, probe) in st.probes.iter().enumerate().take(self.contact_rows.len()) {
                let a = probe.i as usize;
                let (overlap, (s, roll), partner) = match probe.wall {
                    None => {
                        let b = probe.j as usize;
                        let overlap = p.radius[a] + p.radius[b] - (p.position[b] - p.position[a]).norm();
                        let histories = st.pair_index(a, b).map(|k| (st.pairs[k].state, st.pair_rolling(k))).unwrap_or_default();
                        (overlap, histories, b.to_string())
                    }
                    Some(w) => {
                        let w = w as usize;
                        let histories = st.wall_contact(a, w).map(|c| (c.state, c.rolling)).unwrap_or_default();
                        (sim.wall_overlap(a, w), histories, format!("wall:{}", st.walls[w].name))
                    }
                };
                let row = [
                    st.time,
                    overlap,
                    s.normal_force,
                    s.tangential_force.norm(),
                    probe.tangential_displacement.norm(),
                    s.tangential_spring.norm(),
                    roll.moment.norm(),
                    probe.rolling_angle.norm(),
                    roll.spring.norm(),
                ];
                let mut fields = vec![row[0].to_string(), k.to_string(), a.to_string(), partner];
                fields.extend(row[1..].iter().map(f64::to_string));
                fields.extend([u8::from(s.sliding).to_string(), u8::from(roll.plastic).to_string()]);
                out.record(&fields)?;
                self.contact_rows[k].push(row);
            }
        }
        Ok(limit)
    }

    /// Closes the streams, draws the scene's charts and writes `summary.json` last.
    pub fn finish(
        self,
        scene: &Scene,
        st: &SimState,
        stats: &StepStats,
        systems: Vec<SystemChoice>,
        wall_seconds: f64,
        threads: usize,
        error: Option<String>,
        interrupted: bool,
    ) -> io::Result<RunSummary> {
        let mut outputs = vec!["timeseries.csv".to_string()];
        outputs.extend(self.extra.iter().cloned());
        self.timeseries.finish()?;
        if let Some(t) = self.trace {
            t.finish()?;
            outputs.push("trace.csv".into());
        }
        if let Some(c) = self.contacts {
            c.finish()?;
            outputs.push("contacts.csv".into());
        }
        for spec in &scene.file.charts {
            let col = |c: ContactColumn| CONTACT_COLUMNS.iter().position(|h| *h == c.header()).expect("every chart column is a CSV column");
            let traces: Vec<usize> = if spec.traces.is_empty() { (0..self.contact_rows.len()).collect() } else { spec.traces.clone() };
            let chart = Chart {
                title: spec.title.clone(),
                x_label: spec.x.label().into(),
                y_label: spec.y.label().into(),
                series: traces
                    .iter()
                    .map(|&k| Series {
                        label: scene.file.contact_traces[k].label.clone(),
                        points: self.contact_rows[k].iter().map(|r| (r[col(spec.x)], r[col(spec.y)])).collect(),
                        dashed: spec.dashed.contains(&k),
                    })
                    .collect(),
            };
            match chart.write_png(&self.dir.join(&spec.file)) {
                Ok(()) => outputs.push(spec.file.clone()),
                // A run that stopped before its first row has nothing to draw: say so, keep the rest.
                Err(e) => eprintln!("warning: {e}"),
            }
        }
        let (contacts, wall_contacts) = st.contact_count();
        let smallest = self.critical.smallest();
        let summary = RunSummary {
            shearlab_version: env!("CARGO_PKG_VERSION").into(),
            scene: scene.path.display().to_string(),
            scene_hash: text_hash(&scene.text),
            seed: scene.file.seed,
            particles: st.particles.len(),
            walls: st.walls.len(),
            threads,
            dt: st.dt,
            critical_dt: smallest.as_ref().map(|s| s.dt),
            critical_mode: smallest.map(|s| s.mode),
            steps: st.step,
            simulated_seconds: st.time,
            wall_seconds,
            particle_steps_per_second: if wall_seconds > 0.0 { st.particles.len() as f64 * st.step as f64 / wall_seconds } else { 0.0 },
            final_kinetic_energy: st.energy.kinetic,
            dissipated_energy: st.energy.dissipated(),
            friction_energy: st.energy.friction,
            damping_energy: st.energy.damping,
            fracture_energy: st.energy.fracture,
            energy_balance_residual: st.energy.balance_residual(),
            contacts,
            wall_contacts,
            neighbour_rebuilds: stats.rebuilds,
            running_critical_dt_min: self.running_min.as_ref().map(|l| l.dt),
            running_critical_mode: self.running_min.map(|l| l.mode),
            time_step_warning: self.time_step_warning,
            largest_dt_ratio: self.largest_ratio,
            systems,
            dashpot_sweeps_per_step: if st.step > 0 { stats.dashpot_sweeps as f64 / st.step as f64 } else { 0.0 },
            status: if interrupted {
                "interrupted".into()
            } else if error.is_some() {
                "failed".into()
            } else {
                "completed".into()
            },
            error,
            outputs,
        };
        write_atomic(&self.dir.join("summary.json"), serde_json::to_string_pretty(&summary).map_err(io::Error::other)?.as_bytes())?;
        // A completed run needs no checkpoint; a failed or interrupted one keeps it (a full
        // disk, say, can be freed and the run resumed).
        if summary.status == "completed" {
            match std::fs::remove_file(self.dir.join(CHECKPOINT_FILE)) {
                Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(e),
                _ => {}
            }
        }
        Ok(summary)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::Material;
    use crate::dem::contact::{ContactState, DashpotHistory, PairContact, RollingHistory, WallContact};

    /// A state with one pair and one wall contact, each with a rolling history.
    fn rolling_state() -> SimState {
        let mut st = SimState::new(vec![Material::elastic("g", 2500.0, 1e8, 0.3)], 1e-7, 0.0, 1);
        st.walls = crate::prep::packing::box_of_walls(1e-2, 0);
        st.particles.push(Vector3::new(1e-3, 1e-3, 1e-3), 1e-3, 2500.0, 0);
        st.particles.push(Vector3::new(3e-3, 1e-3, 1e-3), 1e-3, 2500.0, 0);
        let state = ContactState { touching: true, normal_force: 2.0, ..Default::default() };
        st.pairs = vec![PairContact { i: 0, j: 1, state }];
        let rolling = RollingHistory { plastic: true, spring: Vector3::new(1e-3, 2e-3, 3e-3), moment: Vector3::new(4.0, 5.0, 6.0) };
        st.pair_rolling = vec![rolling];
        let dashpot = DashpotHistory { normal: Vector3::x(), damping_coefficient: 0.5, damper_force: -0.25 };
        st.wall_contacts = vec![WallContact { grain: 0, wall: 0, state, rolling, dashpot }];
        st
    }

    /// `st` as a state file written before the histories moved: every contact's rolling and
    /// dashpot fields inside its `state`.
    fn legacy_text(st: &SimState) -> String {
        let mut v = serde_json::to_value(st).unwrap();
        let into_state = |state: &mut serde_json::Value, r: &RollingHistory, d: &DashpotHistory| {
            state["rolling_plastic"] = r.plastic.into();
            state["rolling_spring"] = serde_json::to_value(r.spring).unwrap();
            state["rolling_moment"] = serde_json::to_value(r.moment).unwrap();
            state["normal"] = serde_json::to_value(d.normal).unwrap();
            state["damping_coefficient"] = d.damping_coefficient.into();
            state["damper_force"] = d.damper_force.into();
        };
        for k in 0..st.pairs.len() {
            into_state(&mut v["pairs"][k]["state"], &st.pair_rolling(k), &st.pair_dashpot.get(k).copied().unwrap_or_default());
        }
        for (k, c) in st.wall_contacts.iter().enumerate() {
            into_state(&mut v["wall_contacts"][k]["state"], &c.rolling, &c.dashpot);
            let w = v["wall_contacts"][k].as_object_mut().unwrap();
            w.remove("rolling");
            w.remove("dashpot");
        }
        let root = v.as_object_mut().unwrap();
        root.remove("pair_rolling");
        root.remove("pair_dashpot");
        serde_json::to_string(&v).unwrap()
    }

    #[test]
    fn a_state_saved_with_the_histories_inside_each_contact_reads_as_it_was_written() {
        let st = rolling_state();
        let legacy = legacy_text(&st);
        assert!(legacy.contains("\"rolling_spring\"") && !legacy.contains("\"pair_rolling\""));
        let read = parse_state(&legacy).unwrap();
        assert_eq!(read.pair_rolling, st.pair_rolling, "the pair's rolling history");
        assert!(read.pair_dashpot.is_empty(), "a dashpot record at rest for every pair is not kept");
        assert_eq!(read.wall_contacts, st.wall_contacts, "the wall contact's histories");
        assert_eq!(read.pairs, st.pairs);
        // Today's layout reads directly, to the same state.
        assert_eq!(parse_state(&serde_json::to_string(&st).unwrap()).unwrap().pair_rolling, st.pair_rolling);
    }
}
