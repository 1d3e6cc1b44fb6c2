//! Periodic boundaries on any subset of the three axes: a grain that leaves the box through
//! one face re-enters through the opposite one, and two grains interact through their nearest
//! images (the minimum-image convention).
//!
//! Positions are wrapped back into the box at each neighbour rebuild, as LAMMPS remaps atoms
//! at each re-neighbouring; between rebuilds a grain may sit up to half the skin outside.
//! Every difference of two positions (a contact's branch, a bond, a probe, the homogenised
//! branch vectors and displacements) goes through [`Periodic::min_image`], which is exact
//! while a separation stays below half the box length. The box must therefore be at least
//! three neighbour cells long on each periodic axis ([`Periodic::check`]): then the cell grid
//! finds every pair once, through one image.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A periodic box: on each axis whose flag is set, the interval `[lo, hi)` repeats.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Periodic {
    /// Which axes (x, y, z) are periodic.
    pub axes: [bool; 3],
    /// Lower corner of the box, m (read on the periodic axes only).
    pub lo: Vector3<f64>,
    /// Upper corner of the box, m (read on the periodic axes only).
    pub hi: Vector3<f64>,
}

impl Periodic {
    /// No periodic axis: the default, and every run before periodic boundaries existed.
    pub fn none() -> Periodic {
        Periodic::default()
    }

    /// A box periodic on all three axes.
    pub fn cube(lo: Vector3<f64>, hi: Vector3<f64>) -> Periodic {
        Periodic { axes: [true; 3], lo, hi }
    }

    /// Whether no axis is periodic.
    pub fn is_none(&self) -> bool {
        !self.any()
    }

    /// Whether some axis is periodic.
    pub fn any(&self) -> bool {
        self.axes.iter().any(|&a| a)
    }

    /// Box length L on axis `a`, m (0 on an axis that is not periodic).
    pub fn length(&self, a: usize) -> f64 {
        if self.axes[a] { self.hi[a] - self.lo[a] } else { 0.0 }
    }

    /// The hot-loop form of the box: lengths and half-lengths, with an infinite half-length on
    /// the open axes, so that [`Image::min_image`] is three compares there and changes nothing.
    pub fn image(&self) -> Image {
        let mut len = Vector3::zeros();
        let mut half = Vector3::repeat(f64::INFINITY);
        for a in 0..3 {
            if self.axes[a] {
                len[a] = self.length(a);
                half[a] = 0.5 * len[a];
            }
        }
        Image { len, half }
    }

    /// The nearest image of the separation `d` = x_j − x_i, m.
    #[inline]
    pub fn min_image(&self, d: Vector3<f64>) -> Vector3<f64> {
        self.image().min_image(d)
    }

    /// `x` moved by whole box lengths into [lo, hi) on the periodic axes, m.
    pub fn wrap(&self, x: Vector3<f64>) -> Vector3<f64> {
        let mut y = x;
        for a in 0..3 {
            if self.axes[a] {
                let l = self.length(a);
                y[a] -= l * ((y[a] - self.lo[a]) / l).floor();
                // Round-off can leave lo + L exactly: that is lo's image.
                if y[a] >= self.hi[a] {
                    y[a] = self.lo[a];
                }
            }
        }
        y
    }

    /// Refuses a box a simulation cannot use: a non-finite or empty interval on a periodic
    /// axis, or one shorter than three neighbour cells of edge `cell` (m; 2 r_max + skin), where
    /// the minimum image and the cell grid would miss or double-count pairs.
    pub fn check(&self, cell: f64) -> Result<(), String> {
        for a in 0..3 {
            if !self.axes[a] {
                continue;
            }
            let axis = ["x", "y", "z"][a];
            let (lo, hi) = (self.lo[a], self.hi[a]);
            if !(lo.is_finite() && hi.is_finite() && hi > lo) {
                return Err(format!("periodic box on {axis}: [{lo:e}, {hi:e}] m must be a finite interval with hi > lo"));
            }
            if hi - lo < 3.0 * cell {
                return Err(format!(
                    "periodic box on {axis}: length {:e} m is shorter than three neighbour cells (3 × (2 r_max + skin) = {:e} m); \
                     a grain would meet two images of one partner",
                    hi - lo,
                    3.0 * cell
                ));
            }
        }
        Ok(())
    }
}

/// Box lengths and half-lengths for the pair loop (see [`Periodic::image`]).
#[derive(Debug, Clone, Copy)]
pub struct Image {
    len: Vector3<f64>,
    half: Vector3<f64>,
}

impl Image {
    /// The nearest image of `d`, valid for |d_a| < 3 L_a / 2 (positions at most half a skin
    /// outside the box), m.
    #[inline(always)]
    pub fn min_image(&self, mut d: Vector3<f64>) -> Vector3<f64> {
        for a in 0..3 {
            if d[a] > self.half[a] {
                d[a] -= self.len[a];
            } else if d[a] < -self.half[a] {
                d[a] += self.len[a];
            }
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_image_picks_the_nearest_copy_and_leaves_open_axes_alone() {
        let p = Periodic { axes: [true, false, true], lo: Vector3::new(0.0, 0.0, -1.0), hi: Vector3::new(1.0, 0.0, 1.0) };
        let d = p.min_image(Vector3::new(0.9, 5.0, -1.5));
        assert!((d - Vector3::new(-0.1, 5.0, 0.5)).norm() < 1e-15, "{d:?}");
        let w = p.wrap(Vector3::new(-0.25, 7.0, 1.5));
        assert!((w - Vector3::new(0.75, 7.0, -0.5)).norm() < 1e-15, "{w:?}");
        assert_eq!(Periodic::none().min_image(Vector3::new(1e9, -1e9, 3.0)), Vector3::new(1e9, -1e9, 3.0));
    }

    #[test]
    fn a_box_shorter_than_three_cells_is_refused_with_its_axis() {
        let p = Periodic::cube(Vector3::zeros(), Vector3::new(1.0, 1.0, 0.5));
        assert!(p.check(0.3).unwrap_err().contains("periodic box on z"));
        assert!(p.check(0.1).is_ok());
        let bad = Periodic::cube(Vector3::zeros(), Vector3::new(1.0, f64::NAN, 1.0));
        assert!(bad.check(0.1).unwrap_err().contains("on y"));
    }
}
