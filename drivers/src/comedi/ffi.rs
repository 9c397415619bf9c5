//! The C types and constants of comedilib, written by hand from Debian's
//! `libcomedi-dev` 0.11 headers (`/usr/include/comedi.h`, `/usr/include/comedilib.h`).
//!
//! `tests/comedi_layout.rs` compiles a C probe against those headers and
//! checks every size, offset and constant here against it, so a drift
//! between this file and the header fails the build's tests.

#![allow(non_camel_case_types)]

use std::os::raw::{c_char, c_double, c_int, c_uint};

/// `lsampl_t`: one sample as the instruction interface carries it.
pub type lsampl_t = c_uint;
/// `sampl_t`: one 16-bit sample in a command buffer (without `SDF_LSAMPL`).
pub type sampl_t = u16;

/// `comedi_t`: an open comedi device (opaque).
#[repr(C)]
pub struct comedi_t {
    _private: [u8; 0],
}

/// `comedi_range` (comedilib.h).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct comedi_range {
    pub min: c_double,
    pub max: c_double,
    pub unit: c_uint,
}

/// `comedi_insn` (`struct comedi_insn_struct`, comedi.h).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct comedi_insn {
    pub insn: c_uint,
    pub n: c_uint,
    pub data: *mut lsampl_t,
    pub subdev: c_uint,
    pub chanspec: c_uint,
    pub unused: [c_uint; 3],
}

/// `comedi_insnlist` (`struct comedi_insnlist_struct`, comedi.h).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct comedi_insnlist {
    pub n_insns: c_uint,
    pub insns: *mut comedi_insn,
}

/// `comedi_cmd` (`struct comedi_cmd_struct`, comedi.h).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct comedi_cmd {
    pub subdev: c_uint,
    pub flags: c_uint,
    pub start_src: c_uint,
    pub start_arg: c_uint,
    pub scan_begin_src: c_uint,
    pub scan_begin_arg: c_uint,
    pub convert_src: c_uint,
    pub convert_arg: c_uint,
    pub scan_end_src: c_uint,
    pub scan_end_arg: c_uint,
    pub stop_src: c_uint,
    pub stop_arg: c_uint,
    pub chanlist: *mut c_uint,
    pub chanlist_len: c_uint,
    pub data: *mut sampl_t,
    pub data_len: c_uint,
}

impl Default for comedi_cmd {
    fn default() -> Self {
        Self {
            subdev: 0,
            flags: 0,
            start_src: 0,
            start_arg: 0,
            scan_begin_src: 0,
            scan_begin_arg: 0,
            convert_src: 0,
            convert_arg: 0,
            scan_end_src: 0,
            scan_end_arg: 0,
            stop_src: 0,
            stop_arg: 0,
            chanlist: std::ptr::null_mut(),
            chanlist_len: 0,
            data: std::ptr::null_mut(),
            data_len: 0,
        }
    }
}

/// `COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS` (comedilib.h).
pub const COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS: usize = 4;

/// `comedi_polynomial_t` (comedilib.h): a soft-calibration converter.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct comedi_polynomial_t {
    pub coefficients: [c_double; COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS],
    pub expansion_origin: c_double,
    pub order: c_uint,
}

/// `comedi_calibration_t` (opaque here: only passed back to libcomedi).
#[repr(C)]
pub struct comedi_calibration_t {
    _private: [u8; 0],
}

/// `enum comedi_oor_behavior`.
pub const COMEDI_OOR_NUMBER: c_int = 0;
pub const COMEDI_OOR_NAN: c_int = 1;

/// `enum comedi_conversion_direction`.
pub const COMEDI_TO_PHYSICAL: c_int = 0;
pub const COMEDI_FROM_PHYSICAL: c_int = 1;

// Instructions (comedi.h).
pub const INSN_MASK_WRITE: c_uint = 0x0800_0000;
pub const INSN_MASK_READ: c_uint = 0x0400_0000;
pub const INSN_MASK_SPECIAL: c_uint = 0x0200_0000;
pub const INSN_READ: c_uint = INSN_MASK_READ;
pub const INSN_WRITE: c_uint = 1 | INSN_MASK_WRITE;
pub const INSN_BITS: c_uint = 2 | INSN_MASK_READ | INSN_MASK_WRITE;
pub const INSN_CONFIG: c_uint = 3 | INSN_MASK_READ | INSN_MASK_WRITE;
pub const INSN_GTOD: c_uint = 4 | INSN_MASK_READ | INSN_MASK_SPECIAL;

// Analog references.
pub const AREF_GROUND: c_uint = 0;
pub const AREF_COMMON: c_uint = 1;
pub const AREF_DIFF: c_uint = 2;
pub const AREF_OTHER: c_uint = 3;

// Subdevice types (`enum comedi_subdevice_type`).
pub const COMEDI_SUBD_UNUSED: c_int = 0;
pub const COMEDI_SUBD_AI: c_int = 1;
pub const COMEDI_SUBD_AO: c_int = 2;
pub const COMEDI_SUBD_DI: c_int = 3;
pub const COMEDI_SUBD_DO: c_int = 4;
pub const COMEDI_SUBD_DIO: c_int = 5;
pub const COMEDI_SUBD_COUNTER: c_int = 6;
pub const COMEDI_SUBD_TIMER: c_int = 7;
pub const COMEDI_SUBD_MEMORY: c_int = 8;
pub const COMEDI_SUBD_CALIB: c_int = 9;
pub const COMEDI_SUBD_PROC: c_int = 10;
pub const COMEDI_SUBD_SERIAL: c_int = 11;
pub const COMEDI_SUBD_PWM: c_int = 12;

// Digital directions (`enum comedi_io_direction`).
pub const COMEDI_INPUT: c_uint = 0;
pub const COMEDI_OUTPUT: c_uint = 1;

// Subdevice flags.
pub const SDF_BUSY: c_int = 0x0001;
pub const SDF_MAXDATA: c_int = 0x0010;
pub const SDF_RANGETYPE: c_int = 0x0040;
pub const SDF_CMD: c_int = 0x1000;
pub const SDF_SOFT_CALIBRATED: c_int = 0x2000;
pub const SDF_CMD_WRITE: c_int = 0x4000;
pub const SDF_CMD_READ: c_int = 0x8000;
pub const SDF_READABLE: c_int = 0x0001_0000;
pub const SDF_WRITABLE: c_int = 0x0002_0000;
pub const SDF_GROUND: c_int = 0x0010_0000;
pub const SDF_COMMON: c_int = 0x0020_0000;
pub const SDF_DIFF: c_int = 0x0040_0000;
pub const SDF_OTHER: c_int = 0x0080_0000;
pub const SDF_RUNNING: c_int = 0x0800_0000;
pub const SDF_LSAMPL: c_int = 0x1000_0000;

// Command trigger sources and flags.
pub const TRIG_NONE: c_uint = 0x01;
pub const TRIG_NOW: c_uint = 0x02;
pub const TRIG_FOLLOW: c_uint = 0x04;
pub const TRIG_TIME: c_uint = 0x08;
pub const TRIG_TIMER: c_uint = 0x10;
pub const TRIG_COUNT: c_uint = 0x20;
pub const TRIG_EXT: c_uint = 0x40;
pub const TRIG_INT: c_uint = 0x80;
pub const CMDF_PRIORITY: c_uint = 0x08;
pub const CMDF_WAKE_EOS: c_uint = 0x20;

// Range units.
pub const UNIT_VOLT: c_uint = 0;
pub const UNIT_MA: c_uint = 1;
pub const UNIT_NONE: c_uint = 2;

/// `CR_PACK(chan, rng, aref)` (comedi.h).
pub const fn cr_pack(chan: c_uint, range: c_uint, aref: c_uint) -> c_uint {
    ((aref & 0x3) << 24) | ((range & 0xff) << 16) | chan
}

/// A C string pointer libcomedi returns (names, error strings).
pub type CStrPtr = *const c_char;
