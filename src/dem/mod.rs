//! The discrete-element core: a plain library with no Bevy, egui or rerun import.
//!
//! Three layers: what the system is ([`particles`], [`walls`], [`material`], [`contact`]),
//! how it evolves ([`laws`], [`sim`], [`neighbor`], [`timestep`]), and the saved state
//! ([`state::SimState`], serde) kept apart from scratch workspace.

pub mod bonds;
pub mod contact;
pub mod laws;
pub mod material;
pub mod membrane;
pub mod modes;
pub mod neighbor;
pub mod particles;
pub mod periodic;
pub mod rng;
pub mod sim;
pub mod state;
pub mod timestep;
pub mod walls;

pub use material::{Material, PairTable};
pub use particles::{Along, Motion, Particles};
pub use periodic::Periodic;
pub use sim::{SimError, Simulation};
pub use state::SimState;
pub use walls::{Wall, WallShape};
