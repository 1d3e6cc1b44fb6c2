//! The REV inspector: which grain a click hits (a ray cast against the spheres) and that
//! grain's REV with every tensor and norm of HOMOGENISATION.md, or the reason it has none.

use nalgebra::Vector3;

use crate::analysis::homogenisation::d50;
use crate::analysis::homogenisation::field::{FieldContext, RevRow, RevTensors};
use crate::dem::SimState;

/// The first grain the ray `origin + t·dir` (t > 0, `dir` any length) enters, among those
/// `shown` lets through (the clipping slab hides the rest); `None` if it misses them all.
pub fn pick_grain(st: &SimState, origin: Vector3<f64>, dir: Vector3<f64>, shown: impl Fn(usize) -> bool) -> Option<usize> {
    let d = dir.try_normalize(0.0)?;
    let p = &st.particles;
    let mut best: Option<(f64, usize)> = None;
    for i in 0..p.len() {
        if !shown(i) {
            continue;
        }
        let oc = p.position[i] - origin;
        let t = oc.dot(&d);
        let miss2 = oc.norm_squared() - t * t;
        let r2 = p.radius[i] * p.radius[i];
        if miss2 > r2 {
            continue;
        }
        let half = (r2 - miss2).sqrt();
        // The entry point, or the exit point when the ray starts inside the sphere.
        let hit = if t - half > 0.0 { t - half } else { t + half };
        if hit > 0.0 && best.is_none_or(|(b, _)| hit < b) {
            best = Some((hit, i));
        }
    }
    best.map(|(_, i)| i)
}

/// One inspected REV: the norms ([`RevRow`]) and, when it could be built, its tensors.
#[derive(Debug, Clone)]
pub struct Inspection {
    pub grain: usize,
    /// d_R / d50.
    pub size_d50: f64,
    /// d_R, m.
    pub diameter: f64,
    pub row: RevRow,
    /// Members and boundary grains, for the highlight.
    pub members: Vec<usize>,
    pub boundary: Vec<usize>,
    pub tensors: Option<RevTensors>,
}

/// The REV of diameter `size_d50` · d50 around `grain` in `current`, its kinematics measured
/// from `reference`. A REV that cannot be built (too few grains, a flat hull, a membrane
/// node) comes back with its reason in `row.error` and no tensors: never NaN shown as a value.
pub fn inspect(reference: &SimState, current: &SimState, grain: usize, size_d50: f64) -> Inspection {
    let diameter = size_d50 * d50(current);
    let position = current.particles.position.get(grain).copied().unwrap_or_else(Vector3::zeros);
    let ctx = FieldContext::new(reference, current, diameter);
    match ctx.evaluate(grain, diameter) {
        Ok(a) => Inspection {
            grain,
            size_d50,
            diameter,
            row: RevRow::new(grain, position, &a),
            members: a.rev.members.clone(),
            boundary: a.rev.boundary.clone(),
            tensors: Some(RevTensors::new(&a.stress, &a.kinematics, &a.work)),
        },
        Err(e) => Inspection {
            grain,
            size_d50,
            diameter,
            row: RevRow::failed(grain, position, e.to_string()),
            members: vec![],
            boundary: vec![],
            tensors: None,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::Material;

    fn row_of_grains() -> SimState {
        let mut st = SimState::new(vec![Material::elastic("sand", 2650.0, 7e10, 0.2)], 1e-6, 0.0, 1);
        for k in 0..4 {
            st.particles.push(Vector3::new(3e-3 * k as f64, 0.0, 0.0), 1e-3, 2650.0, 0);
        }
        st
    }

    #[test]
    fn a_ray_picks_the_nearest_grain_it_enters_and_skips_hidden_ones() {
        let st = row_of_grains();
        let origin = Vector3::new(-1.0, 0.0, 0.0);
        assert_eq!(pick_grain(&st, origin, Vector3::x(), |_| true), Some(0));
        assert_eq!(pick_grain(&st, origin, Vector3::x(), |i| i >= 2), Some(2), "the slab hides 0 and 1");
        // Grazing grain 1 at 0.9 r off its centre hits it; 1.1 r misses everything.
        let down = Vector3::new(0.0, 0.0, -1.0);
        assert_eq!(pick_grain(&st, Vector3::new(3e-3 + 0.9e-3, 0.0, 1.0), down, |_| true), Some(1));
        assert_eq!(pick_grain(&st, Vector3::new(3e-3 + 1.1e-3, 0.0, 1.0), down, |_| true), None);
        // Behind the origin does not count.
        assert_eq!(pick_grain(&st, Vector3::new(0.1, 0.0, 0.0), Vector3::x(), |_| true), None);
    }

    #[test]
    fn a_rev_that_cannot_be_built_says_why_and_shows_no_numbers() {
        // Four collinear grains: the hull is flat, whatever the size.
        let st = row_of_grains();
        let ins = inspect(&st, &st, 1, 8.0);
        assert!(ins.tensors.is_none());
        assert!(ins.row.error.contains("coplanar or collinear") || ins.row.error.contains("grains within"), "{}", ins.row.error);
    }
}
