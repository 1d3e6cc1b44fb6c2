//! The homogenisation studies of thesis chapter 6 on a run's saved states (SCENES.md
//! "Homogenisation studies"): (a) the REV field of any norm over all grains at chosen steps,
//! (b) time series of the mean over REVs inside vs outside the band (Figs 6.4, 6.8–6.10), (c) the
//! REV-size sweep over REVs in the band (Fig 6.7), (d) the work split of REVs in and out of the
//! band (Figs 6.5, 6.13). The logic of the `shearlab homogenise` and `shearlab study` commands;
//! outputs are CSV and PNG charts, written atomically.
//!
//! Run directory: saved states `DIR/states/state_<step:010>.json` (`shearlab run
//! --save-states`, [`crate::io::run_files::state_file`]; an experiment run saves the start of loading), optionally `DIR/band.json` (the band: `normal`, `offset` = n·x of its centre
//! plane in m, `width` in m; other fields ignored) and `DIR/experiment.json` (`load_start_step`:
//! the reference state, the start of loading).
//!
//! REV selection: inside the band = grains with |n·x − offset| < width/2, outside = grains with
//! |n·x − offset| > 1.5 width, in the positions of one chosen state (by default the last saved
//! one, where the band was detected). Candidates are the free grains (driven layers and membrane
//! nodes out) that stayed with the specimen ([`crate::analysis::membership::stayed_with_specimen`]) in the
//! selection state and in every state the study evaluates them in (work, sweep: the analysed
//! state; series: the last saved state). They are ordered by farthest-point sampling from the
//! candidate nearest to the candidates' centroid (ties: lower index), those at least
//! min(d_R/2, a quarter of the box) per axis inside the specimen's bounding box first, so the
//! order is deterministic and evenly spread. The centres are the first N candidates in that
//! order whose REVs have averages ([`RevRow::is_ok`]) in the checked states (work: the analysed
//! state; sweep: the analysed state at the smallest and largest d_R; series: the selection and
//! the last saved state): a degenerate REV is replaced by the next candidate. What was left out
//! and replaced is written to `*_selection.json` and the notes ([`Selection`]).

use nalgebra::Vector3;
use serde::Serialize;
use thiserror::Error;

use crate::analysis::homogenisation::{QUANTITIES, Quantity, RevRow, grains, rev_rows};
use crate::analysis::membership::stayed_with_specimen;
use crate::dem::SimState;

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
    /// A chart could not be drawn (the message of the chart's error).
    #[error("{0}")]
    Chart(String),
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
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

/// The REV centre candidates of `state` on `side` of `band` in selection order (module docs):
/// free grains that stayed with the specimen in `state` and in every state of `also`, those
/// `margin` (m; at most a quarter of the box per axis) inside the bounding box of the specimen's
/// grains first. Lazy: each next candidate costs one pass over the candidates.
pub struct Candidates<'a> {
    x: &'a [Vector3<f64>],
    ids: Vec<usize>,
    interior: Vec<bool>,
    /// Distance to the nearest candidate handed out so far, m (infinite before the first).
    nearest: Vec<f64>,
    taken: Vec<bool>,
    first: Option<usize>,
    /// Grains (membrane nodes excluded) on the side in `state`.
    pub on_side: usize,
    /// Of those, left out as driven (not free in `state`).
    pub driven: usize,
    /// Of those, left out as not with the specimen in `state` or a state of `also`.
    pub left_specimen: usize,
}

impl<'a> Candidates<'a> {
    pub fn new(state: &'a SimState, band: &Band, side: Side, margin: f64, also: &[&SimState]) -> Self {
        let p = &state.particles;
        let x = &p.position;
        let all = grains(state);
        let mut is_grain = vec![false; p.len()];
        for &i in &all {
            is_grain[i] = true;
        }
        let with = stayed_with_specimen(x, &p.radius, &is_grain);
        let with_also: Vec<Vec<bool>> = also
            .iter()
            .map(|s| {
                let mut g = vec![false; s.particles.len()];
                for i in grains(s) {
                    g[i] = true;
                }
                stayed_with_specimen(&s.particles.position, &s.particles.radius, &g)
            })
            .collect();
        let stayed = |i: usize| with[i] && with_also.iter().all(|w| w.get(i).copied().unwrap_or(false));
        let on_side: Vec<usize> = all.iter().copied().filter(|&i| band.holds(side, &x[i])).collect();
        let driven = on_side.iter().filter(|&&i| !p.motion[i].is_free()).count();
        let left_specimen = on_side.iter().filter(|&&i| p.motion[i].is_free() && !stayed(i)).count();
        let ids: Vec<usize> = on_side.iter().copied().filter(|&i| p.motion[i].is_free() && stayed(i)).collect();
        // The specimen's box: its grains only (a fragment 30 mm away must not widen it).
        let body: Vec<usize> = all.iter().copied().filter(|&i| with[i]).collect();
        let lo = body.iter().fold(Vector3::repeat(f64::INFINITY), |a, &i| a.inf(&x[i]));
        let hi = body.iter().fold(Vector3::repeat(f64::NEG_INFINITY), |a, &i| a.sup(&x[i]));
        let m = Vector3::from_fn(|a, _| margin.min(0.25 * (hi[a] - lo[a])).max(0.0));
        let interior: Vec<bool> = ids.iter().map(|&i| (0..3).all(|a| x[i][a] >= lo[a] + m[a] && x[i][a] <= hi[a] - m[a])).collect();
        // The first: nearest the centroid of the interior candidates (of all if none is interior).
        let pool: Vec<usize> = (0..ids.len()).filter(|&k| interior[k]).collect();
        let pool = if pool.is_empty() { (0..ids.len()).collect() } else { pool };
        let first = (!pool.is_empty()).then(|| {
            let mid = pool.iter().map(|&k| x[ids[k]]).sum::<Vector3<f64>>() / pool.len() as f64;
            *pool.iter().min_by(|&&a, &&b| (x[ids[a]] - mid).norm().total_cmp(&(x[ids[b]] - mid).norm()).then(a.cmp(&b))).unwrap()
        });
        let n = ids.len();
        Candidates {
            x,
            ids,
            interior,
            nearest: vec![f64::INFINITY; n],
            taken: vec![false; n],
            first,
            on_side: on_side.len(),
            driven,
            left_specimen,
        }
    }

    /// The candidates in all (free grains on the side with the specimen).
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }
}

impl Iterator for Candidates<'_> {
    type Item = usize;

    fn next(&mut self) -> Option<usize> {
        let k = match self.first.take() {
            Some(k) => k,
            // Farthest from those handed out, interior first; ties: the lower index.
            None => (0..self.ids.len()).filter(|&k| !self.taken[k]).max_by(|&a, &b| {
                self.interior[a].cmp(&self.interior[b]).then(self.nearest[a].total_cmp(&self.nearest[b])).then(b.cmp(&a))
            })?,
        };
        self.taken[k] = true;
        let pick = self.x[self.ids[k]];
        for (d, &i) in self.nearest.iter_mut().zip(&self.ids) {
            *d = d.min((self.x[i] - pick).norm());
        }
        Some(self.ids[k])
    }
}

/// Up to `n` REV centre grains of `state` on `side` of `band`: the first `n` [`Candidates`]
/// (margin in m), their REVs unchecked. Ascending.
pub fn select_centres(state: &SimState, band: &Band, side: Side, n: usize, margin: f64) -> Vec<usize> {
    let mut chosen: Vec<usize> = Candidates::new(state, band, side, margin, &[]).take(n).collect();
    chosen.sort_unstable();
    chosen
}

/// A candidate whose REV had no averages, replaced by the next one.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FailedRev {
    pub id: usize,
    /// Step of the checked state where it failed, and why.
    pub step: u64,
    pub error: String,
}

/// How the REV centres of one side were found: the centres, what was left out, what was
/// replaced. Written to the study's `*_selection.json`, summarised in its notes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Selection {
    pub side: Side,
    /// The smallest REV diameter checked (its half is the margin), m.
    pub diameter: f64,
    pub asked: usize,
    /// The centres, ascending: their REVs have averages in every checked state.
    pub centres: Vec<usize>,
    /// The state whose positions picked them, and the states their REVs were checked in.
    pub selection_step: u64,
    pub checked_steps: Vec<u64>,
    /// Grains (membrane nodes excluded) on the side in the selection state.
    pub on_side: usize,
    /// Of those, left out: driven (not free) …
    pub driven: usize,
    /// … or not with the specimen in the selection state or a checked state.
    pub left_specimen: usize,
    /// The candidates that remained (free, with the specimen), tried in order until N passed.
    pub candidates: usize,
    /// Candidates tried whose REV had no averages, in the order tried (each replaced by the next).
    pub failed: Vec<FailedRev>,
}

impl Selection {
    /// The first `n` [`Candidates`] of `state` with the specimen in every state of `checks` whose
    /// REVs have averages in every state of `checks` at every diameter of `diameters` (m, the
    /// smallest sets the margin d_R/2), kinematics from `reference`.
    pub fn pick(
        reference: &SimState,
        state: &SimState,
        band: &Band,
        side: Side,
        n: usize,
        diameters: &[f64],
        checks: &[&SimState],
    ) -> Selection {
        let smallest = diameters.iter().copied().fold(f64::INFINITY, f64::min);
        Self::pick_with(state, band, side, n, smallest, checks, rev_check(reference, checks, diameters))
    }

    /// The first `n` [`Candidates`] (margin `diameter`/2, m; with the specimen in every state of
    /// `also`) that `check` passes. `check` gets a batch of grains and returns, per grain, `None`
    /// or the (step, error) of its first failing REV; batches are tried in order, so the result
    /// does not depend on their size.
    pub fn pick_with(
        state: &SimState,
        band: &Band,
        side: Side,
        n: usize,
        diameter: f64,
        also: &[&SimState],
        check: impl Fn(&[usize]) -> Vec<Option<(u64, String)>>,
    ) -> Selection {
        let mut c = Candidates::new(state, band, side, 0.5 * diameter, also);
        let mut sel = Selection {
            side,
            diameter,
            asked: n,
            centres: vec![],
            selection_step: state.step,
            checked_steps: also.iter().map(|s| s.step).collect(),
            on_side: c.on_side,
            driven: c.driven,
            left_specimen: c.left_specimen,
            candidates: c.len(),
            failed: vec![],
        };
        while sel.centres.len() < n {
            let batch: Vec<usize> = c.by_ref().take((n - sel.centres.len()).max(8)).collect();
            if batch.is_empty() {
                break;
            }
            for (id, err) in batch.iter().zip(check(&batch)) {
                if sel.centres.len() == n {
                    break;
                }
                match err {
                    None => sel.centres.push(*id),
                    Some((step, error)) => sel.failed.push(FailedRev { id: *id, step, error }),
                }
            }
        }
        sel.centres.sort_unstable();
        sel
    }

    /// One line for the notes.
    pub fn note(&self) -> String {
        let side = self.side.name();
        let replaced = self.failed.len();
        let pool = format!(
            "{} grains on this side in step {}: {} driven and {} that left the specimen left out, {} candidates",
            self.on_side, self.selection_step, self.driven, self.left_specimen, self.candidates
        );
        if self.centres.len() == self.asked {
            format!("{side}: {} REVs as asked ({pool}; {replaced} REVs without averages replaced by the next candidates)", self.asked)
        } else {
            format!(
                "{side}: only {} of the {} REVs asked for ({pool}, all tried; {replaced} of them had REVs without averages)",
                self.centres.len(),
                self.asked
            )
        }
    }
}

/// The check of [`Selection::pick`]: the REVs of every diameter of `diameters` (m) in every
/// state of `states` (kinematics from `reference`).
fn rev_check<'a>(
    reference: &'a SimState,
    states: &'a [&'a SimState],
    diameters: &'a [f64],
) -> impl Fn(&[usize]) -> Vec<Option<(u64, String)>> + 'a {
    move |ids: &[usize]| {
        let mut out: Vec<Option<(u64, String)>> = vec![None; ids.len()];
        for st in states {
            for &d_r in diameters {
                for (o, row) in out.iter_mut().zip(rev_rows(reference, st, ids, d_r)) {
                    if o.is_none() && !row.is_ok() {
                        *o = Some((st.step, row.error));
                    }
                }
            }
        }
        out
    }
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
    fn candidates_are_free_grains_with_the_specimen_and_failed_revs_are_replaced() {
        let mut st = grid_state();
        let band = Band::new(Vector3::z(), 10e-3, 3e-3).unwrap();
        // A grain flung 40 mm off the specimen but inside the band's slab: farthest-point
        // sampling would take it second (farthest from everything) if it were a candidate.
        let flung = st.particles.push(Vector3::new(60e-3, 1e-3, 10e-3), 0.5e-3, 2500.0, 0);
        // The band's grains of the row y = 0 are driven.
        let x = st.particles.position.clone();
        let driven: Vec<usize> = (0..x.len()).filter(|&i| band.holds(Side::Inside, &x[i]) && x[i].y == 0.0).collect();
        for &i in &driven {
            st.particles.motion[i] = crate::dem::Motion::FIXED;
        }
        let c = Candidates::new(&st, &band, Side::Inside, 1.5e-3, &[]);
        // 3 × 4 × 20 lattice grains in the band, one row of 3 × 20 driven, and the flung grain.
        assert_eq!((c.on_side, c.driven, c.left_specimen, c.len()), (241, 60, 1, 180));
        let order: Vec<usize> = c.collect();
        assert_eq!(order.len(), 180);
        assert!(!order.contains(&flung) && !order.iter().any(|i| driven.contains(i)));
        // The box is the specimen's (the flung grain does not widen it): the first 96 are the
        // interior sites (x, z 1.5 mm inside, y a quarter of 3 mm), then the rest.
        assert!(order[..96].iter().all(|&i| x[i].x >= 1.5e-3 && x[i].x <= 17.5e-3 && x[i].y >= 0.75e-3 && x[i].y <= 2.25e-3));
        // Every REV of an even grain "fails": the centres are the first 10 odd grains of the
        // order, the even ones tried before the 10th are the replaced ones, in order.
        let check = |ids: &[usize]| ids.iter().map(|&i| (i % 2 == 0).then(|| (7, format!("planted {i}")))).collect();
        let sel = Selection::pick_with(&st, &band, Side::Inside, 10, 3e-3, &[], check);
        let mut want: Vec<usize> = order.iter().copied().filter(|i| i % 2 == 1).take(10).collect();
        let tenth = order.iter().position(|&i| i == want[9]).unwrap();
        want.sort_unstable();
        assert_eq!(sel.centres, want);
        let replaced: Vec<usize> = order[..tenth].iter().copied().filter(|i| i % 2 == 0).collect();
        assert_eq!(sel.failed.iter().map(|f| f.id).collect::<Vec<_>>(), replaced);
        assert!(sel.failed.iter().all(|f| f.step == 7 && f.error == format!("planted {}", f.id)));
        assert!(sel.note().starts_with("inside: 10 REVs as asked"), "{}", sel.note());
        // Candidates that run out: said so, with every candidate tried.
        let none = |ids: &[usize]| ids.iter().map(|_| Some((7, "planted".to_string()))).collect();
        let sel = Selection::pick_with(&st, &band, Side::Inside, 10, 3e-3, &[], none);
        assert!(sel.centres.is_empty() && sel.failed.len() == 180);
        assert!(sel.note().starts_with("inside: only 0 of the 10 REVs asked for"), "{}", sel.note());
        // A grain with the specimen in the selection state but flung in a checked state is no
        // candidate either.
        let mut later = st.clone();
        later.particles.position[order[0]] = Vector3::new(-50e-3, 0.0, 10e-3);
        let c = Candidates::new(&st, &band, Side::Inside, 1.5e-3, &[&later]);
        assert_eq!((c.left_specimen, c.len()), (2, 179));
        assert!(!c.into_iter().any(|i| i == order[0]));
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
