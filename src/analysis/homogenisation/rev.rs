//! REV construction (HOMOGENISATION.md §1, thesis section 6.1): members, boundary grains,
//! and the geometry of one configuration — centroid, hull volume V_R, the hull's surface shares
//! A_P n, inside fractions and partial volumes V_P(i)R.

use std::borrow::Cow;

use nalgebra::Vector3;
use rapier3d_f64::math::Vector;
use rapier3d_f64::parry::transformation::try_convex_hull;

use crate::dem::{Periodic, SimState};
use thiserror::Error;

/// Why an REV has no well-defined averages.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RevError {
    #[error("REV of grain {centre}: {count} grains within d_R/2 = {radius:e} m; a volume needs at least 4")]
    TooFew { centre: usize, count: usize, radius: f64 },
    #[error("REV of grain {centre}: the {count} centres are coplanar or collinear (hull volume {volume:e} m³)")]
    Degenerate { centre: usize, count: usize, volume: f64 },
    #[error("REV of grain {centre}: none of its {count} grains touches or is bonded to anything outside it (no boundary)")]
    NoBoundary { centre: usize, count: usize },
    #[error("REV of grain {centre}: grain {grain} has no finite position in the reference state or the current one")]
    NoPosition { centre: usize, grain: usize },
    #[error("REV of grain {centre}: it is a membrane node, not a grain")]
    NotAGrain { centre: usize },
    #[error("REV of grain {centre}: the state has only {count} particles")]
    NoSuchGrain { centre: usize, count: usize },
    #[error("REV of grain {centre}: diameter d_R = {diameter:e} m must be positive and finite")]
    BadDiameter { centre: usize, diameter: f64 },
    #[error("REV of grain {centre}: solid fraction ν_R = {solid_fraction:e}; the grains have no volume inside the hull")]
    NoSolid { centre: usize, solid_fraction: f64 },
}

/// `positions` with every particle moved to its periodic image nearest particle `centre`'s: an
/// REV that crosses a face of a periodic box sees its members as one connected cloud. Borrowed
/// unchanged when `box_` has no periodic axis or `centre` is out of range (the caller's
/// position checks then name the fault). O(N): one copy per REV in a periodic state.
pub fn unwrapped_around<'a>(box_: &Periodic, positions: &'a [Vector3<f64>], centre: usize) -> Cow<'a, [Vector3<f64>]> {
    let Some(c) = positions.get(centre).filter(|_| box_.any()) else {
        return Cow::Borrowed(positions);
    };
    let image = box_.image();
    Cow::Owned(positions.iter().map(|x| c + image.min_image(x - c)).collect())
}

/// What every grain touches or is bonded to, and which particles are grains: built once per
/// state, it makes each REV cost its members' interactions instead of the whole lists.
#[derive(Debug, Clone, Default)]
pub struct ContactIndex {
    /// Per particle: touching grain pairs (indices into `SimState::pairs`).
    pub(crate) pairs: Vec<Vec<u32>>,
    /// Per particle: touching wall contacts (indices into `SimState::wall_contacts`).
    pub(crate) walls: Vec<Vec<u32>>,
    /// Per particle: intact bonds (indices into `SimState::bonds.bonds`).
    pub(crate) bonds: Vec<Vec<u32>>,
    /// Whether a particle is a grain: membrane nodes are not (they never join an REV; their
    /// contacts with grains are loads from outside).
    pub(crate) grain: Vec<bool>,
    /// Cell grid of the positions the index was built on, for the member search (not built
    /// for a periodic state: its members are searched among the images, [`unwrapped_around`]).
    grid: Option<Grid>,
}

impl ContactIndex {
    /// Indexes the touching contacts, bonds and grains of `state`.
    pub fn new(state: &SimState) -> Self {
        let n = state.particles.len();
        let mut idx =
            ContactIndex { pairs: vec![vec![]; n], walls: vec![vec![]; n], bonds: vec![vec![]; n], grain: vec![true; n], grid: None };
        for (k, c) in state.pairs.iter().enumerate().filter(|(_, c)| c.state.touching) {
            idx.pairs[c.i as usize].push(k as u32);
            idx.pairs[c.j as usize].push(k as u32);
        }
        for (k, c) in state.wall_contacts.iter().enumerate().filter(|(_, c)| c.state.touching) {
            idx.walls[c.grain as usize].push(k as u32);
        }
        for (k, b) in state.bonds.bonds.iter().enumerate() {
            idx.bonds[b.i as usize].push(k as u32);
            idx.bonds[b.j as usize].push(k as u32);
        }
        for m in &state.membranes {
            for &node in &m.nodes {
                if let Some(g) = idx.grain.get_mut(node as usize) {
                    *g = false;
                }
            }
        }
        idx
    }

    /// [`ContactIndex::new`] plus a cell grid of the positions of `state` with cells of edge
    /// `cell` (m): member searches of radius ≤ `cell` then visit 27 cells instead of all grains.
    pub fn with_grid(state: &SimState, cell: f64) -> Self {
        let mut idx = Self::new(state);
        if cell.is_finite() && cell > 0.0 && !state.periodic.any() {
            idx.grid = Grid::new(&state.particles.position, cell);
        }
        idx
    }

    /// Whether particle `i` is a grain (not a membrane node).
    pub fn is_grain(&self, i: usize) -> bool {
        self.grain.get(i).copied().unwrap_or(false)
    }

    /// Grains within `radius` (m) of `centre` (the point), ascending.
    fn members(&self, positions: &[Vector3<f64>], centre: &Vector3<f64>, radius: f64) -> Vec<usize> {
        let r2 = radius * radius;
        let keep = |i: usize| self.grain[i] && (positions[i] - centre).norm_squared() <= r2;
        let mut out: Vec<usize> = match &self.grid {
            Some(g) if radius <= g.h && g.len == positions.len() => g.around(centre).filter(|&i| keep(i)).collect(),
            _ => (0..positions.len()).filter(|&i| keep(i)).collect(),
        };
        out.sort_unstable();
        out
    }
}

/// A uniform grid over the bounding box of a set of points (cells of edge h, at most ~2 cells
/// per point so a stray grain cannot blow up the memory).
#[derive(Debug, Clone)]
struct Grid {
    origin: Vector3<f64>,
    h: f64,
    dims: [usize; 3],
    start: Vec<u32>,
    items: Vec<u32>,
    len: usize,
}

impl Grid {
    fn new(x: &[Vector3<f64>], h: f64) -> Option<Self> {
        if x.is_empty() || x.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
            return None;
        }
        let lo = x.iter().fold(Vector3::repeat(f64::INFINITY), |a, p| a.inf(p));
        let hi = x.iter().fold(Vector3::repeat(f64::NEG_INFINITY), |a, p| a.sup(p));
        let mut h = h;
        let cells = |h: f64| (0..3).map(|a| ((hi[a] - lo[a]) / h).floor() + 1.0).product::<f64>();
        while cells(h) > (2 * x.len()).max(64) as f64 {
            h *= 1.25;
        }
        let dims = [0, 1, 2].map(|a| ((hi[a] - lo[a]) / h) as usize + 1);
        let cell = |p: &Vector3<f64>| {
            let c = [0, 1, 2].map(|a| (((p[a] - lo[a]) / h) as usize).min(dims[a] - 1));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        let total = dims.iter().product::<usize>();
        let mut start = vec![0u32; total + 1];
        for p in x {
            start[cell(p) + 1] += 1;
        }
        for c in 0..total {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; x.len()];
        for (i, p) in x.iter().enumerate() {
            let c = cell(p);
            items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Some(Grid { origin: lo, h, dims, start, items, len: x.len() })
    }

    /// Every point in the 27 cells around `p`.
    fn around(&self, p: &Vector3<f64>) -> impl Iterator<Item = usize> + '_ {
        let c = [0, 1, 2].map(|a| ((((p[a] - self.origin[a]) / self.h).floor()).max(0.0) as usize).min(self.dims[a] - 1));
        let range = move |a: usize| c[a].saturating_sub(1)..=(c[a] + 1).min(self.dims[a] - 1);
        range(2).flat_map(move |z| {
            range(1).flat_map(move |y| {
                range(0).flat_map(move |x| {
                    let cell = (z * self.dims[1] + y) * self.dims[0] + x;
                    self.items[self.start[cell] as usize..self.start[cell + 1] as usize].iter().map(|&i| i as usize)
                })
            })
        })
    }
}

/// A representative volume around one centre grain: who is in it and who is on its boundary,
/// with the geometry of the configuration it was built in.
#[derive(Debug, Clone, PartialEq)]
pub struct Rev {
    /// The centre grain.
    pub centre: usize,
    /// REV diameter d_R, m.
    pub diameter: f64,
    /// Grains whose centres lie within d_R/2 of the centre grain, ascending.
    pub members: Vec<usize>,
    /// Boundary grains ∂R: members with at least one contact or bond with a particle outside
    /// the REV, or a wall contact, ascending.
    pub boundary: Vec<usize>,
    /// Touching grain pairs with at least one member (indices into `SimState::pairs`), ascending.
    pub contacts: Vec<usize>,
    /// Touching wall contacts of members (indices into `SimState::wall_contacts`), ascending.
    pub wall_contacts: Vec<usize>,
    /// Intact bonds with at least one member (indices into `SimState::bonds.bonds`), ascending.
    pub bonds: Vec<usize>,
    /// Geometry in the configuration the REV was built in.
    pub geometry: RevGeometry,
}

impl Rev {
    /// Whether grain `i` is a member.
    pub fn contains(&self, i: usize) -> bool {
        self.members.binary_search(&i).is_ok()
    }

    /// Slot of grain `g` in `boundary`.
    pub fn boundary_slot(&self, g: usize) -> Option<usize> {
        self.boundary.binary_search(&g).ok()
    }

    /// Slot of grain `g` in `members`.
    pub fn member_slot(&self, g: usize) -> Option<usize> {
        self.members.binary_search(&g).ok()
    }
}

/// Builds the REV of diameter `d_r` (m) around grain `centre` in `state`.
pub fn build_rev(state: &SimState, centre: usize, d_r: f64) -> Result<Rev, RevError> {
    build_rev_indexed(state, &ContactIndex::new(state), centre, d_r)
}

/// [`build_rev`] with a prebuilt [`ContactIndex`] of `state` (for many REVs of one state).
pub fn build_rev_indexed(state: &SimState, index: &ContactIndex, centre: usize, d_r: f64) -> Result<Rev, RevError> {
    let p = &state.particles;
    if centre >= p.len() {
        return Err(RevError::NoSuchGrain { centre, count: p.len() });
    }
    if !index.is_grain(centre) {
        return Err(RevError::NotAGrain { centre });
    }
    if !(d_r.is_finite() && d_r > 0.0) {
        return Err(RevError::BadDiameter { centre, diameter: d_r });
    }
    // In a periodic box the members and the hull are those of the images nearest the centre.
    let positions = unwrapped_around(&state.periodic, &p.position, centre);
    let members = index.members(&positions, &positions[centre], 0.5 * d_r);
    let inside = |i: usize| members.binary_search(&i).is_ok();
    let mut contacts: Vec<usize> = members.iter().flat_map(|&m| index.pairs[m].iter().map(|&k| k as usize)).collect();
    contacts.sort_unstable();
    contacts.dedup();
    let mut wall_contacts: Vec<usize> = members.iter().flat_map(|&m| index.walls[m].iter().map(|&k| k as usize)).collect();
    wall_contacts.sort_unstable();
    let mut bonds: Vec<usize> = members.iter().flat_map(|&m| index.bonds[m].iter().map(|&k| k as usize)).collect();
    bonds.sort_unstable();
    bonds.dedup();
    let mut boundary: Vec<usize> = vec![];
    let mut crossing = |i: usize, j: usize| match (inside(i), inside(j)) {
        (true, false) => boundary.push(i),
        (false, true) => boundary.push(j),
        _ => {}
    };
    for &k in &contacts {
        crossing(state.pairs[k].i as usize, state.pairs[k].j as usize);
    }
    for &k in &bonds {
        crossing(state.bonds.bonds[k].i as usize, state.bonds.bonds[k].j as usize);
    }
    boundary.extend(wall_contacts.iter().map(|&k| state.wall_contacts[k].grain as usize));
    boundary.sort_unstable();
    boundary.dedup();
    let geometry = RevGeometry::new(&positions, &p.radius, centre, d_r, &members)?;
    if boundary.is_empty() {
        return Err(RevError::NoBoundary { centre, count: members.len() });
    }
    Ok(Rev { centre, diameter: d_r, members, boundary, contacts, wall_contacts, bonds, geometry })
}

/// One vertex of the REV's hull with its share of the hull surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// Slot of the grain in `Rev::members`.
    pub member: usize,
    /// The grain.
    pub grain: usize,
    /// Vector area a = A_P n: a third of the outward area vector of every hull triangle at this
    /// vertex, m².
    pub vector_area: Vector3<f64>,
    /// A_P = |a|, m².
    pub area: f64,
    /// n = a/|a|: the hull's area-weighted outward normal at the grain.
    pub normal: Vector3<f64>,
}

/// The geometry of an REV's members in one configuration (positions given), HOMOGENISATION.md §1.
///
/// # Boundary weights A_P and normals n (rule)
/// The boundary integrals (3.64), (3.68), (3.69), (3.71) are taken over the surface of the hull
/// R, with the field interpolated linearly between the grains at its vertices (the centres that
/// span it, Fig 6.1 b). Then ∫_∂R u ⊗ n da = Σ_v u_v ⊗ a_v exactly, with the vector area
/// a_v = Σ_{triangles at v} (area × outward normal)/3 of vertex v: A_P = |a_v| and n = a_v/|a_v|.
/// Because ∫_∂R x ⊗ n da = V_R I and ∫_∂R n da = 0 hold for the triangulated hull itself, the
/// rule makes the patch tests exact (u = H x + c gives ⟨Grad u⟩ = H, ϕ̄ = K x + c gives
/// ⟨κ̄⟩ = K, a uniform T_M gives ⟨T_M⟩ = T_M) for every hull, down to the 4-grain tetrahedron,
/// with positive weights and nothing to invert. The thesis's normal x_M/|x_M| is the radial
/// approximation of n for a round REV; with it no scalar weights can make the 9 conditions hold
/// for fewer than 9 boundary grains, which is the common case at d_R/d50 ≤ 3 (measured on a
/// dense packing at 2.5: 342 of 900 REVs left an O(1) residual, and the 9-grain ones amplified
/// the non-affine part of the field up to 6× with least-squares weights).
/// Grains of ∂R (the contact network's boundary, which carries f_ex) that are not hull
/// vertices carry no surface share; hull vertices always are members. In the reference
/// configuration the same surface is used, carried to the members' reference positions
/// ([`RevGeometry::carried`]).
///
/// # Partial volumes V_P(i)R and particle volumes V_P(i) (rule)
/// The thesis (Fig 6.2) takes the part of a boundary grain inside R as the spherical sectors cut
/// out by the hull at its centre. Here: inside fraction f_i = Ω_i/4π, Ω_i the solid angle of the
/// hull seen from the centre (4π for a centre inside, the cone angle of the hull for a centre on
/// it: 1/8 at a cube corner, 1/4 on an edge, 1/2 on a face), summed exactly over the hull's
/// triangles (van Oosterom–Strackee) that do not contain the centre. Spheres of interior grains
/// that poke through the hull are not trimmed. The pores are shared out in proportion: with the
/// REV's solid fraction ν_R = Σ f_i V_i / V_R (V_i = 4/3 π r_i³), every member owns the cell
/// volume V_P(i) = V_i/ν_R ("particle volume" of (3.63), (3.66)) and the part of it inside R is
/// V_P(i)R = f_i V_P(i) ((3.67), (3.70)). So Σ_i V_P(i)R = V_R: the partial volumes partition the
/// REV, a uniform particle field has the same volume average as boundary average, and
/// T_M^(i) is grain i's stress smeared over its cell.
#[derive(Debug, Clone, PartialEq)]
pub struct RevGeometry {
    /// Centroid x_R of the members' centres, m.
    pub centroid: Vector3<f64>,
    /// Volume V_R of the convex hull of the members' centres, m³.
    pub volume: f64,
    /// Surface area of that hull, m².
    pub area: f64,
    /// x_M = x − x_R of every member, in member order, m.
    pub relative: Vec<Vector3<f64>>,
    /// The hull's triangles as member slots, wound outward.
    pub triangles: Vec<[usize; 3]>,
    /// The hull's vertices with their surface shares, ascending by grain.
    pub surface: Vec<SurfacePoint>,
    /// Inside fractions f_i = Ω_i/4π, in member order.
    pub inside_fraction: Vec<f64>,
    /// Solid fraction ν_R = Σ f_i V_i / V_R.
    pub solid_fraction: f64,
    /// Cell volumes V_P(i) = V_i/ν_R, in member order, m³.
    pub cell_volume: Vec<f64>,
    /// Partial volumes V_P(i)R = f_i V_P(i), in member order, m³ (they sum to V_R).
    pub partial_volume: Vec<f64>,
    /// ||(1/V_R) Σ a ⊗ x_M − I|| (spectral): the relative error an affine field's gradient can
    /// have, ||⟨Grad u⟩ − H|| ≤ ||H|| · patch_residual + |c| · translation_residual / ρ. The rule
    /// is exact, so this is round-off (a check of the triangulation).
    pub patch_residual: f64,
    /// ρ |(1/V_R) Σ a|, ρ = max |x_M| (dimensionless): round-off too.
    pub translation_residual: f64,
}

/// Hull volume below this fraction of d_R³ is a plane or a line, not a volume.
const DEGENERATE_VOLUME: f64 = 1e-9;

impl RevGeometry {
    /// The geometry of `members` (ascending) at `positions` (m) with radii `radii` (m), for an
    /// REV of diameter `d_r` (m) around `centre` (used in error messages).
    pub fn new(positions: &[Vector3<f64>], radii: &[f64], centre: usize, d_r: f64, members: &[usize]) -> Result<Self, RevError> {
        if members.len() < 4 {
            return Err(RevError::TooFew { centre, count: members.len(), radius: 0.5 * d_r });
        }
        let (centroid, relative) = centred(positions, centre, members)?;
        let degenerate = |volume: f64| RevError::Degenerate { centre, count: members.len(), volume };
        let points: Vec<Vector> = relative.iter().map(|v| Vector::new(v.x, v.y, v.z)).collect();
        let (hv, tris) = try_convex_hull(&points).map_err(|_| degenerate(0.0))?;
        // Hull vertices are copies of member positions: find each one's member (exact match).
        let slot_of: Vec<usize> = hv
            .iter()
            .map(|v| {
                let v = Vector3::new(v.x, v.y, v.z);
                relative.iter().position(|x| *x == v).unwrap_or_else(|| {
                    (0..relative.len())
                        .min_by(|&a, &b| (relative[a] - v).norm_squared().total_cmp(&(relative[b] - v).norm_squared()))
                        .unwrap()
                })
            })
            .collect();
        let mut triangles: Vec<[usize; 3]> =
            tris.iter().map(|t| [slot_of[t[0] as usize], slot_of[t[1] as usize], slot_of[t[2] as usize]]).collect();
        let six_v: f64 = triangles.iter().map(|t| relative[t[0]].dot(&relative[t[1]].cross(&relative[t[2]]))).sum();
        let volume = (six_v / 6.0).abs();
        if volume.is_nan() || volume <= DEGENERATE_VOLUME * d_r.powi(3) {
            return Err(degenerate(volume));
        }
        // Wind every triangle outward.
        if six_v < 0.0 {
            for t in &mut triangles {
                t.swap(1, 2);
            }
        }
        // Outward unit normals and plane offsets of the faces (n·x = offset on the face).
        let planes: Vec<(Vector3<f64>, f64)> = triangles
            .iter()
            .map(|t| {
                let s = (relative[t[1]] - relative[t[0]]).cross(&(relative[t[2]] - relative[t[0]]));
                let n = s / s.norm().max(f64::MIN_POSITIVE);
                (n, n.dot(&relative[t[0]]))
            })
            .collect();
        let on_plane = 1e-9 * d_r;
        let mut distance = vec![0.0; planes.len()];
        let inside_fraction: Vec<f64> = relative
            .iter()
            .map(|x| {
                for (d, (n, off)) in distance.iter_mut().zip(&planes) {
                    *d = off - n.dot(x);
                }
                if distance.iter().all(|&d| d > on_plane) {
                    return 1.0;
                }
                let omega: f64 = triangles
                    .iter()
                    .zip(&distance)
                    .filter(|(_, d)| **d > on_plane)
                    .map(|(t, _)| triangle_solid_angle(&(relative[t[0]] - x), &(relative[t[1]] - x), &(relative[t[2]] - x)))
                    .sum();
                (omega / (4.0 * std::f64::consts::PI)).clamp(0.0, 1.0)
            })
            .collect();
        Self::assemble(centre, members, radii, centroid, relative, triangles, inside_fraction)
    }

    /// The same REV surface — the hull's triangles with the same members at their corners — and
    /// the same inside fractions carried to other `positions` (m): the material pre-image of the
    /// REV in a reference configuration, as the linear kinematics needs it. ∫ x ⊗ n da = V I holds
    /// for every closed triangulated surface, so the patch tests stay exact even where the carried
    /// surface is no longer convex; a surface that has turned inside out (V ≤ 0) is reported as
    /// degenerate.
    pub fn carried(&self, positions: &[Vector3<f64>], radii: &[f64], centre: usize, d_r: f64, members: &[usize]) -> Result<Self, RevError> {
        let (centroid, relative) = centred(positions, centre, members)?;
        let six_v: f64 = self.triangles.iter().map(|t| relative[t[0]].dot(&relative[t[1]].cross(&relative[t[2]]))).sum();
        if six_v.is_nan() || six_v / 6.0 <= DEGENERATE_VOLUME * d_r.powi(3) {
            return Err(RevError::Degenerate { centre, count: members.len(), volume: six_v / 6.0 });
        }
        Self::assemble(centre, members, radii, centroid, relative, self.triangles.clone(), self.inside_fraction.clone())
    }

    /// Volume, vector areas, cell and partial volumes and residuals of an outward-wound surface.
    fn assemble(
        centre: usize,
        members: &[usize],
        radii: &[f64],
        centroid: Vector3<f64>,
        relative: Vec<Vector3<f64>>,
        triangles: Vec<[usize; 3]>,
        inside_fraction: Vec<f64>,
    ) -> Result<Self, RevError> {
        let mut vector_area = vec![Vector3::zeros(); relative.len()];
        let mut on_hull = vec![false; relative.len()];
        let mut area = 0.0;
        let mut six_v = 0.0;
        for t in &triangles {
            let (a, b, c) = (relative[t[0]], relative[t[1]], relative[t[2]]);
            let s = (b - a).cross(&(c - a)) * 0.5;
            area += s.norm();
            six_v += a.dot(&b.cross(&c));
            for &v in t {
                vector_area[v] += s / 3.0;
                on_hull[v] = true;
            }
        }
        let volume = six_v / 6.0;
        let surface: Vec<SurfacePoint> = (0..relative.len())
            .filter(|&k| on_hull[k])
            .map(|k| {
                let a = vector_area[k];
                let area = a.norm();
                SurfacePoint { member: k, grain: members[k], vector_area: a, area, normal: a / area.max(f64::MIN_POSITIVE) }
            })
            .collect();
        let sphere = |i: usize| 4.0 / 3.0 * std::f64::consts::PI * radii[i].powi(3);
        let solid: f64 = members.iter().zip(&inside_fraction).map(|(&i, f)| f * sphere(i)).sum();
        let solid_fraction = solid / volume;
        if !(solid_fraction > 0.0 && solid_fraction.is_finite()) {
            return Err(RevError::NoSolid { centre, solid_fraction });
        }
        let cell_volume: Vec<f64> = members.iter().map(|&i| sphere(i) / solid_fraction).collect();
        let partial_volume: Vec<f64> = cell_volume.iter().zip(&inside_fraction).map(|(v, f)| v * f).collect();
        let mut r1 = -nalgebra::Matrix3::identity();
        let mut r2 = Vector3::zeros();
        for sp in &surface {
            r1 += sp.vector_area * relative[sp.member].transpose() / volume;
            r2 += sp.vector_area / volume;
        }
        let rho = relative.iter().map(|x| x.norm()).fold(0.0, f64::max);
        Ok(RevGeometry {
            centroid,
            volume,
            area,
            relative,
            triangles,
            surface,
            inside_fraction,
            solid_fraction,
            cell_volume,
            partial_volume,
            patch_residual: super::tensor::spectral_norm(&r1),
            translation_residual: rho * r2.norm(),
        })
    }
}

/// The centroid of `members` at `positions` and their positions relative to it, m.
fn centred(positions: &[Vector3<f64>], centre: usize, members: &[usize]) -> Result<(Vector3<f64>, Vec<Vector3<f64>>), RevError> {
    if let Some(&i) = members.iter().find(|&&i| !positions.get(i).is_some_and(|x| x.iter().all(|c| c.is_finite()))) {
        return Err(RevError::NoPosition { centre, grain: i });
    }
    let centroid = members.iter().map(|&i| positions[i]).sum::<Vector3<f64>>() / members.len() as f64;
    Ok((centroid, members.iter().map(|&i| positions[i] - centroid).collect()))
}

/// Signed solid angle of the triangle (a, b, c) seen from the origin (van Oosterom & Strackee
/// 1983): tan(Ω/2) = a·(b×c) / (|a||b||c| + (a·b)|c| + (a·c)|b| + (b·c)|a|), sr.
fn triangle_solid_angle(a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>) -> f64 {
    let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
    let num = a.dot(&b.cross(c));
    let den = la * lb * lc + a.dot(b) * lc + a.dot(c) * lb + b.dot(c) * la;
    2.0 * num.atan2(den)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::homogenisation::tests::{loaded_lattice, packed_state};

    #[test]
    fn cube_hull_fractions_and_partition() {
        // 3×3×3 block of a simple-cubic lattice (spacing a = 1 mm): hull = cube of side 2a.
        // Exact solid-angle fractions: corners 1/8, edges 1/4, faces 1/2, centre 1 (1e-12:
        // atan2 round-off). Σ f_i V_i = 8 V_i, so ν_R = V_i/a³, every cell volume is a³ (the
        // lattice's own cell) and the partial volumes sum to V_R.
        let st = loaded_lattice(0.0, |_| 0.0);
        let centre = (2 * 5 + 2) * 5 + 2;
        let rev = build_rev(&st, centre, 2.0 * 1.01 * 3f64.sqrt() * 1e-3).unwrap();
        let g = &rev.geometry;
        assert_eq!(rev.members.len(), 27);
        for (k, x) in g.relative.iter().enumerate() {
            let on_faces = x.iter().filter(|c| c.abs() > 0.5e-3).count();
            let expect = [1.0, 0.5, 0.25, 0.125][on_faces];
            assert!((g.inside_fraction[k] - expect).abs() < 1e-12, "x_M = {x:?}: f = {}", g.inside_fraction[k]);
        }
        for v in &g.cell_volume {
            assert!((v - 1e-9).abs() < 1e-12 * 1e-9, "cell volume {v}");
        }
        assert!((g.partial_volume.iter().sum::<f64>() - g.volume).abs() < 1e-12 * g.volume);
        assert!((g.area - 24e-6).abs() < 1e-18, "area {}", g.area);
        // The divergence identities hold to round-off; the hull's vertices carry the whole area.
        assert!(g.patch_residual < 1e-12 && g.translation_residual < 1e-12, "{} {}", g.patch_residual, g.translation_residual);
        let total: f64 = g.surface.iter().map(|sp| sp.vector_area.norm()).sum();
        assert!(g.surface.iter().all(|sp| sp.area > 0.0) && total <= g.area * (1.0 + 1e-12));
    }

    #[test]
    fn random_packing_partition_and_member_grid() {
        // The grid search finds exactly the members of the linear scan, and the partial
        // volumes partition V_R (1e-12 relative: a sum of ~30 positive terms).
        let st = packed_state(11);
        let d_r = 3.0 * 2e-3;
        let plain = ContactIndex::new(&st);
        let gridded = ContactIndex::with_grid(&st, 0.5 * d_r);
        for centre in (0..st.particles.len()).step_by(37) {
            let (a, b) = (build_rev_indexed(&st, &plain, centre, d_r), build_rev_indexed(&st, &gridded, centre, d_r));
            assert_eq!(a, b);
            if let Ok(rev) = a {
                let g = &rev.geometry;
                assert!((g.partial_volume.iter().sum::<f64>() - g.volume).abs() < 1e-12 * g.volume);
                assert!(g.inside_fraction.iter().all(|f| (0.0..=1.0).contains(f)));
                // Near the box walls the REV is cut off, but ν_R stays a solid fraction.
                assert!(g.solid_fraction > 0.2 && g.solid_fraction < 1.0, "ν_R = {}", g.solid_fraction);
            }
        }
    }
}
