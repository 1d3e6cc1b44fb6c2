//! `shearlab accuracy --suite biaxial`: what the loading protocol of the reduced biaxial test
//! costs and changes (issue #14): its time step, strain rate and mass scaling, each point one
//! loading of the same prepared specimen ([`crate::lab::protocols`]), against the converged
//! run, the finest step at the slowest loading ([`CONVERGED`]).
//!
//! Errors against the converged run: the specimen's peak axial stress (the largest running mean
//! over 1 % of strain, past the drive's start-up spike) and the mean stress over 4–6 % axial
//! strain (relative, [`crate::lab::protocols`]), the band's inclination (degrees, the strongest band of each) and its FWHM width
//! (relative), and each run's own energy-balance residual over the energy supplied. Cost: the
//! wall seconds of the loading on one thread (the preparation, shared by all, is reported once).

use std::path::Path;

use crate::dem::state::StepEstimate;
use crate::io::atomic::write_atomic;
use crate::io::chart::{Chart, Series};
use crate::io::experiment_files::EXPERIMENT_BOUNDARY_D50;
use crate::io::scene::Scene;
use crate::lab::protocols::{Prepared, Protocol, ProtocolResult, load, prepare};

fn protocol(label: &str, step: f64, rate: f64, mass: f64) -> Protocol {
    Protocol { label: label.into(), step_factor: step, rate_factor: rate, mass_factor: mass, auto_safety: None, estimate: None }
}

/// The safety factor of the automatic step the suite measures (`time_step: Auto(0.9)`).
pub const AUTO_SAFETY: f64 = 0.9;

/// The safety factor of the automatic step on the fastest mode (`time_step: AutoModes(0.8)`):
/// below the 0.85 that a Hertz contact opening and closing needs (README, *Where methods fail*).
pub const MODES_SAFETY: f64 = 0.8;

/// The converged run's factors: half the scene's step at half its strain rate.
pub const CONVERGED: (f64, f64) = (0.5, 0.5);

/// The protocols of the suite for a scene whose step is `scene_auto` (`time_step: Auto(s)`;
/// `None`: a fixed step): the scene's; its step × 0.5, 1.5, 2 (for an automatic step, the
/// safety factor × them); the automatic step at [`AUTO_SAFETY`] of the running critical step
/// (the Gershgorin bound) and at [`MODES_SAFETY`] of the fastest mode (Lanczos);
/// its rate × 0.5, 2, 4; its masses × 4 (which must equal rate × 2: [`crate::lab::protocols`]);
/// and the converged run.
pub fn protocols(scene_auto: Option<f64>) -> Vec<Protocol> {
    let step = |label: &str, k: f64, rate: f64| Protocol { auto_safety: scene_auto.map(|s| s * k), ..protocol(label, k, rate, 1.0) };
    vec![
        Protocol::scene(scene_auto),
        step("step x0.5", 0.5, 1.0),
        step("step x1.5", 1.5, 1.0),
        step("step x2", 2.0, 1.0),
        Protocol { auto_safety: Some(AUTO_SAFETY), estimate: Some(StepEstimate::Bound), ..protocol("auto 0.9", 1.0, 1.0, 1.0) },
        Protocol { auto_safety: Some(MODES_SAFETY), estimate: Some(StepEstimate::Modes), ..protocol("modes 0.8", 1.0, 1.0, 1.0) },
        step("rate x0.5", 1.0, 0.5),
        step("rate x2", 1.0, 2.0),
        step("rate x4", 1.0, 4.0),
        Protocol { auto_safety: scene_auto, ..protocol("mass x4", 1.0, 1.0, 4.0) },
        step("converged", CONVERGED.0, CONVERGED.1),
    ]
}

/// The suite's outcome: the preparation and every protocol's result.
pub struct BiaxialSuite {
    pub prepared: Prepared,
    pub results: Vec<ProtocolResult>,
}

impl BiaxialSuite {
    /// The converged run's result (the protocol labelled `converged`).
    pub fn converged(&self) -> Option<&ProtocolResult> {
        self.results.iter().rfind(|r| r.protocol.label == "converged" && r.failed.is_none())
    }
}

/// Errors of one result against the converged one.
#[derive(Debug, Clone, Copy)]
pub struct ProtocolErrors {
    /// Of the smoothed peak ([`ProtocolResult::smoothed_peak`]) and of the mean stress at 4–6 %.
    pub peak_stress: f64,
    pub stress_at_5_percent: f64,
    /// |Δ inclination|, degrees.
    pub inclination_deg: f64,
    pub width: f64,
}

impl ProtocolErrors {
    /// Errors without a converged run to measure them against.
    pub const UNKNOWN: ProtocolErrors =
        ProtocolErrors { peak_stress: f64::NAN, stress_at_5_percent: f64::NAN, inclination_deg: f64::NAN, width: f64::NAN };
}

/// The noise floor of one realisation: the relative sample standard deviation of the smoothed
/// peak and of the mean stress at 4–6 % over the protocols at the scene's rate and masses (the
/// step series and the automatic step, the converged run's half rate excluded: the same
/// inertial number, so the same physics, stepped along other rounding paths of a chaotic
/// packing); `None` with fewer than three.
pub fn noise_floor(suite: &BiaxialSuite) -> Option<(f64, f64)> {
    // The automatic step too: the same physics at another step.
    let same: Vec<&ProtocolResult> =
        suite.results.iter().filter(|r| r.protocol.rate_factor == 1.0 && r.protocol.mass_factor == 1.0 && r.failed.is_none()).collect();
    let spread = |v: Vec<f64>| {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() / mean
    };
    let peaks: Vec<f64> = same.iter().filter_map(|r| r.smoothed_peak.map(|p| p.0)).collect();
    let mids: Vec<f64> = same.iter().filter_map(|r| r.stress_at_5_percent).collect();
    (peaks.len() >= 3 && mids.len() >= 3).then(|| (spread(peaks), spread(mids)))
}

/// The errors of `r` against `reference` (NaN where either lacks the figure).
pub fn errors(r: &ProtocolResult, reference: &ProtocolResult) -> ProtocolErrors {
    let rel = |a: f64, b: f64| ((a - b) / b).abs();
    let opt = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => rel(a, b),
        _ => f64::NAN,
    };
    let band = |r: &ProtocolResult| r.band.as_ref().map(|b| b.inclination_deg);
    let width = |r: &ProtocolResult| r.band.as_ref().and_then(|b| b.width_d50);
    ProtocolErrors {
        peak_stress: opt(r.smoothed_peak.map(|p| p.0), reference.smoothed_peak.map(|p| p.0)),
        stress_at_5_percent: opt(r.stress_at_5_percent, reference.stress_at_5_percent),
        inclination_deg: match (band(r), band(reference)) {
            (Some(a), Some(b)) => (a - b).abs(),
            _ => f64::NAN,
        },
        width: opt(width(r), width(reference)),
    }
}

/// Prepares the specimen of `scene` once and loads it under each of `protocols` on one thread
/// (the suite's costs are one core's); `progress` is told each protocol's label as it starts.
pub fn biaxial_suite(scene: &Scene, protocols: &[Protocol], mut progress: impl FnMut(&str)) -> Result<BiaxialSuite, String> {
    let (mut sim, plan) = scene.build_experiment(1).map_err(|e| e.to_string())?;
    let plan = plan.ok_or_else(|| format!("{}: the scene has no stages to load", scene.path.display()))?;
    sim.set_guard_window((scene.output_interval() / sim.state.dt).round() as u64);
    progress("preparation");
    let prepared = prepare(sim, plan, scene.output_interval(), scene.file.time_step.auto_safety())?;
    let mut results = vec![];
    for p in protocols {
        progress(&p.label);
        results.push(load(&prepared, p, 1, EXPERIMENT_BOUNDARY_D50)?);
    }
    Ok(BiaxialSuite { prepared, results })
}

/// Writes `accuracy_biaxial.csv` (one row per protocol), `accuracy_biaxial_curves.csv` (every
/// protocol's rows), and the charts `accuracy_biaxial.png` (each error against the loading's wall
/// time, log–log, one series per knob) and `accuracy_biaxial_curves.png` (the stress–strain
/// curves) into `out`, atomically; returns the file names.
pub fn write_biaxial_suite(out: &Path, suite: &BiaxialSuite) -> std::io::Result<Vec<String>> {
    std::fs::create_dir_all(out)?;
    let reference = suite.converged();
    let field = |m: &Option<String>| m.as_deref().map_or(String::new(), |m| m.replace([',', '"', '\n'], " "));
    let opt = |x: Option<f64>| x.map_or(String::new(), |x| x.to_string());
    let mut csv = String::from(
        "protocol,step_factor,rate_factor,mass_factor,dt_s,strain_rate_per_s,inertial_number,steps,wall_seconds,row_peak_stress_pa,row_peak_strain,smoothed_peak_stress_pa,smoothed_peak_strain,stress_4_to_6_percent_pa,friction_deg,dilatancy_deg,roscoe_deg,coulomb_deg,band_inclination_deg,band_width_d50,second_band_inclination_deg,energy_residual,largest_dt_over_running_critical,peak_stress_error,stress_at_5_percent_error,inclination_error_deg,width_error,failed\n",
    );
    for r in &suite.results {
        let e = reference.map(|c| errors(r, c)).unwrap_or(ProtocolErrors::UNKNOWN);
        let a = r.angles;
        let b = r.band.as_ref();
        csv += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.protocol.label,
            r.protocol.step_factor,
            r.protocol.rate_factor,
            r.protocol.mass_factor,
            r.dt,
            r.strain_rate,
            r.inertial_number,
            r.steps,
            r.wall_seconds,
            r.peak_stress,
            r.peak_strain,
            opt(r.smoothed_peak.map(|p| p.0)),
            opt(r.smoothed_peak.map(|p| p.1)),
            opt(r.stress_at_5_percent),
            opt(a.map(|a| a.friction_deg)),
            opt(a.map(|a| a.dilatancy_deg)),
            opt(a.map(|a| a.roscoe_deg)),
            opt(a.map(|a| a.coulomb_deg)),
            opt(b.map(|b| b.inclination_deg)),
            opt(b.and_then(|b| b.width_d50)),
            opt(b.and_then(|b| b.more_bands.first()).map(|m| m.inclination_deg)),
            r.residual,
            r.largest_dt_ratio,
            e.peak_stress,
            e.stress_at_5_percent,
            e.inclination_deg,
            e.width,
            field(&r.failed.clone().or(r.band_error.clone()))
        );
    }
    write_atomic(&out.join("accuracy_biaxial.csv"), csv.as_bytes())?;
    let mut curves = String::from("protocol,axial_strain,axial_stress_pa,volumetric_strain,inertial_number,coordination\n");
    for r in &suite.results {
        for m in &r.rows {
            curves += &format!(
                "{},{},{},{},{},{}\n",
                r.protocol.label, m.axial_strain, m.axial_stress, m.volumetric_strain, m.inertial_number, m.coordination
            );
        }
    }
    write_atomic(&out.join("accuracy_biaxial_curves.csv"), curves.as_bytes())?;
    let lg = |x: f64| if x > 0.0 && x.is_finite() { x.log10() } else { f64::NAN };
    // One series per knob through the scene's point, in order of cost; the label names the
    // factors and the inertial numbers.
    let knob = |name: &str, pick: &dyn Fn(&Protocol) -> bool, y: &dyn Fn(&ProtocolErrors) -> f64, dashed: bool| -> Option<Series> {
        let reference = reference?;
        let mut pts: Vec<&ProtocolResult> = suite.results.iter().filter(|r| pick(&r.protocol) && r.failed.is_none()).collect();
        pts.sort_by(|a, b| a.wall_seconds.total_cmp(&b.wall_seconds));
        let label = pts
            .iter()
            .map(|r| format!("{} (I {:.1e})", r.protocol.label.trim_start_matches(name).trim(), r.inertial_number))
            .collect::<Vec<_>>()
            .join(", ");
        Some(Series {
            label: format!("{name}: {label}"),
            points: pts.iter().map(|r| (lg(r.wall_seconds), lg(y(&errors(r, reference))))).collect(),
            dashed,
        })
    };
    // The automatic-step protocols (their own estimate: `auto 0.9`, `modes 0.8`) are a knob of
    // their own, not points of the step, rate and mass series through the scene.
    let fixed = |p: &Protocol| p.estimate.is_none();
    let step_knob = |p: &Protocol| fixed(p) && p.rate_factor == 1.0 && p.mass_factor == 1.0;
    let rate_knob = |p: &Protocol| fixed(p) && p.step_factor == 1.0 && p.mass_factor == 1.0;
    let mass_knob = |p: &Protocol| fixed(p) && p.step_factor == 1.0 && p.rate_factor == 1.0;
    let auto_knob = |p: &Protocol| p.estimate.is_some();
    let mut series = vec![];
    for (what, y, dashed) in [
        ("peak", &(|e: &ProtocolErrors| e.peak_stress) as &dyn Fn(&ProtocolErrors) -> f64, false),
        ("σ 4–6 %", &|e: &ProtocolErrors| e.stress_at_5_percent, true),
    ] {
        for (name, pick) in
            [("step", &step_knob as &dyn Fn(&Protocol) -> bool), ("rate", &rate_knob), ("mass", &mass_knob), ("automatic", &auto_knob)]
        {
            if let Some(s) = knob(name, pick, y, dashed) {
                series.push(Series { label: format!("{what}, {}", s.label), ..s });
            }
        }
    }
    let mut files = vec!["accuracy_biaxial.csv".to_string(), "accuracy_biaxial_curves.csv".into()];
    // Without the converged run (`--only` without it) there are no errors to chart.
    if reference.is_some() {
        let chart = Chart {
            title: "Reduced biaxial test: stress error against the cost of the loading (converged: step x0.5, rate x0.5)".into(),
            x_label: "log10 wall seconds of the loading (one thread)".into(),
            y_label: "log10 relative error (solid: peak, 1 % mean; dashed: mean over 4–6 %)".into(),
            series,
        };
        chart.write_png(&out.join("accuracy_biaxial.png")).map_err(|e| std::io::Error::other(e.to_string()))?;
        files.push("accuracy_biaxial.png".into());
    }
    let curves_chart = Chart {
        title: "Reduced biaxial test: axial stress against axial strain, each protocol".into(),
        x_label: "axial strain (%)".into(),
        y_label: "axial stress (MPa)".into(),
        series: suite
            .results
            .iter()
            .map(|r| Series {
                label: r.protocol.label.clone(),
                points: r.rows.iter().map(|m| (100.0 * m.axial_strain, 1e-6 * m.axial_stress)).collect(),
                dashed: r.protocol.label == "converged",
            })
            .collect(),
    };
    curves_chart.write_png(&out.join("accuracy_biaxial_curves.png")).map_err(|e| std::io::Error::other(e.to_string()))?;
    files.push("accuracy_biaxial_curves.png".into());
    Ok(files)
}
