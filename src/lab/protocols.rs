//! Loading protocols of a quasi-static test, compared on one prepared specimen (issue #14's
//! biaxial suite): the time step, the strain rate and mass scaling, each as a factor on the
//! scene's own, and what each costs in wall time and changes in the result.
//!
//! The specimen is prepared once (every stage before the loading, as the scene scripts them)
//! and each protocol loads a copy of it from the start of loading, so that the protocols differ
//! in their loading only:
//! - **time step**: Δt = `step_factor` × the scene's step (a `FractionOfCritical(f)` scene's
//!   step is f × the set-up estimate, so this is f × `step_factor`);
//! - **strain rate**: `rate_factor` × the scene's nominal rate ε̇;
//! - **mass scaling**: every particle's mass and rotational inertia × `mass_factor` = s
//!   (the specimen's density with them, so the inertial number I = ε̇ d50 √(ρ/p) reads the
//!   scaled ρ), the step × √s (the critical step grows with √m), and the velocities of the
//!   prepared state ÷ √s and its clock × √s: the state that the same preparation reaches in √s
//!   times the time, so the kinetic energy, and the energy guard's window, stay as they were.
//!
//! Mass scaling is the strain rate in disguise. With restitution-based damping (c = 2ζ√(m*k),
//! ζ set by e), no background damping and no gravity, every force depends on the positions and
//! on velocities only through c v; masses × s and time × √s leave the equations of motion
//! unchanged. Mass × s at rate ε̇ is then the same run as mass × 1 at rate √s ε̇, position for
//! position at the same strain: the suite's point "mass × 4" lies on "rate × 2" (with powers of
//! 4 and 2 every scaled product is exact, so the two agree bit for bit;
//! `tests/suite/accuracy.rs` asserts it). With a fixed D_n (`Coefficient`, Table 5.1's
//! 100 N·s/m) the damping ratio falls as 1/√s instead and the two differ.
//!
//! Each protocol reports what `experiment.csv` and `experiment.json` would: the peak axial
//! stress, the stress at 5 % axial strain (interpolated between rows), the strength angles and
//! the band at the end ([`analyse_specimen_band`] from the start of loading), with the wall
//! time of its loading and the energy-balance residual over it.

use std::time::Instant;

use crate::analysis::specimen_band::{BandScore, BandSummary, analyse_specimen_band};
use crate::dem::sim::SimCheckpoint;
use crate::dem::state::StepEstimate;
use crate::dem::{SimState, Simulation};
use crate::lab::experiment::{Experiment, ExperimentPlan, Measurement, StageKind, StrengthAngles, smoothed_peak};

/// One loading protocol, as factors on the scene's own (1, 1, 1: the scene as shipped).
#[derive(Debug, Clone, PartialEq)]
pub struct Protocol {
    /// Short name for tables and legends, e.g. `rate x0.5`.
    pub label: String,
    /// Time step over the scene's, 1.
    pub step_factor: f64,
    /// Strain rate over the scene's, 1.
    pub rate_factor: f64,
    /// Mass (density) of every particle over the scene's, 1.
    pub mass_factor: f64,
    /// `Some(s)`: the step follows the running critical step, Δt = s × it, set at every row
    /// (from the first, at most one interval into the loading) as a scene's `time_step: Auto(s)`
    /// does; `step_factor` is then unused.
    pub auto_safety: Option<f64>,
    /// The running estimate the step follows and is checked against; `None` keeps the scene's
    /// (`Auto`: the bound, `AutoModes`: the fastest mode).
    pub estimate: Option<StepEstimate>,
}

impl Protocol {
    /// The protocol of a scene whose step is `auto_safety` = `time_step: Auto(s)` (`None`: a
    /// fixed step).
    pub fn scene(auto_safety: Option<f64>) -> Protocol {
        Protocol { label: "scene".into(), step_factor: 1.0, rate_factor: 1.0, mass_factor: 1.0, auto_safety, estimate: None }
    }
}

/// A specimen prepared for loading: the state at the start of the loading stage, what the
/// simulation needs to go on from it bit for bit, and the experiment there.
pub struct Prepared {
    pub state: SimState,
    checkpoint: SimCheckpoint,
    experiment: Experiment,
    /// The scene's output interval, s: rows come at its strain increment, ε̇ × interval.
    pub output_interval: f64,
    /// The time of the runner's next row after the start of loading, s.
    next_row: f64,
    /// The scene's `time_step: Auto(s)`, if it has one: the step set to s × the running
    /// critical step at every row, as the runner does.
    pub auto_safety: Option<f64>,
    /// The scene's nominal strain rate of the loading, 1/s (signed: compression positive).
    pub strain_rate: f64,
    /// Steps and wall seconds the preparation took.
    pub steps: u64,
    pub wall_seconds: f64,
}

/// Runs every stage before the loading stage of `plan` on `sim` as the runner does (a step,
/// then [`Experiment::after_step`]; at each row of the clock `output_interval` an experiment
/// row and, with `auto_safety` = `Some(s)`, the step set to s × the running critical step) and
/// keeps the state where loading starts.
pub fn prepare(mut sim: Simulation, plan: ExperimentPlan, output_interval: f64, auto_safety: Option<f64>) -> Result<Prepared, String> {
    let strain_rate = plan
        .stages
        .iter()
        .find_map(|s| match s {
            crate::lab::experiment::Stage::Load { strain_rate, .. } => Some(*strain_rate),
            _ => None,
        })
        .ok_or("the scene has no Load stage to compare protocols on")?;
    let started = Instant::now();
    let step0 = sim.state.step;
    let mut exp = Experiment::start(plan, &mut sim);
    // Rows as the runner records them (at t = 0, then at the first step past each multiple of
    // the interval): which grains a row finds with the specimen enters the loading's reference.
    let mut next_row = 0.0;
    while exp.stage().map(|s| s.kind()) != Some(StageKind::Load) {
        if exp.finished {
            return Err("the experiment finished before its Load stage".into());
        }
        if sim.state.time >= next_row - 0.5 * sim.state.dt {
            sim.follow_running_step(auto_safety);
            exp.record(&sim.state);
            while sim.state.time >= next_row - 0.5 * sim.state.dt {
                next_row += output_interval;
            }
        }
        sim.step().map_err(|e| format!("preparing the specimen: {e}"))?;
        // As the runner, in its order: the step checked against the limit between rows, and
        // lowered where a new stage changed the stiffness (bonds made).
        sim.check_step_against_running_limit(auto_safety);
        exp.after_step_with_auto_step(&mut sim, output_interval, auto_safety);
    }
    // The runner records a row before the first loading step; so does each protocol.
    let _ = exp.take_reference_request();
    Ok(Prepared {
        steps: sim.state.step - step0,
        wall_seconds: started.elapsed().as_secs_f64(),
        checkpoint: sim.checkpoint(),
        state: sim.state,
        experiment: exp,
        output_interval,
        next_row,
        auto_safety,
        strain_rate,
    })
}

/// What one protocol's loading gave.
#[derive(Debug, Clone)]
pub struct ProtocolResult {
    pub protocol: Protocol,
    /// Time step, s (the last one, for an automatic step), and strain rate, 1/s, it loaded with.
    pub dt: f64,
    pub strain_rate: f64,
    /// Steps and wall seconds of the loading.
    pub steps: u64,
    pub wall_seconds: f64,
    /// One row per strain increment ε̇₀ × interval (the scene's rows' increment), from the start.
    pub rows: Vec<Measurement>,
    /// Largest axial stress over the rows, Pa, and its strain: `experiment.json`'s peak. At a
    /// fast rate it is the start-up spike of the drive's ramp, not the specimen's strength.
    pub peak_stress: f64,
    pub peak_strain: f64,
    /// The specimen's peak: the largest running mean of the axial stress over
    /// [`crate::lab::experiment::SMOOTHING_STRAIN`] of strain, past [`crate::lab::experiment::START_STRAIN`], Pa, and its strain ([`smoothed_peak`]).
    pub smoothed_peak: Option<(f64, f64)>,
    /// Mean axial stress over the rows within ±1 % of 5 % axial strain, Pa ([`MID_STRAIN`]);
    /// `None` if loading stopped before 6 %.
    pub stress_at_5_percent: Option<f64>,
    /// Mean inertial number over the rows from the specimen's (smoothed) peak on (the quasi-static measure at the
    /// band's formation).
    pub inertial_number: f64,
    pub angles: Option<StrengthAngles>,
    /// The band at the end of loading, from the start of loading.
    pub band: Option<BandSummary>,
    /// Why no band was found, if none was.
    pub band_error: Option<String>,
    /// Energy-balance residual over the loading over the energy supplied in it, 1.
    pub residual: f64,
    /// Largest Δt over the running critical step ([`Simulation::running_critical_step`]) at the
    /// rows, 1: where the step stands against the contact network's stability limit.
    pub largest_dt_ratio: f64,
    /// Why the loading stopped early (the guard, a bad state), if it did.
    pub failed: Option<String>,
    /// The state at the end of loading.
    pub end: SimState,
}

/// Strain about which [`ProtocolResult::stress_at_5_percent`] is averaged, ± 1 %.
pub const MID_STRAIN: f64 = 0.05;

/// Loads a copy of `prepared` under `protocol` to the end of the Load stage, on `threads`.
/// The band is measured on the grains of the specimen's material, `boundary_d50` d50 of the
/// loaded faces out of the vote.
pub fn load(prepared: &Prepared, protocol: &Protocol, threads: usize, boundary_d50: f64) -> Result<ProtocolResult, String> {
    let s = protocol.mass_factor;
    let positive = |x: f64| x > 0.0 && x.is_finite();
    if !(positive(s) && positive(protocol.step_factor) && positive(protocol.rate_factor) && protocol.auto_safety.is_none_or(positive)) {
        return Err(format!("protocol {}: every factor must be positive and finite: {protocol:?}", protocol.label));
    }
    let mut state = prepared.state.clone();
    if let Some(estimate) = protocol.estimate {
        state.step_estimate = estimate;
    }
    scale_masses(&mut state, s);
    let root = s.sqrt();
    state.dt *= protocol.step_factor * root;
    // A step beyond the scene's is a stability study: it may pass the set-up estimate (step × 2
    // of AutoModes(0.8) is 1.6 × the fastest mode's limit), and the guard, not the set-up
    // check, then says where it fails (the suite's `failed` column).
    if protocol.step_factor > 1.0 {
        state.allow_above_critical = true;
    }
    let mut sim = Simulation::resume(state, prepared.checkpoint.clone(), threads).map_err(|e| format!("{}: {e}", protocol.label))?;
    // A protocol on another estimate than the scene's starts from its own step: the prepared
    // step of AutoModes(0.8) is 1.23 × the bound that `auto 0.9` follows, and would stay
    // until the first check 500 steps in.
    if protocol.estimate.is_some_and(|e| e != prepared.state.step_estimate) {
        sim.follow_running_step(protocol.auto_safety);
    }
    let mut exp = prepared.experiment.clone();
    // The clock scales with the masses' √s too, so the loading's elapsed time, hence its
    // ramp, is that of the unscaled run times √s exactly.
    sim.state.time *= root;
    exp.rescale_time(root);
    let rate = prepared.strain_rate * protocol.rate_factor;
    exp.set_strain_rate(&mut sim, rate)?;
    // Rows at the scene's strain increment and in the phase of its rows (the strain the runner's
    // next row comes at): the scene's own protocol takes its rows, hence its automatic step's
    // changes, at the runner's steps. The guard checks over one row.
    let interval = prepared.output_interval / protocol.rate_factor;
    let same_clock = protocol.rate_factor == 1.0 && s == 1.0;
    let mut row_time =
        if same_clock { prepared.next_row } else { sim.state.time + (prepared.next_row - prepared.state.time) / protocol.rate_factor };
    sim.set_guard_window((interval / sim.state.dt).round() as u64);
    let (step0, e0) = (sim.state.step, sim.state.energy.clone());
    let started = Instant::now();
    // A row due where loading starts (the preparation ended on it) is taken before the first step.
    if sim.state.time >= row_time - 0.5 * sim.state.dt {
        sim.follow_running_step(protocol.auto_safety);
        while sim.state.time >= row_time - 0.5 * sim.state.dt {
            row_time += interval;
        }
    }
    let mut rows = vec![exp.record(&sim.state).measurement];
    let mut largest_dt_ratio = sim.running_critical_step().map_or(0.0, |l| sim.state.dt / l.dt);
    let mut failed = None;
    while !exp.finished && exp.stage().is_some_and(|s| s.kind() == StageKind::Load) {
        if let Err(e) = sim.step() {
            failed = Some(e.to_string());
            break;
        }
        sim.check_step_against_running_limit(protocol.auto_safety);
        exp.after_step_with_auto_step(&mut sim, interval, protocol.auto_safety);
        if sim.state.time >= row_time - 0.5 * sim.state.dt && !exp.finished {
            // An automatic step is set at rows (deterministic), from the state there; between
            // rows it may only fall (stages, every AUTO_STEP_CHECK_STEPS steps).
            largest_dt_ratio = largest_dt_ratio.max(sim.follow_running_step(protocol.auto_safety));
            rows.push(exp.record(&sim.state).measurement);
            while sim.state.time >= row_time - 0.5 * sim.state.dt {
                row_time += interval;
            }
        }
    }
    if failed.is_none() && rows.last().is_none_or(|m| m.axial_strain != exp.last().axial_strain) {
        rows.push(exp.record(&sim.state).measurement);
    }
    let wall_seconds = started.elapsed().as_secs_f64();
    let e = &sim.state.energy;
    let supplied = (e.energy_input - e0.energy_input).max(f64::MIN_POSITIVE);
    let residual = (e.balance_residual() - e0.balance_residual()) / supplied;
    let peak = rows.iter().copied().max_by(|a, b| a.axial_stress.total_cmp(&b.axial_stress)).unwrap_or_default();
    let smoothed = smoothed_peak(&rows);
    let from = smoothed.map_or(peak.axial_strain, |p| p.1);
    let after_peak: Vec<f64> = rows.iter().filter(|m| m.axial_strain >= from).map(|m| m.inertial_number).collect();
    let inertial_number = after_peak.iter().sum::<f64>() / after_peak.len().max(1) as f64;
    let (band, band_error) = match analyse_specimen_band(
        &prepared.state,
        &sim.state,
        exp.plan.specimen_material,
        matches!(exp.plan.section, crate::prep::specimen::Section::PlaneStrain { .. }),
        BandScore::Auto,
        boundary_d50,
    ) {
        Ok(b) => (Some(b.summary), None),
        Err(e) => (None, Some(e)),
    };
    Ok(ProtocolResult {
        protocol: protocol.clone(),
        dt: sim.state.dt,
        strain_rate: rate,
        steps: sim.state.step - step0,
        wall_seconds,
        peak_stress: peak.axial_stress,
        peak_strain: peak.axial_strain,
        smoothed_peak: smoothed,
        stress_at_5_percent: mean_over(&rows, MID_STRAIN - 0.01, MID_STRAIN + 0.01),
        inertial_number,
        angles: StrengthAngles::of(&rows),
        rows,
        band,
        band_error,
        residual,
        largest_dt_ratio,
        failed,
        end: sim.state,
    })
}

/// Masses and rotational inertias of every particle × `s`, their velocities (prescribed ones
/// too) ÷ √s, and the density of every material × `s` ([`Protocol::mass_factor`]). A
/// prescribed particle's mass does not enter its contacts (it is infinitely heavy there), but
/// it enters the kinetic energy, which must scale as the free ones' does.
fn scale_masses(state: &mut SimState, s: f64) {
    if s == 1.0 {
        return;
    }
    let root = s.sqrt();
    let p = &mut state.particles;
    for i in 0..p.len() {
        p.mass[i] *= s;
        p.inertia[i] *= s;
        p.velocity[i] /= root;
        p.angular_velocity[i] /= root;
        let m = &mut p.motion[i];
        m.velocity = m.velocity.map(|v| v / root);
        m.angular_velocity = m.angular_velocity.map(|w| w / root);
    }
    for m in &mut state.materials {
        m.density *= s;
    }
}

/// The mean axial stress of the rows with axial strain in [`from`, `to`], Pa; `None` unless
/// the rows reach `to`.
pub fn mean_over(rows: &[Measurement], from: f64, to: f64) -> Option<f64> {
    if rows.iter().all(|m| m.axial_strain < to) {
        return None;
    }
    let inside: Vec<f64> = rows.iter().filter(|m| m.axial_strain >= from && m.axial_strain <= to).map(|m| m.axial_stress).collect();
    (!inside.is_empty()).then(|| inside.iter().sum::<f64>() / inside.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(strain: f64, stress: f64) -> Measurement {
        Measurement { axial_strain: strain, axial_stress: stress, ..Default::default() }
    }

    #[test]
    fn the_smoothed_peak_skips_the_start_up_spike_and_averages_one_percent_of_strain() {
        // A spike at 0.1 % strain (the drive's start), then a plateau with one noisy row, rows
        // 0.15 % apart: ±0.5 % holds three rows either side, with no row at the window's edge.
        let mut rows = vec![row(0.0, 0.0), row(0.001, 9.0)];
        rows.extend((1..=30).map(|k| row(0.0015 * f64::from(k) + 0.004, if k == 10 { 3.0 } else { 2.0 })));
        let (peak, at) = smoothed_peak(&rows).unwrap();
        // The noisy row at 1.9 % lifts the means of the 7 rows within ±0.45 % of it by 1/7; the
        // spike (past the start-up cut it would lift them by 7/7) is left out.
        assert!((peak - (2.0 + 1.0 / 7.0)).abs() < 1e-12, "{peak}");
        assert!((0.014..=0.024).contains(&at), "{at}");
        assert_eq!(mean_over(&rows, 0.02, 0.03), Some(2.0));
        assert_eq!(mean_over(&rows, 0.02, 0.05), None, "the rows end at 4.9 %");
    }
}
