//! The application: the ECS plugin and headless runner ([`runner`]), rerun recordings
//! ([`recording`]), the throughput benchmarks ([`bench`]) and the speed-against-accuracy
//! suites ([`accuracy`], [`accuracy_biaxial`], [`accuracy_rapier`]), edits of a running simulation ([`edits`]) and the interactive lab
//! window ([`window`]).

pub mod accuracy;
pub mod accuracy_biaxial;
pub mod accuracy_rapier;
pub mod bench;
#[cfg(feature = "ecs")]
pub mod edits;
#[cfg(feature = "recording")]
pub mod recording;
#[cfg(feature = "ecs")]
pub mod runner;
#[cfg(feature = "window")]
pub mod window;
