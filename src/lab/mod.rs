//! The laboratory protocol: scripted stages (relax, confine, bond, load), the confining servo
//! and the measurements of a test ([`experiment`]); a single impact measured as the
//! verification literature does ([`impact`]). It returns rows and events; the files are
//! written by [`crate::io`].

pub mod experiment;
pub mod impact;
pub mod limits;
pub mod protocols;
pub mod rapier_baseline;
