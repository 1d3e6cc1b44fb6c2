//! `shearlab import lammps`: LAMMPS dumps into a run folder of saved states, so `homogenise`,
//! `band`, `study`, recordings and the lab's replay work on a LAMMPS run unchanged (issue #17).
//!
//! Two kinds of dump are read (one or many frames per file; `ITEM:` headers as `dump custom`
//! and `dump local` write them):
//! - per-atom (`dump custom`): columns named `id type radius mass x y z vx vy vz` and
//!   optionally `omegax omegay omegaz fx fy fz tqx tqy tqz`; an optional `ITEM: TIME`;
//! - contacts (`dump local`): seven columns per pair, `patom1 patom2 dist force fs_x fs_y fs_z`
//!   (`compute property/local patom1 patom2` and `compute pair/local dist force p1 p2 p3` of
//!   `pair granular`, both `cutoff radius`): the normal force magnitude and the tangential
//!   force on the first atom. This is what `shearlab export lammps` makes its deck write.
//!
//! A malformed or truncated dump is refused with the file, the line and what is wrong.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use crate::dem::contact::{ContactState, PairContact};
use crate::dem::material::{Material, PairTable};
use crate::dem::{Periodic, SimState};
use crate::io::scene::Scene;

/// One atom of a per-atom frame, SI.
#[derive(Debug, Clone, PartialEq)]
pub struct DumpAtom {
    pub id: u64,
    pub kind: u32,
    pub radius: f64,
    pub mass: f64,
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub angular_velocity: Vector3<f64>,
    pub force: Vector3<f64>,
    pub torque: Vector3<f64>,
}

impl DumpAtom {
    /// The density its mass and radius give, kg/m³.
    pub fn density(&self) -> f64 {
        self.mass / (4.0 / 3.0 * std::f64::consts::PI * self.radius.powi(3))
    }
}

/// One frame of a per-atom dump: its step, time (if dumped), box and atoms in ascending id.
#[derive(Debug, Clone, PartialEq)]
pub struct AtomFrame {
    pub step: u64,
    pub time: Option<f64>,
    pub periodic: [bool; 3],
    pub lo: Vector3<f64>,
    pub hi: Vector3<f64>,
    pub atoms: Vec<DumpAtom>,
}

/// One touching pair of a contact dump.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairRow {
    pub id1: u64,
    pub id2: u64,
    /// Centre distance, m.
    pub dist: f64,
    /// Normal force magnitude, repulsive positive, N.
    pub normal: f64,
    /// Tangential force on atom id1, N.
    pub tangential: Vector3<f64>,
    /// Line of the row in its file (for errors).
    pub line: usize,
}

/// One frame of a contact dump.
#[derive(Debug, Clone, PartialEq)]
pub struct PairFrame {
    pub step: u64,
    pub pairs: Vec<PairRow>,
}

/// A fault at a place in a file.
fn fault(file: &Path, line: usize, message: impl std::fmt::Display) -> String {
    format!("{}:{line}: {message}", file.display())
}

/// The lines of a file with 1-based numbers, and a cursor over them.
struct Lines<'a> {
    file: &'a Path,
    lines: Vec<&'a str>,
    next: usize,
}

impl<'a> Lines<'a> {
    fn new(file: &'a Path, text: &'a str) -> Self {
        Lines { file, lines: text.lines().collect(), next: 0 }
    }

    fn done(&mut self) -> bool {
        while self.next < self.lines.len() && self.lines[self.next].trim().is_empty() {
            self.next += 1;
        }
        self.next >= self.lines.len()
    }

    /// The next line and its number, or an error saying what was expected.
    fn take(&mut self, expected: &str) -> Result<(usize, &'a str), String> {
        if self.next >= self.lines.len() {
            return Err(fault(self.file, self.lines.len(), format!("the file ends where {expected} was expected (truncated?)")));
        }
        self.next += 1;
        Ok((self.next, self.lines[self.next - 1].trim()))
    }

    /// Expects `ITEM: <name>` and returns what follows the name on its line.
    fn item(&mut self, name: &str) -> Result<(usize, &'a str), String> {
        let (n, l) = self.take(&format!("ITEM: {name}"))?;
        match l.strip_prefix("ITEM:").map(str::trim) {
            Some(rest) if is_item(rest, name) => Ok((n, rest[name.len()..].trim())),
            _ => Err(fault(self.file, n, format!("expected `ITEM: {name}`, found `{l}`"))),
        }
    }

    fn peek_item(&self, name: &str) -> bool {
        self.lines.get(self.next).is_some_and(|l| l.trim().strip_prefix("ITEM:").is_some_and(|r| is_item(r.trim(), name)))
    }

    fn integer(&mut self, what: &str) -> Result<u64, String> {
        let (n, l) = self.take(what)?;
        l.parse().map_err(|_| fault(self.file, n, format!("{what} `{l}` is not a non-negative integer")))
    }
}

/// Whether an item line's text (after `ITEM:`) is `name`, alone or followed by its arguments
/// (`TIME` is not `TIMESTEP`).
fn is_item(rest: &str, name: &str) -> bool {
    rest.strip_prefix(name).is_some_and(|tail| tail.is_empty() || tail.starts_with(' '))
}

fn number(file: &Path, line: usize, text: &str, field: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(fault(file, line, format!("{field} `{text}` is not a finite number"))),
    }
}

/// The timestep, optional time and box of a frame's header, up to (not including) its
/// `ITEM: ATOMS` or `ITEM: ENTRIES` line; `count_item` names the count.
#[allow(clippy::type_complexity)]
fn frame_header(ls: &mut Lines, count_item: &str) -> Result<(u64, Option<f64>, u64, [bool; 3], Vector3<f64>, Vector3<f64>), String> {
    // `dump_modify time yes` writes ITEM: TIME before ITEM: TIMESTEP.
    let mut time = None;
    if ls.peek_item("TIME") {
        ls.item("TIME")?;
        let (n, l) = ls.take("the time")?;
        time = Some(number(ls.file, n, l, "time")?);
    }
    ls.item("TIMESTEP")?;
    let step = ls.integer("the timestep")?;
    ls.item(count_item)?;
    let count = ls.integer(&format!("the {}", count_item.to_lowercase()))?;
    let (n, flags) = ls.item("BOX BOUNDS")?;
    let flags: Vec<&str> = flags.split_whitespace().collect();
    if flags.len() != 3 || flags.iter().any(|f| f.len() != 2) {
        return Err(fault(
            ls.file,
            n,
            format!("box bounds flags `{}`: expected three like `pp pp ff` (a triclinic box is not supported)", flags.join(" ")),
        ));
    }
    let periodic = [flags[0] == "pp", flags[1] == "pp", flags[2] == "pp"];
    let (mut lo, mut hi) = (Vector3::zeros(), Vector3::zeros());
    for a in 0..3 {
        let (n, l) = ls.take("a box bound line")?;
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() != 2 {
            return Err(fault(ls.file, n, format!("box bound line `{l}`: expected `lo hi`")));
        }
        lo[a] = number(ls.file, n, f[0], "box lo")?;
        hi[a] = number(ls.file, n, f[1], "box hi")?;
        if hi[a] <= lo[a] {
            return Err(fault(ls.file, n, format!("box bound hi {} ≤ lo {}", hi[a], lo[a])));
        }
    }
    Ok((step, time, count, periodic, lo, hi))
}

/// Reads every frame of a per-atom dump.
pub fn read_atom_dump(file: &Path) -> Result<Vec<AtomFrame>, String> {
    let text = std::fs::read_to_string(file).map_err(|e| format!("{}: cannot read: {e}", file.display()))?;
    parse_atom_dump(file, &text)
}

/// [`read_atom_dump`] on text; `file` names it in errors.
pub fn parse_atom_dump(file: &Path, text: &str) -> Result<Vec<AtomFrame>, String> {
    let mut ls = Lines::new(file, text);
    let mut frames = vec![];
    while !ls.done() {
        let (step, time, count, periodic, lo, hi) = frame_header(&mut ls, "NUMBER OF ATOMS")?;
        let (n, cols) = ls.item("ATOMS")?;
        let cols: Vec<&str> = cols.split_whitespace().collect();
        let at = |name: &str| cols.iter().position(|c| *c == name);
        let need = |name: &str| at(name).ok_or_else(|| fault(file, n, format!("no `{name}` column (the columns are: {})", cols.join(" "))));
        let id = need("id")?;
        let kind = need("type")?;
        let radius = need("radius")?;
        let mass = need("mass")?;
        let x = [need("x")?, need("y")?, need("z")?];
        let v = [need("vx")?, need("vy")?, need("vz")?];
        let opt = |names: [&str; 3]| -> Option<[usize; 3]> { Some([at(names[0])?, at(names[1])?, at(names[2])?]) };
        let w = opt(["omegax", "omegay", "omegaz"]);
        let f = opt(["fx", "fy", "fz"]);
        let t = opt(["tqx", "tqy", "tqz"]);
        let mut atoms = Vec::with_capacity(count as usize);
        for k in 0..count {
            let (n, l) = ls.take(&format!("atom {} of {count} at step {step}", k + 1))?;
            if l.starts_with("ITEM:") {
                return Err(fault(file, n, format!("the frame at step {step} ends after {k} of {count} atoms (truncated?)")));
            }
            let fields: Vec<&str> = l.split_whitespace().collect();
            if fields.len() != cols.len() {
                return Err(fault(file, n, format!("{} fields where the header names {} columns", fields.len(), cols.len())));
            }
            let num = |c: usize| number(file, n, fields[c], cols[c]);
            let vec3 = |c: [usize; 3]| -> Result<Vector3<f64>, String> { Ok(Vector3::new(num(c[0])?, num(c[1])?, num(c[2])?)) };
            let opt3 = |c: Option<[usize; 3]>| c.map(vec3).unwrap_or(Ok(Vector3::zeros()));
            let int =
                |c: usize| fields[c].parse::<u64>().map_err(|_| fault(file, n, format!("{} `{}` is not an integer", cols[c], fields[c])));
            let a = DumpAtom {
                id: int(id)?,
                kind: int(kind)? as u32,
                radius: num(radius)?,
                mass: num(mass)?,
                position: vec3(x)?,
                velocity: vec3(v)?,
                angular_velocity: opt3(w)?,
                force: opt3(f)?,
                torque: opt3(t)?,
            };
            if !(a.radius > 0.0 && a.mass > 0.0) {
                return Err(fault(file, n, format!("atom {}: radius {} m and mass {} kg must be positive", a.id, a.radius, a.mass)));
            }
            if a.kind == 0 {
                return Err(fault(file, n, format!("atom {}: type 0 (LAMMPS types start at 1)", a.id)));
            }
            atoms.push(a);
        }
        atoms.sort_by_key(|a| a.id);
        if let Some(w) = atoms.windows(2).find(|w| w[0].id == w[1].id) {
            return Err(fault(file, n, format!("atom id {} appears twice in the frame at step {step}", w[0].id)));
        }
        frames.push(AtomFrame { step, time, periodic, lo, hi, atoms });
    }
    if frames.is_empty() {
        return Err(format!("{}: no frames", file.display()));
    }
    Ok(frames)
}

/// Reads every frame of a contact dump (see the module doc for its seven columns).
pub fn read_pair_dump(file: &Path) -> Result<Vec<PairFrame>, String> {
    let text = std::fs::read_to_string(file).map_err(|e| format!("{}: cannot read: {e}", file.display()))?;
    parse_pair_dump(file, &text)
}

/// [`read_pair_dump`] on text; `file` names it in errors.
pub fn parse_pair_dump(file: &Path, text: &str) -> Result<Vec<PairFrame>, String> {
    let mut ls = Lines::new(file, text);
    let mut frames = vec![];
    while !ls.done() {
        let (step, _, count, ..) = frame_header(&mut ls, "NUMBER OF ENTRIES")?;
        let (n, cols) = ls.item("ENTRIES")?;
        let cols: Vec<&str> = cols.split_whitespace().collect();
        if cols.len() != 7 {
            return Err(fault(
                file,
                n,
                format!(
                    "{} columns; a contact dump has seven: patom1 patom2 dist force fs_x fs_y fs_z (found: {})",
                    cols.len(),
                    cols.join(" ")
                ),
            ));
        }
        let mut pairs = Vec::with_capacity(count as usize);
        for k in 0..count {
            let (n, l) = ls.take(&format!("entry {} of {count} at step {step}", k + 1))?;
            if l.starts_with("ITEM:") {
                return Err(fault(file, n, format!("the frame at step {step} ends after {k} of {count} entries (truncated?)")));
            }
            let f: Vec<&str> = l.split_whitespace().collect();
            if f.len() != 7 {
                return Err(fault(file, n, format!("{} fields where seven are expected", f.len())));
            }
            let num = |c: usize| number(file, n, f[c], cols[c]);
            // Atom ids come as floats from a local compute (`1` or `1.0`).
            let id = |c: usize| -> Result<u64, String> {
                let v = num(c)?;
                if v >= 1.0 && v.fract() == 0.0 {
                    Ok(v as u64)
                } else {
                    Err(fault(file, n, format!("{} `{}` is not an atom id", cols[c], f[c])))
                }
            };
            pairs.push(PairRow {
                id1: id(0)?,
                id2: id(1)?,
                dist: num(2)?,
                normal: num(3)?,
                tangential: Vector3::new(num(4)?, num(5)?, num(6)?),
                line: n,
            });
        }
        frames.push(PairFrame { step, pairs });
    }
    Ok(frames)
}

/// A state of one frame: grains from `frame`, their contacts from `pairs` (if any), and from
/// `template` (the scene's initial state, or a bare one) the materials, walls (moved at their
/// constant velocities to the frame's time), step size and conventions. `pair_file` names the
/// contact dump in errors.
pub fn frame_state(template: &SimState, frame: &AtomFrame, pairs: Option<(&Path, &PairFrame)>, file: &Path) -> Result<SimState, String> {
    let mut st = template.clone();
    st.particles = Default::default();
    st.pairs.clear();
    // The dumps carry no rolling or dashpot histories: the next step starts them at rest.
    st.pair_rolling.clear();
    st.pair_dashpot.clear();
    st.wall_contacts.clear();
    st.probes.clear();
    st.step = frame.step;
    st.time = frame.time.unwrap_or(frame.step as f64 * st.dt);
    st.periodic =
        if frame.periodic.iter().any(|p| *p) { Periodic { axes: frame.periodic, lo: frame.lo, hi: frame.hi } } else { Periodic::none() };
    for w in &mut st.walls {
        let travel = w.velocity * (st.time - template.time);
        w.position += travel;
        w.displacement += travel;
    }
    let mut index = HashMap::with_capacity(frame.atoms.len());
    for a in &frame.atoms {
        let material = a.kind - 1;
        if material as usize >= st.materials.len() {
            return Err(format!(
                "{}: atom {} has type {} but the scene has {} materials (type k is the scene's material k − 1)",
                file.display(),
                a.id,
                a.kind,
                st.materials.len()
            ));
        }
        let i = st.particles.push(a.position, a.radius, a.density(), material as u16);
        st.particles.mass[i] = a.mass;
        st.particles.inertia[i] = 0.4 * a.mass * a.radius * a.radius;
        st.particles.velocity[i] = a.velocity;
        st.particles.angular_velocity[i] = a.angular_velocity;
        st.particles.force[i] = a.force;
        st.particles.torque[i] = a.torque;
        index.insert(a.id, i);
    }
    if let Some((pair_file, pf)) = pairs {
        let p = &st.particles;
        let table = PairTable::build(&st.materials);
        for row in &pf.pairs {
            let at = |id: u64| {
                index
                    .get(&id)
                    .copied()
                    .ok_or_else(|| fault(pair_file, row.line, format!("atom {id} is not in the atom dump's frame at step {}", frame.step)))
            };
            let (a, b) = (at(row.id1)?, at(row.id2)?);
            if a == b {
                return Err(fault(pair_file, row.line, format!("a pair of atom {} with itself", row.id1)));
            }
            let (i, j, sign) = if a < b { (a, b, 1.0) } else { (b, a, -1.0) };
            let d = st.periodic.image().min_image(p.position[j] - p.position[i]);
            let dist = d.norm();
            // The dump prints 17 digits: the pair's distance and the atoms' agree to round-off
            // unless the two dumps are of different frames or the rows are not these atoms'.
            if (dist - row.dist).abs() > 1e-9 * row.dist {
                return Err(fault(
                    pair_file,
                    row.line,
                    format!(
                        "atoms {} and {} are {dist:e} m apart in the atom dump at step {} but the pair's distance is {:e} m: not the same frame?",
                        row.id1, row.id2, frame.step, row.dist
                    ),
                ));
            }
            if dist >= p.radius[i] + p.radius[j] {
                continue; // within the neighbour cutoff, not touching: no force
            }
            let tangential = row.tangential * sign;
            let (a, b) = (p.material[i], p.material[j]);
            table.check(a, b).map_err(|e| e.to_string())?;
            let params = table.get(a, b);
            let delta = p.radius[i] + p.radius[j] - dist;
            let r_star = p.radius[i] * p.radius[j] / (p.radius[i] + p.radius[j]);
            let k_t = params.tangential.stiffness(r_star, delta);
            let state = ContactState {
                touching: true,
                sliding: tangential.norm() >= params.dynamic_friction * row.normal * (1.0 - 1e-12) && tangential.norm() > 0.0,
                // The spring that gives this force under the scene's law (u_t = −f_t/K_t).
                tangential_spring: if k_t > 0.0 { -tangential / k_t } else { Vector3::zeros() },
                normal_force: row.normal,
                tangential_force: tangential,
            };
            st.pairs.push(PairContact { i: i as u32, j: j as u32, state });
        }
        st.pairs.sort_by_key(|c| (c.i, c.j));
        if let Some(w) = st.pairs.windows(2).find(|w| (w[0].i, w[0].j) == (w[1].i, w[1].j)) {
            return Err(format!(
                "{}: the pair of grains {} and {} appears twice at step {}",
                pair_file.display(),
                w[0].i,
                w[0].j,
                frame.step
            ));
        }
    }
    crate::dem::sim::validate_state(&st).map_err(|e| format!("{}: step {}: {e}", file.display(), frame.step))?;
    Ok(st)
}

/// What [`import`] wrote.
#[derive(Debug, Clone)]
pub struct Imported {
    pub states: Vec<PathBuf>,
    pub atoms: usize,
    /// Touching pairs per state (None where no contact dump was found).
    pub contacts: Vec<Option<usize>>,
    pub with_scene: bool,
}

/// The contact dump beside an atom dump: the same name with `atoms` replaced by `pairs`.
pub fn sibling_pair_dump(atom_file: &Path) -> Option<PathBuf> {
    let name = atom_file.file_name()?.to_str()?;
    let sibling = atom_file.with_file_name(name.replacen("atoms", "pairs", 1));
    (sibling != atom_file && sibling.exists()).then_some(sibling)
}

/// Reads `atom_files` (and their contact dumps: `pair_files`, else each atom file's
/// [`sibling_pair_dump`]) into `out/states/` as saved states. Materials, walls and the step
/// come from `scene` (the one the deck was exported from); without one each atom type becomes
/// a placeholder material (elastic, E = 1e8 Pa, ν = 0.3, the type's density), which the
/// homogenisation does not read but a resumed run would. Nothing is written unless every
/// file reads.
pub fn import(atom_files: &[PathBuf], pair_files: &[PathBuf], scene: Option<&Scene>, out: &Path) -> Result<Imported, String> {
    if atom_files.is_empty() {
        return Err("no atom dumps given".into());
    }
    if !pair_files.is_empty() && pair_files.len() != atom_files.len() {
        return Err(format!(
            "{} atom dumps but {} contact dumps: give one contact dump per atom dump, or none",
            atom_files.len(),
            pair_files.len()
        ));
    }
    crate::io::run_files::refuse_used_run_dir(out)?;
    let mut frames: Vec<(PathBuf, AtomFrame, Option<(PathBuf, PairFrame)>)> = vec![];
    for (k, f) in atom_files.iter().enumerate() {
        let atoms = read_atom_dump(f)?;
        let pair_file = pair_files.get(k).cloned().or_else(|| sibling_pair_dump(f));
        let mut pairs: HashMap<u64, PairFrame> = HashMap::new();
        if let Some(pf) = &pair_file {
            for frame in read_pair_dump(pf)? {
                pairs.insert(frame.step, frame);
            }
        }
        for frame in atoms {
            let matched = match &pair_file {
                Some(pf) => Some((
                    pf.clone(),
                    pairs.remove(&frame.step).ok_or_else(|| {
                        format!("{}: no frame at step {} (the atom dump {} has one)", pf.display(), frame.step, f.display())
                    })?,
                )),
                None => None,
            };
            frames.push((f.clone(), frame, matched));
        }
    }
    frames.sort_by_key(|(_, fr, _)| fr.step);
    if let Some(w) = frames.windows(2).find(|w| w[0].1.step == w[1].1.step) {
        return Err(format!("step {} is in both {} and {}", w[0].1.step, w[0].0.display(), w[1].0.display()));
    }
    let template = match scene {
        Some(s) => s.build(1).map_err(|e| e.to_string())?.state,
        None => {
            let first = &frames[0].1;
            let types = first.atoms.iter().map(|a| a.kind).max().unwrap_or(1) as usize;
            let materials = (1..=types)
                .map(|t| {
                    let of_type: Vec<&DumpAtom> = first.atoms.iter().filter(|a| a.kind as usize == t).collect();
                    let density =
                        if of_type.is_empty() { 1.0 } else { of_type.iter().map(|a| a.density()).sum::<f64>() / of_type.len() as f64 };
                    Material::elastic(&format!("type {t}"), density, 1e8, 0.3)
                })
                .collect();
            SimState::new(materials, 1.0, 0.0, 1)
        }
    };
    let mut states = vec![];
    for (f, frame, pairs) in &frames {
        let st = frame_state(&template, frame, pairs.as_ref().map(|(p, pf)| (p.as_path(), pf)), f)?;
        states.push((st, pairs.is_some()));
    }
    let mut written = vec![];
    let mut contacts = vec![];
    for (st, with_pairs) in &states {
        written.push(crate::io::run_files::write_state(out, st).map_err(|e| format!("{}: {e}", out.display()))?);
        contacts.push(with_pairs.then_some(st.pairs.len()));
    }
    Ok(Imported { states: written, atoms: frames[0].1.atoms.len(), contacts, with_scene: scene.is_some() })
}

#[cfg(test)]
mod tests {
    use super::*;

    const ATOMS: &str = "ITEM: TIME\n1e-06\nITEM: TIMESTEP\n10\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS pp pp pp\n0 1e-2\n0 1e-2\n0 1e-2\n\
ITEM: ATOMS id type radius mass x y z vx vy vz omegax omegay omegaz fx fy fz tqx tqy tqz\n\
2 1 1e-3 1e-5 4.5e-3 5e-3 5e-3 0 0 0 0 0 0 -1 0 0 0 0 0\n\
1 1 1e-3 1e-5 2.6e-3 5e-3 5e-3 0 0 0 0 0 0 1 0 0 0 0 0\n";
    const PAIRS: &str = "ITEM: TIMESTEP\n10\nITEM: NUMBER OF ENTRIES\n1\nITEM: BOX BOUNDS pp pp pp\n0 1e-2\n0 1e-2\n0 1e-2\n\
ITEM: ENTRIES c_id[1] c_id[2] c_f[1] c_f[2] c_f[3] c_f[4] c_f[5]\n2 1 1.9e-3 1 0 0.25 0\n";

    #[test]
    fn a_frame_becomes_a_state_with_its_contact_seen_from_the_lower_index() {
        let p = Path::new("atoms.10.dump");
        let frames = parse_atom_dump(p, ATOMS).unwrap();
        assert_eq!(frames.len(), 1);
        let f = &frames[0];
        assert_eq!((f.step, f.time, f.periodic), (10, Some(1e-6), [true; 3]));
        assert_eq!(f.atoms.iter().map(|a| a.id).collect::<Vec<_>>(), [1, 2]);
        let pairs = parse_pair_dump(Path::new("pairs.10.dump"), PAIRS).unwrap();
        let template = SimState::new(vec![Material::elastic("g", 2500.0, 1e8, 0.3)], 1e-7, 0.0, 1);
        let st = frame_state(&template, f, Some((Path::new("pairs.10.dump"), &pairs[0])), p).unwrap();
        assert_eq!(st.time, 1e-6);
        assert_eq!(st.particles.mass[0], 1e-5);
        assert_eq!(st.pairs.len(), 1);
        let c = &st.pairs[0];
        assert_eq!((c.i, c.j), (0, 1));
        // LAMMPS' fs is on atom id1 = 2 (index 1): on index 0 it is the opposite.
        assert_eq!(c.state.tangential_force, Vector3::new(0.0, -0.25, 0.0));
        assert_eq!(c.state.normal_force, 1.0);
    }

    #[test]
    fn faults_name_the_file_line_and_what_is_wrong() {
        let p = Path::new("a.dump");
        let truncated = &ATOMS[..ATOMS.rfind("1 1 1e-3").unwrap()];
        let e = parse_atom_dump(p, truncated).unwrap_err();
        assert!(e.starts_with("a.dump:") && e.contains("truncated"), "{e}");
        let e = parse_atom_dump(p, &ATOMS.replace("2.6e-3", "abc")).unwrap_err();
        assert!(e.contains("a.dump:13:") && e.contains("x `abc`"), "{e}");
        let e = parse_atom_dump(p, &ATOMS.replace(" mass", " m")).unwrap_err();
        assert!(e.contains("no `mass` column"), "{e}");
        let e = parse_pair_dump(p, &PAIRS.replace(" c_f[5]", "")).unwrap_err();
        assert!(e.contains("a.dump:9:") && e.contains("seven"), "{e}");
        // A pair dump of another frame: the distance does not match the atoms.
        let frames = parse_atom_dump(p, ATOMS).unwrap();
        let pairs = parse_pair_dump(p, &PAIRS.replace("1.9e-3", "1.7e-3")).unwrap();
        let template = SimState::new(vec![Material::elastic("g", 2500.0, 1e8, 0.3)], 1e-7, 0.0, 1);
        let e = frame_state(&template, &frames[0], Some((Path::new("pairs.dump"), &pairs[0])), p).unwrap_err();
        assert!(e.starts_with("pairs.dump:10:") && e.contains("not the same frame"), "{e}");
    }
}
