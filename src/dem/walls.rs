//! Walls and platens: rigid bodies of infinite mass whose geometry is a rapier3d collider.
//!
//! A wall is a partner of infinite radius and mass in every contact formula: r_ij = 2 r_i,
//! R* = r_i, m* = m_i (MODEL.md §2). Its motion is a prescribed translation at constant
//! velocity (platens); wall rotation is not modelled.
//!
//! Why rapier's query layer and not its broad phase: a scene has a handful of walls and
//! thousands of grains. A broad phase would need one collider per grain, kept in sync every
//! step, to find the few grain–wall pairs. Instead each grain is tested against each wall with
//! parry's `contact` query, but only at neighbour-list rebuilds, with the Verlet skin as the
//! prediction distance; between rebuilds only the listed candidates are evaluated. This costs
//! O(N·W) every few dozen steps and O(candidates) per step.

use nalgebra::Vector3;
use rapier3d_f64::geometry::{Collider, ColliderBuilder, ColliderHandle, ColliderSet, SharedShape};
use rapier3d_f64::math::{Pose, Vector};
use rapier3d_f64::parry::query;
use rapier3d_f64::parry::shape::Ball;
use serde::{Deserialize, Serialize};

/// Geometry of a wall, in its own frame (centred on `Wall::position`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum WallShape {
    /// A plane through the wall position; grains live on the side `normal` points to, the
    /// solid fills the other half of space. `normal` need not be unit length.
    HalfSpace { normal: Vector3<f64> },
    /// A box with the given half extents (m); grains stay outside it.
    Cuboid { half_extents: Vector3<f64> },
}

/// One wall or platen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// Name used in outputs (`wall_<name>_fx` columns).
    pub name: String,
    pub shape: WallShape,
    /// Reference point (plane point or box centre), m.
    pub position: Vector3<f64>,
    /// Prescribed constant velocity, m/s.
    pub velocity: Vector3<f64>,
    /// Material index.
    pub material: u16,
    /// Force the grains exert on the wall in the last force evaluation (the platen
    /// reaction the loading machine must supply, with opposite sign), N.
    pub force: Vector3<f64>,
    /// Displacement since the start, m (platen travel).
    pub displacement: Vector3<f64>,
}

pub(crate) fn to_glam(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x, v.y, v.z)
}

pub(crate) fn from_glam(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

/// The rapier colliders mirroring the walls: scratch workspace rebuilt from `Wall`s.
#[derive(Default)]
pub struct WallColliders {
    set: ColliderSet,
    handles: Vec<ColliderHandle>,
}

/// A grain–wall contact found by the geometric query.
#[derive(Debug, Clone, Copy)]
pub struct WallHit {
    /// Unit normal from the grain centre towards the wall.
    pub normal: Vector3<f64>,
    /// Overlap δ = −distance, m (negative: a gap).
    pub overlap: f64,
}

impl WallColliders {
    /// Builds one collider per wall.
    pub fn new(walls: &[Wall]) -> Self {
        let mut set = ColliderSet::new();
        let handles = walls
            .iter()
            .map(|w| {
                let shape = match w.shape {
                    WallShape::HalfSpace { normal } => SharedShape::halfspace(to_glam(&normal.normalize())),
                    WallShape::Cuboid { half_extents: h } => SharedShape::cuboid(h.x, h.y, h.z),
                };
                let c: Collider = ColliderBuilder::new(shape).position(Pose::from_translation(to_glam(&w.position))).build();
                set.insert(c)
            })
            .collect();
        Self { set, handles }
    }

    /// Moves the colliders to the walls' current positions.
    pub fn sync(&mut self, walls: &[Wall]) {
        for (w, h) in walls.iter().zip(&self.handles) {
            if let Some(c) = self.set.get_mut(*h) {
                c.set_translation(to_glam(&w.position));
            }
        }
    }

    /// Contact of a ball (`centre`, `radius`) with wall `k`, if their gap is below `prediction` (m).
    #[inline]
    pub fn query(&self, k: usize, centre: &Vector3<f64>, radius: f64, prediction: f64) -> Option<WallHit> {
        let c = &self.set[self.handles[k]];
        let ball = Ball::new(radius);
        let pose = Pose::from_translation(to_glam(centre));
        // PERF: dispatches through `dyn Shape`; a half-space fast path would skip it.
        match query::contact(c.position(), c.shape(), &pose, &ball, prediction) {
            Ok(Some(hit)) => Some(WallHit { normal: from_glam(hit.normal2), overlap: -hit.dist }),
            _ => None,
        }
    }
}
