//! The homogenisation studies of thesis chapter 6 on a run's saved states (SCENES.md
//! "Homogenisation studies"): (a) the REV field of any norm over all grains at chosen steps,
//! (b) time series of the mean over REVs inside vs outside the band (Figs 6.4, 6.8–6.10), (c) the
//! REV-size sweep over REVs in the band (Fig 6.7), (d) the work split of REVs in and out of the
//! band (Figs 6.5, 6.13). The logic of the `shearlab homogenise` and `shearlab study` commands;
//! outputs are CSV and PNG charts, written atomically.
//!
//! Run directory: saved states `DIR/states/state_<step:010>.json` (`shearlab run
//! --save-states`, [`crate::output::state_file`]; an experiment run saves the start of loading), optionally `DIR/band.json` (the band: `normal`, `offset` = n·x of its centre
//! plane in m, `width` in m; other fields ignored) and `DIR/experiment.json` (`load_start_step`:
//! the reference state, the start of loading).
//!
//! REV selection: inside the band = grains with |n·x − offset| < width/2, outside = grains with
//! |n·x − offset| > 1.5 width, in the positions of one chosen state (by default the last saved
//! one, where the band was detected). Centres are kept away from the specimen's bounding box by
//! min(d_R/2, a quarter of the box) per axis where enough candidates remain, then picked evenly
//! spread by farthest-point sampling from the candidate nearest to the candidates' centroid
//! (ties: lower index), so the choice is deterministic.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::Deserialize;
use thiserror::Error;

use crate::chart::{Chart, FieldSlice, OVERLAY_RED, Series, SliceLine};
use crate::dem::SimState;
use crate::homogenisation::{QUANTITIES, Quantity, RevRow, grains, rev_rows};
use crate::output::{state_file, write_atomic};

/// Why a study could not run.
#[derive(Debug, Error)]
pub enum StudyError {
    #[error("{path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error("{path}: {reason}")]
    Parse { path: String, reason: String },
    #[error("band: {field} = {value} {reason}")]
    Band { field: &'static str, value: String, reason: String },
    #[error("{dir}: no saved states in {dir}/states (run with --save-states)")]
    NoStates { dir: String },
    #[error("{what}: {reason}")]
    Invalid { what: String, reason: String },
    #[error(transparent)]
    Chart(#[from] crate::chart::ChartError),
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
    serde_json::from_str(&text)
        .map_err(|e| StudyError::Parse { path: path.display().to_string(), reason: format!("not a shearlab state: {e}") })
}

/// The steps of every state saved in `dir`, ascending.
pub fn saved_steps(dir: &Path) -> Result<Vec<u64>, StudyError> {
    let states = dir.join("states");
    let entries = std::fs::read_dir(&states).map_err(|_| StudyError::NoStates { dir: dir.display().to_string() })?;
    let mut steps: Vec<u64> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            name.strip_prefix("state_")?.strip_suffix(".json")?.parse().ok()
        })
        .collect();
    steps.sort_unstable();
    if steps.is_empty() {
        return Err(StudyError::NoStates { dir: dir.display().to_string() });
    }
    Ok(steps)
}

#[derive(Deserialize)]
struct ExperimentFile {
    load_start_step: Option<u64>,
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
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let e: ExperimentFile = serde_json::from_str(&text)
        .map_err(|e| StudyError::Parse { path: path.display().to_string(), reason: format!("no load_start_step: {e}") })?;
    Ok(match e.load_start_step {
        Some(s) => (s, format!("{}: load_start_step", path.display())),
        None => (0, format!("{}: load_start_step is null (loading never started)", path.display())),
    })
}

/// A shear band: the slab |n·x − offset| < width/2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    /// Unit normal n.
    pub normal: Vector3<f64>,
    /// n·x of the centre plane, m.
    pub offset: f64,
    /// Width, m.
    pub width: f64,
}

/// band.json: `{ "normal": [x, y, z], "offset": f64, "width": f64 }` (other fields ignored), or the
/// band detector's whole report (`shearlab::band::BandReport`: `offset_m` and a `width` object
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

impl Band {
    /// A band from its normal (any length: a non-unit normal and its offset are scaled together,
    /// so the plane n·x = offset is kept), offset (m) and width (m).
    pub fn new(normal: Vector3<f64>, offset: f64, width: f64) -> Result<Self, StudyError> {
        let len = normal.norm();
        if !(len.is_finite() && len > 0.0) {
            return Err(StudyError::Band {
                field: "normal",
                value: format!("{normal:?}"),
                reason: "must be a finite non-zero vector".into(),
            });
        }
        if !offset.is_finite() {
            return Err(StudyError::Band { field: "offset", value: offset.to_string(), reason: "must be finite (m)".into() });
        }
        if !(width.is_finite() && width > 0.0) {
            return Err(StudyError::Band { field: "width", value: width.to_string(), reason: "must be positive and finite (m)".into() });
        }
        Ok(Band { normal: normal / len, offset: offset / len, width })
    }

    /// `nx,ny,nz,offset,width` (offset and width in m).
    pub fn parse(s: &str) -> Result<Self, StudyError> {
        let v: Vec<f64> = s.split(',').map(|t| t.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| StudyError::Band {
            field: "--band",
            value: s.into(),
            reason: format!("is not five numbers nx,ny,nz,offset,width ({e})"),
        })?;
        if v.len() != 5 {
            return Err(StudyError::Band { field: "--band", value: s.into(), reason: "needs five numbers nx,ny,nz,offset,width".into() });
        }
        Band::new(Vector3::new(v[0], v[1], v[2]), v[3], v[4])
    }

    /// The band of `path` (band.json).
    pub fn read(path: &Path) -> Result<Self, StudyError> {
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
    pub fn of_run(dir: &Path, cli: Option<&str>) -> Result<Self, StudyError> {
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
                Band::read(&path)
            }
        }
    }

    /// Signed distance n·x − offset of a point from the centre plane, m.
    pub fn distance(&self, x: &Vector3<f64>) -> f64 {
        self.normal.dot(x) - self.offset
    }

    /// Whether `x` lies on `side` of the band.
    pub fn holds(&self, side: Side, x: &Vector3<f64>) -> bool {
        let d = self.distance(x).abs();
        match side {
            Side::Inside => d < 0.5 * self.width,
            Side::Outside => d > 1.5 * self.width,
        }
    }
}

/// Inside or outside the band.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Inside,
    Outside,
}

impl Side {
    pub fn name(&self) -> &'static str {
        match self {
            Side::Inside => "inside",
            Side::Outside => "outside",
        }
    }
}

/// Up to `n` REV centre grains of `state` on `side` of `band`, evenly spread (module docs), kept
/// `margin` (m) away from the grains' bounding box per axis where possible. Ascending.
pub fn select_centres(state: &SimState, band: &Band, side: Side, n: usize, margin: f64) -> Vec<usize> {
    select_centres_among(state, &grains(state), band, side, n, margin)
}

/// [`select_centres`] among the grains `ids` of `state` only (indices into its particles; out of
/// range ones are skipped), with the margin (m) from their bounding box: e.g. the grains that
/// stayed with a specimen, so that fragments ejected at a brittle failure neither become
/// centres nor stretch the box. Ascending.
pub fn select_centres_among(state: &SimState, ids: &[usize], band: &Band, side: Side, n: usize, margin: f64) -> Vec<usize> {
    let x = &state.particles.position;
    let ids: Vec<usize> = ids.iter().copied().filter(|&i| i < x.len()).collect();
    let all: Vec<usize> = ids.iter().copied().filter(|&i| band.holds(side, &x[i])).collect();
    if all.is_empty() || n == 0 {
        return vec![];
    }
    let lo = ids.iter().fold(Vector3::repeat(f64::INFINITY), |a, &i| a.inf(&x[i]));
    let hi = ids.iter().fold(Vector3::repeat(f64::NEG_INFINITY), |a, &i| a.sup(&x[i]));
    let m = Vector3::from_fn(|a, _| margin.min(0.25 * (hi[a] - lo[a])).max(0.0));
    let interior: Vec<usize> =
        all.iter().copied().filter(|&i| (0..3).all(|a| x[i][a] >= lo[a] + m[a] && x[i][a] <= hi[a] - m[a])).collect();
    let candidates = if interior.len() >= n { interior } else { all };
    let mid = candidates.iter().map(|&i| x[i]).sum::<Vector3<f64>>() / candidates.len() as f64;
    let first = *candidates.iter().min_by(|&&a, &&b| (x[a] - mid).norm().total_cmp(&(x[b] - mid).norm()).then(a.cmp(&b))).unwrap();
    let mut chosen = vec![first];
    let mut nearest: Vec<f64> = candidates.iter().map(|&i| (x[i] - x[first]).norm()).collect();
    while chosen.len() < n.min(candidates.len()) {
        let (k, _) = nearest.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0))).unwrap();
        let pick = candidates[k];
        if nearest[k] <= 0.0 {
            break;
        }
        chosen.push(pick);
        for (d, &i) in nearest.iter_mut().zip(&candidates) {
            *d = d.min((x[i] - x[pick]).norm());
        }
    }
    chosen.sort_unstable();
    chosen
}

/// Arithmetic means of every [`QUANTITIES`] entry over the REVs that have averages.
#[derive(Debug, Clone, PartialEq)]
pub struct Means {
    /// REVs asked for, and those with averages.
    pub count: usize,
    pub ok: usize,
    /// Mean members per REV (of those with averages).
    pub members: f64,
    /// One mean per entry of [`QUANTITIES`] (NaN if no REV has averages, or a quantity is NaN in
    /// some REV, e.g. the work shares at the reference state).
    pub values: Vec<f64>,
}

impl Means {
    pub fn of(rows: &[RevRow]) -> Self {
        let ok: Vec<&RevRow> = rows.iter().filter(|r| r.is_ok()).collect();
        let n = ok.len() as f64;
        let values =
            QUANTITIES.iter().map(|q| if ok.is_empty() { f64::NAN } else { ok.iter().map(|r| (q.get)(r)).sum::<f64>() / n }).collect();
        let members = if ok.is_empty() { f64::NAN } else { ok.iter().map(|r| r.members as f64).sum::<f64>() / n };
        Means { count: rows.len(), ok: ok.len(), members, values }
    }

    /// The mean of `q`.
    pub fn get(&self, q: &Quantity) -> f64 {
        QUANTITIES.iter().position(|p| p.name == q.name).map_or(f64::NAN, |k| self.values[k])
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

/// (b) One saved state of a time series.
#[derive(Debug, Clone, PartialEq)]
pub struct SeriesRow {
    pub step: u64,
    /// Simulated time, s.
    pub time: f64,
    pub inside: Means,
    pub outside: Means,
}

/// The means over the `inside` and `outside` REV centres of diameter `d_r` (m) in `current`,
/// kinematics from `reference`.
pub fn series_row(reference: &SimState, current: &SimState, inside: &[usize], outside: &[usize], d_r: f64) -> SeriesRow {
    SeriesRow {
        step: current.step,
        time: current.time,
        inside: Means::of(&rev_rows(reference, current, inside, d_r)),
        outside: Means::of(&rev_rows(reference, current, outside, d_r)),
    }
}

/// CSV of a time series: step, time, then the inside and outside means.
pub fn series_csv(rows: &[SeriesRow]) -> String {
    let mut s = format!("step,time,{},{}\n", means_header("inside"), means_header("outside"));
    for r in rows {
        s.push_str(&format!("{},{},{},{}\n", r.step, r.time, means_line(&r.inside), means_line(&r.outside)));
    }
    s
}

/// (c) One REV size of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepRow {
    /// d_R/d50.
    pub ratio: f64,
    /// d_R, m.
    pub diameter: f64,
    pub means: Means,
}

/// d_R/d50 = `from`, `from + by`, … up to `to` (inclusive within 1e-9 of a step).
pub fn sweep_ratios(from: f64, to: f64, by: f64) -> Result<Vec<f64>, StudyError> {
    if !(from > 0.0 && to >= from && by > 0.0 && from.is_finite() && to.is_finite()) {
        return Err(StudyError::Invalid { what: format!("sweep {from}..{to} by {by}"), reason: "needs 0 < from ≤ to and by > 0".into() });
    }
    let n = ((to - from) / by + 1e-9).floor() as usize;
    if n > 10_000 {
        return Err(StudyError::Invalid { what: format!("sweep {from}..{to} by {by}"), reason: "more than 10 000 sizes".into() });
    }
    Ok((0..=n).map(|k| from + by * k as f64).collect())
}

/// The means over the REVs around `centres` in `current` for every d_R/d50 of `ratios`
/// (d50 in m), kinematics from `reference`: the loss of information with REV size (Fig 6.7).
/// The lead's banded-specimen test calls this with REV centres in the band.
pub fn sweep(reference: &SimState, current: &SimState, centres: &[usize], d50: f64, ratios: &[f64]) -> Vec<SweepRow> {
    ratios
        .iter()
        .map(|&ratio| {
            let diameter = ratio * d50;
            SweepRow { ratio, diameter, means: Means::of(&rev_rows(reference, current, centres, diameter)) }
        })
        .collect()
}

/// CSV of a sweep.
pub fn sweep_csv(rows: &[SweepRow]) -> String {
    let mut s = format!("ratio,diameter,{}\n", means_header("inside"));
    for r in rows {
        s.push_str(&format!("{},{},{}\n", r.ratio, r.diameter, means_line(&r.means)));
    }
    s
}

/// (d) The work split of one REV.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkRow {
    pub side: Side,
    /// Rank by W_sf within its side, from 1 (Fig 6.5 arranges the REVs by increasing W_sf).
    pub rank: usize,
    pub row: RevRow,
}

/// The work split of the `inside` and `outside` REVs (diameter `d_r`, m), each side sorted by
/// increasing W_sf (REVs without averages last, by grain).
pub fn work(reference: &SimState, current: &SimState, inside: &[usize], outside: &[usize], d_r: f64) -> Vec<WorkRow> {
    let mut out = vec![];
    for (side, centres) in [(Side::Inside, inside), (Side::Outside, outside)] {
        let mut rows = rev_rows(reference, current, centres, d_r);
        rows.sort_by(|a, b| match (a.is_ok(), b.is_ok()) {
            (true, true) => a.w_sf.total_cmp(&b.w_sf).then(a.id.cmp(&b.id)),
            (true, false) => std::cmp::Ordering::Less,
            (false, true) => std::cmp::Ordering::Greater,
            (false, false) => a.id.cmp(&b.id),
        });
        out.extend(rows.into_iter().enumerate().map(|(k, row)| WorkRow { side, rank: k + 1, row }));
    }
    out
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
        .map(|n| crate::homogenisation::quantity(n).map_err(|reason| StudyError::Invalid { what: "--quantity".into(), reason }))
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
    let band = Band::of_run(dir, opts.band.as_deref())?;
    let select_step = opts.select_step.unwrap_or(*steps.last().expect("saved_steps is never empty"));
    let select = load_state(dir, select_step)?;
    let d50 = crate::homogenisation::d50(&reference);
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
    fn centres(&self, revs: usize, d_r: f64) -> (Vec<usize>, Vec<usize>) {
        let inside = select_centres(&self.select, &self.band, Side::Inside, revs, 0.5 * d_r);
        let outside = select_centres(&self.select, &self.band, Side::Outside, revs, 0.5 * d_r);
        (inside, outside)
    }

    /// An error without REVs in the band; a note when a side has fewer than asked for.
    fn check(&self, inside: &[usize], outside: Option<&[usize]>, revs: usize) -> Result<Vec<String>, StudyError> {
        if inside.is_empty() {
            return Err(StudyError::Invalid { what: "band".into(), reason: "no grain lies inside it in the selection state".into() });
        }
        let mut notes = vec![];
        if inside.len() < revs {
            notes.push(format!("asked for {revs} REVs inside the band, found {}", inside.len()));
        }
        if let Some(o) = outside
            && o.len() < revs
        {
            notes.push(format!("asked for {revs} REVs outside the band, found {}", o.len()));
        }
        Ok(notes)
    }
}

/// (b) `shearlab study RUN series`: for every d_R/d50 of `ratios`, the mean of every quantity over
/// `opts.revs` REVs inside and outside the band at every saved state from the reference on.
pub fn run_series(dir: &Path, ratios: &[f64], opts: &StudyOptions) -> Result<StudyReport, StudyError> {
    let s = setup(dir, opts)?;
    let qs = chart_quantities(&opts.quantities, SERIES_QUANTITIES)?;
    let mut report = StudyReport { notes: s.notes.clone(), ..Default::default() };
    let picks: Vec<(f64, Vec<usize>, Vec<usize>)> = ratios
        .iter()
        .map(|&r| {
            let (i, o) = s.centres(opts.revs, r * s.d50);
            (r, i, o)
        })
        .collect();
    for (r, i, o) in &picks {
        report.notes.extend(s.check(i, Some(o), opts.revs)?);
        let path = s.out.join(format!("series_dr{}_revs.csv", tag(*r)));
        write_file(&path, centres_csv(&s.select, &s.band, &[(Side::Inside, i), (Side::Outside, o)]).as_bytes())?;
        report.files.push(path);
    }
    let mut rows: Vec<Vec<SeriesRow>> = vec![vec![]; ratios.len()];
    for &step in s.steps.iter().filter(|&&st| st >= s.reference_step) {
        let current = load_state(dir, step)?;
        for (k, (r, i, o)) in picks.iter().enumerate() {
            rows[k].push(series_row(&s.reference, &current, i, o, r * s.d50));
        }
    }
    for ((r, _, _), rows) in picks.iter().zip(&rows) {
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
/// saved state if `None`) for every d_R/d50 of `ratios`.
pub fn run_sweep(dir: &Path, step: Option<u64>, ratios: &[f64], opts: &StudyOptions) -> Result<StudyReport, StudyError> {
    let s = setup(dir, opts)?;
    let qs = chart_quantities(&opts.quantities, SWEEP_QUANTITIES)?;
    let step = step.unwrap_or(*s.steps.last().expect("never empty"));
    let current = load_state(dir, step)?;
    let smallest = ratios.iter().cloned().fold(f64::INFINITY, f64::min);
    let (inside, _) = s.centres(opts.revs, smallest * s.d50);
    let mut report = StudyReport { notes: s.notes.clone(), ..Default::default() };
    report.notes.extend(s.check(&inside, None, opts.revs)?);
    let rows = sweep(&s.reference, &current, &inside, s.d50, ratios);
    let path = s.out.join(format!("sweep_step{step}_revs.csv"));
    write_file(&path, centres_csv(&s.select, &s.band, &[(Side::Inside, &inside)]).as_bytes())?;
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
/// `step` (the last saved state if `None`), d_R = `ratio` d50.
pub fn run_work(dir: &Path, step: Option<u64>, ratio: f64, opts: &StudyOptions) -> Result<StudyReport, StudyError> {
    let s = setup(dir, opts)?;
    let step = step.unwrap_or(*s.steps.last().expect("never empty"));
    let current = load_state(dir, step)?;
    let d_r = ratio * s.d50;
    let (inside, outside) = s.centres(opts.revs, d_r);
    let mut report = StudyReport { notes: s.notes.clone(), ..Default::default() };
    report.notes.extend(s.check(&inside, Some(&outside), opts.revs)?);
    let rows = work(&s.reference, &current, &inside, &outside, d_r);
    let base = format!("work_step{step}_dr{}", tag(ratio));
    let path = s.out.join(format!("{base}.csv"));
    write_file(&path, work_csv(&rows).as_bytes())?;
    report.files.push(path);
    for (name, chart) in work_charts(&rows, step, ratio) {
        let path = s.out.join(format!("{base}_{}.png", name.trim_start_matches("work_")));
        write_chart(&path, &chart)?;
        report.files.push(path);
    }
    let failed = rows.iter().filter(|w| !w.row.is_ok()).count();
    if failed > 0 {
        report.notes.push(format!("{failed} REVs without averages (see the error column)"));
    }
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
    let d50 = crate::homogenisation::d50(&reference);
    let mut report = StudyReport::default();
    report.notes.push(format!("reference step {reference_step} ({source}); d_R = {ratio} d50 = {:.4e} m", ratio * d50));
    let mut fields = vec![];
    for &step in steps {
        let state = load_state(dir, step)?;
        let rows = crate::homogenisation::rev_field(&reference, &state, ratio * d50);
        let mut csv = crate::homogenisation::csv_header();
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

/// The in-plane axes and the normal axis of a slice plane `xz`, `xy` or `yz`.
pub fn slice_axes(plane: &str) -> Result<(usize, usize, usize), StudyError> {
    match plane {
        "xz" => Ok((0, 2, 1)),
        "xy" => Ok((0, 1, 2)),
        "yz" => Ok((1, 2, 0)),
        _ => Err(StudyError::Invalid { what: format!("--plane {plane}"), reason: "must be xz, xy or yz".into() }),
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
    plane: &str,
    band: Option<&str>,
) -> Result<StudyReport, StudyError> {
    let qs = chart_quantities(quantities, crate::homogenisation::OVERLAY_NORMS)?;
    let axes = slice_axes(plane)?;
    let (a, b, k) = axes;
    let mut report = StudyReport::default();
    let band = match band {
        Some(s) => Some(Band::parse(s)?),
        None if dir.join("band.json").exists() => match Band::read(&dir.join("band.json")) {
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
        let d50 = crate::homogenisation::d50(&f.state);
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

    fn grid_state() -> SimState {
        // 20 × 4 × 20 grains on a 1 mm lattice in the x–z plane.
        let mut st = SimState::new(vec![crate::dem::Material::elastic("m", 2500.0, 1e8, 0.3)], 1e-8, 1e-5, 1);
        for z in 0..20 {
            for y in 0..4 {
                for x in 0..20 {
                    st.particles.push(Vector3::new(x as f64, y as f64, z as f64) * 1e-3, 0.5e-3, 2500.0, 0);
                }
            }
        }
        st
    }

    #[test]
    fn band_input_is_checked() {
        let b = Band::parse("0, 0, 2, 0.02, 0.004").unwrap();
        // A non-unit normal scales with its offset: the plane z = 0.01 m.
        assert_eq!((b.normal, b.offset, b.width), (Vector3::z(), 0.01, 0.004));
        assert!(b.holds(Side::Inside, &Vector3::new(5.0, 0.0, 0.0119)) && !b.holds(Side::Inside, &Vector3::new(0.0, 0.0, 0.0121)));
        assert!(b.holds(Side::Outside, &Vector3::new(0.0, 0.0, 0.0161)) && !b.holds(Side::Outside, &Vector3::new(0.0, 0.0, 0.0159)));
        for bad in ["0,0,0,1,1", "1,0,0,1", "1,0,0,1,-1", "1,0,x,1,1", "1,0,0,nan,1"] {
            let e = Band::parse(bad).unwrap_err().to_string();
            assert!(e.starts_with("band: "), "{bad}: {e}");
        }
        let dir = std::env::temp_dir().join(format!("shearlab-band-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("band.json"), r#"{"normal":[1,0,0],"offset":0.5,"width":0.1,"angle_deg":45,"profile":[1,2]}"#).unwrap();
        assert_eq!(Band::of_run(&dir, None).unwrap().offset, 0.5, "unknown fields are ignored");
        assert_eq!(Band::of_run(&dir, Some("0,1,0,2,1")).unwrap().offset, 2.0, "--band wins");
        std::fs::write(dir.join("band.json"), r#"{"normal":[1,0,0],"width":0.1}"#).unwrap();
        assert!(Band::of_run(&dir, None).unwrap_err().to_string().contains("offset"));
        // The band detector's report: the slab between the half-maximum edges.
        std::fs::write(
            dir.join("band.json"),
            r#"{"normal":[0,0,1],"offset_m":0.01,"width":{"lower_m":-0.002,"upper_m":0.004,"fwhm_m":0.006},"notes":[]}"#,
        )
        .unwrap();
        let b = Band::of_run(&dir, None).unwrap();
        assert!((b.offset - 0.011).abs() < 1e-15 && (b.width - 0.006).abs() < 1e-15, "{b:?}");
        std::fs::write(dir.join("band.json"), r#"{"normal":[0,0,1],"offset_m":0.01,"width":null}"#).unwrap();
        assert!(Band::of_run(&dir, None).unwrap_err().to_string().contains("no width"));
        std::fs::write(dir.join("experiment.json"), r#"{"load_start_step":null,"scene":"x"}"#).unwrap();
        assert_eq!(reference_step(&dir, None).unwrap().0, 0);
        std::fs::write(dir.join("experiment.json"), r#"{"load_start_step":1200,"scene":"x"}"#).unwrap();
        assert_eq!(reference_step(&dir, None).unwrap().0, 1200);
        assert_eq!(reference_step(&dir, Some(5)).unwrap().0, 5);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn selection_is_on_its_side_spread_and_deterministic() {
        let st = grid_state();
        // A horizontal band z ∈ (8.5, 11.5) mm.
        let band = Band::new(Vector3::z(), 10e-3, 3e-3).unwrap();
        let inside = select_centres(&st, &band, Side::Inside, 15, 1.5e-3);
        let outside = select_centres(&st, &band, Side::Outside, 15, 1.5e-3);
        assert_eq!((inside.len(), outside.len()), (15, 15));
        let x = &st.particles.position;
        assert!(inside.iter().all(|&i| (x[i].z - 10e-3).abs() < 1.5e-3));
        assert!(outside.iter().all(|&i| (x[i].z - 10e-3).abs() > 4.5e-3));
        // Kept away from the box (x, z within 1.5 mm of the faces; y: a quarter of 3 mm) and
        // spread: the 15 in-band centres cover most of the 20 mm width, none two within 1 mm.
        assert!(inside.iter().all(|&i| x[i].x >= 1.5e-3 && x[i].x <= 17.5e-3 && x[i].y >= 0.75e-3 && x[i].y <= 2.25e-3));
        let xs: Vec<f64> = inside.iter().map(|&i| x[i].x).collect();
        assert!(xs.iter().cloned().fold(f64::INFINITY, f64::min) <= 3e-3 && xs.iter().cloned().fold(0.0, f64::max) >= 15e-3);
        let mut closest = f64::INFINITY;
        for (a, &i) in inside.iter().enumerate() {
            for &j in &inside[a + 1..] {
                closest = closest.min((x[i] - x[j]).norm());
            }
        }
        // 15 of the 96 candidate sites (16 × 2 × 3 at 1 mm) at spacing ≥ √2 mm: any cluster, e.g.
        // the 15 lowest indices, would hold 1 mm neighbours.
        assert!(closest >= 1.4e-3, "closest pair {closest} m");
        assert_eq!(select_centres(&st, &band, Side::Inside, 15, 1.5e-3), inside, "deterministic");
        // Asking for more than there are returns them all.
        assert_eq!(select_centres(&st, &band, Side::Inside, 10_000, 0.0).len(), 3 * 4 * 20);
    }

    #[test]
    fn selection_among_some_grains_ignores_the_others() {
        // Two grains ejected 0.5 m and 1 m away, in the band's slab: they stretch the box of all
        // grains to a metre, so the nearer one is interior and, the farthest point from the
        // rest, is picked by select_centres.
        let mut st = grid_state();
        st.particles.push(Vector3::new(0.5, 1e-3, 10e-3), 0.5e-3, 2500.0, 0);
        st.particles.push(Vector3::new(1.0, 1e-3, 10e-3), 0.5e-3, 2500.0, 0);
        let stray = st.particles.len() - 2;
        let band = Band::new(Vector3::z(), 10e-3, 3e-3).unwrap();
        assert!(select_centres(&st, &band, Side::Inside, 15, 1.5e-3).contains(&stray));
        let ids: Vec<usize> = (0..stray).collect();
        let inside = select_centres_among(&st, &ids, &band, Side::Inside, 15, 1.5e-3);
        // Without it: the grid's own selection, the margin from the grid's box.
        assert_eq!(inside, select_centres(&grid_state(), &band, Side::Inside, 15, 1.5e-3));
        // Out-of-range indices are skipped, not a panic.
        assert_eq!(select_centres_among(&st, &[stray + 5], &band, Side::Inside, 3, 0.0), Vec::<usize>::new());
    }

    #[test]
    fn sweep_sizes() {
        assert_eq!(sweep_ratios(2.0, 12.0, 0.5).unwrap().len(), 21);
        assert_eq!(*sweep_ratios(2.0, 12.0, 0.5).unwrap().last().unwrap(), 12.0);
        let r = sweep_ratios(2.2, 3.7, 0.75).unwrap();
        assert!(r.len() == 3 && (r[1] - 2.95).abs() < 1e-12 && (r[2] - 3.7).abs() < 1e-12, "{r:?}");
        assert!(sweep_ratios(3.0, 2.0, 1.0).is_err() && sweep_ratios(2.0, 3.0, 0.0).is_err());
    }
}
