//! The verification suite: one integration-test binary (each file in `tests/` would link its
//! own copy of the whole dependency graph), one module per reference or invariant.
//!
//! Reference values come from `../shared/verification/cases.toml` (Chung & Ooi 2011 and
//! closed-form contact mechanics); each test states the tolerance it uses and why.

mod accuracy;
mod bonds;
mod chung_ooi;
mod common;
mod contact_laws;
mod dashpots;
mod experiments;
mod fuzz;
mod golden;
mod hertz;
mod homogenise;
mod invariants;
mod lammps;
mod layers;
mod periodic;
mod recording;
mod restitution;
mod resume;
mod runner;
mod scene_options;
mod soak;
mod stability;
mod window;
