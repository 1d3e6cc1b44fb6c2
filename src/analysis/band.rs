//! Shear-band analysis: band plane, width and localisation from per-grain rotations (or any
//! per-grain scalar) and rotation polarisation in the band (thesis §5.3, Figs 5.7–5.9); the
//! files are written by [`crate::io::band_files`].
//!
//! Pure analysis on slices of grain data (no Bevy, egui or rerun). Coordinates follow the
//! scenes: z is the loading axis; in plane strain x is lateral and y the depth (the band then
//! contains y); a cylinder's axis is z.
//!
//! # Method
//! 1. **Score and votes.** Each included grain gets a score, its rotation magnitude |ϕ̄|
//!    (ϕ̄ = ∫ω dt, rad) or the caller's indicator (dissipated energy, broken-bond fraction).
//!    The [`BandParams::top_fraction`] q of grains with the highest scores are the votes.
//! 2. **Hough-style slab vote.** For a candidate unit normal n, every grain's projection n·x
//!    is spread over nodes spaced h = w/8 (cloud-in-cell, linear between the two nearest
//!    nodes) with weight 1 − q′ for a vote and −q′ for any other grain (q′ = votes/grains);
//!    a sliding sum over 8 nodes is then the *excess* number of votes in a slab of width
//!    w = [`BandParams::slab_width_d50`]·d50 over what a homogeneous specimen puts there.
//!    The best offset maximises it. Weighting by the excess instead of the raw count keeps
//!    the vote from favouring directions in which the specimen is thin (a plane-strain slab
//!    normal to y holds all grains and scores 0), and the cloud-in-cell spreading makes the
//!    score continuous in n, so it can be refined.
//! 3. **Orientation search.** [`BandSearch::PlaneStrain`]: n = (cos β, 0, sin β), β on a 1°
//!    grid over [0°, 180°). [`BandSearch::Spatial`]: a Fibonacci grid of
//!    [`BandParams::spatial_directions`] normals over the upper hemisphere. The vote finds
//!    the band but not its exact tilt: while the slab still holds the whole (thinner) strip
//!    of votes its score only grows as the slab's chord through the specimen shortens, a
//!    bias of several degrees. The orientation is therefore refined, within 20° of the
//!    vote's best, on the *contrast* of the profile along n: the between-bin sum of squares
//!    of the grains' score ranks (ties share their mean rank) in bins of w/8, the
//!    cloud-in-cell spreading as above. It uses every grain, so the chord has no weight, and
//!    it peaks where the profile is sharpest; ranks keep a few fast-spinning grains from
//!    dominating. Plane strain: 0.25° steps, then 0.025° steps; spatial: pattern search
//!    (8 tangent neighbours, step halved from 4° to 0.05°). The first maximum in grid order
//!    wins, so results are bitwise deterministic; candidates are scored in parallel and
//!    reduced in order. The slab's offset is the vote's best offset at the final normal.
//! 4. **Profile (Fig 5.9).** Grains are binned by signed distance d = n·x − offset in bins of
//!    [`BandParams::bin_width_d50`]·d50 centred on multiples of the bin width; each bin has
//!    its count, mean score and mean |ϕ̄|.
//! 5. **Width.** Full width at half maximum above the outside background, see
//!    [`BandWidth`]; the offset is then moved to the middle of the two half-maximum crossings
//!    and the profile and width are measured again on that centre.
//! 6. **Localisation.** L = (fraction of the votes in the best slab) / (fraction of all
//!    grains in it), see [`Localisation`].
//! 7. **Polarisation (Fig 5.8).** For the band's grains, the rotation vector projected onto
//!    the band plane and its angle ψ from the dip direction, see [`Polarisation`].

use nalgebra::Vector3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Grain data for a band analysis; all slices index the same grains.
#[derive(Debug, Clone, Copy)]
pub struct BandInput<'a> {
    /// Grain centres, m.
    pub positions: &'a [Vector3<f64>],
    /// Accumulated rotation since a reference state, ϕ̄ = ∫ω dt, rad (`Particles::rotation`).
    pub rotations: &'a [Vector3<f64>],
    /// Grain radii, m (> 0).
    pub radii: &'a [f64],
    /// Which grains take part (e.g. `false` for membrane particles); `None`: all.
    pub include: Option<&'a [bool]>,
    /// A scalar that detects the band instead of |ϕ̄| (e.g. dissipated energy, J, or the
    /// broken-bond fraction; finite for every included grain); the profile reports both.
    /// `None`: detect on |ϕ̄|.
    pub indicator: Option<&'a [f64]>,
}

/// How the band plane's orientation is searched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum BandSearch {
    /// Plane strain: the band contains the depth axis y, one angle is searched.
    PlaneStrain,
    /// Any orientation (cylinders and other 3-D specimens): normals over a hemisphere.
    Spatial,
}

/// Parameters of [`detect_band`]; [`Default`] gives the documented values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BandParams {
    /// Orientation search; default [`BandSearch::Spatial`] (use `PlaneStrain` for biaxial tests).
    pub search: BandSearch,
    /// Fraction q of the included grains, highest scores first, that vote for the band, in
    /// (0, 0.5]; default 0.15. A band of 5 d50 across a specimen ~10 d50 wide holds ~30 % of
    /// the grains, so its upper half carries the votes.
    pub top_fraction: f64,
    /// Width w of the voting slab, in d50 (> 0); default 4 (below the 5–6 d50 expected).
    pub slab_width_d50: f64,
    /// Profile bin width, in d50 (> 0); default 0.5 (ten bins across a 5 d50 band).
    pub bin_width_d50: f64,
    /// Profile bins with fewer grains are reported but not used for the width; default 5.
    pub min_bin_count: usize,
    /// Fewest included grains analysed (≥ 20); default 50.
    pub min_grains: usize,
    /// L at or above which a band is claimed (> 1); default 1.5, see [`Localisation`].
    pub localisation_threshold: f64,
    /// Number of ψ sectors of the polarisation histogram over 360° (1 to 3600); default 24.
    pub psi_bins: usize,
    /// Number of magnitude bins of the polarisation histogram (1 to 1000); default 8.
    pub magnitude_bins: usize,
    /// Half-angle around the strike counted as polarised, degrees in (0, 90); default 30,
    /// for which isotropic axes give a fraction 1/3.
    pub strike_half_angle_deg: f64,
    /// Normals on the hemisphere grid of the spatial search (100 to 100 000); default 2000
    /// (spacing ≈ √(2π/2000) rad ≈ 3.2°).
    pub spatial_directions: usize,
    /// Half-thickness of the slice drawn for a spatial search, in d50 (> 0); default 1.5. A
    /// plane-strain slice shows the whole depth, as the band contains y.
    pub slice_half_thickness_d50: f64,
}

impl Default for BandParams {
    fn default() -> Self {
        Self {
            search: BandSearch::Spatial,
            top_fraction: 0.15,
            slab_width_d50: 4.0,
            bin_width_d50: 0.5,
            min_bin_count: 5,
            min_grains: 50,
            localisation_threshold: 1.5,
            psi_bins: 24,
            magnitude_bins: 8,
            strike_half_angle_deg: 30.0,
            spatial_directions: 2000,
            slice_half_thickness_d50: 1.5,
        }
    }
}

/// Why no band analysis could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BandError {
    /// Grain data unusable: lengths differ, a value is not finite, a radius is not positive.
    #[error("band input {field}: {reason}")]
    Input {
        /// The offending field, with the grain index where there is one (`radii[12]`).
        field: String,
        /// What is wrong, with the value.
        reason: String,
    },
    /// A parameter outside its range.
    #[error("band parameter {field} = {value}: {reason}")]
    Param {
        /// Field of [`BandParams`].
        field: &'static str,
        /// Its value.
        value: String,
        /// The allowed range.
        reason: String,
    },
    /// Fewer included grains than [`BandParams::min_grains`].
    #[error("band detection needs at least {needed} included grains, got {got}")]
    TooFewGrains {
        /// Included grains.
        got: usize,
        /// The minimum.
        needed: usize,
    },
    /// Nothing to detect a band from (all rotations zero, a constant indicator, ...).
    #[error("no band signal: {0}")]
    NoSignal(String),
}

/// What the band was detected from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ScoreSource {
    /// Rotation magnitude |ϕ̄|, rad.
    Rotation,
    /// The caller's [`BandInput::indicator`].
    Indicator,
}

/// One bin of the profile across the band (Fig 5.9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProfileBin {
    /// Bin centre: signed distance from the band's centre plane along its normal, m.
    pub distance_m: f64,
    /// The same in d50.
    pub distance_d50: f64,
    /// Included grains in the bin.
    pub count: usize,
    /// Mean score (|ϕ̄| in rad, or the indicator); 0 for an empty bin.
    pub mean_score: f64,
    /// Mean |ϕ̄|, rad; 0 for an empty bin.
    pub mean_rotation_rad: f64,
    /// Whether the bin holds at least [`BandParams::min_bin_count`] grains and so enters the
    /// width measurement.
    pub used: bool,
}

/// Band width: full width at half maximum (FWHM) of the score profile above the background.
///
/// - Peak P: the largest mean score among used bins within the voting slab (|d| ≤ w/2).
/// - Background B: starts as the median of all used bins' means; then, repeatedly, the
///   median of the used bins whose centres lie more than half the current FWHM beyond either
///   edge (if fewer than 3, any used bin beyond the edges) until B no longer changes (at most
///   50 rounds).
/// - Half level H = B + (P − B)/2. Each edge is found walking outwards from the peak bin to
///   the first used bin below H, linearly interpolated against the last used bin at or above
///   it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BandWidth {
    /// Lower edge (signed distance from the centre plane), m.
    pub lower_m: f64,
    /// Upper edge, m.
    pub upper_m: f64,
    /// FWHM = upper − lower, m.
    pub fwhm_m: f64,
    /// FWHM in d50.
    pub fwhm_d50: f64,
    /// Peak P (score unit).
    pub peak: f64,
    /// Background B (score unit).
    pub background: f64,
    /// Half level H (score unit).
    pub half_level: f64,
    /// Bins the final background was taken from.
    pub background_bins: usize,
    /// Rounds until B settled.
    pub iterations: usize,
}

/// Localisation measure L, the enrichment of the votes in the best slab of width w.
///
/// L = (k/K) / (n/N): k of the K votes and n of the N included grains lie within w/2 of the
/// slab centre (hard cut). Homogeneous deformation gives L ≈ 1 plus the bias of maximising
/// over offsets (and, through the refinement, orientations): with f = n/N the relative
/// scatter of k/K about f is σ = √((1 − f)/(f K)) (binomial), and the maximum lies a few σ
/// above 1. For N = 7000, q = 0.15, f ≈ 0.27 that is σ ≈ 0.05.
///
/// Calibration on the synthetic specimens of the tests (random grains, radii 0.08–0.4 mm,
/// 7 × 2.9 × 14 mm plane strain with 7000 grains, a cylinder of 3.5 mm radius and 14 mm
/// height with 4355): random rotations gave L = 1.04–1.18 (plane strain) and 1.05–1.28
/// (cylinder), (L − 1)/σ = 1.0–3.3, over 30 seeds each; a planted band of FWHM 5 d50 at 45°
/// (50° in the cylinder) gave L = 3.2–3.8 with noise of 0.2 × its amplitude, and L ≈ 1.6–1.75
/// still with noise 5 × its amplitude. The default threshold 1.5 lies ≥ 3.5σ above the worst
/// random case and below the noisiest band. σ grows as 1/√N: below N ≈ 2000 included grains
/// (σ > 0.1) judge by `significance` (≳ 5) rather than by L.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Localisation {
    /// L.
    pub ratio: f64,
    /// k/K.
    pub vote_fraction: f64,
    /// n/N.
    pub grain_fraction: f64,
    /// σ = √((1 − f)/(f K)), the scatter of L about 1 for a homogeneous specimen (0 if f is 0 or 1).
    pub sigma: f64,
    /// (L − 1)/σ, 0 where σ is 0.
    pub significance: f64,
    /// The threshold applied.
    pub threshold: f64,
    /// L ≥ threshold: a band is claimed.
    pub localised: bool,
}

/// One band grain's rotation axis in the band plane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolarGrain {
    /// Grain index in the input.
    pub index: usize,
    /// ψ: angle of the in-plane rotation axis from the up-dip direction towards the strike
    /// s = n × dip, degrees in [0, 360).
    pub psi_deg: f64,
    /// |ϕ̄|, rad.
    pub magnitude_rad: f64,
    /// |ϕ̄ − (ϕ̄·n) n|, the in-plane part, rad.
    pub in_plane_rad: f64,
}

/// Rotation polarisation of the band's grains (Fig 5.8).
///
/// The rotation vector is projected onto the band plane; its angle ψ is measured from the
/// up-dip direction (0°, the band's maximum slope) towards the strike (90°), signed, so a
/// rotation and its opposite differ by 180°. Grains that rotate "in the direction of the
/// slope" have axes along the strike, ψ ≈ 90° or 270°. The polarisation ratio compares the
/// share of the in-plane rotation "mass" Σ|ϕ̄_plane| with axes within ±a of the strike (either
/// sense) to the share 4a/360° of isotropic axes (1/3 for a = 30°): 1 when isotropic, up to
/// 360°/(4a) when all axes lie along the strike.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Polarisation {
    /// Sector edges over ψ, degrees (`psi_bins` + 1 values from 0 to 360).
    pub psi_edges_deg: Vec<f64>,
    /// Magnitude bin edges, rad, from 0 to the largest |ϕ̄| among the grains with an axis.
    pub magnitude_edges_rad: Vec<f64>,
    /// Grains per (ψ sector, magnitude bin), sector-major.
    pub counts: Vec<u32>,
    /// Each band grain with a defined in-plane axis, in index order.
    pub grains: Vec<PolarGrain>,
    /// Band grains without an in-plane axis (no rotation or a rotation along n).
    pub undefined_axes: usize,
    /// Share of Σ|ϕ̄_plane| with ψ within ±a of 90° or 270°.
    pub strike_fraction: f64,
    /// 4a/360°, the share of isotropic axes.
    pub isotropic_fraction: f64,
    /// strike_fraction / isotropic_fraction.
    pub ratio: f64,
    /// Circular mean of ψ weighted by |ϕ̄_plane|, degrees in [0, 360): the shear sense.
    pub mean_psi_deg: f64,
    /// Length of that weighted mean resultant, 0 (no preferred sense) to 1.
    pub resultant_length: f64,
}

/// Result of [`detect_band`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BandReport {
    /// The parameters used.
    pub params: BandParams,
    /// What detected the band.
    pub score: ScoreSource,
    /// Included grains N.
    pub grains: usize,
    /// Votes K (≤ ⌈qN⌉: fewer when grains tie at the lowest score).
    pub votes: usize,
    /// d50 of the included grains, m: their median diameter by count
    /// ([`crate::prep::grading::median_diameter`], the one d50 of every output).
    pub d50_m: f64,
    /// Voting slab width w, m.
    pub slab_width_m: f64,
    /// Profile bin width, m.
    pub bin_width_m: f64,
    /// Mean position of the included grains, m.
    pub centroid_m: Vector3<f64>,
    /// Unit normal n of the band plane, sign chosen with n_z ≥ 0.
    pub normal: Vector3<f64>,
    /// The band's centre plane is {x : n·x = offset}, m.
    pub offset_m: f64,
    /// The point of the centre plane nearest the centroid, m.
    pub centre_m: Vector3<f64>,
    /// Inclination θ of the band plane against the plane normal to z, degrees in [0, 90].
    pub inclination_deg: f64,
    /// Up-dip unit vector: the steepest direction in the band plane, pointing to +z (x when the
    /// band is horizontal).
    pub dip: Vector3<f64>,
    /// Strike unit vector s = n × dip (horizontal, in the band plane).
    pub strike: Vector3<f64>,
    /// Excess votes in the best slab (votes − q′·grains there), the maximised quantity.
    pub excess_votes: f64,
    /// Localisation measure and the band claim.
    pub localisation: Localisation,
    /// Profile across the band, by increasing distance.
    pub profile: Vec<ProfileBin>,
    /// FWHM width; `None` when it cannot be measured (see `notes`).
    pub width: Option<BandWidth>,
    /// Indices of the band's grains, increasing: included grains within the half-maximum edges
    /// (within the voting slab when there is no width).
    pub band_grains: Vec<usize>,
    /// Polarisation of the band grains; `None` when none of them rotates.
    pub polarisation: Option<Polarisation>,
    /// Why a part is missing or a claim is not made, in words.
    pub notes: Vec<String>,
}

impl BandReport {
    /// Signed distance of `x` from the band's centre plane, m (positive along the normal).
    pub fn signed_distance(&self, x: &Vector3<f64>) -> f64 {
        self.normal.dot(x) - self.offset_m
    }

    /// Whether `x` lies within one FWHM of the centre plane (or the voting slab's width w where
    /// that is wider or there is no width): the reach [`detect_bands`] clears around a band.
    pub fn near(&self, x: &Vector3<f64>) -> bool {
        self.signed_distance(x).abs() <= self.width.as_ref().map_or(0.0, |w| w.fwhm_m).max(self.slab_width_m)
    }

    /// Whether `x` lies within the band's half-maximum edges (within the voting slab when
    /// there is no width).
    pub fn contains(&self, x: &Vector3<f64>) -> bool {
        let d = self.signed_distance(x);
        match &self.width {
            Some(w) => (w.lower_m..=w.upper_m).contains(&d),
            None => d.abs() <= self.slab_width_m / 2.0,
        }
    }
}

/// Finds the dominant band plane, its profile, width, localisation and polarisation.
///
/// See the module documentation for the method. Errors: input lengths or values unusable
/// ([`BandError::Input`]), a parameter out of range ([`BandError::Param`]), too few included
/// grains, or no signal (all scores equal, e.g. all rotations zero). Parts that cannot be
/// measured on valid input (no width, no polarisation) are `None` with a note; no value of
/// the report is NaN.
pub fn detect_band(input: &BandInput, params: &BandParams) -> Result<BandReport, BandError> {
    check_params(params)?;
    check_input(input)?;
    let mut notes = Vec::new();
    let included: Vec<usize> = (0..input.positions.len()).filter(|&i| input.include.is_none_or(|m| m[i])).collect();
    let n_grains = included.len();
    if n_grains < params.min_grains {
        return Err(BandError::TooFewGrains { got: n_grains, needed: params.min_grains });
    }
    let rot_mag: Vec<f64> = included.iter().map(|&i| input.rotations[i].norm()).collect();
    let (source, score): (ScoreSource, Vec<f64>) = match input.indicator {
        Some(ind) => (ScoreSource::Indicator, included.iter().map(|&i| ind[i]).collect()),
        None => (ScoreSource::Rotation, rot_mag.clone()),
    };
    let radii: Vec<f64> = included.iter().map(|&i| input.radii[i]).collect();
    let d50 = crate::prep::grading::median_diameter(&radii)
        .ok_or_else(|| BandError::Input { field: "radii".into(), reason: "no positive radius".into() })?;

    // Votes: the top q by score, ties broken by index; grains at the lowest score never vote,
    // so a set of mostly non-rotating grains does not vote for an arbitrary index range.
    let (lo, hi) = score.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &s| (a.min(s), b.max(s)));
    if hi <= lo {
        let what = match source {
            ScoreSource::Rotation if hi == 0.0 => "all included grains have zero rotation".to_string(),
            ScoreSource::Rotation => format!("all included grains have the same rotation magnitude {hi} rad"),
            ScoreSource::Indicator => format!("the indicator is {hi} for all included grains"),
        };
        return Err(BandError::NoSignal(what));
    }
    let mut order: Vec<usize> = (0..n_grains).collect();
    order.sort_by(|&a, &b| score[b].total_cmp(&score[a]).then(a.cmp(&b)));
    let wanted = ((params.top_fraction * n_grains as f64).ceil() as usize).clamp(1, n_grains - 1);
    let mut is_vote = vec![false; n_grains];
    for &k in order.iter().take(wanted).filter(|&&k| score[k] > lo) {
        is_vote[k] = true;
    }
    let n_votes = is_vote.iter().filter(|&&v| v).count();
    const MIN_VOTES: usize = 10;
    if n_votes < MIN_VOTES {
        return Err(BandError::NoSignal(format!(
            "only {n_votes} included grains score above the minimum {lo} ({MIN_VOTES} needed to vote)"
        )));
    }
    if n_votes < wanted {
        notes.push(format!("{n_votes} votes instead of {wanted}: the other grains share the lowest score {lo}"));
    }

    // Centred positions; fixed-order sums keep the result bitwise deterministic.
    let sum = included.iter().fold(Vector3::zeros(), |acc, &i| acc + input.positions[i]);
    let centroid = sum / n_grains as f64;
    let pts: Vec<Vector3<f64>> = included.iter().map(|&i| input.positions[i] - centroid).collect();
    let w = params.slab_width_d50 * d50;
    let q = n_votes as f64 / n_grains as f64;
    let weight: Vec<f64> = is_vote.iter().map(|&v| if v { 1.0 - q } else { -q }).collect();
    let rank = centred_ranks(&score, &order);
    let votes = Votes::new(&pts, &weight, &rank, w)?;

    let n = match params.search {
        BandSearch::PlaneStrain => votes.search_plane_strain(),
        BandSearch::Spatial => votes.search_spatial(params.spatial_directions),
    };
    let n = canonical(n);
    let (excess, slab_rel) = votes.eval(&n, &mut votes.buffer());
    let slab_centre = slab_rel + n.dot(&centroid);

    // Localisation on the hard slab |n·x − c| ≤ w/2 around the vote's best offset.
    let inside: Vec<bool> = pts.iter().map(|p| (n.dot(p) - slab_rel).abs() <= w / 2.0).collect();
    let n_in = inside.iter().filter(|&&b| b).count();
    let k_in = inside.iter().zip(&is_vote).filter(|(a, b)| **a && **b).count();
    let localisation = localisation(k_in, n_votes, n_in, n_grains, params.localisation_threshold);
    if !localisation.localised {
        notes.push(format!(
            "no band: localisation L = {:.3} is below the threshold {} (σ = {:.3} for a homogeneous specimen)",
            localisation.ratio, localisation.threshold, localisation.sigma
        ));
    }

    // Profile and width, then again about the middle of the half-maximum crossings.
    let b = params.bin_width_d50 * d50;
    let dist = |c: f64| -> Vec<f64> { included.iter().map(|&i| n.dot(&input.positions[i]) - c).collect() };
    let mut offset = slab_centre;
    let mut profile = make_profile(&dist(offset), &score, &rot_mag, b, d50, params.min_bin_count)?;
    let mut width = measure_width(&profile, w / 2.0, d50);
    if let Ok(first) = &width {
        offset += (first.lower_m + first.upper_m) / 2.0;
        profile = make_profile(&dist(offset), &score, &rot_mag, b, d50, params.min_bin_count)?;
        width = measure_width(&profile, w / 2.0, d50);
    }
    let width = width.map_err(|why| notes.push(format!("no width: {why}"))).ok();
    if let Some(wd) = width.as_ref().filter(|wd| wd.fwhm_m < 2.0 * b) {
        notes.push(format!("width {:.2} d50 is under two profile bins: not resolved", wd.fwhm_d50));
    }
    let d = dist(offset);
    let in_band = |x: f64| match &width {
        Some(wd) => (wd.lower_m..=wd.upper_m).contains(&x),
        None => x.abs() <= w / 2.0,
    };
    let band_grains: Vec<usize> = included.iter().zip(&d).filter(|(_, x)| in_band(**x)).map(|(&i, _)| i).collect();

    let dip = dip_direction(&n);
    let strike = n.cross(&dip);
    let polarisation = polarise(input.rotations, &band_grains, &n, &dip, &strike, params);
    if polarisation.is_none() {
        notes.push(format!("no polarisation: none of the {} band grains has an in-plane rotation", band_grains.len()));
    }
    Ok(BandReport {
        params: params.clone(),
        score: source,
        grains: n_grains,
        votes: n_votes,
        d50_m: d50,
        slab_width_m: w,
        bin_width_m: b,
        centroid_m: centroid,
        normal: n,
        offset_m: offset,
        centre_m: centroid + (offset - n.dot(&centroid)) * n,
        inclination_deg: n.z.clamp(-1.0, 1.0).acos().to_degrees(),
        dip,
        strike,
        excess_votes: excess,
        localisation,
        profile,
        width,
        band_grains,
        polarisation,
        notes,
    })
}

/// Up to `max_bands` bands, strongest first: [`detect_band`], then again on the grains left
/// when those near the bands found so far are taken out, for as long as the next one is
/// localised (L ≥ the threshold). "Near" is within one FWHM of the centre plane (the voting
/// slab's width w where that is wider or there is no width): twice the half-maximum distance,
/// where a Gaussian profile has fallen to 1/16 of its peak. A later band must also cross
/// every earlier one at [`MIN_CROSSING_DEG`] or more: what is left of a band's flanks beyond
/// one FWHM still tips the top-q vote (measured: L 1.6 parallel to a planted band), so a
/// parallel find is not reported. Crossing bands (an X from the platens' dead cones, the
/// conjugate pair of a biaxial test) come out as two reports, each at its own inclination.
/// The first report is [`detect_band`]'s; a later one's grains exclude the earlier bands'
/// (the crossing belongs to the first).
pub fn detect_bands(input: &BandInput, params: &BandParams, max_bands: usize) -> Result<Vec<BandReport>, BandError> {
    let first = detect_band(input, params)?;
    let n = input.positions.len();
    let mut include: Vec<bool> = (0..n).map(|i| input.include.is_none_or(|m| m[i])).collect();
    let mut bands = vec![first];
    while bands.len() < max_bands && bands.last().is_some_and(|b| b.localisation.localised) {
        let last = bands.last().expect("one band");
        for (i, inc) in include.iter_mut().enumerate() {
            *inc &= !last.near(&input.positions[i]);
        }
        let rest = BandInput { include: Some(&include), ..*input };
        let crossing = |next: &BandReport| bands.iter().all(|b| b.normal.dot(&next.normal).abs() <= MIN_CROSSING_DEG.to_radians().cos());
        match detect_band(&rest, params) {
            Ok(next) if next.localisation.localised && crossing(&next) => bands.push(next),
            _ => break,
        }
    }
    if bands.len() > 1 {
        // Each band again without the grains near the others: the other arm of an X tilts the
        // contrast of the profile (measured: 3° on a planted X with arms of 1 and 0.6).
        let again: Vec<Option<BandReport>> = (0..bands.len())
            .map(|j| {
                let own: Vec<bool> = (0..n)
                    .map(|i| {
                        input.include.is_none_or(|m| m[i]) && bands.iter().enumerate().all(|(k, b)| k == j || !b.near(&input.positions[i]))
                    })
                    .collect();
                let alone = BandInput { include: Some(&own), ..*input };
                detect_band(&alone, params)
                    .ok()
                    .filter(|r| r.localisation.localised && r.normal.dot(&bands[j].normal).abs() >= REFINE_DEG.to_radians().cos())
            })
            .collect();
        for (b, a) in bands.iter_mut().zip(again) {
            if let Some(a) = a {
                *b = a;
            }
        }
    }
    Ok(bands)
}

/// Smallest angle between the planes of two bands of [`detect_bands`], degrees: the conjugate
/// bands of a biaxial test cross at 2(90° − θ) ≈ 70–90° for θ = 45°–55°.
pub const MIN_CROSSING_DEG: f64 = 20.0;

fn check_params(p: &BandParams) -> Result<(), BandError> {
    let bad = |field: &'static str, value: String, reason: &str| Err(BandError::Param { field, value, reason: reason.into() });
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(p.top_fraction > 0.0 && p.top_fraction <= 0.5) {
        return bad("top_fraction", p.top_fraction.to_string(), "must lie in (0, 0.5]");
    }
    if !positive(p.slab_width_d50) {
        return bad("slab_width_d50", p.slab_width_d50.to_string(), "must be finite and > 0");
    }
    if !positive(p.bin_width_d50) {
        return bad("bin_width_d50", p.bin_width_d50.to_string(), "must be finite and > 0");
    }
    if p.min_grains < 20 {
        return bad("min_grains", p.min_grains.to_string(), "must be at least 20");
    }
    if !(p.localisation_threshold.is_finite() && p.localisation_threshold > 1.0) {
        return bad("localisation_threshold", p.localisation_threshold.to_string(), "must be finite and > 1");
    }
    if !(1..=3600).contains(&p.psi_bins) {
        return bad("psi_bins", p.psi_bins.to_string(), "must lie in 1..=3600");
    }
    if !(1..=1000).contains(&p.magnitude_bins) {
        return bad("magnitude_bins", p.magnitude_bins.to_string(), "must lie in 1..=1000");
    }
    if !(p.strike_half_angle_deg > 0.0 && p.strike_half_angle_deg < 90.0) {
        return bad("strike_half_angle_deg", p.strike_half_angle_deg.to_string(), "must lie in (0, 90) degrees");
    }
    if !(100..=100_000).contains(&p.spatial_directions) {
        return bad("spatial_directions", p.spatial_directions.to_string(), "must lie in 100..=100000");
    }
    if !positive(p.slice_half_thickness_d50) {
        return bad("slice_half_thickness_d50", p.slice_half_thickness_d50.to_string(), "must be finite and > 0");
    }
    Ok(())
}

fn check_input(input: &BandInput) -> Result<(), BandError> {
    let n = input.positions.len();
    let bad = |field: String, reason: String| Err(BandError::Input { field, reason });
    let lengths = [
        ("rotations", Some(input.rotations.len())),
        ("radii", Some(input.radii.len())),
        ("include", input.include.map(<[bool]>::len)),
        ("indicator", input.indicator.map(<[f64]>::len)),
    ];
    for (field, len) in lengths {
        if let Some(len) = len.filter(|&l| l != n) {
            return bad(field.into(), format!("has {len} entries, positions has {n}"));
        }
    }
    for i in 0..n {
        if !input.positions[i].iter().all(|v| v.is_finite()) {
            return bad(format!("positions[{i}]"), format!("{:?} is not finite", input.positions[i].as_slice()));
        }
        if !input.rotations[i].iter().all(|v| v.is_finite()) {
            return bad(format!("rotations[{i}]"), format!("{:?} is not finite", input.rotations[i].as_slice()));
        }
        let r = input.radii[i];
        if !(r.is_finite() && r > 0.0) {
            return bad(format!("radii[{i}]"), format!("{r} m is not a finite positive radius"));
        }
        let included = input.include.is_none_or(|m| m[i]);
        if let Some(v) = input.indicator.map(|ind| ind[i]).filter(|v| included && !v.is_finite()) {
            return bad(format!("indicator[{i}]"), format!("{v} is not finite"));
        }
    }
    Ok(())
}

/// The slab vote of step 2, on positions relative to the centroid.
struct Votes<'a> {
    pts: &'a [Vector3<f64>],
    weight: &'a [f64],
    /// Score ranks in [0, 1] (ties share their mean rank) minus their mean, for the contrast.
    rank: &'a [f64],
    /// Node spacing h = w/8, m.
    h: f64,
    /// Added to n·p so that every projection lands at node 2 or above, m.
    origin: f64,
    nodes: usize,
}

/// Nodes per slab: w = 8 h.
const SLAB_NODES: usize = 8;

impl<'a> Votes<'a> {
    fn new(pts: &'a [Vector3<f64>], weight: &'a [f64], rank: &'a [f64], w: f64) -> Result<Self, BandError> {
        let h = w / SLAB_NODES as f64;
        let reach = pts.iter().fold(0.0f64, |a, p| a.max(p.norm()));
        let nodes = (2.0 * (reach + 2.0 * h) / h).ceil() + 2.0 + SLAB_NODES as f64;
        if nodes.is_nan() || nodes > 4e6 {
            return Err(BandError::Input {
                field: "positions".into(),
                reason: format!("span {:.3e} m is more than 2·10⁶ slab steps of {h:.3e} m: far-flung grain or tiny d50", 2.0 * reach),
            });
        }
        Ok(Self { pts, weight, rank, h, origin: reach + 2.0 * h, nodes: nodes as usize })
    }

    fn buffer(&self) -> Vec<f64> {
        vec![0.0; 2 * self.nodes]
    }

    /// Cloud-in-cell position of `p` along `n`: the node below it and the fraction towards the
    /// next one.
    fn node(&self, n: &Vector3<f64>, p: &Vector3<f64>) -> (usize, f64) {
        let t = (n.dot(p) + self.origin) / self.h;
        let j = t.floor();
        (j as usize, t - j)
    }

    /// Excess votes in the best slab normal to `n` and that slab's centre (n·p units).
    fn eval(&self, n: &Vector3<f64>, hist: &mut [f64]) -> (f64, f64) {
        let hist = &mut hist[..self.nodes];
        hist.fill(0.0);
        for (p, &wt) in self.pts.iter().zip(self.weight) {
            let (j, f) = self.node(n, p);
            hist[j] += wt * (1.0 - f);
            hist[j + 1] += wt * f;
        }
        let mut sum: f64 = hist[..SLAB_NODES].iter().sum();
        let (mut best, mut at) = (sum, 0);
        for j in 1..=self.nodes - SLAB_NODES {
            sum += hist[j + SLAB_NODES - 1] - hist[j - 1];
            if sum > best {
                (best, at) = (sum, j);
            }
        }
        (best, (at as f64 + (SLAB_NODES - 1) as f64 / 2.0) * self.h - self.origin)
    }

    /// Contrast of the profile along `n`: the between-bin sum of squares Σ_j S_j²/C_j of the
    /// centred ranks (S_j their cloud-in-cell sum, C_j the grains at node j). All grains
    /// count, so unlike the slab vote it has no preference for short chords through the
    /// specimen; it is largest where the profile is sharpest, i.e. with n across the band.
    fn contrast(&self, n: &Vector3<f64>, hist: &mut [f64]) -> f64 {
        let (count, sum) = hist.split_at_mut(self.nodes);
        count.fill(0.0);
        sum.fill(0.0);
        for (p, &u) in self.pts.iter().zip(self.rank) {
            let (j, f) = self.node(n, p);
            (count[j], count[j + 1]) = (count[j] + 1.0 - f, count[j + 1] + f);
            (sum[j], sum[j + 1]) = (sum[j] + u * (1.0 - f), sum[j + 1] + u * f);
        }
        count.iter().zip(sum.iter()).filter(|(c, _)| **c > 1e-9).map(|(c, s)| s * s / c).sum()
    }

    /// Index of the first best of `normals` under `score`, evaluated in parallel and reduced
    /// in order.
    fn best_of(&self, normals: &[Vector3<f64>], score: impl Fn(&Self, &Vector3<f64>, &mut [f64]) -> f64 + Sync) -> (usize, f64) {
        let buffer = || vec![0.0; 2 * self.nodes];
        let scores: Vec<f64> = normals.par_iter().map_init(buffer, |hist, n| score(self, n, hist)).collect();
        scores.iter().enumerate().fold((0, f64::NEG_INFINITY), |(bi, bs), (i, &s)| if s > bs { (i, s) } else { (bi, bs) })
    }

    /// The grains within NEAR_VOTE·w of the vote's best slab normal to `n0`, with their ranks
    /// re-centred on the subset's mean: the contrast is refined on them alone, so that the
    /// rest of the specimen (a crossing band, a dead cone) cannot pull the normal towards its
    /// own profile. The subset is fixed while the normal is refined, so the count of grains
    /// it holds does not depend on the candidate.
    fn near_vote(&self, n0: &Vector3<f64>) -> (Vec<Vector3<f64>>, Vec<f64>, Vec<f64>) {
        let (_, c0) = self.eval(n0, &mut self.buffer());
        let reach = NEAR_VOTE * SLAB_NODES as f64 * self.h;
        let keep: Vec<usize> = (0..self.pts.len()).filter(|&i| (n0.dot(&self.pts[i]) - c0).abs() <= reach).collect();
        let mean = keep.iter().map(|&i| self.rank[i]).sum::<f64>() / keep.len().max(1) as f64;
        (
            keep.iter().map(|&i| self.pts[i]).collect(),
            keep.iter().map(|&i| self.weight[i]).collect(),
            keep.iter().map(|&i| self.rank[i] - mean).collect(),
        )
    }

    /// Plane strain: vote on a 1° grid, then the contrast on 0.25° steps within ±REFINE of the
    /// vote's best, then on 0.025° steps within ±0.25°.
    fn search_plane_strain(&self) -> Vector3<f64> {
        let dir = |deg: f64| Vector3::new(deg.to_radians().cos(), 0.0, deg.to_radians().sin());
        let normals = |degs: &[f64]| degs.iter().map(|&d| dir(d)).collect::<Vec<_>>();
        let coarse: Vec<f64> = (0..180).map(f64::from).collect();
        let (k, _) = self.best_of(&normals(&coarse), |v, n, h| v.eval(n, h).0);
        let (pts, weight, rank) = self.near_vote(&dir(coarse[k]));
        let near = Votes::new(&pts, &weight, &rank, SLAB_NODES as f64 * self.h).expect("a subset of valid positions");
        let steps = (REFINE_DEG / 0.25) as i32;
        let mid: Vec<f64> = (-steps..=steps).map(|j| coarse[k] + 0.25 * f64::from(j)).collect();
        let (k, _) = near.best_of(&normals(&mid), |v, n, h| v.contrast(n, h));
        let fine: Vec<f64> = (-10..=10).map(|j| mid[k] + 0.025 * f64::from(j)).collect();
        let (k, _) = near.best_of(&normals(&fine), |v, n, h| v.contrast(n, h));
        dir(fine[k])
    }

    /// Spatial: vote on a Fibonacci hemisphere grid of `m` normals, then a pattern search of
    /// the contrast (8 tangent neighbours; step from 4° halved down to 0.05°) that stays
    /// within REFINE of the vote's best.
    fn search_spatial(&self, m: usize) -> Vector3<f64> {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        let grid: Vec<Vector3<f64>> = (0..m)
            .map(|k| {
                let z = (k as f64 + 0.5) / m as f64;
                let (r, phi) = ((1.0 - z * z).sqrt(), k as f64 * golden);
                Vector3::new(r * phi.cos(), r * phi.sin(), z)
            })
            .collect();
        let (k, _) = self.best_of(&grid, |v, n, h| v.eval(n, h).0);
        let start = grid[k];
        let mut n = start;
        let mut best = self.contrast(&n, &mut vec![0.0; 2 * self.nodes]);
        let mut step = 4f64.to_radians();
        let reach = REFINE_DEG.to_radians().cos();
        while step >= 0.05f64.to_radians() {
            for _ in 0..40 {
                let t1 = if n.z.abs() < 0.9 { Vector3::z().cross(&n) } else { Vector3::x().cross(&n) }.normalize();
                let t2 = n.cross(&t1);
                let around: Vec<Vector3<f64>> =
                    [(-1.0, -1.0), (-1.0, 0.0), (-1.0, 1.0), (0.0, -1.0), (0.0, 1.0), (1.0, -1.0), (1.0, 0.0), (1.0, 1.0)]
                        .iter()
                        .map(|&(a, b)| (n + step * (a * t1 + b * t2)).normalize())
                        .filter(|c| c.dot(&start).abs() >= reach)
                        .collect();
                if around.is_empty() {
                    break;
                }
                let (j, s) = self.best_of(&around, Self::contrast);
                if s <= best {
                    break;
                }
                (n, best) = (around[j], s);
            }
            step /= 2.0;
        }
        n
    }
}

/// Grains within this many slab widths w of the vote's best slab take part in the contrast
/// refinement: the band (a FWHM of ~5 d50 > w) and background on both sides of it.
const NEAR_VOTE: f64 = 1.5;

/// How far the contrast refinement may move the normal from the vote's best, degrees. The
/// vote is flat while the slab still holds all votes: for votes in a strip thinner than the
/// slab w across a chord L that spans ±w/L rad (≈ 15° for w = 4 d50, L = 15 d50).
const REFINE_DEG: f64 = 20.0;

/// Ranks of `score` scaled to [0, 1], tied scores sharing their mean rank, minus their mean
/// (1/2); `order` sorts the scores descending.
fn centred_ranks(score: &[f64], order: &[usize]) -> Vec<f64> {
    let n = score.len();
    let mut rank = vec![0.0; n];
    let mut start = 0;
    while start < n {
        let mut end = start + 1;
        while end < n && score[order[end]] == score[order[start]] {
            end += 1;
        }
        // Positions start..end from the top share the mean of their ascending ranks.
        let mean = (n - 1) as f64 - (start + end - 1) as f64 / 2.0;
        for &k in &order[start..end] {
            rank[k] = mean / (n - 1) as f64 - 0.5;
        }
        start = end;
    }
    rank
}

/// n or −n, whichever has n_z > 0 (then n_x > 0, then n_y > 0 on ties at zero).
fn canonical(n: Vector3<f64>) -> Vector3<f64> {
    let n = n.normalize();
    let flip = n.z < 0.0 || (n.z == 0.0 && (n.x < 0.0 || (n.x == 0.0 && n.y < 0.0)));
    if flip { -n } else { n }
}

/// Up-dip unit vector in the plane with normal `n`: z projected onto it (x for a horizontal plane).
fn dip_direction(n: &Vector3<f64>) -> Vector3<f64> {
    let up = Vector3::z() - n.z * n;
    if up.norm() > 1e-9 { up.normalize() } else { (Vector3::x() - n.x * n).normalize() }
}

fn localisation(k_in: usize, k: usize, n_in: usize, n: usize, threshold: f64) -> Localisation {
    let vote_fraction = k_in as f64 / k as f64;
    let grain_fraction = n_in as f64 / n as f64;
    let ratio = if n_in > 0 { vote_fraction / grain_fraction } else { 0.0 };
    let sigma = if n_in > 0 && n_in < n { ((1.0 - grain_fraction) / (grain_fraction * k as f64)).sqrt() } else { 0.0 };
    let significance = if sigma > 0.0 { (ratio - 1.0) / sigma } else { 0.0 };
    Localisation { ratio, vote_fraction, grain_fraction, sigma, significance, threshold, localised: ratio >= threshold }
}

/// Bins of width `b` centred on multiples of `b`, covering all distances `d`.
fn make_profile(d: &[f64], score: &[f64], rot: &[f64], b: f64, d50: f64, min_count: usize) -> Result<Vec<ProfileBin>, BandError> {
    let key = |x: f64| (x / b + 0.5).floor();
    let (lo, hi) = d.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, c), &x| (a.min(key(x)), c.max(key(x))));
    let bins = hi - lo + 1.0;
    if bins.is_nan() || bins > 1e6 {
        return Err(BandError::Input {
            field: "positions".into(),
            reason: format!("the profile would need {bins:e} bins of {b:.3e} m: far-flung grain or tiny d50"),
        });
    }
    let mut acc = vec![(0usize, 0.0f64, 0.0f64); bins as usize];
    for ((&x, &s), &r) in d.iter().zip(score).zip(rot) {
        let a = &mut acc[(key(x) - lo) as usize];
        (a.0, a.1, a.2) = (a.0 + 1, a.1 + s, a.2 + r);
    }
    let bins = acc.iter().enumerate().map(|(j, &(count, s, r))| {
        let centre = (lo + j as f64) * b;
        let mean = |v: f64| if count > 0 { v / count as f64 } else { 0.0 };
        ProfileBin {
            distance_m: centre,
            distance_d50: centre / d50,
            count,
            mean_score: mean(s),
            mean_rotation_rad: mean(r),
            used: count >= min_count,
        }
    });
    Ok(bins.collect())
}

/// The median of `v`; NaN when it is empty.
pub fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 { v[m] } else { (v[m - 1] + v[m]) / 2.0 }
}

/// The FWHM measurement documented at [`BandWidth`]; the error says why there is none.
fn measure_width(bins: &[ProfileBin], half_slab: f64, d50: f64) -> Result<BandWidth, String> {
    let used: Vec<usize> = (0..bins.len()).filter(|&j| bins[j].used).collect();
    let near = used.iter().copied().filter(|&j| bins[j].distance_m.abs() <= half_slab);
    let peak_bin = near.fold(None, |best: Option<usize>, j| match best {
        Some(b) if bins[b].mean_score >= bins[j].mean_score => Some(b),
        _ => Some(j),
    });
    let Some(pk) = peak_bin else {
        return Err(format!("no profile bin with enough grains within {half_slab:.3e} m of the band centre"));
    };
    let peak = bins[pk].mean_score;
    let mut background = median(used.iter().map(|&j| bins[j].mean_score).collect());
    let mut result = None;
    for iteration in 1..=50 {
        if peak <= background {
            return Err(format!("the profile peak {peak:.4e} is not above the background {background:.4e}"));
        }
        let half = background + (peak - background) / 2.0;
        let edge = |step: isize| -> Option<f64> {
            let mut last = pk;
            let mut j = pk as isize + step;
            while (0..bins.len() as isize).contains(&j) {
                let bj = &bins[j as usize];
                if bj.used {
                    if bj.mean_score < half {
                        let a = &bins[last];
                        let t = (a.mean_score - half) / (a.mean_score - bj.mean_score);
                        return Some(a.distance_m + (bj.distance_m - a.distance_m) * t);
                    }
                    last = j as usize;
                }
                j += step;
            }
            None
        };
        let (Some(lower), Some(upper)) = (edge(-1), edge(1)) else {
            return Err("the profile stays above half maximum up to the specimen boundary".into());
        };
        let fwhm = upper - lower;
        let outside = |gap: f64| -> Vec<f64> {
            let far = |x: f64| x < lower - gap || x > upper + gap;
            used.iter().filter(|&&j| far(bins[j].distance_m)).map(|&j| bins[j].mean_score).collect()
        };
        let mut bg = outside(fwhm / 2.0);
        if bg.len() < 3 {
            bg = outside(0.0);
        }
        if bg.len() < 3 {
            return Err(format!("fewer than 3 background bins outside the band ({lower:.3e} m to {upper:.3e} m)"));
        }
        let background_bins = bg.len();
        let next = median(bg);
        result = Some(BandWidth {
            lower_m: lower,
            upper_m: upper,
            fwhm_m: fwhm,
            fwhm_d50: fwhm / d50,
            peak,
            background,
            half_level: half,
            background_bins,
            iterations: iteration,
        });
        if next == background {
            break;
        }
        background = next;
    }
    result.ok_or_else(|| "no width".to_string())
}

/// Polarisation of the `band` grains, `None` when none has an in-plane rotation.
fn polarise(
    rotations: &[Vector3<f64>],
    band: &[usize],
    n: &Vector3<f64>,
    dip: &Vector3<f64>,
    strike: &Vector3<f64>,
    p: &BandParams,
) -> Option<Polarisation> {
    let mut grains = Vec::new();
    for &i in band {
        let phi = rotations[i];
        let plane = phi - phi.dot(n) * n;
        let in_plane = plane.norm();
        // Below this the in-plane direction is rounding noise of an axis along n.
        if in_plane <= 1e-12 * phi.norm() {
            continue;
        }
        let psi = plane.dot(strike).atan2(plane.dot(dip)).to_degrees().rem_euclid(360.0);
        let psi_deg = if psi >= 360.0 { 0.0 } else { psi };
        grains.push(PolarGrain { index: i, psi_deg, magnitude_rad: phi.norm(), in_plane_rad: in_plane });
    }
    let mass: f64 = grains.iter().map(|g| g.in_plane_rad).sum();
    let top = grains.iter().fold(0.0f64, |a, g| a.max(g.magnitude_rad));
    if grains.is_empty() || mass <= 0.0 || top <= 0.0 {
        return None;
    }
    let (na, nm) = (p.psi_bins, p.magnitude_bins);
    let sector = 360.0 / na as f64;
    let mut counts = vec![0u32; na * nm];
    let a = p.strike_half_angle_deg;
    let (mut near, mut c, mut s) = (0.0, 0.0, 0.0);
    for g in &grains {
        let ia = ((g.psi_deg / sector) as usize).min(na - 1);
        let im = ((g.magnitude_rad / top * nm as f64) as usize).min(nm - 1);
        counts[ia * nm + im] += 1;
        let off = |centre: f64| {
            let d = (g.psi_deg - centre).abs();
            d.min(360.0 - d)
        };
        if off(90.0) <= a || off(270.0) <= a {
            near += g.in_plane_rad;
        }
        let rad = g.psi_deg.to_radians();
        (c, s) = (c + g.in_plane_rad * rad.cos(), s + g.in_plane_rad * rad.sin());
    }
    let strike_fraction = near / mass;
    let isotropic_fraction = 4.0 * a / 360.0;
    let mean = s.atan2(c).to_degrees().rem_euclid(360.0);
    Some(Polarisation {
        psi_edges_deg: (0..=na).map(|k| k as f64 * sector).collect(),
        magnitude_edges_rad: (0..=nm).map(|k| top * k as f64 / nm as f64).collect(),
        counts,
        undefined_axes: band.len() - grains.len(),
        grains,
        strike_fraction,
        isotropic_fraction,
        ratio: strike_fraction / isotropic_fraction,
        mean_psi_deg: if mean >= 360.0 { 0.0 } else { mean },
        resultant_length: c.hypot(s) / mass,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::dem::rng::Rng;

    pub(crate) const MM: f64 = 1e-3;
    /// Radii uniform in [R_LO, R_HI] (the brief's 0.08–0.4 mm).
    const R_LO: f64 = 0.08 * MM;
    const R_HI: f64 = 0.4 * MM;
    /// Rotation amplitude of the planted band, rad.
    const AMP: f64 = 0.3;

    /// d50 (median diameter by count) of radii uniform in [a, b]: a + b.
    fn d50_uniform() -> f64 {
        R_LO + R_HI
    }

    /// Isotropic unit vector.
    fn isotropic(rng: &mut Rng) -> Vector3<f64> {
        let z = rng.range(-1.0, 1.0);
        let phi = rng.range(0.0, 2.0 * std::f64::consts::PI);
        let r = (1.0 - z * z).sqrt();
        Vector3::new(r * phi.cos(), r * phi.sin(), z)
    }

    pub(crate) struct Specimen {
        pub(crate) positions: Vec<Vector3<f64>>,
        pub(crate) rotations: Vec<Vector3<f64>>,
        pub(crate) radii: Vec<f64>,
        pub(crate) include: Option<Vec<bool>>,
    }

    impl Specimen {
        pub(crate) fn input(&self) -> BandInput<'_> {
            BandInput {
                positions: &self.positions,
                rotations: &self.rotations,
                radii: &self.radii,
                include: self.include.as_deref(),
                indicator: None,
            }
        }
    }

    /// Random grain centres: plane strain in a 7 × 2.9 × 14 mm box, or a cylinder of radius
    /// 3.5 mm and height 14 mm about the z axis (x, y centred on 0).
    pub(crate) fn grains(seed: u64, n: usize, cylinder: bool) -> (Vec<Vector3<f64>>, Vec<f64>, Rng) {
        let mut rng = Rng::new(seed);
        let mut positions = Vec::with_capacity(n);
        while positions.len() < n {
            let p = if cylinder {
                Vector3::new(rng.range(-3.5, 3.5), rng.range(-3.5, 3.5), rng.range(0.0, 14.0)) * MM
            } else {
                Vector3::new(rng.range(0.0, 7.0), rng.range(0.0, 2.9), rng.range(0.0, 14.0)) * MM
            };
            if !cylinder || p.x.hypot(p.y) <= 3.5 * MM {
                positions.push(p);
            }
        }
        let radii = (0..n).map(|_| rng.range(R_LO, R_HI)).collect();
        (positions, radii, rng)
    }

    /// Planted band: |ϕ̄| = AMP·exp(−(d/σ)²) + ε, ε uniform in [0, 0.2 AMP], with d the
    /// distance from the plane through `centre` with normal `n0`; the axis is `axis` in the
    /// band and isotropic outside, mixed in proportion to the two parts of |ϕ̄|. The profile of
    /// |ϕ̄| is then exactly 0.1 AMP + AMP·exp(−(d/σ)²): FWHM 2σ√ln 2.
    pub(crate) fn planted(
        positions: &[Vector3<f64>],
        rng: &mut Rng,
        n0: Vector3<f64>,
        centre: Vector3<f64>,
        sigma: f64,
        axis: Vector3<f64>,
    ) -> Vec<Vector3<f64>> {
        planted_noisy(positions, rng, n0, centre, sigma, axis, 0.2)
    }

    /// [`planted`] with the noise ε uniform in [0, `noise`·AMP].
    fn planted_noisy(
        positions: &[Vector3<f64>],
        rng: &mut Rng,
        n0: Vector3<f64>,
        centre: Vector3<f64>,
        sigma: f64,
        axis: Vector3<f64>,
        noise: f64,
    ) -> Vec<Vector3<f64>> {
        let plant = |p: &Vector3<f64>, rng: &mut Rng| {
            let band = AMP * (-((p - centre).dot(&n0) / sigma).powi(2)).exp();
            let magnitude = band + rng.range(0.0, noise * AMP);
            let share = band / magnitude;
            let mixed = share * axis + (1.0 - share) * isotropic(rng);
            magnitude * if mixed.norm() > 1e-6 { mixed.normalize() } else { axis }
        };
        positions.iter().map(|p| plant(p, rng)).collect()
    }

    /// Homogeneous deformation: magnitudes uniform in [0, AMP], isotropic axes.
    fn random_rotations(n: usize, rng: &mut Rng) -> Vec<Vector3<f64>> {
        (0..n).map(|_| rng.range(0.0, AMP) * isotropic(rng)).collect()
    }

    /// Planted FWHM of 5 d50 (the thesis' unbonded biaxial band): σ = FWHM / (2√ln 2).
    pub(crate) fn sigma_5d50() -> f64 {
        5.0 * d50_uniform() / (2.0 * std::f64::consts::LN_2.sqrt())
    }

    pub(crate) fn plane_strain_params() -> BandParams {
        BandParams { search: BandSearch::PlaneStrain, ..BandParams::default() }
    }

    #[test]
    fn d50_is_the_median_diameter_of_the_uniform_radius_law() {
        let (_, radii, _) = grains(3, 7000, false);
        let d50 = crate::prep::grading::median_diameter(&radii).unwrap();
        // Scatter of a sample median: 1/(2 f(r50) √N) with the uniform density f = 1/(b − a),
        // i.e. (b − a)/(2√7000) = 0.6 % of (b − a), < 0.5 % of a + b; 2 % is four of those.
        assert!((d50 / d50_uniform() - 1.0).abs() < 0.02, "d50 {d50:e} vs {:e}", d50_uniform());
    }

    #[test]
    fn plane_strain_band_at_45_degrees_is_found_with_its_width_and_polarisation() {
        let (mut positions, mut radii, mut rng) = grains(11, 7000, false);
        // Band rising towards +x: normal (−1, 0, 1)/√2, inclination 45°, through the centre.
        let n0 = Vector3::new(-1.0, 0.0, 1.0).normalize();
        let centre = Vector3::new(3.5, 1.45, 7.0) * MM;
        let mut rotations = planted(&positions, &mut rng, n0, centre, sigma_5d50(), Vector3::y());
        // A membrane column left of the box rotating 3× more than the band: must be ignored.
        let mut include = vec![true; positions.len()];
        for _ in 0..400 {
            positions.push(Vector3::new(rng.range(-0.3, 0.0), rng.range(0.0, 2.9), rng.range(0.0, 14.0)) * MM);
            rotations.push(3.0 * AMP * isotropic(&mut rng));
            radii.push(0.15 * MM);
            include.push(false);
        }
        let s = Specimen { positions, rotations, radii, include: Some(include) };
        let started = std::time::Instant::now();
        let r = detect_band(&s.input(), &plane_strain_params()).unwrap();
        eprintln!("plane strain, 7000 grains: {:?}", started.elapsed());
        let d50 = r.d50_m;
        eprintln!(
            "θ {:.2}°, FWHM {:.3} d50, L {:.3} (σ {:.3}), polarisation {:.3}, mean ψ {:.1}°, notes {:?}",
            r.inclination_deg,
            r.width.as_ref().map_or(f64::NAN, |w| w.fwhm_d50),
            r.localisation.ratio,
            r.localisation.sigma,
            r.polarisation.as_ref().map_or(f64::NAN, |p| p.ratio),
            r.polarisation.as_ref().map_or(f64::NAN, |p| p.mean_psi_deg),
            r.notes
        );
        assert_eq!(r.grains, 7000);
        // Orientation: a flank grain (|g′| ≈ 0.86 AMP/σ) places itself across the band to
        // σ_ε/|g′| ≈ 0.07σ ≈ 0.13 mm (σ_ε = 0.2 AMP/√12); ~1000 such grains along the chord
        // L ≈ 9.9 mm fix the slope to 0.13·√12/(L√1000) rad ≈ 0.1°. 1° leaves room for the
        // discretisation (nodes of 0.5 d50, the 0.025° grid) and the specimen's corners.
        assert!((r.inclination_deg - 45.0).abs() <= 1.0, "θ = {}", r.inclination_deg);
        assert!(r.normal.dot(&n0).abs() >= 1f64.to_radians().cos());
        assert_eq!(r.normal.y, 0.0, "plane strain: the band contains y");
        // Centre plane within one profile bin (0.5 d50) of the planted one.
        assert!(r.signed_distance(&centre).abs() <= 0.5 * d50, "offset error {:e} m", r.signed_distance(&centre));
        // Width: planted FWHM 5 d50 above a flat background. Bin averaging (adds b²/12 to
        // σ²: +0.2 %), linear interpolation at the crossings (g″b²/8 / g′ ≈ 0.005 d50), the
        // noise of ~150-grain bin means (0.005 AMP / g′ ≈ 0.02 d50 per edge) and the peak's
        // upward bias (the largest of ~8 bin means, ≈ +2 noise σ: < 0.01 d50) each move the
        // FWHM by < 0.05 d50; ±0.3 d50 (6 %) bounds their sum twice over.
        let w = r.width.as_ref().expect("width");
        assert!((w.fwhm_d50 - 5.0).abs() <= 0.3, "FWHM {} d50", w.fwhm_d50);
        // Background: the noise mean 0.1 AMP, within 10 % (background bins hold the Gaussian's
        // tail at ≥ 1.5 FWHM from the centre: exp(−(1.5·2√ln 2)²) < 0.2 %).
        assert!((w.background / (0.1 * AMP) - 1.0).abs() < 0.1, "background {}", w.background);
        assert!(r.localisation.localised && r.localisation.ratio >= 2.0 * r.params.localisation_threshold);
        assert!(r.band_grains.iter().all(|&i| i < 7000), "a membrane grain counted in the band");
        // Polarisation: band grains have axes within ~34° of y (the strike); isotropic axes
        // give ratio 1, all along the strike 3. At least 2.5 means ≥ 83 % of the in-plane
        // rotation lies within ±30° of the strike.
        let p = r.polarisation.as_ref().expect("polarisation");
        assert!(p.ratio >= 2.5, "polarisation ratio {}", p.ratio);
        assert!(r.strike.y.abs() > 0.999999, "strike along y: {:?}", r.strike);
        let peak = (0..p.psi_edges_deg.len() - 1)
            .max_by_key(|&a| (p.counts[a * p.magnitude_edges_rad.len() - a..].iter().take(p.magnitude_edges_rad.len() - 1).sum::<u32>(), a))
            .unwrap();
        let centre_psi = (p.psi_edges_deg[peak] + p.psi_edges_deg[peak + 1]) / 2.0;
        let off = |c: f64| (centre_psi - c).abs();
        assert!(off(90.0) <= 15.0 || off(270.0) <= 15.0, "ψ peak at {centre_psi}°");
        // All planted axes are +y, so one sense dominates (resultant near 1).
        assert!(p.resultant_length > 0.8, "{}", p.resultant_length);
    }

    /// Cylinder (radius 3.5 mm, height 14 mm, the thesis' 4 355 grains) with a band inclined
    /// 50° whose normal points at azimuth 30°, and rotation axes along its strike.
    fn cylinder_band(seed: u64) -> (Specimen, Vector3<f64>, Vector3<f64>) {
        let (positions, radii, mut rng) = grains(seed, 4355, true);
        let (t, a) = (50f64.to_radians(), 30f64.to_radians());
        let n0 = Vector3::new(t.sin() * a.cos(), t.sin() * a.sin(), t.cos());
        let centre = Vector3::new(0.0, 0.0, 7.0) * MM;
        let strike = Vector3::z().cross(&n0).normalize();
        let rotations = planted(&positions, &mut rng, n0, centre, sigma_5d50(), strike);
        (Specimen { positions, rotations, radii, include: None }, n0, centre)
    }

    #[test]
    fn cylinder_band_is_found_in_3d() {
        let (s, n0, centre) = cylinder_band(5);
        let r = detect_band(&s.input(), &BandParams::default()).unwrap();
        let tilt = r.normal.dot(&n0).abs().min(1.0).acos().to_degrees();
        eprintln!(
            "cylinder: tilt {tilt:.2}°, θ {:.2}°, FWHM {:?}, L {:.2}",
            r.inclination_deg,
            r.width.as_ref().map(|w| w.fwhm_d50),
            r.localisation.ratio
        );
        // Two angles, each fixed as in plane strain (≈ 0.1° from ~600 flank grains of this
        // smaller specimen, 0.13°), plus the pattern search's 0.05° step: 1.5° leaves room
        // for the discretisation as there.
        assert!(tilt <= 1.5, "normal off by {tilt}°");
        assert!((r.inclination_deg - 50.0).abs() <= 1.5, "θ = {}", r.inclination_deg);
        assert!(r.signed_distance(&centre).abs() <= 0.5 * r.d50_m);
        let w = r.width.as_ref().expect("width");
        // As in plane strain (bins of ~100 grains: noise per edge ≈ 0.03 d50): ±0.3 d50.
        assert!((w.fwhm_d50 - 5.0).abs() <= 0.3, "FWHM {} d50", w.fwhm_d50);
        assert!(r.localisation.localised);
        let p = r.polarisation.as_ref().unwrap();
        // Axes along the strike as in plane strain: ≥ 83 % of the in-plane rotation within ±30°.
        assert!(p.ratio >= 2.5, "polarisation ratio {}", p.ratio);
        // The strike is horizontal and in the band plane.
        assert!(r.strike.z.abs() < 1e-12 && r.strike.dot(&r.normal).abs() < 1e-12);
        assert!(r.dip.z > 0.0 && r.dip.dot(&r.normal).abs() < 1e-12);
    }

    /// An X of two planted bands through `centre` at ±`angle_deg` to the horizontal (normals
    /// (∓sin θ, 0, cos θ)): |ϕ̄| = AMP·max(g₁, a₂ g₂) + ε with g the Gaussian of [`planted`]
    /// and the second arm's amplitude a₂ ≤ 1; axes along y.
    fn planted_x(positions: &[Vector3<f64>], rng: &mut Rng, angle_deg: f64, centre: Vector3<f64>, second: f64) -> Vec<Vector3<f64>> {
        let t = angle_deg.to_radians();
        let (n1, n2) = (Vector3::new(-t.sin(), 0.0, t.cos()), Vector3::new(t.sin(), 0.0, t.cos()));
        let sigma = sigma_5d50();
        let g = |p: &Vector3<f64>, n: &Vector3<f64>| (-((p - centre).dot(n) / sigma).powi(2)).exp();
        positions.iter().map(|p| (AMP * g(p, &n1).max(second * g(p, &n2)) + rng.range(0.0, 0.2 * AMP)) * Vector3::y()).collect()
    }

    #[test]
    fn both_arms_of_a_planted_x_are_found_at_their_angles() {
        // The 7 × 14 mm specimen (14.6 × 29 d50) with an X of two 5 d50 bands through its
        // centre at the biaxial test's Roscoe–Coulomb range and beyond (45°–60°), arms equal
        // or the second at 0.6 of the first. Each arm alone is a planted band of the 45° test
        // (found within 1°); here the other arm's grains are removed near the crossing, which
        // shortens the flank (~1 000 → ~600 grains: 0.13° instead of 0.1°), so the same 1°
        // holds each arm. The vote must pick an arm, not a shallow slab through the crossing.
        let centre = Vector3::new(3.5, 1.45, 7.0) * MM;
        for angle in [45.0, 50.0, 55.0, 60.0] {
            for second in [0.6, 1.0] {
                let (positions, radii, mut rng) = grains(21, 7000, false);
                let rotations = planted_x(&positions, &mut rng, angle, centre, second);
                let s = Specimen { positions, rotations, radii, include: None };
                let bands = detect_bands(&s.input(), &plane_strain_params(), 3).unwrap();
                let summary: Vec<(f64, f64, f64)> = bands.iter().map(|b| (b.inclination_deg, b.normal.x, b.localisation.ratio)).collect();
                eprintln!("X at ±{angle}°, second arm {second}: (θ, n_x, L) {summary:?}");
                assert_eq!(bands.len(), 2, "X at ±{angle}° (second {second}): {summary:?}");
                for b in &bands {
                    assert!((b.inclination_deg - angle).abs() <= 1.0, "X at ±{angle}° (second {second}): {summary:?}");
                    assert!(b.signed_distance(&centre).abs() <= 0.5 * b.d50_m, "arm off the centre: {summary:?}");
                }
                assert!(bands[0].normal.x * bands[1].normal.x < 0.0, "the same arm twice: {summary:?}");
                if second < 1.0 {
                    // The stronger arm first: its normal is n₁ = (−sin θ, 0, cos θ).
                    assert!(bands[0].normal.x < 0.0, "the weaker arm first: {summary:?}");
                }
            }
        }
    }

    #[test]
    fn one_planted_band_is_one_band() {
        // After the band and its flanks (one FWHM each side) are out, the rest is noise, which
        // scores L ≤ 1.3 (random_rotations_claim_no_band): no second band.
        let (positions, radii, mut rng) = grains(23, 7000, false);
        let n0 = Vector3::new(-1.0, 0.0, 1.0).normalize();
        let rotations = planted(&positions, &mut rng, n0, Vector3::new(3.5, 1.45, 7.0) * MM, sigma_5d50(), Vector3::y());
        let s = Specimen { positions, rotations, radii, include: None };
        let bands = detect_bands(&s.input(), &plane_strain_params(), 3).unwrap();
        assert_eq!(bands.len(), 1, "{:?}", bands.iter().map(|b| (b.inclination_deg, b.localisation.ratio)).collect::<Vec<_>>());
        assert_eq!(bands[0], detect_band(&s.input(), &plane_strain_params()).unwrap());
    }

    #[test]
    fn random_rotations_claim_no_band() {
        for (seed, cylinder) in [(21, false), (22, false), (23, false), (31, true), (32, true), (33, true)] {
            let n = if cylinder { 4355 } else { 7000 };
            let (positions, radii, mut rng) = grains(seed, n, cylinder);
            let rotations = random_rotations(n, &mut rng);
            let s = Specimen { positions, rotations, radii, include: None };
            let search = if cylinder { BandSearch::Spatial } else { BandSearch::PlaneStrain };
            let r = detect_band(&s.input(), &BandParams { search, ..BandParams::default() }).unwrap();
            let l = &r.localisation;
            eprintln!(
                "random seed {seed}: L {:.3} σ {:.3} z {:.2} ratio {:?}",
                l.ratio,
                l.sigma,
                l.significance,
                r.polarisation.as_ref().map(|p| p.ratio)
            );
            // The maximum over the offsets (and, through the refinement, the orientations)
            // sits a few σ above 1 (Localisation docs); 5σ bounds it, and it cannot fall much
            // below 1 because the mean excess over all offsets is zero.
            assert!(l.ratio <= 1.0 + 5.0 * l.sigma && l.ratio >= 1.0 - 2.0 * l.sigma, "L = {} σ = {}", l.ratio, l.sigma);
            assert!(!l.localised && l.ratio < r.params.localisation_threshold);
            assert!(r.notes.iter().any(|n| n.starts_with("no band")), "{:?}", r.notes);
            // Isotropic axes: ratio 1 within 5σ of its scatter for the (few, in a spurious
            // "band") grains found; see `isotropic_axes_give_polarisation_ratio_one`.
            let p = r.polarisation.as_ref().unwrap();
            let sigma = ratio_sigma(p);
            assert!((p.ratio - 1.0).abs() <= 5.0 * sigma, "isotropic polarisation ratio {} (σ {sigma})", p.ratio);
        }
    }

    #[test]
    fn indicator_detects_the_band_when_rotations_are_random() {
        let (positions, radii, mut rng) = grains(41, 7000, false);
        let n0 = Vector3::new(1.0, 0.0, 1.0).normalize();
        let centre = Vector3::new(3.5, 1.45, 7.0) * MM;
        // Dissipated energy (J) planted like the rotations, rotations homogeneous.
        let energy: Vec<f64> =
            planted(&positions, &mut rng, n0, centre, sigma_5d50(), Vector3::y()).iter().map(|v| 1e-6 * v.norm()).collect();
        let rotations = random_rotations(7000, &mut rng);
        let s = Specimen { positions, rotations, radii, include: None };
        let input = BandInput { indicator: Some(&energy), ..s.input() };
        let r = detect_band(&input, &plane_strain_params()).unwrap();
        assert_eq!(r.score, ScoreSource::Indicator);
        // Tolerances of the plane-strain test (same geometry and planted profile).
        assert!((r.inclination_deg - 45.0).abs() <= 1.0 && r.normal.x > 0.0, "{:?}", r.normal);
        assert!((r.width.as_ref().unwrap().fwhm_d50 - 5.0).abs() <= 0.3);
        // The rotation profile is flat: its band bins are no higher than the outside ones
        // beyond the scatter of a bin mean (AMP/√12/√150 ≈ 0.007 rad; 0.03 rad is 4σ).
        let rot: Vec<f64> = r.profile.iter().filter(|b| b.used && b.distance_d50.abs() < 1.0).map(|b| b.mean_rotation_rad).collect();
        assert!(rot.iter().all(|m| (m - AMP / 2.0).abs() < 0.03), "{rot:?}");
    }

    #[test]
    fn degenerate_input_is_an_error_that_names_the_field() {
        let (positions, radii, mut rng) = grains(51, 500, false);
        let rotations = random_rotations(500, &mut rng);
        let s = Specimen { positions, rotations, radii, include: None };
        let p = BandParams::default();
        let err = |input: &BandInput, p: &BandParams| detect_band(input, p).unwrap_err().to_string();

        let few = BandInput { include: Some(&[true; 500].map(|_| false)), ..s.input() };
        assert!(matches!(detect_band(&few, &p), Err(BandError::TooFewGrains { got: 0, needed: 50 })));
        let zeros = vec![Vector3::zeros(); 500];
        assert!(err(&BandInput { rotations: &zeros, ..s.input() }, &p).contains("zero rotation"));
        let flat = vec![2.0; 500];
        assert!(err(&BandInput { indicator: Some(&flat), ..s.input() }, &p).contains("indicator is 2"));
        // Only five grains rotate: too few to vote.
        let mut five = zeros.clone();
        five.iter_mut().take(5).for_each(|r| *r = Vector3::x());
        assert!(err(&BandInput { rotations: &five, ..s.input() }, &p).contains("only 5"));
        assert!(err(&BandInput { rotations: &s.rotations[..499], ..s.input() }, &p).contains("rotations: has 499 entries"));
        let mut radii = s.radii.clone();
        radii[3] = -1e-4;
        assert!(err(&BandInput { radii: &radii, ..s.input() }, &p).contains("radii[3]"));
        let mut positions = s.positions.clone();
        positions[7].y = f64::NAN;
        assert!(err(&BandInput { positions: &positions, ..s.input() }, &p).contains("positions[7]"));
        for (bad, field) in [
            (BandParams { top_fraction: 0.7, ..p.clone() }, "top_fraction"),
            (BandParams { bin_width_d50: f64::NAN, ..p.clone() }, "bin_width_d50"),
            (BandParams { localisation_threshold: 1.0, ..p.clone() }, "localisation_threshold"),
            (BandParams { psi_bins: 0, ..p.clone() }, "psi_bins"),
        ] {
            assert!(err(&s.input(), &bad).contains(field), "{field}");
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let (s, _, _) = cylinder_band(7);
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| serde_json::to_string(&detect_band(&s.input(), &BandParams::default()).unwrap()).unwrap())
        };
        assert_eq!(run(1), run(3));
    }

    /// Scatter of the polarisation ratio for isotropic axes: the share p = 1/3 of the
    /// in-plane mass near the strike has variance p(1 − p)/N_eff with N_eff = (Σw)²/Σw², w the
    /// in-plane magnitudes; the ratio divides by p.
    fn ratio_sigma(p: &Polarisation) -> f64 {
        let (sum, sq) = p.grains.iter().fold((0.0, 0.0), |(a, b), g| (a + g.in_plane_rad, b + g.in_plane_rad.powi(2)));
        let (q, n_eff) = (p.isotropic_fraction, sum * sum / sq);
        (q * (1.0 - q) / n_eff).sqrt() / q
    }

    #[test]
    fn isotropic_axes_give_polarisation_ratio_one() {
        let mut rng = Rng::new(71);
        let rotations = random_rotations(7000, &mut rng);
        let all: Vec<usize> = (0..7000).collect();
        let n = Vector3::new(-1.0, 0.0, 1.0).normalize();
        let dip = dip_direction(&n);
        let p = polarise(&rotations, &all, &n, &dip, &n.cross(&dip), &BandParams::default()).unwrap();
        let sigma = ratio_sigma(&p);
        assert!(sigma < 0.05, "σ {sigma}");
        assert!((p.ratio - 1.0).abs() <= 5.0 * sigma, "ratio {} σ {sigma}", p.ratio);
        // No preferred sense: the weighted resultant of N_eff random phasors has length
        // ~1/√N_eff; 4/√N_eff is exceeded with probability e^−16 (Rayleigh).
        let n_eff = (p.isotropic_fraction * (1.0 - p.isotropic_fraction)) / (sigma * p.isotropic_fraction).powi(2);
        assert!(p.resultant_length <= 4.0 / n_eff.sqrt(), "R {}", p.resultant_length);
        assert_eq!(p.grains.len() + p.undefined_axes, 7000);
        assert_eq!(p.counts.iter().sum::<u32>() as usize, p.grains.len());
        // All axes along +strike: ψ = 90°, ratio 360°/(4·30°) = 3, resultant 1.
        let along: Vec<Vector3<f64>> = (0..100).map(|k| (0.1 + 0.01 * f64::from(k)) * n.cross(&dip)).collect();
        let p = polarise(&along, &all[..100], &n, &dip, &n.cross(&dip), &BandParams::default()).unwrap();
        assert!((p.ratio - 3.0).abs() < 1e-12 && (p.resultant_length - 1.0).abs() < 1e-12);
        assert!(p.grains.iter().all(|g| (g.psi_deg - 90.0).abs() < 1e-9));
        // Reversed rotations: 180° away.
        let back: Vec<Vector3<f64>> = along.iter().map(|v| -v).collect();
        let p = polarise(&back, &all[..100], &n, &dip, &n.cross(&dip), &BandParams::default()).unwrap();
        assert!(p.grains.iter().all(|g| (g.psi_deg - 270.0).abs() < 1e-9));
        // Rotations about the normal have no in-plane axis.
        let spin = vec![n; 100];
        assert!(polarise(&spin, &all[..100], &n, &dip, &n.cross(&dip), &BandParams::default()).is_none());
    }
}
