//! Specimen preparation for the experiment scenes (SCENES.md "Specimen preparation", thesis
//! section 5.1): grains inflated inside the specimen's boundary
//! ([`crate::prep::inflation`]), then the boundary of the test:
//!
//! | shape | walls | lateral boundary |
//! |---|---|---|
//! | plane strain w × h × d | `platen_bottom` (z = 0), `platen_top` (z = h), `wall_front`/`wall_back` (y = ∓d/2, the plane-strain walls) | membranes `membrane_left`/`membrane_right` just outside x = ∓w/2, or walls `side_left`/`side_right` without a membrane |
//! | cylinder ⌀D × h | `container_side` (inside the cylinder), and `platen_*` or, with driven layers, `container_bottom`/`container_top` | — (the container is removed by the first Relax stage) |

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::dem::membrane::Membrane;
use crate::dem::{Material, SimState, Wall, WallShape};
use crate::prep::grading::Grading;
use crate::prep::inflation::{Container, InflationSpec, inflate};

/// What the scene asks for, SI.
#[derive(Debug, Clone)]
pub struct SpecimenPlan {
    pub shape: Shape,
    pub count: usize,
    pub grading: Grading,
    pub material: u16,
    pub wall_material: u16,
    /// Material of the plane-strain walls in depth and of membrane-less side walls.
    pub side_wall_material: u16,
    pub target_coordination: f64,
    /// (node material, node radius m, spacing m, stiffness N/m).
    pub membrane: Option<(u16, f64, f64, f64)>,
    pub drive: Drive,
    pub ends: Ends,
}

/// Specimen geometry, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    PlaneStrain { width: f64, height: f64, depth: f64 },
    Cylinder { diameter: f64, height: f64 },
}

impl Shape {
    pub fn section(&self) -> Section {
        match *self {
            Shape::PlaneStrain { depth, .. } => Section::PlaneStrain { depth },
            Shape::Cylinder { .. } => Section::Cylinder,
        }
    }
}

fn plane(name: &str, normal: Vector3<f64>, position: Vector3<f64>, material: u16) -> Wall {
    Wall {
        name: name.into(),
        shape: WallShape::HalfSpace { normal },
        position,
        velocity: Vector3::zeros(),
        material,
        force: Vector3::zeros(),
        displacement: Vector3::zeros(),
    }
}

/// Inflates the grains, adds them to `st` with the walls and membranes of the table above,
/// and returns the preparation report (JSON) and the specimen's shape after inflation.
pub fn prepare(
    st: &mut SimState,
    plan: &SpecimenPlan,
    materials: &[Material],
    seed: u64,
    threads: usize,
) -> Result<(serde_json::Value, Shape), String> {
    let container = match plan.shape {
        Shape::PlaneStrain { width, height, depth } => {
            Container::Box { min: Vector3::new(-0.5 * width, -0.5 * depth, 0.0), max: Vector3::new(0.5 * width, 0.5 * depth, height) }
        }
        Shape::Cylinder { diameter, height } => {
            Container::Cylinder { centre: Vector3::zeros(), radius: 0.5 * diameter, z_min: 0.0, z_max: height }
        }
    };
    let mut spec = InflationSpec::new(container, plan.count, plan.grading.clone());
    spec.target_coordination = plan.target_coordination;
    spec.threads = threads;
    let started = std::time::Instant::now();
    let (x, r, report) = inflate(&spec, &materials[plan.material as usize], seed).map_err(|e| e.to_string())?;
    let inflation_seconds = started.elapsed().as_secs_f64();
    let density = materials[plan.material as usize].density;
    for (x, r) in x.into_iter().zip(r) {
        st.particles.push(x, r, density, plan.material);
    }
    let (wm, sm) = (plan.wall_material, plan.side_wall_material);
    // The inflation may have compacted its container (the target coordination needed more
    // than the grading's full size): the boundary goes where the grains ended up.
    let shape = match (plan.shape, report.container) {
        (Shape::PlaneStrain { .. }, Container::Box { min, max }) => {
            for x in &mut st.particles.position {
                x.z -= min.z;
            }
            Shape::PlaneStrain { width: max.x - min.x, height: max.z - min.z, depth: max.y - min.y }
        }
        (Shape::Cylinder { .. }, Container::Cylinder { radius, z_min, z_max, .. }) => {
            for x in &mut st.particles.position {
                x.z -= z_min;
            }
            Shape::Cylinder { diameter: 2.0 * radius, height: z_max - z_min }
        }
        (s, _) => s,
    };
    match shape {
        Shape::PlaneStrain { width, height, depth } => {
            st.walls.push(plane(WallRole::PlatenBottom.name(), Vector3::z(), Vector3::zeros(), wm));
            st.walls.push(plane(WallRole::PlatenTop.name(), -Vector3::z(), Vector3::new(0.0, 0.0, height), wm));
            st.walls.push(plane(WallRole::WallFront.name(), Vector3::y(), Vector3::new(0.0, -0.5 * depth, 0.0), sm));
            st.walls.push(plane(WallRole::WallBack.name(), -Vector3::y(), Vector3::new(0.0, 0.5 * depth, 0.0), sm));
            match plan.membrane {
                Some((mat, radius, spacing, stiffness)) => {
                    let sheets = add_membranes(st, width, height, depth, radius, spacing, mat, stiffness);
                    st.membranes.extend(sheets);
                }
                None => {
                    st.walls.push(plane(WallRole::SideLeft.name(), Vector3::x(), Vector3::new(-0.5 * width, 0.0, 0.0), sm));
                    st.walls.push(plane(WallRole::SideRight.name(), -Vector3::x(), Vector3::new(0.5 * width, 0.0, 0.0), sm));
                }
            }
        }
        Shape::Cylinder { diameter, height } => {
            st.walls.push(Wall {
                name: WallRole::ContainerSide.name().into(),
                shape: WallShape::CylinderInside { radius: 0.5 * diameter },
                position: Vector3::zeros(),
                velocity: Vector3::zeros(),
                material: wm,
                force: Vector3::zeros(),
                displacement: Vector3::zeros(),
            });
            let (bottom, top) = match plan.drive {
                Drive::Platens => (WallRole::PlatenBottom, WallRole::PlatenTop),
                Drive::Layers { .. } => (WallRole::ContainerBottom, WallRole::ContainerTop),
            };
            st.walls.push(plane(bottom.name(), Vector3::z(), Vector3::zeros(), wm));
            st.walls.push(plane(top.name(), -Vector3::z(), Vector3::new(0.0, 0.0, height), wm));
        }
    }
    let mut value = serde_json::to_value(&report).map_err(|e| e.to_string())?;
    value["inflation_seconds"] = inflation_seconds.into();
    value["grading_d50_m"] = plan.grading.d50().into();
    value["specimen_after_inflation"] = format!("{shape:?} (m)").into();
    Ok((value, shape))
}

/// What a wall of a specimen is for. The state keeps walls by name ([`crate::dem::Wall::name`]);
/// the protocol and the analyses find them through these roles, never through string literals.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WallRole {
    /// The loading platens, normal along z (compression moves them together).
    PlatenBottom,
    PlatenTop,
    /// The plane-strain walls, normal along y (depth).
    WallFront,
    WallBack,
    /// The lateral walls of a plane-strain specimen without membranes, normal along x.
    SideLeft,
    SideRight,
    /// The mould of a cylinder (its side, and its ends where grain layers drive the test):
    /// removed when the specimen relaxes, so the cylinder stands free.
    ContainerSide,
    ContainerBottom,
    ContainerTop,
}

impl WallRole {
    pub const ALL: [WallRole; 9] = [
        WallRole::PlatenBottom,
        WallRole::PlatenTop,
        WallRole::WallFront,
        WallRole::WallBack,
        WallRole::SideLeft,
        WallRole::SideRight,
        WallRole::ContainerSide,
        WallRole::ContainerBottom,
        WallRole::ContainerTop,
    ];

    /// The wall's name in the state and in the outputs (`timeseries.csv` columns).
    pub fn name(self) -> &'static str {
        match self {
            WallRole::PlatenBottom => "platen_bottom",
            WallRole::PlatenTop => "platen_top",
            WallRole::WallFront => "wall_front",
            WallRole::WallBack => "wall_back",
            WallRole::SideLeft => "side_left",
            WallRole::SideRight => "side_right",
            WallRole::ContainerSide => "container_side",
            WallRole::ContainerBottom => "container_bottom",
            WallRole::ContainerTop => "container_top",
        }
    }

    /// The role of the wall named `name`; `None` for a wall the scene names itself.
    pub fn of(name: &str) -> Option<WallRole> {
        WallRole::ALL.into_iter().find(|r| r.name() == name)
    }

    /// A mould wall, removed before the specimen is loaded.
    pub fn is_container(self) -> bool {
        matches!(self, WallRole::ContainerSide | WallRole::ContainerBottom | WallRole::ContainerTop)
    }
}

/// How the specimen is loaded axially.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Drive {
    /// The walls of [`WallRole::PlatenTop`] and [`WallRole::PlatenBottom`].
    Platens,
    /// The grains within `thickness` (m) of the top and bottom get prescribed velocities.
    Layers { thickness: f64 },
}

/// How the specimen's ends follow the axial drive: the membranes' end rows (under platens)
/// or the driven layers (under [`Drive::Layers`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Ends {
    /// They move with the drive in all three directions, held across the axis: a membrane
    /// sealed to end caps of the specimen's width, layers glued to their loading plates.
    #[default]
    Clamped,
    /// Along the axis only, free across it ([`crate::dem::Along`]): a membrane whose end rows
    /// slide on the platens as the specimen's ends spread, layers on lubricated plates. With
    /// `smooth` platens nothing holds the ends across the axis but the membranes' pressure.
    Sliding,
}

/// The geometry class, for the cross-section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Section {
    /// Plane strain: width along x, depth along y (fixed by walls), m.
    PlaneStrain { depth: f64 },
    /// Cylinder about the z axis through (x, y) = (0, 0).
    Cylinder,
}

/// Membrane sheets on the two lateral faces x = ±w/2 of a plane-strain specimen spanning
/// z ∈ [0, h] and y ∈ [−d/2, d/2]: nodes of radius `r_m` (m) at a spacing of at most
/// `spacing` (m), just outside the faces, rows along z and columns along y; the end rows
/// touch the platens. Adds the particles (material `material`) and returns the sheets.
#[allow(clippy::too_many_arguments)]
pub fn add_membranes(st: &mut SimState, w: f64, h: f64, d: f64, r_m: f64, spacing: f64, material: u16, stiffness: f64) -> Vec<Membrane> {
    let rows = ((h - 2.0 * r_m) / spacing).ceil() as usize + 1;
    let cols = ((d - 2.0 * r_m) / spacing).ceil() as usize + 1;
    let density = st.materials[material as usize].density;
    let mut sheets = vec![];
    for (name, sign) in [("membrane_left", -1.0), ("membrane_right", 1.0)] {
        let mut nodes = vec![];
        for r in 0..rows {
            for c in 0..cols {
                let z = r_m + (h - 2.0 * r_m) * r as f64 / (rows - 1) as f64;
                let y = -0.5 * d + r_m + (d - 2.0 * r_m) * c as f64 / (cols.max(2) - 1) as f64;
                let x = sign * (0.5 * w + r_m);
                nodes.push(st.particles.push(Vector3::new(x, y, z), r_m, density, material) as u32);
            }
        }
        let mut sheet = Membrane::new(name, &st.particles, nodes, rows, cols, Vector3::new(sign, 0.0, 0.0), 0.0, stiffness);
        sheet.edge_margin = r_m;
        sheets.push(sheet);
    }
    sheets
}
