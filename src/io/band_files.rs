//! The files of a band analysis: `band.json`, the profile and polarisation tables, and the
//! charts (Figs 5.8, 5.9, the field slices), written atomically.

use std::io;
use std::path::Path;

use nalgebra::Vector3;

use crate::analysis::band::{BandInput, BandReport, BandSearch, ScoreSource};
use crate::analysis::specimen_band::{BandScore, BandSummary, SpecimenBand, analyse_specimen_band};
use crate::dem::SimState;
use crate::io::atomic::write_atomic;
use crate::io::chart::{Chart, ColourRange, FieldSlice, OVERLAY_ORANGE, OVERLAY_RED, PolarHistogram, PolarMark, Series, SliceLine};

/// The files of a specimen's band ([`SpecimenBand`] of `current`) into `out` (created):
/// [`write_band_outputs`] with the dissipation map, and the broken-bond map where the specimen
/// has bonds. Returns the file names written.
pub fn write_specimen_band(out: &Path, band: &SpecimenBand, current: &SimState) -> io::Result<Vec<String>> {
    let mut fields = vec![
        SliceField { name: "dissipated", label: "dissipation since loading (J/m³)", values: &band.dissipation },
        SliceField { name: "strain", label: "local shear strain since loading", values: &band.strain },
    ];
    if band.bonded {
        fields.push(SliceField { name: "broken_bonds", label: "broken fraction of initial bonds", values: &band.broken });
    }
    std::fs::create_dir_all(out)?;
    write_band_outputs(out, &band.report, &band.more, &band.input(current), &fields)
}

/// The band of `current` against `reference` ([`analyse_specimen_band`]) and its files in
/// `out`: what `shearlab band` and a finished experiment run write.
pub fn analyse_band(
    reference: &SimState,
    current: &SimState,
    material: u16,
    plane_strain: bool,
    out: &Path,
    score: BandScore,
    boundary_d50: f64,
) -> Result<(BandSummary, Vec<String>), String> {
    let band = analyse_specimen_band(reference, current, material, plane_strain, score, boundary_d50)?;
    let files = write_specimen_band(out, &band, current).map_err(|e| format!("writing the band outputs: {e}"))?;
    Ok((band.summary, files))
}

/// An extra scalar drawn as `grains_<name>.png` by [`write_band_outputs`].
#[derive(Debug, Clone, Copy)]
pub struct SliceField<'a> {
    /// File name part: ASCII letters, digits, `_` and `-`.
    pub name: &'a str,
    /// Colour-bar label with the unit, e.g. `dissipated energy (J)`.
    pub label: &'a str,
    /// One value per grain of the input.
    pub values: &'a [f64],
}

/// Writes the band outputs into `dir` and returns the file names written, in order.
///
/// - `band.json`: the whole [`BandReport`].
/// - `band_profile.csv`: `distance_m,distance_d50,count,mean_score,mean_rotation_rad,used`.
/// - `polarisation.csv`: `psi_lo_deg,psi_hi_deg,magnitude_lo_rad,magnitude_hi_rad,count`
///   (header only when there is no polarisation).
/// - `band_profile.png`: mean score against distance / d50, with background, half level
///   and edges (Fig 5.9).
/// - `polarisation.png`: polar histogram, angle ψ, radius |ϕ̄|, colour the count, with the dip
///   (0°) and strike (90°, 270°) marked (Fig 5.8); skipped without polarisation.
/// - `grains_rotation.png` and one `grains_<name>.png` per extra field: a slice through the
///   specimen containing z and the band normal (plane strain: the x–z plane with the whole
///   depth; spatial: grains within `slice_half_thickness_d50` of the plane through the
///   centroid), discs coloured by the value over their 2nd–98th percentile
///   ([`ColourRange::ROBUST`]), the band's centre line solid and its edges dashed in red, and
///   those of the `more` crossing bands in orange; none when the slice holds no grain (a
///   specimen whose pieces flew apart leaves the plane through their centroid empty).
///
/// Every file is written atomically ([`write_atomic`]). `input` must be the input the report
/// was made from.
pub fn write_band_outputs(
    dir: &Path,
    report: &BandReport,
    more: &[BandReport],
    input: &BandInput,
    fields: &[SliceField],
) -> io::Result<Vec<String>> {
    let invalid = |m: String| io::Error::new(io::ErrorKind::InvalidInput, m);
    let n = input.positions.len();
    if input.rotations.len() != n || input.radii.len() != n || input.include.is_some_and(|m| m.len() != n) {
        return Err(invalid(format!("band outputs: input slices differ in length (positions {n})")));
    }
    for f in fields {
        let ok = !f.name.is_empty() && f.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !ok || f.name == "rotation" {
            return Err(invalid(format!("band outputs: field name {:?} must be ASCII letters, digits, _ or - and not 'rotation'", f.name)));
        }
        if f.values.len() != n {
            return Err(invalid(format!("band outputs: field {} has {} values for {n} grains", f.name, f.values.len())));
        }
    }
    let chart_err = |e: crate::io::chart::ChartError| io::Error::other(e.to_string());
    let mut written = Vec::new();
    let mut put = |name: &str, bytes: &[u8]| -> io::Result<()> {
        write_atomic(&dir.join(name), bytes)?;
        written.push(name.to_string());
        Ok(())
    };
    put("band.json", serde_json::to_string_pretty(report).map_err(io::Error::other)?.as_bytes())?;

    let mut csv = String::from("distance_m,distance_d50,count,mean_score,mean_rotation_rad,used\n");
    for b in &report.profile {
        csv += &format!("{},{},{},{},{},{}\n", b.distance_m, b.distance_d50, b.count, b.mean_score, b.mean_rotation_rad, u8::from(b.used));
    }
    put("band_profile.csv", csv.as_bytes())?;
    let mut csv = String::from("psi_lo_deg,psi_hi_deg,magnitude_lo_rad,magnitude_hi_rad,count\n");
    if let Some(p) = &report.polarisation {
        let nm = p.magnitude_edges_rad.len() - 1;
        for (k, c) in p.counts.iter().enumerate() {
            let (a, m) = (k / nm, k % nm);
            let (e, r) = (&p.psi_edges_deg, &p.magnitude_edges_rad);
            csv += &format!("{},{},{},{},{c}\n", e[a], e[a + 1], r[m], r[m + 1]);
        }
    }
    put("polarisation.csv", csv.as_bytes())?;

    put("band_profile.png", &profile_chart(report).render_png(900, 600).map_err(chart_err)?)?;
    if let Some(p) = &report.polarisation {
        let polar = PolarHistogram {
            title: format!("Rotation axes in the band: polarisation ratio {:.2} (isotropic 1)", p.ratio),
            radius_label: "radius: |ϕ| (rad); angle: rotation axis ψ from the dip".into(),
            colour_label: "number of grains".into(),
            angle_bins: p.psi_edges_deg.len() - 1,
            radius_edges: p.magnitude_edges_rad.clone(),
            counts: p.counts.iter().map(|&c| f64::from(c)).collect(),
            marks: vec![
                PolarMark { angle_deg: 0.0, label: "dip".into(), dashed: false },
                PolarMark { angle_deg: 90.0, label: "strike".into(), dashed: true },
                PolarMark { angle_deg: 270.0, label: "strike".into(), dashed: true },
            ],
        };
        put("polarisation.png", &polar.render_png(800, 720).map_err(chart_err)?)?;
    }

    let view = SliceView::new(report, more, input);
    if view.grains.is_empty() {
        // Nothing in the slice (a specimen that flew apart leaves the centroid's plane empty):
        // the report and profile stand, there is no map to draw.
        return Ok(written);
    }
    let rot: Vec<f64> = input.rotations.iter().map(|r| r.norm()).collect();
    let maps = std::iter::once(SliceField { name: "rotation", label: "|ϕ| (rad)", values: &rot }).chain(fields.iter().copied());
    for f in maps {
        let values: Vec<f64> = view.grains.iter().map(|&i| f.values[i]).collect();
        let width = report.width.as_ref().map_or(String::new(), |w| format!(", FWHM {:.1} d50", w.fwhm_d50));
        let crossing: Vec<String> = more.iter().map(|m| format!("{:.1}°", m.inclination_deg)).collect();
        let width = if crossing.is_empty() { width } else { format!("{width}; and {}", crossing.join(", ")) };
        let slice = FieldSlice {
            title: format!("{}: band θ = {:.1}°{width}", f.label, report.inclination_deg),
            x_label: view.x_label.clone(),
            y_label: "z (mm)".into(),
            colour_label: f.label.into(),
            points: &view.points,
            radii: &view.radii,
            values: &values,
            lines: view.lines.clone(),
            range: ColourRange::ROBUST,
        };
        let (w, h) = slice.default_size();
        put(&format!("grains_{}.png", f.name), &slice.render_png(w, h).map_err(chart_err)?)?;
    }
    Ok(written)
}

/// The band profile as a line chart (Fig 5.9).
fn profile_chart(report: &BandReport) -> Chart {
    let d50 = report.d50_m;
    let points = report.profile.iter().map(|b| (b.distance_d50, if b.used { b.mean_score } else { f64::NAN })).collect();
    let y_label = match report.score {
        ScoreSource::Rotation => "mean |ϕ| (rad)",
        ScoreSource::Indicator => "mean indicator",
    };
    let mut series = vec![Series { label: "profile (bins of used grains)".into(), points, dashed: false }];
    if let Some(w) = &report.width {
        let (x0, x1) = (report.profile[0].distance_d50, report.profile[report.profile.len() - 1].distance_d50);
        let flat = |label: &str, y: f64| Series { label: label.into(), points: vec![(x0, y), (x1, y)], dashed: true };
        series.push(flat("background", w.background));
        series.push(flat("half maximum", w.half_level));
        let (lo, hi, gap) = (w.background.min(w.peak), w.peak, (f64::NAN, f64::NAN));
        let (a, b) = (w.lower_m / d50, w.upper_m / d50);
        // One series, broken by a non-finite point, so both edges share a colour.
        let points = vec![(a, lo), (a, hi), gap, (b, lo), (b, hi)];
        series.push(Series { label: format!("edges: FWHM {:.2} d50", w.fwhm_d50), points, dashed: true });
    }
    Chart {
        title: format!("Profile across the band (θ = {:.1}°, L = {:.2})", report.inclination_deg, report.localisation.ratio),
        x_label: "signed distance from the band centre / d50".into(),
        y_label: y_label.into(),
        series,
    }
}

/// Grains of the slice drawn by [`write_band_outputs`], in mm, with the band's lines.
struct SliceView {
    grains: Vec<usize>,
    points: Vec<(f64, f64)>,
    radii: Vec<f64>,
    lines: Vec<SliceLine>,
    x_label: String,
}

impl SliceView {
    /// Slice plane through the centroid spanned by e1 (the horizontal part of n, pointing
    /// to +x; x itself for a horizontal band) and z.
    fn new(report: &BandReport, more: &[BandReport], input: &BandInput) -> SliceView {
        let n = report.normal;
        let horizontal = Vector3::new(n.x, n.y, 0.0);
        let mut e1 = if horizontal.norm() > 1e-9 { horizontal.normalize() } else { Vector3::x() };
        if e1.x < 0.0 || (e1.x == 0.0 && e1.y < 0.0) {
            e1 = -e1;
        }
        let across = Vector3::z().cross(&e1);
        // Slice coordinates from the centroid of the included grains (a crossing band's report
        // has the centroid of the grains left to it).
        let ids = (0..input.positions.len()).filter(|&i| input.include.is_none_or(|m| m[i]));
        let count = ids.clone().count().max(1) as f64;
        let p0 = ids.fold(Vector3::zeros(), |a, i| a + input.positions[i]) / count;
        let half = report.params.slice_half_thickness_d50 * report.d50_m;
        let keep = |i: usize| {
            input.include.is_none_or(|m| m[i])
                && (report.params.search == BandSearch::PlaneStrain || (input.positions[i] - p0).dot(&across).abs() <= half)
        };
        let grains: Vec<usize> = (0..input.positions.len()).filter(|&i| keep(i)).collect();
        let mm = 1e3;
        let points: Vec<(f64, f64)> = grains
            .iter()
            .map(|&i| {
                let r = input.positions[i] - p0;
                (r.dot(&e1) * mm, r.z * mm)
            })
            .collect();
        let radii: Vec<f64> = grains.iter().map(|&i| input.radii[i] * mm).collect();
        let mut lines = Self::band_lines(report, p0, e1, &points, &radii);
        for m in more {
            lines.extend(Self::band_lines(m, p0, e1, &points, &radii).into_iter().map(|l| SliceLine { colour: OVERLAY_ORANGE, ..l }));
        }
        let x_label = if e1 == Vector3::x() { "x (mm)".to_string() } else { format!("along ({:.2}, {:.2}, 0) (mm)", e1.x, e1.y) };
        SliceView { grains, points, radii, lines, x_label }
    }

    /// The centre plane and the half-maximum edges cut with the slice plane through `p0`
    /// (slice coordinates are relative to it, mm), clipped to the
    /// drawn grains' bounding box.
    fn band_lines(report: &BandReport, p0: Vector3<f64>, e1: Vector3<f64>, points: &[(f64, f64)], radii: &[f64]) -> Vec<SliceLine> {
        let n = report.normal;
        // In slice coordinates (u, v) the plane n·x = c reads a u + b v = c − n·p0 (mm).
        let (a, b) = (n.dot(&e1), n.z);
        let norm = a.hypot(b);
        let ends = points.iter().zip(radii).flat_map(|(p, r)| [(p.0 - r, p.1 - r), (p.0 + r, p.1 + r)]);
        let (u0, u1, v0, v1) = ends.fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |acc, (u, v)| {
            (acc.0.min(u), acc.1.max(u), acc.2.min(v), acc.3.max(v))
        });
        if norm <= 1e-9 || u1 <= u0 || v1 <= v0 {
            return Vec::new();
        }
        let mut shifts = vec![(0.0, false)];
        if let Some(w) = &report.width {
            shifts.push((w.lower_m, true));
            shifts.push((w.upper_m, true));
        }
        let base = (report.offset_m - n.dot(&p0)) * 1e3;
        let clip = |k: f64| -> Option<((f64, f64), (f64, f64))> {
            // Point on the line nearest the origin, direction along it; Liang–Barsky clip.
            let (px, py) = (a * k / (norm * norm), b * k / (norm * norm));
            let (dx, dy) = (-b / norm, a / norm);
            let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
            for (p, d, lo, hi) in [(px, dx, u0, u1), (py, dy, v0, v1)] {
                if d.abs() < 1e-12 {
                    if p < lo || p > hi {
                        return None;
                    }
                    continue;
                }
                let (ta, tb) = ((lo - p) / d, (hi - p) / d);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
            (t1 > t0).then_some(((px + t0 * dx, py + t0 * dy), (px + t1 * dx, py + t1 * dy)))
        };
        let lines = shifts.into_iter().filter_map(|(s, dashed)| clip(base + s * 1e3).map(|(from, to)| (from, to, dashed)));
        lines.map(|(from, to, dashed)| SliceLine { from, to, dashed, colour: OVERLAY_RED }).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::band::detect_band;
    use crate::analysis::band::tests::{MM, Specimen, grains, plane_strain_params, planted, sigma_5d50};

    /// 3 000 grains of a 7 × 14 mm plane-strain specimen (seed `seed`) with a planted 5 d50
    /// band at 45°, and its report.
    fn planted_band(seed: u64) -> (Specimen, BandReport) {
        let (positions, radii, mut rng) = grains(seed, 3000, false);
        let n0 = Vector3::new(-1.0, 0.0, 1.0).normalize();
        let rotations = planted(&positions, &mut rng, n0, Vector3::new(3.5, 1.45, 7.0) * MM, sigma_5d50(), Vector3::y());
        let s = Specimen { positions, rotations, radii, include: None };
        let report = detect_band(&s.input(), &plane_strain_params()).unwrap();
        (s, report)
    }

    #[test]
    fn outputs_are_written_and_read_back() {
        let (s, report) = planted_band(61);
        let dir = std::env::temp_dir().join(format!("band-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let energy: Vec<f64> = s.rotations.iter().map(|r| 1e-6 * r.norm()).collect();
        let extra = [SliceField { name: "dissipated", label: "dissipated energy (J)", values: &energy }];
        let files = write_band_outputs(&dir, &report, &[], &s.input(), &extra).unwrap();
        let expected = [
            "band.json",
            "band_profile.csv",
            "polarisation.csv",
            "band_profile.png",
            "polarisation.png",
            "grains_rotation.png",
            "grains_dissipated.png",
        ];
        assert_eq!(files, expected);
        let size = |name: &str| {
            let bytes = std::fs::read(dir.join(name)).unwrap();
            let reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().unwrap();
            (reader.info().width, reader.info().height)
        };
        assert_eq!(size("band_profile.png"), (900, 600));
        assert_eq!(size("polarisation.png"), (800, 720));
        // 7 x 14 mm: plot 760 px high, ~380 px wide, plus 320 px of margins.
        let (w, h) = size("grains_rotation.png");
        assert!(h == 900 && (650..=760).contains(&w), "{w}x{h}");
        assert_eq!(size("grains_dissipated.png"), (w, h));
        let back: BandReport = serde_json::from_slice(&std::fs::read(dir.join("band.json")).unwrap()).unwrap();
        assert_eq!(back, report, "band.json round-trips exactly");
        let profile = std::fs::read_to_string(dir.join("band_profile.csv")).unwrap();
        assert_eq!(profile.lines().count(), report.profile.len() + 1);
        let polar = std::fs::read_to_string(dir.join("polarisation.csv")).unwrap();
        assert_eq!(polar.lines().count(), 24 * 8 + 1);
        let total: u32 = polar.lines().skip(1).map(|l| l.rsplit(',').next().unwrap().parse::<u32>().unwrap()).sum();
        assert_eq!(total as usize, report.polarisation.as_ref().unwrap().grains.len());
        assert!(!dir.read_dir().unwrap().any(|e| e.unwrap().file_name().to_string_lossy().ends_with(".tmp")));
        let bad = [SliceField { name: "../x", label: "x", values: &energy }];
        assert_eq!(write_band_outputs(&dir, &report, &[], &s.input(), &bad).unwrap_err().kind(), io::ErrorKind::InvalidInput);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_specimen_that_flew_apart_gets_its_report_without_maps() {
        // A spatial band's maps show the grains within 1.5 d50 of the plane through the
        // centroid. Two pieces 0.2 m apart across that plane (a cylinder whose halves slid
        // off each other) leave it empty: the report, profile and polar files are written, the
        // maps left out, and no error (it once failed the whole band output of a run with
        // "no grains to draw").
        let (s, mut report) = planted_band(62);
        report.params.search = BandSearch::Spatial;
        let apart: Vec<Vector3<f64>> =
            s.positions.iter().enumerate().map(|(i, x)| x + Vector3::y() * if i % 2 == 0 { 0.1 } else { -0.1 }).collect();
        let flown = Specimen { positions: apart, ..s };
        let dir = std::env::temp_dir().join(format!("band-test-apart-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let files = write_band_outputs(&dir, &report, &[], &flown.input(), &[]).unwrap();
        assert_eq!(files, ["band.json", "band_profile.csv", "polarisation.csv", "band_profile.png", "polarisation.png"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
