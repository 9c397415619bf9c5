//! Levitation controllers of the ODU bogie (issue 3): the three control
//! schemes of the dissertation — decentralized (Sec. 4.6), centralized
//! (Sec. 3.4, 4.7), and either of them with the flux inner loop (Sec. 2.7.3,
//! 4.6.2, 4.7.2) — for the six-magnet and the four-magnet (1, 2, 5, 6) sets;
//! the PID and filter blocks they are made of; their gain files; and the
//! linear model and discrete stability analysis of every configuration.
//! No I/O happens here except reading gain files.

pub mod actuator;
pub mod analysis;
pub mod centralized;
pub mod controller;
pub mod decentralized;
pub mod eigen;
pub mod filters;
pub mod gains;
pub mod gate;
pub mod geometry;
pub mod linear;
pub mod pid;
pub mod types;

pub use controller::{Controller, LoopId, Loss};
pub use gains::{build_controller, gain_file_path, GainFile, Scheme, CONFIGURATIONS};
pub use geometry::{stagger_offsets_m, Geometry, Mode};
pub use types::{Commands, Measurements, Setpoints, LATERALS, MAGNETS};
