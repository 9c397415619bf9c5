//! The comedi backend: the lab's NI boards (ni_pcimio) through Debian's
//! libcomedi (`libcomedi.so.0`, loaded at run time).
//!
//! - [`ComediDaq::open`]: load libcomedi, open every device of a
//!   [`ChannelMap`](crate::ChannelMap), validate the boards, build the
//!   instruction lists; then [`Daq`](crate::Daq)`::read_scan` / `write`.
//! - [`hw_check`] and [`HwCheckReport`]: what `maglevd hw-check` prints, and
//!   [`HwCheckReport::preflight`], the rule a real run applies before arming.
//! - [`ChannelMap::require_safety_lines`](crate::ChannelMap::require_safety_lines):
//!   a real bogie is never armed without its e-stop and heartbeat lines.
//! - [`AiStream`]: hardware-timed acquisition (`comedi_command`).
//! - [`LinearRange`], [`Polynomial`], [`Conversion`]: comedi's own
//!   raw <-> volts rules, in Rust.
//! - [`ComediError`]: every failure, as one sentence.

mod backend;
mod board;
mod convert;
mod error;
pub mod ffi;
mod hwcheck;
mod library;
mod stream;

pub use backend::{
    missing_device_nodes, open_devices_pub as open_devices, safe_frame, ChannelInfo, ChannelKind,
    ComediDaq, OpenOptions,
};
pub use board::{
    aref_code, validate, BoardInfo, Calibration, Device, Direction, RangeInfo, SubdeviceInfo,
    SubdeviceKind, RANGE_TOLERANCE_V,
};
pub use convert::{Conversion, LinearRange, Polynomial};
pub use error::ComediError;
pub use hwcheck::{
    hw_check, measure_round_trip, HwCheckOptions, HwCheckReport, Reading, RoundTrip,
    DEFAULT_IO_BUDGET,
};
pub use library::{Comedilib, LIBCOMEDI_ENV, LIBCOMEDI_SONAME};
pub use stream::AiStream;

/// Locks the whole process in memory (`mlockall(MCL_CURRENT | MCL_FUTURE)`),
/// so libcomedi's code and the loop's stack are not paged either. The
/// backend always `mlock`s its own instruction lists; the daemon may call
/// this too (it is what its `mlockall` config option does).
pub fn lock_all_memory() -> Result<(), std::io::Error> {
    // SAFETY: plain system call.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}
