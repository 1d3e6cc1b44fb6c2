//! The files of an experiment run: `experiment.csv` (one row per output interval, streamed),
//! the reference state at the start of loading, and what a finished (or stopped) run writes:
//!
//! | file | content |
//! |---|---|
//! | `experiment.json` | stages with start/end step and time, why each ended and its criterion figures; the preparation report; load start step (the homogenisation reference); peak stress and the strain there; final measurements; the band summary |
//! | `grains.csv` | per grain at the end: position, radius, material, rotation since the start of loading (vector and magnitude), frictionally dissipated energy, broken fraction of its initial bonds |
//! | `bonds_broken.csv` | the break log: grains, creation and break time, step, mode, position |
//! | `stress_strain.png`, `volumetric_strain.png`, `broken_bonds.png` | charts of `experiment.csv` (loading stage) |
//! | `band.json`, `band_profile.csv`, `polarisation.csv`, `band_profile.png`, `polarisation.png`, `grains_rotation.png` | the shear-band analysis of the final state ([`crate::analysis::specimen_band`], [`crate::io::band_files`]) |

use std::io;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::analysis::specimen_band::{BandScore, BandSummary};
use crate::dem::SimState;
use crate::dem::laws::bond::BreakMode;
use crate::io::atomic::write_atomic;
use crate::io::band_files::analyse_band;
use crate::io::chart::{Chart, Series};
use crate::io::checkpoint::ExperimentCheckpoint;
use crate::io::run_files::{CsvStream, read_state, state_file, write_state};
use crate::lab::experiment::{
    Experiment, ExperimentRow, Measurement, Stage, StageKind, StageRecord, StrengthAngles, may_be_the_peak, specimen_peak,
};
use crate::prep::specimen::Section;

/// Columns of `experiment.csv` (SI: s, Pa, m, m², J; strains and the inertial number
/// dimensionless; `broken_percent` in %).
pub const EXPERIMENT_COLUMNS: [&str; 17] = [
    "t",
    "step",
    "stage",
    "axial_strain",
    "axial_stress",
    "lateral_stress",
    "volumetric_strain",
    "height",
    "section",
    "bonds",
    "broken_percent",
    "friction_energy",
    "damping_energy",
    "kinetic_energy",
    "elastic_energy",
    "inertial_number",
    "coordination",
];

/// The fields of one `experiment.csv` row, in [`EXPERIMENT_COLUMNS`] order (shortest
/// round-trip decimals).
fn experiment_fields(r: &ExperimentRow) -> [String; 17] {
    let m = &r.measurement;
    [
        r.time.to_string(),
        r.step.to_string(),
        r.stage.map_or("done", StageKind::name).to_string(),
        m.axial_strain.to_string(),
        m.axial_stress.to_string(),
        m.lateral_stress.to_string(),
        m.volumetric_strain.to_string(),
        m.height.to_string(),
        m.section.to_string(),
        r.bonds.to_string(),
        m.broken_percent.to_string(),
        r.friction_energy.to_string(),
        r.damping_energy.to_string(),
        r.kinetic_energy.to_string(),
        r.elastic_energy.to_string(),
        m.inertial_number.to_string(),
        m.coordination.to_string(),
    ]
}

/// `experiment.json`: the record of an experiment run, written when it ends and read back by
/// `shearlab band`, `homogenise` and `study` (for the reference step). Every field has a
/// default, so a file written by hand needs only what its reader uses.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ExperimentSummary {
    /// What happened in each stage.
    pub stages: Vec<StageRecord>,
    /// The stages as planned (SI).
    pub stage_plan: Vec<Stage>,
    /// What the preparation (inflation) reported.
    pub preparation: serde_json::Value,
    /// Step of the reference state, the start of loading; `None` if loading never began.
    pub load_start_step: Option<u64>,
    /// Its file, relative to the run directory.
    pub reference_state: Option<String>,
    /// Median grain diameter of the specimen at the start, m.
    pub d50_m: f64,
    /// Largest axial stress of any one step of the loading stage, Pa, and the axial strain there
    /// (what `until_stress_drop` compares with; measured after every step, not only at rows).
    /// At a fast rate it is the drive's start-up spike, and a one-step spike can top it later
    /// (full `rolling_cs0`: 0.327 MPa at 9.4 % against 0.228 MPa in the largest row): it is not
    /// the specimen's strength. The strength angles read [`crate::lab::experiment::specimen_peak`]'s
    /// row (`angles.strain`), the accuracy suite [`crate::lab::experiment::smoothed_peak`].
    #[serde(rename = "peak_stress_Pa")]
    pub peak_stress_pa: f64,
    pub strain_at_peak: f64,
    /// The last row's measurements.
    #[serde(rename = "final")]
    pub last: Measurement,
    pub bonds_intact: usize,
    pub bonds_broken: usize,
    /// Bonds that broke in tension (the rest in shear or bending).
    pub broken_tension: usize,
    /// The band of the final state, or why there is none.
    pub band: Option<BandOutcome>,
    /// The band of the state at the specimen's peak (`angles.strain`'s row, kept in memory
    /// while the run goes on; its maps in `band_peak/`), where a brittle specimen's band starts
    /// (thesis Fig 5.3, point 1): after the peak a bonded cylinder shatters within a row and
    /// flings a fifth of its grains, and the final state's band is that of the remains (README,
    /// "Band inclinations"). `None` when the peak is the final row (nothing after it to tell
    /// apart) or no loading was reached.
    #[serde(default)]
    pub band_at_peak: Option<BandOutcome>,
    /// Friction and dilatancy at the peak and the band inclinations they bound, for a
    /// confined test ([`StrengthAngles`]).
    #[serde(default)]
    pub angles: Option<StrengthAngles>,
    /// The same angles mobilised over the last [`crate::lab::experiment::DILATANCY_WINDOW`] of
    /// the loading, where `band` is read ([`StrengthAngles::mobilised_at`] the last row's
    /// strain): the band's own friction and dilatancy once the specimen has localised.
    #[serde(default)]
    pub angles_at_end: Option<StrengthAngles>,
    /// Why the run stopped early.
    pub error: Option<String>,
    /// Files the experiment wrote into the run directory.
    pub files: Vec<String>,
}

/// `experiment.json`'s `band`: the summary, or the reason there is none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum BandOutcome {
    Found(Box<BandSummary>),
    Failed { error: String },
}

impl ExperimentSummary {
    /// Reads `dir/experiment.json`.
    pub fn read(dir: &Path) -> Result<Self, String> {
        let path = dir.join("experiment.json");
        let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: not an experiment record: {e}", path.display()))
    }
}

/// One row of `experiment.csv` as read back (SI; the columns the lab's replay plots).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ExperimentCsvRow {
    /// s.
    pub t: f64,
    pub step: u64,
    /// The stage's name ([`StageKind::name`]) or `done`.
    pub stage: String,
    pub axial_strain: f64,
    pub axial_stress: f64,
    pub lateral_stress: f64,
    pub volumetric_strain: f64,
    pub broken_percent: f64,
    pub friction_energy: f64,
    pub damping_energy: f64,
    pub kinetic_energy: f64,
    pub elastic_energy: f64,
    pub inertial_number: f64,
    pub coordination: f64,
}

/// Reads `dir/experiment.csv` back (the other columns are ignored); an error names the file
/// and the row.
pub fn read_experiment_rows(dir: &Path) -> Result<Vec<ExperimentCsvRow>, String> {
    let path = dir.join("experiment.csv");
    let mut r = csv::Reader::from_path(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    r.deserialize().map(|row| row.map_err(|e| format!("{}: {e}", path.display()))).collect()
}

/// The files of one experiment run in its run directory.
pub struct ExperimentFiles {
    dir: PathBuf,
    csv: CsvStream,
    /// The loading-stage rows, kept for the charts and the strength angles at the end.
    curves: Vec<Measurement>,
    /// The state at the start of loading, once saved (the reference of the band analysis).
    reference: Option<SimState>,
    /// The state of the largest loading row so far that [`may_be_the_peak`] (the last of equal
    /// ones), with its axial stress (Pa): the specimen's peak ([`specimen_peak`]) once the run ends.
    /// Not carried through a checkpoint.
    peak: Option<(f64, SimState)>,
}

impl ExperimentFiles {
    /// Opens `dir/experiment.csv` (the directory must exist).
    pub fn create(dir: &Path) -> io::Result<Self> {
        let csv = CsvStream::create(dir.join("experiment.csv"), EXPERIMENT_COLUMNS)?;
        Ok(Self { dir: dir.into(), csv, curves: vec![], reference: None, peak: None })
    }

    /// Flushes `experiment.csv` and returns what a checkpoint keeps of these files, with the
    /// experiment itself.
    pub fn checkpoint(&mut self, experiment: &Experiment) -> io::Result<ExperimentCheckpoint> {
        Ok(ExperimentCheckpoint {
            experiment: experiment.clone(),
            csv: self.csv.mark()?,
            curves: self.curves.clone(),
            reference_step: self.reference.as_ref().map(|r| r.step),
        })
    }

    /// Checks the experiment of a checkpoint against the state `st` it resumes with
    /// ([`Experiment::check_against`]) and reads its reference state back from its saved file
    /// (validated, of `st`'s grains). Changes nothing.
    pub fn resumable(dir: &Path, c: &ExperimentCheckpoint, st: &SimState) -> Result<Option<SimState>, String> {
        c.experiment.check_against(st)?;
        let Some(step) = c.reference_step else { return Ok(None) };
        let r = read_state(&state_file(dir, step))?;
        if r.particles.len() != st.particles.len() {
            return Err(format!(
                "{}: {} grains, the checkpoint's state {}",
                state_file(dir, step).display(),
                r.particles.len(),
                st.particles.len()
            ));
        }
        Ok(Some(r))
    }

    /// Reopens the files of a checkpoint in `dir`, with the reference state that
    /// [`Self::resumable`] read: `experiment.csv` is cut to its recorded length and appended
    /// to. Returns the files and the experiment.
    pub fn resume(dir: &Path, c: ExperimentCheckpoint, reference: Option<SimState>) -> Result<(Self, Experiment), String> {
        let csv = CsvStream::resume(dir, &c.csv).map_err(|e| format!("{}: {e}", dir.join(&c.csv.file).display()))?;
        Ok((Self { dir: dir.into(), csv, curves: c.curves, reference, peak: None }, c.experiment))
    }

    /// Appends one row, measured on `st`, to `experiment.csv`; keeps `st` if the row is the
    /// largest loading row so far (a copy of the state per rising row while the specimen hardens:
    /// a few MB, against thousands of steps between rows).
    pub fn record(&mut self, row: &ExperimentRow, st: &SimState) -> io::Result<()> {
        self.csv.record(experiment_fields(row))?;
        if matches!(row.stage, Some(StageKind::Load) | None) {
            let m = row.measurement;
            self.curves.push(m);
            if may_be_the_peak(&m) && self.peak.as_ref().is_none_or(|p| m.axial_stress >= p.0) {
                self.peak = Some((m.axial_stress, st.clone()));
            }
        }
        Ok(())
    }

    /// Saves `st` as the reference state (`states/state_<step>.json`, [`state_file`]) and keeps
    /// it for the band analysis at the end.
    pub fn save_reference(&mut self, st: &SimState) -> io::Result<()> {
        write_state(&self.dir, st)?;
        self.reference = Some(st.clone());
        Ok(())
    }

    /// Closes `experiment.csv` and writes the files of the table above for the final state
    /// `st`; returns their names.
    pub fn finish(self, exp: &Experiment, st: &SimState, error: Option<&str>) -> io::Result<Vec<String>> {
        // experiment.json lists what the end of the run wrote; the caller hears of the CSV too.
        let Self { dir: out, csv, curves: load, reference, peak } = self;
        csv.finish()?;
        let mut streamed = vec!["experiment.csv".to_string()];
        let mut files = vec![];
        write_grains(&out, exp, st)?;
        files.push("grains.csv".into());
        if !st.bonds.is_empty() {
            write_broken_bonds(&out, st)?;
            files.push("bonds_broken.csv".into());
        }
        if load.len() >= 2 {
            chart(
                &out.join("stress_strain.png"),
                "Axial stress vs axial strain",
                "axial strain (compression +)",
                "axial stress, MPa (compression +)",
                load.iter().map(|r| (r.axial_strain, r.axial_stress * 1e-6)).collect(),
            )?;
            chart(
                &out.join("volumetric_strain.png"),
                "Volumetric strain",
                "axial strain",
                "volumetric strain (dilation +)",
                load.iter().map(|r| (r.axial_strain, r.volumetric_strain)).collect(),
            )?;
            files.extend(["stress_strain.png".into(), "volumetric_strain.png".into()]);
            if !st.bonds.is_empty() {
                chart(
                    &out.join("broken_bonds.png"),
                    "Broken bonds",
                    "axial strain",
                    "broken bonds, %",
                    load.iter().map(|r| (r.axial_strain, r.broken_percent)).collect(),
                )?;
                files.push("broken_bonds.png".into());
            }
        }
        let band = band_analysis(reference.as_ref(), &out, exp, st, &mut files);
        let band_at_peak = peak_band_analysis(reference.as_ref(), &out, exp, &load, peak, st, &mut files);
        let summary = ExperimentSummary {
            stages: exp.records.clone(),
            stage_plan: exp.plan.stages.clone(),
            preparation: exp.plan.preparation.clone(),
            load_start_step: exp.load_start_step(),
            reference_state: exp.load_start_step().map(|s| state_file(Path::new(""), s).to_string_lossy().into_owned()),
            d50_m: exp.d50(),
            peak_stress_pa: exp.peak.0,
            strain_at_peak: exp.peak.1,
            last: exp.last(),
            bonds_intact: st.bonds.bonds.len(),
            bonds_broken: st.bonds.broken.len(),
            broken_tension: st.bonds.broken.iter().filter(|b| matches!(b.mode, BreakMode::Tension)).count(),
            band: Some(band),
            band_at_peak,
            angles: StrengthAngles::of(&load),
            angles_at_end: load.last().and_then(|m| StrengthAngles::mobilised_at(&load, m.axial_strain)),
            error: error.map(String::from),
            files: files.clone(),
        };
        // Through a JSON value: its keys come out sorted, as in every experiment.json so far.
        let value = serde_json::to_value(&summary).map_err(io::Error::other)?;
        let bytes = serde_json::to_vec_pretty(&value).map_err(io::Error::other)?;
        write_atomic(&out.join("experiment.json"), &bytes)?;
        files.push("experiment.json".into());
        streamed.extend(files);
        Ok(streamed)
    }
}

/// Grains within this many d50 of the loaded faces do not vote in an experiment's band
/// analysis: against the rigid platens and the membrane nodes they rotate and shear from the
/// first strain increment, a boundary layer, not a band (measured on the reduced biaxial
/// specimen: L ≈ 2 on the rotations at 0.3 % strain in a slab along a platen).
pub const EXPERIMENT_BOUNDARY_D50: f64 = 2.0;

/// The shear-band analysis of the final state against the state at the start of loading.
fn band_analysis(reference: Option<&SimState>, dir: &Path, exp: &Experiment, st: &SimState, files: &mut Vec<String>) -> BandOutcome {
    let failed = |error: String| BandOutcome::Failed { error };
    if exp.load_start_step().is_none() {
        return failed("no loading stage was reached".into());
    }
    let Some(reference) = reference else {
        return failed("reading the load-start state: it was not saved".into());
    };
    let plane_strain = matches!(exp.plan.section, Section::PlaneStrain { .. });
    match analyse_band(reference, st, exp.plan.specimen_material, plane_strain, dir, BandScore::Auto, EXPERIMENT_BOUNDARY_D50) {
        Ok((summary, f)) => {
            files.extend(f);
            BandOutcome::Found(Box::new(summary))
        }
        Err(e) => failed(e),
    }
}

/// The band analysis of the state at the specimen's peak, `peak` as kept by
/// [`ExperimentFiles::record`], into `dir/band_peak/`; `None` when there is no peak or it is the
/// final state `st`.
fn peak_band_analysis(
    reference: Option<&SimState>,
    dir: &Path,
    exp: &Experiment,
    load: &[Measurement],
    peak: Option<(f64, SimState)>,
    st: &SimState,
    files: &mut Vec<String>,
) -> Option<BandOutcome> {
    let row = specimen_peak(load)?;
    let failed = |error: String| Some(BandOutcome::Failed { error });
    let Some((_, state)) = peak.filter(|p| p.0 == row.axial_stress) else {
        return failed(format!(
            "the state of the peak (strain {}) was not kept: the run resumed from a checkpoint after it; \
             `shearlab band DIR --step N` analyses a state saved with --save-states",
            row.axial_strain
        ));
    };
    if state.step == st.step {
        return None;
    }
    let mut written = vec![];
    let outcome = band_analysis(reference, &dir.join("band_peak"), exp, &state, &mut written);
    files.extend(written.into_iter().map(|f| format!("band_peak/{f}")));
    Some(outcome)
}

fn chart(path: &Path, title: &str, x: &str, y: &str, points: Vec<(f64, f64)>) -> io::Result<()> {
    let c = Chart {
        title: title.into(),
        x_label: x.into(),
        y_label: y.into(),
        series: vec![Series { label: String::new(), points, dashed: false }],
    };
    c.write_png(path).map_err(io::Error::other)
}

/// `grains.csv`: per grain at the end, SI (m, rad, J).
fn write_grains(out: &Path, exp: &Experiment, st: &SimState) -> io::Result<()> {
    let rotation = exp.rotation_since_load(st);
    let p = &st.particles;
    let header = ["id", "x", "y", "z", "radius", "material", "rot_x", "rot_y", "rot_z", "rotation", "dissipated", "broken_fraction"];
    let mut t = CsvStream::create(out.join("grains.csv"), header)?;
    for i in 0..p.len() {
        let (x, r) = (p.position[i], rotation[i]);
        t.record([
            i.to_string(),
            x.x.to_string(),
            x.y.to_string(),
            x.z.to_string(),
            p.radius[i].to_string(),
            st.materials[p.material[i] as usize].name.clone(),
            r.x.to_string(),
            r.y.to_string(),
            r.z.to_string(),
            r.norm().to_string(),
            p.dissipated[i].to_string(),
            st.bonds.broken_fraction(i).to_string(),
        ])?;
    }
    t.finish()
}

/// `bonds_broken.csv`: the break log (grains, creation and break time in s, step, mode,
/// position in m).
fn write_broken_bonds(out: &Path, st: &SimState) -> io::Result<()> {
    let mut t = CsvStream::create(out.join("bonds_broken.csv"), ["i", "j", "created", "broken", "step", "mode", "x", "y", "z"])?;
    for b in &st.bonds.broken {
        t.record([
            b.i.to_string(),
            b.j.to_string(),
            b.created.to_string(),
            b.broken.to_string(),
            b.step.to_string(),
            format!("{:?}", b.mode),
            b.position.x.to_string(),
            b.position.y.to_string(),
            b.position.z.to_string(),
        ])?;
    }
    t.finish()
}
