//! `shearlab accuracy --suite impact`: what the time step and the contact-method choices cost
//! against what they get wrong, on the elastic head-on impact of two glass spheres of Chung &
//! Ooi's test 1 (verification case CO-T1-glass: r = 10 mm, E = 48 GPa, ν = 0.2,
//! ρ = 2 800 kg/m³, ±10 m/s), measured in one run on this machine (issue #14, its first suite).
//!
//! Series (one row per step size Δt = t_c/N, N steps per analytic contact duration t_c):
//! - `hertz elastic`: Hertz, no damping; errors against the analytic Hertz impact
//!   ([`HertzImpact`]): contact duration, peak force, rebound speed (v_out/v_in against 1);
//! - `hertz e=0.5 explicit` / `hertz e=0.5 implicit`: `Restitution(0.5)` with the dashpot in
//!   the explicit force or solved after the kick ([`DashpotScheme`]); duration and peak force
//!   against the same series at [`REFERENCE_STEPS`] steps per contact, the rebound against the
//!   target 0.5 (the force-end mapping makes it exact for the continuous contact);
//! - `linear (matched t_c)`: a linear spring k = m*(π/t_c)² with the Hertz duration; its
//!   errors against the analytic Hertz impact are the model's, not the step's (the floor no
//!   step removes: the linear force peaks lower and the shape differs).
//!
//! Velocity Verlet's stability limit at the stiffest point of the contact, 2/ω_max
//! ([`HertzImpact::verlet_limit`]), lies near N = 2; the rows give Δt over it. Cost is the
//! wall time of one impact (mean over repeats totalling at least 20 ms) and its step count.

use std::path::Path;
use std::time::Instant;

use nalgebra::Vector3;
use serde::Serialize;

use crate::dem::material::{Material, NormalDamping, NormalLawKind};
use crate::dem::state::DashpotScheme;
use crate::dem::{SimState, Simulation};
use crate::io::atomic::write_atomic;
use crate::io::chart::{Chart, Series};
pub use crate::lab::impact::co_t1::analytic;
use crate::lab::impact::co_t1::{DENSITY, POISSON, RADIUS, SPEED, YOUNGS, mass};
use crate::lab::impact::{Impact, pair_force, pair_overlap, record_impact};

/// Steps per contact of the reference run of a damped series.
pub const REFERENCE_STEPS: f64 = 4000.0;

/// Steps per contact of the sweep: from beyond Verlet's limit (N ≈ 2) to converged.
pub const STEPS_PER_CONTACT: [f64; 11] = [1.5, 2.0, 3.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0];

/// The methods compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ImpactMethod {
    HertzElastic,
    HertzExplicitDashpot,
    HertzImplicitDashpot,
    LinearMatched,
}

impl ImpactMethod {
    pub const ALL: [ImpactMethod; 4] =
        [ImpactMethod::HertzElastic, ImpactMethod::HertzExplicitDashpot, ImpactMethod::HertzImplicitDashpot, ImpactMethod::LinearMatched];

    pub fn label(&self) -> &'static str {
        match self {
            ImpactMethod::HertzElastic => "hertz elastic",
            ImpactMethod::HertzExplicitDashpot => "hertz e=0.5 explicit",
            ImpactMethod::HertzImplicitDashpot => "hertz e=0.5 implicit",
            ImpactMethod::LinearMatched => "linear (matched t_c)",
        }
    }

    /// The restitution the method aims at.
    pub fn target_restitution(&self) -> f64 {
        match self {
            ImpactMethod::HertzExplicitDashpot | ImpactMethod::HertzImplicitDashpot => 0.5,
            _ => 1.0,
        }
    }
}

/// One measured point.
#[derive(Debug, Clone, Serialize)]
pub struct ImpactRow {
    pub method: ImpactMethod,
    /// N = t_c/Δt with the analytic Hertz t_c.
    pub steps_per_contact: f64,
    /// Δt, s, and Δt over Verlet's limit at the contact's stiffest point.
    pub dt: f64,
    pub dt_over_limit: f64,
    /// Steps until the contact ended and wall seconds of one impact.
    pub steps: u64,
    pub wall_seconds: f64,
    /// Relative errors of the contact duration, the peak force and the rebound
    /// (|e_realised − e_target|/e_target, e = v_out/v_in).
    pub duration_error: f64,
    pub peak_force_error: f64,
    pub rebound_error: f64,
    /// The realised restitution v_out/v_in.
    pub restitution: f64,
    /// Why the run failed (the guard stopped it, or the contact never ended); the errors are
    /// then NaN: the method fails at this step.
    pub failed: Option<String>,
}

fn state(method: ImpactMethod, dt: f64) -> SimState {
    let h = analytic();
    let mut glass = Material::elastic("glass", DENSITY, YOUNGS, POISSON);
    match method {
        ImpactMethod::HertzElastic => {}
        ImpactMethod::HertzExplicitDashpot | ImpactMethod::HertzImplicitDashpot => {
            glass.normal_damping = NormalDamping::Restitution(0.5);
        }
        ImpactMethod::LinearMatched => {
            glass.normal_law = NormalLawKind::Linear;
            glass.linear_stiffness = Some(0.5 * mass() * (std::f64::consts::PI / h.duration).powi(2));
        }
    }
    let mut st = SimState::new(vec![glass], dt, 0.1 * RADIUS, 1);
    // The sweep passes the Rayleigh step (N ≈ 3) on purpose: that estimate is the packing's,
    // while a lone pair is limited by its contact's own stiffness (2/ω_max, N ≈ 2).
    st.allow_above_critical = true;
    if method == ImpactMethod::HertzImplicitDashpot {
        st.normal_dashpot = DashpotScheme::Implicit;
    }
    // Apart by a tenth of the peak overlap: the contact starts within the first steps.
    let gap = 0.1 * h.peak_overlap;
    let a = st.particles.push(Vector3::new(-RADIUS - 0.5 * gap, 0.0, 0.0), RADIUS, DENSITY, 0);
    let b = st.particles.push(Vector3::new(RADIUS + 0.5 * gap, 0.0, 0.0), RADIUS, DENSITY, 0);
    st.particles.velocity[a] = Vector3::new(SPEED, 0.0, 0.0);
    st.particles.velocity[b] = Vector3::new(-SPEED, 0.0, 0.0);
    st
}

/// One impact of `method` at N steps per contact: the measurement, the rebound v_out/v_in and
/// the wall seconds it took (one run).
fn impact(method: ImpactMethod, n: f64) -> Result<(Impact, f64, f64), String> {
    let dt = analytic().duration / n;
    let started = Instant::now();
    let mut sim = Simulation::new(state(method, dt), 1).map_err(|e| e.to_string())?;
    let max_steps = (20.0 * n) as u64 + 100;
    let got = record_impact(&mut sim, pair_overlap, pair_force, max_steps)?;
    let v = &sim.state.particles.velocity;
    let rebound = (v[1].x - v[0].x) / (2.0 * SPEED);
    Ok((got, rebound, started.elapsed().as_secs_f64()))
}

/// The sweep of [`STEPS_PER_CONTACT`] (or `steps`) for every method.
pub fn impact_suite(steps: &[f64]) -> Result<Vec<ImpactRow>, String> {
    let h = analytic();
    let limit = h.verlet_limit(0.5 * mass());
    let mut rows = vec![];
    for method in ImpactMethod::ALL {
        let (ref_duration, ref_force) = match method {
            ImpactMethod::HertzExplicitDashpot | ImpactMethod::HertzImplicitDashpot => {
                let (r, _, _) = impact(method, REFERENCE_STEPS).map_err(|e| format!("{} reference: {e}", method.label()))?;
                (r.duration, r.peak_force)
            }
            _ => (h.duration, h.peak_force),
        };
        for &n in steps {
            let row = |steps, wall_seconds, errors: [f64; 4], failed| ImpactRow {
                method,
                steps_per_contact: n,
                dt: h.duration / n,
                dt_over_limit: h.duration / n / limit,
                steps,
                wall_seconds,
                duration_error: errors[0],
                peak_force_error: errors[1],
                rebound_error: errors[2],
                restitution: errors[3],
                failed,
            };
            let (got, rebound, first) = match impact(method, n) {
                Ok(x) => x,
                Err(e) => {
                    rows.push(row(0, f64::NAN, [f64::NAN; 4], Some(e)));
                    continue;
                }
            };
            // Repeat until 20 ms have been timed: one impact of a few steps takes microseconds.
            let (mut total, mut runs) = (first, 1u32);
            while total < 0.02 {
                total += impact(method, n)?.2;
                runs += 1;
            }
            let target = method.target_restitution();
            let errors = [
                (got.duration / ref_duration - 1.0).abs(),
                (got.peak_force / ref_force - 1.0).abs(),
                (rebound / target - 1.0).abs(),
                rebound,
            ];
            rows.push(row(got.steps, total / f64::from(runs), errors, None));
        }
    }
    Ok(rows)
}

/// A chart that could not be drawn, as the I/O error the suites' writers return.
fn chart_io(e: crate::io::chart::ChartError) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

/// Writes `accuracy_impact.csv` and the charts `accuracy_impact_cost.png` (peak-force error
/// against wall time per impact) and `accuracy_impact_step.png` (every error against the steps
/// per contact) into `out`, atomically; returns the file names.
pub fn write_impact_suite(out: &Path, rows: &[ImpactRow]) -> std::io::Result<Vec<String>> {
    std::fs::create_dir_all(out)?;
    let mut csv = String::from(
        "method,steps_per_contact,dt_s,dt_over_verlet_limit,steps,wall_seconds,duration_error,peak_force_error,rebound_error,restitution,failed\n",
    );
    for r in rows {
        csv += &format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            r.method.label(),
            r.steps_per_contact,
            r.dt,
            r.dt_over_limit,
            r.steps,
            r.wall_seconds,
            r.duration_error,
            r.peak_force_error,
            r.rebound_error,
            r.restitution,
            // One field: the message without commas, quotes or line breaks.
            r.failed.as_deref().map_or(String::new(), |m| m.replace([',', '"', '\n'], " "))
        );
    }
    write_atomic(&out.join("accuracy_impact.csv"), csv.as_bytes())?;
    // Log–log on linear axes: log10 of both; a zero error (exact to rounding) is left out.
    let lg = |x: f64| if x > 0.0 { x.log10() } else { f64::NAN };
    let series = |f: &dyn Fn(&ImpactRow) -> (f64, f64), suffix: &str| -> Vec<Series> {
        ImpactMethod::ALL
            .iter()
            .map(|m| Series {
                label: format!("{}{suffix}", m.label()),
                points: rows.iter().filter(|r| r.method == *m).map(|r| f(r)).collect(),
                dashed: false,
            })
            .collect()
    };
    let cost = Chart {
        title: "CO-T1 impact: peak-force error against the cost of one impact".into(),
        x_label: "log10 wall seconds per impact".into(),
        y_label: "log10 relative error of the peak force".into(),
        series: series(&|r| (lg(r.wall_seconds), lg(r.peak_force_error)), ""),
    };
    let mut by_step = series(&|r| (lg(r.steps_per_contact), lg(r.duration_error)), ": t_c");
    by_step
        .extend(series(&|r| (lg(r.steps_per_contact), lg(r.rebound_error)), ": rebound").into_iter().map(|s| Series { dashed: true, ..s }));
    let step = Chart {
        title: "CO-T1 impact: errors against steps per contact (Verlet's limit near N = 2)".into(),
        x_label: "log10 steps per contact N = t_c/Δt".into(),
        y_label: "log10 relative error (solid: duration; dashed: rebound)".into(),
        series: by_step,
    };
    cost.write_png(&out.join("accuracy_impact_cost.png")).map_err(chart_io)?;
    step.write_png(&out.join("accuracy_impact_step.png")).map_err(chart_io)?;
    Ok(vec!["accuracy_impact.csv".into(), "accuracy_impact_cost.png".into(), "accuracy_impact_step.png".into()])
}

/// Writes the stability-limit suite ([`crate::lab::limits`]) into `out`, atomically:
/// `accuracy_limits.csv` (one row per case and scheme: the estimates, the last bounded and the
/// first failing Δt ratio, the guard's message), `accuracy_limits_trials.csv` (every trial)
/// and the chart `accuracy_limits.png` (the largest energy-balance residual of each trial
/// against its Δt ratio; a series ends where the guard stopped the run). Returns the names.
pub fn write_limits_suite(out: &Path, rows: &[crate::lab::limits::LimitRow]) -> std::io::Result<Vec<String>> {
    std::fs::create_dir_all(out)?;
    let field = |m: &Option<String>| m.as_deref().map_or(String::new(), |m| m.replace([',', '"', '\n'], " "));
    let mut csv = String::from(
        "case,scheme,limit_s,limit_mode,undamped_limit_s,setup_limit_s,setup_mode,running_critical_s,modes_limit_s,contacts_per_grain,stable_ratio,failing_ratio,failing_over_undamped,failing_over_setup,failing_over_running,failing_over_modes,failure\n",
    );
    let mut trials = String::from("case,scheme,ratio,dt_s,max_residual_over_supplied,failed,reported_dt_ratio,failure\n");
    for r in rows {
        let e = &r.estimates;
        csv += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.case.label(),
            r.scheme.label(),
            e.limit,
            e.mode.replace(',', " "),
            e.undamped,
            e.setup,
            e.setup_mode.replace(',', " "),
            e.running,
            e.modes,
            e.contacts_per_grain,
            r.stable_ratio,
            r.failing_ratio,
            r.failing_over_undamped(),
            r.failing_over_setup(),
            r.failing_over_running(),
            r.failing_over_modes(),
            field(&r.failure)
        );
        for t in &r.trials {
            trials += &format!(
                "{},{},{},{},{},{},{},{}\n",
                r.case.label(),
                r.scheme.label(),
                t.ratio,
                t.ratio * e.limit,
                t.residual,
                t.failure.is_some(),
                t.reported_ratio,
                field(&t.failure)
            );
        }
    }
    write_atomic(&out.join("accuracy_limits.csv"), csv.as_bytes())?;
    write_atomic(&out.join("accuracy_limits_trials.csv"), trials.as_bytes())?;
    // A residual at round-off is drawn at 1e-16; a non-finite one (NaN state) at 1e3.
    let lg = |x: f64| if x.is_finite() { x.max(1e-16).log10() } else { 3.0 };
    let series = rows
        .iter()
        .map(|r| {
            // In ratio order, up to the first failure (the cliff).
            let mut t: Vec<_> = r.trials.iter().filter(|t| !(t.ratio > r.failing_ratio)).collect();
            t.sort_by(|a, b| a.ratio.total_cmp(&b.ratio));
            Series {
                label: format!("{} {}: fails at {:.3}×", r.case.label(), r.scheme.label(), r.failing_ratio),
                points: t.iter().map(|t| (t.ratio.log10(), lg(t.residual))).collect(),
                dashed: r.scheme == crate::lab::limits::LimitScheme::ImplicitDamping,
            }
        })
        .collect();
    let chart = Chart {
        title: "Where methods fail: energy-balance residual against Δt over each oscillator's estimated limit".into(),
        x_label: "log10 Δt / the contact network's estimated limit at the start".into(),
        y_label: "log10 largest |residual| / energy supplied".into(),
        series,
    };
    chart.write_png(&out.join("accuracy_limits.png")).map_err(chart_io)?;
    Ok(vec!["accuracy_limits.csv".into(), "accuracy_limits_trials.csv".into(), "accuracy_limits.png".into()])
}

/// Verlet skins of the skin suite, in mean grain radii r₀.
pub const SKINS: [f64; 6] = [0.02, 0.05, 0.1, 0.2, 0.5, 1.0];

/// One skin of the skin suite: what it costs, and whether it changed the result.
#[derive(Debug, Clone, Serialize)]
pub struct SkinRow {
    /// Skin over the mean radius r₀, and in metres.
    pub skin_over_radius: f64,
    pub skin: f64,
    pub steps: u64,
    pub rebuilds: u64,
    /// Candidate grain pairs at the end (touching or not).
    pub candidates: usize,
    /// Wall seconds per step: all of it, and the neighbour search's share.
    pub seconds_per_step: f64,
    pub neighbour_seconds_per_step: f64,
    /// Whether the final positions, velocities and spins equal the first skin's bit for bit.
    pub same_result: bool,
}

/// The skin suite: the limits suite's dense confined packing ([`crate::lab::limits`], case
/// (e), e = 0.5) of `grains` grains, stepped `steps` times at half its network limit for every
/// skin of [`SKINS`]. The skin decides which pairs are candidates, never which touch, so the
/// result must not change: only the cost may.
pub fn skin_suite(grains: usize, steps: u64) -> Result<Vec<SkinRow>, String> {
    use crate::lab::limits::{LimitCase, LimitScheme, estimates};
    let (case, scheme) = (LimitCase::DensePacking, LimitScheme::ExplicitDamping);
    let mut st = case.state(scheme, grains);
    st.dt = 0.5 * estimates(&st)?.limit;
    let r0 = st.particles.radius.iter().sum::<f64>() / st.particles.len() as f64;
    let mut rows: Vec<SkinRow> = vec![];
    let mut first: Option<SimState> = None;
    for k in SKINS {
        let mut s = st.clone();
        s.skin = k * r0;
        let started = Instant::now();
        let mut sim = Simulation::new(s, 1).map_err(|e| e.to_string())?;
        sim.run_steps(steps).map_err(|e| e.to_string())?;
        let seconds = started.elapsed().as_secs_f64();
        let end = &sim.state.particles;
        let same_result = first.as_ref().is_none_or(|f| {
            f.particles.position == end.position
                && f.particles.velocity == end.velocity
                && f.particles.angular_velocity == end.angular_velocity
        });
        rows.push(SkinRow {
            skin_over_radius: k,
            skin: k * r0,
            steps,
            rebuilds: sim.stats().rebuilds,
            candidates: sim.state.pairs.len(),
            seconds_per_step: seconds / steps as f64,
            neighbour_seconds_per_step: sim.stats().neighbour_seconds / steps as f64,
            same_result,
        });
        if first.is_none() {
            first = Some(sim.state.clone());
        }
    }
    Ok(rows)
}

/// Writes `accuracy_skin.csv` and `accuracy_skin.png` (seconds per step, whole and the
/// neighbour search's, against the skin) into `out`, atomically; returns the names.
pub fn write_skin_suite(out: &Path, rows: &[SkinRow]) -> std::io::Result<Vec<String>> {
    std::fs::create_dir_all(out)?;
    let mut csv =
        String::from("skin_over_radius,skin_m,steps,rebuilds,candidates,seconds_per_step,neighbour_seconds_per_step,same_result\n");
    for r in rows {
        csv += &format!(
            "{},{},{},{},{},{},{},{}\n",
            r.skin_over_radius, r.skin, r.steps, r.rebuilds, r.candidates, r.seconds_per_step, r.neighbour_seconds_per_step, r.same_result
        );
    }
    write_atomic(&out.join("accuracy_skin.csv"), csv.as_bytes())?;
    let lg = |x: f64| if x > 0.0 { x.log10() } else { f64::NAN };
    let chart = Chart {
        title: "Verlet skin: cost per step (the result is the same at every skin)".into(),
        x_label: "log10 skin / mean radius".into(),
        y_label: "log10 wall seconds per step".into(),
        series: vec![
            Series {
                label: "whole step".into(),
                points: rows.iter().map(|r| (lg(r.skin_over_radius), lg(r.seconds_per_step))).collect(),
                dashed: false,
            },
            Series {
                label: "neighbour search".into(),
                points: rows.iter().map(|r| (lg(r.skin_over_radius), lg(r.neighbour_seconds_per_step))).collect(),
                dashed: true,
            },
        ],
    };
    chart.write_png(&out.join("accuracy_skin.png")).map_err(chart_io)?;
    Ok(vec!["accuracy_skin.csv".into(), "accuracy_skin.png".into()])
}
