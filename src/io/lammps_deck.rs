//! `shearlab export lammps`: a scene (or a saved state of its run) as a LAMMPS data file and
//! input deck, for runs too large for one machine (issue #17). The deck steps the same grains
//! with the same laws as far as LAMMPS' `pair granular` and `fix wall/gran/region` allow, and
//! lists every physics difference that remains in its header. It dumps what
//! [`crate::io::lammps_dump`] reads back into a run folder.
//!
//! Written for the LAMMPS of Debian 12 (29 Sep 2021, update 2) and later. The coefficients are
//! given explicitly (`hertz k_n`, `tangential mindlin k_t`, not `hertz/material E ν` and
//! `NULL`), so no LAMMPS mixing rule enters: that version's `fix wall/gran` mixes a wall's
//! modulus with 1 − ν where 1 − ν² is meant, and its Mindlin shear stiffness with a product
//! where a quotient is meant (src/GRANULAR/fix_wall_gran.cpp, lines 160 and 248).
//!
//! The laws map as follows (shearlab → LAMMPS, per material pair, MODEL.md §3–5):
//! - Hertz (4.15) f = (4/3)E*√R* δ^{3/2} → `hertz k_n` with k_n = (4/3)E*; linear (4.16) →
//!   `hooke K_n`;
//! - Tsuji-type damping D_n = α' √(m* 2E*√(R*δ)) → `damping tsuji`, whose D_n =
//!   c √(m* k_n √(R*δ)), so c = α' √(3/2); a ratio ζ of the linear law → c = 2ζ; LAMMPS takes
//!   a restitution e_L and forms c by Tsuji's polynomial, which the exporter inverts; a
//!   constant D_n → `damping velocity`;
//! - Mindlin K_t = 8G*√(R*δ) → `tangential mindlin 8G*`, a constant K_t → `linear_history`;
//!   both keep the spring as a displacement, rotate it into the tangent plane at its length and
//!   scale a trial force beyond μ f_n back onto the cone (Cundall–Strack);
//! - rolling resistance (4.20)–(4.24) with K_ϕ = K_n^lin (c_s r_ij)²/4 and cap ζ f_n c_s r_ij/4
//!   → `rolling sds` with k_roll = K_n^lin c_s², μ_roll = ζ c_s/2 (exact: LAMMPS' moment is
//!   R_eff² k_roll ϕ with R_eff = r_ij/2), γ_roll = D_n c_s² for a constant D_n; LAMMPS carries
//!   the spring as the displacement R_eff ϕ × n, which its rotation into a new tangent plane
//!   treats as ours treats ϕ to first order in the normal's turn per step only (measured in
//!   `tests/suite/lammps.rs`);
//! - the no-pull clamp → `limit_damping`; the lever arms → the scene needs `lever_arm: Lammps`
//!   to match (listed otherwise).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use crate::dem::SimState;
use crate::dem::material::{HertzDampingParams, LinearDampingParams, PairNormal, PairParams, PairTangential, mix};
use crate::dem::state::{DashpotScheme, LeverArm, WallRadius};
use crate::dem::walls::WallShape;
use crate::io::scene::Scene;

/// File names inside an export folder.
pub const DATA_FILE: &str = "data.lmp";
pub const DECK_FILE: &str = "in.shearlab";
/// Folder of the dumps the deck writes (created by the exporter: LAMMPS 2021 cannot).
pub const DUMP_DIR: &str = "dumps";
/// Per-atom dumps: `dumps/atoms.<step>.dump`.
pub const ATOM_DUMP: &str = "atoms.*.dump";
/// Contact dumps: `dumps/pairs.<step>.dump`.
pub const PAIR_DUMP: &str = "pairs.*.dump";

/// What `export` wrote, for the terminal and the closing checks.
#[derive(Debug, Clone)]
pub struct Export {
    pub dir: PathBuf,
    pub atoms: usize,
    pub atom_types: usize,
    pub steps: u64,
    pub dump_every: u64,
    /// The physics differences the deck's header lists.
    pub differences: Vec<String>,
}

impl Export {
    /// A few lines for the terminal.
    pub fn describe(&self) -> String {
        let mut s = format!(
            "{} atoms of {} types, {} steps, dumps every {} steps, in {}\n",
            self.atoms,
            self.atom_types,
            self.steps,
            self.dump_every,
            self.dir.display()
        );
        if self.differences.is_empty() {
            s.push_str("no physics differences: LAMMPS steps the same laws\n");
        } else {
            s.push_str("physics differences (also in the deck's header):\n");
            for d in &self.differences {
                let _ = writeln!(s, "  - {d}");
            }
        }
        let _ = write!(s, "run it: cd {} && lmp -in {DECK_FILE}   (or mpirun -np N lmp -in {DECK_FILE})", self.dir.display());
        s
    }
}

/// Tsuji's polynomial c(e) of LAMMPS' `damping tsuji` (pair_granular.cpp, `coeff`): the
/// dashpot factor LAMMPS forms from the restitution e it is given.
pub fn tsuji_polynomial(e: f64) -> f64 {
    1.2728 - 4.2783 * e + 11.087 * e * e - 22.348 * e.powi(3) + 27.467 * e.powi(4) - 18.022 * e.powi(5) + 4.8218 * e.powi(6)
}

/// The e ∈ [0, 1] whose [`tsuji_polynomial`] is `c`, by bisection (the polynomial falls
/// monotonically from 1.2728 at e = 0 to 3e-4 at e = 1); `None` outside that range.
pub fn tsuji_restitution_for(c: f64) -> Option<f64> {
    let (hi_c, lo_c) = (tsuji_polynomial(0.0), tsuji_polynomial(1.0));
    if !(lo_c..=hi_c).contains(&c) {
        return None;
    }
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if tsuji_polynomial(mid) > c {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= f64::EPSILON * hi {
            break;
        }
    }
    Some(0.5 * (lo + hi))
}

/// The `granular` model arguments (normal, damping, tangential, rolling) of one material pair,
/// with the differences this pair cannot shed. `what` names the pair in those.
fn model_args(p: &PairParams, what: &str, differences: &mut Vec<String>) -> String {
    let mut args = String::new();
    // The normal law and its dashpot: (LAMMPS keyword, coefficient, damping model); the
    // constant dashpot coefficient, if any, for the tangential and rolling dashpots.
    let mut constant_dn = None;
    let tsuji = |c: f64, differences: &mut Vec<String>| match tsuji_restitution_for(c) {
        Some(e) => (e, "tsuji"),
        None => {
            differences.push(format!(
                "{what}: the dashpot factor c = {c:.6} lies outside what LAMMPS' Tsuji polynomial reaches ({:.4}–{:.4}); the deck takes the nearest end",
                tsuji_polynomial(1.0),
                tsuji_polynomial(0.0)
            ));
            (if c > tsuji_polynomial(0.0) { 0.0 } else { 1.0 }, "tsuji")
        }
    };
    let (normal, coeff, model) = match p.normal {
        PairNormal::Hertz { e_star, damping } => {
            let (c, m) = match damping {
                HertzDampingParams::Constant(d) => {
                    constant_dn = Some(d);
                    (d, "velocity")
                }
                HertzDampingParams::Tsuji { factor } => tsuji(factor * 1.5f64.sqrt(), differences),
            };
            (format!("hertz {:e}", 4.0 / 3.0 * e_star), c, m)
        }
        PairNormal::Linear { k, damping } => {
            let (c, m) = match damping {
                LinearDampingParams::Constant(d) => {
                    constant_dn = Some(d);
                    (d, "velocity")
                }
                LinearDampingParams::Ratio(zeta) => tsuji(2.0 * zeta, differences),
            };
            (format!("hooke {k:e}"), c, m)
        }
    };
    let _ = write!(args, "{normal} {coeff:e} damping {model} limit_damping");
    // Tangential: LAMMPS' dashpot is xt × the normal one.
    let xt = match (p.tangential_damping, constant_dn) {
        (d, _) if d == 0.0 => 0.0,
        (d, Some(dn)) if dn > 0.0 => d / dn,
        (d, _) => {
            differences.push(format!(
                "{what}: the tangential dashpot D_t = {d:e} N·s/m is a constant here; LAMMPS scales its tangential dashpot with the normal one, which is not constant: left out"
            ));
            0.0
        }
    };
    if p.static_friction != p.dynamic_friction {
        differences.push(format!(
            "{what}: LAMMPS has one friction coefficient; the deck takes μ_d = {} (μ_s = {} here: a sticking contact holds up to μ_s f_n)",
            p.dynamic_friction, p.static_friction
        ));
    }
    let mu = p.dynamic_friction;
    match p.tangential {
        PairTangential::Mindlin { g_star } => {
            let _ = write!(args, " tangential mindlin {:e} {xt:e} {mu:e}", 8.0 * g_star);
        }
        PairTangential::Constant(kt) => {
            let _ = write!(args, " tangential linear_history {kt:e} {xt:e} {mu:e}");
        }
    }
    if p.rolling_shape > 0.0 {
        let c_s = p.rolling_shape;
        let gamma = match (p.rolling_damping, constant_dn) {
            (false, _) => 0.0,
            (true, Some(dn)) => dn * c_s * c_s,
            (true, None) => {
                differences.push(format!(
                    "{what}: the rolling dashpot D_ϕ = D_n R²/4 (4.22) follows a Tsuji D_n that varies with the overlap; LAMMPS' rolling dashpot is constant: left out"
                ));
                0.0
            }
        };
        let _ = write!(args, " rolling sds {:e} {gamma:e} {:e}", p.rolling_stiffness * c_s * c_s, p.rolling_limit * c_s / 2.0);
    }
    args
}

/// One line of a LAMMPS variable-free number list.
fn v3(v: &Vector3<f64>) -> String {
    format!("{:e} {:e} {:e}", v.x, v.y, v.z)
}

/// The data file and deck of `st` (the scene's initial state, or a saved state of its run),
/// stepped for `steps` steps with dumps every `dump_every` steps.
pub fn deck(scene: &Scene, st: &SimState, steps: u64, dump_every: u64) -> Result<(String, String, Export), String> {
    let p = &st.particles;
    if p.len() == 0 {
        return Err("the state has no grains to export".into());
    }
    let mut differences = vec![];
    let types = st.materials.len();
    // Which materials grains use, and which walls.
    let grain_types: Vec<u16> = {
        let mut t: Vec<u16> = p.material.clone();
        t.sort_unstable();
        t.dedup();
        t
    };

    // ---- the data file
    let mut data = String::new();
    let _ = writeln!(data, "LAMMPS data file written by shearlab export lammps ({}), atom_style sphere, units si\n", scene.file.name);
    let _ = writeln!(data, "{} atoms\n{} atom types\n", p.len(), types);
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    let r_max = p.radius.iter().cloned().fold(0.0, f64::max);
    for x in &p.position {
        lo = lo.inf(x);
        hi = hi.sup(x);
    }
    for a in 0..3 {
        if st.periodic.axes[a] {
            lo[a] = st.periodic.lo[a];
            hi[a] = st.periodic.hi[a];
        } else {
            lo[a] -= 2.0 * r_max;
            hi[a] += 2.0 * r_max;
        }
    }
    for (a, name) in ["x", "y", "z"].iter().enumerate() {
        let _ = writeln!(data, "{:e} {:e} {name}lo {name}hi", lo[a], hi[a]);
    }
    data.push_str("\nAtoms\n\n");
    let volume = |r: f64| 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
    for i in 0..p.len() {
        let x = st.periodic.wrap(p.position[i]);
        let _ = writeln!(data, "{} {} {:e} {:e} {}", i + 1, p.material[i] + 1, 2.0 * p.radius[i], p.mass[i] / volume(p.radius[i]), v3(&x));
    }
    data.push_str("\nVelocities\n\n");
    for i in 0..p.len() {
        let _ = writeln!(data, "{} {} {}", i + 1, v3(&p.velocity[i]), v3(&p.angular_velocity[i]));
    }

    // ---- the deck
    let mut d = String::new();
    let boundary: Vec<&str> = (0..3).map(|a| if st.periodic.axes[a] { "p" } else { "m" }).collect();
    // Pair coefficients, every pair of grain types explicitly.
    let mut pair_lines = vec![];
    let mut excluded = vec![];
    for (k, &a) in grain_types.iter().enumerate() {
        for &b in &grain_types[k..] {
            let (ma, mb) = (&st.materials[a as usize], &st.materials[b as usize]);
            if a == b && !ma.self_contact {
                excluded.push(format!("neigh_modify exclude type {} {}", a + 1, b + 1));
                // LAMMPS still wants coefficients for the pair.
            }
            let params = mix(ma, mb).map_err(|e| e.to_string())?;
            let what = format!("materials '{}'–'{}'", ma.name, mb.name);
            pair_lines.push(format!("pair_coeff {} {} {}", a + 1, b + 1, model_args(&params, &what, &mut differences)));
        }
    }
    // Types no grain has (walls' materials) still need coefficients: LAMMPS mixes any pair
    // left unset and refuses to mix two functional forms. They act on no atom: the first grain
    // pair's are repeated for them.
    let wall_only: Vec<usize> = (0..types).filter(|t| !grain_types.contains(&(*t as u16))).collect();
    let stand_in = pair_lines[0].splitn(4, ' ').nth(3).unwrap_or_default().to_string();
    for a in 0..types {
        for b in a..types {
            if wall_only.contains(&a) || wall_only.contains(&b) {
                pair_lines.push(format!("pair_coeff {} {} {stand_in}   # no atoms of this type pair", a + 1, b + 1));
            }
        }
    }
    // Walls: one fix wall/gran/region per wall and grain type.
    let mut wall_lines = vec![];
    let mut groups = vec![];
    for &t in &grain_types {
        groups.push(format!("group type{} type {}", t + 1, t + 1));
    }
    for (w, wall) in st.walls.iter().enumerate() {
        let id = format!("w{}", w + 1);
        let moving = wall.velocity != Vector3::zeros();
        let mut motion = String::new();
        if moving {
            for (c, axis) in ["x", "y", "z"].iter().enumerate() {
                wall_lines.push(format!("variable {id}_d{axis} equal {:e}*time", wall.velocity[c]));
            }
            let _ = write!(motion, " move v_{id}_dx v_{id}_dy v_{id}_dz");
        }
        let x = wall.position;
        let region = match wall.shape {
            WallShape::HalfSpace { normal } => {
                let n = normal.normalize();
                format!("region {id} plane {} {}{motion} side in units box", v3(&x), v3(&n))
            }
            WallShape::Cuboid { half_extents: h } => format!(
                "region {id} block {:e} {:e} {:e} {:e} {:e} {:e}{motion} side out units box",
                x.x - h.x,
                x.x + h.x,
                x.y - h.y,
                x.y + h.y,
                x.z - h.z,
                x.z + h.z
            ),
            WallShape::CylinderInside { radius } => {
                differences.push(format!(
                    "wall '{}': LAMMPS' curved region walls take the wall's curvature in R_eff; here a grain on the cylinder sees the flat-wall R* = r_i",
                    wall.name
                ));
                format!("region {id} cylinder z {:e} {:e} {radius:e} INF INF{motion} side in units box", x.x, x.y)
            }
        };
        wall_lines.push(format!("# wall '{}'", wall.name));
        wall_lines.push(region);
        for &t in &grain_types {
            let (mg, mw) = (&st.materials[t as usize], &st.materials[wall.material as usize]);
            let params = mix(mg, mw).map_err(|e| e.to_string())?;
            let what = format!("grains of '{}' on wall '{}'", mg.name, wall.name);
            wall_lines.push(format!(
                "fix {id}t{} type{} wall/gran/region granular {} region {id}",
                t + 1,
                t + 1,
                model_args(&params, &what, &mut differences)
            ));
        }
    }
    // Differences of the state as a whole.
    if st.lever_arm != LeverArm::Lammps {
        differences.push(format!(
            "lever arms: this scene uses {:?} (b = r − δ/2 in both the contact-point velocity and the torque by default); LAMMPS takes r in the velocity, r − δ/2 in a pair's torque and r in a wall's (`lever_arm: Lammps` matches it); O(δ/r) in the rotational terms",
            st.lever_arm
        ));
    }
    if st.wall_radius != WallRadius::TwiceGrain && !st.walls.is_empty() {
        differences
            .push("wall radius: this scene takes R* = r_i/2 on walls (`wall_radius: Grain`); LAMMPS' flat walls take R* = r_i".into());
    }
    let damped = st.materials.iter().any(|m| !matches!(m.normal_damping, crate::dem::material::NormalDamping::None));
    if damped {
        differences.push(
            "dashpots: shearlab feeds them the velocity predicted at the end of the step (second order, MODEL.md §8); LAMMPS the half-step velocity (first order in Δt)".into(),
        );
        if st.normal_dashpot == DashpotScheme::Implicit {
            differences.push("normal dashpots: shearlab applies them implicitly (backward Euler after the kick); LAMMPS explicitly, and its step must then respect the dashpots' limit".into());
        }
    }
    if !st.bonds.bonds.is_empty() {
        differences.push(format!(
            "bonds: {} Timoshenko beams (§4.2.5) are not exported; LAMMPS 2021 has no bonded-particle model (BPM arrived in 2022 and its beams are not Timoshenko's)",
            st.bonds.bonds.len()
        ));
    }
    if !st.membranes.is_empty() {
        differences.push(format!(
            "membranes: {} flexible membranes (springs and confining pressure) are not exported; their particles are exported as free grains, so a membrane-confined specimen is not confined in LAMMPS",
            st.membranes.len()
        ));
    }
    if !scene.file.stages.is_empty() {
        differences.push(format!(
            "stages: the scene's {} experiment stages (servo-controlled confinement, loading to a strain, stops) are shearlab's own; the deck steps the exported state for the scene's duration with every wall at its current constant velocity",
            scene.file.stages.len()
        ));
    }
    if st.background_damping > 0.0 {
        differences.push(format!(
            "background damping γ = {:e} 1/s (−γ m v, −γ Θ ω) is not exported (LAMMPS' fix viscous is not mass-proportional)",
            st.background_damping
        ));
    }
    if !st.loads.is_empty() {
        differences.push(format!("{} constant external loads are not exported", st.loads.len()));
    }
    let prescribed: Vec<usize> = (0..p.len()).filter(|&i| !p.motion[i].is_free()).collect();
    if prescribed.iter().any(|&i| p.motion[i].along().is_some()) {
        differences.push(
            "velocities prescribed along one axis only (sliding ends) are exported whole: the grains are held across the axis too".into(),
        );
    }
    let rotation_prescribed = prescribed.iter().any(|&i| p.motion[i].angular_velocity.is_some_and(|w| w != Vector3::zeros()));
    if rotation_prescribed {
        differences.push("prescribed angular velocities are not exported (fix move holds the spin it finds)".into());
    }

    let _ = writeln!(d, "# LAMMPS input deck written by `shearlab export lammps` from the scene '{}'", scene.file.name);
    let _ = writeln!(d, "# ({}). {} grains, {} steps of {:e} s.", scene.path.display(), p.len(), steps, st.dt);
    let _ = writeln!(d, "# Written for LAMMPS 29 Sep 2021 (Debian 12's lammps) and later; coefficients are explicit (no mixing rules).");
    let _ = writeln!(d, "# Run:    lmp -in {DECK_FILE}          (MPI: mpirun -np N lmp -in {DECK_FILE})");
    let _ = writeln!(
        d,
        "# Import: shearlab import lammps {DUMP_DIR}/{ATOM_DUMP} --scene {} --out RUN_DIR",
        scene.path.canonicalize().unwrap_or_else(|_| scene.path.clone()).display()
    );
    let _ = writeln!(d, "#");
    if differences.is_empty() {
        let _ = writeln!(d, "# Physics differences: none. LAMMPS steps the laws shearlab steps, to round-off.");
    } else {
        let _ = writeln!(d, "# Physics differences that remain (shearlab → LAMMPS):");
        for diff in &differences {
            let _ = writeln!(d, "#  - {diff}");
        }
    }
    let _ = writeln!(d);
    let _ = writeln!(d, "units           si\natom_style      sphere\natom_modify     map array\nboundary        {}", boundary.join(" "));
    let _ = writeln!(d, "comm_modify     vel yes\nnewton          off\nread_data       {DATA_FILE}\n");
    let _ = writeln!(d, "pair_style      granular");
    for l in &pair_lines {
        let _ = writeln!(d, "{l}");
    }
    for l in &excluded {
        let _ = writeln!(d, "{l}");
    }
    let _ = writeln!(d, "neighbor        {:e} bin\nneigh_modify    delay 0 every 1 check yes\ntimestep        {:e}\n", st.skin, st.dt);
    if st.gravity != Vector3::zeros() {
        let g = st.gravity.norm();
        let n = st.gravity / g;
        let _ = writeln!(d, "fix             gravity all gravity {g:e} vector {}", v3(&n));
    }
    for l in &groups {
        let _ = writeln!(d, "{l}");
    }
    if prescribed.is_empty() {
        let _ = writeln!(d, "fix             integrate all nve/sphere");
    } else {
        let ids: Vec<String> = prescribed.iter().map(|i| (i + 1).to_string()).collect();
        let _ = writeln!(d, "group           prescribed id {}", ids.join(" "));
        let _ = writeln!(d, "group           free subtract all prescribed");
        let _ = writeln!(d, "fix             integrate free nve/sphere");
        // One fix move per distinct prescribed velocity.
        let mut velocities: Vec<(Vector3<f64>, Vec<usize>)> = vec![];
        for &i in &prescribed {
            let v = p.motion[i].velocity.unwrap_or(p.velocity[i]);
            match velocities.iter_mut().find(|(u, _)| *u == v) {
                Some((_, list)) => list.push(i),
                None => velocities.push((v, vec![i])),
            }
        }
        for (k, (v, list)) in velocities.iter().enumerate() {
            let ids: Vec<String> = list.iter().map(|i| (i + 1).to_string()).collect();
            let _ = writeln!(d, "group           moved{} id {}", k + 1, ids.join(" "));
            let _ = writeln!(d, "fix             move{} moved{} move linear {}", k + 1, k + 1, v3(v));
        }
    }
    for l in &wall_lines {
        let _ = writeln!(d, "{l}");
    }
    let _ = writeln!(d);
    let _ = writeln!(d, "# Dumps for `shearlab import lammps`: every atom, and every touching pair with its forces.");
    let _ = writeln!(d, "compute         pairid all property/local patom1 patom2 cutoff radius");
    let _ = writeln!(d, "compute         pairf all pair/local dist force p1 p2 p3 cutoff radius");
    let _ = writeln!(
        d,
        "dump            atoms all custom {dump_every} {DUMP_DIR}/{ATOM_DUMP} id type radius mass x y z vx vy vz omegax omegay omegaz fx fy fz tqx tqy tqz"
    );
    let _ = writeln!(d, "dump_modify     atoms sort id time yes format float %.17g");
    let _ = writeln!(
        d,
        "dump            pairs all local {dump_every} {DUMP_DIR}/{PAIR_DUMP} c_pairid[1] c_pairid[2] c_pairf[1] c_pairf[2] c_pairf[3] c_pairf[4] c_pairf[5]"
    );
    let _ = writeln!(d, "dump_modify     pairs format float %.17g");
    let _ = writeln!(d, "thermo_style    custom step time atoms ke press\nthermo          {dump_every}");
    let _ = writeln!(d, "run             {steps}");
    let export = Export { dir: PathBuf::new(), atoms: p.len(), atom_types: types, steps, dump_every, differences };
    Ok((data, d, export))
}

/// Writes the deck of `scene` into `out` (created; refused when it holds an earlier export):
/// the scene's initial state, or `state` (a saved state of its run) when given, stepped for the
/// scene's duration (or `steps`) with dumps at its output interval (or every `dump_every`).
pub fn export(scene: &Scene, state: Option<SimState>, out: &Path, steps: Option<u64>, dump_every: Option<u64>) -> Result<Export, String> {
    let st = match state {
        Some(s) => s,
        None => scene.build(1).map_err(|e| e.to_string())?.state,
    };
    let steps = steps.unwrap_or_else(|| ((scene.duration() - st.time).max(0.0) / st.dt).round() as u64).max(1);
    let dump_every = dump_every.unwrap_or_else(|| (scene.output_interval() / st.dt).round() as u64).clamp(1, steps);
    let (data, input, mut export) = deck(scene, &st, steps, dump_every)?;
    for f in [DATA_FILE, DECK_FILE] {
        if out.join(f).exists() {
            return Err(format!("{}: holds an earlier export ({f}); remove it or name another --out", out.display()));
        }
    }
    let io = |e: std::io::Error, p: &Path| format!("{}: {e}", p.display());
    std::fs::create_dir_all(out.join(DUMP_DIR)).map_err(|e| io(e, out))?;
    crate::io::atomic::write_atomic(&out.join(DATA_FILE), data.as_bytes()).map_err(|e| io(e, &out.join(DATA_FILE)))?;
    crate::io::atomic::write_atomic(&out.join(DECK_FILE), input.as_bytes()).map_err(|e| io(e, &out.join(DECK_FILE)))?;
    export.dir = out.into();
    Ok(export)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tsuji_polynomial_is_inverted_over_its_range() {
        // Monotone on [0, 1]: the bisection's premise.
        let mut last = f64::INFINITY;
        for k in 0..=1000 {
            let c = tsuji_polynomial(k as f64 / 1000.0);
            assert!(c < last, "not falling at e = {}", k as f64 / 1000.0);
            last = c;
        }
        for e in [0.05, 0.2, 0.5, 0.8, 0.95] {
            let back = tsuji_restitution_for(tsuji_polynomial(e)).expect("in range");
            assert!((back - e).abs() < 1e-12, "{e} → {back}");
        }
        assert_eq!(tsuji_restitution_for(2.0), None);
    }
}
