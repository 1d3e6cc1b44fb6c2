//! What a state means: REV homogenisation ([`homogenisation`]), shear bands and rotation
//! polarisation ([`band`], of a specimen between two states: [`specimen_band`]), the local
//! deviatoric strain that maps a band without rotations ([`local_strain`]), the chapter-6 studies ([`study`]), which grains stayed with the
//! specimen ([`membership`]) and the pieces a bonded one broke into ([`pieces`]). Pure functions of states; no files.

pub mod band;
pub mod homogenisation;
pub mod local_strain;
pub mod membership;
pub mod pieces;
pub mod specimen_band;
pub mod study;
