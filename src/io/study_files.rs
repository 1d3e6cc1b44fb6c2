//! The files of the homogenisation studies (`shearlab homogenise`, `shearlab study`): saved
//! states and the band read from a run directory, the studies of [`crate::analysis::study`]
//! run on them, CSV tables and PNG charts written atomically.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::Deserialize;

use crate::analysis::homogenisation::{QUANTITIES, Quantity, RevRow};
use crate::analysis::study::{Band, Means, Selection, SeriesRow, Side, StudyError, SweepRow, WorkRow, series_row, sweep, work};
use crate::dem::SimState;
use crate::io::atomic::write_atomic;
use crate::io::chart::{Chart, ChartError, ColourRange, FieldSlice, OVERLAY_RED, Series, SliceLine};
use crate::io::experiment_files::ExperimentSummary;
use crate::io::run_files::{state_file, state_step};

impl From<ChartError> for StudyError {
    fn from(e: ChartError) -> Self {
        StudyError::Chart(e.to_string())
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StudyError + '_ {
    move |cause| StudyError::Io { path: path.display().to_string(), cause }
}

/// Reads the saved state of `step`.
pub fn load_state(dir: &Path, step: u64) -> Result<SimState, StudyError> {
    let path = state_file(dir, step);
    if !path.exists() {
        let saved = saved_steps(dir)?;
        let shown: Vec<String> = saved.iter().take(12).map(|s| s.to_string()).collect();
        let more = if saved.len() > 12 { format!(", … ({} in all)", saved.len()) } else { String::new() };
        return Err(StudyError::Invalid {
            what: format!("step {step}"),
            reason: format!("no saved state {} (saved steps: {}{more})", path.display(), shown.join(", ")),
        });
    }
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    crate::io::run_files::parse_state(&text).map_err(|reason| StudyError::Parse { path: path.display().to_string(), reason })
}

/// The steps of every state saved in `dir`, ascending.
pub fn saved_steps(dir: &Path) -> Result<Vec<u64>, StudyError> {
    let states = dir.join("states");
    let entries = std::fs::read_dir(&states).map_err(|_| StudyError::NoStates { dir: dir.display().to_string() })?;
    let mut steps: Vec<u64> = entries
        .map(|e| e.map(|e| e.file_name().into_string().ok().and_then(|name| state_step(&name))))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| StudyError::Parse { path: states.display().to_string(), reason: format!("cannot list the saved states: {e}") })?
        .into_iter()
        .flatten()
        .collect();
    steps.sort_unstable();
    if steps.is_empty() {
        return Err(StudyError::NoStates { dir: dir.display().to_string() });
    }
    Ok(steps)
}

/// The reference step: `explicit` if given, else `load_start_step` of `dir/experiment.json` if
/// that file exists and has one (it is null for a run that never reached its loading stage),
/// else 0. Returns the step and where it came from.
pub fn reference_step(dir: &Path, explicit: Option<u64>) -> Result<(u64, String), StudyError> {
    if let Some(s) = explicit {
        return Ok((s, "--reference".into()));
    }
    let path = dir.join("experiment.json");
    if !path.exists() {
        return Ok((0, "no experiment.json".into()));
    }
    let e = ExperimentSummary::read(dir).map_err(|reason| StudyError::Parse { path: path.display().to_string(), reason })?;
    Ok(match e.load_start_step {
        Some(s) => (s, format!("{}: load_start_step", path.display())),
        None => (0, format!("{}: load_start_step is null (loading never started)", path.display())),
    })
}

/// band.json: `{ "normal": [x, y, z], "offset": f64, "width": f64 }` (other fields ignored), or the
/// band detector's whole report (`shearlab::analysis::band::BandReport`: `offset_m` and a `width` object
/// with the half-maximum edges `lower_m`, `upper_m`), read as the slab between those edges.
#[derive(Deserialize)]
struct BandFile {
    normal: [f64; 3],
    offset: Option<f64>,
    offset_m: Option<f64>,
    width: Option<WidthField>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum WidthField {
    Value(f64),
    Edges { lower_m: f64, upper_m: f64 },
}

/// The band of `path` (band.json).
pub fn read_band(path: &Path) -> Result<Band, StudyError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let shown = path.display().to_string();
    let b: BandFile = serde_json::from_str(&text)
        .map_err(|e| StudyError::Parse { path: shown.clone(), reason: format!("not a band (normal, offset, width): {e}") })?;
    let missing = |what: &str| StudyError::Parse { path: shown.clone(), reason: format!("{what}; give --band nx,ny,nz,offset,width") };
    let offset = b.offset.or(b.offset_m).ok_or_else(|| missing("no offset (or offset_m)"))?;
    let (offset, width) = match b.width.ok_or_else(|| missing("no width (the detector could not measure one)"))? {
        WidthField::Value(w) => (offset, w),
        // The edges are signed distances along the unit normal the report stores.
        WidthField::Edges { lower_m, upper_m } => (offset + 0.5 * (lower_m + upper_m), upper_m - lower_m),
    };
    Band::new(Vector3::from(b.normal), offset, width)
}

/// The band from `--band` if given, else from `dir/band.json`.
pub fn band_of_run(dir: &Path, cli: Option<&str>) -> Result<Band, StudyError> {
    match cli {
        Some(s) => Band::parse(s),
        None => {
            let path = dir.join("band.json");
            if !path.exists() {
                return Err(StudyError::Invalid {
                    what: path.display().to_string(),
                    reason: "no band: give --band nx,ny,nz,offset,width or write band.json".into(),
                });
            }
            read_band(&path)
        }
    }
}

fn means_header(prefix: &str) -> String {
    let mut h = format!("{prefix}_count,{prefix}_ok,{prefix}_members");
    for q in QUANTITIES {
        h.push_str(&format!(",{prefix}_{}", q.name));
    }
    h
}

fn means_line(m: &Means) -> String {
    let mut s = format!("{},{},{}", m.count, m.ok, m.members);
    for v in &m.values {
        s.push_str(&format!(",{v}"));
    }
    s
}
/// CSV of a time series: step, time, then the inside and outside means.
pub fn series_csv(rows: &[SeriesRow]) -> String {
    let mut s = format!("step,time,{},{}\n", means_header("inside"), means_header("outside"));
    for r in rows {
        s.push_str(&format!("{},{},{},{}\n", r.step, r.time, means_line(&r.inside), means_line(&r.outside)));
    }
    s
}
/// CSV of a sweep.
pub fn sweep_csv(rows: &[SweepRow]) -> String {
    let mut s = format!("ratio,diameter,{}\n", means_header("inside"));
    for r in rows {
        s.push_str(&format!("{},{},{}\n", r.ratio, r.diameter, means_line(&r.means)));
    }
    s
}
/// CSV of a work split.
pub fn work_csv(rows: &[WorkRow]) -> String {
    let mut s = String::from("side,rank,id,x,y,z,members,w_sf,w_mp,w_ms,w_total,micropolar_share,microstrain_share,error\n");
    for w in rows {
        let r = &w.row;
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},\"{}\"\n",
            w.side.name(),
            w.rank,
            r.id,
            r.position[0],
            r.position[1],
            r.position[2],
            r.members,
            r.w_sf,
            r.w_mp,
            r.w_ms,
            r.w_sf + r.w_mp + r.w_ms,
            r.micropolar_share,
            r.microstrain_share,
            r.error.replace('"', "'")
        ));
    }
    s
}

/// CSV of chosen REV centres: side, grain, position in the selection state, signed distance
/// from the band's centre plane.
pub fn centres_csv(state: &SimState, band: &Band, sides: &[(Side, &[usize])]) -> String {
    let mut s = String::from("side,id,x,y,z,band_distance\n");
    for (side, ids) in sides {
        for &i in *ids {
            let x = state.particles.position[i];
            s.push_str(&format!("{},{},{},{},{},{}\n", side.name(), i, x.x, x.y, x.z, band.distance(&x)));
        }
    }
    s
}

/// Writes `bytes` to `path` atomically, creating the directory.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), StudyError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    write_atomic(path, bytes).map_err(io(path))
}

/// Renders `chart` (900 × 600 px) and writes it atomically to `path`.
pub fn write_chart(path: &Path, chart: &Chart) -> Result<(), StudyError> {
    let png = chart.render_png(900, 600)?;
    write_file(path, &png)
}

fn label(q: &Quantity) -> String {
    format!("{} [{}]", q.symbol, q.unit)
}

/// Chart of a time series of `q`: inside and outside means vs time.
pub fn series_chart(rows: &[SeriesRow], q: &Quantity, d_ratio: f64) -> Chart {
    Chart {
        title: format!("{}: mean of REVs in and out of the band, d_R/d50 = {d_ratio}", q.symbol),
        x_label: "time [s]".into(),
        y_label: label(q),
        series: vec![
            Series { label: "inside".into(), points: rows.iter().map(|r| (r.time, r.inside.get(q))).collect(), dashed: false },
            Series { label: "outside".into(), points: rows.iter().map(|r| (r.time, r.outside.get(q))).collect(), dashed: true },
        ],
    }
}

/// Chart of a sweep of `q` vs d_R/d50.
pub fn sweep_chart(rows: &[SweepRow], q: &Quantity, step: u64) -> Chart {
    Chart {
        title: format!("{}: mean of REVs in the band vs REV size, step {step}", q.symbol),
        x_label: "d_R/d50".into(),
        y_label: label(q),
        series: vec![Series { label: "inside".into(), points: rows.iter().map(|r| (r.ratio, r.means.get(q))).collect(), dashed: false }],
    }
}

/// Charts of a work split: per side W_sf, W_mp, W_ms vs rank (Fig 6.5 top), and the micropolar
/// and microstrain shares of both sides vs rank (Fig 6.5 bottom).
pub fn work_charts(rows: &[WorkRow], step: u64, d_ratio: f64) -> Vec<(String, Chart)> {
    let side_rows = |s: Side| rows.iter().filter(move |w| w.side == s && w.row.is_ok());
    let mut charts = vec![];
    for side in [Side::Inside, Side::Outside] {
        let pts = |f: fn(&RevRow) -> f64| side_rows(side).map(|w| (w.rank as f64, f(&w.row))).collect::<Vec<_>>();
        charts.push((
            format!("work_{}", side.name()),
            Chart {
                title: format!("internal work of REVs {} the band, step {step}, d_R/d50 = {d_ratio}", side.name()),
                x_label: "REV (by increasing W_sf)".into(),
                y_label: "W [J/m³]".into(),
                series: vec![
                    Series { label: "W_sf".into(), points: pts(|r| r.w_sf), dashed: false },
                    Series { label: "W_mp".into(), points: pts(|r| r.w_mp), dashed: false },
                    Series { label: "W_ms".into(), points: pts(|r| r.w_ms), dashed: false },
                ],
            },
        ));
    }
    let share = |s: Side, f: fn(&RevRow) -> f64| side_rows(s).map(|w| (w.rank as f64, 100.0 * f(&w.row))).collect::<Vec<_>>();
    charts.push((
        "work_shares".into(),
        Chart {
            title: format!("shares of the internal work, step {step}, d_R/d50 = {d_ratio}"),
            x_label: "REV (by increasing W_sf)".into(),
            y_label: "share [%]".into(),
            series: vec![
                Series { label: "|W_mp|/W inside".into(), points: share(Side::Inside, |r| r.micropolar_share), dashed: false },
                Series { label: "|W_ms|/W inside".into(), points: share(Side::Inside, |r| r.microstrain_share), dashed: false },
                Series { label: "|W_mp|/W outside".into(), points: share(Side::Outside, |r| r.micropolar_share), dashed: true },
                Series { label: "|W_ms|/W outside".into(), points: share(Side::Outside, |r| r.microstrain_share), dashed: true },
            ],
        },
    ));
    charts
}

/// A number for file names: `2.5` → `2.5`, `3` → `3`.
pub fn tag(x: f64) -> String {
    format!("{x}")
}

/// What the study commands share: where the reference state and the band come from, which
/// state the REVs are picked in, how many, which quantities get charts, and where outputs go.
#[derive(Debug, Clone, Default)]
pub struct StudyOptions {
    /// Reference step; `None`: experiment.json's `load_start_step`, else 0.
    pub reference: Option<u64>,
    /// `nx,ny,nz,offset,width`; `None`: band.json.
    pub band: Option<String>,
    /// The state whose positions pick the REV centres; `None`: the last saved state.
    pub select_step: Option<u64>,
    /// REVs per side.
    pub revs: usize,
    /// Quantities to chart (names of [`QUANTITIES`]); the CSVs always hold all of them.
    pub quantities: Vec<String>,
    /// Output directory; `None`: RUN_DIR/study.
    pub out: Option<PathBuf>,
}

/// What a study wrote, and lines worth printing.
#[derive(Debug, Clone, Default)]
pub struct StudyReport {
    pub files: Vec<PathBuf>,
    pub notes: Vec<String>,
    /// How the REV centres were found, per side (and per d_R of a series).
    pub selections: Vec<Selection>,
}

/// The default chart quantities of the time series (Figs 6.4, 6.8–6.10).
pub const SERIES_QUANTITIES: &[&str] =
    &["cauchy", "particle_stress", "couple", "cauchy_skew", "particle_stress_skew", "stress_difference", "dyadic_difference"];
/// The default chart quantities of the sweep (Fig 6.7).
pub const SWEEP_QUANTITIES: &[&str] = &["stress_difference", "cauchy_skew", "couple", "dyadic_difference"];

fn chart_quantities(names: &[String], default: &[&str]) -> Result<Vec<&'static Quantity>, StudyError> {
    let names: Vec<&str> = if names.is_empty() { default.to_vec() } else { names.iter().map(|s| s.as_str()).collect() };
    names
        .iter()
        .map(|n| crate::analysis::homogenisation::quantity(n).map_err(|reason| StudyError::Invalid { what: "--quantity".into(), reason }))
        .collect()
}

/// The run's states, reference and band, resolved once for a study.
struct Setup {
    steps: Vec<u64>,
    reference_step: u64,
    reference: SimState,
    band: Band,
    select: SimState,
    d50: f64,
    out: PathBuf,
    notes: Vec<String>,
}

fn setup(dir: &Path, opts: &StudyOptions) -> Result<Setup, StudyError> {
    let steps = saved_steps(dir)?;
    let (reference_step, source) = reference_step(dir, opts.reference)?;
    let reference = load_state(dir, reference_step)?;
    let band = band_of_run(dir, opts.band.as_deref())?;
    let select_step = opts.select_step.unwrap_or(*steps.last().expect("saved_steps is never empty"));
    let select = load_state(dir, select_step)?;
    let d50 = crate::analysis::homogenisation::d50(&reference);
    if d50.is_nan() || d50 <= 0.0 {
        return Err(StudyError::Invalid { what: format!("state {reference_step}"), reason: format!("no grains (d50 = {d50})") });
    }
    if opts.revs == 0 {
        return Err(StudyError::Invalid { what: "--revs".into(), reason: "must be at least 1".into() });
    }
    let notes = vec![
        format!("reference step {reference_step} ({source}); REVs picked in step {select_step}; d50 = {d50:.4e} m"),
        format!("band: normal {:?}, offset {:.4e} m, width {:.4e} m", band.normal.as_slice(), band.offset, band.width),
    ];
    let out = opts.out.clone().unwrap_or_else(|| dir.join("study"));
    Ok(Setup { steps, reference_step, reference, band, select, d50, out, notes })
}

impl Setup {
    /// The centres of `side` ([`Selection::pick`]): REVs of every diameter of `diameters` (m)
    /// checked in every state of `checks`.
    fn pick(&self, side: Side, revs: usize, diameters: &[f64], checks: &[&SimState]) -> Selection {
        Selection::pick(&self.reference, &self.select, &self.band, side, revs, diameters, checks)
    }

    /// Records the selections in `report` (notes, `path` as JSON); an error without REVs in
    /// the band.
    fn record(&self, report: &mut StudyReport, path: PathBuf, selections: Vec<Selection>) -> Result<(), StudyError> {
        for sel in &selections {
            report.notes.push(sel.note());
        }
        let json = serde_json::json!({
            "rule": format!(
                "candidates: free grains on the side in the selection state that stayed with the specimen (neighbour clusters, surface gap {} d50, clusters of at least {} of the grains or the largest) in it and in every checked state; the first N in farthest-point order whose REVs have averages in every checked state",
                crate::analysis::membership::SPECIMEN_GAP_D50,
                crate::analysis::membership::SPECIMEN_MIN_SHARE
            ),
            "selections": selections,
        });
        write_file(
            &path,
            &serde_json::to_vec_pretty(&json)
                .map_err(|e| StudyError::Invalid { what: path.display().to_string(), reason: e.to_string() })?,
        )?;
        report.files.push(path);
        if let Some(sel) = selections.iter().find(|s| s.side == Side::Inside && s.centres.is_empty()) {
            return Err(StudyError::Invalid { what: "band".into(), reason: format!("no REV centre inside it: {}", sel.note()) });
        }
        report.selections.extend(selections);
        Ok(())
    }
}

/// Notes on the REV rows without averages of `rows`, in `what` (the selection only checked some
/// states or sizes).
fn failed_rows_note(what: &str, failed: usize, total: usize) -> Option<String> {
    (failed > 0).then(|| format!("{what}: {failed} of {total} REV rows without averages (see the CSV's _ok columns)"))
}

/// (b) `shearlab study RUN series`: for every d_R/d50 of `ratios`, the mean of every quantity over
/// `opts.revs` REVs inside and outside the band at every saved state from the reference on. The
/// REVs are checked in the selection state and the last saved state.
pub fn run_series(dir: &Path, ratios: &[f64], opts: &StudyOptions) -> Result<StudyReport, StudyError> {
    let s = setup(dir, opts)?;
    let qs = chart_quantities(&opts.quantities, SERIES_QUANTITIES)?;
    let mut report = StudyReport { notes: s.notes.clone(), ..Default::default() };
    let steps: Vec<u64> = s.steps.iter().copied().filter(|&st| st >= s.reference_step).collect();
    let last_step = *steps.last().unwrap_or(&s.select.step);
    let last = if last_step == s.select.step { None } else { Some(load_state(dir, last_step)?) };
    let checks: Vec<&SimState> = std::iter::once(&s.select).chain(last.as_ref()).collect();
    let mut picks: Vec<(f64, Vec<usize>, Vec<usize>)> = vec![];
    for &r in ratios {
        let d_r = r * s.d50;
        let (i, o) = (s.pick(Side::Inside, opts.revs, &[d_r], &checks), s.pick(Side::Outside, opts.revs, &[d_r], &checks));
        let path = s.out.join(format!("series_dr{}_revs.csv", tag(r)));
        write_file(&path, centres_csv(&s.select, &s.band, &[(Side::Inside, &i.centres), (Side::Outside, &o.centres)]).as_bytes())?;
        report.files.push(path);
        picks.push((r, i.centres.clone(), o.centres.clone()));
        s.record(&mut report, s.out.join(format!("series_dr{}_selection.json", tag(r))), vec![i, o])?;
    }
    let mut rows: Vec<Vec<SeriesRow>> = vec![vec![]; ratios.len()];
    for &step in &steps {
        let current = load_state(dir, step)?;
        for (k, (r, i, o)) in picks.iter().enumerate() {
            rows[k].push(series_row(&s.reference, &current, i, o, r * s.d50));
        }
    }
    for ((r, _, _), rows) in picks.iter().zip(&rows) {
        let failed = rows.iter().map(|w| w.inside.count - w.inside.ok + w.outside.count - w.outside.ok).sum();
        let total = rows.iter().map(|w| w.inside.count + w.outside.count).sum();
        report.notes.extend(failed_rows_note(&format!("series d_R/d50 = {r}, over {} states", rows.len()), failed, total));
        let path = s.out.join(format!("series_dr{}.csv", tag(*r)));
        write_file(&path, series_csv(rows).as_bytes())?;
        report.files.push(path);
        for q in &qs {
            let path = s.out.join(format!("series_dr{}_{}.png", tag(*r), q.name));
            write_chart(&path, &series_chart(rows, q, *r))?;
            report.files.push(path);
        }
    }
    Ok(report)
}

/// (c) `shearlab study RUN sweep`: the means over `opts.revs` REVs in the band at `step` (the last
/// saved state if `None`) for every d_R/d50 of `ratios`. The REVs are checked at the smallest and
/// the largest size.
pub fn run_sweep(dir: &Path, step: Option<u64>, ratios: &[f64], opts: &StudyOptions) -> Result<StudyReport, StudyError> {
    let s = setup(dir, opts)?;
    let qs = chart_quantities(&opts.quantities, SWEEP_QUANTITIES)?;
    let step = step.unwrap_or(*s.steps.last().expect("never empty"));
    let current = load_state(dir, step)?;
    let smallest = ratios.iter().cloned().fold(f64::INFINITY, f64::min);
    let largest = ratios.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let inside = s.pick(Side::Inside, opts.revs, &[smallest * s.d50, largest * s.d50], &[&current]);
    let mut report = StudyReport { notes: s.notes.clone(), ..Default::default() };
    let centres = inside.centres.clone();
    s.record(&mut report, s.out.join(format!("sweep_step{step}_selection.json")), vec![inside])?;
    let rows = sweep(&s.reference, &current, &centres, s.d50, ratios);
    let failed = rows.iter().map(|w| w.means.count - w.means.ok).sum();
    let total = rows.iter().map(|w| w.means.count).sum();
    report.notes.extend(failed_rows_note(&format!("sweep over {} sizes", rows.len()), failed, total));
    let path = s.out.join(format!("sweep_step{step}_revs.csv"));
    write_file(&path, centres_csv(&s.select, &s.band, &[(Side::Inside, &centres)]).as_bytes())?;
    report.files.push(path);
    let path = s.out.join(format!("sweep_step{step}.csv"));
    write_file(&path, sweep_csv(&rows).as_bytes())?;
    report.files.push(path);
    for q in &qs {
        let path = s.out.join(format!("sweep_step{step}_{}.png", q.name));
        write_chart(&path, &sweep_chart(&rows, q, step))?;
        report.files.push(path);
    }
    Ok(report)
}

/// (d) `shearlab study RUN work`: the work split of `opts.revs` REVs in and out of the band at
/// `step` (the last saved state if `None`), d_R = `ratio` d50. The REVs are checked at `step`.
pub fn run_work(dir: &Path, step: Option<u64>, ratio: f64, opts: &StudyOptions) -> Result<StudyReport, StudyError> {
    let s = setup(dir, opts)?;
    let step = step.unwrap_or(*s.steps.last().expect("never empty"));
    let current = load_state(dir, step)?;
    let d_r = ratio * s.d50;
    let (inside, outside) = (s.pick(Side::Inside, opts.revs, &[d_r], &[&current]), s.pick(Side::Outside, opts.revs, &[d_r], &[&current]));
    let mut report = StudyReport { notes: s.notes.clone(), ..Default::default() };
    let (i, o) = (inside.centres.clone(), outside.centres.clone());
    let base = format!("work_step{step}_dr{}", tag(ratio));
    s.record(&mut report, s.out.join(format!("{base}_selection.json")), vec![inside, outside])?;
    let rows = work(&s.reference, &current, &i, &o, d_r);
    let path = s.out.join(format!("{base}.csv"));
    write_file(&path, work_csv(&rows).as_bytes())?;
    report.files.push(path);
    for (name, chart) in work_charts(&rows, step, ratio) {
        let path = s.out.join(format!("{base}_{}.png", name.trim_start_matches("work_")));
        write_chart(&path, &chart)?;
        report.files.push(path);
    }
    let failed = rows.iter().filter(|w| !w.row.is_ok()).count();
    report.notes.extend(failed_rows_note("work", failed, rows.len()));
    Ok(report)
}

/// One analysed state of a field study.
pub struct Field {
    pub step: u64,
    pub state: SimState,
    /// One row per grain.
    pub rows: Vec<RevRow>,
}

/// (a) `shearlab homogenise RUN --step N,…`: the REV field (one REV per grain, d_R = `ratio` d50)
/// of every step, written as RUN_DIR/homogenise_step<N>_dr<ratio>.csv (every quantity); returns
/// the fields for the maps.
pub fn run_field(dir: &Path, steps: &[u64], ratio: f64, reference: Option<u64>) -> Result<(StudyReport, Vec<Field>), StudyError> {
    if !(ratio.is_finite() && ratio > 0.0) {
        return Err(StudyError::Invalid { what: "--dr".into(), reason: format!("{ratio} must be positive") });
    }
    let (reference_step, source) = reference_step(dir, reference)?;
    let reference = load_state(dir, reference_step)?;
    let d50 = crate::analysis::homogenisation::d50(&reference);
    let mut report = StudyReport::default();
    report.notes.push(format!("reference step {reference_step} ({source}); d_R = {ratio} d50 = {:.4e} m", ratio * d50));
    let mut fields = vec![];
    for &step in steps {
        let state = load_state(dir, step)?;
        let rows = crate::analysis::homogenisation::rev_field(&reference, &state, ratio * d50);
        let mut csv = crate::analysis::homogenisation::csv_header();
        for r in &rows {
            csv.push_str(&r.csv_line());
        }
        let path = dir.join(format!("homogenise_step{step}_dr{}.csv", tag(ratio)));
        write_file(&path, csv.as_bytes())?;
        let bad = rows.iter().filter(|r| !r.is_ok()).count();
        report.notes.push(format!("step {step}: {} REVs, {bad} without averages (see the error column)", rows.len()));
        report.files.push(path);
        fields.push(Field { step, state, rows });
    }
    Ok((report, fields))
}

/// The plane of a field map: two in-plane axes and the axis normal to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum SlicePlane {
    /// x–z: across a plane-strain specimen, the loading axis up (the default).
    #[default]
    Xz,
    Xy,
    Yz,
}

impl SlicePlane {
    /// The in-plane axes and the normal axis (0 = x, 1 = y, 2 = z).
    pub fn axes(self) -> (usize, usize, usize) {
        match self {
            SlicePlane::Xz => (0, 2, 1),
            SlicePlane::Xy => (0, 1, 2),
            SlicePlane::Yz => (1, 2, 0),
        }
    }
}

/// The band's centre line (solid) and edges (dashed) where they cross the slice plane
/// x_k = `level` (m), as segments in mm long enough to span `extent` (mm, the maps' bounding box
/// (lo, hi) per in-plane axis); none when the band is parallel to the slice.
pub fn band_lines(band: &Band, axes: (usize, usize, usize), level: f64, extent: ((f64, f64), (f64, f64))) -> Vec<SliceLine> {
    let (a, b, k) = axes;
    let n = band.normal;
    let len2 = n[a] * n[a] + n[b] * n[b];
    if len2 < 1e-12 {
        return vec![];
    }
    let ((x0, x1), (y0, y1)) = extent;
    let centre = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let half = 0.5 * ((x1 - x0).hypot(y1 - y0)) + 1.0;
    let dir = (-n[b] / len2.sqrt(), n[a] / len2.sqrt());
    [(0.0, false), (-0.5 * band.width, true), (0.5 * band.width, true)]
        .into_iter()
        .map(|(shift, dashed)| {
            // n_a X_a + n_b X_b = c on the slice, in mm.
            let c = (band.offset + shift - n[k] * level) * 1e3;
            let foot = (n[a] * c / len2, n[b] * c / len2);
            // The point of the line nearest the maps' centre, then ± half a diagonal.
            let t = (centre.0 - foot.0) * dir.0 + (centre.1 - foot.1) * dir.1;
            let mid = (foot.0 + t * dir.0, foot.1 + t * dir.1);
            SliceLine {
                from: (mid.0 - half * dir.0, mid.1 - half * dir.1),
                to: (mid.0 + half * dir.0, mid.1 + half * dir.1),
                dashed,
                colour: OVERLAY_RED,
            }
        })
        .collect()
}

/// (a) Maps of `quantities` (default: the overlays of §6) over the grains within one d50 of the
/// specimen's mid-plane along the slice normal, one PNG per field and quantity:
/// RUN_DIR/homogenise_step<N>_dr<ratio>_<quantity>.png, coordinates in mm, REVs without averages
/// grey. The band (`band`, else RUN_DIR/band.json if present) is drawn where it crosses the slice.
pub fn field_slices(
    dir: &Path,
    fields: &[Field],
    ratio: f64,
    quantities: &[String],
    plane: SlicePlane,
    band: Option<&str>,
) -> Result<StudyReport, StudyError> {
    let qs = chart_quantities(quantities, crate::analysis::homogenisation::OVERLAY_NORMS)?;
    let axes = plane.axes();
    let (a, b, k) = axes;
    let mut report = StudyReport::default();
    let band = match band {
        Some(s) => Some(Band::parse(s)?),
        None if dir.join("band.json").exists() => match read_band(&dir.join("band.json")) {
            Ok(b) => Some(b),
            Err(e) => {
                report.notes.push(format!("maps without the band: {e}"));
                None
            }
        },
        None => None,
    };
    let names = ["x", "y", "z"];
    for f in fields {
        let x = &f.state.particles.position;
        let r = &f.state.particles.radius;
        let d50 = crate::analysis::homogenisation::d50(&f.state);
        let (lo, hi) = f.rows.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), row| (lo.min(x[row.id][k]), hi.max(x[row.id][k])));
        let level = 0.5 * (lo + hi);
        let shown: Vec<&RevRow> = f.rows.iter().filter(|row| (x[row.id][k] - level).abs() <= d50).collect();
        if shown.is_empty() {
            report.notes.push(format!("step {}: no grains near the mid-plane {} = {level:e} m", f.step, names[k]));
            continue;
        }
        let points: Vec<(f64, f64)> = shown.iter().map(|row| (x[row.id][a] * 1e3, x[row.id][b] * 1e3)).collect();
        let radii: Vec<f64> = shown.iter().map(|row| r[row.id] * 1e3).collect();
        let ext = |c: fn(&(f64, f64)) -> f64| {
            points.iter().zip(&radii).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (p, r)| (lo.min(c(p) - r), hi.max(c(p) + r)))
        };
        let extent = (ext(|p| p.0), ext(|p| p.1));
        let lines = band.map_or(vec![], |bd| band_lines(&bd, axes, level, extent));
        for q in &qs {
            let values: Vec<f64> = shown.iter().map(|row| (q.get)(row)).collect();
            let slice = FieldSlice {
                title: format!("{} at step {}, d_R/d50 = {ratio}, {} = {:.3} mm", q.symbol, f.step, names[k], level * 1e3),
                x_label: format!("{} [mm]", names[a]),
                y_label: format!("{} [mm]", names[b]),
                colour_label: format!("{} [{}]", q.symbol, q.unit),
                points: &points,
                radii: &radii,
                values: &values,
                lines: lines.clone(),
                range: ColourRange::ROBUST,
            };
            let (w, h) = slice.default_size();
            let path = dir.join(format!("homogenise_step{}_dr{}_{}.png", f.step, tag(ratio), q.name));
            match slice.render_png(w, h) {
                Ok(png) => {
                    write_file(&path, &png)?;
                    report.files.push(path);
                }
                // A norm that no REV has (all NaN) gives no colour scale: say so, go on.
                Err(e) => report.notes.push(format!("step {}, {}: no map ({e})", f.step, q.name)),
            }
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_and_reference_are_read_from_the_run() {
        let dir = std::env::temp_dir().join(format!("shearlab-band-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("band.json"), r#"{"normal":[1,0,0],"offset":0.5,"width":0.1,"angle_deg":45,"profile":[1,2]}"#).unwrap();
        assert_eq!(band_of_run(&dir, None).unwrap().offset, 0.5, "unknown fields are ignored");
        assert_eq!(band_of_run(&dir, Some("0,1,0,2,1")).unwrap().offset, 2.0, "--band wins");
        std::fs::write(dir.join("band.json"), r#"{"normal":[1,0,0],"width":0.1}"#).unwrap();
        assert!(band_of_run(&dir, None).unwrap_err().to_string().contains("offset"));
        // The band detector's report: the slab between the half-maximum edges.
        std::fs::write(
            dir.join("band.json"),
            r#"{"normal":[0,0,1],"offset_m":0.01,"width":{"lower_m":-0.002,"upper_m":0.004,"fwhm_m":0.006},"notes":[]}"#,
        )
        .unwrap();
        let b = band_of_run(&dir, None).unwrap();
        assert!((b.offset - 0.011).abs() < 1e-15 && (b.width - 0.006).abs() < 1e-15, "{b:?}");
        std::fs::write(dir.join("band.json"), r#"{"normal":[0,0,1],"offset_m":0.01,"width":null}"#).unwrap();
        assert!(band_of_run(&dir, None).unwrap_err().to_string().contains("no width"));
        std::fs::write(dir.join("experiment.json"), r#"{"load_start_step":null,"scene":"x"}"#).unwrap();
        assert_eq!(reference_step(&dir, None).unwrap().0, 0);
        std::fs::write(dir.join("experiment.json"), r#"{"load_start_step":1200,"scene":"x"}"#).unwrap();
        assert_eq!(reference_step(&dir, None).unwrap().0, 1200);
        assert_eq!(reference_step(&dir, Some(5)).unwrap().0, 5);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
