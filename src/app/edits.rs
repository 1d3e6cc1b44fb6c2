//! Edits of a running simulation: a UI queues them, [`apply_edits`] applies them in
//! `DemSystems::SyncIn`, before the tick's steps.
//!
//! An edit is checked by the scene loader's own rules: its value is read through the scene
//! file's checked type for that field (so a negative friction is refused with the loader's
//! "value -0.1 must be non-negative and finite"), the edited scene passes the loader's
//! cross-field check, and a material edit re-mixes the pair laws and refuses a time step above
//! the new critical one with the message [`Simulation::new`] gives. A refused edit changes
//! nothing; an accepted one changes the run's scene (so a reset keeps it) and is logged to
//! `edits.csv` in the run's folder (rewritten atomically: time, step, field, old, new).

use std::path::{Path, PathBuf};

use bevy::prelude::*;
use serde::de::DeserializeOwned;

use crate::app::runner::{DemExperiment, DemRecorder, DemSimulation, DemSystems};
use crate::dem::Simulation;
use crate::io::atomic::write_atomic;
use crate::io::scene::{DampingSpec, Dim, NonNegative, Positive, Restitution, Scene, SceneError, StageSpec};
use crate::lab::experiment::Experiment;

/// What an edit changes. Material edits name the material by its index in the scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EditField {
    /// Coulomb friction μ (static and dynamic together), 1.
    Friction { material: usize },
    /// Rolling shape factor c_s of (4.20), 1.
    RollingShape { material: usize },
    /// Normal damping as a target coefficient of restitution e, 1.
    Restitution { material: usize },
    /// Nominal axial strain rate of the loading stages, 1/s.
    StrainRate,
    /// Confining pressure of the confinement stages and the membranes, Pa.
    ConfiningPressure,
}

/// One queued edit, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edit {
    pub field: EditField,
    pub value: f64,
}

/// An accepted edit, as logged.
#[derive(Debug, Clone, PartialEq)]
pub struct EditRecord {
    /// s.
    pub time: f64,
    pub step: u64,
    /// The scene field it changed, e.g. `materials[0].static_friction`.
    pub field: String,
    pub old: f64,
    pub new: f64,
}

/// The queue and what became of each edit.
#[derive(Resource, Debug, Default)]
pub struct DemEdits {
    pub queue: Vec<Edit>,
    pub accepted: Vec<EditRecord>,
    /// The last refusal, for the UI.
    pub refused: Option<String>,
}

/// Reads `value` as the scene file reads the field: through its checked type.
fn checked<T: DeserializeOwned>(scene: &Scene, field: &str, value: f64) -> Result<T, SceneError> {
    let text = if value.is_nan() { "NaN".to_string() } else { format!("{value:?}") };
    ron::from_str::<T>(&text).map_err(|e| SceneError {
        file: scene.path.clone(),
        position: None,
        field: field.into(),
        message: e.code.to_string(),
    })
}

fn refuse(scene: &Scene, field: &str, message: String) -> SceneError {
    SceneError { file: scene.path.clone(), position: None, field: field.into(), message }
}

/// Checks `edit` against the scene and the running simulation and, if it passes, applies it
/// to both (and to the experiment). Returns the record, or the loader-style error; on error
/// nothing has changed.
pub fn apply_edit(
    scene: &mut Scene,
    sim: &mut Simulation,
    mut experiment: Option<&mut Experiment>,
    edit: Edit,
) -> Result<EditRecord, SceneError> {
    let u = scene.file.units;
    let mut edited = scene.clone();
    let (field, old) = match edit.field {
        EditField::Friction { material } | EditField::RollingShape { material } | EditField::Restitution { material } => {
            let Some(spec) = edited.file.materials.get_mut(material) else {
                return Err(refuse(scene, "materials", format!("no material {material} (the scene has {})", scene.file.materials.len())));
            };
            match edit.field {
                EditField::Friction { .. } => {
                    let field = format!("materials[{material}].static_friction");
                    if experiment.as_ref().is_some_and(|e| e.friction_suspended()) {
                        return Err(refuse(scene, &field, "friction is off while the confinement runs frictionless; edit it after".into()));
                    }
                    let v: NonNegative = checked(scene, &field, edit.value)?;
                    let old = spec.static_friction.0;
                    spec.static_friction = v;
                    spec.dynamic_friction = Some(v);
                    (field, old)
                }
                EditField::RollingShape { .. } => {
                    let field = format!("materials[{material}].rolling_shape");
                    let v: NonNegative = checked(scene, &field, edit.value)?;
                    (field, std::mem::replace(&mut spec.rolling_shape, v).0)
                }
                _ => {
                    let field = format!("materials[{material}].normal_damping");
                    let v: Restitution = checked(scene, &field, edit.value)?;
                    let old = match spec.normal_damping {
                        DampingSpec::Restitution(e) => e.0,
                        _ => f64::NAN,
                    };
                    spec.normal_damping = DampingSpec::Restitution(v);
                    (field, old)
                }
            }
        }
        EditField::StrainRate => {
            let factor = u.factor(Dim::AngularVelocity);
            let Some((k, rate)) = edited.file.stages.iter_mut().enumerate().find_map(|(k, s)| match s {
                StageSpec::Load { strain_rate, .. } => Some((k, strain_rate)),
                _ => None,
            }) else {
                return Err(refuse(scene, "stages", "the scene has no Load stage".into()));
            };
            let field = format!("stages[{k}].strain_rate");
            let old = *rate * factor;
            *rate = edit.value / factor;
            (field, old)
        }
        EditField::ConfiningPressure => {
            let factor = u.factor(Dim::Stress);
            let Some((k, pressure)) = edited.file.stages.iter_mut().enumerate().find_map(|(k, s)| match s {
                StageSpec::Confine { pressure, .. } => Some((k, pressure)),
                _ => None,
            }) else {
                return Err(refuse(scene, "stages", "the scene has no Confine stage".into()));
            };
            let field = format!("stages[{k}].pressure");
            let v: Positive = checked(scene, &field, edit.value / factor)?;
            (field, std::mem::replace(pressure, v).0 * factor)
        }
    };
    edited.check()?;
    match edit.field {
        EditField::Friction { .. } | EditField::RollingShape { .. } | EditField::Restitution { .. } => {
            // The simulation's materials may differ from the scene's (a stage's own changes are
            // kept): only the edited material is replaced, by its edited version in SI.
            let material = match edit.field {
                EditField::Friction { material } | EditField::RollingShape { material } | EditField::Restitution { material } => material,
                _ => unreachable!(),
            };
            let mut materials = sim.state.materials.clone();
            materials[material] = edited.materials()[material].clone();
            sim.try_set_materials(materials).map_err(|e| refuse(scene, &field, e.to_string()))?;
        }
        EditField::StrainRate => {
            if let Some(exp) = experiment.as_mut() {
                exp.set_strain_rate(sim, edit.value).map_err(|m| refuse(scene, &field, m))?;
            }
        }
        EditField::ConfiningPressure => {
            if let Some(exp) = experiment.as_mut() {
                exp.set_confining_pressure(sim, edit.value).map_err(|m| refuse(scene, &field, m))?;
            }
        }
    }
    *scene = edited;
    Ok(EditRecord { time: sim.state.time, step: sim.state.step, field, old, new: edit.value })
}

/// `edits.csv` of the accepted edits.
pub fn edits_csv(records: &[EditRecord]) -> String {
    let mut s = String::from("time_s,step,field,old,new\n");
    for r in records {
        s.push_str(&format!("{:e},{},{},{:e},{:e}\n", r.time, r.step, r.field, r.old, r.new));
    }
    s
}

/// Writes the log of `records` into `dir/edits.csv` (atomically).
pub fn write_edits(dir: &Path, records: &[EditRecord]) -> std::io::Result<PathBuf> {
    let path = dir.join("edits.csv");
    write_atomic(&path, edits_csv(records).as_bytes())?;
    Ok(path)
}

/// The edit queue ([`DemEdits`]) and [`apply_edits`] in `DemSystems::SyncIn`, after the
/// controls; add it after [`crate::app::runner::DemPlugin`].
pub struct EditsPlugin;

impl Plugin for EditsPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<DemEdits>().add_systems(FixedUpdate, apply_edits.in_set(DemSystems::SyncIn));
    }
}

/// Applies the queued edits (`DemSystems::SyncIn`).
pub fn apply_edits(
    mut edits: ResMut<DemEdits>,
    mut sim: ResMut<DemSimulation>,
    mut rec: ResMut<DemRecorder>,
    mut experiment: Option<ResMut<DemExperiment>>,
) {
    if edits.queue.is_empty() {
        return;
    }
    let queue = std::mem::take(&mut edits.queue);
    for edit in queue {
        let scene = rec.scene_mut();
        match apply_edit(scene, &mut sim.0, experiment.as_mut().map(|e| &mut e.0), edit) {
            Ok(record) => {
                edits.accepted.push(record);
                edits.refused = None;
                if let Err(e) = write_edits(rec.dir(), &edits.accepted) {
                    edits.refused = Some(format!("the edit was applied but {}: {e}", rec.dir().join("edits.csv").display()));
                }
            }
            Err(e) => edits.refused = Some(e.to_string()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Scene {
        Scene::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/biaxial_unbonded_small.ron"))).expect("the shipped scene loads")
    }

    fn small_sim(scene: &Scene) -> (Simulation, Experiment) {
        let (mut sim, plan) = scene.build_experiment(1).expect("builds");
        let exp = Experiment::start(plan.expect("a staged scene"), &mut sim);
        (sim, exp)
    }

    #[test]
    fn a_negative_friction_is_refused_with_the_loaders_message() {
        let mut sc = scene();
        let (mut sim, mut exp) = small_sim(&sc);
        let before = sim.state.materials.clone();
        let e = apply_edit(&mut sc, &mut sim, Some(&mut exp), Edit { field: EditField::Friction { material: 0 }, value: -0.1 })
            .expect_err("negative friction");
        assert_eq!(e.field, "materials[0].static_friction");
        assert!(e.to_string().contains("value -0.1 must be non-negative and finite"), "{e}");
        assert_eq!(sim.state.materials, before, "a refused edit changes nothing");
        let e = apply_edit(&mut sc, &mut sim, Some(&mut exp), Edit { field: EditField::Restitution { material: 0 }, value: f64::NAN })
            .expect_err("NaN restitution");
        assert!(e.to_string().contains("must lie in (0, 1]"), "{e}");
    }

    #[test]
    fn an_accepted_friction_edit_remixes_the_pair_laws_and_changes_the_scene() {
        let mut sc = scene();
        let (mut sim, mut exp) = small_sim(&sc);
        let mat = exp.plan.specimen_material as usize;
        let friction = |sim: &Simulation| sim.pair_table().get(mat as u16, mat as u16).static_friction;
        let r = apply_edit(&mut sc, &mut sim, Some(&mut exp), Edit { field: EditField::Friction { material: mat }, value: 0.25 })
            .expect("a valid friction");
        assert_eq!(r.new, 0.25);
        assert_eq!(friction(&sim), 0.25, "the mixed pair law follows the edit");
        assert_eq!(sc.file.materials[mat].static_friction.0, 0.25, "a reset keeps the edit");
        assert!(edits_csv(&[r]).lines().nth(1).is_some_and(|l| l.ends_with(",materials[0].static_friction,2.4e-1,2.5e-1")));
    }

    #[test]
    fn a_softer_restitution_that_lowers_the_critical_step_below_dt_is_refused() {
        // A restitution edit changes D_n and with it the damped limit (2/ω)(√(1+ζ²) − ζ): an
        // edit that puts Δt above it must be refused with the loader's message.
        let mut sc = scene();
        let (mut sim, mut exp) = small_sim(&sc);
        let limit = sim.critical_time_step().smallest().expect("a limit").dt;
        sim.state.dt = 0.999 * limit;
        let e = apply_edit(&mut sc, &mut sim, Some(&mut exp), Edit { field: EditField::Restitution { material: 0 }, value: 0.01 })
            .expect_err("heavier damping lowers the limit below dt");
        assert!(e.to_string().contains("exceeds the critical step"), "{e}");
    }

    #[test]
    fn the_strain_rate_and_pressure_reach_the_experiment_and_a_zero_rate_is_refused() {
        let mut sc = scene();
        let (mut sim, mut exp) = small_sim(&sc);
        let e = apply_edit(&mut sc, &mut sim, Some(&mut exp), Edit { field: EditField::StrainRate, value: 0.0 }).expect_err("zero rate");
        assert!(e.to_string().contains("must be non-zero and finite"), "{e}");
        apply_edit(&mut sc, &mut sim, Some(&mut exp), Edit { field: EditField::StrainRate, value: 2.0 }).expect("a rate");
        assert!(
            exp.plan.stages.iter().any(|s| matches!(s, crate::lab::experiment::Stage::Load { strain_rate, .. } if *strain_rate == 2.0))
        );
        apply_edit(&mut sc, &mut sim, Some(&mut exp), Edit { field: EditField::ConfiningPressure, value: 2e5 }).expect("a pressure");
        assert!(exp.plan.stages.iter().any(|s| matches!(s, crate::lab::experiment::Stage::Confine { pressure, .. } if *pressure == 2e5)));
        let e = apply_edit(&mut sc, &mut sim, Some(&mut exp), Edit { field: EditField::ConfiningPressure, value: -1.0 })
            .expect_err("negative pressure");
        assert!(e.to_string().contains("must be positive and finite"), "{e}");
    }
}
