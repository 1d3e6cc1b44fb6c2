//! The interaction laws, one module per role: normal (4.12)–(4.16), tangential
//! (4.17)–(4.18), rolling (4.19)–(4.24), bonds (4.25)–(4.28), and the restitution a damped normal law realises. Each is a pure
//! function of the geometry and its history.

pub mod bond;
pub mod normal;
pub mod restitution;
pub mod rolling;
pub mod tangential;

pub use normal::{NormalResponse, normal_force};
pub use rolling::{RollingResponse, rolling_moment};
pub use tangential::{TangentialResponse, tangential_force};

use nalgebra::Vector3;

/// Rotates a history spring into the tangent plane of the current normal `n`, keeping its
/// length: step 1 of MODEL.md §4 (and of the rolling spring, §5). Without it a spring carried
/// along a rolling contact would acquire a normal component and stop being tangential.
#[inline(always)]
pub fn rotate_into_tangent_plane(spring: &mut Vector3<f64>, n: &Vector3<f64>) {
    let len2 = spring.norm_squared();
    if len2 == 0.0 {
        return;
    }
    let projected = *spring - n * n.dot(spring);
    let plen2 = projected.norm_squared();
    *spring = if plen2 > 0.0 { projected * (len2 / plen2).sqrt() } else { Vector3::zeros() };
}
