//! The boundary to the DAQ hardware: one call reads a scan of every analog
//! input (volts) and the digital inputs, one call writes every analog output
//! and the digital outputs. The loop around it owns timing and measures each
//! call (ros2_control's read/write split): a backend cannot report its own
//! latency.
//!
//! Channel order is the channel map's: `ai_v[k]` is the map's k-th analog
//! input, `ao_v[k]` its k-th analog output, and bit k of `di`/`do_bits` its
//! k-th digital input or output line.

/// The most analog inputs one scan carries.
pub const MAX_AI_CHANNELS: usize = 32;
/// The most analog outputs one write carries.
pub const MAX_AO_CHANNELS: usize = 8;
/// The most digital lines in each direction.
pub const MAX_DIO_LINES: usize = 32;

/// One scan of the inputs, in channel-map order. Fixed size: no allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputScan {
    pub ai_v: [f64; MAX_AI_CHANNELS],
    /// Bit k is the raw level of the map's k-th digital input line.
    pub di: u32,
}

impl Default for InputScan {
    fn default() -> Self {
        Self {
            ai_v: [0.0; MAX_AI_CHANNELS],
            di: 0,
        }
    }
}

/// One write of the outputs, in channel-map order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputFrame {
    pub ao_v: [f64; MAX_AO_CHANNELS],
    /// Bit k is the raw level driven on the map's k-th digital output line.
    pub do_bits: u32,
}

impl Default for OutputFrame {
    fn default() -> Self {
        Self {
            ao_v: [0.0; MAX_AO_CHANNELS],
            do_bits: 0,
        }
    }
}

/// A failed DAQ transaction. The loop treats any of these as an interlock.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DaqError {
    #[error("DAQ read failed: {0}")]
    Read(String),
    #[error("DAQ write failed: {0}")]
    Write(String),
    #[error("DAQ timed out after {timeout_us} us")]
    Timeout { timeout_us: u64 },
    #[error("the DAQ backend is closed: {0}")]
    Closed(String),
}

/// A DAQ backend: the comedi boards, or the simulated bogie.
pub trait Daq {
    /// Reads one scan of every mapped analog input and digital input.
    fn read_scan(&mut self, scan: &mut InputScan) -> Result<(), DaqError>;
    /// Writes every mapped analog output and digital output.
    fn write(&mut self, out: &OutputFrame) -> Result<(), DaqError>;
}
