//! maglevd (issue 4): the daemon that levitates the bogie. A real-time loop
//! on its own thread ([`rt`]) runs staged procedures from files
//! ([`procedure`]) with the controllers of `maglev-controllers`, keeps the
//! interlocks' hooks ([`interlock`]), and publishes one [`sample::Sample`]
//! per tick to an MCAP logger on another thread ([`logger`]), whose logs
//! [`logread`] reads finalized or cut short. [`run`] ties
//! it together for the CLI and the end-to-end tests.

pub mod affinity;
pub mod api;
pub mod config;
pub mod histogram;
pub mod insitu;
pub mod interlock;
pub mod logger;
pub mod logread;
pub mod procedure;
pub mod profile;
pub mod rt;
pub mod run;
pub mod sample;

pub use interlock::{Fault, Reaction};
pub use procedure::{Procedure, StageKind};
pub use run::{
    check, execute, prepare, procedures, run, run_controlled, Backend, DaemonError, RunControl,
    RunOptions, RunReport,
};
