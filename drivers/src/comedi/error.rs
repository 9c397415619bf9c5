//! The comedi backend's errors. Each one's `Display` is one sentence that
//! names what is missing or wrong (package, device node, device, subdevice,
//! channel, value), so `maglevd` can print it and exit non-zero.

use std::path::PathBuf;

/// A failure to load libcomedi, open or validate a board, or arm a run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ComediError {
    #[error(
        "the comedi backend needs libcomedi, which could not be loaded from {library} ({reason}): \
         install Debian's libcomedi0 package (apt-get install libcomedi0)."
    )]
    LibraryMissing { library: String, reason: String },

    #[error(
        "{library} lacks the comedilib function {symbol} ({reason}): install Debian's libcomedi0 \
         package, version 0.11 or later."
    )]
    SymbolMissing {
        library: String,
        symbol: &'static str,
        reason: String,
    },

    #[error(
        "the comedi device node {path} of device `{device}` does not exist: load the board's \
         comedi driver (modprobe {driver}) or fix the channel map's device path."
    )]
    DeviceNodeMissing {
        device: String,
        path: PathBuf,
        driver: String,
    },

    #[error("comedi_open({path}) for device `{device}` failed: {reason}.")]
    Open {
        device: String,
        path: PathBuf,
        reason: String,
    },

    #[error(
        "device `{device}` ({path}) runs comedi driver `{found}`, but the channel map expects \
         driver `{expected}`."
    )]
    DriverMismatch {
        device: String,
        path: PathBuf,
        expected: String,
        found: String,
    },

    #[error(
        "device `{device}` ({path}) is board `{found}`, but the channel map expects board `{expected}`."
    )]
    BoardMismatch {
        device: String,
        path: PathBuf,
        expected: String,
        found: String,
    },

    #[error(
        "{signal} asks for subdevice {subdevice} of device `{device}`, which has only {n_subdevices} subdevices."
    )]
    NoSubdevice {
        signal: String,
        device: String,
        subdevice: u32,
        n_subdevices: u32,
    },

    #[error(
        "{signal} needs {expected} on device `{device}` subdevice {subdevice}, which is {found}."
    )]
    SubdeviceType {
        signal: String,
        device: String,
        subdevice: u32,
        expected: &'static str,
        found: &'static str,
    },

    #[error(
        "{signal} asks for channel {channel} of device `{device}` subdevice {subdevice}, which has only {n_channels} channels."
    )]
    NoChannel {
        signal: String,
        device: String,
        subdevice: u32,
        channel: u32,
        n_channels: u32,
    },

    #[error(
        "{signal} asks for range {range} of device `{device}` subdevice {subdevice} channel {channel}, which has only {n_ranges} ranges."
    )]
    NoRange {
        signal: String,
        device: String,
        subdevice: u32,
        channel: u32,
        range: u32,
        n_ranges: u32,
    },

    #[error(
        "{signal} expects range {range} of device `{device}` subdevice {subdevice} channel {channel} \
         to be [{map_min}, {map_max}] V, but the board says [{board_min}, {board_max}] {unit}."
    )]
    RangeMismatch {
        signal: String,
        device: String,
        subdevice: u32,
        channel: u32,
        range: u32,
        map_min: f64,
        map_max: f64,
        board_min: f64,
        board_max: f64,
        unit: &'static str,
    },

    #[error(
        "{signal} has maxdata {maxdata} on device `{device}` subdevice {subdevice} channel {channel}, \
         which is not a converter of 1 to 24 bits."
    )]
    BadMaxdata {
        signal: String,
        device: String,
        subdevice: u32,
        channel: u32,
        maxdata: u32,
    },

    #[error(
        "{signal} asks for analog reference `{aref}` on device `{device}` subdevice {subdevice}, which does not support it."
    )]
    ArefUnsupported {
        signal: String,
        device: String,
        subdevice: u32,
        aref: &'static str,
    },

    #[error(
        "the channel map lacks the bogie's {lines} line(s): a real bogie is never armed without its \
         e-stop and heartbeat lines (a map without them runs only in bench mode)."
    )]
    SafetyLinesMissing { lines: String },

    #[error("{what} on device `{device}` subdevice {subdevice} failed: {reason}.")]
    Io {
        what: String,
        device: String,
        subdevice: u32,
        reason: String,
    },

    #[error(
        "the hardware-timed scan clock needs every analog input on one device, but the map uses {devices}."
    )]
    PacingNeedsOneDevice { devices: String },

    #[error(
        "one tick's comedi I/O takes {p99_us:.1} us at p99 (max {max_us:.1} us over {ticks} ticks), \
         which does not fit the control period of {period_us:.1} us with the required margin: refusing to arm."
    )]
    RoundTripTooSlow {
        p99_us: f64,
        max_us: f64,
        ticks: usize,
        period_us: f64,
    },

    #[error("the channel map could not be used: {0}")]
    Map(String),
}
