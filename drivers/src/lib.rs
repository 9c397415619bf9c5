//! The DAQ boundary of the bogie: the [`Daq`] trait every backend implements,
//! the channel map that says which channel is which signal, and the models
//! that turn volts into SI quantities and back.

pub mod channel_map;
pub mod comedi;
pub mod daq;
pub mod sensors;

pub use channel_map::{
    ChannelMap, Line, MapMode, MissingSafetyLines, SignalIndex, LATERAL_SENSORS, MAGNETS,
};
pub use daq::{Daq, DaqError, InputScan, OutputFrame, MAX_AI_CHANNELS, MAX_AO_CHANNELS};
pub use sensors::{AdcRange, CurrentCommand, GapSensor, LinearSensor, OutOfBand, SensorModels};
