//! What acts on one grain (HOMOGENISATION.md §2, thesis section 3.4.1): its contacts, wall
//! contacts and bonds as [`Interaction`]s, and the particle quantities built from them — the
//! dyadic Σ t ⊗ x of (3.63), the external resultants (3.61), (3.62) and the dyadic boundary
//! moment (3.65).
//!
//! # Reading of the bond terms
//! A bond enters through its mid-length cut S_c (normal n_b away from the grain, branch l_b from
//! the grain's centre to the cut's centre). The state stores the beam's end loads on the grain:
//! force f_b and moment m about the grain's centre; the beam is massless, so they are the loads
//! the cut transmits. HOMOGENISATION.md writes m_b for "the moment at the cut"; the thesis defines
//! m_b = ∫_Sc l_b × t_b da (3.62), a moment about the grain's centre, which is the stored moment:
//! m̄_ex takes m directly (l_b × f_b is already inside it). The remainder c = m − l_b × f_b is the
//! couple about the cut's centre.
//!
//! The dyadic ∫_Sc t_b ⊗ l_b da of (3.63), (3.65) needs the traction over the cut, not just its
//! resultants. With the beam theory the bond law is built on (linear bending stress over a circular
//! section, torsion shear τ = (T/J) n × y, a shear-force distribution even in y), it is exactly
//! f_b ⊗ l_b + n ⊗ (n × c) − ½ E (c·n) n
//! (force ⊗ position order): the point-force term of HOMOGENISATION.md §2 plus the first moments
//! of the bending stress and of the torsion shear. Its skew part has axial vector ½ m, so
//! m̄_ex = −2 axl(M̄d_M) (3.46) holds exactly and T_M^(i) is symmetric whenever the grain is in
//! moment equilibrium, as the thesis finds ("the axial vector of ⟨T_M⟩ vanishes numerically").
//! A contact's rolling moment m_r (a couple at the contact point) enters the same way as the
//! skew tensor −½ E m_r.

use nalgebra::{Matrix3, Vector3};

use super::rev::{ContactIndex, Rev};
use super::tensor::permutation_dot;
use crate::dem::SimState;
use crate::dem::walls::WallColliders;

/// Who is on the other side of an interaction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Partner {
    /// A grain-grain contact with particle j.
    Contact(usize),
    /// An intact bond (index into `SimState::bonds.bonds`) to particle j.
    Bond { bond: usize, partner: usize },
    /// A wall contact with wall k (always outside any REV).
    Wall(usize),
}

impl Partner {
    /// The partner particle, if it is one.
    pub fn particle(&self) -> Option<usize> {
        match *self {
            Partner::Contact(j) | Partner::Bond { partner: j, .. } => Some(j),
            Partner::Wall(_) => None,
        }
    }
}

/// One load on a grain, reduced to its load point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interaction {
    pub partner: Partner,
    /// Force on the grain, N.
    pub force: Vector3<f64>,
    /// Branch l from the grain's centre to the load point (contact point: the middle of the
    /// overlap; bond: the centre of the mid-length cut), m.
    pub branch: Vector3<f64>,
    /// Couple about the load point, N·m: the rolling moment of a contact, m − l_b × f_b of a bond.
    pub couple: Vector3<f64>,
    /// Bond axis n_b away from the grain (bonds only).
    pub bond_normal: Option<Vector3<f64>>,
}

impl Interaction {
    /// Moment about the grain's centre, l × f + c, N·m.
    pub fn moment(&self) -> Vector3<f64> {
        self.branch.cross(&self.force) + self.couple
    }

    /// ∫ t ⊗ x da over the load's surface (force ⊗ position order), N·m: f ⊗ l plus the
    /// couple's first moment (module documentation). The (3.65) dyadic x ⊗ t is its transpose.
    pub fn dyadic(&self) -> Matrix3<f64> {
        let point = self.force * self.branch.transpose();
        match self.bond_normal {
            None => point - permutation_dot(&self.couple) * 0.5,
            Some(n) => {
                let c = self.couple;
                point + n * n.cross(&c).transpose() - permutation_dot(&(n * c.dot(&n))) * 0.5
            }
        }
    }
}

/// The state-wide context of the load evaluation: the contact index and the wall geometry.
pub struct LoadContext<'a> {
    pub state: &'a SimState,
    pub index: &'a ContactIndex,
    colliders: WallColliders,
}

impl<'a> LoadContext<'a> {
    pub fn new(state: &'a SimState, index: &'a ContactIndex) -> Self {
        Self { state, index, colliders: WallColliders::new(&state.walls) }
    }

    /// Every load on grain `g` from touching contacts, wall contacts and intact bonds, in a fixed
    /// order (contacts, walls, bonds, each in list order).
    pub fn interactions(&self, g: usize) -> Vec<Interaction> {
        let st = self.state;
        let p = &st.particles;
        let mut out = vec![];
        for &k in &self.index.pairs[g] {
            let c = &st.pairs[k as usize];
            let (i, j) = (c.i as usize, c.j as usize);
            let d = st.periodic.min_image(p.position[j] - p.position[i]);
            let dist = d.norm();
            let n = d / dist;
            let delta = p.radius[i] + p.radius[j] - dist;
            let s = &c.state;
            let moment = st.pair_rolling(k as usize).moment;
            // On i: −f_n n + f_t and the rolling moment m; on j the opposite (MODEL.md §2).
            let (force, couple, branch, partner) = if g == i {
                (s.tangential_force - n * s.normal_force, moment, n * st.lever_arm.branch(p.radius[i], delta), j)
            } else {
                (n * s.normal_force - s.tangential_force, -moment, -n * st.lever_arm.branch(p.radius[j], delta), i)
            };
            out.push(Interaction { partner: Partner::Contact(partner), force, branch, couple, bond_normal: None });
        }
        for &k in &self.index.walls[g] {
            let c = &st.wall_contacts[k as usize];
            let w = c.wall as usize;
            // The normal (grain → wall) and overlap from the same geometric query the step uses;
            // a grain the state marks touching but the query misses is at a gap of round-off.
            let hit = self.colliders.query(w, &p.position[g], p.radius[g], p.radius[g]);
            let Some(hit) = hit else { continue };
            let n = hit.normal;
            let s = &c.state;
            let force = s.tangential_force - n * s.normal_force;
            // The branch the step's torque used (MODEL.md §2, `SimState::lever_arm`).
            let branch = n * st.lever_arm.wall_branch(p.radius[g], hit.overlap.max(0.0));
            out.push(Interaction { partner: Partner::Wall(w), force, branch, couple: c.rolling.moment, bond_normal: None });
        }
        for &k in &self.index.bonds[g] {
            let k = k as usize;
            let b = &st.bonds.bonds[k];
            let cut = st.bonds.cut(p, k, g);
            let partner = if b.i as usize == g { b.j as usize } else { b.i as usize };
            out.push(Interaction {
                partner: Partner::Bond { bond: k, partner },
                force: cut.force,
                branch: cut.branch,
                couple: cut.moment - cut.branch.cross(&cut.force),
                bond_normal: Some(cut.normal),
            });
        }
        out
    }
}

/// The particle quantities of one member of an REV.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrainLoads {
    /// Σ over all its interactions of ∫ t ⊗ x da, N·m: V_P(i) T_M^(i) (3.63).
    pub dyadic: Matrix3<f64>,
    /// f_ex (3.61): Σ of the forces from partners outside the REV (walls included), N.
    pub external_force: Vector3<f64>,
    /// m̄_ex (3.62): Σ of their moments about the grain's centre, N·m.
    pub external_couple: Vector3<f64>,
    /// Σ of their dyadics in force ⊗ position order, N·m: (M̄d_M^(i))ᵀ of (3.65).
    pub external_dyadic: Matrix3<f64>,
    /// Σ of the moments of all interactions about the centre, N·m (the torque from contacts,
    /// walls and bonds: zero in moment equilibrium).
    pub moment: Vector3<f64>,
    /// Σ of the forces of all interactions, N.
    pub force: Vector3<f64>,
}

impl GrainLoads {
    /// Sums `interactions` of grain `g`; "outside" = a wall or a particle that is no member of `rev`.
    pub fn new(rev: &Rev, interactions: &[Interaction]) -> Self {
        let mut l = GrainLoads {
            dyadic: Matrix3::zeros(),
            external_force: Vector3::zeros(),
            external_couple: Vector3::zeros(),
            external_dyadic: Matrix3::zeros(),
            moment: Vector3::zeros(),
            force: Vector3::zeros(),
        };
        for it in interactions {
            let d = it.dyadic();
            let m = it.moment();
            l.dyadic += d;
            l.moment += m;
            l.force += it.force;
            if it.partner.particle().is_none_or(|j| !rev.contains(j)) {
                l.external_force += it.force;
                l.external_couple += m;
                l.external_dyadic += d;
            }
        }
        l
    }

    /// (M̄d_M^(i)) of (3.65), position ⊗ force order, N·m.
    pub fn boundary_dyadic_moment(&self) -> Matrix3<f64> {
        self.external_dyadic.transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::homogenisation::tensor::axial;

    #[test]
    fn couple_terms_have_the_moment_as_axial_vector() {
        // axl(∫ t ⊗ x) = ½ (l × f + c) for a contact couple and for a bond cut, whatever the
        // directions (exact algebra; 1e-15 of the magnitudes).
        let f = Vector3::new(1.0, -2.0, 0.5);
        let l = Vector3::new(0.3e-3, 0.1e-3, -0.2e-3);
        let c = Vector3::new(2e-4, 1e-4, -3e-4);
        for bond_normal in [None, Some(Vector3::new(1.0, 2.0, -2.0) / 3.0)] {
            let it = Interaction { partner: Partner::Wall(0), force: f, branch: l, couple: c, bond_normal };
            let d = it.dyadic();
            assert!((axial(&d) - it.moment() * 0.5).norm() < 1e-15, "{bond_normal:?}: {}", axial(&d));
            // Without a couple, the dyadic is the point-force dyad f ⊗ l.
            let bare = Interaction { couple: Vector3::zeros(), ..it };
            assert_eq!(bare.dyadic(), f * l.transpose());
        }
        // Bond: a pure torsion couple along n_b gives only a skew part; a bending couple gives
        // n ⊗ (n × c), whose symmetric part is the bending stress's first moment.
        let n = Vector3::z();
        let torsion = Interaction {
            partner: Partner::Wall(0),
            force: Vector3::zeros(),
            branch: Vector3::zeros(),
            couple: n * 2.0,
            bond_normal: Some(n),
        };
        assert_eq!(torsion.dyadic(), -permutation_dot(&n));
        let bending = Interaction { couple: Vector3::x() * 2.0, ..torsion };
        let d = bending.dyadic();
        assert_eq!(d, Vector3::z() * Vector3::y().transpose() * 2.0);
    }
}
