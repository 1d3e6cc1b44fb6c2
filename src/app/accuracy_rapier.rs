//! `shearlab accuracy --suite rapier`: the baseline this project replaces, rapier's rigid-body
//! impulse solver, on the CO-T1 impact over six decades of Δt and on a pile at rest, beside
//! shearlab's soft contacts ([`crate::lab::rapier_baseline`]).

use std::path::Path;

use crate::io::atomic::write_atomic;
use crate::io::chart::{Chart, Series};
use crate::lab::impact::co_t1;
use crate::lab::rapier_baseline::{PileResult, RapierImpact, impact, pile};

/// Steps of the impact sweep, s: a game's 1/60 s down to a hundredth of Hertz's t_c (48 µs).
pub const RAPIER_STEPS: [f64; 7] = [1.0 / 60.0, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8];

/// The pile: grains, simulated seconds, seed.
pub const PILE: (usize, f64, u64) = (64, 0.3, 3);

/// rapier's steps on the pile, s: a game's 1/60 s, then finer.
pub const PILE_RAPIER_STEPS: [f64; 3] = [1.0 / 60.0, 1e-3, 1e-4];

/// The rapier suite's outcome.
pub struct RapierSuite {
    pub impacts: Vec<RapierImpact>,
    pub pile: Vec<PileResult>,
}

/// The impact sweep at e = 1 and 0.5, and the pile.
pub fn rapier_suite() -> Result<RapierSuite, String> {
    let impacts = [1.0, 0.5].iter().flat_map(|&e| RAPIER_STEPS.iter().map(move |&dt| impact(dt, e))).collect();
    let (n, duration, seed) = PILE;
    Ok(RapierSuite { impacts, pile: pile(n, duration, &PILE_RAPIER_STEPS, seed)? })
}

/// One CSV line of `fields`.
fn row(fields: &[&dyn std::fmt::Display]) -> String {
    let cells: Vec<String> = fields.iter().map(|f| f.to_string()).collect();
    cells.join(",") + "\n"
}

/// Writes `accuracy_rapier_impact.csv`, `accuracy_rapier_pile.csv` and the chart
/// `accuracy_rapier.png` (rapier's contact duration and peak force against Δt, beside Hertz's)
/// into `out`, atomically; returns the names.
pub fn write_rapier_suite(out: &Path, s: &RapierSuite) -> std::io::Result<Vec<String>> {
    std::fs::create_dir_all(out)?;
    let mut csv = String::from(
        "dt_s,hertz_duration_over_dt,restitution,contact_steps,duration_s,peak_force_n,rebound,duration_error,peak_force_error,wall_seconds\n",
    );
    for r in &s.impacts {
        csv += &row(&[
            &r.dt,
            &r.steps_per_hertz_contact,
            &r.restitution,
            &r.contact_steps,
            &r.duration,
            &r.peak_force,
            &r.rebound,
            &r.duration_error,
            &r.peak_force_error,
            &r.wall_seconds,
        ]);
    }
    write_atomic(&out.join("accuracy_rapier_impact.csv"), csv.as_bytes())?;
    let mut pile = String::from(
        "engine,dt_s,steps,wall_seconds,floor_over_weight,support_over_weight,kinetic_over_weight_radius,contacts,force_overlap_rank_correlation,median_overlap_over_radius,max_overlap_over_radius\n",
    );
    for p in &s.pile {
        pile += &row(&[
            &p.engine,
            &p.dt,
            &p.steps,
            &p.wall_seconds,
            &p.floor_over_weight,
            &p.support_over_weight,
            &p.kinetic_over_weight_radius,
            &p.contacts,
            &p.force_overlap_correlation,
            &p.median_overlap_over_radius,
            &p.max_overlap_over_radius,
        ]);
    }
    write_atomic(&out.join("accuracy_rapier_pile.csv"), pile.as_bytes())?;
    let h = co_t1::analytic();
    let lg = |x: f64| if x > 0.0 && x.is_finite() { x.log10() } else { f64::NAN };
    let elastic: Vec<&RapierImpact> = s.impacts.iter().filter(|r| r.restitution == 1.0).collect();
    let span = (lg(RAPIER_STEPS[RAPIER_STEPS.len() - 1]), lg(RAPIER_STEPS[0]));
    let chart = Chart {
        title: "rapier's impulse solver on CO-T1: contact duration and peak force follow Δt, not the material".into(),
        x_label: "log10 time step Δt (s)".into(),
        y_label: "log10 duration (s) / peak force (N)".into(),
        series: vec![
            Series {
                label: "rapier: contact duration".into(),
                points: elastic.iter().map(|r| (lg(r.dt), lg(r.duration))).collect(),
                dashed: false,
            },
            Series { label: "Hertz t_c = 48 µs".into(), points: vec![(span.0, lg(h.duration)), (span.1, lg(h.duration))], dashed: true },
            Series {
                label: "rapier: peak impulse / Δt".into(),
                points: elastic.iter().map(|r| (lg(r.dt), lg(r.peak_force))).collect(),
                dashed: false,
            },
            Series { label: "Hertz F_max".into(), points: vec![(span.0, lg(h.peak_force)), (span.1, lg(h.peak_force))], dashed: true },
        ],
    };
    chart.write_png(&out.join("accuracy_rapier.png")).map_err(|e| std::io::Error::other(e.to_string()))?;
    Ok(vec!["accuracy_rapier_impact.csv".into(), "accuracy_rapier_pile.csv".into(), "accuracy_rapier.png".into()])
}
