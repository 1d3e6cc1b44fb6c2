//! What the lab colours grains by: per-grain fields of the state, measured from a reference
//! state (the start of loading, or the first state of the run), and their colours on the map
//! the PNG charts and the recordings use ([`colour_map`], [`ColourRange::ROBUST`] by default).
//!
//! Grains are drawn with [`COLOUR_BINS`] shared materials, one per step of the colour bar, so
//! each bin is one instanced draw of the shared sphere mesh (not a material per grain).

use nalgebra::Vector3;

use crate::dem::SimState;
use crate::io::chart::{ColourRange, colour_map};

/// Steps of the colour bar: materials the grains share (a 64-step viridis is smooth to the eye).
pub const COLOUR_BINS: usize = 64;

/// A per-grain field the lab can colour by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GrainField {
    /// |ϕ − ϕ_ref|, the rotation since the reference, rad.
    Rotation,
    /// (ϕ − ϕ_ref)·e_y, the rotation about the plane-strain depth axis y, rad (signed: the
    /// polarisation of a band shows as two colours).
    RotationAboutDepth,
    /// |x − x_ref|, m.
    Displacement,
    /// |v|, m/s.
    Speed,
    /// |ω|, rad/s.
    Spin,
    /// Energy dissipated by friction at the grain's contacts since the reference, J.
    Dissipated,
    /// Broken bonds over bonds the grain had (broken + intact), 1.
    BrokenBonds,
    /// Touching contacts (grains and walls).
    Coordination,
}

impl GrainField {
    pub const ALL: [GrainField; 8] = [
        GrainField::Rotation,
        GrainField::RotationAboutDepth,
        GrainField::Displacement,
        GrainField::Speed,
        GrainField::Spin,
        GrainField::Dissipated,
        GrainField::BrokenBonds,
        GrainField::Coordination,
    ];

    /// The name and unit on the colour bar.
    pub fn label(self) -> (&'static str, &'static str) {
        match self {
            GrainField::Rotation => ("rotation |φ|", "rad"),
            GrainField::RotationAboutDepth => ("rotation φ_y (signed)", "rad"),
            GrainField::Displacement => ("displacement |u|", "m"),
            GrainField::Speed => ("speed |v|", "m/s"),
            GrainField::Spin => ("spin |ω|", "rad/s"),
            GrainField::Dissipated => ("friction dissipation", "J"),
            GrainField::BrokenBonds => ("broken bonds", "1"),
            GrainField::Coordination => ("coordination", "contacts"),
        }
    }
}

/// The values of `field` for every particle of `st`, measured from `reference` (grains the
/// reference lacks read as at rest there).
pub fn field_values(field: GrainField, st: &SimState, reference: &SimState) -> Vec<f64> {
    let (p, r) = (&st.particles, &reference.particles);
    let n = p.len();
    let since = |v: &[Vector3<f64>], r: &[Vector3<f64>], i: usize| v[i] - r.get(i).copied().unwrap_or(v[i]);
    match field {
        GrainField::Rotation => (0..n).map(|i| since(&p.rotation, &r.rotation, i).norm()).collect(),
        GrainField::RotationAboutDepth => (0..n).map(|i| since(&p.rotation, &r.rotation, i).y).collect(),
        GrainField::Displacement => (0..n).map(|i| since(&p.position, &r.position, i).norm()).collect(),
        GrainField::Speed => p.velocity.iter().map(|v| v.norm()).collect(),
        GrainField::Spin => p.angular_velocity.iter().map(|w| w.norm()).collect(),
        GrainField::Dissipated => (0..n).map(|i| p.dissipated[i] - r.dissipated.get(i).copied().unwrap_or(0.0)).collect(),
        GrainField::BrokenBonds => {
            let mut intact = vec![0u32; n];
            for b in &st.bonds.bonds {
                intact[b.i as usize] += 1;
                intact[b.j as usize] += 1;
            }
            (0..n)
                .map(|i| {
                    let broken = st.bonds.broken_per_grain.get(i).copied().unwrap_or(0);
                    let all = broken + intact[i];
                    if all == 0 { 0.0 } else { f64::from(broken) / f64::from(all) }
                })
                .collect()
        }
        GrainField::Coordination => st.touching_per_particle(),
    }
}

/// Values binned onto the colour bar: the span shown and each value's bin.
#[derive(Debug, Clone, PartialEq)]
pub struct Binned {
    /// The colour bar's ends (the field's unit); `None` when no value is finite.
    pub span: Option<(f64, f64)>,
    /// Whether values lie beyond the span (the bar says so).
    pub clipped: bool,
    /// Bin of each value in `0..COLOUR_BINS`; a non-finite value takes bin 0.
    pub bins: Vec<u8>,
}

/// Bins `values` over `range` ([`ColourRange::ROBUST`] by default in the lab).
pub fn bin_values(values: &[f64], range: ColourRange) -> Binned {
    let Some(((lo, hi), clipped)) = range.of(values) else {
        return Binned { span: None, clipped: false, bins: vec![0; values.len()] };
    };
    let bins = values
        .iter()
        .map(|&v| {
            let t = if hi > lo { (v - lo) / (hi - lo) } else { 0.5 };
            let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
            ((t * COLOUR_BINS as f64) as usize).min(COLOUR_BINS - 1) as u8
        })
        .collect();
    Binned { span: Some((lo, hi)), clipped, bins }
}

/// The colour of bin `k`: the map at the bin's centre.
pub fn bin_colour(k: usize) -> [u8; 3] {
    colour_map((k as f64 + 0.5) / COLOUR_BINS as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::Material;

    fn two_grains() -> SimState {
        let mut st = SimState::new(vec![Material::elastic("sand", 2650.0, 7e10, 0.2)], 1e-6, 0.0, 1);
        st.particles.push(Vector3::zeros(), 1e-3, 2650.0, 0);
        st.particles.push(Vector3::new(3e-3, 0.0, 0.0), 1e-3, 2650.0, 0);
        st
    }

    #[test]
    fn rotation_fields_are_measured_from_the_reference_and_the_signed_one_keeps_its_sign() {
        let mut st = two_grains();
        st.particles.rotation[0] = Vector3::new(0.0, 5.0, 0.0);
        let reference = st.clone();
        st.particles.rotation[0] = Vector3::new(0.0, 5.0 - 0.3, 0.4);
        st.particles.rotation[1] = Vector3::new(0.0, 0.2, 0.0);
        let mag = field_values(GrainField::Rotation, &st, &reference);
        assert!((mag[0] - 0.5).abs() < 1e-12 && (mag[1] - 0.2).abs() < 1e-12, "{mag:?}");
        let signed = field_values(GrainField::RotationAboutDepth, &st, &reference);
        assert!((signed[0] + 0.3).abs() < 1e-12 && (signed[1] - 0.2).abs() < 1e-12, "{signed:?}");
    }

    #[test]
    fn binning_clips_outliers_to_the_ends_and_spreads_the_rest_over_the_bar() {
        // 100 values evenly in [0, 1] and two rattlers at 40 rad: the robust span stays near
        // [0, 1], so the evenly spread values use the whole bar and the rattlers take the top bin.
        let mut v: Vec<f64> = (0..100).map(|i| i as f64 / 99.0).collect();
        v.extend([40.0, 40.0, f64::NAN]);
        let b = bin_values(&v, ColourRange::ROBUST);
        let (lo, hi) = b.span.expect("finite values");
        assert!(lo < 0.05 && hi < 1.5, "span {lo}..{hi}");
        assert!(b.clipped);
        assert_eq!(b.bins[100], (COLOUR_BINS - 1) as u8);
        assert_eq!(b.bins[102], 0, "NaN takes the first bin");
        let used: std::collections::BTreeSet<u8> = b.bins[..100].iter().copied().collect();
        assert!(used.len() > COLOUR_BINS * 3 / 4, "{} of {COLOUR_BINS} bins used", used.len());
        // Over the full range the rattlers squeeze the rest into the lowest bin or two.
        let full = bin_values(&v, ColourRange::Full);
        assert!(full.bins[..100].iter().all(|&k| k <= 1));
    }

    #[test]
    fn broken_bond_fraction_counts_broken_over_all_bonds_of_a_grain() {
        let mut st = two_grains();
        st.bonds.broken_per_grain = vec![1, 0];
        let reference = st.clone();
        let f = field_values(GrainField::BrokenBonds, &st, &reference);
        assert_eq!(f, vec![1.0, 0.0]);
    }
}
