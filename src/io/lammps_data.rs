//! LAMMPS data files, `atom_style sphere` (the format `read_data` reads and `write_data`
//! writes; https://docs.lammps.org/read_data.html): the box, then an `Atoms` section with
//! `id type diameter density x y z` (optionally three image flags), then an optional
//! `Velocities` section `id vx vy vz wx wy wz`. SI units (`units si`) are assumed: m, kg/m³,
//! m/s, rad/s.
//!
//! This is how a packing the peers (LAMMPS, LIGGGHTS) step is stepped here too
//! (`shearlab import lammps-data`, `shearlab bench --data`): the same grains, the same box.
//! A malformed file is refused with its path, line and the field at fault.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use thiserror::Error;

use crate::dem::material::Material;
use crate::dem::{Periodic, SimState};

/// One atom of an `Atoms` section, with its velocities (zero if the file has none).
#[derive(Debug, Clone, PartialEq)]
pub struct Atom {
    pub id: u64,
    pub kind: u32,
    /// m.
    pub diameter: f64,
    /// kg/m³.
    pub density: f64,
    /// m.
    pub position: Vector3<f64>,
    /// m/s.
    pub velocity: Vector3<f64>,
    /// rad/s.
    pub angular_velocity: Vector3<f64>,
}

/// A parsed data file: the box and the atoms in ascending id.
#[derive(Debug, Clone, PartialEq)]
pub struct LammpsData {
    pub path: PathBuf,
    /// Box corners, m.
    pub lo: Vector3<f64>,
    pub hi: Vector3<f64>,
    pub atoms: Vec<Atom>,
}

/// A data file that cannot be read: where and why.
#[derive(Debug, Error)]
#[error("{}{}: {message}", file.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct LammpsDataError {
    pub file: PathBuf,
    /// 1-based line, if the fault has one.
    pub line: Option<usize>,
    pub message: String,
}

/// Header keywords that change what the sections mean and that this reader does not support.
const UNSUPPORTED_HEADERS: [&str; 2] = ["xy xz yz", "ellipsoids"];

impl LammpsData {
    /// Reads and parses `path`.
    pub fn load(path: &Path) -> Result<LammpsData, LammpsDataError> {
        let text = std::fs::read_to_string(path).map_err(|e| LammpsDataError {
            file: path.into(),
            line: None,
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(path, &text)
    }

    /// Parses the text of a data file; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> Result<LammpsData, LammpsDataError> {
        let err = |line: usize, message: String| LammpsDataError { file: path.into(), line: Some(line), message };
        let lines: Vec<(usize, &str)> = text.lines().enumerate().map(|(k, l)| (k + 1, l.split('#').next().unwrap_or("").trim())).collect();
        let mut count: Option<(usize, usize)> = None;
        let mut lo = [None; 3];
        let mut hi = [None; 3];
        let mut atoms: Vec<Atom> = vec![];
        let mut velocities: Vec<(usize, u64, [f64; 6])> = vec![];
        // The header is line 1 (a comment by convention) up to the first section keyword.
        let mut k = 1;
        while k < lines.len() {
            let (no, l) = lines[k];
            k += 1;
            if l.is_empty() {
                continue;
            }
            let word = l.split_whitespace().next().unwrap_or("");
            if word.chars().next().is_some_and(|c| c.is_ascii_alphabetic()) {
                // A section: its body starts after one blank line and ends at the next blank
                // line after at least one row.
                let section = word;
                let mut rows = vec![];
                while k < lines.len() && lines[k].1.is_empty() {
                    k += 1;
                }
                while k < lines.len() && !lines[k].1.is_empty() {
                    rows.push(lines[k]);
                    k += 1;
                }
                match section {
                    "Atoms" => {
                        for (no, row) in rows {
                            atoms.push(parse_atom(row).map_err(|m| err(no, format!("Atoms: {m}")))?);
                        }
                    }
                    "Velocities" => {
                        for (no, row) in rows {
                            let f: Vec<&str> = row.split_whitespace().collect();
                            if f.len() != 7 {
                                return Err(err(no, format!("Velocities: {} fields, expected 7 (id vx vy vz wx wy wz)", f.len())));
                            }
                            let id =
                                f[0].parse::<u64>().map_err(|_| err(no, format!("Velocities: id '{}' is not a whole number", f[0])))?;
                            let mut v = [0.0; 6];
                            for (a, name) in ["vx", "vy", "vz", "wx", "wy", "wz"].iter().enumerate() {
                                v[a] = number(f[a + 1], name).map_err(|m| err(no, format!("Velocities: {m}")))?;
                            }
                            velocities.push((no, id, v));
                        }
                    }
                    "Masses" | "Bonds" | "Angles" | "Pair" | "PairIJ" => {}
                    other => {
                        return Err(err(no, format!("section '{other}' is not read (atom_style sphere files have Atoms and Velocities)")));
                    }
                }
                continue;
            }
            // A header line: numbers, then the keyword.
            if let Some(h) = UNSUPPORTED_HEADERS.iter().find(|h| l.ends_with(*h)) {
                return Err(err(no, format!("'{h}': a triclinic box or ellipsoids are not supported")));
            }
            let f: Vec<&str> = l.split_whitespace().collect();
            if l.ends_with("atoms") && f.len() == 2 {
                let n = f[0].parse::<usize>().map_err(|_| err(no, format!("atoms: '{}' is not a whole number", f[0])))?;
                count = Some((no, n));
            }
            for (a, axis) in ["x", "y", "z"].iter().enumerate() {
                if l.ends_with(&format!("{axis}lo {axis}hi")) {
                    if f.len() != 4 {
                        return Err(err(no, format!("{axis}lo {axis}hi: expected two numbers before the keywords")));
                    }
                    lo[a] = Some(number(f[0], &format!("{axis}lo")).map_err(|m| err(no, m))?);
                    hi[a] = Some(number(f[1], &format!("{axis}hi")).map_err(|m| err(no, m))?);
                }
            }
        }
        let Some((count_line, n)) = count else {
            return Err(LammpsDataError { file: path.into(), line: None, message: "no 'N atoms' header line".into() });
        };
        if atoms.len() != n {
            return Err(err(count_line, format!("the header says {n} atoms, the Atoms section has {}", atoms.len())));
        }
        // A fault of the whole file, with no one line to name.
        let whole = |message: String| LammpsDataError { file: path.into(), line: None, message };
        let (mut box_lo, mut box_hi) = (Vector3::zeros(), Vector3::zeros());
        for a in 0..3 {
            let axis = ["x", "y", "z"][a];
            let (Some(l), Some(h)) = (lo[a], hi[a]) else {
                return Err(whole(format!("no '{axis}lo {axis}hi' header line (box)")));
            };
            if !(h > l) {
                return Err(whole(format!("box on {axis}: hi {h:e} m must exceed lo {l:e} m")));
            }
            (box_lo[a], box_hi[a]) = (l, h);
        }
        let (lo, hi) = (box_lo, box_hi);
        atoms.sort_by_key(|a| a.id);
        if let Some(w) = atoms.windows(2).find(|w| w[0].id == w[1].id) {
            return Err(whole(format!("Atoms: id {} appears twice", w[0].id)));
        }
        for (no, id, v) in velocities {
            let Ok(k) = atoms.binary_search_by_key(&id, |a| a.id) else {
                return Err(err(no, format!("Velocities: id {id} is not in the Atoms section")));
            };
            atoms[k].velocity = Vector3::new(v[0], v[1], v[2]);
            atoms[k].angular_velocity = Vector3::new(v[3], v[4], v[5]);
        }
        Ok(LammpsData { path: path.into(), lo, hi, atoms })
    }

    /// A state of these grains, all of material 0 of `materials` but with each atom's own
    /// density, periodic on `axes` over the file's box, at step `dt` (s) with skin `skin` (m).
    /// Positions are wrapped into the box on the periodic axes; atom k (ascending id) is grain k.
    pub fn to_state(&self, materials: Vec<Material>, dt: f64, skin: f64, axes: [bool; 3], seed: u64) -> SimState {
        let mut st = SimState::new(materials, dt, skin, seed);
        st.periodic = Periodic { axes, lo: self.lo, hi: self.hi };
        self.push_into(&mut st, 0);
        st
    }

    /// Appends the atoms to `st` as grains of material `material`, each with its diameter,
    /// density and velocities, wrapped into `st`'s periodic box.
    pub fn push_into(&self, st: &mut SimState, material: u16) {
        st.particles.reserve_exact(self.atoms.len());
        for a in &self.atoms {
            let i = st.particles.push(st.periodic.wrap(a.position), 0.5 * a.diameter, a.density, material);
            st.particles.velocity[i] = a.velocity;
            st.particles.angular_velocity[i] = a.angular_velocity;
        }
    }

    /// The mean radius R₀, m (NaN without atoms).
    pub fn mean_radius(&self) -> f64 {
        self.atoms.iter().map(|a| 0.5 * a.diameter).sum::<f64>() / self.atoms.len() as f64
    }

    /// The smallest radius, m (∞ without atoms).
    pub fn smallest_radius(&self) -> f64 {
        self.atoms.iter().map(|a| 0.5 * a.diameter).fold(f64::INFINITY, f64::min)
    }
}

/// What [`write_scene`] wrote a scene around.
#[derive(Debug, Clone)]
pub struct ImportedScene {
    pub atoms: usize,
    /// Box lengths, m.
    pub box_lengths: Vector3<f64>,
    /// Σ V_i / V_box.
    pub solid_fraction: f64,
    /// Smallest and largest radius, m.
    pub radii: (f64, f64),
    /// The scene's time step, s.
    pub dt: f64,
}

impl ImportedScene {
    /// One line for the terminal.
    pub fn describe(&self) -> String {
        let l = self.box_lengths;
        format!(
            "{} grains, radius {:.4e}–{:.4e} m, box {:.5e} × {:.5e} × {:.5e} m (periodic), solid fraction {:.4}, Δt {:.4e} s",
            self.atoms, self.radii.0, self.radii.1, l.x, l.y, l.z, self.solid_fraction, self.dt
        )
    }
}

/// Writes (atomically) a scene at `out` that runs the grains of `data` in its box, periodic on
/// every axis, with the peers' benchmark material (Hertz with restitution 0.5, Mindlin
/// tangential springs with history, μ = 0.5, E = 1e8 Pa, ν = 0.3, the grains' mean density)
/// and Δt = 0.1 × the Rayleigh step of the smallest grain (the decks take 0.9 R₀ for it), skin
/// 0.5 R₀ (R₀ the mean radius), for 2 000 steps. The scene names the data file relative to its own
/// folder where both share one, else by its absolute path. Refuses to overwrite `out`.
pub fn write_scene(data: &LammpsData, out: &Path) -> Result<ImportedScene, LammpsDataError> {
    let fail = |message: String| LammpsDataError { file: out.into(), line: None, message };
    if out.exists() {
        return Err(fail("already exists; remove it or name another --out".into()));
    }
    if data.atoms.is_empty() {
        return Err(LammpsDataError { file: data.path.clone(), line: None, message: "no atoms to import".into() });
    }
    let (r0, r_min) = (data.mean_radius(), data.smallest_radius());
    let density = data.atoms.iter().map(|a| a.density).sum::<f64>() / data.atoms.len() as f64;
    let (e, nu) = (1e8, 0.3);
    let g = e / (2.0 * (1.0 + nu));
    let dt = 0.1 * crate::dem::timestep::rayleigh_step(r_min, density, g, nu);
    let lengths = data.hi - data.lo;
    let solid: f64 = data.atoms.iter().map(|a| std::f64::consts::PI / 6.0 * a.diameter.powi(3)).sum();
    let radii = data.atoms.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), a| (lo.min(0.5 * a.diameter), hi.max(0.5 * a.diameter)));
    let dir = |p: &Path| p.parent().map(|d| d.canonicalize().unwrap_or_else(|_| d.to_path_buf()));
    let same_folder = dir(out).is_some() && dir(out) == dir(&data.path);
    let file = if same_folder {
        PathBuf::from(data.path.file_name().unwrap_or_default())
    } else {
        data.path.canonicalize().map_err(|e| LammpsDataError {
            file: data.path.clone(),
            line: None,
            message: format!("cannot resolve: {e}"),
        })?
    };
    let name = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "imported".into());
    let grain = format!(
        "(name: \"grain\", density: {density:e}, youngs_modulus: {e:e}, poisson_ratio: {nu}, normal_damping: Restitution(0.5), tangential_stiffness: Mindlin, static_friction: 0.5)"
    );
    let text = format!(
        "// Imported by `shearlab import lammps-data` from {source}: {atoms} grains in its box,\n\
         // periodic on x, y and z. The material and step are the peers' benchmark workload\n\
         // (../shared/bench/peers/README.md): Hertz normal law with restitution 0.5, Mindlin tangential\n\
         // springs with history, friction 0.5, E = 1e8 Pa, ν = 0.3, the grains' mean density;\n\
         // Δt = 0.1 × the Rayleigh step of the smallest grain (r = {r_min:.4e} m), skin 0.5 R₀\n\
         // (R₀ = {r0:.4e} m, the mean radius), 2 000 steps. Each grain keeps the file's diameter,\n\
         // density and velocities.\n\
         (\n    version: 1,\n    name: {name:?},\n    description: {description:?},\n    seed: 1,\n    materials: [\n        {grain},\n    ],\n    \
         packings: [\n        LammpsData(file: {file:?}, material: \"grain\"),\n    ],\n    time_step: Absolute({dt:e}),\n    \
         skin: {skin:e},\n    duration: {duration:e},\n    output_interval: {interval:e},\n)\n",
        source = data.path.display(),
        atoms = data.atoms.len(),
        description = format!("{} grains of a LAMMPS data file, periodic box", data.atoms.len()),
        file = file.to_string_lossy(),
        skin = 0.5 * r0,
        duration = 2000.0 * dt,
        interval = 100.0 * dt,
    );
    crate::io::atomic::write_atomic(out, text.as_bytes()).map_err(|e| fail(format!("cannot write: {e}")))?;
    Ok(ImportedScene { atoms: data.atoms.len(), box_lengths: lengths, solid_fraction: solid / lengths.product(), radii, dt })
}

/// A finite number, or a message naming `field`.
fn number(s: &str, field: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("{field} = '{s}' is not a finite number")),
    }
}

/// One `Atoms` row of atom_style sphere: `id type diameter density x y z [ix iy iz]`.
fn parse_atom(row: &str) -> Result<Atom, String> {
    let f: Vec<&str> = row.split_whitespace().collect();
    if f.len() != 7 && f.len() != 10 {
        return Err(format!("{} fields, expected 7 (id type diameter density x y z) or 10 (with image flags)", f.len()));
    }
    let id = f[0].parse::<u64>().map_err(|_| format!("id '{}' is not a whole number", f[0]))?;
    let kind = f[1].parse::<u32>().map_err(|_| format!("atom {id}: type '{}' is not a whole number", f[1]))?;
    let diameter = number(f[2], "diameter").map_err(|m| format!("atom {id}: {m}"))?;
    let density = number(f[3], "density").map_err(|m| format!("atom {id}: {m}"))?;
    if diameter <= 0.0 || density <= 0.0 {
        return Err(format!(
            "atom {id}: diameter {diameter:e} m and density {density:e} kg/m³ must be positive (a point particle, diameter 0, has no contact)"
        ));
    }
    let mut x = Vector3::zeros();
    for a in 0..3 {
        x[a] = number(f[4 + a], ["x", "y", "z"][a]).map_err(|m| format!("atom {id}: {m}"))?;
    }
    // Image flags, if present, only say which periodic copy the atom was in: unwrapping is not needed.
    for flag in f.iter().skip(7) {
        flag.parse::<i64>().map_err(|_| format!("atom {id}: image flag '{flag}' is not a whole number"))?;
    }
    Ok(Atom { id, kind, diameter, density, position: x, velocity: Vector3::zeros(), angular_velocity: Vector3::zeros() })
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "# two spheres\n\n2 atoms\n1 atom types\n\n0 1e-3 xlo xhi\n0 1e-3 ylo yhi\n-1e-3 1e-3 zlo zhi\n\n\
Atoms # sphere\n\n2 1 2e-4 2500 5e-4 5e-4 1.05e-3\n1 1 3e-4 2600 1e-4 2e-4 3e-4 0 0 1\n\nVelocities\n\n1 0.1 0 0 0 0 5\n2 0 -0.2 0 0 0 0\n";

    #[test]
    fn reads_box_atoms_in_id_order_and_velocities() {
        let d = LammpsData::parse(Path::new("t.data"), SMALL).unwrap();
        assert_eq!(d.lo, Vector3::new(0.0, 0.0, -1e-3));
        assert_eq!(d.hi, Vector3::new(1e-3, 1e-3, 1e-3));
        assert_eq!(d.atoms.iter().map(|a| a.id).collect::<Vec<_>>(), vec![1, 2]);
        assert_eq!(d.atoms[0].diameter, 3e-4);
        assert_eq!(d.atoms[0].density, 2600.0);
        assert_eq!(d.atoms[0].velocity, Vector3::new(0.1, 0.0, 0.0));
        assert_eq!(d.atoms[0].angular_velocity, Vector3::new(0.0, 0.0, 5.0));
        assert_eq!(d.atoms[1].velocity, Vector3::new(0.0, -0.2, 0.0));
        let st = d.to_state(vec![Material::elastic("g", 2500.0, 1e8, 0.3)], 1e-7, 1e-5, [true; 3], 1);
        // Atom 2 sits above zhi: wrapped to −0.95 mm.
        assert!((st.particles.position[1].z - (-0.95e-3)).abs() < 1e-15);
        assert_eq!(st.particles.radius[0], 1.5e-4);
        let m0 = 2600.0 * 4.0 / 3.0 * std::f64::consts::PI * 1.5e-4f64.powi(3);
        assert!((st.particles.mass[0] / m0 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn faults_name_the_line_and_field() {
        let cases = [
            (SMALL.replace("2 1 2e-4 2500", "2 1 abc 2500"), ":12: Atoms: atom 2: diameter = 'abc'"),
            (SMALL.replace("2 atoms", "3 atoms"), ":3: the header says 3 atoms"),
            (SMALL.replace("1 0.1 0 0 0 0 5", "7 0.1 0 0 0 0 5"), ":17: Velocities: id 7 is not in the Atoms section"),
            (SMALL.replace("-1e-3 1e-3 zlo zhi", "1e-3 -1e-3 zlo zhi"), "box on z"),
            (SMALL.replace("0 1e-3 ylo yhi", ""), "no 'ylo yhi'"),
            (SMALL.replace("2 1 2e-4 2500", "2 1 0 2500"), "point particle"),
            (SMALL.replace("Velocities", "Ellipsoids"), "section 'Ellipsoids'"),
            (SMALL.replace("1 atom types", "1 atom types\n0 0 0 xy xz yz"), "triclinic"),
        ];
        for (text, expect) in cases {
            let e = LammpsData::parse(Path::new("t.data"), &text).unwrap_err().to_string();
            assert!(e.starts_with("t.data") && e.contains(expect), "{e}\nexpected: {expect}");
        }
    }
}
