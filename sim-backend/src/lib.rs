//! The simulated ODU bogie: the nonlinear plant ([`plant`]), its sensors as
//! the DAQ sees them ([`sensors`]), disturbances ([`disturbance`]), and
//! [`SimDaq`], which puts it all behind the drivers' `Daq` trait. The
//! open-loop scenario runner ([`scenario`]) checks the physics apart from any
//! controller.

mod aligned;
pub mod butterworth;
pub mod disturbance;
pub mod faults;
pub mod girder;
mod isa;
pub mod model;
pub mod noise;
pub mod plant;
pub mod remote;
pub mod ride_quality;
pub mod scenario;
pub mod sensors;
pub mod sim_daq;
pub mod track;

pub use disturbance::Disturbances;
pub use faults::{FaultSchedule, InjectedFault, SafetyLog, ScheduledFault, SensorKind};
pub use model::{BogieModel, Coords, StaggerLayout, MAGNETS};
pub use plant::{
    Drive, InitialState, MagnetTruth, Plant, PlantConfig, PlantInputs, SensedState, Truth,
};
pub use sensors::{SensorChain, SensorErrors, SensorSet};
pub use sim_daq::{BenchInputs, Pacing, RestingBench, SimDaq};
