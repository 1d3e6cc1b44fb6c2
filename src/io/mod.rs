//! Files: scenes ([`scene`]: schema, units, checks, build), run folders ([`run_files`]:
//! summary, time series, traces, state files), the experiment's files ([`experiment_files`]),
//! the band's ([`band_files`]), LAMMPS data files ([`lammps_data`]), decks ([`lammps_deck`]) and dumps ([`lammps_dump`]), checkpoints ([`checkpoint`]), the studies' ([`study_files`]) and PNG charts ([`chart`]).
//! Every output is written atomically.

pub mod atomic;
pub mod band_files;
pub mod chart;
pub mod checkpoint;
pub mod experiment_files;
pub mod lammps_data;
pub mod lammps_deck;
pub mod lammps_dump;
pub mod run_files;
pub mod scene;
pub mod study_files;
