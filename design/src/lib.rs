//! Design and analysis of the bogie's levitation controllers without
//! MATLAB (issue 25): the dissertation's tools of Sec. 2.4-2.6, 3.2-3.5
//! and 4.6-4.7 on linear models built from the simulator's own force,
//! inductance and flux laws (`maglev_calibration::MagnetModel`), and the
//! design of the shipped gain files from declared closed-loop targets.

pub mod bogie;
pub mod figures;
pub mod flux;
pub mod lqr;
pub mod lti;
pub mod measures;
pub mod pair;
pub mod place;
pub mod plot;
pub mod poles;
pub mod targets;
pub mod writer;
