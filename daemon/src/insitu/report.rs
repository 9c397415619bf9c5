//! What an in-situ procedure found, per channel: the measured value, the
//! calibration's previous value and the new one (when the procedure writes
//! one), the tolerance and whether the channel passed. Printed as JSON.

use serde::Serialize;

/// One check of one channel.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelCheck {
    /// The signal (`hall_3`) or magnet (`magnet_3`) checked.
    pub channel: String,
    /// What was measured, with its unit (`offset_t`, `gap_error_m`, `gain`, `time_constant_s`).
    pub quantity: String,
    pub measured: f64,
    /// The present calibration's (or the model's expected) value.
    pub previous: f64,
    /// The value written into the new calibration file, if any.
    pub new: Option<f64>,
    /// The largest |measured - expected| accepted.
    pub tolerance: f64,
    /// The readings' standard deviation over the window (SI), where a
    /// window was averaged.
    pub scatter: Option<f64>,
    pub pass: bool,
    /// Why a check failed, in a sentence; empty when it passed.
    pub note: String,
}

/// One procedure's checks.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProcedureReport {
    pub procedure: &'static str,
    pub passed: bool,
    pub checks: Vec<ChannelCheck>,
}

impl ProcedureReport {
    pub fn new(procedure: &'static str, checks: Vec<ChannelCheck>) -> Self {
        Self {
            procedure,
            passed: checks.iter().all(|c| c.pass),
            checks,
        }
    }

    /// The failed checks' notes, one line each.
    pub fn failures(&self) -> impl Iterator<Item = String> + '_ {
        self.checks
            .iter()
            .filter(|c| !c.pass)
            .map(move |c| format!("{}: {}: {}", self.procedure, c.channel, c.note))
    }
}
