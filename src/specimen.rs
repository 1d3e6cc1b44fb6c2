//! Specimen preparation for the experiment scenes (SCENES.md "Specimen preparation", thesis
//! section 5.1): grains inflated inside the specimen's boundary
//! ([`crate::dem::inflation`]), then the boundary of the test:
//!
//! | shape | walls | lateral boundary |
//! |---|---|---|
//! | plane strain w × h × d | `platen_bottom` (z = 0), `platen_top` (z = h), `wall_front`/`wall_back` (y = ∓d/2, the plane-strain walls) | membranes `membrane_left`/`membrane_right` just outside x = ∓w/2, or walls `side_left`/`side_right` without a membrane |
//! | cylinder ⌀D × h | `container_side` (inside the cylinder), and `platen_*` or, with driven layers, `container_bottom`/`container_top` | — (the container is removed by the first Relax stage) |

use nalgebra::Vector3;

use crate::dem::grading::Grading;
use crate::dem::inflation::{Container, InflationSpec, inflate};
use crate::dem::{Material, SimState, Wall, WallShape};
use crate::experiment::{Drive, Section, add_membranes};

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
            st.walls.push(plane("platen_bottom", Vector3::z(), Vector3::zeros(), wm));
            st.walls.push(plane("platen_top", -Vector3::z(), Vector3::new(0.0, 0.0, height), wm));
            st.walls.push(plane("wall_front", Vector3::y(), Vector3::new(0.0, -0.5 * depth, 0.0), sm));
            st.walls.push(plane("wall_back", -Vector3::y(), Vector3::new(0.0, 0.5 * depth, 0.0), sm));
            match plan.membrane {
                Some((mat, radius, spacing, stiffness)) => {
                    let sheets = add_membranes(st, width, height, depth, radius, spacing, mat, stiffness);
                    st.membranes.extend(sheets);
                }
                None => {
                    st.walls.push(plane("side_left", Vector3::x(), Vector3::new(-0.5 * width, 0.0, 0.0), sm));
                    st.walls.push(plane("side_right", -Vector3::x(), Vector3::new(0.5 * width, 0.0, 0.0), sm));
                }
            }
        }
        Shape::Cylinder { diameter, height } => {
            st.walls.push(Wall {
                name: "container_side".into(),
                shape: WallShape::CylinderInside { radius: 0.5 * diameter },
                position: Vector3::zeros(),
                velocity: Vector3::zeros(),
                material: wm,
                force: Vector3::zeros(),
                displacement: Vector3::zeros(),
            });
            let (bottom, top) = match plan.drive {
                Drive::Platens => ("platen_bottom", "platen_top"),
                Drive::Layers { .. } => ("container_bottom", "container_top"),
            };
            st.walls.push(plane(bottom, Vector3::z(), Vector3::zeros(), wm));
            st.walls.push(plane(top, -Vector3::z(), Vector3::new(0.0, 0.0, height), wm));
        }
    }
    let mut value = serde_json::to_value(&report).map_err(|e| e.to_string())?;
    value["inflation_seconds"] = inflation_seconds.into();
    value["grading_d50_m"] = plan.grading.d50().into();
    value["specimen_after_inflation"] = format!("{shape:?} (m)").into();
    Ok((value, shape))
}
